//! Reliability under bad input and faults (issue 9), through the CLI: each
//! test injects one fault into a small simulated run and asserts the exit
//! status, the message (file, topic, time) and what the output holds.
mod common;

use std::path::{Path, PathBuf};
use std::process::Output;
use std::sync::OnceLock;

use common::{
    flagged_windows, ok, pignav, rewrite, rewrite_imu, rewrite_odometer, truncate, worst_flagged,
};
use foxglove::messages::Log;
use pignav::io::{IndexedMessages, Order, read_summary, scan};
use pignav::msg::{MarkerResidual, NavState};

/// Simulates a run at 100 Hz (truth 10 Hz) with markers every 300 m and a
/// short launch trap (1 min warm-up and vibration, 11 min quiet), `args` added.
fn short_run(args: &[&str]) -> (tempfile::TempDir, PathBuf) {
    let mut all = vec![
        "--imu-rate-hz",
        "100",
        "--truth-rate-hz",
        "10",
        "--marker-spacing-m",
        "300",
    ];
    all.extend_from_slice(args);
    common::simulate_short(&all)
}

/// A 1 km run at 100 Hz with a short launch trap, made once.
fn base() -> &'static Path {
    static DIR: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    &DIR.get_or_init(|| short_run(&["--length-km", "1", "--seed", "9"]))
        .1
}

fn run() -> PathBuf {
    base().join("run.mcap")
}

fn survey() -> PathBuf {
    base().join("markers.csv")
}

/// `pignav process IN --markers SURVEY -q -o OUT [extra]` on the base run's survey.
fn process(input: &Path, out: &Path, extra: &[&str]) -> Output {
    process_with(input, &survey(), out, extra)
}

/// `pignav process IN --markers SURVEY -q -o OUT [extra]`.
fn process_with(input: &Path, s: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "process",
        input.to_str().unwrap(),
        "--markers",
        s.to_str().unwrap(),
        "-q",
        "-o",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    pignav(&args)
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn assert_ok(o: &Output) -> String {
    let e = stderr(o);
    assert_eq!(o.status.code(), Some(0), "{e}");
    e
}

fn assert_fails(o: &Output) -> String {
    let e = stderr(o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(!e.contains("panicked"), "{e}");
    e
}

/// The clean run's output, processed once.
fn clean_output() -> &'static Path {
    static OUT: OnceLock<PathBuf> = OnceLock::new();
    OUT.get_or_init(|| {
        let out = base().join("clean.nav.mcap");
        assert_ok(&process(&run(), &out, &[]));
        out
    })
}

fn events(out: &Path) -> Vec<(u64, i32, String)> {
    IndexedMessages::open(out, &["/nav/events"], None, Order::Forward)
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            let l: Log = m.decode().unwrap();
            (m.log_time_ns, l.level, l.message)
        })
        .collect()
}

fn warning_with(out: &Path, parts: &[&str]) -> (u64, String) {
    let ev = events(out);
    ev.iter()
        .find(|(_, level, text)| *level >= 3 && parts.iter().all(|p| text.contains(p)))
        .map(|(t, _, text)| (*t, text.clone()))
        .unwrap_or_else(|| panic!("no warning with {parts:?} in {ev:#?}"))
}

fn smoothed(out: &Path) -> Vec<NavState> {
    nav_states(out, "/nav/smoothed")
}

fn nav_states(path: &Path, topic: &str) -> Vec<NavState> {
    IndexedMessages::open(path, &[topic], None, Order::Forward)
        .unwrap()
        .map(|m| m.unwrap().decode().unwrap())
        .collect()
}

fn count(path: &Path, topic: &str) -> u64 {
    read_summary(path)
        .unwrap()
        .message_count_by_topic
        .get(topic)
        .copied()
        .unwrap_or(0)
}

fn imu_times(path: &Path) -> Vec<u64> {
    IndexedMessages::open(path, &["/imu"], None, Order::Forward)
        .unwrap()
        .map(|m| m.unwrap().log_time_ns)
        .collect()
}

/// Time of the first odometer motion (departure) in the base run.
fn departure_ns() -> u64 {
    departure_of(&run())
}

fn departure_of(run: &Path) -> u64 {
    let mut first: Option<Vec<i64>> = None;
    for m in IndexedMessages::open(run, &["/odometer"], None, Order::Forward).unwrap() {
        let s: pignav::msg::OdometerSample = m.unwrap().decode().unwrap();
        match &first {
            None => first = Some(s.ticks),
            Some(f) if *f != s.ticks => return s.timestamp_ns,
            _ => {}
        }
    }
    panic!("the base run never departs")
}

// ------------------------------------------------------------ 1. truncation

#[test]
fn truncated_run_is_navigated_up_to_where_its_data_ends_and_recover_rewrites_it() {
    let tmp = tempfile::tempdir().unwrap();
    let cut = tmp.path().join("cut.mcap");
    let len = std::fs::metadata(run()).unwrap().len();
    truncate(&run(), &cut, len * 9 / 10);
    let before = std::fs::read(&cut).unwrap();
    // Every complete chunk survives; data ends at the last one.
    let s = scan(&cut).unwrap();
    assert!(s.lost_data());
    let data_end = s.summary.message_end_time_ns;
    assert!(data_end > departure_ns());

    let out = tmp.path().join("cut.nav.mcap");
    let e = assert_ok(&process(&cut, &out, &[]));
    let at = format!("data ends at t={data_end} ns");
    assert!(
        e.contains("cut.mcap") && e.contains("truncated") && e.contains(&at),
        "{e}"
    );
    let (t, text) = warning_with(&out, &["truncated", &at]);
    assert_eq!(t, data_end, "{text}");
    // Navigated what it has: the solution reaches the end of the data.
    let nav = smoothed(&out);
    let last = nav.last().unwrap().timestamp_ns;
    assert!(
        last <= data_end && data_end - last < 1_000_000_000,
        "{last} {data_end}"
    );
    assert_eq!(
        count(&out, "/imu"),
        s.summary.message_count_by_topic["/imu"]
    );
    assert_eq!(
        std::fs::read(&cut).unwrap(),
        before,
        "the input is never modified"
    );

    // `recover` rewrites it whole, with a summary, and says what was lost.
    let rec = tmp.path().join("rec.mcap");
    let r = ok(&[
        "recover",
        cut.to_str().unwrap(),
        "-o",
        rec.to_str().unwrap(),
    ]);
    let e = stderr(&r);
    assert!(
        e.contains("cut.mcap") && e.contains(&at) && e.contains("data lost"),
        "{e}"
    );
    let summary = read_summary(&rec).unwrap();
    assert_eq!(
        summary.message_count_by_topic,
        s.summary.message_count_by_topic
    );
    assert_eq!(summary.message_end_time_ns, data_end);
    // Recovery loses nothing that was complete: the recovered file navigates
    // to exactly the same solution.
    let out2 = tmp.path().join("rec.nav.mcap");
    assert_ok(&process(&rec, &out2, &[]));
    assert_eq!(smoothed(&out2), nav);
    // An existing output is not replaced without --force.
    let again = pignav(&[
        "recover",
        cut.to_str().unwrap(),
        "-o",
        rec.to_str().unwrap(),
    ]);
    assert!(assert_fails(&again).contains("--force"));
    ok(&[
        "recover",
        cut.to_str().unwrap(),
        "-o",
        rec.to_str().unwrap(),
        "--force",
    ]);
}

