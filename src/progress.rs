//! Progress on stderr: an indicatif bar when stderr is a terminal, otherwise a
//! single summary line when the work ends (so logs stay readable).

use std::io::IsTerminal;
use std::time::Instant;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

pub struct Progress {
    bar: Option<ProgressBar>,
    label: String,
    unit: &'static str,
    start: Instant,
    quiet: bool,
}

impl Progress {
    /// `total` in `unit`s (e.g. seconds of run time, or km); `quiet` silences everything.
    pub fn new(label: &str, total: u64, unit: &'static str, quiet: bool) -> Self {
        let bar = (!quiet && std::io::stderr().is_terminal()).then(|| {
            let b = ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr());
            b.set_style(
                ProgressStyle::with_template(&format!(
                    "{{prefix:>10}} [{{bar:40}}] {{pos}}/{{len}} {unit} {{msg}} ETA {{eta}}"
                ))
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> "),
            );
            b.set_prefix(label.to_string());
            b
        });
        Self {
            bar,
            label: label.to_string(),
            unit,
            start: Instant::now(),
            quiet,
        }
    }

    pub fn set(&self, pos: u64) {
        if let Some(b) = &self.bar {
            b.set_position(pos);
        }
    }

    /// For work over a run's time: `pos_s` seconds of run done, `km` of
    /// route; the bar shows both and the speed as a multiple of real time.
    pub fn set_run(&self, pos_s: u64, km: f64) {
        if let Some(b) = &self.bar {
            b.set_position(pos_s);
            let x = pos_s as f64 / self.start.elapsed().as_secs_f64().max(1e-3);
            b.set_message(format!("{km:.1} km, {x:.0}x real time"));
        }
    }

    /// Seconds since the work started.
    pub fn elapsed_s(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    /// Ends the bar and prints one summary line, e.g. "simulate: 5.0 km in 3.2 s".
    pub fn finish(self, summary: &str) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
        if !self.quiet {
            eprintln!(
                "{}: {summary} in {:.1} s",
                self.label,
                self.start.elapsed().as_secs_f64()
            );
        }
        let _ = self.unit;
    }
}
