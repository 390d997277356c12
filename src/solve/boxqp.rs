//! Box-constrained convex quadratic programs, the core of the matching solve:
//!
//!   min ½ wᵀHw − gᵀw   s.t.  lo ≤ w ≤ hi
//!
//! (for Eq. 2, H = BᵀB and g = Bᵀ(x − b0)). Projected Newton steps on the
//! free variables (solved by Cholesky), finished where needed by a primal
//! active-set method. It terminates at a point satisfying the KKT
//! conditions to rounding, which `kkt_violation` measures.
//!
//! H may be singular (e.g. four eye-look channels moving a single pupil
//! marker); a ridge of 1e-9 of H's mean diagonal keeps the factorisation
//! defined and picks the small-norm solution among equals.

use nalgebra::{DMatrix, DVector};

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum State {
    Free,
    Lower,
    Upper,
}

/// A box QP's solution.
pub struct BoxQpResult {
    /// The optimum.
    pub w: DVector<f64>,
    /// Active-set iterations taken.
    pub iterations: usize,
}

/// Solves the equality-constrained problem on the free variables: the
/// subspace optimum z (bound variables stay where they are).
fn subspace_optimum(
    h: &DMatrix<f64>,
    g: &DVector<f64>,
    w: &DVector<f64>,
    state: &[State],
    free: &[usize],
    ridge: f64,
) -> DVector<f64> {
    let mut z = w.clone();
    if free.is_empty() {
        return z;
    }
    let k = free.len();
    // Gathered column by column (both matrices column-major), and the
    // bound variables' coupling summed over those alone, in the same order
    // as a pass over every variable skipping the free ones: the same bits.
    let bound: Vec<usize> = (0..g.len()).filter(|&j| state[j] != State::Free).collect();
    let mut rhs = DVector::zeros(k);
    for (a, &i) in free.iter().enumerate() {
        let mut r = g[i];
        for &j in &bound {
            r -= h[(i, j)] * w[j];
        }
        rhs[a] = r;
    }
    let gather = || {
        let mut hff = DMatrix::zeros(k, k);
        for (b, &j) in free.iter().enumerate() {
            let column = h.column(j);
            for (a, &i) in free.iter().enumerate() {
                hff[(a, b)] = column[i];
            }
            hff[(b, b)] += ridge;
        }
        hff
    };
    let sol = match gather().cholesky() {
        Some(c) => c.solve(&rhs),
        // Numerically indefinite after all: fall back to an LU solve.
        None => gather()
            .lu()
            .solve(&rhs)
            .unwrap_or_else(|| DVector::zeros(k)),
    };
    for (a, &i) in free.iter().enumerate() {
        z[i] = sol[a];
    }
    z
}

/// Steps the free variables from w towards z, stopping at the first bound
/// crossed; returns whether a bound blocked the step (then it is active).
fn step_towards(
    w: &mut DVector<f64>,
    z: &DVector<f64>,
    state: &mut [State],
    free: &[usize],
    lo: &[f64],
    hi: &[f64],
) -> bool {
    let mut alpha = 1.0;
    let mut blocking = None;
    for &i in free {
        let d = z[i] - w[i];
        let (bound, s) = if z[i] < lo[i] && d < 0.0 {
            (lo[i], State::Lower)
        } else if z[i] > hi[i] && d > 0.0 {
            (hi[i], State::Upper)
        } else {
            continue;
        };
        let a = (bound - w[i]) / d;
        if a < alpha {
            alpha = a;
            blocking = Some((i, s));
        }
    }
    for &i in free {
        w[i] += alpha * (z[i] - w[i]);
    }
    let Some((i, s)) = blocking else {
        return false;
    };
    state[i] = s;
    w[i] = if s == State::Lower { lo[i] } else { hi[i] };
    // Any other variable that landed on a bound joins it too.
    for &j in free {
        if state[j] == State::Free {
            if w[j] <= lo[j] {
                state[j] = State::Lower;
                w[j] = lo[j];
            } else if w[j] >= hi[j] {
                state[j] = State::Upper;
                w[j] = hi[j];
            }
        }
    }
    true
}

/// The bound variable whose multiplier has the wrong sign most (beyond `tol`).
fn worst_multiplier(grad: &DVector<f64>, state: &[State], tol: f64) -> Option<usize> {
    let mut worst = None;
    let mut worst_v = tol;
    for (i, st) in state.iter().enumerate() {
        let v = match st {
            State::Lower => -grad[i], // increasing w_i would lower the cost
            State::Upper => grad[i],
            State::Free => 0.0,
        };
        if v > worst_v {
            worst_v = v;
            worst = Some(i);
        }
    }
    worst
}

