//! Refinement of the network's output on the markers (a MAP estimate):
//! per frame,
//!
//!   min  Σ_m ‖g(w)_m − x_m‖² / s_m²  +  α ‖w − w_net‖²  +  λ₁ Σ w     s.t. 0 ≤ w ≤ 1
//!
//! over the markers present: the marker fit (residuals in mm, each marker
//! weighted by its expected error s_m: tracking jitter and the actor's
//! mismatch with the puppet), a prior that keeps the solve near the
//! network's reading of the face, and an optional sparsity term. For a
//! linear puppet it is a box QP solved exactly (`boxqp`, KKT-optimal); for
//! puppets with in-betweens or correctives it is refined on the true g(w) by
//! projected Gauss-Newton, each step a box QP, accepted only when the true
//! cost drops.
//!
//! The actor is not the puppet: the true weights themselves leave about a
//! millimetre of marker error, so a tight fit fits the mismatch. α and s are
//! chosen for weight accuracy, not marker fit (see the README's figures).

use nalgebra::{DMatrix, DVector};

use anyhow::Result;

use super::boxqp;
use crate::base::names::NamePatterns;
use crate::rig::Puppet;

/// The default prior weight α of the refinement (the blinks' is
/// [`BLINK_PRIOR_FACTOR`] times this, `blinks` in [`ChannelPrior`]). Over three
/// training seeds, lowering it from 50 (the blinks kept at 50) took sh060's
/// MAE from 0.0242-0.0258 to 0.0213-0.0221, sh070's from 0.0339-0.0343 to
/// 0.0317-0.0323, the seven validation variants' mean from 0.0253-0.0264 to
/// 0.0238-0.0246 and the held-out six's from 0.0247-0.0258 to 0.0235-0.0243;
/// sh050 rose by 0.0002-0.0004 and the other shared shots moved by under
/// 0.0004. 10-15 read the real takes better still, but sh050 and sh010's
/// stressed captures worse.
pub const DEFAULT_PRIOR_ALPHA: f64 = 20.0;
/// The blink channels' factor on α by default (`blinks` in [`ChannelPrior`]):
/// the lid markers read a blink short (the eye-look and squint channels move
/// them too), so the networks' reading of it keeps the weight it had before
/// α was lowered (50). With α lowered on the blinks too, sh010's blink-peak
/// error rose 0.149 -> 0.154 and the variants' 0.145 -> 0.148; at 1.5x or 5x
/// they read as at 2.5x or worse (sh040 0.193 -> 0.200 at 5x).
pub const BLINK_PRIOR_FACTOR: f64 = 2.5;
/// The default marker error expected beyond tracking jitter, mm.
pub const DEFAULT_MARKER_ERROR_MM: f64 = 1.0;
/// The default time scale of the temporal term, ms.
pub const DEFAULT_SMOOTH_MS: f64 = 230.0;
/// The default curvature (weight/s²) above which the temporal penalty turns
/// linear: below a blink's (a 5-frame blink at 24 fps curves at ~170/s²).
pub const DEFAULT_HUBER_PER_S2: f64 = 40.0;

/// The prior and sparsity of the refinement.
#[derive(Debug, Clone, PartialEq)]
pub struct Prior {
    /// α: weight of ‖w − w_net‖² (per unit weight², against the marker fit).
    pub alpha: f64,
    /// λ₁: weight of Σ w (sparsity; 0 = off).
    pub l1: f64,
    /// Per channel, the factor on α (a channel past its end: 1), for the
    /// channels where the networks read the markers better than a fit does.
    pub channel_factor: std::sync::Arc<[f64]>,
}

impl Prior {
    /// α and λ₁ the same on every channel.
    pub fn uniform(alpha: f64, l1: f64) -> Prior {
        Prior {
            alpha,
            l1,
            channel_factor: std::sync::Arc::from(Vec::new()),
        }
    }

