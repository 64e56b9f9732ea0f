//! `pignav process`: three passes over the run, each a stage graph.
//!
//! ```text
//! pass 1  read /imu /odometer /marker_pass ──► align + forward filter ──► spill F
//! pass 2  read the same in reverse time   ──► backward filter, merge with F (read in reverse) ──► spill M
//! pass 3  M read in time order ──► /nav/* topics ──► OUT.mcap
//! copy    every input record ──► OUT.mcap (its own thread, from the start: beside passes 1 and 2, and the index scan if any; its walk checks every chunk)
//! ```
//! Memory does not grow with the run: the inputs stream by chunk, the forward
//! solution waits on disk for the backward pass, the merged solution for the
//! writer. `--aiding none` is free inertial (pass 1 only, covariance still
//! propagated so the sigmas are honest); `odometer` uses no markers; `full`
//! uses the odometer, zero velocity and the `marker` points of the survey.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use foxglove::messages::{GeoJson, LocationFix, Log, Pose, PoseInFrame, Timestamp};
use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use super::innovations::{InnovationLog, Measurement};
use super::{Emitter, Graph, Sink, Source, Stage};
use crate::align::launch::DEPARTURE_MARGIN_NS;
use crate::align::launch::{LaunchAlignment, LaunchPoint, align_launch};
use crate::align::trap::TrapBins;
use crate::earth::attitude::{Euler, euler_from_dcm, quat_from_dcm, quat_from_euler, wrap_pi};
use crate::earth::{Geodetic, ecef_to_enu_matrix, enu_from, geodetic_at_enu};
use crate::filter::ekf::{
    Direction, Ekf, FilterConfig, Gate, Innovation, OdometerMode, OdometerNoise,
};
use crate::filter::model::{SensorClass, backward_initial_variances, initial_variances};
use crate::ins::{ImuIncrement, NavState};
use crate::io::spill::{Spill, SpillReader, SpillWriter};
use crate::io::{IndexedMessages, McapWriter, Order, Summary, WriterOptions, ensure_distinct};
use crate::markers::{MarkerKind, Survey, SurveyMarker};
use crate::msg;
use crate::odometer::{Exclusion, OdoStep, WheelCombiner};
use crate::pipeline::input_spill::{InputSpill, InputSpillWriter, ReverseInputs};
use crate::pipeline::validate::{CheckConfig, Checked, NavCheck, Ticks};
use crate::progress::Progress;
use crate::report::evaluate::{Percentiles, SPACING_CLASSES_M};
use crate::smooth::{LeaveOneOut, leave_one_out, solution_p80, solution_p80_interval};

/// Which corrections the solution uses (contract §5).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Aiding {
    /// Odometer, zero velocity and markers, forward and backward, merged.
    Full,
    /// Odometer and zero velocity, no markers.
    Odometer,
    /// Free inertial navigation from the alignment.
    None,
}

impl Aiding {
    fn as_str(self) -> &'static str {
        match self {
            Aiding::Full => "full",
            Aiding::Odometer => "odometer",
            Aiding::None => "none",
        }
    }
}

#[derive(Clone, Debug)]
pub struct ProcessOptions {
    pub aiding: Aiding,
    /// The odometer as velocity (zIV) or as position (zIII).
    pub odometer: OdometerMode,
    /// `/nav/smoothed` and `/nav/pose` rate, Hz.
    pub rate_hz: f64,
    /// `/nav/fix` rate, Hz.
    pub fix_rate_hz: f64,
    /// Write `/nav/forward` and `/nav/backward` too.
    pub diagnostics: bool,
    /// Write `/nav/crossval` (the leave-one-out residual of every marker).
    pub cross_validate: bool,
    /// 1σ uncertainty of a recorded marker pass time, s.
    pub pass_time_sigma_s: f64,
    /// Chainage window of the innovation statistics, m.
    pub innovation_window_m: f64,
    /// Gate the markers (chi-square, leave-one-out backward); off only to
    /// see what an ungated blunder does (`--no-marker-gate`).
    pub marker_gate: bool,
    /// Leave out a slipping or stuck wheel; off only to see what one does
    /// (`--no-wheel-exclusion`).
    pub wheel_exclusion: bool,
    pub force: bool,
    pub quiet: bool,
    /// Inputs per batch and batches per channel of the stage graphs: tuning
    /// only, the output does not depend on them (tests/chunking.rs).
    pub batch: usize,
    pub channel_capacity: usize,
    /// `--calibration`: CAL.json's path and contents, applied to every /imu sample.
    pub calibration: Option<(PathBuf, crate::calib::Calibration)>,
}

impl Default for ProcessOptions {
    fn default() -> Self {
        Self {
            aiding: Aiding::Full,
            odometer: OdometerMode::Velocity,
            rate_hz: 10.0,
            fix_rate_hz: 1.0,
            diagnostics: false,
            cross_validate: false,
            pass_time_sigma_s: 0.05,
            innovation_window_m: super::innovations::WINDOW_M,
            marker_gate: true,
            wheel_exclusion: true,
            force: false,
            quiet: false,
            batch: BATCH,
            channel_capacity: CHANNEL_CAPACITY,
            calibration: None,
        }
    }
}

/// What `process` reports when it ends.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ProcessSummary {
    pub output: PathBuf,
    pub alignment: AlignmentReport,
    pub nav_epochs: u64,
    pub distance_m: f64,
    pub markers_used: usize,
    pub markers_rejected: usize,
    pub warnings: usize,
    /// Warnings about the input itself: damage (truncation, corrupt chunks)
    /// and faults (gaps, bad values, time faults) found while reading.
    pub input_faults: usize,
    /// Leave-one-out residuals by marker spacing class.
    pub crossval: Vec<CrossValClass>,
    /// Forward/backward separation of the run.
    pub quality: SeparationQuality,
    /// Episodes of an odometer wheel left out (the wheel combiner's, and the
    /// wheels' speed against the INS), forward pass.
    pub wheel_exclusions: usize,
    /// IMU gaps bridged on the wheels and their total length, s.
    pub imu_gaps_bridged: usize,
    pub imu_gap_s: f64,
    /// Innovation consistency per measurement type (/nav/innovations).
    pub innovations: Vec<super::innovations::Consistency>,
    /// Where the time went (`--stats`; never written to the output).
    pub timing: Vec<StageTiming>,
}

/// One stage of one pass (`--stats`): wall-clock seconds working and blocked
/// on a full output channel (back-pressure: the stage below is slower),
/// and the batches it sent on.
#[derive(Clone, Debug, serde::Serialize)]
pub struct StageTiming {
    pub pass: String,
    pub stage: String,
    pub items: u64,
    pub busy_s: f64,
    pub blocked_s: f64,
}

/// Leave-one-out residuals of the markers in one spacing class (the spacing
/// of a marker is the distance between its used neighbours, since the check
/// leaves it out): the accuracy of the solution where there is no truth.
#[derive(Clone, Debug, serde::Serialize)]
pub struct CrossValClass {
    pub max_spacing_m: f64,
    pub markers: usize,
    pub horizontal_m: Percentiles,
    pub vertical_m: Percentiles,
    /// The solution's own error at 80 %, estimated from the residuals with
    /// the measurement's noise taken out (`smooth::solution_p80`).
    pub solution_h80_m: f64,
    pub solution_v80_m: f64,
    /// Their 10-90 % intervals over resamples of this class's markers
    /// (`smooth::solution_p80_interval`): what one run's few markers allow;
    /// `None` under five markers.
    pub solution_h80_interval_m: Option<[f64; 2]>,
    pub solution_v80_interval_m: Option<[f64; 2]>,
}

/// The launch-trap alignment's result (issue 4; `launch` has the phases,
/// the gyrocompass and the express diagnostics).
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct AlignmentReport {
    pub window_start_ns: u64,
    pub window_end_ns: u64,
    pub window_s: f64,
    pub roll_deg: f64,
    pub pitch_deg: f64,
    pub heading_deg: f64,
    pub heading_source: String,
    pub launch: Option<Box<LaunchAlignment>>,
}

/// The default output path: `RUN.nav.mcap` beside `RUN.mcap`.
pub fn default_output(input: &Path) -> PathBuf {
    let stem = input
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    input.with_file_name(format!("{stem}.nav.mcap"))
}

// ---------------------------------------------------------------- inputs

/// Decoded navigation inputs, in the pass's order of time.
#[derive(Clone, Debug, PartialEq)]
pub(super) enum Input {
    Imu(ImuIncrement),
    Odometer { t_ns: u64, ticks: Ticks },
    Pass { t_ns: u64, id: String },
}

impl Input {
    pub(super) fn t_ns(&self) -> u64 {
        match self {
            Input::Imu(s) => s.t_ns,
            Input::Odometer { t_ns, .. } | Input::Pass { t_ns, .. } => *t_ns,
        }
    }
}

/// What the forward read leaves at the end of its stream: its finished
/// input spill (for the backward pass), every checked marker pass (time,
/// id; for pass 3), so neither reads the file again, and check-markers'
/// record (made on a stage of its own, [`ForwardReadWork`], off the read's
/// and the forward filter's threads).
#[derive(Default)]
struct ForwardRead {
    spill: Option<InputSpill>,
    passes: Vec<(u64, String)>,
    marker_passes: Option<MarkerPasses>,
}

/// The forward read's own work beside decoding (see [`ForwardRead`]): a
/// stage between the read and the forward filter that passes the batches
/// on unchanged. On the read's thread it made the read the forward pass's
/// bound (86 % of a core against the filter's 75 %; `perf` on the 114 km
/// run, BENCHMARKS.md).
struct ForwardReadWork {
    spill: Option<InputSpillWriter>,
    passes: Vec<(u64, String)>,
    /// check-markers' stream (None once it failed: `marker_check_error` says why).
    marker_check: Option<Box<crate::cmd::check_markers::Stream>>,
    marker_check_error: Option<String>,
    input: PathBuf,
    slot: ForwardReadSlot,
}

impl ForwardReadWork {
    fn feed(&mut self, input: &Input) {
        if let Some(st) = &mut self.marker_check {
            let fed = match input {
                Input::Imu(s) => {
                    st.imu(*s);
                    Ok(())
                }
                Input::Odometer { t_ns, ticks } => {
                    st.odometer(*t_ns, ticks, &|| format!("topic /odometer at t={t_ns} ns"))
                }
                Input::Pass { t_ns, id } => {
                    st.pass(*t_ns, id.clone());
                    Ok(())
                }
            };
            if let Err(e) = fed {
                self.marker_check = None;
                self.marker_check_error = Some(format!("{e:#}"));
            }
        }
        if let Input::Pass { t_ns, id } = input {
            self.passes.push((*t_ns, id.clone()));
        }
    }
}

impl Stage for ForwardReadWork {
    type In = Vec<Input>;
    type Out = Vec<Input>;

    fn process(&mut self, batch: Vec<Input>, out: &mut Emitter<Vec<Input>>) -> Result<()> {
        batch.iter().for_each(|i| self.feed(i));
        if let Some(w) = &mut self.spill {
            w.push(&batch)?;
        }
        out.emit(batch)?;
        Ok(())
    }

    fn finish(&mut self, _out: &mut Emitter<Vec<Input>>) -> Result<()> {
        let spill = self
            .spill
            .take()
            .map(InputSpillWriter::finish)
            .transpose()?;
        let marker_passes = Some(match self.marker_check.take() {
            Some(st) => st.finish(&self.input).map_err(|e| format!("{e:#}")),
            None => Err(self
                .marker_check_error
                .take()
                .unwrap_or_else(|| "not run".into())),
        });
        if let Ok(mut s) = self.slot.lock() {
            *s = ForwardRead {
                spill,
                passes: std::mem::take(&mut self.passes),
                marker_passes,
            };
        }
        Ok(())
    }
}

type ForwardReadSlot = Arc<Mutex<ForwardRead>>;

/// Inputs per batch (about 20 s of run at 200 Hz): every batch wakes the
/// next stage's thread, which costs on a virtual machine; 4096 instead of
/// 1024 ran the 114 km run 6 % faster (alternated, BENCHMARKS.md) for 12 MB
/// more peak memory, the same at 10 km and at 114 km.
const BATCH: usize = 4096;
/// Default capacity (batches) of the stage graph's channels.
const CHANNEL_CAPACITY: usize = 16;

/// zstd level of the output (the copied input is most of it). Level 1 instead
/// of the library's default 3: 5-15 % less CPU for the whole of `process`
/// (20 km: user 10.06 -> 8.5 s; 114 km: 45-46 -> 43-44 s, wall unchanged, the
/// copy runs beside the critical path) for a 2.5 % larger file; lz4 saved 18 %
/// for a 15 % larger file (BENCHMARKS.md, issue 7).
const OUTPUT_ZSTD_LEVEL: u32 = 1;

/// The check notes one stage leaves for another: (time ns, text).
type SharedNotes = Arc<Mutex<Vec<(u64, String)>>>;

/// Reads `/imu`, `/odometer` and `/marker_pass` in log-time order (or reverse),
/// decodes and checks them (`validate`: faulty samples are excluded here; the
/// forward check of `read_input_index` reported them).
struct InputSource {
    messages: IndexedMessages,
    check: NavCheck,
    /// Where the forward read leaves its check's notes (the input faults it
    /// excluded or repaired) at the end of the stream.
    notes: Option<SharedNotes>,
    batch: usize,
    correction: Option<crate::calib::ImuCorrection>,
    /// The message being decoded (its buffer reused for the next).
    slot: Option<crate::io::RawMessage>,
}

impl InputSource {
    /// The navigation topics of `input` in time order, checked, in batches
    /// of [`BATCH`], uncorrected, with no notes kept.
    fn forward(input: &Path, index: &InputIndex) -> Result<Self> {
        Ok(Self {
            messages: IndexedMessages::open_with_summary(
                input,
                &index.summary,
                &["/imu", "/odometer", "/marker_pass"],
                None,
                Order::Forward,
            )?,
            check: NavCheck::new(index.check),
            notes: None,
            batch: BATCH,
            correction: None,
            slot: None,
        })
    }
}

impl Source for InputSource {
    type Out = Vec<Input>;
    fn produce(&mut self, out: &mut Emitter<Vec<Input>>) -> Result<bool> {
        let mut batch = Vec::with_capacity(self.batch);
        let mut more = true;
        while batch.len() < self.batch {
            let Some(m) = self.messages.next_message_into(&mut self.slot)? else {
                more = false;
                break;
            };
            match self.check.check(m) {
                Some(Checked::Imu {
                    t_ns,
                    dt_s,
                    dtheta_rad,
                    dv_m_s,
                }) => {
                    let (dtheta_rad, dv_m_s) = match &self.correction {
                        Some(c) => c.apply(&dtheta_rad, &dv_m_s, dt_s),
                        None => (dtheta_rad, dv_m_s),
                    };
                    batch.push(Input::Imu(ImuIncrement {
                        t_ns,
                        dt_s,
                        dtheta_rad,
                        dv_m_s,
                    }))
                }
                Some(Checked::Odometer { t_ns, ticks }) => {
                    batch.push(Input::Odometer { t_ns, ticks })
                }
                Some(Checked::Pass { t_ns, id }) => batch.push(Input::Pass { t_ns, id }),
                None => {}
            }
        }
        if !batch.is_empty() {
            out.emit(batch)?;
        }
        if !more && let Some(n) = self.notes.take() {
            let check = std::mem::replace(&mut self.check, NavCheck::new(Default::default()));
            if let Ok(mut v) = n.lock() {
                *v = check.finish();
            }
        }
        Ok(more)
    }
}

