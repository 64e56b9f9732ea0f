//! `pignav import` round trip: a simulated run written out as the text logs
//! (IMU in forward-right-down axes), imported back and processed, gives the
//! same navigation as the original run.

mod common;

use std::fmt::Write as _;
use std::path::Path;

use common::{ok, pignav, small_run};
use pignav::io::{IndexedMessages, Order, read_metadata};
use pignav::msg::{ImuSample, MarkerPass, NavState, OdometerSample};

fn t_s(t_ns: u64) -> String {
    format!("{}.{:09}", t_ns / 1_000_000_000, t_ns % 1_000_000_000)
}

/// Writes the run's topics as the three text logs (f64 printed shortest
/// round-trip, so nothing is lost).
fn to_text(run: &Path, dir: &Path) {
    let read = |t: &str| IndexedMessages::open(run, &[t], None, Order::Forward).unwrap();
    let mut imu = String::from("# t_s dtheta_frd_rad(3) dv_frd_m_s(3) temperature_c\n");
    for m in read("/imu") {
        let s: ImuSample = m.unwrap().decode().unwrap();
        let (a, v) = (s.delta_angle.unwrap(), s.delta_velocity.unwrap());
        // FRD: y and z negated (exact in floating point).
        writeln!(
            imu,
            "{} {} {} {} {} {} {} {}",
            t_s(s.timestamp_ns),
            a.x,
            -a.y,
            -a.z,
            v.x,
            -v.y,
            -v.z,
            s.temperature_c
        )
        .unwrap();
    }
    std::fs::write(dir.join("imu.txt"), imu).unwrap();
    let mut odo = String::new();
    for m in read("/odometer") {
        let s: OdometerSample = m.unwrap().decode().unwrap();
        if odo.is_empty() {
            let cols: Vec<String> = (0..s.ticks.len()).map(|i| format!("wheel_{i}")).collect();
            writeln!(odo, "t_s,{}", cols.join(",")).unwrap();
        }
        let ticks: Vec<String> = s.ticks.iter().map(i64::to_string).collect();
        writeln!(odo, "{},{}", t_s(s.timestamp_ns), ticks.join(",")).unwrap();
    }
    std::fs::write(dir.join("odometer.csv"), odo).unwrap();
    let mut pass = String::from("timestamp_ns,marker_id\n");
    for m in read("/marker_pass") {
        let s: MarkerPass = m.unwrap().decode().unwrap();
        writeln!(pass, "{},{}", s.timestamp_ns, s.marker_id).unwrap();
    }
    std::fs::write(dir.join("passes.csv"), pass).unwrap();
}

fn messages<M: prost::Message + Default>(path: &Path, topic: &str) -> Vec<M> {
    IndexedMessages::open(path, &[topic], None, Order::Forward)
        .unwrap()
        .map(|m| m.unwrap().decode().unwrap())
        .collect()
}

#[test]
fn simulated_run_round_trips_through_the_text_formats() {
    let sim = small_run();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    to_text(&sim.join("run.mcap"), dir);
    let run2 = dir.join("run2.mcap");
    let (imu, odo, pass) = (
        dir.join("imu.txt"),
        dir.join("odometer.csv"),
        dir.join("passes.csv"),
    );
    let args = [
        "import",
        "--imu",
        imu.to_str().unwrap(),
        "--imu-axes",
        "frd",
        "--odometer",
        odo.to_str().unwrap(),
        "--passes",
        pass.to_str().unwrap(),
        "--meters-per-tick",
        "0.003",
        "-o",
        run2.to_str().unwrap(),
        "-q",
    ];
    ok(&args);
    // No overwrite without --force.
    assert_eq!(pignav(&args).status.code(), Some(1));
    // The same messages, and the contract metadata.
    let orig = sim.join("run.mcap");
    assert_eq!(
        messages::<ImuSample>(&orig, "/imu"),
        messages::<ImuSample>(&run2, "/imu")
    );
    assert_eq!(
        messages::<OdometerSample>(&orig, "/odometer"),
        messages::<OdometerSample>(&run2, "/odometer")
    );
    assert_eq!(
        messages::<MarkerPass>(&orig, "/marker_pass"),
        messages::<MarkerPass>(&run2, "/marker_pass")
    );
    let m1 = read_metadata(&orig, "pignav.run").unwrap().unwrap();
    let m2 = read_metadata(&run2, "pignav.run").unwrap().unwrap();
    for k in ["odometer.meters_per_tick", "odometer.wheels", "imu.rate_hz"] {
        assert_eq!(m1[k], m2[k], "{k}");
    }
    // Processed, the same navigation to the bit.
    let markers = sim.join("markers.csv");
    let (o1, o2) = (dir.join("a.nav.mcap"), dir.join("b.nav.mcap"));
    for (r, o) in [(&orig, &o1), (&run2, &o2)] {
        ok(&[
            "process",
            r.to_str().unwrap(),
            "--markers",
            markers.to_str().unwrap(),
            "-o",
            o.to_str().unwrap(),
            "-q",
        ]);
    }
    let (n1, n2) = (
        messages::<NavState>(&o1, "/nav/smoothed"),
        messages::<NavState>(&o2, "/nav/smoothed"),
    );
    assert!(n1.len() > 1000);
    assert_eq!(n1, n2);
}

#[test]
fn bad_text_is_a_clear_error() {
    let tmp = tempfile::tempdir().unwrap();
    let imu = tmp.path().join("imu.txt");
    std::fs::write(&imu, "0.01 0 0 0 0 0 9.8e-2\n0.02 0 0 x 0 0 9.8e-2\n").unwrap();
    let out = tmp.path().join("run.mcap");
    let o = pignav(&[
        "import",
        "--imu",
        imu.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("imu.txt: line 2") && err.contains("`x`"),
        "{err}"
    );
    assert!(!out.exists(), "no partial output");
    let left: Vec<_> = std::fs::read_dir(tmp.path()).unwrap().collect();
    assert_eq!(left.len(), 1, "no temporary file left");
}
