//! Temporal coherence over the whole shot, solved to the optimum:
//!
//!   min  Σ_f [ E_f(w_f) + α‖w_f − n_f‖² + λ₁Σw_f ]  +  λ Σ_f Σ_c H_δ(w_{f+1,c} − 2w_{f,c} + w_{f−1,c})
//!   s.t. 0 ≤ w ≤ 1
//!
//! with E_f the frame's marker fit and n_f the network's output (the per-frame
//! refinement, `refine`), and H_δ the Huber penalty on second differences:
//! quadratic for the small frame-to-frame wobble of a per-frame solve, linear
//! beyond δ, so a blink or a lip closure (a large second difference over a few
//! frames) pays only linearly and keeps its peak. Second differences are
//! taken only across consecutive frames; an occluded marker just leaves its
//! frames' fit with fewer markers, so the curve runs on through the gap.
//!
//! The objective is convex and piecewise quadratic. It is minimised by a
//! projected semismooth Newton method: each iteration fixes the Huber
//! regions and the variables on their bounds, solves the remaining quadratic
//! exactly (its Hessian is block-pentadiagonal in time, factored by a block
//! banded Cholesky), and takes the best projected step on the true
//! objective; it stops when the KKT conditions hold to rounding. On a linear
//! puppet it starts where ADMM leaves off (`splitting`), which settles
//! the regions at a fraction of a Newton step's cost, so Newton finishes in
//! one step, or in two where ADMM left a variable or two unsettled: the
//! second is then solved on the first one's factors, updated for the
//! change (Sherman–Morrison–Woodbury), not factored again. Puppets with
//! in-betweens or correctives are relinearised around each solution
//! (Gauss-Newton) and stop when the true objective no longer drops.
//!
//! λ and δ are per frame; [`Smoothing`] derives them from a time scale and
//! a curvature so the same setting behaves alike at 24 and 60 fps.

use rayon::prelude::*;

use super::refine::{ChannelScales, DataTerm, Prior, Quadratic};
use crate::base::frames::{consecutive, Frame};
use crate::capture::MarkerFrame;
use nalgebra::{DMatrix, DVector};

mod banded;
mod splitting;

use banded::{BlockBanded, FreeSets};

/// The temporal term, in physical units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Smoothing {
    /// Time scale τ, seconds: λ = (τ·fps)³ per frame. A fixed smoothness
    /// prior on the curve in time, ∫ w″² dt, against independent per-frame
    /// measurements gives λ ∝ fps³: denser frames carry more evidence per
    /// second and need relatively less smoothing. 0 turns the term off.
    pub time_s: f64,
    /// Curvature, weight per second², above which the penalty turns linear
    /// (δ = this / fps²): a blink's curvature is well above it.
    pub huber_per_s2: f64,
}

impl Smoothing {
    /// λ and δ per frame at `fps`.
    pub fn per_frame(&self, fps: f64) -> (f64, f64) {
        ((self.time_s * fps).powi(3), self.huber_per_s2 / (fps * fps))
    }
}

/// The blink channels' share of the shot's time scale by default
/// (`blinks` in [`ChannelSmoothing`]): a blink closes and opens in 100–300 ms,
/// the face's fastest motion, two to five frames at 24 fps. On the shot's
/// time scale the temporal term still took 0.02 off sh010's blink peaks
/// beside the per-frame solve (0.146 → 0.164); at 2/3 of it (λ × 0.3) they
/// read 0.149, and the seven validation variants' blink-peak error fell
/// 0.152 → 0.145, the held-out six's 0.225 → 0.215, with MAE unchanged.
pub const BLINK_TIME_FACTOR: f64 = 0.67;

/// Which channels the temporal term smooths on another time scale than the
/// shot's (`--channel-smooth`): a factor on the time scale τ per channel, so
/// on λ its cube; the blinks' default [`BLINK_TIME_FACTOR`].
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ChannelSmoothing(pub ChannelScales);

impl std::str::FromStr for ChannelSmoothing {
    type Err = anyhow::Error;
    fn from_str(text: &str) -> anyhow::Result<ChannelSmoothing> {
        ChannelScales::parse(text, (10.0, "the factor on the time scale")).map(ChannelSmoothing)
    }
}

impl std::fmt::Display for ChannelSmoothing {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.0.fmt(f)
    }
}

impl ChannelSmoothing {
    /// Per channel of `names`, the factor on λ (the time scale's cube); a
    /// pattern that matches no channel is an error.
    pub fn lambda_factors(&self, names: &[String]) -> anyhow::Result<Vec<f64>> {
        let time = self
            .0
            .factors(names, BLINK_TIME_FACTOR, "--channel-smooth")?;
        Ok(time.into_iter().map(|t: f64| t.powi(3)).collect())
    }

    /// Refuses channels given their own time scale where the temporal term
    /// is off (`smooth_ms` 0), which would ignore them; `(name, off)` are
    /// this setting's name and the term's off as written (`--channel-smooth`,
    /// `--smooth-ms 0`). `blinks` and `none` are consistent with no term.
    pub fn check_applies(&self, smooth_ms: f64, (name, off): (&str, &str)) -> anyhow::Result<()> {
        if smooth_ms == 0.0 && self.0.names_channels() {
            anyhow::bail!("{name} sets the temporal term, which {off} turns off");
        }
        Ok(())
    }
}

/// How far above a channel's own frame-to-frame wobble (in robust standard
/// deviations) a per-frame second difference marks a fast event, where the
/// temporal term steps back ([`TemporalProblem::with_event_weights`]).
pub const EVENT_SIGMAS: f64 = 5.0;

/// Frames per fixed block of the temporal solve, in seconds of the shot.
pub const BLOCK_S: f64 = 8.0;
/// Context each block sees beyond its own frames, seconds: far more than
/// the smoother reaches, so a block's frames are what a whole-shot solve gives.
pub const MARGIN_S: f64 = 1.0;

/// One block of a shot's temporal solve: its own frames and the frames it
/// is solved over (its own plus the margins), as index ranges of the track.
#[derive(Debug, Clone, PartialEq)]
pub struct Block {
    /// The frames the block's solution is kept for.
    pub own: std::ops::Range<usize>,
    /// The frames it is solved over.
    pub window: std::ops::Range<usize>,
}

/// The fixed blocks of a whole track (frames ascending): cut every
/// [`BLOCK_S`] from the track's first frame, whatever frames a solve asks
/// for, so a farm chunk solves exactly the problems a whole-shot solve does
/// and its frames come out identical.
pub fn blocks(frames: &[Frame], fps: f64) -> Vec<Block> {
    let n = frames.len();
    if n == 0 {
        return Vec::new();
    }
    let len = (BLOCK_S * fps).round().max(1.0);
    let margin = (MARGIN_S * fps).round().max(0.0) as usize;
    let key = |i: usize| ((frames[i] - frames[0]) / len).floor() as i64;
    let mut out = Vec::new();
    let mut start = 0;
    for i in 1..=n {
        if i == n || key(i) != key(start) {
            out.push(Block {
                own: start..i,
                window: start.saturating_sub(margin)..(i + margin).min(n),
            });
            start = i;
        }
    }
    out
}

/// The temporal problem of a shot.
pub struct TemporalProblem<'a> {
    data: &'a DataTerm<'a>,
    x: &'a [Vec<Option<[f64; 3]>>],
    w_net: &'a [Vec<f64>],
    prior: Prior,
    /// Per frame, each channel's bounds (equal bounds pin a channel, e.g. an
    /// edited jaw).
    lo: Vec<Vec<f64>>,
    hi: Vec<Vec<f64>>,
    /// `link[f]`: frames f−1, f, f+1 are consecutive, so the second
    /// difference centred on f is penalised.
    link: Vec<bool>,
    /// λ, the same for every channel but as [`ChannelSmoothing`] sets it:
    /// scaling each channel's λ by its curvature (data and prior) would give every curve the same bandwidth,
    /// but it smooths the weakly observed channels least and validated worse
    /// (jitter 4–5× the truth's at 24 fps against 1.2–1.5×).
    lambda: f64,
    /// Per residual (frame f, channel c), the factor on λ: the channel's
    /// ([`Self::with_channel_factors`]), lowered where the per-frame solve
    /// shows a fast event ([`Self::with_event_weights`]).
    weight: Vec<Vec<f64>>,
    delta: f64,
    /// Whether a Newton step may reuse an earlier step's factors (off only
    /// in tests, to compare with factoring every step).
    reuse_factors: bool,
}

