//! The default `pignav process` (odometer, zero velocity and markers; forward
//! and backward filters merged) through the CLI, on the shipped fixture.
mod common;

use std::path::{Path, PathBuf};

use common::ok;
use pignav::io::{IndexedMessages, Order, read_summary};
use pignav::markers::{MarkerKind, Survey};
use pignav::msg::{MarkerResidual, NavState};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/demo")
        .join(name)
}

fn process(survey: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    let run = fixture("run.mcap");
    let mut args = vec![
        "process",
        run.to_str().unwrap(),
        "--markers",
        survey.to_str().unwrap(),
        "-q",
        "-o",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    ok(&args)
}

fn evaluate(out: &Path, survey: &Path) -> serde_json::Value {
    let truth = fixture("truth.mcap");
    let o = ok(&[
        "evaluate",
        out.to_str().unwrap(),
        "--truth",
        truth.to_str().unwrap(),
        "--markers",
        survey.to_str().unwrap(),
        "--json",
    ]);
    serde_json::from_slice(&o.stdout).unwrap()
}

fn residuals(out: &Path) -> Vec<MarkerResidual> {
    IndexedMessages::open(out, &["/nav/markers"], None, Order::Forward)
        .unwrap()
        .map(|m| m.unwrap().decode().unwrap())
        .collect()
}

#[test]
fn smoothed_output_is_accurate_complete_and_deterministic() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out.mcap");
    let survey = fixture("markers.csv");
    process(&survey, &out, &["--diagnostics"]);
    let s = read_summary(&out).unwrap();
    let n = |t: &str| s.message_count_by_topic.get(t).copied().unwrap_or(0);
    for t in [
        "/nav/smoothed",
        "/nav/fix",
        "/nav/pose",
        "/nav/forward",
        "/nav/backward",
        "/nav/route",
        "/nav/events",
    ] {
        assert!(n(t) > 0, "{t} missing");
    }
    assert_eq!(
        n("/nav/markers") as usize,
        Survey::read_path(&survey).unwrap().markers.len()
    );
    let first: NavState = IndexedMessages::open(&out, &["/nav/smoothed"], None, Order::Forward)
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .decode()
        .unwrap();
    let sig = first
        .position_sigma_enu
        .expect("the smoothed solution carries its sigmas");
    assert!(sig.x > 0.0 && sig.z > 0.0);
    let e = evaluate(&out, &survey);
    // Free inertial drifts hundreds of metres on this fixture (README); aided and
    // smoothed, with markers every ~300 m, the error is at the level of the markers'
    // own survey error (0.10 m horizontal, 0.15 m vertical, 1σ): today H80 ≈ 0.12 m,
    // V80 ≈ 0.09 m; 0.3 m / 0.3 m (about three survey sigmas) guard against
    // regressions.
    let h80 = e["horizontal_m"]["p80"].as_f64().unwrap();
    let v80 = e["vertical_m"]["p80"].as_f64().unwrap();
    eprintln!("fixture H80 {h80:.3} m, V80 {v80:.3} m");
    assert!(h80 < 0.3 && v80 < 0.3, "H80 {h80} V80 {v80}");
    // Byte-identical on a second run.
    let again = tmp.path().join("again.mcap");
    process(&survey, &again, &["--diagnostics"]);
    assert_eq!(std::fs::read(&out).unwrap(), std::fs::read(&again).unwrap());
}

#[test]
fn the_smoother_beats_the_forward_filter_alone() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out.mcap");
    let survey = fixture("markers.csv");
    process(&survey, &out, &["--diagnostics"]);
    let s = evaluate(&out, &survey);
    let truth = fixture("truth.mcap");
    let f = ok(&[
        "evaluate",
        out.to_str().unwrap(),
        "--truth",
        truth.to_str().unwrap(),
        "--topic",
        "/nav/forward",
        "--json",
    ]);
    let f: serde_json::Value = serde_json::from_slice(&f.stdout).unwrap();
    let (fh, sh) = (
        f["horizontal_m"]["p95"].as_f64().unwrap(),
        s["horizontal_m"]["p95"].as_f64().unwrap(),
    );
    // The smoother uses the markers on both sides of every point, the forward
    // filter only those behind it: on this fixture H95 0.13 m against 1.0 m
    // today. Half is a margin the merge must keep.
    assert!(sh < 0.5 * fh, "smoothed H95 {sh} m vs forward {fh} m");
}

