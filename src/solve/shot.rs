//! A shot made ready to solve: the puppet, its neutral markers attached to
//! it, and the shot's track matched to them by name, in the puppet's units,
//! stabilised when it is a world-space capture, shape-aligned with the
//! capture day's calibration take and the anchor poses (paper §4.4.2), on
//! the frames asked for. Every stage after it (the solves, fine-tuning, the QC report, the
//! noise estimate) starts from a [`PreparedShot`].

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

use super::align;
use super::stabilise::{self, HeadMotion, HeadStabiliser};
use crate::base::frames::FrameRange;
use crate::base::names::{listed, NamePatterns};
use crate::base::units::UpAxis;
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

/// A calibration take's neutral further than this (mm RMS) from the puppet's
/// is not in head space: no mask slips by 3 cm.
pub const MAX_CALIBRATION_OFFSET_MM: f64 = 30.0;

impl ShotInputs {
    /// The files.
    pub fn files(&self) -> Vec<&Path> {
        vec![&self.puppet, &self.markers, &self.shot]
    }
}

/// Default kernel width of local anchors (see `solve::align`).
pub const DEFAULT_ANCHOR_WIDTH_MM: f64 = 4.0;

/// How far either side of an anchor frame (ms) the pose it holds is averaged
/// (`solve::align::held_pose`): otherwise that one frame's jitter is taken
/// off every frame. On sh060 0.2 s took the learned solve's weight error
/// 0.0356 -> 0.0258, the 13 validation variants' 0.0308 -> 0.0264 and the
/// six held out 0.0311 -> 0.0258; 0.4 s gained no more and cost sh040's
/// blinks; 0.1 s gave most of it.
pub const DEFAULT_ANCHOR_HOLD_MS: f64 = 200.0;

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
    /// How far either side of an anchor frame its held pose is averaged,
    /// ms; 0: the anchor frame alone. None: [`DEFAULT_ANCHOR_HOLD_MS`].
    pub anchor_hold_ms: Option<f64>,
    /// Skip track markers the neutral set does not name instead of failing.
    pub ignore_unknown_markers: bool,
    /// Markers left out of the whole shot (`--exclude-markers`): read as
    /// occluded on every frame.
    pub exclude_markers: Option<NamePatterns>,
    /// Rigid head stabilisation of a world-space track (`--stabilise`).
    pub stabilise: Option<Stabilise>,
    /// The capture day's neutral take (`--calibration`): the global anchor.
    pub calibration: Option<Calibration>,
    /// The up axis of a C3D, TRC or Alembic track (`--shot-up-axis`).
    pub shot_up_axis: Option<UpAxis>,
    /// Residual, mm, beyond which a marker is a tracking glitch on its frame
    /// and left out of it (`--glitch-mm`; 0: off). None:
    /// [`glitches::DEFAULT_GLITCH_MM`](super::glitches::DEFAULT_GLITCH_MM).
    pub glitch_mm: Option<f64>,
}

/// Rigid head stabilisation of a world-space track.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Stabilise {
    /// The markers that carry the head; None: chosen from the puppet.
    pub rigid_markers: Option<NamePatterns>,
}

impl Stabilise {
    /// The provenance setting: the patterns, or `auto`.
    pub fn setting(&self) -> String {
        match &self.rigid_markers {
            Some(p) => p.patterns().join(","),
            None => "auto".into(),
        }
    }

    /// The stabilisation a provenance setting records.
    pub fn from_setting(text: &str) -> Stabilise {
        Stabilise {
            rigid_markers: (text != "auto").then(|| NamePatterns::parse(text)),
        }
    }
}

/// A neutral calibration take from the shot's capture day, in any track format.
#[derive(Debug, Clone)]
pub struct Calibration {
    /// The take.
    pub take: PathBuf,
    /// Its frames to use; None: all.
    pub frames: Option<FrameRange>,
}

