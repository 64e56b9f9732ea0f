//! Interrupt (SIGINT, Ctrl-C) handling: [`install`] sets a flag from the
//! signal handler; long loops call [`check`], which turns a pending interrupt
//! into an [`Interrupted`] error. The error unwinds normally, so every writer
//! and spill is dropped and removes its temporary file; no partial output is
//! left under a final name. `main` maps it to exit status 130.

use std::sync::atomic::{AtomicBool, Ordering};

static INTERRUPTED: AtomicBool = AtomicBool::new(false);

/// The error a pending interrupt becomes.
#[derive(Debug, thiserror::Error)]
#[error("interrupted (SIGINT): stopped, no output written")]
pub struct Interrupted;

/// Installs the SIGINT handler (once per process; later calls do nothing).
pub fn install() -> anyhow::Result<()> {
    static ONCE: std::sync::Once = std::sync::Once::new();
    let mut result = Ok(());
    ONCE.call_once(|| {
        result = ctrlc::set_handler(|| INTERRUPTED.store(true, Ordering::SeqCst))
            .map_err(|e| anyhow::anyhow!("cannot install the SIGINT handler: {e}"));
    });
    result
}

/// Errors with [`Interrupted`] once SIGINT has arrived.
#[inline]
pub fn check() -> Result<(), Interrupted> {
    if INTERRUPTED.load(Ordering::Relaxed) {
        Err(Interrupted)
    } else {
        Ok(())
    }
}

/// Whether SIGINT has arrived. A run that fails after it failed because of
/// it (the error may have crossed a stage boundary as text).
pub fn pending() -> bool {
    INTERRUPTED.load(Ordering::SeqCst)
}
