//! Strapdown inertial navigation in the local ENU frame, forward and backward
//! in time. Attitude is a unit quaternion (no Euler singularity at pitch ±90°).
//!
//! One step integrates one IMU sample (raw increments Δθ = ∫ω_ib^b dt and
//! Δv = ∫f^b dt over [t_{k-1}, t_k]):
//! - body rotation vector with the two-sample coning correction
//!   φ_k = Δθ_k + (1/12) Δθ_{k-1} × Δθ_k (Titterton & Weston eq. 11.27; Savage 1998);
//! - specific-force velocity increment with rotation and two-sample sculling
//!   corrections Δv_k + ½ Δθ_k × Δv_k + (1/12)(Δθ_{k-1} × Δv_k + Δv_{k-1} × Δθ_k)
//!   (Savage 1998 eq. 25 in its two-sample form), plus the third-order
//!   rotation term (1/6) Δθ_k × (Δθ_k × Δv_k) (exact for a constant rate);
//! - nav-frame rotation ζ = (ω_ie + ω_en) Δt at mid-interval,
//!   Δv^n = (I − ½[ζ×]) C_b^n(k−1) Δv^b plus (g − (2ω_ie + ω_en) × v) Δt (Groves eq. 5.53);
//! - position by the mid-interval velocity and radii (second order);
//! - the mid-interval quantities by one predictor–corrector pass.
//!
//! The backward step inverts the forward one for the same two samples, so a
//! forward-then-backward run returns to its start to rounding. The vertical
//! channel is free (undamped), as the mission brief asks.

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

use crate::earth::{self, Geodetic};

/// One IMU sample: raw increments over `dt_s` ending at `t_ns`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ImuIncrement {
    pub t_ns: u64,
    pub dt_s: f64,
    pub dtheta_rad: Vector3<f64>,
    pub dv_m_s: Vector3<f64>,
}

/// Navigation state: geodetic position, ENU velocity, body-to-ENU attitude.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NavState {
    pub t_ns: u64,
    pub pos: Geodetic,
    pub vel_enu_m_s: Vector3<f64>,
    pub att: UnitQuaternion<f64>,
}

impl NavState {
    pub fn dcm(&self) -> Matrix3<f64> {
        *self.att.to_rotation_matrix().matrix()
    }
}

/// Coning-corrected body rotation vector and rotation/sculling-corrected
/// velocity increment of sample `cur`, using the sample before it.
#[inline]
pub fn compensate(prev: Option<&ImuIncrement>, cur: &ImuIncrement) -> (Vector3<f64>, Vector3<f64>) {
    let (a, v) = (cur.dtheta_rad, cur.dv_m_s);
    let mut phi = a;
    // Rotation compensation to third order: for a constant rate and body-fixed
    // specific force, ∫C(t) f dt = Δv + ½Δθ×Δv + (1/6)Δθ×(Δθ×Δv) exactly to
    // O(Δθ³); the third-order term matters in 3 D elbows at speed (ω ≈ 2 rad/s).
    let mut dv = v + 0.5 * a.cross(&v) + a.cross(&a.cross(&v)) / 6.0;
    if let Some(p) = prev {
        phi += p.dtheta_rad.cross(&a) / 12.0;
        dv += (p.dtheta_rad.cross(&v) + p.dv_m_s.cross(&a)) / 12.0;
    }
    (phi, dv)
}

/// Rotation vector → unit quaternion. For the small angles of one IMU
/// interval (|v| < 1e-3 rad) a series is used: the first omitted terms are
/// |v|⁶/46080 and |v|⁶/645120, below 1e-22, so it equals
/// `UnitQuaternion::from_scaled_axis` to rounding without sqrt, sin or cos.
#[inline]
fn rot(v: Vector3<f64>) -> UnitQuaternion<f64> {
    let t2 = v.norm_squared();
    if t2 < 1e-6 {
        // cos(θ/2) = 1 − θ²/8 + θ⁴/384; sin(θ/2)/θ = 1/2 − θ²/48 + θ⁴/3840.
        let w = 1.0 - t2 * (1.0 / 8.0 - t2 * (1.0 / 384.0));
        let k = 0.5 - t2 * (1.0 / 48.0 - t2 * (1.0 / 3840.0));
        UnitQuaternion::new_unchecked(Quaternion::new(w, k * v.x, k * v.y, k * v.z))
    } else {
        UnitQuaternion::from_scaled_axis(v)
    }
}

