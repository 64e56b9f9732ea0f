//! The closed-loop error-state Kalman filter around the strapdown mechanization
//! (mission brief: "both the forward and the backward filters feed their
//! estimates back into the inertial dead reckoning"). One type serves both
//! directions of time: backward, the mechanization runs `step_backward` and
//! the error dynamics use Φ(−Δt).
//!
//! Sensor errors are compensated before the mechanization with the current
//! estimates; after every measurement update the estimated errors are fed back
//! into the navigation state and the compensation, and the error state is
//! zeroed (Groves §14.1.1, closed-loop). The covariance is propagated every
//! `cov_period_s` with F linearized at the current state.

use nalgebra::{Matrix3, RowSVector, SMatrix, SVector, UnitQuaternion, Vector3};

use super::model::{
    self, ATT, BA_CONST, BA_GM, BG_CONST, BG_GM, Linearization, N, ODO_MIS, ODO_SCALE, POS,
    SensorClass, StateVec, VEL,
};
use super::ud::UdCovariance;
use crate::earth::{Geodetic, meridian_radius_m, prime_vertical_radius_m};
use crate::ins::{ImuIncrement, NavState, step_backward, step_forward};

/// Velocity random walk while the IMU is silent (a gap), m/s/√s: the speed
/// of a pig wanders by a few tenths of m/s over a minute or so (0.4 m/s 1σ
/// after 60 s, 0.8 m/s after 270 s).
pub const GAP_VELOCITY_RW_M_S_SQRT_S: f64 = 0.05;

/// Attitude uncertainty a gap adds per metre of path (rad/m), see [`Ekf::bridge`].
pub const GAP_TURN_RAD_PER_M: f64 = 0.01;

/// Direction of time of one filter pass.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Direction {
    Forward,
    Backward,
}

/// Tuning of the filter; defaults follow the simulator's sensor class.
#[derive(Clone, Debug)]
pub struct FilterConfig {
    pub class: SensorClass,
    /// Covariance propagation period, s.
    pub cov_period_s: f64,
    /// Non-holonomic constraint noise: lateral and vertical body velocity, m/s
    /// (the pig rides the pipe wall on its cups; welds and ovality jolt it by
    /// a cm/s or so). Measured on six 20 km runs (500-6000 m spacing), with the
    /// bend noise of the odometer at 5 % (process.rs): 0.03 ->
    /// 0.015 took H80 0.117-0.258 -> 0.095-0.254 m and V80 0.07-0.16 ->
    /// 0.05-0.15 m; 0.01 gave little more and an overconfident vertical.
    pub nhc_sigma_m_s: f64,
    /// Zero-velocity measurement noise while the tool stands still, m/s.
    pub zupt_sigma_m_s: f64,
    /// Chi-square gate for 3-component position fixes (99.9 %, 3 dof).
    pub gate_chi2_3dof: f64,
}

impl Default for FilterConfig {
    fn default() -> Self {
        Self {
            class: SensorClass::default(),
            cov_period_s: 0.1,
            nhc_sigma_m_s: 0.015,
            zupt_sigma_m_s: 0.002,
            gate_chi2_3dof: 16.266,
        }
    }
}

/// How a measurement is gated.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Gate {
    /// Always applied.
    None,
    /// Applied when the normalized innovation squared is at most this bound.
    Chi2(f64),
    /// The decision was made outside the filter (e.g. by a leave-one-out
    /// test against the other direction's solution): apply or not.
    Decided(bool),
}

/// What a measurement did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Innovation<const M: usize> {
    /// Innovation z − H x̂ (x̂ = 0 in closed loop).
    pub y: SVector<f64, M>,
    /// Its covariance H P Hᵀ + R, diagonal.
    pub s_diag: SVector<f64, M>,
    /// Normalized innovation squared yᵀ S⁻¹ y.
    pub nis: f64,
    /// False when the gate rejected the measurement.
    pub accepted: bool,
}

