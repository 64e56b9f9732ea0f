//! Realistic pig-run simulator: a streaming generator of IMU, odometer and
//! marker-pass events plus the truth trajectory (`/truth/nav`) and the marker
//! survey. Memory is bounded: only the plan (route arcs, speed segments,
//! markers, breakpoints) is held; samples are produced one at a time.
//!
//! # Frames and conventions
//! Contract §1: body FLU (x along the pipe), navigation ENU, WGS84 geodetic
//! position, attitude `C_b^n = dcm_from_euler(ψ, θ, φ)` (`earth::attitude`).
//! Time is u64 ns from power-on (t = 0); the IMU sample k ends at k·period.
//! Events come in non-decreasing time; ties: IMU, truth, odometer, marker pass.
//!
//! # Model
//! * Route by arc length s (`route`): heading ψ(s) and pitch θ(s) are sums of
//!   constant-curvature arcs with quintic curvature ramps (≤ 0.75 m, curvature
//!   C2); roll φ(s) drifts (one revolution per 1.6-2.4 km) plus a 1-4°
//!   sinusoid. Features, ≥ 40-200 m apart: field bends (40 D, ±2-15°),
//!   induction bends (5 D, ±30-90°), slopes (±2-8°, vertical curves 400 D), an
//!   HDD crossing (overbend 40 D to -12°, sag bends 1200 D, +8° exit; depth =
//!   max(requested 20 m, what the radii force: 38.5 m for D = 1.42 m)), a
//!   U-shaped above-ground crossing (3 D elbows to exactly ±90°, vertical
//!   sections 3-6 m, span 10-40 m). Heading starts uniform in [0, 360).
//! * Speed s(t) (`speed`): quintic smootherstep segments (speed C2) — rest
//!   in the launch trap (warm-up, vibration, quiet), ±0.5 m/s variation
//!   around the mean every 20-60 s, 2-3 stalls of 10-120 s (ṡ = 0 exactly)
//!   each followed by an excursion to 6-8 m/s decaying over 30 s, a 20 s stop
//!   exactly at the route end and 30 s rest.
//! * Kinematics: v^n = ṡ x_b(ψ,θ); a^n = s̈ x_b + ṡ²(ψ' ∂x/∂ψ + θ' ∂x/∂θ).
//!   Body rate relative to ENU from ω_nb^n = -ψ̇ U - θ̇ y0 + φ̇ x (no division
//!   by cos θ, exact at ±90°): ω_nb^b = (φ̇ - ψ̇ sθ, -θ̇ cφ - ψ̇ cθ sφ,
//!   θ̇ sφ - ψ̇ cθ cφ) (checked against Ċ = C[ω×] in the tests);
//!   ω_ib^b = ω_nb^b + C_n^b (ω_ie^n + ω_en^n) (Groves 2nd ed. §5.4.1);
//!   f^n = v̇^n + (2 ω_ie^n + ω_en^n) × v^n - g^n (Groves eq. 5.53/5.54, in
//!   ENU), g^n = `earth::gravity_enu_m_s2`; f^b = C_n^b f^n.
//! * Position: d(lat, lon, h)/dt = `earth::geodetic_rate` (Groves eq. 2.111)
//!   by classical RK4 on each smooth piece; the position at any instant inside
//!   a piece is the RK4 step of that length from the piece start (smooth in t,
//!   equal to the step end at the end), used for the quadrature nodes, the
//!   truth, marker positions and odometer samples alike.
//! * IMU increments: Δθ = ∫ω_ib^b dt, Δv = ∫f^b dt (raw integrals in the
//!   rotating body frame, not rotation vectors) by 4-node Gauss–Legendre on
//!   each piece. Sample intervals are cut at every breakpoint of the
//!   curvature, speed, vibration-envelope and odometer-slip laws, so the
//!   integrands are analytic on each piece; during vibration pieces are cut to
//!   ω_max h ≤ 1 and use 8-node Gauss. Times are handled as (interval start,
//!   exact offset) and chainage as (segment start, local part), with large
//!   phases reduced mod 2π, so the nodes of one interval are exactly spaced;
//!   Gauss agrees with a 64-node composite rule to < 1e-12 relative.
//! * Sensor errors (`errors`): measured = (I + diag(scale) + M) true +
//!   (bias + Gauss–Markov + warm-up transient) Δt + white noise, σ_Δθ =
//!   N_arw √Δt, σ_Δv = n √Δt. Class: FOG 0.05 deg/h bias, 0.01 deg/h GM (1 h),
//!   0.005 deg/√h, 30 ppm, 10"; accelerometers 100 µg, 20 µg GM (30 min),
//!   20 µg/√Hz, 100 ppm, 20"; warm-up +0.3 deg/h and +100 µg on every axis,
//!   τ = 5 min (integrated exactly). `imu_errors: large` (`--imu-errors
//!   large`) draws from the large class of `errors::ImuErrorClass` instead,
//!   the same draws as a stand run (`stand`) of the same seed.
//! * Vibration (`vib`): real small body motion during the gas let-in: attitude
//!   (z-y-x small angles applied in the body, 0.2 deg/s rms per axis) and ENU
//!   displacement (0.3 m/s² rms per axis, ~0.1 mm), 6 sinusoids of 5-60 Hz per
//!   axis with random phases under a C2 envelope; included in the truth (so
//!   the truth's distance_m stays 0 but its position and attitude vibrate).
//! * Odometer: wheels at radius D/2, body angles 360 i/n about x measured from
//!   +y towards +z; wheel path rate ṡ (1 - κ_b·r_i), κ_b = (0, ω_z, -ω_y)/ṡ the
//!   body-frame curvature vector (the mean of equally spaced wheels is exactly
//!   s); counted = (1 + k_i)(rolled - slip), frozen while stuck;
//!   ticks = floor(counted / tick).
//! * Markers: LS (rest position), LE (launch_trap_m ahead, pass recorded), then
//!   every spacing ±10 %; 10 % control; survey = truth + DGPS N(0, 0.10 m)
//!   horizontal, N(0, 0.15 m) vertical (through `geodetic_at_enu`); 2 % of the
//!   non-launch markers get a 5-50 m horizontal blunder; pass time jitter
//!   N(0, 0.05 s); exactly one non-launch marker never passed.
//! * `perfect`: none of the errors, vibration, slips, stuck wheel, DGPS noise,
//!   blunders or jitter; the never-passed marker stays (recorded).
//!
//! Everything drawn is recorded in [`DrawnErrors`]. Random numbers come from
//! independent sub-streams per purpose (`rng`), so e.g. the marker plan does
//! not change the gyro noise.
//!
//! Not simulated: temperature-dependent sensor errors (the temperature is a
//! plausible warm-up curve only), g-sensitivity, size effects, odometer lever
//! arm and axis misalignment, the sideways (helical) wheel motion from roll
//! (≈ 1e-6 relative), pipe ovality, weld bumps, data gaps, clock errors. An
//! IMU rate that does not divide 1 s into whole ns uses the rounded period.

