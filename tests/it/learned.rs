//! The learned solver end to end through the `fdls` binary.

use crate::util::*;
use std::path::{Path, PathBuf};

fn train_sample(d: &Path, out: &str) -> std::path::PathBuf {
    train_sample_seeded(d, out, "7")
}

fn weights(layer: &Path, frames: &str) -> (Vec<String>, serde_json::Value) {
    let r = json(&usdref(&[
        "read-composed",
        s(layer),
        "/Face/Skel/Anim",
        frames,
    ]));
    (
        r["channels"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c.as_str().unwrap().to_string())
            .collect(),
        r["weights"].clone(),
    )
}

#[test]
fn training_is_deterministic_for_a_seed() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let a = train_sample(d, "a");
    let b = train_sample(d, "b");
    for f in ["model.safetensors", "manifest.json"] {
        assert_eq!(
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
            "{f} differs between identical runs"
        );
    }
    let m = json(&std::fs::read_to_string(a.join("manifest.json")).unwrap());
    assert_eq!(
        m["regions"].as_array().unwrap().len(),
        6,
        "the sample has no eyeball channels: six regions"
    );
    let jaw = m["regions"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["region"] == "jaw")
        .unwrap();
    assert!(jaw["channels"]
        .as_array()
        .unwrap()
        .iter()
        .any(|c| c == "jawOpen"));
    for r in m["regions"].as_array().unwrap() {
        assert!(
            r["markers"]
                .as_array()
                .unwrap()
                .iter()
                .any(|x| x == "noseBridge"),
            "every region sees the nose bridge"
        );
        assert!(!r["curve"].as_array().unwrap().is_empty());
    }
    assert!(m["samples"]["salient"].as_u64().unwrap() < m["samples"]["total"].as_u64().unwrap());
    // Another seed gives another model.
    let c = train_sample_seeded(d, "c", "8");
    assert_ne!(
        std::fs::read(a.join("model.safetensors")).unwrap(),
        std::fs::read(c.join("model.safetensors")).unwrap()
    );
}

/// The learned solve of the sample's shot aligned on 1001, with `flags`.
fn sample_learned_solve(m: &Path, shot: &Path, flags: &[&str], out: &Path) {
    fdls_ok(&learned_solve_args(m, shot, "1001", out, flags));
}

#[test]
fn jaw_layer_drives_lower_face_lips_and_cheek_only() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let m = train_sample(d, "m");
    let shot = d.join("shot/markers.usda");
    let raw = d.join("raw.usda");
    sample_learned_solve(&m, &shot, &["--raw"], &raw);
    let frames: Vec<String> = (1001..=1120).map(|f| f.to_string()).collect();
    let frames = frames.join(",");
    let jaw = d.join("jaw_edit.usda");
    usdref(&[
        "author-edit",
        s(&jaw),
        s(&raw),
        "/Face/Skel/Anim",
        "jawOpen",
        "0.9",
        &frames,
    ]);
    let edited = d.join("edited.usda");
    sample_learned_solve(&m, &shot, &["--jaw", s(&jaw), "--raw"], &edited);
    let (names, a) = weights(&raw, &frames);
    let (_, b) = weights(&edited, &frames);
    let idx = |n: &str| names.iter().position(|x| x == n).unwrap();
    let mut changed = std::collections::BTreeMap::new();
    for f in frames.split(',') {
        let (wa, wb) = (a[f].as_array().unwrap(), b[f].as_array().unwrap());
        assert!(
            (wb[idx("jawOpen")].as_f64().unwrap() - 0.9).abs() < 1e-6,
            "frame {f}: the jaw layer's value is used"
        );
        for (c, n) in names.iter().enumerate() {
            if wa[c] != wb[c] {
                *changed.entry(n.clone()).or_insert(0) += 1;
            }
        }
    }
    // Upper face and eyelids do not see the jaw: bit-identical.
    for n in [
        "browDown_L",
        "browDown_R",
        "browInnerUp_L",
        "browInnerUp_R",
        "eyeBlink_L",
        "eyeBlink_R",
    ] {
        assert!(
            !changed.contains_key(n),
            "{n} changed with the jaw: {changed:?}"
        );
    }
    // Lower face, lips and cheek are conditioned on it.
    for n in [
        "mouthSmile_L",
        "mouthSmile_R",
        "mouthFunnel",
        "mouthPucker",
        "cheekPuff_L",
        "cheekPuff_R",
    ] {
        assert!(
            changed.get(n).copied().unwrap_or(0) > 60,
            "{n} ignores the jaw: {changed:?}"
        );
    }
    // The other jaw channels come from the layer too (it copied the raw solve's).
    assert!(!changed.contains_key("jawLeft"));
    // The refined solve keeps the jaw layer's values exactly.
    let refined = d.join("refined.usda");
    sample_learned_solve(&m, &shot, &["--jaw", s(&jaw)], &refined);
    let (_, r) = weights(&refined, &frames);
    for f in frames.split(',') {
        let v = r[f][idx("jawOpen")].as_f64().unwrap();
        assert!((v - 0.9).abs() < 1e-6, "frame {f}: refined jawOpen {v}");
    }
    // The layer records, as usd-core reads it, where the networks ran and
    // whether the track was re-stabilised (so chunks solved with and
    // without it are not merged as one solve).
    let settings =
        |layer: &Path| json(&c3dref(&["layer-data", s(layer)]))["fdls"]["settings"].clone();
    let on = settings(&refined);
    assert_eq!(on["restabilise"], "on", "{on}");
    assert_eq!(on["device"], "cpu", "{on}");
    let fixed = d.join("no_restabilise.usda");
    sample_learned_solve(&m, &shot, &["--no-restabilise"], &fixed);
    assert_eq!(settings(&fixed)["restabilise"], "off");
}