// ------------------------------------------------------------ 2. corrupt chunk

#[test]
fn corrupt_chunk_is_skipped_with_its_time_range_and_nothing_after_it_is_lost() {
    let tmp = tempfile::tempdir().unwrap();
    let bad = tmp.path().join("bad.mcap");
    let dep = departure_ns();
    let chunks = read_summary(&run()).unwrap().chunks();
    // A chunk in the run (after departure), not the last.
    let c = *chunks[..chunks.len() - 1]
        .iter()
        .find(|c| c.start_ns > dep)
        .expect("a chunk after departure");
    let mut data = std::fs::read(run()).unwrap();
    let mid = (c.offset + c.length / 2) as usize;
    for b in &mut data[mid..mid + 16] {
        *b ^= 0x5a;
    }
    std::fs::write(&bad, &data).unwrap();

    let out = tmp.path().join("bad.nav.mcap");
    let e = assert_ok(&process(&bad, &out, &[]));
    let range = format!("from t={} ns to t={} ns", c.start_ns, c.end_ns);
    assert!(
        e.contains("bad.mcap") && e.contains("corrupt chunk") && e.contains(&range),
        "{e}"
    );
    warning_with(&out, &["corrupt chunk", &range]);
    // The file's own summary does not show the damage, so the run is made
    // again on the scan's index: the user is told, and no warning of the
    // first attempt is printed twice.
    assert!(
        e.contains("processing again on an index of the intact chunks"),
        "{e}"
    );
    let mut lines: Vec<&str> = e
        .lines()
        .filter(|l| l.starts_with("pignav: warning"))
        .collect();
    let n = lines.len();
    lines.sort();
    lines.dedup();
    assert_eq!(lines.len(), n, "a warning printed twice:\n{e}");
    // The IMU gap it leaves is reported with its times: from the last sample
    // before the chunk to the first after it. A sample stamped with the chunk's
    // first or last time may sit in the neighbouring chunk (chunks split where
    // the bytes fall), so the samples that survive decide.
    let imu = imu_times(&run());
    let kept = imu_times(&out);
    let before = kept.iter().filter(|&&t| t <= c.start_ns).max().unwrap();
    let after = kept.iter().filter(|&&t| t >= c.end_ns).min().unwrap();
    warning_with(
        &out,
        &[
            "topic /imu",
            "gap of",
            &format!("from t={before} ns to t={after} ns"),
        ],
    );
    // Nothing after it is lost: every message outside the chunk is copied
    // (at most the two boundary samples just discussed are not in it), and
    // the solution runs to the end of the run.
    let inside = imu
        .iter()
        .filter(|t| (c.start_ns..=c.end_ns).contains(t))
        .count() as u64;
    let lost = count(&run(), "/imu") - count(&out, "/imu");
    assert!(
        lost <= inside && lost + 2 >= inside,
        "lost {lost}, in the chunk's span {inside}"
    );
    let nav = smoothed(&out);
    let clean = smoothed(clean_output());
    assert_eq!(
        nav.last().unwrap().timestamp_ns,
        clean.last().unwrap().timestamp_ns
    );
    assert!(nav.iter().any(|s| s.timestamp_ns > c.end_ns));
}

// ------------------------------------------------------------ 3. missing data

#[test]
fn run_without_odometer_is_a_clear_error_unless_free_inertial() {
    let tmp = tempfile::tempdir().unwrap();
    let f = tmp.path().join("noodo.mcap");
    rewrite(&run(), &f, |m| {
        if m.channel.topic == "/odometer" {
            vec![]
        } else {
            vec![m]
        }
    });
    let out = tmp.path().join("o.mcap");
    let e = assert_fails(&process(&f, &out, &[]));
    assert!(
        e.contains("noodo.mcap")
            && e.contains("topic /odometer has no messages")
            && e.contains("--aiding none"),
        "{e}"
    );
    assert!(!out.exists());
    // Free inertial needs no wheels: departure then comes from the IMU
    // (align::trap::MotionDetector), and the solution is the one of the same
    // run navigated free inertial with its odometer (which only gives the
    // departure time there): it starts within 2 s of it and stays within 2 %
    // of the distance from the start (both drift by hundreds of metres over
    // the run; a start a fraction of a second later moves little).
    let none = tmp.path().join("none.mcap");
    assert_ok(&process(&f, &none, &["--aiding", "none"]));
    let with_odo = tmp.path().join("with_odo.mcap");
    assert_ok(&process(&run(), &with_odo, &["--aiding", "none"]));
    let (a, b) = (smoothed(&none), smoothed(&with_odo));
    let (a0, b0) = (&a[0], &b[0]);
    assert!(
        a0.timestamp_ns.abs_diff(b0.timestamp_ns) < 2_000_000_000,
        "start {} vs {} ns",
        a0.timestamp_ns,
        b0.timestamp_ns
    );
    let geo = |n: &NavState| {
        pignav::earth::Geodetic::from_deg(n.latitude_deg, n.longitude_deg, n.height_m)
    };
    let by_t: std::collections::BTreeMap<u64, &NavState> =
        b.iter().map(|n| (n.timestamp_ns, n)).collect();
    let mut worst = 0.0f64;
    for n in &a {
        if let Some(m) = by_t.get(&n.timestamp_ns) {
            let d = pignav::earth::enu_from(&geo(m), &geo(n)).norm();
            let from_start = pignav::earth::enu_from(&geo(b0), &geo(m)).norm();
            worst = worst.max(d / from_start.max(50.0));
        }
    }
    assert!(worst < 0.02, "{worst} of the distance from the start");
}

#[test]
fn run_without_marker_passes_gives_an_odometer_only_solution_with_a_warning() {
    let tmp = tempfile::tempdir().unwrap();
    let f = tmp.path().join("nopass.mcap");
    rewrite(&run(), &f, |m| {
        if m.channel.topic == "/marker_pass" {
            vec![]
        } else {
            vec![m]
        }
    });
    let out = tmp.path().join("o.mcap");
    let e = assert_ok(&process(&f, &out, &[]));
    assert!(
        e.contains("nopass.mcap") && e.contains("topic /marker_pass has no messages"),
        "{e}"
    );
    warning_with(
        &out,
        &["topic /marker_pass has no messages", "odometer only"],
    );
    assert!(smoothed(&out).len() > 1000);
    let residuals: Vec<MarkerResidual> =
        IndexedMessages::open(&out, &["/nav/markers"], None, Order::Forward)
            .unwrap()
            .map(|m| m.unwrap().decode().unwrap())
            .collect();
    assert!(!residuals.is_empty() && residuals.iter().all(|r| !r.used));
}

