//! `fdls finetune`: L-BFGS fine-tuning of a solve on artist-chosen channels,
//! markers and frames (paper §4.5), written as a layer over the solve.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use serde::Serialize;

use super::{mean, same_file};
use crate::base::frames::FrameRange;
use crate::base::names::NamePatterns;
use crate::capture::AlignedTrack;
use crate::layers;
use crate::provenance::{self, Role, Stage};
use crate::rig::animation::{self, WeightAnimation};
use crate::solve::finetune::{finetune, FinetuneSpec};
use crate::solve::glitches;
use crate::solve::matching::MatchingSolver;
use crate::solve::shot::{read_shot, PreparedShot, ShotInputs, ShotOptions};
use crate::solve::stabilise;

/// A fine-tune of a shot's solve.
#[derive(Debug, Clone, Default)]
pub struct FinetuneRequest {
    /// Puppet, neutral markers and track.
    pub inputs: ShotInputs,
    /// Alignment (anchors / neutral frame) and the frames to fine-tune.
    pub opts: ShotOptions,
    /// The solve to start from: a weight layer, or a stage composing several.
    pub solve: PathBuf,
    /// Channels to move; None: every channel but the jaw's.
    pub channels: Option<NamePatterns>,
    /// Markers to match on; None: all.
    pub markers: Option<NamePatterns>,
    /// λ of the temporal smoothness term (0: frames independent).
    pub smoothness: f64,
    /// The jaw's channels (frozen unless named in `channels`): a model's;
    /// None: the puppet's by name.
    pub jaw_channels: Option<Vec<String>>,
    /// The fine-tuned layer.
    pub out: PathBuf,
}

/// What a fine-tune did.
#[derive(Debug, Clone, Serialize)]
pub struct FinetuneOutcome {
    /// The layer written.
    pub layer: PathBuf,
    /// The layers the start was composed from, strongest first.
    pub read: Vec<PathBuf>,
    /// Channels moved.
    pub channels: Vec<String>,
    /// Markers matched.
    pub markers: Vec<String>,
    /// Frames fine-tuned.
    pub frames: usize,
    /// Seconds spent optimising.
    pub seconds: f64,
    /// L-BFGS iterations.
    pub iterations: u64,
    /// Chosen-marker RMSE before, mean over frames, mm.
    pub rmse_before_mm: f64,
    /// Chosen-marker RMSE after, mean over frames, mm.
    pub rmse_after_mm: f64,
    /// Frames whose chosen-marker RMSE went up (0 without smoothness).
    pub raised_frames: usize,
}

impl std::fmt::Display for FinetuneOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let read: Vec<String> = self.read.iter().map(|p| p.display().to_string()).collect();
        writeln!(f, "fdls: read {}", read.join(" over "))?;
        writeln!(
            f,
            "fdls: fine-tuned {} channel(s) on {} marker(s) over {} frame(s) in {:.3} s ({:.0} frames/s, {} L-BFGS iterations)",
            self.channels.len(),
            self.markers.len(),
            self.frames,
            self.seconds,
            self.frames as f64 / self.seconds.max(1e-9),
            self.iterations
        )?;
        write!(
            f,
            "fdls: chosen-marker RMSE {:.3} -> {:.3} mm (mean over frames); raised on {} frame(s) -> {}",
            self.rmse_before_mm,
            self.rmse_after_mm,
            self.raised_frames,
            self.layer.display()
        )
    }
}

/// The channels to fine-tune: as asked, or all but the jaw's.
fn chosen_channels(req: &FinetuneRequest, names: &[String]) -> Result<Vec<usize>> {
    if let Some(p) = &req.channels {
        return p.select(names, "channel");
    }
    let jaw: Vec<usize> = match &req.jaw_channels {
        Some(j) => (0..names.len())
            .filter(|&i| j.contains(&names[i]))
            .collect(),
        None => crate::net::regions::jaw_channels(names),
    };
    Ok((0..names.len()).filter(|i| !jaw.contains(i)).collect())
}

/// The frames to fine-tune: as asked (each must be in the solve), or all of the solve's.
fn chosen_frames(
    range: Option<&FrameRange>,
    below: &WeightAnimation,
    req: &FinetuneRequest,
) -> Result<Vec<f64>> {
    let Some(r) = range else {
        return Ok(below.frames.clone());
    };
    if let Some(f) = r.missing_from(&below.frames).first() {
        bail!(
            "{}: no sample at frame {f} of --frames {:?}",
            req.solve.display(),
            r.text
        );
    }
    Ok(r.time_codes())
}

