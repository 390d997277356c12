//! Training the seven region networks (paper §4.4, Eq. 4).
//!
//! Each epoch draws fresh noisy copies of the salient training poses (marker
//! jitter from the noise model, a small rigid offset, and a per-channel
//! expression-strength scale: actors reach shapes more or less strongly than
//! their puppet), computes every region's graph features (and, for a
//! noise-conditioned model, the ln of each copy's noise scale after them:
//! `noise_scale_max`), and runs one epoch
//! of AdamW on every region network in parallel. The jaw-conditioned networks
//! get the ground-truth jaw weights (Eq. 4). Validation uses one fixed noisy
//! copy of held-out poses; each network keeps its best epoch and stops after
//! `patience` epochs without improvement. Everything is seeded: the same
//! inputs, config and seed give byte-identical model files.

use anyhow::{bail, Result};
use candle_core::{Device, Tensor};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;

use super::adamw::{AdamW, AdamWConfig};
use super::config::TrainConfig;
use super::mlp::{MlpShape, ResidualMlp};
use super::regions::{Membership, Region};
use super::{EpochStats, RegionModel};
use crate::dataset::dense::{self, ChannelGroups, DenseConfig};
use crate::dataset::{Source, TrainingSet};
use crate::features::{FeatureSpec, Normalizer};
use crate::rig::Puppet;

/// Inputs of one training run.
pub struct TrainInputs<'a> {
    /// The puppet at the markers, when augmentation may re-evaluate it.
    pub marker_puppet: Option<&'a Puppet>,
    /// The neutral markers (f32).
    pub neutral: Vec<[f32; 3]>,
    /// Training samples.
    pub train: TrainingSet,
    /// Validation samples.
    pub validation: TrainingSet,
    /// Which channels and markers each region owns.
    pub membership: Membership,
    /// Per-marker jitter σ, puppet units.
    pub sigmas: Vec<f64>,
    /// Millimetres per puppet unit.
    pub mm_per_unit: f64,
    /// The jaw channels (puppet indices).
    pub jaw_channels: Vec<usize>,
    /// Dense mixtures drawn each epoch (needs `marker_puppet`).
    pub dense: Option<DenseSource>,
    /// Where the networks train.
    pub device: Device,
}

/// What dense mixtures are drawn from.
pub struct DenseSource {
    /// The puppet's channel groups.
    pub groups: ChannelGroups,
    /// ROM frames regions may borrow from.
    pub roms: Vec<Vec<f64>>,
    /// The sampler's settings.
    pub cfg: DenseConfig,
}

impl TrainInputs<'_> {
    /// `n` fresh dense mixtures with their markers (none without a puppet).
    fn dense_set(&self, n: usize, seed: u64) -> TrainingSet {
        let mut set = TrainingSet::default();
        if let (Some(d), Some(mp)) = (&self.dense, self.marker_puppet) {
            if n > 0 {
                let w = dense::sample(&d.groups, mp.channels.len(), &d.roms, &d.cfg, n, seed);
                set.add_from_puppet(mp, w, Source::Dense);
            }
        }
        set
    }

    fn dense_per_epoch(&self) -> usize {
        self.dense
            .as_ref()
            .map(|d| d.cfg.samples_per_epoch)
            .unwrap_or(0)
    }
}

/// Two sets' samples in one.
fn joined(a: &TrainingSet, b: TrainingSet) -> TrainingSet {
    let mut out = a.clone();
    out.extend(b);
    out
}

struct RegionState {
    region: Region,
    spec: FeatureSpec,
    channels: Vec<usize>,
    norm: Normalizer,
    net: ResidualMlp,
    opt: AdamW,
    best: Option<Vec<Tensor>>,
    best_loss: f64,
    best_epoch: usize,
    since_best: usize,
    curve: Vec<EpochStats>,
    done: bool,
    val_x: Tensor,
    val_y: Tensor,
    val_z: Option<Tensor>,
}

fn to_tensor(v: Vec<f32>, (rows, cols): (usize, usize), dev: &Device) -> Result<Tensor> {
    Ok(Tensor::from_vec(v, (rows, cols), dev)?)
}

