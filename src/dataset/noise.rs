//! The noise model for augmentation (paper §4.1): x_e = x_v + N(0, Σ) with a
//! per-marker isotropic standard deviation. It comes from the training config
//! or is estimated from a tracked shot's jitter (`fdls noise`): the
//! high-frequency residual r_f = x_f − (x_{f−1} + x_{f+1})/2 of white noise
//! has variance 1.5 σ². Facial motion adds to it only on the few frames of a
//! fast event (a blink, a lip closure at 24 fps), so σ is read from the
//! median |r|, which those frames cannot move: σ = 1.4826·median|r| / √1.5.
//! On sh010 (24 fps, 0.45 mm of jitter on the lips) a standard deviation of r
//! read lipC_01 at 2.76 mm, the median reads 0.72 mm (speech still adds a
//! little at 24 fps).

use std::path::Path;

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use crate::capture::AlignedTrack;

/// Per-marker jitter, millimetres, by marker name.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct NoiseModel {
    /// σ per marker, mm.
    pub sigma_mm: Vec<(String, f64)>,
    /// Where it came from (a shot path, or "config").
    pub source: String,
}

impl NoiseModel {
    /// The same σ for every marker.
    pub fn uniform(names: &[String], sigma_mm: f64) -> NoiseModel {
        NoiseModel {
            sigma_mm: names.iter().map(|n| (n.clone(), sigma_mm)).collect(),
            source: "config".into(),
        }
    }

    /// σ per marker of `names`, in puppet units; markers the model lacks get its median.
    pub fn sigmas(&self, names: &[String], mm_per_unit: f64) -> Vec<f64> {
        let median = median(self.sigma_mm.iter().map(|(_, s)| *s).collect()).unwrap_or(0.3);
        names
            .iter()
            .map(|n| {
                self.sigma_mm
                    .iter()
                    .find(|(m, _)| m == n)
                    .map(|(_, s)| *s)
                    .unwrap_or(median)
                    / mm_per_unit
            })
            .collect()
    }

    /// Reads a noise model written by `fdls noise`.
    pub fn load(path: &Path) -> Result<NoiseModel> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("{}: cannot read", path.display()))?;
        let m: NoiseModel = serde_json::from_str(&text)
            .with_context(|| format!("{}: not an fdls noise model", path.display()))?;
        if m.sigma_mm
            .iter()
            .any(|(_, s)| !(s.is_finite() && *s >= 0.0))
        {
            bail!(
                "{}: noise sigmas must be finite and non-negative",
                path.display()
            );
        }
        Ok(m)
    }
}

/// Estimates per-marker jitter from consecutive frames of a track.
pub fn estimate(
    track: &AlignedTrack,
    names: &[String],
    mm_per_unit: f64,
    source: &str,
) -> Result<NoiseModel> {
    let mut out = Vec::new();
    for (m, name) in names.iter().enumerate() {
        if let Some(sigma) = marker_jitter(track, m) {
            out.push((name.clone(), sigma * mm_per_unit));
        }
    }
    if out.is_empty() {
        bail!("{source}: too few consecutive frames to estimate jitter");
    }
    Ok(NoiseModel {
        sigma_mm: out,
        source: source.to_string(),
    })
}

/// A track whose markers jitter this many times more than a model's
/// training noise (median over markers) is more than its networks learned
/// to read through. At 3× the shared shots' jitter (1.6× the default
/// training noise; `make validate-stress`) a model trained with the shot's
/// `fdls noise` estimate cut the weight error by 11 % (sh060's performance)
/// and 23 % (sh010's); at 2× (1.0×) it changed little.
pub const NOISIER_THAN_TRAINED: f64 = 1.25;

/// A track's jitter against a model's training noise.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct JitterCheck {
    /// The track's jitter, mm, median over its markers.
    pub seen_mm: f64,
    /// The training noise of those markers, mm, median.
    pub trained_mm: f64,
    /// The median over markers of their jitter over their training noise.
    pub ratio: f64,
    /// How many times its training noise the model's networks read: 1, or a
    /// noise-conditioned model's `noise_scale_max`.
    pub reach: f64,
}

impl JitterCheck {
    /// A shot's estimated jitter `seen` ([`estimate`]) against `trained_mm`,
    /// the training noise of each of its markers in `seen`'s order; `None`
    /// when `seen` has no marker.
    pub fn of(seen: &NoiseModel, trained_mm: &[f64]) -> Option<JitterCheck> {
        let seen: Vec<f64> = seen.sigma_mm.iter().map(|(_, s)| *s).collect();
        let ratios = seen
            .iter()
            .zip(trained_mm)
            .map(|(s, t)| s / t.max(1e-6))
            .collect();
        Some(JitterCheck {
            ratio: median(ratios)?,
            seen_mm: median(seen)?,
            trained_mm: median(trained_mm.to_vec())?,
            reach: 1.0,
        })
    }

    /// The check against a model whose networks read up to `reach` times
    /// their training noise (a noise-conditioned model).
    pub fn reaching(self, reach: f64) -> JitterCheck {
        JitterCheck {
            reach: reach.max(1.0),
            ..self
        }
    }

    /// The noise scale a noise-conditioned model's networks are given: the
    /// ratio, within the [1, reach] they were trained on.
    pub fn read_as(&self) -> f64 {
        scale_within(self.ratio, self.reach)
    }

    /// Whether the track is noisier than the model learned to read through.
    pub fn too_noisy(&self) -> bool {
        self.ratio > self.reach * NOISIER_THAN_TRAINED
    }
}

