//! The sample's neutral markers: painted at mesh vertices, so they lie on
//! the neutral surface.

use std::path::Path;

use anyhow::Result;

use super::face::{nearest_vertex, Face, MARKERS};
use super::sample_layer;
use crate::layers::track::marker_points;
use crate::usdio::{self, tokens, AttrSpec};

/// Writes the neutral markers; returns the vertex each marker is painted at.
pub(super) fn write_neutral_markers(path: &Path, face: &Face) -> Result<Vec<usize>> {
    let names: Vec<String> = MARKERS.iter().map(|m| m.0.to_string()).collect();
    let vertex: Vec<usize> = MARKERS
        .iter()
        .map(|&(_, u, v)| nearest_vertex(u, v))
        .collect();
    let neutral: Vec<[f64; 3]> = vertex.iter().map(|&k| face.rest[k]).collect();
    let mut m = sample_layer("Face");
    marker_points(&mut m, "/Face/Markers", &names)?;
    m.attr(
        "/Face/Markers",
        AttrSpec::new(tokens::POINTS, "point3f[]"),
        usdio::point3f_vec(&neutral),
    )?;
    m.write(path)?;
    Ok(vertex)
}
