//! The Newton step's linear system: block-pentadiagonal in time (a block
//! per frame, on that frame's free channels), factored as H = L Δ Lᵀ and
//! solved by substitution.
//!
//! The factorisation is a chain: each frame's block needs the two before
//! it. On a long window it runs from both ends at once, on two workers
//! (the frames ordered first half ascending, second half descending, the
//! two middle frames last): the halves meet in a two-frame Schur
//! complement, and the window's factorisation takes half the time where
//! nothing else is running (a shot shorter than one temporal block).

use nalgebra::{DMatrix, DVector};

use crate::solve::refine::Quadratic;

/// Which variables are free in each frame (the rest sit on a bound).
pub(super) type FreeSets = Vec<Vec<usize>>;

/// Windows of at least this many frames are factored from both ends.
const TWO_ENDED_FRAMES: usize = 96;

/// The system's parts: each frame's data block 2A_f (from its quadratic),
/// the free variables, and the temporal coupling `m(f, k, c)` of channel c
/// between frames f and f+k (k = 0, 1, 2; diagonal in the channels).
#[derive(Clone, Copy)]
struct System<'a> {
    quads: &'a [Quadratic],
    free: &'a FreeSets,
    m: &'a (dyn Fn(usize, usize, usize) -> f64 + Sync),
}

/// The Newton system on the free variables, block-pentadiagonal in time,
/// factored as H = L Δ Lᵀ (L unit lower, bandwidth two frames). The
/// temporal blocks H_{f+1,f} and H_{f+2,f} are diagonal in the channels, so
/// every product with them is a gather: per frame the factorisation costs
/// one inverse of Δ_f and two dense products, half the flops of a block
/// Cholesky's five.
pub(super) enum BlockBanded {
    /// One chain over every frame, first to last.
    Chain(Chain),
    /// `head` over frames 0..s+2 ascending, `tail` over frames t−1 down to
    /// s+2; the head's last two (s, s+1) carry the tail's Schur complement.
    TwoEnded { head: Chain, tail: Chain, s: usize },
}

/// The factors of a run of frames eliminated in order: position p is frame
/// p, or frame t−1−p when `reversed`. Its blocks reach two positions past
/// the last it eliminates (into the frames it meets).
pub(super) struct Chain {
    reversed: bool,
    t: usize,
    /// Positions that exist: those eliminated and those they reach.
    end: usize,
    /// Δ_p⁻¹ (n_p × n_p).
    dinv: Vec<DMatrix<f64>>,
    /// L_{p+1,p} (n_{p+1} × n_p).
    sub1: Vec<DMatrix<f64>>,
    /// L_{p+2,p}ᵀ (n_p × n_{p+2}): its columns are columns of Δ_p⁻¹, scaled.
    sub2t: Vec<DMatrix<f64>>,
    /// M_{p+1,p} = H_{p+1,p} − L_{p+1,p−1} Δ_{p−1} L_{p,p−1}ᵀ of the last
    /// position eliminated, whose product with Δ_p⁻¹ is L_{p+1,p}.
    m_prev: Option<DMatrix<f64>>,
}

/// What the other half of a two-ended factorisation has already taken
/// from one frame's block (`diag`) and from its coupling to the next
/// frame (`next`, n_{p+1} × n_p).
struct Taken {
    diag: DMatrix<f64>,
    next: Option<DMatrix<f64>>,
}

