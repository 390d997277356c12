//! Marker tracks out: a track fdls has prepared (stabilised into head space)
//! written as a USD Points track that every fdls command and any USD tool
//! reads: time-sampled `points` and `ids` (occluded markers left out of a
//! frame), `markerNames` naming the ids, in the puppet's units and up axis.

use std::path::Path;

use anyhow::{bail, Result};
use openusd::sdf::{Specifier, Value};

use crate::capture::AlignedTrack;
use crate::provenance::{check_overwritable, Provenance};
use crate::usdio::{self, tokens, AttrSpec, LayerBuilder, LayerMeta};

/// The prim the track's points are written to.
pub const TRACK_PRIM: &str = "/Track/Markers";

/// A Points prim at `path` (under a typeless root) carrying the marker names:
/// the layout of neutral marker sets and Points tracks.
pub fn marker_points(b: &mut LayerBuilder, path: &str, names: &[String]) -> Result<()> {
    let root = &path[..path[1..].find('/').map(|i| i + 1).unwrap_or(path.len())];
    b.prim(root, Specifier::Def, None)?;
    b.prim(path, Specifier::Def, Some(tokens::POINTS_TYPE))?;
    b.attr(
        path,
        AttrSpec::new(tokens::MARKER_NAMES, "token[]")
            .uniform()
            .custom(),
        usdio::tokens(names),
    )?;
    Ok(())
}

/// Writes `track` (markers named `names`) atomically, refusing to replace a
/// file fdls did not write.
pub fn write_track_layer(
    path: &Path,
    track: &AlignedTrack,
    names: &[String],
    meta: LayerMeta,
    prov: &Provenance,
) -> Result<()> {
    check_overwritable(path)?;
    if track.frames.is_empty() {
        bail!(
            "{}: nothing to write: the track has no frames",
            path.display()
        );
    }
    let mut b = LayerBuilder::new();
    b.time_and_units(&track.frames, meta);
    b.layer_meta(tokens::DEFAULT_PRIM, Value::Token("Track".into()));
    b.layer_meta(tokens::CUSTOM_LAYER_DATA, prov.to_custom_layer_data(path));
    marker_points(&mut b, TRACK_PRIM, names)?;
    let (mut pts, mut ids) = (Vec::new(), Vec::new());
    for (&f, row) in track.frames.iter().zip(&track.x) {
        let seen: Vec<(i64, [f64; 3])> = row
            .iter()
            .enumerate()
            .filter_map(|(m, p)| Some((m as i64, (*p)?)))
            .collect();
        let p: Vec<[f64; 3]> = seen.iter().map(|s| s.1).collect();
        pts.push((f, usdio::point3f_vec(&p)));
        ids.push((f, Value::Int64Vec(seen.iter().map(|s| s.0).collect())));
    }
    b.attr_samples(TRACK_PRIM, tokens::POINTS, "point3f[]", pts)?;
    b.attr_samples(TRACK_PRIM, tokens::IDS, "int64[]", ids)?;
    b.write(path)
}
