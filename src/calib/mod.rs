//! IMU calibration on a rough single-axis stand (mission brief, "Methods
//! around the navigation"; seed paper, Fig. 1): three rotation cycles about a
//! horizontal table axis, each with a different IMU axis roughly along it.
//! The stand gives no angle or rate; only the IMU's readings, the latitude and
//! the invariants are used: |f| = g and, at rest, |ω| = Ω and f̂·ω = Ω sin φ
//! (the angle between gravity and the Earth rate).
//!
//! # Model (the simulator's, `sim::errors`)
//! measured = (I + E) true + bias (per increment: `(I + E) Δ + b Δt`), with
//! E = diag(scale) + misalignment (off-diagonal), per triad. A common rotation
//! of both triads is invisible to invariants, so the calibrated body frame is
//! fixed by a convention: x along the accelerometer x sensing axis, y in the
//! plane of accelerometer x and y, i.e. the accelerometer E is lower
//! triangular (its upper off-diagonal entries are 0 by definition).
//! [`in_calibration_frame`] re-expresses an injected model in that frame
//! (M_a = L R, an LQ decomposition; M_g' = M_g Rᵀ).
//!
//! # Method
//! 1. Rests ("pauses") are found by the gyro rate (< [`CalibConfig::rest_rate_rad_s`]
//!    for ≥ `min_pause_s`); the last `window_s` of each (minus `trim_s` at both
//!    ends) gives the mean specific force and angular rate and their standard
//!    errors from the samples' own scatter.
//! 2. Between consecutive pauses the raw gyro increments are integrated into
//!    ΔC = Ĉ(t_b) (Ĉ(t_a) = I) with the sensitivities A = ∫Ĉ W(ω̃) dt,
//!    B = ∫Ĉ dt of the attitude error to E and b (ε̇ = δω − ω × ε, so
//!    ε(t_b) = ΔCᵀ ∫ Ĉ δω dt; Titterton & Weston §11.2 style error model).
//! 3. Cycles: runs of ≥ `min_rotations` consecutive segments about one body
//!    axis (the direction of Σ Δθ); one each about x, y and z is required, and
//!    the axis must be within `max_axis_tilt_deg` of the horizontal (|â·f̂|).
//! 4. Accelerometers: Gauss–Newton on |(I + E_a)⁻¹(f̃ − b_a)| = g over all
//!    pauses (9 parameters, E_a lower triangular).
//! 5. Gyros, one linear least squares in x = (vec E_g, b_g) (12): per segment
//!    f̂ⱼ₊₁ − p̂ = −[p̂×] ΔCᵀ ((A − W(ωⱼ)Δt) vec E + (B − IΔt) b), with
//!    p = ΔCᵀ exp([ωⱼΔt×]) f̂ⱼ (the Earth turned by ωⱼΔt meanwhile); per pause
//!    f̂·ω − Ω sin φ = f̂ᵀ(W(ω) vec E + b) and |ω|² − Ω² = 2ωᵀ(W(ω) vec E + b).
//! 6. Each group's weights are scaled by its a-posteriori variance factor
//!    (χ²/dof, when above 1): the covariance is checked against the scatter.
//!    Bias sigmas get the bias instability (run-to-run) added in quadrature.
//!    The gyro covariance gets the accelerometer fit's, propagated through the
//!    gravity directions (J P_a Jᵀ): without it the misalignments of the gyro
//!    axes that turn in the plane set by the estimated accelerometer terms
//!    (the z cycle's) came out 2-5σ off in 10 seeds.
//!
//! The CLI repeats 2-6 on the corrected increments once (relinearization) and
//! composes the two results.

use nalgebra::{Matrix2, Matrix3, Rotation3, SMatrix, SVector, Vector3};
use serde::{Deserialize, Serialize};

#[cfg(test)]
mod tests;

/// Format tag of CAL.json.
pub const FORMAT: &str = "pignav.calibration.v1";

/// Settings of the detection and of the fit.
#[derive(Clone, Debug, Serialize)]
pub struct CalibConfig {
    /// A sample is at rest below this gyro rate norm, rad/s.
    pub rest_rate_rad_s: f64,
    /// Shortest rest that counts as a pause, s.
    pub min_pause_s: f64,
    /// Dropped at each end of a rest (settling of the table), s.
    pub trim_s: f64,
    /// Longest averaging window at the end of a rest, s.
    pub window_s: f64,
    /// A segment counts as a rotation above this angle, rad.
    pub min_rotation_rad: f64,
    /// Segments of one cycle share their axis within this angle, rad.
    pub axis_tolerance_rad: f64,
    /// Rotations a cycle needs.
    pub min_rotations: usize,
    /// Largest angle between the table axis and the horizontal, deg.
    pub max_axis_tilt_deg: f64,
    /// Largest angle between the cycle's axis and its IMU axis, deg.
    pub max_axis_offset_deg: f64,
    /// Bias instability added to the bias sigmas (rad/s, m/s²): the datasheet class's
    /// Gauss–Markov sigmas (`sim::errors::gyro_spec`, `accel_spec`).
    pub gyro_bias_instability_rad_s: f64,
    pub accel_bias_instability_m_s2: f64,
}

impl Default for CalibConfig {
    fn default() -> Self {
        Self {
            rest_rate_rad_s: 0.2f64.to_radians(),
            min_pause_s: 10.0,
            trim_s: 2.0,
            window_s: 60.0,
            min_rotation_rad: 30f64.to_radians(),
            axis_tolerance_rad: 5f64.to_radians(),
            min_rotations: 4,
            max_axis_tilt_deg: 5.0,
            max_axis_offset_deg: 10.0,
            gyro_bias_instability_rad_s: 0.01 * crate::sim::errors::DEG_H_RAD_S,
            accel_bias_instability_m_s2: 20.0 * crate::sim::errors::UG_M_S2,
        }
    }
}

