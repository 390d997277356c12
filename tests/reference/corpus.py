"""Writes the bad-input corpus: files an adversarial user, a broken export or
a failing disk would hand fdls, each derived from a valid file of the sample
(written by `fdls sample`) with usd-core, or from the Alembic and C3D/TRC
fixtures (PyAlembic, ezc3d). tests/it/bad_input.rs runs every reading command
on every file and asserts no panic, abort, hang or silent non-finite output.

usage: corpus.py SAMPLE_DIR FIXTURES_DIR OUT_DIR
  SAMPLE_DIR:   `fdls sample` output (puppet.usda, markers_neutral.usda,
                shot/markers.usda, shot/truth_weights.usda, rom.usda,
                sequence.toml) plus qp.usda (a solve) and anchors.usda
  FIXTURES_DIR: points_dropout.abc (abcref.py write), world.c3d, world.trc
  OUT_DIR:      gets the files and corpus.json: [{"file", "role", "case"}]
"""

import json
import math
import os
import random
import shutil
import sys
from pathlib import Path

from pxr import Sdf, Usd, UsdGeom, Vt

rng = random.Random(20261215)
cases = []


def add(path, role, case):
    cases.append({"file": str(path), "role": role, "case": case})


def garbage(out):
    for ext, role in [("usda", "layer"), ("usdc", "layer"), ("abc", "track"), ("c3d", "track"),
                      ("trc", "track"), ("toml", "config"), ("json", "model")]:
        for n in (0, 7, 4096):
            p = out / f"garbage_{n}.{ext}"
            p.write_bytes(bytes(rng.randrange(256) for _ in range(n)))
            add(p, role, f"{n} random bytes")
    # Text that looks like the format but is not.
    p = out / "text_like.usda"
    p.write_text("#usda 1.0\n(\n    upAxis = \"Y\"\n)\ndef Points \"M\" { point3f[] points = [(0, 3.7 10.7)] }\n")
    add(p, "layer", "usda with a malformed tuple")
    p = out / "bad_array.usda"
    p.write_text("#usda 1.0\ndef Points \"M\" { int[] ids = [0, 1,, 2] }\n")
    add(p, "layer", "usda with a malformed array")


def truncations_and_flips(out, src, role, stem):
    data = Path(src).read_bytes()
    ext = Path(src).suffix
    for frac in (0.1, 0.5, 0.9, 0.999):
        p = out / f"{stem}_trunc{int(frac * 1000)}{ext}"
        p.write_bytes(data[: int(len(data) * frac)])
        add(p, role, f"{Path(src).name} truncated to {frac:.1%}")
    for k in range(6):
        b = bytearray(data)
        for _ in range(1 + k):
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
        p = out / f"{stem}_flip{k}{ext}"
        p.write_bytes(bytes(b))
        add(p, role, f"{Path(src).name} with {1 + k} bit flip(s)")


def points_variant(src, dst, edit):
    """A copy of a Points track with `edit(names, frame_index, points)`."""
    st = Usd.Stage.Open(str(src))
    prim = next(p for p in st.Traverse() if p.IsA(UsdGeom.Points))
    out = Usd.Stage.CreateNew(str(dst))
    UsdGeom.SetStageUpAxis(out, UsdGeom.GetStageUpAxis(st))
    UsdGeom.SetStageMetersPerUnit(out, UsdGeom.GetStageMetersPerUnit(st))
    out.SetTimeCodesPerSecond(st.GetTimeCodesPerSecond())
    root = out.DefinePrim("/Shot")
    out.SetDefaultPrim(root)
    pts = UsdGeom.Points.Define(out, "/Shot/Markers")
    names = list(prim.GetAttribute("markerNames").Get())
    a = pts.GetPrim().CreateAttribute("markerNames", Sdf.ValueTypeNames.TokenArray, custom=True,
                                      variability=Sdf.VariabilityUniform)
    times = prim.GetAttribute("points").GetTimeSamples() or [Usd.TimeCode.Default()]
    for i, t in enumerate(times):
        v = [list(q) for q in prim.GetAttribute("points").Get(t)]
        names = edit(names, i, v) or names
        pts.GetPointsAttr().Set(Vt.Vec3fArray([tuple(q) for q in v]), t)
        ids = prim.GetAttribute("ids")
        if ids and ids.HasAuthoredValue():
            pts.GetIdsAttr().Set(ids.Get(t), t)
    a.Set(names)
    if len(times) > 1:
        out.SetStartTimeCode(times[0])
        out.SetEndTimeCode(times[-1])
    out.GetRootLayer().Save()


def weights_variant(src, dst, value, frame_index=3, channel=2):
    layer = Sdf.Layer.FindOrOpen(str(src))
    out = Sdf.Layer.CreateNew(str(dst))
    out.TransferContent(layer)
    # Drop fdls's provenance: the copy is not fdls's to overwrite.
    out.customLayerData = {}
    for spec in list(_attr_specs(out, "blendShapeWeights")):
        times = sorted(out.ListTimeSamplesForPath(spec.path))
        t = times[min(frame_index, len(times) - 1)]
        w = list(out.QueryTimeSample(spec.path, t))
        w[min(channel, len(w) - 1)] = value
        out.SetTimeSample(spec.path, t, Vt.FloatArray(w))
    out.Save()


def _attr_specs(layer, name):
    found = []

    def visit(path):
        if path.IsPropertyPath() and path.name == name:
            found.append(layer.GetAttributeAtPath(path))
    layer.Traverse(Sdf.Path.absoluteRootPath, visit)
    return found


