//! The contact sheet of a report: `worst_frames.png`, the first solve at its
//! worst frames, front and profile, with the captured markers and their
//! residual lines. Drawn in Rust (tiny-skia) from the same [`Scene`] as the
//! page's viewer, for farm job summaries and review tools that show pictures
//! but not HTML.

use anyhow::{Context, Result};
use tiny_skia::{
    Color, FillRule, Paint, PathBuilder, Pixmap, PixmapPaint, Rect, Stroke, Transform,
};

use super::qc::Qc;
use super::scene::Scene;
use crate::base::vec3::{cross, dot, norm, sub};

/// Worst frames on a sheet.
pub const SHEET_FRAMES: usize = 6;
/// One view's size, px.
const CELL: u32 = 300;
/// The label strip above each frame, px.
const STRIP: u32 = 20;
/// Frames per row of the sheet.
const PER_ROW: u32 = 2;

/// What the PNG's `Software` text says: `fdls report` refuses to replace a
/// sheet that lacks it.
pub const SOFTWARE: &str = "fdls report";

/// The residual colour the viewer uses too: green under 1 mm, yellow at 2, red from 4.
fn residual_colour(mm: f64) -> Color {
    let t = ((mm - 1.0) / 3.0).clamp(0.0, 1.0);
    let (r, g, b) = if t < 1.0 / 3.0 {
        let u = t * 3.0;
        (0.17 + u * 0.73, 0.63 + u * 0.15, 0.17 - u * 0.07)
    } else {
        let u = (t - 1.0 / 3.0) * 1.5;
        (0.9 - u * 0.06, 0.78 - u * 0.62, 0.1 + u * 0.06)
    };
    Color::from_rgba(r as f32, g as f32, b as f32, 1.0).unwrap_or(Color::BLACK)
}

