//! `fdls rig coverage`: how well a marker layout determines each channel of
//! a puppet (`rig::coverage`), in words and as JSON, before any capture;
//! with `--model`, what a trained model reads of each channel alone
//! (`solve::alone`).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::Serialize;

use super::solve::Refinement;
use crate::base::names::NamePatterns;
use crate::dataset::noise::median;
use crate::net::Model;
use crate::rig::coverage::coverage;
use crate::rig::markers::{read_neutral_markers, MarkerSet};
use crate::rig::pieces::{markers_near_other_pieces, NearOtherPiece};
use crate::rig::read::read_puppet;
use crate::rig::Puppet;
use crate::solve::alone;
use crate::solve::refine::{marker_scales, DataTerm};

/// A channel whose posterior sd is above this is poorly determined...
pub const POORLY_DETERMINED_SD: f64 = 0.25;
/// ...and at or below this, well determined.
pub const WELL_DETERMINED_SD: f64 = 0.1;
/// Markers this close to another piece of the mesh than their own are
/// listed, mm: a paint mask lands up to about this far off from day to day.
pub const NEAR_OTHER_PIECE_MM: f64 = 1.0;

/// What to cover (also the command's flags).
#[derive(Debug, Clone, clap::Args)]
pub struct CoverageRequest {
    /// The puppet.
    #[arg(long)]
    pub puppet: PathBuf,
    /// Its neutral markers.
    #[arg(long)]
    pub markers: PathBuf,
    /// Expected marker error per coordinate, mm: tracking jitter and the
    /// actor's mismatch with the puppet, in quadrature.
    #[arg(long, default_value_t = 1.0)]
    pub marker_error_mm: f64,
    /// Leave these markers (names and globs) out of the layout: what if they are lost?
    #[arg(long)]
    pub exclude_markers: Option<NamePatterns>,
    /// Pairs of channels to list of each kind.
    #[arg(long, default_value_t = 10)]
    pub pairs: usize,
    /// Also say what this trained model reads of each channel alone, on
    /// the puppet's own markers (networks, and the default refinement).
    #[arg(long)]
    pub model: Option<PathBuf>,
}

/// One channel's line.
#[derive(Debug, Clone, Serialize)]
pub struct ChannelLine {
    /// The channel.
    pub name: String,
    /// Its largest marker displacement at full weight, mm.
    pub largest_motion_mm: f64,
    /// Markers it moves by more than a tenth of that.
    pub markers_moved: usize,
    /// Posterior standard deviation of its weight from one frame's markers (1: unknown).
    pub sd: f64,
    /// The channel it is most confused with (most negative posterior correlation).
    pub confused_with: Option<String>,
    /// That correlation.
    pub correlation: Option<f64>,
}

/// A pair of channels the markers tell apart badly.
#[derive(Debug, Clone, Serialize)]
pub struct ConfusedPair {
    /// One channel.
    pub a: String,
    /// The other.
    pub b: String,
    /// Their posterior correlation (−1: only their sum is seen; +1: only their difference).
    pub correlation: f64,
}

/// What a trained model reads of one channel alone (`solve::alone`).
#[derive(Debug, Clone, Serialize)]
pub struct ChannelRead {
    /// The channel.
    pub name: String,
    /// What the networks read of it at each level.
    pub networks: Vec<f64>,
    /// What the default refinement reads of it at each level.
    pub refined: Vec<f64>,
    /// At the middle level, the other channel the refinement reads most of.
    pub read_as: Option<String>,
    /// And its weight.
    pub read_as_weight: Option<f64>,
}

/// A model's reads of every channel alone.
#[derive(Debug, Clone, Serialize)]
pub struct ModelReads {
    /// The model folder.
    pub model: PathBuf,
    /// The levels each channel was set to.
    pub levels: Vec<f64>,
    /// The model's training jitter, mm (median over markers).
    pub training_noise_mm: f64,
    /// Every channel, the shortest read (refined, middle level) first.
    pub channels: Vec<ChannelRead>,
}

