//! Tracking glitches: a marker on one frame that the puppet cannot put
//! where the track says, by far more than the fit leaves anywhere else (a
//! tracker that jumped to the neighbouring dot, two labels swapped, a point
//! dropped to the origin). Such a marker is left out of that frame, as if
//! occluded, and the frame is solved again without it.
//!
//! Judged on the frame's own solves: the marker furthest from the frame's
//! solve is a suspect, the frame is solved again without it, and it is a
//! glitch if that solve puts it further than a threshold in millimetres
//! from the track (raised on a frame that fits badly everywhere, so a bad
//! alignment is not read as glitches). A solve that saw the glitch has bent
//! towards it; the one without it shows how far off it is. A frame is
//! judged on its own, so a farm chunk finds what a whole-shot solve does.

use rayon::prelude::*;
use serde::Serialize;

use super::matching::MatchingSolver;
use super::FrameSolve;
use crate::base::frames::{ranges_text, Frame};
use crate::capture::{AlignedTrack, MarkerFrame};
use crate::rig::Puppet;

/// Distance, mm, beyond which a marker is a glitch on its frame
/// (`--glitch-mm`): how far the frame's solve without the marker puts it
/// from where the track says. On the ICT shots the solves leave at most
/// 2.2–5.2 mm on any marker of any frame (sh050's actor, 1.2× further from
/// the puppet, the 5.2), while a tracker that jumps to the neighbouring dot
/// moves 10 mm or more.
pub const DEFAULT_GLITCH_MM: f64 = 8.0;

/// A glitch is also this many times its frame's median residual: a frame
/// that fits badly everywhere (an alignment off, a face the puppet does
/// not reach) has no single marker to blame.
pub const FRAME_MEDIANS: f64 = 8.0;

/// A marker is a suspect, and its frame solved again without it, from half
/// the glitch limit on: a solve that saw the glitch has bent towards it
/// (a matching solve chasing a popped lip marker halved its residual).
pub const SUSPECT_SHARE: f64 = 0.5;

/// The most glitches left out of one frame: one suspect a round.
pub const MAX_PER_FRAME: usize = 3;

/// One marker left out of one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Glitch {
    /// Index of the frame in the track.
    pub frame: usize,
    /// Index of the marker.
    pub marker: usize,
    /// How far the frame's solve without it puts it from the track, mm.
    pub residual_mm: f64,
}

/// Each present marker's distance from where weights `w` put it, mm.
fn residuals(markers: &Puppet, x: &[Option<[f64; 3]>], w: &[f64], mm: f64) -> Vec<(usize, f64)> {
    let g = markers.evaluate(w);
    x.iter()
        .enumerate()
        .filter_map(|(m, p)| {
            let p = p.as_ref()?;
            let d2: f64 = (0..3).map(|c| (g[m][c] - p[c]).powi(2)).sum();
            Some((m, d2.sqrt() * mm))
        })
        .collect()
}

/// The glitch limit on a frame whose markers fit to `residuals`, mm.
fn limit(residuals: &[(usize, f64)], threshold_mm: f64) -> f64 {
    let mut sorted: Vec<f64> = residuals.iter().map(|r| r.1).collect();
    sorted.sort_by(f64::total_cmp);
    let median = sorted.get(sorted.len() / 2).copied().unwrap_or(0.0);
    threshold_mm.max(FRAME_MEDIANS * median)
}

/// The marker of a frame most worth solving the frame again without: the
/// one furthest from the frame's solve `w`, if past [`SUSPECT_SHARE`] of the
/// limit. None where `threshold_mm` is 0.
pub fn suspect(
    markers: &Puppet,
    x: &[Option<[f64; 3]>],
    w: &[f64],
    (mm_per_unit, threshold_mm): (f64, f64),
) -> Option<usize> {
    if threshold_mm <= 0.0 {
        return None;
    }
    let r = residuals(markers, x, w, mm_per_unit);
    let screen = SUSPECT_SHARE * limit(&r, threshold_mm);
    r.into_iter()
        .filter(|r| r.1 > screen)
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .map(|r| r.0)
}

/// Whether marker `m`, at `p` on the track, is a glitch of a frame whose
/// other markers `x` (m left out) the frame's solve without it put at `w`:
/// its distance from there, mm, if past the limit.
pub fn left_out_distance(
    markers: &Puppet,
    (x, w): (&[Option<[f64; 3]>], &[f64]),
    (m, p): (usize, [f64; 3]),
    (mm_per_unit, threshold_mm): (f64, f64),
) -> Option<f64> {
    let others = residuals(markers, x, w, mm_per_unit);
    let g = markers.evaluate(w);
    let d = (0..3).map(|c| (g[m][c] - p[c]).powi(2)).sum::<f64>().sqrt() * mm_per_unit;
    (d > limit(&others, threshold_mm)).then_some(d)
}

