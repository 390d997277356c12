//! Provenance every output layer records in `customLayerData["fdls"]`: the
//! fdls version, the stage that wrote it, the command line, a content hash of
//! every input (by [`Role`]) and the [`Settings`] it was made with. Farm
//! re-solves compare these to decide what changed, merges to refuse stale
//! chunks, and later stages to align a shot as it was solved.
//!
//! It is also how fdls recognises its own files: [`check_overwritable`]
//! refuses to replace a layer without fdls provenance, so an artist's file is
//! never overwritten.
//!
//! Everything is typed here and serialised in one place (`to_custom_layer_data`
//! and `read_recorded`), so no other module spells a role or setting key.

use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};

use crate::base::paths;

use anyhow::{Context, Result};
use openusd::sdf::Value;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::base::error::NotOurs;
use crate::base::frames::same_frame;
use crate::usdio::{self, dict};

/// The key under `customLayerData` that marks a layer as written by fdls.
pub const PROVENANCE_KEY: &str = "fdls";

/// sha256 of a file's bytes, hex.
pub fn file_hash(path: &Path) -> Result<String> {
    let mut f =
        std::fs::File::open(path).with_context(|| format!("{}: cannot open", path.display()))?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        let n = f
            .read(&mut buf)
            .with_context(|| format!("{}: read failed", path.display()))?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(format!("{:x}", h.finalize()))
}

/// What an input is to the output that records it.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Role {
    /// The UsdSkel puppet.
    Puppet,
    /// The neutral marker set.
    Markers,
    /// The shot's marker track.
    Shot,
    /// The shot's anchor layer.
    Anchors,
    /// The capture day's neutral calibration take.
    Calibration,
    /// A jaw edit layer the jaw-conditioned solve used.
    Jaw,
    /// A model's manifest.
    Model,
    /// A model's weights.
    ModelWeights,
    /// The solve layer a fine-tune or retarget started from.
    Solve,
    /// A retarget channel map.
    Map,
    /// The character puppet a retarget wrote onto.
    Character,
    /// A ROM animation a model was trained on.
    Rom,
    /// The marker track of a baked training pair.
    BakedMarkers,
    /// The weights layer of a baked training pair.
    BakedWeights,
    /// A layer of a shot stage, strongest first.
    Layer(usize),
    /// A chunk of a merged shot layer.
    Chunk(usize),
    /// A role this fdls does not know (written by a newer one).
    Other(String),
}

impl Role {
    /// The key the role is written under.
    pub fn key(&self) -> String {
        match self {
            Role::Puppet => "puppet".into(),
            Role::Markers => "markers".into(),
            Role::Shot => "shot".into(),
            Role::Anchors => "anchors".into(),
            Role::Calibration => "calibration".into(),
            Role::Jaw => "jaw".into(),
            Role::Model => "model".into(),
            Role::ModelWeights => "model-weights".into(),
            Role::Solve => "solve".into(),
            Role::Map => "map".into(),
            Role::Character => "character".into(),
            Role::Rom => "rom".into(),
            Role::BakedMarkers => "baked-markers".into(),
            Role::BakedWeights => "baked-weights".into(),
            Role::Layer(i) => format!("layer{i}"),
            Role::Chunk(i) => format!("chunk{i:04}"),
            Role::Other(s) => s.clone(),
        }
    }

    /// The role a key names.
    pub fn from_key(key: &str) -> Role {
        let fixed = [
            Role::Puppet,
            Role::Markers,
            Role::Shot,
            Role::Anchors,
            Role::Calibration,
            Role::Jaw,
            Role::Model,
            Role::ModelWeights,
            Role::Solve,
            Role::Map,
            Role::Character,
            Role::Rom,
            Role::BakedMarkers,
            Role::BakedWeights,
        ];
        if let Some(r) = fixed.into_iter().find(|r| r.key() == key) {
            return r;
        }
        let numbered = |prefix: &str| key.strip_prefix(prefix).and_then(|n| n.parse().ok());
        if let Some(i) = numbered("layer") {
            return Role::Layer(i);
        }
        if let Some(i) = numbered("chunk") {
            return Role::Chunk(i);
        }
        Role::Other(key.to_string())
    }
}

impl Serialize for Role {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.serialize_str(&self.key())
    }
}

impl<'de> Deserialize<'de> for Role {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Role, D::Error> {
        Ok(Role::from_key(&String::deserialize(d)?))
    }
}

