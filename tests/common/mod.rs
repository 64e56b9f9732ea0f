//! Helpers shared by the end-to-end tests: run the real binary, simulate once.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

pub fn pignav(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_pignav"))
        .args(args)
        .output()
        .expect("the pignav binary runs")
}

pub fn ok(args: &[&str]) -> Output {
    let out = pignav(args);
    assert!(
        out.status.success(),
        "pignav {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Simulates a run with `args` (after `simulate`) into a new temporary
/// directory; returns the directory guard and the run directory.
pub fn simulate(args: &[&str]) -> (tempfile::TempDir, PathBuf) {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("sim");
    let mut all = vec!["simulate"];
    all.extend_from_slice(args);
    all.extend_from_slice(&["--quiet", "-o", dir.to_str().unwrap()]);
    ok(&all);
    (tmp, dir)
}

/// `simulate` options of a short launch trap: 1 min of warm-up and of
/// vibration, 11 min of quiet (enough for the alignment's 10 min window).
pub const SHORT_TRAP: [&str; 6] = [
    "--warmup-s",
    "60",
    "--vibration-s",
    "60",
    "--quiet-s",
    "660",
];

/// Simulates a run with a short launch trap ([`SHORT_TRAP`]) and `args`.
pub fn simulate_short(args: &[&str]) -> (tempfile::TempDir, PathBuf) {
    let mut all = SHORT_TRAP.to_vec();
    all.extend_from_slice(args);
    simulate(&all)
}

/// A short simulated run shared by the tests of one test binary.
pub fn small_run() -> &'static Path {
    static DIR: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    &DIR.get_or_init(|| {
        simulate_short(&[
            "--length-km",
            "1",
            "--seed",
            "3",
            "--marker-spacing-m",
            "300",
        ])
    })
    .1
}

/// Fault injection: rewrites `src` into `dst` through the crate's own reader
/// and writer, passing every message through `f` (return none to drop it,
/// several to add some). Schemas, channels, metadata and attachments are
/// copied unchanged; the output is a valid, intact MCAP.
pub fn rewrite(
    src: &Path,
    dst: &Path,
    mut f: impl FnMut(pignav::io::RawMessage) -> Vec<pignav::io::RawMessage>,
) {
    use pignav::io::{CopyStats, McapReader, McapWriter, Record};
    let mut r = McapReader::open(src).unwrap();
    let mut w = McapWriter::create(dst).unwrap();
    let mut stats = CopyStats::default();
    while let Some(rec) = r.next_record().unwrap() {
        match rec {
            Record::Message(m) => {
                for m in f(m) {
                    stats
                        .copy_record(&mut w, Record::Message(m), "fault")
                        .unwrap();
                }
            }
            other => stats.copy_record(&mut w, other, "fault").unwrap(),
        }
    }
    w.finish().unwrap();
}

/// Rewrites only the `/imu` samples through `f` (decoded and re-encoded).
pub fn rewrite_imu(src: &Path, dst: &Path, mut f: impl FnMut(&mut pignav::msg::ImuSample) -> bool) {
    use prost::Message as _;
    rewrite(src, dst, |mut m| {
        if m.channel.topic != "/imu" {
            return vec![m];
        }
        let mut s: pignav::msg::ImuSample = m.decode().unwrap();
        if !f(&mut s) {
            return vec![];
        }
        m.log_time_ns = s.timestamp_ns;
        m.publish_time_ns = s.timestamp_ns;
        m.data = s.encode_to_vec();
        vec![m]
    });
}

/// Rewrites only the `/odometer` samples through `f`.
pub fn rewrite_odometer(
    src: &Path,
    dst: &Path,
    mut f: impl FnMut(&mut pignav::msg::OdometerSample),
) {
    use prost::Message as _;
    rewrite(src, dst, |mut m| {
        if m.channel.topic != "/odometer" {
            return vec![m];
        }
        let mut s: pignav::msg::OdometerSample = m.decode().unwrap();
        f(&mut s);
        m.data = s.encode_to_vec();
        vec![m]
    });
}

/// A copy of `src` cut after `len` bytes (power lost while logging).
pub fn truncate(src: &Path, dst: &Path, len: u64) {
    let data = std::fs::read(src).unwrap();
    std::fs::write(dst, &data[..len as usize]).unwrap();
}

/// The windows of `measurement` in `out`'s `/nav/innovations` that the
/// innovation test flags (`innovations::window_flagged`).
pub fn flagged_windows(out: &Path, measurement: &str) -> Vec<pignav::msg::InnovationWindow> {
    use pignav::io::{IndexedMessages, Order};
    IndexedMessages::open(out, &["/nav/innovations"], None, Order::Forward)
        .unwrap()
        .map(|m| m.unwrap().decode().unwrap())
        .filter(|w: &pignav::msg::InnovationWindow| {
            w.measurement == measurement && pignav::pipeline::innovations::window_flagged(w)
        })
        .collect()
}

/// The flagged window of `pass` with the largest NIS ratio (panics if none).
pub fn worst_flagged<'a>(
    flagged: &'a [pignav::msg::InnovationWindow],
    pass: &str,
) -> &'a pignav::msg::InnovationWindow {
    flagged
        .iter()
        .filter(|w| w.pass == pass)
        .max_by(|a, b| a.ratio.total_cmp(&b.ratio))
        .unwrap_or_else(|| panic!("{pass}: nothing flagged"))
}