/// Where the stand is.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
pub struct Site {
    pub latitude_deg: f64,
    pub height_m: f64,
}

impl Site {
    pub fn gravity_m_s2(&self) -> f64 {
        crate::earth::gravity_enu_m_s2(self.latitude_deg.to_radians(), self.height_m).norm()
    }
}

// ---------------------------------------------------------------- error model

/// Error model of one triad: measured = m · true + bias.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TriadModel {
    pub m: Matrix3<f64>,
    pub bias: Vector3<f64>,
}

impl TriadModel {
    pub fn identity() -> Self {
        Self {
            m: Matrix3::identity(),
            bias: Vector3::zeros(),
        }
    }
    /// The model whose output is this one applied after `inner`
    /// (raw = self(inner(true))): m = m_s m_i, b = m_s b_i + b_s.
    pub fn compose(&self, inner: &TriadModel) -> TriadModel {
        TriadModel {
            m: self.m * inner.m,
            bias: self.m * inner.bias + self.bias,
        }
    }
}

/// The inverse model applied to increments: true = m⁻¹ (raw − b Δt).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuCorrection {
    pub gyro_k: Matrix3<f64>,
    pub gyro_bias_rad_s: Vector3<f64>,
    pub accel_k: Matrix3<f64>,
    pub accel_bias_m_s2: Vector3<f64>,
}

impl ImuCorrection {
    pub fn new(gyro: &TriadModel, accel: &TriadModel) -> Option<Self> {
        Some(Self {
            gyro_k: gyro.m.try_inverse()?,
            gyro_bias_rad_s: gyro.bias,
            accel_k: accel.m.try_inverse()?,
            accel_bias_m_s2: accel.bias,
        })
    }
    /// Corrected (Δθ rad, Δv m/s) of one increment of length dt_s.
    pub fn apply(
        &self,
        dtheta_rad: &Vector3<f64>,
        dv_m_s: &Vector3<f64>,
        dt_s: f64,
    ) -> (Vector3<f64>, Vector3<f64>) {
        (
            self.gyro_k * (dtheta_rad - self.gyro_bias_rad_s * dt_s),
            self.accel_k * (dv_m_s - self.accel_bias_m_s2 * dt_s),
        )
    }
}

/// An injected (case-frame) model re-expressed in the calibration frame:
/// M_a = L R (L lower triangular with a positive diagonal, R a rotation,
/// from the QR decomposition of M_aᵀ); returns (gyro', accel', R) with
/// M_g' = M_g Rᵀ, M_a' = L, the biases unchanged (they live in sensor space).
pub fn in_calibration_frame(
    gyro: &TriadModel,
    accel: &TriadModel,
) -> (TriadModel, TriadModel, Matrix3<f64>) {
    let qr = accel.m.transpose().qr();
    let (mut q, mut r) = (qr.q(), qr.r());
    for i in 0..3 {
        if r[(i, i)] < 0.0 {
            for k in 0..3 {
                q[(k, i)] = -q[(k, i)];
                r[(i, k)] = -r[(i, k)];
            }
        }
    }
    // Mᵀ = Q R_qr → M = R_qrᵀ Qᵀ: L = R_qrᵀ, rotation = Qᵀ.
    let rot = q.transpose();
    (
        TriadModel {
            m: gyro.m * rot.transpose(),
            bias: gyro.bias,
        },
        TriadModel {
            m: r.transpose(),
            bias: accel.bias,
        },
        rot,
    )
}

// ---------------------------------------------------------------- detection

/// A rest of the IMU (from pass 1).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Rest {
    pub start_ns: u64,
    pub end_ns: u64,
}

/// Pass 1: finds the rests longer than `min_pause_s`.
pub struct RestDetector {
    cfg: CalibConfig,
    cur: Option<Rest>,
    rests: Vec<Rest>,
    pub samples: u64,
}

/// More pauses than this is not a stand run (bounded memory).
pub const MAX_PAUSES: usize = 100_000;

impl RestDetector {
    pub fn new(cfg: &CalibConfig) -> Self {
        Self {
            cfg: cfg.clone(),
            cur: None,
            rests: Vec::new(),
            samples: 0,
        }
    }
    /// One increment ending at `t_ns` over `dt_s`.
    pub fn push(&mut self, t_ns: u64, dt_s: f64, dtheta_rad: &Vector3<f64>) {
        self.samples += 1;
        let start_ns = t_ns.saturating_sub((dt_s * 1e9).round() as u64);
        if dtheta_rad.norm() < self.cfg.rest_rate_rad_s * dt_s {
            match &mut self.cur {
                Some(r) => r.end_ns = t_ns,
                None => {
                    self.cur = Some(Rest {
                        start_ns,
                        end_ns: t_ns,
                    })
                }
            }
        } else {
            self.close();
        }
    }
    fn close(&mut self) {
        if let Some(r) = self.cur.take()
            && (r.end_ns - r.start_ns) as f64 * 1e-9 >= self.cfg.min_pause_s
            && self.rests.len() < MAX_PAUSES
        {
            self.rests.push(r);
        }
    }
    /// The averaging windows: the last `window_s` of each rest, `trim_s` inside
    /// both ends.
    pub fn finish(mut self) -> Vec<Rest> {
        self.close();
        let trim = (self.cfg.trim_s * 1e9) as u64;
        let win = (self.cfg.window_s * 1e9) as u64;
        self.rests
            .iter()
            .map(|r| {
                let end_ns = r.end_ns - trim;
                Rest {
                    start_ns: (r.start_ns + trim).max(end_ns.saturating_sub(win)),
                    end_ns,
                }
            })
            .collect()
    }
}

