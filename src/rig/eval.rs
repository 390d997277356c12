//! Evaluating g(w): blend shapes as UsdSkel applies them, plus correctives.
//!
//! A target's response to its weight is piecewise linear through the knots
//! (0, rest), its in-betweens (weight_i, offsets_i) and (1, primary); outside
//! the knots the end segments extrapolate. UsdSkel does not clamp weights, and
//! neither does this evaluator: bounds belong to the solvers.
//!
//! A corrective is driven by the product of its drivers' weights and then
//! responds like any other target.

use nalgebra::DMatrix;

use super::{Puppet, Shape};

/// Knot `k` of a shape: `None` is the rest (zero offsets).
fn knot(shape: &Shape, k: usize) -> (f64, Option<&[[f64; 3]]>) {
    // Knots in weight order: in-betweens below 0, rest at 0, in-betweens in
    // (0, 1) and above, with the primary inserted at 1.
    let below = shape
        .inbetweens
        .iter()
        .take_while(|ib| ib.weight < 0.0)
        .count();
    let ibs = &shape.inbetweens;
    if k < below {
        return (ibs[k].weight, Some(&ibs[k].offsets));
    }
    if k == below {
        return (0.0, None);
    }
    let j = k - below - 1; // index among knots above 0
    let mid = ibs[below..].iter().take_while(|ib| ib.weight < 1.0).count();
    if j < mid {
        let ib = &ibs[below + j];
        (ib.weight, Some(&ib.offsets))
    } else if j == mid {
        (1.0, Some(&shape.offsets))
    } else {
        let ib = &ibs[below + j - 1];
        (ib.weight, Some(&ib.offsets))
    }
}

/// Coefficients on (lower knot, upper knot) for weight `w`, plus the segment's
/// `1/(w_hi - w_lo)` for derivatives.
fn segment(shape: &Shape, w: f64) -> (usize, f64, f64) {
    let n = shape.inbetweens.len() + 2;
    // Find the segment containing w; clamp to the end segments to extrapolate.
    let mut lo = 0;
    while lo + 2 < n && knot(shape, lo + 1).0 <= w {
        lo += 1;
    }
    let (w0, _) = knot(shape, lo);
    let (w1, _) = knot(shape, lo + 1);
    let inv = 1.0 / (w1 - w0);
    (lo, (w - w0) * inv, inv)
}

/// Adds `scale * (value of the shape at weight w)` into `out`.
fn add_shape(shape: &Shape, w: f64, scale: f64, out: &mut [[f64; 3]]) {
    if w == 0.0 && shape.inbetweens.iter().all(|ib| ib.weight > 0.0) {
        return;
    }
    if shape.inbetweens.is_empty() {
        add_offsets(shape, &shape.offsets, w * scale, out);
        return;
    }
    let (lo, t, _) = segment(shape, w);
    if let Some(o) = knot(shape, lo).1 {
        add_offsets(shape, o, (1.0 - t) * scale, out);
    }
    if let Some(o) = knot(shape, lo + 1).1 {
        add_offsets(shape, o, t * scale, out);
    }
}

/// Adds `scale * d(shape)/dw at w` into `out`.
fn add_shape_slope(shape: &Shape, w: f64, scale: f64, out: &mut [[f64; 3]]) {
    if shape.inbetweens.is_empty() {
        add_offsets(shape, &shape.offsets, scale, out);
        return;
    }
    let (lo, _, inv) = segment(shape, w);
    if let Some(o) = knot(shape, lo).1 {
        add_offsets(shape, o, -inv * scale, out);
    }
    if let Some(o) = knot(shape, lo + 1).1 {
        add_offsets(shape, o, inv * scale, out);
    }
}

fn add_offsets(shape: &Shape, offsets: &[[f64; 3]], s: f64, out: &mut [[f64; 3]]) {
    if s == 0.0 {
        return;
    }
    match &shape.point_indices {
        Some(ix) => {
            for (&i, o) in ix.iter().zip(offsets) {
                let p = &mut out[i as usize];
                p[0] += s * o[0];
                p[1] += s * o[1];
                p[2] += s * o[2];
            }
        }
        None => {
            for (p, o) in out.iter_mut().zip(offsets) {
                p[0] += s * o[0];
                p[1] += s * o[1];
                p[2] += s * o[2];
            }
        }
    }
}

impl Puppet {
    /// g(w): the deformed points for channel weights `w` (one per channel).
    pub fn evaluate(&self, w: &[f64]) -> Vec<[f64; 3]> {
        let mut out = self.rest.clone();
        self.add_deformation(w, &mut out);
        out
    }

