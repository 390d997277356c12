//! `fdls solve`: a shot's marker track into animated weights, written as a
//! USD over layer (and optionally a shot stage). The learned solve runs the
//! region networks (paper §4.4); the matching solve is per-frame bounded
//! least squares (Eq. 2). Both align the shot first (§4.4.2).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Result;
use serde::Serialize;

use crate::base::frames::FrameRange;
use crate::base::progress;
use crate::capture::{AlignedTrack, MarkerFrame};
use crate::dataset::noise::{estimate, JitterCheck};
use crate::layers;
use crate::net::device::ComputeDevice;
use crate::net::Model;
use crate::provenance::{self, Method, Provenance, Role, Stage};
use crate::report;
use crate::rig::animation::WeightAnimation;
use crate::solve::gaze;
use crate::solve::glitches::{self, Glitch, GlitchedMarker};
use crate::solve::learned::{jaw_override, predict_track, predict_weights, Fill};
use crate::solve::matching::{residual_rmse, MatchingSolver};
use crate::solve::priors::{Priors, PriorsSpec};
use crate::solve::refine::{marker_scales, refine_frame, refine_track, DataTerm, Prior};
use crate::solve::shot::{prepare, PreparedShot, ShotInputs, ShotOptions, Stabilise};
use crate::solve::stabilise::{self, Restabiliser};
use crate::solve::temporal::{self, Block, Smoothing, TemporalProblem};
use crate::solve::FrameSolve;

/// How the weights are solved.
#[derive(Debug, Clone)]
pub enum SolveMethod {
    /// The matching solve on the puppet, with its priors (`solve::priors`).
    Qp {
        /// The priors by channel name (default: none).
        priors: PriorsSpec,
        /// Where they came from, for errors: the priors file, or `--prior`.
        source: String,
    },
    /// The learned solve with a model from `fdls train`.
    Learned {
        /// The model directory.
        model: PathBuf,
        /// A layer whose jaw channels replace the predicted jaw (the jaw pass edit).
        jaw: Option<PathBuf>,
        /// Write only the jaw network's channels (the jaw pass).
        jaw_only: bool,
        /// How the networks' output is refined.
        refinement: Refinement,
        /// Where the networks run (`--device`).
        device: ComputeDevice,
    },
}

/// How the learned solve refines the networks' output: a MAP fit to the
/// markers around it (`solve::refine`), then the temporal term over the shot
/// (`solve::temporal`). The defaults were chosen for weight accuracy on
/// real-like performances (see the README).
#[derive(Debug, Clone, PartialEq)]
pub struct Refinement {
    /// Refine at all; false: the networks' raw output (`--raw`).
    pub enabled: bool,
    /// The prior around the networks' output, and sparsity (the same α on
    /// every channel; `channel_prior` scales it on some).
    pub prior: Prior,
    /// Channels whose prior is stronger or weaker (`--channel-prior`; by
    /// default the blinks, stronger).
    pub channel_prior: ChannelPrior,
    /// The marker error expected beyond tracking jitter (the actor is not
    /// the puppet), mm: each marker's residual is weighed by
    /// 1 / (jitter² + this²).
    pub marker_error_mm: f64,
    /// The temporal term (`time_s` 0: off).
    pub smoothing: Smoothing,
    /// Channels smoothed on another time scale (`--channel-smooth`; by
    /// default the blinks, on a shorter one).
    pub channel_smoothing: ChannelSmoothing,
    /// Re-stabilise the track against the solved pose (`solve::stabilise`).
    pub restabilise: bool,
}

impl Default for Refinement {
    fn default() -> Self {
        Refinement {
            enabled: true,
            prior: Prior::uniform(DEFAULT_PRIOR_ALPHA, 0.0),
            channel_prior: ChannelPrior::default(),
            marker_error_mm: DEFAULT_MARKER_ERROR_MM,
            smoothing: Smoothing {
                time_s: DEFAULT_SMOOTH_MS / 1000.0,
                huber_per_s2: DEFAULT_HUBER_PER_S2,
            },
            channel_smoothing: ChannelSmoothing::default(),
            restabilise: true,
        }
    }
}

impl Refinement {
    /// The prior on a puppet with these channels: α scaled per channel by
    /// `channel_prior` (a pattern that matches no channel is an error).
    pub fn prior_on(&self, names: &[String]) -> Result<Prior> {
        Ok(Prior {
            channel_factor: self.channel_prior.factors(names)?.into(),
            ..self.prior.clone()
        })
    }

    /// The refinement the solve flags describe, checked.
    pub fn from_flags(
        (raw, restabilise): (bool, bool),
        smooth_ms: f64,
        (prior_weight, sparsity): (f64, f64),
        marker_error_mm: f64,
        (channel_prior, channel_smoothing): (ChannelPrior, ChannelSmoothing),
    ) -> Result<Refinement> {
        use crate::solve::settings::Setting;
        Setting::SmoothMs.check("--smooth-ms", smooth_ms)?;
        Setting::PriorWeight.check("--prior-weight", prior_weight)?;
        Setting::Sparsity.check("--sparsity", sparsity)?;
        Setting::MarkerErrorMm.check("--marker-error-mm", marker_error_mm)?;
        let mut r = Refinement {
            enabled: !raw,
            restabilise,
            marker_error_mm,
            ..Default::default()
        };
        r.prior.alpha = prior_weight;
        r.prior.l1 = sparsity;
        r.channel_prior = channel_prior;
        r.channel_smoothing = channel_smoothing;
        r.smoothing.time_s = smooth_ms / 1000.0;
        if raw {
            if let Some(flag) = r.settings_changed().first() {
                anyhow::bail!(
                    "{flag} sets the refinement, which --raw leaves out (it writes the networks' output alone)"
                );
            }
        }
        r.channel_smoothing
            .check_applies(smooth_ms, ("--channel-smooth", "--smooth-ms 0"))?;
        Ok(r)
    }

