//! `pignav check-markers RUN.mcap --markers SURVEY.csv`: one forward stream
//! over `/imu`, `/odometer` and `/marker_pass` that integrates, as it reads,
//! the odometer path (combined wheels) along the gyro-propagated direction of
//! the tool axis, keeps one small record per marker pass (never the samples),
//! and hands the records to the pure check (`markers::check`).
//!
//! Attitude: the basic alignment (levelling on the quiet window before
//! departure, heading from the launch-trap baseline), then the strapdown
//! attitude update relative to the Earth in the fixed ENU frame at
//! `launch_start`: C ← R(−ω_ie Δt) C R(φ), φ the coning-corrected rotation
//! vector (`ins::compensate`). The odometer windows (0.1 s) add
//! ds · bisector(x₀, x₁) · sinc(θ/2) to the displacement: the exact chord of a
//! circular arc of length ds turning by θ between the window's end directions.

use std::collections::VecDeque;
use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result, bail};
use nalgebra::{Matrix3, Rotation3, Vector3};

use crate::align::launch::DEPARTURE_MARGIN_NS;
use crate::align::{QuietWindow, baseline_heading_rad, basic_attitude};
use crate::earth::attitude::dcm_from_euler;
use crate::earth::{Geodetic, earth_rate_enu_rad_s};
use crate::ins::{ImuIncrement, compensate};
use crate::io::{IndexedMessages, Order, read_metadata, read_summary};
use crate::markers::Survey;
use crate::markers::check::{CheckConfig, CheckReport, PassObs, check_markers};
use crate::msg;
use crate::odometer::{WINDOW_NS, WheelCombiner};

/// Reads the run and the survey, verifies the markers.
pub fn check_run(input: &Path, survey_path: &Path, cfg: &CheckConfig) -> Result<CheckReport> {
    let survey = Survey::read_path(survey_path)?;
    let (launch_start, launch_end) = survey.launch_points(survey_path)?;
    let (passes, aligned_at_ns) = read_passes(
        input,
        &launch_start,
        baseline_heading_rad(&launch_start, &launch_end),
    )?;
    Ok(check_markers(
        &passes,
        &survey,
        &launch_start,
        aligned_at_ns,
        cfg,
    ))
}

/// A pass waiting for the odometer window that contains its time.
struct PendingPass {
    t_ns: u64,
    id: String,
}

/// The odometric record of the marker passes, fed the run's inputs in time
/// order: what `check-markers` needs, built in one streaming pass (by
/// `read_passes` here, by the forward pass of `process` there).
pub struct Stream {
    /// The wheels combined as `process` combines them.
    wheels: WheelCombiner,
    // Alignment.
    window: QuietWindow,
    recent: VecDeque<(u64, Vector3<f64>, f64)>,
    first_ticks: Option<Vec<i64>>,
    launch_start: Geodetic,
    heading_rad: f64,
    /// Body-to-launch-ENU attitude once aligned.
    c_bn: Option<Matrix3<f64>>,
    aligned_at_ns: u64,
    prev_imu: Option<ImuIncrement>,
    omega_ie_n: Vector3<f64>,
    /// The Earth's rotation over the last sample interval: (Δt, matrix).
    earth_step: (f64, Matrix3<f64>),
    // Odometer window and the integrated path.
    win_start: Option<(u64, Vec<i64>, Vector3<f64>)>,
    path_m: f64,
    disp_m: Vector3<f64>,
    turn_rad: f64,
    speed_m_s: f64,
    pending: VecDeque<PendingPass>,
    passes: Vec<PassObs>,
}

impl Stream {
    /// A record starting at the launch point with the launch-marker heading.
    pub fn new(
        launch_start: &Geodetic,
        heading_rad: f64,
        meters_per_tick: f64,
        wheel_radius_m: f64,
    ) -> Self {
        Stream {
            wheels: WheelCombiner::new(WINDOW_NS, meters_per_tick, wheel_radius_m),
            window: QuietWindow::new(),
            recent: VecDeque::new(),
            first_ticks: None,
            launch_start: *launch_start,
            heading_rad,
            c_bn: None,
            aligned_at_ns: 0,
            prev_imu: None,
            omega_ie_n: earth_rate_enu_rad_s(launch_start.lat_rad),
            earth_step: (f64::NAN, Matrix3::identity()),
            win_start: None,
            path_m: 0.0,
            disp_m: Vector3::zeros(),
            turn_rad: 0.0,
            speed_m_s: 0.0,
            pending: VecDeque::new(),
            passes: vec![],
        }
    }

