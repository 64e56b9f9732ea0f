//! Exploration of the forward filter on a simulated run (not the product
//! path): `cargo run --release --example forward_filter -- DIR` with DIR from
//! `pignav simulate`. Starts from the truth at departure with alignment-sized
//! uncertainty, aids with odometer + NHC, zero velocity and markers, and
//! prints the error against truth.
use std::collections::BTreeMap;

use nalgebra::Vector3;
use pignav::earth::{Geodetic, enu_from};
use pignav::filter::ekf::{Direction, Ekf, FilterConfig};
use pignav::filter::model::{SensorClass, initial_variances};
use pignav::ins::{ImuIncrement, NavState};
use pignav::io::{IndexedMessages, Order};
use pignav::markers::{MarkerKind, Survey};
use pignav::msg;

fn nav(t: &msg::NavState) -> NavState {
    let v = t.velocity_enu.unwrap_or_default();
    let q = t.orientation.unwrap_or_default();
    NavState {
        t_ns: t.timestamp_ns,
        pos: Geodetic::from_deg(t.latitude_deg, t.longitude_deg, t.height_m),
        vel_enu_m_s: Vector3::new(v.x, v.y, v.z),
        att: nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q.w, q.x, q.y, q.z)),
    }
}

fn main() -> anyhow::Result<()> {
    let dir = std::path::PathBuf::from(std::env::args().nth(1).expect("DIR"));
    let survey = Survey::read_path(&dir.join("markers.csv"))?;
    let truth: Vec<msg::NavState> = IndexedMessages::open(&dir.join("truth.mcap"), &["/truth/nav"], None, Order::Forward)?
        .map(|m| m.and_then(|m| m.decode()))
        .collect::<anyhow::Result<_>>()?;
    let dep = truth.iter().position(|t| t.distance_m > 0.0).unwrap().saturating_sub(1);
    let t0 = truth[dep].timestamp_ns;
    let class = SensorClass::default();
    let p0 = initial_variances(
        &class,
        Vector3::new(0.1, 0.1, 0.15),
        0.001,
        Vector3::new(0.01f64.to_radians(), 0.01f64.to_radians(), 0.3f64.to_radians()),
    );
    let mut ekf = Ekf::new(nav(&truth[dep]), &p0, Direction::Forward, FilterConfig::default()).unwrap();
    let mut prev: Option<ImuIncrement> = None;
    let mut last_ticks: Option<Vec<i64>> = None;
    let mut odo_count = 0;
    let mut window: Vec<i64> = vec![];
    let mut still = 0;
    let mut ti = dep;
    let mut errs: Vec<(f64, f64, f64)> = vec![];
    let mut rejected = 0;
    let passes: BTreeMap<u64, String> = BTreeMap::new();
    let _ = passes;
    for m in IndexedMessages::open(&dir.join("run.mcap"), &["/imu", "/odometer", "/marker_pass"], Some((t0 + 1, u64::MAX)), Order::Forward)? {
        let m = m?;
        match m.channel.topic.as_str() {
            "/imu" => {
                let s: msg::ImuSample = m.decode()?;
                let cur = ImuIncrement {
                    t_ns: s.timestamp_ns,
                    dt_s: s.interval_ns as f64 * 1e-9,
                    dtheta_rad: s.delta_angle.as_ref().unwrap().into(),
                    dv_m_s: s.delta_velocity.as_ref().unwrap().into(),
                };
                ekf.propagate(prev.as_ref(), &cur)?;
                prev = Some(cur);
                while ti + 1 < truth.len() && truth[ti + 1].timestamp_ns <= ekf.state.t_ns {
                    ti += 1;
                    if truth[ti].timestamp_ns == ekf.state.t_ns {
                        let d = enu_from(&nav(&truth[ti]).pos, &ekf.state.pos);
                        errs.push((truth[ti].distance_m, d.x.hypot(d.y), d.z.abs()));
                    }
                }
            }
            "/odometer" => {
                let s: msg::OdometerSample = m.decode()?;
                let Some(l) = &last_ticks else {
                    last_ticks = Some(s.ticks.clone());
                    window = s.ticks;
                    continue;
                };
                let _ = l;
                odo_count += 1;
                last_ticks = Some(s.ticks.clone());
                if odo_count % 10 != 0 {
                    continue;
                }
                let inc: Vec<i64> = s.ticks.iter().zip(&window).map(|(a, b)| a - b).collect();
                window = s.ticks;
                // Exclude a wheel far below the others (stuck or slipping).
                let max = *inc.iter().max().unwrap();
                let good: Vec<i64> = inc.iter().copied().filter(|&d| (d as f64) >= 0.8 * max as f64 - 2.0).collect();
                let ds = good.iter().sum::<i64>() as f64 / good.len() as f64 * 0.003;
                if max == 0 {
                    still += 1;
                } else {
                    still = 0;
                }
                if still >= 2 {
                    ekf.update_zero_velocity()?;
                } else {
                    ekf.update_odometer(ds, 0.003 / 6f64.sqrt() / (good.len() as f64).sqrt() + 0.002 * ds)?;
                }
            }
            "/marker_pass" => {
                let p: msg::MarkerPass = m.decode()?;
                let Some(mk) = survey.get(&p.marker_id) else { continue };
                if mk.kind != MarkerKind::Marker {
                    continue;
                }
                let fix = Geodetic::from_deg(mk.latitude_deg, mk.longitude_deg, mk.height_m);
                let inn = ekf.update_position(
                    &fix,
                    &Vector3::new(mk.sigma_horizontal_m, mk.sigma_horizontal_m, mk.sigma_vertical_m),
                    ekf.state.vel_enu_m_s.norm() * 0.05,
                )?;
                if !inn.accepted {
                    rejected += 1;
                }
                println!(
                    "marker {} at {:.0} m: residual {:?} nis {:.1} {}",
                    p.marker_id,
                    ekf.distance_m,
                    inn.y.iter().map(|x| format!("{x:.3}")).collect::<Vec<_>>(),
                    inn.nis,
                    if inn.accepted { "used" } else { "REJECTED" }
                );
            }
            _ => {}
        }
    }
    let mut h: Vec<f64> = errs.iter().map(|e| e.1).collect();
    let mut v: Vec<f64> = errs.iter().map(|e| e.2).collect();
    let ph = pignav::report::evaluate::Percentiles::of(&mut h);
    let pv = pignav::report::evaluate::Percentiles::of(&mut v);
    println!("forward filter: {} points; horizontal {ph:?}; vertical {pv:?}; rejected markers {rejected}", errs.len());
    println!(
        "estimated gyro bias {:?} deg/h, accel bias {:?} ug, odo scale {:.5}",
        (ekf.gyro_bias_rad_s + ekf.gyro_gm_rad_s).map(|x| x.to_degrees() * 3600.0),
        (ekf.accel_bias_m_s2 + ekf.accel_gm_m_s2).map(|x| x / 9.80665e-6),
        ekf.odo_scale
    );
    Ok(())
}
