//! `fdls train`: the development stage end to end (paper Fig. 2, left). Reads
//! the puppet, neutral markers, ROMs and baked pairs, synthesises the
//! training set from the puppet itself (§4.1), trains the region networks
//! (`net::develop`) and writes the model directory.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use serde::Serialize;

use crate::base::progress;
use crate::dataset::{self, noise::NoiseModel, Source, TrainingSet};
use crate::net::config::TrainConfig;
use crate::net::develop::{develop, Development};
use crate::net::{Manifest, Model};
use crate::provenance::{self, file_hash, Input, Role};
use crate::rig::markers::{read_neutral_markers, MarkerSet};
use crate::rig::read::read_puppet;

/// What to train on, and where the model goes (also the flags of `fdls train`).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct TrainRequest {
    /// The UsdSkel puppet.
    #[arg(long)]
    pub puppet: PathBuf,
    /// The neutral markers (a Points prim with `markerNames`).
    #[arg(long)]
    pub markers: PathBuf,
    /// ROM animation layers (SkelAnimation blendShapeWeights time samples); repeatable.
    #[arg(long = "rom")]
    pub roms: Vec<PathBuf>,
    /// Baked training pairs from the DCC, TRACK=WEIGHTS (a marker track and the weights
    /// layer that drove it); repeatable. fdls then never evaluates the puppet for them.
    #[arg(long, value_parser = baked_pair)]
    pub baked: Vec<(PathBuf, PathBuf)>,
    /// Leave out the FACS one-hot animation.
    #[arg(long)]
    pub no_facs: bool,
    /// Training config (TOML); see README.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The seed of everything random.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Model directory to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Do nothing when the model directory already holds a model trained on these
    /// inputs (content hashes), config, seed and fdls version.
    #[arg(long)]
    pub skip_if_current: bool,
    /// Where the networks train: cpu, or `cuda[:N]` (a build with the `cuda` feature).
    #[arg(long, default_value = "cpu")]
    pub device: crate::net::device::ComputeDevice,
}

/// A baked pair as given on the command line, `TRACK=WEIGHTS`.
pub fn baked_pair(pair: &str) -> Result<(PathBuf, PathBuf)> {
    pair.split_once('=')
        .map(|(t, w)| (PathBuf::from(t), PathBuf::from(w)))
        .with_context(|| format!("--baked {pair:?}: expected TRACK=WEIGHTS"))
}

/// What `fdls train` did.
#[derive(Debug, Clone, Serialize)]
pub struct TrainOutcome {
    /// The model directory.
    pub model: PathBuf,
    /// Why it was (re)trained; None when it was current and left alone.
    pub trained_because: Option<String>,
    /// Region networks in the model.
    pub regions: usize,
    /// Training samples before salient selection.
    pub samples_total: usize,
    /// Samples kept by salient selection.
    pub samples_salient: usize,
    /// Wall-clock seconds of the whole training.
    pub seconds: f64,
    /// The channels the new model reads under half alone at half a weight,
    /// with what it reads (`fdls rig coverage --model`; none when not retrained).
    pub read_short: Vec<ShortRead>,
}

/// A channel a model reads short alone.
#[derive(Debug, Clone, Serialize)]
pub struct ShortRead {
    /// The channel.
    pub name: String,
    /// What the default refinement reads of it alone at `level`.
    pub read: f64,
    /// The level it was set to.
    pub level: f64,
}

/// A trained and saved model, with what its training did.
pub struct Trained {
    /// The model.
    pub model: Model,
    /// Training samples before salient selection.
    pub samples_total: usize,
    /// Samples kept by salient selection.
    pub samples_salient: usize,
    /// Wall-clock seconds of the training.
    pub seconds: f64,
    /// The channels it reads short alone.
    pub read_short: Vec<ShortRead>,
}

impl std::fmt::Display for TrainOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.trained_because {
            None => write!(
                f,
                "fdls: {} is current (same inputs, config, seed and fdls version): not retrained",
                self.model.display()
            ),
            Some(_) => {
                write!(
                    f,
                    "fdls: trained {} region networks on {} samples ({} salient) in {:.1} s -> {}",
                    self.regions,
                    self.samples_total,
                    self.samples_salient,
                    self.seconds,
                    self.model.display()
                )?;
                if let Some(first) = self.read_short.first() {
                    let short: Vec<String> = self
                        .read_short
                        .iter()
                        .map(|c| format!("{} {:.2}", c.name, c.read))
                        .collect();
                    write!(
                        f,
                        "\nfdls: alone at {}, it reads these under half: {} (`fdls rig coverage --model` has every channel)",
                        first.level,
                        short.join(", ")
                    )?;
                }
                Ok(())
            }
        }
    }
}