/// Mean readings of one pause.
#[derive(Clone, Copy, Debug)]
pub struct Pause {
    pub start_ns: u64,
    pub end_ns: u64,
    pub samples: u64,
    pub rate_rad_s: Vector3<f64>,
    pub force_m_s2: Vector3<f64>,
    /// Standard errors of the means (per axis, from the samples' scatter).
    pub rate_sigma_rad_s: f64,
    pub force_sigma_m_s2: f64,
    /// Per-sample rate sigma × √dt: the angle random walk, rad/√s.
    pub arw_rad_sqrt_s: f64,
}

/// The gyro integration between two consecutive pauses.
#[derive(Clone, Copy, Debug)]
pub struct Segment {
    pub from: usize,
    pub dt_s: f64,
    pub dcm: Matrix3<f64>,
    pub a: SMatrix<f64, 3, 9>,
    pub b: Matrix3<f64>,
    /// Σ Δθ: for a fixed-axis rotation, the axis times the signed angle.
    pub angle_sum_rad: Vector3<f64>,
}

/// W(ω): (E ω)ᵢ = Σⱼ Eᵢⱼ ωⱼ = W(ω) vec E, vec row-major (k = 3i + j).
pub fn w_of(v: &Vector3<f64>) -> SMatrix<f64, 3, 9> {
    let mut w = SMatrix::<f64, 3, 9>::zeros();
    for i in 0..3 {
        for j in 0..3 {
            w[(i, 3 * i + j)] = v[j];
        }
    }
    w
}

#[derive(Default)]
struct Moments {
    n: u64,
    dt_s: f64,
    sum_w: Vector3<f64>,
    sum_w2: Vector3<f64>,
    sum_f: Vector3<f64>,
    sum_f2: Vector3<f64>,
}

/// Pass 2: pause means in the windows, segment integrals between them.
pub struct StandAccumulator {
    windows: Vec<Rest>,
    correction: Option<ImuCorrection>,
    i: usize,
    moments: Moments,
    pauses: Vec<Pause>,
    seg: Option<Segment>,
    segments: Vec<Segment>,
}

impl StandAccumulator {
    pub fn new(windows: Vec<Rest>, correction: Option<ImuCorrection>) -> Self {
        Self {
            windows,
            correction,
            i: 0,
            moments: Moments::default(),
            pauses: Vec::new(),
            seg: None,
            segments: Vec::new(),
        }
    }

    pub fn push(&mut self, t_ns: u64, dt_s: f64, dtheta_rad: &Vector3<f64>, dv_m_s: &Vector3<f64>) {
        let (dth, dv) = match &self.correction {
            Some(c) => c.apply(dtheta_rad, dv_m_s, dt_s),
            None => (*dtheta_rad, *dv_m_s),
        };
        let start_ns = t_ns.saturating_sub((dt_s * 1e9).round() as u64);
        while let Some(w) = self.windows.get(self.i) {
            if start_ns >= w.end_ns {
                self.close_pause();
                continue;
            }
            break;
        }
        let in_window = self
            .windows
            .get(self.i)
            .is_some_and(|w| start_ns >= w.start_ns && t_ns <= w.end_ns);
        if in_window {
            if let Some(s) = self.seg.take() {
                self.segments.push(s);
            }
            let m = &mut self.moments;
            let (w, f) = (dth / dt_s, dv / dt_s);
            m.n += 1;
            m.dt_s += dt_s;
            m.sum_w += w;
            m.sum_w2 += w.component_mul(&w);
            m.sum_f += f;
            m.sum_f2 += f.component_mul(&f);
        } else if let Some(s) = &mut self.seg {
            // Midpoint attitude for the sensitivities (second order).
            let half = s.dcm * Rotation3::new(dth * 0.5).into_inner();
            s.a += half * w_of(&dth);
            s.b += half * dt_s;
            s.dcm *= Rotation3::new(dth).into_inner();
            s.dt_s += dt_s;
            s.angle_sum_rad += dth;
        }
    }

    fn close_pause(&mut self) {
        let m = std::mem::take(&mut self.moments);
        let w = self.windows[self.i];
        self.i += 1;
        if m.n < 10 {
            return;
        }
        let n = m.n as f64;
        let mean_w = m.sum_w / n;
        let mean_f = m.sum_f / n;
        let var = |s2: &Vector3<f64>, mean: &Vector3<f64>| {
            ((s2 / n - mean.component_mul(mean)).sum() / 3.0).max(0.0) * n / (n - 1.0)
        };
        let (vw, vf) = (var(&m.sum_w2, &mean_w), var(&m.sum_f2, &mean_f));
        self.pauses.push(Pause {
            start_ns: w.start_ns,
            end_ns: w.end_ns,
            samples: m.n,
            rate_rad_s: mean_w,
            force_m_s2: mean_f,
            rate_sigma_rad_s: (vw / n).sqrt(),
            force_sigma_m_s2: (vf / n).sqrt(),
            arw_rad_sqrt_s: (vw * m.dt_s / n).sqrt(),
        });
        self.seg = Some(Segment {
            from: self.pauses.len() - 1,
            dt_s: 0.0,
            dcm: Matrix3::identity(),
            a: SMatrix::zeros(),
            b: Matrix3::zeros(),
            angle_sum_rad: Vector3::zeros(),
        });
    }

    pub fn finish(mut self) -> StandData {
        while self.i < self.windows.len() {
            self.close_pause();
        }
        StandData {
            pauses: self.pauses,
            segments: self.segments,
        }
    }
}

