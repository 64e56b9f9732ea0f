//! Rough single-axis stand run (issue 5): the same IMU error model as the
//! navigation simulator (`errors::TriadState`, the same seed streams for the
//! constant errors), on a different truth trajectory.
//!
//! * The stand stands still on the Earth at a known position; its table axis
//!   a is fixed in ENU with azimuth A (the configured one plus a drawn
//!   N(0, 1°) error) and tilt τ above the horizontal (configured, plus N(0, 0.05°)).
//! * Attitude C_b^n(t) = R_a(α(t)) · C_k · exp([u_k×] β(t)): R_a turns about a
//!   by the table angle α(t); C_k is the k-th mounting (IMU axis k along the
//!   table axis, times a drawn rotation of N(0, 1°) per axis unknown to the
//!   estimator); β(t) carries the IMU from C_k to C_{k+1} when it is remounted
//!   (a smooth turn about the fixed axis u_k, 20 s, between cycles).
//! * α(t): quintic smootherstep rate segments (`speed::SpeedProfile`, rad for
//!   m): per rotation a 2-4 s spin-up to 10-30 deg/s in a random direction, 5-25 s
//!   at a varying rate, a 2-4 s stop, then a 30-60 s pause. β likewise.
//! * Kinematics (Ċ = C[ω_nb^b ×]): ω_nb^b = α̇ Cᵀ a + β̇ u_k;
//!   ω_ib^b = ω_nb^b + Cᵀ ω_ie^n; f^b = −Cᵀ g^n (at rest on the Earth; the IMU is
//!   at the table axis, no lever arm). Increments by 4-node Gauss–Legendre on
//!   each smooth piece, cut at every knot of the α and β laws.
//! * Timeline: warm-up at rest (default 30 min, the sensors' transients
//!   decay with τ = 5 min), then the cycles, each `rotations` rotations.

use anyhow::{Result, bail};
use nalgebra::{Matrix3, Rotation3, Vector3};
use serde::Serialize;

use super::errors::{ImuErrorClass, TriadErrors, TriadState};
use super::rng::{Rng, Stream};
use super::speed::SpeedProfile;
use crate::calib::{TriadCalibration, TriadModel, in_calibration_frame};
use crate::earth;
use crate::msg::ImuSample;

/// 4-node Gauss–Legendre on [-1, 1] (Abramowitz & Stegun 25.4.29).
const GAUSS4: [(f64, f64); 4] = [
    (-0.861_136_311_594_052_6, 0.347_854_845_137_453_9),
    (-0.339_981_043_584_856_3, 0.652_145_154_862_546_1),
    (0.339_981_043_584_856_3, 0.652_145_154_862_546_1),
    (0.861_136_311_594_052_6, 0.347_854_845_137_453_9),
];

#[derive(Clone, Debug, Serialize)]
pub struct StandConfig {
    pub seed: u64,
    pub imu_rate_hz: f64,
    pub latitude_deg: f64,
    pub longitude_deg: f64,
    pub height_m: f64,
    /// Nominal azimuth of the table axis (what the crew knows), deg from north.
    pub axis_azimuth_deg: f64,
    /// Tilt of the table axis above the horizontal, deg (0: a proper stand).
    pub axis_tilt_deg: f64,
    /// IMU axes along the table axis, one cycle each (0 = x, 1 = y, 2 = z).
    pub cycles: Vec<usize>,
    pub rotations_per_cycle: usize,
    pub warmup_s: f64,
    /// 1σ of each mounting's rotation error per axis, deg.
    pub mounting_error_deg: f64,
    pub errors: ImuErrorClass,
    /// Constant errors only: no white noise, Gauss–Markov or warm-up (tests of
    /// the estimator's exactness).
    pub noiseless: bool,
    pub tool_id: String,
}

impl Default for StandConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            imu_rate_hz: 200.0,
            latitude_deg: 52.0,
            longitude_deg: 48.0,
            height_m: 100.0,
            axis_azimuth_deg: 30.0,
            axis_tilt_deg: 0.0,
            cycles: vec![0, 1, 2],
            rotations_per_cycle: 12,
            warmup_s: 1800.0,
            mounting_error_deg: 1.0,
            errors: ImuErrorClass::Nominal,
            noiseless: false,
            tool_id: "SIM-1420".to_string(),
        }
    }
}

/// One mounting of the IMU on the table.
#[derive(Clone, Debug, Serialize)]
pub struct Mounting {
    /// IMU axis along the table axis (0 = x, 1 = y, 2 = z).
    pub imu_axis: usize,
    /// The drawn mounting error, rotation vector, rad.
    pub error_rad: [f64; 3],
    pub start_s: f64,
    pub end_s: f64,
}

