//! Innovation statistics (issue 11 item 2): per measurement type, the
//! normalized innovation squared (NIS) of every applied update, summed over
//! windows of chainage, against its expected value.
//!
//! For a consistent filter each scalar innovation ν with predicted variance
//! S = H P Hᵀ + R has E[ν²/S] = 1 (Bar-Shalom, Li & Kirubarajan 2001, §5.4.2),
//! so a window's NIS sum has expectation equal to its number of scalar
//! updates. The sum uses the marginal S of each component (the diagonal of
//! the innovation covariance before the update), so it needs no matrix
//! inverse. Windows are fixed chainage bins (`[k W, (k + 1) W)`, k ≥ 0), the
//! same in both directions of time, so the forward and backward windows line up.

use crate::msg;

/// The measurement types with their own statistics.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Measurement {
    /// Odometer as velocity (zIV), along-track component.
    OdometerVelocity,
    /// Odometer as position (zIII).
    OdometerPosition,
    /// The non-holonomic constraint (lateral and vertical body velocity).
    NonHolonomic,
    /// Zero velocity while the tool stands still.
    ZeroVelocity,
    /// Marker fixes (zI/zII), applied ones only (rejected ones are reported
    /// with the markers).
    Marker,
}

impl Measurement {
    pub const ALL: [Measurement; 5] = [
        Measurement::OdometerVelocity,
        Measurement::OdometerPosition,
        Measurement::NonHolonomic,
        Measurement::ZeroVelocity,
        Measurement::Marker,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Measurement::OdometerVelocity => "odometer_velocity",
            Measurement::OdometerPosition => "odometer_position",
            Measurement::NonHolonomic => "non_holonomic",
            Measurement::ZeroVelocity => "zero_velocity",
            Measurement::Marker => "marker",
        }
    }

    fn index(self) -> usize {
        self as usize
    }
}

/// Default window length of the statistics, m of chainage.
pub const WINDOW_M: f64 = 1000.0;

#[derive(Clone, Copy, Debug)]
struct Open {
    bin: i64,
    last_t_ns: u64,
    count: u32,
    nis_sum: f64,
}

/// Accumulates one pass's updates into windows.
#[derive(Clone, Debug)]
pub struct InnovationLog {
    window_m: f64,
    open: [Option<Open>; 5],
    closed: Vec<(Measurement, Open)>,
    totals: [(u64, f64); 5],
}

impl Default for InnovationLog {
    fn default() -> Self {
        Self::new(WINDOW_M)
    }
}

impl InnovationLog {
    pub fn new(window_m: f64) -> Self {
        Self {
            window_m,
            open: [None; 5],
            closed: Vec::new(),
            totals: [(0, 0.0); 5],
        }
    }

    /// Records `count` scalar updates with NIS sum `nis_sum` at chainage
    /// `distance_m`. Non-finite sums (a singular S) are not recorded.
    pub fn add(&mut self, kind: Measurement, t_ns: u64, distance_m: f64, nis_sum: f64, count: u32) {
        if !nis_sum.is_finite() || count == 0 || !distance_m.is_finite() {
            return;
        }
        // Chainage before the launch (the backward filter's own chainage can
        // end a few mm below 0) belongs to the first window.
        let bin = (distance_m / self.window_m).floor().max(0.0) as i64;
        let slot = &mut self.open[kind.index()];
        if let Some(o) = slot
            && o.bin != bin
        {
            self.closed.push((kind, *o));
            *slot = None;
        }
        let o = slot.get_or_insert(Open {
            bin,
            last_t_ns: t_ns,
            count: 0,
            nis_sum: 0.0,
        });
        o.last_t_ns = t_ns;
        o.count += count;
        o.nis_sum += nis_sum;
        let tot = &mut self.totals[kind.index()];
        tot.0 += u64::from(count);
        tot.1 += nis_sum;
    }

