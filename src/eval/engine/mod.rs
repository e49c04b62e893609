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
use super::{
    intersection_len, point_set, EvalConfig, EvalError, FpRule, GroundTruth, IdRules, Predictions,
    ML_RATIO, MT_RATIO, RECALL_STEPS,
};

const NONE: u32 = u32::MAX;

mod bootstrap;
mod components;
mod metrics;
mod outcome;
mod pass;
mod prepare;
mod sweep;

pub use bootstrap::{
    bootstrap, BootstrapConfig, BootstrapMetric, BootstrapRun, BootstrapUnit, Interval,
    PairedComparison, Units, BOOTSTRAP_METRICS,
};
use components::*;
pub use metrics::{BlockMetrics, CountMetrics, SweepRow};
pub use outcome::{outcomes, GtOutcome, PredOutcome, RunOutcome, SeqOutcome, TrajOutcome};
use pass::*;
pub use pass::{Counts, Coverage};
pub(crate) use prepare::PSeq;
use prepare::*;
pub use sweep::OperatingPoint;
use sweep::*;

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

fn evaluate_prepared(
    pseqs: &[PSeq],
    cfg: &EvalConfig,
    per_clip: bool,
    op: OperatingPoint,
) -> RunResult {
    let owned: Vec<GSeq<'_>> = pseqs
        .iter()
        .map(|p| GSeq::build(p, cfg.iou_threshold))
        .collect();
    let gseqs: Vec<&GSeq<'_>> = owned.iter().collect();
    let pr = run_procedure(&gseqs, cfg, op, false);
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
            let pc = run_procedure(one, cfg, OperatingPoint::BestMota, false);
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
    let pseqs = prepare(gt, pred, cfg)?;
    Ok(evaluate_prepared(
        &pseqs,
        cfg,
        true,
        OperatingPoint::BestMota,
    ))
}

/// The validated config's prepared sequences (valid objects, per-frame IoU inputs).
fn prepare(gt: &GroundTruth, pred: &Predictions, cfg: &EvalConfig) -> Result<Vec<PSeq>, EvalError> {
    cfg.validate()?;
    let raw = build_raw(gt, pred, cfg);
    Ok(raw
        .iter()
        .map(|r| PSeq::build(r, cfg.min_points, cfg.filter_predictions))
        .collect())
}

