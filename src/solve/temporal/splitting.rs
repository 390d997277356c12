//! The fast start of the temporal solve on a linear puppet: ADMM on the
//! same objective, whose every linear solve is 53 scalar pentadiagonal ones.
//!
//! Split w = z₁ (the bounds) and D²w = z₂ (the Huber residuals). The
//! w-update's system is blockdiag(2A_f + ρ₁) + ρ₂D²ᵀD². Every frame of a
//! linear puppet shares one Hessian Ā (all markers seen) but the frames
//! with occluded markers, whose A_f = Ā − E_f (E_f ⪰ 0). Adding the proximal
//! term ‖w − wᵏ‖²_{2E} (semi-proximal ADMM, still convergent to the
//! optimum) makes the system blockdiag(2Ā + ρ₁) + ρ₂D²ᵀD² on every frame;
//! in the eigenvectors of 2Ā it falls apart into one pentadiagonal system
//! per eigenvector, factored once. An iteration costs two T×C×C products,
//! where a Newton step of the exact solve costs a block-banded
//! factorisation (~30× more).
//!
//! ADMM converges only linearly, so it is a start, not the answer: it runs
//! until the bound and Huber regions have settled, and the projected Newton
//! method of the parent module finishes from there to the exact optimum,
//! typically in one or two steps instead of ~25 (sh060). Being a start, it
//! iterates in f32 (twice the lanes, half the memory traffic): the Newton
//! finish solves exactly on the regions it finds, in f64, so the solution
//! does not depend on the start's last digits.
//!
//! ADMM is serial within a window, so a long one runs as two overlapping
//! halves on two workers ([`admm_start`]); being a start, it need only
//! agree with one run to a start's precision (4e-7 on the unit test's
//! 24 fps shot).

use std::ops::Range;

use nalgebra::{DMatrix, SymmetricEigen};

use super::banded::strided_product;
use super::TemporalProblem;
use crate::solve::refine::Quadratic;

/// ρ₁ is √(e_min·e_max) of the eigenvalues of 2Ā (the geometric middle of
/// the data term's curvatures); ρ₂ = this × √(2λρ₁), between the Huber
/// term's curvature 2λ and the data's. Validated on the sh010, sh040 and
/// sh060 problems (λ 168 and 2,628) and on sh060 smoothed over 1 s (λ
/// 216,000): a fixed ρ₂ = 0.1ρ₁, as good on sh060, left a quarter more of
/// the bounds unsettled on the 1 s one and settled sh010's 1.5× slower.
const RHO_HUBER: f64 = 0.07;
/// Over-relaxation (1.5–1.8 is the usual range).
const RELAX: f32 = 1.6;
/// Iterations between checks of the regions.
const CHECK_EVERY: usize = 10;
/// The most iterations: past this the Newton finish does the rest anyway.
const MAX_ITERATIONS: usize = 400;

/// The LDLᵀ factors of the pentadiagonal systems (e_k + ρ₁)I + ρ₂D²ᵀD², one
/// per eigenvector k, stored frame-major (frame f, system k at f·K + k) so
/// that one solve runs all K systems side by side: the substitutions are a
/// chain in f, and K independent chains vectorise where one would stall.
struct Pentadiagonals {
    k: usize,
    /// L_{f,f−1}, L_{f,f−2} and the pivots' reciprocals (factored in f64).
    l1: Vec<f32>,
    l2: Vec<f32>,
    inv_d: Vec<f32>,
}