#[test]
fn unknown_marker_ids_and_markers_never_passed_are_reported_not_fatal() {
    let tmp = tempfile::tempdir().unwrap();
    let f = tmp.path().join("ids.mcap");
    let mut renamed = None;
    rewrite(&run(), &f, |mut m| {
        if m.channel.topic == "/marker_pass" && renamed.is_none() {
            use prost::Message as _;
            let mut p: pignav::msg::MarkerPass = m.decode().unwrap();
            if p.marker_id.starts_with('M') {
                renamed = Some((p.marker_id.clone(), p.timestamp_ns));
                p.marker_id = "NOT-SURVEYED".into();
                m.data = p.encode_to_vec();
            }
        }
        vec![m]
    });
    let (id, t) = renamed.expect("a marker pass was renamed");
    let out = tmp.path().join("o.mcap");
    assert_ok(&process(&f, &out, &[]));
    let (te, _) = warning_with(
        &out,
        &["`NOT-SURVEYED`", "not in the survey", &format!("t={t} ns")],
    );
    assert_eq!(te, t);
    warning_with(&out, &[&format!("marker {id} (marker) was never passed")]);
}

#[test]
fn survey_with_a_bad_line_is_an_error_naming_line_and_column() {
    let tmp = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(survey()).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    // Line 3: a latitude that is not a number.
    let mut cols: Vec<&str> = lines[2].split(',').collect();
    cols[1] = "52.0O1";
    lines[2] = cols.join(",");
    let bad = tmp.path().join("bad.csv");
    std::fs::write(&bad, lines.join("\n")).unwrap();
    let out = tmp.path().join("o.mcap");
    let r = pignav(&[
        "process",
        run().to_str().unwrap(),
        "--markers",
        bad.to_str().unwrap(),
        "-q",
        "-o",
        out.to_str().unwrap(),
    ]);
    let e = assert_fails(&r);
    assert!(
        e.contains("bad.csv")
            && e.contains("line 3, column 2 (latitude_deg)")
            && e.contains("52.0O1"),
        "{e}"
    );
    assert!(!out.exists());
}

#[test]
fn empty_non_mcap_and_unreadable_inputs_are_clear_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("o.mcap");
    let empty = tmp.path().join("empty.mcap");
    std::fs::write(&empty, b"").unwrap();
    let e = assert_fails(&process(&empty, &out, &[]));
    assert!(
        e.contains("empty.mcap") && e.contains("empty") && e.contains("not an MCAP file"),
        "{e}"
    );
    let text = tmp.path().join("text.mcap");
    std::fs::write(&text, b"id,latitude_deg\nthis is not mcap\n").unwrap();
    let e = assert_fails(&process(&text, &out, &[]));
    assert!(
        e.contains("text.mcap") && e.contains("not an MCAP file"),
        "{e}"
    );
    let e = assert_fails(&process(tmp.path(), &out, &[]));
    assert!(
        e.contains(&tmp.path().display().to_string()) && e.contains("not a regular file"),
        "{e}"
    );
    let missing = tmp.path().join("missing.mcap");
    let e = assert_fails(&process(&missing, &out, &[]));
    assert!(e.contains("missing.mcap"), "{e}");
    // No permission to read (meaningful only when not running as root).
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let locked = tmp.path().join("locked.mcap");
        std::fs::copy(run(), &locked).unwrap();
        std::fs::set_permissions(&locked, std::fs::Permissions::from_mode(0o000)).unwrap();
        if std::fs::File::open(&locked).is_err() {
            let e = assert_fails(&process(&locked, &out, &[]));
            assert!(
                e.contains("locked.mcap") && e.contains("cannot open"),
                "{e}"
            );
        }
    }
    assert!(!out.exists());
    let e = assert_fails(&pignav(&[
        "recover",
        empty.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ]));
    assert!(
        e.contains("empty.mcap") && e.contains("not an MCAP file"),
        "{e}"
    );
}

// ------------------------------------------------------------ 4. files

#[test]
fn input_is_never_modified_and_existing_output_is_kept_without_force() {
    let tmp = tempfile::tempdir().unwrap();
    let input = tmp.path().join("run.mcap");
    std::fs::copy(run(), &input).unwrap();
    let before = std::fs::read(&input).unwrap();
    let out = tmp.path().join("run.nav.mcap");
    std::fs::write(&out, b"precious").unwrap();
    let e = assert_fails(&process(&input, &out, &[]));
    assert!(e.contains("run.nav.mcap") && e.contains("--force"), "{e}");
    assert_eq!(std::fs::read(&out).unwrap(), b"precious");
    // Writing over the input is refused even with --force.
    let e = assert_fails(&process(&input, &input, &["--force"]));
    assert!(e.contains("refusing to overwrite"), "{e}");
    assert_ok(&process(&input, &out, &["--force"]));
    assert_eq!(
        std::fs::read(&input).unwrap(),
        before,
        "the input is never modified"
    );
    // Same bytes as any other run of the same input and flags.
    assert_eq!(
        std::fs::read(&out).unwrap(),
        std::fs::read(clean_output()).unwrap()
    );
    // Only the input and the output are left in the directory.
    let mut names: Vec<String> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, ["run.mcap", "run.nav.mcap"]);
}

#[test]
fn sigint_leaves_no_partial_output_and_exits_130() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("demo.nav.mcap");
    let demo = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/demo");
    // Interrupt while a filter pass spills, then while the output is written:
    // the stage is seen by the temporary file it has open.
    for stage in [".pignav.spill-", ".demo.nav.mcap.tmp-"] {
        let child = std::process::Command::new(env!("CARGO_BIN_EXE_pignav"))
            .args([
                "process",
                demo.join("run.mcap").to_str().unwrap(),
                "--markers",
                demo.join("markers.csv").to_str().unwrap(),
                "-q",
                "-o",
                out.to_str().unwrap(),
            ])
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let start = std::time::Instant::now();
        while !std::fs::read_dir(tmp.path())
            .unwrap()
            .any(|e| e.unwrap().file_name().to_string_lossy().starts_with(stage))
        {
            assert!(start.elapsed().as_secs() < 60, "{stage} never appeared");
            std::thread::sleep(std::time::Duration::from_millis(2));
        }
        let kill = std::process::Command::new("kill")
            .args(["-INT", &child.id().to_string()])
            .status()
            .unwrap();
        assert!(kill.success());
        let r = child.wait_with_output().unwrap();
        let e = stderr(&r);
        assert_eq!(r.status.code(), Some(130), "interrupted at {stage}: {e}");
        assert!(e.contains("interrupted"), "{e}");
        assert!(!out.exists(), "no output under the final name");
        let left: Vec<_> = std::fs::read_dir(tmp.path()).unwrap().collect();
        assert!(left.is_empty(), "temporary files left: {left:?}");
    }
}

// ------------------------------------------------------------ 5. time faults

#[test]
fn duplicate_timestamps_are_excluded_and_reported() {
    let tmp = tempfile::tempdir().unwrap();
    let f = tmp.path().join("dup.mcap");
    let t0 = departure_ns() + 30_000_000_000;
    let mut dups = vec![];
    rewrite(&run(), &f, |m| {
        if m.channel.topic == "/imu" && m.log_time_ns >= t0 && dups.len() < 3 {
            dups.push(m.log_time_ns);
            return vec![m.clone(), m];
        }
        vec![m]
    });
    let out = tmp.path().join("o.mcap");
    let e = assert_ok(&process(&f, &out, &[]));
    assert!(e.contains("dup.mcap") && e.contains("topic /imu"), "{e}");
    warning_with(
        &out,
        &[
            "dup.mcap",
            "topic /imu",
            &format!("t={} ns", dups[0]),
            "duplicate timestamp",
        ],
    );
    // Exact duplicates excluded: the very same solution as the clean run.
    assert_eq!(smoothed(&out), smoothed(clean_output()));
}