/// Everything drawn for a stand run (errors.json). `gyro` and `accel` have
/// the navigation simulator's layout; `expected` is the injected model in the
/// calibration frame of `calib` (what a perfect calibration would report).
#[derive(Clone, Debug, Serialize)]
pub struct StandDrawn {
    pub kind: String,
    pub seed: u64,
    pub config: StandConfig,
    pub axis_azimuth_true_deg: f64,
    pub axis_tilt_true_deg: f64,
    pub mountings: Vec<Mounting>,
    pub gyro: TriadErrors,
    pub accel: TriadErrors,
    pub expected_gyro: TriadCalibration,
    pub expected_accel: TriadCalibration,
}

/// The streaming stand simulator.
pub struct StandSimulator {
    cfg: StandConfig,
    alpha: SpeedProfile,
    /// Remount turns: (t0 s, duration s, axis in body, angle rad, mounting index before).
    remounts: Vec<(f64, f64, Vector3<f64>, f64, usize)>,
    mounts: Vec<Matrix3<f64>>,
    /// Mounting k is in force from mount_start_s[k].
    mount_start_s: Vec<f64>,
    axis_n: Vector3<f64>,
    w_ie_n: Vector3<f64>,
    g_n: Vector3<f64>,
    breaks_s: Vec<f64>,
    gyro: TriadState,
    accel: TriadState,
    drawn: StandDrawn,
    period_ns: u64,
    end_ns: u64,
    k: u64,
}

/// Rotation taking `from` onto `to` (unit vectors, not opposite).
fn align_rotation(from: &Vector3<f64>, to: &Vector3<f64>) -> Matrix3<f64> {
    Rotation3::rotation_between(from, to)
        .map(|r| r.into_inner())
        .unwrap_or_else(Matrix3::identity)
}