impl Pentadiagonals {
    /// Factors shift_k·I + `band` for every shift (`band`: per frame the
    /// main, first and second diagonals of a symmetric positive semidefinite
    /// matrix; every shift positive).
    fn factor(shifts: &[f64], band: &[[f64; 3]]) -> Pentadiagonals {
        let (t, k) = (band.len(), shifts.len());
        let (mut l1, mut l2, mut d) = (vec![0.0; t * k], vec![0.0; t * k], vec![0.0; t * k]);
        for f in 0..t {
            for (j, &shift) in shifts.iter().enumerate() {
                let i = f * k + j;
                if f >= 2 {
                    l2[i] = band[f - 2][2] / d[i - 2 * k];
                }
                if f >= 1 {
                    let mut v = band[f - 1][1];
                    if f >= 2 {
                        v -= l2[i] * l1[i - k] * d[i - 2 * k];
                    }
                    l1[i] = v / d[i - k];
                }
                let mut v = shift + band[f][0];
                if f >= 1 {
                    v -= l1[i] * l1[i] * d[i - k];
                }
                if f >= 2 {
                    v -= l2[i] * l2[i] * d[i - 2 * k];
                }
                d[i] = v;
            }
        }
        let single = |v: Vec<f64>| -> Vec<f32> { v.into_iter().map(|x| x as f32).collect() };
        let inv_d = d.iter().map(|v| (1.0 / v) as f32).collect();
        Pentadiagonals {
            k,
            l1: single(l1),
            l2: single(l2),
            inv_d,
        }
    }

    /// Solves every system in place: `y` frame-major like the factors.
    #[inline(always)]
    fn solve(&self, y: &mut [f32]) {
        let k = self.k;
        let t = y.len() / k;
        for f in 1..t {
            let (done, row) = y.split_at_mut(f * k);
            let row = &mut row[..k];
            let prev = &done[(f - 1) * k..];
            let (l1, l2) = (&self.l1[f * k..(f + 1) * k], &self.l2[f * k..(f + 1) * k]);
            if f >= 2 {
                let prev2 = &done[(f - 2) * k..(f - 1) * k];
                for j in 0..k {
                    row[j] -= l1[j] * prev[j] + l2[j] * prev2[j];
                }
            } else {
                for j in 0..k {
                    row[j] -= l1[j] * prev[j];
                }
            }
        }
        for (v, inv) in y.iter_mut().zip(&self.inv_d) {
            *v *= inv;
        }
        for f in (0..t.saturating_sub(1)).rev() {
            let (row, later) = y.split_at_mut((f + 1) * k);
            let row = &mut row[f * k..];
            let l1 = &self.l1[(f + 1) * k..(f + 2) * k];
            if f + 2 < t {
                let l2 = &self.l2[(f + 2) * k..(f + 3) * k];
                for j in 0..k {
                    row[j] -= l1[j] * later[j] + l2[j] * later[k + j];
                }
            } else {
                for j in 0..k {
                    row[j] -= l1[j] * later[j];
                }
            }
        }
    }
}

/// The fixed parts of the splitting: the eigenvectors of 2Ā, one
/// pentadiagonal factor per eigenvector, and every per-residual constant,
/// column-major (channel c, frame f at c·T + f) like the iterates.
struct Splitting {
    t: usize,
    d: usize,
    rho1: f32,
    rho2: f32,
    delta: f32,
    /// The eigenvectors of 2Ā (d × d, column-major).
    v: Vec<f32>,
    factors: Pentadiagonals,
    /// 2E_f = 2(Ā − A_f) on the frames with occluded markers (d × d, column-major).
    deficit: Vec<(usize, Vec<f32>)>,
    /// 1 on the frames whose second difference is penalised, else 0: the
    /// loops run over every frame (and vectorise) instead of a frame list.
    linked: Vec<f32>,
    b2: Vec<f32>,
    lo: Vec<f32>,
    hi: Vec<f32>,
    /// The Huber prox per residual: z = shrink·v inside δ, v ∓ shift beyond.
    shrink: Vec<f32>,
    shift: Vec<f32>,
}

/// The ADMM iterates: w, the splits z₁ = w and z₂ = D²w, their scaled duals;
/// every shot-sized array column-major (channel c, frame f at c·T + f).
struct Iterates {
    w: Vec<f32>,
    z1: Vec<f32>,
    u1: Vec<f32>,
    z2: Vec<f32>,
    u2: Vec<f32>,
    rhs: Vec<f32>,
    /// The right-hand side in the eigenvectors, transposed (K × T: frame-major).
    y: Vec<f32>,
    /// One channel's D²w, and its ρ₂(z₂ − u₂) padded by a zero each side.
    dw: Vec<f32>,
    v: Vec<f32>,
    /// One frame's w and right-hand side, gathered from their columns.
    frame_w: Vec<f32>,
    frame_rhs: Vec<f32>,
}

