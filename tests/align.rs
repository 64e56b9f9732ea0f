//! `pignav align` and the alignment in `process` (issue 4), end to end on
//! simulated runs with short launch traps.

mod common;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use common::{ok, pignav, simulate};
use pignav::io::{IndexedMessages, Order};
use serde_json::Value;

/// The simulate arguments of the base run (see `run_dir`).
const BASE_RUN: [&str; 12] = [
    "--length-km",
    "0.3",
    "--seed",
    "5",
    "--truth-rate-hz",
    "10",
    "--warmup-s",
    "60",
    "--vibration-s",
    "120",
    "--quiet-s",
    "400",
];

/// A 0.3 km run: warm-up 60 s, vibration 120 s, quiet 400 s; seed 5.
fn run_dir() -> &'static Path {
    static DIR: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    &DIR.get_or_init(|| simulate(&BASE_RUN)).1
}

fn align_json(dir: &Path) -> Value {
    let out = ok(&[
        "align",
        dir.join("run.mcap").to_str().unwrap(),
        "--markers",
        dir.join("markers.csv").to_str().unwrap(),
        "--json",
    ]);
    serde_json::from_slice(&out.stdout).unwrap()
}

fn errors(dir: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("errors.json")).unwrap()).unwrap()
}

/// Mean truth roll and pitch (deg) over [t0, t1] ns.
fn truth_roll_pitch(dir: &Path, t0: u64, t1: u64) -> (f64, f64) {
    let (mut n, mut r, mut p) = (0.0, 0.0, 0.0);
    for m in IndexedMessages::open(
        &dir.join("truth.mcap"),
        &["/truth/nav"],
        Some((t0, t1)),
        Order::Forward,
    )
    .unwrap()
    {
        let s: pignav::msg::NavState = m.unwrap().decode().unwrap();
        r += s.roll_deg;
        p += s.pitch_deg;
        n += 1.0;
    }
    assert!(n > 0.0);
    (r / n, p / n)
}

#[test]
fn align_finds_the_quiet_interval_and_levels_to_the_accelerometer_limit() {
    let dir = run_dir();
    let v = align_json(dir);
    let a = &v["alignment"];
    let launch = &errors(dir)["launch"];
    let vib_end_s = launch["vibration_end_ns"].as_f64().unwrap() * 1e-9;
    let q0_s = a["phases"]["quiet_start_ns"].as_f64().unwrap() * 1e-9;
    // Issue 4: within 30 s of the truth (1 s bins, 5 s vibration ramp).
    assert!((q0_s - vib_end_s).abs() <= 30.0, "{q0_s} vs {vib_end_s}");
    assert_eq!(a["phases"]["quiet_ends_at_departure"], true);
    assert_eq!(a["heading_source"], "launch_start -> launch_end baseline");
    // Roll and pitch against the truth: at rest the accelerometer errors tilt
    // the level by (bias + misalignment·g)/g, 1σ ≈ √(100² + 97²) µg / g ≈ 0.008 deg;
    // 0.03 deg is ~4σ for this fixed seed.
    let (t0, t1) = (
        a["window_start_ns"].as_u64().unwrap(),
        a["window_end_ns"].as_u64().unwrap(),
    );
    let (r, p) = truth_roll_pitch(dir, t0, t1);
    let roll = a["roll_rad"].as_f64().unwrap().to_degrees();
    let pitch = a["pitch_rad"].as_f64().unwrap().to_degrees();
    assert!(
        ((roll - r + 180.0).rem_euclid(360.0) - 180.0).abs() < 0.03,
        "{roll} vs {r}"
    );
    assert!((pitch - p).abs() < 0.03, "{pitch} vs {p}");
    // A nominal IMU is not out of class (χ² beyond the 99.99 % quantile).
    assert_ne!(a["diagnostics"]["verdict"], "out_of_class", "{a}");
    // The readable report names the phases and the verdict; deterministic JSON.
    let t = ok(&[
        "align",
        dir.join("run.mcap").to_str().unwrap(),
        "--markers",
        dir.join("markers.csv").to_str().unwrap(),
    ]);
    let text = String::from_utf8(t.stdout).unwrap();
    assert!(
        text.contains("vibration") && text.contains("IMU verdict"),
        "{text}"
    );
    assert_eq!(align_json(dir), v);
}