    /// The flags whose settings differ from the default refinement's
    /// (`--raw` aside), in the order `fdls solve --help` lists them.
    pub fn settings_changed(&self) -> Vec<&'static str> {
        let d = Refinement::default();
        // Exactly the default's value, as the flag's default gives it.
        let differs = |a: f64, b: f64| a.to_bits() != b.to_bits();
        [
            ("--smooth-ms", self.smoothing != d.smoothing),
            ("--prior-weight", differs(self.prior.alpha, d.prior.alpha)),
            (
                "--marker-error-mm",
                differs(self.marker_error_mm, d.marker_error_mm),
            ),
            ("--sparsity", differs(self.prior.l1, d.prior.l1)),
            ("--no-restabilise", self.restabilise != d.restabilise),
            ("--channel-prior", self.channel_prior != d.channel_prior),
            (
                "--channel-smooth",
                self.channel_smoothing != d.channel_smoothing,
            ),
        ]
        .into_iter()
        .filter_map(|(flag, changed)| changed.then_some(flag))
        .collect()
    }
}

pub use crate::solve::refine::{
    ChannelFactor, ChannelPrior, ChannelScale, ChannelScales, DEFAULT_HUBER_PER_S2,
    DEFAULT_MARKER_ERROR_MM, DEFAULT_PRIOR_ALPHA, DEFAULT_SMOOTH_MS,
};
pub use crate::solve::temporal::ChannelSmoothing;

impl SolveMethod {
    /// The plain matching solve, without priors.
    pub fn qp() -> SolveMethod {
        SolveMethod::Qp {
            priors: PriorsSpec::default(),
            source: String::new(),
        }
    }

    /// The method with its networks on `device` (`--device`); the matching
    /// solve has no networks, so only the CPU is accepted there.
    pub fn on_device(mut self, device: ComputeDevice) -> Result<SolveMethod> {
        match &mut self {
            SolveMethod::Learned { device: d, .. } => *d = device,
            SolveMethod::Qp { .. } if device != ComputeDevice::Cpu => anyhow::bail!(
                "--device {device}: only the learned solve's networks run on a GPU; the matching solve (--method qp) runs on the CPU"
            ),
            SolveMethod::Qp { .. } => {}
        }
        Ok(self)
    }

    /// The method the flags ask for: `qp` (Some(true)), learned (Some(false),
    /// or by default when a model is given); jaw flags need the learned solve.
    pub fn choose(
        qp: Option<bool>,
        model: Option<PathBuf>,
        (jaw, jaw_only): (Option<PathBuf>, bool),
        refinement: Refinement,
        (priors, source): (PriorsSpec, String),
    ) -> anyhow::Result<SolveMethod> {
        match (qp.unwrap_or(model.is_none()), model) {
            (false, Some(_)) if !priors.is_empty() => {
                anyhow::bail!(
                    "--priors and --prior are options of the matching solve (--method qp)"
                )
            }
            (false, Some(model)) => Ok(SolveMethod::Learned {
                model,
                jaw,
                jaw_only,
                refinement,
                device: ComputeDevice::Cpu,
            }),
            (false, None) => {
                anyhow::bail!("--method learned needs --model MODEL_DIR (from `fdls train`)")
            }
            (true, _) if jaw.is_some() || jaw_only => {
                anyhow::bail!("--jaw and --jaw-only need the learned solve (--model)")
            }
            (true, _) => {
                let mut flags = refinement.settings_changed();
                if !refinement.enabled {
                    flags.insert(0, "--raw");
                }
                if !flags.is_empty() {
                    let one = flags.len() == 1;
                    anyhow::bail!(
                        "{} {} the learned solve's (--model); the matching solve (--method qp) does not use {}",
                        flags.join(", "),
                        if one { "is" } else { "are" },
                        if one { "it" } else { "them" }
                    )
                }
                Ok(SolveMethod::Qp { priors, source })
            }
        }
    }
}

/// One shot to solve.
#[derive(Debug, Clone)]
pub struct SolveRequest {
    /// Puppet, neutral markers and track.
    pub inputs: ShotInputs,
    /// Frames and alignment.
    pub opts: ShotOptions,
    /// Matching or learned.
    pub method: SolveMethod,
    /// The weight layer to write.
    pub out: PathBuf,
    /// Also a shot stage: sublayers [solve, puppet].
    pub stage: Option<PathBuf>,
    /// Write the per-frame least-squares problems as JSON (matching solve),
    /// for checking against a reference solver.
    pub export_problem: Option<PathBuf>,
}

/// A solved shot, in memory.
pub struct ShotSolve {
    /// Weights per frame, the puppet's channels.
    pub animation: WeightAnimation,
    /// Per-frame results (residuals).
    pub frames: Vec<FrameSolve>,
    /// The prepared shot it was solved from.
    pub prep: PreparedShot,
    /// What the layer records.
    pub provenance: Provenance,
    /// Time spent solving (not reading or writing).
    pub solve_time: Duration,
    /// The tracking glitches left out, per marker.
    pub glitches: Vec<GlitchedMarker>,
}

/// What `fdls solve` did.
#[derive(Debug, Clone, Serialize)]
pub struct SolveOutcome {
    /// The weight layer written.
    pub layer: PathBuf,
    /// The shot stage written, if asked for.
    pub stage: Option<PathBuf>,
    /// How it was solved.
    pub method: Method,
    /// Frames solved.
    pub frames: usize,
    /// Seconds solving (not reading or writing).
    pub seconds: f64,
    /// Frames per second of the solve.
    pub frames_per_second: f64,
    /// RMS marker residual over all frames, after alignment, mm.
    pub marker_rmse_mm: f64,
    /// The tracking glitches left out (`--glitch-mm`), per marker.
    pub glitches: Vec<GlitchedMarker>,
}

impl std::fmt::Display for SolveOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "fdls: solved {} frames in {:.3} s ({:.0} frames/s), marker RMSE {:.3} mm -> {}",
            self.frames,
            self.seconds,
            self.frames_per_second,
            self.marker_rmse_mm,
            self.layer.display()
        )?;
        if let Some(s) = &self.stage {
            write!(f, "\nfdls: shot stage -> {}", s.display())?;
        }
        Ok(())
    }
}

