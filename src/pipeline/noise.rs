//! `fdls noise`: per-marker tracking jitter of a shot (paper §4.1's Σ), for
//! the training config's `noise_file`.

use std::path::PathBuf;

use anyhow::Result;
use serde::Serialize;

use crate::dataset::noise::estimate;
use crate::provenance::{check_overwritable_json, Stage};
use crate::solve::shot::{prepare, ShotInputs};

/// A shot to estimate jitter from (also the flags of `fdls noise`).
#[derive(Debug, Clone, clap::Args)]
pub struct NoiseRequest {
    /// The UsdSkel puppet.
    #[arg(long)]
    pub puppet: PathBuf,
    /// Its neutral markers.
    #[arg(long)]
    pub markers: PathBuf,
    /// The shot's marker track.
    #[arg(long)]
    pub shot: PathBuf,
    /// Alignment and, for an optical capture, stabilisation.
    #[command(flatten)]
    pub align: super::shot_flags::AlignFlags,
    /// Noise model JSON to write (the training config's noise_file).
    #[arg(long)]
    pub out: PathBuf,
}

/// The estimate.
#[derive(Debug, Clone, Serialize)]
pub struct NoiseOutcome {
    /// The noise model written.
    pub model: PathBuf,
    /// Markers estimated.
    pub markers: usize,
    /// Median σ, mm.
    pub median_mm: f64,
    /// Smallest σ, mm.
    pub min_mm: f64,
    /// Largest σ, mm.
    pub max_mm: f64,
}

impl std::fmt::Display for NoiseOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "fdls: jitter over {} markers: median {:.3} mm, range {:.3}-{:.3} mm -> {}",
            self.markers,
            self.median_mm,
            self.min_mm,
            self.max_mm,
            self.model.display()
        )
    }
}

impl super::Outcome for NoiseOutcome {}

/// Estimates and writes the noise model.
pub fn run(req: &NoiseRequest) -> Result<NoiseOutcome> {
    let opts = req.align.options(None);
    let mut inputs = vec![req.puppet.as_path(), &req.markers, &req.shot];
    inputs.extend(opts.input_files());
    crate::provenance::check_outputs(&[&req.out], &inputs)?;
    check_overwritable_json(&req.out, "sigma_mm")?;
    let inputs = ShotInputs {
        puppet: req.puppet.clone(),
        markers: req.markers.clone(),
        shot: req.shot.clone(),
    };
    let prep = prepare(&inputs, &opts, Stage::Read)?;
    let model = estimate(
        &prep.track,
        &prep.markers.names,
        prep.mm_per_unit(),
        &req.shot.display().to_string(),
    )?;
    let mut v: Vec<f64> = model.sigma_mm.iter().map(|(_, s)| *s).collect();
    v.sort_by(f64::total_cmp);
    crate::atomic::write_file(&req.out, serde_json::to_string_pretty(&model)?.as_bytes())?;
    Ok(NoiseOutcome {
        model: req.out.clone(),
        markers: v.len(),
        median_mm: v[v.len() / 2],
        min_mm: v[0],
        max_mm: v[v.len() - 1],
    })
}
