//! Simulator tests (see the module docs for the model).

use super::*;

fn perfect(length_km: f64) -> SimConfig {
    SimConfig {
        length_km,
        perfect: true,
        ..SimConfig::default()
    }
}

fn sample_std(x: &[f64]) -> f64 {
    let n = x.len() as f64;
    let m = x.iter().sum::<f64>() / n;
    (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
}

/// Time at the middle of the first feature of a kind.
fn feature_time(sim: &Simulator, kind: route::FeatureKind, frac: f64) -> f64 {
    let f = sim
        .drawn()
        .route_features
        .iter()
        .find(|f| f.kind == kind)
        .expect("feature present");
    let s = f.start_m + frac * (f.end_m - f.start_m);
    sim.speed.time_at(s).expect("on route")
}

#[test]
fn config_validation_errors_are_clear() {
    let bad = [
        SimConfig {
            length_km: 0.0,
            ..Default::default()
        },
        SimConfig {
            length_km: -3.0,
            ..Default::default()
        },
        SimConfig {
            marker_spacing_m: 50.0,
            ..Default::default()
        },
        SimConfig {
            imu_rate_hz: 0.0,
            ..Default::default()
        },
        SimConfig {
            truth_rate_hz: 5.0,
            ..Default::default()
        },
        SimConfig {
            odometer_wheels: 0,
            ..Default::default()
        },
        SimConfig {
            imu_rate_hz: f64::NAN,
            ..Default::default()
        },
    ];
    for c in &bad {
        let e = Simulator::new(c).err().expect("must fail").to_string();
        assert!(e.starts_with("simulator config:"), "{e}");
    }
    assert!(Simulator::new(&SimConfig::default()).is_ok());
}

#[test]
fn specific_force_at_rest_is_normal_gravity() {
    let cfg = perfect(1.0);
    let mut sim = Simulator::new(&cfg).unwrap();
    let lat = cfg.start_latitude_deg.to_radians();
    let g = earth::normal_gravity_m_s2(lat, cfg.start_height_m);
    let mut n = 0;
    while n < 2000 {
        if let Some(SimEvent::Imu(m)) = sim.next_event() {
            let dt = m.interval_ns as f64 * 1e-9;
            let dv: Vector3<f64> = m.delta_velocity.as_ref().unwrap().into();
            let da: Vector3<f64> = m.delta_angle.as_ref().unwrap().into();
            // |g^n| differs from normal gravity only by the tiny north term (≈ 3e-14).
            assert!((dv.norm() / dt - g).abs() < 1e-6, "{}", dv.norm() / dt - g);
            assert!((da.norm() / dt - earth::OMEGA_IE_RAD_S).abs() < 1e-12);
            n += 1;
        }
    }
}

#[test]
fn drawn_errors_have_stated_statistics() {
    // 400 seeds × 3 axes = 1200 draws: the sample std has relative standard
    // error 1/sqrt(2 n) ≈ 2 %, so ±15 % is a > 7-sigma band (never flaky, still
    // catches a wrong unit by far). Odometer: 400 × 3 wheels, same argument.
    let (mut gb, mut gs, mut gm, mut ab, mut as_, mut am, mut odo) =
        (vec![], vec![], vec![], vec![], vec![], vec![], vec![]);
    for seed in 0..400u64 {
        let g = TriadErrors::draw(&errors::gyro_spec(), seed, Stream::GyroConst, false);
        let a = TriadErrors::draw(&errors::accel_spec(), seed, Stream::AccelConst, false);
        gb.extend(g.bias);
        gs.extend(g.scale);
        ab.extend(a.bias);
        as_.extend(a.scale);
        for i in 0..3 {
            for j in 0..3 {
                if i != j {
                    gm.push(g.misalignment[i][j]);
                    am.push(a.misalignment[i][j]);
                }
            }
        }
        let sim = Simulator::new(&SimConfig {
            length_km: 1.0,
            seed,
            ..Default::default()
        })
        .unwrap();
        odo.extend(sim.drawn().odometer.scale.iter().copied());
    }
    let check = |x: &[f64], sigma: f64, what: &str| {
        let s = sample_std(x);
        assert!((s / sigma - 1.0).abs() < 0.15, "{what}: {s} vs {sigma}");
    };
    check(&gb, 0.05 * errors::DEG_H_RAD_S, "gyro bias");
    check(&gs, 30e-6, "gyro scale");
    check(&gm, 10.0 * errors::ARCSEC_RAD, "gyro non-orthogonality");
    check(&ab, 100.0 * errors::UG_M_S2, "accel bias");
    check(&as_, 100e-6, "accel scale");
    check(&am, 20.0 * errors::ARCSEC_RAD, "accel misalignment");
    check(&odo, 0.003, "odometer scale");

    // White noise per sample: only the white part active; 30k samples give a
    // 0.4 % standard error, tolerance 3 %.
    let dt = 0.005;
    for (spec, stream) in [
        (errors::gyro_spec(), Stream::GyroConst),
        (errors::accel_spec(), Stream::AccelConst),
    ] {
        let mut e = TriadErrors::draw(&spec, 9, stream, false);
        e.bias = [0.0; 3];
        e.scale = [0.0; 3];
        e.misalignment = [[0.0; 3]; 3];
        e.gm_initial = [0.0; 3];
        e.gm_sigma = 0.0;
        e.warmup_amplitude = [0.0; 3];
        let mut st = TriadState::new(&e, 9, Stream::GyroNoise, false);
        let xs: Vec<f64> = (0..30_000)
            .map(|k| {
                st.apply(&Vector3::zeros(), k as f64 * dt, (k + 1) as f64 * dt)
                    .x
            })
            .collect();
        let want = spec.white_density * dt.sqrt();
        let s = sample_std(&xs);
        assert!((s / want - 1.0).abs() < 0.03, "white {s} vs {want}");
    }
    // ARW figure: 0.005 deg/sqrt(h) = 1.4544e-6 rad/sqrt(s).
    assert!((errors::gyro_spec().white_density - 1.454_441e-6).abs() < 1e-11);

    // Gauss–Markov steady state: 2000 independent chains of 100 steps at
    // Δt = τ/10 give 2000 independent N(0, σ²) values (std error 1.6 %, tol 8 %);
    // lag-one correlation e^{-0.1} = 0.905 (std error ≈ 0.01, tol 0.04).
    let sigma = 0.01 * errors::DEG_H_RAD_S;
    let tau = 3600.0;
    let (mut last, mut x0, mut x1) = (vec![], vec![], vec![]);
    for seed in 0..2000 {
        let mut r = Rng::new(seed, Stream::GyroNoise);
        let mut g = errors::GaussMarkov::new(sigma, tau, &mut r);
        for _ in 0..100 {
            g.step(tau / 10.0, &mut r);
        }
        last.push(g.value);
        x0.push(g.value);
        x1.push(g.step(tau / 10.0, &mut r));
    }
    let s = sample_std(&last);
    assert!((s / sigma - 1.0).abs() < 0.08, "GM {s} vs {sigma}");
    let c = x0.iter().zip(&x1).map(|(a, b)| a * b).sum::<f64>()
        / (x0.iter().map(|a| a * a).sum::<f64>());
    assert!((c - (-0.1f64).exp()).abs() < 0.04, "GM lag-1 {c}");
}

#[test]
fn gauss_rule_is_exact_against_composite() {
    // Composite: the same rule on 16 sub-intervals (64 nodes) per piece.
    let sim = Simulator::new(&SimConfig {
        seed: 3,
        ..Default::default()
    })
    .unwrap();
    let p = sim.imu_period_ns as f64 * 1e-9;
    let mut times = vec![];
    for kind in [
        route::FeatureKind::InductionBend,
        route::FeatureKind::UCrossing,
    ] {
        for frac in [0.0, 0.03, 0.1, 0.3, 0.5, 0.97] {
            times.push(feature_time(&sim, kind, frac));
        }
    }
    // Across curvature ramps and speed knots, and inside the vibration.
    times.extend(sim.breaks_s.iter().take(40).map(|t| t - 0.4 * p));
    let v0 = sim.cfg.warmup_s;
    times.extend((0..200).map(|k| v0 + 2.4 * k as f64 + 0.001_3));
    for f in sim.drawn().route_features.iter().take(12) {
        let t = sim.speed.time_at(f.start_m).unwrap();
        times.extend((0..30).map(|k| t + 0.1 * k as f64 - 0.3));
    }
    let mut worst: f64 = 0.0;
    for t0 in times {
        let (s4, a4, v4) = sim.integrate_with(t0, &sim.state, p, 1);
        let (s64, a64, v64) = sim.integrate_with(t0, &sim.state, p, 16);
        let ea = (a4 - a64).norm() / a64.norm();
        let ev = (v4 - v64).norm() / v64.norm();
        worst = worst.max(ea).max(ev);
        assert!(ea < 1e-12 && ev < 1e-12, "t {t0}: {ea:e} {ev:e}");
        assert!((s4.rolled_m[0] - s64.rolled_m[0]).abs() < 1e-13);
    }
    assert!(worst < 1e-12);
}

#[test]
fn body_rate_matches_attitude_derivative() {
    // Ċ = C [ω_nb^b ×]; ω_nb^b = ω_ib^b - C^T (ω_ie + ω_en). Central differences
    // with h = 1e-5 s have error ≈ h² |ω|³ / 6 < 1e-10.
    let sim = Simulator::new(&SimConfig {
        seed: 5,
        ..Default::default()
    })
    .unwrap();
    let mut times = vec![sim.cfg.warmup_s + 100.0];
    for frac in [0.02, 0.1, 0.2, 0.35, 0.6, 0.9] {
        times.push(feature_time(&sim, route::FeatureKind::UCrossing, frac));
        times.push(feature_time(&sim, route::FeatureKind::InductionBend, frac));
    }
    let p = sim.state.pos;
    for t in times {
        let h = 1e-5;
        let k = sim.kin(Tm::at(t), &p);
        let at = |off: f64| Tm { base: t, off };
        let dc = (sim.kin(at(h), &p).c - sim.kin(at(-h), &p).c) / (2.0 * h);
        let pos = geo(&p);
        let w_in =
            earth::earth_rate_enu_rad_s(pos.lat_rad) + earth::transport_rate_enu_rad_s(&pos, &k.v);
        let w = k.w_ib_b - k.c.transpose() * w_in;
        let err = (dc - k.c * w.cross_matrix()).norm();
        assert!(err < 1e-7, "t {t}: {err:e}");
        // Velocity derivative equals the kinematic acceleration used in f^n.
        let hv = 1e-6;
        let at = |off: f64| Tm { base: t, off };
        let dv = (sim.velocity(at(hv)) - sim.velocity(at(-hv))) / (2.0 * hv);
        let g = earth::gravity_enu_m_s2(pos.lat_rad, pos.height_m);
        let w_ie = earth::earth_rate_enu_rad_s(pos.lat_rad);
        let w_en = earth::transport_rate_enu_rad_s(&pos, &k.v);
        let f_n = dv + (w_ie * 2.0 + w_en).cross(&k.v) - g;
        // Truncation h² |v'''| / 6 < 1e-8 (v''' ≈ 2e4 m/s^4 in the vibration),
        // rounding 4e-16 · 3 m/s / 2h < 1e-9.
        assert!(
            (k.c * k.f_b - f_n).norm() < 1e-7,
            "t {t}: {:e}",
            (k.c * k.f_b - f_n).norm()
        );
    }
}

#[test]
fn strapdown_attitude_follows_truth_through_a_bend() {
    // Attitude from the gyro increments at 1 kHz across an induction bend:
    // ω(t) interpolated by the quadratic through 3 consecutive mean rates
    // (exact up to O(h^3)), integrated in C_b^n with RK4 including the
    // navigation-frame rate; compared with the truth attitude.
    let cfg = SimConfig {
        seed: 11,
        perfect: true,
        imu_rate_hz: 1000.0,
        ..Default::default()
    };
    let sim = Simulator::new(&cfg).unwrap();
    let t_start = feature_time(&sim, route::FeatureKind::InductionBend, 0.0) - 0.5;
    let f = sim
        .drawn()
        .route_features
        .iter()
        .find(|f| f.kind == route::FeatureKind::InductionBend)
        .unwrap();
    let t_end = sim.speed.time_at(f.end_m).unwrap() + 0.5;
    let h = 1e-3;
    let n = ((t_end - t_start) / h).ceil() as usize;
    let st = sim.state;
    // Mean body rate per interval (increment / h); positions as in the truth.
    let mut rates = Vec::with_capacity(n);
    let mut cur = st;
    let mut poss = vec![st.pos];
    for k in 0..n {
        let a = t_start + k as f64 * h;
        let (nx, dth, _) = sim.integrate(a, &cur, h);
        rates.push(dth / h);
        cur = nx;
        poss.push(cur.pos);
    }
    let mut c = sim.kin(Tm::at(t_start), &st.pos).c;
    let mut max_err: f64 = 0.0;
    for k in 1..n - 1 {
        // Quadratic ω(τ) on [k-1, k+2]·h whose interval means are rates[k-1..=k+1].
        let (r0, r1, r2) = (rates[k - 1], rates[k], rates[k + 1]);
        let a2 = (r0 - r1 * 2.0 + r2) / (2.0 * h * h);
        let a1 = (r2 - r0) / (2.0 * h);
        let a0 = r1 - a2 * (h * h / 12.0);
        // τ measured from the middle of interval k.
        let w_b = |tau: f64| a0 + a1 * tau + a2 * (tau * tau);
        let t_mid = t_start + (k as f64 + 0.5) * h;
        let w_in = |tau: f64| {
            let t = t_mid + tau;
            let frac = (tau + 0.5 * h) / h;
            let p = poss[k] * (1.0 - frac) + poss[k + 1] * frac;
            let pos = geo(&p);
            let v = sim.velocity(Tm::at(t));
            earth::earth_rate_enu_rad_s(pos.lat_rad) + earth::transport_rate_enu_rad_s(&pos, &v)
        };
        if k == 1 {
            c = sim.kin(Tm::at(t_start + h), &poss[1]).c;
        }
        let der =
            |c: &Matrix3<f64>, tau: f64| c * w_b(tau).cross_matrix() - w_in(tau).cross_matrix() * c;
        let (t0, hh) = (-0.5 * h, h);
        let k1 = der(&c, t0);
        let k2 = der(&(c + k1 * (0.5 * hh)), t0 + 0.5 * hh);
        let k3 = der(&(c + k2 * (0.5 * hh)), t0 + 0.5 * hh);
        let k4 = der(&(c + k3 * hh), t0 + hh);
        c += (k1 + (k2 + k3) * 2.0 + k4) * (hh / 6.0);
        let truth = sim
            .kin(Tm::at(t_start + (k + 1) as f64 * h), &poss[k + 1])
            .c;
        let e = c.transpose() * truth;
        let err = Vector3::new(
            e[(2, 1)] - e[(1, 2)],
            e[(0, 2)] - e[(2, 0)],
            e[(1, 0)] - e[(0, 1)],
        )
        .norm()
            * 0.5;
        max_err = max_err.max(err);
    }
    assert!(max_err < 1e-8, "attitude error {max_err:e} rad");
}

#[test]
fn same_seed_same_stream_different_seed_differs() {
    let take = |seed: u64| {
        let mut s = Simulator::new(&SimConfig {
            seed,
            warmup_s: 2.0,
            vibration_s: 4.0,
            quiet_s: 2.0,
            ..Default::default()
        })
        .unwrap();
        (0..20_000)
            .map(|_| s.next_event().unwrap())
            .collect::<Vec<_>>()
    };
    let a = take(42);
    assert_eq!(a, take(42));
    assert_ne!(a, take(43));
    // Non-decreasing timestamps.
    assert!(
        a.windows(2)
            .all(|w| w[0].timestamp_ns() <= w[1].timestamp_ns())
    );
}

#[test]
fn full_perfect_run_is_consistent() {
    let cfg = perfect(5.0);
    let mut sim = Simulator::new(&cfg).unwrap();
    // Every feature type, both bend directions.
    let feats = &sim.drawn().route_features;
    use route::FeatureKind as F;
    for k in [
        F::FieldBend,
        F::InductionBend,
        F::Slope,
        F::HddCrossing,
        F::UCrossing,
    ] {
        assert!(feats.iter().any(|f| f.kind == k), "{k:?} missing");
    }
    assert!(
        feats
            .iter()
            .any(|f| f.kind == F::InductionBend && f.angle_deg < 0.0)
    );
    assert!(
        feats
            .iter()
            .any(|f| f.kind == F::InductionBend && f.angle_deg > 0.0)
    );
    // Pitch exactly ±90° in the U-crossing's vertical sections.
    let u = feats.iter().find(|f| f.kind == F::UCrossing).unwrap();
    let (mut pmax, mut pmin) = (f64::MIN, f64::MAX);
    let mut s = u.start_m;
    while s < u.end_m {
        let th = sim.route.pitch.eval(s).0;
        pmax = pmax.max(th);
        pmin = pmin.min(th);
        s += 0.01;
    }
    assert!((pmax - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
    assert!((pmin + std::f64::consts::FRAC_PI_2).abs() < 1e-9);
    assert!(sim.survey().is_err(), "survey before the end must fail");

    let mut last_t = 0;
    let mut prev: Option<Vector3<f64>> = None;
    let mut chord_m = 0.0;
    let mut last_dist = 0.0;
    let (mut n_imu, mut n_pass, mut max_pitch) = (0usize, 0usize, f64::MIN);
    let mut last_ticks = vec![0i64; 3];
    while let Some(ev) = sim.next_event() {
        assert!(ev.timestamp_ns() >= last_t);
        last_t = ev.timestamp_ns();
        match ev {
            SimEvent::Imu(m) => {
                n_imu += 1;
                let a = m.delta_angle.unwrap();
                let v = m.delta_velocity.unwrap();
                assert!([a.x, a.y, a.z, v.x, v.y, v.z].iter().all(|x| x.is_finite()));
            }
            SimEvent::Truth(t) => {
                let q = t.orientation.unwrap();
                let vel = t.velocity_enu.unwrap();
                let all = [
                    t.latitude_deg,
                    t.longitude_deg,
                    t.height_m,
                    t.heading_deg,
                    t.pitch_deg,
                    t.roll_deg,
                    t.distance_m,
                    q.x,
                    q.y,
                    q.z,
                    q.w,
                    vel.x,
                    vel.y,
                    vel.z,
                ];
                assert!(
                    all.iter().all(|x| x.is_finite()),
                    "NaN at {}",
                    t.timestamp_ns
                );
                assert!((0.0..360.0).contains(&t.heading_deg));
                assert!(t.roll_deg > -180.0 && t.roll_deg <= 180.0);
                max_pitch = max_pitch.max(t.pitch_deg);
                let r = earth::geodetic_to_ecef(&Geodetic::from_deg(
                    t.latitude_deg,
                    t.longitude_deg,
                    t.height_m,
                ));
                if let Some(p) = prev {
                    chord_m += (r - p).norm();
                }
                prev = Some(r);
                assert!(t.distance_m >= last_dist);
                last_dist = t.distance_m;
            }
            SimEvent::Odometer(o) => {
                assert_eq!(o.ticks.len(), 3);
                for (a, b) in o.ticks.iter().zip(&last_ticks) {
                    assert!(a >= b);
                }
                last_ticks = o.ticks;
            }
            SimEvent::MarkerPass(_) => n_pass += 1,
        }
    }
    assert_eq!(n_imu as u64, sim.duration_ns() / sim.imu_period_ns);
    assert!(max_pitch == 90.0);
    // Chord sum vs arc length: chords under-estimate by κ² Δs³ / 24 per step
    // (< 2e-9 m in a 3 D elbow at 3 m/s, 200 Hz), RK4 error is far smaller;
    // 1 mm over 5 km is a generous bound for rounding in lat/lon.
    let l = sim.route_length_m();
    assert!((last_dist - l).abs() < 1e-6, "{last_dist} vs {l}");
    assert!(
        (chord_m - last_dist).abs() < 1e-3,
        "{chord_m} vs {last_dist}"
    );
    // Average of the 3 wheels is the chainage to quantisation (bend terms cancel).
    let mean_m = last_ticks.iter().sum::<i64>() as f64 / 3.0 * 0.003;
    assert!((mean_m - l).abs() < 0.006, "{mean_m}");
    let survey = sim.survey().unwrap();
    let d = sim.drawn();
    assert_eq!(survey.markers.len(), d.markers.len());
    assert_eq!(n_pass, d.markers.len() - 2);
    assert!(d.never_passed.is_some());
    // Perfect survey: LE is the true position at the launch trap end.
    let ls = survey.get("LS").unwrap();
    assert!((ls.latitude_deg - cfg.start_latitude_deg).abs() < 1e-12);
    let le = survey.get("LE").unwrap();
    let dist = earth::enu_from(
        &Geodetic::from_deg(ls.latitude_deg, ls.longitude_deg, ls.height_m),
        &Geodetic::from_deg(le.latitude_deg, le.longitude_deg, le.height_m),
    )
    .norm();
    assert!((dist - 25.0).abs() < 1e-6, "{dist}");
}

#[test]
fn noisy_run_records_every_drawn_event() {
    let sim = Simulator::new(&SimConfig::default()).unwrap();
    let d = sim.drawn();
    assert!(d.stalls.len() >= 2 && d.stalls.len() <= 3);
    assert!(d.odometer.stuck.is_some());
    assert!(d.odometer.slips.iter().any(|s| s.cause == "induction bend"));
    assert!(
        d.odometer
            .slips
            .iter()
            .any(|s| s.cause == "speed excursion")
    );
    let ids: std::collections::BTreeSet<&str> = d.markers.iter().map(|m| m.id.as_str()).collect();
    assert_eq!(ids.len(), d.markers.len());
    assert_eq!(d.markers.iter().filter(|m| m.never_passed).count(), 1);
    assert!(serde_json::to_string(d).is_ok());
    let md = sim.run_metadata();
    assert_eq!(md["odometer.meters_per_tick"], "0.003");
    assert_eq!(md["odometer.wheels"], "3");
    assert_eq!(md["imu.rate_hz"], "200");
    assert_eq!(md["pipe.outer_diameter_m"], "1.42");
}

#[test]
fn planning_is_robust_over_seeds_and_lengths() {
    use route::FeatureKind as F;
    for seed in 0..60u64 {
        for length_km in [0.2, 0.7, 1.0, 3.0, 5.0, 23.0] {
            let sim = Simulator::new(&SimConfig {
                length_km,
                seed,
                ..Default::default()
            })
            .unwrap();
            let l = sim.route_length_m();
            assert!((sim.speed.end_s_m() - l).abs() < 1e-6);
            let feats = &sim.drawn().route_features;
            assert!(feats.windows(2).all(|w| w[0].end_m < w[1].start_m));
            assert!(feats.iter().all(|f| f.end_m < l - 50.0));
            let has = |k: F| feats.iter().any(|f| f.kind == k);
            if length_km >= 3.0 {
                assert!(
                    has(F::HddCrossing) && has(F::UCrossing),
                    "seed {seed} L {length_km}"
                );
            }
            if length_km >= 5.0 {
                for k in [F::FieldBend, F::InductionBend, F::Slope] {
                    assert!(has(k), "seed {seed}: {k:?}");
                }
            }
            // Pitch back to level after every feature.
            assert_eq!(sim.route.pitch.last_rad(), 0.0);
            let d = sim.drawn();
            if length_km >= 1.0 {
                assert!((2..=3).contains(&d.stalls.len()));
            }
            assert!(
                d.markers
                    .iter()
                    .all(|m| m.true_pass_ns <= sim.duration_ns())
            );
        }
    }
}

#[test]
fn noisy_odometer_has_scale_slips_and_stuck_wheel() {
    let cfg = SimConfig {
        length_km: 1.2,
        seed: 8,
        warmup_s: 5.0,
        vibration_s: 10.0,
        quiet_s: 5.0,
        truth_rate_hz: 10.0,
        ..Default::default()
    };
    let mut sim = Simulator::new(&cfg).unwrap();
    let stuck = sim.drawn().odometer.stuck.clone().unwrap();
    let mut dist_m = 0.0;
    let mut last = vec![0i64; 3];
    let mut at_stuck_start = None;
    let mut at_stuck_end = None;
    while let Some(e) = sim.next_event() {
        match e {
            SimEvent::Truth(t) => dist_m = t.distance_m,
            SimEvent::Odometer(o) => {
                assert!(o.ticks.iter().zip(&last).all(|(a, b)| a >= b));
                if dist_m > stuck.start_m + 1.0 && at_stuck_start.is_none() {
                    at_stuck_start = Some(o.ticks.clone());
                }
                if dist_m < stuck.end_m - 1.0 {
                    at_stuck_end = Some(o.ticks.clone());
                }
                last = o.ticks;
            }
            SimEvent::Imu(m) => {
                let v = m.delta_velocity.unwrap();
                assert!(v.x.is_finite() && v.y.is_finite() && v.z.is_finite());
            }
            SimEvent::MarkerPass(_) => {}
        }
    }
    let (a, b) = (at_stuck_start.unwrap(), at_stuck_end.unwrap());
    assert_eq!(a[stuck.wheel], b[stuck.wheel], "stuck wheel must not count");
    for w in 0..3 {
        if w != stuck.wheel {
            assert!(b[w] - a[w] > 50_000, "wheel {w} counts");
        }
    }
    // Final counts: (1 + k)(L - lost) within quantisation and bend terms.
    let d = sim.drawn();
    let l = sim.route_length_m();
    for (w, &t) in last.iter().enumerate() {
        let mut lost = d
            .odometer
            .slips
            .iter()
            .filter(|s| s.wheel == w)
            .map(|s| s.amount_m)
            .sum::<f64>();
        if w == stuck.wheel {
            lost += stuck.end_m - stuck.start_m;
        }
        let want = (1.0 + d.odometer.scale[w]) * (l - lost);
        // Bend terms: ±(D/2) × total turn angle on one wheel (< 0.71 m × a few rad).
        assert!((t as f64 * 0.003 - want).abs() < 5.0, "wheel {w}");
    }
    assert!(sim.survey().is_ok());
}

#[test]
fn odd_rates_stream_in_order() {
    fn assert_send<T: Send>() {}
    assert_send::<Simulator>();
    let cfg = SimConfig {
        length_km: 0.3,
        seed: 4,
        imu_rate_hz: 256.0,
        odometer_rate_hz: 70.0,
        truth_rate_hz: 30.0,
        warmup_s: 3.0,
        vibration_s: 4.0,
        quiet_s: 3.0,
        ..Default::default()
    };
    let mut sim = Simulator::new(&cfg).unwrap();
    let mut last = 0;
    let mut n = [0usize; 4];
    let mut last_truth: Option<NavState> = None;
    while let Some(e) = sim.next_event() {
        assert!(e.timestamp_ns() >= last);
        last = e.timestamp_ns();
        let i = match &e {
            SimEvent::Imu(m) => {
                assert_eq!(m.interval_ns, 3_906_250);
                0
            }
            SimEvent::Odometer(_) => 1,
            SimEvent::MarkerPass(_) => 2,
            SimEvent::Truth(t) => {
                assert_eq!(t.timestamp_ns % 33_333_333, 0);
                last_truth = Some(*t);
                3
            }
        };
        n[i] += 1;
        assert!(!e.topic().is_empty());
    }
    let d = sim.duration_ns();
    assert_eq!(n[0] as u64, d / 3_906_250);
    assert_eq!(n[1] as u64, d / 14_285_714 + 1);
    assert_eq!(n[3] as u64, d / 33_333_333 + 1);
    let t = last_truth.unwrap();
    assert!((t.distance_m - 300.0).abs() < 1e-6);
    assert!(t.velocity_enu.unwrap().x.abs() < 1e-12);
}

#[test]
fn vibration_is_small_zero_mean_motion() {
    let cfg = SimConfig {
        length_km: 0.3,
        warmup_s: 2.0,
        vibration_s: 30.0,
        quiet_s: 3.0,
        ..Default::default()
    };
    let mut sim = Simulator::new(&cfg).unwrap();
    let o = Geodetic::from_deg(cfg.start_latitude_deg, cfg.start_longitude_deg, 100.0);
    let (mut max_d, mut max_att, mut after_d): (f64, f64, f64) = (0.0, 0.0, 0.0);
    let mut first: Option<NavState> = None;
    while let Some(e) = sim.next_event() {
        let SimEvent::Truth(t) = e else { continue };
        if t.timestamp_ns > 35_000_000_000 {
            break;
        }
        let d = earth::enu_from(
            &o,
            &Geodetic::from_deg(t.latitude_deg, t.longitude_deg, t.height_m),
        )
        .norm();
        let f = *first.get_or_insert(t);
        let att = (t.pitch_deg - f.pitch_deg)
            .abs()
            .max((t.roll_deg - f.roll_deg).abs())
            .max((t.heading_deg - f.heading_deg).abs());
        assert_eq!(t.distance_m, 0.0);
        if t.timestamp_ns < 32_000_000_000 {
            max_d = max_d.max(d);
            max_att = max_att.max(att);
        } else {
            after_d = after_d.max(d);
            assert!(att < 1e-12);
        }
    }
    // Sub-millimetre displacement, millidegree attitude, back to rest: the
    // position after is off only by the RK4 truncation on the 60 Hz
    // components (ω h ≤ 1 per piece: a few nm in total).
    assert!(max_d > 1e-6 && max_d < 1e-3, "{max_d}");
    assert!(max_att > 1e-4 && max_att < 0.05, "{max_att}");
    assert!(after_d < 1e-7, "{after_d}");
}

/// Throughput on a 114 km run at 200 Hz (run with `--ignored --nocapture`).
#[test]
#[ignore]
fn bench_114_km() {
    let cfg = SimConfig {
        length_km: 114.0,
        marker_spacing_m: 2000.0,
        ..SimConfig::default()
    };
    let t = std::time::Instant::now();
    let mut sim = Simulator::new(&cfg).unwrap();
    let plan_s = t.elapsed().as_secs_f64();
    let mut n = 0u64;
    let mut n_imu = 0u64;
    while let Some(e) = sim.next_event() {
        n += 1;
        if matches!(e, SimEvent::Imu(_)) {
            n_imu += 1;
        }
    }
    let s = sim.survey().unwrap();
    println!(
        "114 km: plan {plan_s:.2} s, {n} events ({n_imu} IMU) in {:.1} s, {} survey points, duration {:.0} s",
        t.elapsed().as_secs_f64(),
        s.markers.len(),
        sim.duration_ns() as f64 * 1e-9
    );
}
