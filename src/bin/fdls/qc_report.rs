//! `fdls report`: the QC page of a shot's solves.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use fdls::report::qc::{compute, QcRequest};
use fdls::solve::shot::ShotInputs;

use crate::shot_args::{AlignArgs, RigArgs};

#[derive(Args)]
pub struct ReportArgs {
    #[command(flatten)]
    rig: RigArgs,
    #[arg(long)]
    shot: PathBuf,
    /// Solve layers, repeatable: e.g. the raw solve, then its fine-tune.
    /// Anchors are suggested for the first.
    #[arg(long, required = true)]
    solve: Vec<PathBuf>,
    #[arg(long)]
    truth: Option<PathBuf>,
    #[command(flatten)]
    align: AlignArgs,
    /// Also plot this marker group (names/globs, e.g. `lip*`); repeatable.
    #[arg(long)]
    marker_set: Vec<String>,
    /// How many anchor frames to suggest.
    #[arg(long, default_value_t = 3)]
    suggest: usize,
    /// Folder for index.html and qc.json.
    #[arg(long)]
    out: PathBuf,
}

pub fn run(a: ReportArgs) -> Result<()> {
    let (_, puppet, markers) = a.rig.load()?;
    let req = QcRequest {
        inputs: ShotInputs {
            puppet,
            markers,
            shot: a.shot,
        },
        opts: a.align.options_like(&a.solve[0])?,
        solves: a.solve,
        truth: a.truth,
        suggestions: a.suggest,
        marker_sets: a.marker_set,
    };
    let qc = compute(&req)?;
    fdls::report::html::write_report(&a.out, &qc)?;
    for (label, mae) in &qc.weight_mae {
        eprintln!("fdls: {label}: weight MAE {mae:.4} against the truth");
    }
    println!(
        "suggested anchor frames: {}",
        qc.suggested_anchors
            .iter()
            .map(|f| f.to_string())
            .collect::<Vec<_>>()
            .join(" ")
    );
    eprintln!("fdls: report -> {}", a.out.join("index.html").display());
    Ok(())
}
