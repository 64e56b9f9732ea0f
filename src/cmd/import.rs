//! `pignav import`: a contract MCAP (`/imu`, `/odometer`, `/marker_pass`,
//! metadata `pignav.run`) from text logs:
//! - IMU: one line per sample, `t, dtheta_x, dtheta_y, dtheta_z, dv_x, dv_y, dv_z[, temperature_c]`
//!   (t in s at the end of the interval, increments in rad and m/s), separated by commas or
//!   white space; `#` starts a comment; a first line that is not numeric is a header. Axes
//!   `flu` (ours: forward, left, up) or `frd` (forward, right, down, as in common GNSS/INS tools).
//! - odometer CSV: header `t_s` (or `timestamp_ns`) then one column per wheel, cumulative ticks.
//! - marker passes CSV: header `t_s` (or `timestamp_ns`) and `marker_id`.
//!
//! Times in seconds are read as decimals to the nanosecond (no binary rounding). Files are
//! streamed and merged in time order; the output is written through a temporary file.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufRead, BufReader, Lines};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};

use crate::io::McapWriter;
use crate::msg::{ImuSample, MarkerPass, OdometerSample, Vector3};

/// Axis convention of the IMU text.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Axes {
    /// Forward, left, up (the contract's body frame).
    Flu,
    /// Forward, right, down.
    Frd,
}

#[derive(Clone, Debug)]
pub struct ImportOptions {
    pub imu: PathBuf,
    pub axes: Axes,
    pub odometer: Option<PathBuf>,
    pub passes: Option<PathBuf>,
    pub meters_per_tick: f64,
    pub tool_id: Option<String>,
    pub outer_diameter_m: Option<f64>,
    pub force: bool,
}

#[derive(Clone, Debug, Default)]
pub struct ImportSummary {
    pub imu: u64,
    pub odometer: u64,
    pub passes: u64,
    pub imu_rate_hz: f64,
    pub wheels: usize,
}

/// Seconds as a decimal string to ns, exactly (more than 9 decimals round half up).
pub fn seconds_to_ns(s: &str) -> Option<u64> {
    let s = s.trim();
    let (int, frac) = s.split_once('.').unwrap_or((s, ""));
    if int.is_empty() && frac.is_empty() {
        return None;
    }
    if !int.chars().all(|c| c.is_ascii_digit()) || !frac.chars().all(|c| c.is_ascii_digit()) {
        return None;
    }
    let whole: u64 = if int.is_empty() { 0 } else { int.parse().ok()? };
    let mut digits: Vec<u8> = frac.bytes().map(|b| b - b'0').collect();
    let round_up = digits.len() > 9 && digits[9] >= 5;
    digits.resize(9, 0);
    let mut ns = digits.iter().fold(0u64, |a, &d| a * 10 + d as u64);
    if round_up {
        ns += 1;
    }
    whole.checked_mul(1_000_000_000)?.checked_add(ns)
}

/// Lines of a text file with their numbers, comments and blanks skipped.
struct TextLines {
    path: PathBuf,
    lines: Lines<BufReader<File>>,
    line_no: usize,
}

impl TextLines {
    fn open(path: &Path) -> Result<Self> {
        let f = File::open(path).with_context(|| format!("{}: cannot open", path.display()))?;
        Ok(Self {
            path: path.to_path_buf(),
            lines: BufReader::new(f).lines(),
            line_no: 0,
        })
    }

    /// The next non-empty line split into fields.
    fn next_fields(&mut self) -> Result<Option<Vec<String>>> {
        for line in self.lines.by_ref() {
            self.line_no += 1;
            let line = line.with_context(|| {
                format!(
                    "{}: line {}: cannot read",
                    self.path.display(),
                    self.line_no
                )
            })?;
            let body = line.split('#').next().unwrap_or("").trim();
            if body.is_empty() {
                continue;
            }
            let fields = body
                .split(|c: char| c == ',' || c.is_whitespace())
                .filter(|f| !f.is_empty())
                .map(String::from)
                .collect();
            return Ok(Some(fields));
        }
        Ok(None)
    }

