//! Animation of the rig's channels: [`WeightAnimation`], the time-sampled
//! `blendShapeWeights` of a SkelAnimation, and reading it from any layer
//! that carries it (a ROM, a solve, an artist's edit, a truth layer).
//! Writing weight layers is `layers`' job.

use std::path::Path;

use anyhow::{bail, Context, Result};
use openusd::sdf::Value;
use openusd::usd::PrimPredicate;

use crate::base::frames::{self, Frame};
use crate::usdio::{self, tokens};

/// Animated weights for the channels of one SkelAnimation.
#[derive(Debug, Clone, PartialEq)]
pub struct WeightAnimation {
    /// The SkelAnimation prim.
    pub anim_path: String,
    /// Channel names, in the order of each frame's weights.
    pub channels: Vec<String>,
    /// Time codes, ascending.
    pub frames: Vec<Frame>,
    /// `weights[f][c]`.
    pub weights: Vec<Vec<f64>>,
}

impl WeightAnimation {
    /// The index of a channel by name.
    pub fn channel_index(&self, name: &str) -> Option<usize> {
        self.channels.iter().position(|c| c == name)
    }

    /// The index of a frame.
    pub fn frame_index(&self, frame: Frame) -> Option<usize> {
        frames::frame_index(&self.frames, frame)
    }
}

/// Weights beyond this are no pose (in-betweens extrapolate a little past 1,
/// not by hundreds): a layer holding one is refused, like NaN.
pub const MAX_WEIGHT: f64 = 100.0;

/// Reads the animated weights from a layer (a solve, an edit or a truth
/// layer): the prim holding time-sampled `blendShapeWeights`.
pub fn read_weight_layer(path: &Path) -> Result<WeightAnimation> {
    read_weight_layer_with(path, None)
}

/// As [`read_weight_layer`], for layers that may carry only weights (an
/// artist's edit made over the solve in a DCC): without `blendShapes` of its
/// own, the arrays are in the order of `channels`, the composed animation's.
pub fn read_weight_layer_with(path: &Path, channels: Option<&[String]>) -> Result<WeightAnimation> {
    crate::base::error::naming_file(read_weights(path, channels), path)
}

fn read_weights(path: &Path, channels: Option<&[String]>) -> Result<WeightAnimation> {
    let stage = usdio::open_stage(path)?;
    let mut prims = Vec::new();
    stage.traverse(PrimPredicate::ALL, |p| prims.push(p.as_str().to_string()))?;
    let f = path.display();
    let anim_path = prims
        .into_iter()
        .find(|p| {
            stage
                .prim(p.as_str())
                .map(|pr| {
                    pr.attribute(tokens::BLEND_SHAPE_WEIGHTS)
                        .has_authored_value()
                        .unwrap_or(false)
                })
                .unwrap_or(false)
        })
        .with_context(|| format!("{f}: no prim with blendShapeWeights: not a weight layer"))?;
    let prim = stage.prim(anim_path.as_str())?;
    let own = prim
        .attribute(tokens::BLEND_SHAPES)
        .get::<Value>()?
        .and_then(|v| usdio::token_array(&v));
    let channels = match (own, channels) {
        (Some(c), _) => c,
        (None, Some(c)) => c.to_vec(),
        (None, None) => bail!("{f}: {anim_path} has no blendShapes"),
    };
    let samples = prim
        .attribute(tokens::BLEND_SHAPE_WEIGHTS)
        .time_samples()?
        .unwrap_or_default();
    if samples.is_empty() {
        bail!("{f}: {anim_path}.blendShapeWeights has no time samples");
    }
    let mut frames = Vec::new();
    let mut weights = Vec::new();
    for (t, v) in samples {
        let w = usdio::float_array(&v)
            .with_context(|| format!("{f}: blendShapeWeights at {t} is not a float[]"))?;
        if w.len() != channels.len() {
            bail!(
                "{f}: blendShapeWeights at {t} has {} values for {} blendShapes",
                w.len(),
                channels.len()
            );
        }
        if let Some((k, x)) = w
            .iter()
            .enumerate()
            .find(|(_, x)| !x.is_finite() || x.abs() > MAX_WEIGHT)
        {
            bail!(
                "{f}: blendShapeWeights at {t}: {} is {x:e}; weights must be finite numbers within ±{MAX_WEIGHT}",
                channels[k]
            );
        }
        frames.push(t);
        weights.push(w);
    }
    Ok(WeightAnimation {
        anim_path,
        channels,
        frames,
        weights,
    })
}