impl super::Outcome for SolveOutcome {}

/// Solves a shot and writes its layer (and stage).
pub fn run(req: &SolveRequest) -> Result<SolveOutcome> {
    progress::status(&format!(
        "solving {}{}",
        req.inputs.shot.display(),
        req.opts
            .frames
            .as_ref()
            .map(|r| format!(" frames {}", r.text))
            .unwrap_or_default()
    ));
    progress::fraction(0.05);
    // Refuse early, before solving, if the outputs would replace an input or an artist's file.
    let mut inputs = req.inputs.files();
    inputs.extend(req.opts.input_files());
    if let SolveMethod::Learned { jaw: Some(j), .. } = &req.method {
        inputs.push(j);
    }
    let mut outputs = vec![req.out.as_path()];
    outputs.extend(req.stage.as_deref());
    outputs.extend(req.export_problem.as_deref());
    provenance::check_outputs(&outputs, &inputs)?;
    provenance::check_overwritable(&req.out)?;
    if let Some(s) = &req.stage {
        provenance::check_overwritable(s)?;
    }
    let solved = solve_shot(req)?;
    progress::fraction(0.9);
    let meta = solved.prep.meta;
    layers::write_weight_layer(&req.out, &solved.animation, meta, &solved.provenance)?;
    progress::fraction(1.0);
    if let Some(s) = &req.stage {
        // The captured head motion moves the puppet; the weights stay head-relative.
        let head: Option<Vec<[f64; 16]>> = solved
            .prep
            .head_motion
            .as_ref()
            .map(|h| h.iter().map(|r| r.inverse().usd_matrix()).collect());
        layers::write_shot_stage(
            s,
            &[&req.out],
            &req.inputs.puppet,
            (&solved.prep.puppet.paths.skel_root, head.as_deref()),
            &solved.animation.frames,
            meta,
            &solved.provenance,
        )?;
    }
    let n = solved.frames.len();
    let secs = solved.solve_time.as_secs_f64();
    Ok(SolveOutcome {
        layer: req.out.clone(),
        stage: req.stage.clone(),
        method: solved.provenance.settings.method.unwrap_or(Method::Qp),
        frames: n,
        seconds: secs,
        frames_per_second: n as f64 / secs.max(1e-9),
        marker_rmse_mm: report::marker_rmse(&solved.frames) * solved.prep.mm_per_unit(),
        glitches: solved.glitches,
    })
}

/// Refuses a tracking-glitch threshold other than the default on a learned
/// solve that writes the networks alone, which would ignore it.
fn check_glitch_threshold_applies(req: &SolveRequest) -> Result<()> {
    let SolveMethod::Learned {
        refinement,
        jaw_only,
        ..
    } = &req.method
    else {
        return Ok(());
    };
    let changed = req.opts.glitch_mm().to_bits() != glitches::DEFAULT_GLITCH_MM.to_bits();
    if changed && (*jaw_only || !refinement.enabled) {
        let flag = if *jaw_only { "--jaw-only" } else { "--raw" };
        anyhow::bail!(
            "--glitch-mm judges glitches against the refinement, which {flag} leaves out (the networks alone read the track as given)"
        );
    }
    Ok(())
}

/// Solves a shot in memory (no output written): what `run`, the demo and
/// the benchmarks share.
pub fn solve_shot(req: &SolveRequest) -> Result<ShotSolve> {
    check_glitch_threshold_applies(req)?;
    match &req.method {
        SolveMethod::Qp { priors, source } => solve_matching(req, priors, source),
        SolveMethod::Learned { model, device, .. } => {
            // The model is read, and packed for the CPU kernel, while the shot is.
            let cpu = *device == ComputeDevice::Cpu;
            let (loaded, prepared) = crate::base::error::alongside(
                (model, "loading the model"),
                || {
                    let m = Model::load(model)?;
                    if cpu {
                        m.pack_for_cpu_kernel();
                    }
                    Ok(m)
                },
                || prepare_learned(req),
            );
            let loaded = loaded?.on_device(*device)?;
            solve_prepared(req, &loaded, prepared?)
        }
    }
}

/// The matching solve (Eq. 2) of a shot.
fn solve_matching(req: &SolveRequest, priors: &PriorsSpec, source: &str) -> Result<ShotSolve> {
    let mut prep = prepare(&req.inputs, &req.opts, Stage::Solve)?;
    let resolved = priors.resolve(&prep.marker_puppet, source)?;
    let solver =
        MatchingSolver::new(&prep.marker_puppet).with_priors(resolved.clone(), prep.mm_per_unit());
    let bar =
        progress::bars().then(|| progress::bar(prep.track.frames.len() as u64, "matching solve"));
    let t = Instant::now();
    let mut frames = solver.solve_track(&prep.track, bar.as_ref());
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let mut w: Vec<Vec<f64>> = frames.iter().map(|f| f.weights.clone()).collect();
    let units = (prep.mm_per_unit(), req.opts.glitch_mm());
    let rejected = glitches::reject_by_matching(&solver, (&mut prep.track, &mut w), units);
    for (i, f) in rejected.solves {
        frames[i] = f;
    }
    if let Some(stab) = &req.opts.stabilise {
        let (refitted, track, correction) =
            head_refits(&prep, stab, frames, |track| solver.solve_track(track, None))?;
        frames = refitted;
        prep.track = track;
        if let Some(h) = &mut prep.head_motion {
            *h = stabilise::compose(h, &correction);
        }
    }
    let solve_time = t.elapsed();
    if let Some(path) = &req.export_problem {
        export_problem(path, &prep, &solver, &frames, &resolved)?;
    }
    let provenance = prep.provenance.clone().with(|s| {
        s.method = Some(Method::Qp);
        s.glitch_mm = Some(req.opts.glitch_mm());
        if !priors.is_empty() {
            s.other.insert("priors".into(), priors.describe());
        }
    });
    let names = (&prep.markers.names[..], &prep.track.frames[..]);
    let glitches = glitches::warn(&rejected.glitches, names, req.opts.glitch_mm());
    finish(prep, (frames, glitches), solve_time, provenance)
}