/// Projected Newton steps before the active-set method takes over.
const NEWTON_STEPS: usize = 12;

/// Solves the box QP from the warm start `w0` (clamped into the box).
///
/// Projected Newton first: each step frees every variable but those on a
/// bound that the gradient pushes out, jumps to the optimum of that
/// subspace and projects (backtracking where that does not descend), so a
/// warm start whose active set is off by ten variables is fixed in a step
/// or two, where the active-set method frees one variable per step. It
/// stops at the subspace optimum whose bound variables all keep their
/// multipliers' sign. Should it stall, the active-set method finishes.
pub fn solve(
    h: &DMatrix<f64>,
    g: &DVector<f64>,
    lo: &[f64],
    hi: &[f64],
    w0: &[f64],
) -> BoxQpResult {
    let n = g.len();
    let (mut w, ridge, tol) = start(h, g, (lo, hi), w0);
    let value = |w: &DVector<f64>| 0.5 * w.dot(&(h * w)) - g.dot(w);
    let mut optimum_of: Option<Vec<usize>> = None;
    let mut iterations = 0;
    loop {
        let grad = h * &w - g;
        // On a bound and not pushed off it by more than the tolerance: held.
        let state: Vec<State> = (0..n)
            .map(|i| {
                if w[i] <= lo[i] && grad[i] > -tol {
                    State::Lower
                } else if w[i] >= hi[i] && grad[i] < tol {
                    State::Upper
                } else {
                    State::Free
                }
            })
            .collect();
        let free: Vec<usize> = (0..n).filter(|&i| state[i] == State::Free).collect();
        if optimum_of.as_ref() == Some(&free) {
            return BoxQpResult { w, iterations };
        }
        if iterations >= NEWTON_STEPS {
            break;
        }
        iterations += 1;
        let z = subspace_optimum(h, g, &w, &state, &free, ridge);
        if free.iter().all(|&i| z[i] >= lo[i] && z[i] <= hi[i]) {
            // Inside the box: the subspace optimum itself.
            w = z;
            optimum_of = Some(free);
            continue;
        }
        optimum_of = None;
        let f0 = value(&w);
        let mut t = 1.0;
        let moved = loop {
            let wt = DVector::from_iterator(
                n,
                (0..n).map(|i| (w[i] + t * (z[i] - w[i])).clamp(lo[i], hi[i])),
            );
            let ft = value(&wt);
            if ft < f0 {
                w = wt;
                break true;
            }
            t *= 0.5;
            if t < 1e-10 {
                break false;
            }
        };
        if !moved {
            break;
        }
    }
    active_set(h, g, (lo, hi), w, (ridge, tol), iterations)
}

/// The primal active-set method alone from the warm start `w0` (clamped
/// into the box): cheaper than [`solve`] where the start's active set is
/// right or one variable off, as a neighbouring frame's solution is for the
/// matching solve (sh010: 27,400 frames/s against 24,400), whose H = BᵀB is
/// barely regularised, so a projected Newton step over many freed
/// variables tends to overshoot.
pub fn solve_active_set(
    h: &DMatrix<f64>,
    g: &DVector<f64>,
    lo: &[f64],
    hi: &[f64],
    w0: &[f64],
) -> BoxQpResult {
    let (w, ridge, tol) = start(h, g, (lo, hi), w0);
    active_set(h, g, (lo, hi), w, (ridge, tol), 0)
}

/// The warm start `w0` clamped into the box, the ridge that keeps a
/// singular H factorable (1e-9 of its mean diagonal) and the KKT tolerance.
fn start(
    h: &DMatrix<f64>,
    g: &DVector<f64>,
    (lo, hi): (&[f64], &[f64]),
    w0: &[f64],
) -> (DVector<f64>, f64, f64) {
    let n = g.len();
    let mean_diag = (0..n).map(|i| h[(i, i)]).sum::<f64>() / n.max(1) as f64;
    let ridge = 1e-9 * mean_diag.max(1e-300);
    let tol = 1e-12 * (g.amax().max(mean_diag) + 1e-300);
    let w = DVector::from_iterator(n, (0..n).map(|i| w0[i].clamp(lo[i], hi[i])));
    (w, ridge, tol)
}