/// The backward pass's inputs: the forward read's spill, in reverse
/// (`input_spill`), one block per batch.
struct SpilledInputs {
    inputs: ReverseInputs,
}

impl Source for SpilledInputs {
    type Out = Vec<Input>;
    fn produce(&mut self, out: &mut Emitter<Vec<Input>>) -> Result<bool> {
        crate::interrupt::check()?;
        let mut batch = Vec::new();
        let more = self.inputs.next_block(&mut batch)?;
        if more {
            out.emit(batch)?;
        }
        Ok(more)
    }
}

// ---------------------------------------------------------------- alignment

/// Launch-trap alignment (`align::launch`): bins the samples at rest and
/// waits for the first odometer motion.
struct TrapAligner {
    bins: Box<TrapBins>,
    first_ticks: Option<Vec<i64>>,
    /// A run without `/odometer` (free inertial): departure from the IMU.
    motion: Option<Box<crate::align::trap::MotionDetector>>,
    /// The samples of the last `DEPARTURE_MARGIN_NS`, not yet in `bins`.
    recent: VecDeque<ImuIncrement>,
    launch_start: Geodetic,
    at: LaunchPoint,
}

struct Departure {
    start: NavState,
    pending: Vec<ImuIncrement>,
    report: AlignmentReport,
}

impl TrapAligner {
    fn imu(&mut self, s: ImuIncrement) {
        let t = s.t_ns;
        self.recent.push_back(s);
        while self
            .recent
            .front()
            .is_some_and(|f| f.t_ns + DEPARTURE_MARGIN_NS < t)
        {
            if let Some(f) = self.recent.pop_front() {
                self.bins.add(&f);
            }
        }
    }

    /// Returns the departure once the odometer first changes.
    fn odometer(&mut self, t_move_ns: u64, ticks: &[i64]) -> Result<Option<Departure>> {
        match &self.first_ticks {
            None => {
                self.first_ticks = Some(ticks.to_vec());
                return Ok(None);
            }
            Some(f) if f.as_slice() == ticks => return Ok(None),
            Some(_) => {}
        }
        self.depart(t_move_ns).map(Some)
    }

    /// Aligns for a departure (first motion) at `t_move_ns`.
    fn depart(&mut self, t_move_ns: u64) -> Result<Departure> {
        // Align on the quiet interval ending DEPARTURE_MARGIN_NS before the first
        // motion, while the tool surely stood still; start there with zero velocity.
        let t0 = t_move_ns.saturating_sub(DEPARTURE_MARGIN_NS);
        while self.recent.front().is_some_and(|s| s.t_ns <= t0) {
            if let Some(s) = self.recent.pop_front() {
                self.bins.add(&s);
            }
        }
        let bins = std::mem::take(&mut *self.bins).finish();
        let class = crate::align::fine::ImuClass::datasheet();
        let la = align_launch(
            &bins,
            &self.at,
            &class,
            &crate::align::trap::DetectConfig::for_class(&class),
        )
        .with_context(|| {
            format!("no IMU samples before departure at t={t_move_ns} ns: cannot align")
        })?;
        let e = Euler {
            heading_rad: la.heading_rad,
            pitch_rad: la.pitch_rad,
            roll_rad: la.roll_rad,
        };
        let t_start = self
            .recent
            .front()
            .map(|s| s.t_ns.saturating_sub((s.dt_s * 1e9).round() as u64))
            .unwrap_or(t0);
        Ok(Departure {
            start: NavState {
                t_ns: t_start,
                pos: self.launch_start,
                vel_enu_m_s: Vector3::zeros(),
                att: quat_from_euler(&e),
            },
            pending: self.recent.drain(..).collect(),
            report: AlignmentReport {
                window_start_ns: la.window_start_ns,
                window_end_ns: la.window_end_ns,
                window_s: la.window_s,
                roll_deg: e.roll_rad.to_degrees(),
                pitch_deg: e.pitch_rad.to_degrees(),
                heading_deg: e.heading_rad.to_degrees(),
                heading_source: la.heading_source.clone(),
                launch: Some(Box::new(la)),
            },
        })
    }
}

// ---------------------------------------------------------------- records

/// One navigation solution at an epoch, as spilled: geodetic position (rad,
/// m), ENU velocity, body-to-ENU quaternion (x, y, z, w), chainage, 1σ of
/// E/N/U position (m) and of heading/pitch/roll (rad), and a flag for
/// whether the sigmas are known.
const POINT: usize = 18;
/// Where the chainage is in a point.
const POINT_DISTANCE: usize = 10;

#[derive(Clone, Copy, Debug)]
struct NavPoint {
    state: NavState,
    distance_m: f64,
    pos_sigma_m: Vector3<f64>,
    att_sigma_rad: Vector3<f64>,
}

impl NavPoint {
    fn write(&self, out: &mut [f64]) {
        let s = &self.state;
        let q = s.att.quaternion();
        out[..POINT].copy_from_slice(&[
            s.pos.lat_rad,
            s.pos.lon_rad,
            s.pos.height_m,
            s.vel_enu_m_s.x,
            s.vel_enu_m_s.y,
            s.vel_enu_m_s.z,
            q.i,
            q.j,
            q.k,
            q.w,
            self.distance_m,
            self.pos_sigma_m.x,
            self.pos_sigma_m.y,
            self.pos_sigma_m.z,
            self.att_sigma_rad.x,
            self.att_sigma_rad.y,
            self.att_sigma_rad.z,
            1.0,
        ]);
    }

    fn read(t_ns: u64, r: &[f64]) -> Self {
        NavPoint {
            state: NavState {
                t_ns,
                pos: Geodetic {
                    lat_rad: r[0],
                    lon_rad: r[1],
                    height_m: r[2],
                },
                vel_enu_m_s: Vector3::new(r[3], r[4], r[5]),
                att: UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                    r[9], r[6], r[7], r[8],
                )),
            },
            distance_m: r[POINT_DISTANCE],
            pos_sigma_m: Vector3::new(r[11], r[12], r[13]),
            att_sigma_rad: Vector3::new(r[14], r[15], r[16]),
        }
    }
}

use crate::smooth::{Cov9, CovM, MERGE_STATES, MergeInput, merge};

/// Upper triangle of the merge's covariance ([`CovM`]).
const COV_M: usize = MERGE_STATES * (MERGE_STATES + 1) / 2;
/// Forward record: time bits, the point, the upper triangle of the merged
/// states' covariance, and the odometer scale error estimate.
const FWD: usize = 1 + POINT + COV_M + 1;
/// Merged record: time bits, then smoothed, forward and backward points.
const MERGED: usize = 1 + 3 * POINT;

fn cov_write(p: &CovM, out: &mut [f64]) {
    let mut k = 0;
    for i in 0..MERGE_STATES {
        for j in i..MERGE_STATES {
            out[k] = p[(i, j)];
            k += 1;
        }
    }
}

fn cov_read(r: &[f64]) -> CovM {
    let mut p = CovM::zeros();
    let mut k = 0;
    for i in 0..MERGE_STATES {
        for j in i..MERGE_STATES {
            p[(i, j)] = r[k];
            p[(j, i)] = r[k];
            k += 1;
        }
    }
    p
}

/// Heading, pitch, roll 1σ (rad) from the φ covariance: heading about Up;
/// pitch and roll about the body y and x axes.
fn attitude_sigmas(p_phi: &Matrix3<f64>, c_bn: &Matrix3<f64>) -> Vector3<f64> {
    let pb = c_bn.transpose() * p_phi * c_bn;
    Vector3::new(p_phi[(2, 2)].sqrt(), pb[(1, 1)].sqrt(), pb[(0, 0)].sqrt())
}

fn point_from(state: NavState, p: &Cov9, distance_m: f64) -> NavPoint {
    NavPoint {
        state,
        distance_m,
        pos_sigma_m: Vector3::new(p[(0, 0)], p[(1, 1)], p[(2, 2)]).map(f64::sqrt),
        att_sigma_rad: attitude_sigmas(&p.fixed_view::<3, 3>(6, 6).into_owned(), &state.dcm()),
    }
}

// ---------------------------------------------------------------- odometer

/// Odometer window length, ns.
const ODO_WINDOW_NS: u64 = crate::odometer::WINDOW_NS;

/// Wheel distance from the pipe axis when the run does not give the pipe's
/// outer diameter, m (a 56" pipe: generous, it only widens the bend tolerance).
const DEFAULT_WHEEL_RADIUS_M: f64 = 0.71;

fn exclusion_event(e: &Exclusion, to_end: bool) -> Event {
    Event::warn(
        e.from_ns,
        if to_end {
            format!(
                "odometer wheel {} excluded from t={} ns to the end of the pass",
                e.wheel, e.from_ns
            )
        } else {
            format!(
                "odometer wheel {} excluded from t={} ns to t={} ns: it counted fewer ticks than the others (stuck or slipping)",
                e.wheel, e.from_ns, e.to_ns
            )
        },
    )
}

// ---------------------------------------------------------------- events and markers

#[derive(Clone, Debug)]
struct Event {
    t_ns: u64,
    level: i32,
    text: String,
}

impl Event {
    fn warn(t_ns: u64, text: String) -> Self {
        Self {
            t_ns,
            level: 3,
            text,
        }
    }
    fn info(t_ns: u64, text: String) -> Self {
        Self {
            t_ns,
            level: 2,
            text,
        }
    }
}

/// One filter's use of one marker pass.
#[derive(Clone, Debug)]
struct MarkerOutcome {
    id: String,
    /// Pass time, ns.
    t_ns: u64,
    direction: Direction,
    accepted: bool,
    /// This filter's own normalized innovation squared (3 dof).
    nis: f64,
    /// The filter's solution before it applied the pass: the navigation
    /// state, its odometer scale error estimate and their merge covariance.
    prior: Prior,
    /// Backward only: the leave-one-out check against the forward prior,
    /// which made the backward filter's gating decision.
    loo: Option<LeaveOneOut>,
}

/// One filter's solution before it applied a marker pass, for the
/// leave-one-out merge.
#[derive(Clone, Debug)]
struct Prior {
    state: NavState,
    odo_scale: f64,
    cov: CovM,
}

impl Prior {
    fn input(&self) -> MergeInput<'_> {
        MergeInput {
            state: &self.state,
            odo_scale: self.odo_scale,
            cov: &self.cov,
        }
    }
}

// ---------------------------------------------------------------- filter runner

/// Drives one filter over the inputs in its direction of time.
struct Runner {
    ekf: Ekf,
    aiding: Aiding,
    pending: Option<ImuIncrement>,
    odo: WheelCombiner,
    markers: BTreeMap<String, SurveyMarker>,
    pass_time_sigma_s: f64,
    ins_distance_m: f64,
    /// Body rotation (rad) accumulated since the last odometer window closed.
    turn_rad: f64,
    /// Odometer samples and marker passes waiting for the state to reach their
    /// time: within one timestamp the file order (and so the reverse order)
    /// may put them before the IMU sample of that time.
    deferred: VecDeque<Input>,
    outcomes: Vec<MarkerOutcome>,
    /// Backward only: the forward filter's priors at each pass, keyed by
    /// marker id and pass time, for the leave-one-out gate.
    forward_priors: BTreeMap<(String, u64), Prior>,
    events: Vec<Event>,
    /// NIS of the applied updates, by type and chainage window (/nav/innovations).
    innovations: InnovationLog,
    /// An open episode of the odometer disagreeing with the INS (its
    /// along-track speed not applied): its first and last window times and
    /// the largest speed difference, m/s.
    odo_ins: Option<(u64, u64, f64)>,
    /// The INS's speed at the previous odometer window's close, m/s.
    odo_prev_speed_m_s: Option<f64>,
    /// Episodes of a wheel left out, by the wheel combiner or against the
    /// INS, ended so far (the quality summary).
    wheel_exclusions: usize,
    /// IMU gaps bridged and their total length, s (forward: the quality summary).
    imu_gaps: (usize, f64),
}

/// The event of an episode in which the wheels disagreed with the INS
/// (`Runner::odo_ins`), `to_end` when the pass ended inside it.
fn odo_ins_event((from_ns, to_ns, dv_m_s): (u64, u64, f64), to_end: bool) -> Event {
    let until = if to_end {
        "the end of the pass".to_string()
    } else {
        format!("t={to_ns} ns")
    };
    Event::warn(
        from_ns,
        format!(
            "odometer disagrees with the inertial solution from t={from_ns} ns to {until} (speeds up to {dv_m_s:.2} m/s apart: a stuck or sliding wheel with none to compare it with): its along-track speed was not used, the inertial solution carried the chainage"
        ),
    )
}

type MarkerPasses = std::result::Result<(Vec<crate::markers::check::PassObs>, u64), String>;

/// Odometer noise grows with the turn rate: in bends the wheels roll paths
/// that differ by ±κ·r and slip (issue: slips at induction bends), so within a
/// bend the inertial solution is trusted over the wheels. At a turn rate of
/// 0.3 rad/s and above (an induction bend at 2 m/s), 15 % of the path over
/// the `wheels` combined: a slip of up to 15 % on one of them moves their
/// mean by 15 %/n, and the bend tolerance of the wheel combiner keeps it
/// (5 % with three wheels; 10 % cost 0-0.02 m of H80 on the six-run check
/// that chose the non-holonomic noise; with one wheel the simulator's bend
/// slips reach 25 % of a short bend, and 5 % left the single-wheel run 2.6σ
/// off at each).
fn odometer_bend_sigma(ds_m: f64, turn_rad: f64, window_s: f64, wheels: usize) -> f64 {
    let rate = if window_s > 0.0 {
        turn_rad / window_s
    } else {
        0.0
    };
    ds_m * 0.05 * (3.0 / wheels.max(1) as f64) * (rate / 0.3).min(1.0)
}

/// The odometer's noise grows with the tool's acceleration: a wheel slips
/// when the tool speeds up hard (issue: slips at the speed excursions after
/// stalls, 1-2.6 m/s² out of a stall), the same over the seconds of the
/// slip; at 1 m/s² and above in full, in proportion below. With one wheel
/// there is no other to leave it out against, so the INS's own
/// accelerometers carry the along-track motion over those seconds: 15 % of
/// the path. With two or more the wheel combiner leaves a slipping one out,
/// but a slip below its tolerance passes into the mean (`hidden_slip_m`,
/// e.g. 1.2 % of the path at 1.6 m/s with three wheels): the σ of a uniform
/// draw up to it. Per 0.1 s window that was lost in the window's own noise;
/// over a 1 s along-track window the demo's 3.6 % slip on one of three
/// wheels out of a stall read 7σ (`tests/smoother.rs`). A flat 5 % with
/// three wheels, from 0.3 m/s² on, lost the 6000 m runs 0.02-0.06 m of H80
/// (BENCHMARKS.md, session 9).
fn odometer_slip_sigma(step: &OdoStep, accel_m_s2: f64) -> f64 {
    let a = accel_m_s2.min(1.0);
    if step.wheels > 1 {
        step.hidden_slip_m / 3f64.sqrt() * a
    } else {
        step.ds_m * 0.15 * a
    }
}

