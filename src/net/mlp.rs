//! A region network (paper Fig. 4): a residual MLP over a region's graph
//! features, optionally with the jaw weights as extra nodes in the hidden
//! layer after the residual blocks.
//!
//!   h0 = relu(x W_in + b_in)
//!   h_{k+1} = h_k + relu(h_k W1_k + b1_k) W2_k + b2_k        (K blocks)
//!   c = [h_K, z_jaw]                                          (jaw-conditioned only)
//!   y = relu(c W_head + b_head) W_out + b_out
//!
//! Weights are stored (in × out) so the forward products need no transpose.
//! The backward pass is written out by hand rather than taped: every product
//! then has contiguous operands (candle's CPU matmul is several times slower
//! with a transposed left operand), and there is no graph bookkeeping per
//! step. `tests` check it against finite differences.

use candle_core::{DType, Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Candle's result type.
pub type Result<T> = candle_core::Result<T>;

/// One named parameter.
pub struct Param {
    /// Its name, e.g. `block0.fc1.weight`.
    pub name: String,
    /// Its value.
    pub value: Tensor,
}

/// A fully connected layer, weights stored (in × out).
pub struct Linear {
    /// Weights (in × out).
    pub w: Tensor,
    /// Bias (1 × out).
    pub b: Tensor,
}

impl Linear {
    fn new(rng: &mut ChaCha8Rng, fan_in: usize, fan_out: usize, gain: f32) -> Result<Linear> {
        // He-uniform: keeps activations' scale through ReLU layers.
        let bound = gain * (6.0 / fan_in as f32).sqrt();
        let w: Vec<f32> = (0..fan_in * fan_out)
            .map(|_| rng.random_range(-bound..bound))
            .collect();
        Ok(Linear {
            w: Tensor::from_vec(w, (fan_in, fan_out), &Device::Cpu)?,
            b: Tensor::zeros((1, fan_out), DType::F32, &Device::Cpu)?,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = x.matmul(&self.w)?;
        if y.device().is_cpu() && y.dtype() == DType::F32 && self.b.is_contiguous() {
            // The product is a fresh contiguous tensor: its bias added in
            // place (the same sums as broadcast_add's, without its copy).
            y.inplace_op2(&self.b, &AddBias)?;
            return Ok(y);
        }
        y.broadcast_add(&self.b)
    }

    fn to_device(&self, dev: &Device) -> Result<Linear> {
        Ok(Linear {
            w: self.w.to_device(dev)?,
            b: self.b.to_device(dev)?,
        })
    }
}

#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize, PartialEq)]
/// A region network's sizes.
pub struct MlpShape {
    /// Feature inputs.
    pub inputs: usize,
    /// Hidden width.
    pub hidden: usize,
    /// Residual blocks.
    pub blocks: usize,
    /// Jaw weights entering after the blocks (0: not jaw-conditioned).
    pub jaw_inputs: usize,
    /// Output channels.
    pub outputs: usize,
}

/// A residual MLP (paper Fig. 4).
pub struct ResidualMlp {
    /// Its sizes.
    pub shape: MlpShape,
    /// Features to hidden.
    pub input: Linear,
    /// The residual blocks.
    pub blocks: Vec<(Linear, Linear)>,
    /// The head (after the jaw nodes join).
    pub head: Linear,
    /// Head to outputs.
    pub out: Linear,
}

/// What the backward pass needs from the forward pass.
pub struct Cache {
    x: Tensor,
    a0: Tensor,
    h: Vec<Tensor>,
    u: Vec<Tensor>,
    r: Vec<Tensor>,
    c: Tensor,
    ah: Tensor,
    q: Tensor,
}

fn relu_grad(d: &Tensor, pre: &Tensor) -> Result<Tensor> {
    let fused = [d, pre]
        .iter()
        .all(|t| t.device().is_cpu() && t.dtype() == DType::F32 && t.is_contiguous());
    if fused {
        return d.apply_op2_no_bwd(pre, &ReluGrad);
    }
    d.mul(&pre.gt(0f32)?.to_dtype(DType::F32)?)
}

/// Adds a (1 × n) bias to every row of a contiguous (rows × n) f32 tensor, in place.
struct AddBias;

impl candle_core::InplaceOp2 for AddBias {
    fn name(&self) -> &'static str {
        "fdls-add-bias"
    }

    fn cpu_fwd(
        &self,
        y: &mut candle_core::CpuStorage,
        yl: &candle_core::Layout,
        b: &candle_core::CpuStorage,
        bl: &candle_core::Layout,
    ) -> Result<()> {
        use candle_core::CpuStorage;
        let (CpuStorage::F32(y), CpuStorage::F32(b)) = (y, b) else {
            candle_core::bail!("add_bias: f32 tensors only")
        };
        let n = bl.shape().elem_count();
        let (Some((y0, y1)), Some((b0, b1))) = (yl.contiguous_offsets(), bl.contiguous_offsets())
        else {
            candle_core::bail!("add_bias: contiguous tensors only")
        };
        if yl.dims().last() != Some(&n) {
            candle_core::bail!("add_bias: rows of {:?}, bias of {n}", yl.dims());
        }
        let b = &b[b0..b1];
        for row in y[y0..y1].chunks_exact_mut(n) {
            for (v, &bias) in row.iter_mut().zip(b) {
                *v += bias;
            }
        }
        Ok(())
    }
}

/// [`relu_grad`] on the CPU in one pass: d·[pre > 0], the same product as
/// the tensor ops' (so the same bits, −0 and NaN included), without their
/// mask tensor, its conversion and a third pass (three of a training step's
/// elementwise passes, four times a step).
struct ReluGrad;

impl candle_core::CustomOp2 for ReluGrad {
    fn name(&self) -> &'static str {
        "fdls-relu-grad"
    }

    fn cpu_fwd(
        &self,
        d: &candle_core::CpuStorage,
        dl: &candle_core::Layout,
        pre: &candle_core::CpuStorage,
        pl: &candle_core::Layout,
    ) -> Result<(candle_core::CpuStorage, candle_core::Shape)> {
        use candle_core::CpuStorage;
        let (CpuStorage::F32(d), CpuStorage::F32(pre)) = (d, pre) else {
            candle_core::bail!("relu_grad: f32 tensors only")
        };
        if dl.shape() != pl.shape() {
            candle_core::bail!("relu_grad: shapes {:?} and {:?}", dl.shape(), pl.shape());
        }
        let (Some((d0, d1)), Some((p0, p1))) = (dl.contiguous_offsets(), pl.contiguous_offsets())
        else {
            candle_core::bail!("relu_grad: contiguous tensors only")
        };
        let out: Vec<f32> = d[d0..d1]
            .iter()
            .zip(&pre[p0..p1])
            .map(|(&g, &p)| g * if p > 0.0 { 1.0 } else { 0.0 })
            .collect();
        Ok((CpuStorage::F32(out), dl.shape().clone()))
    }
}

/// `aᵀ b`. Measured on candle 0.11's CPU gemm, the strided transpose is
/// faster than copying `aᵀ` contiguous first (the copy alone costs half the
/// product); see `examples/matmul_layouts.rs`.
fn tmatmul(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    a.t()?.matmul(b)
}

/// Column sums of `d` (a bias gradient) as a (1 × B)·(B × n) product:
/// candle's `sum_keepdim(0)` walks the batch with a stride and is ~20× slower.
fn col_sum(d: &Tensor) -> Result<Tensor> {
    let ones = Tensor::ones((1, d.dim(0)?), d.dtype(), d.device())?;
    ones.matmul(d)
}

impl ResidualMlp {
    /// A freshly initialised network (He-uniform, seeded).
    pub fn new(shape: MlpShape, seed: u64) -> Result<ResidualMlp> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let h = shape.hidden;
        let input = Linear::new(&mut rng, shape.inputs, h, 1.0)?;
        // Residual branches start small so the stack starts near identity.
        let blocks = (0..shape.blocks)
            .map(|_| {
                Ok((
                    Linear::new(&mut rng, h, h, 1.0)?,
                    Linear::new(&mut rng, h, h, 0.1)?,
                ))
            })
            .collect::<Result<Vec<_>>>()?;
        let head = Linear::new(&mut rng, h + shape.jaw_inputs, h, 1.0)?;
        let out = Linear::new(&mut rng, h, shape.outputs, 0.5)?;
        Ok(ResidualMlp {
            shape,
            input,
            blocks,
            head,
            out,
        })
    }

    /// The same network with its parameters on `dev` (a copy).
    pub fn to_device(&self, dev: &Device) -> Result<ResidualMlp> {
        Ok(ResidualMlp {
            shape: self.shape,
            input: self.input.to_device(dev)?,
            blocks: self
                .blocks
                .iter()
                .map(|(a, b)| Ok((a.to_device(dev)?, b.to_device(dev)?)))
                .collect::<Result<Vec<_>>>()?,
            head: self.head.to_device(dev)?,
            out: self.out.to_device(dev)?,
        })
    }

    /// Parameters in a fixed order, with their names (safetensors keys).
    pub fn params(&self) -> Vec<(String, &Tensor)> {
        let mut v: Vec<(String, &Tensor)> = vec![
            ("input.weight".into(), &self.input.w),
            ("input.bias".into(), &self.input.b),
        ];
        for (k, (a, b)) in self.blocks.iter().enumerate() {
            v.push((format!("block{k}.fc1.weight"), &a.w));
            v.push((format!("block{k}.fc1.bias"), &a.b));
            v.push((format!("block{k}.fc2.weight"), &b.w));
            v.push((format!("block{k}.fc2.bias"), &b.b));
        }
        v.push(("head.weight".into(), &self.head.w));
        v.push(("head.bias".into(), &self.head.b));
        v.push(("out.weight".into(), &self.out.w));
        v.push(("out.bias".into(), &self.out.b));
        v
    }

    /// Every parameter, mutable, in `params` order.
    pub fn params_mut(&mut self) -> Vec<&mut Tensor> {
        let mut v: Vec<&mut Tensor> = vec![&mut self.input.w, &mut self.input.b];
        for (a, b) in self.blocks.iter_mut() {
            v.extend([&mut a.w, &mut a.b, &mut b.w, &mut b.b]);
        }
        v.extend([
            &mut self.head.w,
            &mut self.head.b,
            &mut self.out.w,
            &mut self.out.b,
        ]);
        v
    }

    /// Rebuilds a network from named tensors (a loaded model).
    pub fn from_params(
        shape: MlpShape,
        get: &mut dyn FnMut(&str) -> Result<Tensor>,
    ) -> Result<ResidualMlp> {
        let lin = |g: &mut dyn FnMut(&str) -> Result<Tensor>, n: &str| -> Result<Linear> {
            Ok(Linear {
                w: g(&format!("{n}.weight"))?,
                b: g(&format!("{n}.bias"))?,
            })
        };
        let input = lin(get, "input")?;
        let blocks = (0..shape.blocks)
            .map(|k| {
                Ok((
                    lin(get, &format!("block{k}.fc1"))?,
                    lin(get, &format!("block{k}.fc2"))?,
                ))
            })
            .collect::<Result<Vec<_>>>()?;
        let head = lin(get, "head")?;
        let out = lin(get, "out")?;
        let net = ResidualMlp {
            shape,
            input,
            blocks,
            head,
            out,
        };
        if net.input.w.dims() != [shape.inputs, shape.hidden]
            || net.out.w.dims() != [shape.hidden, shape.outputs]
        {
            candle_core::bail!("network tensors do not match the manifest's shape");
        }
        Ok(net)
    }

    /// The clamped outputs (rows × outputs, row-major) for `rows` frames of
    /// features `x` (rows × inputs) and jaw weights `jaw` (rows × jaw inputs),
    /// on the device of the weights: what a solve runs.
    /// `x` is taken, not copied: 20,000 frames of features are 100+ MB.
    pub fn infer(&self, x: Vec<f32>, jaw: Option<&[f32]>, rows: usize) -> Result<Vec<f32>> {
        let dev = self.input.w.device().clone();
        let (f, j) = (self.shape.inputs, self.shape.jaw_inputs);
        if dev.is_cpu() && super::kernel::available() {
            if x.len() != rows * f
                || jaw.is_some_and(|z| z.len() < rows * j)
                || (j > 0 && jaw.is_none())
            {
                candle_core::bail!(
                    "infer: {rows} rows of {f} features and {j} jaw weights expected"
                );
            }
            let packed = super::kernel::PackedMlp::new(self)?;
            return packed.infer(&x, jaw.map(|z| &z[..rows * j]));
        }
        let xt = Tensor::from_vec(x, (rows, f), &dev)?;
        let zt = match jaw {
            Some(z) if j > 0 => Some(Tensor::from_slice(&z[..rows * j], (rows, j), &dev)?),
            _ => None,
        };
        let y = self.forward(&xt, zt.as_ref())?.clamp(0f32, 1f32)?;
        y.flatten_all()?.to_vec1::<f32>()
    }

    /// The forward pass (`jaw`: the jaw weights, for jaw-conditioned networks).
    pub fn forward(&self, x: &Tensor, jaw: Option<&Tensor>) -> Result<Tensor> {
        Ok(self.forward_cached(x, jaw)?.0)
    }

    /// The forward pass keeping what the backward pass needs.
    pub fn forward_cached(&self, x: &Tensor, jaw: Option<&Tensor>) -> Result<(Tensor, Cache)> {
        let a0 = self.input.forward(x)?;
        let mut h = a0.relu()?;
        let (mut hs, mut us, mut rs) = (Vec::new(), Vec::new(), Vec::new());
        for (fc1, fc2) in &self.blocks {
            let u = fc1.forward(&h)?;
            let r = u.relu()?;
            let v = fc2.forward(&r)?;
            hs.push(h.clone());
            h = (&h + &v)?;
            us.push(u);
            rs.push(r);
        }
        let c = match (self.shape.jaw_inputs, jaw) {
            (0, _) => h,
            (_, Some(z)) => Tensor::cat(&[&h, z], 1)?,
            (_, None) => candle_core::bail!("a jaw-conditioned network needs the jaw weights"),
        };
        let ah = self.head.forward(&c)?;
        let q = ah.relu()?;
        let y = self.out.forward(&q)?;
        Ok((
            y,
            Cache {
                x: x.clone(),
                a0,
                h: hs,
                u: us,
                r: rs,
                c,
                ah,
                q,
            },
        ))
    }

    /// Gradients of a loss with dL/dy = `dy`, in `params()` order.
    pub fn backward(&self, cache: &Cache, dy: &Tensor) -> Result<Vec<Tensor>> {
        let mut g_blocks = Vec::with_capacity(self.blocks.len());
        let d_out_w = tmatmul(&cache.q, dy)?;
        let d_out_b = col_sum(dy)?;
        let dq = dy.matmul(&self.out.w.t()?)?;
        let dah = relu_grad(&dq, &cache.ah)?;
        let d_head_w = tmatmul(&cache.c, &dah)?;
        let d_head_b = col_sum(&dah)?;
        let dc = dah.matmul(&self.head.w.t()?)?;
        let mut dh = if self.shape.jaw_inputs > 0 {
            dc.narrow(1, 0, self.shape.hidden)?
        } else {
            dc
        };
        for k in (0..self.blocks.len()).rev() {
            let (fc1, fc2) = &self.blocks[k];
            // h_{k+1} = h_k + r W2 + b2, r = relu(u), u = h_k W1 + b1.
            let d2w = tmatmul(&cache.r[k], &dh)?;
            let d2b = col_sum(&dh)?;
            let dr = dh.matmul(&fc2.w.t()?)?;
            let du = relu_grad(&dr, &cache.u[k])?;
            let d1w = tmatmul(&cache.h[k], &du)?;
            let d1b = col_sum(&du)?;
            dh = (&dh + du.matmul(&fc1.w.t()?)?)?;
            g_blocks.push([d1w, d1b, d2w, d2b]);
        }
        g_blocks.reverse();
        let da0 = relu_grad(&dh, &cache.a0)?;
        let d_in_w = tmatmul(&cache.x, &da0)?;
        let d_in_b = col_sum(&da0)?;
        let mut out = vec![d_in_w, d_in_b];
        for g in g_blocks {
            out.extend(g);
        }
        out.extend([d_head_w, d_head_b, d_out_w, d_out_b]);
        Ok(out)
    }
}

