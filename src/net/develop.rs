//! The development stage's computation (paper Fig. 2, left), on data in
//! memory: salient selection (§4.2), the validation split, region membership,
//! training the seven region networks (§4.4) and the model they make. Reading
//! the puppet, ROMs and baked pairs is `pipeline::train`'s job.

use anyhow::{bail, Result};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::config::TrainConfig;
use super::regions::{self, jaw_channels};
use super::{rig_fingerprint, train, Manifest, Model, RegionManifest, MODEL_FORMAT};
use crate::dataset::dense::ChannelGroups;
use crate::dataset::{noise::NoiseModel, salient, Source, TrainingSet};
use crate::provenance::Input;
use crate::rig::markers::MarkerSet;
use crate::rig::Puppet;

/// Everything training needs, read and synthesised.
pub struct Development<'a> {
    /// The puppet restricted to the markers.
    pub marker_puppet: &'a Puppet,
    /// The neutral markers.
    pub markers: &'a MarkerSet,
    /// The clean training samples (FACS one-hot, ROMs, dense mixtures, baked pairs).
    pub set: TrainingSet,
    /// Per-marker jitter for augmentation.
    pub noise: NoiseModel,
    /// Whether augmentation may re-evaluate samples through the puppet (the
    /// expression-strength jitter); not with baked pairs, whose deformation
    /// chain lives in the DCC.
    pub puppet_evaluable: bool,
    /// The input files, for the manifest.
    pub inputs: Vec<Input>,
    /// The training config.
    pub config: TrainConfig,
    /// The seed of everything random.
    pub seed: u64,
    /// Draw progress bars.
    pub progress: bool,
    /// How the training samples were made (for the manifest).
    pub sample_log: serde_json::Map<String, serde_json::Value>,
    /// Where the networks train; the trained model comes back on the CPU.
    pub device: candle_core::Device,
}

/// A trained model and what its training kept.
pub struct Developed {
    /// The model (not yet saved).
    pub model: Model,
    /// Training samples before salient selection.
    pub samples_total: usize,
    /// Samples salient selection kept.
    pub samples_salient: usize,
}

/// Indices of the kept samples split into training and validation, seeded.
fn split(kept: &[usize], fraction: f64, seed: u64) -> (Vec<usize>, Vec<usize>) {
    let mut order = kept.to_vec();
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
    let n_val = ((order.len() as f64) * fraction).round() as usize;
    let (val, train) = order.split_at(n_val.min(order.len().saturating_sub(1)));
    let (mut train, mut val) = (train.to_vec(), val.to_vec());
    train.sort_unstable();
    val.sort_unstable();
    (train, val)
}

/// Where dense mixtures come from: the regions' channels, the puppet's mirror
/// and opposing pairs, and the ROM frames. None when dense training is off
/// or the puppet may not be evaluated (baked pairs).
fn dense_source(d: &Development, membership: &regions::Membership) -> Option<train::DenseSource> {
    let cfg = d.config.dense;
    if cfg.samples_per_epoch == 0 && cfg.validation_samples == 0 {
        return None;
    }
    if !d.puppet_evaluable {
        log::info!("dense mixtures need the puppet evaluated: off with baked pairs");
        return None;
    }
    let regions: Vec<Vec<usize>> = membership
        .channels
        .values()
        .filter(|c| !c.is_empty())
        .cloned()
        .collect();
    let groups = ChannelGroups::of(d.marker_puppet, regions);
    let roms: Vec<Vec<f64>> = d
        .set
        .weights
        .iter()
        .zip(&d.set.sources)
        .filter(|(_, s)| **s == Source::Rom)
        .map(|(w, _)| w.iter().map(|&x| x as f64).collect())
        .collect();
    let names = d.marker_puppet.channel_names();
    let pairs = |v: &[(usize, usize)]| -> String {
        let t: Vec<String> = v
            .iter()
            .map(|&(a, b)| format!("{}/{}", names[a], names[b]))
            .collect();
        t.join(" ")
    };
    let gaze = if groups.shares_gaze(&cfg) {
        format!(
            "one gaze for both eyes in {:.0} % of them (spread {})",
            100.0 * cfg.gaze_share,
            cfg.gaze_spread
        )
    } else if groups.gaze.is_some() {
        "no shared gaze (gaze_share = 0)".to_string()
    } else {
        "no shared gaze (no ARKit eyeLook channels in the regions)".to_string()
    };
    log::info!(
        "dense mixtures: {} fresh per epoch, {} for validation; {gaze}; {} mirror pairs, {} opposing pairs ({}), {} ROM frames to borrow from",
        cfg.samples_per_epoch,
        cfg.validation_samples,
        groups.mirrors.len(),
        groups.opposing.len(),
        pairs(&groups.opposing),
        roms.len()
    );
    Some(train::DenseSource { groups, roms, cfg })
}