    /// A marker pass (placed once the odometer window holding it closes).
    pub fn pass(&mut self, t_ns: u64, id: String) {
        self.pending.push_back(PendingPass { t_ns, id });
    }

    /// The passes and the departure time; an error naming `input` when the
    /// tool never departed.
    pub fn finish(mut self, input: &Path) -> Result<(Vec<PassObs>, u64)> {
        if self.c_bn.is_none() {
            bail!(
                "{}: topic /odometer: the wheels never turn, the tool never departed",
                input.display()
            );
        }
        // Passes after the last odometer sample: the tool is where the odometer last saw it.
        for p in std::mem::take(&mut self.pending) {
            self.passes.push(PassObs {
                id: p.id,
                t_ns: p.t_ns,
                path_m: self.path_m,
                disp_enu_m: self.disp_m,
                speed_m_s: self.speed_m_s,
                turn_rad: self.turn_rad,
            });
        }
        Ok((self.passes, self.aligned_at_ns))
    }

    fn axis(&self) -> Vector3<f64> {
        self.c_bn
            .map(|c| c.column(0).into_owned())
            .unwrap_or_else(Vector3::x)
    }

    pub fn imu(&mut self, s: ImuIncrement) {
        match &mut self.c_bn {
            None => {
                // Levelling data: samples older than the departure margin.
                self.recent.push_back((s.t_ns, s.dv_m_s, s.dt_s));
                while self
                    .recent
                    .front()
                    .is_some_and(|f| f.0 + DEPARTURE_MARGIN_NS < s.t_ns)
                {
                    if let Some(f) = self.recent.pop_front() {
                        self.window.add(f.0, &f.1, f.2);
                    }
                }
            }
            Some(c) => {
                let (phi, _) = compensate(self.prev_imu.as_ref(), &s);
                // The same for every sample of an unchanged interval.
                if self.earth_step.0 != s.dt_s {
                    self.earth_step = (s.dt_s, *Rotation3::new(-self.omega_ie_n * s.dt_s).matrix());
                }
                let body = Rotation3::new(phi);
                *c = self.earth_step.1 * *c * body.matrix();
            }
        }
        self.prev_imu = Some(s);
    }

    fn align(&mut self, t_move_ns: u64, at: &str) -> Result<()> {
        let t0 = t_move_ns.saturating_sub(DEPARTURE_MARGIN_NS);
        while self.recent.front().is_some_and(|f| f.0 <= t0) {
            if let Some(f) = self.recent.pop_front() {
                self.window.add(f.0, &f.1, f.2);
            }
        }
        self.recent.clear();
        let (mean_f, _) = self.window.mean_until(t0).with_context(|| {
            format!("{at}: no IMU samples in the quiet window before the departure: cannot level")
        })?;
        let e = basic_attitude(&mean_f, self.heading_rad, &self.launch_start);
        // Orthonormalise once: the attitude update keeps it a rotation.
        self.c_bn = Some(dcm_from_euler(&e));
        self.aligned_at_ns = t_move_ns;
        Ok(())
    }

