//! Hand-computed tiny cases for every metric (values worked out on paper from metrics.md).

use ratrack::eval::{
    evaluate, EvalConfig, GroundTruth, GtObject, PredObject, Predictions, RunResult,
};

const EPS: f64 = 1e-12;

/// GT and predictions from compact tuples: (frame, id, points) and (frame, track, conf, points).
fn case(g: &[(u32, i64, Vec<u32>)], p: &[(u32, i64, f64, Vec<u32>)]) -> (GroundTruth, Predictions) {
    let mut gt = GroundTruth::new();
    for (f, id, pts) in g {
        gt.push(
            "s",
            *f,
            GtObject {
                id: *id,
                points: pts.clone(),
                class: None,
            },
        );
    }
    let mut pred = Predictions::new();
    for (f, t, c, pts) in p {
        pred.push(
            "s",
            *f,
            PredObject {
                track_id: *t,
                confidence: *c,
                points: pts.clone(),
            },
        );
    }
    (gt, pred)
}

fn r(a: u32, b: u32) -> Vec<u32> {
    (a..b).collect()
}

fn cfg1() -> EvalConfig {
    EvalConfig {
        min_points: 1,
        ..EvalConfig::standard()
    }
}

fn run(g: &[(u32, i64, Vec<u32>)], p: &[(u32, i64, f64, Vec<u32>)], cfg: &EvalConfig) -> RunResult {
    let (gt, pred) = case(g, p);
    evaluate(&gt, &pred, cfg).unwrap()
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < EPS
}

#[test]
fn perfect_tracking() {
    let g: Vec<_> = (0..3).map(|f| (f, 1, r(0, 5))).collect();
    let p: Vec<_> = (0..3).map(|f| (f, 7, 0.9, r(0, 5))).collect();
    let res = run(&g, &p, &cfg1());
    let c = &res.combined;
    assert_eq!((c.tp, c.fp, c.fn_, c.ids, c.frag), (3, 0, 0, 0, 0));
    assert_eq!(c.mota, Some(1.0));
    assert_eq!(c.moda, Some(1.0));
    assert_eq!(c.motp, Some(1.0));
    assert_eq!((c.mt, c.pt, c.ml), (Some(1.0), Some(0.0), Some(0.0)));
    assert_eq!(
        (c.precision, c.recall, c.f1),
        (Some(1.0), Some(1.0), Some(1.0))
    );
    // N = 3: TP scores [0.9, 0.9, 0.9] emit labels 0, 0.025, 0.05; the first is dropped, so two
    // sweep points, each sMOTA = 1 (clipped), MOTA = 1, MOTP = 1: sums divided by 40.
    assert_eq!(c.num_sweep_points, 2);
    assert!(close(c.samota, 2.0 / 40.0));
    assert!(close(c.amota, 2.0 / 40.0));
    assert!(close(c.amotp, 2.0 / 40.0));
    assert_eq!(c.best_threshold, Some(0.9));
    assert!(close(c.hota, 1.0) && close(c.deta, 1.0) && close(c.assa, 1.0));
    assert_eq!(res.all_tracks.best_threshold, None);
}

