//! A shot's inputs: its marker track (stabilised 3D marker positions per
//! frame, with occlusion) and its anchor annotations ([`anchors`]).
//!
//! Reads both USD layouts (a Points prim with time-sampled `points` and
//! `ids`, or one Xform per marker), matches markers to the neutral set by name,
//! and brings positions into the puppet's units and up axis. Alembic tracks
//! (`.abc`) go through fdls's own Ogawa reader (`crate::alembic`).

mod abc;
pub mod anchors;
mod usd;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Result};

use crate::base::units::{StageUnits, UnitConversion};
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

/// Reads a marker track (USD or Alembic, by extension), checking every position is finite.
pub fn read_track(file: &Path) -> Result<MarkerTrack> {
    let ext = file
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    let track = match ext.as_str() {
        "usd" | "usda" | "usdc" | "usdz" => usd::read(file)?,
        "abc" => abc::read(file)?,
        _ => bail!(
            "{}: unknown marker track format (expected .abc, .usd, .usda, .usdc or .usdz)",
            file.display()
        ),
    };
    if track.frames.is_empty() {
        bail!("{}: the marker track has no frames", file.display());
    }
    for (f, row) in track.frames.iter().zip(&track.positions) {
        for (n, p) in track.names.iter().zip(row) {
            if let Some(p) = p {
                if !p.iter().all(|c| c.is_finite()) {
                    bail!(
                        "{}: marker {n} at frame {f} has a non-finite position {p:?}",
                        file.display()
                    );
                }
            }
        }
    }
    Ok(track)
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
}

impl MarkerTrack {
    /// Matches the track to the attached marker set by name and converts units.
    /// Names the neutral set does not know are an error unless
    /// `ignore_unknown`; neutral markers the track never shows are warned about
    /// and treated as occluded throughout.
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
        if !missing.is_empty() {
            log::warn!(
                "{}: {} neutral marker(s) never appear in the track: {}",
                self.file.display(),
                missing.len(),
                missing.join(", ")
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
        Ok(AlignedTrack {
            frames: self.frames.clone(),
            x,
        })
    }
}
