//! Launch-trap vibration as real small motion of the body: attitude
//! δ(t) (z-y-x small Euler angles applied in the body) and displacement d(t)
//! (ENU), each a sum of sinusoids (5-60 Hz, random phases) times a C2
//! smootherstep envelope, so the motion is zero outside the window.

use std::f64::consts::TAU;

use nalgebra::{Matrix3, Vector3};
use serde::Serialize;

use super::rng::Rng;
use super::speed::{s5, s5_d};

/// Components per axis.
const K: usize = 6;
pub const F_MIN_HZ: f64 = 5.0;
pub const F_MAX_HZ: f64 = 60.0;

#[derive(Clone, Debug, Serialize)]
pub struct Sinusoid {
    pub freq_hz: f64,
    /// Amplitude of the rate (rad/s) or of the acceleration (m/s^2).
    pub amplitude: f64,
    pub phase_rad: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct Vibration {
    pub start_s: f64,
    pub end_s: f64,
    pub ramp_s: f64,
    pub angular_rms_rad_s: f64,
    pub accel_rms_m_s2: f64,
    /// Body angular rate components per axis (x, y, z).
    pub angular: [Vec<Sinusoid>; 3],
    /// ENU acceleration components per axis.
    pub linear: [Vec<Sinusoid>; 3],
}

/// Vibration state at one instant.
pub struct VibAt {
    /// Body-perturbation rotation R_v (C_b^n = C_route R_v).
    pub r: Matrix3<f64>,
    /// Body rate of R_v, rad/s.
    pub w_b: Vector3<f64>,
    pub d_m: Vector3<f64>,
    pub v_m_s: Vector3<f64>,
    pub a_m_s2: Vector3<f64>,
}

/// d²S5/du².
fn s5_dd(u: f64) -> f64 {
    60.0 * u * (1.0 - u) * (1.0 - 2.0 * u)
}

impl Vibration {
    pub fn draw(
        start_s: f64,
        dur_s: f64,
        angular_rms_rad_s: f64,
        accel_rms_m_s2: f64,
        rng: &mut Rng,
    ) -> Self {
        // Equal-amplitude components: rms = A sqrt(K/2).
        let mut comps = |rms: f64| -> [Vec<Sinusoid>; 3] {
            [0, 1, 2].map(|_| {
                (0..K)
                    .map(|_| Sinusoid {
                        freq_hz: rng.range(F_MIN_HZ, F_MAX_HZ),
                        amplitude: rms * (2.0 / K as f64).sqrt(),
                        phase_rad: rng.range(0.0, std::f64::consts::TAU),
                    })
                    .collect()
            })
        };
        let angular = comps(angular_rms_rad_s);
        let linear = comps(accel_rms_m_s2);
        Self {
            start_s,
            end_s: start_s + dur_s,
            ramp_s: (0.25 * dur_s).min(5.0),
            angular_rms_rad_s,
            accel_rms_m_s2,
            angular,
            linear,
        }
    }

    pub fn breakpoints(&self) -> [f64; 4] {
        [
            self.start_s,
            self.start_s + self.ramp_s,
            self.end_s - self.ramp_s,
            self.end_s,
        ]
    }

    pub fn overlaps(&self, a_s: f64, b_s: f64) -> bool {
        b_s > self.start_s && a_s < self.end_s
    }

    /// Envelope (w, w', w'') at local time tl = t - start.
    fn envelope(&self, tl: f64) -> (f64, f64, f64) {
        let r = self.ramp_s;
        let dur = self.end_s - self.start_s;
        if tl < r {
            let u = tl / r;
            (s5(u), s5_d(u) / r, s5_dd(u) / (r * r))
        } else if tl > dur - r {
            let u = (dur - tl) / r;
            (s5(u), -s5_d(u) / r, s5_dd(u) / (r * r))
        } else {
            (1.0, 0.0, 0.0)
        }
    }

    /// At time base + off (local time formed as (base - start) + off).
    pub fn eval(&self, base_s: f64, off_s: f64) -> Option<VibAt> {
        let t_s = base_s + off_s;
        if t_s <= self.start_s || t_s >= self.end_s {
            return None;
        }
        // Phases as ((ω (base - start) + φ) mod 2π) + ω off: the rounding of
        // the large first part is common to all evaluations sharing `base`.
        let bl = base_s - self.start_s;
        let tl = bl + off_s;
        let (w, w1, w2) = self.envelope(tl);
        let mut ang = Vector3::zeros();
        let mut ang_d = Vector3::zeros();
        let (mut d, mut dd, mut ddd) = (Vector3::zeros(), Vector3::zeros(), Vector3::zeros());
        for j in 0..3 {
            let (mut a0, mut a1) = (0.0, 0.0);
            for c in &self.angular[j] {
                let om = TAU * c.freq_hz;
                let (sn, cs) = ((om * bl + c.phase_rad).rem_euclid(TAU) + om * off_s).sin_cos();
                a0 += c.amplitude / om * sn;
                a1 += c.amplitude * cs;
            }
            ang[j] = w * a0;
            ang_d[j] = w1 * a0 + w * a1;
            let (mut p0, mut p1, mut p2) = (0.0, 0.0, 0.0);
            for c in &self.linear[j] {
                let om = TAU * c.freq_hz;
                let (sn, cs) = ((om * bl + c.phase_rad).rem_euclid(TAU) + om * off_s).sin_cos();
                p0 -= c.amplitude / (om * om) * sn;
                p1 -= c.amplitude / om * cs;
                p2 += c.amplitude * sn;
            }
            d[j] = w * p0;
            dd[j] = w1 * p0 + w * p1;
            ddd[j] = w2 * p0 + 2.0 * w1 * p1 + w * p2;
        }
        // R_v = Rz(δ3) Ry(δ2) Rx(δ1); body rates of the z-y-x sequence
        // (Titterton & Weston eq. 3.47 form): p = φ̇ - ψ̇ sθ, q = θ̇ cφ + ψ̇ cθ sφ,
        // r = ψ̇ cθ cφ - θ̇ sφ.
        let (s1, c1) = ang[0].sin_cos();
        let (s2, c2) = ang[1].sin_cos();
        let (s3, c3) = ang[2].sin_cos();
        let rx = Matrix3::new(1.0, 0.0, 0.0, 0.0, c1, -s1, 0.0, s1, c1);
        let ry = Matrix3::new(c2, 0.0, s2, 0.0, 1.0, 0.0, -s2, 0.0, c2);
        let rz = Matrix3::new(c3, -s3, 0.0, s3, c3, 0.0, 0.0, 0.0, 1.0);
        let w_b = Vector3::new(
            ang_d[0] - ang_d[2] * s2,
            ang_d[1] * c1 + ang_d[2] * c2 * s1,
            ang_d[2] * c2 * c1 - ang_d[1] * s1,
        );
        Some(VibAt {
            r: rz * ry * rx,
            w_b,
            d_m: d,
            v_m_s: dd,
            a_m_s2: ddd,
        })
    }
}
