//! Fine-tuning optimisation (paper §4.5): L-BFGS from the solved weights
//! over artist-chosen channels only, matched on artist-chosen markers, over
//! chosen frames. Every other channel stays exactly as it was.
//!
//! The objective per frame is the mean squared distance, in mm², between the
//! chosen markers of g(w) and the aligned shot, plus an optional temporal
//! smoothness term λ Σ (w_{f+1} − w_f)² over the chosen channels, which
//! couples consecutive frames into one problem. The bounds 0 ≤ w ≤ 1 are held
//! by an active-set loop around argmin's (unconstrained) L-BFGS: a round runs
//! with a steep quadratic penalty outside the box, the result is projected
//! into it, and variables that end on a bound with the gradient pushing out
//! are fixed there for the next round. A result that is not better than the
//! start is discarded, so fine-tuning never makes the objective worse, and
//! without smoothness that holds on every single frame.

use anyhow::{bail, Context, Result};
use argmin::core::{CostFunction, Executor, Gradient, State};
use argmin::solver::linesearch::MoreThuenteLineSearch;
use argmin::solver::quasinewton::LBFGS;
use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;

use crate::rig::Puppet;

/// What to fine-tune.
#[derive(Debug, Clone)]
pub struct FinetuneSpec {
    /// Puppet channel indices that may move.
    pub channels: Vec<usize>,
    /// Marker indices (in the marker puppet's order) the fit is measured on.
    pub markers: Vec<usize>,
    /// λ of the temporal smoothness term; 0 = independent frames.
    pub smoothness: f64,
    /// L-BFGS iterations per active-set round.
    pub max_iters: u64,
}

/// Per-frame fit on the chosen markers before and after, mm RMS (None: no chosen marker visible).
#[derive(Debug, Clone)]
pub struct Finetuned {
    /// Full weight rows, one per frame.
    pub weights: Vec<Vec<f64>>,
    /// Chosen-marker RMSE per frame before.
    pub rmse_before_mm: Vec<Option<f64>>,
    /// Chosen-marker RMSE per frame after.
    pub rmse_after_mm: Vec<Option<f64>>,
    /// L-BFGS iterations over all blocks.
    pub iterations: u64,
}

/// The data term of one frame in the chosen channels x (absolute weights).
enum FrameTerm {
    /// Linear puppet: ‖r0 + B (x − x0)‖² / n = c + 2 bᵀδ + δᵀ H δ.
    Quadratic {
        h: DMatrix<f64>,
        b: DVector<f64>,
        c: f64,
        x0: Vec<f64>,
    },
    /// Nonlinear puppet (in-betweens, correctives): g(w) evaluated each time.
    Nonlinear {
        base: Vec<f64>,
        targets: Vec<(usize, [f64; 3])>,
    },
    /// No chosen marker visible: nothing to fit.
    Empty,
}

struct Block<'a> {
    puppet: &'a Puppet,
    channels: &'a [usize],
    terms: Vec<FrameTerm>,
    smoothness: f64,
    /// Scale from puppet units² to mm².
    mm2: f64,
    /// Variables fixed on a bound in this round (their gradient is zeroed).
    fixed: Vec<bool>,
    penalty: f64,
}

impl FrameTerm {
    fn new(
        puppet: &Puppet,
        basis: Option<&DMatrix<f64>>,
        channels: &[usize],
        markers: &[usize],
        row: &[Option<[f64; 3]>],
        start: &[f64],
    ) -> FrameTerm {
        let targets: Vec<(usize, [f64; 3])> = markers
            .iter()
            .filter_map(|&m| row[m].map(|p| (m, p)))
            .collect();
        if targets.is_empty() {
            return FrameTerm::Empty;
        }
        let Some(basis) = basis else {
            return FrameTerm::Nonlinear {
                base: start.to_vec(),
                targets,
            };
        };
        let g = puppet.evaluate(start);
        let n = (targets.len() * 3) as f64;
        let k = channels.len();
        let mut h = DMatrix::zeros(k, k);
        let mut b = DVector::zeros(k);
        let mut c = 0.0;
        for &(m, p) in &targets {
            for a in 0..3 {
                let r = g[m][a] - p[a];
                let row = 3 * m + a;
                c += r * r / n;
                for (i, &ci) in channels.iter().enumerate() {
                    let bi = basis[(row, ci)];
                    b[i] += bi * r / n;
                    for (j, &cj) in channels.iter().enumerate() {
                        h[(i, j)] += bi * basis[(row, cj)] / n;
                    }
                }
            }
        }
        FrameTerm::Quadratic {
            h,
            b,
            c,
            x0: channels.iter().map(|&ci| start[ci]).collect(),
        }
    }

