//! Exploration of the forward filter, the backward filter and their merge on a
//! simulated run (not the product path, which streams and spills; this holds
//! the forward solution in memory): `cargo run --release --example
//! smoother_explore -- DIR` with DIR from `pignav simulate --truth-rate-hz 10`.
//! The forward filter starts from the truth at departure with alignment-sized
//! uncertainty; the backward one from the forward final state with a large
//! covariance. Prints errors against truth for forward, backward and merged.
//!
//! The odometer goes through the product's wheel combiner and is applied when
//! the state reaches its time (in reverse file order the odometer sample of a
//! timestamp can precede its IMU sample); the backward filter gates markers
//! by the leave-one-out test against the forward prior, as `process` does.
//!
//! Debugging knobs (environment): `TRUTHEND` starts the backward filter from
//! the true end state; `NOMARKERS`, `NOODO` (no odometer at all), `NOZUPT`
//! switch measurements off; `NODEFER` applies odometer samples on arrival (the
//! session-1 "drift at stalls" was this timing slip); `NONHC` loosens the
//! lateral/vertical rows; `PRINT` prints errors every 30 s (`NEAR=<chainage
//! m>`: every 0.3 s within 15 m of it); `VERBOSE` prints every marker update;
//! `TRACEB=<n>` prints the backward filter's errors, sigmas and sensor
//! estimates every n truth epochs; `ODOTRACE=<t0>,<t1>` prints odometer
//! innovations between those state times (s).
use nalgebra::{UnitQuaternion, Vector3};
use pignav::earth::{Geodetic, enu_from};
use pignav::filter::ekf::{Direction, Ekf, FilterConfig, Gate};
use pignav::filter::model::{SensorClass, backward_initial_variances, initial_variances};
use pignav::ins::{ImuIncrement, NavState};
use pignav::io::{IndexedMessages, Order};
use pignav::markers::{MarkerKind, Survey};
use pignav::msg;
use pignav::odometer::WheelCombiner;
use pignav::report::evaluate::Percentiles;

fn nav(t: &msg::NavState) -> NavState {
    let v = t.velocity_enu.unwrap_or_default();
    let q = t.orientation.unwrap_or_default();
    NavState {
        t_ns: t.timestamp_ns,
        pos: Geodetic::from_deg(t.latitude_deg, t.longitude_deg, t.height_m),
        vel_enu_m_s: Vector3::new(v.x, v.y, v.z),
        att: UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q.w, q.x, q.y, q.z)),
    }
}

