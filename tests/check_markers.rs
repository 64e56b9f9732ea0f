//! `pignav check-markers` through the CLI on a small simulated run (4 km,
//! markers every 500 m, 100 Hz IMU), with blunders written into copies of
//! its survey.
mod common;

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use common::{ok, pignav};
use nalgebra::Vector3;
use pignav::earth::{Geodetic, enu_from, geodetic_at_enu};
use pignav::markers::{MarkerKind, Survey};
use serde_json::Value;

fn run_dir() -> &'static Path {
    static DIR: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    &DIR.get_or_init(|| {
        common::simulate_short(&[
            "--length-km",
            "4",
            "--marker-spacing-m",
            "500",
            "--imu-rate-hz",
            "100",
            "--seed",
            "5",
        ])
    })
    .1
}

fn errors() -> Value {
    serde_json::from_str(&std::fs::read_to_string(run_dir().join("errors.json")).unwrap()).unwrap()
}

/// Passed markers the simulator gave a blunder, and the passed non-launch markers without one.
fn simulated() -> (BTreeSet<String>, Vec<String>) {
    let e = errors();
    let mut bad = BTreeSet::new();
    let mut good = vec![];
    for m in e["markers"].as_array().unwrap() {
        let id = m["id"].as_str().unwrap().to_string();
        let kind = m["kind"].as_str().unwrap();
        if m["recorded_pass_ns"].is_null() || kind.starts_with("launch") {
            continue;
        }
        if m["blunder_enu_m"].is_null() {
            good.push(id);
        } else {
            bad.insert(id);
        }
    }
    (bad, good)
}

fn check_json(survey: &Path) -> Value {
    let run = run_dir().join("run.mcap");
    let out = ok(&[
        "check-markers",
        run.to_str().unwrap(),
        "--markers",
        survey.to_str().unwrap(),
        "--json",
    ]);
    serde_json::from_slice(&out.stdout).expect("--json prints one JSON object and nothing else")
}

fn suspects(v: &Value) -> BTreeSet<String> {
    v["suspects"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_str().unwrap().to_string())
        .collect()
}

fn write_survey(s: &Survey, name: &str) -> PathBuf {
    let path = run_dir().join(name);
    s.write(std::fs::File::create(&path).unwrap()).unwrap();
    path
}

fn survey() -> Survey {
    Survey::read_path(&run_dir().join("markers.csv")).unwrap()
}

