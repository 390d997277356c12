//! A whole shot through the matching pipeline: read the puppet, neutral
//! markers and track, attach, align, solve, and hand back everything a layer
//! writer or a report needs. The CLI and the demo both call this.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};

use super::align::{self, Anchor};
use super::matching::MatchingSolver;
use super::FrameSolve;
use crate::capture::frames::FrameRange;
use crate::capture::{self, AlignedTrack};
use crate::layers::{LayerMeta, WeightAnimation};
use crate::provenance::Provenance;
use crate::rig::markers::{read_neutral_markers, MarkerSet};
use crate::rig::{read::read_puppet, Puppet};

#[derive(Debug, Clone, Default)]
pub struct ShotInputs {
    pub puppet: PathBuf,
    pub markers: PathBuf,
    pub shot: PathBuf,
}

/// Default kernel width of local anchors (see `solve::align`).
pub const DEFAULT_ANCHOR_WIDTH_MM: f64 = 4.0;

#[derive(Debug, Clone, Default)]
pub struct SolveOptions {
    pub frames: Option<FrameRange>,
    /// Shorthand for one neutral anchor at this frame.
    pub neutral_frame: Option<f64>,
    /// An anchor layer (`fdls anchor add`); exclusive with `neutral_frame`.
    pub anchors: Option<PathBuf>,
    /// Width of the pose-similarity kernel of local anchors, millimetres of
    /// RMS marker distance; 0 means [`DEFAULT_ANCHOR_WIDTH_MM`].
    pub anchor_width_mm: f64,
    pub ignore_unknown_markers: bool,
    pub progress: bool,
    /// Write the per-frame problems (basis, rest, aligned markers) and the
    /// solution as JSON, for checking against a reference solver.
    pub export_problem: Option<PathBuf>,
}

/// Everything read and prepared for solving one shot.
pub struct PreparedShot {
    pub puppet: Puppet,
    pub marker_puppet: Puppet,
    pub markers: MarkerSet,
    pub track: AlignedTrack,
    pub meta: LayerMeta,
    pub provenance: Provenance,
}

pub struct ShotSolve {
    pub animation: WeightAnimation,
    /// The puppet's SkelRoot, the default prim of a shot stage.
    pub skel_root: String,
    pub frames: Vec<FrameSolve>,
    pub meta: LayerMeta,
    pub provenance: Provenance,
    pub solve_time: Duration,
    /// Metres per puppet unit, to report residuals in millimetres.
    pub meters_per_unit: f64,
}

impl PreparedShot {
    /// The SkelAnimation the weights go to: the Skeleton's `skel:animationSource`.
    pub fn animation_path(&self) -> Result<String> {
        self.puppet.paths.animation.clone().with_context(|| {
            format!(
                "{}: the Skeleton has no skel:animationSource, so there is no SkelAnimation to write weights to",
                self.puppet.paths.file.display()
            )
        })
    }

    /// The solve of this shot from its per-frame results.
    pub fn into_solve(
        self,
        anim_path: String,
        frames: Vec<FrameSolve>,
        solve_time: Duration,
        provenance: Provenance,
    ) -> ShotSolve {
        let animation = WeightAnimation {
            anim_path,
            channels: self.puppet.channel_names(),
            frames: frames.iter().map(|f| f.frame).collect(),
            weights: frames.iter().map(|f| f.weights.clone()).collect(),
        };
        ShotSolve {
            animation,
            skel_root: self.puppet.paths.skel_root.clone(),
            frames,
            meta: self.meta,
            provenance,
            solve_time,
            meters_per_unit: self.puppet.units.meters_per_unit,
        }
    }
}

/// Reads, attaches and aligns a shot, on the frames `opts` asks for.
pub fn prepare(inputs: &ShotInputs, opts: &SolveOptions, stage: &str) -> Result<PreparedShot> {
    let mut prep = read_shot(inputs, opts, stage)?;
    prep.shape_align(inputs, opts)?;
    if let Some(range) = &opts.frames {
        let want: Vec<f64> = range.frames.iter().map(|&f| f as f64).collect();
        prep.track = prep.track.select(&want);
        prep.provenance = prep.provenance.clone().setting("frames", &range.text);
    }
    let track = &prep.track;
    let empty: Vec<f64> = track
        .frames
        .iter()
        .zip(&track.x)
        .filter(|(_, x)| x.iter().all(|p| p.is_none()))
        .map(|(f, _)| *f)
        .collect();
    if !empty.is_empty() {
        log::warn!(
            "{} frame(s) have no markers at all and solve to neutral (first: {})",
            empty.len(),
            empty[0]
        );
    }
    Ok(prep)
}

