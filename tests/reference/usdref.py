"""Reference checks with Pixar's USD (usd-core) and scipy, run by the Rust
integration tests. Each subcommand prints JSON or exits non-zero with a reason.

This is the independent side of every test: it never imports fdls code.
"""
import hashlib
import json
import math
import sys

from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt


def skel_eval(puppet, weights_json, out_json):
    """Deformed points of every blend-shape mesh, concatenated, by UsdSkel's
    own BlendShapeQuery, plus fdls correctives (product of driver weights,
    read from the fdls schema attributes)."""
    weights = json.load(open(weights_json))
    stage = Usd.Stage.Open(puppet)
    out = []
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Mesh):
            continue
        binding = UsdSkel.BindingAPI(prim)
        names = binding.GetBlendShapesAttr().Get()
        if not names:
            continue
        query = UsdSkel.BlendShapeQuery(binding)
        w = Vt.FloatArray([float(weights.get(n, 0.0)) for n in names])
        ssw, bsi, ssi = query.ComputeSubShapeWeights(w)
        pts = Vt.Vec3fArray(UsdGeom.Mesh(prim).GetPointsAttr().Get())
        ok = query.ComputeDeformedPoints(
            ssw, bsi, ssi, query.ComputeBlendShapePointIndices(), query.ComputeSubShapePointOffsets(), pts
        )
        assert ok, "ComputeDeformedPoints failed"
        result = [[p[0], p[1], p[2]] for p in pts]
        rel = prim.GetRelationship("fdls:correctiveTargets")
        for target in rel.GetTargets() if rel else []:
            shape = stage.GetPrimAtPath(target)
            drivers = shape.GetAttribute("fdls:drivers").Get()
            a = 1.0
            for d in drivers:
                a *= float(weights.get(d, 0.0))
            bs = UsdSkel.BlendShape(shape)
            offs = bs.GetOffsetsAttr().Get()
            idx = bs.GetPointIndicesAttr().Get()
            for i, o in zip(idx, offs):
                for c in range(3):
                    result[i][c] += a * o[c]
        out.extend(result)
    json.dump(out, open(out_json, "w"))


def sha256(path):
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


def check_layer(layer, stage_path, puppet, expect_json):
    """The solve layer holds only overs with complete float[] arrays at every
    frame; the stage composes the same values; metadata and provenance match."""
    expect = json.load(open(expect_json))
    lay = Sdf.Layer.FindOrOpen(layer)
    assert lay is not None, "usd-core cannot open the layer"
    specs = []
    lay.Traverse(lay.pseudoRoot.path, lambda p: specs.append(p) if p.IsPrimPath() else None)
    for p in specs:
        spec = lay.GetPrimAtPath(p)
        assert spec.specifier == Sdf.SpecifierOver, f"{p} is not an over"
    anim_path = expect["anim"]
    anim = lay.GetPrimAtPath(anim_path)
    assert anim is not None, f"no {anim_path} in the layer"
    names = list(anim.attributes["blendShapes"].default)
    assert anim.attributes["blendShapes"].variability == Sdf.VariabilityUniform
    times = sorted(lay.ListTimeSamplesForPath(Sdf.Path(anim_path + ".blendShapeWeights")))
    assert times == expect["frames"], f"time codes {times[:3]}... != {expect['frames'][:3]}..."
    assert lay.timeCodesPerSecond == expect["tcps"], lay.timeCodesPerSecond
    assert lay.startTimeCode == expect["frames"][0] and lay.endTimeCode == expect["frames"][-1]
    fdls = lay.customLayerData["fdls"]
    for role, info in fdls["inputs"].items():
        assert info["sha256"] == sha256(expect["inputs"][role]), f"hash of {role} does not match"
    st = Usd.Stage.Open(stage_path)
    assert st.GetRootLayer().subLayerPaths is not None and len(st.GetLayerStack()) >= 3
    puppet_stage = Usd.Stage.Open(puppet)
    assert UsdGeom.GetStageUpAxis(st) == UsdGeom.GetStageUpAxis(puppet_stage)
    assert UsdGeom.GetStageMetersPerUnit(st) == UsdGeom.GetStageMetersPerUnit(puppet_stage)
    attr = st.GetPrimAtPath(anim_path).GetAttribute("blendShapeWeights")
    # Through UsdSkel as a DCC would read it.
    skel_anim = UsdSkel.Animation(st.GetPrimAtPath(anim_path))
    assert list(skel_anim.GetBlendShapesAttr().Get()) == names
    per_frame = {}
    for t in times:
        a = list(lay.QueryTimeSample(Sdf.Path(anim_path + ".blendShapeWeights"), t))
        b = list(attr.Get(t))
        assert len(a) == len(names), f"frame {t}: {len(a)} weights for {len(names)} channels"
        assert a == b, f"frame {t}: stage and layer disagree"
        per_frame[str(t)] = a
    print(json.dumps({"channels": names, "weights": per_frame}))


