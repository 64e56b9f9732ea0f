//! `pignav report` through the CLI on a small simulated run processed with
//! `--cross-validate`: the file is self-contained, has every section and
//! plot, lists what the output MCAP holds (survey points, bends as `export`,
//! events), refuses to overwrite, and renders in headless Chromium without a
//! console message (the detection is checked on an injected error first).

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use common::{ok, pignav, small_run};
use pignav::io::{read_metadata, read_summary};
use pignav::report::html::SECTIONS;

/// The small run processed once, with its report.
fn reported() -> &'static (tempfile::TempDir, PathBuf, PathBuf) {
    static OUT: OnceLock<(tempfile::TempDir, PathBuf, PathBuf)> = OnceLock::new();
    OUT.get_or_init(|| {
        let dir = small_run();
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("out.nav.mcap");
        ok(&[
            "process",
            dir.join("run.mcap").to_str().unwrap(),
            "--markers",
            dir.join("markers.csv").to_str().unwrap(),
            "--cross-validate",
            "-q",
            "-o",
            out.to_str().unwrap(),
        ]);
        let html = tmp.path().join("report.html");
        ok(&[
            "report",
            out.to_str().unwrap(),
            "-o",
            html.to_str().unwrap(),
            "-q",
        ]);
        (tmp, out, html)
    })
}

fn text() -> String {
    std::fs::read_to_string(&reported().2).unwrap()
}

/// The values of every `attr="..."` in `html`.
fn attr_values<'a>(html: &'a str, attr: &str) -> Vec<&'a str> {
    let pat = format!(" {attr}=\"");
    html.match_indices(&pat)
        .map(|(i, _)| {
            let v = &html[i + pat.len()..];
            &v[..v.find('"').unwrap()]
        })
        .collect()
}

/// Rows of the table with id `id` (header row excluded).
fn table_rows(html: &str, id: &str) -> Vec<String> {
    let Some(i) = html.find(&format!("<table id=\"{id}\"")) else {
        return vec![];
    };
    let t = &html[i..];
    let t = &t[..t.find("</table>").unwrap()];
    t.split("<tr").skip(2).map(str::to_string).collect()
}

#[test]
fn report_is_self_contained_with_every_section() {
    let html = text();
    assert!(html.starts_with("<!DOCTYPE html>"));
    // Self-contained: every link is to an anchor of the page, nothing is
    // loaded (no src at all, no script, no stylesheet link, no url() but
    // the SVG clip paths' local references).
    assert!(attr_values(&html, "src").is_empty());
    for h in attr_values(&html, "href") {
        assert!(h.starts_with('#'), "external href {h}");
    }
    assert!(!html.contains("<script") && !html.contains("<link") && !html.contains("@import"));
    for u in html.match_indices("url(").map(|(i, _)| &html[i..i + 6]) {
        assert_eq!(u, "url(#p", "only local clip-path references");
    }
    for (id, heading) in SECTIONS {
        assert!(
            html.contains(&format!("<section id=\"{id}\"><h2>{heading}</h2>")),
            "section {id}"
        );
    }
    for plot in [
        "plot-plan",
        "plot-elevation",
        "plot-speed",
        "plot-sigma-position",
        "plot-sigma-attitude",
        "plot-separation-position",
        "plot-separation-normalized",
    ] {
        assert!(html.contains(&format!("<svg id=\"{plot}\"")), "plot {plot}");
    }
    // Units on the axes.
    for label in [
        "chainage (km)",
        "ellipsoidal height (m)",
        "speed (m/s)",
        "position 1-sigma (m)",
        "attitude 1-sigma (deg)",
        "separation (m)",
        "east of the launch point (m)",
    ] {
        assert!(html.contains(label), "axis label {label}");
    }
    // The innovations plot exists exactly when the channel does.
    let summary = read_summary(&reported().1).unwrap();
    if summary.channels_on("/nav/innovations").next().is_some() {
        assert!(html.contains("<svg id=\"plot-innovations\""));
    } else {
        assert!(html.contains("/nav/innovations not recorded"));
    }
}

