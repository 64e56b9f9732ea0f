//! `pignav align RUN.mcap --markers SURVEY.csv [--json]`: the launch-trap
//! alignment and the express diagnostics of the IMU. One forward stream over
//! `/imu` and `/odometer` (checked as `process` checks them) up to the first
//! odometer motion, binned into one-second statistics (`align::trap`); the
//! rest of the run is not read.

use std::collections::VecDeque;
use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};

use crate::align::fine::ImuClass;
use crate::align::launch::{DEPARTURE_MARGIN_NS, LaunchAlignment, LaunchPoint, align_launch};
use crate::align::trap::{DetectConfig, TrapBins};
use crate::earth::Geodetic;
use crate::ins::ImuIncrement;
use crate::io::{IndexedMessages, Order, read_summary};
use crate::markers::{MarkerKind, Survey};
use crate::msg;
use crate::pipeline::validate::{CheckConfig, Checked, NavCheck};

/// What `align` reports.
#[derive(Clone, Debug, serde::Serialize)]
pub struct AlignReport {
    pub input: String,
    /// First odometer motion, ns (None: the tool never moved; the whole record was used).
    pub departure_ns: Option<u64>,
    pub alignment: LaunchAlignment,
    /// Input faults found while reading (excluded samples).
    pub input_warnings: Vec<String>,
}

/// Reads the run up to departure and aligns.
pub fn align_run(input: &Path, survey_path: &Path) -> Result<AlignReport> {
    let survey = Survey::read_path(survey_path)?;
    let point = |k: MarkerKind| {
        survey.of_kind(k).next().map(|m| {
            (
                Geodetic::from_deg(m.latitude_deg, m.longitude_deg, m.height_m),
                m.sigma_horizontal_m,
            )
        })
    };
    let (ls, ls_sigma) = point(MarkerKind::LaunchStart).with_context(|| {
        format!(
            "survey {}: no `launch_start` point (it gives the known latitude of the launch trap)",
            survey_path.display()
        )
    })?;
    let le = point(MarkerKind::LaunchEnd);
    let at = LaunchPoint::new(&ls, ls_sigma, le.as_ref().map(|(p, s)| (p, *s)));

    let summary = read_summary(input)?;
    crate::io::require_topics(input, &summary, &["/imu", "/odometer"])?;
    let meta = crate::io::scan::metadata_of(input, &summary, "pignav.run")?.unwrap_or_default();
    let mut check = NavCheck::new(CheckConfig::from_run_metadata(&meta));
    let mut bins = TrapBins::default();
    let mut recent: VecDeque<ImuIncrement> = VecDeque::new();
    let mut first_ticks: Option<crate::pipeline::validate::Ticks> = None;
    let mut departure_ns = None;
    for m in IndexedMessages::open_with_summary(
        input,
        &summary,
        &["/imu", "/odometer"],
        None,
        Order::Forward,
    )? {
        let m = m?;
        match check.check(&m) {
            Some(Checked::Imu {
                t_ns,
                dt_s,
                dtheta_rad,
                dv_m_s,
            }) => {
                recent.push_back(ImuIncrement {
                    t_ns,
                    dt_s,
                    dtheta_rad,
                    dv_m_s,
                });
                while recent
                    .front()
                    .is_some_and(|f| f.t_ns + DEPARTURE_MARGIN_NS < t_ns)
                {
                    if let Some(f) = recent.pop_front() {
                        bins.add(&f);
                    }
                }
            }
            Some(Checked::Odometer { t_ns, ticks }) => match &first_ticks {
                None => first_ticks = Some(ticks),
                Some(f) if *f != ticks => {
                    departure_ns = Some(t_ns);
                    break;
                }
                _ => {}
            },
            _ => {}
        }
    }
    // Bins end DEPARTURE_MARGIN_NS before the first motion, as in `process`.
    let t0 = departure_ns.map(|t| t.saturating_sub(DEPARTURE_MARGIN_NS));
    for s in recent {
        if t0.is_none_or(|t0| s.t_ns <= t0) {
            bins.add(&s);
        }
    }
    let bins = bins.finish();
    let class = ImuClass::datasheet();
    let mut alignment = align_launch(&bins, &at, &class, &DetectConfig::for_class(&class))
        .with_context(|| {
            format!(
                "{}: topic /imu: no valid samples before the departure: cannot align",
                input.display()
            )
        })?;
    if departure_ns.is_none() {
        alignment.warnings.push(
            "topic /odometer: the wheels never turn; aligned on the whole record".to_string(),
        );
    }
    Ok(AlignReport {
        input: input.display().to_string(),
        departure_ns,
        alignment,
        input_warnings: check
            .finish()
            .into_iter()
            .map(|(t, text)| format!("t={t} ns: {text}"))
            .collect(),
    })
}

