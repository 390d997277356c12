//! `fdls retarget`: solved weights onto another character's SkelAnimation
//! through a channel map, as an over layer on that character.

use std::path::PathBuf;

use anyhow::{Context, Result};
use serde::Serialize;

use crate::layers::{self, retarget::ChannelMap};
use crate::provenance::{check_overwritable, file_hash, Provenance, Role, Stage};
use crate::rig::animation::read_weight_layer;
use crate::usdio::{self, LayerMeta};

/// A retarget (also the flags of `fdls retarget`).
#[derive(Debug, Clone, clap::Args)]
pub struct RetargetRequest {
    /// The solve (a weight layer or a stage).
    #[arg(long)]
    pub solve: PathBuf,
    /// Channel map (TOML): rename, multiplier, offset, clamp, one-to-many.
    #[arg(long)]
    pub map: PathBuf,
    /// The character's UsdSkel puppet.
    #[arg(long)]
    pub to: PathBuf,
    /// Over layer on the character's SkelAnimation.
    #[arg(long)]
    pub out: PathBuf,
}

/// What was written.
#[derive(Debug, Clone, Serialize)]
pub struct RetargetOutcome {
    /// The layer written.
    pub layer: PathBuf,
    /// The character.
    pub character: PathBuf,
    /// Frames written.
    pub frames: usize,
    /// The character's channels.
    pub channels: usize,
}

impl std::fmt::Display for RetargetOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "fdls: retargeted {} frames onto {} channels of {} -> {}",
            self.frames,
            self.channels,
            self.character.display(),
            self.layer.display()
        )
    }
}

impl super::Outcome for RetargetOutcome {}

/// Maps and writes.
pub fn run(req: &RetargetRequest) -> Result<RetargetOutcome> {
    crate::provenance::check_outputs(&[&req.out], &[&req.solve, &req.map, &req.to])?;
    check_overwritable(&req.out)?;
    let map = ChannelMap::read(&req.map)?;
    let src = read_weight_layer(&req.solve)?;
    let character = crate::rig::read::read_puppet(&req.to)?;
    let anim_path = character.paths.animation.clone().with_context(|| {
        format!(
            "{}: the Skeleton has no skel:animationSource to write weights to",
            req.to.display()
        )
    })?;
    let anim = map.apply(&src, &anim_path, &character.channel_names(), &req.map)?;
    let meta = LayerMeta {
        time_codes_per_second: usdio::time_codes_per_second(&usdio::open_stage(&req.solve)?),
        units: character.units,
    };
    let prov = Provenance::new(Stage::Retarget)
        .input(Role::Solve, &req.solve, &file_hash(&req.solve)?)
        .input(Role::Map, &req.map, &file_hash(&req.map)?)
        .input(Role::Character, &req.to, &character.content_hash);
    layers::write_weight_layer(&req.out, &anim, meta, &prov)?;
    Ok(RetargetOutcome {
        layer: req.out.clone(),
        character: req.to.clone(),
        frames: anim.frames.len(),
        channels: anim.channels.len(),
    })
}
