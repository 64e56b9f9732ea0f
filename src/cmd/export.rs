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
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde_json::{Value, json};

use crate::earth::{Geodetic, enu_from, geodetic_at_enu};
use crate::io::spill::{Spill, SpillReader, SpillWriter};
use crate::io::{IndexedMessages, Order, ensure_distinct, read_summary};
use crate::msg::{MarkerResidual, NavState};
use crate::report::centreline::{
    Bend, BendConfig, BendScan, CentrelinePoint, CentrelineStream, DecimationFrame, FitPoint,
    NavSample, farthest_from_chord,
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

/// Width of a spilled `/nav/smoothed` epoch: timestamp (ns, as the bits of
/// the f64), latitude, longitude deg, height m.
const EPOCH_W: usize = 4;

fn epoch_record(s: &NavSample) -> [f64; EPOCH_W] {
    [
        f64::from_bits(s.t_ns),
        s.latitude_deg,
        s.longitude_deg,
        s.height_m,
    ]
}

/// The navigated position at `t_ns` from the spilled epochs (time order),
/// linear in ENU between the two neighbouring epochs (clamped to the run).
fn position_at(r: &mut SpillReader<EPOCH_W>, n: u64, t_ns: u64) -> Result<Option<Geodetic>> {
    let t = |x: &[f64; EPOCH_W]| x[0].to_bits();
    let geo = |x: &[f64; EPOCH_W]| Geodetic::from_deg(x[1], x[2], x[3]);
    // The first epoch at or after t_ns.
    let lo = r.partition_point(|x| t(x) < t_ns)?;
    let a = if lo > 0 { Some(r.get(lo - 1)?) } else { None };
    let b = if lo < n { Some(r.get(lo)?) } else { None };
    Ok(match (a, b) {
        (Some(a), Some(b)) if t(&b) > t(&a) => {
            let w = (t_ns - t(&a)) as f64 / (t(&b) - t(&a)) as f64;
            let (pa, pb) = (geo(&a), geo(&b));
            Some(geodetic_at_enu(&pa, &(enu_from(&pa, &pb) * w)))
        }
        (_, Some(b)) => Some(geo(&b)),
        (Some(a), None) => Some(geo(&a)),
        (None, None) => None,
    })
}

/// The survey points of `/nav/route` and `/nav/markers`, in the order first
/// seen; heights of route points from `nav_at`, the navigated position at a
/// pass time (None: unknown).
pub(crate) fn read_markers(
    input: &Path,
    nav_at: &mut dyn FnMut(u64) -> Result<Option<Geodetic>>,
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
                if let Some(nav) = nav_at(r.pass_time_ns)? {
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

fn write_csv_point(w: &mut impl Write, p: &CentrelinePoint) -> std::io::Result<()> {
    writeln!(
        w,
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
    )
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

/// Width of a [`LineSpill`] record: the decimation frame x, y, z (m), the
/// output coordinate (lon, lat deg, height m, rounded), the chainage (m).
const LINE_W: usize = 7;

/// The centreline spilled to a temporary file for the GeoJSON and KML line
/// and bends: what [`decimate`](crate::report::centreline::decimate) and the
/// bend geometry need of each point, computed as they compute it.
struct LineSpill {
    w: SpillWriter<LINE_W>,
    /// Set at the first point.
    frame: Option<DecimationFrame>,
}

impl LineSpill {
    fn create(dir: &Path) -> Result<Self> {
        Ok(Self {
            w: SpillWriter::create(dir, "export")?,
            frame: None,
        })
    }

    fn push(&mut self, p: &CentrelinePoint) -> Result<()> {
        let x = self
            .frame
            .get_or_insert_with(|| DecimationFrame::at(p))
            .xyz(p);
        let c = coord(p);
        self.w
            .push(&[x.x, x.y, x.z, c[0], c[1], c[2], p.distance_m])
    }
}

fn rec_xyz(r: &[f64; LINE_W]) -> nalgebra::Vector3<f64> {
    nalgebra::Vector3::new(r[0], r[1], r[2])
}

fn rec_coord(r: &[f64; LINE_W]) -> [f64; 3] {
    [r[3], r[4], r[5]]
}

/// The coordinates of the points Douglas-Peucker decimation keeps, in order:
/// the same points as [`decimate`](crate::report::centreline::decimate) keeps
/// (each chord split at its farthest point, the first farthest on ties),
/// depth first over the spill, holding only the stack of chords.
fn decimated(
    line: &Spill<LINE_W>,
    tol_m: f64,
    mut emit: impl FnMut([f64; 3]) -> Result<()>,
) -> Result<()> {
    let n = line.len();
    let mut r = line.reader(false)?;
    if n <= 2 {
        for i in 0..n {
            emit(rec_coord(&r.get(i)?))?;
        }
        return Ok(());
    }
    enum Job {
        Chord(u64, u64),
        Emit(u64),
    }
    emit(rec_coord(&r.get(0)?))?;
    let mut stack = vec![Job::Chord(0, n - 1)];
    while let Some(job) = stack.pop() {
        match job {
            Job::Emit(i) => emit(rec_coord(&r.get(i)?))?,
            Job::Chord(a, b) => {
                if b <= a + 1 {
                    continue;
                }
                crate::interrupt::check()?;
                let (worst, at) = farthest_from_chord(a, b, |i| anyhow::Ok(rec_xyz(&r.get(i)?)))?;
                if worst > tol_m {
                    stack.push(Job::Chord(at, b));
                    stack.push(Job::Emit(at));
                    stack.push(Job::Chord(a, at));
                }
            }
        }
    }
    emit(rec_coord(&r.get(n - 1)?))
}

/// The coordinates of the centreline points spanning a bend (at least two).
fn bend_coords(line: &Spill<LINE_W>, b: &Bend) -> Result<Vec<[f64; 3]>> {
    let n = line.len();
    let mut r = line.reader(false)?;
    let i0 = r.partition_point(|x| x[6] < b.start_m)?.saturating_sub(1);
    let i1 = (r.partition_point(|x| x[6] <= b.end_m)? + 1).min(n);
    (i0.min(i1.saturating_sub(2))..i1)
        .map(|i| Ok(rec_coord(&r.get(i)?)))
        .collect()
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

/// The chainage of the first and last centreline points, m.
fn line_ends(line: &Spill<LINE_W>) -> Result<(f64, f64)> {
    let mut r = line.reader(false)?;
    let n = line.len();
    Ok((r.get(0)?[6], r.get(n - 1)?[6]))
}

/// The GeoJSON FeatureCollection, written as it is made (compact, keys in
/// serde_json's sorted order, as one `serde_json::to_string` of the whole).
fn write_geojson(
    w: &mut impl Write,
    line: &Spill<LINE_W>,
    markers: &[Marker],
    bend_list: &[Bend],
    d_m: f64,
) -> Result<()> {
    let (start_m, end_m) = line_ends(line)?;
    let properties = json!({
        "feature": "centreline",
        "start_m": round(start_m, 3),
        "end_m": round(end_m, 3),
        "tolerance_m": LINE_TOLERANCE_M,
        "outer_diameter_m": d_m,
        "height": "WGS84 ellipsoidal, m",
    });
    w.write_all(b"{\"features\":[{\"geometry\":{\"coordinates\":[")?;
    let mut first = true;
    decimated(line, LINE_TOLERANCE_M, |c| {
        if !first {
            w.write_all(b",")?;
        }
        first = false;
        serde_json::to_writer(&mut *w, &json!(c))?;
        Ok(())
    })?;
    w.write_all(b"],\"type\":\"LineString\"},\"properties\":")?;
    serde_json::to_writer(&mut *w, &properties)?;
    w.write_all(b",\"type\":\"Feature\"}")?;
    for m in markers {
        let Some(pos) = m.position else { continue };
        let mut c = vec![round(pos[0], 9), round(pos[1], 9)];
        if pos[2].is_finite() {
            c.push(round(pos[2], 3));
        }
        w.write_all(b",")?;
        serde_json::to_writer(
            &mut *w,
            &json!({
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
            }),
        )?;
    }
    for b in bend_list {
        w.write_all(b",")?;
        serde_json::to_writer(
            &mut *w,
            &json!({
                "type": "Feature",
                "properties": bend_properties(b),
                "geometry": {
                    "type": "LineString",
                    "coordinates": bend_coords(line, b)?,
                },
            }),
        )?;
    }
    w.write_all(b"],\"type\":\"FeatureCollection\"}\n")?;
    Ok(())
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
        .replace('\'', "&apos;")
}

fn kml_coord(c: [f64; 3]) -> String {
    format!("{:.9},{:.9},{:.3}", c[0], c[1], c[2])
}

fn write_kml(
    w: &mut impl Write,
    name: &str,
    line: &Spill<LINE_W>,
    markers: &[Marker],
    bend_list: &[Bend],
) -> Result<()> {
    w.write_all(b"<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n")?;
    w.write_all(b"<kml xmlns=\"http://www.opengis.net/kml/2.2\">\n<Document>\n")?;
    writeln!(w, "<name>{}</name>", xml_escape(name))?;
    for (id, colour) in [
        ("line", "ff0000ff"),
        ("used", "ff00c000"),
        ("suspicious", "ff0080ff"),
        ("rejected", "ff0000ff"),
        ("other", "ff00ffff"),
        ("bend", "ffff00ff"),
    ] {
        writeln!(
            w,
            "<Style id=\"{id}\"><LineStyle><color>{colour}</color><width>3</width></LineStyle><IconStyle><color>{colour}</color></IconStyle></Style>"
        )?;
    }
    w.write_all(b"<Folder><name>Centreline</name>\n<Placemark><name>centreline</name><styleUrl>#line</styleUrl><LineString><altitudeMode>absolute</altitudeMode><coordinates>")?;
    let mut first = true;
    decimated(line, LINE_TOLERANCE_M, |c| {
        if !first {
            w.write_all(b" ")?;
        }
        first = false;
        w.write_all(kml_coord(c).as_bytes())?;
        Ok(())
    })?;
    w.write_all(b"</coordinates></LineString></Placemark>\n</Folder>\n")?;
    w.write_all(b"<Folder><name>Markers</name>\n")?;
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
        writeln!(
            w,
            "<Placemark><name>{}</name><description>{}</description><styleUrl>#{style}</styleUrl><Point><altitudeMode>{alt_mode}</altitudeMode><coordinates>{:.9},{:.9},{:.3}</coordinates></Point></Placemark>",
            xml_escape(&m.id),
            xml_escape(&desc),
            pos[0],
            pos[1],
            h
        )?;
    }
    w.write_all(b"</Folder>\n<Folder><name>Bends</name>\n")?;
    for b in bend_list {
        let coords: Vec<String> = bend_coords(line, b)?.into_iter().map(kml_coord).collect();
        writeln!(
            w,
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
            coords.join(" ")
        )?;
    }
    w.write_all(b"</Folder>\n</Document>\n</kml>\n")?;
    Ok(())
}

/// A file written through a temporary file in the same directory and
/// renamed into place by [`AtomicFile::commit`]; the temporary file is
/// removed if it is dropped before (an error, an interrupt).
pub(crate) struct AtomicFile {
    output: PathBuf,
    tmp: PathBuf,
    w: Option<BufWriter<File>>,
}

impl AtomicFile {
    pub(crate) fn create(output: &Path) -> Result<Self> {
        let name = output
            .file_name()
            .with_context(|| format!("{}: not a file path", output.display()))?;
        let tmp = output.with_file_name(format!(
            ".{}.tmp-{}",
            name.to_string_lossy(),
            std::process::id()
        ));
        let f = File::create(&tmp)
            .with_context(|| format!("{}: cannot create {}", output.display(), tmp.display()))?;
        Ok(Self {
            output: output.to_path_buf(),
            tmp,
            w: Some(BufWriter::with_capacity(1 << 16, f)),
        })
    }

    /// Runs `f` on the writer; an error is reported against the temporary file.
    pub(crate) fn write_with<T>(
        &mut self,
        f: impl FnOnce(&mut BufWriter<File>) -> Result<T>,
    ) -> Result<T> {
        let w = self.w.as_mut().context("output already committed")?;
        f(w).with_context(|| format!("{}: cannot write", self.tmp.display()))
    }

    /// Flushes, syncs and renames the file into place.
    pub(crate) fn commit(mut self) -> Result<()> {
        let w = self.w.take().context("output already committed")?;
        let f = w
            .into_inner()
            .map_err(|e| e.into_error())
            .with_context(|| format!("{}: cannot write", self.tmp.display()))?;
        f.sync_all()
            .with_context(|| format!("{}: cannot write", self.tmp.display()))?;
        drop(f);
        std::fs::rename(&self.tmp, &self.output)
            .with_context(|| format!("{}: cannot rename into place", self.output.display()))?;
        self.tmp = PathBuf::new();
        Ok(())
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if !self.tmp.as_os_str().is_empty() {
            self.w = None;
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// Writes `text` to `output` through a temporary file in the same directory.
pub(crate) fn write_atomic(output: &Path, text: &str) -> Result<()> {
    let mut f = AtomicFile::create(output)?;
    f.write_with(|w| Ok(w.write_all(text.as_bytes())?))?;
    f.commit()
}

/// The bend list as `export --format bends` computes it: pass 1
/// ([`BendScan`]) over the epochs, the analysis grid spilled to a temporary
/// file in `dir` (created with the first grid point; removed on drop), pass 2
/// ([`crate::report::centreline::BendFit`]) over the spill. Holds the regions
/// and one bend's fit window, not the run. Without `fit` only the bends are
/// counted (nothing spilled). Shared by `export` and `report`.
pub(crate) struct SpilledBends<'a> {
    dir: &'a Path,
    fit: bool,
    scan: BendScan,
    points: Vec<FitPoint>,
    grid: Option<SpillWriter<{ FitPoint::WIDTH }>>,
}

/// Moves the pending grid `points` to the spill (created in `dir` with the
/// first); without `fit` they are dropped.
fn spill_grid(
    dir: &Path,
    fit: bool,
    grid: &mut Option<SpillWriter<{ FitPoint::WIDTH }>>,
    points: &mut Vec<FitPoint>,
) -> Result<()> {
    if !fit {
        points.clear();
        return Ok(());
    }
    if points.is_empty() {
        return Ok(());
    }
    let g = match grid {
        Some(g) => g,
        None => grid.insert(SpillWriter::create(dir, "bend-grid")?),
    };
    for p in points.drain(..) {
        g.push(&p.to_array())?;
    }
    Ok(())
}

impl<'a> SpilledBends<'a> {
    pub(crate) fn new(cfg: &BendConfig, dir: &'a Path, fit: bool) -> Self {
        Self {
            dir,
            fit,
            scan: BendScan::new(cfg),
            points: Vec::new(),
            grid: None,
        }
    }

    /// Feeds one epoch (time order).
    pub(crate) fn push(&mut self, s: &NavSample) -> Result<()> {
        self.scan.push(s, &mut self.points);
        spill_grid(self.dir, self.fit, &mut self.grid, &mut self.points)
    }

    /// The number of bends of the run and, with `fit`, the bends in chainage order.
    pub(crate) fn finish(self) -> Result<(usize, Vec<Bend>)> {
        let Self {
            dir,
            fit,
            scan,
            mut points,
            mut grid,
        } = self;
        let regions = scan.finish(&mut points);
        spill_grid(dir, fit, &mut grid, &mut points)?;
        let count = regions.count();
        let Some(g) = grid else {
            return Ok((count, vec![]));
        };
        let g = g.finish()?;
        if count == 0 {
            return Ok((count, vec![]));
        }
        let mut fitter = regions.fitter();
        let mut r = g.reader(false)?;
        while !fitter.done()
            && let Some(rec) = r.next_record()?
        {
            crate::interrupt::check()?;
            fitter.push(&FitPoint::from_array(&rec));
        }
        Ok((count, fitter.finish()))
    }
}

/// Reads `/nav/smoothed` of `input` (and the markers), writes `output`.
/// Streams, in one pass over `/nav/smoothed`: the centreline (written as it
/// comes for `csv`; for `geojson` and `kml` spilled beside the output, with
/// the epochs for the markers' positions), the bend regions and the bend
/// analysis grid (spilled; its second pass fits the bends). Memory does not
/// grow with the run. One read of the MCAP only: a second one would let the
/// allocator (glibc's adaptive mmap threshold) keep its chunk buffers resident.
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
    let cfg = BendConfig {
        outer_diameter_m: d_m,
        ..Default::default()
    };
    let gis = matches!(opts.format, Format::Geojson | Format::Kml);
    let fit_bends = opts.format != Format::Csv;
    let dir = output.parent().unwrap_or(Path::new(""));
    // The output and the spills are created with the first epoch, so a run
    // without any fails before one exists.
    struct Files {
        out: AtomicFile,
        line: Option<LineSpill>,
        epochs: Option<SpillWriter<EPOCH_W>>,
    }
    let mut files: Option<Files> = None;
    let mut stream = CentrelineStream::new(opts.step_m, &cfg);
    let mut bends = SpilledBends::new(&cfg, dir, fit_bends);
    let (mut points, mut length_m) = (0usize, 0.0);
    let mut take = |f: &mut Files, pts: Vec<CentrelinePoint>| {
        for p in &pts {
            if opts.format == Format::Csv {
                f.out.write_with(|w| Ok(write_csv_point(w, p)?))?;
            }
            if let Some(l) = f.line.as_mut() {
                l.push(p)?;
            }
            points += 1;
            length_m = p.distance_m;
        }
        anyhow::Ok(())
    };
    for m in IndexedMessages::open(input, &["/nav/smoothed"], None, Order::Forward)? {
        let s = NavSample::checked(&m?.decode::<NavState>()?)
            .with_context(|| format!("{}", input.display()))?;
        let f = match &mut files {
            Some(f) => f,
            None => {
                let mut out = AtomicFile::create(output)?;
                if opts.format == Format::Csv {
                    out.write_with(|w| Ok(writeln!(w, "{CSV_HEADER}")?))?;
                }
                files.insert(Files {
                    out,
                    line: gis.then(|| LineSpill::create(dir)).transpose()?,
                    epochs: gis
                        .then(|| SpillWriter::create(dir, "export-epochs"))
                        .transpose()?,
                })
            }
        };
        if let Some(e) = f.epochs.as_mut() {
            e.push(&epoch_record(&s))?;
        }
        bends.push(&s)?;
        take(f, stream.push(&s))?;
    }
    let Some(mut f) = files else {
        bail!("{}: topic /nav/smoothed has no messages", input.display());
    };
    take(&mut f, stream.finish())?;
    let (n_bends, bend_list) = bends.finish()?;
    let markers = match f.epochs.take() {
        Some(e) => {
            let e = e.finish()?;
            let mut r = e.reader(false)?;
            let n = e.len();
            read_markers(input, &mut |t| position_at(&mut r, n, t), &has)?
        }
        None => vec![],
    };
    let line = f.line.take().map(|s| s.w.finish()).transpose()?;
    let mut out = f.out;
    match (opts.format, &line) {
        (Format::Csv, _) => {}
        (Format::Bends, _) => {
            out.write_with(|w| Ok(w.write_all(bends_text(&bend_list).as_bytes())?))?
        }
        (Format::Geojson, Some(line)) => {
            out.write_with(|w| write_geojson(w, line, &markers, &bend_list, d_m))?
        }
        (Format::Kml, Some(line)) => {
            let name = input
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            out.write_with(|w| write_kml(w, &name, line, &markers, &bend_list))?
        }
        (_, None) => bail!("{}: no centreline point", input.display()),
    }
    out.commit()?;
    Ok(ExportSummary {
        output: output.to_path_buf(),
        points,
        bends: n_bends,
        markers: markers.len(),
        outer_diameter_m: d_m,
        length_m,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::centreline::decimate;

    /// The depth-first decimation over the spill keeps the same points as
    /// the in-memory Douglas-Peucker, in order, on a wiggly 3-D line (and on
    /// the degenerate one- and two-point lines).
    #[test]
    fn spilled_decimation_keeps_what_decimate_keeps() {
        let dir = tempfile::tempdir().unwrap();
        for n in [1usize, 2, 3, 20_000] {
            let line: Vec<CentrelinePoint> = (0..n)
                .map(|k| {
                    let s = k as f64 * 0.5;
                    CentrelinePoint {
                        distance_m: s,
                        latitude_deg: 52.0 + s * 8e-6 + 2e-5 * (s / 90.0).sin(),
                        longitude_deg: 48.0 + s * 3e-6 + 1e-5 * (s / 37.0).cos(),
                        height_m: 100.0 + 3.0 * (s / 250.0).sin() + 0.05 * (s / 3.0).sin(),
                        ..Default::default()
                    }
                })
                .collect();
            let want: Vec<[f64; 3]> = decimate(&line, LINE_TOLERANCE_M)
                .into_iter()
                .map(|i| coord(&line[i]))
                .collect();
            let mut sp = LineSpill::create(dir.path()).unwrap();
            for p in &line {
                sp.push(p).unwrap();
            }
            let spill = sp.w.finish().unwrap();
            let mut got = Vec::new();
            decimated(&spill, LINE_TOLERANCE_M, |c| {
                got.push(c);
                Ok(())
            })
            .unwrap();
            assert_eq!(got, want, "{n} points");
            assert!(
                n < 100 || (got.len() > 50 && got.len() < n / 4),
                "{}",
                got.len()
            );
        }
    }
}
