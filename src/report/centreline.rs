//! The centreline of a processed run against distance: resampling of the
//! smoothed solution at a fixed along-path step, curvature of the pipe axis
//! from the smoothed attitude, bending strain, and the bend list. Pure: takes
//! samples, returns numbers; no I/O.
//!
//! Curvature. The pipe axis is the body x axis, whose unit tangent in local
//! ENU is t = (cos p sin h, cos p cos h, sin p). Between two consecutive grid
//! points the tangent turns by the rotation vector ω (angle between the two
//! tangents about their common normal). The curvature vector dt/ds splits
//! into two orthogonal parts in the frame of the mid tangent t_m: the
//! horizontal normal n_h = t_m × up / |t_m × up| (to the right of the axis)
//! and n_v = n_h × t_m (up, in the vertical plane of the axis):
//! - vertical curvature κ_v = ω·n_h / ds = dp/ds, positive when the axis turns up;
//! - horizontal curvature κ_h = −ω·n_v / ds = cos p · dh/ds, positive when it
//!   turns right (clockwise seen from above).
//!
//! κ² = κ_h² + κ_v². Near a vertical axis (|p| > 87°) n_h is carried over from
//! the last well-defined step, so U-crossings need no special case.
//! Bending strain of the outer fibre is κ · D / 2 (D the outer diameter).
//!
//! Bends. Curvature is computed on a fine analysis grid
//! ([`BendConfig::analysis_step_m`]), averaged over a centred window
//! ([`BendConfig::window_m`]) and thresholded with hysteresis; each region is
//! one bend. Its angle is the angle between the tangents at its two ends (no
//! smoothing involved). Its radius comes from a least-squares fit of a
//! constant-curvature arc to the accumulated turn angle against distance
//! (a ramp from a0 to a0 + Δ between s1 and s2): R = (s2 − s1) / |Δ|. The
//! fit uses the unsmoothed angles, so the window does not widen the arc.

use std::collections::VecDeque;

use nalgebra::Vector3;
use serde::Serialize;

/// One smoothed navigation epoch (a `/nav/smoothed` NavState).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct NavSample {
    pub t_ns: u64,
    /// Chainage, m.
    pub distance_m: f64,
    pub latitude_deg: f64,
    pub longitude_deg: f64,
    pub height_m: f64,
    pub heading_deg: f64,
    pub pitch_deg: f64,
    pub roll_deg: f64,
    /// 1-sigma position uncertainty East, North, Up, m.
    pub sigma_enu_m: [f64; 3],
}

impl From<&crate::msg::NavState> for NavSample {
    fn from(s: &crate::msg::NavState) -> Self {
        let sg = s.position_sigma_enu.unwrap_or_default();
        Self {
            t_ns: s.timestamp_ns,
            distance_m: s.distance_m,
            latitude_deg: s.latitude_deg,
            longitude_deg: s.longitude_deg,
            height_m: s.height_m,
            heading_deg: s.heading_deg,
            pitch_deg: s.pitch_deg,
            roll_deg: s.roll_deg,
            sigma_enu_m: [sg.x, sg.y, sg.z],
        }
    }
}

impl NavSample {
    /// A `/nav/smoothed` epoch of a file read back (export, report): its
    /// chainage and position must be finite (a NaN chainage would stall the
    /// resampler at its step), else a clear error naming the time.
    pub fn checked(s: &crate::msg::NavState) -> anyhow::Result<Self> {
        let n = Self::from(s);
        anyhow::ensure!(
            [n.distance_m, n.latitude_deg, n.longitude_deg, n.height_m]
                .iter()
                .all(|x| x.is_finite()),
            "/nav/smoothed at t={} ns: non-finite chainage or position (distance_m {}, \
             latitude_deg {}, longitude_deg {}, height_m {})",
            n.t_ns,
            n.distance_m,
            n.latitude_deg,
            n.longitude_deg,
            n.height_m
        );
        Ok(n)
    }
}