pub mod errors;
pub mod rng;
pub mod route;
pub mod speed;
pub mod stand;
pub mod vib;

#[cfg(test)]
mod tests;

use std::collections::BTreeMap;

use anyhow::{Result, bail};
use nalgebra::{Matrix3, Vector3};
use serde::Serialize;

use crate::earth::attitude::{Euler, dcm_from_euler, euler_from_dcm, quat_from_dcm};
use crate::earth::{self, Geodetic};
use crate::markers::survey::{MarkerKind, Survey, SurveyMarker};
use crate::msg::{self, ImuSample, MarkerPass, NavState, OdometerSample};

use errors::{OdometerErrors, Slip, Stuck, TriadErrors, TriadState};
use rng::{Rng, Stream};
use route::{Route, RouteFeature, RoutePlan};
use speed::SpeedProfile;
use vib::Vibration;

/// Most wheels supported.
pub const MAX_WHEELS: usize = 8;

/// During vibration pieces are cut so that ω_max h ≤ this and use GAUSS8
/// (error constant ≈ 2e-23 (ω h)^16: < 1e-20 relative).
const VIB_STEP_RAD: f64 = 1.0;

/// 4-node Gauss–Legendre on [-1, 1] (Abramowitz & Stegun 25.4.29).
const GAUSS4: [(f64, f64); 4] = [
    (-0.861_136_311_594_052_6, 0.347_854_845_137_453_9),
    (-0.339_981_043_584_856_3, 0.652_145_154_862_546_1),
    (0.339_981_043_584_856_3, 0.652_145_154_862_546_1),
    (0.861_136_311_594_052_6, 0.347_854_845_137_453_9),
];

/// 8-node Gauss–Legendre on [-1, 1] (Abramowitz & Stegun 25.4.29).
const GAUSS8: [(f64, f64); 8] = [
    (-0.960_289_856_497_536_3, 0.101_228_536_290_376_3),
    (-0.796_666_477_413_626_7, 0.222_381_034_453_374_5),
    (-0.525_532_409_916_329, 0.313_706_645_877_887_3),
    (-0.183_434_642_495_649_8, 0.362_683_783_378_362),
    (0.183_434_642_495_649_8, 0.362_683_783_378_362),
    (0.525_532_409_916_329, 0.313_706_645_877_887_3),
    (0.796_666_477_413_626_7, 0.222_381_034_453_374_5),
    (0.960_289_856_497_536_3, 0.101_228_536_290_376_3),
];

/// Simulation configuration; `Default` gives the project's reference run.
#[derive(Clone, Debug, Serialize)]
pub struct SimConfig {
    /// Route length (chainage of the final stop), km.
    pub length_km: f64,
    /// Nominal marker spacing (each gap ±10 % uniform), m.
    pub marker_spacing_m: f64,
    pub imu_rate_hz: f64,
    pub odometer_rate_hz: f64,
    /// Truth NavState rate; the default equals the default IMU rate (set it
    /// with the IMU rate if you change that one).
    pub truth_rate_hz: f64,
    pub seed: u64,
    /// No sensor errors at all (see the module docs).
    pub perfect: bool,
    /// Launch-start position.
    pub start_latitude_deg: f64,
    pub start_longitude_deg: f64,
    pub start_height_m: f64,
    /// D; bend radii are multiples of it, wheels run at D/2.
    pub pipe_outer_diameter_m: f64,
    pub odometer_wheels: usize,
    pub odometer_meters_per_tick: f64,
    pub mean_speed_m_s: f64,
    /// Distance LS → LE along the straight trap.
    pub launch_trap_m: f64,
    /// Launch timeline after power-on: warm-up, vibration (gas let in), quiet.
    pub warmup_s: f64,
    pub vibration_s: f64,
    pub quiet_s: f64,
    /// Requested HDD depth below the entry level (raised if the radii force more).
    pub hdd_depth_m: f64,
    /// Vibration levels, rms per axis.
    pub vibration_angular_rms_deg_s: f64,
    pub vibration_accel_rms_m_s2: f64,
    /// `tool.id` in the run metadata.
    pub tool_id: String,
    /// Multiplies every drawn IMU error and its class sigma (1: the datasheet
    /// class; 10: an IMU ten times worse, for the express diagnostics).
    pub imu_error_scale: f64,
    /// IMU error class (errors.json names it only when not nominal).
    #[serde(skip_serializing_if = "errors::ImuErrorClass::is_nominal")]
    pub imu_errors: errors::ImuErrorClass,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            length_km: 5.0,
            marker_spacing_m: 1000.0,
            imu_rate_hz: 200.0,
            odometer_rate_hz: 100.0,
            truth_rate_hz: 200.0,
            seed: 1,
            perfect: false,
            start_latitude_deg: 52.0,
            start_longitude_deg: 48.0,
            start_height_m: 100.0,
            pipe_outer_diameter_m: 1.42,
            odometer_wheels: 3,
            odometer_meters_per_tick: 0.003,
            mean_speed_m_s: 3.0,
            launch_trap_m: 25.0,
            warmup_s: 900.0,
            vibration_s: 480.0,
            quiet_s: 900.0,
            hdd_depth_m: 20.0,
            vibration_angular_rms_deg_s: 0.2,
            vibration_accel_rms_m_s2: 0.3,
            tool_id: "SIM-1420".to_string(),
            imu_error_scale: 1.0,
            imu_errors: errors::ImuErrorClass::Nominal,
        }
    }
}