/// What the manifest records of the training samples: generated, kept by
/// the salient selection, split, by source, and the dense mixtures.
fn sample_counts(
    d: &Development,
    inp: &train::TrainInputs,
    total: usize,
    salient: usize,
) -> serde_json::Map<String, serde_json::Value> {
    let mut samples = d.sample_log.clone();
    for (k, v) in [
        ("total", total),
        ("salient", salient),
        ("train", inp.train.len()),
        ("validation", inp.validation.len()),
        ("facs_one_hot", d.set.count(Source::FacsOneHot)),
        ("rom", d.set.count(Source::Rom)),
        ("baked", d.set.count(Source::Baked)),
    ] {
        samples.insert(k.into(), v.into());
    }
    samples.insert("noise".into(), d.noise.source.clone().into());
    if let Some(ds) = &inp.dense {
        samples.insert(
            "dense".into(),
            serde_json::json!({
                "per_epoch": ds.cfg.samples_per_epoch,
                "validation": ds.cfg.validation_samples,
                "mirror_pairs": ds.groups.mirrors.len(),
                "opposing_pairs": ds.groups.opposing.len(),
                "shared_gaze": ds.groups.shares_gaze(&ds.cfg),
                "rom_frames": ds.roms.len(),
            }),
        );
    }
    samples
}

/// Trains the region networks on `d` and returns the model.
pub fn develop(d: Development) -> Result<Developed> {
    let cfg = &d.config;
    let mp = d.marker_puppet;
    let mm = mp.units.mm_per_unit();
    if d.set.is_empty() {
        bail!("no training data: give --rom, --baked, or leave the FACS one-hot animation on");
    }
    let total = d.set.len();
    let kept = salient::select(&d.set, &cfg.salient, mm);
    log::info!(
        "salient selection (sigma {}, length {} mm): kept {} of {} samples ({:.0}%)",
        cfg.salient.sigma,
        cfg.salient.length_mm,
        kept.len(),
        total,
        100.0 * kept.len() as f64 / total as f64
    );
    let (train_idx, val_idx) = split(&kept, cfg.validation_fraction, d.seed);
    let train_set = d.set.keep(&train_idx);
    let val_set = if val_idx.is_empty() {
        d.set.keep(&train_idx[..1])
    } else {
        d.set.keep(&val_idx)
    };
    let names = mp.channel_names();
    let membership = regions::infer(
        mp,
        &d.markers.names,
        &cfg.regions,
        cfg.max_markers_per_region,
    )?;
    let jaw = jaw_channels(&names);
    let dense = dense_source(&d, &membership);
    let inp = train::TrainInputs {
        marker_puppet: d.puppet_evaluable.then_some(mp),
        neutral: mp
            .rest
            .iter()
            .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32])
            .collect(),
        train: train_set,
        validation: val_set,
        membership,
        sigmas: d.noise.sigmas(&d.markers.names, mm),
        mm_per_unit: mm,
        jaw_channels: jaw.clone(),
        dense,
        device: d.device.clone(),
    };
    let regions = train::train(&inp, cfg, d.seed, d.progress)?;
    let samples = sample_counts(&d, &inp, total, kept.len());
    let manifest = Manifest {
        fdls_version: env!("CARGO_PKG_VERSION").to_string(),
        format: MODEL_FORMAT,
        rig_fingerprint: rig_fingerprint(mp, &d.markers.names),
        channels: names.clone(),
        markers: d.markers.names.clone(),
        jaw_channels: jaw.iter().map(|&i| names[i].clone()).collect(),
        meters_per_unit: mp.units.meters_per_unit,
        inputs: d.inputs,
        seed: d.seed,
        config: cfg.clone(),
        samples: serde_json::Value::Object(samples),
        noise_sigma_mm: d.noise.sigmas(&d.markers.names, 1.0),
        regions: regions
            .iter()
            .map(|r| RegionManifest {
                region: r.region,
                markers: r
                    .spec
                    .markers
                    .iter()
                    .map(|&m| d.markers.names[m].clone())
                    .collect(),
                channels: r.channels.iter().map(|&c| names[c].clone()).collect(),
                shape: r.net.shape,
                best_epoch: r.best_epoch,
                curve: r.curve.clone(),
            })
            .collect(),
        weights_sha256: None,
        paths_relative_to_model: false,
    };
    Ok(Developed {
        model: Model { manifest, regions },
        samples_total: total,
        samples_salient: kept.len(),
    })
}