impl Splitting {
    /// The splitting of frames `range` of `p` alone: residuals reaching
    /// outside the range are dropped, as at a shot's ends.
    fn new(
        p: &TemporalProblem,
        quads: &[Quadratic],
        (a_bar, eig): (&DMatrix<f64>, &SymmetricEigen<f64, nalgebra::Dyn>),
        range: Range<usize>,
    ) -> Option<Self> {
        let (t, d, a) = (range.len(), a_bar.nrows(), range.start);
        if t < 3 || d == 0 {
            return None;
        }
        let link: Vec<bool> = (0..t)
            .map(|f| f > 0 && f + 1 < t && p.link[a + f])
            .collect();
        let (e_min, e_max) = eig
            .eigenvalues
            .iter()
            .fold((f64::INFINITY, 0.0f64), |(lo, hi), &e| {
                (lo.min(e), hi.max(e))
            });
        if e_min.is_nan() || e_min <= 1e-12 * e_max {
            return None;
        }
        let rho1 = (e_min * e_max).sqrt();
        let rho2 = RHO_HUBER * (2.0 * p.lambda * rho1).sqrt();
        let linked: Vec<f32> = (0..t).map(|f| f32::from(u8::from(link[f]))).collect();
        // ρ₂D²ᵀD², the same in every eigenvector: main, first and second diagonals.
        let mut band = vec![[0.0; 3]; t];
        for f in (0..t).filter(|&f| link[f]) {
            band[f - 1][0] += rho2;
            band[f][0] += 4.0 * rho2;
            band[f + 1][0] += rho2;
            band[f - 1][1] -= 2.0 * rho2;
            band[f][1] -= 2.0 * rho2;
            band[f - 1][2] += rho2;
        }
        let shifts: Vec<f64> = eig.eigenvalues.iter().map(|&e| e + rho1).collect();
        let factors = Pentadiagonals::factor(&shifts, &band);
        let single = |m: &DMatrix<f64>| -> Vec<f32> { m.iter().map(|&x| x as f32).collect() };
        // Only a frame with an occluded marker can differ from Ā (a frame
        // that sees every marker has Ā itself, to the bit).
        let deficit = (0..t)
            .filter(|&f| p.x[a + f].iter().any(|m| m.is_none()))
            .filter_map(|f| {
                let e = (a_bar - &quads[a + f].a) * 2.0;
                (e.amax() > 1e-12 * a_bar.amax()).then(|| (f, single(&e)))
            })
            .collect();
        let column_major = |value: &dyn Fn(usize, usize) -> f64| -> Vec<f32> {
            (0..d)
                .flat_map(|c| (0..t).map(move |f| (c, f)))
                .map(|(c, f)| value(a + f, c) as f32)
                .collect()
        };
        let lam = |f: usize, c: usize| if link[f - a] { p.lam(f, c) } else { 0.0 };
        Some(Splitting {
            t,
            d,
            rho1: rho1 as f32,
            rho2: rho2 as f32,
            delta: p.delta as f32,
            v: single(&eig.eigenvectors),
            factors,
            deficit,
            linked,
            b2: column_major(&|f, c| 2.0 * quads[f].b[c]),
            lo: column_major(&|f, c| p.lo[f][c]),
            hi: column_major(&|f, c| p.hi[f][c]),
            shrink: column_major(&|f, c| rho2 / (2.0 * lam(f, c) + rho2)),
            shift: column_major(&|f, c| 2.0 * lam(f, c) * p.delta / rho2),
        })
    }