/// What the estimator needs from a stand run.
#[derive(Clone, Debug)]
pub struct StandData {
    pub pauses: Vec<Pause>,
    /// Segment k joins pause `from` and `from + 1`.
    pub segments: Vec<Segment>,
}

// ---------------------------------------------------------------- cycles

/// One detected rotation cycle.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Cycle {
    /// The IMU axis nearest the table axis: "x", "y" or "z".
    pub imu_axis: String,
    pub start_ns: u64,
    pub end_ns: u64,
    pub rotations: usize,
    pub pauses: usize,
    pub total_rotation_deg: f64,
    /// Table axis in the (raw) body frame.
    pub axis_body: [f64; 3],
    /// Angle of the table axis from the horizontal (mean over the pauses), deg.
    pub axis_tilt_deg: f64,
    /// Angle between the table axis and its IMU axis, deg.
    pub axis_offset_deg: f64,
    #[serde(skip)]
    pub segments: Vec<usize>,
}

/// Why a stand run cannot be calibrated.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CalibError {
    #[error(
        "no rotation cycle about the IMU {missing} axis ({found}): a stand calibration needs three cycles, each with a different IMU axis along the table axis"
    )]
    MissingCycle { missing: String, found: String },
    #[error(
        "the cycle about the IMU {axis} axis ({start_s:.0}-{end_s:.0} s) has its table axis {tilt_deg:.2} deg from the horizontal (at most {max_deg} deg): the stand's axis must be horizontal"
    )]
    AxisNotHorizontal {
        axis: String,
        start_s: f64,
        end_s: f64,
        tilt_deg: f64,
        max_deg: f64,
    },
    #[error(
        "the cycle at {start_s:.0}-{end_s:.0} s turns about an axis {offset_deg:.1} deg from the nearest IMU axis ({axis}; at most {max_deg} deg): mount an IMU axis along the table axis"
    )]
    AxisOffIMU {
        axis: String,
        start_s: f64,
        end_s: f64,
        offset_deg: f64,
        max_deg: f64,
    },
    #[error("{0}")]
    Fit(String),
}

const AXES: [&str; 3] = ["x", "y", "z"];

/// Groups the segments into cycles and checks them.
pub fn find_cycles(data: &StandData, cfg: &CalibConfig) -> Result<Vec<Cycle>, CalibError> {
    let mut groups: Vec<Vec<usize>> = Vec::new();
    let mut prev: Option<Vector3<f64>> = None;
    for (k, s) in data.segments.iter().enumerate() {
        let angle = s.angle_sum_rad.norm();
        if angle < cfg.min_rotation_rad {
            prev = None;
            continue;
        }
        let axis = s.angle_sum_rad / angle;
        let same = prev.is_some_and(|p: Vector3<f64>| {
            p.dot(&axis).abs() > cfg.axis_tolerance_rad.cos()
                && data.segments[k - 1].from + 1 == s.from
        });
        if same {
            groups.last_mut().expect("a group is open").push(k);
        } else {
            groups.push(vec![k]);
        }
        prev = Some(axis);
    }
    let mut cycles = Vec::new();
    for g in groups.into_iter().filter(|g| g.len() >= cfg.min_rotations) {
        let ref_axis = data.segments[g[0]].angle_sum_rad.normalize();
        let mut axis = Vector3::zeros();
        let mut total = 0.0;
        for &k in &g {
            let v = data.segments[k].angle_sum_rad;
            total += v.norm();
            axis += if v.dot(&ref_axis) >= 0.0 { v } else { -v };
        }
        let axis = axis.normalize();
        let i = axis.iamax();
        let axis = if axis[i] < 0.0 { -axis } else { axis };
        let first = data.segments[g[0]].from;
        let last = data.segments[*g.last().expect("non-empty")].from + 1;
        let tilt: f64 = (first..=last)
            .map(|p| {
                axis.dot(&data.pauses[p].force_m_s2.normalize())
                    .asin()
                    .abs()
            })
            .sum::<f64>()
            / (last - first + 1) as f64;
        let c = Cycle {
            imu_axis: AXES[i].to_string(),
            start_ns: data.pauses[first].start_ns,
            end_ns: data.pauses[last].end_ns,
            rotations: g.len(),
            pauses: last - first + 1,
            total_rotation_deg: total.to_degrees(),
            axis_body: [axis.x, axis.y, axis.z],
            axis_tilt_deg: tilt.to_degrees(),
            axis_offset_deg: axis[i].clamp(-1.0, 1.0).acos().to_degrees(),
            segments: g,
        };
        let (start_s, end_s) = (c.start_ns as f64 * 1e-9, c.end_ns as f64 * 1e-9);
        if c.axis_offset_deg > cfg.max_axis_offset_deg {
            return Err(CalibError::AxisOffIMU {
                axis: c.imu_axis,
                start_s,
                end_s,
                offset_deg: c.axis_offset_deg,
                max_deg: cfg.max_axis_offset_deg,
            });
        }
        if c.axis_tilt_deg > cfg.max_axis_tilt_deg {
            return Err(CalibError::AxisNotHorizontal {
                axis: c.imu_axis,
                start_s,
                end_s,
                tilt_deg: c.axis_tilt_deg,
                max_deg: cfg.max_axis_tilt_deg,
            });
        }
        cycles.push(c);
    }
    for a in AXES {
        if !cycles.iter().any(|c| c.imu_axis == a) {
            let found = if cycles.is_empty() {
                format!(
                    "found no cycle of {} or more rotations about one axis in {} pauses",
                    cfg.min_rotations,
                    data.pauses.len()
                )
            } else {
                format!(
                    "found {}",
                    cycles
                        .iter()
                        .map(|c| format!(
                            "{} rotations about {} at {:.0}-{:.0} s",
                            c.rotations,
                            c.imu_axis,
                            c.start_ns as f64 * 1e-9,
                            c.end_ns as f64 * 1e-9
                        ))
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            };
            return Err(CalibError::MissingCycle {
                missing: a.to_string(),
                found,
            });
        }
    }
    Ok(cycles)
}

// ---------------------------------------------------------------- estimation

/// Estimated errors of one triad with 1σ (forward model, calibration frame).
#[derive(Clone, Copy, Debug)]
pub struct TriadEstimate {
    pub model: TriadModel,
    pub bias_sigma: Vector3<f64>,
    /// 1σ of the entries of E = m − I.
    pub e_sigma: Matrix3<f64>,
}

/// Fit statistics.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct FitStats {
    pub pauses: usize,
    pub segments: usize,
    /// RMS of |f| − g, m/s².
    pub accel_rms_m_s2: f64,
    /// a-posteriori variance factors (χ²/dof) before the scaling.
    pub accel_chi2_dof: f64,
    pub gyro_segment_chi2_dof: f64,
    pub gyro_pause_chi2_dof: f64,
}

