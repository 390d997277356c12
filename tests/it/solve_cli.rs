//! The matching solve end to end through the `fdls` binary, checked by usd-core.

use crate::util::*;
use std::path::Path;

/// The matching solve's arguments for the sample's rig in `dir`.
fn qp_args(dir: &Path, shot: &Path, out: &Path, extra: &[&str]) -> Vec<String> {
    let mut args: Vec<String> = [
        "solve",
        "--method",
        "qp",
        "--puppet",
        s(&dir.join("puppet.usda")),
        "--markers",
        s(&dir.join("markers_neutral.usda")),
        "--shot",
        s(shot),
        "--out",
        s(out),
    ]
    .map(str::to_string)
    .into();
    args.extend(extra.iter().map(|a| a.to_string()));
    args
}

fn solve(dir: &Path, shot: &Path, out: &str, extra: &[&str]) -> (std::path::PathBuf, String) {
    let out = dir.join(out);
    let args = qp_args(dir, shot, &out, extra);
    let err = solved(&args.iter().map(String::as_str).collect::<Vec<_>>());
    (out, err)
}

/// Runs an `fdls solve` command line, asserts it succeeded; its stderr.
fn solved(args: &[&str]) -> String {
    let o = fdls(args);
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "solve failed:\n{err}");
    err
}

#[test]
fn demo_solves_the_sample_and_reports_accuracy() {
    let dir = tmp();
    let out = fdls_json(&["demo", "--out", s(&dir.path().join("d"))]);
    let maes: Vec<f64> = out["solves"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["mae"].as_f64().unwrap())
        .collect();
    assert_eq!(
        maes.len(),
        3,
        "the matching, the raw and the refined learned solve report: {out}"
    );
    assert!(maes[0] < 0.05, "demo matching MAE {}", maes[0]);
    assert!(maes[1] < 0.08, "demo raw learned MAE {}", maes[1]);
    assert!(maes[2] < maes[1], "the refinement did not help: {out}");
    // On a capture-like shot the default learned solve beats the matching
    // solve (re-stabilised too), and its curves are far smoother.
    let jitter = |i: usize| out["solves"][i]["jitter"].as_f64().unwrap();
    assert!(
        maes[2] < maes[0],
        "the learned solve lost to the matching solve: {out}"
    );
    assert!(jitter(2) < jitter(0) / 4.0, "{out}");
    assert_eq!(out["regions"], 6, "{out}");
    // Without --json the same figures are printed for people.
    let text = fdls_ok(&["demo", "--out", s(&dir.path().join("d"))]);
    assert!(text.contains("trained 6 region networks"), "{text}");
    assert!(dir.path().join("d/shot/shot.usda").exists());
    assert!(dir.path().join("d/model/manifest.json").exists());
    settings_without_effect_are_refused(&dir.path().join("d"));
}

/// A setting the chosen solve would ignore is refused, naming the flag, and
/// nothing is written: a user who asked for smoothing must not get a layer
/// without it and no word.
fn settings_without_effect_are_refused(d: &Path) {
    let (shot, out) = (d.join("shot/markers.usda"), d.join("ignored.usda"));
    let model = d.join("model");
    let learned = |extra: &[&str]| -> Vec<String> {
        learned_solve_args(&model, &shot, "1001", &out, extra)
            .into_iter()
            .map(str::to_string)
            .collect()
    };
    let cases: [(Vec<String>, &[&str]); 6] = [
        (
            qp_args(
                d,
                &shot,
                &out,
                &["--smooth-ms", "100", "--channel-prior", "eyeBlink*=5"],
            ),
            &[
                "--smooth-ms, --channel-prior are the learned solve's",
                "--method qp",
            ],
        ),
        (
            qp_args(d, &shot, &out, &["--raw"]),
            &["--raw is the learned solve's"],
        ),
        (
            qp_args(d, &shot, &out, &["--channel-smooth", "none"]),
            &["--channel-smooth is the learned solve's"],
        ),
        (
            learned(&["--raw", "--prior-weight", "30"]),
            &["--prior-weight sets the refinement, which --raw leaves out"],
        ),
        (
            learned(&["--raw", "--channel-prior", "none"]),
            &["--channel-prior sets the refinement, which --raw leaves out"],
        ),
        (
            learned(&["--smooth-ms", "0", "--channel-smooth", "eyeBlink*=0.5"]),
            &["--channel-smooth sets the temporal term, which --smooth-ms 0 turns off"],
        ),
    ];
    for (args, why) in cases {
        fdls_fails(&args.iter().map(String::as_str).collect::<Vec<_>>(), why);
        assert!(!out.exists(), "{args:?} wrote {}", out.display());
    }
    // Every channel alike with no temporal term at all is consistent, and solves.
    fdls_ok(
        &learned(&["--smooth-ms", "0", "--channel-smooth", "none"])
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
    );
}

