//! The learned solver's networks (paper §4.4): seven region networks, the
//! jaw first and the lower-face, lips and cheek networks conditioned on it.
//!
//! - [`regions`]: which channels and markers each region owns.
//! - [`mlp`]: the residual MLP with its hand-written backward pass.
//! - [`kernel`]: its fused, blocked forward pass for AVX-512 and AVX2 CPUs (solves).
//! - [`device`]: the CPU or a CUDA GPU (`--device`).
//! - [`adamw`]: the fused optimiser step.
//! - [`train`]: the training loop.
//! - [`config`]: the training config.
//!
//! A model on disk is a directory: `model.safetensors` (every network's
//! weights and feature normalisation, named `REGION.LAYER.weight`...) and
//! `manifest.json` (config, membership, training curves, content hashes of
//! the inputs, and the rig fingerprint that ties it to its puppet and markers).

pub mod adamw;
pub mod config;
pub mod develop;
pub mod device;
pub mod kernel;
pub mod mlp;
pub mod regions;
pub mod train;

use std::collections::HashMap;
use std::path::Path;

use anyhow::{bail, Context, Result};
use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::dataset::noise::{JitterCheck, NoiseModel};
use crate::features::{FeatureSpec, Normalizer};
use crate::provenance::{Input, Role};
use crate::rig::Puppet;
use mlp::{MlpShape, ResidualMlp};
use regions::Region;

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
/// Losses of one epoch.
pub struct EpochStats {
    /// The epoch.
    pub epoch: usize,
    /// Mean training MSE.
    pub train_loss: f64,
    /// Validation MSE (on clamped outputs).
    pub val_loss: f64,
}