def author_edit(out, solve_layer, anim_path, channel, value, frames_csv, set_csv=None):
    """Writes an artist layer that copies the solve's arrays at `frames` and
    sets one channel (on `set_csv` frames only, if given), as a DCC edit does."""
    only = None if set_csv is None else {float(x) for x in set_csv.split(",")}
    src = Sdf.Layer.FindOrOpen(solve_layer)
    names = list(src.GetPrimAtPath(anim_path).attributes["blendShapes"].default)
    k = names.index(channel)
    stage = Usd.Stage.CreateNew(out)
    prim = stage.OverridePrim(anim_path)
    attr = prim.CreateAttribute("blendShapeWeights", Sdf.ValueTypeNames.FloatArray)
    for f in [float(x) for x in frames_csv.split(",")]:
        w = list(src.QueryTimeSample(Sdf.Path(anim_path + ".blendShapeWeights"), f))
        if only is None or f in only:
            w[k] = float(value)
        attr.Set(Vt.FloatArray(w), f)
    stage.GetRootLayer().Save()


def read_composed(stage_path, anim_path, frames_csv):
    st = Usd.Stage.Open(stage_path)
    attr = st.GetPrimAtPath(anim_path).GetAttribute("blendShapeWeights")
    names = list(st.GetPrimAtPath(anim_path).GetAttribute("blendShapes").Get())
    out = {f: list(attr.Get(float(f))) for f in frames_csv.split(",")}
    print(json.dumps({"channels": names, "weights": out}))


def times(layer, attr_path):
    lay = Sdf.Layer.FindOrOpen(layer)
    print(json.dumps(sorted(lay.ListTimeSamplesForPath(Sdf.Path(attr_path)))))