/// `fdls rig coverage --model` reads each channel alone as `fdls solve`
/// does: on a track of the puppet's own markers holding each channel at each
/// level (deformed by UsdSkel, through usd-core), the solve's weight in the
/// middle of every hold is the coverage's, exactly without the rigid
/// re-stabilisation and within 0.02 with it; with `--exclude-markers`, as
/// the solve reads the track with those markers lost. A model for another
/// puppet is refused.
#[test]
fn coverage_reads_each_channel_alone_as_the_solve_does() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let m = train_sample(d, "m");
    let (puppet, markers) = (d.join("puppet.usda"), d.join("markers_neutral.usda"));
    let coverage = [
        "rig",
        "coverage",
        "--puppet",
        s(&puppet),
        "--markers",
        s(&markers),
    ];
    let with_model = [&coverage[..], &["--model", s(&m)]].concat();
    let text = fdls_ok(&with_model);
    assert!(
        text.contains("reads of each channel alone") && text.contains("read short"),
        "{text}"
    );
    let hold = 24;
    let lost = "eyeL_01,eyeL_02";
    let mut read = Vec::new();
    for (k, lost) in ["", lost].into_iter().enumerate() {
        let mut args = with_model.clone();
        if !lost.is_empty() {
            args.extend(["--exclude-markers", lost]);
        }
        let reads = fdls_json(&args)["model_reads"].clone();
        let levels: Vec<f64> = serde_json::from_value(reads["levels"].clone()).unwrap();
        assert_eq!(levels, [0.25, 0.5, 1.0], "{reads}");
        let held = d.join(format!("held{k}.usda"));
        let hold_text = hold.to_string();
        let written = json(&usdref(&[
            "held-poses",
            s(&puppet),
            s(&markers),
            "0.25,0.5,1",
            &hold_text,
            s(&held),
            lost,
        ]));
        // Without a head to re-stabilise exactly; with it (the default) nearly.
        let runs: &[(&[&str], f64)] = if lost.is_empty() {
            &[(&["--no-restabilise"], 1e-3), (&[], 0.02)]
        } else {
            &[(&["--no-restabilise"], 1e-3)]
        };
        for &(flags, within) in runs {
            let pairs = held_reads(d, (&m, &held), (&written, &reads), (hold, flags));
            let worst = pairs.iter().map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
            assert!(
                worst < within,
                "{lost} {flags:?}: the solve differs by {worst}"
            );
            if !flags.is_empty() {
                read.push(pairs);
            }
        }
    }
    // Losing the left eye's markers changes what is read.
    let moved = read[0].iter().zip(&read[1]).map(|(a, b)| (a.1 - b.1).abs());
    let moved = moved.fold(0.0, f64::max);
    assert!(moved > 0.02, "losing {lost} moved no read ({moved})");
    let edited = d.join("puppet_edit.usda");
    usdref(&["edit-puppet", s(&puppet), s(&edited), "mouthSmile_L", "1.2"]);
    let mut other = with_model.clone();
    other[3] = s(&edited);
    fdls_fails(&other, &[s(&m), "fingerprint", "retrain"]);
}

/// The default learned solve of a `held-poses` track: for every channel and
/// level (in the order `written` lists them), the solved weight in the
/// middle of its hold, and the refined read that coverage's `reads` gave.
fn held_reads(
    d: &Path,
    (m, held): (&Path, &Path),
    (written, reads): (&serde_json::Value, &serde_json::Value),
    (hold, flags): (usize, &[&str]),
) -> Vec<(f64, f64)> {
    let out = d.join("held_solve.usda");
    fdls_ok(&learned_solve_args(m, held, "1001", &out, flags));
    let channels = written["channels"].as_array().unwrap();
    let levels = reads["levels"].as_array().unwrap().len();
    let said = reads["channels"].as_array().unwrap();
    assert_eq!(channels.len(), said.len());
    let frames: Vec<String> = (0..channels.len() * levels)
        .map(|k| (1001 + (1 + k) * hold + hold / 2).to_string())
        .collect();
    let (names, w) = weights(&out, &frames.join(","));
    let mut pairs = Vec::new();
    for (c, name) in channels.iter().enumerate() {
        let read = said.iter().find(|r| &r["name"] == name).unwrap();
        let at = names.iter().position(|n| n == name).unwrap();
        for l in 0..levels {
            let solved = w[&frames[c * levels + l]][at].as_f64().unwrap();
            pairs.push((solved, read["refined"][l].as_f64().unwrap()));
        }
    }
    pairs
}

