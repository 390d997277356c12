"""Real-like validation shots made from the ICT sample, and fdls's accuracy on them.

fdls is measured on captures that are not in ../shared, so a setting chosen
on the shared shots alone proves nothing. This makes other performances of
the same kind: a shot's truth curves replayed through the ICT puppet by
another actor (an identity from actor_identity.npz, each expression up to
12 % stronger or weaker, the paint mask landing up to 0.5 mm off, per-marker
jitter, a slow rigid stabilisation wander, one marker occluded), optionally
mirrored left/right, time-warped or resampled to another rate. They are for
validation only: never for tests (they need ../shared) or training.

    variants.py generate --shared ../shared/ict-face --out target/variants
    variants.py evaluate --dir target/variants --model M [--shared ../shared/ict-face]
                         [--fdls target/release/fdls] [-- solve flags]

    variants.py anchors --dir target/variants --shared ../shared/ict-face --model M
                        [--count 1] [--anchor-width-mm 4] [--fdls target/release/fdls]
    variants.py blink-anchors --dir target/variants --shared ../shared/ict-face --model M
                        [--count 2] [--fdls target/release/fdls]

`evaluate` solves every variant with `fdls solve --model M` and prints each
one's `fdls compare` figures and their means: first the seven settings were
chosen on, then six held out (other seeds and identities) to check a choice
on, then three of sh070's take, which keeps the actor's resting values
(each aligned on a calibration take of its actor's neutral face). With `--shared`, the shared shots sh010-sh070 come first (their README's
neutral frames; sh070 aligned on its calibration take and stabilised).

`stress` makes one performance of sh060 and one of sh010 per capture
stress (more jitter, more head wander, a larger mask shift, the actor's
expressions moving the skin other ways than the puppet's, stronger or weaker
expressions, long occlusions, markers tracked onto the wrong spot, and all
at once), from one seed so that each
row differs from the first only in its stress, and prints each one's
learned MAE (and its ratio to the unstressed shot), blink-peak error,
marker RMSE and jitter beside the matching solve's MAE:

    variants.py stress --dir target/variants --model M [--shared ../shared/ict-face]

`anchors` plays the artist loop with the truth as the artist's eye, on
sh010-sh060 and every variant: the default solve, `fdls report`'s first
`--count` suggested anchor frames given their truth weights, the solve again
on those anchors (and the neutral frame's). For comparison it does the same
with the frames that rank first by the residual alone. It prints each shot's
MAE / blink-peak error before and after, and their means.

`blink-anchors` plays the README's blink recipe on the same shots: at the
`--count` blinks the default solve reads weakest (the truth's eyeBlink peaks
above 0.5), an anchor with the solve's own pose and the lids set as the
truth has them (to 0.1, as an artist reads them off the camera), once as an
anchor of the whole face and once `--partial` (it speaks for the lids
alone). It prints each shot's MAE / blink-peak error for no anchor but the
neutral, the whole-face anchors and the partial ones, and their means.
"""
import argparse
import json
import os
import subprocess
import sys

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

