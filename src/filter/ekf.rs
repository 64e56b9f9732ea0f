//! The closed-loop error-state Kalman filter around the strapdown mechanization
//! (mission brief: "both the forward and the backward filters feed their
//! estimates back into the inertial dead reckoning"). One type serves both
//! directions of time: backward, the mechanization runs `step_backward` (on
//! an `EarthCache`, as forward `step_forward`) and the error dynamics use
//! Φ(−Δt).
//!
//! Sensor errors are compensated before the mechanization with the current
//! estimates; after every measurement update the estimated errors are fed back
//! into the navigation state and the compensation, and the error state is
//! zeroed (Groves §14.1.1, closed-loop). The covariance is propagated every
//! `cov_period_s` with F linearized at the current state and the interval's
//! mean specific force in the navigation frame; the odometer-velocity and
//! zero-velocity updates between steps act on the error at the last step
//! through Φ(t, t_k) (their rows H Φ, the estimate carried by Φ), markers
//! and zIII step the covariance to the state time first.
//!
//! The odometer corrects the SINS as velocity (zIV, [`Ekf::update_odometer`],
//! 27 error states; the non-holonomic rows every 0.1 s window, the
//! along-track row over 1 s, where the wheels' rounding no longer
//! random-walks: [`FilterConfig::odo_along_window_s`]) or, with
//! [`FilterConfig::odometer`] = position, as position (zIII,
//! [`Ekf::update_odometer_position`]): 30 states, the last three the error
//! of the odometric point the filter dead-reckons beside the SINS
//! (model.rs). The state dimension is a const generic of the covariance and
//! of the model, so the velocity mode keeps its 27-state cost.

use nalgebra::{Matrix3, RowSVector, SMatrix, SVector, UnitQuaternion, Vector3};

use super::model::{
    self, ATT, BA_CONST, BA_GM, BA_X, BG_CONST, BG_GM, Linearization, N, N_DR, ODO_MIS, ODO_POS,
    ODO_SCALE, POS, SensorClass, StateVec, VEL,
};
use super::ud::UdCovariance;
use crate::earth::{Geodetic, meridian_radius_m, prime_vertical_radius_m};
use crate::ins::{EarthCache, ImuIncrement, NavState};

/// Velocity random walk while the IMU is silent (a gap), m/s/√s: the speed
/// of a pig wanders by a few tenths of m/s over a minute or so (0.4 m/s 1σ
/// after 60 s, 0.8 m/s after 270 s).
pub const GAP_VELOCITY_RW_M_S_SQRT_S: f64 = 0.05;

/// Attitude uncertainty a gap adds per metre of path (rad/m), see [`Ekf::bridge`].
pub const GAP_TURN_RAD_PER_M: f64 = 0.01;

/// 1σ of the odometer-as-position measurement (zIII) beyond the modelled
/// δr_odo, m: the wheels' contact path against the axis, timing.
pub const ODOMETER_POSITION_SIGMA_M: f64 = 0.01;

/// How the odometer corrects the SINS (mission brief, "Estimation problem").
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum OdometerMode {
    /// zIV: window-mean body velocity against path length / window time,
    /// with the non-holonomic constraint; 27 error states.
    #[default]
    Velocity,
    /// zIII: SINS position against the odometric point dead-reckoned with the
    /// SINS attitude; 30 error states (δr_odo appended).
    Position,
}

impl OdometerMode {
    pub fn as_str(self) -> &'static str {
        match self {
            OdometerMode::Velocity => "velocity",
            OdometerMode::Position => "position",
        }
    }
}

/// Gaps at least this long end with a re-levelling (s): the tool may have
/// rolled by tens of degrees while the gyros were silent, too much for the
/// small-angle error model to absorb.
pub const RELEVEL_MIN_GAP_S: f64 = 1.0;

/// Specific force averaged over this long after such a gap for the
/// re-levelling, s (the accelerometer noise then tilts it by < 1e-3 rad).
const RELEVEL_WINDOW_S: f64 = 0.2;

/// 1σ tilt after re-levelling, rad: the tool's own acceleration over the
/// window, ±0.2 m/s² (a restart after a stall, the centripetal term of a
/// field bend at 3 m/s), read as gravity.
const RELEVEL_TILT_SIGMA_RAD: f64 = 0.02;

/// The odometer against the inertial solution: an along-track speed that
/// differs from the INS's by more than this many σ of the innovation and by
/// more than [`ODO_INS_MIN_DISAGREEMENT_M_S`] is a wheel that stuck or slid,
/// not noise (with one wheel, or all of them at once, the wheel combiner
/// has nothing to compare it with). The along-track row is then not
/// applied; the non-holonomic rows still are. A stuck wheel at 3 m/s is
/// ~100σ off; a slip of 10 % in a bend stays inside its bend noise.
pub const ODO_INS_GATE_SIGMA: f64 = 5.0;

/// The smallest speed disagreement the gate acts on while the wheels
/// turn, m/s: below it a slip is the odometer noise's to cover.
pub const ODO_INS_MIN_DISAGREEMENT_M_S: f64 = 0.3;

/// The same for a zero-velocity update after another one, m/s: a tool
/// stopped in truth leaves the INS a few mm/s 0.1 s after the last one
/// held it, while one pulling away from a stall on a stuck wheel gains
/// 0.1-0.3 m/s in every window. The first one of a still stretch has the
/// floor [`ODO_INS_MIN_DISAGREEMENT_M_S`]: an INS that coasted through a
/// stuck wheel into a stop may be off by 0.1-0.2 m/s there, more than its
/// σ says, and must still take the stop.
pub const ZUPT_INS_MIN_DISAGREEMENT_M_S: f64 = 0.02;

/// A long along-track window ([`FilterConfig::odo_along_window_s`]) closes
/// once the tool's axis turned by this much since it opened, rad: its row
/// takes H at the window's end, whose axis is then within 0.01 rad of the
/// window's mean (1 % of the cross-track velocity error leaks in).
pub const ALONG_MAX_TURN_RAD: f64 = 0.02;

/// 1σ noise of one odometer window's path, m (see [`crate::odometer::OdoStep`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OdometerNoise {
    /// The wheels' quantization: does not accumulate over windows.
    pub quantization_m: f64,
    /// Geometry and bends: independent between windows, so it accumulates.
    pub path_m: f64,
    /// A wheel slipping (pulling away from a stall): the same over the
    /// seconds of the slip, so it adds linearly over an along-track window.
    pub slip_m: f64,
}

impl OdometerNoise {
    /// The window alone, m.
    pub fn window_m(&self) -> f64 {
        self.quantization_m + self.path_m + self.slip_m
    }
}

/// What a zIV update did with its along-track row (row 0).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AlongRow {
    /// Applied over the along-track window that closed with this odometer
    /// window: row 0 of the innovation is the window's mean.
    Applied,
    /// The along-track window is still open: row 0 holds this odometer
    /// window's innovation and its noise variance (no H P Hᵀ); only the
    /// non-holonomic rows were applied.
    Pending,
    /// Left out: the wheels disagree with the INS ([`ODO_INS_GATE_SIGMA`]);
    /// the along-track window restarts.
    Disagreed,
}

/// One odometer-as-velocity update (zIV).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OdometerUpdate {
    /// The three rows (along-track, lateral, vertical body velocity);
    /// `accepted` is false when the along-track row disagreed.
    pub inn: Innovation<3>,
    pub along: AlongRow,
}

impl OdometerUpdate {
    /// ν²/S of the along-track row, when it was applied.
    pub fn along_nis(&self) -> Option<f64> {
        (self.along == AlongRow::Applied).then(|| self.inn.y.x.powi(2) / self.inn.s_diag.x)
    }
}