    /// Closes the open windows; returns the windows as messages of pass
    /// `pass` in the order they closed.
    pub fn finish(mut self, pass: &str) -> (Vec<msg::InnovationWindow>, Totals) {
        for kind in Measurement::ALL {
            if let Some(o) = self.open[kind.index()].take() {
                self.closed.push((kind, o));
            }
        }
        let w = self.window_m;
        let msgs = self
            .closed
            .iter()
            .map(|(kind, o)| msg::InnovationWindow {
                timestamp_ns: o.last_t_ns,
                pass: pass.to_string(),
                measurement: kind.as_str().to_string(),
                start_distance_m: o.bin as f64 * w,
                end_distance_m: (o.bin + 1) as f64 * w,
                count: o.count,
                nis_sum: o.nis_sum,
                expected: f64::from(o.count),
                ratio: o.nis_sum / f64::from(o.count),
            })
            .collect();
        (msgs, Totals(self.totals))
    }
}

/// Whole-pass NIS totals per measurement type: (scalar updates, NIS sum).
#[derive(Clone, Copy, Debug, Default)]
pub struct Totals(pub [(u64, f64); 5]);

impl Totals {
    pub fn get(&self, kind: Measurement) -> (u64, f64) {
        self.0[kind.index()]
    }
}

/// A whole-run ratio above this: the data disagree with the model.
pub const RATIO_INCONSISTENT: f64 = 2.0;
/// A whole-run ratio below this: the model's noise is larger than the data
/// show (the reported sigmas are on the safe side).
pub const RATIO_CONSERVATIVE: f64 = 0.5;
/// A window is flagged when its NIS sum exceeds the 99.9 % point of
/// χ²(count) (what white innovations would reach once in a thousand
/// windows) and its ratio exceeds [`RATIO_INCONSISTENT`] (innovations of
/// high-rate measurements are correlated in time, which widens the spread
/// of a window's sum beyond the χ² one).
pub const WINDOW_QUANTILE_Z: f64 = 3.090_232;

/// The p-quantile of χ²(k) by the Wilson–Hilferty approximation (Johnson,
/// Kotz & Balakrishnan 1994, eq. 18.24), `z` the standard-normal quantile;
/// within 2 % of the exact value for k ≥ 3 at p = 0.999 (1.7 % high at k = 3).
pub fn chi2_quantile(k: f64, z: f64) -> f64 {
    let a = 2.0 / (9.0 * k);
    k * (1.0 - a + z * a.sqrt()).powi(3)
}

/// Whether a window's statistics stand out (see [`WINDOW_QUANTILE_Z`]).
pub fn window_flagged(w: &msg::InnovationWindow) -> bool {
    w.count > 0
        && w.ratio > RATIO_INCONSISTENT
        && w.nis_sum > chi2_quantile(f64::from(w.count), WINDOW_QUANTILE_Z)
}

/// The innovation-consistency verdict of one measurement type over the run
/// (both passes), for the quality summary.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Consistency {
    pub measurement: &'static str,
    /// Scalar updates, both passes.
    pub updates: u64,
    /// Σ NIS / updates (1 for a consistent model).
    pub ratio: f64,
    /// "consistent", "conservative", "inconsistent" or "locally inconsistent".
    pub verdict: &'static str,
    /// Flagged windows, worst first (up to five): (pass, from m, to m, ratio).
    pub flagged: Vec<(String, f64, f64, f64)>,
}

