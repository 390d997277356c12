//! The gaze held through blinks. While a lid closes, its markers stop
//! telling where the eye looks: ICT's (and ARKit's) eye-look shapes move the
//! lids, the eyeballs carry no markers that move with them, and a closing
//! lid moves the lid markers much as looking down does. A frame's own
//! reading of the gaze there trades against its blink. So over each
//! closure of an eye, the refinement's prior on that eye's eye-look
//! channels is moved from the networks' reading towards the gaze read just
//! before and after the closure, interpolated, as far as the lid is closed.
//! The frames whose prior moved are refined again on it.

use crate::base::frames::{consecutive, Frame};
use crate::dataset::dense::{side_of, GazeChannels};
use crate::solve::refine::is_blink;

/// The per-frame blink (refined) at which the hold starts; it is full at a
/// blink of 1, linear between. Over the three training seeds, from 0.15
/// (with [`OPEN_S`]) the seven validation variants' blink-peak error fell
/// 0.145/0.148/0.145 → 0.135/0.135/0.132 and the held-out six's
/// 0.215/0.216/0.223 → 0.204/0.204/0.210, sh060's 0.059/0.059/0.029 →
/// 0.042/0.042/0.022, with the variants' MAE 0.0004 lower; sh070's blinks
/// read from 0.001 better to 0.009 worse. From 0.3 it held less (validation
/// 0.141), from 0.5 nothing measurable.
pub const HOLD_FROM: f64 = 0.15;

/// How long either side of a closure the open eye's gaze is averaged over,
/// seconds (the frames up to the next closure or gap): one frame's reading
/// carries its jitter into the held gaze. Against the nearest open frame
/// alone, over the three seeds, 0.2 s took the validation variants'
/// blink-peak error 0.137/0.137/0.134 → 0.135/0.135/0.132, the held-out
/// six's 0.206/0.206/0.212 → 0.204/0.204/0.210 and sh060's 0.046/0.041 →
/// 0.042/0.042 (seed 3: 0.022); 0.1 s gained half that, 0.3 s no more.
pub const OPEN_S: f64 = 0.2;

/// The hold's settings as a layer records them (`gazeHold`), so that a
/// nightly re-solve sees a layer solved without it, or with others.
pub fn described() -> String {
    format!("blink {HOLD_FROM}, open {OPEN_S} s")
}

/// [`OPEN_S`] in frames at `fps`, at least one.
pub fn open_frames(fps: f64) -> usize {
    ((OPEN_S * fps).round() as usize).max(1)
}

/// One eye: its eye-look channels and its blink channels.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Eye {
    /// The eye-look channels (up, down, in, out).
    pub gaze: [usize; 4],
    /// The blink channels of the same side.
    pub blinks: Vec<usize>,
}

/// The eyes of a puppet with ARKit's eight eye-look channels and a blink on
/// each side (`eyeBlink_L`, any channel named *blink* with the side's
/// suffix); none on a puppet without them.
pub fn eyes(names: &[String]) -> Vec<Eye> {
    let Some(g) = GazeChannels::find(names) else {
        return Vec::new();
    };
    (0..2)
        .filter_map(|side| {
            let blinks: Vec<usize> = (0..names.len())
                .filter(|&i| is_blink(&names[i]) && side_of(&names[i]) == Some(side))
                .collect();
            let gaze = [g.up[side], g.down[side], g.inward[side], g.outward[side]];
            (!blinks.is_empty()).then_some(Eye { gaze, blinks })
        })
        .collect()
}

/// How closed each frame's eye is, 0–1: its largest blink of `per_frame`
/// from [`HOLD_FROM`] (0) to 1 (1).
fn closure(per_frame: &[Vec<f64>], eye: &Eye) -> Vec<f64> {
    per_frame
        .iter()
        .map(|w| {
            let b = eye.blinks.iter().map(|&c| w[c]).fold(0.0, f64::max);
            ((b - HOLD_FROM) / (1.0 - HOLD_FROM)).clamp(0.0, 1.0)
        })
        .collect()
}