#[test]
fn out_of_order_messages_are_read_in_time_order_and_reported() {
    let tmp = tempfile::tempdir().unwrap();
    let f = tmp.path().join("order.mcap");
    let t0 = departure_ns() + 20_000_000_000;
    let mut held = None;
    let mut swapped = None;
    rewrite(&run(), &f, |m| {
        if m.channel.topic == "/imu" && m.log_time_ns >= t0 && swapped.is_none() {
            match held.take() {
                None => {
                    held = Some(m);
                    return vec![];
                }
                Some(h) => {
                    swapped = Some(m.log_time_ns);
                    return vec![m, h];
                }
            }
        }
        vec![m]
    });
    let out = tmp.path().join("o.mcap");
    assert_ok(&process(&f, &out, &[]));
    let t = swapped.unwrap();
    warning_with(
        &out,
        &[
            "order.mcap",
            "topic /imu",
            "out of time order",
            &format!("t={t} ns"),
        ],
    );
    assert_eq!(smoothed(&out), smoothed(clean_output()));
}

#[test]
fn clock_jump_is_reported_as_a_gap_and_navigated_across() {
    let tmp = tempfile::tempdir().unwrap();
    let f = tmp.path().join("jump.mcap");
    let t0 = departure_ns() + 60_000_000_000;
    const JUMP: u64 = 3_600_000_000_000;
    use prost::Message as _;
    rewrite(&run(), &f, |mut m| {
        if m.log_time_ns < t0 {
            return vec![m];
        }
        let t = m.log_time_ns + JUMP;
        m.data = match m.channel.topic.as_str() {
            "/imu" => {
                let mut s: pignav::msg::ImuSample = m.decode().unwrap();
                s.timestamp_ns = t;
                s.encode_to_vec()
            }
            "/odometer" => {
                let mut s: pignav::msg::OdometerSample = m.decode().unwrap();
                s.timestamp_ns = t;
                s.encode_to_vec()
            }
            "/marker_pass" => {
                let mut s: pignav::msg::MarkerPass = m.decode().unwrap();
                s.timestamp_ns = t;
                s.encode_to_vec()
            }
            _ => return vec![m],
        };
        m.log_time_ns = t;
        m.publish_time_ns = t;
        vec![m]
    });
    let out = tmp.path().join("o.mcap");
    assert_ok(&process(&f, &out, &[]));
    let (t, text) = warning_with(
        &out,
        &["jump.mcap", "topic /imu", "gap of 3600.0", "clock jump"],
    );
    assert!(t < t0 && t0 - t <= 10_000_000, "{text}");
    let nav = smoothed(&out);
    assert!(nav.last().unwrap().timestamp_ns > t0 + JUMP);
}

#[test]
fn clock_jump_back_is_a_clear_error() {
    let tmp = tempfile::tempdir().unwrap();
    let f = tmp.path().join("back.mcap");
    let t0 = departure_ns() + 60_000_000_000;
    const BACK: u64 = 30_003_000_000;
    let (mut first, mut prev) = (None, 0);
    rewrite_imu(&run(), &f, |s| {
        if s.timestamp_ns >= t0 {
            first.get_or_insert(s.timestamp_ns);
            s.timestamp_ns -= BACK;
        } else {
            prev = s.timestamp_ns;
        }
        true
    });
    let out = tmp.path().join("o.mcap");
    let e = assert_fails(&process(&f, &out, &[]));
    // The largest step back: from the last sample before the jump to the first after.
    let t = first.unwrap() - BACK;
    assert!(
        e.contains("back.mcap")
            && e.contains(&format!("topic /imu at t={t} ns"))
            && e.contains(&format!(
                "goes back {:.3} s (from t={prev} ns)",
                (prev - t) as f64 * 1e-9
            ))
            && e.contains("clock jump back"),
        "{e}"
    );
    assert!(!out.exists());
}

#[test]
fn interval_inconsistent_with_timestamps_is_replaced_by_the_imu_period() {
    let tmp = tempfile::tempdir().unwrap();
    let f = tmp.path().join("interval.mcap");
    let t0 = departure_ns() + 10_000_000_000;
    let mut hit = vec![];
    rewrite_imu(&run(), &f, |s| {
        if (t0..t0 + 1_000_000_000).contains(&s.timestamp_ns) {
            hit.push((s.timestamp_ns, s.interval_ns));
            s.interval_ns *= 3;
        }
        true
    });
    let out = tmp.path().join("o.mcap");
    assert_ok(&process(&f, &out, &[]));
    let (first, period) = hit[0];
    warning_with(
        &out,
        &[
            "interval.mcap",
            &format!("topic /imu: {} messages", hit.len()),
            &format!("from t={first} ns to t={} ns", hit.last().unwrap().0),
            &format!(
                "interval_ns {} is inconsistent with the IMU period {period} ns",
                period * 3
            ),
            "the period is used",
        ],
    );
    assert_eq!(smoothed(&out), smoothed(clean_output()));
}

#[test]
fn imu_gaps_of_one_sample_to_a_minute_are_reported_and_bridged() {
    let tmp = tempfile::tempdir().unwrap();
    let f = tmp.path().join("gaps.mcap");
    let dep = departure_ns();
    let one = dep + 15_000_000_000;
    let long = (dep + 40_000_000_000, dep + 100_000_000_000);
    let mut dropped_one = None;
    let mut prev = 0;
    let mut removed = 0;
    rewrite_imu(&run(), &f, |s| {
        let t = s.timestamp_ns;
        if t >= one && dropped_one.is_none() {
            dropped_one = Some(prev);
            return false;
        }
        prev = t;
        let keep = !(long.0..long.1).contains(&t);
        removed += u64::from(!keep);
        keep
    });
    let out = tmp.path().join("o.mcap");
    assert_ok(&process(&f, &out, &[]));
    let before = dropped_one.unwrap();
    warning_with(
        &out,
        &[
            "gaps.mcap",
            "topic /imu",
            "gap of 0.020 s",
            &format!("from t={before} ns"),
            "about 1 samples missing",
        ],
    );
    warning_with(
        &out,
        &[
            "topic /imu",
            "gap of 60.0",
            &format!("about {removed} samples missing"),
        ],
    );
    let nav = smoothed(&out);
    let clean = smoothed(clean_output());
    assert_eq!(
        nav.last().unwrap().timestamp_ns,
        clean.last().unwrap().timestamp_ns
    );
    // The quality summary counts both gaps and their length: the 60 s one
    // and one 0.01 s sample interval, to a sample interval (0.01 s) each.
    let meta = pignav::io::read_metadata(&out, "pignav.processing")
        .unwrap()
        .unwrap();
    let g = &meta["imu_gaps_bridged"];
    let (n, rest) = g.split_once(" (").unwrap();
    let total_s: f64 = rest.trim_end_matches(" s)").parse().unwrap();
    assert_eq!(n, "2", "{g}");
    assert!((total_s - 60.01).abs() < 0.02, "{g}");
}