/// One trained region network.
pub struct RegionModel {
    /// The region.
    pub region: Region,
    /// The markers its features see.
    pub spec: FeatureSpec,
    /// Its channels (puppet indices).
    pub channels: Vec<usize>,
    /// Feature normalisation.
    pub norm: Normalizer,
    /// The network.
    pub net: ResidualMlp,
    /// Its training curve.
    pub curve: Vec<EpochStats>,
    /// The epoch it was kept from.
    pub best_epoch: usize,
    /// `net` packed for the fused CPU kernel (or why it could not be), on
    /// the first solve that runs it (so change `net` only before solving).
    pub packed: std::sync::OnceLock<std::result::Result<kernel::PackedMlp, String>>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
/// A region as the manifest records it.
pub struct RegionManifest {
    /// The region.
    pub region: Region,
    /// Its markers, by name.
    pub markers: Vec<String>,
    /// Its channels, by name.
    pub channels: Vec<String>,
    /// Its network's sizes.
    pub shape: MlpShape,
    /// The epoch kept.
    pub best_epoch: usize,
    /// Its training curve.
    pub curve: Vec<EpochStats>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
/// A model's `manifest.json`.
pub struct Manifest {
    /// The fdls that trained it.
    pub fdls_version: String,
    /// The model format.
    pub format: u32,
    /// Ties the model to the puppet and markers it was trained for.
    pub rig_fingerprint: String,
    /// The puppet's channels.
    pub channels: Vec<String>,
    /// The neutral markers' names.
    pub markers: Vec<String>,
    /// The jaw channels.
    pub jaw_channels: Vec<String>,
    /// Metres per puppet unit.
    pub meters_per_unit: f64,
    #[serde(deserialize_with = "inputs_any_format")]
    /// The input files and their content hashes.
    pub inputs: Vec<Input>,
    /// The training seed.
    pub seed: u64,
    /// The training config.
    pub config: config::TrainConfig,
    /// How the training samples were made and how many were kept.
    pub samples: serde_json::Value,
    /// The augmentation's tracking jitter per marker, mm (the refinement
    /// weighs markers by it); empty in models of earlier versions.
    #[serde(default)]
    pub noise_sigma_mm: Vec<f64>,
    /// The region networks.
    pub regions: Vec<RegionManifest>,
    /// sha256 of `model.safetensors`, checked on load: the manifest is
    /// written last, so a damaged, swapped or half-replaced model is refused.
    /// Absent in models of earlier versions.
    #[serde(default)]
    pub weights_sha256: Option<String>,
    /// Whether `inputs` paths are relative to the model directory (absolute
    /// ones as given), so a model moved with its rig still finds it. Models
    /// of earlier versions hold working-directory paths.
    #[serde(default)]
    pub paths_relative_to_model: bool,
}

/// sha256 of some bytes, hex.
fn bytes_sha256(bytes: &[u8]) -> String {
    let mut h = Sha256::new();
    h.update(bytes);
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

/// Refuses weights whose hash is not the one their manifest names.
pub fn check_weights(manifest: &Manifest, bytes: &[u8], file: &Path) -> Result<()> {
    if let Some(want) = &manifest.weights_sha256 {
        let have = bytes_sha256(bytes);
        if &have != want {
            bail!(
                "{}: does not match its manifest (sha256 {have}, the manifest says {want}): the model is damaged or was half-replaced; train it again",
                file.display()
            );
        }
    }
    Ok(())
}

/// The model format this fdls writes (2: inputs as objects).
pub const MODEL_FORMAT: u32 = 2;

/// Inputs as format 2 writes them (`{role, path, sha256}`), or as format 1
/// did (`[role, path, sha256]`).
fn inputs_any_format<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> std::result::Result<Vec<Input>, D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Either {
        Object(Input),
        Triple(Role, std::path::PathBuf, String),
    }
    Ok(Vec::<Either>::deserialize(d)?
        .into_iter()
        .map(|e| match e {
            Either::Object(i) => i,
            Either::Triple(role, path, sha256) => Input { role, path, sha256 },
        })
        .collect())
}

impl Manifest {
    /// The augmentation's jitter of each of the markers `names`, mm: the
    /// noise model's, or the config's `noise_mm` for a marker the model does
    /// not have and in models of earlier versions.
    pub fn training_noise_mm(&self, names: &[String]) -> Vec<f64> {
        let per_marker = self.noise_sigma_mm.len() == self.markers.len();
        names
            .iter()
            .map(|n| match self.markers.iter().position(|m| m == n) {
                Some(i) if per_marker => self.noise_sigma_mm[i],
                _ => self.config.noise_mm,
            })
            .collect()
    }

    /// A shot's estimated jitter (`fdls noise`'s estimate) against this
    /// model's training noise of the same markers.
    pub fn jitter_check(&self, seen: &NoiseModel) -> Option<JitterCheck> {
        let names: Vec<String> = seen.sigma_mm.iter().map(|(n, _)| n.clone()).collect();
        JitterCheck::of(seen, &self.training_noise_mm(&names))
            .map(|c| c.reaching(self.config.noise_scale_max))
    }

    /// The path an input of this role was trained from.
    pub fn input_path(&self, role: &Role) -> Option<std::path::PathBuf> {
        self.inputs
            .iter()
            .find(|i| &i.role == role)
            .map(|i| i.path.clone())
    }

