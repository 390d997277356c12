//! The training config (`fdls train --config CFG.toml`). Every field has a
//! default; a config file sets only what it changes. The whole config is
//! recorded in the model's manifest.

use std::path::Path;

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use super::regions::RegionOverrides;
use crate::dataset::dense::DenseConfig;
use crate::dataset::salient::SalientConfig;

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
/// The training config (see the module doc and the README).
pub struct TrainConfig {
    /// Hidden width of every region network. 96 (two of the CPU kernel's
    /// 48-column panels) generalised better than 192 on real-like
    /// performances (three seeds, two sets of variants) at half the
    /// training time; 64 was worse again.
    pub hidden: usize,
    /// Residual blocks per network.
    pub blocks: usize,
    /// Most epochs; early stopping usually ends sooner.
    pub max_epochs: usize,
    /// Epochs without a better validation loss before stopping.
    pub patience: usize,
    /// Samples per minibatch.
    pub batch_size: usize,
    /// AdamW's peak learning rate (cosine-decayed).
    pub learning_rate: f64,
    /// AdamW's weight decay.
    pub weight_decay: f64,
    /// Share of the (salient) samples held out for validation.
    pub validation_fraction: f64,
    /// Noisy copies of every training sample per epoch (§4.1 oversampling).
    pub oversample: usize,
    /// Marker jitter σ for augmentation, millimetres, when no noise file is given.
    pub noise_mm: f64,
    /// A noise model from `fdls noise` (per-marker σ), overriding `noise_mm`.
    pub noise_file: Option<String>,
    /// Random rigid offset of the whole marker set per noisy copy, millimetres
    /// (residual stabilisation error).
    pub offset_mm: f64,
    /// Random scale of each training pose's expression (actors reach their
    /// shapes more or less strongly than the puppet): ±this fraction.
    pub strength_jitter: f64,
    /// Noise-conditioned networks: each noisy copy's jitter is the noise
    /// model's σ times a scale s drawn log-uniform in [1, this], and every
    /// network also reads ln s, so that one model serves shots tracked up to
    /// this many times noisier than its noise model (`fdls solve` gives the
    /// networks the shot's own jitter). 1: off (the networks read no scale).
    #[serde(skip_serializing_if = "is_one")]
    pub noise_scale_max: f64,
    /// Frames per channel of the FACS one-hot ramp.
    pub facs_steps: usize,
    /// Most markers a region's features see (pairwise features grow as n²).
    pub max_markers_per_region: usize,
    /// Salient sample selection.
    pub salient: SalientConfig,
    /// Region membership overrides.
    pub regions: RegionOverrides,
    /// Dense face-like mixtures drawn afresh every epoch (`dataset::dense`).
    pub dense: DenseConfig,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            hidden: 96,
            blocks: 2,
            max_epochs: 60,
            patience: 8,
            batch_size: 256,
            learning_rate: 2e-3,
            weight_decay: 1e-4,
            validation_fraction: 0.1,
            oversample: 4,
            noise_mm: 0.6,
            noise_file: None,
            offset_mm: 0.3,
            strength_jitter: 0.15,
            noise_scale_max: 1.0,
            facs_steps: 10,
            max_markers_per_region: 28,
            salient: SalientConfig::default(),
            regions: RegionOverrides::default(),
            dense: DenseConfig::default(),
        }
    }
}

/// Left out of the manifest at its default, so that a model trained without
/// it is the same file as before the setting existed.
#[allow(clippy::float_cmp, clippy::trivially_copy_pass_by_ref)] // serde passes a reference; 1 exactly as written
fn is_one(v: &f64) -> bool {
    *v == 1.0
}

impl TrainConfig {
    /// The networks' extra inputs beyond their graph features: ln s, the
    /// noise scale, where the networks are noise-conditioned.
    pub fn noise_inputs(&self) -> usize {
        usize::from(self.noise_scale_max > 1.0)
    }

    /// Reads and checks a config file.
    pub fn load(path: &Path) -> Result<TrainConfig> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("{}: cannot read", path.display()))?;
        let cfg: TrainConfig = toml::from_str(&text)
            .with_context(|| format!("{}: not a valid fdls training config", path.display()))?;
        cfg.validate()
            .with_context(|| format!("{}", path.display()))?;
        Ok(cfg)
    }

    /// Checks every setting's range.
    pub fn validate(&self) -> Result<()> {
        if self.hidden == 0 || self.batch_size == 0 || self.max_epochs == 0 || self.oversample == 0
        {
            bail!("hidden, batch_size, max_epochs and oversample must be positive");
        }
        if !(0.0..0.9).contains(&self.validation_fraction) {
            bail!("validation_fraction must be in [0, 0.9)");
        }
        if !(self.salient.sigma > 0.0 && self.salient.sigma <= 1.0 && self.salient.length_mm > 0.0)
        {
            bail!("salient.sigma must be in (0, 1] and salient.length_mm positive");
        }
        if !(self.learning_rate > 0.0
            && self.noise_mm >= 0.0
            && self.offset_mm >= 0.0
            && self.strength_jitter >= 0.0)
        {
            bail!("learning_rate must be positive; noise_mm, offset_mm and strength_jitter non-negative");
        }
        if !(self.noise_scale_max.is_finite() && (1.0..=10.0).contains(&self.noise_scale_max)) {
            bail!(
                "noise_scale_max = {} must be a number in [1, 10]",
                self.noise_scale_max
            );
        }
        self.dense.validate()?;
        if self.max_markers_per_region < 2 {
            bail!("max_markers_per_region must be at least 2");
        }
        self.check_upper_bounds()
    }

    /// Upper bounds, checked before anything is allocated: a slip of the
    /// keyboard (`hidden = 100000000`) is an error naming the setting, not
    /// an abort for want of 186 GB.
    fn check_upper_bounds(&self) -> Result<()> {
        let sizes = [
            ("hidden", self.hidden, 16_384),
            ("blocks", self.blocks, 64),
            ("batch_size", self.batch_size, 1 << 20),
            ("max_epochs", self.max_epochs, 100_000),
            ("oversample", self.oversample, 1_000),
            ("facs_steps", self.facs_steps, 10_000),
            ("max_markers_per_region", self.max_markers_per_region, 512),
        ];
        for (name, v, most) in sizes {
            if v > most {
                bail!("{name} = {v} is beyond the most fdls trains with ({most})");
            }
        }
        let rates = [
            ("learning_rate", self.learning_rate, 1.0),
            ("weight_decay", self.weight_decay, 1.0),
            ("noise_mm", self.noise_mm, 100.0),
            ("offset_mm", self.offset_mm, 100.0),
            ("strength_jitter", self.strength_jitter, 1.0),
        ];
        for (name, v, most) in rates {
            if !(v.is_finite() && (0.0..=most).contains(&v)) {
                bail!("{name} = {v} must be a number in [0, {most}]");
            }
        }
        // Seven networks' weights with their gradients and AdamW's two
        // moments, f32: refuse what no machine holds.
        let h = self.hidden as f64;
        let bytes = 7.0 * (2.0 * self.blocks as f64 * h * h + 4096.0 * h) * 4.0 * 4.0;
        if bytes > 64e9 {
            bail!(
                "hidden = {} with blocks = {} needs about {:.0} GB for the networks alone; make them smaller",
                self.hidden,
                self.blocks,
                bytes / 1e9
            );
        }
        Ok(())
    }
}
