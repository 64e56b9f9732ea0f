//! Bounded decimation of run-long series against chainage, for the HTML
//! report: whatever the length of the run, each series holds at most
//! [`MAX_BINS`] bins. Bins start 1 m wide; when a new value falls beyond the
//! last bin, the width doubles and neighbouring bins merge pairwise, so the
//! result depends only on the input (deterministic) and peaks are kept (each
//! bin keeps its minimum and maximum). Pure: no I/O.

use crate::report::centreline::{Bend, BendConfig, NavSample, bends};

/// Upper bound of bins per series (a plot is about 1000 px wide; a bin draws
/// two points, its minimum and maximum).
pub const MAX_BINS: usize = 1024;

/// One bin of an [`Envelope`]: the extreme values in it, in the order they
/// occurred (so the drawn line visits them as the data did).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bin {
    pub min: f64,
    pub max: f64,
    /// Chainage of the minimum and the maximum, m.
    pub min_at_m: f64,
    pub max_at_m: f64,
}

/// The min/max envelope of a series y(chainage).
#[derive(Clone, Debug)]
pub struct Envelope {
    width_m: f64,
    bins: Vec<Option<Bin>>,
}

impl Default for Envelope {
    fn default() -> Self {
        Self::new()
    }
}

impl Envelope {
    pub fn new() -> Self {
        Self {
            width_m: 1.0,
            bins: Vec::new(),
        }
    }

    /// Adds y at chainage `d_m` (non-finite values are skipped; negative
    /// chainage counts as 0).
    pub fn push(&mut self, d_m: f64, y: f64) {
        if !(y.is_finite() && d_m.is_finite()) {
            return;
        }
        let d_m = d_m.max(0.0);
        let mut i = (d_m / self.width_m) as usize;
        while i >= MAX_BINS {
            self.coarsen();
            i = (d_m / self.width_m) as usize;
        }
        if self.bins.len() <= i {
            self.bins.resize(i + 1, None);
        }
        let b = self.bins[i].get_or_insert(Bin {
            min: y,
            max: y,
            min_at_m: d_m,
            max_at_m: d_m,
        });
        if y < b.min {
            b.min = y;
            b.min_at_m = d_m;
        }
        if y > b.max {
            b.max = y;
            b.max_at_m = d_m;
        }
    }

    fn coarsen(&mut self) {
        self.width_m *= 2.0;
        let old = std::mem::take(&mut self.bins);
        self.bins = old
            .chunks(2)
            .map(|p| match (p[0], p.get(1).copied().flatten()) {
                (Some(a), Some(b)) => Some(Bin {
                    min: a.min.min(b.min),
                    max: a.max.max(b.max),
                    min_at_m: if b.min < a.min {
                        b.min_at_m
                    } else {
                        a.min_at_m
                    },
                    max_at_m: if b.max > a.max {
                        b.max_at_m
                    } else {
                        a.max_at_m
                    },
                }),
                (a, b) => a.or(b),
            })
            .collect();
    }

    /// Bin width, m.
    pub fn width_m(&self) -> f64 {
        self.width_m
    }

    pub fn is_empty(&self) -> bool {
        self.bins.iter().all(Option::is_none)
    }

    /// The points to draw, (chainage m, y), in chainage order: each bin's
    /// minimum and maximum (one point when they coincide).
    pub fn points(&self) -> Vec<(f64, f64)> {
        let mut out = Vec::with_capacity(2 * self.bins.len());
        for b in self.bins.iter().flatten() {
            if b.min_at_m == b.max_at_m {
                out.push((b.min_at_m, b.min));
            } else if b.min_at_m < b.max_at_m {
                out.push((b.min_at_m, b.min));
                out.push((b.max_at_m, b.max));
            } else {
                out.push((b.max_at_m, b.max));
                out.push((b.min_at_m, b.min));
            }
        }
        out
    }

    /// Smallest and largest value, if any.
    pub fn range(&self) -> Option<(f64, f64)> {
        self.bins.iter().flatten().fold(None, |r, b| match r {
            None => Some((b.min, b.max)),
            Some((lo, hi)) => Some((lo.min(b.min), hi.max(b.max))),
        })
    }
}

/// A track decimated by chainage: the first point in each bin (plan view).
#[derive(Clone, Debug)]
pub struct Track<T: Copy> {
    width_m: f64,
    bins: Vec<Option<(f64, T)>>,
    last: Option<(f64, T)>,
}

impl<T: Copy> Default for Track<T> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T: Copy> Track<T> {
    pub fn new() -> Self {
        Self {
            width_m: 1.0,
            bins: Vec::new(),
            last: None,
        }
    }