#[test]
fn layer_and_stage_read_back_in_usd_core() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let stage = d.join("shot/shot.usda");
    let (layer, _) = solve(
        d,
        &d.join("shot/markers.usda"),
        "shot/solve.usda",
        &[
            "--neutral-frame",
            "1001",
            "--stabilise",
            "--stage",
            s(&stage),
        ],
    );
    let frames: Vec<f64> = (1001..=1120).map(|f| f as f64).collect();
    let expect = serde_json::json!({
        "anim": "/Face/Skel/Anim", "frames": frames, "tcps": 24.0,
        "inputs": {"puppet": d.join("puppet.usda"), "markers": d.join("markers_neutral.usda"), "shot": d.join("shot/markers.usda")}
    });
    let ej = d.join("expect.json");
    std::fs::write(&ej, expect.to_string()).unwrap();
    let read = json(&usdref(&[
        "check-layer",
        s(&layer),
        s(&stage),
        s(&d.join("puppet.usda")),
        s(&ej),
    ]));
    assert_eq!(read["channels"].as_array().unwrap().len(), 16);
    // The values usd-core reads are the ones fdls's own accuracy check sees.
    let mae = compare(&layer, &d.join("shot/truth_weights.usda"))["mae"]
        .as_f64()
        .unwrap();
    assert!(mae < 0.05, "MAE {mae}");
}

#[test]
fn artist_edit_layer_wins_over_the_solve() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let (layer, _) = solve(
        d,
        &d.join("shot/markers.usda"),
        "shot/solve.usda",
        &["--neutral-frame", "1001"],
    );
    let edit = d.join("shot/edit.usda");
    usdref(&[
        "author-edit",
        s(&edit),
        s(&layer),
        "/Face/Skel/Anim",
        "jawOpen",
        "0.9",
        "1050,1051,1052",
    ]);
    let stage = d.join("shot/shot.usda");
    fdls_ok(&[
        "stage",
        "--puppet",
        s(&d.join("puppet.usda")),
        s(&edit),
        s(&layer),
        "--out",
        s(&stage),
    ]);
    let composed = json(&usdref(&[
        "read-composed",
        s(&stage),
        "/Face/Skel/Anim",
        "1050,1051,1052",
    ]));
    let names: Vec<&str> = composed["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    let k = names.iter().position(|n| *n == "jawOpen").unwrap();
    let plain = json(&usdref(&[
        "read-composed",
        s(&layer),
        "/Face/Skel/Anim",
        "1050,1051,1052",
    ]));
    for f in ["1050", "1051", "1052"] {
        let w = composed["weights"][f].as_array().unwrap();
        assert!(
            (w[k].as_f64().unwrap() - 0.9).abs() < 1e-6,
            "frame {f}: edit did not win"
        );
        // Every other channel is the solve's: the edit carries complete arrays.
        let p = plain["weights"][f].as_array().unwrap();
        for c in (0..w.len()).filter(|&c| c != k) {
            assert_eq!(w[c], p[c], "frame {f} channel {c}");
        }
    }
    // fdls refuses to overwrite the artist's layer.
    let e = fdls_fails(
        &[
            "solve",
            "--puppet",
            s(&d.join("puppet.usda")),
            "--markers",
            s(&d.join("markers_neutral.usda")),
            "--shot",
            s(&d.join("shot/markers.usda")),
            "--out",
            s(&edit),
        ],
        &["edit.usda", "not written by fdls"],
    );
    assert!(e.contains("refusing"));
}

