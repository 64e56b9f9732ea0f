//! `pignav simulate` through the CLI: contract topics, rates and fields; determinism.
mod common;

use common::{ok, pignav, small_run};
use pignav::io::read_summary;
use pignav::markers::{MarkerKind, Survey};

#[test]
fn writes_contract_topics_at_contract_rates() {
    let dir = small_run();
    let run = read_summary(&dir.join("run.mcap")).unwrap();
    let duration_s = (run.message_end_time_ns - run.message_start_time_ns) as f64 * 1e-9;
    // Default rates 200 Hz IMU and 100 Hz odometer; counts within one sample of rate x duration.
    let imu = run.message_count_by_topic["/imu"] as f64;
    assert!(
        (imu - 200.0 * duration_s).abs() <= 2.0,
        "{imu} IMU samples over {duration_s} s"
    );
    let odo = run.message_count_by_topic["/odometer"] as f64;
    assert!(
        (odo - 100.0 * duration_s).abs() <= 2.0,
        "{odo} odometer samples"
    );
    assert!(run.message_count_by_topic["/marker_pass"] >= 1);
    for c in run.channels.values() {
        let s = c.schema.as_ref().expect("every channel has a schema");
        assert_eq!(
            (s.encoding.as_str(), c.message_encoding.as_str()),
            ("protobuf", "protobuf")
        );
        assert!(s.name.starts_with("pignav.v1."), "{}", s.name);
    }
    let meta = pignav::io::read_metadata(&dir.join("run.mcap"), "pignav.run")
        .unwrap()
        .unwrap();
    assert_eq!(meta["odometer.meters_per_tick"], "0.003");
    assert_eq!(meta["odometer.wheels"], "3");
    assert_eq!(meta["imu.rate_hz"], "200");
    let truth = read_summary(&dir.join("truth.mcap")).unwrap();
    assert!(truth.message_count_by_topic["/truth/nav"] as f64 >= 10.0 * duration_s);
    let survey = Survey::read_path(&dir.join("markers.csv")).unwrap();
    assert_eq!(survey.of_kind(MarkerKind::LaunchStart).count(), 1);
    assert_eq!(survey.of_kind(MarkerKind::LaunchEnd).count(), 1);
    let errors: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("errors.json")).unwrap()).unwrap();
    assert!(errors.is_object());
}

#[test]
fn same_seed_gives_identical_files_and_another_seed_does_not() {
    let tmp = tempfile::tempdir().unwrap();
    let sim = |name: &str, seed: &str| {
        let d = tmp.path().join(name);
        ok(&[
            "simulate",
            "--length-km",
            "0.5",
            "--imu-rate-hz",
            "100",
            "--seed",
            seed,
            "-q",
            "-o",
            d.to_str().unwrap(),
        ]);
        d
    };
    let (a, b, c) = (sim("a", "11"), sim("b", "11"), sim("c", "12"));
    for f in ["run.mcap", "truth.mcap", "markers.csv", "errors.json"] {
        let fa = std::fs::read(a.join(f)).unwrap();
        assert_eq!(
            fa,
            std::fs::read(b.join(f)).unwrap(),
            "{f} differs for the same seed"
        );
        assert_ne!(
            fa,
            std::fs::read(c.join(f)).unwrap(),
            "{f} equal for another seed"
        );
    }
}

#[test]
fn refuses_to_overwrite_and_rejects_bad_arguments() {
    let dir = small_run();
    let out = pignav(&[
        "simulate",
        "--length-km",
        "1",
        "-q",
        "-o",
        dir.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--force"));
    let out = pignav(&["simulate", "--length-km", "-3", "-o", "/tmp/never"]);
    assert_ne!(out.status.code(), Some(0));
    let out = pignav(&["simulate", "--bogus"]);
    assert_eq!(out.status.code(), Some(2), "usage errors exit 2");
}
