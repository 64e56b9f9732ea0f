//! `pignav process`: the stage graph read → navigate → write.
//!
//! This is the free-inertial mode of the strapdown issue (`--aiding none`):
//! basic alignment in the launch trap, then the strapdown mechanization from
//! departure to the end of the run. The output file holds every input
//! record unchanged plus `/nav/smoothed`, `/nav/fix`, `/nav/pose` and the
//! `pignav.processing` metadata.

use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use foxglove::messages::{LocationFix, Pose, PoseInFrame, Timestamp};
use nalgebra::Vector3;

use super::{Emitter, Graph, Sink, Source, Stage};
use crate::align::{QUIET_WINDOW_S, QuietWindow, baseline_heading_rad, basic_attitude};
use crate::earth::attitude::{euler_from_dcm, quat_from_euler};
use crate::earth::{Geodetic, ecef_to_enu_matrix, enu_from};
use crate::ins::{ImuIncrement, NavState, Strapdown};
use crate::io::{
    ChannelId, IndexedMessages, McapWriter, Order, copy_all, ensure_distinct, read_summary,
};
use crate::markers::{MarkerKind, Survey};
use crate::msg;
use crate::progress::Progress;

/// How the solution is corrected. Only free inertial exists so far; the
/// odometer and marker aiding arrive with the integrated filter.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Aiding {
    /// Free inertial navigation from the alignment.
    None,
}

#[derive(Clone, Debug)]
pub struct ProcessOptions {
    pub aiding: Aiding,
    /// `/nav/smoothed` and `/nav/pose` rate, Hz.
    pub rate_hz: f64,
    /// `/nav/fix` rate, Hz.
    pub fix_rate_hz: f64,
    pub force: bool,
    pub quiet: bool,
}

impl Default for ProcessOptions {
    fn default() -> Self {
        Self {
            aiding: Aiding::None,
            rate_hz: 10.0,
            fix_rate_hz: 1.0,
            force: false,
            quiet: false,
        }
    }
}

/// What `process` reports when it ends.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ProcessSummary {
    pub output: PathBuf,
    pub alignment: AlignmentReport,
    pub nav_epochs: u64,
    pub distance_m: f64,
}

/// The basic alignment's result.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct AlignmentReport {
    pub window_start_ns: u64,
    pub window_end_ns: u64,
    pub window_s: f64,
    pub roll_deg: f64,
    pub pitch_deg: f64,
    pub heading_deg: f64,
    pub heading_source: String,
}

/// The default output path: `RUN.nav.mcap` beside `RUN.mcap`.
pub fn default_output(input: &Path) -> PathBuf {
    let stem = input
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    input.with_file_name(format!("{stem}.nav.mcap"))
}

/// Decoded navigation inputs, in log-time order.
#[derive(Clone, Debug)]
enum Input {
    Imu(ImuIncrement),
    Odometer { t_ns: u64, ticks: Vec<i64> },
}

const BATCH: usize = 1024;

/// The mechanization starts this long before the first odometer tick change:
/// a wheel rolls up to one tick (3 mm) before it counts, so at the tick the
/// tool already moves; 10 s earlier it surely stood still (motion from rest
/// covers 3 mm in well under a second at any plausible acceleration).
const DEPARTURE_MARGIN_NS: u64 = 10_000_000_000;

/// Reads `/imu` and `/odometer` in log-time order and decodes them.
struct InputSource {
    messages: IndexedMessages,
    path: PathBuf,
    last_imu_ns: Option<u64>,
}

