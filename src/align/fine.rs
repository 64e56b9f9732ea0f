//! Fine alignment on the quiet interval and the express diagnostics of the
//! IMU (mission brief, "Initial alignment" and "Express diagnostics").
//!
//! * Levelling and gyrocompassing from the mean specific force f and angular
//!   rate ω of the interval: up = f̂ (corrected for the north lean of gravity),
//!   north = the horizontal part of ω, latitude = the elevation of ω above the
//!   horizontal, φ = atan2(ω·û, |ω_h|) (Titterton & Weston §10.2).
//! * Kalman fine alignment with zero-velocity measurements on the 1 s bins:
//!   error state (δv^n, φ, ε^b, ∇_U), δv̇ = f^n × φ + ∇_U e_U,
//!   φ̇ = −ω_ie × φ − C ε (Titterton & Weston eq. 12.8, stationary, ENU),
//!   z = ṽ^n. The horizontal accelerometer bias is not separable from the
//!   tilt at rest and stays in it (as in levelling).
//! * Express diagnostics: with the gyro drift ν^n (ENU) the gyrocompass
//!   latitude errs by δφ = (ν_U cos φ − ν_N sin φ)/u, the heading by
//!   δψ = −ν_E/(u cos φ), and |ω| − u = ν_N cos φ + ν_U sin φ is the drift
//!   along the Earth's axis; against the known latitude and launch-marker
//!   azimuth these give ν^n. |f| − γ is the accelerometer bias (and scale)
//!   along the vertical: the consistency of the levelling.

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

use super::trap::Bin;
use crate::earth::attitude::{Euler, dcm_from_euler, euler_from_dcm, wrap_pi};
use crate::earth::{OMEGA_IE_RAD_S, earth_rate_enu_rad_s, gravity_enu_m_s2};

/// Datasheet class of the IMU, 1σ values in SI units.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct ImuClass {
    /// Gyro constant bias and in-run (Gauss–Markov) instability, rad/s.
    pub gyro_bias_rad_s: f64,
    pub gyro_instability_rad_s: f64,
    /// Angle random walk, rad/√s.
    pub arw_rad_sqrt_s: f64,
    /// Accelerometer constant bias and instability, m/s²; scale factor (1).
    pub accel_bias_m_s2: f64,
    pub accel_instability_m_s2: f64,
    pub accel_scale: f64,
    /// Accelerometer white noise, m/s²/√Hz.
    pub accel_noise_m_s2_sqrt_hz: f64,
}

impl ImuClass {
    /// The class the simulator draws its errors from (`sim::errors`): one
    /// source for both.
    pub fn datasheet() -> Self {
        let (g, a) = (
            crate::sim::errors::gyro_spec(),
            crate::sim::errors::accel_spec(),
        );
        Self {
            gyro_bias_rad_s: g.bias_sigma,
            gyro_instability_rad_s: g.gm_sigma,
            arw_rad_sqrt_s: g.white_density,
            accel_bias_m_s2: a.bias_sigma,
            accel_instability_m_s2: a.gm_sigma,
            accel_scale: a.scale_sigma,
            accel_noise_m_s2_sqrt_hz: a.white_density,
        }
    }
}

/// Mean specific force and angular rate of bins, and the seconds they cover.
pub fn means(bins: &[Bin]) -> (Vector3<f64>, Vector3<f64>, f64) {
    let dt: f64 = bins.iter().map(|b| b.dt_s).sum();
    let dv: Vector3<f64> = bins.iter().map(|b| b.dv_m_s).sum();
    let dth: Vector3<f64> = bins.iter().map(|b| b.dtheta_rad).sum();
    (dv / dt.max(1e-300), dth / dt.max(1e-300), dt)
}

/// Gyrocompass result.
#[derive(Clone, Copy, Debug)]
pub struct Gyrocompass {
    pub attitude: Euler,
    pub latitude_rad: f64,
    /// |ω|, rad/s.
    pub rate_norm_rad_s: f64,
}

