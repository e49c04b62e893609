#!/usr/bin/env python3
"""Plain-Python reference of ratrack-eval's point-IoU tracking metrics.

An independent, straightforward implementation of the same definitions (shared docs,
metrics.md): validity filter, per-frame Hungarian (most matches first, then largest IoU sum)
gated at IoU >= thr, KITTI/AB3DMOT IDS/FRAG/MT/PT/ML, the AB3DMOT 40-step recall sweep over
per-track mean confidences (sAMOTA, AMOTA, AMOTP, best-MOTA threshold), and TrackEval's HOTA,
DetA, AssA on point IoU. Both protocols (standard, ratrack2024).

It serves two purposes: a cross-check of the Rust numbers (tests/eval_reference.rs) and the
baseline of the speed comparison (benches/eval.rs). Standard library only.

Each frame's gated match graph is split into connected components (computed with every track
present) and each component is solved with the Hungarian method on its surviving predictions;
that is exact, and it breaks ties in the same way as the Rust evaluator, so the two agree
to rounding even in tied frames.

Usage:
  eval_reference.py --gt GT.jsonl --pred PRED.jsonl [--protocol standard|ratrack2024]
                    [--min-points 5] [--iou 0.25] [--grid-min-points 1:10]
                    [--grid-iou 0.05:0.95:0.05] [--time]
Prints one JSON object on stdout (same keys as `ratrack-eval --json`; with a grid, a
`grid` list instead).
"""

import argparse
import json
import math
import sys
import time

L = 40
MT_RATIO = 0.8
ML_RATIO = 0.2
ALPHAS = [0.05 + i * 0.05 for i in range(19)]
EPS = sys.float_info.epsilon
cfg_rules = ["kitti"]  # ID-switch/fragmentation rules, set from --id-rules


def read_jsonl(path, kind):
    seqs = {}
    with open(path) as f:
        for n, line in enumerate(f, 1):
            if not line.strip():
                continue
            o = json.loads(line)
            seq = o.get("seq") or "default"
            frames = seqs.setdefault(seq, {})
            objs = frames.setdefault(int(o["frame"]), [])
            pts = tuple(int(p) for p in o["points"])
            if kind == "gt":
                objs.append((int(o["gt_id"]), 0.0, pts))
            else:
                objs.append((int(o["track_id"]), float(o["confidence"]), pts))
    return seqs


def hungarian(cost):
    """Minimum-cost assignment of a dense matrix (list of rows); returns (row, col) pairs."""
    n = len(cost)
    m = len(cost[0]) if n else 0
    if n == 0 or m == 0:
        return []
    transposed = n > m
    if transposed:
        cost = [[cost[r][c] for r in range(n)] for c in range(m)]
        n, m = m, n
    inf = float("inf")
    u = [0.0] * (n + 1)
    v = [0.0] * (m + 1)
    p = [0] * (m + 1)
    way = [0] * (m + 1)
    for i in range(1, n + 1):
        p[0] = i
        j0 = 0
        minv = [inf] * (m + 1)
        used = [False] * (m + 1)
        while True:
            used[j0] = True
            i0 = p[j0]
            delta = inf
            j1 = 0
            for j in range(1, m + 1):
                if not used[j]:
                    cur = cost[i0 - 1][j - 1] - u[i0] - v[j]
                    if cur < minv[j]:
                        minv[j] = cur
                        way[j] = j0
                    if minv[j] < delta:
                        delta = minv[j]
                        j1 = j
            for j in range(m + 1):
                if used[j]:
                    u[p[j]] += delta
                    v[j] -= delta
                else:
                    minv[j] -= delta
            j0 = j1
            if p[j0] == 0:
                break
        while True:
            j1 = way[j0]
            p[j0] = p[j1]
            j0 = j1
            if j0 == 0:
                break
    pairs = [(p[j] - 1, j - 1) for j in range(1, m + 1) if p[j] != 0]
    if transposed:
        pairs = [(c, r) for (r, c) in pairs]
    return sorted(pairs)


