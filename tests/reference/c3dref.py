"""Reference side of the optical-capture tests: C3D fixtures written by ezc3d
and py-c3d (and re-encoded for the DEC and MIPS processors, checked by
py-c3d's reader), read back value for value by both libraries; TRC fixtures;
world-space tracks with a known head motion; the head motion on a stage,
checked with usd-core.

Usage:
  c3dref.py fixtures DIR          writes the fixtures and DIR/expected.json
  c3dref.py world SHOT NEUTRAL OUT.c3d OUT.trc
                                  the shot moved by a known rigid head motion,
                                  in mm, Z up (C3D) and Y up (TRC)
  c3dref.py take SHOT FRAME N OUT.usda
                                  a calibration take: FRAME of SHOT held N frames
  c3dref.py bench-c3d OUT FRAMES MARKERS   a long float C3D (the read benchmark)
  c3dref.py read-time C3D [REPEATS]  ezc3d's best read time, seconds
  c3dref.py layer-data LAYER     its customLayerData (fdls's provenance) as JSON
  c3dref.py long-trc SHOT OUT.trc N
                                  the USD shot played N times over as one TRC
  c3dref.py head STAGE NEUTRAL MARKER TRACK.c3d
                                  the distance (puppet units) of the puppet's
                                  neutral MARKER, carried by the SkelRoot's
                                  transform, from the captured one, per frame
"""
import json
import math
import struct
import sys
import warnings

import numpy as np

warnings.filterwarnings("ignore")


# ---- re-encoding an Intel file for the DEC or MIPS processor ---------------

def dec_bytes(v):
    """A float's DEC (VAX F) bytes: IEEE bits of 4v with the 16-bit words swapped."""
    if v == 0.0:
        return b"\0\0\0\0"
    b = struct.pack("<f", v * 4.0)
    return bytes([b[2], b[3], b[0], b[1]])


def recode(data, proc):
    """The Intel C3D `data` re-encoded for processor 85 (DEC) or 86 (MIPS)."""
    src = bytearray(data)
    out = bytearray(data)
    i16 = lambda at: struct.unpack_from("<h", src, at)[0]
    f32 = lambda at: struct.unpack_from("<f", src, at)[0]

    def put_i16(at):
        v = i16(at)
        struct.pack_into(">h" if proc == 86 else "<h", out, at, v)

    def put_f32(at):
        v = f32(at)
        if proc == 86:
            struct.pack_into(">f", out, at, v)
        else:
            out[at:at + 4] = dec_bytes(v)

    # Header: words 1-5, scale, data start, analog samples, rate; events.
    for at in (2, 4, 6, 8, 10, 16, 18, 298, 300):
        put_i16(at)
    for at in [12, 20] + [304 + 4 * k for k in range(18)]:
        put_f32(at)
    pstart = (src[0] - 1) * 512
    out[pstart + 3] = proc
    pos = pstart + 4
    scale, groups = None, {}
    while True:
        nchars = struct.unpack_from("b", src, pos)[0]
        if nchars == 0:
            break
        gid = struct.unpack_from("b", src, pos + 1)[0]
        n = abs(nchars)
        name = bytes(src[pos + 2:pos + 2 + n]).decode()
        off_at = pos + 2 + n
        offset = i16(off_at)
        put_i16(off_at)
        if gid < 0:
            groups[-gid] = name
        if gid > 0:
            kind = struct.unpack_from("b", src, off_at + 2)[0]
            ndims = src[off_at + 3]
            dims = list(src[off_at + 4:off_at + 4 + ndims])
            count = int(np.prod(dims)) if dims else 1
            at = off_at + 4 + ndims
            for k in range(count):
                if kind == 2:
                    put_i16(at + 2 * k)
                elif kind == 4:
                    put_f32(at + 4 * k)
            if groups.get(gid) == "POINT" and name == "SCALE" and kind == 4:
                scale = f32(at)
        if offset <= 0:
            break
        pos = off_at + offset
    points = struct.unpack_from("<H", src, 2)[0]
    analog = struct.unpack_from("<H", src, 4)[0]
    first, last = struct.unpack_from("<HH", src, 6)
    start = (struct.unpack_from("<H", src, 16)[0] - 1) * 512
    word = 4 if scale < 0 else 2
    per_frame = 4 * points + analog
    for f in range(last - first + 1):
        at = start + word * per_frame * f
        if word == 4:
            # DEC floats have no NaN: a missing point is (0, 0, 0) with residual -1.
            for m in range(points):
                p = at + 16 * m
                if any(math.isnan(f32(p + 4 * c)) for c in range(3)):
                    struct.pack_into("<4f", src, p, 0.0, 0.0, 0.0, -1.0)
        for k in range(per_frame):
            (put_f32 if word == 4 else put_i16)(at + word * k)
    return bytes(out)