/// Levelling and gyrocompassing of a body at rest from its mean specific force
/// `f_b` and angular rate `w_b` (body FLU). `lat_guess_rad`, `height_m` only
/// set the small north lean of gravity (Groves eq. 2.140): û = f̂ rotated
/// back by g_N/γ about east.
pub fn gyrocompass(
    f_b: &Vector3<f64>,
    w_b: &Vector3<f64>,
    lat_guess_rad: f64,
    height_m: f64,
) -> Gyrocompass {
    let g = gravity_enu_m_s2(lat_guess_rad, height_m);
    // f^n = −g^n = γ (0, −g_N/γ·..., 1): the direction of f in ENU.
    let f_n = (-g).normalize();
    let mut u_b = f_b.normalize();
    let mut c = Matrix3::identity();
    for _ in 0..3 {
        let h_b = w_b - u_b * w_b.dot(&u_b);
        let n_b = h_b.normalize();
        let e_b = n_b.cross(&u_b);
        // C_b^n rows: E, N, U in body axes.
        c = Matrix3::from_rows(&[e_b.transpose(), n_b.transpose(), u_b.transpose()]);
        // C^T f^n = f̂_b ⇒ C^T e_U = f̂_b − C^T (f^n − e_U).
        u_b = (f_b.normalize() - c.transpose() * (f_n - Vector3::z())).normalize();
    }
    let h = (w_b - u_b * w_b.dot(&u_b)).norm();
    Gyrocompass {
        attitude: euler_from_dcm(&c),
        latitude_rad: w_b.dot(&u_b).atan2(h),
        rate_norm_rad_s: w_b.norm(),
    }
}

/// Result of the Kalman fine alignment.
#[derive(Clone, Copy, Debug)]
pub struct FineAlignment {
    /// Attitude at the end of the bins.
    pub attitude: Euler,
    /// 1σ of the attitude errors φ (E, N, U), rad.
    pub phi_sigma_rad: Vector3<f64>,
    /// Estimated gyro bias, body, rad/s, and its 1σ.
    pub gyro_bias_rad_s: Vector3<f64>,
    pub gyro_bias_sigma_rad_s: Vector3<f64>,
    /// Normalized innovation squared of the zero-velocity updates per
    /// scalar (≈ 1 when the model fits; ≫ 1 when the tool was not at rest).
    pub zero_velocity_nis: f64,
}