    /// α of channel `c`.
    pub fn alpha_of(&self, c: usize) -> f64 {
        self.alpha * self.channel_factor.get(c).copied().unwrap_or(1.0)
    }
}

/// Whether a channel is a blink, for the blink defaults of the prior and
/// the temporal term: its name contains `blink`, in any case.
pub fn is_blink(name: &str) -> bool {
    name.to_lowercase().contains("blink")
}

/// One item of a [`ChannelScales`] list.
#[derive(Debug, Clone, PartialEq)]
pub enum ChannelScale {
    /// The setting's blink default: the channels [`is_blink`] names, at the
    /// setting's blink factor (none on a puppet without them).
    Blinks,
    /// These channels at this factor.
    Channels(ChannelFactor),
}

/// A factor per channel on one refinement setting, as `--channel-prior` and
/// `--channel-smooth` take it: `blinks` (the setting's blink default),
/// `none` (every channel at 1), `CHANNELS=FACTOR`, or several of `blinks`
/// and `CHANNELS=FACTOR` joined by `;`, applied in order (a later item wins
/// on the channels it names). What is given replaces the default, so
/// `blinks;mouthPress*=0.5` keeps the blinks' factor beside a new one.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelScales(Vec<ChannelScale>);

impl Default for ChannelScales {
    fn default() -> Self {
        ChannelScales::blinks()
    }
}

impl ChannelScales {
    /// The blink default alone.
    pub fn blinks() -> ChannelScales {
        ChannelScales(vec![ChannelScale::Blinks])
    }

    /// Every channel at 1.
    pub fn none() -> ChannelScales {
        ChannelScales(Vec::new())
    }

    /// Reads a list as typed, every factor at most `max` (`what` says of
    /// what, for the error).
    pub fn parse(text: &str, (max, what): (f64, &str)) -> Result<ChannelScales> {
        let text = text.trim();
        if text == "none" {
            return Ok(ChannelScales::none());
        }
        let items = text
            .split(';')
            .map(|item| match item.trim() {
                "blinks" => Ok(ChannelScale::Blinks),
                "none" => anyhow::bail!("'none' stands alone"),
                spec => {
                    let c: ChannelFactor = spec.parse()?;
                    if c.factor > max {
                        anyhow::bail!("{what} must be at most {max}");
                    }
                    Ok(ChannelScale::Channels(c))
                }
            })
            .collect::<Result<Vec<_>>>()
            .map_err(channel_choice_error)?;
        Ok(ChannelScales(items))
    }

    /// Per channel of `names`, the factor: 1, then each item in order on
    /// the channels it names (`blinks` at `blink_factor`); a pattern that
    /// matches no channel is an error naming `flag`.
    pub fn factors(&self, names: &[String], blink_factor: f64, flag: &str) -> Result<Vec<f64>> {
        let mut out = vec![1.0; names.len()];
        for item in &self.0 {
            match item {
                ChannelScale::Blinks => {
                    for (o, n) in out.iter_mut().zip(names) {
                        if is_blink(n) {
                            *o = blink_factor;
                        }
                    }
                }
                ChannelScale::Channels(c) => {
                    for i in c.chosen(names, flag)? {
                        out[i] = c.factor;
                    }
                }
            }
        }
        Ok(out)
    }

    /// Whether it holds the setting's blink default (`blinks`).
    pub fn has_blinks(&self) -> bool {
        self.0.iter().any(|i| matches!(i, ChannelScale::Blinks))
    }

    /// Whether it names channels of its own (more than the blink default).
    pub fn names_channels(&self) -> bool {
        self.0
            .iter()
            .any(|i| matches!(i, ChannelScale::Channels(_)))
    }
}

impl std::fmt::Display for ChannelScales {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.0.is_empty() {
            return f.write_str("none");
        }
        for (k, item) in self.0.iter().enumerate() {
            if k > 0 {
                f.write_str(";")?;
            }
            match item {
                ChannelScale::Blinks => f.write_str("blinks")?,
                ChannelScale::Channels(c) => c.fmt(f)?,
            }
        }
        Ok(())
    }
}