/// Deterministic features in [−2, 2) and jaw weights in [0, 1] for `rows`
/// frames of a network of `shape` (the inference tests' inputs).
#[cfg(test)]
pub(crate) fn sample_inputs(rows: usize, shape: &MlpShape) -> (Vec<f32>, Vec<f32>) {
    let x = (0..rows * shape.inputs)
        .map(|i| ((i * 37 % 101) as f32 / 25.0) - 2.0)
        .collect();
    let z = (0..rows * shape.jaw_inputs)
        .map(|i| (i * 13 % 17) as f32 / 16.0)
        .collect();
    (x, z)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn loss(net: &ResidualMlp, x: &Tensor, z: &Tensor, t: &Tensor) -> f64 {
        let y = net.forward(x, Some(z)).unwrap();
        (y - t)
            .unwrap()
            .sqr()
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap() as f64
    }

    #[test]
    fn the_fused_relu_gradient_is_the_tensor_ops_bit_for_bit() {
        let dev = Device::Cpu;
        let d: Vec<f32> = vec![1.5, -2.0, 0.0, -0.0, f32::NAN, 3.0, -1.0, 7.0];
        let pre: Vec<f32> = vec![0.5, 1.0, -1.0, 2.0, 1.0, 0.0, -0.0, f32::NAN];
        let (d, pre) = (
            Tensor::from_vec(d, (2, 4), &dev).unwrap(),
            Tensor::from_vec(pre, (2, 4), &dev).unwrap(),
        );
        let bits = |t: Tensor| -> Vec<u32> {
            t.flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap()
                .iter()
                .map(|v| v.to_bits())
                .collect()
        };
        let fused = bits(relu_grad(&d, &pre).unwrap());
        let ops = bits(
            d.mul(&pre.gt(0f32).unwrap().to_dtype(DType::F32).unwrap())
                .unwrap(),
        );
        assert_eq!(fused, ops);
        // −2·1 kept, −1·0 = −0 (as the product gives it), NaN·1 = NaN.
        assert_eq!(fused[1], (-2.0f32).to_bits());
        assert_eq!(fused[6], (-0.0f32).to_bits());
        assert!(f32::from_bits(fused[4]).is_nan());
        // A strided view takes the tensor ops' path and agrees.
        let strided = relu_grad(&d.t().unwrap(), &pre.t().unwrap()).unwrap();
        assert_eq!(bits(strided.t().unwrap()), ops);
    }

    #[test]
    fn inference_is_the_forward_pass_clamped() {
        let shape = MlpShape {
            inputs: 7,
            hidden: 9,
            blocks: 2,
            jaw_inputs: 3,
            outputs: 4,
        };
        let net = ResidualMlp::new(shape, 5).unwrap();
        let rows = 300;
        let (x, z) = sample_inputs(rows, &shape);
        let got = net.infer(x.clone(), Some(&z), rows).unwrap();
        let xt = Tensor::from_slice(&x, (rows, 7), &Device::Cpu).unwrap();
        let zt = Tensor::from_slice(&z, (rows, 3), &Device::Cpu).unwrap();
        let want = net.forward(&xt, Some(&zt)).unwrap();
        let want = want
            .clamp(0f32, 1f32)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        assert_eq!(got.len(), want.len());
        assert!(
            want.iter().any(|&v| v > 0.0 && v < 1.0),
            "a trivial test: every output clamped"
        );
        for (a, b) in got.iter().zip(&want) {
            assert!((a - b).abs() < 1e-6, "infer {a} vs forward {b}");
        }
    }

    #[test]
    fn backward_matches_finite_differences() {
        let shape = MlpShape {
            inputs: 5,
            hidden: 6,
            blocks: 2,
            jaw_inputs: 2,
            outputs: 3,
        };
        let mut net = ResidualMlp::new(shape, 3).unwrap();
        let dev = Device::Cpu;
        let x = Tensor::from_vec(
            (0..20).map(|i| (i as f32 * 0.37).sin()).collect::<Vec<_>>(),
            (4, 5),
            &dev,
        )
        .unwrap();
        let z = Tensor::from_vec(
            vec![0.1f32, 0.5, 0.9, 0.2, 0.0, 1.0, 0.3, 0.3],
            (4, 2),
            &dev,
        )
        .unwrap();
        let t = Tensor::from_vec(
            (0..12).map(|i| (i as f32 * 0.11).cos()).collect::<Vec<_>>(),
            (4, 3),
            &dev,
        )
        .unwrap();
        let (y, cache) = net.forward_cached(&x, Some(&z)).unwrap();
        let dy = ((&y - &t).unwrap() * 2.0).unwrap();
        let grads = net.backward(&cache, &dy).unwrap();
        let n_params = net.params().len();
        for (p, grad) in grads.iter().enumerate().take(n_params) {
            let g = grad.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let orig = net.params()[p].1.clone();
            let vals = orig.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            for i in [0, vals.len() / 2, vals.len() - 1] {
                // Central differences; small enough to stay clear of ReLU kinks.
                let eps = 2e-3f32;
                let mut eval = |delta: f32| {
                    let mut v = vals.clone();
                    v[i] += delta;
                    *net.params_mut()[p] = Tensor::from_vec(v, orig.dims(), &dev).unwrap();
                    let l = loss(&net, &x, &z, &t);
                    *net.params_mut()[p] = orig.clone();
                    l
                };
                let fd = (eval(eps) - eval(-eps)) / (2.0 * eps as f64);
                assert!(
                    (fd - g[i] as f64).abs() < 2e-2 * (1.0 + fd.abs()),
                    "param {} [{i}]: fd {fd} vs {}",
                    net.params()[p].0,
                    g[i]
                );
            }
        }
    }
}
