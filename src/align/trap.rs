//! Launch-trap phase detection (mission brief, "Initial alignment in the
//! launch trap"): warm-up while the sensors self-heat, vibration while gas is
//! let in, quiet. Works on one-second bin statistics of invariant
//! characteristics of the readings (the norms of specific force and angular
//! rate, their within-bin spread, the drift of the bin means), so a 40 min trap
//! at 200 Hz is 2400 small records, not 480 000 samples.

use nalgebra::Vector3;

use crate::ins::ImuIncrement;

/// Statistics of the IMU samples of one whole second of time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bin {
    /// End times of the first and last sample in the bin, ns (a bin holds the
    /// samples whose end time falls in one whole second).
    pub first_ns: u64,
    pub last_ns: u64,
    /// Σ Δt, s; Σ Δθ, rad; Σ Δv, m/s.
    pub dt_s: f64,
    pub dtheta_rad: Vector3<f64>,
    pub dv_m_s: Vector3<f64>,
    /// Samples and the within-bin standard deviation of |f| (m/s²) and |ω| (rad/s).
    pub n: u32,
    pub f_norm_std_m_s2: f64,
    pub w_norm_std_rad_s: f64,
}

impl Bin {
    /// Mean specific force, m/s².
    pub fn mean_f(&self) -> Vector3<f64> {
        self.dv_m_s / self.dt_s
    }
    /// Mean angular rate, rad/s.
    pub fn mean_w(&self) -> Vector3<f64> {
        self.dtheta_rad / self.dt_s
    }
}

/// Welford running mean and variance.
#[derive(Clone, Copy, Debug, Default)]
struct Welford {
    n: u32,
    mean: f64,
    m2: f64,
}

impl Welford {
    fn add(&mut self, x: f64) {
        self.n += 1;
        let d = x - self.mean;
        self.mean += d / self.n as f64;
        self.m2 += d * (x - self.mean);
    }
    fn std(&self) -> f64 {
        if self.n > 1 {
            (self.m2 / (self.n - 1) as f64).sqrt()
        } else {
            0.0
        }
    }
}

/// Builds one-second [`Bin`]s from a stream of IMU samples (binned by the
/// whole second of the sample end time).
#[derive(Clone, Debug, Default)]
pub struct Binner {
    sec: Option<u64>,
    bin: Option<Bin>,
    f: Welford,
    w: Welford,
}

impl Binner {
    /// Adds a sample; returns the previous bin when this sample starts a new one.
    pub fn add(&mut self, s: &ImuIncrement) -> Option<Bin> {
        let sec = s.t_ns / 1_000_000_000;
        let done = if self.sec != Some(sec) {
            self.sec = Some(sec);
            self.take()
        } else {
            None
        };
        let b = self.bin.get_or_insert(Bin {
            first_ns: s.t_ns,
            last_ns: s.t_ns,
            dt_s: 0.0,
            dtheta_rad: Vector3::zeros(),
            dv_m_s: Vector3::zeros(),
            n: 0,
            f_norm_std_m_s2: 0.0,
            w_norm_std_rad_s: 0.0,
        });
        b.last_ns = s.t_ns;
        b.dt_s += s.dt_s;
        b.dtheta_rad += s.dtheta_rad;
        b.dv_m_s += s.dv_m_s;
        b.n += 1;
        self.f.add(s.dv_m_s.norm() / s.dt_s);
        self.w.add(s.dtheta_rad.norm() / s.dt_s);
        done
    }

    /// The bin in progress, closed.
    pub fn take(&mut self) -> Option<Bin> {
        let mut b = self.bin.take()?;
        b.f_norm_std_m_s2 = self.f.std();
        b.w_norm_std_rad_s = self.w.std();
        self.f = Welford::default();
        self.w = Welford::default();
        Some(b)
    }
}

