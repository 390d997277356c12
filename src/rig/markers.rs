//! Neutral markers and their attachment to the puppet surface.
//!
//! Neutral markers are a UsdGeom.Points prim with `uniform token[]
//! markerNames`. Each marker is attached to its closest point on the puppet's
//! neutral surface (a triangle and barycentric weights). Because blend shapes
//! are linear in vertex offsets, restricting every target to the markers
//! through those weights is exact: [`MarkerSet::restrict`] returns a puppet
//! whose points are the puppet-snapped markers, so g(w) at the markers costs
//! a few hundred multiply-adds instead of a whole mesh.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use openusd::sdf::Value;
use openusd::usd::PrimPredicate;

use super::{Channel, Corrective, Puppet, Shape};
use crate::base::units::{StageUnits, UnitConversion};
use crate::base::vec3::{dot, sub};
use crate::usdio;

/// Neutral marker positions, in the puppet's units after [`MarkerSet::attach`].
#[derive(Debug, Clone)]
pub struct NeutralMarkers {
    /// The file.
    pub file: PathBuf,
    /// The Points prim.
    pub prim: String,
    /// Marker names.
    pub names: Vec<String>,
    /// Neutral positions, the file's units.
    pub positions: Vec<[f64; 3]>,
    /// The file's units.
    pub units: StageUnits,
    /// sha256 of the file.
    pub content_hash: String,
}

/// Where a marker sits on the puppet.
#[derive(Debug, Clone, Copy)]
pub struct Attachment {
    /// The triangle of the puppet's surface the marker sits on.
    pub triangle: [u32; 3],
    /// Its barycentric coordinates there.
    pub barycentric: [f64; 3],
    /// Distance from the neutral marker to the surface, puppet units.
    pub distance: f64,
}

/// The markers attached to a puppet.
#[derive(Debug, Clone)]
pub struct MarkerSet {
    /// Marker names.
    pub names: Vec<String>,
    /// Where each sits on the puppet.
    pub attachments: Vec<Attachment>,
    /// Index of each name.
    pub index: HashMap<String, usize>,
}

/// Reads neutral markers: a Points prim with `markerNames`.
pub fn read_neutral_markers(file: &Path) -> Result<NeutralMarkers> {
    crate::base::error::naming_file(read_neutral_layer(file), file)
}

fn read_neutral_layer(file: &Path) -> Result<NeutralMarkers> {
    let stage = usdio::open_stage(file)?;
    let units = usdio::stage_units(&stage, file)?;
    let f = file.display();
    let mut candidates = Vec::new();
    stage.traverse(PrimPredicate::DEFAULT, |p| {
        candidates.push(p.as_str().to_string())
    })?;
    let prim = candidates
        .into_iter()
        .find(|p| {
            stage
                .prim(p.as_str())
                .map(|pr| {
                    pr.attribute("markerNames")
                        .has_authored_value()
                        .unwrap_or(false)
                })
                .unwrap_or(false)
        })
        .with_context(|| {
            format!("{f}: no Points prim with `markerNames`: not a neutral marker file")
        })?;
    let p = stage.prim(prim.as_str())?;
    let names = p
        .attribute("markerNames")
        .get::<Value>()?
        .and_then(|v| usdio::token_array(&v))
        .with_context(|| format!("{f}: {prim}.markerNames is not a token[]"))?;
    let positions = p
        .attribute("points")
        .get::<Value>()?
        .and_then(|v| usdio::vec3_array(&v))
        .with_context(|| format!("{f}: {prim} has no (static) points: a neutral marker file holds one pose, is this a shot track?"))?;
    if names.len() != positions.len() {
        bail!(
            "{f}: {prim} has {} markerNames but {} points",
            names.len(),
            positions.len()
        );
    }
    if names.is_empty() {
        bail!("{f}: {prim} has no markers");
    }
    let mut seen = HashMap::new();
    for (i, n) in names.iter().enumerate() {
        if let Some(j) = seen.insert(n.as_str(), i) {
            bail!("{f}: marker name {n:?} appears twice (entries {j} and {i})");
        }
    }
    if let Some(i) = positions
        .iter()
        .position(|q| !q.iter().all(|c| c.is_finite()))
    {
        bail!("{f}: marker {} has a non-finite position", names[i]);
    }
    Ok(NeutralMarkers {
        file: file.to_path_buf(),
        prim,
        names,
        positions,
        units,
        content_hash: crate::provenance::file_hash(file)?,
    })
}

