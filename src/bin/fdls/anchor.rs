//! `fdls anchor`: edit a shot's anchor layer (paper §4.4.2).

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Subcommand;

use fdls::layers::anchors::{parse_weight_list, AnchorPose, AnchorSet, AnchorSource};
use fdls::provenance::Provenance;

#[derive(Subcommand)]
pub enum AnchorCommand {
    /// Add an anchor pose (or replace the one at that frame). The first anchor
    /// of a layer is global; later ones are local to similar poses.
    Add {
        /// The anchor layer (created if absent).
        #[arg(long)]
        anchors: PathBuf,
        /// The shot frame the anchor pose is at.
        #[arg(long)]
        frame: f64,
        /// The frame shows the neutral face (w_a = 0).
        #[arg(long, group = "pose")]
        neutral: bool,
        /// Copy w_a from this weight layer (a solve, an edit, a truth layer).
        #[arg(long, group = "pose")]
        weights: Option<PathBuf>,
        /// With --weights: the layer's frame to copy (default: --frame).
        #[arg(long, requires = "weights")]
        at: Option<f64>,
        /// Type w_a in: `jawOpen=0.4,mouthSmileLeft=0.2` (others 0).
        #[arg(long, group = "pose")]
        set: Option<String>,
        /// Check the channel names against this puppet.
        #[arg(long)]
        puppet: Option<PathBuf>,
    },
    /// List the anchors in application order.
    List {
        #[arg(long)]
        anchors: PathBuf,
    },
    /// Remove the anchor at a frame.
    Remove {
        #[arg(long)]
        anchors: PathBuf,
        #[arg(long)]
        frame: f64,
    },
}

pub fn run(cmd: AnchorCommand) -> Result<()> {
    match cmd {
        AnchorCommand::Add {
            anchors,
            frame,
            neutral,
            weights,
            at,
            set,
            puppet,
        } => {
            let mut layer = existing(&anchors)?;
            let pose = if neutral {
                AnchorPose {
                    frame,
                    weights: Default::default(),
                    source: AnchorSource::Neutral,
                }
            } else if let Some(w) = &weights {
                let a = fdls::layers::read_weight_layer(w)?;
                let f2 = at.unwrap_or(frame);
                let i = a.frame_index(f2).with_context(|| {
                    format!(
                        "{}: no sample at frame {f2} (the layer has frames {}-{})",
                        w.display(),
                        a.frames.first().unwrap_or(&0.0),
                        a.frames.last().unwrap_or(&0.0)
                    )
                })?;
                AnchorPose {
                    frame,
                    weights: a
                        .channels
                        .iter()
                        .cloned()
                        .zip(a.weights[i].clone())
                        .collect(),
                    source: AnchorSource::Layer {
                        path: w.display().to_string(),
                        frame: f2,
                    },
                }
            } else if let Some(text) = &set {
                AnchorPose {
                    frame,
                    weights: parse_weight_list(text)?,
                    source: AnchorSource::Typed,
                }
            } else {
                bail!("say what the anchor frame shows: --neutral, --weights LAYER [--at F] or --set name=value,...");
            };
            if let Some(p) = &puppet {
                let rig = fdls::rig::read::read_puppet(p)?;
                AnchorSet {
                    anchors: vec![pose.clone()],
                }
                .resolve(&rig.channel_names(), p)?;
            }
            let replaced = layer.anchors.iter().any(|a| a.frame == frame);
            layer.upsert(pose);
            layer.write(&anchors, &Provenance::new("anchors"))?;
            eprintln!(
                "fdls: {} anchor at frame {frame}; {} anchor(s) -> {}",
                if replaced { "replaced the" } else { "added an" },
                layer.anchors.len(),
                anchors.display()
            );
            Ok(())
        }
        AnchorCommand::List { anchors } => {
            let layer = AnchorSet::read(&anchors)?;
            for (i, a) in layer.anchors.iter().enumerate() {
                let nonzero: Vec<String> = a
                    .weights
                    .iter()
                    .filter(|(_, &w)| w != 0.0)
                    .map(|(c, w)| format!("{c}={w:.3}"))
                    .collect();
                println!(
                    "{:>8}  {:<6}  {:<40}  {}",
                    a.frame,
                    if i == 0 { "global" } else { "local" },
                    a.source.describe(),
                    if nonzero.is_empty() {
                        "(all channels 0)".to_string()
                    } else {
                        nonzero.join(" ")
                    }
                );
            }
            Ok(())
        }
        AnchorCommand::Remove { anchors, frame } => {
            let mut layer = AnchorSet::read(&anchors)?;
            let before = layer.anchors.len();
            layer.anchors.retain(|a| a.frame != frame);
            if layer.anchors.len() == before {
                bail!("{}: no anchor at frame {frame}", anchors.display());
            }
            layer.write(&anchors, &Provenance::new("anchors"))?;
            eprintln!(
                "fdls: removed the anchor at frame {frame}; {} left -> {}",
                layer.anchors.len(),
                anchors.display()
            );
            Ok(())
        }
    }
}

/// The anchor layer at `path`, or an empty one if there is no file yet.
fn existing(path: &std::path::Path) -> Result<AnchorSet> {
    if path.exists() {
        fdls::atomic::check_overwritable(path)?;
        AnchorSet::read(path)
    } else {
        Ok(AnchorSet::default())
    }
}
