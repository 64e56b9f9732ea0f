use super::*;
use crate::sim::rng::{Rng, Stream};
use crate::sim::route::{self, Channel, Route, RoutePlan, TruthBend};

/// Samples a route every `ds_m` (10 Hz at 3 m/s is 0.3 m) with attitude
/// noise: the axis is tilted by a small random rotation, white `white_deg` per
/// sample plus a first-order Gauss-Markov error of `gm_deg` with correlation
/// length [`GM_LENGTH_M`]. The demo run's smoothed attitude error changes by
/// 0.0003° (1 sigma) from one epoch to the next and is 0.015° (1 sigma) over
/// the run; the tests below use 10 and 3 times that.
pub(crate) fn sample(
    heading: &Channel,
    pitch: &Channel,
    length_m: f64,
    ds_m: f64,
    white_deg: f64,
    gm_deg: f64,
    seed: u64,
) -> Vec<NavSample> {
    let mut rng = Rng::new(seed, Stream::Route);
    let n = (length_m / ds_m) as usize;
    let a = (-ds_m / GM_LENGTH_M).exp();
    let q = (1.0 - a * a).sqrt() * gm_deg.to_radians();
    let g0 = gm_deg.to_radians();
    let mut gm = Vector3::new(rng.gauss(g0), rng.gauss(g0), rng.gauss(g0));
    let w = white_deg.to_radians();
    (0..=n)
        .map(|k| {
            let s = k as f64 * ds_m;
            gm = gm * a + Vector3::new(rng.gauss(q), rng.gauss(q), rng.gauss(q));
            let t = tangent(heading.eval(s).0.to_degrees(), pitch.eval(s).0.to_degrees());
            // The axis turned by the small rotation vector gm + white noise (ENU).
            let e = gm + Vector3::new(rng.gauss(w), rng.gauss(w), rng.gauss(w));
            let tn = (t + e.cross(&t)).normalize();
            let (h, p) = heading_pitch_deg(&tn);
            NavSample {
                t_ns: k as u64 * 100_000_000,
                distance_m: s,
                latitude_deg: 52.0 + s * 1e-5,
                longitude_deg: 48.0,
                height_m: 100.0,
                heading_deg: h,
                pitch_deg: p,
                roll_deg: 10.0,
                sigma_enu_m: [0.1, 0.2, 0.3],
            }
        })
        .collect()
}

/// Correlation length of the slow attitude error of the test samples, m.
const GM_LENGTH_M: f64 = 500.0;

/// Slow attitude error of the test samples, 1 sigma deg (three times the demo run's).
const GM_DEG: f64 = 0.05;

fn cfg(d_m: f64) -> BendConfig {
    BendConfig {
        outer_diameter_m: d_m,
        ..Default::default()
    }
}

#[test]
fn circle_has_curvature_one_over_radius_and_strain_kappa_d_over_2() {
    let mut h = Channel {
        base_rad: 0.3,
        arcs: vec![],
    };
    let end = h.add(100.0, 90f64.to_radians(), 50.0);
    let samples = sample(&h, &Channel::default(), end + 100.0, 0.3, 0.0, 0.0, 1);
    let c = BendConfig::default();
    let line = centreline(&samples, 1.0, &c);
    for p in line
        .iter()
        .filter(|p| p.distance_m > 103.0 && p.distance_m < end - 3.0)
    {
        // Inside the arc, away from the ramps: κ = 1/R; the chord between 0.3 m
        // samples and the linear tangent interpolation err by O((ds/R)²) ≈ 4e-5.
        assert!((p.curvature_h_per_m * 50.0 - 1.0).abs() < 1e-3, "{p:?}");
        assert!(p.curvature_v_per_m.abs() < 1e-9, "{p:?}");
        assert!((p.strain - p.curvature_per_m * 1.22 / 2.0).abs() < 1e-15);
        assert!((p.strain_h - 1.22 / 2.0 / 50.0).abs() < 1e-5);
    }
    // Straight parts: zero to rounding.
    for p in line.iter().filter(|p| p.distance_m < 98.0) {
        assert!(p.curvature_per_m < 1e-9, "{p:?}");
    }
}