#[test]
fn id_switch_and_best_threshold() {
    // GT 1 in frames 0..3; track 1 (conf 0.9) in frames 0, 1; track 2 (conf 0.6) in frame 2.
    let g: Vec<_> = (0..3).map(|f| (f, 1, r(0, 5))).collect();
    let p = vec![
        (0, 1, 0.9, r(0, 5)),
        (1, 1, 0.9, r(0, 5)),
        (2, 2, 0.6, r(0, 5)),
    ];
    let res = run(&g, &p, &cfg1());
    // All tracks: trajectory [1, 1, 2] → IDS 1, FRAG 1 (KITTI rules).
    let a = &res.all_tracks;
    assert_eq!((a.tp, a.fp, a.fn_, a.ids, a.frag), (3, 0, 0, 1, 1));
    assert!(close(a.mota.unwrap(), 1.0 - 1.0 / 3.0));
    assert_eq!(a.moda, Some(1.0));
    // HOTA: A(gt1, trk1) = 2/(3+2-2) = 2/3, A(gt1, trk2) = 1/(3+1-1) = 1/3;
    // AssA = (2·2/3 + 1·1/3)/3 = 5/9, DetA = 1.
    assert!(close(a.assa, 5.0 / 9.0), "{}", a.assa);
    assert!(close(a.deta, 1.0));
    assert!(close(a.hota, (5.0f64 / 9.0).sqrt()));
    // Sweep: TP scores [0.9, 0.9, 0.6] → points (0.9, r=0.025) and (0.6, r=0.05).
    assert_eq!(res.sweep.len(), 2);
    assert_eq!(res.sweep[0].threshold, 0.9);
    assert_eq!(res.sweep[1].threshold, 0.6);
    // At 0.9: track 2 removed: TP 2, FN 1, no IDS; MOTA 2/3 as at 0.6 (1 FN vs 1 IDS): the
    // first strictly larger MOTA wins, so the best threshold is 0.9.
    let c = &res.combined;
    assert_eq!(c.best_threshold, Some(0.9));
    assert_eq!((c.tp, c.fp, c.fn_, c.ids, c.frag), (2, 0, 1, 0, 0));
    assert!(close(c.mota.unwrap(), 2.0 / 3.0));
    // Tracked 2 of 3 frames = 0.667: partly tracked.
    assert_eq!((c.mt, c.pt, c.ml), (Some(0.0), Some(1.0), Some(0.0)));
    // sMOTA at r = 0.025 and 0.05 are clipped to 1.
    assert!(close(c.samota, 2.0 / 40.0));
    assert!(close(c.amota, 2.0 / 3.0 * 2.0 / 40.0));
}

#[test]
fn fragmentation_after_a_miss() {
    // Trajectory [5, –, 5, 5]: IDS 0, FRAG 1, tracked 3/4 → PT.
    let g: Vec<_> = (0..4).map(|f| (f, 1, r(0, 6))).collect();
    let p = vec![
        (0, 5, 1.0, r(0, 6)),
        (2, 5, 1.0, r(0, 6)),
        (3, 5, 1.0, r(0, 6)),
    ];
    let a = run(&g, &p, &cfg1()).all_tracks;
    assert_eq!((a.tp, a.fp, a.fn_, a.ids, a.frag), (3, 0, 1, 0, 1));
    assert!(close(a.mota.unwrap(), 0.75));
    assert_eq!((a.mt, a.pt, a.ml), (Some(0.0), Some(1.0), Some(0.0)));
    // HOTA: DetA = 3/4; AssA: A = 3/(4+3-3) = 3/4 → HOTA = 3/4.
    assert!(close(a.deta, 0.75) && close(a.assa, 0.75) && close(a.hota, 0.75));
}

#[test]
fn miss_is_mostly_lost() {
    let g: Vec<_> = (0..5).map(|f| (f, 1, r(0, 5))).collect();
    let res = run(&g, &[], &cfg1());
    let a = &res.combined;
    assert_eq!((a.tp, a.fp, a.fn_), (0, 0, 5));
    assert_eq!(a.mota, Some(0.0));
    assert_eq!((a.mt, a.pt, a.ml), (Some(0.0), Some(0.0), Some(1.0)));
    assert_eq!(a.num_sweep_points, 0);
    assert_eq!((a.samota, a.amota, a.amotp), (0.0, 0.0, 0.0));
    assert_eq!(a.best_threshold, None);
    // No prediction: precision, F1 and MOTP are undefined (not 0); recall is 0.
    assert_eq!(
        (a.precision, a.recall, a.f1, a.motp),
        (None, Some(0.0), None, None)
    );
    assert_eq!(a.hota, 0.0);
}