impl MarkerSet {
    /// Attaches each neutral marker to its closest point on the puppet's rest surface.
    pub fn attach(puppet: &Puppet, neutral: &NeutralMarkers) -> Result<MarkerSet> {
        if puppet.triangles.is_empty() {
            bail!(
                "{}: the puppet has no faces to attach markers to",
                puppet.paths.file.display()
            );
        }
        let conv = UnitConversion::new(neutral.units, puppet.units);
        use rayon::prelude::*;
        let surface = Surface::new(&puppet.rest, &puppet.triangles);
        let attachments: Vec<Attachment> = neutral
            .positions
            .par_iter()
            .map(|&p| surface.closest(conv.apply(p)))
            .collect();
        // A neutral marker far from the surface means the marker file does not
        // belong to this puppet (or its units are wrong): say so.
        let cm = 0.01 / puppet.units.meters_per_unit; // one centimetre in puppet units
        let far: Vec<String> = neutral
            .names
            .iter()
            .zip(&attachments)
            .filter(|(_, a)| a.distance > 0.5 * cm)
            .map(|(n, a)| format!("{n} ({:.1} mm)", a.distance / cm * 10.0))
            .collect();
        if far.len() * 2 > neutral.names.len() {
            bail!(
                "{}: most neutral markers lie far from the puppet surface of {} ({}); \
                 is this the right puppet, and are metersPerUnit/upAxis authored correctly?",
                neutral.file.display(),
                puppet.paths.file.display(),
                far[..far.len().min(5)].join(", ")
            );
        }
        if !far.is_empty() {
            log::warn!(
                "{} neutral markers lie over 5 mm from the surface: {}",
                far.len(),
                far.join(", ")
            );
        }
        let index = neutral
            .names
            .iter()
            .enumerate()
            .map(|(i, n)| (n.clone(), i))
            .collect();
        Ok(MarkerSet {
            names: neutral.names.clone(),
            attachments,
            index,
        })
    }

    /// How many markers.
    pub fn len(&self) -> usize {
        self.names.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.names.is_empty()
    }

    /// The puppet restricted to the marker positions (exact for blend shapes).
    pub fn restrict(&self, puppet: &Puppet) -> Puppet {
        restrict_to(puppet, &self.attachments)
    }
}

/// The puppet at a subset of its points, `keep` in order (exact, correctives
/// and in-betweens included): e.g. a decimated mesh for display.
pub fn puppet_subset(puppet: &Puppet, keep: &[u32]) -> Puppet {
    let at: Vec<Attachment> = keep
        .iter()
        .map(|&v| Attachment {
            triangle: [v, v, v],
            barycentric: [1.0, 0.0, 0.0],
            distance: 0.0,
        })
        .collect();
    restrict_to(puppet, &at)
}

