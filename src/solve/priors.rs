//! Priors of the matching solve, as production blendshape solvers ship them
//! (NVIDIA Audio2Face-3D's open solver has the same set). Per frame,
//!
//!   min  Σ_m ‖g(w)_m − x_m‖²  +  λ₂‖w‖²  +  λ₁Σw  +  λ_s Σ_(a,b) (w_a − w_b)²   s.t. 0 ≤ w ≤ 1
//!
//! with the marker fit in mm², then optionally the mutually exclusive pairs
//! (solve, zero the weaker channel of each pair where both are on, solve
//! again) and per-channel multipliers and offsets applied to the result,
//! w ↦ clamp(m·w + o). Mirror pairs (`_L`/`_R`, `Left`/`Right`) are the
//! symmetry pairs, except that one eye looking in pairs with the other
//! looking out (eyes turn together); `exclusive = "auto"` takes the
//! puppet's opposing pairs (see `dataset::dense`).
//!
//! A priors file (`fdls solve --method qp --priors P.toml`):
//!
//! ```toml
//! l2 = 0.5            # ridge, mm² per unit weight²
//! l1 = 1.0            # sparsity, mm² per unit weight
//! symmetry = 20.0     # left/right, mm² per unit difference²
//! exclusive = "auto"  # or [["mouthSmile_L", "mouthFrown_L"], ...]
//! [multipliers]
//! jawOpen = 1.1
//! [offsets]
//! mouthClose = -0.05
//! ```

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{bail, Context, Result};
use nalgebra::DMatrix;
use serde::Deserialize;

use crate::dataset::dense::{opposing_pairs, symmetry_pairs};
use crate::rig::Puppet;

/// Exclusive pairs as written: the puppet's opposing pairs, or named pairs.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(untagged)]
pub enum ExclusiveSpec {
    /// `"auto"`.
    Auto(String),
    /// Named pairs.
    Pairs(Vec<[String; 2]>),
}

/// A priors file (module doc), by channel name.
#[derive(Debug, Clone, Default, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct PriorsSpec {
    /// λ₂.
    pub l2: f64,
    /// λ₁.
    pub l1: f64,
    /// λ_s.
    pub symmetry: f64,
    /// Mutually exclusive pairs.
    pub exclusive: Option<ExclusiveSpec>,
    /// Per-channel multipliers (default 1).
    pub multipliers: BTreeMap<String, f64>,
    /// Per-channel offsets (default 0).
    pub offsets: BTreeMap<String, f64>,
}