    /// Mean squared residual (puppet units²) and its gradient in x.
    fn eval(&self, puppet: &Puppet, channels: &[usize], x: &[f64], grad: &mut [f64]) -> f64 {
        match self {
            FrameTerm::Empty => 0.0,
            FrameTerm::Quadratic { h, b, c, x0 } => {
                let k = x.len();
                let d: Vec<f64> = (0..k).map(|i| x[i] - x0[i]).collect();
                let mut f = *c;
                for i in 0..k {
                    let mut hd = 0.0;
                    for j in 0..k {
                        hd += h[(i, j)] * d[j];
                    }
                    f += 2.0 * b[i] * d[i] + d[i] * hd;
                    grad[i] += 2.0 * (b[i] + hd);
                }
                f
            }
            FrameTerm::Nonlinear { base, targets } => {
                let mut w = base.clone();
                for (i, &ci) in channels.iter().enumerate() {
                    w[ci] = x[i];
                }
                let g = puppet.evaluate(&w);
                let j = puppet.jacobian(&w);
                let n = (targets.len() * 3) as f64;
                let mut f = 0.0;
                for &(m, p) in targets {
                    for a in 0..3 {
                        let r = g[m][a] - p[a];
                        f += r * r / n;
                        for (i, &ci) in channels.iter().enumerate() {
                            grad[i] += 2.0 * r * j[(3 * m + a, ci)] / n;
                        }
                    }
                }
                f
            }
        }
    }
}

impl Block<'_> {
    /// The objective and its gradient; with `bounded`, the penalty outside
    /// the box is added and fixed variables get no gradient.
    fn eval(&self, x: &[f64], bounded: bool) -> (f64, Vec<f64>) {
        let k = self.channels.len();
        let mut grad = vec![0.0; x.len()];
        let mut f = 0.0;
        for (t, term) in self.terms.iter().enumerate() {
            let s = t * k..(t + 1) * k;
            f += term.eval(self.puppet, self.channels, &x[s.clone()], &mut grad[s]);
        }
        f *= self.mm2;
        for g in grad.iter_mut() {
            *g *= self.mm2;
        }
        if self.smoothness > 0.0 {
            for t in 1..self.terms.len() {
                for i in 0..k {
                    let (a, b) = ((t - 1) * k + i, t * k + i);
                    let d = x[b] - x[a];
                    f += self.smoothness * d * d;
                    grad[b] += 2.0 * self.smoothness * d;
                    grad[a] -= 2.0 * self.smoothness * d;
                }
            }
        }
        if bounded {
            for (v, g) in x.iter().zip(grad.iter_mut()) {
                let out = v.min(0.0) + (v - 1.0).max(0.0);
                f += self.penalty * out * out;
                *g += 2.0 * self.penalty * out;
            }
            for (g, &fixed) in grad.iter_mut().zip(&self.fixed) {
                if fixed {
                    *g = 0.0;
                }
            }
        }
        (f, grad)
    }
}

impl CostFunction for Block<'_> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, x: &Vec<f64>) -> Result<f64, argmin::core::Error> {
        // Every evaluation checks for a stop: a whole-shot block runs for seconds.
        crate::base::cancel::check_interrupted()?;
        Ok(self.eval(x, true).0)
    }
}

impl Gradient for Block<'_> {
    type Param = Vec<f64>;
    type Gradient = Vec<f64>;
    fn gradient(&self, x: &Vec<f64>) -> Result<Vec<f64>, argmin::core::Error> {
        crate::base::cancel::check_interrupted()?;
        Ok(self.eval(x, true).1)
    }
}

/// Minimises one block (one frame, or a run of frames coupled by smoothness)
/// from `x0` inside the box; returns the better of the result and the start.
fn minimise_block(mut block: Block<'_>, x0: Vec<f64>, max_iters: u64) -> Result<(Vec<f64>, u64)> {
    let start_cost = block.eval(&x0, false).0;
    let mut x = x0.clone();
    let mut iterations = 0;
    // Start with the variables already on a bound that want to leave the box
    // fixed (most zeros of a solve): the penalty then rarely comes into play.
    let (_, g0) = block.eval(&x, false);
    for i in 0..x.len() {
        block.fixed[i] = (x[i] <= 0.0 && g0[i] > 0.0) || (x[i] >= 1.0 && g0[i] < 0.0);
    }
    for _round in 0..8 {
        let solver = LBFGS::new(MoreThuenteLineSearch::new(), 7)
            .with_tolerance_grad(1e-6)?
            .with_tolerance_cost(1e-10)?;
        let res = Executor::new(block, solver)
            .configure(|s| s.param(x.clone()).max_iters(max_iters))
            .run();
        // A stop inside an evaluation ends the run, whatever argmin made of it.
        crate::base::cancel::check_interrupted()?;
        let res = res?;
        iterations += res.state().get_iter();
        let best = res
            .state()
            .get_best_param()
            .cloned()
            .unwrap_or_else(|| x.clone());
        block = res
            .problem
            .problem
            .context("fine-tuning: the optimiser ended without handing its problem back")?;
        x = best.into_iter().map(|v| v.clamp(0.0, 1.0)).collect();
        // The next round's active set: variables on a bound that the gradient
        // pushes out of the box. Variables it pulls back in are released.
        // Stop when the set no longer changes.
        let (_, g) = block.eval(&x, false);
        let fixed: Vec<bool> = (0..x.len())
            .map(|i| (x[i] <= 0.0 && g[i] > 0.0) || (x[i] >= 1.0 && g[i] < 0.0))
            .collect();
        if fixed == block.fixed {
            break;
        }
        block.fixed = fixed;
    }
    if block.eval(&x, false).0 < start_cost {
        Ok((x, iterations))
    } else {
        Ok((x0, iterations))
    }
}