impl ShotOptions {
    /// The anchor kernel width in millimetres.
    pub fn anchor_width_mm(&self) -> f64 {
        self.anchor_width_mm.unwrap_or(DEFAULT_ANCHOR_WIDTH_MM)
    }

    /// How far either side of an anchor frame its pose is averaged, ms.
    pub fn anchor_hold_ms(&self) -> f64 {
        self.anchor_hold_ms.unwrap_or(DEFAULT_ANCHOR_HOLD_MS)
    }

    /// These options with the tracking-glitch threshold `--glitch-mm` gave
    /// (None: as they are), refused where it is no such threshold.
    pub fn with_glitch_mm(mut self, mm: Option<f64>) -> Result<ShotOptions> {
        if let Some(mm) = mm {
            super::settings::Setting::GlitchMm.check("--glitch-mm", mm)?;
            self.glitch_mm = Some(mm);
        }
        Ok(self)
    }

    /// The tracking-glitch threshold, mm (0: off).
    pub fn glitch_mm(&self) -> f64 {
        self.glitch_mm.unwrap_or(super::glitches::DEFAULT_GLITCH_MM)
    }

    /// The files the options read: the anchor layer and the calibration take.
    pub fn input_files(&self) -> Vec<&Path> {
        let mut v: Vec<&Path> = self.anchors.iter().map(|p| p.as_path()).collect();
        v.extend(self.calibration.iter().map(|c| c.take.as_path()));
        v
    }