/// The fdls stage that wrote a layer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Stage {
    /// `fdls solve` (one shot, or one farm chunk of it).
    Solve,
    /// `fdls finetune`.
    Finetune,
    /// `fdls merge` of farm chunks.
    Merge,
    /// A shot stage (`fdls stage`, `solve --stage`).
    ShotStage,
    /// An anchor layer (`fdls anchor`).
    Anchors,
    /// `fdls retarget`.
    Retarget,
    /// A stabilised track (`fdls track stabilise`).
    StabilisedTrack,
    /// The procedural sample's puppet and markers.
    Sample,
    /// The procedural sample's ROM.
    SampleRom,
    /// The procedural sample's truth weights.
    SampleTruth,
    /// Reading inputs for a command that writes no layer (noise, reports).
    Read,
    /// A stage this fdls does not know.
    Other(String),
}

impl Stage {
    /// The name written into the layer.
    pub fn name(&self) -> &str {
        match self {
            Stage::Solve => "solve",
            Stage::Finetune => "finetune",
            Stage::Merge => "merge",
            Stage::ShotStage => "stage",
            Stage::Anchors => "anchors",
            Stage::Retarget => "retarget",
            Stage::StabilisedTrack => "stabilised-track",
            Stage::Sample => "sample",
            Stage::SampleRom => "sample-rom",
            Stage::SampleTruth => "sample-truth",
            Stage::Read => "read",
            Stage::Other(s) => s,
        }
    }

    fn from_name(s: &str) -> Stage {
        [
            Stage::Solve,
            Stage::Finetune,
            Stage::Merge,
            Stage::ShotStage,
            Stage::Anchors,
            Stage::Retarget,
            Stage::StabilisedTrack,
            Stage::Sample,
            Stage::SampleRom,
            Stage::SampleTruth,
            Stage::Read,
        ]
        .into_iter()
        .find(|k| k.name() == s)
        .unwrap_or_else(|| Stage::Other(s.to_string()))
    }
}

/// How a solve layer's weights were computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// The matching solve (per-frame bounded least squares, paper Eq. 2).
    Qp,
    /// The learned solve: region networks, then refinement.
    Learned,
    /// The jaw pass: only the jaw network.
    LearnedJawOnly,
}

impl Method {
    /// The name written into the layer.
    pub fn name(self) -> &'static str {
        match self {
            Method::Qp => "qp",
            Method::Learned => "learned",
            Method::LearnedJawOnly => "learned-jaw-only",
        }
    }

    fn from_name(s: &str) -> Option<Method> {
        [Method::Qp, Method::Learned, Method::LearnedJawOnly]
            .into_iter()
            .find(|m| m.name() == s)
    }
}

/// The settings a layer was made with. Only those that apply are set.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Settings {
    /// How the weights were solved.
    pub method: Option<Method>,
    /// The frames solved (an OpenJD range expression).
    pub frames: Option<String>,
    /// The neutral frame the shot was aligned on.
    pub neutral_frame: Option<f64>,
    /// Kernel width of local anchors, mm (with an anchor layer).
    pub anchor_width_mm: Option<f64>,
    /// How far either side of an anchor frame its held pose was averaged, ms.
    pub anchor_hold_ms: Option<f64>,
    /// The frames of the calibration take its neutral came from.
    pub calibration_frames: Option<String>,
    /// Rigid head stabilisation: the rigid markers' patterns, or `auto`.
    pub stabilise: Option<String>,
    /// The up axis a C3D, TRC or Alembic track was read with, when given.
    pub shot_up_axis: Option<String>,
    /// The markers left out of the shot (`--exclude-markers`), as typed.
    pub exclude_markers: Option<String>,
    /// Channels a fine-tune moved.
    pub channels: Option<Vec<String>>,
    /// Markers a fine-tune matched on.
    pub markers: Option<Vec<String>>,
    /// Temporal smoothness of a fine-tune.
    pub smoothness: Option<f64>,
    /// How many chunks a merge joined.
    pub chunks: Option<usize>,
    /// The learned solve's refinement: `raw` (networks only) or `map`.
    pub refine: Option<String>,
    /// The refinement's prior weight α.
    pub prior_alpha: Option<f64>,
    /// The refinement's expected marker error, mm.
    pub marker_error_mm: Option<f64>,
    /// The temporal term's time scale, ms (0: off).
    pub smooth_ms: Option<f64>,
    /// Whether the learned solve re-stabilised the track rigidly against its
    /// solved poses (`--no-restabilise`: false).
    pub restabilise: Option<bool>,
    /// The tracking-glitch threshold of a solve, mm (`--glitch-mm`; 0: off).
    pub glitch_mm: Option<f64>,
    /// Where the networks ran (`cpu`, `cuda:N`). Recorded, not compared:
    /// chunks of one shot may run on different farm nodes, and the devices
    /// agree to 1e-4 in weights.
    pub device: Option<String>,
    /// Settings this fdls does not know, as text.
    pub other: BTreeMap<String, String>,
}

