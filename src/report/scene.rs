//! What the QC page's viewer and the contact sheet draw: the puppet's mesh
//! decimated for display, the camera that frames the face, and per frame the
//! captured markers and, for each solve layer (and the truth), its weights and
//! the puppet's markers g(w). Both pictures are drawn from this one scene, so
//! the PNG and the page show the same thing.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use crate::base::units::UpAxis;
use crate::base::vec3::{cross, dot, norm, sub};
use crate::rig::markers::puppet_subset;
use crate::rig::Puppet;

/// Vertices kept for display: enough for lips, lids and nasolabial folds to
/// read at review size, few enough for a page of a few MB.
pub const DISPLAY_VERTICES: usize = 6000;

/// The puppet decimated for display: g(w) at the kept points is exact.
#[derive(Debug, Clone)]
pub struct DisplayMesh {
    /// The puppet at the kept points (its `rest` and shapes, correctives included).
    pub puppet: Puppet,
    /// Triangles over the kept points.
    pub triangles: Vec<[u32; 3]>,
}

/// A view direction and the frame around the face.
#[derive(Debug, Clone, Copy)]
pub struct Camera {
    /// The puppet's up.
    pub up: [f64; 3],
    /// From the head towards the viewer of a front view.
    pub front: [f64; 3],
    /// Screen right in the front view (`up × front`).
    pub right: [f64; 3],
    /// The point at the centre of the picture.
    pub centre: [f64; 3],
    /// Half the picture's height, puppet units.
    pub half_height: f64,
}

/// One solve layer (or the truth) on the shot's frames.
#[derive(Debug, Clone)]
pub struct Panel {
    /// What it is, as the page's other charts name it.
    pub label: String,
    /// Weights per frame in the puppet's channel order; None where it has no sample.
    pub weights: Vec<Option<Vec<f64>>>,
    /// The puppet's markers g(w) per frame.
    pub markers: Vec<Option<Vec<[f64; 3]>>>,
}

/// Everything the viewer and the contact sheet draw.
#[derive(Debug, Clone)]
pub struct Scene {
    /// The shot's frames.
    pub frames: Vec<f64>,
    /// Its rate, frames per second.
    pub fps: f64,
    /// Millimetres per puppet unit.
    pub mm_per_unit: f64,
    /// The mesh.
    pub mesh: DisplayMesh,
    /// The camera of the front view; the profile turns it 90° about `up`.
    pub camera: Camera,
    /// Marker names, in the order of `captured` and the panels' markers.
    pub marker_names: Vec<String>,
    /// The captured markers per frame, aligned to the puppet (None: occluded).
    pub captured: Vec<Vec<Option<[f64; 3]>>>,
    /// The solve layers, then the truth.
    pub panels: Vec<Panel>,
}

fn unit(a: [f64; 3]) -> [f64; 3] {
    let n = norm(a).max(1e-300);
    [a[0] / n, a[1] / n, a[2] / n]
}

impl Camera {
    /// Frames the face: the front is where the markers are, seen from the
    /// head's centre (markers are painted on the face), so no convention of
    /// which way a puppet faces is assumed.
    pub fn framing(puppet: &Puppet, marker_rest: &[[f64; 3]]) -> Camera {
        let up = match puppet.units.up_axis {
            UpAxis::Y => [0.0, 1.0, 0.0],
            UpAxis::Z => [0.0, 0.0, 1.0],
        };
        let mean = |p: &[[f64; 3]]| {
            let n = p.len().max(1) as f64;
            let s = p
                .iter()
                .fold([0.0; 3], |s, q| [s[0] + q[0], s[1] + q[1], s[2] + q[2]]);
            [s[0] / n, s[1] / n, s[2] / n]
        };
        let head = mean(&puppet.rest);
        let face = if marker_rest.is_empty() {
            head
        } else {
            mean(marker_rest)
        };
        let d = sub(face, head);
        let flat = sub(d, up.map(|u| u * dot(d, up)));
        let front = if norm(flat) > 1e-9 {
            unit(flat)
        } else {
            // No markers off the head's centre: the usual facing of each axis convention.
            match puppet.units.up_axis {
                UpAxis::Y => [0.0, 0.0, 1.0],
                UpAxis::Z => [0.0, -1.0, 0.0],
            }
        };
        let right = cross(up, front);
        let pts = if marker_rest.is_empty() {
            &puppet.rest[..]
        } else {
            marker_rest
        };
        let extent = pts
            .iter()
            .map(|p| {
                let q = sub(*p, face);
                dot(q, up)
                    .abs()
                    .max(dot(q, right).abs())
                    .max(dot(q, front).abs())
            })
            .fold(0.0f64, f64::max);
        Camera {
            up,
            front,
            right,
            centre: face,
            half_height: (extent * 1.3).max(1e-6),
        }
    }

