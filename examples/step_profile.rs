//! Where one training step of a region network spends its time
//! (`cargo run --release --example step_profile`).
use candle_core::{Device, Tensor};
use fdls::net::adamw::{AdamW, AdamWConfig};
use fdls::net::mlp::{MlpShape, ResidualMlp};
use std::time::Instant;
fn main() {
    let shape = MlpShape {
        inputs: 3240,
        hidden: 256,
        blocks: 4,
        jaw_inputs: 0,
        outputs: 13,
    };
    let net = ResidualMlp::new(shape, 1).unwrap();
    let sizes: Vec<usize> = net.params().iter().map(|(_, t)| t.elem_count()).collect();
    let mut opt = AdamW::new(AdamWConfig::default(), &sizes);
    let x = Tensor::randn(0f32, 1., (256, 3240), &Device::Cpu).unwrap();
    let y = Tensor::randn(0f32, 1., (256, 13), &Device::Cpu).unwrap();
    let (mut tf, mut tb, mut to) = (0.0, 0.0, 0.0);
    for _ in 0..30 {
        let t = Instant::now();
        let (pred, cache) = net.forward_cached(&x, None).unwrap();
        tf += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let dy = ((pred - &y).unwrap() * 0.01).unwrap();
        let g = net.backward(&cache, &dy).unwrap();
        tb += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let p: Vec<&Tensor> = net.params().into_iter().map(|(_, t)| t).collect();
        opt.step(&p, &g, 1e-3).unwrap();
        to += t.elapsed().as_secs_f64();
    }
    println!(
        "forward {:.2} ms  backward {:.2} ms  adamw {:.2} ms per step",
        tf / 30e-3,
        tb / 30e-3,
        to / 30e-3
    );
}
