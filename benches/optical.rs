//! Optical capture: C3D read throughput on a 50,000-frame × 150-marker float
//! file written by ezc3d (cached under target/bench-data), against ezc3d
//! reading the same file in the same run; and rigid head stabilisation
//! frames/s on sh070 (the ICT world-space capture) repeated to 20,000 frames,
//! or on the built-in sample without the ICT data.

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use fdls::capture::AlignedTrack;
use fdls::solve::shot::{read_shot, ShotInputs, ShotOptions, Stabilise};
use fdls::solve::stabilise::HeadStabiliser;

mod common;

fn c3dref(args: &[&str]) -> Option<String> {
    let out = Command::new(common::python())
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/reference/c3dref.py"))
        .args(args)
        .output()
        .ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).into_owned())
}

fn read_bench() {
    let (frames, markers) = (50_000, 150);
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/bench-data");
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join(format!("points_{frames}x{markers}.c3d"));
    if !file.exists() {
        eprintln!("writing {} with ezc3d (once)...", file.display());
        let tmp = dir.join("points.c3d.tmp.c3d");
        let made = c3dref(&[
            "bench-c3d",
            tmp.to_str().unwrap(),
            &frames.to_string(),
            &markers.to_string(),
        ]);
        if made.is_none() {
            eprintln!("bench optical: ezc3d unavailable (run `make bench`), no C3D read figures");
            return;
        }
        std::fs::rename(&tmp, &file).unwrap();
    }
    let size = std::fs::metadata(&file).unwrap().len() as f64 / 1e6;
    let best = |f: &dyn Fn()| {
        (0..3)
            .map(|_| {
                let t = Instant::now();
                f();
                t.elapsed().as_secs_f64()
            })
            .fold(f64::INFINITY, f64::min)
    };
    let parse = best(&|| {
        let p = fdls::capture::c3d::read_file(&file).unwrap();
        assert_eq!(p.labels.len(), markers);
    });
    let track = best(&|| {
        let t = fdls::capture::read_track(&file).unwrap();
        assert_eq!(t.frames.len(), frames);
    });
    println!("C3D read, {frames} frames x {markers} markers ({size:.0} MB, float):");
    println!(
        "  fdls parse            {parse:.3} s = {:.0} MB/s",
        size / parse
    );
    println!(
        "  fdls marker track     {track:.3} s = {:.0} MB/s (with its sha256 for provenance)",
        size / track
    );
    let ez = c3dref(&["read-time", file.to_str().unwrap()])
        .and_then(|o| serde_json::from_str::<serde_json::Value>(o.trim()).ok())
        .and_then(|v| v["ezc3d_s"].as_f64());
    if let Some(ez) = ez {
        println!(
            "  ezc3d (Python)        {ez:.3} s = {:.0} MB/s; fdls parse is {:.1}x ezc3d",
            size / ez,
            ez / parse
        );
    }
}

fn stabilise_bench() {
    let (inputs, name) = match common::ict("optical") {
        Some(ict) => (
            ShotInputs {
                puppet: ict.join("puppet.usdc"),
                markers: ict.join("markers_neutral.usda"),
                shot: ict.join("shots/sh070/markers.c3d"),
            },
            "sh070",
        ),
        None => return,
    };
    let opts = ShotOptions::default();
    let prep = read_shot(&inputs, &opts, fdls::provenance::Stage::Read).unwrap();
    let s = HeadStabiliser::new(
        &prep.marker_puppet,
        &prep.markers.names,
        Stabilise::default().rigid_markers.as_ref(),
        prep.mm_per_unit(),
    )
    .unwrap();
    let reps = 20_000 / prep.track.frames.len() + 1;
    let long = AlignedTrack {
        frames: (0..reps * prep.track.frames.len())
            .map(|f| f as f64)
            .collect(),
        x: (0..reps)
            .flat_map(|_| prep.track.x.iter().cloned())
            .collect(),
    };
    let n = long.frames.len();
    let fps = prep.meta.time_codes_per_second;
    let t = Instant::now();
    let motion = s.fit(&prep.marker_puppet, &long, fps);
    let fit = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let w = vec![vec![0.0; prep.marker_puppet.channels.len()]; n];
    let _ = s.refit(&prep.marker_puppet, &long, &w, fps);
    let refit = t.elapsed().as_secs_f64();
    assert_eq!(motion.len(), n);
    println!(
        "Head stabilisation, {name} repeated to {n} frames, {} rigid markers ({} threads):",
        s.rigid.len(),
        rayon::current_num_threads()
    );
    println!(
        "  fit onto the neutral    {fit:.3} s = {:.0} frames/s",
        n as f64 / fit
    );
    println!(
        "  refit onto solved poses {refit:.3} s = {:.0} frames/s (evaluating the puppet's markers)",
        n as f64 / refit
    );
}

fn main() {
    read_bench();
    stabilise_bench();
}