/// Tuning of the detection.
#[derive(Clone, Copy, Debug)]
pub struct DetectConfig {
    /// A bin vibrates when its spread exceeds this multiple of the noise floor
    /// (the 10th percentile of the spreads). The spread of 200 samples' norm
    /// scatters by 1/√(2·199) ≈ 5 % about the floor, so 4 is never reached by noise.
    pub vibration_ratio: f64,
    /// Median filter length over the per-bin vibration score, bins (odd).
    pub median_bins: usize,
    /// Block length of the mean-drift (warm-up) test, s.
    pub block_s: usize,
    /// Reference span at the end of the quiet candidate for the drift test, s.
    pub reference_s: usize,
    /// In-run bias wander allowed between a block and the reference (1σ), on
    /// top of the white noise: rad/s for the gyros, m/s² for the accelerometers.
    pub gyro_wander_rad_s: f64,
    pub accel_wander_m_s2: f64,
    /// χ²(6 dof) bound of a block's drift from the reference still counted as
    /// warmed up (p = 1e-3).
    pub drift_chi2: f64,
    /// Shortest quiet interval the alignment accepts without a warning, s.
    pub min_quiet_s: f64,
}

impl Default for DetectConfig {
    fn default() -> Self {
        Self {
            vibration_ratio: 4.0,
            median_bins: 5,
            block_s: 60,
            reference_s: 300,
            gyro_wander_rad_s: 0.0,
            accel_wander_m_s2: 0.0,
            drift_chi2: 22.46,
            min_quiet_s: 120.0,
        }
    }
}

impl DetectConfig {
    /// The defaults with the in-run wander of the IMU class (its Gauss–Markov σ).
    pub fn for_class(class: &super::fine::ImuClass) -> Self {
        Self {
            gyro_wander_rad_s: class.gyro_instability_rad_s,
            accel_wander_m_s2: class.accel_instability_m_s2,
            ..Self::default()
        }
    }
}

/// The detected launch-trap phases, ns (bin boundaries).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Phases {
    /// Start of the data considered (first bin).
    pub start_ns: u64,
    /// The self-heating transient: from power-on to where the bin means stop drifting.
    pub warmup_end_ns: u64,
    /// The vibration phase before the quiet interval (None: no vibration found).
    pub vibration: Option<(u64, u64)>,
    /// The quiet interval: its start and end (end = the end of the data, just before departure).
    pub quiet_start_ns: u64,
    pub quiet_end_ns: u64,
    /// False when no quiet interval of `min_quiet_s` ends at departure and the
    /// interval is the best one found elsewhere (a warning).
    pub quiet_ends_at_departure: bool,
    pub quiet_s: f64,
    /// Median vibration score of the vibrating bins over the noise floor
    /// (0 without vibration): how clearly the phases separate.
    pub vibration_contrast: f64,
    /// Seconds between the last bin above the threshold and the last bin above
    /// half of it: the sharpness of the quiet start.
    pub boundary_uncertainty_s: f64,
    /// "high", "medium" or "low", with the reasons in `notes`.
    pub confidence: String,
    pub notes: Vec<String>,
}

fn percentile(v: &[f64], p: f64) -> f64 {
    let mut s: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if s.is_empty() {
        return 0.0;
    }
    s.sort_by(f64::total_cmp);
    s[((s.len() - 1) as f64 * p).round() as usize]
}

