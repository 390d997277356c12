//! The sequence manifest (`SEQ.toml`, format version 1): everything a farm
//! job needs to train once and solve every shot of a sequence. Relative paths
//! are relative to the manifest's folder; [`Sequence::read`] makes them
//! absolute so a job runs from any working directory.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::Deserialize;

use crate::base::frames::FrameRange;
use crate::solve::glitches::DEFAULT_GLITCH_MM;
use crate::solve::priors::PriorsSpec;
use crate::solve::refine::{
    ChannelPrior, DEFAULT_MARKER_ERROR_MM, DEFAULT_PRIOR_ALPHA, DEFAULT_SMOOTH_MS,
};
use crate::solve::settings::Setting;
use crate::solve::shot::{DEFAULT_ANCHOR_HOLD_MS, DEFAULT_ANCHOR_WIDTH_MM};
use crate::solve::temporal::ChannelSmoothing;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
/// How a sequence is solved.
pub enum SolveMethod {
    /// The learned solve (a Train step first).
    Learned,
    /// The matching solve.
    Qp,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
/// One shot of a sequence.
pub struct ShotEntry {
    /// Letters, digits, `_`, `-`, `.`: a file name, an OpenCue NMTOKEN and
    /// (sanitised) an OpenJD identifier.
    pub name: String,
    /// The marker track (USD or Alembic).
    pub markers: PathBuf,
    /// Frames to solve (OpenJD range expression); default: every frame of the track.
    #[serde(default, deserialize_with = "frame_range")]
    pub frames: Option<FrameRange>,
    /// The frame to align on (or `anchors`).
    pub neutral_frame: Option<f64>,
    /// An anchor layer (`fdls anchor add`).
    pub anchors: Option<PathBuf>,
    /// A jaw edit layer for the jaw-conditioned solve.
    pub jaw: Option<PathBuf>,
    /// The capture day (a `[day.NAME]` table) whose calibration take and
    /// stabilisation the shot takes.
    pub day: Option<String>,
    /// The capture day's neutral calibration take (or the day's).
    pub calibration: Option<PathBuf>,
    /// Frames of the calibration take to use.
    #[serde(default, deserialize_with = "frame_range")]
    pub calibration_frames: Option<FrameRange>,
    /// A world-space capture: stabilise it rigidly (or the day says so).
    #[serde(default)]
    pub stabilise: bool,
    /// The markers that carry the head (names and globs); default: the puppet's choice.
    pub rigid_markers: Option<String>,
    /// Markers (names and globs) left out of the shot (or the day's).
    pub exclude_markers: Option<String>,
    /// Up axis of a C3D, TRC or Alembic track: "Y" or "Z".
    pub shot_up_axis: Option<String>,
    /// How far either side of an anchor frame its held pose is averaged, ms
    /// (over `[solve]`'s): 0 for a shot whose performance starts at once.
    /// The same as `[shot.solve]`'s `anchor_hold_ms`, into which
    /// [`Sequence::read`] moves it.
    pub anchor_hold_ms: Option<f64>,
    /// This shot's own solve settings (`[shot.solve]`, the keys of
    /// `[solve]`), over `[solve]`'s: [`Sequence::solve_for`].
    #[serde(default)]
    pub solve: SolveSettings,
}

#[derive(Debug, Clone, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
/// `[solve]`: settings of every shot's solve, each the `fdls solve` flag of
/// the same name (`smooth_ms` is `--smooth-ms`); a key left out is that
/// flag's default. A shot's `[shot.solve]` takes the same keys, over these
/// for that shot. A nightly re-solves the shots whose layer was solved with
/// other settings.
pub struct SolveSettings {
    /// The temporal term's time scale, ms (learned).
    pub smooth_ms: Option<f64>,
    /// The prior weight α around the networks' output (learned).
    pub prior_weight: Option<f64>,
    /// The marker error expected beyond jitter, mm (learned).
    pub marker_error_mm: Option<f64>,
    /// The refinement's sparsity (L1) weight (learned).
    pub sparsity: Option<f64>,
    /// Channels whose prior weight is a multiple of α, read as
    /// `--channel-prior` reads it (learned; left out: the blinks, stronger).
    #[serde(default, deserialize_with = "channel_prior")]
    pub channel_prior: Option<ChannelPrior>,
    /// Channels smoothed on another time scale, read as `--channel-smooth`
    /// reads it (learned; left out: the blinks, on a shorter one).
    #[serde(default, deserialize_with = "channel_smooth")]
    pub channel_smooth: Option<ChannelSmoothing>,
    /// Re-stabilise the track against the solved pose; false is
    /// `--no-restabilise` (learned).
    pub restabilise: Option<bool>,
    /// How far either side of an anchor frame its held pose is averaged, ms.
    pub anchor_hold_ms: Option<f64>,
    /// Kernel width of local anchors, mm.
    pub anchor_width_mm: Option<f64>,
    /// The tracking-glitch threshold, mm (`--glitch-mm`; 0: off; both methods).
    pub glitch_mm: Option<f64>,
    /// The matching solve's priors file (`--priors`; `solve::priors`).
    pub priors: Option<PathBuf>,
    /// Its priors, read once by [`Sequence::read`].
    #[serde(skip)]
    pub priors_spec: Option<PriorsSpec>,
}

impl SolveSettings {
    /// These settings over `base`'s: each key this table sets, else `base`'s.
    pub fn over(&self, base: &SolveSettings) -> SolveSettings {
        let (priors, priors_spec) = match &self.priors {
            Some(_) => (self.priors.clone(), self.priors_spec.clone()),
            None => (base.priors.clone(), base.priors_spec.clone()),
        };
        SolveSettings {
            smooth_ms: self.smooth_ms.or(base.smooth_ms),
            prior_weight: self.prior_weight.or(base.prior_weight),
            marker_error_mm: self.marker_error_mm.or(base.marker_error_mm),
            sparsity: self.sparsity.or(base.sparsity),
            channel_prior: self.channel_prior.clone().or(base.channel_prior.clone()),
            channel_smooth: self.channel_smooth.clone().or(base.channel_smooth.clone()),
            restabilise: self.restabilise.or(base.restabilise),
            anchor_hold_ms: self.anchor_hold_ms.or(base.anchor_hold_ms),
            anchor_width_mm: self.anchor_width_mm.or(base.anchor_width_mm),
            glitch_mm: self.glitch_mm.or(base.glitch_mm),
            priors,
            priors_spec,
        }
    }