/// Rounds of head re-stabilisation for a stabilised world-space track: the
/// head refitted on the rigid markers to the poses `solve` found, and the
/// shot solved again on the corrected markers; `frames` is the first solve.
/// Returns the last solve, the corrected track and the correction.
fn head_refits(
    prep: &PreparedShot,
    stab: &Stabilise,
    mut frames: Vec<FrameSolve>,
    solve: impl Fn(&AlignedTrack) -> Vec<FrameSolve>,
) -> Result<(Vec<FrameSolve>, AlignedTrack, stabilise::HeadMotion)> {
    const ROUNDS: usize = 2;
    let s = prep.head_stabiliser(stab)?;
    let original = &prep.track;
    let fps = prep.meta.time_codes_per_second;
    let (mut track, mut correction) = (original.clone(), Vec::new());
    for _ in 0..ROUNDS {
        let w: Vec<Vec<f64>> = frames.iter().map(|f| f.weights.clone()).collect();
        correction = s.refit(&prep.marker_puppet, original, &w, fps);
        track = stabilise::apply(original, &correction);
        frames = solve(&track);
    }
    Ok((frames, track, correction))
}

/// The learned solve (§4.4) of a shot with a loaded model: the networks
/// per frame, then (unless raw or the jaw pass) the refinement.
pub fn solve_learned(req: &SolveRequest, model: &Model) -> Result<ShotSolve> {
    let SolveMethod::Learned { model: dir, .. } = &req.method else {
        anyhow::bail!("the learned solve needs a model");
    };
    // The networks are packed for the CPU kernel while the shot is read.
    let (packed, prepared) = crate::base::error::alongside(
        (dir, "packing the model"),
        || {
            model.pack_for_cpu_kernel();
            Ok(())
        },
        || prepare_learned(req),
    );
    packed?;
    solve_prepared(req, model, prepared?)
}

/// The shot of a learned solve, prepared on every frame (the temporal term
/// needs the frames around those asked for), and the frames asked for.
fn prepare_learned(req: &SolveRequest) -> Result<(PreparedShot, Option<FrameRange>)> {
    let mut opts = req.opts.clone();
    let range = opts.frames.take();
    Ok((prepare(&req.inputs, &opts, Stage::Solve)?, range))
}

/// Says how many marker positions of the frames `want` are occluded.
fn log_occluded(track: &AlignedTrack, want: &[usize]) {
    let occluded: usize = want
        .iter()
        .map(|&i| track.x[i].iter().filter(|p| p.is_none()).count())
        .sum();
    if occluded > 0 {
        log::info!(
            "{occluded} occluded marker position(s) imputed from the puppet before the forward pass"
        );
    }
}

/// [`solve_learned`] of a prepared shot.
fn solve_prepared(
    req: &SolveRequest,
    model: &Model,
    (mut prep, range): (PreparedShot, Option<FrameRange>),
) -> Result<ShotSolve> {
    let SolveMethod::Learned {
        model: dir,
        jaw,
        jaw_only,
        refinement,
        device,
    } = &req.method
    else {
        anyhow::bail!("the learned solve needs a model");
    };
    model.check_rig(&prep.marker_puppet, &prep.markers.names, dir)?;
    // What a noise-conditioned model's networks read the shot as (1 where
    // the jitter cannot be estimated).
    let noise_scale = jitter_against_the_model(&prep, model, &req.inputs.shot)
        .as_ref()
        .map_or(1.0, JitterCheck::read_as);
    if let Some(r) = &range {
        crate::solve::shot::check_range(r, &prep.track, &req.inputs.shot)?;
    }
    let want: Vec<usize> = match &range {
        Some(r) => r
            .time_codes()
            .iter()
            .filter_map(|&f| prep.track.frame_index(f))
            .collect(),
        None => (0..prep.track.frames.len()).collect(),
    };
    let refine = refinement.enabled && !*jaw_only;
    log_occluded(&prep.track, &want);
    let t = Instant::now();
    let glitch_mm = req.opts.glitch_mm();
    let (frames, glitched) = if refine {
        refined_frames(
            &prep,
            (model, noise_scale),
            (jaw.as_deref(), req.export_problem.as_deref()),
            (refinement, glitch_mm),
            &want,
        )?
    } else {
        let track = prep.track.select_indices(&want);
        let rows = jaw_rows(jaw.as_deref(), model, &track.frames, &prep)?;
        let frames = predict_track(
            &prep.marker_puppet,
            &track,
            model,
            (rows.as_deref(), *jaw_only),
            noise_scale,
        )?;
        // The networks alone read the track as given: glitches are found
        // against the refinement.
        (frames, Vec::new())
    };
    let solve_time = t.elapsed();
    let names = (&prep.markers.names[..], &prep.track.frames[..]);
    let glitched = glitches::warn(&glitched, names, glitch_mm);
    prep.keep_frames(&want);
    let method = if *jaw_only {
        Method::LearnedJawOnly
    } else {
        Method::Learned
    };
    let manifest = dir.join("manifest.json");
    let weights = dir.join("model.safetensors");
    // The loaded weights were checked against this hash: it is what the
    // solve used, without hashing the file a second time.
    let weights_hash = match &model.manifest.weights_sha256 {
        Some(h) => h.clone(),
        None => provenance::file_hash(&weights)?,
    };
    let mut provenance = prep
        .provenance
        .clone()
        .with(|s| {
            s.method = Some(method);
            s.frames = range.as_ref().map(|r| r.text.clone());
            s.device = Some(device.to_string());
            if !*jaw_only {
                record_refinement(s, refine, refinement);
            }
            if refine {
                s.glitch_mm = Some(glitch_mm);
            }
        })
        .input(Role::Model, &manifest, &provenance::file_hash(&manifest)?)
        .input(Role::ModelWeights, &weights, &weights_hash);
    if let Some(j) = jaw {
        provenance = provenance.input(Role::Jaw, j, &provenance::file_hash(j)?);
    }
    finish(prep, (frames, glitched), solve_time, provenance)
}

