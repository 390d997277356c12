//! Repeats the default learned solve of one shot, for a profiler
//! (`cargo run --release --example solve_profile -- MODEL PUPPET MARKERS SHOT NEUTRAL [N]`).
//! `FDLS_PROFILE_VERBOSE=1` also prints each solve's time and stage lines (`-v`).
use std::path::PathBuf;

use anyhow::{bail, Context, Result};

fn main() -> Result<()> {
    fdls::net::device::fix_cpu_thread_count();
    let verbose = std::env::var_os("FDLS_PROFILE_VERBOSE").is_some();
    if verbose {
        fdls::base::logging::init_logging(true, false);
    }
    let a: Vec<String> = std::env::args().collect();
    if !(6..=7).contains(&a.len()) {
        bail!("usage: solve_profile MODEL PUPPET MARKERS SHOT NEUTRAL_FRAME [REPEATS]");
    }
    let model_dir = PathBuf::from(&a[1]);
    let model = fdls::net::Model::load(&model_dir)?;
    let neutral: f64 = a[5]
        .parse()
        .with_context(|| format!("NEUTRAL_FRAME {:?} is not a frame number", a[5]))?;
    let n: usize = match a.get(6) {
        Some(s) => s
            .parse()
            .ok()
            .filter(|&n| n > 0)
            .with_context(|| format!("REPEATS {s:?} is not a positive number"))?,
        None => 20,
    };
    let solve = fdls::pipeline::solve::SolveRequest {
        inputs: fdls::solve::shot::ShotInputs {
            puppet: PathBuf::from(&a[2]),
            markers: PathBuf::from(&a[3]),
            shot: PathBuf::from(&a[4]),
        },
        opts: fdls::solve::shot::ShotOptions {
            neutral_frame: Some(neutral),
            ..Default::default()
        },
        method: fdls::pipeline::solve::SolveMethod::Learned {
            model: model_dir.clone(),
            jaw: None,
            jaw_only: false,
            refinement: Default::default(),
            device: Default::default(),
        },
        // The solve is timed in memory: nothing is written.
        out: std::env::temp_dir().join("fdls-solve-profile-unused.usda"),
        stage: None,
        export_problem: None,
    };
    let mut t = Vec::new();
    for _ in 0..n {
        let s = fdls::pipeline::solve::solve_learned(&solve, &model)?;
        t.push(s.solve_time.as_secs_f64());
        if verbose {
            eprintln!("solve {:.1} ms", s.solve_time.as_secs_f64() * 1e3);
        }
    }
    t.sort_by(f64::total_cmp);
    println!("best {:.1} ms, median {:.1} ms", t[0] * 1e3, t[n / 2] * 1e3);
    Ok(())
}
