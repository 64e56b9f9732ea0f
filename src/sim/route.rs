//! Route geometry by arc length s: heading ψ(s) and pitch θ(s) are built from
//! constant-curvature arcs whose curvature ramps in and out with the quintic
//! smootherstep (curvature C2 in s), so ψ, ψ', θ, θ' are closed form; roll
//! φ(s) is a slow drift plus a sinusoid. The body x axis is the tangent.

use serde::Serialize;

use super::speed::{s5, s5_int};

/// One arc of a channel: curvature ramps 0 → κ over `ramp_m`, holds for
/// `body_m`, ramps back to 0 over `ramp_m`. Angle goes from `a0` to `a1`.
#[derive(Clone, Debug)]
pub struct Arc {
    pub s0_m: f64,
    pub ramp_m: f64,
    pub body_m: f64,
    pub kappa_rad_m: f64,
    pub a0_rad: f64,
    pub a1_rad: f64,
}

impl Arc {
    pub fn len_m(&self) -> f64 {
        2.0 * self.ramp_m + self.body_m
    }
}

/// An angle as a function of arc length: constant between arcs.
#[derive(Clone, Debug, Default)]
pub struct Channel {
    pub base_rad: f64,
    pub arcs: Vec<Arc>,
}

impl Channel {
    /// Angle at the end of the channel so far.
    pub fn last_rad(&self) -> f64 {
        self.arcs.last().map_or(self.base_rad, |a| a.a1_rad)
    }

    /// Adds an arc turning by `delta_rad` at radius `radius_m` starting at `s0_m`;
    /// returns its end chainage. Ramps are min(0.75 m, half the arc).
    pub fn add(&mut self, s0_m: f64, delta_rad: f64, radius_m: f64) -> f64 {
        let arc_m = delta_rad.abs() * radius_m;
        let ramp_m = (0.5 * arc_m).min(0.75);
        let body_m = arc_m - ramp_m;
        let a0_rad = self.last_rad();
        // κ (ramp + body) = delta exactly, so the angle after the arc is a0 + delta.
        let arc = Arc {
            s0_m,
            ramp_m,
            body_m,
            kappa_rad_m: delta_rad / (ramp_m + body_m),
            a0_rad,
            a1_rad: a0_rad + delta_rad,
        };
        let end = s0_m + arc.len_m();
        self.arcs.push(arc);
        end
    }

    /// (angle rad, d angle / ds rad/m).
    pub fn eval(&self, s_m: f64) -> (f64, f64) {
        self.eval_at(s_m, 0.0)
    }

    /// At chainage s0 + ds, the arc-local coordinate formed as (s0 - arc s0) + ds.
    pub fn eval_at(&self, s0_m: f64, ds_m: f64) -> (f64, f64) {
        let i = self.arcs.partition_point(|a| a.s0_m <= s0_m + ds_m);
        if i == 0 {
            return (self.base_rad, 0.0);
        }
        let a = &self.arcs[i - 1];
        let x = (s0_m - a.s0_m) + ds_m;
        let (r, b, k) = (a.ramp_m, a.body_m, a.kappa_rad_m);
        if x >= a.len_m() {
            (a.a1_rad, 0.0)
        } else if x < r {
            let u = x / r;
            (a.a0_rad + k * r * s5_int(u), k * s5(u))
        } else if x < r + b {
            (a.a0_rad + k * (0.5 * r + (x - r)), k)
        } else {
            let u = (x - r - b) / r;
            (
                a.a0_rad + k * (0.5 * r + b + r * (u - s5_int(u))),
                k * (1.0 - s5(u)),
            )
        }
    }

    /// Chainages where the curvature law changes.
    pub fn breakpoints(&self) -> impl Iterator<Item = f64> + '_ {
        self.arcs.iter().flat_map(|a| {
            [
                a.s0_m,
                a.s0_m + a.ramp_m,
                a.s0_m + a.ramp_m + a.body_m,
                a.s0_m + a.len_m(),
            ]
        })
    }
}

/// Roll: φ(s) = φ0 + rate s + amp sin(2π s / λ + phase).
#[derive(Clone, Debug, Serialize)]
pub struct Roll {
    pub phi0_rad: f64,
    pub drift_rad_m: f64,
    pub osc_amp_rad: f64,
    pub osc_wavelength_m: f64,
    pub osc_phase_rad: f64,
}

impl Roll {
    pub fn eval(&self, s0_m: f64, ds_m: f64) -> (f64, f64) {
        let k = std::f64::consts::TAU / self.osc_wavelength_m;
        let (sn, cs) = ((k * s0_m + self.osc_phase_rad).rem_euclid(std::f64::consts::TAU)
            + k * ds_m)
            .sin_cos();
        (
            (self.phi0_rad + self.drift_rad_m * s0_m)
                + self.drift_rad_m * ds_m
                + self.osc_amp_rad * sn,
            self.drift_rad_m + self.osc_amp_rad * k * cs,
        )
    }
}