    /// Reads a model directory's manifest alone (cheap: no weights).
    pub fn read(dir: &Path) -> Result<Manifest> {
        let mpath = dir.join("manifest.json");
        let text = std::fs::read_to_string(&mpath).with_context(|| {
            format!(
                "{}: not an fdls model directory (no manifest.json)",
                dir.display()
            )
        })?;
        let manifest: Manifest = serde_json::from_str(&text)
            .with_context(|| format!("{}: unreadable manifest", mpath.display()))?;
        if manifest.format > MODEL_FORMAT {
            bail!(
                "{}: model format {} is newer than this fdls understands ({MODEL_FORMAT})",
                mpath.display(),
                manifest.format
            );
        }
        let mut manifest = manifest;
        if manifest.paths_relative_to_model {
            for i in &mut manifest.inputs {
                i.path = crate::base::paths::resolve_from(&i.path, dir);
            }
            manifest.paths_relative_to_model = false;
        }
        Ok(manifest)
    }
}

/// A trained model: manifest and networks.
pub struct Model {
    /// Its manifest.
    pub manifest: Manifest,
    /// Its region networks (on the CPU unless moved by [`Model::on_device`]).
    pub regions: Vec<RegionModel>,
}

/// A hash of what the networks depend on: channel and marker names, and the
/// puppet's geometry at the markers (rest and every target), at f32
/// precision. Re-saving a puppet does not change it; editing a shape does.
pub fn rig_fingerprint(marker_puppet: &Puppet, marker_names: &[String]) -> String {
    let mut h = Sha256::new();
    for n in marker_names {
        h.update(n.as_bytes());
        h.update([0]);
    }
    fn put(h: &mut Sha256, p: &[f64; 3]) {
        for c in p {
            h.update((*c as f32).to_le_bytes());
        }
    }
    for p in &marker_puppet.rest {
        put(&mut h, p);
    }
    for c in &marker_puppet.channels {
        for part in &c.parts {
            part.offsets.iter().for_each(|p| put(&mut h, p));
            for ib in &part.inbetweens {
                ib.offsets.iter().for_each(|p| put(&mut h, p));
            }
        }
    }
    for c in &marker_puppet.correctives {
        for part in &c.parts {
            part.offsets.iter().for_each(|p| put(&mut h, p));
        }
    }
    for c in &marker_puppet.channels {
        h.update(c.name.as_bytes());
        h.update([0]);
    }
    format!("{:x}", h.finalize())
}

impl Model {
    /// The network of a region, if trained.
    pub fn region(&self, r: Region) -> Option<&RegionModel> {
        self.regions.iter().find(|m| m.region == r)
    }

    /// Writes `model.safetensors` and `manifest.json` atomically into `dir`.
    pub fn save(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create", dir.display()))?;
        let mut tensors: Vec<(String, Tensor)> = Vec::new();
        for r in &self.regions {
            let p = r.region.name();
            for (n, t) in r.net.params() {
                tensors.push((format!("{p}.{n}"), t.clone()));
            }
            let f = r.norm.mean.len();
            tensors.push((
                format!("{p}.feature_mean"),
                Tensor::from_slice(&r.norm.mean, f, &Device::Cpu)?,
            ));
            tensors.push((
                format!("{p}.feature_inv_std"),
                Tensor::from_slice(&r.norm.inv_std, f, &Device::Cpu)?,
            ));
        }
        tensors.sort_by(|a, b| a.0.cmp(&b.0));
        let bytes = safetensors::serialize(tensors.iter().map(|(n, t)| (n.as_str(), t)), None)
            .map_err(|e| anyhow::anyhow!("{}: cannot serialise the model: {e}", dir.display()))?;
        crate::atomic::write_file(&dir.join("model.safetensors"), &bytes)?;
        // The manifest last, naming the weights' hash: it commits the model.
        let mut manifest = self.manifest.clone();
        manifest.weights_sha256 = Some(bytes_sha256(&bytes));
        if !manifest.paths_relative_to_model {
            for i in &mut manifest.inputs {
                i.path = crate::base::paths::record_in(&i.path, dir);
            }
            manifest.paths_relative_to_model = true;
        }
        let json = serde_json::to_string_pretty(&manifest)?;
        crate::atomic::write_file(&dir.join("manifest.json"), json.as_bytes())
    }

