//! The QC numbers of a shot's solves (paper Fig. 7(b)): per-frame marker RMSE
//! per region, before and after alignment and for each solve layer given
//! (raw, fine-tuned, ...), the worst frames, suggested anchor frames, and,
//! against a truth layer, weight errors. [`super::html`] draws them.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{Context, Result};
use serde::Serialize;

use crate::layers::{self, WeightAnimation};
use crate::net::regions;
use crate::rig::Puppet;
use crate::solve::shot::{read_shot, ShotInputs, SolveOptions};

#[derive(Debug, Clone, Default)]
pub struct QcRequest {
    pub inputs: ShotInputs,
    /// The alignment the solves were made with (anchors or neutral frame).
    pub opts: SolveOptions,
    /// Solve layers, e.g. the raw solve then its fine-tune; the first is the
    /// one anchors are suggested for.
    pub solves: Vec<PathBuf>,
    pub truth: Option<PathBuf>,
    /// How many anchor frames to suggest.
    pub suggestions: usize,
    /// Extra marker groups to plot, names/globs (e.g. the markers a fine-tune matched).
    pub marker_sets: Vec<String>,
}

/// One curve: marker RMSE (mm) per frame for every region; None where the
/// region has no visible marker or the layer no sample.
#[derive(Debug, Clone, Serialize)]
pub struct ResidualSeries {
    pub label: String,
    pub per_region: BTreeMap<String, Vec<Option<f64>>>,
}

