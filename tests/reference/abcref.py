"""Alembic fixtures and reference readings with the real Alembic library
(PyPI alembic3d, the PyAlembic API). Run by the Rust integration tests.

  write DIR            writes the fixture archives into DIR
  dump FILE OBJECT     what PyAlembic reads for OBJECT, as JSON
"""
import json
import math
import sys

import imath
from alembic3d.Abc import CreateArchiveWithInfo, IArchive, OArchive, OStringArrayProperty, WrapExistingFlag
from alembic3d.AbcCoreAbstract import AcyclicFlag, TimeSampling, TimeSamplingType, TimeVector
from alembic3d.AbcGeom import (
    CreateVisibilityProperty,
    IPoints,
    IPolyMesh,
    IXform,
    ObjectVisibility,
    OPoints,
    OPointsSchemaSample,
    OPolyMesh,
    OPolyMeshSchemaSample,
    OXform,
    XformOp,
    XformOperationType,
    XformSample,
)

FPS = 24.0
START = 1001


def v3f(points):
    a = imath.V3fArray(len(points))
    for i, p in enumerate(points):
        a[i] = imath.V3f(*p)
    return a


def u64(ids):
    a = imath.UnsignedInt64Array(len(ids)) if hasattr(imath, "UnsignedInt64Array") else imath.IntArray(len(ids))
    for i, v in enumerate(ids):
        a[i] = v
    return a


def names_prop(schema, names):
    up = schema.getUserProperties()
    p = OStringArrayProperty(up, "markerNames")
    s = imath.StringArray(len(names))
    for i, n in enumerate(names):
        s[i] = n
    p.setValue(s)


MARKERS = ["noseBridge", "lipL_01", "lipR_01", "chinC", "browL", "browR"]


def base_positions(frame):
    out = []
    for k in range(len(MARKERS)):
        out.append((0.5 * k + 0.01 * frame, 1.0 + 0.25 * k - 0.002 * frame, 9.0 + math.sin(0.3 * frame + k)))
    return out


def write_points_dropout(path, names=MARKERS):
    arch = CreateArchiveWithInfo(path, FPS, "fdls tests", "points with dropout")
    ts = TimeSampling(1.0 / FPS, START / FPS)
    tsi = arch.addTimeSampling(ts)
    pts = OPoints(arch.getTop(), "markers", tsi)
    schema = pts.getSchema()
    names_prop(schema, names)
    for f in range(10):
        frame = START + f
        pos = base_positions(frame)
        ids = list(range(len(MARKERS)))
        if 3 <= f <= 5:  # lipR_01 occluded on 1004-1006
            del pos[2]
            del ids[2]
        schema.set(OPointsSchemaSample(v3f(pos), u64(ids)))


def write_acyclic(path):
    arch = CreateArchiveWithInfo(path, FPS, "fdls tests", "acyclic sampling")
    times = [START / FPS, (START + 1.5) / FPS, (START + 4) / FPS]
    tv = TimeVector()
    for t in times:
        tv.append(t)
    ts = TimeSampling(TimeSamplingType(AcyclicFlag.kAcyclic), tv)
    tsi = arch.addTimeSampling(ts)
    pts = OPoints(arch.getTop(), "markers", tsi)
    schema = pts.getSchema()
    names_prop(schema, MARKERS)
    for i in range(3):
        schema.set(OPointsSchemaSample(v3f(base_positions(START + i)), u64(list(range(len(MARKERS))))))


