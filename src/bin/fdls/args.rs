//! The flags of every command and their conversion into typed `pipeline`
//! requests: paths, frame ranges and name patterns parsed, defaults taken
//! from the model, conflicts refused.

use std::path::PathBuf;

use anyhow::Result;
use clap::{Args, Parser, Subcommand, ValueEnum};

use fdls::base::frames::FrameRange;
use fdls::base::names::NamePatterns;
use fdls::net::{device::ComputeDevice, Manifest};
use fdls::pipeline::shot_flags::{shot_options, AlignFlags, Axis, StabiliseFlags};
use fdls::pipeline::{
    self, anchor, bundle, compare, finetune, merge, noise, qc, retarget, solve, stage, train,
};
use fdls::report::qc::QcRequest;
use fdls::solve::priors::PriorsSpec;
use fdls::solve::shot::ShotInputs;

#[derive(Parser)]
#[command(
    name = "fdls",
    version,
    about = "Facial performance solver: marker tracks + blendshape puppet -> USD weight layers"
)]
pub struct Cli {
    /// More log output.
    #[arg(long, short, global = true)]
    pub verbose: bool,
    /// Errors only.
    #[arg(long, short, global = true)]
    pub quiet: bool,
    /// Progress display: bars on a terminal, or `openjd` status/progress lines
    /// on stdout for Open Job Description runtimes (Deadline Cloud, openjd run).
    #[arg(long, global = true, value_enum, default_value_t = ProgressMode::Bar)]
    pub progress: ProgressMode,
    /// Print the command's outcome as JSON on stdout (for scripts and farm tools).
    #[arg(long, global = true)]
    pub json: bool,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Clone, Copy, PartialEq, ValueEnum)]
pub enum ProgressMode {
    Bar,
    Openjd,
    None,
}

#[derive(Subcommand)]
pub enum Command {
    /// Solve a shot's marker track into animated weights, written as a USD over layer.
    Solve(SolveArgs),
    /// Edit a shot's anchor poses (shape alignment, paper §4.4.2).
    Anchor {
        #[command(subcommand)]
        command: AnchorCommand,
    },
    /// Farm jobs for whole sequences (Open Job Description, OpenCue).
    Farm {
        #[command(subcommand)]
        command: FarmCommand,
    },
    /// Merge a shot's chunk layers (from chunked farm solves) into one shot layer.
    Merge(merge::MergeRequest),
    /// Fine-tune a solve with L-BFGS on chosen channels, markers and frames.
    Finetune(FinetuneArgs),
    /// Write solved weights onto another puppet through a channel map.
    Retarget(retarget::RetargetRequest),
    /// Write a QC report (HTML + SVG plots, qc.json) of a shot's solves.
    Report(ReportArgs),
    /// Train the seven region networks on the puppet's own markers (FACS one-hot + ROMs).
    Train(train::TrainRequest),
    /// Estimate per-marker tracking jitter from a shot, for training augmentation.
    Noise(noise::NoiseRequest),
    /// Assemble a shot stage: the given layers (strongest first) over the puppet.
    Stage(stage::StageRequest),
    /// Accuracy of a solve layer against a truth layer.
    Compare(compare::CompareRequest),
    /// Write the built-in sample: procedural puppet, neutral markers, a shot and its truth.
    Sample {
        #[arg(long)]
        out: PathBuf,
    },
    /// Write the sample, solve it, and report accuracy against its truth.
    Demo {
        #[arg(long, default_value = "fdls-demo")]
        out: PathBuf,
    },
    /// Inspect a marker track (USD or Alembic) as fdls reads it.
    Track {
        #[command(subcommand)]
        command: TrackCommand,
    },
    /// Inspect an Alembic archive.
    Abc {
        #[command(subcommand)]
        command: AbcCommand,
    },
    /// Inspect or evaluate a puppet.
    Rig {
        #[command(subcommand)]
        command: RigCommand,
    },
}

