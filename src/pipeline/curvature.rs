//! `/nav/curvature` of `pignav process`: the streaming centreline curvature
//! ([`CentrelineStream`]) fed with each `/nav/smoothed` epoch as it is
//! written, one `pignav.v1.CurvatureSample` per metre of chainage. Bounded
//! memory (a window of grid points); the messages lag the epochs by half the
//! averaging window.

use std::path::Path;

use anyhow::Result;

use crate::io::{ChannelId, McapWriter, read_metadata};
use crate::msg::{CurvatureSample, NavState};
use crate::report::centreline::{BendConfig, CentrelinePoint, CentrelineStream, NavSample};

pub const TOPIC: &str = "/nav/curvature";
/// Chainage step of `/nav/curvature`, m.
pub const STEP_M: f64 = 1.0;
/// Outer diameter when the run metadata has no `pipe.outer_diameter_m`: 48".
pub const DEFAULT_OUTER_DIAMETER_M: f64 = 1.22;

/// The pipe outer diameter of a run: `pipe.outer_diameter_m` of its
/// `pignav.run` metadata, else [`DEFAULT_OUTER_DIAMETER_M`].
pub fn run_outer_diameter_m(input: &Path) -> Result<f64> {
    Ok(outer_diameter_of(
        read_metadata(input, "pignav.run")?.as_ref(),
    ))
}

/// The outer diameter in a `pignav.run` metadata map, else the default.
pub fn outer_diameter_of(run_meta: Option<&std::collections::BTreeMap<String, String>>) -> f64 {
    run_meta
        .and_then(|m| m.get("pipe.outer_diameter_m").and_then(|v| v.parse().ok()))
        .filter(|d: &f64| d.is_finite() && *d > 0.0)
        .unwrap_or(DEFAULT_OUTER_DIAMETER_M)
}

/// The `/nav/curvature` channel of an output being written.
pub struct CurvatureChannel {
    ch: ChannelId,
    stream: CentrelineStream,
    d_m: f64,
}

impl CurvatureChannel {
    /// Adds the channel to `writer`; the diameter comes from `input`'s metadata.
    /// Opens the channel for a pipe of outer diameter `d_m` (see
    /// [`outer_diameter_of`]).
    pub fn open(writer: &mut McapWriter, d_m: f64) -> Result<Self> {
        let cfg = BendConfig {
            outer_diameter_m: d_m,
            ..Default::default()
        };
        Ok(Self {
            ch: writer.channel::<CurvatureSample>(TOPIC)?,
            stream: CentrelineStream::new(STEP_M, &cfg),
            d_m,
        })
    }

    /// Feeds one smoothed epoch (time order) and writes the samples now complete.
    pub fn push(&mut self, writer: &mut McapWriter, s: &NavState) -> Result<()> {
        let points = self.stream.push(&NavSample::from(s));
        self.write(writer, &points)
    }

    /// Writes the last samples at the end of the run.
    pub fn finish(mut self, writer: &mut McapWriter) -> Result<()> {
        let points = self.stream.finish();
        self.write(writer, &points)
    }

    fn write(&self, writer: &mut McapWriter, points: &[CentrelinePoint]) -> Result<()> {
        for p in points {
            let m = CurvatureSample {
                timestamp_ns: p.t_ns,
                distance_m: p.distance_m,
                curvature_h_per_m: p.curvature_h_per_m,
                curvature_v_per_m: p.curvature_v_per_m,
                curvature_per_m: p.curvature_per_m,
                strain_h: p.strain_h,
                strain_v: p.strain_v,
                strain: p.strain,
                outer_diameter_m: self.d_m,
            };
            writer.write(&self.ch, p.t_ns, &m)?;
        }
        Ok(())
    }
}
