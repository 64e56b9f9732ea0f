//! Marker verification (pure, no I/O): do the surveyed coordinates of the
//! passed markers agree with the path the odometer and the gyros measured
//! between them?
//!
//! # Inputs
//! For each recorded pass ([`PassObs`]): the pass time, the odometer path
//! length at that time (combined wheels, `odometer::combine_wheels`), the
//! odometric displacement from the launch point — the odometer path
//! integrated along the body x axis, whose direction comes from the gyros
//! (strapdown attitude relative to the Earth, started from the basic
//! alignment) — resolved in the ENU frame at `launch_start`, the speed at the
//! pass and the accumulated turning of the body x axis. The displacement
//! between two passes is the odometer's estimate of their chord: the pipe's
//! curvature (arc vs chord) and height change are in it.
//!
//! # Method
//! 1. Consecutive passed markers form pairs. The odometer's common scale
//!    error (`k`, the same for every pair: per-wheel scale errors are
//!    constant) is the median over the pairs of |o|/|s| − 1 (odometric chord
//!    `o`, surveyed chord `s`), with three pairs or more (its 1σ, 1.2533 σ/√N,
//!    enters every pair; with fewer pairs k = 0 and the sensor class, 0.3 %,
//!    is its 1σ); the common heading offset of the odometric
//!    frame (initial heading from the launch-trap baseline, ~1°) is the median
//!    of the chords' heading differences. Both medians are robust to a
//!    minority of bad pairs.
//! 2. The Earth-rate term of the heading offset is taken out exactly (see
//!    the error model). What is left of the odometric frame's error is a
//!    small, slow rotation (levelling error, gyro bias drift), fitted as
//!    ρ(t) = ρ0 + ρ1 (t − t_ref) (small angles; iteratively reweighted least
//!    squares, Huber then Tukey, with a prior) on all the chords of the chain
//!    that do not involve the markers under test.
//! 3. Pair test: residual e = s − (I + [ρ×]) o/(1 + k) with covariance
//!    S = Σ_survey(i) + Σ_survey(j) + Σ_odometer + rotation-fit term;
//!    χ² = eᵀS⁻¹e with 3 degrees of freedom. The along-chord component is the
//!    classical distance check (odometer chord vs survey distance); the cross
//!    components see a marker shifted sideways, which a distance check cannot
//!    (a 2 m sideways shift changes a 1 km chord by 2 mm).
//! 4. Suspects (iterative data snooping): every marker of the chain is
//!    predicted from its neighbours (from the previous marker along the
//!    odometric chord, and back from the next one), leaving itself out; the
//!    marker with the largest χ² above the threshold is suspect, is removed
//!    (its neighbours now form one pair, A→C skipping B), and the search
//!    repeats until the chain is consistent. A single shifted marker is found
//!    first because its own χ² carries the whole shift while its neighbours
//!    see half of it; two swapped neighbours are found one after the other.
//!
//! The threshold is χ²(3 dof) at a false-alarm probability of 10⁻³: 16.27.
//!
//! # Error model (1σ)
//! * survey: the survey's horizontal and vertical sigmas of each point;
//! * pass time: `pass_time_sigma_s` × the speed at the pass, along the chord;
//! * odometer: `scale_sigma` × path length along the chord (what the common
//!   median scale cannot take out: a wheel left out for a stretch changes the
//!   mean of three wheels with 0.3 % scale errors by ~0.12 % of that
//!   stretch, src/sim/errors.rs class), plus `slip_sigma_m_per_rad` per
//!   radian of turning (slips in bends: up to 1 m of one of three wheels in a
//!   90° bend), plus a floor;
//! * direction: `direction_sigma_rad` × chord length across it (what the
//!   linear drift model leaves).

use std::collections::{BTreeMap, BTreeSet};

use nalgebra::{Matrix3, Matrix6, SMatrix, Vector3, Vector6};

use super::survey::{MarkerKind, Survey};
use crate::earth::attitude::wrap_pi;
use crate::earth::{Geodetic, earth_rate_enu_rad_s, enu_from};

/// χ²(3 dof) at a false-alarm probability of 10⁻³.
pub const CHI2_3DOF_1E3: f64 = 16.266;

/// One recorded marker pass with what the odometer and gyros say at its time.
#[derive(Clone, Debug, PartialEq)]
pub struct PassObs {
    pub id: String,
    pub t_ns: u64,
    /// Odometer path length from the start of the run, m.
    pub path_m: f64,
    /// Odometric displacement from the launch point, launch ENU frame, m.
    pub disp_enu_m: Vector3<f64>,
    /// Speed at the pass from the odometer, m/s.
    pub speed_m_s: f64,
    /// Accumulated direction change of the body x axis, rad.
    pub turn_rad: f64,
}

/// Error model and test threshold.
#[derive(Clone, Debug, serde::Serialize)]
pub struct CheckConfig {
    /// 1σ of a recorded pass time, s.
    pub pass_time_sigma_s: f64,
    /// 1σ relative odometer scale variation left after the common scale, per pair.
    pub scale_sigma: f64,
    /// 1σ of the odometer scale when fewer than three pairs cannot estimate it.
    pub scale_prior: f64,
    /// 1σ odometer slip per radian of turning between the passes, m/rad.
    pub slip_sigma_m_per_rad: f64,
    /// 1σ along-chord floor, m.
    pub along_floor_m: f64,
    /// 1σ direction error of a chord after the rotation fit, rad.
    pub direction_sigma_rad: f64,
    /// Prior 1σ of the rotation offset after the common heading, rad.
    pub rotation_prior_rad: f64,
    /// Prior 1σ of the rotation rate, rad/s.
    pub rotation_rate_prior_rad_s: f64,
    /// Huber threshold of the rotation fit's first iterations, Mahalanobis units.
    pub huber_k: f64,
    /// Tukey bisquare cut-off of its later iterations, Mahalanobis units.
    pub tukey_c: f64,
    /// χ² (3 dof) above which a pair or marker is inconsistent.
    pub chi2_threshold: f64,
}