/// One CLEAR/KITTI pass with every track kept, at `cfg`'s validity and IoU thresholds: the
/// counts of [`RunResult::all_counts`] without the confidence sweep, the best-threshold pass
/// or HOTA. That is what a single-threshold evaluator such as py-motmetrics computes, so
/// `benches/eval.rs` times this against one.
pub fn clear_pass(
    gt: &GroundTruth,
    pred: &Predictions,
    cfg: &EvalConfig,
) -> Result<Counts, EvalError> {
    let pseqs = prepare(gt, pred, cfg)?;
    let owned: Vec<GSeq<'_>> = pseqs
        .iter()
        .map(|p| GSeq::build(p, cfg.iou_threshold))
        .collect();
    let gseqs: Vec<&GSeq<'_>> = owned.iter().collect();
    let mut st = PassState::new(&gseqs, cfg.fp_rule, cfg.id_rules);
    let scores: Vec<Vec<f64>> = gseqs.iter().map(|g| g.p.track_mean.clone()).collect();
    let active = active_at(&scores, None);
    Ok(run_pass(&gseqs, &active, &scores, &mut st, None))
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
/// each with its own recall sweep). `op` says where each cell's single-threshold metrics are
/// read: its own best-MOTA threshold, or one threshold for every cell. The IoU pairs are
/// computed once per validity threshold, the cells in parallel (same results in any order).
pub fn sweep_grid(
    gt: &GroundTruth,
    pred: &Predictions,
    cfg: &EvalConfig,
    min_points: &[usize],
    ious: &[f64],
    op: OperatingPoint,
) -> Result<Vec<GridPoint>, EvalError> {
    use rayon::prelude::*;
    for &t in ious {
        EvalConfig {
            iou_threshold: t,
            ..cfg.clone()
        }
        .validate()?;
    }
    let raw = build_raw(gt, pred, cfg);
    let out = min_points
        .par_iter()
        .flat_map_iter(|&m| {
            let pseqs: Vec<PSeq> = raw
                .iter()
                .map(|r| PSeq::build(r, m, cfg.filter_predictions))
                .collect();
            ious.par_iter()
                .map(|&t| {
                    let c = EvalConfig {
                        min_points: m,
                        iou_threshold: t,
                        ..cfg.clone()
                    };
                    let r = evaluate_prepared(&pseqs, &c, false, op);
                    GridPoint {
                        min_points: m,
                        iou_threshold: t,
                        combined: r.combined,
                        all_tracks: r.all_tracks,
                    }
                })
                .collect::<Vec<_>>()
        })
        .collect();
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::parse_range;

    #[test]
    fn clear_pass_is_the_all_tracks_pass() {
        let spec = crate::eval::synth::SynthSpec {
            sequences: 2,
            frames_per_sequence: 40,
            ..crate::eval::synth::SynthSpec::bench()
        };
        let (gt, pred) = crate::eval::synth::generate(&spec);
        for id_rules in [IdRules::Kitti, IdRules::Clear] {
            for cfg in [EvalConfig::standard(), EvalConfig::ratrack2024()] {
                let cfg = EvalConfig { id_rules, ..cfg };
                let full = evaluate(&gt, &pred, &cfg).unwrap();
                let one = clear_pass(&gt, &pred, &cfg).unwrap();
                assert!(one.n_gt > 0 && one.tp > 0, "{one:?}");
                assert_eq!(one, full.all_counts, "{id_rules:?} {:?}", cfg.protocol);
            }
        }
    }

    #[test]
    fn sweep_cells_hold_a_fixed_threshold() {
        let spec = crate::eval::synth::SynthSpec {
            sequences: 2,
            frames_per_sequence: 40,
            ..crate::eval::synth::SynthSpec::bench()
        };
        let (gt, pred) = crate::eval::synth::generate(&spec);
        let cfg = EvalConfig::standard();
        let head = evaluate(&gt, &pred, &cfg).unwrap().combined;
        let t = head.best_threshold;
        assert!(t.is_some());
        let (mps, ious) = ([1, 5, 10], [0.1, 0.25, 0.6, 0.9]);
        let fixed = sweep_grid(&gt, &pred, &cfg, &mps, &ious, OperatingPoint::Fixed(t)).unwrap();
        let per_cell = sweep_grid(&gt, &pred, &cfg, &mps, &ious, OperatingPoint::BestMota).unwrap();
        assert!(fixed.iter().all(|g| g.combined.best_threshold == t));
        // The headline cell is the headline, and the threshold-free metrics do not move.
        let cell = &fixed[5];
        assert_eq!((cell.min_points, cell.iou_threshold), (5, 0.25));
        assert_eq!(cell.combined, head);
        for (f, p) in fixed.iter().zip(&per_cell) {
            assert_eq!(
                (f.combined.samota, f.combined.amota),
                (p.combined.samota, p.combined.amota)
            );
        }
        assert!(
            fixed
                .iter()
                .zip(&per_cell)
                .any(|(f, p)| f.combined.best_threshold != p.combined.best_threshold),
            "some cell re-chooses its threshold per cell"
        );
    }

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
            trajectory_counts(&objs, g, IdRules::Kitti, &mut c, &mut |_| {});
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
            trajectory_counts(&objs, g, IdRules::Clear, &mut c, &mut |_| {});
            assert_eq!((c.ids, c.frag), (ids, frag), "CLEAR trajectory {g:?}");
        }
    }
}
