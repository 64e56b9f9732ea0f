//! The HTML report of a processed run (`pignav report`): one self-contained
//! file, plots as inline SVG drawn here, no script and no external resource.
//! Pure: takes the decimated series and tables ([`ReportData`]), returns the
//! text. Every plot axis carries its quantity and unit.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use serde_json::Value;

use crate::report::centreline::Bend;
use crate::report::series::{Envelope, Span, Spans};

/// A survey point as the report lists it (from `/nav/markers` and `/nav/route`).
#[derive(Clone, Debug, Default)]
pub struct MarkerRow {
    pub id: String,
    pub kind: String,
    pub verdict: String,
    pub reason: String,
    /// Chainage of the pass, m (None: never passed).
    pub distance_m: Option<f64>,
    /// Survey minus navigation, E/N/U, m, and its 1-sigma.
    pub residual_enu_m: Option<[f64; 3]>,
    pub sigma_enu_m: Option<[f64; 3]>,
    /// Plan position east, north of the launch point, m.
    pub plan_en_m: Option<[f64; 2]>,
}

/// One `/nav/events` entry.
#[derive(Clone, Debug)]
pub struct EventRow {
    /// Seconds since the start of the run.
    pub t_s: f64,
    /// foxglove.Log level (1 debug … 5 fatal).
    pub level: i32,
    pub text: String,
}

/// Everything the report shows, already decimated.
#[derive(Debug, Default)]
pub struct ReportData {
    pub title: String,
    pub length_m: f64,
    pub duration_s: f64,
    pub epochs: u64,
    /// Plan track east, north of the launch point, m (decimated).
    pub plan_en_m: Vec<[f64; 2]>,
    pub height_m: Envelope,
    pub speed_m_s: Envelope,
    pub sigma_h_m: Envelope,
    pub sigma_v_m: Envelope,
    /// Heading, pitch, roll 1-sigma, deg.
    pub sigma_att_deg: [Envelope; 3],
    /// `/nav/separation` present.
    pub separation: bool,
    /// Backward minus forward E, N, U, m; and normalized by the combined sigma.
    pub sep_pos_m: [Envelope; 3],
    pub sep_norm: [Envelope; 3],
    /// `/nav/innovations` present.
    pub innovations: bool,
    /// (measurement, pass) → windows of NIS / expected.
    pub innovation_ratio: BTreeMap<(String, String), Spans>,
    /// Worst stretches from the quality summary: (from m, to m, peak).
    pub worst_stretches: Vec<(f64, f64, f64)>,
    /// The quality summary's flagged stretches, the same form.
    pub flagged_stretches: Vec<(f64, f64, f64)>,
    pub markers: Vec<MarkerRow>,
    /// `/nav/crossval` (None: not recorded).
    pub crossval: Option<Vec<MarkerRow>>,
    /// The `pignav.processing` metadata record (None: absent).
    pub processing: Option<BTreeMap<String, String>>,
    pub outer_diameter_m: f64,
    pub bends: Vec<Bend>,
    /// The first events, and how many there were in all.
    pub events: Vec<EventRow>,
    pub events_total: u64,
}

/// At most this many events are listed (the rest are counted).
pub const MAX_EVENTS: usize = 2000;

const COLOURS: [&str; 6] = [
    "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf",
];
const HIGHLIGHT: &str = "#ffb000";

pub fn escape(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            _ => o.push(c),
        }
    }
    o
}

/// A drawn series.
enum Shape {
    Line(Vec<(f64, f64)>),
    /// Horizontal segments over chainage spans (x in the plot's unit).
    Steps(Vec<Span>),
    /// Points with a tooltip each.
    Dots(Vec<(f64, f64, String)>),
}

struct Series {
    name: String,
    colour: String,
    dashed: bool,
    shape: Shape,
}

#[derive(Default)]
struct Plot {
    id: String,
    x_label: String,
    y_label: String,
    series: Vec<Series>,
    /// Highlighted x ranges with a tooltip.
    bands: Vec<(f64, f64, String)>,
    /// Horizontal reference lines (y, label).
    hlines: Vec<(f64, String)>,
    log_y: bool,
    equal_aspect: bool,
    height_px: f64,
    /// The x extent to show (default: the data's).
    x_range: Option<(f64, f64)>,
}

const WIDTH_PX: f64 = 960.0;
const MARGIN_L: f64 = 78.0;
const MARGIN_R: f64 = 16.0;
const MARGIN_T: f64 = 28.0;
const MARGIN_B: f64 = 46.0;

/// Ticks at 1, 2 or 5 × 10^k covering [lo, hi] with about `n` intervals.
fn ticks(lo: f64, hi: f64, n: f64) -> (Vec<f64>, f64) {
    let raw = ((hi - lo) / n).max(1e-12);
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    ((first..=last).map(|k| k as f64 * step).collect(), step)
}

fn tick_label(v: f64, step: f64) -> String {
    let decimals = if step >= 1.0 {
        0
    } else {
        (-step.log10().floor()) as usize
    };
    let s = format!("{v:.decimals$}");
    if s.starts_with('-') && s[1..].chars().all(|c| c == '0' || c == '.') {
        s[1..].to_string()
    } else {
        s
    }
}

/// Range of all drawn values, padded; (lo, hi) never empty.
fn padded(lo: f64, hi: f64, log: bool) -> (f64, f64) {
    if log {
        let (l, h) = (lo.log10().floor(), hi.log10().ceil());
        return if h > l { (l, h) } else { (l - 1.0, h + 1.0) };
    }
    if hi > lo {
        let p = 0.04 * (hi - lo);
        (lo - p, hi + p)
    } else {
        let p = if lo == 0.0 { 1.0 } else { 0.1 * lo.abs() };
        (lo - p, hi + p)
    }
}