/// The base run with a 60 s IMU gap 40 s after departure (the wheels keep
/// counting; about 180 m of path, the tool turning some 10° in it), processed
/// with `extra` and `--diagnostics`: how far its final chainage is from the
/// clean run's, its largest horizontal distance from the clean run after the
/// gap, m, and the forward filter's largest heading error after the gap in
/// units of its own σ (against the simulator's truth).
fn across_a_60_s_imu_gap(extra: &[&str]) -> (f64, f64, f64) {
    let tmp = tempfile::tempdir().unwrap();
    let f = tmp.path().join("gap.mcap");
    let dep = departure_ns();
    let long = (dep + 40_000_000_000, dep + 100_000_000_000);
    rewrite_imu(&run(), &f, |s| !(long.0..long.1).contains(&s.timestamp_ns));
    let out = tmp.path().join("o.mcap");
    let mut args = extra.to_vec();
    args.push("--diagnostics");
    assert_ok(&process(&f, &out, &args));
    let truth: std::collections::BTreeMap<u64, NavState> =
        nav_states(&base().join("truth.mcap"), "/truth/nav")
            .into_iter()
            .map(|n| (n.timestamp_ns, n))
            .collect();
    let mut heading_in_sigma = 0.0f64;
    for n in nav_states(&out, "/nav/forward") {
        if let Some(t) = truth.get(&n.timestamp_ns)
            && n.timestamp_ns >= long.1
        {
            let e = (n.heading_deg - t.heading_deg + 540.0).rem_euclid(360.0) - 180.0;
            let sigma = n.attitude_sigma_deg.as_ref().unwrap().x;
            heading_in_sigma = heading_in_sigma.max(e.abs() / sigma);
        }
    }
    let (nav, clean) = (smoothed(&out), smoothed(clean_output()));
    assert_eq!(
        nav.last().unwrap().timestamp_ns,
        clean.last().unwrap().timestamp_ns
    );
    let d = nav.last().unwrap().distance_m - clean.last().unwrap().distance_m;
    let clean: std::collections::BTreeMap<u64, NavState> =
        clean.into_iter().map(|n| (n.timestamp_ns, n)).collect();
    let mut after = 0.0f64;
    for n in &nav {
        if let Some(c) = clean.get(&n.timestamp_ns)
            && n.timestamp_ns >= long.1
        {
            let a = pignav::earth::Geodetic::from_deg(c.latitude_deg, c.longitude_deg, c.height_m);
            let b = pignav::earth::Geodetic::from_deg(n.latitude_deg, n.longitude_deg, n.height_m);
            let e = pignav::earth::enu_from(&a, &b);
            after = after.max(e.x.hypot(e.y));
        }
    }
    eprintln!(
        "60 s IMU gap {extra:?}: chainage off {d:.2} m; max horizontal difference from the clean run after it {after:.2} m; forward heading error after it at most {heading_in_sigma:.2} σ"
    );
    (d, after, heading_in_sigma)
}

#[test]
// A 60 s IMU gap while the wheels keep counting (issue 9 items 2 and 3).
fn odometer_distance_carries_the_along_track_position_across_an_imu_gap() {
    // The wheels kept counting through the gap: the chainage of the run is
    // the clean run's within 5 m (before the bridge it lost 165 m). They carry
    // the path along the held attitude (its uncertainty grown by 0.01 rad per
    // metre of path, at most 0.5 rad), the re-levelling after the gap restores
    // the roll the tool took in it, and the markers after it are accepted:
    // the solution after the gap is the clean run's within 5 m (0.24 m today;
    // ~100 m while the gap's attitude uncertainty was added call by call and
    // the wheels' updates in the gap "estimated" the held attitude).
    let (d, after, heading_in_sigma) = across_a_60_s_imu_gap(&[]);
    assert!(d.abs() < 5.0, "distance off by {d} m");
    assert!(after < 5.0, "{after} m from the clean run after the gap");
    // The heading σ after the gap is honest: the error stays within 3σ at
    // every point (2.34σ at most today; 2.45σ with the odometer's along-track
    // row per 0.1 s window, before session 19; 2.29σ with the non-holonomic σ at
    // 0.0075 m/s, 3.0σ at 0.0055; 2.4σ while F's specific force was
    // the body sum turned by the step's end attitude and the odometer rows
    // met a covariance up to 0.3 s old, session 13; 3.9σ, and beyond 3σ on
    // half the points, while the linearized odometer rows took a 30° σ down
    // to 1° in 18 s).
    assert!(
        heading_in_sigma < 3.0,
        "heading error {heading_in_sigma} σ after the gap"
    );
}

#[test]
// The same gap with the odometer as position (zIII): the odometric point is
// carried across it with the held attitude, then the run goes on; the same
// bounds (0.22 m after the gap today).
fn odometer_as_position_navigates_across_an_imu_gap() {
    let (d, after, heading_in_sigma) = across_a_60_s_imu_gap(&["--odometer", "position"]);
    assert!(d.abs() < 5.0, "distance off by {d} m");
    assert!(after < 5.0, "{after} m from the clean run after the gap");
    // 2.2σ at most today (session 13; a session before it noted 1.9σ; 4.3σ
    // without the second-order terms in the odometric point's noise).
    assert!(
        heading_in_sigma < 3.0,
        "heading error {heading_in_sigma} σ after the gap"
    );
}

// ------------------------------------------------------------ 5. value faults

#[test]
fn non_finite_and_saturated_imu_values_are_excluded_and_reported() {
    let tmp = tempfile::tempdir().unwrap();
    let f = tmp.path().join("values.mcap");
    let dep = departure_ns();
    let nan = dep + 12_000_000_000;
    let sat = dep + 25_000_000_000;
    let (mut nans, mut inf, mut sats) = (vec![], None, vec![]);
    let mut n = 0;
    rewrite_imu(&run(), &f, |s| {
        let t = s.timestamp_ns;
        if t >= nan && nans.len() < 3 {
            s.delta_velocity.as_mut().unwrap().x = f64::NAN;
            nans.push(t);
        } else if !nans.is_empty() && inf.is_none() {
            // One good sample, then an infinite one.
            n += 1;
            if n == 2 {
                s.delta_angle.as_mut().unwrap().y = f64::INFINITY;
                inf = Some(t);
            }
        }
        if t >= sat && sats.len() < 10 {
            // A gyro stuck at its rail: 100 rad/s.
            s.delta_angle.as_mut().unwrap().z = 1.0;
            sats.push(t);
        }
        true
    });
    let out = tmp.path().join("o.mcap");
    assert_ok(&process(&f, &out, &[]));
    warning_with(
        &out,
        &[
            "values.mcap",
            "topic /imu: 3 messages",
            &format!("from t={} ns to t={} ns", nans[0], nans[2]),
            "NaN or infinite",
        ],
    );
    warning_with(
        &out,
        &[
            "topic /imu at",
            &format!("t={} ns", inf.unwrap()),
            "NaN or infinite",
        ],
    );
    warning_with(
        &out,
        &[
            "topic /imu: 10 messages",
            &format!("from t={} ns to t={} ns", sats[0], sats[9]),
            "saturated or out-of-range",
        ],
    );
    let nav = smoothed(&out);
    assert!(
        nav.iter()
            .all(|s| s.latitude_deg.is_finite() && s.height_m.is_finite())
    );
    let d = nav.last().unwrap().distance_m - smoothed(clean_output()).last().unwrap().distance_m;
    assert!(d.abs() < 2.0, "distance off by {d} m");
}

