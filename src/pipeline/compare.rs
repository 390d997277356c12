//! `fdls compare`: accuracy of a solve layer against a truth layer: weight
//! error, jitter, blink peaks, and (where the solve's provenance names its
//! shot) the marker fit of the solve and of the truth.

use std::path::PathBuf;

use anyhow::{Context, Result};
use serde::Serialize;

use crate::capture::AlignedTrack;
use crate::provenance::{read_recorded, Role, Stage};
use crate::report::{self, ChannelError};
use crate::rig::animation::{read_weight_layer, WeightAnimation};
use crate::rig::Puppet;
use crate::solve::matching::residual_rmse;
use crate::solve::shot::{read_shot, recorded_alignment, PreparedShot, ShotInputs};
use crate::solve::stabilise::Restabiliser;

/// A solve and its truth (also the flags of `fdls compare`).
#[derive(Debug, Clone, clap::Args)]
pub struct CompareRequest {
    /// The solve layer.
    #[arg(long)]
    pub solve: PathBuf,
    /// The truth layer.
    #[arg(long)]
    pub truth: PathBuf,
}

/// The accuracy figures.
#[derive(Debug, Clone, Serialize)]
pub struct CompareOutcome {
    /// Mean absolute weight error.
    pub mae: f64,
    /// Largest absolute weight error.
    pub max_abs: f64,
    /// Frames compared.
    pub frames: usize,
    /// Channels compared.
    pub channels: usize,
    /// Mean |second difference| of the solve's weights.
    pub jitter: f64,
    /// The same of the truth.
    pub truth_jitter: f64,
    /// Mean |error| of the blink channels at the truth's blink peaks.
    pub blink_peak_error: Option<f64>,
    /// Mean signed error there (below 0: blinks read short of closing).
    pub blink_peak_bias: Option<f64>,
    /// RMS marker residual of the solve on its shot (as aligned when solved), mm.
    pub marker_rmse_mm: Option<f64>,
    /// The same of the truth weights: what the actor's mismatch leaves.
    pub truth_marker_rmse_mm: Option<f64>,
    /// RMS marker residual of the solve after the track is re-stabilised
    /// rigidly onto the solved pose (as the learned solve does), mm: the fit
    /// up to the stabilisation's rigid error.
    pub marker_rmse_restabilised_mm: Option<f64>,
    /// The same of the truth weights, re-stabilised onto the truth's pose.
    pub truth_marker_rmse_restabilised_mm: Option<f64>,
    /// Every channel compared, worst (highest MAE) first.
    pub channels_by_error: Vec<ChannelError>,
}

/// How many of the worst channels the text names.
const WORST_NAMED: usize = 5;

impl std::fmt::Display for CompareOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "weight MAE {:.4} (max {:.3}) over {} frames x {} channels; jitter {:.4} (truth {:.4})",
            self.mae, self.max_abs, self.frames, self.channels, self.jitter, self.truth_jitter
        )?;
        if let Some(b) = self.blink_peak_error {
            write!(f, "; blink-peak error {b:.3}")?;
            if let Some(bias) = self.blink_peak_bias {
                write!(f, " (mean {bias:+.3})")?;
            }
        }
        if let (Some(s), Some(t)) = (self.marker_rmse_mm, self.truth_marker_rmse_mm) {
            write!(f, "; marker RMSE {s:.3} mm (truth {t:.3} mm)")?;
        }
        if let (Some(s), Some(t)) = (
            self.marker_rmse_restabilised_mm,
            self.truth_marker_rmse_restabilised_mm,
        ) {
            write!(f, ", {s:.3} mm re-stabilised (truth {t:.3} mm)")?;
        }
        // What to look at first: the worst channels, and which way each errs.
        let worst: Vec<String> = self
            .channels_by_error
            .iter()
            .take(WORST_NAMED)
            .map(|c| format!("{} {:.3} ({:+.3})", c.channel, c.mae, c.bias))
            .collect();
        if !worst.is_empty() {
            write!(
                f,
                "\nworst channels, MAE (mean error): {}",
                worst.join(", ")
            )?;
        }
        Ok(())
    }
}

impl super::Outcome for CompareOutcome {
    fn data(&self) -> Option<String> {
        Some(self.to_string())
    }

    fn log_summary(&self) -> bool {
        false
    }
}

/// Marker RMSE (mm) of a solve and its truth, as tracked and re-stabilised.
struct MarkerFit {
    solve: (f64, f64),
    truth: (f64, f64),
}