/// How the solve ended.
#[derive(Debug, Clone, Copy)]
pub struct TemporalStats {
    /// Newton iterations (over all linearisations).
    pub iterations: usize,
    /// Newton steps that factored their system; the others were solved on
    /// an earlier step's factors, updated for what changed.
    pub factorisations: usize,
    /// ADMM iterations of the fast start (linear puppets; 0 otherwise).
    pub splitting_iterations: usize,
    /// The largest KKT violation at the end, relative to the gradient's scale.
    pub kkt: f64,
    /// The objective at the end.
    pub objective: f64,
}

fn huber(r: f64, d: f64) -> f64 {
    if r.abs() <= d {
        r * r
    } else {
        2.0 * d * r.abs() - d * d
    }
}

fn huber_slope(r: f64, d: f64) -> f64 {
    if r.abs() <= d {
        2.0 * r
    } else {
        2.0 * d * r.signum()
    }
}

impl<'a> TemporalProblem<'a> {
    /// The problem of frames `frames` (time codes, ascending) with markers `x`,
    /// network outputs `w_net` and per-frame bounds `(lo, hi)`; `lambda`,
    /// `delta` per frame.
    pub fn new(
        data: &'a DataTerm<'a>,
        frames: &[Frame],
        (x, w_net): (&'a [MarkerFrame], &'a [Vec<f64>]),
        (lo, hi): (Vec<Vec<f64>>, Vec<Vec<f64>>),
        prior: Prior,
        (lambda, delta): (f64, f64),
    ) -> TemporalProblem<'a> {
        let t = frames.len();
        let step = |a: usize, b: usize| consecutive(frames[a], frames[b]);
        let link = (0..t)
            .map(|f| f > 0 && f + 1 < t && step(f - 1, f) && step(f, f + 1))
            .collect();
        TemporalProblem {
            data,
            x,
            w_net,
            prior,
            lo,
            hi,
            link,
            lambda,
            weight: vec![vec![1.0; data.channels()]; t],
            delta: delta.max(1e-12),
            reuse_factors: true,
        }
    }

    /// Lowers λ where the per-frame solve `per_frame` shows a fast event
    /// (a blink, a lip closure, a plosive): a second difference of a channel
    /// more than [`EVENT_SIGMAS`] times its own wobble over the shot (a robust
    /// scale: most frames hold no event), on that residual and its
    /// neighbours, by 1/(1 + z²). The Huber term alone still pays 2λδ per
    /// unit of curvature there, which took 0.1–0.2 off 24 fps blink peaks.
    /// The weights are fixed before the solve, so the problem stays convex
    /// and is still solved to its optimum.
    pub fn with_event_weights(mut self, per_frame: &[Vec<f64>]) -> Self {
        let columns: Vec<Vec<f64>> = (0..self.data.channels())
            .map(|c| {
                let curve: Vec<f64> = per_frame.iter().map(|w| w[c]).collect();
                // The wobble is measured where the channel moves: a residual
                // whose three frames all rest on a bound is 0 and says nothing.
                let moving: Vec<bool> = (0..curve.len())
                    .map(|f| curve[f] > self.lo[f][c] && curve[f] < self.hi[f][c])
                    .collect();
                channel_event_weights(&curve, &moving, &self.link, self.delta)
            })
            .collect();
        for (f, row) in self.weight.iter_mut().enumerate() {
            for (v, column) in row.iter_mut().zip(&columns) {
                *v *= column[f];
            }
        }
        self
    }

    /// Scales λ per channel (`factors[c]`, e.g. [`ChannelSmoothing`]'s); an
    /// empty slice leaves it as it is.
    pub fn with_channel_factors(mut self, factors: &[f64]) -> Self {
        for row in self.weight.iter_mut() {
            for (v, k) in row.iter_mut().zip(factors) {
                *v *= k;
            }
        }
        self
    }

    /// Per residual (frame, channel), the factor on λ.
    pub fn weights(&self) -> &[Vec<f64>] {
        &self.weight
    }

    fn lam(&self, f: usize, c: usize) -> f64 {
        self.lambda * self.weight[f][c]
    }

    fn second_difference(&self, w: &[Vec<f64>], f: usize, c: usize) -> f64 {
        w[f + 1][c] - 2.0 * w[f][c] + w[f - 1][c]
    }

    /// The true objective.
    pub fn objective(&self, w: &[Vec<f64>]) -> f64 {
        // Collected in order, then summed: the same shot gives the same bits.
        let frames: Vec<f64> = (0..w.len())
            .into_par_iter()
            .map(|f| {
                super::refine::frame_objective(
                    self.data,
                    &self.x[f],
                    &w[f],
                    &self.w_net[f],
                    &self.prior,
                )
            })
            .collect();
        frames.iter().sum::<f64>() + self.temporal_sum(w)
    }

    fn temporal_sum(&self, w: &[Vec<f64>]) -> f64 {
        let d = self.data.channels();
        (0..w.len())
            .filter(|&f| self.link[f])
            .map(|f| {
                (0..d)
                    .map(|c| self.lam(f, c) * huber(self.second_difference(w, f, c), self.delta))
                    .sum::<f64>()
            })
            .sum()
    }

    /// The frames' quadratics (prior included) linearised at `w`.
    fn quadratics(&self, w: &[Vec<f64>]) -> Vec<Quadratic> {
        (0..w.len())
            .into_par_iter()
            .map(|f| {
                self.data
                    .quadratic(&self.x[f], &w[f])
                    .with_prior(&self.w_net[f], &self.prior)
            })
            .collect()
    }

    /// Ā: the data term's Hessian with every marker seen, prior included
    /// (every frame's of a linear puppet, but for its occluded markers).
    fn all_markers_hessian_with_prior(&self) -> nalgebra::DMatrix<f64> {
        let mut a_bar = self.data.all_markers_hessian().clone();
        for i in 0..a_bar.nrows() {
            a_bar[(i, i)] += self.prior.alpha_of(i);
        }
        a_bar
    }

    /// The ADMM start of a linear puppet's solve from `w`, with its iterations.
    fn splitting_start(
        &self,
        quads: &[Quadratic],
        w: &[Vec<f64>],
    ) -> Option<(Vec<Vec<f64>>, usize)> {
        let a_bar = self.all_markers_hessian_with_prior();
        let started = std::time::Instant::now();
        let out = splitting::admm_start(self, quads, &a_bar, w);
        log::debug!("ADMM start: {:.3} s", started.elapsed().as_secs_f64());
        out
    }

    /// Solves from the feasible start `start` (e.g. the per-frame refinement).
    pub fn solve(&self, start: &[Vec<f64>]) -> (Vec<Vec<f64>>, TemporalStats) {
        self.solve_with(start, true)
    }

    /// [`Self::solve`], with the ADMM start on a linear puppet or without.
    fn solve_with(&self, start: &[Vec<f64>], splitting: bool) -> (Vec<Vec<f64>>, TemporalStats) {
        let mut w = start.to_vec();
        let mut iterations = 0;
        let mut splitting_iterations = 0;
        let mut factorisations = 0;
        let mut stats = TemporalStats {
            iterations: 0,
            factorisations: 0,
            splitting_iterations: 0,
            kkt: 0.0,
            objective: self.objective(&w),
        };
        for _ in 0..if self.data.is_linear() { 1 } else { 20 } {
            let quads = self.quadratics(&w);
            // A quadratic pass first (δ = ∞): it smooths the jittery start, so
            // the Huber pass begins with its regions nearly where they end.
            let scale = quads
                .iter()
                .map(|q| q.b.amax().max(q.a.amax()))
                .fold(1e-300, f64::max);
            let warm = Model {
                p: self,
                quads,
                delta: f64::INFINITY,
                scale,
                // Two steps settle most of the active set; the Huber pass finishes it.
                max_iterations: 2,
                reuse_factors: self.reuse_factors,
            };
            // On a linear puppet ADMM gets there far cheaper (see `splitting`).
            let fast =
                (splitting && self.data.is_linear()).then(|| self.splitting_start(&warm.quads, &w));
            let (smooth, it0) = match fast.flatten() {
                Some((smooth, n)) => {
                    splitting_iterations = n;
                    (smooth, 0)
                }
                None => {
                    let m = warm.minimise(&w);
                    factorisations += m.factorisations;
                    (m.w, m.iterations)
                }
            };
            let model = Model {
                delta: self.delta,
                max_iterations: 100,
                ..warm
            };
            let Minimised {
                w: next,
                iterations: it,
                factorisations: fz,
                kkt,
            } = model.minimise(&smooth);
            iterations += it0 + it;
            factorisations += fz;
            let f_next = self.objective(&next);
            if self.data.is_linear() {
                stats = TemporalStats {
                    iterations,
                    factorisations,
                    splitting_iterations,
                    kkt,
                    objective: f_next,
                };
                w = next;
                break;
            }
            // Gauss-Newton: keep the relinearised solution while the true objective drops.
            if f_next >= stats.objective - 1e-12 * (1.0 + stats.objective.abs()) {
                break;
            }
            w = next;
            stats = TemporalStats {
                iterations,
                factorisations,
                splitting_iterations,
                kkt,
                objective: f_next,
            };
        }
        stats.iterations = iterations;
        stats.factorisations = factorisations;
        (w, stats)
    }
}