#[test]
fn odometer_counter_wrap_and_reset_are_re_based_and_reported() {
    let tmp = tempfile::tempdir().unwrap();
    let f = tmp.path().join("wrap.mcap");
    let dep = departure_ns();
    let wrap = dep + 20_000_000_000;
    let reset = dep + 50_000_000_000;
    let mut at_reset: Option<Vec<i64>> = None;
    rewrite_odometer(&run(), &f, |s| {
        let t = s.timestamp_ns;
        if t >= wrap {
            // wheel 0 is a 32-bit counter that wrapped.
            s.ticks[0] -= 1 << 32;
        }
        if t >= reset {
            let base = at_reset.get_or_insert_with(|| s.ticks.clone());
            for (x, b) in s.ticks.iter_mut().zip(base.iter()) {
                *x -= b;
            }
        }
    });
    let out = tmp.path().join("o.mcap");
    assert_ok(&process(&f, &out, &[]));
    warning_with(
        &out,
        &[
            "wrap.mcap",
            "topic /odometer",
            "wheel 0 counter jumps",
            "counter wrap or reset",
        ],
    );
    warning_with(&out, &["topic /odometer", "wheel 2 counter jumps", "to 0"]);
    let d = smoothed(&out).last().unwrap().distance_m
        - smoothed(clean_output()).last().unwrap().distance_m;
    assert!(d.abs() < 1.0, "distance off by {d} m");
}

// ------------------------------------------------------------ --strict (issue 11)

#[test]
fn strict_fails_a_damaged_run_after_writing_it_and_passes_a_clean_one() {
    let tmp = tempfile::tempdir().unwrap();
    // Clean (the shipped fixture): exit 0. (This file's 1 km base run does not
    // pass: its backward filter arrives at the launch trap 1 m behind, 4.5
    // sigma, so 3.3 % of its route is beyond 3 sigma: see the issue 11 note.)
    let fixture = |n: &str| {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("fixtures/demo")
            .join(n)
    };
    let out = tmp.path().join("clean.mcap");
    let (run_f, survey_f) = (fixture("run.mcap"), fixture("markers.csv"));
    assert_ok(&pignav(&[
        "process",
        run_f.to_str().unwrap(),
        "--markers",
        survey_f.to_str().unwrap(),
        "-q",
        "--strict",
        "-o",
        out.to_str().unwrap(),
    ]));
    // A 20 s IMU gap after departure (input fault): the output is written,
    // then exit 1 naming the output and the reason.
    let f = tmp.path().join("gap.mcap");
    let dep = departure_ns();
    let gap = (dep + 30_000_000_000, dep + 50_000_000_000);
    rewrite_imu(&run(), &f, |s| !(gap.0..gap.1).contains(&s.timestamp_ns));
    let out = tmp.path().join("gap.nav.mcap");
    let e = assert_fails(&process(&f, &out, &["--strict"]));
    assert!(
        e.contains("--strict") && e.contains("gap.nav.mcap") && e.contains("faulty input"),
        "{e}"
    );
    assert!(!smoothed(&out).is_empty(), "the output is written");
}

// ------------------------------------------------------------ innovations (issue 11)

/// All wheels over-count by 20 % for 50 s (about 100 m): they agree with each
/// other, so no wheel is excluded, but not with the inertial solution. The
/// odometer innovations peak at that chainage in both passes, each filter is
/// untouched before it meets the fault (forward: smaller chainage; backward:
/// larger), and --strict fails the run for it. (After the fault a filter
/// carries a 20 m error and rejects markers for a while, so its later
/// windows may stand out too: that is the damage, honestly shown.) On the shipped fixture, whose clean
/// processing flags no window (tests/smoother.rs). (This file's seed-9 base
/// run is not clean in that sense: its backward filter disagrees with the
/// odometer at 600-700 m and arrives at the launch trap 1 m behind.)
#[test]
fn an_odometer_fault_stands_out_in_the_innovations_at_its_chainage() {
    let tmp = tempfile::tempdir().unwrap();
    let f = tmp.path().join("odo.mcap");
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/demo");
    let src = fixture.join("run.mcap");
    let dep = departure_of(&src);
    let (ta, tb) = (dep + 150_000_000_000, dep + 200_000_000_000);
    let (mut at_a, mut at_b): (Option<Vec<i64>>, Option<Vec<i64>>) = (None, None);
    rewrite_odometer(&src, &f, |s| {
        if s.timestamp_ns < ta {
            return;
        }
        let a = at_a.get_or_insert_with(|| s.ticks.clone()).clone();
        if s.timestamp_ns <= tb {
            at_b = Some(s.ticks.clone());
            for (t, a0) in s.ticks.iter_mut().zip(&a) {
                *t += (*t - a0) / 5;
            }
        } else if let Some(b) = &at_b {
            for ((t, a0), b0) in s.ticks.iter_mut().zip(&a).zip(b) {
                *t += (b0 - a0) / 5;
            }
        }
    });
    let out = tmp.path().join("odo.nav.mcap");
    let survey = fixture.join("markers.csv");
    let e = assert_fails(&pignav(&[
        "process",
        f.to_str().unwrap(),
        "--markers",
        survey.to_str().unwrap(),
        "-q",
        "--strict",
        "--innovation-window-m",
        "100",
        "-o",
        out.to_str().unwrap(),
    ]));
    assert!(e.contains("odometer_velocity innovations"), "{e}");
    // Chainage of the fault, from the output itself.
    let s = smoothed(&out);
    let at = |t: u64| {
        s.iter()
            .min_by_key(|n| n.timestamp_ns.abs_diff(t))
            .unwrap()
            .distance_m
    };
    let (da, db) = (at(ta), at(tb));
    assert!(db - da > 50.0, "the fault spans {da}-{db} m");
    let flagged = flagged_windows(&out, "odometer_velocity");
    // One window of slack each side: the windows are 100 m bins and the
    // chainage is the faulty odometer's.
    for pass in ["forward", "backward"] {
        let worst = worst_flagged(&flagged, pass);
        assert!(
            worst.end_distance_m > da - 100.0 && worst.start_distance_m < db + 100.0,
            "{pass} peak {worst:?} away from the fault at {da:.0}-{db:.0} m"
        );
    }
    for w in &flagged {
        let before = match w.pass.as_str() {
            "forward" => w.end_distance_m <= da - 100.0,
            _ => w.start_distance_m >= db + 100.0,
        };
        assert!(
            !before,
            "flagged {w:?} before the fault at {da:.0}-{db:.0} m"
        );
    }
}

