//! Looking at inputs as fdls reads them: `fdls track info/dump`, `fdls rig
//! info/eval`, `fdls abc ls/dump`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::Serialize;

use crate::base::frames::Frame;
use crate::base::units::UpAxis;
use crate::capture::{read_track_as, read_track_unchecked, track_problems, MarkerTrack};

/// A marker's occlusion in a track.
#[derive(Debug, Clone, Serialize)]
pub struct Occlusion {
    /// The marker.
    pub marker: String,
    /// Frames it is missing on.
    pub frames: usize,
    /// The first of them.
    pub first: Frame,
    /// The last of them.
    pub last: Frame,
}

/// `fdls track info`: a track's frames, rate, units and occlusions.
#[derive(Debug, Clone, Serialize)]
pub struct TrackInfo {
    /// The track file.
    pub track: PathBuf,
    /// Frames in it.
    pub frames: usize,
    /// The first frame.
    pub first: Frame,
    /// The last frame.
    pub last: Frame,
    /// Its rate.
    pub time_codes_per_second: f64,
    /// Marker names.
    pub markers: Vec<String>,
    /// Metres per unit.
    pub meters_per_unit: f64,
    /// Up axis.
    pub up_axis: &'static str,
    /// Markers missing on some frames.
    pub occluded: Vec<Occlusion>,
    /// What other commands would refuse the track for (duplicate names,
    /// non-finite or absurd positions); empty when it is usable.
    pub problems: Vec<String>,
}

impl std::fmt::Display for TrackInfo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "track       {}", self.track.display())?;
        writeln!(
            f,
            "frames      {} ({}-{}) at {} fps",
            self.frames, self.first, self.last, self.time_codes_per_second
        )?;
        writeln!(f, "markers     {}", self.markers.len())?;
        write!(
            f,
            "units       metersPerUnit {} upAxis {}",
            self.meters_per_unit, self.up_axis
        )?;
        for o in &self.occluded {
            write!(
                f,
                "\noccluded    {}: {} frame(s), {}-{}",
                o.marker, o.frames, o.first, o.last
            )?;
        }
        for p in &self.problems {
            write!(f, "\nPROBLEM     {p}; other commands refuse this track")?;
        }
        Ok(())
    }
}

impl super::Outcome for TrackInfo {
    fn data(&self) -> Option<String> {
        Some(self.to_string())
    }
    fn log_summary(&self) -> bool {
        false
    }
}

fn occlusions(t: &MarkerTrack) -> Vec<Occlusion> {
    let mut out = Vec::new();
    for (m, name) in t.names.iter().enumerate() {
        let gone: Vec<f64> = t
            .frames
            .iter()
            .zip(&t.positions)
            .filter(|(_, r)| r[m].is_none())
            .map(|(f, _)| *f)
            .collect();
        if let (Some(&first), Some(&last)) = (gone.first(), gone.last()) {
            out.push(Occlusion {
                marker: name.clone(),
                frames: gone.len(),
                first,
                last,
            });
        }
    }
    out
}

/// Reads a track (a C3D, TRC or Alembic one with `up_axis` if given) and describes it.
pub fn track_info(path: &Path, up_axis: Option<UpAxis>) -> Result<TrackInfo> {
    // Shown even when other commands would refuse it: that is when one looks.
    let t = read_track_unchecked(path, up_axis)?;
    Ok(TrackInfo {
        track: path.to_path_buf(),
        frames: t.frames.len(),
        first: t.frames[0],
        last: t.frames[t.frames.len() - 1],
        time_codes_per_second: t.time_codes_per_second,
        markers: t.names.clone(),
        meters_per_unit: t.units.meters_per_unit,
        up_axis: t.units.up_axis.token(),
        occluded: occlusions(&t),
        problems: track_problems(&t),
    })
}

/// `fdls track dump`: all of a track as fdls reads it.
#[derive(Debug, Clone, Serialize)]
pub struct TrackDump {
    /// Time codes.
    pub frames: Vec<Frame>,
    /// Marker names.
    pub names: Vec<String>,
    /// Its rate.
    #[serde(rename = "timeCodesPerSecond")]
    pub time_codes_per_second: f64,
    /// Metres per unit.
    #[serde(rename = "metersPerUnit")]
    pub meters_per_unit: f64,
    /// Up axis.
    #[serde(rename = "upAxis")]
    pub up_axis: &'static str,
    /// `positions[f][m]`, null where occluded.
    pub positions: Vec<Vec<Option<[f64; 3]>>>,
}

