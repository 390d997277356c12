//! A self-contained sample: a procedural face puppet (UsdSkel, 16 channels,
//! a true in-between on `jawOpen`, one fdls corrective), its painted neutral
//! markers, and a shot with known truth, all written by fdls itself.
//!
//! The shot behaves like a capture, not like the puppet: the paint mask sits
//! slightly off the puppet's markers, every marker jitters, and one lip marker
//! is occluded for a few frames. `fdls demo` solves it.

use std::f64::consts::PI;
use std::path::{Path, PathBuf};

use anyhow::Result;
use openusd::sdf::{self, FieldKey, Specifier, Value};

use crate::layers::{self, LayerMeta, WeightAnimation};
use crate::provenance::Provenance;
use crate::usdio::{self, LayerBuilder, StageUnits, UpAxis};

const NU: usize = 41;
const NV: usize = 51;
pub const FIRST_FRAME: f64 = 1001.0;
pub const FRAMES: usize = 120;
pub const FPS: f64 = 24.0;
pub const ANIM_PATH: &str = "/Face/Skel/Anim";

/// The files `write_sample` produces.
#[derive(Debug, Clone)]
pub struct SampleFiles {
    pub puppet: PathBuf,
    pub rom: PathBuf,
    pub markers: PathBuf,
    pub shot: PathBuf,
    pub truth: PathBuf,
    /// A two-shot sequence manifest of the sample (`fdls farm bundle`).
    pub sequence: PathBuf,
}

/// Surface point of grid coordinates (u, v) in [-1, 1]², centimetres, Y up, +Z forward.
fn surface(u: f64, v: f64) -> [f64; 3] {
    let x = 7.0 * u;
    let y = 10.0 * v;
    let dome = (1.0 - 0.55 * u * u - 0.3 * v * v).max(0.05).sqrt();
    let nose = 2.2 * (-((u / 0.12).powi(2) + ((v - 0.02) / 0.22).powi(2))).exp();
    let brow = 0.6 * (-((v - 0.45) / 0.08).powi(2)).exp() * (1.0 - u * u);
    let chin = 0.7 * (-((u / 0.35).powi(2) + ((v + 0.75) / 0.12).powi(2))).exp();
    [x, y, 9.0 * dome + nose + brow + chin]
}

fn gauss(u: f64, v: f64, cu: f64, cv: f64, r: f64) -> f64 {
    (-((u - cu).powi(2) + (v - cv).powi(2)) / (r * r)).exp()
}

fn smoothstep(e0: f64, e1: f64, x: f64) -> f64 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// The lower face, moved by the jaw.
fn jaw_mask(v: f64) -> f64 {
    smoothstep(-0.3, -0.5, v)
}

/// Jaw rotation about a hinge behind the cheeks: nonlinear in the angle,
/// which is what the in-between captures.
fn jaw_rotation(p: [f64; 3], v: f64, angle: f64) -> [f64; 3] {
    let (hy, hz) = (-1.0, -4.0);
    let a = angle * jaw_mask(v);
    let (y, z) = (p[1] - hy, p[2] - hz);
    let (s, c) = a.sin_cos();
    [0.0, hy + c * y + s * z - p[1], hz - s * y + c * z - p[2]]
}

type Field = Box<dyn Fn(f64, f64, [f64; 3]) -> [f64; 3]>;