impl Source for InputSource {
    type Out = Vec<Input>;
    fn produce(&mut self, out: &mut Emitter<Vec<Input>>) -> Result<bool> {
        let mut batch = Vec::with_capacity(BATCH);
        while batch.len() < BATCH {
            let Some(m) = self.messages.next_message()? else {
                break;
            };
            let at = || {
                format!(
                    "{}: topic {} at t={} ns",
                    self.path.display(),
                    m.channel.topic,
                    m.log_time_ns
                )
            };
            match m.channel.topic.as_str() {
                "/imu" => {
                    let s: msg::ImuSample = m.decode()?;
                    let (Some(a), Some(v)) = (&s.delta_angle, &s.delta_velocity) else {
                        bail!("{}: delta_angle or delta_velocity missing", at());
                    };
                    if s.interval_ns == 0 {
                        bail!("{}: interval_ns is 0", at());
                    }
                    if let Some(prev) = self.last_imu_ns
                        && s.timestamp_ns <= prev
                    {
                        bail!(
                            "{}: timestamp not after the previous sample ({prev} ns)",
                            at()
                        );
                    }
                    self.last_imu_ns = Some(s.timestamp_ns);
                    let inc = ImuIncrement {
                        t_ns: s.timestamp_ns,
                        dt_s: s.interval_ns as f64 * 1e-9,
                        dtheta_rad: a.into(),
                        dv_m_s: v.into(),
                    };
                    if !(inc
                        .dtheta_rad
                        .iter()
                        .chain(inc.dv_m_s.iter())
                        .all(|x| x.is_finite()))
                    {
                        bail!("{}: non-finite increment", at());
                    }
                    batch.push(Input::Imu(inc));
                }
                "/odometer" => {
                    let s: msg::OdometerSample = m.decode()?;
                    batch.push(Input::Odometer {
                        t_ns: s.timestamp_ns,
                        ticks: s.ticks,
                    });
                }
                _ => {}
            }
        }
        let more = batch.len() == BATCH;
        if !batch.is_empty() {
            out.emit(batch)?;
        }
        Ok(more)
    }
}

/// Output messages of the navigate stage.
#[derive(Clone, Debug)]
enum NavOut {
    Smoothed(msg::NavState),
    Fix(LocationFix),
    Pose(PoseInFrame),
    Aligned(AlignmentReport),
    Progress(u64),
}

enum Phase {
    /// At rest in the trap, before the odometer first moves.
    Trap {
        window: QuietWindow,
        first_ticks: Option<Vec<i64>>,
        /// The samples of the last `DEPARTURE_MARGIN_NS`, not yet in `window`.
        recent: VecDeque<ImuIncrement>,
    },
    Navigating(Box<Strapdown>),
}

/// Basic alignment, then free-inertial navigation.
struct FreeInertial {
    phase: Phase,
    launch_start: Geodetic,
    heading_rad: f64,
    period_ns: u64,
    fix_period_ns: u64,
    next_ns: u64,
    next_fix_ns: u64,
    epochs: u64,
}

fn timestamp(t_ns: u64) -> Timestamp {
    Timestamp::new((t_ns / 1_000_000_000) as u32, (t_ns % 1_000_000_000) as u32)
}

fn v3(v: Vector3<f64>) -> msg::Vector3 {
    v.into()
}

impl FreeInertial {
    /// Departure seen at `t_move_ns` (first odometer change): level on the window
    /// ending `DEPARTURE_MARGIN_NS` earlier, while the tool surely stood still,
    /// and start the mechanization there with zero velocity.
    fn start(&mut self, t_move_ns: u64, out: &mut Emitter<Vec<NavOut>>) -> Result<()> {
        let Phase::Trap { window, recent, .. } = &mut self.phase else {
            return Ok(());
        };
        let t0 = t_move_ns.saturating_sub(DEPARTURE_MARGIN_NS);
        // Samples ending at or before t0 belong to the levelling window.
        while recent.front().is_some_and(|s| s.t_ns <= t0) {
            if let Some(s) = recent.pop_front() {
                window.add(s.t_ns, &s.dv_m_s, s.dt_s);
            }
        }
        let (mean_f, secs) = window.mean_until(t0).with_context(|| {
            format!("no IMU samples in the {QUIET_WINDOW_S} s before departure at t={t_move_ns} ns: cannot level")
        })?;
        let e = basic_attitude(&mean_f, self.heading_rad, &self.launch_start);
        let t_start = recent
            .front()
            .map(|s| s.t_ns.saturating_sub((s.dt_s * 1e9).round() as u64))
            .unwrap_or(t0);
        let report = AlignmentReport {
            window_start_ns: t0.saturating_sub(QUIET_WINDOW_S * 1_000_000_000),
            window_end_ns: t0,
            window_s: secs,
            roll_deg: e.roll_rad.to_degrees(),
            pitch_deg: e.pitch_rad.to_degrees(),
            heading_deg: e.heading_rad.to_degrees(),
            heading_source: "launch_start -> launch_end baseline".into(),
        };
        let pending: Vec<ImuIncrement> = recent.drain(..).collect();
        let sd = Strapdown::new(NavState {
            t_ns: t_start,
            pos: self.launch_start,
            vel_enu_m_s: Vector3::zeros(),
            att: quat_from_euler(&e),
        });
        self.phase = Phase::Navigating(Box::new(sd));
        self.next_ns = t_start;
        self.next_fix_ns = t_start;
        let mut outs = vec![NavOut::Aligned(report)];
        self.emit_epoch(&mut outs);
        for s in pending {
            self.integrate(&s, &mut outs);
        }
        out.emit(outs)?;
        Ok(())
    }

