//! The steps of a sequence job and the fdls command lines they run. Both job
//! formats are written from this one plan, so an OpenJD bundle and an OpenCue
//! outline of a sequence run the same commands.

use std::path::{Path, PathBuf};

use anyhow::{bail, Result};

use super::sequence::{Sequence, ShotEntry, SolveMethod};

/// One argument of a step's command: literal text, or a placeholder the job
/// format fills in (a job parameter or the task's frame chunk).
#[derive(Debug, Clone, PartialEq)]
pub enum Arg {
    /// Literal text.
    Text(String),
    /// The frames of this task (OpenJD `{{Task.Param.Frame}}`, OpenCue
    /// `#FRAME_START#-#FRAME_END#`), optionally inside surrounding text.
    Chunk {
        /// Text before the chunk's frames.
        before: String,
        /// Text after them.
        after: String,
    },
    /// A shot's whole frame range (a job parameter in OpenJD).
    ShotFrames(String),
}

fn t(s: impl Into<String>) -> Arg {
    Arg::Text(s.into())
}

fn p(path: &Path) -> Arg {
    Arg::Text(path.display().to_string())
}

#[derive(Debug, Clone, PartialEq)]
/// What a step does.
pub enum StepKind {
    /// Train the model (skipped when current).
    Train,
    /// Chunked over the shot's frames.
    Solve,
    /// Merge a shot's chunks.
    Merge,
    /// Write a shot's QC report.
    Report,
}

#[derive(Debug, Clone)]
/// One step of a job.
pub struct Step {
    /// What it does.
    pub kind: StepKind,
    /// The shot, for per-shot steps.
    pub shot: Option<String>,
    /// fdls arguments (after the executable and `--progress ...`).
    pub args: Vec<Arg>,
    /// Steps it waits for (indices).
    pub depends_on: Vec<usize>,
}

impl Step {
    /// The step's name in a job: `Train`, `Solve-<shot>`, `Merge-<shot>`, `Report-<shot>`.
    pub fn name(&self) -> String {
        let k = match self.kind {
            StepKind::Train => return "Train".into(),
            StepKind::Solve => "Solve",
            StepKind::Merge => "Merge",
            StepKind::Report => "Report",
        };
        format!("{k}-{}", self.shot.as_deref().unwrap_or(""))
    }
}

#[derive(Debug, Clone)]
/// One shot of a job.
pub struct ShotPlan {
    /// Its name.
    pub name: String,
    /// OpenJD range expression of the shot's frames.
    pub frames: String,
    /// Where its chunk layers go.
    pub chunk_dir: PathBuf,
    /// Its merged layer.
    pub layer: PathBuf,
}

#[derive(Debug, Clone)]
/// A job: steps and shots.
pub struct JobPlan {
    /// The sequence's name.
    pub name: String,
    /// Its steps, in order.
    pub steps: Vec<Step>,
    /// Its shots.
    pub shots: Vec<ShotPlan>,
    /// Frames per solve task.
    pub chunk_size: u32,
}

/// Puppet, neutral markers, track and alignment of a shot's solve and report.
fn shot_inputs(seq: &Sequence, shot: &ShotEntry) -> Vec<Arg> {
    let mut v = vec![
        t("--puppet"),
        p(&seq.puppet),
        t("--markers"),
        p(&seq.markers),
        t("--shot"),
        p(&shot.markers),
    ];
    match (&shot.anchors, shot.neutral_frame) {
        (Some(a), _) => v.extend([t("--anchors"), p(a)]),
        (None, Some(f)) => v.extend([t("--neutral-frame"), t(f.to_string())]),
        (None, None) => {}
    }
    if let Some(c) = &shot.calibration {
        v.extend([t("--calibration"), p(c)]);
    }
    if let Some(r) = &shot.calibration_frames {
        v.extend([t("--calibration-frames"), t(r.text.clone())]);
    }
    if shot.stabilise {
        v.push(t("--stabilise"));
    }
    if let Some(m) = &shot.rigid_markers {
        v.extend([t("--rigid-markers"), t(m.clone())]);
    }
    if let Some(m) = &shot.exclude_markers {
        v.extend([t("--exclude-markers"), t(m.clone())]);
    }
    if let Some(a) = &shot.shot_up_axis {
        v.extend([t("--shot-up-axis"), t(a.clone())]);
    }
    // Only what the manifest sets: a default command line stays as it was.
    let settings = seq.solve_for(shot);
    if let Some(h) = settings.anchor_hold_ms {
        v.extend([t("--anchor-hold-ms"), t(h.to_string())]);
    }
    if let Some(w) = settings.anchor_width_mm {
        v.extend([t("--anchor-width-mm"), t(w.to_string())]);
    }
    v
}

