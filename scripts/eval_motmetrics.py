#!/usr/bin/env python3
"""py-motmetrics baseline of ratrack-eval's CLEAR pass (benches/eval.rs).

Reads the same JSON-lines GT and predictions as scripts/eval_reference.py and evaluates them
the way a py-motmetrics user would: one `motmetrics.MOTAccumulator` per clip, one `update`
per frame with the distance matrix 1 - point-IoU, and the same gate as ratrack (a pair whose
IoU is below the threshold is no candidate: NaN in the matrix). Validity as ratrack's standard
protocol: an object (GT or prediction) with fewer than --min-points distinct points is
dropped before anything else; frames are the union of a clip's GT and prediction frames;
predictions of clips absent from the GT are ignored.

The CLEAR counts then come from `motmetrics.metrics.create().compute_many` (with the overall
row). What is timed (--time, printed on stderr): building the per-frame distance matrices
from the point sets, the accumulator updates and the metric computation, best of --repeat
runs (the first run also pays one-off lazy imports inside pandas/scipy); reading the files is
not timed (ratrack's side of the comparison starts from the parsed objects too).

Prints one JSON object: {"overall": {...}, "per_clip": {clip: {...}}} with motmetrics' own
metric names (num_detections = matches + switches, i.e. TP; num_false_positives,
num_misses, num_switches, ...), and "optimal_matching_variant": a diagnosis of where the
counts may differ from ratrack's (see `optimal_variant`).

Usage:
  eval_motmetrics.py --gt GT.jsonl --pred PRED.jsonl [--min-points 5] [--iou 0.25]
                     [--repeat 3] [--time]
"""

import argparse
import json
import math
import sys
import time

import motmetrics as mm
import numpy as np

METRICS = [
    "num_frames",
    "num_objects",
    "num_unique_objects",
    "num_predictions",
    "num_detections",
    "num_matches",
    "num_false_positives",
    "num_misses",
    "num_switches",
    "num_fragmentations",
    "mostly_tracked",
    "partially_tracked",
    "mostly_lost",
    "mota",
    "motp",
    "precision",
    "recall",
]


def read_jsonl(path, kind):
    seqs = {}
    with open(path) as f:
        for line in f:
            if not line.strip():
                continue
            o = json.loads(line)
            seq = o.get("seq") or "default"
            objs = seqs.setdefault(seq, {}).setdefault(int(o["frame"]), [])
            pts = [int(p) for p in o["points"]]
            oid = int(o["gt_id"]) if kind == "gt" else int(o["track_id"])
            objs.append((oid, pts))
    return seqs



def frame_candidates(gobjs, pobjs, min_points, thr):
    """One frame's valid GT and predicted objects (id, point set) and the 1 - IoU distance
    matrix, NaN where the pair is not a candidate (IoU below `thr`): the same gate as ratrack."""
    g = [(i, frozenset(p)) for i, p in gobjs]
    d = [(i, frozenset(p)) for i, p in pobjs]
    g = [(i, p) for i, p in g if p and len(p) >= min_points]
    d = [(i, p) for i, p in d if p and len(p) >= min_points]
    dist = np.full((len(g), len(d)), np.nan)
    for r, (_, gp) in enumerate(g):
        for c, (_, dp) in enumerate(d):
            inter = len(gp & dp)
            if inter:
                iou = inter / (len(gp) + len(dp) - inter)
                if iou >= thr:
                    dist[r, c] = 1.0 - iou
    return g, d, dist

def accumulate(gt, pred, min_points, thr):
    """One accumulator per clip, in clip-name order."""
    accs, names = [], []
    for name in sorted(gt):
        gframes = gt[name]
        pframes = pred.get(name, {})
        acc = mm.MOTAccumulator(auto_id=False)
        for f in sorted(set(gframes) | set(pframes)):
            g, d, dist = frame_candidates(gframes.get(f, []), pframes.get(f, []), min_points, thr)
            acc.update([i for i, _ in g], [i for i, _ in d], dist, frameid=f)
        accs.append(acc)
        names.append(name)
    return accs, names