/// The puppet at points given on its surface: g(w) there, for any w.
fn restrict_to(puppet: &Puppet, attachments: &[Attachment]) -> Puppet {
    let n = puppet.rest.len();
    let len = attachments.len();
    // vertex -> [(marker, weight)]
    let mut touches: HashMap<u32, Vec<(u32, f64)>> = HashMap::new();
    for (m, a) in attachments.iter().enumerate() {
        for k in 0..3 {
            touches
                .entry(a.triangle[k])
                .or_default()
                .push((m as u32, a.barycentric[k]));
        }
    }
    let rest = attachments
        .iter()
        .map(|a| interp(&puppet.rest, a))
        .collect();
    let restrict_shape = |s: &Shape| -> Shape {
        let map_offsets = |offs: &[[f64; 3]]| -> Vec<[f64; 3]> {
            let mut out = vec![[0.0; 3]; len];
            let mut add = |v: u32, o: &[f64; 3]| {
                if let Some(t) = touches.get(&v) {
                    for &(m, b) in t {
                        let q = &mut out[m as usize];
                        q[0] += b * o[0];
                        q[1] += b * o[1];
                        q[2] += b * o[2];
                    }
                }
            };
            match &s.point_indices {
                Some(ix) => ix.iter().zip(offs).for_each(|(&v, o)| add(v, o)),
                None => (0..n as u32).zip(offs).for_each(|(v, o)| add(v, o)),
            }
            out
        };
        Shape {
            point_indices: None,
            offsets: map_offsets(&s.offsets),
            inbetweens: s
                .inbetweens
                .iter()
                .map(|ib| super::Inbetween {
                    name: ib.name.clone(),
                    weight: ib.weight,
                    offsets: map_offsets(&ib.offsets),
                })
                .collect(),
        }
    };
    Puppet {
        paths: puppet.paths.clone(),
        units: puppet.units,
        rest,
        triangles: Vec::new(),
        channels: puppet
            .channels
            .iter()
            .map(|c| Channel {
                name: c.name.clone(),
                parts: c.parts.iter().map(&restrict_shape).collect(),
            })
            .collect(),
        correctives: puppet
            .correctives
            .iter()
            .map(|c| Corrective {
                name: c.name.clone(),
                drivers: c.drivers.clone(),
                parts: c.parts.iter().map(&restrict_shape).collect(),
            })
            .collect(),
        content_hash: puppet.content_hash.clone(),
    }
}

/// The attachment's point on the surface of `points`.
pub(super) fn interp(points: &[[f64; 3]], a: &Attachment) -> [f64; 3] {
    let mut p = [0.0; 3];
    for k in 0..3 {
        let v = points[a.triangle[k] as usize];
        for d in 0..3 {
            p[d] += a.barycentric[k] * v[d];
        }
    }
    p
}

/// A triangle mesh prepared for closest-point queries. Testing every
/// triangle (~50,000 on a production head) for each marker was a fifth of a
/// short solve's time; the surface passes through the closest vertex, so
/// only triangles whose bounding box is no farther than that vertex can hold
/// a closer point, and only those are tested, in the same order: the same
/// attachment as testing them all. A grid over the boxes finds them without
/// a test of every box (which still took 15 ms of each solve's 160).
struct Surface<'a> {
    points: &'a [[f64; 3]],
    tris: &'a [[u32; 3]],
    /// Per triangle, its bounding box: min then max per axis.
    boxes: Vec<[f64; 6]>,
    /// The vertices some triangle uses (a stray point is not on the surface).
    used: Vec<u32>,
    /// Rounding slack for the box test, puppet units.
    slack: f64,
    /// None where a box is not finite (every triangle is then tested).
    grid: Option<BoxGrid>,
}

/// A uniform grid of cells over triangles' bounding boxes: each cell lists,
/// ascending, the triangles whose box overlaps it.
struct BoxGrid {
    origin: [f64; 3],
    /// 1 / the cell's side.
    inv_cell: f64,
    dims: [usize; 3],
    /// Cell c's triangles are `tris[start[c]..start[c + 1]]`.
    start: Vec<u32>,
    tris: Vec<u32>,
}

