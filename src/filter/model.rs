//! The error-state model of the integrated solution (mission brief,
//! "Estimation problem"): SINS position, velocity and attitude errors, gyro
//! and accelerometer bias states (random constant plus first-order
//! Gauss–Markov), and the odometer's scale factor and two misalignment angles.
//!
//! Conventions (Groves 2nd ed. §14.2, ENU, "phi-angle" form):
//! - δr = position error in metres, ENU at the true position (est − true);
//! - δv = v_est − v_true, ENU, m/s;
//! - φ: C_est = (I − [φ×]) C_true, rad (a small rotation of the estimated frame);
//! - bias states are the residual sensor errors not yet compensated
//!   (measured = true + bias), rad/s and m/s²;
//! - k: odometer scale error, ṡ_meas = (1 + k) ṡ; μ = (μ_y, μ_z): the
//!   odometer axis in the body is (1, μ_z, −μ_y) (small yaw μ_z and pitch μ_y);
//! - e_x = (k_x, m_xy, m_xz): the x row of the accelerometer triad's
//!   diag(scale) + misalignment, f_x,meas = (1 + k_x) f_x + m_xy f_y +
//!   m_xz f_z + b_x. As the tool rolls, gravity turns in the body's y-z plane and
//!   m·g becomes an x bias that swings with the roll (±220 µg for the 2.2σ x
//!   row of seed 13); k_x acts on the slopes and on the accelerations out of
//!   stalls. The bias states cannot follow either, and an x error is read as
//!   pitch: one pitch error for both filters, a common height drift
//!   (BENCHMARKS.md, session 16/17).
//!
//! Continuous error dynamics δẋ = F δx + G w (Groves eqs. 14.63–14.69,
//! simplified for speeds ≪ orbital: transport-rate coupling terms of order
//! v/R neglected except in −[ω_in×]φ):
//! - δṙ = δv
//! - δv̇ = [f^n×] φ − [(2ω_ie + ω_en)×] δv + (2γ/R) δr_U e_U + C_b^n δb_a +
//!   C_b^n x̂ (δe_x · f^b), x̂ = (1, 0, 0)
//! - φ̇ = −[ω_in×] φ − C_b^n δb_g
//! - δḃ_const = 0, δḃ_gm = −δb_gm / τ + w, δė_x = w (a slow random walk)
//!
//! With the odometer as position (zIII, mission brief) three more states,
//! [`ODO_POS`]..[`N_DR`], hold δr_odo = r_odo − r_true (ENU m), the error of
//! the odometric point M'' dead-reckoned with the SINS attitude,
//! ṙ_odo = C_est a(μ̂) ṡ_meas / (1 + k̂), a(μ) = (1, μ_z, −μ_y). With
//! C_est = (I − [φ×]) C, ṡ_meas / (1 + k̂) = (1 + δk) ṡ and the true motion
//! C a(μ̂ + δμ) ṡ, to first order (v^n = C a ṡ):
//! - δṙ_odo = [v^n×] φ + δk v^n − ṡ C_b^n (0, δμ_z, −δμ_y)
//!
//! The first [`N`] states keep their indices in both state vectors.

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

use crate::earth::{
    earth_rate_enu_rad_s, meridian_radius_m, normal_gravity_m_s2, prime_vertical_radius_m,
    transport_rate_enu_rad_s,
};
use crate::ins::NavState;

/// Number of error states.
pub const N: usize = 27;
/// Index of the first component of each block.
pub const POS: usize = 0;
pub const VEL: usize = 3;
pub const ATT: usize = 6;
pub const BG_CONST: usize = 9;
pub const BG_GM: usize = 12;
pub const BA_CONST: usize = 15;
pub const BA_GM: usize = 18;
pub const ODO_SCALE: usize = 21;
pub const ODO_MIS: usize = 22;
/// The x accelerometer's scale error and misalignment toward body y and z
/// (k_x, m_xy, m_xz): the x row of the triad's error matrix.
pub const BA_X: usize = 24;
/// Odometric dead-reckoning position error δr_odo (odometer as position only).
pub const ODO_POS: usize = 27;
/// Number of error states with the odometer as position (zIII).
pub const N_DR: usize = 30;

pub type StateVec = SVector<f64, N>;
pub type StateMat = SMatrix<f64, N, N>;

/// Sensor error class: the spectral densities and correlation times of the
/// model (defaults of the simulator's class, issue 2: Optolink FOG, quartz
/// pendulous accelerometers).
#[derive(Clone, Debug)]
pub struct SensorClass {
    /// Angle random walk, rad/√s.
    pub arw_rad_sqrt_s: f64,
    /// Accelerometer white noise, m/s²/√Hz.
    pub accel_noise_m_s2_sqrt_hz: f64,
    /// Gyro random-constant bias 1σ, rad/s.
    pub gyro_bias_rad_s: f64,
    /// Gyro Gauss–Markov instability 1σ, rad/s, and its correlation time, s.
    pub gyro_gm_rad_s: f64,
    pub gyro_gm_tau_s: f64,
    /// Accelerometer random-constant bias 1σ, m/s².
    pub accel_bias_m_s2: f64,
    /// Accelerometer Gauss–Markov 1σ per body axis, m/s², and its correlation time, s.
    pub accel_gm_m_s2: Vector3<f64>,
    pub accel_gm_tau_s: f64,
    /// The x accelerometer's scale factor error 1σ (dimensionless) and
    /// misalignment 1σ toward body y and z, rad.
    pub accel_scale: f64,
    pub accel_misalignment_rad: f64,
    /// Their random walks, 1/√s and rad/√s.
    pub accel_scale_rw_per_sqrt_s: f64,
    pub accel_misalignment_rw_rad_sqrt_s: f64,
    /// Odometer scale factor 1σ (dimensionless) and misalignment 1σ, rad.
    pub odo_scale: f64,
    pub odo_misalignment_rad: f64,
    /// Random walk of the odometer scale, 1/√s, and of its axis, rad/√s.
    pub odo_scale_rw_per_sqrt_s: f64,
    pub odo_misalignment_rw_rad_sqrt_s: f64,
}