# name, source shot, seed, identity scale, time warp, mirrored, output fps (0: the shot's)
VARIANTS = [
    ("v1-sh060-identity", "sh060", 11, 1.0, 0.0, False, 0),
    ("v2-sh060-mirrored", "sh060", 12, 1.3, 0.0, True, 0),
    ("v3-sh060-warped", "sh060", 13, 1.1, 0.15, False, 0),
    ("v4-sh060-24fps", "sh060", 14, 1.2, 0.0, False, 24),
    ("v5-sh010-mirrored", "sh010", 15, 1.0, 0.0, True, 0),
    ("v6-sh040-warped", "sh040", 16, 1.2, 0.1, False, 0),
    ("v7-sh060-mirrored-warped-24fps", "sh060", 17, 1.0, 0.1, True, 24),
]
# Made later, with other seeds and identities, to check a setting chosen on
# the seven above (first used for the networks' width): kept apart so their
# mean says whether a choice holds beyond the performances it was made on.
HELD_OUT = [
    ("h1-sh060-identity", "sh060", 31, 1.15, 0.0, False, 0),
    ("h2-sh060-mirrored-warped", "sh060", 32, 0.9, 0.12, True, 0),
    ("h3-sh060-30fps", "sh060", 33, 1.25, 0.0, False, 30),
    ("h4-sh010-identity", "sh010", 34, 1.3, 0.0, False, 0),
    ("h5-sh040-mirrored", "sh040", 35, 1.1, 0.0, True, 0),
    ("h6-sh060-warped-24fps", "sh060", 36, 1.05, 0.2, False, 24),
]
# Made later again, from sh070's curves: that take keeps the real actor's
# resting values (browDown 0.28, noseSneer 0.16, mouthPress 0.05 when still),
# so no frame of it is neutral and each is aligned on a calibration take of
# its own actor's neutral face, as sh070 is (`calib_neutral.usda`, 60 frames).
# The other sources hold 0 at rest; real captures seldom do.
RESTING = [
    ("r1-sh070-identity", "sh070", 41, 1.0, 0.0, False, 0),
    ("r2-sh070-mirrored", "sh070", 42, 1.2, 0.0, True, 0),
    ("r3-sh070-warped-24fps", "sh070", 43, 1.15, 0.1, False, 24),
]
CALIBRATION_FRAMES = 60
# `stress`: one performance per source shot, captured worse one way at a
# time (label, identity scale, capture), all from one seed, so a row differs
# from the first only in its stress.
STRESS_SOURCES = [("sh060", 51), ("sh010", 52)]
STRESS = [
    ("as the shared shots", 1.0, {}),
    ("jitter 2x", 1.0, {"jitter": 2.0}),
    ("jitter 3x", 1.0, {"jitter": 3.0}),
    ("wander 3x (0.9 deg, 1.5 mm)", 1.0, {"wander": 3.0}),
    ("wander 6x (1.8 deg, 3 mm)", 1.0, {"wander": 6.0}),
    ("mask shift 2 mm", 1.0, {"shift_mm": 2.0}),
    ("shapes off (10 deg, gain sd 10 %)", 1.0, {"shape_deg": 10.0, "shape_gain": 0.10}),
    ("shapes off (20 deg, gain sd 20 %)", 1.0, {"shape_deg": 20.0, "shape_gain": 0.20}),
    ("strength +-25 %", 1.0, {"strength": 0.25}),
    ("strength +-40 %", 1.0, {"strength": 0.40}),
    ("6 markers out for 1 s", 1.0, {"occlusions": 6, "occlusion_frames": 60}),
    ("3 mistracks, 3 mm off for 0.5 s", 1.0, {"mistracks": 3, "mistrack_mm": 3.0, "mistrack_frames": 30}),
    ("3 mistracks, 8 mm off for 0.5 s", 1.0, {"mistracks": 3, "mistrack_mm": 8.0, "mistrack_frames": 30}),
    ("bad day (jitter 2x, wander 3x, shift 1.5 mm, shapes 10 deg / 10 %, +-25 %, 4 out)", 1.0,
     {"jitter": 2.0, "wander": 3.0, "shift_mm": 1.5, "strength": 0.25, "occlusions": 4, "occlusion_frames": 40,
      "shape_deg": 10.0, "shape_gain": 0.10}),
    # A tracker that jumps to the neighbouring dot (10-15 mm away on a face).
    ("3 mistracks, 15 mm off for 0.5 s", 1.0, {"mistracks": 3, "mistrack_mm": 15.0, "mistrack_frames": 30}),
]
START = 1001
# The shared shots: track file and neutral frame (None: sh070 aligns on its
# calibration take and is stabilised, as a world-space C3D).
SHARED_SHOTS = [
    ("sh010", "markers.usda", 1001),
    ("sh020", "markers.abc", 1001),
    ("sh030", "markers.abc", 1001),
    ("sh040", "markers.usda", 1023),
    ("sh050", "markers.usda", 1224),
    ("sh060", "markers.usda", 1001),
    ("sh070", "markers.c3d", None),
]


def weight_curves(path):
    """(channel names, time codes, weights per frame, fps) of a weight layer."""
    stage = Usd.Stage.Open(path)
    for prim in stage.TraverseAll():
        a = prim.GetAttribute("blendShapeWeights")
        if a.IsValid() and a.GetTimeSamples():
            names = list(prim.GetAttribute("blendShapes").Get())
            ts = a.GetTimeSamples()
            return names, np.array(ts), np.array([list(a.Get(t)) for t in ts]), stage.GetTimeCodesPerSecond()
    sys.exit(f"{path}: no time-sampled blendShapeWeights")