/// The Train step's arguments, for a learned sequence.
fn train_args(seq: &Sequence, model: &Path) -> Vec<Arg> {
    let mut args = vec![
        t("train"),
        t("--puppet"),
        p(&seq.puppet),
        t("--markers"),
        p(&seq.markers),
    ];
    for r in &seq.roms {
        args.extend([t("--rom"), p(r)]);
    }
    if let Some(c) = &seq.config {
        args.extend([t("--config"), p(c)]);
    }
    args.extend([
        t("--seed"),
        t(seq.seed.to_string()),
        t("--skip-if-current"),
        t("--out"),
        p(model),
    ]);
    args
}

/// A shot's Solve step's arguments: one chunk of frames into one chunk layer.
fn solve_args(seq: &Sequence, shot: &ShotEntry, chunk_dir: &Path) -> Vec<Arg> {
    let mut solve = vec![t("solve")];
    match (seq.method, &seq.model) {
        (SolveMethod::Learned, Some(m)) => solve.extend([t("--model"), p(m)]),
        _ => solve.extend([t("--method"), t("qp")]),
    }
    solve.extend(shot_inputs(seq, shot));
    let settings = seq.solve_for(shot);
    let learned = [
        ("--smooth-ms", settings.smooth_ms),
        ("--prior-weight", settings.prior_weight),
        ("--marker-error-mm", settings.marker_error_mm),
        ("--sparsity", settings.sparsity),
    ];
    for (flag, value) in learned {
        if let Some(v) = value {
            solve.extend([t(flag), t(v.to_string())]);
        }
    }
    if let Some(c) = &settings.channel_prior {
        solve.extend([t("--channel-prior"), t(c.to_string())]);
    }
    if let Some(c) = &settings.channel_smooth {
        solve.extend([t("--channel-smooth"), t(c.to_string())]);
    }
    if settings.restabilise == Some(false) {
        solve.push(t("--no-restabilise"));
    }
    if let Some(g) = settings.glitch_mm {
        solve.extend([t("--glitch-mm"), t(g.to_string())]);
    }
    if let Some(priors) = &settings.priors {
        solve.extend([t("--priors"), p(priors)]);
    }
    if let Some(j) = &shot.jaw {
        solve.extend([t("--jaw"), p(j)]);
    }
    solve.extend([
        t("--frames"),
        Arg::Chunk {
            before: String::new(),
            after: String::new(),
        },
        t("--out"),
        Arg::Chunk {
            before: format!("{}/{}.", chunk_dir.display(), shot.name),
            after: ".usda".into(),
        },
    ]);
    solve
}

/// A shot's Report step's arguments.
fn report_args(seq: &Sequence, shot: &ShotEntry, layer: &Path, dir: &Path) -> Vec<Arg> {
    let mut report = vec![t("report")];
    if let (SolveMethod::Learned, Some(m)) = (seq.method, &seq.model) {
        report.extend([t("--model"), p(m)]);
    }
    report.extend(shot_inputs(seq, shot));
    report.extend([t("--solve"), p(layer), t("--out"), p(&dir.join("qc"))]);
    report
}

/// The job for `shots` of the sequence (all of them, or the changed ones of a
/// nightly re-solve). `bundle_id` names this job's chunk folder, so chunks of
/// different jobs never mix.
pub fn plan(seq: &Sequence, shots: &[&ShotEntry], bundle_id: &str) -> Result<JobPlan> {
    if shots.is_empty() {
        bail!("{}: no shot to put in the job", seq.file.display());
    }
    let mut steps = Vec::new();
    let train = match (seq.method, &seq.model) {
        (SolveMethod::Learned, Some(model)) => {
            steps.push(Step {
                kind: StepKind::Train,
                shot: None,
                args: train_args(seq, model),
                depends_on: Vec::new(),
            });
            Some(0)
        }
        _ => None,
    };
    let mut shot_plans = Vec::new();
    for shot in shots {
        let frames = seq.shot_frames(shot)?.text;
        let dir = seq.shot_dir(shot);
        let chunk_dir = dir.join("chunks").join(bundle_id);
        let layer = seq.shot_layer(shot);
        let si = steps.len();
        let step = |kind, args, depends_on| Step {
            kind,
            shot: Some(shot.name.clone()),
            args,
            depends_on,
        };
        steps.push(step(
            StepKind::Solve,
            solve_args(seq, shot, &chunk_dir),
            train.into_iter().collect(),
        ));
        let merge = vec![
            t("merge"),
            t("--frames"),
            Arg::ShotFrames(shot.name.clone()),
            t("--out"),
            p(&layer),
            p(&chunk_dir),
        ];
        steps.push(step(StepKind::Merge, merge, vec![si]));
        steps.push(step(
            StepKind::Report,
            report_args(seq, shot, &layer, &dir),
            vec![si + 1],
        ));
        shot_plans.push(ShotPlan {
            name: shot.name.clone(),
            frames,
            chunk_dir,
            layer,
        });
    }
    Ok(JobPlan {
        name: seq.name.clone(),
        steps,
        shots: shot_plans,
        chunk_size: seq.chunk_size,
    })
}
