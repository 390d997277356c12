//! The region networks' forward pass on the CPU, fused and blocked: what a
//! solve runs when the CPU has AVX-512, or AVX2 with FMA (detected at run
//! time). Elsewhere (an older x86-64, another architecture, a GPU, or
//! `FDLS_CPU_KERNEL=candle`) candle runs
//! [`ResidualMlp::forward`](super::mlp::ResidualMlp::forward) instead; both
//! give the same outputs to float rounding (tested). The AVX-512 and AVX2
//! tiles add the same products in the same order, so they give the same bits.
//!
//! Why not candle's products here: each layer there is one product over all
//! frames, and its activations (20,000 frames × 96 floats, 7.7 MB) leave the
//! caches between the product, the bias, the ReLU and the residual add.
//! Here a block of [`BLOCK_ROWS`] frames goes through the whole network with
//! its activations in L1/L2; bias, ReLU, residual add and clamp are applied
//! in the product's registers; and the weights are packed once into panels
//! of [`NR`] columns that the micro-kernel reads in order.

use super::mlp::ResidualMlp;

/// Columns per weight panel: three 16-float AVX-512 vectors (six AVX2 ones).
pub const NR: usize = 48;
/// Frames per block: one block's activations stay in a core's L2.
pub const BLOCK_ROWS: usize = 64;

/// The instruction set the fused kernel runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Isa {
    /// AVX-512F: 8-row × 48-column tiles in 32 registers.
    Avx512,
    /// AVX2 and FMA: 6-row × 16-column tiles in 16 registers.
    Avx2,
}

/// The instruction set this process runs the fused kernel on: None where
/// the CPU has neither AVX-512F nor AVX2+FMA, or the user has asked for
/// candle's path (`FDLS_CPU_KERNEL=candle`, e.g. to compare the two).
pub fn isa() -> Option<Isa> {
    static CHOICE: std::sync::OnceLock<Option<Isa>> = std::sync::OnceLock::new();
    *CHOICE.get_or_init(|| {
        let forced_off = std::env::var("FDLS_CPU_KERNEL").is_ok_and(|v| v.trim() == "candle");
        if forced_off {
            None
        } else {
            cpu_isa()
        }
    })
}

/// Whether this process runs the fused kernel (see [`isa`]).
pub fn available() -> bool {
    isa().is_some()
}

/// Whether the CPU can run the kernel on `isa` (every AVX-512 CPU has AVX2 and FMA).
fn supported(isa: Isa) -> bool {
    match cpu_isa() {
        Some(Isa::Avx512) => true,
        Some(Isa::Avx2) => isa == Isa::Avx2,
        None => false,
    }
}

fn cpu_isa() -> Option<Isa> {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            Some(Isa::Avx512)
        } else if std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
        {
            Some(Isa::Avx2)
        } else {
            None
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        None
    }
}

/// One layer's weights in column panels: panel `p` holds columns
/// `p·NR .. p·NR + NR` of W (in × out) as `k` rows of `NR` floats, the
/// columns past `n` zero; the bias likewise.
struct Panels {
    k: usize,
    n: usize,
    w: Vec<f32>,
    bias: Vec<f32>,
}

impl Panels {
    /// Packs a row-major `k × n` weight matrix and its bias.
    fn pack(w: &[f32], bias: &[f32], k: usize, n: usize) -> Panels {
        assert_eq!(w.len(), k * n, "weights are not {k} × {n}");
        assert_eq!(bias.len(), n, "bias is not {n} long");
        let panels = n.div_ceil(NR);
        let mut pw = vec![0.0f32; panels * k * NR];
        let mut pb = vec![0.0f32; panels * NR];
        for p in 0..panels {
            let cols = (n - p * NR).min(NR);
            for kk in 0..k {
                let src = &w[kk * n + p * NR..][..cols];
                pw[(p * k + kk) * NR..][..cols].copy_from_slice(src);
            }
            pb[p * NR..][..cols].copy_from_slice(&bias[p * NR..][..cols]);
        }
        Panels {
            k,
            n,
            w: pw,
            bias: pb,
        }
    }