/// One channel's factors on λ, per residual centred on each frame, from its
/// per-frame curve (`moving[f]`: off its bounds at f; `link[f]`: the residual
/// at f exists); see [`TemporalProblem::with_event_weights`].
fn channel_event_weights(curve: &[f64], moving: &[bool], link: &[bool], delta: f64) -> Vec<f64> {
    let t = curve.len();
    let r = |f: usize| curve[f + 1] - 2.0 * curve[f] + curve[f - 1];
    let linked = (0..t).filter(|&f| link[f]);
    let mut mags: Vec<f64> = linked
        .clone()
        .filter(|&f| moving[f - 1..=f + 1].iter().any(|&m| m))
        .map(|f| r(f).abs())
        .collect();
    if mags.is_empty() {
        return vec![1.0; t];
    }
    mags.sort_by(f64::total_cmp);
    // 1.4826·median|r| is σ for Gaussian wobble, floored at half the Huber
    // threshold for a channel that barely moves.
    let sigma = (1.4826 * mags[mags.len() / 2]).max(0.5 * delta);
    let mut z = vec![0.0; t];
    for f in linked {
        z[f] = r(f).abs() / (EVENT_SIGMAS * sigma);
    }
    (0..t)
        .map(|f| {
            let zm = z[f.saturating_sub(1)..(f + 2).min(t)]
                .iter()
                .copied()
                .fold(0.0, f64::max);
            1.0 / (1.0 + zm * zm)
        })
        .collect()
}

/// `free` as a mask over `d` channels per frame.
fn free_mask(free: &FreeSets, d: usize) -> Vec<Vec<bool>> {
    free.iter()
        .map(|fr| {
            let mut m = vec![false; d];
            for &c in fr {
                m[c] = true;
            }
            m
        })
        .collect()
}

/// The variables (frame, channel) whose rows of the Newton system differ
/// between `prev`'s (free variables `old`) and the system on `mask` with
/// quadratic residuals `quad`: those freed or fixed, and the three of every residual that
/// changed region.
fn changed_variables(
    prev: &Factored,
    old: &[Vec<bool>],
    mask: &[Vec<bool>],
    quad: &[Vec<bool>],
    link: &[bool],
) -> Vec<(usize, usize)> {
    let d = mask.first().map_or(0, Vec::len);
    let mut touched: Vec<Vec<bool>> = old
        .iter()
        .zip(mask)
        .map(|(a, b)| a.iter().zip(b).map(|(x, y)| x != y).collect())
        .collect();
    for f in (0..mask.len()).filter(|&f| link[f]) {
        for c in 0..d {
            if quad[f][c] != prev.quad[f][c] {
                for row in &mut touched[f - 1..=f + 1] {
                    row[c] = true;
                }
            }
        }
    }
    let mut out = Vec::new();
    for (f, row) in touched.iter().enumerate() {
        out.extend(
            row.iter()
                .enumerate()
                .filter(|(_, &v)| v)
                .map(|(c, _)| (f, c)),
        );
    }
    out
}

/// `v` plus row (f, c) of the temporal coupling `table` (as
/// [`banded::second_difference_coupling`] makes it) times `x`: channel c's
/// terms to frames f−2..f+2.
fn plus_coupling(v: f64, table: &[[Vec<f64>; 3]], x: &[Vec<f64>], (f, c): (usize, usize)) -> f64 {
    let t = x.len();
    let mut v = v + table[f][0][c] * x[f][c];
    if f >= 1 {
        v += table[f - 1][1][c] * x[f - 1][c];
    }
    if f + 1 < t {
        v += table[f][1][c] * x[f + 1][c];
    }
    if f >= 2 {
        v += table[f - 2][2][c] * x[f - 2][c];
    }
    if f + 2 < t {
        v += table[f][2][c] * x[f + 2][c];
    }
    v
}

/// `v` with the entries outside `mask` zeroed.
fn masked(v: &[Vec<f64>], mask: &[Vec<bool>]) -> Vec<Vec<f64>> {
    v.iter()
        .zip(mask)
        .map(|(vf, mf)| {
            vf.iter()
                .zip(mf)
                .map(|(&x, &m)| if m { x } else { 0.0 })
                .collect()
        })
        .collect()
}

/// The dot product of two per-frame vectors.
fn full_dot(a: &[Vec<f64>], b: &[Vec<f64>]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| x.iter().zip(y).map(|(p, q)| p * q).sum::<f64>())
        .sum()
}

/// y += s·x, per frame.
fn add_scaled(y: &mut [Vec<f64>], s: f64, x: &[Vec<f64>]) {
    for (yf, xf) in y.iter_mut().zip(x) {
        for (yc, xc) in yf.iter_mut().zip(xf) {
            *yc += s * xc;
        }
    }
}

/// K₀⁻¹ of each column, K₀ `prev`'s system over every variable: its factors
/// on the variables they cover, the identity on the rest.
fn solve_on_factors(prev: &Factored, cols: &[&[Vec<f64>]]) -> Vec<Vec<Vec<f64>>> {
    let z = prev.banded.solve_columns(&prev.free, cols);
    (0..cols.len())
        .map(|j| {
            let mut out = cols[j].to_vec();
            for (f, fr) in prev.free.iter().enumerate() {
                for (i, &c) in fr.iter().enumerate() {
                    out[f][c] = z[f][(i, j)];
                }
            }
            out
        })
        .collect()
}

/// The problem with every frame's data term a fixed quadratic (exact for a
/// linear puppet): what the Newton iterations minimise.
struct Model<'p, 'a> {
    p: &'p TemporalProblem<'a>,
    quads: Vec<Quadratic>,
    /// The Huber threshold of this pass (∞: the quadratic warm-up pass).
    delta: f64,
    /// The gradient's scale, for the KKT test.
    scale: f64,
    /// Newton iterations allowed.
    max_iterations: usize,
    /// See [`TemporalProblem::reuse_factors`].
    reuse_factors: bool,
}