/// Rows of `f` graph features, each followed by `extra` copies of its
/// row's ln noise scale (none: the rows as they are).
pub(crate) fn with_noise_inputs(x: Vec<f32>, f: usize, ln_scale: &[f32], extra: usize) -> Vec<f32> {
    if extra == 0 {
        return x;
    }
    x.chunks_exact(f)
        .zip(ln_scale)
        .flat_map(|(row, &l)| row.iter().copied().chain(std::iter::repeat_n(l, extra)))
        .collect()
}

fn pick(weights: &[Vec<f32>], channels: &[usize]) -> Vec<f32> {
    weights
        .iter()
        .flat_map(|w| channels.iter().map(move |&c| w[c]))
        .collect()
}

/// Noisy copies of the training poses for one epoch, with the ln of each
/// copy's noise scale (0 unless the networks are noise-conditioned).
fn augment(
    inp: &TrainInputs,
    set: &TrainingSet,
    copies: usize,
    cfg: &TrainConfig,
    seed: u64,
) -> Augmented {
    let n = set.len();
    let jobs: Vec<(usize, usize)> = (0..copies)
        .flat_map(|c| (0..n).map(move |i| (c, i)))
        .collect();
    let offset = cfg.offset_mm / inp.mm_per_unit;
    jobs.par_iter()
        .map(|&(c, i)| {
            let mut rng = ChaCha8Rng::seed_from_u64(
                seed ^ ((c as u64) << 40) ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
            );
            let w = &set.weights[i];
            let base: Vec<[f32; 3]> = match inp.marker_puppet {
                Some(mp) if cfg.strength_jitter > 0.0 => {
                    let ws: Vec<f64> = w
                        .iter()
                        .map(|&x| {
                            x as f64
                                * (1.0 + cfg.strength_jitter * (2.0 * rng.random::<f64>() - 1.0))
                        })
                        .collect();
                    mp.evaluate(&ws)
                        .into_iter()
                        .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32])
                        .collect()
                }
                _ => set.markers[i].clone(),
            };
            let shift: [f64; 3] = [0, 1, 2].map(|_| {
                let e: f64 = StandardNormal.sample(&mut rng);
                offset * e / 3f64.sqrt()
            });
            // Drawn only where conditioned, so that other models keep their bits.
            let ln_scale = if cfg.noise_inputs() > 0 {
                noise_scale_draw(rng.random::<f64>(), cfg.noise_scale_max)
            } else {
                0.0
            };
            let scale = ln_scale.exp();
            let x = base
                .iter()
                .zip(&inp.sigmas)
                .map(|(p, &s)| {
                    [0, 1, 2].map(|k| {
                        let e: f64 = StandardNormal.sample(&mut rng);
                        p[k] + (scale * s * e + shift[k]) as f32
                    })
                })
                .collect();
            (x, w.clone(), ln_scale as f32)
        })
        .collect::<Vec<_>>()
        .into_iter()
        .fold(Augmented::default(), |mut a, (x, w, l)| {
            a.xs.push(x);
            a.ws.push(w);
            a.ln_scale.push(l);
            a
        })
}

/// Share of a noise-conditioned model's noisy copies at the noise model's
/// own level (s = 1), the rest log-uniform up to `noise_scale_max`: with
/// none held there, shots tracked as cleanly as the shared ones read worse
/// (validation variants' MAE 0.0324 against 0.0308, blink-peak error 0.216
/// against 0.141, at noise_scale_max 3); with half, 0.0315 against 0.0305
/// over three seeds; three quarters read the noisy shots worse again.
const AT_NOISE_MODEL_SHARE: f64 = 0.5;

/// ln s of one noisy copy from a uniform draw `u` in [0, 1).
fn noise_scale_draw(u: f64, max: f64) -> f64 {
    if u < AT_NOISE_MODEL_SHARE {
        0.0
    } else {
        (u - AT_NOISE_MODEL_SHARE) / (1.0 - AT_NOISE_MODEL_SHARE) * max.ln()
    }
}

/// Noisy poses, their weights and the ln of their noise scales.
#[derive(Default)]
struct Augmented {
    xs: Vec<Vec<[f32; 3]>>,
    ws: Vec<Vec<f32>>,
    ln_scale: Vec<f32>,
}

impl Augmented {
    fn extend(&mut self, other: Augmented) {
        self.xs.extend(other.xs);
        self.ws.extend(other.ws);
        self.ln_scale.extend(other.ln_scale);
    }
}

