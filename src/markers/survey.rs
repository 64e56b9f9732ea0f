//! Reading and writing the survey CSV of contract §3:
//! `id,latitude_deg,longitude_deg,height_m,sigma_horizontal_m,sigma_vertical_m,kind`.

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::path::Path;

use crate::earth::Geodetic;
use anyhow::{Context, Result, bail};

/// The header row, exactly as the contract writes it.
pub const HEADER: [&str; 7] = [
    "id",
    "latitude_deg",
    "longitude_deg",
    "height_m",
    "sigma_horizontal_m",
    "sigma_vertical_m",
    "kind",
];

/// What a surveyed point is for (contract §3).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum MarkerKind {
    /// Used for correction.
    Marker,
    /// Never used for correction; only to check accuracy.
    Control,
    /// Where the tool rests in the launch trap from power-on until departure.
    LaunchStart,
    /// The far end of the launch trap; the baseline gives the initial heading.
    LaunchEnd,
}

impl MarkerKind {
    pub fn as_str(self) -> &'static str {
        match self {
            MarkerKind::Marker => "marker",
            MarkerKind::Control => "control",
            MarkerKind::LaunchStart => "launch_start",
            MarkerKind::LaunchEnd => "launch_end",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "marker" => MarkerKind::Marker,
            "control" => MarkerKind::Control,
            "launch_start" => MarkerKind::LaunchStart,
            "launch_end" => MarkerKind::LaunchEnd,
            _ => return None,
        })
    }
}

/// One surveyed point.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct SurveyMarker {
    pub id: String,
    pub latitude_deg: f64,
    pub longitude_deg: f64,
    pub height_m: f64,
    pub sigma_horizontal_m: f64,
    pub sigma_vertical_m: f64,
    pub kind: MarkerKind,
}

/// A whole survey, in file order, with unique ids.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Survey {
    pub markers: Vec<SurveyMarker>,
}

impl Survey {
    /// Reads and validates a survey file; errors name the file, line and column.
    pub fn read_path(path: &Path) -> Result<Self> {
        let file = std::fs::File::open(path)
            .with_context(|| format!("cannot open survey {}", path.display()))?;
        Self::read(file).with_context(|| format!("survey {}", path.display()))
    }

    /// Reads and validates a survey from CSV text.
    pub fn read(input: impl Read) -> Result<Self> {
        let mut rdr = csv::ReaderBuilder::new()
            .has_headers(false)
            .trim(csv::Trim::All)
            .flexible(true)
            .from_reader(input);
        let mut records = rdr.records();
        let header = match records.next() {
            None => bail!(
                "line 1: empty file, expected the header row {}",
                HEADER.join(",")
            ),
            Some(r) => r.context("line 1: unreadable header")?,
        };
        let got: Vec<&str> = header
            .iter()
            .map(|s| s.trim_start_matches('\u{feff}'))
            .collect();
        if got != HEADER {
            bail!(
                "line 1: header is `{}`, expected `{}`",
                got.join(","),
                HEADER.join(",")
            );
        }
        let mut markers = Vec::new();
        let mut seen: BTreeMap<String, u64> = BTreeMap::new();
        for rec in records {
            let rec = rec.context("unreadable CSV record")?;
            let line = rec.position().map(|p| p.line()).unwrap_or(0);
            if rec.iter().all(|f| f.is_empty()) {
                continue;
            }
            if rec.len() != HEADER.len() {
                bail!(
                    "line {line}: {} columns, expected {} ({})",
                    rec.len(),
                    HEADER.len(),
                    HEADER.join(",")
                );
            }
            let num = |col: usize, lo: f64, hi: f64| -> Result<f64> {
                let s = &rec[col];
                let v: f64 = s.parse().map_err(|_| {
                    anyhow::anyhow!(
                        "line {line}, column {} ({}): `{s}` is not a number",
                        col + 1,
                        HEADER[col]
                    )
                })?;
                if !v.is_finite() || v < lo || v > hi {
                    bail!(
                        "line {line}, column {} ({}): {v} is outside [{lo}, {hi}]",
                        col + 1,
                        HEADER[col]
                    );
                }
                Ok(v)
            };
            let id = rec[0].to_string();
            if id.is_empty() {
                bail!("line {line}, column 1 (id): empty id");
            }
            if let Some(prev) = seen.insert(id.clone(), line) {
                bail!("line {line}, column 1 (id): duplicate id `{id}` (first on line {prev})");
            }
            let kind = MarkerKind::parse(&rec[6]).ok_or_else(|| {
                anyhow::anyhow!(
                    "line {line}, column 7 (kind): `{}` is not one of marker, control, launch_start, launch_end",
                    &rec[6]
                )
            })?;
            markers.push(SurveyMarker {
                id,
                latitude_deg: num(1, -90.0, 90.0)?,
                longitude_deg: num(2, -180.0, 360.0)?,
                height_m: num(3, -11_000.0, 9_000.0)?,
                // A sigma of zero would claim perfect knowledge and make gating divide by zero.
                sigma_horizontal_m: positive(num(4, 0.0, 1.0e4)?, line, 5)?,
                sigma_vertical_m: positive(num(5, 0.0, 1.0e4)?, line, 6)?,
                kind,
            });
        }
        for kind in [MarkerKind::LaunchStart, MarkerKind::LaunchEnd] {
            if markers.iter().filter(|m| m.kind == kind).count() > 1 {
                bail!("more than one `{}` point", kind.as_str());
            }
        }
        Ok(Survey { markers })
    }

