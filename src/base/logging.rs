//! Logging: `fdls: warning: ...` lines on stderr, through the `log` crate.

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

/// Installs the logger: errors only with `quiet`, debug with `verbose`.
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