    /// How far either side of an anchor frame its held pose is averaged, ms.
    pub fn anchor_hold_ms(&self) -> f64 {
        self.anchor_hold_ms.unwrap_or(DEFAULT_ANCHOR_HOLD_MS)
    }

    /// The kernel width of local anchors, mm.
    pub fn anchor_width_mm(&self) -> f64 {
        self.anchor_width_mm.unwrap_or(DEFAULT_ANCHOR_WIDTH_MM)
    }

    /// The tracking-glitch threshold, mm (0: off).
    pub fn glitch_mm(&self) -> f64 {
        self.glitch_mm.unwrap_or(DEFAULT_GLITCH_MM)
    }

    /// The learned solve's temporal time scale, ms.
    pub fn smooth_ms(&self) -> f64 {
        self.smooth_ms.unwrap_or(DEFAULT_SMOOTH_MS)
    }

    /// The learned solve's prior weight α.
    pub fn prior_weight(&self) -> f64 {
        self.prior_weight.unwrap_or(DEFAULT_PRIOR_ALPHA)
    }

    /// The learned solve's expected marker error beyond jitter, mm.
    pub fn marker_error_mm(&self) -> f64 {
        self.marker_error_mm.unwrap_or(DEFAULT_MARKER_ERROR_MM)
    }

    /// Refuses a combination of settings `fdls solve` would refuse: a
    /// shot's own table and `[solve]` merged ([`Self::over`]).
    fn check_combined(&self) -> Result<()> {
        match &self.channel_smooth {
            Some(c) => c.check_applies(self.smooth_ms(), ("channel_smooth", "smooth_ms = 0")),
            None => Ok(()),
        }
    }