impl Runner {
    fn new(
        ekf: Ekf,
        aiding: Aiding,
        markers: BTreeMap<String, SurveyMarker>,
        pass_time_sigma_s: f64,
        meters_per_tick: f64,
        wheel_radius_m: f64,
    ) -> Self {
        Self {
            ekf,
            aiding,
            pending: None,
            odo: WheelCombiner::new(ODO_WINDOW_NS, meters_per_tick, wheel_radius_m),
            markers,
            pass_time_sigma_s,
            ins_distance_m: 0.0,
            turn_rad: 0.0,
            deferred: VecDeque::new(),
            outcomes: vec![],
            forward_priors: BTreeMap::new(),
            events: vec![],
            innovations: InnovationLog::default(),
            odo_ins: None,
            odo_prev_speed_m_s: None,
            wheel_exclusions: 0,
            imu_gaps: (0, 0.0),
        }
    }

    fn input_time(i: &Input) -> u64 {
        match i {
            Input::Imu(s) => s.t_ns,
            Input::Odometer { t_ns, .. } | Input::Pass { t_ns, .. } => *t_ns,
        }
    }

    /// Whether the state has reached time `t` in this pass's direction.
    fn reached(&self, t: u64) -> bool {
        match self.ekf.direction {
            Direction::Forward => self.ekf.state.t_ns >= t,
            Direction::Backward => self.ekf.state.t_ns <= t,
        }
    }

    /// Feeds one input in this pass's order of time.
    fn input(&mut self, input: Input) -> Result<bool> {
        match input {
            Input::Imu(s) => {
                let stepped = self.imu(s)?;
                self.flush_due(false)?;
                Ok(stepped)
            }
            other => {
                self.deferred.push_back(other);
                self.flush_due(false)?;
                Ok(false)
            }
        }
    }

    /// Applies the deferred measurements whose time the state has reached (all with `all`).
    fn flush_due(&mut self, all: bool) -> Result<()> {
        while let Some(front) = self.deferred.front() {
            if !all && !self.reached(Self::input_time(front)) {
                break;
            }
            match self.deferred.pop_front() {
                Some(Input::Odometer { t_ns, ticks }) => self.odometer(t_ns, &ticks)?,
                Some(Input::Pass { t_ns, id }) => self.pass(t_ns, &id)?,
                _ => {}
            }
        }
        Ok(())
    }

    /// Integrates one IMU sample; returns true when the state time advanced.
    fn imu(&mut self, cur: ImuIncrement) -> Result<bool> {
        let v0 = self.ekf.state.vel_enu_m_s.norm();
        let dt_ns = (cur.dt_s * 1e9).round() as u64;
        let stepped = match self.ekf.direction {
            Direction::Forward => {
                // An IMU gap (the sample starts after the state time): bridge it.
                let start_ns = cur.t_ns.saturating_sub(dt_ns);
                if start_ns > self.ekf.state.t_ns + dt_ns / 2 {
                    self.imu_gaps.0 += 1;
                    self.imu_gaps.1 += (start_ns - self.ekf.state.t_ns) as f64 * 1e-9;
                    self.bridge_to(start_ns)?;
                    self.pending = None;
                }
                self.ekf.propagate(self.pending.as_ref(), &cur)?;
                self.pending = Some(cur);
                true
            }
            Direction::Backward => {
                // Sample `later` is integrated once its predecessor `cur` is known.
                let mut stepped = false;
                if let Some(later) = self.pending
                    && later.t_ns == self.ekf.state.t_ns
                {
                    // Across a gap `cur` ends before `later` starts: no coning pair.
                    let contiguous = later.t_ns.saturating_sub(cur.t_ns)
                        <= (later.dt_s * 1e9).round() as u64 + dt_ns / 2;
                    self.ekf.propagate(contiguous.then_some(&cur), &later)?;
                    stepped = true;
                }
                // An IMU gap (the state time is after `cur` ends): bridge it.
                if self.ekf.state.t_ns > cur.t_ns + dt_ns / 2 && self.pending.is_some() {
                    self.bridge_to(cur.t_ns)?;
                }
                self.pending = Some(cur);
                stepped
            }
        };
        if stepped {
            self.ins_distance_m += 0.5 * (v0 + self.ekf.state.vel_enu_m_s.norm()) * cur.dt_s;
            // Turn relative to the Earth: remove the Earth rate (7e-5 rad/s) to first order.
            self.turn_rad += (cur.dtheta_rad.norm() - 7.3e-5 * cur.dt_s).max(0.0);
        }
        Ok(stepped)
    }

    /// Carries the state across an IMU gap to `t_ns`, stopping at every
    /// deferred odometer sample and marker pass inside the gap to apply it:
    /// the wheels, still counting, carry the along-track position.
    fn bridge_to(&mut self, t_ns: u64) -> Result<()> {
        while let Some(t) = self.deferred.front().map(Self::input_time) {
            let inside = match self.ekf.direction {
                Direction::Forward => t < t_ns,
                Direction::Backward => t > t_ns,
            };
            if !inside {
                break;
            }
            self.ekf.bridge(t)?;
            self.flush_due(false)?;
        }
        self.ekf.bridge(t_ns)
    }

    fn odometer(&mut self, t_ns: u64, ticks: &[i64]) -> Result<()> {
        let mut ended = vec![];
        let step = self.odo.feed(t_ns, ticks, self.turn_rad, &mut ended);
        self.wheel_exclusions += ended.len();
        self.events
            .extend(ended.iter().map(|e| exclusion_event(e, false)));
        let Some(step) = step else {
            return Ok(());
        };
        if self.aiding == Aiding::None {
            return Ok(());
        }
        let turn = std::mem::take(&mut self.turn_rad);
        let speed = self.ekf.state.vel_enu_m_s.norm();
        let accel_m_s2 = self
            .odo_prev_speed_m_s
            .replace(speed)
            .map_or(0.0, |v| (speed - v).abs() / (ODO_WINDOW_NS as f64 * 1e-9));
        let (t, d) = (self.ekf.state.t_ns, self.ekf.distance_m);
        // Per-component NIS ν²/S (E = 1 each for a consistent filter).
        let nis = |inn: &Innovation<3>, i: usize| inn.y[i].powi(2) / inn.s_diag[i];
        if step.still {
            if let Some(inn) = self.ekf.update_zero_velocity()? {
                if inn.accepted {
                    let sum = (0..3).map(|i| nis(&inn, i)).sum();
                    self.innovations
                        .add(Measurement::ZeroVelocity, t, d, sum, 3);
                } else {
                    self.innovations.add(
                        Measurement::NonHolonomic,
                        t,
                        d,
                        nis(&inn, 1) + nis(&inn, 2),
                        2,
                    );
                }
                self.note_odo_ins(t_ns, inn.accepted, inn.y[0].abs());
            }
        } else {
            let noise = OdometerNoise {
                quantization_m: step.quantization_sigma_m,
                path_m: step.geometry_sigma_m.hypot(odometer_bend_sigma(
                    step.ds_m,
                    turn,
                    ODO_WINDOW_NS as f64 * 1e-9,
                    step.wheels,
                )),
                slip_m: odometer_slip_sigma(&step, accel_m_s2),
            };
            if self.ekf.config().odometer == OdometerMode::Position {
                if let Some(n) = self.ekf.update_odometer_position(t_ns, step.ds_m, noise)? {
                    // The wheels' path applied again: a disagreement episode
                    // opened by a zero-velocity update ends here.
                    self.note_odo_ins(t_ns, true, 0.0);
                    let d = self.ekf.distance_m;
                    let m = Measurement::OdometerPosition;
                    self.innovations.add(m, t, d, n.position, 3);
                    if let Some(nhc) = n.non_holonomic {
                        self.innovations
                            .add(Measurement::NonHolonomic, t, d, nhc, 2);
                    }
                }
            } else if let Some(u) = self.ekf.update_odometer(step.ds_m, noise)? {
                let d = self.ekf.distance_m;
                if let Some(n) = u.along_nis() {
                    self.innovations
                        .add(Measurement::OdometerVelocity, t, d, n, 1);
                }
                let inn = u.inn;
                self.note_odo_ins(t_ns, inn.accepted, inn.y[0].abs());
                self.innovations.add(
                    Measurement::NonHolonomic,
                    t,
                    d,
                    nis(&inn, 1) + nis(&inn, 2),
                    2,
                );
            }
        }
        Ok(())
    }

    /// Opens, extends or closes (with its event) an episode of the wheels
    /// disagreeing with the INS, by whether the odometer update at `t_ns`
    /// had its along-track row `applied` (else `dv` m/s apart).
    fn note_odo_ins(&mut self, t_ns: u64, applied: bool, dv: f64) {
        if applied {
            if let Some(e) = self.odo_ins.take() {
                self.wheel_exclusions += 1;
                self.events.push(odo_ins_event(e, false));
            }
            return;
        }
        let e = self.odo_ins.get_or_insert((t_ns, t_ns, dv));
        e.0 = e.0.min(t_ns);
        e.1 = e.1.max(t_ns);
        e.2 = e.2.max(dv);
    }

    /// Closes the pass: the wheel exclusions and the odometer–INS
    /// disagreement still open at `t_ns` become events.
    fn finish_events(&mut self, t_ns: u64) {
        let open = self.odo.finish(t_ns);
        self.wheel_exclusions += open.len();
        self.events
            .extend(open.iter().map(|e| exclusion_event(e, true)));
        if let Some(e) = self.odo_ins.take() {
            self.wheel_exclusions += 1;
            self.events.push(odo_ins_event(e, true));
        }
    }

    fn pass(&mut self, t_ns: u64, id: &str) -> Result<()> {
        if self.aiding != Aiding::Full {
            return Ok(());
        }
        let Some(m) = self.markers.get(id) else {
            return Ok(());
        };
        let fix = Geodetic::from_deg(m.latitude_deg, m.longitude_deg, m.height_m);
        // Along-track: the pass-time uncertainty and the up-to-one-IMU-sample
        // offset between the pass time and the state time, at the current speed.
        let dt_state_s = t_ns.abs_diff(self.ekf.state.t_ns) as f64 * 1e-9;
        let along = self.ekf.state.vel_enu_m_s.norm()
            * (self.pass_time_sigma_s.powi(2) + dt_state_s.powi(2)).sqrt();
        let r = self.ekf.marker_noise(
            &Vector3::new(
                m.sigma_horizontal_m,
                m.sigma_horizontal_m,
                m.sigma_vertical_m,
            ),
            along,
        );
        let prior = Prior {
            cov: self.ekf.stepped_merge_covariance()?,
            state: self.ekf.state,
            odo_scale: self.ekf.odo_scale,
        };
        // Backward, the gate is the leave-one-out test against the forward
        // prediction: the two filters' solutions before either applied this
        // pass, merged. It uses everything but the marker itself, so it
        // stays sharp while the backward filter alone is still uncertain
        // (its heading is unknown until it has passed two markers) and it
        // cannot be fooled by one filter's drift.
        let loo = self
            .forward_priors
            .get(&(id.to_string(), t_ns))
            .and_then(|f| leave_one_out(&fix, &r, f.input(), prior.input()));
        let gate = match &loo {
            Some(l) => Gate::Decided(l.nis <= self.ekf.config().gate_chi2_3dof),
            None => self.ekf.marker_gate(),
        };
        let inn = self.ekf.update_position(&fix, &r, gate)?;
        if inn.accepted {
            self.innovations.add(
                Measurement::Marker,
                self.ekf.state.t_ns,
                self.ekf.distance_m,
                inn.nis,
                3,
            );
        }
        self.outcomes.push(MarkerOutcome {
            id: id.to_string(),
            t_ns,
            direction: self.ekf.direction,
            accepted: inn.accepted,
            nis: inn.nis,
            prior,
            loo,
        });
        Ok(())
    }

    /// The navigation point, the merged states' covariance and the
    /// odometer scale error estimate.
    fn point(&self) -> (NavPoint, CovM, f64) {
        let pm = self.ekf.merge_covariance();
        let p: Cov9 = pm.fixed_view::<9, 9>(0, 0).into_owned();
        let dist = if self.aiding == Aiding::None {
            self.ins_distance_m
        } else {
            self.ekf.distance_m
        };
        (point_from(self.ekf.state, &p, dist), pm, self.ekf.odo_scale)
    }
}

/// What the filter stages emit. The records are inline, not boxed: a box
/// per record, allocated on one thread and freed on the next, made the
/// allocator's arena locks contend (futex wake-ups were 1.3 % of the
/// backward filter's thread); a batch's vector is the one allocation that
/// crosses threads.
#[allow(clippy::large_enum_variant)]
enum PassOut {
    Fwd([f64; FWD]),
    /// A forward record and the backward point at its time, for [`MergeStage`].
    ToMerge(ToMerge),
    Merged([f64; MERGED]),
    Aligned(AlignmentReport),
    Done {
        runner: Box<Runner>,
    },
}

// ---------------------------------------------------------------- pass 1

enum FwdPhase {
    Trap(TrapAligner),
    Run(Box<Runner>),
    Finished,
}

struct ForwardStage {
    phase: FwdPhase,
    cfg: FilterConfig,
    aiding: Aiding,
    markers: BTreeMap<String, SurveyMarker>,
    pass_time_sigma_s: f64,
    meters_per_tick: f64,
    wheel_radius_m: f64,
    innovation_window_m: f64,
    wheel_exclusion: bool,
    period_ns: u64,
    next_ns: u64,
}

impl ForwardStage {
    fn emit_if_due(&mut self, outs: &mut Vec<PassOut>) {
        let FwdPhase::Run(r) = &self.phase else {
            return;
        };
        let t = r.ekf.state.t_ns;
        if t < self.next_ns {
            return;
        }
        self.next_ns = (t / self.period_ns + 1) * self.period_ns;
        let (pt, p, odo) = r.point();
        let mut rec = [0.0; FWD];
        rec[0] = f64::from_bits(t);
        pt.write(&mut rec[1..1 + POINT]);
        cov_write(&p, &mut rec[1 + POINT..1 + POINT + COV_M]);
        rec[1 + POINT + COV_M] = odo;
        outs.push(PassOut::Fwd(rec));
    }

