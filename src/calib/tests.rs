use super::*;
use crate::sim::errors::ImuErrorClass;
use crate::sim::stand::{StandConfig, StandSimulator};

/// Runs the CLI's three passes in memory on a simulated stand run.
fn calibrate_sim(cfg: &StandConfig) -> (Result<Estimate, CalibError>, StandSimulator) {
    let samples = |c: &StandConfig| {
        let mut s = StandSimulator::new(c).unwrap();
        std::iter::from_fn(move || s.next_sample()).map(|m| {
            let (a, v) = (m.delta_angle.unwrap(), m.delta_velocity.unwrap());
            (
                m.timestamp_ns,
                m.interval_ns as f64 * 1e-9,
                Vector3::new(a.x, a.y, a.z),
                Vector3::new(v.x, v.y, v.z),
            )
        })
    };
    let cc = CalibConfig::default();
    let site = Site {
        latitude_deg: cfg.latitude_deg,
        height_m: cfg.height_m,
    };
    let mut det = RestDetector::new(&cc);
    for (t, dt, th, _) in samples(cfg) {
        det.push(t, dt, &th);
    }
    let windows = det.finish();
    let run = |corr: Option<ImuCorrection>| {
        let mut acc = StandAccumulator::new(windows.clone(), corr);
        for (t, dt, th, v) in samples(cfg) {
            acc.push(t, dt, &th, &v);
        }
        estimate(&acc.finish(), &site, &cc)
    };
    let out = run(None).and_then(|e1| {
        let c = ImuCorrection::new(&e1.gyro.model, &e1.accel.model).unwrap();
        let e2 = run(Some(c))?;
        check_fit(&e2, &site)?;
        Ok(e2).map(|e2| Estimate {
            gyro: TriadEstimate {
                model: e1.gyro.model.compose(&e2.gyro.model),
                ..e2.gyro
            },
            accel: TriadEstimate {
                model: e1.accel.model.compose(&e2.accel.model),
                ..e2.accel
            },
            ..e2
        })
    });
    (out, StandSimulator::new(cfg).unwrap())
}

/// (name, estimated, injected, sigma) of every estimated parameter.
fn compare(e: &Estimate, sim: &StandSimulator) -> Vec<(String, f64, f64, f64)> {
    let d = sim.drawn();
    let mut out = Vec::new();
    for (name, est, inj) in [
        ("gyro", &e.gyro, &d.expected_gyro),
        ("accel", &e.accel, &d.expected_accel),
    ] {
        let c = TriadCalibration::from_estimate(est, "");
        for i in 0..3 {
            out.push((
                format!("{name} bias {i}"),
                c.bias[i],
                inj.bias[i],
                c.bias_sigma[i],
            ));
            out.push((
                format!("{name} scale {i}"),
                c.scale[i],
                inj.scale[i],
                c.scale_sigma[i],
            ));
            for j in 0..3 {
                if i != j && c.misalignment_sigma_rad[i][j] > 0.0 {
                    out.push((
                        format!("{name} mis {i}{j}"),
                        c.misalignment_rad[i][j],
                        inj.misalignment_rad[i][j],
                        c.misalignment_sigma_rad[i][j],
                    ));
                }
            }
        }
    }
    out
}

/// A short stand run (6 rotations per cycle, 1 min warm-up).
fn short(errors: ImuErrorClass, noiseless: bool) -> StandConfig {
    StandConfig {
        errors,
        noiseless,
        rotations_per_cycle: 6,
        warmup_s: 60.0,
        ..Default::default()
    }
}

#[test]
fn noiseless_large_errors_are_recovered_exactly() {
    let (e, sim) = calibrate_sim(&short(ImuErrorClass::Large, true));
    let e = e.unwrap();
    assert_eq!(e.cycles.len(), 3);
    for (n, a, b, _) in compare(&e, &sim) {
        // What is left without noise is the linearization and the midpoint
        // quadrature of the sensitivities: measured ≤ 6e-8 rad on the
        // misalignments and ≤ 3e-12 rad/s on the gyro biases, 100 times below
        // the noise of a real run (ARW gives ~1e-5 rad per rotation); the
        // accelerometer fit is exact (Gauss–Newton on the exact model).
        let tol = match n.as_str() {
            x if x.starts_with("gyro bias") => 2e-11,
            x if x.starts_with("gyro") => 2e-7,
            x if x.starts_with("accel bias") => 1e-10,
            _ => 1e-10,
        };
        assert!((a - b).abs() <= tol, "{n}: estimated {a:e}, injected {b:e}");
    }
}

