//! Dense, face-like training mixtures (next to the paper's FACS one-hot and
//! ROM, §4.1). A real face is dense: ten to thirty channels active at once,
//! most of them weakly, a few strongly, left and right mostly together, and
//! never both of two opposing channels (look in and out, jaw left and right).
//! The one-hot and ROM animations show the networks none of that, so they
//! under-read dense motion.
//!
//! Each mixture is built from the puppet's own channel groups:
//! - per region (jaw, brows, lower face, lips, cheeks, lids, gaze), either a
//!   ROM frame's channels of that region, scaled (the actor's own
//!   co-activations), or a few strong channels drawn over the full range;
//! - a background of weak activations on many channels;
//! - mirror pairs (`_L`/`_R`, `Left`/`Right`) set together most of the time,
//!   with a small asymmetry;
//! - opposing pairs (one motion in opposite directions, found on the
//!   puppet's own shapes) never both on: the weaker is zeroed.
//!
//! Mixtures are drawn afresh every training epoch (seeded), so the networks
//! see a new sample of the distribution each time instead of memorising a
//! fixed set. The knobs are the training config's `[dense]` table.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Beta, Distribution, Poisson};
use serde::{Deserialize, Serialize};

use crate::rig::Puppet;

/// The dense sampler's settings (`[dense]` in the training config).
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct DenseConfig {
    /// Fresh mixtures per training epoch (0 turns dense training off).
    pub samples_per_epoch: usize,
    /// Mixtures in the fixed validation set.
    pub validation_samples: usize,
    /// Chance that a region takes a (scaled) ROM frame's channels instead of
    /// drawn ones, when ROMs are given.
    pub rom_share: f64,
    /// Mean number of strongly active channels per region with channels.
    pub strong_per_region: f64,
    /// Largest share of all channels that carry a weak background activation.
    pub background_share: f64,
    /// Largest background activation.
    pub background_level: f64,
    /// Chance that a mirror pair moves together.
    pub symmetric: f64,
    /// Relative left/right difference of a symmetric pair (standard deviation).
    pub asymmetry: f64,
}

impl Default for DenseConfig {
    fn default() -> Self {
        DenseConfig {
            samples_per_epoch: 4000,
            validation_samples: 600,
            rom_share: 0.3,
            strong_per_region: 1.0,
            background_share: 0.7,
            background_level: 0.6,
            symmetric: 0.75,
            asymmetry: 0.08,
        }
    }
}

impl DenseConfig {
    /// Checks every knob's range.
    pub fn validate(&self) -> anyhow::Result<()> {
        let unit = |v: f64| (0.0..=1.0).contains(&v);
        if !(unit(self.rom_share)
            && unit(self.background_share)
            && unit(self.background_level)
            && unit(self.symmetric))
        {
            anyhow::bail!("dense: rom_share, background_share, background_level and symmetric must be in [0, 1]");
        }
        if !(self.strong_per_region.is_finite()
            && (0.0..=20.0).contains(&self.strong_per_region)
            && self.asymmetry.is_finite()
            && (0.0..=1.0).contains(&self.asymmetry))
        {
            anyhow::bail!("dense: strong_per_region must be in [0, 20] and asymmetry in [0, 1]");
        }
        if self.samples_per_epoch > 1_000_000 || self.validation_samples > 1_000_000 {
            anyhow::bail!("dense: at most 1,000,000 samples per epoch");
        }
        Ok(())
    }
}

/// The channel groups of a puppet the sampler draws from.
#[derive(Debug, Clone)]
pub struct ChannelGroups {
    /// Channel indices per region (regions without channels left out).
    pub regions: Vec<Vec<usize>>,
    /// Mirror pairs (a, b), a < b.
    pub mirrors: Vec<(usize, usize)>,
    /// Opposing pairs (a, b), a < b: never both active.
    pub opposing: Vec<(usize, usize)>,
}

/// The name of a channel's mirror partner (`eyeBlink_L` → `eyeBlink_R`,
/// `mouthSmileLeft` → `mouthSmileRight`), if the name says it has one.
pub fn mirror_name(name: &str) -> Option<String> {
    for (a, b) in [
        ("_L", "_R"),
        ("_R", "_L"),
        ("_l", "_r"),
        ("_r", "_l"),
        ("Left", "Right"),
        ("Right", "Left"),
    ] {
        if let Some(stem) = name.strip_suffix(a) {
            return Some(format!("{stem}{b}"));
        }
    }
    None
}

/// The mirror pairs (a, b), a < b, among channel names (by [`mirror_name`]).
pub fn mirror_pairs(names: &[String]) -> Vec<(usize, usize)> {
    names
        .iter()
        .enumerate()
        .filter_map(|(a, n)| {
            let m = mirror_name(n)?;
            let b = names.iter().position(|x| *x == m)?;
            (a < b).then_some((a, b))
        })
        .collect()
}

impl ChannelGroups {
    /// The groups of a marker-restricted puppet, with its channels' regions.
    pub fn of(marker_puppet: &Puppet, regions: Vec<Vec<usize>>) -> ChannelGroups {
        ChannelGroups {
            regions,
            mirrors: mirror_pairs(&marker_puppet.channel_names()),
            opposing: opposing_pairs(marker_puppet),
        }
    }
}

