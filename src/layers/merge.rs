//! Merging chunk layers: the layers a farm's chunked solve tasks wrote for
//! one shot become one shot layer, identical in content to a single
//! whole-shot solve. Gaps, overlaps, stray frames and chunks solved from
//! different inputs are errors, not papered over.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{bail, Context, Result};

use super::{read_weight_layer, LayerMeta, WeightAnimation};
use crate::capture::frames::FrameRange;
use crate::provenance::{file_hash, read_recorded, Provenance};

pub struct Merged {
    pub animation: WeightAnimation,
    pub meta: LayerMeta,
    pub provenance: Provenance,
    pub chunks: Vec<PathBuf>,
}

/// Chunk files: the given files, and the `.usda`/`.usdc` files inside any given folder.
pub fn chunk_files(args: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for a in args {
        if a.is_dir() {
            let mut v: Vec<PathBuf> = std::fs::read_dir(a)
                .with_context(|| format!("{}: cannot list", a.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| {
                    p.extension().is_some_and(|e| e == "usda" || e == "usdc")
                        && !p
                            .file_name()
                            .is_some_and(|n| n.to_string_lossy().starts_with('.'))
                })
                .collect();
            v.sort();
            out.extend(v);
        } else {
            out.push(a.clone());
        }
    }
    if out.is_empty() {
        bail!("no chunk layers given (or the folders hold none)");
    }
    Ok(out)
}

/// Compact text of sorted integer frames, e.g. `1001-1010,1020`.
fn ranges(frames: &[i64]) -> String {
    let mut parts = Vec::new();
    let mut i = 0;
    while i < frames.len() {
        let mut j = i;
        while j + 1 < frames.len() && frames[j + 1] == frames[j] + 1 {
            j += 1;
        }
        parts.push(if i == j {
            frames[i].to_string()
        } else {
            format!("{}-{}", frames[i], frames[j])
        });
        i = j + 1;
    }
    parts.join(",")
}

pub fn merge_chunks(chunks: &[PathBuf], expect: Option<&FrameRange>) -> Result<Merged> {
    let mut by_frame: BTreeMap<i64, (usize, Vec<f64>)> = BTreeMap::new();
    let mut first: Option<(WeightAnimation, Provenance, String)> = None;
    let mut overlaps: BTreeMap<(usize, usize), Vec<i64>> = BTreeMap::new();
    let mut provenance = Provenance::new("merge");
    for (ci, path) in chunks.iter().enumerate() {
        let f = path.display();
        let rec = read_recorded(path)?
            .with_context(|| format!("{f}: not written by fdls: not a chunk layer"))?;
        if rec.provenance.stage != "solve" {
            bail!(
                "{f}: an fdls {:?} layer, not a solve chunk",
                rec.provenance.stage
            );
        }
        let a = read_weight_layer(path)?;
        // What must agree between chunks: inputs and settings other than the frames.
        let key = |p: &Provenance| -> String {
            let mut k: Vec<String> = p
                .inputs
                .iter()
                .map(|i| format!("{}={}", i.role, i.sha256))
                .collect();
            k.extend(
                p.settings
                    .iter()
                    .filter(|(k, _)| k != "frames")
                    .map(|(k, v)| format!("{k}={v}")),
            );
            k.join(";")
        };
        match &first {
            None => {
                for i in &rec.provenance.inputs {
                    provenance = provenance.input(&i.role, &i.path, &i.sha256);
                }
                for (k, v) in rec
                    .provenance
                    .settings
                    .iter()
                    .filter(|(k, _)| k != "frames")
                {
                    provenance = provenance.setting(k, v);
                }
                first = Some((a.clone(), rec.provenance.clone(), rec.version.clone()));
            }
            Some((a0, p0, v0)) => {
                if a.anim_path != a0.anim_path || a.channels != a0.channels {
                    bail!(
                        "{f}: animates {} with other channels than {}",
                        a.anim_path,
                        chunks[0].display()
                    );
                }
                if key(&rec.provenance) != key(p0) || rec.version != *v0 {
                    bail!(
                        "{f}: solved from other inputs or settings than {} (a stale chunk from an earlier run?)",
                        chunks[0].display()
                    );
                }
            }
        }
        for (fi, &frame) in a.frames.iter().enumerate() {
            if frame.fract() != 0.0 {
                bail!("{f}: frame {frame} is not an integer frame");
            }
            let k = frame as i64;
            if let Some((other, _)) = by_frame.get(&k) {
                overlaps.entry((*other, ci)).or_default().push(k);
                continue;
            }
            by_frame.insert(k, (ci, a.weights[fi].clone()));
        }
        provenance = provenance.input(&format!("chunk{ci:04}"), path, &file_hash(path)?);
    }
    if !overlaps.is_empty() {
        let text: Vec<String> = overlaps
            .iter()
            .map(|((a, b), fs)| {
                format!(
                    "{} in both {} and {}",
                    ranges(fs),
                    chunks[*a].display(),
                    chunks[*b].display()
                )
            })
            .collect();
        bail!("chunks overlap: frame(s) {}", text.join("; "));
    }
    let have: Vec<i64> = by_frame.keys().copied().collect();
    if let Some(r) = expect {
        let want: std::collections::BTreeSet<i64> = r.frames.iter().copied().collect();
        let missing: Vec<i64> = want
            .iter()
            .copied()
            .filter(|f| !by_frame.contains_key(f))
            .collect();
        let stray: Vec<i64> = have.iter().copied().filter(|f| !want.contains(f)).collect();
        if !missing.is_empty() {
            bail!(
                "the chunks leave a gap: frame(s) {} of {:?} are in no chunk",
                ranges(&missing),
                r.text
            );
        }
        if !stray.is_empty() {
            bail!(
                "the chunks hold frame(s) {} outside {:?}",
                ranges(&stray),
                r.text
            );
        }
        provenance = provenance.setting("frames", &r.text);
    } else {
        let gaps: Vec<i64> = (have[0]..=have[have.len() - 1])
            .filter(|f| !by_frame.contains_key(f))
            .collect();
        if !gaps.is_empty() {
            bail!(
                "the chunks leave a gap: frame(s) {} are in no chunk (give --frames if the shot is sparse)",
                ranges(&gaps)
            );
        }
        provenance = provenance.setting("frames", ranges(&have));
    }
    let (a0, _, _) = first.expect("at least one chunk");
    let stage = crate::usdio::open_stage(&chunks[0])?;
    let rate = stage
        .stage_metadata("timeCodesPerSecond")
        .ok()
        .flatten()
        .and_then(|v| crate::usdio::scalar_f64(&v))
        .unwrap_or(24.0);
    let meta = LayerMeta {
        time_codes_per_second: rate,
        units: crate::usdio::stage_units(&stage, &chunks[0])?,
    };
    let animation = WeightAnimation {
        anim_path: a0.anim_path,
        channels: a0.channels,
        frames: have.iter().map(|&f| f as f64).collect(),
        weights: by_frame.into_values().map(|(_, w)| w).collect(),
    };
    Ok(Merged {
        animation,
        meta,
        provenance: provenance.setting("chunks", chunks.len()),
        chunks: chunks.to_vec(),
    })
}