/// Rewrites the fixture survey with `edit` applied to the marker `id`.
fn edited_survey(
    dir: &Path,
    id: &str,
    edit: impl Fn(&mut pignav::markers::SurveyMarker),
) -> PathBuf {
    let mut s = Survey::read_path(&fixture("markers.csv")).unwrap();
    edit(s.markers.iter_mut().find(|m| m.id == id).unwrap());
    let p = dir.join(format!("survey-{id}.csv"));
    s.write(std::fs::File::create(&p).unwrap()).unwrap();
    p
}

#[test]
fn a_blunder_marker_is_rejected_and_does_not_corrupt_the_solution() {
    let tmp = tempfile::tempdir().unwrap();
    // 20 m north: within the simulator's 5-50 m blunder range.
    let bad = edited_survey(tmp.path(), "M002", |m| m.latitude_deg += 20.0 / 111_250.0);
    let out = tmp.path().join("out.mcap");
    process(&bad, &out, &[]);
    let r = residuals(&out);
    let m = r.iter().find(|r| r.marker_id == "M002").unwrap();
    assert!(!m.used && m.reason.starts_with("gated"), "{m:?}");
    // Its residual shows the blunder (north, about 20 m).
    assert!((m.residual_enu_m.unwrap().y - 20.0).abs() < 2.0, "{m:?}");
    // Rejected, the blunder leaves no 20 m trace: the error stays near the level
    // of the clean run (H95 ≈ 0.13 m today, see the accuracy test above; one
    // marker fewer lengthens one interval, hence the margin to 0.5 m).
    let e = evaluate(&out, &bad);
    assert!(e["horizontal_m"]["p95"].as_f64().unwrap() < 0.5, "{e}");
    let events: Vec<String> = IndexedMessages::open(&out, &["/nav/events"], None, Order::Forward)
        .unwrap()
        .map(|m| {
            m.unwrap()
                .decode::<foxglove::messages::Log>()
                .unwrap()
                .message
        })
        .collect();
    assert!(
        events.iter().any(|e| e.contains("marker M002 rejected")),
        "{events:?}"
    );
}

#[test]
fn control_markers_are_never_used_and_their_residuals_reported() {
    let tmp = tempfile::tempdir().unwrap();
    let s = edited_survey(tmp.path(), "M003", |m| m.kind = MarkerKind::Control);
    let out = tmp.path().join("out.mcap");
    process(&s, &out, &[]);
    let r = residuals(&out);
    let c = r.iter().find(|r| r.marker_id == "M003").unwrap();
    assert!(!c.used && c.reason.starts_with("control"), "{c:?}");
    assert!(c.pass_time_ns > 0);
    let res = c.residual_enu_m.unwrap();
    // An independent check point: its residual is the solution's error plus DGPS
    // noise (0.1 m); a few decimetres, far from zero-by-construction.
    assert!(res.x.hypot(res.y) < 2.0, "{c:?}");
    let used = r.iter().filter(|r| r.used).count();
    assert!(used >= 1);
    // `--aiding odometer` uses no markers at all.
    let out2 = tmp.path().join("odo.mcap");
    process(&s, &out2, &["--aiding", "odometer"]);
    assert!(residuals(&out2).iter().all(|r| !r.used));
}