    fn depart(&mut self, d: Departure, outs: &mut Vec<PassOut>) -> Result<()> {
        let class = &self.cfg.class;
        // Alignment-sized uncertainty: launch point survey (0.1/0.15 m), zero
        // velocity, tilt from the accelerometer bias class (bias/g), heading from
        // a 25 m baseline of two DGPS points (√2·0.1/25 rad ≈ 0.33°).
        let tilt = class.accel_bias_m_s2 / 9.81 * 1.5;
        let p0 = initial_variances(
            class,
            Vector3::new(0.1, 0.1, 0.15),
            0.001,
            Vector3::new(tilt, tilt, 0.4f64.to_radians()),
        );
        let ekf = Ekf::new(d.start, &p0, Direction::Forward, self.cfg.clone())
            .context("initial covariance is not positive definite")?;
        let mut runner = Box::new(Runner::new(
            ekf,
            self.aiding,
            std::mem::take(&mut self.markers),
            self.pass_time_sigma_s,
            self.meters_per_tick,
            self.wheel_radius_m,
        ));
        runner.innovations = InnovationLog::new(self.innovation_window_m);
        runner.odo.set_exclusion(self.wheel_exclusion);
        outs.push(PassOut::Aligned(d.report));
        for s in d.pending {
            runner.imu(s)?;
        }
        self.phase = FwdPhase::Run(runner);
        self.next_ns = 0;
        self.emit_if_due(outs);
        Ok(())
    }
}

impl Stage for ForwardStage {
    type In = Vec<Input>;
    type Out = Vec<PassOut>;

    fn process(&mut self, batch: Vec<Input>, out: &mut Emitter<Vec<PassOut>>) -> Result<()> {
        let mut outs = Vec::new();
        for input in batch {
            match &mut self.phase {
                FwdPhase::Trap(trap) => match input {
                    Input::Imu(s) => {
                        let moved = trap.motion.as_mut().and_then(|m| m.add(&s));
                        trap.imu(s);
                        if let Some(t_move) = moved {
                            let d = trap.depart(t_move)?;
                            self.depart(d, &mut outs)?;
                        }
                    }
                    Input::Odometer { t_ns, ticks } => {
                        if let Some(d) = trap.odometer(t_ns, &ticks)? {
                            self.depart(d, &mut outs)?;
                            if let FwdPhase::Run(r) = &mut self.phase {
                                r.input(Input::Odometer { t_ns, ticks })?;
                            }
                        }
                    }
                    Input::Pass { .. } => {}
                },
                FwdPhase::Run(r) => {
                    if r.input(input)? {
                        self.emit_if_due(&mut outs);
                    }
                }
                FwdPhase::Finished => {}
            }
        }
        if !outs.is_empty() {
            out.emit(outs)?;
        }
        Ok(())
    }

    fn finish(&mut self, out: &mut Emitter<Vec<PassOut>>) -> Result<()> {
        match std::mem::replace(&mut self.phase, FwdPhase::Finished) {
            FwdPhase::Trap(t) if t.motion.is_some() => {
                bail!(
                    "no /odometer, and the IMU shows no departure from the launch trap (a change of 1 mg or 0.03 deg/s after 60 s of quiet)"
                )
            }
            FwdPhase::Trap(t) if t.first_ticks.is_none() => {
                bail!(
                    "topic /odometer has no samples: departure from the launch trap cannot be found"
                )
            }
            FwdPhase::Trap(_) => {
                bail!("topic /odometer never changes: the tool never left the launch trap")
            }
            FwdPhase::Run(mut r) => {
                r.flush_due(true)?;
                let t = r.ekf.state.t_ns;
                r.finish_events(t);
                out.emit(vec![PassOut::Done { runner: r }])?;
            }
            FwdPhase::Finished => {}
        }
        Ok(())
    }
}

// ---------------------------------------------------------------- pass 2

struct BackwardStage {
    /// Taken by `finish`.
    runner: Option<Box<Runner>>,
    forward: SpillReader<FWD>,
    next_fwd: Option<[f64; FWD]>,
}

impl BackwardStage {
    /// Passes every forward record at the current backward state time on to
    /// the merge with the backward point there.
    fn merge_due(&mut self, outs: &mut Vec<PassOut>) -> Result<()> {
        let runner = self
            .runner
            .as_ref()
            .context("backward pass already finished")?;
        let t = runner.ekf.state.t_ns;
        while let Some(rec) = self.next_fwd.take() {
            let tf = rec[0].to_bits();
            if tf < t {
                self.next_fwd = Some(rec);
                break;
            }
            if tf == t {
                let (bpt, pb, odo_b) = runner.point();
                outs.push(PassOut::ToMerge(ToMerge {
                    fwd: rec,
                    bpt,
                    pb,
                    odo_b,
                }));
            }
            self.next_fwd = self.forward.next_record()?;
        }
        Ok(())
    }
}

/// A forward record and the backward point (its merged states' covariance
/// and odometer scale estimate) at its time.
struct ToMerge {
    fwd: [f64; FWD],
    bpt: NavPoint,
    pb: CovM,
    odo_b: f64,
}

impl ToMerge {
    /// The merged record: time, smoothed, forward and backward points (the
    /// backward one with the forward chainage).
    fn merged(&self) -> [f64; MERGED] {
        let rec = &self.fwd;
        let tf = rec[0].to_bits();
        let f = NavPoint::read(tf, &rec[1..1 + POINT]);
        let pf = cov_read(&rec[1 + POINT..1 + POINT + COV_M]);
        let odo_f = rec[1 + POINT + COV_M];
        let mut m = [0.0; MERGED];
        m[0] = rec[0];
        let smoothed = match merge(
            MergeInput {
                state: &f.state,
                odo_scale: odo_f,
                cov: &pf,
            },
            MergeInput {
                state: &self.bpt.state,
                odo_scale: self.odo_b,
                cov: &self.pb,
            },
        ) {
            Some((s, ps)) => point_from(s, &ps, f.distance_m),
            None => f,
        };
        smoothed.write(&mut m[1..1 + POINT]);
        f.write(&mut m[1 + POINT..1 + 2 * POINT]);
        NavPoint {
            distance_m: f.distance_m,
            ..self.bpt
        }
        .write(&mut m[1 + 2 * POINT..]);
        m
    }
}

/// The merge of the forward and backward solutions (`smooth::merge`), on a
/// stage of its own after the backward filter: on the filter's thread it
/// was a tenth of the backward pass, which bounds the run.
struct MergeStage;

impl Stage for MergeStage {
    type In = Vec<PassOut>;
    type Out = Vec<PassOut>;

    fn process(&mut self, mut batch: Vec<PassOut>, out: &mut Emitter<Vec<PassOut>>) -> Result<()> {
        for o in &mut batch {
            if let PassOut::ToMerge(t) = o {
                *o = PassOut::Merged(t.merged());
            }
        }
        out.emit(batch)?;
        Ok(())
    }
}

impl Stage for BackwardStage {
    type In = Vec<Input>;
    type Out = Vec<PassOut>;

    fn process(&mut self, batch: Vec<Input>, out: &mut Emitter<Vec<PassOut>>) -> Result<()> {
        let mut outs = Vec::new();
        if self.next_fwd.is_some() {
            self.merge_due(&mut outs)?;
        }
        for input in batch {
            let runner = self
                .runner
                .as_mut()
                .context("backward pass already finished")?;
            // Odometer samples and passes wait, as forward, until the state
            // has reached their time: across an IMU gap the bridge then stops
            // at each of them (the wheels carry the motion through the gap).
            if runner.input(input)? {
                self.merge_due(&mut outs)?;
            }
        }
        if !outs.is_empty() {
            out.emit(outs)?;
        }
        Ok(())
    }

    fn finish(&mut self, out: &mut Emitter<Vec<PassOut>>) -> Result<()> {
        let mut runner = self.runner.take().context("backward pass finished twice")?;
        runner.flush_due(true)?;
        let t = runner.ekf.state.t_ns;
        runner.finish_events(t);
        out.emit(vec![PassOut::Done { runner }])?;
        Ok(())
    }
}

// ---------------------------------------------------------------- spill sink

/// Writes the records of a pass to a spill and keeps the small results.
struct PassSink<const W: usize> {
    spill: SpillWriter<W>,
    alignment: Option<AlignmentReport>,
    done: Option<Box<Runner>>,
    progress: Progress,
    t0_ns: u64,
    t1_ns: u64,
    /// Chainage of the first record and route done since, km.
    first_km: Option<f64>,
    km: f64,
}

impl<const W: usize> Sink for PassSink<W> {
    type In = Vec<PassOut>;
    type Output = (Spill<W>, Option<AlignmentReport>, Option<Box<Runner>>);

    fn consume(&mut self, batch: Vec<PassOut>) -> Result<()> {
        for o in batch {
            let rec: &[f64] = match &o {
                PassOut::Fwd(r) => &r[..],
                PassOut::Merged(r) => &r[..],
                PassOut::ToMerge(_) => bail!("a backward record reached the spill unmerged"),
                PassOut::Aligned(a) => {
                    self.alignment = Some(a.clone());
                    continue;
                }
                PassOut::Done { .. } => {
                    if let PassOut::Done { runner } = o {
                        self.done = Some(runner);
                    }
                    continue;
                }
            };
            let arr: [f64; W] = rec.try_into().context("spill record of the wrong width")?;
            self.spill.push(&arr)?;
            // Route done, from the chainage of the records (for merged
            // records, the smoothed one's), in either direction.
            let d_km = arr[1 + POINT_DISTANCE] * 1e-3;
            self.km = (d_km - *self.first_km.get_or_insert(d_km)).abs();
            if self.spill.len().is_multiple_of(256) {
                let t = arr[0].to_bits();
                self.progress
                    .set_run(t.abs_diff(self.t0_ns) / 1_000_000_000, self.km);
            }
        }
        Ok(())
    }

    fn finish(self) -> Result<Self::Output> {
        let run_s = self.t1_ns.abs_diff(self.t0_ns) as f64 * 1e-9;
        let speed = run_s / self.progress.elapsed_s().max(1e-3);
        self.progress.finish(&format!(
            "{} epochs, {:.3} km, {:.0} s of run ({:.0}x real time)",
            self.spill.len(),
            self.km,
            run_s,
            speed
        ));
        Ok((self.spill.finish()?, self.alignment, self.done))
    }
}

// ---------------------------------------------------------------- pass 3: writing

fn timestamp(t_ns: u64) -> Timestamp {
    Timestamp::new((t_ns / 1_000_000_000) as u32, (t_ns % 1_000_000_000) as u32)
}

fn nav_msg(p: &NavPoint, with_sigma: bool) -> msg::NavState {
    let s = &p.state;
    let e = euler_from_dcm(&s.dcm());
    let q = s.att.quaternion();
    msg::NavState {
        timestamp_ns: s.t_ns,
        latitude_deg: s.pos.lat_rad.to_degrees(),
        longitude_deg: s.pos.lon_rad.to_degrees(),
        height_m: s.pos.height_m,
        velocity_enu: Some(s.vel_enu_m_s.into()),
        heading_deg: e.heading_rad.to_degrees().rem_euclid(360.0),
        pitch_deg: e.pitch_rad.to_degrees(),
        roll_deg: e.roll_rad.to_degrees(),
        orientation: Some(msg::Quaternion {
            x: q.i,
            y: q.j,
            z: q.k,
            w: q.w,
        }),
        distance_m: p.distance_m,
        position_sigma_enu: with_sigma.then(|| p.pos_sigma_m.into()),
        attitude_sigma_deg: with_sigma.then(|| p.att_sigma_rad.map(f64::to_degrees).into()),
    }
}

fn fv3(v: Vector3<f64>) -> foxglove::messages::Vector3 {
    foxglove::messages::Vector3 {
        x: v.x,
        y: v.y,
        z: v.z,
    }
}

fn json_str(s: &str) -> String {
    serde_json::Value::String(s.to_string()).to_string()
}

/// Runs `process` on `input` with the survey `survey_path`.
pub fn process(
    input: &Path,
    survey_path: &Path,
    output: Option<&Path>,
    opts: &ProcessOptions,
) -> Result<ProcessSummary> {
    if !(opts.rate_hz > 0.0 && opts.rate_hz <= 1000.0) {
        bail!("--rate-hz {} is outside (0, 1000]", opts.rate_hz);
    }
    if !(opts.innovation_window_m.is_finite() && opts.innovation_window_m >= 1.0) {
        bail!(
            "--innovation-window-m {} must be a finite number >= 1",
            opts.innovation_window_m
        );
    }
    let output = output
        .map(Path::to_path_buf)
        .unwrap_or_else(|| default_output(input));
    ensure_distinct(input, &output)?;
    if output.exists() && !opts.force {
        bail!("{} exists; pass --force to replace it", output.display());
    }
    let survey = Survey::read_path(survey_path)?;
    // An intact file's own summary is used from the start, unchecked: the
    // copy's walk checks every chunk meanwhile (as the index scan does), so
    // the scan's 4 s per 100 km leave the critical path. When that walk finds
    // damage, or the run fails and a scan then finds damage, the file's
    // summary did not describe its data: the run is made again on the scan's
    // index, which reports the damage. A file without a readable summary is
    // scanned first.
    let said = Said::default();
    if let Some(index) = file_summary_index(input) {
        match process_once(
            input,
            survey_path,
            &survey,
            &output,
            opts,
            Some(index),
            &said,
        ) {
            Ok(Attempt::Done(s)) => return Ok(*s),
            Ok(Attempt::Rescan) => {}
            Err(e)
                if crate::interrupt::pending()
                    || !crate::io::scan(input).is_ok_and(|s| !s.damage.is_empty()) =>
            {
                return Err(e);
            }
            Err(_) => {}
        }
        said.warn(&format!(
            "{}: the file has damage that its summary does not show; \
             processing again on an index of the intact chunks",
            input.display()
        ));
    }
    match process_once(input, survey_path, &survey, &output, opts, None, &said)? {
        Attempt::Done(s) => Ok(*s),
        Attempt::Rescan => bail!("{}: the index scan did not settle", input.display()),
    }
}

/// The warnings one [`process`] call has printed on stderr: a second
/// attempt (on the scan's index) repeats the first one's, and each is
/// printed once.
#[derive(Default)]
struct Said(Mutex<BTreeSet<String>>);

impl Said {
    /// Prints `pignav: warning: TEXT` unless this call printed it already.
    fn warn(&self, text: &str) {
        let new = self
            .0
            .lock()
            .map(|mut s| s.insert(text.to_string()))
            .unwrap_or(true);
        if new {
            eprintln!("pignav: warning: {text}");
        }
    }
}

/// One try of [`process`]: finished, or to be made again on the scan's index.
enum Attempt {
    Done(Box<ProcessSummary>),
    Rescan,
}