# ---- reading with both libraries --------------------------------------------

def read_pyc3d(path):
    import c3d
    with open(path, "rb") as f:
        r = c3d.Reader(f)
        frames = []
        for _, pts, _ in r.read_frames(copy=True):
            frames.append([None if p[3] < 0 else [float(p[0]), float(p[1]), float(p[2])] for p in pts])
        return {
            "first": r.first_frame,
            "rate": float(r.point_rate),
            "processor": r.proc_type,
            "labels": [l.strip() for l in r.point_labels],
            "positions": frames,
        }


def read_ezc3d(path):
    import ezc3d
    c = ezc3d.c3d(path)
    p = c["data"]["points"]
    labels = list(c["parameters"]["POINT"]["LABELS"]["value"])
    k = 2
    while f"LABELS{k}" in c["parameters"]["POINT"]:
        labels += list(c["parameters"]["POINT"][f"LABELS{k}"]["value"])
        k += 1
    frames = []
    for f in range(p.shape[2]):
        row = []
        for m in range(p.shape[1]):
            x = p[:3, m, f]
            row.append(None if np.isnan(x).any() else [float(v) for v in x])
        frames.append(row)
    return {
        "first": c["header"]["points"]["first_frame"] + 1,
        "rate": float(c["header"]["points"]["frame_rate"]),
        "labels": [l.strip() for l in labels],
        "units": c["parameters"]["POINT"]["UNITS"]["value"][0].strip(),
        "positions": frames,
    }


def same_positions(a, b, tol):
    assert len(a) == len(b), (len(a), len(b))
    for ra, rb in zip(a, b):
        assert len(ra) == len(rb)
        for pa, pb in zip(ra, rb):
            assert (pa is None) == (pb is None), (pa, pb)
            if pa is not None:
                assert max(abs(x - y) for x, y in zip(pa, pb)) <= tol * max(1.0, max(map(abs, pa))), (pa, pb)


# ---- the fixtures -------------------------------------------------------------

def write_ezc3d(path, labels, frames, first, rate, units, analog_channels=0):
    import ezc3d
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [rate]
    c["parameters"]["POINT"]["LABELS"]["value"] = labels
    c["parameters"]["POINT"]["UNITS"]["value"] = [units]
    c["header"]["points"]["first_frame"] = first - 1
    pts = np.ones((4, len(labels), len(frames)))
    for f, row in enumerate(frames):
        for m, p in enumerate(row):
            pts[:3, m, f] = np.nan if p is None else p
    c["data"]["points"] = pts
    if analog_channels:
        ratio = 4
        c["parameters"]["ANALOG"]["RATE"]["value"] = [rate * ratio]
        c["parameters"]["ANALOG"]["LABELS"]["value"] = [f"a{k}" for k in range(analog_channels)]
        c["data"]["analogs"] = np.arange(analog_channels * len(frames) * ratio, dtype=float).reshape(
            1, analog_channels, len(frames) * ratio) * 0.5
    c.write(path)