def maya_stack(frame, k):
    """A Maya transform's full op stack with pivots, as Maya's exporter writes it."""
    s = XformSample()
    s.addOp(XformOp(XformOperationType.kTranslateOperation, 0), imath.V3d(1.0 + 0.1 * k, 2.0 + 0.01 * frame, -3.0))
    s.addOp(XformOp(XformOperationType.kTranslateOperation, 2), imath.V3d(0.2, -0.1, 0.05))  # rotate pivot
    s.addOp(XformOp(XformOperationType.kRotateZOperation, 0), 10.0 + frame % 7)
    s.addOp(XformOp(XformOperationType.kRotateYOperation, 0), -20.0 + k)
    s.addOp(XformOp(XformOperationType.kRotateXOperation, 0), 5.0 * k)
    s.addOp(XformOp(XformOperationType.kRotateOperation, 0), imath.V3d(0.3, 1.0, 0.2), 12.0)
    s.addOp(XformOp(XformOperationType.kTranslateOperation, 3), imath.V3d(-0.2, 0.1, -0.05))  # pivot inverse
    s.addOp(XformOp(XformOperationType.kScaleOperation, 0), imath.V3d(1.0, 1.5, 0.8))
    return s


def write_locators(path):
    arch = CreateArchiveWithInfo(path, FPS, "fdls tests", "maya locators")
    tsi = arch.addTimeSampling(TimeSampling(1.0 / FPS, START / FPS))
    grp = OXform(arch.getTop(), "markers_grp", tsi)
    g = XformSample()
    g.addOp(XformOp(XformOperationType.kTranslateOperation, 0), imath.V3d(0.5, -1.0, 0.25))
    g.addOp(XformOp(XformOperationType.kRotateYOperation, 0), 30.0)
    g.addOp(XformOp(XformOperationType.kScaleOperation, 0), imath.V3d(2.0, 2.0, 2.0))
    locs = []
    for k, name in enumerate(MARKERS[:4]):
        x = OXform(grp, name, tsi)
        vis = CreateVisibilityProperty(x, tsi)
        locs.append((x, vis))
    for f in range(8):
        frame = START + f
        grp.getSchema().set(g)
        for k, (x, vis) in enumerate(locs):
            s = maya_stack(frame, k)
            if k == 3:
                s.setInheritsXforms(False)
            x.getSchema().set(s)
            hidden = k == 1 and 2 <= f <= 4
            vis.setValue(int(ObjectVisibility.kVisibilityHidden if hidden else ObjectVisibility.kVisibilityDeferred))


def write_blender(path):
    """Blender writes one matrix op per object."""
    arch = CreateArchiveWithInfo(path, FPS, "fdls tests", "blender matrices")
    tsi = arch.addTimeSampling(TimeSampling(1.0 / FPS, START / FPS))
    grp = OXform(arch.getTop(), "markers", tsi)
    objs = [OXform(grp, n, tsi) for n in MARKERS[:3]]
    for f in range(5):
        s = XformSample()
        grp.getSchema().set(s)
        for k, o in enumerate(objs):
            m = imath.M44d()
            m.rotate(imath.V3d(0.1 * k, 0.2 + 0.01 * f, -0.3))
            m.scale(imath.V3d(1.0, 1.2, 0.9))
            m = m * imath.M44d().translate(imath.V3d(k, 0.5 * f, 2.0))
            s = XformSample()
            s.setMatrix(m)
            o.getSchema().set(s)


def write_mesh(path):
    arch = OArchive(path)
    mesh = OPolyMesh(arch.getTop(), "face")
    pts = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (2, 0.5, 0.25)]
    counts = imath.IntArray(2)
    counts[0], counts[1] = 4, 3
    idx = imath.IntArray(7)
    for i, v in enumerate([0, 1, 2, 3, 1, 4, 2]):
        idx[i] = v
    mesh.getSchema().set(OPolyMeshSchemaSample(v3f(pts), idx, counts))


