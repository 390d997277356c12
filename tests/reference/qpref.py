"""Reference solutions of fdls's refinement problems with cvxpy and Clarabel.

`fdls solve --model M ... --export-problem P.json` writes, per temporal
block, the aligned markers, the networks' output, the bounds, the marker
weights and the settings, with what fdls found: the per-frame MAP solution
and the temporal solution. This script rebuilds both problems from the
puppet's linear basis (independently of fdls's normal equations) and solves
them with an interior-point solver:

  per frame:  min Σ_m s_m ‖B_m w + r_m − x_m‖² + α‖w − n‖² + λ₁Σw,   lo ≤ w ≤ hi
  temporal:   Σ_f (the above) + λ Σ_c Σ_f huber_δ(w_{f+1,c} − 2w_{f,c} + w_{f−1,c})

It prints, as JSON, the largest weight differences to fdls's solutions, the
relative objective gaps (fdls's objective minus the reference's; ≤ 0 where
fdls's optimum is at least as good), and the largest KKT violation of
fdls's temporal solution on the rebuilt objective.

`fdls solve --method qp --priors P ... --export-problem P.json` writes the
matching solve's per-frame problems with its priors; `check-priors` solves
each frame the same way (in mm², 0 ≤ w ≤ 1):

  min ‖B w + r − x‖²·mm² + λ₂‖w‖² + λ₁Σw + λ_s Σ_(a,b) (w_a − w_b)²

then, for exclusive pairs both above 1e-6, holds the weaker at 0 and solves
again, then applies w ↦ clamp(m·w + o, 0, hi).

Usage: qpref.py check-refinement PROBLEM.json [MAX_BLOCK_FRAMES]
       qpref.py check-priors PROBLEM.json
"""
import json
import sys

import cvxpy as cp
import numpy as np


def frame_terms(basis, rest, inv_s2, x):
    """(A, y, weights): rows of the present markers' coordinates."""
    rows, ys, ws = [], [], []
    for m, p in enumerate(x):
        if p is None:
            continue
        for k in range(3):
            rows.append(3 * m + k)
            ys.append(p[k] - rest[m][k])
            ws.append(inv_s2[m])
    return basis[rows], np.array(ys), np.array(ws)


def frame_cost(w, A, y, ws, wn, alpha, l1):
    # alpha: per channel (fdls's prior is stronger on some channels).
    return cp.sum(cp.multiply(ws, cp.square(A @ w - y))) + cp.sum(cp.multiply(alpha, cp.square(w - wn))) + l1 * cp.sum(w)


def channel_alpha(b, D):
    """α per channel: a list, or one number for every channel."""
    return np.broadcast_to(np.asarray(b["alpha"], dtype=float), (D,)).copy()


def solve(prob):
    # Clarabel to 1e-10; where it stalls that tight (an interior-point method
    # on a nearly singular frame), 1e-9 and then 1e-8 are still far inside
    # the 1e-6 the tests hold fdls's objective to.
    for tol in (1e-10, 1e-9, 1e-8):
        try:
            prob.solve(solver="CLARABEL", tol_gap_abs=tol, tol_gap_rel=tol, tol_feas=tol, max_iter=400)
        except cp.error.SolverError:
            continue
        if prob.status == cp.OPTIMAL:
            return prob.value
    raise SystemExit(f"Clarabel found no optimum even at 1e-8 (status {prob.status})")


def check_block(doc, b):
    basis = np.array(doc["basis"])
    rest = doc["rest"]
    inv_s2 = b["inv_s2"]
    T = len(b["frames"])
    D = basis.shape[1]
    terms = [frame_terms(basis, rest, inv_s2, b["x"][f]) for f in range(T)]
    wn = np.array(b["w_net"])
    lo, hi = np.array(b["lo"]), np.array(b["hi"])
    alpha, l1 = channel_alpha(b, D), b["l1"]
    ours_pf = np.array(b["per_frame"])
    pf_diff, pf_gap = 0.0, 0.0
    for f in range(T):
        w = cp.Variable(D)
        A, y, ws = terms[f]
        cost = frame_cost(w, A, y, ws, wn[f], alpha, l1)
        ref = solve(cp.Problem(cp.Minimize(cost), [w >= lo[f], w <= hi[f]]))
        pf_diff = max(pf_diff, float(np.abs(w.value - ours_pf[f]).max()))
        w.value = ours_pf[f]
        pf_gap = max(pf_gap, (cost.value - ref) / max(1.0, abs(ref)))
    W = cp.Variable((T, D))
    cost = sum(frame_cost(W[f], *terms[f], wn[f], alpha, l1) for f in range(T))
    step = [abs(b["frames"][f + 1] - b["frames"][f] - 1.0) < 1e-6 for f in range(T - 1)]
    linked = [f for f in range(1, T - 1) if step[f - 1] and step[f]]
    lam = b["lambda"]
    if linked and lam > 0:
        idx = np.array(linked)
        r = W[idx + 1] - 2 * W[idx] + W[idx - 1]
        cost = cost + lam * cp.sum(cp.multiply(residual_weights(b, T, D)[idx], cp.huber(r, b["delta"])))
    ref = solve(cp.Problem(cp.Minimize(cost), [W >= lo, W <= hi]))
    ours = np.array(b["solution"])
    t_diff = float(np.abs(W.value - ours).max())
    W.value = ours
    t_gap = (cost.value - ref) / max(1.0, abs(ref))
    return pf_diff, pf_gap, t_diff, t_gap, kkt(b, terms, ours, linked)