impl Settings {
    /// Key and text of every setting that is set, as written.
    fn entries(&self) -> Vec<(String, String)> {
        let mut v: Vec<(String, String)> = Vec::new();
        let mut put = |k: &str, val: Option<String>| {
            if let Some(val) = val {
                v.push((k.to_string(), val));
            }
        };
        put("method", self.method.map(|m| m.name().to_string()));
        put("frames", self.frames.clone());
        put("neutralFrame", self.neutral_frame.map(|f| f.to_string()));
        put("anchorWidthMm", self.anchor_width_mm.map(|f| f.to_string()));
        put("anchorHoldMs", self.anchor_hold_ms.map(|f| f.to_string()));
        put("calibrationFrames", self.calibration_frames.clone());
        put("stabilise", self.stabilise.clone());
        put("shotUpAxis", self.shot_up_axis.clone());
        put("excludeMarkers", self.exclude_markers.clone());
        put("channels", self.channels.as_ref().map(|c| c.join(",")));
        put("markers", self.markers.as_ref().map(|c| c.join(",")));
        put("smoothness", self.smoothness.map(|f| f.to_string()));
        put("chunks", self.chunks.map(|n| n.to_string()));
        put("refine", self.refine.clone());
        put("priorAlpha", self.prior_alpha.map(|f| f.to_string()));
        put("markerErrorMm", self.marker_error_mm.map(|f| f.to_string()));
        put("smoothMs", self.smooth_ms.map(|f| f.to_string()));
        put(
            "restabilise",
            self.restabilise
                .map(|on| if on { "on" } else { "off" }.to_string()),
        );
        put("glitchMm", self.glitch_mm.map(|f| f.to_string()));
        put("device", self.device.clone());
        v.extend(self.other.iter().map(|(k, s)| (k.clone(), s.clone())));
        v
    }

    /// The settings of written key/text pairs.
    fn from_entries(entries: impl IntoIterator<Item = (String, String)>) -> Settings {
        let mut s = Settings::default();
        let list = |t: &str| t.split(',').map(str::to_string).collect::<Vec<_>>();
        for (k, t) in entries {
            let num = t.parse::<f64>().ok();
            match k.as_str() {
                "method" if Method::from_name(&t).is_some() => s.method = Method::from_name(&t),
                "frames" => s.frames = Some(t),
                "neutralFrame" if num.is_some() => s.neutral_frame = num,
                "anchorWidthMm" if num.is_some() => s.anchor_width_mm = num,
                "anchorHoldMs" if num.is_some() => s.anchor_hold_ms = num,
                "calibrationFrames" => s.calibration_frames = Some(t),
                "stabilise" => s.stabilise = Some(t),
                "shotUpAxis" => s.shot_up_axis = Some(t),
                "excludeMarkers" => s.exclude_markers = Some(t),
                "channels" => s.channels = Some(list(&t)),
                "markers" => s.markers = Some(list(&t)),
                "smoothness" if num.is_some() => s.smoothness = num,
                "chunks" if t.parse::<usize>().is_ok() => s.chunks = t.parse().ok(),
                "refine" => s.refine = Some(t),
                "priorAlpha" if num.is_some() => s.prior_alpha = num,
                "markerErrorMm" if num.is_some() => s.marker_error_mm = num,
                "smoothMs" if num.is_some() => s.smooth_ms = num,
                "restabilise" if t == "on" || t == "off" => s.restabilise = Some(t == "on"),
                "glitchMm" if num.is_some() => s.glitch_mm = num,
                "device" => s.device = Some(t),
                _ => {
                    s.other.insert(k, t);
                }
            }
        }
        s
    }

