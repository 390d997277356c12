//! Solving a shot: from aligned marker tracks to channel weights per frame.
//!
//! - [`align`]: shape alignment with anchor poses (Eq. 5), which removes the
//!   day-to-day offset between the shot's markers and the puppet's.
//! - [`matching`]: the classic per-frame matching solve (Eq. 2), exact box QP
//!   on the linear model, refined on the true g(w) for nonlinear puppets.
//! - [`boxqp`]: the bounded least-squares kernel both use.

pub mod align;
pub mod boxqp;
pub mod learned;
pub mod matching;
pub mod shot;

/// The result of solving one frame.
#[derive(Debug, Clone)]
pub struct FrameSolve {
    pub frame: f64,
    pub weights: Vec<f64>,
    /// Root-mean-square marker residual over the markers present, puppet units.
    pub rmse: f64,
    pub markers_used: usize,
}
