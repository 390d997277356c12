//! Training throughput of one region network against PyTorch CPU, same run:
//! a 3240→256, 4-block residual MLP, batch 256, AdamW, MSE, on the same
//! synthetic data shape. Also times the whole ICT training (seven networks,
//! with its peak memory) and the learned solve of sh060 and sh010, refined
//! (the default), refined with every channel on one time scale, and raw. `make bench` sets up PyTorch in
//! .venv-bench and prints the figures.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

mod common;

use candle_core::{Device, Tensor};
use fdls::net::adamw::{AdamW, AdamWConfig};
use fdls::net::mlp::{MlpShape, ResidualMlp};
use rand::{Rng, SeedableRng};

/// Writes f32 values as a raw little-endian file (what the PyTorch scripts read).
fn write_f32(path: &Path, v: &[f32]) {
    std::fs::write(
        path,
        v.iter().flat_map(|f| f.to_le_bytes()).collect::<Vec<u8>>(),
    )
    .unwrap();
}

/// The best epoch's seconds and the last batch's loss. Writes the data and
/// the initial weights into `share`, so PyTorch trains the same net on the
/// same batches in the same order.
fn epoch_seconds(
    shape: MlpShape,
    (n, batch, epochs): (usize, usize, usize),
    share: &Path,
) -> (f64, f64) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let x: Vec<f32> = (0..n * shape.inputs)
        .map(|_| rng.random::<f32>() - 0.5)
        .collect();
    let y: Vec<f32> = (0..n * shape.outputs)
        .map(|_| rng.random::<f32>())
        .collect();
    let net = ResidualMlp::new(shape, 1).unwrap();
    write_f32(&share.join("x.f32"), &x);
    write_f32(&share.join("y.f32"), &y);
    for (name, t) in net.params() {
        write_f32(
            &share.join(format!("{name}.f32")),
            &t.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
        );
    }
    let sizes: Vec<usize> = net.params().iter().map(|(_, t)| t.elem_count()).collect();
    let mut opt = AdamW::new(AdamWConfig::default(), &sizes);
    let mut best = f64::INFINITY;
    let mut loss = f64::NAN;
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
            loss = fdls::net::train::train_step(&net, &mut opt, &xb, &yb, None, 1e-3).unwrap();
        }
        best = best.min(t.elapsed().as_secs_f64());
    }
    (best, loss)
}

