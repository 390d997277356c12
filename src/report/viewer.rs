//! The QC page's viewer: the solved face moving next to the captured markers,
//! drawn with WebGL by a small script of our own (`viewer.js`, inlined), from
//! the [`Scene`] packed into the page. Positions are quantised to 16 bits; for
//! a linear puppet the page gets the decimated shapes and evaluates g(w) from
//! each frame's weights (a few MB for any length of shot), and only a puppet
//! with correctives or in-betweens gets its positions baked per frame.
//!
//! Why not three.js: one mesh, points and lines need ~300 lines of WebGL, and
//! a page with no bundled library has nothing to update or license.

use std::fmt::Write as _;

use base64::Engine as _;
use serde_json::{json, Value};

use super::qc::Qc;
use super::scene::{Panel, Scene};

const JS: &str = include_str!("viewer.js");

fn b64(bytes: &[u8]) -> String {
    base64::engine::general_purpose::STANDARD.encode(bytes)
}

fn i16s(v: &[i16]) -> String {
    b64(&v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>())
}

fn f32s(v: &[f32]) -> String {
    b64(&v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>())
}

/// The 16-bit code of an occluded marker.
const MISSING: i16 = i16::MIN;

/// Positions relative to the camera's centre, in steps of `step`.
struct Quantiser {
    centre: [f64; 3],
    step: f64,
}

impl Quantiser {
    fn code(&self, p: [f64; 3]) -> [i16; 3] {
        [0, 1, 2].map(|k| {
            ((p[k] - self.centre[k]) / self.step)
                .round()
                .clamp(-32767.0, 32767.0) as i16
        })
    }
    fn points<'a>(&self, pts: impl Iterator<Item = &'a Option<[f64; 3]>>) -> Vec<i16> {
        pts.flat_map(|p| match p {
            Some(p) => self.code(*p),
            None => [MISSING; 3],
        })
        .collect()
    }
}

/// A linear puppet's shapes, each column quantised with its own step.
fn basis_json(mesh: &crate::rig::Puppet) -> Value {
    let b = mesh.linear_basis();
    let cols: Vec<Value> = (0..b.ncols())
        .map(|k| {
            let col = b.column(k);
            let m = col.iter().fold(0.0f64, |m, x| m.max(x.abs()));
            let step = if m > 0.0 { m / 32000.0 } else { 1.0 };
            let v: Vec<i16> = col.iter().map(|x| (x / step).round() as i16).collect();
            json!({"step": step, "data": i16s(&v)})
        })
        .collect();
    Value::Array(cols)
}

/// One panel: its weights (NaN where it has no sample), the puppet's markers
/// and, for a puppet the page cannot evaluate, the posed points per frame.
fn panel_json(s: &Scene, p: &Panel, q: &Quantiser, linear: bool) -> Value {
    let mesh = &s.mesh.puppet;
    let nc = mesh.channels.len();
    let w: Vec<f32> = p
        .weights
        .iter()
        .flat_map(|w| match w {
            Some(w) => w.iter().map(|&x| x as f32).collect::<Vec<_>>(),
            None => vec![f32::NAN; nc],
        })
        .collect();
    let m: Vec<i16> = p
        .markers
        .iter()
        .flat_map(|f| match f {
            Some(f) => f.iter().flat_map(|&x| q.code(x)).collect::<Vec<_>>(),
            None => vec![MISSING; 3 * s.marker_names.len()],
        })
        .collect();
    let mut v = json!({"label": p.label, "weights": f32s(&w), "markers": i16s(&m)});
    if !linear {
        let baked: Vec<i16> = p
            .weights
            .iter()
            .flat_map(|w| match w {
                Some(w) => mesh.evaluate(w).iter().flat_map(|&x| q.code(x)).collect(),
                None => vec![MISSING; 3 * mesh.rest.len()],
            })
            .collect();
        v["positions"] = Value::String(i16s(&baked));
    }
    v
}

