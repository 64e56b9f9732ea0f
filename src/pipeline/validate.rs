//! Checks of the navigation inputs at the read stage (issue 9, time and value
//! faults). Each message of `/imu`, `/odometer` and `/marker_pass` is checked
//! as it is decoded, in the pass's order of time; a faulty one is excluded
//! (or, where the fix is unambiguous, repaired) and the fault is noted with
//! its topic and time. The same rules run in every pass, so the forward and
//! backward filters see the same data; the notes of one forward run become
//! the warnings in `/nav/events`.
//!
//! | fault | detected by | handling |
//! |---|---|---|
//! | undecodable message, missing increments | protobuf decode | excluded |
//! | `timestamp_ns` ≠ log time | comparison | excluded |
//! | NaN or infinite value | `is_finite` | excluded |
//! | saturated or out of range | rate beyond [`MAX_RATE_RAD_S`] / [`MAX_ACCEL_M_S2`] | excluded |
//! | `interval_ns` inconsistent | differs from the IMU period (`imu.rate_hz`) by > 5 % | the period is used |
//! | duplicate timestamp | equal to the previous sample's | excluded |
//! | overlapping time (clock jump back) | step below half the period | excluded |
//! | IMU gap (one sample to minutes) or clock jump forward | step over 1.5 periods | reported; integrated across |
//! | odometer counter wrap or reset | a step of more ticks than 20 m/s allows | the counter is re-based (no motion counted for that step) |

use std::collections::BTreeMap;

use nalgebra::Vector3;

use crate::io::RawMessage;
use crate::msg;

/// Angular rates above this (≈ 2000 °/s) are not motion of a pig but a
/// saturated or corrupted gyro.
pub const MAX_RATE_RAD_S: f64 = 35.0;
/// Specific force above this (50 g) is a saturated or corrupted accelerometer.
pub const MAX_ACCEL_M_S2: f64 = 490.0;
/// Speed bound for the odometer counter check, m/s.
const MAX_SPEED_M_S: f64 = 20.0;
/// At most this many notes of one kind on one topic; the rest are counted.
const NOTES_PER_KIND: usize = 20;

/// What the run metadata says about the sensors (either may be unknown).
#[derive(Clone, Copy, Debug, Default)]
pub struct CheckConfig {
    pub imu_period_ns: Option<u64>,
    pub meters_per_tick: Option<f64>,
}

impl CheckConfig {
    pub fn from_run_metadata(meta: &BTreeMap<String, String>) -> Self {
        let num = |k: &str| {
            meta.get(k)
                .and_then(|s| s.parse::<f64>().ok())
                .filter(|v| v.is_finite() && *v > 0.0)
        };
        Self {
            imu_period_ns: num("imu.rate_hz").map(|hz| (1e9 / hz).round() as u64),
            meters_per_tick: num("odometer.meters_per_tick"),
        }
    }
}

/// One odometer sample's wheel counts: inline up to four wheels (no heap
/// allocation per sample on the common tools), on the heap beyond.
pub type Ticks = smallvec::SmallVec<[i64; 4]>;

/// One checked input.
#[derive(Clone, Debug, PartialEq)]
pub enum Checked {
    Imu {
        t_ns: u64,
        dt_s: f64,
        dtheta_rad: Vector3<f64>,
        dv_m_s: Vector3<f64>,
    },
    Odometer {
        t_ns: u64,
        ticks: Ticks,
    },
    Pass {
        t_ns: u64,
        id: String,
    },
}

/// A fault episode: consecutive faults of one kind on one topic.
#[derive(Clone, Debug)]
struct Episode {
    first_ns: u64,
    last_ns: u64,
    count: u64,
    what: String,
}

/// The notes of a check run, merged into episodes.
#[derive(Default)]
struct Notes {
    /// Open episodes by (topic, kind).
    open: BTreeMap<(&'static str, &'static str), Episode>,
    per_kind: BTreeMap<(&'static str, &'static str), usize>,
    suppressed: BTreeMap<(&'static str, &'static str), u64>,
    done: Vec<(u64, String)>,
}