impl BoxGrid {
    /// Cells about four times a typical box's size (a box then overlaps one
    /// or two), and no more cells than triangles (the fill is the cost).
    fn new(boxes: &[[f64; 6]]) -> Option<BoxGrid> {
        if boxes.is_empty() || boxes.iter().flatten().any(|v| !v.is_finite()) {
            return None;
        }
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        let mut size = 0.0;
        for b in boxes {
            for d in 0..3 {
                lo[d] = lo[d].min(b[d]);
                hi[d] = hi[d].max(b[d + 3]);
            }
            size += (b[3] - b[0]).max(b[4] - b[1]).max(b[5] - b[2]);
        }
        let extent = [0, 1, 2].map(|d| hi[d] - lo[d]);
        let widest = extent[0].max(extent[1]).max(extent[2]);
        let mut cell = (4.0 * size / boxes.len() as f64).max(widest * 1e-6);
        if !(cell > 0.0 && cell.is_finite()) {
            return None;
        }
        let dims_of = |cell: f64| extent.map(|e| (e / cell).floor().min(1e6) as usize + 1);
        while dims_of(cell).iter().product::<usize>() > boxes.len() + 64 {
            cell *= 1.5;
        }
        let mut grid = BoxGrid {
            origin: lo,
            inv_cell: 1.0 / cell,
            dims: dims_of(cell),
            start: Vec::new(),
            tris: Vec::new(),
        };
        // Counted, then filled in triangle order: each cell's list ascends.
        let n_cells: usize = grid.dims.iter().product();
        let mut count = vec![0u32; n_cells + 1];
        for b in boxes {
            grid.for_each_cell(b, |c| count[c + 1] += 1);
        }
        for c in 0..n_cells {
            count[c + 1] += count[c];
        }
        let mut next = count.clone();
        let mut tris = vec![0u32; count[n_cells] as usize];
        for (t, b) in boxes.iter().enumerate() {
            grid.for_each_cell(b, |c| {
                tris[next[c] as usize] = t as u32;
                next[c] += 1;
            });
        }
        (grid.start, grid.tris) = (count, tris);
        Some(grid)
    }

    /// Calls `f` with every cell that the box `b` (min then max per axis)
    /// overlaps, clamped to the grid.
    #[inline]
    fn for_each_cell(&self, b: &[f64; 6], mut f: impl FnMut(usize)) {
        let at = |v: f64, d: usize| {
            let i = ((v - self.origin[d]) * self.inv_cell) as usize; // saturates at 0
            i.min(self.dims[d] - 1)
        };
        let [nx, ny, _] = self.dims;
        let (x0, x1) = (at(b[0], 0), at(b[3], 0) + 1);
        let (y0, y1) = (at(b[1], 1), at(b[4], 1) + 1);
        let (z0, z1) = (at(b[2], 2), at(b[5], 2) + 1);
        for k in z0..z1 {
            for j in y0..y1 {
                let row = (k * ny + j) * nx;
                for i in x0..x1 {
                    f(row + i);
                }
            }
        }
    }

    /// The triangles whose boxes overlap a cell that the box `b` overlaps,
    /// ascending, each once: every triangle whose box meets `b`, and some
    /// near it.
    fn near(&self, b: &[f64; 6]) -> Vec<u32> {
        let mut out = Vec::new();
        self.for_each_cell(b, |c| {
            out.extend_from_slice(&self.tris[self.start[c] as usize..self.start[c + 1] as usize])
        });
        out.sort_unstable();
        out.dedup();
        out
    }
}

