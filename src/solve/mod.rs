//! Solving a shot: from aligned marker tracks to channel weights per frame.
//!
//! - [`align`]: shape alignment with anchor poses (Eq. 5), which removes the
//!   day-to-day offset between the shot's markers and the puppet's.
//! - [`matching`]: the classic per-frame matching solve (Eq. 2), exact box QP
//!   on the linear model, refined on the true g(w) for nonlinear puppets.
//! - [`boxqp`]: the bounded least-squares kernel both use.

pub mod align;
pub mod boxqp;
pub mod finetune;
pub mod learned;
pub mod matching;
pub mod priors;
pub mod refine;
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