    fn err(&self, what: impl std::fmt::Display) -> anyhow::Error {
        anyhow!("{}: line {}: {what}", self.path.display(), self.line_no)
    }
}

fn parse_f64(t: &TextLines, s: &str, name: &str) -> Result<f64> {
    s.parse::<f64>()
        .ok()
        .filter(|x| x.is_finite())
        .ok_or_else(|| t.err(format!("{name} `{s}` is not a number")))
}

/// The time column of a CSV: `t_s` (decimal seconds) or `timestamp_ns`.
#[derive(Clone, Copy)]
enum TimeCol {
    Seconds,
    Nanos,
}

fn time_col(t: &TextLines, header: &[String]) -> Result<TimeCol> {
    match header.first().map(String::as_str) {
        Some("t_s") => Ok(TimeCol::Seconds),
        Some("timestamp_ns") => Ok(TimeCol::Nanos),
        other => Err(t.err(format!(
            "the first column must be `t_s` or `timestamp_ns` (got {other:?})"
        ))),
    }
}

fn parse_time(t: &TextLines, col: TimeCol, s: &str) -> Result<u64> {
    match col {
        TimeCol::Seconds => seconds_to_ns(s),
        TimeCol::Nanos => s.parse().ok(),
    }
    .ok_or_else(|| t.err(format!("time `{s}` is not a non-negative time")))
}

/// One decoded input record with its time.
enum Item {
    Imu(ImuSample),
    Odo(OdometerSample),
    Pass(MarkerPass),
}

struct ImuReader {
    t: TextLines,
    axes: Axes,
    last_ns: Option<u64>,
    /// The second sample, read early for the first one's interval.
    queued: Option<ImuSample>,
    seen: bool,
}

impl ImuReader {
    fn parse(&mut self, f: &[String]) -> Result<ImuSample> {
        if f.len() != 7 && f.len() != 8 {
            return Err(self.t.err(format!(
                "expected 7 or 8 fields (t, dtheta xyz, dv xyz[, temperature]), got {}",
                f.len()
            )));
        }
        let t_ns = seconds_to_ns(&f[0])
            .ok_or_else(|| self.t.err(format!("time `{}` is not a time in s", f[0])))?;
        let mut v = [0.0; 6];
        for (i, x) in v.iter_mut().enumerate() {
            *x = parse_f64(&self.t, &f[i + 1], "increment")?;
        }
        let s = match self.axes {
            Axes::Flu => 1.0,
            Axes::Frd => -1.0,
        };
        let temperature_c = match f.get(7) {
            Some(x) => parse_f64(&self.t, x, "temperature")? as f32,
            None => 0.0,
        };
        Ok(ImuSample {
            timestamp_ns: t_ns,
            interval_ns: 0,
            delta_angle: Some(Vector3 {
                x: v[0],
                y: s * v[1],
                z: s * v[2],
            }),
            delta_velocity: Some(Vector3 {
                x: v[3],
                y: s * v[4],
                z: s * v[5],
            }),
            temperature_c,
        })
    }

    /// The next sample line parsed (a first non-numeric line is a header).
    fn read_one(&mut self) -> Result<Option<ImuSample>> {
        while let Some(f) = self.t.next_fields()? {
            let first = !self.seen;
            self.seen = true;
            if first && f[0].parse::<f64>().is_err() {
                continue;
            }
            return self.parse(&f).map(Some);
        }
        Ok(None)
    }

    fn interval(&self, t_ns: u64, last_ns: u64) -> Result<u32> {
        if t_ns <= last_ns {
            return Err(self.t.err("IMU times must increase"));
        }
        u32::try_from(t_ns - last_ns).map_err(|_| self.t.err("IMU interval longer than 4.29 s"))
    }

