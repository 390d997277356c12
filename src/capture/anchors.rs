//! Anchor annotations: the USD layer in which artists record anchor poses
//! (paper §4.4.2), schema `fdlsAnchors` version 1 (`schemas/fdls-anchors.md`).
//!
//! An anchor is a shot frame plus the weights w_a the artist says it shows.
//! The layer holds one `Scope` per anchor under `/FdlsAnchors`, in the order
//! they apply: the first is the global anchor (q = 1 on every frame), later
//! ones are local (weighted by pose similarity). A later anchor may be
//! partial: it speaks only for the channels the artist set, and so corrects
//! only the markers they move (version 2 of the schema; a layer without one
//! stays version 1, which older fdls reads). This module reads and writes
//! that layer and resolves it against a puppet's channels; the alignment
//! itself is `solve::align`.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{bail, Context, Result};
use openusd::sdf::{Specifier, Value};
use openusd::usd::PrimPredicate;

use crate::base::frames::{same_frame, Frame};
use crate::provenance::Provenance;
use crate::usdio::{self, tokens, AttrSpec, LayerBuilder};

/// The prim that holds a layer's anchors.
pub const ROOT: &str = "/FdlsAnchors";
/// The newest `fdlsAnchors` schema version, which this fdls reads and
/// writes where a layer has a partial anchor.
pub const SCHEMA_VERSION: i64 = 2;
/// The version a layer without partial anchors is written as: older fdls
/// reads it, and would apply a partial anchor to the whole face unawares.
const WHOLE_FACE_VERSION: i64 = 1;

/// An anchor as the alignment uses it: a frame and one weight per channel
/// of the puppet (paper Eq. 5's w_a).
#[derive(Debug, Clone, PartialEq)]
pub struct Anchor {
    /// The shot frame the pose is at.
    pub frame: Frame,
    /// One weight per channel of the puppet.
    pub weights: Vec<f64>,
    /// The channels a partial anchor speaks for (indices); empty for an
    /// anchor of the whole face.
    pub partial: Vec<usize>,
}

impl Anchor {
    /// The neutral anchor (w_a = 0) at `frame`: what `--neutral-frame` means.
    pub fn neutral(frame: Frame, channels: usize) -> Anchor {
        Anchor {
            frame,
            weights: vec![0.0; channels],
            partial: Vec::new(),
        }
    }
}

/// Where an anchor's weights came from (kept so `anchor list` can say it).
#[derive(Debug, Clone, PartialEq)]
pub enum AnchorSource {
    /// w_a = 0: a neutral-ish frame.
    Neutral,
    /// Copied from a weight layer at a frame.
    Layer {
        /// The layer, as given.
        path: String,
        /// Its frame the weights were taken from.
        frame: Frame,
        /// The channels then set by hand (`--set` beside `--weights`), as
        /// typed; empty when none.
        edits: String,
    },
    /// Typed in by the artist.
    Typed,
}

impl AnchorSource {
    fn token(&self) -> &'static str {
        match self {
            AnchorSource::Neutral => "neutral",
            AnchorSource::Layer { .. } => "layer",
            AnchorSource::Typed => "typed",
        }
    }

    /// In words, for `anchor list`.
    pub fn describe(&self) -> String {
        match self {
            AnchorSource::Neutral => "neutral".into(),
            AnchorSource::Layer { path, frame, edits } if edits.is_empty() => {
                format!("from {path} at frame {frame}")
            }
            AnchorSource::Layer { path, frame, edits } => {
                format!("from {path} at frame {frame}, with {edits}")
            }
            AnchorSource::Typed => "typed in".into(),
        }
    }
}

/// One anchor pose as annotated: weights by channel name (channels not named are 0).
#[derive(Debug, Clone, PartialEq)]
pub struct AnchorPose {
    /// The shot frame.
    pub frame: Frame,
    /// w_a by channel name.
    pub weights: BTreeMap<String, f64>,
    /// Where the weights came from.
    pub source: AnchorSource,
    /// A partial anchor's channels (those the artist set); empty when it is
    /// an anchor of the whole face.
    pub partial: Vec<String>,
}

impl AnchorPose {
    /// The prim name of this anchor, e.g. `frame_1051` (`frame_1051_5` for 1051.5).
    pub fn prim_name(&self) -> String {
        let s = format!("{}", self.frame).replace(['.', '-'], "_");
        format!("frame_{s}")
    }
}

/// The anchor layer of a shot, in application order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct AnchorSet {
    /// The anchors, the global one first.
    pub anchors: Vec<AnchorPose>,
}

impl AnchorSet {
    /// Reads an anchor layer (composed, so an artist's layer over it counts).
    pub fn read(path: &Path) -> Result<AnchorSet> {
        crate::base::error::naming_file(Self::read_layer(path), path)
    }