#[derive(Clone, Debug)]
pub struct Estimate {
    pub gyro: TriadEstimate,
    pub accel: TriadEstimate,
    pub cycles: Vec<Cycle>,
    pub fit: FitStats,
    /// Table-axis azimuth from gyrocompassing at the pauses, deg in [0, 180).
    pub axis_azimuth_deg: f64,
}

/// Accelerometer parameters: b (3), diagonal of E (3), E₁₀, E₂₀, E₂₁.
const ACC_OFF: [(usize, usize); 3] = [(1, 0), (2, 0), (2, 1)];

fn accel_model(p: &SVector<f64, 9>) -> TriadModel {
    let mut m = Matrix3::identity();
    for i in 0..3 {
        m[(i, i)] += p[3 + i];
    }
    for (k, &(i, j)) in ACC_OFF.iter().enumerate() {
        m[(i, j)] = p[6 + k];
    }
    TriadModel {
        m,
        bias: Vector3::new(p[0], p[1], p[2]),
    }
}

/// Unit gravity directions of the pauses through the accelerometer model `p`.
fn gravity_directions(pauses: &[Pause], p: &SVector<f64, 9>) -> Vec<Vector3<f64>> {
    let model = accel_model(p);
    let ai = model.m.try_inverse().unwrap_or_else(Matrix3::identity);
    pauses
        .iter()
        .map(|q| (ai * (q.force_m_s2 - model.bias)).normalize())
        .collect()
}

/// Gauss–Newton on |M⁻¹(f̃ − b)| = g: dr/db = −w, dr/dM_kl = −w_k y_l with
/// y = M⁻¹(f̃ − b), w = M⁻ᵀ ŷ.
fn fit_accel(pauses: &[Pause], g_m_s2: f64, cfg: &CalibConfig) -> Result<AccelFit, CalibError> {
    let mut p = SVector::<f64, 9>::zeros();
    let mut cov = SMatrix::<f64, 9, 9>::zeros();
    let (mut rms, mut chi2_dof) = (0.0, 0.0);
    for _ in 0..8 {
        let model = accel_model(&p);
        let mi = model
            .m
            .try_inverse()
            .ok_or_else(|| CalibError::Fit("accelerometer matrix singular".into()))?;
        let mut n = SMatrix::<f64, 9, 9>::zeros();
        let mut rhs = SVector::<f64, 9>::zeros();
        let (mut chi2, mut ss) = (0.0, 0.0);
        for q in pauses {
            let y = mi * (q.force_m_s2 - model.bias);
            let r = y.norm() - g_m_s2;
            let w = mi.transpose() * y.normalize();
            let mut h = SVector::<f64, 9>::zeros();
            for k in 0..3 {
                h[k] = -w[k];
                h[3 + k] = -w[k] * y[k];
            }
            for (k, &(i, j)) in ACC_OFF.iter().enumerate() {
                h[6 + k] = -w[i] * y[j];
            }
            let s2 = q.force_sigma_m_s2.max(SIGMA_FLOOR_M_S2).powi(2);
            n += h * h.transpose() / s2;
            rhs += h * (-r) / s2;
            chi2 += r * r / s2;
            ss += r * r;
        }
        let ni = n.try_inverse().ok_or_else(|| {
            CalibError::Fit(
                "the pauses do not cover enough orientations to separate the accelerometer errors"
                    .into(),
            )
        })?;
        p += ni * rhs;
        cov = ni;
        let dof = pauses.len().saturating_sub(9).max(1) as f64;
        chi2_dof = chi2 / dof;
        rms = (ss / pauses.len() as f64).sqrt();
    }
    let cov = cov * chi2_dof.max(1.0);
    let model = accel_model(&p);
    let mut e_sigma = Matrix3::zeros();
    for i in 0..3 {
        e_sigma[(i, i)] = cov[(3 + i, 3 + i)].sqrt();
    }
    for (k, &(i, j)) in ACC_OFF.iter().enumerate() {
        e_sigma[(i, j)] = cov[(6 + k, 6 + k)].sqrt();
    }
    let floor = cfg.accel_bias_instability_m_s2;
    let bias_sigma = Vector3::from_fn(|i, _| (cov[(i, i)] + floor * floor).sqrt());
    Ok(AccelFit {
        estimate: TriadEstimate {
            model,
            bias_sigma,
            e_sigma,
        },
        p,
        cov,
        rms,
        chi2_dof,
    })
}

