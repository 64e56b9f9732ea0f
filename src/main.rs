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
        /// Odometer wheels, equally spaced around the tool (1 to 8).
        #[arg(long, default_value_t = 3)]
        odometer_wheels: usize,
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
        /// Multiply every drawn IMU error (bias, scale, misalignment, instability,
        /// noise, warm-up) by this factor: 10 simulates an IMU ten times worse than its class.
        #[arg(long, default_value_t = 1.0)]
        imu_error_scale: f64,
        /// IMU error class of the navigation run; the same --seed and class draw the same
        /// constant IMU errors as `--stand --stand-errors` (calibrate it on that stand run).
        #[arg(long, value_enum, default_value = "nominal")]
        imu_errors: pignav::sim::errors::ImuErrorClass,
        /// Simulate a calibration stand run instead: DIR/stand.mcap (/imu) and DIR/errors.json
        /// (of the options above only --seed and --imu-rate-hz apply).
        #[arg(long)]
        stand: bool,
        /// IMU error class of the stand run.
        #[arg(long, value_enum, default_value = "nominal", requires = "stand")]
        stand_errors: pignav::sim::errors::ImuErrorClass,
        /// Stand: the IMU axes along the table axis, one rotation cycle each (e.g. xyz).
        #[arg(long, default_value = "xyz", requires = "stand")]
        stand_cycles: String,
        /// Stand: tilt of the table axis above the horizontal, deg.
        #[arg(long, default_value_t = 0.0, requires = "stand")]
        stand_axis_tilt_deg: f64,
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
        /// The odometer corrects the SINS as `velocity` (zIV, 27 error states) or as
        /// `position` (zIII: the odometric point dead-reckoned with the SINS attitude, 30).
        #[arg(long, value_enum, default_value = "velocity")]
        odometer: pignav::filter::ekf::OdometerMode,
        /// Also write the forward and backward solutions (/nav/forward, /nav/backward).
        #[arg(long)]
        diagnostics: bool,
        /// IMU calibration (CAL.json of `pignav calibrate`) applied to every /imu sample.
        #[arg(long)]
        calibration: Option<PathBuf>,
        /// Exit 1 (after writing the output) when the run fails the quality thresholds:
        /// separation beyond 3 sigma on over 2 % of the route or a flagged separation
        /// stretch, damaged or faulty input,
        /// innovations inconsistent with the model, or over one marker in ten rejected.
        #[arg(long)]
        strict: bool,
        /// Write /nav/crossval (each marker checked against the solution without it,
        /// the leave-one-out residual) and print its summary by marker spacing.
        #[arg(long)]
        cross_validate: bool,
        /// 1-sigma uncertainty of a recorded marker pass time, s.
        #[arg(long, default_value_t = 0.05)]
        pass_time_sigma_s: f64,
        /// Rate of /nav/smoothed and /nav/pose, Hz.
        #[arg(long, default_value_t = 10.0)]
        rate_hz: f64,
        /// Print where the time went: per pass and stage, the seconds working and
        /// blocked on a full channel (back-pressure), so the bounding stage shows.
        #[arg(long)]
        stats: bool,
        /// Only read and decode the navigation topics once, print the time and exit
        /// (the physical floor of `process`, for tools/bench_process.sh).
        #[arg(long, hide = true)]
        decode_only: bool,
        /// Diagnostics: apply every marker, without the chi-square and leave-one-out
        /// gates (to see what an ungated blunder does to the solution; never for delivery).
        #[arg(long)]
        no_marker_gate: bool,
        /// Diagnostics: keep every odometer wheel, a slipping or stuck one included, and
        /// the wheels' speed where it disagrees with the INS (to see what it does to the
        /// solution; never for delivery).
        #[arg(long)]
        no_wheel_exclusion: bool,
        /// Chainage window of the innovation statistics (/nav/innovations), m.
        #[arg(long, default_value_t = pignav::pipeline::innovations::WINDOW_M)]
        innovation_window_m: f64,
        /// Replace an existing output file.
        #[arg(long)]
        force: bool,
        /// No progress output.
        #[arg(long, short)]
        quiet: bool,
    },
    /// Rewrite a truncated or damaged MCAP whole: every complete, intact chunk, with a fresh summary.
    Recover {
        /// The damaged file (never modified).
        input: PathBuf,
        /// The repaired file.
        #[arg(short = 'o', long = "output")]
        output: PathBuf,
        /// Replace an existing output file.
        #[arg(long)]
        force: bool,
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
    /// GIS deliverables of a processed run: the centreline listing (csv), the bend list
    /// (bends), or the centreline, markers and bends as GeoJSON or KML.
    Export {
        /// The processed run (with /nav/smoothed, e.g. RUN.nav.mcap).
        solution: PathBuf,
        /// What to write.
        #[arg(long, value_enum)]
        format: pignav::cmd::export::Format,
        /// Output file (never the input; an existing file only with --force).
        #[arg(short = 'o', long = "output")]
        output: PathBuf,
        /// Distance step of the centreline listing, m.
        #[arg(long, default_value_t = 1.0, value_parser = positive_m)]
        step_m: f64,
        /// Pipe outer diameter for strain and bend kinds, m [default: the run's
        /// `pipe.outer_diameter_m` metadata, else 1.22 (48")].
        #[arg(long, value_parser = positive_m)]
        outer_diameter_m: Option<f64>,
        /// Replace an existing output file.
        #[arg(long)]
        force: bool,
        /// No summary line on stderr.
        #[arg(long, short)]
        quiet: bool,
    },
    /// One self-contained HTML report of a processed run: plan view, profiles against
    /// chainage, sigmas, separation, innovations, markers, bends, events.
    Report {
        /// The processed run (the output of `pignav process`).
        solution: PathBuf,
        /// Output HTML file (never the input; an existing file only with --force).
        #[arg(short = 'o', long = "output")]
        output: PathBuf,
        /// Replace an existing output file.
        #[arg(long)]
        force: bool,
        /// No summary line on stderr.
        #[arg(long, short)]
        quiet: bool,
    },
    /// Write a Foxglove layout for processed runs (map, 3-D view, height, sigma, strain,
    /// separation and innovation plots, events log).
    Layout {
        /// Output file (e.g. pignav-layout.json; an existing file only with --force).
        #[arg(short = 'o', long = "output")]
        output: PathBuf,
        /// Replace an existing output file.
        #[arg(long)]
        force: bool,
    },
    /// Build a contract run MCAP (/imu, /odometer, /marker_pass, pignav.run) from text logs.
    Import {
        /// IMU text: `t, dtheta_x, dtheta_y, dtheta_z, dv_x, dv_y, dv_z[, temperature_c]`
        /// (t in s at the end of each interval; rad, m/s), comma or space separated.
        #[arg(long)]
        imu: PathBuf,
        /// Axes of the IMU text: flu (forward-left-up, ours) or frd (forward-right-down).
        #[arg(long, value_enum, default_value = "flu")]
        imu_axes: pignav::cmd::import::Axes,
        /// Odometer CSV: header `t_s` (or `timestamp_ns`), then one column of cumulative
        /// ticks per wheel.
        #[arg(long)]
        odometer: Option<PathBuf>,
        /// Marker passes CSV: header `t_s,marker_id` (or `timestamp_ns,marker_id`).
        #[arg(long)]
        passes: Option<PathBuf>,
        /// Odometer resolution, m per tick.
        #[arg(long, default_value_t = 0.003, value_parser = positive_m)]
        meters_per_tick: f64,
        /// Tool id for the run metadata.
        #[arg(long)]
        tool_id: Option<String>,
        /// Pipe outer diameter for the run metadata, m.
        #[arg(long, value_parser = positive_m)]
        outer_diameter_m: Option<f64>,
        /// Output run MCAP.
        #[arg(short = 'o', long = "output")]
        output: PathBuf,
        /// Replace an existing output file.
        #[arg(long)]
        force: bool,
        /// No summary line on stderr.
        #[arg(long, short)]
        quiet: bool,
    },
    /// Launch-trap alignment and express IMU diagnostics: quiet interval, levelling,
    /// gyrocompass, Kalman fine alignment, drift estimates against the datasheet class.
    Align {
        /// The raw run (contract §2 topics /imu, /odometer).
        run: PathBuf,
        /// The marker survey CSV (contract §3): launch_start (and launch_end for the heading check).
        #[arg(long)]
        markers: PathBuf,
        /// Print one JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
    /// IMU calibration from a rough single-axis stand run (three rotation cycles) -> CAL.json.
    Calibrate {
        /// The stand run (topic /imu).
        stand: PathBuf,
        /// Stand latitude, deg [default: metadata pignav.run stand.latitude_deg].
        #[arg(long)]
        latitude_deg: Option<f64>,
        /// Stand ellipsoidal height, m [default: metadata stand.height_m, else 0].
        #[arg(long)]
        height_m: Option<f64>,
        /// Approximate azimuth of the table axis, deg (checked against the gyros).
        #[arg(long)]
        axis_azimuth_deg: Option<f64>,
        /// Output CAL.json.
        #[arg(short = 'o', long = "output")]
        output: PathBuf,
        /// Replace an existing output file.
        #[arg(long)]
        force: bool,
        /// No summary on stderr.
        #[arg(long, short)]
        quiet: bool,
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

/// Separation stretches (from m, to m, peak) for the closing lines:
/// "a-b m (p sigma), …".
fn stretch_list(s: &[(f64, f64, f64)]) -> String {
    s.iter()
        .map(|(a, b, n)| format!("{a:.0}-{b:.0} m ({n:.1} sigma)"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// A length option: a finite number of metres above zero.
fn positive_m(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(x) if x.is_finite() && x > 0.0 => Ok(x),
        _ => Err(format!("`{s}` is not a positive number of metres")),
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Simulate {
            length_km,
            marker_spacing_m,
            imu_rate_hz,
            odometer_rate_hz,
            odometer_wheels,
            truth_rate_hz,
            seed,
            warmup_s,
            vibration_s,
            quiet_s,
            perfect,
            imu_error_scale,
            imu_errors,
            stand,
            stand_errors,
            stand_cycles,
            stand_axis_tilt_deg,
            force,
            quiet,
            dir,
        } => {
            if stand {
                let cycles = stand_cycles
                    .chars()
                    .map(|c| "xyz".find(c))
                    .collect::<Option<Vec<usize>>>()
                    .filter(|v| !v.is_empty())
                    .ok_or_else(|| {
                        anyhow::anyhow!("--stand-cycles `{stand_cycles}`: give IMU axes x, y, z")
                    })?;
                let cfg = pignav::sim::stand::StandConfig {
                    seed,
                    imu_rate_hz,
                    cycles,
                    axis_tilt_deg: stand_axis_tilt_deg,
                    errors: stand_errors,
                    ..Default::default()
                };
                pignav::cmd::simulate::simulate_stand(&cfg, &dir, force, quiet)?;
                return Ok(());
            }
            let cfg = SimConfig {
                length_km,
                marker_spacing_m,
                imu_rate_hz,
                odometer_rate_hz,
                odometer_wheels,
                truth_rate_hz: truth_rate_hz.unwrap_or(imu_rate_hz),
                seed,
                perfect,
                warmup_s,
                vibration_s,
                quiet_s,
                imu_error_scale,
                imu_errors,
                ..SimConfig::default()
            };
            pignav::cmd::simulate::simulate(&cfg, &dir, force, quiet)?;
        }
        Command::Process {
            run,
            markers,
            output,
            aiding,
            odometer,
            diagnostics,
            calibration,
            strict,
            cross_validate,
            pass_time_sigma_s,
            rate_hz,
            innovation_window_m,
            no_marker_gate,
            no_wheel_exclusion,
            decode_only,
            stats,
            force,
            quiet,
        } => {
            if decode_only {
                let (n, scan_s, read_s) = pignav::pipeline::process::decode_only(&run, quiet)?;
                println!(
                    "decode-only: {} inputs decoded in {read_s:.3} s (index scan {scan_s:.3} s) from {}",
                    n,
                    run.display()
                );
                return Ok(());
            }
            let opts = pignav::pipeline::process::ProcessOptions {
                aiding,
                odometer,
                diagnostics,
                cross_validate,
                pass_time_sigma_s,
                rate_hz,
                innovation_window_m,
                marker_gate: !no_marker_gate,
                wheel_exclusion: !no_wheel_exclusion,
                force,
                quiet,
                calibration: calibration
                    .map(|p| pignav::cmd::calibrate::read_calibration(&p).map(|c| (p, c)))
                    .transpose()?,
                ..Default::default()
            };
            let s = pignav::pipeline::process::process(&run, &markers, output.as_deref(), &opts)?;
            if !quiet {
                eprintln!(
                    "process: aligned roll {:.4} deg, pitch {:.4} deg, heading {:.4} deg ({}); \
                     {} epochs, {:.3} km, markers used {}, rejected {}, wheel exclusions {}, \
                     IMU gaps bridged {} ({:.1} s), {} warnings -> {}",
                    s.alignment.roll_deg,
                    s.alignment.pitch_deg,
                    s.alignment.heading_deg,
                    s.alignment.heading_source,
                    s.nav_epochs,
                    s.distance_m / 1000.0,
                    s.markers_used,
                    s.markers_rejected,
                    s.wheel_exclusions,
                    s.imu_gaps_bridged,
                    s.imu_gap_s,
                    s.warnings,
                    s.output.display()
                );
            }
            if !quiet && s.quality.max_normalized > 0.0 {
                let q = &s.quality;
                eprintln!(
                    "process: forward/backward separation beyond 3 sigma on {:.1} % of the route (peak {:.1} sigma){}",
                    100.0 * q.share_beyond_3_sigma,
                    q.max_normalized,
                    if q.worst_stretches.is_empty() {
                        String::new()
                    } else {
                        format!("; worst stretches: {}", stretch_list(&q.worst_stretches))
                    }
                );
                eprintln!(
                    "process: {} separation stretch(es) flagged (peak at or beyond {:.2} sigma, the level a run of this length with honest sigmas reaches once in a thousand){}",
                    q.flagged_stretches.len(),
                    q.flag_level_sigma,
                    if q.flagged_stretches.is_empty() {
                        String::new()
                    } else {
                        format!(" {}", stretch_list(&q.flagged_stretches))
                    }
                );
            }
            if stats {
                eprintln!(
                    "process --stats: {:<9} {:<28} {:>9} {:>9} {:>10}",
                    "pass", "stage", "batches", "busy s", "blocked s"
                );
                for t in &s.timing {
                    eprintln!(
                        "process --stats: {:<9} {:<28} {:>9} {:>9.2} {:>10.2}",
                        t.pass, t.stage, t.items, t.busy_s, t.blocked_s
                    );
                }
            }
            if !quiet && !s.innovations.is_empty() {
                eprintln!(
                    "process: innovations (NIS / expected): {}",
                    s.innovations
                        .iter()
                        .map(|c| {
                            let mut t = format!("{} {:.2} {}", c.measurement, c.ratio, c.verdict);
                            if let Some((p, a, b, r)) = c.flagged.first() {
                                t += &format!(" (worst {p} {a:.0}-{b:.0} m: {r:.1})");
                            }
                            t
                        })
                        .collect::<Vec<_>>()
                        .join(", ")
                );
            }
            if cross_validate && !quiet {
                eprintln!(
                    "leave-one-out marker residuals (survey minus the solution without the marker):"
                );
                eprintln!(
                    "  {:>16} {:>7}  {:>22}  {:>22}  {:>40}",
                    "spacing",
                    "markers",
                    "horizontal 50/80/95 m",
                    "vertical 50/80/95 m",
                    "solution H80 / V80 m, 10-90 % (*)"
                );
                let range = |r: Option<[f64; 2]>| match r {
                    Some([lo, hi]) => format!("({lo:.3}-{hi:.3})"),
                    None => "(too few markers)".to_string(),
                };
                for c in &s.crossval {
                    eprintln!(
                        "  {:>16} {:>7}  {:>6.3} {:>6.3} {:>6.3}    {:>6.3} {:>6.3} {:>6.3}    {:>6.3} {} / {:>6.3} {}",
                        format!("<= {:.0} m", c.max_spacing_m),
                        c.markers,
                        c.horizontal_m.p50,
                        c.horizontal_m.p80,
                        c.horizontal_m.p95,
                        c.vertical_m.p50,
                        c.vertical_m.p80,
                        c.vertical_m.p95,
                        c.solution_h80_m,
                        range(c.solution_h80_interval_m),
                        c.solution_v80_m,
                        range(c.solution_v80_interval_m)
                    );
                }
                eprintln!(
                    "  (*) the solution's own error at 80 %: the residuals' level with the survey's and the pass timing's noise (from their sigmas) taken out; in brackets its 10-90 % range over resamples of the class's markers (with few markers, or a survey noisier than the solution, one run bounds the error rather than measures it)"
                );
            }
            if strict {
                let why = s.strict_failures();
                if !why.is_empty() {
                    anyhow::bail!(
                        "{}: the run fails the --strict quality thresholds (the output is written): {}",
                        s.output.display(),
                        why.join("; ")
                    );
                }
            }
        }
        Command::Recover {
            input,
            output,
            force,
        } => {
            let r = pignav::io::recover(&input, &output, force)?;
            for d in &r.damage {
                eprintln!("pignav: warning: {}", d.describe(&input));
            }
            let lost = r.damage.iter().filter(|d| d.loses_data()).count();
            eprintln!(
                "recover: {} messages, {} channels, {} metadata, {} attachments -> {}; {}",
                r.stats.messages,
                r.stats.channels,
                r.stats.metadata,
                r.stats.attachments,
                output.display(),
                match (r.damage.len(), lost) {
                    (0, _) => "the input was intact".to_string(),
                    (_, 0) => "no data was lost".to_string(),
                    (_, n) => format!("{n} damaged places, their data lost"),
                }
            );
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
        Command::Export {
            solution,
            format,
            output,
            step_m,
            outer_diameter_m,
            force,
            quiet,
        } => {
            let opts = pignav::cmd::export::ExportOptions {
                format,
                step_m,
                outer_diameter_m,
                force,
            };
            let s = pignav::cmd::export::export(&solution, &output, &opts)?;
            if !quiet {
                eprintln!(
                    "export: {} points over {:.3} km, {} bends (D = {} m), {} markers -> {}",
                    s.points,
                    s.length_m / 1000.0,
                    s.bends,
                    s.outer_diameter_m,
                    s.markers,
                    s.output.display()
                );
            }
        }
        Command::Report {
            solution,
            output,
            force,
            quiet,
        } => {
            let s = pignav::cmd::report::report(&solution, &output, force)?;
            if !quiet {
                eprintln!(
                    "report: {:.3} km, {} markers, {} bends, {} events; {:.2} MB -> {}",
                    s.length_m / 1000.0,
                    s.markers,
                    s.bends,
                    s.events,
                    s.bytes as f64 / 1e6,
                    s.output.display()
                );
            }
        }
        Command::Layout { output, force } => {
            pignav::cmd::layout::write_layout(&output, force)?;
        }
        Command::Import {
            imu,
            imu_axes,
            odometer,
            passes,
            meters_per_tick,
            tool_id,
            outer_diameter_m,
            output,
            force,
            quiet,
        } => {
            let opts = pignav::cmd::import::ImportOptions {
                imu,
                axes: imu_axes,
                odometer,
                passes,
                meters_per_tick,
                tool_id,
                outer_diameter_m,
                force,
            };
            let s = pignav::cmd::import::import(&output, &opts)?;
            if !quiet {
                eprintln!(
                    "import: {} IMU samples ({} Hz), {} odometer epochs ({} wheels), {} marker passes -> {}",
                    s.imu,
                    s.imu_rate_hz,
                    s.odometer,
                    s.wheels,
                    s.passes,
                    output.display()
                );
            }
        }
        Command::Align { run, markers, json } => {
            let r = pignav::cmd::align::align_run(&run, &markers)?;
            for w in r.alignment.warnings.iter().chain(&r.input_warnings) {
                eprintln!("pignav: warning: {}: {w}", run.display());
            }
            if json {
                println!("{}", serde_json::to_string(&r)?);
            } else {
                print!("{}", pignav::cmd::align::table(&r));
            }
        }
        Command::Calibrate {
            stand,
            latitude_deg,
            height_m,
            axis_azimuth_deg,
            output,
            force,
            quiet,
        } => {
            let opts = pignav::cmd::calibrate::CalibrateOptions {
                latitude_deg,
                height_m,
                axis_azimuth_deg,
                force,
                quiet,
            };
            let c = pignav::cmd::calibrate::calibrate(&stand, &output, &opts)?;
            if !quiet {
                eprint!("{}", pignav::cmd::calibrate::summary(&c, &output));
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
    if let Err(e) = pignav::interrupt::install() {
        eprintln!("pignav: warning: {e:#}");
    }
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(_) if pignav::interrupt::pending() => {
            eprintln!("pignav: {}", pignav::interrupt::Interrupted);
            ExitCode::from(130)
        }
        Err(e) => {
            eprintln!("pignav: error: {e:#}");
            ExitCode::from(1)
        }
    }
}