/// What [`Model::minimise`] ends with.
struct Minimised {
    w: Vec<Vec<f64>>,
    iterations: usize,
    factorisations: usize,
    kkt: f64,
}

/// A Newton step's factors, kept for the next step, with the free
/// variables and the quadratic residuals (`quad[f][c]`) they were made for.
struct Factored {
    banded: BlockBanded,
    free: FreeSets,
    quad: Vec<Vec<bool>>,
    /// The temporal coupling it was factored with.
    table: Vec<[Vec<f64>; 3]>,
}

/// A step whose system differs from the factored one in at most this many
/// variables (those freed or fixed, and the three of each residual that
/// changed region) is solved on the old factors ([`Model::updated_point`]):
/// its substitution has 2k + 1 right-hand sides, so its cost grows with k
/// (sh060: a factorisation 22–29 ms, an updated step with k = 1 5–9 ms).
const MAX_CHANGED: usize = 8;

impl Model<'_, '_> {
    /// The frames' gradients at `w` (marker fit and prior): the part the
    /// objective and its lifted form share.
    fn frame_gradients(&self, w: &[Vec<f64>]) -> Vec<Vec<f64>> {
        self.quads
            .par_iter()
            .zip(w)
            .map(|(q, w)| q.gradient(w))
            .collect()
    }

    /// The gradient of the objective at `w` (the Huber slopes).
    fn gradient(&self, w: &[Vec<f64>]) -> Vec<Vec<f64>> {
        self.plus_temporal(self.frame_gradients(w), w, |_, _, r| {
            huber_slope(r, self.delta)
        })
    }

    /// `g` plus λ·Dᵀ(slope of each second difference at `w`).
    fn plus_temporal(
        &self,
        mut g: Vec<Vec<f64>>,
        w: &[Vec<f64>],
        slope: impl Fn(usize, usize, f64) -> f64,
    ) -> Vec<Vec<f64>> {
        let slopes = self.per_residual(w, 0.0, |f, c, r| self.p.lam(f, c) * slope(f, c, r));
        for f in (0..w.len()).filter(|&f| self.p.link[f]) {
            for (k, scale) in [(f - 1, 1.0), (f, -2.0), (f + 1, 1.0)] {
                for (gc, s) in g[k].iter_mut().zip(&slopes[f]) {
                    *gc += scale * s;
                }
            }
        }
        g
    }

    /// The largest violation of the KKT conditions, relative to the gradient scale.
    fn kkt(&self, w: &[Vec<f64>], g: &[Vec<f64>]) -> f64 {
        let scale = self.scale;
        let mut worst = 0.0f64;
        for (f, (wf, gf)) in w.iter().zip(g).enumerate() {
            for (c, (&v, &gi)) in wf.iter().zip(gf).enumerate() {
                let (lo, hi) = (self.p.lo[f][c], self.p.hi[f][c]);
                let viol = if lo >= hi {
                    0.0
                } else if v <= lo {
                    (-gi).max(0.0)
                } else if v >= hi {
                    gi.max(0.0)
                } else {
                    gi.abs()
                };
                worst = worst.max(viol);
            }
        }
        worst / scale
    }

    /// Projected Newton from the feasible `start` on the lifted problem in
    /// (w, s), with H_δ(r) = min_s (r − s)² + 2δ|s| (for δ = ∞, s = 0: the
    /// plain quadratic). Each step fixes the variables on a bound and the
    /// sign of every s, solves the quadratic over the rest exactly, and
    /// backtracks along the projected path, where an s that would change
    /// sign stops at 0. Newton on H_δ itself lets a residual in its linear
    /// region move without curvature and overshoot, so it needed short steps
    /// and ~40 % more iterations on real shots.
    ///
    /// The step after a factored one usually changes only a few free
    /// variables or Huber regions (what ADMM left unsettled): it is solved
    /// on the factored step's factors, updated for the change
    /// ([`Self::updated_point`]), to the same KKT test.
    fn minimise(&self, start: &[Vec<f64>]) -> Minimised {
        let mut w = start.to_vec();
        let mut factored: Option<Factored> = None;
        let mut factorisations = 0;
        let mut s = self.optimal_s(&w);
        let mut f0 = self.lifted_value(&w, &s);
        let mut kkt = f64::INFINITY;
        let mut it = 0;
        while it < self.max_iterations {
            it += 1;
            // One set of frame gradients serves the true objective's KKT
            // test and the lifted one's free sets (slope 2(r − s)).
            let gq = self.frame_gradients(&w);
            let huber = |_, _, r| huber_slope(r, self.delta);
            kkt = self.kkt(&w, &self.plus_temporal(gq.clone(), &w, huber));
            if kkt < 1e-10 {
                break;
            }
            let lifted = |f: usize, c: usize, r: f64| 2.0 * (r - s[f][c]);
            let free = self.free_sets(&w, &self.plus_temporal(gq, &w, lifted));
            let signs = self.lifted_signs(&w, &s);
            let (target, fresh) = self.newton_point(&w, &free, &signs, factored.as_ref());
            if let Some(fresh) = fresh {
                factorisations += 1;
                factored = self.reuse_factors.then_some(fresh);
            }
            let s_target = self.s_at(&target, &signs);
            // The point at t along the projected path, an s that would
            // change sign stopping at 0.
            let along = |w: &[Vec<f64>], s: &[Vec<f64>], t: f64| {
                let st: Vec<Vec<f64>> = (0..w.len())
                    .map(|f| {
                        (0..s[f].len())
                            .map(|c| {
                                let sg = f64::from(signs[f][c]);
                                sg * (sg * (s[f][c] + t * (s_target[f][c] - s[f][c]))).max(0.0)
                            })
                            .collect()
                    })
                    .collect();
                (self.project(w, &target, t), st)
            };
            let (w_was, s_was) = (w.clone(), s.clone());
            let mut t = 1.0;
            let mut moved = false;
            while t > 1e-10 {
                let (wt, st) = along(&w_was, &s_was, t);
                let fv = self.lifted_value(&wt, &st);
                if fv < f0 {
                    moved = f0 - fv > 1e-15 * (1.0 + f0.abs());
                    (w, s, f0) = (wt, st, fv);
                    break;
                }
                t *= 0.5;
            }
            if log::log_enabled!(log::Level::Trace) {
                let nfree: usize = free.iter().map(|f| f.len()).sum();
                let nlin: usize = signs.iter().flatten().filter(|&&g| g != 0).count();
                log::trace!(
                    "it {it} f {f0:.6e} t {t:.3e} kkt {kkt:.2e} free {nfree} linear {nlin}"
                );
            }
            if !moved {
                kkt = self.kkt(&w, &self.gradient(&w));
                if kkt >= 1e-10 {
                    // What decrease is left is below the objective's
                    // rounding, so the line search cannot see it: the full
                    // step is taken where it meets the KKT conditions better.
                    let (w1, _) = along(&w_was, &s_was, 1.0);
                    let kkt1 = self.kkt(&w1, &self.gradient(&w1));
                    if kkt1 < kkt {
                        (w, kkt) = (w1, kkt1);
                    }
                }
                break;
            }
        }
        Minimised {
            w,
            iterations: it,
            factorisations,
            kkt,
        }
    }

    /// Free variables: all but the pinned ones and those on a bound that
    /// the gradient `g` pushes out.
    fn free_sets(&self, w: &[Vec<f64>], g: &[Vec<f64>]) -> FreeSets {
        let (lo, hi) = (&self.p.lo, &self.p.hi);
        w.iter()
            .zip(g)
            .enumerate()
            .map(|(f, (wf, gf))| {
                (0..wf.len())
                    .filter(|&c| {
                        let (l, h) = (lo[f][c], hi[f][c]);
                        l < h && !((wf[c] <= l && gf[c] > 0.0) || (wf[c] >= h && gf[c] < 0.0))
                    })
                    .collect()
            })
            .collect()
    }