fn channels() -> Vec<(&'static str, Field)> {
    let mirror = |f: fn(f64, f64, [f64; 3]) -> [f64; 3]| -> Field {
        Box::new(move |u, v, p| {
            let o = f(-u, v, [-p[0], p[1], p[2]]);
            [-o[0], o[1], o[2]]
        })
    };
    fn smile(u: f64, v: f64, _: [f64; 3]) -> [f64; 3] {
        let g = gauss(u, v, 0.3, -0.38, 0.18);
        [0.45 * g, 0.55 * g, -0.15 * g]
    }
    fn blink(u: f64, v: f64, _: [f64; 3]) -> [f64; 3] {
        let g = gauss(u, v, 0.38, 0.3, 0.11);
        [0.0, -0.55 * g, 0.12 * g]
    }
    fn brow_inner(u: f64, v: f64, _: [f64; 3]) -> [f64; 3] {
        let g = gauss(u, v, 0.15, 0.5, 0.14);
        [0.0, 0.6 * g, 0.05 * g]
    }
    fn brow_down(u: f64, v: f64, _: [f64; 3]) -> [f64; 3] {
        let g = gauss(u, v, 0.38, 0.47, 0.15);
        [-0.1 * g, -0.45 * g, 0.0]
    }
    fn puff(u: f64, v: f64, _: [f64; 3]) -> [f64; 3] {
        let g = gauss(u, v, 0.52, -0.22, 0.2);
        [0.3 * g, 0.0, 0.55 * g]
    }
    vec![
        ("browDown_L", Box::new(brow_down) as Field),
        ("browDown_R", mirror(brow_down)),
        ("browInnerUp_L", Box::new(brow_inner)),
        ("browInnerUp_R", mirror(brow_inner)),
        ("cheekPuff_L", Box::new(puff)),
        ("cheekPuff_R", mirror(puff)),
        ("eyeBlink_L", Box::new(blink)),
        ("eyeBlink_R", mirror(blink)),
        (
            "jawForward",
            Box::new(|_, v, _| [0.0, 0.0, 0.7 * jaw_mask(v)]),
        ),
        ("jawLeft", Box::new(|_, v, _| [0.8 * jaw_mask(v), 0.0, 0.0])),
        ("jawOpen", Box::new(|_, v, p| jaw_rotation(p, v, 0.32))),
        (
            "jawRight",
            Box::new(|_, v, _| [-0.8 * jaw_mask(v), 0.0, 0.0]),
        ),
        (
            "mouthFunnel",
            Box::new(|u, v, _| {
                let g = gauss(u, v, 0.0, -0.38, 0.2);
                [0.0, 0.0, 0.5 * g]
            }),
        ),
        (
            "mouthPucker",
            Box::new(|u, v, _| {
                let g = gauss(u, v, 0.0, -0.38, 0.25);
                [-0.9 * u * g, 0.0, 0.35 * g]
            }),
        ),
        ("mouthSmile_L", Box::new(smile)),
        ("mouthSmile_R", mirror(smile)),
    ]
}

/// The corrective for smiling with the jaw open: corners pull back and up.
fn corrective_jaw_smile(u: f64, v: f64) -> [f64; 3] {
    let g = gauss(u, v, 0.3, -0.42, 0.15);
    [0.15 * g, 0.3 * g, -0.25 * g]
}

const MARKERS: &[(&str, f64, f64)] = &[
    ("noseBridge", 0.0, 0.3),
    ("noseTip", 0.0, 0.02),
    ("foreheadL", 0.25, 0.75),
    ("foreheadR", -0.25, 0.75),
    ("browL_01", 0.15, 0.5),
    ("browL_02", 0.38, 0.48),
    ("browR_01", -0.15, 0.5),
    ("browR_02", -0.38, 0.48),
    ("eyeL_01", 0.38, 0.34),
    ("eyeL_02", 0.46, 0.28),
    ("eyeR_01", -0.38, 0.34),
    ("eyeR_02", -0.46, 0.28),
    ("cheekL_01", 0.5, -0.15),
    ("cheekL_02", 0.6, -0.3),
    ("cheekL_03", 0.4, 0.05),
    ("cheekR_01", -0.5, -0.15),
    ("cheekR_02", -0.6, -0.3),
    ("cheekR_03", -0.4, 0.05),
    ("lipC_01", 0.0, -0.32),
    ("lipC_02", 0.0, -0.44),
    ("lipL_01", 0.15, -0.34),
    ("lipL_02", 0.3, -0.38),
    ("lipL_03", 0.15, -0.44),
    ("lipR_01", -0.15, -0.34),
    ("lipR_02", -0.3, -0.38),
    ("lipR_03", -0.15, -0.44),
    ("chinC", 0.0, -0.72),
    ("chinL", 0.22, -0.64),
    ("chinR", -0.22, -0.64),
    ("jawlineL_01", 0.55, -0.55),
    ("jawlineL_02", 0.7, -0.4),
    ("jawlineR_01", -0.55, -0.55),
    ("jawlineR_02", -0.7, -0.4),
];

fn grid_uv(i: usize, j: usize) -> (f64, f64) {
    (
        -1.0 + 2.0 * i as f64 / (NU - 1) as f64,
        -1.0 + 2.0 * j as f64 / (NV - 1) as f64,
    )
}