    /// D²w into `out`, column-major (0 where the residual does not exist).
    #[inline(always)]
    fn second_difference(&self, w: &[f32], out: &mut [f32]) {
        let t = self.t;
        for (col, dst) in w.chunks_exact(t).zip(out.chunks_exact_mut(t)) {
            dst[0] = 0.0;
            dst[t - 1] = 0.0;
            for f in 1..t - 1 {
                dst[f] = self.linked[f] * (col[f + 1] - 2.0 * col[f] + col[f - 1]);
            }
        }
    }

    fn start(&self, start: &[Vec<f64>]) -> Iterates {
        let (t, d) = (self.t, self.d);
        let w: Vec<f32> = (0..d)
            .flat_map(|c| (0..t).map(move |f| start[f][c] as f32))
            .collect();
        let mut z2 = vec![0.0; t * d];
        self.second_difference(&w, &mut z2);
        let mut s = Iterates {
            z1: w.clone(),
            u1: vec![0.0; t * d],
            u2: vec![0.0; t * d],
            z2,
            w,
            rhs: vec![0.0; t * d],
            y: vec![0.0; d * t],
            dw: vec![0.0; t],
            v: vec![0.0; t + 2],
            frame_w: vec![0.0; d],
            frame_rhs: vec![0.0; d],
        };
        // The first w-update's right-hand side (later ones come with the splits).
        for c in 0..d {
            self.column_rhs(c, &mut s);
        }
        s
    }

    /// Column c of the w-update's right-hand side from the splits and their
    /// duals: b₂ + ρ₁(z₁ − u₁) + ρ₂D²ᵀ(z₂ − u₂), D²ᵀ's stencil gathered per
    /// frame (v[f + 1] holds frame f's residual term, zero where unlinked).
    #[inline(always)]
    fn column_rhs(&self, c: usize, s: &mut Iterates) {
        let (t, o) = (self.t, c * self.t);
        let (z2, u2) = (&s.z2[o..o + t], &s.u2[o..o + t]);
        let v = &mut s.v;
        for f in 0..t {
            v[f + 1] = self.linked[f] * self.rho2 * (z2[f] - u2[f]);
        }
        let (b2, z1, u1) = (&self.b2[o..o + t], &s.z1[o..o + t], &s.u1[o..o + t]);
        let r = &mut s.rhs[o..o + t];
        for f in 0..t {
            r[f] = b2[f] + self.rho1 * (z1[f] - u1[f]) + v[f] - 2.0 * v[f + 1] + v[f + 2];
        }
    }

    /// The w-update from its right-hand side (built by [`Self::update_splits`]):
    /// the proximal term, into the eigenvectors, one pentadiagonal solve
    /// each, back.
    #[inline(always)]
    fn update_w(&self, s: &mut Iterates) {
        let (t, d) = (self.t, self.d);
        // The proximal term: 2E_f wᵏ on the frames with occluded markers,
        // the frame's values gathered from their columns (stride t) so that
        // each of E_f's columns is one contiguous axpy; the same sums in the
        // same order as adding into the columns directly.
        for (f, e) in &self.deficit {
            for c in 0..d {
                s.frame_w[c] = s.w[c * t + f];
                s.frame_rhs[c] = s.rhs[c * t + f];
            }
            for (col, &wj) in e.chunks_exact(d).zip(&s.frame_w) {
                for (r, &v) in s.frame_rhs.iter_mut().zip(col) {
                    *r += v * wj;
                }
            }
            for c in 0..d {
                s.rhs[c * t + f] = s.frame_rhs[c];
            }
        }
        // yᵀ = Vᵀ rhsᵀ (d × t), so that each frame's K values lie together:
        // Vᵀ's (i, k) is V's (k, i); rhsᵀ's (k, f) is rhs's (f, k).
        strided_product(
            &mut s.y,
            (d, t, d),
            None,
            (&self.v, d, 1),
            (&s.rhs, t, 1),
            1.0,
        );
        self.factors.solve(&mut s.y);
        // w = y Vᵀ (t × d): yᵀ's (f, k) is y's (k, f); Vᵀ's (k, c) is V's (c, k).
        strided_product(
            &mut s.w,
            (t, d, d),
            None,
            (&s.y, d, 1),
            (&self.v, d, 1),
            1.0,
        );
    }