/// Runs one filter pass over the run in its direction of time; calls `at_epoch`
/// whenever the filter state reaches a truth epoch.
fn pass(
    dir: &std::path::Path,
    survey: &Survey,
    ekf: &mut Ekf,
    range: (u64, u64),
    epochs: &std::collections::BTreeSet<u64>,
    priors: &mut std::collections::BTreeMap<String, (NavState, f64, pignav::smooth::CovM)>,
    mut at_epoch: impl FnMut(&Ekf),
) -> anyhow::Result<usize> {
    let order = match ekf.direction {
        Direction::Forward => Order::Forward,
        Direction::Backward => Order::Reverse,
    };
    let mut pending: Option<ImuIncrement> = None;
    let mut comb = WheelCombiner::new(100_000_000, 0.003, 0.71);
    let mut turn = 0.0f64;
    let mut odo_wait: Option<msg::OdometerSample> = None;
    let mut rejected = 0;
    for m in IndexedMessages::open(
        &dir.join("run.mcap"),
        &["/imu", "/odometer", "/marker_pass"],
        Some(range),
        order,
    )? {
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
                match ekf.direction {
                    Direction::Forward => {
                        ekf.propagate(pending.as_ref(), &cur)?;
                        pending = Some(cur);
                    }
                    Direction::Backward => {
                        // Interval of `later` is integrated once its predecessor `cur` is known.
                        if let Some(later) = pending
                            && later.t_ns == ekf.state.t_ns
                        {
                            ekf.propagate(Some(&cur), &later)?;
                        }
                        pending = Some(cur);
                    }
                }
                turn += (cur.dtheta_rad.norm() - 7.3e-5 * cur.dt_s).max(0.0);
                if epochs.contains(&ekf.state.t_ns) {
                    at_epoch(ekf);
                }
                if let Some(s) = odo_wait.take() {
                    odometer(ekf, s, &mut comb, &mut turn)?;
                }
            }
            "/odometer" => {
                if std::env::var("NOODO").is_ok() {
                    continue;
                }
                let s: msg::OdometerSample = m.decode()?;
                // Within one timestamp the reverse file order may put the
                // odometer before the IMU sample: step the state to its time first.
                if ekf.direction == Direction::Backward
                    && std::env::var("NODEFER").is_err()
                    && ekf.state.t_ns > s.timestamp_ns
                {
                    odo_wait = Some(s);
                    continue;
                }
                odometer(ekf, s, &mut comb, &mut turn)?;
            }
            "/marker_pass" => {
                let p: msg::MarkerPass = m.decode()?;
                let Some(mk) = survey.get(&p.marker_id) else {
                    continue;
                };
                if std::env::var("NOMARKERS").is_ok() {
                    continue;
                }
                if mk.kind != MarkerKind::Marker {
                    continue;
                }
                let fix = Geodetic::from_deg(mk.latitude_deg, mk.longitude_deg, mk.height_m);
                let speed = ekf.state.vel_enu_m_s.norm();
                let r = ekf.marker_noise(
                    &Vector3::new(
                        mk.sigma_horizontal_m,
                        mk.sigma_horizontal_m,
                        mk.sigma_vertical_m,
                    ),
                    speed * 0.05,
                );
                let cov = ekf.stepped_merge_covariance()?;
                let prior = (ekf.state, ekf.odo_scale, cov);
                // Backward: the leave-one-out gate against the forward prior (as in process).
                let gate = match priors.get(&p.marker_id) {
                    Some((xf, kf, pf)) if ekf.direction == Direction::Backward => {
                        let side = |state, odo_scale, cov| pignav::smooth::MergeInput {
                            state,
                            odo_scale,
                            cov,
                        };
                        match pignav::smooth::leave_one_out(
                            &fix,
                            &r,
                            side(xf, *kf, pf),
                            side(&prior.0, prior.1, &prior.2),
                        ) {
                            Some(l) => Gate::Decided(l.nis <= ekf.config().gate_chi2_3dof),
                            None => ekf.marker_gate(),
                        }
                    }
                    _ => ekf.marker_gate(),
                };
                if ekf.direction == Direction::Forward {
                    priors.insert(p.marker_id.clone(), prior);
                }
                let inn = ekf.update_position(&fix, &r, gate)?;
                if std::env::var("VERBOSE").is_ok() {
                    eprintln!(
                        "{:?}: {} {} y {:.2?} nis {:.1} sig {:.2?}",
                        ekf.direction,
                        p.marker_id,
                        inn.accepted,
                        inn.y.as_slice(),
                        inn.nis,
                        ekf.sigmas().0.as_slice()
                    );
                }
                if !inn.accepted {
                    rejected += 1;
                    eprintln!(
                        "{:?}: rejected {} nis {:.0} y {:?} s {:?}",
                        ekf.direction,
                        p.marker_id,
                        inn.nis,
                        inn.y.as_slice(),
                        inn.s_diag.as_slice()
                    );
                }
            }
            _ => {}
        }
    }
    Ok(rejected)
}

/// One odometer sample through the product's wheel combiner (0.1 s windows);
/// `turn_rad` is the body turn since the last window.
fn odometer(
    ekf: &mut Ekf,
    s: msg::OdometerSample,
    comb: &mut WheelCombiner,
    turn_rad: &mut f64,
) -> anyhow::Result<()> {
    let Some(step) = comb.feed(s.timestamp_ns, &s.ticks, *turn_rad, &mut Vec::new()) else {
        return Ok(());
    };
    *turn_rad = 0.0;
    if step.still && std::env::var("NOZUPT").is_err() {
        ekf.update_zero_velocity()?;
        return Ok(());
    }
    let noise = pignav::filter::ekf::OdometerNoise {
        quantization_m: step.quantization_sigma_m,
        path_m: step.geometry_sigma_m,
        slip_m: 0.0,
    };
    let inn = ekf.update_odometer(step.ds_m, noise)?.map(|u| u.inn);
    if let Ok(r) = std::env::var("ODOTRACE") {
        let v: Vec<f64> = r.split(',').filter_map(|x| x.parse().ok()).collect();
        let t = ekf.state.t_ns as f64 * 1e-9;
        if v.len() == 2
            && t >= v[0]
            && t <= v[1]
            && let Some(i) = inn
        {
            println!(
                "ODO {:?} t {:.2} ds {:.4} y {:.4?} s {:.4?} k {:.5} mu {:.4?}",
                ekf.direction,
                t,
                step.ds_m,
                i.y.as_slice(),
                i.s_diag.map(f64::sqrt).as_slice(),
                ekf.odo_scale,
                [ekf.odo_mis_rad.0, ekf.odo_mis_rad.1]
            );
        }
    }
    Ok(())
}