/// Fine-tunes a solve layer on a shot and writes the result (`fdls finetune`).
pub fn run(req: &FinetuneRequest) -> Result<FinetuneOutcome> {
    if !(req.smoothness.is_finite() && req.smoothness >= 0.0) {
        bail!("--smoothness must be a number >= 0");
    }
    if same_file(&req.out, &req.solve) {
        bail!(
            "{}: --out is the --solve layer; fine-tuning writes a new layer over it",
            req.out.display()
        );
    }
    let mut inputs = req.inputs.files();
    inputs.extend(req.opts.input_files());
    provenance::check_outputs(&[&req.out], &inputs)?;
    provenance::check_overwritable(&req.out)?;
    let read = crate::usdio::layer_stack(&req.solve)?;
    let mut opts = req.opts.clone();
    let range = opts.frames.take();
    let prep = read_shot(&req.inputs, &opts, Stage::Finetune)?;
    prep.check_made_from_this_shot(&req.solve)?;
    let prep = prep.aligned(&req.inputs, &opts)?;
    let names = prep.puppet.channel_names();
    let below = animation::read_weight_layer_with(&req.solve, Some(&names))?;
    let sf = req.solve.display();
    // Channels of the layer in puppet order (the layer may order them otherwise).
    let to_layer: Vec<usize> = names
        .iter()
        .map(|c| {
            below
                .channel_index(c)
                .with_context(|| format!("{sf}: the solve has no channel {c:?} of the puppet"))
        })
        .collect::<Result<_>>()?;
    let channels = chosen_channels(req, &names)?;
    let markers = match &req.markers {
        Some(p) => p.select(&prep.markers.names, "marker")?,
        None => (0..prep.markers.names.len()).collect(),
    };
    let frames = chosen_frames(range.as_ref(), &below, req)?;
    let spec = FinetuneSpec {
        channels: channels.clone(),
        markers: markers.clone(),
        smoothness: req.smoothness,
        max_iters: 100,
    };
    let fitted = fit(&prep, &below, &to_layer, &frames, &spec, req)?;
    let animation = fitted.0;
    let (before, after, seconds, iterations) = fitted.1;
    let chosen = |idx: &[usize], all: &[String]| -> Vec<String> {
        idx.iter().map(|&i| all[i].clone()).collect()
    };
    let provenance = prep
        .provenance
        .clone()
        .input(Role::Solve, &req.solve, &provenance::file_hash(&req.solve)?)
        .with(|s| {
            s.channels = Some(chosen(&channels, &names));
            s.markers = Some(chosen(&markers, &prep.markers.names));
            s.smoothness = Some(req.smoothness);
            s.glitch_mm = Some(req.opts.glitch_mm());
            s.frames = range.as_ref().map(|r| r.text.clone());
        });
    layers::write_weight_layer(&req.out, &animation, prep.meta, &provenance)?;
    let pairs: Vec<(f64, f64)> = before
        .iter()
        .zip(&after)
        .filter_map(|(b, a)| Some(((*b)?, (*a)?)))
        .collect();
    Ok(FinetuneOutcome {
        layer: req.out.clone(),
        read,
        channels: chosen(&channels, &names),
        markers: chosen(&markers, &prep.markers.names),
        frames: frames.len(),
        seconds,
        iterations,
        rmse_before_mm: mean(pairs.iter().map(|p| p.0)),
        rmse_after_mm: mean(pairs.iter().map(|p| p.1)),
        raised_frames: pairs.iter().filter(|(b, a)| a > b).count(),
    })
}

/// `track` with its tracking glitches left out, judged as the matching
/// solve judges them: against the solve being fine-tuned, and frames
/// solved again without a suspect by a matching solve. Named in warnings.
fn without_glitches(
    prep: &PreparedShot,
    mut track: AlignedTrack,
    start: &[Vec<f64>],
    threshold_mm: f64,
) -> AlignedTrack {
    let solver = MatchingSolver::new(&prep.marker_puppet);
    let mut w = start.to_vec();
    let units = (prep.mm_per_unit(), threshold_mm);
    let found = glitches::reject_by_matching(&solver, (&mut track, &mut w), units).glitches;
    glitches::warn(&found, (&prep.markers.names, &track.frames), threshold_mm);
    track
}

type FitStats = (Vec<Option<f64>>, Vec<Option<f64>>, f64, u64);

/// Runs the fit on `frames` and returns the complete animation (every frame
/// of `below`, the chosen channels changed on the chosen frames).
fn fit(
    prep: &PreparedShot,
    below: &WeightAnimation,
    to_layer: &[usize],
    frames: &[f64],
    spec: &FinetuneSpec,
    req: &FinetuneRequest,
) -> Result<(WeightAnimation, FitStats)> {
    let track = prep.track.select(frames);
    if let Some(f) = frames.iter().find(|&&f| track.frame_index(f).is_none()) {
        bail!(
            "{}: the shot has no frame {f}, which the solve has",
            req.inputs.shot.display()
        );
    }
    let start: Vec<Vec<f64>> = frames
        .iter()
        .map(|&f| {
            let row = &below.weights[below.frame_index(f).expect("checked")];
            to_layer.iter().map(|&j| row[j]).collect()
        })
        .collect();
    // A stabilised capture: the head refitted to the starting poses, as the
    // solve refitted it to its own.
    let track = match &req.opts.stabilise {
        Some(stab) => {
            let s = prep.head_stabiliser(stab)?;
            let fps = prep.meta.time_codes_per_second;
            stabilise::apply(&track, &s.refit(&prep.marker_puppet, &track, &start, fps))
        }
        None => track,
    };
    let track = without_glitches(prep, track, &start, req.opts.glitch_mm());
    let t = Instant::now();
    let out = finetune(
        &prep.marker_puppet,
        &track.x,
        &start,
        spec,
        prep.mm_per_unit(),
    )?;
    let seconds = t.elapsed().as_secs_f64();
    let mut animation = below.clone();
    for (f, w) in frames.iter().zip(&out.weights) {
        let row = &mut animation.weights[below.frame_index(*f).expect("checked")];
        for &c in &spec.channels {
            row[to_layer[c]] = w[c];
        }
    }
    Ok((
        animation,
        (
            out.rmse_before_mm,
            out.rmse_after_mm,
            seconds,
            out.iterations,
        ),
    ))
}