/// Marker RMSE of `solve` and `truth` on the shot the solve's provenance
/// names, aligned as it recorded: None where it names none.
fn marker_fit(
    solve_path: &std::path::Path,
    solve: &WeightAnimation,
    truth: &WeightAnimation,
) -> Result<Option<MarkerFit>> {
    let Some(rec) = read_recorded(solve_path)? else {
        return Ok(None);
    };
    let path = |role: Role| {
        rec.input(&role)
            .map(|i| i.path.clone())
            .filter(|p| p.exists())
    };
    let (Some(puppet), Some(markers), Some(shot)) =
        (path(Role::Puppet), path(Role::Markers), path(Role::Shot))
    else {
        return Ok(None);
    };
    let inputs = ShotInputs {
        puppet,
        markers,
        shot,
    };
    let opts = recorded_alignment(solve_path)?.unwrap_or_default();
    let mut prep = read_shot(&inputs, &opts, Stage::Read)?;
    prep.shape_align(&inputs, &opts)?;
    let restabiliser = Restabiliser::new(&prep.marker_puppet, prep.mm_per_unit());
    let fit = |a: &WeightAnimation| -> Option<(f64, f64)> {
        let (track, w) = weights_on_track(&prep, a)?;
        let fps = prep.meta.time_codes_per_second;
        let moved = restabiliser.apply(&prep.marker_puppet, &track, &w, fps);
        let mm = prep.mm_per_unit();
        Some((
            track_rmse(&prep.marker_puppet, &track, &w)? * mm,
            track_rmse(&prep.marker_puppet, &moved, &w)? * mm,
        ))
    };
    Ok(fit(solve)
        .zip(fit(truth))
        .map(|(solve, truth)| MarkerFit { solve, truth }))
}

/// The track's frames the animation has, and its weights on them in the puppet's channel order.
fn weights_on_track(
    prep: &PreparedShot,
    a: &WeightAnimation,
) -> Option<(AlignedTrack, Vec<Vec<f64>>)> {
    let names = prep.puppet.channel_names();
    let idx: Vec<usize> = names
        .iter()
        .map(|c| a.channel_index(c))
        .collect::<Option<_>>()?;
    let (frames, w): (Vec<usize>, Vec<Vec<f64>>) = prep
        .track
        .frames
        .iter()
        .enumerate()
        .filter_map(|(f, t)| {
            let i = a.frame_index(*t)?;
            Some((f, idx.iter().map(|&k| a.weights[i][k]).collect()))
        })
        .unzip();
    (!frames.is_empty()).then(|| (prep.track.select_indices(&frames), w))
}

/// RMS residual over every visible marker of every frame, puppet units.
fn track_rmse(marker_puppet: &Puppet, track: &AlignedTrack, w: &[Vec<f64>]) -> Option<f64> {
    let (mut s, mut n) = (0.0, 0usize);
    for (x, w) in track.x.iter().zip(w) {
        let visible = x.iter().filter(|p| p.is_some()).count();
        s += residual_rmse(marker_puppet, w, x).powi(2) * visible as f64;
        n += visible;
    }
    (n > 0).then(|| (s / n as f64).sqrt())
}

/// Compares.
pub fn run(req: &CompareRequest) -> Result<CompareOutcome> {
    // Two layers that name different shots may still be one capture (in
    // other units or another format): compared, but said.
    if let Some(shot) = read_recorded(&req.solve)?.and_then(|r| r.input(&Role::Shot).cloned()) {
        if let Err(e) =
            crate::provenance::check_made_from_shot(&req.truth, &shot.path, &shot.sha256)
        {
            log::warn!("{e:#}; comparing them anyway");
        }
    }
    let s = read_weight_layer(&req.solve)?;
    let t = read_weight_layer(&req.truth)?;
    let e = report::weight_error(&s, &t).with_context(|| {
        format!(
            "comparing {} with {}",
            req.solve.display(),
            req.truth.display()
        )
    })?;
    let fit = marker_fit(&req.solve, &s, &t)?;
    let blinks = report::blink_peaks(&s, &t);
    let mut channels_by_error = e.per_channel;
    channels_by_error.sort_by(|a, b| b.mae.total_cmp(&a.mae));
    Ok(CompareOutcome {
        mae: e.mae,
        max_abs: e.max_abs,
        frames: e.frames,
        channels: e.channels,
        jitter: report::jitter(&s),
        truth_jitter: report::jitter(&t),
        blink_peak_error: blinks.map(|b| b.error),
        blink_peak_bias: blinks.map(|b| b.bias),
        marker_rmse_mm: fit.as_ref().map(|f| f.solve.0),
        truth_marker_rmse_mm: fit.as_ref().map(|f| f.truth.0),
        marker_rmse_restabilised_mm: fit.as_ref().map(|f| f.solve.1),
        truth_marker_rmse_restabilised_mm: fit.as_ref().map(|f| f.truth.1),
        channels_by_error,
    })
}
