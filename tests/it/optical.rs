//! Optical capture: C3D and TRC tracks read value for value against ezc3d and
//! py-c3d, world-space tracks stabilised (the head motion recovered, and put
//! back on the stage, checked with usd-core), the calibration take as the
//! global neutral anchor, and the bad input of each.

use std::path::Path;

use crate::util::*;

/// The largest coordinate difference of two position tables (null where
/// occluded: occlusion must agree exactly), relative to max(1, |coordinate|).
fn max_difference(a: &serde_json::Value, b: &serde_json::Value) -> f64 {
    let (a, b) = (a.as_array().unwrap(), b.as_array().unwrap());
    assert_eq!(a.len(), b.len(), "frame counts differ");
    let mut worst = 0.0f64;
    for (f, (ra, rb)) in a.iter().zip(b).enumerate() {
        let (ra, rb) = (ra.as_array().unwrap(), rb.as_array().unwrap());
        assert_eq!(ra.len(), rb.len(), "frame {f}: marker counts differ");
        for (m, (pa, pb)) in ra.iter().zip(rb).enumerate() {
            assert_eq!(
                pa.is_null(),
                pb.is_null(),
                "frame {f} marker {m}: {pa} vs {pb}"
            );
            if pa.is_null() {
                continue;
            }
            for c in 0..3 {
                let (x, y) = (pa[c].as_f64().unwrap(), pb[c].as_f64().unwrap());
                worst = worst.max((x - y).abs() / x.abs().max(1.0));
            }
        }
    }
    worst
}

#[test]
fn c3d_and_trc_read_value_for_value_like_ezc3d_and_py_c3d() {
    let dir = tmp();
    let d = dir.path();
    c3dref(&["fixtures", s(d)]);
    let expected = json(&std::fs::read_to_string(d.join("expected.json")).unwrap());
    let units = |u: &str| match u {
        "mm" => 0.001,
        "cm" => 0.01,
        "m" => 1.0,
        _ => panic!("{u}"),
    };
    // Float (with analog channels to skip) and scaled-integer storage, more
    // than 255 labels, DEC and MIPS processors, invalid points; and TRC.
    for (name, file) in [
        ("float", "float.c3d"),
        ("int", "int.c3d"),
        ("labels300", "labels300.c3d"),
        ("float_dec", "float_dec.c3d"),
        ("float_mips", "float_mips.c3d"),
        ("int_dec", "int_dec.c3d"),
        ("int_mips", "int_mips.c3d"),
        ("take.trc", "take.trc"),
    ] {
        let e = &expected[name];
        let got = json(&fdls_ok(&["track", "dump", "--shot", s(&d.join(file))]));
        assert_eq!(got["names"], e["labels"], "{name}: labels");
        let first = got["frames"][0].as_f64().unwrap();
        assert_eq!(first, e["first"].as_f64().unwrap(), "{name}: first frame");
        assert_eq!(
            got["timeCodesPerSecond"].as_f64(),
            e["rate"].as_f64(),
            "{name}: rate"
        );
        assert_eq!(
            got["metersPerUnit"].as_f64().unwrap(),
            units(e["units"].as_str().unwrap()),
            "{name}: units"
        );
        let up = if name.ends_with("trc") { "Y" } else { "Z" };
        assert_eq!(got["upAxis"], up, "{name}: the format's up axis convention");
        // Floats exactly; integers times the scale within float32 rounding.
        let tol = if name.starts_with("int") { 1e-6 } else { 0.0 };
        let diff = max_difference(&got["positions"], &e["positions"]);
        assert!(diff <= tol, "{name}: positions differ by {diff}");
        let occluded = got["positions"]
            .as_array()
            .unwrap()
            .iter()
            .flat_map(|r| r.as_array().unwrap().iter())
            .filter(|p| p.is_null())
            .count();
        assert!(occluded >= 1, "{name}: the invalid points are occluded");
    }
    // The up axis can be overridden; the info names the frames and rate.
    let info = fdls_json(&[
        "track",
        "info",
        "--shot",
        s(&d.join("int.c3d")),
        "--shot-up-axis",
        "Y",
    ]);
    assert_eq!(info["up_axis"], "Y");
    assert_eq!(info["first"].as_f64(), Some(11.0));
    assert_eq!(info["last"].as_f64(), Some(18.0));
    assert_eq!(info["time_codes_per_second"].as_f64(), Some(100.0));
}