/// Floor of a log axis without positive values.
const LOG_FLOOR: f64 = 1e-3;

fn svg(p: &Plot) -> String {
    // Legend entries along the top, wrapped into rows: (x, row, index; the
    // index past the series is the shaded-stretch entry).
    let mut legend: Vec<(f64, usize, usize)> = Vec::new();
    let (mut lx, mut row) = (MARGIN_L, 0usize);
    let n_items = p.series.len() + usize::from(!p.bands.is_empty());
    for i in 0..n_items {
        let chars = p.series.get(i).map_or(44, |s| s.name.chars().count());
        let w = 30.0 + 7.0 * chars as f64;
        if lx + w > WIDTH_PX - MARGIN_R && lx > MARGIN_L {
            lx = MARGIN_L;
            row += 1;
        }
        legend.push((lx, row, i));
        lx += w;
    }
    let extra = 18.0 * row as f64;
    let mt = MARGIN_T + extra;
    let h_px = if p.height_px > 0.0 {
        p.height_px
    } else {
        280.0
    } + extra;
    let (pw, ph) = (WIDTH_PX - MARGIN_L - MARGIN_R, h_px - mt - MARGIN_B);
    // Data ranges (the reference lines count in y only).
    let mut pts: Vec<(f64, f64)> = Vec::new();
    for s in &p.series {
        match &s.shape {
            Shape::Line(v) => pts.extend(v.iter().copied()),
            Shape::Steps(v) => v.iter().for_each(|sp| {
                pts.push((sp.start_m, sp.value));
                pts.push((sp.end_m, sp.value));
            }),
            Shape::Dots(v) => pts.extend(v.iter().map(|(x, y, _)| (*x, *y))),
        }
    }
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    // Smallest positive value: the floor of a log axis (values at or below
    // 0 are drawn on it).
    let mut floor = f64::INFINITY;
    for (x, y) in pts {
        if x.is_finite() && y.is_finite() {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
            if y > 0.0 {
                floor = floor.min(y);
            }
        }
    }
    let floor = if floor.is_finite() { floor } else { LOG_FLOOR };
    let ty = |y: f64| if p.log_y { y.max(floor).log10() } else { y };
    if x0.is_finite() {
        for (y, _) in &p.hlines {
            y0 = y0.min(*y);
            y1 = y1.max(*y);
        }
    }
    if !x0.is_finite() {
        return "<p class=\"none\">no data</p>".into();
    }
    if let Some((a, b)) = p.x_range {
        (x0, x1) = (a, b);
    }
    let (mut xa, mut xb) = padded(x0, x1, false);
    let (ly0, ly1) = if p.log_y {
        (y0.max(floor), y1.max(floor))
    } else {
        (y0, y1)
    };
    let (mut ya, mut yb) = padded(ly0, ly1, p.log_y);
    if p.equal_aspect {
        // Same metres per pixel on both axes.
        let sx = (xb - xa) / pw;
        let sy = (yb - ya) / ph;
        if sx > sy {
            let c = 0.5 * (ya + yb);
            ya = c - 0.5 * sx * ph;
            yb = c + 0.5 * sx * ph;
        } else {
            let c = 0.5 * (xa + xb);
            xa = c - 0.5 * sy * pw;
            xb = c + 0.5 * sy * pw;
        }
    }
    let px = |x: f64| MARGIN_L + (x - xa) / (xb - xa) * pw;
    let py = |y: f64| mt + ph - (ty(y) - ya) / (yb - ya) * ph;
    let mut o = String::new();
    let _ = write!(
        o,
        "<svg id=\"{}\" xmlns=\"http://www.w3.org/2000/svg\" width=\"{WIDTH_PX}\" height=\"{h_px}\" viewBox=\"0 0 {WIDTH_PX} {h_px}\" font-family=\"sans-serif\" font-size=\"12\">",
        escape(&p.id)
    );
    let _ = write!(
        o,
        "<defs><clipPath id=\"{}-clip\"><rect x=\"{MARGIN_L}\" y=\"{mt}\" width=\"{pw}\" height=\"{ph}\"/></clipPath></defs>",
        escape(&p.id)
    );
    let _ = write!(
        o,
        "<rect x=\"{MARGIN_L}\" y=\"{mt}\" width=\"{pw}\" height=\"{ph}\" fill=\"#fff\" stroke=\"#888\"/>"
    );
    // Highlighted stretches under everything.
    for (a, b, tip) in &p.bands {
        let (l, r) = (px(*a).max(MARGIN_L), px(*b).min(MARGIN_L + pw));
        if r < MARGIN_L || l > MARGIN_L + pw {
            continue;
        }
        let _ = write!(
            o,
            "<rect class=\"worst\" x=\"{:.1}\" y=\"{mt}\" width=\"{:.1}\" height=\"{ph}\" fill=\"{HIGHLIGHT}\" fill-opacity=\"0.35\"><title>{}</title></rect>",
            l,
            (r - l).max(2.0),
            escape(tip)
        );
    }
    // Grid and tick labels.
    let (xt, xs) = ticks(xa, xb, 8.0);
    for x in xt {
        let xp = px(x);
        let _ = write!(
            o,
            "<line x1=\"{xp:.1}\" y1=\"{mt}\" x2=\"{xp:.1}\" y2=\"{:.1}\" stroke=\"#eee\"/><text x=\"{xp:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>",
            mt + ph,
            mt + ph + 15.0,
            tick_label(x, xs)
        );
    }
    let (yt, ys) = if p.log_y {
        let v: Vec<f64> = ((ya.ceil() as i64)..=(yb.floor() as i64))
            .map(|k| k as f64)
            .collect();
        (v, 1.0)
    } else {
        ticks(ya, yb, 5.0)
    };
    for y in yt {
        let yp = mt + ph - (y - ya) / (yb - ya) * ph;
        let label = if p.log_y {
            let v = 10f64.powf(y);
            if y >= 0.0 {
                format!("{v:.0}")
            } else {
                tick_label(v, v)
            }
        } else {
            tick_label(y, ys)
        };
        let _ = write!(
            o,
            "<line x1=\"{MARGIN_L}\" y1=\"{yp:.1}\" x2=\"{:.1}\" y2=\"{yp:.1}\" stroke=\"#eee\"/><text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">{label}</text>",
            MARGIN_L + pw,
            MARGIN_L - 5.0,
            yp + 4.0
        );
    }
    let _ = write!(
        o,
        "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>",
        MARGIN_L + 0.5 * pw,
        h_px - 8.0,
        escape(&p.x_label)
    );
    let _ = write!(
        o,
        "<text transform=\"translate(16 {:.1}) rotate(-90)\" text-anchor=\"middle\">{}</text>",
        mt + 0.5 * ph,
        escape(&p.y_label)
    );
    let _ = write!(o, "<g clip-path=\"url(#{}-clip)\">", escape(&p.id));
    for (y, label) in &p.hlines {
        let yp = py(*y);
        let _ = write!(
            o,
            "<line x1=\"{MARGIN_L}\" y1=\"{yp:.1}\" x2=\"{:.1}\" y2=\"{yp:.1}\" stroke=\"#555\" stroke-dasharray=\"6 4\"><title>{}</title></line>",
            MARGIN_L + pw,
            escape(label)
        );
    }
    for s in &p.series {
        let dash = if s.dashed {
            " stroke-dasharray=\"5 3\""
        } else {
            ""
        };
        match &s.shape {
            Shape::Line(v) if !v.is_empty() => {
                let _ = write!(
                    o,
                    "<polyline fill=\"none\" stroke=\"{}\" stroke-width=\"1.3\"{dash} points=\"",
                    s.colour
                );
                // A non-finite coordinate would make the attribute invalid.
                for &(x, y) in v.iter().filter(|p| p.0.is_finite() && p.1.is_finite()) {
                    let _ = write!(o, "{:.1},{:.1} ", px(x), py(y));
                }
                o.push_str("\"/>");
            }
            Shape::Steps(v) if !v.is_empty() => {
                let _ = write!(
                    o,
                    "<path fill=\"none\" stroke=\"{}\" stroke-width=\"1.6\"{dash} d=\"",
                    s.colour
                );
                for sp in v {
                    let yp = py(sp.value);
                    let _ = write!(
                        o,
                        "M{:.1} {yp:.1}H{:.1}",
                        px(sp.start_m),
                        px(sp.end_m).max(px(sp.start_m) + 1.0)
                    );
                }
                o.push_str("\"/>");
            }
            Shape::Dots(v) => {
                for (x, y, tip) in v.iter().filter(|p| p.0.is_finite() && p.1.is_finite()) {
                    let _ = write!(
                        o,
                        "<circle cx=\"{:.1}\" cy=\"{:.1}\" r=\"4\" fill=\"{}\" stroke=\"#000\" stroke-width=\"0.6\"><title>{}</title></circle>",
                        px(*x),
                        py(*y),
                        s.colour,
                        escape(tip)
                    );
                }
            }
            _ => {}
        }
    }
    o.push_str("</g>");
    // Legend.
    for &(lx, row, i) in &legend {
        let y = 14.0 + 18.0 * row as f64;
        match p.series.get(i) {
            Some(s) => {
                let dash = if s.dashed {
                    " stroke-dasharray=\"5 3\""
                } else {
                    ""
                };
                let _ = write!(
                    o,
                    "<line x1=\"{lx:.1}\" y1=\"{y:.1}\" x2=\"{:.1}\" y2=\"{y:.1}\" stroke=\"{}\" stroke-width=\"3\"{dash}/><text x=\"{:.1}\" y=\"{:.1}\">{}</text>",
                    lx + 18.0,
                    s.colour,
                    lx + 22.0,
                    y + 4.0,
                    escape(&s.name)
                );
            }
            None => {
                let _ = write!(
                    o,
                    "<rect x=\"{lx:.1}\" y=\"{:.1}\" width=\"18\" height=\"12\" fill=\"{HIGHLIGHT}\" fill-opacity=\"0.35\"/><text x=\"{:.1}\" y=\"{:.1}\">worst stretches (separation beyond 3 sigma)</text>",
                    y - 7.0,
                    lx + 22.0,
                    y + 4.0
                );
            }
        }
    }
    o.push_str("</svg>");
    o
}