#[test]
fn split_gives_one_tp_and_one_fp() {
    // One GT of 10 points, two clusters of 5: IoU 0.5 each; one is matched, the other is FP.
    let g = vec![(0, 1, r(0, 10))];
    let p = vec![(0, 1, 1.0, r(0, 5)), (0, 2, 1.0, r(5, 10))];
    let res = run(&g, &p, &cfg1());
    // Either cluster is an optimal match: the frame is reported as tied.
    assert_eq!((res.tied_frames, res.tie_unchecked_frames), (1, 0));
    let a = res.all_tracks;
    assert_eq!((a.tp, a.fp, a.fn_), (1, 1, 0));
    assert_eq!(a.mota, Some(0.0));
    assert!(close(a.motp.unwrap(), 0.5));
    assert!(close(a.precision.unwrap(), 0.5) && close(a.recall.unwrap(), 1.0));
    // HOTA (α ≤ 0.5 match, α > 0.5 not): DetA = (10·0.5 + 9·0)/19 over α; AssA 1 where matched.
    let deta = 10.0 * 0.5 / 19.0;
    assert!(close(a.deta, deta), "{}", a.deta);
}

#[test]
fn merge_gives_one_tp_and_one_fn() {
    let g = vec![(0, 1, r(0, 5)), (0, 2, r(5, 10))];
    let p = vec![(0, 9, 1.0, r(0, 10))];
    let a = run(&g, &p, &cfg1()).all_tracks;
    assert_eq!((a.tp, a.fp, a.fn_), (1, 0, 1));
    assert_eq!(a.mota, Some(0.5));
    assert_eq!((a.mt, a.pt, a.ml), (Some(0.5), Some(0.0), Some(0.5)));
}

#[test]
fn id_that_disappears_for_a_frame() {
    // GT 1 in frames 0 and 2 only: the trajectory skips frame 1 (no FRAG for the absence).
    let g = vec![(0, 1, r(0, 5)), (1, 2, r(10, 15)), (2, 1, r(0, 5))];
    let p = vec![
        (0, 3, 1.0, r(0, 5)),
        (1, 4, 1.0, r(10, 15)),
        (2, 3, 1.0, r(0, 5)),
    ];
    let a = run(&g, &p, &cfg1()).all_tracks;
    assert_eq!((a.tp, a.ids, a.frag), (3, 0, 0));
    assert_eq!(a.mt, Some(1.0));
    // Relabelled after the gap: the two entries are consecutive → IDS 1 and FRAG 1.
    let p = vec![
        (0, 3, 1.0, r(0, 5)),
        (1, 4, 1.0, r(10, 15)),
        (2, 5, 1.0, r(0, 5)),
    ];
    let a = run(&g, &p, &cfg1()).all_tracks;
    assert_eq!((a.tp, a.ids, a.frag), (3, 1, 1));
}

#[test]
fn reinitialised_track_after_miss() {
    // [1, –, 2] has no IDS (the switch is not between consecutive matched entries) and 1 FRAG.
    let g: Vec<_> = (0..3).map(|f| (f, 1, r(0, 5))).collect();
    let p = vec![(0, 1, 1.0, r(0, 5)), (2, 2, 1.0, r(0, 5))];
    let a = run(&g, &p, &cfg1()).all_tracks;
    assert_eq!((a.ids, a.frag), (0, 1));
}

#[test]
fn most_matches_first() {
    // A = 0..8, B = 8..12; P1 = 0..12 (IoU A 8/12, B 4/12), P2 = 0..3 (IoU A 3/8).
    // Greedy/max-weight would take A-P1 alone; most matches first gives A-P2, B-P1.
    let g = vec![(0, 1, r(0, 8)), (0, 2, r(8, 12))];
    let p = vec![(0, 1, 1.0, r(0, 12)), (0, 2, 1.0, r(0, 3))];
    let res = run(&g, &p, &cfg1());
    assert_eq!(res.tied_frames, 0);
    let a = res.all_tracks;
    assert_eq!((a.tp, a.fp, a.fn_), (2, 0, 0));
    assert!(close(a.motp.unwrap(), (3.0 / 8.0 + 4.0 / 12.0) / 2.0));
}

