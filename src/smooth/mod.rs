//! Merging the forward and backward solutions (mission brief, "Smoothing"):
//! the full navigation parameters of the two closed-loop filters, weighted
//! by their covariances. Pure math.

use nalgebra::{Matrix3, SMatrix, SVector, UnitQuaternion, Vector3};

use crate::earth::{Geodetic, enu_from, geodetic_at_enu};
use crate::ins::NavState;

/// Covariance of the navigation errors (δr ENU m, δv m/s, φ rad).
pub type Cov9 = SMatrix<f64, 9, 9>;

/// Error states the merge combines: the navigation errors (δr ENU m, δv m/s,
/// φ rad), then the odometer's scale error δk (`filter::model::ODO_SCALE`).
pub const MERGE_STATES: usize = 10;
/// Covariance of the [`MERGE_STATES`] merged error states.
pub type CovM = SMatrix<f64, MERGE_STATES, MERGE_STATES>;

/// One filter's solution as the merge takes it: the navigation state, the
/// odometer scale error estimate k̂ and the [`CovM`] of their errors.
#[derive(Clone, Copy, Debug)]
pub struct MergeInput<'a> {
    pub state: &'a NavState,
    pub odo_scale: f64,
    pub cov: &'a CovM,
}

/// Covariance-weighted merge of a forward and a backward solution (the
/// two-filter smoother, Fraser & Potter 1969): K = P_f (P_f + P_b)⁻¹,
/// x_s = x_f ⊕ K (x_b ⊖ x_f), P_s = P_f − K P_f, over the navigation errors
/// and the odometer's scale error ([`MERGE_STATES`]); returns the smoothed
/// navigation state and its 9×9 covariance. The scale is in because each
/// filter's along-track position error is mostly its scale error times the
/// path since its last marker: merged too, the other filter's scale corrects
/// it (the accuracy benchmark's H80 6-26 % lower at 500-6000 m than with the
/// navigation errors alone; BENCHMARKS.md, session 14). The odometer axis
/// misalignments are left out: merged as well, they lowered H80 a little
/// more but gave one run a vertical tail (V95/V80 3.0), their weakly
/// observed prior being counted by both filters. The scale's prior (0.3 %,
/// also in both) is negligible: the markers resolve the scale to ~1e-4.
/// Attitude differences are rotation vectors in the model's phi-angle
/// convention (no Euler angles, so pitch ±90° needs no special case).
pub fn merge(f: MergeInput, b: MergeInput) -> Option<(NavState, Cov9)> {
    let mut d = SVector::<f64, MERGE_STATES>::zeros();
    // Navigation errors are estimate − truth, so x_b ⊖ x_f = δ_b − δ_f.
    d.fixed_rows_mut::<3>(0)
        .copy_from(&enu_from(&f.state.pos, &b.state.pos));
    d.fixed_rows_mut::<3>(3)
        .copy_from(&(b.state.vel_enu_m_s - f.state.vel_enu_m_s));
    // φ_b − φ_f = −log(C_b C_fᵀ) since C_est = (I − [φ×]) C_true.
    d.fixed_rows_mut::<3>(6)
        .copy_from(&-(b.state.att * f.state.att.inverse()).scaled_axis());
    // The odometer's error is truth − estimate (the filter adds its
    // estimate to it), so δ_b − δ_f = est_f − est_b.
    d[9] = f.odo_scale - b.odo_scale;
    let k = f.cov * (f.cov + b.cov).try_inverse()?;
    let kd = k * d;
    let ps = f.cov - k * f.cov;
    let ps: Cov9 = ps.fixed_view::<9, 9>(0, 0).into_owned();
    let ps = 0.5 * (ps + ps.transpose());
    let fs = f.state;
    Some((
        NavState {
            t_ns: fs.t_ns,
            pos: geodetic_at_enu(&fs.pos, &Vector3::new(kd[0], kd[1], kd[2])),
            vel_enu_m_s: fs.vel_enu_m_s + Vector3::new(kd[3], kd[4], kd[5]),
            att: UnitQuaternion::from_scaled_axis(-Vector3::new(kd[6], kd[7], kd[8])) * fs.att,
        },
        ps,
    ))
}