/// The filter: mechanization, covariance, sensor compensation.
#[derive(Clone, Debug)]
pub struct Ekf {
    pub state: NavState,
    pub direction: Direction,
    pub p: UdCovariance<N>,
    cfg: FilterConfig,
    prev: Option<ImuIncrement>,
    /// Compensation: gyro and accelerometer bias (constant and Gauss–Markov parts).
    pub gyro_bias_rad_s: Vector3<f64>,
    pub gyro_gm_rad_s: Vector3<f64>,
    pub accel_bias_m_s2: Vector3<f64>,
    pub accel_gm_m_s2: Vector3<f64>,
    /// Odometer scale error and misalignment (μ_y, μ_z), rad.
    pub odo_scale: f64,
    pub odo_mis_rad: (f64, f64),
    /// Covariance-step accumulators: elapsed time and summed Δv (body).
    cov_dt_s: f64,
    cov_dv_b: Vector3<f64>,
    /// Odometer-window accumulators: ∫ C^T v dt (body displacement) and time.
    odo_disp_b_m: Vector3<f64>,
    odo_dt_s: f64,
    /// Path length integrated from the odometer, m.
    pub distance_m: f64,
}

fn put_row<const M: usize>(h: &SMatrix<f64, M, N>, i: usize) -> RowSVector<f64, N> {
    h.row(i).into_owned()
}

impl Ekf {
    pub fn new(
        state: NavState,
        variances: &StateVec,
        direction: Direction,
        cfg: FilterConfig,
    ) -> Option<Self> {
        Some(Self {
            state,
            direction,
            p: UdCovariance::from_diagonal(variances)?,
            cfg,
            prev: None,
            gyro_bias_rad_s: Vector3::zeros(),
            gyro_gm_rad_s: Vector3::zeros(),
            accel_bias_m_s2: Vector3::zeros(),
            accel_gm_m_s2: Vector3::zeros(),
            odo_scale: 0.0,
            odo_mis_rad: (0.0, 0.0),
            cov_dt_s: 0.0,
            cov_dv_b: Vector3::zeros(),
            odo_disp_b_m: Vector3::zeros(),
            odo_dt_s: 0.0,
            distance_m: 0.0,
        })
    }

    pub fn config(&self) -> &FilterConfig {
        &self.cfg
    }

    /// The IMU sample with the current bias estimates removed.
    fn compensate(&self, s: &ImuIncrement) -> ImuIncrement {
        ImuIncrement {
            dtheta_rad: s.dtheta_rad - (self.gyro_bias_rad_s + self.gyro_gm_rad_s) * s.dt_s,
            dv_m_s: s.dv_m_s - (self.accel_bias_m_s2 + self.accel_gm_m_s2) * s.dt_s,
            ..*s
        }
    }

    /// Integrates one IMU sample in this filter's direction of time. Forward,
    /// samples arrive in time order and `cur` ends at the new state time;
    /// backward, they arrive in reverse order and `cur` ends at the current
    /// state time. `prev` is always the sample before `cur` in time (the
    /// coning and sculling terms of both directions use the same pair).
    pub fn propagate(
        &mut self,
        prev: Option<&ImuIncrement>,
        cur: &ImuIncrement,
    ) -> anyhow::Result<()> {
        let c = self.compensate(cur);
        let p = prev.map(|p| self.compensate(p));
        let v0_b = self.state.att.inverse() * self.state.vel_enu_m_s;
        self.state = match self.direction {
            Direction::Forward => step_forward(&self.state, p.as_ref(), &c),
            Direction::Backward => step_backward(&self.state, p.as_ref(), &c),
        };
        let v1_b = self.state.att.inverse() * self.state.vel_enu_m_s;
        self.odo_disp_b_m += 0.5 * (v0_b + v1_b) * c.dt_s;
        self.odo_dt_s += c.dt_s;
        self.cov_dt_s += c.dt_s;
        self.cov_dv_b += c.dv_m_s;
        // Expected value of a Gauss–Markov bias decays with its correlation time.
        self.gyro_gm_rad_s *= (-c.dt_s / self.cfg.class.gyro_gm_tau_s).exp();
        self.accel_gm_m_s2 *= (-c.dt_s / self.cfg.class.accel_gm_tau_s).exp();
        self.prev = Some(*cur);
        if self.cov_dt_s >= self.cfg.cov_period_s - 1e-9 {
            self.covariance_step()?;
        }
        Ok(())
    }