#[test]
fn iou_gate_is_inclusive() {
    // IoU exactly 0.25 matches at thr 0.25 (1 of 4 points).
    let g = vec![(0, 1, r(0, 4))];
    let p = vec![(0, 1, 1.0, r(0, 1))];
    let a = run(&g, &p, &cfg1()).all_tracks;
    assert_eq!(a.tp, 1);
    let a = run(
        &g,
        &p,
        &EvalConfig {
            iou_threshold: 0.3,
            ..cfg1()
        },
    )
    .all_tracks;
    assert_eq!(a.tp, 0);
}

#[test]
fn validity_threshold_drops_small_objects() {
    // GT 2 has 4 points: dropped (no FN). Prediction 8 has 4 points: dropped (no FP).
    let g = vec![(0, 1, r(0, 5)), (0, 2, r(10, 14))];
    let p = vec![(0, 7, 1.0, r(0, 5)), (0, 8, 1.0, r(20, 24))];
    let a = run(&g, &p, &EvalConfig::standard()).all_tracks;
    assert_eq!((a.tp, a.fp, a.fn_), (1, 0, 0));
    // Duplicate indices count once: [0,0,1,2,3] has 4 distinct points → dropped.
    let g = vec![(0, 1, vec![0, 0, 1, 2, 3])];
    let a = run(&g, &[], &EvalConfig::standard()).all_tracks;
    assert_eq!((a.tp, a.fn_), (0, 0));
    assert_eq!(a.mota, None);
}

#[test]
fn no_gt_at_all() {
    let p = vec![(0, 7, 1.0, r(0, 5))];
    let res = run(&[], &p, &cfg1());
    // No GT sequence: nothing is evaluated (predictions of unknown sequences are ignored).
    assert_eq!(res.combined.mota, None);
    let mut gt = GroundTruth::new();
    gt.frame_mut("s", 0);
    let (_, pred) = case(&[], &p);
    let res = evaluate(&gt, &pred, &cfg1()).unwrap();
    let c = &res.combined;
    assert_eq!((c.mota, c.moda, c.best_threshold), (None, None, None));
    assert_eq!((c.samota, c.amota, c.amotp), (0.0, 0.0, 0.0));
    // No GT: recall and MT/ML are undefined; precision is 0 (one prediction, no match).
    assert_eq!(
        (c.fp, c.precision, c.recall, c.mt, c.ml),
        (1, Some(0.0), None, None, None)
    );
}

#[test]
fn mota_can_go_negative() {
    let g = vec![(0, 1, r(0, 5))];
    let p = vec![(0, 1, 1.0, r(10, 15)), (0, 2, 1.0, r(20, 25))];
    let a = run(&g, &p, &cfg1()).all_tracks;
    assert_eq!(a.mota, Some(-2.0));
}

#[test]
fn ratrack2024_protocol() {
    // The first two GT frames (0, 1) and, separately, the first two prediction frames (0, 2)
    // are skipped; unmatched predictions are never FP; predictions are not filtered by size.
    let g: Vec<_> = (0..4).map(|f| (f, 1, r(0, 5))).collect();
    let p = vec![
        (0, 1, 1.0, r(0, 5)),
        (2, 1, 1.0, r(0, 3)),
        (2, 9, 0.5, r(30, 40)),
        (3, 1, 1.0, r(0, 5)),
    ];
    let res = run(&g, &p, &EvalConfig::ratrack2024());
    let a = &res.all_tracks;
    // Frame 2 keeps its GT but not its predictions (FN); frame 3 matches.
    assert_eq!((a.tp, a.fp, a.fn_), (1, 0, 1));
    assert_eq!(res.num_frames, 2);
    // Skipping the first two frames of the union instead (frames 0, 1) keeps frame 2's
    // 3-point cluster, which matches (IoU 3/5).
    let union = EvalConfig {
        skip_per_side: false,
        ..EvalConfig::ratrack2024()
    };
    let a = run(&g, &p, &union).all_tracks;
    assert_eq!((a.tp, a.fp, a.fn_), (2, 0, 0));
    let std = run(&g, &p, &EvalConfig::standard()).all_tracks;
    // Standard: 4 GT; frame 1 has no prediction (FN), frame 2's 3-point cluster is dropped
    // (FN) and its clutter is an FP.
    assert_eq!((std.tp, std.fp, std.fn_), (2, 1, 2));
}