/// Which channels the refinement's prior weighs otherwise than α
/// (`--channel-prior`): a factor on α per channel, the blinks' default
/// [`BLINK_PRIOR_FACTOR`].
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ChannelPrior(pub ChannelScales);

impl std::str::FromStr for ChannelPrior {
    type Err = anyhow::Error;
    fn from_str(text: &str) -> Result<ChannelPrior> {
        ChannelScales::parse(text, (f64::INFINITY, "the factor")).map(ChannelPrior)
    }
}

/// A list that did not read, said with what else the flag takes (in one
/// line: clap prints an error's outermost message alone).
pub fn channel_choice_error(e: anyhow::Error) -> anyhow::Error {
    anyhow::anyhow!("{e:#}; it takes blinks, none or CHANNELS=FACTOR, several joined by ';'")
}

impl std::fmt::Display for ChannelPrior {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.0.fmt(f)
    }
}

impl ChannelPrior {
    /// Per channel of `names`, the factor on α; a pattern that matches no
    /// channel is an error.
    pub fn factors(&self, names: &[String]) -> Result<Vec<f64>> {
        self.0.factors(names, BLINK_PRIOR_FACTOR, "--channel-prior")
    }

    /// Whether the prior holds the gaze through blinks
    /// ([`crate::solve::gaze`]): part of the blink default, `blinks`.
    pub fn holds_gaze(&self) -> bool {
        self.0.has_blinks()
    }
}

/// A factor on a setting for some channels, as typed: `PATTERNS=FACTOR`
/// (comma-separated names and globs). `--channel-prior 'eyeBlink*=5'`
/// scales the prior weight α of those channels, `--channel-smooth
/// 'eyeBlink*=0.5'` the temporal term's time scale.
///
/// For the prior, which channels the networks read better than a fit to the
/// markers does depends on the puppet and the marker layout; the default
/// (`blinks` in [`ChannelPrior`]) keeps the blinks' α at what it was before α was
/// lowered. On the procedural sample puppet (`fdls sample`), whose lid
/// markers see the blink clearly, that left its blink-peak error at 0.074
/// while its MAE went 0.0398 -> 0.0375.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelFactor {
    /// The channels (comma-separated names and globs).
    pub channels: NamePatterns,
    /// The factor.
    pub factor: f64,
}

impl std::str::FromStr for ChannelFactor {
    type Err = anyhow::Error;
    fn from_str(text: &str) -> Result<ChannelFactor> {
        let Some((names, factor)) = text.rsplit_once('=') else {
            anyhow::bail!("expected CHANNELS=FACTOR, e.g. 'eyeBlink*=5'");
        };
        // `a=4,b=4` would otherwise read as the channel "a=4" and fail later
        // as a channel that matches nothing, which hides the fix.
        if names.contains('=') {
            anyhow::bail!(
                "one factor per item: channels share it before one '=' ('eyeWide*,eyeSquint*=4'), \
                 and items with their own factors are joined by ';' ('eyeWide*=4;eyeSquint*=2')"
            );
        }
        let factor: f64 = factor
            .trim()
            .parse()
            .map_err(|_| anyhow::anyhow!("{factor:?} is not a number"))?;
        if !(factor.is_finite() && factor > 0.0 && factor <= 1e6) {
            anyhow::bail!("the factor must be a positive number up to 1e6");
        }
        let channels: NamePatterns = names
            .parse()
            .map_err(|_| anyhow::anyhow!("no channel named before '='"))?;
        Ok(ChannelFactor { channels, factor })
    }
}

impl std::fmt::Display for ChannelFactor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}={}", self.channels, self.factor)
    }
}

