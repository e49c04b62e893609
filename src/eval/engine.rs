//! The evaluation engine: preparation (validity filter, IoU pairs, gating), the per-pass
//! CLEAR/KITTI counts, the AB3DMOT confidence sweep and the summary blocks.
//!
//! Speed: a sweep re-evaluates the same frames dozens of times with whole tracks removed. The
//! point IoUs depend only on the validity threshold and are computed once per threshold; the
//! gated match graph of every frame is split once per IoU threshold into its connected
//! components. A component with one GT and one prediction (nearly all of them on radar data)
//! is matched iff its prediction's track survives the confidence cut, which is exactly what
//! the Hungarian method would return; larger components are re-solved per pass on the
//! surviving predictions. The result equals a per-frame Hungarian on the whole matrix.

use std::collections::{BTreeMap, HashMap};

use serde::Serialize;

use super::assign::match_most_then_iou;
use super::hota::{hota_for, HotaResult};
use super::ratrack2024::{pair_iou, sorted_multiset, PointMatching};
use super::{
    intersection_len, point_set, EvalConfig, EvalError, FpRule, GroundTruth, IdRules, Predictions,
    ML_RATIO, MT_RATIO, RECALL_STEPS,
};

const NONE: u32 = u32::MAX;

// ---------------------------------------------------------------------------------------------
// Preparation

/// One frame after joining GT and predictions; validity not yet applied.
struct RawFrame {
    /// (gt id, number of distinct points)
    gt: Vec<(i64, usize)>,
    /// (track id, confidence, number of distinct points)
    det: Vec<(i64, f64, usize)>,
    /// (gt local, det local, IoU) for every pair with a common point.
    pairs: Vec<(u32, u32, f64)>,
}

struct RawSeq {
    name: String,
    frames: Vec<RawFrame>,
}

fn build_raw(gt: &GroundTruth, pred: &Predictions, cfg: &EvalConfig) -> Vec<RawSeq> {
    let empty_p = BTreeMap::new();
    let mut out = Vec::new();
    for (name, gframes) in &gt.sequences {
        let pframes = pred.sequences.get(name).unwrap_or(&empty_p);
        let mut frame_ids: Vec<u32> = gframes.keys().chain(pframes.keys()).copied().collect();
        frame_ids.sort_unstable();
        frame_ids.dedup();
        // The first kept frame of each side (ratrack2024 skips each side's first files).
        let (g_from, p_from) = if cfg.skip_per_side {
            let n = cfg.skip_first_frames;
            let g = gframes.keys().nth(n).copied().unwrap_or(u32::MAX);
            let p = pframes.keys().nth(n).copied().unwrap_or(u32::MAX);
            frame_ids.retain(|f| {
                (*f >= g && gframes.contains_key(f)) || (*f >= p && pframes.contains_key(f))
            });
            (g, p)
        } else {
            frame_ids.drain(..cfg.skip_first_frames.min(frame_ids.len()));
            (0, 0)
        };
        let points = |p: &[u32]| match cfg.point_matching {
            PointMatching::IndexSets => point_set(p),
            PointMatching::CoordinatePairs => sorted_multiset(p),
        };
        let mut frames = Vec::with_capacity(frame_ids.len());
        for &f in &frame_ids {
            let g: Vec<(i64, Vec<u32>)> = gframes
                .get(&f)
                .filter(|_| f >= g_from)
                .map(|v| v.iter().map(|o| (o.id, points(&o.points))).collect())
                .unwrap_or_default();
            let d: Vec<(i64, f64, Vec<u32>)> = pframes
                .get(&f)
                .filter(|_| f >= p_from)
                .map(|v| {
                    v.iter()
                        .map(|o| (o.track_id, o.confidence, points(&o.points)))
                        .collect()
                })
                .unwrap_or_default();
            let mut pairs = Vec::new();
            for (gi, (_, gp)) in g.iter().enumerate() {
                for (di, (_, _, dp)) in d.iter().enumerate() {
                    let iou = match cfg.point_matching {
                        PointMatching::IndexSets => {
                            let inter = intersection_len(gp, dp);
                            let union = gp.len() + dp.len() - inter;
                            (inter > 0).then(|| inter as f64 / union as f64)
                        }
                        PointMatching::CoordinatePairs => pair_iou(gp, dp),
                    };
                    if let Some(iou) = iou {
                        pairs.push((gi as u32, di as u32, iou));
                    }
                }
            }
            frames.push(RawFrame {
                gt: g.iter().map(|(id, p)| (*id, p.len())).collect(),
                det: d.iter().map(|(id, c, p)| (*id, *c, p.len())).collect(),
                pairs,
            });
        }
        out.push(RawSeq {
            name: name.clone(),
            frames,
        });
    }
    out
}

/// One frame after the validity filter; indices are sequence-global.
pub(crate) struct PFrame {
    pub gt0: u32,
    pub ngt: u32,
    pub det0: u32,
    pub ndet: u32,
    /// (gt, det, IoU > 0) with sequence-global indices.
    pub pairs: Vec<(u32, u32, f64)>,
    /// For each pair, the dense index of its (trajectory, track) combination.
    pub pair_keys: Vec<u32>,
}

