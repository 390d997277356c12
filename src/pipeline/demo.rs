//! `fdls sample` and `fdls demo`: the procedural sample, and the whole
//! pipeline on it (matching solve, training, learned solve, a shot stage)
//! with each solve's accuracy against the sample's truth.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use serde::Serialize;

use super::solve::{solve_learned, solve_shot, Refinement, ShotSolve, SolveMethod, SolveRequest};
use super::train::{train_model, TrainRequest};
use crate::layers;
use crate::report;
use crate::rig::animation::{read_weight_layer, WeightAnimation};
use crate::sample::{self, SampleFiles};
use crate::solve::shot::{ShotInputs, ShotOptions, Stabilise};

/// `fdls sample`: the files written.
#[derive(Debug, Clone, Serialize)]
pub struct SampleOutcome {
    /// Name and path of each file.
    pub files: Vec<(String, PathBuf)>,
}

impl std::fmt::Display for SampleOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let lines: Vec<String> = self
            .files
            .iter()
            .map(|(n, p)| format!("{n:<8} {}", p.display()))
            .collect();
        f.write_str(&lines.join("\n"))
    }
}

impl super::Outcome for SampleOutcome {
    fn data(&self) -> Option<String> {
        Some(self.to_string())
    }
    fn log_summary(&self) -> bool {
        false
    }
}

/// Writes the sample into `dir`.
pub fn write_sample(dir: &Path) -> Result<SampleOutcome> {
    let f = sample::write_sample(dir)?;
    Ok(SampleOutcome {
        files: vec![
            ("puppet".into(), f.puppet),
            ("rom".into(), f.rom),
            ("markers".into(), f.markers),
            ("shot".into(), f.shot),
            ("truth".into(), f.truth),
            ("sequence".into(), f.sequence),
        ],
    })
}

/// One solve's accuracy in the demo.
#[derive(Debug, Clone, Serialize)]
pub struct DemoSolve {
    /// What it is.
    pub name: String,
    /// Weight MAE against the truth.
    pub mae: f64,
    /// Frames compared.
    pub frames: usize,
    /// Channels compared.
    pub channels: usize,
    /// Marker RMSE after alignment, mm.
    pub marker_rmse_mm: f64,
    /// Jitter of the solve.
    pub jitter: f64,
    /// Jitter of the truth.
    pub truth_jitter: f64,
    /// The layer written.
    pub layer: PathBuf,
}

/// What the demo did.
#[derive(Debug, Clone, Serialize)]
pub struct DemoOutcome {
    /// The demo folder.
    pub dir: PathBuf,
    /// The solves, matching then learned.
    pub solves: Vec<DemoSolve>,
    /// Region networks trained.
    pub regions: usize,
    /// Seconds training took.
    pub train_seconds: f64,
    /// The model directory.
    pub model: PathBuf,
    /// The shot stage written.
    pub stage: PathBuf,
    /// Seconds for the whole demo.
    pub seconds: f64,
}

impl std::fmt::Display for DemoOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "sample written to {}", self.dir.display())?;
        for (i, s) in self.solves.iter().enumerate() {
            if i == 1 {
                writeln!(
                    f,
                    "trained {} region networks in {:.1} s -> {}",
                    self.regions,
                    self.train_seconds,
                    self.model.display()
                )?;
            }
            writeln!(f, "{}:", s.name)?;
            writeln!(
                f,
                "  weight MAE        {:.4} against the truth ({} frames x {} channels)",
                s.mae, s.frames, s.channels
            )?;
            writeln!(f, "  marker RMSE       {:.3} mm", s.marker_rmse_mm)?;
            writeln!(
                f,
                "  jitter            {:.4} (truth {:.4})",
                s.jitter, s.truth_jitter
            )?;
            writeln!(f, "  layer             {}", s.layer.display())?;
        }
        writeln!(
            f,
            "shot stage          {}  (open it in usdview or any USD DCC)",
            self.stage.display()
        )?;
        writeln!(f, "done in {:.1} s", self.seconds)?;
        let d = self.dir.display();
        writeln!(f, "next:")?;
        writeln!(f, "  fdls report --model {d}/model --shot {d}/shot/markers.usda --neutral-frame 1001 --solve {d}/shot/solve_learned.usda --truth {d}/shot/truth_weights.usda --out {d}/qc")?;
        write!(f, "  fdls farm bundle --sequence {d}/sequence.toml --out {d}/job   (then: openjd run {d}/job/template.yaml -p file://{d}/job/parameters.json)")
    }
}

