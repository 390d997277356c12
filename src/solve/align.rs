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