/// Kalman fine alignment at rest over the bins, started from `start`
/// (the coarse attitude) with 1σ `tilt_sigma_rad` (E, N) and
/// `heading_sigma_rad`. Closed loop: after each 1 s update the estimate is fed
/// back into the attitude, the velocity and the bias.
pub fn fine_align(
    bins: &[Bin],
    start: &Euler,
    lat_rad: f64,
    height_m: f64,
    class: &ImuClass,
    tilt_sigma_rad: f64,
    heading_sigma_rad: f64,
) -> FineAlignment {
    type M10 = SMatrix<f64, 10, 10>;
    let w_ie = earth_rate_enu_rad_s(lat_rad);
    let g_n = gravity_enu_m_s2(lat_rad, height_m);
    let mut c = dcm_from_euler(start);
    let mut v = Vector3::zeros();
    let mut bias = Vector3::zeros();
    // Vertical accelerometer error estimate (ENU up), m/s².
    let mut accel_u = 0.0;
    let mut p = M10::zeros();
    let bias_var = class.gyro_bias_rad_s.powi(2) + class.gyro_instability_rad_s.powi(2);
    let (tv, hv) = (tilt_sigma_rad.powi(2), heading_sigma_rad.powi(2));
    // The vertical accelerometer error (bias and scale along g) drives δv_U.
    let av = class.accel_bias_m_s2.powi(2)
        + class.accel_instability_m_s2.powi(2)
        + (class.accel_scale * g_n.norm()).powi(2);
    for (i, s) in [
        1e-6, 1e-6, 1e-6, tv, tv, hv, bias_var, bias_var, bias_var, av,
    ]
    .iter()
    .enumerate()
    {
        p[(i, i)] = *s;
    }
    // Zero-velocity measurement noise: residual motion of a tool at rest in a
    // trap (gas flow, 1 mm/s).
    let r = 1e-3f64.powi(2);
    let mut innov2 = 0.0;
    let mut n_upd = 0usize;
    for b in bins {
        let dt = b.dt_s;
        // Nominal propagation, first order (at rest |Δθ| ~ 1e-4 rad per bin).
        let dth = b.dtheta_rad - bias * dt;
        let c_new =
            (Matrix3::identity() - skew(&(w_ie * dt))) * c * (Matrix3::identity() + skew(&dth));
        let f_n = 0.5 * (c + c_new) * (b.dv_m_s / dt);
        v += (f_n + g_n - Vector3::z() * accel_u) * dt;
        c = orthonormalize(&c_new);
        // Error-state transition F (x = δv, φ, ε).
        let mut f = M10::zeros();
        f.fixed_view_mut::<3, 3>(0, 3).copy_from(&skew(&f_n));
        f.fixed_view_mut::<3, 3>(3, 3).copy_from(&(-skew(&w_ie)));
        f.fixed_view_mut::<3, 3>(3, 6).copy_from(&(-c));
        f[(2, 9)] = 1.0;
        let phi = M10::identity() + f * dt + f * f * (0.5 * dt * dt);
        let mut q = M10::zeros();
        let qa = class.accel_noise_m_s2_sqrt_hz.powi(2) * dt;
        let qg = class.arw_rad_sqrt_s.powi(2) * dt;
        for i in 0..3 {
            q[(i, i)] = qa;
            q[(3 + i, 3 + i)] = qg;
        }
        p = phi * p * phi.transpose() + q;
        // Update with z = ṽ (the true velocity is 0): H = [I 0 0].
        let s = p.fixed_view::<3, 3>(0, 0).into_owned() + Matrix3::identity() * r;
        let Some(s_inv) = s.try_inverse() else {
            continue;
        };
        let pht = p.fixed_view::<10, 3>(0, 0).into_owned();
        let k = pht * s_inv;
        let x: SVector<f64, 10> = k * v;
        innov2 += v.dot(&(s_inv * v));
        n_upd += 1;
        let ikh = M10::identity() - k * SMatrix::<f64, 3, 10>::identity();
        p = ikh * p * ikh.transpose() + k * (Matrix3::identity() * r) * k.transpose();
        // Feedback: C_true = (I + [φ×]) C̃ with φ the error of C̃ (C̃ = (I − [φ×]) C).
        v -= x.fixed_rows::<3>(0);
        c = orthonormalize(&((Matrix3::identity() + skew(&x.fixed_rows::<3>(3).into_owned())) * c));
        bias += x.fixed_rows::<3>(6);
        accel_u += x[9];
    }
    FineAlignment {
        attitude: euler_from_dcm(&c),
        phi_sigma_rad: Vector3::new(p[(3, 3)], p[(4, 4)], p[(5, 5)]).map(f64::sqrt),
        gyro_bias_rad_s: bias,
        gyro_bias_sigma_rad_s: Vector3::new(p[(6, 6)], p[(7, 7)], p[(8, 8)]).map(f64::sqrt),
        zero_velocity_nis: innov2 / (3 * n_upd.max(1)) as f64,
    }
}

fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

fn orthonormalize(c: &Matrix3<f64>) -> Matrix3<f64> {
    // One step of C ← C (3I − CᵀC)/2 per update keeps C a rotation to rounding.
    c * (Matrix3::identity() * 3.0 - c.transpose() * c) * 0.5
}

/// The verdict of one diagnostic quantity against the class.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    Consistent,
    Suspicious,
    OutOfClass,
}

impl Verdict {
    pub fn as_str(self) -> &'static str {
        match self {
            Verdict::Consistent => "consistent",
            Verdict::Suspicious => "suspicious",
            Verdict::OutOfClass => "out of class",
        }
    }
    /// |x/σ| ≤ 3: consistent; ≤ 4: suspicious (two-sided p ≈ 6e-5); beyond: out of class.
    fn of_z(z: f64) -> Self {
        if z.abs() <= 3.0 {
            Verdict::Consistent
        } else if z.abs() <= 4.0 {
            Verdict::Suspicious
        } else {
            Verdict::OutOfClass
        }
    }
}

/// One estimated error with the σ its class predicts and the verdict.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct Check {
    pub value: f64,
    pub class_sigma: f64,
    pub verdict: Verdict,
}

impl Check {
    fn new(value: f64, class_sigma: f64) -> Self {
        Self {
            value,
            class_sigma,
            verdict: Verdict::of_z(value / class_sigma),
        }
    }
}