def optimal_variant(gt, pred, min_points, thr):
    """Diagnosis, not timed: the same frames matched per frame optimally with motmetrics' own
    assignment solver (`motmetrics.lap.linear_sum_assignment`, NaN = no candidate) *without*
    CLEAR MOT's "keep the previous partner" step, then counted with py-motmetrics' id rules
    (a switch is a match whose track differs from the GT's last partner; FRAG = tracked runs
    - 1) and its MT rule (ratio >= 0.8). Any count that moves from the accumulator's towards
    ratrack's is explained by that step."""
    tp = ids = frag = mt = pt = ml = mt_strict = pt_strict = 0
    sum_iou = 0.0
    for name in sorted(gt):
        gframes = gt[name]
        pframes = pred.get(name, {})
        last = {}
        seen = {}  # gt id -> list of matched (True/False) per frame present
        for f in sorted(set(gframes) | set(pframes)):
            g, d, dist = frame_candidates(gframes.get(f, []), pframes.get(f, []), min_points, thr)
            matched = {}
            if dist.size:
                rows, cols = mm.lap.linear_sum_assignment(dist)
                for r, c in zip(rows, cols):
                    if np.isfinite(dist[r, c]):
                        matched[g[r][0]] = d[c][0]
                        sum_iou += 1.0 - dist[r, c]
            for i, _ in g:
                h = matched.get(i)
                seen.setdefault(i, []).append(h is not None)
                if h is not None:
                    tp += 1
                    if i in last and last[i] != h:
                        ids += 1
                    last[i] = h
        for runs in seen.values():
            n_runs = sum(1 for k, x in enumerate(runs) if x and (k == 0 or not runs[k - 1]))
            frag += max(0, n_runs - 1)
            ratio = sum(runs) / len(runs)
            # KITTI/AB3DMOT's (and ratrack's) MT rule is ratio > 0.8.
            mt_strict += ratio > 0.8
            pt_strict += 0.2 <= ratio <= 0.8
            if ratio >= 0.8:
                mt += 1
            elif ratio >= 0.2:
                pt += 1
            else:
                ml += 1
    return {"num_detections": tp, "num_switches": ids, "num_fragmentations": frag,
            "mostly_tracked": mt, "partially_tracked": pt, "mostly_lost": ml,
            "mostly_tracked_ratio_above_0.8": int(mt_strict),
            "partially_tracked_ratio_above_0.8": int(pt_strict),
            "mean_iou": sum_iou / tp if tp else 0.0}


def plain(v):
    v = v.item() if hasattr(v, "item") else v
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--gt", required=True)
    ap.add_argument("--pred", required=True)
    ap.add_argument("--min-points", type=int, default=5)
    ap.add_argument("--iou", type=float, default=0.25)
    ap.add_argument("--repeat", type=int, default=3, help="time the best of this many runs")
    ap.add_argument("--time", action="store_true", help="print the evaluation time on stderr")
    a = ap.parse_args()
    gt = read_jsonl(a.gt, "gt")
    pred = read_jsonl(a.pred, "pred")
    times = []
    for _ in range(max(1, a.repeat)):
        t0 = time.perf_counter()
        accs, names = accumulate(gt, pred, a.min_points, a.iou)
        summary = mm.metrics.create().compute_many(
            accs, metrics=METRICS, names=names, generate_overall=True
        )
        times.append(time.perf_counter() - t0)
    if a.time:
        print(f"eval_motmetrics: {min(times):.3f} s", file=sys.stderr)
        print(f"eval_motmetrics first run: {times[0]:.3f} s", file=sys.stderr)
    rows = {idx: {k: plain(summary.loc[idx, k]) for k in METRICS} for idx in summary.index}
    out = {
        "motmetrics_version": mm.__version__,
        "min_points": a.min_points,
        "iou_threshold": a.iou,
        "overall": rows.pop("OVERALL"),
        "per_clip": rows,
        "optimal_matching_variant": optimal_variant(gt, pred, a.min_points, a.iou),
    }
    json.dump(out, sys.stdout)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
