//! Farm jobs for whole sequences. fdls brings no scheduler: it writes Open
//! Job Description bundles (what AWS Deadline Cloud and `openjd run` run)
//! and OpenCue outlines. A job trains once (skipped when the model is
//! current), solves every shot in contiguous frame chunks, merges each shot's
//! chunks into one layer, and writes its QC report.
//!
//! - [`sequence`]: the `SEQ.toml` manifest;
//! - [`plan`]: the steps of a job and their commands, shared by both formats;
//! - [`openjd`], [`opencue`]: the two job formats;
//! - [`nightly`]: which shots a re-solve needs, from the provenance of the
//!   layers the last job wrote.

pub mod nightly;
pub mod opencue;
pub mod openjd;
pub mod plan;
pub mod sequence;
pub mod yaml;

use std::path::Path;

use anyhow::Result;

use crate::base::error::NotOurs;

/// The mark every job file fdls writes carries, so a rerun knows it may
/// replace them.
pub const MARK: &str = "Written by fdls farm bundle";

/// Errors unless the job files in `dir` are absent or fdls's own.
pub fn check_bundle_dir(dir: &Path) -> Result<()> {
    let ours = |p: &Path| std::fs::read_to_string(p).is_ok_and(|t| t.contains(MARK));
    let refuse = |p: &Path, why: &str| -> anyhow::Error {
        NotOurs {
            path: p.to_path_buf(),
            why: why.into(),
        }
        .into()
    };
    for name in ["template.yaml", "parameter_values.yaml", "job.xml"] {
        let p = dir.join(name);
        if p.exists() && !ours(&p) {
            return Err(refuse(&p, "no fdls job mark"));
        }
    }
    // parameters.json carries no mark of its own: it is ours only beside our template.
    let params = dir.join("parameters.json");
    if params.exists() && !ours(&dir.join("template.yaml")) {
        return Err(refuse(&params, "not beside an fdls template"));
    }
    crate::provenance::check_overwritable_json(&dir.join("bundle.json"), "bundle_id")
}
