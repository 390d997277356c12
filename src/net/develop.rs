//! The development stage end to end (paper Fig. 2, left): read the puppet,
//! neutral markers, ROMs and baked pairs; synthesise the training set; select
//! salient samples; split off validation; train; write the model directory.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::config::TrainConfig;
use super::regions::{self, Region};
use super::{rig_fingerprint, train, Manifest, Model, RegionManifest, MODEL_FORMAT};
use crate::dataset::{self, noise::NoiseModel, salient, Source, TrainingSet};
use crate::provenance::file_hash;
use crate::rig::markers::{read_neutral_markers, MarkerSet};
use crate::rig::read::read_puppet;

#[derive(Debug, Clone, Default)]
pub struct TrainRequest {
    pub puppet: PathBuf,
    pub markers: PathBuf,
    pub roms: Vec<PathBuf>,
    /// (marker track, weights layer) pairs baked in the DCC.
    pub baked: Vec<(PathBuf, PathBuf)>,
    /// Skip the FACS one-hot animation (e.g. baked pairs only).
    pub no_facs: bool,
    pub config: Option<PathBuf>,
    pub seed: u64,
    pub out: PathBuf,
    pub progress: bool,
}

pub struct TrainReport {
    pub model: Model,
    pub seconds: f64,
    pub samples_total: usize,
    pub samples_salient: usize,
}

/// The puppet's jaw channels, in the paper's order where named so.
pub fn jaw_channels(names: &[String]) -> Vec<usize> {
    (0..names.len())
        .filter(|&i| regions::region_by_name(&names[i]) == Some(Region::Jaw))
        .collect()
}

/// The training config a request names, or the default one.
fn config_of(req: &TrainRequest) -> Result<TrainConfig> {
    match &req.config {
        Some(p) => TrainConfig::load(p),
        None => Ok(TrainConfig::default()),
    }
}

/// Why the model at `req.out` is not the one `req` would train (None: it is):
/// a missing model, another fdls version, seed or config, or an input whose
/// content changed. Used by `fdls train --skip-if-current` on the farm.
pub fn stale_reason(req: &TrainRequest) -> Result<Option<String>> {
    let path = req.out.join("manifest.json");
    let Ok(text) = std::fs::read_to_string(&path) else {
        return Ok(Some("no model yet".into()));
    };
    let Ok(m) = serde_json::from_str::<Manifest>(&text) else {
        return Ok(Some(format!(
            "{} is not a readable model manifest",
            path.display()
        )));
    };
    if !req.out.join("model.safetensors").exists() {
        return Ok(Some("the model weights are missing".into()));
    }
    if m.fdls_version != env!("CARGO_PKG_VERSION") {
        return Ok(Some(format!("trained by fdls {}", m.fdls_version)));
    }
    if m.seed != req.seed {
        return Ok(Some(format!("trained with seed {}", m.seed)));
    }
    let cfg = config_of(req)?;
    if serde_json::to_value(&cfg)? != serde_json::to_value(&m.config)? {
        return Ok(Some("the training config changed".into()));
    }
    let mut want = vec![
        ("puppet".to_string(), file_hash(&req.puppet)?),
        ("markers".to_string(), file_hash(&req.markers)?),
    ];
    for r in &req.roms {
        want.push(("rom".into(), file_hash(r)?));
    }
    for (t, w) in &req.baked {
        want.push((
            "baked-markers".into(),
            crate::capture::read_track(t)?.content_hash,
        ));
        want.push(("baked-weights".into(), file_hash(w)?));
    }
    let have: Vec<(String, String)> = m
        .inputs
        .iter()
        .map(|(r, _, h)| (r.clone(), h.clone()))
        .collect();
    if have != want {
        let changed: Vec<&str> = want
            .iter()
            .enumerate()
            .filter(|(i, w)| have.get(*i) != Some(*w))
            .map(|(_, w)| w.0.as_str())
            .collect();
        return Ok(Some(format!(
            "inputs changed ({})",
            if changed.is_empty() {
                "fewer inputs".to_string()
            } else {
                changed.join(", ")
            }
        )));
    }
    Ok(None)
}

