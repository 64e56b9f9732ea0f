//! Shared by the benchmarks: a tool moving at about 3 m/s.

use nalgebra::Vector3;
use pignav::earth::Geodetic;
use pignav::earth::attitude::{Euler, quat_from_euler};
use pignav::ins::NavState;

/// At 52° N, 3 m/s north-east-ish, heading 0.35 rad, pitch 0.01 rad, the
/// given roll.
pub fn moving_state(roll_rad: f64) -> NavState {
    NavState {
        t_ns: 0,
        pos: Geodetic::from_deg(52.0, 48.0, 100.0),
        vel_enu_m_s: Vector3::new(1.0, 2.8, 0.02),
        att: quat_from_euler(&Euler {
            heading_rad: 0.35,
            pitch_rad: 0.01,
            roll_rad,
        }),
    }
}