/// The open along-track window of zIV (see [`FilterConfig::odo_along_window_s`]).
#[derive(Clone, Copy, Debug, Default)]
struct AlongWindow {
    /// ∫ (INS body x-velocity − odometer speed) dt over the window, m,
    /// brought to the current velocity after each feedback.
    y_m: f64,
    t_s: f64,
    /// Path, scale-corrected, m.
    ds_m: f64,
    /// Σ of the windows' accumulating path variances, m², and of their slip σ, m.
    path_var_m2: f64,
    slip_m: f64,
    /// The tool's axis (ENU unit vector) where the window opened.
    start_axis_n: Option<Vector3<f64>>,
}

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
    /// Covariance propagation period, s. 0.2 s gives the same accuracy as
    /// 0.1 s on the 18 benchmark runs (H80 equal, V80 within 0.001 m) at half
    /// the covariance cost, and 0.3 s the same as 0.2 s (H80 within 0.002 m,
    /// V80 within 0.003 m, separation mean squares within 0.03) at two thirds
    /// of it; 0.5 s made the separation dishonest before the heading
    /// linearization terms (BENCHMARKS.md, `pignav process` at scale,
    /// sessions 6-8).
    pub cov_period_s: f64,
    /// Non-holonomic constraint noise: lateral and vertical body velocity, m/s
    /// (the pig rides the pipe wall on its cups; welds and ovality jolt it by
    /// a cm/s or so, but the pipe bounds its offset from the axis to mm, so
    /// the violation has little power at low frequency, while white noise
    /// of σ per 0.1 s window lets the cross-track position random-walk by
    /// σ √(0.1 s) per √s: 8 cm per 1000 m at 0.015 m/s and 3.3 m/s).
    /// Session 1: 0.03 -> 0.015 took H80 0.117-0.258 -> 0.095-0.254 m, V80
    /// 0.07-0.16 -> 0.05-0.15 m on six runs. Session 15 (BENCHMARKS.md):
    /// 0.015 -> 0.0075 on the 80 benchmark runs took V80 −3 to −22 % at
    /// 500-2000 m and the pooled inside-80 % shares from 5 to 8 of 10 cells
    /// in 70-90 %, the separation's χ² from 2.21 to 2.66 (of 3); on eight
    /// held-out seeds likewise. Session 18, with the 27 states: 0.0075 ->
    /// 0.006 took V80 −2 to −7 mm at 1000-6000 m and the vertical
    /// separation's mean square from 0.65 to 0.71 (H80 within 2 mm); 0.005
    /// and below bring the heading after a 60 s IMU gap past 3σ and flag a
    /// window 700 m after an unexcluded stuck wheel, 170 m after the last
    /// slip (`tests/reliability.rs`).
    pub nhc_sigma_m_s: f64,
    /// Zero-velocity measurement noise while the tool stands still, m/s.
    pub zupt_sigma_m_s: f64,
    /// The zero-velocity noise along the tool's axis, m/s: the wheels read
    /// still over two windows while the tool may creep below a tick per two
    /// windows (at a departure before the first tick, into a stop), so
    /// along the axis the update cannot be sharper than that creep
    /// ([`FilterConfig::creep_sigma`]); never below `zupt_sigma_m_s`. With
    /// 2 mm/s there and the non-holonomic σ at 0.0075, departures flagged
    /// the first zero-velocity window of 11 of 80 benchmark runs (NIS 22 at
    /// 1.2 cm/s of creep; BENCHMARKS.md, session 15).
    pub zupt_along_sigma_m_s: f64,
    /// Chi-square gate for 3-component position fixes (99.9 %, 3 dof).
    pub gate_chi2_3dof: f64,
    /// The odometer as velocity (zIV, 27 states) or as position (zIII, 30).
    pub odometer: OdometerMode,
    /// With the odometer as position, also apply the non-holonomic rows.
    pub position_nhc: bool,
    /// Leave out the odometer's along-track speed where it disagrees with the
    /// INS ([`ODO_INS_GATE_SIGMA`]; zIV and zero velocity).
    pub odometer_ins_gate: bool,
    /// zIV's along-track row spans this long, s (whole odometer windows;
    /// the non-holonomic rows stay per window). The wheels' quantization is
    /// the difference of the roundings at a window's ends: white noise of
    /// that variance per 0.1 s window random-walks the along-track position
    /// by tick/√18 a window (3 wheels; 3 cm over 500 m at 3 m/s) where the
    /// truth stays within a tick, and made the prediction between markers
    /// overstate its along-track growth (BENCHMARKS.md, session 18: the
    /// forward's along-track mean (e/σ)² 0.65 -> 0.51 over a 500 m
    /// interval). Over 1 s windows the rounding is 1/10 as large against the
    /// path and its walk √10 smaller. Session 19, 0.1 -> 1 s on the 80
    /// benchmark runs: every pooled inside-80 % share in 70-90 % (was 7 of
    /// 10 cells), the horizontal mean (e/σ)² nearer 1 at 500-2000 m (e.g.
    /// 1000 m 0.80/0.90 -> 0.93/1.00), H80 −2 to −8 mm; 2 s was within the
    /// seeds' spread of 1 s. The 60 km runs at 6000 m, two of three already
    /// overconfident, more so (inside-80 % H 75 -> 66 %). A window closes
    /// early where the axis turned by [`ALONG_MAX_TURN_RAD`], or where the
    /// INS is less certain than one window (see `update_odometer`). 0 (or
    /// one window): every window.
    pub odo_along_window_s: f64,
}

impl FilterConfig {
    /// 1σ of a creep the wheels cannot see: a speed uniform between zero and
    /// one tick (`meters_per_tick`) per two odometer windows of `window_s`
    /// (the wheel combiner's "still"): tick / (2 window) / √3.
    pub fn creep_sigma(meters_per_tick: f64, window_s: f64) -> f64 {
        meters_per_tick / (2.0 * window_s) / 3f64.sqrt()
    }
}

impl Default for FilterConfig {
    fn default() -> Self {
        Self {
            class: SensorClass::default(),
            cov_period_s: 0.3,
            nhc_sigma_m_s: 0.006,
            zupt_sigma_m_s: 0.002,
            zupt_along_sigma_m_s: Self::creep_sigma(0.003, 0.1),
            gate_chi2_3dof: 16.266,
            odometer: OdometerMode::Velocity,
            position_nhc: true,
            odometer_ins_gate: true,
            odo_along_window_s: 1.0,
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

/// Per-component NIS sums Σ ν²/S of one odometer-as-position update.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OdometerPositionNis {
    /// The three zIII components.
    pub position: f64,
    /// The two non-holonomic rows, when applied.
    pub non_holonomic: Option<f64>,
}

/// The error-state covariance: [`N`] states with the odometer as velocity,
/// [`N_DR`] with it as position (the velocity mode keeps its 27-state cost).
// Two filters live per run, inline (no pointer chase on the hot path).
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug)]
enum Covariance {
    Velocity(UdCovariance<N>),
    Position(UdCovariance<N_DR>),
}

/// `$body` on the covariance of either size, bound to `$p` (the same code
/// for both arms, generic over the state count).
macro_rules! on_cov {
    ($cov:expr, $p:ident => $body:expr) => {
        match $cov {
            Covariance::Velocity($p) => $body,
            Covariance::Position($p) => $body,
        }
    };
}

/// The filter: mechanization, covariance, sensor compensation.
#[derive(Clone, Debug)]
pub struct Ekf {
    pub state: NavState,
    pub direction: Direction,
    p: Covariance,
    cfg: FilterConfig,
    prev: Option<ImuIncrement>,
    /// The mechanization's Earth terms, kept between steps.
    earth: EarthCache,
    /// Compensation: gyro and accelerometer bias (constant and Gauss–Markov parts).
    pub gyro_bias_rad_s: Vector3<f64>,
    pub gyro_gm_rad_s: Vector3<f64>,
    pub accel_bias_m_s2: Vector3<f64>,
    pub accel_gm_m_s2: Vector3<f64>,
    /// The x accelerometer's scale error and misalignment toward body y and
    /// z (k_x, m_xy, m_xz; dimensionless, rad).
    pub accel_x_row: Vector3<f64>,
    /// Odometer scale error and misalignment (μ_y, μ_z), rad.
    pub odo_scale: f64,
    pub odo_mis_rad: (f64, f64),
    /// Covariance-step accumulators: elapsed time and Σ C_b^n Δv (ENU, m/s).
    cov_dt_s: f64,
    cov_dv_n: Vector3<f64>,
    /// F at the last covariance step without its velocity-attitude block,
    /// for the updates until the next ([`SparseF`]; 27 states only).
    step_f: Option<SparseF>,
    /// Odometer-window accumulators: ∫ C^T v dt (body displacement) and time.
    odo_disp_b_m: Vector3<f64>,
    odo_dt_s: f64,
    /// zIV's open along-track window, and the tool's axis (ENU) at the end
    /// of the last odometer window (where the next one opens).
    along: AlongWindow,
    odo_last_axis_n: Vector3<f64>,
    /// Path length integrated from the odometer, m.
    pub distance_m: f64,
    /// Odometer as position: the odometric point M'' and, over the current
    /// odometer window, ∫ C_b^n a(μ̂) dt (its mean direction of travel).
    pub odo_point: Geodetic,
    odo_axis_n: Vector3<f64>,
    /// Inside an IMU gap: its length so far, s, and the path bridged, m
    /// (None once a sample arrives), so that the uncertainty of the whole
    /// gap is added however many bridge calls it takes.
    gap: Option<(f64, f64)>,
    /// After a long gap: the specific force (ENU, summed Δv) and time
    /// accumulated for the re-levelling, and the odometer speed, m/s.
    relevel: Option<(Vector3<f64>, f64)>,
    relevel_pending_window: bool,
    odo_speed_m_s: f64,
    /// The last odometer window was a zero-velocity one (see
    /// [`ZUPT_INS_MIN_DISAGREEMENT_M_S`]).
    after_zupt: bool,
    /// The last step's end attitude, velocity and body-frame velocity: the
    /// next step's start unless a correction changed the state since.
    last_v_b: (UnitQuaternion<f64>, Vector3<f64>, Vector3<f64>),
    /// The Gauss–Markov decay factors of the last sample interval: (Δt, gyro, accelerometer).
    gm_decay: (f64, f64, f64),
}

fn put_row<const M: usize, const S: usize>(h: &SMatrix<f64, M, S>, i: usize) -> RowSVector<f64, S> {
    h.row(i).into_owned()
}

/// `pos` moved by −d (ENU m): the closed-loop position correction.
fn corrected(pos: &Geodetic, d: &Vector3<f64>) -> Geodetic {
    let rm = meridian_radius_m(pos.lat_rad) + pos.height_m;
    let rn = prime_vertical_radius_m(pos.lat_rad) + pos.height_m;
    Geodetic {
        lat_rad: pos.lat_rad - d[1] / rm,
        lon_rad: pos.lon_rad - d[0] / (rn * pos.lat_rad.cos()),
        height_m: pos.height_m - d[2],
    }
}

/// The covariance after a re-levelling (see [`Ekf::relevel_with`]): the tilt
/// (E, N) restarts from [`RELEVEL_TILT_SIGMA_RAD`], uncorrelated; the
/// velocity, set to the odometer speed along the estimated body axis, has
/// the error δv = [v×]φ + δs x_n (the axis is off by the attitude error, the
/// speed by the odometer's 0.05 m/s + 5 %), plus 0.01 m/s of its own so that
/// P stays positive definite. The heading keeps its variance and correlations.
fn relevel_covariance<const S: usize>(
    p: &mut UdCovariance<S>,
    vel_n_m_s: &Vector3<f64>,
    axis_n: &Vector3<f64>,
) -> Option<()> {
    let mut c = p.covariance();
    for i in [ATT, ATT + 1] {
        c.row_mut(i).fill(0.0);
        c.column_mut(i).fill(0.0);
        c[(i, i)] = RELEVEL_TILT_SIGMA_RAD.powi(2);
    }
    let a = vel_n_m_s.cross_matrix();
    let p_phi: SMatrix<f64, 3, S> = c.fixed_rows::<3>(ATT).into_owned();
    let p_v = a * p_phi;
    c.fixed_rows_mut::<3>(VEL).copy_from(&p_v);
    c.fixed_columns_mut::<3>(VEL).copy_from(&p_v.transpose());
    let p_phiphi: Matrix3<f64> = c.fixed_view::<3, 3>(ATT, ATT).into_owned();
    let speed_sigma = 0.05 + 0.05 * vel_n_m_s.norm();
    let p_vv = a * p_phiphi * a.transpose()
        + speed_sigma.powi(2) * axis_n * axis_n.transpose()
        + Matrix3::identity() * 0.01f64.powi(2);
    c.fixed_view_mut::<3, 3>(VEL, VEL).copy_from(&p_vv);
    *p = UdCovariance::from_covariance(&c)?;
    Some(())
}

