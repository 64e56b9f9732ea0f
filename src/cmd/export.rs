//! `pignav export`: deliverables for GIS from a processed run (contract §5).
//! Reads `/nav/smoothed` (required), `/nav/markers` and `/nav/route`
//! (optional) of an output MCAP and writes one of:
//! - `csv`: the centreline at a fixed distance step (columns in [`CSV_HEADER`]);
//! - `bends`: the bend list as CSV (columns in [`BENDS_HEADER`]);
//! - `geojson`: a FeatureCollection: the centreline LineString (decimated),
//!   the survey points with their verdicts, the bends;
//! - `kml`: the same for Google Earth (heights written as they are: WGS84
//!   ellipsoidal, while KML's `absolute` means above the geoid; the geoid
//!   undulation is not applied).
//!
//! The output is written to a temporary file beside it and renamed into place;
//! an existing output is replaced only with `force`; the input never.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde_json::{Value, json};

use crate::earth::{Geodetic, enu_from, geodetic_at_enu};
use crate::io::{IndexedMessages, Order, ensure_distinct, read_summary};
use crate::msg::{MarkerResidual, NavState};
use crate::report::centreline::{
    Bend, BendConfig, CentrelinePoint, NavSample, bends, centreline, decimate,
};

/// Output format.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    Csv,
    Bends,
    Geojson,
    Kml,
}

pub use crate::pipeline::curvature::DEFAULT_OUTER_DIAMETER_M;

/// Decimation tolerance of the GeoJSON and KML centreline, m.
pub const LINE_TOLERANCE_M: f64 = 0.1;

pub const CSV_HEADER: &str = "distance_m,timestamp_ns,latitude_deg,longitude_deg,height_m,heading_deg,pitch_deg,roll_deg,sigma_east_m,sigma_north_m,sigma_up_m,curvature_h_per_m,curvature_v_per_m,curvature_per_m,strain_h,strain_v,strain";

pub const BENDS_HEADER: &str = "start_m,end_m,angle_deg,angle_h_deg,angle_v_deg,radius_m,radius_d,direction,kind,max_strain,latitude_deg,longitude_deg,height_m";

#[derive(Clone, Debug)]
pub struct ExportOptions {
    pub format: Format,
    /// Distance step of the centreline listing, m.
    pub step_m: f64,
    /// Pipe outer diameter, m (None: run metadata, else [`DEFAULT_OUTER_DIAMETER_M`]).
    pub outer_diameter_m: Option<f64>,
    pub force: bool,
}

#[derive(Clone, Debug)]
pub struct ExportSummary {
    pub output: PathBuf,
    pub points: usize,
    pub bends: usize,
    pub markers: usize,
    pub outer_diameter_m: f64,
    pub length_m: f64,
}

/// A survey point as the output knows it.
#[derive(Clone, Debug, Default)]
pub(crate) struct Marker {
    pub id: String,
    pub kind: String,
    pub verdict: String,
    pub reason: String,
    pub used: bool,
    pub distance_m: Option<f64>,
    pub residual_enu_m: Option<[f64; 3]>,
    /// 1-sigma of the residual, E/N/U, m.
    pub residual_sigma_enu_m: Option<[f64; 3]>,
    /// lon, lat deg, height m.
    pub position: Option<[f64; 3]>,
}

/// The verdict word of a `/nav/markers` message (as on `/nav/route`).
pub(crate) fn verdict_of(r: &MarkerResidual) -> String {
    // The combined verdict of `process`; outputs written before it existed
    // carry only `used` and `reason`.
    if !r.verdict.is_empty() {
        return r.verdict.clone();
    }
    crate::markers::gate_outcome(r.used, &r.reason)
}

