//! Bad input gets a clear error naming the file and the problem, never a panic.

mod common;
use common::*;
use std::path::Path;

fn solve_args<'a>(
    puppet: &'a Path,
    markers: &'a Path,
    shot: &'a Path,
    out: &'a Path,
) -> Vec<&'a str> {
    vec![
        "solve",
        "--puppet",
        s(puppet),
        "--markers",
        s(markers),
        "--shot",
        s(shot),
        "--out",
        s(out),
    ]
}

#[test]
fn puppet_problems() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let (m, sh, out) = (
        d.join("markers_neutral.usda"),
        d.join("shot/markers.usda"),
        d.join("o.usda"),
    );
    // Not a puppet at all: no SkelRoot.
    let noroot = d.join("noroot.usda");
    usdref(&["bad-puppet", s(&noroot), "noroot"]);
    fdls_fails(
        &solve_args(&noroot, &m, &sh, &out),
        &["noroot.usda", "no SkelRoot"],
    );
    // A mesh with no blend shapes.
    let noshapes = d.join("noshapes.usda");
    usdref(&["bad-puppet", s(&noshapes), "noshapes"]);
    fdls_fails(
        &solve_args(&noshapes, &m, &sh, &out),
        &["noshapes.usda", "no mesh under /Face has blend shapes"],
    );
    // Missing file.
    fdls_fails(
        &solve_args(&d.join("nope.usda"), &m, &sh, &out),
        &["nope.usda", "no such file"],
    );
    // A truncated binary layer.
    let Some(ict) = ict() else { return };
    let bytes = std::fs::read(ict.join("puppet.usdc")).unwrap();
    for cut in [bytes.len() / 2, 100, 20] {
        let t = d.join("truncated.usdc");
        std::fs::write(&t, &bytes[..cut]).unwrap();
        fdls_fails(&solve_args(&t, &m, &sh, &out), &["truncated.usdc"]);
    }
    let empty = d.join("empty.usdc");
    std::fs::write(&empty, b"").unwrap();
    fdls_fails(&solve_args(&empty, &m, &sh, &out), &["empty.usdc", "empty"]);
    assert!(!out.exists(), "no output may be written on failure");
}

#[test]
fn shot_problems() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let (p, m, out) = (
        d.join("puppet.usda"),
        d.join("markers_neutral.usda"),
        d.join("o.usda"),
    );
    let src = d.join("shot/markers.usda");
    let renamed = d.join("renamed.usda");
    usdref(&["transform-shot", s(&src), s(&renamed), "rename"]);
    fdls_fails(
        &solve_args(&p, &m, &renamed, &out),
        &[
            "renamed.usda",
            "notAMarker",
            "not in the neutral marker set",
        ],
    );
    // ... unless the user asks to skip them.
    let mut a = solve_args(&p, &m, &renamed, &out);
    a.push("--ignore-unknown-markers");
    fdls_ok(&a);
    std::fs::remove_file(&out).unwrap();
    let nan = d.join("nan.usda");
    usdref(&["transform-shot", s(&src), s(&nan), "nan"]);
    fdls_fails(&solve_args(&p, &m, &nan, &out), &["nan.usda", "non-finite"]);
    let empty = d.join("emptyshot.usda");
    usdref(&["transform-shot", s(&src), s(&empty), "empty"]);
    fdls_fails(
        &solve_args(&p, &m, &empty, &out),
        &["emptyshot.usda", "empty"],
    );
    let mut a = solve_args(&p, &m, &src, &out);
    a.extend(["--frames", "1100-1300"]);
    fdls_fails(&a, &["markers.usda", "1100-1300", "1001-1120"]);
    let mut a = solve_args(&p, &m, &src, &out);
    a.extend(["--frames", "10-5"]);
    fdls_fails(&a, &["runs backwards"]);
    let mut a = solve_args(&p, &m, &src, &out);
    a.extend(["--neutral-frame", "5000"]);
    fdls_fails(&a, &["anchor frame 5000 is not in the shot"]);
    // Markers from another puppet entirely (the shot passed as neutral markers).
    fdls_fails(
        &solve_args(&p, &src, &src, &out),
        &["markers.usda", "no (static) points"],
    );
    assert!(!out.exists(), "no output may be written on failure");
}

#[test]
fn output_problems() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let (p, m, sh) = (
        d.join("puppet.usda"),
        d.join("markers_neutral.usda"),
        d.join("shot/markers.usda"),
    );
    // An artist's file at --out is never replaced.
    let theirs = d.join("artist.usda");
    std::fs::write(&theirs, "#usda 1.0\nover \"Face\" {}\n").unwrap();
    fdls_fails(
        &solve_args(&p, &m, &sh, &theirs),
        &["artist.usda", "not written by fdls"],
    );
    assert_eq!(
        std::fs::read_to_string(&theirs).unwrap(),
        "#usda 1.0\nover \"Face\" {}\n"
    );
    // An fdls layer is replaced (a re-solve), atomically: no temp files remain.
    let ours = d.join("ours.usda");
    fdls_ok(&solve_args(&p, &m, &sh, &ours));
    fdls_ok(&solve_args(&p, &m, &sh, &ours));
    let leftovers: Vec<_> = std::fs::read_dir(d)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().ends_with(".tmp"))
        .collect();
    assert!(leftovers.is_empty());
    fdls_fails(
        &solve_args(&p, &m, &sh, &d.join("o.txt")),
        &["o.txt", ".usda"],
    );
}