/// Finds the phases in the bins (time order, all before departure).
/// Vibration: the spreads of |f| and |ω| over their noise floors, median
/// filtered; the quiet interval is the run of calm bins that ends at the last
/// bin, cut at its start where the means still drift (warm-up). Returns None
/// without bins.
pub fn detect(bins: &[Bin], cfg: &DetectConfig) -> Option<Phases> {
    let (first, last) = (bins.first()?, bins.last()?);
    let floor_f = percentile(
        &bins.iter().map(|b| b.f_norm_std_m_s2).collect::<Vec<_>>(),
        0.1,
    )
    .max(1e-12);
    let floor_w = percentile(
        &bins.iter().map(|b| b.w_norm_std_rad_s).collect::<Vec<_>>(),
        0.1,
    )
    .max(1e-15);
    let raw: Vec<f64> = bins
        .iter()
        .map(|b| (b.f_norm_std_m_s2 / floor_f).max(b.w_norm_std_rad_s / floor_w))
        .collect();
    // Median filter: one bump does not make a vibration phase, one calm bin does not end it.
    let h = cfg.median_bins / 2;
    let score: Vec<f64> = (0..raw.len())
        .map(|i| {
            let w = &raw[i.saturating_sub(h)..(i + h + 1).min(raw.len())];
            percentile(w, 0.5)
        })
        .collect();
    let vib = |i: usize| score[i] > cfg.vibration_ratio;
    let mut notes = vec![];
    // Calm runs [a, b) of bins.
    let mut runs: Vec<(usize, usize)> = vec![];
    let mut i = 0;
    while i < bins.len() {
        if vib(i) {
            i += 1;
            continue;
        }
        let a = i;
        while i < bins.len() && !vib(i) {
            i += 1;
        }
        runs.push((a, i));
    }
    let span_s = |a: usize, b: usize| (bins[b - 1].last_ns - bins[a].first_ns) as f64 * 1e-9;
    let mut at_departure = true;
    let (qa, qb) = match runs.last() {
        Some(&(a, b)) if b == bins.len() && span_s(a, b) >= cfg.min_quiet_s => (a, b),
        _ => {
            at_departure = false;
            // The best interval there is: the longest calm run, else the calmest bins.
            match runs.iter().max_by_key(|(a, b)| b - a) {
                Some(&(a, b)) => (a, b),
                None => {
                    let n = (cfg.min_quiet_s as usize).clamp(1, bins.len());
                    (bins.len() - n, bins.len())
                }
            }
        }
    };
    if !at_departure {
        notes.push(format!(
            "no quiet interval of {:.0} s or more ends at departure; using the best interval found ({:.0} s)",
            cfg.min_quiet_s,
            span_s(qa, qb)
        ));
    }
    // The vibration phase: the vibrating bins before the quiet interval, back to the previous calm run.
    let vibration = (qa > 0 && vib(qa - 1)).then(|| {
        let mut a = qa - 1;
        while a > 0 && vib(a - 1) {
            a -= 1;
        }
        (a, qa)
    });
    let vibration_contrast = vibration
        .map(|(a, b)| percentile(&score[a..b], 0.5))
        .unwrap_or(0.0);
    let boundary_uncertainty_s = vibration
        .map(|(_, b)| {
            let calm_from = (qa..qb)
                .find(|&k| raw[k..qb].iter().all(|&s| s <= 0.5 * cfg.vibration_ratio))
                .unwrap_or(qb - 1);
            (bins[calm_from].first_ns - bins[b - 1].last_ns) as f64 * 1e-9
        })
        .unwrap_or(0.0);
    // Warm-up: blocks of the quiet candidate whose means still drift from the
    // reference at its end beyond noise + wander (χ², 6 dof).
    let wa = warmup_end(&bins[qa..qb], cfg).map_or(qa, |k| qa + k);
    if wa > qa {
        notes.push(format!(
            "the bin means drift (warm-up) for {:.0} s after the calm interval starts: the quiet interval starts later",
            (bins[wa].first_ns - bins[qa].first_ns) as f64 * 1e-9
        ));
    }
    let quiet_s = span_s(wa, qb);
    let confidence = if !at_departure || quiet_s < cfg.min_quiet_s {
        "low"
    } else if quiet_s >= 600.0 && (vibration.is_none() || vibration_contrast >= 10.0) {
        "high"
    } else {
        notes.push(if quiet_s < 600.0 {
            format!("the quiet interval is {quiet_s:.0} s, under 10 min")
        } else {
            format!("the vibration is only {vibration_contrast:.1} times the noise floor")
        });
        "medium"
    };
    if vibration.is_none() {
        notes.push("no vibration phase found before the quiet interval".into());
    }
    Some(Phases {
        start_ns: first.first_ns,
        warmup_end_ns: if vibration.is_some() && wa == qa {
            // Warmed up before the vibration: its end is not observable here.
            bins[vibration.map_or(qa, |v| v.0)].first_ns
        } else {
            bins[wa].first_ns
        },
        vibration: vibration.map(|(a, b)| (bins[a].first_ns, bins[b - 1].last_ns)),
        quiet_start_ns: if wa == qa && qa > 0 {
            bins[qa - 1].last_ns
        } else {
            bins[wa].first_ns
        },
        quiet_end_ns: bins[qb - 1].last_ns.min(last.last_ns),
        quiet_ends_at_departure: at_departure,
        quiet_s,
        vibration_contrast,
        boundary_uncertainty_s,
        confidence: confidence.into(),
        notes,
    })
}

