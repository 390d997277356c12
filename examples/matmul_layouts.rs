//! Times the candle CPU products and reductions the region networks use, in
//! the layouts that matter (`cargo run --release --example matmul_layouts`).
use candle_core::{Device, Tensor};
use std::time::Instant;
fn t<F: FnMut()>(name: &str, mut f: F) {
    f();
    let s = Instant::now();
    for _ in 0..20 {
        f();
    }
    println!("{name:40} {:.3} ms", s.elapsed().as_secs_f64() * 1e3 / 20.0);
}
fn main() {
    let d = Device::Cpu;
    let x = Tensor::randn(0f32, 1., (256, 3240), &d).unwrap();
    let w = Tensor::randn(0f32, 1., (3240, 256), &d).unwrap();
    let dy = Tensor::randn(0f32, 1., (256, 256), &d).unwrap();
    let w2 = Tensor::randn(0f32, 1., (256, 256), &d).unwrap();
    t("x.w (fwd input)", || {
        x.matmul(&w).unwrap();
    });
    t("x.t().contiguous()", || {
        x.t().unwrap().contiguous().unwrap();
    });
    t("xt_c . dy (dW input)", || {
        x.t().unwrap().contiguous().unwrap().matmul(&dy).unwrap();
    });
    t("x.t() . dy strided", || {
        x.t().unwrap().matmul(&dy).unwrap();
    });
    t("dy . w2.t() strided", || {
        dy.matmul(&w2.t().unwrap()).unwrap();
    });
    t("dy . w2.t().contiguous()", || {
        dy.matmul(&w2.t().unwrap().contiguous().unwrap()).unwrap();
    });
    t("dy . w2", || {
        dy.matmul(&w2).unwrap();
    });
    t("relu_grad", || {
        dy.mul(
            &dy.gt(0f32)
                .unwrap()
                .to_dtype(candle_core::DType::F32)
                .unwrap(),
        )
        .unwrap();
    });
    let b = Tensor::randn(0f32, 1., (1, 256), &d).unwrap();
    t("broadcast_add", || {
        dy.broadcast_add(&b).unwrap();
    });
    t("sum_keepdim", || {
        dy.sum_keepdim(0).unwrap();
    });
    t("relu", || {
        dy.relu().unwrap();
    });
}