impl ChannelFactor {
    /// The indices in `names` of the channels the patterns choose; a
    /// pattern that matches no channel is an error naming `flag` (a typo
    /// must not leave the setting as it was).
    pub fn chosen(&self, names: &[String], flag: &str) -> Result<Vec<usize>> {
        self.channels
            .select(names, "channel")
            .map_err(|e| e.context(flag.to_string()))
    }
}

/// Each marker's residual scale s_m for [`DataTerm::new`], puppet units: the
/// jitter the model was trained with and the marker error expected beyond
/// it (the actor is not the puppet), in quadrature.
pub fn marker_scales(
    training_noise_mm: &[f64],
    marker_error_mm: f64,
    mm_per_unit: f64,
) -> Vec<f64> {
    training_noise_mm
        .iter()
        .map(|jitter| (jitter.powi(2) + marker_error_mm.powi(2)).sqrt().max(1e-3) / mm_per_unit)
        .collect()
}

/// The marker-fit term of a puppet: g(w) at the markers, each marker's
/// weight 1/s_m², and the precomputed normal-equation blocks of a linear puppet.
pub struct DataTerm<'a> {
    puppet: &'a Puppet,
    /// 1/s_m² per marker, puppet units⁻².
    inv_s2: Vec<f64>,
    /// The linear basis at the markers (rows x0 y0 z0 x1 ...).
    basis: DMatrix<f64>,
    /// Σ_m B_mᵀ B_m / s_m² over all markers.
    h_all: DMatrix<f64>,
    /// Per marker B_mᵀ B_m / s_m², subtracted when it is occluded.
    h_marker: Vec<DMatrix<f64>>,
    linear: bool,
}

/// The data term of one frame as a quadratic: E(w) ≈ wᵀ A w − 2 bᵀ w + c
/// (exact for a linear puppet, else linearised at a point).
#[derive(Debug, Clone)]
pub struct Quadratic {
    /// A (D × D, symmetric positive semidefinite).
    pub a: DMatrix<f64>,
    /// b.
    pub b: DVector<f64>,
    /// c.
    pub c: f64,
}