    /// Loads a model directory.
    pub fn load(dir: &Path) -> Result<Model> {
        let mpath = dir.join("manifest.json");
        let manifest = Manifest::read(dir)?;
        let wpath = dir.join("model.safetensors");
        let bytes =
            std::fs::read(&wpath).with_context(|| format!("{}: cannot read", wpath.display()))?;
        check_weights(&manifest, &bytes, &wpath)?;
        let st = safetensors::SafeTensors::deserialize(&bytes)
            .map_err(|e| anyhow::anyhow!("{}: not a safetensors file: {e}", wpath.display()))?;
        let mut all: HashMap<String, Tensor> = HashMap::new();
        for (name, view) in st.tensors() {
            if view.dtype() != safetensors::Dtype::F32 {
                bail!("{}: tensor {name} is not f32", wpath.display());
            }
            let data: Vec<f32> = view
                .data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
                .collect();
            all.insert(
                name.to_string(),
                Tensor::from_vec(data, view.shape(), &Device::Cpu)?,
            );
        }
        let ch_index = |n: &String| manifest.channels.iter().position(|c| c == n);
        let mk_index = |n: &String| manifest.markers.iter().position(|c| c == n);
        let mut regions = Vec::new();
        for rm in &manifest.regions {
            let p = rm.region.name();
            let mut get = |n: &str| -> candle_core::Result<Tensor> {
                all.get(&format!("{p}.{n}"))
                    .cloned()
                    .ok_or_else(|| candle_core::Error::Msg(format!("missing tensor {p}.{n}")))
            };
            let net = ResidualMlp::from_params(rm.shape, &mut get)
                .with_context(|| format!("{}: region {p}", wpath.display()))?;
            let mean = get("feature_mean")?.to_vec1::<f32>()?;
            let inv_std = get("feature_inv_std")?.to_vec1::<f32>()?;
            let markers = rm
                .markers
                .iter()
                .map(|n| {
                    mk_index(n).with_context(|| {
                        format!("{}: region {p}: unknown marker {n}", mpath.display())
                    })
                })
                .collect::<Result<Vec<_>>>()?;
            let channels = rm
                .channels
                .iter()
                .map(|n| {
                    ch_index(n).with_context(|| {
                        format!("{}: region {p}: unknown channel {n}", mpath.display())
                    })
                })
                .collect::<Result<Vec<_>>>()?;
            let spec = FeatureSpec { markers };
            let width = spec.len() + manifest.config.noise_inputs();
            if width != rm.shape.inputs || mean.len() != width {
                bail!(
                    "{}: region {p}: feature sizes do not match its network",
                    wpath.display()
                );
            }
            regions.push(RegionModel {
                region: rm.region,
                spec,
                channels,
                norm: Normalizer { mean, inv_std },
                net,
                curve: rm.curve.clone(),
                best_epoch: rm.best_epoch,
                packed: Default::default(),
            });
        }
        Ok(Model { manifest, regions })
    }

    /// The model with its networks on `dev` (`--device`); features and
    /// everything after the networks stay on the CPU.
    pub fn on_device(mut self, dev: device::ComputeDevice) -> Result<Model> {
        if dev == device::ComputeDevice::Cpu {
            return Ok(self);
        }
        let d = dev.open()?;
        for r in &mut self.regions {
            r.net = r.net.to_device(&d).with_context(|| {
                format!(
                    "--device {dev}: cannot move the {} network",
                    r.region.name()
                )
            })?;
        }
        Ok(self)
    }

    /// Refuses a puppet or marker set other than the one the model was trained for.
    pub fn check_rig(
        &self,
        marker_puppet: &Puppet,
        marker_names: &[String],
        dir: &Path,
    ) -> Result<()> {
        let f = dir.display();
        let channels: Vec<String> = marker_puppet.channel_names();
        if channels != self.manifest.channels {
            bail!("{f}: the model was trained for a puppet with other channels ({} vs {} here); retrain it for this puppet", self.manifest.channels.len(), channels.len());
        }
        if marker_names != self.manifest.markers.as_slice() {
            bail!("{f}: the model was trained for another neutral marker set ({} markers vs {} here); retrain it", self.manifest.markers.len(), marker_names.len());
        }
        if rig_fingerprint(marker_puppet, marker_names) != self.manifest.rig_fingerprint {
            bail!("{f}: the puppet's shapes or the neutral markers differ from those the model was trained on (rig fingerprint mismatch); retrain it");
        }
        Ok(())
    }