    /// Carries the state across an IMU gap to `t_ns` (later forward, earlier
    /// backward) without increments: position dead-reckoned with the held
    /// velocity, the covariance propagated over the gap in 1 s steps with the
    /// velocity random walk of unknown accelerations
    /// ([`GAP_VELOCITY_RW_M_S_SQRT_S`]), and
    /// the held motion added to the odometer window, so the first odometer
    /// window after the gap (its path spans the gap) measures the mean speed
    /// across it and, through the position–velocity correlation the gap
    /// built, corrects the along-track position.
    pub fn bridge(&mut self, t_ns: u64) -> anyhow::Result<()> {
        let gap_s = t_ns.abs_diff(self.state.t_ns) as f64 * 1e-9;
        if gap_s <= 0.0 {
            return Ok(());
        }
        let sign = match self.direction {
            Direction::Forward => 1.0,
            Direction::Backward => -1.0,
        };
        self.covariance_step()?;
        let steps = gap_s.ceil().max(1.0) as u64;
        let h = gap_s / steps as f64;
        let v = self.state.vel_enu_m_s;
        let v_b = self.state.att.inverse() * v;
        let start = self.state.pos;
        for k in 1..=steps {
            self.state.pos = crate::earth::geodetic_at_enu(&start, &(sign * v * h * k as f64));
            self.odo_disp_b_m += v_b * h;
            self.odo_dt_s += h;
            self.cov_dt_s = h;
            self.cov_dv_b = self.state.att.inverse()
                * -crate::earth::gravity_enu_m_s2(self.state.pos.lat_rad, self.state.pos.height_m)
                * h;
            self.covariance_step()?;
            let mut q = StateVec::zeros();
            for i in 0..3 {
                q[VEL + i] = GAP_VELOCITY_RW_M_S_SQRT_S.powi(2) * h;
            }
            self.p
                .time_update(&model::StateMat::identity(), &q)
                .map_err(|e| {
                    anyhow::anyhow!(
                        "covariance across the gap at t={} ns: {e:?}",
                        self.state.t_ns
                    )
                })?;
            self.gyro_gm_rad_s *= (-h / self.cfg.class.gyro_gm_tau_s).exp();
            self.accel_gm_m_s2 *= (-h / self.cfg.class.accel_gm_tau_s).exp();
        }
        // The tool may have turned in a bend while the gyros were silent: the
        // held attitude is uncertain by up to the turn a pipe allows over the
        // gap's path (0.01 rad/m, a 5 D induction bend is 0.14 rad/m but
        // short), at most 0.5 rad.
        let path_m = v.norm() * gap_s;
        let turn_rad = (GAP_TURN_RAD_PER_M * path_m).min(0.5);
        let mut q = StateVec::zeros();
        for i in 0..3 {
            q[ATT + i] = turn_rad.powi(2);
        }
        self.p
            .time_update(&model::StateMat::identity(), &q)
            .map_err(|e| {
                anyhow::anyhow!(
                    "covariance across the gap at t={} ns: {e:?}",
                    self.state.t_ns
                )
            })?;
        self.state.t_ns = t_ns;
        self.prev = None;
        Ok(())
    }

    fn linearization(&self, f_b_m_s2: &Vector3<f64>) -> Linearization {
        Linearization::at(&self.state, f_b_m_s2)
    }

    /// Thornton time update over the accumulated interval.
    fn covariance_step(&mut self) -> anyhow::Result<()> {
        let dt = self.cov_dt_s;
        if dt <= 0.0 {
            return Ok(());
        }
        let lin = self.linearization(&(self.cov_dv_b / dt));
        let f = model::dynamics(&lin, &self.cfg.class);
        let phi = match self.direction {
            Direction::Forward => model::transition(&f, dt),
            Direction::Backward => {
                // Reverse-time error dynamics −F for the navigation errors; a
                // stationary Gauss–Markov bias is time-reversible, so its
                // blocks keep their decay e^{−Δt/τ} backward too.
                let mut fb = -f;
                for i in [BG_GM, BA_GM] {
                    for j in 0..3 {
                        fb[(i + j, i + j)] = f[(i + j, i + j)];
                    }
                }
                model::transition(&fb, dt)
            }
        };
        let q = model::process_noise(&self.cfg.class, dt);
        self.p.time_update(&phi, &q).map_err(|e| {
            anyhow::anyhow!("covariance time update at t={} ns: {e:?}", self.state.t_ns)
        })?;
        self.cov_dt_s = 0.0;
        self.cov_dv_b = Vector3::zeros();
        Ok(())
    }