#[test]
fn nominal_errors_with_noise_are_within_their_sigmas() {
    let (e, sim) = calibrate_sim(&short(ImuErrorClass::Nominal, false));
    let e = e.unwrap();
    // The a-posteriori factors are near 1 once the weights model the noise
    // (white noise alone gives 0.9-1.8 on this run); far above would mean an
    // unmodelled error.
    assert!(e.fit.gyro_segment_chi2_dof < 3.0, "{:?}", e.fit);
    for (n, a, b, s) in compare(&e, &sim) {
        // 21 parameters: P(any |z| > 4) ≈ 21 × 6e-5 ≈ 1e-3 if the sigmas are honest.
        assert!(
            (a - b).abs() <= 4.0 * s,
            "{n}: estimated {a:e}, injected {b:e}, sigma {s:e}"
        );
    }
}

#[test]
fn a_missing_cycle_is_refused() {
    let cfg = StandConfig {
        cycles: vec![0, 1],
        ..short(ImuErrorClass::Nominal, false)
    };
    let err = calibrate_sim(&cfg).0.unwrap_err();
    assert!(
        matches!(&err, CalibError::MissingCycle { missing, .. } if missing == "z"),
        "{err}"
    );
}

#[test]
fn a_tilted_table_axis_is_refused() {
    let cfg = StandConfig {
        axis_tilt_deg: 10.0,
        ..short(ImuErrorClass::Nominal, false)
    };
    match calibrate_sim(&cfg).0.unwrap_err() {
        // Drawn tilt 10 ± 0.05 deg plus the 1 deg mounting errors.
        CalibError::AxisNotHorizontal { tilt_deg, .. } => {
            assert!((tilt_deg - 10.0).abs() < 1.5, "{tilt_deg}")
        }
        other => panic!("{other}"),
    }
}

#[test]
fn calibration_frame_reproduces_the_measurements() {
    let sim = StandSimulator::new(&StandConfig {
        errors: ImuErrorClass::Large,
        ..Default::default()
    })
    .unwrap();
    let d = sim.drawn();
    let model = |e: &crate::sim::errors::TriadErrors| TriadModel {
        m: e.matrix(),
        bias: Vector3::from(e.bias),
    };
    let (g, a) = (model(&d.gyro), model(&d.accel));
    let (g2, a2, r) = in_calibration_frame(&g, &a);
    // R is a rotation and the accelerometer matrix is lower triangular.
    assert!((r * r.transpose() - Matrix3::identity()).norm() < 1e-14);
    assert!((r.determinant() - 1.0).abs() < 1e-14);
    for (i, j) in [(0, 1), (0, 2), (1, 2)] {
        assert!(a2.m[(i, j)].abs() < 1e-15);
    }
    // A vector v in the case frame is R v in the calibration frame: both models
    // give the same readings (to rounding).
    let v = Vector3::new(0.3, -1.2, 9.7);
    assert!((a2.m * (r * v) - a.m * v).norm() < 1e-14);
    assert!((g2.m * (r * v) - g.m * v).norm() < 1e-14);
}

#[test]
fn correction_inverts_the_model() {
    let g = TriadModel {
        m: Matrix3::new(1.0005, 1e-3, -2e-3, 3e-4, 0.9996, 1e-3, -1e-3, 2e-3, 1.0002),
        bias: Vector3::new(1e-7, -2e-7, 3e-7),
    };
    let a = TriadModel {
        m: Matrix3::new(1.0003, 0.0, 0.0, 4e-4, 0.9995, 0.0, -6e-4, 1e-3, 1.0001),
        bias: Vector3::new(0.01, -0.005, 0.002),
    };
    let c = ImuCorrection::new(&g, &a).unwrap();
    let (th, v, dt) = (
        Vector3::new(0.01, -0.02, 0.003),
        Vector3::new(0.0, 0.1, 0.049),
        0.005,
    );
    let (th2, v2) = c.apply(&(g.m * th + g.bias * dt), &(a.m * v + a.bias * dt), dt);
    assert!((th2 - th).norm() < 1e-17 && (v2 - v).norm() < 1e-16);
    // Composition: outer(inner(x)) as one model.
    let both = g.compose(&a);
    let x = Vector3::new(1.0, 2.0, 3.0);
    assert!((both.m * x + both.bias - (g.m * (a.m * x + a.bias) + g.bias)).norm() < 1e-14);
}

