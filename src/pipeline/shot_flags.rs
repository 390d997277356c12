//! The flags every command that reads a shot shares (alignment, optical
//! capture), as clap argument groups the binary flattens into its commands,
//! turned into [`ShotOptions`].

use std::path::PathBuf;

use clap::{Args, ValueEnum};

use crate::base::frames::FrameRange;
use crate::base::names::NamePatterns;
use crate::base::units::UpAxis;
use crate::solve::shot::{
    Calibration, ShotOptions, Stabilise, DEFAULT_ANCHOR_HOLD_MS, DEFAULT_ANCHOR_WIDTH_MM,
};

/// Shape alignment of the shot: the same flags for every command.
#[derive(Debug, Clone, Args)]
pub struct AlignFlags {
    /// Align the shot on this (neutral) frame (shorthand for an anchor layer holding one neutral anchor).
    #[arg(long, conflicts_with = "anchors")]
    pub neutral_frame: Option<f64>,
    /// Align the shot on the anchor poses of this layer (`fdls anchor add`).
    #[arg(long)]
    pub anchors: Option<PathBuf>,
    /// Kernel width of the local (second and later) anchors: RMS marker
    /// distance, in mm, at which an anchor's offsets fall to 61%.
    #[arg(long, default_value_t = DEFAULT_ANCHOR_WIDTH_MM)]
    pub anchor_width_mm: f64,
    /// Average an anchor frame's markers over the frames up to this far
    /// either side of it (ms) that hold its pose, so one frame's jitter is
    /// not taken off every frame; 0: the anchor frame alone.
    #[arg(long, default_value_t = DEFAULT_ANCHOR_HOLD_MS)]
    pub anchor_hold_ms: f64,
    /// Skip track markers that the neutral set does not name instead of failing.
    #[arg(long)]
    pub ignore_unknown_markers: bool,
    /// Leave these markers (names and globs) out of the whole shot, as if
    /// occluded on every frame: for a marker painted or tracked badly that day.
    #[arg(long)]
    pub exclude_markers: Option<NamePatterns>,
    /// The capture day's neutral calibration take (any track format): its
    /// robust mean is the shot's global neutral anchor (replaces --neutral-frame).
    #[arg(long, conflicts_with = "neutral_frame")]
    pub calibration: Option<PathBuf>,
    /// Frames of the calibration take to use (default: all).
    #[arg(long, requires = "calibration")]
    pub calibration_frames: Option<FrameRange>,
    /// Rigidly stabilise a world-space track (optical capture) onto the
    /// puppet's neutral, frame by frame, on the markers expression moves least.
    #[arg(long)]
    pub stabilise: bool,
    /// With --stabilise: the markers that carry the head (names and globs),
    /// instead of those the puppet says expression moves least.
    #[arg(long, requires = "stabilise")]
    pub rigid_markers: Option<NamePatterns>,
    /// Up axis of a C3D, TRC or Alembic track (default: Z for C3D, Y for TRC and Alembic).
    #[arg(long, value_enum)]
    pub shot_up_axis: Option<Axis>,
}

/// An up axis on the command line.
#[derive(Debug, Clone, Copy, PartialEq, ValueEnum)]
pub enum Axis {
    /// Y up.
    #[value(name = "Y", alias = "y")]
    Y,
    /// Z up.
    #[value(name = "Z", alias = "z")]
    Z,
}

impl Axis {
    /// The up axis.
    pub fn up(self) -> UpAxis {
        match self {
            Axis::Y => UpAxis::Y,
            Axis::Z => UpAxis::Z,
        }
    }
}

impl AlignFlags {
    /// The options these flags give, on `frames`.
    pub fn options(&self, frames: Option<FrameRange>) -> ShotOptions {
        ShotOptions {
            frames,
            neutral_frame: self.neutral_frame,
            anchors: self.anchors.clone(),
            anchor_width_mm: Some(self.anchor_width_mm),
            anchor_hold_ms: Some(self.anchor_hold_ms),
            ignore_unknown_markers: self.ignore_unknown_markers,
            exclude_markers: self.exclude_markers.clone(),
            calibration: self.calibration.clone().map(|take| Calibration {
                take,
                frames: self.calibration_frames.clone(),
            }),
            stabilise: self.stabilise.then(|| Stabilise {
                rigid_markers: self.rigid_markers.clone(),
            }),
            shot_up_axis: self.shot_up_axis.map(Axis::up),
            glitch_mm: None,
        }
    }
}

/// The options `align` gives on `frames`, with a tracking-glitch threshold
/// (`--glitch-mm`; None: the default), refused where it is no such threshold.
pub fn shot_options(
    align: &AlignFlags,
    frames: Option<FrameRange>,
    glitch_mm: Option<f64>,
) -> anyhow::Result<ShotOptions> {
    align.options(frames).with_glitch_mm(glitch_mm)
}

/// The flags of `fdls track stabilise` (the rig aside).
#[derive(Debug, Clone, Args)]
pub struct StabiliseFlags {
    /// The world-space track (C3D, TRC, USD or Alembic).
    #[arg(long)]
    pub shot: PathBuf,
    /// The markers that carry the head (names and globs), instead of those
    /// the puppet says expression moves least.
    #[arg(long)]
    pub rigid_markers: Option<NamePatterns>,
    /// Up axis of a C3D, TRC or Alembic track (default: Z for C3D, Y for TRC and Alembic).
    #[arg(long, value_enum)]
    pub shot_up_axis: Option<Axis>,
    /// Frames to write (default: all).
    #[arg(long)]
    pub frames: Option<FrameRange>,
    /// Skip track markers that the neutral set does not name instead of failing.
    #[arg(long)]
    pub ignore_unknown_markers: bool,
    /// The stabilised track (.usda or .usdc), in the puppet's units and up axis.
    #[arg(long)]
    pub out: PathBuf,
}

impl StabiliseFlags {
    /// The options these flags give.
    pub fn options(&self) -> ShotOptions {
        ShotOptions {
            frames: self.frames.clone(),
            ignore_unknown_markers: self.ignore_unknown_markers,
            stabilise: Some(Stabilise {
                rigid_markers: self.rigid_markers.clone(),
            }),
            shot_up_axis: self.shot_up_axis.map(Axis::up),
            ..Default::default()
        }
    }
}