fn km(points: Vec<(f64, f64)>) -> Vec<(f64, f64)> {
    points.into_iter().map(|(d, y)| (d / 1000.0, y)).collect()
}

fn line(name: &str, colour: &str, e: &Envelope) -> Series {
    Series {
        name: name.into(),
        colour: colour.into(),
        dashed: false,
        shape: Shape::Line(km(e.points())),
    }
}

/// A plot against chainage over the whole route, 0 to `length_km`, so all
/// such plots share their x axis.
fn distance_plot(
    id: &str,
    y_label: &str,
    series: Vec<Series>,
    bands: &[(f64, f64, String)],
    length_km: f64,
) -> Plot {
    Plot {
        id: id.into(),
        x_label: "chainage (km)".into(),
        y_label: y_label.into(),
        series,
        bands: bands.to_vec(),
        x_range: (length_km > 0.0).then_some((0.0, length_km)),
        ..Default::default()
    }
}

fn fmt_opt(v: Option<f64>, decimals: usize) -> String {
    v.filter(|x| x.is_finite())
        .map_or_else(|| "–".into(), |x| format!("{x:.decimals$}"))
}

/// A JSON value as key/value rows, nested keys joined with dots; arrays of
/// scalars inline, arrays of arrays or objects one row per element.
fn flatten(prefix: &str, v: &Value, out: &mut Vec<(String, String)>) {
    let key = |k: &str| {
        if prefix.is_empty() {
            k.to_string()
        } else {
            format!("{prefix}.{k}")
        }
    };
    match v {
        Value::Object(m) => {
            if m.is_empty() {
                out.push((prefix.to_string(), "{}".into()));
            }
            for (k, x) in m {
                flatten(&key(k), x, out);
            }
        }
        Value::Array(a) if a.iter().any(|x| x.is_object() || x.is_array()) => {
            if a.is_empty() {
                out.push((prefix.to_string(), "[]".into()));
            }
            for (i, x) in a.iter().enumerate() {
                match x {
                    Value::Array(inner)
                        if inner.iter().all(|y| !y.is_object() && !y.is_array()) =>
                    {
                        out.push((format!("{prefix}[{i}]"), scalars(inner)))
                    }
                    _ => flatten(&format!("{prefix}[{i}]"), x, out),
                }
            }
        }
        Value::Array(a) => out.push((prefix.to_string(), format!("[{}]", scalars(a)))),
        Value::String(s) => out.push((prefix.to_string(), s.clone())),
        Value::Number(n) => out.push((prefix.to_string(), number(n))),
        _ => out.push((prefix.to_string(), v.to_string())),
    }
}