impl Default for SensorClass {
    fn default() -> Self {
        let deg_h = std::f64::consts::PI / 180.0 / 3600.0;
        let ug = 9.80665e-6;
        // The datasheet's 100 ppm and 20" (the simulator's class).
        let (accel_scale, accel_misalignment_rad) = (100e-6, (20.0f64 / 3600.0).to_radians());
        Self {
            arw_rad_sqrt_s: 0.005 * std::f64::consts::PI / 180.0 / 60.0,
            accel_noise_m_s2_sqrt_hz: 20.0 * ug,
            gyro_bias_rad_s: 0.05 * deg_h,
            gyro_gm_rad_s: 0.01 * deg_h,
            gyro_gm_tau_s: 3600.0,
            accel_bias_m_s2: 100.0 * ug,
            // y and z: the datasheet's 20 µg / 30 min instability, widened to
            // 150 µg / 10 min: the model has no scale-factor or misalignment
            // states for them, and with the tool rolling a turn per 2 km, 100-200
            // ppm of scale and 20" of misalignment act on gravity as a bias of
            // ~150 µg that changes over minutes (V80 0.17 -> 0.11 m). x: the
            // datasheet's 20 µg, its scale and misalignment being states
            // (`BA_X`). Measured (BENCHMARKS.md, session 16/17): all-points V80 at
            // 6000 m 0.134 -> 0.112 m against 150 µg on x.
            accel_gm_m_s2: Vector3::new(20.0 * ug, 150.0 * ug, 150.0 * ug),
            accel_gm_tau_s: 600.0,
            accel_scale,
            accel_misalignment_rad,
            // 0.03 of those per √s: a random walk that reaches the class σ in
            // 1100 s. Not the instrument's drift (far smaller) but forgetting:
            // as random constants the states kept what a fault pulled into them
            // (the demo's stuck wheel with exclusion off: k_x −5.2e-3, 52σ,
            // windows flagged up to 0.7 km past it; tests/reliability.rs).
            // 0.01 still left one; on the 80 benchmark runs 0.03 moves H80 and
            // V80 by −8 to +5 mm (BENCHMARKS.md, session 16/17).
            accel_scale_rw_per_sqrt_s: 0.03 * accel_scale,
            accel_misalignment_rw_rad_sqrt_s: 0.03 * accel_misalignment_rad,
            odo_scale: 0.003,
            odo_misalignment_rad: 0.5f64.to_radians(),
            // Zero by measurement: a random walk of 1e-4/√s made 1000 m-spacing
            // runs worse (H80 0.15 -> 0.22 m); kept as a knob.
            odo_scale_rw_per_sqrt_s: 0.0,
            odo_misalignment_rw_rad_sqrt_s: 0.0,
        }
    }
}

/// The navigation quantities the error model is linearized about.
#[derive(Clone, Copy, Debug)]
pub struct Linearization {
    /// Body-to-ENU attitude.
    pub c_bn: Matrix3<f64>,
    /// Velocity in ENU, m/s.
    pub v_n_m_s: Vector3<f64>,
    /// Specific force in ENU, m/s².
    pub f_n_m_s2: Vector3<f64>,
    /// Earth rate and transport rate in ENU, rad/s.
    pub w_ie_n_rad_s: Vector3<f64>,
    pub w_en_n_rad_s: Vector3<f64>,
    /// Normal gravity magnitude, m/s², and the mean Earth radius √(M N) + h, m.
    pub gravity_m_s2: f64,
    pub radius_m: f64,
}

impl Linearization {
    /// At the navigation state `s` with the body specific force `f_b_m_s2`.
    pub fn at(s: &NavState, f_b_m_s2: &Vector3<f64>) -> Self {
        let c_bn = s.dcm();
        Self {
            c_bn,
            v_n_m_s: s.vel_enu_m_s,
            f_n_m_s2: c_bn * f_b_m_s2,
            w_ie_n_rad_s: earth_rate_enu_rad_s(s.pos.lat_rad),
            w_en_n_rad_s: transport_rate_enu_rad_s(&s.pos, &s.vel_enu_m_s),
            gravity_m_s2: normal_gravity_m_s2(s.pos.lat_rad, s.pos.height_m),
            radius_m: (meridian_radius_m(s.pos.lat_rad) * prime_vertical_radius_m(s.pos.lat_rad))
                .sqrt()
                + s.pos.height_m,
        }
    }
}

fn put<const S: usize>(f: &mut SMatrix<f64, S, S>, r: usize, c: usize, m: &Matrix3<f64>) {
    f.fixed_view_mut::<3, 3>(r, c).copy_from(m);
}

