//! Combining the odometer wheels (pure: ticks in, path lengths out).
//!
//! The tool's wheels ring the pipe wall; each counts ticks of its own radius
//! (a scale of its own, ~0.3 %), and a wheel can slip (it slides and counts
//! short: at speed excursions after a stall, in bends) or stick. Over each
//! window of ~0.1 s the combiner:
//! 1. normalizes each wheel by its learned scale relative to the others
//!    (a slow running mean of wheel / mean-of-wheels over straight, fast
//!    windows), so that the mean of any subset of wheels has one scale and
//!    leaving a wheel out does not move the odometer scale;
//! 2. leaves out a wheel that counts short of the reference (the median of
//!    three or more wheels, the larger of two) by more than the geometry
//!    explains: 1 % of the window plus two ticks of quantization, plus the
//!    inner-outer path difference in a bend, 2 κ·R with κ the path curvature
//!    from the gyros and R the wheel's distance from the pipe axis;
//! 3. returns the mean normalized path of the kept wheels with its 1σ from
//!    quantization (which does not accumulate) and geometry apart, and the
//!    most a slip can move it below the tolerance of 2.
//!
//! Increments are positive in either direction of time, so the same code
//! serves the forward and the backward filter.

/// Odometer window length, ns: path lengths are taken over ~0.1 s.
pub const WINDOW_NS: u64 = 100_000_000;

/// One closed window.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OdoStep {
    /// Path length over the window, m (≥ 0).
    pub ds_m: f64,
    /// 1σ of `ds_m` from quantization, m: the difference of the roundings
    /// at the window's two ends, so over consecutive windows it does not
    /// accumulate (their sum is off by the last rounding alone).
    pub quantization_sigma_m: f64,
    /// 1σ of `ds_m` from wheel-to-wheel geometry, m (independent between
    /// windows: it accumulates).
    pub geometry_sigma_m: f64,
    /// The most path one wheel can lose to a slip in this window and still
    /// be kept (it counts short by under 1 % of the window plus two ticks),
    /// over the kept wheels' mean, m: what a slip can move `ds_m` unseen.
    pub hidden_slip_m: f64,
    /// Two windows in a row without a tick on any wheel: the tool stands still.
    pub still: bool,
    /// Wheels combined in this window (≥ 1).
    pub wheels: usize,
}

/// A wheel left out from `from_ns` to `to_ns`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Exclusion {
    pub wheel: usize,
    pub from_ns: u64,
    pub to_ns: u64,
}

/// Tolerance of a wheel against the reference on straight pipe (fraction).
const STRAIGHT_TOLERANCE: f64 = 0.01;
/// Wheels learn their relative scale only after a window whose reference
/// counted at least this many ticks (quantization ~2 % a window, averaged
/// over hundreds; the previous window
/// decides, so the choice does not depend on this window's rounding) and on
/// windows turning less than this (rad per m).
const LEARN_MIN_TICKS: i64 = 50;
const LEARN_MAX_CURVATURE_PER_M: f64 = 0.002;
/// Running-mean weight of one window in the relative scales (~30 s of windows).
const LEARN_WEIGHT: f64 = 1.0 / 300.0;

/// The wheel combiner.
#[derive(Clone, Debug)]
pub struct WheelCombiner {
    window_ns: u64,
    meters_per_tick: f64,
    /// Distance of the wheels from the pipe axis, m.
    wheel_radius_m: f64,
    start: Option<(u64, Vec<i64>)>,
    /// Relative scale of each wheel (mean 1).
    relative: Vec<f64>,
    still_windows: u32,
    excluded_since: Vec<Option<u64>>,
    /// The previous window's reference count, ticks.
    prev_reference: f64,
    /// Leave out disagreeing wheels (off only for diagnostics: see what a
    /// stuck wheel does to the solution).
    exclude: bool,
}

impl WheelCombiner {
    pub fn new(window_ns: u64, meters_per_tick: f64, wheel_radius_m: f64) -> Self {
        Self {
            window_ns,
            meters_per_tick,
            wheel_radius_m,
            start: None,
            relative: vec![],
            still_windows: 0,
            excluded_since: vec![],
            prev_reference: 0.0,
            exclude: true,
        }
    }

    /// Off: keep every wheel (diagnostics: `--no-wheel-exclusion`). The
    /// relative scales still learn only where the wheels agree.
    pub fn set_exclusion(&mut self, on: bool) {
        self.exclude = on;
    }

