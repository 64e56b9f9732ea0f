//! `pignav simulate`: writes `run.mcap`, `markers.csv`, `truth.mcap` and
//! `errors.json` (every drawn error and blunder) into a directory.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

use crate::io::McapWriter;
use crate::msg::{ImuSample, MarkerPass, NavState, OdometerSample};
use crate::progress::Progress;
use crate::sim::{SimConfig, SimEvent, Simulator};

/// The files one simulated run consists of.
pub struct SimFiles {
    pub run: PathBuf,
    pub markers: PathBuf,
    pub truth: PathBuf,
    pub errors: PathBuf,
}

impl SimFiles {
    pub fn in_dir(dir: &Path) -> Self {
        Self {
            run: dir.join("run.mcap"),
            markers: dir.join("markers.csv"),
            truth: dir.join("truth.mcap"),
            errors: dir.join("errors.json"),
        }
    }
}

/// Simulates `cfg` into `dir`; refuses to replace existing files unless `force`.
pub fn simulate(cfg: &SimConfig, dir: &Path, force: bool, quiet: bool) -> Result<SimFiles> {
    let files = SimFiles::in_dir(dir);
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create directory {}", dir.display()))?;
    if !force {
        for p in [&files.run, &files.markers, &files.truth, &files.errors] {
            if p.exists() {
                bail!("{} exists; pass --force to replace it", p.display());
            }
        }
    }
    let mut sim = Simulator::new(cfg)?;
    let mut run = McapWriter::create(&files.run)?;
    let mut truth = McapWriter::create(&files.truth)?;
    run.write_metadata("pignav.run", &sim.run_metadata())?;
    let imu = run.channel::<ImuSample>("/imu")?;
    let odo = run.channel::<OdometerSample>("/odometer")?;
    let pass = run.channel::<MarkerPass>("/marker_pass")?;
    let nav = truth.channel::<NavState>("/truth/nav")?;
    let total_s = sim.duration_ns() / 1_000_000_000;
    let progress = Progress::new("simulate", total_s, "s", quiet);
    let mut n = 0u64;
    while let Some(ev) = sim.next_event() {
        match ev {
            SimEvent::Imu(m) => run.write(&imu, m.timestamp_ns, &m)?,
            SimEvent::Odometer(m) => run.write(&odo, m.timestamp_ns, &m)?,
            SimEvent::MarkerPass(m) => run.write(&pass, m.timestamp_ns, &m)?,
            SimEvent::Truth(m) => {
                if n.is_multiple_of(2000) {
                    progress.set(m.timestamp_ns / 1_000_000_000);
                }
                n += 1;
                truth.write(&nav, m.timestamp_ns, &m)?
            }
        }
    }
    let survey = sim.survey()?;
    write_atomically(&files.markers, |w| survey.write(w))?;
    write_atomically(&files.errors, |w| {
        serde_json::to_writer_pretty(&mut *w, sim.drawn())?;
        Ok(std::io::Write::write_all(w, b"\n")?)
    })?;
    run.finish()?;
    truth.finish()?;
    progress.finish(&format!(
        "{:.3} km, {} s of run time, {} survey points -> {}",
        sim.route_length_m() / 1000.0,
        total_s,
        survey.markers.len(),
        dir.display()
    ));
    Ok(files)
}

/// Simulates a stand run (`sim::stand`) into `dir`: `stand.mcap` (`/imu` and
/// the `pignav.run` metadata with the stand's position) and `errors.json`.
pub fn simulate_stand(
    cfg: &crate::sim::stand::StandConfig,
    dir: &Path,
    force: bool,
    quiet: bool,
) -> Result<PathBuf> {
    let (run_path, errors_path) = (dir.join("stand.mcap"), dir.join("errors.json"));
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create directory {}", dir.display()))?;
    if !force {
        for p in [&run_path, &errors_path] {
            if p.exists() {
                bail!("{} exists; pass --force to replace it", p.display());
            }
        }
    }
    let mut sim = crate::sim::stand::StandSimulator::new(cfg)?;
    let mut run = McapWriter::create(&run_path)?;
    run.write_metadata("pignav.run", &sim.run_metadata())?;
    let imu = run.channel::<ImuSample>("/imu")?;
    let total_s = sim.duration_ns() / 1_000_000_000;
    let progress = Progress::new("simulate --stand", total_s, "s", quiet);
    while let Some(m) = sim.next_sample() {
        if m.timestamp_ns % 10_000_000_000 == 0 {
            progress.set(m.timestamp_ns / 1_000_000_000);
        }
        run.write(&imu, m.timestamp_ns, &m)?;
    }
    write_atomically(&errors_path, |w| {
        serde_json::to_writer_pretty(&mut *w, sim.drawn())?;
        Ok(std::io::Write::write_all(w, b"\n")?)
    })?;
    run.finish()?;
    progress.finish(&format!(
        "stand run, {} cycles, {total_s} s -> {}",
        cfg.cycles.len(),
        dir.display()
    ));
    Ok(run_path)
}

/// Writes a small file through a temporary name in the same directory, then renames it.
pub fn write_atomically(
    path: &Path,
    f: impl FnOnce(&mut std::io::BufWriter<std::fs::File>) -> Result<()>,
) -> Result<()> {
    let name = path
        .file_name()
        .with_context(|| format!("{} is not a file path", path.display()))?
        .to_string_lossy();
    let tmp = path.with_file_name(format!(".{name}.tmp-{}", std::process::id()));
    let result = (|| {
        let file = std::fs::File::create(&tmp)
            .with_context(|| format!("cannot create {}", tmp.display()))?;
        let mut w = std::io::BufWriter::new(file);
        f(&mut w)?;
        let file = w.into_inner().map_err(|e| e.into_error())?;
        file.sync_all()?;
        std::fs::rename(&tmp, path).with_context(|| format!("cannot rename to {}", path.display()))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.with_context(|| format!("writing {}", path.display()))
}
