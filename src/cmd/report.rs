//! `pignav report`: one self-contained HTML file about a processed run.
//!
//! One forward pass over the nav topics of the output MCAP
//! (`/nav/smoothed`, `/nav/separation`, `/nav/innovations`, `/nav/crossval`,
//! `/nav/events`), decimated as it streams ([`crate::report::series`]: at most
//! [`crate::report::series::MAX_BINS`] bins per series), so memory does not
//! grow with the length of the run; the bend list by `export`'s two-pass
//! streaming analysis ([`BendScan`] in this pass, its analysis grid spilled
//! to a temporary file beside the output,
//! [`crate::report::centreline::BendFit`] over the spill), so it is
//! `export --format bends`' list, the same numbers; the survey points from
//! `/nav/route` and `/nav/markers` (as `export` reads them), the
//! `pignav.processing` record. Rendering is
//! [`crate::report::html::render`]. The file is written through a temporary
//! file and renamed; an existing output is replaced only with `force`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde_json::Value;

use crate::earth::{Geodetic, enu_from};
use crate::io::{IndexedMessages, Order, ensure_distinct, read_metadata, read_summary};
use crate::msg::{InnovationWindow, MarkerResidual, NavState, Separation};
use crate::report::centreline::{BendConfig, NavSample};
use crate::report::html::{EventRow, MAX_EVENTS, MarkerRow, ReportData, render};
use crate::report::series::{Span, Track};

use super::export::{SpilledBends, read_markers, verdict_of, write_atomic};

#[derive(Clone, Debug)]
pub struct ReportSummary {
    pub output: PathBuf,
    pub bytes: usize,
    pub length_m: f64,
    pub bends: usize,
    pub markers: usize,
    pub events: u64,
}

/// Stretches of the `quality` JSON under `key` (`worst_stretches`,
/// `flagged_stretches`): arrays `[from_m, to_m, peak]` (the form `process`
/// writes) or objects with `from_m`/`to_m`/`peak` (or `start_m`/`end_m`).
fn stretches(quality: &Value, key: &str) -> Vec<(f64, f64, f64)> {
    let num =
        |v: &Value, keys: &[&str]| keys.iter().find_map(|k| v.get(*k).and_then(Value::as_f64));
    quality[key]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|s| match s {
            Value::Array(a) => Some((
                a.first()?.as_f64()?,
                a.get(1)?.as_f64()?,
                a.get(2).and_then(Value::as_f64).unwrap_or(f64::NAN),
            )),
            Value::Object(_) => Some((
                num(s, &["from_m", "start_m"])?,
                num(s, &["to_m", "end_m"])?,
                num(s, &["peak", "peak_normalized", "max_normalized"]).unwrap_or(f64::NAN),
            )),
            _ => None,
        })
        .collect()
}

fn v3(v: &Option<crate::msg::Vector3>) -> Option<[f64; 3]> {
    v.as_ref().map(|v| [v.x, v.y, v.z])
}

