//! Graph features of a region's markers (paper §4.3): pairwise distances,
//! pairwise unit directions and the delta from the neutral pose, normalised
//! with statistics of the training set (stored in the model).
//!
//! For n markers: n(n−1)/2 distances, 3·n(n−1)/2 direction components, 3n
//! deltas (each unordered pair once: the other order carries no information).
//! Distances and directions are invariant to a small slip of the head camera;
//! deltas are the classic blendshape representation.

use serde::{Deserialize, Serialize};

/// Which markers a region sees, as indices into the neutral marker set.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct FeatureSpec {
    /// Marker indices, ascending.
    pub markers: Vec<usize>,
}

impl FeatureSpec {
    /// Unordered marker pairs.
    pub fn pairs(&self) -> usize {
        let n = self.markers.len();
        n * (n - 1) / 2
    }

    /// Feature-vector length.
    pub fn len(&self) -> usize {
        4 * self.pairs() + 3 * self.markers.len()
    }

    /// Whether the region sees no markers.
    pub fn is_empty(&self) -> bool {
        self.markers.is_empty()
    }

    /// Features of one pose into `out` (length `self.len()`).
    pub fn compute(&self, x: &[[f32; 3]], neutral: &[[f32; 3]], out: &mut [f32]) {
        let n = self.markers.len();
        let p = self.pairs();
        let (dist, rest) = out.split_at_mut(p);
        let (dir, delta) = rest.split_at_mut(3 * p);
        let mut k = 0;
        for a in 0..n {
            let xa = x[self.markers[a]];
            for b in a + 1..n {
                let xb = x[self.markers[b]];
                let d = [xa[0] - xb[0], xa[1] - xb[1], xa[2] - xb[2]];
                let l = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-9);
                dist[k] = l;
                dir[3 * k] = d[0] / l;
                dir[3 * k + 1] = d[1] / l;
                dir[3 * k + 2] = d[2] / l;
                k += 1;
            }
        }
        for (a, &m) in self.markers.iter().enumerate() {
            for c in 0..3 {
                delta[3 * a + c] = x[m][c] - neutral[m][c];
            }
        }
    }

    /// Features of many poses, row-major (poses × features).
    pub fn compute_batch(&self, poses: &[Vec<[f32; 3]>], neutral: &[[f32; 3]]) -> Vec<f32> {
        use rayon::prelude::*;
        let f = self.len();
        let mut out = vec![0.0f32; poses.len() * f];
        out.par_chunks_mut(f)
            .zip(poses.par_iter())
            .for_each(|(row, x)| self.compute(x, neutral, row));
        out
    }
}

/// Per-feature mean and standard deviation of the training features.
#[derive(Debug, Clone, PartialEq)]
pub struct Normalizer {
    /// Per-feature mean.
    pub mean: Vec<f32>,
    /// Per-feature 1/std.
    pub inv_std: Vec<f32>,
}

impl Normalizer {
    /// Fits mean and spread of `rows` (each `width` features).
    pub fn fit(rows: &[f32], width: usize) -> Normalizer {
        let n = (rows.len() / width).max(1) as f64;
        let mut mean = vec![0.0f64; width];
        let mut sq = vec![0.0f64; width];
        for r in rows.chunks_exact(width) {
            for (k, &v) in r.iter().enumerate() {
                mean[k] += v as f64;
                sq[k] += (v as f64) * (v as f64);
            }
        }
        let mut inv_std = vec![0.0f32; width];
        for k in 0..width {
            mean[k] /= n;
            let var = (sq[k] / n - mean[k] * mean[k]).max(0.0);
            // A constant feature carries nothing: leave it centred at 0.
            inv_std[k] = if var.sqrt() > 1e-7 {
                (1.0 / var.sqrt()) as f32
            } else {
                0.0
            };
        }
        Normalizer {
            mean: mean.into_iter().map(|m| m as f32).collect(),
            inv_std,
        }
    }

    /// Normalises rows in place.
    pub fn apply(&self, rows: &mut [f32]) {
        let w = self.mean.len();
        for r in rows.chunks_exact_mut(w) {
            for ((x, m), s) in r.iter_mut().zip(&self.mean).zip(&self.inv_std) {
                *x = (*x - m) * s;
            }
        }
    }
}

#[cfg(test)]
#[allow(clippy::float_cmp)] // exact by construction
mod tests {
    use super::*;

    #[test]
    fn features_match_hand_computed_values() {
        // Three markers: a 3-4-5 triangle, moved from a neutral at the origin.
        let x = [[0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [0.0, 4.0, 0.0]];
        let neutral = [[0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [0.0, 3.0, 1.0]];
        let spec = FeatureSpec {
            markers: vec![0, 1, 2],
        };
        assert_eq!(spec.len(), 3 + 9 + 9);
        let mut f = vec![0.0; spec.len()];
        spec.compute(&x, &neutral, &mut f);
        // Distances (0,1) (0,2) (1,2).
        assert_eq!(&f[..3], &[3.0, 4.0, 5.0]);
        // Directions from the second marker of each pair to the first.
        assert_eq!(&f[3..6], &[-1.0, 0.0, 0.0]);
        assert_eq!(&f[6..9], &[0.0, -1.0, 0.0]);
        assert!((f[9] - 0.6).abs() < 1e-6 && (f[10] + 0.8).abs() < 1e-6 && f[11] == 0.0);
        // Deltas from neutral.
        assert_eq!(&f[12..], &[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, -1.0]);
        // A subset of markers sees only its own pairs.
        let sub = FeatureSpec {
            markers: vec![1, 2],
        };
        let mut g = vec![0.0; sub.len()];
        sub.compute(&x, &neutral, &mut g);
        assert_eq!(g[0], 5.0);
    }

    #[test]
    fn normalizer_centres_and_scales() {
        let rows = vec![1.0, 5.0, 3.0, 5.0];
        let n = Normalizer::fit(&rows, 2);
        let mut r = rows.clone();
        n.apply(&mut r);
        assert_eq!(r, vec![-1.0, 0.0, 1.0, 0.0]);
    }
}