/// Express diagnostics of the IMU from one static interval (units in names: deg/h, µg).
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct Diagnostics {
    /// Gyrocompass latitude minus the known one, deg.
    pub latitude_error_deg: f64,
    /// Gyrocompass heading minus the reference azimuth, deg (None without one).
    pub heading_error_deg: Option<f64>,
    /// ν_U cos φ − ν_N sin φ = u δφ, deg/h.
    pub drift_latitude_deg_h: Check,
    /// Drift along the Earth's axis, |ω| − u, deg/h.
    pub drift_axis_deg_h: Check,
    /// East drift from the heading difference, −δψ u cos φ, deg/h.
    pub drift_east_deg_h: Option<Check>,
    /// The drift vector (E, N, U), deg/h (E 0 without a reference azimuth).
    pub drift_enu_deg_h: [f64; 3],
    /// The same in the body frame, deg/h.
    pub drift_body_deg_h: [f64; 3],
    /// |f| − γ: the accelerometer error along the vertical, µg.
    pub gravity_residual_ug: Check,
    /// Σ z² over the checks and its degrees of freedom.
    pub chi2: f64,
    pub dof: usize,
    /// The IMU's verdict from χ²: consistent up to the 99 % quantile,
    /// suspicious up to 99.99 %, out of class beyond.
    pub verdict: Verdict,
}

const DEG_H: f64 = std::f64::consts::PI / 180.0 / 3600.0;
const UG: f64 = 9.80665e-6;