    /// One odometer sample; `at` names it in errors (formatted only then:
    /// this runs for every sample of the forward pass).
    pub fn odometer(&mut self, t_ns: u64, ticks: &[i64], at: &dyn Fn() -> String) -> Result<()> {
        match &self.first_ticks {
            None => self.first_ticks = Some(ticks.to_vec()),
            Some(f) if self.c_bn.is_none() && f.as_slice() != ticks => {
                self.align(t_ns, &at())?;
                // The window open at departure starts along the aligned axis
                // (the tool stood still until a few mm ago).
                let axis = self.axis();
                if let Some(w) = &mut self.win_start {
                    w.2 = axis;
                }
            }
            _ => {}
        }
        let x1 = self.axis();
        let Some((t0, start, x0)) = &self.win_start else {
            // The combiner's windows start at the same sample.
            let _ = self.wheels.feed(t_ns, ticks, 0.0, &mut Vec::new());
            self.win_start = Some((t_ns, ticks.to_vec(), x1));
            return Ok(());
        };
        if ticks.len() != start.len() {
            bail!(
                "{}: {} wheels, earlier samples had {}",
                at(),
                ticks.len(),
                start.len()
            );
        }
        if t_ns < *t0 {
            bail!("{}: timestamp before the previous sample ({t0} ns)", at());
        }
        let theta = x0.angle(&x1);
        // The combiner closes its windows at the same samples (≥ 0.1 s apart
        // from the first one).
        let step = self.wheels.feed(t_ns, ticks, theta, &mut Vec::new());
        if t_ns - t0 < WINDOW_NS {
            return Ok(());
        }
        let Some(step) = step else {
            bail!(
                "{}: the odometer windows lost step with the wheel combiner",
                at()
            );
        };
        let ds_m = step.ds_m;
        let bis = (x0 + x1).try_normalize(1e-12).unwrap_or(x1);
        let half = 0.5 * theta;
        let sinc = if half > 1e-8 { half.sin() / half } else { 1.0 };
        let t0 = *t0;
        let (path0, disp0) = (self.path_m, self.disp_m);
        let dt_s = (t_ns - t0) as f64 * 1e-9;
        self.path_m += ds_m;
        self.disp_m += bis * (ds_m * sinc);
        self.turn_rad += theta;
        self.speed_m_s = ds_m / dt_s;
        // Passes inside this window: linear in time within the window.
        while self.pending.front().is_some_and(|p| p.t_ns <= t_ns) {
            let Some(p) = self.pending.pop_front() else {
                break;
            };
            let f = if p.t_ns <= t0 {
                0.0
            } else {
                (p.t_ns - t0) as f64 / (t_ns - t0) as f64
            };
            self.passes.push(PassObs {
                id: p.id,
                t_ns: p.t_ns,
                path_m: path0 + f * ds_m,
                disp_enu_m: disp0 + (self.disp_m - disp0) * f,
                speed_m_s: self.speed_m_s,
                turn_rad: self.turn_rad - (1.0 - f) * theta,
            });
        }
        self.win_start = Some((t_ns, ticks.to_vec(), x1));
        Ok(())
    }
}

/// Streams the run; returns one record per marker pass and the time the
/// attitude propagation started (the departure).
pub fn read_passes(
    input: &Path,
    launch_start: &Geodetic,
    heading_rad: f64,
) -> Result<(Vec<PassObs>, u64)> {
    let summary = read_summary(input)?;
    crate::io::require_topics(input, &summary, &["/imu", "/odometer"])?;
    let run_meta = read_metadata(input, "pignav.run")?.unwrap_or_default();
    let meters_per_tick = crate::io::meters_per_tick(input, &run_meta)?;
    // The wheels run on the pipe wall, about half the outer diameter from the axis.
    let wheel_radius_m =
        0.5 * crate::pipeline::curvature::outer_diameter_of(Some(&run_meta)).max(0.0);
    let mut st = Stream::new(launch_start, heading_rad, meters_per_tick, wheel_radius_m);
    let mut messages = IndexedMessages::open(
        input,
        &["/imu", "/odometer", "/marker_pass"],
        None,
        Order::Forward,
    )?;
    let mut last_imu_ns: Option<u64> = None;
    while let Some(m) = messages.next_message()? {
        let at = format!(
            "{}: topic {} at t={} ns",
            input.display(),
            m.channel.topic,
            m.log_time_ns
        );
        match m.channel.topic.as_str() {
            "/imu" => {
                let s: msg::ImuSample = m.decode().with_context(|| input.display().to_string())?;
                let (Some(a), Some(v)) = (&s.delta_angle, &s.delta_velocity) else {
                    bail!("{at}: delta_angle or delta_velocity missing");
                };
                if s.interval_ns == 0 {
                    bail!("{at}: interval_ns is 0");
                }
                if let Some(prev) = last_imu_ns
                    && s.timestamp_ns <= prev
                {
                    bail!("{at}: timestamp not after the previous sample ({prev} ns)");
                }
                last_imu_ns = Some(s.timestamp_ns);
                let inc = ImuIncrement {
                    t_ns: s.timestamp_ns,
                    dt_s: s.interval_ns as f64 * 1e-9,
                    dtheta_rad: a.into(),
                    dv_m_s: v.into(),
                };
                if !inc
                    .dtheta_rad
                    .iter()
                    .chain(inc.dv_m_s.iter())
                    .all(|x| x.is_finite())
                {
                    bail!("{at}: non-finite increment");
                }
                st.imu(inc);
            }
            "/odometer" => {
                let s: msg::OdometerSample =
                    m.decode().with_context(|| input.display().to_string())?;
                if s.ticks.is_empty() {
                    bail!("{at}: no wheel ticks");
                }
                st.odometer(s.timestamp_ns, &s.ticks, &|| at.clone())?;
            }
            "/marker_pass" => {
                let p: msg::MarkerPass = m.decode().with_context(|| input.display().to_string())?;
                if p.marker_id.is_empty() {
                    bail!("{at}: empty marker_id");
                }
                st.pass(p.timestamp_ns, p.marker_id);
            }
            _ => {}
        }
    }
    st.finish(input)
}

