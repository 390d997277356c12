//! The connected pieces of a puppet's mesh, and the markers that lie close
//! to a piece other than their own.
//!
//! A production head mesh is several pieces: the skin, and the eyeballs,
//! the eyes' occlusion shells, the teeth and the tongue, some of them a
//! fraction of a millimetre under the lid or lip skin. A marker painted
//! there follows the skin, but where the day's mask lands it that far off,
//! it takes the motion of whatever piece is nearest (on the ICT head the
//! right upper-lid marker lies 0.15 mm from a piece that eyeBlink_R does not
//! move). `fdls rig coverage` lists such markers, so a layout can be checked
//! before any capture.

use std::collections::HashMap;

use super::markers::{closest_on_mesh, interp, Attachment, MarkerSet};
use super::Puppet;
use crate::base::vec3::{norm, sub};

/// Per vertex, the piece of the mesh it belongs to: vertices joined by
/// faces, and vertices at one position joined too (a UV seam splits a vertex
/// in two without splitting the surface). Pieces are numbered by their first
/// vertex.
pub fn pieces(points: &[[f64; 3]], tris: &[[u32; 3]]) -> Vec<u32> {
    let mut parent: Vec<u32> = (0..points.len() as u32).collect();
    fn root(parent: &mut [u32], mut i: u32) -> u32 {
        while parent[i as usize] != i {
            let up = parent[parent[i as usize] as usize];
            parent[i as usize] = up;
            i = up;
        }
        i
    }
    let join = |parent: &mut Vec<u32>, a: u32, b: u32| {
        let (ra, rb) = (root(parent, a), root(parent, b));
        if ra != rb {
            // The smaller index is the root, so numbering never depends on order.
            parent[ra.max(rb) as usize] = ra.min(rb);
        }
    };
    let mut at: HashMap<[u64; 3], u32> = HashMap::new();
    for (v, p) in points.iter().enumerate() {
        let first = *at.entry(p.map(f64::to_bits)).or_insert(v as u32);
        join(&mut parent, first, v as u32);
    }
    for t in tris {
        join(&mut parent, t[0], t[1]);
        join(&mut parent, t[0], t[2]);
    }
    (0..points.len() as u32)
        .map(|v| root(&mut parent, v))
        .collect()
}

/// A marker that lies close to another piece of the mesh than its own.
#[derive(Debug, Clone, serde::Serialize)]
pub struct NearOtherPiece {
    /// The marker.
    pub marker: String,
    /// How far the other piece's surface is, mm.
    pub distance_mm: f64,
    /// How many vertices that piece has.
    pub piece_points: usize,
    /// The channel whose motion differs most between the marker's point and
    /// the other piece's nearest point, at full weight.
    pub channel: String,
    /// That channel's motion of the marker, mm.
    pub marker_motion_mm: f64,
    /// How much the other piece's nearest point's motion differs, mm.
    pub difference_mm: f64,
}

/// A piece whose motion differs from the marker's by less than this, mm,
/// under every channel is no hazard (a pupil beside its eye's shell).
const SAME_MOTION_MM: f64 = 0.1;

/// The markers within `within_mm` of a piece of the mesh other than the
/// one they are attached to and moving otherwise, nearest first.
pub fn markers_near_other_pieces(
    puppet: &Puppet,
    markers: &MarkerSet,
    within_mm: f64,
) -> Vec<NearOtherPiece> {
    let piece = pieces(&puppet.rest, &puppet.triangles);
    let mut size: HashMap<u32, usize> = HashMap::new();
    for &p in &piece {
        *size.entry(p).or_default() += 1;
    }
    let mm = puppet.units.mm_per_unit();
    let reach = within_mm / mm;
    let mut out: Vec<NearOtherPiece> = markers
        .attachments
        .iter()
        .zip(&markers.names)
        .filter_map(|(a, name)| {
            let own = piece[a.triangle[0] as usize];
            let point = interp(&puppet.rest, a);
            let other = nearest_on_other_pieces(puppet, &piece, own, point, reach)?;
            let (channel, marker_motion, difference) = largest_difference(puppet, a, &other);
            if difference * mm < SAME_MOTION_MM {
                return None;
            }
            Some(NearOtherPiece {
                marker: name.clone(),
                distance_mm: other.distance * mm,
                piece_points: size[&piece[other.triangle[0] as usize]],
                channel,
                marker_motion_mm: marker_motion * mm,
                difference_mm: difference * mm,
            })
        })
        .collect();
    out.sort_by(|x, y| x.distance_mm.total_cmp(&y.distance_mm));
    out
}