impl Default for CheckConfig {
    fn default() -> Self {
        Self {
            pass_time_sigma_s: 0.05,
            // 0.12 % over a 200 m wheel exclusion is 0.25 m; 2e-4 of a 1 km pair is 0.2 m.
            scale_sigma: 2.0e-4,
            // Per-wheel scale class 0.3 % (src/sim/errors.rs).
            scale_prior: 3.0e-3,
            // Up to 1 m of one of three wheels in a 90° (1.57 rad) bend: ≤ 0.21 m/rad.
            slip_sigma_m_per_rad: 0.15,
            along_floor_m: 0.05,
            // What the linear drift model leaves (Gauss-Markov gyro drift, 0.01 deg/h
            // over 1 h: 5e-5 rad) and the odometer/IMU axis alignment: ~1e-4 rad.
            direction_sigma_rad: 1.0e-4,
            // The common heading is removed first; what is left is the levelling error.
            rotation_prior_rad: 0.01,
            // Gyro bias class 0.05 deg/h = 2.4e-7 rad/s (src/sim/errors.rs), plus
            // what is left of the warm-up transient.
            rotation_rate_prior_rad_s: 5.0e-7,
            // A good chord has a Mahalanobis length ~√3 (3 dof); beyond 6 it is
            // a blunder (χ² 36 against the threshold 16.3) and gets no weight.
            huber_k: 3.0,
            tukey_c: 6.0,
            chi2_threshold: CHI2_3DOF_1E3,
        }
    }
}

/// A pass that cannot take part in the check.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct PassIssue {
    pub id: String,
    pub t_ns: u64,
    pub reason: String,
}

/// One pair of consecutive passed markers.
#[derive(Clone, Debug, serde::Serialize)]
pub struct PairCheck {
    pub from: String,
    pub to: String,
    pub from_t_ns: u64,
    pub to_t_ns: u64,
    /// Odometer path length between the passes (combined wheels, raw scale), m.
    pub odometer_path_m: f64,
    /// Odometric chord (curvature and height change in it), common scale removed, m.
    pub odometer_chord_m: f64,
    /// Distance between the surveyed coordinates, m.
    pub survey_m: f64,
    /// odometer_chord_m − survey_m.
    pub difference_m: f64,
    /// 1σ of the difference, m.
    pub sigma_m: f64,
    /// difference_m / sigma_m.
    pub normalized: f64,
    /// Horizontal residual across the chord (survey − odometer, left positive), m.
    pub cross_m: f64,
    pub cross_sigma_m: f64,
    /// Vertical residual (survey − odometer), m.
    pub vertical_m: f64,
    pub vertical_sigma_m: f64,
    /// Path length / chord − 1 from the odometer: how curved the section is.
    pub arc_excess: f64,
    /// Direction change of the tool axis between the passes, deg.
    pub turn_deg: f64,
    pub chi2: f64,
    pub consistent: bool,
}

/// The leave-one-out test of one marker.
#[derive(Clone, Debug, serde::Serialize)]
pub struct MarkerCheck {
    pub id: String,
    pub kind: MarkerKind,
    pub t_ns: u64,
    /// Survey minus prediction from the neighbours, along / across (left) / up, m.
    pub residual_along_m: f64,
    pub residual_cross_m: f64,
    pub residual_up_m: f64,
    pub sigma_along_m: f64,
    pub sigma_cross_m: f64,
    pub sigma_up_m: f64,
    pub chi2: f64,
    /// Neighbours the prediction came from.
    pub neighbours: Vec<String>,
    /// `consistent`, `suspect`, or `unresolved` (two markers only: cannot tell which).
    pub verdict: String,
    /// For a suspect: χ² of the pair of its neighbours once it is left out.
    pub chi2_without: Option<f64>,
}

/// The whole verification.
#[derive(Clone, Debug, serde::Serialize)]
pub struct CheckReport {
    /// Odometer scale error estimated from the pairs (median), dimensionless
    /// (0 with fewer than three pairs).
    pub odometer_scale: f64,
    /// Its 1σ.
    pub odometer_scale_sigma: f64,
    /// Heading offset of the odometric frame (median), deg.
    pub heading_offset_deg: f64,
    pub chi2_threshold: f64,
    pub pairs: Vec<PairCheck>,
    /// Markers in pass order, with their verdicts.
    pub markers: Vec<MarkerCheck>,
    /// Ids of the suspects in the order they were found.
    pub suspects: Vec<String>,
    /// Pairs that stay inconsistent and could not be resolved to one marker.
    pub unresolved: Vec<String>,
    /// Passes whose id is not in the survey.
    pub unknown_passes: Vec<PassIssue>,
    /// Passes of an id passed more than once (all left out: which one is right is unknown).
    pub repeated_passes: Vec<PassIssue>,
    /// Survey points never passed (launch_start is never passed by definition and not listed).
    pub never_passed: Vec<String>,
    pub config: CheckConfig,
}