#[test]
#[cfg_attr(not(ict_data), ignore = "needs ../shared/ict-face")]
fn ict_sh010_and_sh040_match_the_reference_accuracy() {
    let ict = ict();
    let dir = tmp();
    for (shot, frame, max_mae, max_rmse) in
        [("sh010", "1001", 0.055, 1.1), ("sh040", "1023", 0.075, 1.5)]
    {
        let out = dir.path().join(format!("{shot}.usda"));
        let solved = ict_qp_solve(&ict, &format!("{shot}/markers.usda"), frame, &out);
        let mae = compare(&out, &ict.join(format!("shots/{shot}/truth_weights.usda")))["mae"]
            .as_f64()
            .unwrap();
        let rmse = solved["marker_rmse_mm"].as_f64().unwrap();
        assert!(mae <= max_mae, "{shot}: weight MAE {mae} > {max_mae}");
        assert!(
            rmse <= max_rmse,
            "{shot}: marker RMSE {rmse} mm > {max_rmse}"
        );
    }
}

#[test]
#[cfg_attr(not(ict_data), ignore = "needs ../shared/ict-face")]
fn qp_is_as_good_as_scipy_bvls_on_every_frame_with_occlusions() {
    let ict = ict();
    let dir = tmp();
    let problem = dir.path().join("problem.json");
    fdls_ok(&[
        "solve",
        "--puppet",
        s(&ict.join("puppet.usdc")),
        "--markers",
        s(&ict.join("markers_neutral.usda")),
        "--shot",
        s(&ict.join("shots/sh010/markers.usda")),
        "--neutral-frame",
        "1001",
        "--out",
        s(&dir.path().join("o.usda")),
        "--export-problem",
        s(&problem),
    ]);
    // sh010 occludes lipL_03 over 1100-1120: those frames must solve without it.
    let doc = json(&std::fs::read_to_string(&problem).unwrap());
    let lip = doc["markers"]
        .as_array()
        .unwrap()
        .iter()
        .position(|m| m == "lipL_03")
        .unwrap();
    let f1110 = doc["frames"]
        .as_array()
        .unwrap()
        .iter()
        .find(|f| f["frame"] == 1110.0)
        .unwrap();
    assert!(
        f1110["x"][lip].is_null(),
        "lipL_03 should be occluded at 1110"
    );
    let r = json(&usdref(&["scipy-check", s(&problem)]));
    assert_eq!(r["frames"], 240);
    assert!(
        r["worst_relative_excess"].as_f64().unwrap() < 1e-6,
        "fdls objective above scipy's: {r}"
    );
}

#[test]
fn occluded_sample_frames_stay_accurate() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    // lipL_02 is occluded on 1051-1056 in the sample.
    let (all, _) = solve(
        d,
        &d.join("shot/markers.usda"),
        "all.usda",
        &["--neutral-frame", "1001"],
    );
    let (occ, _) = solve(
        d,
        &d.join("shot/markers.usda"),
        "occ.usda",
        &["--neutral-frame", "1001", "--frames", "1051-1056"],
    );
    let truth = d.join("shot/truth_weights.usda");
    let m_all = compare(&all, &truth)["mae"].as_f64().unwrap();
    let m_occ = compare(&occ, &truth)["mae"].as_f64().unwrap();
    assert!(
        m_occ < 2.5 * m_all + 0.01,
        "occluded frames MAE {m_occ} vs {m_all}"
    );
}