    /// `value(f, c, r)` of every residual r centred on frame f, channel c
    /// (`unlinked` where frames f−1, f, f+1 are not consecutive).
    fn per_residual<T: Copy>(
        &self,
        w: &[Vec<f64>],
        unlinked: T,
        value: impl Fn(usize, usize, f64) -> T,
    ) -> Vec<Vec<T>> {
        let d = self.p.data.channels();
        (0..w.len())
            .map(|f| {
                (0..d)
                    .map(|c| {
                        if self.p.link[f] {
                            value(f, c, self.p.second_difference(w, f, c))
                        } else {
                            unlinked
                        }
                    })
                    .collect()
            })
            .collect()
    }

    /// The s minimising the lifted objective at w: soft(r, δ).
    fn optimal_s(&self, w: &[Vec<f64>]) -> Vec<Vec<f64>> {
        self.per_residual(w, 0.0, |_, _, r| {
            r.signum() * (r.abs() - self.delta).max(0.0)
        })
    }

    /// The sign each s keeps this step: its own, or at 0 the sign of r where
    /// |r| > δ pushes it out (then the residual is in its linear region);
    /// 0: s stays 0 (the quadratic region).
    fn lifted_signs(&self, w: &[Vec<f64>], s: &[Vec<f64>]) -> Vec<Vec<i8>> {
        let sign = |v: f64| if v > 0.0 { 1 } else { -1 };
        self.per_residual(w, 0, |f, c, r| {
            if s[f][c] != 0.0 {
                sign(s[f][c])
            } else if r.abs() > self.delta {
                sign(r)
            } else {
                0
            }
        })
    }

    /// The optimal s at `w` for the signs held: r − δ·sign (0 where the sign is 0).
    fn s_at(&self, w: &[Vec<f64>], signs: &[Vec<i8>]) -> Vec<Vec<f64>> {
        self.per_residual(w, 0.0, |f, c, r| match signs[f][c] {
            0 => 0.0,
            g => r - self.delta * f64::from(g),
        })
    }

    /// The lifted objective at (w, s): the frames' quadratics plus
    /// λ Σ (r − s)² + 2δ|s|; equal to the true one where s is optimal.
    fn lifted_value(&self, w: &[Vec<f64>], s: &[Vec<f64>]) -> f64 {
        let frames: Vec<f64> = self
            .quads
            .par_iter()
            .zip(w)
            .map(|(q, w)| q.value(w))
            .collect();
        let temporal = self.per_residual(w, 0.0, |f, c, r| {
            let sv = s[f][c];
            // 2δ|s| only where s ≠ 0: δ is ∞ in the quadratic warm-up pass.
            let lin = if sv == 0.0 {
                0.0
            } else {
                2.0 * self.delta * sv.abs()
            };
            self.p.lam(f, c) * ((r - sv).powi(2) + lin)
        });
        frames.iter().sum::<f64>()
            + temporal
                .iter()
                .map(|row| row.iter().sum::<f64>())
                .sum::<f64>()
    }

    /// w + t(target − w), projected on the bounds.
    fn project(&self, w: &[Vec<f64>], target: &[Vec<f64>], t: f64) -> Vec<Vec<f64>> {
        let (lo, hi) = (&self.p.lo, &self.p.hi);
        w.iter()
            .zip(target)
            .enumerate()
            .map(|(f, (a, b))| {
                (0..a.len())
                    .map(|c| (a[c] + t * (b[c] - a[c])).clamp(lo[f][c], hi[f][c]))
                    .collect()
            })
            .collect()
    }

    /// The minimiser of the quadratic model at `w` over the free variables,
    /// the others held where they are. `signs[f][c]` ≠ 0: the residual is in
    /// its linear region with that slope sign (no curvature); 0: quadratic.
    /// Solved on `previous`'s factors where the system has changed little
    /// since, else factored (the factors returned).
    fn newton_point(
        &self,
        w: &[Vec<f64>],
        free: &FreeSets,
        signs: &[Vec<i8>],
        previous: Option<&Factored>,
    ) -> (Vec<Vec<f64>>, Option<Factored>) {
        let t = w.len();
        let d = self.p.data.channels();
        let quad: Vec<Vec<bool>> = (0..t)
            .map(|f| (0..d).map(|c| self.p.link[f] && signs[f][c] == 0).collect())
            .collect();
        let qd = |f: isize, c: usize| -> f64 {
            if f >= 0 && (f as usize) < t && quad[f as usize][c] {
                2.0 * self.p.lam(f as usize, c)
            } else {
                0.0
            }
        };
        // Temporal Hessian of channel c between frames f and f+k (k = 0, 1, 2), tabled.
        let table = banded::second_difference_coupling(t, d, qd);
        let m = |f: usize, k: usize, c: usize| -> f64 { table[f][k][c] };
        // Right-hand side: the model's linear term, less the coupling to fixed variables.
        let mut rhs: Vec<Vec<f64>> = self
            .quads
            .iter()
            .map(|q| (&q.b * 2.0).iter().copied().collect())
            .collect();
        for f in 0..t {
            for c in 0..d {
                if self.p.link[f] && !quad[f][c] {
                    let s = self.p.lam(f, c) * 2.0 * self.delta * f64::from(signs[f][c]);
                    rhs[f - 1][c] -= s;
                    rhs[f][c] += 2.0 * s;
                    rhs[f + 1][c] -= s;
                }
            }
        }
        let mut fixed: Vec<Vec<f64>> = w.to_vec();
        for (f, fr) in free.iter().enumerate() {
            for &c in fr {
                fixed[f][c] = 0.0;
            }
        }
        for f in 0..t {
            let hw: Vec<f64> = self.quads[f]
                .a_times(&fixed[f])
                .iter()
                .map(|v| 2.0 * v)
                .collect();
            for c in 0..d {
                rhs[f][c] -= plus_coupling(hw[c], &table, &fixed, (f, c));
            }
        }
        let mut out = w.to_vec();
        if let Some(prev) = previous {
            let (old, mask) = (free_mask(&prev.free, d), free_mask(free, d));
            let changed = changed_variables(prev, &old, &mask, &quad, &self.p.link);
            if changed.len() <= MAX_CHANGED {
                if let Some(x) = self.updated_point(prev, (&old, &mask), &table, &rhs, &changed) {
                    for (f, fr) in free.iter().enumerate() {
                        for &c in fr {
                            out[f][c] = x[f][c];
                        }
                    }
                    return (out, None);
                }
                log::debug!("the updated Newton step missed its residual test: factored instead");
            }
        }
        let banded = BlockBanded::assemble(&self.quads, free, &m);
        let z = banded.solve(free, &rhs);
        for (f, fr) in free.iter().enumerate() {
            for (k, &c) in fr.iter().enumerate() {
                out[f][c] = z[f][k];
            }
        }
        let fresh = Factored {
            banded,
            free: free.clone(),
            quad,
            table,
        };
        (out, Some(fresh))
    }

    /// The Newton system on every variable (`mask[f][c]`: free) times `x`:
    /// H on the free variables (frame blocks 2A_f and the temporal
    /// coupling `table`), the identity on the rest.
    fn system_times(
        &self,
        mask: &[Vec<bool>],
        table: &[[Vec<f64>; 3]],
        x: &[Vec<f64>],
    ) -> Vec<Vec<f64>> {
        let t = x.len();
        let xm = masked(x, mask);
        (0..t)
            .into_par_iter()
            .map(|f| {
                let mut y = self.quads[f].a_times(&xm[f]);
                for (c, yc) in y.iter_mut().enumerate() {
                    if !mask[f][c] {
                        *yc = x[f][c];
                        continue;
                    }
                    *yc = plus_coupling(2.0 * *yc, table, &xm, (f, c));
                }
                y
            })
            .collect()
    }