def transform_shot(src, dst, mode):
    """Variants of a Points shot: `mm` (millimetres), `fps48` (48 fps, frames
    renumbered from 2001), `nan` (one NaN), `rename` (one unknown marker name),
    `empty` (no samples), `dupname` (two markers with one name), `huge` (one
    marker at 3e38), `slip:NAME` (marker NAME slid 0.3 units out and 0.3
    down from the tenth sample on: a marker that came loose), `jitter:S`
    (Gaussian jitter of S units per coordinate added, seeded), `lost:NAMES`
    (the markers NAMES, comma-separated, or `*` for all, named but placed at
    no sample: lost for the whole take), `pop:NAME` (marker NAME 1.2 units
    out in x and 0.5 up on the 41st to 43rd samples: a tracker that jumped
    to the neighbouring dot for three frames)."""
    layer = Sdf.Layer.FindOrOpen(src)
    stage = Usd.Stage.Open(layer)
    pts_prim = next(p for p in stage.Traverse() if p.IsA(UsdGeom.Points))
    points = pts_prim.GetAttribute("points")
    ids = pts_prim.GetAttribute("ids")
    names = pts_prim.GetAttribute("markerNames")
    times = points.GetTimeSamples()
    out = Usd.Stage.CreateNew(dst)
    root_prim = out.DefinePrim("/Shot")
    out.SetDefaultPrim(root_prim)
    p = UsdGeom.Points.Define(out, "/Shot/Markers")
    mpu = UsdGeom.GetStageMetersPerUnit(stage)
    UsdGeom.SetStageUpAxis(out, UsdGeom.GetStageUpAxis(stage))
    tcps = stage.GetTimeCodesPerSecond()
    nm = list(names.Get())
    if mode == "rename":
        nm[3] = "notAMarker"
    if mode == "dupname":
        nm[4] = nm[3]
    na = p.GetPrim().CreateAttribute("markerNames", Sdf.ValueTypeNames.TokenArray, custom=True, variability=Sdf.VariabilityUniform)
    na.Set(nm)
    slipped = nm.index(mode[5:]) if mode.startswith("slip:") else None
    popped = nm.index(mode[4:]) if mode.startswith("pop:") else None
    lost = set()
    if mode.startswith("lost:"):
        lost = set(range(len(nm))) if mode[5:] == "*" else {nm.index(n) for n in mode[5:].split(",")}
    scale = 10.0 if mode == "mm" else 1.0
    UsdGeom.SetStageMetersPerUnit(out, mpu / scale)
    import numpy as np

    jitter = float(mode[7:]) if mode.startswith("jitter:") else 0.0
    rng = np.random.default_rng(5)
    new_times = []
    if mode != "empty":
        for i, t in enumerate(times):
            nt = 2001 + i if mode == "fps48" else t
            v = [Gf.Vec3f(q[0] * scale, q[1] * scale, q[2] * scale) for q in points.Get(t)]
            if mode == "nan" and i == 5:
                v[2] = Gf.Vec3f(float("nan"), 0, 0)
            if mode == "huge" and i == 5:
                v[2] = Gf.Vec3f(3e38, 0, 0)
            if mode.startswith("slip:") and i >= 10 and slipped in list(ids.Get(t)):
                k = list(ids.Get(t)).index(slipped)
                v[k] = Gf.Vec3f(v[k][0] + 0.3, v[k][1] - 0.3, v[k][2])
            if popped is not None and 40 <= i < 43 and popped in list(ids.Get(t)):
                k = list(ids.Get(t)).index(popped)
                v[k] = Gf.Vec3f(v[k][0] + 1.2, v[k][1] + 0.5, v[k][2])
            if jitter:
                v = [Gf.Vec3f(*(np.array(q) + rng.normal(0, jitter, 3)).tolist()) for q in v]
            i_t = list(ids.Get(t))
            keep = [k for k, m in enumerate(i_t) if m not in lost]
            p.GetPointsAttr().Set([v[k] for k in keep], nt)
            p.GetIdsAttr().Set([i_t[k] for k in keep], nt)
            new_times.append(nt)
    out.SetTimeCodesPerSecond(48.0 if mode == "fps48" else tcps)
    if new_times:
        out.SetStartTimeCode(new_times[0])
        out.SetEndTimeCode(new_times[-1])
    out.GetRootLayer().Save()


def solve_settings(layer):
    """The settings an fdls layer recorded (customLayerData fdls.settings)."""
    lay = Sdf.Layer.FindOrOpen(layer)
    print(json.dumps(dict(lay.customLayerData["fdls"]["settings"])))


def drop_setting(layer, key):
    """Removes one recorded setting, as a layer from an fdls without it has none."""
    lay = Sdf.Layer.FindOrOpen(layer)
    data = dict(lay.customLayerData)
    fdls = dict(data["fdls"])
    settings = dict(fdls["settings"])
    del settings[key]
    fdls["settings"] = settings
    data["fdls"] = fdls
    lay.customLayerData = data
    lay.Save()


