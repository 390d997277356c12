//! Accuracy figures for a solve: weight error against a truth layer, marker
//! residuals, temporal jitter. Used by `fdls compare`, the demo and the
//! benchmarks, so every number in a note is computed the same way.

pub mod html;
pub mod qc;
pub mod scene;
pub mod sheet;
pub mod viewer;

use anyhow::{bail, Result};

use crate::rig::animation::WeightAnimation;
use crate::solve::FrameSolve;

#[derive(Debug, Clone, Copy)]
/// A solve's weight error against a truth layer.
pub struct WeightError {
    /// Mean absolute weight error over the common frames and channels.
    pub mae: f64,
    /// Largest absolute error.
    pub max_abs: f64,
    /// Frames compared.
    pub frames: usize,
    /// Channels compared.
    pub channels: usize,
}

/// Compares channels by name over the frames both layers have.
pub fn weight_error(solve: &WeightAnimation, truth: &WeightAnimation) -> Result<WeightError> {
    let pairs: Vec<(usize, usize)> = solve
        .channels
        .iter()
        .enumerate()
        .filter_map(|(i, c)| truth.channel_index(c).map(|j| (i, j)))
        .collect();
    if pairs.is_empty() {
        bail!("the solve and the truth share no channel names");
    }
    let (mut sum, mut max, mut n, mut frames) = (0.0, 0.0f64, 0usize, 0usize);
    for (fi, &f) in solve.frames.iter().enumerate() {
        let Some(ti) = truth.frame_index(f) else {
            continue;
        };
        frames += 1;
        for &(i, j) in &pairs {
            let e = (solve.weights[fi][i] - truth.weights[ti][j]).abs();
            sum += e;
            max = max.max(e);
            n += 1;
        }
    }
    if frames == 0 {
        bail!("the solve and the truth share no frames");
    }
    Ok(WeightError {
        mae: sum / n as f64,
        max_abs: max,
        frames,
        channels: pairs.len(),
    })
}

/// Mean |second difference over frames| of the weights: how much a solve
/// shakes frame to frame (truth animation is smooth).
pub fn jitter(anim: &WeightAnimation) -> f64 {
    let w = &anim.weights;
    if w.len() < 3 {
        return 0.0;
    }
    let (mut s, mut n) = (0.0, 0usize);
    for f in 1..w.len() - 1 {
        for ((a, b), c) in w[f - 1].iter().zip(&w[f]).zip(&w[f + 1]) {
            s += (c - 2.0 * b + a).abs();
            n += 1;
        }
    }
    s / n as f64
}

/// RMS marker residual over every marker of every frame, in puppet units.
pub fn marker_rmse(solves: &[FrameSolve]) -> f64 {
    let (mut s, mut n) = (0.0, 0usize);
    for f in solves {
        s += f.rmse * f.rmse * f.markers_used as f64;
        n += f.markers_used;
    }
    if n == 0 {
        0.0
    } else {
        (s / n as f64).sqrt()
    }
}

/// Blink-peak error: the mean |error| of the blink channels (names holding
/// "blink") at the truth's peaks above 0.5 (local maxima), over the frames
/// both layers have. None when the truth has no such peak. Per-frame solves
/// and smoothing both tend to miss these 3–12-frame events.
pub fn blink_peak_error(solve: &WeightAnimation, truth: &WeightAnimation) -> Option<f64> {
    let mut errors = Vec::new();
    for (tc, name) in truth.channels.iter().enumerate() {
        if !name.to_ascii_lowercase().contains("blink") {
            continue;
        }
        let Some(sc) = solve.channel_index(name) else {
            continue;
        };
        let t: Vec<f64> = truth.weights.iter().map(|w| w[tc]).collect();
        for f in 1..t.len().saturating_sub(1) {
            if t[f] > 0.5 && t[f] >= t[f - 1] && t[f] >= t[f + 1] {
                if let Some(i) = solve.frame_index(truth.frames[f]) {
                    errors.push((solve.weights[i][sc] - t[f]).abs());
                }
            }
        }
    }
    (!errors.is_empty()).then(|| errors.iter().sum::<f64>() / errors.len() as f64)
}
