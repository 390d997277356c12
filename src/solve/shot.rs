//! A shot made ready to solve: the puppet, its neutral markers attached to
//! it, and the shot's track matched to them by name, in the puppet's units,
//! shape-aligned with the anchor poses (paper §4.4.2), on the frames asked
//! for. Every stage after it (the solves, fine-tuning, the QC report, the
//! noise estimate) starts from a [`PreparedShot`].

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

use super::align;
use crate::base::frames::FrameRange;
use crate::capture::anchors::{Anchor, AnchorSet};
use crate::capture::{self, AlignedTrack};
use crate::provenance::{self, Provenance, Role, Stage};
use crate::rig::markers::{read_neutral_markers, MarkerSet};
use crate::rig::{read::read_puppet, Puppet};
use crate::usdio::LayerMeta;

/// The files of a shot.
#[derive(Debug, Clone, Default)]
pub struct ShotInputs {
    /// The UsdSkel puppet.
    pub puppet: PathBuf,
    /// The neutral markers (a Points prim with `markerNames`).
    pub markers: PathBuf,
    /// The shot's marker track (USD or Alembic).
    pub shot: PathBuf,
}

/// Default kernel width of local anchors (see `solve::align`).
pub const DEFAULT_ANCHOR_WIDTH_MM: f64 = 4.0;

/// Which frames of a shot, and how it is aligned.
#[derive(Debug, Clone, Default)]
pub struct ShotOptions {
    /// The frames to solve; None: all.
    pub frames: Option<FrameRange>,
    /// Shorthand for one neutral anchor at this frame.
    pub neutral_frame: Option<f64>,
    /// An anchor layer (`fdls anchor add`); exclusive with `neutral_frame`.
    pub anchors: Option<PathBuf>,
    /// Width of the pose-similarity kernel of local anchors, millimetres of
    /// RMS marker distance; None: [`DEFAULT_ANCHOR_WIDTH_MM`].
    pub anchor_width_mm: Option<f64>,
    /// Skip track markers the neutral set does not name instead of failing.
    pub ignore_unknown_markers: bool,
}

impl ShotOptions {
    /// The anchor kernel width in millimetres.
    pub fn anchor_width_mm(&self) -> f64 {
        self.anchor_width_mm.unwrap_or(DEFAULT_ANCHOR_WIDTH_MM)
    }

    /// The alignment in words, for logs.
    pub fn describe_alignment(&self) -> String {
        match (&self.anchors, self.neutral_frame) {
            (Some(a), _) => format!("anchors {}", a.display()),
            (None, Some(f)) => format!("neutral frame {f}"),
            _ => "no alignment".into(),
        }
    }
}

/// Everything read and prepared for solving one shot.
pub struct PreparedShot {
    /// The whole puppet.
    pub puppet: Puppet,
    /// The puppet restricted to the neutral markers: g(w) at the markers.
    pub marker_puppet: Puppet,
    /// The neutral markers and their attachment.
    pub markers: MarkerSet,
    /// The track in the neutral set's order, aligned, on the chosen frames.
    pub track: AlignedTrack,
    /// Rate and units for the layers written from it.
    pub meta: LayerMeta,
    /// Inputs and alignment read so far.
    pub provenance: Provenance,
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

    /// Millimetres per puppet unit.
    pub fn mm_per_unit(&self) -> f64 {
        self.puppet.units.mm_per_unit()
    }
}

/// Reads, attaches and aligns a shot, on the frames `opts` asks for.
pub fn prepare(inputs: &ShotInputs, opts: &ShotOptions, stage: Stage) -> Result<PreparedShot> {
    let mut prep = read_shot(inputs, opts, stage)?;
    prep.shape_align(inputs, opts)?;
    if let Some(range) = &opts.frames {
        prep.track = prep.track.select(&range.time_codes());
        prep.provenance = prep
            .provenance
            .with(|s| s.frames = Some(range.text.clone()));
    }
    warn_on_empty_frames(&prep.track);
    Ok(prep)
}

fn warn_on_empty_frames(track: &AlignedTrack) {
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
}