#[test]
fn a_marker_lost_for_the_whole_take_is_named_and_the_shot_still_solves() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let src = d.join("shot/markers.usda");
    let (lost, none) = (d.join("lost.usda"), d.join("none.usda"));
    // Named in the track, placed at no frame: paint rubbed off before the take.
    usdref(&["transform-shot", s(&src), s(&lost), "lost:lipL_02,eyeL_01"]);
    usdref(&["transform-shot", s(&src), s(&none), "lost:*"]);
    let (out, err) = solve(d, &lost, "lost_solve.usda", &["--neutral-frame", "1001"]);
    assert!(
        err.contains(
            "lost.usda: 2 neutral marker(s) never seen in the track, treated as occluded throughout: \
             eyeL_01 (named, occluded at every frame), lipL_02 (named, occluded at every frame)"
        ),
        "{err}"
    );
    // Said once, not again at the anchor frame where both are missing too.
    assert!(!err.contains("take their neighbours' offset"), "{err}");
    let (full, _) = solve(d, &src, "full.usda", &["--neutral-frame", "1001"]);
    let truth = d.join("shot/truth_weights.usda");
    let (m_lost, m_full) = (
        compare(&out, &truth)["mae"].as_f64().unwrap(),
        compare(&full, &truth)["mae"].as_f64().unwrap(),
    );
    assert!(
        m_lost < 1.5 * m_full + 0.01,
        "two lost markers cost too much: {m_lost} vs {m_full}"
    );
    let o = d.join("none_solve.usda");
    fdls_fails(
        &qp_args(d, &none, &o, &["--neutral-frame", "1001"])
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
        &[
            "none.usda",
            "no marker of the neutral set is seen at any frame",
        ],
    );
    assert!(!o.exists(), "no output may be written on failure");
}

#[test]
fn a_neutral_frame_that_is_not_neutral_is_warned_of_with_the_closest() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let shot = d.join("shot/markers.usda");
    // The sample holds its neutral at the start; by 1040 the jaw is open.
    let (_, err) = solve(d, &shot, "good.usda", &["--neutral-frame", "1001"]);
    assert!(!err.contains("does not look neutral"), "{err}");
    let (_, err) = solve(d, &shot, "bad.usda", &["--neutral-frame", "1040"]);
    let said = err
        .lines()
        .find(|l| l.contains("markers.usda: --neutral-frame 1040 does not look neutral"))
        .unwrap_or_else(|| panic!("no warning:\n{err}"));
    // "... its markers are 8.59 mm RMS ... frame 1003's 0.57 mm ..."
    let mm = |after: &str| -> f64 {
        let rest = &said[said.find(after).unwrap_or_else(|| panic!("{said}")) + after.len()..];
        rest.split(' ').next().unwrap().parse().unwrap()
    };
    let (bad, closest) = (mm("its markers are "), mm("frame 1003's "));
    assert!(bad > 5.0 && closest < 1.0, "{said}");
    assert!(
        said.contains("(frame 1003 is the shot's closest to neutral)"),
        "{said}"
    );
    // The same of a neutral anchor in an anchor layer.
    let a = d.join("anchors.usda");
    add_neutral_anchor(&a, "1040");
    let (_, err) = solve(d, &shot, "anchored.usda", &["--anchors", s(&a)]);
    assert!(
        err.contains("the neutral anchor at frame 1040 does not look neutral"),
        "{err}"
    );
}

#[test]
fn a_48fps_shot_keeps_its_time_codes() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let shot48 = d.join("shot48.usda");
    usdref(&[
        "transform-shot",
        s(&d.join("shot/markers.usda")),
        s(&shot48),
        "fps48",
    ]);
    let stage = d.join("s48.usda");
    let (layer, _) = solve(
        d,
        &shot48,
        "solve48.usda",
        &["--neutral-frame", "2001", "--stage", s(&stage)],
    );
    let frames: Vec<f64> = (2001..2121).map(|f| f as f64).collect();
    let expect = serde_json::json!({"anim": "/Face/Skel/Anim", "frames": frames, "tcps": 48.0,
        "inputs": {"puppet": d.join("puppet.usda"), "markers": d.join("markers_neutral.usda"), "shot": shot48}});
    let ej = d.join("e.json");
    std::fs::write(&ej, expect.to_string()).unwrap();
    usdref(&[
        "check-layer",
        s(&layer),
        s(&stage),
        s(&d.join("puppet.usda")),
        s(&ej),
    ]);
}