    pub fn push(&mut self, d_m: f64, p: T) {
        if !d_m.is_finite() {
            return;
        }
        let d_m = d_m.max(0.0);
        self.last = Some((d_m, p));
        let mut i = (d_m / self.width_m) as usize;
        while i >= MAX_BINS {
            self.width_m *= 2.0;
            let old = std::mem::take(&mut self.bins);
            self.bins = old
                .chunks(2)
                .map(|c| c[0].or(c.get(1).copied().flatten()))
                .collect();
            i = (d_m / self.width_m) as usize;
        }
        if self.bins.len() <= i {
            self.bins.resize(i + 1, None);
        }
        self.bins[i].get_or_insert((d_m, p));
    }

    /// The kept points in chainage order, with the very last point of the run.
    pub fn points(&self) -> Vec<(f64, T)> {
        let mut v: Vec<(f64, T)> = self.bins.iter().flatten().copied().collect();
        if let Some(l) = self.last
            && v.last().is_none_or(|p| p.0 < l.0)
        {
            v.push(l);
        }
        v
    }
}

/// A value over a chainage span (an innovation window).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Span {
    pub start_m: f64,
    pub end_m: f64,
    pub value: f64,
}

/// Spans in arrival order, at most [`MAX_BINS`]: beyond that, neighbours
/// merge pairwise (union of the spans, the larger value).
#[derive(Clone, Debug, Default)]
pub struct Spans {
    items: Vec<Span>,
}

impl Spans {
    pub fn push(&mut self, s: Span) {
        if !(s.value.is_finite() && s.start_m.is_finite() && s.end_m.is_finite()) {
            return;
        }
        if self.items.len() >= MAX_BINS {
            let old = std::mem::take(&mut self.items);
            self.items = old
                .chunks(2)
                .map(|c| match c {
                    [a, b] => Span {
                        start_m: a.start_m.min(b.start_m),
                        end_m: a.end_m.max(b.end_m),
                        value: a.value.max(b.value),
                    },
                    [a] => *a,
                    _ => unreachable!("chunks(2) yields one or two"),
                })
                .collect();
        }
        self.items.push(s);
    }

    pub fn items(&self) -> &[Span] {
        &self.items
    }
}

/// The bend list of a run, computed by [`bends`] on overlapping stretches of
/// chainage so that only a stretch is held at a time. A stretch covers
/// [lo − margin, lo + chunk + margin); it keeps the bends that start in
/// [lo, lo + chunk). Bend detection looks at most the averaging window (1 m)
/// beyond a bend, and the analysis grid is at multiples of its step from
/// chainage 0 in every stretch, so a bend shorter than the margin is found
/// exactly as on the whole run.
pub struct ChunkedBends {
    cfg: BendConfig,
    chunk_m: f64,
    margin_m: f64,
    /// Start of the chainage not yet decided.
    lo_m: f64,
    buf: Vec<NavSample>,
    out: Vec<Bend>,
}

/// Stretch of chainage decided per call of [`bends`], m.
pub const BEND_CHUNK_M: f64 = 10_000.0;
/// Overlap either side, m: the longest bend guaranteed whole (a 30° turn at
/// a 10 km radius is 5.2 km long; pipe bends are far shorter).
pub const BEND_MARGIN_M: f64 = 6_000.0;

impl ChunkedBends {
    pub fn new(cfg: BendConfig) -> Self {
        Self::with_chunk(cfg, BEND_CHUNK_M, BEND_MARGIN_M)
    }

    pub fn with_chunk(cfg: BendConfig, chunk_m: f64, margin_m: f64) -> Self {
        Self {
            cfg,
            chunk_m,
            margin_m,
            lo_m: f64::NEG_INFINITY,
            buf: Vec::new(),
            out: Vec::new(),
        }
    }

    /// Feeds one smoothed epoch (time order).
    pub fn push(&mut self, s: &NavSample) {
        // While the chainage stands still only the latest epoch counts (as in
        // the resampler of `centreline`), so a stall does not grow the buffer.
        if let Some(last) = self.buf.last_mut()
            && s.distance_m <= last.distance_m
        {
            *last = NavSample {
                distance_m: last.distance_m,
                ..*s
            };
            return;
        }
        self.buf.push(*s);
        let first_m = self.buf[0].distance_m;
        if self.lo_m == f64::NEG_INFINITY {
            self.lo_m = first_m;
        }
        let hi_m = self.lo_m + self.chunk_m;
        if s.distance_m >= hi_m + self.margin_m {
            let (lo, hi) = (self.lo_m, hi_m);
            self.out.extend(
                bends(&self.buf, &self.cfg)
                    .into_iter()
                    .filter(|b| b.start_m >= lo && b.start_m < hi),
            );
            self.lo_m = hi;
            let keep_from = hi - self.margin_m;
            // Keep one sample before the stretch so its first grid point is
            // interpolated as on the whole run.
            let i = self
                .buf
                .partition_point(|x| x.distance_m < keep_from)
                .saturating_sub(1);
            self.buf.drain(..i);
        }
    }

