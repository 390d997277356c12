//! A shot's inputs: its marker track (stabilised 3D marker positions per
//! frame, with occlusion) and its anchor annotations ([`anchors`]).
//!
//! Reads both USD layouts (a Points prim with time-sampled `points` and
//! `ids`, or one Xform per marker), matches markers to the neutral set by name,
//! and brings positions into the puppet's units and up axis. Alembic tracks
//! (`.abc`) go through fdls's own Ogawa reader (`crate::alembic`); optical
//! world-space tracks, C3D (`.c3d`, [`c3d`]) and TRC (`.trc`, [`trc`]),
//! through fdls's own readers too.

mod abc;
pub mod anchors;
pub mod c3d;
pub mod trc;
mod usd;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Result};

use crate::base::units::{StageUnits, UnitConversion, UpAxis};
use crate::rig::markers::MarkerSet;

/// A marker track as read from the file: per frame, the markers seen.
#[derive(Debug, Clone)]
pub struct MarkerTrack {
    /// The track file.
    pub file: PathBuf,
    /// Marker names in the file's order.
    pub names: Vec<String>,
    /// Time codes of the frames, ascending.
    pub frames: Vec<f64>,
    /// `positions[f][m]`: marker `m` at frame `f`, `None` when occluded.
    pub positions: Vec<Vec<Option<[f64; 3]>>>,
    /// The file's units and up axis.
    pub units: StageUnits,
    /// Its rate.
    pub time_codes_per_second: f64,
    /// sha256 of the decoded samples (stable across re-exports of the same data).
    pub content_hash: String,
}

/// One frame of a points-layout track as a row over `names`: `ids[k]` says
/// which name point k is (absent ids: the points are in `names` order).
/// `at` names the frame in errors.
pub(crate) fn row_from_ids(
    names: &[String],
    pts: &[[f64; 3]],
    ids: Option<&[i64]>,
    at: &str,
) -> Result<Vec<Option<[f64; 3]>>> {
    let mut row = vec![None; names.len()];
    match ids {
        Some(ids) => {
            if ids.len() != pts.len() {
                bail!("{at}: {} ids for {} points", ids.len(), pts.len());
            }
            for (&id, p) in ids.iter().zip(pts) {
                if id < 0 || id as usize >= names.len() {
                    bail!(
                        "{at}: id {id} does not index markerNames ({} names)",
                        names.len()
                    );
                }
                if row[id as usize].is_some() {
                    bail!("{at}: id {id} ({}) appears twice", names[id as usize]);
                }
                row[id as usize] = Some(*p);
            }
        }
        None => {
            if pts.len() != names.len() {
                bail!(
                    "{at}: {} points for {} markerNames and no ids to say which is which",
                    pts.len(),
                    names.len()
                );
            }
            row = pts.iter().map(|p| Some(*p)).collect();
        }
    }
    Ok(row)
}

/// The marker track of an opened Alembic archive.
pub fn track_from_archive(a: &crate::alembic::Archive) -> Result<MarkerTrack> {
    abc::from_archive(a)
}

/// Reads a marker track (USD, Alembic, C3D or TRC, by extension), checking
/// that names are unique and every position finite and plausible. The formats that do not say their up axis
/// take their convention: Z for C3D, Y for TRC and Alembic.
pub fn read_track(file: &Path) -> Result<MarkerTrack> {
    read_track_as(file, None)
}

/// [`read_track`], with the up axis of a C3D, TRC or Alembic track given
/// (`--shot-up-axis`). USD tracks say their own: giving one is an error.
pub fn read_track_as(file: &Path, up_axis: Option<UpAxis>) -> Result<MarkerTrack> {
    let track = read_track_unchecked(file, up_axis)?;
    if let Some(problem) = track_problems(&track).first() {
        bail!("{}: {problem}", file.display());
    }
    Ok(track)
}

/// Positions further than this from the origin (1 km) are not a capture of
/// a face in any capture volume: wrong units, or garbage in the file.
pub const MAX_MARKER_DISTANCE_M: f64 = 1000.0;