/// The Hessian of Σ_{f,c} q(f, c)·(w_{f+1,c} − 2w_{f,c} + w_{f−1,c})² as
/// couplings: `[k][c]` of frame f is channel c's between f and f+k (k = 0,
/// 1, 2), `q` zero outside the frames.
pub(super) fn second_difference_coupling(
    t: usize,
    d: usize,
    q: impl Fn(isize, usize) -> f64,
) -> Vec<[Vec<f64>; 3]> {
    (0..t as isize)
        .map(|f| {
            let row = |k: usize| -> Vec<f64> {
                (0..d)
                    .map(|c| match k {
                        0 => q(f - 1, c) + 4.0 * q(f, c) + q(f + 1, c),
                        1 => -2.0 * q(f, c) - 2.0 * q(f + 1, c),
                        _ => q(f + 1, c),
                    })
                    .collect()
            };
            [row(0), row(1), row(2)]
        })
        .collect()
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

impl Chain {
    fn new(reversed: bool, t: usize, end: usize) -> Chain {
        Chain {
            reversed,
            t,
            end,
            dinv: Vec::with_capacity(end),
            sub1: Vec::with_capacity(end),
            sub2t: Vec::with_capacity(end),
            m_prev: None,
        }
    }

    #[inline(always)]
    fn frame(&self, p: usize) -> usize {
        if self.reversed {
            self.t - 1 - p
        } else {
            p
        }
    }

    /// The temporal coupling of channel c between positions p and p+k.
    #[inline(always)]
    fn h(&self, sys: &System, p: usize, k: usize, c: usize) -> f64 {
        let lower = if self.reversed { self.t - 1 - p - k } else { p };
        (sys.m)(lower, k, c)
    }

    #[inline(always)]
    fn cols<'s>(&self, sys: &System<'s>, p: usize) -> &'s [usize] {
        &sys.free[self.frame(p)]
    }

    #[inline(always)]
    fn positions(&self, sys: &System, to: usize, from: usize) -> Vec<Option<usize>> {
        positions(sys.free, self.frame(to), self.frame(from))
    }

    /// Eliminates the next position, less what `taken` says the other half
    /// has eliminated from it. Compiled for AVX-512 or AVX2 where the CPU
    /// has them (the same operations, so the same bits): the block inverses
    /// and gathers ran two lanes wide.
    fn step(&mut self, sys: &System, taken: Option<&Taken>) {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU has AVX-512F.
                return unsafe { self.step_avx512(sys, taken) };
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU has AVX2.
                return unsafe { self.step_avx2(sys, taken) };
            }
        }
        self.step_with(sys, taken)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn step_avx2(&mut self, sys: &System, taken: Option<&Taken>) {
        self.step_with(sys, taken)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    fn step_avx512(&mut self, sys: &System, taken: Option<&Taken>) {
        self.step_with(sys, taken)
    }

    #[inline(always)]
    fn step_with(&mut self, sys: &System, taken: Option<&Taken>) {
        let p = self.dinv.len();
        let cols = self.cols(sys, p);
        let f = self.frame(p);
        let a = sys.quads[f].a.as_slice();
        let d = sys.quads[f].a.nrows();
        let mut delta = DMatrix::from_fn(cols.len(), cols.len(), |i, j| {
            2.0 * a[cols[j] * d + cols[i]]
        });
        for (i, &c) in cols.iter().enumerate() {
            delta[(i, i)] += (sys.m)(f, 0, c);
        }
        if let Some(mp) = &self.m_prev {
            // − L_{p,p−1} Δ_{p−1} L_{p,p−1}ᵀ = − M Δ⁻¹ Mᵀ = − L_{p,p−1} Mᵀ.
            gemm_into(
                &mut delta,
                1.0,
                (&self.sub1[p - 1], false),
                (mp, true),
                -1.0,
            );
        }
        if p >= 2 {
            self.add_two_back(sys, &mut delta, p, -1.0);
        }
        if let Some(taken) = taken {
            delta -= &taken.diag;
        }
        let di = spd_inverse(delta);
        if p + 1 < self.end {
            let rows = self.cols(sys, p + 1);
            let p1 = self.positions(sys, p + 1, p);
            let mut mf = DMatrix::zeros(rows.len(), cols.len());
            for (i, pi) in p1.iter().enumerate() {
                if let Some(pi) = *pi {
                    mf[(i, pi)] = self.h(sys, p, 1, rows[i]);
                }
            }
            if p >= 1 {
                // − L_{p+1,p−1} Δ_{p−1} L_{p,p−1}ᵀ.
                self.add_across(sys, &mut mf, p, -1.0);
            }
            if let Some(next) = taken.and_then(|t| t.next.as_ref()) {
                mf -= next;
            }
            let mut l1 = DMatrix::zeros(rows.len(), cols.len());
            gemm_into(&mut l1, 0.0, (&mf, false), (&di, false), 1.0);
            self.sub1.push(l1);
            self.m_prev = Some(mf);
        } else {
            self.sub1.push(DMatrix::zeros(0, cols.len()));
        }
        if p + 2 < self.end {
            // L_{p+2,p} = H_{p+2,p} Δ_p⁻¹: rows of Δ_p⁻¹, scaled; stored
            // transposed, so each is a contiguous column of the symmetric
            // Δ_p⁻¹ (row by row it was a strided gather, a third of the
            // factorisation's time).
            let rows = self.cols(sys, p + 2);
            let p2 = self.positions(sys, p + 2, p);
            let mut l2t = DMatrix::zeros(cols.len(), rows.len());
            for (i, pi) in p2.iter().enumerate() {
                if let Some(pi) = *pi {
                    let h = self.h(sys, p, 2, rows[i]);
                    for (dst, &v) in l2t.column_mut(i).iter_mut().zip(di.column(pi).iter()) {
                        *dst = h * v;
                    }
                }
            }
            self.sub2t.push(l2t);
        } else {
            self.sub2t.push(DMatrix::zeros(cols.len(), 0));
        }
        self.dinv.push(di);
    }

    /// `u += sign · H_{p,p−2} Δ_{p−2}⁻¹ H_{p,p−2}ᵀ` (n_p × n_p): what
    /// eliminating position p−2 takes from p's block, a gather from
    /// Δ_{p−2}⁻¹ since H_{p,p−2} is diagonal in the channels.
    #[inline(always)]
    fn add_two_back(&self, sys: &System, u: &mut DMatrix<f64>, p: usize, sign: f64) {
        let pos = self.positions(sys, p, p - 2);
        let di = &self.dinv[p - 2];
        // (The couplings looked up once per channel, not per pair.)
        let h: Vec<f64> = self
            .cols(sys, p)
            .iter()
            .map(|&c| self.h(sys, p - 2, 2, c))
            .collect();
        for (i, pi) in pos.iter().enumerate() {
            let Some(pi) = *pi else { continue };
            for (j, pj) in pos.iter().enumerate() {
                if let Some(pj) = *pj {
                    u[(i, j)] += sign * (h[i] * h[j] * di[(pi, pj)]);
                }
            }
        }
    }

    /// `u += sign · H_{p+1,p−1} L_{p,p−1}ᵀ` (n_{p+1} × n_p), which is
    /// L_{p+1,p−1} Δ_{p−1} L_{p,p−1}ᵀ: what eliminating position p−1 takes
    /// from the coupling of p+1 to p.
    #[inline(always)]
    fn add_across(&self, sys: &System, u: &mut DMatrix<f64>, p: usize, sign: f64) {
        let rows = self.cols(sys, p + 1);
        let l = &self.sub1[p - 1];
        for (i, pi) in self.positions(sys, p + 1, p - 1).iter().enumerate() {
            let Some(pi) = *pi else { continue };
            let hi = self.h(sys, p - 1, 2, rows[i]);
            for j in 0..u.ncols() {
                u[(i, j)] += sign * (hi * l[(j, pi)]);
            }
        }
    }

    /// After every position but the last two (the frames met) is
    /// eliminated: what the elimination has taken from those two, as the
    /// other half's [`Taken`] of each, the nearer first.
    fn taken_from_the_met(&self, sys: &System) -> [Taken; 2] {
        let q = self.dinv.len();
        let (near, far) = (self.cols(sys, q), self.cols(sys, q + 1));
        // The nearer: L_{q,q−1} M_{q,q−1}ᵀ + H_{q,q−2} Δ_{q−2}⁻¹ H_{q,q−2}ᵀ.
        let mut u_near = DMatrix::zeros(near.len(), near.len());
        let mp = self
            .m_prev
            .as_ref()
            .expect("a chain meets after two positions");
        gemm_into(
            &mut u_near,
            0.0,
            (&self.sub1[q - 1], false),
            (mp, true),
            1.0,
        );
        self.add_two_back(sys, &mut u_near, q, 1.0);
        // The farther: H_{q+1,q−1} Δ_{q−1}⁻¹ H_{q+1,q−1}ᵀ; and its coupling
        // to the nearer, H_{q+1,q−1} L_{q,q−1}ᵀ (n_{q+1} × n_q).
        let mut u_far = DMatrix::zeros(far.len(), far.len());
        self.add_two_back(sys, &mut u_far, q + 1, 1.0);
        let mut u_cross = DMatrix::zeros(far.len(), near.len());
        self.add_across(sys, &mut u_cross, q, 1.0);
        // In the meeting chain the farther frame comes first, and its
        // coupling runs to the nearer: the transpose.
        [
            Taken {
                diag: u_far,
                next: Some(u_cross.transpose()),
            },
            Taken {
                diag: u_near,
                next: None,
            },
        ]
    }

    /// Forward substitution L y = r over positions `range` (y holds the
    /// earlier positions), `extra(p, r)` subtracting couplings from outside;
    /// one column per right-hand side.
    fn forward(
        &self,
        free: &FreeSets,
        rhs: &[&[Vec<f64>]],
        y: &mut Vec<DMatrix<f64>>,
        range: std::ops::Range<usize>,
        extra: impl Fn(usize, &mut DMatrix<f64>),
    ) {
        for p in range {
            let f = self.frame(p);
            let mut r = DMatrix::from_fn(free[f].len(), rhs.len(), |i, j| rhs[j][f][free[f][i]]);
            if p >= 1 {
                r -= &self.sub1[p - 1] * &y[p - 1];
            }
            if p >= 2 {
                r -= self.sub2t[p - 2].tr_mul(&y[p - 2]);
            }
            extra(p, &mut r);
            y.push(r);
        }
    }

    /// Back substitution Δ Lᵀ x = y over positions `range`, descending;
    /// `x(p)` is position p's solution, known for the later positions
    /// (those past the chain come from `beyond`).
    fn backward(
        &self,
        y: &[DMatrix<f64>],
        x: &mut [DMatrix<f64>],
        range: std::ops::Range<usize>,
        beyond: [Option<&DMatrix<f64>>; 2],
    ) {
        let n = self.dinv.len();
        fn at<'a>(
            x: &'a [DMatrix<f64>],
            beyond: [Option<&'a DMatrix<f64>>; 2],
            n: usize,
            q: usize,
        ) -> &'a DMatrix<f64> {
            if q < n {
                &x[q]
            } else {
                beyond[q - n].expect("the frames met are solved first")
            }
        }
        for p in range.rev() {
            let mut u = &self.dinv[p] * &y[p];
            if p + 1 < self.end {
                u -= self.sub1[p].tr_mul(at(x, beyond, n, p + 1));
            }
            if p + 2 < self.end {
                u -= &self.sub2t[p] * at(x, beyond, n, p + 2);
            }
            x[p] = u;
        }
    }
}