impl Notes {
    fn fault(&mut self, topic: &'static str, kind: &'static str, t_ns: u64, what: String) {
        let e = self.open.entry((topic, kind)).or_insert(Episode {
            first_ns: t_ns,
            last_ns: t_ns,
            count: 0,
            what,
        });
        e.first_ns = e.first_ns.min(t_ns);
        e.last_ns = e.last_ns.max(t_ns);
        e.count += 1;
    }

    /// A single note (not merged), e.g. a gap.
    fn note(&mut self, topic: &'static str, kind: &'static str, t_ns: u64, text: String) {
        let n = self.per_kind.entry((topic, kind)).or_insert(0);
        if *n < NOTES_PER_KIND {
            *n += 1;
            self.done.push((t_ns, text));
        } else {
            *self.suppressed.entry((topic, kind)).or_insert(0) += 1;
        }
    }

    /// A good (or repaired) sample on `topic` ends its open episodes, except
    /// that of the kind it was repaired for.
    fn good(&mut self, topic: &'static str, repaired: Option<&'static str>) {
        let keys: Vec<_> = self
            .open
            .keys()
            .filter(|(t, k)| *t == topic && Some(*k) != repaired)
            .copied()
            .collect();
        for k in keys {
            if let Some(e) = self.open.remove(&k) {
                self.close(k, e);
            }
        }
    }

    fn close(&mut self, k: (&'static str, &'static str), e: Episode) {
        let text = if e.count == 1 {
            format!("topic {} at t={} ns: {}", k.0, e.first_ns, e.what)
        } else {
            format!(
                "topic {}: {} messages from t={} ns to t={} ns: {}",
                k.0, e.count, e.first_ns, e.last_ns, e.what
            )
        };
        self.note(k.0, k.1, e.first_ns, text);
    }

    fn finish(mut self) -> Vec<(u64, String)> {
        let open = std::mem::take(&mut self.open);
        for (k, e) in open {
            self.close(k, e);
        }
        for ((topic, kind), n) in &self.suppressed {
            self.done.push((
                u64::MAX,
                format!("topic {topic}: {n} more faults of the kind `{kind}` not listed"),
            ));
        }
        let last = self
            .done
            .iter()
            .filter(|d| d.0 != u64::MAX)
            .map(|d| d.0)
            .max()
            .unwrap_or(0);
        for d in &mut self.done {
            if d.0 == u64::MAX {
                d.0 = last;
            }
        }
        self.done
    }
}

/// The checker of the navigation topics, read in time order (the backward
/// pass reads the forward read's checked samples back, `input_spill`).
pub struct NavCheck {
    cfg: CheckConfig,
    last_imu_ns: Option<u64>,
    last_odo: Option<(u64, Vec<i64>)>,
    tick_offset: Vec<i64>,
    last_pass: Option<(u64, String)>,
    notes: Notes,
    odo_msg: msg::OdometerSample,
}

impl NavCheck {
    pub fn new(cfg: CheckConfig) -> Self {
        Self {
            cfg,
            last_imu_ns: None,
            last_odo: None,
            tick_offset: vec![],
            last_pass: None,
            notes: Notes::default(),
            odo_msg: Default::default(),
        }
    }

    /// The time step from the previous sample.
    fn step(prev: u64, t: u64) -> i128 {
        t as i128 - prev as i128
    }

    /// Checks one message; `None` when it is excluded (or not a navigation topic).
    pub fn check(&mut self, m: &RawMessage) -> Option<Checked> {
        match m.channel.topic.as_str() {
            "/imu" => self.imu(m),
            "/odometer" => self.odometer(m),
            "/marker_pass" => self.pass(m),
            _ => None,
        }
    }

    fn decode<M: prost::Message + Default>(
        &mut self,
        topic: &'static str,
        m: &RawMessage,
    ) -> Option<M> {
        let mut s = M::default();
        self.decode_into(topic, m, &mut s).then_some(s)
    }