/// The continuous dynamics matrix F of the module docs, for S = [`N`] or
/// S = [`N_DR`] states (the latter with the δr_odo rows).
pub fn dynamics<const S: usize>(lin: &Linearization, class: &SensorClass) -> SMatrix<f64, S, S> {
    let mut f = SMatrix::<f64, S, S>::zeros();
    put(&mut f, POS, VEL, &Matrix3::identity());
    put(&mut f, VEL, ATT, &lin.f_n_m_s2.cross_matrix());
    put(
        &mut f,
        VEL,
        VEL,
        &-(2.0 * lin.w_ie_n_rad_s + lin.w_en_n_rad_s).cross_matrix(),
    );
    f[(VEL + 2, POS + 2)] = 2.0 * lin.gravity_m_s2 / lin.radius_m;
    put(&mut f, VEL, BA_CONST, &lin.c_bn);
    put(&mut f, VEL, BA_GM, &lin.c_bn);
    // C_b^n x̂ f^bᵀ (module docs), f^b = C_n^b f^n.
    let f_b = lin.c_bn.transpose() * lin.f_n_m_s2;
    let x_n = lin.c_bn.column(0);
    put(&mut f, VEL, BA_X, &(x_n * f_b.transpose()));
    put(
        &mut f,
        ATT,
        ATT,
        &-(lin.w_ie_n_rad_s + lin.w_en_n_rad_s).cross_matrix(),
    );
    put(&mut f, ATT, BG_CONST, &-lin.c_bn);
    put(&mut f, ATT, BG_GM, &-lin.c_bn);
    for i in 0..3 {
        f[(BG_GM + i, BG_GM + i)] = -1.0 / class.gyro_gm_tau_s;
        f[(BA_GM + i, BA_GM + i)] = -1.0 / class.accel_gm_tau_s;
    }
    if S >= N_DR {
        // δṙ_odo = [v^n×] φ + δk v^n − ṡ C_b^n (0, δμ_z, −δμ_y) (module docs),
        // ṡ the speed along the body x axis.
        let v = lin.v_n_m_s;
        let speed = (lin.c_bn.transpose() * v).x;
        put(&mut f, ODO_POS, ATT, &v.cross_matrix());
        f.fixed_view_mut::<3, 1>(ODO_POS, ODO_SCALE).copy_from(&v);
        f.fixed_view_mut::<3, 1>(ODO_POS, ODO_MIS)
            .copy_from(&(speed * lin.c_bn.column(2)));
        f.fixed_view_mut::<3, 1>(ODO_POS, ODO_MIS + 1)
            .copy_from(&(-speed * lin.c_bn.column(1)));
    }
    f
}

/// Transition matrix over `dt_s` to second order: Φ = I + F Δt + ½ (F Δt)²
/// (Groves eq. 3.34 truncated; F changes slowly over the 0.3 s steps used).
/// F has about 80 non-zero entries of S² ≥ 576 ([`dynamics`]), so the square is
/// formed column by column from the non-zero entries only.
pub fn transition<const S: usize>(f: &SMatrix<f64, S, S>, dt_s: f64) -> SMatrix<f64, S, S> {
    let fdt = f * dt_s;
    let half = 0.5 * fdt;
    // (½FΔt)(FΔt), column j = Σ_k (FΔt)_kj · column k of ½FΔt, zeros skipped.
    let mut sq = SMatrix::<f64, S, S>::zeros();
    for j in 0..S {
        for k in 0..S {
            let b = fdt[(k, j)];
            if b != 0.0 {
                sq.column_mut(j).axpy(b, &half.column(k), 1.0);
            }
        }
    }
    SMatrix::<f64, S, S>::identity() + fdt + sq
}

/// Diagonal of the discrete process noise over `dt_s` (Q_d ≈ Q Δt; the
/// white noises enter velocity and attitude through C_b^n, which leaves an
/// isotropic density unchanged). Gauss–Markov: q = 2σ²/τ (Groves eq. 14.80).
/// The δr_odo states (S = [`N_DR`]) get theirs per odometer window (ekf.rs).
pub fn process_noise<const S: usize>(class: &SensorClass, dt_s: f64) -> SVector<f64, S> {
    let mut q = SVector::<f64, S>::zeros();
    for i in 0..3 {
        q[VEL + i] = class.accel_noise_m_s2_sqrt_hz.powi(2) * dt_s;
        q[ATT + i] = class.arw_rad_sqrt_s.powi(2) * dt_s;
        q[BG_GM + i] = 2.0 * class.gyro_gm_rad_s.powi(2) / class.gyro_gm_tau_s * dt_s;
        q[BA_GM + i] = 2.0 * class.accel_gm_m_s2[i].powi(2) / class.accel_gm_tau_s * dt_s;
    }
    // The effective odometer scale and axis wander: a wheel left out changes the
    // mean's scale, wear and debris change a wheel's radius. Random walks.
    q[ODO_SCALE] = class.odo_scale_rw_per_sqrt_s.powi(2) * dt_s;
    q[ODO_MIS] = class.odo_misalignment_rw_rad_sqrt_s.powi(2) * dt_s;
    q[ODO_MIS + 1] = class.odo_misalignment_rw_rad_sqrt_s.powi(2) * dt_s;
    q[BA_X] = class.accel_scale_rw_per_sqrt_s.powi(2) * dt_s;
    q[BA_X + 1] = class.accel_misalignment_rw_rad_sqrt_s.powi(2) * dt_s;
    q[BA_X + 2] = class.accel_misalignment_rw_rad_sqrt_s.powi(2) * dt_s;
    q
}

