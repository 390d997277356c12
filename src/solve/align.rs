//! Shape alignment with anchor poses (paper §4.4.2, Eq. 5).
//!
//! An anchor is a frame a and the weights w_a the artist says it shows. Its
//! offsets d_a = x_a − g(w_a) are subtracted from every frame: x̃_f = x_f − q_fa ⊙ d_a.
//! For the first anchor q = 1 everywhere (it removes the mask's placement that
//! day); `--neutral-frame F` is that anchor with w_a = 0. x_a is the anchor
//! frame's markers averaged over the frames beside it that hold the pose, so
//! one frame's jitter is not subtracted from every frame.

use anyhow::{bail, Result};

use crate::base::vec3::{dot, sub};
use crate::capture::anchors::Anchor;
use crate::capture::AlignedTrack;
use crate::net::regions::{channel_displacement, moved_markers};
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

/// Per-marker offsets of an anchor, `d_a = x̄_a − g(w_a)`, x̄_a the anchor
/// frame's markers averaged over the frames beside it that hold its pose
/// ([`held_pose`], up to `reach` frames either side of it).
/// Markers seen in none of those take the mean offset of their nearest
/// visible neighbours on the neutral (a mask shift is smooth across the
/// face), and are reported.
pub fn anchor_offsets(
    track: &AlignedTrack,
    marker_puppet: &Puppet,
    anchor: &Anchor,
    names: &[String],
    reach: usize,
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
    let (held_x, held) = held_pose(track, fi, &g, reach);
    if held.len() > 1 {
        log::info!(
            "anchor frame {}: its pose averaged over the {} frames {}-{} that hold it",
            anchor.frame,
            held.len(),
            track.frames[held[0]],
            track.frames[held[held.len() - 1]]
        );
    }
    let x = &held_x;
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

/// A neighbour holds the anchor's pose when, after a rigid fit onto the
/// anchor frame, 90 % of its markers are within this many times
/// √2·σ (σ each marker's jitter) of the anchor frame's...
const HOLD_MOST_SIGMAS: f64 = 3.0;
/// ...none is beyond this many...
const HOLD_ANY_SIGMAS: f64 = 8.0;
/// ...and it is no farther from the anchor's pose than the anchor frame
/// itself, but for this fraction: a frame between two expressions is not
/// averaged with the expressions' edges.
const HOLD_NO_FARTHER: f64 = 0.08;

/// The anchor frame `fi`'s markers averaged over the run of frames around it
/// (at most `reach` either side) that hold its pose, `pose` being the
/// puppet's markers at the anchor's weights; and the frames averaged.
/// Markers are averaged where seen, so one occluded at the anchor frame but
/// seen beside it gets its position.
pub fn held_pose(
    track: &AlignedTrack,
    fi: usize,
    pose: &[[f64; 3]],
    reach: usize,
) -> (Vec<Option<[f64; 3]>>, Vec<usize>) {
    let xa = &track.x[fi];
    let alone = || (xa.clone(), vec![fi]);
    if reach == 0 {
        return alone();
    }
    // Jitter from the frames about the anchor (±10 reaches): the run is
    // judged against what jitter alone would do there.
    let window: Vec<usize> =
        (fi.saturating_sub(10 * reach)..(fi + 10 * reach + 1).min(track.x.len())).collect();
    let local = track.select_indices(&window);
    let sigma: Vec<Option<f64>> = (0..xa.len())
        .map(|m| crate::dataset::noise::marker_jitter(&local, m))
        .collect();
    let Some(typical) = crate::dataset::noise::median(sigma.iter().flatten().copied().collect())
    else {
        return alone();
    };
    let Some(own) = distance_from_neutral(xa, pose) else {
        return alone();
    };
    let holds = |i: usize| -> bool {
        let (mut a, mut b, mut s) = (Vec::new(), Vec::new(), Vec::new());
        for ((p, q), sm) in track.x[i].iter().zip(xa).zip(&sigma) {
            if let (Some(p), Some(q)) = (p, q) {
                a.push(*p);
                b.push(*q);
                s.push(std::f64::consts::SQRT_2 * sm.unwrap_or(typical));
            }
        }
        if a.len() < 3 {
            return false;
        }
        let mut z: Vec<f64> = rigid_residuals(&a, &b)
            .iter()
            .zip(&s)
            .map(|(r, s)| r / s)
            .collect();
        z.sort_by(f64::total_cmp);
        let (most, any) = (z[z.len() * 9 / 10], z[z.len() - 1]);
        most <= HOLD_MOST_SIGMAS
            && any <= HOLD_ANY_SIGMAS
            && distance_from_neutral(&track.x[i], pose)
                .is_some_and(|d| d <= own * (1.0 + HOLD_NO_FARTHER))
    };
    let mut held = vec![fi];
    for step in 1..=reach.min(fi) {
        if !holds(fi - step) {
            break;
        }
        held.push(fi - step);
    }
    for i in (fi + 1..track.x.len()).take(reach) {
        if !holds(i) {
            break;
        }
        held.push(i);
    }
    held.sort_unstable();
    let mean = (0..xa.len())
        .map(|m| {
            let seen: Vec<[f64; 3]> = held.iter().filter_map(|&i| track.x[i][m]).collect();
            let k = seen.len() as f64;
            (!seen.is_empty())
                .then(|| std::array::from_fn(|c| seen.iter().map(|p| p[c]).sum::<f64>() / k))
        })
        .collect();
    (mean, held)
}

/// Applies anchors in turn. The first removes its offsets from every frame
/// (q = 1); later anchors' offsets are weighted by pose similarity
/// q_fa = exp(−‖x_a − x_f‖² / (2 s²)), per frame, measured on the already
/// aligned markers, with `kernel_width` s in puppet units. `global`, the
/// offsets of a neutral from outside the shot (a calibration take), comes
/// first when given, and every anchor is then local.
///
/// A partial anchor speaks only for its channels, so it corrects only the
/// markers they move ([`partial_markers`]), and measures q on those markers
/// alone, with a width that scales with how far its pose moves them
/// (`partial_width`): a blink anchor reaches the shot's other blinks
/// whatever the mouth does, and neither the mouth nor the open eyes.
pub fn align(
    track: &AlignedTrack,
    marker_puppet: &Puppet,
    (global, anchors): (Option<&[[f64; 3]]>, &[Anchor]),
    names: &[String],
    kernel_width: f64,
    hold_reach: usize,
) -> Result<AlignedTrack> {
    let mut out = track.clone();
    if let Some(d) = global {
        for row in out.x.iter_mut() {
            subtract(row, d, 1.0, |_| true);
        }
    }
    for (k, anchor) in anchors.iter().enumerate() {
        let first = k == 0 && global.is_none();
        if first && !anchor.partial.is_empty() {
            bail!(
                "the first anchor (frame {}) is partial, but the first anchor aligns the whole face: put a whole-face anchor (e.g. the neutral) first",
                anchor.frame
            );
        }
        let d = anchor_offsets(&out, marker_puppet, anchor, names, hold_reach)?;
        let xa = out.x[out.frame_index(anchor.frame).unwrap()].clone();
        let (mine, width) = if anchor.partial.is_empty() {
            (vec![true; xa.len()], kernel_width)
        } else {
            let mine = partial_markers(marker_puppet, &anchor.partial);
            if !mine.contains(&true) {
                log::warn!(
                    "anchor frame {}: partial, but its channels move no marker: it changes nothing",
                    anchor.frame
                );
            } else if !xa.iter().zip(&mine).any(|(p, &m)| m && p.is_some()) {
                // Nothing to measure similarity on: every frame would take it all.
                let theirs: Vec<&str> = (names.iter().zip(&mine))
                    .filter(|(_, &m)| m)
                    .map(|(n, _)| n.as_str())
                    .collect();
                bail!(
                    "anchor frame {}: partial, and none of the markers its channels move ({}) is seen there (occluded, or left out of the shot)",
                    anchor.frame,
                    theirs.join(", ")
                );
            }
            let width = partial_width(marker_puppet, anchor, &mine, kernel_width);
            log::info!(
                "anchor frame {}: partial, on the {} markers its channels move (kernel width {:.2} mm)",
                anchor.frame,
                mine.iter().filter(|&&m| m).count(),
                width * marker_puppet.units.mm_per_unit()
            );
            (mine, width)
        };
        for row in out.x.iter_mut() {
            let q = if first {
                1.0
            } else {
                similarity(row, &xa, &mine, width)
            };
            subtract(row, &d, q, |m| mine[m]);
        }
    }
    Ok(out)
}

/// x_f −= q·d on the visible markers `on` picks.
fn subtract(row: &mut [Option<[f64; 3]>], d: &[[f64; 3]], q: f64, on: impl Fn(usize) -> bool) {
    for (m, (p, dm)) in row.iter_mut().zip(d).enumerate() {
        if let (Some(p), true) = (p, on(m)) {
            for c in 0..3 {
                p[c] -= q * dm[c];
            }
        }
    }
}

/// q_fa = exp(−r²/(2s²)), r² the mean squared distance per marker (over
/// the visible markers of `mine`) between frame f and the anchor frame:
/// per marker, so the width does not depend on how many there are.
fn similarity(row: &[Option<[f64; 3]>], xa: &[Option<[f64; 3]>], mine: &[bool], width: f64) -> f64 {
    let (mut s, mut n) = (0.0, 0usize);
    for ((p, a), _) in row.iter().zip(xa).zip(mine).filter(|(_, &m)| m) {
        if let (Some(p), Some(a)) = (p, a) {
            s += (0..3).map(|c| (p[c] - a[c]).powi(2)).sum::<f64>();
            n += 1;
        }
    }
    (-(s / n.max(1) as f64) / (2.0 * width * width)).exp()
}

/// The markers a partial anchor's `channels` move: by the rule that gives a
/// region its markers (`net::regions::moved_markers`, a tenth of a
/// channel's largest motion at full weight).
pub fn partial_markers(marker_puppet: &Puppet, channels: &[usize]) -> Vec<bool> {
    let mut mine = vec![false; marker_puppet.rest.len()];
    for &c in channels {
        let moved = moved_markers(&channel_displacement(marker_puppet, c));
        for (m, moved) in mine.iter_mut().zip(moved) {
            *m |= moved;
        }
    }
    mine
}

/// A partial anchor's kernel width is this share of the RMS distance its
/// pose moves its markers from the neutral (on the puppet). Its markers are
/// few and all move with the pose, so the whole face's fixed width would
/// reach frames that do not show it. Over the ICT shots and variants, with
/// anchors at each shot's two weakest blinks (`variants.py blink-anchors`),
/// 0.2–0.7 all read the blinks about as well (blink-peak error 0.074–0.061),
/// and the weight MAE stayed at no anchor's to 0.3, then rose (0.0259 at 0.5).
const PARTIAL_WIDTH_SHARE: f64 = 0.3;

/// The kernel width of a partial anchor whose markers are `mine`: a share
/// of how far its pose moves them ([`PARTIAL_WIDTH_SHARE`]), and at least an
/// eighth of the whole face's `kernel_width` (an anchor that says a channel
/// is 0 moves its markers nowhere).
fn partial_width(marker_puppet: &Puppet, anchor: &Anchor, mine: &[bool], kernel_width: f64) -> f64 {
    let g = marker_puppet.evaluate(&anchor.weights);
    let sq: Vec<f64> = (g.iter().zip(&marker_puppet.rest).zip(mine))
        .filter(|(_, &m)| m)
        .map(|((p, r), _)| {
            let d = sub(*p, *r);
            dot(d, d)
        })
        .collect();
    let rms = (sq.iter().sum::<f64>() / sq.len().max(1) as f64).sqrt();
    (PARTIAL_WIDTH_SHARE * rms).max(kernel_width / 8.0)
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
    let sq: f64 = rigid_residuals(&seen, &at_rest).iter().map(|r| r * r).sum();
    Some((sq / seen.len() as f64).sqrt())
}

/// Each point of `a`, moved by the least-squares rigid fit of `a` onto `b`,
/// its distance from its partner in `b`.
fn rigid_residuals(a: &[[f64; 3]], b: &[[f64; 3]]) -> Vec<f64> {
    let fit = super::stabilise::kabsch(a, b, &vec![1.0; a.len()]);
    a.iter()
        .zip(b)
        .map(|(p, q)| {
            let r = fit.apply(*p);
            (0..3).map(|c| (r[c] - q[c]).powi(2)).sum::<f64>().sqrt()
        })
        .collect()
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
    fn a_held_pose_is_averaged_over_its_hold_and_not_past_it() {
        // 30 markers on a 5 × 3 × 2 grid, 1 unit apart.
        let rest: Vec<[f64; 3]> = (0..30)
            .map(|i| [(i % 5) as f64, ((i / 5) % 3) as f64, (i / 15) as f64])
            .collect();
        let mut rng = crate::base::rand::Lcg(7);
        // The actor is not the puppet: fixed offsets of up to 0.5. Frames 0-5
        // hold the neutral with jitter σ 0.01; from 6 on the last five
        // markers move out by 0.3 a frame; marker 1 is occluded at frame 2.
        let mut x: Vec<Vec<Option<[f64; 3]>>> = (0..60)
            .map(|f| {
                rest.iter()
                    .enumerate()
                    .map(|(m, p)| {
                        let out = if m >= 25 && f >= 6 {
                            0.3 * (f - 5) as f64
                        } else {
                            0.0
                        };
                        let actor = 0.5 * (m as f64).sin();
                        Some(std::array::from_fn(|c| {
                            p[c] + 0.01 * rng.normal()
                                + if c == 2 { out } else { 0.0 }
                                + if c == 1 { actor } else { 0.0 }
                        }))
                    })
                    .collect()
            })
            .collect();
        x[2][1] = None;
        let track = AlignedTrack {
            frames: (0..60).map(|f| 1001.0 + f as f64).collect(),
            x,
        };
        let (mean, held) = held_pose(&track, 2, &rest, 10);
        assert_eq!(held, vec![0, 1, 2, 3, 4, 5]);
        // Marker 1, occluded at the anchor frame, is placed from the others.
        let m1 = mean[1].unwrap();
        let want: [f64; 3] = std::array::from_fn(|c| {
            [0, 1, 3, 4, 5]
                .iter()
                .map(|&f| track.x[f][1].unwrap()[c])
                .sum::<f64>()
                / 5.0
        });
        assert!(
            (0..3).all(|c| (m1[c] - want[c]).abs() < 1e-12),
            "{m1:?} {want:?}"
        );
        // No reach: the anchor frame alone.
        let (alone, held) = held_pose(&track, 2, &rest, 0);
        assert_eq!((alone, held), (track.x[2].clone(), vec![2]));
        // Mid-motion, nothing beside it holds the pose.
        assert_eq!(held_pose(&track, 30, &rest, 10).1, vec![30]);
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