/// What makes a track unusable, each in words (empty: none): a marker name
/// given twice, non-finite or absurdly distant positions. `track info`
/// lists them; every other reader refuses the track with the first.
pub fn track_problems(track: &MarkerTrack) -> Vec<String> {
    let mut problems = Vec::new();
    let mut seen: std::collections::HashMap<&str, usize> = Default::default();
    for (i, n) in track.names.iter().enumerate() {
        if let Some(j) = seen.insert(n, i) {
            problems.push(format!(
                "marker name {n:?} appears twice (markers {j} and {i}); each marker needs a name of its own"
            ));
        }
    }
    let max = MAX_MARKER_DISTANCE_M / track.units.meters_per_unit;
    let (mut bad, mut first) = (0usize, None);
    for (f, row) in track.frames.iter().zip(&track.positions) {
        for (n, p) in track
            .names
            .iter()
            .zip(row)
            .filter_map(|(n, p)| Some((n, p.as_ref()?)))
        {
            let why = if !p.iter().all(|c| c.is_finite()) {
                "a non-finite position"
            } else if p.iter().any(|c| c.abs() > max) {
                "a position over 1 km from the origin (wrong units?)"
            } else {
                continue;
            };
            bad += 1;
            first.get_or_insert(format!("marker {n} at frame {f} has {why} {p:?}"));
        }
    }
    if let Some(first) = first {
        problems.push(if bad > 1 {
            format!("{first}, and {} more samples like it", bad - 1)
        } else {
            first
        });
    }
    problems
}

/// Reads a track as stored, without [`track_problems`]'s checks (for
/// `fdls track info`, which reports them).
pub fn read_track_unchecked(file: &Path, up_axis: Option<UpAxis>) -> Result<MarkerTrack> {
    crate::base::error::naming_file(read_any_format(file, up_axis), file)
}

fn read_any_format(file: &Path, up_axis: Option<UpAxis>) -> Result<MarkerTrack> {
    let ext = file
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    if file.is_dir() {
        bail!("{}: is a directory, not a marker track", file.display());
    }
    let track = match ext.as_str() {
        "usd" | "usda" | "usdc" | "usdz" => {
            if let Some(a) = up_axis {
                bail!(
                    "{}: a USD track says its own up axis (upAxis); --shot-up-axis {} applies to C3D, TRC and Alembic tracks only",
                    file.display(),
                    a.token()
                );
            }
            usd::read(file)?
        }
        "abc" => {
            let mut t = abc::read(file)?;
            if let Some(a) = up_axis {
                t.units.up_axis = a;
            }
            t
        }
        "c3d" => {
            // Hash the file for provenance while decoding it.
            let (hash, points) = rayon::join(
                || crate::provenance::file_hash(file),
                || c3d::read_file(file),
            );
            from_c3d(file, points?, up_axis.unwrap_or(UpAxis::Z), hash?)
        }
        "trc" => {
            let (hash, points) = rayon::join(
                || crate::provenance::file_hash(file),
                || trc::read_file(file),
            );
            from_trc(file, points?, up_axis.unwrap_or(UpAxis::Y), hash?)
        }
        _ => bail!(
            "{}: unknown marker track format (expected .abc, .c3d, .trc, .usd, .usda, .usdc or .usdz)",
            file.display()
        ),
    };
    if track.frames.is_empty() {
        bail!("{}: the marker track has no frames", file.display());
    }
    Ok(track)
}

/// Optical systems often prefix every label with the subject (`Actor1:noseBridge`):
/// a prefix all names share is dropped, so they match the neutral set.
fn without_subject_prefix(file: &Path, names: Vec<String>) -> Vec<String> {
    let prefix = match names.first().and_then(|n| n.rfind(':')) {
        Some(i) => names[0][..=i].to_string(),
        None => return names,
    };
    if !names
        .iter()
        .all(|n| n.starts_with(&prefix) && n.len() > prefix.len())
    {
        return names;
    }
    log::info!(
        "{}: dropping the subject prefix {prefix:?} from every marker name",
        file.display()
    );
    names
        .into_iter()
        .map(|n| n[prefix.len()..].to_string())
        .collect()
}

fn from_c3d(file: &Path, c: c3d::C3dPoints, up_axis: UpAxis, hash: String) -> MarkerTrack {
    MarkerTrack {
        file: file.to_path_buf(),
        names: without_subject_prefix(file, c.labels),
        frames: (0..c.positions.len())
            .map(|i| c.first_frame as f64 + i as f64)
            .collect(),
        positions: c.positions,
        units: StageUnits {
            meters_per_unit: c.meters_per_unit,
            up_axis,
        },
        time_codes_per_second: c.rate,
        content_hash: hash,
    }
}

fn from_trc(file: &Path, t: trc::TrcPoints, up_axis: UpAxis, hash: String) -> MarkerTrack {
    MarkerTrack {
        file: file.to_path_buf(),
        names: without_subject_prefix(file, t.names),
        frames: t.frames,
        positions: t.positions,
        units: StageUnits {
            meters_per_unit: t.meters_per_unit,
            up_axis,
        },
        time_codes_per_second: t.rate,
        content_hash: hash,
    }
}

