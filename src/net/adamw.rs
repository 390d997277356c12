//! AdamW (decoupled weight decay) as one fused in-place update per tensor.
//!
//! candle-nn's AdamW issues a dozen tensor ops per parameter per step, each
//! allocating; here one pass over the parameter, its gradient and the two
//! moment buffers does the whole update (a candle in-place custom op). On a
//! GPU (`--device cuda`) the same update runs as a few tensor ops written
//! back in place, with the moments kept on the device.

use std::sync::Mutex;

use candle_core::{CpuStorage, InplaceOp2, Layout, Tensor};

#[derive(Debug, Clone, Copy)]
/// AdamW's hyper-parameters.
pub struct AdamWConfig {
    /// Learning rate.
    pub lr: f64,
    /// First-moment decay.
    pub beta1: f64,
    /// Second-moment decay.
    pub beta2: f64,
    /// Denominator guard.
    pub eps: f64,
    /// Decoupled weight decay.
    pub weight_decay: f64,
}

impl Default for AdamWConfig {
    fn default() -> Self {
        AdamWConfig {
            lr: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 1e-4,
        }
    }
}

/// The optimiser: its settings and per-parameter moments.
pub struct AdamW {
    /// Its settings.
    pub cfg: AdamWConfig,
    step: u64,
    moments: Vec<Mutex<(Vec<f32>, Vec<f32>)>>,
    /// The moments of parameters that live off the CPU, made at their first step.
    device_moments: Vec<Option<(Tensor, Tensor)>>,
}

struct Update<'a> {
    moments: &'a Mutex<(Vec<f32>, Vec<f32>)>,
    lr: f32,
    b1: f32,
    b2: f32,
    eps: f32,
    decay: f32,
    c1: f32,
    c2: f32,
}

impl InplaceOp2 for Update<'_> {
    fn name(&self) -> &'static str {
        "fdls-adamw"
    }

    fn cpu_fwd(
        &self,
        dst: &mut CpuStorage,
        dst_l: &Layout,
        src: &CpuStorage,
        src_l: &Layout,
    ) -> candle_core::Result<()> {
        let (CpuStorage::F32(p), CpuStorage::F32(g)) = (dst, src) else {
            candle_core::bail!("adamw: f32 tensors only")
        };
        if !dst_l.is_contiguous() || !src_l.is_contiguous() {
            candle_core::bail!("adamw: contiguous tensors only");
        }
        let n = dst_l.shape().elem_count();
        let p = &mut p[dst_l.start_offset()..dst_l.start_offset() + n];
        let g = &g[src_l.start_offset()..src_l.start_offset() + n];
        let mut guard = self.moments.lock().unwrap();
        let (m, v) = &mut *guard;
        let (b1, b2, eps) = (self.b1, self.b2, self.eps);
        // Bias corrections folded into two constants; zipped slices so the
        // loop has no bounds checks and vectorises.
        let c = Constants {
            b1,
            b2,
            eps,
            step: self.lr / self.c1,
            inv_sqrt_c2: 1.0 / self.c2.sqrt(),
            shrink: 1.0 - self.lr * self.decay,
        };
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU has AVX-512F.
                unsafe { update_avx512(&c, p, g, m, v) };
                return Ok(());
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU has AVX2.
                unsafe { update_avx2(&c, p, g, m, v) };
                return Ok(());
            }
        }
        update(&c, p, g, m, v);
        Ok(())
    }
}

/// One step's constants, the bias corrections folded in.
struct Constants {
    b1: f32,
    b2: f32,
    eps: f32,
    step: f32,
    inv_sqrt_c2: f32,
    shrink: f32,
}

/// The update over one tensor: zipped slices, so the loop has no bounds
/// checks and vectorises.
#[inline(always)]
fn update(c: &Constants, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
    for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m).zip(v) {
        *m = c.b1 * *m + (1.0 - c.b1) * g;
        *v = c.b2 * *v + (1.0 - c.b2) * g * g;
        *p = c.shrink * *p - c.step * *m / (v.sqrt() * c.inv_sqrt_c2 + c.eps);
    }
}

/// [`update`] compiled for AVX-512: 16 lanes where the baseline build has 4,
/// the same IEEE operations in the same order (same bits). The square root
/// and the division bound the loop (8 % of a training before).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn update_avx512(c: &Constants, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
    update(c, p, g, m, v)
}

/// [`update`] compiled for AVX2: 8 lanes, the same operations (same bits).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn update_avx2(c: &Constants, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
    update(c, p, g, m, v)
}