def offset_channel(src, dst, channel, delta):
    """A copy of weight layer `src` with `delta` added to one channel at every time sample."""
    lay = Sdf.Layer.FindOrOpen(src)
    out = Sdf.Layer.CreateNew(dst)
    out.TransferContent(lay)
    stage = Usd.Stage.Open(out)
    for prim in stage.TraverseAll():
        a = prim.GetAttribute("blendShapeWeights")
        if a and a.GetTimeSamples():
            c = list(prim.GetAttribute("blendShapes").Get()).index(channel)
            for t in a.GetTimeSamples():
                w = list(a.Get(t))
                w[c] += float(delta)
                a.Set(Vt.FloatArray(w), t)
    out.Save()


def write_bad_puppet(dst, mode):
    """`noshapes`: a SkelRoot with a mesh but no blend shapes. `noroot`: no SkelRoot."""
    st = Usd.Stage.CreateNew(dst)
    if mode == "noshapes":
        root = UsdSkel.Root.Define(st, "/Face")
        st.SetDefaultPrim(root.GetPrim())
        m = UsdGeom.Mesh.Define(st, "/Face/Head")
        m.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (0, 1, 0)])
        m.CreateFaceVertexCountsAttr([3])
        m.CreateFaceVertexIndicesAttr([0, 1, 2])
    else:
        UsdGeom.Xform.Define(st, "/Face")
    st.GetRootLayer().Save()


def edit_puppet(src, dst, channel, scale):
    """A copy of a puppet with one blend shape's offsets scaled (a shape edit)."""
    import shutil

    shutil.copy(src, dst)
    st = Usd.Stage.Open(dst)
    for prim in st.Traverse():
        if prim.IsA(UsdSkel.BlendShape) and prim.GetName() == channel:
            a = UsdSkel.BlendShape(prim).GetOffsetsAttr()
            a.Set(Vt.Vec3fArray([Gf.Vec3f(o) * float(scale) for o in a.Get()]))
    st.GetRootLayer().Save()


RENAMES = {"jawOpen": "JAW_open", "mouthSmile_L": "SMILE_l", "mouthSmile_R": "SMILE_both"}


def rename_puppet(src, dst):
    """Another character: the puppet moved to /Character with three channels renamed."""
    s = Sdf.Layer.FindOrOpen(src)
    d = Sdf.Layer.CreateNew(dst)
    Sdf.CopySpec(s, "/Face", d, "/Character")
    d.defaultPrim = "Character"
    for key in ("upAxis", "metersPerUnit"):
        if s.pseudoRoot.HasInfo(key):
            d.pseudoRoot.SetInfo(key, s.pseudoRoot.GetInfo(key))
    d.Save()
    st = Usd.Stage.Open(dst)
    for prim in st.Traverse():
        for name in ("skel:blendShapes", "blendShapes", "fdls:drivers"):
            a = prim.GetAttribute(name)
            if a and a.HasAuthoredValue():
                a.Set(Vt.TokenArray([RENAMES.get(t, t) for t in a.Get()]))
    st.GetRootLayer().Save()


def to_usdc(src, dst):
    """The layer re-written by usd-core in the binary crate format."""
    Sdf.Layer.FindOrOpen(src).Export(dst)


def anchor_dump(path):
    st = Usd.Stage.Open(path)
    root = st.GetPrimAtPath("/FdlsAnchors")
    out = {"version": root.GetAttribute("fdls:schemaVersion").Get(), "anchors": []}
    for c in root.GetChildren():
        g = lambda n: c.GetAttribute(n).Get()
        out["anchors"].append({
            "frame": g("fdls:anchor:frame"),
            "source": str(g("fdls:anchor:source")),
            "source_frame": g("fdls:anchor:sourceFrame"),
            "source_edits": g("fdls:anchor:sourceEdits"),
            "channels": list(g("fdls:anchor:channels") or []),
            "weights": [float(x) for x in (g("fdls:anchor:weights") or [])],
            "partial": list(g("fdls:anchor:partialChannels") or []),
        })
    print(json.dumps(out))