/// The rig: a model directory (whose training puppet and markers are the
/// defaults), or a puppet and its neutral markers.
#[derive(Args)]
pub struct RigArgs {
    /// A model directory from `fdls train`.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// UsdSkel puppet (.usda/.usdc/.usdz); with --model, defaults to the one it was trained on.
    #[arg(long)]
    pub puppet: Option<PathBuf>,
    /// Neutral markers (a Points prim with `markerNames`); with --model, defaults to the training ones.
    #[arg(long)]
    pub markers: Option<PathBuf>,
}

impl RigArgs {
    pub fn inputs(&self, shot: PathBuf) -> Result<(ShotInputs, Option<Manifest>)> {
        pipeline::shot_inputs(
            self.model.as_deref(),
            self.puppet.clone(),
            self.markers.clone(),
            shot,
        )
    }
}

#[derive(Clone, Copy, PartialEq, ValueEnum)]
pub enum Method {
    /// Per-frame bounded least squares on the puppet (paper Eq. 2).
    Qp,
    /// The trained region networks (needs --model).
    Learned,
}

#[derive(Args)]
pub struct SolveArgs {
    /// qp, or learned (the default when --model is given).
    #[arg(long, value_enum)]
    method: Option<Method>,
    #[command(flatten)]
    rig: RigArgs,
    /// With --model: a layer whose jaw channels replace the predicted jaw (the jaw pass).
    #[arg(long)]
    jaw: Option<PathBuf>,
    /// The shot's marker track (USD Points or per-marker Xforms, or Alembic).
    #[arg(long)]
    shot: PathBuf,
    /// Frames to solve: `1001-1100`, `1001-1100:2`, `1001,1005,1010-1020`. Default: all.
    #[arg(long)]
    frames: Option<FrameRange>,
    #[command(flatten)]
    align: AlignFlags,
    /// With --model: the jaw pass. Write only the jaw network's channels (all others 0).
    #[arg(long, conflicts_with = "jaw")]
    jaw_only: bool,
    /// With --model: the networks' raw output, without the refinement on the markers.
    #[arg(long)]
    raw: bool,
    /// With --model: time scale of the temporal term, ms (0: each frame alone).
    #[arg(long, default_value_t = solve::DEFAULT_SMOOTH_MS)]
    smooth_ms: f64,
    /// With --model: weight of the prior around the networks' output.
    #[arg(long, default_value_t = solve::DEFAULT_PRIOR_ALPHA)]
    prior_weight: f64,
    /// With --model: marker error expected beyond jitter (actor vs puppet), mm.
    #[arg(long, default_value_t = solve::DEFAULT_MARKER_ERROR_MM)]
    marker_error_mm: f64,
    /// With --model: weight of the sparsity (L1) term of the refinement.
    #[arg(long, default_value_t = 0.0)]
    sparsity: f64,
    /// With --model: keep the track's stabilisation as it is (no rigid re-stabilisation).
    #[arg(long)]
    no_restabilise: bool,
    /// With --model: channels whose prior weight is a multiple of --prior-weight: `blinks` (the default:
    /// the channels named *blink* at 2.5, and the gaze held through blinks), `none`, CHANNELS=FACTOR, or several joined by `;` (blinks;jaw*=2).
    #[arg(long, value_name = "CHANNELS=FACTOR", default_value = "blinks")]
    channel_prior: solve::ChannelPrior,
    /// With --model: channels the temporal term smooths on another time scale,
    /// as a factor on --smooth-ms: `blinks` (the default: the channels named
    /// *blink*, any case, at 0.67, as a blink is the face's fastest motion), `none`
    /// (every channel alike), CHANNELS=FACTOR, or several joined by `;`.
    #[arg(long, value_name = "CHANNELS=FACTOR", default_value = "blinks")]
    channel_smooth: solve::ChannelSmoothing,
    /// Distance (mm) past which a marker is a tracking glitch on a frame, left out of it; 0: off.
    #[arg(long, default_value_t = fdls::solve::glitches::DEFAULT_GLITCH_MM)]
    glitch_mm: f64,
    /// With --method qp: a priors file (TOML: l2, l1, symmetry, exclusive, multipliers, offsets).
    #[arg(long)]
    priors: Option<PathBuf>,
    /// With --method qp: one prior over the file, KEY=VALUE (l2, l1, symmetry, exclusive=auto).
    #[arg(long = "prior", value_name = "KEY=VALUE")]
    prior: Vec<String>,
    /// Output weight layer (.usda or .usdc).
    #[arg(long)]
    out: PathBuf,
    /// Also write a shot stage: sublayers [solve, puppet].
    #[arg(long)]
    stage: Option<PathBuf>,
    /// Write the per-frame least-squares problems and solutions as JSON.
    #[arg(long, hide = true)]
    export_problem: Option<PathBuf>,
    /// With --model: where the networks run, cpu or cuda[:N] (a build with the `cuda` feature).
    #[arg(long, default_value = "cpu")]
    device: ComputeDevice,
}