    /// Packs a layer, read in place where its weights are contiguous CPU
    /// floats (as loaded): a solve process packs every network once, and a
    /// copy of each first doubled the fresh memory that costs.
    fn from_linear(l: &super::mlp::Linear) -> candle_core::Result<Panels> {
        use candle_core::{CpuStorage, Storage};
        let (k, n) = l.w.dims2()?;
        let ((ws, wl), (bs, bl)) = (l.w.storage_and_layout(), l.b.storage_and_layout());
        if let (Storage::Cpu(CpuStorage::F32(w)), Storage::Cpu(CpuStorage::F32(b))) = (&*ws, &*bs) {
            if wl.is_contiguous() && bl.is_contiguous() {
                let w = &w[wl.start_offset()..][..k * n];
                let b = &b[bl.start_offset()..][..n];
                return Ok(Panels::pack(w, b, k, n));
            }
        }
        drop((ws, bs));
        let w = l.w.flatten_all()?.to_vec1::<f32>()?;
        let b = l.b.flatten_all()?.to_vec1::<f32>()?;
        Ok(Panels::pack(&w, &b, k, n))
    }
}

/// What a layer does with its product before storing it.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Epilogue {
    /// relu(a W + b).
    Relu,
    /// c + a W + b (the residual add).
    Residual,
    /// clamp(a W + b, 0, 1) (the networks' outputs).
    Clamp01,
}

/// A [`ResidualMlp`] packed for the fused kernel.
pub struct PackedMlp {
    inputs: usize,
    hidden: usize,
    jaw: usize,
    outputs: usize,
    input: Panels,
    blocks: Vec<(Panels, Panels)>,
    head: Panels,
    out: Panels,
}

/// One worker's activations for a block of frames (reused across blocks).
pub struct Scratch {
    h: Vec<f32>,
    u: Vec<f32>,
}

impl PackedMlp {
    /// Packs a network whose weights are on the CPU.
    pub fn new(net: &ResidualMlp) -> candle_core::Result<PackedMlp> {
        let s = net.shape;
        Ok(PackedMlp {
            inputs: s.inputs,
            hidden: s.hidden,
            jaw: s.jaw_inputs,
            outputs: s.outputs,
            input: Panels::from_linear(&net.input)?,
            blocks: net
                .blocks
                .iter()
                .map(|(a, b)| Ok((Panels::from_linear(a)?, Panels::from_linear(b)?)))
                .collect::<candle_core::Result<_>>()?,
            head: Panels::from_linear(&net.head)?,
            out: Panels::from_linear(&net.out)?,
        })
    }

    /// Empty activations for blocks of up to [`BLOCK_ROWS`] frames.
    pub fn scratch(&self) -> Scratch {
        Scratch {
            h: vec![0.0; BLOCK_ROWS * (self.hidden + self.jaw)],
            u: vec![0.0; BLOCK_ROWS * self.hidden],
        }
    }

    /// The clamped outputs `y` (rows × outputs) of up to [`BLOCK_ROWS`]
    /// frames of normalised features `x` (rows × inputs) and jaw weights
    /// (rows × jaw inputs, for jaw-conditioned networks). Only call this
    /// when [`available`] says so.
    pub fn forward_block(&self, x: &[f32], jaw: Option<&[f32]>, y: &mut [f32], s: &mut Scratch) {
        let isa = isa().expect("forward_block needs AVX-512F or AVX2+FMA");
        self.forward_block_on(isa, x, jaw, y, s)
    }

