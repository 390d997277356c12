//! How well a marker layout determines each channel of the puppet, before
//! any capture: the markers' coverage of the rig.
//!
//! One frame's markers, with Gaussian error of s_m per coordinate, and a
//! weak prior of one weight unit on every channel (the channel's whole
//! range, so that no variance is infinite) give the posterior covariance
//!
//!   Σ = (Σ_m B_mᵀ B_m / s_m² + I)⁻¹
//!
//! on the linear model g(w) ≈ rest + B w (the primary targets' chords). A
//! channel's posterior standard deviation says how far the markers alone
//! pin its weight: near 0 they fix it, near 1 they say nothing about it.
//! Two channels whose posterior correlation is strongly negative move the
//! markers alike: the markers fix their sum better than their split, so a
//! solve trades one for the other (ICT's eyeSquint and cheekSquint, a
//! blink and a look down). These are where the networks' prior decides,
//! and where anchor poses or a marker added to the layout pay.

use nalgebra::DMatrix;

use super::Puppet;

/// What one channel's markers say of it.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelCoverage {
    /// The channel's index in the puppet.
    pub channel: usize,
    /// Its largest marker displacement at full weight (puppet units).
    pub largest_motion: f64,
    /// Markers it moves by more than a tenth of its largest motion.
    pub markers_moved: usize,
    /// Posterior standard deviation of its weight (weight units, 1 = unknown).
    pub sd: f64,
    /// The channel whose posterior correlation with it is most negative,
    /// and that correlation (None: no channel below zero).
    pub confused_with: Option<(usize, f64)>,
}

/// The coverage of every channel and the posterior correlations.
#[derive(Debug, Clone)]
pub struct Coverage {
    /// Per channel, in the puppet's order.
    pub channels: Vec<ChannelCoverage>,
    /// Posterior correlation of every pair (channels × channels).
    pub correlation: DMatrix<f64>,
}

impl Coverage {
    /// The `n` pairs that move the markers most alike (most negative
    /// posterior correlation: the markers see their sum better than their
    /// split), most confused first: (channel a, channel b, correlation), a < b.
    pub fn alike(&self, n: usize) -> Vec<(usize, usize, f64)> {
        self.pairs(n, -1.0)
    }

    /// The `n` pairs that move the markers most in opposite ways (most
    /// positive correlation: the markers see their difference, as of jaw
    /// left and right; the 0-1 bounds settle most of those), first first.
    pub fn opposed(&self, n: usize) -> Vec<(usize, usize, f64)> {
        self.pairs(n, 1.0)
    }

    fn pairs(&self, n: usize, sign: f64) -> Vec<(usize, usize, f64)> {
        let d = self.channels.len();
        let mut pairs: Vec<(usize, usize, f64)> = (0..d)
            .flat_map(|a| ((a + 1)..d).map(move |b| (a, b)))
            .map(|(a, b)| (a, b, self.correlation[(a, b)]))
            .filter(|p| p.2 * sign > 0.0)
            .collect();
        pairs.sort_by(|x, y| {
            (y.2 * sign)
                .total_cmp(&(x.2 * sign))
                .then((x.0, x.1).cmp(&(y.0, y.1)))
        });
        pairs.truncate(n);
        pairs
    }
}