impl ModelReads {
    /// The channels whose refined read at the middle level is under half of
    /// it, with that read.
    pub fn short(&self) -> Vec<(&str, f64)> {
        let mid = self.levels.len() / 2;
        self.channels
            .iter()
            .filter(|c| c.refined[mid] < 0.5 * self.levels[mid])
            .map(|c| (c.name.as_str(), c.refined[mid]))
            .collect()
    }
}

impl std::fmt::Display for ModelReads {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mid = self.levels.len() / 2;
        write!(
            f,
            "what {} reads of each channel alone on the puppet's own markers (networks -> refined, default settings):\n  {:<22}",
            self.model.display(),
            "channel"
        )?;
        for l in &self.levels {
            write!(f, " {:>12}", format!("at {l}"))?;
        }
        write!(f, "  most read besides, at {}", self.levels[mid])?;
        for c in &self.channels {
            write!(f, "\n  {:<22}", c.name)?;
            for (n, r) in c.networks.iter().zip(&c.refined) {
                write!(f, " {:>12}", format!("{n:.2} -> {r:.2}"))?;
            }
            match (&c.read_as, c.read_as_weight) {
                (Some(o), Some(w)) => write!(f, "  {o} {w:.2}")?,
                _ => write!(f, "  -")?,
            }
        }
        let short: Vec<&str> = self.short().into_iter().map(|(n, _)| n).collect();
        write!(
            f,
            "\nread short (refined under half at {}): {}",
            self.levels[mid],
            if short.is_empty() {
                "none".to_string()
            } else {
                format!(
                    "{}\n  the solve reads them short wherever they move this little: the networks learned them \
                     under {:.2} mm of jitter, beside which their motion at these markers is small. A model \
                     trained on a clean capture's own jitter (`fdls noise`, then `noise_file`) reads them \
                     further, and noisier captures worse",
                    short.join(", "),
                    self.training_noise_mm
                )
            }
        )
    }
}

/// `fdls rig coverage`'s outcome.
#[derive(Debug, Clone, Serialize)]
pub struct CoverageOutcome {
    /// The puppet.
    pub puppet: PathBuf,
    /// The neutral markers.
    pub markers: PathBuf,
    /// Markers in the layout.
    pub markers_used: usize,
    /// Markers left out (`--exclude-markers`).
    pub markers_excluded: Vec<String>,
    /// The marker error assumed, mm.
    pub marker_error_mm: f64,
    /// Every channel, least determined first.
    pub channels: Vec<ChannelLine>,
    /// The pairs that move the markers most alike (negative correlation:
    /// the markers see their sum), most confused first.
    pub alike: Vec<ConfusedPair>,
    /// The pairs that move them most in opposite ways (positive: the markers
    /// see their difference; the 0-1 bounds settle most), first first.
    pub opposed: Vec<ConfusedPair>,
    /// The markers within [`NEAR_OTHER_PIECE_MM`] of another piece of the
    /// mesh than their own (an eyeball, an eye's occlusion shell, the
    /// teeth), nearest first: a mask slip that far makes them follow it.
    pub near_other_pieces: Vec<NearOtherPiece>,
    /// What `--model` reads of each channel alone.
    pub model_reads: Option<ModelReads>,
}

impl CoverageOutcome {
    /// The channels whose sd is above `sd`.
    pub fn above(&self, sd: f64) -> Vec<&str> {
        self.channels
            .iter()
            .filter(|c| c.sd > sd)
            .map(|c| c.name.as_str())
            .collect()
    }
}

