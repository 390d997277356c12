//! The QC numbers of a shot's solves (paper Fig. 7(b)): per-frame marker RMSE
//! per region, before and after alignment and for each solve layer given
//! (raw, fine-tuned, ...), the worst frames, suggested anchor frames, and,
//! against a truth layer, weight errors. [`super::html`] draws them.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{Context, Result};
use serde::Serialize;

use super::ChannelError;
use crate::base::names::NamePatterns;
use crate::capture::anchors::AnchorSet;
use crate::dataset::noise::{estimate, JitterCheck};
use crate::net::{regions, Manifest};
use crate::provenance::Stage;
use crate::rig::animation::{self, WeightAnimation};
use crate::rig::coverage::coverage;
use crate::rig::Puppet;
use crate::solve::shot::{read_shot, PreparedShot, ShotInputs, ShotOptions};

use super::scene::{decimate, Camera, Panel, Scene, DISPLAY_VERTICES};

#[derive(Debug, Clone, Default)]
/// What `fdls report` measures.
pub struct QcRequest {
    /// Puppet, neutral markers and track.
    pub inputs: ShotInputs,
    /// The alignment the solves were made with (anchors or neutral frame).
    pub opts: ShotOptions,
    /// Solve layers, e.g. the raw solve then its fine-tune; the first is the
    /// one anchors are suggested for.
    pub solves: Vec<PathBuf>,
    /// A truth layer, for weight errors.
    pub truth: Option<PathBuf>,
    /// How many anchor frames to suggest.
    pub suggestions: usize,
    /// Extra marker groups to plot, names/globs (e.g. the markers a fine-tune matched).
    pub marker_sets: Vec<NamePatterns>,
    /// The model the solves came from (`--model`), whose training noise the
    /// shot's jitter is checked against.
    pub model: Option<Manifest>,
}

/// One curve: marker RMSE (mm) per frame for every region; None where the
/// region has no visible marker or the layer no sample.
#[derive(Debug, Clone, Serialize)]
pub struct ResidualSeries {
    /// The curve's label.
    pub label: String,
    /// RMSE (mm) per frame, per marker group.
    pub per_region: BTreeMap<String, Vec<Option<f64>>>,
}

#[derive(Debug, Clone, Serialize)]
/// A frame with a high residual.
pub struct WorstFrame {
    /// The frame.
    pub frame: f64,
    /// Its marker RMSE, mm.
    pub rmse_mm: f64,
    /// The markers with the largest residual there, with their distance in mm.
    pub markers: Vec<(String, f64)>,
}

#[derive(Debug, Clone, Serialize)]
/// The QC numbers (written as `qc.json`).
pub struct Qc {
    /// The shot's track.
    pub shot: String,
    /// Its frames.
    pub frames: Vec<f64>,
    /// The marker groups plotted.
    pub regions: Vec<String>,
    /// Residual curves: the first solve before alignment, then each solve.
    pub series: Vec<ResidualSeries>,
    /// The puppet's channels.
    pub channels: Vec<String>,
    /// Per solve layer: label and weights per frame (puppet channel order).
    pub curves: Vec<(String, Vec<Option<Vec<f64>>>)>,
    /// The truth's weights per frame, with `--truth`.
    pub truth: Option<Vec<Option<Vec<f64>>>>,
    /// The frames with the highest residual.
    pub worst_frames: Vec<WorstFrame>,
    /// Suggested anchor frames, best first.
    pub suggested_anchors: Vec<f64>,
    /// What ranks them ([`suggest_anchor_frames`]): the residual and the
    /// pose's uncertainty, each over ±2 frames and over its median on the shot, summed.
    pub suggestion_scores: Vec<f64>,
    /// The first solve's marker RMSE at each, averaged over ±2 frames, mm.
    pub suggestion_residual_mm: Vec<f64>,
    /// The pose's uncertainty at each, averaged over ±2 frames ([`pose_uncertainty`]).
    pub suggestion_uncertainty: Vec<f64>,
    /// At each, the channels that make its pose most uncertain: what an anchor there should set.
    pub suggestion_channels: Vec<Vec<UncertainChannel>>,
    /// How far apart (frames) suggestions are from each other and from the anchors.
    pub suggestion_gap: f64,
    /// The anchor frames in use.
    pub anchor_frames: Vec<f64>,
    /// Against the truth: weight MAE per solve layer and per channel of the first.
    pub weight_mae: Vec<(String, f64)>,
    /// Per channel of the first solve, its error against the truth.
    pub channel_errors: Vec<ChannelError>,
    /// Per-frame weight MAE of each solve layer against the truth.
    pub frame_mae: Vec<(String, Vec<Option<f64>>)>,
    /// Each marker's tracking jitter, mm (`fdls noise`'s estimate), noisiest
    /// first; empty where the shot has too few consecutive frames.
    pub marker_jitter_mm: Vec<(String, f64)>,
    /// With `--model`: the shot's jitter against the model's training noise.
    pub jitter_check: Option<JitterCheck>,
    /// What the viewer and the contact sheet draw (not in `qc.json`).
    #[serde(skip)]
    pub scene: Scene,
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
        .map(|r| r.provenance.stage.name().to_string())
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

/// A suggested anchor frame and what ranks it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Suggestion {
    /// The frame.
    pub frame: f64,
    /// Its index in the shot's frames.
    pub index: usize,
    /// Its rank score: the two parts below, each over its median on the shot.
    pub score: f64,
    /// The solve's marker RMSE averaged over ±2 frames, mm.
    pub residual_mm: f64,
    /// The pose's uncertainty averaged over ±2 frames ([`pose_uncertainty`]).
    pub uncertainty: f64,
}