class Puppet:
    """The ICT puppet's neutral points and blend shape offsets."""

    def __init__(self, shared):
        stage = Usd.Stage.Open(os.path.join(shared, "puppet.usdc"))
        mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Face/Head"))
        self.points = np.array(mesh.GetPointsAttr().Get(), dtype=float)
        binding = UsdSkel.BindingAPI(mesh.GetPrim())
        self.shapes = {}
        for name, target in zip(binding.GetBlendShapesAttr().Get(), binding.GetBlendShapeTargetsRel().GetTargets()):
            shape = UsdSkel.BlendShape(stage.GetPrimAtPath(target))
            offsets = np.array(shape.GetOffsetsAttr().Get(), dtype=float)
            idx = shape.GetPointIndicesAttr().Get()
            full = np.zeros_like(self.points)
            if idx is not None and len(idx):
                full[np.array(idx)] = offsets
            else:
                full[:] = offsets
            self.shapes[name] = full
        ident = np.load(os.path.join(shared, "actor_identity.npz"))
        self.marker_vertices = ident["marker_vertices"]
        self.marker_names = [str(n) for n in ident["marker_names"]]
        self.identity = ident["identity"].astype(float)


def track_layer(path, frames, fps, names):
    """A new USD Points marker track at `path` (frames from START at
    `fps`, `markerNames` = names): its layer, stage (kept open while the
    prim is written) and Points prim."""
    layer = Sdf.Layer.CreateNew(path)
    stage = Usd.Stage.Open(layer)
    stage.SetMetadata("metersPerUnit", 0.01)
    UsdGeom.SetStageUpAxis(stage, "Y")
    stage.SetStartTimeCode(START)
    stage.SetEndTimeCode(START + frames - 1)
    stage.SetTimeCodesPerSecond(fps)
    stage.SetDefaultPrim(stage.DefinePrim("/Shot"))
    points = UsdGeom.Points.Define(stage, "/Shot/Markers")
    points.GetPrim().CreateAttribute(
        "markerNames", Sdf.ValueTypeNames.TokenArray, custom=True, variability=Sdf.VariabilityUniform
    ).Set(names)
    return layer, stage, points


def mirrored(name):
    for a, b in (("_L", "_R"), ("_R", "_L"), ("Left", "Right"), ("Right", "Left")):
        if name.endswith(a):
            return name[: -len(a)] + b
    return name


# How a variant is captured: the defaults are the shared shots' kind of
# capture; `stress` varies one at a time (jitter and wander as multiples of
# the defaults; the mask shift in mm; strength: each expression up to this
# fraction stronger or weaker; occlusions: how many markers drop out, for
# how many frames each; shape_deg and shape_gain: the actor's expressions
# move the skin other ways than the puppet's, each channel's marker motion
# turned by up to shape_deg about its own axis and each marker's scaled by
# a factor of sd shape_gain; mistracks: how many times a marker's track
# locks onto the wrong spot, mistrack_mm off, for mistrack_frames frames).
CAPTURE = {"jitter": 1.0, "wander": 1.0, "shift_mm": 0.5, "strength": 0.12,
           "occlusions": 1, "occlusion_frames": 20, "shape_deg": 0.0, "shape_gain": 0.0,
           "mistracks": 0, "mistrack_mm": 0.0, "mistrack_frames": 0}