#[test]
fn report_lists_what_the_output_holds() {
    let (_, out, _) = reported();
    let html = text();
    let summary = read_summary(out).unwrap();
    let count = |t: &str| summary.message_count_by_topic.get(t).copied().unwrap_or(0);
    // One row per survey point (contract: /nav/markers has one message per marker).
    let survey_rows = std::fs::read_to_string(small_run().join("markers.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .filter(|l| !l.trim().is_empty())
        .count();
    assert_eq!(table_rows(&html, "table-markers").len(), survey_rows);
    assert_eq!(
        table_rows(&html, "table-crossval").len() as u64,
        count("/nav/crossval")
    );
    assert!(count("/nav/crossval") > 0);
    assert_eq!(
        table_rows(&html, "table-events").len() as u64,
        count("/nav/events")
    );
    // The bend list is export's (the same two-pass analysis), row for row.
    let tmp = tempfile::tempdir().unwrap();
    let csv = tmp.path().join("bends.csv");
    ok(&[
        "export",
        out.to_str().unwrap(),
        "--format",
        "bends",
        "-o",
        csv.to_str().unwrap(),
        "-q",
    ]);
    let bends: Vec<Vec<String>> = std::fs::read_to_string(&csv)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect();
    let rows = table_rows(&html, "table-bends");
    assert_eq!(rows.len(), bends.len());
    assert!(!bends.is_empty(), "the simulated route has bends");
    // Decimals of each column in the report and in export's CSV (-1: a
    // word, compared exactly; the strain in both as mantissa digits).
    let report_dec = [1, 1, 2, 2, 2, 1, 1, -1, -1, 2, 7, 7];
    let csv_dec = [3, 3, 4, 4, 4, 3, 2, -1, -1, 6, 9, 9];
    for (row, b) in rows.iter().zip(&bends) {
        let cells: Vec<&str> = row
            .split("<td")
            .skip(1)
            .map(|c| {
                let c = &c[c.find('>').unwrap() + 1..];
                &c[..c.find("</td>").unwrap()]
            })
            .collect();
        assert_eq!(cells.len(), report_dec.len(), "{row}");
        // Every column as export's, to the rounding of the two.
        for (i, cell) in cells.iter().enumerate() {
            if report_dec[i] < 0 {
                assert_eq!(*cell, b[i], "column {i}: {row}");
                continue;
            }
            let (h, c): (f64, f64) = (cell.parse().unwrap(), b[i].parse().unwrap());
            let half = |d: i32| 0.5 * 10f64.powi(-d);
            let tol = if i == 9 {
                (half(report_dec[i]) + half(csv_dec[i])) * c.abs() * 1.0001
            } else {
                half(report_dec[i]) + half(csv_dec[i]) + 1e-9
            };
            assert!(
                (h - c).abs() <= tol,
                "column {i}: {cell} vs {}: {row}",
                b[i]
            );
        }
    }
    // The alignment of the processing record is shown key by key.
    let meta = read_metadata(out, "pignav.processing").unwrap().unwrap();
    let alignment: serde_json::Value = serde_json::from_str(&meta["alignment"]).unwrap();
    for key in alignment.as_object().unwrap().keys() {
        assert!(
            html.contains(&format!("<tr><td>{key}")),
            "alignment key {key}"
        );
    }
    // Route length: the last /nav/smoothed chainage, printed to the metre.
    let last = pignav::io::IndexedMessages::open(
        out,
        &["/nav/smoothed"],
        None,
        pignav::io::Order::Reverse,
    )
    .unwrap()
    .next()
    .unwrap()
    .unwrap()
    .decode::<pignav::msg::NavState>()
    .unwrap();
    assert!(
        html.contains(&format!("{:.3} km", last.distance_m / 1000.0)),
        "length {}",
        last.distance_m
    );
}

#[test]
fn report_refuses_to_overwrite_and_rejects_raw_runs() {
    let (tmp, out, html) = reported();
    let before = std::fs::read(html).unwrap();
    let o = pignav(&[
        "report",
        out.to_str().unwrap(),
        "-o",
        html.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--force"));
    assert_eq!(std::fs::read(html).unwrap(), before);
    // A raw run has no solution: exit 1 naming the file and the topic.
    let raw = small_run().join("run.mcap");
    let target = tmp.path().join("raw.html");
    let o = pignav(&[
        "report",
        raw.to_str().unwrap(),
        "-o",
        target.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("run.mcap") && err.contains("/nav/smoothed"),
        "{err}"
    );
    assert!(!target.exists());
    // Never over the input.
    let o = pignav(&[
        "report",
        out.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--force",
    ]);
    assert_eq!(o.status.code(), Some(1));
    // Deterministic: the same input gives the same bytes.
    let again = tmp.path().join("again.html");
    ok(&[
        "report",
        out.to_str().unwrap(),
        "-o",
        again.to_str().unwrap(),
        "-q",
    ]);
    assert_eq!(std::fs::read(&again).unwrap(), before);
}

/// Debian's chromium (`PIGNAV_CHROMIUM` overrides the path).
fn chromium() -> PathBuf {
    std::env::var_os("PIGNAV_CHROMIUM")
        .map_or_else(|| PathBuf::from("/usr/bin/chromium"), PathBuf::from)
}

/// Loads `page` in headless Chromium, writes a screenshot, returns the
/// console lines of its log (Chromium prints each console message, errors
/// and uncaught exceptions included, as `...:CONSOLE...] "text", source: ...`).
fn chromium_console(page: &Path, screenshot: &Path) -> Vec<String> {
    let profile = tempfile::tempdir().unwrap();
    let log = profile.path().join("stderr.log");
    let mut child = Command::new(chromium())
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--enable-logging=stderr",
            "--v=0",
            "--window-size=1050,3000",
        ])
        .arg(format!("--user-data-dir={}", profile.path().display()))
        .arg(format!("--screenshot={}", screenshot.display()))
        .arg(format!("file://{}", page.display()))
        .stdout(std::process::Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .expect("chromium runs");
    // A page this size loads in about a second; two minutes means a hang.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
    let status = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break st;
        }
        if std::time::Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!(
                "chromium did not finish loading {} in 120 s",
                page.display()
            );
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    let stderr = std::fs::read_to_string(&log).unwrap_or_default();
    assert!(status.success(), "chromium failed: {stderr}");
    stderr
        .lines()
        .filter(|l| l.contains(":CONSOLE"))
        .map(str::to_string)
        .collect()
}

#[test]
fn report_renders_in_headless_chromium_without_console_errors() {
    let chromium = chromium();
    if !chromium.exists() {
        if std::env::var_os("PIGNAV_REQUIRE_CHROMIUM").is_some() {
            panic!(
                "{} is missing but PIGNAV_REQUIRE_CHROMIUM is set (apt-get install chromium)",
                chromium.display()
            );
        }
        eprintln!(
            "\n*** SKIPPED: {} not installed; the report was not rendered ***\n",
            chromium.display()
        );
        return;
    }
    let (tmp, _, html) = reported();
    // The detection first: a copy with an injected error must be caught.
    let bad = tmp.path().join("bad.html");
    let injected = text().replace(
        "</body>",
        "<script>console.error('injected error'); noSuchFunction();</script></body>",
    );
    std::fs::write(&bad, injected).unwrap();
    let caught = chromium_console(&bad, &tmp.path().join("bad.png"));
    assert!(
        caught.iter().any(|l| l.contains("injected error"))
            && caught.iter().any(|l| l.contains("noSuchFunction")),
        "the console detection missed an injected error: {caught:?}"
    );
    // The report itself: no console line at all.
    let png = tmp.path().join("report.png");
    let console = chromium_console(html, &png);
    assert!(console.is_empty(), "console messages: {console:?}");
    let shot = std::fs::read(&png).unwrap();
    assert_eq!(&shot[..8], b"\x89PNG\r\n\x1a\n");
    // A blank 1050×3000 page compresses to a few kB; the plots make it far larger.
    assert!(shot.len() > 50_000, "screenshot of {} bytes", shot.len());
    if let Some(dir) = std::env::var_os("PIGNAV_REPORT_SCREENSHOT_DIR") {
        std::fs::copy(&png, Path::new(&dir).join("report.png")).unwrap();
    }
}

/// With `/nav/innovations` in the file (added here to the processed run
/// unless `process` already wrote it), the innovation plot has one series per
/// measurement type and pass, one step per window, and the page renders.
#[test]
fn innovation_windows_are_plotted_per_measurement_type() {
    use pignav::io::{McapWriter, copy_all};
    use pignav::msg::InnovationWindow;
    let (tmp, out, _) = reported();
    let summary = read_summary(out).unwrap();
    let with = tmp.path().join("with-innovations.mcap");
    let mut expected: Vec<(String, usize)> = Vec::new();
    if summary.channels_on("/nav/innovations").next().is_some() {
        std::fs::copy(out, &with).unwrap();
        for m in pignav::io::IndexedMessages::open(
            out,
            &["/nav/innovations"],
            None,
            pignav::io::Order::Forward,
        )
        .unwrap()
        {
            let w: InnovationWindow = m.unwrap().decode().unwrap();
            let name = format!("{} ({})", w.measurement, w.pass);
            match expected.iter_mut().find(|e| e.0 == name) {
                Some(e) => e.1 += 1,
                None => expected.push((name, 1)),
            }
        }
    } else {
        let mut w = McapWriter::create(&with).unwrap();
        copy_all(out, &mut w).unwrap();
        let ch = w.channel::<InnovationWindow>("/nav/innovations").unwrap();
        let t0 = summary.message_start_time_ns;
        for pass in ["forward", "backward"] {
            for meas in ["odometer_velocity", "non_holonomic", "marker"] {
                for k in 0..10u64 {
                    let ratio = if meas == "marker" && k == 5 {
                        25.0
                    } else {
                        0.9 + 0.02 * k as f64
                    };
                    w.write(
                        &ch,
                        t0 + (k + 1) * 30_000_000_000,
                        &InnovationWindow {
                            timestamp_ns: t0 + (k + 1) * 30_000_000_000,
                            pass: pass.into(),
                            measurement: meas.into(),
                            start_distance_m: k as f64 * 100.0,
                            end_distance_m: (k + 1) as f64 * 100.0,
                            count: 300,
                            nis_sum: 300.0 * ratio,
                            expected: 300.0,
                            ratio,
                        },
                    )
                    .unwrap();
                }
                expected.push((format!("{meas} ({pass})"), 10));
            }
        }
        w.finish().unwrap();
    }
    let html_path = tmp.path().join("with-innovations.html");
    ok(&[
        "report",
        with.to_str().unwrap(),
        "-o",
        html_path.to_str().unwrap(),
        "-q",
    ]);
    let html = std::fs::read_to_string(&html_path).unwrap();
    assert!(!html.contains("/nav/innovations not recorded"));
    let i = html
        .find("<svg id=\"plot-innovations\"")
        .expect("the innovation plot");
    let svg = &html[i..i + html[i..].find("</svg>").unwrap()];
    assert!(svg.contains("NIS / expected"));
    // One step path per series, one segment per window; every series in the legend.
    let paths: Vec<&str> = svg
        .match_indices("<path ")
        .map(|(j, _)| &svg[j..j + svg[j..].find("/>").unwrap()])
        .collect();
    assert_eq!(paths.len(), expected.len());
    let mut segments: Vec<usize> = paths.iter().map(|p| p.matches('M').count()).collect();
    let mut want: Vec<usize> = expected.iter().map(|e| e.1).collect();
    segments.sort();
    want.sort();
    assert_eq!(segments, want);
    for (name, _) in &expected {
        assert!(svg.contains(&format!(">{name}</text>")), "legend {name}");
    }
    if chromium().exists() {
        let png = tmp.path().join("innovations.png");
        let console = chromium_console(&html_path, &png);
        assert!(console.is_empty(), "console messages: {console:?}");
        if let Some(dir) = std::env::var_os("PIGNAV_REPORT_SCREENSHOT_DIR") {
            std::fs::copy(&png, Path::new(&dir).join("innovations.png")).unwrap();
            std::fs::copy(&html_path, Path::new(&dir).join("innovations.html")).unwrap();
        }
    }
}