/// Kind of a planned route feature.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FeatureKind {
    FieldBend,
    InductionBend,
    Slope,
    HddCrossing,
    UCrossing,
}

/// A planned feature with its chainage span, recorded in `DrawnErrors`.
#[derive(Clone, Debug, Serialize)]
pub struct RouteFeature {
    pub kind: FeatureKind,
    pub start_m: f64,
    pub end_m: f64,
    /// Turn angle (bends, + = right/clockwise), slope angle (+ = up), HDD entry angle.
    pub angle_deg: f64,
    /// Bend or main vertical-curve radius.
    pub radius_m: f64,
    /// Free-form details (depth, span, vertical section lengths).
    pub detail: String,
}

/// Sampled geometry at a chainage.
#[derive(Clone, Copy, Debug)]
pub struct Geo {
    pub psi_rad: f64,
    pub dpsi_rad_m: f64,
    pub theta_rad: f64,
    pub dtheta_rad_m: f64,
    pub phi_rad: f64,
    pub dphi_rad_m: f64,
}

#[derive(Clone, Debug)]
pub struct Route {
    pub heading: Channel,
    pub pitch: Channel,
    pub roll: Roll,
    pub length_m: f64,
    pub features: Vec<RouteFeature>,
}

impl Route {
    /// Geometry at chainage s0 + ds (see `Channel::eval_at`).
    pub fn eval(&self, s0_m: f64, ds_m: f64) -> Geo {
        let (psi_rad, dpsi_rad_m) = self.heading.eval_at(s0_m, ds_m);
        let (theta_rad, dtheta_rad_m) = self.pitch.eval_at(s0_m, ds_m);
        let (phi_rad, dphi_rad_m) = self.roll.eval(s0_m, ds_m);
        Geo {
            psi_rad,
            dpsi_rad_m,
            theta_rad,
            dtheta_rad_m,
            phi_rad,
            dphi_rad_m,
        }
    }

    pub fn breakpoints(&self) -> impl Iterator<Item = f64> + '_ {
        self.heading.breakpoints().chain(self.pitch.breakpoints())
    }

    /// Every constant-curvature arc of the route (the truth bend list), in
    /// chainage order: a slope or HDD crossing is several vertical arcs.
    pub fn bends(&self) -> Vec<TruthBend> {
        let arcs = |c: &Channel, vertical: bool| {
            c.arcs
                .iter()
                .map(move |a| TruthBend {
                    start_m: a.s0_m,
                    end_m: a.s0_m + a.len_m(),
                    angle_deg: (a.a1_rad - a.a0_rad).to_degrees(),
                    radius_m: 1.0 / a.kappa_rad_m.abs(),
                    vertical,
                })
                .collect::<Vec<_>>()
        };
        let mut v = arcs(&self.heading, false);
        v.extend(arcs(&self.pitch, true));
        v.sort_by(|a, b| a.start_m.total_cmp(&b.start_m));
        v
    }
}

/// One arc of the route: curvature 1/radius between the ramps (ramps of
/// min(0.75 m, half the arc) at each end, so the arc is angle × radius long).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TruthBend {
    pub start_m: f64,
    pub end_m: f64,
    /// Turn angle: heading (+ right) or pitch (+ up), deg.
    pub angle_deg: f64,
    pub radius_m: f64,
    /// Pitch arc (else heading).
    pub vertical: bool,
}

/// Planner inputs.
pub struct RoutePlan {
    pub length_m: f64,
    pub diameter_m: f64,
    pub launch_straight_m: f64,
    pub hdd_depth_m: f64,
}