/// [`process`] on `unchecked`, the input's own summary (the copy's walk
/// checks the chunks meanwhile; damage it finds asks for a rescan), or on
/// the index of a scan made first.
fn process_once(
    input: &Path,
    survey_path: &Path,
    survey: &Survey,
    output: &Path,
    opts: &ProcessOptions,
    unchecked: Option<InputIndex>,
    said: &Said,
) -> Result<Attempt> {
    // The copy of every input record into the output (each chunk
    // decompressed to be checked, then written as it is) needs nothing from
    // the filters, so it starts first and runs beside the index scan (if
    // any) and passes 1 and 2; the /nav/* topics follow it in pass 3. The writer's calls, and so
    // the output bytes, are in the same order. Any early return below
    // cancels it and removes its temporary file.
    let mut copy = CopyThread::start(input, output)?;
    let check_by_copy = unchecked.is_some();
    let mut index = match unchecked {
        Some(i) => i,
        None => read_input_index(input, opts.quiet)?,
    };
    index.correction = opts.calibration.as_ref().map(|(_, c)| c.correction());
    if opts.aiding == Aiding::Full
        && index
            .summary
            .message_count_by_topic
            .get("/marker_pass")
            .is_none_or(|&n| n == 0)
    {
        let text = format!(
            "{}: topic /marker_pass has no messages: the solution uses the odometer only (no marker corrections)",
            input.display()
        );
        said.warn(&text);
        index
            .events
            .push(Event::warn(index.summary.message_start_time_ns, text));
    }
    let summary = &index.summary;
    let (launch_start, launch_end) = survey.launch_points(survey_path)?;
    // Free inertial (`--aiding none`) needs no odometer: departure then comes
    // from the IMU (`align::trap::MotionDetector`).
    let has_odometer = summary
        .message_count_by_topic
        .get("/odometer")
        .is_some_and(|n| *n > 0);
    crate::io::require_topics(input, summary, &["/imu"])?;
    if opts.aiding != Aiding::None {
        crate::io::require_topics(input, summary, &["/odometer"]).map_err(|e| {
            anyhow::anyhow!("{e} (a free-inertial solution, --aiding none, needs none)")
        })?;
    }
    let run_meta = crate::io::scan::metadata_of(input, summary, "pignav.run")?.unwrap_or_default();
    let meters_per_tick = if has_odometer {
        crate::io::meters_per_tick(input, &run_meta)?
    } else {
        // Unused without wheels: a positive stand-in when the metadata has none.
        crate::io::meters_per_tick(input, &run_meta).unwrap_or(0.003)
    };
    // The wheels run on the pipe wall: their distance from the axis is about
    // half the outer diameter (the wall's thickness is within the tolerance).
    let wheel_radius_m = match run_meta.get("pipe.outer_diameter_m") {
        Some(s) => s
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite() && *v > 0.0)
            .map(|d| 0.5 * d)
            .with_context(|| format!("{}: metadata pignav.run pipe.outer_diameter_m = `{s}` is not a positive number", input.display()))?,
        None => DEFAULT_WHEEL_RADIUS_M,
    };
    let out_dir = output
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
        .to_path_buf();
    let markers: BTreeMap<String, SurveyMarker> = survey
        .of_kind(MarkerKind::Marker)
        .map(|m| (m.id.clone(), m.clone()))
        .collect();
    let mut cfg = FilterConfig {
        class: SensorClass::default(),
        odometer: opts.odometer,
        // `--no-wheel-exclusion` keeps every wheel's reading, against the INS too.
        odometer_ins_gate: opts.wheel_exclusion,
        zupt_along_sigma_m_s: FilterConfig::creep_sigma(
            meters_per_tick,
            ODO_WINDOW_NS as f64 * 1e-9,
        ),
        ..FilterConfig::default()
    };
    if !opts.marker_gate {
        // Diagnostics only: every marker is applied, a blunder included.
        cfg.gate_chi2_3dof = f64::INFINITY;
    }
    let period_ns = (1e9 / opts.rate_hz).round() as u64;
    let (t_first, t_last) = (summary.message_start_time_ns, summary.message_end_time_ns);

    let timing = Mutex::new(Vec::new());
    // The forward read's check notes (the input faults it excluded or
    // repaired), reported with the input's other faults.
    let input_notes = Arc::new(Mutex::new(Vec::new()));
    let forward_read = ForwardReadSlot::default();
    let timed = |pass: &str, stage: &str, busy_s: f64| {
        if let Ok(mut v) = timing.lock() {
            v.push(StageTiming {
                pass: pass.into(),
                stage: stage.into(),
                items: 0,
                busy_s,
                blocked_s: 0.0,
            });
        }
    };
    std::thread::scope(|scope| {
        let passes = || -> Result<_> {
            // Pass 1: alignment and the forward filter.
            let fwd_stage = ForwardStage {
                phase: FwdPhase::Trap(TrapAligner {
                    bins: Box::default(),
                    first_ticks: None,
                    motion: (!has_odometer).then(Box::default),
                    recent: VecDeque::new(),
                    launch_start,
                    at: LaunchPoint::of_survey(survey, &launch_start, &launch_end),
                }),
                cfg: cfg.clone(),
                aiding: opts.aiding,
                markers: markers.clone(),
                pass_time_sigma_s: opts.pass_time_sigma_s,
                meters_per_tick,
                wheel_radius_m,
                innovation_window_m: opts.innovation_window_m,
                wheel_exclusion: opts.wheel_exclusion,
                period_ns,
                next_ns: 0,
            };
            let span = (t_first, t_last);
            // The backward pass reads the forward read's checked inputs back
            // from a spill (`input_spill`) instead of the file.
            let spill = match opts.aiding {
                Aiding::None => None,
                _ => Some(InputSpillWriter::create(&out_dir, "inputs")?),
            };
            let src = InputSource {
                notes: Some(Arc::clone(&input_notes)),
                batch: opts.batch.max(1),
                correction: index.correction,
                ..InputSource::forward(input, &index)?
            };
            let work = ForwardReadWork {
                spill,
                passes: Vec::new(),
                // check-markers' odometric record of the passes, fed the
                // same inputs as the forward filter.
                marker_check: Some(Box::new(crate::cmd::check_markers::Stream::new(
                    &launch_start,
                    crate::align::baseline_heading_rad(&launch_start, &launch_end),
                    meters_per_tick,
                    wheel_radius_m,
                ))),
                marker_check_error: None,
                input: input.to_path_buf(),
                slot: Arc::clone(&forward_read),
            };
            let (fwd_spill, alignment, fwd_done) = run_pass::<_, _, _, MergeStage, FWD>(
                src,
                Some(work),
                fwd_stage,
                None,
                "forward",
                &out_dir,
                "forward",
                false,
                span,
                opts,
                &timing,
            )?;
            let alignment = alignment.context("navigation never started")?;
            for w in alignment.launch.iter().flat_map(|l| &l.warnings) {
                said.warn(&format!("{}: {w}", input.display()));
            }
            let fwd_done = fwd_done.context("the forward pass ended without its final state")?;
            let t_start = alignment_start(&fwd_spill)?;

            // check-markers (the odometer against the survey, independent of
            // the filters) on the record the forward pass made, beside the
            // backward pass: the "suspicious" part of each marker's verdict.
            let marker_passes = forward_read
                .lock()
                .ok()
                .and_then(|mut s| s.marker_passes.take());
            let checker = scope.spawn(|| {
                let t_check = Instant::now();
                let check = match marker_passes {
                    Some(Ok((passes, departed_ns))) => {
                        let cfg = crate::markers::check::CheckConfig {
                            pass_time_sigma_s: opts.pass_time_sigma_s,
                            ..Default::default()
                        };
                        Ok(crate::markers::check::check_markers(
                            &passes,
                            survey,
                            &launch_start,
                            departed_ns,
                            &cfg,
                        ))
                    }
                    Some(Err(e)) => Err(e),
                    None => Err("not run".to_string()),
                };
                timed("check", "check-markers", t_check.elapsed().as_secs_f64());
                check
            });

            // Pass 2: the backward filter from the forward end state with "no prior
            // information" (mission brief), merged with the forward solution. Its
            // sensor-error estimates start from zero with the class's σ, not from
            // the forward filter's: the merge takes the two passes' errors as
            // independent, and the forward's estimates carried over made them
            // correlated (separation mean squares E/N 0.63/0.81 instead of
            // 0.76/0.91 on the 18 benchmark runs; BENCHMARKS.md, session 7).
            let (merged, bwd_done) = if opts.aiding == Aiding::None {
                (None, None)
            } else {
                let pb = backward_initial_variances(&cfg.class);
                let f = &fwd_done.ekf;
                let mut ekf = Ekf::new(f.state, &pb, Direction::Backward, cfg.clone())
                    .context("backward initial covariance is not positive definite")?;
                ekf.distance_m = fwd_done.ekf.distance_m;
                let mut runner = Box::new(Runner::new(
                    ekf,
                    opts.aiding,
                    markers.clone(),
                    opts.pass_time_sigma_s,
                    meters_per_tick,
                    wheel_radius_m,
                ));
                runner.innovations = InnovationLog::new(opts.innovation_window_m);
                runner.odo.set_exclusion(opts.wheel_exclusion);
                runner.forward_priors = fwd_done
                    .outcomes
                    .iter()
                    .map(|o| ((o.id.clone(), o.t_ns), o.prior.clone()))
                    .collect();
                let mut forward = fwd_spill.reader(true)?;
                let next_fwd = forward.next_record()?;
                let stage = BackwardStage {
                    runner: Some(runner),
                    forward,
                    next_fwd,
                };
                let end_ns = f.state.t_ns;
                let inputs = forward_read
                    .lock()
                    .ok()
                    .and_then(|mut s| s.spill.take())
                    .context("the forward pass left no input spill")?;
                let src = SpilledInputs {
                    inputs: inputs.reverse(t_start, end_ns + 1)?,
                };
                let (m, _, done) = run_pass::<_, ForwardReadWork, _, _, MERGED>(
                    src,
                    None,
                    stage,
                    Some(MergeStage),
                    "backward",
                    &out_dir,
                    "merged",
                    true,
                    span,
                    opts,
                    &timing,
                )?;
                (Some(m), done)
            };

            Ok((fwd_spill, alignment, fwd_done, merged, bwd_done, checker))
        };
        let navigated = passes();
        if navigated.is_err() {
            // Stop the copy: its writer is dropped and removes its temp file.
            copy.cancel();
        }
        let copied = copy.join();
        if let Ok((_, busy_s, _)) = &copied {
            timed("copy", "copy input records", *busy_s);
        }
        // On the file's own summary, the copy's walk is the check of every
        // chunk (see [`process`]); its warnings (messages out of time order)
        // come first, where the scan's would.
        let mut scanned_events = Vec::new();
        if let (true, Ok((_, _, scan))) = (check_by_copy, &copied) {
            if !scan.damage.is_empty() {
                return Ok(Attempt::Rescan);
            }
            if navigated.is_ok() {
                scanned_events = scan_events(input, scan, opts.quiet)?;
            }
        }
        let (fwd_spill, alignment, mut fwd_done, merged, bwd_done, checker) = navigated?;
        let notes = input_notes
            .lock()
            .map(|mut v| std::mem::take(&mut *v))
            .unwrap_or_default();
        if !notes.is_empty() {
            eprintln!(
                "pignav: warning: {}: {} input faults excluded or repaired (listed in /nav/events), the first: {}",
                input.display(),
                notes.len(),
                notes[0].1
            );
        }
        let mut input_events = scanned_events;
        input_events.extend(index.events.iter().cloned());
        input_events.extend(
            notes
                .into_iter()
                .map(|(t, text)| Event::warn(t, format!("{}: {text}", input.display()))),
        );
        let (writer, _, _) = copied?;
        // check-markers (the odometer against the survey, independent of the
        // filters) on the record the forward pass made: the "suspicious"
        // part of each marker's verdict.
        let checked = checker
            .join()
            .map_err(|_| anyhow::anyhow!("the marker check of {} panicked", input.display()))?;
        let check = match checked {
            Ok(c) => Some(c),
            // Free inertial without wheels: no markers are used, nothing to check.
            Err(_) if !has_odometer => None,
            Err(e) => {
                let text = format!(
                    "check-markers could not run ({e}): the marker verdicts rest on the gate alone"
                );
                eprintln!("pignav: warning: {text}");
                fwd_done.events.push(Event::warn(t_first, text));
                None
            }
        };

        // Pass 3: the output file.
        let t0 = Instant::now();
        let marker_passes = forward_read
            .lock()
            .map(|mut s| std::mem::take(&mut s.passes))
            .unwrap_or_default();
        let mut done = write_output(
            writer,
            check.as_ref(),
            input,
            summary,
            &input_events,
            &marker_passes,
            output,
            opts,
            survey,
            &alignment,
            &fwd_spill,
            merged.as_ref(),
            &fwd_done,
            bwd_done.as_deref(),
            launch_start,
            t_last,
        )?;
        timed(
            "write",
            "/nav/* topics and summary",
            t0.elapsed().as_secs_f64(),
        );
        done.timing = timing.lock().map(|v| v.clone()).unwrap_or_default();
        Ok(Attempt::Done(Box::new(done)))
    })
}

/// The physical floor of `process` (issue 7 item 4): one forward read of the
/// navigation topics with the same reader, decoding and checks as pass 1, and
/// nothing else. Returns the inputs decoded and the seconds of the index scan
/// and of the read.
pub fn decode_only(input: &Path, quiet: bool) -> Result<(u64, f64, f64)> {
    let t0 = Instant::now();
    let index = read_input_index(input, quiet)?;
    let scan_s = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let mut src = InputSource::forward(input, &index)?;
    let mut n = 0u64;
    while let Some(m) = src.messages.next_message_into(&mut src.slot)? {
        if src.check.check(m).is_some() {
            n += 1;
        }
    }
    Ok((n, scan_s, t1.elapsed().as_secs_f64()))
}

/// The copy of every input record into the output, on its own thread
/// (`process`'s first stage). Dropped before [`CopyThread::join`], it
/// cancels the copy and waits for it, so its writer removes the temporary
/// file.
struct CopyThread {
    cancel: Arc<AtomicBool>,
    handle: Option<std::thread::JoinHandle<Result<Copied>>>,
    input: PathBuf,
}

/// What the copy thread leaves: the writer with every input record, its
/// busy seconds, and its walk's scan of the input.
type Copied = (McapWriter, f64, crate::io::Scan);

impl CopyThread {
    fn start(input: &Path, output: &Path) -> Result<Self> {
        let cancel = Arc::new(AtomicBool::new(false));
        let (flag, src, dst) = (
            Arc::clone(&cancel),
            input.to_path_buf(),
            output.to_path_buf(),
        );
        let handle = std::thread::Builder::new()
            .name("pignav-copy".into())
            .spawn(move || -> Result<Copied> {
                let t0 = Instant::now();
                // An earlier output (`--force`) is replaced at the end: its
                // cached pages are dropped now, off the critical path.
                crate::io::drop_cached_pages(&dst);
                // The writer first: its compression thread, which pass 3
                // uses, keeps the normal scheduling class.
                let mut w = McapWriter::create_with(
                    &dst,
                    WriterOptions {
                        compression_level: OUTPUT_ZSTD_LEVEL,
                        ..WriterOptions::default()
                    },
                )?;
                lower_own_priority();
                let (_, scan) = crate::io::copy_recovering(&src, &mut w, &flag)?;
                // The copy is most of the output: its write-back starts now,
                // beside the backward pass, not in the final fsync.
                w.start_writeback();
                Ok((w, t0.elapsed().as_secs_f64(), scan))
            })
            .context("cannot start the copy thread")?;
        Ok(Self {
            cancel,
            handle: Some(handle),
            input: input.to_path_buf(),
        })
    }

    fn cancel(&self) {
        self.cancel.store(true, Ordering::Relaxed);
    }

    /// The writer with every input record copied, the copy's busy seconds
    /// and its scan of the input.
    fn join(&mut self) -> Result<Copied> {
        let handle = self.handle.take().context("the copy was already joined")?;
        handle
            .join()
            .map_err(|_| anyhow::anyhow!("the copy of {} panicked", self.input.display()))?
    }
}

