//! The Newton step's linear system: block-pentadiagonal in time (a block
//! per frame, on that frame's free channels), factored as H = L Δ Lᵀ and
//! solved by substitution.

use nalgebra::{DMatrix, DVector};

use crate::solve::refine::Quadratic;

/// Which variables are free in each frame (the rest sit on a bound).
pub(super) type FreeSets = Vec<Vec<usize>>;

/// The Newton system on the free variables, block-pentadiagonal in time,
/// factored as H = L Δ Lᵀ (L unit lower, bandwidth two frames). The
/// temporal blocks H_{f+1,f} and H_{f+2,f} are diagonal in the channels, so
/// every product with them is a gather: per frame the factorisation costs
/// one inverse of Δ_f and two dense products, half the flops of a block
/// Cholesky's five.
pub(super) struct BlockBanded {
    /// Δ_f⁻¹ (n_f × n_f).
    dinv: Vec<DMatrix<f64>>,
    /// L_{f+1,f} (n_{f+1} × n_f).
    sub1: Vec<DMatrix<f64>>,
    /// L_{f+2,f}ᵀ (n_f × n_{f+2}): its columns are columns of Δ_f⁻¹, scaled.
    sub2t: Vec<DMatrix<f64>>,
}

/// Where each free channel of frame `to` sits among the free channels of
/// frame `from` (None: not free there).
#[inline(always)]
fn positions(free: &FreeSets, to: usize, from: usize) -> Vec<Option<usize>> {
    free[to]
        .iter()
        .map(|c| free[from].binary_search(c).ok())
        .collect()
}

impl BlockBanded {
    /// Assembles and factors H restricted to `free`: frame blocks 2A_f plus
    /// the temporal coupling `m(f, k, c)` of channel c between f and f+k.
    /// Compiled for AVX-512 where the CPU has it (the same operations, so
    /// the same bits): the block inverses and gathers ran two lanes wide.
    pub(super) fn assemble(
        quads: &[Quadratic],
        free: &FreeSets,
        m: &dyn Fn(usize, usize, usize) -> f64,
    ) -> BlockBanded {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F.
            return unsafe { Self::assemble_avx512(quads, free, m) };
        }
        Self::assemble_with(quads, free, m)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    fn assemble_avx512(
        quads: &[Quadratic],
        free: &FreeSets,
        m: &dyn Fn(usize, usize, usize) -> f64,
    ) -> BlockBanded {
        Self::assemble_with(quads, free, m)
    }

