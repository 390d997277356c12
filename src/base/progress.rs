//! Progress: bars on a terminal, or farm progress lines. With `--progress
//! openjd` fdls prints `openjd_status: ...` and `openjd_progress: N` lines on
//! stdout, which Open Job Description runtimes (Deadline Cloud, `openjd run`)
//! show as the task's status and percentage.

use std::sync::atomic::{AtomicBool, Ordering};

use indicatif::{ProgressBar, ProgressStyle};

static OPENJD: AtomicBool = AtomicBool::new(false);
static BARS: AtomicBool = AtomicBool::new(true);

/// Whether terminal progress bars are drawn (off on the farm and in tests).
pub fn set_bars(on: bool) {
    BARS.store(on, Ordering::Relaxed);
}

/// Whether terminal progress bars are wanted.
pub fn bars() -> bool {
    BARS.load(Ordering::Relaxed)
}

/// Print OpenJD progress lines on stdout from now on.
pub fn set_openjd(on: bool) {
    OPENJD.store(on, Ordering::Relaxed);
}

/// Whether OpenJD progress lines are printed.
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

/// A progress bar of `len` steps labelled `what`.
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
