//! The bend list in bounded memory: the analysis grid streamed instead of
//! held. Pass 1 ([`BendScan`], over the samples) finds the regions above the
//! thresholds (two indices each) and which of them turn enough to be bends,
//! and hands out one [`FitPoint`] per grid point for the caller to keep
//! (`export` spills them to a file); pass 2 ([`BendFit`], over those points)
//! collects each bend's fit window (known only once the next region is) and
//! fits it. Every number is computed as on the whole grid, in the same order
//! (the accumulated turn is one running sum from the start of the run), so
//! the bends are bit-identical to those of a whole-grid analysis; memory
//! grows with the longest bend, not with the run.

use std::cmp::Ordering;
use std::collections::VecDeque;

use nalgebra::Vector3;

use super::{
    Bend, BendConfig, BendDirection, BendKind, GridPoint, NavSample, Resampler, Stepper, fit_arc,
    ramp_fit, window_mean,
};

/// One point of the analysis grid.
#[derive(Clone, Copy, Debug)]
struct Analysed {
    /// Index on the grid.
    j: usize,
    g: GridPoint,
    /// Accumulated horizontal and vertical turn from the first grid point, rad.
    acc: (f64, f64),
    /// Window-averaged curvature of step j (grid points j, j+1); None for the
    /// last grid point.
    avg: Option<(f64, f64)>,
}

/// What pass 2 needs of one analysis grid point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FitPoint {
    /// Chainage, m.
    pub distance_m: f64,
    /// Accumulated horizontal and vertical turn from the first grid point, rad.
    pub acc_h_rad: f64,
    pub acc_v_rad: f64,
    /// |window-averaged curvature| of the step from this point, 1/m (NaN
    /// for the last point).
    pub mag_per_m: f64,
    pub latitude_deg: f64,
    pub longitude_deg: f64,
    pub height_m: f64,
}

impl FitPoint {
    pub const WIDTH: usize = 7;

    pub fn to_array(&self) -> [f64; Self::WIDTH] {
        [
            self.distance_m,
            self.acc_h_rad,
            self.acc_v_rad,
            self.mag_per_m,
            self.latitude_deg,
            self.longitude_deg,
            self.height_m,
        ]
    }

    pub fn from_array(a: &[f64; Self::WIDTH]) -> Self {
        Self {
            distance_m: a[0],
            acc_h_rad: a[1],
            acc_v_rad: a[2],
            mag_per_m: a[3],
            latitude_deg: a[4],
            longitude_deg: a[5],
            height_m: a[6],
        }
    }
}

/// The analysis grid of [`BendConfig::analysis_step_m`], point by point with
/// the step curvatures averaged over the centred window (so a point lags
/// the input by half the window).
pub(super) struct AnalysisStream {
    resampler: Resampler,
    stepper: Stepper,
    half: usize,
    buf: Vec<GridPoint>,
    /// Grid points not yet emitted (from index `next`) with their `acc`.
    pub(super) pending: VecDeque<(GridPoint, (f64, f64))>,
    /// Step curvatures from absolute index `steps0`.
    pub(super) steps: VecDeque<(f64, f64)>,
    steps0: usize,
    n_steps: usize,
    n_grid: usize,
    next: usize,
    last: Option<(GridPoint, (f64, f64))>,
}

impl AnalysisStream {
    fn new(cfg: &BendConfig) -> Self {
        let step = cfg.analysis_step_m;
        Self {
            resampler: Resampler::new(step),
            stepper: Stepper::new(),
            half: ((0.5 * cfg.window_m / step).round() as usize).max(1),
            buf: Vec::new(),
            pending: VecDeque::new(),
            steps: VecDeque::new(),
            steps0: 0,
            n_steps: 0,
            n_grid: 0,
            next: 0,
            last: None,
        }
    }