/// Puts the calling thread in the idle scheduling class (SCHED_IDLE): the
/// copy is off the critical path, so it runs only on a core the readers and
/// filters leave idle. At nice 10 it still took a third of the CPU while the
/// forward pass kept both cores busy (the forward filter had 56 % of a core;
/// `perf` on the 114 km run, BENCHMARKS.md). Best effort: a failure changes
/// only the speed.
fn lower_own_priority() {
    #[cfg(target_os = "linux")]
    // SAFETY: gettid and sched_setscheduler take plain integers and a
    // pointer to a live sched_param; on Linux a thread id applies to that
    // thread alone.
    unsafe {
        let tid = libc::gettid();
        let param = libc::sched_param { sched_priority: 0 };
        let _ = libc::sched_setscheduler(tid, libc::SCHED_IDLE, &param);
    }
}

impl Drop for CopyThread {
    fn drop(&mut self) {
        if let Some(h) = self.handle.take() {
            self.cancel();
            let _ = h.join();
        }
    }
}

/// Reads the input's index: its own summary when intact, else one built by a
/// linear scan of the intact chunks (a truncated file, a corrupt chunk). Each
/// damage becomes a warning event (and a line on stderr) naming the file,
/// bytes and times.
fn read_input_index(input: &Path, quiet: bool) -> Result<InputIndex> {
    let scan = crate::io::scan(input)?;
    let events = scan_events(input, &scan, quiet)?;
    let summary = scan.summary;
    let meta = crate::io::scan::metadata_of(input, &summary, "pignav.run")?.unwrap_or_default();
    let check = CheckConfig::from_run_metadata(&meta);
    Ok(InputIndex {
        summary,
        events,
        check,
        correction: None,
    })
}

/// The input's own summary, unchecked, when it reads: `process` starts on it
/// while the copy's walk checks every chunk (see [`process`]). None for a
/// file without a readable summary (then the scan comes first).
fn file_summary_index(input: &Path) -> Option<InputIndex> {
    let summary = crate::io::read_summary(input).ok()?;
    let meta = crate::io::scan::metadata_of(input, &summary, "pignav.run").ok()?;
    Some(InputIndex {
        summary,
        events: Vec::new(),
        check: CheckConfig::from_run_metadata(&meta.unwrap_or_default()),
        correction: None,
    })
}

/// The warning events of a scan (damage, messages out of time order), each
/// damage also a line on stderr; a clock jump back is an error.
fn scan_events(input: &Path, scan: &crate::io::Scan, quiet: bool) -> Result<Vec<Event>> {
    let mut events = Vec::new();
    for d in &scan.damage {
        let text = d.describe(input);
        if !quiet || d.loses_data() {
            eprintln!("pignav: warning: {text}");
        }
        events.push(Event::warn(d.time_ns(), text));
    }
    for d in scan.largest_back.values() {
        // A step back of more than a second on a sensor topic is a clock
        // jump back: the two overlapping stretches cannot be told apart once
        // read in time order, so this is an error, not a guess.
        if matches!(d.topic.as_str(), "/imu" | "/odometer")
            && d.after_ns - d.log_time_ns > CLOCK_JUMP_BACK_NS
        {
            bail!(
                "{}: topic {} at t={} ns: the log time goes back {:.3} s (from t={} ns) in the file: \
                 a clock jump back; the overlapping times cannot be navigated",
                input.display(),
                d.topic,
                d.log_time_ns,
                (d.after_ns - d.log_time_ns) as f64 * 1e-9,
                d.after_ns
            );
        }
    }
    for d in &scan.disorder {
        events.push(Event::warn(
            d.log_time_ns,
            format!(
                "{}: topic {} at t={} ns: out of time order in the file (after t={} ns); read in time order",
                input.display(),
                d.topic,
                d.log_time_ns,
                d.after_ns
            ),
        ));
    }
    if scan.disorder_count > scan.disorder.len() as u64 {
        events.push(Event::warn(
            scan.summary.message_end_time_ns,
            format!(
                "{}: {} messages in all are out of time order in the file; read in time order",
                input.display(),
                scan.disorder_count
            ),
        ));
    }
    Ok(events)
}

/// A larger step back in time on a sensor topic, in file order, is a clock jump.
const CLOCK_JUMP_BACK_NS: u64 = 1_000_000_000;

/// The input's index, its damage and fault warnings, and the check settings.
struct InputIndex {
    summary: Summary,
    events: Vec<Event>,
    check: CheckConfig,
    /// `--calibration`, applied to every /imu sample as it is decoded.
    correction: Option<crate::calib::ImuCorrection>,
}

/// One pass: `src`'s inputs (the input file forward, or the forward read's
/// spill in reverse) through `tee` (if any: the forward read's side work),
/// `stage` and `post` (if any: the merge), its records spilled; returns the
/// spill and the pass's results.
#[allow(clippy::too_many_arguments)]
fn run_pass<Src, T, S, M, const W: usize>(
    src: Src,
    tee: Option<T>,
    stage: S,
    post: Option<M>,
    label: &str,
    out_dir: &Path,
    tag: &str,
    reverse: bool,
    (t_first, t_last): (u64, u64),
    opts: &ProcessOptions,
    timing: &Mutex<Vec<StageTiming>>,
) -> Result<(Spill<W>, Option<AlignmentReport>, Option<Box<Runner>>)>
where
    Src: Source<Out = Vec<Input>>,
    T: Stage<In = Vec<Input>, Out = Vec<Input>>,
    S: Stage<In = Vec<Input>, Out = Vec<PassOut>>,
    M: Stage<In = Vec<PassOut>, Out = Vec<PassOut>>,
{
    let mut g = Graph::new(opts.channel_capacity.max(1));
    let mut port = g.source("read", src);
    if let Some(t) = tee {
        port = g.stage("inputs", port, t);
    }
    let mut port = g.stage(label, port, stage);
    if let Some(m) = post {
        port = g.stage("merge", port, m);
    }
    let (t0_ns, t1_ns) = if reverse {
        (t_last, t_first)
    } else {
        (t_first, t_last)
    };
    let sink = PassSink::<W> {
        spill: SpillWriter::create(out_dir, tag)?,
        alignment: None,
        done: None,
        progress: Progress::new(
            label,
            (t_last - t_first) / 1_000_000_000,
            "s of run",
            opts.quiet,
        ),
        t0_ns,
        t1_ns,
        first_km: None,
        km: 0.0,
    };
    let (out, stats) = g.finish("spill", port, sink)?;
    if let Ok(mut v) = timing.lock() {
        v.extend(stats.into_iter().map(|s| StageTiming {
            pass: label.to_string(),
            stage: s.name,
            items: s.items_out,
            busy_s: s.busy.as_secs_f64(),
            blocked_s: s.blocked_on_send.as_secs_f64(),
        }));
    }
    Ok(out)
}

/// Time of the first forward record (the start of navigation).
fn alignment_start(spill: &Spill<FWD>) -> Result<u64> {
    let mut r = spill.reader(false)?;
    let first = r
        .next_record()?
        .context("the forward pass produced no epoch")?;
    Ok(first[0].to_bits())
}