    /// The relaxed updates of the two splits and their scaled duals, and the
    /// next w-update's right-hand side: a channel at a time, so its columns
    /// (a few KB each) stay in L1 through all three; the 13 shot-sized
    /// arrays of the iteration are past L2 on long windows.
    #[inline(always)]
    fn update_splits(&self, s: &mut Iterates) {
        let t = self.t;
        for c in 0..self.d {
            let o = c * t;
            let w = &s.w[o..o + t];
            let bounds = self.lo[o..o + t].iter().zip(&self.hi[o..o + t]);
            let splits = s.z1[o..o + t].iter_mut().zip(&mut s.u1[o..o + t]);
            for ((&w, (z1, u1)), (&lo, &hi)) in w.iter().zip(splits).zip(bounds) {
                let w1 = RELAX * w + (1.0 - RELAX) * *z1;
                // f32::clamp, written as selects: its check of the bounds
                // kept this loop from vectorising.
                let v = w1 + *u1;
                let z = if v < lo {
                    lo
                } else if v > hi {
                    hi
                } else {
                    v
                };
                *u1 += w1 - z;
                *z1 = z;
            }
            self.second_difference(w, &mut s.dw);
            // Every residual, linked or not: an unlinked one has D²w = z₂ =
            // u₂ = 0 and a prox that keeps 0 (shrink 1, shift 0), so it stays 0.
            let consts = self.shrink[o..o + t].iter().zip(&self.shift[o..o + t]);
            let splits = s.z2[o..o + t].iter_mut().zip(&mut s.u2[o..o + t]);
            for ((&dw, (z2, u2)), (&shrink, &shift)) in s.dw.iter().zip(splits).zip(consts) {
                let w2 = RELAX * dw + (1.0 - RELAX) * *z2;
                let z = huber_prox(w2 + *u2, shrink, shift, self.delta);
                *u2 += w2 - z;
                *z2 = z;
            }
            self.column_rhs(c, s);
        }
    }

    /// One ADMM iteration: the w-update, then the splits. Compiled for
    /// AVX-512 or AVX2 where the CPU has them (the same operations on wider
    /// lanes, so the same bits): built for the baseline x86-64, its frame
    /// and channel loops ran four lanes wide or scalar.
    fn iterate(&self, s: &mut Iterates) {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU has AVX-512F.
                return unsafe { self.iterate_avx512(s) };
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU has AVX2.
                return unsafe { self.iterate_avx2(s) };
            }
        }
        self.iterate_with(s);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn iterate_avx2(&self, s: &mut Iterates) {
        self.iterate_with(s);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    fn iterate_avx512(&self, s: &mut Iterates) {
        self.iterate_with(s);
    }

    #[inline(always)]
    fn iterate_with(&self, s: &mut Iterates) {
        self.update_w(s);
        self.update_splits(s);
    }

    /// The bound and Huber regions of z₁: which variables sit on a bound and
    /// which residuals are in their linear part. ADMM stops once they hold.
    fn regions(&self, z1: &[f32]) -> Vec<u8> {
        let mut dz = vec![0.0; z1.len()];
        self.second_difference(z1, &mut dz);
        (0..z1.len())
            .map(|i| {
                u8::from(z1[i] <= self.lo[i])
                    + 2 * u8::from(z1[i] >= self.hi[i])
                    + 4 * u8::from(dz[i].abs() > self.delta)
            })
            .collect()
    }
}