/// One minibatch of MSE regression on `net`: forward, the hand-written
/// backward pass, one AdamW step. Returns the batch's mean squared error.
pub fn train_step(
    net: &ResidualMlp,
    opt: &mut AdamW,
    x: &Tensor,
    y: &Tensor,
    jaw: Option<&Tensor>,
    lr: f64,
) -> Result<f64> {
    let (pred, cache) = net.forward_cached(x, jaw)?;
    let diff = (&pred - y)?;
    let loss = diff.sqr()?.mean_all()?.to_scalar::<f32>()? as f64;
    let dy = (&diff * (2.0 / diff.elem_count() as f64))?;
    let grads = net.backward(&cache, &dy)?;
    let params: Vec<&Tensor> = net.params().into_iter().map(|(_, t)| t).collect();
    opt.step(&params, &grads, lr)?;
    Ok(loss)
}

/// A region's network, optimiser and validation data, before training.
fn region_state(
    inp: &TrainInputs,
    cfg: &TrainConfig,
    seed: u64,
    (ri, region): (usize, Region),
    norm_x: &[Vec<[f32; 3]>],
    val: &Augmented,
) -> Result<RegionState> {
    let (val_x, val_w) = (&val.xs, &val.ws);
    let jaw_n = inp.jaw_channels.len();
    let spec = FeatureSpec {
        markers: inp.membership.markers[&region].clone(),
    };
    let channels = inp.membership.channels[&region].clone();
    let mut norm = Normalizer::fit(&spec.compute_batch(norm_x, &inp.neutral), spec.len());
    // ln s, in [0, ln noise_scale_max], enters as it is.
    let noise_inputs = cfg.noise_inputs();
    norm.mean.extend(std::iter::repeat_n(0.0, noise_inputs));
    norm.inv_std.extend(std::iter::repeat_n(1.0, noise_inputs));
    let jaw_inputs = if region.jaw_conditioned() { jaw_n } else { 0 };
    let shape = MlpShape {
        inputs: spec.len() + noise_inputs,
        hidden: cfg.hidden,
        blocks: cfg.blocks,
        jaw_inputs,
        outputs: channels.len(),
    };
    // Initialised on the CPU (the same seeded weights on any device), then moved.
    let net =
        ResidualMlp::new(shape, seed.wrapping_add(1000 + ri as u64))?.to_device(&inp.device)?;
    let sizes: Vec<usize> = net.params().iter().map(|(_, t)| t.elem_count()).collect();
    let opt = AdamW::new(
        AdamWConfig {
            lr: cfg.learning_rate,
            weight_decay: cfg.weight_decay,
            ..Default::default()
        },
        &sizes,
    );
    let mut vx = with_noise_inputs(
        spec.compute_batch(val_x, &inp.neutral),
        spec.len(),
        &val.ln_scale,
        noise_inputs,
    );
    norm.apply(&mut vx);
    let nv = val_x.len();
    let dev = &inp.device;
    let val_x_t = to_tensor(vx, (nv, spec.len() + noise_inputs), dev)?;
    let val_y = to_tensor(pick(val_w, &channels), (nv, channels.len()), dev)?;
    let val_z = if jaw_inputs > 0 {
        Some(to_tensor(pick(val_w, &inp.jaw_channels), (nv, jaw_n), dev)?)
    } else {
        None
    };
    Ok(RegionState {
        region,
        spec,
        channels,
        norm,
        net,
        opt,
        best: None,
        best_loss: f64::INFINITY,
        best_epoch: 0,
        since_best: 0,
        curve: Vec::new(),
        done: false,
        val_x: val_x_t,
        val_y,
        val_z,
    })
}

/// One progress bar per region (hidden without `progress`).
fn region_bars(
    states: &[RegionState],
    cfg: &TrainConfig,
    progress: bool,
) -> (indicatif::MultiProgress, Vec<indicatif::ProgressBar>) {
    let multi = indicatif::MultiProgress::new();
    if !progress {
        multi.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let bars = states
        .iter()
        .map(|s| {
            let b = multi.add(crate::base::progress::bar(
                cfg.max_epochs as u64,
                s.region.name(),
            ));
            b.set_style(
                indicatif::ProgressStyle::with_template("{msg:>34} [{bar:30}] epoch {pos}/{len}")
                    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
                    .progress_chars("=> "),
            );
            b
        })
        .collect();
    (multi, bars)
}

/// This epoch's noisy poses and their weights.
struct EpochData<'a> {
    xs: &'a [Vec<[f32; 3]>],
    ws: &'a [Vec<f32>],
    ln_scale: &'a [f32],
    order: &'a [usize],
    lr: f64,
    epoch: usize,
}

