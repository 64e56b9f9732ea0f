//! Bounded decimation of run-long series against chainage, for the HTML
//! report: whatever the length of the run, each series holds at most
//! [`MAX_BINS`] bins. Bins start 1 m wide; when a new value falls beyond the
//! last bin, the width doubles and neighbouring bins merge pairwise, so the
//! result depends only on the input (deterministic) and peaks are kept (each
//! bin keeps its minimum and maximum). Pure: no I/O.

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
}
