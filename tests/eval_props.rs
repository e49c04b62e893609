//! Property tests: invariants of the metrics on random tracker outputs.

use proptest::prelude::*;
use ratrack::eval::{evaluate, synth, EvalConfig, GroundTruth, PredObject, Predictions};

fn data(seqs: usize, frames: usize, objects: usize, seed: u64) -> (GroundTruth, Predictions) {
    synth::generate(&synth::SynthSpec {
        sequences: seqs,
        frames_per_sequence: frames,
        objects,
        seed,
    })
}

fn perfect(gt: &GroundTruth) -> Predictions {
    let mut p = Predictions::new();
    for (seq, frames) in &gt.sequences {
        for (&f, objs) in frames {
            let v = p.frame_mut(seq, f);
            for o in objs {
                v.push(PredObject {
                    track_id: o.id + 500,
                    confidence: 1.0,
                    points: o.points.clone(),
                });
            }
        }
    }
    p
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    #[test]
    fn perfect_predictions(seqs in 1usize..3, frames in 20usize..40, seed in any::<u64>()) {
        let (gt, _) = data(seqs, frames, 4, seed);
        let res = evaluate(&gt, &perfect(&gt), &EvalConfig::standard()).unwrap();
        for b in [&res.combined, &res.all_tracks] {
            prop_assert_eq!(b.mota, Some(1.0));
            prop_assert_eq!(b.moda, Some(1.0));
            prop_assert_eq!((b.ids, b.frag, b.fp, b.fn_), (0, 0, 0, 0));
            prop_assert_eq!(b.motp, Some(1.0));
            prop_assert!((b.hota - 1.0).abs() < 1e-12);
        }
        let n = res.all_counts.n_gt;
        if n >= 100 {
            // Every threshold keeps every track: all 40 recall points have sMOTA 1.
            prop_assert_eq!(res.combined.num_sweep_points, 40);
            prop_assert!((res.combined.samota - 1.0).abs() < 1e-12, "sAMOTA {}", res.combined.samota);
        }
    }

    #[test]
    fn renaming_track_ids_changes_nothing(seed in any::<u64>(), mult in 2i64..50, off in -1000i64..1000) {
        let (gt, pred) = data(2, 25, 3, seed);
        let mut renamed = pred.clone();
        for frames in renamed.sequences.values_mut() {
            for objs in frames.values_mut() {
                for o in objs.iter_mut() {
                    o.track_id = o.track_id * mult + off;
                }
            }
        }
        for cfg in [EvalConfig::standard(), EvalConfig::ratrack2024()] {
            let a = evaluate(&gt, &pred, &cfg).unwrap();
            let b = evaluate(&gt, &renamed, &cfg).unwrap();
            prop_assert_eq!(a, b);
        }
    }

    #[test]
    fn one_extra_fp_lowers_mota_by_one_over_n(seed in any::<u64>(), pick in any::<prop::sample::Index>()) {
        let (gt, pred) = data(2, 20, 3, seed);
        let cfg = EvalConfig::standard();
        let a = evaluate(&gt, &pred, &cfg).unwrap();
        let n = a.all_counts.n_gt;
        prop_assume!(n > 0);
        let keys: Vec<(String, u32)> = gt
            .sequences
            .iter()
            .flat_map(|(s, f)| f.keys().map(move |k| (s.clone(), *k)))
            .collect();
        let (seq, frame) = &keys[pick.index(keys.len())];
        let mut more = pred.clone();
        more.push(seq, *frame, PredObject { track_id: 9_999_999, confidence: 0.5, points: (1_000_000..1_000_006).collect() });
        let b = evaluate(&gt, &more, &cfg).unwrap();
        let (ma, mb) = (a.all_tracks.mota.unwrap(), b.all_tracks.mota.unwrap());
        prop_assert!((ma - mb - 1.0 / n as f64).abs() < 1e-12, "{} -> {} (N = {})", ma, mb, n);
        prop_assert_eq!(b.all_tracks.fp, a.all_tracks.fp + 1);
        prop_assert_eq!(b.all_tracks.tp, a.all_tracks.tp);
    }

    #[test]
    fn raising_iou_threshold_never_raises_tp(seed in any::<u64>(), t1 in 0.05f64..0.95, t2 in 0.05f64..0.95) {
        let (gt, pred) = data(2, 20, 3, seed);
        let (lo, hi) = if t1 <= t2 { (t1, t2) } else { (t2, t1) };
        let a = evaluate(&gt, &pred, &EvalConfig { iou_threshold: lo, ..EvalConfig::standard() }).unwrap();
        let b = evaluate(&gt, &pred, &EvalConfig { iou_threshold: hi, ..EvalConfig::standard() }).unwrap();
        prop_assert!(b.all_tracks.tp <= a.all_tracks.tp);
        prop_assert_eq!(a.all_counts.n_gt, b.all_counts.n_gt);
    }

    #[test]
    fn sweep_grid_matches_single_evaluations(seed in any::<u64>()) {
        let (gt, pred) = data(2, 15, 3, seed);
        let cfg = EvalConfig::standard();
        let grid = ratrack::eval::sweep_grid(&gt, &pred, &cfg, &[3, 6], &[0.2, 0.5], ratrack::eval::OperatingPoint::BestMota).unwrap();
        for g in grid {
            let one = evaluate(&gt, &pred, &EvalConfig { min_points: g.min_points, iou_threshold: g.iou_threshold, ..cfg.clone() }).unwrap();
            prop_assert_eq!(&g.combined, &one.combined);
            prop_assert_eq!(&g.all_tracks, &one.all_tracks);
        }
    }
}