impl BlockBanded {
    /// Assembles and factors H restricted to `free`: frame blocks 2A_f plus
    /// the temporal coupling `m(f, k, c)` of channel c between f and f+k.
    pub(super) fn assemble(
        quads: &[Quadratic],
        free: &FreeSets,
        m: &(dyn Fn(usize, usize, usize) -> f64 + Sync),
    ) -> BlockBanded {
        Self::factor(System { quads, free, m }, quads.len() >= TWO_ENDED_FRAMES)
    }

    /// The factorisation, from one end or from both.
    fn factor(sys: System, two_ended: bool) -> BlockBanded {
        let t = sys.quads.len();
        if !two_ended || t < 8 {
            let mut chain = Chain::new(false, t, t);
            for _ in 0..t {
                chain.step(&sys, None);
            }
            return BlockBanded::Chain(chain);
        }
        // The head eliminates frames 0..s, the tail t−1 down to s+2; then
        // the head the middle two, less what the tail took from them.
        let s = t / 2 - 1;
        let (mut head, tail) = rayon::join(
            || {
                let mut head = Chain::new(false, t, s + 2);
                for _ in 0..s {
                    head.step(&sys, None);
                }
                head
            },
            || {
                let mut tail = Chain::new(true, t, t - s);
                for _ in 0..t - s - 2 {
                    tail.step(&sys, None);
                }
                tail
            },
        );
        let [at_s, at_s1] = tail.taken_from_the_met(&sys);
        head.step(&sys, Some(&at_s));
        head.step(&sys, Some(&at_s1));
        BlockBanded::TwoEnded { head, tail, s }
    }

