//! g(w) against UsdSkel's own blend-shape evaluation (usd-core), on the
//! sample puppet (in-between and corrective) and the ICT puppet.

use crate::util::*;
use std::path::Path;

fn lcg(seed: &mut u64) -> f64 {
    *seed = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    ((*seed >> 11) as f64) / ((1u64 << 53) as f64)
}

/// Evaluates `weights` with fdls and with UsdSkel; returns the max abs difference.
fn compare(puppet: &Path, dir: &Path, weights: serde_json::Value) -> f64 {
    let wj = dir.join("w.json");
    std::fs::write(&wj, weights.to_string()).unwrap();
    let (ours, theirs) = (dir.join("ours.json"), dir.join("theirs.json"));
    fdls_ok(&[
        "rig",
        "eval",
        "--puppet",
        s(puppet),
        "--weights",
        s(&wj),
        "--out",
        s(&ours),
    ]);
    usdref(&["skel-eval", s(puppet), s(&wj), s(&theirs)]);
    let a: Vec<[f64; 3]> = serde_json::from_str(&std::fs::read_to_string(ours).unwrap()).unwrap();
    let b: Vec<[f64; 3]> = serde_json::from_str(&std::fs::read_to_string(theirs).unwrap()).unwrap();
    assert_eq!(a.len(), b.len(), "point counts differ");
    a.iter()
        .zip(&b)
        .flat_map(|(p, q)| (0..3).map(move |c| (p[c] - q[c]).abs()))
        .fold(0.0, f64::max)
}

#[test]
fn sample_puppet_matches_usdskel_including_inbetweens_and_extrapolation() {
    let dir = tmp();
    sample(dir.path());
    let puppet = dir.path().join("puppet.usda");
    // jawOpen crosses its in-between at 0.5 and leaves [0, 1] on both sides.
    for (k, jaw) in [0.0, 0.3, 0.5, 0.8, 1.0, 1.4, -0.25]
        .into_iter()
        .enumerate()
    {
        let mut seed = 11 + k as u64;
        let names = [
            "browDown_L",
            "cheekPuff_R",
            "eyeBlink_L",
            "jawLeft",
            "mouthPucker",
            "mouthSmile_L",
            "mouthSmile_R",
        ];
        let mut w = serde_json::Map::new();
        for n in names {
            w.insert(n.into(), (1.4 * lcg(&mut seed) - 0.2).into());
        }
        w.insert("jawOpen".into(), jaw.into());
        let d = compare(&puppet, dir.path(), serde_json::Value::Object(w));
        assert!(d < 1e-5, "jawOpen {jaw}: max difference {d} to UsdSkel");
    }
}

