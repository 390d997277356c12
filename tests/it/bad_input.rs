//! Bad input gets a clear error naming the file and the problem, never a panic.

use crate::util::*;
use std::path::{Path, PathBuf};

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
    // A truncated binary layer (the sample's puppet, written as usdc by usd-core).
    let usdc = d.join("puppet.usdc");
    usdref(&["to-usdc", s(&d.join("puppet.usda")), s(&usdc)]);
    let bytes = std::fs::read(&usdc).unwrap();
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
    // ... but `track info` shows the track, and says what is wrong with it.
    let info = fdls_ok(&["track", "info", "--shot", s(&nan)]);
    assert!(
        info.contains("frames      120") && info.contains("PROBLEM") && info.contains("non-finite"),
        "{info}"
    );
    let huge = d.join("huge.usda");
    usdref(&["transform-shot", s(&src), s(&huge), "huge"]);
    fdls_fails(
        &solve_args(&p, &m, &huge, &out),
        &["huge.usda", "over 1 km", "wrong units"],
    );
    let dup = d.join("dupname.usda");
    usdref(&["transform-shot", s(&src), s(&dup), "dupname"]);
    fdls_fails(
        &solve_args(&p, &m, &dup, &out),
        &["dupname.usda", "appears twice", "a name of its own"],
    );
    // An Alembic track with two markers of one name, from PyAlembic.
    abcref(&["write", s(d)]);
    fdls_fails(
        &["track", "dump", "--shot", s(&d.join("duplicate_names.abc"))],
        &["duplicate_names.abc", "\"lipL_01\" appears twice"],
    );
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
fn coverage_refuses_bad_layouts_naming_the_file_or_flag() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let (p, m) = (d.join("puppet.usda"), d.join("markers_neutral.usda"));
    let args = |extra: &[&'static str]| -> Vec<String> {
        let mut v: Vec<String> = ["rig", "coverage", "--puppet", s(&p), "--markers", s(&m)]
            .iter()
            .map(|a| a.to_string())
            .collect();
        v.extend(extra.iter().map(|a| a.to_string()));
        v
    };
    let run = |extra: &[&'static str], needles: &[&str]| {
        let a = args(extra);
        let a: Vec<&str> = a.iter().map(String::as_str).collect();
        fdls_fails(&a, needles);
    };
    run(
        &["--exclude-markers", "lipX*"],
        &[
            "--exclude-markers",
            "markers_neutral.usda",
            "\"lipX*\" matches none",
        ],
    );
    run(
        &["--exclude-markers", "*"],
        &["leaves none", "markers_neutral.usda"],
    );
    run(&["--marker-error-mm", "0"], &["--marker-error-mm"]);
    run(&["--marker-error-mm", "NaN"], &["--marker-error-mm"]);
    fdls_fails(
        &[
            "rig",
            "coverage",
            "--puppet",
            s(&p),
            "--markers",
            s(&d.join("nope.usda")),
        ],
        &["nope.usda"],
    );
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