    /// Adds g(w) - rest into `out`.
    pub fn add_deformation(&self, w: &[f64], out: &mut [[f64; 3]]) {
        assert_eq!(w.len(), self.channels.len(), "one weight per channel");
        for (c, &wc) in self.channels.iter().zip(w) {
            for part in &c.parts {
                add_shape(part, wc, 1.0, out);
            }
        }
        for c in &self.correctives {
            let a: f64 = c.drivers.iter().map(|&d| w[d]).product();
            for part in &c.parts {
                add_shape(part, a, 1.0, out);
            }
        }
    }

    /// The Jacobian dg/dw at `w`, as a (3·points) × channels matrix, rows
    /// ordered x0 y0 z0 x1 ... Meant for marker-sized puppets.
    pub fn jacobian(&self, w: &[f64]) -> DMatrix<f64> {
        let n = self.rest.len();
        let mut jac = DMatrix::zeros(3 * n, self.channels.len());
        let mut col = vec![[0.0; 3]; n];
        for (ci, (c, &wc)) in self.channels.iter().zip(w).enumerate() {
            col.iter_mut().for_each(|p| *p = [0.0; 3]);
            for part in &c.parts {
                add_shape_slope(part, wc, 1.0, &mut col);
            }
            for corr in self.correctives.iter().filter(|k| k.drivers.contains(&ci)) {
                let a: f64 = corr.drivers.iter().map(|&d| w[d]).product();
                // d(prod)/dw_ci, counting repeated drivers correctly.
                let mut da = 0.0;
                for (k, &d) in corr.drivers.iter().enumerate() {
                    if d == ci {
                        da += corr
                            .drivers
                            .iter()
                            .enumerate()
                            .filter(|&(j, _)| j != k)
                            .map(|(_, &o)| w[o])
                            .product::<f64>();
                    }
                }
                for part in &corr.parts {
                    add_shape_slope(part, a, da, &mut col);
                }
            }
            for (i, p) in col.iter().enumerate() {
                jac[(3 * i, ci)] = p[0];
                jac[(3 * i + 1, ci)] = p[1];
                jac[(3 * i + 2, ci)] = p[2];
            }
        }
        jac
    }

    /// The linear model g(w) ≈ rest + B w used by the matching QP (Eq. 2):
    /// column k of B is channel k's primary target (the chord from 0 to 1).
    pub fn linear_basis(&self) -> DMatrix<f64> {
        let n = self.rest.len();
        let mut b = DMatrix::zeros(3 * n, self.channels.len());
        let mut col = vec![[0.0; 3]; n];
        for (ci, c) in self.channels.iter().enumerate() {
            col.iter_mut().for_each(|p| *p = [0.0; 3]);
            for part in &c.parts {
                add_offsets(part, &part.offsets, 1.0, &mut col);
            }
            for (i, p) in col.iter().enumerate() {
                b[(3 * i, ci)] = p[0];
                b[(3 * i + 1, ci)] = p[1];
                b[(3 * i + 2, ci)] = p[2];
            }
        }
        b
    }
}

#[cfg(test)]
mod tests {
    use super::super::Inbetween;
    use super::*;

    fn shape_with(ibs: &[(f64, f64)]) -> Shape {
        Shape {
            point_indices: None,
            offsets: vec![[1.0, 0.0, 0.0]],
            inbetweens: ibs
                .iter()
                .map(|&(w, x)| Inbetween {
                    name: format!("ib{w}"),
                    weight: w,
                    offsets: vec![[x, 0.0, 0.0]],
                })
                .collect(),
        }
    }

    fn value(s: &Shape, w: f64) -> f64 {
        let mut out = vec![[0.0; 3]];
        add_shape(s, w, 1.0, &mut out);
        out[0][0]
    }

    #[test]
    fn inbetween_is_piecewise_linear_and_extrapolates() {
        let s = shape_with(&[(0.5, 0.8)]);
        assert!((value(&s, 0.25) - 0.4).abs() < 1e-12);
        assert!((value(&s, 0.5) - 0.8).abs() < 1e-12);
        assert!((value(&s, 0.75) - 0.9).abs() < 1e-12);
        assert!((value(&s, 1.0) - 1.0).abs() < 1e-12);
        // Outside [0,1] the end segments extrapolate, they do not clamp.
        assert!((value(&s, 1.5) - 1.2).abs() < 1e-12);
        assert!((value(&s, -0.5) + 0.8).abs() < 1e-12);
    }

    #[test]
    fn negative_inbetween_is_its_own_knot() {
        let s = shape_with(&[(-1.0, 0.3)]);
        assert!((value(&s, -1.0) - 0.3).abs() < 1e-12);
        assert!((value(&s, -0.5) - 0.15).abs() < 1e-12);
        assert!((value(&s, 0.5) - 0.5).abs() < 1e-12);
    }
}
