#!/usr/bin/env python3
"""Python baseline of the classical tracker's two heavy stages (benches/tracker.rs).

What a Python user of a RaTrack-style tracker would run: scikit-learn's DBSCAN on each
frame's clustering features, and a NumPy log-domain Sinkhorn (SuperGlue's
`log_optimal_transport`, as RaTrack calls it) with mutual-best matching and the affinity gate
on each frame's affinity matrix.

Input (--input, JSON written by the benchmark from ratrack's own run on the same frames):
  {"dbscan": {"eps", "min_samples"},
   "sinkhorn": {"iterations", "tolerance", "temperature", "dustbin_score", "min_affinity"},
   "frames": [{"features": [[f0, f1, f2, f3], ...],   # exactly what ratrack's DBSCAN got
               "labels": [...],                         # ratrack's labels
               "affinity_shape": [m, n],                # m previous tracks, n clusters
               "affinity": [...],                       # m*n row-major, what ratrack's matcher got
               "matches": [i or null, ...],             # ratrack's matches
               "iterations": k}]}                       # ratrack's Sinkhorn iterations run
Arrays are made before the clock starts (a NumPy user holds arrays). Each stage is timed over
all frames, best of --repeat runs. Prints one JSON object with the times, and the frames where
scikit-learn's labels or the NumPy matches differ from ratrack's.
"""

import argparse
import json
import sys
import time

import numpy as np
import sklearn
from sklearn.cluster import DBSCAN


def log_sum_exp(z, axis):
    m = np.max(z, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    return np.squeeze(m, axis=axis) + np.log(np.sum(np.exp(z - m), axis=axis))


def log_optimal_transport(scores, alpha, iters, tol):
    """SuperGlue's log-domain Sinkhorn with a dustbin row and column (see
    src/tracker/sinkhorn.rs); `tol` > 0 stops once the row potentials move less than it."""
    m, n = scores.shape
    z = np.full((m + 1, n + 1), alpha)
    z[:m, :n] = scores
    norm = -np.log(m + n)
    log_mu = np.full(m + 1, norm)
    log_mu[m] = np.log(n) + norm
    log_nu = np.full(n + 1, norm)
    log_nu[n] = np.log(m) + norm
    u = np.zeros(m + 1)
    v = np.zeros(n + 1)
    done = 0
    for _ in range(iters):
        nu_ = log_mu - log_sum_exp(z + v[None, :], axis=1)
        du = np.abs(nu_ - u)
        du = du[np.isfinite(du)]
        max_du = du.max() if du.size else 0.0
        u = nu_
        v = log_nu - log_sum_exp(z + u[:, None], axis=0)
        done += 1
        if tol > 0 and done > 1 and max_du < tol:
            break
    return z + u[:, None] + v[None, :] - norm, done


def match(aff, cfg):
    """Sinkhorn, mutual best over the inner block (first index wins ties), affinity gate."""
    m, n = aff.shape
    if m == 0 or n == 0:
        return [None] * n, 0
    t = cfg["temperature"]
    plan, done = log_optimal_transport(
        aff / t, cfg["dustbin_score"] / t, cfg["iterations"], cfg["tolerance"]
    )
    inner = plan[:m, :n]
    best_col = inner.argmax(axis=1)
    best_row = inner.argmax(axis=0)
    out = []
    for j in range(n):
        i = int(best_row[j])
        ok = best_col[i] == j and aff[i, j] >= cfg["min_affinity"]
        out.append(i if ok else None)
    return out, done


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--input", required=True)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    with open(a.input) as f:
        data = json.load(f)
    db, sk = data["dbscan"], data["sinkhorn"]
    frames = data["frames"]
    feats = [np.asarray(fr["features"], dtype=np.float64).reshape(-1, 4) for fr in frames]
    affs = [
        np.asarray(fr["affinity"], dtype=np.float64).reshape(fr["affinity_shape"]) for fr in frames
    ]
    model = dict(eps=db["eps"], min_samples=db["min_samples"])

    best_db = float("inf")
    labels = []
    for _ in range(a.repeat):
        t0 = time.perf_counter()
        labels = [
            DBSCAN(**model).fit_predict(x) if len(x) else np.zeros(0, dtype=int) for x in feats
        ]
        best_db = min(best_db, time.perf_counter() - t0)

    best_sk = float("inf")
    matches = []
    for _ in range(a.repeat):
        t0 = time.perf_counter()
        matches = [match(x, sk) for x in affs]
        best_sk = min(best_sk, time.perf_counter() - t0)

    label_diff = [
        k for k, (fr, l) in enumerate(zip(frames, labels)) if list(map(int, l)) != fr["labels"]
    ]
    match_diff = [k for k, (fr, (mt, _)) in enumerate(zip(frames, matches)) if mt != fr["matches"]]
    iter_diff = [
        k for k, (fr, (_, it)) in enumerate(zip(frames, matches)) if it != fr["iterations"]
    ]
    json.dump(
        {
            "sklearn_version": sklearn.__version__,
            "numpy_version": np.__version__,
            "frames": len(frames),
            "dbscan_s": best_db,
            "sinkhorn_s": best_sk,
            "repeat": a.repeat,
            "points": int(sum(len(x) for x in feats)),
            "matrices": int(sum(1 for x in affs if x.size)),
            "sinkhorn_iterations": int(sum(it for _, it in matches)),
            "label_mismatch_frames": label_diff,
            "match_mismatch_frames": match_diff,
            "iteration_mismatch_frames": iter_diff,
        },
        sys.stdout,
    )
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
