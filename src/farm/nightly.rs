//! Nightly re-solves: which shots of a sequence need solving again, decided
//! from the provenance the last job's merged shot layers record (content
//! hashes of puppet, markers, shot, anchors, jaw edit and model, the
//! settings, the fdls version) against the inputs as they are now.

use std::path::Path;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use super::sequence::{Sequence, ShotEntry, SolveMethod};
use crate::provenance::{file_hash, read_recorded};

/// What a bundle records about itself (`bundle.json`), for the next `--since`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BundleRecord {
    pub format: u32,
    pub fdls_version: String,
    pub sequence: String,
    pub bundle_id: String,
    pub shots: Vec<ShotRecord>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ShotRecord {
    pub name: String,
    pub frames: String,
    /// The merged shot layer the job writes.
    pub layer: String,
}

impl BundleRecord {
    pub fn read(dir: &Path) -> Result<BundleRecord> {
        let p = dir.join("bundle.json");
        let text = std::fs::read_to_string(&p)
            .with_context(|| format!("{}: cannot read (not an fdls job bundle?)", p.display()))?;
        serde_json::from_str(&text)
            .with_context(|| format!("{}: not an fdls bundle record", p.display()))
    }
}

/// Why `shot` needs re-solving since the job recorded in `prev` (None: it does not).
pub fn shot_change(
    seq: &Sequence,
    shot: &ShotEntry,
    prev: &BundleRecord,
    model_stale: Option<&str>,
) -> Result<Option<String>> {
    let Some(rec_shot) = prev.shots.iter().find(|s| s.name == shot.name) else {
        return Ok(Some("not in the previous job".into()));
    };
    let layer = Path::new(&rec_shot.layer);
    if !layer.exists() {
        return Ok(Some(format!("{} was never written", layer.display())));
    }
    let Some(rec) = read_recorded(layer)? else {
        return Ok(Some(format!("{} has no fdls provenance", layer.display())));
    };
    if rec.version != env!("CARGO_PKG_VERSION") {
        return Ok(Some(format!("solved by fdls {}", rec.version)));
    }
    let mut reasons = Vec::new();
    let mut compare = |role: &str, now: Option<String>| {
        let before = rec.input(role).map(|i| i.sha256.clone());
        if before != now {
            reasons.push(role.to_string());
        }
    };
    compare("puppet", Some(file_hash(&seq.puppet)?));
    compare("markers", Some(file_hash(&seq.markers)?));
    compare(
        "shot",
        Some(crate::capture::read_track(&shot.markers)?.content_hash),
    );
    compare(
        "anchors",
        shot.anchors.as_deref().map(file_hash).transpose()?,
    );
    compare("jaw", shot.jaw.as_deref().map(file_hash).transpose()?);
    if seq.method == SolveMethod::Learned {
        if let Some(why) = model_stale {
            reasons.push(format!("model ({why})"));
        } else if let Some(m) = &seq.model {
            compare("model", Some(file_hash(&m.join("manifest.json"))?));
            compare(
                "model-weights",
                Some(file_hash(&m.join("model.safetensors"))?),
            );
        }
    }
    let method = match seq.method {
        SolveMethod::Learned => "learned",
        SolveMethod::Qp => "qp",
    };
    if rec.setting("method") != Some(method) {
        reasons.push("method".into());
    }
    if rec.setting("neutralFrame").map(str::to_string) != shot.neutral_frame.map(|f| f.to_string())
    {
        reasons.push("neutral frame".into());
    }
    if rec.setting("frames").map(str::to_string) != Some(seq.shot_frames(shot)?) {
        reasons.push("frames".into());
    }
    Ok((!reasons.is_empty()).then(|| format!("changed: {}", reasons.join(", "))))
}