fn nearest_vertex(u: f64, v: f64) -> usize {
    let i = (((u + 1.0) / 2.0) * (NU - 1) as f64).round() as usize;
    let j = (((v + 1.0) / 2.0) * (NV - 1) as f64).round() as usize;
    j * NU + i
}

/// Deterministic pseudo-random numbers, so the sample is byte-identical everywhere.
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64) / ((1u64 << 53) as f64)
    }
    fn normal(&mut self) -> f64 {
        let (a, b) = (self.next().max(1e-12), self.next());
        (-2.0 * a.ln()).sqrt() * (2.0 * PI * b).cos()
    }
}

/// The truth animation: smooth, sparse, starting from neutral.
fn truth_weights(names: &[String]) -> Vec<Vec<f64>> {
    let mut rng = Lcg(2024);
    let params: Vec<[f64; 6]> = names.iter().map(|_| [0.0; 6].map(|_| rng.next())).collect();
    (0..FRAMES)
        .map(|f| {
            let t = f as f64 / FPS;
            let ramp = smoothstep(0.0, 12.0, f as f64); // neutral at the first frame
            names
                .iter()
                .zip(&params)
                .map(|(n, p)| {
                    let s = (2.0 * PI * (0.15 + 0.5 * p[0]) * t + 6.0 * p[1]).sin()
                        + 0.6 * (2.0 * PI * (0.4 + 0.8 * p[2]) * t + 6.0 * p[3]).sin();
                    let amp = if n.starts_with("jawLeft") || n.starts_with("jawRight") {
                        0.5
                    } else {
                        0.9
                    };
                    (ramp * amp * (0.55 * s - 0.15 + 0.3 * p[4])).clamp(0.0, 1.0)
                })
                .collect()
        })
        .collect()
}

/// A range-of-motion animation: every channel ramped alone, jaw openings
/// combined with the mouth shapes, then sparse random mixtures, all smooth.
fn rom_weights(names: &[String]) -> Vec<Vec<f64>> {
    let d = names.len();
    let mut out = Vec::new();
    let ramp = |out: &mut Vec<Vec<f64>>, base: &[f64], k: usize, top: f64| {
        for f in 0..=16 {
            let mut w = base.to_vec();
            w[k] = top * (PI * f as f64 / 16.0).sin();
            out.push(w);
        }
    };
    for k in 0..d {
        ramp(&mut out, &vec![0.0; d], k, 1.0);
    }
    let jaw = names.iter().position(|n| n == "jawOpen").unwrap_or(0);
    for level in [0.3, 0.6, 0.9] {
        let mut base = vec![0.0; d];
        base[jaw] = level;
        for k in (0..d).filter(|&k| names[k].starts_with("mouth") || names[k].starts_with("cheek"))
        {
            ramp(&mut out, &base, k, 1.0);
        }
    }
    let mut rng = Lcg(4242);
    let mut prev = vec![0.0; d];
    for _ in 0..60 {
        let mut next = vec![0.0; d];
        for _ in 0..3 {
            let k = (rng.next() * d as f64) as usize % d;
            next[k] = rng.next();
        }
        for f in 1..=8 {
            let t = smoothstep(0.0, 1.0, f as f64 / 8.0);
            out.push(
                prev.iter()
                    .zip(&next)
                    .map(|(a, b)| a + t * (b - a))
                    .collect(),
            );
        }
        prev = next;
    }
    out
}

/// A layer with the sample's stage metadata (centimetres, Y up).
fn sample_layer(default_prim: &str, units: StageUnits) -> LayerBuilder {
    let mut b = LayerBuilder::new();
    b.layer_meta("defaultPrim", Value::Token(default_prim.into()));
    b.layer_meta("metersPerUnit", Value::Double(units.meters_per_unit));
    b.layer_meta("upAxis", Value::Token(units.up_axis.token().into()));
    b
}

/// A Points prim (under a typeless root) carrying the marker names.
fn marker_points(b: &mut LayerBuilder, path: &str, names: &[String]) -> Result<()> {
    let root = &path[..path[1..].find('/').map(|i| i + 1).unwrap_or(path.len())];
    b.prim(root, Specifier::Def, None)?;
    b.prim(path, Specifier::Def, Some("Points"))?;
    b.attr(
        path,
        "markerNames",
        "token[]",
        true,
        true,
        usdio::tokens(names),
    )?;
    Ok(())
}