/// A sequence ready for evaluation at one validity threshold.
pub(crate) struct PSeq {
    pub name: String,
    /// GT object → trajectory.
    pub gt_traj: Vec<u32>,
    /// Trajectory → its GT objects in frame order.
    pub traj_objs: Vec<Vec<u32>>,
    /// Detection → track.
    pub det_track: Vec<u32>,
    /// Track → number of (valid) detections.
    pub track_count: Vec<u32>,
    /// Track → mean confidence of its valid detections, summed in frame order (§13).
    pub track_mean: Vec<f64>,
    pub frames: Vec<PFrame>,
    /// Dense (trajectory, track) combinations that share a point somewhere: key → trajectory.
    pub key_traj: Vec<u32>,
    /// key → track.
    pub key_track: Vec<u32>,
}

impl PSeq {
    fn build(raw: &RawSeq, min_points: usize, filter_predictions: bool) -> PSeq {
        let mut traj_of: HashMap<i64, u32> = HashMap::new();
        let mut track_of: HashMap<i64, u32> = HashMap::new();
        let mut gt_traj = Vec::new();
        let mut traj_objs: Vec<Vec<u32>> = Vec::new();
        let mut det_track = Vec::new();
        let mut track_count: Vec<u32> = Vec::new();
        let mut track_sum: Vec<f64> = Vec::new();
        let mut frames = Vec::with_capacity(raw.frames.len());
        let mut gmap: Vec<u32> = Vec::new();
        let mut key_of: HashMap<(u32, u32), u32> = HashMap::new();
        let (mut key_traj, mut key_track) = (Vec::new(), Vec::new());
        let mut dmap: Vec<u32> = Vec::new();
        for f in &raw.frames {
            let gt0 = gt_traj.len() as u32;
            let det0 = det_track.len() as u32;
            gmap.clear();
            for &(id, n) in &f.gt {
                if n >= min_points && n > 0 {
                    let next = traj_objs.len() as u32;
                    let t = *traj_of.entry(id).or_insert(next);
                    if t == next {
                        traj_objs.push(Vec::new());
                    }
                    traj_objs[t as usize].push(gt_traj.len() as u32);
                    gmap.push(gt_traj.len() as u32);
                    gt_traj.push(t);
                } else {
                    gmap.push(NONE);
                }
            }
            dmap.clear();
            for &(id, conf, n) in &f.det {
                if (!filter_predictions || n >= min_points) && n > 0 {
                    let next = track_count.len() as u32;
                    let t = *track_of.entry(id).or_insert(next);
                    if t == next {
                        track_count.push(0);
                        track_sum.push(0.0);
                    }
                    track_count[t as usize] += 1;
                    track_sum[t as usize] += conf;
                    dmap.push(det_track.len() as u32);
                    det_track.push(t);
                } else {
                    dmap.push(NONE);
                }
            }
            let pairs: Vec<(u32, u32, f64)> = f
                .pairs
                .iter()
                .filter_map(|&(g, d, iou)| {
                    let (g, d) = (gmap[g as usize], dmap[d as usize]);
                    (g != NONE && d != NONE).then_some((g, d, iou))
                })
                .collect();
            let pair_keys = pairs
                .iter()
                .map(|&(g, d, _)| {
                    let k = (gt_traj[g as usize], det_track[d as usize]);
                    let next = key_traj.len() as u32;
                    let id = *key_of.entry(k).or_insert(next);
                    if id == next {
                        key_traj.push(k.0);
                        key_track.push(k.1);
                    }
                    id
                })
                .collect();
            frames.push(PFrame {
                gt0,
                ngt: gt_traj.len() as u32 - gt0,
                det0,
                ndet: det_track.len() as u32 - det0,
                pairs,
                pair_keys,
            });
        }
        let track_mean = track_sum
            .iter()
            .zip(&track_count)
            .map(|(s, &c)| s / c as f64)
            .collect();
        PSeq {
            name: raw.name.clone(),
            gt_traj,
            traj_objs,
            det_track,
            track_count,
            track_mean,
            frames,
            key_traj,
            key_track,
        }
    }

    pub fn n_gt(&self) -> usize {
        self.gt_traj.len()
    }
    pub fn n_det(&self) -> usize {
        self.det_track.len()
    }
}

/// A connected component (more than one GT or prediction) of a frame's gated match graph.
struct Comp {
    /// Index of the frame in its sequence.
    frame: u32,
    gts: Vec<u32>,
    dets: Vec<u32>,
    /// `gts × dets` row-major, 0 where the pair shares no point.
    iou: Vec<f64>,
}

/// A sequence gated at one IoU threshold.
struct GSeq<'a> {
    p: &'a PSeq,
    thr: f64,
    /// Isolated allowed pairs (gt, det, IoU).
    singles: Vec<(u32, u32, f64)>,
    comps: Vec<Comp>,
}