def generate(puppet, truth, out, seed, identity, warp, mirror, fps_out, capture=None, calibration=False):
    cap = {**CAPTURE, **(capture or {})}
    rng = np.random.default_rng(seed)
    names, ts, w, fps = weight_curves(truth)
    if mirror:
        w = w[:, [names.index(mirrored(n)) for n in names]]
    t = (ts - ts[0]) / fps
    length = t[-1]
    # A smooth time warp: the performance runs at 1 ± warp of its speed.
    warped = t + warp * length / (2 * np.pi) * np.sin(2 * np.pi * t / length) if warp else t
    fps_out = fps_out or fps
    t_out = np.arange(int(np.floor(length * fps_out)) + 1) / fps_out
    source_t = np.interp(t_out, warped, t)
    w_out = np.stack([np.interp(source_t, t, w[:, c]) for c in range(w.shape[1])], 1)
    n_out = len(t_out)

    mv, mnames = puppet.marker_vertices, puppet.marker_names
    offset = np.tensordot(rng.normal(size=len(puppet.identity)), puppet.identity, 1)
    offset *= identity * 0.18 / np.sqrt((offset[mv] ** 2).sum(1).mean())  # ~1.8 mm RMS at the markers
    actor = puppet.points + offset
    strength = 1 + cap["strength"] * (2 * rng.random(len(names)) - 1)
    shift = rng.normal(size=3)
    shift *= cap["shift_mm"] / 10 / np.linalg.norm(shift)  # the mask lands 0.5 mm off
    paint = []
    for v in mv:
        d = np.linalg.norm(puppet.points - (puppet.points[v] + shift), axis=1)
        near = np.argsort(d)[:3]
        k = 1 / (d[near] + 1e-4)
        paint.append((near, k / k.sum()))
    deltas = np.stack([puppet.shapes[n] for n in names])  # channels × points × 3
    rest = np.array([(k[:, None] * actor[near]).sum(0) for near, k in paint])
    basis = np.stack([(k[None, :, None] * deltas[:, near]).sum(1) for near, k in paint], 1)  # channels × markers × 3
    if cap["shape_deg"] or cap["shape_gain"]:
        shape = np.random.default_rng(seed + 104729)
        for c in range(len(names)):
            axis = shape.normal(size=3)
            turn = Gf.Rotation(Gf.Vec3d(*axis / np.linalg.norm(axis)), cap["shape_deg"] * shape.uniform(-1, 1))
            gain = np.clip(1 + cap["shape_gain"] * shape.normal(size=len(mv)), 0.2, None)
            basis[c] = gain[:, None] * (basis[c] @ np.array(Gf.Matrix3d(turn)))
    sigma = np.array([
        0.015 if n.startswith(("forehead", "noseBridge", "brow")) else
        0.05 if n.startswith("pupil") else
        0.045 if n.startswith(("lip", "chin", "jaw")) else 0.03
        for n in mnames])
    phase, freq = rng.random(6) * 2 * np.pi, 0.05 + 0.25 * rng.random(6)
    occluded = int(rng.integers(0, len(mnames) - 2))
    o0 = int(rng.integers(0, max(1, n_out - 30)))
    # Further occlusions from their own stream, so that the defaults make
    # the same shot as before and a stressed one differs only in its stress.
    extra = np.random.default_rng(seed + 7919)
    gap_frames = min(cap["occlusion_frames"], n_out - 1)
    gaps = [(occluded, min(o0, n_out - gap_frames))]
    while len(gaps) < cap["occlusions"]:
        m = int(extra.integers(0, len(mnames) - 2))
        if all(m != g[0] for g in gaps):
            gaps.append((m, int(extra.integers(0, n_out - gap_frames))))
    centre = rest.mean(0)

    os.makedirs(out, exist_ok=True)
    layer, _stage, points = track_layer(os.path.join(out, "markers.usda"), n_out, fps_out, mnames)
    faults = np.random.default_rng(seed + 15485863)
    mistracks = []
    for _ in range(cap["mistracks"]):
        off = faults.normal(size=3)
        start = int(faults.integers(0, max(1, n_out - cap["mistrack_frames"])))
        mistracks.append((int(faults.integers(0, len(mnames))), start, off * cap["mistrack_mm"] / 10 / np.linalg.norm(off)))
    def captured(x, noise, t):
        # The capture of one frame's true marker positions x: jitter, and
        # the stabilisation's slow rigid wander at time t.
        x = x + noise.normal(size=x.shape) * sigma[:, None] * cap["jitter"]
        a = cap["wander"] * np.degrees(np.radians(0.3) * np.sin(2 * np.pi * freq[:3] * t + phase[:3]))
        move = cap["wander"] * 0.05 * np.sin(2 * np.pi * freq[3:] * t + phase[3:])
        r = np.array(Gf.Matrix3d(
            Gf.Rotation(Gf.Vec3d(1, 0, 0), a[0]) * Gf.Rotation(Gf.Vec3d(0, 1, 0), a[1]) * Gf.Rotation(Gf.Vec3d(0, 0, 1), a[2])))
        return (x - centre) @ r.T + centre + move

    for f in range(n_out):
        x = captured(rest + np.tensordot(strength * w_out[f], basis, 1), rng, t_out[f])
        for m, start, off in mistracks:
            if start <= f < start + cap["mistrack_frames"]:
                x[m] += off
        ids = [i for i in range(len(mnames)) if not any(i == m and g <= f < g + gap_frames for m, g in gaps)]
        points.GetPointsAttr().Set(Vt.Vec3fArray([Gf.Vec3f(*map(float, x[i])) for i in ids]), START + f)
        points.GetIdsAttr().Set(Vt.Int64Array(ids), START + f)
    layer.Save()
    if calibration:
        # The same actor and paint holding their neutral face, captured the
        # same way (from its own noise stream, so the shot is as it was).
        clayer, _cstage, cpoints = track_layer(os.path.join(out, "calib_neutral.usda"), CALIBRATION_FRAMES, fps_out, mnames)
        calm = np.random.default_rng(seed + 104723)
        ids = list(range(len(mnames)))
        for f in range(CALIBRATION_FRAMES):
            x = captured(rest, calm, f / fps_out)
            cpoints.GetPointsAttr().Set(Vt.Vec3fArray([Gf.Vec3f(*map(float, p)) for p in x]), START + f)
            cpoints.GetIdsAttr().Set(Vt.Int64Array(ids), START + f)
        clayer.Save()

    tlayer = Sdf.Layer.CreateNew(os.path.join(out, "truth_weights.usda"))
    tstage = Usd.Stage.Open(tlayer)
    tstage.SetMetadata("metersPerUnit", 0.01)
    tstage.SetStartTimeCode(START)
    tstage.SetEndTimeCode(START + n_out - 1)
    tstage.SetTimeCodesPerSecond(fps_out)
    anim = tstage.OverridePrim("/Face/Skel/Anim")
    anim.CreateAttribute("blendShapes", Sdf.ValueTypeNames.TokenArray, variability=Sdf.VariabilityUniform).Set(names)
    weights = anim.CreateAttribute("blendShapeWeights", Sdf.ValueTypeNames.FloatArray)
    for f in range(n_out):
        weights.Set(Vt.FloatArray([float(v) for v in w_out[f]]), START + f)
    tlayer.Save()
    # The most neutral frame, for --neutral-frame (as the shared shots name theirs).
    neutral = START + int(np.abs(w_out).sum(1).argmin())
    meta = {"source": truth, "seed": seed, "identity": identity, "warp": warp, "mirrored": mirror,
            "fps": fps_out, "frames": n_out, "neutral_frame": neutral,
            "occluded": [mnames[occluded], START + gaps[0][1], START + gaps[0][1] + gap_frames - 1],
            "occlusions": [[mnames[m], START + g, START + g + gap_frames - 1] for m, g in gaps],
            "mistracks": [[mnames[m], START + g, START + g + cap["mistrack_frames"] - 1] for m, g, _ in mistracks],
            "capture": cap}
    with open(os.path.join(out, "meta.json"), "w") as f:
        json.dump(meta, f, indent=1)


