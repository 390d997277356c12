//! Salient sample selection (paper §4.2, Eq. 3).
//!
//! Samples are visited in order; a sample is kept when its similarity to
//! every sample kept so far is below the threshold σ, with the RBF kernel
//! k(x, y) = exp(−d²/(2ℓ²)), d the RMS marker distance between the two poses.
//! A run of near-identical poses (a long neutral hold) thus keeps one of them,
//! as the paper describes; larger σ keeps more. ℓ is in millimetres so the
//! same setting works for any puppet's units.

use super::TrainingSet;

#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
/// Salient selection's settings (`[salient]` in the training config).
pub struct SalientConfig {
    /// Similarity threshold σ in (0, 1]; 1 keeps everything.
    pub sigma: f64,
    /// Kernel width ℓ, millimetres of RMS marker distance.
    pub length_mm: f64,
}

impl Default for SalientConfig {
    fn default() -> Self {
        SalientConfig {
            sigma: 0.3,
            length_mm: 0.1,
        }
    }
}

/// Indices of the salient samples, in order.
pub fn select(set: &TrainingSet, cfg: &SalientConfig, mm_per_unit: f64) -> Vec<usize> {
    if cfg.sigma >= 1.0 {
        return (0..set.len()).collect();
    }
    let l = cfg.length_mm / mm_per_unit;
    let inv = 1.0 / (2.0 * l * l);
    // k >= σ  <=>  d² <= −ln(σ)·2ℓ²: compare squared distances directly.
    let limit = -(cfg.sigma.ln()) / inv;
    let flat: Vec<Vec<f32>> = set
        .markers
        .iter()
        .map(|m| m.iter().flat_map(|p| p.iter().copied()).collect())
        .collect();
    let n_markers = set.markers.first().map(|m| m.len()).unwrap_or(1) as f64;
    let mut kept: Vec<usize> = Vec::new();
    for i in 0..flat.len() {
        let xi = &flat[i];
        let similar = kept.iter().rev().any(|&j| {
            let d2: f32 = xi
                .iter()
                .zip(&flat[j])
                .map(|(a, b)| (a - b) * (a - b))
                .sum();
            (d2 as f64 / n_markers) <= limit
        });
        if !similar {
            kept.push(i);
        }
    }
    kept
}

#[cfg(test)]
mod tests {
    use super::super::{Source, TrainingSet};
    use super::*;

    #[test]
    fn a_neutral_hold_keeps_one_pose_and_distinct_poses_survive() {
        let mut set = TrainingSet::default();
        for k in 0..50 {
            // 40 near-identical neutral frames, then 10 clearly different poses.
            let x = if k < 40 {
                0.0001 * k as f32
            } else {
                0.5 * (k - 39) as f32
            };
            set.markers.push(vec![[x, 0.0, 0.0], [0.0, x, 0.0]]);
            set.weights.push(vec![0.0]);
            set.sources.push(Source::Rom);
        }
        let kept = select(
            &set,
            &SalientConfig {
                sigma: 0.3,
                length_mm: 0.5,
            },
            10.0,
        );
        assert_eq!(kept.len(), 11, "{kept:?}");
        assert_eq!(kept[0], 0);
        let all = select(
            &set,
            &SalientConfig {
                sigma: 1.0,
                length_mm: 0.5,
            },
            10.0,
        );
        assert_eq!(all.len(), 50);
    }
}