pub fn train_model(req: &TrainRequest) -> Result<TrainReport> {
    let t0 = Instant::now();
    // Fail before minutes of training, not after.
    crate::atomic::check_overwritable_json(&req.out.join("manifest.json"), "rig_fingerprint")?;
    let cfg = config_of(req)?;
    let puppet = read_puppet(&req.puppet)?;
    let neutral = read_neutral_markers(&req.markers)?;
    let markers = MarkerSet::attach(&puppet, &neutral)?;
    let mp = markers.restrict(&puppet);
    let mm = puppet.units.meters_per_unit * 1000.0;

    let mut set = TrainingSet::default();
    let mut inputs = vec![
        (
            "puppet".to_string(),
            req.puppet.display().to_string(),
            puppet.content_hash.clone(),
        ),
        (
            "markers".to_string(),
            req.markers.display().to_string(),
            neutral.content_hash.clone(),
        ),
    ];
    if !req.no_facs {
        set.add_from_puppet(
            &mp,
            dataset::facs_one_hot(&mp, cfg.facs_steps),
            Source::FacsOneHot,
        );
    }
    for rom in &req.roms {
        let w = dataset::rom_weights(&mp, rom)?;
        log::info!("ROM {}: {} frames", rom.display(), w.len());
        set.add_from_puppet(&mp, w, Source::Rom);
        inputs.push(("rom".into(), rom.display().to_string(), file_hash(rom)?));
    }
    for (track, weights) in &req.baked {
        let t = crate::capture::read_track(track)?;
        let n = dataset::add_baked(&mut set, &mp, &markers, &t, weights)?;
        log::info!(
            "baked pairs {} + {}: {n} frames",
            track.display(),
            weights.display()
        );
        inputs.push((
            "baked-markers".into(),
            track.display().to_string(),
            t.content_hash.clone(),
        ));
        inputs.push((
            "baked-weights".into(),
            weights.display().to_string(),
            file_hash(weights)?,
        ));
    }
    if set.is_empty() {
        bail!("no training data: give --rom, --baked, or leave the FACS one-hot animation on");
    }
    let total = set.len();
    let kept = salient::select(&set, &cfg.salient, mm);
    log::info!(
        "salient selection (sigma {}, length {} mm): kept {} of {} samples ({:.0}%)",
        cfg.salient.sigma,
        cfg.salient.length_mm,
        kept.len(),
        total,
        100.0 * kept.len() as f64 / total as f64
    );
    let mut order = kept.clone();
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(req.seed));
    let n_val = ((order.len() as f64) * cfg.validation_fraction).round() as usize;
    let (val_idx, train_idx) = order.split_at(n_val.min(order.len().saturating_sub(1)));
    let mut train_idx = train_idx.to_vec();
    train_idx.sort_unstable();
    let mut val_idx = val_idx.to_vec();
    val_idx.sort_unstable();
    let train_set = set.keep(&train_idx);
    let val_set = if val_idx.is_empty() {
        set.keep(&train_idx[..1])
    } else {
        set.keep(&val_idx)
    };

    let noise = match &cfg.noise_file {
        Some(f) => {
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
            NoiseModel::load(&p)?
        }
        None => NoiseModel::uniform(&markers.names, cfg.noise_mm),
    };
    let membership = regions::infer(
        &mp,
        &markers.names,
        &cfg.regions,
        cfg.max_markers_per_region,
    )?;
    let jaw = jaw_channels(&mp.channel_names());
    let neutral_pose: Vec<[f32; 3]> = mp
        .rest
        .iter()
        .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32])
        .collect();
    let inp = train::TrainInputs {
        marker_puppet: if req.baked.is_empty() {
            Some(&mp)
        } else {
            None
        },
        neutral: neutral_pose,
        train: train_set,
        validation: val_set,
        membership: membership.clone(),
        sigmas: noise.sigmas(&markers.names, mm),
        mm_per_unit: mm,
        jaw_channels: jaw.clone(),
    };
    let regions = train::train(&inp, &cfg, req.seed, req.progress)?;
    let names = mp.channel_names();
    let manifest = Manifest {
        fdls_version: env!("CARGO_PKG_VERSION").to_string(),
        format: MODEL_FORMAT,
        rig_fingerprint: rig_fingerprint(&mp, &markers.names),
        channels: names.clone(),
        markers: markers.names.clone(),
        jaw_channels: jaw.iter().map(|&i| names[i].clone()).collect(),
        meters_per_unit: puppet.units.meters_per_unit,
        inputs,
        seed: req.seed,
        config: cfg.clone(),
        samples: serde_json::json!({
            "total": total,
            "salient": kept.len(),
            "train": inp.train.len(),
            "validation": inp.validation.len(),
            "facs_one_hot": set.count(Source::FacsOneHot),
            "rom": set.count(Source::Rom),
            "baked": set.count(Source::Baked),
            "noise": noise.source,
        }),
        regions: regions
            .iter()
            .map(|r| RegionManifest {
                region: r.region,
                markers: r
                    .spec
                    .markers
                    .iter()
                    .map(|&m| markers.names[m].clone())
                    .collect(),
                channels: r.channels.iter().map(|&c| names[c].clone()).collect(),
                shape: r.net.shape,
                best_epoch: r.best_epoch,
                curve: r.curve.clone(),
            })
            .collect(),
    };
    let model = Model { manifest, regions };
    model
        .save(&req.out)
        .with_context(|| format!("{}: writing the model", req.out.display()))?;
    Ok(TrainReport {
        model,
        seconds: t0.elapsed().as_secs_f64(),
        samples_total: total,
        samples_salient: kept.len(),
    })
}