fn record_refinement(s: &mut crate::provenance::Settings, refine: bool, r: &Refinement) {
    if !refine {
        s.refine = Some("raw".into());
        return;
    }
    s.refine = Some("map".into());
    s.prior_alpha = Some(r.prior.alpha);
    s.marker_error_mm = Some(r.marker_error_mm);
    s.smooth_ms = Some(r.smoothing.time_s * 1000.0);
    s.restabilise = Some(r.restabilise);
    if r.prior.l1 > 0.0 {
        s.other.insert("priorL1".into(), r.prior.l1.to_string());
    }
    s.other
        .insert("channelPrior".into(), r.channel_prior.to_string());
    if r.channel_prior.holds_gaze() {
        s.other.insert("gazeHold".into(), gaze::described());
    }
    if r.smoothing.time_s > 0.0 {
        s.other
            .insert("channelSmooth".into(), r.channel_smoothing.to_string());
    }
}

/// Per frame, the jaw edit's jaw channels, if an edit is given.
type JawRows = Option<Vec<Option<Vec<f32>>>>;

fn jaw_rows(
    jaw: Option<&std::path::Path>,
    model: &Model,
    frames: &[f64],
    prep: &PreparedShot,
) -> Result<JawRows> {
    jaw.map(|path| jaw_override(path, model, frames, &prep.puppet.channel_names()))
        .transpose()
}

/// Each marker's expected error, puppet units: jitter (the model's
/// augmentation noise) and the mismatch, in quadrature.
fn marker_errors(prep: &PreparedShot, model: &Model, r: &Refinement) -> Vec<f64> {
    marker_scales(
        &model.manifest.training_noise_mm(&prep.markers.names),
        r.marker_error_mm,
        prep.mm_per_unit(),
    )
}

/// The whole track's jitter against the model's training noise (the whole
/// track, not just the frames asked for, so a farm chunk says what the shot
/// does): warned where it is well above what the networks read, with what to
/// do about it; said where a noise-conditioned model reads it.
fn jitter_against_the_model(
    prep: &PreparedShot,
    model: &Model,
    shot: &Path,
) -> Option<JitterCheck> {
    let shot = shot.display().to_string();
    let seen = estimate(&prep.track, &prep.markers.names, prep.mm_per_unit(), &shot).ok()?;
    let check = model.manifest.jitter_check(&seen)?;
    if check.too_noisy() {
        log::warn!("{shot}: {check}");
    } else if check.reach > 1.0 {
        log::info!("{shot}: {check}");
    }
    Some(check)
}

/// Bounds per frame: [0, 1], an edited jaw pinned where the edit has a sample.
fn bounds(
    d: usize,
    jaw_idx: &[usize],
    jaw_rows: &JawRows,
    frames: usize,
) -> (Vec<Vec<f64>>, Vec<Vec<f64>>) {
    (0..frames)
        .map(|k| {
            let (mut lo, mut hi) = (vec![0.0; d], vec![1.0; d]);
            if let Some(Some(row)) = jaw_rows.as_ref().map(|rows| &rows[k]) {
                for (j, &c) in jaw_idx.iter().enumerate() {
                    let v = (row[j] as f64).clamp(0.0, 1.0);
                    (lo[c], hi[c]) = (v, v);
                }
            }
            (lo, hi)
        })
        .unzip()
}

/// The temporal blocks holding the frames `want`.
fn blocks_for(prep: &PreparedShot, want: &[usize]) -> Vec<Block> {
    temporal::blocks(&prep.track.frames, prep.meta.time_codes_per_second)
        .into_iter()
        .filter(|b| want.iter().any(|i| b.own.contains(i)))
        .collect()
}

/// The items of `v` at the indices `idx`, in their order.
fn at<T: Clone>(v: &[T], idx: &[usize]) -> Vec<T> {
    idx.iter().map(|&i| v[i].clone()).collect()
}

/// Seconds spent in a block's stages, for `-v`.
#[derive(Default)]
struct StageTimes {
    networks: f64,
    refinement: f64,
    restabilisation: f64,
}

/// `f()`, its seconds added to `total`.
fn timed<T>(total: &mut f64, f: impl FnOnce() -> T) -> T {
    let started = Instant::now();
    let out = f();
    *total += started.elapsed().as_secs_f64();
    out
}

/// A block's solve: weights and the markers they were fitted to on every
/// frame of its window, and the tracking glitches left out (frames as
/// indices of the window).
struct BlockSolve {
    weights: Vec<Vec<f64>>,
    track: AlignedTrack,
    glitches: Vec<Glitch>,
}

/// What every block of a refined solve shares.
struct Refiner<'a> {
    prep: &'a PreparedShot,
    model: &'a Model,
    jaw: Option<&'a std::path::Path>,
    r: &'a Refinement,
    data: DataTerm<'a>,
    /// The refinement's prior, its factor per channel resolved on the puppet.
    prior: Prior,
    /// Per channel, the factor on the temporal term's λ, resolved on the puppet.
    lambda_factors: Vec<f64>,
    /// The eyes whose gaze the prior holds through blinks (none where the
    /// channel prior leaves out its blink default, or the puppet has no gaze).
    eyes: Vec<gaze::Eye>,
    jaw_idx: Vec<usize>,
    /// The rigid re-stabilisation against the solved pose.
    restabiliser: Restabiliser,
    /// The problems solved, for `--export-problem` (checked against a reference solver).
    export: Option<std::sync::Mutex<Vec<serde_json::Value>>>,
    /// The shot's jitter over the model's noise model, for a noise-conditioned model.
    noise_scale: f64,
    /// The tracking-glitch threshold, mm (0: off).
    glitch_mm: f64,
}