/// Variances (m²/s², along and across the body axis; m² when given a path
/// length instead of a speed) that the linearized body-velocity rows leave
/// out when the heading error ψ ~ N(0, σ²) is large, as after a long IMU
/// gap: along, v(cos ψ − 1) ≈ −vψ²/2 with variance v²σ⁴/2; across,
/// v(sin ψ − ψ) ≈ −vψ³/6 with variance 15v²σ⁶/36 (Gaussian moments
/// E ψ⁴ = 3σ⁴, E ψ⁶ = 15σ⁶). Added to R, they keep a few odometer
/// updates from "estimating" a 30° heading error as if the model were linear
/// (the σ collapsed to 1° while the error stayed 3°); at the σ of normal
/// navigation (< 0.1°) they are under a millionth of the constraint's R.
pub(crate) fn heading_linearization_variance(speed_m_s: f64, var_psi_rad2: f64) -> (f64, f64) {
    let v2 = speed_m_s * speed_m_s;
    (
        0.5 * v2 * var_psi_rad2.powi(2),
        15.0 / 36.0 * v2 * var_psi_rad2.powi(3),
    )
}

/// One Thornton time update of S states over `dt` with the error dynamics
/// `f` (see [`Ekf::covariance_step`]).
fn time_step<const S: usize>(
    p: &mut UdCovariance<S>,
    f: &SMatrix<f64, S, S>,
    class: &SensorClass,
    dt: f64,
) -> Result<(), super::UdError> {
    let phi = model::transition(f, dt);
    let q = model::process_noise::<S>(class, dt);
    p.time_update(&phi, &q)
}

/// The error dynamics F in the given direction of time.
fn dynamics_in<const S: usize>(
    lin: &Linearization,
    class: &SensorClass,
    direction: Direction,
) -> SMatrix<f64, S, S> {
    let f = model::dynamics::<S>(lin, class);
    match direction {
        Direction::Forward => f,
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
            fb
        }
    }
}

/// Room for the non-zero entries of the 27-state F ([`model::dynamics`]: 67
/// outside the velocity-attitude block, 6 in it).
const SPARSE_F_CAP: usize = 76;

/// A sparse 27 × 27 matrix as its non-zero entries (row, column, value):
/// F at the last covariance step without its velocity-attitude block
/// ([`Ekf::step_f`]), or F Δt over the part of a covariance period since
/// the step, for Φ(t, t_k) = I + F Δt (≤ 0.3 s: the second-order terms are
/// below 1e-8 of the first here, e.g. a 0.02 °/h drift moves δv by
/// ½ g b Δt² ≈ 4e-9 m/s). F at t_k in place of F over [t_k, t] is also
/// within first order, but for [f×], whose specific force turns in a bend
/// within the period: that block is the interval's own Σ C Δv (the
/// x-accelerometer row's columns, C x̂ f^bᵀ, 100 ppm and 20" of f, keep the
/// step's).
#[derive(Clone, Copy, Debug)]
struct SparseF {
    n: usize,
    e: [(u8, u8, f64); SPARSE_F_CAP],
}

impl SparseF {
    /// F's entries outside the velocity-attitude block; None if they do not
    /// fit (never, for [`model::dynamics`]'s pattern: the caller then steps
    /// the covariance instead).
    fn without_tilt_block(f: &model::StateMat) -> Option<Self> {
        let mut out = Self {
            n: 0,
            e: [(0, 0, 0.0); SPARSE_F_CAP],
        };
        for j in 0..N {
            for i in 0..N {
                let tilt = (VEL..VEL + 3).contains(&i) && (ATT..ATT + 3).contains(&j);
                if f[(i, j)] != 0.0 && !tilt {
                    out.push(i, j, f[(i, j)])?;
                }
            }
        }
        Some(out)
    }

    fn push(&mut self, i: usize, j: usize, a: f64) -> Option<()> {
        *self.e.get_mut(self.n)? = (i as u8, j as u8, a);
        self.n += 1;
        Some(())
    }

    /// F Δt over `dt_s`, its velocity-attitude block ±[Σ C Δv ×] from the
    /// interval's `dv_n_m_s` (sign − backward, as [`dynamics_in`]).
    fn over(&self, dt_s: f64, dv_n_m_s: &Vector3<f64>, direction: Direction) -> Option<Self> {
        let mut out = *self;
        for e in &mut out.e[..out.n] {
            e.2 *= dt_s;
        }
        let sign = match direction {
            Direction::Forward => 1.0,
            Direction::Backward => -1.0,
        };
        let fx = sign * dv_n_m_s.cross_matrix();
        for j in 0..3 {
            for i in 0..3 {
                if fx[(i, j)] != 0.0 {
                    out.push(VEL + i, ATT + j, fx[(i, j)])?;
                }
            }
        }
        Some(out)
    }

    /// H Φ = H (I + F Δt) for measurement rows H at t.
    fn rows<const M: usize>(&self, h: &SMatrix<f64, M, N>) -> SMatrix<f64, M, N> {
        let mut out = *h;
        for &(i, j, a) in &self.e[..self.n] {
            let (i, j) = (i as usize, j as usize);
            for m in 0..M {
                out[(m, j)] += h[(m, i)] * a;
            }
        }
        out
    }

    /// The rows `h` at t as they act on the error at the last step: H Φ
    /// with `phi`, H itself when P is at the state time.
    fn rows_at_step<const M: usize>(
        phi: Option<&Self>,
        h: SMatrix<f64, M, N>,
    ) -> SMatrix<f64, M, N> {
        phi.map_or(h, |phi| phi.rows(&h))
    }

    /// Φ δx: an error estimated at t_k, carried to t.
    fn carry(&self, dx: &StateVec) -> StateVec {
        let mut out = *dx;
        for &(i, j, a) in &self.e[..self.n] {
            out[i as usize] += a * dx[j as usize];
        }
        out
    }
}

/// Sequential scalar updates of S states, gated; returns the innovation and,
/// when accepted, the estimated error vector.
fn update_with<const M: usize, const S: usize>(
    p: &mut UdCovariance<S>,
    h: &SMatrix<f64, M, S>,
    r_diag: &SVector<f64, M>,
    y: &SVector<f64, M>,
    gate: Gate,
) -> Result<(Innovation<M>, Option<SVector<f64, S>>), super::UdError> {
    // Gate on the full innovation covariance H P Hᵀ + R; its diagonal is
    // each row's own innovation variance.
    let s_full = p.projected_covariance(h) + SMatrix::<f64, M, M>::from_diagonal(r_diag);
    let s_diag = s_full.diagonal();
    let nis = s_full
        .cholesky()
        .map(|c| y.dot(&c.solve(y)))
        .unwrap_or(f64::INFINITY);
    let accepted = match gate {
        Gate::None => true,
        Gate::Chi2(g) => nis <= g,
        Gate::Decided(a) => a,
    };
    let dx = if accepted {
        let mut dx = SVector::<f64, S>::zeros();
        p.update_vector(&mut dx, h, r_diag, y)?;
        Some(dx)
    } else {
        None
    };
    let inn = Innovation {
        y: *y,
        s_diag,
        nis,
        accepted,
    };
    Ok((inn, dx))
}

impl Ekf {
    pub fn new(
        state: NavState,
        variances: &StateVec,
        direction: Direction,
        cfg: FilterConfig,
    ) -> Option<Self> {
        let p = match cfg.odometer {
            OdometerMode::Velocity => Covariance::Velocity(UdCovariance::from_diagonal(variances)?),
            OdometerMode::Position => {
                // The odometric point starts at the SINS position: δr_odo = δr,
                // fully correlated (plus 1 mm² to keep P positive definite).
                let mut p = SMatrix::<f64, N_DR, N_DR>::zeros();
                for i in 0..N {
                    p[(i, i)] = variances[i];
                }
                for i in 0..3 {
                    let v = variances[POS + i];
                    p[(ODO_POS + i, ODO_POS + i)] = v + 1e-6;
                    p[(POS + i, ODO_POS + i)] = v;
                    p[(ODO_POS + i, POS + i)] = v;
                }
                Covariance::Position(UdCovariance::from_covariance(&p)?)
            }
        };
        Some(Self {
            state,
            direction,
            p,
            cfg,
            prev: None,
            earth: EarthCache::default(),
            gyro_bias_rad_s: Vector3::zeros(),
            gyro_gm_rad_s: Vector3::zeros(),
            accel_bias_m_s2: Vector3::zeros(),
            accel_gm_m_s2: Vector3::zeros(),
            accel_x_row: Vector3::zeros(),
            odo_scale: 0.0,
            odo_mis_rad: (0.0, 0.0),
            cov_dt_s: 0.0,
            cov_dv_n: Vector3::zeros(),
            step_f: None,
            odo_disp_b_m: Vector3::zeros(),
            odo_dt_s: 0.0,
            along: AlongWindow::default(),
            odo_last_axis_n: state.att * Vector3::x(),
            distance_m: 0.0,
            odo_point: state.pos,
            odo_axis_n: Vector3::zeros(),
            gap: None,
            relevel: None,
            relevel_pending_window: false,
            odo_speed_m_s: 0.0,
            after_zupt: false,
            last_v_b: (
                state.att,
                state.vel_enu_m_s,
                state.att.inverse() * state.vel_enu_m_s,
            ),
            gm_decay: (f64::NAN, 1.0, 1.0),
        })
        .map(|mut ekf| {
            ekf.step_f = ekf.sparse_step_f(&ekf.linearization(&Vector3::zeros()));
            ekf
        })
    }

