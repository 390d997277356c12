//! Farm jobs for whole sequences, run for real: the sample's two-shot
//! sequence as an Open Job Description bundle, checked and run by
//! `openjd-cli` (PyPI), merged, re-bundled for a nightly re-solve; a task
//! stopped by SIGTERM; an OpenCue outline; an optical capture day's
//! calibration take in the manifest.

use crate::util::*;

use std::path::Path;
use std::process::Command;

const ANIM: &str = "/Face/Skel/Anim";

fn openjd(args: &[&str]) -> (bool, String) {
    let out = Command::new(venv_tool("openjd"))
        .args(args)
        .output()
        .expect("run openjd");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

fn frames(a: u32, b: u32) -> String {
    (a..=b).map(|f| f.to_string()).collect::<Vec<_>>().join(",")
}

fn weights(layer: &Path, fr: &str) -> serde_json::Value {
    json(&usdref(&["read-composed", s(layer), ANIM, fr]))
}

/// `fdls farm bundle` of a sequence, optionally `--since` a previous bundle.
fn bundle(seq: &Path, out: &Path, since: Option<&Path>) -> std::process::Output {
    let mut args = vec!["farm", "bundle", "--sequence", s(seq), "--out", s(out)];
    if let Some(p) = since {
        args.extend(["--since", s(p)]);
    }
    fdls(&args)
}

/// Like [`bundle`], asserting success; returns stderr.
fn bundle_ok(seq: &Path, out: &Path, since: Option<&Path>) -> String {
    let o = bundle(seq, out, since);
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    assert!(o.status.success(), "farm bundle failed:\n{err}");
    err
}

/// Step names of a bundle as PyYAML reads them.
fn step_names(b: &serde_json::Value) -> Vec<String> {
    b["steps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["name"].as_str().unwrap().to_string())
        .collect()
}

fn run_bundle(job: &Path) -> String {
    let params = format!("file://{}", job.join("parameters.json").display());
    let (ok, log) = openjd(&["run", s(&job.join("template.yaml")), "-p", &params]);
    assert!(ok, "openjd run failed:\n{log}");
    log
}

/// Runs one task of a job's step (its dependencies not run), as a farm's retry does.
fn run_task(job: &Path, step: &str, frames: &str) {
    let params = format!("file://{}", job.join("parameters.json").display());
    let task = format!("Frame={frames}");
    let (ok, log) = openjd(&[
        "run",
        s(&job.join("template.yaml")),
        "-p",
        &params,
        "--step",
        step,
        "--task-param",
        &task,
        "--no-run-dependencies",
    ]);
    assert!(ok, "{log}");
}

#[test]
fn a_sequence_bundle_runs_under_openjd_and_merges_to_the_single_solves() {
    let dir = tmp();
    let d = dir.path().join("seq");
    sample(&d);
    let job = dir.path().join("job");
    bundle_ok(&d.join("sequence.toml"), &job, None);
    let (ok, log) = openjd(&[
        "check",
        "--extensions",
        "TASK_CHUNKING",
        s(&job.join("template.yaml")),
    ]);
    assert!(ok && log.contains("passes validation"), "{log}");
    // The bundle, read back with PyYAML.
    let b = farmref(&["bundle", s(&job)]);
    assert_eq!(b["spec"], "jobtemplate-2023-09");
    assert_eq!(b["extensions"], serde_json::json!(["TASK_CHUNKING"]));
    let names = step_names(&b);
    assert_eq!(
        names,
        [
            "Train",
            "Solve-sh010",
            "Merge-sh010",
            "Report-sh010",
            "Solve-sh020",
            "Merge-sh020",
            "Report-sh020"
        ]
    );
    let step = |n: &str| {
        b["steps"]
            .as_array()
            .unwrap()
            .iter()
            .find(|s| s["name"] == n)
            .unwrap()
            .clone()
    };
    assert_eq!(step("Solve-sh010")["depends"], serde_json::json!(["Train"]));
    assert_eq!(
        step("Merge-sh020")["depends"],
        serde_json::json!(["Solve-sh020"])
    );
    assert_eq!(
        step("Report-sh010")["depends"],
        serde_json::json!(["Merge-sh010"])
    );
    let chunk = &step("Solve-sh010")["chunk"];
    assert_eq!(chunk["type"], "CHUNK[INT]");
    assert_eq!(chunk["chunks"]["rangeConstraint"], "CONTIGUOUS");
    assert_eq!(chunk["chunks"]["defaultTaskCount"], "{{Param.ChunkSize}}");
    assert_eq!(
        step("Train")["cancelation"]["mode"],
        "NOTIFY_THEN_TERMINATE"
    );
    assert_eq!(
        b["values"], b["flat"],
        "parameter_values.yaml and parameters.json disagree"
    );
    assert_eq!(b["flat"]["Frames_sh010"], "1001-1060");
    assert_eq!(b["flat"]["ChunkSize"], 24);

    // Run the whole job locally.
    let log = run_bundle(&job);
    assert!(
        log.contains("openjd_progress: 100.0") && log.contains("openjd_status:"),
        "{log}"
    );
    for step in names {
        assert!(
            log.contains(&format!("Running step '{step}'")),
            "step {step} did not run:\n{log}"
        );
    }
    let out = d.join("farm");
    for shot in ["sh010", "sh020"] {
        assert!(out.join(shot).join(format!("{shot}.usda")).exists());
        assert!(out.join(shot).join("qc/index.html").exists());
    }
    // One `fdls solve` of a sample shot's frames, as a task would run it
    // with the manifest's settings `flags`.
    let single_solve = |shot: &str, range: &str, flags: &[&str], out: &Path| {
        let anchors = d.join(format!("shot/anchors_{shot}.usda"));
        let (model, markers) = (d.join("model"), d.join("shot/markers.usda"));
        let mut args = vec!["solve", "--model", s(&model), "--shot", s(&markers)];
        args.extend(["--anchors", s(&anchors), "--frames", range, "--out", s(out)]);
        args.extend(flags);
        fdls_ok(&args);
    };
    // The merged layers equal single whole-shot solves.
    for (shot, a, b) in [("sh010", 1001, 1060), ("sh020", 1061, 1120)] {
        let single = dir.path().join(format!("{shot}_single.usda"));
        single_solve(shot, &format!("{a}-{b}"), &[], &single);
        let merged = out.join(shot).join(format!("{shot}.usda"));
        assert_eq!(
            weights(&merged, &frames(a, b)),
            weights(&single, &frames(a, b)),
            "{shot}"
        );
    }
    // A retried task redoes its chunk: same content, and the merge still holds.
    let chunk_dir = std::fs::read_dir(out.join("sh010/chunks"))
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    let first = chunk_dir.join("sh010.1001-1020.usda");
    let before = weights(&first, &frames(1001, 1020));
    run_task(&job, "Solve-sh010", "1001-1020");
    assert_eq!(weights(&first, &frames(1001, 1020)), before);
    // `merge` given the shot's chunks folder finds the job's subfolder in it;
    // with two jobs' subfolders there, it asks which.
    let whole = dir.path().join("whole.usda");
    fdls_ok(&["merge", "--out", s(&whole), s(&out.join("sh010/chunks"))]);
    assert_eq!(weights(&whole, &frames(1001, 1020)), before);
    let other_job = out.join("sh010/chunks/other-job");
    std::fs::create_dir_all(&other_job).unwrap();
    std::fs::copy(&first, other_job.join("sh010.1001-1020.usda")).unwrap();
    fdls_fails(
        &[
            "merge",
            "--out",
            s(&dir.path().join("w2.usda")),
            s(&out.join("sh010/chunks")),
        ],
        &["several folders", "other-job", "give the folder of the job"],
    );
    std::fs::remove_dir_all(&other_job).unwrap();
    // Gaps, overlaps and stray frames are reported, not papered over.
    let mid = chunk_dir.join("sh010.1021-1040.usda");
    let last = chunk_dir.join("sh010.1041-1060.usda");
    let m = dir.path().join("m.usda");
    fdls_fails(
        &[
            "merge",
            "--frames",
            "1001-1060",
            "--out",
            s(&m),
            s(&first),
            s(&last),
        ],
        &["gap", "1021-1040"],
    );
    fdls_fails(
        &["merge", "--out", s(&m), s(&first), s(&mid), s(&first)],
        &["overlap", "1001-1020"],
    );
    fdls_fails(
        &[
            "merge",
            "--frames",
            "1001-1040",
            "--out",
            s(&m),
            s(&chunk_dir),
        ],
        &["outside", "1041-1060"],
    );
    fdls_fails(
        &[
            "merge",
            "--out",
            s(&m),
            s(&d.join("shot/truth_weights.usda")),
        ],
        &["truth_weights.usda", "not a solve chunk"],
    );

    // Nightly: nothing changed -> no job; one shot's anchors changed -> only that shot.
    let night = dir.path().join("night");
    let err = String::from_utf8_lossy(&bundle(&d.join("sequence.toml"), &night, Some(&job)).stderr)
        .to_string();
    assert!(err.contains("nothing changed"), "{err}");
    assert!(!night.join("template.yaml").exists());
    fdls_ok(&[
        "anchor",
        "add",
        "--anchors",
        s(&d.join("shot/anchors_sh020.usda")),
        "--frame",
        "1090",
        "--set",
        "jawOpen=0.3",
    ]);
    bundle_ok(&d.join("sequence.toml"), &night, Some(&job));
    let nb = farmref(&["bundle", s(&night)]);
    let nnames = step_names(&nb);
    assert_eq!(
        nnames,
        ["Train", "Solve-sh020", "Merge-sh020", "Report-sh020"]
    );
    let before_sh010 = std::fs::read(out.join("sh010/sh010.usda")).unwrap();
    let log = run_bundle(&night);
    assert!(
        log.contains("is current"),
        "the Train step retrained an unchanged model:\n{log}"
    );
    assert_eq!(
        std::fs::read(out.join("sh010/sh010.usda")).unwrap(),
        before_sh010,
        "sh010 was touched"
    );
    // The re-solve used the new anchors, and the next night has nothing to do again.
    let again = dir.path().join("again");
    let err =
        String::from_utf8_lossy(&bundle(&d.join("sequence.toml"), &again, Some(&night)).stderr)
            .to_string();
    assert!(err.contains("sh020: unchanged"), "{err}");
    // A layer solved on its neutral frame alone (by an fdls from before
    // anchors averaged their hold) is re-solved.
    usdref(&[
        "drop-setting",
        s(&out.join("sh010/sh010.usda")),
        "anchorHoldMs",
    ]);
    // And one that weighed and smoothed every channel alike (from before
    // `--channel-prior`'s and `--channel-smooth`'s blink defaults), left
    // no tracking glitch out (from before `--glitch-mm`) and held no gaze
    // through blinks (from before `solve::gaze`).
    for key in ["channelPrior", "channelSmooth", "glitchMm", "gazeHold"] {
        usdref(&["drop-setting", s(&out.join("sh020/sh020.usda")), key]);
    }
    let older = dir.path().join("older");
    let err = bundle_ok(&d.join("sequence.toml"), &older, Some(&job));
    assert!(
        err.contains("sh010: re-solve (changed: anchor averaging)"),
        "{err}"
    );
    assert!(
        err.contains(
            "sh020: re-solve (changed: glitch threshold, channel prior, gaze hold, channel smoothing)"
        ),
        "{err}"
    );
    // Solve settings in the manifest reach the tasks, and a changed one
    // re-solves the shots it changes: [solve] every shot, a shot's own hold
    // and its own [shot.solve] that shot.
    let manifest = std::fs::read_to_string(d.join("sequence.toml")).unwrap();
    let tuned = format!(
        "{}\n[solve]\nsmooth_ms = 120\nchannel_prior = \"blinks;eyeBlink_L=5\"\nchannel_smooth = \"eyeBlink*=0.5\"\nglitch_mm = 5\n",
        manifest
            .replace(
                "anchors = \"shot/anchors_sh020.usda\"",
                "anchors = \"shot/anchors_sh020.usda\"\nanchor_hold_ms = 0"
            )
            .replace(
                "anchors = \"shot/anchors_sh010.usda\"",
                "anchors = \"shot/anchors_sh010.usda\"\n[shot.solve]\nsmooth_ms = 300\nchannel_smooth = \"none\""
            )
    );
    std::fs::write(d.join("sequence.toml"), &tuned).unwrap();
    let tuned_job = dir.path().join("tuned");
    let err = bundle_ok(&d.join("sequence.toml"), &tuned_job, Some(&job));
    // (sh010's layer lost its hold above, so it is stale on that count too.)
    assert!(
        err.contains(
            "sh010: re-solve (changed: anchor averaging, glitch threshold, smoothing, channel prior, channel smoothing)"
        ),
        "{err}"
    );
    assert!(
        err.contains(
            "sh020: re-solve (changed: anchor averaging, glitch threshold, smoothing, channel prior, gaze hold, channel smoothing)"
        ),
        "{err}"
    );
    let tb = farmref(&["bundle", s(&tuned_job)]);
    let args_of = |name: &str| -> Vec<String> {
        tb["steps"]
            .as_array()
            .unwrap()
            .iter()
            .find(|st| st["name"] == name)
            .unwrap()["args"]
            .as_array()
            .unwrap()
            .iter()
            .map(|a| a.as_str().unwrap().to_string())
            .collect()
    };
    let has = |args: &[String], pair: [&str; 2]| args.windows(2).any(|w| w == pair);
    let solve20 = args_of("Solve-sh020");
    assert!(has(&solve20, ["--smooth-ms", "120"]), "{solve20:?}");
    assert!(has(&solve20, ["--anchor-hold-ms", "0"]), "{solve20:?}");
    assert!(
        has(&solve20, ["--channel-prior", "blinks;eyeBlink_L=5"]),
        "{solve20:?}"
    );
    assert!(
        has(&solve20, ["--channel-smooth", "eyeBlink*=0.5"]),
        "{solve20:?}"
    );
    assert!(has(&solve20, ["--glitch-mm", "5"]), "{solve20:?}");
    // sh010's own table is over [solve]'s, key by key.
    let solve10 = args_of("Solve-sh010");
    assert!(has(&solve10, ["--smooth-ms", "300"]), "{solve10:?}");
    assert!(has(&solve10, ["--channel-smooth", "none"]), "{solve10:?}");
    assert!(
        has(&solve10, ["--channel-prior", "blinks;eyeBlink_L=5"]),
        "{solve10:?}"
    );
    // The report aligns the shot as its solve did.
    assert!(has(&args_of("Report-sh020"), ["--anchor-hold-ms", "0"]));
    assert!(!args_of("Solve-sh010")
        .iter()
        .any(|a| a == "--anchor-hold-ms"));
    // One task of it solves what `fdls solve` with those flags does, and
    // not what the defaults did.
    run_task(&tuned_job, "Solve-sh020", "1061-1084");
    let id = serde_json::from_str::<serde_json::Value>(
        &std::fs::read_to_string(tuned_job.join("bundle.json")).unwrap(),
    )
    .unwrap()["bundle_id"]
        .as_str()
        .unwrap()
        .to_string();
    let task_layer = out.join(format!("sh020/chunks/{id}/sh020.1061-1084.usda"));
    let direct = dir.path().join("sh020_tuned.usda");
    single_solve(
        "sh020",
        "1061-1084",
        &[
            "--anchor-hold-ms",
            "0",
            "--smooth-ms",
            "120",
            "--channel-prior",
            "blinks;eyeBlink_L=5",
            "--channel-smooth",
            "eyeBlink*=0.5",
            "--glitch-mm",
            "5",
        ],
        &direct,
    );
    let tuned_weights = weights(&task_layer, &frames(1061, 1084));
    assert_eq!(tuned_weights, weights(&direct, &frames(1061, 1084)));
    assert_ne!(
        tuned_weights,
        weights(&out.join("sh020/sh020.usda"), &frames(1061, 1084)),
        "the settings changed nothing"
    );
    std::fs::write(d.join("sequence.toml"), &manifest).unwrap();
    // A puppet change re-solves every shot (the model is retrained first).
    let edited = d.join("puppet_edit.usda");
    usdref(&[
        "edit-puppet",
        s(&d.join("puppet.usda")),
        s(&edited),
        "mouthPucker",
        "1.1",
    ]);
    std::fs::rename(&edited, d.join("puppet.usda")).unwrap();
    bundle_ok(&d.join("sequence.toml"), &again, Some(&night));
    let ab = farmref(&["bundle", s(&again)]);
    assert_eq!(ab["steps"].as_array().unwrap().len(), 7);
}

/// Sends SIGTERM as a farm's cancel does: the exit status, the seconds it
/// took to stop, and its stderr.
fn terminate(mut child: std::process::Child) -> (std::process::ExitStatus, f64, String) {
    let t = std::time::Instant::now();
    assert!(Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap()
        .success());
    let status = child.wait().unwrap();
    let stopped = t.elapsed().as_secs_f64();
    let mut err = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
    (status, stopped, err)
}

#[test]
fn sigterm_stops_a_task_cleanly_and_its_rerun_completes() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let model = d.join("model");
    let (puppet, neutral, rom) = (
        d.join("puppet.usda"),
        d.join("markers_neutral.usda"),
        d.join("rom.usda"),
    );
    let args = [
        "--progress",
        "openjd",
        "train",
        "--puppet",
        s(&puppet),
        "--markers",
        s(&neutral),
        "--rom",
        s(&rom),
        "--out",
        s(&model),
    ];
    let mut child = Command::new(env!("CARGO_BIN_EXE_fdls"))
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Wait until training is under way (its first progress line), then cancel as a farm does.
    use std::io::BufRead;
    let stdout = child.stdout.take().unwrap();
    let mut lines = std::io::BufReader::new(stdout).lines();
    loop {
        let l = lines.next().expect("training printed no progress").unwrap();
        if l.starts_with("openjd_progress:") {
            break;
        }
    }
    std::thread::sleep(std::time::Duration::from_millis(300));
    let (status, stopped, err) = terminate(child);
    assert_eq!(
        status.code(),
        Some(143),
        "a cancelled task exits 143 (128 + SIGTERM)"
    );
    assert!(
        stopped < 10.0,
        "took {stopped:.1} s to stop (notify period 30 s)"
    );
    assert!(err.contains("stopped by a signal"), "{err}");
    // Nothing half-written: no model files, no temporary files.
    let left: Vec<String> = std::fs::read_dir(&model)
        .map(|r| {
            r.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().to_string())
                .collect()
        })
        .unwrap_or_default();
    assert!(left.is_empty(), "left behind: {left:?}");
    // The retried task completes; a second retry finds the model current.
    fdls_ok(&args);
    assert!(model.join("manifest.json").exists() && model.join("model.safetensors").exists());
    let out = fdls_ok(&[&args[..], &["--skip-if-current"]].concat());
    let _ = out;
    let again = fdls(&[&args[..], &["--skip-if-current"]].concat());
    assert!(String::from_utf8_lossy(&again.stderr).contains("is current"));
}