impl super::Outcome for TrainOutcome {}

/// The training config a request names, or the default one.
fn config_of(req: &TrainRequest) -> Result<TrainConfig> {
    match &req.config {
        Some(p) => TrainConfig::load(p),
        None => Ok(TrainConfig::default()),
    }
}

/// The inputs a model of `req` records, with their content hashes.
fn input_hashes(req: &TrainRequest) -> Result<Vec<(Role, String)>> {
    let mut want = vec![
        (Role::Puppet, file_hash(&req.puppet)?),
        (Role::Markers, file_hash(&req.markers)?),
    ];
    for r in &req.roms {
        want.push((Role::Rom, file_hash(r)?));
    }
    for (t, w) in &req.baked {
        want.push((
            Role::BakedMarkers,
            crate::capture::read_track(t)?.content_hash,
        ));
        want.push((Role::BakedWeights, file_hash(w)?));
    }
    Ok(want)
}

/// Why the model at `req.out` is not the one `req` would train (None: it is):
/// a missing model, another fdls version, seed or config, or an input whose
/// content changed. Used by `fdls train --skip-if-current` on the farm.
pub fn stale_reason(req: &TrainRequest) -> Result<Option<String>> {
    let Ok(m) = Manifest::read(&req.out) else {
        return Ok(Some("no model yet".into()));
    };
    let weights = req.out.join("model.safetensors");
    let Ok(bytes) = std::fs::read(&weights) else {
        return Ok(Some("the model weights are missing".into()));
    };
    if crate::net::check_weights(&m, &bytes, &weights).is_err() {
        return Ok(Some("the weights do not match the manifest".into()));
    }
    if m.fdls_version != env!("CARGO_PKG_VERSION") {
        return Ok(Some(format!("trained by fdls {}", m.fdls_version)));
    }
    if m.seed != req.seed {
        return Ok(Some(format!("trained with seed {}", m.seed)));
    }
    if serde_json::to_value(config_of(req)?)? != serde_json::to_value(&m.config)? {
        return Ok(Some("the training config changed".into()));
    }
    let want = input_hashes(req)?;
    let have: Vec<(Role, String)> = m
        .inputs
        .iter()
        .map(|i| (i.role.clone(), i.sha256.clone()))
        .collect();
    if have == want {
        return Ok(None);
    }
    let changed: Vec<String> = want
        .iter()
        .enumerate()
        .filter(|(i, w)| have.get(*i) != Some(*w))
        .map(|(_, w)| w.0.key())
        .collect();
    Ok(Some(format!(
        "inputs changed ({})",
        if changed.is_empty() {
            "fewer inputs".to_string()
        } else {
            changed.join(", ")
        }
    )))
}

/// Trains (unless current, with `skip_if_current`) and writes the model.
pub fn run(req: &TrainRequest) -> Result<TrainOutcome> {
    let why = if req.skip_if_current {
        match stale_reason(req)? {
            None => {
                progress::status("model is current: nothing to train");
                progress::fraction(1.0);
                let m = Manifest::read(&req.out)?;
                return Ok(TrainOutcome {
                    model: req.out.clone(),
                    trained_because: None,
                    regions: m.regions.len(),
                    samples_total: 0,
                    samples_salient: 0,
                    seconds: 0.0,
                    read_short: Vec::new(),
                });
            }
            Some(why) => {
                log::info!("training {}: {why}", req.out.display());
                why
            }
        }
    } else {
        "asked to".to_string()
    };
    progress::status(&format!("training {}", req.out.display()));
    let t = train_model(req)?;
    progress::fraction(1.0);
    Ok(TrainOutcome {
        model: req.out.clone(),
        trained_because: Some(why),
        regions: t.model.regions.len(),
        samples_total: t.samples_total,
        samples_salient: t.samples_salient,
        seconds: t.seconds,
        read_short: t.read_short,
    })
}