#[test]
fn left_turn_is_negative_and_vertical_sign_is_up() {
    let mut h = Channel {
        base_rad: 4.0,
        arcs: vec![],
    };
    h.add(50.0, -20f64.to_radians(), 30.0);
    let mut p = Channel::default();
    p.add(150.0, 5f64.to_radians(), 200.0);
    let samples = sample(&h, &p, 250.0, 0.3, 0.0, 0.0, 1);
    let line = centreline(&samples, 1.0, &BendConfig::default());
    let at = |d: f64| line.iter().find(|x| x.distance_m == d).unwrap();
    assert!((at(55.0).curvature_h_per_m + 1.0 / 30.0).abs() < 1e-4);
    assert!((at(160.0).curvature_v_per_m - 1.0 / 200.0).abs() < 1e-5);
    let b = bends(&samples, &BendConfig::default());
    assert_eq!(b.len(), 2, "{b:#?}");
    assert_eq!(b[0].direction, BendDirection::Left);
    assert_eq!(b[1].direction, BendDirection::Up);
}

#[test]
fn u_crossing_through_vertical_has_no_horizontal_curvature() {
    // Up 90° at 3 D, 4 m vertical, over, down: the tangent is vertical, where
    // heading is undefined.
    let r = 3.0 * 1.42;
    let mut p = Channel::default();
    let mut e = p.add(20.0, std::f64::consts::FRAC_PI_2, r);
    e = p.add(e + 4.0, -std::f64::consts::FRAC_PI_2, r);
    e = p.add(e + 20.0, -std::f64::consts::FRAC_PI_2, r);
    e = p.add(e + 4.0, std::f64::consts::FRAC_PI_2, r);
    let h = Channel {
        base_rad: 1.0,
        arcs: vec![],
    };
    let samples = sample(&h, &p, e + 20.0, 0.3, 0.0, 0.0, 1);
    let line = centreline(&samples, 0.5, &BendConfig::default());
    for x in &line {
        assert!(x.curvature_h_per_m.abs() < 1e-6, "{x:?}");
    }
    let peak = line.iter().map(|x| x.curvature_v_per_m).fold(0.0, f64::max);
    // 1 m window inside a 6.7 m constant-curvature arc: the peak is 1/R.
    assert!((peak * r - 1.0).abs() < 0.01, "peak {peak}");
    let b = bends(&samples, &BendConfig::default());
    let dirs: Vec<_> = b.iter().map(|x| x.direction).collect();
    use BendDirection::{Down, Up};
    assert_eq!(dirs, [Up, Down, Down, Up], "{b:#?}");
    for x in &b {
        // 10 % for bends of 3 D to 10 D (the induction-bend tolerance).
        assert!((x.radius_m / r - 1.0).abs() < 0.10, "{x:?}");
        assert!((x.angle_deg - 90.0).abs() < 0.5, "{x:?}");
        assert_eq!(x.kind, BendKind::Induction);
    }
}

#[test]
fn resample_holds_the_step_and_skips_stalls() {
    let mut s = sample(
        &Channel::default(),
        &Channel::default(),
        100.0,
        0.3,
        0.0,
        0.0,
        1,
    );
    // The launch trap: 50 epochs standing at 0 with a different heading first.
    let mut trap: Vec<NavSample> = (0..50)
        .map(|k| NavSample {
            t_ns: k,
            distance_m: 0.0,
            heading_deg: 90.0,
            ..s[0]
        })
        .collect();
    for x in &mut s {
        x.t_ns += 1000;
    }
    // A stall with a slight backward chainage wobble.
    s.insert(
        200,
        NavSample {
            distance_m: s[199].distance_m - 0.01,
            ..s[199]
        },
    );
    trap.extend(s);
    let line = centreline(&trap, 1.0, &BendConfig::default());
    assert_eq!(line.len(), 100, "0..=99 m (the last sample is at 99.9 m)");
    for (k, p) in line.iter().enumerate() {
        assert_eq!(p.distance_m, k as f64);
        // The trap's stale heading (90°) never leaks in.
        assert!(p.heading_deg.abs() < 1e-9 || (p.heading_deg - 360.0).abs() < 1e-9);
    }
    assert_eq!(line[0].t_ns, 1000, "chainage 0 is the last standing epoch");
}