impl StandSimulator {
    pub fn new(cfg: &StandConfig) -> Result<Self> {
        if !(50.0..=2000.0).contains(&cfg.imu_rate_hz) {
            bail!(
                "stand: imu_rate_hz = {} is outside [50, 2000]",
                cfg.imu_rate_hz
            );
        }
        if !(-85.0..=85.0).contains(&cfg.latitude_deg) {
            bail!(
                "stand: latitude_deg = {} is outside [-85, 85]",
                cfg.latitude_deg
            );
        }
        if cfg.cycles.is_empty() || cfg.cycles.iter().any(|&a| a > 2) {
            bail!("stand: cycles must name IMU axes 0-2 (x, y, z)");
        }
        if !(0.0..=90.0).contains(&cfg.axis_tilt_deg) {
            bail!(
                "stand: axis_tilt_deg = {} is outside [0, 90]",
                cfg.axis_tilt_deg
            );
        }
        let seed = cfg.seed;
        let mut r = Rng::new(seed, Stream::Stand);
        let az = (cfg.axis_azimuth_deg + r.gauss(1.0)).to_radians();
        let tilt = (cfg.axis_tilt_deg + r.gauss(0.05)).to_radians();
        let axis_n = Vector3::new(az.sin() * tilt.cos(), az.cos() * tilt.cos(), tilt.sin());
        // Platform frame at α = 0: its x along the axis, y horizontal.
        let py = Vector3::z().cross(&axis_n).normalize();
        let pz = axis_n.cross(&py);
        let c_pn = Matrix3::from_columns(&[axis_n, py, pz]);
        let mut mounts = Vec::new();
        let mut mountings = Vec::new();
        for &ax in &cfg.cycles {
            let e = Vector3::from_fn(|_, _| r.gauss(cfg.mounting_error_deg.to_radians()));
            // Body axis `ax` onto platform x, then a random turn about it.
            let s = align_rotation(&Vector3::ith(ax, 1.0), &Vector3::x());
            let spin = Rotation3::new(Vector3::ith(ax, r.range(0.0, std::f64::consts::TAU)));
            mounts.push(c_pn * s * spin.into_inner() * Rotation3::new(e).into_inner());
            mountings.push(Mounting {
                imu_axis: ax,
                error_rad: e.into(),
                start_s: 0.0,
                end_s: 0.0,
            });
        }
        // Table-angle law and remounts.
        let mut alpha = SpeedProfile::default();
        alpha.push(cfg.warmup_s.max(60.0), 0.0);
        let mut remounts = Vec::new();
        let mut mount_start_s = vec![0.0];
        for k in 0..cfg.cycles.len() {
            if k > 0 {
                // Remount: 10 s still, a 20 s turn, then the first pause of the cycle.
                let t0 = alpha.end_time_s() + 10.0;
                let rel = mounts[k - 1].transpose() * mounts[k];
                let rv = Rotation3::from_matrix_unchecked(rel).scaled_axis();
                let angle = rv.norm();
                remounts.push((t0, 20.0, rv / angle.max(1e-12), angle, k - 1));
                mount_start_s.push(t0 + 20.0);
                mountings[k - 1].end_s = t0;
                mountings[k].start_s = t0 + 20.0;
                alpha.push(10.0 + 20.0 + r.range(30.0, 60.0), 0.0);
            }
            for _ in 0..cfg.rotations_per_cycle {
                let sign = if r.chance(0.5) { 1.0 } else { -1.0 };
                let r1 = sign * r.range(10.0, 30.0).to_radians();
                let r2 = sign * r.range(10.0, 30.0).to_radians();
                alpha.push(r.range(2.0, 4.0), r1);
                alpha.push(r.range(5.0, 25.0), r2);
                alpha.push(r.range(2.0, 4.0), 0.0);
                alpha.push(r.range(30.0, 60.0), 0.0);
            }
        }
        if let Some(m) = mountings.last_mut() {
            m.end_s = alpha.end_time_s();
        }
        let mut breaks_s: Vec<f64> = alpha.knots_s().collect();
        for &(t0, d, ..) in &remounts {
            breaks_s.extend([t0, t0 + d]);
        }
        breaks_s.retain(|t| *t > 0.0);
        breaks_s.sort_by(f64::total_cmp);
        breaks_s.dedup();

        let (gs, as_) = (cfg.errors.gyro_spec(), cfg.errors.accel_spec());
        let mut gyro_e = TriadErrors::draw(&gs, seed, Stream::GyroConst, false);
        let mut accel_e = TriadErrors::draw(&as_, seed, Stream::AccelConst, false);
        if cfg.noiseless {
            for e in [&mut gyro_e, &mut accel_e] {
                e.white_density = 0.0;
                e.gm_sigma = 0.0;
                e.gm_initial = [0.0; 3];
                e.warmup_amplitude = [0.0; 3];
            }
        }
        let model = |e: &TriadErrors| TriadModel {
            m: e.matrix(),
            bias: Vector3::from(e.bias),
        };
        let (g_cal, a_cal, _) = in_calibration_frame(&model(&gyro_e), &model(&accel_e));
        let lat = cfg.latitude_deg.to_radians();
        let period_ns = (1e9 / cfg.imu_rate_hz).round() as u64;
        let end_ns = (alpha.end_time_s() * 1e9).round() as u64 / period_ns * period_ns;
        Ok(Self {
            cfg: cfg.clone(),
            alpha,
            remounts,
            mounts,
            mount_start_s,
            axis_n,
            w_ie_n: earth::earth_rate_enu_rad_s(lat),
            g_n: earth::gravity_enu_m_s2(lat, cfg.height_m),
            breaks_s,
            gyro: TriadState::new(&gyro_e, seed, Stream::GyroNoise, false),
            accel: TriadState::new(&accel_e, seed, Stream::AccelNoise, false),
            drawn: StandDrawn {
                kind: "stand".into(),
                seed,
                config: cfg.clone(),
                axis_azimuth_true_deg: az.to_degrees(),
                axis_tilt_true_deg: tilt.to_degrees(),
                mountings,
                gyro: gyro_e,
                accel: accel_e,
                expected_gyro: TriadCalibration::from_model(&g_cal, "rad/s"),
                expected_accel: TriadCalibration::from_model(&a_cal, "m/s^2"),
            },
            period_ns,
            end_ns,
            k: 0,
        })
    }

    pub fn drawn(&self) -> &StandDrawn {
        &self.drawn
    }
    pub fn duration_ns(&self) -> u64 {
        self.end_ns
    }