impl SimConfig {
    /// Checks every field; errors name the field, the value and the range.
    pub fn validate(&self) -> Result<()> {
        fn range(name: &str, v: f64, lo: f64, hi: f64) -> Result<()> {
            if !v.is_finite() || v < lo || v > hi {
                bail!("simulator config: {name} = {v} is outside [{lo}, {hi}]");
            }
            Ok(())
        }
        if !self.length_km.is_finite() || self.length_km <= 0.0 {
            bail!(
                "simulator config: length_km = {} must be positive",
                self.length_km
            );
        }
        range("length_km", self.length_km, 0.2, 2000.0)?;
        range("marker_spacing_m", self.marker_spacing_m, 100.0, 100_000.0)?;
        range("imu_rate_hz", self.imu_rate_hz, 50.0, 2000.0)?;
        range("odometer_rate_hz", self.odometer_rate_hz, 1.0, 2000.0)?;
        range("truth_rate_hz", self.truth_rate_hz, 10.0, 2000.0)?;
        range("start_latitude_deg", self.start_latitude_deg, -85.0, 85.0)?;
        range(
            "start_longitude_deg",
            self.start_longitude_deg,
            -180.0,
            360.0,
        )?;
        range("start_height_m", self.start_height_m, -500.0, 5000.0)?;
        range(
            "pipe_outer_diameter_m",
            self.pipe_outer_diameter_m,
            0.1,
            2.0,
        )?;
        range(
            "odometer_meters_per_tick",
            self.odometer_meters_per_tick,
            1e-4,
            0.1,
        )?;
        range("mean_speed_m_s", self.mean_speed_m_s, 0.6, 6.0)?;
        range("launch_trap_m", self.launch_trap_m, 5.0, 100.0)?;
        range("warmup_s", self.warmup_s, 0.0, 86_400.0)?;
        range("vibration_s", self.vibration_s, 0.0, 86_400.0)?;
        range("quiet_s", self.quiet_s, 0.0, 86_400.0)?;
        range("hdd_depth_m", self.hdd_depth_m, 0.0, 200.0)?;
        range("imu_error_scale", self.imu_error_scale, 0.0, 1000.0)?;
        range(
            "vibration_angular_rms_deg_s",
            self.vibration_angular_rms_deg_s,
            0.0,
            5.0,
        )?;
        range(
            "vibration_accel_rms_m_s2",
            self.vibration_accel_rms_m_s2,
            0.0,
            5.0,
        )?;
        if self.odometer_wheels == 0 || self.odometer_wheels > MAX_WHEELS {
            bail!(
                "simulator config: odometer_wheels = {} is outside [1, {MAX_WHEELS}]",
                self.odometer_wheels
            );
        }
        if self.length_km * 1000.0 < self.launch_trap_m + 150.0 {
            bail!(
                "simulator config: length_km = {} leaves no route beyond the {} m launch trap (need ≥ {} m more)",
                self.length_km,
                self.launch_trap_m,
                150.0
            );
        }
        Ok(())
    }
}

/// One simulated message, in non-decreasing timestamp order.
#[derive(Clone, Debug, PartialEq)]
pub enum SimEvent {
    Imu(ImuSample),
    Odometer(OdometerSample),
    MarkerPass(MarkerPass),
    Truth(NavState),
}

impl SimEvent {
    /// Contract topic of the event.
    pub fn topic(&self) -> &'static str {
        match self {
            SimEvent::Imu(_) => "/imu",
            SimEvent::Odometer(_) => "/odometer",
            SimEvent::MarkerPass(_) => "/marker_pass",
            SimEvent::Truth(_) => "/truth/nav",
        }
    }

    pub fn timestamp_ns(&self) -> u64 {
        match self {
            SimEvent::Imu(m) => m.timestamp_ns,
            SimEvent::Odometer(m) => m.timestamp_ns,
            SimEvent::MarkerPass(m) => m.timestamp_ns,
            SimEvent::Truth(m) => m.timestamp_ns,
        }
    }
}

/// One surveyed point and what was done to it.
#[derive(Clone, Debug, Serialize)]
pub struct MarkerRecord {
    pub id: String,
    pub kind: MarkerKind,
    pub chainage_m: f64,
    /// True time the tool is at the marker (0 for launch_start).
    pub true_pass_ns: u64,
    /// Recorded MarkerPass time (None: not recorded / never passed).
    pub recorded_pass_ns: Option<u64>,
    pub pass_jitter_s: f64,
    /// DGPS error added to the survey, ENU m.
    pub dgps_error_enu_m: [f64; 3],
    /// Blunder added on top, ENU m.
    pub blunder_enu_m: Option<[f64; 3]>,
    pub never_passed: bool,
    /// True position (filled while streaming).
    pub true_latitude_deg: Option<f64>,
    pub true_longitude_deg: Option<f64>,
    pub true_height_m: Option<f64>,
}

/// A stall and the speed excursion after it.
#[derive(Clone, Debug, Serialize)]
pub struct StallRecord {
    pub chainage_m: f64,
    pub stop_ns: u64,
    pub duration_s: f64,
    pub excursion_peak_m_s: f64,
    /// Chainage span of the excursion (acceleration to peak and decay).
    pub excursion_start_m: f64,
    pub excursion_end_m: f64,
}

/// Launch-trap timeline, ns from power-on.
#[derive(Clone, Debug, Serialize)]
pub struct LaunchTimeline {
    pub power_on_ns: u64,
    pub warmup_end_ns: u64,
    pub vibration_start_ns: u64,
    pub vibration_end_ns: u64,
    pub quiet_end_ns: u64,
    pub departure_ns: u64,
    pub launch_end_pass_ns: u64,
    pub arrival_ns: u64,
    pub end_ns: u64,
}

/// Everything drawn for a run (serialised next to the fixtures).
#[derive(Clone, Debug, Serialize)]
pub struct DrawnErrors {
    pub seed: u64,
    pub perfect: bool,
    pub config: SimConfig,
    pub route_length_m: f64,
    pub initial_heading_deg: f64,
    pub gyro: TriadErrors,
    pub accel: TriadErrors,
    pub odometer: OdometerErrors,
    pub markers: Vec<MarkerRecord>,
    pub never_passed: Option<String>,
    pub stalls: Vec<StallRecord>,
    pub route_features: Vec<RouteFeature>,
    pub roll: route::Roll,
    pub launch: LaunchTimeline,
    pub vibration: Option<Vibration>,
    /// How vibration is modelled.
    pub vibration_model: String,
    pub temperature_model: String,
}

/// Integrated quantities at one instant.
#[derive(Clone, Copy, Debug)]
struct State {
    /// (lat rad, lon rad, h m).
    pos: Vector3<f64>,
    /// Rolled distance per wheel, m.
    rolled_m: [f64; MAX_WHEELS],
    /// Counted distance per wheel (with scale, slips, stuck), m.
    counted_m: [f64; MAX_WHEELS],
}

/// Full kinematics at one instant.
struct Kin {
    c: Matrix3<f64>,
    v: Vector3<f64>,
    w_ib_b: Vector3<f64>,
    f_b: Vector3<f64>,
    s_m: f64,
    euler: Euler,
    vibrating: bool,
    wheel_rate_m_s: [f64; MAX_WHEELS],
}

fn geo(p: &Vector3<f64>) -> Geodetic {
    Geodetic {
        lat_rad: p.x,
        lon_rad: p.y,
        height_m: p.z,
    }
}

