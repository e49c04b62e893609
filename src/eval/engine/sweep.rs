//! The AB3DMOT recall sweep: thresholds from the per-track mean confidences, one pass per
//! threshold, sAMOTA/AMOTA/AMOTP, the best-MOTA operating point, and the tie diagnostic.

use super::*;

/// AB3DMOT `getThresholds` (metrics.md §8.2): returns (threshold, nominal recall) pairs, the
/// recall-0 pair dropped.
pub(super) fn get_thresholds(mut scores: Vec<f64>, n_gt: u64) -> Vec<(f64, f64)> {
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
pub(super) fn reaverage(scores: &mut [Vec<f64>], gseqs: &[&GSeq<'_>]) {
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

pub(super) fn active_at(scores: &[Vec<f64>], thr: Option<f64>) -> Vec<Vec<bool>> {
    scores
        .iter()
        .map(|s| s.iter().map(|&m| thr.is_none_or(|t| m >= t)).collect())
        .collect()
}

pub(super) struct SweepSummary {
    pub(super) samota: f64,
    pub(super) amota: f64,
    pub(super) amotp: f64,
    pub(super) num_points: usize,
}

/// Everything the AB3DMOT procedure produces for one set of sequences.
pub(super) struct Procedure {
    pub(super) rows: Vec<SweepRow>,
    pub(super) summary: SweepSummary,
    pub(super) all_counts: Counts,
    pub(super) best_counts: Counts,
    pub(super) best_threshold: Option<f64>,
    pub(super) all_active: Vec<Vec<bool>>,
    pub(super) best_active: Vec<Vec<bool>>,
    /// The operating-point pass's per-object outcome, when asked for.
    pub(super) record: Option<Recorded>,
}

/// The recorded operating-point pass: per-object IoUs and events, which detections it matched
/// and (ratrack2024's FP rule) which were matched in any pass so far.
pub(super) struct Recorded {
    pub(super) pass: PassRecord,
    pub(super) det_matched: Vec<Vec<bool>>,
    pub(super) ever_matched: Option<Vec<Vec<bool>>>,
}

/// Where a procedure reads its single-threshold metrics (MOTA, HOTA, MT/ML, …).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum OperatingPoint {
    /// The confidence threshold of the sweep with the highest MOTA (AB3DMOT's rule).
    BestMota,
    /// A given confidence threshold (`None`: every track kept), e.g. the headline operating
    /// point held fixed over the cells of a parameter sweep.
    Fixed(Option<f64>),
}

pub(super) fn run_procedure(
    gseqs: &[&GSeq<'_>],
    cfg: &EvalConfig,
    op: OperatingPoint,
    record: bool,
) -> Procedure {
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
        rows.push(SweepRow {
            threshold: thr,
            recall_target: r,
            smota,
            counts: CountMetrics {
                mota,
                ..CountMetrics::from_counts(&c)
            },
        });
    }
    // Best-threshold pass (all tracks if no sweep point has MOTA > 0).
    if let OperatingPoint::Fixed(t) = op {
        best_threshold = t;
    }
    if cfg.reaverage_quirk && best_threshold.is_some() {
        reaverage(&mut scores, gseqs);
    }
    let best_active = active_at(&scores, best_threshold);
    if record {
        st.record(gseqs);
    }
    let best_counts = run_pass(gseqs, &best_active, &scores, &mut st, None);
    let record = st.record.take().map(|r| Recorded {
        pass: r,
        det_matched: std::mem::take(&mut st.det_matched),
        ever_matched: st.ever_matched.take(),
    });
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
        record,
    }
}

/// (frames with a tied optimum, frames with a component too large to check), all tracks kept.
pub(super) fn count_ties(gseqs: &[&GSeq<'_>]) -> (usize, usize) {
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
pub(super) fn optimum_is_unique(c: &Comp, thr: f64) -> Option<bool> {
    let (r, n) = (c.gts.len(), c.dets.len());
    if r > 6 || n > 6 {
        return None;
    }
    struct Best {
        count: usize,
        sum: f64,
        ways: usize,
    }
    pub(super) fn rec(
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
