//! `pignav export` through the CLI on the processed demo fixture: the CSV
//! columns and step, the bend list against the simulator's route, GeoJSON and
//! KML structure, and the refusals.

mod common;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use common::{ok, pignav};
use pignav::sim::{SimConfig, Simulator};
use serde_json::Value;

const COLUMNS: [&str; 17] = [
    "distance_m",
    "timestamp_ns",
    "latitude_deg",
    "longitude_deg",
    "height_m",
    "heading_deg",
    "pitch_deg",
    "roll_deg",
    "sigma_east_m",
    "sigma_north_m",
    "sigma_up_m",
    "curvature_h_per_m",
    "curvature_v_per_m",
    "curvature_per_m",
    "strain_h",
    "strain_v",
    "strain",
];

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/demo")
        .join(name)
}

/// The demo fixture processed once into a temporary directory.
fn processed() -> &'static Path {
    static OUT: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    &OUT.get_or_init(|| {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("demo.nav.mcap");
        ok(&[
            "process",
            fixture("run.mcap").to_str().unwrap(),
            "--markers",
            fixture("markers.csv").to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "-q",
        ]);
        (tmp, out)
    })
    .1
}

fn export(format: &str, extra: &[&str]) -> (tempfile::TempDir, PathBuf) {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join(format!("out.{format}"));
    let mut args = vec![
        "export",
        processed().to_str().unwrap(),
        "--format",
        format,
        "-o",
        out.to_str().unwrap(),
        "-q",
    ];
    args.extend_from_slice(extra);
    ok(&args);
    (tmp, out)
}

fn read_csv(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let mut r = csv::Reader::from_path(path).unwrap();
    let header = r.headers().unwrap().iter().map(String::from).collect();
    let rows = r
        .records()
        .map(|x| x.unwrap().iter().map(String::from).collect())
        .collect();
    (header, rows)
}

fn survey_ids() -> Vec<String> {
    let mut r = csv::Reader::from_path(fixture("markers.csv")).unwrap();
    r.records().map(|x| x.unwrap()[0].to_string()).collect()
}

#[test]
fn csv_has_the_documented_columns_and_the_step() {
    for (step, extra) in [(1.0, vec![]), (2.5, vec!["--step-m", "2.5"])] {
        let (_t, out) = export("csv", &extra);
        let (header, rows) = read_csv(&out);
        assert_eq!(header, COLUMNS);
        let f = |r: &Vec<String>, c: &str| -> f64 {
            r[COLUMNS.iter().position(|x| *x == c).unwrap()]
                .parse()
                .unwrap()
        };
        // The fixture route is 2000 m; the smoothed chainage ends within the
        // odometer scale error (0.2 %, 4 m) of it.
        let last = f(rows.last().unwrap(), "distance_m");
        assert!((last - 2000.0).abs() < 6.0, "ends at {last}");
        assert_eq!(rows.len(), (last / step) as usize + 1);
        let mut prev_t = 0u64;
        for (k, r) in rows.iter().enumerate() {
            // Exactly k·step (printed to the mm).
            assert!((f(r, "distance_m") - k as f64 * step).abs() < 1e-9);
            let t: u64 = r[1].parse().unwrap();
            assert!(t >= prev_t, "time runs forward with distance");
            prev_t = t;
            // Near the fixture's launch point (52° N, 48° E), 2 km route.
            assert!((f(r, "latitude_deg") - 52.0).abs() < 0.03);
            assert!((f(r, "longitude_deg") - 48.0).abs() < 0.05);
            let h = f(r, "heading_deg");
            assert!((0.0..360.0).contains(&h));
            assert!(f(r, "pitch_deg").abs() <= 90.0);
            for c in ["sigma_east_m", "sigma_north_m", "sigma_up_m"] {
                let s = f(r, c);
                // The smoother's 1-sigma is positive and below a few metres here.
                assert!(s > 0.0 && s < 5.0, "{c} {s}");
            }
            // Strain is curvature × D / 2 with D = 1.42 m from the run metadata
            // (both printed to 7 significant digits).
            for (k, e) in [
                ("curvature_h_per_m", "strain_h"),
                ("curvature_v_per_m", "strain_v"),
                ("curvature_per_m", "strain"),
            ] {
                let want = f(r, k) * 1.42 / 2.0;
                assert!(
                    (f(r, e) - want).abs() <= 1e-6 * want.abs() + 1e-12,
                    "{e} at {k}"
                );
            }
            let (kh, kv) = (f(r, "curvature_h_per_m"), f(r, "curvature_v_per_m"));
            assert!((kh.hypot(kv) - f(r, "curvature_per_m")).abs() < 1e-6 * kh.hypot(kv) + 1e-12);
        }
    }
}

