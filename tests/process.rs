//! `pignav process --aiding none` through the CLI.
mod common;

use common::{ok, pignav, small_run};
use pignav::io::{IndexedMessages, Order, read_metadata, read_summary};
use pignav::msg::NavState;

#[test]
fn free_inertial_output_has_the_contract_topics_and_copies_the_input() {
    let dir = small_run();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out.mcap");
    let (run, markers) = (dir.join("run.mcap"), dir.join("markers.csv"));
    let args = [
        "process",
        run.to_str().unwrap(),
        "--markers",
        markers.to_str().unwrap(),
        "--aiding",
        "none",
        "-q",
        "-o",
        out.to_str().unwrap(),
    ];
    ok(&args);
    let input = read_summary(&run).unwrap();
    let output = read_summary(&out).unwrap();
    for (topic, n) in &input.message_count_by_topic {
        assert_eq!(
            output.message_count_by_topic.get(topic),
            Some(n),
            "{topic} copied"
        );
    }
    let count = |t: &str| output.message_count_by_topic.get(t).copied().unwrap_or(0);
    // 10 Hz and 1 Hz over the navigated span (about 6 min for 1 km at 3 m/s).
    assert!(count("/nav/smoothed") > 2_000, "{}", count("/nav/smoothed"));
    assert_eq!(count("/nav/pose"), count("/nav/smoothed"));
    let ratio = count("/nav/smoothed") as f64 / count("/nav/fix") as f64;
    assert!((ratio - 10.0).abs() < 0.1, "{ratio}");
    assert_eq!(
        read_metadata(&out, "pignav.run").unwrap(),
        read_metadata(&run, "pignav.run").unwrap()
    );
    let meta = read_metadata(&out, "pignav.processing").unwrap().unwrap();
    assert_eq!(meta["aiding"], "none");
    // Epochs on the 10 Hz grid of the IMU clock, strictly increasing.
    let mut last = 0;
    for m in IndexedMessages::open(&out, &["/nav/smoothed"], None, Order::Forward).unwrap() {
        let s: NavState = m.unwrap().decode().unwrap();
        assert!(s.timestamp_ns > last);
        last = s.timestamp_ns;
        assert!((0.0..360.0).contains(&s.heading_deg) && s.pitch_deg.abs() <= 90.0);
    }
    // Same input and flags: byte-identical output.
    let again = tmp.path().join("again.mcap");
    let mut args2 = args;
    args2[8] = again.to_str().unwrap();
    ok(&args2);
    assert_eq!(std::fs::read(&out).unwrap(), std::fs::read(&again).unwrap());
    // An existing output is not overwritten without --force; the input never.
    let r = pignav(&args);
    assert_eq!(r.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&r.stderr).contains("--force"));
    let mut same = args;
    same[8] = run.to_str().unwrap();
    let r = pignav(&[&same[..], &["--force"]].concat());
    assert_eq!(
        r.status.code(),
        Some(1),
        "writing over the input is refused"
    );
}

#[test]
fn basic_alignment_levels_to_truth_on_perfect_data() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("perfect");
    ok(&[
        "simulate",
        "--length-km",
        "0.3",
        "--perfect",
        "--truth-rate-hz",
        "10",
        "-q",
        "-o",
        dir.to_str().unwrap(),
    ]);
    let out = tmp.path().join("out.mcap");
    ok(&[
        "process",
        dir.join("run.mcap").to_str().unwrap(),
        "--markers",
        dir.join("markers.csv").to_str().unwrap(),
        "--aiding",
        "none",
        "-q",
        "-o",
        out.to_str().unwrap(),
    ]);
    let meta = read_metadata(&out, "pignav.processing").unwrap().unwrap();
    let a: serde_json::Value = serde_json::from_str(&meta["alignment"]).unwrap();
    // Truth in the middle of the levelling window, while the tool is surely at rest
    // (at the window's end it may already have rolled a few mm short of the first tick).
    let t_mid = (a["window_start_ns"].as_u64().unwrap() + a["window_end_ns"].as_u64().unwrap()) / 2;
    let truth = IndexedMessages::open(
        &dir.join("truth.mcap"),
        &["/truth/nav"],
        Some((0, t_mid + 1)),
        Order::Reverse,
    )
    .unwrap()
    .next()
    .unwrap()
    .unwrap()
    .decode::<NavState>()
    .unwrap();
    let (roll, pitch) = (
        a["roll_deg"].as_f64().unwrap(),
        a["pitch_deg"].as_f64().unwrap(),
    );
    // Issue threshold 1e-4 deg; the residual is the north gravity term (~5e-6 deg).
    assert!(
        (roll - truth.roll_deg).abs() < 1e-4,
        "roll {roll} vs {}",
        truth.roll_deg
    );
    assert!(
        (pitch - truth.pitch_deg).abs() < 1e-4,
        "pitch {pitch} vs {}",
        truth.pitch_deg
    );
    // Heading from the (noise-free) launch baseline.
    let dh =
        (a["heading_deg"].as_f64().unwrap() - truth.heading_deg + 540.0).rem_euclid(360.0) - 180.0;
    assert!(dh.abs() < 1e-3, "heading off by {dh} deg");
}

#[test]
fn bad_inputs_are_clear_errors() {
    let dir = small_run();
    let tmp = tempfile::tempdir().unwrap();
    let bad = tmp.path().join("bad.csv");
    std::fs::write(&bad, "id,latitude_deg\nX,1\n").unwrap();
    let run = dir.join("run.mcap");
    let r = pignav(&[
        "process",
        run.to_str().unwrap(),
        "--markers",
        bad.to_str().unwrap(),
        "--aiding",
        "none",
        "-q",
    ]);
    assert_eq!(r.status.code(), Some(1));
    let e = String::from_utf8_lossy(&r.stderr);
    assert!(e.contains("bad.csv") && e.contains("line 1"), "{e}");
    let r = pignav(&[
        "process",
        "/nonexistent.mcap",
        "--markers",
        bad.to_str().unwrap(),
        "--aiding",
        "bogus",
    ]);
    assert_eq!(
        r.status.code(),
        Some(2),
        "an unknown aiding mode is a usage error"
    );
}

#[test]
fn an_unknown_odometer_mode_is_a_usage_error_naming_the_modes() {
    // Exit 2 like `--aiding bogus`: the contract's usage-error status.
    let r = pignav(&[
        "process",
        "/nonexistent.mcap",
        "--markers",
        "/nonexistent.csv",
        "--odometer",
        "bogus",
    ]);
    assert_eq!(r.status.code(), Some(2));
    let e = String::from_utf8_lossy(&r.stderr);
    assert!(
        e.contains("'bogus'") && e.contains("--odometer") && e.contains("velocity, position"),
        "{e}"
    );
}