    /// Column (f, c) of the system of [`Self::system_times`], as a full
    /// vector: its nonzeros lie in frames f−2..f+2.
    fn system_column(
        &self,
        mask: &[Vec<bool>],
        table: &[[Vec<f64>; 3]],
        (f, c): (usize, usize),
    ) -> Vec<Vec<f64>> {
        let (t, d) = (mask.len(), self.p.data.channels());
        let mut col = vec![vec![0.0; d]; t];
        if !mask[f][c] {
            col[f][c] = 1.0;
            return col;
        }
        let a = self.quads[f].a.as_slice();
        for (r, v) in col[f].iter_mut().enumerate() {
            if mask[f][r] {
                *v = 2.0 * a[c * d + r];
            }
        }
        col[f][c] += table[f][0][c];
        let mut add = |g: usize, v: f64| {
            if mask[g][c] {
                col[g][c] += v;
            }
        };
        if f >= 1 {
            add(f - 1, table[f - 1][1][c]);
        }
        if f + 1 < t {
            add(f + 1, table[f][1][c]);
        }
        if f >= 2 {
            add(f - 2, table[f - 2][2][c]);
        }
        if f + 2 < t {
            add(f + 2, table[f][2][c]);
        }
        col
    }

    /// The Newton point on `prev`'s factors, where the system over every
    /// variable ([`Self::system_times`]; `b` its right-hand side on the free
    /// ones) differs from the factored one only in the rows and columns of
    /// the variables `changed` (`old`: the free variables `prev` was
    /// factored on, `mask` this system's). With K₀ the factored system (the identity on
    /// the variables it leaves out), D = K − K₀ and J the changed variables,
    /// D = E_J Gᵀ + G E_Jᵀ with G = D E_J − ½E_J D_JJ, so K = K₀ + U Vᵀ for
    /// U = [E_J G], V = [G E_J] (Sherman–Morrison–Woodbury):
    ///
    ///   K⁻¹b = y − Z (I + VᵀZ)⁻¹ Vᵀy,  y = K₀⁻¹b,  Z = K₀⁻¹U,
    ///
    /// one substitution with 2|J| + 1 right-hand sides and a 2|J|-square
    /// solve in place of a factorisation. Checked like a direct solve: every
    /// free variable's residual (the model's gradient there) within 1e-13 of
    /// the gradient's scale, far inside the KKT test, after at most one step
    /// of iterative refinement; `None` where it is not (the step is then
    /// factored).
    fn updated_point(
        &self,
        prev: &Factored,
        (old, mask): (&[Vec<bool>], &[Vec<bool>]),
        table: &[[Vec<f64>; 3]],
        b: &[Vec<f64>],
        changed: &[(usize, usize)],
    ) -> Option<Vec<Vec<f64>>> {
        let (t, d, k) = (b.len(), self.p.data.channels(), changed.len());
        let g = self.difference_columns(prev, (old, mask), table, changed);
        let units: Vec<Vec<Vec<f64>>> = changed
            .iter()
            .map(|&(f, c)| {
                let mut e = vec![vec![0.0; d]; t];
                e[f][c] = 1.0;
                e
            })
            .collect();
        // Non-free rows are the identity: their right-hand side is 0.
        let b = masked(b, mask);
        let mut cols: Vec<&[Vec<f64>]> = vec![&b];
        cols.extend(units.iter().map(Vec::as_slice));
        cols.extend(g.iter().map(Vec::as_slice));
        let mut solved = solve_on_factors(prev, &cols);
        let z = solved.split_off(1);
        // Vᵀv = [Gᵀv; v_J].
        let v_t = |v: &[Vec<f64>]| -> Vec<f64> {
            g.iter()
                .map(|gi| full_dot(gi, v))
                .chain(changed.iter().map(|&(f, c)| v[f][c]))
                .collect()
        };
        let mut capacitance = DMatrix::<f64>::identity(2 * k, 2 * k);
        for (j, zj) in z.iter().enumerate() {
            for (i, v) in v_t(zj).into_iter().enumerate() {
                capacitance[(i, j)] += v;
            }
        }
        let lu = capacitance.lu();
        let woodbury = |mut y: Vec<Vec<f64>>| -> Option<Vec<Vec<f64>>> {
            if k == 0 {
                // The system is the factored one.
                return Some(y);
            }
            let s = lu.solve(&DVector::from_vec(v_t(&y)))?;
            for (sj, zj) in s.iter().zip(&z) {
                add_scaled(&mut y, -sj, zj);
            }
            Some(y)
        };
        let mut x = woodbury(solved.pop()?)?;
        let (r, fine) = self.free_residual(mask, table, &b, &x);
        if fine {
            return Some(x);
        }
        // One step of iterative refinement.
        let dx = woodbury(solve_on_factors(prev, &[&r]).pop()?)?;
        add_scaled(&mut x, 1.0, &dx);
        self.free_residual(mask, table, &b, &x).1.then_some(x)
    }

    /// G of [`Self::updated_point`]: the columns at `changed` of the
    /// system on `mask` less `prev`'s (on `old`), less half of their block on the
    /// changed rows.
    fn difference_columns(
        &self,
        prev: &Factored,
        (old, mask): (&[Vec<bool>], &[Vec<bool>]),
        table: &[[Vec<f64>; 3]],
        changed: &[(usize, usize)],
    ) -> Vec<Vec<Vec<f64>>> {
        let mut g: Vec<Vec<Vec<f64>>> = changed
            .iter()
            .map(|&v| {
                let mut col = self.system_column(mask, table, v);
                add_scaled(&mut col, -1.0, &self.system_column(old, &prev.table, v));
                col
            })
            .collect();
        let d_jj: Vec<Vec<f64>> = g
            .iter()
            .map(|col| changed.iter().map(|&(f, c)| col[f][c]).collect())
            .collect();
        for (j, col) in g.iter_mut().enumerate() {
            for (i, &(f, c)) in changed.iter().enumerate() {
                col[f][c] -= 0.5 * d_jj[j][i];
            }
        }
        g
    }

