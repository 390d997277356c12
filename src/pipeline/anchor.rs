//! `fdls anchor add/list/remove`: edit a shot's anchor layer (paper §4.4.2).

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use serde::Serialize;

use crate::base::frames::Frame;
use crate::capture::anchors::{parse_weight_list, AnchorPose, AnchorSet, AnchorSource};
use crate::provenance::{check_overwritable, Provenance, Stage};
use crate::rig::animation::read_weight_layer;

/// What the anchor frame shows.
#[derive(Debug, Clone)]
pub enum AnchorWeights {
    /// The neutral face (w_a = 0).
    Neutral,
    /// Copied from a weight layer at a frame (default: the anchor's own),
    /// then some channels set by hand.
    Layer {
        /// The layer (a solve, an edit, a truth layer).
        path: PathBuf,
        /// Its frame to copy.
        at: Option<Frame>,
        /// `name=value,...` set over the copied pose (channels of the layer).
        edits: Option<String>,
    },
    /// Typed in: `jawOpen=0.4,mouthSmile_L=0.2` (others 0).
    Typed(String),
}

impl AnchorWeights {
    /// The pose `anchor add`'s flags name: `--neutral`, `--weights LAYER
    /// [--at F] [--set ...]` (the layer's pose, those channels set) or `--set`.
    pub fn from_flags(
        neutral: bool,
        (weights, at): (Option<PathBuf>, Option<Frame>),
        set: Option<String>,
    ) -> anyhow::Result<AnchorWeights> {
        Ok(match (neutral, weights, set) {
            (true, None, None) => AnchorWeights::Neutral,
            (true, ..) => anyhow::bail!("--neutral is every channel at 0: it takes no --weights or --set"),
            (_, Some(path), edits) => AnchorWeights::Layer { path, at, edits },
            (_, _, Some(set)) => AnchorWeights::Typed(set),
            _ => anyhow::bail!("say what the anchor frame shows: --neutral, --weights LAYER [--at F] [--set name=value,...] or --set name=value,..."),
        })
    }
}

/// An edit of an anchor layer.
#[derive(Debug, Clone)]
pub enum AnchorRequest {
    /// Add an anchor, or replace the one at its frame.
    Add {
        /// The anchor layer (created if absent).
        anchors: PathBuf,
        /// The shot frame.
        frame: Frame,
        /// What it shows.
        weights: AnchorWeights,
        /// A partial anchor: it speaks only for the channels `--set` names.
        partial: bool,
        /// Check the channel names against this puppet.
        puppet: Option<PathBuf>,
    },
    /// List the anchors in application order.
    List {
        /// The anchor layer.
        anchors: PathBuf,
    },
    /// Remove the anchor at a frame.
    Remove {
        /// The anchor layer.
        anchors: PathBuf,
        /// The frame.
        frame: Frame,
    },
}

/// One anchor as listed.
#[derive(Debug, Clone, Serialize)]
pub struct AnchorEntry {
    /// The shot frame.
    pub frame: Frame,
    /// Whether it applies to every frame (the first) or to similar poses.
    pub global: bool,
    /// A partial anchor's channels (empty: the whole face).
    pub partial: Vec<String>,
    /// Where its weights came from, in words.
    pub source: String,
    /// Its non-zero weights.
    pub weights: Vec<(String, f64)>,
}

/// The layer after the edit (or as listed).
#[derive(Debug, Clone, Serialize)]
pub struct AnchorOutcome {
    /// The anchor layer.
    pub layer: PathBuf,
    /// What was done: `added`, `replaced`, `removed` or `listed`.
    pub action: &'static str,
    /// The frame edited.
    pub frame: Option<Frame>,
    /// The anchors now in the layer.
    pub anchors: Vec<AnchorEntry>,
}

impl std::fmt::Display for AnchorOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let n = self.anchors.len();
        let frame = self.frame.unwrap_or_default();
        let l = self.layer.display();
        match self.action {
            "added" => write!(
                f,
                "fdls: added an anchor at frame {frame}; {n} anchor(s) -> {l}"
            ),
            "replaced" => write!(
                f,
                "fdls: replaced the anchor at frame {frame}; {n} anchor(s) -> {l}"
            ),
            "removed" => write!(
                f,
                "fdls: removed the anchor at frame {frame}; {n} left -> {l}"
            ),
            _ => write!(f, "fdls: {n} anchor(s) in {l}"),
        }
    }
}

impl super::Outcome for AnchorOutcome {
    fn data(&self) -> Option<String> {
        (self.action == "listed").then(|| {
            let reaches: Vec<String> = self
                .anchors
                .iter()
                .map(|a| {
                    if a.global {
                        "global".to_string()
                    } else if a.partial.is_empty() {
                        "local".to_string()
                    } else {
                        format!("partial ({})", a.partial.join(","))
                    }
                })
                .collect();
            // One width for the column, so a partial anchor's longer entry
            // does not shift the columns after it.
            let width = reaches.iter().map(String::len).max().unwrap_or(0).max(6);
            let lines: Vec<String> = self
                .anchors
                .iter()
                .zip(&reaches)
                .map(|(a, reach)| {
                    let w: Vec<String> = a
                        .weights
                        .iter()
                        .map(|(c, w)| format!("{c}={w:.3}"))
                        .collect();
                    format!(
                        "{:>8}  {:<width$}  {:<40}  {}",
                        a.frame,
                        reach,
                        a.source,
                        if w.is_empty() {
                            "(all channels 0)".to_string()
                        } else {
                            w.join(" ")
                        }
                    )
                })
                .collect();
            lines.join("\n")
        })
    }
}