impl<'a> GSeq<'a> {
    fn build(p: &'a PSeq, thr: f64) -> GSeq<'a> {
        let mut singles = Vec::new();
        let mut comps = Vec::new();
        let mut gdeg: Vec<u32> = Vec::new();
        let mut ddeg: Vec<u32> = Vec::new();
        let mut parent: Vec<usize> = Vec::new();
        for (fi, f) in p.frames.iter().enumerate() {
            let edges: Vec<(u32, u32, f64)> = f
                .pairs
                .iter()
                .copied()
                .filter(|&(_, _, iou)| iou >= thr)
                .collect();
            if edges.is_empty() {
                continue;
            }
            let (ng, nd) = (f.ngt as usize, f.ndet as usize);
            gdeg.clear();
            gdeg.resize(ng, 0);
            ddeg.clear();
            ddeg.resize(nd, 0);
            for &(g, d, _) in &edges {
                gdeg[(g - f.gt0) as usize] += 1;
                ddeg[(d - f.det0) as usize] += 1;
            }
            parent.clear();
            parent.extend(0..ng + nd);
            let mut in_comp = vec![false; ng + nd];
            for &(g, d, iou) in &edges {
                let (gl, dl) = ((g - f.gt0) as usize, (d - f.det0) as usize);
                if gdeg[gl] == 1 && ddeg[dl] == 1 {
                    singles.push((g, d, iou));
                } else {
                    in_comp[gl] = true;
                    in_comp[ng + dl] = true;
                    let (a, b) = (find(&mut parent, gl), find(&mut parent, ng + dl));
                    if a != b {
                        parent[a.max(b)] = a.min(b);
                    }
                }
            }
            // Group component nodes by root, in index order (deterministic).
            let mut groups: BTreeMap<usize, (Vec<u32>, Vec<u32>)> = BTreeMap::new();
            for (node, _) in in_comp.iter().enumerate().filter(|(_, &c)| c) {
                let r = find(&mut parent, node);
                let e = groups.entry(r).or_default();
                if node < ng {
                    e.0.push(f.gt0 + node as u32);
                } else {
                    e.1.push(f.det0 + (node - ng) as u32);
                }
            }
            for (_, (gts, dets)) in groups {
                let mut iou = vec![0.0; gts.len() * dets.len()];
                for &(g, d, v) in &f.pairs {
                    if let (Some(r), Some(c)) = (
                        gts.iter().position(|&x| x == g),
                        dets.iter().position(|&x| x == d),
                    ) {
                        iou[r * dets.len() + c] = v;
                    }
                }
                comps.push(Comp {
                    frame: fi as u32,
                    gts,
                    dets,
                    iou,
                });
            }
        }
        GSeq {
            p,
            thr,
            singles,
            comps,
        }
    }
}

fn find(parent: &mut [usize], mut x: usize) -> usize {
    while parent[x] != x {
        parent[x] = parent[parent[x]];
        x = parent[x];
    }
    x
}

// ---------------------------------------------------------------------------------------------
// One pass

/// Raw counts of one pass (one confidence threshold).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Counts {
    /// Valid GT objects considered: N = TP + FN.
    pub n_gt: u64,
    pub tp: u64,
    pub fp: u64,
    pub fn_: u64,
    pub ids: u64,
    pub frag: u64,
    /// Σ IoU over TPs.
    pub sum_iou: f64,
    pub mt: u64,
    pub pt: u64,
    pub ml: u64,
    /// GT trajectories (GT ids with at least one valid object).
    pub n_traj: u64,
    /// Kept (valid, above threshold) predicted objects.
    pub n_pred: u64,
}

impl Counts {
    fn add(&mut self, o: &Counts) {
        self.n_gt += o.n_gt;
        self.tp += o.tp;
        self.fp += o.fp;
        self.fn_ += o.fn_;
        self.ids += o.ids;
        self.frag += o.frag;
        self.sum_iou += o.sum_iou;
        self.mt += o.mt;
        self.pt += o.pt;
        self.ml += o.ml;
        self.n_traj += o.n_traj;
        self.n_pred += o.n_pred;
    }
    pub fn mota(&self) -> Option<f64> {
        (self.n_gt > 0).then(|| 1.0 - (self.fn_ + self.fp + self.ids) as f64 / self.n_gt as f64)
    }
    pub fn moda(&self) -> Option<f64> {
        (self.n_gt > 0).then(|| 1.0 - (self.fn_ + self.fp) as f64 / self.n_gt as f64)
    }
    /// Mean IoU of the TPs; 0 when TP = 0 (§4).
    pub fn motp(&self) -> f64 {
        if self.tp == 0 {
            0.0
        } else {
            self.sum_iou / self.tp as f64
        }
    }
    /// (precision, recall): both 0 if either denominator is 0 (AB3DMOT, §4).
    pub fn precision_recall(&self) -> (f64, f64) {
        if self.tp + self.fp == 0 || self.tp + self.fn_ == 0 {
            (0.0, 0.0)
        } else {
            (
                self.tp as f64 / (self.tp + self.fp) as f64,
                self.tp as f64 / (self.tp + self.fn_) as f64,
            )
        }
    }
    pub fn f1(&self) -> f64 {
        let (p, r) = self.precision_recall();
        if p + r == 0.0 {
            0.0
        } else {
            2.0 * p * r / (p + r)
        }
    }
    /// Recall-scaled, clipped MOTA at nominal recall `r` (§8.3); `None` when N = 0.
    pub fn smota(&self, r: f64) -> Option<f64> {
        (self.n_gt > 0).then(|| {
            let n = self.n_gt as f64;
            let v = 1.0 - ((self.fn_ + self.fp + self.ids) as f64 - (1.0 - r) * n) / (r * n);
            v.clamp(0.0, 1.0)
        })
    }
    fn ratio(&self, x: u64) -> f64 {
        if self.n_traj == 0 {
            0.0
        } else {
            x as f64 / self.n_traj as f64
        }
    }
}

/// Per-sequence scratch and the ratrack2024 `valid` flags that survive between passes.
struct PassState {
    gt_match: Vec<Vec<u32>>,
    det_matched: Vec<Vec<bool>>,
    /// `Some` under [`FpRule::MatchedInEarlierPass`].
    ever_matched: Option<Vec<Vec<bool>>>,
    /// Per sequence, per component: the surviving-prediction mask of the last solve and its
    /// matches (gt, det, IoU).
    comp_cache: Vec<Vec<CompSolution>>,
    id_rules: IdRules,
}

