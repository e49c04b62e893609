//! The per-object outcome of the operating-point pass: which GT object was matched (and with
//! what IoU), where an id switch or a fragmentation was counted, which prediction was a false
//! positive, and each trajectory's MT/PT/ML class. The breakdowns
//! ([`crate::eval::breakdown`]) attribute these to classes and bins; summed over every object
//! they give exactly the pass's counts (tested).

use super::*;

/// The outcome of one run at its operating point.
#[derive(Debug, Clone, PartialEq)]
pub struct RunOutcome {
    /// The confidence threshold of the pass (`None`: every track kept).
    pub threshold: Option<f64>,
    pub sequences: Vec<SeqOutcome>,
    /// The pass's own counts (the sums of the per-object outcomes).
    pub counts: Counts,
}

/// One sequence's objects, valid ones only (the validity filter came first).
#[derive(Debug, Clone, PartialEq)]
pub struct SeqOutcome {
    pub name: String,
    pub gt: Vec<GtOutcome>,
    /// Predictions of the tracks kept at the threshold.
    pub pred: Vec<PredOutcome>,
    pub trajectories: Vec<TrajOutcome>,
}

/// A valid GT object.
#[derive(Debug, Clone, PartialEq)]
pub struct GtOutcome {
    /// Frame number, and position of the object in the input frame's list.
    pub frame: u32,
    pub index: u32,
    /// Index into [`SeqOutcome::trajectories`].
    pub trajectory: u32,
    /// The point IoU of its match; `None` when missed (FN).
    pub iou: Option<f64>,
    /// An id switch is counted at this object.
    pub id_switch: bool,
    /// A fragmentation is counted at this object.
    pub fragmentation: bool,
}

/// A valid prediction of a kept track.
#[derive(Debug, Clone, PartialEq)]
pub struct PredOutcome {
    pub frame: u32,
    pub index: u32,
    pub track_id: i64,
    /// Matched to a GT object (a TP).
    pub matched: bool,
    /// Counted as a false positive (every unmatched one under the standard FP rule).
    pub false_positive: bool,
}

/// A GT trajectory.
#[derive(Debug, Clone, PartialEq)]
pub struct TrajOutcome {
    pub gt_id: i64,
    pub coverage: Coverage,
}

/// Evaluate `pred` against `gt` and return the per-object outcome of the pass at `op` (the
/// best-MOTA threshold, as in [`RunResult::combined`], or a fixed one).
pub fn outcomes(
    gt: &GroundTruth,
    pred: &Predictions,
    cfg: &EvalConfig,
    op: OperatingPoint,
) -> Result<RunOutcome, EvalError> {
    let pseqs = prepare(gt, pred, cfg)?;
    let owned: Vec<GSeq<'_>> = pseqs
        .iter()
        .map(|p| GSeq::build(p, cfg.iou_threshold))
        .collect();
    let gseqs: Vec<&GSeq<'_>> = owned.iter().collect();
    let pr = run_procedure(&gseqs, cfg, op, true);
    // Asked for above, so always there; an error rather than a panic all the same.
    let rec = pr
        .record
        .ok_or_else(|| EvalError::Config("the operating-point pass was not recorded".into()))?;
    let mut sequences = Vec::with_capacity(pseqs.len());
    for (si, p) in pseqs.iter().enumerate() {
        let mut gt_out: Vec<GtOutcome> = p
            .gt_src
            .iter()
            .enumerate()
            .map(|(g, &(fi, index))| {
                let iou = rec.pass.gt_iou[si][g];
                GtOutcome {
                    frame: p.frame_nums[fi as usize],
                    index,
                    trajectory: p.gt_traj[g],
                    iou: (!iou.is_nan()).then_some(iou),
                    id_switch: false,
                    fragmentation: false,
                }
            })
            .collect();
        let mut trajectories: Vec<TrajOutcome> = p
            .traj_ids
            .iter()
            .map(|&gt_id| TrajOutcome {
                gt_id,
                coverage: Coverage::MostlyLost,
            })
            .collect();
        for e in &rec.pass.events[si] {
            match *e {
                TrajEvent::Switch(g) => gt_out[g as usize].id_switch = true,
                TrajEvent::Frag(g) => gt_out[g as usize].fragmentation = true,
                TrajEvent::Coverage(t, c) => trajectories[t as usize].coverage = c,
            }
        }
        let active = &pr.best_active[si];
        let pred_out = p
            .det_src
            .iter()
            .enumerate()
            .filter(|(d, _)| active[p.det_track[*d] as usize])
            .map(|(d, &(fi, index))| {
                let matched = rec.det_matched[si][d];
                let false_positive =
                    !matched && rec.ever_matched.as_ref().is_none_or(|ever| ever[si][d]);
                PredOutcome {
                    frame: p.frame_nums[fi as usize],
                    index,
                    track_id: p.track_ids[p.det_track[d] as usize],
                    matched,
                    false_positive,
                }
            })
            .collect();
        sequences.push(SeqOutcome {
            name: p.name.clone(),
            gt: gt_out,
            pred: pred_out,
            trajectories,
        });
    }
    Ok(RunOutcome {
        threshold: pr.best_threshold,
        sequences,
        counts: pr.best_counts,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Summed over the objects, the outcome gives the pass's counts back, under both
    /// protocols and both id rules.
    #[test]
    fn outcomes_sum_to_the_counts() {
        let spec = crate::eval::synth::SynthSpec {
            sequences: 2,
            frames_per_sequence: 60,
            ..crate::eval::synth::SynthSpec::bench()
        };
        let (gt, pred) = crate::eval::synth::generate(&spec);
        for id_rules in [IdRules::Kitti, IdRules::Clear] {
            for cfg in [EvalConfig::standard(), EvalConfig::ratrack2024()] {
                let cfg = EvalConfig { id_rules, ..cfg };
                let o = outcomes(&gt, &pred, &cfg, OperatingPoint::BestMota).unwrap();
                let full = evaluate(&gt, &pred, &cfg).unwrap();
                assert_eq!(o.counts, full.combined_counts);
                assert_eq!(o.threshold, full.combined.best_threshold);
                let c = o.counts;
                let all_gt = o.sequences.iter().flat_map(|s| &s.gt);
                let all_pred = o.sequences.iter().flat_map(|s| &s.pred);
                let tp = all_gt.clone().filter(|g| g.iou.is_some()).count() as u64;
                let ids = all_gt.clone().filter(|g| g.id_switch).count() as u64;
                let frag = all_gt.clone().filter(|g| g.fragmentation).count() as u64;
                let fp = all_pred.clone().filter(|p| p.false_positive).count() as u64;
                let matched = all_pred.clone().filter(|p| p.matched).count() as u64;
                let sum_iou: f64 = all_gt.clone().filter_map(|g| g.iou).sum();
                let mt = o
                    .sequences
                    .iter()
                    .flat_map(|s| &s.trajectories)
                    .filter(|t| t.coverage == Coverage::MostlyTracked)
                    .count() as u64;
                assert!(c.tp > 0 && c.ids > 0 && c.fp > 0, "{c:?}");
                assert_eq!(
                    (tp, matched, ids, frag, fp, mt, all_gt.count() as u64),
                    (c.tp, c.tp, c.ids, c.frag, c.fp, c.mt, c.n_gt),
                    "{id_rules:?} {:?}",
                    cfg.protocol
                );
                assert!((sum_iou - c.sum_iou).abs() < 1e-9);
                assert_eq!(all_pred.count() as u64, c.n_pred);
            }
        }
    }
}