#[test]
fn artist_loop_commands_refuse_bad_input_naming_the_file() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let (p, m, sh) = (
        d.join("puppet.usda"),
        d.join("markers_neutral.usda"),
        d.join("shot/markers.usda"),
    );
    let solve = d.join("solve.usda");
    sample_qp_solve(d, &["--neutral-frame", "1001"], &solve);
    let rig = ["--puppet", s(&p), "--markers", s(&m), "--shot", s(&sh)];
    let (qc, theirs, ft_out, anchors) = (
        d.join("qc"),
        d.join("theirs"),
        d.join("ft.usda"),
        d.join("a.usda"),
    );
    let (r_out, m_out, empty) = (d.join("r.usda"), d.join("m.usda"), d.join("empty"));
    // A puppet is not a weight layer.
    let report = [&["report"][..], &rig, &["--solve", s(&p), "--out", s(&qc)]].concat();
    fdls_fails(&report, &["puppet.usda", "has no time samples"]);
    // A report folder holding someone else's index.html is not overwritten.
    std::fs::create_dir_all(d.join("theirs")).unwrap();
    std::fs::write(d.join("theirs/index.html"), "<p>mine</p>").unwrap();
    let report = [
        &["report"][..],
        &rig,
        &["--solve", s(&solve), "--out", s(&theirs)],
    ]
    .concat();
    fdls_fails(&report, &["index.html", "refusing to overwrite"]);
    // Fine-tuning: bad smoothness, frames the solve lacks.
    let ft_base: Vec<&str> = [
        &["finetune"][..],
        &rig,
        &["--solve", s(&solve), "--out", s(&ft_out)],
    ]
    .concat();
    let ft = |extra: &[&'static str]| -> Vec<&str> {
        let mut v = ft_base.clone();
        v.extend_from_slice(extra);
        v
    };
    fdls_fails(&ft(&["--smoothness=-1"]), &["--smoothness must be"]);
    fdls_fails(
        &ft(&["--frames", "1100-1130"]),
        &["solve.usda", "no sample at frame 1121"],
    );
    fdls_fails(&ft(&["--marker-set", "lip_*"]), &["lip_*", "matches none"]);
    // Anchors: a malformed weight list.
    fdls_fails(
        &[
            "anchor",
            "add",
            "--anchors",
            s(&anchors),
            "--frame",
            "1001",
            "--set",
            "jawOpen=abc",
        ],
        &["jawOpen=abc", "not a number"],
    );
    assert!(!d.join("a.usda").exists());
    // Retargeting: a map that is not TOML, or has an unknown key.
    let map = d.join("map.toml");
    std::fs::write(&map, "[[map]\nfrom = 1").unwrap();
    let rt = [
        "retarget",
        "--solve",
        s(&solve),
        "--map",
        s(&map),
        "--to",
        s(&p),
        "--out",
        s(&r_out),
    ];
    fdls_fails(&rt, &["map.toml", "not a channel map"]);
    std::fs::write(
        &map,
        "[[map]]\nfrom = \"jawOpen\"\nto = \"jawOpen\"\nscale = 2\n",
    )
    .unwrap();
    fdls_fails(&rt, &["map.toml", "scale"]);
    // Merging nothing.
    std::fs::create_dir_all(d.join("empty")).unwrap();
    fdls_fails(
        &["merge", "--out", s(&m_out), s(&empty)],
        &["no chunk layers"],
    );
}

#[test]
fn bad_priors_are_refused_with_the_file_or_flag_named() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let base = |extra: &[&str]| -> Vec<String> {
        let mut v: Vec<String> = [
            "solve",
            "--method",
            "qp",
            "--puppet",
            s(&d.join("puppet.usda")),
            "--markers",
            s(&d.join("markers_neutral.usda")),
            "--shot",
            s(&d.join("shot/markers.usda")),
            "--out",
            s(&d.join("o.usda")),
        ]
        .iter()
        .map(|a| a.to_string())
        .collect();
        v.extend(extra.iter().map(|a| a.to_string()));
        v
    };
    let run = |extra: &[&str], needles: &[&str]| {
        let args = base(extra);
        let refs: Vec<&str> = args.iter().map(|a| a.as_str()).collect();
        fdls_fails(&refs, needles);
    };
    let bad_key = d.join("typo.toml");
    std::fs::write(&bad_key, "symetry = 3\n").unwrap();
    run(&["--priors", s(&bad_key)], &["typo.toml", "symetry"]);
    let bad_channel = d.join("chan.toml");
    std::fs::write(&bad_channel, "[multipliers]\nnoSuchChannel = 2\n").unwrap();
    run(
        &["--priors", s(&bad_channel)],
        &["chan.toml", "noSuchChannel"],
    );
    let negative = d.join("neg.toml");
    std::fs::write(&negative, "l1 = -1\n").unwrap();
    run(&["--priors", s(&negative)], &["neg.toml", "l1"]);
    run(&["--prior", "l3=1"], &["--prior", "l3"]);
    run(&["--prior", "l1=much"], &["--prior", "much"]);
    run(&["--prior", "exclusive=some"], &["exclusive", "auto"]);
    run(&["--priors", s(&d.join("missing.toml"))], &["missing.toml"]);
    assert!(
        !d.join("o.usda").exists(),
        "nothing is written on bad priors"
    );
}

