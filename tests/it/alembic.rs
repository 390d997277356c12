//! The Ogawa/Alembic reader against the real Alembic library (PyAlembic,
//! PyPI alembic3d): fixtures written by it, values read back by both.

use crate::util::*;
use std::path::Path;

fn fixtures() -> tempfile::TempDir {
    let dir = tmp();
    abcref(&["write", s(dir.path())]);
    dir
}

fn close(a: &serde_json::Value, b: &serde_json::Value, tol: f64, at: &str) {
    match (a, b) {
        (serde_json::Value::Array(x), serde_json::Value::Array(y)) => {
            assert_eq!(x.len(), y.len(), "{at}: lengths differ");
            for (i, (p, q)) in x.iter().zip(y).enumerate() {
                close(p, q, tol, &format!("{at}[{i}]"));
            }
        }
        (serde_json::Value::Number(x), serde_json::Value::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            assert!((x - y).abs() <= tol * (1.0 + y.abs()), "{at}: {x} != {y}");
        }
        _ => assert_eq!(a, b, "{at}"),
    }
}

#[test]
fn points_with_dropout_read_exactly() {
    let d = fixtures();
    let f = d.path().join("points_dropout.abc");
    let ours = json(&fdls_ok(&["abc", "dump", s(&f), "--object", "/markers"]));
    let theirs = json(&abcref(&["dump", s(&f), "/markers"]));
    // f32 positions and u64 ids: bit-exact.
    close(&ours["points"], &theirs["points"], 0.0, "points");
    assert_eq!(ours["markerNames"][2], "lipR_01");
    // `abc ls` reads as a listing: rates and frames, no Rust debug structs.
    let ls = fdls_ok(&["abc", "ls", s(&f)]);
    assert!(ls.contains("uniform, 24 fps from frame 1001"), "{ls}");
    assert!(ls.contains("/markers  Points"), "{ls}");
    assert!(ls.contains("10 samples, frames 1001-1010"), "{ls}");
    assert!(!ls.contains("Uniform {") && !ls.contains("[(\""), "{ls}");
    let t = json(&fdls_ok(&["track", "dump", "--shot", s(&f)]));
    let frames: Vec<f64> = (1001..=1010).map(|x| x as f64).collect();
    assert_eq!(t["frames"], serde_json::json!(frames));
    assert_eq!(t["timeCodesPerSecond"], 24.0);
    for (i, row) in t["positions"].as_array().unwrap().iter().enumerate() {
        assert_eq!(
            row[2].is_null(),
            (3..=5).contains(&i),
            "lipR_01 occluded exactly on 1004-1006 (row {i})"
        );
        assert!(!row[1].is_null());
    }
}

#[test]
fn maya_locators_with_full_op_stacks_and_hierarchy() {
    let d = fixtures();
    let f = d.path().join("locators.abc");
    for obj in [
        "/markers_grp",
        "/markers_grp/noseBridge",
        "/markers_grp/lipL_01",
        "/markers_grp/lipR_01",
        "/markers_grp/chinC",
    ] {
        let ours = json(&fdls_ok(&["abc", "dump", s(&f), "--object", obj]));
        let theirs = json(&abcref(&["dump", s(&f), obj]));
        let o: Vec<_> = ours["xform"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| serde_json::json!([x["time"], x["world"]]))
            .collect();
        let t: Vec<_> = theirs["xform"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| serde_json::json!([x["time"], x["world"]]))
            .collect();
        close(&serde_json::json!(o), &serde_json::json!(t), 1e-12, obj);
    }
    let t = json(&fdls_ok(&["track", "dump", "--shot", s(&f)]));
    assert_eq!(
        t["names"],
        serde_json::json!(["noseBridge", "lipL_01", "lipR_01", "chinC"])
    );
    for (i, row) in t["positions"].as_array().unwrap().iter().enumerate() {
        assert_eq!(
            row[1].is_null(),
            (2..=4).contains(&i),
            "lipL_01 hidden on 1003-1005 (row {i})"
        );
    }
}

#[test]
fn blender_matrix_xforms_read_exactly() {
    let d = fixtures();
    let f = d.path().join("blender.abc");
    for obj in [
        "/markers/noseBridge",
        "/markers/lipL_01",
        "/markers/lipR_01",
    ] {
        let ours = json(&fdls_ok(&["abc", "dump", s(&f), "--object", obj]));
        let theirs = json(&abcref(&["dump", s(&f), obj]));
        let o: Vec<_> = ours["xform"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x["world"].clone())
            .collect();
        let t: Vec<_> = theirs["xform"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x["world"].clone())
            .collect();
        close(&serde_json::json!(o), &serde_json::json!(t), 1e-12, obj);
    }
}