/// One epoch of one region: minibatches of AdamW, then the validation loss,
/// keeping the best parameters and stopping after `patience` epochs without one.
fn region_epoch(
    s: &mut RegionState,
    inp: &TrainInputs,
    cfg: &TrainConfig,
    e: &EpochData,
) -> Result<()> {
    let f = s.net.shape.inputs;
    let jaw_n = inp.jaw_channels.len();
    let mut train_loss = 0.0;
    let mut batches = 0;
    for chunk in e.order.chunks(cfg.batch_size) {
        crate::base::cancel::check_interrupted()?;
        let b = chunk.len();
        // Features a batch at a time: an epoch's would be 70 MB per region
        // (mapped, faulted in and copied from every epoch).
        let mut xb = vec![0.0f32; b * f];
        for (row, &i) in xb.chunks_exact_mut(f).zip(chunk) {
            let (graph, scale) = row.split_at_mut(s.spec.len());
            s.spec.compute(&e.xs[i], &inp.neutral, graph);
            scale.fill(e.ln_scale[i]);
        }
        s.norm.apply(&mut xb);
        let dev = &inp.device;
        let x = to_tensor(xb, (b, f), dev)?;
        let rows = |cols: &[usize]| -> Vec<f32> {
            chunk
                .iter()
                .flat_map(|&i| cols.iter().map(move |&c| e.ws[i][c]))
                .collect()
        };
        let y = to_tensor(rows(&s.channels), (b, s.channels.len()), dev)?;
        let z = if s.net.shape.jaw_inputs > 0 {
            Some(to_tensor(rows(&inp.jaw_channels), (b, jaw_n), dev)?)
        } else {
            None
        };
        train_loss += train_step(&s.net, &mut s.opt, &x, &y, z.as_ref(), e.lr)?;
        batches += 1;
    }
    let vp = s.net.forward(&s.val_x, s.val_z.as_ref())?;
    // Validation on what a solve returns: clamped to the channel bounds.
    let val_loss = (vp.clamp(0f32, 1f32)? - &s.val_y)?
        .sqr()?
        .mean_all()?
        .to_scalar::<f32>()? as f64;
    if !(train_loss.is_finite() && val_loss.is_finite()) {
        bail!(
            "training diverged: the {} network's loss is {} at epoch {}; lower learning_rate (now {}) in the training config",
            s.region.name(),
            if train_loss.is_finite() { val_loss } else { train_loss },
            e.epoch,
            cfg.learning_rate
        );
    }
    s.curve.push(EpochStats {
        epoch: e.epoch,
        train_loss: train_loss / batches.max(1) as f64,
        val_loss,
    });
    if val_loss < s.best_loss {
        s.best_loss = val_loss;
        s.best_epoch = e.epoch;
        s.since_best = 0;
        s.best = Some(
            s.net
                .params()
                .iter()
                .map(|(_, t)| t.copy())
                .collect::<candle_core::Result<_>>()?,
        );
    } else {
        s.since_best += 1;
        if s.since_best >= cfg.patience {
            s.done = true;
        }
    }
    Ok(())
}

/// The trained region: its best epoch's parameters, on the CPU.
fn finish(mut s: RegionState) -> Result<RegionModel> {
    if let Some(best) = s.best.take() {
        for (p, b) in s.net.params_mut().into_iter().zip(best) {
            *p = b;
        }
    }
    if !s.net.input.w.device().is_cpu() {
        s.net = s.net.to_device(&Device::Cpu)?;
    }
    log::info!(
        "{:<10} {:>2} markers {:>5} features {:>2} channels: best validation MSE {:.5} at epoch {}",
        s.region.name(),
        s.spec.markers.len(),
        s.spec.len(),
        s.channels.len(),
        s.best_loss,
        s.best_epoch
    );
    Ok(RegionModel {
        region: s.region,
        spec: s.spec,
        channels: s.channels,
        norm: s.norm,
        net: s.net,
        curve: s.curve,
        best_epoch: s.best_epoch,
        packed: Default::default(),
    })
}