/// The fixture's own stuck wheel (the simulator's: wheel 0 frozen from 910
/// to 1105 m of chainage, `errors.json`) and slips (9-14 m each). Processed
/// by default they are left out and nothing is flagged (tests/smoother.rs);
/// with `--no-wheel-exclusion` (diagnostics) the mean of the wheels reads a
/// third short on the stuck stretch, the odometer innovations of both passes
/// peak there, every flagged window lies at an injected wheel fault or past
/// the stuck stretch in its pass's direction of time, and `--strict` fails
/// the run (issue 11 Done when). Past it the states the stretch pulled stay
/// wrong (the x accelerometer's scale at −0.005, 50σ, the odometer scale
/// 0.4 % off: the wheels' speed is applied there, unchecked), and the 1 s
/// along-track rows read that (NIS ratios 2-40 per 100 m, 0.1-0.2 elsewhere):
/// the reading of the odometer-fault test above.
#[test]
fn a_stuck_wheel_stands_out_in_the_innovations_when_exclusion_is_off() {
    let tmp = tempfile::tempdir().unwrap();
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/demo");
    let errors: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fixture.join("errors.json")).unwrap())
            .unwrap();
    let odo = &errors["odometer"];
    let span =
        |v: &serde_json::Value| (v["start_m"].as_f64().unwrap(), v["end_m"].as_f64().unwrap());
    let stuck = span(&odo["stuck"]);
    let mut faults: Vec<(f64, f64)> = odo["slips"].as_array().unwrap().iter().map(span).collect();
    faults.push(stuck);
    let out = tmp.path().join("stuck.nav.mcap");
    let e = assert_fails(&pignav(&[
        "process",
        fixture.join("run.mcap").to_str().unwrap(),
        "--markers",
        fixture.join("markers.csv").to_str().unwrap(),
        "-q",
        "--strict",
        "--no-wheel-exclusion",
        "--innovation-window-m",
        "100",
        "-o",
        out.to_str().unwrap(),
    ]));
    assert!(e.contains("odometer_velocity innovations"), "{e}");
    let meta = pignav::io::read_metadata(&out, "pignav.processing")
        .unwrap()
        .unwrap();
    assert_eq!(meta["wheel_exclusion"], "off");
    let flagged = flagged_windows(&out, "odometer_velocity");
    // The solution's chainage is the odometer's, within a few metres of the
    // truth's here; one 100 m window of slack each side (bins of chainage).
    let near = |w: &pignav::msg::InnovationWindow, (a, b): (f64, f64)| {
        w.end_distance_m > a - 100.0 && w.start_distance_m < b + 100.0
    };
    for pass in ["forward", "backward"] {
        let worst = worst_flagged(&flagged, pass);
        assert!(
            near(worst, stuck),
            "{pass} peak {worst:?} away from the stuck wheel at {stuck:?} m"
        );
    }
    let past_stuck = |w: &pignav::msg::InnovationWindow| match w.pass.as_str() {
        "forward" => w.end_distance_m > stuck.0,
        _ => w.start_distance_m < stuck.1,
    };
    for w in &flagged {
        assert!(
            faults.iter().any(|f| near(w, *f)) || past_stuck(w),
            "flagged {w:?} away from every wheel fault {faults:?}, before the stuck stretch"
        );
    }
}

/// A 30 s IMU gap in the fixture (about 80 m of path, ending in a stall):
/// both filters bridge it on the wheels with growing covariance, so the gap
/// stands out in the separation channel as the peak of the two filters'
/// combined uncertainty at its chainage, while the separation itself stays
/// small (issue 11 Done when: a data gap stands out in the separation).
#[test]
fn an_imu_gap_stands_out_in_the_separation_at_its_chainage() {
    let tmp = tempfile::tempdir().unwrap();
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/demo");
    let src = fixture.join("run.mcap");
    let survey = fixture.join("markers.csv");
    let dep = departure_of(&src);
    let (ta, tb) = (dep + 150_000_000_000, dep + 180_000_000_000);
    let f = tmp.path().join("gap.mcap");
    rewrite_imu(&src, &f, |s| !(ta..tb).contains(&s.timestamp_ns));
    let sep_of = |input: &Path, name: &str| -> Vec<pignav::msg::Separation> {
        let out = tmp.path().join(name);
        assert_ok(&pignav(&[
            "process",
            input.to_str().unwrap(),
            "--markers",
            survey.to_str().unwrap(),
            "-q",
            "-o",
            out.to_str().unwrap(),
        ]));
        IndexedMessages::open(&out, &["/nav/separation"], None, Order::Forward)
            .unwrap()
            .map(|m| m.unwrap().decode().unwrap())
            .collect()
    };
    let horiz = |m: &pignav::msg::Separation| {
        let p = m.position_enu_m.unwrap();
        p.x.hypot(p.y)
    };
    // The combined 1σ of the two filters, horizontal, from the message
    // itself (separation / normalized separation, per component).
    let sigma_h = |m: &pignav::msg::Separation| {
        let (p, n) = (m.position_enu_m.unwrap(), m.position_normalized.unwrap());
        let c = |d: f64, z: f64| if z != 0.0 { (d / z).abs() } else { 0.0 };
        c(p.x, n.x).hypot(c(p.y, n.y))
    };
    let gap = sep_of(&f, "gap.nav.mcap");
    let clean = sep_of(&src, "clean.nav.mcap");
    let in_gap = |m: &pignav::msg::Separation| (ta..=tb).contains(&m.timestamp_ns);
    let in_gap_sigma = gap
        .iter()
        .filter(|m| in_gap(m))
        .map(sigma_h)
        .fold(0.0, f64::max);
    let clean_sigma = clean.iter().map(sigma_h).fold(0.0, f64::max);
    let before_gap_sigma = gap
        .iter()
        .filter(|m| m.timestamp_ns + 60_000_000_000 < ta)
        .map(sigma_h)
        .fold(0.0, f64::max);
    eprintln!(
        "gap {ta}-{tb} ns: combined 1σ up to {in_gap_sigma:.2} m in it, {before_gap_sigma:.2} m before; clean run {clean_sigma:.2} m"
    );
    // The gap stands out: its combined uncertainty (both filters held the
    // attitude: up to 0.5 rad over some 80 m, ±20 m across) is above anything
    // on the clean run (the launch trap's backward start included, ~14 m)
    // and several times the stretch before it.
    assert!(
        in_gap_sigma > 1.5 * clean_sigma && in_gap_sigma > 5.0 * before_gap_sigma,
        "gap {in_gap_sigma} m, clean {clean_sigma} m, before {before_gap_sigma} m"
    );
    // And it is bridged: the separation in metres stays within 1 m there,
    // and the markers after it are used (no metre-level damage after it).
    let in_gap_sep = gap
        .iter()
        .filter(|m| in_gap(m))
        .map(horiz)
        .fold(0.0, f64::max);
    assert!(in_gap_sep < 1.0, "{in_gap_sep} m");
}

