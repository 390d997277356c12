//! USD marker tracks, in the two layouts trackers write:
//!
//! - a UsdGeom.Points prim with time-sampled `points` and `ids`, where `ids`
//!   index the prim's `uniform token[] markerNames` and a marker absent from a
//!   frame is occluded there (without `ids`, points are in `markerNames` order);
//! - one Xform per marker, named after it, with a time-sampled transform;
//!   `visibility = "invisible"` at a frame means occluded.

use std::path::Path;

use anyhow::{bail, Context, Result};
use openusd::sdf::Value;
use openusd::usd::{PrimPredicate, Stage, TimeCode};
use openusd_schemas::geom::XformCache;

use super::MarkerTrack;
use crate::usdio;

pub fn read(file: &Path) -> Result<MarkerTrack> {
    let stage = usdio::open_stage(file)?;
    let units = usdio::stage_units(&stage, file)?;
    let tcps = stage
        .stage_metadata("timeCodesPerSecond")
        .ok()
        .flatten()
        .and_then(|v| usdio::scalar_f64(&v))
        .unwrap_or(24.0);
    let mut prims = Vec::new();
    stage.traverse(PrimPredicate::DEFAULT, |p| {
        prims.push(p.as_str().to_string())
    })?;
    let typed = |p: &str, t: &str| {
        stage
            .prim(p)
            .ok()
            .and_then(|pr| pr.type_name().ok().flatten())
            .map(|n| n.as_str() == t)
            .unwrap_or(false)
    };
    // Points layout: a Points prim with markerNames; else the Xform layout.
    let (names, frames, positions) = match prims
        .iter()
        .find(|p| typed(p, "Points") && has(&stage, p, "markerNames"))
    {
        Some(points_prim) => read_points(&stage, points_prim)
            .with_context(|| format!("{}: {points_prim}", file.display()))?,
        None => {
            let group = find_xform_group(&stage, &prims, &typed).with_context(|| {
                format!(
                    "{}: no marker track found: expected a Points prim with `markerNames`, or an Xform holding one Xform per marker",
                    file.display()
                )
            })?;
            read_xforms(&stage, group).with_context(|| format!("{}: {group}", file.display()))?
        }
    };
    Ok(MarkerTrack {
        file: file.to_path_buf(),
        names,
        frames,
        positions,
        units,
        time_codes_per_second: tcps,
        content_hash: crate::provenance::file_hash(file)?,
    })
}

/// The Xform whose children are all leaf Xforms: one per marker.
fn find_xform_group<'a>(
    stage: &Stage,
    prims: &'a [String],
    typed: &dyn Fn(&str, &str) -> bool,
) -> Option<&'a String> {
    prims.iter().find(|p| {
        typed(p, "Xform")
            && stage
                .prim(p.as_str())
                .map(|pr| pr.children().unwrap_or_default())
                .map(|c| {
                    !c.is_empty()
                        && c.iter().all(|ch| {
                            ch.type_name()
                                .ok()
                                .flatten()
                                .map(|t| t.as_str() == "Xform")
                                .unwrap_or(false)
                                && ch.children().map(|cc| cc.is_empty()).unwrap_or(false)
                        })
                })
                .unwrap_or(false)
    })
}

fn has(stage: &Stage, prim: &str, attr: &str) -> bool {
    stage
        .prim(prim)
        .map(|p| p.attribute(attr).has_authored_value().unwrap_or(false))
        .unwrap_or(false)
}

type Track = (Vec<String>, Vec<f64>, Vec<Vec<Option<[f64; 3]>>>);

fn read_points(stage: &Stage, prim: &str) -> Result<Track> {
    let p = stage.prim(prim)?;
    let names = p
        .attribute("markerNames")
        .get::<Value>()?
        .and_then(|v| usdio::token_array(&v))
        .context("markerNames is not a token[]")?;
    let pts_attr = p.attribute("points");
    let ids_attr = p.attribute("ids");
    let samples = pts_attr.time_samples()?.unwrap_or_default();
    if samples.is_empty() {
        bail!("`points` has no time samples: the shot is empty");
    }
    let id_samples = ids_attr.time_samples()?.unwrap_or_default();
    let static_ids = ids_attr.get::<Value>()?.and_then(|v| usdio::int_array(&v));
    let mut frames = Vec::with_capacity(samples.len());
    let mut positions = Vec::with_capacity(samples.len());
    for (t, v) in &samples {
        let pts = usdio::vec3_array(v)
            .with_context(|| format!("points at frame {t} is not a point array"))?;
        let ids = match id_samples
            .iter()
            .find(|(ti, _)| crate::base::frames::same_frame(*ti, *t))
        {
            Some((_, iv)) => Some(
                usdio::int_array(iv)
                    .with_context(|| format!("ids at frame {t} is not an int array"))?,
            ),
            None if !id_samples.is_empty() => bail!("frame {t} has points but no ids sample"),
            None => static_ids.clone(),
        };
        let row = super::row_from_ids(&names, &pts, ids.as_deref(), &format!("frame {t}"))?;
        frames.push(*t);
        positions.push(row);
    }
    Ok((names, frames, positions))
}

fn read_xforms(stage: &Stage, group: &str) -> Result<Track> {
    let g = stage.prim(group)?;
    let children = g.children()?;
    let names: Vec<String> = children
        .iter()
        .map(|c| c.path().name().unwrap_or_default().to_string())
        .collect();
    // Frames: the union of every marker's transform sample times.
    let mut times: Vec<f64> = Vec::new();
    for c in &children {
        for prop in c.authored_property_names()? {
            if prop.as_str().starts_with("xformOp:") {
                times.extend(c.attribute(prop.as_str()).time_sample_times()?);
            }
        }
    }
    times.sort_by(f64::total_cmp);
    times.dedup();
    if times.is_empty() {
        bail!("no marker has a time-sampled transform: the shot is empty");
    }
    let mut positions = vec![vec![None; names.len()]; times.len()];
    let mut cache = XformCache::new(None);
    for (fi, &t) in times.iter().enumerate() {
        cache.set_time(Some(TimeCode::new(t)));
        for (mi, c) in children.iter().enumerate() {
            let vis = c
                .attribute("visibility")
                .get_at::<Value>(Some(TimeCode::new(t)))?
                .and_then(|v| usdio::token(&v));
            if vis.as_deref() == Some("invisible") {
                continue;
            }
            let m = cache
                .local_to_world_transform(c)
                .map_err(|e| anyhow::anyhow!("{}: transform at frame {t}: {e}", c.path()))?;
            // Row-major with translation in the last row (USD convention).
            positions[fi][mi] = Some([m.0[12], m.0[13], m.0[14]]);
        }
    }
    Ok((names, times, positions))
}