fn plan(seed: u64, length_m: f64, d_m: f64) -> Route {
    let mut rng = Rng::new(seed, Stream::Route);
    route::plan(
        &RoutePlan {
            length_m,
            diameter_m: d_m,
            launch_straight_m: 55.0,
            hdd_depth_m: 20.0,
        },
        &mut rng,
    )
}

/// Matches detected bends to truth arcs by overlap; checks completeness,
/// no false bends, angle, radius, kind and direction. Returns the worst
/// relative radius error per truth radius class (R/D rounded).
fn check_against_truth(truth: &[TruthBend], found: &[Bend], d_m: f64) -> BTreeMap<u32, f64> {
    let mut worst = BTreeMap::new();
    let mut matched = vec![false; found.len()];
    for t in truth.iter().filter(|t| t.angle_deg.abs() >= 2.0) {
        let hits: Vec<usize> = (0..found.len())
            .filter(|&i| found[i].start_m < t.end_m && found[i].end_m > t.start_m)
            .collect();
        assert_eq!(hits.len(), 1, "truth {t:?}: found {hits:?}");
        let b = &found[hits[0]];
        matched[hits[0]] = true;
        let rel = b.radius_m / t.radius_m - 1.0;
        let r_d = (t.radius_m / d_m).round() as u32;
        // Issue 8: 5 % for field bends (40 D), 10 % for induction bends (5 D);
        // the same 10 % for the 3 D U-crossing arcs, 5 % for elastic arcs.
        let tol = if r_d <= 10 { 0.10 } else { 0.05 };
        assert!(rel.abs() < tol, "truth {t:?}\nfound {b:?}");
        let e = worst.entry(r_d).or_insert(0.0f64);
        *e = e.max(rel.abs());
        // The angle is exact but for the attitude noise: 0.003° per sample at
        // each end, and the change of the slow error over the arc (4 sigma).
        let len_m = t.end_m - t.start_m;
        let tol_deg = 0.02 + 4.0 * GM_DEG * (2.0 * (1.0 - (-len_m / GM_LENGTH_M).exp())).sqrt();
        assert!(
            (b.angle_deg - t.angle_deg.abs()).abs() < tol_deg,
            "truth {t:?}\nfound {b:?}"
        );
        let (dir, part) = if t.vertical {
            (
                if t.angle_deg > 0.0 {
                    BendDirection::Up
                } else {
                    BendDirection::Down
                },
                b.angle_v_deg,
            )
        } else {
            (
                if t.angle_deg > 0.0 {
                    BendDirection::Right
                } else {
                    BendDirection::Left
                },
                b.angle_h_deg,
            )
        };
        assert_eq!(b.direction, dir, "{t:?} {b:?}");
        assert!((part - t.angle_deg).abs() < tol_deg, "{t:?} {b:?}");
        assert_eq!(
            b.kind,
            BendKind::from_radius(t.radius_m, d_m),
            "{t:?} {b:?}"
        );
    }
    for (b, m) in found.iter().zip(&matched) {
        assert!(m, "false bend {b:?}");
    }
    worst
}

use std::collections::BTreeMap;

#[test]
fn simulator_routes_every_bend_found_with_its_radius() {
    let d = 1.42;
    for seed in [1, 2, 3] {
        let r = plan(seed, 12_000.0, d);
        let truth = r.bends();
        let kinds: Vec<_> = r.features.iter().map(|f| f.kind).collect();
        assert!(kinds.contains(&route::FeatureKind::HddCrossing));
        assert!(kinds.contains(&route::FeatureKind::UCrossing));
        let samples = sample(&r.heading, &r.pitch, r.length_m, 0.3, 0.003, GM_DEG, seed);
        let found = bends(&samples, &cfg(d));
        let worst = check_against_truth(&truth, &found, d);
        eprintln!(
            "seed {seed}: {} truth arcs, {} bends; worst |radius error| by R/D: {worst:?}",
            truth.len(),
            found.len()
        );
    }
}