    fn integrate(&mut self, s: &ImuIncrement, outs: &mut Vec<NavOut>) {
        if let Phase::Navigating(sd) = &mut self.phase {
            sd.forward(s);
            self.emit_epoch(outs);
        }
    }

    /// Emits the outputs due at the current state time.
    fn emit_epoch(&mut self, outs: &mut Vec<NavOut>) {
        let Phase::Navigating(sd) = &self.phase else {
            return;
        };
        let s = &sd.state;
        if s.t_ns < self.next_ns && s.t_ns < self.next_fix_ns {
            return;
        }
        let c = s.dcm();
        let e = euler_from_dcm(&c);
        let q = s.att.quaternion();
        let orientation = msg::Quaternion {
            x: q.i,
            y: q.j,
            z: q.k,
            w: q.w,
        };
        if s.t_ns >= self.next_ns {
            self.next_ns = (s.t_ns / self.period_ns + 1) * self.period_ns;
            self.epochs += 1;
            outs.push(NavOut::Smoothed(msg::NavState {
                timestamp_ns: s.t_ns,
                latitude_deg: s.pos.lat_rad.to_degrees(),
                longitude_deg: s.pos.lon_rad.to_degrees(),
                height_m: s.pos.height_m,
                velocity_enu: Some(v3(s.vel_enu_m_s)),
                heading_deg: e.heading_rad.to_degrees().rem_euclid(360.0),
                pitch_deg: e.pitch_rad.to_degrees(),
                roll_deg: e.roll_rad.to_degrees(),
                orientation: Some(orientation),
                distance_m: sd.distance_m,
                // Free inertial: no covariance is propagated, so no sigma is claimed.
                position_sigma_enu: None,
                attitude_sigma_deg: None,
            }));
            // Pose in the ENU frame at the launch point: C_b^{n0} = C_e^{n0} C_n^e C_b^n.
            let r0 = ecef_to_enu_matrix(&self.launch_start);
            let r = ecef_to_enu_matrix(&s.pos);
            let q0 = crate::earth::attitude::quat_from_dcm(&(r0 * r.transpose() * c));
            let p0 = enu_from(&self.launch_start, &s.pos);
            let qq = q0.quaternion();
            outs.push(NavOut::Pose(PoseInFrame {
                timestamp: Some(timestamp(s.t_ns)),
                frame_id: "launch_enu".into(),
                pose: Some(Pose {
                    position: Some(foxglove::messages::Vector3 {
                        x: p0.x,
                        y: p0.y,
                        z: p0.z,
                    }),
                    orientation: Some(foxglove::messages::Quaternion {
                        x: qq.i,
                        y: qq.j,
                        z: qq.k,
                        w: qq.w,
                    }),
                }),
            }));
            if self.epochs.is_multiple_of(100) {
                outs.push(NavOut::Progress(s.t_ns));
            }
        }
        if s.t_ns >= self.next_fix_ns {
            self.next_fix_ns = (s.t_ns / self.fix_period_ns + 1) * self.fix_period_ns;
            outs.push(NavOut::Fix(LocationFix {
                timestamp: Some(timestamp(s.t_ns)),
                frame_id: "pig".into(),
                latitude: s.pos.lat_rad.to_degrees(),
                longitude: s.pos.lon_rad.to_degrees(),
                altitude: s.pos.height_m,
                position_covariance: vec![],
                position_covariance_type: 0,
                heading: Some(e.heading_rad),
                velocity: Some(foxglove::messages::Vector3 {
                    x: s.vel_enu_m_s.x,
                    y: s.vel_enu_m_s.y,
                    z: s.vel_enu_m_s.z,
                }),
                color: None,
                metadata: vec![],
            }));
        }
    }
}

