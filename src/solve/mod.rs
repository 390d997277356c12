//! Solving a shot: from aligned marker tracks to channel weights per frame.
//!
//! - [`align`]: shape alignment with anchor poses (Eq. 5), which removes the
//!   day-to-day offset between the shot's markers and the puppet's.
//! - [`matching`]: the classic per-frame matching solve (Eq. 2), exact box QP
//!   on the linear model, refined on the true g(w) for nonlinear puppets.
//! - [`boxqp`]: the bounded least-squares kernel both use.
//! - [`glitches`]: tracking glitches found from a frame's own solve, left
//!   out of that frame, and the frame solved again.
//! - [`settings`]: the numeric settings and the values each takes.
//! - [`gaze`]: the gaze held through blinks, on the refinement's prior.
//! - [`alone`]: what a trained model reads of each channel alone on the
//!   puppet's own markers (`fdls rig coverage --model`).

pub mod align;
pub mod alone;
pub mod boxqp;
pub mod finetune;
pub mod gaze;
pub mod glitches;
pub mod learned;
pub mod matching;
pub mod priors;
pub mod refine;
pub mod settings;
pub mod shot;
pub mod stabilise;
pub mod temporal;

/// The result of solving one frame.
#[derive(Debug, Clone)]
pub struct FrameSolve {
    /// The frame.
    pub frame: f64,
    /// One weight per channel.
    pub weights: Vec<f64>,
    /// Root-mean-square marker residual over the markers present, puppet units.
    pub rmse: f64,
    /// How many markers were visible.
    pub markers_used: usize,
}

/// Frames per run of [`in_warm_runs`].
pub const WARM_RUN: usize = 16;

/// `solve(f, state)` for every frame `0..frames`, in order: runs of
/// [`WARM_RUN`] frames in parallel, each run in frame order with its own
/// state from `init`, which each frame's call may leave for the next. How a
/// per-frame solve starts from its neighbour's answer: neighbouring frames
/// share most of their active set, and a cold start costs several times the
/// steps.
pub fn in_warm_runs<S, R: Send>(
    frames: usize,
    init: impl Fn() -> S + Sync,
    solve: impl Fn(usize, &mut S) -> R + Sync,
) -> Vec<R> {
    use rayon::prelude::*;
    // One job a run: the costly frames (an occlusion, a fast move) come in
    // neighbouring runs, which rayon's default split would hand one worker.
    (0..frames.div_ceil(WARM_RUN))
        .into_par_iter()
        .with_max_len(1)
        .flat_map_iter(|run| {
            let mut state = init();
            let frames = run * WARM_RUN..((run + 1) * WARM_RUN).min(frames);
            frames.map(|f| solve(f, &mut state)).collect::<Vec<_>>()
        })
        .collect()
}

/// The mean of `value` over the (up to) four markers of `known` nearest to
/// marker `m` on the neutral pose `rest`: how a value missing at one marker is
/// borrowed from its neighbours (alignment offsets, imputation residuals),
/// since both vary smoothly across the face.
pub fn neighbour_mean(
    rest: &[[f64; 3]],
    known: &[usize],
    m: usize,
    value: impl Fn(usize) -> [f64; 3],
) -> [f64; 3] {
    let dist2 = |k: usize| {
        (0..3)
            .map(|c| (rest[k][c] - rest[m][c]).powi(2))
            .sum::<f64>()
    };
    let mut near: Vec<(f64, usize)> = known.iter().map(|&k| (dist2(k), k)).collect();
    near.sort_by(|a, b| a.0.total_cmp(&b.0));
    let take = &near[..near.len().min(4)];
    let mut out = [0.0; 3];
    for &(_, k) in take {
        let v = value(k);
        for c in 0..3 {
            out[c] += v[c] / take.len() as f64;
        }
    }
    out
}