#[test]
fn an_imu_ten_times_its_class_is_out_of_class() {
    let (_tmp, dir) = simulate(&[&BASE_RUN[..], &["--imu-error-scale", "10"]].concat());
    let e = errors(&dir);
    // The drawn class sigma is scaled: 0.5 deg/h instead of 0.05.
    let s = e["gyro"]["bias_sigma"].as_f64().unwrap().to_degrees() * 3600.0;
    assert!((s - 0.5).abs() < 1e-9, "{s}");
    let v = align_json(&dir);
    assert_eq!(
        v["alignment"]["diagnostics"]["verdict"], "out_of_class",
        "{v}"
    );
}

#[test]
fn a_trap_without_a_quiet_interval_falls_back_with_a_warning() {
    // Vibration until 40 s before departure: the 10 s margin leaves 30 s of quiet.
    let (_tmp, dir) = simulate(&[
        "--length-km",
        "0.3",
        "--seed",
        "6",
        "--truth-rate-hz",
        "10",
        "--warmup-s",
        "300",
        "--vibration-s",
        "200",
        "--quiet-s",
        "40",
    ]);
    let out = ok(&[
        "align",
        dir.join("run.mcap").to_str().unwrap(),
        "--markers",
        dir.join("markers.csv").to_str().unwrap(),
        "--json",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no quiet interval longer than 120 s"), "{err}");
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    let p = &v["alignment"]["phases"];
    assert_eq!(p["quiet_ends_at_departure"], false);
    assert_eq!(p["confidence"], "low");
    // The best interval is the calm warm-up before the vibration (300 s).
    assert!(
        p["quiet_end_ns"].as_u64().unwrap() <= 301_000_000_000,
        "{p}"
    );
}

#[test]
fn process_writes_the_alignment_message_and_event() {
    let dir = run_dir();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out.mcap");
    ok(&[
        "process",
        dir.join("run.mcap").to_str().unwrap(),
        "--markers",
        dir.join("markers.csv").to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "-q",
    ]);
    let msgs: Vec<pignav::msg::Alignment> =
        IndexedMessages::open(&out, &["/nav/alignment"], None, Order::Forward)
            .unwrap()
            .map(|m| m.unwrap().decode().unwrap())
            .collect();
    assert_eq!(msgs.len(), 1);
    let m = &msgs[0];
    // The same alignment as `align` reports (one function, same input).
    let a = &align_json(dir)["alignment"];
    assert!((m.roll_deg - a["roll_rad"].as_f64().unwrap().to_degrees()).abs() < 1e-9);
    assert_eq!(
        m.quiet_start_ns,
        a["phases"]["quiet_start_ns"].as_u64().unwrap()
    );
    assert_eq!(m.heading_source, "launch_start -> launch_end baseline");
    let events: Vec<String> = IndexedMessages::open(&out, &["/nav/events"], None, Order::Forward)
        .unwrap()
        .map(|m| {
            let l: foxglove::messages::Log = m.unwrap().decode().unwrap();
            l.message
        })
        .collect();
    assert!(
        events
            .iter()
            .any(|e| e.starts_with("alignment: quiet interval")),
        "{events:?}"
    );
}

#[test]
fn bad_input_exits_1_naming_the_file() {
    let dir = run_dir();
    let tmp = tempfile::tempdir().unwrap();
    let missing = tmp.path().join("nope.mcap");
    let o = pignav(&[
        "align",
        missing.to_str().unwrap(),
        "--markers",
        dir.join("markers.csv").to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("nope.mcap"));
    // A survey without launch_start: no known latitude.
    let survey = tmp.path().join("s.csv");
    let text = std::fs::read_to_string(dir.join("markers.csv")).unwrap();
    let kept: Vec<&str> = text
        .lines()
        .filter(|l| !l.contains("launch_start"))
        .collect();
    std::fs::write(&survey, kept.join("\n") + "\n").unwrap();
    let o = pignav(&[
        "align",
        dir.join("run.mcap").to_str().unwrap(),
        "--markers",
        survey.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("launch_start") && err.contains("s.csv"),
        "{err}"
    );
}
