//! Sensor error models (IMU and odometer) and their drawn values.

use nalgebra::{Matrix3, Vector3};
use serde::Serialize;

use super::rng::{Rng, Stream};

/// 1 g for micro-g conversions, m/s^2.
pub const G0_M_S2: f64 = 9.80665;
/// deg/h in rad/s.
pub const DEG_H_RAD_S: f64 = std::f64::consts::PI / 180.0 / 3600.0;
/// arcsec in rad.
pub const ARCSEC_RAD: f64 = std::f64::consts::PI / 180.0 / 3600.0;
/// micro-g in m/s^2.
pub const UG_M_S2: f64 = 1e-6 * G0_M_S2;

/// First-order Gauss–Markov process x' = -x/τ + w with steady-state sigma σ
/// (exact discretisation: x_{k+1} = e^{-Δt/τ} x_k + σ sqrt(1 - e^{-2Δt/τ}) n_k).
#[derive(Clone, Debug, Serialize)]
pub struct GaussMarkov {
    pub sigma: f64,
    pub tau_s: f64,
    pub value: f64,
}

impl GaussMarkov {
    /// Starts in the steady state: x_0 ~ N(0, σ^2).
    pub fn new(sigma: f64, tau_s: f64, rng: &mut Rng) -> Self {
        Self {
            sigma,
            tau_s,
            value: rng.gauss(sigma),
        }
    }
    pub fn step(&mut self, dt_s: f64, rng: &mut Rng) -> f64 {
        let phi = (-dt_s / self.tau_s).exp();
        self.value = phi * self.value + self.sigma * (1.0 - phi * phi).sqrt() * rng.normal();
        self.value
    }
}

/// Error parameters of one sensor triad, in SI units; what they were drawn from
/// is in the `*_sigma` fields.
#[derive(Clone, Debug, Serialize)]
pub struct TriadErrors {
    /// Constant bias per axis (rad/s or m/s^2).
    pub bias: [f64; 3],
    pub bias_sigma: f64,
    /// Scale factor error per axis (dimensionless; ppm = 1e-6).
    pub scale: [f64; 3],
    pub scale_sigma: f64,
    /// Off-diagonal misalignment / non-orthogonality (rad), row-major, diagonal 0.
    pub misalignment: [[f64; 3]; 3],
    pub misalignment_sigma_rad: f64,
    /// Gauss–Markov bias instability per axis at power-on.
    pub gm_initial: [f64; 3],
    pub gm_sigma: f64,
    pub gm_tau_s: f64,
    /// White noise density: rad/√s (ARW) or m/s^2/√Hz; per-sample sigma is density·√Δt.
    pub white_density: f64,
    /// Warm-up transient amplitude per axis (rad/s or m/s^2), decaying as e^{-t/τ}.
    pub warmup_amplitude: [f64; 3],
    pub warmup_tau_s: f64,
}

/// Datasheet-class sigmas for one triad.
pub struct TriadSpec {
    pub bias_sigma: f64,
    pub scale_sigma: f64,
    pub misalignment_sigma_rad: f64,
    pub gm_sigma: f64,
    pub gm_tau_s: f64,
    pub white_density: f64,
    pub warmup_amplitude: f64,
    pub warmup_tau_s: f64,
}

/// Optolink-class FOG triad.
pub fn gyro_spec() -> TriadSpec {
    TriadSpec {
        bias_sigma: 0.05 * DEG_H_RAD_S,
        scale_sigma: 30e-6,
        misalignment_sigma_rad: 10.0 * ARCSEC_RAD,
        gm_sigma: 0.01 * DEG_H_RAD_S,
        gm_tau_s: 3600.0,
        // 0.005 deg/√h = 0.005 (π/180) / 60 rad/√s.
        white_density: 0.005f64.to_radians() / 60.0,
        warmup_amplitude: 0.3 * DEG_H_RAD_S,
        warmup_tau_s: 300.0,
    }
}

/// Quartz pendulous accelerometer triad.
pub fn accel_spec() -> TriadSpec {
    TriadSpec {
        bias_sigma: 100.0 * UG_M_S2,
        scale_sigma: 100e-6,
        misalignment_sigma_rad: 20.0 * ARCSEC_RAD,
        gm_sigma: 20.0 * UG_M_S2,
        gm_tau_s: 1800.0,
        white_density: 20.0 * UG_M_S2,
        warmup_amplitude: 100.0 * UG_M_S2,
        warmup_tau_s: 300.0,
    }
}

impl TriadErrors {
    /// Draws the constant errors; with `perfect` everything is zero.
    pub fn draw(spec: &TriadSpec, seed: u64, stream: Stream, perfect: bool) -> Self {
        let mut r = Rng::new(seed, stream);
        let k = if perfect { 0.0 } else { 1.0 };
        let bias = [0; 3].map(|_| k * r.gauss(spec.bias_sigma));
        let scale = [0; 3].map(|_| k * r.gauss(spec.scale_sigma));
        let mut mis = [[0.0; 3]; 3];
        for (i, row) in mis.iter_mut().enumerate() {
            for (j, m) in row.iter_mut().enumerate() {
                if i != j {
                    *m = k * r.gauss(spec.misalignment_sigma_rad);
                }
            }
        }
        let gm_initial = [0; 3].map(|_| k * r.gauss(spec.gm_sigma));
        Self {
            bias,
            bias_sigma: spec.bias_sigma,
            scale,
            scale_sigma: spec.scale_sigma,
            misalignment: mis,
            misalignment_sigma_rad: spec.misalignment_sigma_rad,
            gm_initial,
            gm_sigma: k * spec.gm_sigma,
            gm_tau_s: spec.gm_tau_s,
            white_density: k * spec.white_density,
            warmup_amplitude: [k * spec.warmup_amplitude; 3],
            warmup_tau_s: spec.warmup_tau_s,
        }
    }

