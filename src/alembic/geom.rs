//! The AbcGeom schemas fdls reads: Points (`P`, `.pointIds`, varying
//! counts), Xform (`.ops` op codes, `.vals` channels, `.inherits`), PolyMesh
//! (`P`, `.faceCounts`, `.faceIndices`), plus user properties and
//! arbGeomParams for a `markerNames` string array.

use anyhow::{bail, Context, Result};

use super::archive::{
    self, Archive, ObjectHeader, Pod, PropertyHeader, PropertyKind, TimeSampling,
};

/// A 4×4 matrix acting on column vectors: p' = M p.
pub type Mat4 = [[f64; 4]; 4];

/// The identity transform.
pub const IDENTITY: Mat4 = [
    [1.0, 0.0, 0.0, 0.0],
    [0.0, 1.0, 0.0, 0.0],
    [0.0, 0.0, 1.0, 0.0],
    [0.0, 0.0, 0.0, 1.0],
];

/// The product `a · b` of two row-major 4×4 matrices.
pub fn mul(a: &Mat4, b: &Mat4) -> Mat4 {
    let mut m = [[0.0; 4]; 4];
    for i in 0..4 {
        for j in 0..4 {
            m[i][j] = (0..4).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    m
}

/// The `.geom` (or `.xform`) compound of an object.
fn schema_compound(a: &Archive, obj: &ObjectHeader, name: &str) -> Result<u64> {
    let top = a.properties_group(obj)?;
    let p = a.property(top, name)?.with_context(|| {
        format!(
            "{}: {} has no {name} compound",
            a.ogawa.file.display(),
            obj.full_name
        )
    })?;
    if p.kind != PropertyKind::Compound {
        bail!(
            "{}: {}/{name} is not a compound",
            a.ogawa.file.display(),
            obj.full_name
        );
    }
    Ok(p.group)
}

fn vec3s(a: &Archive, p: &PropertyHeader, i: u32) -> Result<Vec<[f64; 3]>> {
    if p.extent != 3 && p.extent != 1 {
        bail!("{} has extent {}, expected 3", p.name, p.extent);
    }
    let (bytes, count) = a.sample(p, i)?;
    let n = if p.extent == 3 { count } else { count / 3 };
    // The common case, straight from the mapped bytes.
    if p.pod == Pod::F32 && bytes.len() >= 12 * n {
        let f = |c: &[u8]| f32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64;
        return Ok(bytes[..12 * n]
            .chunks_exact(12)
            .map(|c| [f(&c[0..4]), f(&c[4..8]), f(&c[8..12])])
            .collect());
    }
    let flat = archive::decode_f64(p.pod, bytes, 3 * n)?;
    Ok(flat.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect())
}

/// Samples of a Points object: per sample its time, positions and ids.
#[derive(Debug, Clone)]
pub struct PointsSamples {
    /// Sample times, seconds.
    pub times: Vec<f64>,
    /// Positions per sample.
    pub positions: Vec<Vec<[f64; 3]>>,
    /// Point ids per sample, where the object has them.
    pub ids: Vec<Option<Vec<i64>>>,
    /// The positions' time sampling.
    pub time_sampling: TimeSampling,
}

/// Every sample of a Points object.
pub fn read_points(a: &Archive, obj: &ObjectHeader) -> Result<PointsSamples> {
    let geom = schema_compound(a, obj, ".geom")?;
    let f = a.ogawa.file.display();
    let p = a
        .property(geom, "P")?
        .with_context(|| format!("{f}: {} has no P", obj.full_name))?;
    let ids = a.property(geom, ".pointIds")?;
    use rayon::prelude::*;
    // Samples decode independently: in parallel, straight from the map.
    type Sample = (f64, Vec<[f64; 3]>, Option<Vec<i64>>);
    let decoded: Vec<Sample> = (0..p.num_samples)
        .into_par_iter()
        .map(|i| -> Result<_> {
            let t = a.sample_time(&p, i)?;
            let pts =
                vec3s(a, &p, i).with_context(|| format!("{f}: {}/P sample {i}", obj.full_name))?;
            let id = match &ids {
                Some(ip) if ip.num_samples > 0 => {
                    let k = i.min(ip.num_samples - 1);
                    let (bytes, count) = a.sample(ip, k)?;
                    let v = archive::decode_i64(ip.pod, bytes, count)
                        .with_context(|| format!("{f}: {}/.pointIds sample {k}", obj.full_name))?;
                    if v.len() != pts.len() {
                        bail!(
                            "{f}: {} sample {i}: {} .pointIds for {} points",
                            obj.full_name,
                            v.len(),
                            pts.len()
                        );
                    }
                    Some(v)
                }
                _ => None,
            };
            Ok((t, pts, id))
        })
        .collect::<Result<_>>()?;
    let mut out = PointsSamples {
        times: vec![],
        positions: vec![],
        ids: vec![],
        time_sampling: a.time_samplings[p.time_sampling].clone(),
    };
    for (t, pts, id) in decoded {
        out.times.push(t);
        out.positions.push(pts);
        out.ids.push(id);
    }
    Ok(out)
}

/// A `markerNames` string array from `.userProperties` or `.arbGeomParams`
/// (plain, or indexed with `.vals`).
pub fn marker_names(a: &Archive, obj: &ObjectHeader) -> Result<Option<Vec<String>>> {
    let Ok(geom) = schema_compound(a, obj, ".geom") else {
        return Ok(None);
    };
    for holder in [".userProperties", ".arbGeomParams"] {
        let Some(h) = a.property(geom, holder)? else {
            continue;
        };
        if h.kind != PropertyKind::Compound {
            continue;
        }
        let Some(mut p) = a.property(h.group, "markerNames")? else {
            continue;
        };
        if p.kind == PropertyKind::Compound {
            match a.property(p.group, ".vals")? {
                Some(v) => p = v,
                None => continue,
            }
        }
        if p.pod != Pod::String {
            bail!(
                "{}: {}/{holder}/markerNames is not a string array",
                a.ogawa.file.display(),
                obj.full_name
            );
        }
        let (bytes, _) = a.sample(&p, 0)?;
        return Ok(Some(archive::decode_strings(bytes)));
    }
    Ok(None)
}

/// An Xform object's op stack, readable at any of its samples.
pub struct XformReader {
    ops: Vec<u8>,
    vals: Option<PropertyHeader>,
    inherits: Option<PropertyHeader>,
    visible: Option<PropertyHeader>,
    /// How many transform samples.
    pub num_samples: u32,
    /// Their time sampling.
    pub time_sampling: TimeSampling,
}

fn channels_of(op: u8) -> Result<usize> {
    Ok(match op >> 4 {
        0 | 1 => 3,
        2 => 4,
        3 => 16,
        4..=6 => 1,
        t => bail!("unknown xform op type {t}"),
    })
}

impl XformReader {
    /// The reader of an Xform object's op stack and visibility.
    pub fn new(a: &Archive, obj: &ObjectHeader) -> Result<XformReader> {
        let f = a.ogawa.file.display();
        let x = schema_compound(a, obj, ".xform")?;
        let ops = match a.property(x, ".ops")? {
            Some(p) if p.num_samples > 0 => {
                let (b, _) = a.sample(&p, 0)?;
                b[..(p.extent as usize).min(b.len())].to_vec()
            }
            _ => Vec::new(),
        };
        let vals = a.property(x, ".vals")?;
        let need: usize = ops
            .iter()
            .map(|&o| channels_of(o))
            .sum::<Result<usize>>()
            .with_context(|| format!("{f}: {}", obj.full_name))?;
        if let Some(v) = &vals {
            let have = if v.kind == PropertyKind::Scalar {
                v.extent as usize
            } else {
                need
            };
            if have != need {
                bail!(
                    "{f}: {}: {} xform channels for ops needing {need}",
                    obj.full_name,
                    have
                );
            }
        } else if need > 0 {
            bail!("{f}: {}: xform ops but no .vals", obj.full_name);
        }
        let inherits = a.property(x, ".inherits")?;
        let visible = a.property(a.properties_group(obj)?, "visible")?;
        let (num_samples, ts) = match &vals {
            Some(v) => (v.num_samples, a.time_samplings[v.time_sampling].clone()),
            None => (
                1,
                TimeSampling::Uniform {
                    start: 0.0,
                    step: 1.0,
                },
            ),
        };
        Ok(XformReader {
            ops,
            vals,
            inherits,
            visible,
            num_samples,
            time_sampling: ts,
        })
    }

    /// The sample at or before time `t` (seconds).
    pub fn index_at(&self, t: f64) -> u32 {
        index_at(&self.time_sampling, self.num_samples, t)
    }

    /// Local matrix and `inherits` at sample `i`.
    pub fn local(&self, a: &Archive, i: u32) -> Result<(Mat4, bool)> {
        let vals = match &self.vals {
            Some(v) => {
                let (bytes, count) = a.sample(v, i.min(v.num_samples.saturating_sub(1)))?;
                let n = if v.kind == PropertyKind::Scalar {
                    v.extent as usize
                } else {
                    count
                };
                archive::decode_f64(v.pod, bytes, n)?
            }
            None => Vec::new(),
        };
        let mut m = IDENTITY;
        let mut at = 0usize;
        for &op in &self.ops {
            let n = channels_of(op)?;
            let c = vals
                .get(at..at + n)
                .context("xform .vals shorter than its ops")?;
            at += n;
            m = mul(&m, &op_matrix(op >> 4, c));
        }
        let inherits = match &self.inherits {
            Some(p) if p.num_samples > 0 => {
                a.sample(p, i.min(p.num_samples - 1))?
                    .0
                    .first()
                    .copied()
                    .unwrap_or(1)
                    != 0
            }
            _ => true,
        };
        Ok((m, inherits))
    }

    /// Whether the object is hidden (`visible` == 0) at time `t`.
    pub fn hidden_at(&self, a: &Archive, t: f64) -> Result<bool> {
        match &self.visible {
            Some(p) if p.num_samples > 0 => {
                let ts = &a.time_samplings[p.time_sampling];
                let i = index_at(ts, p.num_samples, t);
                Ok(a.sample(p, i)?
                    .0
                    .first()
                    .map(|&b| b as i8 == 0)
                    .unwrap_or(false))
            }
            _ => Ok(false),
        }
    }
}

/// Index of the last sample at or before `t`, clamped to the samples there are.
pub fn index_at(ts: &TimeSampling, n: u32, t: f64) -> u32 {
    if n <= 1 {
        return 0;
    }
    let eps = 1e-9 * (1.0 + t.abs());
    let mut lo = 0u32;
    let mut hi = n - 1;
    // Times are ascending for every sampling kind: binary search.
    while lo < hi {
        let mid = (lo + hi).div_ceil(2);
        if ts.time(mid as usize).is_some_and(|tm| tm <= t + eps) {
            lo = mid;
        } else {
            hi = mid - 1;
        }
    }
    lo
}

/// One op's matrix (column-vector convention). Rotations are in degrees,
/// as Alembic stores them; a matrix op's 16 values are Imath row-major
/// (row-vector convention), hence the transpose.
fn op_matrix(kind: u8, c: &[f64]) -> Mat4 {
    let mut m = IDENTITY;
    match kind {
        0 => {
            m[0][0] = c[0];
            m[1][1] = c[1];
            m[2][2] = c[2];
        }
        1 => {
            m[0][3] = c[0];
            m[1][3] = c[1];
            m[2][3] = c[2];
        }
        2 => m = axis_angle([c[0], c[1], c[2]], c[3].to_radians()),
        3 => {
            for i in 0..4 {
                for j in 0..4 {
                    m[i][j] = c[4 * j + i];
                }
            }
        }
        4 => m = axis_angle([1.0, 0.0, 0.0], c[0].to_radians()),
        5 => m = axis_angle([0.0, 1.0, 0.0], c[0].to_radians()),
        _ => m = axis_angle([0.0, 0.0, 1.0], c[0].to_radians()),
    }
    m
}

fn axis_angle(axis: [f64; 3], a: f64) -> Mat4 {
    let l = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
    if l == 0.0 {
        return IDENTITY;
    }
    let [x, y, z] = [axis[0] / l, axis[1] / l, axis[2] / l];
    let (s, c) = a.sin_cos();
    let t = 1.0 - c;
    [
        [t * x * x + c, t * x * y - s * z, t * x * z + s * y, 0.0],
        [t * x * y + s * z, t * y * y + c, t * y * z - s * x, 0.0],
        [t * x * z - s * y, t * y * z + s * x, t * z * z + c, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ]
}

/// A PolyMesh at its first sample: points, face counts, face indices.
pub struct PolyMesh {
    /// Positions.
    pub points: Vec<[f64; 3]>,
    /// Vertex count of every face.
    pub face_counts: Vec<i64>,
    /// Vertex indices of every face.
    pub face_indices: Vec<i64>,
}

/// One sample of a PolyMesh object.
pub fn read_polymesh(a: &Archive, obj: &ObjectHeader, sample: u32) -> Result<PolyMesh> {
    let geom = schema_compound(a, obj, ".geom")?;
    let f = a.ogawa.file.display();
    let get = |name: &str| -> Result<PropertyHeader> {
        a.property(geom, name)?
            .with_context(|| format!("{f}: {} has no {name}", obj.full_name))
    };
    let p = get("P")?;
    let points = vec3s(a, &p, sample.min(p.num_samples.saturating_sub(1)))?;
    let fc = get(".faceCounts")?;
    let fi = get(".faceIndices")?;
    let (b, n) = a.sample(&fc, sample.min(fc.num_samples.saturating_sub(1)))?;
    let face_counts = archive::decode_i64(fc.pod, b, n)?;
    let (b, n) = a.sample(&fi, sample.min(fi.num_samples.saturating_sub(1)))?;
    let face_indices = archive::decode_i64(fi.pod, b, n)?;
    let total: i64 = face_counts.iter().sum();
    if total != face_indices.len() as i64 || face_counts.iter().any(|&c| c < 0) {
        bail!(
            "{f}: {}: face counts sum to {total} but there are {} face indices",
            obj.full_name,
            face_indices.len()
        );
    }
    if let Some(bad) = face_indices
        .iter()
        .find(|&&i| i < 0 || i as usize >= points.len())
    {
        bail!(
            "{f}: {}: face index {bad} outside the {} points",
            obj.full_name,
            points.len()
        );
    }
    Ok(PolyMesh {
        points,
        face_counts,
        face_indices,
    })
}

/// Local-to-world transforms along a chain of objects (outermost first):
/// each Xform's op stack at the sample at or before a time, composed down the
/// chain unless an object stops inheriting. Non-Xform objects pass through.
pub struct XformChain {
    readers: Vec<XformReader>,
}

impl XformChain {
    /// The chain of Xforms from the archive root to an object.
    pub fn new(a: &Archive, chain: &[ObjectHeader]) -> Result<XformChain> {
        let readers = chain
            .iter()
            .filter(|o| o.schema().starts_with("AbcGeom_Xform"))
            .map(|o| {
                XformReader::new(a, o)
                    .with_context(|| format!("{}: {}", a.ogawa.file.display(), o.full_name))
            })
            .collect::<Result<_>>()?;
        Ok(XformChain { readers })
    }

    /// The object's world transform at time `t`.
    pub fn world_at(&self, a: &Archive, t: f64) -> Result<Mat4> {
        let mut m = IDENTITY;
        for r in &self.readers {
            let (local, inherits) = r.local(a, r.index_at(t))?;
            m = if inherits { mul(&m, &local) } else { local };
        }
        Ok(m)
    }
}