/// A position check of one fix against the two filters' predictions, each
/// taken before it applied that fix: their merge is the smoothed position
/// without the fix (leave-one-out; the seed's accuracy-assessment method).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LeaveOneOut {
    /// Smoothed prediction without the fix, minus the fix: ENU, m.
    pub residual_enu_m: Vector3<f64>,
    /// Covariance of the prediction (ENU, m²), without the fix's own noise.
    pub prediction_cov_m2: Matrix3<f64>,
    /// The fix's own noise covariance (ENU, m²).
    pub noise_cov_m2: Matrix3<f64>,
    /// Normalized residual squared against prediction + fix noise (3 dof).
    pub nis: f64,
}

/// The 80 % level of the solution's error from leave-one-out residuals
/// r = s − e, s the survey and pass-timing noise (independent of the
/// prediction's error e, its mean square `noise_ms_m2` known from its
/// sigmas), in `dims` = 2 (horizontal) or 1 (vertical) dimensions. For a
/// Gaussian error the 80 % level squared is k times the mean square, k =
/// −ln 0.2 = 1.609 in 2-D (χ²₂ at 80 % is 3.219 = 2k) and 1.2816² = 1.642 in
/// 1-D; with E|r|² = E|e|² + E|s|²: e₈₀² = r₈₀² − k E|s|². The residual's
/// level is a quantile, so a blunder among the residuals does not move it
/// (a mean square would); 0 when the noise explains all of it.
pub fn solution_p80(residual_p80_m: f64, noise_ms_m2: f64, dims: usize) -> f64 {
    let k = if dims == 1 {
        1.2816_f64.powi(2)
    } else {
        -(0.2_f64.ln())
    };
    (residual_p80_m.powi(2) - k * noise_ms_m2).max(0.0).sqrt()
}

/// 10-90 % interval of [`solution_p80`] over `draws` bootstrap resamples of
/// the markers (each a residual `residual_m` with its noise variance
/// `noise_var_m2`, in `dims` dimensions): how far one run's estimate can be
/// trusted. With a few dozen markers where the survey noise dominates the
/// residual (500 m spacing) it spans 0 to twice the estimate, so one run's
/// figure is a bound, not a measurement; pooled over runs it agrees with the
/// truth (BENCHMARKS.md, accuracy, session 15). A fixed generator seed keeps
/// the output deterministic; `None` under [`INTERVAL_MIN_MARKERS`] markers,
/// where resampling says nothing.
pub fn solution_p80_interval(
    residual_m: &[f64],
    noise_var_m2: &[f64],
    dims: usize,
    draws: usize,
) -> Option<(f64, f64)> {
    let n = residual_m.len().min(noise_var_m2.len());
    if n < INTERVAL_MIN_MARKERS || draws == 0 {
        return None;
    }
    let mut rng = crate::sim::rng::Rng::from_parts(0x1ea7e, 1);
    let mut est = Vec::with_capacity(draws);
    let mut pick = Vec::with_capacity(n);
    for _ in 0..draws {
        pick.clear();
        let mut noise = 0.0;
        for _ in 0..n {
            let i = rng.below(n);
            pick.push(residual_m[i]);
            noise += noise_var_m2[i];
        }
        pick.sort_by(f64::total_cmp);
        // Nearest rank, as `report::evaluate::Percentiles`.
        let r80 = pick[((0.8 * n as f64).ceil() as usize).clamp(1, n) - 1];
        est.push(solution_p80(r80, noise / n as f64, dims));
    }
    est.sort_by(f64::total_cmp);
    let at = |p: f64| est[((p * draws as f64) as usize).min(draws - 1)];
    Some((at(0.1), at(0.9)))
}

/// Fewest markers [`solution_p80_interval`] resamples: with four, the 80 %
/// level is the largest residual in 59 % of the resamples (1 − 0.8⁴).
pub const INTERVAL_MIN_MARKERS: usize = 5;

/// The noise of a set of leave-one-out residuals: its variances (E, N, U,
/// m²) summed, to take it out of the residuals' 80 % levels with
/// [`solution_p80`].
#[derive(Clone, Copy, Debug, Default)]
pub struct ResidualNoise {
    horizontal_m2: f64,
    vertical_m2: f64,
    count: usize,
}

impl ResidualNoise {
    pub fn add(&mut self, var_enu_m2: &Vector3<f64>) {
        self.horizontal_m2 += var_enu_m2.x + var_enu_m2.y;
        self.vertical_m2 += var_enu_m2.z;
        self.count += 1;
    }

    /// Residuals whose noise was added.
    pub fn count(&self) -> usize {
        self.count
    }