#[derive(Debug, Clone, Serialize)]
pub struct WorstFrame {
    pub frame: f64,
    pub rmse_mm: f64,
    /// The markers with the largest residual there, with their distance in mm.
    pub markers: Vec<(String, f64)>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ChannelError {
    pub channel: String,
    pub mae: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Qc {
    pub shot: String,
    pub frames: Vec<f64>,
    pub regions: Vec<String>,
    pub series: Vec<ResidualSeries>,
    pub channels: Vec<String>,
    /// Per solve layer: label and weights per frame (puppet channel order).
    pub curves: Vec<(String, Vec<Option<Vec<f64>>>)>,
    pub truth: Option<Vec<Option<Vec<f64>>>>,
    pub worst_frames: Vec<WorstFrame>,
    pub suggested_anchors: Vec<f64>,
    /// How far apart (frames) suggestions are from each other and from the anchors.
    pub suggestion_gap: f64,
    pub anchor_frames: Vec<f64>,
    /// Against the truth: weight MAE per solve layer and per channel of the first.
    pub weight_mae: Vec<(String, f64)>,
    pub channel_errors: Vec<ChannelError>,
    /// Per-frame weight MAE of each solve layer against the truth.
    pub frame_mae: Vec<(String, Vec<Option<f64>>)>,
}

/// A layer's weights on the shot's frames in the puppet's channel order.
fn on_frames(
    a: &WeightAnimation,
    channels: &[String],
    frames: &[f64],
    file: &std::path::Path,
) -> Result<Vec<Option<Vec<f64>>>> {
    let idx: Vec<usize> = channels
        .iter()
        .map(|c| {
            a.channel_index(c)
                .with_context(|| format!("{}: no channel {c:?} of the puppet", file.display()))
        })
        .collect::<Result<_>>()?;
    Ok(frames
        .iter()
        .map(|&f| {
            a.frame_index(f)
                .map(|i| idx.iter().map(|&j| a.weights[i][j]).collect())
        })
        .collect())
}

/// Per-marker distances (puppet units) of g(w) to the markers present.
fn distances(p: &Puppet, w: &[f64], x: &[Option<[f64; 3]>]) -> Vec<Option<f64>> {
    let g = p.evaluate(w);
    x.iter()
        .enumerate()
        .map(|(m, q)| q.map(|q| (0..3).map(|c| (g[m][c] - q[c]).powi(2)).sum::<f64>().sqrt()))
        .collect()
}

fn rms(d: &[Option<f64>], markers: &[usize]) -> Option<f64> {
    let v: Vec<f64> = markers.iter().filter_map(|&m| d[m]).collect();
    (!v.is_empty()).then(|| (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt())
}

fn label_of(path: &std::path::Path) -> String {
    let stage = crate::provenance::read_recorded(path)
        .ok()
        .flatten()
        .map(|r| r.provenance.stage)
        .filter(|s| !s.is_empty());
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    match stage {
        Some(s) => format!("{name} ({s})"),
        None => name,
    }
}

/// Frames with the highest residual, at least `gap` frames apart from each
/// other and from the existing anchors: where an anchor would help most
/// (the paper adds anchors where the error stays high after the raw solve).
pub fn suggest_anchor_frames(
    frames: &[f64],
    residual: &[Option<f64>],
    existing: &[f64],
    count: usize,
    gap: f64,
) -> Vec<f64> {
    // Rank by the residual over ±2 frames: where it *stays* high, so one
    // frame's tracking noise does not become an anchor (whose offsets it
    // would then spread over every similar pose).
    let sustained: Vec<Option<f64>> = (0..frames.len())
        .map(|i| {
            residual[i]?;
            let w: Vec<f64> = (i.saturating_sub(2)..(i + 3).min(frames.len()))
                .filter_map(|j| residual[j])
                .collect();
            Some(w.iter().sum::<f64>() / w.len() as f64)
        })
        .collect();
    let mut order: Vec<usize> = (0..frames.len())
        .filter(|&i| sustained[i].is_some())
        .collect();
    order.sort_by(|&a, &b| sustained[b].unwrap().total_cmp(&sustained[a].unwrap()));
    let mut out: Vec<f64> = Vec::new();
    for i in order {
        let f = frames[i];
        if out.len() >= count {
            break;
        }
        if out.iter().chain(existing).all(|&g| (g - f).abs() >= gap) {
            out.push(f);
        }
    }
    out
}

pub fn compute(req: &QcRequest) -> Result<Qc> {
    let mut aligned = read_shot(&req.inputs, &req.opts, "report")?;
    let unaligned = aligned.track.clone();
    aligned.shape_align(&req.inputs, &req.opts)?;
    let channels = aligned.puppet.channel_names();
    let frames = aligned.track.frames.clone();
    let membership = regions::infer(
        &aligned.marker_puppet,
        &aligned.markers.names,
        &Default::default(),
        usize::MAX,
    )?;
    let mut groups: Vec<(String, Vec<usize>)> =
        vec![("all".into(), (0..aligned.markers.names.len()).collect())];
    for (r, ms) in &membership.markers {
        if !ms.is_empty() {
            groups.push((r.name().to_string(), ms.clone()));
        }
    }
    for set in &req.marker_sets {
        let ms = crate::solve::finetune::select_names(set, &aligned.markers.names, "marker")?;
        groups.push((set.clone(), ms));
    }
    let mut series = Vec::new();
    let mut curves = Vec::new();
    let series_of = |label: String, w: &[Option<Vec<f64>>], x: &[Vec<Option<[f64; 3]>>]| {
        let mm = aligned.puppet.units.meters_per_unit * 1000.0;
        let d: Vec<Option<Vec<Option<f64>>>> = w
            .iter()
            .zip(x)
            .map(|(w, x)| w.as_ref().map(|w| distances(&aligned.marker_puppet, w, x)))
            .collect();
        let per_region = groups
            .iter()
            .map(|(name, ms)| {
                let v = d
                    .iter()
                    .map(|d| d.as_ref().and_then(|d| rms(d, ms)).map(|r| r * mm))
                    .collect();
                (name.clone(), v)
            })
            .collect();
        (ResidualSeries { label, per_region }, d)
    };
    let mut first_distances = None;
    for (i, path) in req.solves.iter().enumerate() {
        let a = layers::read_weight_layer_with(path, Some(&channels))?;
        let w = on_frames(&a, &channels, &frames, path)?;
        if w.iter().all(|r| r.is_none()) {
            anyhow::bail!("{}: no sample on any frame of the shot", path.display());
        }
        let label = label_of(path);
        if i == 0 {
            let (s, _) = series_of(format!("{label}, before alignment"), &w, &unaligned.x);
            series.push(s);
        }
        let (s, d) = series_of(label.clone(), &w, &aligned.track.x);
        series.push(s);
        if i == 0 {
            first_distances = Some(d);
        }
        curves.push((label, w));
    }
    let mm = aligned.puppet.units.meters_per_unit * 1000.0;
    let first = &series[1].per_region["all"];
    let anchor_frames: Vec<f64> = match (&req.opts.anchors, req.opts.neutral_frame) {
        (Some(a), _) => layers::anchors::AnchorSet::read(a)?
            .anchors
            .iter()
            .map(|a| a.frame)
            .collect(),
        (None, Some(f)) => vec![f],
        _ => Vec::new(),
    };
    let suggestion_gap = (frames.len() as f64 / 20.0).max(12.0);
    let suggested = suggest_anchor_frames(
        &frames,
        first,
        &anchor_frames,
        req.suggestions,
        suggestion_gap,
    );
    let mut worst_idx: Vec<usize> = (0..frames.len()).filter(|&i| first[i].is_some()).collect();
    worst_idx.sort_by(|&a, &b| first[b].unwrap().total_cmp(&first[a].unwrap()));
    let d = first_distances.unwrap_or_default();
    let worst_frames = worst_idx
        .iter()
        .take(10)
        .map(|&i| {
            let mut ms: Vec<(String, f64)> = d[i]
                .as_ref()
                .map(|d| {
                    d.iter()
                        .enumerate()
                        .filter_map(|(m, v)| v.map(|v| (aligned.markers.names[m].clone(), v * mm)))
                        .collect()
                })
                .unwrap_or_default();
            ms.sort_by(|a, b| b.1.total_cmp(&a.1));
            ms.truncate(4);
            WorstFrame {
                frame: frames[i],
                rmse_mm: first[i].unwrap(),
                markers: ms,
            }
        })
        .collect();
    let (mut truth_rows, mut weight_mae, mut channel_errors, mut frame_mae) =
        (None, Vec::new(), Vec::new(), Vec::new());
    if let Some(t) = &req.truth {
        let ta = layers::read_weight_layer(t)?;
        let tr = on_frames(&ta, &channels, &frames, t)?;
        for (ci, (label, w)) in curves.iter().enumerate() {
            let per_frame: Vec<Option<f64>> = w
                .iter()
                .zip(&tr)
                .map(|(w, t)| match (w, t) {
                    (Some(w), Some(t)) => Some(
                        w.iter().zip(t).map(|(a, b)| (a - b).abs()).sum::<f64>() / w.len() as f64,
                    ),
                    _ => None,
                })
                .collect();
            let v: Vec<f64> = per_frame.iter().flatten().copied().collect();
            if v.is_empty() {
                anyhow::bail!("{}: the truth shares no frame with {label}", t.display());
            }
            weight_mae.push((label.clone(), v.iter().sum::<f64>() / v.len() as f64));
            frame_mae.push((label.clone(), per_frame));
            if ci == 0 {
                for (c, name) in channels.iter().enumerate() {
                    let e: Vec<f64> = w
                        .iter()
                        .zip(&tr)
                        .filter_map(|(w, t)| Some((w.as_ref()?[c] - t.as_ref()?[c]).abs()))
                        .collect();
                    channel_errors.push(ChannelError {
                        channel: name.clone(),
                        mae: e.iter().sum::<f64>() / e.len().max(1) as f64,
                    });
                }
                channel_errors.sort_by(|a, b| b.mae.total_cmp(&a.mae));
            }
        }
        truth_rows = Some(tr);
    }
    Ok(Qc {
        shot: req.inputs.shot.display().to_string(),
        frames,
        regions: groups.iter().map(|g| g.0.clone()).collect(),
        series,
        channels,
        curves,
        truth: truth_rows,
        worst_frames,
        suggested_anchors: suggested,
        suggestion_gap,
        anchor_frames,
        weight_mae,
        channel_errors,
        frame_mae,
    })
}