    /// Whether two layers were made with the same settings, frames and
    /// device aside (what chunks of one shot must share). Numbers compare
    /// as values.
    pub fn same_except_frames(&self, other: &Settings) -> bool {
        let close = |a: Option<f64>, b: Option<f64>| match (a, b) {
            (Some(a), Some(b)) => same_frame(a, b),
            (a, b) => a.is_none() && b.is_none(),
        };
        self.method == other.method
            && close(self.neutral_frame, other.neutral_frame)
            && close(self.anchor_width_mm, other.anchor_width_mm)
            && close(self.anchor_hold_ms, other.anchor_hold_ms)
            && self.calibration_frames == other.calibration_frames
            && self.stabilise == other.stabilise
            && self.shot_up_axis == other.shot_up_axis
            && self.channels == other.channels
            && self.markers == other.markers
            && close(self.smoothness, other.smoothness)
            && self.refine == other.refine
            && close(self.prior_alpha, other.prior_alpha)
            && close(self.marker_error_mm, other.marker_error_mm)
            && close(self.smooth_ms, other.smooth_ms)
            && self.restabilise == other.restabilise
            && close(self.glitch_mm, other.glitch_mm)
            && self.other == other.other
    }
}

/// One input file of an output, with its content hash.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Input {
    /// What the file is to the output.
    pub role: Role,
    /// The path as given.
    pub path: PathBuf,
    /// sha256 of its bytes (for tracks: of the decoded samples).
    pub sha256: String,
}

/// What an output records about how it was made.
#[derive(Debug, Clone)]
pub struct Provenance {
    /// The stage that wrote it.
    pub stage: Stage,
    /// The command line, shell-quoted.
    pub command: String,
    /// Its inputs, in the order they were read.
    pub inputs: Vec<Input>,
    /// The settings it was made with.
    pub settings: Settings,
}

impl Provenance {
    /// A new record for `stage`, with this process's command line.
    pub fn new(stage: Stage) -> Self {
        let command = std::env::args()
            .map(|a| shell_quote(&a))
            .collect::<Vec<_>>()
            .join(" ");
        Provenance {
            stage,
            command,
            inputs: Vec::new(),
            settings: Settings::default(),
        }
    }

    /// Adds an input.
    pub fn input(mut self, role: Role, path: &Path, sha256: &str) -> Self {
        self.inputs.push(Input {
            role,
            path: path.to_path_buf(),
            sha256: sha256.to_string(),
        });
        self
    }

    /// Changes the settings.
    pub fn with(mut self, change: impl FnOnce(&mut Settings)) -> Self {
        change(&mut self.settings);
        self
    }

    /// The input of a role, if recorded.
    pub fn input_of(&self, role: &Role) -> Option<&Input> {
        self.inputs.iter().find(|i| &i.role == role)
    }

    /// The `customLayerData` dictionary of the layer `layer`:
    /// `{ fdls = { ... } }`. Input paths are recorded relative to the layer's
    /// folder (absolute ones as given), so the layer and its inputs can move
    /// together and be read from any working directory.
    pub fn to_custom_layer_data(&self, layer: &Path) -> Value {
        let dir = paths::folder_of(layer);
        let inputs: Vec<(String, Value)> = self
            .inputs
            .iter()
            .map(|i| {
                let recorded = paths::record_in(&i.path, dir);
                (
                    i.role.key(),
                    dict(vec![
                        ("path", Value::String(recorded.display().to_string())),
                        ("sha256", Value::String(i.sha256.clone())),
                    ]),
                )
            })
            .collect();
        let settings: Vec<(String, Value)> = self
            .settings
            .entries()
            .into_iter()
            .map(|(k, v)| (k, Value::String(v)))
            .collect();
        let owned = |v: Vec<(String, Value)>| {
            Value::Dictionary(v.into_iter().collect::<std::collections::HashMap<_, _>>())
        };
        dict(vec![(
            PROVENANCE_KEY,
            dict(vec![
                (
                    "version",
                    Value::String(env!("CARGO_PKG_VERSION").to_string()),
                ),
                ("stage", Value::String(self.stage.name().to_string())),
                (PATHS_KEY, Value::String(PATHS_RELATIVE_TO_LAYER.into())),
                ("command", Value::String(self.command.clone())),
                ("inputs", owned(inputs)),
                ("settings", owned(settings)),
            ]),
        )])
    }
}

/// The provenance a layer recorded, with the fdls version that wrote it.
#[derive(Debug, Clone)]
pub struct Recorded {
    /// The fdls version that wrote the layer.
    pub version: String,
    /// What it recorded.
    pub provenance: Provenance,
}

