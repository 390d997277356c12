//! The commands' work, one module each, for the binary and for any other
//! tool that drives fdls as a library: `run(&Request) -> Result<Outcome>`.
//! A request holds typed, validated arguments; an outcome says what was done
//! and what was measured. Every outcome implements `Display` (the summary
//! the command prints) and `Serialize` (the `--json` summary scripts and
//! farm tools read instead of parsing text).
//!
//! The modules follow the paper's stages:
//! - development: [`train`] (and [`noise`], the augmentation's jitter model);
//! - operation: [`solve`] (raw solve, alignment, matching), [`finetune`];
//! - output: [`stage`], [`merge`], [`retarget`], [`anchor`];
//! - checking: [`qc`], [`compare`], [`inspect`], [`coverage`];
//! - the farm: [`bundle`]; the sample: [`demo`].

pub mod anchor;
pub mod bundle;
pub mod compare;
pub mod coverage;
pub mod demo;
pub mod finetune;
pub mod inspect;
pub mod merge;
pub mod noise;
pub mod qc;
pub mod retarget;
pub mod shot_flags;
pub mod solve;
pub mod stage;
pub mod track;
pub mod train;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use crate::net::Manifest;
use crate::provenance::Role;
use crate::solve::shot::{recorded_alignment, ShotInputs, ShotOptions};

/// What every command hands back: a summary for people (`Display`, printed
/// on stderr) and the same as JSON (`--json`, on stdout). `data` is what the
/// command prints on stdout without `--json` (file lists, suggested frames).
pub trait Outcome: std::fmt::Display + serde::Serialize {
    /// Lines for stdout, where a script reads them; none by default.
    fn data(&self) -> Option<String> {
        None
    }

    /// Whether the `Display` summary is printed on stderr (false where
    /// `data` already says it all).
    fn log_summary(&self) -> bool {
        true
    }
}

impl Outcome for finetune::FinetuneOutcome {}

/// A shot's inputs: the puppet and neutral markers as given, or else those
/// the model (if any) was trained on; with the model's manifest.
pub fn shot_inputs(
    model: Option<&Path>,
    puppet: Option<PathBuf>,
    markers: Option<PathBuf>,
    shot: PathBuf,
) -> Result<(ShotInputs, Option<Manifest>)> {
    let manifest = model.map(Manifest::read).transpose()?;
    let from = |role: Role| manifest.as_ref().and_then(|m| m.input_path(&role));
    let inputs = ShotInputs {
        puppet: puppet
            .or_else(|| from(Role::Puppet))
            .context("--puppet (or --model) is required")?,
        markers: markers
            .or_else(|| from(Role::Markers))
            .context("--markers (or --model) is required")?,
        shot,
    };
    Ok((inputs, manifest))
}

/// Checks the alignment options a user gave.
pub fn check_alignment(opts: &ShotOptions) -> Result<()> {
    use crate::solve::settings::Setting;
    if let Some(w) = opts.anchor_width_mm {
        Setting::AnchorWidthMm.check("--anchor-width-mm", w)?;
    }
    if let Some(h) = opts.anchor_hold_ms {
        Setting::AnchorHoldMs.check("--anchor-hold-ms", h)?;
    }
    Ok(())
}

/// The alignment for a later stage on `solve_layer` (fine-tuning, reports):
/// what `opts` gives, and for what it leaves out (the alignment: anchors,
/// calibration take or neutral frame; stabilisation; the track's up axis;
/// the tracking-glitch threshold), what the layer recorded, so the later
/// stage sees the markers the solve saw.
pub fn alignment_like(opts: ShotOptions, solve_layer: &Path) -> Result<ShotOptions> {
    check_alignment(&opts)?;
    let Some(rec) = recorded_alignment(solve_layer)? else {
        return Ok(opts);
    };
    let given =
        opts.anchors.is_some() || opts.neutral_frame.is_some() || opts.calibration.is_some();
    let merged = ShotOptions {
        frames: opts.frames,
        ignore_unknown_markers: opts.ignore_unknown_markers,
        stabilise: opts.stabilise.or(rec.stabilise.clone()),
        exclude_markers: opts.exclude_markers.or(rec.exclude_markers.clone()),
        shot_up_axis: opts.shot_up_axis.or(rec.shot_up_axis),
        glitch_mm: opts.glitch_mm.or(rec.glitch_mm),
        ..if given {
            ShotOptions {
                anchors: opts.anchors,
                neutral_frame: opts.neutral_frame,
                calibration: opts.calibration,
                anchor_width_mm: opts.anchor_width_mm,
                anchor_hold_ms: opts.anchor_hold_ms,
                ..Default::default()
            }
        } else {
            rec
        }
    };
    log::info!(
        "aligning as {} was solved: {}",
        solve_layer.display(),
        merged.describe_alignment()
    );
    Ok(merged)
}

/// Whether two paths name the same existing file (links resolved).
pub fn same_file(a: &Path, b: &Path) -> bool {
    match (std::fs::canonicalize(a), std::fs::canonicalize(b)) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    }
}

/// The mean of some numbers (0 for none).
fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    if n == 0 {
        0.0
    } else {
        s / n as f64
    }
}
