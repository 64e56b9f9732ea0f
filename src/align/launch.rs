//! The whole launch-trap alignment on one-second bins: phases, the alignment
//! window, levelling and gyrocompassing, the Kalman fine alignment, the
//! heading used for navigation and the express diagnostics.

use super::baseline_heading_rad;
use super::fine::{Diagnostics, FineAlignment, ImuClass, diagnose, fine_align, gyrocompass, means};
use super::trap::{Bin, DetectConfig, Phases, detect};
use crate::earth::{Geodetic, enu_from};
use crate::markers::{MarkerKind, Survey};

/// The alignment ends, and `process` starts navigating, this long before the
/// first odometer tick change: a wheel rolls up to one tick (3 mm) before it
/// counts, so at the tick the tool already moves; 10 s earlier it surely
/// stood still (motion from rest covers 3 mm in well under a second at any
/// plausible acceleration). Used by `process`, `align` and `check-markers`.
pub const DEPARTURE_MARGIN_NS: u64 = 10_000_000_000;

/// Longest alignment window, s: the last 15 min of the quiet interval (the
/// mission brief's ≈ 10 min and more; longer windows gain little against the
/// in-run bias wander).
pub const MAX_WINDOW_S: f64 = 900.0;

/// What is known about the launch point.
#[derive(Clone, Copy, Debug)]
pub struct LaunchPoint {
    pub lat_rad: f64,
    pub height_m: f64,
    /// Azimuth of the launch-marker baseline and its 1σ, rad.
    pub marker_heading: Option<(f64, f64)>,
}

impl LaunchPoint {
    /// From the launch start `ls` (horizontal 1σ `ls_sigma_m`) and, when
    /// surveyed, the launch end: σ_ψ = √(σ_s² + σ_e²) / baseline.
    pub fn new(ls: &Geodetic, ls_sigma_m: f64, le: Option<(&Geodetic, f64)>) -> Self {
        Self {
            lat_rad: ls.lat_rad,
            height_m: ls.height_m,
            marker_heading: le.map(|(le, s)| {
                let d = enu_from(ls, le);
                let len = d.x.hypot(d.y).max(1e-3);
                (baseline_heading_rad(ls, le), ls_sigma_m.hypot(s) / len)
            }),
        }
    }

    /// From the survey's `launch_start` and `launch_end` points (`ls`, `le`
    /// their positions), with the survey's horizontal sigmas.
    pub fn of_survey(survey: &Survey, ls: &Geodetic, le: &Geodetic) -> Self {
        let sigma = |k: MarkerKind| {
            survey
                .of_kind(k)
                .next()
                .map_or(0.1, |m| m.sigma_horizontal_m)
        };
        Self::new(
            ls,
            sigma(MarkerKind::LaunchStart),
            Some((le, sigma(MarkerKind::LaunchEnd))),
        )
    }
}

/// The alignment and its report.
#[derive(Clone, Debug, serde::Serialize)]
pub struct LaunchAlignment {
    pub phases: Phases,
    pub window_start_ns: u64,
    pub window_end_ns: u64,
    pub window_s: f64,
    /// The attitude navigation starts from: roll and pitch of the fine
    /// alignment, the chosen heading, rad.
    pub roll_rad: f64,
    pub pitch_rad: f64,
    pub heading_rad: f64,
    pub heading_sigma_rad: f64,
    pub heading_source: String,
    pub heading_reason: String,
    /// Levelling (coarse) roll/pitch and the gyrocompass heading and latitude, rad.
    pub coarse_roll_rad: f64,
    pub coarse_pitch_rad: f64,
    pub gyrocompass_heading_rad: f64,
    pub gyrocompass_heading_sigma_rad: f64,
    pub gyrocompass_latitude_rad: f64,
    /// Kalman fine alignment: attitude (its own heading estimate) and gyro bias.
    #[serde(skip)]
    pub fine: FineAlignment,
    pub fine_heading_rad: f64,
    pub fine_gyro_bias_body_deg_h: [f64; 3],
    pub zero_velocity_nis: f64,
    pub diagnostics: Diagnostics,
    pub class: ImuClass,
    /// Warnings a user must see (short quiet interval, out-of-class IMU...).
    pub warnings: Vec<String>,
}