/// Runs ADMM on `p` (a linear puppet: `quads` its frames' quadratics, prior
/// included; `a_bar` the Hessian with every marker seen, prior included)
/// from the feasible `start`. Returns a feasible point near the optimum and
/// the iterations taken (the most of either half's), or `None` where the
/// data term is not positive definite (the Newton solve alone handles that).
///
/// A long window is run as two overlapping halves side by side
/// ([`halves`]): ADMM is serial within a window, and one window is all a
/// shot under [`BLOCK_S`](super::BLOCK_S) has. Each half keeps the frames
/// on its side of the middle, which lie further from its cut end than the
/// smoother reaches, so the start is what one run gives to the precision a
/// start needs; the Newton finish solves the whole window exactly from it.
pub(super) fn admm_start(
    p: &TemporalProblem,
    quads: &[Quadratic],
    a_bar: &DMatrix<f64>,
    start: &[Vec<f64>],
) -> Option<(Vec<Vec<f64>>, usize)> {
    let t = quads.len();
    let eig = SymmetricEigen::new(a_bar * 2.0);
    let run = |range: Range<usize>| admm_range(p, quads, (a_bar, &eig), start, range);
    let Some((first, second)) = halves(t, p.lambda) else {
        return run(0..t);
    };
    let overlap = first.end - second.start;
    let (a, b) = rayon::join(|| run(first.clone()), || run(second.clone()));
    let ((mut w, ia), (wb, ib)) = (a?, b?);
    // Each half's frames up to the middle of the overlap.
    w.truncate(second.start + overlap / 2);
    w.extend(wb.into_iter().skip(overlap / 2));
    Some((w, ia.max(ib)))
}

/// Frames each half of a split window reaches past the other's first
/// (last) frame, in units of the smoother's reach λ^⅓ (its time scale in
/// frames, λ = (τ·fps)³).
const OVERLAP_REACHES: f64 = 4.0;

/// The two overlapping halves a window of `t` frames is run as, or `None`
/// where each would be more than three quarters of the window (the
/// overlap eats the gain).
fn halves(t: usize, lambda: f64) -> Option<(Range<usize>, Range<usize>)> {
    let reach = (OVERLAP_REACHES * lambda.max(0.0).cbrt()).ceil() as usize;
    if reach == 0 || 4 * reach > t {
        return None;
    }
    let mid = t / 2;
    Some((0..mid + reach, mid - reach..t))
}

/// ADMM on frames `range` of the window alone, from `start` there.
fn admm_range(
    p: &TemporalProblem,
    quads: &[Quadratic],
    a_bar: (&DMatrix<f64>, &SymmetricEigen<f64, nalgebra::Dyn>),
    start: &[Vec<f64>],
    range: Range<usize>,
) -> Option<(Vec<Vec<f64>>, usize)> {
    let offset = range.start;
    let split = Splitting::new(p, quads, a_bar, range.clone())?;
    let mut s = split.start(&start[range]);
    let mut last = split.regions(&s.z1);
    let mut steady = 0;
    let mut it = 0;
    while it < MAX_ITERATIONS {
        it += 1;
        split.iterate(&mut s);
        if it % CHECK_EVERY == 0 {
            let now = split.regions(&s.z1);
            steady = if now == last { steady + 1 } else { 0 };
            last = now;
            // Two checks in a row with the same regions: the Newton finish
            // has the right active set (it fixes what is left if not).
            if steady >= 2 {
                break;
            }
        }
    }
    let t = split.t;
    // Back in f64, inside the exact bounds (a pinned value is not an f32).
    let out = (0..t)
        .map(|f| {
            let g = offset + f;
            (0..split.d)
                .map(|c| (s.z1[c * t + f] as f64).clamp(p.lo[g][c], p.hi[g][c]))
                .collect()
        })
        .collect();
    Some((out, it))
}

