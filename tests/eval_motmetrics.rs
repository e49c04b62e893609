//! External cross-check: `ratrack-eval`'s CLEAR counts against py-motmetrics (a library
//! nobody here wrote), through `scripts/eval_motmetrics.py`: one `MOTAccumulator` per clip,
//! the distance 1 − point IoU, NaN below the same IoU gate.
//!
//! Where the matching rules coincide the counts must agree exactly. They coincide when every
//! frame's gated match graph is a set of isolated pairs: then the optimal assignment is
//! unique and CLEAR MOT's "keep the previous partner while it is still a candidate" step picks
//! the same pairs. The compared counts are those both define the same way: TP, FP, FN, IDS
//! (ratrack's `--id-rules clear`, py-motmetrics' switch rule), FRAG (matched runs − 1), MOTA
//! and MOTP (py-motmetrics reports the mean distance, 1 − IoU). MT/PT/ML are left out:
//! py-motmetrics' MT is "tracked ≥ 80 %", KITTI's (ours) "> 80 %".
//!
//! Where they do not coincide, a constructed case shows the documented difference:
//! py-motmetrics keeps a previous correspondence that is still a candidate, AB3DMOT's
//! per-frame optimum (ours) does not.

use std::path::{Path, PathBuf};
use std::process::Command;

use rand::{Rng, SeedableRng};
use ratrack::eval::{self, EvalConfig, GroundTruth, GtObject, IdRules, PredObject, Predictions};
use serde_json::Value;

mod common;

fn script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/eval_motmetrics.py")
}

fn motmetrics(py: &str, gt: &GroundTruth, pred: &Predictions) -> Value {
    let dir = tempfile::tempdir().unwrap();
    let (gp, pp) = (dir.path().join("gt.jsonl"), dir.path().join("pred.jsonl"));
    eval::jsonl::write_gt(&mut std::fs::File::create(&gp).unwrap(), gt).unwrap();
    eval::jsonl::write_predictions(&mut std::fs::File::create(&pp).unwrap(), pred).unwrap();
    let out = Command::new(py)
        .arg(script())
        .args([
            "--gt".as_ref(),
            gp.as_os_str(),
            "--pred".as_ref(),
            pp.as_os_str(),
        ])
        .args(["--min-points", "5", "--iou", "0.25", "--repeat", "1"])
        .output()
        .expect("run python");
    assert!(
        out.status.success(),
        "eval_motmetrics.py failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("eval_motmetrics JSON")
}

/// Random clips whose gated graphs are isolated pairs: every prediction shares points with one
/// GT object at most (its own, or none: a false positive on points of its own). Track ids
/// persist with occasional switches, swaps between objects, misses and gaps.
fn isolated_pairs_case(seed: u64) -> (GroundTruth, Predictions) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let (mut gt, mut pred) = (GroundTruth::new(), Predictions::new());
    for clip in 0..3 {
        let seq = format!("clip{clip}");
        let n_obj = rng.random_range(2..6usize);
        // The track id each GT object is currently followed by.
        let mut track_of: Vec<i64> = (0..n_obj as i64).map(|i| 100 + i).collect();
        let mut next_track = 200;
        for frame in 0..40u32 {
            let mut next_point = 0u32;
            let mut take = |n: u32| {
                let p: Vec<u32> = (next_point..next_point + n).collect();
                next_point += n + 1;
                p
            };
            if rng.random_bool(0.05) {
                // Two objects swap their tracks.
                track_of.swap(0, n_obj - 1);
            }
            for (o, track) in track_of.iter_mut().enumerate() {
                if rng.random_bool(0.1) {
                    continue; // not in this frame
                }
                let pts = take(rng.random_range(3..15));
                gt.push(
                    &seq,
                    frame,
                    GtObject {
                        id: o as i64,
                        points: pts.clone(),
                        class: None,
                    },
                );
                if rng.random_bool(0.15) {
                    continue; // missed
                }
                if rng.random_bool(0.04) {
                    *track = next_track; // a new track takes over: an id switch
                    next_track += 1;
                }
                // A part of the object's points plus a few of its own: IoU from ~0.2 to 1.
                let keep = rng.random_range(pts.len() / 3..=pts.len()).max(1);
                let mut p: Vec<u32> = pts[..keep].to_vec();
                p.extend(take(rng.random_range(0..5)));
                pred.push(
                    &seq,
                    frame,
                    PredObject {
                        track_id: *track,
                        confidence: 0.5,
                        points: p,
                    },
                );
            }
            for k in 0..rng.random_range(0..3) {
                let n = rng.random_range(3..10);
                pred.push(
                    &seq,
                    frame,
                    PredObject {
                        track_id: 900 + k,
                        confidence: 0.5,
                        points: take(n),
                    },
                );
            }
        }
    }
    (gt, pred)
}