#[allow(clippy::too_many_arguments)]
fn write_output(
    mut writer: McapWriter,
    check: Option<&crate::markers::check::CheckReport>,
    input: &Path,
    summary: &Summary,
    input_events: &[Event],
    marker_passes: &[(u64, String)],
    output: &Path,
    opts: &ProcessOptions,
    survey: &Survey,
    alignment: &AlignmentReport,
    fwd_spill: &Spill<FWD>,
    merged: Option<&Spill<MERGED>>,
    fwd_done: &Runner,
    bwd_done: Option<&Runner>,
    launch_start: Geodetic,
    t_end_ns: u64,
) -> Result<ProcessSummary> {
    let ch_smoothed = writer.channel::<msg::NavState>("/nav/smoothed")?;
    let ch_fix = writer.channel::<LocationFix>("/nav/fix")?;
    let ch_pose = writer.channel::<PoseInFrame>("/nav/pose")?;
    let run_meta = crate::io::scan::metadata_of(input, summary, "pignav.run")?;
    let mut curvature = super::curvature::CurvatureChannel::open(
        &mut writer,
        super::curvature::outer_diameter_of(run_meta.as_ref()),
    )?;
    let ch_tf = writer.channel::<foxglove::messages::FrameTransform>(super::viewer::TF_TOPIC)?;
    // /nav/separation: written whenever there is a backward filter.
    let ch_sep = if merged.is_some() {
        Some(writer.channel::<msg::Separation>("/nav/separation")?)
    } else {
        None
    };
    let mut sep_stats = SeparationStats::default();
    let ch_diag = if opts.diagnostics {
        Some((
            writer.channel::<msg::NavState>("/nav/forward")?,
            writer.channel::<msg::NavState>("/nav/backward")?,
        ))
    } else {
        None
    };
    let fix_period_ns = (1e9 / opts.fix_rate_hz).round() as u64;
    let with_sigma = true;
    // Marker passes (first pass of each id), sorted by time.
    let mut passes: BTreeMap<String, u64> = BTreeMap::new();
    // Wheel exclusions are the same episodes in both passes: report the forward ones.
    let mut events: Vec<Event> = fwd_done.events.clone();
    events.extend_from_slice(input_events);
    for (t_ns, id) in marker_passes {
        if survey.get(id).is_none() {
            events.push(Event::warn(
                *t_ns,
                format!("marker pass at t={t_ns} ns names `{id}`, which is not in the survey"),
            ));
        }
        passes.entry(id.clone()).or_insert(*t_ns);
    }
    let mut pass_queue: Vec<(u64, String)> =
        passes.iter().map(|(id, t)| (*t, id.clone())).collect();
    pass_queue.sort();
    let mut pass_positions: BTreeMap<String, NavPoint> = BTreeMap::new();
    let mut qi = 0;
    let mut route: Vec<(f64, f64)> = Vec::new();
    let mut last_route_dist = f64::NEG_INFINITY;
    let total_dist = fwd_done.ekf.distance_m.max(fwd_done.ins_distance_m);
    let route_step_m = (total_dist / 20_000.0).max(5.0);
    let mut next_fix = 0u64;
    let mut epochs = 0u64;
    let mut last_point: Option<NavPoint> = None;
    let r0 = ecef_to_enu_matrix(&launch_start);
    let mut emit = |p: &NavPoint,
                    diag: Option<(&NavPoint, &NavPoint)>,
                    writer: &mut McapWriter|
     -> Result<()> {
        let s = &p.state;
        let t = s.t_ns;
        let nav = nav_msg(p, with_sigma);
        writer.write(&ch_smoothed, t, &nav)?;
        curvature.push(writer, &nav)?;
        if let (Some((cf, cb)), Some((f, b))) = (&ch_diag, diag) {
            writer.write(cf, t, &nav_msg(f, true))?;
            writer.write(cb, t, &nav_msg(b, true))?;
        }
        if let (Some(ch), Some((f, b))) = (&ch_sep, diag) {
            let m = separation(f, b, p.distance_m);
            sep_stats.add(&m);
            writer.write(ch, t, &m)?;
        }
        let c = s.dcm();
        let q0 = quat_from_dcm(&(r0 * ecef_to_enu_matrix(&s.pos).transpose() * c));
        let qq = q0.quaternion();
        writer.write(
            &ch_pose,
            t,
            &PoseInFrame {
                timestamp: Some(timestamp(t)),
                frame_id: "launch_enu".into(),
                pose: Some(Pose {
                    position: Some(fv3(enu_from(&launch_start, &s.pos))),
                    orientation: Some(foxglove::messages::Quaternion {
                        x: qq.i,
                        y: qq.j,
                        z: qq.k,
                        w: qq.w,
                    }),
                }),
            },
        )?;
        let tf = super::viewer::frame_transform(t, enu_from(&launch_start, &s.pos), qq);
        writer.write(&ch_tf, t, &tf)?;
        if t >= next_fix {
            next_fix = (t / fix_period_ns + 1) * fix_period_ns;
            let e = euler_from_dcm(&c);
            let var = p.pos_sigma_m.map(|x| x * x);
            writer.write(
                &ch_fix,
                t,
                &LocationFix {
                    timestamp: Some(timestamp(t)),
                    frame_id: "pig".into(),
                    latitude: s.pos.lat_rad.to_degrees(),
                    longitude: s.pos.lon_rad.to_degrees(),
                    altitude: s.pos.height_m,
                    position_covariance: vec![var.x, 0.0, 0.0, 0.0, var.y, 0.0, 0.0, 0.0, var.z],
                    position_covariance_type: 2,
                    heading: Some(e.heading_rad),
                    velocity: Some(fv3(s.vel_enu_m_s)),
                    color: None,
                    metadata: vec![],
                },
            )?;
        }
        Ok(())
    };
    // The chainage of the smoothed solution: its own path length (the sum of
    // the chords between epochs, 0.3 m apart at 10 Hz and 3 m/s, so short of
    // the arc by under 1e-4 even in a 5D bend), not the wheels' raw count,
    // which runs long or short by the odometer's scale error (0.2 % on the
    // benchmark runs: 45 m after 20 km). Free inertial keeps the filter's.
    let own_chainage = merged.is_some();
    let mut chain: Option<(Vector3<f64>, f64)> = None;
    let mut handle = |mut p: NavPoint,
                      diag: Option<(&NavPoint, &NavPoint)>,
                      writer: &mut McapWriter|
     -> Result<()> {
        if own_chainage {
            let x = crate::earth::geodetic_to_ecef(&p.state.pos);
            let d = match chain {
                Some((x0, d0)) => d0 + (x - x0).norm(),
                None => p.distance_m,
            };
            chain = Some((x, d));
            p.distance_m = d;
        }
        // Interpolate the solution at marker passes that fall before this epoch.
        while qi < pass_queue.len() && pass_queue[qi].0 <= p.state.t_ns {
            let (tp, id) = &pass_queue[qi];
            let at = match &last_point {
                Some(a) if a.state.t_ns < p.state.t_ns && *tp >= a.state.t_ns => {
                    let w = (*tp - a.state.t_ns) as f64 / (p.state.t_ns - a.state.t_ns) as f64;
                    let d = enu_from(&a.state.pos, &p.state.pos) * w;
                    NavPoint {
                        state: NavState {
                            t_ns: *tp,
                            pos: geodetic_at_enu(&a.state.pos, &d),
                            ..a.state
                        },
                        distance_m: a.distance_m + (p.distance_m - a.distance_m) * w,
                        pos_sigma_m: a.pos_sigma_m.zip_map(&p.pos_sigma_m, f64::max),
                        ..*a
                    }
                }
                _ => p,
            };
            pass_positions.insert(id.clone(), at);
            qi += 1;
        }
        if p.distance_m - last_route_dist >= route_step_m {
            route.push((
                p.state.pos.lon_rad.to_degrees(),
                p.state.pos.lat_rad.to_degrees(),
            ));
            last_route_dist = p.distance_m;
        }
        emit(&p, diag, writer)?;
        epochs += 1;
        last_point = Some(p);
        Ok(())
    };
    match merged {
        Some(m) => {
            let mut r = m.reader(true)?;
            while let Some(rec) = r.next_record()? {
                let t = rec[0].to_bits();
                let s = NavPoint::read(t, &rec[1..1 + POINT]);
                let f = NavPoint::read(t, &rec[1 + POINT..1 + 2 * POINT]);
                let b = NavPoint::read(t, &rec[1 + 2 * POINT..]);
                handle(s, Some((&f, &b)), &mut writer)?;
            }
        }
        None => {
            let mut r = fwd_spill.reader(false)?;
            while let Some(rec) = r.next_record()? {
                let t = rec[0].to_bits();
                let f = NavPoint::read(t, &rec[1..1 + POINT]);
                handle(f, Some((&f, &f)), &mut writer)?;
            }
        }
    }
    if let Some(p) = last_point {
        route.push((
            p.state.pos.lon_rad.to_degrees(),
            p.state.pos.lat_rad.to_degrees(),
        ));
    }
    curvature.finish(&mut writer)?;

    // /nav/markers: every surveyed point, with its residual against the solution.
    let mut outcomes: Vec<&MarkerOutcome> = fwd_done.outcomes.iter().collect();
    if let Some(b) = bwd_done {
        outcomes.extend(b.outcomes.iter());
    }
    let ch_markers = writer.channel::<msg::MarkerResidual>("/nav/markers")?;
    let (mut used_count, mut rejected_count) = (0, 0);
    let mut verdicts: BTreeMap<String, String> = BTreeMap::new();
    let mut residual_msgs = Vec::new();
    for m in &survey.markers {
        let fix = Geodetic::from_deg(m.latitude_deg, m.longitude_deg, m.height_m);
        let mine: Vec<&&MarkerOutcome> = outcomes.iter().filter(|o| o.id == m.id).collect();
        let used = m.kind == MarkerKind::Marker && mine.iter().any(|o| o.accepted);
        let rejected: Vec<String> = mine
            .iter()
            .filter(|o| !o.accepted)
            .map(|o| match &o.loo {
                Some(l) => format!(
                    "leave-one-out NIS {:.1} (residual E {:.2} N {:.2} U {:.2} m against both filters without it)",
                    l.nis, l.residual_enu_m.x, l.residual_enu_m.y, l.residual_enu_m.z
                ),
                None => format!("{:?} NIS {:.1}", o.direction, o.nis).to_lowercase(),
            })
            .collect();
        let (t_msg, pass_time, residual, sigma, distance) =
            match (passes.get(&m.id), pass_positions.get(&m.id)) {
                (Some(&tp), Some(p)) => {
                    let r = enu_from(&p.state.pos, &fix);
                    let sig = Vector3::new(
                        p.pos_sigma_m.x.hypot(m.sigma_horizontal_m),
                        p.pos_sigma_m.y.hypot(m.sigma_horizontal_m),
                        p.pos_sigma_m.z.hypot(m.sigma_vertical_m),
                    );
                    (tp, tp, r, sig, p.distance_m)
                }
                (Some(&tp), None) => (tp, tp, Vector3::zeros(), Vector3::zeros(), 0.0),
                (None, _) => (t_end_ns, 0, Vector3::zeros(), Vector3::zeros(), 0.0),
            };
        let reason = if !passes.contains_key(&m.id) {
            if m.kind != MarkerKind::LaunchStart {
                events.push(Event::warn(
                    t_end_ns,
                    format!("marker {} ({}) was never passed", m.id, m.kind.as_str()),
                ));
            }
            "not passed".to_string()
        } else if !rejected.is_empty() && !used {
            rejected_count += 1;
            let text = format!(
                "gated: {}; residual E {:.2} N {:.2} U {:.2} m",
                rejected.join(", "),
                residual.x,
                residual.y,
                residual.z
            );
            events.push(Event::warn(
                pass_time,
                format!("marker {} rejected ({text})", m.id),
            ));
            text
        } else if !rejected.is_empty() {
            // Used by one filter, gated by the other: it shaped the smoothed
            // solution on one side only. Say so; the user decides.
            let text = format!("used in part: gated by {}", rejected.join(", "));
            events.push(Event::warn(pass_time, format!("marker {} {text}", m.id)));
            text
        } else {
            match m.kind {
                MarkerKind::Control => "control: never used for correction".to_string(),
                MarkerKind::LaunchStart | MarkerKind::LaunchEnd => {
                    "launch trap point: gives the initial heading".to_string()
                }
                MarkerKind::Marker if opts.aiding != Aiding::Full => {
                    format!("aiding {}: markers not used", opts.aiding.as_str())
                }
                MarkerKind::Marker if !used => "pass outside the navigated span".to_string(),
                MarkerKind::Marker => String::new(),
            }
        };
        if used {
            used_count += 1;
        }
        let (verdict, verdict_detail) =
            marker_verdict(&crate::markers::gate_outcome(used, &reason), &m.id, check);
        verdicts.insert(m.id.clone(), verdict.clone());
        residual_msgs.push(msg::MarkerResidual {
            verdict,
            verdict_detail,
            timestamp_ns: t_msg,
            marker_id: m.id.clone(),
            kind: m.kind.as_str().into(),
            pass_time_ns: pass_time,
            residual_enu_m: Some(residual.into()),
            residual_sigma_enu_m: Some(sigma.into()),
            // Only /nav/crossval carries the noise's own sigma.
            noise_sigma_enu_m: None,
            used,
            reason,
            distance_m: distance,
        });
    }
    residual_msgs.sort_by_key(|r| r.timestamp_ns);
    for r in &residual_msgs {
        writer.write(&ch_markers, r.timestamp_ns, r)?;
    }

    // Leave-one-out residuals (the backward filter's marker gate): survey
    // minus the merged prediction of both filters without the marker.
    let crossval = cross_validation(
        bwd_done.map(|b| b.outcomes.as_slice()).unwrap_or(&[]),
        &outcomes,
        &pass_positions,
    );
    if opts.cross_validate {
        let ch = writer.channel::<msg::MarkerResidual>("/nav/crossval")?;
        for c in &crossval.residuals {
            writer.write(&ch, c.timestamp_ns, c)?;
        }
    }

    // /nav/route: the route (decimated) and the survey points with their verdicts.
    let mut features = vec![format!(
        "{{\"type\":\"Feature\",\"properties\":{{\"name\":\"route\"}},\"geometry\":{{\"type\":\"LineString\",\"coordinates\":[{}]}}}}",
        route
            .iter()
            .map(|(lon, lat)| format!("[{lon:.8},{lat:.8}]"))
            .collect::<Vec<_>>()
            .join(",")
    )];
    for m in &survey.markers {
        features.push(format!(
            "{{\"type\":\"Feature\",\"properties\":{{\"name\":{},\"kind\":{},\"verdict\":{}}},\"geometry\":{{\"type\":\"Point\",\"coordinates\":[{:.8},{:.8}]}}}}",
            json_str(&m.id),
            json_str(m.kind.as_str()),
            json_str(verdicts.get(&m.id).map(String::as_str).unwrap_or("")),
            m.longitude_deg,
            m.latitude_deg
        ));
    }
    let ch_route = writer.channel::<GeoJson>("/nav/route")?;
    let t_route = last_point.map(|p| p.state.t_ns).unwrap_or(t_end_ns);
    writer.write(
        &ch_route,
        t_route,
        &GeoJson {
            geojson: format!(
                "{{\"type\":\"FeatureCollection\",\"features\":[{}]}}",
                features.join(",")
            ),
        },
    )?;

    // /nav/innovations: each pass's windows, in time order.
    let (mut windows, fwd_totals) = fwd_done.innovations.clone().finish("forward");
    let mut totals = vec![fwd_totals];
    if let Some(b) = bwd_done {
        let (w, t) = b.innovations.clone().finish("backward");
        windows.extend(w);
        totals.push(t);
    }
    windows.sort_by(|a, b| {
        (a.timestamp_ns, &a.pass, &a.measurement).cmp(&(b.timestamp_ns, &b.pass, &b.measurement))
    });
    let ch_innov = writer.channel::<msg::InnovationWindow>("/nav/innovations")?;
    for w in &windows {
        writer.write(&ch_innov, w.timestamp_ns, w)?;
    }
    let innovations = super::innovations::consistency(&windows, &totals);

    // /nav/alignment and its summary and warnings on /nav/events.
    if let Some(la) = &alignment.launch {
        let ch = writer.channel::<msg::Alignment>("/nav/alignment")?;
        let m = crate::cmd::align::alignment_message(la);
        writer.write(&ch, m.timestamp_ns, &m)?;
        events.push(Event::info(
            la.window_end_ns,
            crate::cmd::align::summary_line(la),
        ));
        for w in &la.warnings {
            events.push(Event::warn(la.window_end_ns, w.clone()));
        }
    }
    // /nav/events.
    events.push(Event::info(
        alignment.window_end_ns,
        format!(
            "aligned: roll {:.4} deg, pitch {:.4} deg, heading {:.4} deg ({})",
            alignment.roll_deg,
            alignment.pitch_deg,
            alignment.heading_deg,
            alignment.heading_source
        ),
    ));
    events.sort_by(|a, b| (a.t_ns, &a.text).cmp(&(b.t_ns, &b.text)));
    events.dedup_by(|a, b| a.text == b.text);
    let ch_events = writer.channel::<Log>("/nav/events")?;
    let warnings = events.iter().filter(|e| e.level >= 3).count();
    for e in &events {
        writer.write(
            &ch_events,
            e.t_ns,
            &Log {
                timestamp: Some(timestamp(e.t_ns)),
                level: e.level,
                message: e.text.clone(),
                name: "pignav".into(),
                file: String::new(),
                line: 0,
            },
        )?;
    }

    let mut meta = BTreeMap::new();
    meta.insert("version".to_string(), env!("CARGO_PKG_VERSION").to_string());
    meta.insert("aiding".to_string(), opts.aiding.as_str().to_string());
    meta.insert("odometer".to_string(), opts.odometer.as_str().to_string());
    meta.insert("rate_hz".to_string(), opts.rate_hz.to_string());
    if !opts.marker_gate {
        meta.insert("marker_gate".to_string(), "off".to_string());
    }
    if !opts.wheel_exclusion {
        meta.insert("wheel_exclusion".to_string(), "off".to_string());
    }
    meta.insert(
        "pass_time_sigma_s".to_string(),
        opts.pass_time_sigma_s.to_string(),
    );
    let calibration = match &opts.calibration {
        Some((path, c)) => serde_json::json!({
            "file": path.file_name().map(|s| s.to_string_lossy()),
            "format": c.format,
            "stand_run": c.stand_run,
        })
        .to_string(),
        None => "none".to_string(),
    };
    meta.insert("calibration".to_string(), calibration);
    meta.insert("survey".to_string(), survey_path_name(input, survey));
    meta.insert("alignment".to_string(), serde_json::to_string(alignment)?);
    meta.insert("markers_used".to_string(), used_count.to_string());
    meta.insert("markers_rejected".to_string(), rejected_count.to_string());
    meta.insert(
        "wheel_exclusions".to_string(),
        fwd_done.wheel_exclusions.to_string(),
    );
    meta.insert(
        "imu_gaps_bridged".to_string(),
        format!("{} ({:.3} s)", fwd_done.imu_gaps.0, fwd_done.imu_gaps.1),
    );
    let quality = sep_stats.finish();
    meta.insert("quality".to_string(), serde_json::to_string(&quality)?);
    meta.insert(
        "innovations".to_string(),
        serde_json::to_string(&innovations)?,
    );
    meta.insert(
        "crossval".to_string(),
        serde_json::to_string(&crossval.classes)?,
    );
    writer.write_metadata("pignav.processing", &meta)?;
    writer.finish()?;
    Ok(ProcessSummary {
        output: output.to_path_buf(),
        alignment: alignment.clone(),
        nav_epochs: epochs,
        distance_m: last_point.map(|p| p.distance_m).unwrap_or(0.0),
        markers_used: used_count,
        markers_rejected: rejected_count,
        wheel_exclusions: fwd_done.wheel_exclusions,
        imu_gaps_bridged: fwd_done.imu_gaps.0,
        imu_gap_s: fwd_done.imu_gaps.1,
        warnings,
        input_faults: input_events.iter().filter(|e| e.level >= 3).count(),
        crossval: crossval.classes,
        quality,
        innovations,
        timing: vec![],
    })
}

impl ProcessSummary {
    /// The reasons the run fails the `--strict` quality thresholds (empty:
    /// it passes): the two filters' positions apart by more than 3 combined
    /// sigmas on more than 2 % of the route, or a flagged separation stretch
    /// ([`separation_flag_level`]); any damage or fault in the
    /// input; a measurement type whose innovations disagree with the model
    /// (over the run or in a flagged window); more than one marker in ten
    /// rejected.
    pub fn strict_failures(&self) -> Vec<String> {
        let mut why = Vec::new();
        if self.quality.share_beyond_3_sigma > 0.02 {
            why.push(format!(
                "forward/backward separation beyond 3 sigma on {:.1} % of the route (threshold 2 %)",
                100.0 * self.quality.share_beyond_3_sigma
            ));
        }
        if let Some(&(a, b, n)) = self.quality.flagged_stretches.first() {
            why.push(format!(
                "{} forward/backward separation stretch(es) flagged, worst {a:.0}-{b:.0} m at {n:.1} sigma (flag level {:.2} sigma for this route)",
                self.quality.flagged_stretches.len(),
                self.quality.flag_level_sigma
            ));
        }
        if self.input_faults > 0 {
            why.push(format!(
                "{} warnings about damaged or faulty input (listed in /nav/events)",
                self.input_faults
            ));
        }
        for c in &self.innovations {
            if c.verdict == "inconsistent" || !c.flagged.is_empty() {
                why.push(format!(
                    "{} innovations {} (NIS ratio {:.2}; {} flagged windows)",
                    c.measurement,
                    c.verdict,
                    c.ratio,
                    c.flagged.len()
                ));
            }
        }
        let markers = self.markers_used + self.markers_rejected;
        if markers > 0 && self.markers_rejected * 10 > markers {
            why.push(format!(
                "{} of {} markers rejected (threshold one in ten)",
                self.markers_rejected, markers
            ));
        }
        why
    }
}

/// The combined verdict of one survey point (issue 6 item 3) from the
/// filters' outcome (`used`, `used in part`, `rejected` or why it is no
/// correction) and check-markers' verdict, with the numbers behind it.
fn marker_verdict(
    outcome: &str,
    id: &str,
    check: Option<&crate::markers::check::CheckReport>,
) -> (String, String) {
    let c = check.and_then(|r| r.markers.iter().find(|c| c.id == id));
    let numbers = c.map(|c| {
        format!(
            "check-markers: {} (chi-square {:.1}, threshold {:.1}; survey minus the neighbours' odometer prediction along {:.2} across {:.2} up {:.2} m, 1-sigma {:.2}/{:.2}/{:.2} m)",
            c.verdict,
            c.chi2,
            check.map(|r| r.chi2_threshold).unwrap_or(f64::NAN),
            c.residual_along_m,
            c.residual_cross_m,
            c.residual_up_m,
            c.sigma_along_m,
            c.sigma_cross_m,
            c.sigma_up_m
        )
    });
    let suspicious = c.is_some_and(|c| c.verdict != "consistent");
    let verdict = match outcome {
        "rejected" => "rejected",
        _ if suspicious => "suspicious",
        "used" => "consistent",
        other => other,
    };
    let detail = match (outcome, numbers) {
        (_, Some(n)) => format!("gate: {outcome}; {n}"),
        ("used" | "used in part" | "rejected", None) => {
            format!("gate: {outcome}; check-markers: no verdict")
        }
        (_, None) => String::new(),
    };
    (verdict.to_string(), detail)
}

