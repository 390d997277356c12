//! `fdls compare`: accuracy of a solve layer against a truth layer.

use std::path::PathBuf;

use anyhow::{Context, Result};
use serde::Serialize;

use crate::report;
use crate::rig::animation::read_weight_layer;

/// A solve and its truth (also the flags of `fdls compare`).
#[derive(Debug, Clone, clap::Args)]
pub struct CompareRequest {
    /// The solve layer.
    #[arg(long)]
    pub solve: PathBuf,
    /// The truth layer.
    #[arg(long)]
    pub truth: PathBuf,
}

/// The accuracy figures.
#[derive(Debug, Clone, Serialize)]
pub struct CompareOutcome {
    /// Mean absolute weight error.
    pub mae: f64,
    /// Largest absolute weight error.
    pub max_abs: f64,
    /// Frames compared.
    pub frames: usize,
    /// Channels compared.
    pub channels: usize,
    /// Mean |second difference| of the solve's weights.
    pub jitter: f64,
    /// The same of the truth.
    pub truth_jitter: f64,
}

impl std::fmt::Display for CompareOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "weight MAE {:.4} (max {:.3}) over {} frames x {} channels; jitter {:.4} (truth {:.4})",
            self.mae, self.max_abs, self.frames, self.channels, self.jitter, self.truth_jitter
        )
    }
}

impl super::Outcome for CompareOutcome {
    fn data(&self) -> Option<String> {
        Some(self.to_string())
    }

    fn log_summary(&self) -> bool {
        false
    }
}

/// Compares.
pub fn run(req: &CompareRequest) -> Result<CompareOutcome> {
    let s = read_weight_layer(&req.solve)?;
    let t = read_weight_layer(&req.truth)?;
    let e = report::weight_error(&s, &t).with_context(|| {
        format!(
            "comparing {} with {}",
            req.solve.display(),
            req.truth.display()
        )
    })?;
    Ok(CompareOutcome {
        mae: e.mae,
        max_abs: e.max_abs,
        frames: e.frames,
        channels: e.channels,
        jitter: report::jitter(&s),
        truth_jitter: report::jitter(&t),
    })
}