#[test]
fn cross_validation_checks_every_used_marker_without_it() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out.mcap");
    let survey = fixture("markers.csv");
    process(&survey, &out, &["--cross-validate"]);
    let cv: Vec<MarkerResidual> =
        IndexedMessages::open(&out, &["/nav/crossval"], None, Order::Forward)
            .unwrap()
            .map(|m| m.unwrap().decode().unwrap())
            .collect();
    let used: Vec<String> = residuals(&out)
        .into_iter()
        .filter(|r| r.used)
        .map(|r| r.marker_id)
        .collect();
    // Every marker the solution used is checked once, and only markers.
    let mut ids: Vec<String> = cv.iter().map(|r| r.marker_id.clone()).collect();
    ids.sort();
    let mut want = used.clone();
    want.sort();
    assert_eq!(ids, want);
    for r in &cv {
        let e = r.residual_enu_m.unwrap();
        let s = r.residual_sigma_enu_m.unwrap();
        // Survey minus the solution without the marker: the survey error (0.1 m
        // 1σ) plus the solution's error over twice the marker spacing (~600 m
        // here): within 4σ of its own reported sigma on every axis, and that
        // sigma is at least the survey's.
        assert!(s.x >= 0.1 && s.y >= 0.1 && s.z >= 0.15, "{r:?}");
        assert!(
            e.x.abs() < 4.0 * s.x && e.y.abs() < 4.0 * s.y && e.z.abs() < 4.0 * s.z,
            "{r:?}"
        );
        assert!(r.reason.starts_with("leave-one-out"), "{r:?}");
    }
    // The summary by spacing is in the processing metadata.
    let meta = pignav::io::read_metadata(&out, "pignav.processing")
        .unwrap()
        .unwrap();
    let classes: serde_json::Value = serde_json::from_str(&meta["crossval"]).unwrap();
    let n: u64 = classes
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["markers"].as_u64().unwrap())
        .sum();
    assert!(n > 0 && n as usize <= cv.len(), "{classes}");
    // The estimate's 10-90 % range over resampled markers: none under five
    // markers (the fixture's classes hold one or two), else ordered.
    for c in classes.as_array().unwrap() {
        for key in ["solution_h80_interval_m", "solution_v80_interval_m"] {
            let iv = &c[key];
            if c["markers"].as_u64().unwrap() < 5 {
                assert!(iv.is_null(), "{c}");
            } else {
                assert!(iv[0].as_f64().unwrap() <= iv[1].as_f64().unwrap(), "{c}");
            }
        }
    }
    // evaluate compares them with the truth: the residual holds the
    // prediction's true error plus the survey error (0.10 m per axis) and the
    // pass-time jitter (0.05 s × 3 m/s), so its 80 % level is at least the
    // true error's and within 1 m of it on this fixture.
    let e = evaluate(&out, &survey);
    let c = &e["crossval"];
    assert_eq!(c["markers"].as_u64().unwrap() as usize, cv.len(), "{c}");
    let (r, t) = (
        c["residual_h80_m"].as_f64().unwrap(),
        c["true_error_h80_m"].as_f64().unwrap(),
    );
    assert!(r >= 0.8 * t && r < t + 1.0, "{c}");
    // Each marker's figures, for pooling runs: one per residual, in pass
    // order, and the aggregate's 80 % levels are theirs (nearest rank, as
    // `Percentiles`; exact, the same numbers).
    let per = c["per_marker"].as_array().unwrap();
    assert_eq!(per.len(), cv.len(), "{c}");
    let p80 = |key: &str| {
        let mut v: Vec<f64> = per.iter().map(|m| m[key].as_f64().unwrap()).collect();
        v.sort_by(f64::total_cmp);
        v[((0.8 * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1]
    };
    assert_eq!(p80("residual_h_m"), r, "{c}");
    assert_eq!(p80("true_error_h_m"), t, "{c}");
    assert!(
        per.iter()
            .all(|m| m["noise_var_h_m2"].as_f64().unwrap() > 0.0),
        "{c}"
    );
}

#[test]
fn separation_is_backward_minus_forward_and_small_on_a_clean_run() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out.mcap");
    let survey = fixture("markers.csv");
    process(&survey, &out, &["--diagnostics"]);
    let read = |topic: &str| -> Vec<NavState> {
        IndexedMessages::open(&out, &[topic], None, Order::Forward)
            .unwrap()
            .map(|m| m.unwrap().decode().unwrap())
            .collect()
    };
    let (f, b, s) = (
        read("/nav/forward"),
        read("/nav/backward"),
        read("/nav/smoothed"),
    );
    let sep: Vec<pignav::msg::Separation> =
        IndexedMessages::open(&out, &["/nav/separation"], None, Order::Forward)
            .unwrap()
            .map(|m| m.unwrap().decode().unwrap())
            .collect();
    // One per /nav/smoothed epoch.
    assert_eq!(sep.len(), s.len());
    let geo = |n: &NavState| {
        pignav::earth::Geodetic::from_deg(n.latitude_deg, n.longitude_deg, n.height_m)
    };
    let mut beyond = 0usize;
    for ((m, f), b) in sep.iter().zip(&f).zip(&b) {
        assert_eq!(m.timestamp_ns, f.timestamp_ns);
        // Backward minus forward, to 1 mm (the NavState's own degree rounding is far finer).
        let d = pignav::earth::enu_from(&geo(f), &geo(b));
        let p = m.position_enu_m.unwrap();
        assert!((d.x - p.x).abs() < 1e-3 && (d.y - p.y).abs() < 1e-3 && (d.z - p.z).abs() < 1e-3);
        // Normalized by the combined sigma of the two filters.
        let (sf, sb) = (f.position_sigma_enu.unwrap(), b.position_sigma_enu.unwrap());
        let n = m.position_normalized.unwrap();
        assert!((n.x - p.x / sf.x.hypot(sb.x)).abs() < 1e-6, "{m:?}");
        if n.x.abs().max(n.y.abs()).max(n.z.abs()) > 3.0 {
            beyond += 1;
        }
    }
    // Two filters with honest sigmas agree within 3 combined sigmas almost
    // everywhere on a clean run (0 % today; 5 % allows a bend or a stall).
    assert!(
        beyond * 20 < sep.len(),
        "{beyond} of {} beyond 3 sigma",
        sep.len()
    );
    let meta = pignav::io::read_metadata(&out, "pignav.processing")
        .unwrap()
        .unwrap();
    let q: serde_json::Value = serde_json::from_str(&meta["quality"]).unwrap();
    assert!(q["share_beyond_3_sigma"].as_f64().unwrap() < 0.05, "{q}");
    // Nothing is flagged on a clean run: the flag level is the one an honest
    // run of this length reaches once in a thousand (above 3σ).
    assert!(q["flag_level_sigma"].as_f64().unwrap() > 3.0, "{q}");
    assert_eq!(q["flagged_stretches"].as_array().unwrap().len(), 0, "{q}");
}