/// Renormalizes a quaternion that is unit to within rounding of a few
/// products: q (3 − |q|²)/2, the first-order Newton step for 1/|q|, whose
/// error is O((|q|² − 1)²) ≈ 1e-32, so no sqrt or division per step.
#[inline]
fn renormalize(q: UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    let q = q.into_inner();
    let n2 = q.norm_squared();
    if (n2 - 1.0).abs() < 1e-8 {
        UnitQuaternion::new_unchecked(q * (1.5 - 0.5 * n2))
    } else {
        UnitQuaternion::new_normalize(q)
    }
}

/// sin and cos of `lat + d` from those of `lat`, for the tiny latitude change
/// within one step (|d| < 1e-6 rad, i.e. 6 m): the series to d² is exact to
/// rounding (the omitted d³/6 < 2e-19); otherwise evaluated directly.
#[inline]
fn sin_cos_near(lat: f64, sin: f64, cos: f64, d: f64) -> (f64, f64) {
    if d.abs() < 1e-6 {
        let h = 0.5 * d * d;
        (sin + cos * d - sin * h, cos - sin * d - cos * h)
    } else {
        (lat + d).sin_cos()
    }
}

/// The position-dependent Earth terms at one (mid-interval) position, with
/// one sqrt and a few divisions; the same formulas as `crate::earth`
/// (WGS84 radii, Somigliana gravity with the height terms, Earth rate), with
/// sin/cos of latitude given.
#[derive(Clone, Copy)]
struct EarthAt {
    w_ie: Vector3<f64>,
    g: Vector3<f64>,
    /// 1/(M + h).
    inv_rm: f64,
    /// 1/(N + h).
    inv_rn: f64,
    /// tan φ/(N + h).
    tan_inv_rn: f64,
    /// 1/((N + h) cos φ).
    inv_rn_cos: f64,
}

impl EarthAt {
    #[inline]
    fn new(pos: Geodetic, sin: f64, cos: f64) -> Self {
        use crate::earth::{A_M, E2, F, GAMMA_E_M_S2, M_GRAV, OMEGA_IE_RAD_S, SOMIGLIANA_K};
        let s2 = sin * sin;
        let h = pos.height_m;
        // r = 1/√(1 − e² sin²φ): N = a r, M = a (1 − e²) r³.
        let r = 1.0 / (1.0 - E2 * s2).sqrt();
        let rn = A_M * r + h;
        let rm = A_M * (1.0 - E2) * (r * r * r) + h;
        let gamma = GAMMA_E_M_S2 * (1.0 + SOMIGLIANA_K * s2) * r;
        let g = gamma
            * (1.0 - 2.0 / A_M * (1.0 + F + M_GRAV - 2.0 * F * s2) * h + 3.0 * h * h / (A_M * A_M));
        let inv_rn = 1.0 / rn;
        let inv_rn_cos = 1.0 / (rn * cos);
        Self {
            w_ie: Vector3::new(0.0, OMEGA_IE_RAD_S * cos, OMEGA_IE_RAD_S * sin),
            g: Vector3::new(0.0, -8.08e-9 * h * (2.0 * sin * cos), -g),
            inv_rm: 1.0 / rm,
            inv_rn,
            tan_inv_rn: sin * inv_rn_cos,
            inv_rn_cos,
        }
    }