/// Plans a route deterministically from `rng`.
pub fn plan(p: &RoutePlan, rng: &mut super::rng::Rng) -> Route {
    use std::f64::consts::{FRAC_PI_2, TAU};
    let d = p.diameter_m;
    let l = p.length_m;
    let deg = f64::to_radians;
    let mut heading = Channel {
        base_rad: rng.range(0.0, TAU),
        arcs: vec![],
    };
    let mut pitch = Channel::default();
    let roll = Roll {
        phi0_rad: rng.range(-std::f64::consts::PI, std::f64::consts::PI),
        drift_rad_m: rng.sign() * TAU / rng.range(1600.0, 2400.0),
        osc_amp_rad: deg(rng.range(1.0, 4.0)),
        osc_wavelength_m: rng.range(20.0, 80.0),
        osc_phase_rad: rng.range(0.0, TAU),
    };
    let mut features = Vec::new();
    // Specials: HDD early, U-crossing later, for routes of 3 km or more.
    let mut hdd_at = (l >= 3000.0).then(|| rng.range(0.1, 0.3) * l);
    let mut u_at = (l >= 3000.0).then(|| rng.range(0.6, 0.75) * l);
    // Forced set so every ordinary kind (and both directions) appears early.
    let mut forced: Vec<(FeatureKind, f64)> = vec![
        (FeatureKind::FieldBend, 1.0),
        (FeatureKind::FieldBend, -1.0),
        (FeatureKind::InductionBend, 1.0),
        (FeatureKind::InductionBend, -1.0),
        (FeatureKind::Slope, 1.0),
        (FeatureKind::Slope, -1.0),
    ];
    for i in (1..forced.len()).rev() {
        let j = rng.below(i + 1);
        forced.swap(i, j);
    }
    forced.reverse(); // popped from the back
    let end_margin_m = 100.0;
    let mut s = p.launch_straight_m;
    loop {
        s += rng.range(40.0, 200.0);
        // Which feature next.
        let (kind, sign) = if hdd_at.is_some_and(|x| s >= x) {
            hdd_at = None;
            (FeatureKind::HddCrossing, 1.0)
        } else if u_at.is_some_and(|x| s >= x) {
            u_at = None;
            (FeatureKind::UCrossing, 1.0)
        } else if let Some(f) = forced.pop() {
            f
        } else {
            let u = rng.uniform();
            let k = if u < 0.5 {
                FeatureKind::FieldBend
            } else if u < 0.7 {
                FeatureKind::InductionBend
            } else {
                FeatureKind::Slope
            };
            (k, rng.sign())
        };
        // Draw the feature's parameters, then check that it fits.
        let mut h_try = heading.clone();
        let mut p_try = pitch.clone();
        let (end, feat) = match kind {
            FeatureKind::FieldBend | FeatureKind::InductionBend => {
                let (lo, hi, r) = if kind == FeatureKind::FieldBend {
                    (2.0, 15.0, 40.0 * d)
                } else {
                    (30.0, 90.0, 5.0 * d)
                };
                let a = sign * rng.range(lo, hi);
                let end = h_try.add(s, deg(a), r);
                (end, (a, r, String::new()))
            }
            FeatureKind::Slope => {
                let a = sign * rng.range(2.0, 8.0);
                let r = 400.0 * d;
                let hold = rng.range(50.0, 300.0);
                let e1 = p_try.add(s, deg(a), r);
                let end = p_try.add(e1 + hold, -deg(a), r);
                (end, (a, r, format!("hold {hold:.1} m")))
            }
            FeatureKind::HddCrossing => {
                // Overbend 40 D to -12°, tangent, sag 1200 D to level, run under
                // the river, sag to +8°, tangent, overbend back to level. Depth
                // is max(requested, what the radii force with zero tangents).
                let (r1, r2) = (40.0 * d, 1200.0 * d);
                let (ei, ex) = (deg(12.0), deg(8.0));
                let min_depth = (r1 + r2) * (1.0 - ei.cos());
                let depth = p.hdd_depth_m.max(min_depth);
                let t_in = (depth - min_depth) / ei.sin();
                let t_out = ((depth - (r1 + r2) * (1.0 - ex.cos())) / ex.sin()).max(0.0);
                let span = rng.range(100.0, 300.0);
                let mut e = p_try.add(s, -ei, r1);
                e = p_try.add(e + t_in, ei, r2);
                e = p_try.add(e + span, ex, r2);
                e = p_try.add(e + t_out, -ex, r1);
                (
                    e,
                    (
                        -12.0,
                        r2,
                        format!(
                            "entry -12 deg, exit +8 deg, depth {depth:.1} m (requested {:.1}), span {span:.1} m, tangents {t_in:.1}/{t_out:.1} m",
                            p.hdd_depth_m
                        ),
                    ),
                )
            }
            FeatureKind::UCrossing => {
                let r = 3.0 * d;
                let vert = rng.range(3.0, 6.0);
                let span = rng.range(10.0, 40.0);
                let mut e = p_try.add(s, FRAC_PI_2, r);
                e = p_try.add(e + vert, -FRAC_PI_2, r);
                e = p_try.add(e + span, -FRAC_PI_2, r);
                e = p_try.add(e + vert, FRAC_PI_2, r);
                (
                    e,
                    (
                        90.0,
                        r,
                        format!("vertical {vert:.2} m up and down, span {span:.1} m"),
                    ),
                )
            }
        };
        if end > l - end_margin_m {
            break;
        }
        heading = h_try;
        pitch = p_try;
        features.push(RouteFeature {
            kind,
            start_m: s,
            end_m: end,
            angle_deg: feat.0,
            radius_m: feat.1,
            detail: feat.2,
        });
        s = end;
    }
    Route {
        heading,
        pitch,
        roll,
        length_m: l,
        features,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn channel_angle_is_integral_of_rate() {
        let mut c = Channel::default();
        let e = c.add(10.0, 0.7, 7.1);
        let e2 = c.add(e + 3.0, -std::f64::consts::FRAC_PI_2, 4.26);
        let n = 200_000;
        let h = (e2 + 5.0) / n as f64;
        let mut acc = 0.0;
        for k in 0..n {
            let a = k as f64 * h;
            acc += h / 6.0 * (c.eval(a).1 + 4.0 * c.eval(a + h / 2.0).1 + c.eval(a + h).1);
            let diff: f64 = acc - c.eval(a + h).0;
            assert!(diff.abs() < 1e-9, "at {a}: {diff}");
        }
        assert_eq!(c.eval(e + 1.0).0, 0.7);
    }
}