/// Index of the first block start after which no block of `bins` drifts
/// from the reference at the end (None: no drift found).
fn warmup_end(bins: &[Bin], cfg: &DetectConfig) -> Option<usize> {
    let nb = cfg.block_s.max(1);
    let nr = cfg.reference_s.max(nb);
    if bins.len() < nr + nb {
        return None;
    }
    let mean = |bs: &[Bin]| {
        let dt: f64 = bs.iter().map(|b| b.dt_s).sum();
        let w: Vector3<f64> = bs.iter().map(|b| b.dtheta_rad).sum::<Vector3<f64>>() / dt;
        let f: Vector3<f64> = bs.iter().map(|b| b.dv_m_s).sum::<Vector3<f64>>() / dt;
        (w, f, dt)
    };
    let (w_ref, f_ref, t_ref) = mean(&bins[bins.len() - nr..]);
    // White-noise variance of a 1 s bin mean from the spread of the bins in
    // the reference (per axis, averaged): var(bin) ≈ mean squared deviation.
    let refs = &bins[bins.len() - nr..];
    let var = |g: &dyn Fn(&Bin) -> Vector3<f64>, m: &Vector3<f64>| {
        refs.iter().map(|b| (g(b) - m).norm_squared()).sum::<f64>() / (3.0 * (nr - 1) as f64)
    };
    let var_w = var(&|b: &Bin| b.mean_w(), &w_ref);
    let var_f = var(&|b: &Bin| b.mean_f(), &f_ref);
    let mut end = None;
    let mut k = 0;
    while k + nb <= bins.len() - nr {
        let (w, f, t) = mean(&bins[k..k + nb]);
        // Variance of a block mean minus the reference mean: white parts
        // scale with 1/T (bins of 1 s), plus twice the wander.
        let sw = var_w * (1.0 / t + 1.0 / t_ref) + 2.0 * cfg.gyro_wander_rad_s.powi(2);
        let sf = var_f * (1.0 / t + 1.0 / t_ref) + 2.0 * cfg.accel_wander_m_s2.powi(2);
        let chi2 = (w - w_ref).norm_squared() / sw.max(1e-300)
            + (f - f_ref).norm_squared() / sf.max(1e-300);
        if chi2 > cfg.drift_chi2 {
            end = Some(k + nb);
        }
        k += nb;
    }
    end
}

/// Most bins kept: 6 h of launch trap (≈ 0.5 MB); older ones are dropped.
pub const MAX_BINS: usize = 6 * 3600;

/// The bins of a stream of samples at rest, bounded to the last [`MAX_BINS`].
#[derive(Clone, Debug, Default)]
pub struct TrapBins {
    binner: Binner,
    bins: std::collections::VecDeque<Bin>,
}

impl TrapBins {
    pub fn add(&mut self, s: &ImuIncrement) {
        if let Some(b) = self.binner.add(s) {
            self.push(b);
        }
    }

    fn push(&mut self, b: Bin) {
        self.bins.push_back(b);
        if self.bins.len() > MAX_BINS {
            self.bins.pop_front();
        }
    }

    /// Every bin, the one in progress closed.
    pub fn finish(mut self) -> Vec<Bin> {
        if let Some(b) = self.binner.take() {
            self.push(b);
        }
        self.bins.into()
    }
}

/// Departure from the IMU alone (a run without `/odometer`, navigated free
/// inertial): the tool has left the trap at the first one-second bin whose
/// mean specific force or angular rate departs from the mean of the quiet
/// bins before it by more than [`MOTION_ACCEL_M_S2`] or [`MOTION_RATE_RAD_S`],
/// once at least [`MOTION_MIN_QUIET_S`] quiet bins precede it. A bin that
/// departs sooner, or shakes within itself (the vibration of the gas let-in,
/// [`MOTION_MAX_SPREAD_M_S2`]), restarts the quiet stretch.
#[derive(Clone, Debug, Default)]
pub struct MotionDetector {
    binner: Binner,
    /// Mean specific force and angular rate of the quiet bins so far (the
    /// last [`MOTION_MAX_QUIET_S`] of them).
    quiet: std::collections::VecDeque<(Vector3<f64>, Vector3<f64>)>,
}

/// 1 mg: a pig's start (0.05-0.5 m/s²) crosses it within about a second; the
/// 1 s mean of a quiet medium-grade IMU wanders by ~1e-4 m/s² (noise,
/// warm-up drift over a minute: 20 µg).
pub const MOTION_ACCEL_M_S2: f64 = 0.0098;
/// 0.03 deg/s, some 7 times the Earth rate: far above a quiet gyro's 1 s mean.
pub const MOTION_RATE_RAD_S: f64 = 5e-4;
/// Within-bin spread of |f| above which a bin is vibration (the gas let-in
/// shakes the tool by ~0.3 m/s²; a quiet IMU's samples spread by ~0.003).
pub const MOTION_MAX_SPREAD_M_S2: f64 = 0.03;
/// Quiet time needed before a departure counts, s.
pub const MOTION_MIN_QUIET_S: usize = 60;
const MOTION_MAX_QUIET_S: usize = 120;