fn tangent(psi: f64, theta: f64) -> Vector3<f64> {
    let (sh, ch) = psi.sin_cos();
    let (sp, cp) = theta.sin_cos();
    Vector3::new(sh * cp, ch * cp, sp)
}

/// A time as base + small offset (s); evaluations sharing a base see exactly
/// spaced times.
#[derive(Clone, Copy, Debug)]
struct Tm {
    base: f64,
    off: f64,
}

impl Tm {
    #[cfg(test)]
    fn at(t_s: f64) -> Self {
        Self {
            base: t_s,
            off: 0.0,
        }
    }
}

/// Exact interval length in s between two ns instants.
fn dt_s(t0_ns: u64, t1_ns: u64) -> f64 {
    (t1_ns as i128 - t0_ns as i128) as f64 * 1e-9
}

fn ns_to_s(t: u64) -> f64 {
    t as f64 * 1e-9
}

fn s_to_ns(t: f64) -> u64 {
    (t * 1e9).round().max(0.0) as u64
}

/// The streaming simulator.
pub struct Simulator {
    cfg: SimConfig,
    route: Route,
    speed: SpeedProfile,
    vib: Option<Vibration>,
    /// Sorted times (s) where some law changes.
    breaks_s: Vec<f64>,
    gyro: TriadState,
    accel: TriadState,
    wheel_r: Vec<Vector3<f64>>,
    drawn: DrawnErrors,
    /// (recorded ns, marker index) sorted.
    passes: Vec<(u64, usize)>,
    /// Marker indices ordered by true pass time, for survey filling.
    fill_order: Vec<usize>,
    imu_period_ns: u64,
    odo_period_ns: u64,
    truth_period_ns: u64,
    end_ns: u64,
    t_cur_ns: u64,
    state: State,
    imu_k: u64,
    odo_k: u64,
    truth_k: u64,
    pass_i: usize,
    fill_i: usize,
    finished: bool,
}

impl Simulator {
    pub fn new(cfg: &SimConfig) -> Result<Self> {
        cfg.validate()?;
        let cfg = cfg.clone();
        let seed = cfg.seed;
        let perfect = cfg.perfect;
        let length_m = cfg.length_km * 1000.0;
        let d = cfg.pipe_outer_diameter_m;

        let mut rr = Rng::new(seed, Stream::Route);
        let route = route::plan(
            &RoutePlan {
                length_m,
                diameter_m: d,
                launch_straight_m: cfg.launch_trap_m + 30.0,
                hdd_depth_m: cfg.hdd_depth_m,
            },
            &mut rr,
        );

        // Speed profile and stalls.
        let t_dep_s = cfg.warmup_s + cfg.vibration_s + cfg.quiet_s;
        let mut rs = Rng::new(seed, Stream::Speed);
        let (speed, stalls) = plan_speed(&cfg, length_m, t_dep_s, &mut rs);

        // Vibration (real motion), not in perfect mode.
        let mut rv = Rng::new(seed, Stream::Vibration);
        let vib = (!perfect && cfg.vibration_s > 0.0).then(|| {
            Vibration::draw(
                cfg.warmup_s,
                cfg.vibration_s,
                cfg.vibration_angular_rms_deg_s.to_radians(),
                cfg.vibration_accel_rms_m_s2,
                &mut rv,
            )
        });

        // IMU errors.
        let k = cfg.imu_error_scale;
        let (gyro_spec, accel_spec) = (cfg.imu_errors.gyro_spec(), cfg.imu_errors.accel_spec());
        let gyro_e = TriadErrors::draw(&gyro_spec, seed, Stream::GyroConst, perfect).scaled(k);
        let accel_e = TriadErrors::draw(&accel_spec, seed, Stream::AccelConst, perfect).scaled(k);
        let gyro = TriadState::new(&gyro_e, seed, Stream::GyroNoise, perfect);
        let accel = TriadState::new(&accel_e, seed, Stream::AccelNoise, perfect);

        // Odometer errors.
        let n_w = cfg.odometer_wheels;
        let mut ro = Rng::new(seed, Stream::Odometer);
        let scale: Vec<f64> = (0..n_w)
            .map(|_| ro.gauss(0.003))
            .map(|k| if perfect { 0.0 } else { k })
            .collect();
        let angles_deg: Vec<f64> = (0..n_w).map(|i| 360.0 * i as f64 / n_w as f64).collect();
        let wheel_r: Vec<Vector3<f64>> = angles_deg
            .iter()
            .map(|a| {
                let (s, c) = a.to_radians().sin_cos();
                Vector3::new(0.0, c, s) * (0.5 * d)
            })
            .collect();
        let mut rsl = Rng::new(seed, Stream::Slips);
        let mut slips = Vec::new();
        let mut stuck = None;
        if !perfect {
            for f in &route.features {
                if f.kind == route::FeatureKind::InductionBend {
                    slips.push(Slip {
                        wheel: rsl.below(n_w),
                        start_m: f.start_m,
                        end_m: f.end_m,
                        amount_m: rsl.range(0.05, 1.0).min(0.25 * (f.end_m - f.start_m)),
                        cause: "induction bend".into(),
                    });
                }
            }
            for st in &stalls {
                let len = rsl.range(5.0, 20.0);
                slips.push(Slip {
                    wheel: rsl.below(n_w),
                    start_m: st.excursion_start_m,
                    end_m: st.excursion_start_m + len,
                    amount_m: rsl.range(0.05, 1.0),
                    cause: "speed excursion".into(),
                });
            }
            if length_m >= 1000.0 {
                let start_m = rsl.range(0.4, 0.6) * length_m;
                stuck = Some(Stuck {
                    wheel: rsl.below(n_w),
                    start_m,
                    end_m: start_m + rsl.range(180.0, 220.0),
                });
            }
        }
        slips.sort_by(|a, b| a.start_m.total_cmp(&b.start_m));
        let odometer = OdometerErrors {
            meters_per_tick: cfg.odometer_meters_per_tick,
            wheel_angle_deg: angles_deg,
            wheel_radius_m: 0.5 * d,
            scale,
            scale_sigma: 0.003,
            slips,
            stuck,
        };

        // Markers.
        let markers = plan_markers(&cfg, length_m, &speed, seed)?;
        let never_passed = markers
            .iter()
            .find(|m| m.never_passed)
            .map(|m| m.id.clone());
        let mut passes: Vec<(u64, usize)> = markers
            .iter()
            .enumerate()
            .filter_map(|(i, m)| m.recorded_pass_ns.map(|t| (t, i)))
            .collect();
        passes.sort();
        let mut fill_order: Vec<usize> = (0..markers.len()).collect();
        fill_order.sort_by_key(|&i| (markers[i].true_pass_ns, i));

        // Breakpoints (time) of every law.
        let mut breaks_s: Vec<f64> = speed.knots_s().collect();
        let mut s_breaks: Vec<f64> = route.breakpoints().collect();
        for sl in &odometer.slips {
            s_breaks.extend([sl.start_m, sl.end_m]);
        }
        if let Some(st) = &odometer.stuck {
            s_breaks.extend([st.start_m, st.end_m]);
        }
        breaks_s.extend(s_breaks.iter().filter_map(|&s| speed.time_at(s)));
        if let Some(v) = &vib {
            breaks_s.extend(v.breakpoints());
        }
        breaks_s.retain(|t| t.is_finite() && *t > 0.0);
        breaks_s.sort_by(f64::total_cmp);
        breaks_s.dedup();

        let imu_period_ns = (1e9 / cfg.imu_rate_hz).round() as u64;
        let odo_period_ns = (1e9 / cfg.odometer_rate_hz).round() as u64;
        let truth_period_ns = (1e9 / cfg.truth_rate_hz).round() as u64;
        let arrival_s = speed
            .segs
            .iter()
            .rev()
            .nth(1)
            .map_or(speed.end_time_s(), |g| g.end_s());
        let end_ns = s_to_ns(speed.end_time_s()).div_ceil(imu_period_ns) * imu_period_ns;

        let start = Geodetic::from_deg(
            cfg.start_latitude_deg,
            cfg.start_longitude_deg,
            cfg.start_height_m,
        );
        let launch = LaunchTimeline {
            power_on_ns: 0,
            warmup_end_ns: s_to_ns(cfg.warmup_s),
            vibration_start_ns: s_to_ns(cfg.warmup_s),
            vibration_end_ns: s_to_ns(cfg.warmup_s + cfg.vibration_s),
            quiet_end_ns: s_to_ns(t_dep_s),
            departure_ns: s_to_ns(t_dep_s),
            launch_end_pass_ns: markers.get(1).map_or(0, |m| m.true_pass_ns),
            arrival_ns: s_to_ns(arrival_s),
            end_ns,
        };
        let drawn = DrawnErrors {
            seed,
            perfect,
            config: cfg.clone(),
            route_length_m: length_m,
            initial_heading_deg: route.heading.base_rad.to_degrees(),
            gyro: gyro_e,
            accel: accel_e,
            odometer,
            markers,
            never_passed,
            stalls,
            route_features: route.features.clone(),
            roll: route.roll.clone(),
            launch,
            vibration: vib.clone(),
            vibration_model: "real body motion (attitude z-y-x small angles in body, displacement ENU), sums of 5-60 Hz sinusoids under a C2 envelope, included in truth".into(),
            temperature_model: "20 + 15 (1 - exp(-t / 600 s)) degC, no effect on the sensors beyond the warm-up transients".into(),
        };
        let mut sim = Self {
            cfg,
            route,
            speed,
            vib,
            breaks_s,
            gyro,
            accel,
            wheel_r,
            drawn,
            passes,
            fill_order,
            imu_period_ns,
            odo_period_ns,
            truth_period_ns,
            end_ns,
            t_cur_ns: 0,
            state: State {
                pos: Vector3::new(start.lat_rad, start.lon_rad, start.height_m),
                rolled_m: [0.0; MAX_WHEELS],
                counted_m: [0.0; MAX_WHEELS],
            },
            imu_k: 0,
            odo_k: 0,
            truth_k: 0,
            pass_i: 0,
            fill_i: 0,
            finished: false,
        };
        sim.fill_markers(0, 0);
        Ok(sim)
    }