/// Finds the tracking glitches of every frame, leaves them out of `x`, and
/// returns them with the frames' new solves. Each round takes each frame's
/// [`suspect`] out and has `resolve` solve those frames again without it
/// (their indices; it returns one solve each, in order, whose weights
/// `weights` reads); a suspect the new solve puts past the limit is a
/// glitch and stays out, and its frame's weights in `w` become the new
/// solve's; any other is put back. Rounds go on, on the frames that lost a
/// marker, up to [`MAX_PER_FRAME`]. The solves are returned in the order
/// made (a frame's later one replaces its earlier).
pub fn reject<T, E>(
    markers: &Puppet,
    (x, w): (&mut [MarkerFrame], &mut [Vec<f64>]),
    (mm_per_unit, threshold_mm): (f64, f64),
    mut resolve: impl FnMut(&[MarkerFrame], &[usize]) -> Result<Vec<T>, E>,
    weights: impl Fn(&T) -> &[f64],
) -> Result<Rejected<T>, E> {
    let units = (mm_per_unit, threshold_mm);
    let (mut glitches, mut solves) = (Vec::new(), Vec::new());
    let mut frames: Vec<usize> = (0..x.len()).collect();
    for _ in 0..MAX_PER_FRAME {
        let suspects: Vec<(usize, usize)> = frames
            .par_iter()
            .filter_map(|&f| suspect(markers, &x[f], &w[f], units).map(|m| (f, m)))
            .collect();
        if suspects.is_empty() {
            break;
        }
        let held: Vec<[f64; 3]> = suspects
            .iter()
            .map(|&(f, m)| x[f][m].take().expect("a suspect is on the track"))
            .collect();
        let idx: Vec<usize> = suspects.iter().map(|s| s.0).collect();
        frames.clear();
        for ((&(f, m), p), solve) in suspects.iter().zip(held).zip(resolve(x, &idx)?) {
            match left_out_distance(markers, (&x[f], weights(&solve)), (m, p), units) {
                Some(residual_mm) => {
                    w[f] = weights(&solve).to_vec();
                    glitches.push(Glitch {
                        frame: f,
                        marker: m,
                        residual_mm,
                    });
                    solves.push((f, solve));
                    frames.push(f);
                }
                None => x[f][m] = Some(p),
            }
        }
    }
    glitches.sort_by_key(|g| (g.frame, g.marker));
    Ok(Rejected { glitches, solves })
}

/// [`reject`] with each frame solved again by `solver`'s matching solve
/// (the matching solve's own rejection, and fine-tuning's): `w` is each
/// frame's solve so far, and the new solves come back whole.
pub fn reject_by_matching(
    solver: &MatchingSolver,
    (track, w): (&mut AlignedTrack, &mut [Vec<f64>]),
    (mm_per_unit, threshold_mm): (f64, f64),
) -> Rejected<FrameSolve> {
    let warm = w.to_vec();
    let times = &track.frames;
    let found = reject(
        solver.markers(),
        (&mut track.x, w),
        (mm_per_unit, threshold_mm),
        |x, idx| {
            Ok::<_, std::convert::Infallible>(
                idx.par_iter()
                    .map(|&i| solver.solve_frame(times[i], &x[i], &warm[i]))
                    .collect(),
            )
        },
        |f: &FrameSolve| f.weights.as_slice(),
    );
    found.unwrap_or_else(|never| match never {})
}

/// What [`reject`] found.
pub struct Rejected<T> {
    /// The glitches left out, by frame and marker.
    pub glitches: Vec<Glitch>,
    /// The new solves of the frames that lost a marker, in the order made
    /// (a frame's later one replaces its earlier).
    pub solves: Vec<(usize, T)>,
}

/// One marker's glitches over a shot, for the log and `--json`.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct GlitchedMarker {
    /// The marker.
    pub marker: String,
    /// The frames it was left out of.
    pub frames: Vec<Frame>,
    /// Its largest residual there, mm.
    pub worst_mm: f64,
}

impl std::fmt::Display for GlitchedMarker {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let whole: Vec<i64> = self.frames.iter().map(|f| f.round() as i64).collect();
        write!(
            f,
            "{} on {} frame(s) ({}), up to {:.1} mm from the puppet's fit",
            self.marker,
            self.frames.len(),
            ranges_text(&whole),
            self.worst_mm
        )
    }
}