/// Express diagnostics from the gyrocompass `gc` over `duration_s` at the known
/// latitude `lat_rad` / height, with a reference azimuth `ref_heading_rad` of
/// 1σ `ref_heading_sigma_rad` (the launch-marker baseline), for `class`.
pub fn diagnose(
    gc: &Gyrocompass,
    mean_f_b: &Vector3<f64>,
    duration_s: f64,
    lat_rad: f64,
    height_m: f64,
    reference_heading: Option<(f64, f64)>,
    class: &ImuClass,
) -> Diagnostics {
    let u = OMEGA_IE_RAD_S;
    let (sl, cl) = lat_rad.sin_cos();
    let dlat = gc.latitude_rad - lat_rad;
    let nu_perp = dlat * u;
    let nu_axis = gc.rate_norm_rad_s - u;
    // Drift σ predicted by the class for one axis: constant + instability +
    // the white noise of a `duration_s` mean (ARW/√T).
    let s_drift = (class.gyro_bias_rad_s.powi(2)
        + class.gyro_instability_rad_s.powi(2)
        + class.arw_rad_sqrt_s.powi(2) / duration_s.max(1.0))
    .sqrt();
    let east = reference_heading.map(|(h, s_ref)| {
        let dpsi = wrap_pi(gc.attitude.heading_rad - h);
        let nu_e = -dpsi * u * cl;
        // The reference's own error enters as σ_ref u cos φ.
        (
            dpsi,
            nu_e,
            (s_drift.powi(2) + (s_ref * u * cl).powi(2)).sqrt(),
        )
    });
    let nu_n = nu_axis * cl - nu_perp * sl;
    let nu_u = nu_axis * sl + nu_perp * cl;
    let nu_enu = Vector3::new(east.map_or(0.0, |e| e.1), nu_n, nu_u);
    let c_bn = dcm_from_euler(&gc.attitude);
    let nu_b = c_bn.transpose() * nu_enu;
    let gamma = gravity_enu_m_s2(lat_rad, height_m).norm();
    let s_g = (class.accel_bias_m_s2.powi(2)
        + class.accel_instability_m_s2.powi(2)
        + (class.accel_scale * gamma).powi(2)
        + class.accel_noise_m_s2_sqrt_hz.powi(2) / duration_s.max(1.0))
    .sqrt();
    let lat_c = Check::new(nu_perp / DEG_H, s_drift / DEG_H);
    let axis_c = Check::new(nu_axis / DEG_H, s_drift / DEG_H);
    let east_c = east.map(|e| Check::new(e.1 / DEG_H, e.2 / DEG_H));
    let grav_c = Check::new((mean_f_b.norm() - gamma) / UG, s_g / UG);
    let checks: Vec<&Check> = [Some(&lat_c), Some(&axis_c), east_c.as_ref(), Some(&grav_c)]
        .into_iter()
        .flatten()
        .collect();
    let chi2: f64 = checks
        .iter()
        .map(|c| (c.value / c.class_sigma).powi(2))
        .sum();
    let dof = checks.len();
    // χ² quantiles 0.99 and 0.9999 for 3 and 4 dof.
    let (q99, q9999) = if dof == 4 {
        (13.28, 23.51)
    } else {
        (11.34, 21.11)
    };
    let verdict = if chi2 <= q99 {
        Verdict::Consistent
    } else if chi2 <= q9999 {
        Verdict::Suspicious
    } else {
        Verdict::OutOfClass
    };
    Diagnostics {
        latitude_error_deg: dlat.to_degrees(),
        heading_error_deg: east.map(|e| e.0.to_degrees()),
        drift_latitude_deg_h: lat_c,
        drift_axis_deg_h: axis_c,
        drift_east_deg_h: east_c,
        drift_enu_deg_h: (nu_enu / DEG_H).into(),
        drift_body_deg_h: (nu_b / DEG_H).into(),
        gravity_residual_ug: grav_c,
        chi2,
        dof,
        verdict,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::earth::earth_rate_enu_rad_s;

    const LAT: f64 = 0.9075712110370514; // 52 deg

    /// Body rate and specific force at rest for attitude `e`, plus drift `nu_b`.
    fn at_rest(e: &Euler, nu_b: &Vector3<f64>, h_m: f64) -> (Vector3<f64>, Vector3<f64>) {
        let c = dcm_from_euler(e);
        let f = c.transpose() * -gravity_enu_m_s2(LAT, h_m);
        let w = c.transpose() * earth_rate_enu_rad_s(LAT) + nu_b;
        (f, w)
    }

    fn static_bins(f: &Vector3<f64>, w: &Vector3<f64>, secs: usize) -> Vec<Bin> {
        (0..secs)
            .map(|k| Bin {
                first_ns: k as u64 * 1_000_000_000,
                last_ns: (k as u64 + 1) * 1_000_000_000,
                dt_s: 1.0,
                dtheta_rad: *w,
                dv_m_s: *f,
                n: 1,
                f_norm_std_m_s2: 0.0,
                w_norm_std_rad_s: 0.0,
            })
            .collect()
    }

    #[test]
    fn gyrocompass_is_exact_for_a_perfect_imu() {
        let e = Euler {
            heading_rad: 2.3,
            pitch_rad: 0.05,
            roll_rad: -2.0,
        };
        let (f, w) = at_rest(&e, &Vector3::zeros(), 300.0);
        let gc = gyrocompass(&f, &w, LAT, 300.0);
        // Exact model in, exact attitude out: rounding only (1e-12 rad).
        assert!(
            (gc.attitude.heading_rad - e.heading_rad).abs() < 1e-10,
            "{gc:?}"
        );
        assert!((gc.attitude.pitch_rad - e.pitch_rad).abs() < 1e-12);
        assert!((gc.attitude.roll_rad - e.roll_rad).abs() < 1e-12);
        assert!((gc.latitude_rad - LAT).abs() < 1e-10);
    }

    #[test]
    fn drift_errors_follow_the_express_formulas_and_are_recovered() {
        // Drift 0.05 deg/h east, −0.03 north, 0.04 up (ENU) on a tilted body.
        let e = Euler {
            heading_rad: 0.7,
            pitch_rad: -0.02,
            roll_rad: 0.4,
        };
        let nu_n = Vector3::new(0.05, -0.03, 0.04) * DEG_H;
        let c = dcm_from_euler(&e);
        let (f, w) = at_rest(&e, &(c.transpose() * nu_n), 100.0);
        let gc = gyrocompass(&f, &w, LAT, 100.0);
        let u = OMEGA_IE_RAD_S;
        let (s, co) = LAT.sin_cos();
        // δφ = (ν_U cos φ − ν_N sin φ)/u and δψ = −ν_E/(u cos φ) to first order:
        // second-order terms are (ν/u)² ≈ 1e-5 of them.
        let dlat = (nu_n.z * co - nu_n.y * s) / u;
        assert!(
            ((gc.latitude_rad - LAT) / dlat - 1.0).abs() < 1e-2,
            "{gc:?}"
        );
        let dpsi = -nu_n.x / (u * co);
        assert!((wrap_pi(gc.attitude.heading_rad - e.heading_rad) / dpsi - 1.0).abs() < 1e-2);
        let d = diagnose(
            &gc,
            &f,
            900.0,
            LAT,
            100.0,
            Some((e.heading_rad, 0.0)),
            &ImuClass::datasheet(),
        );
        for (est, truth) in d.drift_enu_deg_h.iter().zip(nu_n.iter()) {
            assert!((est - truth / DEG_H).abs() < 1e-3, "{d:?}");
        }
        let body = c.transpose() * nu_n / DEG_H;
        for (est, truth) in d.drift_body_deg_h.iter().zip(body.iter()) {
            assert!((est - truth).abs() < 1e-3, "{d:?}");
        }
        // 0.05 deg/h against the 0.05 class: every check consistent.
        assert_eq!(d.verdict, Verdict::Consistent, "{d:?}");
    }

    #[test]
    fn an_imu_far_out_of_class_is_flagged() {
        let e = Euler {
            heading_rad: 4.0,
            pitch_rad: 0.01,
            roll_rad: 1.0,
        };
        // 0.5 deg/h on every axis: 10σ of the 0.05 deg/h class.
        let (f, w) = at_rest(&e, &Vector3::repeat(0.5 * DEG_H), 100.0);
        let gc = gyrocompass(&f, &w, LAT, 100.0);
        let d = diagnose(
            &gc,
            &f,
            900.0,
            LAT,
            100.0,
            Some((e.heading_rad, 0.006)),
            &ImuClass::datasheet(),
        );
        assert_eq!(d.verdict, Verdict::OutOfClass, "{d:?}");
        // And a 1000 µg vertical accelerometer error alone (7σ of the 141 µg class).
        let (f, w) = at_rest(&e, &Vector3::zeros(), 100.0);
        let f2 = f * (1.0 + 1000.0 * UG / f.norm());
        let d = diagnose(
            &gyrocompass(&f2, &w, LAT, 100.0),
            &f2,
            900.0,
            LAT,
            100.0,
            None,
            &ImuClass::datasheet(),
        );
        assert_eq!(d.gravity_residual_ug.verdict, Verdict::OutOfClass, "{d:?}");
    }

    #[test]
    fn kalman_fine_alignment_corrects_a_coarse_tilt_and_keeps_a_good_one() {
        let e = Euler {
            heading_rad: 1.0,
            pitch_rad: 0.03,
            roll_rad: 0.5,
        };
        let (f, w) = at_rest(&e, &Vector3::zeros(), 100.0);
        let bins = static_bins(&f, &w, 600);
        let class = ImuClass::datasheet();
        // Start 0.05 deg off in roll and pitch: 600 s of zero velocity level it
        // (the tilt is observed through δv̇ = f × φ within a Schuler-damped few
        // tens of seconds) to 1e-5 deg; the heading is left to its prior.
        let start = Euler {
            roll_rad: e.roll_rad + 0.05f64.to_radians(),
            pitch_rad: e.pitch_rad - 0.05f64.to_radians(),
            ..e
        };
        let fa = fine_align(&bins, &start, LAT, 100.0, &class, 1e-3, 0.006);
        assert!(
            (fa.attitude.roll_rad - e.roll_rad).to_degrees().abs() < 1e-4,
            "{fa:?}"
        );
        assert!(
            (fa.attitude.pitch_rad - e.pitch_rad).to_degrees().abs() < 1e-4,
            "{fa:?}"
        );
        // From the exact attitude it stays exact.
        let fa = fine_align(&bins, &e, LAT, 100.0, &class, 1e-4, 0.006);
        assert!((fa.attitude.roll_rad - e.roll_rad).to_degrees().abs() < 1e-5);
        assert!((fa.attitude.pitch_rad - e.pitch_rad).to_degrees().abs() < 1e-5);
        assert!(
            wrap_pi(fa.attitude.heading_rad - e.heading_rad)
                .to_degrees()
                .abs()
                < 1e-3
        );
    }
}