/// One frame's markers in the neutral set's order, `None` where occluded.
pub type MarkerFrame = Vec<Option<[f64; 3]>>;

/// A shot's markers in the neutral set's order and the puppet's units:
/// `x[f][m]`, `None` where occluded.
#[derive(Debug, Clone)]
pub struct AlignedTrack {
    /// Time codes.
    pub frames: Vec<f64>,
    /// `x[f][m]`: marker `m` at frame `f` in puppet units, `None` where occluded.
    pub x: Vec<MarkerFrame>,
}

impl AlignedTrack {
    /// The index of a frame.
    pub fn frame_index(&self, frame: f64) -> Option<usize> {
        self.frames.iter().position(|&f| (f - frame).abs() < 1e-6)
    }

    /// The track on `frames` only (frames it lacks are left out).
    pub fn select(&self, frames: &[f64]) -> AlignedTrack {
        let idx: Vec<usize> = frames.iter().filter_map(|&f| self.frame_index(f)).collect();
        self.select_indices(&idx)
    }

    /// The track at the frame indices `idx`.
    pub fn select_indices(&self, idx: &[usize]) -> AlignedTrack {
        AlignedTrack {
            frames: idx.iter().map(|&i| self.frames[i]).collect(),
            x: idx.iter().map(|&i| self.x[i].clone()).collect(),
        }
    }

    /// The markers no frame places.
    pub fn never_seen(&self) -> Vec<usize> {
        let n = self.x.first().map_or(0, |row| row.len());
        (0..n)
            .filter(|&m| self.x.iter().all(|row| row[m].is_none()))
            .collect()
    }
}

impl MarkerTrack {
    /// Matches the track to the attached marker set by name and converts units.
    /// Names the neutral set does not know are an error unless
    /// `ignore_unknown`. Neutral markers the track never shows, by name or at
    /// any frame, are warned about and treated as occluded throughout.
    pub fn align_to(
        &self,
        markers: &MarkerSet,
        puppet_units: StageUnits,
        ignore_unknown: bool,
    ) -> Result<AlignedTrack> {
        let unknown: Vec<&str> = self
            .names
            .iter()
            .filter(|n| !markers.index.contains_key(*n))
            .map(|s| s.as_str())
            .collect();
        if !unknown.is_empty() && !ignore_unknown {
            bail!(
                "{}: {} marker(s) are not in the neutral marker set: {}{} (pass --ignore-unknown-markers to skip them)",
                self.file.display(),
                unknown.len(),
                unknown[..unknown.len().min(8)].join(", "),
                if unknown.len() > 8 { ", ..." } else { "" }
            );
        }
        let present: HashMap<&str, ()> = self.names.iter().map(|n| (n.as_str(), ())).collect();
        let missing: Vec<&str> = markers
            .names
            .iter()
            .filter(|n| !present.contains_key(n.as_str()))
            .map(|s| s.as_str())
            .collect();
        if missing.len() == markers.len() {
            bail!(
                "{}: none of the track's markers are in the neutral marker set",
                self.file.display()
            );
        }
        let conv = UnitConversion::new(self.units, puppet_units);
        let slot: Vec<Option<usize>> = self
            .names
            .iter()
            .map(|n| markers.index.get(n).copied())
            .collect();
        let x = self
            .positions
            .iter()
            .map(|row| {
                let mut out = vec![None; markers.len()];
                for (p, s) in row.iter().zip(&slot) {
                    if let (Some(p), Some(s)) = (p, s) {
                        out[*s] = Some(conv.apply(*p));
                    }
                }
                out
            })
            .collect();
        let track = AlignedTrack {
            frames: self.frames.clone(),
            x,
        };
        let unseen = track.never_seen();
        if unseen.len() == markers.len() {
            bail!(
                "{}: no marker of the neutral set is seen at any frame of the track",
                self.file.display()
            );
        }
        if !unseen.is_empty() {
            // A marker the track names but never places was lost for the
            // whole take (paint rubbed off, tracking failed): worth its own word.
            let listed: Vec<String> = unseen
                .iter()
                .map(|&m| {
                    let name = &markers.names[m];
                    if present.contains_key(name.as_str()) {
                        format!("{name} (named, occluded at every frame)")
                    } else {
                        name.clone()
                    }
                })
                .collect();
            log::warn!(
                "{}: {} neutral marker(s) never seen in the track, treated as occluded throughout: {}",
                self.file.display(),
                unseen.len(),
                listed.join(", ")
            );
        }
        Ok(track)
    }
}