    /// Refuses values `fdls solve` would refuse, and the learned solve's
    /// settings on a matching solve (whose flags they are not); reads the
    /// priors file. `table` names the table in messages.
    fn check(&mut self, method: SolveMethod, table: &str) -> Result<()> {
        let learned = [
            ("smooth_ms", self.smooth_ms.is_some()),
            ("prior_weight", self.prior_weight.is_some()),
            ("marker_error_mm", self.marker_error_mm.is_some()),
            ("sparsity", self.sparsity.is_some()),
            ("channel_prior", self.channel_prior.is_some()),
            ("channel_smooth", self.channel_smooth.is_some()),
            ("restabilise", self.restabilise.is_some()),
        ];
        if method == SolveMethod::Qp {
            if let Some((key, _)) = learned.iter().find(|(_, set)| *set) {
                bail!("{table} {key} is a setting of the learned solve; this sequence has method = \"qp\"");
            }
        }
        if method == SolveMethod::Learned && self.priors.is_some() {
            bail!("{table} priors is a setting of the matching solve; this sequence has method = \"learned\"");
        }
        self.priors_spec = self.priors.as_deref().map(PriorsSpec::read).transpose()?;
        for (key, setting, value) in [
            ("smooth_ms", Setting::SmoothMs, self.smooth_ms),
            ("prior_weight", Setting::PriorWeight, self.prior_weight),
            (
                "marker_error_mm",
                Setting::MarkerErrorMm,
                self.marker_error_mm,
            ),
            ("sparsity", Setting::Sparsity, self.sparsity),
            ("anchor_hold_ms", Setting::AnchorHoldMs, self.anchor_hold_ms),
            (
                "anchor_width_mm",
                Setting::AnchorWidthMm,
                self.anchor_width_mm,
            ),
            ("glitch_mm", Setting::GlitchMm, self.glitch_mm),
        ] {
            if let Some(v) = value {
                setting.check(&format!("{table} {key}"), v)?;
            }
        }
        Ok(())
    }