type CompSolution = (Vec<bool>, Vec<(u32, u32, f64)>);

impl PassState {
    fn new(gseqs: &[GSeq<'_>], fp_rule: FpRule, id_rules: IdRules) -> Self {
        let track_dets = fp_rule == FpRule::MatchedInEarlierPass;
        PassState {
            id_rules,
            gt_match: gseqs.iter().map(|g| vec![NONE; g.p.n_gt()]).collect(),
            det_matched: gseqs
                .iter()
                .map(|g| {
                    if track_dets {
                        vec![false; g.p.n_det()]
                    } else {
                        Vec::new()
                    }
                })
                .collect(),
            ever_matched: track_dets
                .then(|| gseqs.iter().map(|g| vec![false; g.p.n_det()]).collect()),
            comp_cache: gseqs
                .iter()
                .map(|g| vec![(Vec::new(), Vec::new()); g.comps.len()])
                .collect(),
        }
    }
}

/// Evaluate every sequence with the tracks in `active` kept. `tp_scores`, when given,
/// receives the score (`scores`) of every TP's track (the input of the threshold walk).
fn run_pass(
    gseqs: &[GSeq<'_>],
    active: &[Vec<bool>],
    scores: &[Vec<f64>],
    st: &mut PassState,
    mut tp_scores: Option<&mut Vec<f64>>,
) -> Counts {
    let mut total = Counts::default();
    let id_rules = st.id_rules;
    let mut sub_iou: Vec<f64> = Vec::new();
    let mut sub_dets: Vec<u32> = Vec::new();
    let mut sub_mask: Vec<bool> = Vec::new();
    for (si, g) in gseqs.iter().enumerate() {
        let p = g.p;
        let act = &active[si];
        let gm = &mut st.gt_match[si];
        gm.iter_mut().for_each(|x| *x = NONE);
        let track_dets = st.ever_matched.is_some();
        let dm = &mut st.det_matched[si];
        if track_dets {
            dm.iter_mut().for_each(|x| *x = false);
        }
        let mut c = Counts {
            n_gt: p.n_gt() as u64,
            ..Counts::default()
        };
        for &(gi, di, iou) in &g.singles {
            let t = p.det_track[di as usize];
            if act[t as usize] {
                gm[gi as usize] = t;
                c.tp += 1;
                c.sum_iou += iou;
                if track_dets {
                    dm[di as usize] = true;
                }
                if let Some(s) = tp_scores.as_deref_mut() {
                    s.push(scores[si][t as usize]);
                }
            }
        }
        // Components: re-solved only when the set of their surviving predictions changes
        // (the sweep removes tracks in order, so that happens rarely).
        let cache = &mut st.comp_cache[si];
        for (ci, comp) in g.comps.iter().enumerate() {
            sub_mask.clear();
            sub_mask.extend(
                comp.dets
                    .iter()
                    .map(|&d| act[p.det_track[d as usize] as usize]),
            );
            let (mask, result) = &mut cache[ci];
            if *mask != sub_mask {
                mask.clone_from(&sub_mask);
                result.clear();
                sub_dets.clear();
                sub_dets.extend((0..comp.dets.len() as u32).filter(|&c| sub_mask[c as usize]));
                if !sub_dets.is_empty() {
                    let (nr, nc) = (comp.gts.len(), sub_dets.len());
                    sub_iou.clear();
                    for r in 0..nr {
                        for &cc in &sub_dets {
                            sub_iou.push(comp.iou[r * comp.dets.len() + cc as usize]);
                        }
                    }
                    let thr = g.thr;
                    for (r, cc) in match_most_then_iou(&sub_iou, nr, nc, |x| x >= thr) {
                        result.push((
                            comp.gts[r],
                            comp.dets[sub_dets[cc] as usize],
                            sub_iou[r * nc + cc],
                        ));
                    }
                }
            }
            for &(gi, di, iou) in result.iter() {
                let t = p.det_track[di as usize];
                gm[gi as usize] = t;
                c.tp += 1;
                c.sum_iou += iou;
                if track_dets {
                    dm[di as usize] = true;
                }
                if let Some(s) = tp_scores.as_deref_mut() {
                    s.push(scores[si][t as usize]);
                }
            }
        }
        c.fn_ = c.n_gt - c.tp;
        c.n_pred = p
            .track_count
            .iter()
            .zip(act)
            .filter(|(_, &a)| a)
            .map(|(&n, _)| n as u64)
            .sum();
        c.fp = match st.ever_matched.as_mut() {
            None => c.n_pred - c.tp,
            Some(ever) => {
                let ever = &mut ever[si];
                let mut fp = 0;
                for (d, &t) in p.det_track.iter().enumerate() {
                    if act[t as usize] && !dm[d] && ever[d] {
                        fp += 1;
                    }
                    ever[d] |= dm[d];
                }
                fp
            }
        };
        trajectory_counts(&p.traj_objs, gm, id_rules, &mut c);
        total.add(&c);
    }
    total
}

/// IDS, FRAG and MT/PT/ML with the KITTI/AB3DMOT trajectory rules (metrics.md §5.1, §6),
/// quirks included: an id switch needs two consecutive matched entries (`[1, –, 2]` is no
/// IDS), and the last entry is a fragmentation whenever it is matched and differs from the one
/// before (`[–, 5]` is one FRAG).
fn trajectory_counts(traj_objs: &[Vec<u32>], gm: &[u32], rules: IdRules, c: &mut Counts) {
    for objs in traj_objs {
        c.n_traj += 1;
        let n = objs.len();
        let g = |i: usize| gm[objs[i] as usize];
        if (0..n).all(|i| g(i) == NONE) {
            c.ml += 1;
            continue;
        }
        if rules == IdRules::Clear {
            let (mut partner, mut runs, mut tracked, mut prev) = (NONE, 0u64, 0usize, NONE);
            for i in 0..n {
                let cur = g(i);
                if cur != NONE {
                    if partner != NONE && partner != cur {
                        c.ids += 1;
                    }
                    if prev == NONE {
                        runs += 1;
                    }
                    partner = cur;
                    tracked += 1;
                }
                prev = cur;
            }
            c.frag += runs.saturating_sub(1);
            classify(tracked, n, c);
            continue;
        }
        let mut last = g(0);
        let mut tracked = usize::from(g(0) != NONE);
        for f in 1..n {
            let (prev, cur) = (g(f - 1), g(f));
            if last != cur && last != NONE && cur != NONE && prev != NONE {
                c.ids += 1;
            }
            if f < n - 1 && prev != cur && last != NONE && cur != NONE && g(f + 1) != NONE {
                c.frag += 1;
            }
            if cur != NONE {
                tracked += 1;
                last = cur;
            }
        }
        if n > 1 && g(n - 2) != g(n - 1) && last != NONE && g(n - 1) != NONE {
            c.frag += 1;
        }
        classify(tracked, n, c);
    }
}

/// MT if tracked in more than 80 % of its frames, ML if less than 20 %, PT otherwise (§6).
fn classify(tracked: usize, n: usize, c: &mut Counts) {
    let ratio = tracked as f64 / n as f64;
    if ratio > MT_RATIO {
        c.mt += 1;
    } else if ratio < ML_RATIO {
        c.ml += 1;
    } else {
        c.pt += 1;
    }
}

// ---------------------------------------------------------------------------------------------
// The sweep

/// AB3DMOT `getThresholds` (metrics.md §8.2): returns (threshold, nominal recall) pairs, the
/// recall-0 pair dropped.
fn get_thresholds(mut scores: Vec<f64>, n_gt: u64) -> Vec<(f64, f64)> {
    if n_gt == 0 || scores.is_empty() {
        return Vec::new();
    }
    scores.sort_unstable_by(|a, b| b.total_cmp(a));
    let n = n_gt as f64;
    let step = 1.0 / RECALL_STEPS as f64;
    let last = scores.len() - 1;
    let mut current = 0.0f64;
    let mut out = Vec::new();
    for (i, &s) in scores.iter().enumerate() {
        let lo = (i + 1) as f64 / n;
        let hi = if i < last { (i + 2) as f64 / n } else { lo };
        if (hi - current) < (current - lo) && i < last {
            continue;
        }
        out.push((s, current));
        current += step;
    }
    out.remove(0);
    out
}

/// m ← (m + m + … + m)/k in floating point: the re-averaging quirk of metrics.md §8.6.
fn reaverage(scores: &mut [Vec<f64>], gseqs: &[GSeq<'_>]) {
    for (s, g) in scores.iter_mut().zip(gseqs) {
        for (m, &k) in s.iter_mut().zip(&g.p.track_count) {
            let mut acc = 0.0;
            for _ in 0..k {
                acc += *m;
            }
            *m = acc / k as f64;
        }
    }
}

fn active_at(scores: &[Vec<f64>], thr: Option<f64>) -> Vec<Vec<bool>> {
    scores
        .iter()
        .map(|s| s.iter().map(|&m| thr.is_none_or(|t| m >= t)).collect())
        .collect()
}

/// One row of the recall sweep.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SweepRow {
    /// Confidence threshold: tracks whose mean confidence is below it are removed.
    pub threshold: f64,
    /// The nominal recall label r of this point (k/40 by repeated addition).
    pub recall_target: f64,
    #[serde(rename = "sMOTA")]
    pub smota: f64,
    #[serde(rename = "MOTA")]
    pub mota: Option<f64>,
    #[serde(rename = "MODA")]
    pub moda: Option<f64>,
    #[serde(rename = "MOTP")]
    pub motp: f64,
    #[serde(rename = "MT")]
    pub mt: f64,
    #[serde(rename = "ML")]
    pub ml: f64,
    #[serde(rename = "IDS")]
    pub ids: u64,
    #[serde(rename = "FRAG")]
    pub frag: u64,
    #[serde(rename = "TP")]
    pub tp: u64,
    #[serde(rename = "FP")]
    pub fp: u64,
    #[serde(rename = "FN")]
    pub fn_: u64,
    pub precision: f64,
    /// Recall actually reached at this threshold.
    pub recall: f64,
    #[serde(rename = "F1")]
    pub f1: f64,
}

/// The metric block of the `--json` output (keys exactly as the issue lists them).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BlockMetrics {
    #[serde(rename = "sAMOTA")]
    pub samota: f64,
    #[serde(rename = "AMOTA")]
    pub amota: f64,
    #[serde(rename = "AMOTP")]
    pub amotp: f64,
    #[serde(rename = "MOTA")]
    pub mota: Option<f64>,
    #[serde(rename = "MODA")]
    pub moda: Option<f64>,
    #[serde(rename = "MOTP")]
    pub motp: f64,
    #[serde(rename = "MT")]
    pub mt: f64,
    #[serde(rename = "PT")]
    pub pt: f64,
    #[serde(rename = "ML")]
    pub ml: f64,
    #[serde(rename = "IDS")]
    pub ids: u64,
    #[serde(rename = "FRAG")]
    pub frag: u64,
    #[serde(rename = "TP")]
    pub tp: u64,
    #[serde(rename = "FP")]
    pub fp: u64,
    #[serde(rename = "FN")]
    pub fn_: u64,
    pub precision: f64,
    pub recall: f64,
    #[serde(rename = "F1")]
    pub f1: f64,
    #[serde(rename = "HOTA")]
    pub hota: f64,
    #[serde(rename = "DetA")]
    pub deta: f64,
    #[serde(rename = "AssA")]
    pub assa: f64,
    pub best_threshold: Option<f64>,
    pub num_sweep_points: usize,
}

impl BlockMetrics {
    fn new(
        c: &Counts,
        sweep: &SweepSummary,
        h: &HotaResult,
        best_threshold: Option<f64>,
    ) -> BlockMetrics {
        let (precision, recall) = c.precision_recall();
        BlockMetrics {
            samota: sweep.samota,
            amota: sweep.amota,
            amotp: sweep.amotp,
            mota: c.mota(),
            moda: c.moda(),
            motp: c.motp(),
            mt: c.ratio(c.mt),
            pt: c.ratio(c.pt),
            ml: c.ratio(c.ml),
            ids: c.ids,
            frag: c.frag,
            tp: c.tp,
            fp: c.fp,
            fn_: c.fn_,
            precision,
            recall,
            f1: c.f1(),
            hota: h.hota,
            deta: h.deta,
            assa: h.assa,
            best_threshold,
            num_sweep_points: sweep.num_points,
        }
    }
}

struct SweepSummary {
    samota: f64,
    amota: f64,
    amotp: f64,
    num_points: usize,
}

/// Everything the AB3DMOT procedure produces for one set of sequences.
struct Procedure {
    rows: Vec<SweepRow>,
    summary: SweepSummary,
    all_counts: Counts,
    best_counts: Counts,
    best_threshold: Option<f64>,
    all_active: Vec<Vec<bool>>,
    best_active: Vec<Vec<bool>>,
}

fn run_procedure(gseqs: &[GSeq<'_>], cfg: &EvalConfig) -> Procedure {
    let mut st = PassState::new(gseqs, cfg.fp_rule, cfg.id_rules);
    let mut scores: Vec<Vec<f64>> = gseqs.iter().map(|g| g.p.track_mean.clone()).collect();
    // Pass 0: every track.
    let all_active = active_at(&scores, None);
    let mut tp_scores = Vec::new();
    let all_counts = run_pass(gseqs, &all_active, &scores, &mut st, Some(&mut tp_scores));
    let thresholds = get_thresholds(tp_scores, all_counts.n_gt);
    let mut rows = Vec::with_capacity(thresholds.len());
    let (mut s_sum, mut m_sum, mut p_sum) = (0.0, 0.0, 0.0);
    let mut best_mota = 0.0;
    let mut best_threshold = None;
    for &(thr, r) in &thresholds {
        if cfg.reaverage_quirk {
            reaverage(&mut scores, gseqs);
        }
        let active = active_at(&scores, Some(thr));
        let c = run_pass(gseqs, &active, &scores, &mut st, None);
        // Rows exist only when TPs exist, hence N > 0.
        let smota = c.smota(r).unwrap_or(0.0);
        let mota = c.mota();
        s_sum += smota;
        m_sum += mota.unwrap_or(0.0);
        p_sum += c.motp();
        if let Some(m) = mota {
            if m > best_mota {
                best_mota = m;
                best_threshold = Some(thr);
            }
        }
        let (precision, recall) = c.precision_recall();
        rows.push(SweepRow {
            threshold: thr,
            recall_target: r,
            smota,
            mota,
            moda: c.moda(),
            motp: c.motp(),
            mt: c.ratio(c.mt),
            ml: c.ratio(c.ml),
            ids: c.ids,
            frag: c.frag,
            tp: c.tp,
            fp: c.fp,
            fn_: c.fn_,
            precision,
            recall,
            f1: c.f1(),
        });
    }
    // Best-threshold pass (all tracks if no sweep point has MOTA > 0).
    if cfg.reaverage_quirk && best_threshold.is_some() {
        reaverage(&mut scores, gseqs);
    }
    let best_active = active_at(&scores, best_threshold);
    let best_counts = run_pass(gseqs, &best_active, &scores, &mut st, None);
    let l = RECALL_STEPS as f64;
    Procedure {
        summary: SweepSummary {
            samota: s_sum / l,
            amota: m_sum / l,
            amotp: p_sum / l,
            num_points: rows.len(),
        },
        rows,
        all_counts,
        best_counts,
        best_threshold,
        all_active,
        best_active,
    }
}

/// (frames with a tied optimum, frames with a component too large to check), all tracks kept.
fn count_ties(gseqs: &[GSeq<'_>]) -> (usize, usize) {
    let (mut tied, mut unchecked) = (0, 0);
    for g in gseqs {
        let mut last_tied = None;
        let mut last_unchecked = None;
        for c in &g.comps {
            match optimum_is_unique(c, g.thr) {
                Some(true) => {}
                Some(false) => {
                    if last_tied != Some(c.frame) {
                        tied += 1;
                        last_tied = Some(c.frame);
                    }
                }
                None => {
                    if last_unchecked != Some(c.frame) {
                        unchecked += 1;
                        last_unchecked = Some(c.frame);
                    }
                }
            }
        }
    }
    (tied, unchecked)
}

/// Whether exactly one matching reaches the optimum (most pairs, then largest IoU sum) by
/// enumeration; `None` for components too large to enumerate.
fn optimum_is_unique(c: &Comp, thr: f64) -> Option<bool> {
    let (r, n) = (c.gts.len(), c.dets.len());
    if r > 6 || n > 6 {
        return None;
    }
    struct Best {
        count: usize,
        sum: f64,
        ways: usize,
    }
    fn rec(
        c: &Comp,
        thr: f64,
        row: usize,
        used: &mut [bool],
        count: usize,
        sum: f64,
        b: &mut Best,
    ) {
        let (r, n) = (c.gts.len(), c.dets.len());
        if row == r {
            if count > b.count || (count == b.count && sum > b.sum + 1e-12) {
                *b = Best {
                    count,
                    sum,
                    ways: 1,
                };
            } else if count == b.count && (sum - b.sum).abs() <= 1e-12 {
                b.ways += 1;
            }
            return;
        }
        rec(c, thr, row + 1, used, count, sum, b);
        for j in 0..n {
            let v = c.iou[row * n + j];
            if !used[j] && v >= thr {
                used[j] = true;
                rec(c, thr, row + 1, used, count + 1, sum + v, b);
                used[j] = false;
            }
        }
    }
    let mut b = Best {
        count: 0,
        sum: f64::NEG_INFINITY,
        ways: 0,
    };
    rec(c, thr, 0, &mut vec![false; n], 0, 0.0, &mut b);
    Some(b.ways == 1)
}

// ---------------------------------------------------------------------------------------------
// Public API

/// The full result of one run (one prediction set against the GT).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunResult {
    /// At the best-MOTA threshold, all sequences together.
    pub combined: BlockMetrics,
    /// With every track kept (no confidence threshold); sAMOTA/AMOTA/AMOTP and
    /// `num_sweep_points` are the sweep's (they do not depend on a threshold).
    pub all_tracks: BlockMetrics,
    /// Each sequence evaluated on its own (its own sweep and best threshold).
    pub per_clip: BTreeMap<String, BlockMetrics>,
    /// The combined recall sweep, one row per recall point.
    pub sweep: Vec<SweepRow>,
    #[serde(skip)]
    pub combined_counts: Counts,
    #[serde(skip)]
    pub all_counts: Counts,
    #[serde(skip)]
    pub per_clip_counts: BTreeMap<String, Counts>,
    /// Frames evaluated (after any protocol skip).
    #[serde(skip)]
    pub num_frames: usize,
    /// Frames whose optimal assignment (all tracks kept) is not unique, so that the result
    /// depends on the solver's tie-breaking (metrics.md §3.1, §13); `tie_unchecked` counts
    /// frames with a component too large to check by enumeration.
    #[serde(skip)]
    pub tied_frames: usize,
    #[serde(skip)]
    pub tie_unchecked_frames: usize,
}

fn evaluate_prepared(pseqs: &[PSeq], cfg: &EvalConfig, per_clip: bool) -> RunResult {
    let gseqs: Vec<GSeq<'_>> = pseqs
        .iter()
        .map(|p| GSeq::build(p, cfg.iou_threshold))
        .collect();
    let pr = run_procedure(&gseqs, cfg);
    let ties = if per_clip { count_ties(&gseqs) } else { (0, 0) };
    let prefs: Vec<&PSeq> = pseqs.iter().collect();
    let h_best = hota_for(&prefs, &pr.best_active);
    let h_all = hota_for(&prefs, &pr.all_active);
    let combined = BlockMetrics::new(&pr.best_counts, &pr.summary, &h_best, pr.best_threshold);
    let all_tracks = BlockMetrics::new(&pr.all_counts, &pr.summary, &h_all, None);
    let mut clips = BTreeMap::new();
    let mut clip_counts = BTreeMap::new();
    if per_clip {
        for (i, p) in pseqs.iter().enumerate() {
            let one = &gseqs[i..i + 1];
            let pc = run_procedure(one, cfg);
            let h = hota_for(&[p], &pc.best_active);
            clips.insert(
                p.name.clone(),
                BlockMetrics::new(&pc.best_counts, &pc.summary, &h, pc.best_threshold),
            );
            clip_counts.insert(p.name.clone(), pc.best_counts);
        }
    }
    RunResult {
        combined,
        all_tracks,
        per_clip: clips,
        sweep: pr.rows,
        combined_counts: pr.best_counts,
        all_counts: pr.all_counts,
        per_clip_counts: clip_counts,
        num_frames: pseqs.iter().map(|p| p.frames.len()).sum(),
        tied_frames: ties.0,
        tie_unchecked_frames: ties.1,
    }
}

/// Evaluate one prediction set against the GT with `cfg`. Sequences are the GT's; predictions
/// of sequences absent from the GT are ignored (the caller warns about them).
pub fn evaluate(
    gt: &GroundTruth,
    pred: &Predictions,
    cfg: &EvalConfig,
) -> Result<RunResult, EvalError> {
    cfg.validate()?;
    let raw = build_raw(gt, pred, cfg);
    let pseqs: Vec<PSeq> = raw
        .iter()
        .map(|r| PSeq::build(r, cfg.min_points, cfg.filter_predictions))
        .collect();
    Ok(evaluate_prepared(&pseqs, cfg, true))
}

/// One point of a parameter sweep: the combined metrics at (min_points, IoU threshold).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GridPoint {
    pub min_points: usize,
    pub iou_threshold: f64,
    pub combined: BlockMetrics,
    pub all_tracks: BlockMetrics,
}

/// Evaluate every combination of validity threshold and IoU threshold (combined metrics,
/// each with its own recall sweep). The IoU pairs are computed once per validity threshold.
pub fn sweep_grid(
    gt: &GroundTruth,
    pred: &Predictions,
    cfg: &EvalConfig,
    min_points: &[usize],
    ious: &[f64],
) -> Result<Vec<GridPoint>, EvalError> {
    for &t in ious {
        EvalConfig {
            iou_threshold: t,
            ..cfg.clone()
        }
        .validate()?;
    }
    let raw = build_raw(gt, pred, cfg);
    let mut out = Vec::with_capacity(min_points.len() * ious.len());
    for &m in min_points {
        let pseqs: Vec<PSeq> = raw
            .iter()
            .map(|r| PSeq::build(r, m, cfg.filter_predictions))
            .collect();
        for &t in ious {
            let c = EvalConfig {
                min_points: m,
                iou_threshold: t,
                ..cfg.clone()
            };
            let r = evaluate_prepared(&pseqs, &c, false);
            out.push(GridPoint {
                min_points: m,
                iou_threshold: t,
                combined: r.combined,
                all_tracks: r.all_tracks,
            });
        }
    }
    Ok(out)
}

/// Parse `a:b` (step 1) or `a:b:step` into the inclusive list of values. Values are rounded
/// to 12 decimals so that `0.05:0.95:0.05` gives exactly 0.15, not 0.15000000000000002.
pub fn parse_range(spec: &str) -> Result<Vec<f64>, String> {
    let parts: Vec<&str> = spec.split(':').collect();
    let num = |s: &str| -> Result<f64, String> {
        s.trim()
            .parse::<f64>()
            .map_err(|_| format!("'{s}' is not a number in range '{spec}'"))
    };
    let (a, b, step) = match parts.as_slice() {
        [a, b] => (num(a)?, num(b)?, 1.0),
        [a, b, s] => (num(a)?, num(b)?, num(s)?),
        _ => {
            return Err(format!(
                "range '{spec}' must be start:end or start:end:step"
            ))
        }
    };
    if !(a.is_finite() && b.is_finite() && step.is_finite() && step > 0.0 && b >= a) {
        return Err(format!(
            "range '{spec}' needs start <= end and a positive step"
        ));
    }
    let n = ((b - a) / step + 1e-9).floor() as usize + 1;
    if n > 10_000 {
        return Err(format!("range '{spec}' has more than 10000 values"));
    }
    Ok((0..n)
        .map(|i| ((a + i as f64 * step) * 1e12).round() / 1e12)
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thresholds_walk_small() {
        // N = 6, fully tracked with distinct scores: every rank but the last is emitted once
        // (labels lag the real recall, metrics.md §8.2).
        let scores = vec![0.9, 0.8, 0.7, 0.6, 0.5, 0.4];
        let t = get_thresholds(scores, 6);
        assert_eq!(t.len(), 5);
        assert_eq!(t[0], (0.8, 0.025));
        assert!((t[4].1 - 0.125).abs() < 1e-12);
    }

    #[test]
    fn thresholds_walk_large() {
        let scores: Vec<f64> = (0..1000).map(|i| 1.0 - i as f64 / 1000.0).collect();
        let t = get_thresholds(scores, 1000);
        assert_eq!(t.len(), 40);
        // target 1/40 = 0.025 → rank 24 (recall 25/1000), score 1 - 24/1000
        assert!((t[0].0 - 0.976).abs() < 1e-12, "{:?}", t[0]);
    }

    #[test]
    fn range_parsing() {
        let v = parse_range("0.05:0.95:0.05").unwrap();
        assert_eq!(v.len(), 19);
        assert_eq!(v[2], 0.15);
        assert_eq!(parse_range("1:10").unwrap().len(), 10);
        assert!(parse_range("3:1").is_err());
        assert!(parse_range("x").is_err());
    }

    #[test]
    fn kitti_trajectory_rules() {
        // metrics.md §5.4 table, AB3DMOT column.
        let cases: &[(&[u32], u64, u64)] = &[
            (&[1, 1, 2], 1, 1),
            (&[1, NONE, 2], 0, 1),
            (&[1, NONE, 2, 2], 0, 1),
            (&[NONE, 5], 0, 1),
            (&[5, 7, NONE], 1, 0),
            (&[5, NONE, 5], 0, 1),
            (&[1, 2, 1], 2, 2),
        ];
        for &(g, ids, frag) in cases {
            let objs: Vec<Vec<u32>> = vec![(0..g.len() as u32).collect()];
            let mut c = Counts::default();
            trajectory_counts(&objs, g, IdRules::Kitti, &mut c);
            assert_eq!((c.ids, c.frag), (ids, frag), "trajectory {g:?}");
        }
        // The py-motmetrics column of the same table.
        let clear: &[(&[u32], u64, u64)] = &[
            (&[1, 1, 2], 1, 0),
            (&[1, NONE, 2], 1, 1),
            (&[1, NONE, 2, 2], 1, 1),
            (&[NONE, 5], 0, 0),
            (&[5, 7, NONE], 1, 0),
            (&[5, NONE, 5], 0, 1),
            (&[1, 2, 1], 2, 0),
        ];
        for &(g, ids, frag) in clear {
            let objs: Vec<Vec<u32>> = vec![(0..g.len() as u32).collect()];
            let mut c = Counts::default();
            trajectory_counts(&objs, g, IdRules::Clear, &mut c);
            assert_eq!((c.ids, c.frag), (ids, frag), "CLEAR trajectory {g:?}");
        }
    }
}