    /// The terms at the midpoint of `base` and `b` (lat, lon and height
    /// averaged), with sin/cos from those of `base.lat_rad`.
    #[inline]
    fn mid(base: &Geodetic, sin: f64, cos: f64, b: &Geodetic) -> Self {
        let pos = Geodetic {
            lat_rad: 0.5 * (base.lat_rad + b.lat_rad),
            lon_rad: 0.5 * (base.lon_rad + b.lon_rad),
            height_m: 0.5 * (base.height_m + b.height_m),
        };
        let (s, c) = sin_cos_near(base.lat_rad, sin, cos, pos.lat_rad - base.lat_rad);
        Self::new(pos, s, c)
    }

    /// ζ = (ω_ie + ω_en) Δt and g − (2ω_ie + ω_en) × v for the mid velocity `vel`.
    #[inline]
    fn rates(&self, vel: &Vector3<f64>, dt_s: f64) -> (Vector3<f64>, Vector3<f64>) {
        let w_en = Vector3::new(
            -vel.y * self.inv_rm,
            vel.x * self.inv_rn,
            vel.x * self.tan_inv_rn,
        );
        let zeta = (self.w_ie + w_en) * dt_s;
        let accel = self.g - (2.0 * self.w_ie + w_en).cross(vel);
        (zeta, accel)
    }

    /// Geodetic position change over `dt_s` at mid velocity `vel` (Groves eq. 2.111).
    #[inline]
    fn pos_increment(&self, vel: &Vector3<f64>, dt_s: f64) -> Vector3<f64> {
        Vector3::new(vel.y * self.inv_rm, vel.x * self.inv_rn_cos, vel.z) * dt_s
    }
}

/// (I − ½[ζ×]) u.
#[inline]
fn rotate_half_back(zeta: &Vector3<f64>, u: &Vector3<f64>) -> Vector3<f64> {
    u - 0.5 * zeta.cross(u)
}

/// Number of predictor–corrector passes for the mid-interval quantities.
const PASSES: usize = 2;

/// Forward step: state at t_{k−1} and sample k (with sample k−1 for the
/// coning/sculling terms) → state at t_k.
///
/// Each pass evaluates the Earth terms once at the mid position of the
/// pass (the start position in the predictor), and the velocity-dependent
/// rates twice (before and after the velocity update); sin/cos of the mid
/// latitude come from those of the start latitude by a series exact to
/// rounding, so one `sin_cos` per step.
pub fn step_forward(s: &NavState, prev: Option<&ImuIncrement>, cur: &ImuIncrement) -> NavState {
    let (phi, dv_b) = compensate(prev, cur);
    let dt = cur.dt_s;
    let (sin0, cos0) = s.pos.lat_rad.sin_cos();
    // C_b^n(k−1) Δv^b, the same in every pass.
    let u = s.att * dv_b;
    let mut pos = s.pos;
    let mut vel = s.vel_enu_m_s;
    let mut zeta = Vector3::zeros();
    // Predictor: mid quantities from the start state; corrector: from the prediction.
    for pass in 0..PASSES {
        let e = if pass == 0 {
            EarthAt::new(s.pos, sin0, cos0)
        } else {
            EarthAt::mid(&s.pos, sin0, cos0, &pos)
        };
        let mid_vel = 0.5 * (s.vel_enu_m_s + vel);
        let (z, accel) = e.rates(&mid_vel, dt);
        vel = s.vel_enu_m_s + rotate_half_back(&z, &u) + accel * dt;
        let mid_vel = 0.5 * (s.vel_enu_m_s + vel);
        let (z, _) = e.rates(&mid_vel, dt);
        let r = e.pos_increment(&mid_vel, dt);
        pos = Geodetic {
            lat_rad: s.pos.lat_rad + r.x,
            lon_rad: s.pos.lon_rad + r.y,
            height_m: s.pos.height_m + r.z,
        };
        zeta = z;
    }
    let att = rot(-zeta) * s.att * rot(phi);
    NavState {
        t_ns: cur.t_ns,
        pos,
        vel_enu_m_s: vel,
        att: renormalize(att),
    }
}