#[test]
fn bad_optical_tracks_are_clear_errors() {
    let dir = tmp();
    let d = dir.path();
    c3dref(&["fixtures", s(d)]);
    let good = std::fs::read(d.join("float.c3d")).unwrap();
    let write = |name: &str, bytes: &[u8]| {
        let p = d.join(name);
        std::fs::write(&p, bytes).unwrap();
        p
    };
    let info = |p: &Path, needles: &[&str]| {
        fdls_fails(&["track", "info", "--shot", s(p)], needles);
    };
    // Truncated in the data, in the parameters, in the header.
    info(
        &write("cut.c3d", &good[..good.len() - 700]),
        &["cut.c3d", "truncated"],
    );
    info(&write("cutp.c3d", &good[..600]), &["cutp.c3d", "truncated"]);
    info(
        &write("tiny.c3d", &good[..100]),
        &["tiny.c3d", "512-byte header"],
    );
    info(
        &write("text.c3d", b"PathFileType\t4\n"),
        &["text.c3d", "not a C3D file"],
    );
    let mut bad = good.clone();
    bad[512 + 3] = 99;
    info(&write("proc.c3d", &bad), &["proc.c3d", "processor type 99"]);
    let mut bad = good.clone();
    bad[0] = 0;
    info(&write("pblock.c3d", &bad), &["pblock.c3d", "block 0"]);
    // Two points with one label.
    let mut dup = good.clone();
    let at = good
        .windows(7)
        .position(|w| w == b"lipC_01")
        .expect("the label is in the file");
    dup[at..at + 10].copy_from_slice(b"noseBridge");
    info(
        &write("dup.c3d", &dup),
        &["dup.c3d", "noseBridge", "names two points"],
    );
    // TRC: cut mid-row, a bad number, a wrong count.
    let trc = std::fs::read_to_string(d.join("take.trc")).unwrap();
    let cut = trc.trim_end().rsplit_once('\t').unwrap().0.to_string();
    info(
        &write("cut.trc", cut.as_bytes()),
        &["cut.trc", "line 14", "of its 3 coordinates"],
    );
    let lines: Vec<&str> = trc.lines().collect();
    let mut broken = lines.clone();
    let row = lines[7].replacen('\t', "\tx", 3);
    broken[7] = &row;
    info(
        &write("num.trc", broken.join("\n").as_bytes()),
        &["num.trc", "line 8", "not a number"],
    );
    info(
        &write("count.trc", lines[..lines.len() - 1].join("\n").as_bytes()),
        &["count.trc", "NumFrames says 8"],
    );
    // A directory is not a track; a USD track says its own up axis.
    let sub = d.join("dir.c3d");
    std::fs::create_dir(&sub).unwrap();
    info(&sub, &["dir.c3d", "directory"]);
    sample(&d.join("s"));
    fdls_fails(
        &[
            "track",
            "info",
            "--shot",
            s(&d.join("s/shot/markers.usda")),
            "--shot-up-axis",
            "Z",
        ],
        &["markers.usda", "says its own up axis"],
    );
}

/// The sample's shot moved by a known rigid head motion into a world-space
/// C3D (mm, Z up) and TRC (mm, Y up).
fn world_sample(d: &Path) {
    sample(d);
    world_capture(d);
}