/// RMS distance, mm, over the chosen markers visible in `row`.
fn chosen_rmse_mm(
    puppet: &Puppet,
    markers: &[usize],
    row: &[Option<[f64; 3]>],
    w: &[f64],
    mm: f64,
) -> Option<f64> {
    let g = puppet.evaluate(w);
    let (mut s, mut n) = (0.0, 0usize);
    for &m in markers {
        if let Some(p) = row[m] {
            s += (0..3).map(|a| (g[m][a] - p[a]).powi(2)).sum::<f64>();
            n += 1;
        }
    }
    (n > 0).then(|| (s / n as f64).sqrt() * mm)
}

/// Readers refuse non-finite input; a caller of the library might not, and
/// L-BFGS would never end on a NaN.
fn check_finite(rows: &[Vec<Option<[f64; 3]>>], start: &[Vec<f64>]) -> Result<()> {
    if let Some(f) = start.iter().position(|w| w.iter().any(|v| !v.is_finite())) {
        bail!("fine-tuning: the start weights of frame index {f} are not finite");
    }
    if let Some(f) = rows
        .iter()
        .position(|r| r.iter().flatten().flatten().any(|v| !v.is_finite()))
    {
        bail!("fine-tuning: a marker of frame index {f} is not finite");
    }
    Ok(())
}

/// Fine-tunes `start` (full weight rows, one per frame of `rows`, the aligned
/// shot in the marker puppet's order). `mm` is millimetres per puppet unit.
pub fn finetune(
    puppet: &Puppet,
    rows: &[Vec<Option<[f64; 3]>>],
    start: &[Vec<f64>],
    spec: &FinetuneSpec,
    mm: f64,
) -> Result<Finetuned> {
    if rows.len() != start.len() {
        bail!(
            "fine-tuning: {} frames of markers but {} of weights",
            rows.len(),
            start.len()
        );
    }
    if spec.channels.is_empty() {
        bail!("fine-tuning: no channel chosen");
    }
    if spec.markers.is_empty() {
        bail!("fine-tuning: no marker chosen");
    }
    check_finite(rows, start)?;
    let k = spec.channels.len();
    // Starts outside the box (an artist's overshoot) are brought into it.
    let x_start = |f: usize| -> Vec<f64> {
        spec.channels
            .iter()
            .map(|&c| start[f][c].clamp(0.0, 1.0))
            .collect()
    };
    let basis = puppet.is_linear().then(|| puppet.linear_basis());
    let make_block = |frames: std::ops::Range<usize>| Block {
        puppet,
        channels: &spec.channels,
        terms: frames
            .map(|f| {
                FrameTerm::new(
                    puppet,
                    basis.as_ref(),
                    &spec.channels,
                    &spec.markers,
                    &rows[f],
                    &start[f],
                )
            })
            .collect(),
        smoothness: spec.smoothness,
        mm2: mm * mm,
        fixed: Vec::new(),
        penalty: 1e4,
    };
    let mut weights = start.to_vec();
    let mut iterations = 0;
    if spec.smoothness > 0.0 {
        let mut block = make_block(0..rows.len());
        block.fixed = vec![false; k * rows.len()];
        let x0: Vec<f64> = (0..rows.len()).flat_map(x_start).collect();
        let (x, it) = minimise_block(block, x0, spec.max_iters.max(200))?;
        iterations = it;
        for (f, row) in weights.iter_mut().enumerate() {
            for (i, &c) in spec.channels.iter().enumerate() {
                row[c] = x[f * k + i];
            }
        }
    } else {
        let solved: Vec<(Vec<f64>, u64)> = (0..rows.len())
            .into_par_iter()
            .map(|f| {
                crate::base::cancel::check_interrupted()?;
                let mut block = make_block(f..f + 1);
                if matches!(block.terms[0], FrameTerm::Empty) {
                    return Ok((x_start(f), 0));
                }
                block.fixed = vec![false; k];
                minimise_block(block, x_start(f), spec.max_iters)
            })
            .collect::<Result<_>>()?;
        for (f, (x, it)) in solved.into_iter().enumerate() {
            iterations += it;
            for (i, &c) in spec.channels.iter().enumerate() {
                weights[f][c] = x[i];
            }
        }
    }
    let rmse = |w: &[Vec<f64>]| -> Vec<Option<f64>> {
        rows.par_iter()
            .zip(w)
            .map(|(r, w)| chosen_rmse_mm(puppet, &spec.markers, r, w, mm))
            .collect()
    };
    Ok(Finetuned {
        rmse_before_mm: rmse(start),
        rmse_after_mm: rmse(&weights),
        weights,
        iterations,
    })
}