/// The navigated position at `t_ns`, linear in ENU between the two
/// neighbouring epochs (clamped to the run).
fn position_at(samples: &[NavSample], t_ns: u64) -> Option<Geodetic> {
    let geo = |s: &NavSample| Geodetic::from_deg(s.latitude_deg, s.longitude_deg, s.height_m);
    let i = samples.partition_point(|s| s.t_ns < t_ns);
    match (
        i.checked_sub(1).and_then(|j| samples.get(j)),
        samples.get(i),
    ) {
        (Some(a), Some(b)) if b.t_ns > a.t_ns => {
            let w = (t_ns - a.t_ns) as f64 / (b.t_ns - a.t_ns) as f64;
            let (pa, pb) = (geo(a), geo(b));
            Some(geodetic_at_enu(&pa, &(enu_from(&pa, &pb) * w)))
        }
        (_, Some(b)) => Some(geo(b)),
        (Some(a), None) => Some(geo(a)),
        (None, None) => None,
    }
}

/// The survey points of `/nav/route` and `/nav/markers`, in the order first
/// seen; heights of route points from `samples` (may be empty).
pub(crate) fn read_markers(
    input: &Path,
    samples: &[NavSample],
    has: &dyn Fn(&str) -> bool,
) -> Result<Vec<Marker>> {
    let mut out: BTreeMap<String, Marker> = BTreeMap::new();
    let mut order: Vec<String> = Vec::new();
    if has("/nav/route") {
        for m in IndexedMessages::open(input, &["/nav/route"], None, Order::Forward)? {
            let m = m?;
            let g: foxglove::messages::GeoJson = m.decode()?;
            let v: Value = serde_json::from_str(&g.geojson).with_context(|| {
                format!(
                    "{}: topic /nav/route at t={} ns: not valid JSON",
                    input.display(),
                    m.log_time_ns
                )
            })?;
            for f in v["features"].as_array().into_iter().flatten() {
                if f["geometry"]["type"] != "Point" {
                    continue;
                }
                let Some(id) = f["properties"]["name"].as_str() else {
                    continue;
                };
                let c = &f["geometry"]["coordinates"];
                let (Some(lon), Some(lat)) = (c[0].as_f64(), c[1].as_f64()) else {
                    continue;
                };
                let e = out.entry(id.to_string()).or_insert_with(|| {
                    order.push(id.to_string());
                    Marker {
                        id: id.to_string(),
                        ..Default::default()
                    }
                });
                e.kind = f["properties"]["kind"].as_str().unwrap_or("").into();
                e.verdict = f["properties"]["verdict"].as_str().unwrap_or("").into();
                e.position = Some([lon, lat, c[2].as_f64().unwrap_or(f64::NAN)]);
            }
        }
    }
    if has("/nav/markers") {
        for m in IndexedMessages::open(input, &["/nav/markers"], None, Order::Forward)? {
            let r: MarkerResidual = m?.decode()?;
            let e = out.entry(r.marker_id.clone()).or_insert_with(|| {
                order.push(r.marker_id.clone());
                Marker {
                    id: r.marker_id.clone(),
                    ..Default::default()
                }
            });
            e.kind = r.kind.clone();
            e.verdict = verdict_of(&r);
            e.reason = r.reason.clone();
            e.used = r.used;
            if r.pass_time_ns > 0 {
                let res = r.residual_enu_m.unwrap_or_default();
                e.distance_m = Some(r.distance_m);
                e.residual_enu_m = Some([res.x, res.y, res.z]);
                e.residual_sigma_enu_m = r.residual_sigma_enu_m.map(|v| [v.x, v.y, v.z]);
                // The survey point is the navigated position at the pass
                // (interpolated in time as `process` does) plus the residual;
                // its height is missing from /nav/route.
                if let Some(nav) = position_at(samples, r.pass_time_ns) {
                    let p = geodetic_at_enu(&nav, &nalgebra::Vector3::new(res.x, res.y, res.z));
                    let h = p.height_m;
                    match &mut e.position {
                        Some(pos) if pos[2].is_nan() => pos[2] = h,
                        Some(_) => {}
                        None => {
                            e.position = Some([p.lon_rad.to_degrees(), p.lat_rad.to_degrees(), h])
                        }
                    }
                }
            }
        }
    }
    Ok(order.into_iter().filter_map(|id| out.remove(&id)).collect())
}

fn round(x: f64, decimals: i32) -> f64 {
    let f = 10f64.powi(decimals);
    (x * f).round() / f
}

