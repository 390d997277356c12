//! `fdls solve`: a shot's marker track into animated weights, written as a
//! USD over layer (and optionally a shot stage). The learned solve runs the
//! region networks (paper §4.4); the matching solve is per-frame bounded
//! least squares (Eq. 2). Both align the shot first (§4.4.2).

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Result;
use serde::Serialize;

use crate::base::progress;
use crate::layers;
use crate::net::Model;
use crate::provenance::{self, Method, Provenance, Role, Stage};
use crate::report;
use crate::rig::animation::WeightAnimation;
use crate::solve::learned::{jaw_override, predict_shot};
use crate::solve::matching::MatchingSolver;
use crate::solve::shot::{prepare, PreparedShot, ShotInputs, ShotOptions};
use crate::solve::FrameSolve;

/// How the weights are solved.
#[derive(Debug, Clone)]
pub enum SolveMethod {
    /// The matching solve on the puppet.
    Qp,
    /// The learned solve with a model from `fdls train`.
    Learned {
        /// The model directory.
        model: PathBuf,
        /// A layer whose jaw channels replace the predicted jaw (the jaw pass edit).
        jaw: Option<PathBuf>,
        /// Write only the jaw network's channels (the jaw pass).
        jaw_only: bool,
    },
}

impl SolveMethod {
    /// The method the flags ask for: `qp` (Some(true)), learned (Some(false),
    /// or by default when a model is given); jaw flags need the learned solve.
    pub fn choose(
        qp: Option<bool>,
        model: Option<PathBuf>,
        jaw: Option<PathBuf>,
        jaw_only: bool,
    ) -> anyhow::Result<SolveMethod> {
        match (qp.unwrap_or(model.is_none()), model) {
            (false, Some(model)) => Ok(SolveMethod::Learned {
                model,
                jaw,
                jaw_only,
            }),
            (false, None) => {
                anyhow::bail!("--method learned needs --model MODEL_DIR (from `fdls train`)")
            }
            (true, _) if jaw.is_some() || jaw_only => {
                anyhow::bail!("--jaw and --jaw-only need the learned solve (--model)")
            }
            (true, _) => Ok(SolveMethod::Qp),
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
    // Refuse early, before solving, if the outputs would replace an artist's file.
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
        layers::write_shot_stage(
            s,
            &[&req.out],
            &req.inputs.puppet,
            &solved.prep.puppet.paths.skel_root,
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
    })
}

/// Solves a shot in memory (no output written): what `run`, the demo and
/// the benchmarks share.
pub fn solve_shot(req: &SolveRequest) -> Result<ShotSolve> {
    match &req.method {
        SolveMethod::Qp => solve_matching(req),
        SolveMethod::Learned { model, .. } => {
            let loaded = Model::load(model)?;
            solve_learned(req, &loaded)
        }
    }
}

/// The matching solve (Eq. 2) of a shot.
fn solve_matching(req: &SolveRequest) -> Result<ShotSolve> {
    let prep = prepare(&req.inputs, &req.opts, Stage::Solve)?;
    let solver = MatchingSolver::new(&prep.marker_puppet);
    let bar =
        progress::bars().then(|| progress::bar(prep.track.frames.len() as u64, "matching solve"));
    let t = Instant::now();
    let frames = solver.solve_track(&prep.track, bar.as_ref());
    let solve_time = t.elapsed();
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    if let Some(path) = &req.export_problem {
        export_problem(path, &prep, &solver, &frames)?;
    }
    let provenance = prep
        .provenance
        .clone()
        .with(|s| s.method = Some(Method::Qp));
    finish(prep, frames, solve_time, provenance)
}

/// The learned solve (§4.4) of a shot with a loaded model.
pub fn solve_learned(req: &SolveRequest, model: &Model) -> Result<ShotSolve> {
    let SolveMethod::Learned {
        model: dir,
        jaw,
        jaw_only,
    } = &req.method
    else {
        anyhow::bail!("the learned solve needs a model");
    };
    let prep = prepare(&req.inputs, &req.opts, Stage::Solve)?;
    model.check_rig(&prep.marker_puppet, &prep.markers.names, dir)?;
    let jaw_rows = match jaw {
        Some(path) => Some(jaw_override(
            path,
            model,
            &prep.track.frames,
            &prep.puppet.channel_names(),
        )?),
        None => None,
    };
    let t = Instant::now();
    let frames = predict_shot(&prep, model, jaw_rows.as_deref(), *jaw_only)?;
    let solve_time = t.elapsed();
    let method = if *jaw_only {
        Method::LearnedJawOnly
    } else {
        Method::Learned
    };
    let manifest = dir.join("manifest.json");
    let weights = dir.join("model.safetensors");
    let mut provenance = prep
        .provenance
        .clone()
        .with(|s| s.method = Some(method))
        .input(Role::Model, &manifest, &provenance::file_hash(&manifest)?)
        .input(
            Role::ModelWeights,
            &weights,
            &provenance::file_hash(&weights)?,
        );
    if let Some(j) = jaw {
        provenance = provenance.input(Role::Jaw, j, &provenance::file_hash(j)?);
    }
    finish(prep, frames, solve_time, provenance)
}

fn finish(
    prep: PreparedShot,
    frames: Vec<FrameSolve>,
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
    })
}

fn export_problem(
    path: &std::path::Path,
    prep: &PreparedShot,
    solver: &MatchingSolver,
    frames: &[FrameSolve],
) -> Result<()> {
    let basis = solver.basis();
    let rows: Vec<Vec<f64>> = (0..basis.nrows())
        .map(|r| basis.row(r).iter().copied().collect())
        .collect();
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
    });
    crate::atomic::write_file(path, serde_json::to_string(&doc)?.as_bytes())
}