    /// The planned route (its arcs are the truth bend list, `Route::bends`).
    pub fn route(&self) -> &Route {
        &self.route
    }

    pub fn route_length_m(&self) -> f64 {
        self.route.length_m
    }

    pub fn duration_ns(&self) -> u64 {
        self.end_ns
    }

    pub fn drawn(&self) -> &DrawnErrors {
        &self.drawn
    }

    pub fn config(&self) -> &SimConfig {
        &self.cfg
    }

    /// Contract `pignav.run` metadata.
    pub fn run_metadata(&self) -> BTreeMap<String, String> {
        let mut m = BTreeMap::new();
        m.insert(
            "odometer.meters_per_tick".into(),
            self.cfg.odometer_meters_per_tick.to_string(),
        );
        m.insert(
            "odometer.wheels".into(),
            self.cfg.odometer_wheels.to_string(),
        );
        m.insert("imu.rate_hz".into(), self.cfg.imu_rate_hz.to_string());
        m.insert("tool.id".into(), self.cfg.tool_id.clone());
        m.insert(
            "pipe.outer_diameter_m".into(),
            self.cfg.pipe_outer_diameter_m.to_string(),
        );
        m
    }

    /// The marker survey; complete once `next_event` has returned None.
    pub fn survey(&self) -> Result<Survey> {
        if !self.finished {
            bail!("survey is complete only after the run has been streamed to its end");
        }
        let mut markers = Vec::with_capacity(self.drawn.markers.len());
        for m in &self.drawn.markers {
            let (Some(lat), Some(lon), Some(h)) =
                (m.true_latitude_deg, m.true_longitude_deg, m.true_height_m)
            else {
                bail!("marker {} has no true position (internal error)", m.id);
            };
            let mut off = Vector3::from(m.dgps_error_enu_m);
            if let Some(b) = m.blunder_enu_m {
                off += Vector3::from(b);
            }
            let p = earth::geodetic_at_enu(&Geodetic::from_deg(lat, lon, h), &off);
            markers.push(SurveyMarker {
                id: m.id.clone(),
                latitude_deg: p.lat_rad.to_degrees(),
                longitude_deg: p.lon_rad.to_degrees(),
                height_m: p.height_m,
                sigma_horizontal_m: 0.10,
                sigma_vertical_m: 0.15,
                kind: m.kind,
            });
        }
        Ok(Survey { markers })
    }