impl std::fmt::Display for CoverageOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "coverage of {} channels by {} markers at {} mm marker error",
            self.channels.len(),
            self.markers_used,
            self.marker_error_mm
        )?;
        if !self.markers_excluded.is_empty() {
            writeln!(f, "left out: {}", self.markers_excluded.join(", "))?;
        }
        writeln!(
            f,
            "sd: how far one frame's markers alone pin the weight (posterior standard deviation; 1: not at all)"
        )?;
        writeln!(
            f,
            "  {:<22} {:>10} {:>8} {:>6}  most confused with",
            "channel", "moves (mm)", "markers", "sd"
        )?;
        for c in &self.channels {
            let partner = match (&c.confused_with, c.correlation) {
                (Some(n), Some(r)) => format!("{n} ({r:+.2})"),
                _ => "-".into(),
            };
            writeln!(
                f,
                "  {:<22} {:>10.1} {:>8} {:>6.2}  {partner}",
                c.name, c.largest_motion_mm, c.markers_moved, c.sd
            )?;
        }
        let poor = self.above(POORLY_DETERMINED_SD);
        let well = self.channels.len() - self.above(WELL_DETERMINED_SD).len();
        write!(
            f,
            "well determined (sd <= {WELL_DETERMINED_SD}): {well}; poorly (sd > {POORLY_DETERMINED_SD}): {}{}",
            poor.len(),
            if poor.is_empty() {
                String::new()
            } else {
                format!(": {}", poor.join(", "))
            }
        )?;
        for (title, pairs) in [
            ("moving the markers alike (they see the sum)", &self.alike),
            (
                "moving them in opposite ways (they see the difference; the 0-1 bounds settle most)",
                &self.opposed,
            ),
        ] {
            write!(f, "\npairs {title}, by posterior correlation:")?;
            if pairs.is_empty() {
                write!(f, " none")?;
            }
            for p in pairs {
                write!(f, "\n  {:+.2}  {} / {}", p.correlation, p.a, p.b)?;
            }
        }
        write!(
            f,
            "\nmarkers within {NEAR_OTHER_PIECE_MM} mm of another piece of the mesh (a mask slip that far makes them follow it):"
        )?;
        if self.near_other_pieces.is_empty() {
            write!(f, " none")?;
        }
        for m in &self.near_other_pieces {
            write!(
                f,
                "\n  {:<12} {:.2} mm from a {}-point piece, whose motion under {} differs by {:.1} mm ({:.1} mm at the marker)",
                m.marker, m.distance_mm, m.piece_points, m.channel, m.difference_mm, m.marker_motion_mm
            )?;
        }
        if let Some(reads) = &self.model_reads {
            write!(f, "\n{reads}")?;
        }
        Ok(())
    }
}

impl super::Outcome for CoverageOutcome {
    fn data(&self) -> Option<String> {
        Some(self.to_string())
    }
    fn log_summary(&self) -> bool {
        false
    }
}