impl super::Outcome for DemoOutcome {
    fn data(&self) -> Option<String> {
        Some(self.to_string())
    }
    fn log_summary(&self) -> bool {
        false
    }
}

fn accuracy(
    name: &str,
    solved: &ShotSolve,
    truth: &WeightAnimation,
    out: &Path,
) -> Result<DemoSolve> {
    let e = report::weight_error(&solved.animation, truth)?;
    Ok(DemoSolve {
        name: name.into(),
        mae: e.mae,
        frames: e.frames,
        channels: e.channels,
        marker_rmse_mm: report::marker_rmse(&solved.frames) * solved.prep.mm_per_unit(),
        jitter: report::jitter(&solved.animation),
        truth_jitter: report::jitter(truth),
        layer: out.to_path_buf(),
    })
}

fn write_solve(solved: &ShotSolve, out: &Path) -> Result<()> {
    layers::write_weight_layer(out, &solved.animation, solved.prep.meta, &solved.provenance)
}

/// Runs the demo in `dir` (a new folder, or an earlier demo's).
pub fn run(dir: &Path) -> Result<DemoOutcome> {
    if dir.exists()
        && std::fs::read_dir(dir)
            .with_context(|| format!("{}: cannot list", dir.display()))?
            .next()
            .is_some()
        && !dir.join("puppet.usda").exists()
    {
        bail!(
            "{}: exists and is not an fdls demo folder; choose another --out",
            dir.display()
        );
    }
    let t = Instant::now();
    let files = sample::write_sample(dir)?;
    let truth = read_weight_layer(&files.truth)?;
    let mut req = SolveRequest {
        inputs: ShotInputs {
            puppet: files.puppet.clone(),
            markers: files.markers.clone(),
            shot: files.shot.clone(),
        },
        // The matching solve at its best: the head refitted to its poses,
        // as the learned solve's re-stabilisation does by default.
        opts: ShotOptions {
            neutral_frame: Some(sample::FIRST_FRAME),
            stabilise: Some(Stabilise::default()),
            ..Default::default()
        },
        method: SolveMethod::qp(),
        out: dir.join("shot").join("solve_qp.usda"),
        stage: None,
        export_problem: None,
    };
    let qp = solve_shot(&req)?;
    write_solve(&qp, &req.out)?;
    let mut solves = vec![accuracy(
        "matching solve (qp --stabilise, aligned on the first frame)",
        &qp,
        &truth,
        &req.out,
    )?];
    // The learned solve as `fdls solve --model` runs it, with no flags.
    req.opts.stabilise = None;
    let model_dir = dir.join("model");
    let trained = train_model(&demo_training(&files, &model_dir))?;
    let (model, train_seconds) = (trained.model, trained.seconds);
    // The networks' output alone, then the default: refined on the markers and over time.
    let raw = Refinement {
        enabled: false,
        ..Default::default()
    };
    let mut learned = None;
    for (refinement, file, name) in [
        (
            raw,
            "solve_learned_raw.usda",
            "learned solve, the networks' output alone (--raw)",
        ),
        (
            Refinement::default(),
            "solve_learned.usda",
            "learned solve (networks refined on the markers and over time; the default)",
        ),
    ] {
        req.method = SolveMethod::Learned {
            model: model_dir.clone(),
            jaw: None,
            jaw_only: false,
            refinement,
            device: Default::default(),
        };
        req.out = dir.join("shot").join(file);
        let solved = solve_learned(&req, &model)?;
        write_solve(&solved, &req.out)?;
        solves.push(accuracy(name, &solved, &truth, &req.out)?);
        learned = Some(solved);
    }
    let learned = learned.expect("the default solve ran");
    let stage = dir.join("shot").join("shot.usda");
    layers::write_shot_stage(
        &stage,
        &[&req.out],
        &files.puppet,
        (&learned.prep.puppet.paths.skel_root, None),
        &learned.animation.frames,
        learned.prep.meta,
        &learned.provenance,
    )?;
    Ok(DemoOutcome {
        dir: dir.to_path_buf(),
        solves,
        regions: model.regions.len(),
        train_seconds,
        model: model_dir,
        stage,
        seconds: t.elapsed().as_secs_f64(),
    })
}

fn demo_training(files: &SampleFiles, out: &Path) -> TrainRequest {
    TrainRequest {
        puppet: files.puppet.clone(),
        markers: files.markers.clone(),
        roms: vec![files.rom.clone()],
        seed: 1,
        out: out.to_path_buf(),
        ..Default::default()
    }
}