/// The accelerometer fit: the estimate, its parameters and their covariance
/// (scaled by the a-posteriori factor, without the bias instability).
struct AccelFit {
    estimate: TriadEstimate,
    p: SVector<f64, 9>,
    cov: SMatrix<f64, 9, 9>,
    rms: f64,
    chi2_dof: f64,
}

type Row = SVector<f64, 12>;

/// Above this a-posteriori factor of the pause invariants the latitude is
/// wrong (a 1 deg error gives ~15 on a nominal run, 12 deg ~2000), not the
/// gyros: their biases are estimated whatever their size.
const MAX_PAUSE_CHI2_DOF: f64 = 100.0;

/// Noise floors of the weights (noiseless data would give infinite weights):
/// far below any real sensor (ARW alone is ~1e-6 rad per rotation), far
/// above f64 rounding of the accumulated sums.
const SIGMA_FLOOR_RAD: f64 = 1e-9;
const SIGMA_FLOOR_RAD_S: f64 = 1e-10;
const SIGMA_FLOOR_M_S2: f64 = 1e-9;

/// Gyro equations of a stand run: (row, residual, sigma, group 0 segment / 1 pause).
fn gyro_equations(
    data: &StandData,
    cycles: &[Cycle],
    f_unit: &[Vector3<f64>],
    accel_rms_m_s2: f64,
    site: &Site,
) -> Vec<(Row, f64, f64, usize)> {
    let omega = crate::earth::OMEGA_IE_RAD_S;
    let sin_lat = site.latitude_deg.to_radians().sin();
    let mut eqs = Vec::new();
    let g = site.gravity_m_s2();
    for c in cycles {
        for &k in &c.segments {
            let s = &data.segments[k];
            let (pa, pb) = (&data.pauses[s.from], &data.pauses[s.from + 1]);
            let earth = Rotation3::new(pa.rate_rad_s * s.dt_s).into_inner();
            let p = (s.dcm.transpose() * earth * f_unit[s.from]).normalize();
            let z = f_unit[s.from + 1] - p;
            let mut sens = SMatrix::<f64, 3, 12>::zeros();
            sens.fixed_view_mut::<3, 9>(0, 0)
                .copy_from(&(s.a - w_of(&pa.rate_rad_s) * s.dt_s));
            sens.fixed_view_mut::<3, 3>(0, 9)
                .copy_from(&(s.b - Matrix3::identity() * s.dt_s));
            let h = -p.cross_matrix() * s.dcm.transpose() * sens;
            // Accelerometer noise of both pause means and their instability
            // between pauses (the accelerometer fit's RMS residual: a bias
            // change of δ tilts f̂ by δ/g, differently after the rotation), the
            // angle random walk over the segment, the noise of ωⱼ (Earth rate).
            let arw = 0.5 * (pa.arw_rad_sqrt_s + pb.arw_rad_sqrt_s);
            let sigma = ((pa.force_sigma_m_s2.powi(2) + pb.force_sigma_m_s2.powi(2)) / (g * g)
                + 2.0 * (accel_rms_m_s2 / g).powi(2)
                + arw * arw * s.dt_s
                + (pa.rate_sigma_rad_s * s.dt_s).powi(2))
            .sqrt()
            .max(SIGMA_FLOOR_RAD);
            for i in 0..3 {
                eqs.push((h.row(i).transpose(), z[i], sigma, 0));
            }
        }
    }
    // Pause invariants, whitened (both rows see the same mean-rate noise).
    for (j, q) in data.pauses.iter().enumerate() {
        let w = q.rate_rad_s;
        let f = f_unit[j];
        let mut jac = SMatrix::<f64, 3, 12>::zeros();
        jac.fixed_view_mut::<3, 9>(0, 0).copy_from(&w_of(&w));
        jac.fixed_view_mut::<3, 3>(0, 9)
            .copy_from(&Matrix3::identity());
        let h1 = (f.transpose() * jac).transpose();
        let h2 = (w.transpose() * jac).transpose() * 2.0;
        let r1 = f.dot(&w) - omega * sin_lat;
        let r2 = w.norm_squared() - omega * omega;
        let s2 = q.rate_sigma_rad_s.max(SIGMA_FLOOR_RAD_S).powi(2);
        let cov = Matrix2::new(
            1.0,
            2.0 * f.dot(&w),
            2.0 * f.dot(&w),
            4.0 * w.norm_squared(),
        ) * s2;
        let Some(l) = cov.cholesky() else { continue };
        let li = l.l().try_inverse().expect("Cholesky factor is invertible");
        for i in 0..2 {
            let row = h1 * li[(i, 0)] + h2 * li[(i, 1)];
            let r = r1 * li[(i, 0)] + r2 * li[(i, 1)];
            eqs.push((row, r, 1.0, 1));
        }
    }
    eqs
}

