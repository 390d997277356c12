"""The reference side of the farm tests: reads what `fdls farm bundle` wrote
with independent parsers (PyYAML, the one openjd-cli uses; Python's XML DOM)."""
import json
import sys
import xml.dom.minidom

import yaml


def bundle_summary(bundle_dir):
    """Steps (name, dependencies, chunking) and parameter values of an OpenJD bundle."""
    t = yaml.safe_load(open(f"{bundle_dir}/template.yaml"))
    pv = yaml.safe_load(open(f"{bundle_dir}/parameter_values.yaml"))
    flat = json.load(open(f"{bundle_dir}/parameters.json"))
    steps = []
    for s in t["steps"]:
        tp = (s.get("parameterSpace") or {}).get("taskParameterDefinitions") or []
        steps.append({
            "name": s["name"],
            "depends": [d["dependsOn"] for d in s.get("dependencies", [])],
            "chunk": tp[0] if tp else None,
            "args": s["script"]["actions"]["onRun"]["args"],
            "cancelation": s["script"]["actions"]["onRun"].get("cancelation"),
        })
    print(json.dumps({
        "spec": t["specificationVersion"],
        "extensions": t.get("extensions", []),
        "parameters": [p["name"] for p in t["parameterDefinitions"]],
        "values": {p["name"]: p["value"] for p in pv["parameterValues"]},
        "flat": flat,
        "steps": steps,
    }))


# cjsl 1.14's content models for the elements fdls writes, in order (the DTD
# is not obtainable from the package registries here, so its ordering rules
# for these elements are checked directly).
SPEC_ORDER = ["facility", "dept", "show", "shot", "user", "email", "uid", "job", "depends"]
JOB_ORDER = ["paused", "priority", "maxretries", "maxcores", "maxgpus", "autoeat", "localbook", "os", "env", "layers"]
LAYER_ORDER = ["cmd", "range", "chunk", "cores", "threadable", "memory", "gpus", "gpu", "gpu_memory",
               "timeout", "timeout_llu", "tags", "limits", "env", "services", "outputs"]
DEPEND_ORDER = ["depjob", "deplayer", "depframe", "onjob", "onlayer", "onframe"]
DEPEND_TYPES = {"LAYER_ON_SIM_FRAME", "PREVIOUS_FRAME", "JOB_ON_JOB", "JOB_ON_LAYER", "JOB_ON_FRAME",
                "LAYER_ON_JOB", "LAYER_ON_FRAME", "LAYER_ON_LAYER", "FRAME_ON_JOB", "FRAME_ON_LAYER",
                "FRAME_ON_FRAME", "FRAME_BY_FRAME"}


def children(e):
    return [c for c in e.childNodes if c.nodeType == c.ELEMENT_NODE]


def in_order(names, order, where):
    idx = [order.index(n) for n in names]  # raises on an element the model does not allow
    assert idx == sorted(idx), f"{where}: children {names} out of DTD order"


def nmtoken(s):
    import re
    assert re.fullmatch(r"[\w.\-:]+", s), f"{s!r} is not an NMTOKEN"


def text(e, tag):
    return children_named(e, tag)[0].firstChild.data if children_named(e, tag)[0].firstChild else ""


def children_named(e, tag):
    return [c for c in children(e) if c.tagName == tag]


def cue_summary(path):
    doc = xml.dom.minidom.parse(path)
    assert doc.doctype is not None and doc.doctype.systemId.endswith("cjsl-1.14.dtd")
    spec = doc.documentElement
    assert spec.tagName == "spec"
    in_order([c.tagName for c in children(spec)], SPEC_ORDER, "spec")
    for req in ("show", "shot", "user"):
        assert len(children_named(spec, req)) == 1, f"spec needs one <{req}>"
    job = children_named(spec, "job")[0]
    nmtoken(job.getAttribute("name"))
    in_order([c.tagName for c in children(job)], JOB_ORDER, "job")
    layers = []
    for layer in children(children_named(job, "layers")[0]):
        assert layer.tagName == "layer"
        names = [c.tagName for c in children(layer)]
        in_order(names, LAYER_ORDER, "layer")
        assert names[:3] == ["cmd", "range", "chunk"], names
        nmtoken(layer.getAttribute("name"))
        assert layer.getAttribute("type") in ("Render", "Util", "Post")
        layers.append({"name": layer.getAttribute("name"), "cmd": text(layer, "cmd"),
                       "range": text(layer, "range"), "chunk": text(layer, "chunk")})
    depends = []
    for d in children(children_named(spec, "depends")[0]):
        assert d.tagName == "depend"
        assert d.getAttribute("type") in DEPEND_TYPES
        in_order([c.tagName for c in children(d)], DEPEND_ORDER, "depend")
        depends.append({"type": d.getAttribute("type"), "layer": text(d, "deplayer"), "on": text(d, "onlayer")})
    print(json.dumps({"job": job.getAttribute("name"), "layers": layers, "depends": depends}))


if __name__ == "__main__":
    cmd, args = sys.argv[1], sys.argv[2:]
    {"bundle": bundle_summary, "cue": cue_summary}[cmd](*args)