    /// [`Self::step_f`] at `lin` (None with the 30 states).
    fn sparse_step_f(&self, lin: &Linearization) -> Option<SparseF> {
        let f = dynamics_in::<N>(lin, &self.cfg.class, self.direction);
        match self.p {
            Covariance::Velocity(_) => SparseF::without_tilt_block(&f),
            Covariance::Position(_) => None,
        }
    }

    pub fn config(&self) -> &FilterConfig {
        &self.cfg
    }

    /// The odometer axis a(μ̂) = (1, μ̂_z, −μ̂_y) in the body.
    fn odo_axis_b(&self) -> Vector3<f64> {
        Vector3::new(1.0, self.odo_mis_rad.1, -self.odo_mis_rad.0)
    }

    /// Variance of the heading error φ_U, rad².
    fn heading_variance(&self) -> f64 {
        on_cov!(&self.p, p => p.variance(ATT + 2))
    }

    fn position_mode(&self) -> bool {
        matches!(self.p, Covariance::Position(_))
    }

    /// The IMU sample with the current bias and x-accelerometer row
    /// estimates removed (f_x − ê_x · f: the model's x row inverted to first
    /// order, model.rs).
    fn compensate(&self, s: &ImuIncrement) -> ImuIncrement {
        let mut dv_m_s = s.dv_m_s - (self.accel_bias_m_s2 + self.accel_gm_m_s2) * s.dt_s;
        dv_m_s.x -= self.accel_x_row.dot(&dv_m_s);
        ImuIncrement {
            dtheta_rad: s.dtheta_rad - (self.gyro_bias_rad_s + self.gyro_gm_rad_s) * s.dt_s,
            dv_m_s,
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
        let (att_l, vel_l, v_b_l) = self.last_v_b;
        let v0_b = if att_l == self.state.att && vel_l == self.state.vel_enu_m_s {
            v_b_l
        } else {
            self.state.att.inverse() * self.state.vel_enu_m_s
        };
        let att0 = self.state.att;
        self.state = match self.direction {
            Direction::Forward => self.earth.forward(&self.state, p.as_ref(), &c),
            Direction::Backward => self.earth.backward(&self.state, p.as_ref(), &c),
        };
        let v1_b = self.state.att.inverse() * self.state.vel_enu_m_s;
        self.last_v_b = (self.state.att, self.state.vel_enu_m_s, v1_b);
        if self.position_mode() {
            let a = self.odo_axis_b();
            self.odo_axis_n += 0.5 * (att0 * a + self.state.att * a) * c.dt_s;
        }
        self.odo_disp_b_m += 0.5 * (v0_b + v1_b) * c.dt_s;
        self.odo_dt_s += c.dt_s;
        self.cov_dt_s += c.dt_s;
        let dv_n = self.state.att * c.dv_m_s;
        self.cov_dv_n += dv_n;
        // Expected value of a Gauss–Markov bias decays with its correlation time.
        // (the factors computed once per sample interval: it hardly changes)
        if self.gm_decay.0 != c.dt_s {
            self.gm_decay = (
                c.dt_s,
                (-c.dt_s / self.cfg.class.gyro_gm_tau_s).exp(),
                (-c.dt_s / self.cfg.class.accel_gm_tau_s).exp(),
            );
        }
        self.gyro_gm_rad_s *= self.gm_decay.1;
        self.accel_gm_m_s2 *= self.gm_decay.2;
        self.prev = Some(*cur);
        if let Some((gap_s, _)) = self.gap.take()
            && gap_s >= RELEVEL_MIN_GAP_S
        {
            self.relevel = Some((Vector3::zeros(), 0.0));
        }
        if let Some((sum, t)) = &mut self.relevel {
            *sum += dv_n;
            *t += c.dt_s;
        }
        if self.cov_dt_s >= self.cfg.cov_period_s - 1e-9 {
            self.covariance_step()?;
        }
        if let Some((sum, t)) = self.relevel
            && t >= RELEVEL_WINDOW_S
        {
            self.relevel = None;
            self.relevel_with(&(sum / t))?;
        }
        Ok(())
    }

    /// Re-levelling after a long IMU gap (Groves §5.6.2, levelling, applied
    /// to the held attitude): the mean specific force since the gap, resolved
    /// with the estimated attitude, should point up; the nav-frame rotation
    /// that makes it so corrects the tilt the tool took in the gap (roll
    /// chiefly), leaving the heading. The velocity, integrated meanwhile with
    /// that tilt, is set from the odometer along the new body axis. The tilt
    /// restarts from its own uncertainty; the velocity's follows the attitude
    /// error (see [`relevel_covariance`]); the heading keeps the gap's.
    fn relevel_with(&mut self, mean_f_n_m_s2: &Vector3<f64>) -> anyhow::Result<()> {
        let Some(r) = UnitQuaternion::rotation_between(mean_f_n_m_s2, &Vector3::z()) else {
            return Ok(());
        };
        self.state.att = r * self.state.att;
        // The interval's Σ C Δv so far was resolved with the old attitude.
        self.cov_dv_n = r * self.cov_dv_n;
        let speed = self.odo_speed_m_s;
        let axis_n = self.state.att * Vector3::x();
        self.state.vel_enu_m_s = speed * axis_n;
        let t = self.state.t_ns;
        let v = self.state.vel_enu_m_s;
        let done = on_cov!(&mut self.p, p => relevel_covariance(p, &v, &axis_n));
        if done.is_none() {
            // Not positive definite (a degenerate covariance from damaged
            // input): tilt and velocity restart uncorrelated instead.
            let tilt = RELEVEL_TILT_SIGMA_RAD.powi(2);
            let v2 = (0.05 + 0.05 * speed + 0.5 * v.norm()).powi(2);
            let (idx, var) = (
                [ATT, ATT + 1, VEL, VEL + 1, VEL + 2],
                [tilt, tilt, v2, v2, v2],
            );
            on_cov!(&mut self.p, p => p.set_variances(&idx, &var)).map_err(|e| {
                anyhow::anyhow!("covariance at the re-levelling after a gap, t={t} ns: {e:?}")
            })?;
        }
        // The odometer window now open began before the re-levelling: its
        // INS displacement mixes both attitudes, so it is used without update.
        self.relevel_pending_window = true;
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
        self.along = AlongWindow::default();
        let steps = gap_s.ceil().max(1.0) as u64;
        let h = gap_s / steps as f64;
        let v = self.state.vel_enu_m_s;
        let v_b = self.state.att.inverse() * v;
        let start = self.state.pos;
        let axis_n = self.state.att * self.odo_axis_b();
        for k in 1..=steps {
            self.state.pos = crate::earth::geodetic_at_enu(&start, &(sign * v * h * k as f64));
            self.odo_disp_b_m += v_b * h;
            self.odo_axis_n += axis_n * h;
            self.odo_dt_s += h;
            // No specific force resolved through the (held, uncertain)
            // attitude: the wheels, not the accelerometers, carry the motion
            // in a gap, so tilt errors do not grow velocity errors here.
            self.cov_dt_s = h;
            self.cov_dv_n = Vector3::zeros();
            self.covariance_step()?;
            let mut q = StateVec::zeros();
            for i in 0..3 {
                q[VEL + i] = GAP_VELOCITY_RW_M_S_SQRT_S.powi(2) * h;
            }
            self.add_noise(&q, 0.0)?;
            self.gyro_gm_rad_s *= (-h / self.cfg.class.gyro_gm_tau_s).exp();
            self.accel_gm_m_s2 *= (-h / self.cfg.class.accel_gm_tau_s).exp();
        }
        // The tool may have turned in a bend, and rolled, while the gyros were
        // silent: the held attitude is uncertain by up to the turn a pipe
        // allows over the gap's path (0.01 rad/m, a 5 D induction bend is
        // 0.14 rad/m but short), at most 0.5 rad. The turn grows with the
        // whole gap's path (a bend or a steady roll is not a random walk), so
        // each call adds the variance between the path before and after it.
        // A turn θ over the path s leaves the end off the held line by up to
        // θ s / 2 (an arc's sagitta-like offset, κ s²/2): added to the
        // position, and to the odometric point (odometer as position), which
        // rides the held attitude too.
        let (before_s, before_m) = self.gap.unwrap_or((0.0, 0.0));
        let after_m = before_m + v.norm() * gap_s;
        self.gap = Some((before_s + gap_s, after_m));
        let turn = |path_m: f64| (GAP_TURN_RAD_PER_M * path_m).min(0.5);
        let offset = |path_m: f64| turn(path_m) * path_m / 2.0;
        let added = turn(after_m).powi(2) - turn(before_m).powi(2);
        let added_pos = offset(after_m).powi(2) - offset(before_m).powi(2);
        let mut q = StateVec::zeros();
        for i in 0..3 {
            q[ATT + i] = added;
            q[POS + i] = added_pos;
        }
        self.add_noise(&q, added_pos)?;
        self.state.t_ns = t_ns;
        self.prev = None;
        Ok(())
    }

    /// P += diag(q) on the first N states and q_dr_m2 on each δr_odo axis
    /// (position mode only): the gap's random walks.
    fn add_noise(&mut self, q: &StateVec, q_dr_m2: f64) -> anyhow::Result<()> {
        let r = match &mut self.p {
            Covariance::Velocity(p) => p.time_update(&model::StateMat::identity(), q),
            Covariance::Position(p) => {
                let mut q_dr = SVector::<f64, N_DR>::zeros();
                q_dr.fixed_rows_mut::<N>(0).copy_from(q);
                for i in 0..3 {
                    q_dr[ODO_POS + i] = q_dr_m2;
                }
                p.time_update(&SMatrix::identity(), &q_dr)
            }
        };
        r.map_err(|e| {
            anyhow::anyhow!(
                "covariance across the gap at t={} ns: {e:?}",
                self.state.t_ns
            )
        })
    }

    /// F's linearization at the state, with the specific force `f_n_m_s2`
    /// (ENU) of the interval: its navigation-frame mean Σ C Δv / Δt. The
    /// body-frame sum turned by the end attitude was off by half the
    /// interval's rotation: in a bend (0.06 rad at 0.4 rad/s over 0.3 s),
    /// and as the tool rolls (gravity tilted by ½ p Δt, a spurious horizontal
    /// force of ~0.01 m/s² at a turn per 2 km), which gave the along-track
    /// odometer rows heading information the data do not hold (BENCHMARKS.md,
    /// session 13: `s1000_n15` lost every marker, its heading σ 1440" ->
    /// 607" over 1000 m without one while 4.3σ off).
    fn linearization(&self, f_n_m_s2: &Vector3<f64>) -> Linearization {
        Linearization {
            f_n_m_s2: *f_n_m_s2,
            ..Linearization::at(&self.state, &Vector3::zeros())
        }
    }

    /// Thornton time update over the accumulated interval.
    fn covariance_step(&mut self) -> anyhow::Result<()> {
        let dt = self.cov_dt_s;
        if dt <= 0.0 {
            return Ok(());
        }
        let lin = self.linearization(&(self.cov_dv_n / dt));
        let (class, dir) = (&self.cfg.class, self.direction);
        let r = match &mut self.p {
            Covariance::Velocity(p) => {
                let f = dynamics_in::<N>(&lin, class, dir);
                self.step_f = SparseF::without_tilt_block(&f);
                time_step(p, &f, class, dt)
            }
            Covariance::Position(p) => {
                time_step(p, &dynamics_in::<N_DR>(&lin, class, dir), class, dt)
            }
        };
        r.map_err(|e| {
            anyhow::anyhow!("covariance time update at t={} ns: {e:?}", self.state.t_ns)
        })?;
        self.cov_dt_s = 0.0;
        self.cov_dv_n = Vector3::zeros();
        Ok(())
    }

    /// Applies an estimated error vector to the navigation state and the
    /// compensation (closed loop); the caller's estimate is then zero.
    fn feedback<const S: usize>(&mut self, dx: &SVector<f64, S>) {
        let s = &mut self.state;
        s.pos = corrected(&s.pos, &dx.fixed_rows::<3>(POS).into());
        if S >= N_DR {
            // The odometric point is corrected like the SINS (closed loop).
            self.odo_point = corrected(&self.odo_point, &dx.fixed_rows::<3>(ODO_POS).into());
        }
        let dv_n = -Vector3::from(dx.fixed_rows::<3>(VEL));
        // The open along-track window integrated the velocity before this
        // correction; as if corrected from its start (the error roughly
        // constant over ~1 s), so its row sees the error that remains.
        if self.along.t_s > 0.0 {
            self.along.y_m += (s.att.inverse() * dv_n).x * self.along.t_s;
        }
        s.vel_enu_m_s += dv_n;
        // C_true = (I + [φ×]) C_est: a nav-frame rotation by +φ.
        let phi: Vector3<f64> = dx.fixed_rows::<3>(ATT).into();
        let turn = UnitQuaternion::from_scaled_axis(phi);
        s.att = turn * s.att;
        // The interval's Σ C Δv so far, resolved with the corrected attitude.
        self.cov_dv_n = turn * self.cov_dv_n;
        self.gyro_bias_rad_s += Vector3::from(dx.fixed_rows::<3>(BG_CONST));
        self.gyro_gm_rad_s += Vector3::from(dx.fixed_rows::<3>(BG_GM));
        self.accel_bias_m_s2 += Vector3::from(dx.fixed_rows::<3>(BA_CONST));
        self.accel_gm_m_s2 += Vector3::from(dx.fixed_rows::<3>(BA_GM));
        self.accel_x_row += Vector3::from(dx.fixed_rows::<3>(BA_X));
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
        match &mut self.p {
            Covariance::Velocity(p) => {
                let r = update_with(p, h, r_diag, y, gate);
                self.finish_update(r)
            }
            Covariance::Position(p) => {
                let r = update_with(p, &model::widen::<M, N_DR>(h), r_diag, y, gate);
                self.finish_update(r)
            }
        }
    }

    /// Feeds an accepted update's estimate back (see [`Self::update`]).
    fn finish_update<const M: usize, const S: usize>(
        &mut self,
        r: Result<(Innovation<M>, Option<SVector<f64, S>>), super::UdError>,
    ) -> anyhow::Result<Innovation<M>> {
        let (inn, dx) = r.map_err(|e| {
            anyhow::anyhow!("measurement update at t={} ns: {e:?}", self.state.t_ns)
        })?;
        if let Some(dx) = dx {
            self.feedback(&dx);
        }
        Ok(inn)
    }

    /// Odometer as velocity (zIV) with the non-holonomic constraint, over the
    /// window since the previous odometer update: `ds_m` is the path length
    /// the odometer measured in it (direction-independent, ≥ 0), with noise
    /// `noise`. The non-holonomic rows act on every window; the along-track
    /// row on the mean over the along-track window that closes with this one
    /// ([`FilterConfig::odo_along_window_s`]), each window checked against
    /// the INS ([`ODO_INS_GATE_SIGMA`]) on its own.
    pub fn update_odometer(
        &mut self,
        ds_m: f64,
        noise: OdometerNoise,
    ) -> anyhow::Result<Option<OdometerUpdate>> {
        let t = self.odo_dt_s;
        if t <= 0.0 {
            return Ok(None);
        }
        let sign = match self.direction {
            Direction::Forward => 1.0,
            Direction::Backward => -1.0,
        };
        self.after_zupt = false;
        self.distance_m += sign * ds_m;
        let speed = ds_m / (1.0 + self.odo_scale) / t;
        self.odo_speed_m_s = speed;
        if self.carried_without_update(ds_m / (1.0 + self.odo_scale), speed, sign) {
            return Ok(None);
        }
        let (mu_y, mu_z) = self.odo_mis_rad;
        // Mean body velocity of the INS over the window (the same in both directions).
        let v_ins_b = self.odo_disp_b_m / t;
        let v_odo_b = speed * Vector3::new(1.0, mu_z, -mu_y);
        let y = v_ins_b - v_odo_b;
        let c = self.state.dcm();
        let h_now = model::odometer_velocity_h(&c, &self.state.vel_enu_m_s, speed);
        // H at the state time t, P at the last covariance step t_k, up to one
        // covariance period earlier: the rows act on the error at t_k through
        // Φ(t, t_k), z = H Φ δx_k (the estimate is carried to t by Φ, see
        // [`Self::update_carried`]). With H alone, δv = v × φ would belong to
        // the velocity at t_k, and wherever the velocity turned or grew since
        // (bends, stall exits) a heading error seemed to move the body
        // velocity, so these rows "measured" it (BENCHMARKS.md, session 13:
        // after the 60 s IMU gap of tests/reliability.rs the heading error
        // peaked at 3.0σ, 1.3σ with Φ). The noise of [t_k, t] left out of
        // H P Hᵀ is under 1e-4 of R (white accelerometer noise over 0.3 s
        // against the non-holonomic σ).
        let phi = self.pending_transition()?;
        let h = SparseF::rows_at_step(phi.as_ref(), h_now);
        let var_psi = self.heading_variance();
        let (r_along, r_across) = heading_linearization_variance(speed, var_psi);
        // The wheels' noise over this odometer window alone, (m/s)².
        let wheels_var = (noise.window_m() / t).powi(2);
        let r = SVector::<f64, 3>::new(
            wheels_var + r_along,
            self.cfg.nhc_sigma_m_s.powi(2) + r_across,
            self.cfg.nhc_sigma_m_s.powi(2),
        );
        self.odo_disp_b_m = Vector3::zeros();
        self.odo_dt_s = 0.0;
        let axis_n = c.column(0).into_owned();
        let start_axis_n = std::mem::replace(&mut self.odo_last_axis_n, axis_n);
        if let Some((s_along, _)) =
            self.ins_disagreement(y.x, ODO_INS_MIN_DISAGREEMENT_M_S, r[0], || h)
        {
            // The chainage follows the INS's path over the window instead.
            self.distance_m += sign * (v_ins_b.x.abs() * t - ds_m);
            self.along = AlongWindow::default();
            let inn = self.nhc_only(&h, &r, &y, (s_along, true), phi.as_ref())?;
            return Ok(Some(OdometerUpdate {
                inn,
                along: AlongRow::Disagreed,
            }));
        }
        let w = &mut self.along;
        let opened = *w.start_axis_n.get_or_insert(start_axis_n);
        w.y_m += y.x * t;
        w.t_s += t;
        w.ds_m += speed * t;
        w.path_var_m2 += noise.path_m.powi(2);
        w.slip_m += noise.slip_m;
        let turned = opened.dot(&axis_n).clamp(-1.0, 1.0).acos();
        let open = w.t_s < self.cfg.odo_along_window_s - 1e-6 && turned < ALONG_MAX_TURN_RAD;
        // Where the INS's along-track speed, or the second-order term of its
        // heading, is less certain than the wheels measure it over this
        // window alone (after a gap, a re-levelling, at a departure), a
        // second's delay lets it drift, and the feedback meanwhile turns the
        // body axis the window integrated along: the row acts now.
        if open && self.along_prior_variance(&h) + r_along < wheels_var {
            let inn = self.nhc_only(&h, &r, &y, (r[0], false), phi.as_ref())?;
            return Ok(Some(OdometerUpdate {
                inn,
                along: AlongRow::Pending,
            }));
        }
        // The window's mean: its rounding once (the ends' difference), the
        // accumulating noise of each odometer window in it.
        let w = std::mem::take(&mut self.along);
        let mean_speed = w.ds_m / w.t_s;
        let row0: RowSVector<f64, N> = put_row(
            &model::odometer_velocity_h(&c, &self.state.vel_enu_m_s, mean_speed),
            0,
        );
        let mut h = h;
        h.set_row(0, &SparseF::rows_at_step(phi.as_ref(), row0));
        let mut r = r;
        r[0] = (noise.quantization_m.powi(2) + w.path_var_m2 + w.slip_m.powi(2)) / w.t_s.powi(2)
            + heading_linearization_variance(mean_speed, var_psi).0;
        let mut y = y;
        y[0] = w.y_m / w.t_s;
        let inn = self.update_carried(&h, &r, &y, phi.as_ref())?;
        Ok(Some(OdometerUpdate {
            inn,
            along: AlongRow::Applied,
        }))
    }

    /// H P Hᵀ of the along-track row (row 0) of the zIV rows `h`.
    fn along_prior_variance(&self, h: &SMatrix<f64, 3, N>) -> f64 {
        let row = put_row(h, 0);
        match &self.p {
            Covariance::Velocity(p) => p.innovation_variance(&row, 0.0),
            Covariance::Position(p) => p.innovation_variance(&model::widen(&row), 0.0),
        }
    }

    /// Φ(t, t_k) − I from the last covariance step t_k to the state time t
    /// (F at t_k, its [f×] the interval's; [`SparseF`]) for the 27-state
    /// covariance; None when P is at the state time. The 30-state covariance
    /// (odometer as position, whose zIII update steps anyway) is stepped to
    /// the state time instead.
    fn pending_transition(&mut self) -> anyhow::Result<Option<SparseF>> {
        let dt_s = self.cov_dt_s;
        if dt_s <= 0.0 {
            return Ok(None);
        }
        let phi = self
            .step_f
            .and_then(|f| f.over(dt_s, &self.cov_dv_n, self.direction));
        if phi.is_none() {
            self.covariance_step()?;
        }
        Ok(phi)
    }

    /// An ungated update whose rows `h` (= H Φ) act on the error at the last
    /// covariance step; the estimate δx_k is fed back at the state time as
    /// Φ δx_k (the error dynamics are linear over the step). Without `phi`,
    /// [`Self::update`].
    fn update_carried<const M: usize>(
        &mut self,
        h: &SMatrix<f64, M, N>,
        r_diag: &SVector<f64, M>,
        y: &SVector<f64, M>,
        phi: Option<&SparseF>,
    ) -> anyhow::Result<Innovation<M>> {
        match (phi, &mut self.p) {
            (Some(phi), Covariance::Velocity(p)) => {
                let r = update_with(p, h, r_diag, y, Gate::None)
                    .map(|(inn, dx)| (inn, dx.map(|dx| phi.carry(&dx))));
                self.finish_update(r)
            }
            _ => self.update(h, r_diag, y, Gate::None),
        }
    }

    /// Whether the along-track innovation `y_m_s` of the odometer rows `h`
    /// (row 0 along the axis, with noise variance `r0`) is the wheels
    /// disagreeing with the INS rather than noise (see
    /// [`ODO_INS_GATE_SIGMA`]): at least `min_m_s` and 5σ of its innovation
    /// variance H P Hᵀ + r0, which it then returns. The rows and the variance
    /// are formed only past `min_m_s` (most windows stop there).
    fn ins_disagreement(
        &self,
        y_m_s: f64,
        min_m_s: f64,
        r0: f64,
        h: impl FnOnce() -> SMatrix<f64, 3, N>,
    ) -> Option<(f64, SMatrix<f64, 3, N>)> {
        if !self.cfg.odometer_ins_gate || y_m_s.abs() <= min_m_s {
            return None;
        }
        let h = h();
        let s = self.along_prior_variance(&h) + r0;
        (y_m_s * y_m_s > ODO_INS_GATE_SIGMA.powi(2) * s).then_some((s, h))
    }

    /// The odometer-velocity update without its along-track row: the
    /// non-holonomic rows 1 and 2 of (`h`, `r`, `y`) alone. The innovation
    /// returned has all three rows, the along-track one with `s_along` as
    /// its variance. With `disagreed` the wheels disagree with the INS (see
    /// [`ODO_INS_GATE_SIGMA`]): `s_along` is the row's S, its NIS counts and
    /// `accepted` is false; otherwise the along-track window is still open
    /// ([`AlongRow::Pending`]): `s_along` is the row's noise variance, and
    /// `accepted` true.
    fn nhc_only(
        &mut self,
        h: &SMatrix<f64, 3, N>,
        r: &SVector<f64, 3>,
        y: &SVector<f64, 3>,
        (s_along, disagreed): (f64, bool),
        phi: Option<&SparseF>,
    ) -> anyhow::Result<Innovation<3>> {
        let h2: SMatrix<f64, 2, N> = h.fixed_rows::<2>(1).into_owned();
        let r2 = SVector::<f64, 2>::new(r[1], r[2]);
        let y2 = SVector::<f64, 2>::new(y[1], y[2]);
        let inn = self.update_carried(&h2, &r2, &y2, phi)?;
        Ok(Innovation {
            y: *y,
            s_diag: SVector::<f64, 3>::new(s_along, inn.s_diag[0], inn.s_diag[1]),
            nis: if disagreed {
                y.x * y.x / s_along + inn.nis
            } else {
                inn.nis
            },
            accepted: !disagreed,
        })
    }

    /// Odometer as position (zIII, mission brief), closing the window since
    /// the previous odometer update at the odometer sample time `t_ns`: the
    /// odometric point advances by C_b^n a(μ̂) `ds_m` / (1 + k̂) (the window's
    /// mean axis, ± by the direction of time), then z = r_sins − r_odo (ENU
    /// m, the SINS taken back to `t_ns` with its velocity). The path's
    /// accumulating noise (`noise.path_m`, `noise.slip_m`) and the
    /// non-holonomic noise over the window enter δr_odo as random walks,
    /// along and across the axis; the quantization does not accumulate in a
    /// position, and zIII's own noise ([`ODOMETER_POSITION_SIGMA_M`]) holds
    /// it 20 times over. With `position_nhc` the non-holonomic rows of zIV
    /// are applied in the same update.
    pub fn update_odometer_position(
        &mut self,
        t_ns: u64,
        ds_m: f64,
        noise: OdometerNoise,
    ) -> anyhow::Result<Option<OdometerPositionNis>> {
        let t = self.odo_dt_s;
        if t <= 0.0 || !self.position_mode() {
            return Ok(None);
        }
        // The window's random walks and the update act on P at the state time
        // (a P up to one covariance period old lost the 60 s IMU-gap run).
        self.covariance_step()?;
        let sign = match self.direction {
            Direction::Forward => 1.0,
            Direction::Backward => -1.0,
        };
        self.after_zupt = false;
        self.distance_m += sign * ds_m;
        let ds_c = ds_m / (1.0 + self.odo_scale);
        let axis_n = self.odo_axis_n / t;
        self.odo_point = crate::earth::geodetic_at_enu(&self.odo_point, &(sign * ds_c * axis_n));
        self.odo_speed_m_s = ds_c / t;
        if self.carried_without_update(ds_c, ds_c / t, sign) {
            return Ok(None);
        }
        let c = self.state.dcm();
        // Random walks of δr_odo over the window (G = [u, C e_y, C e_z]).
        let u = if axis_n.norm() > 0.0 {
            axis_n.normalize()
        } else {
            c.column(0).into_owned()
        };
        let mut g = SMatrix::<f64, N_DR, 3>::zeros();
        g.fixed_view_mut::<3, 1>(ODO_POS, 0).copy_from(&u);
        g.fixed_view_mut::<3, 1>(ODO_POS, 1).copy_from(&c.column(1));
        g.fixed_view_mut::<3, 1>(ODO_POS, 2).copy_from(&c.column(2));
        let lateral_m = self.cfg.nhc_sigma_m_s * t;
        // The window's path along a heading off by ψ: the same second-order
        // terms as the velocity rows' (heading_linearization_variance), in m.
        let var_psi = self.heading_variance();
        let (q_along, q_across) = heading_linearization_variance(ds_c, var_psi);
        let q = Vector3::new(
            noise.path_m.powi(2) + noise.slip_m.powi(2) + q_along,
            lateral_m.powi(2) + q_across,
            lateral_m.powi(2),
        );
        if let Covariance::Position(p) = &mut self.p {
            p.time_update_g(&SMatrix::identity(), &g, &q).map_err(|e| {
                anyhow::anyhow!("odometric point noise at t={} ns: {e:?}", self.state.t_ns)
            })?;
        }
        let lag_s = (t_ns as f64 - self.state.t_ns as f64) * 1e-9;
        let y3 = crate::earth::enu_from(&self.odo_point, &self.state.pos)
            + self.state.vel_enu_m_s * lag_s;
        let r3 = ODOMETER_POSITION_SIGMA_M.powi(2);
        let h3 = model::odometer_position_h();
        let v_ins_b = self.odo_disp_b_m / t;
        let speed = ds_c / t;
        let (mu_y, mu_z) = self.odo_mis_rad;
        self.odo_disp_b_m = Vector3::zeros();
        self.odo_dt_s = 0.0;
        self.odo_axis_n = Vector3::zeros();
        let nis = |y: f64, s: f64| y * y / s;
        let (_, r_across) = heading_linearization_variance(speed, var_psi);
        let Covariance::Position(p) = &mut self.p else {
            return Ok(None);
        };
        if self.cfg.position_nhc {
            let y2 = v_ins_b - speed * Vector3::new(1.0, mu_z, -mu_y);
            let hv: SMatrix<f64, 3, N_DR> = model::widen(&model::odometer_velocity_h(
                &c,
                &self.state.vel_enu_m_s,
                speed,
            ));
            let mut h = SMatrix::<f64, 5, N_DR>::zeros();
            h.fixed_view_mut::<3, N_DR>(0, 0).copy_from(&h3);
            h.fixed_view_mut::<2, N_DR>(3, 0)
                .copy_from(&hv.fixed_view::<2, N_DR>(1, 0));
            let nhc = self.cfg.nhc_sigma_m_s.powi(2);
            let r = SVector::<f64, 5>::from([r3, r3, r3, nhc + r_across, nhc]);
            let y = SVector::<f64, 5>::from([y3.x, y3.y, y3.z, y2.y, y2.z]);
            let res = update_with(p, &h, &r, &y, Gate::None);
            let inn = self.finish_update(res)?;
            let n: [f64; 5] = std::array::from_fn(|i| nis(inn.y[i], inn.s_diag[i]));
            Ok(Some(OdometerPositionNis {
                position: n[0] + n[1] + n[2],
                non_holonomic: Some(n[3] + n[4]),
            }))
        } else {
            let r = SVector::<f64, 3>::repeat(r3);
            let res = update_with(p, &h3, &r, &y3, Gate::None);
            let inn = self.finish_update(res)?;
            Ok(Some(OdometerPositionNis {
                position: (0..3).map(|i| nis(inn.y[i], inn.s_diag[i])).sum(),
                non_holonomic: None,
            }))
        }
    }

    /// In an IMU gap or a re-levelling, the odometer window `ds_c_m`
    /// (scale-corrected) at `speed_m_s` is used without a measurement update,
    /// and true is returned. In a gap the held attitude is a guess: an
    /// update would "estimate" it from the held velocity. The wheels carry
    /// the motion instead, along the held body axis (the tool moves along its
    /// axis): the position moves by the path the wheels measured beyond the
    /// one bridged with the held velocity in this window, and the velocity
    /// takes their speed; the gap's covariance growth covers the rest. In a
    /// re-levelling the attitude is about to be corrected.
    fn carried_without_update(&mut self, ds_c_m: f64, speed_m_s: f64, sign: f64) -> bool {
        if self.in_gap() {
            let axis_n = self.state.att * Vector3::x();
            let extra_m = ds_c_m - self.odo_disp_b_m.x;
            self.state.pos =
                crate::earth::geodetic_at_enu(&self.state.pos, &(sign * extra_m * axis_n));
            self.state.vel_enu_m_s = speed_m_s * axis_n;
        }
        if self.in_gap() || self.relevel.is_some() || self.relevel_pending_window {
            self.relevel_pending_window = false;
            self.along = AlongWindow::default();
            self.odo_last_axis_n = self.state.att * Vector3::x();
            self.odo_disp_b_m = Vector3::zeros();
            self.odo_dt_s = 0.0;
            self.odo_axis_n = Vector3::zeros();
            return true;
        }
        false
    }

    /// Inside an IMU gap (bridged, no sample since).
    pub fn in_gap(&self) -> bool {
        self.gap.is_some()
    }

    /// Zero velocity while the tool stands still.
    /// None while a re-levelling gathers its specific force (the tilt may
    /// still be off by tens of degrees, which would make the heading look
    /// observable through the misresolved gravity).
    pub fn update_zero_velocity(&mut self) -> anyhow::Result<Option<Innovation<3>>> {
        let y = self.state.vel_enu_m_s;
        // In the body frame (the rows of zIV at zero odometer speed): along
        // the axis the wheels' unseen creep, across it the pipe holds the tool.
        let r = SVector::<f64, 3>::new(
            self.cfg
                .zupt_along_sigma_m_s
                .max(self.cfg.zupt_sigma_m_s)
                .powi(2),
            self.cfg.zupt_sigma_m_s.powi(2),
            self.cfg.zupt_sigma_m_s.powi(2),
        );
        let ins_path_m = self.odo_disp_b_m.x.abs();
        self.along = AlongWindow::default();
        self.odo_last_axis_n = self.state.att * Vector3::x();
        self.odo_speed_m_s = 0.0;
        self.odo_disp_b_m = Vector3::zeros();
        self.odo_dt_s = 0.0;
        self.odo_axis_n = Vector3::zeros();
        if self.relevel.is_some() {
            return Ok(None);
        }
        // The wheels read still while the INS moves (a stuck wheel, see
        // [`ODO_INS_GATE_SIGMA`]): the body's along-axis speed against zero,
        // and only the non-holonomic rows applied, at the INS's speed.
        let floor_m_s = if std::mem::replace(&mut self.after_zupt, true) {
            ZUPT_INS_MIN_DISAGREEMENT_M_S
        } else {
            ODO_INS_MIN_DISAGREEMENT_M_S
        };
        let c = self.state.dcm();
        let v_b = c.transpose() * y;
        // Rows at t on the covariance of the last step, as in zIV.
        let phi = self.pending_transition()?;
        let at_step = |h| SparseF::rows_at_step(phi.as_ref(), h);
        if let Some((s_along, hv)) = self.ins_disagreement(v_b.x, floor_m_s, r[0], || {
            at_step(model::odometer_velocity_h(&c, &y, v_b.x))
        }) {
            // The chainage follows the INS's path over the window.
            self.distance_m += match self.direction {
                Direction::Forward => ins_path_m,
                Direction::Backward => -ins_path_m,
            };
            let (mu_y, mu_z) = self.odo_mis_rad;
            let yb = v_b - v_b.x * Vector3::new(1.0, mu_z, -mu_y);
            let nhc = self.cfg.nhc_sigma_m_s.powi(2);
            let rb = SVector::<f64, 3>::new(r[0], nhc, nhc);
            let yb = SVector::<f64, 3>::new(v_b.x, yb.y, yb.z);
            return self
                .nhc_only(&hv, &rb, &yb, (s_along, true), phi.as_ref())
                .map(Some);
        }
        let h = at_step(model::odometer_velocity_h(&c, &y, 0.0));
        self.update_carried(&h, &r, &v_b, phi.as_ref()).map(Some)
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

    /// The merge covariance ([`Ekf::merge_covariance`]) after bringing the
    /// covariance up to the state time: a marker's prior, for the
    /// leave-one-out merge.
    pub fn stepped_merge_covariance(&mut self) -> anyhow::Result<crate::smooth::CovM> {
        self.covariance_step()?;
        Ok(self.merge_covariance())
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
    /// leading block of [`Ekf::merge_covariance`].
    pub fn nav_covariance(&self) -> SMatrix<f64, 9, 9> {
        on_cov!(&self.p, p => p.leading_covariance::<9>())
    }

    /// Covariance of the error states the forward–backward merge combines
    /// (`smooth::MERGE_STATES`): the navigation errors, then the odometer's
    /// scale error.
    pub fn merge_covariance(&self) -> crate::smooth::CovM {
        const IDX: [usize; crate::smooth::MERGE_STATES] = [0, 1, 2, 3, 4, 5, 6, 7, 8, ODO_SCALE];
        const { assert!(ATT + 3 == 9) };
        on_cov!(&self.p, p => p.selected_covariance(&IDX))
    }

    /// 1σ position (E, N, U, m) and attitude (about E, N, U, rad) uncertainty.
    pub fn sigmas(&self) -> (Vector3<f64>, Vector3<f64>) {
        let d: SVector<f64, 9> =
            on_cov!(&self.p, p => p.diagonal_variances().fixed_rows::<9>(0).into_owned());
        (
            Vector3::new(d[POS], d[POS + 1], d[POS + 2]).map(f64::sqrt),
            Vector3::new(d[ATT], d[ATT + 1], d[ATT + 2]).map(f64::sqrt),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A filter at t = 1 s, 55° N, with velocity `vel` (ENU) and attitude
    /// `att`, from alignment-sized variances (0.5 m/s, 0.05°/0.05°/0.5°).
    fn started(
        vel: Vector3<f64>,
        att: UnitQuaternion<f64>,
        direction: Direction,
        cfg: FilterConfig,
    ) -> Ekf {
        let state = NavState {
            t_ns: 1_000_000_000,
            pos: Geodetic {
                lat_rad: 55f64.to_radians(),
                lon_rad: 37f64.to_radians(),
                height_m: 150.0,
            },
            vel_enu_m_s: vel,
            att,
        };
        let var = model::initial_variances(
            &cfg.class,
            Vector3::repeat(0.5),
            0.05,
            Vector3::new(0.05f64, 0.05, 0.5).map(f64::to_radians),
        );
        Ekf::new(state, &var, direction, cfg).unwrap()
    }

    /// Feedback of an estimated x-accelerometer row, then the compensation:
    /// an increment measured as (1 + k_x) f_x + m_xy f_y + m_xz f_z comes
    /// back to the true one but for the second-order k_x (e·f) (1.5e-7 m/s²
    /// here, 1.5e-8 of f; the bound 3e-7 of f). With the sign of either step
    /// wrong the error would be 2 e·f, 1e-3 m/s² here.
    #[test]
    fn x_row_feedback_compensates_the_x_accelerometer() {
        let cfg = FilterConfig::default();
        let mut ekf = started(
            Vector3::zeros(),
            UnitQuaternion::identity(),
            Direction::Forward,
            cfg,
        );
        let e_x = Vector3::new(3e-4, 2e-4, -1.5e-4);
        let mut dx = StateVec::zeros();
        dx.fixed_rows_mut::<3>(BA_X).copy_from(&e_x);
        ekf.feedback(&dx);
        let (dt, f_true) = (0.005, Vector3::new(0.3, 3.8, 9.0));
        let measured = f_true + Vector3::new(e_x.dot(&f_true), 0.0, 0.0);
        let c = ekf.compensate(&ImuIncrement {
            t_ns: 1_005_000_000,
            dt_s: dt,
            dtheta_rad: Vector3::zeros(),
            dv_m_s: measured * dt,
        });
        let err = (c.dv_m_s / dt - f_true).norm();
        assert!(err < 3e-7 * f_true.norm(), "{err:e}");
    }

    /// A filter 0.5 s into a bend at 10 °/s while speeding up at 0.5 m/s²
    /// from 2 m/s east, its covariance stepped at 0.3 s (0.2 s pending), the
    /// odometer window open since the start.
    fn in_a_bend(direction: Direction) -> Ekf {
        let vel = Vector3::new(2.0, 0.0, 0.0);
        let mut ekf = started(
            vel,
            UnitQuaternion::identity(),
            direction,
            FilterConfig::default(),
        );
        let (dt, rate, accel) = (0.005, 10f64.to_radians(), 0.5);
        let mut prev: Option<ImuIncrement> = None;
        for k in 1..=100 {
            let speed = 2.0 + accel * dt * k as f64;
            let t_ns = match direction {
                Direction::Forward => 1_000_000_000 + k * 5_000_000,
                Direction::Backward => 1_000_000_000 - k * 5_000_000,
            };
            let inc = ImuIncrement {
                t_ns,
                dt_s: dt,
                dtheta_rad: Vector3::new(0.0, 0.0, rate * dt),
                dv_m_s: Vector3::new(accel, speed * rate, 9.81) * dt,
            };
            ekf.propagate(prev.as_ref(), &inc).unwrap();
            prev = Some(inc);
        }
        ekf
    }

    /// A zero-velocity update at rest, heading 30° and rolled 40°: along the
    /// tool's axis it is held to the creep the wheels cannot see (8.7 mm/s
    /// for 3 mm ticks), across it to 2 mm/s. From a velocity prior of 0.5
    /// m/s per axis one update leaves ≈ the measurement's σ on each axis of
    /// the body, so the along-axis σ must be ~4x the across ones (3x bounds
    /// it); with the creep set to the 2 mm/s, the rows are the old ENU
    /// ones and the three σ equal within 10 % (the test can tell).
    #[test]
    fn zero_velocity_holds_the_axis_to_the_unseen_creep() {
        let att = UnitQuaternion::from_euler_angles(40f64.to_radians(), 0.0, 60f64.to_radians());
        for (creep, ratio_ok) in [
            (FilterConfig::creep_sigma(0.003, 0.1), (3.0, 6.0)),
            (0.002, (0.9, 1.1)),
        ] {
            let cfg = FilterConfig {
                zupt_along_sigma_m_s: creep,
                ..FilterConfig::default()
            };
            let mut ekf = started(Vector3::zeros(), att, Direction::Forward, cfg);
            ekf.covariance_step().unwrap();
            ekf.update_zero_velocity().unwrap().unwrap();
            ekf.covariance_step().unwrap();
            let c = ekf.state.dcm();
            let p_vv = ekf
                .nav_covariance()
                .fixed_view::<3, 3>(VEL, VEL)
                .into_owned();
            let p_b = c.transpose() * p_vv * c;
            let s = p_b.diagonal().map(f64::sqrt);
            let r = s.x / s.y.max(s.z);
            assert!(
                r > ratio_ok.0 && r < ratio_ok.1,
                "creep {creep}: body σ {s:?}, ratio {r}"
            );
        }
    }

    /// A velocity correction inside an open along-track window: the window's
    /// row reads the error left after it, not the one integrated before. The
    /// INS runs 0.05 m/s fast along a straight east track at 2 m/s, the
    /// wheels read the true 0.2 m per 0.1 s window, and half way through
    /// the 1 s window the error is fed back: the row must read ~0 where,
    /// integrated as it was, it would read 0.025 m/s (the bound, 10 % of
    /// that, is the vertical drift of the test's plain 9.81 m/s² gravity
    /// and the rounding of the windows, both well under it).
    #[test]
    fn along_track_window_reads_the_error_left_after_a_correction() {
        let cfg = FilterConfig::default();
        assert!((cfg.odo_along_window_s - 1.0).abs() < 1e-9);
        let mut ekf = started(
            Vector3::new(2.05, 0.0, 0.0),
            UnitQuaternion::identity(),
            Direction::Forward,
            cfg,
        );
        // The INS's speed known to 2 mm/s, its tilt to 0.002° and the
        // odometer scale to 1e-4 (as in steady travel), so the window stays
        // open (it closes early while the INS's along-track speed is less
        // certain than one window measures it).
        let idx = [VEL, VEL + 1, VEL + 2, ATT, ATT + 1, ODO_SCALE];
        let var = [4e-6, 4e-6, 4e-6, 1e-9, 1e-9, 1e-8];
        on_cov!(&mut ekf.p, p => p.set_variances(&idx, &var)).unwrap();
        let noise = OdometerNoise {
            quantization_m: 0.0007,
            path_m: 0.0,
            slip_m: 0.0,
        };
        let dt = 0.005;
        let mut prev: Option<ImuIncrement> = None;
        let mut last = None;
        for k in 1..=200u64 {
            let inc = ImuIncrement {
                t_ns: 1_000_000_000 + k * 5_000_000,
                dt_s: dt,
                dtheta_rad: Vector3::zeros(),
                dv_m_s: Vector3::new(0.0, 0.0, 9.81) * dt,
            };
            ekf.propagate(prev.as_ref(), &inc).unwrap();
            prev = Some(inc);
            if k % 20 == 0 {
                let u = ekf.update_odometer(0.2, noise).unwrap().unwrap();
                if k < 200 {
                    assert_eq!(u.along, AlongRow::Pending, "window {}", k / 20);
                }
                last = Some(u);
            }
            if k == 100 {
                let mut dx = StateVec::zeros();
                dx[VEL] = 0.05;
                ekf.feedback(&dx);
            }
        }
        let u = last.unwrap();
        assert_eq!(u.along, AlongRow::Applied);
        assert!(u.inn.y.x.abs() < 0.0025, "{:?}", u.inn.y);
    }

    /// The sparse H Φ and Φ δx equal the dense products with F at a rolled,
    /// pitched, turning state (every C entry non-zero, so F's pattern is
    /// full), its velocity-attitude block [f×] from the interval's Σ C Δv,
    /// both directions of time; to rounding (1e-12 relative).
    #[test]
    fn sparse_transition_equals_the_dense_product() {
        let att = UnitQuaternion::from_euler_angles(0.7, -0.3, 2.1);
        let s = NavState {
            t_ns: 0,
            pos: Geodetic {
                lat_rad: 0.9,
                lon_rad: 0.6,
                height_m: 120.0,
            },
            vel_enu_m_s: Vector3::new(1.5, -2.0, 0.3),
            att,
        };
        let cfg = FilterConfig::default();
        let (dt, dv_n) = (0.2, Vector3::new(0.3, -0.1, 1.96));
        for direction in [Direction::Forward, Direction::Backward] {
            // The step's F with the interval's specific force (its x-accelerometer
            // misalignment columns f^b_y, f^b_z non-zero too: the full pattern).
            let lin = Linearization {
                f_n_m_s2: dv_n / dt,
                ..Linearization::at(&s, &Vector3::zeros())
            };
            let f = dynamics_in::<N>(&lin, &cfg.class, direction);
            let sparse = SparseF::without_tilt_block(&f)
                .and_then(|f| f.over(dt, &dv_n, direction))
                .expect("F's pattern fits");
            let phi = model::StateMat::identity() + f * dt;
            let h = SMatrix::<f64, 3, N>::from_fn(|i, j| ((i * N + j) as f64 * 0.37).sin());
            let dx = StateVec::from_fn(|i, _| (i as f64 * 1.3).cos());
            let scale = (phi.abs().max()) * (h.abs().max() + dx.abs().max());
            assert!((sparse.rows(&h) - h * phi).abs().max() < 1e-12 * scale);
            assert!((sparse.carry(&dx) - phi * dx).abs().max() < 1e-12 * scale);
        }
    }

    /// The zIV update on a covariance 0.2 s old (rows H Φ, the estimate
    /// carried by Φ) equals the update after stepping the covariance to the
    /// state time: they differ by the second-order terms of Φ and the order
    /// of Q against the update, under 1e-3 of each navigation variance and
    /// under 1 % of the heading information the update gains. H alone on the
    /// old covariance, the defect this replaces, overstates that gain by 9 %
    /// here (the velocity turned 2° and grew 5 % since the step): the bound
    /// of 5 % shows the test can tell them apart.
    #[test]
    fn odometer_update_on_a_pending_covariance_equals_the_update_after_a_step() {
        let hdg = ATT + 2;
        for direction in [Direction::Forward, Direction::Backward] {
            let ds_m = 1.05;
            let mut carried = in_a_bend(direction);
            assert!(carried.cov_dt_s > 0.19, "{}", carried.cov_dt_s);
            let mut stepped = carried.clone();
            let mut stale = carried.clone();
            let noise = OdometerNoise {
                quantization_m: 0.002,
                path_m: 0.0,
                slip_m: 0.0,
            };
            carried.update_odometer(ds_m, noise).unwrap().unwrap();
            carried.covariance_step().unwrap();
            stepped.covariance_step().unwrap();
            let prior = stepped.nav_covariance();
            let u = stepped.update_odometer(ds_m, noise).unwrap().unwrap();
            // In the bend the along-track window closes with this odometer
            // window (0.087 rad turned): all three rows, as `stale`'s.
            assert_eq!(u.along, AlongRow::Applied, "{direction:?}");
            // The old update: H at t on the covariance of the last step.
            let t = stale.odo_dt_s;
            let h =
                model::odometer_velocity_h(&stale.state.dcm(), &stale.state.vel_enu_m_s, ds_m / t);
            let y = stale.odo_disp_b_m / t - ds_m / t * Vector3::x();
            let nhc = stale.cfg.nhc_sigma_m_s.powi(2);
            let r = SVector::<f64, 3>::new((0.002 / t).powi(2), nhc, nhc);
            stale.update(&h, &r, &y, Gate::None).unwrap();
            stale.covariance_step().unwrap();
            let (a, b, s) = (
                carried.nav_covariance(),
                stepped.nav_covariance(),
                stale.nav_covariance(),
            );
            for i in 0..9 {
                let rel = (a[(i, i)] / b[(i, i)] - 1.0).abs();
                assert!(rel < 1e-3, "{direction:?} state {i}: {a:?} vs {b:?}");
            }
            let gain = |x: &SMatrix<f64, 9, 9>| prior[(hdg, hdg)] - x[(hdg, hdg)];
            let (ga, gb, gs) = (gain(&a), gain(&b), gain(&s));
            assert!(gb > 0.05 * prior[(hdg, hdg)], "{direction:?}: gain {gb}");
            assert!((ga / gb - 1.0).abs() < 0.01, "{direction:?}: {ga} vs {gb}");
            assert!(
                (gs / gb - 1.0).abs() > 0.05,
                "{direction:?}: stale {gs} vs {gb}"
            );
        }
    }
}
