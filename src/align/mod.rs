//! Initial alignment in the launch trap. This is the basic alignment of the
//! strapdown issue: levelling from the mean specific force of a quiet window,
//! heading from the launch-marker baseline; [`trap`] finds the quiet
//! interval, [`fine`] gyrocompasses, fine-aligns and diagnoses the IMU on it
//! (issue 4).

pub mod fine;
pub mod launch;
pub mod trap;

use nalgebra::Vector3;

use crate::earth::attitude::{Euler, dcm_from_euler};
use crate::earth::{Geodetic, enu_from, gravity_enu_m_s2};

/// Length of the quiet window before departure used for levelling, s.
pub const QUIET_WINDOW_S: u64 = 600;

/// Roll and pitch (rad) of a body at rest from its mean specific force.
/// At rest f^b = C_n^b (0, 0, g) = g (sin p, sin r cos p, cos r cos p)
/// in the contract's FLU/ENU convention (Titterton & Weston eq. 10.9, adapted).
pub fn level(mean_specific_force_b: &Vector3<f64>) -> (f64, f64) {
    let f = mean_specific_force_b;
    let roll_rad = f.y.atan2(f.z);
    let pitch_rad = f.x.atan2(f.y.hypot(f.z));
    (roll_rad, pitch_rad)
}

/// Azimuth of the baseline from `start` to `end`, rad clockwise from true north.
pub fn baseline_heading_rad(start: &Geodetic, end: &Geodetic) -> f64 {
    let d = enu_from(start, end);
    d.x.atan2(d.y).rem_euclid(std::f64::consts::TAU)
}

/// The basic alignment's attitude at rest at `pos` with a known heading.
/// At rest f^n = −g^n, which leans north by g_N/γ (about 1e-7 rad at 100 m,
/// Groves eq. 2.140); left out, that tilt alone would drive a Schuler
/// oscillation of R·1e-7 ≈ 0.6 m. With u = f^n/|f^n| and C^T u = f^b/|f^b|,
/// C^T e_z = f̂^b − C^T (u − e_z): levelling by fixed-point iteration on that
/// (|u − e_z| ~ 1e-7, so two passes converge to rounding; we run three).
pub fn basic_attitude(
    mean_specific_force_b: &Vector3<f64>,
    heading_rad: f64,
    pos: &Geodetic,
) -> Euler {
    let u = -gravity_enu_m_s2(pos.lat_rad, pos.height_m).normalize();
    let f_b = mean_specific_force_b.normalize();
    let (mut roll_rad, mut pitch_rad) = level(&f_b);
    for _ in 0..3 {
        let c = dcm_from_euler(&Euler {
            heading_rad,
            pitch_rad,
            roll_rad,
        });
        (roll_rad, pitch_rad) = level(&(f_b - c.transpose() * (u - Vector3::z())));
    }
    Euler {
        heading_rad,
        pitch_rad,
        roll_rad,
    }
}

/// Running sums of the specific-force increments in one-second bins, so the
/// mean over the last `QUIET_WINDOW_S` seconds is available whenever departure
/// is detected, in bounded memory.
#[derive(Clone, Debug)]
pub struct QuietWindow {
    bins: std::collections::VecDeque<(u64, Vector3<f64>, f64)>,
}

impl Default for QuietWindow {
    fn default() -> Self {
        Self::new()
    }
}

impl QuietWindow {
    pub fn new() -> Self {
        Self {
            bins: std::collections::VecDeque::with_capacity(QUIET_WINDOW_S as usize + 2),
        }
    }

    /// Adds one sample's velocity increment (m/s) over `dt_s` ending at `t_ns`.
    pub fn add(&mut self, t_ns: u64, dv_m_s: &Vector3<f64>, dt_s: f64) {
        let sec = t_ns / 1_000_000_000;
        match self.bins.back_mut() {
            Some(b) if b.0 == sec => {
                b.1 += dv_m_s;
                b.2 += dt_s;
            }
            _ => self.bins.push_back((sec, *dv_m_s, dt_s)),
        }
        while self.bins.len() > QUIET_WINDOW_S as usize + 1 {
            self.bins.pop_front();
        }
    }

    /// Mean specific force (m/s²) over the bins ending at or before `end_ns`,
    /// and the seconds it covers.
    pub fn mean_until(&self, end_ns: u64) -> Option<(Vector3<f64>, f64)> {
        let end_sec = end_ns / 1_000_000_000;
        let (mut dv, mut dt) = (Vector3::zeros(), 0.0);
        for b in self
            .bins
            .iter()
            .filter(|b| b.0 + QUIET_WINDOW_S > end_sec && b.0 <= end_sec)
        {
            dv += b.1;
            dt += b.2;
        }
        (dt > 0.0).then(|| (dv / dt, dt))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn basic_attitude_is_exact_for_a_perfect_imu_at_rest() {
        // f^b = C_n^b (−g^n) including the north term: recovered to rounding.
        let pos = Geodetic::from_deg(52.0, 48.0, 300.0);
        let e = Euler {
            heading_rad: 4.0,
            pitch_rad: 0.02,
            roll_rad: -1.3,
        };
        let f_b = dcm_from_euler(&e).transpose() * -gravity_enu_m_s2(pos.lat_rad, pos.height_m);
        let a = basic_attitude(&f_b, e.heading_rad, &pos);
        let c = dcm_from_euler(&a);
        assert!((c - dcm_from_euler(&e)).norm() < 1e-12, "{a:?}");
    }

    #[test]
    fn levelling_inverts_the_rest_specific_force() {
        // f^b = C_n^b (0, 0, g) for any heading: levelling returns roll and pitch exactly.
        for &(r, p) in &[(0.0, 0.0), (0.3, -0.2), (-2.5, 1.2), (3.0, 0.01)] {
            let e = Euler {
                heading_rad: 1.1,
                pitch_rad: p,
                roll_rad: r,
            };
            let f_b = dcm_from_euler(&e).transpose() * Vector3::new(0.0, 0.0, 9.81);
            let (rr, pp) = level(&f_b);
            assert!((rr - r).abs() < 1e-14 && (pp - p).abs() < 1e-14);
        }
    }

    #[test]
    fn baseline_heading_points_along_the_trap() {
        let ls = Geodetic::from_deg(52.0, 48.0, 100.0);
        let east = crate::earth::geodetic_at_enu(&ls, &Vector3::new(25.0, 0.0, 0.0));
        assert!((baseline_heading_rad(&ls, &east) - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
        let sw = crate::earth::geodetic_at_enu(&ls, &Vector3::new(-10.0, -10.0, 0.0));
        assert!((baseline_heading_rad(&ls, &sw).to_degrees() - 225.0).abs() < 1e-6);
    }

    #[test]
    fn quiet_window_keeps_only_the_last_ten_minutes() {
        let mut w = QuietWindow::new();
        // 20 min at 10 Hz: the first 10 min read 1 m/s², the last 10 min 2 m/s².
        for k in 1..=12_000u64 {
            let a = if k <= 6_000 { 1.0 } else { 2.0 };
            w.add(k * 100_000_000, &Vector3::new(a * 0.1, 0.0, 0.0), 0.1);
        }
        let (mean, secs) = w.mean_until(1_200_000_000_000).unwrap();
        assert!((mean.x - 2.0).abs() < 1e-12, "{mean}");
        // One-second bins: the last (partial) bin holds one sample, so 599.1 s are covered.
        assert!((secs - 600.0).abs() <= 1.0, "{secs}");
        assert_eq!(w.bins.len(), QUIET_WINDOW_S as usize + 1);
    }
}