/// A usable pass: observation and survey point in the launch ENU frame.
#[derive(Clone, Debug)]
struct Node {
    obs: PassObs,
    kind: MarkerKind,
    p_enu_m: Vector3<f64>,
    /// Survey covariance, ENU, m².
    cov: Matrix3<f64>,
}

/// A chord between two nodes: odometric (corrected) and surveyed.
#[derive(Clone, Debug)]
struct Chord {
    o: Vector3<f64>,
    s: Vector3<f64>,
    /// Odometer-side covariance, m².
    cov_o: Matrix3<f64>,
    t_mid_s: f64,
}

fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    })
}

/// Unit vectors along, across (horizontal, left) and up-ish (completing the
/// right-handed set) for a chord direction.
fn chord_frame(d: &Vector3<f64>) -> [Vector3<f64>; 3] {
    let u = d.try_normalize(1e-9).unwrap_or_else(Vector3::x);
    let l = Vector3::z()
        .cross(&u)
        .try_normalize(1e-9)
        .unwrap_or_else(Vector3::y);
    let w = u.cross(&l);
    [u, l, w]
}

fn component_sigma(cov: &Matrix3<f64>, dir: &Vector3<f64>) -> f64 {
    (dir.transpose() * cov * dir)[(0, 0)].max(0.0).sqrt()
}

fn chi2(e: &Vector3<f64>, s: &Matrix3<f64>) -> f64 {
    match s.cholesky() {
        Some(c) => e.dot(&c.solve(e)),
        None => f64::INFINITY,
    }
}

/// The fitted residual rotation of the odometric frame.
struct Rot {
    /// ρ0 (rad) and ρ1 (rad/ks).
    rho: Vector6<f64>,
    cov: Matrix6<f64>,
    t_ref_s: f64,
}

/// ∂(s − R o)/∂(ρ0, ρ1) for R = I + [(ρ0 + τ ρ1)×]: s − R o = s − o + [o×](ρ0 + τ ρ1).
fn rot_jacobian(o: &Vector3<f64>, tau: f64) -> SMatrix<f64, 3, 6> {
    let mut h = SMatrix::<f64, 3, 6>::zeros();
    let so = -skew(o);
    h.fixed_view_mut::<3, 3>(0, 0).copy_from(&so);
    h.fixed_view_mut::<3, 3>(0, 3).copy_from(&(so * tau));
    h
}

struct Checker<'a> {
    nodes: Vec<Node>,
    cfg: &'a CheckConfig,
    scale: f64,
    /// 1σ of the common scale estimate.
    scale_sigma_est: f64,
    heading_rad: f64,
    /// Earth rate in the launch ENU frame, rad/s.
    omega_ie: Vector3<f64>,
    /// Time the attitude propagation started, s.
    aligned_at_s: f64,
}

