//! Fine-tuning throughput (`fdls finetune`, argmin L-BFGS) on ICT sh050 for
//! 10 mouth channels matched on the 23 lip markers, against scipy's
//! L-BFGS-B on the same per-frame problems, measured in the same run.
//! `make bench` (or `cargo bench --bench finetune` with .venv set up).

use std::time::Instant;

use fdls::base::names::NamePatterns;
use fdls::provenance::Stage;
use fdls::solve::finetune::{finetune, FinetuneSpec};
use fdls::solve::matching::MatchingSolver;
use fdls::solve::shot::{self, ShotInputs, ShotOptions};

mod common;

const CHANNELS: &str = "mouthSmile_L,mouthSmile_R,mouthFrown_L,mouthFrown_R,mouthStretch_L,mouthStretch_R,mouthPucker,mouthFunnel,mouthRollLower,mouthRollUpper";

fn main() {
    let Some(ict) = common::ict("finetune") else {
        return;
    };
    let inputs = ShotInputs {
        puppet: ict.join("puppet.usdc"),
        markers: ict.join("markers_neutral.usda"),
        shot: ict.join("shots/sh050/markers.usda"),
    };
    let opts = ShotOptions {
        neutral_frame: Some(1224.0),
        ..Default::default()
    };
    let prep = shot::prepare(&inputs, &opts, Stage::Read).unwrap();
    let names = prep.puppet.channel_names();
    let channels = NamePatterns::parse(CHANNELS)
        .select(&names, "channel")
        .unwrap();
    let markers = NamePatterns::parse("lip*")
        .select(&prep.markers.names, "marker")
        .unwrap();
    // The start: the matching solve with the chosen channels knocked off by up
    // to ±0.15, as a network's raw solve would be.
    let solver = MatchingSolver::new(&prep.marker_puppet);
    let start: Vec<Vec<f64>> = solver
        .solve_track(&prep.track, None)
        .iter()
        .enumerate()
        .map(|(f, s)| {
            let mut w = s.weights.clone();
            for (k, &c) in channels.iter().enumerate() {
                let jolt = 0.15 * (((f * 7 + k * 13) % 11) as f64 / 5.0 - 1.0);
                w[c] = (w[c] + jolt).clamp(0.0, 1.0);
            }
            w
        })
        .collect();
    let spec = FinetuneSpec {
        channels: channels.clone(),
        markers: markers.clone(),
        smoothness: 0.0,
        max_iters: 100,
    };
    let mm = prep.mm_per_unit();
    let n = start.len();
    let mut best = f64::INFINITY;
    let mut outcome = None;
    for _ in 0..10 {
        let t = Instant::now();
        let o = finetune(&prep.marker_puppet, &prep.track.x, &start, &spec, mm).unwrap();
        best = best.min(t.elapsed().as_secs_f64());
        outcome = Some(o);
    }
    let o = outcome.unwrap();
    let ours = n as f64 / best;
    let mean = |v: &[Option<f64>]| v.iter().flatten().sum::<f64>() / v.len() as f64;
    println!(
        "fdls finetune, ICT sh050 ({n} frames, {} channels, {} lip markers, {} threads):",
        channels.len(),
        markers.len(),
        rayon::current_num_threads()
    );
    println!(
        "  L-BFGS (argmin)   {:>10.0} frames/s  ({:.2} ms per shot); lip RMSE {:.3} -> {:.3} mm",
        ours,
        best * 1e3,
        mean(&o.rmse_before_mm),
        mean(&o.rmse_after_mm)
    );
    let single = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let t = Instant::now();
    single.install(|| finetune(&prep.marker_puppet, &prep.track.x, &start, &spec, mm).unwrap());
    let one = n as f64 / t.elapsed().as_secs_f64();
    println!("  one thread        {one:>10.0} frames/s");

    // The same problems for scipy: per frame, the chosen markers' rows of the
    // basis restricted to the chosen channels, and the target with the frozen
    // channels' contribution removed.
    let basis = prep.marker_puppet.linear_basis();
    let frames: Vec<serde_json::Value> = prep
        .track
        .x
        .iter()
        .zip(&start)
        .map(|(row, w)| {
            let mut frozen = w.clone();
            for &c in &channels {
                frozen[c] = 0.0;
            }
            let g = prep.marker_puppet.evaluate(&frozen);
            let (mut a, mut y) = (Vec::new(), Vec::new());
            for &m in &markers {
                if let Some(p) = row[m] {
                    for k in 0..3 {
                        a.push(channels.iter().map(|&c| basis[(3 * m + k, c)] * mm).collect::<Vec<_>>());
                        y.push((p[k] - g[m][k]) * mm);
                    }
                }
            }
            serde_json::json!({"a": a, "y": y, "x0": channels.iter().map(|&c| w[c]).collect::<Vec<_>>()})
        })
        .collect();
    let ours_x: Vec<Vec<f64>> = o
        .weights
        .iter()
        .map(|w| channels.iter().map(|&c| w[c]).collect())
        .collect();
    let tmp = tempfile::tempdir().unwrap();
    let problem = tmp.path().join("finetune.json");
    std::fs::write(
        &problem,
        serde_json::to_string(&serde_json::json!({"frames": frames, "ours": ours_x})).unwrap(),
    )
    .unwrap();
    let reference = common::usdref_json(&["scipy-lbfgsb-bench", problem.to_str().unwrap(), "3"]);
    match reference {
        Some(v) => {
            let theirs = v["fps"].as_f64().unwrap();
            println!("  scipy L-BFGS-B    {theirs:>10.0} frames/s (same problems, same machine)");
            println!("  ratio             {:>10.1}x scipy", ours / theirs);
            println!(
                "  objective         fdls ends within {:.2e} mm² of scipy on average (worst frame {:+.2e})",
                v["mean_gap"].as_f64().unwrap(),
                v["worst_gap"].as_f64().unwrap()
            );
        }
        None => println!("  scipy reference unavailable (run `make bench` to set up .venv)"),
    }
}
