//! Merging chunk layers: the layers a farm's chunked solve tasks wrote for
//! one shot become one shot layer, identical in content to a single
//! whole-shot solve. Gaps, overlaps, stray frames and chunks solved from
//! different inputs are errors, not papered over.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

use crate::base::frames::{ranges_text, FrameRange};
use crate::provenance::{file_hash, read_recorded, Provenance, Role, Stage};
use crate::rig::animation::{read_weight_layer, WeightAnimation};
use crate::usdio::LayerMeta;

/// A shot layer merged from its chunks.
pub struct Merged {
    /// Every frame of every chunk.
    pub animation: WeightAnimation,
    /// The chunks' rate and units.
    pub meta: LayerMeta,
    /// The chunks' shared inputs and settings, and the chunks themselves.
    pub provenance: Provenance,
    /// The chunk files, in order.
    pub chunks: Vec<PathBuf>,
}

/// The `.usda`/`.usdc` files directly in `dir`, sorted (hidden ones skipped).
fn layers_in(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("{}: cannot list", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_file()
                && p.extension().is_some_and(|e| e == "usda" || e == "usdc")
                && !p
                    .file_name()
                    .is_some_and(|n| n.to_string_lossy().starts_with('.'))
        })
        .collect();
    v.sort();
    Ok(v)
}

