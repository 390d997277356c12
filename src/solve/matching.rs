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
use rayon::prelude::*;

use super::boxqp;
use super::priors::Priors;
use super::FrameSolve;
use crate::capture::AlignedTrack;
use crate::rig::Puppet;

/// The matching solve of one puppet's markers: H and the basis built once.
pub struct MatchingSolver<'a> {
    markers: &'a Puppet,
    basis: DMatrix<f64>,
    h_full: DMatrix<f64>,
    /// Per-marker BᵀB blocks, subtracted when a marker is occluded.
    h_marker: Vec<DMatrix<f64>>,
    rest: Vec<[f64; 3]>,
    lo: Vec<f64>,
    hi: Vec<f64>,
    refine: bool,
    /// Priors (`solve::priors`), with their quadratic and linear parts in the solver's units.
    priors: Option<(Priors, DMatrix<f64>, f64)>,
}

impl<'a> MatchingSolver<'a> {
    /// `markers` is the puppet restricted to the markers.
    pub fn new(markers: &'a Puppet) -> Self {
        let basis = markers.linear_basis();
        let d = basis.ncols();
        let h_marker: Vec<DMatrix<f64>> = (0..markers.rest.len())
            .map(|m| {
                let rows = basis.rows(3 * m, 3);
                rows.transpose() * rows
            })
            .collect();
        let h_full = h_marker.iter().fold(DMatrix::zeros(d, d), |acc, b| acc + b);
        MatchingSolver {
            markers,
            basis,
            h_full,
            h_marker,
            rest: markers.rest.clone(),
            lo: vec![0.0; d],
            hi: vec![1.0; d],
            refine: !markers.is_linear(),
            priors: None,
        }
    }

    /// The linear basis B of Eq. 2 at the markers, rows x0 y0 z0 x1 ...
    pub fn basis(&self) -> &DMatrix<f64> {
        &self.basis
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
        const RUN: usize = 16;
        let idx: Vec<usize> = (0..track.frames.len()).collect();
        idx.par_chunks(RUN)
            .flat_map_iter(|chunk| {
                let mut warm = vec![0.0; self.lo.len()];
                let out: Vec<FrameSolve> = chunk
                    .iter()
                    .map(|&f| {
                        let s = self.solve_frame(track.frames[f], &track.x[f], &warm);
                        warm.clone_from(&s.weights);
                        s
                    })
                    .collect();
                if let Some(p) = progress {
                    p.inc(chunk.len() as u64);
                }
                out
            })
            .collect()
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

    /// The frame's box QP (½wᵀHw − gᵀw) and its solution within `lo`/`hi`,
    /// refined on the true g(w) for nonlinear puppets.
    fn solve_box(
        &self,
        h: &DMatrix<f64>,
        g: &DVector<f64>,
        x: &[Option<[f64; 3]>],
        warm: &[f64],
        (lo, hi): (&[f64], &[f64]),
    ) -> DVector<f64> {
        let w = boxqp::solve(h, g, lo, hi, warm).w;
        if self.refine {
            self.gauss_newton(x, w, (lo, hi))
        } else {
            w
        }
    }

    /// Solves one frame.
    pub fn solve_frame(&self, frame: f64, x: &[Option<[f64; 3]>], warm: &[f64]) -> FrameSolve {
        let d = self.lo.len();
        let mut h = self.h_full.clone();
        let mut g = DVector::zeros(d);
        let mut used = 0;
        for (m, p) in x.iter().enumerate() {
            match p {
                Some(p) => {
                    used += 1;
                    let r = [
                        p[0] - self.rest[m][0],
                        p[1] - self.rest[m][1],
                        p[2] - self.rest[m][2],
                    ];
                    for (k, rk) in r.iter().enumerate() {
                        let row = self.basis.row(3 * m + k);
                        g.axpy(*rk, &row.transpose(), 1.0);
                    }
                }
                None => h -= &self.h_marker[m],
            }
        }
        if let Some((_, q, l1)) = &self.priors {
            h += q;
            g.add_scalar_mut(-l1);
        }
        let mut w = self.solve_box(&h, &g, x, warm, (&self.lo, &self.hi));
        let mut weights: Vec<f64> = w.iter().copied().collect();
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
                w = self.solve_box(&h, &g, x, &warm, (&self.lo, &hi));
            }
            weights = w.iter().copied().collect();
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

    fn gauss_newton(
        &self,
        x: &[Option<[f64; 3]>],
        mut w: DVector<f64>,
        (lo_b, hi_b): (&[f64], &[f64]),
    ) -> DVector<f64> {
        let present: Vec<usize> = (0..x.len()).filter(|&m| x[m].is_some()).collect();
        // Twice the solver's objective: the squared residual plus the priors.
        let cost = |w: &[f64]| -> f64 {
            let g = self.markers.evaluate(w);
            let fit: f64 = present
                .iter()
                .map(|&m| {
                    (0..3)
                        .map(|c| (g[m][c] - x[m].unwrap()[c]).powi(2))
                        .sum::<f64>()
                })
                .sum();
            let prior = match &self.priors {
                Some((_, q, l1)) => {
                    let v = DVector::from_column_slice(w);
                    (v.transpose() * q * &v)[0] + 2.0 * l1 * v.sum()
                }
                None => 0.0,
            };
            fit + prior
        };
        let mut c0 = cost(w.as_slice());
        for _ in 0..30 {
            let jac = self.markers.jacobian(w.as_slice());
            let g = self.markers.evaluate(w.as_slice());
            let d = w.len();
            let mut h = DMatrix::zeros(d, d);
            let mut rhs = DVector::zeros(d);
            for &m in &present {
                let rows = jac.rows(3 * m, 3);
                h += rows.transpose() * rows;
                let xm = x[m].expect("present");
                for (k, (xk, gk)) in xm.iter().zip(&g[m]).enumerate() {
                    rhs.axpy(xk - gk, &rows.row(k).transpose(), 1.0);
                }
            }
            if let Some((_, q, l1)) = &self.priors {
                h += q;
                rhs -= q * &w;
                rhs.add_scalar_mut(-l1);
            }
            let lo: Vec<f64> = (0..d).map(|i| lo_b[i] - w[i]).collect();
            let hi: Vec<f64> = (0..d).map(|i| hi_b[i] - w[i]).collect();
            let step = boxqp::solve(&h, &rhs, &lo, &hi, &vec![0.0; d]).w;
            let mut t = 1.0;
            let mut accepted = false;
            while t > 1e-4 {
                let cand = &w + t * &step;
                let c = cost(cand.as_slice());
                if c < c0 {
                    let gain = c0 - c;
                    w = cand;
                    c0 = c;
                    accepted = gain > 1e-12 * (1.0 + c0);
                    break;
                }
                t *= 0.5;
            }
            if !accepted {
                break;
            }
        }
        w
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