    fn push(&mut self, s: &NavSample, out: &mut Vec<Analysed>) {
        self.resampler.push(s, &mut self.buf);
        self.take_grid();
        self.drain(false, out);
    }

    fn finish(&mut self, out: &mut Vec<Analysed>) {
        self.resampler.finish(&mut self.buf);
        self.take_grid();
        self.drain(true, out);
    }

    fn take_grid(&mut self) {
        for g in std::mem::take(&mut self.buf) {
            let acc = match self.last {
                Some((lg, la)) => {
                    let (kh, kv) = self.stepper.step(&lg, &g);
                    self.steps.push_back((kh, kv));
                    self.n_steps += 1;
                    let ds = g.p.distance_m - lg.p.distance_m;
                    (la.0 + kh * ds, la.1 + kv * ds)
                }
                None => (0.0, 0.0),
            };
            self.pending.push_back((g, acc));
            self.last = Some((g, acc));
            self.n_grid += 1;
        }
    }

    fn drain(&mut self, last: bool, out: &mut Vec<Analysed>) {
        while self.next < self.n_grid {
            let j = self.next;
            let avg = if j < self.n_steps && (last || j + self.half < self.n_steps) {
                let steps = &self.steps;
                let s0 = self.steps0;
                Some(window_mean(|x| steps[x - s0], j, self.half, self.n_steps))
            } else if last && j == self.n_steps {
                None
            } else {
                break;
            };
            let (g, acc) = self.pending.pop_front().expect("a pending grid point");
            out.push(Analysed { j, g, acc, avg });
            self.next += 1;
            let keep_from = self.next.saturating_sub(self.half);
            while self.steps0 < keep_from && !self.steps.is_empty() {
                self.steps.pop_front();
                self.steps0 += 1;
            }
        }
    }
}

/// A region of steps [i0, i1) above the thresholds.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Region {
    i0: usize,
    i1: usize,
    /// Tangents at grid points i0 and i1.
    t0: Vector3<f64>,
    t1: Vector3<f64>,
    /// Turns at least [`BendConfig::min_angle_deg`]: listed.
    bend: bool,
}

/// Pass 1: the regions of the run and which are bends.
pub struct BendScan {
    cfg: BendConfig,
    pub(super) stream: AnalysisStream,
    buf: Vec<Analysed>,
    /// Regions may not reach back before this step (the end of the last one).
    floor: usize,
    /// Where a region found now would start (the backward extension), and
    /// the tangent at that grid point.
    chain: (usize, Vector3<f64>),
    /// |averaged κ| and averaged κ of the previous step.
    prev: Option<(f64, (f64, f64))>,
    /// The open region: its first step and the tangent there.
    open: Option<(usize, Vector3<f64>)>,
    regions: Vec<Region>,
}

impl BendScan {
    pub fn new(cfg: &BendConfig) -> Self {
        Self {
            cfg: cfg.clone(),
            stream: AnalysisStream::new(cfg),
            buf: Vec::new(),
            floor: 0,
            chain: (0, Vector3::zeros()),
            prev: None,
            open: None,
            regions: Vec::new(),
        }
    }

    /// Feeds one sample (time order); appends the grid points now complete
    /// to `points` (keep them all, in order, for [`BendFit`]).
    pub fn push(&mut self, s: &NavSample, points: &mut Vec<FitPoint>) {
        self.stream.push(s, &mut self.buf);
        self.consume(points);
    }

    /// Ends pass 1 (the last grid points go to `points`).
    pub fn finish(mut self, points: &mut Vec<FitPoint>) -> BendRegions {
        self.stream.finish(&mut self.buf);
        self.consume(points);
        let n_grid = self.stream.n_grid;
        BendRegions {
            cfg: self.cfg,
            regions: if n_grid < 3 { vec![] } else { self.regions },
            n_grid,
        }
    }

