//! Training throughput of one region network against PyTorch CPU, same run:
//! a 3240→256, 4-block residual MLP, batch 256, AdamW, MSE, on the same
//! synthetic data shape. Also times the whole ICT training (seven networks,
//! with its peak memory) and the learned solve of sh060 and sh010, refined
//! (the default) and raw. `make bench` sets up PyTorch in
//! .venv-bench and prints the figures.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use candle_core::{Device, Tensor};
use fdls::net::adamw::{AdamW, AdamWConfig};
use fdls::net::mlp::{MlpShape, ResidualMlp};
use rand::{Rng, SeedableRng};

fn epoch_seconds(shape: MlpShape, n: usize, batch: usize, epochs: usize) -> f64 {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let x: Vec<f32> = (0..n * shape.inputs)
        .map(|_| rng.random::<f32>() - 0.5)
        .collect();
    let y: Vec<f32> = (0..n * shape.outputs)
        .map(|_| rng.random::<f32>())
        .collect();
    let net = ResidualMlp::new(shape, 1).unwrap();
    let sizes: Vec<usize> = net.params().iter().map(|(_, t)| t.elem_count()).collect();
    let mut opt = AdamW::new(AdamWConfig::default(), &sizes);
    let mut best = f64::INFINITY;
    for _ in 0..epochs {
        let t = Instant::now();
        for start in (0..n).step_by(batch) {
            let b = batch.min(n - start);
            let xb = Tensor::from_slice(
                &x[start * shape.inputs..(start + b) * shape.inputs],
                (b, shape.inputs),
                &Device::Cpu,
            )
            .unwrap();
            let yb = Tensor::from_slice(
                &y[start * shape.outputs..(start + b) * shape.outputs],
                (b, shape.outputs),
                &Device::Cpu,
            )
            .unwrap();
            fdls::net::train::train_step(&net, &mut opt, &xb, &yb, None, 1e-3).unwrap();
        }
        best = best.min(t.elapsed().as_secs_f64());
    }
    best
}

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let shape = MlpShape {
        inputs: 3240,
        hidden: 256,
        blocks: 4,
        jaw_inputs: 0,
        outputs: 13,
    };
    let (n, batch, epochs) = (8192, 256, 3);
    let threads = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(2);
    let ours = epoch_seconds(shape, n, batch, epochs);
    println!("one region network, {}->{} x{} blocks, {n} samples, batch {batch}, AdamW, {threads} threads:", shape.inputs, shape.hidden, shape.blocks);
    println!("  fdls (candle + fused AdamW)   {:.3} s/epoch", ours);
    let torch_py: PathBuf = std::env::var("FDLS_TORCH_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|_| root.join(".venv-bench/bin/python"));
    let out = Command::new(&torch_py)
        .arg(root.join("benches/torch_mlp.py"))
        .args(
            [
                shape.inputs,
                shape.hidden,
                shape.blocks,
                shape.outputs,
                n,
                epochs,
                batch,
                threads,
            ]
            .map(|v| v.to_string()),
        )
        .output();
    match out {
        Ok(o) if o.status.success() => {
            let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
            let theirs = v["epoch_seconds"].as_f64().unwrap();
            println!(
                "  PyTorch CPU                   {:.3} s/epoch (same run)",
                theirs
            );
            println!(
                "  ratio                         {:.2}x PyTorch's speed",
                theirs / ours
            );
        }
        _ => println!("  PyTorch unavailable: `make bench` installs it into .venv-bench"),
    }

    let ict = root.join("../shared/ict-face");
    if !ict.join("puppet.usdc").exists() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let model = tmp.path().join("model");
    let req = fdls::pipeline::train::TrainRequest {
        puppet: ict.join("puppet.usdc"),
        markers: ict.join("markers_neutral.usda"),
        roms: vec![ict.join("rom/rom.usda")],
        seed: 1,
        out: model.clone(),
        ..Default::default()
    };
    let (trained, total, salient, seconds) = fdls::pipeline::train::train_model(&req).unwrap();
    println!(
        "ICT: all seven region networks (FACS one-hot + ROM, {total} samples, {salient} salient)  {seconds:.1} s"
    );
    println!(
        "  peak memory of the bench so far (VmHWM)  {}",
        peak_memory()
    );
    for (shot, neutral) in [("sh060", 1001.0), ("sh010", 1001.0)] {
        for (what, enabled) in [("default (refined)", true), ("--raw", false)] {
            let refinement = fdls::pipeline::solve::Refinement {
                enabled,
                ..Default::default()
            };
            let fps = learned_fps(&ict, &req, &trained, (shot, neutral), refinement);
            println!("ICT {shot} learned solve, {what}  {fps:.0} frames/s");
        }
    }
}

/// The best of three learned solves of an ICT shot, frames/s (solve time
/// only: not reading or writing).
fn learned_fps(
    ict: &Path,
    req: &fdls::pipeline::train::TrainRequest,
    trained: &fdls::net::Model,
    (shot, neutral): (&str, f64),
    refinement: fdls::pipeline::solve::Refinement,
) -> f64 {
    let solve = fdls::pipeline::solve::SolveRequest {
        inputs: fdls::solve::shot::ShotInputs {
            puppet: req.puppet.clone(),
            markers: req.markers.clone(),
            shot: ict.join(format!("shots/{shot}/markers.usda")),
        },
        opts: fdls::solve::shot::ShotOptions {
            neutral_frame: Some(neutral),
            ..Default::default()
        },
        method: fdls::pipeline::solve::SolveMethod::Learned {
            model: req.out.clone(),
            jaw: None,
            jaw_only: false,
            refinement,
            device: Default::default(),
        },
        out: req.out.join("unused.usda"),
        stage: None,
        export_problem: None,
    };
    let mut best = f64::INFINITY;
    let mut frames = 0;
    for _ in 0..3 {
        let s = fdls::pipeline::solve::solve_learned(&solve, trained).unwrap();
        best = best.min(s.solve_time.as_secs_f64());
        frames = s.frames.len();
    }
    frames as f64 / best
}

/// The process's peak resident memory, from /proc (Linux).
fn peak_memory() -> String {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .map(|l| l["VmHWM:".len()..].trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into())
}