    /// Feeds one sample of cumulative `ticks` at `t_ns` and the body turn
    /// (rad, Earth rate removed) since the last closed window; returns a step
    /// when a window closes, and pushes the exclusion episodes that ended.
    pub fn feed(
        &mut self,
        t_ns: u64,
        ticks: &[i64],
        turn_rad: f64,
        ended: &mut Vec<Exclusion>,
    ) -> Option<OdoStep> {
        let Some((t0, start)) = &self.start else {
            self.start = Some((t_ns, ticks.to_vec()));
            self.relative = vec![1.0; ticks.len()];
            self.excluded_since = vec![None; ticks.len()];
            return None;
        };
        if t_ns.abs_diff(*t0) < self.window_ns || ticks.len() != start.len() || ticks.is_empty() {
            return None;
        }
        let inc: Vec<f64> = ticks
            .iter()
            .zip(start)
            .map(|(a, b)| (a - b).unsigned_abs() as f64)
            .collect();
        self.start = Some((t_ns, ticks.to_vec()));
        let max_raw = inc.iter().copied().fold(0.0, f64::max);
        let norm: Vec<f64> = inc.iter().zip(&self.relative).map(|(d, s)| d / s).collect();
        let mut sorted = norm.clone();
        sorted.sort_by(f64::total_cmp);
        let reference = match sorted.len() {
            1 => sorted[0],
            2 => sorted[1],
            n if n % 2 == 1 => sorted[n / 2],
            n => 0.5 * (sorted[n / 2 - 1] + sorted[n / 2]),
        };
        let path_m = reference * self.meters_per_tick;
        let curvature = if path_m > 0.0 { turn_rad / path_m } else { 0.0 };
        // In a bend a wheel rolls (1 − κ R cos θ) of the axis path (θ its
        // angle from the bend's inside): the inner wheel and the reference
        // can differ by up to 2 κ R.
        let tol = STRAIGHT_TOLERANCE + 2.0 * curvature * self.wheel_radius_m;
        let agree: Vec<bool> = norm
            .iter()
            .map(|&d| d >= reference * (1.0 - tol) - 2.0)
            .collect();
        let keep = if self.exclude {
            agree.clone()
        } else {
            vec![true; agree.len()]
        };
        for (w, &k) in keep.iter().enumerate() {
            match (k, self.excluded_since[w]) {
                (false, None) => self.excluded_since[w] = Some(t_ns),
                (true, Some(since)) => {
                    self.excluded_since[w] = None;
                    ended.push(Exclusion {
                        wheel: w,
                        from_ns: since.min(t_ns),
                        to_ns: since.max(t_ns),
                    });
                }
                _ => {}
            }
        }
        let used: Vec<f64> = norm
            .iter()
            .zip(&keep)
            .filter(|(_, k)| **k)
            .map(|(d, _)| *d)
            .collect();
        let n = used.len().max(1) as f64;
        let ds_ticks = used.iter().sum::<f64>() / n;
        // Learn the relative scales where the wheels roll equal paths.
        if agree.iter().all(|k| *k)
            && inc.len() > 1
            && self.prev_reference >= LEARN_MIN_TICKS as f64
            && reference > 0.0
            && curvature < LEARN_MAX_CURVATURE_PER_M
        {
            let mean = inc.iter().sum::<f64>() / inc.len() as f64;
            for (s, d) in self.relative.iter_mut().zip(&inc) {
                *s += LEARN_WEIGHT * (d / mean - *s);
            }
            let m = self.relative.iter().sum::<f64>() / self.relative.len() as f64;
            for s in &mut self.relative {
                *s /= m;
            }
        }
        self.prev_reference = reference;
        self.still_windows = if max_raw == 0.0 {
            self.still_windows + 1
        } else {
            0
        };
        // Quantization: each window's count is off by the difference of two
        // uniform errors of one tick (σ = tick/√6), averaged over the wheels;
        // and, kept apart, 0.2 % of the path for wheel-to-wheel geometry.
        let ds_m = ds_ticks * self.meters_per_tick;
        Some(OdoStep {
            ds_m,
            quantization_sigma_m: self.meters_per_tick / 6f64.sqrt() / n.sqrt(),
            geometry_sigma_m: 0.002 * ds_m,
            hidden_slip_m: (STRAIGHT_TOLERANCE * reference + 2.0) * self.meters_per_tick / n,
            still: self.still_windows >= 2,
            wheels: used.len().max(1),
        })
    }