    /// The priors file's priors as a matching solve's layer records them
    /// (None: no priors, or a file that sets none).
    pub fn priors_described(&self) -> Option<String> {
        let spec = self.priors_spec.as_ref()?;
        (!spec.is_empty()).then(|| spec.describe())
    }
}

/// Checks a shot's own solve settings (`[shot.solve]`, into which its
/// `anchor_hold_ms` moves) and the settings they make over `base`'s.
fn shot_solve_settings(
    shot: &mut ShotEntry,
    method: SolveMethod,
    base: &SolveSettings,
) -> Result<()> {
    if let Some(h) = shot.anchor_hold_ms {
        if shot.solve.anchor_hold_ms.is_some() {
            bail!("anchor_hold_ms is given twice, in the shot and in its [shot.solve]");
        }
        Setting::AnchorHoldMs.check("anchor_hold_ms", h)?;
        shot.solve.anchor_hold_ms = Some(h);
    }
    shot.solve
        .check(method, "[shot.solve]")
        .and_then(|()| shot.solve.over(base).check_combined())
        .context("its solve settings")
}

/// A `[solve]` key's text, parsed as its `fdls solve` flag parses it (so a
/// bad one points at its line).
fn parsed<'de, D, T>(d: D, key: &str) -> Result<Option<T>, D::Error>
where
    D: serde::Deserializer<'de>,
    T: std::str::FromStr<Err = anyhow::Error>,
{
    let text = Option::<String>::deserialize(d)?;
    text.map(|t| {
        t.parse::<T>()
            .map_err(|e| serde::de::Error::custom(format!("{key} {t:?}: {e:#}")))
    })
    .transpose()
}

fn channel_prior<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<ChannelPrior>, D::Error> {
    parsed(d, "channel_prior")
}

fn channel_smooth<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> Result<Option<ChannelSmoothing>, D::Error> {
    parsed(d, "channel_smooth")
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
/// A capture day: what its shots share.
pub struct DayEntry {
    /// The day's neutral calibration take.
    pub calibration: Option<PathBuf>,
    /// Frames of the take to use.
    #[serde(default, deserialize_with = "frame_range")]
    pub calibration_frames: Option<FrameRange>,
    /// The day's shots are world-space captures: stabilise them.
    #[serde(default)]
    pub stabilise: bool,
    /// The markers that carry the head.
    pub rigid_markers: Option<String>,
    /// Markers (names and globs) painted or tracked badly that day, left
    /// out of its shots.
    pub exclude_markers: Option<String>,
    /// Up axis of the day's C3D, TRC or Alembic tracks.
    pub shot_up_axis: Option<String>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
/// A sequence manifest, paths made absolute.
pub struct Sequence {
    /// Manifest format version.
    pub version: u32,
    /// The sequence's name (letters, digits, `_ - .`).
    pub name: String,
    /// The puppet.
    pub puppet: PathBuf,
    /// Neutral markers.
    pub markers: PathBuf,
    #[serde(default)]
    /// ROMs to train on.
    pub roms: Vec<PathBuf>,
    /// Training config (TOML); default config when absent.
    pub config: Option<PathBuf>,
    #[serde(default = "default_seed")]
    /// The training seed.
    pub seed: u64,
    /// The model directory the Train step writes and the solves read.
    pub model: Option<PathBuf>,
    #[serde(default = "default_method")]
    /// Learned or matching.
    pub method: SolveMethod,
    /// Output root: `<output>/<shot>/<shot>.usda` and its chunks and report.
    pub output: PathBuf,
    #[serde(default = "default_chunk")]
    /// Frames per solve task (1-150).
    pub chunk_size: u32,
    #[serde(default)]
    /// Every shot's solve settings (`[solve]`).
    pub solve: SolveSettings,
    #[serde(default)]
    /// Capture days, by name.
    pub day: std::collections::BTreeMap<String, DayEntry>,
    #[serde(rename = "shot")]
    /// The shots.
    pub shots: Vec<ShotEntry>,
    /// The manifest file itself (set by `read`).
    #[serde(skip)]
    pub file: PathBuf,
}

fn frame_range<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<FrameRange>, D::Error> {
    let text = Option::<String>::deserialize(d)?;
    text.map(|t| {
        t.parse::<FrameRange>()
            .map_err(|e| serde::de::Error::custom(format!("frames {t:?}: {e}")))
    })
    .transpose()
}

fn default_seed() -> u64 {
    1
}
fn default_method() -> SolveMethod {
    SolveMethod::Learned
}
fn default_chunk() -> u32 {
    24
}

/// A shot's capture day's settings, where the shot does not give its own;
/// and the checks of its alignment and stabilisation settings.
fn take_day(
    shot: &mut ShotEntry,
    days: &std::collections::BTreeMap<String, DayEntry>,
) -> Result<()> {
    if let Some(name) = &shot.day {
        let day = days.get(name).with_context(|| {
            format!(
                "day {name:?} is not a [day.NAME] table (days: {})",
                days.keys().cloned().collect::<Vec<_>>().join(", ")
            )
        })?;
        if shot.calibration.is_none() {
            shot.calibration = day.calibration.clone();
            shot.calibration_frames = shot
                .calibration_frames
                .take()
                .or(day.calibration_frames.clone());
        }
        shot.stabilise |= day.stabilise;
        shot.rigid_markers = shot.rigid_markers.take().or(day.rigid_markers.clone());
        shot.exclude_markers = shot.exclude_markers.take().or(day.exclude_markers.clone());
        shot.shot_up_axis = shot.shot_up_axis.take().or(day.shot_up_axis.clone());
    }
    if shot.calibration.is_some() && shot.neutral_frame.is_some() {
        bail!("give calibration or neutral_frame, not both (the calibration take is the neutral)");
    }
    if shot.calibration_frames.is_some() && shot.calibration.is_none() {
        bail!("calibration_frames without a calibration take");
    }
    if shot.rigid_markers.is_some() && !shot.stabilise {
        bail!("rigid_markers needs stabilise = true");
    }
    if let Some(a) = &shot.shot_up_axis {
        if a != "Y" && a != "Z" {
            bail!("shot_up_axis {a:?} must be \"Y\" or \"Z\"");
        }
    }
    Ok(())
}

/// The manifest format this fdls reads.
pub const FORMAT_VERSION: u32 = 1;

/// Whether `name` is usable as a shot name (see [`ShotEntry::name`]).
pub fn valid_shot_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 64
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "_-.".contains(c))
}

impl Sequence {
    /// Reads and checks a manifest; relative paths are taken from its folder.
    pub fn read(path: &Path) -> Result<Sequence> {
        let f = path.display();
        let text = std::fs::read_to_string(path).with_context(|| format!("{f}: cannot read"))?;
        let mut s: Sequence =
            toml::from_str(&text).with_context(|| format!("{f}: not a sequence manifest"))?;
        if s.version != FORMAT_VERSION {
            bail!(
                "{f}: sequence manifest version {} (this fdls reads version {FORMAT_VERSION})",
                s.version
            );
        }
        if s.shots.is_empty() {
            bail!("{f}: no [[shot]] entries");
        }
        if !(1..=150).contains(&s.chunk_size) {
            bail!(
                "{f}: chunk_size {} must be 1-150 (OpenJD's limit)",
                s.chunk_size
            );
        }
        if !valid_shot_name(&s.name) {
            bail!(
                "{f}: sequence name {:?}: use letters, digits, _ - . only",
                s.name
            );
        }
        let base = std::fs::canonicalize(path)
            .with_context(|| format!("{f}: cannot resolve"))?
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_default();
        let abs = |p: &Path| -> PathBuf {
            if p.is_absolute() {
                p.to_path_buf()
            } else {
                base.join(p)
            }
        };
        s.puppet = abs(&s.puppet);
        s.markers = abs(&s.markers);
        s.roms = s.roms.iter().map(|r| abs(r)).collect();
        s.config = s.config.as_deref().map(abs);
        s.model = s.model.as_deref().map(abs);
        s.output = abs(&s.output);
        s.solve.priors = s.solve.priors.as_deref().map(abs);
        if s.method == SolveMethod::Learned && s.model.is_none() {
            bail!("{f}: method = \"learned\" needs model = \"DIR\" (where the Train step writes)");
        }
        s.solve
            .check(s.method, "[solve]")
            .with_context(|| format!("{f}: the solve settings"))?;
        if s.method == SolveMethod::Learned && s.roms.is_empty() {
            log::info!("{f}: no roms: the model trains on the FACS one-hot animation alone");
        }
        let mut seen = std::collections::HashSet::new();
        for shot in &mut s.shots {
            if !valid_shot_name(&shot.name) {
                bail!(
                    "{f}: shot name {:?}: use letters, digits, _ - . only (it names files, OpenJD steps and OpenCue layers)",
                    shot.name
                );
            }
            if !seen.insert(shot.name.to_ascii_lowercase()) {
                bail!("{f}: shot {:?} is listed twice", shot.name);
            }
            if shot.neutral_frame.is_some() && shot.anchors.is_some() {
                bail!(
                    "{f}: shot {}: give neutral_frame or anchors, not both",
                    shot.name
                );
            }
            if shot.jaw.is_some() && s.method != SolveMethod::Learned {
                bail!("{f}: shot {}: jaw needs method = \"learned\"", shot.name);
            }
            take_day(shot, &s.day).with_context(|| format!("{f}: shot {}", shot.name))?;
            shot.solve.priors = shot.solve.priors.as_deref().map(abs);
            shot_solve_settings(shot, s.method, &s.solve)
                .with_context(|| format!("{f}: shot {}", shot.name))?;
            shot.markers = abs(&shot.markers);
            shot.anchors = shot.anchors.as_deref().map(abs);
            shot.jaw = shot.jaw.as_deref().map(abs);
            shot.calibration = shot.calibration.as_deref().map(abs);
        }
        s.file = std::fs::canonicalize(path)
            .with_context(|| format!("{}: cannot resolve its path", path.display()))?;
        Ok(s)
    }