    /// Screen axes (right, up) and the direction towards the viewer, for a
    /// view turned `yaw` radians about up from the front (π/2: the profile,
    /// seen from the face's right).
    pub fn axes(&self, yaw: f64) -> ([f64; 3], [f64; 3], [f64; 3]) {
        let (s, c) = yaw.sin_cos();
        let toward = [0, 1, 2].map(|k| self.front[k] * c + self.right[k] * s);
        (cross(self.up, toward), self.up, toward)
    }
}

/// Each point's offset under each channel at weight 1 (`[point * channels + channel]`).
fn channel_offsets(puppet: &Puppet) -> Vec<[f64; 3]> {
    let (n, nc) = (puppet.rest.len(), puppet.channels.len());
    let mut motion = vec![[0.0f64; 3]; n * nc];
    for (c, ch) in puppet.channels.iter().enumerate() {
        for part in &ch.parts {
            let mut add = |v: usize, o: &[f64; 3]| {
                let m = &mut motion[v * nc + c];
                m[0] += o[0];
                m[1] += o[1];
                m[2] += o[2];
            };
            match &part.point_indices {
                Some(ix) => ix
                    .iter()
                    .zip(&part.offsets)
                    .for_each(|(&v, o)| add(v as usize, o)),
                None => part.offsets.iter().enumerate().for_each(|(v, o)| add(v, o)),
            }
        }
    }
    motion
}

/// A mesh being decimated by edge collapse.
struct Collapse<'a> {
    rest: &'a [[f64; 3]],
    faces: Vec<[u32; 3]>,
    face_alive: Vec<bool>,
    incident: Vec<Vec<u32>>,
    alive: Vec<bool>,
}

impl Collapse<'_> {
    fn normal(&self, f: &[u32; 3]) -> [f64; 3] {
        let [a, b, c] = f.map(|v| self.rest[v as usize]);
        cross(sub(b, a), sub(c, a))
    }

    /// Collapses b onto a, unless they no longer share a triangle or a
    /// surviving triangle would flip; whether it did.
    fn collapse(&mut self, a: usize, b: usize) -> bool {
        if !self.alive[a] || !self.alive[b] {
            return false;
        }
        let shared: Vec<u32> = self.incident[b]
            .iter()
            .copied()
            .filter(|&t| {
                self.face_alive[t as usize] && self.faces[t as usize].contains(&(a as u32))
            })
            .collect();
        if shared.is_empty() {
            return false;
        }
        let flips = self.incident[b].iter().any(|&t| {
            let t = t as usize;
            if !self.face_alive[t] || shared.contains(&(t as u32)) {
                return false;
            }
            let before = self.normal(&self.faces[t]);
            let moved = self.faces[t].map(|v| if v as usize == b { a as u32 } else { v });
            let after = self.normal(&moved);
            dot(before, after) <= 0.2 * norm(before) * norm(after)
        });
        if flips {
            return false;
        }
        for &t in &shared {
            self.face_alive[t as usize] = false;
        }
        for t in std::mem::take(&mut self.incident[b]) {
            if !self.face_alive[t as usize] {
                continue;
            }
            for v in self.faces[t as usize].iter_mut() {
                if *v as usize == b {
                    *v = a as u32;
                }
            }
            self.incident[a].push(t);
        }
        let face_alive = &self.face_alive;
        self.incident[a].retain(|&t| face_alive[t as usize]);
        self.alive[b] = false;
        true
    }

    /// The points sharing a triangle with a.
    fn neighbours(&self, a: usize) -> Vec<u32> {
        let mut n: Vec<u32> = self.incident[a]
            .iter()
            .flat_map(|&t| self.faces[t as usize])
            .filter(|&v| v as usize != a)
            .collect();
        n.sort_unstable();
        n.dedup();
        n
    }
}