/// The glitches per marker (in marker order), their frames as time codes.
pub fn by_marker(glitches: &[Glitch], names: &[String], frames: &[Frame]) -> Vec<GlitchedMarker> {
    let mut out: Vec<GlitchedMarker> = Vec::new();
    let mut sorted = glitches.to_vec();
    sorted.sort_by_key(|g| (g.marker, g.frame));
    for g in sorted {
        match out.last_mut() {
            Some(m) if m.marker == names[g.marker] => {
                m.frames.push(frames[g.frame]);
                m.worst_mm = m.worst_mm.max(g.residual_mm);
            }
            _ => out.push(GlitchedMarker {
                marker: names[g.marker].clone(),
                frames: vec![frames[g.frame]],
                worst_mm: g.residual_mm,
            }),
        }
    }
    out
}

/// The glitches per marker ([`by_marker`]), each marker's logged once.
pub fn warn(
    glitches: &[Glitch],
    (names, frames): (&[String], &[Frame]),
    threshold_mm: f64,
) -> Vec<GlitchedMarker> {
    let glitched = by_marker(glitches, names, frames);
    for m in &glitched {
        log::warn!("tracking glitch: {m}; left out there (--glitch-mm {threshold_mm})");
    }
    glitched
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::{Channel, Shape};
    use crate::solve::matching::MatchingSolver;

    type Frame = MarkerFrame;

    /// A two-channel linear puppet on a 4 × 4 grid of markers 10 units
    /// apart, a unit read as 1 mm (the tests give `reject` 1 mm per unit):
    /// "lift" raises the top row 6 mm, "open" lowers the bottom row 4 mm.
    fn puppet() -> Puppet {
        let rest: Vec<[f64; 3]> = (0..16)
            .map(|i| [(i % 4) as f64 * 10.0, (i / 4) as f64 * 10.0, 0.0])
            .collect();
        let row = |r: usize, dy: f64| -> Vec<[f64; 3]> {
            (0..16)
                .map(|i| if i / 4 == r { [0.0, dy, 0.0] } else { [0.0; 3] })
                .collect()
        };
        let channel = |name: &str, offsets| Channel {
            name: name.into(),
            parts: vec![Shape {
                point_indices: None,
                offsets,
                inbetweens: Vec::new(),
            }],
        };
        Puppet::for_tests(
            rest,
            Vec::new(),
            vec![channel("lift", row(3, 6.0)), channel("open", row(0, -4.0))],
        )
    }

    const TRUTH: [f64; 2] = [0.6, 0.3];

    /// The puppet's markers at [`TRUTH`], each moved by a fixed ±0.5 mm of "jitter".
    fn frame(p: &Puppet) -> Frame {
        p.evaluate(&TRUTH)
            .into_iter()
            .enumerate()
            .map(|(i, q)| {
                let s = if i % 2 == 0 { 0.5 } else { -0.5 };
                Some([q[0] + s, q[1] - s, q[2]])
            })
            .collect()
    }

    fn moved(x: &mut Frame, m: usize, d: [f64; 3]) {
        let q = x[m].unwrap();
        x[m] = Some([q[0] + d[0], q[1] + d[1], q[2] + d[2]]);
    }

    /// Every frame's matching solve, then [`reject`] with it.
    fn rejected(p: &Puppet, x: &mut [Frame], mm: f64) -> (Vec<Glitch>, Vec<Vec<f64>>) {
        let solver = MatchingSolver::new(p);
        let solve = |x: &Frame| solver.solve_frame(0.0, x, &[0.0, 0.0]).weights;
        let mut w: Vec<Vec<f64>> = x.iter().map(solve).collect();
        let Rejected { glitches, solves } = reject(
            p,
            (x, &mut w),
            (mm, DEFAULT_GLITCH_MM),
            |x, idx| Ok::<_, ()>(idx.iter().map(|&f| solve(&x[f])).collect()),
            |w: &Vec<f64>| w.as_slice(),
        )
        .unwrap();
        assert_eq!(solves.len(), glitches.len());
        (glitches, w)
    }

    #[test]
    fn a_marker_the_puppet_cannot_reach_is_left_out_and_jitter_is_not() {
        let p = puppet();
        let clean = frame(&p);
        let w = TRUTH.to_vec();
        assert_eq!(suspect(&p, &clean, &w, (1.0, DEFAULT_GLITCH_MM)), None);
        // The tracker jumped 12 mm sideways on marker 5, which no channel moves.
        let mut x = vec![clean.clone(), clean.clone()];
        moved(&mut x[1], 5, [12.0, 0.0, 0.0]);
        assert_eq!(suspect(&p, &x[1], &w, (1.0, DEFAULT_GLITCH_MM)), Some(5));
        assert_eq!(suspect(&p, &x[1], &w, (1.0, 0.0)), None, "0 turns it off");
        let (glitches, w) = rejected(&p, &mut x, 1.0);
        assert_eq!(glitches.len(), 1);
        assert_eq!((glitches[0].frame, glitches[0].marker), (1, 5));
        assert!(
            (glitches[0].residual_mm - 11.51).abs() < 0.01,
            "{glitches:?}"
        );
        assert!(x[1][5].is_none() && x[0][5].is_some());
        assert!((w[1][0] - TRUTH[0]).abs() < 0.01 && (w[1][1] - TRUTH[1]).abs() < 0.01);
    }

    #[test]
    fn a_glitch_the_solve_bent_towards_is_judged_by_the_solve_without_it() {
        let p = puppet();
        // Marker 13 (top row, moved by "lift") 9 mm up: the solve that sees
        // it lifts the whole row and leaves it under the limit itself...
        let mut x = vec![frame(&p)];
        moved(&mut x[0], 13, [0.0, 9.0, 0.0]);
        let solver = MatchingSolver::new(&p);
        let bent = solver.solve_frame(0.0, &x[0], &[0.0, 0.0]).weights;
        assert!(bent[0] > 0.9, "the solve chased it: {bent:?}");
        let seen = residuals(&p, &x[0], &bent, 1.0)[13].1;
        assert!(seen < DEFAULT_GLITCH_MM, "{seen}");
        // ...the solve without it puts it over 9 mm off.
        let (glitches, w) = rejected(&p, &mut x, 1.0);
        assert_eq!(
            glitches.iter().map(|g| g.marker).collect::<Vec<_>>(),
            vec![13]
        );
        assert!(glitches[0].residual_mm > 9.0, "{glitches:?}");
        assert!((w[0][0] - TRUTH[0]).abs() < 0.05, "{w:?}");
    }

    #[test]
    fn a_frame_that_fits_badly_everywhere_keeps_its_markers() {
        let p = puppet();
        // Every marker 2.5 mm off in z (an alignment off), one 12 mm off:
        // under eight times the frame's median, not a glitch; put back.
        let mut x: Vec<Frame> = vec![p
            .evaluate(&TRUTH)
            .into_iter()
            .map(|q| Some([q[0], q[1], q[2] + 2.5]))
            .collect()];
        moved(&mut x[0], 5, [12.0, 0.0, 0.0]);
        let before = x.clone();
        let (glitches, _) = rejected(&p, &mut x, 1.0);
        assert!(glitches.is_empty(), "{glitches:?}");
        assert_eq!(x, before);
        // The limit is in millimetres whatever the units: the same puppet
        // and a 15 mm jump in centimetres.
        let mut cm = p.clone();
        cm.rest.iter_mut().flatten().for_each(|v| *v /= 10.0);
        for c in &mut cm.channels {
            c.parts[0]
                .offsets
                .iter_mut()
                .flatten()
                .for_each(|v| *v /= 10.0);
        }
        let mut x: Vec<Frame> = vec![frame(&p)
            .into_iter()
            .map(|q| q.map(|q| [q[0] / 10.0, q[1] / 10.0, q[2] / 10.0]))
            .collect()];
        moved(&mut x[0], 9, [0.0, 1.5, 0.0]);
        let (glitches, _) = rejected(&cm, &mut x, 10.0);
        assert_eq!(
            glitches.iter().map(|g| g.marker).collect::<Vec<_>>(),
            vec![9]
        );
    }

    #[test]
    fn glitches_are_named_per_marker_with_their_frames() {
        let g = |frame, marker, residual_mm| Glitch {
            frame,
            marker,
            residual_mm,
        };
        let names: Vec<String> = (0..16).map(|i| format!("m{i:02}")).collect();
        let frames = [1001.0, 1002.0, 1003.0, 1004.0];
        let by = by_marker(
            &[g(0, 13, 9.0), g(1, 13, 12.5), g(3, 13, 10.0), g(2, 4, 8.5)],
            &names,
            &frames,
        );
        assert_eq!(by.len(), 2);
        assert_eq!(
            (by[0].marker.as_str(), by[0].frames.clone()),
            ("m04", vec![1003.0])
        );
        assert_eq!(by[1].frames, vec![1001.0, 1002.0, 1004.0]);
        assert_eq!(
            by[1].to_string(),
            "m13 on 3 frame(s) (1001-1002,1004), up to 12.5 mm from the puppet's fit"
        );
    }
}