    /// The bends of the whole run, in chainage order.
    pub fn finish(mut self) -> Vec<Bend> {
        let lo = self.lo_m;
        self.out.extend(
            bends(&self.buf, &self.cfg)
                .into_iter()
                .filter(|b| b.start_m >= lo),
        );
        self.out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn envelope_is_bounded_and_keeps_the_extremes() {
        let mut e = Envelope::new();
        // 114 km at 0.3 m: a spike of 50 at 77 777 m among values in [-1, 1].
        let n = 380_000;
        for k in 0..n {
            let d = k as f64 * 0.3;
            let y = if k == 259_257 {
                50.0
            } else {
                (d / 1000.0).sin()
            };
            e.push(d, y);
        }
        let pts = e.points();
        assert!(pts.len() <= 2 * MAX_BINS, "{} points", pts.len());
        // The spike survives decimation exactly, at its chainage.
        assert!(
            pts.iter()
                .any(|&(d, y)| y == 50.0 && (d - 77_777.1).abs() < 1e-6)
        );
        let (lo, hi) = e.range().unwrap();
        // sin reaches -1 within 0.3 m of chainage: |Δsin| ≤ 0.3/1000.
        assert!((lo + 1.0).abs() < 3e-4 && hi == 50.0, "{lo} {hi}");
        // Points are in chainage order.
        assert!(pts.windows(2).all(|w| w[0].0 <= w[1].0));
    }

    #[test]
    fn track_is_bounded_and_ends_at_the_last_point() {
        let mut t = Track::new();
        for k in 0..100_000 {
            t.push(k as f64 * 1.5, k);
        }
        let p = t.points();
        assert!(p.len() <= MAX_BINS + 1);
        assert_eq!(p.first().unwrap().1, 0);
        assert_eq!(p.last().unwrap().1, 99_999);
    }

    #[test]
    fn spans_merge_pairwise_keeping_the_maximum() {
        let mut s = Spans::default();
        for k in 0..3 * MAX_BINS {
            let v = if k == 1000 { 99.0 } else { 1.0 };
            s.push(Span {
                start_m: k as f64 * 1000.0,
                end_m: (k + 1) as f64 * 1000.0,
                value: v,
            });
        }
        assert!(s.items().len() <= MAX_BINS);
        assert_eq!(s.items().iter().filter(|x| x.value == 99.0).count(), 1);
        assert_eq!(s.items()[0].start_m, 0.0);
        assert_eq!(
            s.items().last().unwrap().end_m,
            3.0 * MAX_BINS as f64 * 1000.0
        );
    }

    /// The chunked bend list equals the whole-run list on a simulated 12 km
    /// route with HDD and U-crossings (chunks of 2 km, 1 km margins).
    #[test]
    fn chunked_bends_equal_the_whole_run() {
        use crate::sim::rng::{Rng, Stream};
        use crate::sim::route::{self, RoutePlan};
        let d_m = 1.42;
        let mut rng = Rng::new(2, Stream::Route);
        let r = route::plan(
            &RoutePlan {
                length_m: 12_000.0,
                diameter_m: d_m,
                launch_straight_m: 55.0,
                hdd_depth_m: 20.0,
            },
            &mut rng,
        );
        let ds = 0.3;
        let samples: Vec<NavSample> = (0..=(r.length_m / ds) as usize)
            .map(|k| {
                let s = k as f64 * ds;
                NavSample {
                    t_ns: k as u64 * 100_000_000,
                    distance_m: s,
                    latitude_deg: 52.0 + s * 1e-5,
                    longitude_deg: 48.0,
                    height_m: 100.0,
                    heading_deg: r.heading.eval(s).0.to_degrees().rem_euclid(360.0),
                    pitch_deg: r.pitch.eval(s).0.to_degrees(),
                    roll_deg: 0.0,
                    sigma_enu_m: [0.1; 3],
                }
            })
            .collect();
        let cfg = BendConfig {
            outer_diameter_m: d_m,
            ..Default::default()
        };
        let whole = bends(&samples, &cfg);
        let mut c = ChunkedBends::with_chunk(cfg, 2_000.0, 1_000.0);
        for s in &samples {
            c.push(s);
        }
        let chunked = c.finish();
        assert!(whole.len() > 5, "{} bends", whole.len());
        assert_eq!(whole.len(), chunked.len());
        for (a, b) in whole.iter().zip(&chunked) {
            // Same grid points and windows; only the accumulated-angle offset
            // of the arc fit differs (rounding of sums over another range):
            // 1 mm in chainage, 1e-6 deg in angle, 1e-6 relative in radius.
            assert!((a.start_m - b.start_m).abs() < 1e-3, "{a:?} {b:?}");
            assert!((a.end_m - b.end_m).abs() < 1e-3, "{a:?} {b:?}");
            assert!((a.angle_deg - b.angle_deg).abs() < 1e-6, "{a:?} {b:?}");
            assert!(
                (a.radius_m - b.radius_m).abs() < 1e-6 * a.radius_m,
                "{a:?} {b:?}"
            );
            assert_eq!(a.kind, b.kind);
            assert_eq!(a.direction, b.direction);
        }
    }
}