impl Recorded {
    /// The input of a role, if recorded.
    pub fn input(&self, role: &Role) -> Option<&Input> {
        self.provenance.input_of(role)
    }

    /// The settings the layer was made with.
    pub fn settings(&self) -> &Settings {
        &self.provenance.settings
    }
}

/// Where a layer's recorded input paths are relative to: `layer` (its
/// folder); layers written before fdls recorded it hold working-directory paths.
const PATHS_KEY: &str = "pathsRelativeTo";
const PATHS_RELATIVE_TO_LAYER: &str = "layer";

/// Reads the provenance of a layer fdls wrote (None: not an fdls layer).
/// Input paths come back as paths to open from the working directory.
pub fn read_recorded(path: &Path) -> Result<Option<Recorded>> {
    let Some(d) = usdio::custom_layer_data(path)? else {
        return Ok(None);
    };
    let Some(Value::Dictionary(f)) = d.get(PROVENANCE_KEY) else {
        return Ok(None);
    };
    let text = |v: Option<&Value>| v.and_then(usdio::token).unwrap_or_default();
    let sorted = |v: Option<&Value>| -> Vec<(String, Value)> {
        let Some(Value::Dictionary(m)) = v else {
            return Vec::new();
        };
        let mut e: Vec<(String, Value)> = m.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        e.sort_by(|a, b| a.0.cmp(&b.0));
        e
    };
    let relative_to_layer = text(f.get(PATHS_KEY)) == PATHS_RELATIVE_TO_LAYER;
    let inputs = sorted(f.get("inputs"))
        .into_iter()
        .filter_map(|(role, v)| match v {
            Value::Dictionary(i) => Some(Input {
                role: Role::from_key(&role),
                path: if relative_to_layer {
                    paths::resolve_from(Path::new(&text(i.get("path"))), paths::folder_of(path))
                } else {
                    PathBuf::from(text(i.get("path")))
                },
                sha256: text(i.get("sha256")),
            }),
            _ => None,
        })
        .collect();
    let settings = Settings::from_entries(
        sorted(f.get("settings"))
            .into_iter()
            .map(|(k, v)| (k, text(Some(&v)))),
    );
    Ok(Some(Recorded {
        version: text(f.get("version")),
        provenance: Provenance {
            stage: Stage::from_name(&text(f.get("stage"))),
            command: text(f.get("command")),
            inputs,
            settings,
        },
    }))
}

/// Refuses `layer` when its provenance names a shot other than `shot` (told
/// apart by the sha256 of the decoded samples, so the same capture in another
/// format still matches): numbers or edits of one shot's solve against
/// another's markers mean nothing. Layers without provenance (an artist's
/// edit, a truth from elsewhere) are not checked.
pub fn check_made_from_shot(layer: &Path, shot: &Path, shot_sha256: &str) -> Result<()> {
    let Some(rec) = read_recorded(layer)? else {
        return Ok(());
    };
    match rec.input(&Role::Shot) {
        Some(i) if i.sha256 != shot_sha256 => anyhow::bail!(
            "{}: was made from the shot {}, not from {} (their marker samples differ); give the shot it was made from",
            layer.display(),
            i.path.display(),
            shot.display()
        ),
        _ => Ok(()),
    }
}

/// Errors ([`NotOurs`]) unless `path` is absent or a USD layer that fdls
/// wrote (it carries fdls provenance). Non-USD files fdls writes (reports,
/// JSON) are checked with [`check_overwritable_json`] or by their callers.
pub fn check_overwritable(path: &Path) -> Result<()> {
    if !path.exists() {
        return Ok(());
    }
    if path.is_dir() {
        anyhow::bail!("{}: is a directory, not a layer file", path.display());
    }
    check_writable(path)?;
    let ours = usdio::custom_layer_data(path)
        .map(|d| d.map(|d| d.contains_key(PROVENANCE_KEY)).unwrap_or(false))
        .unwrap_or(false);
    if !ours {
        return Err(NotOurs {
            path: path.to_path_buf(),
            why: "no fdls provenance in its customLayerData".into(),
        }
        .into());
    }
    Ok(())
}