impl PriorsSpec {
    /// Reads a priors file.
    pub fn read(path: &Path) -> Result<PriorsSpec> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("{}: cannot read", path.display()))?;
        toml::from_str(&text).with_context(|| {
            format!(
                "{}: not a priors file (see `fdls solve --help`)",
                path.display()
            )
        })
    }

    /// The priors of `--priors FILE` and `--prior KEY=VALUE` flags (over the
    /// file), with the name errors will give them.
    pub fn from_flags(file: Option<&Path>, items: &[String]) -> Result<(PriorsSpec, String)> {
        let mut spec = match file {
            Some(f) => PriorsSpec::read(f)?,
            None => PriorsSpec::default(),
        };
        for item in items {
            spec.set(item)?;
        }
        let source = match (file, items.is_empty()) {
            (Some(f), true) => f.display().to_string(),
            (Some(f), false) => format!("{} with --prior", f.display()),
            (None, _) => "--prior".to_string(),
        };
        Ok((spec, source))
    }

    /// Sets one `key=value` (`l1=2`, `symmetry=10`, `exclusive=auto`), as `--prior` gives it.
    pub fn set(&mut self, item: &str) -> Result<()> {
        let (k, v) = item.split_once('=').with_context(|| {
            format!("--prior {item:?}: expected KEY=VALUE (l2, l1, symmetry, exclusive)")
        })?;
        let num = || -> Result<f64> {
            v.trim()
                .parse::<f64>()
                .with_context(|| format!("--prior {item:?}: {v:?} is not a number"))
        };
        match k.trim() {
            "l2" => self.l2 = num()?,
            "l1" => self.l1 = num()?,
            "symmetry" => self.symmetry = num()?,
            "exclusive" => self.exclusive = Some(ExclusiveSpec::Auto(v.trim().to_string())),
            other => {
                bail!("--prior {item:?}: unknown prior {other:?} (l2, l1, symmetry, exclusive)")
            }
        }
        Ok(())
    }

    /// Whether it sets nothing (the plain matching solve).
    pub fn is_empty(&self) -> bool {
        *self == PriorsSpec::default()
    }

    /// One line for the layer's provenance (`l2=0.5 symmetry=20 exclusive=auto multipliers=jawOpen:1.1`).
    pub fn describe(&self) -> String {
        let mut parts = Vec::new();
        for (k, v) in [
            ("l2", self.l2),
            ("l1", self.l1),
            ("symmetry", self.symmetry),
        ] {
            if v != 0.0 {
                parts.push(format!("{k}={v}"));
            }
        }
        match &self.exclusive {
            Some(ExclusiveSpec::Auto(a)) => parts.push(format!("exclusive={a}")),
            Some(ExclusiveSpec::Pairs(p)) => parts.push(format!(
                "exclusive={}",
                p.iter()
                    .map(|[a, b]| format!("{a}/{b}"))
                    .collect::<Vec<_>>()
                    .join(",")
            )),
            None => {}
        }
        for (k, m) in [
            ("multipliers", &self.multipliers),
            ("offsets", &self.offsets),
        ] {
            if !m.is_empty() {
                let items: Vec<String> = m.iter().map(|(n, v)| format!("{n}:{v}")).collect();
                parts.push(format!("{k}={}", items.join(",")));
            }
        }
        parts.join(" ")
    }

    /// The priors on a marker-restricted puppet; names it lacks are errors naming `source`.
    pub fn resolve(&self, marker_puppet: &Puppet, source: &str) -> Result<Priors> {
        for (what, v) in [
            ("l2", self.l2),
            ("l1", self.l1),
            ("symmetry", self.symmetry),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                bail!("{source}: {what} must be a number >= 0");
            }
        }
        let names = marker_puppet.channel_names();
        let index = |n: &str| -> Result<usize> {
            names
                .iter()
                .position(|c| c == n)
                .with_context(|| format!("{source}: {n:?} is not a channel of the puppet"))
        };
        let exclusive = match &self.exclusive {
            None => Vec::new(),
            Some(ExclusiveSpec::Auto(a)) if a == "auto" => opposing_pairs(marker_puppet),
            Some(ExclusiveSpec::Auto(a)) => {
                bail!("{source}: exclusive = {a:?}: use \"auto\" or a list of channel pairs")
            }
            Some(ExclusiveSpec::Pairs(p)) => p
                .iter()
                .map(|[a, b]| Ok((index(a)?, index(b)?)))
                .collect::<Result<_>>()?,
        };
        let per_channel = |m: &BTreeMap<String, f64>, default: f64| -> Result<Vec<f64>> {
            let mut v = vec![default; names.len()];
            for (n, &x) in m {
                if !x.is_finite() {
                    bail!("{source}: the value for {n:?} is not a number");
                }
                v[index(n)?] = x;
            }
            Ok(v)
        };
        let mirrors = symmetry_pairs(&names);
        Ok(Priors {
            l2: self.l2,
            l1: self.l1,
            symmetry: self.symmetry,
            mirrors,
            exclusive,
            multipliers: per_channel(&self.multipliers, 1.0)?,
            offsets: per_channel(&self.offsets, 0.0)?,
        })
    }
}

/// The priors resolved on a puppet's channels.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Priors {
    /// λ₂ (mm² per unit weight²).
    pub l2: f64,
    /// λ₁ (mm² per unit weight).
    pub l1: f64,
    /// λ_s (mm² per unit difference²).
    pub symmetry: f64,
    /// The symmetry pairs.
    pub mirrors: Vec<(usize, usize)>,
    /// Mutually exclusive pairs.
    pub exclusive: Vec<(usize, usize)>,
    /// Per-channel multipliers.
    pub multipliers: Vec<f64>,
    /// Per-channel offsets.
    pub offsets: Vec<f64>,
}

impl Priors {
    /// Whether any prior changes the plain matching solve.
    #[allow(clippy::float_cmp)] // exact defaults: 0 and 1 as written
    pub fn is_none(&self) -> bool {
        self.l2 == 0.0
            && self.l1 == 0.0
            && self.symmetry == 0.0
            && self.exclusive.is_empty()
            && self.multipliers.iter().all(|&m| m == 1.0)
            && self.offsets.iter().all(|&o| o == 0.0)
    }

    /// The quadratic part in the solver's units (½wᵀQw, data ½‖Bw − y‖² in
    /// puppet units): (λ₂ I + λ_s L) / mm², L the pairs' Laplacian.
    pub fn quadratic(&self, d: usize, mm: f64) -> DMatrix<f64> {
        let mut q = DMatrix::identity(d, d) * self.l2;
        for &(a, b) in &self.mirrors {
            q[(a, a)] += self.symmetry;
            q[(b, b)] += self.symmetry;
            q[(a, b)] -= self.symmetry;
            q[(b, a)] -= self.symmetry;
        }
        q / (mm * mm)
    }

    /// The linear part in the solver's units: λ₁ / (2 mm²) per channel.
    pub fn linear(&self, mm: f64) -> f64 {
        self.l1 / (2.0 * mm * mm)
    }

    /// Multipliers and offsets applied to a solution, within its bounds.
    pub fn transform(&self, w: &mut [f64], lo: &[f64], hi: &[f64]) {
        for (c, v) in w.iter_mut().enumerate() {
            *v = (self.multipliers[c] * *v + self.offsets[c]).clamp(lo[c], hi[c]);
        }
    }
}