/// Reads the puppet, neutral markers and track and attaches them: every
/// frame of the shot, before shape alignment. `opts.frames` is only checked.
pub fn read_shot(inputs: &ShotInputs, opts: &ShotOptions, stage: Stage) -> Result<PreparedShot> {
    let puppet = read_puppet(&inputs.puppet)?;
    let neutral = read_neutral_markers(&inputs.markers)?;
    let markers = MarkerSet::attach(&puppet, &neutral)?;
    let marker_puppet = markers.restrict(&puppet);
    let raw = capture::read_track(&inputs.shot)?;
    let track = raw.align_to(&markers, puppet.units, opts.ignore_unknown_markers)?;
    if let Some(range) = &opts.frames {
        let missing = range.missing_from(&track.frames);
        if !missing.is_empty() {
            bail!(
                "{}: frame range {:?} asks for {} frame(s) the shot does not have (e.g. {}); the shot has frames {}-{}",
                inputs.shot.display(),
                range.text,
                missing.len(),
                missing[0],
                track.frames[0],
                track.frames[track.frames.len() - 1]
            );
        }
    }
    let provenance = Provenance::new(stage)
        .input(Role::Puppet, &inputs.puppet, &puppet.content_hash)
        .input(Role::Markers, &inputs.markers, &neutral.content_hash)
        .input(Role::Shot, &inputs.shot, &raw.content_hash);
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
    pub fn shape_align(&mut self, inputs: &ShotInputs, opts: &ShotOptions) -> Result<()> {
        let anchors = shot_anchors(opts, &self.puppet)?;
        let width_mm = opts.anchor_width_mm();
        if !anchors.is_empty() {
            let width = width_mm / self.mm_per_unit();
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
            provenance = provenance.with(|s| s.neutral_frame = Some(f));
        }
        if let Some(a) = &opts.anchors {
            provenance = provenance
                .input(Role::Anchors, a, &provenance::file_hash(a)?)
                .with(|s| s.anchor_width_mm = Some(width_mm));
        }
        self.provenance = provenance;
        Ok(())
    }
}

/// The alignment a solve layer recorded (its anchor layer or neutral frame,
/// and the anchor width), for a later stage that must align the shot the same
/// way (fine-tuning, reports). None when the layer recorded no alignment.
pub fn recorded_alignment(layer: &Path) -> Result<Option<ShotOptions>> {
    let Some(rec) = provenance::read_recorded(layer)? else {
        return Ok(None);
    };
    let settings = rec.settings();
    if let Some(a) = rec.input(&Role::Anchors) {
        if !a.path.exists() {
            bail!(
                "{}: solved with anchors {}, which no longer exists; give --anchors or --neutral-frame",
                layer.display(),
                a.path.display()
            );
        }
        if provenance::file_hash(&a.path)? != a.sha256 {
            log::warn!(
                "{}: its anchor layer {} changed since it was solved; aligning with the anchors as they are now",
                layer.display(),
                a.path.display()
            );
        }
        return Ok(Some(ShotOptions {
            anchors: Some(a.path.clone()),
            anchor_width_mm: settings.anchor_width_mm,
            ..Default::default()
        }));
    }
    Ok(settings.neutral_frame.map(|f| ShotOptions {
        neutral_frame: Some(f),
        ..Default::default()
    }))
}

/// The anchors a solve aligns on: the neutral-frame shorthand or an anchor layer.
fn shot_anchors(opts: &ShotOptions, puppet: &Puppet) -> Result<Vec<Anchor>> {
    match (&opts.anchors, opts.neutral_frame) {
        (Some(a), Some(_)) => bail!(
            "--neutral-frame and --anchors {} both given: put the neutral frame into the anchor layer (`fdls anchor add --neutral`) instead",
            a.display()
        ),
        (Some(a), None) => {
            let set = AnchorSet::read(a)?;
            if set.anchors.is_empty() {
                bail!("{}: the anchor layer has no anchors", a.display());
            }
            set.resolve(&puppet.channel_names(), a)
        }
        (None, Some(f)) => Ok(vec![Anchor::neutral(f, puppet.channels.len())]),
        (None, None) => Ok(Vec::new()),
    }
}
