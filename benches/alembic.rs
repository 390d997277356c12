//! Alembic marker-track read throughput: a 100,000-frame × 150-marker Points
//! archive written by the real Alembic library (cached under
//! target/bench-data), read into a marker track by fdls. Prints MB/s.

use std::path::Path;
use std::process::Command;

use std::time::Instant;

mod common;

fn main() {
    let (frames, markers) = (100_000, 150);
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/bench-data");
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join(format!("points_{frames}x{markers}.abc"));
    if !file.exists() {
        eprintln!(
            "writing {} with PyAlembic (once; about a minute)...",
            file.display()
        );
        let tmp = dir.join("points.abc.tmp");
        let st = Command::new(common::python())
            .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/reference/abcref.py"))
            .args([
                "bench-points",
                tmp.to_str().unwrap(),
                &frames.to_string(),
                &markers.to_string(),
            ])
            .status();
        if !st.map(|s| s.success()).unwrap_or(false) {
            eprintln!(
                "bench alembic: PyAlembic unavailable (run `make bench`), nothing to measure"
            );
            return;
        }
        std::fs::rename(&tmp, &file).unwrap();
    }
    let size = std::fs::metadata(&file).unwrap().len() as f64;
    let mut best = f64::INFINITY;
    let mut n = 0;
    for _ in 0..3 {
        let t = Instant::now();
        let track = fdls::capture::read_track(&file).unwrap();
        best = best.min(t.elapsed().as_secs_f64());
        n = track.frames.len();
        assert_eq!(track.names.len(), markers);
    }
    println!(
        "fdls Alembic read, Points {n} frames x {markers} markers ({:.0} MB):",
        size / 1e6
    );
    println!(
        "  read into a marker track  {:.3} s  = {:.0} MB/s  ({:.0} frames/s)",
        best,
        size / 1e6 / best,
        n as f64 / best
    );
}