    fn close(&mut self, i1: usize, t1: &Vector3<f64>) {
        if let Some((i0, t0)) = self.open.take() {
            let angle = t0.cross(t1).norm().atan2(t0.dot(t1)).to_degrees();
            self.regions.push(Region {
                i0,
                i1,
                t0,
                t1: *t1,
                // As the whole-grid analysis: not listed when `angle < min` (a NaN
                // angle is listed).
                bend: angle.partial_cmp(&self.cfg.min_angle_deg) != Some(Ordering::Less),
            });
            self.floor = i1;
        }
    }

    fn consume(&mut self, points: &mut Vec<FitPoint>) {
        let (on, off) = (self.cfg.kappa_on_per_m, self.cfg.kappa_off_per_m);
        for a in std::mem::take(&mut self.buf) {
            let k = a.j;
            points.push(FitPoint {
                distance_m: a.g.p.distance_m,
                acc_h_rad: a.acc.0,
                acc_v_rad: a.acc.1,
                mag_per_m: a.avg.map_or(f64::NAN, |(h, v)| h.hypot(v)),
                latitude_deg: a.g.p.latitude_deg,
                longitude_deg: a.g.p.longitude_deg,
                height_m: a.g.p.height_m,
            });
            let Some(avg) = a.avg else {
                // The last grid point: a region still open ends here.
                self.close(k, &a.g.t);
                continue;
            };
            let mag = avg.0.hypot(avg.1);
            let same_way = self
                .prev
                .map(|(_, p)| p.0 * avg.0 + p.1 * avg.1 > 0.0)
                .unwrap_or(false);
            if self.open.is_some() {
                if mag > off && same_way {
                    self.prev = Some((mag, avg));
                    continue;
                }
                self.close(k, &a.g.t);
            }
            // Scanning: the backward extension a region starting here would have.
            let extends = k > self.floor && self.prev.is_some_and(|(m, _)| m > off) && same_way;
            if !extends {
                self.chain = (k, a.g.t);
            }
            if mag > on {
                self.open = Some(self.chain);
            }
            self.prev = Some((mag, avg));
        }
    }
}

/// The regions of pass 1.
pub struct BendRegions {
    cfg: BendConfig,
    regions: Vec<Region>,
    n_grid: usize,
}

impl BendRegions {
    /// How many bends the run has.
    pub fn count(&self) -> usize {
        self.regions.iter().filter(|r| r.bend).count()
    }

    /// Pass 2.
    pub fn fitter(&self) -> BendFit {
        let step = self.cfg.analysis_step_m;
        let n = self.n_grid;
        let mut windows = VecDeque::new();
        for (r, x) in self.regions.iter().enumerate() {
            if !x.bend {
                continue;
            }
            let (p0, p1) = (x.i0, x.i1.min(n - 1));
            let margin = (p1 - p0).max((5.0 / step) as usize);
            let prev_end = if r > 0 { self.regions[r - 1].i1 } else { 0 };
            let next_start = self.regions.get(r + 1).map_or(n - 1, |x| x.i0);
            let f0 = p0
                .saturating_sub(margin)
                .max(prev_end + (p0.saturating_sub(prev_end)) / 2);
            let f1 = (p1 + margin)
                .min(next_start - next_start.saturating_sub(p1) / 2)
                .min(n - 1);
            windows.push_back(Window {
                region: *x,
                p0,
                p1,
                f0,
                f1,
                s: Vec::new(),
                acc: Vec::new(),
                mag: Vec::new(),
                mid: [0.0; 3],
            });
        }
        BendFit {
            cfg: self.cfg.clone(),
            next: 0,
            n_grid: n,
            waiting: windows,
            active: VecDeque::new(),
            out: Vec::new(),
        }
    }
}

/// A bend's fit window [f0, f1] of grid points, as collected.
struct Window {
    region: Region,
    p0: usize,
    p1: usize,
    f0: usize,
    f1: usize,
    s: Vec<f64>,
    acc: Vec<(f64, f64)>,
    /// |averaged κ| of steps i0..i1.
    mag: Vec<f64>,
    /// latitude, longitude deg, height m of grid point (p0 + p1) / 2.
    mid: [f64; 3],
}