def bench_points(path, frames, markers):
    """A long Points track for the read benchmark: FRAMES samples of MARKERS
    points, with a marker dropping out now and then."""
    import numpy as np

    frames, markers = int(frames), int(markers)
    arch = CreateArchiveWithInfo(path, FPS, "fdls bench", "long points track")
    tsi = arch.addTimeSampling(TimeSampling(1.0 / FPS, START / FPS))
    schema = OPoints(arch.getTop(), "markers", tsi).getSchema()
    names_prop(schema, [f"m{k:03d}" for k in range(markers)])
    rng = np.random.default_rng(1)
    base = rng.normal(size=(markers, 3)).astype(np.float32)
    all_ids = list(range(markers))
    for f in range(frames):
        # Fresh values every frame: Alembic stores a repeated sample once.
        pos = base + rng.normal(scale=0.01, size=base.shape).astype(np.float32)
        ids = all_ids
        if f % 97 == 0:
            keep = [k for k in all_ids if k != f % markers]
            pos, ids = pos[keep], keep
        a = imath.V3fArray(len(ids))
        for i, p in enumerate(pos.tolist()):
            a[i] = imath.V3f(p[0], p[1], p[2])
        schema.set(OPointsSchemaSample(a, u64(ids)))


def write(dir):
    write_points_dropout(f"{dir}/points_dropout.abc")
    # Two markers both called lipL_01 (a renaming slip in the tracking package).
    write_points_dropout(f"{dir}/duplicate_names.abc", MARKERS[:2] + ["lipL_01"] + MARKERS[3:])
    write_acyclic(f"{dir}/acyclic.abc")
    write_locators(f"{dir}/locators.abc")
    write_blender(f"{dir}/blender.abc")
    write_mesh(f"{dir}/mesh.abc")


def find(obj, path):
    for name in [p for p in path.split("/") if p]:
        obj = obj.getChild(name)
    return obj


def world(obj, t):
    """Local-to-world as PyAlembic composes it, column-vector translation."""
    m = imath.M44d()
    chain = []
    o = obj
    while o.getParent() and o.getName() != "ABC":
        chain.append(o)
        o = o.getParent()
    for o in reversed(chain):
        if not IXform.matches(o.getHeader()):
            continue
        x = IXform(o, WrapExistingFlag.kWrapExisting)
        sch = x.getSchema()
        val = sch.getValue(at_time(t))
        local = val.getMatrix()
        m = local * m if val.getInheritsXforms() else local
    return [m[3][0], m[3][1], m[3][2]]


def at_time(t):
    """The sample at or before time t. (The binding's int overload of
    ISampleSelector resolves to the float one, so select by time.)"""
    from alembic3d.Abc import ISampleSelector

    return ISampleSelector(float(t), ISampleSelector.TimeIndexType.kFloorIndex)


def dump(file, path):
    arch = IArchive(file)
    obj = find(arch.getTop(), path)
    h = obj.getHeader()
    if IPoints.matches(h):
        sch = IPoints(obj, WrapExistingFlag.kWrapExisting).getSchema()
        ts = sch.getTimeSampling()
        out = []
        for i in range(sch.getNumSamples()):
            s = sch.getValue(at_time(ts.getSampleTime(i)))
            out.append({"time": ts.getSampleTime(i), "P": [[p[0], p[1], p[2]] for p in s.getPositions()], "ids": [int(x) for x in s.getIds()]})
        print(json.dumps({"points": out}))
    elif IPolyMesh.matches(h):
        s = IPolyMesh(obj, WrapExistingFlag.kWrapExisting).getSchema().getValue()
        print(json.dumps({"mesh": {"P": [[p[0], p[1], p[2]] for p in s.getPositions()], "counts": list(s.getFaceCounts()), "indices": list(s.getFaceIndices())}}))
    elif IXform.matches(h):
        sch = IXform(obj, WrapExistingFlag.kWrapExisting).getSchema()
        ts = sch.getTimeSampling()
        out = []
        for i in range(sch.getNumSamples()):
            t = ts.getSampleTime(i)
            out.append({"time": t, "world": world(obj, t)})
        print(json.dumps({"xform": out}))
    else:
        raise SystemExit(f"unsupported object {path}")


if __name__ == "__main__":
    {"write": write, "dump": dump, "bench-points": bench_points}[sys.argv[1]](*sys.argv[2:])