/// Verdicts per measurement type that has updates.
pub fn consistency(windows: &[msg::InnovationWindow], totals: &[Totals]) -> Vec<Consistency> {
    Measurement::ALL
        .iter()
        .filter_map(|&kind| {
            let (n, sum) = totals.iter().fold((0u64, 0.0), |(n, s), t| {
                let (a, b) = t.get(kind);
                (n + a, s + b)
            });
            if n == 0 {
                return None;
            }
            let ratio = sum / n as f64;
            let mut flagged: Vec<_> = windows
                .iter()
                .filter(|w| w.measurement == kind.as_str() && window_flagged(w))
                .map(|w| {
                    (
                        w.pass.clone(),
                        w.start_distance_m,
                        w.end_distance_m,
                        w.ratio,
                    )
                })
                .collect();
            flagged.sort_by(|a, b| b.3.total_cmp(&a.3));
            flagged.truncate(5);
            let verdict = if ratio > RATIO_INCONSISTENT {
                "inconsistent"
            } else if !flagged.is_empty() {
                "locally inconsistent"
            } else if ratio < RATIO_CONSERVATIVE {
                "conservative"
            } else {
                "consistent"
            };
            Some(Consistency {
                measurement: kind.as_str(),
                updates: n,
                ratio,
                verdict,
                flagged,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_follow_chainage_bins_in_both_directions() {
        let mut fwd = InnovationLog::new(1000.0);
        for (i, d) in [10.0, 990.0, 1010.0, 2500.0].iter().enumerate() {
            fwd.add(Measurement::OdometerVelocity, i as u64, *d, 2.0, 1);
        }
        fwd.add(Measurement::Marker, 7, 1500.0, 6.0, 3);
        let (m, tot) = fwd.finish("forward");
        // Bins 0 (two updates), 1, 2 for the odometer, bin 1 for the marker.
        let odo: Vec<_> = m
            .iter()
            .filter(|w| w.measurement == "odometer_velocity")
            .map(|w| (w.start_distance_m, w.count, w.ratio))
            .collect();
        assert_eq!(odo, vec![(0.0, 2, 2.0), (1000.0, 1, 2.0), (2000.0, 1, 2.0)]);
        assert_eq!(tot.get(Measurement::OdometerVelocity), (4, 8.0));
        assert_eq!(tot.get(Measurement::Marker), (3, 6.0));

        // Backward (decreasing chainage) gives the same bins.
        let mut bwd = InnovationLog::new(1000.0);
        for (i, d) in [2500.0, 1010.0, 990.0, 10.0].iter().enumerate() {
            bwd.add(Measurement::OdometerVelocity, i as u64, *d, 1.0, 1);
        }
        let (m, _) = bwd.finish("backward");
        let bins: Vec<_> = m.iter().map(|w| w.start_distance_m).collect();
        assert_eq!(bins, vec![2000.0, 1000.0, 0.0]);
        assert!(m.iter().all(|w| w.pass == "backward"));
    }

    #[test]
    fn non_finite_updates_are_not_counted() {
        let mut log = InnovationLog::default();
        log.add(Measurement::ZeroVelocity, 1, 0.0, f64::INFINITY, 3);
        log.add(Measurement::ZeroVelocity, 2, 0.0, f64::NAN, 3);
        let (m, tot) = log.finish("forward");
        assert!(m.is_empty());
        assert_eq!(tot.get(Measurement::ZeroVelocity), (0, 0.0));
    }

    #[test]
    fn chi2_quantile_matches_tables() {
        // χ²(3) 99.9 % = 16.266, χ²(100) 99.9 % = 149.449 (Abramowitz &
        // Stegun Table 26.8); Wilson–Hilferty is within 2 % there.
        for (k, exact) in [(3.0, 16.266), (100.0, 149.449)] {
            let q = chi2_quantile(k, WINDOW_QUANTILE_Z);
            assert!((q / exact - 1.0).abs() < 0.02, "k={k}: {q} vs {exact}");
        }
    }

    #[test]
    fn verdicts_follow_the_ratio_and_the_flagged_windows() {
        let mut log = InnovationLog::new(1000.0);
        // Odometer: consistent (ratio 1) except one window at 5 km with a
        // ratio of 3.7 (300 of its 1000 updates at 10; χ²(1000) 99.9 % ≈ 1150).
        for i in 0..10_000u64 {
            let d = i as f64;
            let nis = if (5000.0..5300.0).contains(&d) {
                10.0
            } else {
                1.0
            };
            log.add(Measurement::OdometerVelocity, i, d, nis, 1);
        }
        // Zero velocity: conservative. Markers: inconsistent.
        log.add(Measurement::ZeroVelocity, 1, 0.0, 0.3, 3);
        log.add(Measurement::Marker, 2, 500.0, 30.0, 3);
        let (w, t) = log.finish("forward");
        let c = consistency(&w, &[t]);
        let by = |m: &str| c.iter().find(|c| c.measurement == m).unwrap().clone();
        let odo = by("odometer_velocity");
        assert_eq!(odo.verdict, "locally inconsistent");
        assert_eq!(odo.flagged.len(), 1);
        assert_eq!((odo.flagged[0].1, odo.flagged[0].2), (5000.0, 6000.0));
        assert_eq!(by("zero_velocity").verdict, "conservative");
        assert_eq!(by("marker").verdict, "inconsistent");
        // Types without updates get no verdict.
        assert!(c.iter().all(|c| c.measurement != "non_holonomic"));
    }
}