    /// Every error and its sigma times `k` (an IMU `k` times its class).
    pub fn scaled(mut self, k: f64) -> Self {
        let all = self
            .bias
            .iter_mut()
            .chain(&mut self.scale)
            .chain(&mut self.gm_initial);
        for x in all
            .chain(self.misalignment.iter_mut().flatten())
            .chain(&mut self.warmup_amplitude)
        {
            *x *= k;
        }
        for s in [
            &mut self.bias_sigma,
            &mut self.scale_sigma,
            &mut self.misalignment_sigma_rad,
            &mut self.gm_sigma,
            &mut self.white_density,
        ] {
            *s *= k;
        }
        self
    }

    /// I + diag(scale) + misalignment.
    pub fn matrix(&self) -> Matrix3<f64> {
        let mut m = Matrix3::identity();
        for i in 0..3 {
            m[(i, i)] += self.scale[i];
            for j in 0..3 {
                if i != j {
                    m[(i, j)] = self.misalignment[i][j];
                }
            }
        }
        m
    }
}

/// Running state of one triad: the matrix, GM states and the noise stream.
pub struct TriadState {
    pub m: Matrix3<f64>,
    pub bias: Vector3<f64>,
    pub gm: [GaussMarkov; 3],
    pub white_density: f64,
    pub warm_amp: Vector3<f64>,
    pub warm_tau_s: f64,
    pub rng: Rng,
    pub active: bool,
}

impl TriadState {
    pub fn new(e: &TriadErrors, seed: u64, stream: Stream, perfect: bool) -> Self {
        let gm = [0, 1, 2].map(|i| GaussMarkov {
            sigma: e.gm_sigma,
            tau_s: e.gm_tau_s,
            value: e.gm_initial[i],
        });
        Self {
            m: e.matrix(),
            bias: Vector3::from(e.bias),
            gm,
            white_density: e.white_density,
            warm_amp: Vector3::from(e.warmup_amplitude),
            warm_tau_s: e.warmup_tau_s,
            rng: Rng::new(seed, stream),
            active: !perfect,
        }
    }

    /// Measured increment over [t0, t1] from the true one. Draw order per
    /// sample is fixed: 3 white-noise normals, then 3 GM normals.
    pub fn apply(&mut self, truth: &Vector3<f64>, t0_s: f64, t1_s: f64) -> Vector3<f64> {
        if !self.active {
            return *truth;
        }
        let dt = t1_s - t0_s;
        let sw = self.white_density * dt.sqrt();
        let white = Vector3::new(self.rng.gauss(sw), self.rng.gauss(sw), self.rng.gauss(sw));
        let gm = Vector3::new(self.gm[0].value, self.gm[1].value, self.gm[2].value);
        // ∫ A e^{-t/τ} dt over the interval, exact.
        let tau = self.warm_tau_s;
        let warm = self.warm_amp * (tau * ((-t0_s / tau).exp() - (-t1_s / tau).exp()));
        for g in &mut self.gm {
            g.step(dt, &mut self.rng);
        }
        self.m * truth + (self.bias + gm) * dt + warm + white
    }
}

/// A wheel under-counting over a chainage window.
#[derive(Clone, Debug, Serialize)]
pub struct Slip {
    pub wheel: usize,
    pub start_m: f64,
    pub end_m: f64,
    /// Chainage-equivalent distance not counted.
    pub amount_m: f64,
    pub cause: String,
}

/// A wheel whose count is frozen over a chainage window.
#[derive(Clone, Debug, Serialize)]
pub struct Stuck {
    pub wheel: usize,
    pub start_m: f64,
    pub end_m: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct OdometerErrors {
    pub meters_per_tick: f64,
    pub wheel_angle_deg: Vec<f64>,
    pub wheel_radius_m: f64,
    /// Per-wheel scale factor error (counted = (1 + k) × rolled distance).
    pub scale: Vec<f64>,
    pub scale_sigma: f64,
    pub slips: Vec<Slip>,
    pub stuck: Option<Stuck>,
}

/// Error class of the simulated IMU: `nominal` is the datasheet class
/// ([`gyro_spec`], [`accel_spec`]); `large` is an IMU drifted from its
/// datasheet (issue 5): gyro scale 500 ppm and non-orthogonality 0.1 deg,
/// accelerometer bias 1 mg, scale 500 ppm and misalignment 0.05 deg (all as
/// the 1σ of the draw; the other terms stay nominal). One definition for the
/// navigation run (`--imu-errors`) and the stand run (`--stand-errors`); the
/// same seed and class draw the same constant errors for both (same streams).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum ImuErrorClass {
    #[default]
    Nominal,
    Large,
}

impl ImuErrorClass {
    pub fn is_nominal(&self) -> bool {
        *self == ImuErrorClass::Nominal
    }
    pub fn gyro_spec(self) -> TriadSpec {
        let s = gyro_spec();
        match self {
            ImuErrorClass::Nominal => s,
            ImuErrorClass::Large => TriadSpec {
                scale_sigma: 500e-6,
                misalignment_sigma_rad: 0.1f64.to_radians(),
                ..s
            },
        }
    }
    pub fn accel_spec(self) -> TriadSpec {
        let s = accel_spec();
        match self {
            ImuErrorClass::Nominal => s,
            ImuErrorClass::Large => TriadSpec {
                bias_sigma: 1000.0 * UG_M_S2,
                scale_sigma: 500e-6,
                misalignment_sigma_rad: 0.05f64.to_radians(),
                ..s
            },
        }
    }
}