fn solve_gyro(eqs: &[(Row, f64, f64, usize)]) -> Result<GyroFit, CalibError> {
    let mut scale = [1.0f64; 2];
    let mut factors = [0.0; 2];
    let mut result = None;
    for pass in 0..2 {
        let mut n = SMatrix::<f64, 12, 12>::zeros();
        let mut rhs = Row::zeros();
        for (h, z, s, g) in eqs {
            let s2 = (s * s * scale[*g]).max(1e-30);
            n += h * h.transpose() / s2;
            rhs += h * *z / s2;
        }
        let ni = n.try_inverse().ok_or_else(|| {
            CalibError::Fit("the rotations do not determine the gyro errors".into())
        })?;
        let x = ni * rhs;
        let mut chi2 = [0.0; 2];
        let mut m = [0usize; 2];
        for (h, z, s, g) in eqs {
            if h.norm() == 0.0 {
                continue;
            }
            let r = z - h.dot(&x);
            chi2[*g] += r * r / (s * s * scale[*g]);
            m[*g] += 1;
        }
        // Segment rows come three per segment, one of them degenerate.
        let m_eff = [m[0] as f64 * 2.0 / 3.0, m[1] as f64];
        let total: f64 = m_eff.iter().sum();
        for g in 0..2 {
            let dof = (m_eff[g] * (1.0 - 12.0 / total)).max(1.0);
            let f = chi2[g] / dof;
            if pass == 0 {
                factors[g] = f;
                scale[g] = f.max(1.0);
            }
        }
        result = Some((x, ni));
    }
    let (x, ni) = result.expect("two passes ran");
    Ok(GyroFit {
        x,
        cov: ni,
        factors,
    })
}

/// The gyro solution x = (vec E, b), its covariance, the group factors.
struct GyroFit {
    x: Row,
    cov: SMatrix<f64, 12, 12>,
    factors: [f64; 2],
}

fn gyro_estimate(x: &Row, ni: &SMatrix<f64, 12, 12>, cfg: &CalibConfig) -> TriadEstimate {
    let mut m = Matrix3::identity();
    let mut e_sigma = Matrix3::zeros();
    for i in 0..3 {
        for j in 0..3 {
            m[(i, j)] += x[3 * i + j];
            e_sigma[(i, j)] = ni[(3 * i + j, 3 * i + j)].sqrt();
        }
    }
    let floor = cfg.gyro_bias_instability_rad_s;
    TriadEstimate {
        model: TriadModel {
            m,
            bias: Vector3::new(x[9], x[10], x[11]),
        },
        bias_sigma: Vector3::from_fn(|i, _| (ni[(9 + i, 9 + i)] + floor * floor).sqrt()),
        e_sigma,
    }
}

/// Estimates both triads from one pass's data (errors left in the data by
/// any correction applied while accumulating).
pub fn estimate(data: &StandData, site: &Site, cfg: &CalibConfig) -> Result<Estimate, CalibError> {
    let cycles = find_cycles(data, cfg)?;
    let g = site.gravity_m_s2();
    let af = fit_accel(&data.pauses, g, cfg)?;
    let (accel, accel_rms, accel_chi2) = (af.estimate, af.rms, af.chi2_dof);
    let f_unit = gravity_directions(&data.pauses, &af.p);
    let eqs = gyro_equations(data, &cycles, &f_unit, accel_rms, site);
    let gf = solve_gyro(&eqs)?;
    let factors = gf.factors;
    // The gyro solution leans on the accelerometer's gravity directions (the
    // plane a cycle turns in): its covariance gets J P_a Jᵀ, J = ∂x_g/∂p_a by
    // central differences of ±1σ (the fit is linear in x_g, smooth in p_a).
    let mut j = SMatrix::<f64, 12, 9>::zeros();
    for k in 0..9 {
        let h = af.cov[(k, k)].sqrt();
        if h == 0.0 {
            continue;
        }
        let mut x_pm = [Row::zeros(); 2];
        for (sign, x) in [1.0, -1.0].iter().zip(x_pm.iter_mut()) {
            let mut p = af.p;
            p[k] += sign * h;
            let fu = gravity_directions(&data.pauses, &p);
            *x = solve_gyro(&gyro_equations(data, &cycles, &fu, accel_rms, site))?.x;
        }
        j.set_column(k, &((x_pm[0] - x_pm[1]) / (2.0 * h)));
    }
    let gyro = gyro_estimate(&gf.x, &(gf.cov + j * af.cov * j.transpose()), cfg);
    // Gyrocompassing of the table axis at each cycle's pauses (mod 180 deg).
    let gi = gyro.model.m.try_inverse().expect("near identity");
    let (mut cs, mut sn) = (0.0, 0.0);
    for c in &cycles {
        let a = Vector3::from(c.axis_body);
        let first = data.segments[c.segments[0]].from;
        for (up, q) in f_unit.iter().zip(&data.pauses).skip(first).take(c.pauses) {
            let up = *up;
            let w = gi * (q.rate_rad_s - gyro.model.bias);
            let north = (w - up * w.dot(&up)).normalize();
            let east = north.cross(&up);
            let az2 = 2.0 * a.dot(&east).atan2(a.dot(&north));
            cs += az2.cos();
            sn += az2.sin();
        }
    }
    let axis_azimuth_deg = (0.5 * sn.atan2(cs)).to_degrees().rem_euclid(180.0);
    let segments = cycles.iter().map(|c| c.segments.len()).sum();
    Ok(Estimate {
        gyro,
        accel,
        cycles,
        fit: FitStats {
            pauses: data.pauses.len(),
            segments,
            accel_rms_m_s2: accel_rms,
            accel_chi2_dof: accel_chi2,
            gyro_segment_chi2_dof: factors[0],
            gyro_pause_chi2_dof: factors[1],
        },
        axis_azimuth_deg,
    })
}

/// Refuses an estimate whose pause invariants do not fit (a wrong latitude);
/// meant for the final, relinearized pass (the first pass of a large-error
/// IMU carries its linearization error in these factors).
pub fn check_fit(e: &Estimate, site: &Site) -> Result<(), CalibError> {
    if e.fit.gyro_pause_chi2_dof > MAX_PAUSE_CHI2_DOF {
        return Err(CalibError::Fit(format!(
            "the Earth rate at the pauses does not fit latitude {} deg (chi2/dof {:.0}, about 1 expected): check --latitude-deg",
            site.latitude_deg, e.fit.gyro_pause_chi2_dof
        )));
    }
    Ok(())
}

