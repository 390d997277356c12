//! Rust helpers of the integration tests: run the real `fdls` binary (and
//! read its `--json` outcome), run a Python reference script of
//! `tests/reference/` (usd-core, scipy, PyAlembic, PyYAML, ezc3d, py-c3d),
//! find the ICT data.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub fn fdls(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_fdls"))
        .args(args)
        .output()
        .expect("run fdls")
}

/// Runs fdls in the folder `cwd` and asserts success, returning (stdout, stderr).
pub fn fdls_ok_in(cwd: &Path, args: &[&str]) -> (String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_fdls"))
        .current_dir(cwd)
        .args(args)
        .output()
        .expect("run fdls");
    assert!(
        out.status.success(),
        "fdls {:?} in {} failed:\n{}",
        args,
        cwd.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Runs fdls and asserts success, returning stdout.
pub fn fdls_ok(args: &[&str]) -> String {
    fdls_ok_with_env(&[], args)
}

/// [`fdls_ok`] with these environment variables set.
pub fn fdls_ok_with_env(vars: &[(&str, &str)], args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_fdls"))
        .envs(vars.iter().copied())
        .args(args)
        .output()
        .expect("run fdls");
    assert!(
        out.status.success(),
        "fdls {:?} failed:\n{}",
        args,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Runs fdls and asserts a clean failure: non-zero exit, an `fdls: error:`
/// line mentioning every `needles` entry, and no panic.
pub fn fdls_fails(args: &[&str], needles: &[&str]) -> String {
    let out = fdls(args);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        !out.status.success(),
        "fdls {:?} should have failed; stderr:\n{err}",
        args
    );
    assert!(!err.contains("panicked"), "fdls panicked:\n{err}");
    assert!(err.contains("error:"), "no error line:\n{err}");
    for n in needles {
        assert!(err.contains(n), "error should mention {n:?}:\n{err}");
    }
    err
}

/// The Python with usd-core and scipy (set up by `make test`).
pub fn python() -> PathBuf {
    if let Ok(p) = std::env::var("FDLS_PYTHON") {
        return PathBuf::from(p);
    }
    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python");
    assert!(
        venv.exists(),
        "no reference Python: run the tests with `make test`, which sets up .venv with usd-core"
    );
    venv
}

/// Runs a reference script of tests/reference with the venv's Python; asserts
/// success and returns stdout.
fn reference(script: &str, args: &[&str]) -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/reference")
        .join(script);
    let out = Command::new(python())
        .arg(path)
        .args(args)
        .output()
        .expect("run python");
    assert!(
        out.status.success(),
        "{script} {:?} failed:\n{}{}",
        args,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Runs tests/reference/usdref.py (usd-core, scipy).
pub fn usdref(args: &[&str]) -> String {
    reference("usdref.py", args)
}

/// Runs tests/reference/qpref.py (cvxpy, Clarabel) and returns its JSON.
pub fn qpref(args: &[&str]) -> serde_json::Value {
    json(&reference("qpref.py", args))
}

/// A tool installed in the reference venv (e.g. `openjd`, from openjd-cli).
pub fn venv_tool(name: &str) -> PathBuf {
    let p = python().parent().unwrap().join(name);
    assert!(
        p.exists(),
        "{}: not installed: run the tests with `make test`",
        p.display()
    );
    p
}

/// Runs tests/reference/c3dref.py (ezc3d, py-c3d, usd-core); returns stdout.
pub fn c3dref(args: &[&str]) -> String {
    reference("c3dref.py", args)
}

/// Writes the bad-input corpus (tests/reference/corpus.py) into `out`.
pub fn reference_corpus(sample: &Path, fixtures: &Path, out: &Path, model: &Path) -> String {
    reference("corpus.py", &[s(sample), s(fixtures), s(out), s(model)])
}

/// Runs tests/reference/abcref.py (PyAlembic) and returns its stdout.
pub fn abcref(args: &[&str]) -> String {
    reference("abcref.py", args)
}

/// Runs tests/reference/viewerref.py: drives the QC page in `report` in
/// headless Chromium and returns what it saw.
pub fn viewerref(report: &Path, shots: &Path) -> serde_json::Value {
    json(&reference("viewerref.py", &[s(report), s(shots)]))
}

/// Decodes a PNG: (width, height, RGBA bytes).
pub fn read_png(path: &Path) -> (u32, u32, Vec<u8>) {
    let file = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut dec = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .unwrap_or_else(|e| panic!("{}: not a PNG: {e}", path.display()));
    let mut buf = vec![0; dec.output_buffer_size().unwrap()];
    let info = dec.next_frame(&mut buf).unwrap();
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

/// The sample in `d` (written by [`sample`]) moved by a known rigid head
/// motion into world space: `d/world.c3d` (mm, Z up) and `d/world.trc` (mm, Y up).
pub fn world_capture(d: &Path) {
    c3dref(&[
        "world",
        s(&d.join("shot/markers.usda")),
        s(&d.join("markers_neutral.usda")),
        s(&d.join("world.c3d")),
        s(&d.join("world.trc")),
    ]);
}

/// Runs tests/reference/farmref.py (PyYAML, XML DOM) and returns its JSON.
pub fn farmref(args: &[&str]) -> serde_json::Value {
    json(&reference("farmref.py", args))
}

/// ../shared/ict-face, which CI lays beside the checkout. Tests that call
/// this carry `#[cfg_attr(not(ict_data), ignore = "needs ../shared/ict-face")]`
/// (build.rs sets `ict_data` when the data is there), so without it they
/// show as ignored, never as passed.
pub fn ict() -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/ict-face");
    assert!(
        p.join("puppet.usdc").exists(),
        "{}: the ICT data is missing (build.rs found it: rebuild after removing it)",
        p.display()
    );
    p
}

pub fn tmp() -> tempfile::TempDir {
    tempfile::tempdir().expect("tempdir")
}

pub fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Writes the built-in sample into `dir`.
pub fn sample(dir: &Path) {
    fdls_ok(&["sample", "--out", s(dir)]);
}

pub fn json(text: &str) -> serde_json::Value {
    serde_json::from_str(text.trim()).unwrap_or_else(|e| panic!("bad JSON ({e}): {text}"))
}

/// `fdls compare --json` of a solve layer against a truth layer.
/// Adds a neutral anchor at `frame` to the anchor layer `layer` (`fdls anchor add --neutral`).
pub fn add_neutral_anchor(layer: &Path, frame: &str) -> String {
    fdls_ok(&[
        "anchor",
        "add",
        "--anchors",
        s(layer),
        "--frame",
        frame,
        "--neutral",
    ])
}

pub fn compare(solve: &Path, truth: &Path) -> serde_json::Value {
    json(&fdls_ok(&[
        "compare",
        "--solve",
        s(solve),
        "--truth",
        s(truth),
        "--json",
    ]))
}

/// Trains a model on the sample in `d` (written by [`sample`]) into `d/out`.
pub fn train_sample_seeded(d: &Path, out: &str, seed: &str) -> std::path::PathBuf {
    let m = d.join(out);
    fdls_ok(&[
        "train",
        "--puppet",
        s(&d.join("puppet.usda")),
        "--markers",
        s(&d.join("markers_neutral.usda")),
        "--rom",
        s(&d.join("rom.usda")),
        "--seed",
        seed,
        "--out",
        s(&m),
    ]);
    m
}

/// The matching solve of the sample in `d` (written by [`sample`]) with
/// `align` (e.g. `["--neutral-frame", "1001"]`); returns stderr.
pub fn sample_qp_solve(d: &Path, align: &[&str], out: &Path) -> String {
    let (puppet, neutral, shot) = (
        d.join("puppet.usda"),
        d.join("markers_neutral.usda"),
        d.join("shot/markers.usda"),
    );
    let mut args = vec![
        "solve",
        "--puppet",
        s(&puppet),
        "--markers",
        s(&neutral),
        "--shot",
        s(&shot),
        "--out",
        s(out),
    ];
    args.extend_from_slice(align);
    let o = fdls(&args);
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "sample solve failed:\n{err}");
    err
}

/// The matching solve of an ICT shot aligned on `frame`: its `--json` outcome.
pub fn ict_qp_solve(ict: &Path, shot_file: &str, frame: &str, out: &Path) -> serde_json::Value {
    let o = fdls(&[
        "--json",
        "solve",
        "--puppet",
        s(&ict.join("puppet.usdc")),
        "--markers",
        s(&ict.join("markers_neutral.usda")),
        "--shot",
        s(&ict.join(format!("shots/{shot_file}"))),
        "--neutral-frame",
        frame,
        "--out",
        s(out),
    ]);
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "solve {shot_file} failed:\n{err}");
    json(&String::from_utf8_lossy(&o.stdout))
}

/// Runs fdls with `--json` and returns its outcome (asserting success).
pub fn fdls_json(args: &[&str]) -> serde_json::Value {
    let mut all = vec!["--json"];
    all.extend_from_slice(args);
    json(&fdls_ok(&all))
}

/// `fdls solve` of `shot` with the model `m`, aligned on `frame`, writing
/// `out`, with `flags`.
pub fn learned_solve_args<'a>(
    m: &'a Path,
    shot: &'a Path,
    frame: &'a str,
    out: &'a Path,
    flags: &[&'a str],
) -> Vec<&'a str> {
    let mut args = vec![
        "solve",
        "--model",
        s(m),
        "--shot",
        s(shot),
        "--neutral-frame",
        frame,
        "--out",
        s(out),
    ];
    args.extend_from_slice(flags);
    args
}
