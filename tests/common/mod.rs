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

/// A short simulated run shared by the tests of one test binary.
pub fn small_run() -> &'static Path {
    static DIR: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    &DIR.get_or_init(|| {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("sim");
        ok(&[
            "simulate",
            "--length-km",
            "1",
            "--seed",
            "3",
            "--marker-spacing-m",
            "300",
            "--warmup-s",
            "60",
            "--vibration-s",
            "60",
            "--quiet-s",
            "660",
            "--quiet",
            "-o",
            dir.to_str().unwrap(),
        ]);
        (tmp, dir)
    })
    .1
}