fn entries(set: &AnchorSet) -> Vec<AnchorEntry> {
    set.anchors
        .iter()
        .enumerate()
        .map(|(i, a)| AnchorEntry {
            frame: a.frame,
            global: i == 0,
            partial: a.partial.clone(),
            source: a.source.describe(),
            weights: a
                .weights
                .iter()
                .filter(|(_, &w)| w != 0.0)
                .map(|(c, &w)| (c.clone(), w))
                .collect(),
        })
        .collect()
}

/// The anchor pose a request describes; a partial one speaks for the
/// channels `--set` names.
fn pose(frame: Frame, weights: &AnchorWeights, partial: bool) -> Result<AnchorPose> {
    let mut pose = whole_pose(frame, weights)?;
    if partial {
        let set = match weights {
            AnchorWeights::Layer {
                edits: Some(text), ..
            }
            | AnchorWeights::Typed(text) => parse_weight_list(text)?,
            _ => bail!(
                "--partial: say which channels the anchor speaks for with --set name=value,..."
            ),
        };
        pose.partial = set.into_keys().collect();
    }
    Ok(pose)
}

/// The anchor pose a request describes, as an anchor of the whole face.
fn whole_pose(frame: Frame, weights: &AnchorWeights) -> Result<AnchorPose> {
    Ok(match weights {
        AnchorWeights::Neutral => AnchorPose {
            frame,
            weights: Default::default(),
            source: AnchorSource::Neutral,
            partial: Vec::new(),
        },
        AnchorWeights::Layer { path, at, edits } => {
            let a = read_weight_layer(path)?;
            let f2 = at.unwrap_or(frame);
            let i = a.frame_index(f2).with_context(|| {
                format!(
                    "{}: no sample at frame {f2} (the layer has frames {}-{})",
                    path.display(),
                    a.frames.first().unwrap_or(&0.0),
                    a.frames.last().unwrap_or(&0.0)
                )
            })?;
            let mut weights: std::collections::BTreeMap<String, f64> = a
                .channels
                .iter()
                .cloned()
                .zip(a.weights[i].clone())
                .collect();
            let edits = match edits {
                Some(text) => {
                    let set = parse_weight_list(text)?;
                    for (c, w) in &set {
                        // A name the layer lacks is a typo, not a new channel.
                        let Some(v) = weights.get_mut(c) else {
                            bail!("--set {c}: not a channel of {}", path.display());
                        };
                        *v = *w;
                    }
                    let typed: Vec<String> = set.iter().map(|(c, w)| format!("{c}={w}")).collect();
                    typed.join(",")
                }
                None => String::new(),
            };
            AnchorPose {
                frame,
                weights,
                source: AnchorSource::Layer {
                    path: path.display().to_string(),
                    frame: f2,
                    edits,
                },
                partial: Vec::new(),
            }
        }
        AnchorWeights::Typed(text) => AnchorPose {
            frame,
            weights: parse_weight_list(text)?,
            source: AnchorSource::Typed,
            partial: Vec::new(),
        },
    })
}

/// Edits or lists an anchor layer.
pub fn run(req: &AnchorRequest) -> Result<AnchorOutcome> {
    match req {
        AnchorRequest::Add {
            anchors,
            frame,
            weights,
            partial,
            puppet,
        } => {
            let p = pose(*frame, weights, *partial)?;
            if let Some(pp) = puppet {
                let rig = crate::rig::read::read_puppet(pp)?;
                AnchorSet {
                    anchors: vec![p.clone()],
                }
                .resolve(&rig.channel_names(), pp)?;
            }
            // Read, change and write under the layer's lock: concurrent edits all land.
            let (replaced, layer) = crate::atomic::with_lock(anchors, || {
                let mut layer = if anchors.exists() {
                    check_overwritable(anchors)?;
                    AnchorSet::read(anchors)?
                } else {
                    AnchorSet::default()
                };
                let replaced = layer.has_frame(*frame);
                layer.upsert(p);
                layer.check_first_whole(anchors)?;
                layer.write(anchors, &Provenance::new(Stage::Anchors))?;
                Ok((replaced, layer))
            })?;
            Ok(AnchorOutcome {
                layer: anchors.clone(),
                action: if replaced { "replaced" } else { "added" },
                frame: Some(*frame),
                anchors: entries(&layer),
            })
        }
        AnchorRequest::List { anchors } => Ok(AnchorOutcome {
            layer: anchors.clone(),
            action: "listed",
            frame: None,
            anchors: entries(&AnchorSet::read(anchors)?),
        }),
        AnchorRequest::Remove { anchors, frame } => {
            let layer = crate::atomic::with_lock(anchors, || {
                let mut layer = AnchorSet::read(anchors)?;
                if !layer.remove(*frame) {
                    bail!("{}: no anchor at frame {frame}", anchors.display());
                }
                layer.check_first_whole(anchors)?;
                layer.write(anchors, &Provenance::new(Stage::Anchors))?;
                Ok(layer)
            })?;
            Ok(AnchorOutcome {
                layer: anchors.clone(),
                action: "removed",
                frame: Some(*frame),
                anchors: entries(&layer),
            })
        }
    }
}