def solve_and_compare(args, shot, align, out, shot_dir, method=None):
    """`fdls solve` of `shot` into `out` (`method`: the solve's arguments;
    default `--model M` and the solve flags given), then `fdls compare`
    against the truth_weights.usda beside it: the compare outcome."""
    method = method or ["--model", args.model, *args.solve_flags]
    subprocess.run([args.fdls, "-q", "solve", *method, "--shot", shot, "--out", out, *align], check=True)
    truth = os.path.join(shot_dir, "truth_weights.usda")
    res = subprocess.run([args.fdls, "compare", "--json", "--solve", out, "--truth", truth],
                         check=True, capture_output=True, text=True).stdout
    return json.loads(res)


def anchor_shots(args):
    """(name, track, neutral frame) of the shots the anchor loops play: the
    shared shots with a neutral frame, then every variant."""
    shots = [(name, os.path.join(args.shared, "shots", name, track), neutral)
             for name, track, neutral in SHARED_SHOTS if neutral is not None]
    for name, *_ in VARIANTS + HELD_OUT:
        d = os.path.join(args.dir, name)
        if not os.path.exists(os.path.join(d, "meta.json")):
            sys.exit(f"{d}: not generated; run `variants.py generate` first")
        shots.append((name, os.path.join(d, "markers.usda"), json.load(open(os.path.join(d, "meta.json")))["neutral_frame"]))
    return shots