/// Initial variances: position and velocity from the alignment, attitude
/// (roll, pitch, heading about E, N, U), and the sensor class for the rest.
pub fn initial_variances(
    class: &SensorClass,
    position_sigma_m: Vector3<f64>,
    velocity_sigma_m_s: f64,
    attitude_sigma_rad: Vector3<f64>,
) -> StateVec {
    let mut p = StateVec::zeros();
    for i in 0..3 {
        p[POS + i] = position_sigma_m[i].powi(2);
        p[VEL + i] = velocity_sigma_m_s.powi(2);
        p[ATT + i] = attitude_sigma_rad[i].powi(2);
        p[BG_CONST + i] = class.gyro_bias_rad_s.powi(2);
        p[BG_GM + i] = class.gyro_gm_rad_s.powi(2);
        p[BA_CONST + i] = class.accel_bias_m_s2.powi(2);
        p[BA_GM + i] = class.accel_gm_m_s2[i].powi(2);
    }
    p[ODO_SCALE] = class.odo_scale.powi(2);
    p[ODO_MIS] = class.odo_misalignment_rad.powi(2);
    p[ODO_MIS + 1] = class.odo_misalignment_rad.powi(2);
    p[BA_X] = class.accel_scale.powi(2);
    p[BA_X + 1] = class.accel_misalignment_rad.powi(2);
    p[BA_X + 2] = class.accel_misalignment_rad.powi(2);
    p
}

/// Initial variances of the backward filter, which starts from the forward
/// end state with "no prior information" on the navigation errors (mission
/// brief): 10 m, 0.1 m/s, 0.1 deg of tilt and 1 deg of heading; the
/// sensor errors start from zero with the class's variances.
pub fn backward_initial_variances(class: &SensorClass) -> StateVec {
    initial_variances(
        class,
        Vector3::new(10.0, 10.0, 10.0),
        0.1,
        Vector3::new(
            0.1f64.to_radians(),
            0.1f64.to_radians(),
            1.0f64.to_radians(),
        ),
    )
}

/// Rows of H for the odometer velocity measurement (zIV) in the body frame,
/// z = C_est^T v_est − ṡ_meas e_x, with the non-holonomic constraint in the
/// y and z rows (Groves eq. 16.39 and §16.3 for the constraint):
/// z ≈ C^T δv + C^T [v^n×]^T φ … written out: C^T δv − C^T [v^n×] φ
///     − ṡ k e_x + ṡ (0, μ_z, −μ_y) + noise.
/// The lever arm of the wheel is taken as zero (wheels ring the pig's axis;
/// their mean path is the axis path).
pub fn odometer_velocity_h(
    c_bn: &Matrix3<f64>,
    v_n_m_s: &Vector3<f64>,
    speed_m_s: f64,
) -> SMatrix<f64, 3, N> {
    let mut h = SMatrix::<f64, 3, N>::zeros();
    let cnb = c_bn.transpose();
    h.fixed_view_mut::<3, 3>(0, VEL).copy_from(&cnb);
    h.fixed_view_mut::<3, 3>(0, ATT)
        .copy_from(&(-cnb * v_n_m_s.cross_matrix()));
    h[(0, ODO_SCALE)] = -speed_m_s;
    h[(1, ODO_MIS + 1)] = speed_m_s;
    h[(2, ODO_MIS)] = -speed_m_s;
    h
}

/// Rows of H for the odometer as position (zIII): z = r_sins − r_odo in ENU
/// m, the SINS position minus the odometric point M'', ≈ δr − δr_odo.
pub fn odometer_position_h() -> SMatrix<f64, 3, N_DR> {
    let mut h = SMatrix::<f64, 3, N_DR>::zeros();
    h.fixed_view_mut::<3, 3>(0, POS)
        .copy_from(&Matrix3::identity());
    h.fixed_view_mut::<3, 3>(0, ODO_POS)
        .copy_from(&-Matrix3::identity());
    h
}

/// Rows of a measurement on the first [`N`] states, as rows on all S states.
pub fn widen<const M: usize, const S: usize>(h: &SMatrix<f64, M, N>) -> SMatrix<f64, M, S> {
    let mut w = SMatrix::<f64, M, S>::zeros();
    w.fixed_view_mut::<M, N>(0, 0).copy_from(h);
    w
}

/// Rows of H for a position fix (markers, zI): z = r_est − r_fix in ENU m.
pub fn position_h() -> SMatrix<f64, 3, N> {
    let mut h = SMatrix::<f64, 3, N>::zeros();
    h.fixed_view_mut::<3, 3>(0, POS)
        .copy_from(&Matrix3::identity());
    h
}