    /// Next event in non-decreasing timestamp order (ties: IMU, truth,
    /// odometer, marker pass); None at the end.
    pub fn next_event(&mut self) -> Option<SimEvent> {
        let imu_t = (self.imu_k + 1) * self.imu_period_ns;
        let truth_t = self.truth_k * self.truth_period_ns;
        let odo_t = self.odo_k * self.odo_period_ns;
        let pass_t = self.passes.get(self.pass_i).map(|p| p.0);
        let cands = [
            (imu_t <= self.end_ns).then_some(imu_t),
            (truth_t <= self.end_ns).then_some(truth_t),
            (odo_t <= self.end_ns).then_some(odo_t),
            pass_t,
        ];
        let mut best: Option<(usize, u64)> = None;
        for (i, c) in cands.iter().enumerate() {
            if let Some(t) = *c
                && best.is_none_or(|(_, bt)| t < bt)
            {
                best = Some((i, t));
            }
        }
        let Some((which, t_ns)) = best else {
            self.finished = true;
            return None;
        };
        Some(match which {
            0 => SimEvent::Imu(self.imu_step()),
            1 => {
                self.truth_k += 1;
                SimEvent::Truth(self.truth_at(t_ns))
            }
            2 => {
                self.odo_k += 1;
                let st = self.state_at(t_ns);
                let tick = self.cfg.odometer_meters_per_tick;
                let ticks = (0..self.cfg.odometer_wheels)
                    .map(|i| (st.counted_m[i] / tick).floor() as i64)
                    .collect();
                SimEvent::Odometer(OdometerSample {
                    timestamp_ns: t_ns,
                    ticks,
                })
            }
            _ => {
                let (t, i) = self.passes[self.pass_i];
                self.pass_i += 1;
                SimEvent::MarkerPass(MarkerPass {
                    timestamp_ns: t,
                    marker_id: self.drawn.markers[i].id.clone(),
                })
            }
        })
    }

    fn imu_step(&mut self) -> ImuSample {
        let t0_ns = self.t_cur_ns;
        let t1_ns = t0_ns + self.imu_period_ns;
        let (t0, t1) = (ns_to_s(t0_ns), ns_to_s(t1_ns));
        let (st1, dth, dv) = self.integrate(t0, &self.state, dt_s(t0_ns, t1_ns));
        self.fill_markers(t0_ns, t1_ns);
        self.state = st1;
        self.t_cur_ns = t1_ns;
        self.imu_k += 1;
        let dth_m = self.gyro.apply(&dth, t0, t1);
        let dv_m = self.accel.apply(&dv, t0, t1);
        ImuSample {
            timestamp_ns: t1_ns,
            interval_ns: self.imu_period_ns as u32,
            delta_angle: Some(dth_m.into()),
            delta_velocity: Some(dv_m.into()),
            temperature_c: (20.0 + 15.0 * (1.0 - (-t1 / 600.0).exp())) as f32,
        }
    }

    /// True positions of markers whose true pass time lies in (t0, t1]
    /// (or at 0 for the launch start), from the state at t0.
    fn fill_markers(&mut self, t0_ns: u64, t1_ns: u64) {
        while let Some(&i) = self.fill_order.get(self.fill_i) {
            let tp_ns = self.drawn.markers[i].true_pass_ns;
            if tp_ns > t1_ns {
                break;
            }
            let p = if tp_ns <= t0_ns {
                self.state.pos
            } else {
                self.integrate(ns_to_s(t0_ns), &self.state, dt_s(t0_ns, tp_ns))
                    .0
                    .pos
            };
            let m = &mut self.drawn.markers[i];
            m.true_latitude_deg = Some(p.x.to_degrees());
            m.true_longitude_deg = Some(p.y.to_degrees());
            m.true_height_m = Some(p.z);
            self.fill_i += 1;
        }
    }

    /// State at `t_ns` within the current IMU interval.
    fn state_at(&self, t_ns: u64) -> State {
        if t_ns == self.t_cur_ns {
            self.state
        } else {
            self.integrate(
                ns_to_s(self.t_cur_ns),
                &self.state,
                dt_s(self.t_cur_ns, t_ns),
            )
            .0
        }
    }

    fn truth_at(&self, t_ns: u64) -> NavState {
        let st = self.state_at(t_ns);
        let k = self.kin(
            Tm {
                base: ns_to_s(self.t_cur_ns),
                off: dt_s(self.t_cur_ns, t_ns),
            },
            &st.pos,
        );
        let e = if k.vibrating {
            euler_from_dcm(&k.c)
        } else {
            k.euler
        };
        let mut q = quat_from_dcm(&k.c).into_inner();
        if q.w < 0.0 {
            q = -q;
        }
        let mut heading_deg = e.heading_rad.to_degrees().rem_euclid(360.0);
        if heading_deg >= 360.0 {
            heading_deg = 0.0;
        }
        let mut roll_deg = e.roll_rad.to_degrees().rem_euclid(360.0);
        if roll_deg > 180.0 {
            roll_deg -= 360.0;
        }
        NavState {
            timestamp_ns: t_ns,
            latitude_deg: st.pos.x.to_degrees(),
            longitude_deg: st.pos.y.to_degrees(),
            height_m: st.pos.z,
            velocity_enu: Some(k.v.into()),
            heading_deg,
            pitch_deg: e.pitch_rad.to_degrees().clamp(-90.0, 90.0),
            roll_deg,
            orientation: Some(msg::Quaternion {
                x: q.i,
                y: q.j,
                z: q.k,
                w: q.w,
            }),
            distance_m: k.s_m,
            position_sigma_enu: Some(Vector3::zeros().into()),
            attitude_sigma_deg: Some(Vector3::zeros().into()),
        }
    }

    /// ENU velocity at t.
    fn velocity(&self, t: Tm) -> Vector3<f64> {
        let sa = self.speed.eval_at(t.base, t.off);
        let mut v = if sa.sd_m_s != 0.0 {
            let (psi, _) = self.route.heading.eval_at(sa.s0_m, sa.ds_m);
            let (theta, _) = self.route.pitch.eval_at(sa.s0_m, sa.ds_m);
            tangent(psi, theta) * sa.sd_m_s
        } else {
            Vector3::zeros()
        };
        if let Some(va) = self.vib.as_ref().and_then(|vb| vb.eval(t.base, t.off)) {
            v += va.v_m_s;
        }
        v
    }

    /// RK4 step from (a, p0) to τ (same base), v(a) = va given.
    fn rk4(&self, a: Tm, p0: &Vector3<f64>, va: &Vector3<f64>, tau: Tm) -> Vector3<f64> {
        let h = tau.off - a.off;
        if h == 0.0 {
            return *p0;
        }
        let rate = |p: &Vector3<f64>, v: &Vector3<f64>| earth::geodetic_rate(&geo(p), v);
        let k1 = rate(p0, va);
        let vm = self.velocity(Tm {
            base: a.base,
            off: a.off + 0.5 * h,
        });
        let k2 = rate(&(p0 + k1 * (0.5 * h)), &vm);
        let k3 = rate(&(p0 + k2 * (0.5 * h)), &vm);
        let vb = self.velocity(tau);
        let k4 = rate(&(p0 + k3 * h), &vb);
        p0 + (k1 + (k2 + k3) * 2.0 + k4) * (h / 6.0)
    }