    /// Applies an estimated error vector to the navigation state and the
    /// compensation (closed loop); the caller's estimate is then zero.
    fn feedback(&mut self, dx: &StateVec) {
        let s = &mut self.state;
        let rm = meridian_radius_m(s.pos.lat_rad) + s.pos.height_m;
        let rn = prime_vertical_radius_m(s.pos.lat_rad) + s.pos.height_m;
        s.pos = Geodetic {
            lat_rad: s.pos.lat_rad - dx[POS + 1] / rm,
            lon_rad: s.pos.lon_rad - dx[POS] / (rn * s.pos.lat_rad.cos()),
            height_m: s.pos.height_m - dx[POS + 2],
        };
        s.vel_enu_m_s -= Vector3::from(dx.fixed_rows::<3>(VEL));
        // C_true = (I + [φ×]) C_est: a nav-frame rotation by +φ.
        let phi: Vector3<f64> = dx.fixed_rows::<3>(ATT).into();
        s.att = UnitQuaternion::from_scaled_axis(phi) * s.att;
        self.gyro_bias_rad_s += Vector3::from(dx.fixed_rows::<3>(BG_CONST));
        self.gyro_gm_rad_s += Vector3::from(dx.fixed_rows::<3>(BG_GM));
        self.accel_bias_m_s2 += Vector3::from(dx.fixed_rows::<3>(BA_CONST));
        self.accel_gm_m_s2 += Vector3::from(dx.fixed_rows::<3>(BA_GM));
        self.odo_scale += dx[ODO_SCALE];
        self.odo_mis_rad.0 += dx[ODO_MIS];
        self.odo_mis_rad.1 += dx[ODO_MIS + 1];
    }

    /// Sequential scalar updates of an M-row measurement with diagonal R,
    /// gated on the normalized innovation squared, then feedback.
    fn update<const M: usize>(
        &mut self,
        h: &SMatrix<f64, M, N>,
        r_diag: &SVector<f64, M>,
        y: &SVector<f64, M>,
        gate: Gate,
    ) -> anyhow::Result<Innovation<M>> {
        let mut s_diag = SVector::<f64, M>::zeros();
        for i in 0..M {
            s_diag[i] = self.p.innovation_variance(&put_row(h, i), r_diag[i]);
        }
        // Gate on the full innovation covariance H P Hᵀ + R.
        let p = self.p.covariance();
        let s_full = h * p * h.transpose() + SMatrix::<f64, M, M>::from_diagonal(r_diag);
        let nis = s_full
            .cholesky()
            .map(|c| y.dot(&c.solve(y)))
            .unwrap_or(f64::INFINITY);
        let accepted = match gate {
            Gate::None => true,
            Gate::Chi2(g) => nis <= g,
            Gate::Decided(a) => a,
        };
        if accepted {
            let mut dx = StateVec::zeros();
            self.p.update_vector(&mut dx, h, r_diag, y).map_err(|e| {
                anyhow::anyhow!("measurement update at t={} ns: {e:?}", self.state.t_ns)
            })?;
            self.feedback(&dx);
        }
        Ok(Innovation {
            y: *y,
            s_diag,
            nis,
            accepted,
        })
    }

    /// Odometer as velocity (zIV) with the non-holonomic constraint, over the
    /// window since the previous odometer update: `ds_m` is the path length
    /// the odometer measured in it (direction-independent, ≥ 0), with 1σ
    /// `ds_sigma_m` (quantization and wheel disagreement).
    pub fn update_odometer(
        &mut self,
        ds_m: f64,
        ds_sigma_m: f64,
    ) -> anyhow::Result<Option<Innovation<3>>> {
        let t = self.odo_dt_s;
        if t <= 0.0 {
            return Ok(None);
        }
        let sign = match self.direction {
            Direction::Forward => 1.0,
            Direction::Backward => -1.0,
        };
        self.distance_m += sign * ds_m;
        let speed = ds_m / (1.0 + self.odo_scale) / t;
        let (mu_y, mu_z) = self.odo_mis_rad;
        // Mean body velocity of the INS over the window (the same in both directions).
        let v_ins_b = self.odo_disp_b_m / t;
        let v_odo_b = speed * Vector3::new(1.0, mu_z, -mu_y);
        let y = v_ins_b - v_odo_b;
        let c = self.state.dcm();
        let h = model::odometer_velocity_h(&c, &self.state.vel_enu_m_s, speed);
        let r = SVector::<f64, 3>::new(
            (ds_sigma_m / t).powi(2),
            self.cfg.nhc_sigma_m_s.powi(2),
            self.cfg.nhc_sigma_m_s.powi(2),
        );
        self.odo_disp_b_m = Vector3::zeros();
        self.odo_dt_s = 0.0;
        self.update(&h, &r, &y, Gate::None).map(Some)
    }

