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

/// A time sampling in words, with its rate and first frame where uniform.
fn sampling_in_words(ts: &archive::TimeSampling) -> String {
    use archive::TimeSampling::*;
    match ts {
        Uniform { start, step } if *step > 0.0 => {
            let fps = 1.0 / step;
            format!(
                "uniform, {} fps from frame {} ({start} s)",
                round6(fps),
                round6(start * fps)
            )
        }
        Uniform { start, step } => format!("uniform, start {start} s, step {step} s"),
        Cyclic { period, times } => format!(
            "cyclic, {} sample(s) every {period} s from {} s",
            times.len(),
            times.first().copied().unwrap_or(0.0)
        ),
        Acyclic { times } => format!(
            "acyclic, {} time(s), {}..{} s",
            times.len(),
            times.first().copied().unwrap_or(0.0),
            times.last().copied().unwrap_or(0.0)
        ),
    }
}

fn round6(x: f64) -> f64 {
    (x * 1e6).round() / 1e6
}

/// When a property's samples are: frames for a uniform sampling, else times.
fn samples_in_words(archive: &Archive, p: &archive::PropertyHeader) -> String {
    use archive::TimeSampling::*;
    let n = p.num_samples;
    let count = format!("{n} sample{}", if n == 1 { "" } else { "s" });
    match archive.time_samplings.get(p.time_sampling) {
        Some(Uniform { start, step }) if *step > 0.0 && n > 1 => {
            let fps = 1.0 / step;
            let first = round6(start * fps);
            format!("{count}, frames {first}-{}", round6(first + (n - 1) as f64))
        }
        Some(Acyclic { times }) if n > 1 && !times.is_empty() => format!(
            "{count}, {}..{} s",
            times[0],
            times[(n as usize - 1).min(times.len() - 1)]
        ),
        _ => count,
    }
}

/// A listing of an archive for people (`fdls abc ls`): its time samplings,
/// then its object tree, each object with its schema and properties (type,
/// samples in frames).
pub fn describe(archive: &Archive) -> anyhow::Result<String> {
    use std::fmt::Write;
    let mut out = String::new();
    writeln!(out, "archive {}", archive.ogawa.file.display())?;
    for (k, v) in &archive.meta.0 {
        let what = match k.as_str() {
            "_ai_AlembicVersion" => "written by",
            "_ai_Application" => "application",
            "_ai_Description" => "description",
            "_ai_DateWritten" => "date",
            other => other,
        };
        writeln!(out, "  {what}: {v}")?;
    }
    writeln!(out, "time samplings")?;
    for (i, ts) in archive.time_samplings.iter().enumerate() {
        writeln!(out, "  {i}: {}", sampling_in_words(ts))?;
    }
    writeln!(out, "objects")?;
    archive.walk(|obj, parents| {
        let schema = obj.schema();
        let schema = schema
            .trim_start_matches("AbcGeom_")
            .split("_v")
            .next()
            .unwrap_or_default();
        writeln!(
            out,
            "{:indent$}{}  {}",
            "",
            obj.full_name,
            if schema.is_empty() {
                "(no schema)"
            } else {
                schema
            },
            indent = 2 * parents.len()
        )?;
        let top = archive.properties_group(obj)?;
        describe_props(archive, top, parents.len() + 1, &mut out)?;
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
        let kind = match p.kind {
            archive::PropertyKind::Compound => "compound".to_string(),
            archive::PropertyKind::Scalar => format!(
                "{}{}",
                format!("{:?}", p.pod).to_ascii_lowercase(),
                if p.extent > 1 {
                    format!("x{}", p.extent)
                } else {
                    String::new()
                }
            ),
            archive::PropertyKind::Array => format!(
                "{}{}[]",
                format!("{:?}", p.pod).to_ascii_lowercase(),
                if p.extent > 1 {
                    format!("x{}", p.extent)
                } else {
                    String::new()
                }
            ),
        };
        let when = if p.kind == archive::PropertyKind::Compound {
            String::new()
        } else {
            format!(", {}", samples_in_words(archive, &p))
        };
        let meta: Vec<String> = p.meta.0.iter().map(|(k, v)| format!("{k}={v}")).collect();
        writeln!(
            out,
            "{:indent$}.{}  {kind}{when}{}",
            "",
            p.name,
            if meta.is_empty() {
                String::new()
            } else {
                format!("  ({})", meta.join(", "))
            },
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