def fdls_runner(args):
    """`fdls -q ...` returning stdout, and `compare` as (MAE, blink-peak error)."""
    def fdls(*a):
        return subprocess.run([args.fdls, "-q", *a], check=True, capture_output=True, text=True).stdout

    def compare(solve, truth):
        c = json.loads(fdls("--json", "compare", "--solve", solve, "--truth", truth))
        return c["mae"], c.get("blink_peak_error")
    return fdls, compare


def print_means(rows):
    def mean(label, part):
        return np.mean([x for x in (r[label][0][part] for r in rows) if x is not None])
    print(f"{'mean':32s} " + "   ".join(f"{label} {mean(label, 0):.4f} / {mean(label, 1):.3f}" for label in rows[0]))


def print_row(name, row):
    fmt = lambda c: f"{c[0]:.4f} / {'—' if c[1] is None else f'{c[1]:.3f}'}"
    print(f"{name:32s} " + "   ".join(f"{label} {fmt(c)}{f' {frames}' if frames else ''}"
                                       for label, (c, frames) in row.items()), flush=True)


def weakest_blinks(truth, solve, count):
    """The `count` truth blink peaks (eyeBlink_L/R mean above 0.5) the solve
    reads shortest, at least 4 frames apart: [(frame, left, right)], the
    truth's lids at each."""
    tn, tt, tw, _ = weight_curves(truth)
    sn, st, sw, _ = weight_curves(solve)
    lr = [tn.index(c) for c in ("eyeBlink_L", "eyeBlink_R")]
    blink = tw[:, lr].mean(1)
    peaks = [i for i in range(1, len(tt) - 1) if blink[i] > 0.5 and blink[i] >= blink[i - 1] and blink[i] > blink[i + 1]]
    row = {t: i for i, t in enumerate(st)}
    short = lambda i: max(tw[i, c] - sw[row[tt[i]], sn.index(tn[c])] for c in lr)
    chosen = []
    for i in sorted(peaks, key=short, reverse=True):
        if all(abs(tt[i] - tt[j]) >= 4 for j in chosen):
            chosen.append(i)
    return [(tt[i], *tw[i, lr]) for i in chosen[:count]]


def first_solve(args, fdls, loop, name, shot, neutral):
    """A shot's default solve on its neutral frame, in the loop's folder:
    (folder, truth layer, the solve's model and shot arguments, solve layer)."""
    d = os.path.join(args.dir, loop, name)
    os.makedirs(d, exist_ok=True)
    truth = os.path.join(os.path.dirname(shot), "truth_weights.usda")
    model = ["--model", args.model, "--shot", shot]
    first = os.path.join(d, "solve.usdc")
    fdls("solve", *model, "--neutral-frame", str(neutral), "--out", first)
    return d, truth, model, first


def neutral_layer(fdls, layer, neutral):
    """A new anchor layer holding the neutral frame's anchor."""
    if os.path.exists(layer):
        os.remove(layer)
    fdls("anchor", "add", "--anchors", layer, "--frame", str(neutral), "--neutral")


def blink_anchor_loop(args):
    """`blink-anchors`: one line per shot, then the means."""
    fdls, compare = fdls_runner(args)
    rows = []
    for name, shot, neutral in anchor_shots(args):
        d, truth, model, first = first_solve(args, fdls, "blink-anchors", name, shot, neutral)
        blinks = weakest_blinks(truth, first, args.count)
        row = {"none": (compare(first, truth), [])}
        for label, partial in (("whole", []), ("partial", ["--partial"])):
            layer = os.path.join(d, f"anchors_{label}.usda")
            neutral_layer(fdls, layer, neutral)
            for f, left, right in blinks:
                fdls("anchor", "add", "--anchors", layer, "--frame", str(f), "--weights", first,
                     "--set", f"eyeBlink_L={left:.1f},eyeBlink_R={right:.1f}", *partial)
            out = os.path.join(d, f"solve_{label}.usdc")
            fdls("solve", *model, "--anchors", layer, "--out", out)
            row[label] = (compare(out, truth), [int(f) for f, *_ in blinks])
        rows.append(row)
        print_row(name, row)
    print_means(rows)