/// Frames where an anchor would help most, at least `gap` frames apart from
/// each other and from the existing anchors. Two things rank them, each
/// over ±2 frames (where it *stays* high, so that one frame's tracking noise
/// does not become an anchor whose offsets spread over every similar pose)
/// and over its median on the shot, summed:
/// - the residual: where the markers fit worst (the paper adds anchors where
///   the error stays high after the raw solve);
/// - the pose's uncertainty: where the solve leans on channels the markers
///   barely see. Such a pose fits the markers as well as the true one (a
///   weaker blink for a blink with the gaze up), so its residual is no higher.
///
/// With truth poses as the artist's (`make validate-anchors`: sh010-sh060
/// and 13 variants), one anchor so ranked left a weight MAE of 0.0270 and a
/// blink-peak error of 0.113, against 0.0273 and 0.157 ranked by the
/// residual alone (no anchor: 0.0293 and 0.183).
pub fn suggest_anchor_frames(
    frames: &[f64],
    residual: &[Option<f64>],
    uncertainty: &[Option<f64>],
    existing: &[f64],
    count: usize,
    gap: f64,
) -> Vec<Suggestion> {
    let sustained = |v: &[Option<f64>]| -> Vec<Option<f64>> {
        (0..frames.len())
            .map(|i| {
                v[i]?;
                let w: Vec<f64> = (i.saturating_sub(2)..(i + 3).min(frames.len()))
                    .filter_map(|j| v[j])
                    .collect();
                Some(w.iter().sum::<f64>() / w.len() as f64)
            })
            .collect()
    };
    let (r, u) = (sustained(residual), sustained(uncertainty));
    let median = |v: &[Option<f64>]| -> f64 {
        let mut x: Vec<f64> = v.iter().flatten().copied().collect();
        x.sort_by(f64::total_cmp);
        x.get(x.len() / 2).copied().unwrap_or(0.0)
    };
    // A part that is zero on most of the shot ranks nothing.
    let over = |x: f64, m: f64| if m > 0.0 { x / m } else { 0.0 };
    let (mr, mu) = (median(&r), median(&u));
    let score: Vec<Option<f64>> = (0..frames.len())
        .map(|i| r[i].map(|ri| over(ri, mr) + over(u[i].unwrap_or(0.0), mu)))
        .collect();
    let mut order: Vec<usize> = (0..frames.len()).filter(|&i| score[i].is_some()).collect();
    order.sort_by(|&a, &b| score[b].unwrap().total_cmp(&score[a].unwrap()));
    let mut out: Vec<Suggestion> = Vec::new();
    for i in order {
        let f = frames[i];
        if out.len() >= count {
            break;
        }
        if out
            .iter()
            .map(|s| &s.frame)
            .chain(existing)
            .all(|&g| (g - f).abs() >= gap)
        {
            out.push(Suggestion {
                frame: f,
                index: i,
                score: score[i].unwrap(),
                residual_mm: r[i].unwrap(),
                uncertainty: u[i].unwrap_or(0.0),
            });
        }
    }
    out
}