/// No command's output replaces one of its inputs, a read-only file, or a
/// file of the user's in a folder fdls writes into (#14's data-loss cases).
#[test]
fn outputs_never_replace_inputs_or_kept_files() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let (p, m, shot) = (
        d.join("puppet.usda"),
        d.join("markers_neutral.usda"),
        d.join("shot/markers.usda"),
    );
    let anchors = d.join("shot/anchors_sh010.usda");
    let before = std::fs::read(&anchors).unwrap();
    let mut a = solve_args(&p, &m, &shot, &anchors);
    a.extend(["--anchors", s(&anchors)]);
    fdls_fails(&a, &["anchors_sh010.usda", "also this command's input"]);
    assert_eq!(
        std::fs::read(&anchors).unwrap(),
        before,
        "the anchor layer changed"
    );
    // The same file by another spelling.
    let other = d.join("shot/../shot/anchors_sh010.usda");
    let mut a = solve_args(&p, &m, &shot, &other);
    a.extend(["--anchors", s(&anchors)]);
    fdls_fails(&a, &["also this command's input"]);
    let out = d.join("s.usda");
    let mut a = solve_args(&p, &m, &shot, &out);
    a.extend(["--neutral-frame", "1001", "--stage", s(&out)]);
    fdls_fails(&a, &["s.usda", "two outputs"]);
    let mut a = solve_args(&p, &m, &shot, &out);
    a.extend(["--neutral-frame", "1001"]);
    fdls_ok(&a);
    let out_s = s(&out).to_string();
    fdls_fails(
        &["stage", "--puppet", s(&p), &out_s, "--out", &out_s],
        &["s.usda", "also this command's input"],
    );
    fdls_fails(
        &["merge", "--out", &out_s, &out_s],
        &["s.usda", "also this command's input"],
    );
    fdls_fails(
        &[
            "rig",
            "eval",
            "--puppet",
            s(&p),
            "--weights",
            s(&d.join("w.json")),
            "--out",
            s(&p),
        ],
        &["puppet.usda", "also this command's input"],
    );
    fdls_fails(
        &[
            "track",
            "stabilise",
            "--puppet",
            s(&p),
            "--markers",
            s(&m),
            "--shot",
            s(&shot),
            "--out",
            s(&shot),
        ],
        &["markers.usda", "also this command's input"],
    );
    // A read-only layer fdls wrote is refused (exit 3) and keeps its mode.
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&out, std::fs::Permissions::from_mode(0o444)).unwrap();
    let o = fdls(&a);
    assert_eq!(
        o.status.code(),
        Some(3),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(String::from_utf8_lossy(&o.stderr).contains("read-only"));
    let mode = std::fs::metadata(&out).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode, 0o444);
    // `sample` into a folder holding the user's own puppet.usda: refused, untouched.
    let user = d.join("user");
    std::fs::create_dir(&user).unwrap();
    std::fs::write(user.join("puppet.usda"), "#usda 1.0\n(doc = \"mine\")\n").unwrap();
    let o = fdls(&["sample", "--out", s(&user)]);
    assert_eq!(
        o.status.code(),
        Some(3),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert_eq!(
        std::fs::read_to_string(user.join("puppet.usda")).unwrap(),
        "#usda 1.0\n(doc = \"mine\")\n"
    );
    assert!(
        !user.join("markers_neutral.usda").exists(),
        "sample wrote part of itself"
    );
    let o = fdls(&["demo", "--out", s(&user)]);
    assert_eq!(
        o.status.code(),
        Some(3),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// A weights layer with a NaN or an absurd weight (a truth, a solve to fine-tune
/// or compare) is refused where it is read, naming the file, frame and channel.
#[test]
fn non_finite_weights_are_refused_where_they_enter() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let solve = d.join("solve.usda");
    sample_qp_solve(d, &["--neutral-frame", "1001"], &solve);
    let text = std::fs::read_to_string(&solve).unwrap();
    let with = |frame: &str, value: &str, name: &str| {
        let key = format!("{frame}: [");
        let i = text.find(&key).expect("the frame's samples") + key.len();
        let j = i + text[i..].find(',').unwrap();
        let p = d.join(name);
        std::fs::write(&p, format!("{}{value}{}", &text[..i], &text[j..])).unwrap();
        p
    };
    let nan = with("1002.0", "nan", "nan.usda");
    let huge = with("1003.0", "3e38", "huge.usda");
    let truth = d.join("shot/truth_weights.usda");
    fdls_fails(
        &["compare", "--solve", s(&solve), "--truth", s(&nan)],
        &["nan.usda", "1002", "NaN", "finite"],
    );
    fdls_fails(
        &["compare", "--solve", s(&huge), "--truth", s(&truth)],
        &["huge.usda", "1003", "e38", "within"],
    );
    fdls_fails(
        &[
            "finetune",
            "--puppet",
            s(&d.join("puppet.usda")),
            "--markers",
            s(&d.join("markers_neutral.usda")),
            "--shot",
            s(&d.join("shot/markers.usda")),
            "--solve",
            s(&nan),
            "--out",
            s(&d.join("ft.usda")),
        ],
        &["nan.usda", "NaN"],
    );
    assert!(!d.join("ft.usda").exists());
}

/// Ten `anchor add` at once on one layer: every anchor lands (the layer's
/// lock serialises the read-modify-write), and a temporary file left by a
/// killed write is removed by the next write of that file.
#[test]
fn concurrent_anchor_edits_all_land_and_killed_writes_are_cleaned_up() {
    let dir = tmp();
    let d = dir.path();
    let layer = d.join("anchors.usda");
    let bin = env!("CARGO_BIN_EXE_fdls");
    let children: Vec<std::process::Child> = (0..10)
        .map(|k| {
            std::process::Command::new(bin)
                .args(["anchor", "add", "--anchors", s(&layer), "--frame"])
                .arg(format!("{}", 1001 + 10 * k))
                .args(["--set", "jawOpen=0.5"])
                .stderr(std::process::Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    for c in children {
        let out = c.wait_with_output().unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let listed = fdls_json(&["anchor", "list", "--anchors", s(&layer), "--json"]);
    let frames: Vec<f64> = listed["anchors"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a["frame"].as_f64().unwrap())
        .collect();
    assert_eq!(frames.len(), 10, "kept {frames:?}");
    // Left by killed writes: a process that is gone (pid far above any
    // pid_max), and an older fdls's unnamed one from two hours ago. One of a
    // running process (this test's) is left alone.
    let dead = d.join(".anchors.usda.4194999.aB3dE9.tmp");
    let legacy = d.join(".anchors.usda.Zx81Qa.tmp");
    let live = d.join(format!(".anchors.usda.{}.Qw12Er.tmp", std::process::id()));
    for p in [&dead, &legacy, &live] {
        std::fs::write(p, b"half a layer").unwrap();
    }
    let two_hours_ago = std::time::SystemTime::now() - std::time::Duration::from_secs(7200);
    std::fs::File::options()
        .write(true)
        .open(&legacy)
        .unwrap()
        .set_modified(two_hours_ago)
        .unwrap();
    fdls_ok(&[
        "anchor",
        "remove",
        "--anchors",
        s(&layer),
        "--frame",
        "1001",
    ]);
    assert!(!dead.exists() && !legacy.exists(), "stale temporaries kept");
    assert!(live.exists(), "a running write's temporary was removed");
    let names: Vec<String> = std::fs::read_dir(d)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tmp"))
        .collect();
    assert_eq!(names.len(), 1, "{names:?}");
}

/// A solve reported, fine-tuned or compared against a shot it was not made
/// from is refused, naming both: its provenance records the shot's samples.
#[test]
fn another_shots_solve_is_refused() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let solve = d.join("solve.usda");
    sample_qp_solve(d, &["--neutral-frame", "1001"], &solve);
    let other = d.join("other.usda");
    usdref(&[
        "transform-shot",
        s(&d.join("shot/markers.usda")),
        s(&other),
        "fps48",
    ]);
    let (puppet, neutral) = (d.join("puppet.usda"), d.join("markers_neutral.usda"));
    let rig = [
        "--puppet",
        s(&puppet),
        "--markers",
        s(&neutral),
        "--shot",
        s(&other),
    ];
    let (qc, ft_out) = (d.join("qc"), d.join("ft.usda"));
    let why = [
        "solve.usda",
        "was made from the shot",
        "shot/markers.usda",
        "other.usda",
    ];
    let report = [
        &["report"],
        &rig[..],
        &["--solve", s(&solve), "--out", s(&qc)],
    ]
    .concat();
    fdls_fails(&report, &why);
    let ft = [
        &["finetune"],
        &rig[..],
        &[
            "--solve",
            s(&solve),
            "--channels",
            "jawOpen",
            "--out",
            s(&ft_out),
        ],
    ]
    .concat();
    fdls_fails(&ft, &why);
    // Two solves that name different shots are compared (they may be one
    // capture in other units), with a warning naming both.
    let solve48 = d.join("solve48.usda");
    let solve_48 = [
        &["solve", "--method", "qp", "--neutral-frame", "2001"],
        &rig[..],
        &["--out", s(&solve48)],
    ]
    .concat();
    fdls_ok(&solve_48);
    let out = fdls(&["compare", "--solve", s(&solve), "--truth", s(&solve48)]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("warning")
            && err.contains("was made from the shot")
            && err.contains("other.usda"),
        "{err}"
    );
    assert!(!d.join("qc").exists() && !d.join("ft.usda").exists());
}

/// One run of the corpus: what it ran and how it ended.
struct CorpusRun {
    what: String,
    /// The corpus file's name, which an error must mention.
    file: String,
    code: Option<i32>,
    stderr: String,
    wrote_non_finite: bool,
}

/// Runs fdls under a 60 s limit; `outputs` are the files it may write,
/// checked for non-finite values when it succeeds and removed after.
fn corpus_run(cwd: &Path, args: &[&str], outputs: &[&Path]) -> CorpusRun {
    let out = std::process::Command::new("timeout")
        .args(["-s", "KILL", "60", env!("CARGO_BIN_EXE_fdls")])
        .args(args)
        .current_dir(cwd)
        .output()
        .expect("run fdls under timeout");
    let mut wrote_non_finite = false;
    for o in outputs {
        if out.status.success() {
            let text = std::fs::read(o)
                .map(|b| String::from_utf8_lossy(&b).to_ascii_lowercase())
                .unwrap_or_default();
            // usda writes non-finite numbers as the words nan, inf and -inf.
            wrote_non_finite |= text
                .split(|c: char| !c.is_ascii_alphanumeric())
                .any(|w| w == "nan" || w == "inf");
        }
        if o.is_dir() {
            let _ = std::fs::remove_dir_all(o);
        } else {
            let _ = std::fs::remove_file(o);
        }
    }
    CorpusRun {
        what: args.join(" "),
        file: String::new(),
        code: out.status.code(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
        wrote_non_finite,
    }
}

/// The permanent bad-input corpus (tests/reference/corpus.py: garbage,
/// truncations, bit flips, NaN/Inf/huge values, duplicate names, wrong prim
/// types, directories, bad configs, damaged models) through every command
/// that reads each kind of file: no panic, abort or hang, a clear error or
/// a finite result, and no output left by a failure.
#[test]
fn every_reading_command_survives_the_bad_input_corpus() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let qp = d.join("qp.usda");
    sample_qp_solve(d, &["--neutral-frame", "1001"], &qp);
    add_neutral_anchor(&d.join("anchors.usda"), "1001");
    let fx = d.join("fixtures");
    std::fs::create_dir_all(&fx).unwrap();
    abcref(&["write", s(&fx)]);
    world_capture(d);
    for f in ["world.c3d", "world.trc"] {
        std::fs::copy(d.join(f), fx.join(f)).unwrap();
    }
    usdref(&[
        "to-usdc",
        s(&d.join("shot/markers.usda")),
        s(&fx.join("shot.usdc")),
    ]);
    let model = train_sample_seeded(d, "model", "1");
    let corpus = d.join("corpus");
    reference_corpus(d, &fx, &corpus, &model);
    let cases: Vec<serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(corpus.join("corpus.json")).unwrap())
            .unwrap();
    let (p, m, shot, truth) = (
        d.join("puppet.usda"),
        d.join("markers_neutral.usda"),
        d.join("shot/markers.usda"),
        d.join("shot/truth_weights.usda"),
    );
    let (o, qc, a2, r2, job) = (
        d.join("o.usda"),
        d.join("qc"),
        d.join("a2.usda"),
        d.join("r.usda"),
        d.join("job"),
    );
    // The sample onto itself, every channel by its name.
    let same = d.join("same.toml");
    std::fs::write(&same, "passthrough = true\n").unwrap();
    let mut runs = Vec::new();
    for c in &cases {
        let f = PathBuf::from(c["file"].as_str().unwrap());
        let fs = s(&f);
        let role = c["role"].as_str().unwrap();
        let solve = |puppet: &str, markers: &str, track: &str, extra: &[&str]| -> Vec<String> {
            let mut v: Vec<String> = [
                "solve",
                "--method",
                "qp",
                "--puppet",
                puppet,
                "--markers",
                markers,
                "--shot",
                track,
                "--out",
                s(&o),
            ]
            .iter()
            .map(|x| x.to_string())
            .collect();
            v.extend(extra.iter().map(|x| x.to_string()));
            v
        };
        let mut commands: Vec<(Vec<String>, Vec<&Path>)> = Vec::new();
        let nf = ["--neutral-frame", "1001"];
        if matches!(role, "puppet" | "layer") {
            commands.push((solve(fs, s(&m), s(&shot), &nf), vec![&o]));
            commands.push((
                vec!["rig".into(), "info".into(), "--puppet".into(), fs.into()],
                vec![],
            ));
        }
        if matches!(role, "markers" | "layer") {
            commands.push((solve(s(&p), fs, s(&shot), &nf), vec![&o]));
        }
        if matches!(role, "shot" | "track" | "layer") {
            commands.push((solve(s(&p), s(&m), fs, &nf), vec![&o]));
            commands.push((
                vec!["track".into(), "info".into(), "--shot".into(), fs.into()],
                vec![],
            ));
            commands.push((
                vec!["track".into(), "dump".into(), "--shot".into(), fs.into()],
                vec![],
            ));
        }
        if role == "track" && fs.ends_with(".abc") {
            commands.push((vec!["abc".into(), "ls".into(), fs.into()], vec![]));
        }
        if matches!(role, "weights" | "rom" | "layer") {
            let base = [
                "--puppet",
                s(&p),
                "--markers",
                s(&m),
                "--shot",
                s(&shot),
                "--neutral-frame",
                "1001",
            ];
            let mut rep: Vec<String> = ["report"]
                .iter()
                .chain(&base)
                .map(|x| x.to_string())
                .collect();
            rep.extend(["--solve", fs, "--out", s(&qc)].map(String::from));
            commands.push((rep, vec![&qc]));
            let mut ft: Vec<String> = ["finetune"]
                .iter()
                .chain(&base)
                .map(|x| x.to_string())
                .collect();
            ft.extend(["--solve", fs, "--channels", "jawOpen", "--out", s(&o)].map(String::from));
            commands.push((ft, vec![&o]));
            commands.push((
                ["compare", "--solve", fs, "--truth", s(&truth)]
                    .map(String::from)
                    .to_vec(),
                vec![],
            ));
            commands.push((
                [
                    "anchor",
                    "add",
                    "--anchors",
                    s(&a2),
                    "--frame",
                    "1001",
                    "--weights",
                    fs,
                ]
                .map(String::from)
                .to_vec(),
                vec![&a2],
            ));
            commands.push((
                [
                    "retarget",
                    "--solve",
                    fs,
                    "--map",
                    s(&same),
                    "--to",
                    s(&p),
                    "--out",
                    s(&r2),
                ]
                .map(String::from)
                .to_vec(),
                vec![&r2],
            ));
        }
        if role == "rom" {
            let out_m = d.join("m3");
            commands.push((
                [
                    "train",
                    "--puppet",
                    s(&p),
                    "--markers",
                    s(&m),
                    "--rom",
                    fs,
                    "--out",
                    s(&out_m),
                ]
                .map(String::from)
                .to_vec(),
                vec![],
            ));
        }
        if matches!(role, "anchors" | "layer") {
            commands.push((solve(s(&p), s(&m), s(&shot), &["--anchors", fs]), vec![&o]));
            commands.push((
                ["anchor", "list", "--anchors", fs]
                    .map(String::from)
                    .to_vec(),
                vec![],
            ));
        }
        if role == "config" {
            let out_m = d.join("m2");
            commands.push((
                [
                    "train",
                    "--puppet",
                    s(&p),
                    "--markers",
                    s(&m),
                    "--config",
                    fs,
                    "--out",
                    s(&out_m),
                ]
                .map(String::from)
                .to_vec(),
                vec![],
            ));
            commands.push((
                ["farm", "bundle", "--sequence", fs, "--out", s(&job)]
                    .map(String::from)
                    .to_vec(),
                vec![&job],
            ));
        }
        if role == "sequence" {
            commands.push((
                ["farm", "bundle", "--sequence", fs, "--out", s(&job)]
                    .map(String::from)
                    .to_vec(),
                vec![&job],
            ));
        }
        if role == "map" {
            commands.push((
                [
                    "retarget",
                    "--solve",
                    s(&qp),
                    "--map",
                    fs,
                    "--to",
                    s(&p),
                    "--out",
                    s(&r2),
                ]
                .map(String::from)
                .to_vec(),
                vec![&r2],
            ));
        }
        if role == "model" {
            commands.push((
                [
                    "solve",
                    "--model",
                    fs,
                    "--shot",
                    s(&shot),
                    "--neutral-frame",
                    "1001",
                    "--out",
                    s(&o),
                ]
                .map(String::from)
                .to_vec(),
                vec![&o],
            ));
        }
        assert!(!commands.is_empty(), "no command reads role {role}");
        for (args, outs) in commands {
            let args: Vec<&str> = args.iter().map(|a| a.as_str()).collect();
            let mut r = corpus_run(d, &args, &outs);
            r.what = format!("[{}] {}", c["case"].as_str().unwrap(), r.what);
            r.file = f.file_name().unwrap().to_string_lossy().into_owned();
            runs.push(r);
        }
    }
    let mut bad = Vec::new();
    for r in &runs {
        let why = match r.code {
            None | Some(124) | Some(137) => "killed (hang or abort)",
            Some(101) => "panicked",
            _ if r.stderr.contains("panicked at") => "panicked",
            Some(0) if r.wrote_non_finite => "exit 0 with non-finite output",
            Some(0) => continue,
            _ if !r.stderr.contains("fdls: error:") => "failed without an error line",
            _ if !r.stderr.contains(&r.file) => "failed without naming the file",
            _ => continue,
        };
        bad.push(format!("{why}: {}\n{}", r.what, r.stderr));
    }
    // usda that usd-core rejects and openusd would accept is refused too.
    for r in runs
        .iter()
        .filter(|r| r.what.starts_with("[usda with a malformed"))
    {
        assert!(
            r.code != Some(0) && r.stderr.contains("malformed usda"),
            "{}\n{}",
            r.what,
            r.stderr
        );
    }
    let failed = runs.iter().filter(|r| r.code != Some(0)).count();
    eprintln!(
        "bad-input corpus: {} files, {} runs, {} refused with an error, {} succeeded",
        cases.len(),
        runs.len(),
        failed,
        runs.len() - failed
    );
    assert!(
        bad.is_empty(),
        "{} of {} runs went wrong:\n{}",
        bad.len(),
        runs.len(),
        bad.join("\n")
    );
    assert!(runs.len() > 300, "only {} runs", runs.len());
}
