//! Speed profile s(t): contiguous segments, each a quintic "smootherstep"
//! transition v(t) = v0 + (v1 - v0) S5(u), u = (t - t0)/T, so speed is C2
//! and s, ṡ, s̈, s⃛ are closed form. Stalls are v0 = v1 = 0 segments.

/// S5(u) = 6u^5 - 15u^4 + 10u^3.
pub fn s5(u: f64) -> f64 {
    u * u * u * (10.0 + u * (-15.0 + 6.0 * u))
}
/// dS5/du.
pub fn s5_d(u: f64) -> f64 {
    30.0 * u * u * (1.0 - u) * (1.0 - u)
}
/// ∫0^u S5 = u^6 - 3u^5 + 2.5u^4 (equals 1/2 at u = 1).
pub fn s5_int(u: f64) -> f64 {
    u * u * u * u * (2.5 + u * (-3.0 + u))
}

#[derive(Clone, Debug)]
pub struct SpeedSeg {
    pub t0_s: f64,
    pub dur_s: f64,
    pub v0_m_s: f64,
    pub v1_m_s: f64,
    /// Chainage at t0.
    pub s0_m: f64,
}

impl SpeedSeg {
    pub fn end_s(&self) -> f64 {
        self.t0_s + self.dur_s
    }
    pub fn dist_m(&self) -> f64 {
        self.dur_s * 0.5 * (self.v0_m_s + self.v1_m_s)
    }
}

/// Speed state; chainage = s0_m + ds_m.
#[derive(Clone, Copy, Debug)]
pub struct SpeedAt {
    pub s0_m: f64,
    pub ds_m: f64,
    pub sd_m_s: f64,
    pub sdd_m_s2: f64,
}

impl SpeedAt {
    pub fn s_m(&self) -> f64 {
        self.s0_m + self.ds_m
    }
}

#[derive(Clone, Debug, Default)]
pub struct SpeedProfile {
    pub segs: Vec<SpeedSeg>,
}

impl SpeedProfile {
    pub fn end_time_s(&self) -> f64 {
        self.segs.last().map_or(0.0, |g| g.end_s())
    }
    pub fn end_s_m(&self) -> f64 {
        self.segs.last().map_or(0.0, |g| g.s0_m + g.dist_m())
    }
    pub fn end_v_m_s(&self) -> f64 {
        self.segs.last().map_or(0.0, |g| g.v1_m_s)
    }

    /// Appends a transition to `v1` over `dur_s`; returns the distance it covers.
    pub fn push(&mut self, dur_s: f64, v1_m_s: f64) -> f64 {
        let seg = SpeedSeg {
            t0_s: self.end_time_s(),
            dur_s,
            v0_m_s: self.end_v_m_s(),
            v1_m_s,
            s0_m: self.end_s_m(),
        };
        let d = seg.dist_m();
        self.segs.push(seg);
        d
    }

    fn seg_at(&self, t_s: f64) -> &SpeedSeg {
        let i = self.segs.partition_point(|g| g.t0_s <= t_s);
        &self.segs[i.saturating_sub(1)]
    }

    /// (s m, ṡ m/s, s̈ m/s^2) at time t; constant extrapolation outside.
    pub fn eval(&self, t_s: f64) -> (f64, f64, f64) {
        let a = self.eval_at(t_s, 0.0);
        (a.s0_m + a.ds_m, a.sd_m_s, a.sdd_m_s2)
    }

    /// As `eval` at time base + off, with the segment-local time formed as
    /// (base - t0) + off and the chainage returned as segment start + local
    /// part: all evaluations sharing `base` see exactly spaced times (the
    /// rounding of base is a common shift), which keeps quadrature exact.
    pub fn eval_at(&self, base_s: f64, off_s: f64) -> SpeedAt {
        let g = self.seg_at(base_s + off_s);
        let x = ((base_s - g.t0_s) + off_s).max(0.0);
        if x >= g.dur_s {
            return SpeedAt {
                s0_m: g.s0_m,
                ds_m: g.dist_m() + g.v1_m_s * (x - g.dur_s),
                sd_m_s: g.v1_m_s,
                sdd_m_s2: 0.0,
            };
        }
        let u = x / g.dur_s;
        let dv = g.v1_m_s - g.v0_m_s;
        SpeedAt {
            s0_m: g.s0_m,
            ds_m: g.dur_s * (g.v0_m_s * u + dv * s5_int(u)),
            sd_m_s: g.v0_m_s + dv * s5(u),
            sdd_m_s2: dv * s5_d(u) / g.dur_s,
        }
    }

    /// First time at which the chainage reaches `s_m` (bisection on the
    /// monotone s(t)); None beyond the end.
    pub fn time_at(&self, s_m: f64) -> Option<f64> {
        if s_m > self.end_s_m() {
            return None;
        }
        let i = self.segs.partition_point(|g| g.s0_m < s_m);
        let g = &self.segs[i.saturating_sub(1)];
        let (mut lo, mut hi) = (g.t0_s, g.end_s());
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if mid <= lo || mid >= hi {
                break;
            }
            if self.eval(mid).0 >= s_m {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        Some(hi)
    }

    /// All segment boundaries (times where the speed law changes).
    pub fn knots_s(&self) -> impl Iterator<Item = f64> + '_ {
        self.segs.iter().map(|g| g.t0_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn profile_is_continuous_and_integrates() {
        let mut p = SpeedProfile::default();
        p.push(10.0, 0.0);
        p.push(20.0, 3.0);
        p.push(30.0, 2.5);
        p.push(20.0, 0.0);
        // Position is the integral of speed (Simpson on a fine grid).
        let n = 80_000;
        let h = p.end_time_s() / n as f64;
        let mut acc = 0.0;
        for k in 0..n {
            let a = k as f64 * h;
            acc += h / 6.0 * (p.eval(a).1 + 4.0 * p.eval(a + h / 2.0).1 + p.eval(a + h).1);
        }
        assert!((acc - p.end_s_m()).abs() < 1e-9, "{acc} {}", p.end_s_m());
        let t = p.time_at(40.0).unwrap();
        assert!((p.eval(t).0 - 40.0).abs() < 1e-9);
        // Continuity of speed across a knot.
        assert!((p.eval(30.0 - 1e-9).1 - p.eval(30.0 + 1e-9).1).abs() < 1e-6);
    }
}
