//! `fdls stage`: a shot stage, the given layers (strongest first) over the
//! puppet, that opens animated in any USD-aware DCC.

use std::path::{Path, PathBuf};

use anyhow::Result;
use serde::Serialize;

use crate::layers;
use crate::provenance::{file_hash, Provenance, Role, Stage};
use crate::rig::animation::read_weight_layer_with;
use crate::usdio::{self, LayerMeta};

/// A stage to assemble (also the flags of `fdls stage`).
#[derive(Debug, Clone, clap::Args)]
pub struct StageRequest {
    /// The UsdSkel puppet.
    #[arg(long)]
    pub puppet: PathBuf,
    /// Layers, strongest first (e.g. an artist's edit layer, then the solve).
    #[arg(required = true)]
    pub layers: Vec<PathBuf>,
    /// The stage to write.
    #[arg(long)]
    pub out: PathBuf,
}

/// What was written.
#[derive(Debug, Clone, Serialize)]
pub struct StageOutcome {
    /// The stage written.
    pub stage: PathBuf,
    /// Its layers, strongest first, then the puppet.
    pub layers: Vec<PathBuf>,
    /// Warnings: stronger layers that hide weaker ones on some frames.
    pub held_samples: Vec<String>,
}

impl std::fmt::Display for StageOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let names: Vec<String> = self
            .layers
            .iter()
            .map(|p| p.display().to_string())
            .collect();
        write!(
            f,
            "fdls: shot stage -> {}: {}",
            self.stage.display(),
            names.join(" over ")
        )
    }
}

impl super::Outcome for StageOutcome {}

/// USD holds a layer's first and last time samples outside its span, so a
/// stronger layer whose samples cover fewer frames than a weaker one hides
/// the weaker one there: the warnings, naming both.
pub fn held_samples(stack: &[PathBuf], channels: &[String]) -> Vec<String> {
    let span = |l: &Path| {
        read_weight_layer_with(l, Some(channels))
            .ok()
            .and_then(|a| Some((*a.frames.first()?, *a.frames.last()?, a.frames.len())))
    };
    let spans: Vec<_> = stack.iter().map(|l| span(l)).collect();
    let mut out = Vec::new();
    for (i, s) in spans.iter().enumerate() {
        let Some((a0, a1, an)) = s else { continue };
        let weaker = spans.iter().enumerate().skip(i + 1).find_map(|(j, w)| {
            let (b0, b1, bn) = (*w)?;
            (*a0 > b0 || *a1 < b1 || *an < bn).then_some((j, b0, b1, bn))
        });
        if let Some((j, b0, b1, bn)) = weaker {
            out.push(format!(
                "{} has blendShapeWeights samples on {an} frame(s) ({a0}-{a1}) but the weaker {} has {bn} ({b0}-{b1}): \
                 USD takes every frame from the stronger layer and holds its samples, so {} is hidden wherever {} has no sample. \
                 Give the edit layer complete arrays on every frame (as fdls layers have)",
                stack[i].display(),
                stack[j].display(),
                stack[j].display(),
                stack[i].display()
            ));
        }
    }
    out
}

/// Assembles and writes the stage.
pub fn run(req: &StageRequest) -> Result<StageOutcome> {
    let mut inputs: Vec<&Path> = req.layers.iter().map(|l| l.as_path()).collect();
    inputs.push(&req.puppet);
    crate::provenance::check_outputs(&[&req.out], &inputs)?;
    crate::provenance::check_overwritable(&req.out)?;
    let p = crate::rig::read::read_puppet(&req.puppet)?;
    let mut frames = Vec::new();
    let mut tcps = None;
    let mut prov =
        Provenance::new(Stage::ShotStage).input(Role::Puppet, &req.puppet, &p.content_hash);
    for (i, l) in req.layers.iter().enumerate() {
        // Any layer a DCC wrote will do; its time range, where authored, extends the stage's.
        let stage = usdio::open_stage(l)?;
        if stage.has_authored_time_code_range() {
            frames.extend([stage.start_time_code(), stage.end_time_code()]);
        }
        tcps = tcps.or(usdio::authored_time_codes_per_second(&stage));
        prov = prov.input(Role::Layer(i), l, &file_hash(l)?);
    }
    let meta = LayerMeta {
        time_codes_per_second: tcps.unwrap_or(usdio::DEFAULT_TIME_CODES_PER_SECOND),
        units: p.units,
    };
    let held = held_samples(&req.layers, &p.channel_names());
    for w in &held {
        log::warn!("{w}");
    }
    let refs: Vec<&Path> = req.layers.iter().map(|p| p.as_path()).collect();
    layers::write_shot_stage(
        &req.out,
        &refs,
        &req.puppet,
        (&p.paths.skel_root, None),
        &frames,
        meta,
        &prov,
    )?;
    let mut all = req.layers.clone();
    all.push(req.puppet.clone());
    Ok(StageOutcome {
        stage: req.out.clone(),
        layers: all,
        held_samples: held,
    })
}