    /// The alignment in words, for logs.
    pub fn describe_alignment(&self) -> String {
        let base = match (&self.anchors, self.neutral_frame) {
            (Some(a), _) => format!("anchors {}", a.display()),
            (None, Some(f)) => format!("neutral frame {f}"),
            _ if self.calibration.is_none() => "no alignment".into(),
            _ => String::new(),
        };
        let mut parts: Vec<String> = Vec::new();
        if let Some(s) = &self.stabilise {
            parts.push(format!("stabilised ({} rigid markers)", s.setting()));
        }
        if let Some(c) = &self.calibration {
            parts.push(format!("calibration take {}", c.take.display()));
        }
        if let Some(p) = &self.exclude_markers {
            parts.push(format!("markers {p} left out"));
        }
        if !base.is_empty() {
            parts.push(base);
        }
        parts.join(", ")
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
    /// With stabilisation: each frame's transform into head space.
    pub head_motion: Option<HeadMotion>,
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

    /// Refuses a layer made from another shot than this one (see
    /// [`provenance::check_made_from_shot`]).
    pub fn check_made_from_this_shot(&self, layer: &Path) -> Result<()> {
        match self.provenance.input_of(&Role::Shot) {
            Some(shot) => provenance::check_made_from_shot(layer, &shot.path, &shot.sha256),
            None => Ok(()),
        }
    }

    /// The shot read by [`read_shot`], shape-aligned and cut to `opts.frames`:
    /// the second half of [`prepare`], for callers that check the read shot first.
    pub fn aligned(mut self, inputs: &ShotInputs, opts: &ShotOptions) -> Result<PreparedShot> {
        self.shape_align(inputs, opts)?;
        if let Some(range) = &opts.frames {
            self.keep_range(range);
        }
        warn_on_empty_frames(&self.track);
        Ok(self)
    }

    /// Millimetres per puppet unit.
    pub fn mm_per_unit(&self) -> f64 {
        self.puppet.units.mm_per_unit()
    }

    /// Keeps the frames of `range` (checked by [`read_shot`]), recorded in the provenance.
    pub fn keep_range(&mut self, range: &FrameRange) {
        let idx: Vec<usize> = range
            .time_codes()
            .iter()
            .filter_map(|&f| self.track.frame_index(f))
            .collect();
        self.keep_frames(&idx);
        self.provenance = self
            .provenance
            .clone()
            .with(|s| s.frames = Some(range.text.clone()));
    }

    /// The head stabiliser of `stab` on this shot's puppet and markers.
    pub fn head_stabiliser(&self, stab: &Stabilise) -> Result<HeadStabiliser> {
        HeadStabiliser::new(
            &self.marker_puppet,
            &self.markers.names,
            stab.rigid_markers.as_ref(),
            self.mm_per_unit(),
        )
    }

    /// Keeps the track's (and head motion's) frames at indices `idx`.
    pub fn keep_frames(&mut self, idx: &[usize]) {
        self.track = self.track.select_indices(idx);
        if let Some(h) = &mut self.head_motion {
            *h = idx.iter().map(|&i| h[i]).collect();
        }
    }
}

/// Reads, attaches and aligns a shot, on the frames `opts` asks for.
pub fn prepare(inputs: &ShotInputs, opts: &ShotOptions, stage: Stage) -> Result<PreparedShot> {
    read_shot(inputs, opts, stage)?.aligned(inputs, opts)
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
/// frame of the shot, stabilised if asked, before shape alignment.
/// `opts.frames` is only checked.
pub fn read_shot(inputs: &ShotInputs, opts: &ShotOptions, stage: Stage) -> Result<PreparedShot> {
    // The shot is read while the rig is: neither needs the other.
    let (raw, rig) = crate::base::error::alongside(
        (&inputs.shot, "reading the shot"),
        || capture::read_track_as(&inputs.shot, opts.shot_up_axis),
        || -> Result<_> {
            let puppet = read_puppet(&inputs.puppet)?;
            let neutral = read_neutral_markers(&inputs.markers)?;
            let markers = MarkerSet::attach(&puppet, &neutral)?;
            Ok((puppet, neutral, markers))
        },
    );
    let (puppet, neutral, markers) = rig?;
    let raw = raw?;
    let marker_puppet = markers.restrict(&puppet);
    let mut track = raw.align_to(&markers, puppet.units, opts.ignore_unknown_markers)?;
    if let Some(p) = &opts.exclude_markers {
        exclude_markers(&mut track, &markers.names, p).with_context(|| {
            format!(
                "--exclude-markers {:?} with the neutral markers of {}",
                p.to_string(),
                inputs.markers.display()
            )
        })?;
    }
    let head_motion = stabilise_track(
        &mut track,
        (&marker_puppet, &markers.names),
        opts,
        raw.time_codes_per_second,
        puppet.units.mm_per_unit(),
    )
    .with_context(|| format!("{}: stabilisation", inputs.shot.display()))?;
    if head_motion.is_none() {
        warn_if_moving(
            &track,
            (&marker_puppet, &markers.names),
            puppet.units.mm_per_unit(),
            &inputs.shot,
        );
    }
    if let Some(range) = &opts.frames {
        check_range(range, &track, &inputs.shot)?;
    }
    let provenance = Provenance::new(stage)
        .input(Role::Puppet, &inputs.puppet, &puppet.content_hash)
        .input(Role::Markers, &inputs.markers, &neutral.content_hash)
        .input(Role::Shot, &inputs.shot, &raw.content_hash)
        .with(|s| {
            s.stabilise = opts.stabilise.as_ref().map(Stabilise::setting);
            s.shot_up_axis = opts.shot_up_axis.map(|a| a.token().to_string());
            s.exclude_markers = opts.exclude_markers.as_ref().map(|p| p.to_string());
        });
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
        head_motion,
    })
}

/// Removes the markers `patterns` names from every frame of `track`: a
/// marker painted or tracked badly on a shot is left out of it, as if
/// occluded throughout (the learned solve's networks see it filled from the
/// puppet; every fit ignores it). Logs which.
fn exclude_markers(
    track: &mut AlignedTrack,
    names: &[String],
    patterns: &NamePatterns,
) -> Result<()> {
    let excluded = patterns.select(names, "marker")?;
    if excluded.len() == names.len() {
        bail!("it leaves no marker to solve on");
    }
    for row in &mut track.x {
        for &m in &excluded {
            row[m] = None;
        }
    }
    log::info!(
        "{} marker(s) left out of the shot: {}",
        excluded.len(),
        listed(names, &excluded)
    );
    Ok(())
}

