//! Clean stops. SIGTERM or SIGINT (a farm's cancel, Ctrl-C) sets a flag that
//! long loops and every file write check: the run stops at the next check,
//! deletes its temporary file and exits 143, leaving no partial output. A
//! second signal ends the process at once.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use super::error::Stopped;

fn interrupted_flag() -> &'static Arc<AtomicBool> {
    static FLAG: std::sync::OnceLock<Arc<AtomicBool>> = std::sync::OnceLock::new();
    FLAG.get_or_init(|| Arc::new(AtomicBool::new(false)))
}

/// Installs the SIGTERM/SIGINT handlers (the CLI does this once at start).
pub fn install_signal_handlers() {
    let flag = interrupted_flag().clone();
    #[cfg(unix)]
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        // Order matters: the conditional shutdown sees the flag the first signal set.
        let _ = signal_hook::flag::register_conditional_shutdown(sig, 143, flag.clone());
        let _ = signal_hook::flag::register(sig, flag.clone());
    }
}

/// Whether a stop was asked for.
pub fn interrupted() -> bool {
    interrupted_flag().load(Ordering::Relaxed)
}

/// An error ([`Stopped`]) once a stop was asked for: long loops call this between steps.
pub fn check_interrupted() -> anyhow::Result<()> {
    if interrupted() {
        return Err(Stopped.into());
    }
    Ok(())
}