/// A point of the resampled centreline. Curvatures in rad/m (1/m), strains
/// dimensionless (m/m).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct CentrelinePoint {
    pub distance_m: f64,
    pub t_ns: u64,
    pub latitude_deg: f64,
    pub longitude_deg: f64,
    pub height_m: f64,
    pub heading_deg: f64,
    pub pitch_deg: f64,
    pub roll_deg: f64,
    pub sigma_east_m: f64,
    pub sigma_north_m: f64,
    pub sigma_up_m: f64,
    /// Horizontal curvature, + right, 1/m (window average, see [`BendConfig::window_m`]).
    pub curvature_h_per_m: f64,
    /// Vertical curvature, + up, 1/m.
    pub curvature_v_per_m: f64,
    /// Total curvature, 1/m.
    pub curvature_per_m: f64,
    /// Bending strain from the horizontal curvature, κ_h D / 2.
    pub strain_h: f64,
    /// Bending strain from the vertical curvature, κ_v D / 2.
    pub strain_v: f64,
    /// Bending strain of the outer fibre, κ D / 2.
    pub strain: f64,
}

/// Classification of a bend by its radius relative to the outer diameter D.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum BendKind {
    /// R < 2.5 D (fittings: 1 D, 1.5 D long-radius elbows).
    Elbow,
    /// 2.5 D ≤ R < 15 D (hot induction bends, typically 3 D, 5 D, 10 D).
    Induction,
    /// 15 D ≤ R < 100 D (cold field bends, typically 30-40 D).
    FieldBend,
    /// R ≥ 100 D (elastic bending: the pipe laid along the terrain).
    Elastic,
}

impl BendKind {
    /// Upper radius bounds of elbow, induction and field bend, in outer diameters.
    pub const BOUNDS_D: [f64; 3] = [2.5, 15.0, 100.0];

    pub fn from_radius(radius_m: f64, outer_diameter_m: f64) -> Self {
        let r_d = radius_m / outer_diameter_m;
        if r_d < Self::BOUNDS_D[0] {
            Self::Elbow
        } else if r_d < Self::BOUNDS_D[1] {
            Self::Induction
        } else if r_d < Self::BOUNDS_D[2] {
            Self::FieldBend
        } else {
            Self::Elastic
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Elbow => "elbow",
            Self::Induction => "induction",
            Self::FieldBend => "field_bend",
            Self::Elastic => "elastic",
        }
    }
}

/// Direction of a bend: which way the axis turns.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum BendDirection {
    Left,
    Right,
    Up,
    Down,
    /// Both parts at least [`COMBINED_SHARE`] of the larger one.
    Combined,
}

/// A bend is `Combined` when its smaller (horizontal or vertical) angle is at
/// least this share of the larger one.
pub const COMBINED_SHARE: f64 = 0.2;

impl BendDirection {
    /// From the bend's horizontal and vertical turn `ah`, `av` (rad, signed:
    /// right and up positive); see [`COMBINED_SHARE`].
    pub fn of_turn(ah: f64, av: f64) -> Self {
        if av.abs() < COMBINED_SHARE * ah.abs() {
            if ah > 0.0 { Self::Right } else { Self::Left }
        } else if ah.abs() < COMBINED_SHARE * av.abs() {
            if av > 0.0 { Self::Up } else { Self::Down }
        } else {
            Self::Combined
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Left => "left",
            Self::Right => "right",
            Self::Up => "up",
            Self::Down => "down",
            Self::Combined => "combined",
        }
    }
}

/// One detected bend.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Bend {
    /// Start and end of the fitted arc, chainage m.
    pub start_m: f64,
    pub end_m: f64,
    /// Total turn: the angle between the axis directions before and after, deg.
    pub angle_deg: f64,
    /// Horizontal part (+ right) and vertical part (+ up) of the turn, deg.
    pub angle_h_deg: f64,
    pub angle_v_deg: f64,
    /// Radius of the fitted constant-curvature arc, m.
    pub radius_m: f64,
    /// Radius in outer diameters.
    pub radius_d: f64,
    pub direction: BendDirection,
    pub kind: BendKind,
    /// Peak bending strain over the bend (window-averaged curvature × D / 2).
    pub max_strain: f64,
    /// Position of the bend's middle.
    pub latitude_deg: f64,
    pub longitude_deg: f64,
    pub height_m: f64,
}

