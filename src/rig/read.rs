//! Reading a UsdSkel puppet into [`Puppet`] schema data.
//!
//! Follows the UsdSkel binding rules: the SkelRoot (the default prim, or the
//! first SkelRoot found), meshes below it with `skel:blendShapes` and
//! `skel:blendShapeTargets`, BlendShape prims with sparse `offsets` /
//! `pointIndices` and `inbetweens:NAME` attributes carrying a `weight`, and the
//! Skeleton's `skel:animationSource`. fdls correctives are read from a mesh's
//! `fdls:correctiveTargets` relationship. Positions are in the puppet file's
//! own units (`Puppet::units`).

use std::collections::HashMap;
use std::path::Path;

use anyhow::{bail, Context, Result};
use openusd::sdf::Value;
use openusd::usd::{PrimPredicate, Stage};

use super::{Channel, Corrective, Inbetween, Puppet, PuppetPaths, Shape};
use crate::usdio::{self, tokens};

/// The fdls corrective schema version this reader understands.
pub const CORRECTIVE_SCHEMA_VERSION: i64 = 1;

/// Reads a UsdSkel puppet (see the module doc for what is read).
pub fn read_puppet(file: &Path) -> Result<Puppet> {
    crate::base::error::naming_file(read_puppet_file(file), file)
}

fn read_puppet_file(file: &Path) -> Result<Puppet> {
    // The provenance hash reads the file while it is parsed.
    let (content_hash, puppet) = crate::base::error::alongside(
        (file, "hashing"),
        || crate::provenance::file_hash(file),
        || parse_puppet(file),
    );
    let puppet = puppet?;
    Ok(Puppet {
        content_hash: content_hash?,
        ..puppet
    })
}

/// The puppet of `file`, all but its content hash.
fn parse_puppet(file: &Path) -> Result<Puppet> {
    let stage = usdio::open_stage(file)?;
    let units = usdio::stage_units(&stage, file)?;
    let f = file.display().to_string();
    let skel_root = find_skel_root(&stage)
        .with_context(|| format!("{f}: no SkelRoot prim: not a UsdSkel puppet"))?;
    let bound = bound_meshes(&stage, &skel_root, &f)?;
    let mut acc = MeshData::default();
    for mesh_path in &bound {
        read_mesh(&stage, mesh_path, &f, &mut acc)?;
    }
    let animation = match &acc.skeleton {
        Some(s) => stage
            .prim(s.as_str())?
            .relationship(tokens::SKEL_ANIMATION_SOURCE)
            .targets()?
            .first()
            .map(|p| p.as_str().to_string()),
        None => None,
    };
    let channels = ordered_channels(&stage, animation.as_deref(), acc.channel_parts)?;
    let correctives = resolve_correctives(&channels, acc.correctives_raw, &f)?;
    Ok(Puppet {
        paths: PuppetPaths {
            file: file.to_path_buf(),
            skel_root,
            skeleton: acc.skeleton,
            animation,
            meshes: bound,
        },
        units,
        rest: acc.rest,
        triangles: acc.triangles,
        channels,
        correctives,
        content_hash: String::new(),
    })
}

/// Whether `prim` is `root` or below it (`/Face` holds `/Face/Head`, not `/FaceOld`).
fn is_under(prim: &str, root: &str) -> bool {
    prim == root || prim.strip_prefix(root).is_some_and(|r| r.starts_with('/'))
}

/// The meshes under the SkelRoot that have blend shapes bound.
fn bound_meshes(stage: &Stage, skel_root: &str, f: &str) -> Result<Vec<String>> {
    let mut meshes = Vec::new();
    stage.traverse(PrimPredicate::DEFAULT, |p| {
        if is_under(p.as_str(), skel_root) {
            meshes.push(p.as_str().to_string());
        }
    })?;
    let prim_is = |m: &str, check: &dyn Fn(&openusd::usd::Prim) -> bool| {
        stage.prim(m).map(|p| check(&p)).unwrap_or(false)
    };
    meshes.retain(|m| {
        prim_is(m, &|p| {
            p.type_name()
                .ok()
                .flatten()
                .map(|t| t.as_str() == tokens::MESH)
                == Some(true)
        })
    });
    let bound: Vec<String> = meshes
        .iter()
        .filter(|m| {
            prim_is(m, &|p| {
                p.attribute(tokens::SKEL_BLEND_SHAPES)
                    .has_authored_value()
                    .unwrap_or(false)
            })
        })
        .cloned()
        .collect();
    if bound.is_empty() {
        if meshes.is_empty() {
            bail!("{f}: no Mesh under SkelRoot {skel_root}");
        }
        bail!("{f}: no mesh under {skel_root} has blend shapes (skel:blendShapes is not authored on {})", meshes.join(", "));
    }
    Ok(bound)
}