def anchor_loop(args):
    """The artist loop of `anchors`: one line per shot, then the means."""
    fdls, compare = fdls_runner(args)
    shots = anchor_shots(args)
    rows = []
    for name, shot, neutral in shots:
        d, truth, model, first = first_solve(args, fdls, "anchors", name, shot, neutral)
        fdls("report", *model, "--neutral-frame", str(neutral), "--solve", first, "--out", os.path.join(d, "qc"))
        qc = json.load(open(os.path.join(d, "qc", "qc.json")))
        # The residual alone, ranked as the report ranks it (±2 frames, the same gap).
        r = np.array([np.nan if v is None else v for v in qc["series"][1]["per_region"]["all"]])
        sustained = np.array([np.nanmean(r[max(0, i - 2):i + 3]) for i in range(len(r))])
        by_residual = []
        for i in np.argsort(-np.nan_to_num(sustained, nan=-1)):
            f = qc["frames"][i]
            if all(abs(f - g) >= qc["suggestion_gap"] for g in [neutral, *by_residual]):
                by_residual.append(f)
            if len(by_residual) == args.count:
                break
        # Per way of choosing: (MAE, blink-peak error) and the anchor frames.
        row = {"none": (compare(first, truth), [])}
        for label, frames in (("suggested", qc["suggested_anchors"][:args.count]), ("residual alone", by_residual)):
            layer = os.path.join(d, f"anchors_{label.split()[0]}.usda")
            neutral_layer(fdls, layer, neutral)
            for f in frames:
                fdls("anchor", "add", "--anchors", layer, "--frame", str(f), "--weights", truth)
            out = os.path.join(d, f"solve_{label.split()[0]}.usdc")
            fdls("solve", *model, "--anchors", layer, "--anchor-width-mm", str(args.anchor_width_mm), "--out", out)
            row[label] = (compare(out, truth), [int(f) for f in frames])
        rows.append(row)
        print_row(name, row)
    print_means(rows)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    g = sub.add_parser("generate")
    g.add_argument("--shared", default="../shared/ict-face")
    g.add_argument("--out", required=True)
    e = sub.add_parser("evaluate")
    e.add_argument("--dir", required=True)
    e.add_argument("--shared", help="also solve the shared shots sh010-sh070 of this ICT sample")
    e.add_argument("--model", required=True)
    e.add_argument("--fdls", default="target/release/fdls")
    e.add_argument("solve_flags", nargs="*")
    a = sub.add_parser("anchors")
    a.add_argument("--dir", required=True)
    a.add_argument("--shared", default="../shared/ict-face")
    a.add_argument("--model", required=True)
    a.add_argument("--count", type=int, default=1, help="anchors added besides the neutral frame's")
    a.add_argument("--anchor-width-mm", type=float, default=4.0)
    a.add_argument("--fdls", default="target/release/fdls")
    b = sub.add_parser("blink-anchors")
    b.add_argument("--dir", required=True)
    b.add_argument("--shared", default="../shared/ict-face")
    b.add_argument("--model", required=True)
    b.add_argument("--count", type=int, default=2, help="blink anchors added besides the neutral frame's")
    b.add_argument("--fdls", default="target/release/fdls")
    st = sub.add_parser("stress")
    st.add_argument("--dir", required=True)
    st.add_argument("--shared", default="../shared/ict-face")
    st.add_argument("--model", required=True)
    st.add_argument("--fdls", default="target/release/fdls")
    st.add_argument("solve_flags", nargs="*", help="flags both solves take, e.g. --glitch-mm 0")
    args = ap.parse_args()
    if args.cmd == "stress":
        return stress(args)
    if args.cmd == "anchors":
        return anchor_loop(args)
    if args.cmd == "blink-anchors":
        return blink_anchor_loop(args)
    if args.cmd == "generate":
        if not os.path.exists(os.path.join(args.shared, "puppet.usdc")):
            sys.exit(f"{args.shared}: not the ICT sample (no puppet.usdc)")
        puppet = Puppet(args.shared)
        for group, calibration in ((VARIANTS + HELD_OUT, False), (RESTING, True)):
            for name, shot, seed, identity, warp, mirror, fps in group:
                truth = os.path.join(args.shared, "shots", shot, "truth_weights.usda")
                generate(puppet, truth, os.path.join(args.out, name), seed, identity, warp, mirror, fps,
                         calibration=calibration)
                print("wrote", os.path.join(args.out, name))
        return
    if args.shared:
        print("shared shots:")
        os.makedirs(args.dir, exist_ok=True)
        for name, track, neutral in SHARED_SHOTS:
            d = os.path.join(args.shared, "shots", name)
            align = (["--neutral-frame", str(neutral)] if neutral is not None else
                     ["--calibration", os.path.join(d, "calib_neutral.c3d"), "--stabilise"])
            c = solve_and_compare(args, os.path.join(d, track), align, os.path.join(args.dir, name + ".usdc"), d)
            print(line(name, c))
        print("variants:")
    evaluate_group(args, VARIANTS, "mean")
    print("held out:")
    evaluate_group(args, HELD_OUT, "held-out mean")
    print("resting values (sh070's take; each aligned on its calibration take):")
    evaluate_group(args, RESTING, "resting mean")


