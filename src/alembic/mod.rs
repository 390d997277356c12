//! Alembic input, through fdls's own Ogawa reader (no usable crate exists).
//!
//! - [`ogawa`]: the container (groups, data blocks), bounds-checked, mmapped.
//! - [`archive`]: Alembic's object/property model on top of it: metadata,
//!   time samplings, property headers with first/last changed indices, samples.
//! - [`geom`]: the schemas fdls needs: Points, Xform op stacks, PolyMesh.
//!
//! Legacy HDF5 archives are detected and refused with a clear message.

pub mod archive;
pub mod geom;
pub mod ogawa;

pub use archive::Archive;

/// A human-readable listing of an archive's objects and properties (`fdls abc ls`).
pub fn describe(archive: &Archive) -> anyhow::Result<String> {
    use std::fmt::Write;
    let mut out = String::new();
    writeln!(out, "archive metadata: {:?}", archive.meta.0)?;
    for (i, ts) in archive.time_samplings.iter().enumerate() {
        writeln!(out, "time sampling {i}: {ts:?}")?;
    }
    archive.walk(|obj, parents| {
        let depth = parents.len();
        writeln!(
            out,
            "{:indent$}{} [{}]",
            "",
            obj.full_name,
            obj.schema(),
            indent = 2 * (depth - 1)
        )?;
        let top = archive.properties_group(obj)?;
        describe_props(archive, top, depth, &mut out)?;
        Ok(())
    })?;
    Ok(out)
}

fn describe_props(
    archive: &Archive,
    compound: u64,
    depth: usize,
    out: &mut String,
) -> anyhow::Result<()> {
    use std::fmt::Write;
    for p in archive.properties(compound)? {
        writeln!(
            out,
            "{:indent$}  .{} {:?} {:?}x{} samples={} changed={}..{} ts={} {:?}",
            "",
            p.name,
            p.kind,
            p.pod,
            p.extent,
            p.num_samples,
            p.first_changed,
            p.last_changed,
            p.time_sampling,
            p.meta.0,
            indent = 2 * depth
        )?;
        if p.kind == archive::PropertyKind::Compound && depth < 64 {
            describe_props(archive, p.group, depth + 1, out)?;
        }
    }
    Ok(())
}

/// What fdls decodes for one object, as JSON (`fdls abc dump`): a Points
/// object's samples, a PolyMesh's topology, or an Xform's world position at
/// each of its samples.
pub fn dump_object(archive: &Archive, path: &str) -> anyhow::Result<serde_json::Value> {
    use anyhow::Context;
    let mut found = None;
    archive.walk(|o, parents| {
        if o.full_name == path {
            found = Some((o.clone(), parents.to_vec()));
        }
        Ok(())
    })?;
    let (obj, parents) =
        found.with_context(|| format!("{}: no object {path}", archive.ogawa.file.display()))?;
    let schema = obj.schema();
    Ok(if schema.starts_with("AbcGeom_Points") {
        let s = geom::read_points(archive, &obj)?;
        let samples: Vec<serde_json::Value> = (0..s.times.len())
            .map(|i| serde_json::json!({"time": s.times[i], "P": s.positions[i], "ids": s.ids[i]}))
            .collect();
        serde_json::json!({"points": samples, "markerNames": geom::marker_names(archive, &obj)?})
    } else if schema.starts_with("AbcGeom_PolyMesh") {
        let m = geom::read_polymesh(archive, &obj, 0)?;
        serde_json::json!({"mesh": {"P": m.points, "counts": m.face_counts, "indices": m.face_indices}})
    } else if schema.starts_with("AbcGeom_Xform") {
        let mut chain: Vec<archive::ObjectHeader> = parents.into_iter().skip(1).collect();
        chain.push(obj.clone());
        let c = geom::XformChain::new(archive, &chain)?;
        let r = geom::XformReader::new(archive, &obj)?;
        let mut samples = Vec::new();
        for i in 0..r.num_samples {
            let t = r.time_sampling.time(i as usize).context("sample time")?;
            let w = c.world_at(archive, t)?;
            samples.push(serde_json::json!({"time": t, "world": [w[0][3], w[1][3], w[2][3]], "hidden": r.hidden_at(archive, t)?}));
        }
        serde_json::json!({"xform": samples})
    } else {
        anyhow::bail!(
            "{}: {path} is a {schema:?} object; fdls decodes Points, PolyMesh and Xform",
            archive.ogawa.file.display()
        )
    })
}