/// Trains every region network with channels (in parallel, one epoch at a time).
pub fn train(
    inp: &TrainInputs,
    cfg: &TrainConfig,
    seed: u64,
    progress: bool,
) -> Result<Vec<RegionModel>> {
    let regions: Vec<Region> = inp
        .membership
        .channels
        .iter()
        .filter(|(_, c)| !c.is_empty())
        .map(|(r, _)| *r)
        .collect();
    let validation = match inp.dense.as_ref().map(|d| d.cfg.validation_samples) {
        Some(n) if n > 0 => joined(&inp.validation, inp.dense_set(n, seed ^ 0xda11da)),
        _ => inp.validation.clone(),
    };
    let val = augment(inp, &validation, 1, cfg, seed ^ 0x5eed0f7a11);
    // Normalisation statistics from one noisy copy of the training poses: what
    // the networks see. (On clean poses, a pair of markers no channel moves
    // apart has a near-zero spread, and noise would then blow up its feature.)
    let norm_set = joined(
        &inp.train,
        inp.dense_set(inp.dense_per_epoch(), seed ^ 0x0d0d),
    );
    let norm_x = augment(inp, &norm_set, 1, cfg, seed ^ 0x0a11ce).xs;
    let mut states: Vec<RegionState> = regions
        .iter()
        .copied()
        .enumerate()
        .map(|r| region_state(inp, cfg, seed, r, &norm_x, &val))
        .collect::<Result<_>>()?;
    let (_multi, bars) = region_bars(&states, cfg, progress);
    for epoch in 0..cfg.max_epochs {
        if states.iter().all(|s| s.done) {
            break;
        }
        crate::base::cancel::check_interrupted()?;
        crate::base::progress::fraction(epoch as f64 / cfg.max_epochs as f64);
        let epoch_seed = seed.wrapping_add(epoch as u64 * 7919);
        let mut poses = augment(inp, &inp.train, cfg.oversample, cfg, epoch_seed);
        let fresh = inp.dense_set(inp.dense_per_epoch(), epoch_seed ^ 0xfe5);
        poses.extend(augment(inp, &fresh, 1, cfg, epoch_seed ^ 0xd5));
        let mut order: Vec<usize> = (0..poses.xs.len()).collect();
        order.shuffle(&mut ChaCha8Rng::seed_from_u64(
            seed ^ (epoch as u64).wrapping_mul(31337),
        ));
        let data = EpochData {
            xs: &poses.xs,
            ws: &poses.ws,
            ln_scale: &poses.ln_scale,
            order: &order,
            lr: cfg.learning_rate
                * 0.5
                * (1.0 + (std::f64::consts::PI * epoch as f64 / cfg.max_epochs as f64).cos()),
            epoch,
        };
        states
            .par_iter_mut()
            .zip(&bars)
            .filter(|(s, _)| !s.done)
            .try_for_each(|(s, bar)| -> Result<()> {
                region_epoch(s, inp, cfg, &data)?;
                bar.set_position(epoch as u64 + 1);
                let val = s.curve.last().map(|c| c.val_loss).unwrap_or_default();
                bar.set_message(format!("{} val {val:.5}", s.region.name()));
                Ok(())
            })?;
    }
    for b in &bars {
        b.finish_and_clear();
    }
    states.into_iter().map(finish).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[allow(clippy::float_cmp)] // exact: 0 as written
    fn half_the_noisy_copies_are_at_the_noise_models_level_the_rest_up_to_the_max() {
        let max = 3.0f64;
        assert_eq!(noise_scale_draw(0.0, max), 0.0);
        assert_eq!(noise_scale_draw(0.49, max), 0.0);
        assert!((noise_scale_draw(0.75, max) - 0.5 * max.ln()).abs() < 1e-12);
        let top = noise_scale_draw(1.0 - 1e-12, max);
        assert!(top < max.ln() && top > 0.999 * max.ln());
    }

    #[test]
    fn noise_inputs_follow_the_graph_features_of_each_row() {
        let x = vec![1.0, 2.0, 3.0, 4.0];
        assert_eq!(with_noise_inputs(x.clone(), 2, &[0.5, 0.7], 0), x);
        assert_eq!(
            with_noise_inputs(x, 2, &[0.5, 0.7], 1),
            vec![1.0, 2.0, 0.5, 3.0, 4.0, 0.7]
        );
    }
}