    #[inline(always)]
    fn assemble_with(
        quads: &[Quadratic],
        free: &FreeSets,
        m: &dyn Fn(usize, usize, usize) -> f64,
    ) -> BlockBanded {
        let t = quads.len();
        let mut dinv: Vec<DMatrix<f64>> = Vec::with_capacity(t);
        let mut sub1: Vec<DMatrix<f64>> = Vec::with_capacity(t);
        let mut sub2t: Vec<DMatrix<f64>> = Vec::with_capacity(t);
        // M_{f+1,f} = H_{f+1,f} − L_{f+1,f−1} Δ_{f−1} L_{f,f−1}ᵀ, whose product
        // with Δ_f⁻¹ is L_{f+1,f}; kept for Δ_{f+1}.
        let mut m_prev: Option<DMatrix<f64>> = None;
        for f in 0..t {
            let cols = &free[f];
            let a = quads[f].a.as_slice();
            let d = quads[f].a.nrows();
            let mut delta = DMatrix::from_fn(cols.len(), cols.len(), |i, j| {
                2.0 * a[cols[j] * d + cols[i]]
            });
            for (i, &c) in cols.iter().enumerate() {
                delta[(i, i)] += m(f, 0, c);
            }
            if let Some(mp) = &m_prev {
                // − L_{f,f−1} Δ_{f−1} L_{f,f−1}ᵀ = − M Δ⁻¹ Mᵀ = − L_{f,f−1} Mᵀ.
                gemm_into(&mut delta, 1.0, (&sub1[f - 1], false), (mp, true), -1.0);
            }
            if f >= 2 {
                // − H_{f,f−2} Δ_{f−2}⁻¹ H_{f,f−2}ᵀ: a gather from Δ_{f−2}⁻¹.
                let p = positions(free, f, f - 2);
                let di = &dinv[f - 2];
                // (The couplings looked up once per channel, not per pair.)
                let h: Vec<f64> = cols.iter().map(|&c| m(f - 2, 2, c)).collect();
                for (i, pi) in p.iter().enumerate() {
                    let Some(pi) = *pi else { continue };
                    for (j, pj) in p.iter().enumerate() {
                        if let Some(pj) = *pj {
                            delta[(i, j)] -= h[i] * h[j] * di[(pi, pj)];
                        }
                    }
                }
            }
            let l = cholesky_lower(delta);
            let l_inv = lower_inverse(&l);
            let mut di = DMatrix::zeros(cols.len(), cols.len());
            gemm_into(&mut di, 0.0, (&l_inv, true), (&l_inv, false), 1.0);
            if f + 1 < t {
                let rows = &free[f + 1];
                let p1 = positions(free, f + 1, f);
                let mut mf = DMatrix::zeros(rows.len(), cols.len());
                for (i, pi) in p1.iter().enumerate() {
                    if let Some(pi) = *pi {
                        mf[(i, pi)] = m(f, 1, rows[i]);
                    }
                }
                if f >= 1 {
                    // − L_{f+1,f−1} Δ_{f−1} L_{f,f−1}ᵀ = − H_{f+1,f−1} L_{f,f−1}ᵀ.
                    let p = positions(free, f + 1, f - 1);
                    for (i, pi) in p.iter().enumerate() {
                        let Some(pi) = *pi else { continue };
                        let hi = m(f - 1, 2, rows[i]);
                        for j in 0..cols.len() {
                            mf[(i, j)] -= hi * sub1[f - 1][(j, pi)];
                        }
                    }
                }
                let mut l1 = DMatrix::zeros(rows.len(), cols.len());
                gemm_into(&mut l1, 0.0, (&mf, false), (&di, false), 1.0);
                sub1.push(l1);
                m_prev = Some(mf);
            } else {
                sub1.push(DMatrix::zeros(0, cols.len()));
            }
            if f + 2 < t {
                // L_{f+2,f} = H_{f+2,f} Δ_f⁻¹: rows of Δ_f⁻¹, scaled; stored
                // transposed, so each is a contiguous column of the symmetric
                // Δ_f⁻¹ (row by row it was a strided gather, a third of the
                // factorisation's time).
                let rows = &free[f + 2];
                let p2 = positions(free, f + 2, f);
                let mut l2t = DMatrix::zeros(cols.len(), rows.len());
                for (i, pi) in p2.iter().enumerate() {
                    if let Some(pi) = *pi {
                        let h = m(f, 2, rows[i]);
                        for (dst, &v) in l2t.column_mut(i).iter_mut().zip(di.column(pi).iter()) {
                            *dst = h * v;
                        }
                    }
                }
                sub2t.push(l2t);
            } else {
                sub2t.push(DMatrix::zeros(cols.len(), 0));
            }
            dinv.push(di);
        }
        BlockBanded { dinv, sub1, sub2t }
    }

    /// Solves H z = rhs (rhs on all variables; only the free ones are used).
    pub(super) fn solve(&self, free: &FreeSets, rhs: &[Vec<f64>]) -> Vec<DVector<f64>> {
        let t = self.dinv.len();
        let mut z: Vec<DVector<f64>> = Vec::with_capacity(t);
        for f in 0..t {
            let mut r = DVector::from_iterator(free[f].len(), free[f].iter().map(|&c| rhs[f][c]));
            if f >= 1 {
                r -= &self.sub1[f - 1] * &z[f - 1];
            }
            if f >= 2 {
                r -= self.sub2t[f - 2].tr_mul(&z[f - 2]);
            }
            z.push(r);
        }
        let mut x: Vec<DVector<f64>> = vec![DVector::zeros(0); t];
        for f in (0..t).rev() {
            let mut u = &self.dinv[f] * &z[f];
            if f + 1 < t {
                u -= self.sub1[f].tr_mul(&x[f + 1]);
            }
            if f + 2 < t {
                u -= &self.sub2t[f] * &x[f + 2];
            }
            x[f] = u;
        }
        x
    }
}

/// `dst ← keep·dst + scale·a′b′`, with a′ = a or aᵀ and b′ = b or bᵀ
/// (`true`: transposed; a stride, not a copy), by the `gemm` crate's f64
/// kernels (AVX-512 where the CPU has it): on the ~50×50 blocks of the
/// temporal factor, faster than nalgebra's products.
fn gemm_into(
    dst: &mut DMatrix<f64>,
    keep: f64,
    (a, at): (&DMatrix<f64>, bool),
    (b, bt): (&DMatrix<f64>, bool),
    scale: f64,
) {
    let (m, n) = dst.shape();
    let k = if at { a.nrows() } else { a.ncols() };
    // Column-major: (i, j) at i + j·nrows; a transposed view swaps the strides.
    let strides = |x: &DMatrix<f64>, t: bool| -> (usize, usize) {
        let ld = x.nrows();
        if t {
            (1, ld)
        } else {
            (ld, 1)
        }
    };
    let (a_cs, a_rs) = strides(a, at);
    let (b_cs, b_rs) = strides(b, bt);
    let a_shape = if at {
        (a.ncols(), a.nrows())
    } else {
        a.shape()
    };
    let b_shape = if bt {
        (b.ncols(), b.nrows())
    } else {
        b.shape()
    };
    assert!(
        a_shape == (m, k) && b_shape == (k, n),
        "gemm_into: shapes do not chain"
    );
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        *dst *= keep;
        return;
    }
    let keep = (keep != 0.0).then_some(keep);
    strided_product(
        dst.as_mut_slice(),
        (m, n, k),
        keep,
        (a.as_slice(), a_rs, a_cs),
        (b.as_slice(), b_rs, b_cs),
        scale,
    );
}