    /// Kinematics at time t and position p.
    fn kin(&self, t: Tm, p: &Vector3<f64>) -> Kin {
        let sa = self.speed.eval_at(t.base, t.off);
        let (sd, sdd) = (sa.sd_m_s, sa.sdd_m_s2);
        let g = self.route.eval(sa.s0_m, sa.ds_m);
        let euler = Euler {
            heading_rad: g.psi_rad,
            pitch_rad: g.theta_rad,
            roll_rad: g.phi_rad,
        };
        let c_r = dcm_from_euler(&euler);
        let (sh, ch) = g.psi_rad.sin_cos();
        let (sp, cp) = g.theta_rad.sin_cos();
        let (sr, cr) = g.phi_rad.sin_cos();
        let x = Vector3::new(sh * cp, ch * cp, sp);
        let x_psi = Vector3::new(ch * cp, -sh * cp, 0.0);
        let x_theta = Vector3::new(-sh * sp, -ch * sp, cp);
        // Body rate relative to ENU per metre of chainage.
        let w_s = Vector3::new(
            g.dphi_rad_m - g.dpsi_rad_m * sp,
            -g.dtheta_rad_m * cr - g.dpsi_rad_m * cp * sr,
            g.dtheta_rad_m * sr - g.dpsi_rad_m * cp * cr,
        );
        let mut w_nb_b = w_s * sd;
        let mut v = x * sd;
        let mut a = x * sdd + (x_psi * g.dpsi_rad_m + x_theta * g.dtheta_rad_m) * (sd * sd);
        let mut c = c_r;
        let mut vibrating = false;
        if let Some(vb) = self.vib.as_ref().and_then(|vb| vb.eval(t.base, t.off)) {
            c = c_r * vb.r;
            w_nb_b = vb.r.transpose() * w_nb_b + vb.w_b;
            v += vb.v_m_s;
            a += vb.a_m_s2;
            vibrating = true;
        }
        let pos = geo(p);
        let w_ie = earth::earth_rate_enu_rad_s(pos.lat_rad);
        let w_en = earth::transport_rate_enu_rad_s(&pos, &v);
        let f_n =
            a + (w_ie * 2.0 + w_en).cross(&v) - earth::gravity_enu_m_s2(pos.lat_rad, pos.height_m);
        let ct = c.transpose();
        let w_ib_b = w_nb_b + ct * (w_ie + w_en);
        let f_b = ct * f_n;
        // Curvature vector in body axes: d x_b / ds = w_s × e_x = (0, w_z, -w_y).
        let kappa_b = Vector3::new(0.0, w_s.z, -w_s.y);
        let mut wheel_rate_m_s = [0.0; MAX_WHEELS];
        for (i, r) in self.wheel_r.iter().enumerate() {
            wheel_rate_m_s[i] = sd * (1.0 - kappa_b.dot(r));
        }
        Kin {
            c,
            v,
            w_ib_b,
            f_b,
            s_m: sa.s_m(),
            euler,
            vibrating,
            wheel_rate_m_s,
        }
    }

    /// Integrates from (t_a, st) over `h_s`: returns the state at t_a + h_s
    /// and the true increments ∫ω_ib^b dt, ∫f^b dt over the interval.
    fn integrate(&self, t_a: f64, st: &State, h_s: f64) -> (State, Vector3<f64>, Vector3<f64>) {
        self.integrate_with(t_a, st, h_s, 1)
    }

    /// As `integrate` with the rule (GAUSS4, GAUSS8 in vibration) composed
    /// `m` times per smooth piece.
    /// Times are offsets from `t_a` (exact spacing); breakpoints b become
    /// offsets b - t_a (exact by Sterbenz, they are close to t_a).
    fn integrate_with(
        &self,
        t_a: f64,
        st: &State,
        h_s: f64,
        m: usize,
    ) -> (State, Vector3<f64>, Vector3<f64>) {
        let mut cur = *st;
        let mut dth = Vector3::zeros();
        let mut dv = Vector3::zeros();
        let mut bi = self.breaks_s.partition_point(|&b| b <= t_a);
        let mut a = 0.0;
        loop {
            let nb = self.breaks_s.get(bi).map(|&b| b - t_a).filter(|&o| o < h_s);
            let b = nb.unwrap_or(h_s);
            let (n, rule): (usize, &[(f64, f64)]) = match &self.vib {
                Some(v) if v.overlaps(t_a + a, t_a + b) => (
                    ((b - a) * std::f64::consts::TAU * vib::F_MAX_HZ / VIB_STEP_RAD).ceil()
                        as usize,
                    &GAUSS8,
                ),
                _ => (1, &GAUSS4),
            };
            let n = n.max(1);
            for j in 0..n {
                let pa = a + (b - a) * j as f64 / n as f64;
                let pb = if j + 1 == n {
                    b
                } else {
                    a + (b - a) * (j + 1) as f64 / n as f64
                };
                self.piece(t_a, pa, pb, &mut cur, &mut dth, &mut dv, rule, m);
            }
            match nb {
                Some(_) => {
                    a = b;
                    bi += 1;
                }
                None => break,
            }
        }
        (cur, dth, dv)
    }

    /// One smooth piece [base + oa, base + ob]: `rule` composed `m` times for
    /// the increments and wheels, one RK4 step for the position.
    #[allow(clippy::too_many_arguments)]
    fn piece(
        &self,
        base: f64,
        oa: f64,
        ob: f64,
        cur: &mut State,
        dth: &mut Vector3<f64>,
        dv: &mut Vector3<f64>,
        rule: &[(f64, f64)],
        m: usize,
    ) {
        let h = ob - oa;
        if h <= 0.0 {
            return;
        }
        let ta = Tm { base, off: oa };
        let va = self.velocity(ta);
        let p0 = cur.pos;
        let n_w = self.cfg.odometer_wheels;
        let mut dw = [0.0; MAX_WHEELS];
        let hs = h / m as f64;
        for j in 0..m {
            let a_j = oa + hs * j as f64;
            for &(x, w) in rule {
                let tau = Tm {
                    base,
                    off: a_j + 0.5 * hs * (1.0 + x),
                };
                let p = self.rk4(ta, &p0, &va, tau);
                let k = self.kin(tau, &p);
                let wh = 0.5 * hs * w;
                *dth += k.w_ib_b * wh;
                *dv += k.f_b * wh;
                for (d, r) in dw.iter_mut().zip(&k.wheel_rate_m_s).take(n_w) {
                    *d += r * wh;
                }
            }
        }
        cur.pos = self.rk4(ta, &p0, &va, Tm { base, off: ob });
        let sa = self.speed.eval_at(base, oa);
        let sb = self.speed.eval_at(base, ob);
        let ds = (sb.s0_m - sa.s0_m) + (sb.ds_m - sa.ds_m);
        let s_mid = self.speed.eval_at(base, 0.5 * (oa + ob)).s_m();
        let odo = &self.drawn.odometer;
        let stuck = odo
            .stuck
            .as_ref()
            .filter(|s| s_mid > s.start_m && s_mid < s.end_m)
            .map(|s| s.wheel);
        for (i, &dw_i) in dw.iter().enumerate().take(n_w) {
            cur.rolled_m[i] += dw_i;
            if stuck == Some(i) {
                continue;
            }
            let mut lost = 0.0;
            for sl in &odo.slips {
                if sl.wheel == i && s_mid > sl.start_m && s_mid < sl.end_m {
                    lost += sl.amount_m / (sl.end_m - sl.start_m) * ds;
                }
            }
            cur.counted_m[i] += (1.0 + odo.scale[i]) * (dw_i - lost).max(0.0);
        }
    }
}

