//! Nightly re-solves: which shots of a sequence need solving again, decided
//! from the provenance the last job's merged shot layers record (content
//! hashes of puppet, markers, shot, anchors, jaw edit and model, the
//! settings, the fdls version) against the inputs as they are now.

use std::path::Path;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use super::sequence::{Sequence, ShotEntry, SolveMethod, SolveSettings};
use crate::base::frames::same_frame;
use crate::base::names::NamePatterns;
use crate::provenance::{file_hash, read_recorded, Method, Recorded, Role};

/// What a bundle records about itself (`bundle.json`), for the next `--since`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BundleRecord {
    /// Record format (1).
    pub format: u32,
    /// The fdls that wrote the bundle.
    pub fdls_version: String,
    /// The sequence manifest.
    pub sequence: String,
    /// The job's id (names its chunk folders).
    pub bundle_id: String,
    /// The shots in the job.
    pub shots: Vec<ShotRecord>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
/// One shot of a bundle.
pub struct ShotRecord {
    /// Its name.
    pub name: String,
    /// Its frames (OpenJD range).
    pub frames: String,
    /// The merged shot layer the job writes.
    pub layer: String,
}

impl BundleRecord {
    /// Reads `DIR/bundle.json`.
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
    let mut reasons = input_changes(seq, shot, &rec, model_stale)?;
    let settings = rec.settings();
    let method = match seq.method {
        SolveMethod::Learned => Method::Learned,
        SolveMethod::Qp => Method::Qp,
    };
    if settings.method != Some(method) {
        reasons.push("method".into());
    }
    let neutral_same = match (settings.neutral_frame, shot.neutral_frame) {
        (Some(a), Some(b)) => same_frame(a, b),
        (a, b) => a.is_none() && b.is_none(),
    };
    if !neutral_same {
        reasons.push("neutral frame".into());
    }
    // A layer solved on the anchor frame alone (by an fdls from before
    // anchors averaged their hold) records no hold, and is stale too.
    let solve = seq.solve_for(shot);
    let anchored = shot.neutral_frame.is_some() || shot.anchors.is_some();
    if anchored && !same(settings.anchor_hold_ms, solve.anchor_hold_ms()) {
        reasons.push("anchor averaging".into());
    }
    if shot.anchors.is_some() && !same(settings.anchor_width_mm, solve.anchor_width_mm()) {
        reasons.push("anchor width".into());
    }
    // A layer from before tracking glitches were left out records no threshold.
    if !same(settings.glitch_mm, solve.glitch_mm()) {
        reasons.push("glitch threshold".into());
    }
    if seq.method == SolveMethod::Learned {
        reasons.extend(refinement_changes(settings, &solve));
    } else if settings.other.get("priors") != solve.priors_described().as_ref() {
        reasons.push("priors".into());
    }
    let stabilise = shot
        .stabilise
        .then(|| shot.rigid_markers.clone().unwrap_or_else(|| "auto".into()));
    let norm = |s: Option<&str>| s.map(|s| NamePatterns::parse(s).patterns().to_vec());
    if norm(settings.stabilise.as_deref()) != norm(stabilise.as_deref()) {
        reasons.push("stabilisation".into());
    }
    if norm(settings.exclude_markers.as_deref()) != norm(shot.exclude_markers.as_deref()) {
        reasons.push("excluded markers".into());
    }
    if settings.calibration_frames != shot.calibration_frames.as_ref().map(|r| r.text.clone()) {
        reasons.push("calibration frames".into());
    }
    if settings.frames.as_deref() != Some(seq.shot_frames(shot)?.text.as_str()) {
        reasons.push("frames".into());
    }
    Ok((!reasons.is_empty()).then(|| format!("changed: {}", reasons.join(", "))))
}

/// The learned solve's refinement settings a layer recorded that differ
/// from the shot's `solve` settings now.
fn refinement_changes(
    settings: &crate::provenance::Settings,
    solve: &SolveSettings,
) -> Vec<String> {
    let mut reasons = Vec::new();
    for (what, recorded, now) in [
        ("smoothing", settings.smooth_ms, solve.smooth_ms()),
        ("prior weight", settings.prior_alpha, solve.prior_weight()),
        (
            "marker error",
            settings.marker_error_mm,
            solve.marker_error_mm(),
        ),
    ] {
        if !same(recorded, now) {
            reasons.push(what.into());
        }
    }
    let l1 = settings.other.get("priorL1").and_then(|t| t.parse().ok());
    if !same(Some(l1.unwrap_or(0.0)), solve.sparsity.unwrap_or(0.0)) {
        reasons.push("sparsity".into());
    }
    // Compared as fdls writes them, so `eyeBlink* = 5` is `eyeBlink*=5`. A
    // layer from before `--channel-prior`'s and `--channel-smooth`'s blink
    // defaults weighed and smoothed every channel alike.
    let recorded = |key: &str| settings.other.get(key).map_or("none", String::as_str);
    let channel_prior = solve.channel_prior.clone().unwrap_or_default();
    if recorded("channelPrior") != channel_prior.to_string() {
        reasons.push("channel prior".into());
    }
    // A layer from before the gaze hold (`solve::gaze`) recorded none.
    let hold = channel_prior
        .holds_gaze()
        .then(crate::solve::gaze::described);
    if recorded("gazeHold") != hold.as_deref().unwrap_or("none") {
        reasons.push("gaze hold".into());
    }
    let channel_smooth = solve.channel_smooth.clone().unwrap_or_default();
    if solve.smooth_ms() > 0.0 && recorded("channelSmooth") != channel_smooth.to_string() {
        reasons.push("channel smoothing".into());
    }
    if settings.restabilise != Some(solve.restabilise.unwrap_or(true)) {
        reasons.push("re-stabilisation".into());
    }
    reasons
}

/// Whether a recorded setting is `now` (to the precision a layer keeps it).
fn same(recorded: Option<f64>, now: f64) -> bool {
    recorded.is_some_and(|r| (r - now).abs() <= 1e-9 * (1.0 + now.abs()))
}

/// The inputs of a shot whose content differs from what its layer recorded.
fn input_changes(
    seq: &Sequence,
    shot: &ShotEntry,
    rec: &Recorded,
    model_stale: Option<&str>,
) -> Result<Vec<String>> {
    let mut reasons = Vec::new();
    let mut compare = |role: Role, now: Option<String>| {
        let before = rec.input(&role).map(|i| i.sha256.clone());
        if before != now {
            reasons.push(role.key());
        }
    };
    compare(Role::Puppet, Some(file_hash(&seq.puppet)?));
    compare(Role::Markers, Some(file_hash(&seq.markers)?));
    compare(
        Role::Shot,
        Some(crate::capture::read_track(&shot.markers)?.content_hash),
    );
    compare(
        Role::Anchors,
        shot.anchors.as_deref().map(file_hash).transpose()?,
    );
    compare(Role::Jaw, shot.jaw.as_deref().map(file_hash).transpose()?);
    compare(
        Role::Calibration,
        shot.calibration.as_deref().map(file_hash).transpose()?,
    );
    if seq.method == SolveMethod::Learned {
        if let Some(why) = model_stale {
            reasons.push(format!("model ({why})"));
        } else if let Some(m) = &seq.model {
            compare(Role::Model, Some(file_hash(&m.join("manifest.json"))?));
            compare(
                Role::ModelWeights,
                Some(file_hash(&m.join("model.safetensors"))?),
            );
        }
    }
    Ok(reasons)
}