/// The fixture's route, planned again by the simulator from its recipe
/// (fixtures/demo/README.md; the route depends on seed, length and pipe only).
fn fixture_route_bends() -> Vec<pignav::sim::route::TruthBend> {
    let cfg = SimConfig {
        length_km: 2.0,
        seed: 1,
        ..SimConfig::default()
    };
    let sim = Simulator::new(&cfg).unwrap();
    // Guard: the same route as the committed fixture's errors.json.
    let drawn: Value =
        serde_json::from_str(&std::fs::read_to_string(fixture("errors.json")).unwrap()).unwrap();
    let starts: Vec<f64> = drawn["route_features"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["start_m"].as_f64().unwrap())
        .collect();
    let mine: Vec<f64> = sim.route().features.iter().map(|f| f.start_m).collect();
    // (to 1e-9 m: the fixture was written by an earlier build whose rounding
    // differed in the last digit)
    assert_eq!(starts.len(), mine.len());
    for (a, b) in starts.iter().zip(&mine) {
        assert!(
            (a - b).abs() < 1e-9,
            "the simulator no longer plans the fixture's route"
        );
    }
    sim.route().bends()
}

#[test]
fn bend_list_matches_the_simulated_route() {
    let (_t, out) = export("bends", &[]);
    let (header, rows) = read_csv(&out);
    let col = |c: &str| header.iter().position(|x| x == c).unwrap();
    let num = |r: &Vec<String>, c: &str| -> f64 { r[col(c)].parse().unwrap() };
    let truth = fixture_route_bends();
    assert!(truth.len() >= 10, "{truth:?}");
    let mut used = vec![false; rows.len()];
    for t in truth.iter().filter(|t| t.angle_deg.abs() >= 2.0) {
        // The output chainage runs up to 3.2 m ahead of the truth's at 2 km
        // (odometer scale error): match by the bend's middle within 5 m.
        let hits: Vec<usize> = (0..rows.len())
            .filter(|&i| {
                let mid = 0.5 * (num(&rows[i], "start_m") + num(&rows[i], "end_m"));
                mid > t.start_m - 5.0 && mid < t.end_m + 5.0
            })
            .collect();
        assert_eq!(hits.len(), 1, "truth {t:?}: rows {hits:?}");
        let r = &rows[hits[0]];
        used[hits[0]] = true;
        let rel = num(r, "radius_m") / t.radius_m - 1.0;
        let r_d = t.radius_m / 1.42;
        // Issue 8: 5 % for field bends (40 D), 10 % for induction bends (5 D);
        // 5 % for the 400 D slopes too.
        let tol = if r_d < 15.0 { 0.10 } else { 0.05 };
        eprintln!(
            "truth {:>7.1}..{:>7.1} m {:>7.2} deg R {:>6.1} m ({:>3.0} D): found R {:>7.2} m, angle {:>7.2} deg, {} {}; radius error {:+.2} %",
            t.start_m,
            t.end_m,
            t.angle_deg,
            t.radius_m,
            r_d,
            num(r, "radius_m"),
            num(r, "angle_deg"),
            r[col("kind")],
            r[col("direction")],
            100.0 * rel
        );
        assert!(rel.abs() < tol, "truth {t:?}: row {r:?}");
        // The smoothed heading is good to 0.015° here (BENCHMARKS); allow 0.1°.
        assert!(
            (num(r, "angle_deg") - t.angle_deg.abs()).abs() < 0.1,
            "{t:?} {r:?}"
        );
        let want = match (t.vertical, t.angle_deg > 0.0) {
            (false, true) => "right",
            (false, false) => "left",
            (true, true) => "up",
            (true, false) => "down",
        };
        assert_eq!(r[col("direction")], want, "{t:?}");
        let kind = if r_d < 15.0 {
            "induction"
        } else if r_d < 100.0 {
            "field_bend"
        } else {
            "elastic"
        };
        assert_eq!(r[col("kind")], kind, "{t:?}");
    }
    for (r, u) in rows.iter().zip(&used) {
        assert!(u, "false bend {r:?}");
    }
}