fn clear_cfg() -> EvalConfig {
    EvalConfig {
        id_rules: IdRules::Clear,
        ..EvalConfig::standard()
    }
}

fn u(v: &Value, k: &str) -> u64 {
    v[k].as_u64()
        .unwrap_or_else(|| panic!("{k} is not a count: {v}"))
}

#[test]
fn clear_counts_agree_with_py_motmetrics_where_the_rules_coincide() {
    let Some(py) = common::python("the py-motmetrics cross-check") else {
        return;
    };
    let mut total_ids = 0;
    for seed in 0..4 {
        let (gt, pred) = isolated_pairs_case(seed);
        let c = eval::clear_pass(&gt, &pred, &clear_cfg()).unwrap();
        let mm = motmetrics(&py, &gt, &pred);
        let o = &mm["overall"];
        let ours = (c.tp, c.fp, c.fn_, c.ids, c.frag, c.n_gt);
        let theirs = (
            u(o, "num_detections"),
            u(o, "num_false_positives"),
            u(o, "num_misses"),
            u(o, "num_switches"),
            u(o, "num_fragmentations"),
            u(o, "num_objects"),
        );
        assert_eq!(ours, theirs, "seed {seed}: (TP, FP, FN, IDS, FRAG, N)");
        let mota = 1.0 - (c.fn_ + c.fp + c.ids) as f64 / c.n_gt as f64;
        assert!(
            (mota - o["mota"].as_f64().unwrap()).abs() < 1e-12,
            "seed {seed}: MOTA"
        );
        let motp = c.sum_iou / c.tp as f64;
        assert!(
            (motp - (1.0 - o["motp"].as_f64().unwrap())).abs() < 1e-12,
            "seed {seed}: MOTP {motp} vs 1 - {}",
            o["motp"]
        );
        // The same per clip.
        for clip in gt.sequences.keys() {
            let m = &mm["per_clip"][clip];
            let mut one_clip = gt.clone();
            one_clip.retain_sequences(std::slice::from_ref(clip));
            let one = eval::clear_pass(&one_clip, &pred, &clear_cfg()).unwrap();
            assert_eq!(
                (one.tp, one.fp, one.fn_, one.ids),
                (
                    u(m, "num_detections"),
                    u(m, "num_false_positives"),
                    u(m, "num_misses"),
                    u(m, "num_switches")
                ),
                "seed {seed} clip {clip}"
            );
        }
        total_ids += c.ids;
        assert!(
            c.tp > 100 && c.fp > 10 && c.fn_ > 10,
            "a case worth checking: {c:?}"
        );
    }
    assert!(total_ids > 0, "the cases must contain id switches");
}

/// The documented difference: in frame 1 the GT's previous partner (track 1) is still a
/// candidate (IoU 0.3 ≥ 0.25), so py-motmetrics keeps it; the per-frame optimum takes track 2
/// (IoU 0.9), which is an id switch under the CLEAR counting.
#[test]
fn py_motmetrics_keeps_a_previous_partner_the_optimum_drops() {
    let Some(py) = common::python("the py-motmetrics cross-check") else {
        return;
    };
    let r = |a: u32, b: u32| (a..b).collect::<Vec<u32>>();
    let mut gt = GroundTruth::new();
    let mut pred = Predictions::new();
    let g = |points| GtObject {
        id: 1,
        points,
        class: None,
    };
    let p = |track_id, points| PredObject {
        track_id,
        confidence: 0.5,
        points,
    };
    gt.push("s", 0, g(r(0, 10)));
    pred.push("s", 0, p(1, r(0, 10)));
    // Frame 1: track 1 holds 4 of the GT's 10 points and 3 others (IoU 4/13 = 0.31, still a
    // candidate); track 2 holds 9 of them (IoU 0.9).
    gt.push("s", 1, g(r(0, 10)));
    pred.push("s", 1, p(1, [r(0, 4), r(20, 23)].concat()));
    pred.push("s", 1, p(2, r(1, 10)));
    let c = eval::clear_pass(&gt, &pred, &clear_cfg()).unwrap();
    assert_eq!(
        (c.tp, c.fp, c.ids),
        (2, 1, 1),
        "ours: the optimum switches to track 2"
    );
    let o = &motmetrics(&py, &gt, &pred)["overall"];
    assert_eq!(
        (
            u(o, "num_detections"),
            u(o, "num_false_positives"),
            u(o, "num_switches")
        ),
        (2, 1, 0),
        "py-motmetrics keeps track 1"
    );
}