    /// Solves H z = rhs (rhs on all variables; only the free ones are used).
    pub(super) fn solve(&self, free: &FreeSets, rhs: &[Vec<f64>]) -> Vec<DVector<f64>> {
        self.solve_columns(free, &[rhs])
            .into_iter()
            .map(|z| DVector::from_column_slice(z.as_slice()))
            .collect()
    }

    /// Solves H Z = [rhs₁ rhs₂ …] at once: per frame, the solutions' free
    /// variables as the columns of one matrix. The substitutions read every
    /// factor once for all the columns, so a few right-hand sides cost
    /// little more than one.
    pub(super) fn solve_columns(&self, free: &FreeSets, rhs: &[&[Vec<f64>]]) -> Vec<DMatrix<f64>> {
        let zeros = || DMatrix::zeros(0, 0);
        match self {
            BlockBanded::Chain(chain) => {
                let t = chain.t;
                let mut y = Vec::with_capacity(t);
                chain.forward(free, rhs, &mut y, 0..t, |_, _| {});
                let mut x = vec![zeros(); t];
                chain.backward(&y, &mut x, 0..t, [None, None]);
                x
            }
            BlockBanded::TwoEnded { head, tail, s } => {
                let (s, t) = (*s, head.t);
                let n_tail = t - s - 2;
                let (mut yh, yt) = rayon::join(
                    || {
                        let mut y = Vec::with_capacity(s + 2);
                        head.forward(free, rhs, &mut y, 0..s, |_, _| {});
                        y
                    },
                    || {
                        let mut y = Vec::with_capacity(n_tail);
                        tail.forward(free, rhs, &mut y, 0..n_tail, |_, _| {});
                        y
                    },
                );
                // The middle frames, less their couplings to the tail's
                // last two (frames s+2 and s+3).
                head.forward(free, rhs, &mut yh, s..s + 2, |p, r| {
                    let last = &yt[n_tail - 1];
                    if p == s {
                        *r -= tail.sub2t[n_tail - 1].tr_mul(last);
                    } else {
                        *r -= &tail.sub1[n_tail - 1] * last;
                        *r -= tail.sub2t[n_tail - 2].tr_mul(&yt[n_tail - 2]);
                    }
                });
                let mut xh = vec![zeros(); s + 2];
                head.backward(&yh, &mut xh, s..s + 2, [None, None]);
                let (x_s, x_s1) = (xh[s].clone(), xh[s + 1].clone());
                let mut xt = vec![zeros(); n_tail];
                rayon::join(
                    || head.backward(&yh, &mut xh, 0..s, [None, None]),
                    // The tail's position n_tail is frame s+1, then frame s.
                    || tail.backward(&yt, &mut xt, 0..n_tail, [Some(&x_s1), Some(&x_s)]),
                );
                xh.extend(xt.into_iter().rev());
                xh
            }
        }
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

/// The inverse of a symmetric positive definite block, with a tiny ridge
/// where it is singular (several channels moving one marker the same way).
#[inline(always)]
fn spd_inverse(s: DMatrix<f64>) -> DMatrix<f64> {
    let n = s.nrows();
    if n == 0 {
        return s;
    }
    let mean = (0..n).map(|i| s[(i, i)].abs()).sum::<f64>() / n as f64;
    let mut ridge = 1e-12 * mean.max(1e-300);
    let mut a = s.clone();
    for _ in 0..8 {
        if swept_inverse(a.as_mut_slice(), n) {
            return a;
        }
        a.copy_from(&s);
        for i in 0..n {
            a[(i, i)] += ridge;
        }
        ridge *= 100.0;
    }
    DMatrix::identity(n, n) / mean.max(1e-300)
}

/// Inverts the symmetric positive definite n × n matrix `a` (column-major)
/// in place by sweeping every pivot (Gauss-Jordan without pivoting, safe on
/// such a matrix: each pivot is a Schur complement's diagonal), on the
/// lower triangle only (the sweep keeps the matrix symmetric), mirrored at
/// the end: n³/2 multiply-adds, each an axpy down a contiguous column,
/// where a Cholesky factor, its inverse and their product took three
/// passes and four times the work. False where a pivot is not positive
/// (the block is singular to rounding); `a` is then spoilt.
#[inline(always)]
fn swept_inverse(a: &mut [f64], n: usize) -> bool {
    let mut pivot_col = vec![0.0; n];
    for k in 0..n {
        let d = a[k * n + k];
        if !(d > 0.0 && d.is_finite()) {
            return false;
        }
        let inv = 1.0 / d;
        // a_ik for every i: above the diagonal it is a_ki, in row k of column i.
        for (i, p) in pivot_col.iter_mut().enumerate().take(k) {
            *p = a[i * n + k];
        }
        pivot_col[k..].copy_from_slice(&a[k * n + k..(k + 1) * n]);
        for j in (0..n).filter(|&j| j != k) {
            let col = &mut a[j * n + j..(j + 1) * n];
            let f = pivot_col[j] * inv;
            for (x, &p) in col.iter_mut().zip(&pivot_col[j..]) {
                *x -= f * p;
            }
            if j < k {
                col[k - j] = f;
            }
        }
        for (x, &p) in a[k * n + k..(k + 1) * n].iter_mut().zip(&pivot_col[k..]) {
            *x = p * inv;
        }
        a[k * n + k] = -inv;
    }
    // Sweeping every pivot leaves −A⁻¹: negated, and the lower triangle mirrored.
    for j in 0..n {
        for i in j..n {
            let v = -a[j * n + i];
            a[j * n + i] = v;
            a[i * n + j] = v;
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::base::rand::lcg;

    /// A random system of `t` frames and `d` channels: SPD frame blocks,
    /// free sets that change from frame to frame, and the temporal
    /// coupling of a weighted second-difference penalty (as the Newton
    /// step's), with its dense matrix on the free variables.
    fn random_system(
        t: usize,
        d: usize,
        seed: u64,
    ) -> (Vec<Quadratic>, FreeSets, Vec<[Vec<f64>; 3]>) {
        let mut s = seed;
        let quads = (0..t)
            .map(|_| {
                let b = DMatrix::from_fn(d + 2, d, |_, _| lcg(&mut s) - 0.5);
                Quadratic {
                    a: b.transpose() * b * 0.5 + DMatrix::identity(d, d) * 0.01,
                    b: DVector::zeros(d),
                    c: 0.0,
                }
            })
            .collect();
        let free: FreeSets = (0..t)
            .map(|_| (0..d).filter(|_| lcg(&mut s) < 0.8).collect())
            .collect();
        let q: Vec<Vec<f64>> = (0..t)
            .map(|f| {
                (0..d)
                    .map(|_| {
                        if f > 0 && f + 1 < t {
                            50.0 * lcg(&mut s)
                        } else {
                            0.0
                        }
                    })
                    .collect()
            })
            .collect();
        let qd = |f: isize, c: usize| {
            if f >= 0 && (f as usize) < t {
                q[f as usize][c]
            } else {
                0.0
            }
        };
        (quads, free, second_difference_coupling(t, d, qd))
    }

    #[test]
    fn the_two_ended_factorisation_solves_what_one_chain_and_a_dense_solve_do() {
        for (t, d, seed) in [(9, 4, 1), (40, 5, 2), (131, 6, 3)] {
            let (quads, free, table) = random_system(t, d, seed);
            let m = |f: usize, k: usize, c: usize| table[f][k][c];
            let mut s = seed ^ 0xfeed;
            let rhs: Vec<Vec<f64>> = (0..t)
                .map(|_| (0..d).map(|_| lcg(&mut s) - 0.5).collect())
                .collect();
            // The dense matrix on the free variables, frame by frame.
            let index: Vec<Vec<Option<usize>>> = {
                let mut n = 0;
                (0..t)
                    .map(|f| {
                        (0..d)
                            .map(|c| {
                                free[f].contains(&c).then(|| {
                                    n += 1;
                                    n - 1
                                })
                            })
                            .collect()
                    })
                    .collect()
            };
            let n: usize = free.iter().map(|f| f.len()).sum();
            let mut h = DMatrix::zeros(n, n);
            let mut r = DVector::zeros(n);
            for f in 0..t {
                for c in 0..d {
                    let Some(i) = index[f][c] else { continue };
                    r[i] = rhs[f][c];
                    for (c2, j) in index[f].iter().enumerate() {
                        if let Some(j) = *j {
                            h[(i, j)] += 2.0 * quads[f].a[(c, c2)];
                        }
                    }
                    h[(i, i)] += m(f, 0, c);
                    for k in 1..=2 {
                        if let Some(j) = index.get(f + k).and_then(|row| row[c]) {
                            h[(i, j)] += m(f, k, c);
                            h[(j, i)] += m(f, k, c);
                        }
                    }
                }
            }
            let want = h.cholesky().expect("the system is SPD").solve(&r);
            let sys = System {
                quads: &quads,
                free: &free,
                m: &m,
            };
            for two_ended in [false, true] {
                let z = BlockBanded::factor(sys, two_ended).solve(&free, &rhs);
                let mut err: f64 = 0.0;
                for f in 0..t {
                    assert_eq!(z[f].len(), free[f].len(), "frame {f}'s free variables");
                    for (k, &c) in free[f].iter().enumerate() {
                        let i = index[f][c].unwrap();
                        err = err.max((z[f][k] - want[i]).abs());
                    }
                }
                assert!(
                    err < 1e-9 * want.amax(),
                    "t {t}, two-ended {two_ended}: off by {err:.2e} (solution up to {:.2e})",
                    want.amax()
                );
            }
        }
    }

    #[test]
    fn the_swept_inverse_is_the_inverse_and_a_singular_block_gets_its_ridge() {
        let mut s = 7;
        for n in [1, 2, 5, 31, 53] {
            let b = DMatrix::from_fn(n + 3, n, |_, _| lcg(&mut s) - 0.5);
            let a = b.transpose() * &b + DMatrix::identity(n, n) * 1e-3;
            let inv = spd_inverse(a.clone());
            let want = a.clone().try_inverse().expect("SPD");
            let err = (&inv - &want).amax() / want.amax();
            assert!(err < 1e-10, "n = {n}: relative error {err:e}");
            assert!((&inv - inv.transpose()).amax() <= 1e-12 * want.amax());
        }
        // Two channels moving the same way: singular; the ridge makes it invertible.
        let v = DMatrix::from_row_slice(1, 2, &[1.0, 1.0]);
        let singular = v.transpose() * v;
        let inv = spd_inverse(singular.clone());
        assert!(inv.iter().all(|x| x.is_finite()));
        assert!(!swept_inverse(singular.clone().as_mut_slice(), 2));
    }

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
