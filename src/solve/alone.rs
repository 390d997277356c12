//! What a trained model reads of each channel alone, on the puppet's own
//! markers with nothing else moving and no noise: the networks' forward
//! pass, and the per-frame refinement around it (`refine`). A held pose has
//! no second differences, so the temporal term leaves it where the
//! refinement puts it; the solve's rigid re-stabilisation is left out (the
//! puppet's own markers have no head motion for it to take), and with it a
//! held pose of the sample puppet reads within 0.02 of this.
//!
//! It is the learned counterpart of `rig::coverage`: coverage says how far
//! the markers pin a channel, this says what the trained solve makes of it.
//! A channel read short here is read short in every shot where it moves
//! that little: the networks learned it under their training noise, beside
//! which its motion at the markers is small, and the markers do not pin it
//! back. On the ICT
//! puppet that is the gaze (eyeLookIn_L alone at 0.5 reads about 0.2), and
//! a blink with the gaze held up reads shorter than the blink alone.

use anyhow::Result;

use super::learned::{predict_weights, Fill};
use super::refine::{refine_track, DataTerm, Prior};
use crate::capture::AlignedTrack;
use crate::net::Model;
use crate::rig::Puppet;

/// The levels each channel is read at by default.
pub const LEVELS: [f64; 3] = [0.25, 0.5, 1.0];

/// One channel at one level, alone.
#[derive(Debug, Clone, PartialEq)]
pub struct AloneRead {
    /// What the networks read of it.
    pub networks: f64,
    /// What the refinement reads of it.
    pub refined: f64,
    /// The other channel the refinement reads most of, and its weight
    /// (none when every other channel reads 0).
    pub strongest_other: Option<(usize, f64)>,
}

/// Every channel of `marker_puppet` alone at each of `levels`:
/// `[channel][level]`, solved with `model`'s networks and the refinement's
/// data term and prior, with the markers `lost` occluded throughout (the
/// solve fills them for the networks, as in a shot).
pub fn read_alone(
    marker_puppet: &Puppet,
    model: &Model,
    (data, prior): (&DataTerm, &Prior),
    levels: &[f64],
    lost: &[usize],
) -> Result<Vec<Vec<AloneRead>>> {
    let d = marker_puppet.channels.len();
    let poses: Vec<(usize, f64)> = (0..d)
        .flat_map(|c| levels.iter().map(move |&l| (c, l)))
        .collect();
    let track = AlignedTrack {
        frames: (0..poses.len()).map(|f| f as f64).collect(),
        x: poses
            .iter()
            .map(|&(c, l)| {
                let mut w = vec![0.0; d];
                w[c] = l;
                let x = marker_puppet.evaluate(&w).into_iter().enumerate();
                x.map(|(m, p)| (!lost.contains(&m)).then_some(p)).collect()
            })
            .collect(),
    };
    let w_net = predict_weights(
        marker_puppet,
        &track,
        model,
        (None, false),
        Fill::MatchingSolve,
        1.0,
    )?;
    let n = poses.len();
    let (lo, hi) = (vec![vec![0.0; d]; n], vec![vec![1.0; d]; n]);
    let refined = refine_track(data, &track.x, &w_net, prior, (&lo, &hi));
    let reads: Vec<AloneRead> = poses
        .iter()
        .zip(w_net.iter().zip(&refined))
        .map(|(&(c, _), (net, w))| AloneRead {
            networks: net[c],
            refined: w[c],
            strongest_other: (0..d)
                .filter(|&o| o != c && w[o] > 0.0)
                .max_by(|&a, &b| w[a].total_cmp(&w[b]))
                .map(|o| (o, w[o])),
        })
        .collect();
    Ok(reads
        .chunks(levels.len())
        .map(<[AloneRead]>::to_vec)
        .collect())
}