/// Trains and saves a model, and reads each channel alone with it.
pub fn train_model(req: &TrainRequest) -> Result<Trained> {
    let t0 = Instant::now();
    // Fail before minutes of training, not after.
    provenance::check_overwritable_json(&req.out.join("manifest.json"), "rig_fingerprint")?;
    let device = req.device.open()?;
    let cfg = config_of(req)?;
    let puppet = read_puppet(&req.puppet)?;
    let neutral = read_neutral_markers(&req.markers)?;
    let markers = MarkerSet::attach(&puppet, &neutral)?;
    let mp = markers.restrict(&puppet);
    let mut inputs = vec![
        Input {
            role: Role::Puppet,
            path: req.puppet.clone(),
            sha256: puppet.content_hash.clone(),
        },
        Input {
            role: Role::Markers,
            path: req.markers.clone(),
            sha256: neutral.content_hash.clone(),
        },
    ];
    let set = training_set(req, &cfg, &mp, &markers, &mut inputs)?;
    let noise = noise_model(req, &cfg, &markers.names)?;
    let developed = develop(Development {
        marker_puppet: &mp,
        markers: &markers,
        set: set.0,
        noise,
        puppet_evaluable: req.baked.is_empty(),
        inputs,
        config: cfg,
        seed: req.seed,
        progress: progress::bars(),
        sample_log: set.1,
        device,
    })?;
    developed
        .model
        .save(&req.out)
        .with_context(|| format!("{}: writing the model", req.out.display()))?;
    let seconds = t0.elapsed().as_secs_f64();
    // A fraction of a second beside the training: what a TD would ask next.
    let reads = super::coverage::reads_of(
        &developed.model,
        &req.out,
        &mp,
        (&markers.names, &[]),
        puppet.units.mm_per_unit(),
    )?;
    let level = reads.levels[reads.levels.len() / 2];
    let read_short = reads
        .short()
        .into_iter()
        .map(|(name, read)| ShortRead {
            name: name.to_string(),
            read,
            level,
        })
        .collect();
    Ok(Trained {
        model: developed.model,
        samples_total: developed.samples_total,
        samples_salient: developed.samples_salient,
        seconds,
        read_short,
    })
}

/// The training samples of a request: FACS one-hot, ROMs, dense mixtures and
/// baked pairs, and a log of how they were made. Records the input files.
fn training_set(
    req: &TrainRequest,
    cfg: &TrainConfig,
    mp: &crate::rig::Puppet,
    markers: &MarkerSet,
    inputs: &mut Vec<Input>,
) -> Result<(TrainingSet, serde_json::Map<String, serde_json::Value>)> {
    let mut set = TrainingSet::default();
    let log = serde_json::Map::new();
    if !req.no_facs {
        set.add_from_puppet(
            mp,
            dataset::facs_one_hot(mp, cfg.facs_steps),
            Source::FacsOneHot,
        );
    }
    for rom in &req.roms {
        let w = dataset::rom_weights(mp, rom)?;
        log::info!("ROM {}: {} frames", rom.display(), w.len());
        set.add_from_puppet(mp, w, Source::Rom);
        inputs.push(Input {
            role: Role::Rom,
            path: rom.clone(),
            sha256: file_hash(rom)?,
        });
    }
    for (track, weights) in &req.baked {
        let t = crate::capture::read_track(track)?;
        let n = dataset::add_baked(&mut set, mp, markers, &t, weights)?;
        log::info!(
            "baked pairs {} + {}: {n} frames",
            track.display(),
            weights.display()
        );
        inputs.push(Input {
            role: Role::BakedMarkers,
            path: track.clone(),
            sha256: t.content_hash.clone(),
        });
        inputs.push(Input {
            role: Role::BakedWeights,
            path: weights.clone(),
            sha256: file_hash(weights)?,
        });
    }
    Ok((set, log))
}

/// The augmentation's noise model: the config's noise file (relative to the
/// config), or its uniform `noise_mm`.
fn noise_model(req: &TrainRequest, cfg: &TrainConfig, names: &[String]) -> Result<NoiseModel> {
    let Some(f) = &cfg.noise_file else {
        return Ok(NoiseModel::uniform(names, cfg.noise_mm));
    };
    let p = Path::new(f);
    let p = if p.is_relative() {
        req.config
            .as_ref()
            .and_then(|c| c.parent())
            .unwrap_or(Path::new("."))
            .join(p)
    } else {
        p.to_path_buf()
    };
    NoiseModel::load(&p)
}