    fn next(&mut self) -> Result<Option<ImuSample>> {
        if let Some(q) = self.queued.take() {
            return Ok(Some(q));
        }
        let Some(mut s) = self.read_one()? else {
            return Ok(None);
        };
        match self.last_ns {
            Some(last) => {
                s.interval_ns = self.interval(s.timestamp_ns, last)?;
                self.last_ns = Some(s.timestamp_ns);
                Ok(Some(s))
            }
            None => {
                // The first sample's interval is the second's.
                let Some(mut s2) = self.read_one()? else {
                    return Err(self.t.err("at least two IMU samples are needed"));
                };
                let dt = self.interval(s2.timestamp_ns, s.timestamp_ns)?;
                s.interval_ns = dt;
                s2.interval_ns = dt;
                self.last_ns = Some(s2.timestamp_ns);
                self.queued = Some(s2);
                Ok(Some(s))
            }
        }
    }
}

struct CsvReader {
    t: TextLines,
    col: TimeCol,
    width: usize,
    last_ns: u64,
}

impl CsvReader {
    fn open(path: &Path, check: impl Fn(&TextLines, &[String]) -> Result<()>) -> Result<Self> {
        let mut t = TextLines::open(path)?;
        let header = t
            .next_fields()?
            .ok_or_else(|| anyhow!("{}: empty file (a header row is required)", path.display()))?;
        let col = time_col(&t, &header)?;
        check(&t, &header)?;
        Ok(Self {
            width: header.len(),
            t,
            col,
            last_ns: 0,
        })
    }

    fn next(&mut self) -> Result<Option<(u64, Vec<String>)>> {
        let Some(f) = self.t.next_fields()? else {
            return Ok(None);
        };
        if f.len() != self.width {
            return Err(self
                .t
                .err(format!("expected {} fields, got {}", self.width, f.len())));
        }
        let t_ns = parse_time(&self.t, self.col, &f[0])?;
        if t_ns < self.last_ns {
            return Err(self.t.err("times must not decrease"));
        }
        self.last_ns = t_ns;
        Ok(Some((t_ns, f)))
    }
}