    /// Zero velocity while the tool stands still.
    pub fn update_zero_velocity(&mut self) -> anyhow::Result<Innovation<3>> {
        let y = self.state.vel_enu_m_s;
        let r = SVector::<f64, 3>::repeat(self.cfg.zupt_sigma_m_s.powi(2));
        self.odo_disp_b_m = Vector3::zeros();
        self.odo_dt_s = 0.0;
        self.update(&model::zero_velocity_h(), &r, &y, Gate::None)
    }

    /// Noise covariance (ENU, m²) of a marker fix: the survey's 1σ
    /// `sigma_enu_m` plus an along-track term `along_track_sigma_m` (speed ×
    /// pass-time uncertainty) in the current direction of motion.
    pub fn marker_noise(
        &self,
        sigma_enu_m: &Vector3<f64>,
        along_track_sigma_m: f64,
    ) -> Matrix3<f64> {
        let mut r = Matrix3::from_diagonal(&sigma_enu_m.map(|s| s * s));
        let v = self.state.vel_enu_m_s;
        if v.norm() > 1e-3 {
            let u = v / v.norm();
            r += along_track_sigma_m.powi(2) * u * u.transpose();
        }
        r
    }

    /// Covariance (ENU, m²) of the position error, after bringing the
    /// covariance up to the state time.
    pub fn position_covariance(&mut self) -> anyhow::Result<Matrix3<f64>> {
        self.covariance_step()?;
        Ok(self
            .p
            .covariance()
            .fixed_view::<3, 3>(POS, POS)
            .into_owned())
    }

    /// A position fix (a marker pass, zI): `fix` with noise covariance `r`
    /// (ENU, m², see [`Ekf::marker_noise`]), gated by `gate` (3 dof).
    pub fn update_position(
        &mut self,
        fix: &Geodetic,
        r: &Matrix3<f64>,
        gate: Gate,
    ) -> anyhow::Result<Innovation<3>> {
        self.covariance_step()?;
        let y = crate::earth::enu_from(fix, &self.state.pos);
        // Decorrelate R = L Lᵀ: z̄ = L⁻¹ z has identity noise (Bierman 1977 §II.5).
        let l = r
            .cholesky()
            .ok_or_else(|| anyhow::anyhow!("marker covariance not positive definite"))?
            .l();
        let l_inv = l
            .try_inverse()
            .ok_or_else(|| anyhow::anyhow!("marker covariance not invertible"))?;
        let h = l_inv * model::position_h();
        let y_bar = l_inv * y;
        let mut inn = self.update(&h, &SVector::<f64, 3>::repeat(1.0), &y_bar, gate)?;
        inn.y = y;
        Ok(inn)
    }

    /// The chi-square bound of this filter's own marker gate (3 dof).
    pub fn marker_gate(&self) -> Gate {
        Gate::Chi2(self.cfg.gate_chi2_3dof)
    }

    /// Covariance of the navigation errors (δr ENU m, δv m/s, φ rad): the
    /// block the forward–backward merge combines.
    pub fn nav_covariance(&self) -> SMatrix<f64, 9, 9> {
        self.p
            .covariance()
            .fixed_view::<9, 9>(POS, POS)
            .into_owned()
    }

    /// 1σ position (E, N, U, m) and attitude (about E, N, U, rad) uncertainty.
    pub fn sigmas(&self) -> (Vector3<f64>, Vector3<f64>) {
        let d = self.p.diagonal_variances();
        (
            Vector3::new(d[POS], d[POS + 1], d[POS + 2]).map(f64::sqrt),
            Vector3::new(d[ATT], d[ATT + 1], d[ATT + 2]).map(f64::sqrt),
        )
    }
}