/// Issue 9 Done when: the demo run cut at 50 %, at 90 % and at an arbitrary
/// byte (and at 60 %) yields exactly the solution of its surviving data
/// written whole (`recover`), and matches the full run's solution within the
/// cut run's own reported uncertainty up to the cut (it lacks the markers
/// after the cut, so its sigmas there are wider, which is what it reports).
/// The 50 % cut ends in the launch trap, before departure: both the cut and
/// the recovered file then fail with the same clear error.
#[test]
fn truncated_demo_runs_equal_their_recovered_data_and_the_full_run_within_sigma() {
    let tmp = tempfile::tempdir().unwrap();
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/demo");
    let src = fixture.join("run.mcap");
    let survey = fixture.join("markers.csv");
    let run_on = |input: &Path, out: &Path| {
        pignav(&[
            "process",
            input.to_str().unwrap(),
            "--markers",
            survey.to_str().unwrap(),
            "-q",
            "-o",
            out.to_str().unwrap(),
        ])
    };
    let full_out = tmp.path().join("full.nav.mcap");
    assert_ok(&run_on(&src, &full_out));
    let full: std::collections::BTreeMap<u64, NavState> = smoothed(&full_out)
        .into_iter()
        .map(|n| (n.timestamp_ns, n))
        .collect();
    let len = std::fs::metadata(&src).unwrap().len();
    for (name, cut_at) in [
        ("half", len / 2),
        ("sixty", len * 6 / 10),
        ("ninety", len * 9 / 10),
        ("arbitrary", len * 731 / 1000 + 17),
    ] {
        let cut = tmp.path().join(format!("{name}.mcap"));
        truncate(&src, &cut, cut_at);
        let rec = tmp.path().join(format!("{name}.rec.mcap"));
        ok(&[
            "recover",
            cut.to_str().unwrap(),
            "-o",
            rec.to_str().unwrap(),
        ]);
        let (out, out_rec) = (
            tmp.path().join(format!("{name}.nav.mcap")),
            tmp.path().join(format!("{name}.rec.nav.mcap")),
        );
        let (o, o_rec) = (run_on(&cut, &out), run_on(&rec, &out_rec));
        if name == "half" {
            let last = |e: String| e.lines().last().unwrap_or("").to_string();
            let (e, e_rec) = (last(assert_fails(&o)), last(assert_fails(&o_rec)));
            assert!(e.contains("never left the launch trap"), "{e}");
            assert_eq!(e, e_rec);
            continue;
        }
        assert_ok(&o);
        assert_ok(&o_rec);
        let (nav, nav_rec) = (smoothed(&out), smoothed(&out_rec));
        assert_eq!(nav, nav_rec, "{name}: recovered data navigates differently");
        assert!(nav.len() > 100, "{name}: {} epochs", nav.len());
        let mut worst = 0.0f64;
        for n in &nav {
            let f = &full[&n.timestamp_ns];
            let a = pignav::earth::Geodetic::from_deg(f.latitude_deg, f.longitude_deg, f.height_m);
            let b = pignav::earth::Geodetic::from_deg(n.latitude_deg, n.longitude_deg, n.height_m);
            let d = pignav::earth::enu_from(&a, &b);
            let s = n.position_sigma_enu.unwrap();
            // Per axis, in units of the cut run's 1σ (the full run's own error
            // is smaller and correlated with it: 3σ bounds both together).
            let z = (d.x / s.x)
                .abs()
                .max((d.y / s.y).abs())
                .max((d.z / s.z).abs());
            worst = worst.max(z);
        }
        eprintln!(
            "{name}: cut at byte {cut_at}, {} epochs, worst |difference| {worst:.2} sigma",
            nav.len()
        );
        assert!(worst < 3.0, "{name}: {worst} sigma from the full run");
    }
}

/// A tool with a single odometer wheel (contract §2 allows any number):
/// the simulator's stuck wheel (frozen for 180-220 m at 40-60 % of the
/// route) has no other wheel to be told from, and read as a stop it put the
/// solution hundreds of metres off (280-415 m on 3 km runs of seeds 1-3
/// with `--no-wheel-exclusion`, which keeps it). By default the wheel's
/// speed is left out while it disagrees with the INS, a warning names the
/// stretch, and the INS carries the chainage across it.
#[test]
fn a_single_stuck_wheel_is_left_out_against_the_inertial_solution() {
    let (_tmp, dir) = short_run(&["--length-km", "3", "--odometer-wheels", "1", "--seed", "2"]);
    let errors: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("errors.json")).unwrap()).unwrap();
    let stuck = &errors["odometer"]["stuck"];
    let (a_m, b_m) = (
        stuck["start_m"].as_f64().unwrap(),
        stuck["end_m"].as_f64().unwrap(),
    );
    let truth = nav_states(&dir.join("truth.mcap"), "/truth/nav");
    let at = |d: f64| *truth.iter().find(|s| s.distance_m >= d).unwrap();
    let (ta, tb) = (at(a_m), at(b_m));
    let survey = dir.join("markers.csv");
    let horizontal_max = |out: &Path, extra: &[&str]| {
        assert_ok(&process_with(&dir.join("run.mcap"), &survey, out, extra));
        let e = ok(&[
            "evaluate",
            out.to_str().unwrap(),
            "--truth",
            dir.join("truth.mcap").to_str().unwrap(),
            "--json",
        ]);
        let v: serde_json::Value = serde_json::from_slice(&e.stdout).unwrap();
        v["horizontal_m"]["max"].as_f64().unwrap()
    };
    let out = dir.join("out.nav.mcap");
    let gated = horizontal_max(&out, &[]);
    // The wheel's slips at bends and speed excursions (up to 1 m each in the
    // simulator) stay in part, with no other wheel to leave them out: 0.33 m
    // on this seed, 0.16-0.27 m on seeds 1 and 3 (0.3-1.4 m before the
    // single wheel's acceleration noise); 2 m is that with room, two orders
    // of magnitude below the stuck wheel kept.
    assert!(gated < 2.0, "horizontal max {gated} m");
    let kept_out = dir.join("kept.nav.mcap");
    let kept = horizontal_max(&kept_out, &["--no-wheel-exclusion"]);
    assert!(kept > 50.0, "the stuck wheel kept: horizontal max {kept} m");
    // The quality summary counts the episodes left out; none when kept.
    let exclusions = |out: &Path| -> usize {
        pignav::io::read_metadata(out, "pignav.processing")
            .unwrap()
            .unwrap()["wheel_exclusions"]
            .parse()
            .unwrap()
    };
    assert!(exclusions(&out) >= 1);
    assert_eq!(exclusions(&kept_out), 0);
    // The episode's warning spans the stuck stretch: the gate acts on the
    // first 0.1 s window that reads short, and ends on the first that agrees.
    let found = events(&out)
        .into_iter()
        .filter(|(_, level, text)| {
            *level >= 3 && text.contains("odometer disagrees with the inertial solution")
        })
        .map(|(t, _, text)| {
            let to: u64 = text
                .split(" to t=")
                .nth(1)
                .and_then(|s| s.split(' ').next())
                .and_then(|s| s.parse().ok())
                .unwrap_or_else(|| panic!("no end time in {text}"));
            (t, to)
        })
        .find(|&(from, to)| from < tb.timestamp_ns && to > ta.timestamp_ns)
        .unwrap_or_else(|| panic!("no disagreement warning over {a_m:.0}-{b_m:.0} m"));
    let s_ns = 1_000_000_000;
    assert!(
        found.0.abs_diff(ta.timestamp_ns) < s_ns && found.1.abs_diff(tb.timestamp_ns) < s_ns,
        "warning {found:?} against the stuck stretch {}-{} ns",
        ta.timestamp_ns,
        tb.timestamp_ns
    );
    // The chainage over the stretch is the INS's: within 2 m of the true
    // 180-220 m (2 % of the INS's ~1 minute of coasting).
    let sm = smoothed(&out);
    let chain = |t: u64| sm.iter().find(|s| s.timestamp_ns >= t).unwrap().distance_m;
    let got = chain(tb.timestamp_ns) - chain(ta.timestamp_ns);
    assert!(
        (got - (b_m - a_m)).abs() < 2.0,
        "chainage over the stuck stretch {got} m, true {} m",
        b_m - a_m
    );
}
