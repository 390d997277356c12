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

#[derive(Debug, Clone)]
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
    /// Per channel compared, in the solve's order.
    pub per_channel: Vec<ChannelError>,
}

#[derive(Debug, Clone, serde::Serialize)]
/// One channel's weight error against the truth.
pub struct ChannelError {
    /// The channel.
    pub channel: String,
    /// Mean absolute error.
    pub mae: f64,
    /// Mean signed error (solve − truth): below 0, the channel reads low.
    pub bias: f64,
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
    // Per channel: Σ|e| and Σe.
    let mut channel = vec![(0.0, 0.0); pairs.len()];
    for (fi, &f) in solve.frames.iter().enumerate() {
        let Some(ti) = truth.frame_index(f) else {
            continue;
        };
        frames += 1;
        for (&(i, j), c) in pairs.iter().zip(&mut channel) {
            let e = solve.weights[fi][i] - truth.weights[ti][j];
            sum += e.abs();
            max = max.max(e.abs());
            c.0 += e.abs();
            c.1 += e;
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
        per_channel: pairs
            .iter()
            .zip(channel)
            .map(|(&(i, _), (abs, signed))| ChannelError {
                channel: solve.channels[i].clone(),
                mae: abs / frames as f64,
                bias: signed / frames as f64,
            })
            .collect(),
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

/// A solve's error at the truth's blinks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlinkPeaks {
    /// Blink-peak error: the mean |error| of the blink channels.
    pub error: f64,
    /// The mean signed error (solve − truth): below 0, blinks read short of closing.
    pub bias: f64,
}

/// The error of the blink channels (names holding "blink") at the truth's
/// peaks above 0.5 (local maxima), over the frames both layers have. None
/// when the truth has no such peak. Per-frame solves and smoothing both tend
/// to miss these 3–12-frame events.
pub fn blink_peaks(solve: &WeightAnimation, truth: &WeightAnimation) -> Option<BlinkPeaks> {
    let errors = blink_peak_errors(solve, truth);
    let n = errors.len() as f64;
    (!errors.is_empty()).then(|| BlinkPeaks {
        error: errors.iter().map(|e| e.abs()).sum::<f64>() / n,
        bias: errors.iter().sum::<f64>() / n,
    })
}

/// The signed error of the blink channels at each of the truth's blink peaks.
fn blink_peak_errors(solve: &WeightAnimation, truth: &WeightAnimation) -> Vec<f64> {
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
                    errors.push(solve.weights[i][sc] - t[f]);
                }
            }
        }
    }
    errors
}