fn main() {
    // What the fdls binary does at its start.
    fdls::net::device::fix_cpu_thread_count();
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
    let share = tempfile::tempdir().unwrap();
    let (ours, our_loss) = epoch_seconds(shape, (n, batch, epochs), share.path());
    println!("one region network, {}->{} x{} blocks, {n} samples, batch {batch}, AdamW, {threads} threads:", shape.inputs, shape.hidden, shape.blocks);
    println!("  fdls (candle + fused AdamW)   {:.3} s/epoch", ours);
    let torch_py: PathBuf = std::env::var("FDLS_TORCH_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|_| root.join(".venv-bench/bin/python"));
    let mut torch = Command::new(&torch_py);
    torch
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
        .arg(share.path());
    match common::reference_json(&mut torch) {
        Some(v) => {
            let theirs = v["epoch_seconds"].as_f64().unwrap();
            println!(
                "  PyTorch CPU                   {:.3} s/epoch (same run)",
                theirs
            );
            println!(
                "  ratio                         {:.2}x PyTorch's speed",
                theirs / ours
            );
            let their_loss = v["loss"].as_f64().unwrap();
            println!(
                "  last batch's loss             fdls {our_loss:.5}, PyTorch {their_loss:.5} ({:+.2} %; same init, data and order)",
                100.0 * (our_loss / their_loss - 1.0)
            );
        }
        None => println!("  PyTorch unavailable: `make bench` installs it into .venv-bench"),
    }

    let Some(ict) = common::ict("train") else {
        return;
    };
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
    // FDLS_BENCH_MODEL=DIR times the solves with a model trained before (no training).
    let (trained, req) = match std::env::var_os("FDLS_BENCH_MODEL") {
        Some(dir) => {
            let req = fdls::pipeline::train::TrainRequest {
                out: PathBuf::from(dir),
                ..req
            };
            (fdls::net::Model::load(&req.out).unwrap(), req)
        }
        None => {
            let t = fdls::pipeline::train::train_model(&req).unwrap();
            println!(
                "ICT: all seven region networks (FACS one-hot + ROM, {} samples, {} salient)  {:.1} s",
                t.samples_total, t.samples_salient, t.seconds
            );
            println!(
                "  peak memory of the bench so far (VmHWM)  {}",
                peak_memory()
            );
            (t.model, req)
        }
    };
    let model = req.out.clone();
    forward_against_torch(&trained, &model, &torch_py, threads);
    for (shot, neutral) in [("sh060", 1001.0), ("sh010", 1001.0)] {
        use fdls::pipeline::solve::{ChannelScales, ChannelSmoothing};
        for (what, enabled, channel_smoothing) in [
            ("default (refined)", true, ChannelSmoothing::default()),
            (
                "refined, every channel alike (--channel-smooth none)",
                true,
                ChannelSmoothing(ChannelScales::none()),
            ),
            ("--raw", false, ChannelSmoothing::default()),
        ] {
            let refinement = fdls::pipeline::solve::Refinement {
                enabled,
                channel_smoothing,
                ..Default::default()
            };
            let (best, median) = learned_fps(&ict, &req, &trained, (shot, neutral), refinement);
            println!(
                "ICT {shot} learned solve, {what}  {best:.0} frames/s (median of {SOLVES} solves {median:.0})"
            );
        }
    }
    command_line_solves(&ict, &req.out);
}

/// `fdls solve --model M` of sh060 run as a farm task runs it: one process
/// per shot, so its allocator starts cold. Prints the solve's frames/s as
/// the command reports it and the whole command's wall time, best and
/// median of [`SOLVES`].
fn command_line_solves(ict: &Path, model: &Path) {
    let out = tempfile::tempdir().unwrap();
    let (mut fps, mut wall) = (Vec::new(), Vec::new());
    for _ in 0..SOLVES {
        let t = Instant::now();
        let run = Command::new(env!("CARGO_BIN_EXE_fdls"))
            .arg("solve")
            .arg("--model")
            .arg(model)
            .arg("--puppet")
            .arg(ict.join("puppet.usdc"))
            .arg("--markers")
            .arg(ict.join("markers_neutral.usda"))
            .arg("--shot")
            .arg(ict.join("shots/sh060/markers.usda"))
            .args(["--neutral-frame", "1001", "--json", "-q", "--out"])
            .arg(out.path().join("sh060.usda"))
            .output()
            .unwrap();
        wall.push(t.elapsed().as_secs_f64());
        assert!(
            run.status.success(),
            "{}",
            String::from_utf8_lossy(&run.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
        fps.push(v["frames_per_second"].as_f64().unwrap());
        std::fs::remove_file(out.path().join("sh060.usda")).unwrap();
    }
    fps.sort_by(|a, b| b.total_cmp(a));
    wall.sort_by(f64::total_cmp);
    println!(
        "ICT sh060 `fdls solve --model` (one process a solve)  {:.0} frames/s (median {:.0}), the command {:.2} s (median {:.2})",
        fps[0],
        fps[SOLVES / 2],
        wall[0],
        wall[SOLVES / 2]
    );
}

/// Solves of each shot timed: a short shot's solve (~0.1 s) varies by 10–20 %
/// on a noisy 2-core machine, so the best of several is the figure to
/// compare, and the median says how noisy the run was.
const SOLVES: usize = 9;

/// The best and the median of [`SOLVES`] learned solves of an ICT shot,
/// frames/s (solve time only: not reading or writing).
fn learned_fps(
    ict: &Path,
    req: &fdls::pipeline::train::TrainRequest,
    trained: &fdls::net::Model,
    (shot, neutral): (&str, f64),
    refinement: fdls::pipeline::solve::Refinement,
) -> (f64, f64) {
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
    let mut times = Vec::with_capacity(SOLVES);
    let mut frames = 0;
    for _ in 0..SOLVES {
        let s = fdls::pipeline::solve::solve_learned(&solve, trained).unwrap();
        times.push(s.solve_time.as_secs_f64());
        frames = s.frames.len();
    }
    times.sort_by(f64::total_cmp);
    (frames as f64 / times[0], frames as f64 / times[SOLVES / 2])
}

/// The seven networks' forward pass on 20,000 frames, fdls against PyTorch
/// CPU running the same exported weights on the same inputs (same run).
fn forward_against_torch(model: &fdls::net::Model, dir: &Path, torch_py: &Path, threads: usize) {
    let frames = 20_000;
    let tmp = tempfile::tempdir().unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut random = |n: usize, lo: f32, hi: f32| -> Vec<f32> {
        (0..n).map(|_| rng.random_range(lo..hi)).collect()
    };
    let jaw_n = model.manifest.jaw_channels.len();
    let jaw = random(frames * jaw_n, 0.0, 1.0);
    let inputs: Vec<Vec<f32>> = model
        .regions
        .iter()
        .map(|r| random(frames * r.spec.len(), -2.0, 2.0))
        .collect();
    // What the solve runs: `ResidualMlp::infer` (chunked, parallel), clamped.
    // (The features are copied before the clock starts: `infer` takes them.)
    let run = |xs: Vec<Vec<f32>>| -> Vec<Vec<f32>> {
        model
            .regions
            .iter()
            .zip(xs)
            .map(|(r, x)| r.net.infer(x, Some(&jaw), frames).unwrap())
            .collect()
    };
    let mut ours = f64::INFINITY;
    let mut ys = Vec::new();
    for _ in 0..5 {
        let xs = inputs.clone();
        let t = Instant::now();
        ys = run(xs);
        ours = ours.min(t.elapsed().as_secs_f64());
    }
    // candle's path (GPUs and CPUs without AVX2 run it), on the same inputs.
    let candle_run = || -> Vec<Vec<f32>> {
        let dev = Device::Cpu;
        let zt = Tensor::from_slice(&jaw, (frames, jaw_n), &dev).unwrap();
        model
            .regions
            .iter()
            .zip(&inputs)
            .map(|(r, x)| {
                let xt = Tensor::from_slice(x, (frames, r.spec.len()), &dev).unwrap();
                let z = (r.net.shape.jaw_inputs > 0).then_some(&zt);
                let y = r.net.forward(&xt, z).unwrap().clamp(0f32, 1f32).unwrap();
                y.flatten_all().unwrap().to_vec1::<f32>().unwrap()
            })
            .collect()
    };
    let mut candle = f64::INFINITY;
    let mut candle_diff = 0.0f32;
    for _ in 0..3 {
        let t = Instant::now();
        let yc = candle_run();
        candle = candle.min(t.elapsed().as_secs_f64());
        candle_diff = ys
            .iter()
            .flatten()
            .zip(yc.iter().flatten())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max);
    }
    let write = |name: &str, v: &[f32]| -> PathBuf {
        let p = tmp.path().join(name);
        write_f32(&p, v);
        p
    };
    let regions: Vec<serde_json::Value> = model
        .regions
        .iter()
        .zip(&inputs)
        .zip(&ys)
        .map(|((r, x), y)| {
            let name = r.region.name();
            serde_json::json!({
                "name": name,
                "inputs": r.spec.len(),
                "outputs": r.channels.len(),
                "jaw_conditioned": r.net.shape.jaw_inputs > 0,
                "x": write(&format!("{name}.x"), x),
                "y": write(&format!("{name}.y"), y),
            })
        })
        .collect();
    let job = serde_json::json!({
        "frames": frames,
        "blocks": model.manifest.config.blocks,
        "jaw_inputs": jaw_n,
        "jaw": write("jaw", &jaw),
        "regions": regions,
    });
    let job_path = tmp.path().join("job.json");
    std::fs::write(&job_path, job.to_string()).unwrap();
    println!("the seven region networks' forward pass, {frames} frames, {threads} threads:");
    let path = match fdls::net::kernel::isa() {
        Some(fdls::net::kernel::Isa::Avx512) => "fused AVX-512 kernel",
        Some(fdls::net::kernel::Isa::Avx2) => "fused AVX2 kernel",
        None => "candle: no AVX-512 or AVX2+FMA here",
    };
    println!(
        "  fdls ({path})  {:.3} s ({:.0} frames/s)",
        ours,
        frames as f64 / ours
    );
    println!(
        "  fdls through candle           {candle:.3} s ({:.2}x; outputs within {candle_diff:.1e})",
        candle / ours
    );
    let reference = common::reference_json(
        Command::new(torch_py)
            .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("benches/torch_forward.py"))
            .arg(dir.join("model.safetensors"))
            .arg(&job_path)
            .args([threads.to_string(), "5".into()]),
    );
    match reference {
        Some(v) => {
            let theirs = v["seconds"].as_f64().unwrap();
            println!("  PyTorch CPU, same weights     {theirs:.3} s (same run)");
            println!(
                "  ratio                         {:.2}x PyTorch's speed",
                theirs / ours
            );
            println!(
                "  largest output difference     {:.1e}",
                v["max_abs_diff"].as_f64().unwrap()
            );
        }
        None => println!("  PyTorch unavailable: `make bench` installs it into .venv-bench"),
    }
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