#[test]
fn stabilisation_recovers_a_known_head_motion() {
    let dir = tmp();
    let d = dir.path();
    world_sample(d);
    let rig = |shot: &Path, out: &Path| -> Vec<String> {
        [
            "--puppet",
            s(&d.join("puppet.usda")),
            "--markers",
            s(&d.join("markers_neutral.usda")),
            "--shot",
            s(shot),
            "--out",
            s(out),
        ]
        .map(str::to_string)
        .to_vec()
    };
    let stabilise = |shot: &Path, out: &Path| -> serde_json::Value {
        let mut a = vec!["track".to_string(), "stabilise".to_string()];
        a.extend(rig(shot, out));
        let refs: Vec<&str> = a.iter().map(|x| x.as_str()).collect();
        fdls_json(&refs)
    };
    // The same markers, with and without the head motion, stabilise alike:
    // the motion is recovered to well under 0.1 mm.
    let still = stabilise(&d.join("shot/markers.usda"), &d.join("still.usda"));
    let moved = stabilise(&d.join("world.c3d"), &d.join("moved.usda"));
    let trc = stabilise(&d.join("world.trc"), &d.join("moved_trc.usda"));
    for m in [&moved, &trc] {
        assert!(m["max_rotation_deg"].as_f64().unwrap() > 10.0, "{m}");
    }
    assert!(still["max_rotation_deg"].as_f64().unwrap() < 2.0, "{still}");
    let dump = |p: &str| json(&fdls_ok(&["track", "dump", "--shot", s(&d.join(p))]));
    let (a, b, c) = (
        dump("still.usda"),
        dump("moved.usda"),
        dump("moved_trc.usda"),
    );
    assert_eq!(b["metersPerUnit"].as_f64(), Some(0.01), "puppet units");
    assert_eq!(b["upAxis"], "Y", "the puppet's up axis");
    // cm: 0.01 = 0.1 mm.
    for (name, x) in [("c3d", &b), ("trc", &c)] {
        let diff = max_difference(&a["positions"], &x["positions"]);
        assert!(diff < 0.01, "{name}: stabilised tracks differ by {diff} cm");
    }
    // Solving the world-space capture with --stabilise: as accurate as the
    // head-mounted one, and warned about without it.
    let truth = d.join("shot/truth_weights.usda");
    let mut hmc = vec!["solve".to_string(), "--method".into(), "qp".into()];
    hmc.extend(rig(&d.join("shot/markers.usda"), &d.join("hmc.usda")));
    hmc.extend(["--neutral-frame".into(), "1001".into()]);
    fdls_ok(&hmc.iter().map(|x| x.as_str()).collect::<Vec<_>>());
    let mut world = vec!["solve".to_string(), "--method".into(), "qp".into()];
    world.extend(rig(&d.join("world.c3d"), &d.join("world.usda")));
    world.extend(["--neutral-frame".into(), "1001".into()]);
    let plain = fdls(&world.iter().map(|x| x.as_str()).collect::<Vec<_>>());
    let err = String::from_utf8_lossy(&plain.stderr);
    assert!(err.contains("Pass --stabilise"), "no warning:\n{err}");
    std::fs::remove_file(d.join("world.usda")).unwrap();
    world.extend([
        "--stabilise".into(),
        "--stage".into(),
        s(&d.join("world_stage.usda")).into(),
    ]);
    fdls_ok(&world.iter().map(|x| x.as_str()).collect::<Vec<_>>());
    let (e_hmc, e_world) = (
        compare(&d.join("hmc.usda"), &truth),
        compare(&d.join("world.usda"), &truth),
    );
    let mae = |e: &serde_json::Value| e["mae"].as_f64().unwrap();
    assert!(
        mae(&e_world) <= mae(&e_hmc) + 0.005,
        "world {e_world} vs head-mounted {e_hmc}"
    );
    // The stage moves the puppet's head as captured (usd-core): its neutral
    // nose bridge, carried by the SkelRoot's transform, on the captured one.
    let h = json(&c3dref(&[
        "head",
        s(&d.join("world_stage.usda")),
        s(&d.join("markers_neutral.usda")),
        "noseBridge",
        s(&d.join("world.c3d")),
    ]));
    assert_eq!(h["frames"].as_u64(), Some(120), "{h}");
    assert!(
        h["max"].as_f64().unwrap() < 0.2,
        "nose bridge off by {h} cm"
    );
}