    /// The solution's own H80 and V80 from the residuals' (of the same
    /// markers); 0 and 0 for no markers.
    pub fn solution_p80(&self, residual_h80_m: f64, residual_v80_m: f64) -> (f64, f64) {
        if self.count == 0 {
            return (0.0, 0.0);
        }
        let n = self.count as f64;
        (
            solution_p80(residual_h80_m, self.horizontal_m2 / n, 2),
            solution_p80(residual_v80_m, self.vertical_m2 / n, 1),
        )
    }
}

/// Leave-one-out residual of `fix` (noise covariance `r`, ENU m²) against the
/// forward and the backward predictions, each taken before it applied the
/// fix, merged over the position and the odometer scale error (the states of
/// [`merge`] that carry along-track position: the other filter's scale
/// corrects each one's along-track drift). Velocity and attitude are left
/// out: the two priors are at different IMU samples (each filter applies the
/// pass at its own state time, up to 5 ms apart), and in a U-shaped crossing
/// (0.7 rad/s of pitch rate) that offset is 70σ of attitude, which the
/// ten-state merge turned into a 2.3 m vertical residual of a good marker
/// (BENCHMARKS.md, session 15); the position's offset, v·Δt, is in the
/// fix's along-track noise. With x = (δr, δk): e = fix-relative position
/// of x_f + K (x_b ⊖ x_f), K = P_f (P_f + P_b)⁻¹, P = (P_f − K P_f) over δr,
/// NIS = eᵀ (P + R)⁻¹ e.
pub fn leave_one_out(
    fix: &Geodetic,
    r: &Matrix3<f64>,
    f: MergeInput,
    b: MergeInput,
) -> Option<LeaveOneOut> {
    const IDX: [usize; 4] = [0, 1, 2, 9];
    let pick = |p: &CovM| SMatrix::<f64, 4, 4>::from_fn(|i, j| p[(IDX[i], IDX[j])]);
    let (pf, pb) = (pick(f.cov), pick(b.cov));
    let e_f = enu_from(fix, &f.state.pos);
    let e_b = enu_from(fix, &b.state.pos);
    // As in `merge`: δ_b − δ_f, the odometer's error being truth − estimate.
    let d = SVector::<f64, 4>::new(
        e_b.x - e_f.x,
        e_b.y - e_f.y,
        e_b.z - e_f.z,
        f.odo_scale - b.odo_scale,
    );
    let k = pf * (pf + pb).try_inverse()?;
    let kd = k * d;
    let e = e_f + Vector3::new(kd[0], kd[1], kd[2]);
    let p: Matrix3<f64> = (pf - k * pf).fixed_view::<3, 3>(0, 0).into_owned();
    let p = 0.5 * (p + p.transpose());
    let nis = e.dot(&(p + r).cholesky()?.solve(&e));
    Some(LeaveOneOut {
        residual_enu_m: e,
        prediction_cov_m2: p,
        noise_cov_m2: *r,
        nis,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::earth::Geodetic;
    use crate::earth::attitude::{Euler, quat_from_euler};

    #[test]
    fn the_solution_level_comes_back_from_residuals_with_the_noise_taken_out() {
        // e ~ N(0, 0.05² I2) (the solution), s ~ N(0, 0.10² I2) (survey and
        // timing), r = s − e: the residual's 80 % level is √5 times e's, as at
        // 500 m spacing in the accuracy table.
        let mut rng = crate::sim::rng::Rng::from_parts(7, 99);
        let (n, se, ss) = (20_000, 0.05, 0.10);
        let (mut r, mut e) = (Vec::with_capacity(n), Vec::with_capacity(n));
        for _ in 0..n {
            let (ex, ey) = (se * rng.normal(), se * rng.normal());
            let (rx, ry) = (ss * rng.normal() - ex, ss * rng.normal() - ey);
            e.push(ex.hypot(ey));
            r.push(rx.hypot(ry));
        }
        let p80 = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[(0.8 * v.len() as f64) as usize]
        };
        let (r80, e80) = (p80(&mut r), p80(&mut e));
        let est = solution_p80(r80, 2.0 * ss * ss, 2);
        // The 80 % level of 20 000 draws is good to ~1 %; in the estimate that
        // error is multiplied by E|r|²/E|e|² = 5: 10 % covers it at 2σ.
        assert!((est / e80 - 1.0).abs() < 0.10, "{est} against {e80}");
        assert!(r80 / e80 > 2.0, "the raw residual is no stand-in here");
        // A blunder among the residuals (the quantile does not move).
        r.push(30.0);
        let r80b = p80(&mut r);
        assert!((solution_p80(r80b, 2.0 * ss * ss, 2) / e80 - 1.0).abs() < 0.12);
        // 1-D: 80 % two-sided of N(0, σ²) is 1.2816 σ.
        assert!((solution_p80(1.2816 * 0.5f64.hypot(1.2), 1.44, 1) - 1.2816 * 0.5).abs() < 1e-9);
        // Residuals smaller than the noise explains: no solution error left.
        assert_eq!(solution_p80(0.1, 0.02, 2), 0.0);
    }

    #[test]
    fn one_run_interval_covers_the_truth_and_narrows_with_markers() {
        // As the first test: e ~ N(0, 0.05² I2), s ~ N(0, 0.10² I2). With 34
        // markers (a 20 km run at 500 m) the 10-90 % interval must hold the
        // true e80 (0.05 √(−2 ln 0.2) = 0.0897 m) on most runs; over 200 runs
        // an honest 80 % interval holds it on 160 ± 6 (binomial 1σ), so 140
        // is 3σ below. With 1000 markers it must be at least three times
        // narrower (√(1000/34) = 5.4 for a well-behaved estimator).
        let (se, ss) = (0.05, 0.10);
        let e80 = se * (-2.0 * 0.2f64.ln()).sqrt();
        let mut rng = crate::sim::rng::Rng::from_parts(11, 5);
        let mut draw = |n: usize| -> (Vec<f64>, Vec<f64>) {
            let r = (0..n)
                .map(|_| {
                    let (x, y) = (
                        se * rng.normal() - ss * rng.normal(),
                        se * rng.normal() - ss * rng.normal(),
                    );
                    x.hypot(y)
                })
                .collect();
            (r, vec![2.0 * ss * ss; n])
        };
        let (mut inside, mut width34) = (0, 0.0);
        for _ in 0..200 {
            let (r, v) = draw(34);
            let (lo, hi) = solution_p80_interval(&r, &v, 2, 200).unwrap();
            assert!(lo <= hi);
            inside += usize::from(lo <= e80 && e80 <= hi);
            width34 += (hi - lo) / 200.0;
        }
        assert!(inside >= 140, "{inside} of 200");
        let (r, v) = draw(1000);
        let (lo, hi) = solution_p80_interval(&r, &v, 2, 200).unwrap();
        assert!(hi - lo < width34 / 3.0, "{lo}-{hi} against {width34}");
        assert!(lo <= e80 * 1.1 && hi >= e80 * 0.9, "{lo}-{hi} around {e80}");
        // Deterministic, and too few markers are no interval.
        assert_eq!(solution_p80_interval(&r, &v, 2, 200), Some((lo, hi)));
        assert_eq!(solution_p80_interval(&r[..4], &v[..4], 2, 200), None);
    }

    fn side<'a>(state: &'a NavState, odo_scale: f64, cov: &'a CovM) -> MergeInput<'a> {
        MergeInput {
            state,
            odo_scale,
            cov,
        }
    }

    #[test]
    fn the_merge_is_the_information_weighted_mean_of_the_errors() {
        // Two estimates of one truth with correlated error covariances over
        // all ten states (position tied to the odometer scale, as along
        // track): the merge must equal the information-form combination
        // δ_s = (P_f⁻¹ + P_b⁻¹)⁻¹ (P_f⁻¹ δ_f + P_b⁻¹ δ_b) in the navigation
        // states, which also pins the odometer's sign convention (truth −
        // estimate): with it reversed the east error below is 0.6 mm off, 60
        // times the tolerance.
        let truth = state(5.0, 0.0);
        let k_true = 2e-3;
        let spd = |seed: f64| {
            let a = CovM::from_fn(|i, j| ((i * 7 + j * 3) as f64 * seed).sin());
            a * a.transpose() * 0.01 + CovM::identity() * 1e-4
        };
        let (mut pf, pb) = (spd(0.37), spd(0.61));
        // Forward: its east error correlated with its scale error (ρ = 0.5),
        // as along track.
        pf[(0, 9)] = 0.5 * pf[(9, 9)].sqrt() * pf[(0, 0)].sqrt();
        pf[(9, 0)] = pf[(0, 9)];
        // Errors of decimetres, dm/s, milliradians and 1 % of scale.
        let err = |i: usize, a: f64, b: f64| {
            let x = a * i as f64 + b;
            match i {
                0..6 => 0.1 * x,
                6..9 => 1e-3 * x,
                _ => 1e-2 * x,
            }
        };
        let df = SVector::<f64, 10>::from_fn(|i, _| err(i, 1.0, -5.0));
        let db = SVector::<f64, 10>::from_fn(|i, _| err(i, -0.7, 3.0));
        let est = |d: &SVector<f64, 10>| {
            let s = NavState {
                pos: geodetic_at_enu(&truth.pos, &Vector3::new(d[0], d[1], d[2])),
                vel_enu_m_s: truth.vel_enu_m_s + Vector3::new(d[3], d[4], d[5]),
                att: UnitQuaternion::from_scaled_axis(-Vector3::new(d[6], d[7], d[8])) * truth.att,
                ..truth
            };
            (s, k_true - d[9])
        };
        let ((sf, of), (sb, ob)) = (est(&df), est(&db));
        let (s, ps) = merge(side(&sf, of, &pf), side(&sb, ob, &pb)).unwrap();
        let (fi, bi) = (pf.try_inverse().unwrap(), pb.try_inverse().unwrap());
        let p_s = (fi + bi).try_inverse().unwrap();
        let ds = p_s * (fi * df + bi * db);
        let got = enu_from(&truth.pos, &s.pos);
        let want = Vector3::from(ds.fixed_rows::<3>(0));
        // Attitude errors of ≤ 7 mrad make the rotation-vector algebra differ
        // from the linear combination in the second order only (~1e-5 of it).
        assert!((got - want).norm() < 1e-5, "{got:?} vs {want:?}");
        assert!((ps - p_s.fixed_view::<9, 9>(0, 0)).norm() < 1e-9);
    }

    fn state(pitch_deg: f64, east_m: f64) -> NavState {
        let o = Geodetic::from_deg(52.0, 48.0, 100.0);
        NavState {
            t_ns: 7,
            pos: geodetic_at_enu(&o, &Vector3::new(east_m, 0.0, 0.0)),
            vel_enu_m_s: Vector3::new(0.0, 0.0, 3.0),
            att: quat_from_euler(&Euler {
                heading_rad: 1.0,
                pitch_rad: pitch_deg.to_radians(),
                roll_rad: 0.3,
            }),
        }
    }

    #[test]
    fn equal_covariances_give_the_midpoint_even_at_vertical_pitch() {
        // Pitch 90 deg (the U-shaped crossing): Euler angles degenerate, the merge
        // of two attitudes 0.2 deg apart must still land halfway, with no NaN.
        let f = state(90.0, 0.0);
        let mut b = state(90.0, 2.0);
        b.att =
            UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.2f64.to_radians(), 0.0)) * f.att;
        let p = CovM::identity() * 0.01;
        let (s, ps) = merge(side(&f, 0.0, &p), side(&b, 0.0, &p)).unwrap();
        let d = enu_from(&f.pos, &s.pos);
        assert!((d.x - 1.0).abs() < 1e-6 && d.y.abs() < 1e-6, "{d:?}");
        let half = f.att.rotation_to(&s.att).angle().to_degrees();
        assert!((half - 0.1).abs() < 1e-6, "{half}");
        // Two independent equal estimates halve the variance.
        assert!((ps[(0, 0)] - 0.005).abs() < 1e-12);
        assert!(s.att.quaternion().coords.iter().all(|x| x.is_finite()));
    }

    #[test]
    fn the_more_certain_solution_wins() {
        let f = state(10.0, 0.0);
        let b = state(10.0, 1.0);
        let (s, _) = merge(
            side(&f, 0.0, &(CovM::identity() * 1e-6)),
            side(&b, 0.0, &(CovM::identity() * 1.0)),
        )
        .unwrap();
        assert!(enu_from(&f.pos, &s.pos).norm() < 1e-5);
    }

    #[test]
    fn leave_one_out_weights_the_two_predictions() {
        // Forward 1 m east of the fix with σ 1 m, backward 1 m west with σ
        // 0.5 m: the merge is e = 1 + (1/1.25)(−2) = −0.6 m east, its
        // variance 1 − 1/1.25 = 0.2 m²; with R = 0.04 m² the NIS is
        // 0.36 / 0.24 = 1.5 (exact arithmetic; 1e-6 covers the ENU
        // conversion of metre offsets).
        let fix = Geodetic::from_deg(52.0, 48.0, 100.0);
        let at = |east_m: f64| NavState {
            pos: geodetic_at_enu(&fix, &Vector3::new(east_m, 0.0, 0.0)),
            ..state(5.0, 0.0)
        };
        let (x_f, x_b) = (at(1.0), at(-1.0));
        let p_f = CovM::identity();
        let p_b = CovM::identity() * 0.25;
        let r = Matrix3::identity() * 0.04;
        let l = leave_one_out(&fix, &r, side(&x_f, 0.0, &p_f), side(&x_b, 0.0, &p_b)).unwrap();
        assert!((l.residual_enu_m - Vector3::new(-0.6, 0.0, 0.0)).norm() < 1e-6);
        assert!((l.prediction_cov_m2[(0, 0)] - 0.2).abs() < 1e-9);
        assert!((l.prediction_cov_m2[(1, 1)] - 0.2).abs() < 1e-9);
        assert!((l.nis - 1.5).abs() < 1e-5);
        // Through the odometer scale: the forward east error tied to its scale
        // error (ρ = 0.9), the backward's scale better known and 1 % away from
        // the forward's. The scale difference moves the east estimate through
        // the forward's east-scale correlation, so the residual differs from
        // the position-only merge's (−0.6 m); the ten-state information form
        // gives it.
        let mut pf = CovM::identity();
        pf[(9, 9)] = 1e-4;
        pf[(0, 9)] = 0.9 * 1e-2;
        pf[(9, 0)] = pf[(0, 9)];
        let mut pb = CovM::identity() * 0.25;
        pb[(9, 9)] = 1e-6;
        let l = leave_one_out(&fix, &r, side(&x_f, 0.0, &pf), side(&x_b, 1e-2, &pb)).unwrap();
        let (fi, bi) = (pf.try_inverse().unwrap(), pb.try_inverse().unwrap());
        let mut df = SVector::<f64, 10>::zeros();
        df[0] = 1.0;
        let mut db = SVector::<f64, 10>::zeros();
        db[0] = -1.0;
        // δ = truth − estimate for the scale: truth 0, estimates 0 and 1e-2.
        db[9] = -1e-2;
        let ds = (fi + bi).try_inverse().unwrap() * (fi * df + bi * db);
        assert!(
            (l.residual_enu_m.x - ds[0]).abs() < 1e-6,
            "{} vs {}",
            l.residual_enu_m.x,
            ds[0]
        );
        assert!(
            (l.residual_enu_m.x + 0.6).abs() > 0.05,
            "the scale must matter here"
        );
        // The two priors 5 ms apart in a U-shaped crossing: pitch 0.2° apart
        // against 8" of attitude σ, the attitude correlated with the vertical
        // position, ρ = +0.5 forward and −0.5 backward (as the two filters had
        // it at that marker). The residual must not move (the ten-state merge
        // moved it by metres, treating the offset as error).
        let mut b_rot = x_b;
        b_rot.att =
            UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.2f64.to_radians(), 0.0)) * x_b.att;
        let mut pf = CovM::identity() * 0.01;
        let mut pb = pf;
        for (p, rho) in [(&mut pf, 0.5), (&mut pb, -0.5)] {
            for i in 6..9 {
                p[(i, i)] = 4e-5f64.powi(2);
                p[(2, i)] = rho * 0.1 * 4e-5;
                p[(i, 2)] = p[(2, i)];
            }
        }
        let same = leave_one_out(&fix, &r, side(&x_f, 0.0, &pf), side(&x_b, 0.0, &pb)).unwrap();
        let turned = leave_one_out(&fix, &r, side(&x_f, 0.0, &pf), side(&b_rot, 0.0, &pb)).unwrap();
        assert!(
            (same.residual_enu_m - turned.residual_enu_m).norm() < 1e-9,
            "{:?} vs {:?}",
            same.residual_enu_m,
            turned.residual_enu_m
        );
        let (ten, _) = merge(side(&x_f, 0.0, &pf), side(&b_rot, 0.0, &pb)).unwrap();
        let moved = (enu_from(&fix, &ten.pos) - same.residual_enu_m).norm();
        assert!(moved > 0.1, "the ten-state merge would move it {moved} m");
    }
}
