//! Retargeting: solved weights onto another puppet's SkelAnimation through
//! a channel map (`MAP.toml`, documented in the README).
//!
//! Each `[[map]]` entry sends one source channel to one or more target
//! channels as `clamp(multiplier · w + offset)`. Several entries reaching the
//! same target add up (then the target's clamp applies). With
//! `passthrough = true`, source channels the map does not mention copy to a
//! target channel of the same name. Target channels nothing drives are 0, so
//! the written arrays are complete.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{bail, Context, Result};
use serde::Deserialize;

use crate::rig::animation::WeightAnimation;

#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
/// One target channel or several.
pub enum Targets {
    /// One target.
    One(String),
    /// Several targets.
    Many(Vec<String>),
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
/// One `[[map]]` entry.
pub struct MapEntry {
    /// The source channel.
    pub from: String,
    /// The target channel(s).
    pub to: Targets,
    #[serde(default = "one")]
    /// Scale (default 1).
    pub multiplier: f64,
    #[serde(default)]
    /// Offset added after scaling (default 0).
    pub offset: f64,
    /// `[lo, hi]`; default `[0, 1]`.
    pub clamp: Option<[f64; 2]>,
}

fn one() -> f64 {
    1.0
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
/// A retarget channel map (`MAP.toml`).
pub struct ChannelMap {
    #[serde(default)]
    /// Copy unmapped source channels to same-named targets.
    pub passthrough: bool,
    #[serde(default)]
    /// The entries.
    pub map: Vec<MapEntry>,
}

/// One resolved route: source index → target index.
#[derive(Debug, Clone)]
struct Route {
    from: usize,
    to: usize,
    multiplier: f64,
    offset: f64,
}

impl ChannelMap {
    /// Reads and checks a map file.
    pub fn read(path: &Path) -> Result<ChannelMap> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("{}: cannot read", path.display()))?;
        let m: ChannelMap = toml::from_str(&text)
            .with_context(|| format!("{}: not a channel map", path.display()))?;
        for e in &m.map {
            let finite = e.multiplier.is_finite()
                && e.offset.is_finite()
                && e.clamp
                    .is_none_or(|c| c[0].is_finite() && c[1].is_finite() && c[0] <= c[1]);
            if !finite {
                bail!(
                    "{}: entry from {:?}: multiplier, offset and clamp must be finite, clamp as [lo, hi]",
                    path.display(),
                    e.from
                );
            }
        }
        Ok(m)
    }

    /// Maps `source` onto the target channels; errors name the map file.
    pub fn apply(
        &self,
        source: &WeightAnimation,
        target_anim: &str,
        target_channels: &[String],
        file: &Path,
    ) -> Result<WeightAnimation> {
        let f = file.display();
        let tindex = |name: &str| {
            target_channels
                .iter()
                .position(|c| c == name)
                .with_context(|| format!("{f}: {name:?} is not a channel of the target puppet"))
        };
        let mut routes = Vec::new();
        let mut clamps: BTreeMap<usize, [f64; 2]> = BTreeMap::new();
        let mut mapped = vec![false; source.channels.len()];
        for e in &self.map {
            let from = source
                .channel_index(&e.from)
                .with_context(|| format!("{f}: {:?} is not a channel of the solve", e.from))?;
            mapped[from] = true;
            let to: Vec<&String> = match &e.to {
                Targets::One(t) => vec![t],
                Targets::Many(v) => v.iter().collect(),
            };
            if to.is_empty() {
                bail!("{f}: entry from {:?} maps to no channel", e.from);
            }
            for t in to {
                let ti = tindex(t)?;
                let c = e.clamp.unwrap_or([0.0, 1.0]);
                if let Some(prev) = clamps.insert(ti, c) {
                    #[allow(clippy::float_cmp)] // the same numbers typed twice, or not
                    if prev != c {
                        bail!("{f}: target {t:?} is given two different clamps");
                    }
                }
                routes.push(Route {
                    from,
                    to: ti,
                    multiplier: e.multiplier,
                    offset: e.offset,
                });
            }
        }
        if self.passthrough {
            for (i, name) in source.channels.iter().enumerate() {
                if mapped[i] {
                    continue;
                }
                if let Some(ti) = target_channels.iter().position(|c| c == name) {
                    clamps.entry(ti).or_insert([0.0, 1.0]);
                    routes.push(Route {
                        from: i,
                        to: ti,
                        multiplier: 1.0,
                        offset: 0.0,
                    });
                }
            }
        }
        if routes.is_empty() {
            bail!("{f}: the map drives no channel of the target puppet");
        }
        let weights = source
            .weights
            .iter()
            .map(|w| {
                let mut out = vec![0.0; target_channels.len()];
                for r in &routes {
                    out[r.to] += r.multiplier * w[r.from] + r.offset;
                }
                for (&t, c) in &clamps {
                    out[t] = out[t].clamp(c[0], c[1]);
                }
                out
            })
            .collect();
        Ok(WeightAnimation {
            anim_path: target_anim.to_string(),
            channels: target_channels.to_vec(),
            frames: source.frames.clone(),
            weights,
        })
    }
}

#[cfg(test)]
#[allow(clippy::float_cmp)] // exact by construction
mod tests {
    use super::*;

    fn anim(ch: &[&str], w: Vec<Vec<f64>>) -> WeightAnimation {
        WeightAnimation {
            anim_path: "/A".into(),
            channels: ch.iter().map(|s| s.to_string()).collect(),
            frames: (0..w.len()).map(|f| f as f64).collect(),
            weights: w,
        }
    }

    #[test]
    fn rename_scale_offset_clamp_one_to_many_and_sums() {
        let m: ChannelMap = toml::from_str(
            r#"
            passthrough = true
            [[map]]
            from = "jawOpen"
            to = "jaw_open"
            multiplier = 2.0
            [[map]]
            from = "smileL"
            to = ["smile", "cheekL"]
            multiplier = 0.5
            offset = 0.1
            [[map]]
            from = "smileR"
            to = "smile"
            multiplier = 0.5
            "#,
        )
        .unwrap();
        let src = anim(
            &["jawOpen", "smileL", "smileR", "blink"],
            vec![vec![0.7, 0.4, 0.6, 0.3]],
        );
        let tgt: Vec<String> = ["jaw_open", "smile", "cheekL", "blink", "unused"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        let out = m.apply(&src, "/B", &tgt, Path::new("m.toml")).unwrap();
        let w = &out.weights[0];
        assert_eq!(w[0], 1.0); // 1.4 clamped
        assert!((w[1] - (0.2 + 0.1 + 0.3)).abs() < 1e-12); // two entries add up
        assert!((w[2] - 0.3).abs() < 1e-12);
        assert_eq!(w[3], 0.3); // passthrough
        assert_eq!(w[4], 0.0);
        let bad: ChannelMap = toml::from_str("[[map]]\nfrom = \"jawOpen\"\nto = \"nope\"").unwrap();
        let e = bad
            .apply(&src, "/B", &tgt, Path::new("m.toml"))
            .unwrap_err();
        assert!(format!("{e:#}").contains("m.toml") && format!("{e:#}").contains("nope"));
    }
}