/// The chunk layers of a folder: its own, or else those of its one
/// subfolder that has any (a farm job writes `chunks/JOB_ID/`).
fn chunks_in(dir: &Path) -> Result<Vec<PathBuf>> {
    let own = layers_in(dir)?;
    if !own.is_empty() {
        return Ok(own);
    }
    let mut subs: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("{}: cannot list", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .collect();
    subs.sort();
    let mut with_layers = Vec::new();
    for s in subs {
        let v = layers_in(&s)?;
        if !v.is_empty() {
            with_layers.push((s, v));
        }
    }
    match with_layers.len() {
        0 => Ok(Vec::new()),
        1 => {
            let (s, v) = with_layers.remove(0);
            log::info!("merging the chunks of {}", s.display());
            Ok(v)
        }
        _ => bail!(
            "{}: holds no chunk layers itself, and several folders of them ({}), one per farm job: give the folder of the job to merge",
            dir.display(),
            with_layers
                .iter()
                .map(|(s, _)| s.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// Chunk files: the given files, and the chunk layers inside any given
/// folder (or its one job subfolder).
pub fn chunk_files(args: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for a in args {
        if a.is_dir() {
            out.extend(chunks_in(a)?);
        } else {
            out.push(a.clone());
        }
    }
    if out.is_empty() {
        bail!("no chunk layers given (or the folders hold none)");
    }
    Ok(out)
}

/// One chunk read: its weights, what it recorded, and the fdls version.
struct Chunk {
    anim: WeightAnimation,
    provenance: Provenance,
    version: String,
}

fn read_chunk(path: &Path) -> Result<Chunk> {
    let f = path.display();
    let rec = read_recorded(path)?
        .with_context(|| format!("{f}: not written by fdls: not a chunk layer"))?;
    if rec.provenance.stage != Stage::Solve {
        bail!(
            "{f}: an fdls {:?} layer, not a solve chunk",
            rec.provenance.stage.name()
        );
    }
    Ok(Chunk {
        anim: read_weight_layer(path)?,
        provenance: rec.provenance,
        version: rec.version,
    })
}

/// Inputs as (role, content hash), what chunks of one shot must share.
fn input_key(p: &Provenance) -> Vec<(Role, String)> {
    p.inputs
        .iter()
        .map(|i| (i.role.clone(), i.sha256.clone()))
        .collect()
}

/// Errors unless `c` was solved like `first`: same animation, channels,
/// inputs, settings (frames aside) and fdls version.
fn check_same_solve(c: &Chunk, first: &Chunk, path: &Path, first_path: &Path) -> Result<()> {
    if c.anim.anim_path != first.anim.anim_path || c.anim.channels != first.anim.channels {
        bail!(
            "{}: animates {} with other channels than {}",
            path.display(),
            c.anim.anim_path,
            first_path.display()
        );
    }
    if input_key(&c.provenance) != input_key(&first.provenance)
        || !c
            .provenance
            .settings
            .same_except_frames(&first.provenance.settings)
        || c.version != first.version
    {
        bail!(
            "{}: solved from other inputs or settings than {} (a stale chunk from an earlier run?)",
            path.display(),
            first_path.display()
        );
    }
    Ok(())
}

/// The merged frames checked against the frames expected: no gap, no stray.
/// Returns the merged layer's frames setting.
fn check_coverage(have: &[i64], expect: Option<&FrameRange>) -> Result<String> {
    let Some(r) = expect else {
        let gaps: Vec<i64> = (have[0]..=have[have.len() - 1])
            .filter(|f| have.binary_search(f).is_err())
            .collect();
        if !gaps.is_empty() {
            bail!(
                "the chunks leave a gap: frame(s) {} are in no chunk (give --frames if the shot is sparse)",
                ranges_text(&gaps)
            );
        }
        return Ok(ranges_text(have));
    };
    let want: BTreeSet<i64> = r.frames.iter().copied().collect();
    let missing: Vec<i64> = want
        .iter()
        .copied()
        .filter(|f| have.binary_search(f).is_err())
        .collect();
    let stray: Vec<i64> = have.iter().copied().filter(|f| !want.contains(f)).collect();
    if !missing.is_empty() {
        bail!(
            "the chunks leave a gap: frame(s) {} of {:?} are in no chunk",
            ranges_text(&missing),
            r.text
        );
    }
    if !stray.is_empty() {
        bail!(
            "the chunks hold frame(s) {} outside {:?}",
            ranges_text(&stray),
            r.text
        );
    }
    Ok(r.text.clone())
}

/// Merges the chunk layers of one shot; `expect` is the frames they must cover exactly.
pub fn merge_chunks(chunks: &[PathBuf], expect: Option<&FrameRange>) -> Result<Merged> {
    let mut by_frame: BTreeMap<i64, (usize, Vec<f64>)> = BTreeMap::new();
    let mut overlaps: BTreeMap<(usize, usize), Vec<i64>> = BTreeMap::new();
    let mut first: Option<Chunk> = None;
    let mut hashes = Vec::new();
    for (ci, path) in chunks.iter().enumerate() {
        let c = read_chunk(path)?;
        if let Some(f0) = &first {
            check_same_solve(&c, f0, path, &chunks[0])?;
        }
        for (fi, &frame) in c.anim.frames.iter().enumerate() {
            if frame.fract() != 0.0 {
                bail!("{}: frame {frame} is not an integer frame", path.display());
            }
            let k = frame as i64;
            match by_frame.get(&k) {
                Some((other, _)) => overlaps.entry((*other, ci)).or_default().push(k),
                None => {
                    by_frame.insert(k, (ci, c.anim.weights[fi].clone()));
                }
            }
        }
        hashes.push(file_hash(path)?);
        first.get_or_insert(c);
    }
    if !overlaps.is_empty() {
        let text: Vec<String> = overlaps
            .iter()
            .map(|((a, b), fs)| {
                format!(
                    "{} in both {} and {}",
                    ranges_text(fs),
                    chunks[*a].display(),
                    chunks[*b].display()
                )
            })
            .collect();
        bail!("chunks overlap: frame(s) {}", text.join("; "));
    }
    let have: Vec<i64> = by_frame.keys().copied().collect();
    let frames_setting = check_coverage(&have, expect)?;
    let first = first.context("no chunk layers given")?;
    let mut provenance = Provenance::new(Stage::Merge);
    for i in &first.provenance.inputs {
        provenance = provenance.input(i.role.clone(), &i.path, &i.sha256);
    }
    provenance.settings = first.provenance.settings.clone();
    for (ci, (path, h)) in chunks.iter().zip(&hashes).enumerate() {
        provenance = provenance.input(Role::Chunk(ci), path, h);
    }
    let provenance = provenance.with(|s| {
        s.frames = Some(frames_setting);
        s.chunks = Some(chunks.len());
    });
    let animation = WeightAnimation {
        anim_path: first.anim.anim_path,
        channels: first.anim.channels,
        frames: have.iter().map(|&f| f as f64).collect(),
        weights: by_frame.into_values().map(|(_, w)| w).collect(),
    };
    Ok(Merged {
        animation,
        meta: crate::usdio::layer_meta(&chunks[0])?,
        provenance,
        chunks: chunks.to_vec(),
    })
}