/// Reads the processed run `input`, writes the HTML report to `output`.
pub fn report(input: &Path, output: &Path, force: bool) -> Result<ReportSummary> {
    let summary = read_summary(input)?;
    let has = |topic: &str| summary.channels_on(topic).next().is_some();
    let nav_ok = summary.channels_on("/nav/smoothed").any(|c| {
        c.schema
            .as_ref()
            .is_some_and(|s| s.name == "pignav.v1.NavState")
    });
    if !nav_ok {
        bail!(
            "{}: no /nav/smoothed channel (pignav.v1.NavState); report reads the output of `pignav process`",
            input.display()
        );
    }
    ensure_distinct(input, output)?;
    if output.exists() && !force {
        bail!("{} exists; pass --force to replace it", output.display());
    }
    let d_m = crate::pipeline::curvature::run_outer_diameter_m(input)?;
    let processing = read_metadata(input, "pignav.processing")?;
    let quality: Option<Value> = processing
        .as_ref()
        .and_then(|m| m.get("quality"))
        .and_then(|q| serde_json::from_str(q).ok());

    let mut d = ReportData {
        title: input
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default(),
        separation: has("/nav/separation"),
        innovations: has("/nav/innovations"),
        worst_stretches: quality
            .as_ref()
            .map(|q| stretches(q, "worst_stretches"))
            .unwrap_or_default(),
        flagged_stretches: quality
            .as_ref()
            .map(|q| stretches(q, "flagged_stretches"))
            .unwrap_or_default(),
        outer_diameter_m: d_m,
        crossval: has("/nav/crossval").then(Vec::new),
        processing,
        ..Default::default()
    };
    let start_ns = summary.message_start_time_ns;
    let mut origin: Option<Geodetic> = None;
    let mut track: Track<[f64; 2]> = Track::new();
    let bend_cfg = BendConfig {
        outer_diameter_m: d_m,
        ..Default::default()
    };
    let mut bend_list =
        SpilledBends::new(&bend_cfg, output.parent().unwrap_or(Path::new("")), true);
    let (mut t_first, mut t_last) = (None, 0u64);
    let topics = [
        "/nav/smoothed",
        "/nav/separation",
        "/nav/innovations",
        "/nav/crossval",
        "/nav/events",
    ];
    let mut msgs =
        IndexedMessages::open_with_summary(input, &summary, &topics, None, Order::Forward)?;
    while let Some(m) = msgs.next_message()? {
        crate::interrupt::check()?;
        match m.topic() {
            "/nav/smoothed" => {
                let s: NavState = m.decode()?;
                let g = Geodetic::from_deg(s.latitude_deg, s.longitude_deg, s.height_m);
                let o = *origin.get_or_insert(g);
                let en = enu_from(&o, &g);
                let dist = s.distance_m;
                track.push(dist, [en.x, en.y]);
                d.height_m.push(dist, s.height_m);
                if let Some(v) = &s.velocity_enu {
                    d.speed_m_s
                        .push(dist, (v.x * v.x + v.y * v.y + v.z * v.z).sqrt());
                }
                if let Some(p) = &s.position_sigma_enu {
                    d.sigma_h_m.push(dist, p.x.hypot(p.y));
                    d.sigma_v_m.push(dist, p.z);
                }
                if let Some(a) = &s.attitude_sigma_deg {
                    d.sigma_att_deg[0].push(dist, a.x);
                    d.sigma_att_deg[1].push(dist, a.y);
                    d.sigma_att_deg[2].push(dist, a.z);
                }
                bend_list.push(
                    &NavSample::checked(&s).with_context(|| format!("{}", input.display()))?,
                )?;
                t_first.get_or_insert(s.timestamp_ns);
                t_last = s.timestamp_ns;
                d.epochs += 1;
                d.length_m = d.length_m.max(dist);
            }
            "/nav/separation" => {
                let s: Separation = m.decode()?;
                for (env, v) in [
                    (&mut d.sep_pos_m, v3(&s.position_enu_m)),
                    (&mut d.sep_norm, v3(&s.position_normalized)),
                ] {
                    if let Some(v) = v {
                        for i in 0..3 {
                            env[i].push(s.distance_m, v[i]);
                        }
                    }
                }
            }
            "/nav/innovations" => {
                let w: InnovationWindow = m.decode()?;
                d.innovation_ratio
                    .entry((w.measurement.clone(), w.pass.clone()))
                    .or_default()
                    .push(Span {
                        start_m: w.start_distance_m,
                        end_m: w.end_distance_m,
                        value: w.ratio,
                    });
            }
            "/nav/crossval" => {
                let r: MarkerResidual = m.decode()?;
                if let Some(rows) = &mut d.crossval {
                    rows.push(MarkerRow {
                        id: r.marker_id.clone(),
                        kind: r.kind.clone(),
                        verdict: verdict_of(&r),
                        reason: r.reason.clone(),
                        distance_m: (r.pass_time_ns > 0).then_some(r.distance_m),
                        residual_enu_m: v3(&r.residual_enu_m),
                        sigma_enu_m: v3(&r.residual_sigma_enu_m),
                        plan_en_m: None,
                    });
                }
            }
            "/nav/events" => {
                let l: foxglove::messages::Log = m.decode()?;
                d.events_total += 1;
                if d.events.len() < MAX_EVENTS {
                    d.events.push(EventRow {
                        t_s: m.log_time_ns.saturating_sub(start_ns) as f64 * 1e-9,
                        level: l.level,
                        text: l.message,
                    });
                }
            }
            _ => {}
        }
    }
    // The reader's chunk buffers are freed before the survey points' reads
    // open their own readers, which then reuse that memory (alive beside
    // them: 38.8 MB peak RSS at 100 km, against 26.7 MB).
    drop(msgs);
    if d.epochs == 0 {
        bail!("{}: topic /nav/smoothed has no messages", input.display());
    }
    d.duration_s = t_last.saturating_sub(t_first.unwrap_or(0)) as f64 * 1e-9;
    d.plan_en_m = track.points().into_iter().map(|p| p.1).collect();
    d.bends = bend_list.finish()?.1;
    let origin = origin.expect("set with the first epoch");
    let has_dyn = |t: &str| has(t);
    d.markers = read_markers(input, &mut |_| Ok(None), &has_dyn)?
        .into_iter()
        .map(|m| MarkerRow {
            plan_en_m: m.position.map(|p| {
                let e = enu_from(&origin, &Geodetic::from_deg(p[1], p[0], origin.height_m));
                [e.x, e.y]
            }),
            id: m.id,
            kind: m.kind,
            verdict: m.verdict,
            reason: m.reason,
            distance_m: m.distance_m,
            residual_enu_m: m.residual_enu_m,
            sigma_enu_m: m.residual_sigma_enu_m,
        })
        .collect();
    let html = render(&d);
    write_atomic(output, &html)?;
    Ok(ReportSummary {
        output: output.to_path_buf(),
        bytes: html.len(),
        length_m: d.length_m,
        bends: d.bends.len(),
        markers: d.markers.len(),
        events: d.events_total,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn worst_stretches_in_either_form() {
        let q: Value = serde_json::from_str(
            r#"{"worst_stretches":[[100.0,250.5,7.2],{"from_m":1.0,"to_m":2.0,"peak":3.5}]}"#,
        )
        .unwrap();
        assert_eq!(
            stretches(&q, "worst_stretches"),
            vec![(100.0, 250.5, 7.2), (1.0, 2.0, 3.5)]
        );
        assert!(stretches(&Value::Null, "worst_stretches").is_empty());
    }

    /// The report's bends are `centreline::bends` (export's two passes)
    /// exactly, on a simulated 6 km route with HDD and U-crossings; the grid
    /// spill is removed afterwards.
    #[test]
    fn spilled_bends_equal_the_whole_run_analysis() {
        use crate::report::centreline::bends;
        use crate::sim::rng::{Rng, Stream};
        use crate::sim::route::{self, RoutePlan};
        let d_m = 1.42;
        let mut rng = Rng::new(2, Stream::Route);
        let r = route::plan(
            &RoutePlan {
                length_m: 6_000.0,
                diameter_m: d_m,
                launch_straight_m: 55.0,
                hdd_depth_m: 20.0,
            },
            &mut rng,
        );
        // Every 0.3 m (10 Hz at 3 m/s), without attitude noise.
        let samples = crate::report::centreline::tests::sample(
            &r.heading, &r.pitch, r.length_m, 0.3, 0.0, 0.0, 2,
        );
        let cfg = BendConfig {
            outer_diameter_m: d_m,
            ..Default::default()
        };
        let dir = tempfile::tempdir().unwrap();
        let mut b = SpilledBends::new(&cfg, dir.path(), true);
        for s in &samples {
            b.push(s).unwrap();
        }
        let (count, got) = b.finish().unwrap();
        assert_eq!(count, got.len());
        let want = bends(&samples, &cfg);
        assert!(want.len() > 3, "{} bends", want.len());
        assert_eq!(got, want);
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
        // No epoch: no bend, no spill.
        assert!(
            SpilledBends::new(&cfg, dir.path(), true)
                .finish()
                .unwrap()
                .1
                .is_empty()
        );
    }
}