impl Refiner<'_> {
    fn new<'a>(
        prep: &'a PreparedShot,
        (model, noise_scale, glitch_mm): (&'a Model, f64, f64),
        jaw: Option<&'a std::path::Path>,
        r: &'a Refinement,
    ) -> Result<Refiner<'a>> {
        let names = prep.puppet.channel_names();
        Ok(Refiner {
            prep,
            model,
            jaw,
            r,
            data: DataTerm::new(&prep.marker_puppet, &marker_errors(prep, model, r)),
            prior: r.prior_on(&names)?,
            lambda_factors: r.channel_smoothing.lambda_factors(&names)?,
            eyes: if r.channel_prior.holds_gaze() {
                gaze::eyes(&names)
            } else {
                Vec::new()
            },
            jaw_idx: model
                .manifest
                .jaw_channels
                .iter()
                .filter_map(|c| prep.puppet.channel_index(c))
                .collect(),
            restabiliser: Restabiliser::new(&prep.marker_puppet, prep.mm_per_unit()),
            export: None,
            noise_scale,
            glitch_mm,
        })
    }

    /// While a lid closes, the gaze held from the open frames around it on
    /// the prior (`solve::gaze`), and those frames refined again on it.
    fn hold_gaze(
        &self,
        track: &AlignedTrack,
        (w_net, w): (&mut [Vec<f64>], &mut [Vec<f64>]),
        (lo, hi): (&[Vec<f64>], &[Vec<f64>]),
        fps: f64,
    ) {
        let reach = gaze::open_frames(fps);
        for f in gaze::hold_through_blinks(w_net, w, &track.frames, (&self.eyes, reach)) {
            let start = w[f].clone();
            let bounds = (&lo[f][..], &hi[f][..]);
            w[f] = refine_frame(
                &self.data,
                &track.x[f],
                &w_net[f],
                &start,
                &self.prior,
                bounds,
            );
        }
    }

    /// Records a block's problems and solutions for `--export-problem`.
    fn record(
        &self,
        track: &crate::capture::AlignedTrack,
        w_net: &[Vec<f64>],
        (lo, hi): (&[Vec<f64>], &[Vec<f64>]),
        (per_frame, solution): (&[Vec<f64>], &[Vec<f64>]),
        (lambda, delta, event_weights): (f64, f64, &[Vec<f64>]),
    ) {
        let Some(export) = &self.export else { return };
        let block = serde_json::json!({
            "frames": track.frames,
            "x": track.x,
            "w_net": w_net,
            "lo": lo,
            "hi": hi,
            "inv_s2": self.data.marker_weights(),
            // α per channel.
            "alpha": (0..self.data.channels()).map(|c| self.prior.alpha_of(c)).collect::<Vec<_>>(),
            "l1": self.prior.l1,
            "lambda": lambda,
            // λ's factor per residual (frame, channel), lowered at fast events.
            "lambda_weights": event_weights,
            "delta": delta,
            "per_frame": per_frame,
            "solution": solution,
        });
        export.lock().expect("export lock").push(block);
    }

    fn networks(
        &self,
        track: &crate::capture::AlignedTrack,
        rows: &JawRows,
        fill: Fill,
    ) -> Result<Vec<Vec<f64>>> {
        predict_weights(
            &self.prep.marker_puppet,
            track,
            self.model,
            (rows.as_deref(), false),
            fill,
            self.noise_scale,
        )
    }

    /// The rigid re-stabilisation of a block's `original` track against the
    /// networks' poses, and the networks' reading of the corrected markers.
    fn restabilised(
        &self,
        original: &crate::capture::AlignedTrack,
        rows: &JawRows,
        fps: f64,
        stages: &mut StageTimes,
    ) -> Result<(crate::capture::AlignedTrack, Vec<Vec<f64>>)> {
        // The head is fitted 30 times a second or more (the wander is
        // slow): at 60 fps the networks' first reading runs on every other
        // frame, and on every frame missing a marker (the second reading
        // fills those from the first).
        let sampled = head_fit_frames(original, fps);
        let first = original.select_indices(&sampled);
        let first_rows = rows.as_ref().map(|r| at(r, &sampled));
        let w_first = timed(&mut stages.networks, || {
            self.networks(&first, &first_rows, Fill::MatchingSolve)
        })?;
        // The head is fitted to the networks' poses, not to the refined
        // ones: the refinement has already bent the weights towards the
        // wandering markers, so a head fitted to its poses finds less of
        // the wander. Over three seeds the variants' mean MAE went
        // 0.0306 -> 0.0305 and the held-out six's 0.0310 -> 0.0307 (all
        // seven shared shots within 0.0005), and one per-frame refinement
        // is saved. One round: a second moved sh010-sh070's and the
        // validation variants' MAE by under 0.0005 either way (measured
        // with the head fitted to the refined poses).
        crate::base::cancel::check_interrupted()?;
        let track = timed(&mut stages.restabilisation, || {
            self.restabiliser.apply_sampled(
                &self.prep.marker_puppet,
                original,
                (&sampled, &w_first),
                fps,
            )
        });
        // The occluded markers filled from the networks' first reading,
        // not a second matching solve per frame (that solve is serial
        // within an occlusion: 2.5-6 ms on sh060).
        let fill = every_frame(&sampled, w_first, original.frames.len());
        let w_net = timed(&mut stages.networks, || {
            self.networks(&track, rows, Fill::Weights(&fill))
        })?;
        Ok((track, w_net))
    }

    /// One block: the networks; the rigid re-stabilisation against their
    /// poses, then the networks again on the corrected markers; the
    /// per-frame refinement; then the temporal solve. Returns the weights
    /// and the markers they were fitted to, on every frame of the window.
    fn block(&self, window: std::ops::Range<usize>) -> Result<BlockSolve> {
        // A farm's cancel is honoured between blocks and between their stages.
        use crate::base::cancel::check_interrupted;
        check_interrupted()?;
        let idx: Vec<usize> = window.collect();
        let original = self.prep.track.select_indices(&idx);
        let rows = jaw_rows(self.jaw, self.model, &original.frames, self.prep)?;
        let (lo, hi) = bounds(self.data.channels(), &self.jaw_idx, &rows, idx.len());
        let mut stages = StageTimes::default();
        let fps = self.prep.meta.time_codes_per_second;
        let (mut track, mut w_net) = if self.r.restabilise {
            self.restabilised(&original, &rows, fps, &mut stages)?
        } else {
            let w_net = timed(&mut stages.networks, || {
                self.networks(&original, &rows, Fill::MatchingSolve)
            })?;
            (original, w_net)
        };
        let mut w = timed(&mut stages.refinement, || {
            refine_track(&self.data, &track.x, &w_net, &self.prior, (&lo, &hi))
        });
        let glitched =
            self.without_glitches(&mut track, (&mut w_net, &mut w), &rows, (&lo, &hi))?;
        log::debug!(
            "block of {} frames: networks {:.3} s, per-frame refinement {:.3} s, re-stabilisation {:.3} s",
            idx.len(),
            stages.networks,
            stages.refinement,
            stages.restabilisation
        );
        self.hold_gaze(&track, (&mut w_net, &mut w), (&lo, &hi), fps);
        let (lambda, delta) = self.r.smoothing.per_frame(fps);
        let per_frame = w.clone();
        check_interrupted()?;
        let smoothed = idx.len() >= 3 && lambda > 0.0;
        let event_weights = if smoothed {
            let problem = TemporalProblem::new(
                &self.data,
                &track.frames,
                (&track.x, &w_net),
                (lo.clone(), hi.clone()),
                self.prior.clone(),
                (lambda, delta),
            )
            .with_event_weights(&w)
            .with_channel_factors(&self.lambda_factors);
            let started = Instant::now();
            let (smooth, stats) = problem.solve(&w);
            log::debug!(
                "temporal solve of {} frames: {} ADMM + {} Newton iterations ({} factored), KKT {:.1e}, {:.3} s",
                idx.len(),
                stats.splitting_iterations,
                stats.iterations,
                stats.factorisations,
                stats.kkt,
                started.elapsed().as_secs_f64()
            );
            if stats.kkt > 1e-6 {
                log::warn!(
                    "temporal solve of frames {}-{} stopped with a KKT violation of {:.1e}",
                    track.frames[0],
                    track.frames[track.frames.len() - 1],
                    stats.kkt
                );
            }
            w = smooth;
            problem.weights().to_vec()
        } else {
            Vec::new()
        };
        let lambda = if smoothed { lambda } else { 0.0 };
        self.record(
            &track,
            &w_net,
            (&lo, &hi),
            (&per_frame, &w),
            (lambda, delta, &event_weights),
        );
        Ok(BlockSolve {
            weights: w,
            track,
            glitches: glitched,
        })
    }

    /// Leaves a block's tracking glitches (found against the per-frame
    /// refinement) out of its track, and reads their frames again: the
    /// networks, with the markers left out filled by a matching solve, then
    /// the refinement.
    fn without_glitches(
        &self,
        track: &mut AlignedTrack,
        (w_net, w): (&mut [Vec<f64>], &mut [Vec<f64>]),
        rows: &JawRows,
        (lo, hi): (&[Vec<f64>], &[Vec<f64>]),
    ) -> Result<Vec<Glitch>> {
        let times = &track.frames;
        let found = glitches::reject(
            &self.prep.marker_puppet,
            (&mut track.x, w),
            (self.prep.mm_per_unit(), self.glitch_mm),
            |x, idx| -> Result<Vec<(Vec<f64>, Vec<f64>)>> {
                let sub = AlignedTrack {
                    frames: at(times, idx),
                    x: at(x, idx),
                };
                let sub_rows = rows.as_ref().map(|r| at(r, idx));
                let net = self.networks(&sub, &sub_rows, Fill::MatchingSolve)?;
                let bounds = (&at(lo, idx)[..], &at(hi, idx)[..]);
                let refined = refine_track(&self.data, &sub.x, &net, &self.prior, bounds);
                Ok(net.into_iter().zip(refined).collect())
            },
            |(_, refined): &(Vec<f64>, Vec<f64>)| refined.as_slice(),
        )?;
        for (i, (net, _)) in found.solves {
            w_net[i] = net;
        }
        Ok(found.glitches)
    }
}