impl MotionDetector {
    /// Feeds one sample; returns the departure time (the first sample time
    /// of the first moving bin, ns) when found.
    pub fn add(&mut self, s: &ImuIncrement) -> Option<u64> {
        let bin = self.binner.add(s)?;
        let (f, w) = (bin.mean_f(), bin.mean_w());
        let n = self.quiet.len() as f64;
        if n > 0.0 {
            let (sf, sw) = self
                .quiet
                .iter()
                .fold((Vector3::zeros(), Vector3::zeros()), |(a, b), (x, y)| {
                    (a + x, b + y)
                });
            let moved =
                (f - sf / n).norm() > MOTION_ACCEL_M_S2 || (w - sw / n).norm() > MOTION_RATE_RAD_S;
            // Shaking within the bin is the gas let-in, not a start.
            let shaking = bin.f_norm_std_m_s2 > MOTION_MAX_SPREAD_M_S2;
            if moved || shaking {
                if !shaking && self.quiet.len() >= MOTION_MIN_QUIET_S {
                    return Some(bin.first_ns);
                }
                self.quiet.clear();
            }
        }
        self.quiet.push_back((f, w));
        if self.quiet.len() > MOTION_MAX_QUIET_S {
            self.quiet.pop_front();
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Deterministic Gaussian noise (Box–Muller on an LCG), for the test data.
    struct Noise(u64);
    impl Noise {
        fn uniform(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((self.0 >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        }
        fn gauss(&mut self, s: f64) -> f64 {
            let (u1, u2) = (self.uniform(), self.uniform());
            s * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
        }
    }

    /// A trap at 100 Hz: warm-up (gyro transient `amp` rad/s, τ 300 s), vibration
    /// (0.3 m/s², 3e-3 rad/s white per sample), quiet; returns the bins.
    fn trap(warm_s: u64, vib_s: u64, quiet_s: u64, amp: f64) -> Vec<Bin> {
        let mut n = Noise(7);
        let mut b = Binner::default();
        let mut bins = vec![];
        let dt = 0.01;
        let f0 = Vector3::new(0.1, 0.2, 9.8);
        let w0 = Vector3::new(3e-5, 4e-5, 5e-5);
        let total = (warm_s + vib_s + quiet_s) * 100;
        for k in 1..=total {
            let t = k as f64 * dt;
            let vib = t > warm_s as f64 && t <= (warm_s + vib_s) as f64;
            let (sf, sw) = if vib { (0.3, 3e-3) } else { (3e-3, 2e-5) };
            let warm = amp * (-t / 300.0).exp();
            let f = f0 + Vector3::from_fn(|_, _| n.gauss(sf));
            let w = w0 + Vector3::repeat(warm) + Vector3::from_fn(|_, _| n.gauss(sw));
            let s = ImuIncrement {
                t_ns: k * 10_000_000,
                dt_s: dt,
                dtheta_rad: w * dt,
                dv_m_s: f * dt,
            };
            if let Some(x) = b.add(&s) {
                bins.push(x);
            }
        }
        bins.extend(b.take());
        bins
    }

    #[test]
    fn bins_hold_sums_and_spreads() {
        let bins = trap(0, 0, 10, 0.0);
        assert_eq!(bins.len(), 11); // (0,1) s holds 99 samples, then 10 full seconds minus one
        let b = &bins[3];
        assert_eq!(b.n, 100);
        assert!((b.dt_s - 1.0).abs() < 1e-12);
        // Mean of 100 samples of σ 3e-3: within 4σ/√100 of the true 9.8.
        assert!((b.mean_f().z - 9.8).abs() < 4.0 * 3e-3 / 10.0);
        // |f| ≈ f_z, so its spread is the per-sample σ within the χ scatter (±25 % at 100 samples).
        assert!(
            (b.f_norm_std_m_s2 / 3e-3 - 1.0).abs() < 0.25,
            "{}",
            b.f_norm_std_m_s2
        );
    }

    #[test]
    fn quiet_start_is_found_at_the_end_of_the_vibration() {
        let bins = trap(300, 200, 700, 1e-6);
        let p = detect(&bins, &DetectConfig::default()).unwrap();
        // The bins are 1 s and the median filter shifts the edge by at most 2 bins.
        let q0 = p.quiet_start_ns as f64 * 1e-9;
        assert!((q0 - 500.0).abs() <= 3.0, "{p:?}");
        let (v0, v1) = p.vibration.unwrap();
        assert!((v0 as f64 * 1e-9 - 300.0).abs() <= 3.0 && (v1 as f64 * 1e-9 - 500.0).abs() <= 3.0);
        assert!(p.quiet_ends_at_departure);
        assert_eq!(p.confidence, "high");
        // Contrast: 0.3 / 3e-3 = 100 on |f|.
        assert!(p.vibration_contrast > 50.0, "{}", p.vibration_contrast);
    }

    #[test]
    fn warm_up_drift_moves_the_quiet_start() {
        // No vibration; a 3e-5 rad/s transient on each axis decaying with τ = 300 s.
        // Per-bin noise 2e-5/√100 = 2e-6 rad/s per axis, so a 60 s block minus the
        // 300 s reference has σ ≈ 2.8e-7: the drift passes the χ²(6) bound 22.5
        // (≈ 4.1σ of the norm over √3 axes) until 3e-5·√3·e^{-t/300} ≈ 1.15e-6,
        // t ≈ 300 ln 45 ≈ 1140 s (± a block and the noise of the bound).
        let bins = trap(0, 0, 2000, 3e-5);
        let p = detect(&bins, &DetectConfig::default()).unwrap();
        let q0 = p.quiet_start_ns as f64 * 1e-9;
        assert!(p.vibration.is_none());
        assert!((1000.0..=1250.0).contains(&q0), "{p:?}");
        // Without the transient the whole record is quiet.
        let p = detect(&trap(0, 0, 2000, 0.0), &DetectConfig::default()).unwrap();
        assert!(p.quiet_start_ns < 200_000_000_000, "{p:?}");
    }

    #[test]
    fn short_quiet_falls_back_to_the_best_interval() {
        // 60 s quiet at the end: under the 120 s minimum; the 600 s before the
        // vibration are the longest calm stretch.
        let bins = trap(600, 300, 60, 0.0);
        let p = detect(&bins, &DetectConfig::default()).unwrap();
        assert!(!p.quiet_ends_at_departure);
        assert_eq!(p.confidence, "low");
        assert!(
            p.quiet_end_ns <= 601_000_000_000 && p.quiet_s > 500.0,
            "{p:?}"
        );
        assert!(p.notes[0].contains("no quiet interval"), "{:?}", p.notes);
    }

    #[test]
    fn motion_is_found_after_the_quiet_not_in_the_vibration() {
        // 100 s of quiet warm-up, 20 s of vibration (0.3 m/s² per sample), 300 s quiet, then a start
        // with a = 0.2 m/s² · min(1, t/5 s) along x: the departure is the bin
        // where the mean acceleration first passes 1 mg (within the first
        // second of the ramp: 0.2 m/s² · t/5 > 0.0098 from t = 0.25 s),
        // never at the vibration's onset (60 s of quiet precede it, but it
        // shakes) nor in it.
        let mut n = Noise(3);
        let mut d = MotionDetector::default();
        let dt = 0.01;
        let f0 = Vector3::new(0.1, 0.2, 9.8);
        let t_go = 420.0;
        let mut found = None;
        for k in 1..=50_000u64 {
            let t = k as f64 * dt;
            let sf = if (100.0..=120.0).contains(&t) {
                0.3
            } else {
                3e-3
            };
            let a = if t > t_go {
                0.2 * ((t - t_go) / 5.0).min(1.0)
            } else {
                0.0
            };
            let f = f0 + Vector3::new(a, 0.0, 0.0) + Vector3::from_fn(|_, _| n.gauss(sf));
            let s = ImuIncrement {
                t_ns: k * 10_000_000,
                dt_s: dt,
                dtheta_rad: Vector3::new(3e-5, 4e-5, 5e-5) * dt,
                dv_m_s: f * dt,
            };
            if let Some(t_ns) = d.add(&s) {
                found = Some(t_ns);
                break;
            }
        }
        let t = found.expect("departure found") as f64 * 1e-9;
        assert!(
            (t_go - 0.01..=t_go + 1.0).contains(&t),
            "departure at {t} s"
        );
    }
}