/// The scene as the page's JSON.
pub fn scene_json(qc: &Qc) -> Value {
    let s: &Scene = &qc.scene;
    let mesh = &s.mesh.puppet;
    let c = s.camera;
    // One step for every position: the head's extent (and the markers')
    // over 32,000 steps, about 10 µm on a human head.
    let extent = mesh
        .rest
        .iter()
        .chain(s.captured.iter().flatten().flatten())
        .map(|p| {
            (0..3)
                .map(|k| (p[k] - c.centre[k]).abs())
                .fold(0.0f64, f64::max)
        })
        .filter(|e| e.is_finite())
        .fold(c.half_height, f64::max);
    let q = Quantiser {
        centre: c.centre,
        step: extent / 32000.0,
    };
    let rest: Vec<i16> = mesh.rest.iter().flat_map(|p| q.code(*p)).collect();
    let tris: Vec<u8> = s
        .mesh
        .triangles
        .iter()
        .flatten()
        .flat_map(|&v| (v as u16).to_le_bytes())
        .collect();
    let linear = mesh.is_linear();
    let basis = if linear {
        basis_json(mesh)
    } else {
        Value::Null
    };
    let panels: Vec<Value> = s
        .panels
        .iter()
        .map(|p| panel_json(s, p, &q, linear))
        .collect();
    let captured: Vec<i16> = q.points(s.captured.iter().flatten());
    let ranked: Vec<Value> = qc
        .suggested_anchors
        .iter()
        .zip(
            qc.suggestion_residual_mm
                .iter()
                .zip(&qc.suggestion_uncertainty),
        )
        .map(|(f, (r, u))| json!({"frame": f, "rmse_mm": r, "uncertainty": u}))
        .collect();
    json!({
        "frames": s.frames,
        "frameCount": s.frames.len(),
        "fps": s.fps,
        "mmPerUnit": s.mm_per_unit,
        "step": q.step,
        "camera": {"up": c.up, "front": c.front, "right": c.right, "halfHeight": c.half_height},
        "channels": mesh.channels.iter().map(|c| c.name.clone()).collect::<Vec<_>>(),
        "mesh": {"points": mesh.rest.len(), "rest": i16s(&rest), "triangles": b64(&tris), "basis": basis},
        "markers": {"names": s.marker_names, "captured": i16s(&captured)},
        "panels": panels,
        "marks": {
            "suggested": ranked,
            "worst": qc.worst_frames.iter().map(|w| json!({"frame": w.frame, "rmse_mm": w.rmse_mm})).collect::<Vec<_>>(),
            "anchors": qc.anchor_frames,
        },
    })
}

/// The viewer section: panels, transport and the scrubber with its marks.
pub fn viewer(h: &mut String, qc: &Qc) {
    let s = &qc.scene;
    h.push_str(r#"<h2 id="viewer">The solve, frame by frame</h2>
<p class="note">Each panel is the puppet posed by one layer's weights, from the front and in profile (drag to turn, double-click to reset). Coloured dots are the shot's markers after shape alignment, small dark dots the puppet's markers g(w); the line between them, and the shot's dot, are coloured by the residual:
<span class="swatch" style="background:#2ca02c"></span> under 1 mm <span class="swatch" style="background:#e6c619"></span> 2 mm <span class="swatch" style="background:#d62728"></span> 4 mm and over. Keys: space plays, ← → step.</p>
<div id="panels">"#);
    for (i, p) in s.panels.iter().enumerate() {
        let _ = write!(
            h,
            r#"<figure class="panel"><figcaption>{}</figcaption><canvas class="view" data-panel="{i}" width="600" height="340"></canvas></figure>"#,
            super::html::esc(&p.label)
        );
    }
    let _ = write!(
        h,
        r#"</div><div id="transport"><button id="prev" title="previous frame (←)">&#9664;&#9646;</button><button id="play" title="play at {fps} fps (space)">&#9654; play</button><button id="next" title="next frame (→)">&#9646;&#9654;</button> <span id="frame-label">frame {f0}</span> <span id="frame-info" class="note"></span></div>
<div id="scrubber"><div id="marks"></div><input type="range" id="scrub" min="0" max="{last}" step="1" value="0"></div>
<p class="note" id="marks-legend"><span class="mark suggested">A1</span> suggested anchor frames, by rank <span class="mark worst">W</span> worst frames <span class="mark anchor">&#9670;</span> anchors in use; click one to go there.</p>"#,
        fps = s.fps,
        f0 = s.frames.first().copied().unwrap_or(0.0),
        last = s.frames.len().saturating_sub(1),
    );
}

/// The scene and the viewer's script, at the end of the page so that the
/// charts and frame links it drives are already there.
pub fn viewer_script(h: &mut String, qc: &Qc) {
    // "</" cannot appear inside a script element; JSON allows "<\/".
    let data = scene_json(qc).to_string().replace("</", "<\\/");
    let _ = write!(
        h,
        r#"<script type="application/json" id="fdls-scene">{data}</script><script>{JS}</script>"#
    );
}