/// The stabiliser `opts` asks for (its rigid markers, or the puppet's).
fn stabiliser(
    (marker_puppet, names): (&Puppet, &[String]),
    stab: &Stabilise,
    mm: f64,
) -> Result<HeadStabiliser> {
    HeadStabiliser::new(marker_puppet, names, stab.rigid_markers.as_ref(), mm)
}

/// With `--stabilise`: the track moved into head space, frame by frame; its
/// transforms returned for the stage's head motion.
fn stabilise_track(
    track: &mut AlignedTrack,
    rig: (&Puppet, &[String]),
    opts: &ShotOptions,
    fps: f64,
    mm: f64,
) -> Result<Option<HeadMotion>> {
    let Some(stab) = &opts.stabilise else {
        return Ok(None);
    };
    let s = stabiliser(rig, stab, mm)?;
    log::info!(
        "stabilising on {} rigid markers: {}",
        s.rigid.len(),
        s.rigid_names(rig.1).join(", ")
    );
    let motion = s.fit(rig.0, track, fps);
    *track = stabilise::apply(track, &motion);
    Ok(Some(motion))
}

/// A track that plainly moves rigidly (a world-space capture) solved without
/// `--stabilise` reads head motion as expression: say so.
fn warn_if_moving(track: &AlignedTrack, rig: (&Puppet, &[String]), mm: f64, file: &Path) {
    let Ok(s) = stabiliser(rig, &Stabilise::default(), mm) else {
        return;
    };
    let (deg, dist) = s.movement(rig.0, track);
    if deg > 2.0 || dist * mm > 5.0 {
        log::warn!(
            "{}: the head moves rigidly by up to {deg:.1}° and {:.1} mm: a world-space capture? Pass --stabilise",
            file.display(),
            dist * mm
        );
    }
}

impl PreparedShot {
    /// Shape alignment (Eq. 5) with the calibration take and the anchors
    /// `opts` names, on every frame of the track, recorded in the provenance.
    pub fn shape_align(&mut self, inputs: &ShotInputs, opts: &ShotOptions) -> Result<()> {
        let anchors = shot_anchors(opts, &self.puppet)?;
        for a in anchors
            .iter()
            .filter(|a| a.weights.iter().all(|&w| w == 0.0))
        {
            self.warn_if_not_neutral(a.frame, opts.neutral_frame.is_some(), &inputs.shot);
        }
        let width_mm = opts.anchor_width_mm();
        let mut provenance = self.provenance.clone();
        let global = match &opts.calibration {
            Some(c) => {
                let (d, hash) = self
                    .calibration_offsets(c, opts)
                    .with_context(|| format!("calibration take {}", c.take.display()))?;
                provenance = provenance
                    .input(Role::Calibration, &c.take, &hash)
                    .with(|s| s.calibration_frames = c.frames.as_ref().map(|r| r.text.clone()));
                Some(d)
            }
            None => None,
        };
        if !anchors.is_empty() || global.is_some() {
            let width = width_mm / self.mm_per_unit();
            self.track = align::align(
                &self.track,
                &self.marker_puppet,
                (global.as_deref(), &anchors),
                &self.markers.names,
                width,
                (opts.anchor_hold_ms() / 1000.0 * self.meta.time_codes_per_second).round() as usize,
            )
            .with_context(|| format!("{}: shape alignment", inputs.shot.display()))?;
        }
        if let Some(f) = opts.neutral_frame {
            provenance = provenance.with(|s| s.neutral_frame = Some(f));
        }
        if let Some(a) = &opts.anchors {
            provenance = provenance
                .input(Role::Anchors, a, &provenance::file_hash(a)?)
                .with(|s| s.anchor_width_mm = Some(width_mm));
        }
        if !anchors.is_empty() {
            let hold = opts.anchor_hold_ms();
            provenance = provenance.with(|s| s.anchor_hold_ms = Some(hold));
        }
        self.provenance = provenance;
        Ok(())
    }

