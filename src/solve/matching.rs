//! The matching solve (paper Eq. 2): per frame,
//! min ‖b0 + Bw − x‖² s.t. 0 ≤ w ≤ 1 over the markers present that frame.
//!
//! H = BᵀB is built once for all markers; a frame with occluded markers
//! subtracts their 3×D blocks, which is far cheaper than rebuilding it. Frames
//! are solved in parallel in consecutive runs, each frame warm-starting the
//! active set from the previous one. For nonlinear puppets (in-betweens,
//! correctives) the linear solution is refined by projected Gauss-Newton on the
//! true g(w), each step a box QP, accepted only when the true cost drops.

use nalgebra::{DMatrix, DVector};

use super::boxqp;
use super::priors::Priors;
use super::refine::{gauss_newton, DataTerm, Penalty, Quadratic};
use super::FrameSolve;
use crate::capture::AlignedTrack;
use crate::rig::Puppet;

/// The matching solve of one puppet's markers: H and the basis built once
/// (the marker fit of `refine`, every marker weighed alike).
pub struct MatchingSolver<'a> {
    markers: &'a Puppet,
    data: DataTerm<'a>,
    lo: Vec<f64>,
    hi: Vec<f64>,
    /// Priors (`solve::priors`), with their quadratic and linear parts in the solver's units.
    priors: Option<(Priors, DMatrix<f64>, f64)>,
}

impl<'a> MatchingSolver<'a> {
    /// `markers` is the puppet restricted to the markers.
    pub fn new(markers: &'a Puppet) -> Self {
        let d = markers.channels.len();
        MatchingSolver {
            markers,
            data: DataTerm::new(markers, &vec![1.0; markers.rest.len()]),
            lo: vec![0.0; d],
            hi: vec![1.0; d],
            priors: None,
        }
    }

    /// The puppet at the markers it solves for.
    pub fn markers(&self) -> &Puppet {
        self.markers
    }

    /// The linear basis B of Eq. 2 at the markers, rows x0 y0 z0 x1 ...
    pub fn basis(&self) -> &DMatrix<f64> {
        self.data.basis()
    }

    /// Restricts the bounds (e.g. for a channel frozen at a value: lo = hi).
    pub fn with_bounds(mut self, lo: Vec<f64>, hi: Vec<f64>) -> Self {
        self.lo = lo;
        self.hi = hi;
        self
    }

    /// Solves every frame of a track (in parallel runs, warm-started).
    pub fn solve_track(
        &self,
        track: &AlignedTrack,
        progress: Option<&indicatif::ProgressBar>,
    ) -> Vec<FrameSolve> {
        super::in_warm_runs(
            track.frames.len(),
            || vec![0.0; self.lo.len()],
            |f, warm| {
                let s = self.solve_frame(track.frames[f], &track.x[f], warm);
                warm.clone_from(&s.weights);
                if let Some(p) = progress {
                    p.inc(1);
                }
                s
            },
        )
    }

    /// Adds priors (none: the plain matching solve); `mm` is millimetres per puppet unit.
    pub fn with_priors(mut self, priors: Priors, mm: f64) -> Self {
        if !priors.is_none() {
            let q = priors.quadratic(self.lo.len(), mm);
            let l1 = priors.linear(mm);
            self.priors = Some((priors, q, l1));
        }
        self
    }

    /// The frame's priors added to its quadratic (wᵀAw − 2bᵀw, twice the
    /// solver's objective).
    fn with_priors_added(&self, mut q: Quadratic) -> Quadratic {
        if let Some((_, pq, l1)) = &self.priors {
            q.a += pq;
            q.b.add_scalar_mut(-l1);
        }
        q
    }

    /// The priors' value at w, on the scale of [`Self::with_priors_added`].
    fn prior_value(&self, w: &[f64]) -> f64 {
        match &self.priors {
            Some((_, q, l1)) => {
                let v = DVector::from_column_slice(w);
                (v.transpose() * q * &v)[0] + 2.0 * l1 * v.sum()
            }
            None => 0.0,
        }
    }

    /// The frame's box QP (its quadratic on the linear basis, priors added)
    /// solved within `lo`/`hi`, refined on the true g(w) for nonlinear puppets.
    fn solve_box(
        &self,
        q: &Quadratic,
        x: &[Option<[f64; 3]>],
        warm: &[f64],
        bounds: (&[f64], &[f64]),
    ) -> Vec<f64> {
        // ½wᵀAw − bᵀw has the minimiser of wᵀAw − 2bᵀw. Warm-started from
        // the previous frame, the active-set method alone is the fastest.
        let w: Vec<f64> = boxqp::solve_active_set(&q.a, &q.b, bounds.0, bounds.1, warm)
            .w
            .iter()
            .copied()
            .collect();
        if self.data.is_linear() {
            return w;
        }
        let penalty = Penalty {
            add: &|q| self.with_priors_added(q),
            value: &|w| self.prior_value(w),
        };
        gauss_newton(&self.data, x, &w, &penalty, bounds)
    }

    /// Solves one frame.
    pub fn solve_frame(&self, frame: f64, x: &[Option<[f64; 3]>], warm: &[f64]) -> FrameSolve {
        let used = x.iter().filter(|p| p.is_some()).count();
        let q = self.with_priors_added(self.data.basis_quadratic(x));
        let mut weights = self.solve_box(&q, x, warm, (&self.lo, &self.hi));
        if let Some((priors, _, _)) = &self.priors {
            // Mutually exclusive pairs: the weaker of each pair that is on is held at 0, and the frame solved again.
            let mut hi = self.hi.clone();
            let mut changed = false;
            for &(a, b) in &priors.exclusive {
                if weights[a] > EXCLUSIVE_ON && weights[b] > EXCLUSIVE_ON {
                    hi[if weights[a] >= weights[b] { b } else { a }] = 0.0;
                    changed = true;
                }
            }
            if changed {
                let warm: Vec<f64> = weights.iter().zip(&hi).map(|(w, h)| w.min(*h)).collect();
                weights = self.solve_box(&q, x, &warm, (&self.lo, &hi));
            }
            priors.transform(&mut weights, &self.lo, &hi);
        }
        let rmse = residual_rmse(self.markers, &weights, x);
        FrameSolve {
            frame,
            weights,
            rmse,
            markers_used: used,
        }
    }
}

/// A channel of an exclusive pair counts as on above this weight (below it,
/// the solver's round-off).
pub const EXCLUSIVE_ON: f64 = 1e-6;

/// RMS distance between g(w) at the markers and the markers present.
pub fn residual_rmse(markers: &Puppet, w: &[f64], x: &[Option<[f64; 3]>]) -> f64 {
    let g = markers.evaluate(w);
    let (mut s, mut n) = (0.0, 0usize);
    for (m, p) in x.iter().enumerate() {
        if let Some(p) = p {
            s += (0..3).map(|c| (g[m][c] - p[c]).powi(2)).sum::<f64>();
            n += 1;
        }
    }
    if n == 0 {
        0.0
    } else {
        (s / n as f64).sqrt()
    }
}