def scipy_check(problem_json):
    """Re-solves every exported frame with scipy's BVLS on the same rows and
    compares the objective: fdls must be at least as good (KKT-optimal)."""
    import numpy as np
    from scipy.optimize import lsq_linear

    doc = json.load(open(problem_json))
    B = np.array(doc["basis"])
    b0 = np.array(doc["rest"])
    worst = 0.0
    maxdiff = 0.0
    for fr in doc["frames"]:
        rows = []
        x = []
        for m, p in enumerate(fr["x"]):
            if p is not None:
                rows += [3 * m, 3 * m + 1, 3 * m + 2]
                x += p
        A = B[rows]
        y = np.array(x) - b0[rows]
        ref = lsq_linear(A, y, bounds=(0, 1), method="bvls")
        w = np.array(fr["w"])
        assert np.all(w >= 0) and np.all(w <= 1), "fdls weights out of bounds"
        f_fdls = float(np.sum((A @ w - y) ** 2))
        f_ref = float(np.sum((A @ ref.x - y) ** 2))
        worst = max(worst, (f_fdls - f_ref) / max(f_ref, 1e-12))
        maxdiff = max(maxdiff, float(np.max(np.abs(w - ref.x))))
    print(json.dumps({"worst_relative_excess": worst, "max_weight_diff": maxdiff, "frames": len(doc["frames"])}))


def scipy_bench(problem_json, repeats="3"):
    """Frames/s of scipy's lsq_linear(method="bvls") on the exported problems
    (the per-frame work fdls does: row selection, solve)."""
    import time
    import numpy as np
    from scipy.optimize import lsq_linear

    doc = json.load(open(problem_json))
    B = np.array(doc["basis"])
    b0 = np.array(doc["rest"])
    frames = []
    for fr in doc["frames"]:
        rows, x = [], []
        for m, p in enumerate(fr["x"]):
            if p is not None:
                rows += [3 * m, 3 * m + 1, 3 * m + 2]
                x += p
        frames.append((np.array(rows), np.array(x)))
    best = float("inf")
    for _ in range(int(repeats)):
        t = time.perf_counter()
        for rows, x in frames:
            lsq_linear(B[rows], x - b0[rows], bounds=(0, 1), method="bvls")
        best = min(best, time.perf_counter() - t)
    print(json.dumps({"frames": len(frames), "seconds": best, "fps": len(frames) / best}))


def scipy_lbfgsb_bench(problem_json, repeats="3"):
    """Frames/s of scipy's L-BFGS-B on fdls's per-frame fine-tune problems
    (mean squared lip-marker distance in mm², 0 <= w <= 1), and how the
    objective fdls reached compares with scipy's."""
    import time
    import numpy as np
    from scipy.optimize import minimize

    doc = json.load(open(problem_json))
    probs = [(np.array(f["a"]), np.array(f["y"]), np.array(f["x0"])) for f in doc["frames"]]

    def fun(x, a, y):
        r = a @ x - y
        return r @ r / len(y), 2.0 * (a.T @ r) / len(y)

    best, results = float("inf"), []
    for _ in range(int(repeats)):
        t = time.perf_counter()
        results = [minimize(fun, x0, args=(a, y), jac=True, method="L-BFGS-B", bounds=[(0, 1)] * len(x0)).x
                   for a, y, x0 in probs]
        best = min(best, time.perf_counter() - t)
    gaps = [fun(np.array(o), a, y)[0] - fun(x, a, y)[0] for (a, y, _), x, o in zip(probs, results, doc["ours"])]
    print(json.dumps({"frames": len(probs), "seconds": best, "fps": len(probs) / best,
                      "mean_gap": float(np.mean(gaps)), "worst_gap": float(np.max(gaps))}))