#[test]
fn a_model_is_refused_for_another_puppet() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let m = train_sample(d, "m");
    let edited = d.join("puppet_edit.usda");
    usdref(&[
        "edit-puppet",
        s(&d.join("puppet.usda")),
        s(&edited),
        "mouthSmile_L",
        "1.2",
    ]);
    fdls_fails(
        &[
            "solve",
            "--model",
            s(&m),
            "--puppet",
            s(&edited),
            "--markers",
            s(&d.join("markers_neutral.usda")),
            "--shot",
            s(&d.join("shot/markers.usda")),
            "--out",
            s(&d.join("o.usda")),
        ],
        &["fingerprint", "retrain"],
    );
    fdls_fails(
        &[
            "solve",
            "--model",
            s(&d.join("nomodel")),
            "--shot",
            s(&d.join("shot/markers.usda")),
            "--out",
            s(&d.join("o.usda")),
        ],
        &["nomodel", "manifest.json"],
    );
    // A GPU this build lacks is a clear error, before anything is written;
    // the matching solve has no networks to move.
    let (shot, out) = (d.join("shot/markers.usda"), d.join("o.usda"));
    let (puppet, markers) = (d.join("puppet.usda"), d.join("markers_neutral.usda"));
    let solve = ["solve", "--shot", s(&shot), "--out", s(&out)];
    if !fdls::net::device::CUDA_BUILT {
        let args = [&solve[..], &["--model", s(&m), "--device", "cuda:0"]].concat();
        fdls_fails(
            &args,
            &["--device cuda:0", "built without CUDA", "--features cuda"],
        );
    }
    let args = [
        &solve[..],
        &[
            "--puppet",
            s(&puppet),
            "--markers",
            s(&markers),
            "--device",
            "cuda",
        ],
    ]
    .concat();
    fdls_fails(&args, &["--device cuda:0", "matching solve"]);
    let m_gpu = d.join("m_gpu");
    if !fdls::net::device::CUDA_BUILT {
        let train = [
            "train",
            "--puppet",
            s(&puppet),
            "--markers",
            s(&markers),
            "--out",
            s(&m_gpu),
            "--device",
            "cuda:1",
        ];
        fdls_fails(&train, &["--device cuda:1", "built without CUDA"]);
        assert!(!m_gpu.exists(), "a refused training wrote its model folder");
    }
    assert!(!d.join("o.usda").exists());
    // A flipped bit in the weights is refused, and --skip-if-current retrains.
    let weights = m.join("model.safetensors");
    let good = std::fs::read(&weights).unwrap();
    let mut bad = good.clone();
    let at = bad.len() - 9;
    bad[at] ^= 0x10;
    std::fs::write(&weights, &bad).unwrap();
    fdls_fails(
        &[
            "solve",
            "--model",
            s(&m),
            "--shot",
            s(&d.join("shot/markers.usda")),
            "--out",
            s(&d.join("o.usda")),
        ],
        &["model.safetensors", "does not match its manifest"],
    );
    let out = fdls(&[
        "train",
        "--puppet",
        s(&d.join("puppet.usda")),
        "--markers",
        s(&d.join("markers_neutral.usda")),
        "--rom",
        s(&d.join("rom.usda")),
        "--seed",
        "7",
        "--skip-if-current",
        "--out",
        s(&m),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("do not match the manifest"), "{err}");
    assert_eq!(
        std::fs::read(&weights).unwrap(),
        good,
        "retrained to the same weights"
    );
}

#[test]
#[cfg_attr(not(ict_data), ignore = "needs ../shared/ict-face")]
fn ict_learned_solve_beats_the_matching_solve() {
    let ict = ict();
    let dir = tmp();
    let m = dir.path().join("model");
    let t = std::time::Instant::now();
    let trained = fdls_json(&[
        "train",
        "--puppet",
        s(&ict.join("puppet.usdc")),
        "--markers",
        s(&ict.join("markers_neutral.usda")),
        "--rom",
        s(&ict.join("rom/rom.usda")),
        "--out",
        s(&m),
    ]);
    eprintln!("ICT training took {:.0} s", t.elapsed().as_secs_f64());
    // The ICT puppet has ARKit's eye-look channels: its dense mixtures draw
    // one gaze for both eyes, so eyeLookIn/Out are not mirror pairs (22 less 2).
    let man = json(&std::fs::read_to_string(m.join("manifest.json")).unwrap());
    let dense = &man["samples"]["dense"];
    assert_eq!(dense["shared_gaze"], true, "{dense}");
    assert_eq!(dense["mirror_pairs"], 20, "{dense}");
    // (shot, file, anchor frame, matching-solve MAE and jitter (scipy reference / fdls qp), bound)
    for (shot, file, frame, qp_mae, qp_jitter, bound) in [
        ("sh010", "markers.usda", "1001", 0.052, 0.063, 0.04),
        ("sh040", "markers.usda", "1023", 0.071, 0.108, 0.04),
        ("sh050", "markers.usda", "1224", 0.079, 0.091, 0.04),
        ("sh020", "markers.abc", "1001", 0.049, 0.082, 0.049),
        ("sh030", "markers.abc", "1001", 0.069, 0.068, 0.045),
    ] {
        let out = dir.path().join(format!("{shot}.usda"));
        let track = ict.join(format!("shots/{shot}/{file}"));
        fdls_ok(&learned_solve_args(&m, &track, frame, &out, &[]));
        let truth = ict.join(format!("shots/{shot}/truth_weights.usda"));
        let e = compare(&out, &truth);
        let (mae, jitter) = (e["mae"].as_f64().unwrap(), e["jitter"].as_f64().unwrap());
        eprintln!("{shot}: learned MAE {mae:.4} jitter {jitter:.4}");
        assert!(
            mae < qp_mae,
            "{shot}: learned MAE {mae} not below the matching solve's {qp_mae}"
        );
        assert!(mae < bound, "{shot}: learned MAE {mae} above {bound}");
        assert!(
            jitter < qp_jitter,
            "{shot}: learned jitter {jitter} not below the matching solve's {qp_jitter}"
        );
        if shot == "sh010" {
            // The blinks are smoothed on a shorter time scale than the rest
            // by default; with every channel alike their peaks read shorter,
            // and each layer records which it did.
            let alike = dir.path().join("alike.usda");
            fdls_ok(&learned_solve_args(
                &m,
                &track,
                frame,
                &alike,
                &["--channel-smooth", "none"],
            ));
            let ea = compare(&alike, &truth);
            let blink = |e: &serde_json::Value| e["blink_peak_error"].as_f64().unwrap();
            assert!(blink(&e) < blink(&ea) - 0.005, "{e} against {ea}");
            for (layer, want) in [(&out, "blinks"), (&alike, "none")] {
                let settings = json(&usdref(&["settings", s(layer)]));
                assert_eq!(settings["channelSmooth"], want, "{settings}");
                // The prior's blink default, whatever the temporal term's.
                assert_eq!(settings["channelPrior"], "blinks", "{settings}");
                // And the gaze hold that comes with it, so a nightly re-solve
                // sees a layer from before it.
                assert_eq!(settings["gazeHold"], "blink 0.15, open 0.2 s", "{settings}");
            }
            let sh010 = ict.join("shots/sh010/markers.usda");
            // A solve of sh010's `frames` into `out`, as the command line has it.
            fn frames_of<'a>(
                m: &'a str,
                shot: &'a str,
                frames: &'a str,
                out: &'a str,
            ) -> [&'a str; 11] {
                let n = "--neutral-frame";
                [
                    "solve", "--model", m, "--shot", shot, n, "1001", "--frames", frames, "--out",
                    out,
                ]
            }
            // lipL_03 is occluded on 1100-1120: those frames stay accurate.
            let occ = dir.path().join("occ.usda");
            fdls_ok(&frames_of(s(&m), s(&sh010), "1100-1120", s(&occ)));
            let eo = compare(&occ, &truth);
            assert!(
                eo["mae"].as_f64().unwrap() < 1.5 * mae + 0.005,
                "occluded frames: {eo} vs {mae}"
            );
            // Frames past the shot's end are refused, as by the matching
            // solve, not quietly left out of the layer.
            fdls_fails(
                &frames_of(
                    s(&m),
                    s(&sh010),
                    "1200-1300",
                    s(&dir.path().join("past_end.usda")),
                ),
                &["markers.usda", "\"1200-1300\"", "60 frame(s)", "1001-1240"],
            );
        }
    }
    ict_refinement_is_exact(&ict, &m, dir.path());
    ict_reads_alone(&ict, &m, &trained);
    ict_real_performance(&ict, &m, dir.path());
    ict_optical_capture(&ict, &m, dir.path());
    ict_artist_loop(&ict, &m, dir.path());
}