/// argmin_z λ·H_δ(z) + ρ/2 (z − v)², with H_δ(z) = z² inside δ and
/// 2δ|z| − δ² beyond, from its two constants: `shrink` = ρ/(2λ + ρ) and
/// `shift` = 2λδ/ρ.
#[inline(always)]
fn huber_prox(v: f32, shrink: f32, shift: f32, delta: f32) -> f32 {
    let inside = shrink * v;
    if inside.abs() <= delta {
        inside
    } else {
        v - shift * v.signum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pentadiagonal_factor_solves_its_system() {
        // A random-ish SPD pentadiagonal system: compare with a dense solve.
        let t = 9;
        let band: Vec<[f64; 3]> = (0..t)
            .map(|i| [6.0 + i as f64 * 0.1, -1.5 + 0.05 * i as f64, 0.4])
            .collect();
        let shift = 0.7;
        let mut dense = DMatrix::zeros(t, t);
        for i in 0..t {
            dense[(i, i)] = shift + band[i][0];
            if i + 1 < t {
                dense[(i, i + 1)] = band[i][1];
                dense[(i + 1, i)] = band[i][1];
            }
            if i + 2 < t {
                dense[(i, i + 2)] = band[i][2];
                dense[(i + 2, i)] = band[i][2];
            }
        }
        let rhs: Vec<f64> = (0..t).map(|i| (i as f64 * 0.7).sin()).collect();
        // Three systems side by side (shifts 0.7, 1.7, 2.7), frame-major.
        let shifts = [shift, shift + 1.0, shift + 2.0];
        let mut x: Vec<f32> = rhs
            .iter()
            .flat_map(|&r| [r, 2.0 * r, -r])
            .map(|v| v as f32)
            .collect();
        Pentadiagonals::factor(&shifts, &band).solve(&mut x);
        for (j, scale) in [1.0, 2.0, -1.0].into_iter().enumerate() {
            let mut m = dense.clone();
            for i in 0..t {
                m[(i, i)] += j as f64;
            }
            let b = nalgebra::DVector::from_iterator(t, rhs.iter().map(|r| scale * r));
            let want = m.cholesky().unwrap().solve(&b);
            for i in 0..t {
                // Factored in f64, solved in f32.
                let got = x[i * 3 + j] as f64;
                assert!(
                    (got - want[i]).abs() < 1e-6,
                    "system {j}, {i}: {got} vs {}",
                    want[i]
                );
            }
        }
    }

    #[test]
    fn a_long_window_runs_as_two_halves_that_meet_in_the_middle() {
        assert_eq!(halves(120, 168.0), Some((0..83, 37..120)));
        // Too short for the overlap (24 fps reach, 60 fps reach), or unsmoothed.
        assert_eq!(halves(91, 168.0), None);
        assert_eq!(halves(200, 2628.0), None);
        assert_eq!(halves(1000, 0.0), None);
        // The split start is the whole window's start to the precision a
        // start needs (the Newton finish does the rest; see the parent's
        // test of the same optimum).
        use super::super::tests::{blink_problem, blink_shot_of_width, max_abs_diff, puppet};
        let p = puppet();
        let data = crate::solve::refine::DataTerm::new(&p, &[1.0; 4]);
        let shot = blink_shot_of_width(&p, 2.5);
        let (per_frame, problem) = blink_problem(&data, &shot, 24.0);
        let quads = problem.quadratics(&per_frame);
        let a_bar = problem.all_markers_hessian_with_prior();
        let eig = SymmetricEigen::new(&a_bar * 2.0);
        let (split, _) = admm_start(&problem, &quads, &a_bar, &per_frame).unwrap();
        let (whole, _) = admm_range(&problem, &quads, (&a_bar, &eig), &per_frame, 0..120).unwrap();
        assert_eq!(split.len(), 120);
        let worst = max_abs_diff(&split, &whole);
        assert!(worst < 1e-5, "{worst:.1e} from the whole window's start");
    }

    #[test]
    fn huber_prox_is_the_minimiser() {
        let (lam, delta, rho) = (3.0f32, 0.2f32, 2.0f32);
        for v in [-2.0f32, -0.5, -0.1, 0.0, 0.05, 0.3, 1.7] {
            let z = huber_prox(v, rho / (2.0 * lam + rho), 2.0 * lam * delta / rho, delta);
            let cost = |z: f32| {
                let h = if z.abs() <= delta {
                    z * z
                } else {
                    2.0 * delta * z.abs() - delta * delta
                };
                lam * h + 0.5 * rho * (z - v) * (z - v)
            };
            for dz in [-1e-3, 1e-3] {
                assert!(cost(z) <= cost(z + dz) + 1e-6, "v {v}: z {z}");
            }
        }
    }
}
