//! Strapdown inertial navigation in the local ENU frame, forward and backward
//! in time. Attitude is a unit quaternion (no Euler singularity at pitch ±90°).
//!
//! One step integrates one IMU sample (raw increments Δθ = ∫ω_ib^b dt and
//! Δv = ∫f^b dt over [t_{k-1}, t_k]):
//! - body rotation vector with the two-sample coning correction
//!   φ_k = Δθ_k + (1/12) Δθ_{k-1} × Δθ_k (Titterton & Weston eq. 11.27; Savage 1998);
//! - specific-force velocity increment with rotation and two-sample sculling
//!   corrections Δv_k + ½ Δθ_k × Δv_k + (1/12)(Δθ_{k-1} × Δv_k + Δv_{k-1} × Δθ_k)
//!   (Savage 1998 eq. 25 in its two-sample form);
//! - nav-frame rotation ζ = (ω_ie + ω_en) Δt at mid-interval,
//!   Δv^n = (I − ½[ζ×]) C_b^n(k−1) Δv^b plus (g − (2ω_ie + ω_en) × v) Δt (Groves eq. 5.53);
//! - position by the mid-interval velocity and radii (second order);
//! - the mid-interval quantities by one predictor–corrector pass.
//!
//! The backward step inverts the forward one for the same two samples, so a
//! forward-then-backward run returns to its start to rounding. The vertical
//! channel is free (undamped), as the mission brief asks.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use crate::earth::{
    self, Geodetic, earth_rate_enu_rad_s, geodetic_rate, gravity_enu_m_s2, transport_rate_enu_rad_s,
};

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
pub fn compensate(prev: Option<&ImuIncrement>, cur: &ImuIncrement) -> (Vector3<f64>, Vector3<f64>) {
    let (a, v) = (cur.dtheta_rad, cur.dv_m_s);
    let mut phi = a;
    let mut dv = v + 0.5 * a.cross(&v);
    if let Some(p) = prev {
        phi += p.dtheta_rad.cross(&a) / 12.0;
        dv += (p.dtheta_rad.cross(&v) + p.dv_m_s.cross(&a)) / 12.0;
    }
    (phi, dv)
}

fn rot(v: Vector3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_scaled_axis(v)
}

fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    v.cross_matrix()
}

/// Mid-interval nav-frame quantities between two states.
struct Mid {
    zeta: Vector3<f64>,
    /// g − (2ω_ie + ω_en) × v at mid-interval, m/s².
    accel_m_s2: Vector3<f64>,
    vel: Vector3<f64>,
    pos: Geodetic,
}

fn midpoint(a: &NavState, b_pos: &Geodetic, b_vel: &Vector3<f64>, dt_s: f64) -> Mid {
    let vel = 0.5 * (a.vel_enu_m_s + b_vel);
    let pos = Geodetic {
        lat_rad: 0.5 * (a.pos.lat_rad + b_pos.lat_rad),
        lon_rad: 0.5 * (a.pos.lon_rad + b_pos.lon_rad),
        height_m: 0.5 * (a.pos.height_m + b_pos.height_m),
    };
    let w_ie = earth_rate_enu_rad_s(pos.lat_rad);
    let w_en = transport_rate_enu_rad_s(&pos, &vel);
    Mid {
        zeta: (w_ie + w_en) * dt_s,
        accel_m_s2: gravity_enu_m_s2(pos.lat_rad, pos.height_m) - (2.0 * w_ie + w_en).cross(&vel),
        vel,
        pos,
    }
}

fn advance_pos(p: &Geodetic, mid: &Mid, dt_s: f64) -> Geodetic {
    let r = geodetic_rate(&mid.pos, &mid.vel) * dt_s;
    Geodetic {
        lat_rad: p.lat_rad + r.x,
        lon_rad: p.lon_rad + r.y,
        height_m: p.height_m + r.z,
    }
}

/// Number of predictor–corrector passes for the mid-interval quantities.
const PASSES: usize = 2;

/// Forward step: state at t_{k−1} and sample k (with sample k−1 for the
/// coning/sculling terms) → state at t_k.
pub fn step_forward(s: &NavState, prev: Option<&ImuIncrement>, cur: &ImuIncrement) -> NavState {
    let (phi, dv_b) = compensate(prev, cur);
    let dt = cur.dt_s;
    let c0 = s.dcm();
    let mut pos = s.pos;
    let mut vel = s.vel_enu_m_s;
    let mut zeta = Vector3::zeros();
    // Predictor: mid quantities from the start state; corrector: from the prediction.
    for pass in 0..PASSES {
        let mid = if pass == 0 {
            midpoint(s, &s.pos, &s.vel_enu_m_s, dt)
        } else {
            midpoint(s, &pos, &vel, dt)
        };
        let dv_n = (Matrix3::identity() - 0.5 * skew(&mid.zeta)) * c0 * dv_b;
        vel = s.vel_enu_m_s + dv_n + mid.accel_m_s2 * dt;
        let mid = midpoint(s, &pos, &vel, dt);
        pos = advance_pos(&s.pos, &mid, dt);
        zeta = mid.zeta;
    }
    let att = rot(-zeta) * s.att * rot(phi);
    NavState {
        t_ns: cur.t_ns,
        pos,
        vel_enu_m_s: vel,
        att: UnitQuaternion::new_normalize(att.into_inner()),
    }
}

/// Backward step: state at t_k and sample k (with sample k−1, as the forward
/// step used it) → state at t_{k−1}. The inverse of `step_forward`.
pub fn step_backward(s: &NavState, prev: Option<&ImuIncrement>, cur: &ImuIncrement) -> NavState {
    let (phi, dv_b) = compensate(prev, cur);
    let dt = cur.dt_s;
    let t_prev = cur.t_ns.saturating_sub((dt * 1e9).round() as u64);
    // Fixed-point iteration on the start state (pos0, vel0, att0) so that the
    // forward equations map it onto `s`.
    let mut start = NavState { t_ns: t_prev, ..*s };
    for _ in 0..PASSES + 1 {
        let mid = midpoint(&start, &s.pos, &s.vel_enu_m_s, dt);
        let att0 = rot(mid.zeta) * s.att * rot(-phi);
        let c0 = *att0.to_rotation_matrix().matrix();
        let dv_n = (Matrix3::identity() - 0.5 * skew(&mid.zeta)) * c0 * dv_b;
        let vel0 = s.vel_enu_m_s - dv_n - mid.accel_m_s2 * dt;
        let r = geodetic_rate(&mid.pos, &mid.vel) * dt;
        start = NavState {
            t_ns: t_prev,
            pos: Geodetic {
                lat_rad: s.pos.lat_rad - r.x,
                lon_rad: s.pos.lon_rad - r.y,
                height_m: s.pos.height_m - r.z,
            },
            vel_enu_m_s: vel0,
            att: UnitQuaternion::new_normalize(att0.into_inner()),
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