/// What the default ICT model reads of each channel alone: the jaw as it
/// is, and the gaze at half a weight well short (its motion at the lid
/// markers is small beside the 0.6 mm the networks trained under); the
/// training's outcome (`trained`) named the short ones as coverage does.
fn ict_reads_alone(ict: &Path, m: &Path, trained: &serde_json::Value) {
    let reads = fdls_json(&[
        "rig",
        "coverage",
        "--puppet",
        s(&ict.join("puppet.usdc")),
        "--markers",
        s(&ict.join("markers_neutral.usda")),
        "--model",
        s(m),
    ])["model_reads"]
        .clone();
    let refined = |name: &str| -> Vec<f64> {
        let c = reads["channels"].as_array().unwrap().iter();
        let r = c.clone().find(|r| r["name"] == name).unwrap();
        serde_json::from_value(r["refined"].clone()).unwrap()
    };
    for (l, r) in [0.25, 0.5, 1.0].iter().zip(refined("jawOpen")) {
        assert!((r - l).abs() < 0.03, "jawOpen at {l} reads {r}: {reads}");
    }
    let (up, blink) = (refined("eyeLookUp_L"), refined("eyeBlink_R"));
    assert!(up[1] < 0.25 && up[2] > 0.6, "eyeLookUp_L: {up:?}");
    assert!(blink[2] > 0.8, "eyeBlink_R: {blink:?}");
    let short: Vec<(&str, f64)> = reads["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            (
                c["name"].as_str().unwrap(),
                c["refined"][1].as_f64().unwrap(),
            )
        })
        .filter(|&(_, r)| r < 0.25)
        .collect();
    let said: Vec<(&str, f64)> = trained["read_short"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| (c["name"].as_str().unwrap(), c["read"].as_f64().unwrap()))
        .collect();
    assert!(short.iter().any(|&(n, _)| n == "eyeLookUp_L"), "{short:?}");
    assert_eq!(short.len(), said.len(), "training's outcome: {trained}");
    for ((a, x), (b, y)) in short.iter().zip(&said) {
        assert!(a == b && (x - y).abs() < 1e-6, "{a} {x} / {b} {y}");
    }
}

/// sh070, the real take by another actor as a world-space optical capture:
/// stabilised and aligned on the day's calibration take, the default learned
/// solve meets the issue's figure.
fn ict_optical_capture(ict: &Path, m: &Path, d: &Path) {
    let out = d.join("sh070.usda");
    fdls_ok(&[
        "solve",
        "--model",
        s(m),
        "--shot",
        s(&ict.join("shots/sh070/markers.c3d")),
        "--calibration",
        s(&ict.join("shots/sh070/calib_neutral.c3d")),
        "--stabilise",
        "--out",
        s(&out),
    ]);
    let e = compare(&out, &ict.join("shots/sh070/truth_weights.usda"));
    eprintln!("sh070 learned: {e}");
    assert!(e["mae"].as_f64().unwrap() <= 0.060, "sh070 learned: {e}");
}

