//! The sample puppet: a UsdSkel SkelRoot with a Skeleton, its SkelAnimation,
//! and the face Mesh bound to 16 sparse BlendShapes and one corrective.

use std::path::Path;

use anyhow::Result;
use openusd::sdf::{self, FieldKey, Specifier, Value};

use super::face::{channels, corrective_jaw_smile, jaw_rotation, Face};
use super::{sample_layer, ANIM_PATH};
use crate::usdio::{self, tokens, AttrSpec, LayerBuilder};

const CORRECTIVE: &str = "/Face/Head/jawOpen_mouthSmile_L";

/// `apiSchemas = prepend ["SkelBindingAPI"]`.
fn binding() -> Value {
    Value::TokenListOp(sdf::ListOp::<openusd::tf::Token> {
        prepended_items: vec!["SkelBindingAPI".into()],
        ..Default::default()
    })
}

/// Writes the puppet layer.
pub(super) fn write_puppet(path: &Path, face: &Face, names: &[String]) -> Result<()> {
    let mut b = sample_layer("Face");
    b.prim("/Face", Specifier::Def, Some(tokens::SKEL_ROOT))?;
    skeleton(&mut b, names)?;
    mesh(&mut b, face, names)?;
    targets(&mut b, face)?;
    b.write(path)
}

/// The Skeleton (one joint, identity transforms) and its SkelAnimation.
fn skeleton(b: &mut LayerBuilder, names: &[String]) -> Result<()> {
    let identity = || Value::Matrix4dVec(vec![openusd::gf::Matrix4d::IDENTITY]);
    b.prim("/Face/Skel", Specifier::Def, Some(tokens::SKELETON))?;
    b.prim_meta("/Face/Skel", FieldKey::ApiSchemas.as_str(), binding())?;
    b.attr(
        "/Face/Skel",
        AttrSpec::new("joints", "token[]").uniform(),
        usdio::tokens(&["root".to_string()]),
    )?;
    b.attr(
        "/Face/Skel",
        AttrSpec::new("bindTransforms", "matrix4d[]").uniform(),
        identity(),
    )?;
    b.attr(
        "/Face/Skel",
        AttrSpec::new("restTransforms", "matrix4d[]").uniform(),
        identity(),
    )?;
    b.rel("/Face/Skel", tokens::SKEL_ANIMATION_SOURCE, &[ANIM_PATH])?;
    b.prim(ANIM_PATH, Specifier::Def, Some(tokens::SKEL_ANIMATION))?;
    b.attr(
        ANIM_PATH,
        AttrSpec::new(tokens::BLEND_SHAPES, "token[]").uniform(),
        usdio::tokens(names),
    )?;
    b.attr(
        ANIM_PATH,
        AttrSpec::new(tokens::BLEND_SHAPE_WEIGHTS, "float[]"),
        usdio::float_vec(&vec![0.0; names.len()]),
    )?;
    Ok(())
}

/// The face Mesh, bound to the Skeleton and its blend shapes.
fn mesh(b: &mut LayerBuilder, face: &Face, names: &[String]) -> Result<()> {
    let head = "/Face/Head";
    b.prim(head, Specifier::Def, Some(tokens::MESH))?;
    b.prim_meta(head, FieldKey::ApiSchemas.as_str(), binding())?;
    b.attr(
        head,
        AttrSpec::new(tokens::POINTS, "point3f[]"),
        usdio::point3f_vec(&face.rest),
    )?;
    b.attr(
        head,
        AttrSpec::new(tokens::FACE_VERTEX_COUNTS, "int[]"),
        Value::IntVec(face.counts.clone()),
    )?;
    b.attr(
        head,
        AttrSpec::new(tokens::FACE_VERTEX_INDICES, "int[]"),
        Value::IntVec(face.indices.clone()),
    )?;
    b.attr(
        head,
        AttrSpec::new("subdivisionScheme", "token").uniform(),
        Value::Token("none".into()),
    )?;
    b.attr(
        head,
        AttrSpec::new(tokens::SKEL_BLEND_SHAPES, "token[]").uniform(),
        usdio::tokens(names),
    )?;
    let targets: Vec<String> = names.iter().map(|n| format!("{head}/{n}")).collect();
    b.rel(
        head,
        tokens::SKEL_BLEND_SHAPE_TARGETS,
        &targets.iter().map(|s| s.as_str()).collect::<Vec<_>>(),
    )?;
    b.rel(head, tokens::SKEL_SKELETON, &["/Face/Skel"])?;
    b.rel(head, "fdls:correctiveTargets", &[CORRECTIVE])?;
    Ok(())
}

/// A BlendShape's sparse `offsets` and `pointIndices`.
fn sparse_target(b: &mut LayerBuilder, path: &str, ix: Vec<i32>, off: &[[f64; 3]]) -> Result<()> {
    b.attr(
        path,
        AttrSpec::new(tokens::OFFSETS, "vector3f[]").uniform(),
        usdio::point3f_vec(off),
    )?;
    b.attr(
        path,
        AttrSpec::new(tokens::POINT_INDICES, "int[]").uniform(),
        Value::IntVec(ix),
    )?;
    Ok(())
}

/// The BlendShape targets (jawOpen with a true half-way in-between) and the corrective.
fn targets(b: &mut LayerBuilder, face: &Face) -> Result<()> {
    let (rest, uv) = (&face.rest, &face.uv);
    for (name, field) in &channels() {
        let path = format!("/Face/Head/{name}");
        b.prim(&path, Specifier::Def, Some(tokens::BLEND_SHAPE))?;
        let (ix, off) = face.sparse(&|k| field(uv[k].0, uv[k].1, rest[k]));
        if *name == "jawOpen" {
            // The in-between at half weight is the true half rotation; the
            // primary stays the full one, so the response is an arc, not a chord.
            let half: Vec<[f64; 3]> = ix
                .iter()
                .map(|&k| jaw_rotation(rest[k as usize], uv[k as usize].1, 0.16))
                .collect();
            b.attr(
                &path,
                AttrSpec::new("inbetweens:half", "vector3f[]").uniform(),
                usdio::point3f_vec(&half),
            )?;
            b.attr_meta(&path, "inbetweens:half", tokens::WEIGHT, Value::Float(0.5))?;
        }
        sparse_target(b, &path, ix, &off)?;
    }
    b.prim(CORRECTIVE, Specifier::Def, Some(tokens::BLEND_SHAPE))?;
    let (ix, off) = face.sparse(&|k| corrective_jaw_smile(uv[k].0, uv[k].1));
    sparse_target(b, CORRECTIVE, ix, &off)?;
    b.attr(
        CORRECTIVE,
        AttrSpec::new("fdls:drivers", "token[]").uniform().custom(),
        usdio::tokens(&["jawOpen".into(), "mouthSmile_L".into()]),
    )?;
    b.attr(
        CORRECTIVE,
        AttrSpec::new("fdls:schemaVersion", "int")
            .uniform()
            .custom(),
        Value::Int(1),
    )?;
    Ok(())
}