/// Backward step: state at t_k and sample k (with sample k−1, as the forward
/// step used it) → state at t_{k−1}. The inverse of `step_forward`, with the
/// same Earth-term formulas.
pub fn step_backward(s: &NavState, prev: Option<&ImuIncrement>, cur: &ImuIncrement) -> NavState {
    let (phi, dv_b) = compensate(prev, cur);
    let dt = cur.dt_s;
    let t_prev = cur.t_ns.saturating_sub((dt * 1e9).round() as u64);
    let (sin1, cos1) = s.pos.lat_rad.sin_cos();
    // C_b^n(k) with the body rotation undone, the same in every iteration.
    let att_b = s.att * rot(-phi);
    // Fixed-point iteration on the start state (pos0, vel0, att0) so that the
    // forward equations map it onto `s`.
    let mut start = NavState { t_ns: t_prev, ..*s };
    for it in 0..PASSES + 1 {
        let e = if it == 0 {
            EarthAt::new(s.pos, sin1, cos1)
        } else {
            EarthAt::mid(&s.pos, sin1, cos1, &start.pos)
        };
        let mid_vel = 0.5 * (start.vel_enu_m_s + s.vel_enu_m_s);
        let (zeta, accel) = e.rates(&mid_vel, dt);
        let att0 = rot(zeta) * att_b;
        let dv_n = rotate_half_back(&zeta, &(att0 * dv_b));
        let vel0 = s.vel_enu_m_s - dv_n - accel * dt;
        let r = e.pos_increment(&mid_vel, dt);
        start = NavState {
            t_ns: t_prev,
            pos: Geodetic {
                lat_rad: s.pos.lat_rad - r.x,
                lon_rad: s.pos.lon_rad - r.y,
                height_m: s.pos.height_m - r.z,
            },
            vel_enu_m_s: vel0,
            att: renormalize(att0),
        };
    }
    start
}

/// Runs the mechanization over a stream of samples, remembering the previous
/// one for the coning and sculling terms.
#[derive(Clone, Debug)]
pub struct Strapdown {
    pub state: NavState,
    prev: Option<ImuIncrement>,
    /// Path length integrated from |v| (trapezoid), m.
    pub distance_m: f64,
}

impl Strapdown {
    pub fn new(state: NavState) -> Self {
        Self {
            state,
            prev: None,
            distance_m: 0.0,
        }
    }

    /// Integrates one sample forward in time.
    pub fn forward(&mut self, cur: &ImuIncrement) {
        let v0 = self.state.vel_enu_m_s.norm();
        self.state = step_forward(&self.state, self.prev.as_ref(), cur);
        self.distance_m += 0.5 * (v0 + self.state.vel_enu_m_s.norm()) * cur.dt_s;
        self.prev = Some(*cur);
    }
}

/// Angle of the rotation between two attitudes, rad.
pub fn attitude_difference_rad(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    a.rotation_to(b).angle()
}