/// A JSON number for reading: integers as they are, other values to 7
/// significant digits (the processing record section keeps the full text).
fn number(n: &serde_json::Number) -> String {
    match (n.as_i64(), n.as_u64(), n.as_f64()) {
        (Some(i), _, _) => i.to_string(),
        (_, Some(u), _) => u.to_string(),
        (_, _, Some(x)) if x == 0.0 || !x.is_finite() => x.to_string(),
        (_, _, Some(x)) => {
            let decimals = (6 - x.abs().log10().floor() as i32).clamp(0, 15) as usize;
            let s = format!("{x:.decimals$}");
            if s.contains('.') {
                s.trim_end_matches('0').trim_end_matches('.').to_string()
            } else {
                s
            }
        }
        _ => n.to_string(),
    }
}

fn scalars(a: &[Value]) -> String {
    a.iter()
        .map(|x| match x {
            Value::String(s) => s.clone(),
            Value::Number(n) => number(n),
            _ => x.to_string(),
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// A metadata value as a table: JSON objects and arrays flattened, anything
/// else as the text itself.
fn kv_table(id: &str, text: &str) -> String {
    let mut rows = Vec::new();
    match serde_json::from_str::<Value>(text) {
        Ok(v @ (Value::Object(_) | Value::Array(_))) => flatten("", &v, &mut rows),
        _ => rows.push((String::new(), text.to_string())),
    }
    let mut o = format!("<table id=\"{id}\" class=\"kv\"><tr><th>key</th><th>value</th></tr>");
    for (k, v) in rows {
        let _ = write!(o, "<tr><td>{}</td><td>{}</td></tr>", escape(&k), escape(&v));
    }
    o.push_str("</table>");
    o
}

fn verdict_colour(v: &str) -> &'static str {
    match v {
        "consistent" | "used" => "#2ca02c",
        "used in part" => "#98df8a",
        "suspicious" => "#ff7f0e",
        "rejected" => "#d62728",
        "control" => "#1f77b4",
        _ => "#bbbbbb",
    }
}

fn marker_table(id: &str, rows: &[MarkerRow], residual_word: &str) -> String {
    let mut o = format!(
        "<table id=\"{id}\"><tr><th>id</th><th>kind</th><th>chainage (m)</th><th>{residual_word} E (m)</th><th>N (m)</th><th>U (m)</th><th>horizontal (m)</th><th>1σ E/N/U (m)</th><th>normalized |E,N,U|/σ</th><th>verdict</th><th>reason</th></tr>"
    );
    for m in rows {
        let r = m.residual_enu_m;
        let h = r.map(|r| r[0].hypot(r[1]));
        let sg = m.sigma_enu_m.map_or_else(
            || "–".into(),
            |s| format!("{:.3} / {:.3} / {:.3}", s[0], s[1], s[2]),
        );
        let norm = match (r, m.sigma_enu_m) {
            (Some(r), Some(s)) => (0..3)
                .map(|i| {
                    if s[i] > 0.0 {
                        format!("{:.1}", (r[i] / s[i]).abs())
                    } else {
                        "–".into()
                    }
                })
                .collect::<Vec<_>>()
                .join(" / "),
            _ => "–".into(),
        };
        let _ = write!(
            o,
            "<tr><td>{}</td><td>{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{sg}</td><td class=\"n\">{norm}</td><td><span class=\"dot\" style=\"background:{}\"></span>{}</td><td>{}</td></tr>",
            escape(&m.id),
            escape(&m.kind),
            fmt_opt(m.distance_m, 1),
            fmt_opt(r.map(|r| r[0]), 3),
            fmt_opt(r.map(|r| r[1]), 3),
            fmt_opt(r.map(|r| r[2]), 3),
            fmt_opt(h, 3),
            verdict_colour(&m.verdict),
            escape(&m.verdict),
            escape(&m.reason)
        );
    }
    o.push_str("</table>");
    o
}

fn level_name(l: i32) -> &'static str {
    match l {
        1 => "debug",
        2 => "info",
        3 => "warning",
        4 => "error",
        5 => "fatal",
        _ => "unknown",
    }
}

const STYLE: &str = "body{font-family:sans-serif;margin:1.5em;max-width:960px;color:#222}\
h1{font-size:1.5em}h2{font-size:1.2em;border-bottom:1px solid #ccc;margin-top:1.8em}\
table{border-collapse:collapse;font-size:13px;margin:.5em 0}td,th{border:1px solid #ccc;padding:2px 6px;text-align:left;vertical-align:top}\
th{background:#f3f3f3}table.kv{max-width:100%}table.kv td{overflow-wrap:anywhere}td.n{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}\
.dot{display:inline-block;width:10px;height:10px;border-radius:5px;margin-right:4px;border:1px solid #555}\
.none{color:#777;font-style:italic}.warn{color:#b00}.lvl3{background:#fff7e0}.lvl4,.lvl5{background:#fde0e0}\
nav a{margin-right:.8em}svg{display:block;margin:.4em 0;max-width:100%;height:auto}";

/// The report's sections (id, heading), in order.
pub const SECTIONS: [(&str, &str); 14] = [
    ("summary", "Summary"),
    ("plan", "Plan view"),
    ("elevation", "Elevation profile"),
    ("speed", "Speed"),
    ("sigmas", "Uncertainty (1-sigma)"),
    ("separation", "Forward/backward separation"),
    ("innovations", "Innovation consistency"),
    ("markers", "Marker residuals"),
    ("crossval", "Cross-validation"),
    ("alignment", "Alignment"),
    ("calibration", "Calibration"),
    ("bends", "Bends"),
    ("events", "Events"),
    ("processing", "Processing record"),
];

/// Stretches (from m, to m, peak) as "a–b m (p sigma); …", or "none".
fn stretch_list(s: &[(f64, f64, f64)]) -> String {
    if s.is_empty() {
        return "none".into();
    }
    s.iter()
        .map(|(a, b, p)| format!("{a:.0}–{b:.0} m ({p:.1} sigma)"))
        .collect::<Vec<_>>()
        .join("; ")
}

/// The whole report as HTML.
pub fn render(d: &ReportData) -> String {
    let bands: Vec<(f64, f64, String)> = d
        .worst_stretches
        .iter()
        .map(|&(a, b, peak)| {
            // A stretch of one epoch still shows: at least 0.1 % of the run wide.
            let tip = format!("{a:.0}–{b:.0} m: peak {peak:.1} sigma");
            let pad = (0.0005 * d.length_m).max(0.5);
            let (a, b) = if b - a < 2.0 * pad {
                (0.5 * (a + b) - pad, 0.5 * (a + b) + pad)
            } else {
                (a, b)
            };
            (a / 1000.0, b / 1000.0, tip)
        })
        .collect();
    let len_km = d.length_m / 1000.0;
    let meta = d.processing.as_ref();
    let get = |k: &str| meta.and_then(|m| m.get(k));
    let mut o = String::with_capacity(1 << 20);
    let _ = write!(
        o,
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>pignav report: {}</title><style>{STYLE}</style></head><body>\n<h1>pignav report: {}</h1>\n<nav>",
        escape(&d.title),
        escape(&d.title)
    );
    for (id, h) in SECTIONS {
        let _ = write!(o, "<a href=\"#{id}\">{h}</a>");
    }
    o.push_str("</nav>\n");
    let section = |o: &mut String, id: &str| {
        let h = SECTIONS.iter().find(|s| s.0 == id).map_or(id, |s| s.1);
        let _ = writeln!(o, "<section id=\"{id}\"><h2>{h}</h2>");
    };

    // Summary.
    section(&mut o, "summary");
    o.push_str("<table class=\"kv\">");
    let mut row = |k: &str, v: String| {
        let _ = write!(o, "<tr><th>{}</th><td>{}</td></tr>", escape(k), escape(&v));
    };
    row("route length", format!("{:.3} km", d.length_m / 1000.0));
    row(
        "duration",
        format!(
            "{:.1} min ({} smoothed epochs)",
            d.duration_s / 60.0,
            d.epochs
        ),
    );
    for k in [
        "version",
        "aiding",
        "survey",
        "calibration",
        "markers_used",
        "markers_rejected",
        "wheel_exclusions",
        "imu_gaps_bridged",
    ] {
        if let Some(v) = get(k) {
            row(k, v.clone());
        }
    }
    let quality: Option<Value> = get("quality").and_then(|q| serde_json::from_str(q).ok());
    if let Some(q) = &quality {
        if let Some(s) = q.get("share_beyond_3_sigma").and_then(Value::as_f64) {
            row(
                "route with separation beyond 3 sigma",
                format!("{:.2} %", 100.0 * s),
            );
        }
        if let Some(s) = q.get("max_normalized").and_then(Value::as_f64) {
            row("largest normalized separation", format!("{s:.2} sigma"));
        }
        if let Some(level) = q.get("flag_level_sigma").and_then(Value::as_f64) {
            row(
                &format!(
                    "flagged stretches (peak ≥ {level:.2} sigma, once in a thousand honest runs of this length)"
                ),
                stretch_list(&d.flagged_stretches),
            );
        }
    }
    row("worst stretches", stretch_list(&d.worst_stretches));
    row("bends", d.bends.len().to_string());
    row("events", d.events_total.to_string());
    o.push_str("</table>");
    if let Some(q) = get("quality") {
        o.push_str("<h3>Quality summary</h3>");
        o.push_str(&kv_table("quality", q));
    }
    o.push_str("</section>\n");

    // Plan view.
    section(&mut o, "plan");
    let mut plan = Plot {
        id: "plot-plan".into(),
        x_label: "east of the launch point (m)".into(),
        y_label: "north of the launch point (m)".into(),
        equal_aspect: true,
        height_px: 620.0,
        ..Default::default()
    };
    plan.series.push(Series {
        name: "route".into(),
        colour: COLOURS[0].into(),
        dashed: false,
        shape: Shape::Line(d.plan_en_m.iter().map(|p| (p[0], p[1])).collect()),
    });
    let mut verdicts: Vec<&str> = d.markers.iter().map(|m| m.verdict.as_str()).collect();
    verdicts.sort();
    verdicts.dedup();
    for v in verdicts {
        let dots: Vec<(f64, f64, String)> = d
            .markers
            .iter()
            .filter(|m| m.verdict == v)
            .filter_map(|m| {
                m.plan_en_m.map(|p| {
                    (
                        p[0],
                        p[1],
                        format!("{} ({}): {} {}", m.id, m.kind, m.verdict, m.reason),
                    )
                })
            })
            .collect();
        if !dots.is_empty() {
            plan.series.push(Series {
                name: format!("marker {}", if v.is_empty() { "(no verdict)" } else { v }),
                colour: verdict_colour(v).into(),
                dashed: false,
                shape: Shape::Dots(dots),
            });
        }
    }
    o.push_str(&svg(&plan));
    o.push_str("<p>Equal scale on both axes; hover a marker for its verdict.</p></section>\n");

    // Elevation, speed, sigmas.
    section(&mut o, "elevation");
    o.push_str(&svg(&distance_plot(
        "plot-elevation",
        "ellipsoidal height (m)",
        vec![line("height", COLOURS[0], &d.height_m)],
        &[],
        len_km,
    )));
    o.push_str("</section>\n");
    section(&mut o, "speed");
    o.push_str(&svg(&distance_plot(
        "plot-speed",
        "speed (m/s)",
        vec![line("speed |v|", COLOURS[0], &d.speed_m_s)],
        &[],
        len_km,
    )));
    o.push_str("</section>\n");
    section(&mut o, "sigmas");
    o.push_str(&svg(&distance_plot(
        "plot-sigma-position",
        "position 1-sigma (m)",
        vec![
            line("horizontal", COLOURS[0], &d.sigma_h_m),
            line("vertical", COLOURS[1], &d.sigma_v_m),
        ],
        &bands,
        len_km,
    )));
    o.push_str(&svg(&distance_plot(
        "plot-sigma-attitude",
        "attitude 1-sigma (deg)",
        vec![
            line("heading", COLOURS[0], &d.sigma_att_deg[0]),
            line("pitch", COLOURS[1], &d.sigma_att_deg[1]),
            line("roll", COLOURS[2], &d.sigma_att_deg[2]),
        ],
        &bands,
        len_km,
    )));
    o.push_str("</section>\n");

    // Separation.
    section(&mut o, "separation");
    if d.separation {
        o.push_str("<p>Backward minus forward solution. Where the two independent filters disagree beyond 3 combined sigmas the solution is weak; the worst stretches of the quality summary are shaded.</p>");
        let axes = ["east", "north", "up"];
        let mk = |e: &[Envelope; 3]| -> Vec<Series> {
            (0..3).map(|i| line(axes[i], COLOURS[i], &e[i])).collect()
        };
        o.push_str(&svg(&distance_plot(
            "plot-separation-position",
            "separation (m)",
            mk(&d.sep_pos_m),
            &bands,
            len_km,
        )));
        let mut p = distance_plot(
            "plot-separation-normalized",
            "separation / combined sigma (1)",
            mk(&d.sep_norm),
            &bands,
            len_km,
        );
        p.hlines = vec![(3.0, "+3 sigma".into()), (-3.0, "-3 sigma".into())];
        o.push_str(&svg(&p));
    } else {
        o.push_str("<p class=\"none\">/nav/separation not recorded (a run processed without a backward filter).</p>");
    }
    o.push_str("</section>\n");

    // Innovations.
    section(&mut o, "innovations");
    if d.innovations {
        o.push_str("<p>Normalized innovation squared per window over its expected value, per measurement type (solid: forward filter, dashed: backward). A consistent model gives about 1; the worst separation stretches are shaded.</p>");
        let mut kinds: Vec<&String> = d.innovation_ratio.keys().map(|k| &k.0).collect();
        kinds.dedup();
        let mut series = Vec::new();
        for ((meas, pass), spans) in &d.innovation_ratio {
            let i = kinds.iter().position(|k| *k == meas).unwrap_or(0);
            series.push(Series {
                name: format!("{meas} ({pass})"),
                colour: COLOURS[i % COLOURS.len()].into(),
                dashed: pass == "backward",
                shape: Shape::Steps(
                    spans
                        .items()
                        .iter()
                        .map(|s| Span {
                            start_m: s.start_m / 1000.0,
                            end_m: s.end_m / 1000.0,
                            value: s.value,
                        })
                        .collect(),
                ),
            });
        }
        let mut p = distance_plot(
            "plot-innovations",
            "NIS / expected (1, log scale)",
            series,
            &bands,
            len_km,
        );
        p.log_y = true;
        p.height_px = 340.0;
        p.hlines = vec![(1.0, "expected".into())];
        o.push_str(&svg(&p));
    } else {
        o.push_str("<p class=\"none\">/nav/innovations not recorded in this file.</p>");
    }
    o.push_str("</section>\n");

    // Markers.
    section(&mut o, "markers");
    if d.markers.is_empty() {
        o.push_str("<p class=\"none\">/nav/markers not recorded.</p>");
    } else {
        o.push_str("<p>Residual = survey minus navigated position at the pass.</p>");
        o.push_str(&marker_table("table-markers", &d.markers, "residual"));
    }
    o.push_str("</section>\n");
    section(&mut o, "crossval");
    match &d.crossval {
        Some(rows) => {
            o.push_str(
                "<p>Leave-one-out: survey minus the solution computed without that marker.</p>",
            );
            o.push_str(&marker_table("table-crossval", rows, "residual"));
            if let Some(c) = get("crossval") {
                o.push_str("<h3>By marker spacing</h3>");
                o.push_str(&kv_table("crossval-classes", c));
            }
        }
        None => o.push_str(
            "<p class=\"none\">/nav/crossval not recorded (process with --cross-validate).</p>",
        ),
    }
    o.push_str("</section>\n");

    // Alignment and calibration, generically.
    for key in ["alignment", "calibration"] {
        section(&mut o, key);
        match get(key) {
            Some(v) => o.push_str(&kv_table(&format!("kv-{key}"), v)),
            None => {
                let _ = write!(
                    o,
                    "<p class=\"none\">no {key} record in pignav.processing.</p>"
                );
            }
        }
        o.push_str("</section>\n");
    }

    // Bends.
    section(&mut o, "bends");
    let _ = write!(
        o,
        "<p>{} bends (as <code>pignav export --format bends</code>; outer diameter D = {} m).</p>",
        d.bends.len(),
        d.outer_diameter_m
    );
    if !d.bends.is_empty() {
        o.push_str("<table id=\"table-bends\"><tr><th>start (m)</th><th>end (m)</th><th>angle (deg)</th><th>horizontal (deg)</th><th>vertical (deg)</th><th>radius (m)</th><th>radius (D)</th><th>direction</th><th>kind</th><th>max strain (m/m)</th><th>latitude (deg)</th><th>longitude (deg)</th></tr>");
        for b in &d.bends {
            let _ = write!(
                o,
                "<tr><td class=\"n\">{:.1}</td><td class=\"n\">{:.1}</td><td class=\"n\">{:.2}</td><td class=\"n\">{:.2}</td><td class=\"n\">{:.2}</td><td class=\"n\">{:.1}</td><td class=\"n\">{:.1}</td><td>{}</td><td>{}</td><td class=\"n\">{:.2e}</td><td class=\"n\">{:.7}</td><td class=\"n\">{:.7}</td></tr>",
                b.start_m,
                b.end_m,
                b.angle_deg,
                b.angle_h_deg,
                b.angle_v_deg,
                b.radius_m,
                b.radius_d,
                b.direction.as_str(),
                b.kind.as_str(),
                b.max_strain,
                b.latitude_deg,
                b.longitude_deg
            );
        }
        o.push_str("</table>");
    }
    o.push_str("</section>\n");

    // Events.
    section(&mut o, "events");
    if d.events.is_empty() {
        o.push_str("<p class=\"none\">no events.</p>");
    } else {
        o.push_str("<table id=\"table-events\"><tr><th>time (s from start)</th><th>level</th><th>message</th></tr>");
        for e in &d.events {
            let _ = write!(
                o,
                "<tr class=\"lvl{}\"><td class=\"n\">{:.1}</td><td>{}</td><td>{}</td></tr>",
                e.level,
                e.t_s,
                level_name(e.level),
                escape(&e.text)
            );
        }
        o.push_str("</table>");
        if d.events_total > d.events.len() as u64 {
            let _ = write!(
                o,
                "<p class=\"warn\">… and {} more events in /nav/events.</p>",
                d.events_total - d.events.len() as u64
            );
        }
    }
    o.push_str("</section>\n");

    // Every key of the processing record.
    section(&mut o, "processing");
    match meta {
        Some(m) => {
            o.push_str(
                "<table id=\"kv-processing\" class=\"kv\"><tr><th>key</th><th>value</th></tr>",
            );
            for (k, v) in m {
                let _ = write!(o, "<tr><td>{}</td><td>{}</td></tr>", escape(k), escape(v));
            }
            o.push_str("</table>");
        }
        None => o.push_str("<p class=\"none\">no pignav.processing metadata record.</p>"),
    }
    o.push_str("</section>\n</body></html>\n");
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_cover_the_range() {
        let (t, s) = ticks(0.0, 114.3, 8.0);
        assert_eq!(s, 20.0);
        assert_eq!(t, vec![0.0, 20.0, 40.0, 60.0, 80.0, 100.0]);
        let (t, s) = ticks(-0.013, 0.021, 5.0);
        assert_eq!(s, 0.01);
        assert_eq!(t.len(), 4);
        assert_eq!(tick_label(-0.0, 0.01), "0.00");
    }

    #[test]
    fn json_is_flattened_generically() {
        let mut rows = Vec::new();
        let v: Value = serde_json::from_str(
            r#"{"a":1,"b":{"c":"x","d":[1,2]},"w":[[10.0,20.0,3.5]],"o":[{"k":true}]}"#,
        )
        .unwrap();
        flatten("", &v, &mut rows);
        let m: BTreeMap<_, _> = rows.into_iter().collect();
        assert_eq!(m["a"], "1");
        assert_eq!(m["b.c"], "x");
        assert_eq!(m["b.d"], "[1, 2]");
        assert_eq!(m["w[0]"], "10, 20, 3.5");
        assert_eq!(m["o[0].k"], "true");
    }

    /// A worst stretch at 4-5 km of a 10 km run is shaded at that chainage in
    /// the separation and innovation plots; a missing channel says so.
    #[test]
    fn worst_stretches_are_shaded_at_their_chainage() {
        let mut d = ReportData {
            length_m: 10_000.0,
            separation: true,
            innovations: true,
            worst_stretches: vec![(4_000.0, 5_000.0, 6.5)],
            ..Default::default()
        };
        for k in 0..=1000 {
            let s = k as f64 * 10.0;
            let n = if (4_000.0..=5_000.0).contains(&s) {
                6.0
            } else {
                0.5
            };
            for i in 0..3 {
                d.sep_norm[i].push(s, n);
                d.sep_pos_m[i].push(s, 0.1 * n);
            }
            d.height_m.push(s, 100.0);
        }
        let sp = d
            .innovation_ratio
            .entry(("marker".into(), "forward".into()))
            .or_default();
        for k in 0..10 {
            sp.push(Span {
                start_m: k as f64 * 1000.0,
                end_m: (k + 1) as f64 * 1000.0,
                value: if k == 4 { 40.0 } else { 1.0 },
            });
        }
        let html = render(&d);
        let plot = |id: &str| {
            let i = html.find(&format!("<svg id=\"{id}\"")).unwrap();
            html[i..i + html[i..].find("</svg>").unwrap()].to_string()
        };
        // x of chainage c km: padded range [-0.4, 10.4] km (4 % each side)
        // over the plot width.
        let pw = WIDTH_PX - MARGIN_L - MARGIN_R;
        let x_of = |c_km: f64| MARGIN_L + (c_km + 0.4) / 10.8 * pw;
        for id in [
            "plot-separation-normalized",
            "plot-separation-position",
            "plot-innovations",
        ] {
            let svg = plot(id);
            let rects: Vec<(f64, f64)> = svg
                .match_indices("<rect class=\"worst\" x=\"")
                .map(|(i, m)| {
                    let r = &svg[i + m.len()..];
                    let x: f64 = r[..r.find('"').unwrap()].parse().unwrap();
                    let w = &r[r.find("width=\"").unwrap() + 7..];
                    (x, w[..w.find('"').unwrap()].parse().unwrap())
                })
                .collect();
            assert_eq!(rects.len(), 1, "{id}");
            // Within a pixel (coordinates are written to 0.1 px).
            assert!((rects[0].0 - x_of(4.0)).abs() < 0.2, "{id} {rects:?}");
            assert!(
                (rects[0].0 + rects[0].1 - x_of(5.0)).abs() < 0.2,
                "{id} {rects:?}"
            );
        }
        // The elevation profile is not shaded.
        assert!(!plot("plot-elevation").contains("class=\"worst\""));
        d.innovations = false;
        d.separation = false;
        let html = render(&d);
        assert!(html.contains("/nav/innovations not recorded"));
        assert!(html.contains("/nav/separation not recorded"));
        assert!(!html.contains("plot-innovations"));
    }

    #[test]
    fn numbers_read_to_seven_digits() {
        let n = |t: &str| number(&serde_json::from_str(t).unwrap());
        assert_eq!(n("599.4300000000001"), "599.43");
        assert_eq!(n("0.4891705920280821"), "0.4891706");
        assert_eq!(n("1.488304054344105e-7"), "0.0000001488304");
        assert_eq!(n("891420000000"), "891420000000");
        assert_eq!(n("-76.07783759873924"), "-76.07784");
        assert_eq!(n("0.0"), "0");
    }

    /// A NaN in the data (a damaged solution) must not reach an SVG attribute.
    #[test]
    fn non_finite_points_are_left_out() {
        let d = ReportData {
            length_m: 10.0,
            plan_en_m: vec![[0.0, 0.0], [f64::NAN, 1.0], [2.0, 2.0]],
            markers: vec![MarkerRow {
                id: "M1".into(),
                verdict: "used".into(),
                plan_en_m: Some([f64::INFINITY, 0.0]),
                ..Default::default()
            }],
            ..Default::default()
        };
        let html = render(&d);
        // Rust writes them as "NaN" and "inf".
        let bad = ["NaN", "inf,", ",inf", "\"inf", "\"-inf"];
        assert!(
            !bad.iter().any(|b| html.contains(b)),
            "non-finite coordinate written"
        );
        assert!(html.contains("<svg id=\"plot-plan\""));
    }

    #[test]
    fn text_is_escaped() {
        let t = kv_table("t", "<script>alert(1)</script>");
        assert!(!t.contains("<script>"));
        assert!(t.contains("&lt;script&gt;"));
    }
}