/// The frames (indices into `track`) the head is fitted on: enough for 30
/// fits a second, every frame with a marker missing, and the last.
fn head_fit_frames(track: &crate::capture::AlignedTrack, fps: f64) -> Vec<usize> {
    let stride = ((fps / HEAD_FITS_PER_SECOND).floor() as usize).max(1);
    let n = track.frames.len();
    (0..n)
        .filter(|&i| i % stride == 0 || i + 1 == n || track.x[i].iter().any(|p| p.is_none()))
        .collect()
}

/// The fewest head fits a second of the re-stabilisation: its smoothing
/// over [`stabilise::RIGID_SMOOTH_S`] averages 7 or more of them.
const HEAD_FITS_PER_SECOND: f64 = 30.0;

/// Weights on every frame from weights on the frames `sampled` (ascending):
/// each frame takes the last sampled frame's at or before it.
fn every_frame(sampled: &[usize], weights: Vec<Vec<f64>>, frames: usize) -> Vec<Vec<f64>> {
    if sampled.len() == frames {
        return weights;
    }
    let mut out = Vec::with_capacity(frames);
    let mut k = 0;
    for i in 0..frames {
        while k + 1 < sampled.len() && sampled[k + 1] <= i {
            k += 1;
        }
        out.push(weights[k].clone());
    }
    out
}