    /// [`Self::forward_block`] on a given instruction set, which the CPU must have.
    fn forward_block_on(
        &self,
        isa: Isa,
        x: &[f32],
        jaw: Option<&[f32]>,
        y: &mut [f32],
        s: &mut Scratch,
    ) {
        let rows = x.len() / self.inputs;
        assert!(
            rows <= BLOCK_ROWS && x.len() == rows * self.inputs && y.len() == rows * self.outputs,
            "forward_block: {} features and {} outputs are not one block",
            x.len(),
            y.len()
        );
        assert!(
            supported(isa),
            "the fused kernel on {isa:?}: this CPU lacks it"
        );
        if rows == 0 {
            return;
        }
        let (hd, ldh) = (self.hidden, self.hidden + self.jaw);
        let (h, u) = (&mut s.h[..rows * ldh], &mut s.u[..rows * hd]);
        layer(isa, x, self.inputs, &self.input, h, ldh, Epilogue::Relu);
        for (fc1, fc2) in &self.blocks {
            layer(isa, h, ldh, fc1, u, hd, Epilogue::Relu);
            layer(isa, u, hd, fc2, h, ldh, Epilogue::Residual);
        }
        if self.jaw > 0 {
            let z = jaw.expect("a jaw-conditioned network needs the jaw weights");
            assert_eq!(z.len(), rows * self.jaw, "forward_block: jaw rows");
            for (hr, zr) in h.chunks_exact_mut(ldh).zip(z.chunks_exact(self.jaw)) {
                hr[hd..].copy_from_slice(zr);
            }
        }
        layer(isa, h, ldh, &self.head, u, hd, Epilogue::Relu);
        layer(isa, u, hd, &self.out, y, self.outputs, Epilogue::Clamp01);
    }
}

/// Where the fused pass takes each block's normalised features from.
pub trait BlockFeatures: Sync {
    /// The features (frames × inputs) of `frames`: computed into `scratch`
    /// (exactly that long), or borrowed from features computed before.
    fn block<'s>(&'s self, frames: std::ops::Range<usize>, scratch: &'s mut [f32]) -> &'s [f32];
}

/// Features already computed: rows × `inputs`, row-major.
struct Computed<'a> {
    x: &'a [f32],
    inputs: usize,
}

impl BlockFeatures for Computed<'_> {
    fn block<'s>(&'s self, frames: std::ops::Range<usize>, _: &'s mut [f32]) -> &'s [f32] {
        &self.x[frames.start * self.inputs..frames.end * self.inputs]
    }
}

impl PackedMlp {
    /// The clamped outputs (rows × outputs) of `rows` frames, blocks of
    /// frames in parallel, each taking its features from `features` and the
    /// whole network in one worker's cache. `jaw`: rows × jaw inputs, for
    /// jaw-conditioned networks.
    pub fn infer_blocks(
        &self,
        rows: usize,
        jaw: Option<&[f32]>,
        features: &dyn BlockFeatures,
    ) -> candle_core::Result<Vec<f32>> {
        let Some(isa) = isa() else {
            candle_core::bail!("the fused kernel needs AVX-512F or AVX2+FMA, and this process has neither (or FDLS_CPU_KERNEL=candle)");
        };
        self.infer_blocks_on(isa, rows, jaw, features)
    }

    /// [`Self::infer_blocks`] on a given instruction set, which the CPU must have.
    fn infer_blocks_on(
        &self,
        isa: Isa,
        rows: usize,
        jaw: Option<&[f32]>,
        features: &dyn BlockFeatures,
    ) -> candle_core::Result<Vec<f32>> {
        use rayon::prelude::*;
        let (b, f, o, j) = (BLOCK_ROWS, self.inputs, self.outputs, self.jaw);
        if j > 0 && jaw.is_none_or(|z| z.len() != rows * j) {
            candle_core::bail!("{rows} frames need {j} jaw weights each");
        }
        let mut y = vec![0.0f32; rows * o];
        y.par_chunks_mut(b * o).enumerate().for_each_init(
            || (self.scratch(), vec![0.0f32; b * f]),
            |(s, x), (blk, yb)| {
                let frames = blk * b..blk * b + yb.len() / o;
                let x = features.block(frames.clone(), &mut x[..frames.len() * f]);
                let z = jaw
                    .filter(|_| j > 0)
                    .map(|z| &z[frames.start * j..frames.end * j]);
                self.forward_block_on(isa, x, z, yb, s);
            },
        );
        Ok(y)
    }