/// The `/nav/alignment` message of an alignment.
pub fn alignment_message(a: &LaunchAlignment) -> msg::Alignment {
    let p = &a.phases;
    let d = &a.diagnostics;
    let (v0, v1) = p.vibration.unwrap_or((0, 0));
    msg::Alignment {
        timestamp_ns: a.window_end_ns,
        warmup_end_ns: p.warmup_end_ns,
        vibration_start_ns: v0,
        vibration_end_ns: v1,
        quiet_start_ns: p.quiet_start_ns,
        quiet_end_ns: p.quiet_end_ns,
        quiet_ends_at_departure: p.quiet_ends_at_departure,
        detection_confidence: p.confidence.clone(),
        window_start_ns: a.window_start_ns,
        window_end_ns: a.window_end_ns,
        roll_deg: a.roll_rad.to_degrees(),
        pitch_deg: a.pitch_rad.to_degrees(),
        heading_deg: a.heading_rad.to_degrees(),
        heading_source: a.heading_source.clone(),
        heading_reason: a.heading_reason.clone(),
        gyrocompass_heading_deg: a.gyrocompass_heading_rad.to_degrees(),
        gyrocompass_heading_sigma_deg: a.gyrocompass_heading_sigma_rad.to_degrees(),
        gyrocompass_latitude_deg: a.gyrocompass_latitude_rad.to_degrees(),
        latitude_error_deg: d.latitude_error_deg,
        heading_error_deg: d.heading_error_deg.unwrap_or(0.0),
        drift_latitude_deg_h: d.drift_latitude_deg_h.value,
        drift_axis_deg_h: d.drift_axis_deg_h.value,
        drift_east_deg_h: d.drift_east_deg_h.map_or(0.0, |c| c.value),
        drift_body_deg_h: Some(nalgebra::Vector3::from(d.drift_body_deg_h).into()),
        gravity_residual_ug: d.gravity_residual_ug.value,
        chi2: d.chi2,
        dof: d.dof as u32,
        verdict: d.verdict.as_str().to_string(),
    }
}

/// A one-line summary for `/nav/events` and the console.
pub fn summary_line(a: &LaunchAlignment) -> String {
    format!(
        "alignment: quiet interval {:.0} s ({} confidence), window {:.0} s; roll {:.4} deg, pitch {:.4} deg, heading {:.4} deg ({}); gyrocompass heading {:.3} deg, latitude error {:+.4} deg; IMU {} for its class (chi2 {:.1}, {} dof)",
        a.phases.quiet_s,
        a.phases.confidence,
        a.window_s,
        a.roll_rad.to_degrees(),
        a.pitch_rad.to_degrees(),
        a.heading_rad.to_degrees(),
        a.heading_source,
        a.gyrocompass_heading_rad.to_degrees(),
        a.diagnostics.latitude_error_deg,
        a.diagnostics.verdict.as_str(),
        a.diagnostics.chi2,
        a.diagnostics.dof
    )
}

fn s_of(ns: u64) -> f64 {
    ns as f64 * 1e-9
}