/// What the bound meshes hold, concatenated.
#[derive(Default)]
struct MeshData {
    rest: Vec<[f64; 3]>,
    triangles: Vec<[u32; 3]>,
    /// Channel name -> parts, in order of first appearance.
    channel_parts: Vec<(String, Vec<Shape>)>,
    correctives_raw: Vec<(String, Vec<String>, Shape)>,
    skeleton: Option<String>,
}

/// Refuses what fdls does not evaluate: joint skinning and mesh transforms.
fn check_mesh_is_blend_shapes_only(
    mesh: &openusd::usd::Prim,
    ctx: &dyn Fn(&str) -> String,
) -> Result<()> {
    let authored = |a: &str| mesh.attribute(a).has_authored_value().unwrap_or(false);
    if authored("primvars:skel:jointIndices") {
        bail!(
            "{}",
            ctx("has joint influences (primvars:skel:jointIndices); fdls evaluates blend-shape puppets only: \
                 bake joint skinning into blend shapes, or export baked training pairs")
        );
    }
    if authored("xformOpOrder") {
        bail!("{}", ctx("has its own xformOps; fdls expects the bound meshes in SkelRoot space (freeze transforms)"));
    }
    Ok(())
}

/// Reads one bound mesh: points, topology, blend shapes and correctives.
fn read_mesh(stage: &Stage, mesh_path: &str, f: &str, acc: &mut MeshData) -> Result<()> {
    let mesh = stage.prim(mesh_path)?;
    let ctx = |what: &str| format!("{f}: {mesh_path}: {what}");
    check_mesh_is_blend_shapes_only(&mesh, &ctx)?;
    let pts = get(stage, mesh_path, tokens::POINTS)?
        .and_then(|v| usdio::vec3_array(&v))
        .with_context(|| ctx("no points"))?;
    check_finite(&pts).with_context(|| ctx("points"))?;
    let base = acc.rest.len() as u32;
    let n = pts.len();
    acc.rest.extend(pts);
    let ints = |a: &str| -> Result<Vec<i64>> {
        Ok(get(stage, mesh_path, a)?
            .and_then(|v| usdio::int_array(&v))
            .unwrap_or_default())
    };
    let (counts, indices) = (
        ints(tokens::FACE_VERTEX_COUNTS)?,
        ints(tokens::FACE_VERTEX_INDICES)?,
    );
    triangulate(&counts, &indices, n, base, &mut acc.triangles)
        .with_context(|| ctx("bad topology"))?;
    let names = get(stage, mesh_path, tokens::SKEL_BLEND_SHAPES)?
        .and_then(|v| usdio::token_array(&v))
        .with_context(|| ctx("skel:blendShapes is not a token[]"))?;
    let targets = mesh
        .relationship(tokens::SKEL_BLEND_SHAPE_TARGETS)
        .targets()?;
    if names.is_empty() {
        bail!(
            "{}",
            ctx("skel:blendShapes is empty: the mesh has no blend shapes")
        );
    }
    if names.len() != targets.len() {
        bail!(
            "{}",
            ctx(&format!(
                "skel:blendShapes lists {} channels but skel:blendShapeTargets has {} targets",
                names.len(),
                targets.len()
            ))
        );
    }
    for (name, target) in names.iter().zip(&targets) {
        let shape = read_shape(stage, target.as_str(), n, base)
            .with_context(|| format!("{f}: blend shape {target}"))?;
        match acc.channel_parts.iter_mut().find(|(c, _)| c == name) {
            Some((_, parts)) => parts.push(shape),
            None => acc.channel_parts.push((name.clone(), vec![shape])),
        }
    }
    for target in mesh.relationship("fdls:correctiveTargets").targets()? {
        acc.correctives_raw
            .push(read_corrective(stage, target.as_str(), n, base, f)?);
    }
    if acc.skeleton.is_none() {
        acc.skeleton = inherited_target(stage, mesh_path, tokens::SKEL_SKELETON)?;
    }
    Ok(())
}