impl<'a> DataTerm<'a> {
    /// The data term of `marker_puppet` with per-marker scales `s` (puppet units).
    pub fn new(marker_puppet: &'a Puppet, s: &[f64]) -> DataTerm<'a> {
        let basis = marker_puppet.linear_basis();
        let d = basis.ncols();
        let inv_s2: Vec<f64> = s.iter().map(|s| 1.0 / (s * s)).collect();
        let h_marker: Vec<DMatrix<f64>> = (0..marker_puppet.rest.len())
            .map(|m| {
                let rows = basis.rows(3 * m, 3);
                rows.transpose() * rows * inv_s2[m]
            })
            .collect();
        let h_all = h_marker.iter().fold(DMatrix::zeros(d, d), |acc, b| acc + b);
        DataTerm {
            puppet: marker_puppet,
            inv_s2,
            basis,
            h_all,
            h_marker,
            linear: marker_puppet.is_linear(),
        }
    }

    /// Whether g(w) is linear (one quadratic is exact).
    pub fn is_linear(&self) -> bool {
        self.linear
    }

    /// 1/s_m² per marker (puppet units⁻²).
    pub fn marker_weights(&self) -> &[f64] {
        &self.inv_s2
    }

    /// Channels.
    pub fn channels(&self) -> usize {
        self.basis.ncols()
    }

    /// The data term's Hessian with every marker seen, Σ_m B_mᵀB_m/s_m²:
    /// of a linear puppet, every frame's `a` is this less its occluded markers'.
    pub fn all_markers_hessian(&self) -> &DMatrix<f64> {
        &self.h_all
    }

    /// The linear basis at the markers (rows x0 y0 z0 x1 ...).
    pub fn basis(&self) -> &DMatrix<f64> {
        &self.basis
    }

    /// The true data cost of frame `x` at `w`.
    pub fn cost(&self, x: &[Option<[f64; 3]>], w: &[f64]) -> f64 {
        let g = self.puppet.evaluate(w);
        x.iter()
            .enumerate()
            .filter_map(|(m, p)| {
                let p = p.as_ref()?;
                Some((0..3).map(|k| (g[m][k] - p[k]).powi(2)).sum::<f64>() * self.inv_s2[m])
            })
            .sum()
    }

    /// The frame's quadratic: exact for a linear puppet; else g linearised at `w0`.
    pub fn quadratic(&self, x: &[Option<[f64; 3]>], w0: &[f64]) -> Quadratic {
        if self.linear {
            return self.basis_quadratic(x);
        }
        let j = self.puppet.jacobian(w0);
        let g = self.puppet.evaluate(w0);
        let d = self.channels();
        let w0v = DVector::from_column_slice(w0);
        let mut a = DMatrix::zeros(d, d);
        let mut b = DVector::zeros(d);
        let mut c = 0.0;
        for (m, p) in x.iter().enumerate() {
            let Some(p) = p else { continue };
            let rows = j.rows(3 * m, 3);
            a += rows.transpose() * rows * self.inv_s2[m];
            // Residual of the linearisation: x − g(w0) + J w0.
            let jw0 = rows * &w0v;
            for k in 0..3 {
                let t = p[k] - g[m][k] + jw0[k];
                b.axpy(t * self.inv_s2[m], &rows.row(k).transpose(), 1.0);
                c += t * t * self.inv_s2[m];
            }
        }
        Quadratic { a, b, c }
    }

    /// The frame's quadratic on the linear basis (the puppet's in-betweens
    /// and correctives left out): precomputed blocks, the occluded markers'
    /// subtracted.
    pub fn basis_quadratic(&self, x: &[Option<[f64; 3]>]) -> Quadratic {
        let rest = &self.puppet.rest;
        let mut a = self.h_all.clone();
        // b = Bᵀ S⁻²(x − rest): one product over the basis's contiguous
        // columns (a row of B per coordinate was a strided walk).
        let mut r = DVector::zeros(3 * x.len());
        let mut c = 0.0;
        for (m, p) in x.iter().enumerate() {
            match p {
                Some(p) => {
                    for k in 0..3 {
                        let t = p[k] - rest[m][k];
                        r[3 * m + k] = t * self.inv_s2[m];
                        c += t * t * self.inv_s2[m];
                    }
                }
                None => a -= &self.h_marker[m],
            }
        }
        let b = self.basis.tr_mul(&r);
        Quadratic { a, b, c }
    }
}

impl Quadratic {
    /// Adds the prior α‖w − w_net‖² + λ₁Σw.
    pub fn with_prior(mut self, w_net: &[f64], prior: &Prior) -> Quadratic {
        for (i, &wn) in w_net.iter().enumerate() {
            let alpha = prior.alpha_of(i);
            self.a[(i, i)] += alpha;
            self.b[i] += alpha * wn - 0.5 * prior.l1;
            self.c += alpha * wn * wn;
        }
        self
    }

    /// Its value at `w`.
    pub fn value(&self, w: &[f64]) -> f64 {
        let aw = self.a_times(w);
        self.c + dot(w, &aw) - 2.0 * dot(self.b.as_slice(), w)
    }

    /// Its gradient at `w`: 2(Aw − b).
    pub fn gradient(&self, w: &[f64]) -> Vec<f64> {
        let mut g = self.a_times(w);
        for (g, b) in g.iter_mut().zip(self.b.iter()) {
            *g = 2.0 * (*g - b);
        }
        g
    }