def deformed_points(prim, names, channel, weight=1.0):
    """The mesh prim's points with `channel` at `weight` and its other blend
    shapes `names` at 0, as UsdSkel's BlendShapeQuery deforms them (the rest
    points where the mesh does not bind the channel)."""
    import numpy as np

    pts = Vt.Vec3fArray(UsdGeom.Mesh(prim).GetPointsAttr().Get())
    if channel in names:
        query = UsdSkel.BlendShapeQuery(UsdSkel.BindingAPI(prim))
        w = Vt.FloatArray([weight if n == channel else 0.0 for n in names])
        ssw, bsi, ssi = query.ComputeSubShapeWeights(w)
        assert query.ComputeDeformedPoints(
            ssw, bsi, ssi, query.ComputeBlendShapePointIndices(), query.ComputeSubShapePointOffsets(), pts)
    return np.array(pts, dtype=float)


def skel_meshes(stage):
    """The stage's meshes with their blend shape names, every channel once
    (in the meshes' order), and all their rest points, concatenated."""
    import numpy as np

    meshes, channels = [], []
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Mesh):
            names = UsdSkel.BindingAPI(prim).GetBlendShapesAttr().Get() or []
            meshes.append((prim, list(names)))
            channels += [n for n in names if n not in channels]
    rest = np.concatenate([np.array(UsdGeom.Mesh(p).GetPointsAttr().Get(), dtype=float) for p, _ in meshes])
    return meshes, channels, rest


def markers_on_points(markers, rest, meters_per_unit):
    """The neutral markers' names and the rest point each sits on (they
    must sit on mesh points), in a puppet of `meters_per_unit`."""
    import numpy as np

    mstage = Usd.Stage.Open(markers)
    points = next(p for p in mstage.Traverse() if p.IsA(UsdGeom.Points))
    names = list(points.GetAttribute("markerNames").Get())
    pos = np.array(UsdGeom.Points(points).GetPointsAttr().Get(), dtype=float)
    pos *= UsdGeom.GetStageMetersPerUnit(mstage) / meters_per_unit
    at = [int(np.argmin(((rest - p) ** 2).sum(1))) for p in pos]
    assert max(np.sqrt(((rest[v] - p) ** 2).sum()) for v, p in zip(at, pos)) < 1e-5, "markers must sit on mesh points"
    return names, at


def coverage(puppet, markers, marker_error_mm, out_json, exclude=""):
    """How well neutral markers sitting on mesh points determine each
    channel: the posterior (BᵀB/s² + I)⁻¹ of the chords g(e_c) − rest that
    UsdSkel's BlendShapeQuery gives at those points, with numpy."""
    import numpy as np

    stage = Usd.Stage.Open(puppet)
    mpu = UsdGeom.GetStageMetersPerUnit(stage)
    meshes, channels, rest = skel_meshes(stage)

    def deformed(channel):
        return np.concatenate([deformed_points(prim, names, channel) for prim, names in meshes])

    names, at = markers_on_points(markers, rest, mpu)
    left_out = set(n for n in exclude.split(",") if n)
    keep = [i for i, n in enumerate(names) if n not in left_out]
    chords = np.stack([(deformed(c) - rest)[[at[i] for i in keep]].reshape(-1) for c in channels], 1)
    s = float(marker_error_mm) / (mpu * 1000.0)
    sigma = np.linalg.inv(chords.T @ chords / s**2 + np.eye(len(channels)))
    sd = np.sqrt(np.diag(sigma))
    corr = sigma / np.outer(sd, sd)
    motion = np.linalg.norm(chords.reshape(len(keep), 3, len(channels)), axis=1)  # markers × channels
    most_moved = {c: names[keep[int(np.argmax(motion[:, k]))]] for k, c in enumerate(channels)}
    json.dump({"channels": channels, "sd": sd.tolist(), "correlation": corr.tolist(), "most_moved": most_moved},
              open(out_json, "w"))