    /// Packs every CPU network for the fused kernel now, side by side, where
    /// this CPU runs it (else nothing). A solve calls it while it reads the
    /// shot: packing touches ~14 MB of fresh memory, about 10 ms in a new
    /// process, which the first forward pass would otherwise wait for. A
    /// network that cannot be packed says so when it is run.
    pub fn pack_for_cpu_kernel(&self) {
        use rayon::prelude::*;
        self.regions
            .par_iter()
            .filter(|r| runs_fused(r))
            .for_each(|r| {
                let _ = packed_network(r);
            });
    }

    /// The jaw pass (paper §5.2): only the jaw network; every other channel
    /// is 0, so the puppet shows the jaw alone for the artist to check.
    pub fn predict_jaw(
        &self,
        poses: &[Vec<[f32; 3]>],
        neutral: &[[f32; 3]],
        noise_scale: f64,
    ) -> Result<Vec<Vec<f64>>> {
        let mut out = vec![vec![0.0f64; self.manifest.channels.len()]; poses.len()];
        if let Some(jr) = self.region(Region::Jaw) {
            let y = self.run_region(jr, (poses, neutral), None, noise_scale)?;
            for (f, row) in out.iter_mut().enumerate() {
                for (k, &c) in jr.channels.iter().enumerate() {
                    row[c] = y[f * jr.channels.len() + k] as f64;
                }
            }
        }
        Ok(out)
    }

    fn run_region(
        &self,
        r: &RegionModel,
        (poses, neutral): (&[Vec<[f32; 3]>], &[[f32; 3]]),
        jaw: Option<&[f32]>,
        noise_scale: f64,
    ) -> Result<Vec<f32>> {
        let noise = NoiseInputs::of(&self.manifest, noise_scale);
        if runs_fused(r) {
            return run_region_fused(r, poses, neutral, jaw, noise);
        }
        let mut x = train::with_noise_inputs(
            r.spec.compute_batch(poses, neutral),
            r.spec.len(),
            &vec![noise.ln_scale; poses.len()],
            noise.count,
        );
        r.norm.apply(&mut x);
        Ok(r.net.infer(x, jaw, poses.len())?)
    }