    /// Decodes into `into` (cleared first, its buffers reused); `false`, with
    /// a note, when the message is not valid.
    fn decode_into<M: prost::Message>(
        &mut self,
        topic: &'static str,
        m: &RawMessage,
        into: &mut M,
    ) -> bool {
        into.clear();
        match into.merge(m.data.as_slice()) {
            Ok(()) => true,
            Err(e) => {
                self.notes.fault(
                    topic,
                    "undecodable",
                    m.log_time_ns,
                    format!("not a valid message ({e}); excluded"),
                );
                false
            }
        }
    }

    fn time_matches(&mut self, topic: &'static str, m: &RawMessage, ts: u64) -> bool {
        if ts == m.log_time_ns {
            return true;
        }
        self.notes.fault(
            topic,
            "timestamp",
            m.log_time_ns,
            format!("timestamp_ns {ts} differs from the log time (contract: equal); excluded"),
        );
        false
    }

    fn imu(&mut self, m: &RawMessage) -> Option<Checked> {
        const T: &str = "/imu";
        let s: msg::ImuSample = self.decode(T, m)?;
        let t = s.timestamp_ns;
        if !self.time_matches(T, m, t) {
            return None;
        }
        let (Some(a), Some(v)) = (&s.delta_angle, &s.delta_velocity) else {
            self.notes.fault(
                T,
                "missing",
                t,
                "delta_angle or delta_velocity missing; excluded".into(),
            );
            return None;
        };
        let dtheta: Vector3<f64> = a.into();
        let dv: Vector3<f64> = v.into();
        if !dtheta.iter().chain(dv.iter()).all(|x| x.is_finite()) {
            self.notes.fault(
                T,
                "non-finite",
                t,
                "NaN or infinite increment; excluded".into(),
            );
            return None;
        }
        // interval_ns: trusted when it agrees with the IMU period.
        let mut interval_ns = s.interval_ns as u64;
        let mut repaired = None;
        if let Some(p) = self.cfg.imu_period_ns
            && interval_ns.abs_diff(p) * 20 > p
        {
            self.notes.fault(
                T,
                "interval",
                t,
                format!(
                    "interval_ns {} is inconsistent with the IMU period {p} ns (imu.rate_hz); the period is used",
                    s.interval_ns
                ),
            );
            interval_ns = p;
            repaired = Some("interval");
        }
        if interval_ns == 0 {
            self.notes.fault(
                T,
                "interval",
                t,
                "interval_ns is 0 and the IMU rate is not known; excluded".into(),
            );
            return None;
        }
        let dt_s = interval_ns as f64 * 1e-9;
        if dtheta.amax() / dt_s > MAX_RATE_RAD_S || dv.amax() / dt_s > MAX_ACCEL_M_S2 {
            self.notes.fault(
                T,
                "range",
                t,
                format!(
                    "saturated or out-of-range value (|rate| {:.1} rad/s, |specific force| {:.1} m/s2); excluded",
                    dtheta.amax() / dt_s,
                    dv.amax() / dt_s
                ),
            );
            return None;
        }
        if let Some(prev) = self.last_imu_ns {
            let step = Self::step(prev, t);
            if step <= 0 {
                self.notes.fault(
                    T,
                    "duplicate",
                    t,
                    "duplicate timestamp (the first sample of that time is used); excluded".into(),
                );
                return None;
            }
            let step = step as u64;
            if step * 2 < interval_ns {
                self.notes.fault(
                    T,
                    "overlap",
                    t,
                    format!(
                        "only {step} ns after the previous sample, interval {interval_ns} ns \
                         (overlapping time: a clock jump back?); excluded"
                    ),
                );
                return None;
            }
            if step * 2 > interval_ns * 3 {
                let (from, to) = (prev, t);
                let missing = (step as f64 / interval_ns as f64).round() as u64 - 1;
                self.notes.note(
                    T,
                    "gap",
                    from,
                    format!(
                        "topic {T}: gap of {:.3} s from t={from} ns to t={to} ns \
                         (about {missing} samples missing, or a clock jump); integrated across \
                         it, the uncertainty grows",
                        step as f64 * 1e-9
                    ),
                );
            }
        }
        self.notes.good(T, repaired);
        self.last_imu_ns = Some(t);
        Some(Checked::Imu {
            t_ns: t,
            dt_s,
            dtheta_rad: dtheta,
            dv_m_s: dv,
        })
    }