#[test]
fn a_shot_in_millimetres_solves_like_the_same_shot_in_centimetres() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let mm = d.join("shot_mm.usda");
    usdref(&[
        "transform-shot",
        s(&d.join("shot/markers.usda")),
        s(&mm),
        "mm",
    ]);
    let (a, _) = solve(
        d,
        &d.join("shot/markers.usda"),
        "cm.usda",
        &["--neutral-frame", "1001"],
    );
    let (b, _) = solve(d, &mm, "mm.usda", &["--neutral-frame", "1001"]);
    let e = compare(&b, &a);
    assert!(
        e["max_abs"].as_f64().unwrap() < 1e-4,
        "mm and cm solves differ: {e}"
    );
}

/// `--quiet` is errors only: not even the solve's summary line; the layer
/// is still written, and an error still says what went wrong.
#[test]
fn quiet_prints_errors_only() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let (layer, err) = solve(d, &d.join("shot/markers.usda"), "q.usda", &["-q"]);
    assert!(err.is_empty(), "--quiet printed: {err}");
    assert!(layer.exists());
    let (_, err) = solve(d, &d.join("shot/markers.usda"), "v.usda", &[]);
    assert!(
        err.contains("fdls: solved"),
        "the summary is gone without --quiet: {err}"
    );
    let markers = d.join("markers_neutral.usda");
    fdls_fails(
        &[
            "-q",
            "solve",
            "--method",
            "qp",
            "--puppet",
            "missing.usda",
            "--markers",
            s(&markers),
            "--shot",
            s(&d.join("shot/markers.usda")),
            "--out",
            s(&d.join("y.usda")),
        ],
        &["missing.usda"],
    );
}

#[test]
fn frame_ranges_select_frames() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let (layer, _) = solve(
        d,
        &d.join("shot/markers.usda"),
        "r.usda",
        &["--frames", "1001-1010:3,1100", "--neutral-frame", "1001"],
    );
    let t = json(&usdref(&[
        "times",
        s(&layer),
        "/Face/Skel/Anim.blendShapeWeights",
    ]));
    assert_eq!(
        t,
        serde_json::json!([1001.0, 1004.0, 1007.0, 1010.0, 1100.0])
    );
}

/// Each matching-solve prior alone, then all together, against cvxpy/Clarabel
/// on sh010 frames that include the lipL_03 occlusion (1100-1120).
#[test]
#[cfg_attr(not(ict_data), ignore = "needs ../shared/ict-face")]
fn qp_priors_match_a_reference_qp_solver_one_by_one_and_together() {
    let ict = ict();
    let dir = tmp();
    let file = dir.path().join("priors.toml");
    std::fs::write(
        &file,
        "l2 = 0.5\nl1 = 1.0\nsymmetry = 20.0\nexclusive = \"auto\"\n\
         [multipliers]\njawOpen = 1.1\n[offsets]\nmouthClose = -0.05\n",
    )
    .unwrap();
    let gain = dir.path().join("gain.toml");
    std::fs::write(
        &gain,
        "[multipliers]\njawOpen = 1.3\n[offsets]\nmouthClose = 0.2\n",
    )
    .unwrap();
    let pairs = dir.path().join("pairs.toml");
    std::fs::write(
        &pairs,
        "exclusive = [[\"browDown_L\", \"browInnerUp_L\"], [\"eyeSquint_L\", \"eyeWide_L\"]]\n",
    )
    .unwrap();
    let cases: [(&str, Vec<&str>); 8] = [
        ("none", vec![]),
        ("l2", vec!["--prior", "l2=5"]),
        ("l1", vec!["--prior", "l1=20"]),
        ("symmetry", vec!["--prior", "symmetry=50"]),
        ("exclusive auto", vec!["--prior", "exclusive=auto"]),
        ("exclusive pairs", vec!["--priors", s(&pairs)]),
        ("multipliers and offsets", vec!["--priors", s(&gain)]),
        ("all", vec!["--priors", s(&file), "--prior", "l1=2"]),
    ];
    let (puppet, neutral, shot) = (
        ict.join("puppet.usdc"),
        ict.join("markers_neutral.usda"),
        ict.join("shots/sh010/markers.usda"),
    );
    let mut plain_rmse = 0.0;
    for (what, flags) in cases {
        let (out, problem) = (dir.path().join("o.usda"), dir.path().join("p.json"));
        let mut args = vec![
            "--json",
            "solve",
            "--method",
            "qp",
            "--puppet",
            s(&puppet),
            "--markers",
            s(&neutral),
            "--shot",
            s(&shot),
            "--neutral-frame",
            "1001",
            "--frames",
            "1095-1125",
            "--out",
            s(&out),
            "--export-problem",
            s(&problem),
        ];
        args.extend(flags);
        let solved = json(&fdls_ok(&args));
        let r = qpref(&["check-priors", s(&problem)]);
        eprintln!("{what}: {r}");
        assert_eq!(r["frames"], 31, "{what}");
        let diff = r["max_weight_diff"].as_f64().unwrap();
        assert!(diff < 1e-5, "{what}: fdls differs from cvxpy by {diff}");
        if what.starts_with("exclusive") {
            assert!(
                r["frames_with_exclusive_zeroed"].as_u64().unwrap() > 0,
                "{what}: no pair was ever both on"
            );
        }
        // The prior changed the solve (the marker fit is no longer the plain optimum).
        let rmse = solved["marker_rmse_mm"].as_f64().unwrap();
        if what == "none" {
            plain_rmse = rmse;
            continue;
        }
        assert!(
            rmse > plain_rmse + 1e-4,
            "{what}: RMSE {rmse} vs plain {plain_rmse}"
        );
        let layer = std::fs::read_to_string(&out).unwrap();
        assert!(
            layer.contains("priors"),
            "{what}: the priors are not in the provenance"
        );
    }
}