    /// Ends the pass at `t_ns`: the exclusion episodes still open.
    pub fn finish(&mut self, t_ns: u64) -> Vec<Exclusion> {
        self.excluded_since
            .iter_mut()
            .enumerate()
            .filter_map(|(w, since)| {
                since.take().map(|s| Exclusion {
                    wheel: w,
                    from_ns: s.min(t_ns),
                    to_ns: t_ns.max(s),
                })
            })
            .collect()
    }

    /// The learned relative scales (mean 1).
    pub fn relative_scales(&self) -> &[f64] {
        &self.relative
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TICK: f64 = 0.003;

    /// Feeds windows of 0.1 s at `speed` with per-wheel scales and a slip
    /// factor per window; returns the steps and the exclusions.
    fn run(
        scales: &[f64],
        speed: f64,
        windows: usize,
        slip: impl Fn(usize, usize) -> f64,
        turn_rad: f64,
    ) -> (Vec<OdoStep>, Vec<Exclusion>, WheelCombiner) {
        let c = WheelCombiner::new(100_000_000, TICK, 0.71);
        run_with(c, scales, speed, windows, slip, turn_rad)
    }

    /// `run` with a given combiner.
    fn run_with(
        mut c: WheelCombiner,
        scales: &[f64],
        speed: f64,
        windows: usize,
        slip: impl Fn(usize, usize) -> f64,
        turn_rad: f64,
    ) -> (Vec<OdoStep>, Vec<Exclusion>, WheelCombiner) {
        let mut dist = vec![0.0f64; scales.len()];
        let mut ended = vec![];
        let mut steps = vec![];
        c.feed(0, &vec![0; scales.len()], 0.0, &mut ended);
        for k in 1..=windows {
            for (w, d) in dist.iter_mut().enumerate() {
                *d += speed * 0.1 * (1.0 + scales[w]) * slip(k, w);
            }
            let ticks: Vec<i64> = dist.iter().map(|d| (d / TICK).floor() as i64).collect();
            if let Some(s) = c.feed(k as u64 * 100_000_000, &ticks, turn_rad, &mut ended) {
                steps.push(s);
            }
        }
        ended.extend(c.finish(windows as u64 * 100_000_000));
        (steps, ended, c)
    }

    #[test]
    fn wheels_of_different_scale_are_all_kept_and_learned() {
        // Scales +0.63 %, −0.39 %, +0.46 % (a simulator draw): within the 1 %
        // tolerance of the median, so nobody is left out; after 300 s the
        // learned relative scales match (1 + s_w) / mean to 2e-4 (quantization
        // of 2 ticks in 300 averages 0.9 m windows).
        let scales = [0.0063, -0.0039, 0.0046];
        let (steps, ended, c) = run(&scales, 3.0, 3000, |_, _| 1.0, 0.0);
        assert!(ended.is_empty(), "{ended:?}");
        let mean = scales.iter().map(|s| 1.0 + s).sum::<f64>() / 3.0;
        for (w, s) in c.relative_scales().iter().enumerate() {
            assert!(
                ((1.0 + scales[w]) / mean - s).abs() < 2e-4,
                "wheel {w}: {s}"
            );
        }
        // The mean path is the mean scale times the true path (0.3 m).
        let ds = steps[2000..].iter().map(|s| s.ds_m).sum::<f64>() / 1000.0;
        assert!((ds - 0.3 * mean).abs() < 1e-4, "{ds}");
    }

    /// A slip below the tolerance is kept, and moves the mean by no more
    /// than `hidden_slip_m` says: wheel 0 of three loses 2.5 % at 1.6 m/s
    /// (1.3 ticks a window; with a tick of rounding either way it stays
    /// under the 1 % + 2 ticks, 2.5 ticks, a kept wheel may count short).
    /// The mean's path over the slip falls short of the clean run's by the
    /// slip over three (to the roundings at the two ends, 2 ticks / 3),
    /// within the sum of `hidden_slip_m`; a 10 % slip is left out instead.
    #[test]
    fn a_slip_below_the_tolerance_moves_the_mean_by_at_most_the_hidden_slip() {
        let scales = [0.0, 0.0, 0.0];
        let (clean, _, _) = run(&scales, 1.6, 100, |_, _| 1.0, 0.0);
        let slip = |f: f64| move |k: usize, w: usize| if w == 0 && k > 50 { 1.0 - f } else { 1.0 };
        let (slipped, ended, _) = run(&scales, 1.6, 100, slip(0.025), 0.0);
        assert!(ended.is_empty(), "{ended:?}");
        let path = |s: &[OdoStep]| s[50..].iter().map(|s| s.ds_m).sum::<f64>();
        let lost = path(&clean) - path(&slipped);
        let expected = 0.025 / 3.0 * 1.6 * 0.1 * 50.0;
        assert!(
            (lost - expected).abs() < 2.0 * TICK / 3.0,
            "{lost} vs {expected}"
        );
        let hidden: f64 = slipped[50..].iter().map(|s| s.hidden_slip_m).sum();
        assert!(lost < hidden, "{lost} vs {hidden}");
        let (_, ended, _) = run(&scales, 1.6, 100, slip(0.10), 0.0);
        assert_eq!(ended.len(), 1, "{ended:?}");
    }

    #[test]
    fn a_slipping_wheel_is_left_out_without_moving_the_scale() {
        // Wheel 1 slides 5 % short from window 2000 to 2200 (a speed
        // excursion after a stall): it is left out, and the combined path
        // stays the learned mean scale (within 0.1 %, quantization).
        let scales = [0.0063, -0.0039, 0.0046];
        let (steps, ended, _) = run(
            &scales,
            6.0,
            3000,
            |k, w| {
                if w == 1 && (2000..2200).contains(&k) {
                    0.95
                } else {
                    1.0
                }
            },
            0.0,
        );
        assert_eq!(ended.len(), 1, "{ended:?}");
        assert_eq!(ended[0].wheel, 1);
        let mean = scales.iter().map(|s| 1.0 + s).sum::<f64>() / 3.0;
        for s in &steps[2005..2195] {
            assert!((s.ds_m / (0.6 * mean) - 1.0).abs() < 1e-2, "{s:?}");
        }
        let ds = steps[2005..2195].iter().map(|s| s.ds_m).sum::<f64>() / 190.0;
        assert!((ds / (0.6 * mean) - 1.0).abs() < 1e-3, "{ds}");
    }

    #[test]
    fn a_stuck_wheel_is_left_out_unless_exclusion_is_off() {
        // Wheel 2 stops counting from window 1000 to 1500 (stuck). With
        // exclusion the combined path stays the true one to quantization
        // (two ticks of 0.3 m: 2 %); without it (diagnostics) the mean of three
        // wheels, one of them at zero, reads two thirds of it, and no episode
        // is reported. The relative scales learn nothing from the disagreeing
        // windows either way (they stay at 1 within quantization).
        let stuck = |k: usize, w: usize| {
            if w == 2 && (1000..1500).contains(&k) {
                0.0
            } else {
                1.0
            }
        };
        let (steps, ended, _) = run(&[0.0; 3], 3.0, 2000, stuck, 0.0);
        assert_eq!(ended.len(), 1, "{ended:?}");
        assert_eq!(ended[0].wheel, 2);
        for s in &steps[1005..1495] {
            assert!((s.ds_m / 0.3 - 1.0).abs() < 0.02, "{s:?}");
        }
        let mut c = WheelCombiner::new(100_000_000, TICK, 0.71);
        c.set_exclusion(false);
        let (steps, ended, c) = run_with(c, &[0.0; 3], 3.0, 2000, stuck, 0.0);
        assert!(ended.is_empty(), "{ended:?}");
        for s in &steps[1005..1495] {
            assert!((s.ds_m / 0.2 - 1.0).abs() < 0.03, "{s:?}");
        }
        for r in c.relative_scales() {
            assert!((r - 1.0).abs() < 1e-3, "{r}");
        }
    }

    #[test]
    fn bends_widen_the_tolerance() {
        // In a 3 D elbow (R = 4.26 m, κ R = 0.167 with R_wheel 0.71 m) wheels
        // at 0°, 120°, 240° from the inside roll 0.833, 1.083, 1.083 of the
        // axis path: the inner one is kept when the gyros report the turn,
        // left out when they do not.
        let inner = |_: usize, w: usize| if w == 0 { 0.833 } else { 1.083 };
        let turn = 0.3 / 4.26; // rad over a 0.3 m window
        let (_, ended, _) = run(&[0.0, 0.0, 0.0], 3.0, 100, inner, turn);
        assert!(ended.is_empty(), "{ended:?}");
        let (_, ended, _) = run(&[0.0, 0.0, 0.0], 3.0, 100, inner, 0.0);
        assert_eq!(ended.len(), 1);
    }

    #[test]
    fn standing_still_is_two_empty_windows() {
        let (steps, _, _) = run(&[0.0, 0.0, 0.0], 0.0, 5, |_, _| 1.0, 0.0);
        assert!(!steps[0].still);
        assert!(steps[1..].iter().all(|s| s.still && s.ds_m == 0.0));
    }
}