/// Decimates the puppet's mesh to about `target` points by collapsing its
/// cheapest edges, each onto one of its own two points, so the kept points are
/// the puppet's own and g(w) there stays exact. An edge's cost is its rest
/// length or how differently its ends move under any channel, whichever is
/// larger: lips, lids and the jaw line keep their points, and two surfaces
/// that touch at rest (the lips, closed lids) are never welded, because
/// collapses follow edges.
pub fn decimate(puppet: &Puppet, target: usize) -> DisplayMesh {
    let n = puppet.rest.len();
    if n <= target || puppet.triangles.is_empty() {
        let keep: Vec<u32> = (0..n as u32).collect();
        return DisplayMesh {
            puppet: puppet_subset(puppet, &keep),
            triangles: puppet.triangles.clone(),
        };
    }
    let nc = puppet.channels.len();
    let motion = channel_offsets(puppet);
    let cost = |a: usize, b: usize| -> u64 {
        let mut d = norm(sub(puppet.rest[a], puppet.rest[b]));
        for c in 0..nc {
            d = d.max(norm(sub(motion[a * nc + c], motion[b * nc + c])) * 2.0);
        }
        (d * 1e9) as u64
    };
    let mut m = Collapse {
        rest: &puppet.rest,
        faces: puppet.triangles.clone(),
        face_alive: vec![true; puppet.triangles.len()],
        incident: vec![Vec::new(); n],
        alive: vec![true; n],
    };
    for (t, f) in m.faces.iter().enumerate() {
        for &v in f {
            m.incident[v as usize].push(t as u32);
        }
    }
    // Points on no triangle are dropped at once.
    for v in 0..n {
        m.alive[v] = !m.incident[v].is_empty();
    }
    let mut count = m.alive.iter().filter(|&&a| a).count();
    let mut heap: BinaryHeap<Reverse<(u64, u32, u32)>> = BinaryHeap::new();
    for f in &m.faces {
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            if a < b {
                heap.push(Reverse((cost(a as usize, b as usize), a, b)));
            }
        }
    }
    while count > target {
        let Some(Reverse((_, a, b))) = heap.pop() else {
            break;
        };
        let a = a as usize;
        if !m.collapse(a, b as usize) {
            continue;
        }
        count -= 1;
        for v in m.neighbours(a) {
            let (lo, hi) = (a.min(v as usize), a.max(v as usize));
            heap.push(Reverse((cost(lo, hi), lo as u32, hi as u32)));
        }
    }
    let keep: Vec<u32> = (0..n as u32).filter(|&v| m.alive[v as usize]).collect();
    let mut new_index = vec![u32::MAX; n];
    for (i, &v) in keep.iter().enumerate() {
        new_index[v as usize] = i as u32;
    }
    let triangles = m
        .faces
        .iter()
        .zip(&m.face_alive)
        .filter(|(_, &ok)| ok)
        .map(|(f, _)| f.map(|v| new_index[v as usize]))
        .filter(|f| f.iter().all(|&v| v != u32::MAX))
        .collect();
    DisplayMesh {
        puppet: puppet_subset(puppet, &keep),
        triangles,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::{Channel, Shape};

    /// A grid of `k × k` points in the XY plane, split into an upper and a
    /// lower half that touch (a closed mouth); the channel opens the lower half.
    fn lips(k: usize) -> Puppet {
        let mut rest = Vec::new();
        for j in 0..k {
            for i in 0..k {
                rest.push([i as f64, j as f64, 0.0]);
            }
        }
        let mut triangles = Vec::new();
        for j in 0..k - 1 {
            for i in 0..k - 1 {
                let v = (j * k + i) as u32;
                let (r, u) = (v + 1, v + k as u32);
                triangles.push([v, r, u + 1]);
                triangles.push([v, u + 1, u]);
            }
        }
        let offsets: Vec<[f64; 3]> = rest
            .iter()
            .map(|p| {
                if p[1] < (k / 2) as f64 {
                    [0.0, -3.0, 0.0]
                } else {
                    [0.0; 3]
                }
            })
            .collect();
        Puppet::for_tests(
            rest,
            triangles,
            vec![Channel {
                name: "jawOpen".into(),
                parts: vec![Shape {
                    point_indices: None,
                    offsets,
                    inbetweens: Vec::new(),
                }],
            }],
        )
    }

    #[test]
    fn decimation_keeps_the_puppets_own_points_and_the_line_where_motion_differs() {
        let p = lips(20);
        let d = decimate(&p, 120);
        let kept = d.puppet.rest.len();
        assert!((100..=130).contains(&kept), "kept {kept}");
        assert!(!d.triangles.is_empty());
        // Every kept point is one of the puppet's, and moves as it does.
        let open = d.puppet.evaluate(&[1.0]);
        for (q, r) in open.iter().zip(&d.puppet.rest) {
            assert!(p.rest.iter().any(|s| norm(sub(*s, *r)) < 1e-12));
            let moved = if r[1] < 10.0 { -3.0 } else { 0.0 };
            assert!((q[1] - r[1] - moved).abs() < 1e-12);
        }
        // Points are kept on both sides of the line where motion differs
        // (between y = 9 and y = 10): collapsing across it would smear the opening.
        for (lo, hi) in [(8.0, 9.0), (10.0, 11.0)] {
            let band = d
                .puppet
                .rest
                .iter()
                .filter(|r| (lo..=hi).contains(&r[1]))
                .count();
            assert!(band >= 8, "band y={lo}..{hi} kept {band} points");
        }
    }

    #[test]
    fn the_camera_faces_the_markers_whichever_way_the_puppet_looks() {
        let mut p = lips(4);
        // A head whose face (markers) is towards -X.
        p.rest = vec![
            [0.0, 0.0, 0.0],
            [2.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [2.0, 1.0, 0.0],
        ];
        let markers = [[-1.0, 0.5, 0.0], [-1.0, 0.7, 0.2]];
        let c = Camera::framing(&p, &markers);
        assert!(c.front[0] < -0.99, "{:?}", c.front);
        let (right, up, toward) = c.axes(std::f64::consts::FRAC_PI_2);
        assert!(norm(cross(right, up)) > 0.99 && dot(toward, c.front).abs() < 1e-9);
    }
}