#[test]
fn an_excluded_marker_is_left_out_of_the_solve_and_of_what_reads_it_later() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    // lipL_01 comes loose after the tenth frame: 4 mm off, out and down.
    let loose = d.join("loose.usda");
    usdref(&[
        "transform-shot",
        s(&d.join("shot/markers.usda")),
        s(&loose),
        "slip:lipL_01",
    ]);
    // The default learned solve, as a user runs it on a shot.
    let model = train_sample_seeded(d, "m", "1");
    let solve = |shot: &Path, out: &str, extra: &[&str]| -> (std::path::PathBuf, String) {
        let out = d.join(out);
        let mut args = vec![
            "solve",
            "--model",
            s(&model),
            "--shot",
            s(shot),
            "--neutral-frame",
            "1001",
            // On the neutral frame alone: what is tested is the marker's
            // exclusion, not the neutral's averaging.
            "--anchor-hold-ms",
            "0",
            "--out",
            s(&out),
        ];
        args.extend(extra);
        let err = solved(&args);
        (out, err)
    };
    let (clean, _) = solve(&d.join("shot/markers.usda"), "clean.usda", &[]);
    let (bad, _) = solve(&loose, "bad.usda", &[]);
    let (fixed, err) = solve(&loose, "fixed.usda", &["--exclude-markers", "lipL_01"]);
    assert!(
        err.contains("1 marker(s) left out of the shot: lipL_01"),
        "{err}"
    );
    let truth = d.join("shot/truth_weights.usda");
    let fit = |layer: &Path| {
        let c = compare(layer, &truth);
        (
            c["mae"].as_f64().unwrap(),
            c["marker_rmse_mm"].as_f64().unwrap(),
        )
    };
    let ((m_clean, r_clean), (m_bad, r_bad), (m_fixed, r_fixed)) =
        (fit(&clean), fit(&bad), fit(&fixed));
    assert!(
        m_bad > m_clean + 0.003,
        "the loose marker did not hurt: {m_bad} vs {m_clean}"
    );
    assert!(
        m_fixed < m_bad - 0.0015,
        "leaving it out did not help: {m_fixed} vs {m_bad} (clean {m_clean})"
    );
    // `fdls compare` aligns as the layer recorded, so it leaves the marker out too.
    assert!(
        r_fixed < r_clean + 0.03 && r_bad > r_clean + 0.1,
        "marker RMSE {r_fixed} left out, {r_bad} loose, {r_clean} clean"
    );
    let settings = json(&usdref(&["settings", s(&fixed)]));
    assert_eq!(settings["excludeMarkers"], "lipL_01", "{settings}");
    // A pattern that matches no marker is refused, naming the flag and the file.
    let refused = qp_args(
        d,
        &loose,
        &d.join("x.usda"),
        &["--exclude-markers", "lipX*"],
    );
    fdls_fails(
        &refused.iter().map(String::as_str).collect::<Vec<_>>(),
        &[
            "--exclude-markers",
            "\"lipX*\"",
            "markers_neutral.usda",
            "matches none",
        ],
    );
}