fn errors(truth: &NavState, est: &NavState) -> (f64, f64) {
    let d = enu_from(&truth.pos, &est.pos);
    (d.x.hypot(d.y), d.z.abs())
}

fn main() -> anyhow::Result<()> {
    let dir = std::path::PathBuf::from(std::env::args().nth(1).expect("DIR"));
    let survey = Survey::read_path(&dir.join("markers.csv"))?;
    let truth: Vec<msg::NavState> = IndexedMessages::open(
        &dir.join("truth.mcap"),
        &["/truth/nav"],
        None,
        Order::Forward,
    )?
    .map(|m| m.and_then(|m| m.decode()))
    .collect::<anyhow::Result<_>>()?;
    let dep = truth
        .iter()
        .position(|t| t.distance_m > 0.0)
        .unwrap()
        .saturating_sub(1);
    let t0 = truth[dep].timestamp_ns;
    let t_end = truth.last().unwrap().timestamp_ns;
    let epochs: std::collections::BTreeSet<u64> =
        truth[dep..].iter().map(|t| t.timestamp_ns).collect();
    let class = SensorClass::default();
    let p0 = initial_variances(
        &class,
        Vector3::new(0.1, 0.1, 0.15),
        0.001,
        Vector3::new(
            0.01f64.to_radians(),
            0.01f64.to_radians(),
            0.3f64.to_radians(),
        ),
    );
    let mut fwd = Ekf::new(
        nav(&truth[dep]),
        &p0,
        Direction::Forward,
        FilterConfig::default(),
    )
    .unwrap();
    type Side = (NavState, pignav::smooth::CovM, f64);
    let mut fsol: std::collections::BTreeMap<u64, Side> = Default::default();
    let mut priors = Default::default();
    let rf = pass(
        &dir,
        &survey,
        &mut fwd,
        (t0 + 1, t_end + 1),
        &epochs,
        &mut priors,
        |e| {
            fsol.insert(e.state.t_ns, (e.state, e.merge_covariance(), e.odo_scale));
        },
    )?;
    // Backward: from the forward end state, "no prior information" on the navigation errors.
    let pb = backward_initial_variances(&class);
    let start_b = if std::env::var("TRUTHEND").is_ok() {
        let mut s = nav(truth.last().unwrap());
        s.t_ns = fwd.state.t_ns;
        s
    } else {
        fwd.state
    };
    let mut cfg_b = FilterConfig::default();
    if std::env::var("NONHC").is_ok() {
        cfg_b.nhc_sigma_m_s = 100.0;
    }
    let mut bwd = Ekf::new(start_b, &pb, Direction::Backward, cfg_b).unwrap();
    bwd.gyro_bias_rad_s = fwd.gyro_bias_rad_s + fwd.gyro_gm_rad_s;
    bwd.accel_bias_m_s2 = fwd.accel_bias_m_s2 + fwd.accel_gm_m_s2;
    bwd.odo_scale = fwd.odo_scale;
    bwd.odo_mis_rad = fwd.odo_mis_rad;
    let mut merged: Vec<(u64, NavState, NavState, NavState)> = Vec::new();
    let tmap0: std::collections::BTreeMap<u64, &msg::NavState> =
        truth.iter().map(|t| (t.timestamp_ns, t)).collect();
    let trace = std::env::var("TRACEB")
        .ok()
        .and_then(|v| v.parse::<u64>().ok());
    let mut k_trace = 0u64;
    let rb = pass(
        &dir,
        &survey,
        &mut bwd,
        (t0, t_end + 1),
        &epochs,
        &mut priors,
        |e| {
            if let Some(every) = trace {
                k_trace += 1;
                if k_trace.is_multiple_of(every) {
                    let tr = nav(tmap0[&e.state.t_ns]);
                    let d = enu_from(&tr.pos, &e.state.pos);
                    let a = pignav::filter::model::attitude_error(&e.state.dcm(), &tr.dcm())
                        .map(|a| a.to_degrees());
                    let (sp, sa) = e.sigmas();
                    println!(
                        "B t {:.1} dist {:.1} v {:.3} dENU {:.3?} sp {:.2?} att {:.4?} sig_att {:.4?} bg {:.4?} deg/h ba {:.1?} ug k {:.5} mu {:.4?}",
                        e.state.t_ns as f64 * 1e-9,
                        tmap0[&e.state.t_ns].distance_m,
                        tr.vel_enu_m_s.norm(),
                        d.as_slice(),
                        sp.as_slice(),
                        a.as_slice(),
                        sa.map(f64::to_degrees).as_slice(),
                        ((e.gyro_bias_rad_s + e.gyro_gm_rad_s) * 180.0 / std::f64::consts::PI
                            * 3600.0)
                            .as_slice(),
                        ((e.accel_bias_m_s2 + e.accel_gm_m_s2) / 9.80665e-6).as_slice(),
                        e.odo_scale,
                        [e.odo_mis_rad.0.to_degrees(), e.odo_mis_rad.1.to_degrees()],
                    );
                }
            }
            let Some((f, pf, odo_f)) = fsol.get(&e.state.t_ns) else {
                return;
            };
            let b = e.state;
            let pbk = e.merge_covariance();
            let side = |state, odo_scale, cov| pignav::smooth::MergeInput {
                state,
                odo_scale,
                cov,
            };
            let Some((s, _)) =
                pignav::smooth::merge(side(f, *odo_f, pf), side(&b, e.odo_scale, &pbk))
            else {
                return;
            };
            merged.push((f.t_ns, *f, b, s));
        },
    )?;
    let tmap: std::collections::BTreeMap<u64, &msg::NavState> =
        truth.iter().map(|t| (t.timestamp_ns, t)).collect();
    let (mut fh, mut fv, mut bh, mut bv, mut sh, mut sv) =
        (vec![], vec![], vec![], vec![], vec![], vec![]);
    for (i, (t, f, b, s)) in merged.iter().enumerate() {
        let tr = nav(tmap[t]);
        let near = std::env::var("NEAR")
            .ok()
            .and_then(|v| v.parse::<f64>().ok());
        let show = match near {
            Some(c) => (tmap[t].distance_m - c).abs() < 15.0 && i % 3 == 0,
            None => i % 300 == 0,
        };
        if std::env::var("PRINT").is_ok() && show {
            let df = enu_from(&tr.pos, &f.pos);
            let db = enu_from(&tr.pos, &b.pos);
            let dh = |x: &NavState| {
                pignav::filter::model::attitude_error(&x.dcm(), &tr.dcm()).map(|a| a.to_degrees())
            };
            println!(
                "dist {:7.1} pitch {:6.1} fwd dENU {:.2?} att {:.4?} | bwd dENU {:.2?} att {:.4?}",
                tmap[t].distance_m,
                tmap[t].pitch_deg,
                df.as_slice(),
                dh(f).as_slice(),
                db.as_slice(),
                dh(b).as_slice()
            );
        }
        let (a, c) = errors(&tr, f);
        fh.push(a);
        fv.push(c);
        let (a, c) = errors(&tr, b);
        bh.push(a);
        bv.push(c);
        let (a, c) = errors(&tr, s);
        sh.push(a);
        sv.push(c);
    }
    let show = |n: &str, h: &mut Vec<f64>, v: &mut Vec<f64>| {
        let (ph, pv) = (Percentiles::of(h), Percentiles::of(v));
        println!(
            "{n:<9} horizontal 50/80/95/max {:.3} {:.3} {:.3} {:.3} m; vertical {:.3} {:.3} {:.3} {:.3} m",
            ph.p50, ph.p80, ph.p95, ph.max, pv.p50, pv.p80, pv.p95, pv.max
        );
    };
    println!(
        "{} merged epochs; markers rejected forward {rf}, backward {rb}",
        merged.len()
    );
    show("forward", &mut fh, &mut fv);
    show("backward", &mut bh, &mut bv);
    show("smoothed", &mut sh, &mut sv);
    Ok(())
}