/// The point of another piece than `own` closest to `point`, if one is
/// within `reach` (puppet units).
fn nearest_on_other_pieces(
    puppet: &Puppet,
    piece: &[u32],
    own: u32,
    point: [f64; 3],
    reach: f64,
) -> Option<Attachment> {
    // A triangle whose box is beyond reach holds no point within it.
    let candidates = (0..puppet.triangles.len()).filter(|&i| {
        let t = puppet.triangles[i];
        let [a, b, c] = t.map(|v| puppet.rest[v as usize]);
        piece[t[0] as usize] != own
            && (0..3).all(|d| {
                a[d].min(b[d]).min(c[d]) <= point[d] + reach
                    && a[d].max(b[d]).max(c[d]) >= point[d] - reach
            })
    });
    let best = closest_on_mesh(&puppet.rest, &puppet.triangles, point, candidates);
    (best.distance <= reach).then_some(best)
}

/// The channel whose full-weight motion differs most between the two
/// surface points, its motion at the first, and that difference (puppet
/// units).
fn largest_difference(puppet: &Puppet, own: &Attachment, other: &Attachment) -> (String, f64, f64) {
    let vertices: Vec<u32> = own
        .triangle
        .iter()
        .chain(&other.triangle)
        .copied()
        .collect();
    let subset = super::markers::puppet_subset(puppet, &vertices);
    let motion = |c: &super::Channel, first: usize, bary: &[f64; 3]| -> [f64; 3] {
        let mut m = [0.0; 3];
        for part in &c.parts {
            for (b, o) in bary.iter().zip(&part.offsets[first..first + 3]) {
                for (m, v) in m.iter_mut().zip(o) {
                    *m += b * v;
                }
            }
        }
        m
    };
    let mut best = (String::new(), 0.0, 0.0);
    for c in &subset.channels {
        let (mine, theirs) = (
            motion(c, 0, &own.barycentric),
            motion(c, 3, &other.barycentric),
        );
        let difference = norm(sub(mine, theirs));
        if difference > best.2 {
            best = (c.name.clone(), norm(mine), difference);
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn faces_and_shared_positions_join_vertices_into_pieces() {
        // Two triangles sharing an edge through a seam (vertices 2 and 3 at
        // one position, as are 1 and 4), and a third triangle apart.
        let points = [
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 1.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.0, 1.0, 0.0],
            [5.0, 5.0, 0.0],
            [6.0, 5.0, 0.0],
            [5.0, 6.0, 0.0],
        ];
        let tris = [[0, 1, 2], [3, 4, 5], [6, 7, 8]];
        assert_eq!(pieces(&points, &tris), vec![0, 0, 0, 0, 0, 0, 6, 6, 6]);
    }

    #[test]
    fn a_marker_over_a_shell_that_moves_otherwise_is_listed() {
        // Skin (a 1 cm square that "blink" moves 3 mm down), a still shell
        // 0.2 mm under it, and a still square 5 mm under that; centimetres.
        let square = |z: f64| [[0.0, 0.0, z], [1.0, 0.0, z], [0.0, 1.0, z], [1.0, 1.0, z]];
        let rest: Vec<[f64; 3]> = [0.0, -0.02, -0.52].into_iter().flat_map(square).collect();
        let triangles = (0..3u32)
            .flat_map(|p| {
                [
                    [4 * p, 4 * p + 1, 4 * p + 2],
                    [4 * p + 1, 4 * p + 3, 4 * p + 2],
                ]
            })
            .collect();
        let mut offsets = vec![[0.0; 3]; 12];
        offsets[..4].fill([0.0, -0.3, 0.0]);
        let blink = super::super::Channel {
            name: "blink".into(),
            parts: vec![super::super::Shape {
                point_indices: None,
                offsets,
                inbetweens: Vec::new(),
            }],
        };
        let puppet = Puppet::for_tests(rest, triangles, vec![blink]);
        let neutral = super::super::markers::NeutralMarkers {
            file: "markers.usda".into(),
            prim: "/M".into(),
            names: vec!["lid".into(), "deep".into()],
            positions: vec![[0.5, 0.4, 0.0], [0.5, 0.4, -0.52]],
            units: puppet.units,
            content_hash: String::new(),
        };
        let markers = MarkerSet::attach(&puppet, &neutral).unwrap();
        let near = markers_near_other_pieces(&puppet, &markers, 1.0);
        // The deep marker's nearest other piece is 5 mm off: not listed.
        assert_eq!(near.len(), 1, "{near:?}");
        let lid = &near[0];
        assert_eq!(
            (lid.marker.as_str(), lid.channel.as_str()),
            ("lid", "blink")
        );
        assert_eq!(lid.piece_points, 4);
        assert!((lid.distance_mm - 0.2).abs() < 1e-9, "{}", lid.distance_mm);
        assert!((lid.marker_motion_mm - 3.0).abs() < 1e-9);
        assert!((lid.difference_mm - 3.0).abs() < 1e-9);
        // Within 0.1 mm nothing is that near.
        assert!(markers_near_other_pieces(&puppet, &markers, 0.1).is_empty());
    }
}