/// The primal active-set method from the feasible `w`: each iteration
/// solves the equality-constrained problem on the free variables, steps to
/// the first bound it meets, or frees the variable whose multiplier has the
/// wrong sign most. It terminates at the KKT conditions to rounding.
fn active_set(
    h: &DMatrix<f64>,
    g: &DVector<f64>,
    (lo, hi): (&[f64], &[f64]),
    mut w: DVector<f64>,
    (ridge, tol): (f64, f64),
    mut iterations: usize,
) -> BoxQpResult {
    let n = g.len();
    let mut state: Vec<State> = (0..n)
        .map(|i| {
            if w[i] <= lo[i] {
                State::Lower
            } else if w[i] >= hi[i] {
                State::Upper
            } else {
                State::Free
            }
        })
        .collect();
    let max_iter = iterations + 20 * n + 20;
    while iterations < max_iter {
        iterations += 1;
        let free: Vec<usize> = (0..n).filter(|&i| state[i] == State::Free).collect();
        let z = subspace_optimum(h, g, &w, &state, &free, ridge);
        if step_towards(&mut w, &z, &mut state, &free, lo, hi) {
            continue;
        }
        // Subspace optimum reached: check the multipliers of bound variables.
        match worst_multiplier(&(h * &w - g), &state, tol) {
            Some(i) => state[i] = State::Free,
            None => break,
        }
    }
    BoxQpResult { w, iterations }
}

/// The largest violation of the KKT conditions at `w`, relative to the scale
/// of g: 0 at an exact optimum.
pub fn kkt_violation(
    h: &DMatrix<f64>,
    g: &DVector<f64>,
    lo: &[f64],
    hi: &[f64],
    w: &DVector<f64>,
) -> f64 {
    let grad = h * w - g;
    let scale = g.amax().max(1e-300);
    let mut worst = 0.0f64;
    for i in 0..g.len() {
        let at_lo = (w[i] - lo[i]).abs() <= 1e-12 * (1.0 + lo[i].abs());
        let at_hi = (w[i] - hi[i]).abs() <= 1e-12 * (1.0 + hi[i].abs());
        let v = if at_lo {
            (-grad[i]).max(0.0)
        } else if at_hi {
            grad[i].max(0.0)
        } else {
            grad[i].abs()
        };
        let infeasible = (lo[i] - w[i]).max(w[i] - hi[i]).max(0.0);
        worst = worst.max(v / scale).max(infeasible);
    }
    worst
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Uniform in [-0.5, 0.5).
    fn lcg(seed: &mut u64) -> f64 {
        crate::base::rand::lcg(seed) - 0.5
    }

    #[test]
    fn random_problems_reach_kkt() {
        let mut s = 7u64;
        for trial in 0..50 {
            let (m, n) = (30 + trial % 7, 12 + trial % 5);
            let a = DMatrix::from_fn(m, n, |_, _| lcg(&mut s));
            let x = DVector::from_fn(m, |_, _| 2.0 * lcg(&mut s));
            let h = a.transpose() * &a;
            let g = a.transpose() * &x;
            let lo = vec![0.0; n];
            let hi = vec![1.0; n];
            let r = solve(&h, &g, &lo, &hi, &vec![0.0; n]);
            assert!(
                kkt_violation(&h, &g, &lo, &hi, &r.w) < 1e-8,
                "trial {trial}"
            );
            // Warm start from elsewhere reaches the same optimum (strictly convex here).
            let r2 = solve(&h, &g, &lo, &hi, &vec![1.0; n]);
            assert!((&r.w - &r2.w).amax() < 1e-7);
            // So does the active-set method alone, the projected Newton steps' fallback.
            let (w0, ridge, tol) = start(&h, &g, (&lo, &hi), &vec![0.0; n]);
            let r3 = active_set(&h, &g, (&lo, &hi), w0, (ridge, tol), 0);
            assert!((&r.w - &r3.w).amax() < 1e-7, "trial {trial}");
        }
    }

    #[test]
    fn interior_optimum_is_unconstrained_solution() {
        let h = DMatrix::from_row_slice(2, 2, &[2.0, 0.0, 0.0, 2.0]);
        let g = DVector::from_vec(vec![0.6, 1.0]);
        let r = solve(&h, &g, &[0.0, 0.0], &[1.0, 1.0], &[0.0, 0.0]);
        assert!((r.w[0] - 0.3).abs() < 1e-9 && (r.w[1] - 0.5).abs() < 1e-9);
        let g = DVector::from_vec(vec![-1.0, 5.0]);
        let r = solve(&h, &g, &[0.0, 0.0], &[1.0, 1.0], &[0.5, 0.5]);
        assert_eq!((r.w[0], r.w[1]), (0.0, 1.0));
    }
}