def stress(args):
    """`stress`: each source performance under each capture stress, solved
    by the learned default and by the matching solve; a line each."""
    puppet = None
    matching_solve = ["--method", "qp", "--puppet", os.path.join(args.shared, "puppet.usdc"),
                      "--markers", os.path.join(args.shared, "markers_neutral.usda"), *args.solve_flags]
    print(f"{'':40s} {'learned MAE':>11s} {'blink-peak':>10s} {'markers':>8s} {'jitter':>7s} | {'matching MAE':>12s}")
    for source, seed in STRESS_SOURCES:
        truth = os.path.join(args.shared, "shots", source, "truth_weights.usda")
        base = None
        for i, (label, identity, capture) in enumerate(STRESS):
            d = os.path.join(args.dir, "stress", f"{source}-{i:02d}")
            want = {"identity": identity, "capture": {**CAPTURE, **capture}}
            meta_path = os.path.join(d, "meta.json")
            if not (os.path.exists(meta_path) and all(json.load(open(meta_path)).get(k) == v for k, v in want.items())):
                puppet = puppet or Puppet(args.shared)
                generate(puppet, truth, d, seed, identity, 0.0, False, 0, capture)
            meta = json.load(open(meta_path))
            shot, neutral = os.path.join(d, "markers.usda"), ["--neutral-frame", str(meta["neutral_frame"])]
            learned = solve_and_compare(args, shot, neutral, os.path.join(d, "solve.usdc"), d)
            matching = solve_and_compare(args, shot, neutral, os.path.join(d, "solve_qp.usdc"), d, matching_solve)
            base = base or learned["mae"]
            blink = "—" if learned.get("blink_peak_error") is None else f"{learned['blink_peak_error']:.3f}"
            print(f"{source + ' ' + label:40.40s} {learned['mae']:7.4f} {learned['mae'] / base:4.2f}x {blink:>9s} "
                  f"{learned['marker_rmse_mm']:6.3f}mm {learned['jitter']:7.4f} | {matching['mae']:7.4f} "
                  f"({matching['mae'] / learned['mae']:.1f}x)", flush=True)


def evaluate_group(args, group, label):
    """Solves and prints each variant of `group`, then their means."""
    rows = []
    for name, *_ in group:
        d = os.path.join(args.dir, name)
        if not os.path.exists(os.path.join(d, "meta.json")):
            sys.exit(f"{d}: not generated; run `variants.py generate` again (or remove {args.dir})")
        meta = json.load(open(os.path.join(d, "meta.json")))
        calibration = os.path.join(d, "calib_neutral.usda")
        align = (["--calibration", calibration] if os.path.exists(calibration) else
                 ["--neutral-frame", str(meta["neutral_frame"])])
        c = solve_and_compare(args, os.path.join(d, "markers.usda"), align, os.path.join(d, "solve.usdc"), d)
        rows.append((name, c["mae"], c.get("blink_peak_error")))
        print(line(name, c))
    blinks = [r[2] for r in rows if r[2] is not None]
    print(f"{label:32s} MAE {np.mean([r[1] for r in rows]):.4f}  blink-peak {np.mean(blinks):.3f}")


def line(name, c):
    """One solve's figures, as `fdls compare` reports them."""
    blink = "—" if c.get("blink_peak_error") is None else f"{c['blink_peak_error']:.3f}"
    rmse = ("" if c.get("marker_rmse_mm") is None else
            f"  markers {c['marker_rmse_mm']:.3f} mm (truth {c['truth_marker_rmse_mm']:.3f})")
    return (f"{name:32s} MAE {c['mae']:.4f}  jitter {c['jitter']:.4f} (truth {c['truth_jitter']:.4f})"
            f"  blink-peak {blink}{rmse}")


if __name__ == "__main__":
    main()