impl<'a> Surface<'a> {
    fn new(points: &'a [[f64; 3]], tris: &'a [[u32; 3]]) -> Surface<'a> {
        let boxes: Vec<[f64; 6]> = tris
            .iter()
            .map(|t| {
                let v = t.map(|i| points[i as usize]);
                let lo = [0, 1, 2].map(|d| v[0][d].min(v[1][d]).min(v[2][d]));
                let hi = [0, 1, 2].map(|d| v[0][d].max(v[1][d]).max(v[2][d]));
                [lo[0], lo[1], lo[2], hi[0], hi[1], hi[2]]
            })
            .collect();
        // Ascending, each once (a mask: sorting every corner took 2 ms).
        let mut is_used = vec![false; points.len()];
        for &i in tris.iter().flatten() {
            is_used[i as usize] = true;
        }
        let used: Vec<u32> = (0..points.len() as u32)
            .filter(|&i| is_used[i as usize])
            .collect();
        let extent = boxes
            .iter()
            .flatten()
            .filter(|v| v.is_finite())
            .fold(0.0f64, |m, v| m.max(v.abs()));
        let grid = BoxGrid::new(&boxes);
        Surface {
            points,
            tris,
            grid,
            boxes,
            used,
            slack: 1e-12 * extent.max(1e-300),
        }
    }

    /// The point of the surface closest to `p`.
    fn closest(&self, p: [f64; 3]) -> Attachment {
        // The nearest vertex by squared distance: the same minimum, as the
        // square root is monotonic.
        let d2 =
            |q: [f64; 3]| (q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2) + (q[2] - p[2]).powi(2);
        let reach = self
            .used
            .iter()
            .map(|&i| d2(self.points[i as usize]))
            .fold(f64::INFINITY, f64::min)
            .sqrt();
        let reach = reach * (1.0 + 1e-9) + self.slack;
        let all = 0..self.tris.len();
        if !reach.is_finite() {
            return closest_on_mesh(self.points, self.tris, p, all);
        }
        let r2 = reach * reach;
        let within = |t: &usize| {
            let b = &self.boxes[*t];
            let gap = |d: usize| (b[d] - p[d]).max(p[d] - b[d + 3]).max(0.0);
            gap(0).powi(2) + gap(1).powi(2) + gap(2).powi(2) <= r2
        };
        match &self.grid {
            Some(grid) => {
                let (lo, hi) = (p.map(|v| v - reach), p.map(|v| v + reach));
                let near = grid.near(&[lo[0], lo[1], lo[2], hi[0], hi[1], hi[2]]);
                closest_on_mesh(
                    self.points,
                    self.tris,
                    p,
                    near.iter().map(|&t| t as usize).filter(within),
                )
            }
            None => closest_on_mesh(self.points, self.tris, p, all.filter(within)),
        }
    }
}

/// The closest point to `p` on the triangles `candidates` (ascending
/// indices): the first of equally close ones.
pub(super) fn closest_on_mesh(
    points: &[[f64; 3]],
    tris: &[[u32; 3]],
    p: [f64; 3],
    candidates: impl Iterator<Item = usize>,
) -> Attachment {
    let mut best = Attachment {
        triangle: tris[0],
        barycentric: [1.0, 0.0, 0.0],
        distance: f64::INFINITY,
    };
    for i in candidates {
        let t = &tris[i];
        let (a, b, c) = (
            points[t[0] as usize],
            points[t[1] as usize],
            points[t[2] as usize],
        );
        let bary = closest_on_triangle(p, a, b, c);
        let q = [0, 1, 2].map(|d| bary[0] * a[d] + bary[1] * b[d] + bary[2] * c[d]);
        let dist = ((q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2) + (q[2] - p[2]).powi(2)).sqrt();
        if dist < best.distance {
            best = Attachment {
                triangle: *t,
                barycentric: bary,
                distance: dist,
            };
        }
    }
    best
}

/// Barycentric coordinates of the point of triangle abc closest to p
/// (the Voronoi-region walk of Ericson, Real-Time Collision Detection §5.1.5).
pub fn closest_on_triangle(p: [f64; 3], a: [f64; 3], b: [f64; 3], c: [f64; 3]) -> [f64; 3] {
    let ab = sub(b, a);
    let ac = sub(c, a);
    let ap = sub(p, a);
    let d1 = dot(ab, ap);
    let d2 = dot(ac, ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return [1.0, 0.0, 0.0];
    }
    let bp = sub(p, b);
    let d3 = dot(ab, bp);
    let d4 = dot(ac, bp);
    if d3 >= 0.0 && d4 <= d3 {
        return [0.0, 1.0, 0.0];
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return [1.0 - v, v, 0.0];
    }
    let cp = sub(p, c);
    let d5 = dot(ab, cp);
    let d6 = dot(ac, cp);
    if d6 >= 0.0 && d5 <= d6 {
        return [0.0, 0.0, 1.0];
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return [1.0 - w, 0.0, w];
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return [0.0, 1.0 - w, w];
    }
    let denom = 1.0 / (va + vb + vc);
    if !denom.is_finite() {
        return [1.0, 0.0, 0.0]; // degenerate triangle
    }
    let v = vb * denom;
    let w = vc * denom;
    [1.0 - v - w, v, w]
}