impl Stage for FreeInertial {
    type In = Vec<Input>;
    type Out = Vec<NavOut>;

    fn process(&mut self, batch: Vec<Input>, out: &mut Emitter<Vec<NavOut>>) -> Result<()> {
        let mut outs = Vec::new();
        for input in batch {
            match (&mut self.phase, input) {
                (Phase::Navigating(_), Input::Imu(s)) => self.integrate(&s, &mut outs),
                (Phase::Navigating(_), Input::Odometer { .. }) => {}
                (Phase::Trap { window, recent, .. }, Input::Imu(s)) => {
                    let t = s.t_ns;
                    recent.push_back(s);
                    while recent
                        .front()
                        .is_some_and(|f| f.t_ns + DEPARTURE_MARGIN_NS < t)
                    {
                        if let Some(f) = recent.pop_front() {
                            window.add(f.t_ns, &f.dv_m_s, f.dt_s);
                        }
                    }
                }
                (Phase::Trap { first_ticks, .. }, Input::Odometer { t_ns, ticks }) => {
                    match first_ticks {
                        None => *first_ticks = Some(ticks),
                        Some(f) if *f == ticks => {}
                        Some(_) => {
                            out.emit(std::mem::take(&mut outs))?;
                            self.start(t_ns, out)?;
                        }
                    }
                }
            }
        }
        if !outs.is_empty() {
            out.emit(outs)?;
        }
        Ok(())
    }

    fn finish(&mut self, _out: &mut Emitter<Vec<NavOut>>) -> Result<()> {
        if let Phase::Trap { first_ticks, .. } = &self.phase {
            if first_ticks.is_none() {
                bail!(
                    "topic /odometer has no samples: departure from the launch trap cannot be found"
                );
            }
            bail!("topic /odometer never changes: the tool never left the launch trap");
        }
        Ok(())
    }
}

/// Writes the copied input and the navigation outputs.
struct OutputSink {
    writer: McapWriter,
    smoothed: ChannelId,
    fix: ChannelId,
    pose: ChannelId,
    alignment: Option<AlignmentReport>,
    epochs: u64,
    last: Option<msg::NavState>,
    progress: Progress,
    start_ns: u64,
}

impl Sink for OutputSink {
    type In = Vec<NavOut>;
    type Output = (
        McapWriter,
        Option<AlignmentReport>,
        u64,
        Option<msg::NavState>,
    );

    fn consume(&mut self, batch: Vec<NavOut>) -> Result<()> {
        for o in batch {
            match o {
                NavOut::Smoothed(s) => {
                    self.writer.write(&self.smoothed, s.timestamp_ns, &s)?;
                    self.epochs += 1;
                    self.last = Some(s);
                }
                NavOut::Fix(f) => {
                    let t = f.timestamp.map(ts_ns).unwrap_or_default();
                    self.writer.write(&self.fix, t, &f)?
                }
                NavOut::Pose(p) => {
                    let t = p.timestamp.map(ts_ns).unwrap_or_default();
                    self.writer.write(&self.pose, t, &p)?
                }
                NavOut::Aligned(a) => self.alignment = Some(a),
                NavOut::Progress(t) => self
                    .progress
                    .set(t.saturating_sub(self.start_ns) / 1_000_000_000),
            }
        }
        Ok(())
    }

    fn finish(self) -> Result<Self::Output> {
        self.progress
            .finish(&format!("{} navigation epochs", self.epochs));
        Ok((self.writer, self.alignment, self.epochs, self.last))
    }
}

fn ts_ns(t: Timestamp) -> u64 {
    // Timestamp fields are private; its Debug-free accessors are sec()/nsec().
    t.sec() as u64 * 1_000_000_000 + t.nsec() as u64
}