#[test]
fn innovations_are_windowed_by_chainage_and_consistent_on_a_clean_run() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out.mcap");
    let survey = fixture("markers.csv");
    process(&survey, &out, &["--innovation-window-m", "100"]);
    let w: Vec<pignav::msg::InnovationWindow> =
        IndexedMessages::open(&out, &["/nav/innovations"], None, Order::Forward)
            .unwrap()
            .map(|m| m.unwrap().decode().unwrap())
            .collect();
    for kind in ["odometer_velocity", "non_holonomic", "marker"] {
        for pass in ["forward", "backward"] {
            assert!(
                w.iter().any(|w| w.measurement == kind && w.pass == pass),
                "no {pass} {kind} window"
            );
        }
    }
    for m in &w {
        // 100 m bins from chainage 0; the sums are what the expectation says.
        assert!(m.start_distance_m >= 0.0 && m.start_distance_m % 100.0 == 0.0);
        assert_eq!(m.end_distance_m - m.start_distance_m, 100.0);
        assert_eq!(m.expected, f64::from(m.count));
        assert!((m.ratio - m.nis_sum / m.expected).abs() < 1e-12);
        // A clean run has no flagged window (beyond the 99.9 % point of
        // chi-square and twice its expectation).
        assert!(!pignav::pipeline::innovations::window_flagged(m), "{m:?}");
    }
    let meta = pignav::io::read_metadata(&out, "pignav.processing")
        .unwrap()
        .unwrap();
    let c: serde_json::Value = serde_json::from_str(&meta["innovations"]).unwrap();
    for v in c.as_array().unwrap() {
        assert!(v["flagged"].as_array().unwrap().is_empty(), "{v}");
        let verdict = v["verdict"].as_str().unwrap();
        assert!(verdict == "consistent" || verdict == "conservative", "{v}");
    }
}