    fn read_layer(path: &Path) -> Result<AnchorSet> {
        let f = path.display();
        let stage = usdio::open_stage(path)?;
        let mut prims = Vec::new();
        stage.traverse(PrimPredicate::ALL, |p| prims.push(p.as_str().to_string()))?;
        if !prims.iter().any(|p| p == ROOT) {
            bail!("{f}: no {ROOT} prim: not an fdls anchor layer");
        }
        let root = stage.prim(ROOT)?;
        let version = root
            .attribute("fdls:schemaVersion")
            .get::<Value>()?
            .and_then(|v| usdio::scalar_f64(&v));
        match version {
            Some(v) if v.fract() == 0.0 && (1..=SCHEMA_VERSION).contains(&(v as i64)) => {}
            Some(v) => bail!(
                "{f}: anchor schema version {v} is not supported (this fdls reads versions 1-{SCHEMA_VERSION})"
            ),
            None => bail!("{f}: {ROOT} has no fdls:schemaVersion: not an fdls anchor layer"),
        }
        let children: Vec<String> = prims
            .into_iter()
            .filter(|p| {
                p.strip_prefix(ROOT)
                    .and_then(|r| r.strip_prefix('/'))
                    .is_some_and(|r| !r.is_empty() && !r.contains('/'))
            })
            .collect();
        // Traversal follows the prims' authored order, which is application order.
        let mut anchors = Vec::new();
        for p in children {
            let prim = stage.prim(p.as_str())?;
            let get =
                |name: &str| -> Result<Option<Value>> { Ok(prim.attribute(name).get::<Value>()?) };
            let frame = get("fdls:anchor:frame")?
                .and_then(|v| usdio::scalar_f64(&v))
                .with_context(|| format!("{f}: {p} has no fdls:anchor:frame"))?;
            let channels = get("fdls:anchor:channels")?
                .and_then(|v| usdio::token_array(&v))
                .unwrap_or_default();
            let weights = get("fdls:anchor:weights")?
                .and_then(|v| usdio::float_array(&v))
                .unwrap_or_default();
            if channels.len() != weights.len() {
                bail!(
                    "{f}: {p}: {} channels but {} weights",
                    channels.len(),
                    weights.len()
                );
            }
            if let Some((c, w)) = channels.iter().zip(&weights).find(|(_, w)| !w.is_finite()) {
                bail!("{f}: {p}: weight of {c} is {w}");
            }
            let source = match get("fdls:anchor:source")?
                .and_then(|v| usdio::token(&v))
                .as_deref()
            {
                Some("neutral") => AnchorSource::Neutral,
                Some("layer") => AnchorSource::Layer {
                    path: get("fdls:anchor:sourceLayer")?
                        .and_then(|v| usdio::token(&v))
                        .unwrap_or_default(),
                    frame: get("fdls:anchor:sourceFrame")?
                        .and_then(|v| usdio::scalar_f64(&v))
                        .unwrap_or(frame),
                    edits: get("fdls:anchor:sourceEdits")?
                        .and_then(|v| usdio::token(&v))
                        .unwrap_or_default(),
                },
                _ => AnchorSource::Typed,
            };
            let partial = get("fdls:anchor:partialChannels")?
                .and_then(|v| usdio::token_array(&v))
                .unwrap_or_default();
            if let Some(c) = partial.iter().find(|c| !channels.contains(c)) {
                bail!("{f}: {p}: partial channel {c} has no weight in fdls:anchor:channels");
            }
            anchors.push(AnchorPose {
                frame,
                weights: channels.into_iter().zip(weights).collect(),
                source,
                partial,
            });
        }

        let mut seen = std::collections::HashSet::new();
        for a in &anchors {
            if !seen.insert(a.prim_name()) {
                bail!("{f}: two anchors at frame {}", a.frame);
            }
        }
        let set = AnchorSet { anchors };
        set.check_first_whole(path)?;
        Ok(set)
    }

    /// That the first anchor is of the whole face: it aligns every marker of
    /// every frame, which a partial anchor's few markers cannot.
    pub fn check_first_whole(&self, file: &Path) -> Result<()> {
        match self.anchors.first().filter(|a| !a.partial.is_empty()) {
            Some(first) => bail!(
                "{}: the first anchor (frame {}) would be partial, but the first anchor aligns the whole face: put a whole-face anchor (e.g. `--neutral`) first",
                file.display(),
                first.frame
            ),
            None => Ok(()),
        }
    }