/// Runs `process` on `input` with the survey `survey_path`.
pub fn process(
    input: &Path,
    survey_path: &Path,
    output: Option<&Path>,
    opts: &ProcessOptions,
) -> Result<ProcessSummary> {
    if !(opts.rate_hz > 0.0 && opts.rate_hz <= 1000.0) {
        bail!("--rate-hz {} is outside (0, 1000]", opts.rate_hz);
    }
    let output = output
        .map(Path::to_path_buf)
        .unwrap_or_else(|| default_output(input));
    ensure_distinct(input, &output)?;
    if output.exists() && !opts.force {
        bail!("{} exists; pass --force to replace it", output.display());
    }
    let survey = Survey::read_path(survey_path)?;
    let summary = read_summary(input)?;
    let point = |kind: MarkerKind| -> Result<Geodetic> {
        let m = survey.of_kind(kind).next().with_context(|| {
            format!(
                "survey {}: no `{}` point; the basic alignment takes its heading from the launch-trap baseline",
                survey_path.display(),
                kind.as_str()
            )
        })?;
        Ok(Geodetic::from_deg(
            m.latitude_deg,
            m.longitude_deg,
            m.height_m,
        ))
    };
    let launch_start = point(MarkerKind::LaunchStart)?;
    let launch_end = point(MarkerKind::LaunchEnd)?;
    for topic in ["/imu", "/odometer"] {
        if summary
            .message_count_by_topic
            .get(topic)
            .copied()
            .unwrap_or(0)
            == 0
        {
            bail!("{}: topic {topic} has no messages", input.display());
        }
    }
    let period_ns = (1e9 / opts.rate_hz).round() as u64;
    let fix_period_ns = (1e9 / opts.fix_rate_hz).round() as u64;
    let nav = FreeInertial {
        phase: Phase::Trap {
            window: QuietWindow::new(),
            first_ticks: None,
            recent: VecDeque::new(),
        },
        launch_start,
        heading_rad: baseline_heading_rad(&launch_start, &launch_end),
        period_ns,
        fix_period_ns,
        next_ns: 0,
        next_fix_ns: 0,
        epochs: 0,
    };
    let mut writer = McapWriter::create(&output)?;
    copy_all(input, &mut writer)?;
    let smoothed = writer.channel::<msg::NavState>("/nav/smoothed")?;
    let fix = writer.channel::<LocationFix>("/nav/fix")?;
    let pose = writer.channel::<PoseInFrame>("/nav/pose")?;
    let progress = Progress::new(
        "navigate",
        (summary.message_end_time_ns - summary.message_start_time_ns) / 1_000_000_000,
        "s",
        opts.quiet,
    );
    let sink = OutputSink {
        writer,
        smoothed,
        fix,
        pose,
        alignment: None,
        epochs: 0,
        last: None,
        progress,
        start_ns: summary.message_start_time_ns,
    };
    let mut g = Graph::new(16);
    let src = InputSource {
        messages: IndexedMessages::open(input, &["/imu", "/odometer"], None, Order::Forward)?,
        path: input.to_path_buf(),
        last_imu_ns: None,
    };
    let port = g.source("read", src);
    let port = g.stage("navigate", port, nav);
    let ((mut writer, alignment, epochs, last), _stats) = g.finish("write", port, sink)?;
    let alignment = alignment.context("navigation never started")?;
    let mut meta = BTreeMap::new();
    meta.insert("version".to_string(), env!("CARGO_PKG_VERSION").to_string());
    meta.insert("aiding".to_string(), "none".to_string());
    meta.insert("rate_hz".to_string(), opts.rate_hz.to_string());
    meta.insert("calibration".to_string(), "none".to_string());
    meta.insert("input".to_string(), input.display().to_string());
    meta.insert("survey".to_string(), survey_path.display().to_string());
    meta.insert("alignment".to_string(), serde_json::to_string(&alignment)?);
    writer.write_metadata("pignav.processing", &meta)?;
    writer.finish()?;
    Ok(ProcessSummary {
        output,
        alignment,
        nav_epochs: epochs,
        distance_m: last.map(|s| s.distance_m).unwrap_or(0.0),
    })
}
