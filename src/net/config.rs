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
    /// Hidden width of every region network.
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
            hidden: 192,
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
            facs_steps: 10,
            max_markers_per_region: 28,
            salient: SalientConfig::default(),
            regions: RegionOverrides::default(),
            dense: DenseConfig::default(),
        }
    }
}

impl TrainConfig {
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
        self.dense.validate()?;
        if self.max_markers_per_region < 2 {
            bail!("max_markers_per_region must be at least 2");
        }
        Ok(())
    }
}