    /// A neutral anchor at a frame plainly farther from the puppet's neutral
    /// than the shot's closest frame: every frame would be solved off it, so
    /// say so and name the closest (`--neutral-frame` where `flag`).
    fn warn_if_not_neutral(&self, frame: f64, flag: bool, shot: &Path) {
        let Some(c) = align::neutral_check(&self.track, &self.marker_puppet.rest, frame) else {
            return;
        };
        let mm = self.mm_per_unit();
        let (d, closest) = (c.distance * mm, c.closest * mm);
        if d - closest > align::NEUTRAL_EXCESS_MM {
            let which = if flag {
                format!("--neutral-frame {frame}")
            } else {
                format!("the neutral anchor at frame {frame}")
            };
            log::warn!(
                "{}: {which} does not look neutral: its markers are {d:.2} mm RMS from the puppet's neutral after a rigid fit, frame {}'s {closest:.2} mm. Every frame is solved relative to it: check it (frame {} is the shot's closest to neutral)",
                shot.display(),
                c.closest_frame,
                c.closest_frame
            );
        }
    }

    /// The calibration take's robust mean, stabilised like the shot, as
    /// offsets from the puppet's neutral; and the take's content hash.
    fn calibration_offsets(
        &self,
        c: &Calibration,
        opts: &ShotOptions,
    ) -> Result<(Vec<[f64; 3]>, String)> {
        let raw = capture::read_track_as(&c.take, opts.shot_up_axis)?;
        let mut take = raw.align_to(
            &self.markers,
            self.puppet.units,
            opts.ignore_unknown_markers,
        )?;
        if let Some(range) = &c.frames {
            let missing = range.missing_from(&take.frames);
            if !missing.is_empty() {
                bail!(
                    "--calibration-frames {:?} asks for frame {} that the take does not have (frames {}-{})",
                    range.text,
                    missing[0],
                    take.frames[0],
                    take.frames[take.frames.len() - 1]
                );
            }
            let unseen_in_take = take.never_seen();
            take = take.select(&range.time_codes());
            let unseen: Vec<&str> = take
                .never_seen()
                .into_iter()
                .filter(|m| !unseen_in_take.contains(m))
                .map(|m| self.markers.names[m].as_str())
                .collect();
            if !unseen.is_empty() {
                log::warn!(
                    "{}: {} marker(s) never seen in --calibration-frames {:?} take their neighbours' offset: {}",
                    c.take.display(),
                    unseen.len(),
                    range.text,
                    unseen.join(", ")
                );
            }
        }
        let mm = self.mm_per_unit();
        let rig = (&self.marker_puppet, self.markers.names.as_slice());
        if stabilise_track(&mut take, rig, opts, raw.time_codes_per_second, mm)?.is_none() {
            warn_if_moving(&take, rig, mm, &c.take);
        }
        let huber = stabilise::RIGID_HUBER_MM / mm;
        let mean: Vec<Option<[f64; 3]>> = (0..self.markers.len())
            .map(|m| {
                let seen: Vec<[f64; 3]> = take.x.iter().filter_map(|row| row[m]).collect();
                stabilise::robust_mean(&seen, huber)
            })
            .collect();
        // A marker the take never shows (warned of as it was read, or just
        // above) takes its neighbours' offset.
        let d = align::neutral_offsets(&mean, &self.marker_puppet)?;
        let rms = (d
            .iter()
            .map(|v| v.iter().map(|c| c * c).sum::<f64>())
            .sum::<f64>()
            / d.len().max(1) as f64)
            .sqrt()
            * mm;
        if rms > MAX_CALIBRATION_OFFSET_MM {
            bail!(
                "its neutral lies {rms:.0} mm (RMS) from the puppet's: not in the puppet's head space. A world-space take needs --stabilise (the shot and the take are stabilised alike), or `fdls track stabilise` on both"
            );
        }
        Ok((d, raw.content_hash))
    }
}