/// Each channel's sd (weight units) from one frame of the shot's markers
/// ([`coverage`] at [`UNCERTAINTY_MARKER_ERROR_MM`]; markers the shot never
/// shows are left out).
pub fn channel_sd(aligned: &PreparedShot) -> Vec<f64> {
    let mp = &aligned.marker_puppet;
    let s = UNCERTAINTY_MARKER_ERROR_MM / aligned.mm_per_unit();
    let seen: Vec<Option<f64>> = (0..mp.rest.len())
        .map(|m| aligned.track.x.iter().any(|x| x[m].is_some()).then_some(s))
        .collect();
    coverage(mp, &seen).channels.iter().map(|c| c.sd).collect()
}

/// Per frame, how much of the solved pose `w` the markers leave open: its
/// channels' sd weighted by how much each is used, √Σ_c (w_c·sd_c)².
pub fn pose_uncertainty(sd: &[f64], w: &[Option<Vec<f64>>]) -> Vec<Option<f64>> {
    w.iter()
        .map(|w| {
            let w = w.as_ref()?;
            Some(
                w.iter()
                    .zip(sd)
                    .map(|(w, sd)| (w * sd).powi(2))
                    .sum::<f64>()
                    .sqrt(),
            )
        })
        .collect()
}

/// A channel that makes a pose uncertain: its weight there and its sd.
#[derive(Debug, Clone, Serialize)]
pub struct UncertainChannel {
    /// The channel.
    pub name: String,
    /// Its weight in the solved pose.
    pub weight: f64,
    /// How far one frame's markers pin it ([`channel_sd`]).
    pub sd: f64,
}

impl std::fmt::Display for UncertainChannel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} {:.2} (sd {:.2})", self.name, self.weight, self.sd)
    }
}

/// The channels that make pose `w` most uncertain, most first: the
/// [`UNCERTAIN_CHANNELS_LISTED`] largest w_c·sd_c, what an anchor there should set.
fn uncertain_channels(channels: &[String], sd: &[f64], w: &[f64]) -> Vec<UncertainChannel> {
    let mut c: Vec<usize> = (0..w.len()).filter(|&c| w[c] * sd[c] > 0.0).collect();
    c.sort_by(|&a, &b| (w[b] * sd[b]).total_cmp(&(w[a] * sd[a])).then(a.cmp(&b)));
    c.truncate(UNCERTAIN_CHANNELS_LISTED);
    c.into_iter()
        .map(|c| UncertainChannel {
            name: channels[c].clone(),
            weight: w[c],
            sd: sd[c],
        })
        .collect()
}

/// How many channels a suggestion lists.
pub const UNCERTAIN_CHANNELS_LISTED: usize = 3;

/// The marker error of [`pose_uncertainty`], mm (`fdls rig coverage`'s default).
pub const UNCERTAINTY_MARKER_ERROR_MM: f64 = 1.0;

/// Marker groups to plot: all markers, each region's, and the requested sets.
fn marker_groups(prep: &PreparedShot, sets: &[NamePatterns]) -> Result<Vec<(String, Vec<usize>)>> {
    let membership = regions::infer(
        &prep.marker_puppet,
        &prep.markers.names,
        &Default::default(),
        usize::MAX,
    )?;
    let mut groups: Vec<(String, Vec<usize>)> =
        vec![("all".into(), (0..prep.markers.names.len()).collect())];
    for (r, ms) in &membership.markers {
        if !ms.is_empty() {
            groups.push((r.name().to_string(), ms.clone()));
        }
    }
    for set in sets {
        groups.push((set.to_string(), set.select(&prep.markers.names, "marker")?));
    }
    Ok(groups)
}

type Distances = Vec<Option<Vec<Option<f64>>>>;