def write_pyc3d_int(path, labels, frames, first, rate, units, scale):
    import c3d
    w = c3d.Writer(point_rate=rate, analog_rate=0.0, point_scale=scale, point_units=units)
    w.set_point_labels(labels)
    w.set_start_frame(first)
    for row in frames:
        pts = np.zeros((len(labels), 5), dtype=np.float32)
        for m, p in enumerate(row):
            if p is None:
                pts[m, 3] = -1
            else:
                pts[m, :3] = p
        w.add_frames([(pts, np.zeros((0, 0), dtype=np.float32))])
    with open(path, "wb") as f:
        w.write(f)


def fixtures(d):
    rng = np.random.default_rng(11)
    labels = ["noseBridge", "lipC_01", "browL_01", "chinR_02", "cheekL_04"]
    frames = [[list(rng.uniform(-300, 1800, 3)) for _ in labels] for _ in range(8)]
    frames[2][1] = None
    frames[5][4] = None
    expected = {}
    write_ezc3d(f"{d}/float.c3d", labels, frames, 1001, 60.0, "mm", analog_channels=3)
    # Integer storage: coordinates on the scale's grid (py-c3d rounds).
    scale = 0.05
    ints = [[None if p is None else [round(v / scale) * scale / 10 for v in p] for p in row] for row in frames]
    write_pyc3d_int(f"{d}/int.c3d", labels, ints, 11, 100.0, "cm", scale)
    many = [f"marker_{i:03d}" for i in range(300)]
    mframes = [[list(rng.uniform(-1, 1, 3)) for _ in many] for _ in range(3)]
    mframes[1][280] = None
    write_ezc3d(f"{d}/labels300.c3d", many, mframes, 1, 120.0, "m")
    for name in ("float", "int"):
        data = open(f"{d}/{name}.c3d", "rb").read()
        for proc, tag in ((85, "dec"), (86, "mips")):
            open(f"{d}/{name}_{tag}.c3d", "wb").write(recode(data, proc))
    for name in ("float", "int", "labels300", "float_dec", "float_mips", "int_dec", "int_mips"):
        path = f"{d}/{name}.c3d"
        if name == "int_dec":
            # py-c3d decodes a DEC zero as -1.7e38 (it lowers the exponent
            # without testing for zero), and this file's ANALOG:RATE is 0, so
            # it cannot read it. DEC integers are Intel's: the values are
            # int.c3d's, the floats (SCALE, RATE) are checked by float_dec.
            expected[name] = dict(expected["int"])
            continue
        py = read_pyc3d(path)
        exp = {"first": py["first"], "rate": py["rate"], "labels": py["labels"], "positions": py["positions"]}
        if not name.endswith(("dec", "mips")):
            ez = read_ezc3d(path)
            # The two libraries agree before either is believed.
            same_positions(py["positions"], ez["positions"], 1e-6)
            assert ez["first"] == py["first"] and abs(ez["rate"] - py["rate"]) < 1e-9
            exp["labels"] = ez["labels"]
            exp["units"] = ez["units"]
        else:
            base = read_pyc3d(f"{d}/{name.split('_')[0]}.c3d")
            same_positions(py["positions"], base["positions"], 1e-6)
            assert py["processor"] == ("DEC" if name.endswith("dec") else "MIPS"), py["processor"]
            exp["labels"] = expected[name.split("_")[0]]["labels"]
            exp["units"] = expected[name.split("_")[0]]["units"]
        expected[name] = exp
    write_trc(f"{d}/take.trc", labels, frames, 60.0, "mm")
    expected["take.trc"] = {"first": 1, "rate": 60.0, "labels": labels, "units": "mm", "positions": frames}
    json.dump(expected, open(f"{d}/expected.json", "w"))
    print(json.dumps({k: len(v["positions"]) for k, v in expected.items()}))