/// `dst ← keep·dst + scale·a′b′` (`keep` None: dst not read) by the `gemm`
/// crate's kernels, for f64 or f32: dst m × n column-major (leading
/// dimension m), a′ m × k and b′ k × n given by their row and column
/// strides into their storage. The temporal factor's f64 blocks and ADMM's
/// f32 products both come here.
pub(super) fn strided_product<T: Copy + 'static>(
    dst: &mut [T],
    (m, n, k): (usize, usize, usize),
    keep: Option<T>,
    (a, a_rs, a_cs): (&[T], usize, usize),
    (b, b_rs, b_cs): (&[T], usize, usize),
    scale: T,
) {
    if m == 0 || n == 0 {
        return;
    }
    assert!(
        k > 0,
        "strided_product: an empty sum (the caller scales dst)"
    );
    let last = |rows: usize, cols: usize, rs: usize, cs: usize| (rows - 1) * rs + (cols - 1) * cs;
    assert!(
        dst.len() == m * n && a.len() > last(m, k, a_rs, a_cs) && b.len() > last(k, n, b_rs, b_cs),
        "strided_product: shapes do not fit their storage"
    );
    // SAFETY: the assertion keeps every index inside its slice; dst does not
    // alias a or b (a `&mut` cannot alias the `&`s).
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            m as isize,
            1,
            keep.is_some(),
            a.as_ptr(),
            a_cs as isize,
            a_rs as isize,
            b.as_ptr(),
            b_cs as isize,
            b_rs as isize,
            keep.unwrap_or(scale),
            scale,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// The inverse of a lower-triangular matrix (lower-triangular): column j
/// solves L x = e_j by forward substitution, each step an axpy down a
/// contiguous column of L (column-major), which vectorises.
#[inline(always)]
fn lower_inverse(l: &DMatrix<f64>) -> DMatrix<f64> {
    let n = l.nrows();
    let mut inv = DMatrix::zeros(n, n);
    let ls = l.as_slice();
    for j in 0..n {
        let x = &mut inv.as_mut_slice()[j * n..(j + 1) * n];
        x[j] = 1.0;
        for k in j..n {
            let xk = x[k] / ls[k * n + k];
            x[k] = xk;
            if xk != 0.0 {
                for (xi, &lik) in x[k + 1..].iter_mut().zip(&ls[k * n + k + 1..(k + 1) * n]) {
                    *xi -= xk * lik;
                }
            }
        }
    }
    inv
}

/// The lower Cholesky factor of a symmetric positive semidefinite block,
/// with a tiny ridge where it is singular (several channels moving one
/// marker the same way).
#[inline(always)]
fn cholesky_lower(mut s: DMatrix<f64>) -> DMatrix<f64> {
    let n = s.nrows();
    if n == 0 {
        return s;
    }
    let mean = (0..n).map(|i| s[(i, i)].abs()).sum::<f64>() / n as f64;
    let mut ridge = 1e-12 * mean.max(1e-300);
    for _ in 0..8 {
        if let Some(c) = s.clone().cholesky() {
            return c.l();
        }
        for i in 0..n {
            s[(i, i)] += ridge;
        }
        ridge *= 100.0;
    }
    DMatrix::identity(n, n) * mean.max(1e-300).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gemm_into_is_the_product_for_every_transpose() {
        let a = DMatrix::from_fn(5, 3, |i, j| (i * 3 + j) as f64 * 0.37 - 1.0);
        let b = DMatrix::from_fn(3, 4, |i, j| (i + 2 * j) as f64 * 0.21 + 0.5);
        let c0 = DMatrix::from_fn(5, 4, |i, j| (i as f64 - j as f64) * 0.1);
        let at = a.transpose();
        let bt = b.transpose();
        for (lhs, rhs) in [
            ((&a, false), (&b, false)),
            ((&at, true), (&b, false)),
            ((&a, false), (&bt, true)),
            ((&at, true), (&bt, true)),
        ] {
            let mut c = c0.clone();
            gemm_into(&mut c, 0.5, lhs, rhs, -2.0);
            let want = &c0 * 0.5 - &a * &b * 2.0;
            assert!((c - want).amax() < 1e-12);
            let mut c = c0.clone();
            gemm_into(&mut c, 0.0, lhs, rhs, 1.0);
            assert!((c - &a * &b).amax() < 1e-12);
        }
    }
}
