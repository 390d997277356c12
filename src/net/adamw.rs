//! AdamW (decoupled weight decay) as one fused in-place update per tensor.
//!
//! candle-nn's AdamW issues a dozen tensor ops per parameter per step, each
//! allocating; here one pass over the parameter, its gradient and the two
//! moment buffers does the whole update (a candle in-place custom op).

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
        let step = self.lr / self.c1;
        let inv_sqrt_c2 = 1.0 / self.c2.sqrt();
        let shrink = 1.0 - self.lr * self.decay;
        for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
            *m = b1 * *m + (1.0 - b1) * g;
            *v = b2 * *v + (1.0 - b2) * g * g;
            *p = shrink * *p - step * *m / (v.sqrt() * inv_sqrt_c2 + eps);
        }
        Ok(())
    }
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
        }
    }

    /// One step with learning rate `lr` over parameters and their gradients.
    pub fn step(
        &mut self,
        params: &[&Tensor],
        grads: &[Tensor],
        lr: f64,
    ) -> candle_core::Result<()> {
        self.step += 1;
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