fn csv_text(points: &[CentrelinePoint]) -> String {
    let mut s = String::with_capacity(200 * (points.len() + 1));
    s.push_str(CSV_HEADER);
    s.push('\n');
    for p in points {
        let _ = writeln!(
            s,
            "{:.3},{},{:.9},{:.9},{:.4},{:.5},{:.5},{:.5},{:.4},{:.4},{:.4},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e}",
            p.distance_m,
            p.t_ns,
            p.latitude_deg,
            p.longitude_deg,
            p.height_m,
            p.heading_deg,
            p.pitch_deg,
            p.roll_deg,
            p.sigma_east_m,
            p.sigma_north_m,
            p.sigma_up_m,
            p.curvature_h_per_m,
            p.curvature_v_per_m,
            p.curvature_per_m,
            p.strain_h,
            p.strain_v,
            p.strain
        );
    }
    s
}

fn bends_text(b: &[Bend]) -> String {
    let mut s = String::from(BENDS_HEADER);
    s.push('\n');
    for x in b {
        let _ = writeln!(
            s,
            "{:.3},{:.3},{:.4},{:.4},{:.4},{:.3},{:.2},{},{},{:.6e},{:.9},{:.9},{:.4}",
            x.start_m,
            x.end_m,
            x.angle_deg,
            x.angle_h_deg,
            x.angle_v_deg,
            x.radius_m,
            x.radius_d,
            x.direction.as_str(),
            x.kind.as_str(),
            x.max_strain,
            x.latitude_deg,
            x.longitude_deg,
            x.height_m
        );
    }
    s
}

fn coord(p: &CentrelinePoint) -> [f64; 3] {
    [
        round(p.longitude_deg, 9),
        round(p.latitude_deg, 9),
        round(p.height_m, 3),
    ]
}

/// The centreline points spanning a bend (at least two).
fn bend_points<'a>(line: &'a [CentrelinePoint], b: &Bend) -> &'a [CentrelinePoint] {
    let i0 = line
        .partition_point(|p| p.distance_m < b.start_m)
        .saturating_sub(1);
    let i1 = (line.partition_point(|p| p.distance_m <= b.end_m) + 1).min(line.len());
    &line[i0.min(i1.saturating_sub(2))..i1]
}

fn bend_properties(b: &Bend) -> Value {
    json!({
        "feature": "bend",
        "kind": b.kind.as_str(),
        "direction": b.direction.as_str(),
        "start_m": round(b.start_m, 3),
        "end_m": round(b.end_m, 3),
        "angle_deg": round(b.angle_deg, 4),
        "angle_h_deg": round(b.angle_h_deg, 4),
        "angle_v_deg": round(b.angle_v_deg, 4),
        "radius_m": round(b.radius_m, 3),
        "radius_d": round(b.radius_d, 2),
        "max_strain": b.max_strain,
    })
}

fn geojson_text(
    line: &[CentrelinePoint],
    keep: &[usize],
    markers: &[Marker],
    bend_list: &[Bend],
    d_m: f64,
) -> Result<String> {
    let mut features = vec![json!({
        "type": "Feature",
        "properties": {
            "feature": "centreline",
            "start_m": line.first().map_or(0.0, |p| round(p.distance_m, 3)),
            "end_m": line.last().map_or(0.0, |p| round(p.distance_m, 3)),
            "tolerance_m": LINE_TOLERANCE_M,
            "outer_diameter_m": d_m,
            "height": "WGS84 ellipsoidal, m",
        },
        "geometry": {
            "type": "LineString",
            "coordinates": keep.iter().map(|&i| coord(&line[i])).collect::<Vec<_>>(),
        },
    })];
    for m in markers {
        let Some(pos) = m.position else { continue };
        let mut c = vec![round(pos[0], 9), round(pos[1], 9)];
        if pos[2].is_finite() {
            c.push(round(pos[2], 3));
        }
        features.push(json!({
            "type": "Feature",
            "properties": {
                "feature": "marker",
                "id": m.id,
                "name": m.id,
                "kind": m.kind,
                "verdict": m.verdict,
                "used": m.used,
                "reason": m.reason,
                "distance_m": m.distance_m.map(|d| round(d, 3)),
                "residual_e_m": m.residual_enu_m.map(|r| round(r[0], 4)),
                "residual_n_m": m.residual_enu_m.map(|r| round(r[1], 4)),
                "residual_u_m": m.residual_enu_m.map(|r| round(r[2], 4)),
            },
            "geometry": {"type": "Point", "coordinates": c},
        }));
    }
    for b in bend_list {
        features.push(json!({
            "type": "Feature",
            "properties": bend_properties(b),
            "geometry": {
                "type": "LineString",
                "coordinates": bend_points(line, b).iter().map(coord).collect::<Vec<_>>(),
            },
        }));
    }
    let mut s = serde_json::to_string(&json!({
        "type": "FeatureCollection",
        "features": features,
    }))?;
    s.push('\n');
    Ok(s)
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
        .replace('\'', "&apos;")
}