#[test]
fn straight_pipe_with_noise_has_no_bends() {
    let h = Channel {
        base_rad: 2.0,
        arcs: vec![],
    };
    for seed in 1..=3 {
        // 20 km, noise ten times the demo run's, plus a 0.03° step in heading
        // (what a marker correction does to the smoothed solution).
        let mut s = sample(&h, &Channel::default(), 20_000.0, 0.3, 0.003, GM_DEG, seed);
        for x in s.iter_mut().skip(30_000) {
            x.heading_deg += 0.03;
        }
        let b = bends(&s, &cfg(1.22));
        assert!(b.is_empty(), "{b:#?}");
        let line = centreline(&s, 1.0, &cfg(1.22));
        let kmax = line.iter().map(|p| p.curvature_per_m).fold(0.0, f64::max);
        // The step shows in the listing (0.03° over the 1 m window is 5e-4 1/m),
        // the noise alone stays below the 1.5e-4 1/m detection threshold.
        assert!(kmax < 1e-3, "max curvature {kmax}");
    }
}

#[test]
fn kinds_by_radius_in_diameters() {
    let d = 1.0;
    assert_eq!(BendKind::from_radius(1.5, d), BendKind::Elbow);
    assert_eq!(BendKind::from_radius(3.0, d), BendKind::Induction);
    assert_eq!(BendKind::from_radius(5.0, d), BendKind::Induction);
    assert_eq!(BendKind::from_radius(40.0, d), BendKind::FieldBend);
    assert_eq!(BendKind::from_radius(400.0, d), BendKind::Elastic);
}

#[test]
fn stream_holds_only_a_window() {
    // 20 km at 0.3 m: the stream keeps a few grid points and steps, never the run.
    let h = Channel {
        base_rad: 1.0,
        arcs: vec![],
    };
    let s = sample(&h, &Channel::default(), 20_000.0, 0.3, 0.003, GM_DEG, 1);
    let c = BendConfig::default();
    let mut st = CentrelineStream::new(1.0, &c);
    let mut n = 0;
    for x in &s {
        n += st.push(x).len();
        // half = 1 step either side at 1 m: at most a handful of entries.
        assert!(
            st.grid.len() <= 4 && st.steps.len() <= 5,
            "{} {}",
            st.grid.len(),
            st.steps.len()
        );
    }
    n += st.finish().len();
    assert_eq!(n, centreline(&s, 1.0, &c).len());
    assert_eq!(n, 20_000);
}

#[test]
fn combined_bend_is_one_bend_with_the_total_turn() {
    // Heading +20° and pitch +10° over the same 10.5 m: one bend turning right and up.
    let len_m = 30.0 * 20f64.to_radians();
    let mut h = Channel {
        base_rad: 0.5,
        arcs: vec![],
    };
    h.add(100.0, 20f64.to_radians(), 30.0);
    let mut p = Channel::default();
    p.add(100.0, 10f64.to_radians(), len_m / 10f64.to_radians());
    let samples = sample(&h, &p, 220.0, 0.3, 0.003, GM_DEG, 4);
    let b = bends(&samples, &cfg(1.0));
    assert_eq!(b.len(), 1, "{b:#?}");
    let t0 = tangent(h.eval(90.0).0.to_degrees(), 0.0);
    let t1 = tangent(h.eval(130.0).0.to_degrees(), 10.0);
    let want_deg = t0.angle(&t1).to_degrees();
    assert_eq!(b[0].direction, BendDirection::Combined);
    // Noise as in the route tests: 0.05° bound.
    assert!(
        (b[0].angle_deg - want_deg).abs() < 0.05,
        "{:?} vs {want_deg}",
        b[0]
    );
    assert!((b[0].angle_v_deg - 10.0).abs() < 0.05);
    // Horizontal part: ∫cos(pitch) dψ, between cos 10° and 1 times 20°.
    assert!(b[0].angle_h_deg > 20.0 * 10f64.to_radians().cos() && b[0].angle_h_deg < 20.0);
    // The arc's radius: its length over the total turn (10 % as for 5-10 D bends).
    let want_r = len_m / want_deg.to_radians();
    assert!(
        (b[0].radius_m / want_r - 1.0).abs() < 0.10,
        "{:?} vs {want_r}",
        b[0]
    );
}

