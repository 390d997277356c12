//! The artist loop on the built-in sample: anchor layers, the jaw pass,
//! fine-tuning, the layer stack (checked with usd-core), retargeting and the
//! QC report (checked in headless Chromium).

use crate::util::*;

use std::path::{Path, PathBuf};

const ANIM: &str = "/Face/Skel/Anim";

fn frames_csv(a: u32, b: u32) -> String {
    (a..=b).map(|f| f.to_string()).collect::<Vec<_>>().join(",")
}

/// Composed weights per frame as read by usd-core.
fn composed(layer: &Path, frames: &str) -> (Vec<String>, serde_json::Value) {
    let v = json(&usdref(&["read-composed", s(layer), ANIM, frames]));
    let names = v["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_str().unwrap().to_string())
        .collect();
    (names, v["weights"].clone())
}

fn row(w: &serde_json::Value, f: u32) -> Vec<f64> {
    w[f.to_string()]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect()
}

/// `fdls finetune` of the mouth channels on the lip markers over 1020-1060;
/// asserts success and returns stderr.
fn lip_finetune(m: &Path, shot: &Path, solve: &Path, out: &Path, extra: &[&str]) -> String {
    let mut args = vec![
        "finetune",
        "--model",
        s(m),
        "--shot",
        s(shot),
        "--solve",
        s(solve),
        "--channels",
        "mouth*",
        "--marker-set",
        "lip*",
        "--frames",
        "1020-1060",
        "--out",
        s(out),
    ];
    args.extend_from_slice(extra);
    let o = fdls(&args);
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "finetune failed:\n{err}");
    err
}

fn train(d: &Path) -> PathBuf {
    train_sample_seeded(d, "model", "3")
}

/// The sample's matching solve on anchor layer `a`, exported: the aligned
/// markers per frame (`[frame][marker]`, None where occluded) and the basis.
fn aligned_markers(
    d: &Path,
    a: &Path,
    name: &str,
) -> (Vec<Vec<Option<[f64; 3]>>>, serde_json::Value) {
    let (out, problem) = (
        d.join(format!("{name}_solve.usda")),
        d.join(format!("{name}_problem.json")),
    );
    sample_qp_solve(
        d,
        &["--anchors", s(a), "--export-problem", s(&problem)],
        &out,
    );
    let doc = json(&std::fs::read_to_string(&problem).unwrap());
    let x = doc["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| {
            let m = f["x"].as_array().unwrap();
            m.iter()
                .map(|p| {
                    p.as_array()
                        .map(|p| std::array::from_fn(|c| p[c].as_f64().unwrap()))
                })
                .collect()
        })
        .collect();
    (x, doc)
}