/// The learned solve's per-frame MAP fit and its temporal solve on sh040,
/// with the left blink's prior 5× the others' and the right's at its
/// default, against cvxpy/Clarabel, rebuilt from the puppet's basis.
fn ict_refinement_is_exact(ict: &Path, m: &Path, d: &Path) {
    let (problem, shot) = (d.join("refine.json"), ict.join("shots/sh040/markers.usda"));
    let refined = d.join("refined.usda");
    fdls_ok(&learned_solve_args(
        m,
        &shot,
        "1023",
        &refined,
        &[
            "--channel-prior",
            "blinks;eyeBlink_L=5",
            "--export-problem",
            s(&problem),
        ],
    ));
    // The reference solves with the α per channel the solve used.
    let doc = json(&std::fs::read_to_string(&problem).unwrap());
    let names: Vec<&str> = doc["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_str().unwrap())
        .collect();
    let alpha = &doc["blocks"][0]["alpha"];
    for (c, name) in names.iter().enumerate() {
        // The blink default (2.5× the default α of 20), then 5× on the left.
        let want = match *name {
            "eyeBlink_L" => 100.0,
            "eyeBlink_R" => 50.0,
            _ => 20.0,
        };
        assert_eq!(alpha[c].as_f64(), Some(want), "α of {name}: {alpha}");
    }
    // By default the blinks keep α 50 (2.5× the default 20) and the others 20.
    let by_default = d.join("refine_default.json");
    fdls_ok(&learned_solve_args(
        m,
        &shot,
        "1023",
        &d.join("refined_default.usda"),
        &["--export-problem", s(&by_default)],
    ));
    let doc_default = json(&std::fs::read_to_string(&by_default).unwrap());
    for (c, name) in names.iter().enumerate() {
        let want = if name.starts_with("eyeBlink") {
            50.0
        } else {
            20.0
        };
        let alpha = &doc_default["blocks"][0]["alpha"];
        assert_eq!(
            alpha[c].as_f64(),
            Some(want),
            "default α of {name}: {alpha}"
        );
    }
    // The blink default holds the gaze through blinks: against the same α
    // typed without it, the prior differs on the eye-look channels of the
    // frames whose eye closes, and nowhere else.
    let unheld = d.join("refine_unheld.json");
    fdls_ok(&learned_solve_args(
        m,
        &shot,
        "1023",
        &d.join("refined_unheld.usda"),
        &[
            "--channel-prior",
            "eyeBlink*=2.5",
            "--export-problem",
            s(&unheld),
        ],
    ));
    let doc_unheld = json(&std::fs::read_to_string(&unheld).unwrap());
    let (held, free) = (
        &doc_default["blocks"][0]["w_net"],
        &doc_unheld["blocks"][0]["w_net"],
    );
    let per_frame = &doc_unheld["blocks"][0]["per_frame"];
    let closed_frames = (0..held.as_array().unwrap().len())
        .filter(|&f| {
            let row = |v: &serde_json::Value, c: usize| v[f][c].as_f64().unwrap();
            let closing = names
                .iter()
                .enumerate()
                .any(|(c, n)| n.starts_with("eyeBlink") && row(per_frame, c) > 0.15);
            let mut moved = false;
            for (c, n) in names.iter().enumerate() {
                let differs = (row(held, c) - row(free, c)).abs() > 1e-9;
                assert!(
                    !differs || (closing && n.starts_with("eyeLook")),
                    "frame {f}: the prior of {n} moved"
                );
                moved |= differs;
            }
            moved
        })
        .count();
    assert!(
        closed_frames >= 6,
        "the gaze held on {closed_frames} frames"
    );
    let r = qpref(&["check-refinement", s(&problem)]);
    eprintln!("sh040 refinement vs Clarabel: {r}");
    assert!(r["blocks"].as_u64().unwrap() >= 1, "{r}");
    for gap in ["per_frame_gap", "temporal_gap"] {
        // fdls's objective minus the reference's, relative: at most 1e-6 above it.
        assert!(r[gap].as_f64().unwrap() <= 1e-6, "{gap}: {r}");
    }
    for diff in ["per_frame_max_diff", "temporal_max_diff"] {
        assert!(r[diff].as_f64().unwrap() < 1e-4, "{diff}: {r}");
    }
    assert!(r["kkt"].as_f64().unwrap() < 1e-6, "KKT: {r}");
    // A channel prior naming no channel, or without its factor, is refused.
    let refused = d.join("refused.usda");
    for (prior, why) in [
        ("eyeBlnk*=5", "\"eyeBlnk*\" matches none"),
        ("eyeBlink*", "CHANNELS=FACTOR"),
        ("eyeBlink*=-1", "positive"),
    ] {
        fdls_fails(
            &learned_solve_args(m, &shot, "1023", &refused, &["--channel-prior", prior]),
            &["--channel-prior", why],
        );
    }
    assert!(!refused.exists());
}

/// sh060, the real actor's take: the default learned solve meets the figures
/// the README states, and the networks' raw output (`--raw`) does not.
fn ict_real_performance(ict: &Path, m: &Path, d: &Path) {
    let truth = ict.join("shots/sh060/truth_weights.usda");
    let shot = ict.join("shots/sh060/markers.usda");
    let mut figures = Vec::new();
    // The default solve, `--raw`, and the default through candle's forward
    // pass (what CPUs without AVX2 run; AVX-512 and AVX2 ones run the fused kernel).
    let (none, candle) = (&[][..], &[("FDLS_CPU_KERNEL", "candle")][..]);
    let runs = [(&[][..], none), (&["--raw"][..], none), (&[][..], candle)];
    for (k, (flags, vars)) in runs.into_iter().enumerate() {
        let out = d.join(format!("sh060_{k}.usda"));
        fdls_ok_with_env(vars, &learned_solve_args(m, &shot, "1001", &out, flags));
        let e = compare(&out, &truth);
        eprintln!("sh060 {flags:?} {vars:?}: {e}");
        figures.push(e);
    }
    let (refined, raw) = (&figures[0], &figures[1]);
    let f = |e: &serde_json::Value, k: &str| e[k].as_f64().unwrap();
    // Both forward passes give the same solve to float rounding.
    let paths = compare(&d.join("sh060_2.usda"), &d.join("sh060_0.usda"));
    assert!(
        f(&paths, "max_abs") < 1e-4,
        "candle vs fused kernel: {paths}"
    );
    assert!(f(refined, "mae") <= 0.045, "sh060 MAE: {refined}");
    assert!(f(refined, "jitter") <= 0.0066, "sh060 jitter: {refined}");
    assert!(
        f(refined, "blink_peak_error") <= 0.15,
        "sh060 blinks: {refined}"
    );
    // The fit to the markers it solved on (re-stabilised), within the truth's own as tracked.
    assert!(
        f(refined, "marker_rmse_restabilised_mm") <= f(refined, "truth_marker_rmse_mm"),
        "sh060 marker fit: {refined}"
    );
    assert!(
        f(raw, "mae") > f(refined, "mae")
            && f(raw, "marker_rmse_mm") > f(refined, "marker_rmse_mm"),
        "raw {raw} vs {refined}"
    );
}

/// sh050 (the mask landed elsewhere that day): a second anchor at the frame
/// the report suggests, with that frame's truth weights, lowers the networks'
/// MAE (`--raw`: the default refinement's re-stabilisation already absorbs
/// most of the shift, and the anchor moves it by under 0.001); fine-tuning the mouth on the lip markers lowers the lip RMSE
/// on every frame and leaves every other channel bit-identical.
fn ict_artist_loop(ict: &std::path::Path, m: &std::path::Path, d: &std::path::Path) {
    let shot = ict.join("shots/sh050/markers.usda");
    let truth = ict.join("shots/sh050/truth_weights.usda");
    let a = d.join("sh050_anchors.usda");
    add_neutral_anchor(&a, "1224");
    let raw = d.join("sh050_raw.usda");
    fdls_ok(&[
        "solve",
        "--model",
        s(m),
        "--shot",
        s(&shot),
        "--anchors",
        s(&a),
        "--raw",
        "--out",
        s(&raw),
    ]);
    let one = compare(&raw, &truth)["mae"].as_f64().unwrap();
    let rep = d.join("sh050_report");
    let out = fdls_json(&[
        "report",
        "--model",
        s(m),
        "--shot",
        s(&shot),
        "--anchors",
        s(&a),
        "--solve",
        s(&raw),
        "--truth",
        s(&truth),
        "--out",
        s(&rep),
    ]);
    let frame = out["suggested_anchors"][0]
        .as_f64()
        .expect("a suggested frame")
        .to_string();
    fdls_ok(&[
        "anchor",
        "add",
        "--anchors",
        s(&a),
        "--frame",
        &frame,
        "--weights",
        s(&truth),
    ]);
    let two_layer = d.join("sh050_two.usda");
    fdls_ok(&[
        "solve",
        "--model",
        s(m),
        "--shot",
        s(&shot),
        "--anchors",
        s(&a),
        "--raw",
        "--out",
        s(&two_layer),
    ]);
    let two = compare(&two_layer, &truth)["mae"].as_f64().unwrap();
    eprintln!("sh050: learned MAE {one:.4} with the neutral anchor, {two:.4} with a second anchor at {frame}");
    assert!(
        two < one - 0.002,
        "a second anchor at {frame}: MAE {two} not below {one}"
    );
    // Fine-tune the mouth channels on the lip markers.
    let ft = d.join("sh050_ft.usda");
    fdls_ok(&[
        "finetune",
        "--model",
        s(m),
        "--shot",
        s(&shot),
        "--anchors",
        s(&a),
        "--solve",
        s(&two_layer),
        "--channels",
        "mouth*",
        "--marker-set",
        "lip*",
        "--out",
        s(&ft),
    ]);
    let rep2 = d.join("sh050_report2");
    fdls_ok(&[
        "report",
        "--model",
        s(m),
        "--shot",
        s(&shot),
        "--anchors",
        s(&a),
        "--solve",
        s(&two_layer),
        "--solve",
        s(&ft),
        "--marker-set",
        "lip*",
        "--out",
        s(&rep2),
    ]);
    let qc = json(&std::fs::read_to_string(rep2.join("qc.json")).unwrap());
    let before = qc["series"][1]["per_region"]["lip*"].as_array().unwrap();
    let after = qc["series"][2]["per_region"]["lip*"].as_array().unwrap();
    for (i, (b, a)) in before.iter().zip(after).enumerate() {
        let (b, a) = (b.as_f64().unwrap(), a.as_f64().unwrap());
        assert!(a < b, "frame index {i}: lip RMSE {b} -> {a} not lowered");
    }
    let v = |p: &std::path::Path| {
        json(&usdref(&[
            "read-composed",
            s(p),
            "/Face/Skel/Anim",
            "1001,1100,1240",
        ]))
    };
    let (sv, fv) = (v(&two_layer), v(&ft));
    let names = sv["channels"].as_array().unwrap();
    for f in ["1001", "1100", "1240"] {
        for (c, n) in names.iter().enumerate() {
            if !n.as_str().unwrap().starts_with("mouth") {
                assert_eq!(
                    sv["weights"][f][c], fv["weights"][f][c],
                    "frame {f} {n} changed"
                );
            }
        }
    }
}

/// A model trained on the sample's shot as baked pairs alone (its markers
/// and the weights that drove them), with `config`: the model directory
/// `d/name` and its manifest.
fn train_on_the_samples_pairs(d: &Path, name: &str, config: &str) -> (PathBuf, serde_json::Value) {
    let cfg = d.join(format!("{name}.toml"));
    std::fs::write(&cfg, config).unwrap();
    let m = d.join(name);
    let baked = format!(
        "{}={}",
        s(&d.join("shot/markers.usda")),
        s(&d.join("shot/truth_weights.usda"))
    );
    fdls_ok(&[
        "train",
        "--puppet",
        s(&d.join("puppet.usda")),
        "--markers",
        s(&d.join("markers_neutral.usda")),
        "--baked",
        &baked,
        "--no-facs",
        "--config",
        s(&cfg),
        "--out",
        s(&m),
    ]);
    let man = json(&std::fs::read_to_string(m.join("manifest.json")).unwrap());
    (m, man)
}

#[test]
fn noise_model_from_a_shot_and_baked_pairs_train() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let (p, mk, shot) = (
        d.join("puppet.usda"),
        d.join("markers_neutral.usda"),
        d.join("shot/markers.usda"),
    );
    // The sample's markers jitter by 0.15 mm (0.015 cm) on every axis.
    let noise = d.join("noise.json");
    fdls_ok(&[
        "noise",
        "--puppet",
        s(&p),
        "--markers",
        s(&mk),
        "--shot",
        s(&shot),
        "--neutral-frame",
        "1001",
        "--out",
        s(&noise),
    ]);
    let n = json(&std::fs::read_to_string(&noise).unwrap());
    let sig: Vec<f64> = n["sigma_mm"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e[1].as_f64().unwrap())
        .collect();
    let mut sorted = sig.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    assert!(
        sig.len() >= 30 && (0.1..0.3).contains(&median),
        "median jitter {median} mm from {} markers",
        sig.len()
    );
    // Train on baked pairs only (the shot and the weights that drove it), with that noise model.
    let (m, man) = train_on_the_samples_pairs(
        d,
        "baked_model",
        "noise_file = \"noise.json\"\nmax_epochs = 5\n",
    );
    // 120 frames, 6 of them with lipL_02 occluded: 114 complete pairs.
    assert_eq!(man["samples"]["baked"], 114);
    assert_eq!(man["samples"]["facs_one_hot"], 0);
    assert!(man["samples"]["noise"]
        .as_str()
        .unwrap()
        .ends_with("markers.usda"));
    assert!(man["inputs"]
        .as_array()
        .unwrap()
        .iter()
        .any(|i| i["role"] == "baked-weights"));
    // A shot as noisy as the training noise solves quietly; one with 0.6 mm
    // more jitter (0.06 cm) is named, with what to do about it.
    let noisy = d.join("noisy.usda");
    usdref(&["transform-shot", s(&shot), s(&noisy), "jitter:0.06"]);
    for (track, warned) in [(&shot, false), (&noisy, true)] {
        let out = fdls(&[
            "solve",
            "--model",
            s(&m),
            "--shot",
            s(track),
            "--out",
            s(&d.join("o.usda")),
        ]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{err}");
        let warning = format!("{}: the markers jitter", s(track));
        assert_eq!(err.contains(&warning), warned, "{err}");
        if warned {
            assert!(
                err.contains("mm the model was trained with")
                    && err.contains("`fdls noise`")
                    && err.contains("noise_file"),
                "{err}"
            );
        }
        // The QC report says the same, on the page and in qc.json; without
        // a model it gives the jitter alone.
        let (solved, qc) = (d.join("o.usda"), d.join("qc"));
        for model in [true, false] {
            let mut args = vec![
                "report",
                "--shot",
                s(track),
                "--solve",
                s(&solved),
                "--out",
                s(&qc),
            ];
            match model {
                true => args.extend(["--model", s(&m)]),
                false => args.extend(["--puppet", s(&p), "--markers", s(&mk)]),
            }
            fdls_ok(&args);
            let q = json(&std::fs::read_to_string(qc.join("qc.json")).unwrap());
            let page = std::fs::read_to_string(qc.join("index.html")).unwrap();
            let jitter: Vec<f64> = q["marker_jitter_mm"]
                .as_array()
                .unwrap()
                .iter()
                .map(|e| e[1].as_f64().unwrap())
                .collect();
            assert!(
                jitter.len() >= 30 && jitter.windows(2).all(|w| w[0] >= w[1]),
                "{jitter:?}"
            );
            assert!(page.contains(r#"<p id="jitter">"#));
            match model {
                true => {
                    let ratio = q["jitter_check"]["ratio"].as_f64().unwrap();
                    assert_eq!(ratio > 1.25, warned, "ratio {ratio}");
                    assert_eq!(
                        page.contains("noisier inputs than they learned from"),
                        warned
                    );
                }
                false => assert!(q["jitter_check"].is_null() && !page.contains("jitter-check")),
            }
        }
    }
    // Training and noise outputs never replace files fdls did not write.
    let theirs = d.join("theirs");
    std::fs::create_dir_all(&theirs).unwrap();
    std::fs::write(theirs.join("manifest.json"), "{\"artist\": true}").unwrap();
    fdls_fails(
        &[
            "train",
            "--puppet",
            s(&p),
            "--markers",
            s(&mk),
            "--out",
            s(&theirs),
        ],
        &["manifest.json", "not written by fdls"],
    );
    std::fs::write(d.join("notes.json"), "[1]").unwrap();
    fdls_fails(
        &[
            "noise",
            "--puppet",
            s(&p),
            "--markers",
            s(&mk),
            "--shot",
            s(&shot),
            "--out",
            s(&d.join("notes.json")),
        ],
        &["notes.json"],
    );
    // A bad config is refused with the file named.
    let cfg = d.join("cfg.toml");
    std::fs::write(&cfg, "hiden = 3\n").unwrap();
    fdls_fails(
        &[
            "train",
            "--puppet",
            s(&p),
            "--markers",
            s(&mk),
            "--config",
            s(&cfg),
            "--out",
            s(&d.join("x")),
        ],
        &["cfg.toml", "hiden"],
    );
    // Sizes and rates beyond any sane run are refused before anything is
    // allocated (not an abort for want of 186 GB, nor a NaN model).
    for (text, needle) in [
        ("hidden = 100000000\n", "hidden = 100000000"),
        ("hidden = 8192\nblocks = 64\n", "GB for the networks"),
        ("learning_rate = 1e30\n", "learning_rate"),
        ("noise_mm = nan\n", "noise_mm"),
        (
            "noise_scale_max = 0.5\n",
            "noise_scale_max = 0.5 must be a number in [1, 10]",
        ),
    ] {
        std::fs::write(&cfg, text).unwrap();
        let out = d.join("x");
        fdls_fails(
            &[
                "train",
                "--puppet",
                s(&p),
                "--markers",
                s(&mk),
                "--config",
                s(&cfg),
                "--out",
                s(&out),
            ],
            &["cfg.toml", needle],
        );
        assert!(!out.exists());
    }
}

#[test]
fn a_noise_conditioned_model_reads_a_noisier_shot_without_retraining() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let shot = d.join("shot/markers.usda");
    // The sample's markers read as jittering by 0.26 mm (`fdls noise`), under
    // the models' 0.3 mm noise model; a copy with 0.5 mm more (0.05 cm) is
    // about twice as noisy as that.
    let noisy = d.join("noisy.usda");
    usdref(&["transform-shot", s(&shot), s(&noisy), "jitter:0.05"]);
    let train = |name: &str, extra: &str| {
        let config = format!("noise_mm = 0.3\nmax_epochs = 4\n{extra}");
        train_on_the_samples_pairs(d, name, &config)
    };
    let (plain, plain_man) = train("plain", "");
    let (cond, cond_man) = train("conditioned", "noise_scale_max = 4\n");
    // A plain model's manifest is as before the setting existed; every
    // conditioned network reads one input more (ln s) than the plain one.
    assert!(plain_man["config"].get("noise_scale_max").is_none());
    assert_eq!(cond_man["config"]["noise_scale_max"], 4.0);
    let inputs = |m: &serde_json::Value| -> Vec<u64> {
        m["regions"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r["shape"]["inputs"].as_u64().unwrap())
            .collect()
    };
    let plus_one: Vec<u64> = inputs(&plain_man).iter().map(|i| i + 1).collect();
    assert_eq!(inputs(&cond_man), plus_one);
    let solve = |m: &Path, track: &Path| -> String {
        let out = fdls(&[
            "solve",
            "--model",
            s(m),
            "--shot",
            s(track),
            "--out",
            s(&d.join("o.usda")),
        ]);
        let err = String::from_utf8_lossy(&out.stderr).to_string();
        assert!(out.status.success(), "{err}");
        err
    };
    // The plain model warns of the noisy shot; the conditioned one reads it
    // at its own jitter, and the clean shot at the noise model's level.
    let warned = solve(&plain, &noisy);
    assert!(
        warned.contains("noisier inputs than they learned from"),
        "{warned}"
    );
    let read = solve(&cond, &noisy);
    assert!(!read.contains("noisier inputs"), "{read}");
    let scale: f64 = read
        .split("read it as ")
        .nth(1)
        .and_then(|t| t.split('x').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no scale in {read}"));
    assert!((1.5..4.0).contains(&scale), "read as {scale}x: {read}");
    let clean = solve(&cond, &shot);
    assert!(clean.contains("read it as 1.0x"), "{clean}");
}

#[test]
fn the_learned_solve_leaves_a_tracking_glitch_out_and_a_chunk_finds_it_too() {
    use crate::solve_cli::{
        closer_with_glitches_out, glitches_of, outcome_and_log, popped_sample_shot,
    };
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let m = train_sample(d, "m");
    let popped = popped_sample_shot(d);
    let clean = d.join("clean.usda");
    sample_learned_solve(&m, &d.join("shot/markers.usda"), &[], &clean);
    let run = |out: &str, flags: &[&str]| {
        let out = d.join(out);
        outcome_and_log(&learned_solve_args(&m, &popped, "1001", &out, flags))
    };
    let (on, _) = run("on.usda", &[]);
    let want = vec![("lipL_01".to_string(), vec![1041.0, 1042.0, 1043.0])];
    assert_eq!(glitches_of(&on), want);
    let (off, _) = run("off.usda", &["--glitch-mm", "0"]);
    assert!(glitches_of(&off).is_empty());
    closer_with_glitches_out(d, &clean, (0.05, 0.2));
    // A farm chunk around the glitch finds it and solves its frames as the
    // whole shot does.
    fdls_fails(
        &learned_solve_args(
            &m,
            &popped,
            "1001",
            &d.join("raw.usda"),
            &["--raw", "--glitch-mm", "5"],
        ),
        &["--glitch-mm judges glitches against the refinement, which --raw leaves out"],
    );
    let (chunk, _) = run("chunk.usda", &["--frames", "1040-1044"]);
    assert_eq!(glitches_of(&chunk), want);
    let frames = "1040,1041,1042,1043,1044";
    assert_eq!(
        weights(&d.join("chunk.usda"), frames).1,
        weights(&d.join("on.usda"), frames).1
    );
}