/// Reads the puppet and its markers and says how well they determine each channel.
pub fn run(req: &CoverageRequest) -> Result<CoverageOutcome> {
    if !(req.marker_error_mm.is_finite()
        && req.marker_error_mm > 0.0
        && req.marker_error_mm <= 1000.0)
    {
        bail!(
            "--marker-error-mm must be in (0, 1000] mm, not {}",
            req.marker_error_mm
        );
    }
    let puppet = read_puppet(&req.puppet)?;
    let neutral = read_neutral_markers(&req.markers)?;
    let markers = MarkerSet::attach(&puppet, &neutral)?;
    let mp = markers.restrict(&puppet);
    let excluded = match &req.exclude_markers {
        Some(p) => p
            .select(&markers.names, "neutral marker")
            .with_context(|| {
                format!(
                    "--exclude-markers {:?} with the neutral markers of {}",
                    p.to_string(),
                    req.markers.display()
                )
            })?,
        None => Vec::new(),
    };
    if excluded.len() == markers.names.len() {
        bail!(
            "--exclude-markers leaves none of {}'s {} markers",
            req.markers.display(),
            markers.names.len()
        );
    }
    let mm = puppet.units.mm_per_unit();
    let s: Vec<Option<f64>> = (0..markers.names.len())
        .map(|m| (!excluded.contains(&m)).then_some(req.marker_error_mm / mm))
        .collect();
    let cov = coverage(&mp, &s);
    let names = mp.channel_names();
    let mut channels: Vec<ChannelLine> = cov
        .channels
        .iter()
        .map(|c| ChannelLine {
            name: names[c.channel].clone(),
            largest_motion_mm: c.largest_motion * mm,
            markers_moved: c.markers_moved,
            sd: c.sd,
            confused_with: c.confused_with.map(|(o, _)| names[o].clone()),
            correlation: c.confused_with.map(|(_, r)| r),
        })
        .collect();
    channels.sort_by(|a, b| b.sd.total_cmp(&a.sd).then(a.name.cmp(&b.name)));
    let named = |pairs: Vec<(usize, usize, f64)>| -> Vec<ConfusedPair> {
        pairs
            .into_iter()
            .map(|(a, b, r)| ConfusedPair {
                a: names[a].clone(),
                b: names[b].clone(),
                correlation: r,
            })
            .collect()
    };
    let (alike, opposed) = (named(cov.alike(req.pairs)), named(cov.opposed(req.pairs)));
    Ok(CoverageOutcome {
        puppet: req.puppet.clone(),
        markers: req.markers.clone(),
        markers_used: markers.names.len() - excluded.len(),
        markers_excluded: excluded.iter().map(|&m| markers.names[m].clone()).collect(),
        marker_error_mm: req.marker_error_mm,
        channels,
        alike,
        opposed,
        near_other_pieces: markers_near_other_pieces(&puppet, &markers, NEAR_OTHER_PIECE_MM),
        model_reads: match &req.model {
            Some(dir) => Some(model_reads(dir, &mp, (&markers.names, &excluded), mm)?),
            None => None,
        },
    })
}

/// [`reads_of`] the model in `dir`, once it is checked against the puppet
/// and markers.
fn model_reads(
    dir: &Path,
    mp: &Puppet,
    (marker_names, excluded): (&[String], &[usize]),
    mm: f64,
) -> Result<ModelReads> {
    let model = Model::load(dir)?;
    model.check_rig(mp, marker_names, dir)?;
    reads_of(&model, dir, mp, (marker_names, excluded), mm)
}

/// What `model` (in memory, written to `dir`) reads of each channel of `mp`
/// alone, with the default refinement's marker scales and prior, the
/// `excluded` markers lost.
pub fn reads_of(
    model: &Model,
    dir: &Path,
    mp: &Puppet,
    (marker_names, excluded): (&[String], &[usize]),
    mm: f64,
) -> Result<ModelReads> {
    let r = Refinement::default();
    let names = mp.channel_names();
    let noise = model.manifest.training_noise_mm(marker_names);
    let data = DataTerm::new(mp, &marker_scales(&noise, r.marker_error_mm, mm));
    let prior = r.prior_on(&names)?;
    let training_noise_mm = median(noise).unwrap_or(0.0);
    let levels = alone::LEVELS.to_vec();
    let mid = levels.len() / 2;
    let reads = alone::read_alone(mp, model, (&data, &prior), &levels, excluded)?;
    let mut channels: Vec<ChannelRead> = reads
        .iter()
        .enumerate()
        .map(|(c, at)| ChannelRead {
            name: names[c].clone(),
            networks: at.iter().map(|a| a.networks).collect(),
            refined: at.iter().map(|a| a.refined).collect(),
            read_as: at[mid].strongest_other.map(|(o, _)| names[o].clone()),
            read_as_weight: at[mid].strongest_other.map(|(_, w)| w),
        })
        .collect();
    channels.sort_by(|a, b| {
        a.refined[mid]
            .total_cmp(&b.refined[mid])
            .then(a.name.cmp(&b.name))
    });
    Ok(ModelReads {
        model: dir.to_path_buf(),
        levels,
        training_noise_mm,
        channels,
    })
}