/// Pass 2: the bends, fitted on their windows.
pub struct BendFit {
    cfg: BendConfig,
    /// Index of the next grid point.
    next: usize,
    n_grid: usize,
    waiting: VecDeque<Window>,
    active: VecDeque<Window>,
    out: Vec<Bend>,
}

impl BendFit {
    /// Feeds the next grid point of pass 1 (all of them, in order, until [`Self::done`]).
    pub fn push(&mut self, a: &FitPoint) {
        let j = self.next;
        self.next += 1;
        while self.waiting.front().is_some_and(|w| w.f0 <= j) {
            let w = self.waiting.pop_front().expect("checked");
            self.active.push_back(w);
        }
        for w in self.active.iter_mut() {
            w.s.push(a.distance_m);
            w.acc.push((a.acc_h_rad, a.acc_v_rad));
            if j >= w.region.i0 && j < w.region.i1 {
                w.mag.push(a.mag_per_m);
            }
            if j == (w.p0 + w.p1) / 2 {
                w.mid = [a.latitude_deg, a.longitude_deg, a.height_m];
            }
        }
        while self.active.front().is_some_and(|w| w.f1 <= j) {
            let w = self.active.pop_front().expect("checked");
            self.out.push(fit(&self.cfg, self.n_grid, &w));
        }
    }

    /// Whether every bend is fitted (later points are not needed).
    pub fn done(&self) -> bool {
        self.waiting.is_empty() && self.active.is_empty()
    }

    /// The bends of the run, in chainage order.
    pub fn finish(self) -> Vec<Bend> {
        self.out
    }
}

/// One bend from its window (as the whole-grid analysis computes it).
fn fit(cfg: &BendConfig, n_grid: usize, w: &Window) -> Bend {
    let step = cfg.analysis_step_m;
    let (p0, p1, f0) = (w.p0, w.p1, w.f0);
    let (i0, i1) = (w.region.i0, w.region.i1);
    let (t0, t1) = (w.region.t0, w.region.t1);
    let angle_rad = t0.cross(&t1).norm().atan2(t0.dot(&t1));
    let (a0, a1) = (w.acc[p0 - f0], w.acc[p1 - f0]);
    let (ah, av) = (a1.0 - a0.0, a1.1 - a0.1);
    let norm = ah.hypot(av).max(1e-12);
    let (uh, uv) = (ah / norm, av / norm);
    let a: Vec<f64> = w.acc.iter().map(|x| x.0 * uh + x.1 * uv).collect();
    let peak = w.mag.iter().cloned().fold(0.0, f64::max);
    let above: Vec<usize> = (i0..i1).filter(|&j| w.mag[j - i0] >= 0.5 * peak).collect();
    let (j0, j1) = (above[0], above[above.len() - 1] + 1);
    let (s1, s2) = fit_arc(&w.s, &a, w.s[j0 - f0], w.s[j1.min(n_grid - 1) - f0], step);
    let delta = ramp_fit(&w.s, &a, s1, s2).2;
    let radius_m = (s2 - s1) / delta.abs().max(1e-12);
    let direction = BendDirection::of_turn(ah, av);
    let d = cfg.outer_diameter_m;
    Bend {
        start_m: s1,
        end_m: s2,
        angle_deg: angle_rad.to_degrees(),
        angle_h_deg: ah.to_degrees(),
        angle_v_deg: av.to_degrees(),
        radius_m,
        radius_d: radius_m / d,
        direction,
        kind: BendKind::from_radius(radius_m, d),
        max_strain: peak * d / 2.0,
        latitude_deg: w.mid[0],
        longitude_deg: w.mid[1],
        height_m: w.mid[2],
    }
}
