//! The noise model for augmentation (paper §4.1): x_e = x_v + N(0, Σ) with a
//! per-marker isotropic standard deviation. It comes from the training config
//! or is estimated from a tracked shot's jitter (`fdls noise`): the
//! high-frequency residual r_f = x_f − (x_{f−1} + x_{f+1})/2 of white noise
//! has variance 1.5 σ², while smooth facial motion barely contributes at
//! capture rates, so σ = std(r)/√1.5.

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
        let mut v: Vec<f64> = self.sigma_mm.iter().map(|(_, s)| *s).collect();
        v.sort_by(f64::total_cmp);
        let median = v.get(v.len() / 2).copied().unwrap_or(0.3);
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
        let (mut s, mut n) = (0.0, 0usize);
        for f in 1..track.x.len().saturating_sub(1) {
            // Only consecutive frames with the marker seen on all three.
            if (track.frames[f + 1]
                - track.frames[f - 1]
                - 2.0 * (track.frames[f] - track.frames[f - 1]))
                .abs()
                > 1e-6
            {
                continue;
            }
            if let (Some(a), Some(b), Some(c)) =
                (track.x[f - 1][m], track.x[f][m], track.x[f + 1][m])
            {
                for k in 0..3 {
                    let r = b[k] - 0.5 * (a[k] + c[k]);
                    s += r * r;
                    n += 1;
                }
            }
        }
        if n >= 30 {
            out.push((
                name.clone(),
                (s / n as f64).sqrt() / 1.5f64.sqrt() * mm_per_unit,
            ));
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
