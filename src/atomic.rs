//! Atomic, non-destructive file output.
//!
//! Every file fdls writes goes through `write_file`: the bytes land in a
//! temporary file beside the target, are synced, and are renamed over it, so a
//! killed run never leaves a half-written layer. `check_overwritable` refuses to
//! replace a USD layer that fdls did not write itself: an artist's layer is
//! never overwritten.

use std::io::Write;
use std::path::Path;

use anyhow::{bail, Context, Result};

pub fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    std::fs::create_dir_all(dir)
        .with_context(|| format!("{}: cannot create directory", dir.display()))?;
    let mut builder = tempfile::Builder::new();
    // Farm outputs are read by other users: the usual 0666 less the umask,
    // not the private 0600 of a temporary file.
    #[cfg(unix)]
    builder.permissions(std::os::unix::fs::PermissionsExt::from_mode(0o666));
    let mut tmp = builder
        .prefix(&format!(
            ".{}.",
            path.file_name().and_then(|n| n.to_str()).unwrap_or("fdls")
        ))
        .suffix(".tmp")
        .tempfile_in(dir)
        .with_context(|| format!("{}: cannot create a temporary file", dir.display()))?;
    tmp.write_all(bytes)
        .with_context(|| format!("{}: write failed", path.display()))?;
    tmp.as_file()
        .sync_all()
        .with_context(|| format!("{}: sync failed", path.display()))?;
    // A stop asked for during the write: the temporary file is deleted on drop.
    crate::progress::check_interrupted()
        .with_context(|| format!("{}: not written", path.display()))?;
    tmp.persist(path).map_err(|e| {
        anyhow::anyhow!("{}: cannot rename into place: {}", path.display(), e.error)
    })?;
    Ok(())
}

/// The key under `customLayerData` that marks a layer as written by fdls.
pub const PROVENANCE_KEY: &str = "fdls";

/// Errors unless `path` is absent or a USD layer that fdls wrote (it carries
/// fdls provenance). Non-USD files fdls writes (reports, JSON) are checked by
/// their callers.
pub fn check_overwritable(path: &Path) -> Result<()> {
    if !path.exists() {
        return Ok(());
    }
    if path.is_dir() {
        bail!("{}: is a directory, not a layer file", path.display());
    }
    let ours = crate::usdio::custom_layer_data(path)
        .map(|d| d.map(|d| d.contains_key(PROVENANCE_KEY)).unwrap_or(false))
        .unwrap_or(false);
    if !ours {
        bail!(
            "{}: exists and was not written by fdls (no fdls provenance in its customLayerData); \
             refusing to overwrite it. Choose another --out or move the file away",
            path.display()
        );
    }
    Ok(())
}

/// For JSON files fdls writes (model manifests, noise models): errors unless
/// `path` is absent or a JSON object carrying `key`, i.e. one fdls wrote.
pub fn check_overwritable_json(path: &Path, key: &str) -> Result<()> {
    if !path.exists() {
        return Ok(());
    }
    let ours = std::fs::read_to_string(path)
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .is_some_and(|v| v.get(key).is_some());
    if !ours {
        bail!("{}: exists and was not written by fdls; refusing to overwrite it. Choose another output", path.display());
    }
    Ok(())
}