    /// b − Kx on the free variables of `mask` (0 elsewhere), and whether
    /// every entry is within 1e-13 of the gradient's scale.
    fn free_residual(
        &self,
        mask: &[Vec<bool>],
        table: &[[Vec<f64>; 3]],
        b: &[Vec<f64>],
        x: &[Vec<f64>],
    ) -> (Vec<Vec<f64>>, bool) {
        let tolerance = 1e-13 * self.scale;
        let kx = self.system_times(mask, table, x);
        let mut fine = true;
        let r = (0..b.len())
            .map(|f| {
                (0..b[f].len())
                    .map(|c| {
                        let v = if mask[f][c] { b[f][c] - kx[f][c] } else { 0.0 };
                        fine &= v.abs() <= tolerance;
                        v
                    })
                    .collect()
            })
            .collect();
        (r, fine)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::base::units::{StageUnits, UpAxis};
    use crate::rig::{Channel, Puppet, PuppetPaths, Shape};

    #[test]
    fn huber_is_quadratic_then_linear_and_continuous() {
        assert!((huber(0.5, 1.0) - 0.25).abs() < 1e-15);
        assert!((huber(1.0, 1.0) - 1.0).abs() < 1e-15);
        assert!((huber(3.0, 1.0) - 5.0).abs() < 1e-15);
        assert!((huber_slope(-3.0, 1.0) + 2.0).abs() < 1e-15);
    }

    #[test]
    fn the_same_smoothing_is_the_same_prior_in_time_at_any_rate() {
        let s = Smoothing {
            time_s: 0.2,
            huber_per_s2: 200.0,
        };
        let (l24, d24) = s.per_frame(24.0);
        let (l60, d60) = s.per_frame(60.0);
        assert!((l60 / l24 - (60.0f64 / 24.0).powi(3)).abs() < 1e-9);
        assert!((d24 / d60 - (60.0f64 / 24.0).powi(2)).abs() < 1e-9);
    }

    /// A three-channel linear puppet on four markers, 1 unit = 1 mm.
    pub(super) fn puppet() -> Puppet {
        let shape = |o: Vec<[f64; 3]>| Shape {
            point_indices: None,
            offsets: o,
            inbetweens: Vec::new(),
        };
        let z = [0.0; 3];
        Puppet {
            paths: PuppetPaths {
                file: "test".into(),
                skel_root: "/R".into(),
                skeleton: None,
                animation: None,
                meshes: Vec::new(),
            },
            units: StageUnits {
                meters_per_unit: 0.001,
                up_axis: UpAxis::Y,
            },
            rest: vec![
                [0.0, 0.0, 0.0],
                [10.0, 0.0, 0.0],
                [0.0, 10.0, 0.0],
                [10.0, 10.0, 0.0],
            ],
            triangles: Vec::new(),
            channels: vec![
                Channel {
                    name: "blink".into(),
                    parts: vec![shape(vec![[0.0, -3.0, 0.0], [0.0, -2.0, 0.0], z, z])],
                },
                Channel {
                    name: "smile".into(),
                    parts: vec![shape(vec![z, z, [2.0, 1.0, 0.0], [-2.0, 1.0, 0.0]])],
                },
                Channel {
                    name: "jaw".into(),
                    parts: vec![shape(vec![z, z, [0.0, -4.0, 1.0], [0.0, -4.0, 1.0]])],
                },
            ],
            correctives: Vec::new(),
            content_hash: String::new(),
        }
    }

    /// Uniform in [-0.5, 0.5).
    fn lcg(s: &mut u64) -> f64 {
        crate::base::rand::lcg(s) - 0.5
    }

    pub(super) type Track = Vec<Vec<Option<[f64; 3]>>>;

    /// The largest |a − b| over two tracks of weights.
    pub(super) fn max_abs_diff(a: &[Vec<f64>], b: &[Vec<f64>]) -> f64 {
        a.iter()
            .zip(b)
            .flat_map(|(a, b)| a.iter().zip(b).map(|(a, b)| (a - b).abs()))
            .fold(0.0, f64::max)
    }

    /// 120 frames at 60 fps of the test puppet: a slow smile, a held jaw and
    /// a blink at frame 60 (0 -> 1 -> 0 in 12 frames, 0.2 s, as real blinks
    /// take); markers with 0.3 mm jitter, marker 3 occluded on frames 30-45;
    /// the networks' reading, the truth with 0.05 of frame-to-frame noise.
    fn blink_shot(p: &Puppet) -> (Vec<f64>, Track, Vec<Vec<f64>>) {
        blink_shot_of_width(p, 6.0)
    }

    /// The same, with a blink of half-width `width` frames.
    pub(super) fn blink_shot_of_width(p: &Puppet, width: f64) -> (Vec<f64>, Track, Vec<Vec<f64>>) {
        let t = 120;
        let frames: Vec<f64> = (0..t).map(|f| 1001.0 + f as f64).collect();
        let truth: Vec<Vec<f64>> = (0..t)
            .map(|f| {
                let blink = (1.0 - ((f as f64 - 60.0) / width).powi(2)).max(0.0);
                vec![blink, 0.4 + 0.3 * (f as f64 / 20.0).sin(), 0.3]
            })
            .collect();
        let mut seed = 9;
        let x: Track = truth
            .iter()
            .enumerate()
            .map(|(f, w)| {
                let g = p.evaluate(w);
                (0..4)
                    .map(|m| {
                        (m != 3 || !(30..46).contains(&f))
                            .then(|| g[m].map(|c| c + 0.6 * lcg(&mut seed)))
                    })
                    .collect()
            })
            .collect();
        let w_net: Vec<Vec<f64>> = truth
            .iter()
            .map(|w| {
                w.iter()
                    .map(|v| (v + 0.1 * lcg(&mut seed)).clamp(0.0, 1.0))
                    .collect()
            })
            .collect();
        (frames, x, w_net)
    }

    fn blink_prior() -> Prior {
        Prior::uniform(50.0, 0.0)
    }
    const BLINK_SMOOTHING: Smoothing = Smoothing {
        time_s: 0.23,
        huber_per_s2: 40.0,
    };

    /// A blink shot's per-frame refinement and its temporal problem, smoothed for `fps`.
    pub(super) fn blink_problem<'a>(
        data: &'a DataTerm<'a>,
        (frames, x, w_net): &'a (Vec<f64>, Track, Vec<Vec<f64>>),
        fps: f64,
    ) -> (Vec<Vec<f64>>, TemporalProblem<'a>) {
        let t = frames.len();
        let bounds = (vec![vec![0.0; 3]; t], vec![vec![1.0; 3]; t]);
        let per_frame = super::super::refine::refine_track(
            data,
            x,
            w_net,
            &blink_prior(),
            (&bounds.0, &bounds.1),
        );
        let problem = TemporalProblem::new(
            data,
            frames,
            (x, w_net),
            bounds,
            blink_prior(),
            BLINK_SMOOTHING.per_frame(fps),
        );
        (per_frame, problem)
    }

    #[test]
    fn the_temporal_solve_is_optimal_smooths_jitter_and_keeps_a_blink() {
        let p = puppet();
        let data = DataTerm::new(&p, &[1.0; 4]);
        let shot = blink_shot(&p);
        let t = shot.0.len();
        let (per_frame, problem) = blink_problem(&data, &shot, 60.0);
        let (w, stats) = problem.solve(&per_frame);
        assert!(stats.kkt < 1e-9, "KKT {}", stats.kkt);
        assert!(stats.objective <= problem.objective(&per_frame));
        let jitter = |w: &[Vec<f64>], c: usize| -> f64 {
            (1..t - 1)
                .map(|f| (w[f + 1][c] - 2.0 * w[f][c] + w[f - 1][c]).abs())
                .sum::<f64>()
                / (t - 2) as f64
        };
        assert!(
            jitter(&w, 1) < 0.5 * jitter(&per_frame, 1),
            "{} vs {}",
            jitter(&w, 1),
            jitter(&per_frame, 1)
        );
        assert!(
            w[60][0] > 0.85,
            "the blink peak is kept: {} (per frame {})",
            w[60][0],
            per_frame[60][0],
        );
        assert!(
            w[52][0] < 0.1 && w[68][0] < 0.1,
            "and stays a blink: {} {}",
            w[52][0],
            w[68][0]
        );
        // Through the occlusion the smile runs on without a kink.
        let kink = (29..47)
            .map(|f| (w[f + 1][1] - 2.0 * w[f][1] + w[f - 1][1]).abs())
            .fold(0.0, f64::max);
        assert!(kink < 0.02, "kink {kink}");
    }

    #[test]
    fn the_admm_start_ends_at_the_same_optimum_in_fewer_newton_steps() {
        let p = puppet();
        let data = DataTerm::new(&p, &[1.0; 4]);
        // 24 fps: a blink of five frames, and the occlusion of frames 30-45.
        let shot = blink_shot_of_width(&p, 2.5);
        let (per_frame, problem) = blink_problem(&data, &shot, 24.0);
        let problem = problem.with_event_weights(&per_frame);
        let (fast, fast_stats) = problem.solve_with(&per_frame, true);
        let (plain, plain_stats) = problem.solve_with(&per_frame, false);
        assert!(fast_stats.splitting_iterations > 0 && plain_stats.splitting_iterations == 0);
        assert!(fast_stats.kkt < 1e-12, "KKT {}", fast_stats.kkt);
        let diff = max_abs_diff(&fast, &plain);
        assert!(diff < 1e-9, "the same optimum: {diff:.1e} apart");
        assert!(
            fast_stats.iterations < plain_stats.iterations,
            "{} Newton steps after ADMM against {} alone",
            fast_stats.iterations,
            plain_stats.iterations
        );
    }