def components(nodes_g, nodes_d, edges):
    """Connected components of a bipartite graph; nodes in index order."""
    parent = {}

    def find(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for g in nodes_g:
        parent[("g", g)] = ("g", g)
    for d in nodes_d:
        parent[("d", d)] = ("d", d)
    used = set()
    for g, d in edges:
        used.add(("g", g))
        used.add(("d", d))
        a, b = find(("g", g)), find(("d", d))
        if a != b:
            parent[b] = a
    groups = {}
    order = []
    for g in nodes_g:
        if ("g", g) in used:
            r = find(("g", g))
            if r not in groups:
                groups[r] = ([], [])
                order.append(r)
            groups[r][0].append(g)
    for d in nodes_d:
        if ("d", d) in used:
            r = find(("d", d))
            if r not in groups:
                groups[r] = ([], [])
                order.append(r)
            groups[r][1].append(d)
    # order by smallest node (gts first in index order, as the Rust union-find root)
    return [groups[r] for r in sorted(order, key=lambda r: _key(groups[r]))]


def _key(group):
    gts, dets = group
    return (0, gts[0]) if gts else (1, dets[0])


def iou_points(a, b):
    """RaTrack's `iou_points`: every (GT point, track point) pair that coincides counts,
    duplicates included (points are indices here, so coinciding means equal)."""
    common = 0
    for x in a:
        for y in b:
            if x == y:
                common += 1
    try:
        return common / (len(a) + len(b) - common)
    except ZeroDivisionError:
        return 0.0


class Seq:
    """One sequence at one validity threshold."""

    def __init__(self, name, frames, min_points, filter_preds, pairs=False):
        self.name = name
        self.frames = []  # (gt list, det list, {(g, d): iou})
        self.gt_traj = []
        self.det_track = []
        traj_of, track_of = {}, {}
        self.traj_objs = []
        self.track_confs = []
        for gts, dets in frames:
            fg, fd = [], []
            for gid, _, pts in gts:
                pts = list(pts) if pairs else frozenset(pts)
                if len(pts) >= min_points and len(pts) > 0:
                    if gid not in traj_of:
                        traj_of[gid] = len(self.traj_objs)
                        self.traj_objs.append([])
                    t = traj_of[gid]
                    self.traj_objs[t].append(len(self.gt_traj))
                    fg.append((len(self.gt_traj), pts))
                    self.gt_traj.append(t)
            for tid, conf, pts in dets:
                pts = list(pts) if pairs else frozenset(pts)
                if (not filter_preds or len(pts) >= min_points) and len(pts) > 0:
                    if tid not in track_of:
                        track_of[tid] = len(self.track_confs)
                        self.track_confs.append([])
                    t = track_of[tid]
                    self.track_confs[t].append(conf)
                    fd.append((len(self.det_track), pts))
                    self.det_track.append(t)
            ious = {}
            for g, gp in fg:
                for d, dp in fd:
                    if pairs:
                        v = iou_points(gp, dp)
                        if v > 0:
                            ious[(g, d)] = v
                        continue
                    inter = len(gp & dp)
                    if inter:
                        ious[(g, d)] = inter / (len(gp) + len(dp) - inter)
            self.frames.append(([g for g, _ in fg], [d for d, _ in fd], ious))
        self.track_count = [len(c) for c in self.track_confs]
        self.track_mean = []
        for c in self.track_confs:
            s = 0.0
            for x in c:
                s += x
            self.track_mean.append(s / len(c))

    def gate(self, thr):
        comps = []
        for gts, dets, ious in self.frames:
            edges = [k for k, v in ious.items() if v >= thr]
            for cg, cd in components(gts, dets, edges):
                comps.append((cg, cd, ious))
        return comps


def prepare(gt, pred, cfg, min_points):
    seqs = []
    for name in sorted(gt):
        gframes = gt[name]
        pframes = pred.get(name, {})
        if cfg["per_side"]:
            # The original drops the first files of each directory, then pairs by frame.
            gk = set(sorted(gframes)[cfg["skip"]:])
            pk = set(sorted(pframes)[cfg["skip"]:])
            ids = sorted(gk | pk)
            frames = [(gframes.get(f, []) if f in gk else [], pframes.get(f, []) if f in pk else [])
                      for f in ids]
        else:
            ids = sorted(set(gframes) | set(pframes))[cfg["skip"]:]
            frames = [(gframes.get(f, []), pframes.get(f, [])) for f in ids]
        seqs.append(Seq(name, frames, min_points, cfg["filter_preds"], cfg["pairs"]))
    return seqs


def new_counts():
    return dict(n_gt=0, tp=0, fp=0, fn=0, ids=0, frag=0, sum_iou=0.0, mt=0, pt=0, ml=0,
                n_traj=0)


def run_pass(seqs, gated, thr, active, scores, ever, tp_scores):
    tot = new_counts()
    for si, s in enumerate(seqs):
        act = active[si]
        gm = [None] * len(s.gt_traj)
        dm = [False] * len(s.det_track)
        tp, sum_iou = 0, 0.0
        for cg, cd, ious in gated[si]:
            ad = [d for d in cd if act[s.det_track[d]]]
            if not ad:
                continue
            big = min(len(cg), len(ad)) + 1.0
            mat = [[ious.get((g, d), 0.0) for d in ad] for g in cg]
            cost = [[(1.0 - x) if x >= thr else big for x in row] for row in mat]
            for r, c in hungarian(cost):
                if mat[r][c] >= thr:
                    t = s.det_track[ad[c]]
                    gm[cg[r]] = t
                    dm[ad[c]] = True
                    tp += 1
                    sum_iou += mat[r][c]
                    if tp_scores is not None:
                        tp_scores.append(scores[si][t])
        n_pred = sum(n for n, a in zip(s.track_count, act) if a)
        if ever is None:
            fp = n_pred - tp
        else:
            fp = 0
            e = ever[si]
            for d, t in enumerate(s.det_track):
                if act[t] and not dm[d] and e[d]:
                    fp += 1
                e[d] = e[d] or dm[d]
        tot["n_gt"] += len(s.gt_traj)
        tot["tp"] += tp
        tot["fp"] += fp
        tot["fn"] += len(s.gt_traj) - tp
        tot["sum_iou"] += sum_iou
        # KITTI / AB3DMOT trajectory rules
        for objs in s.traj_objs:
            tot["n_traj"] += 1
            g = [gm[o] for o in objs]
            if all(x is None for x in g):
                tot["ml"] += 1
                continue
            if cfg_rules[0] == "clear":
                # py-motmetrics: switch against the last partner however long ago; FRAG = runs - 1
                partner, runs, tracked, prev = None, 0, 0, None
                for x in g:
                    if x is not None:
                        if partner is not None and partner != x:
                            tot["ids"] += 1
                        if prev is None:
                            runs += 1
                        partner = x
                        tracked += 1
                    prev = x
                tot["frag"] += max(0, runs - 1)
                classify(tot, tracked, len(g))
                continue
            last = g[0]
            tracked = 1 if g[0] is not None else 0
            n = len(g)
            for f in range(1, n):
                if last != g[f] and last is not None and g[f] is not None and g[f - 1] is not None:
                    tot["ids"] += 1
                if (f < n - 1 and g[f - 1] != g[f] and last is not None and g[f] is not None
                        and g[f + 1] is not None):
                    tot["frag"] += 1
                if g[f] is not None:
                    tracked += 1
                    last = g[f]
            if n > 1 and g[n - 2] != g[n - 1] and last is not None and g[n - 1] is not None:
                tot["frag"] += 1
            classify(tot, tracked, n)
    return tot


def classify(tot, tracked, n):
    ratio = tracked / n
    if ratio > MT_RATIO:
        tot["mt"] += 1
    elif ratio < ML_RATIO:
        tot["ml"] += 1
    else:
        tot["pt"] += 1


def get_thresholds(scores, n_gt):
    scores = sorted(scores, reverse=True)
    current = 0.0
    out = []
    for i, s in enumerate(scores):
        lo = (i + 1) / float(n_gt)
        hi = (i + 2) / float(n_gt) if i < len(scores) - 1 else lo
        if (hi - current) < (current - lo) and i < len(scores) - 1:
            continue
        out.append((s, current))
        current += 1.0 / L
    return out[1:]


def mota(c):
    return None if c["n_gt"] == 0 else 1.0 - (c["fn"] + c["fp"] + c["ids"]) / c["n_gt"]


def moda(c):
    return None if c["n_gt"] == 0 else 1.0 - (c["fn"] + c["fp"]) / c["n_gt"]


def motp(c):
    # Undefined without TPs (None); AMOTP counts such a sweep point as 0 (AB3DMOT).
    return c["sum_iou"] / c["tp"] if c["tp"] else None


def prf(c):
    # An undefined value (0 in the denominator) is None, never 0.
    p = c["tp"] / (c["tp"] + c["fp"]) if c["tp"] + c["fp"] else None
    r = c["tp"] / (c["tp"] + c["fn"]) if c["tp"] + c["fn"] else None
    if p is None or r is None:
        f1 = None
    else:
        f1 = 0.0 if p + r == 0 else 2 * p * r / (p + r)
    return p, r, f1


def frac(c, k):
    return c[k] / c["n_traj"] if c["n_traj"] else None


def reaverage(scores, seqs):
    for sc, s in zip(scores, seqs):
        for t, k in enumerate(s.track_count):
            acc = 0.0
            for _ in range(k):
                acc += sc[t]
            sc[t] = acc / k


def active_at(scores, thr):
    return [[thr is None or m >= thr for m in sc] for sc in scores]


def procedure(seqs, cfg, thr):
    gated = [s.gate(thr) for s in seqs]
    scores = [list(s.track_mean) for s in seqs]
    ever = [[False] * len(s.det_track) for s in seqs] if cfg["ever_rule"] else None
    all_active = active_at(scores, None)
    tps = []
    c0 = run_pass(seqs, gated, thr, all_active, scores, ever, tps)
    rows = []
    s_sum = m_sum = p_sum = 0.0
    best_mota, best_thr = 0.0, None
    for t, r in (get_thresholds(tps, c0["n_gt"]) if c0["n_gt"] and tps else []):
        if cfg["reaverage"]:
            reaverage(scores, seqs)
        c = run_pass(seqs, gated, thr, active_at(scores, t), scores, ever, None)
        n = c["n_gt"]
        sm = 1.0 - ((c["fn"] + c["fp"] + c["ids"]) - (1.0 - r) * n) / (r * n)
        sm = min(1.0, max(0.0, sm))
        mo = mota(c)
        s_sum += sm
        m_sum += mo
        p_sum += motp(c) if c["tp"] else 0.0
        if mo > best_mota:
            best_mota, best_thr = mo, t
        p, rc, f1 = prf(c)
        rows.append({"threshold": t, "recall_target": r, "sMOTA": sm, "MOTA": mo,
                     "MODA": moda(c), "MOTP": motp(c), "MT": frac(c, "mt"), "PT": frac(c, "pt"), "ML": frac(c, "ml"),
                     "IDS": c["ids"], "FRAG": c["frag"], "TP": c["tp"], "FP": c["fp"],
                     "FN": c["fn"], "precision": p, "recall": rc, "F1": f1})
    if cfg["reaverage"] and best_thr is not None:
        reaverage(scores, seqs)
    best_active = active_at(scores, best_thr)
    cb = run_pass(seqs, gated, thr, best_active, scores, ever, None)
    summ = (s_sum / L, m_sum / L, p_sum / L, len(rows))
    return rows, summ, c0, cb, best_thr, all_active, best_active


def hota_seq(s, act):
    na = len(ALPHAS)
    res = {"tp": [0.0] * na, "fn": [0.0] * na, "fp": [0.0] * na, "assa": [0.0] * na}
    on = [act[t] for t in s.det_track]
    n_gt = len(s.gt_traj)
    n_trk = sum(on)
    if n_trk == 0:
        res["fn"] = [float(n_gt)] * na
        return res
    if n_gt == 0:
        res["fp"] = [float(n_trk)] * na
        return res
    gt_count = [len(o) for o in s.traj_objs]
    trk_count = [c if a else 0 for c, a in zip(s.track_count, act)]
    pot = {}
    for gts, dets, ious in s.frames:
        rows, cols = {}, {}
        for (g, d), v in ious.items():
            if on[d]:
                rows[g] = rows.get(g, 0.0) + v
                cols[d] = cols.get(d, 0.0) + v
        for (g, d), v in ious.items():
            if on[d]:
                den = cols[d] + rows[g] - v
                if den > EPS:
                    k = (s.gt_traj[g], s.det_track[d])
                    pot[k] = pot.get(k, 0.0) + v / den

    def align(gt, trk):
        pm = pot.get((gt, trk), 0.0)
        den = gt_count[gt] + trk_count[trk] - pm
        return pm / den if den > 0 else 0.0

    matches = {}
    for gts, dets, ious in s.frames:
        ad = [d for d in dets if on[d]]
        if not gts:
            res["fp"] = [x + len(ad) for x in res["fp"]]
            continue
        if not ad:
            res["fn"] = [x + len(gts) for x in res["fn"]]
            continue
        edges = [k for k in ious if on[k[1]]]
        nm = [0] * na
        for cg, cd in components(gts, ad, edges):
            sim = [[ious.get((g, d), 0.0) for d in cd] for g in cg]
            score = [[-align(s.gt_traj[g], s.det_track[d]) * sim[i][j]
                      for j, d in enumerate(cd)] for i, g in enumerate(cg)]
            for i, j in hungarian(score):
                v = sim[i][j]
                k = (s.gt_traj[cg[i]], s.det_track[cd[j]])
                for a, al in enumerate(ALPHAS):
                    if v >= al - EPS:
                        nm[a] += 1
                        matches.setdefault(k, [0] * na)[a] += 1
        for a in range(na):
            res["tp"][a] += nm[a]
            res["fn"][a] += len(gts) - nm[a]
            res["fp"][a] += len(ad) - nm[a]
    for a in range(na):
        tot = 0.0
        for (g, t), mc in sorted(matches.items()):
            m = mc[a]
            if m:
                tot += m * (m / max(1.0, gt_count[g] + trk_count[t] - m))
        res["assa"][a] = tot / max(1.0, res["tp"][a])
    return res


def hota(seqs, active):
    parts = [hota_seq(s, a) for s, a in zip(seqs, active)]
    h = d = a_ = 0.0
    for i in range(len(ALPHAS)):
        tp = sum(p["tp"][i] for p in parts)
        fn = sum(p["fn"][i] for p in parts)
        fp = sum(p["fp"][i] for p in parts)
        assa = sum(p["assa"][i] * p["tp"][i] for p in parts) / max(1.0, tp)
        deta = tp / max(1.0, tp + fn + fp)
        h += math.sqrt(deta * assa)
        d += deta
        a_ += assa
    n = len(ALPHAS)
    return h / n, d / n, a_ / n


def block(c, summ, hh, best):
    p, r, f1 = prf(c)
    return {"sAMOTA": summ[0], "AMOTA": summ[1], "AMOTP": summ[2], "MOTA": mota(c),
            "MODA": moda(c), "MOTP": motp(c), "MT": frac(c, "mt"), "PT": frac(c, "pt"),
            "ML": frac(c, "ml"), "IDS": c["ids"], "FRAG": c["frag"], "TP": c["tp"],
            "FP": c["fp"], "FN": c["fn"], "precision": p, "recall": r, "F1": f1,
            "HOTA": hh[0], "DetA": hh[1], "AssA": hh[2], "best_threshold": best,
            "num_sweep_points": summ[3]}


def evaluate(seqs, cfg, thr, per_clip=True):
    rows, summ, c0, cb, best, all_act, best_act = procedure(seqs, cfg, thr)
    out = {"combined": block(cb, summ, hota(seqs, best_act), best),
           "all_tracks": block(c0, summ, hota(seqs, all_act), None)}
    if per_clip:
        out["per_clip"] = {}
        for s in seqs:
            r1, sm1, _, cb1, b1, _, ba1 = procedure([s], cfg, thr)
            out["per_clip"][s.name] = block(cb1, sm1, hota([s], ba1), b1)
        out["sweep"] = rows
    return out


def parse_range(spec):
    parts = [float(x) for x in spec.split(":")]
    a, b = parts[0], parts[1]
    step = parts[2] if len(parts) > 2 else 1.0
    n = int(math.floor((b - a) / step + 1e-9)) + 1
    return [round((a + i * step) * 1e12) / 1e12 for i in range(n)]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--gt", required=True)
    ap.add_argument("--pred", required=True)
    ap.add_argument("--protocol", default="standard", choices=["standard", "ratrack2024"])
    ap.add_argument("--min-points", type=int, default=5)
    ap.add_argument("--iou", type=float, default=0.25)
    ap.add_argument("--id-rules", default="kitti", choices=["kitti", "clear"])
    ap.add_argument("--grid-min-points")
    ap.add_argument("--grid-iou")
    ap.add_argument("--time", action="store_true", help="print the evaluation time on stderr")
    a = ap.parse_args()
    rr = a.protocol == "ratrack2024"
    cfg_rules[0] = a.id_rules
    cfg = {"skip": 2 if rr else 0, "per_side": rr, "pairs": rr, "filter_preds": not rr,
           "ever_rule": rr, "reaverage": rr}
    gt = read_jsonl(a.gt, "gt")
    pred = read_jsonl(a.pred, "pred")
    t0 = time.perf_counter()
    if a.grid_min_points or a.grid_iou:
        mps = [int(x) for x in parse_range(a.grid_min_points)] if a.grid_min_points else [a.min_points]
        ious = parse_range(a.grid_iou) if a.grid_iou else [a.iou]
        grid = []
        for mp in mps:
            seqs = prepare(gt, pred, cfg, mp)
            for thr in ious:
                r = evaluate(seqs, cfg, thr, per_clip=False)
                grid.append({"min_points": mp, "iou_threshold": thr, "combined": r["combined"],
                             "all_tracks": r["all_tracks"]})
        out = {"grid": grid}
    else:
        out = evaluate(prepare(gt, pred, cfg, a.min_points), cfg, a.iou)
    if a.time:
        print(f"eval_reference: {time.perf_counter() - t0:.3f} s", file=sys.stderr)
    json.dump(out, sys.stdout, sort_keys=False)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
