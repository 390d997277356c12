//! The learned solve (paper §4.4): one forward pass of the region networks
//! per frame, jaw first, on the aligned shot.
//!
//! Occluded markers are imputed from the puppet before the forward pass: the
//! frame's matching solve on the markers it does have gives g(w) at the
//! missing ones, shifted by the mean residual of their nearest visible
//! neighbours. The networks then always see a complete, plausible face, so an
//! occlusion costs accuracy near the hole rather than wrecking the frame. A
//! refined solve's second pass fills them from its first round's weights
//! instead ([`Fill::Weights`]), which fit the same markers already.

use std::path::Path;

use anyhow::{bail, Context, Result};

use super::matching::{residual_rmse, MatchingSolver};
use super::FrameSolve;
use crate::base::frames::Frame;
use crate::capture::AlignedTrack;
use crate::net::Model;
use crate::rig::{animation, Puppet};

/// Where the weights come from that fill a frame's occluded markers.
#[derive(Debug, Clone, Copy)]
pub enum Fill<'w> {
    /// The frame's matching solve on the markers it does have.
    MatchingSolve,
    /// Weights already solved for these frames (a refined solve's first
    /// round, fitted to the same markers): no second solve per occluded frame.
    Weights(&'w [Vec<f64>]),
}

/// Fills occluded markers of every frame; returns complete poses and how many were filled.
pub fn impute(
    marker_puppet: &Puppet,
    x: &[Vec<Option<[f64; 3]>>],
    fill: Fill,
) -> (Vec<Vec<[f64; 3]>>, usize) {
    // Each occluded frame's solve starts from the last one's weights (an
    // occlusion lasts frames): the same optimum, the problem being strictly
    // convex, in two or three steps where a cold start took ~15.
    enum Source<'a, 'w> {
        Solve(Box<MatchingSolver<'a>>),
        Weights(&'w [Vec<f64>]),
    }
    let source = match fill {
        Fill::MatchingSolve => Source::Solve(Box::new(MatchingSolver::new(marker_puppet))),
        Fill::Weights(w) => Source::Weights(w),
    };
    let rest = &marker_puppet.rest;
    let d = marker_puppet.channels.len();
    let rows: Vec<(Vec<[f64; 3]>, usize)> = super::in_warm_runs(
        x.len(),
        || vec![0.0; d],
        |f, warm| {
            let row = &x[f];
            if row.iter().all(|p| p.is_some()) {
                return (row.iter().map(|p| p.unwrap()).collect(), 0);
            }
            let visible: Vec<usize> = (0..row.len()).filter(|&m| row[m].is_some()).collect();
            if visible.is_empty() {
                return (rest.clone(), 0);
            }
            let g = match &source {
                Source::Weights(w) => marker_puppet.evaluate(&w[f]),
                Source::Solve(solver) => {
                    *warm = solver.solve_frame(0.0, row, warm).weights;
                    marker_puppet.evaluate(warm)
                }
            };
            let pose = (0..row.len())
                .map(|m| match row[m] {
                    Some(p) => p,
                    None => {
                        let r = super::neighbour_mean(rest, &visible, m, |k| {
                            let x = row[k].unwrap();
                            [x[0] - g[k][0], x[1] - g[k][1], x[2] - g[k][2]]
                        });
                        [g[m][0] + r[0], g[m][1] + r[1], g[m][2] + r[2]]
                    }
                })
                .collect();
            (pose, row.len() - visible.len())
        },
    );
    let filled = rows.iter().map(|(_, n)| n).sum();
    let poses = rows.into_iter().map(|(p, _)| p).collect();
    (poses, filled)
}

/// The raw learned solve of an aligned track of the marker puppet (paper
/// §4.4): occluded markers imputed, then the region networks, jaw first.
/// `jaw_rows` (from [`jaw_override`]) replace the predicted jaw where given;
/// `jaw_only` is the jaw pass (every other channel 0). `noise_scale`: how
/// many times noisier than the model's noise model the shot is tracked, for a
/// noise-conditioned model (`JitterCheck::read_as`; others ignore it).
pub fn predict_weights(
    marker_puppet: &Puppet,
    track: &AlignedTrack,
    model: &Model,
    (jaw_rows, jaw_only): (Option<&[Option<Vec<f32>>]>, bool),
    fill: Fill,
    noise_scale: f64,
) -> Result<Vec<Vec<f64>>> {
    let t0 = std::time::Instant::now();
    let (poses, filled) = impute(marker_puppet, &track.x, fill);
    // Per pass at debug level: a refined solve runs the networks twice per
    // temporal block; the solve reports the shot's count once.
    log::debug!(
        "imputation of {filled} occluded marker position(s): {:.3} s",
        t0.elapsed().as_secs_f64()
    );
    let to32 = |r: &[[f64; 3]]| -> Vec<[f32; 3]> {
        r.iter()
            .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32])
            .collect()
    };
    let poses32: Vec<Vec<[f32; 3]>> = poses.iter().map(|r| to32(r)).collect();
    let neutral = to32(&marker_puppet.rest);
    if jaw_only {
        model.predict_jaw(&poses32, &neutral, noise_scale)
    } else {
        model.predict(&poses32, &neutral, jaw_rows, noise_scale)
    }
}

/// [`predict_weights`] with each frame's marker residual: the raw solve's
/// frames.
pub fn predict_track(
    marker_puppet: &Puppet,
    track: &AlignedTrack,
    model: &Model,
    (jaw_rows, jaw_only): (Option<&[Option<Vec<f32>>]>, bool),
    noise_scale: f64,
) -> Result<Vec<FrameSolve>> {
    let weights = predict_weights(
        marker_puppet,
        track,
        model,
        (jaw_rows, jaw_only),
        Fill::MatchingSolve,
        noise_scale,
    )?;
    Ok(track
        .frames
        .iter()
        .zip(weights)
        .zip(&track.x)
        .map(|((&f, w), x)| FrameSolve {
            frame: f,
            rmse: residual_rmse(marker_puppet, &w, x),
            weights: w,
            markers_used: x.iter().filter(|p| p.is_some()).count(),
        })
        .collect())
}

/// The jaw channels of a layer, per shot frame (None where the layer has no sample).
pub fn jaw_override(
    path: &Path,
    model: &Model,
    frames: &[Frame],
    channels: &[String],
) -> Result<Vec<Option<Vec<f32>>>> {
    let a = animation::read_weight_layer_with(path, Some(channels))?;
    log::info!(
        "jaw from {}",
        crate::usdio::layer_stack(path)?
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(" over ")
    );
    let idx: Vec<usize> = model
        .manifest
        .jaw_channels
        .iter()
        .map(|c| {
            a.channel_index(c)
                .with_context(|| format!("{}: no jaw channel {c:?} in the layer", path.display()))
        })
        .collect::<Result<_>>()?;
    let rows: Vec<Option<Vec<f32>>> = frames
        .iter()
        .map(|&f| {
            a.frame_index(f)
                .map(|i| idx.iter().map(|&k| a.weights[i][k] as f32).collect())
        })
        .collect();
    if rows.iter().all(|r| r.is_none()) {
        bail!(
            "{}: the jaw layer has no sample on any solved frame",
            path.display()
        );
    }
    let missing = rows.iter().filter(|r| r.is_none()).count();
    if missing > 0 {
        log::warn!(
            "{}: no jaw sample on {missing} solved frame(s); those use the predicted jaw",
            path.display()
        );
    }
    Ok(rows)
}