impl Checker<'_> {
    fn rotate(&self, v: &Vector3<f64>) -> Vector3<f64> {
        let (s, c) = self.heading_rad.sin_cos();
        Vector3::new(c * v.x - s * v.y, s * v.x + c * v.y, v.z)
    }

    /// The chord from node `i` to node `j`, common scale and heading removed.
    fn chord(&self, i: usize, j: usize) -> Chord {
        let (a, b) = (&self.nodes[i], &self.nodes[j]);
        let t_mid_s = 0.5 * (a.obs.t_ns as f64 + b.obs.t_ns as f64) * 1e-9;
        let o = self.rotate(&(b.obs.disp_enu_m - a.obs.disp_enu_m)) / (1.0 + self.scale);
        // The attitude was propagated with the Earth rate resolved in a frame
        // off by the heading offset h: the frame turns at (I − R_z(h)) ω_ie
        // (exact to first order; ~1e-6 rad/s for h = 1°). Undo it at the
        // chord's mid time (exact for a straight chord: the error is linear in time).
        let (sh, ch) = self.heading_rad.sin_cos();
        let rz_w = Vector3::new(
            ch * self.omega_ie.x - sh * self.omega_ie.y,
            sh * self.omega_ie.x + ch * self.omega_ie.y,
            self.omega_ie.z,
        );
        let drift = (self.omega_ie - rz_w) * (t_mid_s - self.aligned_at_s);
        let o = o - drift.cross(&o);
        let s = b.p_enu_m - a.p_enu_m;
        let c = self.cfg;
        let path = (b.obs.path_m - a.obs.path_m).abs();
        let turn = (b.obs.turn_rad - a.obs.turn_rad).abs();
        let var_along = (c.pass_time_sigma_s * a.obs.speed_m_s).powi(2)
            + (c.pass_time_sigma_s * b.obs.speed_m_s).powi(2)
            + (c.scale_sigma * path).powi(2)
            + (self.scale_sigma_est * path).powi(2)
            + (c.slip_sigma_m_per_rad * turn).powi(2)
            + c.along_floor_m.powi(2);
        let var_cross = (c.direction_sigma_rad * o.norm()).powi(2) + c.along_floor_m.powi(2);
        let u = o.try_normalize(1e-9).unwrap_or_else(Vector3::x);
        let cov_o = Matrix3::identity() * var_cross + u * u.transpose() * (var_along - var_cross);
        Chord {
            o,
            s,
            cov_o,
            t_mid_s,
        }
    }

    /// The residual rotation of the odometric frame, ρ0 + ρ1 τ (τ in ks from
    /// the chain's mean pair time), fitted on the consecutive chords of
    /// `chain` that do not touch the markers of `exclude` (those under test) by iteratively reweighted least squares (Huber weights beyond
    /// `huber_k`, then Tukey's bisquare to `tukey_c`, Mahalanobis units) with the prior of the config, so a
    /// minority of bad chords cannot pull it.
    fn fit_rotation(&self, chain: &[usize], exclude: &[usize]) -> Rot {
        let c = self.cfg;
        let chords: Vec<(Chord, Matrix3<f64>)> = chain
            .windows(2)
            .filter(|w| !exclude.contains(&w[0]) && !exclude.contains(&w[1]))
            .map(|w| {
                (
                    self.chord(w[0], w[1]),
                    self.nodes[w[0]].cov + self.nodes[w[1]].cov,
                )
            })
            .collect();
        let t_ref_s = if chords.is_empty() {
            0.0
        } else {
            chords.iter().map(|(ch, _)| ch.t_mid_s).sum::<f64>() / chords.len() as f64
        };
        let mut prior = Matrix6::zeros();
        for k in 0..3 {
            prior[(k, k)] = c.rotation_prior_rad.powi(-2);
            prior[(k + 3, k + 3)] = (c.rotation_rate_prior_rad_s * 1e3).powi(-2);
        }
        let mut rot = Rot {
            rho: Vector6::zeros(),
            cov: prior.try_inverse().unwrap_or_else(Matrix6::zeros),
            t_ref_s,
        };
        let mut weights = vec![1.0; chords.len()];
        for iter in 0..20 {
            let mut n = prior;
            let mut b = Vector6::zeros();
            for ((ch, cov_s), w) in chords.iter().zip(&weights) {
                let Some(inv) = (ch.cov_o + cov_s).try_inverse() else {
                    continue;
                };
                let h = rot_jacobian(&ch.o, (ch.t_mid_s - t_ref_s) * 1e-3);
                // s − o = −[o×] ρ0 − τ [o×] ρ1 + noise.
                n += h.transpose() * inv * h * *w;
                b += h.transpose() * inv * (ch.s - ch.o) * *w;
            }
            let Some(cov) = n.try_inverse() else { break };
            rot = Rot {
                rho: cov * b,
                cov,
                t_ref_s,
            };
            let new: Vec<f64> = chords
                .iter()
                .map(|(ch, cov_s)| {
                    let (pred, cov_p) = self.rotated(ch, &rot);
                    let d = chi2(&(ch.s - pred), &(cov_p + cov_s)).sqrt();
                    if iter < 4 {
                        // Huber from the start (convex: a unique fit)...
                        if d > c.huber_k { c.huber_k / d } else { 1.0 }
                    } else {
                        // ...then Tukey's bisquare, which gives a bad chord no weight.
                        let r = d / c.tukey_c;
                        if r < 1.0 { (1.0 - r * r).powi(2) } else { 0.0 }
                    }
                })
                .collect();
            let done = iter >= 4 && new.iter().zip(&weights).all(|(a, b)| (a - b).abs() < 1e-6);
            weights = new;
            if done {
                break;
            }
        }
        rot
    }

    /// The chord with the fitted rotation applied: predicted odometric vector
    /// and its covariance (odometer + rotation fit), m².
    fn rotated(&self, ch: &Chord, rot: &Rot) -> (Vector3<f64>, Matrix3<f64>) {
        let tau = (ch.t_mid_s - rot.t_ref_s) * 1e-3;
        let r = rot.rho.fixed_rows::<3>(0) + rot.rho.fixed_rows::<3>(3) * tau;
        let pred = ch.o + r.cross(&ch.o);
        let g = rot_jacobian(&ch.o, tau);
        // The prediction moves by −g·δρ for a rotation error δρ.
        (pred, ch.cov_o + g * rot.cov * g.transpose())
    }

    /// Pair test of chain positions `m` → `m + 1`.
    fn pair(&self, chain: &[usize], m: usize) -> PairCheck {
        let (i, j) = (chain[m], chain[m + 1]);
        let ch = self.chord(i, j);
        let (a, b) = (&self.nodes[i], &self.nodes[j]);
        let rot = &self.fit_rotation(chain, &[i, j]);
        let (pred, cov_pred) = self.rotated(&ch, rot);
        let e = ch.s - pred;
        let s_cov = cov_pred + a.cov + b.cov;
        let [u, l, w] = chord_frame(&ch.s);
        let chord_m = ch.o.norm();
        let survey_m = ch.s.norm();
        let sigma_m = component_sigma(&s_cov, &u);
        let path_m = (b.obs.path_m - a.obs.path_m).abs();
        let raw_chord = (b.obs.disp_enu_m - a.obs.disp_enu_m).norm();
        let c2 = chi2(&e, &s_cov);
        PairCheck {
            from: a.obs.id.clone(),
            to: b.obs.id.clone(),
            from_t_ns: a.obs.t_ns,
            to_t_ns: b.obs.t_ns,
            odometer_path_m: path_m,
            odometer_chord_m: chord_m,
            survey_m,
            difference_m: chord_m - survey_m,
            sigma_m,
            normalized: (chord_m - survey_m) / sigma_m,
            cross_m: e.dot(&l),
            cross_sigma_m: component_sigma(&s_cov, &l),
            vertical_m: e.dot(&w),
            vertical_sigma_m: component_sigma(&s_cov, &w),
            arc_excess: if raw_chord > 0.0 {
                path_m / raw_chord - 1.0
            } else {
                0.0
            },
            turn_deg: (b.obs.turn_rad - a.obs.turn_rad).abs().to_degrees(),
            chi2: c2,
            consistent: c2 <= self.cfg.chi2_threshold,
        }
    }

    /// Leave-one-out test of chain position `pos` from its neighbours in `chain`.
    fn leave_one_out(&self, chain: &[usize], pos: usize) -> Option<MarkerCheck> {
        let b = chain[pos];
        let node = &self.nodes[b];
        let rot = &self.fit_rotation(chain, &[b]);
        let mut preds: Vec<(Vector3<f64>, Matrix3<f64>)> = vec![];
        let mut neighbours = vec![];
        if pos > 0 {
            let a = chain[pos - 1];
            let (o, cov) = self.rotated(&self.chord(a, b), rot);
            preds.push((self.nodes[a].p_enu_m + o, cov + self.nodes[a].cov));
            neighbours.push(self.nodes[a].obs.id.clone());
        }
        if pos + 1 < chain.len() {
            let c = chain[pos + 1];
            let (o, cov) = self.rotated(&self.chord(b, c), rot);
            preds.push((self.nodes[c].p_enu_m - o, cov + self.nodes[c].cov));
            neighbours.push(self.nodes[c].obs.id.clone());
        }
        // Inverse-variance combination of the predictions.
        let mut info = Matrix3::zeros();
        let mut acc = Vector3::zeros();
        for (x, p) in &preds {
            let pi = p.try_inverse()?;
            info += pi;
            acc += pi * x;
        }
        let p = info.try_inverse()?;
        let x = p * acc;
        let e = node.p_enu_m - x;
        let s = p + node.cov;
        let dir = if preds.len() == 2 {
            self.nodes[chain[pos + 1]].p_enu_m - self.nodes[chain[pos - 1]].p_enu_m
        } else if pos > 0 {
            node.p_enu_m - self.nodes[chain[pos - 1]].p_enu_m
        } else {
            self.nodes[chain[pos + 1]].p_enu_m - node.p_enu_m
        };
        let [u, l, w] = chord_frame(&dir);
        Some(MarkerCheck {
            id: node.obs.id.clone(),
            kind: node.kind,
            t_ns: node.obs.t_ns,
            residual_along_m: e.dot(&u),
            residual_cross_m: e.dot(&l),
            residual_up_m: e.dot(&w),
            sigma_along_m: component_sigma(&s, &u),
            sigma_cross_m: component_sigma(&s, &l),
            sigma_up_m: component_sigma(&s, &w),
            chi2: chi2(&e, &s),
            neighbours,
            verdict: "consistent".into(),
            chi2_without: None,
        })
    }
}