/// A BlendShape's sparse `offsets` and `pointIndices`.
fn sparse_target(b: &mut LayerBuilder, path: &str, ix: Vec<i32>, off: &[[f64; 3]]) -> Result<()> {
    b.attr(
        path,
        "offsets",
        "vector3f[]",
        true,
        false,
        usdio::point3f_vec(off),
    )?;
    b.attr(
        path,
        "pointIndices",
        "int[]",
        true,
        false,
        Value::IntVec(ix),
    )?;
    Ok(())
}

/// Writes puppet.usda, rom.usda, markers_neutral.usda, shot/markers.usda and shot/truth_weights.usda into `dir`.
pub fn write_sample(dir: &Path) -> Result<SampleFiles> {
    let files = SampleFiles {
        puppet: dir.join("puppet.usda"),
        rom: dir.join("rom.usda"),
        markers: dir.join("markers_neutral.usda"),
        shot: dir.join("shot").join("markers.usda"),
        truth: dir.join("shot").join("truth_weights.usda"),
        sequence: dir.join("sequence.toml"),
    };
    let units = StageUnits {
        meters_per_unit: 0.01,
        up_axis: UpAxis::Y,
    };
    let mut rest = Vec::with_capacity(NU * NV);
    let mut uv = Vec::with_capacity(NU * NV);
    for j in 0..NV {
        for i in 0..NU {
            let (u, v) = grid_uv(i, j);
            rest.push(surface(u, v));
            uv.push((u, v));
        }
    }
    let mut counts = Vec::new();
    let mut indices = Vec::new();
    for j in 0..NV - 1 {
        for i in 0..NU - 1 {
            counts.push(4);
            let a = (j * NU + i) as i32;
            indices.extend([a, a + 1, a + 1 + NU as i32, a + NU as i32]);
        }
    }
    let chans = channels();
    let names: Vec<String> = chans.iter().map(|(n, _)| n.to_string()).collect();

    let mut b = sample_layer("Face", units);
    b.layer_meta(
        "customLayerData",
        Provenance::new("sample").to_custom_layer_data(),
    );
    b.prim("/Face", Specifier::Def, Some("SkelRoot"))?;
    b.prim("/Face/Skel", Specifier::Def, Some("Skeleton"))?;
    let binding = || {
        let mut l = sdf::ListOp::<openusd::tf::Token>::default();
        l.prepended_items = vec!["SkelBindingAPI".into()];
        Value::TokenListOp(l)
    };
    b.prim_meta("/Face/Skel", FieldKey::ApiSchemas.as_str(), binding())?;
    b.attr(
        "/Face/Skel",
        "joints",
        "token[]",
        true,
        false,
        usdio::tokens(&["root".to_string()]),
    )?;
    b.attr(
        "/Face/Skel",
        "bindTransforms",
        "matrix4d[]",
        true,
        false,
        Value::Matrix4dVec(vec![openusd::gf::Matrix4d::IDENTITY]),
    )?;
    b.attr(
        "/Face/Skel",
        "restTransforms",
        "matrix4d[]",
        true,
        false,
        Value::Matrix4dVec(vec![openusd::gf::Matrix4d::IDENTITY]),
    )?;
    b.rel("/Face/Skel", "skel:animationSource", &[ANIM_PATH])?;
    b.prim(ANIM_PATH, Specifier::Def, Some("SkelAnimation"))?;
    b.attr(
        ANIM_PATH,
        "blendShapes",
        "token[]",
        true,
        false,
        usdio::tokens(&names),
    )?;
    b.attr(
        ANIM_PATH,
        "blendShapeWeights",
        "float[]",
        false,
        false,
        usdio::float_vec(&vec![0.0; names.len()]),
    )?;
    b.prim("/Face/Head", Specifier::Def, Some("Mesh"))?;
    b.prim_meta("/Face/Head", FieldKey::ApiSchemas.as_str(), binding())?;
    b.attr(
        "/Face/Head",
        "points",
        "point3f[]",
        false,
        false,
        usdio::point3f_vec(&rest),
    )?;
    b.attr(
        "/Face/Head",
        "faceVertexCounts",
        "int[]",
        false,
        false,
        Value::IntVec(counts),
    )?;
    b.attr(
        "/Face/Head",
        "faceVertexIndices",
        "int[]",
        false,
        false,
        Value::IntVec(indices),
    )?;
    b.attr(
        "/Face/Head",
        "subdivisionScheme",
        "token",
        true,
        false,
        Value::Token("none".into()),
    )?;
    b.attr(
        "/Face/Head",
        "skel:blendShapes",
        "token[]",
        true,
        false,
        usdio::tokens(&names),
    )?;
    let targets: Vec<String> = names.iter().map(|n| format!("/Face/Head/{n}")).collect();
    b.rel(
        "/Face/Head",
        "skel:blendShapeTargets",
        &targets.iter().map(|s| s.as_str()).collect::<Vec<_>>(),
    )?;
    b.rel("/Face/Head", "skel:skeleton", &["/Face/Skel"])?;
    let corrective = "/Face/Head/jawOpen_mouthSmile_L";
    b.rel("/Face/Head", "fdls:correctiveTargets", &[corrective])?;

    // Sparse targets: only points that move.
    let sparse = |field: &dyn Fn(usize) -> [f64; 3]| -> (Vec<i32>, Vec<[f64; 3]>) {
        let mut ix = Vec::new();
        let mut off = Vec::new();
        for k in 0..rest.len() {
            let o = field(k);
            if o.iter().any(|c| c.abs() > 1e-5) {
                ix.push(k as i32);
                off.push(o);
            }
        }
        (ix, off)
    };
    for (name, field) in &chans {
        let path = format!("/Face/Head/{name}");
        b.prim(&path, Specifier::Def, Some("BlendShape"))?;
        let (ix, off) = sparse(&|k| field(uv[k].0, uv[k].1, rest[k]));
        if *name == "jawOpen" {
            // The in-between at half weight is the true half rotation; the
            // primary stays the full one, so the response is an arc, not a chord.
            let half: Vec<[f64; 3]> = ix
                .iter()
                .map(|&k| jaw_rotation(rest[k as usize], uv[k as usize].1, 0.16))
                .collect();
            b.attr(
                &path,
                "inbetweens:half",
                "vector3f[]",
                true,
                false,
                usdio::point3f_vec(&half),
            )?;
            b.attr_meta(&path, "inbetweens:half", "weight", Value::Float(0.5))?;
        }
        sparse_target(&mut b, &path, ix, &off)?;
    }
    b.prim(corrective, Specifier::Def, Some("BlendShape"))?;
    let (ix, off) = sparse(&|k| corrective_jaw_smile(uv[k].0, uv[k].1));
    sparse_target(&mut b, corrective, ix, &off)?;
    b.attr(
        corrective,
        "fdls:drivers",
        "token[]",
        true,
        true,
        usdio::tokens(&["jawOpen".into(), "mouthSmile_L".into()]),
    )?;
    b.attr(
        corrective,
        "fdls:schemaVersion",
        "int",
        true,
        true,
        Value::Int(1),
    )?;
    b.write(&files.puppet)?;

    // Neutral markers at mesh vertices: they lie on the neutral surface.
    let marker_names: Vec<String> = MARKERS.iter().map(|m| m.0.to_string()).collect();
    let marker_vertex: Vec<usize> = MARKERS
        .iter()
        .map(|&(_, u, v)| nearest_vertex(u, v))
        .collect();
    let neutral: Vec<[f64; 3]> = marker_vertex.iter().map(|&k| rest[k]).collect();
    let mut m = sample_layer("Face", units);
    marker_points(&mut m, "/Face/Markers", &marker_names)?;
    m.attr(
        "/Face/Markers",
        "points",
        "point3f[]",
        false,
        false,
        usdio::point3f_vec(&neutral),
    )?;
    m.write(&files.markers)?;

    // The shot: the puppet driven by the truth, seen through a shifted mask
    // with tracking jitter and an occlusion.
    let truth = truth_weights(&names);
    let puppet = crate::rig::read::read_puppet(&files.puppet)?;
    let mut rng = Lcg(77);
    let mask_shift: Vec<[f64; 3]> = neutral
        .iter()
        .map(|_| {
            [
                0.06 + 0.03 * rng.normal(),
                -0.04 + 0.03 * rng.normal(),
                0.02 * rng.normal(),
            ]
        })
        .collect();
    let occluded = |name: &str, f: usize| name == "lipL_02" && (50..56).contains(&f);
    let mut pts_samples = Vec::new();
    let mut id_samples = Vec::new();
    for (f, w) in truth.iter().enumerate() {
        let g = puppet.evaluate(w);
        let t = FIRST_FRAME + f as f64;
        let mut pts = Vec::new();
        let mut ids = Vec::new();
        for (mi, &k) in marker_vertex.iter().enumerate() {
            if occluded(&marker_names[mi], f) {
                continue;
            }
            let jitter = 0.015;
            pts.push([0, 1, 2].map(|c| g[k][c] + mask_shift[mi][c] + jitter * rng.normal()));
            ids.push(mi as i64);
        }
        pts_samples.push((t, usdio::point3f_vec(&pts)));
        id_samples.push((t, Value::Int64Vec(ids)));
    }
    let frames: Vec<f64> = (0..FRAMES).map(|f| FIRST_FRAME + f as f64).collect();
    let mut s = sample_layer("Shot", units);
    s.layer_meta("startTimeCode", Value::Double(frames[0]));
    s.layer_meta("endTimeCode", Value::Double(*frames.last().unwrap()));
    s.layer_meta("timeCodesPerSecond", Value::Double(FPS));
    marker_points(&mut s, "/Shot/Markers", &marker_names)?;
    s.attr_samples("/Shot/Markers", "points", "point3f[]", pts_samples)?;
    s.attr_samples("/Shot/Markers", "ids", "int64[]", id_samples)?;
    s.write(&files.shot)?;

    let rom = rom_weights(&names);
    let rom_anim = WeightAnimation {
        anim_path: ANIM_PATH.to_string(),
        channels: names.clone(),
        frames: (0..rom.len()).map(|f| FIRST_FRAME + f as f64).collect(),
        weights: rom,
    };
    let meta = LayerMeta {
        time_codes_per_second: FPS,
        units,
    };
    layers::write_weight_layer(&files.rom, &rom_anim, meta, &Provenance::new("sample-rom"))?;
    let anim = WeightAnimation {
        anim_path: ANIM_PATH.to_string(),
        channels: names,
        frames,
        weights: truth,
    };
    layers::write_weight_layer(&files.truth, &anim, meta, &Provenance::new("sample-truth"))?;
    write_sequence(dir, &files)?;
    Ok(files)
}

