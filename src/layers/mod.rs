//! USD output: animated weight channels as `over` layers, and shot stages.
//!
//! A weight layer holds only `over` prims: the puppet's SkelAnimation with
//! `uniform token[] blendShapes` and time-sampled `float[] blendShapeWeights`.
//! USD resolves time samples per attribute from the strongest layer that has
//! any, so a layer's samples replace a weaker layer's wholesale; every layer
//! fdls writes therefore carries complete weight arrays (all channels) for
//! every frame it covers, and an artist's layer above it wins wherever it has
//! samples.
//!
//! A shot stage is a layer whose sublayers are, strongest first, any edit
//! layers, the solve, and the puppet: it opens animated in any USD-aware DCC.
//! A stabilised capture's stage also moves the puppet's SkelRoot as the head
//! moved. Stabilised marker tracks go out through [`track`].

pub mod merge;
pub mod retarget;
pub mod track;

use std::path::Path;

use anyhow::{bail, Result};
use openusd::sdf::{Specifier, Value};

use crate::base::frames::Frame;
use crate::provenance::{check_overwritable, Provenance};
use crate::rig::animation::WeightAnimation;
use crate::usdio::{self, tokens, AttrSpec, LayerBuilder, LayerMeta};

/// Writes the weight layer atomically, refusing to replace a file fdls did not write.
pub fn write_weight_layer(
    path: &Path,
    anim: &WeightAnimation,
    meta: LayerMeta,
    prov: &Provenance,
) -> Result<()> {
    check_overwritable(path)?;
    if anim.frames.is_empty() {
        bail!(
            "{}: nothing to write: no frames were solved",
            path.display()
        );
    }
    let mut b = LayerBuilder::new();
    b.time_and_units(&anim.frames, meta);
    b.layer_meta(tokens::CUSTOM_LAYER_DATA, prov.to_custom_layer_data(path));
    b.prim(&anim.anim_path, Specifier::Over, None)?;
    b.attr(
        &anim.anim_path,
        AttrSpec::new(tokens::BLEND_SHAPES, "token[]").uniform(),
        usdio::tokens(&anim.channels),
    )?;
    let samples = anim
        .frames
        .iter()
        .zip(&anim.weights)
        .map(|(&f, w)| (f, usdio::float_vec(w)))
        .collect();
    b.attr_samples(
        &anim.anim_path,
        tokens::BLEND_SHAPE_WEIGHTS,
        "float[]",
        samples,
    )?;
    b.write(path)
}

pub use crate::base::paths::relative_path;

/// Writes a shot stage: sublayers `layers` (strongest first) over the puppet.
pub fn write_shot_stage(
    path: &Path,
    layers: &[&Path],
    puppet: &Path,
    (default_prim, head): (&str, Option<&[[f64; 16]]>),
    frames: &[Frame],
    meta: LayerMeta,
    prov: &Provenance,
) -> Result<()> {
    check_overwritable(path)?;
    let dir = crate::base::paths::folder_of(path);
    let mut subs: Vec<String> = layers
        .iter()
        .map(|l| relative_path(l, dir).display().to_string())
        .collect();
    subs.push(relative_path(puppet, dir).display().to_string());
    let mut b = LayerBuilder::new();
    b.time_and_units(frames, meta);
    b.layer_meta(
        tokens::DEFAULT_PRIM,
        Value::Token(default_prim.trim_start_matches('/').into()),
    );
    b.layer_meta(tokens::CUSTOM_LAYER_DATA, prov.to_custom_layer_data(path));
    b.layer_meta(tokens::SUB_LAYERS, Value::StringVec(subs));
    if let Some(head) = head {
        if head.len() != frames.len() {
            bail!(
                "{}: {} head transforms for {} frames",
                path.display(),
                head.len(),
                frames.len()
            );
        }
        // The captured head motion, as an over on the SkelRoot.
        b.prim(default_prim, Specifier::Over, None)?;
        b.attr(
            default_prim,
            AttrSpec::new(tokens::XFORM_OP_ORDER, "token[]").uniform(),
            usdio::tokens(&[tokens::XFORM_OP_TRANSFORM.to_string()]),
        )?;
        let samples = frames
            .iter()
            .zip(head)
            .map(|(&f, m)| (f, Value::Matrix4d(openusd::gf::Matrix4d(*m))))
            .collect();
        b.attr_samples(
            default_prim,
            tokens::XFORM_OP_TRANSFORM,
            "matrix4d",
            samples,
        )?;
    }
    b.write(path)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::base::units::{StageUnits, UpAxis};
    use crate::provenance::Stage;
    use crate::rig::animation::read_weight_layer;

    fn meta() -> LayerMeta {
        LayerMeta {
            time_codes_per_second: 24.0,
            units: StageUnits {
                meters_per_unit: 0.01,
                up_axis: UpAxis::Y,
            },
        }
    }

    #[test]
    fn a_weight_layer_round_trips_and_is_replaced_only_when_ours() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("w.usdc");
        let anim = WeightAnimation {
            anim_path: "/Face/Skel/Anim".into(),
            channels: vec!["a".into(), "b".into()],
            frames: vec![1001.0, 1002.0],
            weights: vec![vec![0.0, 0.5], vec![1.0, 0.25]],
        };
        write_weight_layer(&path, &anim, meta(), &Provenance::new(Stage::Solve)).unwrap();
        assert_eq!(read_weight_layer(&path).unwrap(), anim);
        // Ours: replaced.
        write_weight_layer(&path, &anim, meta(), &Provenance::new(Stage::Solve)).unwrap();
        // An artist's layer: refused.
        let theirs = dir.path().join("theirs.usda");
        std::fs::write(&theirs, "#usda 1.0\n").unwrap();
        let e =
            write_weight_layer(&theirs, &anim, meta(), &Provenance::new(Stage::Solve)).unwrap_err();
        assert!(format!("{e}").contains("not written by fdls"), "{e}");
        assert_eq!(std::fs::read_to_string(&theirs).unwrap(), "#usda 1.0\n");
        let empty = WeightAnimation {
            frames: Vec::new(),
            weights: Vec::new(),
            ..anim
        };
        let e = write_weight_layer(
            &dir.path().join("e.usda"),
            &empty,
            meta(),
            &Provenance::new(Stage::Solve),
        );
        assert!(e.is_err());
    }

    #[test]
    fn a_stage_names_its_layers_relative_to_itself() {
        let dir = tempfile::tempdir().unwrap();
        let stage = dir.path().join("shots/s.usda");
        let solve = dir.path().join("shots/solve/x.usda");
        let puppet = dir.path().join("assets/p.usda");
        write_shot_stage(
            &stage,
            &[&solve],
            &puppet,
            ("/Face", None),
            &[1001.0, 1010.0],
            meta(),
            &Provenance::new(Stage::ShotStage),
        )
        .unwrap();
        let text = std::fs::read_to_string(&stage).unwrap();
        assert!(
            text.contains("solve/x.usda") && text.contains("../assets/p.usda"),
            "{text}"
        );
        assert!(text.contains("defaultPrim = \"Face\""), "{text}");
    }
}