    /// Writes the layer atomically; refuses to replace a file fdls did not write.
    pub fn write(&self, path: &Path, prov: &Provenance) -> Result<()> {
        crate::provenance::check_overwritable(path)?;
        let mut b = LayerBuilder::new();
        b.layer_meta(tokens::CUSTOM_LAYER_DATA, prov.to_custom_layer_data(path));
        b.prim(ROOT, Specifier::Def, Some(tokens::SCOPE))?;
        // Every attribute of the schema is custom and uniform.
        let put = |b: &mut LayerBuilder, prim: &str, name: &str, ty: &str, v: Value| {
            b.attr(prim, AttrSpec::new(name, ty).uniform().custom(), v)
                .map(|_| ())
        };
        let has_partial = self.anchors.iter().any(|a| !a.partial.is_empty());
        let version = Value::Int(if has_partial {
            SCHEMA_VERSION
        } else {
            WHOLE_FACE_VERSION
        } as i32);
        put(&mut b, ROOT, "fdls:schemaVersion", "int", version)?;
        for a in &self.anchors {
            let p = format!("{ROOT}/{}", a.prim_name());
            b.prim(&p, Specifier::Def, Some(tokens::SCOPE))?;
            let frame = Value::Double(a.frame);
            put(&mut b, &p, "fdls:anchor:frame", "double", frame)?;
            let source = Value::Token(a.source.token().into());
            put(&mut b, &p, "fdls:anchor:source", "token", source)?;
            if let AnchorSource::Layer { path, frame, edits } = &a.source {
                let layer = Value::String(path.clone());
                put(&mut b, &p, "fdls:anchor:sourceLayer", "string", layer)?;
                let at = Value::Double(*frame);
                put(&mut b, &p, "fdls:anchor:sourceFrame", "double", at)?;
                if !edits.is_empty() {
                    let edits = Value::String(edits.clone());
                    put(&mut b, &p, "fdls:anchor:sourceEdits", "string", edits)?;
                }
            }
            let names: Vec<String> = a.weights.keys().cloned().collect();
            let w: Vec<f64> = a.weights.values().copied().collect();
            let (channels, weights) = (usdio::tokens(&names), usdio::float_vec(&w));
            put(&mut b, &p, "fdls:anchor:channels", "token[]", channels)?;
            put(&mut b, &p, "fdls:anchor:weights", "float[]", weights)?;
            if !a.partial.is_empty() {
                let partial = usdio::tokens(&a.partial);
                put(
                    &mut b,
                    &p,
                    "fdls:anchor:partialChannels",
                    "token[]",
                    partial,
                )?;
            }
        }
        b.write(path)
    }

    /// Whether an anchor is at `frame`.
    pub fn has_frame(&self, frame: Frame) -> bool {
        self.anchors.iter().any(|a| same_frame(a.frame, frame))
    }

    /// Removes the anchor at `frame`; whether there was one.
    pub fn remove(&mut self, frame: Frame) -> bool {
        let before = self.anchors.len();
        self.anchors.retain(|a| !same_frame(a.frame, frame));
        self.anchors.len() != before
    }

    /// Adds an anchor, or replaces the one at the same frame in place.
    pub fn upsert(&mut self, pose: AnchorPose) {
        match self
            .anchors
            .iter_mut()
            .find(|a| same_frame(a.frame, pose.frame))
        {
            Some(a) => *a = pose,
            None => self.anchors.push(pose),
        }
    }

    /// The anchors as alignment inputs for a puppet with `channels`: names it
    /// does not have are an error naming the anchor file.
    pub fn resolve(&self, channels: &[String], file: &Path) -> Result<Vec<Anchor>> {
        self.anchors
            .iter()
            .map(|a| {
                let index = |name: &String| {
                    channels.iter().position(|c| c == name).with_context(|| {
                        format!(
                            "{}: anchor at frame {} sets {name:?}, which is not a channel of the puppet",
                            file.display(),
                            a.frame
                        )
                    })
                };
                let mut w = vec![0.0; channels.len()];
                for (name, &v) in &a.weights {
                    w[index(name)?] = v;
                }
                Ok(Anchor {
                    frame: a.frame,
                    weights: w,
                    partial: a.partial.iter().map(index).collect::<Result<_>>()?,
                })
            })
            .collect()
    }
}

/// Parses `name=value,name=value` (the `--set` of `fdls anchor add`).
pub fn parse_weight_list(text: &str) -> Result<BTreeMap<String, f64>> {
    let mut out = BTreeMap::new();
    for item in text.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let (k, v) = item
            .split_once('=')
            .with_context(|| format!("{item:?}: expected channel=value"))?;
        let v: f64 = v
            .trim()
            .parse()
            .with_context(|| format!("{item:?}: {v:?} is not a number"))?;
        if !v.is_finite() {
            bail!("{item:?}: weight must be finite");
        }
        out.insert(k.trim().to_string(), v);
    }
    if out.is_empty() {
        bail!("--set needs at least one channel=value");
    }
    Ok(out)
}