    fn odometer(&mut self, m: &RawMessage) -> Option<Checked> {
        const T: &str = "/odometer";
        // Decoded into a message kept for the next sample (its ticks'
        // buffer reused: this runs for every odometer sample).
        let mut s = std::mem::take(&mut self.odo_msg);
        let checked = if self.decode_into(T, m, &mut s) {
            self.odometer_checked(m, &s)
        } else {
            None
        };
        self.odo_msg = s;
        checked
    }

    fn odometer_checked(&mut self, m: &RawMessage, s: &msg::OdometerSample) -> Option<Checked> {
        const T: &str = "/odometer";
        let t = s.timestamp_ns;
        if !self.time_matches(T, m, t) {
            return None;
        }
        if s.ticks.is_empty() {
            self.notes
                .fault(T, "missing", t, "no wheel ticks; excluded".into());
            return None;
        }
        if self.tick_offset.is_empty() {
            self.tick_offset = vec![0; s.ticks.len()];
        }
        if s.ticks.len() != self.tick_offset.len() {
            self.notes.fault(
                T,
                "wheels",
                t,
                format!(
                    "{} wheels where the run has {}; excluded",
                    s.ticks.len(),
                    self.tick_offset.len()
                ),
            );
            return None;
        }
        // Taken out for the checks below and put back with these ticks (its
        // buffer reused: this runs for every odometer sample).
        let mut last = self.last_odo.take();
        if let Some((prev_t, prev_raw)) = &last {
            let step = Self::step(*prev_t, t);
            if step <= 0 {
                self.notes.fault(
                    T,
                    "duplicate",
                    t,
                    "duplicate timestamp (the first sample of that time is used); excluded".into(),
                );
                self.last_odo = last;
                return None;
            }
            if let Some(mpt) = self.cfg.meters_per_tick {
                let dt_s = (step as f64 * 1e-9).max(0.01);
                let limit = (MAX_SPEED_M_S * dt_s / mpt).ceil() as i128 + 100;
                for (w, (&cur, &prev)) in s.ticks.iter().zip(prev_raw).enumerate() {
                    let d = cur as i128 - prev as i128;
                    if d.abs() > limit {
                        let (from, to) = (prev, cur);
                        self.notes.note(
                            T,
                            "counter",
                            t,
                            format!(
                                "topic {T} at t={t} ns: wheel {w} counter jumps from {from} to {to} \
                                 (a counter wrap or reset); re-based, no motion counted for that step"
                            ),
                        );
                        // Adjusted counts continue from the previous one.
                        self.tick_offset[w] = self.tick_offset[w].wrapping_sub(d as i64);
                    }
                }
            }
        }
        self.notes.good(T, None);
        match &mut last {
            Some((lt, raw)) => {
                *lt = t;
                raw.clone_from(&s.ticks);
            }
            None => last = Some((t, s.ticks.clone())),
        }
        self.last_odo = last;
        let mut ticks = Ticks::from_slice(&s.ticks);
        for (a, o) in ticks.iter_mut().zip(&self.tick_offset) {
            *a = a.wrapping_add(*o);
        }
        Some(Checked::Odometer { t_ns: t, ticks })
    }

    fn pass(&mut self, m: &RawMessage) -> Option<Checked> {
        const T: &str = "/marker_pass";
        let p: msg::MarkerPass = self.decode(T, m)?;
        let t = p.timestamp_ns;
        if !self.time_matches(T, m, t) {
            return None;
        }
        if self
            .last_pass
            .as_ref()
            .is_some_and(|(pt, id)| *pt == t && *id == p.marker_id)
        {
            self.notes.fault(
                T,
                "duplicate",
                t,
                format!("duplicate pass of marker {}; excluded", p.marker_id),
            );
            return None;
        }
        self.notes.good(T, None);
        self.last_pass = Some((t, p.marker_id.clone()));
        Some(Checked::Pass {
            t_ns: t,
            id: p.marker_id,
        })
    }

    /// The notes (time, text), in the order found; call at the end of the pass.
    pub fn finish(self) -> Vec<(u64, String)> {
        self.notes.finish()
    }
}