fn opt_f(x: Option<f64>, prec: usize) -> String {
    match x {
        Some(v) if v.is_finite() => format!("{v:.prec$}"),
        _ => "-".into(),
    }
}

/// The readable report.
pub fn table(r: &CheckReport) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "odometer scale {:+.4} ± {:.4} % (median of the pairs), heading offset of the odometric frame {:+.3} deg; \
         threshold chi2(3 dof) {:.2} (false-alarm probability 1e-3)",
        r.odometer_scale * 100.0,
        r.odometer_scale_sigma * 100.0,
        r.heading_offset_deg,
        r.chi2_threshold
    );
    let _ = writeln!(s);
    let _ = writeln!(
        s,
        "{:<22} {:>11} {:>11} {:>11} {:>9} {:>8} {:>7} {:>8} {:>8} {:>8}  verdict",
        "pair",
        "odo path m",
        "odo chord m",
        "survey m",
        "diff m",
        "sigma m",
        "norm",
        "cross m",
        "vert m",
        "chi2"
    );
    for p in &r.pairs {
        let _ = writeln!(
            s,
            "{:<22} {:>11.3} {:>11.3} {:>11.3} {:>9.3} {:>8.3} {:>7.2} {:>8.3} {:>8.3} {:>8.1}  {}",
            format!("{} -> {}", p.from, p.to),
            p.odometer_path_m,
            p.odometer_chord_m,
            p.survey_m,
            p.difference_m,
            p.sigma_m,
            p.normalized,
            p.cross_m,
            p.vertical_m,
            p.chi2,
            if p.consistent { "ok" } else { "INCONSISTENT" }
        );
    }
    let _ = writeln!(s);
    let _ = writeln!(
        s,
        "{:<12} {:<12} {:>9} {:>9} {:>9} {:>8}  {:<10} neighbours",
        "marker", "kind", "along m", "cross m", "up m", "chi2", "verdict"
    );
    for m in &r.markers {
        let _ = writeln!(
            s,
            "{:<12} {:<12} {:>9} {:>9} {:>9} {:>8}  {:<10} {}{}",
            m.id,
            m.kind.as_str(),
            opt_f(Some(m.residual_along_m), 3),
            opt_f(Some(m.residual_cross_m), 3),
            opt_f(Some(m.residual_up_m), 3),
            opt_f(Some(m.chi2), 1),
            m.verdict,
            m.neighbours.join(", "),
            m.chi2_without
                .map(|c| format!(" (neighbours agree without it: chi2 {c:.1})"))
                .unwrap_or_default()
        );
    }
    let _ = writeln!(s);
    if r.suspects.is_empty() {
        let _ = writeln!(s, "suspect markers: none");
    } else {
        let _ = writeln!(s, "suspect markers: {}", r.suspects.join(", "));
    }
    if !r.unresolved.is_empty() {
        let _ = writeln!(
            s,
            "inconsistent, cannot tell which is wrong: {}",
            r.unresolved.join(", ")
        );
    }
    for p in &r.unknown_passes {
        let _ = writeln!(
            s,
            "pass of `{}` at t={} ns: {} (not used)",
            p.id, p.t_ns, p.reason
        );
    }
    for p in &r.repeated_passes {
        let _ = writeln!(s, "pass of `{}` at t={} ns: {}", p.id, p.t_ns, p.reason);
    }
    if !r.never_passed.is_empty() {
        let _ = writeln!(
            s,
            "survey points never passed: {}",
            r.never_passed.join(", ")
        );
    }
    s
}