#[cfg(test)]
#[allow(clippy::float_cmp)] // exact by construction
mod tests {
    use super::*;
    #[test]
    fn closest_point_inside_and_outside() {
        let (a, b, c) = ([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]);
        let w = closest_on_triangle([0.25, 0.25, 3.0], a, b, c);
        assert!(
            (w[0] - 0.5).abs() < 1e-12
                && (w[1] - 0.25).abs() < 1e-12
                && (w[2] - 0.25).abs() < 1e-12
        );
        assert_eq!(
            closest_on_triangle([-1.0, -1.0, 0.0], a, b, c),
            [1.0, 0.0, 0.0]
        );
        let e = closest_on_triangle([0.5, -2.0, 0.0], a, b, c);
        assert!((e[1] - 0.5).abs() < 1e-12 && e[2] == 0.0);
    }

    /// Every query's attachment through the surface search equals the one
    /// from testing every triangle, to the bit.
    fn assert_the_search_is_exhaustive(
        points: &[[f64; 3]],
        tris: &[[u32; 3]],
        queries: &[[f64; 3]],
    ) {
        let surface = Surface::new(points, tris);
        for &q in queries {
            let fast = surface.closest(q);
            let all = closest_on_mesh(points, tris, q, 0..tris.len());
            assert_eq!(fast.triangle, all.triangle, "at {q:?}");
            assert_eq!(fast.barycentric, all.barycentric);
            assert_eq!(fast.distance, all.distance);
        }
    }

    /// A 30 × 30 grid of vertices, two triangles a square, at height `z`.
    fn sheet(z: impl Fn(f64, f64) -> f64) -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
        let n = 30;
        let points: Vec<[f64; 3]> = (0..n * n)
            .map(|k| {
                let (i, j) = ((k % n) as f64, (k / n) as f64);
                [i, j, z(i, j)]
            })
            .collect();
        let mut tris = Vec::new();
        for j in 0..n - 1 {
            for i in 0..n - 1 {
                let k = (j * n + i) as u32;
                tris.push([k, k + 1, k + n as u32]);
                tris.push([k + 1, k + n as u32 + 1, k + n as u32]);
            }
        }
        (points, tris)
    }

    fn queries(first: &[[f64; 3]]) -> Vec<[f64; 3]> {
        let mut rng = crate::base::rand::Lcg(7);
        let mut q = first.to_vec();
        for _ in 0..300 {
            q.push([
                rng.uniform() * 34.0 - 2.0,
                rng.uniform() * 34.0 - 2.0,
                rng.uniform() * 6.0 - 3.0,
            ]);
        }
        q
    }

    #[test]
    fn the_surface_search_finds_what_testing_every_triangle_finds() {
        // A wavy sheet, a stray point far off, and a degenerate triangle;
        // queries on vertices, near and far.
        let (mut points, mut tris) = sheet(|i, j| (0.7 * i).sin() + (0.4 * j).cos());
        tris.push([5, 5, 6]);
        points.push([14.0, 14.0, 0.2]); // used by no triangle
        let far = [-5.0, 40.0, 9.0];
        assert_the_search_is_exhaustive(
            &points,
            &tris,
            &queries(&[points[0], points[37], points[900], far]),
        );
        assert!(Surface::new(&points, &tris).grid.is_some());
        // A flat sheet (no extent in z) under one triangle as large as all of
        // it, whose box every grid cell holds.
        let (mut points, mut tris) = sheet(|_, _| 0.0);
        points.extend([[-1.0, -1.0, 0.5], [40.0, -1.0, 0.5], [-1.0, 40.0, 0.5]]);
        tris.push([900, 901, 902]);
        assert_the_search_is_exhaustive(&points, &tris, &queries(&[points[31], far]));
        // A box that is not finite leaves no grid: every triangle is tested.
        let (mut points, tris) = sheet(|_, _| 0.0);
        points[40][2] = f64::INFINITY;
        assert!(Surface::new(&points, &tris).grid.is_none());
        assert_the_search_is_exhaustive(&points, &tris, &queries(&[points[0]]));
    }
}