impl SolveArgs {
    pub fn request(self) -> Result<solve::SolveRequest> {
        let (inputs, _) = self.rig.inputs(self.shot.clone())?;
        let opts = shot_options(&self.align, self.frames.clone(), Some(self.glitch_mm))?;
        pipeline::check_alignment(&opts)?;
        Ok(solve::SolveRequest {
            inputs,
            opts,
            method: solve::SolveMethod::choose(
                self.method.map(|m| m == Method::Qp),
                self.rig.model,
                (self.jaw, self.jaw_only),
                solve::Refinement::from_flags(
                    (self.raw, !self.no_restabilise),
                    self.smooth_ms,
                    (self.prior_weight, self.sparsity),
                    self.marker_error_mm,
                    (self.channel_prior.clone(), self.channel_smooth.clone()),
                )?,
                PriorsSpec::from_flags(self.priors.as_deref(), &self.prior)?,
            )?
            .on_device(self.device)?,
            out: self.out,
            stage: self.stage,
            export_problem: self.export_problem,
        })
    }
}

#[derive(Args)]
pub struct FinetuneArgs {
    /// With --model, its jaw channels stay frozen unless named in --channels.
    #[command(flatten)]
    rig: RigArgs,
    #[arg(long)]
    shot: PathBuf,
    /// The solve to start from: a weight layer, or a stage of layers (composed).
    #[arg(long)]
    solve: PathBuf,
    /// Channels to fine-tune: names and globs, e.g. `mouth*,jawOpen`. Default: all but the jaw's.
    #[arg(long)]
    channels: Option<NamePatterns>,
    /// Markers to match on: names and globs, e.g. `lip*`. Default: all.
    #[arg(long)]
    marker_set: Option<NamePatterns>,
    /// Frames to fine-tune (OpenJD range syntax). Default: every solved frame.
    #[arg(long)]
    frames: Option<FrameRange>,
    #[command(flatten)]
    align: AlignFlags,
    /// λ of the temporal smoothness term (mm² per squared weight step); 0 = off.
    #[arg(long, default_value_t = 0.0)]
    smoothness: f64,
    /// As `fdls solve --glitch-mm` (default: what the solve recorded, else 8).
    #[arg(long)]
    glitch_mm: Option<f64>,
    /// The fine-tuned layer: complete arrays on every frame of --solve.
    #[arg(long)]
    out: PathBuf,
}

impl FinetuneArgs {
    pub fn request(self) -> Result<finetune::FinetuneRequest> {
        let (inputs, manifest) = self.rig.inputs(self.shot.clone())?;
        let opts = shot_options(&self.align, self.frames.clone(), self.glitch_mm)?;
        Ok(finetune::FinetuneRequest {
            inputs,
            opts: pipeline::alignment_like(opts, &self.solve)?,
            solve: self.solve,
            channels: self.channels,
            markers: self.marker_set,
            smoothness: self.smoothness,
            jaw_channels: manifest.map(|m| m.jaw_channels),
            out: self.out,
        })
    }
}

#[derive(Args)]
pub struct ReportArgs {
    #[command(flatten)]
    rig: RigArgs,
    #[arg(long)]
    shot: PathBuf,
    /// Solve layers, repeatable: e.g. the raw solve, then its fine-tune. Anchors are suggested for the first.
    #[arg(long, required = true)]
    solve: Vec<PathBuf>,
    #[arg(long)]
    truth: Option<PathBuf>,
    #[command(flatten)]
    align: AlignFlags,
    /// Also plot this marker group (names/globs, e.g. `lip*`); repeatable.
    #[arg(long)]
    marker_set: Vec<NamePatterns>,
    /// How many anchor frames to suggest.
    #[arg(long, default_value_t = 3)]
    suggest: usize,
    /// Folder for index.html and qc.json.
    #[arg(long)]
    out: PathBuf,
}