fn kml_coords(points: impl Iterator<Item = [f64; 3]>) -> String {
    points
        .map(|c| format!("{:.9},{:.9},{:.3}", c[0], c[1], c[2]))
        .collect::<Vec<_>>()
        .join(" ")
}

fn kml_text(
    name: &str,
    line: &[CentrelinePoint],
    keep: &[usize],
    markers: &[Marker],
    bend_list: &[Bend],
) -> String {
    let mut s = String::new();
    s.push_str("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
    s.push_str("<kml xmlns=\"http://www.opengis.net/kml/2.2\">\n<Document>\n");
    let _ = writeln!(s, "<name>{}</name>", xml_escape(name));
    for (id, colour) in [
        ("line", "ff0000ff"),
        ("used", "ff00c000"),
        ("suspicious", "ff0080ff"),
        ("rejected", "ff0000ff"),
        ("other", "ff00ffff"),
        ("bend", "ffff00ff"),
    ] {
        let _ = writeln!(
            s,
            "<Style id=\"{id}\"><LineStyle><color>{colour}</color><width>3</width></LineStyle><IconStyle><color>{colour}</color></IconStyle></Style>"
        );
    }
    s.push_str("<Folder><name>Centreline</name>\n<Placemark><name>centreline</name><styleUrl>#line</styleUrl><LineString><altitudeMode>absolute</altitudeMode><coordinates>");
    s.push_str(&kml_coords(keep.iter().map(|&i| coord(&line[i]))));
    s.push_str("</coordinates></LineString></Placemark>\n</Folder>\n");
    s.push_str("<Folder><name>Markers</name>\n");
    for m in markers {
        let Some(pos) = m.position else { continue };
        let style = match m.verdict.as_str() {
            "consistent" | "used" => "used",
            "suspicious" => "suspicious",
            "rejected" => "rejected",
            _ => "other",
        };
        let mut desc = format!("kind {}; verdict {}", m.kind, m.verdict);
        if !m.reason.is_empty() {
            let _ = write!(desc, " ({})", m.reason);
        }
        if let (Some(d), Some(r)) = (m.distance_m, m.residual_enu_m) {
            let _ = write!(
                desc,
                "; chainage {d:.3} m; residual E {:.3} N {:.3} U {:.3} m",
                r[0], r[1], r[2]
            );
        }
        let (alt_mode, h) = if pos[2].is_finite() {
            ("absolute", pos[2])
        } else {
            ("clampToGround", 0.0)
        };
        let _ = writeln!(
            s,
            "<Placemark><name>{}</name><description>{}</description><styleUrl>#{style}</styleUrl><Point><altitudeMode>{alt_mode}</altitudeMode><coordinates>{:.9},{:.9},{:.3}</coordinates></Point></Placemark>",
            xml_escape(&m.id),
            xml_escape(&desc),
            pos[0],
            pos[1],
            h
        );
    }
    s.push_str("</Folder>\n<Folder><name>Bends</name>\n");
    for b in bend_list {
        let _ = writeln!(
            s,
            "<Placemark><name>{} {} {:.1} deg</name><description>{}</description><styleUrl>#bend</styleUrl><LineString><altitudeMode>absolute</altitudeMode><coordinates>{}</coordinates></LineString></Placemark>",
            b.kind.as_str(),
            b.direction.as_str(),
            b.angle_deg,
            xml_escape(&format!(
                "chainage {:.3}-{:.3} m; angle {:.3} deg (horizontal {:.3}, vertical {:.3}); radius {:.2} m = {:.1} D; max strain {:.3e}",
                b.start_m,
                b.end_m,
                b.angle_deg,
                b.angle_h_deg,
                b.angle_v_deg,
                b.radius_m,
                b.radius_d,
                b.max_strain
            )),
            kml_coords(bend_points(line, b).iter().map(coord))
        );
    }
    s.push_str("</Folder>\n</Document>\n</kml>\n");
    s
}

/// Writes `text` to `output` through a temporary file in the same directory.
pub(crate) fn write_atomic(output: &Path, text: &str) -> Result<()> {
    let name = output
        .file_name()
        .with_context(|| format!("{}: not a file path", output.display()))?;
    let tmp = output.with_file_name(format!(
        ".{}.tmp-{}",
        name.to_string_lossy(),
        std::process::id()
    ));
    let res = (|| -> Result<()> {
        let mut f = std::fs::File::create(&tmp)
            .with_context(|| format!("{}: cannot create {}", output.display(), tmp.display()))?;
        f.write_all(text.as_bytes())
            .and_then(|_| f.sync_all())
            .with_context(|| format!("{}: cannot write", tmp.display()))?;
        std::fs::rename(&tmp, output)
            .with_context(|| format!("{}: cannot rename into place", output.display()))
    })();
    if res.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    res
}

/// Reads `/nav/smoothed` of `input` (and the markers), writes `output`.
pub fn export(input: &Path, output: &Path, opts: &ExportOptions) -> Result<ExportSummary> {
    if !(opts.step_m.is_finite() && opts.step_m > 0.0) {
        bail!(
            "--step-m must be a positive number of metres (got {})",
            opts.step_m
        );
    }
    if let Some(d) = opts.outer_diameter_m
        && !(d.is_finite() && d > 0.0)
    {
        bail!("--outer-diameter-m must be a positive number of metres (got {d})");
    }
    let summary = read_summary(input)?;
    let has = |topic: &str| summary.channels.values().any(|c| c.topic == topic);
    let nav_ok = summary.channels.values().any(|c| {
        c.topic == "/nav/smoothed"
            && c.schema
                .as_ref()
                .is_some_and(|s| s.name == "pignav.v1.NavState")
    });
    if !nav_ok {
        bail!(
            "{}: no /nav/smoothed channel (pignav.v1.NavState); export reads the output of `pignav process`",
            input.display()
        );
    }
    ensure_distinct(input, output)?;
    if output.exists() && !opts.force {
        bail!("{} exists; pass --force to replace it", output.display());
    }
    let d_m = match opts.outer_diameter_m {
        Some(d) => d,
        None => crate::pipeline::curvature::run_outer_diameter_m(input)?,
    };
    let mut samples = Vec::new();
    for m in IndexedMessages::open(input, &["/nav/smoothed"], None, Order::Forward)? {
        let s: NavState = m?.decode()?;
        samples.push(NavSample::from(&s));
    }
    if samples.is_empty() {
        bail!("{}: topic /nav/smoothed has no messages", input.display());
    }
    let cfg = BendConfig {
        outer_diameter_m: d_m,
        ..Default::default()
    };
    let line = centreline(&samples, opts.step_m, &cfg);
    let bend_list = bends(&samples, &cfg);
    let markers = match opts.format {
        Format::Geojson | Format::Kml => read_markers(input, &samples, &has)?,
        _ => vec![],
    };
    let keep = || decimate(&line, LINE_TOLERANCE_M);
    let text = match opts.format {
        Format::Csv => csv_text(&line),
        Format::Bends => bends_text(&bend_list),
        Format::Geojson => geojson_text(&line, &keep(), &markers, &bend_list, d_m)?,
        Format::Kml => kml_text(
            &input
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
            &line,
            &keep(),
            &markers,
            &bend_list,
        ),
    };
    write_atomic(output, &text)?;
    Ok(ExportSummary {
        output: output.to_path_buf(),
        points: line.len(),
        bends: bend_list.len(),
        markers: markers.len(),
        outer_diameter_m: d_m,
        length_m: line.last().map_or(0.0, |p| p.distance_m),
    })
}