    /// Contract `pignav.run` metadata plus the stand's position.
    pub fn run_metadata(&self) -> std::collections::BTreeMap<String, String> {
        let c = &self.cfg;
        [
            ("imu.rate_hz", c.imu_rate_hz.to_string()),
            ("tool.id", c.tool_id.clone()),
            ("stand.latitude_deg", c.latitude_deg.to_string()),
            ("stand.longitude_deg", c.longitude_deg.to_string()),
            ("stand.height_m", c.height_m.to_string()),
            ("stand.axis_azimuth_deg", c.axis_azimuth_deg.to_string()),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect()
    }

    /// Attitude C_b^n and ω_nb^b at t.
    fn kin(&self, t_s: f64) -> (Matrix3<f64>, Vector3<f64>) {
        let a = self.alpha.eval_at(t_s, 0.0);
        let k = self.mount_start_s.partition_point(|&s| s <= t_s).max(1) - 1;
        let mut c_mount = self.mounts[k];
        let mut w_mount = Vector3::zeros();
        if let Some(&(t0, d, u, angle, _)) = self
            .remounts
            .iter()
            .find(|(t0, d, ..)| t_s >= *t0 && t_s < t0 + d)
        {
            let x = (t_s - t0) / d;
            let beta = angle * super::speed::s5(x);
            w_mount = u * (angle * super::speed::s5_d(x) / d);
            c_mount = self.mounts[k] * Rotation3::new(u * beta).into_inner();
        }
        let c = Rotation3::new(self.axis_n * a.s_m()).into_inner() * c_mount;
        (c, c.transpose() * self.axis_n * a.sd_m_s + w_mount)
    }

    /// True (Δθ, Δv) over [t0, t1].
    fn integrate(&self, t0: f64, t1: f64) -> (Vector3<f64>, Vector3<f64>) {
        let (mut dth, mut dv) = (Vector3::zeros(), Vector3::zeros());
        let mut a = t0;
        let mut bi = self.breaks_s.partition_point(|&b| b <= t0);
        loop {
            let b = self
                .breaks_s
                .get(bi)
                .copied()
                .filter(|&b| b < t1)
                .unwrap_or(t1);
            let h = b - a;
            for &(x, w) in &GAUSS4 {
                let (c, w_nb) = self.kin(a + 0.5 * h * (1.0 + x));
                let ct = c.transpose();
                dth += (w_nb + ct * self.w_ie_n) * (0.5 * h * w);
                dv += -(ct * self.g_n) * (0.5 * h * w);
            }
            if b >= t1 {
                break;
            }
            a = b;
            bi += 1;
        }
        (dth, dv)
    }

    /// Next IMU sample; None at the end.
    pub fn next_sample(&mut self) -> Option<ImuSample> {
        let t1_ns = (self.k + 1) * self.period_ns;
        if t1_ns > self.end_ns {
            return None;
        }
        let t0_ns = self.k * self.period_ns;
        self.k += 1;
        let (t0, t1) = (t0_ns as f64 * 1e-9, t1_ns as f64 * 1e-9);
        let (dth, dv) = self.integrate(t0, t1);
        Some(ImuSample {
            timestamp_ns: t1_ns,
            interval_ns: self.period_ns as u32,
            delta_angle: Some(self.gyro.apply(&dth, t0, t1).into()),
            delta_velocity: Some(self.accel.apply(&dv, t0, t1).into()),
            temperature_c: 0.0,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::{SimConfig, Simulator};

    #[test]
    fn the_same_seed_draws_the_same_imu_for_stand_and_navigation() {
        for errors in [ImuErrorClass::Nominal, ImuErrorClass::Large] {
            let stand = StandSimulator::new(&StandConfig {
                seed: 7,
                errors,
                ..Default::default()
            })
            .unwrap();
            let nav = Simulator::new(&SimConfig {
                seed: 7,
                imu_errors: errors,
                length_km: 1.0,
                ..Default::default()
            })
            .unwrap();
            let (s, n) = (stand.drawn(), nav.drawn());
            assert_eq!(s.gyro.matrix(), n.gyro.matrix());
            assert_eq!(s.accel.matrix(), n.accel.matrix());
            assert_eq!((s.gyro.bias, s.accel.bias), (n.gyro.bias, n.accel.bias));
        }
        // And the large class is large: 500 ppm gyro scale class (1σ), so the
        // three drawn scales are not all below 50 ppm (P ≈ 5e-4 per seed).
        let big = StandSimulator::new(&StandConfig {
            seed: 7,
            errors: ImuErrorClass::Large,
            ..Default::default()
        })
        .unwrap();
        assert!(big.drawn().gyro.scale.iter().any(|s| s.abs() > 50e-6));
    }

    #[test]
    fn at_rest_the_increments_are_the_earth_rate_and_gravity() {
        // Noiseless nominal errors: during the warm-up rest |Δθ|/Δt = Ω and
        // |Δv|/Δt = g to the injected scale errors (≤ 1e-3 relative here).
        let mut s = StandSimulator::new(&StandConfig {
            noiseless: true,
            ..Default::default()
        })
        .unwrap();
        let lat = 52f64.to_radians();
        let g = earth::normal_gravity_m_s2(lat, 100.0);
        for _ in 0..1000 {
            let m = s.next_sample().unwrap();
            let dt = m.interval_ns as f64 * 1e-9;
            let a = m.delta_angle.unwrap();
            let v = m.delta_velocity.unwrap();
            let w = (a.x * a.x + a.y * a.y + a.z * a.z).sqrt() / dt;
            let f = (v.x * v.x + v.y * v.y + v.z * v.z).sqrt() / dt;
            // Gyro bias 0.05 deg/h class (3σ 0.15) on a 15 deg/h Earth rate: 1 %.
            assert!((w / earth::OMEGA_IE_RAD_S - 1.0).abs() < 0.02, "{w}");
            // Accelerometer bias 100 µg class and 100 ppm scale: 5e-4 relative.
            assert!((f / g - 1.0).abs() < 1e-3, "{f}");
        }
    }
}
