//! The strapdown mechanization against simulator truth on perfect data
//! (`SimConfig { perfect: true }`): free inertial from the true state at
//! departure through every route feature, the U-shaped vertical crossing
//! included, and forward-then-backward reversibility.

use pignav::earth::Geodetic;
use pignav::earth::attitude::{Euler, quat_from_euler};
use pignav::ins::{
    self, ImuIncrement, NavState, Strapdown, attitude_difference_rad, position_difference_m,
};
use pignav::msg;
use pignav::sim::{SimConfig, SimEvent, Simulator};

fn state_of(t: &msg::NavState) -> NavState {
    let v = t.velocity_enu.unwrap_or_default();
    let q = t.orientation.unwrap_or_default();
    let att =
        nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q.w, q.x, q.y, q.z));
    // The quaternion and the Euler angles of the truth must agree.
    let from_euler = quat_from_euler(&Euler {
        heading_rad: t.heading_deg.to_radians(),
        pitch_rad: t.pitch_deg.to_radians(),
        roll_rad: t.roll_deg.to_radians(),
    });
    assert!(attitude_difference_rad(&att, &from_euler) < 1e-6 || t.pitch_deg.abs() > 89.9);
    NavState {
        t_ns: t.timestamp_ns,
        pos: Geodetic::from_deg(t.latitude_deg, t.longitude_deg, t.height_m),
        vel_enu_m_s: nalgebra::Vector3::new(v.x, v.y, v.z),
        att,
    }
}

fn increment(s: &msg::ImuSample) -> ImuIncrement {
    ImuIncrement {
        t_ns: s.timestamp_ns,
        dt_s: s.interval_ns as f64 * 1e-9,
        dtheta_rad: s.delta_angle.as_ref().unwrap().into(),
        dv_m_s: s.delta_velocity.as_ref().unwrap().into(),
    }
}

/// Runs a perfect simulation, starting the mechanization from the true state
/// at the first motion and calling `check(ins_state, truth, seconds_moving)`
/// at every truth epoch; returns the IMU samples integrated.
fn free_inertial(
    length_km: f64,
    mut check: impl FnMut(&NavState, &msg::NavState, f64),
) -> Vec<ImuIncrement> {
    let cfg = SimConfig {
        length_km,
        perfect: true,
        ..SimConfig::default()
    };
    let mut sim = Simulator::new(&cfg).unwrap();
    let mut sd: Option<Strapdown> = None;
    let mut last_truth: Option<msg::NavState> = None;
    let mut pending: Vec<ImuIncrement> = Vec::new();
    let mut samples = Vec::new();
    let mut t_start = 0u64;
    while let Some(ev) = sim.next_event() {
        match ev {
            SimEvent::Imu(s) => pending.push(increment(&s)),
            SimEvent::Truth(t) => {
                match &mut sd {
                    None => {
                        // Start at the last truth epoch at rest before motion.
                        if t.distance_m > 0.0 {
                            let start = last_truth.take().expect("truth before departure");
                            t_start = start.timestamp_ns;
                            let mut s = Strapdown::new(state_of(&start));
                            for p in pending.drain(..).filter(|p| p.t_ns > t_start) {
                                s.forward(&p);
                                samples.push(p);
                            }
                            sd = Some(s);
                        } else {
                            pending.retain(|p| p.t_ns > t.timestamp_ns);
                            last_truth = Some(t);
                            continue;
                        }
                    }
                    Some(s) => {
                        for p in pending.drain(..) {
                            s.forward(&p);
                            samples.push(p);
                        }
                    }
                }
                let s = sd.as_ref().unwrap();
                assert_eq!(s.state.t_ns, t.timestamp_ns, "truth on the IMU time grid");
                check(&s.state, &t, (t.timestamp_ns - t_start) as f64 * 1e-9);
            }
            _ => {}
        }
    }
    samples
}

#[test]
fn free_inertial_follows_perfect_truth_for_an_hour() {
    let (mut max_h, mut max_v, mut max_att) = (0.0f64, 0.0f64, 0.0f64);
    let mut max_pitch = 0.0f64;
    let mut moving_s = 0.0;
    free_inertial(11.0, |s, t, secs| {
        let truth = state_of(t);
        let (h, v) = position_difference_m(&truth.pos, &s.pos);
        assert!(
            h.is_finite() && v.is_finite(),
            "NaN at t={} ns",
            t.timestamp_ns
        );
        if secs <= 3600.0 {
            max_h = max_h.max(h);
            max_att = max_att.max(attitude_difference_rad(&truth.att, &s.att).to_degrees());
        }
        if secs <= 1800.0 {
            max_v = max_v.max(v);
        }
        max_pitch = max_pitch.max(t.pitch_deg.abs());
        moving_s = secs;
    });
    assert!(
        moving_s >= 3600.0,
        "the run must give an hour of motion, gave {moving_s} s"
    );
    assert!(max_pitch > 89.999, "the route passes the vertical crossing");
    // Issue thresholds: 0.1 m horizontal over 1 h, 0.1 m vertical over 30 min, 0.001 deg.
    eprintln!("max horizontal {max_h:.4} m, vertical {max_v:.4} m, attitude {max_att:.6} deg");
    assert!(max_h < 0.1, "horizontal {max_h} m");
    assert!(max_v < 0.1, "vertical {max_v} m");
    assert!(max_att < 0.001, "attitude {max_att} deg");
}

#[test]
fn forward_then_backward_over_thirty_minutes_returns_to_the_start() {
    let mut start: Option<NavState> = None;
    let mut end: Option<NavState> = None;
    let samples = free_inertial(6.0, |s, t, secs| {
        if start.is_none() {
            start = Some(state_of(t));
        }
        if secs <= 1800.0 {
            end = Some(*s);
        }
    });
    let (start, end) = (start.unwrap(), end.unwrap());
    let used: Vec<&ImuIncrement> = samples.iter().filter(|p| p.t_ns <= end.t_ns).collect();
    let mut s = end;
    for k in (0..used.len()).rev() {
        s = ins::step_backward(&s, k.checked_sub(1).map(|j| used[j]), used[k]);
    }
    let (h, v) = position_difference_m(&start.pos, &s.pos);
    let da = attitude_difference_rad(&start.att, &s.att).to_degrees();
    eprintln!("round trip: {h:.2e} m horizontal, {v:.2e} m vertical, {da:.2e} deg");
    // Issue thresholds: 1 cm and 1e-5 deg.
    assert!(h < 0.01 && v < 0.01, "{h} {v}");
    assert!(da < 1e-5, "{da}");
}