/// The sample as a two-shot sequence: the shot's first and second halves,
/// each with its own anchor layer (a neutral anchor on the first frame).
fn write_sequence(dir: &Path, files: &SampleFiles) -> Result<()> {
    use crate::layers::anchors::{AnchorPose, AnchorSet, AnchorSource};
    for shot in ["sh010", "sh020"] {
        let set = AnchorSet {
            anchors: vec![AnchorPose {
                frame: FIRST_FRAME,
                weights: Default::default(),
                source: AnchorSource::Neutral,
            }],
        };
        set.write(
            &dir.join("shot").join(format!("anchors_{shot}.usda")),
            &Provenance::new("anchors"),
        )?;
    }
    let text = "# fdls sequence manifest (format 1): the built-in sample as two shots.
# fdls farm bundle --sequence sequence.toml --out job   then   openjd run job/template.yaml -p file://job/parameters.json
version = 1
name = \"fdls_sample\"
puppet = \"puppet.usda\"                 # paths are relative to this file
markers = \"markers_neutral.usda\"
roms = [\"rom.usda\"]
seed = 1
model = \"model\"                        # the Train step writes it (skipped when current)
method = \"learned\"                     # or \"qp\" (no training)
output = \"farm\"                        # <output>/<shot>/<shot>.usda, chunks/, qc/
chunk_size = 24

[[shot]]
name = \"sh010\"
markers = \"shot/markers.usda\"
frames = \"1001-1060\"
anchors = \"shot/anchors_sh010.usda\"

[[shot]]
name = \"sh020\"
markers = \"shot/markers.usda\"
frames = \"1061-1120\"
anchors = \"shot/anchors_sh020.usda\"
";
    if files.sequence.exists()
        && !std::fs::read_to_string(&files.sequence)
            .is_ok_and(|t| t.starts_with("# fdls sequence manifest"))
    {
        anyhow::bail!(
            "{}: exists and was not written by fdls; refusing to overwrite it",
            files.sequence.display()
        );
    }
    crate::atomic::write_file(&files.sequence, text.as_bytes())
}