/// Reads the puppet, neutral markers and track and attaches them: every
/// frame of the shot, before shape alignment. `opts.frames` is only checked.
pub fn read_shot(inputs: &ShotInputs, opts: &SolveOptions, stage: &str) -> Result<PreparedShot> {
    let puppet = read_puppet(&inputs.puppet)?;
    let neutral = read_neutral_markers(&inputs.markers)?;
    let markers = MarkerSet::attach(&puppet, &neutral)?;
    let marker_puppet = markers.restrict(&puppet);
    let raw = capture::read_track(&inputs.shot)?;
    let track = raw.align_to(&markers, puppet.units, opts.ignore_unknown_markers)?;
    let shot_span = format!(
        "{}-{}",
        track.frames[0],
        track.frames[track.frames.len() - 1]
    );
    if let Some(range) = &opts.frames {
        let missing = range.missing_from(&track.frames);
        if !missing.is_empty() {
            bail!(
                "{}: frame range {:?} asks for {} frame(s) the shot does not have (e.g. {}); the shot has frames {shot_span}",
                inputs.shot.display(),
                range.text,
                missing.len(),
                missing[0]
            );
        }
    }
    let provenance = Provenance::new(stage)
        .input("puppet", &inputs.puppet, &puppet.content_hash)
        .input("markers", &inputs.markers, &neutral.content_hash)
        .input("shot", &inputs.shot, &raw.content_hash);
    let meta = LayerMeta {
        time_codes_per_second: raw.time_codes_per_second,
        units: puppet.units,
    };
    Ok(PreparedShot {
        puppet,
        marker_puppet,
        markers,
        track,
        meta,
        provenance,
    })
}

impl PreparedShot {
    /// Shape alignment (Eq. 5) with the anchors `opts` names, on every frame
    /// of the track, recorded in the provenance.
    pub fn shape_align(&mut self, inputs: &ShotInputs, opts: &SolveOptions) -> Result<()> {
        let anchors = shot_anchors(opts, &self.puppet)?;
        let width_mm = if opts.anchor_width_mm > 0.0 {
            opts.anchor_width_mm
        } else {
            DEFAULT_ANCHOR_WIDTH_MM
        };
        if !anchors.is_empty() {
            let width = width_mm / (self.puppet.units.meters_per_unit * 1000.0);
            self.track = align::align(
                &self.track,
                &self.marker_puppet,
                &anchors,
                &self.markers.names,
                width,
            )
            .with_context(|| format!("{}: shape alignment", inputs.shot.display()))?;
        }
        let mut provenance = self.provenance.clone();
        if let Some(f) = opts.neutral_frame {
            provenance = provenance.setting("neutralFrame", f);
        }
        if let Some(a) = &opts.anchors {
            provenance = provenance
                .input("anchors", a, &crate::provenance::file_hash(a)?)
                .setting("anchorWidthMm", width_mm);
        }
        self.provenance = provenance;
        Ok(())
    }
}

/// The alignment a solve layer recorded (its anchor layer or neutral frame,
/// and the anchor width), for a later stage that must align the shot the same
/// way (fine-tuning, reports). None when the layer recorded no alignment.
pub fn recorded_alignment(layer: &Path) -> Result<Option<SolveOptions>> {
    let Some(rec) = crate::provenance::read_recorded(layer)? else {
        return Ok(None);
    };
    let width = rec
        .setting("anchorWidthMm")
        .and_then(|w| w.parse().ok())
        .unwrap_or(0.0);
    if let Some(a) = rec.input("anchors") {
        if !a.path.exists() {
            bail!(
                "{}: solved with anchors {}, which no longer exists; give --anchors or --neutral-frame",
                layer.display(),
                a.path.display()
            );
        }
        if crate::provenance::file_hash(&a.path)? != a.sha256 {
            log::warn!(
                "{}: its anchor layer {} changed since it was solved; aligning with the anchors as they are now",
                layer.display(),
                a.path.display()
            );
        }
        return Ok(Some(SolveOptions {
            anchors: Some(a.path.clone()),
            anchor_width_mm: width,
            ..Default::default()
        }));
    }
    Ok(rec
        .setting("neutralFrame")
        .and_then(|f| f.parse().ok())
        .map(|f| SolveOptions {
            neutral_frame: Some(f),
            ..Default::default()
        }))
}

/// The anchors a solve aligns on: the neutral-frame shorthand or an anchor layer.
fn shot_anchors(opts: &SolveOptions, puppet: &Puppet) -> Result<Vec<Anchor>> {
    match (&opts.anchors, opts.neutral_frame) {
        (Some(a), Some(_)) => bail!(
            "--neutral-frame and --anchors {} both given: put the neutral frame into the anchor layer (`fdls anchor add --neutral`) instead",
            a.display()
        ),
        (Some(a), None) => {
            let set = crate::layers::anchors::AnchorSet::read(a)?;
            if set.anchors.is_empty() {
                bail!("{}: the anchor layer has no anchors", a.display());
            }
            set.resolve(&puppet.channel_names(), a)
        }
        (None, Some(f)) => Ok(vec![Anchor::neutral(f, puppet.channels.len())]),
        (None, None) => Ok(Vec::new()),
    }
}

/// The matching solve (Eq. 2) of a shot.
pub fn solve_matching(inputs: &ShotInputs, opts: &SolveOptions) -> Result<ShotSolve> {
    let prep = prepare(inputs, opts, "solve")?;
    let anim_path = prep.animation_path()?;
    let solver = MatchingSolver::new(&prep.marker_puppet);
    let bar = opts
        .progress
        .then(|| crate::progress::bar(prep.track.frames.len() as u64, "matching solve"));
    let t = Instant::now();
    let frames = solver.solve_track(&prep.track, bar.as_ref());
    let solve_time = t.elapsed();
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    if let Some(path) = &opts.export_problem {
        export_problem(path, &prep, &solver, &frames)?;
    }
    let provenance = prep.provenance.clone().setting("method", "qp");
    Ok(prep.into_solve(anim_path, frames, solve_time, provenance))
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