#[test]
fn an_opencue_outline_has_layers_ranges_and_layer_dependencies() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let job = d.join("cue");
    fdls_ok(&[
        "farm",
        "bundle",
        "--format",
        "opencue",
        "--sequence",
        s(&d.join("sequence.toml")),
        "--out",
        s(&job),
        "--user",
        "wrangler",
    ]);
    let c = farmref(&["cue", s(&job.join("job.xml"))]);
    assert_eq!(c["job"], "fdls_sample");
    let layers = c["layers"].as_array().unwrap();
    let names: Vec<&str> = layers.iter().map(|l| l["name"].as_str().unwrap()).collect();
    assert_eq!(
        names,
        [
            "train",
            "solve_sh010",
            "merge_sh010",
            "report_sh010",
            "solve_sh020",
            "merge_sh020",
            "report_sh020"
        ]
    );
    let solve = &layers[1];
    assert_eq!(solve["range"], "1001-1060");
    assert_eq!(solve["chunk"], "24");
    let cmd = solve["cmd"].as_str().unwrap();
    assert!(
        cmd.contains("--frames #FRAME_START#-#FRAME_END#")
            && cmd.contains("sh010.#FRAME_START#-#FRAME_END#.usda"),
        "{cmd}"
    );
    let deps: Vec<(String, String)> = c["depends"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| {
            assert_eq!(d["type"], "LAYER_ON_LAYER");
            (
                d["layer"].as_str().unwrap().to_string(),
                d["on"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    assert!(deps.contains(&("solve_sh020".into(), "train".into())));
    assert!(deps.contains(&("merge_sh010".into(), "solve_sh010".into())));
    assert!(deps.contains(&("report_sh020".into(), "merge_sh020".into())));
}

#[test]
fn bad_sequence_manifests_are_refused_with_the_file_named() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let good = std::fs::read_to_string(d.join("sequence.toml")).unwrap();
    let seq = d.join("bad.toml");
    // The bundle is refused, and writes nothing.
    let bundle_refused = |seq: &Path, needles: &[&str]| {
        let out = d.join("refused");
        fdls_fails(
            &["farm", "bundle", "--sequence", s(seq), "--out", s(&out)],
            needles,
        );
        assert!(!out.join("template.yaml").exists());
    };
    let cases = [
        (
            good.replace("name = \"sh020\"", "name = \"sh 020\""),
            "shot name",
        ),
        (
            good.replace("name = \"sh020\"", "name = \"sh010\""),
            "listed twice",
        ),
        (
            good.replace("chunk_size = 24", "chunk_size = 500"),
            "chunk_size",
        ),
        (good.replace("version = 1", "version = 7"), "version 7"),
        (
            good.replace("frames = \"1061-1120\"", "frames = \"1120-1061\""),
            "frames",
        ),
        (
            good.replace("seed = 1", "seed = 1\nsede = 2"),
            "unknown field",
        ),
        (
            format!("{good}\n[solve]\nsmooth_ms = -5\n"),
            "smooth_ms must be",
        ),
        (
            format!("{good}\n[solve]\nsmoth_ms = 100\n"),
            "unknown field",
        ),
        (
            format!(
                "{}\n[solve]\nprior_weight = 20\n",
                good.replace("method = \"learned\"", "method = \"qp\"")
            ),
            "prior_weight is a setting of the learned solve",
        ),
        (
            good.replace(
                "anchors = \"shot/anchors_sh020.usda\"",
                "anchors = \"shot/anchors_sh020.usda\"\nanchor_hold_ms = -1",
            ),
            "shot sh020: anchor_hold_ms must be",
        ),
        (
            format!("{good}\n[solve]\nchannel_prior = \"eyeBlink*\"\n"),
            "expected CHANNELS=FACTOR",
        ),
        (
            format!("{good}\n[solve]\nglitch_mm = -1\n"),
            "[solve] glitch_mm must be 0 (off) or a number of millimetres up to 1000",
        ),
        (
            format!("{good}\n[solve]\nchannel_prior = \"eyeBlnk*=5\"\n"),
            "eyeBlnk*",
        ),
        (
            format!("{good}\n[solve]\nchannel_smooth = \"eyeBlink*=20\"\n"),
            "channel_smooth \"eyeBlink*=20\": the factor on the time scale must be at most 10",
        ),
        (
            format!("{good}\n[solve]\nsmooth_ms = 0\nchannel_smooth = \"eyeBlink*=0.5\"\n"),
            "channel_smooth sets the temporal term, which smooth_ms = 0 turns off",
        ),
        (
            format!("{good}\n[solve]\nchannel_smooth = \"eyeBlnk*=0.5\"\n"),
            "eyeBlnk*",
        ),
        (
            format!(
                "{}\n[solve]\nchannel_smooth = \"none\"\n",
                good.replace("method = \"learned\"", "method = \"qp\"")
            ),
            "channel_smooth is a setting of the learned solve",
        ),
        (
            good.replace(
                "anchors = \"shot/anchors_sh020.usda\"",
                "anchors = \"shot/anchors_sh020.usda\"\n[shot.solve]\nsmoth_ms = 300",
            ),
            "unknown field",
        ),
        (
            good.replace(
                "anchors = \"shot/anchors_sh020.usda\"",
                "anchors = \"shot/anchors_sh020.usda\"\nanchor_hold_ms = 0\n[shot.solve]\nanchor_hold_ms = 100",
            ),
            "shot sh020: anchor_hold_ms is given twice",
        ),
        (
            good.replace(
                "anchors = \"shot/anchors_sh020.usda\"",
                "anchors = \"shot/anchors_sh020.usda\"\n[shot.solve]\nsmooth_ms = -1",
            ),
            "[shot.solve] smooth_ms must be",
        ),
        (
            good.replace(
                "anchors = \"shot/anchors_sh020.usda\"",
                "anchors = \"shot/anchors_sh020.usda\"\n[shot.solve]\nchannel_prior = \"eyeBlnk*=5\"",
            ),
            "shot sh020: [shot.solve], on the channels of",
        ),
        (
            format!("{good}\n[solve]\npriors = \"p.toml\"\n"),
            "priors is a setting of the matching solve",
        ),
    ];
    for (text, needle) in cases {
        std::fs::write(&seq, text).unwrap();
        bundle_refused(&seq, &["bad.toml", needle]);
    }
    fdls_fails(
        &[
            "farm",
            "bundle",
            "--sequence",
            s(&d.join("nope.toml")),
            "--out",
            s(&d.join("job")),
        ],
        &["nope.toml", "cannot read"],
    );
    // A frame range outside the shot fails the bundle, not a task on the farm.
    std::fs::write(
        &seq,
        good.replace("frames = \"1061-1120\"", "frames = \"1061-1300\""),
    )
    .unwrap();
    bundle_refused(&seq, &["bad.toml", "markers.usda", "1121"]);
    // A folder holding someone else's job files is not written into.
    let theirs = d.join("theirs");
    std::fs::create_dir_all(&theirs).unwrap();
    std::fs::write(theirs.join("parameters.json"), "{}").unwrap();
    fdls_fails(
        &[
            "farm",
            "bundle",
            "--sequence",
            s(&d.join("sequence.toml")),
            "--out",
            s(&theirs),
        ],
        &["parameters.json", "refusing to overwrite"],
    );
    assert_eq!(
        std::fs::read_to_string(theirs.join("parameters.json")).unwrap(),
        "{}"
    );
    // The matching solve needs no training: no Train step, and solves depend on nothing.
    std::fs::write(
        &seq,
        good.replace("method = \"learned\"", "method = \"qp\""),
    )
    .unwrap();
    let job = d.join("qpjob");
    fdls_ok(&["farm", "bundle", "--sequence", s(&seq), "--out", s(&job)]);
    let b = farmref(&["bundle", s(&job)]);
    let steps = b["steps"].as_array().unwrap();
    assert_eq!(steps.len(), 6);
    assert_eq!(steps[0]["name"], "Solve-sh010");
    assert_eq!(steps[0]["depends"], serde_json::json!([]));
    let args: Vec<&str> = steps[0]["args"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a.as_str().unwrap())
        .collect();
    assert!(args.windows(2).any(|w| w == ["--method", "qp"]), "{args:?}");
    let (ok, log) = openjd(&[
        "check",
        "--extensions",
        "TASK_CHUNKING",
        s(&job.join("template.yaml")),
    ]);
    assert!(ok, "{log}");
    // A matching solve's priors file: checked on the puppet when the bundle
    // is made, passed to every solve, and a changed file re-solves.
    let priors = d.join("priors.toml");
    let with_priors = |p: &str| {
        format!(
            "{}\n[solve]\npriors = \"{p}\"\n",
            good.replace("method = \"learned\"", "method = \"qp\"")
        )
    };
    std::fs::write(&priors, "l2 = 0.5\n[multipliers]\njawOpn = 1.1\n").unwrap();
    std::fs::write(&seq, with_priors("priors.toml")).unwrap();
    bundle_refused(
        &seq,
        &["bad.toml", "priors.toml", "\"jawOpn\" is not a channel"],
    );
    std::fs::write(&seq, with_priors("nope.toml")).unwrap();
    bundle_refused(&seq, &["nope.toml", "cannot read"]);
    std::fs::write(&priors, "l2 = 0.5\nsymmetry = 20\n").unwrap();
    std::fs::write(&seq, with_priors("priors.toml")).unwrap();
    let pjob = d.join("pjob");
    bundle_ok(&seq, &pjob, None);
    let pb = farmref(&["bundle", s(&pjob)]);
    let args: Vec<String> = pb["steps"][0]["args"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a.as_str().unwrap().to_string())
        .collect();
    let abs = std::fs::canonicalize(&priors).unwrap();
    assert!(
        args.windows(2).any(|w| w == ["--priors", s(&abs)]),
        "{args:?}"
    );
    run_bundle(&pjob);
    let err =
        String::from_utf8_lossy(&bundle(&seq, &d.join("pnight"), Some(&pjob)).stderr).to_string();
    assert!(err.contains("nothing changed"), "{err}");
    std::fs::write(&priors, "l2 = 0.5\nsymmetry = 5\n").unwrap();
    let err = bundle_ok(&seq, &d.join("pnight"), Some(&pjob));
    assert!(err.contains("sh010: re-solve (changed: priors)"), "{err}");
}

/// A capture day in SEQ.toml: its world-space shot is stabilised and aligned
/// on the day's calibration take by the farm's tasks, and a changed take
/// re-solves the shot the next night.
#[test]
fn a_capture_days_calibration_take_drives_the_farm_and_the_nightly() {
    let dir = tmp();
    let d = dir.path().join("seq");
    sample(&d);
    world_capture(&d);
    let take = d.join("take.usda");
    c3dref(&[
        "take",
        s(&d.join("shot/markers.usda")),
        "1001",
        "12",
        s(&take),
    ]);
    let seq = d.join("optical.toml");
    std::fs::write(
        &seq,
        r#"version = 1
name = "optical"
puppet = "puppet.usda"
markers = "markers_neutral.usda"
method = "qp"
output = "farm"
chunk_size = 60

[day.d1]
calibration = "take.usda"
stabilise = true

[[shot]]
name = "w010"
markers = "world.c3d"
day = "d1"
"#,
    )
    .unwrap();
    let job = dir.path().join("job");
    bundle_ok(&seq, &job, None);
    let template = std::fs::read_to_string(job.join("template.yaml")).unwrap();
    assert!(
        template.contains("--calibration") && template.contains("--stabilise"),
        "{template}"
    );
    run_bundle(&job);
    let layer = d.join("farm/w010/w010.usda");
    let e = compare(&layer, &d.join("shot/truth_weights.usda"));
    assert!(e["mae"].as_f64().unwrap() < 0.05, "{e}");
    let rec = c3dref(&["layer-data", s(&layer)]);
    assert!(
        rec.contains("take.usda") && rec.contains("stabilise"),
        "{rec}"
    );
    let night = dir.path().join("night");
    let err = String::from_utf8_lossy(&bundle(&seq, &night, Some(&job)).stderr).to_string();
    assert!(err.contains("nothing changed"), "{err}");
    // A marker left out that day: the shot is re-solved without it.
    let text = std::fs::read_to_string(&seq).unwrap();
    let day = "stabilise = true\n";
    std::fs::write(
        &seq,
        text.replace(day, "stabilise = true\nexclude_markers = \"lipL_01\"\n"),
    )
    .unwrap();
    let excluded = dir.path().join("excluded");
    let err = bundle_ok(&seq, &excluded, Some(&job));
    assert!(err.contains("excluded markers"), "{err}");
    let template = std::fs::read_to_string(excluded.join("template.yaml")).unwrap();
    assert!(
        template.contains("--exclude-markers") && template.contains("lipL_01"),
        "{template}"
    );
    std::fs::write(&seq, text).unwrap();
    // A new take that day: the shot is re-solved.
    std::fs::remove_file(&take).unwrap();
    c3dref(&[
        "take",
        s(&d.join("shot/markers.usda")),
        "1002",
        "12",
        s(&take),
    ]);
    let err = bundle_ok(&seq, &night, Some(&job));
    assert!(err.contains("calibration"), "{err}");
    let nb = farmref(&["bundle", s(&night)]);
    assert_eq!(step_names(&nb), ["Solve-w010", "Merge-w010", "Report-w010"]);
    // A day that is not there, and a calibration with a neutral frame.
    let text = std::fs::read_to_string(&seq).unwrap();
    std::fs::write(&seq, text.replace("day = \"d1\"", "day = \"d2\"")).unwrap();
    fdls_fails(
        &[
            "farm",
            "bundle",
            "--sequence",
            s(&seq),
            "--out",
            s(&dir.path().join("x")),
        ],
        &["optical.toml", "w010", "\"d2\"", "d1"],
    );
    std::fs::write(
        &seq,
        text.replace("day = \"d1\"", "day = \"d1\"\nneutral_frame = 1001"),
    )
    .unwrap();
    fdls_fails(
        &[
            "farm",
            "bundle",
            "--sequence",
            s(&seq),
            "--out",
            s(&dir.path().join("x")),
        ],
        &["optical.toml", "w010", "calibration or neutral_frame"],
    );
}

/// A fine-tune of a long take stops within a second of a farm's SIGTERM (a
/// fraction of one on an idle machine), inside its whole-shot (smoothed)
/// L-BFGS block, which checks at every evaluation; exits 143 and writes
/// nothing. (Per-frame solves check before each frame, microseconds apart.)
#[test]
fn sigterm_stops_a_long_finetune_promptly() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let take = d.join("long.trc");
    c3dref(&["long-trc", s(&d.join("shot/markers.usda")), s(&take), "100"]);
    let (puppet, neutral) = (d.join("puppet.usda"), d.join("markers_neutral.usda"));
    let rig = [
        "--puppet",
        s(&puppet),
        "--markers",
        s(&neutral),
        "--shot",
        s(&take),
        "--neutral-frame",
        "1001",
    ];
    let solve = d.join("solve.usda");
    fdls_ok(
        &[
            &["solve", "--method", "qp"],
            &rig[..],
            &["--out", s(&solve)],
        ]
        .concat(),
    );
    let smooth = "5";
    let out = d.join(format!("ft{smooth}.usda"));
    let child = Command::new(env!("CARGO_BIN_EXE_fdls"))
        .args(["finetune"])
        .args(&rig[..6])
        .args([
            "--solve",
            s(&solve),
            "--channels",
            "*",
            "--smoothness",
            smooth,
        ])
        .args(["--out", s(&out)])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let (status, stopped, err) = terminate(child);
    assert_eq!(status.code(), Some(143), "smoothness {smooth}: {err}");
    // Uncancelled it runs about 7 minutes; a busy 2-core machine once took
    // 0.73 s to stop it, so the bound leaves room for load, not for a check
    // gone missing.
    assert!(
        stopped < 1.5,
        "smoothness {smooth}: took {stopped:.2} s to stop"
    );
    assert!(!out.exists(), "a stopped fine-tune wrote {}", out.display());
}
