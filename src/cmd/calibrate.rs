//! `pignav calibrate STAND.mcap -o CAL.json`: streams the stand run's `/imu`
//! three times (rests; pause means and segment integrals; the same on the
//! corrected increments) and writes the `calib` estimate as CAL.json.
//! Memory holds one record per pause and per rotation, never the samples.

use std::io::Read;
use std::path::Path;

use anyhow::{Context, Result, bail};
use nalgebra::Vector3;

use crate::calib::{
    self, CalibConfig, Calibration, ImuCorrection, RestDetector, Site, StandAccumulator, StandRun,
    TriadCalibration, TriadEstimate,
};
use crate::cmd::simulate::write_atomically;
use crate::io::{IndexedMessages, Order, ensure_distinct, read_summary};
use crate::pipeline::validate::{CheckConfig, Checked, NavCheck};

/// Called with (t_ns, dt_s, Δθ rad, Δv m/s) of every checked /imu sample.
type ImuVisitor<'a> = dyn FnMut(u64, f64, &Vector3<f64>, &Vector3<f64>) + 'a;

#[derive(Clone, Debug, Default)]
pub struct CalibrateOptions {
    pub latitude_deg: Option<f64>,
    pub height_m: Option<f64>,
    pub axis_azimuth_deg: Option<f64>,
    pub force: bool,
    pub quiet: bool,
}

