//! Progress bars and stderr logging, shared by every long-running stage;
//! farm progress lines and clean stops on SIGTERM.
//!
//! With `--progress openjd` fdls prints `openjd_status: ...` and
//! `openjd_progress: N` lines on stdout, which Open Job Description runtimes
//! (Deadline Cloud, `openjd run`) show as the task's status and percentage.
//! SIGTERM or SIGINT (a farm's cancel, Ctrl-C) sets a flag that long loops
//! and every file write check: the run stops at the next check, deletes its
//! temporary file and exits non-zero, leaving no partial output. A second
//! signal ends the process at once.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use indicatif::{ProgressBar, ProgressStyle};

static OPENJD: AtomicBool = AtomicBool::new(false);

fn interrupted_flag() -> &'static Arc<AtomicBool> {
    static FLAG: std::sync::OnceLock<Arc<AtomicBool>> = std::sync::OnceLock::new();
    FLAG.get_or_init(|| Arc::new(AtomicBool::new(false)))
}

/// Print OpenJD progress lines on stdout from now on.
pub fn set_openjd(on: bool) {
    OPENJD.store(on, Ordering::Relaxed);
}

pub fn openjd() -> bool {
    OPENJD.load(Ordering::Relaxed)
}

/// `openjd_status: <message>` (only in OpenJD mode).
pub fn status(message: &str) {
    if openjd() {
        println!("openjd_status: {message}");
    }
}

/// `openjd_progress: <percent>` for a fraction in [0, 1] (only in OpenJD mode).
pub fn fraction(done: f64) {
    if openjd() {
        println!("openjd_progress: {:.1}", (done.clamp(0.0, 1.0) * 100.0));
    }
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

/// An error once a stop was asked for: long loops call this between steps.
pub fn check_interrupted() -> anyhow::Result<()> {
    if interrupted() {
        anyhow::bail!("stopped by a signal (SIGTERM/SIGINT) before finishing; nothing was written");
    }
    Ok(())
}

pub fn bar(len: u64, what: &str) -> ProgressBar {
    let b = ProgressBar::new(len);
    b.set_style(
        ProgressStyle::with_template("{msg:>16} [{bar:40}] {pos}/{len} {per_sec} eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    b.set_message(what.to_string());
    b
}

/// A minimal `log` backend: `fdls: warning: ...` on stderr.
struct StderrLog;

impl log::Log for StderrLog {
    fn enabled(&self, m: &log::Metadata) -> bool {
        m.level() <= log::max_level()
    }
    fn log(&self, r: &log::Record) {
        if self.enabled(r.metadata()) {
            let level = match r.level() {
                log::Level::Error => "error",
                log::Level::Warn => "warning",
                log::Level::Info => "info",
                _ => "debug",
            };
            eprintln!("fdls: {level}: {}", r.args());
        }
    }
    fn flush(&self) {}
}

pub fn init_logging(verbose: bool, quiet: bool) {
    static LOGGER: StderrLog = StderrLog;
    let _ = log::set_logger(&LOGGER);
    log::set_max_level(if quiet {
        log::LevelFilter::Error
    } else if verbose {
        log::LevelFilter::Debug
    } else {
        log::LevelFilter::Info
    });
}
