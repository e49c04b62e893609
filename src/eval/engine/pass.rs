//! One pass of the CLEAR/KITTI counts at a set of surviving tracks: per-frame matching, the
//! false-positive rule, and the KITTI trajectory (id switch, fragmentation, MT/PT/ML) rules.

use super::*;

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
    pub(super) fn add(&mut self, o: &Counts) {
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
    /// (precision, recall): `None` where the denominator (kept predictions; GT objects) is 0.
    pub fn precision_recall(&self) -> (Option<f64>, Option<f64>) {
        (
            (self.tp + self.fp > 0).then(|| self.tp as f64 / (self.tp + self.fp) as f64),
            (self.n_gt > 0).then(|| self.tp as f64 / self.n_gt as f64),
        )
    }
    /// F1 of precision and recall (0 when both are 0); `None` when either is undefined.
    pub fn f1(&self) -> Option<f64> {
        let (p, r) = self.precision_recall();
        let (p, r) = (p?, r?);
        Some(if p + r == 0.0 {
            0.0
        } else {
            2.0 * p * r / (p + r)
        })
    }
    /// Recall-scaled, clipped MOTA at nominal recall `r` (§8.3); `None` when N = 0.
    pub fn smota(&self, r: f64) -> Option<f64> {
        (self.n_gt > 0).then(|| {
            let n = self.n_gt as f64;
            let v = 1.0 - ((self.fn_ + self.fp + self.ids) as f64 - (1.0 - r) * n) / (r * n);
            v.clamp(0.0, 1.0)
        })
    }
    pub(super) fn ratio(&self, x: u64) -> Option<f64> {
        (self.n_traj > 0).then(|| x as f64 / self.n_traj as f64)
    }
}

/// Per-sequence scratch and the ratrack2024 `valid` flags that survive between passes.
pub(super) struct PassState {
    pub(super) gt_match: Vec<Vec<u32>>,
    pub(super) det_matched: Vec<Vec<bool>>,
    /// `Some` under [`FpRule::MatchedInEarlierPass`].
    pub(super) ever_matched: Option<Vec<Vec<bool>>>,
    /// Per sequence, per component: the surviving-prediction mask of the last solve and its
    /// matches (gt, det, IoU).
    pub(super) comp_cache: Vec<Vec<CompSolution>>,
    pub(super) id_rules: IdRules,
    /// `Some` while recording one pass's per-object outcome ([`PassState::record`]).
    pub(super) record: Option<PassRecord>,
}

/// One pass's per-object outcome, per sequence: each GT object's matched IoU (NaN when
/// unmatched) and the counted events.
#[derive(Default)]
pub(super) struct PassRecord {
    pub(super) gt_iou: Vec<Vec<f64>>,
    pub(super) events: Vec<Vec<TrajEvent>>,
}

pub(super) type CompSolution = (Vec<bool>, Vec<(u32, u32, f64)>);

impl PassState {
    pub(super) fn new(gseqs: &[&GSeq<'_>], fp_rule: FpRule, id_rules: IdRules) -> Self {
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
            record: None,
        }
    }

    /// Record the next pass's per-object outcome: `det_matched` is kept for every sequence
    /// (whatever the FP rule), with each GT object's matched IoU and the trajectory events.
    pub(super) fn record(&mut self, gseqs: &[&GSeq<'_>]) {
        for (dm, g) in self.det_matched.iter_mut().zip(gseqs) {
            dm.resize(g.p.n_det(), false);
        }
        self.record = Some(PassRecord {
            gt_iou: gseqs.iter().map(|g| vec![f64::NAN; g.p.n_gt()]).collect(),
            events: vec![Vec::new(); gseqs.len()],
        });
    }
}

/// Evaluate every sequence with the tracks in `active` kept. `tp_scores`, when given,
/// receives the score (`scores`) of every TP's track (the input of the threshold walk).
pub(super) fn run_pass(
    gseqs: &[&GSeq<'_>],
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
        let track_dets = st.ever_matched.is_some() || st.record.is_some();
        let mut rec_iou = st.record.as_mut().map(|r| &mut r.gt_iou[si]);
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
                if let Some(r) = rec_iou.as_deref_mut() {
                    r[gi as usize] = iou;
                }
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
                if let Some(r) = rec_iou.as_deref_mut() {
                    r[gi as usize] = iou;
                }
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
        match st.record.as_mut() {
            None => trajectory_counts(&p.traj_objs, gm, id_rules, &mut c, &mut |_| {}),
            Some(r) => {
                let ev = &mut r.events[si];
                trajectory_counts(&p.traj_objs, gm, id_rules, &mut c, &mut |e| ev.push(e));
            }
        }
        total.add(&c);
    }
    total
}

/// What a trajectory's counting found, for the per-object breakdowns: the GT object (a
/// sequence-global index) at which an id switch or a fragmentation is counted, and each
/// trajectory's coverage class.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum TrajEvent {
    Switch(u32),
    Frag(u32),
    Coverage(u32, Coverage),
}