/// One fdls corrective (`schemas/fdls-corrective.md`): name, driver names, shape.
fn read_corrective(
    stage: &Stage,
    t: &str,
    n: usize,
    base: u32,
    f: &str,
) -> Result<(String, Vec<String>, Shape)> {
    let drivers = get(stage, t, "fdls:drivers")?
        .and_then(|v| usdio::token_array(&v))
        .with_context(|| format!("{f}: corrective {t}: fdls:drivers (token[]) is missing"))?;
    if drivers.is_empty() {
        bail!("{f}: corrective {t}: fdls:drivers is empty");
    }
    if let Some(v) = get(stage, t, "fdls:schemaVersion")?.and_then(|v| usdio::scalar_f64(&v)) {
        if v as i64 > CORRECTIVE_SCHEMA_VERSION {
            bail!("{f}: corrective {t}: fdls:schemaVersion {v} is newer than this fdls ({CORRECTIVE_SCHEMA_VERSION})");
        }
    }
    let shape = read_shape(stage, t, n, base).with_context(|| format!("{f}: corrective {t}"))?;
    let name = t.rsplit('/').next().unwrap_or(t).to_string();
    Ok((name, drivers, shape))
}

/// The channels in the animation's `blendShapes` order where it lists them.
fn ordered_channels(
    stage: &Stage,
    animation: Option<&str>,
    mut parts: Vec<(String, Vec<Shape>)>,
) -> Result<Vec<Channel>> {
    if let Some(anim) = animation {
        if let Some(order) =
            get(stage, anim, tokens::BLEND_SHAPES)?.and_then(|v| usdio::token_array(&v))
        {
            let pos: HashMap<&str, usize> = order
                .iter()
                .enumerate()
                .map(|(i, n)| (n.as_str(), i))
                .collect();
            parts.sort_by_key(|(n, _)| pos.get(n.as_str()).copied().unwrap_or(usize::MAX));
        }
    }
    Ok(parts
        .into_iter()
        .map(|(name, parts)| Channel { name, parts })
        .collect())
}

/// Correctives with their drivers as channel indices; parts on several meshes joined.
fn resolve_correctives(
    channels: &[Channel],
    raw: Vec<(String, Vec<String>, Shape)>,
    f: &str,
) -> Result<Vec<Corrective>> {
    let index: HashMap<&str, usize> = channels
        .iter()
        .enumerate()
        .map(|(i, c)| (c.name.as_str(), i))
        .collect();
    let mut correctives: Vec<Corrective> = Vec::new();
    for (name, drivers, shape) in raw {
        let d = drivers
            .iter()
            .map(|d| {
                index.get(d.as_str()).copied().with_context(|| {
                    format!("{f}: corrective {name}: driver {d:?} is not a channel")
                })
            })
            .collect::<Result<Vec<_>>>()?;
        match correctives
            .iter_mut()
            .find(|c| c.name == name && c.drivers == d)
        {
            Some(c) => c.parts.push(shape),
            None => correctives.push(Corrective {
                name,
                drivers: d,
                parts: vec![shape],
            }),
        }
    }
    Ok(correctives)
}

fn get(stage: &Stage, prim: &str, attr: &str) -> Result<Option<Value>> {
    Ok(stage.prim(prim)?.attribute(attr).get::<Value>()?)
}

fn find_skel_root(stage: &Stage) -> Option<String> {
    if let Some(dp) = stage.default_prim() {
        let p = format!("/{}", dp.as_str());
        if stage
            .prim(p.as_str())
            .ok()?
            .type_name()
            .ok()
            .flatten()
            .map(|t| t.as_str() == "SkelRoot")
            .unwrap_or(false)
        {
            return Some(p);
        }
    }
    let mut found = None;
    let _ = stage.traverse(PrimPredicate::DEFAULT, |p| {
        if found.is_none() {
            if let Ok(prim) = stage.prim(p.clone()) {
                if prim
                    .type_name()
                    .ok()
                    .flatten()
                    .map(|t| t.as_str() == "SkelRoot")
                    .unwrap_or(false)
                {
                    found = Some(p.as_str().to_string());
                }
            }
        }
    });
    found
}

fn inherited_target(stage: &Stage, prim: &str, rel: &str) -> Result<Option<String>> {
    let mut cur = prim.to_string();
    loop {
        if let Some(t) = stage
            .prim(cur.as_str())?
            .relationship(rel)
            .targets()?
            .first()
        {
            return Ok(Some(t.as_str().to_string()));
        }
        match cur.rfind('/') {
            Some(0) | None => return Ok(None),
            Some(i) => cur.truncate(i),
        }
    }
}