impl ReportArgs {
    pub fn request(self) -> Result<qc::ReportRequest> {
        let (inputs, model) = self.rig.inputs(self.shot.clone())?;
        Ok(qc::ReportRequest {
            qc: QcRequest {
                inputs,
                opts: pipeline::alignment_like(self.align.options(None), &self.solve[0])?,
                solves: self.solve,
                truth: self.truth,
                suggestions: self.suggest,
                marker_sets: self.marker_set,
                model,
            },
            out: self.out,
        })
    }
}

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
        /// Type w_a in: `jawOpen=0.4,mouthSmileLeft=0.2` (others 0); with --weights, set these over its pose.
        #[arg(long, conflicts_with = "neutral")]
        set: Option<String>,
        /// Partial: the anchor speaks only for the --set channels (it corrects the markers they move).
        #[arg(long, requires = "set")]
        partial: bool,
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

impl AnchorCommand {
    pub fn request(self) -> Result<anchor::AnchorRequest> {
        Ok(match self {
            AnchorCommand::Add {
                anchors,
                frame,
                neutral,
                weights,
                at,
                set,
                partial,
                puppet,
            } => anchor::AnchorRequest::Add {
                anchors,
                frame,
                weights: anchor::AnchorWeights::from_flags(neutral, (weights, at), set)?,
                partial,
                puppet,
            },
            AnchorCommand::List { anchors } => anchor::AnchorRequest::List { anchors },
            AnchorCommand::Remove { anchors, frame } => {
                anchor::AnchorRequest::Remove { anchors, frame }
            }
        })
    }
}

#[derive(Subcommand)]
pub enum FarmCommand {
    /// Write the job for a sequence: train once, solve every shot in chunks, merge, report.
    Bundle(bundle::BundleRequest),
}

#[derive(Subcommand)]
pub enum TrackCommand {
    /// Frames, marker names and positions (null where occluded) as JSON.
    Dump(TrackShot),
    /// Frame range, rate, units and occlusions, in words.
    Info(TrackShot),
    /// Rigidly stabilise a world-space track into head space and write it as a USD Points track.
    Stabilise {
        #[command(flatten)]
        rig: RigArgs,
        #[command(flatten)]
        flags: StabiliseFlags,
    },
}

/// The track `fdls track dump|info` read.
#[derive(Args)]
pub struct TrackShot {
    #[arg(long)]
    pub shot: PathBuf,
    /// Up axis of a C3D, TRC or Alembic track (default: Z for C3D, Y for TRC and Alembic).
    #[arg(long, value_enum)]
    pub shot_up_axis: Option<Axis>,
}

#[derive(Subcommand)]
pub enum AbcCommand {
    /// List objects, schemas, properties and time samplings.
    Ls { file: PathBuf },
    /// Print what fdls decodes for one object (Points, PolyMesh, Xform) as JSON.
    Dump {
        file: PathBuf,
        /// Full object path, e.g. /markers_grp/noseBridge.
        #[arg(long)]
        object: String,
    },
}

#[derive(Subcommand)]
pub enum RigCommand {
    /// Channels, meshes, in-betweens and correctives of a puppet.
    Info {
        #[arg(long)]
        puppet: PathBuf,
    },
    /// How well the neutral markers determine each channel: per channel the
    /// posterior sd of its weight from one frame's markers, and the pairs of
    /// channels the markers confuse (for marker layouts, anchors and priors).
    Coverage(fdls::pipeline::coverage::CoverageRequest),
    /// Evaluate g(w): write the deformed mesh points as JSON.
    Eval {
        #[arg(long)]
        puppet: PathBuf,
        /// JSON object {channel: weight}; channels not named are 0.
        #[arg(long)]
        weights: PathBuf,
        #[arg(long)]
        out: PathBuf,
    },
}
