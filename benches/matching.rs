//! Matching-solve throughput on ICT sh010 against scipy's BVLS on the same
//! per-frame problems, measured in the same run. `make bench` (or
//! `cargo bench --bench matching` with .venv set up) prints the figures.

use std::time::Instant;

use fdls::pipeline::solve::{solve_shot, SolveMethod, SolveRequest};
use fdls::provenance::Stage;
use fdls::solve::matching::MatchingSolver;
use fdls::solve::shot::{self, ShotInputs, ShotOptions};

mod common;

fn main() {
    let Some(ict) = common::ict("matching") else {
        return;
    };
    let inputs = ShotInputs {
        puppet: ict.join("puppet.usdc"),
        markers: ict.join("markers_neutral.usda"),
        shot: ict.join("shots/sh010/markers.usda"),
    };
    let tmp = tempfile::tempdir().unwrap();
    let problem = tmp.path().join("problem.json");
    let opts = ShotOptions {
        neutral_frame: Some(1001.0),
        ..Default::default()
    };
    let mut req = SolveRequest {
        inputs: inputs.clone(),
        opts: opts.clone(),
        method: SolveMethod::qp(),
        out: tmp.path().join("unused.usda"),
        stage: None,
        export_problem: None,
    };

    // End to end: read puppet, markers, shot; attach; align; solve.
    let t = Instant::now();
    let solved = solve_shot(&req).unwrap();
    let end_to_end = t.elapsed().as_secs_f64();
    let n = solved.frames.len();
    // The same problems, exported for scipy.
    req.export_problem = Some(problem.clone());
    solve_shot(&req).unwrap();

    // Solve only, best of several runs over the prepared shot.
    let prep = shot::prepare(&inputs, &opts, Stage::Read).unwrap();
    let solver = MatchingSolver::new(&prep.marker_puppet);
    let mut best = f64::INFINITY;
    for _ in 0..20 {
        let t = Instant::now();
        let r = solver.solve_track(&prep.track, None);
        best = best.min(t.elapsed().as_secs_f64());
        assert_eq!(r.len(), n);
    }
    let ours = n as f64 / best;
    println!(
        "fdls matching solve, ICT sh010 ({n} frames, 93 markers, 53 channels, {} threads):",
        rayon::current_num_threads()
    );
    println!(
        "  solve only        {:>10.0} frames/s  ({:.2} ms per shot)",
        ours,
        best * 1e3
    );
    println!(
        "  end to end        {:>10.0} frames/s  ({:.0} ms incl. reading USD)",
        n as f64 / end_to_end,
        end_to_end * 1e3
    );

    let reference = common::usdref_json(&["scipy-bench", problem.to_str().unwrap(), "3"]);
    match reference {
        Some(v) => {
            let theirs = v["fps"].as_f64().unwrap();
            println!("  scipy lsq_linear(method=\"bvls\") {:>10.0} frames/s (same problems, same machine)", theirs);
            println!("  ratio             {:>10.1}x scipy", ours / theirs);
        }
        None => println!("  scipy reference unavailable (run `make bench` to set up .venv)"),
    }
}
