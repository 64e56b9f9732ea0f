//! The `pignav` command line (contract §5): parses arguments, calls the
//! library, maps errors to exit status 1 (processing) and 2 (usage, by clap).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

use pignav::markers::Survey;
use pignav::sim::SimConfig;

#[derive(Parser)]
#[command(
    name = "pignav",
    version,
    about = "Navigation of pipeline inspection tools from IMU, odometer and markers"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Simulate a realistic pig run: DIR/run.mcap, DIR/markers.csv, DIR/truth.mcap, DIR/errors.json.
    Simulate {
        /// Route length, km.
        #[arg(long, default_value_t = 5.0)]
        length_km: f64,
        /// Mean distance between markers along the pipe, m (±10 %).
        #[arg(long, default_value_t = 1000.0)]
        marker_spacing_m: f64,
        /// IMU sample rate, Hz.
        #[arg(long, default_value_t = 200.0)]
        imu_rate_hz: f64,
        /// Odometer sample rate, Hz.
        #[arg(long, default_value_t = 100.0)]
        odometer_rate_hz: f64,
        /// Truth rate, Hz (default: the IMU rate; at least 10).
        #[arg(long)]
        truth_rate_hz: Option<f64>,
        /// Random seed: the same seed gives byte-identical files.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Launch trap: warm-up after power-on, s.
        #[arg(long, default_value_t = 900.0)]
        warmup_s: f64,
        /// Launch trap: vibration while gas is let in, s.
        #[arg(long, default_value_t = 480.0)]
        vibration_s: f64,
        /// Launch trap: quiet interval before departure, s.
        #[arg(long, default_value_t = 900.0)]
        quiet_s: f64,
        /// No sensor errors, slips, blunders or noise (tests of the navigation math).
        #[arg(long)]
        perfect: bool,
        /// Replace existing files in DIR.
        #[arg(long)]
        force: bool,
        /// No progress output.
        #[arg(long, short)]
        quiet: bool,
        /// Output directory.
        #[arg(short = 'o', long = "output")]
        dir: PathBuf,
    },
    /// Navigate a run: RUN.mcap + survey -> annotated RUN.nav.mcap (never overwrites the input).
    Process {
        /// The raw run (contract §2 topics /imu, /odometer, /marker_pass).
        run: PathBuf,
        /// The marker survey CSV (contract §3).
        #[arg(long)]
        markers: PathBuf,
        /// Output file (default RUN.nav.mcap beside the input).
        #[arg(short = 'o', long = "output")]
        output: Option<PathBuf>,
        /// Corrections used: `full` (odometer, zero velocity, markers; forward and backward,
        /// merged), `odometer` (no markers), `none` (free inertial from the alignment).
        #[arg(long, value_enum, default_value = "full")]
        aiding: pignav::pipeline::process::Aiding,
        /// Also write the forward and backward solutions (/nav/forward, /nav/backward).
        #[arg(long)]
        diagnostics: bool,
        /// 1-sigma uncertainty of a recorded marker pass time, s.
        #[arg(long, default_value_t = 0.05)]
        pass_time_sigma_s: f64,
        /// Rate of /nav/smoothed and /nav/pose, Hz.
        #[arg(long, default_value_t = 10.0)]
        rate_hz: f64,
        /// Replace an existing output file.
        #[arg(long)]
        force: bool,
        /// No progress output.
        #[arg(long, short)]
        quiet: bool,
    },
    /// Errors of a solution against simulator truth at 50/80/95 % and max.
    Evaluate {
        /// The solution MCAP (e.g. RUN.nav.mcap).
        solution: PathBuf,
        /// The truth MCAP with /truth/nav.
        #[arg(long)]
        truth: PathBuf,
        /// The survey, to find the used markers when the file has no /nav/markers.
        #[arg(long)]
        markers: Option<PathBuf>,
        /// NavState topic to evaluate (default /nav/smoothed, else the only one).
        #[arg(long)]
        topic: Option<String>,
        /// Print one JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Marker verification before navigation: odometer chords vs surveyed distances and directions; suspect markers.
    CheckMarkers {
        /// The raw run (contract §2 topics /imu, /odometer, /marker_pass).
        run: PathBuf,
        /// The marker survey CSV (contract §3).
        #[arg(long)]
        markers: PathBuf,
        /// 1-sigma uncertainty of a recorded marker pass time, s.
        #[arg(long, default_value_t = 0.05)]
        pass_time_sigma_s: f64,
        /// Print one JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Simulate {
            length_km,
            marker_spacing_m,
            imu_rate_hz,
            odometer_rate_hz,
            truth_rate_hz,
            seed,
            warmup_s,
            vibration_s,
            quiet_s,
            perfect,
            force,
            quiet,
            dir,
        } => {
            let cfg = SimConfig {
                length_km,
                marker_spacing_m,
                imu_rate_hz,
                odometer_rate_hz,
                truth_rate_hz: truth_rate_hz.unwrap_or(imu_rate_hz),
                seed,
                perfect,
                warmup_s,
                vibration_s,
                quiet_s,
                ..SimConfig::default()
            };
            pignav::cmd::simulate::simulate(&cfg, &dir, force, quiet)?;
        }
        Command::Process {
            run,
            markers,
            output,
            aiding,
            diagnostics,
            pass_time_sigma_s,
            rate_hz,
            force,
            quiet,
        } => {
            let opts = pignav::pipeline::process::ProcessOptions {
                aiding,
                diagnostics,
                pass_time_sigma_s,
                rate_hz,
                force,
                quiet,
                ..Default::default()
            };
            let s = pignav::pipeline::process::process(&run, &markers, output.as_deref(), &opts)?;
            if !quiet {
                eprintln!(
                    "process: aligned roll {:.4} deg, pitch {:.4} deg, heading {:.4} deg ({}); \
                     {} epochs, {:.3} km, markers used {}, rejected {}, {} warnings -> {}",
                    s.alignment.roll_deg,
                    s.alignment.pitch_deg,
                    s.alignment.heading_deg,
                    s.alignment.heading_source,
                    s.nav_epochs,
                    s.distance_m / 1000.0,
                    s.markers_used,
                    s.markers_rejected,
                    s.warnings,
                    s.output.display()
                );
            }
        }
        Command::Evaluate {
            solution,
            truth,
            markers,
            topic,
            json,
        } => {
            let survey = markers.as_deref().map(Survey::read_path).transpose()?;
            let e = pignav::report::evaluate::evaluate(
                &solution,
                &truth,
                survey.as_ref(),
                topic.as_deref(),
            )?;
            if json {
                println!("{}", serde_json::to_string(&e)?);
            } else {
                print!("{}", e.table());
            }
        }
        Command::CheckMarkers {
            run,
            markers,
            pass_time_sigma_s,
            json,
        } => {
            if !(pass_time_sigma_s.is_finite() && pass_time_sigma_s >= 0.0) {
                anyhow::bail!(
                    "--pass-time-sigma-s {pass_time_sigma_s} must be a finite number >= 0"
                );
            }
            let cfg = pignav::markers::check::CheckConfig {
                pass_time_sigma_s,
                ..Default::default()
            };
            let r = pignav::cmd::check_markers::check_run(&run, &markers, &cfg)?;
            if json {
                println!("{}", serde_json::to_string(&r)?);
            } else {
                print!("{}", pignav::cmd::check_markers::table(&r));
            }
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("pignav: error: {e:#}");
            ExitCode::from(1)
        }
    }
}