/// Parameters of curvature and bend detection.
#[derive(Clone, Debug, PartialEq)]
pub struct BendConfig {
    /// Pipe outer diameter D, m.
    pub outer_diameter_m: f64,
    /// Grid step of the analysis, m (finer than the shortest arc: a 30° 5 D bend
    /// of a 0.3 m pipe is 0.8 m long).
    pub analysis_step_m: f64,
    /// Width of the centred moving average of curvature, m.
    pub window_m: f64,
    /// A bend starts where the averaged |κ| exceeds this, 1/m.
    pub kappa_on_per_m: f64,
    /// ... and extends while it stays above this, 1/m.
    pub kappa_off_per_m: f64,
    /// Bends turning less than this are not listed, deg.
    pub min_angle_deg: f64,
}

impl Default for BendConfig {
    fn default() -> Self {
        Self {
            outer_diameter_m: 1.22,
            analysis_step_m: 0.25,
            window_m: 1.0,
            // 1.5e-4 1/m is a 6.7 km radius (the simulator's shallowest sag is
            // 1200 D = 1.7 km); the smoother's attitude noise over 1 m is below
            // 1e-5 1/m on the demo run
            // (a 0.03° step where a marker corrects gives 4e-4 1/m, but turns
            // less than `min_angle_deg`).
            kappa_on_per_m: 1.5e-4,
            kappa_off_per_m: 0.75e-4,
            min_angle_deg: 1.0,
        }
    }
}

fn tangent(heading_deg: f64, pitch_deg: f64) -> Vector3<f64> {
    let (sh, ch) = heading_deg.to_radians().sin_cos();
    let (sp, cp) = pitch_deg.to_radians().sin_cos();
    Vector3::new(cp * sh, cp * ch, sp)
}

/// (heading deg in [0, 360), pitch deg) of a unit tangent.
fn heading_pitch_deg(t: &Vector3<f64>) -> (f64, f64) {
    let h = t.x.atan2(t.y).to_degrees().rem_euclid(360.0);
    let h = if h >= 360.0 { 0.0 } else { h };
    (h, t.z.atan2(t.x.hypot(t.y)).to_degrees())
}

fn wrap_deg(a: f64) -> f64 {
    (a + 180.0).rem_euclid(360.0) - 180.0
}

/// A resampled point before curvature: position, attitude, sigmas.
#[derive(Clone, Copy, Debug)]
struct GridPoint {
    p: CentrelinePoint,
    t: Vector3<f64>,
}