/// The refined solve of the frames `want` (indices of the prepared track):
/// each fixed temporal block holding them solved on its window (its frames
/// and margins), its own frames kept. A frame's result does not depend on
/// which frames were asked for, so farm chunks merge to the whole-shot solve.
fn refined_frames(
    prep: &PreparedShot,
    (model, noise_scale): (&Model, f64),
    (jaw, export): (Option<&std::path::Path>, Option<&std::path::Path>),
    (r, glitch_mm): (&Refinement, f64),
    want: &[usize],
) -> Result<(Vec<FrameSolve>, Vec<Glitch>)> {
    let mut refiner = Refiner::new(prep, (model, noise_scale, glitch_mm), jaw, r)?;
    if export.is_some() {
        refiner.export = Some(Default::default());
    }
    let mut solved: std::collections::BTreeMap<usize, (Vec<f64>, MarkerFrame)> = Default::default();
    // Blocks are independent problems: solved in parallel, kept in order.
    use rayon::prelude::*;
    let blocks = blocks_for(prep, want);
    let results: Vec<_> = blocks
        .par_iter()
        .map(|b| refiner.block(b.window.clone()))
        .collect::<Result<_>>()?;
    // A glitch is reported by the block that keeps its frame, on a frame asked for.
    let mut glitched = Vec::new();
    for (b, solve) in blocks.iter().zip(results) {
        for ((i, w), x) in b.window.clone().zip(solve.weights).zip(solve.track.x) {
            if b.own.contains(&i) {
                solved.insert(i, (w, x));
            }
        }
        glitched.extend(
            solve
                .glitches
                .into_iter()
                .map(|g| Glitch {
                    frame: b.window.start + g.frame,
                    ..g
                })
                .filter(|g| b.own.contains(&g.frame) && want.contains(&g.frame)),
        );
    }
    if let (Some(path), Some(blocks)) = (export, refiner.export) {
        // Blocks were solved in parallel: written in frame order.
        let mut exported = blocks.into_inner().expect("export lock");
        exported.sort_by(|x, y| {
            x["frames"][0]
                .as_f64()
                .partial_cmp(&y["frames"][0].as_f64())
                .expect("frames are numbers")
        });
        let doc = serde_json::json!({
            "channels": prep.puppet.channel_names(),
            "markers": prep.markers.names,
            "basis": matrix_rows(&prep.marker_puppet.linear_basis()),
            "rest": prep.marker_puppet.rest,
            "linear": prep.marker_puppet.is_linear(),
            "blocks": exported,
        });
        crate::atomic::write_file(path, serde_json::to_string(&doc)?.as_bytes())?;
    }
    let frames: Vec<(usize, (Vec<f64>, MarkerFrame))> = want
        .iter()
        .map(|&i| {
            (
                i,
                solved.remove(&i).expect("every wanted frame is in a block"),
            )
        })
        .collect();
    // Each frame's residual evaluates the puppet: in parallel (2 ms serial on sh060).
    let frames = frames
        .into_par_iter()
        .map(|(i, (w, x))| FrameSolve {
            frame: prep.track.frames[i],
            rmse: residual_rmse(&prep.marker_puppet, &w, &x),
            markers_used: x.iter().filter(|p| p.is_some()).count(),
            weights: w,
        })
        .collect();
    Ok((frames, glitched))
}

fn finish(
    prep: PreparedShot,
    (frames, glitches): (Vec<FrameSolve>, Vec<GlitchedMarker>),
    solve_time: Duration,
    provenance: Provenance,
) -> Result<ShotSolve> {
    let animation = WeightAnimation {
        anim_path: prep.animation_path()?,
        channels: prep.puppet.channel_names(),
        frames: frames.iter().map(|f| f.frame).collect(),
        weights: frames.iter().map(|f| f.weights.clone()).collect(),
    };
    Ok(ShotSolve {
        animation,
        frames,
        prep,
        provenance,
        solve_time,
        glitches,
    })
}

fn matrix_rows(m: &nalgebra::DMatrix<f64>) -> Vec<Vec<f64>> {
    (0..m.nrows())
        .map(|r| m.row(r).iter().copied().collect())
        .collect()
}

fn export_problem(
    path: &std::path::Path,
    prep: &PreparedShot,
    solver: &MatchingSolver,
    frames: &[FrameSolve],
    priors: &Priors,
) -> Result<()> {
    let rows = matrix_rows(solver.basis());
    let rest: Vec<f64> = prep
        .marker_puppet
        .rest
        .iter()
        .flat_map(|p| p.iter().copied())
        .collect();
    let per_frame: Vec<serde_json::Value> = prep
        .track
        .x
        .iter()
        .zip(frames)
        .map(|(x, s)| serde_json::json!({"frame": s.frame, "x": x, "w": s.weights}))
        .collect();
    let doc = serde_json::json!({
        "channels": prep.puppet.channel_names(),
        "markers": prep.markers.names,
        "basis": rows,
        "rest": rest,
        "linear": prep.marker_puppet.is_linear(),
        "frames": per_frame,
        "mm_per_unit": prep.mm_per_unit(),
        "priors": {
            "l2": priors.l2, "l1": priors.l1, "symmetry": priors.symmetry,
            "mirrors": priors.mirrors, "exclusive": priors.exclusive,
            "multipliers": priors.multipliers, "offsets": priors.offsets,
        },
    });
    crate::atomic::write_file(path, serde_json::to_string(&doc)?.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn track(n: usize, occluded: &[usize]) -> crate::capture::AlignedTrack {
        crate::capture::AlignedTrack {
            frames: (0..n).map(|f| 1001.0 + f as f64).collect(),
            x: (0..n)
                .map(|f| vec![(!occluded.contains(&f)).then_some([0.0; 3]); 2])
                .collect(),
        }
    }

    #[test]
    fn the_head_is_fitted_thirty_times_a_second_and_wherever_a_marker_is_missing() {
        let t = track(9, &[3]);
        assert_eq!(head_fit_frames(&t, 60.0), vec![0, 2, 3, 4, 6, 8]);
        assert_eq!(head_fit_frames(&track(8, &[]), 60.0), vec![0, 2, 4, 6, 7]);
        assert_eq!(head_fit_frames(&t, 120.0), vec![0, 3, 4, 8]);
        for fps in [24.0, 30.0, 48.0] {
            assert_eq!(
                head_fit_frames(&t, fps),
                (0..9).collect::<Vec<_>>(),
                "{fps}"
            );
        }
    }

    #[test]
    fn sampled_weights_reach_every_frame_from_the_last_sampled_one() {
        let w = |v: f64| vec![v];
        let out = every_frame(&[0, 2, 3], vec![w(0.0), w(2.0), w(3.0)], 5);
        assert_eq!(out, vec![w(0.0), w(0.0), w(2.0), w(3.0), w(3.0)]);
        let all = vec![w(1.0), w(2.0)];
        assert_eq!(every_frame(&[0, 1], all.clone(), 2), all);
    }
}