    /// Writes the survey as contract CSV (shortest round-trip float formatting).
    pub fn write(&self, out: impl Write) -> Result<()> {
        let mut w = csv::Writer::from_writer(out);
        w.write_record(HEADER)?;
        for m in &self.markers {
            w.write_record([
                m.id.clone(),
                m.latitude_deg.to_string(),
                m.longitude_deg.to_string(),
                m.height_m.to_string(),
                m.sigma_horizontal_m.to_string(),
                m.sigma_vertical_m.to_string(),
                m.kind.as_str().to_string(),
            ])?;
        }
        w.flush()?;
        Ok(())
    }

    pub fn get(&self, id: &str) -> Option<&SurveyMarker> {
        self.markers.iter().find(|m| m.id == id)
    }

    pub fn of_kind(&self, kind: MarkerKind) -> impl Iterator<Item = &SurveyMarker> {
        self.markers.iter().filter(move |m| m.kind == kind)
    }

    /// The launch-trap points (`launch_start`, `launch_end`): the origin and
    /// the baseline of the initial heading. `survey_path` names the file in
    /// the error when one is missing.
    pub fn launch_points(&self, survey_path: &Path) -> Result<(Geodetic, Geodetic)> {
        let point = |kind: MarkerKind| -> Result<Geodetic> {
            let m = self.of_kind(kind).next().with_context(|| {
                format!(
                    "survey {}: no `{}` point (the launch trap gives the origin and the initial heading)",
                    survey_path.display(),
                    kind.as_str()
                )
            })?;
            Ok(Geodetic::from_deg(
                m.latitude_deg,
                m.longitude_deg,
                m.height_m,
            ))
        };
        Ok((
            point(MarkerKind::LaunchStart)?,
            point(MarkerKind::LaunchEnd)?,
        ))
    }
}

fn positive(v: f64, line: u64, col: usize) -> Result<f64> {
    if v <= 0.0 {
        bail!(
            "line {line}, column {col} ({}): must be > 0",
            HEADER[col - 1]
        );
    }
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = "id,latitude_deg,longitude_deg,height_m,sigma_horizontal_m,sigma_vertical_m,kind\n\
        LS,52.0,48.0,100.0,0.1,0.15,launch_start\n\
        LE,52.0002,48.0,100.0,0.1,0.15,launch_end\n\
        M1,52.01,48.01,101.5,0.1,0.15,marker\n\
        C1,52.02,48.02,102.5,0.1,0.15,control\n";

    #[test]
    fn round_trip() {
        let s = Survey::read(GOOD.as_bytes()).unwrap();
        assert_eq!(s.markers.len(), 4);
        assert_eq!(s.get("C1").unwrap().kind, MarkerKind::Control);
        let mut buf = Vec::new();
        s.write(&mut buf).unwrap();
        assert_eq!(Survey::read(&buf[..]).unwrap(), s);
    }

    #[test]
    fn errors_name_line_and_column() {
        let bad = GOOD.replace("52.01,", "52.0x,");
        let e = format!("{:#}", Survey::read(bad.as_bytes()).unwrap_err());
        assert!(e.contains("line 4, column 2 (latitude_deg)"), "{e}");
        let bad = GOOD.replace(",control", ",ctrl");
        let e = format!("{:#}", Survey::read(bad.as_bytes()).unwrap_err());
        assert!(e.contains("line 5, column 7 (kind)"), "{e}");
        let bad = GOOD.replace("C1,", "M1,");
        let e = format!("{:#}", Survey::read(bad.as_bytes()).unwrap_err());
        assert!(e.contains("duplicate id `M1` (first on line 4)"), "{e}");
        let bad = GOOD.replace("id,", "name,");
        assert!(Survey::read(bad.as_bytes()).is_err());
        let bad = GOOD.replace("0.1,0.15,marker", "0,0.15,marker");
        let e = format!("{:#}", Survey::read(bad.as_bytes()).unwrap_err());
        assert!(e.contains("line 4, column 5"), "{e}");
    }
}