    /// [`Self::infer_blocks`] of features already computed (rows × inputs).
    pub fn infer(&self, x: &[f32], jaw: Option<&[f32]>) -> candle_core::Result<Vec<f32>> {
        let rows = Computed {
            x,
            inputs: self.inputs,
        };
        self.infer_blocks(x.len() / self.inputs, jaw, &rows)
    }

    /// [`Self::infer`] on a given instruction set, which the CPU must have.
    #[cfg(test)]
    fn infer_on(&self, isa: Isa, x: &[f32], jaw: Option<&[f32]>) -> candle_core::Result<Vec<f32>> {
        let rows = Computed {
            x,
            inputs: self.inputs,
        };
        self.infer_blocks_on(isa, x.len() / self.inputs, jaw, &rows)
    }
}

/// `c = epilogue(a W + b)` for the rows of `a` (row stride `lda`, its first
/// `p.k` columns read) into the first `p.n` columns of `c` (row stride `ldc`).
fn layer(isa: Isa, a: &[f32], lda: usize, p: &Panels, c: &mut [f32], ldc: usize, epi: Epilogue) {
    let rows = a.len() / lda;
    assert!(
        p.k <= lda && p.n <= ldc && a.len() == rows * lda && c.len() == rows * ldc,
        "layer: operand shapes do not chain"
    );
    #[cfg(target_arch = "x86_64")]
    // SAFETY: the only caller checked that the CPU has `isa`; the asserts
    // above keep every row pointer and column range inside `a`/`c`.
    unsafe {
        match isa {
            Isa::Avx512 => avx512::layer(a.as_ptr(), lda, rows, p, c.as_mut_ptr(), ldc, epi),
            Isa::Avx2 => avx2::layer(a.as_ptr(), lda, rows, p, c.as_mut_ptr(), ldc, epi),
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    unreachable!("the fused kernel is x86-64 only; {isa:?} is never chosen here");
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::{Epilogue, Panels, NR};
    use std::arch::x86_64::*;

    /// Rows per micro-tile: 8 rows × 3 vectors = 24 accumulators, which with
    /// the three panel vectors and a broadcast fit the 32 vector registers.
    const MR: usize = 8;

    /// Every panel, every tile of `MR` rows. A short last tile repeats its
    /// last row (same inputs, same stores), so the tile code has no tail.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn layer(
        a: *const f32,
        lda: usize,
        rows: usize,
        p: &Panels,
        c: *mut f32,
        ldc: usize,
        epi: Epilogue,
    ) {
        for panel in 0..p.n.div_ceil(NR) {
            let cols = (p.n - panel * NR).min(NR);
            let masks: [__mmask16; 3] = std::array::from_fn(|v| {
                let valid = cols.saturating_sub(16 * v).min(16);
                ((1u32 << valid) - 1) as __mmask16
            });
            let w = p.w.as_ptr().add(panel * p.k * NR);
            let bias = p.bias.as_ptr().add(panel * NR);
            for t in (0..rows).step_by(MR) {
                let ar: [*const f32; MR] =
                    std::array::from_fn(|i| a.add((t + i).min(rows - 1) * lda));
                let cr: [*mut f32; MR] =
                    std::array::from_fn(|i| c.add((t + i).min(rows - 1) * ldc + panel * NR));
                tile(&ar, p.k, w, bias, &cr, &masks, epi);
            }
        }
    }

    /// One `MR × NR` tile over the whole depth `k`.
    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn tile(
        a: &[*const f32; MR],
        k: usize,
        w: *const f32,
        bias: *const f32,
        c: &[*mut f32; MR],
        masks: &[__mmask16; 3],
        epi: Epilogue,
    ) {
        let b: [__m512; 3] = std::array::from_fn(|v| _mm512_loadu_ps(bias.add(16 * v)));
        let mut acc = [b; MR];
        if epi == Epilogue::Residual {
            for i in 0..MR {
                for v in 0..3 {
                    let old = _mm512_maskz_loadu_ps(masks[v], c[i].add(16 * v));
                    acc[i][v] = _mm512_add_ps(acc[i][v], old);
                }
            }
        }
        for kk in 0..k {
            let wk = w.add(kk * NR);
            let w0 = _mm512_loadu_ps(wk);
            let w1 = _mm512_loadu_ps(wk.add(16));
            let w2 = _mm512_loadu_ps(wk.add(32));
            for i in 0..MR {
                let x = _mm512_set1_ps(*a[i].add(kk));
                acc[i][0] = _mm512_fmadd_ps(x, w0, acc[i][0]);
                acc[i][1] = _mm512_fmadd_ps(x, w1, acc[i][1]);
                acc[i][2] = _mm512_fmadd_ps(x, w2, acc[i][2]);
            }
        }
        let zero = _mm512_setzero_ps();
        let one = _mm512_set1_ps(1.0);
        for i in 0..MR {
            for v in 0..3 {
                let r = match epi {
                    Epilogue::Relu => _mm512_max_ps(acc[i][v], zero),
                    Epilogue::Residual => acc[i][v],
                    Epilogue::Clamp01 => _mm512_min_ps(_mm512_max_ps(acc[i][v], zero), one),
                };
                _mm512_mask_storeu_ps(c[i].add(16 * v), masks[v], r);
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::{Epilogue, Panels, NR};
    use std::arch::x86_64::*;

    /// Rows per micro-tile: 6 rows × 2 vectors = 12 accumulators, which with
    /// two weight vectors and a broadcast fit the 16 vector registers.
    const MR: usize = 6;
    /// Columns per micro-tile: a third of a panel.
    const NC: usize = 16;

    /// Every panel, every tile of `MR` rows, the panel's three 16-column
    /// strips in turn while the tile's rows are in L1. A short last tile
    /// repeats its last row (same inputs, same stores), so the tile code has
    /// no tail; a strip past the panel's last column is skipped.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn layer(
        a: *const f32,
        lda: usize,
        rows: usize,
        p: &Panels,
        c: *mut f32,
        ldc: usize,
        epi: Epilogue,
    ) {
        for panel in 0..p.n.div_ceil(NR) {
            let cols = (p.n - panel * NR).min(NR);
            let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
            let masks: [[__m256i; 2]; NR / NC] = std::array::from_fn(|strip| {
                std::array::from_fn(|v| {
                    let valid = cols.saturating_sub(NC * strip + 8 * v).min(8) as i32;
                    _mm256_cmpgt_epi32(_mm256_set1_epi32(valid), lanes)
                })
            });
            let w = p.w.as_ptr().add(panel * p.k * NR);
            let bias = p.bias.as_ptr().add(panel * NR);
            for t in (0..rows).step_by(MR) {
                let ar: [*const f32; MR] =
                    std::array::from_fn(|i| a.add((t + i).min(rows - 1) * lda));
                for (strip, masks) in masks.iter().enumerate().take(cols.div_ceil(NC)) {
                    let col = panel * NR + strip * NC;
                    let cr: [*mut f32; MR] =
                        std::array::from_fn(|i| c.add((t + i).min(rows - 1) * ldc + col));
                    let (ws, bs) = (w.add(strip * NC), bias.add(strip * NC));
                    tile(&ar, p.k, ws, bs, &cr, masks, epi);
                }
            }
        }
    }

    /// One `MR × NC` tile over the whole depth `k`; `w` walks the panel's
    /// rows (stride `NR`) at the strip's columns.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn tile(
        a: &[*const f32; MR],
        k: usize,
        w: *const f32,
        bias: *const f32,
        c: &[*mut f32; MR],
        masks: &[__m256i; 2],
        epi: Epilogue,
    ) {
        let b: [__m256; 2] = std::array::from_fn(|v| _mm256_loadu_ps(bias.add(8 * v)));
        let mut acc = [b; MR];
        if epi == Epilogue::Residual {
            for i in 0..MR {
                for v in 0..2 {
                    let old = _mm256_maskload_ps(c[i].add(8 * v), masks[v]);
                    acc[i][v] = _mm256_add_ps(acc[i][v], old);
                }
            }
        }
        for kk in 0..k {
            let wk = w.add(kk * NR);
            let w0 = _mm256_loadu_ps(wk);
            let w1 = _mm256_loadu_ps(wk.add(8));
            for i in 0..MR {
                let x = _mm256_broadcast_ss(&*a[i].add(kk));
                acc[i][0] = _mm256_fmadd_ps(x, w0, acc[i][0]);
                acc[i][1] = _mm256_fmadd_ps(x, w1, acc[i][1]);
            }
        }
        let zero = _mm256_setzero_ps();
        let one = _mm256_set1_ps(1.0);
        for i in 0..MR {
            for v in 0..2 {
                let r = match epi {
                    Epilogue::Relu => _mm256_max_ps(acc[i][v], zero),
                    Epilogue::Residual => acc[i][v],
                    Epilogue::Clamp01 => _mm256_min_ps(_mm256_max_ps(acc[i][v], zero), one),
                };
                _mm256_maskstore_ps(c[i].add(8 * v), masks[v], r);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::net::mlp::MlpShape;
    use candle_core::{Device, Tensor};

    /// The fused kernel against candle's forward pass on sizes that are no
    /// multiple of the tile, panel or block (hidden 50, 5 outputs, 77 rows),
    /// on every instruction set this CPU has; AVX2 and AVX-512 to the bit.
    #[test]
    fn the_fused_kernel_is_candles_forward_pass() {
        let isas: Vec<Isa> = [Isa::Avx512, Isa::Avx2]
            .into_iter()
            .filter(|&i| supported(i))
            .collect();
        if isas.is_empty() {
            eprintln!(
                "neither AVX-512F nor AVX2+FMA here: the fused kernel is not used on this CPU"
            );
            return;
        }
        let shape = MlpShape {
            inputs: 37,
            hidden: 50,
            blocks: 2,
            jaw_inputs: 3,
            outputs: 5,
        };
        let net = ResidualMlp::new(shape, 11).unwrap();
        let rows = 77;
        let (x, z) = crate::net::mlp::sample_inputs(rows, &shape);
        let xt = Tensor::from_slice(&x, (rows, 37), &Device::Cpu).unwrap();
        let zt = Tensor::from_slice(&z, (rows, 3), &Device::Cpu).unwrap();
        let want = net.forward(&xt, Some(&zt)).unwrap().clamp(0f32, 1f32);
        let want = want
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        assert!(
            want.iter().any(|&v| v > 0.0 && v < 1.0),
            "a trivial test: every output clamped"
        );
        let packed = PackedMlp::new(&net).unwrap();
        let outputs: Vec<Vec<f32>> = isas
            .iter()
            .map(|&isa| packed.infer_on(isa, &x, Some(&z)).unwrap())
            .collect();
        for (isa, got) in isas.iter().zip(&outputs) {
            assert_eq!(got.len(), want.len());
            for (a, b) in got.iter().zip(&want) {
                assert!((a - b).abs() < 1e-5, "{isa:?} kernel {a} vs candle {b}");
            }
        }
        if let [a, b] = &outputs[..] {
            assert!(
                a.iter().zip(b).all(|(p, q)| p.to_bits() == q.to_bits()),
                "the AVX-512 and AVX2 kernels differ"
            );
        }
        assert_eq!(
            PackedMlp::new(&net).unwrap().infer(&x, Some(&z)).unwrap(),
            outputs[0],
            "infer runs the best kernel the CPU has"
        );
    }
}