/// For JSON files fdls writes (model manifests, noise models, bundle
/// records): errors unless `path` is absent or a JSON object carrying `key`.
pub fn check_overwritable_json(path: &Path, key: &str) -> Result<()> {
    if !path.exists() {
        return Ok(());
    }
    check_writable(path)?;
    let ours = std::fs::read_to_string(path)
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .is_some_and(|v| v.get(key).is_some());
    if !ours {
        return Err(NotOurs {
            path: path.to_path_buf(),
            why: format!("not a JSON file with {key:?}"),
        }
        .into());
    }
    Ok(())
}

/// A read-only file is someone's decision to keep it: refused, never replaced.
pub fn check_writable(path: &Path) -> Result<()> {
    let readonly = std::fs::metadata(path)
        .map(|m| m.permissions().readonly())
        .unwrap_or(false);
    if readonly {
        return Err(crate::base::error::ReadOnly {
            path: path.to_path_buf(),
        }
        .into());
    }
    Ok(())
}

/// The output guard a command runs before it writes anything: no output is
/// one of its inputs or another of its outputs (the same file, links
/// resolved), whatever the spelling of the paths.
pub fn check_outputs(outputs: &[&Path], inputs: &[&Path]) -> Result<()> {
    let inputs: Vec<(&Path, PathBuf)> = inputs.iter().map(|p| (*p, resolved(p))).collect();
    let mut seen: Vec<(&Path, PathBuf)> = Vec::new();
    for out in outputs {
        let o = resolved(out);
        if let Some((inp, _)) = inputs.iter().find(|(_, r)| *r == o) {
            anyhow::bail!(
                "{}: is also this command's input {}; write the output to another file",
                out.display(),
                inp.display()
            );
        }
        if let Some((other, _)) = seen.iter().find(|(_, r)| *r == o) {
            anyhow::bail!(
                "{}: is given as two outputs (also as {})",
                out.display(),
                other.display()
            );
        }
        seen.push((out, o));
    }
    Ok(())
}

/// A path with links and `..` resolved: the file itself when it exists,
/// else its folder's resolved path joined with its name.
fn resolved(p: &Path) -> PathBuf {
    if let Ok(c) = std::fs::canonicalize(p) {
        return c;
    }
    let abs = std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf());
    match (abs.parent(), abs.file_name()) {
        (Some(dir), Some(name)) => std::fs::canonicalize(dir)
            .map(|d| d.join(name))
            .unwrap_or(abs.clone()),
        _ => abs,
    }
}

/// POSIX shell quoting: words of safe characters as they are, others in single quotes.
pub fn shell_quote(s: &str) -> String {
    if !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_./=:,@+".contains(c))
    {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roles_and_settings_round_trip_through_their_text() {
        for r in [
            Role::Puppet,
            Role::ModelWeights,
            Role::BakedMarkers,
            Role::Layer(3),
            Role::Chunk(12),
            Role::Calibration,
            Role::Other("cameraRig".into()),
        ] {
            assert_eq!(Role::from_key(&r.key()), r);
        }
        assert_eq!(Role::Chunk(7).key(), "chunk0007");
        let s = Settings {
            method: Some(Method::LearnedJawOnly),
            frames: Some("1001-1010".into()),
            neutral_frame: Some(1001.0),
            anchor_width_mm: Some(4.0),
            channels: Some(vec!["jawOpen".into(), "mouthClose".into()]),
            chunks: Some(3),
            restabilise: Some(false),
            glitch_mm: Some(8.0),
            device: Some("cuda:1".into()),
            ..Default::default()
        };
        let back = Settings::from_entries(s.entries());
        assert_eq!(back, s);
        let mut other = back.clone();
        other.frames = Some("1011-1020".into());
        // Chunks may be solved on other devices (they agree to 1e-4)...
        other.device = Some("cpu".into());
        assert!(s.same_except_frames(&other));
        // ...but not with and without the re-stabilisation.
        other.restabilise = Some(true);
        assert!(!s.same_except_frames(&other));
        other.restabilise = Some(false);
        // ...nor with another glitch threshold.
        other.glitch_mm = Some(0.0);
        assert!(!s.same_except_frames(&other));
        other.glitch_mm = Some(8.0);
        other.neutral_frame = Some(1002.0);
        assert!(!s.same_except_frames(&other));
    }

    #[test]
    fn shell_quoting() {
        assert_eq!(shell_quote("a/b.usda"), "a/b.usda");
        assert_eq!(shell_quote("it's"), "'it'\\''s'");
        assert_eq!(shell_quote(""), "''");
    }
}