/// Speed plan: launch rest, acceleration, cruise knots every 20-60 s, stalls
/// with excursions, final cruise and a 20 s stop exactly at the route end,
/// then 30 s rest.
fn plan_speed(
    cfg: &SimConfig,
    length_m: f64,
    t_dep_s: f64,
    r: &mut Rng,
) -> (SpeedProfile, Vec<StallRecord>) {
    let vm = cfg.mean_speed_m_s;
    let mut p = SpeedProfile::default();
    if t_dep_s > 0.0 {
        p.push(t_dep_s, 0.0);
    }
    p.push(20.0, vm + r.range(-0.5, 0.5));
    let mut stall_at: Vec<f64> = Vec::new();
    if length_m >= 1000.0 {
        let n = 2 + usize::from(r.chance(0.5));
        let lo = (0.15 * length_m).max(200.0);
        let hi = length_m - 400.0;
        for _ in 0..n {
            stall_at.push(r.range(lo, hi));
        }
        stall_at.sort_by(f64::total_cmp);
        stall_at.reverse(); // popped from the back
    }
    let mut stalls = Vec::new();
    loop {
        let (s, v) = (p.end_s_m(), p.end_v_m_s());
        let dur = r.range(20.0, 60.0);
        let v_next = vm + r.range(-0.5, 0.5);
        let d_c = dur * 0.5 * (v + v_next);
        if stall_at.last().is_some_and(|&x| x <= s + d_c) {
            stall_at.pop();
            p.push(15.0, 0.0);
            let stop_s = p.end_time_s();
            let stop_m = p.end_s_m();
            let hold = r.range(10.0, 120.0);
            p.push(hold, 0.0);
            let peak = r.range(6.0, 8.0);
            p.push(5.0, peak);
            p.push(10.0, vm + 0.35 * (peak - vm));
            p.push(20.0, vm + r.range(-0.2, 0.2));
            stalls.push(StallRecord {
                chainage_m: stop_m,
                stop_ns: s_to_ns(stop_s),
                duration_s: hold,
                excursion_peak_m_s: peak,
                excursion_start_m: stop_m,
                excursion_end_m: p.end_s_m(),
            });
            continue;
        }
        if s + d_c + 10.0 * v_next >= length_m {
            // Constant speed up to 10 v before the end, then a 20 s stop.
            let cruise_m = length_m - s - 10.0 * v;
            if cruise_m > 0.0 {
                let seg = speed::SpeedSeg {
                    t0_s: p.end_time_s(),
                    dur_s: cruise_m / v,
                    v0_m_s: v,
                    v1_m_s: v,
                    s0_m: s,
                };
                p.segs.push(seg);
            }
            p.push(20.0, 0.0);
            p.push(30.0, 0.0);
            break;
        }
        p.push(dur, v_next);
    }
    (p, stalls)
}

/// Launch points and markers with their drawn survey errors and pass times.
fn plan_markers(
    cfg: &SimConfig,
    length_m: f64,
    speed: &SpeedProfile,
    seed: u64,
) -> Result<Vec<MarkerRecord>> {
    let mut r = Rng::new(seed, Stream::Markers);
    let perfect = cfg.perfect;
    let mut list: Vec<(String, MarkerKind, f64)> = vec![
        ("LS".into(), MarkerKind::LaunchStart, 0.0),
        ("LE".into(), MarkerKind::LaunchEnd, cfg.launch_trap_m),
    ];
    let mut s = 0.0;
    let mut n = 0;
    loop {
        s += cfg.marker_spacing_m * r.range(0.9, 1.1);
        if s > length_m - 20.0 {
            break;
        }
        if s < cfg.launch_trap_m + 20.0 {
            continue;
        }
        n += 1;
        let control = r.chance(0.10);
        let (p, k) = if control {
            ("C", MarkerKind::Control)
        } else {
            ("M", MarkerKind::Marker)
        };
        list.push((format!("{p}{n:03}"), k, s));
    }
    let never = (n > 0).then(|| 2 + r.below(n));
    let mut out = Vec::with_capacity(list.len());
    for (i, (id, kind, chainage_m)) in list.into_iter().enumerate() {
        let launch = matches!(kind, MarkerKind::LaunchStart | MarkerKind::LaunchEnd);
        // Fixed draw order per marker: 3 DGPS, blunder (chance, dist, dir), jitter.
        let dgps = [r.gauss(0.10), r.gauss(0.10), r.gauss(0.15)];
        let blunder_draw = r.chance(0.02);
        let b_dist = r.range(5.0, 50.0);
        let b_dir = r.range(0.0, std::f64::consts::TAU);
        let jitter = r.gauss(0.05);
        let true_pass_s = if i == 0 {
            0.0
        } else {
            speed.time_at(chainage_m).ok_or_else(|| {
                anyhow::anyhow!("marker {id} at {chainage_m} m is beyond the route (internal)")
            })?
        };
        let never_passed = never == Some(i);
        let jitter_s = if perfect { 0.0 } else { jitter };
        let recorded = (i > 0 && !never_passed).then(|| s_to_ns(true_pass_s + jitter_s));
        out.push(MarkerRecord {
            id,
            kind,
            chainage_m,
            true_pass_ns: s_to_ns(true_pass_s),
            recorded_pass_ns: recorded,
            pass_jitter_s: jitter_s,
            dgps_error_enu_m: if perfect { [0.0; 3] } else { dgps },
            blunder_enu_m: (!perfect && !launch && blunder_draw).then(|| {
                let (s, c) = b_dir.sin_cos();
                [b_dist * s, b_dist * c, 0.0]
            }),
            never_passed,
            true_latitude_deg: None,
            true_longitude_deg: None,
            true_height_m: None,
        });
    }
    Ok(out)
}