def write_trc(path, labels, frames, rate, units, first=1):
    lines = [
        f"PathFileType\t4\t(X/Y/Z)\t{path}",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
        f"{rate:.2f}\t{rate:.2f}\t{len(frames)}\t{len(labels)}\t{units}\t{rate:.2f}\t1\t{len(frames)}",
        "Frame#\tTime\t" + "\t".join(f"{l}\t\t" for l in labels),
        "\t\t" + "\t".join(f"X{i + 1}\tY{i + 1}\tZ{i + 1}" for i in range(len(labels))),
        "",
    ]
    for f, row in enumerate(frames):
        cells = [str(f + first), f"{f / rate:.5f}"]
        for p in row:
            cells += ["", "", ""] if p is None else [repr(float(v)) for v in p]
        lines.append("\t".join(cells))
    open(path, "w").write("\r\n".join(lines) + "\r\n")


# ---- world-space tracks -------------------------------------------------------

def head_motion(f):
    """A head's rigid motion at frame index f: rotation (3x3) and translation (mm)."""
    a = 0.15 * math.sin(0.11 * f)
    b = 0.10 * math.sin(0.07 * f + 1.0)
    c = 0.05 * math.cos(0.05 * f)
    rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    ry = np.array([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]])
    rz = np.array([[math.cos(c), -math.sin(c), 0], [math.sin(c), math.cos(c), 0], [0, 0, 1]])
    t = np.array([40.0 * math.sin(0.03 * f), 1650.0 + 20.0 * math.cos(0.05 * f), 300.0 + 10.0 * f / 50])
    return rz @ ry @ rx, t


def read_usd_track(path):
    from pxr import Usd, UsdGeom
    st = Usd.Stage.Open(path)
    mpu = UsdGeom.GetStageMetersPerUnit(st)
    prim = [p for p in st.Traverse() if p.GetTypeName() == "Points"][0]
    names = list(prim.GetAttribute("markerNames").Get())
    pts_attr, ids_attr = prim.GetAttribute("points"), prim.GetAttribute("ids")
    frames = pts_attr.GetTimeSamples()
    rows = []
    for t in frames:
        row = [None] * len(names)
        pts = pts_attr.Get(t)
        ids = ids_attr.Get(t) if ids_attr and ids_attr.HasAuthoredValue() else range(len(pts))
        for i, p in zip(ids, pts):
            row[i] = [float(v) * mpu * 1000.0 for v in p]  # mm, the stage's (Y up) axes
        rows.append(row)
    return names, frames, rows, st.GetTimeCodesPerSecond()


def world(shot, neutral, out_c3d, out_trc):
    names, frames, rows, fps = read_usd_track(shot)
    z_up, y_up = [], []
    for f, row in enumerate(rows):
        r, t = head_motion(f)
        zr, yr = [], []
        for p in row:
            if p is None:
                zr.append(None)
                yr.append(None)
                continue
            w = r @ np.array(p) + t  # world, Y up
            yr.append([float(v) for v in w])
            zr.append([float(w[0]), float(-w[2]), float(w[1])])  # Y up -> Z up
        z_up.append(zr)
        y_up.append(yr)
    write_ezc3d(out_c3d, names, z_up, int(frames[0]), float(fps), "mm")
    write_trc(out_trc, names, y_up, float(fps), "mm", int(frames[0]))
    print(json.dumps({"frames": len(frames), "markers": len(names)}))


def long_trc(shot, out_trc, repeats):
    """The shot played `repeats` times over, as one TRC (mm, Y up): a long
    take from real motion, for timing and cancellation."""
    names, frames, rows, fps = read_usd_track(shot)
    rows = rows * int(repeats)
    write_trc(out_trc, names, rows, float(fps), "mm", int(frames[0]))
    print(json.dumps({"frames": len(rows), "markers": len(names)}))


