//! Atomic file output.
//!
//! Every file fdls writes goes through `write_file`: the bytes land in a
//! temporary file beside the target, are synced, and are renamed over it, so a
//! killed run never leaves a half-written layer. (Whether a file may be
//! replaced at all is `provenance::check_overwritable`'s question.)
//!
//! A temporary file's name carries its process id: one left by a killed run
//! (`kill -9`, a lost farm node) is removed by the next write of the same
//! file. Read-modify-write commands (`anchor add`/`remove`) hold
//! [`with_lock`] so concurrent edits of one layer all land.

use std::io::Write;
use std::path::Path;

use anyhow::{Context, Result};

/// `path`'s folder, made if missing, and its file name.
fn made_folder_of(path: &Path) -> Result<(&Path, &str)> {
    let dir = crate::base::paths::folder_of(path);
    std::fs::create_dir_all(dir)
        .with_context(|| format!("{}: cannot create directory", dir.display()))?;
    Ok((
        dir,
        path.file_name().and_then(|n| n.to_str()).unwrap_or("fdls"),
    ))
}

/// Writes `bytes` to `path` atomically (temporary file, sync, rename);
/// every error names the file.
pub fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    let (dir, name) = made_folder_of(path)?;
    remove_stale_temporaries(dir, name);
    let mut builder = tempfile::Builder::new();
    // Farm outputs are read by other users: the usual 0666 less the umask,
    // not the private 0600 of a temporary file.
    #[cfg(unix)]
    builder.permissions(std::os::unix::fs::PermissionsExt::from_mode(0o666));
    let mut tmp = builder
        .prefix(&format!(".{name}.{}.", std::process::id()))
        .suffix(".tmp")
        .tempfile_in(dir)
        .with_context(|| format!("{}: cannot create a temporary file", dir.display()))?;
    tmp.write_all(bytes)
        .with_context(|| format!("{}: write failed", path.display()))?;
    tmp.as_file()
        .sync_all()
        .with_context(|| format!("{}: sync failed", path.display()))?;
    // A stop asked for during the write: the temporary file is deleted on drop.
    crate::base::cancel::check_interrupted()
        .with_context(|| format!("{}: not written", path.display()))?;
    tmp.persist(path).map_err(|e| {
        anyhow::anyhow!("{}: cannot rename into place: {}", path.display(), e.error)
    })?;
    Ok(())
}

/// A temporary file whose process is gone, or that is over a day old, is
/// left over from a killed write: removed (with a log line).
fn remove_stale_temporaries(dir: &Path, name: &str) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    let prefix = format!(".{name}.");
    for e in entries.flatten() {
        let file = e.file_name();
        let Some(f) = file.to_str() else { continue };
        let Some(middle) = f.strip_prefix(&prefix).and_then(|m| m.strip_suffix(".tmp")) else {
            continue;
        };
        let age = e
            .metadata()
            .and_then(|m| m.modified())
            .ok()
            .and_then(|t| t.elapsed().ok())
            .unwrap_or_default();
        // `PID.RANDOM`, or `RANDOM` from fdls before it named the process.
        let owner_gone = match middle.split_once('.').map(|(p, _)| p.parse::<u32>()) {
            Some(Ok(pid)) => pid != std::process::id() && !process_alive(pid),
            _ => age.as_secs() > 3600,
        };
        if owner_gone || age.as_secs() > 24 * 3600 {
            let p = e.path();
            if std::fs::remove_file(&p).is_ok() {
                log::info!("removed {}, left by a write that was killed", p.display());
            }
        }
    }
}

/// Whether a process runs (on Linux, from /proc; elsewhere assumed, so only
/// the age rule removes temporaries there).
fn process_alive(pid: u32) -> bool {
    let proc = Path::new("/proc");
    !proc.is_dir() || proc.join(pid.to_string()).exists()
}

/// Runs `edit` holding an exclusive advisory lock on `path`'s lock file
/// (`.NAME.lock` beside it, kept: removing it would race), waiting for any
/// other fdls editing the same file. For read-modify-write commands, whose
/// edits would otherwise overwrite each other's.
pub fn with_lock<T>(path: &Path, edit: impl FnOnce() -> Result<T>) -> Result<T> {
    let (dir, name) = made_folder_of(path)?;
    let lock_path = dir.join(format!(".{name}.lock"));
    let lock = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&lock_path)
        .with_context(|| format!("{}: cannot open the lock file", lock_path.display()))?;
    match lock.try_lock() {
        Ok(()) => {}
        Err(std::fs::TryLockError::WouldBlock) => {
            log::info!("waiting for another fdls editing {}", path.display());
            lock.lock()
                .with_context(|| format!("{}: cannot lock", lock_path.display()))?;
        }
        Err(std::fs::TryLockError::Error(e)) => {
            return Err(e).with_context(|| format!("{}: cannot lock", lock_path.display()));
        }
    }
    let out = edit();
    let _ = lock.unlock();
    out
}
