//! Arguments shared by the commands that read a shot against a puppet.

use std::path::PathBuf;

use anyhow::{bail, Result};
use clap::Args;

use fdls::solve::shot::{SolveOptions, DEFAULT_ANCHOR_WIDTH_MM};

/// The rig: a model directory (whose training puppet and markers are the
/// defaults), or a puppet and its neutral markers.
#[derive(Args)]
pub struct RigArgs {
    /// A model directory from `fdls train`.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// UsdSkel puppet; with --model, defaults to the one it was trained on.
    #[arg(long)]
    pub puppet: Option<PathBuf>,
    /// Neutral markers; with --model, defaults to the training ones.
    #[arg(long)]
    pub markers: Option<PathBuf>,
}

impl RigArgs {
    pub fn load(self) -> Result<(Option<fdls::net::Model>, PathBuf, PathBuf)> {
        let model = self
            .model
            .as_deref()
            .map(fdls::net::Model::load)
            .transpose()?;
        let (p, m) = crate::rig_inputs(model.as_ref(), self.puppet, self.markers)?;
        Ok((model, p, m))
    }
}

/// Shape alignment of the shot: the same flags as `fdls solve`.
#[derive(Args)]
pub struct AlignArgs {
    /// Align the shot on this (neutral) frame (shorthand for an anchor layer
    /// holding one neutral anchor).
    #[arg(long, conflicts_with = "anchors")]
    pub neutral_frame: Option<f64>,
    /// Align the shot on the anchor poses of this layer (`fdls anchor add`).
    #[arg(long)]
    pub anchors: Option<PathBuf>,
    /// Kernel width of the local (second and later) anchors: RMS marker
    /// distance, in mm, at which an anchor's offsets fall to 61%.
    #[arg(long, default_value_t = DEFAULT_ANCHOR_WIDTH_MM)]
    pub anchor_width_mm: f64,
    /// Skip track markers that the neutral set does not name instead of failing.
    #[arg(long)]
    pub ignore_unknown_markers: bool,
}

impl AlignArgs {
    /// The alignment to use on a shot that `solve_layer` was solved from: as
    /// given, or, when neither --anchors nor --neutral-frame is, the one the
    /// layer's provenance records, so the later stage sees the same markers.
    pub fn options_like(self, solve_layer: &std::path::Path) -> Result<SolveOptions> {
        if self.anchors.is_some() || self.neutral_frame.is_some() {
            return self.options();
        }
        let ignore = self.ignore_unknown_markers;
        match fdls::solve::shot::recorded_alignment(solve_layer)? {
            Some(o) => {
                log::info!(
                    "aligning as {} was solved: {}",
                    solve_layer.display(),
                    match (&o.anchors, o.neutral_frame) {
                        (Some(a), _) => format!("anchors {}", a.display()),
                        (None, Some(f)) => format!("neutral frame {f}"),
                        _ => "no alignment".into(),
                    }
                );
                Ok(SolveOptions {
                    ignore_unknown_markers: ignore,
                    ..o
                })
            }
            None => self.options(),
        }
    }

    pub fn options(self) -> Result<SolveOptions> {
        if !(self.anchor_width_mm.is_finite() && self.anchor_width_mm > 0.0) {
            bail!("--anchor-width-mm must be a positive number of millimetres");
        }
        Ok(SolveOptions {
            neutral_frame: self.neutral_frame,
            anchors: self.anchors,
            anchor_width_mm: self.anchor_width_mm,
            ignore_unknown_markers: self.ignore_unknown_markers,
            ..Default::default()
        })
    }
}