impl AdamW {
    /// An optimiser for parameters of the given element counts.
    pub fn new(cfg: AdamWConfig, sizes: &[usize]) -> AdamW {
        AdamW {
            cfg,
            step: 0,
            moments: sizes
                .iter()
                .map(|&n| Mutex::new((vec![0.0; n], vec![0.0; n])))
                .collect(),
            device_moments: vec![None; sizes.len()],
        }
    }

    /// The update as tensor ops, for parameters on any device (a GPU).
    fn step_tensor_ops(
        &mut self,
        params: &[&Tensor],
        grads: &[Tensor],
        lr: f64,
    ) -> candle_core::Result<()> {
        let t = self.step as i32;
        let c = self.cfg;
        let (c1, c2) = (1.0 - c.beta1.powi(t), 1.0 - c.beta2.powi(t));
        for ((p, g), mo) in params.iter().zip(grads).zip(&mut self.device_moments) {
            let (m, v) = match mo {
                Some(mv) => mv,
                None => mo.insert((p.zeros_like()?, p.zeros_like()?)),
            };
            let m_new = (m.affine(c.beta1, 0.0)? + g.affine(1.0 - c.beta1, 0.0)?)?;
            let v_new = (v.affine(c.beta2, 0.0)? + g.sqr()?.affine(1.0 - c.beta2, 0.0)?)?;
            let denom = v_new.affine(1.0 / c2, 0.0)?.sqrt()?.affine(1.0, c.eps)?;
            let p_new = (p.affine(1.0 - lr * c.weight_decay, 0.0)?
                - m_new.div(&denom)?.affine(lr / c1, 0.0)?)?;
            // Written back into the same storage: the network holds these tensors.
            p.slice_set(&p_new, 0, 0)?;
            m.slice_set(&m_new, 0, 0)?;
            v.slice_set(&v_new, 0, 0)?;
        }
        Ok(())
    }

    /// One step with learning rate `lr` over parameters and their gradients.
    pub fn step(
        &mut self,
        params: &[&Tensor],
        grads: &[Tensor],
        lr: f64,
    ) -> candle_core::Result<()> {
        self.step += 1;
        if params.first().is_some_and(|p| !p.device().is_cpu()) {
            return self.step_tensor_ops(params, grads, lr);
        }
        let t = self.step as i32;
        let c = &self.cfg;
        use rayon::prelude::*;
        let jobs: Vec<_> = params.iter().zip(grads).zip(&self.moments).collect();
        jobs.into_par_iter()
            .try_for_each(|((p, g), mo)| -> candle_core::Result<()> {
                let g = g.contiguous()?;
                let op = Update {
                    moments: mo,
                    lr: lr as f32,
                    b1: c.beta1 as f32,
                    b2: c.beta2 as f32,
                    eps: c.eps as f32,
                    decay: c.weight_decay as f32,
                    c1: 1.0 - (c.beta1 as f32).powi(t),
                    c2: 1.0 - (c.beta2 as f32).powi(t),
                };
                p.inplace_op2(&g, &op)
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    /// The GPU path's tensor ops, run on the CPU, give the fused update.
    #[test]
    fn the_tensor_op_update_matches_the_fused_one() {
        let dev = Device::Cpu;
        let init: Vec<f32> = (0..24).map(|i| (i as f32 * 0.37).sin()).collect();
        let make = || Tensor::from_vec(init.clone(), (4, 6), &dev).unwrap();
        let (a, b) = (make(), make());
        let mut fused = AdamW::new(AdamWConfig::default(), &[24]);
        let mut ops = AdamW::new(AdamWConfig::default(), &[24]);
        for k in 0..5 {
            let g: Vec<f32> = (0..24)
                .map(|i| ((i * 7 + k * 3) as f32 * 0.11).cos())
                .collect();
            let g = Tensor::from_vec(g, (4, 6), &dev).unwrap();
            fused.step(&[&a], std::slice::from_ref(&g), 0.01).unwrap();
            ops.step += 1;
            ops.step_tensor_ops(&[&b], std::slice::from_ref(&g), 0.01)
                .unwrap();
        }
        let (a, b) = (
            a.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            b.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
        );
        assert!(
            a.iter().zip(&init).any(|(x, y)| (x - y).abs() > 1e-3),
            "the step moved nothing"
        );
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-6, "fused {x} vs tensor ops {y}");
        }
    }
}