/// φ from an estimated and a true attitude: C_est C_true^T = I − [φ×].
pub fn attitude_error(c_est: &Matrix3<f64>, c_true: &Matrix3<f64>) -> Vector3<f64> {
    let r = c_est * c_true.transpose();
    let a = 0.5 * (r - r.transpose());
    -Vector3::new(a[(2, 1)], a[(0, 2)], a[(1, 0)])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::earth::attitude::{Euler, quat_from_euler};
    use crate::earth::{
        Geodetic, earth_rate_enu_rad_s, enu_from, geodetic_at_enu, gravity_enu_m_s2,
        transport_rate_enu_rad_s,
    };
    use crate::ins::{ImuIncrement, Strapdown};
    use nalgebra::UnitQuaternion;

    /// The sparse square in [`transition`] is the dense Φ = I + FΔt + ½(FΔt)²
    /// to rounding (1e-15 relative: the same products, zeros skipped), on the
    /// model's F and on a dense F with no zero entry.
    #[test]
    fn transition_equals_the_dense_second_order_series() {
        let c = crate::earth::attitude::dcm_from_euler(&Euler {
            heading_rad: 0.35,
            pitch_rad: 0.01,
            roll_rad: 1.2,
        });
        let s = NavState {
            t_ns: 0,
            pos: Geodetic::from_deg(52.0, 48.0, 100.0),
            vel_enu_m_s: Vector3::new(1.0, 2.8, 0.02),
            att: UnitQuaternion::from_matrix(&c),
        };
        let lin = Linearization::at(&s, &(c.transpose() * Vector3::new(0.01, 0.02, 9.81)));
        let f_model: SMatrix<f64, N_DR, N_DR> = dynamics(&lin, &SensorClass::default());
        let f_dense = SMatrix::<f64, 6, 6>::from_fn(|i, j| ((i * 7 + j * 3) % 11) as f64 - 5.0);
        fn check<const S: usize>(f: &SMatrix<f64, S, S>, dt: f64) {
            let fdt = f * dt;
            let dense = SMatrix::<f64, S, S>::identity() + fdt + 0.5 * fdt * fdt;
            let sparse = transition(f, dt);
            let err = (sparse - dense).abs().max() / dense.abs().max();
            assert!(err < 1e-15, "relative difference {err}");
        }
        check(&f_model, 0.1);
        check(&f_dense, 0.01);
    }

    /// Increments of a body moving on a circle at constant speed and height,
    /// with constant body rates, generated by integrating its own truth with
    /// the mechanization (the truth is the nominal INS; the perturbed INS is
    /// the "estimate").
    fn nominal_increment(
        t_ns: u64,
        k: u64,
        c: &Matrix3<f64>,
        pos: &Geodetic,
        v: &Vector3<f64>,
    ) -> ImuIncrement {
        let dt = 0.01;
        // Specific force holding v constant in ENU against gravity and Coriolis,
        // plus a turn: a = ω_turn × v with ω_turn = 0.02 rad/s about Up.
        let w_turn = Vector3::new(0.0, 0.0, 0.02);
        let w_ie = earth_rate_enu_rad_s(pos.lat_rad);
        let w_en = transport_rate_enu_rad_s(pos, v);
        let f_n = w_turn.cross(v) - gravity_enu_m_s2(pos.lat_rad, pos.height_m)
            + (2.0 * w_ie + w_en).cross(v);
        let w_ib_b = c.transpose() * (w_ie + w_en + w_turn)
            + Vector3::new(0.01 * ((k as f64) * 0.003).sin(), 0.0, 0.0);
        ImuIncrement {
            t_ns,
            dt_s: dt,
            dtheta_rad: w_ib_b * dt,
            dv_m_s: c.transpose() * f_n * dt,
        }
    }

    /// `i` as a triad with gyro bias `bg`, accelerometer bias `ba` and x
    /// accelerometer row `e_x` measures it (module docs: measured = true + b,
    /// f_x + e_x · f).
    fn with_sensor_errors(
        i: &ImuIncrement,
        bg: &Vector3<f64>,
        ba: &Vector3<f64>,
        e_x: &Vector3<f64>,
    ) -> ImuIncrement {
        ImuIncrement {
            dtheta_rad: i.dtheta_rad + bg * i.dt_s,
            dv_m_s: i.dv_m_s + ba * i.dt_s + Vector3::new(e_x.dot(&i.dv_m_s), 0.0, 0.0),
            ..*i
        }
    }

    #[test]
    fn linear_model_predicts_the_nonlinear_error_growth() {
        // Propagate a nominal and a perturbed mechanization side by side for
        // 120 s and compare est − true with Φ δx0 built from F along the way.
        // Second-order terms (φ², δb·φ) are ~1e-3 of the first-order ones for
        // these perturbations, so 3 % agreement shows signs and couplings right.
        let class = SensorClass::default();
        let pos0 = Geodetic::from_deg(52.0, 48.0, 100.0);
        let att0 = quat_from_euler(&Euler {
            heading_rad: 0.6,
            pitch_rad: 0.03,
            roll_rad: 0.4,
        });
        let v0 = att0 * Vector3::new(3.0, 0.0, 0.0);
        let mut truth = Strapdown::new(NavState {
            t_ns: 0,
            pos: pos0,
            vel_enu_m_s: v0,
            att: att0,
        });
        let mut dx0 = StateVec::zeros();
        dx0.fixed_rows_mut::<3>(POS)
            .copy_from(&Vector3::new(2.0, -1.0, 0.5));
        dx0.fixed_rows_mut::<3>(VEL)
            .copy_from(&Vector3::new(0.02, 0.01, -0.01));
        dx0.fixed_rows_mut::<3>(ATT)
            .copy_from(&Vector3::new(2e-4, -1e-4, 5e-4));
        let bg = Vector3::new(1e-6, -2e-6, 1.5e-6);
        let ba = Vector3::new(5e-4, -3e-4, 4e-4);
        dx0.fixed_rows_mut::<3>(BG_CONST).copy_from(&bg);
        dx0.fixed_rows_mut::<3>(BA_CONST).copy_from(&ba);
        // The x accelerometer's row (k_x, m_xy, m_xz): with the roll of 0.4
        // rad, e_x·f^b is an x bias of ~3e-3 m/s², larger than `ba`.
        let e_x = Vector3::new(3e-4, 2e-4, -1.5e-4);
        dx0.fixed_rows_mut::<3>(BA_X).copy_from(&e_x);
        let c_est0 = (Matrix3::identity() - Vector3::new(2e-4, -1e-4, 5e-4).cross_matrix())
            * att0.to_rotation_matrix().matrix();
        let mut est = Strapdown::new(NavState {
            t_ns: 0,
            pos: geodetic_at_enu(&pos0, &Vector3::new(2.0, -1.0, 0.5)),
            vel_enu_m_s: v0 + Vector3::new(0.02, 0.01, -0.01),
            att: UnitQuaternion::from_matrix(&c_est0),
        });
        let mut phi_total = StateMat::identity();
        let mut c_true = *att0.to_rotation_matrix().matrix();
        for k in 1..=12_000u64 {
            let t_ns = k * 10_000_000;
            let s = truth.state;
            let inc = nominal_increment(t_ns, k, &c_true, &s.pos, &s.vel_enu_m_s);
            let lin = Linearization::at(&s, &(inc.dv_m_s / inc.dt_s));
            phi_total = transition(&dynamics::<N>(&lin, &class), inc.dt_s) * phi_total;
            truth.forward(&inc);
            est.forward(&with_sensor_errors(&inc, &bg, &ba, &e_x));
            c_true = truth.state.dcm();
        }
        let predicted = phi_total * dx0;
        let d_pos = enu_from(&truth.state.pos, &est.state.pos);
        let d_vel = est.state.vel_enu_m_s - truth.state.vel_enu_m_s;
        let d_att = attitude_error(&est.state.dcm(), &c_true);
        let check = |name: &str, actual: Vector3<f64>, block: usize| {
            let p: Vector3<f64> = predicted.fixed_rows::<3>(block).into();
            let rel = (actual - p).norm() / p.norm();
            assert!(
                rel < 0.03,
                "{name}: nonlinear {actual:?} vs linear {p:?} ({rel:.3})"
            );
        };
        check("position", d_pos, POS);
        check("velocity", d_vel, VEL);
        check("attitude", d_att, ATT);
    }

    #[test]
    fn linear_model_predicts_the_nonlinear_error_growth_backward_in_time() {
        // The same check in reverse time: nominal increments are generated
        // forward, then a nominal and a perturbed state integrate them backward
        // from the end (step_backward) and est − true is compared with the
        // product of Φ(−Δt) = I − F Δt + ½ (F Δt)².
        use crate::ins::step_backward;
        let class = SensorClass::default();
        let pos0 = Geodetic::from_deg(52.0, 48.0, 100.0);
        let att0 = quat_from_euler(&Euler {
            heading_rad: 0.6,
            pitch_rad: 0.03,
            roll_rad: 0.4,
        });
        let v0 = att0 * Vector3::new(3.0, 0.0, 0.0);
        let mut fwd = Strapdown::new(NavState {
            t_ns: 0,
            pos: pos0,
            vel_enu_m_s: v0,
            att: att0,
        });
        let mut incs = Vec::new();
        for k in 1..=12_000u64 {
            let s = fwd.state;
            let inc = nominal_increment(k * 10_000_000, k, &s.dcm(), &s.pos, &s.vel_enu_m_s);
            fwd.forward(&inc);
            incs.push(inc);
        }
        let end = fwd.state;
        let phi0 = Vector3::new(2e-4, -1e-4, 5e-4);
        let mut dx0 = StateVec::zeros();
        dx0.fixed_rows_mut::<3>(POS)
            .copy_from(&Vector3::new(2.0, -1.0, 0.5));
        dx0.fixed_rows_mut::<3>(VEL)
            .copy_from(&Vector3::new(0.02, 0.01, -0.01));
        dx0.fixed_rows_mut::<3>(ATT).copy_from(&phi0);
        let bg = Vector3::new(1e-6, -2e-6, 1.5e-6);
        let ba = Vector3::new(5e-4, -3e-4, 4e-4);
        dx0.fixed_rows_mut::<3>(BG_CONST).copy_from(&bg);
        dx0.fixed_rows_mut::<3>(BA_CONST).copy_from(&ba);
        let e_x = Vector3::new(3e-4, 2e-4, -1.5e-4);
        dx0.fixed_rows_mut::<3>(BA_X).copy_from(&e_x);
        let mut truth = end;
        let mut est = NavState {
            pos: geodetic_at_enu(&end.pos, &Vector3::new(2.0, -1.0, 0.5)),
            vel_enu_m_s: end.vel_enu_m_s + Vector3::new(0.02, 0.01, -0.01),
            att: UnitQuaternion::from_matrix(
                &((Matrix3::identity() - phi0.cross_matrix()) * end.dcm()),
            ),
            ..end
        };
        let mut phi_total = StateMat::identity();
        for k in (0..incs.len()).rev() {
            let inc = &incs[k];
            let prev = k.checked_sub(1).map(|j| incs[j]);
            let s = truth;
            let lin = Linearization::at(&s, &(inc.dv_m_s / inc.dt_s));
            phi_total = transition(&-dynamics::<N>(&lin, &class), inc.dt_s) * phi_total;
            truth = step_backward(&truth, prev.as_ref(), inc);
            let perturb = |i: &ImuIncrement| with_sensor_errors(i, &bg, &ba, &e_x);
            est = step_backward(&est, prev.map(|p| perturb(&p)).as_ref(), &perturb(inc));
        }
        let predicted = phi_total * dx0;
        let d_pos = enu_from(&truth.pos, &est.pos);
        let d_vel = est.vel_enu_m_s - truth.vel_enu_m_s;
        let d_att = attitude_error(&est.dcm(), &truth.dcm());
        let check = |name: &str, actual: Vector3<f64>, block: usize| {
            let p: Vector3<f64> = predicted.fixed_rows::<3>(block).into();
            let rel = (actual - p).norm() / p.norm();
            assert!(
                rel < 0.03,
                "{name}: nonlinear {actual:?} vs linear {p:?} ({rel:.3})"
            );
        };
        check("position", d_pos, POS);
        check("velocity", d_vel, VEL);
        check("attitude", d_att, ATT);
    }

    /// The odometric point M'' dead-reckoned for 120 s (360 m on the turning
    /// path of [`nominal_increment`]) with the INS attitude perturbed by
    /// φ0 and a gyro bias, the odometer by a scale error δk and an axis error
    /// δμ (estimated μ̂ = −δμ against a true axis along body x), and started
    /// δr_odo0 off: returns the nonlinear δr_odo at the end and the δr_odo
    /// rows of Φ(30 states) δx0.
    fn dead_reckoning_error(dx0: &SVector<f64, N_DR>) -> (Vector3<f64>, Vector3<f64>) {
        let class = SensorClass::default();
        let pos0 = Geodetic::from_deg(52.0, 48.0, 100.0);
        let att0 = quat_from_euler(&Euler {
            heading_rad: 0.6,
            pitch_rad: 0.03,
            roll_rad: 0.4,
        });
        let nav0 = NavState {
            t_ns: 0,
            pos: pos0,
            vel_enu_m_s: att0 * Vector3::new(3.0, 0.0, 0.0),
            att: att0,
        };
        let mut truth = Strapdown::new(nav0);
        let phi0: Vector3<f64> = dx0.fixed_rows::<3>(ATT).into();
        let bg: Vector3<f64> = dx0.fixed_rows::<3>(BG_CONST).into();
        let (dk, mu_y, mu_z) = (dx0[ODO_SCALE], dx0[ODO_MIS], dx0[ODO_MIS + 1]);
        let c_est0 =
            (Matrix3::identity() - phi0.cross_matrix()) * att0.to_rotation_matrix().matrix();
        let mut est = Strapdown::new(NavState {
            att: UnitQuaternion::from_matrix(&c_est0),
            ..nav0
        });
        let axis_est = Vector3::new(1.0, -mu_z, mu_y);
        let mut r_odo = geodetic_at_enu(&pos0, &dx0.fixed_rows::<3>(ODO_POS).into());
        // The true path as the model has it, along the true body x axis (the
        // mechanized truth slips off it by ~1e-4 rad on this path).
        let mut r_true = pos0;
        let mut phi_total = SMatrix::<f64, N_DR, N_DR>::identity();
        let mut c_true = *att0.to_rotation_matrix().matrix();
        for k in 1..=12_000u64 {
            let s = truth.state;
            let inc = nominal_increment(k * 10_000_000, k, &c_true, &s.pos, &s.vel_enu_m_s);
            let lin = Linearization::at(&s, &(inc.dv_m_s / inc.dt_s));
            phi_total = transition(&dynamics::<N_DR>(&lin, &class), inc.dt_s) * phi_total;
            let (att_before, true_before) = (est.state.att, s.att);
            truth.forward(&inc);
            est.forward(&ImuIncrement {
                dtheta_rad: inc.dtheta_rad + bg * inc.dt_s,
                ..inc
            });
            // The odometer reads (1 + δk) times the true path of the step.
            let ds = enu_from(&s.pos, &truth.state.pos).norm();
            let dir = 0.5 * (att_before * axis_est + est.state.att * axis_est);
            r_odo = geodetic_at_enu(&r_odo, &(dir * ds * (1.0 + dk)));
            let x = Vector3::x();
            r_true = geodetic_at_enu(
                &r_true,
                &(0.5 * (true_before * x + truth.state.att * x) * ds),
            );
            c_true = truth.state.dcm();
        }
        let predicted = (phi_total * dx0).fixed_rows::<3>(ODO_POS).into();
        (enu_from(&r_true, &r_odo), predicted)
    }

    #[test]
    fn linear_model_predicts_the_odometric_dead_reckoning_error_growth() {
        // Each error source alone, then all together: the growth of δr_odo
        // (beyond δr_odo0) agrees within 3 %; second-order terms (φ δk, δμ²)
        // are ~1e-3 of it, so this shows the signs and couplings of F right.
        let mut all = SVector::<f64, N_DR>::zeros();
        let sources: [(&str, usize, f64); 7] = [
            ("φ_E", ATT, 2e-4),
            ("φ_N", ATT + 1, -3e-4),
            ("φ_U", ATT + 2, 5e-4),
            ("gyro bias z", BG_CONST + 2, 1.5e-6),
            ("scale", ODO_SCALE, 1e-3),
            ("μ_y", ODO_MIS, -8e-4),
            ("μ_z", ODO_MIS + 1, 1.2e-3),
        ];
        for (name, i, x) in sources {
            let mut dx0 = SVector::<f64, N_DR>::zeros();
            dx0[i] = x;
            all[i] = x;
            let (actual, predicted) = dead_reckoning_error(&dx0);
            let rel = (actual - predicted).norm() / predicted.norm();
            assert!(
                predicted.norm() > 0.02 && rel < 0.03,
                "{name}: nonlinear {actual:?} vs linear {predicted:?} ({rel:.4})"
            );
        }
        let dr0 = Vector3::new(0.05, -0.03, 0.02);
        all.fixed_rows_mut::<3>(ODO_POS).copy_from(&dr0);
        let (actual, predicted) = dead_reckoning_error(&all);
        let rel = ((actual - dr0) - (predicted - dr0)).norm() / (predicted - dr0).norm();
        assert!(
            rel < 0.03,
            "all: nonlinear {actual:?} vs linear {predicted:?} ({rel:.4})"
        );
    }

    #[test]
    fn odometer_position_h_matches_the_measurement_perturbation() {
        // z = r_sins − r_odo (ENU at the point) with r_sins = r + δr and
        // r_odo = r + δr_odo: finite differences against H of every state.
        let r = Geodetic::from_deg(52.0, 48.0, 100.0);
        let h = odometer_position_h();
        let z = |dx: &SVector<f64, N_DR>| -> Vector3<f64> {
            let sins = geodetic_at_enu(&r, &dx.fixed_rows::<3>(POS).into());
            let odo = geodetic_at_enu(&r, &dx.fixed_rows::<3>(ODO_POS).into());
            enu_from(&odo, &sins)
        };
        let base = z(&SVector::zeros());
        for i in 0..N_DR {
            let mut dx = SVector::<f64, N_DR>::zeros();
            dx[i] = 1e-3;
            let fd = (z(&dx) - base) / 1e-3;
            let col: Vector3<f64> = h.column(i).into();
            assert!((fd - col).norm() < 1e-5, "state {i}: {fd:?} vs {col:?}");
        }
        // The first N columns of the 30-state F are the 27-state F.
        let s = NavState {
            t_ns: 0,
            pos: r,
            vel_enu_m_s: Vector3::new(1.0, 2.0, 0.1),
            att: quat_from_euler(&Euler {
                heading_rad: 1.1,
                pitch_rad: 0.05,
                roll_rad: -0.3,
            }),
        };
        let lin = Linearization::at(&s, &Vector3::new(0.1, -0.2, 9.8));
        let class = SensorClass::default();
        let f24 = dynamics::<N>(&lin, &class);
        let f27 = dynamics::<N_DR>(&lin, &class);
        assert_eq!(f27.fixed_view::<N, N>(0, 0).into_owned(), f24);
        assert_eq!(
            f27.fixed_view::<N_DR, 3>(0, ODO_POS).into_owned(),
            SMatrix::<f64, N_DR, 3>::zeros()
        );
    }

    #[test]
    fn odometer_h_matches_the_measurement_perturbation() {
        // z(x + δx) − z(x) = H δx to first order, by finite differences of the
        // measurement function z = C_est^T v_est − (1 + k) ṡ (1, μ_z, −μ_y).
        let c = *quat_from_euler(&Euler {
            heading_rad: 2.0,
            pitch_rad: -0.2,
            roll_rad: 1.0,
        })
        .to_rotation_matrix()
        .matrix();
        let speed = 3.0;
        let h = odometer_velocity_h(&c, &(c * Vector3::new(speed, 0.0, 0.0)), speed);
        let z = |dx: &StateVec| -> Vector3<f64> {
            // True world: attitude c, motion along the odometer axis a(μ) at `speed`;
            // the odometer reads (1 + k) ṡ; the estimate is perturbed by δv and φ.
            let phi: Vector3<f64> = dx.fixed_rows::<3>(ATT).into();
            let c_est = (Matrix3::identity() - phi.cross_matrix()) * c;
            let (k, mu_y, mu_z) = (dx[ODO_SCALE], dx[ODO_MIS], dx[ODO_MIS + 1]);
            let v_true = c * (speed * Vector3::new(1.0, mu_z, -mu_y));
            let v_est = v_true + Vector3::from(dx.fixed_rows::<3>(VEL));
            c_est.transpose() * v_est - (1.0 + k) * speed * Vector3::x()
        };
        let base = z(&StateVec::zeros());
        for i in [
            VEL,
            VEL + 1,
            VEL + 2,
            ATT,
            ATT + 1,
            ATT + 2,
            ODO_SCALE,
            ODO_MIS,
            ODO_MIS + 1,
        ] {
            let mut dx = StateVec::zeros();
            dx[i] = 1e-6;
            let fd = (z(&dx) - base) / 1e-6;
            let col: Vector3<f64> = h.column(i).into();
            assert!((fd - col).norm() < 1e-5, "state {i}: {fd:?} vs {col:?}");
        }
    }
}
