//! `pignav evaluate` through the CLI: truth against itself is 0; a known offset is reported.
mod common;

use common::{ok, pignav, small_run};
use pignav::earth::{Geodetic, geodetic_at_enu};
use pignav::io::{IndexedMessages, McapWriter, Order};
use pignav::msg::NavState;

fn eval_json(args: &[&str]) -> serde_json::Value {
    let out = ok(args);
    serde_json::from_slice(&out.stdout).expect("--json prints one JSON object and nothing else")
}

#[test]
fn truth_against_itself_is_zero() {
    let truth = small_run().join("truth.mcap");
    let t = truth.to_str().unwrap();
    let v = eval_json(&["evaluate", t, "--truth", t, "--json"]);
    assert!(v["points"].as_u64().unwrap() > 1000);
    for k in ["p50", "p80", "p95", "max"] {
        // Same file: interpolation hits every epoch exactly, so errors are 0 to rounding.
        assert!(v["horizontal_m"][k].as_f64().unwrap() < 1e-6);
        assert!(v["vertical_m"][k].as_f64().unwrap() < 1e-6);
    }
}

#[test]
fn a_shifted_solution_reports_the_shift() {
    let dir = small_run();
    let truth = dir.join("truth.mcap");
    let tmp = tempfile::tempdir().unwrap();
    let shifted = tmp.path().join("shifted.mcap");
    // 3 m east, 4 m north (5 m horizontal), 1.5 m up, at every epoch, with
    // sigmas 1.5 / 2 / 3 m: normalized squares 4, 4 and 0.25.
    let offset = nalgebra::Vector3::new(3.0, 4.0, 1.5);
    let sigma = nalgebra::Vector3::new(1.5, 2.0, 3.0);
    // Like a processed file: the run's records (with /marker_pass) plus the solution.
    let mut w = McapWriter::create(&shifted).unwrap();
    pignav::io::copy_all(&dir.join("run.mcap"), &mut w).unwrap();
    let ch = w.channel::<NavState>("/nav/smoothed").unwrap();
    for m in IndexedMessages::open(&truth, &["/truth/nav"], None, Order::Forward).unwrap() {
        let mut s: NavState = m.unwrap().decode().unwrap();
        let p = geodetic_at_enu(
            &Geodetic::from_deg(s.latitude_deg, s.longitude_deg, s.height_m),
            &offset,
        );
        s.latitude_deg = p.lat_rad.to_degrees();
        s.longitude_deg = p.lon_rad.to_degrees();
        s.height_m = p.height_m;
        s.position_sigma_enu = Some(sigma.into());
        w.write(&ch, s.timestamp_ns, &s).unwrap();
    }
    w.finish().unwrap();
    let markers = dir.join("markers.csv");
    let v = eval_json(&[
        "evaluate",
        shifted.to_str().unwrap(),
        "--truth",
        truth.to_str().unwrap(),
        "--markers",
        markers.to_str().unwrap(),
        "--json",
    ]);
    for k in ["p50", "p80", "p95", "max"] {
        // The shift is applied at the truth point and read back in its ENU frame: exact to
        // ~1e-9 m; the bound allows for the curvature of the ellipsoid over 5 m (< 1e-5 m).
        assert!(
            (v["horizontal_m"][k].as_f64().unwrap() - 5.0).abs() < 1e-4,
            "{v}"
        );
        assert!(
            (v["vertical_m"][k].as_f64().unwrap() - 1.5).abs() < 1e-4,
            "{v}"
        );
    }
    // The survey's passed markers define spacing classes for the points between them.
    assert!(v["used_markers"].as_u64().unwrap() >= 1);
    // Against its sigmas: horizontally 4 + 4 = 8 is beyond the 80 % ellipse's
    // 3.22 at every point, vertically 0.5σ inside the ±1.28σ interval; the
    // mean squares are the squares themselves (the same at every point, so
    // exact to the shift's ~1e-9 m read-back).
    for share in ["within_80_bound", "within_80_bound_all"] {
        let b = &v[share];
        assert_eq!(b["horizontal"].as_f64(), Some(0.0), "{b}");
        assert_eq!(b["vertical"].as_f64(), Some(1.0), "{b}");
        let ms: Vec<f64> = b["mean_square_enu"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        for (got, want) in ms.iter().zip([4.0, 4.0, 0.25]) {
            assert!((got - want).abs() < 1e-6, "{share}: {ms:?}");
        }
    }
    let table = ok(&[
        "evaluate",
        shifted.to_str().unwrap(),
        "--truth",
        truth.to_str().unwrap(),
    ]);
    assert!(String::from_utf8_lossy(&table.stdout).contains("horizontal error, m"));
}

#[test]
fn missing_files_are_clear_errors() {
    let out = pignav(&[
        "evaluate",
        "/nonexistent/out.mcap",
        "--truth",
        "/nonexistent/t.mcap",
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/out.mcap"));
}