#[test]
#[cfg_attr(not(ict_data), ignore = "needs ../shared/ict-face")]
fn ict_puppet_matches_usdskel() {
    let ict = ict();
    let dir = tmp();
    let info = fdls_ok(&["rig", "info", "--puppet", s(&ict.join("puppet.usdc"))]);
    assert!(
        info.contains("channels    53") && info.contains("points      26719"),
        "{info}"
    );
    let rig = fdls_json(&["rig", "info", "--puppet", s(&ict.join("puppet.usdc"))]);
    let names: Vec<String> = rig["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["name"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(names.len(), 53);
    let mut seed = 5;
    for _ in 0..3 {
        let w: serde_json::Map<String, serde_json::Value> = names
            .iter()
            .map(|n| (n.clone(), (1.4 * lcg(&mut seed) - 0.2).into()))
            .collect();
        let d = compare(
            &ict.join("puppet.usdc"),
            dir.path(),
            serde_json::Value::Object(w),
        );
        assert!(d < 1e-5, "max difference {d} to UsdSkel");
    }
}

/// `fdls rig coverage` of the sample against numpy on UsdSkel's own chords:
/// every channel's posterior sd and every listed pair's correlation, with
/// the whole layout and with the marker that sees most of a blink left out.
#[test]
fn coverage_matches_usdskel_chords_and_losing_a_marker_costs_its_channels() {
    let dir = tmp();
    sample(dir.path());
    let (puppet, markers) = (
        dir.path().join("puppet.usda"),
        dir.path().join("markers_neutral.usda"),
    );
    let check = |exclude: &str| -> serde_json::Value {
        let mut args = coverage_args(&puppet, &markers);
        args.extend(["--marker-error-mm", "0.8", "--pairs", "1000"]);
        if !exclude.is_empty() {
            args.extend(["--exclude-markers", exclude]);
        }
        let ours = fdls_json(&args);
        let theirs_path = dir.path().join("coverage_ref.json");
        usdref(&[
            "coverage",
            s(&puppet),
            s(&markers),
            "0.8",
            s(&theirs_path),
            exclude,
        ]);
        let theirs = json(&std::fs::read_to_string(&theirs_path).unwrap());
        let names: Vec<&str> = theirs["channels"]
            .as_array()
            .unwrap()
            .iter()
            .map(|n| n.as_str().unwrap())
            .collect();
        let at = |n: &str| names.iter().position(|m| *m == n).unwrap();
        let channels = ours["channels"].as_array().unwrap();
        assert_eq!(channels.len(), names.len());
        let mut last = f64::INFINITY;
        for c in channels {
            let sd = c["sd"].as_f64().unwrap();
            let want = theirs["sd"][at(c["name"].as_str().unwrap())]
                .as_f64()
                .unwrap();
            assert!(
                (sd - want).abs() < 1e-5 * want.max(1e-3),
                "{c}: numpy says {want}"
            );
            assert!(sd <= last, "channels are listed least determined first");
            last = sd;
        }
        for (key, negative) in [("alike", true), ("opposed", false)] {
            let pairs = ours[key].as_array().unwrap();
            for p in pairs {
                let r = p["correlation"].as_f64().unwrap();
                let want = theirs["correlation"][at(p["a"].as_str().unwrap())]
                    [at(p["b"].as_str().unwrap())]
                .as_f64()
                .unwrap();
                assert!((r - want).abs() < 1e-5, "{p}: numpy says {want}");
                assert_eq!(r < 0.0, negative, "{key}: {p}");
            }
        }
        let mut ours = ours;
        ours["reference_most_moved"] = theirs["most_moved"].clone();
        ours
    };
    let whole = check("");
    let sd_of = |o: &serde_json::Value, n: &str| -> f64 {
        o["channels"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["name"] == n)
            .unwrap()["sd"]
            .as_f64()
            .unwrap()
    };
    // The sample's jaw left and right undo each other: only their difference is seen.
    assert_eq!(whole["opposed"][0]["a"], "jawLeft");
    assert!(whole["opposed"][0]["correlation"].as_f64().unwrap() > 0.99);
    // Without the marker eyeBlink_L moves most (numpy's pick) the blink is
    // pinned far less well, and no channel better.
    let marker = whole["reference_most_moved"]["eyeBlink_L"]
        .as_str()
        .unwrap()
        .to_string();
    let without = check(&marker);
    assert_eq!(without["markers_excluded"][0], marker.as_str());
    assert!(
        sd_of(&without, "eyeBlink_L") > 1.2 * sd_of(&whole, "eyeBlink_L"),
        "leaving out {marker}: {} -> {}",
        sd_of(&whole, "eyeBlink_L"),
        sd_of(&without, "eyeBlink_L")
    );
    for c in whole["channels"].as_array().unwrap() {
        let n = c["name"].as_str().unwrap();
        assert!(
            sd_of(&without, n) >= sd_of(&whole, n) - 1e-12,
            "{n} got better without {marker}"
        );
    }
}

/// `fdls rig coverage` lists the ICT markers that lie within 1 mm of
/// another piece of the head mesh, as numpy and scipy find them on
/// UsdGeom's faces and UsdSkel's deformed points: the right upper-lid
/// marker 0.15 mm from an eye shell that its blink does not move, among
/// them. The sample's one-piece face has none.
#[test]
#[cfg_attr(not(ict_data), ignore = "needs ../shared/ict-face")]
fn coverage_lists_markers_near_another_mesh_piece_as_numpy_finds_them() {
    let ict = ict();
    let (puppet, markers) = (ict.join("puppet.usdc"), ict.join("markers_neutral.usda"));
    let dir = tmp();
    let theirs_path = dir.path().join("near.json");
    usdref(&[
        "near-pieces",
        s(&puppet),
        s(&markers),
        "1.0",
        s(&theirs_path),
    ]);
    let theirs = json(&std::fs::read_to_string(&theirs_path).unwrap());
    let ours = fdls_json(&coverage_args(&puppet, &markers));
    let (ours, theirs) = (
        ours["near_other_pieces"].as_array().unwrap(),
        theirs.as_array().unwrap(),
    );
    assert_eq!(ours.len(), theirs.len(), "{ours:?}\nnumpy: {theirs:?}");
    for (o, t) in ours.iter().zip(theirs) {
        for key in ["marker", "channel", "piece_points"] {
            assert_eq!(o[key], t[key], "{key}: {o} vs numpy {t}");
        }
        for key in ["distance_mm", "difference_mm"] {
            let (a, b) = (o[key].as_f64().unwrap(), t[key].as_f64().unwrap());
            assert!((a - b).abs() < 1e-5 * b.max(1.0), "{key}: {o} vs numpy {t}");
        }
    }
    assert_eq!(ours[0]["marker"], "eyeR_03");
    assert_eq!(ours[0]["channel"], "eyeBlink_R");
    let text = fdls_ok(&coverage_args(&puppet, &markers));
    assert!(
        text.contains("eyeR_03      0.15 mm from a 770-point piece"),
        "{text}"
    );

    sample(dir.path());
    let (puppet, markers) = (
        dir.path().join("puppet.usda"),
        dir.path().join("markers_neutral.usda"),
    );
    let sample = fdls_json(&coverage_args(&puppet, &markers));
    assert_eq!(sample["near_other_pieces"], serde_json::json!([]));
}

/// `fdls rig coverage --puppet P --markers M`.
fn coverage_args<'a>(puppet: &'a Path, markers: &'a Path) -> Vec<&'a str> {
    vec![
        "rig",
        "coverage",
        "--puppet",
        s(puppet),
        "--markers",
        s(markers),
    ]
}