fn check_finite(pts: &[[f64; 3]]) -> Result<()> {
    if let Some(i) = pts.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
        bail!("element {i} is not finite ({:?})", pts[i]);
    }
    Ok(())
}

/// Reads one BlendShape prim; indices are shifted by `base` into the
/// concatenated point array.
fn read_shape(stage: &Stage, path: &str, n_points: usize, base: u32) -> Result<Shape> {
    let prim = stage.prim(path)?;
    if !prim.is_defined().unwrap_or(false) {
        bail!("prim does not exist");
    }
    let offsets = get(stage, path, "offsets")?
        .and_then(|v| usdio::vec3_array(&v))
        .context("no offsets (vector3f[])")?;
    check_finite(&offsets).context("offsets")?;
    let indices = get(stage, path, "pointIndices")?.and_then(|v| usdio::int_array(&v));
    let point_indices = match indices {
        Some(ix) if !ix.is_empty() => {
            if ix.len() != offsets.len() {
                bail!("{} pointIndices but {} offsets", ix.len(), offsets.len());
            }
            if let Some(bad) = ix.iter().find(|&&i| i < 0 || i as usize >= n_points) {
                bail!("pointIndices holds {bad}, outside the mesh's {n_points} points");
            }
            Some(ix.iter().map(|&i| i as u32 + base).collect())
        }
        _ => {
            if offsets.len() != n_points {
                bail!(
                    "dense offsets ({}) must match the mesh's {n_points} points",
                    offsets.len()
                );
            }
            if base == 0 {
                None
            } else {
                Some((0..n_points as u32).map(|i| i + base).collect())
            }
        }
    };
    let mut inbetweens = Vec::new();
    for name in prim.authored_property_names()? {
        let Some(rest) = name.as_str().strip_prefix("inbetweens:") else {
            continue;
        };
        if rest.contains(':') {
            continue; // normalOffsets of an inbetween
        }
        let attr = prim.attribute(name.as_str());
        let weight = attr
            .get_metadata::<Value>("weight")?
            .and_then(|v| usdio::scalar_f64(&v))
            .with_context(|| format!("inbetween {rest} has no weight"))?;
        let ib = attr
            .get::<Value>()?
            .and_then(|v| usdio::vec3_array(&v))
            .with_context(|| format!("inbetween {rest} has no offsets"))?;
        if ib.len() != offsets.len() {
            bail!(
                "inbetween {rest} has {} offsets, the primary has {}",
                ib.len(),
                offsets.len()
            );
        }
        check_finite(&ib).with_context(|| format!("inbetween {rest}"))?;
        #[allow(clippy::float_cmp)] // exactly the rest (0) or the primary (1)
        if !weight.is_finite() || weight == 0.0 || weight == 1.0 {
            bail!(
                "inbetween {rest} has weight {weight}; UsdSkel needs a weight other than 0 and 1"
            );
        }
        inbetweens.push(Inbetween {
            name: rest.to_string(),
            weight,
            offsets: ib,
        });
    }
    inbetweens.sort_by(|a, b| a.weight.total_cmp(&b.weight));
    Ok(Shape {
        point_indices,
        offsets,
        inbetweens,
    })
}

fn triangulate(
    counts: &[i64],
    indices: &[i64],
    n: usize,
    base: u32,
    out: &mut Vec<[u32; 3]>,
) -> Result<()> {
    let mut at = 0usize;
    for (fi, &c) in counts.iter().enumerate() {
        if c < 3 {
            bail!("face {fi} has {c} vertices");
        }
        let c = c as usize;
        if at + c > indices.len() {
            bail!(
                "faceVertexCounts needs more faceVertexIndices than the {} authored",
                indices.len()
            );
        }
        let face = &indices[at..at + c];
        if let Some(bad) = face.iter().find(|&&i| i < 0 || i as usize >= n) {
            bail!("face {fi} uses point {bad}, outside the {n} points");
        }
        for k in 1..c - 1 {
            out.push([
                face[0] as u32 + base,
                face[k] as u32 + base,
                face[k + 1] as u32 + base,
            ]);
        }
        at += c;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_skel_root_scope_is_a_path_prefix_not_a_string_prefix() {
        assert!(is_under("/Face", "/Face"));
        assert!(is_under("/Face/Head", "/Face"));
        assert!(!is_under("/FaceOld/Head", "/Face"));
        assert!(!is_under("/Fac", "/Face"));
    }
}