/// Channel pairs whose marker motions point against each other (cosine of
/// their displacement fields below −0.5): look in and out, jaw left and
/// right, and shapes that undo each other. (A stricter rule, −0.9 and
/// similar sizes, kept counteracting pairs such as jawOpen/mouthClose
/// together and validated worse: VAL MAE 0.0406 against 0.0367.)
pub fn opposing_pairs(marker_puppet: &Puppet) -> Vec<(usize, usize)> {
    let d = marker_puppet.channels.len();
    let rest: Vec<f64> = marker_puppet.rest.iter().flatten().copied().collect();
    let fields: Vec<Vec<f64>> = (0..d)
        .map(|c| {
            let mut w = vec![0.0; d];
            w[c] = 1.0;
            let g: Vec<f64> = marker_puppet.evaluate(&w).into_iter().flatten().collect();
            g.iter().zip(&rest).map(|(a, b)| a - b).collect()
        })
        .collect();
    let norm: Vec<f64> = fields
        .iter()
        .map(|f| f.iter().map(|x| x * x).sum::<f64>().sqrt())
        .collect();
    let mut out = Vec::new();
    for a in 0..d {
        for b in a + 1..d {
            if norm[a] > 0.0 && norm[b] > 0.0 {
                let dot: f64 = fields[a].iter().zip(&fields[b]).map(|(x, y)| x * y).sum();
                if dot / (norm[a] * norm[b]) < -0.5 {
                    out.push((a, b));
                }
            }
        }
    }
    out
}

/// Draws `n` dense mixtures; `roms` are ROM frames (full weight vectors) a
/// region may borrow its channels from. Deterministic for a seed.
pub fn sample(
    groups: &ChannelGroups,
    channels: usize,
    roms: &[Vec<f64>],
    cfg: &DenseConfig,
    n: usize,
    seed: u64,
) -> Vec<Vec<f64>> {
    (0..n)
        .map(|i| {
            let mut rng =
                ChaCha8Rng::seed_from_u64(seed ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
            one(groups, channels, roms, cfg, &mut rng)
        })
        .collect()
}

fn one(
    groups: &ChannelGroups,
    d: usize,
    roms: &[Vec<f64>],
    cfg: &DenseConfig,
    rng: &mut ChaCha8Rng,
) -> Vec<f64> {
    let mut w = vec![0.0; d];
    // Weak background activations on a random share of the channels.
    let share = rng.random::<f64>() * cfg.background_share;
    let weak = Beta::new(1.0, 4.0).expect("valid beta");
    for v in w.iter_mut() {
        if rng.random::<f64>() < share {
            *v = cfg.background_level * weak.sample(rng);
        }
    }
    for region in &groups.regions {
        if !roms.is_empty() && rng.random::<f64>() < cfg.rom_share {
            // A ROM frame's co-activation of this region, scaled.
            let frame = &roms[rng.random_range(0..roms.len())];
            let scale = rng.random_range(0.6..1.25);
            for &c in region {
                w[c] = w[c].max(frame[c] * scale);
            }
            continue;
        }
        let mean = cfg.strong_per_region * (region.len() as f64 / 4.0).sqrt();
        let k = if mean > 0.0 {
            Poisson::new(mean)
                .map(|p| p.sample(rng) as usize)
                .unwrap_or(0)
        } else {
            0
        };
        for _ in 0..k.min(region.len()) {
            let c = region[rng.random_range(0..region.len())];
            // The full range, leaning high: strong shapes are what one-hots lack in mixture.
            w[c] = rng.random::<f64>().powf(0.7);
        }
    }
    for &(a, b) in &groups.mirrors {
        if rng.random::<f64>() < cfg.symmetric {
            let v = if rng.random::<bool>() {
                w[a].max(w[b])
            } else {
                0.5 * (w[a] + w[b])
            };
            let e: f64 = rand_distr::StandardNormal.sample(rng);
            let asym = cfg.asymmetry * e;
            w[a] = v * (1.0 + asym);
            w[b] = v * (1.0 - asym);
        }
    }
    for &(a, b) in &groups.opposing {
        if w[a] >= w[b] {
            w[b] = 0.0;
        } else {
            w[a] = 0.0;
        }
    }
    for v in w.iter_mut() {
        *v = v.clamp(0.0, 1.0);
    }
    w
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mirror_names() {
        assert_eq!(mirror_name("eyeBlink_L").as_deref(), Some("eyeBlink_R"));
        assert_eq!(
            mirror_name("mouthSmileRight").as_deref(),
            Some("mouthSmileLeft")
        );
        assert_eq!(mirror_name("jawOpen"), None);
    }

    #[test]
    fn mixtures_are_dense_bounded_paired_and_seeded() {
        // Six channels: 0/1 a mirror pair, 2/3 opposing, 4 and 5 alone.
        let groups = ChannelGroups {
            regions: vec![vec![0, 1], vec![2, 3], vec![4, 5]],
            mirrors: vec![(0, 1)],
            opposing: vec![(2, 3)],
        };
        let cfg = DenseConfig {
            symmetric: 1.0,
            asymmetry: 0.0,
            ..Default::default()
        };
        let a = sample(&groups, 6, &[], &cfg, 500, 3);
        assert_eq!(a, sample(&groups, 6, &[], &cfg, 500, 3));
        assert_ne!(a, sample(&groups, 6, &[], &cfg, 500, 4));
        let mut active = 0.0;
        for w in &a {
            assert!(w.iter().all(|v| (0.0..=1.0).contains(v)));
            assert!(
                (w[0] - w[1]).abs() < 1e-12,
                "a symmetric pair moves together"
            );
            assert!(
                w[2] == 0.0 || w[3] == 0.0,
                "opposing channels never both on"
            );
            active += w.iter().filter(|&&v| v > 0.02).count() as f64;
        }
        assert!(active / 500.0 > 1.5, "dense: {}", active / 500.0);
        // Strong activations reach the top of the range.
        assert!(a.iter().any(|w| w[4] > 0.9));
    }
}
