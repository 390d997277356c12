//! Alembic marker tracks, in either layout trackers and Maya export:
//!
//! - a Points object: `P` and `.pointIds` per sample, the ids indexing a
//!   `markerNames` string array (user properties or arbGeomParams); the point
//!   count drops while a marker is occluded;
//! - one Xform per marker under a group (Maya locators), named after the
//!   marker, with its op stack evaluated up the hierarchy (`.inherits`
//!   honoured); `visible = 0` at a frame means occluded.
//!
//! Frame numbers are sample time × frames per second, where the rate is the
//! archive's own (`_ai_DCC_FPS`, the DCC frame rate writers record) or, failing that, the
//! track's uniform time sampling.

use std::path::Path;

use anyhow::{bail, Context, Result};

use super::MarkerTrack;
use crate::alembic::archive::{Archive, ObjectHeader, TimeSampling};
use crate::alembic::geom::{self, XformChain, XformReader};
use crate::base::units::{StageUnits, UpAxis};

pub fn read(file: &Path) -> Result<MarkerTrack> {
    // Hash the file for provenance while decoding it.
    let (hash, track) = rayon::join(
        || crate::provenance::file_hash(file),
        || Archive::open(file).and_then(|a| from_archive(&a)),
    );
    let mut track = crate::base::error::naming_file(track, file)?;
    track.content_hash = hash?;
    Ok(track)
}

/// The marker track of an opened archive (its `content_hash` left empty).
pub fn from_archive(a: &Archive) -> Result<MarkerTrack> {
    let f = a.ogawa.file.display().to_string();
    let mut objects: Vec<(ObjectHeader, Vec<ObjectHeader>)> = Vec::new();
    a.walk(|o, parents| {
        objects.push((o.clone(), parents.to_vec()));
        Ok(())
    })?;
    if let Some((obj, _)) = objects
        .iter()
        .find(|(o, _)| o.schema().starts_with("AbcGeom_Points"))
    {
        return points_track(a, obj, &f);
    }
    // Locators: the Xform group whose children are leaf Xforms.
    let is_xform = |o: &ObjectHeader| o.schema().starts_with("AbcGeom_Xform");
    let leaf = |o: &ObjectHeader| {
        is_xform(o)
            && a.children(o)
                .map(|cc| cc.iter().all(|x| !is_xform(x)))
                .unwrap_or(false)
    };
    let group = objects.iter().find(|(o, _)| {
        is_xform(o)
            && a.children(o)
                .map(|c| !c.is_empty() && c.iter().all(leaf))
                .unwrap_or(false)
    });
    let Some((group, parents)) = group else {
        bail!("{f}: no marker track found: expected a Points object with markerNames, or an Xform group holding one Xform (locator) per marker");
    };
    locator_track(a, group, parents, &f)
}

/// Alembic has no unit metadata; trackers and Maya write centimetres, Y up.
fn archive_units(a: &Archive) -> StageUnits {
    StageUnits {
        meters_per_unit: archive_meters_per_unit(a),
        up_axis: UpAxis::Y,
    }
}

/// A Points object's samples, rows named by its `markerNames` and `.pointIds`.
fn points_track(a: &Archive, obj: &ObjectHeader, f: &str) -> Result<MarkerTrack> {
    let names = geom::marker_names(a, obj)?.with_context(|| {
        format!(
            "{f}: Points {} has no markerNames (user property or arbGeomParam) to name its points",
            obj.full_name
        )
    })?;
    let s = geom::read_points(a, obj).with_context(|| format!("{f}: {}", obj.full_name))?;
    if s.times.is_empty() {
        bail!(
            "{f}: Points {} has no samples: the shot is empty",
            obj.full_name
        );
    }
    let fps = frame_rate(a, &s.time_sampling).with_context(|| format!("{f}: {}", obj.full_name))?;
    use rayon::prelude::*;
    let positions: Vec<Vec<Option<[f64; 3]>>> = s
        .positions
        .par_iter()
        .zip(&s.ids)
        .enumerate()
        .map(|(i, (pts, ids))| {
            super::row_from_ids(&names, pts, ids.as_deref(), &format!("{f}: sample {i}"))
        })
        .collect::<Result<_>>()?;
    Ok(MarkerTrack {
        file: a.ogawa.file.clone(),
        names,
        frames: s.times.iter().map(|&t| to_frame(t, fps)).collect(),
        positions,
        units: archive_units(a),
        time_codes_per_second: fps,
        content_hash: String::new(),
    })
}