// ------------------------------------------------ whole-grid reference

fn resample(samples: &[NavSample], step_m: f64) -> Vec<GridPoint> {
    let mut r = Resampler::new(step_m);
    let mut out = Vec::new();
    for s in samples {
        r.push(s, &mut out);
    }
    r.finish(&mut out);
    out
}

fn step_curvatures(grid: &[GridPoint]) -> Vec<(f64, f64)> {
    let mut st = Stepper::new();
    grid.windows(2).map(|w| st.step(&w[0], &w[1])).collect()
}

/// Centred moving average over `half` steps either side (fewer at the ends).
fn moving_average(x: &[(f64, f64)], half: usize) -> Vec<(f64, f64)> {
    (0..x.len())
        .map(|c| window_mean(|j| x[j], c, half, x.len()))
        .collect()
}

/// The bend list on the whole analysis grid at once: the implementation
/// before the two-pass stream, kept as its reference.
fn bends_whole_grid(samples: &[NavSample], cfg: &BendConfig) -> Vec<Bend> {
    let step = cfg.analysis_step_m;
    let grid = resample(samples, step);
    if grid.len() < 3 {
        return vec![];
    }
    let steps = step_curvatures(&grid);
    let half = ((0.5 * cfg.window_m / step).round() as usize).max(1);
    let avg = moving_average(&steps, half);
    let mag: Vec<f64> = avg.iter().map(|(h, v)| h.hypot(*v)).collect();
    // Regions of steps [i0, i1) above the thresholds, with hysteresis; a
    // region also ends where the averaged curvature vector reverses (an S of
    // two back-to-back bends passes through zero between two samples).
    let same_way = |a: usize, b: usize| avg[a].0 * avg[b].0 + avg[a].1 * avg[b].1 > 0.0;
    let mut regions: Vec<(usize, usize)> = Vec::new();
    let mut i = 0;
    while i < mag.len() {
        if mag[i] <= cfg.kappa_on_per_m {
            i += 1;
            continue;
        }
        let floor = regions.last().map_or(0, |r| r.1);
        let mut i0 = i;
        while i0 > floor && mag[i0 - 1] > cfg.kappa_off_per_m && same_way(i0 - 1, i0) {
            i0 -= 1;
        }
        let mut i1 = i + 1;
        while i1 < mag.len() && mag[i1] > cfg.kappa_off_per_m && same_way(i1 - 1, i1) {
            i1 += 1;
        }
        regions.push((i0, i1));
        i = i1;
    }
    // Accumulated horizontal and vertical turn at each grid point, rad.
    let mut acc = vec![(0.0, 0.0); grid.len()];
    for (j, (kh, kv)) in steps.iter().enumerate() {
        let ds = grid[j + 1].p.distance_m - grid[j].p.distance_m;
        acc[j + 1] = (acc[j].0 + kh * ds, acc[j].1 + kv * ds);
    }
    let d = cfg.outer_diameter_m;
    let mut out = Vec::new();
    for (r, &(i0, i1)) in regions.iter().enumerate() {
        // Step j spans grid points j and j+1: the region spans points i0..=i1.
        let (p0, p1) = (i0, i1.min(grid.len() - 1));
        let angle_rad = {
            let (t0, t1) = (grid[p0].t, grid[p1].t);
            t0.cross(&t1).norm().atan2(t0.dot(&t1))
        };
        if angle_rad.to_degrees() < cfg.min_angle_deg {
            continue;
        }
        let (ah, av) = (acc[p1].0 - acc[p0].0, acc[p1].1 - acc[p0].1);
        // Fit window: the region plus margins, at most half-way to the neighbours.
        let margin = (p1 - p0).max((5.0 / step) as usize);
        let prev_end = if r > 0 { regions[r - 1].1 } else { 0 };
        let next_start = regions.get(r + 1).map_or(grid.len() - 1, |x| x.0);
        let f0 = p0
            .saturating_sub(margin)
            .max(prev_end + (p0.saturating_sub(prev_end)) / 2);
        let f1 = (p1 + margin)
            .min(next_start - next_start.saturating_sub(p1) / 2)
            .min(grid.len() - 1);
        let norm = ah.hypot(av).max(1e-12);
        let (uh, uv) = (ah / norm, av / norm);
        let s: Vec<f64> = (f0..=f1).map(|j| grid[j].p.distance_m).collect();
        let a: Vec<f64> = (f0..=f1).map(|j| acc[j].0 * uh + acc[j].1 * uv).collect();
        // Start from the half-maximum span of the averaged curvature.
        let peak = mag[i0..i1].iter().cloned().fold(0.0, f64::max);
        let above: Vec<usize> = (i0..i1).filter(|&j| mag[j] >= 0.5 * peak).collect();
        let (j0, j1) = (above[0], above[above.len() - 1] + 1);
        let (s1, s2) = fit_arc(
            &s,
            &a,
            grid[j0].p.distance_m,
            grid[j1.min(grid.len() - 1)].p.distance_m,
            step,
        );
        let delta = ramp_fit(&s, &a, s1, s2).2;
        let radius_m = (s2 - s1) / delta.abs().max(1e-12);
        let direction = BendDirection::of_turn(ah, av);
        let mid = &grid[(p0 + p1) / 2].p;
        out.push(Bend {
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
            latitude_deg: mid.latitude_deg,
            longitude_deg: mid.longitude_deg,
            height_m: mid.height_m,
        });
    }
    out
}