    /// The frames a shot solves: its `frames`, or every frame of its track.
    /// Frames the track lacks are an error here, at submission, not on the farm.
    pub fn shot_frames(&self, shot: &ShotEntry) -> Result<FrameRange> {
        let t = crate::capture::read_track(&shot.markers)?;
        if let Some(range) = &shot.frames {
            let missing = range.missing_from(&t.frames);
            if !missing.is_empty() {
                bail!(
                    "{}: shot {}: frames {:?} include {} frame(s) that {} does not have (first {})",
                    self.file.display(),
                    shot.name,
                    range.text,
                    missing.len(),
                    shot.markers.display(),
                    missing[0]
                );
            }
            return Ok(range.clone());
        }
        let (a, b) = (t.frames[0], t.frames[t.frames.len() - 1]);
        if t.frames.iter().any(|f| f.fract() != 0.0) {
            bail!(
                "{}: non-integer frames; give the shot's frames in {}",
                shot.markers.display(),
                self.file.display()
            );
        }
        format!("{a}-{b}").parse()
    }

    /// A shot's solve settings: its own (`[shot.solve]`, and its
    /// `anchor_hold_ms`) over `[solve]`'s.
    pub fn solve_for(&self, shot: &ShotEntry) -> SolveSettings {
        shot.solve.over(&self.solve)
    }

    /// Where a shot's outputs go.
    pub fn shot_dir(&self, shot: &ShotEntry) -> PathBuf {
        self.output.join(&shot.name)
    }

    /// The merged shot layer.
    pub fn shot_layer(&self, shot: &ShotEntry) -> PathBuf {
        self.shot_dir(shot).join(format!("{}.usda", shot.name))
    }
}