/// `fdls compare` names the worst channels and which way each errs, and says
/// which way blinks miss: a truth copy with one lid 0.2 short reads as that.
#[test]
fn compare_names_the_worst_channels_and_which_way_they_err() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let truth = d.join("shot/truth_weights.usda");
    let short = d.join("short_blink.usda");
    usdref(&["offset-channel", s(&truth), s(&short), "eyeBlink_L", "-0.2"]);
    let c = compare(&short, &truth);
    let by_error = c["channels_by_error"].as_array().unwrap();
    assert_eq!(by_error.len() as u64, c["channels"].as_u64().unwrap());
    assert_eq!(by_error[0]["channel"], "eyeBlink_L");
    let worst = |k: &str| by_error[0][k].as_f64().unwrap();
    assert!((worst("mae") - 0.2).abs() < 1e-6, "{}", by_error[0]);
    assert!((worst("bias") + 0.2).abs() < 1e-6, "{}", by_error[0]);
    assert!(by_error[1]["mae"].as_f64().unwrap() < 1e-9);
    // The per-channel errors make up the whole.
    let mean = by_error
        .iter()
        .map(|e| e["mae"].as_f64().unwrap())
        .sum::<f64>()
        / by_error.len() as f64;
    assert!((mean - c["mae"].as_f64().unwrap()).abs() < 1e-9);
    // Only the left lid is short, so the peaks err by 0.2 or nothing, all low.
    let (err, bias) = (
        c["blink_peak_error"].as_f64().unwrap(),
        c["blink_peak_bias"].as_f64().unwrap(),
    );
    assert!(err > 0.05 && err < 0.2 + 1e-6, "{err}");
    assert!((bias + err).abs() < 1e-9, "{bias} vs {err}");
    let text = fdls_ok(&["compare", "--solve", s(&short), "--truth", s(&truth)]);
    assert!(
        text.contains("worst channels, MAE (mean error): eyeBlink_L 0.200 (-0.200)"),
        "{text}"
    );
}

/// The sample's shot with lipL_01 jumped 13 mm to the neighbouring dot on
/// 1041-1043 (usd-core), in `d`.
pub(crate) fn popped_sample_shot(d: &Path) -> std::path::PathBuf {
    let popped = d.join("popped.usda");
    usdref(&[
        "transform-shot",
        s(&d.join("shot/markers.usda")),
        s(&popped),
        "pop:lipL_01",
    ]);
    popped
}

/// How far the layers `on` and `off` in `d` are from `clean` (the largest
/// weight difference), asserting `on` within `within` and `off` beyond `beyond`.
pub(crate) fn closer_with_glitches_out(d: &Path, clean: &Path, (within, beyond): (f64, f64)) {
    let off_by = |layer: &str| compare(&d.join(layer), clean)["max_abs"].as_f64().unwrap();
    let (with, without) = (off_by("on.usda"), off_by("off.usda"));
    assert!(
        with < within && without > beyond,
        "max |w - clean| {with} against {without}"
    );
}

/// `fdls --json` of `args`: its outcome and stderr, asserting success.
pub(crate) fn outcome_and_log(args: &[&str]) -> (serde_json::Value, String) {
    let mut all = vec!["--json"];
    all.extend_from_slice(args);
    let o = fdls(&all);
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "failed:\n{err}");
    (json(&String::from_utf8_lossy(&o.stdout)), err)
}