/// The readable report.
pub fn table(r: &AlignReport) -> String {
    let a = &r.alignment;
    let p = &a.phases;
    let d = &a.diagnostics;
    let mut s = String::new();
    let _ = writeln!(s, "launch-trap alignment of {}", r.input);
    let _ = writeln!(s);
    let _ = writeln!(s, "phases (s from the log's clock):");
    let _ = writeln!(
        s,
        "  warm-up      {:>9.1} - {:>9.1}",
        s_of(p.start_ns),
        s_of(p.warmup_end_ns)
    );
    match p.vibration {
        Some((a0, a1)) => {
            let _ = writeln!(
                s,
                "  vibration    {:>9.1} - {:>9.1}   {:.0} x the noise floor",
                s_of(a0),
                s_of(a1),
                p.vibration_contrast
            );
        }
        None => {
            let _ = writeln!(s, "  vibration    none found");
        }
    }
    let _ = writeln!(
        s,
        "  quiet        {:>9.1} - {:>9.1}   {:.0} s, confidence {}, start sharp to {:.0} s",
        s_of(p.quiet_start_ns),
        s_of(p.quiet_end_ns),
        p.quiet_s,
        p.confidence,
        p.boundary_uncertainty_s
    );
    match r.departure_ns {
        Some(t) => {
            let _ = writeln!(s, "  departure    {:>9.1}", s_of(t));
        }
        None => {
            let _ = writeln!(s, "  departure    none (the wheels never turn)");
        }
    }
    for n in &p.notes {
        let _ = writeln!(s, "  note: {n}");
    }
    let _ = writeln!(s);
    let _ = writeln!(
        s,
        "alignment window {:.1} - {:.1} s ({:.0} s)",
        s_of(a.window_start_ns),
        s_of(a.window_end_ns),
        a.window_s
    );
    let _ = writeln!(
        s,
        "  levelling      roll {:>10.5} deg  pitch {:>9.5} deg",
        a.coarse_roll_rad.to_degrees(),
        a.coarse_pitch_rad.to_degrees()
    );
    let _ = writeln!(
        s,
        "  fine (Kalman)  roll {:>10.5} deg  pitch {:>9.5} deg  heading {:>9.4} deg  zero-velocity NIS {:.2}",
        a.roll_rad.to_degrees(),
        a.pitch_rad.to_degrees(),
        a.fine_heading_rad.to_degrees(),
        a.zero_velocity_nis
    );
    let _ = writeln!(
        s,
        "  gyrocompass    heading {:>9.4} ± {:.3} deg  latitude {:>9.5} deg",
        a.gyrocompass_heading_rad.to_degrees(),
        a.gyrocompass_heading_sigma_rad.to_degrees(),
        a.gyrocompass_latitude_rad.to_degrees()
    );
    let _ = writeln!(
        s,
        "  navigation heading {:.4} ± {:.3} deg from the {}: {}",
        a.heading_rad.to_degrees(),
        a.heading_sigma_rad.to_degrees(),
        a.heading_source,
        a.heading_reason
    );
    let _ = writeln!(s);
    let _ = writeln!(
        s,
        "express diagnostics (datasheet class: gyro {:.3} deg/h bias, accel {:.0} ug bias):",
        a.class.gyro_bias_rad_s.to_degrees() * 3600.0,
        a.class.accel_bias_m_s2 / 9.80665e-6
    );
    let _ = writeln!(
        s,
        "  {:<44} {:>10} {:>10} {:>6}  verdict",
        "quantity", "estimate", "class 1σ", "z"
    );
    let mut row = |name: &str, c: &crate::align::fine::Check| {
        let _ = writeln!(
            s,
            "  {:<44} {:>10.4} {:>10.4} {:>6.2}  {}",
            name,
            c.value,
            c.class_sigma,
            c.value / c.class_sigma,
            c.verdict.as_str()
        );
    };
    row(
        "drift from latitude, nu_U cos - nu_N sin, deg/h",
        &d.drift_latitude_deg_h,
    );
    row("drift along the Earth's axis, deg/h", &d.drift_axis_deg_h);
    if let Some(c) = &d.drift_east_deg_h {
        row("east drift from heading, deg/h", c);
    }
    row(
        "accelerometer error along the vertical, ug",
        &d.gravity_residual_ug,
    );
    let _ = writeln!(
        s,
        "  latitude error {:+.4} deg; heading vs launch markers {}",
        d.latitude_error_deg,
        d.heading_error_deg
            .map_or("- (no launch_end)".to_string(), |h| format!("{h:+.4} deg"))
    );
    let _ = writeln!(
        s,
        "  drift estimate E/N/U {:+.4} {:+.4} {:+.4} deg/h, body x/y/z {:+.4} {:+.4} {:+.4} deg/h",
        d.drift_enu_deg_h[0],
        d.drift_enu_deg_h[1],
        d.drift_enu_deg_h[2],
        d.drift_body_deg_h[0],
        d.drift_body_deg_h[1],
        d.drift_body_deg_h[2]
    );
    let _ = writeln!(
        s,
        "  IMU verdict: {} (chi2 {:.2}, {} dof)",
        d.verdict.as_str(),
        d.chi2,
        d.dof
    );
    for w in a.warnings.iter().chain(&r.input_warnings) {
        let _ = writeln!(s, "warning: {w}");
    }
    s
}