#[test]
fn simulated_survey_flags_only_the_simulator_blunders_and_finds_the_scale() {
    let v = check_json(&run_dir().join("markers.csv"));
    let (bad, _) = simulated();
    assert_eq!(suspects(&v), bad);
    // The combined scale is the mean of the wheels' scales (3 wheels, each
    // N(0, 0.3 %)) except where one is left out. The median of ~8 pairs is
    // good to ~1.2 × 0.3 m / 500 m / √8 ≈ 2.5e-4, and slips (≤ 0.33 m on the
    // mean per bend) bias it low: 5e-4 covers both.
    let scales: Vec<f64> = errors()["odometer"]["scale"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    let mean = scales.iter().sum::<f64>() / scales.len() as f64;
    let k = v["odometer_scale"].as_f64().unwrap();
    assert!(
        (k - mean).abs() < 5e-4,
        "estimated {k}, wheels' mean {mean}"
    );
    // The never-passed marker is reported, launch_start is not.
    let never: Vec<&str> = v["never_passed"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_str().unwrap())
        .collect();
    assert_eq!(never, [errors()["never_passed"].as_str().unwrap()]);
    // Every pair of consecutive passes is in the table, each with its verdict.
    let markers = v["markers"].as_array().unwrap().len();
    assert_eq!(v["pairs"].as_array().unwrap().len(), markers - 1);
}

#[test]
fn a_marker_shifted_by_2_5_m_is_the_suspect() {
    let (bad, good) = simulated();
    let target = &good[good.len() / 2];
    let mut s = survey();
    let ls = s.of_kind(MarkerKind::LaunchStart).next().unwrap().clone();
    let origin = Geodetic::from_deg(ls.latitude_deg, ls.longitude_deg, ls.height_m);
    let m = s.markers.iter_mut().find(|m| &m.id == target).unwrap();
    let p = enu_from(
        &origin,
        &Geodetic::from_deg(m.latitude_deg, m.longitude_deg, m.height_m),
    );
    // 2.5 m towards north-east: the smallest blunder class of the issue (2 m)
    // plus margin, in a direction neither along nor across on purpose.
    let moved = geodetic_at_enu(&origin, &(p + Vector3::new(1.768, 1.768, 0.0)));
    m.latitude_deg = moved.lat_rad.to_degrees();
    m.longitude_deg = moved.lon_rad.to_degrees();
    let v = check_json(&write_survey(&s, "shifted.csv"));
    let mut expect = bad.clone();
    expect.insert(target.clone());
    assert_eq!(suspects(&v), expect);
    let mk = v["markers"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["id"] == target.as_str())
        .unwrap();
    assert_eq!(mk["verdict"], "suspect");
    // Its leave-one-out residual is the shift, within the survey and odometer
    // noise of the prediction (1σ ~0.2 m per component: 0.6 m is 3σ).
    let r = (mk["residual_along_m"].as_f64().unwrap().powi(2)
        + mk["residual_cross_m"].as_f64().unwrap().powi(2))
    .sqrt();
    assert!((r - 2.5).abs() < 0.6, "{mk}");
}

#[test]
fn swapped_neighbour_ids_are_both_suspects() {
    let (bad, good) = simulated();
    let mut s = survey();
    // Two neighbours in survey (chainage) order, both passed and without a
    // simulator blunder.
    let idx: Vec<usize> = (0..s.markers.len())
        .filter(|&i| good.contains(&s.markers[i].id))
        .collect();
    let (a, b) = idx
        .windows(2)
        .find(|w| w[1] == w[0] + 1)
        .map(|w| (w[0], w[1]))
        .unwrap();
    let (ida, idb) = (s.markers[a].id.clone(), s.markers[b].id.clone());
    s.markers[a].id = idb.clone();
    s.markers[b].id = ida.clone();
    let v = check_json(&write_survey(&s, "swapped.csv"));
    let mut expect = bad.clone();
    expect.insert(ida);
    expect.insert(idb);
    assert_eq!(suspects(&v), expect);
}

#[test]
fn passes_not_in_the_survey_are_reported_not_fatal() {
    let (_, good) = simulated();
    let mut s = survey();
    let gone = good[1].clone();
    s.markers.retain(|m| m.id != gone);
    let v = check_json(&write_survey(&s, "without.csv"));
    let unknown = v["unknown_passes"].as_array().unwrap();
    assert_eq!(unknown.len(), 1);
    assert_eq!(unknown[0]["id"], gone.as_str());
    assert_eq!(unknown[0]["reason"], "id not in the survey");
}

#[test]
fn table_output_and_determinism() {
    let run = run_dir().join("run.mcap");
    let survey = run_dir().join("markers.csv");
    let args = [
        "check-markers",
        run.to_str().unwrap(),
        "--markers",
        survey.to_str().unwrap(),
    ];
    let a = ok(&args);
    let b = ok(&args);
    assert_eq!(a.stdout, b.stdout, "same input, same report");
    let text = String::from_utf8(a.stdout).unwrap();
    assert!(text.contains("odo chord m") && text.contains("survey m") && text.contains("norm"));
    assert!(text.contains("suspect markers:"), "{text}");
    let mut json_args = args.to_vec();
    json_args.push("--json");
    assert_eq!(ok(&json_args).stdout, ok(&json_args).stdout);
}

#[test]
fn bad_input_exits_1_with_a_clear_message() {
    let dir = run_dir();
    let survey = dir.join("markers.csv");
    // A survey with a duplicate id.
    let text = std::fs::read_to_string(&survey).unwrap();
    let mut lines: Vec<&str> = text.lines().collect();
    let dup = lines[3].to_string();
    lines.push(&dup);
    let dup_path = dir.join("dup.csv");
    std::fs::write(&dup_path, lines.join("\n") + "\n").unwrap();
    let run = dir.join("run.mcap");
    let out = pignav(&[
        "check-markers",
        run.to_str().unwrap(),
        "--markers",
        dup_path.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("duplicate id") && err.contains("dup.csv"),
        "{err}"
    );
    // A file without the run topics (the truth file).
    let truth = dir.join("truth.mcap");
    let out = pignav(&[
        "check-markers",
        truth.to_str().unwrap(),
        "--markers",
        survey.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("truth.mcap") && err.contains("/imu"), "{err}");
    assert!(out.stdout.is_empty());
    // A missing run file.
    let out = pignav(&[
        "check-markers",
        "/nonexistent/run.mcap",
        "--markers",
        survey.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/run.mcap"));
    assert!(out.stdout.is_empty(), "--json prints nothing on error");
}