/// Verifies the survey against the passes. `origin` is the origin of the
/// frame the displacements are in (the launch_start point); `aligned_at_ns`
/// the time the attitude propagation started there.
pub fn check_markers(
    passes: &[PassObs],
    survey: &Survey,
    origin: &Geodetic,
    aligned_at_ns: u64,
    cfg: &CheckConfig,
) -> CheckReport {
    let mut sorted: Vec<&PassObs> = passes.iter().collect();
    sorted.sort_by_key(|p| p.t_ns);
    let mut count: BTreeMap<&str, usize> = BTreeMap::new();
    for p in &sorted {
        *count.entry(p.id.as_str()).or_default() += 1;
    }
    let mut unknown_passes = vec![];
    let mut repeated_passes = vec![];
    let mut nodes = vec![];
    for p in &sorted {
        let Some(m) = survey.get(&p.id) else {
            unknown_passes.push(PassIssue {
                id: p.id.clone(),
                t_ns: p.t_ns,
                reason: "id not in the survey".into(),
            });
            continue;
        };
        if count[p.id.as_str()] > 1 {
            repeated_passes.push(PassIssue {
                id: p.id.clone(),
                t_ns: p.t_ns,
                reason: format!(
                    "passed {} times; none of its passes is used",
                    count[p.id.as_str()]
                ),
            });
            continue;
        }
        let g = Geodetic::from_deg(m.latitude_deg, m.longitude_deg, m.height_m);
        nodes.push(Node {
            obs: (*p).clone(),
            kind: m.kind,
            p_enu_m: enu_from(origin, &g),
            cov: Matrix3::from_diagonal(&Vector3::new(
                m.sigma_horizontal_m.powi(2),
                m.sigma_horizontal_m.powi(2),
                m.sigma_vertical_m.powi(2),
            )),
        });
    }
    let passed: BTreeSet<&str> = sorted.iter().map(|p| p.id.as_str()).collect();
    let never_passed = survey
        .markers
        .iter()
        .filter(|m| m.kind != MarkerKind::LaunchStart && !passed.contains(m.id.as_str()))
        .map(|m| m.id.clone())
        .collect();

    // Common scale and heading from the consecutive pairs (medians).
    let mut ratios = vec![];
    let mut ratio_sigmas = vec![];
    let mut dheads = vec![];
    for w in nodes.windows(2) {
        let o = w[1].obs.disp_enu_m - w[0].obs.disp_enu_m;
        let s = w[1].p_enu_m - w[0].p_enu_m;
        // Shorter chords carry more survey noise than scale information.
        if s.norm() >= 50.0 && o.norm() > 0.0 {
            ratios.push(o.norm() / s.norm());
            dheads.push(wrap_pi(s.y.atan2(s.x) - o.y.atan2(o.x)));
            let path = (w[1].obs.path_m - w[0].obs.path_m).abs();
            let var = (cfg.pass_time_sigma_s * w[0].obs.speed_m_s).powi(2)
                + (cfg.pass_time_sigma_s * w[1].obs.speed_m_s).powi(2)
                + (cfg.scale_sigma * path).powi(2)
                + w[0].cov[(0, 0)]
                + w[1].cov[(0, 0)];
            ratio_sigmas.push(var.sqrt() / s.norm());
        }
    }
    // The common scale: the median of three or more pairs, whose own 1σ
    // (1.2533 σ/√N for a median) enters every pair; with fewer, nothing is
    // estimated (one pair would absorb its own disagreement) and the sensor
    // class bounds it.
    let (scale, scale_sigma_est) = if ratios.len() >= 3 {
        let n = ratios.len() as f64;
        (
            median(ratios).map(|r| r - 1.0).unwrap_or(0.0),
            1.2533 * median(ratio_sigmas).unwrap_or(0.0) / n.sqrt(),
        )
    } else {
        (0.0, cfg.scale_prior)
    };
    // Centre on the circular mean first so the median does not straddle ±π.
    let centre = {
        let (s, c) = dheads
            .iter()
            .fold((0.0, 0.0), |(s, c), a| (s + a.sin(), c + a.cos()));
        if s == 0.0 && c == 0.0 {
            0.0
        } else {
            s.atan2(c)
        }
    };
    let heading_rad = median(dheads.iter().map(|a| wrap_pi(a - centre)).collect())
        .map(|d| wrap_pi(d + centre))
        .unwrap_or(0.0);
    let checker = Checker {
        nodes,
        cfg,
        scale,
        scale_sigma_est,
        heading_rad,
        omega_ie: earth_rate_enu_rad_s(origin.lat_rad),
        aligned_at_s: aligned_at_ns as f64 * 1e-9,
    };
    let all: Vec<usize> = (0..checker.nodes.len()).collect();
    let pairs: Vec<PairCheck> = (0..all.len().saturating_sub(1))
        .map(|m| checker.pair(&all, m))
        .collect();

    // Iterative leave-one-out: remove the worst inconsistent marker until none is left.
    let mut chain = all.clone();
    let mut verdicts: BTreeMap<usize, MarkerCheck> = BTreeMap::new();
    let mut suspects = vec![];
    let mut unresolved = vec![];
    // The majority of the chain must stay: it is the reference.
    let max_removals = all.len().saturating_sub(1) / 2;
    loop {
        let tests: Vec<(usize, MarkerCheck)> = (0..chain.len())
            .filter_map(|pos| checker.leave_one_out(&chain, pos).map(|m| (pos, m)))
            .collect();
        let worst = tests
            .iter()
            .filter(|(_, m)| m.chi2 > cfg.chi2_threshold)
            .max_by(|a, b| a.1.chi2.total_cmp(&b.1.chi2));
        let Some((pos, m)) = worst.cloned() else {
            for (pos, m) in tests {
                verdicts.insert(chain[pos], m);
            }
            break;
        };
        // Two markers that disagree (or too many removals): no neighbour can
        // tell which one is wrong.
        if chain.len() < 3 || suspects.len() >= max_removals {
            for (pos, mut m) in tests {
                if m.chi2 > cfg.chi2_threshold {
                    m.verdict = "unresolved".into();
                    unresolved.push(m.id.clone());
                }
                verdicts.insert(chain[pos], m);
            }
            break;
        }
        let idx = chain.remove(pos);
        let mut m = m;
        m.verdict = "suspect".into();
        if pos > 0 && pos < chain.len() {
            m.chi2_without = Some(checker.pair(&chain, pos - 1).chi2);
        }
        suspects.push(m.id.clone());
        verdicts.insert(idx, m);
    }
    let markers = all
        .iter()
        .map(|&i| {
            verdicts.remove(&i).unwrap_or_else(|| {
                let n = &checker.nodes[i];
                MarkerCheck {
                    id: n.obs.id.clone(),
                    kind: n.kind,
                    t_ns: n.obs.t_ns,
                    residual_along_m: f64::NAN,
                    residual_cross_m: f64::NAN,
                    residual_up_m: f64::NAN,
                    sigma_along_m: f64::NAN,
                    sigma_cross_m: f64::NAN,
                    sigma_up_m: f64::NAN,
                    chi2: f64::NAN,
                    neighbours: vec![],
                    verdict: "not tested (no other passed marker)".into(),
                    chi2_without: None,
                }
            })
        })
        .collect();
    CheckReport {
        odometer_scale: scale,
        odometer_scale_sigma: scale_sigma_est,
        heading_offset_deg: heading_rad.to_degrees(),
        chi2_threshold: cfg.chi2_threshold,
        pairs,
        markers,
        suspects,
        unresolved,
        unknown_passes,
        repeated_passes,
        never_passed,
        config: cfg.clone(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::earth::geodetic_at_enu;
    use crate::markers::survey::SurveyMarker;
    use crate::sim::rng::Rng;

    const SPEED_M_S: f64 = 2.0;

    fn origin() -> Geodetic {
        Geodetic::from_deg(52.0, 48.0, 100.0)
    }

    /// A synthetic run: markers at the given true ENU positions and chainages,
    /// passed at 2 m/s from t = 1000 s; the odometer counts `1 + scale` of the
    /// true path, the odometric displacement is the true one × (1 + scale)
    /// (a frame without drift: heading offset 0, so no Earth-rate term).
    struct Synth {
        survey: Survey,
        passes: Vec<PassObs>,
    }

    fn synth(points: &[(Vector3<f64>, f64, f64)], scale: f64) -> Synth {
        let o = origin();
        let mut survey = Survey::default();
        let mut passes = vec![];
        survey.markers.push(SurveyMarker {
            id: "LS".into(),
            latitude_deg: o.lat_rad.to_degrees(),
            longitude_deg: o.lon_rad.to_degrees(),
            height_m: o.height_m,
            sigma_horizontal_m: 0.1,
            sigma_vertical_m: 0.15,
            kind: MarkerKind::LaunchStart,
        });
        for (k, (p, chainage_m, turn_rad)) in points.iter().enumerate() {
            let id = format!("M{k:02}");
            let g = geodetic_at_enu(&o, p);
            survey.markers.push(SurveyMarker {
                id: id.clone(),
                latitude_deg: g.lat_rad.to_degrees(),
                longitude_deg: g.lon_rad.to_degrees(),
                height_m: g.height_m,
                sigma_horizontal_m: 0.1,
                sigma_vertical_m: 0.15,
                kind: MarkerKind::Marker,
            });
            passes.push(PassObs {
                id,
                t_ns: ((1000.0 + chainage_m / SPEED_M_S) * 1e9) as u64,
                path_m: chainage_m * (1.0 + scale),
                disp_enu_m: p * (1.0 + scale),
                speed_m_s: SPEED_M_S,
                turn_rad: *turn_rad,
            });
        }
        Synth { survey, passes }
    }

    /// Straight pipe at azimuth 30°, markers every 1000 m, rising 1 %.
    fn straight(n: usize) -> Vec<(Vector3<f64>, f64, f64)> {
        let (s, c) = 30f64.to_radians().sin_cos();
        (1..=n)
            .map(|k| {
                let d = 1000.0 * k as f64;
                (Vector3::new(s * d, c * d, 0.01 * d), d * 1.00005, 0.0)
            })
            .collect()
    }

    fn run(s: &Synth) -> CheckReport {
        check_markers(
            &s.passes,
            &s.survey,
            &origin(),
            1_000_000_000_000,
            &CheckConfig::default(),
        )
    }

    /// Moves marker `id` of the survey by `enu_m`.
    fn shift(s: &mut Synth, id: &str, enu_m: Vector3<f64>) {
        let o = origin();
        let m = s.survey.markers.iter_mut().find(|m| m.id == id).unwrap();
        let g = Geodetic::from_deg(m.latitude_deg, m.longitude_deg, m.height_m);
        let moved = geodetic_at_enu(&o, &(enu_from(&o, &g) + enu_m));
        m.latitude_deg = moved.lat_rad.to_degrees();
        m.longitude_deg = moved.lon_rad.to_degrees();
        m.height_m = moved.height_m;
    }

    #[test]
    fn straight_exact_run_is_consistent_and_gives_the_scale() {
        let s = synth(&straight(10), 0.003);
        let r = run(&s);
        // Exact data: the median scale is the simulated one to rounding
        // (ENU ↔ geodetic round trips are exact to ~1e-9 m over 10 km).
        assert!(
            (r.odometer_scale - 0.003).abs() < 1e-9,
            "{}",
            r.odometer_scale
        );
        assert!(r.heading_offset_deg.abs() < 1e-9);
        assert!(r.suspects.is_empty() && r.unresolved.is_empty());
        assert_eq!(r.pairs.len(), 9);
        for p in &r.pairs {
            assert!(p.consistent, "{p:?}");
            assert!(p.difference_m.abs() < 1e-6, "{p:?}");
            // 1σ along a 1 km pair: pass time 0.05 s × 2 m/s twice (0.141 m),
            // 2e-4 × 1000 m (0.2 m), floor 0.05 m, survey 0.1 m twice (0.141 m),
            // and the median scale's own 1σ, 1.2533 × 0.283 m / √9 (0.118 m).
            let med = 1.2533 * (0.08f64).sqrt() / 3.0;
            let expect =
                (2.0 * 0.1f64.powi(2) + 0.2f64.powi(2) + 0.05f64.powi(2) + 0.02 + med * med).sqrt();
            assert!(
                (p.sigma_m - expect).abs() < 0.01,
                "{} vs {expect}",
                p.sigma_m
            );
        }
        assert!(r.markers.iter().all(|m| m.verdict == "consistent"));
    }

    #[test]
    fn curved_pipe_chord_is_not_the_path_length() {
        // Horizontal circle of radius 600 m turning 1.5 rad, then a vertical
        // crest: markers every 250 m of arc. The odometer path exceeds the
        // chord by (θ/2)/sin(θ/2) − 1 per pair; the odometric chord (the
        // integrated direction) must match the survey exactly all the same.
        let r0 = 600.0;
        let mut pts = vec![];
        for k in 1..=12 {
            let s_m = 250.0 * k as f64;
            let a = (s_m / r0).min(1.5);
            let beyond = (s_m - 1.5 * r0).max(0.0);
            let on_arc = Vector3::new(r0 * (1.0 - a.cos()), r0 * a.sin(), 0.0);
            let dir = Vector3::new(1.5f64.sin(), 1.5f64.cos(), 0.0);
            let crest = 40.0 * (std::f64::consts::PI * beyond / 1000.0).sin();
            pts.push((on_arc + dir * beyond + Vector3::z() * crest, s_m, a));
        }
        let s = synth(&pts, 0.0);
        let r = run(&s);
        assert!(r.suspects.is_empty(), "{:?}", r.suspects);
        let first = &r.pairs[0];
        let theta = 250.0 / r0;
        let excess = (theta / 2.0) / (theta / 2.0).sin() - 1.0;
        // Path 250 m vs chord 2 r sin(θ/2): the arc excess is geometry, exact
        // to the ENU round trip.
        assert!(
            (first.arc_excess - excess).abs() < 1e-9,
            "{}",
            first.arc_excess
        );
        assert!(first.odometer_path_m - first.survey_m > 1.0);
        for p in &r.pairs {
            assert!(p.difference_m.abs() < 1e-6, "{p:?}");
            assert!(p.consistent, "{p:?}");
        }
    }

    #[test]
    fn a_marker_shifted_sideways_by_2_m_is_found() {
        let mut s = synth(&straight(10), 0.002);
        // 2 m across a 1 km chord changes its length by 2 mm: only the
        // direction test can see it.
        let (sn, cs) = 30f64.to_radians().sin_cos();
        shift(&mut s, "M04", Vector3::new(cs, -sn, 0.0) * 2.0);
        let r = run(&s);
        assert_eq!(r.suspects, vec!["M04".to_string()]);
        let m = r.markers.iter().find(|m| m.id == "M04").unwrap();
        // The leave-one-out residual is the shift: exact data elsewhere.
        assert!((m.residual_cross_m.abs() - 2.0).abs() < 0.05, "{m:?}");
        assert!(m.chi2_without.unwrap() < 1.0);
        let inconsistent: Vec<_> = r.pairs.iter().filter(|p| !p.consistent).collect();
        assert_eq!(inconsistent.len(), 2, "both pairs of M04: {inconsistent:?}");
        assert!(
            inconsistent
                .iter()
                .all(|p| p.from == "M04" || p.to == "M04")
        );
    }

    #[test]
    fn a_marker_shifted_along_is_found_by_the_distance() {
        let mut s = synth(&straight(10), 0.002);
        let (sn, cs) = 30f64.to_radians().sin_cos();
        shift(&mut s, "M06", Vector3::new(sn, cs, 0.0) * 2.0);
        let r = run(&s);
        assert_eq!(r.suspects, vec!["M06".to_string()]);
        let p = r.pairs.iter().find(|p| p.to == "M06").unwrap();
        // The pair into M06 is 2 m longer in the survey.
        assert!((p.difference_m + 2.0).abs() < 0.01, "{p:?}");
        assert!(p.normalized < -3.0);
    }

    #[test]
    fn swapped_neighbour_ids_are_both_found() {
        let mut s = synth(&straight(10), 0.002);
        let (a, b) = (3, 4);
        let ida = s.survey.markers[a + 1].id.clone();
        let idb = s.survey.markers[b + 1].id.clone();
        s.survey.markers[a + 1].id = idb.clone();
        s.survey.markers[b + 1].id = ida.clone();
        let r = run(&s);
        let mut got = r.suspects.clone();
        got.sort();
        assert_eq!(got, vec![ida, idb]);
    }

    #[test]
    fn noise_at_the_modelled_level_gives_no_suspect() {
        // Survey noise 0.1 m / 0.15 m, pass-time jitter 0.05 s at 2 m/s: a
        // 3-sigma-class test at p = 1e-3 over 30 markers flags none with
        // these draws (the expectation is 0.03).
        let mut s = synth(&straight(30), 0.001);
        let mut rng = Rng::new(7, crate::sim::rng::Stream::Markers);
        for k in 0..30 {
            let id = format!("M{k:02}");
            shift(
                &mut s,
                &id,
                Vector3::new(rng.gauss(0.1), rng.gauss(0.1), rng.gauss(0.15)),
            );
            let (sn, cs) = 30f64.to_radians().sin_cos();
            let jitter_m = rng.gauss(0.05) * SPEED_M_S;
            s.passes[k].disp_enu_m += Vector3::new(sn, cs, 0.0) * jitter_m;
            s.passes[k].path_m += jitter_m;
        }
        let r = run(&s);
        assert!(r.suspects.is_empty(), "{:?}", r.suspects);
        // The scale comes through the noise: ±0.3 m on 1 km pairs, median of 29.
        assert!(
            (r.odometer_scale - 0.001).abs() < 2e-4,
            "{}",
            r.odometer_scale
        );
    }

    #[test]
    fn unknown_repeated_and_never_passed_ids_are_reported() {
        let mut s = synth(&straight(6), 0.0);
        s.passes[2].id = "X99".into();
        let mut again = s.passes[4].clone();
        again.t_ns += 1_000_000_000;
        s.passes.push(again);
        let r = run(&s);
        assert_eq!(r.unknown_passes.len(), 1);
        assert_eq!(r.unknown_passes[0].id, "X99");
        assert_eq!(r.repeated_passes.len(), 2);
        assert!(r.repeated_passes.iter().all(|p| p.id == "M04"));
        // M04 was passed (twice): it is reported as repeated, not as never passed.
        assert_eq!(r.never_passed, vec!["M02".to_string()]);
        // The chain skips them: M00, M01, M03, M05.
        let ids: Vec<_> = r.markers.iter().map(|m| m.id.as_str()).collect();
        assert_eq!(ids, ["M00", "M01", "M03", "M05"]);
        assert!(r.suspects.is_empty());
    }

    #[test]
    fn two_markers_that_disagree_are_unresolved() {
        // One pair: the distance disagrees by 20 m, more than the odometer's
        // scale class (0.3 % of 1 km = 3 m, not estimable from one pair)
        // explains, but no neighbour can say which end is wrong. (Its
        // direction is not tested: with no other chord the frame's rotation
        // is only known to its 0.01 rad prior.)
        let mut s = synth(&straight(2), 0.0);
        let (sn, cs) = 30f64.to_radians().sin_cos();
        shift(&mut s, "M01", Vector3::new(sn, cs, 0.0) * 20.0);
        let r = run(&s);
        assert!(r.suspects.is_empty());
        assert_eq!(r.unresolved.len(), 2, "{:?}", r.unresolved);
    }
}