#[test]
fn partial_anchors_correct_only_their_markers() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let (neutral, whole, partial) = (d.join("n.usda"), d.join("w.usda"), d.join("p.usda"));
    // The right eye shut at frame 1016 (truth 0.9), as a whole-face anchor
    // and as a partial one, each after the neutral.
    let blink = |layer: &Path, extra: &[&str]| {
        let mut args = vec!["anchor", "add", "--anchors", s(layer), "--frame", "1016"];
        args.extend(["--set", "eyeBlink_R=0.9"]);
        args.extend_from_slice(extra);
        fdls_ok(&args)
    };
    // The first anchor aligns the whole face: a partial one is refused there.
    fdls_fails(
        &[
            "anchor",
            "add",
            "--anchors",
            s(&partial),
            "--frame",
            "1016",
            "--set",
            "eyeBlink_R=0.9",
            "--partial",
        ],
        &["p.usda", "first anchor", "partial", "--neutral"],
    );
    assert!(!partial.exists());
    for (layer, extra) in [
        (&neutral, None),
        (&whole, Some(&[][..])),
        (&partial, Some(&["--partial"][..])),
    ] {
        add_neutral_anchor(layer, "1001");
        if let Some(extra) = extra {
            blink(layer, extra);
        }
    }
    // usd-core reads the partial channels; only a layer with a partial
    // anchor is schema version 2 (older fdls refuses it, rather than
    // applying the anchor to the whole face).
    let f = json(&usdref(&["anchor-dump", s(&partial)]));
    assert_eq!(f["version"], 2);
    assert_eq!(
        f["anchors"][1]["partial"],
        serde_json::json!(["eyeBlink_R"])
    );
    assert_eq!(json(&usdref(&["anchor-dump", s(&whole)]))["version"], 1);
    let list = fdls_ok(&["anchor", "list", "--anchors", s(&partial)]);
    assert!(list.contains("partial (eyeBlink_R)"), "{list}");
    // The columns line up, the partial anchor's wider entry too.
    let source_at: Vec<Option<usize>> = ["neutral", "typed in"]
        .iter()
        .zip(list.lines())
        .map(|(source, line)| line.find(source))
        .collect();
    assert!(
        source_at[0].is_some() && source_at[0] == source_at[1],
        "{list}"
    );
    // Removing the neutral would leave the partial anchor first: refused.
    let before = std::fs::read_to_string(&partial).unwrap();
    fdls_fails(
        &[
            "anchor",
            "remove",
            "--anchors",
            s(&partial),
            "--frame",
            "1001",
        ],
        &["p.usda", "first anchor (frame 1016) would be partial"],
    );
    assert_eq!(std::fs::read_to_string(&partial).unwrap(), before);

    let (xn, doc) = aligned_markers(d, &neutral, "n");
    let (xw, _) = aligned_markers(d, &whole, "w");
    let (xp, _) = aligned_markers(d, &partial, "p");
    // The markers eyeBlink_R moves by a tenth of its most, from the basis.
    let c = doc["channels"]
        .as_array()
        .unwrap()
        .iter()
        .position(|n| n == "eyeBlink_R")
        .unwrap();
    let basis = doc["basis"].as_array().unwrap();
    let moved: Vec<f64> = (0..xn[0].len())
        .map(|m| {
            (0..3)
                .map(|k| basis[3 * m + k][c].as_f64().unwrap().powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .collect();
    let most = moved.iter().copied().fold(0.0, f64::max);
    let lid: Vec<bool> = moved.iter().map(|&v| v >= 0.1 * most).collect();
    let shift = |x: &[Vec<Option<[f64; 3]>>], f: usize, m: usize| match (x[f][m], xn[f][m]) {
        (Some(a), Some(b)) => (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt(),
        _ => 0.0,
    };
    let frames = xn.len();
    let changed =
        |x: &[Vec<Option<[f64; 3]>>], m: usize| (0..frames).any(|f| shift(x, f, m) > 1e-9);
    let (at, open) = (15, 40); // frames 1016 (the anchor's) and 1041 (both eyes open)
    for (m, &mine) in lid.iter().enumerate() {
        // The partial anchor moves its own markers and no other.
        assert_eq!(changed(&xp, m), mine, "marker {m}");
        if mine {
            // At its frame both anchors remove the same offsets (q = 1)...
            assert!(
                (shift(&xp, at, m) - shift(&xw, at, m)).abs() < 1e-9,
                "marker {m}"
            );
            // ...and with the lid open the partial one reaches little of it.
            assert!(shift(&xp, open, m) < 0.05 * shift(&xp, at, m), "marker {m}");
        }
    }
    assert!(lid.iter().any(|&l| l) && lid.iter().any(|&l| !l));
    assert!(
        (0..lid.len()).any(|m| !lid[m] && changed(&xw, m)),
        "the whole-face anchor moves the other markers too"
    );
    // With its markers left out of the shot, a partial anchor has nothing
    // to correct or to measure a frame's likeness on: refused, naming them.
    let eyes: Vec<&str> = (0..lid.len())
        .filter(|&m| lid[m])
        .map(|m| doc["markers"][m].as_str().unwrap())
        .collect();
    let excluded = eyes.join(",");
    let why = format!("move ({}) is seen there", eyes.join(", "));
    let (puppet, neutral_markers) = (d.join("puppet.usda"), d.join("markers_neutral.usda"));
    let (shot, o) = (d.join("shot/markers.usda"), d.join("o.usda"));
    fdls_fails(
        &[
            "solve",
            "--puppet",
            s(&puppet),
            "--markers",
            s(&neutral_markers),
            "--shot",
            s(&shot),
            "--anchors",
            s(&partial),
            "--exclude-markers",
            &excluded,
            "--out",
            s(&o),
        ],
        &["markers.usda", "anchor frame 1016: partial", &why],
    );
    // Layers written by hand: a partial first anchor, a partial channel with
    // no weight and a newer schema are each refused, naming the file.
    let layer = |version: u32, first_partial: &str| {
        format!(
            "#usda 1.0\ndef Scope \"FdlsAnchors\"\n{{\n    custom uniform int fdls:schemaVersion = {version}\n    def Scope \"frame_1001\"\n    {{\n        custom uniform double fdls:anchor:frame = 1001\n        custom uniform token[] fdls:anchor:channels = [\"eyeBlink_R\"]\n        custom uniform float[] fdls:anchor:weights = [0]\n        custom uniform token[] fdls:anchor:partialChannels = [{first_partial}]\n    }}\n}}\n"
        )
    };
    let hand = d.join("hand.usda");
    for (text, why) in [
        (
            layer(2, "\"eyeBlink_R\""),
            "first anchor (frame 1001) would be partial",
        ),
        (
            layer(2, "\"eyeBlink_L\""),
            "partial channel eyeBlink_L has no weight",
        ),
        (
            layer(3, ""),
            "anchor schema version 3 is not supported (this fdls reads versions 1-2)",
        ),
    ] {
        std::fs::write(&hand, text).unwrap();
        fdls_fails(
            &["anchor", "list", "--anchors", s(&hand)],
            &["hand.usda", why],
        );
    }
    std::fs::write(&hand, layer(2, "")).unwrap();
    fdls_ok(&["anchor", "list", "--anchors", s(&hand)]);
}

#[test]
fn anchor_layers_edit_and_drive_both_solves() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let a = d.join("anchors.usda");
    let puppet = d.join("puppet.usda");
    add_neutral_anchor(&a, "1001");
    // The layer is plain USD: usd-core reads the schema's attributes.
    let f = json(&usdref(&["anchor-dump", s(&a)]));
    assert_eq!(f["version"], 1);
    assert_eq!(f["anchors"][0]["frame"], 1001.0);
    assert_eq!(f["anchors"][0]["source"], "neutral");
    // A neutral anchor layer is the same alignment as --neutral-frame, for both methods.
    let m = train(d);
    let shot = d.join("shot/markers.usda");
    let neutral = d.join("markers_neutral.usda");
    for method in ["qp", "learned"] {
        let by_flag = d.join(format!("{method}_flag.usda"));
        let by_layer = d.join(format!("{method}_layer.usda"));
        for (out, extra) in [
            (&by_flag, ["--neutral-frame", "1001"]),
            (&by_layer, ["--anchors", s(&a)]),
        ] {
            let mut args = vec![
                "solve",
                "--method",
                method,
                "--shot",
                s(&shot),
                "--out",
                s(out),
            ];
            if method == "qp" {
                args.extend(["--puppet", s(&puppet), "--markers", s(&neutral)]);
            } else {
                args.extend(["--model", s(&m)]);
            }
            args.extend(extra);
            fdls_ok(&args);
        }
        let all = frames_csv(1001, 1120);
        assert_eq!(
            composed(&by_flag, &all),
            composed(&by_layer, &all),
            "{method}"
        );
    }
    // Typed, copied and replaced anchors; list shows them in order.
    fdls_ok(&[
        "anchor",
        "add",
        "--anchors",
        s(&a),
        "--frame",
        "1060",
        "--set",
        "jawOpen=0.6,mouthSmile_L=0.2",
        "--puppet",
        s(&puppet),
    ]);
    fdls_ok(&[
        "anchor",
        "add",
        "--anchors",
        s(&a),
        "--frame",
        "1090",
        "--weights",
        s(&d.join("shot/truth_weights.usda")),
        "--at",
        "1091",
        "--set",
        "jawOpen=0.9",
    ]);
    let list = fdls_ok(&["anchor", "list", "--anchors", s(&a)]);
    let lines: Vec<&str> = list.lines().collect();
    assert_eq!(lines.len(), 3, "{list}");
    // A copied pose with a channel set over it: that channel as set, the
    // others as the layer has them, and the edit recorded beside the source.
    let f = json(&usdref(&["anchor-dump", s(&a)]));
    let copied = &f["anchors"][2];
    assert_eq!(copied["source"], "layer");
    assert_eq!(copied["source_frame"], 1091.0);
    assert_eq!(copied["source_edits"], "jawOpen=0.9");
    let of = |name: &str| {
        let names = copied["channels"].as_array().unwrap();
        let k = names.iter().position(|n| n == name).unwrap();
        copied["weights"][k].as_f64().unwrap()
    };
    assert!((of("jawOpen") - 0.9).abs() < 1e-6, "{copied}");
    let (tn, tw) = composed(&d.join("shot/truth_weights.usda"), "1091");
    let want = row(&tw, 1091)[tn.iter().position(|n| n == "mouthSmile_L").unwrap()];
    assert!((of("mouthSmile_L") - want).abs() < 1e-6, "{copied} {want}");
    assert!(
        lines[0].contains("1001") && lines[0].contains("global"),
        "{list}"
    );
    assert!(
        lines[1].contains("1060") && lines[1].contains("jawOpen=0.600"),
        "{list}"
    );
    assert!(
        lines[2].contains("1090") && lines[2].contains("at frame 1091, with jawOpen=0.9"),
        "{list}"
    );
    fdls_ok(&[
        "anchor",
        "add",
        "--anchors",
        s(&a),
        "--frame",
        "1060",
        "--set",
        "jawOpen=0.5",
    ]);
    let list = fdls_ok(&["anchor", "list", "--anchors", s(&a)]);
    assert!(
        list.contains("jawOpen=0.500") && !list.contains("0.600"),
        "{list}"
    );
    // Three anchors change the solve; removing two gives the neutral solve back.
    let three = d.join("three.usda");
    sample_qp_solve(d, &["--anchors", s(&a)], &three);
    let all = frames_csv(1001, 1120);
    assert_ne!(
        composed(&three, &all),
        composed(&d.join("qp_flag.usda"), &all)
    );
    fdls_ok(&["anchor", "remove", "--anchors", s(&a), "--frame", "1060"]);
    fdls_ok(&["anchor", "remove", "--anchors", s(&a), "--frame", "1090"]);
    let back = d.join("back.usda");
    sample_qp_solve(d, &["--anchors", s(&a)], &back);
    assert_eq!(
        composed(&back, &all),
        composed(&d.join("qp_flag.usda"), &all)
    );
    // Bad anchors are refused with the file named: a typed channel the
    // puppet lacks, or one set over a copied pose that the layer lacks.
    let truth = d.join("shot/truth_weights.usda");
    for (pose, why) in [
        (["--puppet", s(&puppet)], ["jawOpn", "not a channel"]),
        (
            ["--weights", s(&truth)],
            ["not a channel of", "truth_weights.usda"],
        ),
    ] {
        let mut args = vec!["anchor", "add", "--anchors", s(&a), "--frame", "1010"];
        args.extend(["--set", "jawOpn=0.5"]);
        args.extend(pose);
        fdls_fails(&args, &why);
    }
    fdls_fails(
        &["anchor", "remove", "--anchors", s(&a), "--frame", "1234"],
        &["anchors.usda", "no anchor at frame 1234"],
    );
    add_neutral_anchor(&a, "5000");
    fdls_fails(
        &[
            "solve",
            "--puppet",
            s(&puppet),
            "--markers",
            s(&d.join("markers_neutral.usda")),
            "--shot",
            s(&d.join("shot/markers.usda")),
            "--anchors",
            s(&a),
            "--out",
            s(&d.join("x.usda")),
        ],
        &["anchor frame 5000 is not in the shot", "markers.usda"],
    );
    fdls_fails(
        &["anchor", "list", "--anchors", s(&puppet)],
        &["puppet.usda", "not an fdls anchor layer"],
    );
    // An artist's file is never replaced by an anchor layer.
    let theirs = d.join("theirs.usda");
    std::fs::write(&theirs, "#usda 1.0\n").unwrap();
    fdls_fails(
        &[
            "anchor",
            "add",
            "--anchors",
            s(&theirs),
            "--frame",
            "1001",
            "--neutral",
        ],
        &["theirs.usda", "refusing to overwrite"],
    );
    assert_eq!(std::fs::read_to_string(&theirs).unwrap(), "#usda 1.0\n");
}

#[test]
fn jaw_pass_finetune_and_artist_edit_compose_as_a_stack() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let m = train(d);
    let shot = d.join("shot/markers.usda");
    let all = frames_csv(1001, 1120);
    // 1. The jaw pass: only the jaw's channels are non-zero.
    let jaw = d.join("jaw.usda");
    fdls_ok(&[
        "solve",
        "--model",
        s(&m),
        "--shot",
        s(&shot),
        "--neutral-frame",
        "1001",
        "--jaw-only",
        "--out",
        s(&jaw),
    ]);
    let (names, w) = composed(&jaw, &all);
    let is_jaw = |n: &str| n.starts_with("jaw");
    let mut jaw_moves = false;
    for f in 1001..=1120 {
        for (c, v) in row(&w, f).iter().enumerate() {
            if is_jaw(&names[c]) {
                jaw_moves |= *v > 0.05;
            } else {
                assert_eq!(*v, 0.0, "frame {f}: {} in the jaw pass", names[c]);
            }
        }
    }
    assert!(jaw_moves, "the jaw pass has no jaw motion");
    // 2. The artist sets jawOpen to 0.35 everywhere in a DCC edit layer.
    let jaw_edit = d.join("jaw_edit.usda");
    usdref(&[
        "author-edit",
        s(&jaw_edit),
        s(&jaw),
        ANIM,
        "jawOpen",
        "0.35",
        &all,
    ]);
    // 3. The jaw-conditioned solve on the edited jaw.
    let solve = d.join("solve.usda");
    fdls_ok(&[
        "solve",
        "--model",
        s(&m),
        "--shot",
        s(&shot),
        "--neutral-frame",
        "1001",
        "--jaw",
        s(&jaw_edit),
        "--out",
        s(&solve),
    ]);
    let (sn, sw) = composed(&solve, &all);
    let k = sn.iter().position(|n| n == "jawOpen").unwrap();
    for f in 1001..=1120 {
        assert!(
            (row(&sw, f)[k] - 0.35).abs() < 1e-6,
            "frame {f}: the edited jaw was not used"
        );
    }
    // 4. Fine-tune the mouth on the lip markers over 1020-1060.
    let ft = d.join("finetune.usda");
    lip_finetune(&m, &shot, &solve, &ft, &["--neutral-frame", "1001"]);
    let (fnames, fw) = composed(&ft, &all);
    assert_eq!(
        fnames, sn,
        "the fine-tune carries the complete channel list"
    );
    let mut changed = 0;
    for f in 1001..=1120 {
        let (a, b) = (row(&sw, f), row(&fw, f));
        for c in 0..a.len() {
            if (1020..=1060).contains(&f) && sn[c].starts_with("mouth") {
                assert!((0.0..=1.0).contains(&b[c]));
                changed += (a[c] != b[c]) as usize;
            } else {
                assert_eq!(
                    a[c].to_bits(),
                    b[c].to_bits(),
                    "frame {f} {}: not bit-identical",
                    sn[c]
                );
            }
        }
    }
    assert!(changed > 20, "fine-tuning changed only {changed} values");
    // The lip-marker fit never got worse on any fine-tuned frame (the report measures it).
    let rep = d.join("report");
    fdls_ok(&[
        "report",
        "--model",
        s(&m),
        "--shot",
        s(&shot),
        "--neutral-frame",
        "1001",
        "--solve",
        s(&solve),
        "--solve",
        s(&ft),
        "--marker-set",
        "lip*",
        "--truth",
        s(&d.join("shot/truth_weights.usda")),
        "--out",
        s(&rep),
    ]);
    let qc = json(&std::fs::read_to_string(rep.join("qc.json")).unwrap());
    // The report's channel errors (of its first solve) are `fdls compare`'s,
    // worst first, each with which way it errs.
    let by_compare = compare(&solve, &d.join("shot/truth_weights.usda"));
    let (ours, theirs) = (
        qc["channel_errors"].as_array().unwrap(),
        by_compare["channels_by_error"].as_array().unwrap(),
    );
    assert_eq!(ours.len(), theirs.len());
    for (a, b) in ours.iter().zip(theirs) {
        assert_eq!(a["channel"], b["channel"]);
        for k in ["mae", "bias"] {
            let (x, y) = (a[k].as_f64().unwrap(), b[k].as_f64().unwrap());
            assert!((x - y).abs() < 1e-9, "{}: {k} {x} vs {y}", a["channel"]);
        }
    }
    let frames: Vec<f64> = qc["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let before = qc["series"][1]["per_region"]["lip*"].as_array().unwrap();
    let after = qc["series"][2]["per_region"]["lip*"].as_array().unwrap();
    let mut lowered = 0;
    for (i, f) in frames.iter().enumerate() {
        let (b, a) = (before[i].as_f64().unwrap(), after[i].as_f64().unwrap());
        if (1020.0..=1060.0).contains(f) {
            assert!(a <= b + 1e-9, "frame {f}: lip RMSE rose {b} -> {a}");
            lowered += (a < b - 1e-6) as usize;
        } else {
            assert_eq!(a, b, "frame {f} outside the range changed");
        }
    }
    assert!(
        lowered >= 35,
        "lip RMSE lowered on only {lowered} of 41 frames"
    );
    // The smoothness term trades a little fit for steadier curves.
    let smooth = d.join("smooth.usda");
    lip_finetune(
        &m,
        &shot,
        &solve,
        &smooth,
        &["--neutral-frame", "1001", "--smoothness", "20"],
    );
    let range = frames_csv(1020, 1060);
    let jitter = |p: &Path| {
        let (_, w) = composed(p, &range);
        let mut j = 0.0;
        for f in 1021..1060 {
            let (a, b, c) = (row(&w, f - 1), row(&w, f), row(&w, f + 1));
            j += (0..a.len())
                .map(|i| (a[i] - 2.0 * b[i] + c[i]).abs())
                .sum::<f64>();
        }
        j
    };
    assert!(
        jitter(&smooth) < 0.8 * jitter(&ft),
        "smoothness did not smooth: {} vs {}",
        jitter(&smooth),
        jitter(&ft)
    );
    // Without alignment flags, fine-tuning aligns the shot as the solve recorded.
    let ft2 = d.join("finetune2.usda");
    let err = lip_finetune(&m, &shot, &solve, &ft2, &[]);
    assert!(
        err.contains("aligning as") && err.contains("neutral frame 1001"),
        "{err}"
    );
    assert_eq!(composed(&ft2, &all), composed(&ft, &all));
    // 5. An artist edit over the fine-tune: complete arrays, one value set on 1050-1052.
    let edit = d.join("edit.usda");
    usdref(&[
        "author-edit",
        s(&edit),
        s(&ft),
        ANIM,
        "browDown_L",
        "0.8",
        &all,
        "1050,1051,1052",
    ]);
    // 6. The stack: puppet <- jaw <- jaw edit <- solve <- fine-tune <- artist edit.
    let stage = d.join("shot.usda");
    let err = fdls_ok(&[
        "stage",
        "--puppet",
        s(&d.join("puppet.usda")),
        s(&edit),
        s(&ft),
        s(&solve),
        s(&jaw_edit),
        s(&jaw),
        "--out",
        s(&stage),
    ]);
    let _ = err;
    let (cn, cw) = composed(&stage, &all);
    assert_eq!(cn, sn);
    let b = sn.iter().position(|n| n == "browDown_L").unwrap();
    for f in 1001..=1120 {
        let mut expect = row(&fw, f);
        if (1050..=1052).contains(&f) {
            expect[b] = 0.8f32 as f64;
        }
        assert_eq!(
            row(&cw, f),
            expect,
            "frame {f}: the stage does not compose as specified"
        );
        assert!(
            (row(&cw, f)[k] - 0.35).abs() < 1e-6,
            "frame {f}: the jaw edit is lost"
        );
    }
    // fdls never writes into a layer it did not create, nor over its input.
    fdls_fails(
        &[
            "finetune",
            "--model",
            s(&m),
            "--shot",
            s(&shot),
            "--neutral-frame",
            "1001",
            "--solve",
            s(&ft),
            "--out",
            s(&edit),
        ],
        &["edit.usda", "refusing to overwrite"],
    );
    fdls_fails(
        &[
            "finetune",
            "--model",
            s(&m),
            "--shot",
            s(&shot),
            "--neutral-frame",
            "1001",
            "--solve",
            s(&ft),
            "--out",
            s(&ft),
        ],
        &["finetune.usda", "--out is the --solve layer"],
    );
    fdls_fails(
        &[
            "finetune",
            "--model",
            s(&m),
            "--shot",
            s(&shot),
            "--neutral-frame",
            "1001",
            "--solve",
            s(&ft),
            "--channels",
            "mouthSmle*",
            "--out",
            s(&d.join("f2.usda")),
        ],
        &["mouthSmle*", "matches none"],
    );
}

#[test]
fn an_edit_layer_with_sparse_samples_is_warned_about() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let solve = d.join("solve.usda");
    sample_qp_solve(d, &["--neutral-frame", "1001"], &solve);
    let edit = d.join("edit.usda");
    usdref(&[
        "author-edit",
        s(&edit),
        s(&solve),
        ANIM,
        "jawOpen",
        "0.9",
        "1050,1051,1052",
    ]);
    let out = fdls(&[
        "stage",
        "--puppet",
        s(&d.join("puppet.usda")),
        s(&edit),
        s(&solve),
        "--out",
        s(&d.join("shot.usda")),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("edit.usda") && err.contains("holds its samples"),
        "{err}"
    );
}

#[test]
fn retarget_maps_channels_onto_another_puppet() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let solve = d.join("solve.usda");
    sample_qp_solve(d, &["--neutral-frame", "1001"], &solve);
    // The character: the sample puppet with renamed channels and its own SkelAnimation path.
    let character = d.join("character.usda");
    usdref(&["rename-puppet", s(&d.join("puppet.usda")), s(&character)]);
    let map = d.join("map.toml");
    std::fs::write(
        &map,
        r#"
passthrough = true
[[map]]
from = "jawOpen"
to = "JAW_open"
multiplier = 1.5
clamp = [0.0, 1.0]
[[map]]
from = "mouthSmile_L"
to = ["SMILE_l", "SMILE_both"]
multiplier = 0.5
[[map]]
from = "mouthSmile_R"
to = "SMILE_both"
multiplier = 0.5
offset = 0.05
"#,
    )
    .unwrap();
    let out = d.join("character_weights.usda");
    fdls_ok(&[
        "retarget",
        "--solve",
        s(&solve),
        "--map",
        s(&map),
        "--to",
        s(&character),
        "--out",
        s(&out),
    ]);
    // usd-core composes the layer over the character and reads the mapped weights.
    let stage = d.join("character_shot.usda");
    fdls_ok(&[
        "stage",
        "--puppet",
        s(&character),
        s(&out),
        "--out",
        s(&stage),
    ]);
    let v = json(&usdref(&[
        "read-composed",
        s(&stage),
        "/Character/Skel/Anim",
        "1010,1060",
    ]));
    let cn: Vec<String> = v["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_str().unwrap().to_string())
        .collect();
    let (sn, sw) = composed(&solve, "1010,1060");
    for f in [1010u32, 1060] {
        let src = row(&sw, f);
        let get = |n: &str| src[sn.iter().position(|c| c == n).unwrap()];
        let dst: Vec<f64> = v["weights"][f.to_string()]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        let put = |n: &str| dst[cn.iter().position(|c| c == n).unwrap()];
        let close = |a: f64, b: f64| (a - b).abs() < 1e-6;
        assert!(
            close(put("JAW_open"), (1.5 * get("jawOpen")).min(1.0)),
            "frame {f}"
        );
        assert!(
            close(put("SMILE_l"), 0.5 * get("mouthSmile_L")),
            "frame {f}"
        );
        assert!(
            close(
                put("SMILE_both"),
                (0.5 * get("mouthSmile_L") + 0.5 * get("mouthSmile_R") + 0.05).min(1.0)
            ),
            "frame {f}"
        );
        assert!(
            close(put("browDown_L"), get("browDown_L")),
            "frame {f}: passthrough"
        );
    }
    // A map naming a channel the character lacks is refused, naming the map.
    std::fs::write(&map, "[[map]]\nfrom = \"jawOpen\"\nto = \"jaw_open\"\n").unwrap();
    fdls_fails(
        &[
            "retarget",
            "--solve",
            s(&solve),
            "--map",
            s(&map),
            "--to",
            s(&character),
            "--out",
            s(&d.join("r2.usda")),
        ],
        &["map.toml", "jaw_open", "not a channel of the target"],
    );
}

/// Headless Chromium, which `make test` installs; without it (outside CI) the check is skipped.
fn chromium() -> Option<PathBuf> {
    let p = PathBuf::from("/usr/bin/chromium");
    if p.exists() {
        return Some(p);
    }
    if std::env::var_os("CI").is_some() {
        panic!("chromium is not installed: `make test` installs it (apt-get install chromium)");
    }
    eprintln!("skipping the browser check: /usr/bin/chromium is not installed");
    None
}

/// The report's contact sheet: a PNG of the worst frames (front and profile,
/// 300 px each, two frames a row), with skin and residual colours, not blank.
fn assert_contact_sheet(report: &Path, worst: usize) {
    let (w, h, px) = read_png(&report.join("worst_frames.png"));
    let frames = worst.min(6) as u32;
    assert_eq!(
        (w, h),
        (1200, frames.div_ceil(2) * 320),
        "contact sheet size"
    );
    let colours: std::collections::HashSet<&[u8]> = px.chunks(4).collect();
    assert!(
        colours.len() > 200,
        "only {} colours: blank?",
        colours.len()
    );
    // Skin-toned pixels (the puppet) cover a good part of every sheet.
    let skin = px
        .chunks(4)
        .filter(|p| p[0] > p[1] && p[1] > p[2] && p[0] > 80 && p[0] - p[2] > 25)
        .count();
    assert!(
        skin * 5 > px.len() / 4,
        "little of the face drawn: {skin} px"
    );
    // The residual colours of the markers (green through red) are there.
    let marked = px
        .chunks(4)
        .filter(|p| p[1] > 120 && p[0] < 90 && p[2] < 90)
        .count();
    assert!(marked > 100, "no marker drawn: {marked} px");
}

#[test]
fn the_qc_report_renders_in_headless_chromium() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let solve = d.join("solve.usda");
    sample_qp_solve(d, &["--neutral-frame", "1001"], &solve);
    let rep = d.join("qc");
    let (puppet, markers, shot, truth) = (
        d.join("puppet.usda"),
        d.join("markers_neutral.usda"),
        d.join("shot/markers.usda"),
        d.join("shot/truth_weights.usda"),
    );
    let report = |out: &Path| -> Vec<String> {
        [
            "report",
            "--puppet",
            s(&puppet),
            "--markers",
            s(&markers),
            "--shot",
            s(&shot),
            "--neutral-frame",
            "1001",
            "--solve",
            s(&solve),
            "--truth",
            s(&truth),
            "--out",
            s(out),
        ]
        .iter()
        .map(|a| a.to_string())
        .collect()
    };
    let args = report(&rep);
    let out = fdls_ok(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(out.contains("suggested anchor frames:"), "{out}");
    let qc = json(&std::fs::read_to_string(rep.join("qc.json")).unwrap());
    let suggested = qc["suggested_anchors"].as_array().unwrap();
    assert_eq!(suggested.len(), 3);
    // Suggestions are the highest-residual frames, apart from each other and the anchor.
    let fs: Vec<f64> = suggested.iter().map(|v| v.as_f64().unwrap()).collect();
    for (i, a) in fs.iter().enumerate() {
        assert!((a - 1001.0).abs() >= 12.0);
        for b in &fs[i + 1..] {
            assert!((a - b).abs() >= 12.0);
        }
    }
    assert_contact_sheet(&rep, qc["worst_frames"].as_array().unwrap().len());
    // The outcome names, for each suggestion, the channels an anchor there should set.
    let args = report(&d.join("qc-json"));
    let outcome = fdls_json(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(outcome["suggested_anchors"], qc["suggested_anchors"]);
    assert_eq!(outcome["suggestion_channels"], qc["suggestion_channels"]);
    let channels = qc["channels"].as_array().unwrap();
    for listed in qc["suggestion_channels"].as_array().unwrap() {
        let listed = listed.as_array().unwrap();
        assert!(!listed.is_empty(), "{listed:?}");
        assert!(
            listed.iter().all(|c| channels.contains(&c["name"])),
            "{listed:?}"
        );
    }
    let Some(chrome) = chromium() else { return };
    // The sample's puppet has an in-between and a corrective, so its page
    // carries positions baked per frame instead of shapes: that viewer draws too.
    let v = viewerref(&rep, &d.join("shots"));
    assert_eq!(v["problems"], serde_json::json!([]), "console errors: {v}");
    assert_eq!(v["gl"], "webgl", "{v}");
    assert_eq!(v["same_frame_identical"], true, "{v}");
    assert!(
        v["front_changed_where_face_moved"].as_f64().unwrap() > 0.6,
        "{v}"
    );
    let profile = d.join("chrome-profile");
    let url = format!("file://{}", rep.join("index.html").display());
    let flags = [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
    ];
    let run = |extra: &[&str]| {
        let mut c = std::process::Command::new(&chrome);
        c.args(flags)
            .arg(format!("--user-data-dir={}", profile.display()))
            .args(extra)
            .arg(&url);
        c.output().expect("chromium runs")
    };
    let dom = run(&["--dump-dom"]);
    let dom = String::from_utf8_lossy(&dom.stdout).to_string();
    // The browser parsed the page and its SVG: every channel has a curve plus the truth.
    let curves = dom.matches("class=\"curve\"").count();
    assert!(curves >= 16 * 2, "only {curves} curves in the rendered DOM");
    assert!(
        dom.contains("Suggested anchor frames") && dom.contains("<svg"),
        "page did not render"
    );
    for f in &fs {
        assert!(
            dom.contains(&format!("frame <b>{f}</b>")),
            "suggestion {f} not shown"
        );
    }
    let png = d.join("report.png");
    run(&[
        "--window-size=1200,2000",
        &format!("--screenshot={}", png.display()),
    ]);
    let bytes = std::fs::read(&png).expect("a screenshot");
    assert!(
        bytes.starts_with(b"\x89PNG") && bytes.len() > 50_000,
        "screenshot is {} bytes",
        bytes.len()
    );
}

#[test]
#[cfg_attr(not(ict_data), ignore = "needs ../shared/ict-face")]
fn the_qc_viewer_plays_the_sh010_solve_in_headless_chromium() {
    let ict = ict();
    let dir = tmp();
    let d = dir.path();
    let solve = d.join("sh010_qp.usda");
    ict_qp_solve(&ict, "sh010/markers.usda", "1001", &solve);
    let rep = d.join("qc");
    fdls_ok(&[
        "report",
        "--puppet",
        s(&ict.join("puppet.usdc")),
        "--markers",
        s(&ict.join("markers_neutral.usda")),
        "--shot",
        s(&ict.join("shots/sh010/markers.usda")),
        "--neutral-frame",
        "1001",
        "--solve",
        s(&solve),
        "--truth",
        s(&ict.join("shots/sh010/truth_weights.usda")),
        "--out",
        s(&rep),
    ]);
    // Self-contained and small: 240 frames of the 26,719-point puppet.
    let page = std::fs::read_to_string(rep.join("index.html")).unwrap();
    assert!(page.len() < 20_000_000, "page is {} bytes", page.len());
    for loads in ["src=\"http", "href=\"http", "url(http", "fetch(", "import "] {
        assert!(!page.contains(loads), "the page reaches out: {loads}");
    }
    let qc = json(&std::fs::read_to_string(rep.join("qc.json")).unwrap());
    assert_contact_sheet(&rep, qc["worst_frames"].as_array().unwrap().len());
    if chromium().is_none() {
        return;
    }
    let v = viewerref(&rep, &d.join("shots"));
    assert_eq!(v["problems"], serde_json::json!([]), "console errors: {v}");
    assert_eq!(v["gl"], "webgl", "{v}");
    assert_eq!(
        v["panels"].as_array().unwrap().len(),
        2,
        "solve and truth: {v}"
    );
    // The viewer draws: one frame twice is the same picture, and a frame
    // where the face moved differs from it, where the face moved.
    assert_eq!(v["same_frame_identical"], true, "{v}");
    assert!(v["changed_fraction"].as_f64().unwrap() > 0.005, "{v}");
    assert!(v["front_changed_pixels"].as_u64().unwrap() > 500, "{v}");
    assert!(
        v["front_changed_where_face_moved"].as_f64().unwrap() > 0.6,
        "{v}"
    );
    // The scrubber's input event sets the frame, and the curves' cursor follows.
    assert_eq!(v["scrub_index"], 37);
    assert_eq!(v["scrub_label"], "frame 1038");
    assert_eq!(v["cursor_moved"], true);
    assert!(
        (v["cursor_x"].as_f64().unwrap() - v["cursor_expected"].as_f64().unwrap()).abs() < 0.01
    );
    // Stepping by buttons and keys.
    assert_eq!(
        [
            &v["after_next"],
            &v["after_prev_prev"],
            &v["after_key_right"]
        ],
        [38, 36, 37].map(serde_json::Value::from).each_ref()
    );
    // Play runs at the shot's rate (24 fps: ~19 frames in 0.8 s), pause stops it.
    assert_eq!(v["playing"], true);
    let advanced = v["advanced_by"].as_i64().unwrap();
    assert!(
        (5..=30).contains(&advanced),
        "played {advanced} frames in 0.8 s"
    );
    assert_eq!(v["paused"], true);
    assert_eq!(v["still_after_pause"], true);
    // The suggested-anchor marks, in rank order, each jump to their frame.
    let marks = v["suggested_marks"].as_array().unwrap();
    let suggested = qc["suggested_anchors"].as_array().unwrap();
    assert_eq!(marks.len(), suggested.len());
    for (k, (m, f)) in marks.iter().zip(suggested).enumerate() {
        assert_eq!(m["text"], format!("A{}", k + 1));
        assert_eq!(m["frame"].as_f64(), f.as_f64());
        assert_eq!(m["label"], format!("frame {}", f.as_f64().unwrap()));
    }
    assert_eq!(v["worst_marks"].as_u64().unwrap(), 10);
    let link = v["worst_link"].as_array().unwrap();
    assert_eq!(link[1], format!("frame {}", link[0].as_str().unwrap()));
    // Suggestions are listed in rank order, with the score that ranks them.
    let scores: Vec<f64> = qc["suggestion_scores"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert!(scores.windows(2).all(|w| w[0] >= w[1]), "{scores:?}");
    assert!(page.contains("where the solve leans on channels the markers barely see"));
    // Each is listed with its two parts: the residual and the pose's uncertainty.
    for (k, f) in suggested.iter().enumerate() {
        let (r, u) = (
            qc["suggestion_residual_mm"][k].as_f64().unwrap(),
            qc["suggestion_uncertainty"][k].as_f64().unwrap(),
        );
        assert!(r > 0.0 && u > 0.0, "frame {f}: {r} mm, uncertainty {u}");
        let line = format!(
            "score {:.2}, {r:.3} mm and uncertainty {u:.3} over ±2 frames",
            scores[k]
        );
        assert!(page.contains(&line), "the page lacks {line:?}");
        // ...and the channels that make its pose uncertain, most first.
        let listed = qc["suggestion_channels"][k].as_array().unwrap();
        assert!(!listed.is_empty() && listed.len() <= 3, "{listed:?}");
        let used =
            |c: &serde_json::Value| c["weight"].as_f64().unwrap() * c["sd"].as_f64().unwrap();
        assert!(
            listed.windows(2).all(|w| used(&w[0]) >= used(&w[1])),
            "{listed:?}"
        );
        assert!(page.contains(&format!(
            "the markers barely see its {}",
            listed[0]["name"].as_str().unwrap()
        )));
    }
}

/// Provenance paths are relative to the layer (or model) that records them:
/// a shot folder made with relative paths, moved whole, still reports,
/// fine-tunes and solves from another working directory, as farm tasks do.
#[test]
fn a_shot_folder_moved_whole_still_works_from_another_folder() {
    let dir = tmp();
    let d = dir.path();
    let proj = d.join("proj");
    sample(&proj);
    let run = |cwd: &Path, args: &[&str]| fdls_ok_in(cwd, args);
    run(
        &proj,
        &[
            "anchor",
            "add",
            "--anchors",
            "shot/anchors.usda",
            "--frame",
            "1001",
            "--neutral",
        ],
    );
    let rig = [
        "--puppet",
        "puppet.usda",
        "--markers",
        "markers_neutral.usda",
    ];
    let solve = [
        &rig[..],
        &[
            "--shot",
            "shot/markers.usda",
            "--anchors",
            "shot/anchors.usda",
        ],
    ]
    .concat();
    run(
        &proj,
        &[
            &["solve", "--method", "qp"],
            &solve[..],
            &["--out", "shot/solve.usda"],
        ]
        .concat(),
    );
    run(
        &proj,
        &[
            "train",
            "--puppet",
            "puppet.usda",
            "--markers",
            "markers_neutral.usda",
            "--rom",
            "rom.usda",
            "--out",
            "model",
        ],
    );
    // The whole folder moves; every later command runs from its new parent.
    let moved = d.join("elsewhere/moved");
    std::fs::create_dir_all(moved.parent().unwrap()).unwrap();
    std::fs::rename(&proj, &moved).unwrap();
    let m = |p: &str| format!("elsewhere/moved/{p}");
    let shot = [
        "--puppet".to_string(),
        m("puppet.usda"),
        "--markers".to_string(),
        m("markers_neutral.usda"),
        "--shot".to_string(),
        m("shot/markers.usda"),
        "--solve".to_string(),
        m("shot/solve.usda"),
    ];
    let shot: Vec<&str> = shot.iter().map(|s| s.as_str()).collect();
    let (_, log) = run(d, &[&["report"], &shot[..], &["--out", "qc"]].concat());
    assert!(
        log.contains("anchors") && log.contains("elsewhere/moved/shot/anchors.usda"),
        "{log}"
    );
    let (_, log) = run(
        d,
        &[
            &["finetune"],
            &shot[..],
            &["--channels", "jawOpen", "--out", "ft.usda"],
        ]
        .concat(),
    );
    assert!(log.contains("elsewhere/moved/shot/anchors.usda"), "{log}");
    // The fine-tune, written in this folder, names its inputs relative to itself.
    let rec = json(&c3dref(&["layer-data", s(&d.join("ft.usda"))]));
    let anchors = &rec["fdls"]["inputs"]["anchors"]["path"];
    assert_eq!(anchors, "elsewhere/moved/shot/anchors.usda", "{rec}");
    assert_eq!(rec["fdls"]["pathsRelativeTo"], "layer", "{rec}");
    // The model finds its puppet and markers where they went.
    let (out, _) = run(
        d,
        &[
            "solve",
            "--model",
            &m("model"),
            "--shot",
            &m("shot/markers.usda"),
            "--anchors",
            &m("shot/anchors.usda"),
            "--out",
            "learned.usda",
            "--json",
        ],
    );
    assert!(out.contains("learned.usda"), "{out}");
    // And a layer moved again, alone, says which input it lost.
    std::fs::rename(d.join("ft.usda"), moved.join("ft.usda")).unwrap();
    let out = fdls(
        &[
            &["report"],
            &shot[..6],
            &[
                "--solve",
                s(&moved.join("ft.usda")),
                "--out",
                s(&d.join("qc2")),
            ],
        ]
        .concat(),
    );
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no longer exists"));
}
