//! Combining the odometer wheels (pure): which wheels to trust over one
//! window of tick increments, and the path length they give. Shared by
//! `process` (the filter's odometer windows) and `check-markers`.

/// Odometer window length, ns: path lengths are taken over ~0.1 s.
pub const WINDOW_NS: u64 = 100_000_000;

/// A wheel is left out of a window when it counts below this share of the
/// best wheel (less [`EXCLUDE_SLACK_TICKS`]): stuck or slipping. In a 3 D
/// elbow the inner wheel of three at the wall rolls
/// (1 − 0.71/4.26)/(1 + 0.71/4.26) ≈ 0.71 of the outer one, so 0.6 keeps it.
pub const EXCLUDE_BELOW_SHARE: f64 = 0.6;
/// Quantization allowance of the exclusion test, ticks.
pub const EXCLUDE_SLACK_TICKS: f64 = 2.0;

/// The wheels kept for one window and their mean increment.
#[derive(Clone, Debug, PartialEq)]
pub struct Combined {
    /// Per wheel: counted in the mean (false: stuck or slipping in this window).
    pub keep: Vec<bool>,
    /// Mean absolute tick increment of the kept wheels.
    pub mean_ticks: f64,
    /// Number of wheels kept (at least 1 when there is a wheel).
    pub used: usize,
    /// Largest absolute increment of any wheel (0: standing still).
    pub max_ticks: i64,
}

/// Combines one window's per-wheel tick increments (absolute values are
/// used, so either direction of time gives positive path lengths).
pub fn combine_wheels(increments: &[i64]) -> Combined {
    let inc: Vec<i64> = increments.iter().map(|d| d.abs()).collect();
    let max_ticks = inc.iter().copied().max().unwrap_or(0);
    let keep: Vec<bool> = inc
        .iter()
        .map(|&d| (d as f64) >= EXCLUDE_BELOW_SHARE * max_ticks as f64 - EXCLUDE_SLACK_TICKS)
        .collect();
    let (sum, used) = inc
        .iter()
        .zip(&keep)
        .filter(|(_, k)| **k)
        .fold((0i64, 0usize), |(s, n), (d, _)| (s + d, n + 1));
    Combined {
        keep,
        mean_ticks: sum as f64 / used.max(1) as f64,
        used: used.max(1),
        max_ticks,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equal_wheels_give_their_count() {
        let c = combine_wheels(&[100, 100, 100]);
        assert_eq!(c.keep, vec![true; 3]);
        assert_eq!(c.mean_ticks, 100.0);
        assert_eq!(c.used, 3);
    }

    #[test]
    fn a_stuck_wheel_is_left_out_and_the_elbow_inner_wheel_kept() {
        // Stuck: 0 of 100 ticks.
        let c = combine_wheels(&[100, 0, 98]);
        assert_eq!(c.keep, vec![true, false, true]);
        assert_eq!(c.mean_ticks, 99.0);
        assert_eq!(c.used, 2);
        // 3 D elbow: the inner wheel rolls 0.71 of the outer one (module doc).
        let c = combine_wheels(&[100, 71, 85]);
        assert_eq!(c.keep, vec![true; 3]);
        // Reverse time: negative increments count the same.
        assert_eq!(combine_wheels(&[-100, -100, -100]).mean_ticks, 100.0);
    }

    #[test]
    fn standing_still_keeps_every_wheel() {
        let c = combine_wheels(&[0, 0, 0]);
        assert_eq!((c.max_ticks, c.mean_ticks, c.used), (0, 0.0, 3));
    }
}
