//! `fdls finetune`: L-BFGS fine-tuning of a solve on artist-chosen channels,
//! markers and frames (paper §4.5).

use std::path::PathBuf;

use anyhow::{bail, Result};
use clap::Args;

use fdls::capture::frames::FrameRange;
use fdls::solve::finetune::{finetune_shot, FinetuneRequest};
use fdls::solve::shot::{ShotInputs, SolveOptions};

use crate::shot_args::{AlignArgs, RigArgs};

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
    /// Channels to fine-tune: names and globs, e.g. `mouth*,jawOpen`.
    /// Default: all but the jaw's.
    #[arg(long)]
    channels: Option<String>,
    /// Markers to match on: names and globs, e.g. `lip*`. Default: all.
    #[arg(long)]
    marker_set: Option<String>,
    /// Frames to fine-tune (OpenJD range syntax). Default: every solved frame.
    #[arg(long)]
    frames: Option<FrameRange>,
    #[command(flatten)]
    align: AlignArgs,
    /// λ of the temporal smoothness term (mm² per squared weight step); 0 = off.
    #[arg(long, default_value_t = 0.0)]
    smoothness: f64,
    /// The fine-tuned layer: complete arrays on every frame of --solve.
    #[arg(long)]
    out: PathBuf,
}

pub fn run(a: FinetuneArgs) -> Result<()> {
    if !(a.smoothness.is_finite() && a.smoothness >= 0.0) {
        bail!("--smoothness must be a number >= 0");
    }
    fdls::atomic::check_overwritable(&a.out)?;
    let same = |x: &PathBuf, y: &PathBuf| {
        std::fs::canonicalize(x)
            .ok()
            .is_some_and(|x| Some(x) == std::fs::canonicalize(y).ok())
    };
    if same(&a.out, &a.solve) {
        bail!(
            "{}: --out is the --solve layer; fine-tuning writes a new layer over it",
            a.out.display()
        );
    }
    let (model, puppet, markers) = a.rig.load()?;
    let jaw_channels = model.map(|m| m.manifest.jaw_channels);
    let stack = fdls::usdio::layer_stack(&a.solve)?;
    let req = FinetuneRequest {
        inputs: ShotInputs {
            puppet,
            markers,
            shot: a.shot,
        },
        opts: SolveOptions {
            frames: a.frames,
            ..a.align.options_like(&a.solve)?
        },
        solve: a.solve,
        channels: a.channels,
        markers: a.marker_set,
        smoothness: a.smoothness,
        jaw_channels,
    };
    let r = finetune_shot(&req)?;
    fdls::layers::write_weight_layer(&a.out, &r.animation, r.meta, &r.provenance)?;
    let o = &r.outcome;
    let pairs: Vec<(f64, f64)> = o
        .rmse_before_mm
        .iter()
        .zip(&o.rmse_after_mm)
        .filter_map(|(b, a)| Some(((*b)?, (*a)?)))
        .collect();
    let mean = |v: &mut dyn Iterator<Item = f64>| {
        let v: Vec<f64> = v.collect();
        v.iter().sum::<f64>() / v.len().max(1) as f64
    };
    let raised = pairs.iter().filter(|(b, a)| a > b).count();
    eprintln!(
        "fdls: read {}",
        stack
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(" over ")
    );
    eprintln!(
        "fdls: fine-tuned {} channel(s) on {} marker(s) over {} frame(s) in {:.3} s ({:.0} frames/s, {} L-BFGS iterations)",
        r.channels.len(),
        r.markers.len(),
        r.frames.len(),
        r.seconds.as_secs_f64(),
        r.frames.len() as f64 / r.seconds.as_secs_f64().max(1e-9),
        o.iterations
    );
    eprintln!(
        "fdls: chosen-marker RMSE {:.3} -> {:.3} mm (mean over frames); raised on {raised} frame(s) -> {}",
        mean(&mut pairs.iter().map(|p| p.0)),
        mean(&mut pairs.iter().map(|p| p.1)),
        a.out.display()
    );
    Ok(())
}