#[test]
fn two_pass_bends_equal_the_whole_grid_analysis() {
    // Simulated routes (HDD and U-crossings among the bends), a straight with
    // a marker-like heading step (regions below the minimum angle), and a
    // route with stalls and a chainage gap: bit-identical bends.
    let d = 1.42;
    let mut runs: Vec<Vec<NavSample>> = [1, 2, 3]
        .iter()
        .map(|&seed| {
            let r = plan(seed, 12_000.0, d);
            sample(&r.heading, &r.pitch, r.length_m, 0.3, 0.003, GM_DEG, seed)
        })
        .collect();
    let h = Channel {
        base_rad: 2.0,
        arcs: vec![],
    };
    let mut straight = sample(&h, &Channel::default(), 5_000.0, 0.3, 0.003, GM_DEG, 4);
    for x in straight.iter_mut().skip(8_000) {
        x.heading_deg += 0.03;
    }
    runs.push(straight);
    let mut stalls = runs[0].clone();
    for (k, x) in stalls.iter_mut().enumerate() {
        if (1000..1200).contains(&k) {
            x.distance_m = 300.0;
        }
        if k >= 20_000 {
            x.distance_m += 7.3;
        }
    }
    runs.push(stalls);
    for (i, s) in runs.iter().enumerate() {
        let want = bends_whole_grid(s, &cfg(d));
        let mut scan = BendScan::new(&cfg(d));
        let mut points = Vec::new();
        for x in s {
            scan.push(x, &mut points);
            // The scan holds a few grid points, never the run.
            assert!(scan.stream.pending.len() <= 4 && scan.stream.steps.len() <= 6);
        }
        let regions = scan.finish(&mut points);
        assert_eq!(regions.count(), want.len(), "run {i}");
        // The points round-trip through their array form (as spilled).
        let points: Vec<FitPoint> = points
            .iter()
            .map(|p| FitPoint::from_array(&p.to_array()))
            .collect();
        let mut fit = regions.fitter();
        for p in &points {
            fit.push(p);
        }
        let got = fit.finish();
        assert!(i == 3 || want.len() > 5, "run {i}: {} bends", want.len());
        assert_eq!(got, want, "run {i}");
        assert_eq!(bends(s, &cfg(d)), want, "run {i}");
    }
}