/// A 5×7 font for the labels: digits and the few capitals they need.
fn glyph(c: char) -> [u8; 7] {
    match c {
        '0' => [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
        '1' => [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
        '2' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
        '3' => [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
        '4' => [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
        '5' => [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
        '6' => [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
        '7' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
        '9' => [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
        '.' => [0, 0, 0, 0, 0, 0x0C, 0x0C],
        '-' => [0, 0, 0, 0x1F, 0, 0, 0],
        'A' => [0x0E, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'E' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F],
        'F' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10],
        'M' => [0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11],
        'R' => [0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11],
        'S' => [0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E],
        _ => [0; 7],
    }
}

fn text(pm: &mut Pixmap, s: &str, x: f32, y: f32, scale: f32) {
    let mut paint = Paint::default();
    paint.set_color_rgba8(30, 30, 30, 255);
    paint.anti_alias = false;
    for (i, c) in s.chars().enumerate() {
        let g = glyph(c.to_ascii_uppercase());
        for (row, bits) in g.iter().enumerate() {
            for col in 0..5 {
                if bits & (0x10 >> col) != 0 {
                    if let Some(r) = Rect::from_xywh(
                        x + (i as f32 * 6.0 + col as f32) * scale,
                        y + row as f32 * scale,
                        scale,
                        scale,
                    ) {
                        pm.fill_rect(r, &paint, Transform::identity(), None);
                    }
                }
            }
        }
    }
}

/// A view's projection into its cell: screen x, y (px) and depth towards the viewer.
struct Projection {
    centre: [f64; 3],
    axes: ([f64; 3], [f64; 3], [f64; 3]),
    half: f64,
}

impl Projection {
    fn new(scene: &Scene, yaw: f64) -> Projection {
        let cam = scene.camera;
        Projection {
            centre: cam.centre,
            axes: cam.axes(yaw),
            half: cam.half_height,
        }
    }

    fn at(&self, p: [f64; 3]) -> (f64, f64, f64) {
        let q = sub(p, self.centre);
        let (r, u, d) = self.axes;
        let size = CELL as f64 / 2.0;
        (
            size + dot(q, r) / self.half * size,
            size - dot(q, u) / self.half * size,
            dot(q, d),
        )
    }
}

/// The posed mesh, Lambert-shaded, far triangles first (painter's algorithm).
fn draw_mesh(pm: &mut Pixmap, scene: &Scene, pos: &[[f64; 3]], view: &Projection) {
    let (r, u, d) = view.axes;
    let screen: Vec<(f64, f64, f64)> = pos.iter().map(|&q| view.at(q)).collect();
    let tris = &scene.mesh.triangles;
    let mut order: Vec<(f64, usize)> = tris
        .iter()
        .enumerate()
        .map(|(i, t)| (t.iter().map(|&v| screen[v as usize].2).sum::<f64>(), i))
        .collect();
    order.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut paint = Paint {
        anti_alias: false,
        ..Paint::default()
    };
    let l = [0.3, 0.5, 1.0];
    let ll = dot(l, l).sqrt();
    for (_, i) in order {
        let t = tris[i];
        let [a, b, c] = t.map(|v| pos[v as usize]);
        let n = cross(sub(b, a), sub(c, a));
        let len = dot(n, n).sqrt();
        if len <= 0.0 {
            continue;
        }
        let e = [dot(n, r) / len, dot(n, u) / len, dot(n, d) / len];
        let light = 0.25 + 0.65 * (dot(e, l) / ll).abs() + 0.1 * e[2].abs();
        let shade = |c: f64| (c * light) as u8;
        paint.set_color_rgba8(shade(219.0), shade(189.0), shade(168.0), 255);
        let mut pb = PathBuilder::new();
        let [sa, sb, sc] = t.map(|v| screen[v as usize]);
        pb.move_to(sa.0 as f32, sa.1 as f32);
        pb.line_to(sb.0 as f32, sb.1 as f32);
        pb.line_to(sc.0 as f32, sc.1 as f32);
        pb.close();
        if let Some(path) = pb.finish() {
            pm.fill_path(
                &path,
                &paint,
                FillRule::Winding,
                Transform::identity(),
                None,
            );
        }
    }
}

/// Each captured marker, its residual line to the puppet's marker and both dots.
fn draw_markers(
    pm: &mut Pixmap,
    scene: &Scene,
    captured: &[Option<[f64; 3]>],
    puppet: &[[f64; 3]],
    view: &Projection,
) {
    let mut aa = Paint::default();
    let stroke = Stroke {
        width: 1.5,
        ..Stroke::default()
    };
    for (c, g) in captured.iter().zip(puppet) {
        let Some(c) = c else { continue };
        let (cs, gs) = (view.at(*c), view.at(*g));
        // Markers on the far side of the face are hidden, as the mesh would hide them.
        if cs.2 < -0.15 * view.half {
            continue;
        }
        let colour = residual_colour(norm(sub(*c, *g)) * scene.mm_per_unit);
        aa.set_color(colour);
        let mut pb = PathBuilder::new();
        pb.move_to(cs.0 as f32, cs.1 as f32);
        pb.line_to(gs.0 as f32, gs.1 as f32);
        if let Some(path) = pb.finish() {
            pm.stroke_path(&path, &aa, &stroke, Transform::identity(), None);
        }
        // The puppet's marker a small dark dot; the captured one coloured by
        // its residual, ringed, so the error reads at a glance.
        let dark = Color::from_rgba8(25, 25, 25, 255);
        for (s, radius, colour) in [(gs, 1.6f32, dark), (cs, 3.2, dark), (cs, 2.3, colour)] {
            aa.set_color(colour);
            if let Some(path) = PathBuilder::from_circle(s.0 as f32, s.1 as f32, radius) {
                pm.fill_path(&path, &aa, FillRule::Winding, Transform::identity(), None);
            }
        }
    }
}

/// One view of frame `f` of `panel`, a cell of its own (so nothing spills
/// into its neighbours); None where the layer has no sample there.
fn view(scene: &Scene, panel: usize, f: usize, yaw: f64) -> Option<Pixmap> {
    let mut cell = Pixmap::new(CELL, CELL)?;
    let p = &scene.panels[panel];
    let projection = Projection::new(scene, yaw);
    let pos = scene.mesh.puppet.evaluate(p.weights[f].as_ref()?);
    draw_mesh(&mut cell, scene, &pos, &projection);
    draw_markers(
        &mut cell,
        scene,
        &scene.captured[f],
        p.markers[f].as_ref()?,
        &projection,
    );
    Some(cell)
}

/// The contact sheet as PNG bytes: up to [`SHEET_FRAMES`] worst frames of
/// the first solve, each labelled with its frame and marker RMSE.
pub fn contact_sheet(qc: &Qc) -> Result<Vec<u8>> {
    let scene = &qc.scene;
    let worst: Vec<(usize, f64, f64)> = qc
        .worst_frames
        .iter()
        .filter_map(|w| {
            crate::base::frames::frame_index(&scene.frames, w.frame)
                .map(|i| (i, w.frame, w.rmse_mm))
        })
        .take(SHEET_FRAMES)
        .collect();
    let cells = worst.len().max(1) as u32;
    let rows = cells.div_ceil(PER_ROW);
    let (width, height) = (PER_ROW * 2 * CELL, rows * (CELL + STRIP));
    let mut pm = Pixmap::new(width, height).context("the contact sheet's size")?;
    pm.fill(Color::from_rgba8(245, 245, 245, 255));
    for (k, &(i, frame, rmse)) in worst.iter().enumerate() {
        let (col, row) = (k as u32 % PER_ROW, k as u32 / PER_ROW);
        let (x, y) = ((col * 2 * CELL) as f32, (row * (CELL + STRIP)) as f32);
        text(
            &mut pm,
            &format!("FRAME {frame}   RMSE {rmse:.2} MM"),
            x + 6.0,
            y + 4.0,
            2.0,
        );
        for (v, yaw) in [0.0, std::f64::consts::FRAC_PI_2].into_iter().enumerate() {
            if let Some(cell) = view(scene, 0, i, yaw) {
                pm.draw_pixmap(
                    (x as u32 + v as u32 * CELL) as i32,
                    (y as u32 + STRIP) as i32,
                    cell.as_ref(),
                    &PixmapPaint::default(),
                    Transform::identity(),
                    None,
                );
            }
        }
        // A line between frames.
        let mut paint = Paint::default();
        paint.set_color_rgba8(200, 200, 200, 255);
        if let Some(r) = Rect::from_xywh(x + (2 * CELL) as f32 - 1.0, y, 1.0, (CELL + STRIP) as f32)
        {
            pm.fill_rect(r, &paint, Transform::identity(), None);
        }
    }
    encode_png(&pm)
}

/// PNG with a `Software` text chunk naming fdls.
fn encode_png(pm: &Pixmap) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, pm.width(), pm.height());
        enc.set_color(png::ColorType::Rgba);
        enc.set_depth(png::BitDepth::Eight);
        enc.add_text_chunk("Software".into(), SOFTWARE.into())?;
        let mut w = enc.write_header()?;
        // tiny-skia stores premultiplied RGBA; every pixel here is opaque.
        w.write_image_data(pm.data())?;
    }
    Ok(out)
}