// ---------------------------------------------------------------- CAL.json

/// One triad in CAL.json (forward model, calibration frame).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct TriadCalibration {
    /// "rad/s" (gyros) or "m/s^2" (accelerometers): the unit of `bias`.
    pub bias_unit: String,
    pub bias: [f64; 3],
    pub bias_sigma: [f64; 3],
    /// Scale factor errors (dimensionless; 1e-6 = 1 ppm).
    pub scale: [f64; 3],
    pub scale_sigma: [f64; 3],
    /// Off-diagonal E, rad, row-major, diagonal 0.
    pub misalignment_rad: [[f64; 3]; 3],
    pub misalignment_sigma_rad: [[f64; 3]; 3],
}

impl TriadCalibration {
    pub fn from_estimate(e: &TriadEstimate, unit: &str) -> Self {
        let mut mis = [[0.0; 3]; 3];
        let mut mis_s = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                if i != j {
                    mis[i][j] = e.model.m[(i, j)];
                    mis_s[i][j] = e.e_sigma[(i, j)];
                }
            }
        }
        Self {
            bias_unit: unit.to_string(),
            bias: e.model.bias.into(),
            bias_sigma: e.bias_sigma.into(),
            scale: [0, 1, 2].map(|i| e.model.m[(i, i)] - 1.0),
            scale_sigma: [0, 1, 2].map(|i| e.e_sigma[(i, i)]),
            misalignment_rad: mis,
            misalignment_sigma_rad: mis_s,
        }
    }

    /// Same layout from a model (sigmas 0): the injected values in the bench.
    pub fn from_model(m: &TriadModel, unit: &str) -> Self {
        Self::from_estimate(
            &TriadEstimate {
                model: *m,
                bias_sigma: Vector3::zeros(),
                e_sigma: Matrix3::zeros(),
            },
            unit,
        )
    }

    pub fn model(&self) -> TriadModel {
        let mut m = Matrix3::identity();
        for i in 0..3 {
            m[(i, i)] += self.scale[i];
            for j in 0..3 {
                if i != j {
                    m[(i, j)] = self.misalignment_rad[i][j];
                }
            }
        }
        TriadModel {
            m,
            bias: Vector3::from(self.bias),
        }
    }

    fn check(&self, what: &str) -> Result<(), String> {
        let all = self
            .bias
            .iter()
            .chain(&self.scale)
            .chain(self.misalignment_rad.iter().flatten());
        if all.clone().any(|v| !v.is_finite()) {
            return Err(format!("{what}: a parameter is not a finite number"));
        }
        if self.scale.iter().any(|s| s.abs() > 0.1)
            || self
                .misalignment_rad
                .iter()
                .flatten()
                .any(|m| m.abs() > 0.1)
        {
            return Err(format!(
                "{what}: a scale factor or misalignment exceeds 0.1 (not a calibration of this IMU class)"
            ));
        }
        Ok(())
    }
}

/// The stand run a calibration came from.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct StandRun {
    pub file: String,
    pub size_bytes: u64,
    /// FNV-1a 64 of the file's bytes, hex.
    pub fnv1a64: String,
    pub start_ns: u64,
    pub end_ns: u64,
    pub imu_samples: u64,
}

/// CAL.json (`pignav calibrate`), documented in the README.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Calibration {
    pub format: String,
    pub method: String,
    pub model: String,
    pub frame: String,
    pub pignav_version: String,
    pub stand_run: StandRun,
    pub site: Site,
    /// The approximate table-axis azimuth given (deg), if any.
    pub axis_azimuth_given_deg: Option<f64>,
    /// The table-axis azimuth found by gyrocompassing at the pauses (mod 180), deg.
    pub axis_azimuth_estimated_deg: f64,
    pub cycles: Vec<Cycle>,
    pub fit: FitStats,
    pub gyro: TriadCalibration,
    pub accel: TriadCalibration,
}

pub const METHOD: &str = "single-axis stand, invariants |f| = g, |w| = Omega, f.w = g Omega sin(lat); \
three rotation cycles; gyro scale and misalignment from the gravity direction carried across each \
rotation by the gyro integration; one relinearization";
pub const MODEL: &str = "measured increment = (I + diag(scale) + misalignment) * true increment + bias * dt; \
applied as true = (I + diag(scale) + misalignment)^-1 (measured - bias * dt)";
pub const FRAME: &str = "calibrated body frame: x along the accelerometer x sensing axis, y in the plane \
of the accelerometer x and y axes (accelerometer misalignment above the diagonal is 0 by definition)";

impl Calibration {
    /// Parses and checks a CAL.json text; errors say what is wrong.
    pub fn from_json(text: &str) -> Result<Self, String> {
        let v: serde_json::Value =
            serde_json::from_str(text).map_err(|e| format!("not JSON: {e}"))?;
        match v.get("format").and_then(|f| f.as_str()) {
            Some(FORMAT) => {}
            Some(other) => {
                return Err(format!(
                    "format `{other}` is not supported (this pignav reads {FORMAT})"
                ));
            }
            None => return Err(format!("no \"format\" key (expected \"{FORMAT}\")")),
        }
        let c: Calibration =
            serde_json::from_value(v).map_err(|e| format!("not a {FORMAT} file: {e}"))?;
        c.gyro.check("gyro")?;
        c.accel.check("accel")?;
        Ok(c)
    }

    pub fn correction(&self) -> ImuCorrection {
        ImuCorrection::new(&self.gyro.model(), &self.accel.model())
            .expect("check() bounds the matrices near identity")
    }
}