    /// A·w, one axpy per column of A (column-major, so each vectorises).
    pub fn a_times(&self, w: &[f64]) -> Vec<f64> {
        let n = w.len();
        let a = self.a.as_slice();
        let mut y = vec![0.0; n];
        for (j, &wj) in w.iter().enumerate() {
            if wj != 0.0 {
                for (yi, &aij) in y.iter_mut().zip(&a[j * n..(j + 1) * n]) {
                    *yi += aij * wj;
                }
            }
        }
        y
    }
}

/// Σ aᵢbᵢ in four interleaved sums (which vectorise; a fixed order, so the
/// same inputs give the same bits).
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut s = [0.0; 4];
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let tail: f64 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ca.zip(cb) {
        for k in 0..4 {
            s[k] += x[k] * y[k];
        }
    }
    (s[0] + s[1]) + (s[2] + s[3]) + tail
}

impl Prior {
    /// α‖w − w_net‖² + λ₁Σw.
    pub fn value(&self, w: &[f64], w_net: &[f64]) -> f64 {
        w.iter()
            .zip(w_net)
            .enumerate()
            .map(|(c, (a, b))| self.alpha_of(c) * (a - b).powi(2) + self.l1 * a)
            .sum()
    }
}

/// The full objective of one frame (true data cost, prior, sparsity).
pub fn frame_objective(
    data: &DataTerm,
    x: &[Option<[f64; 3]>],
    w: &[f64],
    w_net: &[f64],
    prior: &Prior,
) -> f64 {
    data.cost(x, w) + prior.value(w, w_net)
}

/// The minimiser of a frame's quadratic (wᵀAw − 2bᵀw) within `lo`/`hi`,
/// warm-started at `warm`.
pub fn solve_quadratic(q: &Quadratic, (lo, hi): (&[f64], &[f64]), warm: &[f64]) -> Vec<f64> {
    // min wᵀAw − 2bᵀw  ⇔  min ½wᵀ(2A)w − (2b)ᵀw.
    let r = boxqp::solve(&(&q.a * 2.0), &(&q.b * 2.0), lo, hi, warm);
    r.w.iter().copied().collect()
}

/// What a frame's objective adds to the marker fit: the quadratic it adds to
/// the fit's, and its value at w.
pub struct Penalty<'p> {
    /// Adds the penalty to a frame's quadratic.
    pub add: &'p dyn Fn(Quadratic) -> Quadratic,
    /// Its value.
    pub value: &'p dyn Fn(&[f64]) -> f64,
}

/// Projected Gauss-Newton on the true g(w) from `start` (inside the bounds):
/// each step the box QP of the linearised fit plus the penalty, kept only
/// when the true objective drops.
pub fn gauss_newton(
    data: &DataTerm,
    x: &[Option<[f64; 3]>],
    start: &[f64],
    penalty: &Penalty,
    (lo, hi): (&[f64], &[f64]),
) -> Vec<f64> {
    let objective = |w: &[f64]| data.cost(x, w) + (penalty.value)(w);
    let mut w = start.to_vec();
    let mut f0 = objective(&w);
    for _ in 0..30 {
        let cand = solve_quadratic(&(penalty.add)(data.quadratic(x, &w)), (lo, hi), &w);
        let mut t = 1.0;
        let mut improved = false;
        while t > 1e-4 {
            let trial: Vec<f64> = w.iter().zip(&cand).map(|(a, b)| a + t * (b - a)).collect();
            let f = objective(&trial);
            if f < f0 {
                improved = f0 - f > 1e-12 * (1.0 + f0);
                w = trial;
                f0 = f;
                break;
            }
            t *= 0.5;
        }
        if !improved {
            break;
        }
    }
    w
}

/// The refined weights of one frame, started from `start` (inside [lo, hi]).
pub fn refine_frame(
    data: &DataTerm,
    x: &[Option<[f64; 3]>],
    w_net: &[f64],
    start: &[f64],
    prior: &Prior,
    bounds: (&[f64], &[f64]),
) -> Vec<f64> {
    if data.is_linear() {
        let q = data.quadratic(x, start).with_prior(w_net, prior);
        return solve_quadratic(&q, bounds, start);
    }
    let penalty = Penalty {
        add: &|q: Quadratic| q.with_prior(w_net, prior),
        value: &|w: &[f64]| prior.value(w, w_net),
    };
    gauss_newton(data, x, start, &penalty, bounds)
}