def held_poses(puppet, markers, levels_csv, hold, out, lost_csv=""):
    """A marker track of the puppet's own markers (which must sit on mesh
    points) holding each channel alone at each level for `hold` frames,
    after `hold` frames of neutral, deformed by UsdSkel's BlendShapeQuery:
    frame 1001 on, channels in the order of the meshes' blendShapes, levels
    within each. Written in the puppet's units and up axis; the markers
    named in `lost_csv` are occluded on every frame after the neutral ones."""
    import numpy as np

    stage = Usd.Stage.Open(puppet)
    meshes, channels, rest = skel_meshes(stage)
    names, at = markers_on_points(markers, rest, UsdGeom.GetStageMetersPerUnit(stage))
    poses = [rest[at]]
    for c in channels:
        for level in (float(x) for x in levels_csv.split(",")):
            poses.append(np.concatenate([deformed_points(prim, n, c, level) for prim, n in meshes])[at])
    hold = int(hold)
    out_stage = Usd.Stage.CreateNew(out)
    out_stage.SetMetadata("metersPerUnit", UsdGeom.GetStageMetersPerUnit(stage))
    UsdGeom.SetStageUpAxis(out_stage, UsdGeom.GetStageUpAxis(stage))
    out_stage.SetStartTimeCode(1001)
    out_stage.SetEndTimeCode(1000 + hold * len(poses))
    out_stage.SetTimeCodesPerSecond(24)
    out_stage.SetDefaultPrim(out_stage.DefinePrim("/Shot"))
    track = UsdGeom.Points.Define(out_stage, "/Shot/Markers")
    track.GetPrim().CreateAttribute(
        "markerNames", Sdf.ValueTypeNames.TokenArray, custom=True, variability=Sdf.VariabilityUniform).Set(names)
    lost = set(n for n in lost_csv.split(",") if n)
    for k, pose in enumerate(poses):
        seen = [i for i, n in enumerate(names) if k == 0 or n not in lost]
        for f in range(hold):
            t = 1001 + k * hold + f
            track.GetPointsAttr().Set(Vt.Vec3fArray([Gf.Vec3f(*map(float, pose[i])) for i in seen]), t)
            track.GetIdsAttr().Set(Vt.Int64Array(seen), t)
    out_stage.GetRootLayer().Save()
    print(json.dumps({"channels": channels, "frames": hold * len(poses)}))


def closest_on_triangles(p, a, b, c):
    """Barycentric coordinates (n × 3) of the points of triangles abc (n × 3
    each) closest to p: Ericson's Voronoi-region walk, vectorised."""
    import numpy as np

    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = (ab * ap).sum(1), (ac * ap).sum(1)
    bp = p - b
    d3, d4 = (ab * bp).sum(1), (ac * bp).sum(1)
    cp = p - c
    d5, d6 = (ab * cp).sum(1), (ac * cp).sum(1)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        out = np.stack([va / denom, vb / denom, vc / denom], 1)  # inside
        cases = [
            (d1 <= 0) & (d2 <= 0), (d3 >= 0) & (d4 <= d3), (d6 >= 0) & (d5 <= d6),
            (vc <= 0) & (d1 >= 0) & (d3 <= 0), (vb <= 0) & (d2 >= 0) & (d6 <= 0),
            (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0),
        ]
        v_ab, w_ac = d1 / (d1 - d3), d2 / (d2 - d6)
        w_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        one, zero = np.ones_like(d1), np.zeros_like(d1)
        values = [
            np.stack([one, zero, zero], 1), np.stack([zero, one, zero], 1), np.stack([zero, zero, one], 1),
            np.stack([1 - v_ab, v_ab, zero], 1), np.stack([1 - w_ac, zero, w_ac], 1),
            np.stack([zero, 1 - w_bc, w_bc], 1),
        ]
    # Ericson's order: the first region that holds wins.
    for case, value in reversed(list(zip(cases, values))):
        out[case] = value[case]
    return out