impl std::fmt::Display for TrackDump {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&serde_json::to_string(self).map_err(|_| std::fmt::Error)?)
    }
}

impl super::Outcome for TrackDump {
    fn data(&self) -> Option<String> {
        Some(self.to_string())
    }
    fn log_summary(&self) -> bool {
        false
    }
}

/// Reads a track for dumping.
pub fn track_dump(path: &Path, up_axis: Option<UpAxis>) -> Result<TrackDump> {
    let t = read_track_as(path, up_axis)?;
    Ok(TrackDump {
        frames: t.frames,
        names: t.names,
        time_codes_per_second: t.time_codes_per_second,
        meters_per_unit: t.units.meters_per_unit,
        up_axis: t.units.up_axis.token(),
        positions: t.positions,
    })
}

/// One channel of a puppet.
#[derive(Debug, Clone, Serialize)]
pub struct ChannelInfo {
    /// Its name.
    pub name: String,
    /// Points its targets move.
    pub points: usize,
    /// In-betweens, `name@weight`.
    pub inbetweens: Vec<String>,
}

/// `fdls rig info`: what fdls reads of a puppet.
#[derive(Debug, Clone, Serialize)]
pub struct RigInfo {
    /// The puppet file.
    pub puppet: PathBuf,
    /// Its SkelRoot.
    pub skel_root: String,
    /// Its Skeleton.
    pub skeleton: Option<String>,
    /// Where weights are written.
    pub animation: Option<String>,
    /// Bound meshes.
    pub meshes: Vec<String>,
    /// Points of all meshes.
    pub points: usize,
    /// Metres per unit.
    pub meters_per_unit: f64,
    /// Up axis.
    pub up_axis: &'static str,
    /// The channels.
    pub channels: Vec<ChannelInfo>,
    /// Correctives and their driver channels.
    pub correctives: Vec<(String, Vec<String>)>,
}

impl std::fmt::Display for RigInfo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "puppet      {}", self.puppet.display())?;
        writeln!(f, "skel root   {}", self.skel_root)?;
        writeln!(f, "skeleton    {}", self.skeleton.as_deref().unwrap_or("-"))?;
        writeln!(
            f,
            "animation   {}",
            self.animation
                .as_deref()
                .unwrap_or("- (no skel:animationSource)")
        )?;
        writeln!(f, "meshes      {}", self.meshes.join(", "))?;
        writeln!(f, "points      {}", self.points)?;
        writeln!(
            f,
            "units       metersPerUnit {} upAxis {}",
            self.meters_per_unit, self.up_axis
        )?;
        writeln!(f, "channels    {}", self.channels.len())?;
        for c in &self.channels {
            let ib = if c.inbetweens.is_empty() {
                String::new()
            } else {
                format!("  inbetweens {}", c.inbetweens.join(" "))
            };
            writeln!(f, "  {:<20} {:>6} points{ib}", c.name, c.points)?;
        }
        write!(f, "correctives {}", self.correctives.len())?;
        for (name, drivers) in &self.correctives {
            write!(f, "\n  {:<20} drivers {}", name, drivers.join(" x "))?;
        }
        Ok(())
    }
}

impl super::Outcome for RigInfo {
    fn data(&self) -> Option<String> {
        Some(self.to_string())
    }
    fn log_summary(&self) -> bool {
        false
    }
}