/// One layer's residual series over the marker groups, and its per-marker distances.
fn series_of(
    prep: &PreparedShot,
    groups: &[(String, Vec<usize>)],
    label: String,
    w: &[Option<Vec<f64>>],
    x: &[Vec<Option<[f64; 3]>>],
) -> (ResidualSeries, Distances) {
    let mm = prep.mm_per_unit();
    let d: Distances = w
        .iter()
        .zip(x)
        .map(|(w, x)| w.as_ref().map(|w| distances(&prep.marker_puppet, w, x)))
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
}

/// The anchor frames in use.
fn anchor_frames(opts: &ShotOptions) -> Result<Vec<f64>> {
    Ok(match (&opts.anchors, opts.neutral_frame) {
        (Some(a), _) => AnchorSet::read(a)?
            .anchors
            .iter()
            .map(|a| a.frame)
            .collect(),
        (None, Some(f)) => vec![f],
        _ => Vec::new(),
    })
}

/// Worst frames are at least this many frames apart.
pub const WORST_FRAME_GAP: usize = 4;

/// The ten frames with the highest residual of the first solve, each at least
/// [`WORST_FRAME_GAP`] frames from the others, with their worst markers.
fn worst_frames(
    prep: &PreparedShot,
    frames: &[f64],
    first: &[Option<f64>],
    d: &Distances,
) -> Vec<WorstFrame> {
    let mm = prep.mm_per_unit();
    let mut idx: Vec<usize> = (0..frames.len()).filter(|&i| first[i].is_some()).collect();
    idx.sort_by(|&a, &b| first[b].unwrap().total_cmp(&first[a].unwrap()));
    // One frame per event: neighbours of a worst frame say nothing new.
    let mut picked: Vec<usize> = Vec::new();
    for i in idx {
        if picked.len() < 10 && picked.iter().all(|&p| p.abs_diff(i) >= WORST_FRAME_GAP) {
            picked.push(i);
        }
    }
    picked
        .iter()
        .map(|&i| {
            let mut ms: Vec<(String, f64)> = d[i]
                .as_ref()
                .map(|d| {
                    d.iter()
                        .enumerate()
                        .filter_map(|(m, v)| v.map(|v| (prep.markers.names[m].clone(), v * mm)))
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
        .collect()
}

/// Errors against the truth: per solve, weight MAE and MAE per frame; per
/// channel of the first solve.
struct TruthErrors {
    rows: Vec<Option<Vec<f64>>>,
    weight_mae: Vec<(String, f64)>,
    frame_mae: Vec<(String, Vec<Option<f64>>)>,
    channel_errors: Vec<ChannelError>,
}

fn truth_errors(
    t: &std::path::Path,
    channels: &[String],
    frames: &[f64],
    curves: &[(String, Vec<Option<Vec<f64>>>)],
) -> Result<TruthErrors> {
    let ta = animation::read_weight_layer(t)?;
    let tr = on_frames(&ta, channels, frames, t)?;
    let (mut weight_mae, mut frame_mae, mut channel_errors) = (Vec::new(), Vec::new(), Vec::new());
    for (ci, (label, w)) in curves.iter().enumerate() {
        let per_frame: Vec<Option<f64>> = w
            .iter()
            .zip(&tr)
            .map(|(w, t)| match (w, t) {
                (Some(w), Some(t)) => {
                    Some(w.iter().zip(t).map(|(a, b)| (a - b).abs()).sum::<f64>() / w.len() as f64)
                }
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
                    .filter_map(|(w, t)| Some(w.as_ref()?[c] - t.as_ref()?[c]))
                    .collect();
                let n = e.len().max(1) as f64;
                channel_errors.push(ChannelError {
                    channel: name.clone(),
                    mae: e.iter().map(|e| e.abs()).sum::<f64>() / n,
                    bias: e.iter().sum::<f64>() / n,
                });
            }
            channel_errors.sort_by(|a, b| b.mae.total_cmp(&a.mae));
        }
    }
    Ok(TruthErrors {
        rows: tr,
        weight_mae,
        frame_mae,
        channel_errors,
    })
}

/// The viewer's scene: the decimated puppet, the aligned markers, and each
/// solve layer's (then the truth's) weights and puppet markers per frame.
fn scene_of(
    prep: &PreparedShot,
    curves: &[(String, Vec<Option<Vec<f64>>>)],
    truth: Option<&Vec<Option<Vec<f64>>>>,
) -> Scene {
    use rayon::prelude::*;
    let panel = |label: &str, w: &[Option<Vec<f64>>]| Panel {
        label: label.to_string(),
        weights: w.to_vec(),
        markers: w
            .par_iter()
            .map(|w| w.as_ref().map(|w| prep.marker_puppet.evaluate(w)))
            .collect(),
    };
    let mut panels: Vec<Panel> = curves.iter().map(|(l, w)| panel(l, w)).collect();
    if let Some(t) = truth {
        panels.push(panel("truth", t));
    }
    Scene {
        frames: prep.track.frames.clone(),
        fps: prep.meta.time_codes_per_second,
        mm_per_unit: prep.mm_per_unit(),
        mesh: decimate(&prep.puppet, DISPLAY_VERTICES),
        camera: Camera::framing(&prep.puppet, &prep.marker_puppet.rest),
        marker_names: prep.markers.names.clone(),
        captured: prep.track.x.clone(),
        panels,
    }
}

/// Each marker's jitter (mm, noisiest first) and, with a model, the shot's
/// jitter against its training noise.
fn tracking_jitter(
    aligned: &PreparedShot,
    shot: &std::path::Path,
    model: Option<&Manifest>,
) -> (Vec<(String, f64)>, Option<JitterCheck>) {
    let (names, mm) = (&aligned.markers.names, aligned.mm_per_unit());
    let Ok(seen) = estimate(&aligned.track, names, mm, &shot.display().to_string()) else {
        return (Vec::new(), None);
    };
    let check = model.and_then(|m| m.jitter_check(&seen));
    let mut per_marker = seen.sigma_mm;
    per_marker.sort_by(|a, b| b.1.total_cmp(&a.1));
    (per_marker, check)
}

/// The QC numbers of a shot's solves.
pub fn compute(req: &QcRequest) -> Result<Qc> {
    let mut aligned = read_shot(&req.inputs, &req.opts, Stage::Read)?;
    for path in req.solves.iter().chain(&req.truth) {
        aligned.check_made_from_this_shot(path)?;
    }
    let unaligned = aligned.track.clone();
    aligned.shape_align(&req.inputs, &req.opts)?;
    let channels = aligned.puppet.channel_names();
    let frames = aligned.track.frames.clone();
    let groups = marker_groups(&aligned, &req.marker_sets)?;
    let (mut series, mut curves, mut first_distances) = (Vec::new(), Vec::new(), None);
    for (i, path) in req.solves.iter().enumerate() {
        let a = animation::read_weight_layer_with(path, Some(&channels))?;
        let w = on_frames(&a, &channels, &frames, path)?;
        if w.iter().all(|r| r.is_none()) {
            anyhow::bail!("{}: no sample on any frame of the shot", path.display());
        }
        let label = label_of(path);
        if i == 0 {
            let before = format!("{label} against the raw markers (before shape alignment)");
            series.push(series_of(&aligned, &groups, before, &w, &unaligned.x).0);
        }
        let (s, d) = series_of(&aligned, &groups, label.clone(), &w, &aligned.track.x);
        series.push(s);
        if i == 0 {
            first_distances = Some(d);
        }
        curves.push((label, w));
    }
    let first = series[1].per_region["all"].clone();
    let anchor_frames = anchor_frames(&req.opts)?;
    let suggestion_gap = (frames.len() as f64 / 20.0).max(12.0);
    let sd = channel_sd(&aligned);
    let uncertainty = pose_uncertainty(&sd, &curves[0].1);
    let suggested = suggest_anchor_frames(
        &frames,
        &first,
        &uncertainty,
        &anchor_frames,
        req.suggestions,
        suggestion_gap,
    );
    let worst = worst_frames(
        &aligned,
        &frames,
        &first,
        &first_distances.unwrap_or_default(),
    );
    let truth = match &req.truth {
        Some(t) => Some(truth_errors(t, &channels, &frames, &curves)?),
        None => None,
    };
    let scene = scene_of(&aligned, &curves, truth.as_ref().map(|t| &t.rows));
    let (marker_jitter_mm, jitter_check) =
        tracking_jitter(&aligned, &req.inputs.shot, req.model.as_ref());
    let suggestion_channels = suggested
        .iter()
        .map(|s| {
            curves[0].1[s.index]
                .as_ref()
                .map(|w| uncertain_channels(&channels, &sd, w))
                .unwrap_or_default()
        })
        .collect();
    Ok(Qc {
        shot: req.inputs.shot.display().to_string(),
        frames,
        regions: groups.iter().map(|g| g.0.clone()).collect(),
        series,
        channels,
        curves,
        worst_frames: worst,
        suggested_anchors: suggested.iter().map(|s| s.frame).collect(),
        suggestion_scores: suggested.iter().map(|s| s.score).collect(),
        suggestion_residual_mm: suggested.iter().map(|s| s.residual_mm).collect(),
        suggestion_uncertainty: suggested.iter().map(|s| s.uncertainty).collect(),
        suggestion_channels,
        suggestion_gap,
        anchor_frames,
        truth: truth.as_ref().map(|t| t.rows.clone()),
        weight_mae: truth
            .as_ref()
            .map(|t| t.weight_mae.clone())
            .unwrap_or_default(),
        channel_errors: truth
            .as_ref()
            .map(|t| t.channel_errors.clone())
            .unwrap_or_default(),
        frame_mae: truth.map(|t| t.frame_mae).unwrap_or_default(),
        marker_jitter_mm,
        jitter_check,
        scene,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_uncertain_pose_outranks_a_slightly_worse_fit() {
        let frames: Vec<f64> = (0..60).map(|f| 1001.0 + f as f64).collect();
        // Residual 1 mm everywhere, 1.3 mm around frame 1020; the pose's
        // uncertainty 0.1 everywhere, 0.3 around frame 1040.
        let residual: Vec<Option<f64>> = (0..60)
            .map(|i| Some(if (17..=23).contains(&i) { 1.3 } else { 1.0 }))
            .collect();
        let uncertainty: Vec<Option<f64>> = (0..60)
            .map(|i| Some(if (37..=43).contains(&i) { 0.3 } else { 0.1 }))
            .collect();
        let s = suggest_anchor_frames(&frames, &residual, &uncertainty, &[1001.0], 2, 12.0);
        assert_eq!(s.len(), 2);
        assert_eq!(s[0].frame.round() as i64, 1040);
        assert!(
            (s[0].score - 4.0).abs() < 1e-12,
            "1 + 3 over the medians: {s:?}"
        );
        assert!((s[0].uncertainty - 0.3).abs() < 1e-12 && (s[0].residual_mm - 1.0).abs() < 1e-12);
        assert_eq!(s[1].frame.round() as i64, 1020);
        assert!((s[1].score - 2.3).abs() < 1e-12);
    }

    #[test]
    fn suggestions_keep_their_distance_and_skip_frames_without_a_pose() {
        let frames: Vec<f64> = (0..40).map(|f| 1001.0 + f as f64).collect();
        let residual: Vec<Option<f64>> = (0..40)
            .map(|i| (i != 20).then_some(1.0 + (i as f64 - 20.0).abs().recip().min(1.0)))
            .collect();
        // A solve with every weight at zero: no uncertainty anywhere, so the
        // residual alone ranks.
        let none = vec![Some(0.0); 40];
        let s = suggest_anchor_frames(&frames, &residual, &none, &[1030.0], 5, 12.0);
        assert!(s.iter().all(|x| (x.frame - 1030.0).abs() >= 12.0));
        for (i, a) in s.iter().enumerate() {
            for b in &s[i + 1..] {
                assert!((a.frame - b.frame).abs() >= 12.0);
            }
        }
        assert!(s.windows(2).all(|w| w[0].score >= w[1].score));
        assert!(s
            .iter()
            .all(|x| x.frame.round() as i64 != 1021 && x.uncertainty.abs() < 1e-300));
    }
}
