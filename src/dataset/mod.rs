//! Training data for the learned solver (paper §4.1–§4.2).
//!
//! Samples are (markers, weights) pairs. They come from the puppet itself:
//! FACS one-hot animation (each channel alone from 0 to 1, its in-between
//! levels included) and ROM animations read from USD, with markers
//! x = g(w) through the full puppet (correctives included); or from baked
//! pairs exported by the DCC (a marker track and the weights that drove it),
//! where fdls never evaluates the puppet. Then salient samples are selected
//! (Eq. 3) and noise augmentation x + N(0, Σ) is drawn per epoch.

pub mod dense;
pub mod noise;
pub mod salient;

use std::path::Path;

use anyhow::{bail, Context, Result};

use crate::capture::MarkerTrack;
use crate::rig::animation::{read_weight_layer, WeightAnimation};
use crate::rig::markers::MarkerSet;
use crate::rig::Puppet;

/// Where a sample came from, for logs and the manifest.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    /// Every channel ramped alone (§4.1's one-hot FACS animation).
    FacsOneHot,
    /// A range-of-motion animation.
    Rom,
    /// Dense face-like mixtures synthesised from the puppet's channel groups.
    Dense,
    /// Marker/weight pairs baked in the DCC.
    Baked,
}

/// Clean training samples, markers in the neutral set's order, puppet units.
#[derive(Debug, Clone, Default)]
pub struct TrainingSet {
    /// Weights per sample, the puppet's channel order.
    pub weights: Vec<Vec<f32>>,
    /// Markers per sample, the neutral set's order.
    pub markers: Vec<Vec<[f32; 3]>>,
    /// Where each sample came from.
    pub sources: Vec<Source>,
}

impl TrainingSet {
    /// How many samples.
    pub fn len(&self) -> usize {
        self.weights.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.weights.is_empty()
    }

    /// How many samples came from `s`.
    pub fn count(&self, s: Source) -> usize {
        self.sources.iter().filter(|&&x| x == s).count()
    }

    /// Adds weight vectors, with markers from the marker-restricted puppet.
    pub fn add_from_puppet(
        &mut self,
        marker_puppet: &Puppet,
        weights: Vec<Vec<f64>>,
        source: Source,
    ) {
        use rayon::prelude::*;
        let markers: Vec<Vec<[f32; 3]>> = weights
            .par_iter()
            .map(|w| {
                marker_puppet
                    .evaluate(w)
                    .into_iter()
                    .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32])
                    .collect()
            })
            .collect();
        for (w, m) in weights.into_iter().zip(markers) {
            self.weights.push(w.into_iter().map(|x| x as f32).collect());
            self.markers.push(m);
            self.sources.push(source);
        }
    }

    /// Appends another set's samples.
    pub fn extend(&mut self, other: TrainingSet) {
        self.weights.extend(other.weights);
        self.markers.extend(other.markers);
        self.sources.extend(other.sources);
    }

    /// The samples at `idx`.
    pub fn keep(&self, idx: &[usize]) -> TrainingSet {
        TrainingSet {
            weights: idx.iter().map(|&i| self.weights[i].clone()).collect(),
            markers: idx.iter().map(|&i| self.markers[i].clone()).collect(),
            sources: idx.iter().map(|&i| self.sources[i]).collect(),
        }
    }
}

/// FACS one-hot animation: each channel alone, ramped 0 → 1 in `steps`
/// frames, plus a frame at each of its in-between weights.
pub fn facs_one_hot(puppet: &Puppet, steps: usize) -> Vec<Vec<f64>> {
    let d = puppet.channels.len();
    let mut out = vec![vec![0.0; d]];
    for (c, ch) in puppet.channels.iter().enumerate() {
        let mut levels: Vec<f64> = (1..=steps).map(|k| k as f64 / steps as f64).collect();
        for part in &ch.parts {
            levels.extend(
                part.inbetweens
                    .iter()
                    .map(|ib| ib.weight)
                    .filter(|w| (0.0..=1.0).contains(w)),
            );
        }
        levels.sort_by(f64::total_cmp);
        levels.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
        for l in levels {
            let mut w = vec![0.0; d];
            w[c] = l;
            out.push(w);
        }
    }
    out
}

/// A ROM (or any weight animation layer), mapped onto the puppet's channels
/// by name. Channels the ROM does not name are 0; names the puppet lacks are an error.
pub fn rom_weights(puppet: &Puppet, file: &Path) -> Result<Vec<Vec<f64>>> {
    in_puppet_order(puppet, &read_weight_layer(file)?, file)
}

/// A weight animation's frames as full weight vectors in the puppet's channel order.
fn in_puppet_order(puppet: &Puppet, anim: &WeightAnimation, file: &Path) -> Result<Vec<Vec<f64>>> {
    let map: Vec<usize> = anim
        .channels
        .iter()
        .map(|c| {
            puppet.channel_index(c).with_context(|| {
                format!(
                    "{}: channel {c:?} is not a channel of the puppet {}",
                    file.display(),
                    puppet.paths.file.display()
                )
            })
        })
        .collect::<Result<_>>()?;
    Ok(anim
        .weights
        .iter()
        .map(|w| {
            let mut out = vec![0.0; puppet.channels.len()];
            for (&k, &v) in map.iter().zip(w) {
                out[k] = v;
            }
            out
        })
        .collect())
}

/// Baked pairs: a marker track and the weights that drove it, frame by frame
/// (frames present in both; markers missing in a frame make it unusable).
pub fn add_baked(
    set: &mut TrainingSet,
    puppet: &Puppet,
    markers: &MarkerSet,
    track: &MarkerTrack,
    weights_file: &Path,
) -> Result<usize> {
    let anim = read_weight_layer(weights_file)?;
    let w = in_puppet_order(puppet, &anim, weights_file)?;
    let aligned = track.align_to(markers, puppet.units, false)?;
    let mut added = 0;
    for (fi, &f) in anim.frames.iter().enumerate() {
        let Some(ti) = aligned.frame_index(f) else {
            continue;
        };
        let row = &aligned.x[ti];
        if row.iter().any(|p| p.is_none()) {
            continue;
        }
        set.weights.push(w[fi].iter().map(|&x| x as f32).collect());
        set.markers.push(
            row.iter()
                .map(|p| p.map(|p| [p[0] as f32, p[1] as f32, p[2] as f32]).unwrap())
                .collect(),
        );
        set.sources.push(Source::Baked);
        added += 1;
    }
    if added == 0 {
        bail!(
            "{} and {}: no frame has both complete markers and weights",
            track.file.display(),
            weights_file.display()
        );
    }
    Ok(added)
}