/// The coverage of `marker_puppet`'s channels by its markers, each with
/// expected error `s[m]` (puppet units; `None`: the marker is left out).
pub fn coverage(marker_puppet: &Puppet, s: &[Option<f64>]) -> Coverage {
    assert_eq!(s.len(), marker_puppet.rest.len(), "one error per marker");
    let basis = marker_puppet.linear_basis();
    let d = basis.ncols();
    let mut information = DMatrix::<f64>::identity(d, d);
    for (m, s) in s.iter().enumerate() {
        let Some(s) = s else { continue };
        let rows = basis.rows(3 * m, 3);
        information += rows.transpose() * rows / (s * s);
    }
    // Symmetric positive definite (identity plus a Gram matrix).
    let sigma = information
        .cholesky()
        .expect("I + BᵀB/s² is positive definite")
        .inverse();
    let sd: Vec<f64> = (0..d).map(|c| sigma[(c, c)].max(0.0).sqrt()).collect();
    let correlation = DMatrix::from_fn(d, d, |a, b| sigma[(a, b)] / (sd[a] * sd[b]));
    let motion = |c: usize, m: usize| -> f64 {
        (0..3)
            .map(|k| basis[(3 * m + k, c)].powi(2))
            .sum::<f64>()
            .sqrt()
    };
    let markers = marker_puppet.rest.len();
    let channels = (0..d)
        .map(|c| {
            let seen = (0..markers).filter(|&m| s[m].is_some());
            let largest_motion = seen.clone().map(|m| motion(c, m)).fold(0.0, f64::max);
            let markers_moved = seen
                .filter(|&m| largest_motion > 0.0 && motion(c, m) > 0.1 * largest_motion)
                .count();
            let confused_with = (0..d)
                .filter(|&o| o != c && correlation[(c, o)] < 0.0)
                .min_by(|&x, &y| correlation[(c, x)].total_cmp(&correlation[(c, y)]))
                .map(|o| (o, correlation[(c, o)]));
            ChannelCoverage {
                channel: c,
                largest_motion,
                markers_moved,
                sd: sd[c],
                confused_with,
            }
        })
        .collect();
    Coverage {
        channels,
        correlation,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::{Channel, Shape};

    /// A puppet of three points and the channels' offsets on them.
    fn puppet(offsets: &[[[f64; 3]; 3]]) -> Puppet {
        let channels = offsets
            .iter()
            .enumerate()
            .map(|(i, o)| Channel {
                name: format!("c{i}"),
                parts: vec![Shape {
                    point_indices: None,
                    offsets: o.to_vec(),
                    inbetweens: Vec::new(),
                }],
            })
            .collect();
        Puppet::for_tests(vec![[0.0; 3]; 3], Vec::new(), channels)
    }

    #[test]
    fn a_channel_no_marker_sees_keeps_the_prior() {
        let p = puppet(&[
            [[1.0, 0.0, 0.0], [0.0; 3], [0.0; 3]],
            [[0.0; 3], [0.0; 3], [0.0; 3]],
        ]);
        let c = coverage(&p, &[Some(0.1), Some(0.1), Some(0.1)]);
        // 1/(1 + 1/0.01) for the seen one; the prior's 1 for the unseen.
        assert!((c.channels[0].sd - (1.0f64 / 101.0).sqrt()).abs() < 1e-12);
        assert!((c.channels[1].sd - 1.0).abs() < 1e-12);
        assert_eq!(c.channels[1].markers_moved, 0);
        assert_eq!(c.channels[0].markers_moved, 1);
        assert!(c.channels[0].confused_with.is_none());
    }

    #[test]
    fn two_channels_moving_a_marker_alike_are_confused() {
        // c0 and c1 move marker 0 the same way; c1 also moves marker 1 a
        // little, which is all that tells them apart; c2 is alone.
        let p = puppet(&[
            [[1.0, 0.0, 0.0], [0.0; 3], [0.0; 3]],
            [[1.0, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0; 3]],
            [[0.0; 3], [0.0; 3], [0.0, 0.0, 1.0]],
        ]);
        let s = [Some(0.1), Some(0.1), Some(0.1)];
        let c = coverage(&p, &s);
        // The closed form: information [[101, 100], [100, 102]] on c0, c1.
        let (a, b, d): (f64, f64, f64) = (101.0, 100.0, 102.0);
        let det = a * d - b * b;
        let rho = -b / (a * d).sqrt();
        assert!((c.channels[0].sd - (d / det).sqrt()).abs() < 1e-9);
        assert!((c.channels[1].sd - (a / det).sqrt()).abs() < 1e-9);
        let (partner, r) = c.channels[0].confused_with.unwrap();
        assert_eq!(partner, 1);
        assert!((r - rho).abs() < 1e-9);
        assert_eq!(c.alike(5), vec![(0, 1, c.correlation[(0, 1)])]);
        assert!(c.opposed(5).is_empty());
        assert!(c.channels[2].sd < 0.1);
        // Without marker 1 nothing tells them apart: the prior alone splits them.
        let blind = coverage(&p, &[Some(0.1), None, Some(0.1)]);
        assert!(blind.channels[0].sd > 0.7 && blind.channels[1].sd > 0.7);
        assert!(blind.correlation[(0, 1)] < -0.99);
    }

    #[test]
    fn opposite_channels_are_opposed_not_alike() {
        // c1 undoes c0 at the one marker they move: only c0 − c1 is seen.
        let p = puppet(&[
            [[1.0, 0.0, 0.0], [0.0; 3], [0.0; 3]],
            [[-1.0, 0.0, 0.0], [0.0; 3], [0.0; 3]],
        ]);
        let c = coverage(&p, &[Some(0.1), Some(0.1), Some(0.1)]);
        assert!(c.alike(5).is_empty());
        let o = c.opposed(5);
        assert_eq!((o[0].0, o[0].1), (0, 1));
        assert!(o[0].2 > 0.99);
        assert!(c.channels[0].confused_with.is_none());
    }
}
