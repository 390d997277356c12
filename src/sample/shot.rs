//! The sample shot: an actor performing the truth animation, seen as a
//! capture sees it (every expression a little stronger or weaker than the
//! puppet's, a shifted mask, tracking jitter, a stabilisation that leaves a
//! slow rigid wander, an occlusion); plus the truth layer and a ROM
//! animation to train on.

use std::f64::consts::PI;

use anyhow::Result;
use openusd::sdf::Value;

use super::face::{smoothstep, MARKERS};
use super::{sample_layer, SampleFiles, ANIM_PATH, FIRST_FRAME, FPS, FRAMES, UNITS};
// Deterministic pseudo-random numbers, so the sample is byte-identical everywhere.
use crate::base::rand::Lcg;
use crate::layers;
use crate::layers::track::marker_points;
use crate::provenance::{Provenance, Stage};
use crate::rig::animation::WeightAnimation;
use crate::usdio::{self, tokens, LayerMeta};

/// Writes the shot's marker track (the puppet must be written already).
pub(super) fn write_shot(
    files: &SampleFiles,
    names: &[String],
    marker_vertex: &[usize],
) -> Result<()> {
    let marker_names: Vec<String> = MARKERS.iter().map(|m| m.0.to_string()).collect();
    let truth = truth_weights(names);
    let puppet = crate::rig::read::read_puppet(&files.puppet)?;
    let mut rng = Lcg(77);
    let mask_shift: Vec<[f64; 3]> = marker_vertex
        .iter()
        .map(|_| {
            [
                0.06 + 0.03 * rng.normal(),
                -0.04 + 0.03 * rng.normal(),
                0.02 * rng.normal(),
            ]
        })
        .collect();
    // The actor's own strength of each expression (the truth is what they
    // performed; the markers show how their face does it).
    let strength: Vec<f64> = names
        .iter()
        .map(|_| 1.0 + 0.12 * (2.0 * rng.uniform() - 1.0))
        .collect();
    let wander = Wander::new(&mut rng);
    let occluded = |name: &str, f: usize| name == "lipL_02" && (50..56).contains(&f);
    let mut pts_samples = Vec::new();
    let mut id_samples = Vec::new();
    for (f, w) in truth.iter().enumerate() {
        let acted: Vec<f64> = w
            .iter()
            .zip(&strength)
            .map(|(w, s)| (w * s).min(1.0))
            .collect();
        let g = puppet.evaluate(&acted);
        let t = FIRST_FRAME + f as f64;
        let mut pts = Vec::new();
        let mut ids = Vec::new();
        for (mi, &k) in marker_vertex.iter().enumerate() {
            if occluded(&marker_names[mi], f) {
                continue;
            }
            let jitter = tracking_jitter(&marker_names[mi]);
            let p = [0, 1, 2].map(|c| g[k][c] + mask_shift[mi][c] + jitter * rng.normal());
            pts.push(wander.apply(f as f64 / FPS, p));
            ids.push(mi as i64);
        }
        pts_samples.push((t, usdio::point3f_vec(&pts)));
        id_samples.push((t, Value::Int64Vec(ids)));
    }
    let mut s = sample_layer("Shot");
    s.layer_meta(tokens::START_TIME_CODE, Value::Double(FIRST_FRAME));
    s.layer_meta(
        tokens::END_TIME_CODE,
        Value::Double(FIRST_FRAME + (FRAMES - 1) as f64),
    );
    s.layer_meta(tokens::TIME_CODES_PER_SECOND, Value::Double(FPS));
    marker_points(&mut s, "/Shot/Markers", &marker_names)?;
    s.attr_samples("/Shot/Markers", tokens::POINTS, "point3f[]", pts_samples)?;
    s.attr_samples("/Shot/Markers", tokens::IDS, "int64[]", id_samples)?;
    s.write(&files.shot)
}

/// A head-mounted camera's tracking jitter (cm) by where the marker sits:
/// least on the forehead and nose, most on the lips, chin and jaw line.
fn tracking_jitter(marker: &str) -> f64 {
    if marker.starts_with("forehead") || marker.starts_with("nose") || marker.starts_with("brow") {
        0.015
    } else if marker.starts_with("lip") || marker.starts_with("chin") || marker.starts_with("jaw") {
        0.04
    } else {
        0.025
    }
}

/// What a stabilisation leaves: a slow rigid wander of the head (up to
/// about 0.3° and 0.5 mm) about a point behind the face.
struct Wander {
    phase: [f64; 6],
    hz: [f64; 6],
}

impl Wander {
    fn new(rng: &mut Lcg) -> Wander {
        Wander {
            phase: [0.0; 6].map(|_| 2.0 * PI * rng.uniform()),
            hz: [0.0; 6].map(|_| 0.1 + 0.3 * rng.uniform()),
        }
    }

    fn apply(&self, t: f64, p: [f64; 3]) -> [f64; 3] {
        let s = |i: usize| (2.0 * PI * self.hz[i] * t + self.phase[i]).sin();
        let [ax, ay, az] = [0, 1, 2].map(|i| 0.3f64.to_radians() * s(i));
        let r = nalgebra::Rotation3::from_euler_angles(ax, ay, az);
        let centre = nalgebra::Vector3::new(0.0, 3.0, 0.0);
        let q = r * (nalgebra::Vector3::from(p) - centre) + centre;
        [0, 1, 2].map(|i| q[i] + 0.05 * s(3 + i) / 3f64.sqrt())
    }
}

/// Writes the ROM and the truth weights.
pub(super) fn write_rom_and_truth(files: &SampleFiles, names: &[String]) -> Result<()> {
    let meta = LayerMeta {
        time_codes_per_second: FPS,
        units: UNITS,
    };
    let rom = rom_weights(names);
    let rom_anim = WeightAnimation {
        anim_path: ANIM_PATH.to_string(),
        channels: names.to_vec(),
        frames: (0..rom.len()).map(|f| FIRST_FRAME + f as f64).collect(),
        weights: rom,
    };
    layers::write_weight_layer(
        &files.rom,
        &rom_anim,
        meta,
        &Provenance::new(Stage::SampleRom),
    )?;
    let anim = WeightAnimation {
        anim_path: ANIM_PATH.to_string(),
        channels: names.to_vec(),
        frames: (0..FRAMES).map(|f| FIRST_FRAME + f as f64).collect(),
        weights: truth_weights(names),
    };
    layers::write_weight_layer(
        &files.truth,
        &anim,
        meta,
        &Provenance::new(Stage::SampleTruth),
    )
}

/// The truth animation: smooth, sparse, starting from neutral.
fn truth_weights(names: &[String]) -> Vec<Vec<f64>> {
    let mut rng = Lcg(2024);
    let params: Vec<[f64; 6]> = names
        .iter()
        .map(|_| [0.0; 6].map(|_| rng.uniform()))
        .collect();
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
            let k = (rng.uniform() * d as f64) as usize % d;
            next[k] = rng.uniform();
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