fn interpolate(a: &NavSample, b: &NavSample, d_m: f64) -> GridPoint {
    let span = b.distance_m - a.distance_m;
    let w = if span > 0.0 {
        ((d_m - a.distance_m) / span).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let l = |x: f64, y: f64| x + (y - x) * w;
    let ta = tangent(a.heading_deg, a.pitch_deg);
    let tb = tangent(b.heading_deg, b.pitch_deg);
    let t = (ta * (1.0 - w) + tb * w).normalize();
    let (heading_deg, pitch_deg) = heading_pitch_deg(&t);
    let mut roll_deg = wrap_deg(a.roll_deg + w * wrap_deg(b.roll_deg - a.roll_deg));
    if roll_deg <= -180.0 {
        roll_deg += 360.0;
    }
    let dt_ns = b.t_ns.saturating_sub(a.t_ns) as f64;
    GridPoint {
        p: CentrelinePoint {
            distance_m: d_m,
            t_ns: a.t_ns + (w * dt_ns).round() as u64,
            latitude_deg: l(a.latitude_deg, b.latitude_deg),
            longitude_deg: l(a.longitude_deg, b.longitude_deg),
            height_m: l(a.height_m, b.height_m),
            heading_deg,
            pitch_deg,
            roll_deg,
            sigma_east_m: l(a.sigma_enu_m[0], b.sigma_enu_m[0]),
            sigma_north_m: l(a.sigma_enu_m[1], b.sigma_enu_m[1]),
            sigma_up_m: l(a.sigma_enu_m[2], b.sigma_enu_m[2]),
            ..Default::default()
        },
        t,
    }
}

/// Streaming resampler at chainages k·step (k ≥ 0, within the run). The
/// chainage is made non-decreasing; while it stands still (launch trap,
/// stalls) the latest sample stands for it.
struct Resampler {
    step_m: f64,
    prev: Option<NavSample>,
    k: u64,
    emitted: bool,
}

impl Resampler {
    fn new(step_m: f64) -> Self {
        Self {
            step_m,
            prev: None,
            k: 0,
            emitted: false,
        }
    }

    fn push(&mut self, s: &NavSample, out: &mut Vec<GridPoint>) {
        let Some(a) = self.prev else {
            self.k = (s.distance_m.max(0.0) / self.step_m).ceil() as u64;
            self.prev = Some(*s);
            return;
        };
        if s.distance_m <= a.distance_m {
            self.prev = Some(NavSample {
                distance_m: a.distance_m,
                ..*s
            });
            return;
        }
        loop {
            let d = self.k as f64 * self.step_m;
            if d > s.distance_m {
                break;
            }
            out.push(interpolate(&a, s, d));
            self.emitted = true;
            self.k += 1;
        }
        self.prev = Some(*s);
    }

    fn finish(&mut self, out: &mut Vec<GridPoint>) {
        if let (Some(a), false) = (self.prev, self.emitted) {
            // A run that never moved: one point.
            out.push(interpolate(&a, &a, a.distance_m));
            self.emitted = true;
        }
    }
}

/// Curvature (κ_h, κ_v) in 1/m of the step between two grid points; keeps
/// the horizontal normal for near-vertical steps.
struct Stepper {
    n_h_prev: Vector3<f64>,
}

impl Stepper {
    fn new() -> Self {
        Self {
            n_h_prev: Vector3::x(),
        }
    }

    fn step(&mut self, a: &GridPoint, b: &GridPoint) -> (f64, f64) {
        let up = Vector3::z();
        let sin_3deg = 3f64.to_radians().sin();
        let (t1, t2) = (a.t, b.t);
        let ds = b.p.distance_m - a.p.distance_m;
        let c = t1.cross(&t2);
        let alpha = c.norm().atan2(t1.dot(&t2));
        let omega = if c.norm() > 1e-300 {
            c * (alpha / c.norm())
        } else {
            Vector3::zeros()
        };
        let tm = (t1 + t2).normalize();
        let h = tm.cross(&up);
        let n_h = if h.norm() > sin_3deg {
            h.normalize()
        } else {
            // Near vertical: carry the last horizontal normal, made
            // perpendicular to the axis.
            let p = self.n_h_prev - tm * tm.dot(&self.n_h_prev);
            if p.norm() > 1e-9 {
                p.normalize()
            } else {
                self.n_h_prev
            }
        };
        self.n_h_prev = n_h;
        let n_v = n_h.cross(&tm);
        (-omega.dot(&n_v) / ds, omega.dot(&n_h) / ds)
    }
}

/// Mean of `x(j)` for j in [c − half, c + half] ∩ [0, n).
fn window_mean(x: impl Fn(usize) -> (f64, f64), c: usize, half: usize, n: usize) -> (f64, f64) {
    let lo = c.saturating_sub(half);
    let hi = (c + half + 1).min(n);
    let (mut h, mut v) = (0.0, 0.0);
    for j in lo..hi {
        let (a, b) = x(j);
        h += a;
        v += b;
    }
    let m = (hi - lo) as f64;
    (h / m, v / m)
}

/// The centreline with window-averaged curvature and strain, point by point
/// as samples arrive (bounded memory: a window of grid points). The points
/// lag the input by half the window.
pub struct CentrelineStream {
    resampler: Resampler,
    stepper: Stepper,
    half: usize,
    d_m: f64,
    /// Grid points from absolute index `grid0`; steps from `steps0`.
    grid: VecDeque<GridPoint>,
    grid0: usize,
    steps: VecDeque<(f64, f64)>,
    steps0: usize,
    n_grid: usize,
    next: usize,
    buf: Vec<GridPoint>,
}

impl CentrelineStream {
    pub fn new(step_m: f64, cfg: &BendConfig) -> Self {
        Self {
            resampler: Resampler::new(step_m),
            stepper: Stepper::new(),
            half: ((0.5 * cfg.window_m.max(step_m) / step_m).round() as usize).max(1),
            d_m: cfg.outer_diameter_m,
            grid: VecDeque::new(),
            grid0: 0,
            steps: VecDeque::new(),
            steps0: 0,
            n_grid: 0,
            next: 0,
            buf: Vec::new(),
        }
    }

    /// Feeds one sample (time order); returns the points now complete.
    pub fn push(&mut self, s: &NavSample) -> Vec<CentrelinePoint> {
        self.resampler.push(s, &mut self.buf);
        self.take_grid();
        self.drain(false)
    }

    /// The remaining points at the end of the run.
    pub fn finish(&mut self) -> Vec<CentrelinePoint> {
        self.resampler.finish(&mut self.buf);
        self.take_grid();
        self.drain(true)
    }

    fn take_grid(&mut self) {
        for g in std::mem::take(&mut self.buf) {
            if let Some(last) = self.grid.back() {
                let k = self.stepper.step(last, &g);
                self.steps.push_back(k);
            }
            self.grid.push_back(g);
            self.n_grid += 1;
        }
    }

    fn drain(&mut self, last: bool) -> Vec<CentrelinePoint> {
        let mut out = Vec::new();
        let n = self.n_grid.saturating_sub(1);
        while self.next < self.n_grid && (last || self.next + self.half < n) {
            let i = self.next;
            let k = if n == 0 {
                (0.0, 0.0)
            } else {
                let step = |j: usize| self.steps[j - self.steps0];
                let a = window_mean(step, i.saturating_sub(1).min(n - 1), self.half, n);
                let b = window_mean(step, i.min(n - 1), self.half, n);
                (0.5 * (a.0 + b.0), 0.5 * (a.1 + b.1))
            };
            let (kh, kv) = k;
            let kk = kh.hypot(kv);
            let d = self.d_m;
            out.push(CentrelinePoint {
                curvature_h_per_m: kh,
                curvature_v_per_m: kv,
                curvature_per_m: kk,
                strain_h: kh * d / 2.0,
                strain_v: kv * d / 2.0,
                strain: kk * d / 2.0,
                ..self.grid[i - self.grid0].p
            });
            self.next += 1;
            // Keep the grid point after the last emitted one (and the newest,
            // for the next step) and the steps the next window needs.
            while self.grid0 < self.next && self.grid.len() > 1 {
                self.grid.pop_front();
                self.grid0 += 1;
            }
            let keep_from = self.next.saturating_sub(self.half + 1);
            while self.steps0 < keep_from && !self.steps.is_empty() {
                self.steps.pop_front();
                self.steps0 += 1;
            }
        }
        out
    }
}

/// The centreline at chainages k·`step_m`, with window-averaged curvature and strain.
pub fn centreline(samples: &[NavSample], step_m: f64, cfg: &BendConfig) -> Vec<CentrelinePoint> {
    let mut st = CentrelineStream::new(step_m, cfg);
    let mut out = Vec::new();
    for s in samples {
        out.extend(st.push(s));
    }
    out.extend(st.finish());
    out
}

/// Least-squares fit of a ramp a0 + Δ·clamp((s − s1)/(s2 − s1), 0, 1) to
/// (s, a); returns (sum of squared residuals, a0, Δ).
fn ramp_fit(s: &[f64], a: &[f64], s1: f64, s2: f64) -> (f64, f64, f64) {
    let len = (s2 - s1).max(1e-6);
    let (mut n, mut sg, mut sgg, mut sa, mut sga) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for (&x, &y) in s.iter().zip(a) {
        let g = ((x - s1) / len).clamp(0.0, 1.0);
        n += 1.0;
        sg += g;
        sgg += g * g;
        sa += y;
        sga += g * y;
    }
    let det = n * sgg - sg * sg;
    if det.abs() < 1e-12 {
        return (f64::INFINITY, 0.0, 0.0);
    }
    let delta = (n * sga - sg * sa) / det;
    let a0 = (sa - delta * sg) / n;
    let sse = s
        .iter()
        .zip(a)
        .map(|(&x, &y)| {
            let g = ((x - s1) / len).clamp(0.0, 1.0);
            (y - a0 - delta * g).powi(2)
        })
        .sum();
    (sse, a0, delta)
}

/// Pattern search for the arc ends (s1, s2) minimising the ramp fit's residual.
fn fit_arc(s: &[f64], a: &[f64], s1: f64, s2: f64, step_m: f64) -> (f64, f64) {
    let (lo, hi) = (s[0], s[s.len() - 1]);
    let mut best = (s1, s2);
    let mut cost = ramp_fit(s, a, s1, s2).0;
    let mut h = (0.25 * (s2 - s1)).max(4.0 * step_m);
    while h > 1e-3 {
        let mut improved = false;
        for (d1, d2) in [(h, 0.0), (-h, 0.0), (0.0, h), (0.0, -h), (h, h), (-h, -h)] {
            let c1 = (best.0 + d1).clamp(lo, hi);
            let c2 = (best.1 + d2).clamp(lo, hi);
            if c2 - c1 < 1e-3 {
                continue;
            }
            let c = ramp_fit(s, a, c1, c2).0;
            if c < cost {
                cost = c;
                best = (c1, c2);
                improved = true;
            }
        }
        if !improved {
            h *= 0.5;
        }
    }
    best
}

/// The bends of the run (see the module notes): [`BendScan`] over
/// `samples`, [`BendFit`] over its points.
pub fn bends(samples: &[NavSample], cfg: &BendConfig) -> Vec<Bend> {
    let mut scan = BendScan::new(cfg);
    let mut points = Vec::new();
    for s in samples {
        scan.push(s, &mut points);
    }
    let mut fit = scan.finish(&mut points).fitter();
    for p in &points {
        fit.push(p);
    }
    fit.finish()
}

/// The local flat-Earth frame [`decimate`] measures in: metres east, north
/// and up from the first point (export's spilled line uses the same).
#[derive(Clone, Copy, Debug)]
pub struct DecimationFrame {
    origin: [f64; 3],
    m_per_deg_lon: f64,
}

impl DecimationFrame {
    const M_PER_DEG_LAT: f64 = 111_320.0;

    pub fn at(p0: &CentrelinePoint) -> Self {
        Self {
            origin: [p0.latitude_deg, p0.longitude_deg, p0.height_m],
            m_per_deg_lon: Self::M_PER_DEG_LAT * p0.latitude_deg.to_radians().cos(),
        }
    }

    pub fn xyz(&self, p: &CentrelinePoint) -> Vector3<f64> {
        let o = &self.origin;
        Vector3::new(
            (p.longitude_deg - o[1]) * self.m_per_deg_lon,
            (p.latitude_deg - o[0]) * Self::M_PER_DEG_LAT,
            p.height_m - o[2],
        )
    }
}

/// The point strictly between `a` and `b` farthest from their chord (the
/// Douglas-Peucker step) and its distance, with `xyz(i)` the position of point i
/// (m); `(0, a)` when there is none. Shared by [`decimate`] and export's spilled line.
pub fn farthest_from_chord<E>(
    a: u64,
    b: u64,
    mut xyz: impl FnMut(u64) -> Result<Vector3<f64>, E>,
) -> Result<(f64, u64), E> {
    let xa = xyz(a)?;
    let chord = xyz(b)? - xa;
    let len = chord.norm();
    let (mut worst, mut at) = (0.0, a);
    for i in a + 1..b {
        let v = xyz(i)? - xa;
        let d = if len > 0.0 {
            v.cross(&chord).norm() / len
        } else {
            v.norm()
        };
        if d > worst {
            worst = d;
            at = i;
        }
    }
    Ok((worst, at))
}

/// Indices of the points kept by Douglas-Peucker decimation with tolerance
/// `tol_m` (3-D distance to the chord, local flat-Earth metres; ample for the
/// chord lengths involved). The first and last points are always kept.
pub fn decimate(points: &[CentrelinePoint], tol_m: f64) -> Vec<usize> {
    let n = points.len();
    if n <= 2 {
        return (0..n).collect();
    }
    let frame = DecimationFrame::at(&points[0]);
    let xyz: Vec<Vector3<f64>> = points.iter().map(|p| frame.xyz(p)).collect();
    let mut keep = vec![false; n];
    keep[0] = true;
    keep[n - 1] = true;
    let mut stack = vec![(0usize, n - 1)];
    while let Some((a, b)) = stack.pop() {
        if b <= a + 1 {
            continue;
        }
        let Ok((worst, at)) = farthest_from_chord(a as u64, b as u64, |i| {
            Ok::<_, std::convert::Infallible>(xyz[i as usize])
        });
        let at = at as usize;
        if worst > tol_m {
            keep[at] = true;
            stack.push((a, at));
            stack.push((at, b));
        }
    }
    (0..n).filter(|&i| keep[i]).collect()
}

mod stream;
pub use stream::{BendFit, BendRegions, BendScan, FitPoint};

#[cfg(test)]
pub(crate) mod tests;
