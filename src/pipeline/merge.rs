//! `fdls merge`: a shot's chunk layers (from chunked farm solves) into one
//! shot layer, identical in content to a single whole-shot solve.

use std::path::PathBuf;

use anyhow::Result;
use serde::Serialize;

use crate::base::frames::FrameRange;
use crate::base::progress;
use crate::layers::{self, merge};
use crate::provenance::check_overwritable;

/// Chunks to merge (also the flags of `fdls merge`).
#[derive(Debug, Clone, clap::Args)]
pub struct MergeRequest {
    /// Chunk layers, or folders of them.
    #[arg(required = true)]
    pub chunks: Vec<PathBuf>,
    /// The frames the chunks must cover exactly (gaps and strays are errors).
    #[arg(long)]
    pub frames: Option<FrameRange>,
    /// The shot layer to write.
    #[arg(long)]
    pub out: PathBuf,
}

/// What was merged.
#[derive(Debug, Clone, Serialize)]
pub struct MergeOutcome {
    /// The shot layer written.
    pub layer: PathBuf,
    /// The chunk layers, in order.
    pub chunks: Vec<PathBuf>,
    /// Frames in the shot layer.
    pub frames: usize,
}

impl std::fmt::Display for MergeOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "fdls: merged {} chunk(s), {} frames -> {}",
            self.chunks.len(),
            self.frames,
            self.layer.display()
        )
    }
}

impl super::Outcome for MergeOutcome {}

/// Merges and writes.
pub fn run(req: &MergeRequest) -> Result<MergeOutcome> {
    let chunks: Vec<&std::path::Path> = req.chunks.iter().map(|c| c.as_path()).collect();
    crate::provenance::check_outputs(&[&req.out], &chunks)?;
    check_overwritable(&req.out)?;
    progress::status(&format!("merging chunks into {}", req.out.display()));
    let files = merge::chunk_files(&req.chunks)?;
    let m = merge::merge_chunks(&files, req.frames.as_ref())?;
    layers::write_weight_layer(&req.out, &m.animation, m.meta, &m.provenance)?;
    progress::fraction(1.0);
    Ok(MergeOutcome {
        layer: req.out.clone(),
        chunks: m.chunks,
        frames: m.animation.frames.len(),
    })
}