#[test]
fn stats_name_every_pass_and_stage_with_its_time() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out.mcap");
    let o = process(&fixture("markers.csv"), &out, &["--stats"]);
    let err = String::from_utf8_lossy(&o.stderr);
    let rows: Vec<Vec<&str>> = err
        .lines()
        .filter_map(|l| l.strip_prefix("process --stats:"))
        .map(|l| l.split_whitespace().collect())
        .collect();
    for (pass, stage) in [
        ("forward", "read"),
        ("forward", "forward"),
        ("backward", "read"),
        ("backward", "backward"),
        ("copy", "copy"),
        ("write", "/nav/*"),
    ] {
        let row = rows
            .iter()
            .find(|r| r[0] == pass && r[1] == stage)
            .unwrap_or_else(|| panic!("no {pass} {stage} row in\n{err}"));
        // Busy and blocked seconds: finite and non-negative.
        let n = row.len();
        for v in &row[n - 2..] {
            let x: f64 = v.parse().unwrap();
            assert!(x.is_finite() && x >= 0.0, "{row:?}");
        }
    }
    // The filters' stages pass batches on.
    let batches = |p: &str| rows.iter().find(|r| r[0] == p && r[1] == p).unwrap()[2];
    assert!(batches("forward").parse::<u64>().unwrap() > 0);
}

#[test]
fn each_marker_has_a_combined_verdict_with_its_numbers() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out.mcap");
    process(&fixture("markers.csv"), &out, &[]);
    for r in residuals(&out) {
        if r.used {
            // Used, and check-markers finds nothing against it.
            assert_eq!(r.verdict, "consistent", "{r:?}");
            assert!(
                r.verdict_detail
                    .contains("check-markers: consistent (chi-square"),
                "{r:?}"
            );
        } else {
            assert!(r.verdict != "consistent" && !r.verdict.is_empty(), "{r:?}");
        }
    }
    // A 20 m blunder: rejected by the gate, and check-markers points at it too.
    let bad = edited_survey(tmp.path(), "M002", |m| m.latitude_deg += 20.0 / 111_250.0);
    let out = tmp.path().join("bad.mcap");
    process(&bad, &out, &[]);
    let r = residuals(&out);
    let m = r.iter().find(|r| r.marker_id == "M002").unwrap();
    assert_eq!(m.verdict, "rejected", "{m:?}");
    assert!(
        m.verdict_detail
            .starts_with("gate: rejected; check-markers: suspect"),
        "{m:?}"
    );
}

/// Issue 11: a blunder marker accepted with gating disabled stands out at its
/// chainage, in the marker innovations (both passes apply it) and in the
/// forward/backward separation; with the gate (the default) nothing does.
#[test]
fn an_ungated_blunder_stands_out_at_its_chainage() {
    let tmp = tempfile::tempdir().unwrap();
    let bad = edited_survey(tmp.path(), "M002", |m| m.latitude_deg += 20.0 / 111_250.0);
    let out = tmp.path().join("ungated.mcap");
    process(
        &bad,
        &out,
        &["--no-marker-gate", "--innovation-window-m", "100"],
    );
    let r = residuals(&out);
    let m = r.iter().find(|r| r.marker_id == "M002").unwrap();
    assert!(m.used, "gating is off: {m:?}");
    let d = m.distance_m;
    let flagged = common::flagged_windows(&out, "marker");
    // The blunder's own window is flagged (the first filter to meet it sees
    // a 20 m innovation against sub-metre sigmas).
    assert!(
        flagged
            .iter()
            .any(|w| w.start_distance_m <= d && d < w.end_distance_m),
        "no flagged marker window at {d:.0} m: {flagged:?}"
    );
    let meta = pignav::io::read_metadata(&out, "pignav.processing")
        .unwrap()
        .unwrap();
    assert_eq!(meta["marker_gate"], "off");
    // The separation is beyond 3 sigma somewhere within 100 m of the blunder.
    let q: serde_json::Value = serde_json::from_str(&meta["quality"]).unwrap();
    let near = |key: &str| {
        q[key]
            .as_array()
            .unwrap()
            .iter()
            .any(|s| s[0].as_f64().unwrap() <= d + 100.0 && s[1].as_f64().unwrap() >= d - 100.0)
    };
    assert!(
        near("worst_stretches"),
        "no separation stretch near {d:.0} m: {q}"
    );
    // And it is flagged: its peak passes the route's once-in-a-thousand level.
    assert!(
        near("flagged_stretches"),
        "the stretch near {d:.0} m is not flagged: {q}"
    );

    // Gated (the default), the blunder is rejected and no marker window stands out.
    let out = tmp.path().join("gated.mcap");
    process(&bad, &out, &["--innovation-window-m", "100"]);
    assert_eq!(common::flagged_windows(&out, "marker").len(), 0);
}