#[test]
fn ratrack2024_fp_only_from_earlier_matches() {
    // Frames 0, 1 (skipped under ratrack2024) hold a GT that nothing tracks.
    // Frame 2: GT A = 0..10; P1 (track 1, conf 0.25) = 0..9 (IoU 0.9), P2 (track 2, conf 0.5)
    // = 0..3 (IoU 0.3). Frames 3..6: GT C = 0..5 tracked by track 2.
    // Pass 0 (all tracks): A-P1, P2 unmatched (FP under standard, ignored under ratrack2024).
    // TP scores [0.5 ×3, 0.25] → sweep thresholds 0.5, 0.5, 0.25. At 0.5 track 1 is removed
    // and A-P2 is matched, which sets P2's `valid` flag; at 0.25 P2 is unmatched again and,
    // flagged, now counts as an FP in ratrack2024 too.
    let mut g = vec![(0, 9, r(100, 105)), (1, 9, r(100, 105)), (2, 1, r(0, 10))];
    let mut p = vec![(2, 1, 0.25, r(0, 9)), (2, 2, 0.5, r(0, 3))];
    for f in 3..6 {
        g.push((f, 2, r(0, 5)));
        p.push((f, 2, 0.5, r(0, 5)));
    }
    // Predictions in the two skipped frames too (ratrack2024 skips each side's first two).
    let mut p_rr = p.clone();
    p_rr.extend([(0, 7, 0.1, r(200, 205)), (1, 7, 0.1, r(200, 205))]);
    let rr = run(
        &g,
        &p_rr,
        &EvalConfig {
            min_points: 1,
            ..EvalConfig::ratrack2024()
        },
    );
    let thr: Vec<f64> = rr.sweep.iter().map(|x| x.threshold).collect();
    assert_eq!(thr, vec![0.5, 0.5, 0.25]);
    assert_eq!(rr.all_tracks.fp, 0);
    let fps: Vec<u64> = rr.sweep.iter().map(|x| x.fp).collect();
    assert_eq!(fps, vec![0, 0, 1]);
    assert_eq!(rr.combined.best_threshold, Some(0.5));
    assert_eq!(rr.combined.mota, Some(1.0));
    let sd = run(&g, &p, &cfg1());
    assert_eq!(sd.all_tracks.fp, 1);
    let fps: Vec<u64> = sd.sweep.iter().map(|x| x.fp).collect();
    assert_eq!(fps, vec![0, 0, 1]);
}

#[test]
fn per_clip_and_combined() {
    let mut gt = GroundTruth::new();
    let mut pred = Predictions::new();
    for f in 0..4 {
        gt.push(
            "a",
            f,
            GtObject {
                id: 1,
                points: r(0, 5),
                class: None,
            },
        );
        pred.push(
            "a",
            f,
            PredObject {
                track_id: 1,
                confidence: 1.0,
                points: r(0, 5),
            },
        );
        gt.push(
            "b",
            f,
            GtObject {
                id: 1,
                points: r(0, 5),
                class: None,
            },
        );
    }
    let res = evaluate(&gt, &pred, &EvalConfig::standard()).unwrap();
    assert_eq!(res.per_clip["a"].mota, Some(1.0));
    assert_eq!(res.per_clip["b"].mota, Some(0.0));
    assert_eq!(res.combined.mota, Some(0.5));
    // Track ids are scoped to a sequence: "a"'s track 1 never matches "b"'s GT.
    assert_eq!(res.combined.tp, 4);
    assert_eq!((res.combined.mt, res.combined.ml), (Some(0.5), Some(0.5)));
}