fn positions(geom: &Value) -> Vec<[f64; 3]> {
    geom["coordinates"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            let a = p.as_array().unwrap();
            assert!(a.len() == 2 || a.len() == 3, "a position is 2 or 3 numbers");
            let lon = a[0].as_f64().unwrap();
            let lat = a[1].as_f64().unwrap();
            assert!((-180.0..=180.0).contains(&lon) && (-90.0..=90.0).contains(&lat));
            [lon, lat, a.get(2).map_or(0.0, |h| h.as_f64().unwrap())]
        })
        .collect()
}

/// Local metres (flat Earth about 52° N) from lon/lat/h.
fn local_m(p: [f64; 3]) -> [f64; 3] {
    let m = 111_320.0;
    [
        (p[0] - 48.0) * m * 52f64.to_radians().cos(),
        (p[1] - 52.0) * m,
        p[2],
    ]
}

fn seg_dist(p: [f64; 3], a: [f64; 3], b: [f64; 3]) -> f64 {
    let d: Vec<f64> = (0..3).map(|i| b[i] - a[i]).collect();
    let v: Vec<f64> = (0..3).map(|i| p[i] - a[i]).collect();
    let dd: f64 = d.iter().map(|x| x * x).sum();
    let w = if dd > 0.0 {
        (v.iter().zip(&d).map(|(x, y)| x * y).sum::<f64>() / dd).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (0..3)
        .map(|i| (v[i] - w * d[i]).powi(2))
        .sum::<f64>()
        .sqrt()
}

#[test]
fn geojson_is_a_feature_collection_with_line_markers_and_bends() {
    let (_t, out) = export("geojson", &[]);
    let v: Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(v["type"], "FeatureCollection");
    let features = v["features"].as_array().unwrap();
    for f in features {
        assert_eq!(f["type"], "Feature");
        assert!(f["properties"].is_object());
        let g = &f["geometry"];
        match g["type"].as_str().unwrap() {
            "Point" => {
                let c = g["coordinates"].as_array().unwrap();
                assert!(c.len() == 2 || c.len() == 3);
                assert!(c.iter().all(Value::is_number));
            }
            "LineString" => assert!(positions(g).len() >= 2, "RFC 7946 §3.1.4"),
            t => panic!("unexpected geometry {t}"),
        }
    }
    let kind = |k: &str| -> Vec<&Value> {
        features
            .iter()
            .filter(|f| f["properties"]["feature"] == k)
            .collect()
    };
    // The centreline: decimated, yet every 1 m CSV point lies within the 0.1 m
    // tolerance of it (plus 1 mm for the printed precision).
    let line = kind("centreline");
    assert_eq!(line.len(), 1);
    let poly: Vec<[f64; 3]> = positions(&line[0]["geometry"])
        .into_iter()
        .map(local_m)
        .collect();
    let (_t2, csv_out) = export("csv", &[]);
    let (_, rows) = read_csv(&csv_out);
    assert!(
        poly.len() < rows.len() / 2,
        "decimated: {} of {}",
        poly.len(),
        rows.len()
    );
    let mut seg = 0;
    for r in &rows {
        let p = local_m([
            r[3].parse().unwrap(),
            r[2].parse().unwrap(),
            r[4].parse().unwrap(),
        ]);
        // Points come in order; search the current and next few segments.
        let (best_i, best) = (seg..(seg + 50).min(poly.len() - 1))
            .map(|i| (i, seg_dist(p, poly[i], poly[i + 1])))
            .fold((seg, f64::INFINITY), |a, b| if b.1 < a.1 { b } else { a });
        assert!(best < 0.101, "point at {} m is {best} m off the line", r[0]);
        seg = best_i;
    }
    // Markers: every survey point with its verdict; used markers have a residual.
    let markers = kind("marker");
    let ids: Vec<&str> = markers
        .iter()
        .map(|m| m["properties"]["id"].as_str().unwrap())
        .collect();
    assert_eq!(ids, survey_ids());
    for m in &markers {
        let p = &m["properties"];
        let verdict = p["verdict"].as_str().unwrap();
        assert!(!verdict.is_empty(), "{m}");
        if verdict == "consistent" {
            assert!(p["residual_e_m"].is_number() && p["distance_m"].is_number());
        }
    }
    assert!(
        markers
            .iter()
            .any(|m| m["properties"]["verdict"] == "consistent")
    );
    // Positions are the survey's: lon/lat as printed on /nav/route (1e-8 deg),
    // the height from the pass position plus the residual (1 mm: both are
    // the same transforms run backwards).
    let mut survey = csv::Reader::from_path(fixture("markers.csv")).unwrap();
    for (m, row) in markers.iter().zip(survey.records()) {
        let row = row.unwrap();
        let c = m["geometry"]["coordinates"].as_array().unwrap();
        let f = |i: usize| -> f64 { row[i].parse().unwrap() };
        assert!((c[0].as_f64().unwrap() - f(2)).abs() < 1e-8, "{m}");
        assert!((c[1].as_f64().unwrap() - f(1)).abs() < 1e-8, "{m}");
        if m["properties"]["distance_m"].is_number() {
            assert!(
                (c[2].as_f64().unwrap() - f(3)).abs() < 1e-3,
                "{m} vs {row:?}"
            );
        }
    }
    // Bends: the same list as the bend export.
    let (_t3, bends_out) = export("bends", &[]);
    let (_, brows) = read_csv(&bends_out);
    let bends = kind("bend");
    assert_eq!(bends.len(), brows.len());
    for (b, r) in bends.iter().zip(&brows) {
        let start: f64 = r[0].parse().unwrap();
        assert!((b["properties"]["start_m"].as_f64().unwrap() - start).abs() < 1e-3);
        assert!(b["properties"]["radius_m"].is_number());
    }
}

#[test]
fn kml_parses_with_line_markers_and_bends() {
    let (_t, out) = export("kml", &[]);
    let text = std::fs::read_to_string(&out).unwrap();
    let doc = roxmltree::Document::parse(&text).expect("well-formed XML");
    let kml_ns = "http://www.opengis.net/kml/2.2";
    assert_eq!(doc.root_element().tag_name().name(), "kml");
    assert_eq!(doc.root_element().tag_name().namespace(), Some(kml_ns));
    let folders: Vec<_> = doc
        .descendants()
        .filter(|n| n.has_tag_name((kml_ns, "Folder")))
        .collect();
    let names: Vec<&str> = folders
        .iter()
        .map(|f| {
            f.children()
                .find(|n| n.has_tag_name((kml_ns, "name")))
                .unwrap()
                .text()
                .unwrap()
        })
        .collect();
    assert_eq!(names, ["Centreline", "Markers", "Bends"]);
    fn placemarks<'a, 'i>(f: &roxmltree::Node<'a, 'i>) -> Vec<roxmltree::Node<'a, 'i>> {
        f.children()
            .filter(|n| n.has_tag_name(("http://www.opengis.net/kml/2.2", "Placemark")))
            .collect()
    }
    let coords = |n: &roxmltree::Node| -> Vec<[f64; 3]> {
        n.descendants()
            .find(|x| x.has_tag_name((kml_ns, "coordinates")))
            .unwrap()
            .text()
            .unwrap()
            .split_whitespace()
            .map(|t| {
                let v: Vec<f64> = t.split(',').map(|x| x.parse().unwrap()).collect();
                assert_eq!(v.len(), 3, "lon,lat,alt");
                [v[0], v[1], v[2]]
            })
            .collect()
    };
    // The centreline: one LineString with absolute altitudes, the same points
    // as the GeoJSON line.
    let line = placemarks(&folders[0]);
    assert_eq!(line.len(), 1);
    let mode = line[0]
        .descendants()
        .find(|x| x.has_tag_name((kml_ns, "altitudeMode")))
        .unwrap();
    assert_eq!(mode.text(), Some("absolute"));
    let pts = coords(&line[0]);
    let (_t2, gj) = export("geojson", &[]);
    let v: Value = serde_json::from_str(&std::fs::read_to_string(&gj).unwrap()).unwrap();
    let gline = positions(&v["features"][0]["geometry"]);
    assert_eq!(pts.len(), gline.len());
    for (a, b) in pts.iter().zip(&gline) {
        // Both printed to 1e-9 deg and 1 mm.
        assert!((a[0] - b[0]).abs() < 2e-9 && (a[1] - b[1]).abs() < 2e-9);
        assert!((a[2] - b[2]).abs() < 2e-3);
        // Heights near the fixture's 100 m launch height (the route's slopes
        // and an HDD-free 2 km keep it within ±40 m).
        assert!((a[2] - 100.0).abs() < 40.0);
    }
    let marks = placemarks(&folders[1]);
    let ids: Vec<&str> = marks
        .iter()
        .map(|m| {
            m.children()
                .find(|n| n.has_tag_name((kml_ns, "name")))
                .unwrap()
                .text()
                .unwrap()
        })
        .collect();
    assert_eq!(ids, survey_ids());
    for m in &marks {
        assert_eq!(coords(m).len(), 1);
    }
    let (_t3, bends_out) = export("bends", &[]);
    let (_, brows) = read_csv(&bends_out);
    let bends = placemarks(&folders[2]);
    assert_eq!(bends.len(), brows.len());
    for b in &bends {
        assert!(coords(b).len() >= 2);
    }
}

#[test]
fn refusals_and_errors_name_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    // The raw run has no /nav/smoothed: exit 1, naming the file and the topic.
    let out = tmp.path().join("x.csv");
    let run = fixture("run.mcap");
    let o = pignav(&[
        "export",
        run.to_str().unwrap(),
        "--format",
        "csv",
        "-o",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("/nav/smoothed") && err.contains("run.mcap"),
        "{err}"
    );
    assert!(!out.exists());
    // Never the input itself, even with --force.
    let input = processed().to_str().unwrap();
    let o = pignav(&["export", input, "--format", "csv", "-o", input, "--force"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        processed().metadata().unwrap().len() > 1_000_000,
        "input intact"
    );
    // An existing output only with --force.
    std::fs::write(&out, "keep me").unwrap();
    let args = [
        "export",
        input,
        "--format",
        "csv",
        "-o",
        out.to_str().unwrap(),
        "-q",
    ];
    let o = pignav(&args);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--force"));
    assert_eq!(std::fs::read_to_string(&out).unwrap(), "keep me");
    let mut forced = args.to_vec();
    forced.push("--force");
    ok(&forced);
    let first = std::fs::read(&out).unwrap();
    assert!(first.starts_with(b"distance_m,"));
    // Deterministic: the same input and flags give the same bytes.
    ok(&forced);
    assert_eq!(std::fs::read(&out).unwrap(), first);
    // No temporary files left beside the output.
    let left: Vec<_> = std::fs::read_dir(tmp.path()).unwrap().collect();
    assert_eq!(left.len(), 1);
    // A step of zero is a usage error.
    let o = pignav(&[
        "export",
        input,
        "--format",
        "csv",
        "-o",
        out.to_str().unwrap(),
        "--step-m",
        "0",
    ]);
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn curvature_channel_of_process_matches_the_csv() {
    use pignav::io::{IndexedMessages, Order};
    let mut msgs = Vec::new();
    for m in IndexedMessages::open(processed(), &["/nav/curvature"], None, Order::Forward).unwrap()
    {
        let m = m.unwrap();
        let c: pignav::msg::CurvatureSample = m.decode().unwrap();
        // Contract §1: log time equals the message's timestamp.
        assert_eq!(m.log_time_ns, c.timestamp_ns);
        msgs.push(c);
    }
    let (_t, out) = export("csv", &[]);
    let (_, rows) = read_csv(&out);
    // One message per metre, the same chainages, times and values as the
    // export (both from /nav/smoothed; the CSV prints 7 significant digits).
    assert_eq!(msgs.len(), rows.len());
    for (c, r) in msgs.iter().zip(&rows) {
        let f = |i: usize| -> f64 { r[i].parse().unwrap() };
        assert!((c.distance_m - f(0)).abs() < 1e-9);
        assert_eq!(c.timestamp_ns.to_string(), r[1]);
        assert_eq!(c.outer_diameter_m, 1.42, "from the run metadata");
        for (v, i) in [
            (c.curvature_h_per_m, 11),
            (c.curvature_v_per_m, 12),
            (c.curvature_per_m, 13),
            (c.strain_h, 14),
            (c.strain_v, 15),
            (c.strain, 16),
        ] {
            assert!(
                (v - f(i)).abs() <= 1e-6 * v.abs() + 1e-15,
                "{v} vs {}",
                r[i]
            );
        }
    }
    // Bends show in it: the 5 D induction bends of the fixture (R = 7.1 m)
    // peak near 1/R (1 m average inside arcs of 4-10 m).
    let peak = msgs.iter().map(|c| c.curvature_per_m).fold(0.0, f64::max);
    assert!((peak * 7.1 - 1.0).abs() < 0.1, "peak curvature {peak} 1/m");
}

/// Topics a layout panel reads: map topics, 3-D topics, plot paths, the log topic.
fn layout_topics(v: &Value) -> Vec<(String, Option<String>)> {
    let mut out = Vec::new();
    for (id, cfg) in v["configById"].as_object().unwrap() {
        let kind = id.split('!').next().unwrap();
        match kind {
            "map" => {
                out.push((cfg["followTopic"].as_str().unwrap().to_string(), None));
                for t in cfg["topicColors"].as_object().unwrap().keys() {
                    out.push((t.clone(), None));
                }
            }
            "3D" => {
                for t in cfg["topics"].as_object().unwrap().keys() {
                    out.push((t.clone(), None));
                }
            }
            "Plot" => {
                for p in cfg["paths"].as_array().unwrap() {
                    let s = p["value"].as_str().unwrap();
                    // Message filters `{field=="value"}` follow the topic.
                    let (topic, field) = s.split_once('.').unwrap();
                    let mut parts = topic.split('{');
                    let topic = parts.next().unwrap();
                    out.push((topic.to_string(), Some(field.to_string())));
                    // ... and the filtered fields exist too.
                    for f in parts {
                        let name = f.split("==").next().unwrap();
                        out.push((topic.to_string(), Some(name.to_string())));
                    }
                }
            }
            "RosOut" => out.push((cfg["topicToRender"].as_str().unwrap().to_string(), None)),
            k => panic!("unexpected panel {k}"),
        }
    }
    out
}

#[test]
fn layout_reads_only_channels_of_the_processed_fixture() {
    use prost::Message;
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("layout.json");
    ok(&["layout", "-o", out.to_str().unwrap()]);
    let o = pignav(&["layout", "-o", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1), "no overwrite without --force");
    ok(&["layout", "-o", out.to_str().unwrap(), "--force"]);
    let v: Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    // Every panel of the split tree has a config and vice versa.
    fn leaves(n: &Value, acc: &mut Vec<String>) {
        match n {
            Value::String(s) => acc.push(s.clone()),
            Value::Object(o) => {
                assert!(["row", "column"].contains(&o["direction"].as_str().unwrap()));
                leaves(&o["first"], acc);
                leaves(&o["second"], acc);
            }
            x => panic!("not a layout node: {x}"),
        }
    }
    let mut ids = Vec::new();
    leaves(&v["layout"], &mut ids);
    ids.sort();
    let mut cfg_ids: Vec<String> = v["configById"]
        .as_object()
        .unwrap()
        .keys()
        .cloned()
        .collect();
    cfg_ids.sort();
    assert_eq!(ids, cfg_ids);
    for kind in ["map", "3D", "Plot", "RosOut"] {
        assert!(
            ids.iter().any(|i| i.starts_with(&format!("{kind}!"))),
            "{kind}"
        );
    }
    // Each topic is a channel of the processed demo, with the schema the panel
    // needs, and each plotted field exists in that schema (checked against the
    // descriptor embedded in the file).
    let summary = pignav::io::read_summary(processed()).unwrap();
    let schema_of = |topic: &str| -> std::sync::Arc<pignav::io::SchemaInfo> {
        match summary.channels.values().find(|c| c.topic == topic) {
            Some(c) => c.schema.clone().unwrap(),
            // Until `process` writes /nav/innovations (issue 11 item 2), its
            // fields are checked against the crate's own schema.
            None if topic == "/nav/innovations" => std::sync::Arc::new(pignav::io::SchemaInfo {
                id: 0,
                name: "pignav.v1.InnovationWindow".into(),
                encoding: "protobuf".into(),
                data: pignav::msg::PIGNAV_DESCRIPTOR_SET.into(),
            }),
            None => panic!("layout topic {topic} is not in the output"),
        }
    };
    let topics = layout_topics(&v);
    assert!(topics.len() >= 8);
    for (topic, field) in &topics {
        let schema = schema_of(topic);
        // Every panel has data to show (a channel without messages would
        // leave it empty).
        if summary.channels_on(topic).next().is_some() {
            let n = summary.message_count_by_topic.get(topic).copied();
            assert!(n.unwrap_or(0) > 0, "{topic} has no messages");
        }
        let want = match topic.as_str() {
            "/nav/fix" => "foxglove.LocationFix",
            "/nav/route" => "foxglove.GeoJSON",
            "/nav/pose" => "foxglove.PoseInFrame",
            "/nav/events" => "foxglove.Log",
            "/nav/smoothed" => "pignav.v1.NavState",
            "/nav/curvature" => "pignav.v1.CurvatureSample",
            "/nav/separation" => "pignav.v1.Separation",
            "/nav/innovations" => "pignav.v1.InnovationWindow",
            t => panic!("unexpected topic {t}"),
        };
        assert_eq!(schema.name, want, "{topic}");
        if let Some(field) = field {
            let fds = prost_types::FileDescriptorSet::decode(&schema.data[..]).unwrap();
            let msg = |name: &str| {
                fds.file
                    .iter()
                    .flat_map(|f| f.message_type.iter())
                    .find(|m| m.name() == name)
                    .unwrap()
                    .clone()
            };
            let mut m = msg(want.rsplit('.').next().unwrap());
            for part in field.split('.') {
                let f = m
                    .field
                    .iter()
                    .find(|f| f.name() == part)
                    .unwrap_or_else(|| panic!("{topic}: no field {part} in {}", m.name()))
                    .clone();
                if f.type_name.is_some() {
                    m = msg(f.type_name().rsplit('.').next().unwrap());
                }
            }
        }
    }
    // The 3-D view follows frame `pig`: /tf carries launch_enu -> pig at every
    // /nav/pose epoch, at the pose's position (same numbers, 1e-9 m).
    use pignav::io::{IndexedMessages, Order};
    let read = |t: &str| IndexedMessages::open(processed(), &[t], None, Order::Forward).unwrap();
    let mut n = 0;
    for (tf, pose) in read("/tf").zip(read("/nav/pose")) {
        let tf: foxglove::messages::FrameTransform = tf.unwrap().decode().unwrap();
        let pose: foxglove::messages::PoseInFrame = pose.unwrap().decode().unwrap();
        assert_eq!(
            (tf.parent_frame_id.as_str(), tf.child_frame_id.as_str()),
            ("launch_enu", "pig")
        );
        assert_eq!(pose.frame_id, tf.parent_frame_id);
        let (a, b) = (
            tf.translation.unwrap(),
            pose.pose.unwrap().position.unwrap(),
        );
        assert!((a.x - b.x).abs() < 1e-9 && (a.y - b.y).abs() < 1e-9 && (a.z - b.z).abs() < 1e-9);
        n += 1;
    }
    assert!(n > 2_000, "{n} transforms");
    assert_eq!(read("/tf").count(), read("/nav/pose").count());
}

#[test]
fn a_non_finite_chainage_is_an_error_not_a_hang() {
    // One /nav/smoothed epoch with a NaN distance_m (a damaged or foreign
    // file): export and report stop with exit 1, naming the topic and the
    // epoch's time, and leave no output (the resampler would otherwise never
    // pass that epoch's step).
    use prost::Message as _;
    let tmp = tempfile::tempdir().unwrap();
    let bad = tmp.path().join("bad.nav.mcap");
    let mut n = 0;
    let mut bad_t = 0;
    common::rewrite(processed(), &bad, |mut m| {
        if m.channel.topic == "/nav/smoothed" {
            n += 1;
            if n == 500 {
                let mut s: pignav::msg::NavState = m.decode().unwrap();
                s.distance_m = f64::NAN;
                bad_t = s.timestamp_ns;
                m.data = s.encode_to_vec();
            }
        }
        vec![m]
    });
    assert!(bad_t > 0, "the fixture has 500 smoothed epochs");
    for (cmd, fmt, name) in [
        ("export", Some("csv"), "x.csv"),
        ("export", Some("geojson"), "x.geojson"),
        ("report", None, "x.html"),
    ] {
        let out = tmp.path().join(name);
        let mut args = vec![cmd, bad.to_str().unwrap(), "-o", out.to_str().unwrap()];
        if let Some(f) = fmt {
            args.extend(["--format", f]);
        }
        let o = pignav(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{cmd}: {err}");
        assert!(
            err.contains("/nav/smoothed")
                && err.contains(&bad_t.to_string())
                && err.contains("bad.nav.mcap"),
            "{cmd}: {err}"
        );
        assert!(!out.exists(), "{cmd} left {name}");
    }
    let left: Vec<_> = std::fs::read_dir(tmp.path()).unwrap().collect();
    assert_eq!(left.len(), 1, "only the input remains");
}
