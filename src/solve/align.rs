//! Shape alignment with anchor poses (paper §4.4.2, Eq. 5).
//!
//! An anchor is a frame a and the weights w_a the artist says it shows. Its
//! offsets d_a = x_a − g(w_a) are subtracted from every frame: x̃_f = x_f − q_fa ⊙ d_a.
//! For the first anchor q = 1 everywhere (it removes the mask's placement that
//! day); `--neutral-frame F` is that anchor with w_a = 0.

use anyhow::{bail, Result};

use crate::capture::anchors::Anchor;
use crate::capture::AlignedTrack;
use crate::rig::Puppet;

/// The offsets of a neutral pose `x` seen outside the shot (a calibration
/// take's robust mean, `None` where never seen) from the puppet's neutral,
/// filled from neighbours like an anchor's.
pub fn neutral_offsets(x: &[Option<[f64; 3]>], marker_puppet: &Puppet) -> Result<Vec<[f64; 3]>> {
    let known: Vec<usize> = (0..x.len()).filter(|&m| x[m].is_some()).collect();
    if known.is_empty() {
        bail!("no marker is visible");
    }
    let rest = &marker_puppet.rest;
    let mut d = vec![[0.0; 3]; x.len()];
    for &m in &known {
        let p = x[m].unwrap();
        d[m] = [p[0] - rest[m][0], p[1] - rest[m][1], p[2] - rest[m][2]];
    }
    for m in 0..x.len() {
        if x[m].is_none() {
            d[m] = super::neighbour_mean(rest, &known, m, |k| d[k]);
        }
    }
    Ok(d)
}

/// Per-marker offsets of an anchor, `d_a = x_a − g(w_a)`. Markers occluded at
/// the anchor frame take the mean offset of their nearest visible neighbours
/// on the neutral (a mask shift is smooth across the face), and are reported.
pub fn anchor_offsets(
    track: &AlignedTrack,
    marker_puppet: &Puppet,
    anchor: &Anchor,
    names: &[String],
) -> Result<Vec<[f64; 3]>> {
    let Some(fi) = track.frame_index(anchor.frame) else {
        bail!(
            "anchor frame {} is not in the shot (frames {}-{})",
            anchor.frame,
            track.frames.first().copied().unwrap_or(0.0),
            track.frames.last().copied().unwrap_or(0.0)
        );
    };
    let g = marker_puppet.evaluate(&anchor.weights);
    let x = &track.x[fi];
    let known: Vec<usize> = (0..x.len()).filter(|&m| x[m].is_some()).collect();
    if known.is_empty() {
        bail!("anchor frame {}: no marker is visible", anchor.frame);
    }
    let mut d = vec![[0.0; 3]; x.len()];
    for &m in &known {
        let p = x[m].unwrap();
        d[m] = [p[0] - g[m][0], p[1] - g[m][1], p[2] - g[m][2]];
    }
    let mut filled = Vec::new();
    for m in 0..x.len() {
        if x[m].is_some() {
            continue;
        }
        d[m] = super::neighbour_mean(&marker_puppet.rest, &known, m, |k| d[k]);
        // A marker the shot never shows (left out with --exclude-markers)
        // needs no offset, so it is not reported at every anchor.
        if track.x.iter().any(|row| row[m].is_some()) {
            filled.push(names[m].clone());
        }
    }
    if !filled.is_empty() {
        log::warn!(
            "anchor frame {}: {} marker(s) occluded there take their neighbours' offset: {}",
            anchor.frame,
            filled.len(),
            filled.join(", ")
        );
    }
    Ok(d)
}

/// Applies anchors in turn. The first removes its offsets from every frame
/// (q = 1); later anchors' offsets are weighted by pose similarity
/// q_fa = exp(−‖x_a − x_f‖² / (2 s²)), per frame, measured on the already
/// aligned markers, with `kernel_width` s in puppet units. `global`, the
/// offsets of a neutral from outside the shot (a calibration take), comes
/// first when given, and every anchor is then local.
pub fn align(
    track: &AlignedTrack,
    marker_puppet: &Puppet,
    (global, anchors): (Option<&[[f64; 3]]>, &[Anchor]),
    names: &[String],
    kernel_width: f64,
) -> Result<AlignedTrack> {
    let mut out = track.clone();
    if let Some(d) = global {
        for row in out.x.iter_mut() {
            for (p, dm) in row.iter_mut().zip(d) {
                if let Some(p) = p {
                    p[0] -= dm[0];
                    p[1] -= dm[1];
                    p[2] -= dm[2];
                }
            }
        }
    }
    for (k, anchor) in anchors.iter().enumerate() {
        let d = anchor_offsets(&out, marker_puppet, anchor, names)?;
        let xa = out.x[out.frame_index(anchor.frame).unwrap()].clone();
        for row in out.x.iter_mut() {
            let q = if k == 0 && global.is_none() {
                1.0
            } else {
                let (mut s, mut n) = (0.0, 0usize);
                for (p, a) in row.iter().zip(&xa) {
                    if let (Some(p), Some(a)) = (p, a) {
                        s += (0..3).map(|c| (p[c] - a[c]).powi(2)).sum::<f64>();
                        n += 1;
                    }
                }
                // Mean squared distance per marker keeps the width independent of marker count.
                (-(s / n.max(1) as f64) / (2.0 * kernel_width * kernel_width)).exp()
            };
            for (p, dm) in row.iter_mut().zip(&d) {
                if let Some(p) = p {
                    p[0] -= q * dm[0];
                    p[1] -= q * dm[1];
                    p[2] -= q * dm[2];
                }
            }
        }
    }
    Ok(out)
}