/// MT/PT/ML (metrics.md §6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Coverage {
    MostlyTracked,
    PartiallyTracked,
    MostlyLost,
}

/// IDS, FRAG and MT/PT/ML with the KITTI/AB3DMOT trajectory rules (metrics.md §5.1, §6),
/// quirks included: an id switch needs two consecutive matched entries (`[1, –, 2]` is no
/// IDS), and the last entry is a fragmentation whenever it is matched and differs from the one
/// before (`[–, 5]` is one FRAG). `sink` sees every counted event (a no-op in the sweep).
pub(super) fn trajectory_counts(
    traj_objs: &[Vec<u32>],
    gm: &[u32],
    rules: IdRules,
    c: &mut Counts,
    sink: &mut impl FnMut(TrajEvent),
) {
    for (ti, objs) in traj_objs.iter().enumerate() {
        c.n_traj += 1;
        let n = objs.len();
        let g = |i: usize| gm[objs[i] as usize];
        if (0..n).all(|i| g(i) == NONE) {
            c.ml += 1;
            sink(TrajEvent::Coverage(ti as u32, Coverage::MostlyLost));
            continue;
        }
        if rules == IdRules::Clear {
            let (mut partner, mut runs, mut tracked, mut prev) = (NONE, 0u64, 0usize, NONE);
            for &obj in objs {
                let cur = gm[obj as usize];
                if cur != NONE {
                    if partner != NONE && partner != cur {
                        c.ids += 1;
                        sink(TrajEvent::Switch(obj));
                    }
                    if prev == NONE {
                        runs += 1;
                        if runs > 1 {
                            sink(TrajEvent::Frag(obj));
                        }
                    }
                    partner = cur;
                    tracked += 1;
                }
                prev = cur;
            }
            c.frag += runs.saturating_sub(1);
            sink(TrajEvent::Coverage(ti as u32, classify(tracked, n, c)));
            continue;
        }
        let mut last = g(0);
        let mut tracked = usize::from(g(0) != NONE);
        for (f, &obj) in objs.iter().enumerate().skip(1) {
            let (prev, cur) = (g(f - 1), g(f));
            if last != cur && last != NONE && cur != NONE && prev != NONE {
                c.ids += 1;
                sink(TrajEvent::Switch(obj));
            }
            if f < n - 1 && prev != cur && last != NONE && cur != NONE && g(f + 1) != NONE {
                c.frag += 1;
                sink(TrajEvent::Frag(obj));
            }
            if cur != NONE {
                tracked += 1;
                last = cur;
            }
        }
        if n > 1 && g(n - 2) != g(n - 1) && last != NONE && g(n - 1) != NONE {
            c.frag += 1;
            sink(TrajEvent::Frag(objs[n - 1]));
        }
        sink(TrajEvent::Coverage(ti as u32, classify(tracked, n, c)));
    }
}

/// MT if tracked in more than 80 % of its frames, ML if less than 20 %, PT otherwise (§6).
pub(super) fn classify(tracked: usize, n: usize, c: &mut Counts) -> Coverage {
    let ratio = tracked as f64 / n as f64;
    if ratio > MT_RATIO {
        c.mt += 1;
        Coverage::MostlyTracked
    } else if ratio < ML_RATIO {
        c.ml += 1;
        Coverage::MostlyLost
    } else {
        c.pt += 1;
        Coverage::PartiallyTracked
    }
}