    #[test]
    fn newton_steps_on_updated_factors_end_where_factored_ones_do() {
        let p = puppet();
        let data = DataTerm::new(&p, &[1.0; 4]);
        let shot = blink_shot_of_width(&p, 2.5);
        let (per_frame, problem) = blink_problem(&data, &shot, 24.0);
        let mut problem = problem.with_event_weights(&per_frame);
        // Without the ADMM start Newton takes several steps, the later ones
        // changing only a few variables: those are solved on updated factors.
        let (updated, stats) = problem.solve_with(&per_frame, false);
        problem.reuse_factors = false;
        let (factored, plain) = problem.solve_with(&per_frame, false);
        assert_eq!(plain.factorisations, plain.iterations - 1, "{plain:?}");
        assert!(
            stats.factorisations < plain.factorisations,
            "updated steps: {stats:?} against {plain:?}"
        );
        assert!(stats.kkt < 1e-12, "KKT {}", stats.kkt);
        let diff = max_abs_diff(&updated, &factored);
        assert!(diff < 1e-9, "the same optimum: {diff:.1e} apart");
    }

    #[test]
    fn event_weights_step_back_at_a_blink_only_and_keep_more_of_its_peak() {
        let p = puppet();
        let data = DataTerm::new(&p, &[1.0; 4]);
        // A 24 fps blink: closed and open again in five frames.
        let shot = blink_shot_of_width(&p, 2.5);
        let t = shot.0.len();
        let (per_frame, plain) = blink_problem(&data, &shot, 24.0);
        let (w_plain, _) = plain.solve(&per_frame);
        let events = plain.with_event_weights(&per_frame);
        let weight = events.weights();
        let event = |f: usize| (56..=64).contains(&f);
        assert!(
            (0..t).all(|f| (weight[f][0] < 0.3) == event(f) && weight[f][1] > 0.5),
            "a step back at the blink's frames only: {weight:?}"
        );
        assert!(weight
            .iter()
            .all(|r| r.iter().all(|&v| v > 0.0 && v <= 1.0)));
        let (w, stats) = events.solve(&per_frame);
        assert!(stats.kkt < 1e-9, "KKT {}", stats.kkt);
        assert!(
            w[60][0] > w_plain[60][0] + 0.01,
            "peak {} against {} without the event weights (per frame {})",
            w[60][0],
            w_plain[60][0],
            per_frame[60][0]
        );
    }

    #[test]
    fn a_shorter_time_scale_on_the_blink_channel_keeps_more_of_its_peak_only_there() {
        let p = puppet();
        let data = DataTerm::new(&p, &[1.0; 4]);
        let shot = blink_shot_of_width(&p, 2.5);
        // Without the event weights, which already give this blink its peak.
        let (per_frame, plain) = blink_problem(&data, &shot, 24.0);
        let before = plain.weights().to_vec();
        let (w_plain, _) = plain.solve(&per_frame);
        // Channel 0 is the blink: λ × 0.67³ there, the others as they were.
        let names: Vec<String> = ["eyeBlink_L", "jawOpen", "mouthSmile"]
            .map(String::from)
            .into();
        let factors = ChannelSmoothing::default().lambda_factors(&names).unwrap();
        let blinks = plain.with_channel_factors(&factors);
        for (f, row) in blinks.weights().iter().enumerate() {
            assert!((row[0] - before[f][0] * BLINK_TIME_FACTOR.powi(3)).abs() < 1e-12);
            assert_eq!(&row[1..], &before[f][1..]);
        }
        let (w, stats) = blinks.solve(&per_frame);
        assert!(stats.kkt < 1e-9, "KKT {}", stats.kkt);
        assert!(
            w[60][0] > w_plain[60][0] + 0.005,
            "peak {} against {} on the shot's time scale",
            w[60][0],
            w_plain[60][0]
        );
    }

    #[test]
    fn channel_smoothing_reads_as_typed_and_refuses_what_it_cannot_apply() {
        let names: Vec<String> = ["eyeBlinkLeft", "eyeBlink_R", "jawOpen"]
            .map(String::from)
            .into();
        let cube = |t: f64| t.powi(3);
        let b = BLINK_TIME_FACTOR;
        for (text, want) in [
            ("blinks", vec![cube(b), cube(b), 1.0]),
            ("none", vec![1.0; 3]),
            ("jaw*=2", vec![1.0, 1.0, 8.0]),
            ("eyeBlink_R, jawOpen=0.5", vec![1.0, 0.125, 0.125]),
            ("blinks;jaw*=2", vec![cube(b), cube(b), 8.0]),
        ] {
            let c: ChannelSmoothing = text.parse().unwrap();
            assert_eq!(c.lambda_factors(&names).unwrap(), want, "{text}");
            // It is recorded as it reads back.
            assert_eq!(c.to_string().parse::<ChannelSmoothing>().unwrap(), c);
        }
        // The default finds no blink on a puppet without one, and is no error.
        let plain: Vec<String> = vec!["jawOpen".into()];
        assert_eq!(
            ChannelSmoothing::default().lambda_factors(&plain).unwrap(),
            [1.0]
        );
        let typo: ChannelSmoothing = "eyeBlnk*=0.5".parse().unwrap();
        let e = format!("{:#}", typo.lambda_factors(&names).unwrap_err());
        assert!(
            e.contains("--channel-smooth") && e.contains("\"eyeBlnk*\" matches none"),
            "{e}"
        );
        for (bad, why) in [
            ("eyeBlink*", "CHANNELS=FACTOR"),
            ("eyeBlink*=20", "at most 10"),
            ("blinks;jaw*=20", "at most 10"),
            ("x=0", "positive"),
        ] {
            let e = format!("{:#}", bad.parse::<ChannelSmoothing>().unwrap_err());
            assert!(e.contains(why), "{bad}: {e}");
        }
        // Channels of its own need the temporal term; the defaults do not.
        let off = ("--channel-smooth", "--smooth-ms 0");
        for (text, applies) in [("blinks", true), ("none", true), ("blinks;jaw*=2", false)] {
            let c: ChannelSmoothing = text.parse().unwrap();
            assert_eq!(c.check_applies(0.0, off).is_ok(), applies, "{text}");
            assert!(c.check_applies(100.0, off).is_ok(), "{text}");
        }
    }

    #[test]
    fn a_pinned_channel_stays_exactly_where_it_is_pinned() {
        let p = puppet();
        let data = DataTerm::new(&p, &[1.0; 4]);
        let (frames, x, w_net) = blink_shot(&p);
        let t = frames.len();
        let (mut lo, mut hi) = (vec![vec![0.0; 3]; t], vec![vec![1.0; 3]; t]);
        for f in 0..t {
            (lo[f][2], hi[f][2]) = (0.5, 0.5);
        }
        let start: Vec<Vec<f64>> = w_net.iter().map(|w| vec![w[0], w[1], 0.5]).collect();
        let pinned = TemporalProblem::new(
            &data,
            &frames,
            (&x, &w_net),
            (lo, hi),
            blink_prior(),
            BLINK_SMOOTHING.per_frame(60.0),
        );
        let (wp, sp) = pinned.solve(&start);
        #[allow(clippy::float_cmp)] // pinned by equal bounds: exactly 0.5
        let exact = wp.iter().all(|w| w[2] == 0.5);
        assert!(sp.kkt < 1e-9 && exact);
    }

    #[test]
    fn blocks_are_fixed_by_the_track_not_by_the_request() {
        let frames: Vec<f64> = (0..500).map(|f| 1001.0 + f as f64).collect();
        let b = blocks(&frames, 24.0);
        // 8 s at 24 fps: 192 frames per block, 24 frames of margin.
        assert_eq!(b.len(), 3);
        assert_eq!(b[0].own, 0..192);
        assert_eq!(b[0].window, 0..216);
        assert_eq!(b[1].window, 168..408);
        assert_eq!(b[2].own, 384..500);
        assert_eq!(b[2].window, 360..500);
    }
}