/// The alignment a solve layer recorded (its stabilisation, calibration
/// take, anchor layer or neutral frame, and the anchor width), for a later
/// stage that must align the shot the same way (fine-tuning, reports). None
/// when the layer recorded no alignment.
pub fn recorded_alignment(layer: &Path) -> Result<Option<ShotOptions>> {
    let Some(rec) = provenance::read_recorded(layer)? else {
        return Ok(None);
    };
    let settings = rec.settings();
    let existing = |role: Role, what: &str| -> Result<Option<PathBuf>> {
        let Some(a) = rec.input(&role) else {
            return Ok(None);
        };
        if !a.path.exists() {
            bail!(
                "{}: solved with {what} {}, which no longer exists; give the alignment again (--anchors, --calibration or --neutral-frame)",
                layer.display(),
                a.path.display()
            );
        }
        if provenance::file_hash(&a.path)? != a.sha256 {
            log::warn!(
                "{}: its {what} {} changed since it was solved; aligning with it as it is now",
                layer.display(),
                a.path.display()
            );
        }
        Ok(Some(a.path.clone()))
    };
    let anchors = existing(Role::Anchors, "anchor layer")?;
    let calibration = match existing(Role::Calibration, "calibration take")? {
        Some(take) => Some(Calibration {
            take,
            frames: settings
                .calibration_frames
                .as_deref()
                .map(crate::base::frames::parse)
                .transpose()
                .with_context(|| format!("{}: its calibrationFrames", layer.display()))?,
        }),
        None => None,
    };
    let opts = ShotOptions {
        anchor_width_mm: anchors.as_ref().and(settings.anchor_width_mm),
        // A layer from before anchors averaged their hold was aligned on the
        // anchor frame alone.
        anchor_hold_ms: Some(settings.anchor_hold_ms.unwrap_or(0.0)),
        neutral_frame: if anchors.is_some() {
            None
        } else {
            settings.neutral_frame
        },
        anchors,
        calibration,
        stabilise: settings.stabilise.as_deref().map(Stabilise::from_setting),
        exclude_markers: settings.exclude_markers.as_deref().map(NamePatterns::parse),
        shot_up_axis: match settings.shot_up_axis.as_deref() {
            Some("Y") => Some(UpAxis::Y),
            Some("Z") => Some(UpAxis::Z),
            _ => None,
        },
        glitch_mm: settings.glitch_mm,
        ..Default::default()
    };
    let any = opts.anchors.is_some()
        || opts.neutral_frame.is_some()
        || opts.calibration.is_some()
        || opts.stabilise.is_some()
        || opts.exclude_markers.is_some()
        || opts.shot_up_axis.is_some()
        || opts.glitch_mm.is_some();
    Ok(any.then_some(opts))
}

/// The anchors a solve aligns on: the neutral-frame shorthand or an anchor layer.
fn shot_anchors(opts: &ShotOptions, puppet: &Puppet) -> Result<Vec<Anchor>> {
    if let (Some(c), Some(f)) = (&opts.calibration, opts.neutral_frame) {
        bail!(
            "--calibration {} and --neutral-frame {f} both given: the calibration take is the shot's neutral; drop --neutral-frame",
            c.take.display()
        );
    }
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

/// That every frame `range` asks for is in `track`, the shot read from `shot`.
pub fn check_range(range: &FrameRange, track: &AlignedTrack, shot: &Path) -> Result<()> {
    let missing = range.missing_from(&track.frames);
    let Some(first_missing) = missing.first() else {
        return Ok(());
    };
    let has = match (track.frames.first(), track.frames.last()) {
        (Some(first), Some(last)) => format!("frames {first}-{last}"),
        _ => "no frames".to_string(),
    };
    bail!(
        "{}: frame range {:?} asks for {} frame(s) the shot does not have (e.g. {first_missing}); the shot has {has}",
        shot.display(),
        range.text,
        missing.len(),
    );
}
