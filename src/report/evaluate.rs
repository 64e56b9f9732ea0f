//! `pignav evaluate`: errors of a navigation solution against simulator truth
//! (contract §5). Truth is interpolated linearly in time to every solution
//! epoch; errors are resolved in the local ENU frame at the truth point.
//! Percentiles use the nearest-rank definition.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result, bail};
use serde::Serialize;

use crate::earth::{Geodetic, ecef_to_enu_matrix, geodetic_to_ecef};
use crate::io::{IndexedMessages, Order, read_summary};
use crate::markers::{MarkerKind, Survey};
use crate::msg::{MarkerPass, MarkerResidual, NavState};
use crate::smooth::ResidualNoise;

/// Upper bounds of the marker-spacing classes, m (issue: <=600, <=1100, <=1600, <=2500, <=7000).
pub const SPACING_CLASSES_M: [f64; 5] = [600.0, 1100.0, 1600.0, 2500.0, 7000.0];
/// chi-square quantile, 2 degrees of freedom, 80 %: -2 ln(0.2).
const CHI2_2DOF_80: f64 = 3.218_875_824_868_201;
/// Standard normal two-sided 80 % quantile.
const Z_80: f64 = 1.281_551_565_545;

/// 50/80/95 % and max of an error, m.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Percentiles {
    pub p50: f64,
    pub p80: f64,
    pub p95: f64,
    pub max: f64,
}