def near_pieces(puppet, markers, within_mm, out_json):
    """The neutral markers within `within_mm` of another connected piece of
    the mesh (vertices at one position joined) than their own, with numpy
    and scipy on UsdGeom's points and faces and UsdSkel's deformed points:
    the distance, that piece's size, and the channel whose full-weight motion
    differs most between the marker and that piece's nearest point."""
    import numpy as np
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    stage = Usd.Stage.Open(puppet)
    mm = UsdGeom.GetStageMetersPerUnit(stage) * 1000.0
    prim = next(p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh))
    mesh = UsdGeom.Mesh(prim)
    rest = np.array(mesh.GetPointsAttr().Get(), dtype=float)
    counts, indices = mesh.GetFaceVertexCountsAttr().Get(), np.array(mesh.GetFaceVertexIndicesAttr().Get())
    tris, o = [], 0
    for n in counts:
        tris += [(indices[o], indices[o + k], indices[o + k + 1]) for k in range(1, n - 1)]
        o += n
    tris = np.array(tris)
    _, weld = np.unique(rest, axis=0, return_inverse=True)
    weld = weld.ravel()
    edges = np.concatenate([tris[:, [0, 1]], tris[:, [0, 2]]])
    g = coo_matrix((np.ones(len(edges)), (weld[edges[:, 0]], weld[edges[:, 1]])), shape=(weld.max() + 1,) * 2)
    piece = connected_components(g, directed=False)[1][weld]
    names = list(UsdSkel.BindingAPI(prim).GetBlendShapesAttr().Get())
    motion = [deformed_points(prim, names, c) - rest for c in names]
    mstage = Usd.Stage.Open(markers)
    points = next(p for p in mstage.Traverse() if p.IsA(UsdGeom.Points))
    pos = np.array(UsdGeom.Points(points).GetPointsAttr().Get(), dtype=float)
    pos *= UsdGeom.GetStageMetersPerUnit(mstage) * 1000.0 / mm
    found = []
    for name, p in zip(points.GetAttribute("markerNames").Get(), pos):
        v = int(np.argmin(((rest - p) ** 2).sum(1)))
        assert np.sqrt(((rest[v] - p) ** 2).sum()) < 1e-5, "markers must sit on mesh points"
        other = np.flatnonzero(piece[tris[:, 0]] != piece[v])
        a, b, c = (rest[tris[other, k]] for k in range(3))
        bary = closest_on_triangles(p, a, b, c)
        q = bary[:, :1] * a + bary[:, 1:2] * b + bary[:, 2:] * c
        d = np.sqrt(((q - p) ** 2).sum(1))
        i = int(np.argmin(d))
        if d[i] * mm > float(within_mm):
            continue
        t = tris[other[i]]
        diff = [np.linalg.norm(m[v] - bary[i] @ m[t]) * mm for m in motion]
        k = int(np.argmax(diff))
        if diff[k] < 0.1:
            continue
        found.append({"marker": name, "distance_mm": float(d[i] * mm), "piece_points": int((piece == piece[t[0]]).sum()),
                      "channel": names[k], "difference_mm": float(diff[k])})
    found.sort(key=lambda f: f["distance_mm"])
    json.dump(found, open(out_json, "w"))


if __name__ == "__main__":
    cmd, args = sys.argv[1], sys.argv[2:]
    {
        "skel-eval": skel_eval,
        "check-layer": check_layer,
        "author-edit": author_edit,
        "read-composed": read_composed,
        "times": times,
        "transform-shot": transform_shot,
        "settings": solve_settings,
        "drop-setting": drop_setting,
        "offset-channel": offset_channel,
        "bad-puppet": write_bad_puppet,
        "scipy-check": scipy_check,
        "edit-puppet": edit_puppet,
        "scipy-bench": scipy_bench,
        "rename-puppet": rename_puppet,
        "anchor-dump": anchor_dump,
        "to-usdc": to_usdc,
        "scipy-lbfgsb-bench": scipy_lbfgsb_bench,
        "coverage": coverage,
        "near-pieces": near_pieces,
        "held-poses": held_poses,
    }[cmd](*args)