def values(out, sample):
    shot = Path(sample) / "shot/markers.usda"
    for name, val in [("nan", float("nan")), ("inf", float("inf")), ("huge", 3e38)]:
        def edit(names, i, v, val=val):
            if i == 4:
                v[1][0] = val
        p = out / f"shot_{name}.usda"
        points_variant(shot, p, edit)
        add(p, "shot", f"a marker at {val}")
    def dup(names, i, v):
        n = list(names)
        n[3] = n[2]
        return n
    p = out / "shot_duplicate_names.usda"
    points_variant(shot, p, dup)
    add(p, "shot", "two markers with one name")
    def nan_neutral(names, i, v):
        v[0][1] = float("nan")
    p = out / "neutral_nan.usda"
    points_variant(Path(sample) / "markers_neutral.usda", p, nan_neutral)
    add(p, "markers", "a neutral marker at NaN")
    for src, role in [("qp.usda", "weights"), ("shot/truth_weights.usda", "weights"), ("rom.usda", "rom")]:
        for name, val in [("nan", float("nan")), ("inf", float("inf")), ("huge", 1e30)]:
            p = out / f"{Path(src).stem}_{name}.usda"
            weights_variant(Path(sample) / src, p, val)
            add(p, role, f"{src} with a weight of {val}")


def wrong_types(out, sample):
    s = Path(sample)
    for src, role in [("shot/markers.usda", "puppet"), ("puppet.usda", "shot"), ("puppet.usda", "weights"),
                      ("shot/markers.usda", "weights"), ("qp.usda", "puppet"), ("qp.usda", "anchors"),
                      ("rom.usda", "markers"), ("anchors.usda", "shot")]:
        p = out / f"wrongtype_{role}_{Path(src).stem}.usda"
        shutil.copy(s / src, p)
        add(p, role, f"{src} given as the {role}")
    d = out / "a_directory.usda"
    d.mkdir(exist_ok=True)
    for role in ("puppet", "shot", "weights", "layer"):
        add(d, role, "a directory")
    add(out / "does_not_exist.usda", "layer", "a missing file")
    empty = out / "empty.usda"
    empty.write_bytes(b"")
    add(empty, "layer", "an empty file")


def configs(out):
    for name, text in [
        ("huge_hidden", "hidden = 100000000\n"),
        ("huge_rate", "learning_rate = 1e30\n"),
        ("nan_rate", "learning_rate = nan\n"),
        ("negative", "batch_size = -4\n"),
        ("wrong_type", "hidden = \"wide\"\n"),
        ("unknown_key", "hiden = 3\n"),
        ("deep", "a = " + "[" * 5000 + "]" * 5000 + "\n"),
    ]:
        p = out / f"config_{name}.toml"
        p.write_text(text)
        add(p, "config", name)
    for name, text in [
        ("no_shots", "version = 1\nname = \"sq\"\n"),
        ("bad_version", "version = 99\n"),
        ("dup_shot", "version = 1\nname = \"sq\"\n[shot.a]\nshot = \"x.usda\"\n[shot.a]\nshot = \"y.usda\"\n"),
    ]:
        p = out / f"sequence_{name}.toml"
        p.write_text(text)
        add(p, "sequence", name)
    for name, text in [("bad_map", "[[map]]\nfrom = 3\n"), ("unknown_channel", "[[map]]\nfrom = \"noSuchChannel\"\nto = \"jawOpen\"\n"),
                       ("nan_multiplier", "[[map]]\nfrom = \"jawOpen\"\nto = \"jawOpen\"\nmultiplier = nan\n"), ("empty_map", "")]:
        p = out / f"map_{name}.toml"
        p.write_text(text)
        add(p, "map", name)


def models(out, model):
    m = Path(model)
    for name, edit in [
        ("no_manifest", lambda d: (d / "manifest.json").unlink()),
        ("bad_json", lambda d: (d / "manifest.json").write_text("{\"format\": ")),
        ("null_weights", lambda d: (d / "manifest.json").write_text(
            (d / "manifest.json").read_text().replace("\"hidden\":", "\"hidden\": null, \"x\":", 1))),
        ("truncated_weights", lambda d: (d / "model.safetensors").write_bytes(
            (d / "model.safetensors").read_bytes()[:1000])),
        ("flipped_weights", lambda d: _flip(d / "model.safetensors")),
        ("future_format", lambda d: (d / "manifest.json").write_text(
            (d / "manifest.json").read_text().replace("\"format\": 2", "\"format\": 99", 1))),
    ]:
        d = out / f"model_{name}"
        shutil.copytree(m, d)
        edit(d)
        add(d, "model", name)


def _flip(p):
    b = bytearray(p.read_bytes())
    b[len(b) // 2] ^= 0x10
    p.write_bytes(bytes(b))


def main():
    sample, fixtures, out = Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3])
    out.mkdir(parents=True, exist_ok=True)
    garbage(out)
    for src, role, stem in [
        (sample / "puppet.usda", "puppet", "puppet"),
        (sample / "shot/markers.usda", "shot", "shot"),
        (fixtures / "shot.usdc", "shot", "shotc"),
        (fixtures / "points_dropout.abc", "track", "abc"),
        (fixtures / "world.c3d", "track", "c3d"),
        (fixtures / "world.trc", "track", "trc"),
        (sample / "qp.usda", "weights", "solve"),
    ]:
        truncations_and_flips(out, src, role, stem)
    values(out, sample)
    wrong_types(out, sample)
    configs(out)
    if len(sys.argv) > 4:
        models(out, sys.argv[4])
    (out / "corpus.json").write_text(json.dumps(cases, indent=1))
    print(json.dumps({"cases": len(cases)}))


if __name__ == "__main__":
    main()
