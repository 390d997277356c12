//! Shared by the benchmarks: where the reference Python and the ICT data are.

use std::path::{Path, PathBuf};
use std::process::Command;

/// The Python with usd-core, scipy and PyAlembic (`make bench` sets up .venv).
#[allow(dead_code)]
pub fn python() -> PathBuf {
    std::env::var("FDLS_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|_| Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python"))
}

/// ../shared/ict-face, or None (with a note) when it is not there.
#[allow(dead_code)]
pub fn ict(bench: &str) -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/ict-face");
    if p.join("puppet.usdc").exists() {
        Some(p)
    } else {
        eprintln!("bench {bench}: ../shared/ict-face not found, nothing to measure");
        None
    }
}

/// Runs a reference implementation and parses what it prints as JSON; None
/// when it cannot run (not installed) or fails (its stderr is printed).
#[allow(dead_code)]
pub fn reference_json(cmd: &mut Command) -> Option<serde_json::Value> {
    let out = cmd.output().ok()?;
    if !out.status.success() {
        println!(
            "  reference failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        return None;
    }
    Some(serde_json::from_slice(&out.stdout).expect("the reference prints JSON"))
}

/// `tests/reference/usdref.py ARGS` (scipy's side of a bench) through
/// [`reference_json`].
#[allow(dead_code)]
pub fn usdref_json(args: &[&str]) -> Option<serde_json::Value> {
    reference_json(
        Command::new(python())
            .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/reference/usdref.py"))
            .args(args),
    )
}
