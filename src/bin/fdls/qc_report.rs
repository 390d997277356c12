//! `fdls report`: the QC page of a shot's solves.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;

use fdls::report::qc::{compute, QcRequest};
use fdls::solve::shot::{ShotInputs, SolveOptions, DEFAULT_ANCHOR_WIDTH_MM};

#[derive(Args)]
pub struct ReportArgs {
    /// A model directory, for its puppet and neutral markers.
    #[arg(long)]
    model: Option<PathBuf>,
    #[arg(long)]
    puppet: Option<PathBuf>,
    #[arg(long)]
    markers: Option<PathBuf>,
    #[arg(long)]
    shot: PathBuf,
    /// Solve layers, repeatable: e.g. the raw solve, then its fine-tune.
    /// Anchors are suggested for the first.
    #[arg(long, required = true)]
    solve: Vec<PathBuf>,
    #[arg(long)]
    truth: Option<PathBuf>,
    #[arg(long, conflicts_with = "anchors")]
    neutral_frame: Option<f64>,
    #[arg(long)]
    anchors: Option<PathBuf>,
    #[arg(long, default_value_t = DEFAULT_ANCHOR_WIDTH_MM)]
    anchor_width_mm: f64,
    /// Also plot this marker group (names/globs, e.g. `lip*`); repeatable.
    #[arg(long)]
    marker_set: Vec<String>,
    /// How many anchor frames to suggest.
    #[arg(long, default_value_t = 3)]
    suggest: usize,
    #[arg(long)]
    ignore_unknown_markers: bool,
    /// Folder for index.html and qc.json.
    #[arg(long)]
    out: PathBuf,
}

pub fn run(a: ReportArgs) -> Result<()> {
    let model = a.model.as_deref().map(fdls::net::Model::load).transpose()?;
    let from_model = |role: &str| -> Option<PathBuf> {
        model
            .as_ref()?
            .manifest
            .inputs
            .iter()
            .find(|(r, _, _)| r == role)
            .map(|(_, p, _)| PathBuf::from(p))
    };
    let req = QcRequest {
        inputs: ShotInputs {
            puppet: a
                .puppet
                .or_else(|| from_model("puppet"))
                .context("--puppet (or --model) is required")?,
            markers: a
                .markers
                .or_else(|| from_model("markers"))
                .context("--markers (or --model) is required")?,
            shot: a.shot,
        },
        opts: SolveOptions {
            neutral_frame: a.neutral_frame,
            anchors: a.anchors,
            anchor_width_mm: a.anchor_width_mm,
            ignore_unknown_markers: a.ignore_unknown_markers,
            ..Default::default()
        },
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