/// Aligns on `bins` (time order, all at rest before departure). None without bins.
pub fn align_launch(
    bins: &[Bin],
    at: &LaunchPoint,
    class: &ImuClass,
    cfg: &DetectConfig,
) -> Option<LaunchAlignment> {
    let phases = detect(bins, cfg)?;
    let mut warnings = vec![];
    if !phases.quiet_ends_at_departure {
        warnings.push(format!(
            "alignment: no quiet interval longer than {:.0} s before departure; fell back to the best interval, {:.0} s from t={} ns (confidence low)",
            cfg.min_quiet_s, phases.quiet_s, phases.quiet_start_ns
        ));
    }
    let w_end = phases.quiet_end_ns;
    let w_start = phases
        .quiet_start_ns
        .max(w_end.saturating_sub((MAX_WINDOW_S * 1e9) as u64));
    let window: Vec<Bin> = bins
        .iter()
        .filter(|b| b.first_ns >= w_start && b.last_ns <= w_end)
        .copied()
        .collect();
    let window = if window.is_empty() {
        bins[bins.len() - 1..].to_vec()
    } else {
        window
    };
    let (f_b, w_b, secs) = means(&window);
    let gc = gyrocompass(&f_b, &w_b, at.lat_rad, at.height_m);
    // Gyrocompass heading 1σ: the horizontal drift of the class over the
    // horizontal Earth rate (δψ = ν_E / (u cos φ)), with the noise of the mean.
    let u_h = crate::earth::OMEGA_IE_RAD_S * at.lat_rad.cos();
    let s_drift = (class.gyro_bias_rad_s.powi(2)
        + class.gyro_instability_rad_s.powi(2)
        + class.arw_rad_sqrt_s.powi(2) / secs.max(1.0))
    .sqrt();
    let gc_sigma = s_drift / u_h.max(1e-12);
    let (heading_rad, heading_sigma_rad, source, reason) = match at.marker_heading {
        Some((h, s)) => (
            h,
            s,
            "launch_start -> launch_end baseline",
            format!(
                "the launch markers give the azimuth to {:.2} deg (1σ); gyrocompassing with this IMU class gives {:.2} deg",
                s.to_degrees(),
                gc_sigma.to_degrees()
            ),
        ),
        None => (
            gc.attitude.heading_rad,
            gc_sigma,
            "gyrocompass",
            "no launch markers in the survey: heading from the horizontal Earth rate".to_string(),
        ),
    };
    // Fine alignment from the levelling and gyrocompass (its own, consistent
    // heading: a launch-marker azimuth 0.3° off would make the Earth rate tilt
    // the level by ω_N δψ ≈ 5e-7 rad/s, which the filter would have to chase);
    // tilt prior: the accelerometer bias class over g (levelling absorbs the bias).
    let tilt_sigma = 3.0 * class.accel_bias_m_s2 / 9.81;
    let fine = fine_align(
        &window,
        &gc.attitude,
        at.lat_rad,
        at.height_m,
        class,
        tilt_sigma,
        gc_sigma,
    );
    let diagnostics = diagnose(
        &gc,
        &f_b,
        secs,
        at.lat_rad,
        at.height_m,
        at.marker_heading,
        class,
    );
    if diagnostics.verdict != super::fine::Verdict::Consistent {
        warnings.push(format!(
            "express diagnostics: the IMU is {} for its datasheet class (chi2 {:.1} with {} dof)",
            diagnostics.verdict.as_str(),
            diagnostics.chi2,
            diagnostics.dof
        ));
    }
    Some(LaunchAlignment {
        window_start_ns: window[0].first_ns,
        window_end_ns: window[window.len() - 1].last_ns,
        window_s: secs,
        roll_rad: fine.attitude.roll_rad,
        pitch_rad: fine.attitude.pitch_rad,
        heading_rad,
        heading_sigma_rad,
        heading_source: source.to_string(),
        heading_reason: reason,
        coarse_roll_rad: gc.attitude.roll_rad,
        coarse_pitch_rad: gc.attitude.pitch_rad,
        gyrocompass_heading_rad: gc.attitude.heading_rad,
        gyrocompass_heading_sigma_rad: gc_sigma,
        gyrocompass_latitude_rad: gc.latitude_rad,
        fine_heading_rad: fine.attitude.heading_rad,
        fine_gyro_bias_body_deg_h: (fine.gyro_bias_rad_s / (std::f64::consts::PI / 180.0 / 3600.0))
            .into(),
        zero_velocity_nis: fine.zero_velocity_nis,
        fine,
        diagnostics,
        class: *class,
        phases,
        warnings,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::earth::attitude::{Euler, dcm_from_euler, wrap_pi};
    use crate::earth::{earth_rate_enu_rad_s, gravity_enu_m_s2};
    use nalgebra::Vector3;

    const DEG_H: f64 = std::f64::consts::PI / 180.0 / 3600.0;

    /// Noise-free bins of a body at rest at `e` with gyro drift `nu_b`:
    /// 300 s calm, 200 s vibrating (large spreads), then `quiet_s` calm.
    fn bins(e: &Euler, nu_b: &Vector3<f64>, lat: f64, quiet_s: usize) -> Vec<Bin> {
        let c = dcm_from_euler(e);
        let f = c.transpose() * -gravity_enu_m_s2(lat, 100.0);
        let w = c.transpose() * earth_rate_enu_rad_s(lat) + nu_b;
        (0..500 + quiet_s)
            .map(|k| {
                let vib = (300..500).contains(&k);
                Bin {
                    first_ns: k as u64 * 1_000_000_000 + 5_000_000,
                    last_ns: (k as u64 + 1) * 1_000_000_000,
                    dt_s: 1.0,
                    dtheta_rad: w,
                    dv_m_s: f,
                    n: 200,
                    f_norm_std_m_s2: if vib { 0.3 } else { 3e-3 },
                    w_norm_std_rad_s: if vib { 3e-3 } else { 2e-5 },
                }
            })
            .collect()
    }

    #[test]
    fn heading_source_window_and_drift_estimates() {
        let lat = 52f64.to_radians();
        let e = Euler {
            heading_rad: 2.0,
            pitch_rad: 0.01,
            roll_rad: -0.3,
        };
        // 0.04 deg/h on body x: consistent with the 0.05 deg/h class.
        let nu_b = Vector3::new(0.04, 0.0, 0.0) * DEG_H;
        let b = bins(&e, &nu_b, lat, 1200);
        let class = ImuClass::datasheet();
        let cfg = DetectConfig::for_class(&class);
        let ls = Geodetic {
            lat_rad: lat,
            lon_rad: 0.8,
            height_m: 100.0,
        };
        // Without launch_end: the gyrocompass heading, off by δψ = −ν_E/(u cos φ).
        let a = align_launch(&b, &LaunchPoint::new(&ls, 0.1, None), &class, &cfg).unwrap();
        assert_eq!(a.heading_source, "gyrocompass");
        let nu_e = (dcm_from_euler(&e) * nu_b).x;
        let dpsi = -nu_e / (crate::earth::OMEGA_IE_RAD_S * lat.cos());
        // First order in ν/u ≈ 3e-3: 1 % of δψ.
        assert!((wrap_pi(a.heading_rad - e.heading_rad) / dpsi - 1.0).abs() < 0.01);
        // The window is the last 15 min of the 1200 s quiet interval, which
        // starts at the end of the vibration (bin 499 ends at 500 s).
        assert!(
            (a.phases.quiet_start_ns as f64 * 1e-9 - 500.0).abs() <= 3.0,
            "{:?}",
            a.phases
        );
        assert!((a.window_s - MAX_WINDOW_S).abs() <= 1.0, "{}", a.window_s);
        // Noise-free data: levelling is exact to rounding; the fine alignment
        // lags the tilt rate the (initially unknown) drift drives, C ε ≈ 2e-7
        // rad/s, by a few 1e-6 deg here: 1e-5 deg, a thousandth of the 0.01 deg goal.
        assert!((a.coarse_roll_rad - e.roll_rad).to_degrees().abs() < 1e-7);
        assert!((a.roll_rad - e.roll_rad).to_degrees().abs() < 1e-5);
        assert!((a.pitch_rad - e.pitch_rad).to_degrees().abs() < 1e-5);
        // With launch_end 25 m along a heading of 1.99 rad: that azimuth is used.
        let le = crate::earth::geodetic_at_enu(
            &ls,
            &Vector3::new(25.0 * 1.99f64.sin(), 25.0 * 1.99f64.cos(), 0.0),
        );
        let at = LaunchPoint::new(&ls, 0.1, Some((&le, 0.1)));
        let (h, s) = at.marker_heading.unwrap();
        // σ_ψ = √2 · 0.1 / 25.
        assert!((s - 0.1f64.hypot(0.1) / 25.0).abs() < 1e-9);
        let a = align_launch(&b, &at, &class, &cfg).unwrap();
        assert_eq!(a.heading_source, "launch_start -> launch_end baseline");
        assert!((a.heading_rad - h).abs() < 1e-12 && (h - 1.99).abs() < 1e-6);
        // The east drift seen through the (0.57° off) marker azimuth: consistent.
        assert_eq!(
            a.diagnostics.verdict,
            super::super::fine::Verdict::Consistent
        );
        assert!(a.warnings.is_empty(), "{:?}", a.warnings);
    }
}