impl Percentiles {
    /// Nearest-rank percentiles of `v` (sorted in place); zeros when empty.
    pub fn of(v: &mut [f64]) -> Self {
        if v.is_empty() {
            return Self::default();
        }
        v.sort_by(f64::total_cmp);
        let rank = |p: f64| v[((p * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
        Self {
            p50: rank(0.50),
            p80: rank(0.80),
            p95: rank(0.95),
            max: v[v.len() - 1],
        }
    }
}

/// Errors of the points whose surrounding used markers are at most `max_spacing_m` apart
/// (and more than the previous class bound).
#[derive(Clone, Debug, Serialize)]
pub struct ClassReport {
    pub max_spacing_m: f64,
    pub points: usize,
    pub horizontal_m: Percentiles,
    pub vertical_m: Percentiles,
    /// The points in the middle third of their marker interval (by truth
    /// chainage), where the forward and the backward filter are both
    /// farthest from a marker: the smoother's gain shows there.
    pub middle_third: Option<MiddleThird>,
}

/// Errors of the points in the middle third of their marker interval.
#[derive(Clone, Debug, Serialize)]
pub struct MiddleThird {
    pub points: usize,
    pub horizontal_m: Percentiles,
    pub vertical_m: Percentiles,
    /// The horizontal 80 % radius the solution's own sigmas imply at these
    /// points, sqrt(χ²₂(0.8) (σ_E² + σ_N²) / 2) (exact for a circular
    /// ellipse), as percentiles over the points; `None` without sigmas. The
    /// forward filter's over the smoother's is the gain the filter's model
    /// predicts for the merge.
    pub horizontal_bound80_m: Option<Percentiles>,
}

/// Share of points inside their own reported 80 % bound (2-D ellipse
/// horizontally, interval vertically); absent when the solution has no sigmas.
#[derive(Clone, Debug, Serialize)]
pub struct BoundShare {
    pub horizontal: f64,
    pub vertical: f64,
    pub points: usize,
    /// Mean of (error / reported σ)² in east, north and up over the same
    /// points: 1 each for honest Gaussian sigmas. The share inside the 80 %
    /// bound also depends on the errors' shape (a mix of scales puts more
    /// than 80 % inside at a mean square of 1); this reads the scale alone.
    pub mean_square_enu: [f64; 3],
}

/// The whole evaluation, printed as a table or as one JSON object.
#[derive(Clone, Debug, Serialize)]
pub struct Evaluation {
    pub solution_file: String,
    pub solution_topic: String,
    pub truth_file: String,
    pub points: usize,
    pub points_outside_truth: usize,
    pub horizontal_m: Percentiles,
    pub vertical_m: Percentiles,
    pub used_markers: usize,
    pub between_markers_points: usize,
    pub classes: Vec<ClassReport>,
    /// Share of points inside their own 80 % bound, over the points between
    /// used markers (the launch trap, where the tool rests on a surveyed
    /// point, would flatter it).
    pub within_80_bound: Option<BoundShare>,
    /// The same over all points.
    pub within_80_bound_all: Option<BoundShare>,
    /// With `/nav/crossval` in the solution file and a survey: how the
    /// leave-one-out residuals compare with the true errors of the solution
    /// without each marker at its pass.
    pub crossval: Option<CrossValCheck>,
}

/// The leave-one-out residuals against the truth: 80 % of the residual
/// (survey minus the prediction without the marker: prediction error plus
/// survey error) and of the prediction's true error (prediction minus
/// `/truth/nav` at the pass time), horizontally and vertically.
#[derive(Clone, Debug, Serialize)]
pub struct CrossValCheck {
    pub markers: usize,
    pub residual_h80_m: f64,
    pub true_error_h80_m: f64,
    pub residual_v80_m: f64,
    pub true_error_v80_m: f64,
    /// The solution's error at 80 % as `process` estimates it from the
    /// residuals, the measurement's noise (`noise_sigma_enu_m`) taken out
    /// (`smooth::solution_p80`); `None` without those sigmas.
    pub solution_h80_m: Option<f64>,
    pub solution_v80_m: Option<f64>,
    /// Each marker's figures in pass-time order, so that residuals of many
    /// runs can be pooled (one run's 80 % levels hang on a few dozen markers).
    pub per_marker: Vec<CrossValPoint>,
}

/// One leave-one-out residual against the truth (m, and m² for the noise).
#[derive(Clone, Debug, Serialize)]
pub struct CrossValPoint {
    pub marker_id: String,
    pub residual_h_m: f64,
    pub residual_v_m: f64,
    pub true_error_h_m: f64,
    pub true_error_v_m: f64,
    /// The residual's own noise variance (survey and pass timing), E + N and
    /// U; `None` without `noise_sigma_enu_m`.
    pub noise_var_h_m2: Option<f64>,
    pub noise_var_v_m2: Option<f64>,
}

/// Compares `/nav/crossval` of `solution` with the truth (see [`CrossValCheck`]).
fn crossval_check(solution: &Path, truth: &Path, survey: &Survey) -> Result<Option<CrossValCheck>> {
    let summary = read_summary(solution)?;
    if !summary.message_count_by_topic.contains_key("/nav/crossval") {
        return Ok(None);
    }
    let mut cv: Vec<MarkerResidual> = Vec::new();
    for m in IndexedMessages::open(solution, &["/nav/crossval"], None, Order::Forward)? {
        cv.push(m?.decode()?);
    }
    cv.sort_by_key(|r| r.pass_time_ns);
    let mut tru = IndexedMessages::open(truth, &["/truth/nav"], None, Order::Forward)?;
    let mut prev: Option<NavState> = None;
    let (mut rh, mut th, mut rv, mut tv) = (vec![], vec![], vec![], vec![]);
    let mut noise = ResidualNoise::default();
    let mut per_marker = Vec::new();
    let mut i = 0;
    while let Some(m) = tru.next_message()? {
        let b: NavState = m.decode()?;
        while i < cv.len() && cv[i].pass_time_ns <= b.timestamp_ns {
            let r = &cv[i];
            i += 1;
            let (Some(a), Some(mk), Some(res)) =
                (&prev, survey.get(&r.marker_id), &r.residual_enu_m)
            else {
                continue;
            };
            if r.pass_time_ns < a.timestamp_ns {
                continue;
            }
            let (pos, _) = interpolate(a, &b, r.pass_time_ns);
            let fix = Geodetic::from_deg(mk.latitude_deg, mk.longitude_deg, mk.height_m);
            // prediction = survey − residual (ENU at the survey point).
            let res = nalgebra::Vector3::new(res.x, res.y, res.z);
            let fix_to_truth =
                ecef_to_enu_matrix(&fix) * (geodetic_to_ecef(&pos) - geodetic_to_ecef(&fix));
            let err = -res - fix_to_truth;
            let var = r
                .noise_sigma_enu_m
                .as_ref()
                .map(|n| nalgebra::Vector3::new(n.x * n.x, n.y * n.y, n.z * n.z));
            per_marker.push(CrossValPoint {
                marker_id: r.marker_id.clone(),
                residual_h_m: res.x.hypot(res.y),
                residual_v_m: res.z.abs(),
                true_error_h_m: err.x.hypot(err.y),
                true_error_v_m: err.z.abs(),
                noise_var_h_m2: var.map(|v| v.x + v.y),
                noise_var_v_m2: var.map(|v| v.z),
            });
            rh.push(res.x.hypot(res.y));
            rv.push(res.z.abs());
            th.push(err.x.hypot(err.y));
            tv.push(err.z.abs());
            if let Some(v) = &var {
                noise.add(v);
            }
        }
        prev = Some(b);
    }
    if rh.is_empty() {
        return Ok(None);
    }
    let n = rh.len();
    let (r_h80, r_v80) = (Percentiles::of(&mut rh).p80, Percentiles::of(&mut rv).p80);
    // Only when every residual carries its noise's sigma.
    let solution = (noise.count() == n).then(|| noise.solution_p80(r_h80, r_v80));
    Ok(Some(CrossValCheck {
        markers: n,
        residual_h80_m: r_h80,
        true_error_h80_m: Percentiles::of(&mut th).p80,
        residual_v80_m: r_v80,
        true_error_v80_m: Percentiles::of(&mut tv).p80,
        solution_h80_m: solution.map(|s| s.0),
        solution_v80_m: solution.map(|s| s.1),
        per_marker,
    }))
}

/// One epoch's error against its reported sigmas.
#[derive(Clone, Copy, Debug)]
struct AgainstSigma {
    /// Inside the horizontal 80 % ellipse, inside the vertical 80 % interval.
    inside_80: (bool, bool),
    /// (error / σ)² in east, north, up.
    normalized_sq: [f64; 3],
    /// The horizontal 80 % radius of the reported sigmas (`MiddleThird`).
    bound80_h_m: f64,
}

/// One evaluated epoch.
#[derive(Clone, Copy, Debug)]
struct Point {
    t_ns: u64,
    horizontal_m: f64,
    vertical_m: f64,
    /// Against the reported sigmas, when they exist.
    against_sigma: Option<AgainstSigma>,
}

fn geodetic(s: &NavState) -> Geodetic {
    Geodetic::from_deg(s.latitude_deg, s.longitude_deg, s.height_m)
}

fn lerp(a: f64, b: f64, w: f64) -> f64 {
    a + (b - a) * w
}

/// Truth position linearly interpolated to `t_ns` between two truth states.
fn interpolate(a: &NavState, b: &NavState, t_ns: u64) -> (Geodetic, f64) {
    let span = (b.timestamp_ns - a.timestamp_ns) as f64;
    let w = if span > 0.0 {
        (t_ns - a.timestamp_ns) as f64 / span
    } else {
        0.0
    };
    (
        Geodetic::from_deg(
            lerp(a.latitude_deg, b.latitude_deg, w),
            lerp(a.longitude_deg, b.longitude_deg, w),
            lerp(a.height_m, b.height_m, w),
        ),
        lerp(a.distance_m, b.distance_m, w),
    )
}

/// Picks the solution topic: `--topic`, else `/nav/smoothed`, else the only NavState channel.
fn solution_topic(path: &Path, requested: Option<&str>) -> Result<String> {
    let summary = read_summary(path)?;
    let nav_topics: Vec<&str> = summary
        .channels
        .values()
        .filter(|c| {
            c.schema
                .as_ref()
                .is_some_and(|s| s.name == "pignav.v1.NavState")
        })
        .map(|c| c.topic.as_str())
        .collect();
    if let Some(t) = requested {
        if !nav_topics.contains(&t) {
            bail!(
                "{}: no pignav.v1.NavState topic `{t}` (has: {})",
                path.display(),
                nav_topics.join(", ")
            );
        }
        return Ok(t.to_string());
    }
    if nav_topics.contains(&"/nav/smoothed") {
        return Ok("/nav/smoothed".into());
    }
    match nav_topics.as_slice() {
        [one] => Ok(one.to_string()),
        [] => bail!(
            "{}: no pignav.v1.NavState channel to evaluate",
            path.display()
        ),
        many => bail!(
            "{}: several NavState topics ({}); choose one with --topic",
            path.display(),
            many.join(", ")
        ),
    }
}

/// Evaluates `solution` against `/truth/nav` of `truth`.
pub fn evaluate(
    solution: &Path,
    truth: &Path,
    survey: Option<&Survey>,
    topic: Option<&str>,
) -> Result<Evaluation> {
    let topic = solution_topic(solution, topic)?;
    let mut sol = IndexedMessages::open(solution, &[topic.as_str()], None, Order::Forward)?;
    let mut tru = IndexedMessages::open(truth, &["/truth/nav"], None, Order::Forward)?;
    let next_truth = |r: &mut IndexedMessages| -> Result<Option<NavState>> {
        r.next_message()?
            .map(|m| m.decode::<NavState>())
            .transpose()
    };
    let mut a = next_truth(&mut tru)?
        .with_context(|| format!("{}: no /truth/nav messages", truth.display()))?;
    let mut b = next_truth(&mut tru)?;
    let mut points = Vec::new();
    let mut truth_distance = Vec::new();
    let mut outside = 0usize;
    while let Some(m) = sol.next_message()? {
        let s: NavState = m.decode()?;
        let t = s.timestamp_ns;
        // Advance the truth window until a.t <= t <= b.t.
        while let Some(bb) = &b {
            if bb.timestamp_ns >= t {
                break;
            }
            a = b.take().unwrap_or_default();
            b = next_truth(&mut tru)?;
        }
        let (pos, dist) = match &b {
            _ if t == a.timestamp_ns => (geodetic(&a), a.distance_m),
            Some(bb) if t >= a.timestamp_ns => interpolate(&a, bb, t),
            _ => {
                outside += 1;
                continue;
            }
        };
        let d_enu =
            ecef_to_enu_matrix(&pos) * (geodetic_to_ecef(&geodetic(&s)) - geodetic_to_ecef(&pos));
        let sig = s.position_sigma_enu.unwrap_or_default();
        let against_sigma = (sig.x > 0.0 && sig.y > 0.0 && sig.z > 0.0).then(|| {
            let sq = [
                (d_enu.x / sig.x).powi(2),
                (d_enu.y / sig.y).powi(2),
                (d_enu.z / sig.z).powi(2),
            ];
            AgainstSigma {
                inside_80: (sq[0] + sq[1] <= CHI2_2DOF_80, d_enu.z.abs() <= Z_80 * sig.z),
                normalized_sq: sq,
                bound80_h_m: (CHI2_2DOF_80 * (sig.x.powi(2) + sig.y.powi(2)) / 2.0).sqrt(),
            }
        });
        points.push(Point {
            t_ns: t,
            horizontal_m: d_enu.x.hypot(d_enu.y),
            vertical_m: d_enu.z.abs(),
            against_sigma,
        });
        truth_distance.push(dist);
    }
    if points.is_empty() {
        bail!(
            "{}: topic {topic} has no epoch inside the truth's time span ({} epochs outside)",
            solution.display(),
            outside
        );
    }
    let used = used_marker_times(solution, survey)?;
    // Chainage of each used marker pass, from truth at that time.
    let pass_distance: Vec<(u64, f64)> = used
        .iter()
        .filter_map(|&t| {
            let i = points.partition_point(|p| p.t_ns < t);
            (i < points.len()).then(|| (t, truth_distance[i]))
        })
        .collect();
    type Errors = (Vec<f64>, Vec<f64>);
    // Per class: all errors, the middle third's errors, the middle third's
    // 80 % radii from the sigmas.
    let mut classes: Vec<(Errors, Errors, Vec<f64>)> =
        vec![Default::default(); SPACING_CLASSES_M.len()];
    let mut between = 0usize;
    let mut inside_between: Vec<AgainstSigma> = Vec::new();
    for (i, p) in points.iter().enumerate() {
        let k = pass_distance.partition_point(|&(t, _)| t <= p.t_ns);
        if k == 0 || k == pass_distance.len() {
            continue;
        }
        let spacing_m = pass_distance[k].1 - pass_distance[k - 1].1;
        if let Some(c) = SPACING_CLASSES_M.iter().position(|&b| spacing_m <= b) {
            classes[c].0.0.push(p.horizontal_m);
            classes[c].0.1.push(p.vertical_m);
            between += 1;
            inside_between.extend(p.against_sigma);
            let along = (truth_distance[i] - pass_distance[k - 1].1) / spacing_m;
            if (1.0 / 3.0..=2.0 / 3.0).contains(&along) {
                classes[c].1.0.push(p.horizontal_m);
                classes[c].1.1.push(p.vertical_m);
                classes[c].2.extend(p.against_sigma.map(|a| a.bound80_h_m));
            }
        }
    }
    let share = |v: &[AgainstSigma]| {
        let n = v.len() as f64;
        let mean_sq = |k: usize| v.iter().map(|x| x.normalized_sq[k]).sum::<f64>() / n;
        (!v.is_empty()).then(|| BoundShare {
            horizontal: v.iter().filter(|x| x.inside_80.0).count() as f64 / n,
            vertical: v.iter().filter(|x| x.inside_80.1).count() as f64 / n,
            points: v.len(),
            mean_square_enu: [mean_sq(0), mean_sq(1), mean_sq(2)],
        })
    };
    let with_sigma: Vec<AgainstSigma> = points.iter().filter_map(|p| p.against_sigma).collect();
    let within_80_bound = share(&inside_between);
    let within_80_bound_all = share(&with_sigma);
    let mut h: Vec<f64> = points.iter().map(|p| p.horizontal_m).collect();
    let mut v: Vec<f64> = points.iter().map(|p| p.vertical_m).collect();
    Ok(Evaluation {
        solution_file: solution.display().to_string(),
        solution_topic: topic,
        truth_file: truth.display().to_string(),
        points: points.len(),
        points_outside_truth: outside,
        horizontal_m: Percentiles::of(&mut h),
        vertical_m: Percentiles::of(&mut v),
        used_markers: pass_distance.len(),
        between_markers_points: between,
        classes: classes
            .into_iter()
            .zip(SPACING_CLASSES_M)
            .filter(|(((h, _), _, _), _)| !h.is_empty())
            .map(
                |(((mut h, mut v), (mut mh, mut mv), mut mb), max_spacing_m)| ClassReport {
                    max_spacing_m,
                    points: h.len(),
                    horizontal_m: Percentiles::of(&mut h),
                    vertical_m: Percentiles::of(&mut v),
                    middle_third: (!mh.is_empty()).then(|| MiddleThird {
                        points: mh.len(),
                        horizontal_m: Percentiles::of(&mut mh),
                        vertical_m: Percentiles::of(&mut mv),
                        horizontal_bound80_m: (mb.len() == mh.len())
                            .then(|| Percentiles::of(&mut mb)),
                    }),
                },
            )
            .collect(),
        within_80_bound,
        within_80_bound_all,
        crossval: match survey {
            Some(sv) => crossval_check(solution, truth, sv)?,
            None => None,
        },
    })
}

/// Pass times of the markers that corrected the solution, sorted: from
/// `/nav/markers` when the file has it (its `used` flag), otherwise the
/// survey's `marker` points that have a `/marker_pass`.
fn used_marker_times(solution: &Path, survey: Option<&Survey>) -> Result<Vec<u64>> {
    let summary = read_summary(solution)?;
    let has = |t: &str| summary.message_count_by_topic.get(t).copied().unwrap_or(0) > 0;
    let mut times = Vec::new();
    if has("/nav/markers") {
        for m in IndexedMessages::open(solution, &["/nav/markers"], None, Order::Forward)? {
            let r: MarkerResidual = m?.decode()?;
            if r.used && r.kind == MarkerKind::Marker.as_str() {
                times.push(r.pass_time_ns);
            }
        }
    } else if let (Some(survey), true) = (survey, has("/marker_pass")) {
        let mut first: BTreeMap<String, u64> = BTreeMap::new();
        for m in IndexedMessages::open(solution, &["/marker_pass"], None, Order::Forward)? {
            let p: MarkerPass = m?.decode()?;
            first.entry(p.marker_id).or_insert(p.timestamp_ns);
        }
        for m in survey.of_kind(MarkerKind::Marker) {
            if let Some(&t) = first.get(&m.id) {
                times.push(t);
            }
        }
    }
    times.sort_unstable();
    Ok(times)
}

impl Evaluation {
    /// A readable table for the terminal.
    pub fn table(&self) -> String {
        let mut s = String::new();
        let row = |name: &str, n: usize, h: &Percentiles, v: &Percentiles| {
            format!(
                "{name:<22}{n:>9}  {:>7.3} {:>7.3} {:>7.3} {:>8.3}   {:>7.3} {:>7.3} {:>7.3} {:>8.3}\n",
                h.p50, h.p80, h.p95, h.max, v.p50, v.p80, v.p95, v.max
            )
        };
        s += &format!(
            "{} ({}) against truth {}\n",
            self.solution_file, self.solution_topic, self.truth_file
        );
        s += &format!(
            "{:<22}{:>9}  {:^33}   {:^33}\n",
            "", "points", "horizontal error, m", "vertical error, m"
        );
        s += &format!(
            "{:<22}{:>9}  {:>7} {:>7} {:>7} {:>8}   {:>7} {:>7} {:>7} {:>8}\n",
            "", "", "50%", "80%", "95%", "max", "50%", "80%", "95%", "max"
        );
        s += &row("all", self.points, &self.horizontal_m, &self.vertical_m);
        for c in &self.classes {
            s += &row(
                &format!("spacing <= {:.0} m", c.max_spacing_m),
                c.points,
                &c.horizontal_m,
                &c.vertical_m,
            );
        }
        s += &format!(
            "used markers: {}; points between used markers: {}; epochs outside truth: {}\n",
            self.used_markers, self.between_markers_points, self.points_outside_truth
        );
        match (&self.within_80_bound, &self.within_80_bound_all) {
            (b, Some(a)) => {
                if let Some(b) = b {
                    s += &format!(
                        "inside own 80 % bound between used markers: horizontal {:.1} %, vertical {:.1} % (of {} points); mean (error/sigma)^2 E {:.2} N {:.2} U {:.2} (1 when honest)\n",
                        100.0 * b.horizontal,
                        100.0 * b.vertical,
                        b.points,
                        b.mean_square_enu[0],
                        b.mean_square_enu[1],
                        b.mean_square_enu[2]
                    );
                }
                s += &format!(
                    "inside own 80 % bound, all points: horizontal {:.1} %, vertical {:.1} % (of {} points)\n",
                    100.0 * a.horizontal,
                    100.0 * a.vertical,
                    a.points
                )
            }
            _ => s += "inside own 80 % bound: n/a (the solution reports no sigmas)\n",
        }
        if let Some(c) = &self.crossval {
            s += &format!(
                "leave-one-out ({} markers): residual H80 {:.3} m vs true error of the prediction H80 {:.3} m; V80 {:.3} vs {:.3} m\n",
                c.markers,
                c.residual_h80_m,
                c.true_error_h80_m,
                c.residual_v80_m,
                c.true_error_v80_m
            );
            if let (Some(h), Some(v)) = (c.solution_h80_m, c.solution_v80_m) {
                s += &format!(
                    "leave-one-out, the survey and pass-timing noise taken out: solution H80 {h:.3} m, V80 {v:.3} m (against the true {:.3} / {:.3} m)\n",
                    c.true_error_h80_m, c.true_error_v80_m
                );
            }
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_percentiles() {
        let mut v: Vec<f64> = (1..=100).rev().map(f64::from).collect();
        let p = Percentiles::of(&mut v);
        assert_eq!((p.p50, p.p80, p.p95, p.max), (50.0, 80.0, 95.0, 100.0));
        let mut one = vec![2.5];
        assert_eq!(Percentiles::of(&mut one).p50, 2.5);
        assert_eq!(Percentiles::of(&mut []), Percentiles::default());
    }

    #[test]
    fn bound_constants() {
        // P(chi2_2 <= x) = 1 - exp(-x/2) = 0.8, and Phi(z) = 0.9 for the two-sided 80 %.
        assert!((1.0 - (-CHI2_2DOF_80 / 2.0).exp() - 0.8).abs() < 1e-12);
        assert!((Z_80 - 1.2815515655446004).abs() < 1e-9);
    }
}
