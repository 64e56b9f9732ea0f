//! `pignav simulate --stand`, `pignav calibrate` and `process --calibration`
//! through the binary (issue 5).

mod common;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use common::{ok, pignav, simulate, small_run};

/// A large-error stand run and its CAL.json, shared by the tests.
fn calibrated_stand() -> &'static (tempfile::TempDir, PathBuf, PathBuf) {
    static RUN: OnceLock<(tempfile::TempDir, PathBuf, PathBuf)> = OnceLock::new();
    RUN.get_or_init(|| {
        let (tmp, dir) = simulate(&["--stand", "--stand-errors", "large", "--seed", "4"]);
        let cal = dir.join("cal.json");
        let stand = dir.join("stand.mcap");
        ok(&[
            "calibrate",
            stand.to_str().unwrap(),
            "-o",
            cal.to_str().unwrap(),
            "-q",
        ]);
        (tmp, dir, cal)
    })
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn calibrate_writes_a_versioned_cal_json_naming_its_stand_run() {
    let (_, dir, cal) = calibrated_stand();
    let c = json(cal);
    assert_eq!(c["format"], "pignav.calibration.v1");
    let run = &c["stand_run"];
    assert_eq!(run["file"], "stand.mcap");
    let size = std::fs::metadata(dir.join("stand.mcap")).unwrap().len();
    assert_eq!(run["size_bytes"].as_u64(), Some(size));
    let axes: Vec<&str> = c["cycles"]
        .as_array()
        .unwrap()
        .iter()
        .map(|y| y["imu_axis"].as_str().unwrap())
        .collect();
    assert_eq!(axes, ["x", "y", "z"]);
    // The physical check: the large gyro scale factors (500 ppm class) come back
    // within 10 % or their own 2 sigma (the issue's criterion).
    let e = json(&dir.join("errors.json"));
    for i in 0..3 {
        let est = c["gyro"]["scale"][i].as_f64().unwrap();
        let sig = c["gyro"]["scale_sigma"][i].as_f64().unwrap();
        let inj = e["expected_gyro"]["scale"][i].as_f64().unwrap();
        let err = (est - inj).abs();
        assert!(
            err <= 0.1 * inj.abs() || err <= 2.0 * sig,
            "gyro scale {i}: {est} vs {inj} ± {sig}"
        );
    }
    // Never overwritten without --force.
    let out = pignav(&[
        "calibrate",
        dir.join("stand.mcap").to_str().unwrap(),
        "-o",
        cal.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--force"));
}

/// Exit status 1 and the stderr of calibrating a stand run simulated with `args`.
fn refused(args: &[&str]) -> String {
    let mut all = vec!["--stand", "--seed", "2"];
    all.extend_from_slice(args);
    let (_tmp, dir) = simulate(&all);
    let stand = dir.join("stand.mcap");
    let out = pignav(&[
        "calibrate",
        stand.to_str().unwrap(),
        "-o",
        dir.join("cal.json").to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(!dir.join("cal.json").exists(), "no CAL.json on refusal");
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(err.contains("stand.mcap"), "names the file: {err}");
    err
}

#[test]
fn a_stand_run_lacking_a_cycle_is_refused() {
    let err = refused(&["--stand-cycles", "xy"]);
    assert!(
        err.contains("no rotation cycle about the IMU z axis"),
        "{err}"
    );
}

#[test]
fn a_stand_whose_axis_is_not_horizontal_is_refused() {
    let err = refused(&["--stand-axis-tilt-deg", "12"]);
    assert!(err.contains("from the horizontal"), "{err}");
}

#[test]
fn process_applies_the_calibration_and_names_it_in_the_metadata() {
    let (_, _, cal) = calibrated_stand();
    let run = small_run();
    let tmp = tempfile::tempdir().unwrap();
    let (plain, with) = (tmp.path().join("plain.mcap"), tmp.path().join("cal.mcap"));
    let args = |out: &Path| {
        vec![
            "process".to_string(),
            run.join("run.mcap").to_str().unwrap().to_string(),
            "--markers".into(),
            run.join("markers.csv").to_str().unwrap().into(),
            "-o".into(),
            out.to_str().unwrap().into(),
            "-q".into(),
        ]
    };
    let a = args(&plain);
    ok(&a.iter().map(String::as_str).collect::<Vec<_>>());
    let mut b = args(&with);
    b.extend(["--calibration".into(), cal.to_str().unwrap().into()]);
    ok(&b.iter().map(String::as_str).collect::<Vec<_>>());
    let meta = |p: &Path| {
        pignav::io::read_metadata(p, "pignav.processing")
            .unwrap()
            .unwrap()
    };
    assert_eq!(meta(&plain)["calibration"], "none");
    let named: serde_json::Value = serde_json::from_str(&meta(&with)["calibration"]).unwrap();
    let c = json(cal);
    assert_eq!(named["file"], "cal.json");
    assert_eq!(named["format"], "pignav.calibration.v1");
    assert_eq!(named["stand_run"], c["stand_run"]);
    // The corrected increments change the solution (a large-error correction
    // on a nominal IMU): the outputs differ.
    assert_ne!(
        std::fs::read(&plain).unwrap(),
        std::fs::read(&with).unwrap()
    );

    // A file of another format is refused before any work, naming it.
    let bad = tmp.path().join("bad.json");
    std::fs::write(&bad, r#"{"format": "something.else"}"#).unwrap();
    let mut b = args(&tmp.path().join("bad.mcap"));
    b.extend(["--calibration".into(), bad.to_str().unwrap().into()]);
    let out = pignav(&b.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("bad.json") && err.contains("not supported"),
        "{err}"
    );
}