/// Refines every frame of a track (in parallel), each from its network
/// output, within per-frame bounds `(lo, hi)`.
pub fn refine_track(
    data: &DataTerm,
    x: &[Vec<Option<[f64; 3]>>],
    w_net: &[Vec<f64>],
    prior: &Prior,
    (lo, hi): (&[Vec<f64>], &[Vec<f64>]),
) -> Vec<Vec<f64>> {
    // Each frame started from the last one's solution (the first of a run
    // from its network output): neighbours share most of their active set,
    // which the network output does not know.
    super::in_warm_runs(
        x.len(),
        || None::<Vec<f64>>,
        |f, last| {
            let start = clamped(last.as_deref().unwrap_or(&w_net[f]), &lo[f], &hi[f]);
            let w = refine_frame(data, &x[f], &w_net[f], &start, prior, (&lo[f], &hi[f]));
            *last = Some(w.clone());
            w
        },
    )
}

/// `w` clamped into [lo, hi].
fn clamped(w: &[f64], lo: &[f64], hi: &[f64]) -> Vec<f64> {
    (0..w.len()).map(|c| w[c].clamp(lo[c], hi[c])).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn channel_prior_reads_as_typed_and_refuses_a_pattern_naming_no_channel() {
        let names: Vec<String> = ["eyeBlinkLeft", "eyeBlink_R", "jawOpen"]
            .map(String::from)
            .into();
        let b = BLINK_PRIOR_FACTOR;
        for (text, want) in [
            ("blinks", vec![b, b, 1.0]),
            ("none", vec![1.0; 3]),
            ("jaw*=2", vec![1.0, 1.0, 2.0]),
            ("eyeBlink_R, jawOpen=0.5", vec![1.0, 0.5, 0.5]),
            // Several, in order: a later item wins on the channels it names.
            ("blinks;jaw*=2", vec![b, b, 2.0]),
            ("jaw*=2 ; blinks", vec![b, b, 2.0]),
            ("blinks;eyeBlink_R=4", vec![b, 4.0, 1.0]),
            ("eyeBlink*=5;eyeBlink_R=1", vec![5.0, 1.0, 1.0]),
        ] {
            let c: ChannelPrior = text.parse().unwrap();
            assert_eq!(c.factors(&names).unwrap(), want, "{text}");
            // It is recorded as it reads back.
            assert_eq!(c.to_string().parse::<ChannelPrior>().unwrap(), c);
        }
        assert_eq!(ChannelPrior::default(), "blinks".parse().unwrap());
        // The default finds no blink on a puppet without one, and is no error.
        let plain: Vec<String> = vec!["jawOpen".into()];
        assert_eq!(ChannelPrior::default().factors(&plain).unwrap(), [1.0]);
        let typo: ChannelPrior = "blinks;eyeBlnk*=5".parse().unwrap();
        let e = format!("{:#}", typo.factors(&names).unwrap_err());
        assert!(
            e.contains("--channel-prior") && e.contains("\"eyeBlnk*\" matches none"),
            "{e}"
        );
        for (bad, why) in [
            ("eyeBlink*", "CHANNELS=FACTOR"),
            ("x=0", "positive"),
            ("blinks;none", "'none' stands alone"),
            ("blinks;", "CHANNELS=FACTOR"),
            ("blinks;jaw*=-2", "positive"),
            ("eyeWide*=4,eyeLook*=4", "joined by ';'"),
        ] {
            let e = format!("{:#}", bad.parse::<ChannelPrior>().unwrap_err());
            assert!(e.contains(why), "{bad}: {e}");
        }
    }
}