/// The glitches an outcome lists: (marker, frames).
pub(crate) fn glitches_of(outcome: &serde_json::Value) -> Vec<(String, Vec<f64>)> {
    outcome["glitches"]
        .as_array()
        .unwrap()
        .iter()
        .map(|g| {
            assert!(g["worst_mm"].as_f64().unwrap() > 10.0, "{g}");
            (
                g["marker"].as_str().unwrap().to_string(),
                g["frames"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|f| f.as_f64().unwrap())
                    .collect(),
            )
        })
        .collect()
}

#[test]
fn a_tracking_glitch_is_left_out_of_its_frames_and_named() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let popped = popped_sample_shot(d);
    let (clean, _) = solve(
        d,
        &d.join("shot/markers.usda"),
        "clean.usda",
        &["--neutral-frame", "1001"],
    );
    let run = |out: &str, extra: &[&str]| {
        let mut flags = vec!["--neutral-frame", "1001"];
        flags.extend_from_slice(extra);
        let args = qp_args(d, &popped, &d.join(out), &flags);
        outcome_and_log(&args.iter().map(String::as_str).collect::<Vec<_>>())
    };
    let (on, log) = run("on.usda", &[]);
    assert_eq!(
        glitches_of(&on),
        vec![("lipL_01".to_string(), vec![1041.0, 1042.0, 1043.0])]
    );
    assert!(
        log.contains("tracking glitch: lipL_01 on 3 frame(s) (1041-1043), up to 1"),
        "{log}"
    );
    let (off, _) = run("off.usda", &["--glitch-mm", "0"]);
    assert!(glitches_of(&off).is_empty());
    // The frames it touched solve as the clean shot's do; left in, the
    // jump had bent the mouth channels.
    closer_with_glitches_out(d, &clean, (0.1, 0.3));
    // usd-core reads the threshold each layer recorded.
    for (layer, mm) in [("on.usda", "8"), ("off.usda", "0")] {
        let settings = json(&usdref(&["settings", s(&d.join(layer))]));
        assert_eq!(settings["glitchMm"], mm, "{layer}: {settings}");
    }
    // Fine-tuning the mouth on the lips leaves the glitch out too (the
    // threshold the solve recorded), and fits the clean shot's frames.
    let finetune = |solve: &Path, shot: &Path, out: &str, extra: &[&str]| {
        let out = d.join(out);
        let (puppet, markers) = (d.join("puppet.usda"), d.join("markers_neutral.usda"));
        let mut args = vec!["finetune", "--puppet", s(&puppet), "--markers", s(&markers)];
        args.extend([
            "--shot",
            s(shot),
            "--solve",
            s(solve),
            "--channels",
            "mouth*",
        ]);
        args.extend(["--marker-set", "lip*", "--out", s(&out)]);
        args.extend_from_slice(extra);
        let o = fdls(&args);
        let err = String::from_utf8_lossy(&o.stderr).into_owned();
        assert!(o.status.success(), "finetune failed:\n{err}");
        (out, err)
    };
    let (tuned_clean, _) = finetune(&clean, &d.join("shot/markers.usda"), "ft_clean.usda", &[]);
    let (tuned, log) = finetune(&d.join("on.usda"), &popped, "ft_on.usda", &[]);
    assert!(
        log.contains("tracking glitch: lipL_01 on 3 frame(s) (1041-1043)"),
        "{log}"
    );
    let (tuned_in, _) = finetune(
        &d.join("on.usda"),
        &popped,
        "ft_off.usda",
        &["--glitch-mm", "0"],
    );
    let off_tuned = |layer: &Path| compare(layer, &tuned_clean)["max_abs"].as_f64().unwrap();
    let (with, without) = (off_tuned(&tuned), off_tuned(&tuned_in));
    assert!(
        with < 0.1 && without > 0.3,
        "fine-tuned: {with} against {without}"
    );
    fdls_fails(
        &qp_args(d, &popped, &d.join("bad.usda"), &["--glitch-mm=-1"])
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
        &["--glitch-mm must be 0 (off) or a number of millimetres up to 1000"],
    );
}
