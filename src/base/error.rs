//! Kinds of failure the binary turns into exit codes. Most errors are plain
//! `anyhow` errors naming the file and the problem (exit 1); these marker
//! types, somewhere in an error's chain, choose another code.

use std::path::{Path, PathBuf};

/// A run stopped by SIGTERM/SIGINT (a farm's cancel, Ctrl-C) before finishing.
#[derive(Debug, Clone, Copy)]
pub struct Stopped;

impl std::fmt::Display for Stopped {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("stopped by a signal (SIGTERM/SIGINT) before finishing; nothing was written")
    }
}

impl std::error::Error for Stopped {}

/// An output path holds a file fdls did not write: fdls refuses to replace it.
#[derive(Debug, Clone)]
pub struct NotOurs {
    /// The file that would have been replaced.
    pub path: PathBuf,
    /// Why fdls does not take it for one of its own.
    pub why: String,
}

impl std::fmt::Display for NotOurs {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}: exists and was not written by fdls ({}); refusing to overwrite it. \
             Choose another output or move the file away",
            self.path.display(),
            self.why
        )
    }
}

impl std::error::Error for NotOurs {}

/// An output path holds a read-only file: someone chose to keep it, so fdls
/// refuses to replace it (even one fdls wrote).
#[derive(Debug, Clone)]
pub struct ReadOnly {
    /// The file that would have been replaced.
    pub path: PathBuf,
}

impl std::fmt::Display for ReadOnly {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}: is read-only; refusing to replace it. Make it writable to let fdls replace it, or choose another output",
            self.path.display()
        )
    }
}

impl std::error::Error for ReadOnly {}

/// Exit code of a stopped run: 128 + SIGTERM, what farm runtimes expect.
pub const EXIT_STOPPED: u8 = 143;
/// Exit code of a refusal to overwrite a file (one fdls did not write, or a read-only one).
pub const EXIT_NOT_OURS: u8 = 3;
/// Exit code of every other failure (bad input, unreadable file, ...).
pub const EXIT_FAILED: u8 = 1;

/// The exit code for an error: by the first marker type in its chain.
pub fn exit_code(e: &anyhow::Error) -> u8 {
    for cause in e.chain() {
        if cause.downcast_ref::<Stopped>().is_some() {
            return EXIT_STOPPED;
        }
        if cause.downcast_ref::<NotOurs>().is_some() || cause.downcast_ref::<ReadOnly>().is_some() {
            return EXIT_NOT_OURS;
        }
    }
    EXIT_FAILED
}

/// `r`, its error naming `file` when no message of its chain does yet: a
/// reader's deep errors (a corrupt offset, a bad token) still say which file.
pub fn naming_file<T>(r: anyhow::Result<T>, file: &Path) -> anyhow::Result<T> {
    r.map_err(|e| {
        let shown = file.display().to_string();
        if format!("{e:#}").contains(&shown) {
            e
        } else {
            e.context(format!("{shown}: cannot be read"))
        }
    })
}

/// Runs `side` on a second thread while `here` runs on this one, for two
/// reads that need nothing of each other. A panic on the second thread
/// becomes an error saying `what` of `file` failed, not a crash.
pub fn alongside<A: Send, B>(
    (file, what): (&Path, &str),
    side: impl FnOnce() -> anyhow::Result<A> + Send,
    here: impl FnOnce() -> B,
) -> (anyhow::Result<A>, B) {
    std::thread::scope(|s| {
        let side = s.spawn(side);
        let here = here();
        let side = side.join().unwrap_or_else(|_| {
            Err(anyhow::anyhow!(
                "{}: {what} failed unexpectedly",
                file.display()
            ))
        });
        (side, here)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use anyhow::Context;

    #[test]
    fn alongside_runs_both_and_turns_a_panic_into_an_error_naming_the_file() {
        let f = Path::new("shot.usda");
        let (side, here) = alongside((f, "reading"), || Ok(2), || 3);
        assert_eq!((side.unwrap(), here), (2, 3));
        let (side, here) = alongside(
            (f, "reading"),
            || -> anyhow::Result<()> { panic!("x") },
            || 3,
        );
        assert_eq!(here, 3);
        assert_eq!(
            side.unwrap_err().to_string(),
            "shot.usda: reading failed unexpectedly"
        );
    }

    #[test]
    fn exit_codes_follow_the_chain() {
        let stopped = Err::<(), _>(Stopped)
            .context("x.usda: not written")
            .unwrap_err();
        assert_eq!(exit_code(&stopped), EXIT_STOPPED);
        let ours = anyhow::Error::new(NotOurs {
            path: "a.usda".into(),
            why: "no provenance".into(),
        });
        assert_eq!(exit_code(&ours), EXIT_NOT_OURS);
        assert!(ours.to_string().contains("a.usda"));
        assert_eq!(exit_code(&anyhow::anyhow!("bad")), EXIT_FAILED);
    }
}