impl std::fmt::Display for JitterCheck {
    /// What the solve's warning and the QC page say.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "the markers jitter {:.2} mm (median over markers), {:.1}x the {:.2} mm the model was trained with",
            self.seen_mm, self.ratio, self.trained_mm
        )?;
        if self.reach > 1.0 {
            write!(
                f,
                "; its networks are noise-conditioned up to {}x and read it as {:.1}x",
                self.reach,
                self.read_as()
            )?;
        }
        if self.too_noisy() {
            write!(
                f,
                ", so its networks read noisier inputs than they learned from: estimate the shot's jitter \
                 with `fdls noise` and train with it (`noise_file` in the training config), or train a \
                 noise-conditioned model that reaches it (`noise_scale_max`)"
            )?;
        }
        Ok(())
    }
}

/// A noise scale as a model trained on [1, `reach`] reads it: held to that
/// range, 1 where it is not a number.
pub fn scale_within(scale: f64, reach: f64) -> f64 {
    if scale.is_finite() {
        scale.clamp(1.0, reach.max(1.0))
    } else {
        1.0
    }
}

/// The median (the upper one of an even count); `None` when empty.
pub fn median(mut v: Vec<f64>) -> Option<f64> {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied()
}

/// Per-coordinate σ of the median |r| of Gaussian noise (1/Φ⁻¹(3/4)).
const MEDIAN_TO_SIGMA: f64 = 1.482_6;

/// The jitter σ of marker `m` in track units, from its second-difference
/// residuals over consecutive frames that see it on all three; `None` with
/// fewer than 30 residual coordinates.
pub fn marker_jitter(track: &AlignedTrack, m: usize) -> Option<f64> {
    let mut r = Vec::new();
    for f in 1..track.x.len().saturating_sub(1) {
        // Only consecutive frames: a gap would read as motion.
        let (a, b, c) = (track.frames[f - 1], track.frames[f], track.frames[f + 1]);
        if (c - a - 2.0 * (b - a)).abs() > 1e-6 {
            continue;
        }
        if let (Some(p), Some(q), Some(s)) = (track.x[f - 1][m], track.x[f][m], track.x[f + 1][m]) {
            r.extend((0..3).map(|k| (q[k] - 0.5 * (p[k] + s[k])).abs()));
        }
    }
    if r.len() < 30 {
        return None;
    }
    let mid = r.len() / 2;
    let (_, median, _) = r.select_nth_unstable_by(mid, f64::total_cmp);
    Some(MEDIAN_TO_SIGMA * *median / 1.5f64.sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::base::rand::Lcg;

    #[test]
    #[allow(clippy::float_cmp)] // exact: clamped to a bound, or the ratio itself
    fn a_noise_conditioned_model_reads_noisier_shots_and_warns_past_its_reach() {
        let check = |ratio: f64| JitterCheck {
            seen_mm: 0.6 * ratio,
            trained_mm: 0.6,
            ratio,
            reach: 1.0,
        };
        assert!(check(2.0).too_noisy());
        let conditioned = check(2.0).reaching(3.0);
        assert!(!conditioned.too_noisy());
        assert_eq!(conditioned.read_as(), 2.0);
        assert!(conditioned
            .to_string()
            .contains("noise-conditioned up to 3x and read it as 2.0x"));
        // Cleaner than the noise model: read at the noise model's level.
        assert_eq!(check(0.5).reaching(3.0).read_as(), 1.0);
        // Past the reach (and its margin): warned, and read at the reach.
        let past = check(4.0).reaching(3.0);
        assert!(past.too_noisy() && past.read_as() == 3.0);
        assert!(past.to_string().contains("noise_scale_max"));
        // A plain model reads every shot at its noise model's level.
        assert_eq!(check(2.0).read_as(), 1.0);
    }

    #[test]
    fn jitter_is_read_through_fast_events() {
        // Marker 0: white noise of σ 0.05 on a slow drift, with a 3-frame
        // "blink" of 2 units every 40 frames; marker 1 occluded half the time.
        let mut rng = Lcg(7);
        let n = 600;
        let mut x = Vec::new();
        for f in 0..n {
            let blink = if f % 40 < 3 { 2.0 } else { 0.0 };
            let drift = 0.3 * (f as f64 / 100.0).sin();
            let p = |r: &mut Lcg| drift + blink + 0.05 * r.normal();
            let m0 = Some([p(&mut rng), 0.05 * rng.normal(), 0.05 * rng.normal()]);
            let m1 = (f % 2 == 0).then_some([0.0; 3]);
            x.push(vec![m0, m1]);
        }
        let track = AlignedTrack {
            frames: (0..n).map(|f| 1001.0 + f as f64).collect(),
            x,
        };
        let sigma = marker_jitter(&track, 0).unwrap();
        assert!((sigma - 0.05).abs() < 0.005, "σ {sigma} for 0.05");
        // A standard deviation of the same residuals reads the blinks as jitter.
        let r: Vec<f64> = (1..n - 1)
            .map(|f| {
                let (a, b, c) = (
                    track.x[f - 1][0].unwrap(),
                    track.x[f][0].unwrap(),
                    track.x[f + 1][0].unwrap(),
                );
                b[0] - 0.5 * (a[0] + c[0])
            })
            .collect();
        let std = (r.iter().map(|v| v * v).sum::<f64>() / r.len() as f64 / 1.5).sqrt();
        assert!(std > 4.0 * sigma, "std {std} against {sigma}");
        // Never three consecutive frames seen: no estimate.
        assert_eq!(marker_jitter(&track, 1), None);
        let model = estimate(&track, &["a".into(), "b".into()], 10.0, "shot.usda").unwrap();
        assert_eq!(model.sigma_mm.len(), 1);
        assert!((model.sigma_mm[0].1 - 10.0 * sigma).abs() < 1e-12);
    }
}