#[test]
fn a_calibration_take_of_the_neutral_frame_aligns_like_the_neutral_frame() {
    let dir = tmp();
    let d = dir.path();
    sample(d);
    let take = d.join("take.usda");
    c3dref(&[
        "take",
        s(&d.join("shot/markers.usda")),
        "1001",
        "12",
        s(&take),
    ]);
    let (a, b) = (d.join("calibrated.usda"), d.join("neutral.usda"));
    sample_qp_solve(d, &["--calibration", s(&take)], &a);
    // The take repeats frame 1001, so it matches the neutral frame alone,
    // not averaged over the frames beside it that hold it.
    sample_qp_solve(d, &["--neutral-frame", "1001", "--anchor-hold-ms", "0"], &b);
    let frames: Vec<String> = (1001..=1120).map(|f| f.to_string()).collect();
    let frames = frames.join(",");
    let wa = json(&usdref(&[
        "read-composed",
        s(&a),
        "/Face/Skel/Anim",
        &frames,
    ]));
    let wb = json(&usdref(&[
        "read-composed",
        s(&b),
        "/Face/Skel/Anim",
        &frames,
    ]));
    let (fa, fb) = (
        wa["weights"].as_object().unwrap(),
        wb["weights"].as_object().unwrap(),
    );
    assert_eq!(fa.len(), 120);
    let mut worst = 0.0f64;
    for (k, va) in fa {
        for (x, y) in va.as_array().unwrap().iter().zip(fb[k].as_array().unwrap()) {
            worst = worst.max((x.as_f64().unwrap() - y.as_f64().unwrap()).abs());
        }
    }
    assert!(worst <= 1e-6, "the solves differ by {worst}");
    // The take is recorded, and a report or fine-tune recalls it.
    let rec = json(&c3dref(&["layer-data", s(&a)]));
    assert!(rec.to_string().contains("take.usda"), "{rec}");
    let info = fdls_json(&[
        "finetune",
        "--puppet",
        s(&d.join("puppet.usda")),
        "--markers",
        s(&d.join("markers_neutral.usda")),
        "--shot",
        s(&d.join("shot/markers.usda")),
        "--solve",
        s(&a),
        "--channels",
        "jawOpen",
        "--frames",
        "1001-1010",
        "--out",
        s(&d.join("ft.usda")),
    ]);
    assert!(info["rmse_after_mm"].as_f64().unwrap() <= info["rmse_before_mm"].as_f64().unwrap());
    let ft = json(&c3dref(&["layer-data", s(&d.join("ft.usda"))]));
    assert!(
        ft.to_string().contains("take.usda"),
        "finetune did not align on the take: {ft}"
    );
    // Refused: with --neutral-frame; calibration frames the take lacks; a
    // take in world space while the shot is not stabilised.
    let o = d.join("x.usda");
    let (puppet, neutral, shot) = (
        d.join("puppet.usda"),
        d.join("markers_neutral.usda"),
        d.join("shot/markers.usda"),
    );
    let refused = |extra: &[&str], needles: &[&str]| {
        let mut a = vec![
            "solve",
            "--method",
            "qp",
            "--puppet",
            s(&puppet),
            "--markers",
            s(&neutral),
            "--shot",
            s(&shot),
            "--out",
            s(&o),
        ];
        a.extend_from_slice(extra);
        fdls_fails(&a, needles)
    };
    let err = refused(
        &["--calibration", s(&take), "--neutral-frame", "1001"],
        &["--neutral-frame"],
    );
    assert!(err.contains("--calibration"), "{err}");
    refused(
        &["--calibration", s(&take), "--calibration-frames", "1-20"],
        &["take.usda", "1-20", "frame 13"],
    );
    // Calibration frames where a marker the take shows elsewhere is occluded
    // (the shot's lipL_02, at 1051-1056): that marker is named.
    let err = sample_qp_solve(
        d,
        &[
            "--calibration",
            s(&shot),
            "--calibration-frames",
            "1051-1056",
        ],
        &d.join("lipless.usda"),
    );
    assert!(
        err.contains(
            "markers.usda: 1 marker(s) never seen in --calibration-frames \"1051-1056\" take their neighbours' offset: lipL_02"
        ),
        "{err}"
    );
    world_capture(d);
    refused(
        &["--calibration", s(&d.join("world.c3d"))],
        &["world.c3d", "not in the puppet's head space", "--stabilise"],
    );
    assert!(!o.exists());
}

/// sh070, a world-space optical capture with its calibration take: read,
/// stabilised, aligned on the take, and solved by the matching solve to the
/// issue's figure; its stage carries the head within 1 cm of the capture.
#[test]
#[cfg_attr(not(ict_data), ignore = "needs ../shared/ict-face")]
fn ict_sh070_optical_capture_matching_solve() {
    let ict = ict();
    let dir = tmp();
    let d = dir.path();
    let shot = ict.join("shots/sh070/markers.c3d");
    let take = ict.join("shots/sh070/calib_neutral.c3d");
    let info = fdls_json(&["track", "info", "--shot", s(&shot)]);
    assert_eq!(info["markers"].as_array().unwrap().len(), 93);
    assert_eq!(
        (info["first"].as_f64(), info["last"].as_f64()),
        (Some(1001.0), Some(1328.0))
    );
    assert_eq!(info["time_codes_per_second"].as_f64(), Some(60.0));
    let cut = d.join("cut.c3d");
    let bytes = std::fs::read(&shot).unwrap();
    std::fs::write(&cut, &bytes[..bytes.len() / 3]).unwrap();
    fdls_fails(
        &["track", "info", "--shot", s(&cut)],
        &["cut.c3d", "truncated"],
    );
    let out = d.join("qp.usda");
    let stage = d.join("stage.usda");
    fdls_ok(&[
        "solve",
        "--method",
        "qp",
        "--puppet",
        s(&ict.join("puppet.usdc")),
        "--markers",
        s(&ict.join("markers_neutral.usda")),
        "--shot",
        s(&shot),
        "--calibration",
        s(&take),
        "--stabilise",
        "--out",
        s(&out),
        "--stage",
        s(&stage),
    ]);
    let e = compare(&out, &ict.join("shots/sh070/truth_weights.usda"));
    eprintln!("sh070 matching solve: {e}");
    assert!(e["mae"].as_f64().unwrap() <= 0.085, "sh070 qp: {e}");
    let h = json(&c3dref(&[
        "head",
        s(&stage),
        s(&ict.join("markers_neutral.usda")),
        "noseBridge",
        s(&shot),
    ]));
    eprintln!("sh070 head on the stage: {h}");
    assert_eq!(h["frames"].as_u64(), Some(328));
    // Puppet units are cm: 1 cm.
    assert!(
        h["max"].as_f64().unwrap() < 1.0,
        "nose bridge off by {h} cm"
    );
}
