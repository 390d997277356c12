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
        n * n.saturating_sub(1) / 2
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
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU has AVX-512F.
                return unsafe { features_avx512(self, x, neutral, out) };
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU has AVX2.
                return unsafe { features_avx2(self, x, neutral, out) };
            }
        }
        features(self, x, neutral, out);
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

/// The features of one pose. The markers are gathered into one array per
/// axis first, so that each marker's pairs with the later ones are a
/// contiguous loop that vectorises (the square root and the three divisions
/// per pair dominate); every value is computed as written, in this order.
#[inline(always)]
fn features(spec: &FeatureSpec, x: &[[f32; 3]], neutral: &[[f32; 3]], out: &mut [f32]) {
    const ON_STACK: usize = 64;
    let markers = &spec.markers;
    let (n, p) = (markers.len(), spec.pairs());
    let (mut stack, mut heap) = ([[0.0f32; ON_STACK]; 3], Vec::new());
    let axes: [&mut [f32]; 3] = if n <= ON_STACK {
        let [a, b, c] = &mut stack;
        [&mut a[..n], &mut b[..n], &mut c[..n]]
    } else {
        heap.resize(3 * n, 0.0);
        let (a, rest) = heap.split_at_mut(n);
        let (b, c) = rest.split_at_mut(n);
        [a, b, c]
    };
    let [px, py, pz] = axes;
    for (i, &m) in markers.iter().enumerate() {
        [px[i], py[i], pz[i]] = x[m];
    }
    let (dist, rest) = out.split_at_mut(p);
    let (dir, delta) = rest.split_at_mut(3 * p);
    // One marker's unit directions to the later ones, per axis; interleaved after.
    let mut unit = [[0.0f32; ON_STACK]; 3];
    let mut k = 0;
    for a in 0..n {
        let later = n - a - 1;
        let (xa, ya, za) = (px[a], py[a], pz[a]);
        let dist = &mut dist[k..k + later];
        for start in (0..later).step_by(ON_STACK) {
            let len = (later - start).min(ON_STACK);
            let (b0, b1) = (a + 1 + start, a + 1 + start + len);
            let others = px[b0..b1].iter().zip(&py[b0..b1]).zip(&pz[b0..b1]);
            let [ux, uy, uz] = &mut unit;
            let units = ux[..len].iter_mut().zip(&mut uy[..len]).zip(&mut uz[..len]);
            let lengths = dist[start..start + len].iter_mut();
            for ((((&xb, &yb), &zb), l_out), ((ux, uy), uz)) in others.zip(lengths).zip(units) {
                let d = [xa - xb, ya - yb, za - zb];
                let l = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-9);
                *l_out = l;
                *ux = d[0] / l;
                *uy = d[1] / l;
                *uz = d[2] / l;
            }
            let dir = dir[3 * (k + start)..3 * (k + start + len)].chunks_exact_mut(3);
            for (j, dir) in dir.enumerate() {
                dir.copy_from_slice(&[unit[0][j], unit[1][j], unit[2][j]]);
            }
        }
        k += later;
    }
    for (a, &m) in markers.iter().enumerate() {
        for c in 0..3 {
            delta[3 * a + c] = x[m][c] - neutral[m][c];
        }
    }
}

/// [`features`] compiled for AVX-512 (the same operations, so the same bits).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn features_avx512(
    spec: &FeatureSpec,
    x: &[[f32; 3]],
    neutral: &[[f32; 3]],
    out: &mut [f32],
) {
    features(spec, x, neutral, out)
}

/// [`features`] compiled for AVX2 (the same operations, so the same bits).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn features_avx2(spec: &FeatureSpec, x: &[[f32; 3]], neutral: &[[f32; 3]], out: &mut [f32]) {
    features(spec, x, neutral, out)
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
    fn every_pair_is_computed_as_written_on_any_count_of_markers() {
        // 1, 2, 29 (a region) and 70 markers (past the stack arrays), in a
        // scattered order: against the pairwise loop written plainly.
        let pose: Vec<[f32; 3]> = (0..80)
            .map(|i| [0, 1, 2].map(|c| ((i * 7 + c * 3) as f32 * 0.61).sin() * 4.0))
            .collect();
        let neutral: Vec<[f32; 3]> = pose
            .iter()
            .map(|p| [p[0] * 0.9, p[1], p[2] + 0.1])
            .collect();
        for n in [1usize, 2, 29, 70] {
            let markers: Vec<usize> = (0..n).map(|i| (i * 37) % 80).collect();
            let spec = FeatureSpec {
                markers: markers.clone(),
            };
            let mut got = vec![f32::NAN; spec.len()];
            spec.compute(&pose, &neutral, &mut got);
            let (mut dist, mut dir, mut delta) = (Vec::new(), Vec::new(), Vec::new());
            for a in 0..n {
                for b in a + 1..n {
                    let (p, q) = (pose[markers[a]], pose[markers[b]]);
                    let d = [p[0] - q[0], p[1] - q[1], p[2] - q[2]];
                    let l = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-9);
                    dist.push(l);
                    dir.extend([d[0] / l, d[1] / l, d[2] / l]);
                }
            }
            for &m in &markers {
                delta.extend((0..3).map(|c| pose[m][c] - neutral[m][c]));
            }
            let want: Vec<f32> = [dist, dir, delta].concat();
            assert_eq!(got, want, "{n} markers");
            // The baseline build's loop too (what `compute` runs without
            // AVX-512 or AVX2), and the AVX2 one where an AVX-512 CPU has
            // `compute` run another.
            let mut baseline = vec![f32::NAN; spec.len()];
            features(&spec, &pose, &neutral, &mut baseline);
            assert_eq!(baseline, want, "{n} markers, baseline");
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx2") {
                let mut avx2 = vec![f32::NAN; spec.len()];
                // SAFETY: the CPU has AVX2.
                unsafe { features_avx2(&spec, &pose, &neutral, &mut avx2) };
                assert_eq!(avx2, want, "{n} markers, AVX2");
            }
        }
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