/// Builds `output` from the text logs.
pub fn import(output: &Path, opts: &ImportOptions) -> Result<ImportSummary> {
    if output.exists() && !opts.force {
        bail!("{} exists; pass --force to replace it", output.display());
    }
    for input in [
        Some(&opts.imu),
        opts.odometer.as_ref(),
        opts.passes.as_ref(),
    ]
    .into_iter()
    .flatten()
    {
        if input.exists() {
            crate::io::ensure_distinct(input, output)?;
        }
    }
    if !(opts.meters_per_tick.is_finite() && opts.meters_per_tick > 0.0) {
        bail!("--meters-per-tick must be positive");
    }
    let mut imu = ImuReader {
        t: TextLines::open(&opts.imu)?,
        axes: opts.axes,
        last_ns: None,
        queued: None,
        seen: false,
    };
    let mut odo = opts
        .odometer
        .as_deref()
        .map(|p| {
            CsvReader::open(p, |t, h| {
                if h.len() < 2 {
                    return Err(t.err("the odometer needs at least one wheel column"));
                }
                Ok(())
            })
        })
        .transpose()?;
    let mut pass = opts
        .passes
        .as_deref()
        .map(|p| {
            CsvReader::open(p, |t, h| {
                if h.len() != 2 || h[1] != "marker_id" {
                    return Err(t.err("the header must be `t_s,marker_id` (or timestamp_ns)"));
                }
                Ok(())
            })
        })
        .transpose()?;
    let wheels = odo.as_ref().map_or(0, |o| o.width - 1);

    let mut w = McapWriter::create(output)?;
    // The metadata needs the IMU rate: read the first two samples first.
    let first = imu
        .next()?
        .with_context(|| format!("{}: no IMU samples", opts.imu.display()))?;
    let rate_hz = 1e9 / first.interval_ns.max(1) as f64;
    let mut meta = BTreeMap::new();
    meta.insert(
        "odometer.meters_per_tick".to_string(),
        opts.meters_per_tick.to_string(),
    );
    meta.insert("odometer.wheels".to_string(), wheels.to_string());
    let rate_text = if (rate_hz - rate_hz.round()).abs() < 1e-9 {
        format!("{}", rate_hz.round())
    } else {
        format!("{rate_hz}")
    };
    meta.insert("imu.rate_hz".to_string(), rate_text);
    if let Some(id) = &opts.tool_id {
        meta.insert("tool.id".to_string(), id.clone());
    }
    if let Some(d) = opts.outer_diameter_m {
        meta.insert("pipe.outer_diameter_m".to_string(), d.to_string());
    }
    w.write_metadata("pignav.run", &meta)?;
    let ch_imu = w.channel::<ImuSample>("/imu")?;
    let ch_odo = w.channel::<OdometerSample>("/odometer")?;
    let ch_pass = w.channel::<MarkerPass>("/marker_pass")?;

    let next_odo = |o: &mut Option<CsvReader>| -> Result<Option<(u64, Item)>> {
        let Some(r) = o.as_mut() else { return Ok(None) };
        let Some((t, f)) = r.next()? else {
            return Ok(None);
        };
        let ticks = f[1..]
            .iter()
            .map(|x| {
                x.parse::<i64>()
                    .map_err(|_| r.t.err(format!("tick count `{x}` is not an integer")))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Some((
            t,
            Item::Odo(OdometerSample {
                timestamp_ns: t,
                ticks,
            }),
        )))
    };
    let next_pass = |o: &mut Option<CsvReader>| -> Result<Option<(u64, Item)>> {
        let Some(r) = o.as_mut() else { return Ok(None) };
        Ok(r.next()?.map(|(t, f)| {
            (
                t,
                Item::Pass(MarkerPass {
                    timestamp_ns: t,
                    marker_id: f[1].clone(),
                }),
            )
        }))
    };
    let mut heads: [Option<(u64, Item)>; 3] = [
        Some((first.timestamp_ns, Item::Imu(first))),
        next_odo(&mut odo)?,
        next_pass(&mut pass)?,
    ];
    let mut sum = ImportSummary {
        imu_rate_hz: rate_hz,
        wheels,
        ..Default::default()
    };
    // Merge by time; at equal times IMU, odometer, pass.
    while let Some(k) = (0..3)
        .filter(|&k| heads[k].is_some())
        .min_by_key(|&k| (heads[k].as_ref().map(|h| h.0), k))
    {
        let (t, item) = heads[k].take().expect("chosen head exists");
        match item {
            Item::Imu(m) => {
                w.write(&ch_imu, t, &m)?;
                sum.imu += 1;
                heads[0] = imu.next()?.map(|m| (m.timestamp_ns, Item::Imu(m)));
            }
            Item::Odo(m) => {
                w.write(&ch_odo, t, &m)?;
                sum.odometer += 1;
                heads[1] = next_odo(&mut odo)?;
            }
            Item::Pass(m) => {
                w.write(&ch_pass, t, &m)?;
                sum.passes += 1;
                heads[2] = next_pass(&mut pass)?;
            }
        }
    }
    w.finish()?;
    Ok(sum)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seconds_are_read_to_the_nanosecond() {
        assert_eq!(seconds_to_ns("0"), Some(0));
        assert_eq!(seconds_to_ns("1.5"), Some(1_500_000_000));
        assert_eq!(seconds_to_ns("1781.290000005"), Some(1_781_290_000_005));
        assert_eq!(seconds_to_ns(".000000001"), Some(1));
        assert_eq!(seconds_to_ns("2.0000000004"), Some(2_000_000_000));
        assert_eq!(seconds_to_ns("2.0000000005"), Some(2_000_000_001));
        assert_eq!(seconds_to_ns("-1"), None);
        assert_eq!(seconds_to_ns("1e3"), None);
        assert_eq!(seconds_to_ns(""), None);
    }
}
