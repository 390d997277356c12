//! USD output: animated weight channels as `over` layers, and shot stages.
//!
//! A weight layer holds only `over` prims: the puppet's SkelAnimation with
//! `uniform token[] blendShapes` and time-sampled `float[] blendShapeWeights`.
//! USD resolves time samples per attribute from the strongest layer that has
//! any, so a layer's samples replace a weaker layer's wholesale; every layer
//! fdls writes therefore carries complete weight arrays (all channels) for
//! every frame it covers, and an artist's layer above it wins wherever it has
//! samples.
//!
//! A shot stage is a layer whose sublayers are, strongest first, any edit
//! layers, the solve, and the puppet: it opens animated in any USD-aware DCC.

pub mod anchors;
pub mod merge;
pub mod retarget;

use std::path::{Component, Path, PathBuf};

use anyhow::{bail, Context, Result};
use openusd::sdf::{Specifier, Value};
use openusd::usd::PrimPredicate;

use crate::atomic;
use crate::provenance::Provenance;
use crate::usdio::{self, LayerBuilder, StageUnits};

/// Animated weights for the channels of one SkelAnimation.
#[derive(Debug, Clone, PartialEq)]
pub struct WeightAnimation {
    pub anim_path: String,
    pub channels: Vec<String>,
    pub frames: Vec<f64>,
    /// `weights[f][c]`.
    pub weights: Vec<Vec<f64>>,
}

/// Layer-level timing and units.
#[derive(Debug, Clone, Copy)]
pub struct LayerMeta {
    pub time_codes_per_second: f64,
    pub units: StageUnits,
}

impl WeightAnimation {
    pub fn channel_index(&self, name: &str) -> Option<usize> {
        self.channels.iter().position(|c| c == name)
    }

    pub fn frame_index(&self, frame: f64) -> Option<usize> {
        self.frames.iter().position(|&f| (f - frame).abs() < 1e-6)
    }
}

fn set_time_meta(b: &mut LayerBuilder, frames: &[f64], meta: LayerMeta) {
    let start = frames.iter().copied().fold(f64::INFINITY, f64::min);
    let end = frames.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if start.is_finite() {
        b.layer_meta("startTimeCode", Value::Double(start));
        b.layer_meta("endTimeCode", Value::Double(end));
    }
    b.layer_meta(
        "timeCodesPerSecond",
        Value::Double(meta.time_codes_per_second),
    );
    b.layer_meta("framesPerSecond", Value::Double(meta.time_codes_per_second));
    b.layer_meta("upAxis", Value::Token(meta.units.up_axis.token().into()));
    b.layer_meta("metersPerUnit", Value::Double(meta.units.meters_per_unit));
}

/// Writes the weight layer atomically, refusing to replace a file fdls did not write.
pub fn write_weight_layer(
    path: &Path,
    anim: &WeightAnimation,
    meta: LayerMeta,
    prov: &Provenance,
) -> Result<()> {
    atomic::check_overwritable(path)?;
    if anim.frames.is_empty() {
        bail!(
            "{}: nothing to write: no frames were solved",
            path.display()
        );
    }
    let mut b = LayerBuilder::new();
    set_time_meta(&mut b, &anim.frames, meta);
    b.layer_meta("customLayerData", prov.to_custom_layer_data());
    b.prim(&anim.anim_path, Specifier::Over, None)?;
    b.attr(
        &anim.anim_path,
        "blendShapes",
        "token[]",
        true,
        false,
        usdio::tokens(&anim.channels),
    )?;
    let samples = anim
        .frames
        .iter()
        .zip(&anim.weights)
        .map(|(&f, w)| (f, usdio::float_vec(w)))
        .collect();
    b.attr_samples(&anim.anim_path, "blendShapeWeights", "float[]", samples)?;
    b.write(path)
}

/// Reads the animated weights from a layer (a solve, an edit or a truth
/// layer): the prim holding time-sampled `blendShapeWeights`.
pub fn read_weight_layer(path: &Path) -> Result<WeightAnimation> {
    read_weight_layer_with(path, None)
}

/// As [`read_weight_layer`], for layers that may carry only weights (an
/// artist's edit made over the solve in a DCC): without `blendShapes` of its
/// own, the arrays are in the order of `channels`, the composed animation's.
pub fn read_weight_layer_with(path: &Path, channels: Option<&[String]>) -> Result<WeightAnimation> {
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
                    pr.attribute("blendShapeWeights")
                        .has_authored_value()
                        .unwrap_or(false)
                })
                .unwrap_or(false)
        })
        .with_context(|| format!("{f}: no prim with blendShapeWeights: not a weight layer"))?;
    let prim = stage.prim(anim_path.as_str())?;
    let own = prim
        .attribute("blendShapes")
        .get::<Value>()?
        .and_then(|v| usdio::token_array(&v));
    let channels = match (own, channels) {
        (Some(c), _) => c,
        (None, Some(c)) => c.to_vec(),
        (None, None) => bail!("{f}: {anim_path} has no blendShapes"),
    };
    let samples = prim
        .attribute("blendShapeWeights")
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

/// Path of `target` relative to the directory `from_dir` (both made absolute).
pub fn relative_path(target: &Path, from_dir: &Path) -> PathBuf {
    let abs = |p: &Path| -> PathBuf {
        let p = if p.is_absolute() {
            p.to_path_buf()
        } else {
            std::env::current_dir().unwrap_or_default().join(p)
        };
        let mut out = PathBuf::new();
        for c in p.components() {
            match c {
                Component::ParentDir => {
                    out.pop();
                }
                Component::CurDir => {}
                c => out.push(c),
            }
        }
        out
    };
    let (t, d) = (abs(target), abs(from_dir));
    let tc: Vec<_> = t.components().collect();
    let dc: Vec<_> = d.components().collect();
    let common = tc.iter().zip(&dc).take_while(|(a, b)| a == b).count();
    let mut out = PathBuf::new();
    for _ in common..dc.len() {
        out.push("..");
    }
    for c in &tc[common..] {
        out.push(c);
    }
    out
}

/// Writes a shot stage: sublayers `layers` (strongest first) over the puppet.
pub fn write_shot_stage(
    path: &Path,
    layers: &[&Path],
    puppet: &Path,
    default_prim: &str,
    frames: &[f64],
    meta: LayerMeta,
    prov: &Provenance,
) -> Result<()> {
    atomic::check_overwritable(path)?;
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let mut subs: Vec<String> = layers
        .iter()
        .map(|l| relative_path(l, dir).display().to_string())
        .collect();
    subs.push(relative_path(puppet, dir).display().to_string());
    let mut b = LayerBuilder::new();
    set_time_meta(&mut b, frames, meta);
    b.layer_meta(
        "defaultPrim",
        Value::Token(default_prim.trim_start_matches('/').into()),
    );
    b.layer_meta("customLayerData", prov.to_custom_layer_data());
    b.layer_meta("subLayers", Value::StringVec(subs));
    b.write(path)
}