/// Horizontal and vertical distance between two positions, m (ENU at `a`).
pub fn position_difference_m(a: &Geodetic, b: &Geodetic) -> (f64, f64) {
    let d = earth::enu_from(a, b);
    (d.x.hypot(d.y), d.z.abs())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::earth::attitude::{Euler, quat_from_euler};
    use crate::earth::{earth_rate_enu_rad_s, gravity_enu_m_s2};

    /// Exact increments of a body at rest on the Earth (perfect IMU).
    fn stationary_sample(
        att: &UnitQuaternion<f64>,
        pos: &Geodetic,
        t_ns: u64,
        dt_s: f64,
    ) -> ImuIncrement {
        let cnb = att.inverse();
        ImuIncrement {
            t_ns,
            dt_s,
            dtheta_rad: cnb * earth_rate_enu_rad_s(pos.lat_rad) * dt_s,
            dv_m_s: cnb * -gravity_enu_m_s2(pos.lat_rad, pos.height_m) * dt_s,
        }
    }

    #[test]
    fn a_stationary_error_free_imu_stays_put_for_an_hour() {
        // Issue: within 0.01 m and 1e-6 deg after 1 h at 52 N.
        let pos = Geodetic::from_deg(52.0, 48.0, 100.0);
        let att = quat_from_euler(&Euler {
            heading_rad: 0.7,
            pitch_rad: 0.05,
            roll_rad: -0.1,
        });
        let start = NavState {
            t_ns: 0,
            pos,
            vel_enu_m_s: Vector3::zeros(),
            att,
        };
        let mut sd = Strapdown::new(start);
        let dt = 0.005;
        for k in 1..=(3600 * 200) {
            let smp = stationary_sample(&att, &pos, k * 5_000_000, dt);
            sd.forward(&smp);
        }
        let (h, v) = position_difference_m(&pos, &sd.state.pos);
        assert!(
            h < 0.01 && v < 0.01,
            "drift {h} m horizontal, {v} m vertical"
        );
        let da = attitude_difference_rad(&att, &sd.state.att).to_degrees();
        assert!(da < 1e-6, "attitude drift {da} deg");
    }

    #[test]
    fn forward_then_backward_returns_to_start() {
        // Rotating, accelerating samples (not a consistent trajectory: the
        // inversion property holds for any increments).
        let start = NavState {
            t_ns: 0,
            pos: Geodetic::from_deg(52.0, 48.0, 100.0),
            vel_enu_m_s: Vector3::new(1.0, 2.0, 0.1),
            att: quat_from_euler(&Euler {
                heading_rad: 1.0,
                pitch_rad: 1.5,
                roll_rad: 3.0,
            }),
        };
        let samples: Vec<ImuIncrement> = (1..=20_000u64)
            .map(|k| {
                let t = k as f64 * 0.005;
                ImuIncrement {
                    t_ns: k * 5_000_000,
                    dt_s: 0.005,
                    dtheta_rad: Vector3::new((0.3 * t).sin(), 0.2 * (0.7 * t).cos(), 0.1) * 0.005,
                    dv_m_s: Vector3::new(0.1 * (0.2 * t).sin(), 0.05, 9.81) * 0.005,
                }
            })
            .collect();
        let mut s = start;
        for k in 0..samples.len() {
            s = step_forward(&s, k.checked_sub(1).map(|j| &samples[j]), &samples[k]);
        }
        for k in (0..samples.len()).rev() {
            s = step_backward(&s, k.checked_sub(1).map(|j| &samples[j]), &samples[k]);
        }
        let (h, v) = position_difference_m(&start.pos, &s.pos);
        assert!(h < 1e-6 && v < 1e-6, "{h} {v}");
        assert!((s.vel_enu_m_s - start.vel_enu_m_s).norm() < 1e-9);
        assert!(attitude_difference_rad(&start.att, &s.att) < 1e-10);
        assert_eq!(s.t_ns, 0);
    }

    #[test]
    fn coning_term_matches_linear_rate_rotation_vector() {
        // For ω = a + b t the exact rotation vector over [0, h] is
        // Δθ + (h³/12) a × b (Bortz to second order); the two-sample form is exact for it.
        let (a, b, h) = (
            Vector3::new(0.3, -0.2, 0.1),
            Vector3::new(0.5, 0.4, -0.7),
            0.01,
        );
        let dth = |t0: f64| a * h + b * (h * h / 2.0 + t0 * h);
        let prev = ImuIncrement {
            dtheta_rad: dth(-h),
            ..Default::default()
        };
        let cur = ImuIncrement {
            dtheta_rad: dth(0.0),
            ..Default::default()
        };
        let (phi, _) = compensate(Some(&prev), &cur);
        let exact = dth(0.0) + a.cross(&b) * h.powi(3) / 12.0;
        assert!((phi - exact).norm() < 1e-15);
    }
}
