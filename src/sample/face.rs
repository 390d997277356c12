//! The sample's procedural face: a grid surface in centimetres (Y up, +Z
//! forward), its 16 channels as displacement fields (a jaw that rotates, so
//! its in-between is a true arc), one corrective, and where its markers are.

pub(super) const NU: usize = 41;
pub(super) const NV: usize = 51;

/// The face mesh: rest points, their grid coordinates, and quad faces.
pub(super) struct Face {
    pub rest: Vec<[f64; 3]>,
    pub uv: Vec<(f64, f64)>,
    pub counts: Vec<i32>,
    pub indices: Vec<i32>,
}

impl Face {
    pub fn new() -> Face {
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
        Face {
            rest,
            uv,
            counts,
            indices,
        }
    }

    /// The sparse offsets of a displacement field: only the points that move.
    pub fn sparse(&self, field: &dyn Fn(usize) -> [f64; 3]) -> (Vec<i32>, Vec<[f64; 3]>) {
        let mut ix = Vec::new();
        let mut off = Vec::new();
        for k in 0..self.rest.len() {
            let o = field(k);
            if o.iter().any(|c| c.abs() > 1e-5) {
                ix.push(k as i32);
                off.push(o);
            }
        }
        (ix, off)
    }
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

pub(super) fn smoothstep(e0: f64, e1: f64, x: f64) -> f64 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// The lower face, moved by the jaw.
fn jaw_mask(v: f64) -> f64 {
    smoothstep(-0.3, -0.5, v)
}

/// Jaw rotation about a hinge behind the cheeks: nonlinear in the angle,
/// which is what the in-between captures.
pub(super) fn jaw_rotation(p: [f64; 3], v: f64, angle: f64) -> [f64; 3] {
    let (hy, hz) = (-1.0, -4.0);
    let a = angle * jaw_mask(v);
    let (y, z) = (p[1] - hy, p[2] - hz);
    let (s, c) = a.sin_cos();
    [0.0, hy + c * y + s * z - p[1], hz - s * y + c * z - p[2]]
}

pub(super) type Field = Box<dyn Fn(f64, f64, [f64; 3]) -> [f64; 3]>;

pub(super) fn channels() -> Vec<(&'static str, Field)> {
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
pub(super) fn corrective_jaw_smile(u: f64, v: f64) -> [f64; 3] {
    let g = gauss(u, v, 0.3, -0.42, 0.15);
    [0.15 * g, 0.3 * g, -0.25 * g]
}

pub(super) const MARKERS: &[(&str, f64, f64)] = &[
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

pub(super) fn nearest_vertex(u: f64, v: f64) -> usize {
    let i = (((u + 1.0) / 2.0) * (NU - 1) as f64).round() as usize;
    let j = (((v + 1.0) / 2.0) * (NV - 1) as f64).round() as usize;
    j * NU + i
}