def take(shot, frame, n, out):
    from pxr import Usd, Sdf
    src = Usd.Stage.Open(shot)
    st = Usd.Stage.CreateNew(out)
    for k in ("metersPerUnit", "upAxis"):
        st.SetMetadata(k, src.GetMetadata(k))
    st.SetTimeCodesPerSecond(src.GetTimeCodesPerSecond())
    prim = [p for p in src.Traverse() if p.GetTypeName() == "Points"][0]
    dst = st.DefinePrim("/Take/Markers", "Points")
    names = prim.GetAttribute("markerNames").Get()
    dst.CreateAttribute("markerNames", Sdf.ValueTypeNames.TokenArray, custom=True, variability=Sdf.VariabilityUniform).Set(names)
    pts, ids = prim.GetAttribute("points").Get(float(frame)), prim.GetAttribute("ids").Get(float(frame))
    pa = dst.CreateAttribute("points", Sdf.ValueTypeNames.Point3fArray)
    ia = dst.CreateAttribute("ids", Sdf.ValueTypeNames.Int64Array)
    for k in range(int(n)):
        pa.Set(pts, 1.0 + k)
        ia.Set(ids, 1.0 + k)
    st.SetStartTimeCode(1)
    st.SetEndTimeCode(int(n))
    st.GetRootLayer().Save()


def head(stage, neutral, marker, track):
    from pxr import Usd, UsdGeom, Gf
    st = Usd.Stage.Open(stage)
    mpu = UsdGeom.GetStageMetersPerUnit(st)
    up = UsdGeom.GetStageUpAxis(st)
    m = Usd.Stage.Open(neutral)
    pts = [p for p in m.Traverse() if p.GetTypeName() == "Points"][0]
    names = list(pts.GetAttribute("markerNames").Get())
    rest = Gf.Vec3d(*pts.GetAttribute("points").Get()[names.index(marker)])
    cap = read_ezc3d(track)
    k = cap["labels"].index(marker)
    scale = {"mm": 0.001, "cm": 0.01, "m": 1.0}[cap["units"]] / mpu
    xf = UsdGeom.Xformable(st.GetDefaultPrim())
    out = []
    for i, row in enumerate(cap["positions"]):
        p = row[k]
        if p is None:
            continue
        x, y, z = (v * scale for v in p)
        c = np.array([x, z, -y]) if up == "Y" else np.array([x, y, z])
        w = xf.ComputeLocalToWorldTransform(Usd.TimeCode(cap["first"] + i)).Transform(rest)
        out.append(float(np.linalg.norm(np.array(w) - c)))
    print(json.dumps({"frames": len(out), "max": max(out), "mean": sum(out) / len(out), "units_mm": mpu * 1000}))


def bench_c3d(out, frames, markers):
    """A long float C3D for the read benchmark, and ezc3d's read time of it."""
    import time
    import ezc3d
    frames, markers = int(frames), int(markers)
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [120.0]
    c["parameters"]["POINT"]["LABELS"]["value"] = [f"m{i:03d}" for i in range(markers)]
    c["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    c["header"]["points"]["first_frame"] = 1000
    pts = np.ones((4, markers, frames))
    pts[:3] = np.random.default_rng(1).uniform(-500, 2000, (3, markers, frames))
    c["data"]["points"] = pts
    c.write(out)
    print(json.dumps({"frames": frames, "markers": markers}))


def read_time(path, repeats="3"):
    """The best of `repeats` reads of a C3D's points by ezc3d, seconds."""
    import time
    import ezc3d
    best = float("inf")
    for _ in range(int(repeats)):
        t = time.perf_counter()
        c = ezc3d.c3d(path)
        _ = c["data"]["points"]
        best = min(best, time.perf_counter() - t)
    print(json.dumps({"ezc3d_s": best}))


def layer_data(layer):
    from pxr import Sdf
    print(json.dumps(Sdf.Layer.FindOrOpen(layer).customLayerData, default=str))


if __name__ == "__main__":
    cmd, args = sys.argv[1], sys.argv[2:]
    {"fixtures": fixtures, "world": world, "take": take, "head": head, "layer-data": layer_data, "long-trc": long_trc,
     "bench-c3d": bench_c3d, "read-time": read_time}[cmd](*args)