    /// The raw solve (paper §4.4): jaw first, then every other region with the
    /// jaw weights (`jaw_override` rows replace the predicted jaw where given).
    /// `poses` are frames of markers in the neutral set's order, puppet units,
    /// with no gaps. Returns weights per frame, clamped to [0, 1].
    pub fn predict(
        &self,
        poses: &[Vec<[f32; 3]>],
        neutral: &[[f32; 3]],
        jaw_override: Option<&[Option<Vec<f32>>]>,
        noise_scale: f64,
    ) -> Result<Vec<Vec<f64>>> {
        let n = poses.len();
        let jaw_idx: Vec<usize> = self
            .manifest
            .jaw_channels
            .iter()
            .filter_map(|c| self.manifest.channels.iter().position(|x| x == c))
            .collect();
        // Jaw first.
        let mut out = self.predict_jaw(poses, neutral, noise_scale)?;
        let mut jaw = vec![0.0f32; n * jaw_idx.len()];
        if let Some(ov) = jaw_override {
            for (f, row) in ov.iter().enumerate() {
                if let Some(row) = row {
                    for (k, &c) in jaw_idx.iter().enumerate() {
                        out[f][c] = row[k] as f64;
                    }
                }
            }
        }
        for f in 0..n {
            for (k, &c) in jaw_idx.iter().enumerate() {
                jaw[f * jaw_idx.len() + k] = out[f][c] as f32;
            }
        }
        // The other regions side by side (each also splits its frames into
        // blocks): on a short shot one region's blocks leave cores idle.
        use rayon::prelude::*;
        let others: Vec<&RegionModel> = self
            .regions
            .iter()
            .filter(|r| r.region != Region::Jaw)
            .collect();
        let outputs: Vec<Vec<f32>> = others
            .par_iter()
            .map(|r| {
                let z = r.region.jaw_conditioned().then_some(jaw.as_slice());
                self.run_region(r, (poses, neutral), z, noise_scale)
            })
            .collect::<Result<_>>()?;
        for (r, y) in others.into_iter().zip(outputs) {
            for f in 0..n {
                for (k, &c) in r.channels.iter().enumerate() {
                    out[f][c] = y[f * r.channels.len() + k] as f64;
                }
            }
        }
        Ok(out)
    }
}

/// A region's features, computed and normalised a block of frames at a time
/// (no shot-sized feature matrix).
struct RegionFeatures<'a> {
    r: &'a RegionModel,
    poses: &'a [Vec<[f32; 3]>],
    neutral: &'a [[f32; 3]],
    noise: NoiseInputs,
}

/// The noise scale as a noise-conditioned model's networks read it: ln s,
/// on `count` inputs after the graph features (0: the model reads none).
#[derive(Debug, Clone, Copy)]
struct NoiseInputs {
    count: usize,
    ln_scale: f32,
}

impl NoiseInputs {
    /// A shot `noise_scale` times noisier than the model's noise model,
    /// held to the range the model was trained on.
    fn of(manifest: &Manifest, noise_scale: f64) -> NoiseInputs {
        let s = crate::dataset::noise::scale_within(noise_scale, manifest.config.noise_scale_max);
        NoiseInputs {
            count: manifest.config.noise_inputs(),
            ln_scale: s.ln() as f32,
        }
    }
}

impl kernel::BlockFeatures for RegionFeatures<'_> {
    fn block<'s>(&'s self, frames: std::ops::Range<usize>, x: &'s mut [f32]) -> &'s [f32] {
        let f = self.r.spec.len() + self.noise.count;
        for (row, pose) in x.chunks_exact_mut(f).zip(&self.poses[frames]) {
            let (graph, scale) = row.split_at_mut(self.r.spec.len());
            self.r.spec.compute(pose, self.neutral, graph);
            scale.fill(self.noise.ln_scale);
        }
        self.r.norm.apply(x);
        x
    }
}

/// Whether a region's network runs through the fused kernel: on the CPU,
/// where this process runs the kernel at all.
fn runs_fused(r: &RegionModel) -> bool {
    kernel::available() && r.net.input.w.device().is_cpu()
}

/// A region's network packed for the fused kernel: packed once, and a second
/// caller (another temporal block solved at the same time, or
/// [`Model::pack_for_cpu_kernel`]) waits for it rather than packing it again.
fn packed_network(r: &RegionModel) -> Result<&kernel::PackedMlp> {
    r.packed
        .get_or_init(|| kernel::PackedMlp::new(&r.net).map_err(|e| e.to_string()))
        .as_ref()
        .map_err(|e| anyhow::anyhow!("region {}: cannot pack its network: {e}", r.region.name()))
}

/// A region's outputs through the fused kernel, its network packed on first use.
fn run_region_fused(
    r: &RegionModel,
    poses: &[Vec<[f32; 3]>],
    neutral: &[[f32; 3]],
    jaw: Option<&[f32]>,
    noise: NoiseInputs,
) -> Result<Vec<f32>> {
    let name = r.region.name();
    let packed = packed_network(r)?;
    let features = RegionFeatures {
        r,
        poses,
        neutral,
        noise,
    };
    let y = packed.infer_blocks(poses.len(), jaw, &features);
    y.with_context(|| format!("region {name}"))
}