/// Backward minus forward at one epoch, raw and normalized by the combined
/// 1σ of the two filters (their errors are independent: each uses the
/// markers on its own side).
fn separation(f: &NavPoint, b: &NavPoint, distance_m: f64) -> msg::Separation {
    let d = enu_from(&f.state.pos, &b.state.pos);
    let sp = f.pos_sigma_m.zip_map(&b.pos_sigma_m, f64::hypot);
    let ef = euler_from_dcm(&f.state.dcm());
    let eb = euler_from_dcm(&b.state.dcm());
    let da = Vector3::new(
        wrap_pi(eb.heading_rad - ef.heading_rad),
        eb.pitch_rad - ef.pitch_rad,
        wrap_pi(eb.roll_rad - ef.roll_rad),
    );
    let sa = f.att_sigma_rad.zip_map(&b.att_sigma_rad, f64::hypot);
    let norm =
        |x: Vector3<f64>, s: Vector3<f64>| x.zip_map(&s, |x, s| if s > 0.0 { x / s } else { 0.0 });
    msg::Separation {
        timestamp_ns: f.state.t_ns,
        distance_m,
        position_enu_m: Some(d.into()),
        attitude_deg: Some(da.map(f64::to_degrees).into()),
        position_normalized: Some(norm(d, sp).into()),
        attitude_normalized: Some(norm(da, sa).into()),
    }
}

/// Normalized separation beyond which a stretch is weak.
const SEPARATION_WEAK: f64 = 3.0;

/// Chainage over which the normalized separation decorrelates, m: the lag of
/// its autocorrelation's fall to 1/e is 1.25 / 1.4 / 2.0 km (E / N / U) over
/// the 80 runs of the accuracy benchmark (BENCHMARKS.md, quality section);
/// the shortest, rounded down, counts the most independent samples and so
/// gives the highest flag level (the fewest false alarms).
const SEPARATION_CORRELATION_M: f64 = 1000.0;

/// Probability that a run whose sigmas are honest has a flagged stretch: one
/// clean run in a thousand, the rate at which an innovation window is
/// flagged (`innovations::WINDOW_QUANTILE_Z`, 99.9 %).
const SEPARATION_FALSE_ALARM: f64 = 1e-3;

/// The normalized separation a stretch must reach to be flagged on a route of
/// `route_m`: the two-sided normal level exceeded with probability
/// [`SEPARATION_FALSE_ALARM`] over the run, Bonferroni over its independent
/// samples (3 axes × route / [`SEPARATION_CORRELATION_M`], at least 3), never
/// below [`SEPARATION_WEAK`]. A fixed 3σ line is crossed somewhere on about
/// one honest 20 km run in seven (0.27 % per axis and sample, 60 samples);
/// this level keeps the false alarms of a long run as rare as of a short one
/// (20 km: 4.31σ, 114 km: 4.67σ).
pub fn separation_flag_level(route_m: f64) -> f64 {
    let tests = 3.0 * (route_m / SEPARATION_CORRELATION_M).max(1.0);
    let p = SEPARATION_FALSE_ALARM / tests;
    // erfc(z / √2) = p, decreasing in z: bisection.
    let (mut lo, mut hi) = (0.0f64, 40.0f64);
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        if erfc(mid / std::f64::consts::SQRT_2) > p {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    (0.5 * (lo + hi)).max(SEPARATION_WEAK)
}

/// The complementary error function, relative error below 1.2e-7 (Press et
/// al., Numerical Recipes, 2nd ed., §6.2, the Chebyshev fit `erfcc`).
fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -z * z - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98
                                + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let r = t * poly.exp();
    if x >= 0.0 { r } else { 2.0 - r }
}

/// The run's separation quality: the share of the route (by chainage) where
/// the two filters' positions disagree beyond 3 combined sigmas on some
/// axis, the worst such stretches, and those flagged: whose peak passes the
/// level an honest run of this length reaches once in a thousand
/// ([`separation_flag_level`]).
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct SeparationQuality {
    /// Share of the travelled chainage with a position separation beyond 3σ.
    pub share_beyond_3_sigma: f64,
    /// Largest normalized position separation (any axis).
    pub max_normalized: f64,
    /// Up to five stretches beyond 3σ, worst first: (from m, to m, peak).
    pub worst_stretches: Vec<(f64, f64, f64)>,
    /// The normalized separation that flags a stretch on this route.
    pub flag_level_sigma: f64,
    /// The stretches beyond 3σ whose peak reaches `flag_level_sigma`, worst
    /// first (up to five): where the solution is weak.
    pub flagged_stretches: Vec<(f64, f64, f64)>,
}

#[derive(Default)]
struct SeparationStats {
    last_distance_m: Option<f64>,
    total_m: f64,
    weak_m: f64,
    max: f64,
    open: Option<(f64, f64, f64)>,
    stretches: Vec<(f64, f64, f64)>,
}

impl SeparationStats {
    fn add(&mut self, m: &msg::Separation) {
        let n = m
            .position_normalized
            .as_ref()
            .map(|v| v.x.abs().max(v.y.abs()).max(v.z.abs()))
            .unwrap_or(0.0);
        let d = m.distance_m;
        let step = self.last_distance_m.map(|l| (d - l).abs()).unwrap_or(0.0);
        self.last_distance_m = Some(d);
        self.total_m += step;
        self.max = self.max.max(n);
        if n > SEPARATION_WEAK {
            self.weak_m += step;
            let o = self.open.get_or_insert((d, d, n));
            o.1 = d;
            o.2 = o.2.max(n);
        } else if let Some(o) = self.open.take() {
            self.stretches.push(o);
        }
    }

    fn finish(mut self) -> SeparationQuality {
        if let Some(o) = self.open.take() {
            self.stretches.push(o);
        }
        self.stretches.sort_by(|a, b| b.2.total_cmp(&a.2));
        let level = separation_flag_level(self.total_m);
        let mut flagged: Vec<_> = self
            .stretches
            .iter()
            .copied()
            .filter(|s| s.2 >= level)
            .collect();
        flagged.truncate(5);
        self.stretches.truncate(5);
        SeparationQuality {
            share_beyond_3_sigma: if self.total_m > 0.0 {
                self.weak_m / self.total_m
            } else {
                0.0
            },
            max_normalized: self.max,
            worst_stretches: self.stretches,
            flag_level_sigma: level,
            flagged_stretches: flagged,
        }
    }
}

struct CrossValidation {
    residuals: Vec<msg::MarkerResidual>,
    classes: Vec<CrossValClass>,
}

/// One spacing class's leave-one-out residuals: horizontal and vertical
/// magnitudes, and their noise.
#[derive(Clone, Default)]
struct ClassResiduals {
    h: Vec<f64>,
    v: Vec<f64>,
    /// Each residual's noise variance, horizontal (E + N) and vertical, m².
    noise_h_m2: Vec<f64>,
    noise_v_m2: Vec<f64>,
}

impl ClassResiduals {
    fn add(&mut self, r: &Vector3<f64>, noise_var: &Vector3<f64>) {
        self.h.push(r.x.hypot(r.y));
        self.v.push(r.z.abs());
        self.noise_h_m2.push(noise_var.x + noise_var.y);
        self.noise_v_m2.push(noise_var.z);
    }
}

/// Bootstrap resamples behind each leave-one-out interval: the 10 % and
/// 90 % points of 400 draws move by under 0.1 of the interval's width.
const CROSSVAL_DRAWS: usize = 400;

/// The leave-one-out residual of every marker the backward filter checked,
/// and their 50/80/95 % by spacing class.
fn cross_validation(
    backward: &[MarkerOutcome],
    all: &[&MarkerOutcome],
    pass_positions: &BTreeMap<String, NavPoint>,
) -> CrossValidation {
    // Chainage of the passes some filter used.
    let mut used: Vec<(f64, &str)> = all
        .iter()
        .filter(|o| o.accepted)
        .filter_map(|o| {
            pass_positions
                .get(&o.id)
                .map(|p| (p.distance_m, o.id.as_str()))
        })
        .collect();
    used.sort_by(|a, b| a.0.total_cmp(&b.0));
    used.dedup_by(|a, b| a.1 == b.1);
    let mut residuals = Vec::new();
    let mut per_class: Vec<ClassResiduals> = vec![Default::default(); SPACING_CLASSES_M.len()];
    for o in backward {
        let (Some(l), Some(p)) = (&o.loo, pass_positions.get(&o.id)) else {
            continue;
        };
        let d = p.distance_m;
        let before = used.iter().rev().find(|(x, id)| *x < d && *id != o.id);
        let after = used.iter().find(|(x, id)| *x > d && *id != o.id);
        let spacing_m = match (before, after) {
            (Some(a), Some(b)) => Some(b.0 - a.0),
            _ => None,
        };
        let r = -l.residual_enu_m;
        let noise = l.noise_cov_m2.diagonal();
        if let Some(c) = spacing_m.and_then(|s| SPACING_CLASSES_M.iter().position(|&b| s <= b)) {
            per_class[c].add(&r, &noise);
        }
        // 1σ of the residual: prediction and survey (as in /nav/markers).
        let sigma = (l.prediction_cov_m2 + l.noise_cov_m2)
            .diagonal()
            .map(f64::sqrt);
        residuals.push(msg::MarkerResidual {
            timestamp_ns: o.t_ns,
            marker_id: o.id.clone(),
            kind: MarkerKind::Marker.as_str().into(),
            pass_time_ns: o.t_ns,
            residual_enu_m: Some(r.into()),
            residual_sigma_enu_m: Some(sigma.into()),
            noise_sigma_enu_m: Some(noise.map(f64::sqrt).into()),
            used: o.accepted,
            verdict: String::new(),
            verdict_detail: String::new(),
            reason: format!(
                "leave-one-out: survey minus the solution without this marker; NIS {:.1}{}",
                l.nis,
                spacing_m
                    .map(|s| format!("; neighbours {s:.0} m apart"))
                    .unwrap_or_default()
            ),
            distance_m: d,
        });
    }
    residuals.sort_by_key(|r| r.timestamp_ns);
    let classes = per_class
        .into_iter()
        .zip(SPACING_CLASSES_M)
        .filter(|(c, _)| !c.h.is_empty())
        .map(|(mut c, max_spacing_m)| {
            let interval = |r: &[f64], n: &[f64], dims| {
                solution_p80_interval(r, n, dims, CROSSVAL_DRAWS).map(|(lo, hi)| [lo, hi])
            };
            let solution_h80_interval_m = interval(&c.h, &c.noise_h_m2, 2);
            let solution_v80_interval_m = interval(&c.v, &c.noise_v_m2, 1);
            let (h, v) = (Percentiles::of(&mut c.h), Percentiles::of(&mut c.v));
            // The residuals' noise, its mean square over the class's markers.
            let mean = |n: &[f64]| n.iter().sum::<f64>() / n.len() as f64;
            let solution_h80_m = solution_p80(h.p80, mean(&c.noise_h_m2), 2);
            let solution_v80_m = solution_p80(v.p80, mean(&c.noise_v_m2), 1);
            CrossValClass {
                max_spacing_m,
                markers: c.h.len(),
                solution_h80_m,
                solution_v80_m,
                solution_h80_interval_m,
                solution_v80_interval_m,
                horizontal_m: h,
                vertical_m: v,
            }
        })
        .collect();
    CrossValidation { residuals, classes }
}

fn survey_path_name(_input: &Path, survey: &Survey) -> String {
    format!("{} points", survey.markers.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn erfc_matches_tabulated_values() {
        // Abramowitz & Stegun table 7.1 and the normal tail 2(1 − Φ(z)):
        // the fit's relative error is below 1.2e-7, so 1e-6 can fail only
        // on a wrong coefficient.
        for (x, want) in [
            (0.0, 1.0),
            (0.5, 0.479_500_122_186_953_5),
            (1.0, 0.157_299_207_050_285_1),
            (2.0, 0.004_677_734_981_047_266),
            (3.0, 2.209_049_699_858_544e-5),
            (-1.0, 1.842_700_792_949_715),
        ] {
            assert!(
                (erfc(x) - want).abs() <= 1e-6 * want,
                "erfc({x}) = {}",
                erfc(x)
            );
        }
        // 2(1 − Φ(3)) = 0.0027 (the 3σ tail).
        assert!((erfc(3.0 / std::f64::consts::SQRT_2) - 0.002_699_796).abs() < 1e-8);
    }

    #[test]
    fn the_flag_level_gives_one_false_alarm_per_thousand_runs() {
        // Over n independent N(0,1) samples, P(max |z| ≥ level) ≈ n erfc(level/√2)
        // must be 1e-3; n = 3 axes × route km.
        for (route_m, n) in [(20_000.0, 60.0), (114_000.0, 342.0), (300.0, 3.0)] {
            let level = separation_flag_level(route_m);
            let p = n * erfc(level / std::f64::consts::SQRT_2);
            assert!((p - 1e-3).abs() < 1e-6, "{route_m} m: level {level}, p {p}");
        }
        // The figures the docs quote.
        assert!((separation_flag_level(20_000.0) - 4.31).abs() < 0.005);
        assert!((separation_flag_level(114_000.0) - 4.67).abs() < 0.01);
        // A longer route needs a higher level; never below the 3σ line.
        assert!(separation_flag_level(100_000.0) > separation_flag_level(10_000.0));
        assert!(separation_flag_level(0.0) >= SEPARATION_WEAK);
    }

    #[test]
    fn the_file_summary_and_the_scan_first_give_the_same_output() {
        // The fixture is intact, so the copy's walk confirms its own summary:
        // starting on it (the default) must write exactly what a run on the
        // index of a scan made first writes, and ask for no rescan.
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/demo");
        let (input, survey_path) = (dir.join("run.mcap"), dir.join("markers.csv"));
        let survey = Survey::read_path(&survey_path).unwrap();
        let opts = ProcessOptions {
            quiet: true,
            ..ProcessOptions::default()
        };
        let tmp = tempfile::tempdir().unwrap();
        let mut outputs = Vec::new();
        for (name, index) in [("own", file_summary_index(&input)), ("scanned", None)] {
            assert_eq!(
                index.is_some(),
                name == "own",
                "the fixture's summary reads"
            );
            let out = tmp.path().join(format!("{name}.mcap"));
            let done = process_once(
                &input,
                &survey_path,
                &survey,
                &out,
                &opts,
                index,
                &Said::default(),
            )
            .unwrap();
            assert!(
                matches!(done, Attempt::Done(_)),
                "{name}: asked for a rescan"
            );
            outputs.push(std::fs::read(&out).unwrap());
        }
        assert!(outputs[0] == outputs[1], "the two outputs differ");
    }
}