#[test]
fn odometer_as_position_is_accurate_consistent_and_named_in_the_metadata() {
    let tmp = tempfile::tempdir().unwrap();
    let survey = fixture("markers.csv");
    let out = tmp.path().join("pos.mcap");
    // --strict: exits 1 if the innovations (zIII included) are inconsistent.
    process(&survey, &out, &["--odometer", "position", "--strict"]);
    let e = evaluate(&out, &survey);
    // The same guard as the velocity mode's (about three survey sigmas; today
    // H80 ≈ 0.14 m, V80 ≈ 0.08 m against 0.12 / 0.09 m with --odometer velocity).
    let h80 = e["horizontal_m"]["p80"].as_f64().unwrap();
    let v80 = e["vertical_m"]["p80"].as_f64().unwrap();
    eprintln!("fixture, odometer as position: H80 {h80:.3} m, V80 {v80:.3} m");
    assert!(h80 < 0.3 && v80 < 0.3, "H80 {h80} V80 {v80}");
    let meta = |p: &Path| {
        pignav::io::read_metadata(p, "pignav.processing")
            .unwrap()
            .unwrap()["odometer"]
            .clone()
    };
    assert_eq!(meta(&out), "position");
    let w: Vec<pignav::msg::InnovationWindow> =
        IndexedMessages::open(&out, &["/nav/innovations"], None, Order::Forward)
            .unwrap()
            .map(|m| m.unwrap().decode().unwrap())
            .collect();
    for pass in ["forward", "backward"] {
        assert!(
            w.iter()
                .any(|w| w.measurement == "odometer_position" && w.pass == pass),
            "no {pass} odometer_position window"
        );
        assert!(
            !w.iter()
                .any(|w| w.measurement == "odometer_velocity" && w.pass == pass),
            "zIV applied in position mode"
        );
    }
    let vel = tmp.path().join("vel.mcap");
    process(&survey, &vel, &[]);
    assert_eq!(meta(&vel), "velocity");
}

/// distance_m of each message on `topic`, by time.
fn chainage(path: &Path, topic: &str) -> Vec<(u64, f64)> {
    IndexedMessages::open(path, &[topic], None, Order::Forward)
        .unwrap()
        .map(|m| {
            let s: NavState = m.unwrap().decode().unwrap();
            (s.timestamp_ns, s.distance_m)
        })
        .collect()
}

#[test]
fn the_chainage_is_the_smoothed_path_length_not_the_raw_wheel_count() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out.mcap");
    process(&fixture("markers.csv"), &out, &["--diagnostics"]);
    let truth = chainage(&fixture("truth.mcap"), "/truth/nav");
    // The truth's chainage at each epoch time (truth at 10 Hz, as the output).
    let worst = |topic: &str| {
        let mut k = 0;
        let mut worst: f64 = 0.0;
        for (t, d) in chainage(&out, topic) {
            while k + 1 < truth.len() && truth[k + 1].0 <= t {
                k += 1;
            }
            if truth[k].0 == t {
                worst = worst.max((d - truth[k].1).abs());
            }
        }
        worst
    };
    let (smoothed, forward) = (worst("/nav/smoothed"), worst("/nav/forward"));
    // The smoothed path length is off by at most the along-track position
    // errors at its two ends (each under 0.5 m on this fixture; 0.42 m worst
    // today); the forward filter's chainage is the wheels' count, off by the
    // odometer's scale error over the run (4.2 m today, 45 m after 20 km on
    // the benchmark runs).
    assert!(
        smoothed < 1.0,
        "smoothed chainage off by up to {smoothed} m"
    );
    assert!(
        forward > 4.0 * smoothed,
        "forward {forward} m, smoothed {smoothed} m"
    );
}