/// FNV-1a 64 of a file's bytes (a content hash naming the stand run).
fn fnv1a64(path: &Path) -> Result<String> {
    let mut f =
        std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let mut buf = vec![0u8; 1 << 20];
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    loop {
        let n = f.read(&mut buf)?;
        if n == 0 {
            break;
        }
        for &b in &buf[..n] {
            h = (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    Ok(format!("{h:016x}"))
}

fn meta_f64(
    stand: &Path,
    meta: &std::collections::BTreeMap<String, String>,
    key: &str,
) -> Result<Option<f64>> {
    meta.get(key)
        .map(|s| {
            s.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .with_context(|| {
                    format!(
                        "{}: metadata pignav.run {key} = `{s}` is not a number",
                        stand.display()
                    )
                })
        })
        .transpose()
}

/// Calibrates from `stand` into `output`; returns what was written.
pub fn calibrate(stand: &Path, output: &Path, opts: &CalibrateOptions) -> Result<Calibration> {
    ensure_distinct(stand, output)?;
    if output.exists() && !opts.force {
        bail!("{} exists; pass --force to replace it", output.display());
    }
    let summary = read_summary(stand)?;
    crate::io::require_topics(stand, &summary, &["/imu"])?;
    let meta = crate::io::scan::metadata_of(stand, &summary, "pignav.run")?.unwrap_or_default();
    let latitude_deg = match opts.latitude_deg {
        Some(v) => v,
        None => meta_f64(stand, &meta, "stand.latitude_deg")?.with_context(|| {
            format!(
                "{}: the stand's latitude is unknown (no stand.latitude_deg in metadata pignav.run): pass --latitude-deg",
                stand.display()
            )
        })?,
    };
    if !(latitude_deg.is_finite() && latitude_deg.abs() <= 85.0) {
        bail!("--latitude-deg {latitude_deg} is outside [-85, 85]");
    }
    let height_m = match opts.height_m.or(meta_f64(stand, &meta, "stand.height_m")?) {
        Some(h) => h,
        None => {
            eprintln!(
                "pignav: warning: {}: no stand height (--height-m or metadata stand.height_m): 0 m assumed (100 m is 31 ug of gravity, 3e-5 on the accelerometer scales)",
                stand.display()
            );
            0.0
        }
    };
    let axis_azimuth_deg =
        opts.axis_azimuth_deg
            .or(meta_f64(stand, &meta, "stand.axis_azimuth_deg")?);
    let site = Site {
        latitude_deg,
        height_m,
    };
    let cfg = CalibConfig::default();
    let check = CheckConfig::from_run_metadata(&meta);
    let each = |f: &mut ImuVisitor| -> Result<()> {
        let mut nav_check = NavCheck::new(check);
        for m in
            IndexedMessages::open_with_summary(stand, &summary, &["/imu"], None, Order::Forward)?
        {
            if let Some(Checked::Imu {
                t_ns,
                dt_s,
                dtheta_rad,
                dv_m_s,
            }) = nav_check.check(&m?)
            {
                f(t_ns, dt_s, &dtheta_rad, &dv_m_s);
            }
        }
        let notes = nav_check.finish();
        if let Some((t, text)) = notes.first() {
            eprintln!(
                "pignav: warning: {}: {} IMU faults excluded, the first at t={t} ns: {text}",
                stand.display(),
                notes.len()
            );
        }
        Ok(())
    };
    // Pass 1: the rests.
    let mut det = RestDetector::new(&cfg);
    each(&mut |t, dt, dth, _| det.push(t, dt, dth))?;
    let samples = det.samples;
    let windows = det.finish();
    let pass = |correction: Option<ImuCorrection>| -> Result<calib::Estimate> {
        let mut acc = StandAccumulator::new(windows.clone(), correction);
        each(&mut |t, dt, dth, dv| acc.push(t, dt, dth, dv))?;
        calib::estimate(&acc.finish(), &site, &cfg)
            .map_err(|e| anyhow::anyhow!("{}: topic /imu: cannot calibrate: {e}", stand.display()))
    };
    // Pass 2, then pass 3 on the corrected increments (relinearization).
    let e1 = pass(None)?;
    let c1 = ImuCorrection::new(&e1.gyro.model, &e1.accel.model)
        .context("the first estimate is singular")?;
    let e2 = pass(Some(c1))?;
    calib::check_fit(&e2, &site)
        .map_err(|e| anyhow::anyhow!("{}: topic /imu: cannot calibrate: {e}", stand.display()))?;
    let compose = |outer: &TriadEstimate, inner: &TriadEstimate| TriadEstimate {
        model: outer.model.compose(&inner.model),
        ..*inner
    };
    let gyro = compose(&e1.gyro, &e2.gyro);
    let accel = compose(&e1.accel, &e2.accel);
    if let Some(a) = axis_azimuth_deg {
        let d = (e2.axis_azimuth_deg - a).rem_euclid(180.0);
        let d = d.min(180.0 - d);
        if d > 10.0 {
            eprintln!(
                "pignav: warning: {}: the table axis points {:.1} deg (mod 180) by the gyros, {d:.1} deg from the given azimuth {a} deg",
                stand.display(),
                e2.axis_azimuth_deg
            );
        }
    }
    let cal = Calibration {
        format: calib::FORMAT.to_string(),
        method: calib::METHOD.to_string(),
        model: calib::MODEL.to_string(),
        frame: calib::FRAME.to_string(),
        pignav_version: env!("CARGO_PKG_VERSION").to_string(),
        stand_run: StandRun {
            file: stand
                .file_name()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default(),
            size_bytes: std::fs::metadata(stand)?.len(),
            fnv1a64: fnv1a64(stand)?,
            start_ns: summary.message_start_time_ns,
            end_ns: summary.message_end_time_ns,
            imu_samples: samples,
        },
        site,
        axis_azimuth_given_deg: axis_azimuth_deg,
        axis_azimuth_estimated_deg: e2.axis_azimuth_deg,
        cycles: e2.cycles,
        fit: e2.fit,
        gyro: TriadCalibration::from_estimate(&gyro, "rad/s"),
        accel: TriadCalibration::from_estimate(&accel, "m/s^2"),
    };
    write_atomically(output, |w| {
        serde_json::to_writer_pretty(&mut *w, &cal)?;
        Ok(std::io::Write::write_all(w, b"\n")?)
    })?;
    Ok(cal)
}

/// Reads CAL.json for `process --calibration`; errors name the file.
pub fn read_calibration(path: &Path) -> Result<Calibration> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read calibration {}", path.display()))?;
    Calibration::from_json(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
}

/// The human summary of a calibration (stderr of `pignav calibrate`).
pub fn summary(c: &Calibration, output: &Path) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let deg_h = crate::sim::errors::DEG_H_RAD_S;
    let ug = crate::sim::errors::UG_M_S2;
    let _ = writeln!(
        s,
        "calibrate: {} cycles ({}), {} pauses, {} rotations; table axis {:.1} deg from north (mod 180) -> {}",
        c.cycles.len(),
        c.cycles
            .iter()
            .map(|y| format!("{} tilt {:.2} deg", y.imu_axis, y.axis_tilt_deg))
            .collect::<Vec<_>>()
            .join(", "),
        c.fit.pauses,
        c.fit.segments,
        c.axis_azimuth_estimated_deg,
        output.display()
    );
    for (name, t, unit, k) in [
        ("gyro", &c.gyro, "deg/h", deg_h),
        ("accel", &c.accel, "ug", ug),
    ] {
        let _ = writeln!(
            s,
            "  {name:5} bias {unit} {}  scale ppm {}",
            (0..3)
                .map(|i| format!("{:+.4}±{:.4}", t.bias[i] / k, t.bias_sigma[i] / k))
                .collect::<Vec<_>>()
                .join(" "),
            (0..3)
                .map(|i| format!("{:+.1}±{:.1}", t.scale[i] * 1e6, t.scale_sigma[i] * 1e6))
                .collect::<Vec<_>>()
                .join(" ")
        );
    }
    s
}