def residual_weights(b, T, D):
    """λ's factor per residual (frame, channel): fdls lowers it at fast events."""
    w = b.get("lambda_weights") or []
    return np.array(w) if len(w) else np.ones((T, D))


def kkt(b, terms, w, linked):
    """The largest KKT violation of fdls's temporal solution, relative to the
    gradient's scale: the projected gradient of the rebuilt objective."""
    wn, lo, hi = np.array(b["w_net"]), np.array(b["lo"]), np.array(b["hi"])
    g = np.zeros_like(w)
    scale = 1.0
    for f, (A, y, ws) in enumerate(terms):
        g[f] = 2 * A.T @ (ws * (A @ w[f] - y)) + 2 * channel_alpha(b, w.shape[1]) * (w[f] - wn[f]) + b["l1"]
        scale = max(scale, float(np.abs(2 * A.T @ (ws * y)).max()))
    lam, d = b["lambda"], b["delta"]
    omega = residual_weights(b, *w.shape)
    for f in linked:
        r = w[f + 1] - 2 * w[f] + w[f - 1]
        s = lam * omega[f] * np.where(np.abs(r) <= d, 2 * r, 2 * d * np.sign(r))
        g[f - 1] += s
        g[f] -= 2 * s
        g[f + 1] += s
    free = (w > lo) & (w < hi)
    viol = np.where(free, np.abs(g), 0.0)
    viol = np.maximum(viol, np.where((w <= lo) & (lo < hi), np.maximum(-g, 0), 0))
    viol = np.maximum(viol, np.where((w >= hi) & (lo < hi), np.maximum(g, 0), 0))
    return float(viol.max() / scale)


def check_refinement(path, max_frames="1000000"):
    doc = json.load(open(path))
    if not doc["linear"]:
        raise SystemExit("the reference check needs a linear puppet (no in-betweens or correctives)")
    out = {"blocks": 0, "per_frame_max_diff": 0.0, "per_frame_gap": -1.0, "temporal_max_diff": 0.0, "temporal_gap": -1.0, "kkt": 0.0}
    for b in doc["blocks"]:
        if len(b["frames"]) > int(max_frames):
            continue
        pf_diff, pf_gap, t_diff, t_gap, k = check_block(doc, b)
        out["kkt"] = max(out["kkt"], k)
        out["blocks"] += 1
        out["per_frame_max_diff"] = max(out["per_frame_max_diff"], pf_diff)
        out["per_frame_gap"] = max(out["per_frame_gap"], pf_gap)
        out["temporal_max_diff"] = max(out["temporal_max_diff"], t_diff)
        out["temporal_gap"] = max(out["temporal_gap"], t_gap)
    print(json.dumps(out))


def priors_frame(A, y, mm, p, hi):
    D = A.shape[1]
    w = cp.Variable(D)
    cost = mm * mm * cp.sum_squares(A @ w - y) + p["l2"] * cp.sum_squares(w) + p["l1"] * cp.sum(w)
    if p["mirrors"] and p["symmetry"] > 0:
        a = [i for i, _ in p["mirrors"]]
        b = [j for _, j in p["mirrors"]]
        cost = cost + p["symmetry"] * cp.sum_squares(w[a] - w[b])
    solve(cp.Problem(cp.Minimize(cost), [w >= 0, w <= hi]))
    return np.clip(w.value, 0.0, hi)


def check_priors(path):
    doc = json.load(open(path))
    if not doc["linear"]:
        raise SystemExit("the reference check needs a linear puppet (no in-betweens or correctives)")
    basis, mm, p = np.array(doc["basis"]), doc["mm_per_unit"], doc["priors"]
    rest = np.array(doc["rest"]).reshape(-1, 3)
    D = basis.shape[1]
    diff, zeroed = 0.0, 0
    for fr in doc["frames"]:
        A, y, _ = frame_terms(basis, rest, [1.0] * len(fr["x"]), fr["x"])
        hi = np.ones(D)
        w = priors_frame(A, y, mm, p, hi)
        changed = False
        for a, b in p["exclusive"]:
            if w[a] > 1e-6 and w[b] > 1e-6:
                hi[b if w[a] >= w[b] else a] = 0.0
                changed = True
        if changed:
            zeroed += 1
            w = priors_frame(A, y, mm, p, hi)
        w = np.clip(np.array(p["multipliers"]) * w + np.array(p["offsets"]), 0.0, hi)
        diff = max(diff, float(np.max(np.abs(w - np.array(fr["w"])))))
    print(json.dumps({"frames": len(doc["frames"]), "max_weight_diff": diff, "frames_with_exclusive_zeroed": zeroed}))


if __name__ == "__main__":
    cmd, args = sys.argv[1], sys.argv[2:]
    {"check-refinement": check_refinement, "check-priors": check_priors}[cmd](*args)