/// A neutral anchor this far (mm) farther from the puppet's neutral than the
/// shot's closest frame is warned of. On sh060 and sh010 a neutral frame
/// 0.5 mm farther already doubled the solve's weight error; the frames the
/// shots name as neutral sit within 0.2 mm of their closest.
pub const NEUTRAL_EXCESS_MM: f64 = 0.75;

/// Frames a long shot is sampled down to when looking for its most neutral.
const NEUTRAL_SEARCH_FRAMES: usize = 4096;

/// How far one frame's markers are from the puppet's neutral `rest`: RMS
/// (puppet units) after the rigid fit of its visible markers onto their
/// rest positions. The actor's and the mask's fixed difference stays in it;
/// an expression adds to it. `None` with fewer than 3 markers visible.
pub fn distance_from_neutral(x: &[Option<[f64; 3]>], rest: &[[f64; 3]]) -> Option<f64> {
    let (seen, at_rest): (Vec<[f64; 3]>, Vec<[f64; 3]>) = x
        .iter()
        .zip(rest)
        .filter_map(|(p, r)| p.map(|p| (p, *r)))
        .unzip();
    if seen.len() < 3 {
        return None;
    }
    let fit = super::stabilise::kabsch(&seen, &at_rest, &vec![1.0; seen.len()]);
    let sq: f64 = seen
        .iter()
        .zip(&at_rest)
        .map(|(p, r)| {
            let q = fit.apply(*p);
            (0..3).map(|c| (q[c] - r[c]).powi(2)).sum::<f64>()
        })
        .sum();
    Some((sq / seen.len() as f64).sqrt())
}

/// A neutral anchor's frame beside the shot's frame closest to neutral.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NeutralCheck {
    /// The anchor frame's [`distance_from_neutral`], puppet units.
    pub distance: f64,
    /// The shot's frame closest to neutral (of at most 4,096 evenly spaced).
    pub closest_frame: crate::base::frames::Frame,
    /// Its distance, puppet units.
    pub closest: f64,
}

/// How neutral the anchor frame `frame` of `track` looks beside the rest of
/// the shot; `None` where the frame is not in the track or too few of its
/// markers are seen.
pub fn neutral_check(
    track: &AlignedTrack,
    rest: &[[f64; 3]],
    frame: crate::base::frames::Frame,
) -> Option<NeutralCheck> {
    use rayon::prelude::*;
    let fi = track.frame_index(frame)?;
    let distance = distance_from_neutral(&track.x[fi], rest)?;
    let step = track.x.len().div_ceil(NEUTRAL_SEARCH_FRAMES).max(1);
    let (closest_frame, closest) = (0..track.x.len())
        .into_par_iter()
        .step_by(step)
        .filter_map(|i| Some((track.frames[i], distance_from_neutral(&track.x[i], rest)?)))
        .chain(rayon::iter::once((frame, distance)))
        .min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.total_cmp(&b.0)))?;
    Some(NeutralCheck {
        distance,
        closest_frame,
        closest,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Four markers at the corners of a tetrahedron, 1 unit across.
    fn rest() -> Vec<[f64; 3]> {
        vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
        ]
    }

    #[test]
    fn distance_from_neutral_ignores_rigid_motion_and_occlusion() {
        let rest = rest();
        // Turned 90° about z and moved: still the neutral.
        let turned: Vec<Option<[f64; 3]>> = rest
            .iter()
            .map(|p| Some([5.0 - p[1], 2.0 + p[0], p[2] - 1.0]))
            .collect();
        assert!(distance_from_neutral(&turned, &rest).unwrap() < 1e-12);
        // One marker moved 0.4 along x, the others occluded but for two:
        // too few to fit.
        let few = vec![Some([0.4, 0.0, 0.0]), None, Some([0.0, 1.0, 0.0]), None];
        assert_eq!(distance_from_neutral(&few, &rest), None);
        // An expression: the last marker 0.4 out. The rigid fit takes some
        // of it, so the distance is above 0 and below the 0.2 RMS unfitted.
        let mut moved: Vec<Option<[f64; 3]>> = rest.iter().map(|p| Some(*p)).collect();
        moved[3] = Some([0.0, 0.0, 1.4]);
        let d = distance_from_neutral(&moved, &rest).unwrap();
        assert!(d > 0.05 && d < 0.2, "{d}");
    }

    #[test]
    fn neutral_check_finds_the_shot_frame_closest_to_neutral() {
        let rest = rest();
        let pose = |out: f64| -> Vec<Option<[f64; 3]>> {
            let mut x: Vec<Option<[f64; 3]>> = rest.iter().map(|p| Some(*p)).collect();
            x[3] = Some([0.0, 0.0, 1.0 + out]);
            x
        };
        let track = AlignedTrack {
            frames: vec![1001.0, 1002.0, 1003.0, 1004.0],
            x: vec![pose(0.3), pose(0.05), pose(0.6), pose(0.2)],
        };
        let c = neutral_check(&track, &rest, 1003.0).unwrap();
        assert_eq!(c.closest_frame.to_bits(), 1002.0f64.to_bits());
        assert!(c.distance > c.closest, "{c:?}");
        let at_1003 = distance_from_neutral(&track.x[2], &rest).unwrap();
        assert_eq!(c.distance.to_bits(), at_1003.to_bits());
        // The closest frame checks as its own closest.
        let own = neutral_check(&track, &rest, 1002.0).unwrap();
        assert_eq!(own.closest_frame.to_bits(), 1002.0f64.to_bits());
        assert_eq!(own.closest.to_bits(), own.distance.to_bits());
        assert_eq!(neutral_check(&track, &rest, 999.0), None);
    }
}