#[test]
fn cal_json_round_trips_and_rejects_other_formats() {
    let (e, _) = calibrate_sim(&short(ImuErrorClass::Nominal, true));
    let e = e.unwrap();
    let cal = Calibration {
        format: FORMAT.into(),
        method: METHOD.into(),
        model: MODEL.into(),
        frame: FRAME.into(),
        pignav_version: "test".into(),
        stand_run: StandRun {
            file: "stand.mcap".into(),
            size_bytes: 1,
            fnv1a64: "0".into(),
            start_ns: 0,
            end_ns: 1,
            imu_samples: 1,
        },
        site: Site {
            latitude_deg: 52.0,
            height_m: 100.0,
        },
        axis_azimuth_given_deg: None,
        axis_azimuth_estimated_deg: e.axis_azimuth_deg,
        cycles: e.cycles.clone(),
        fit: e.fit.clone(),
        gyro: TriadCalibration::from_estimate(&e.gyro, "rad/s"),
        accel: TriadCalibration::from_estimate(&e.accel, "m/s^2"),
    };
    let text = serde_json::to_string_pretty(&cal).unwrap();
    let back = Calibration::from_json(&text).unwrap();
    // serde_json parses floats to within 1 ulp (no float_roundtrip feature).
    assert_eq!(back.cycles.len(), 3);
    for (x, y) in [
        (back.gyro.model(), cal.gyro.model()),
        (back.accel.model(), cal.accel.model()),
    ] {
        assert!((x.m - y.m).norm() < 1e-15 && (x.bias - y.bias).norm() < 1e-15 * y.bias.norm());
    }
    let other = text.replace(FORMAT, "pignav.calibration.v0");
    assert!(
        Calibration::from_json(&other)
            .unwrap_err()
            .contains("not supported")
    );
    // The gyrocompass finds the table axis (30 deg nominal + N(0, 1 deg) drawn).
    let d = StandSimulator::new(&short(ImuErrorClass::Nominal, true)).unwrap();
    let diff = (e.axis_azimuth_deg - d.drawn().axis_azimuth_true_deg).rem_euclid(180.0);
    assert!(diff.min(180.0 - diff) < 0.5, "{diff}");
}

#[test]
fn a_wrong_latitude_is_refused() {
    // The stand is at 52 deg; the estimator is told 40 deg: Ω sin φ differs by
    // Ω (sin 52° − sin 40°) = 1.1e-5 rad/s, ~50 times the pause-mean noise.
    let cfg = short(ImuErrorClass::Nominal, false);
    let mut sim = StandSimulator::new(&cfg).unwrap();
    let cc = CalibConfig::default();
    let mut samples = Vec::new();
    while let Some(m) = sim.next_sample() {
        let (a, v) = (m.delta_angle.unwrap(), m.delta_velocity.unwrap());
        samples.push((
            m.timestamp_ns,
            Vector3::new(a.x, a.y, a.z),
            Vector3::new(v.x, v.y, v.z),
        ));
    }
    let mut det = RestDetector::new(&cc);
    for (t, th, _) in &samples {
        det.push(*t, 0.005, th);
    }
    let mut acc = StandAccumulator::new(det.finish(), None);
    for (t, th, v) in &samples {
        acc.push(*t, 0.005, th, v);
    }
    let data = acc.finish();
    let site = |latitude_deg| Site {
        latitude_deg,
        height_m: cfg.height_m,
    };
    let right = estimate(&data, &site(52.0), &cc).unwrap();
    assert!(check_fit(&right, &site(52.0)).is_ok(), "{:?}", right.fit);
    let e = estimate(&data, &site(40.0), &cc).unwrap();
    let err = check_fit(&e, &site(40.0)).unwrap_err().to_string();
    assert!(err.contains("does not fit latitude 40"), "{err}");
}