/// Reads a puppet and describes it.
pub fn rig_info(path: &Path) -> Result<RigInfo> {
    let p = crate::rig::read::read_puppet(path)?;
    let channels = p
        .channels
        .iter()
        .map(|c| ChannelInfo {
            name: c.name.clone(),
            points: c.parts.iter().map(|s| s.offsets.len()).sum(),
            inbetweens: c
                .parts
                .iter()
                .flat_map(|s| {
                    s.inbetweens
                        .iter()
                        .map(|i| format!("{}@{}", i.name, i.weight))
                })
                .collect(),
        })
        .collect();
    let correctives = p
        .correctives
        .iter()
        .map(|c| {
            let d = c
                .drivers
                .iter()
                .map(|&i| p.channels[i].name.clone())
                .collect();
            (c.name.clone(), d)
        })
        .collect();
    Ok(RigInfo {
        puppet: path.to_path_buf(),
        skel_root: p.paths.skel_root.clone(),
        skeleton: p.paths.skeleton.clone(),
        animation: p.paths.animation.clone(),
        meshes: p.paths.meshes.clone(),
        points: p.rest.len(),
        meters_per_unit: p.units.meters_per_unit,
        up_axis: p.units.up_axis.token(),
        channels,
        correctives,
    })
}

/// `fdls rig eval`: g(w) on the whole mesh, written as JSON.
#[derive(Debug, Clone, Serialize)]
pub struct RigEvalOutcome {
    /// The points file written.
    pub points: PathBuf,
    /// How many points.
    pub count: usize,
}

impl std::fmt::Display for RigEvalOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "fdls: {} points -> {}",
            self.count,
            self.points.display()
        )
    }
}

impl super::Outcome for RigEvalOutcome {}

/// Evaluates the puppet at the weights of a JSON object `{channel: weight}`.
pub fn rig_eval(puppet: &Path, weights: &Path, out: &Path) -> Result<RigEvalOutcome> {
    crate::provenance::check_outputs(&[out], &[puppet, weights])?;
    if out.exists() {
        if !is_points_json(out) {
            return Err(crate::base::error::NotOurs {
                path: out.to_path_buf(),
                why: "not a JSON array of points".into(),
            }
            .into());
        }
        crate::provenance::check_writable(out)?;
    }
    let p = crate::rig::read::read_puppet(puppet)?;
    let text = std::fs::read_to_string(weights)
        .with_context(|| format!("{}: cannot read", weights.display()))?;
    let map: BTreeMap<String, f64> = serde_json::from_str(&text).with_context(|| {
        format!(
            "{}: not a JSON object of channel weights",
            weights.display()
        )
    })?;
    let mut w = vec![0.0; p.channels.len()];
    for (k, v) in map {
        let i = p.channel_index(&k).with_context(|| {
            format!(
                "{}: {k:?} is not a channel of {}",
                weights.display(),
                puppet.display()
            )
        })?;
        w[i] = v;
    }
    let pts = p.evaluate(&w);
    crate::atomic::write_file(out, serde_json::to_string(&pts)?.as_bytes())?;
    Ok(RigEvalOutcome {
        points: out.to_path_buf(),
        count: pts.len(),
    })
}

/// Whether `path` holds what `rig eval` writes: a JSON array of points.
fn is_points_json(path: &Path) -> bool {
    std::fs::read_to_string(path)
        .ok()
        .and_then(|t| serde_json::from_str::<Vec<[f64; 3]>>(&t).ok())
        .is_some()
}

/// `fdls abc ls` / `abc dump`: text or JSON about an Alembic archive.
#[derive(Debug, Clone, Serialize)]
pub struct AbcReport {
    /// The archive.
    pub archive: PathBuf,
    /// The listing (`ls`) or the object's JSON (`dump`).
    pub text: String,
}

impl std::fmt::Display for AbcReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.text.trim_end())
    }
}

impl super::Outcome for AbcReport {
    fn data(&self) -> Option<String> {
        Some(self.to_string())
    }
    fn log_summary(&self) -> bool {
        false
    }
}

/// Lists an archive's objects, properties and time samplings.
pub fn abc_ls(file: &Path) -> Result<AbcReport> {
    let a = crate::alembic::Archive::open(file)?;
    Ok(AbcReport {
        archive: file.to_path_buf(),
        text: crate::alembic::describe(&a)?,
    })
}

/// What fdls decodes for one object.
pub fn abc_dump(file: &Path, object: &str) -> Result<AbcReport> {
    let a = crate::alembic::Archive::open(file)?;
    Ok(AbcReport {
        archive: file.to_path_buf(),
        text: crate::alembic::dump_object(&a, object)?.to_string(),
    })
}