/// One locator per marker under `group`: world positions at every sample
/// time of any of them, composed with the group's ancestors.
fn locator_track(
    a: &Archive,
    group: &ObjectHeader,
    parents: &[ObjectHeader],
    f: &str,
) -> Result<MarkerTrack> {
    let markers = a.children(group)?;
    let mut chain: Vec<ObjectHeader> = parents.iter().skip(1).cloned().collect();
    chain.push(group.clone());
    let chains: Vec<(XformChain, XformReader)> = markers
        .iter()
        .map(|m| {
            let mut c = chain.clone();
            c.push(m.clone());
            Ok((
                XformChain::new(a, &c)?,
                XformReader::new(a, m).with_context(|| format!("{f}: {}", m.full_name))?,
            ))
        })
        .collect::<Result<_>>()?;
    let driver = chains
        .iter()
        .map(|(_, r)| r)
        .max_by_key(|r| r.num_samples)
        .unwrap();
    let fps = frame_rate(a, &driver.time_sampling)?;
    let mut times: Vec<f64> = Vec::new();
    for (_, r) in &chains {
        for i in 0..r.num_samples {
            times.push(r.time_sampling.time(i as usize).context("sample time")?);
        }
    }
    times.sort_by(f64::total_cmp);
    times.dedup_by(|x, y| (*x - *y).abs() < 1e-9);
    if times.is_empty() {
        bail!("{f}: the locators have no samples: the shot is empty");
    }
    let mut positions = Vec::with_capacity(times.len());
    for &t in &times {
        let mut row = Vec::with_capacity(chains.len());
        for (c, r) in &chains {
            if r.hidden_at(a, t)? {
                row.push(None);
                continue;
            }
            let w = c.world_at(a, t)?;
            row.push(Some([w[0][3], w[1][3], w[2][3]]));
        }
        positions.push(row);
    }
    Ok(MarkerTrack {
        file: a.ogawa.file.clone(),
        names: markers.iter().map(|m| m.name.clone()).collect(),
        frames: times.iter().map(|&t| to_frame(t, fps)).collect(),
        positions,
        units: archive_units(a),
        time_codes_per_second: fps,
        content_hash: String::new(),
    })
}

fn archive_meters_per_unit(a: &Archive) -> f64 {
    ["metersPerUnit", "meters_per_unit"]
        .iter()
        .find_map(|k| a.meta.get(k))
        .and_then(|v| v.parse().ok())
        .filter(|&v: &f64| v > 0.0)
        .unwrap_or(0.01)
}

fn frame_rate(a: &Archive, ts: &TimeSampling) -> Result<f64> {
    for key in ["_ai_DCC_FPS", "fps", "framesPerSecond", "FramesPerSecond"] {
        if let Some(v) = a
            .meta
            .get(key)
            .and_then(|v| v.parse::<f64>().ok())
            .filter(|v| *v > 0.0)
        {
            return Ok(v);
        }
    }
    ts.rate().context(
        "the time sampling is acyclic and the archive names no fps, so frame numbers are unknown",
    )
}

/// Frame number of a sample time; snapped to integers where within 1e-6.
fn to_frame(t: f64, fps: f64) -> f64 {
    let f = t * fps;
    if (f - f.round()).abs() < 1e-6 {
        f.round()
    } else {
        f
    }
}