#[test]
fn polymesh_reads_exactly() {
    let d = fixtures();
    let f = d.path().join("mesh.abc");
    let ours = json(&fdls_ok(&["abc", "dump", s(&f), "--object", "/face"]));
    let theirs = json(&abcref(&["dump", s(&f), "/face"]));
    assert_eq!(ours["mesh"], theirs["mesh"]);
}

#[test]
fn acyclic_time_sampling_gives_its_own_frames() {
    let d = fixtures();
    let f = d.path().join("acyclic.abc");
    let ours = json(&fdls_ok(&["abc", "dump", s(&f), "--object", "/markers"]));
    let theirs = json(&abcref(&["dump", s(&f), "/markers"]));
    close(&ours["points"], &theirs["points"], 0.0, "points");
    let t = json(&fdls_ok(&["track", "dump", "--shot", s(&f)]));
    assert_eq!(t["frames"], serde_json::json!([1001.0, 1002.5, 1005.0]));
}

#[test]
#[cfg_attr(not(ict_data), ignore = "needs ../shared/ict-face")]
fn ict_alembic_shots_solve_to_reference_accuracy() {
    let ict = ict();
    let dir = tmp();
    for (shot, max_mae, fps) in [("sh020", 0.055, 24.0), ("sh030", 0.075, 48.0)] {
        let out = dir.path().join(format!("{shot}.usda"));
        ict_qp_solve(&ict, &format!("{shot}/markers.abc"), "1001", &out);
        let e = compare(&out, &ict.join(format!("shots/{shot}/truth_weights.usda")));
        assert!(e["mae"].as_f64().unwrap() <= max_mae, "{shot}: {e}");
        let expect_frames = if shot == "sh030" { 300 } else { 192 };
        assert_eq!(
            e["frames"], expect_frames,
            "{shot}: every truth frame solved at its own frame number"
        );
        let times = json(&usdref(&[
            "times",
            s(&out),
            "/Face/Skel/Anim.blendShapeWeights",
        ]));
        assert_eq!(times[0], 1001.0);
        let text = std::fs::read_to_string(&out).unwrap();
        assert!(
            text.contains(&format!("timeCodesPerSecond = {fps:?}")),
            "{shot}: rate"
        );
    }
}

#[test]
fn malformed_archives_are_errors_not_panics() {
    let d = fixtures();
    let bad = d.path().join("bad.abc");
    std::fs::write(&bad, b"\x89HDF\r\n\x1a\n0000000000000000").unwrap();
    fdls_fails(&["track", "info", "--shot", s(&bad)], &["bad.abc", "HDF5"]);
    std::fs::write(&bad, b"").unwrap();
    fdls_fails(&["track", "info", "--shot", s(&bad)], &["bad.abc"]);
    std::fs::write(&bad, b"Ogawa\x00\x00\x01\x10\x00\x00\x00\x00\x00\x00\x00").unwrap();
    fdls_fails(
        &["track", "info", "--shot", s(&bad)],
        &["bad.abc", "not closed"],
    );
    // Truncation at every point and byte corruption: always a clean error
    // (or, for a harmless flip, a track), never a panic.
    for name in ["points_dropout.abc", "locators.abc", "mesh.abc"] {
        let bytes = std::fs::read(d.path().join(name)).unwrap();
        let step = (bytes.len() / 200).max(1);
        for cut in (0..bytes.len()).step_by(step) {
            let r = std::panic::catch_unwind(|| {
                let a = fdls::alembic::ogawa::Ogawa::from_vec(
                    Path::new("t.abc"),
                    bytes[..cut].to_vec(),
                );
                a.and_then(fdls::alembic::Archive::from_ogawa)
                    .and_then(|a| fdls::alembic::describe(&a))
            });
            assert!(r.is_ok(), "{name}: panic when truncated at {cut}");
            assert!(
                r.unwrap().is_err(),
                "{name}: truncated at {cut} of {} should fail",
                bytes.len()
            );
        }
        let mut seed = 99u64;
        for _ in 0..2000 {
            let mut m = bytes.clone();
            for _ in 0..4 {
                seed = seed
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let i = (seed >> 20) as usize % m.len();
                m[i] = (seed >> 8) as u8;
            }
            let r = std::panic::catch_unwind(|| {
                let a = fdls::alembic::ogawa::Ogawa::from_vec(Path::new("t.abc"), m);
                a.and_then(fdls::alembic::Archive::from_ogawa)
                    .and_then(|a| fdls::alembic::describe(&a))
            });
            assert!(r.is_ok(), "{name}: panic on a corrupted archive");
        }
    }
}