/// Moves `w_net`'s eye-look channels, on the frames (time codes `frames`)
/// where `per_frame` (their refined solve) has an eye closing, towards that
/// eye's gaze of `per_frame` on the open frames either side of the closure
/// (up to `reach` of them each side, averaged), interpolated (the one side's
/// at a window's end), by how closed the eye is. Returns the frames it
/// moved, ascending.
pub fn hold_through_blinks(
    w_net: &mut [Vec<f64>],
    per_frame: &[Vec<f64>],
    frames: &[Frame],
    (eyes, reach): (&[Eye], usize),
) -> Vec<usize> {
    // A closure runs over consecutive frames only: across a gap in the
    // frames asked for, the other side is no neighbour.
    let next = |k: usize| consecutive(frames[k], frames[k + 1]);
    let t = per_frame.len();
    let mut moved = vec![false; t];
    for eye in eyes {
        let depth = closure(per_frame, eye);
        let mut f = 0;
        while f < t {
            if depth[f] <= 0.0 {
                f += 1;
                continue;
            }
            let start = f;
            f += 1;
            while f < t && depth[f] > 0.0 && next(f - 1) {
                f += 1;
            }
            // Frames start..f close the eye; start − 1 and f are open.
            let before = start.checked_sub(1).filter(|&a| next(a));
            let after = (f < t && next(f - 1) && depth[f] <= 0.0).then_some(f);
            if before.is_none() && after.is_none() {
                continue; // closed throughout: nothing open to hold from
            }
            // The gaze of up to `reach` open consecutive frames from `from`
            // outwards (`back`: before the closure), averaged against the jitter.
            let open = |from: usize, back: bool, c: usize| {
                let mut k = from;
                let (mut sum, mut count) = (per_frame[k][c], 1.0);
                while count < reach as f64 {
                    let step = if back {
                        k.checked_sub(1).filter(|&j| next(j))
                    } else {
                        (k + 1 < t && next(k)).then_some(k + 1)
                    };
                    match step.filter(|&j| depth[j] <= 0.0) {
                        Some(j) => {
                            k = j;
                            sum += per_frame[k][c];
                            count += 1.0;
                        }
                        None => break,
                    }
                }
                sum / count
            };
            for k in start..f {
                // Where the open frames either side sit, k's share of the way.
                let s = (k + 1 - start) as f64 / (f + 1 - start) as f64;
                for &c in &eye.gaze {
                    let held = match (before, after) {
                        (Some(a), Some(b)) => {
                            let (ga, gb) = (open(a, true, c), open(b, false, c));
                            ga + s * (gb - ga)
                        }
                        (Some(a), None) => open(a, true, c),
                        (None, Some(b)) => open(b, false, c),
                        (None, None) => unreachable!("skipped above"),
                    };
                    w_net[k][c] += depth[k] * (held - w_net[k][c]);
                }
                moved[k] = true;
            }
        }
    }
    (0..t).filter(|&k| moved[k]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frames(n: usize) -> Vec<Frame> {
        (0..n).map(|f| 1001.0 + f as f64).collect()
    }

    fn arkit() -> Vec<String> {
        let mut n: Vec<String> = ["Blink", "LookUp", "LookDown", "LookIn", "LookOut"]
            .iter()
            .flat_map(|c| [format!("eye{c}_L"), format!("eye{c}_R")])
            .collect();
        n.push("jawOpen".into());
        n
    }

    #[test]
    fn eyes_pair_each_sides_gaze_with_its_blink() {
        let names = arkit();
        let e = eyes(&names);
        assert_eq!(e.len(), 2);
        let name = |i: usize| names[i].as_str();
        assert_eq!(
            e[0].gaze.map(name),
            [
                "eyeLookUp_L",
                "eyeLookDown_L",
                "eyeLookIn_L",
                "eyeLookOut_L"
            ]
        );
        assert_eq!(
            e[1].blinks.iter().map(|&i| name(i)).collect::<Vec<_>>(),
            ["eyeBlink_R"]
        );
        // No eye-look channels (the sample puppet), or no blink: no hold.
        let no_gaze: Vec<String> = ["eyeBlink_L", "eyeBlink_R", "jawOpen"]
            .map(String::from)
            .into();
        assert!(eyes(&no_gaze).is_empty());
        let no_blink: Vec<String> = names
            .iter()
            .filter(|n| !n.contains("Blink"))
            .cloned()
            .collect();
        assert!(eyes(&no_blink).is_empty());
    }

    #[test]
    fn a_closure_takes_the_gaze_around_it_as_far_as_the_lid_is_closed() {
        let names = arkit();
        let e = eyes(&names);
        let (blink_l, up_l, up_r) = (0, 2, 3);
        // Eight frames: the left eye closes on frames 3-5 (blink 1, 0.575, 1),
        // looking up 0.2 before and 0.4 after; the right eye stays open.
        let mut per_frame = vec![vec![0.0; names.len()]; 8];
        for (f, w) in per_frame.iter_mut().enumerate() {
            w[up_l] = if f < 3 { 0.2 } else { 0.4 };
            w[up_r] = 0.3;
        }
        for (f, b) in [(3, 1.0), (4, 0.575), (5, 1.0), (6, 0.1)] {
            per_frame[f][blink_l] = b;
        }
        let net = vec![vec![0.05; names.len()]; 8];
        let mut held = net.clone();
        assert_eq!(
            hold_through_blinks(&mut held, &per_frame, &frames(8), (&e, 1)),
            vec![3, 4, 5]
        );
        // Frame 3 a quarter of the way from 0.2 to 0.4, fully closed; frame 4
        // half way, half closed ((0.575 − 0.15) / 0.85).
        assert!((held[3][up_l] - 0.25).abs() < 1e-12, "{}", held[3][up_l]);
        assert!(
            (held[4][up_l] - (0.05 + 0.5 * (0.3 - 0.05))).abs() < 1e-12,
            "{}",
            held[4][up_l]
        );
        assert!((held[5][up_l] - 0.35).abs() < 1e-12, "{}", held[5][up_l]);
        // The other channels, the right eye and the open frames are the networks'.
        let left_gaze = e[0].gaze;
        for (f, (h, n)) in held.iter().zip(&net).enumerate() {
            for c in 0..names.len() {
                if !(3..=5).contains(&f) || !left_gaze.contains(&c) {
                    assert!(h[c].to_bits() == n[c].to_bits(), "frame {f} {}", names[c]);
                }
            }
        }
        // A closure at a window's end holds the one open side's gaze.
        let mut end = per_frame[..5].to_vec();
        end[4][blink_l] = 1.0;
        let mut held_end = net[..5].to_vec();
        assert_eq!(
            hold_through_blinks(&mut held_end, &end, &frames(5), (&e, 1)),
            vec![3, 4]
        );
        assert!((held_end[4][up_l] - 0.2).abs() < 1e-12);
        // Across a gap in the frames, a closure holds the near side's gaze.
        let mut gap = frames(8);
        for f in gap.iter_mut().skip(5) {
            *f += 10.0;
        }
        let mut held_gap = net.clone();
        assert_eq!(
            hold_through_blinks(&mut held_gap, &per_frame, &gap, (&e, 1)),
            vec![3, 4, 5]
        );
        assert!((held_gap[4][up_l] - (0.05 + 0.5 * (0.2 - 0.05))).abs() < 1e-12);
        // Up to `reach` open frames each side are averaged: frames 1-2 before
        // (0.1 and 0.2), 6-7 after (0.4 both).
        let mut jittered = per_frame.clone();
        jittered[1][up_l] = 0.1;
        let mut held_avg = net.clone();
        assert_eq!(
            hold_through_blinks(&mut held_avg, &jittered, &frames(8), (&e, 2)),
            vec![3, 4, 5]
        );
        assert!(
            (held_avg[3][up_l] - (0.15 + 0.25 * (0.4 - 0.15))).abs() < 1e-12,
            "{}",
            held_avg[3][up_l]
        );
        assert_eq!(open_frames(24.0), 5);
        assert_eq!(open_frames(60.0), 12);
        assert_eq!(open_frames(1.0), 1);
        // No closure, no change.
        let open = vec![vec![0.1; names.len()]; 4];
        let mut same = net[..4].to_vec();
        assert!(hold_through_blinks(&mut same, &open, &frames(4), (&e, 1)).is_empty());
        assert_eq!(same, net[..4].to_vec());
    }
}
