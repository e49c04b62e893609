//! Golden parity: the 6-frame sequence of `shared/golden/ratrack-forward` through the port,
//! every captured tensor within the README's tolerances, every index exact.
//!
//! The golden directory is `$CARGO_MANIFEST_DIR/../shared/golden/ratrack-forward`, or
//! `$RATRACK_GOLDEN`.

use std::path::Path;

use ratrack::model::golden::{compare, default_golden_dir, format_table, GoldenSet};
use ratrack::model::{NetOptions, RatrackNet};

fn check(weights: &str, options: NetOptions) {
    let dir = default_golden_dir(Path::new(env!("CARGO_MANIFEST_DIR")));
    let set = GoldenSet::load(&dir).unwrap();
    let net = RatrackNet::from_weights(&dir.join(weights), options).unwrap();
    let run = set.run(&net).unwrap();
    let rows = compare(&set, &run).unwrap();
    println!("{weights}:\n{}", format_table(&rows));
    // 116 tensors + 8 step-3 internals + 5 cluster lists + max_id.
    assert!(rows.len() >= 130, "only {} rows compared", rows.len());
    let failed: Vec<_> = rows.iter().filter(|r| !r.pass).map(|r| format!("{} ({:.3e})", r.name, r.scaled)).collect();
    assert!(failed.is_empty(), "parity failures with {weights}: {failed:?}");
}

#[test]
fn golden_sequence_matches_every_tensor() {
    check("weights.safetensors", NetOptions::default());
}

/// The original checkpoint format (zip-pickle `state_dict`) gives the same results.
#[test]
fn golden_sequence_from_the_t7_checkpoint() {
    check("weights.t7", NetOptions::default());
}

/// Reusing the previous frame's backbone for pc2 changes no number.
#[test]
fn backbone_reuse_keeps_parity() {
    check("weights.safetensors", NetOptions { reuse_backbone: true, ..NetOptions::default() });
}

/// The network behind the `Tracker` trait (what `ratrack-replay --tracker ratrack` runs)
/// reproduces the golden track ids and clusters; the first frame of a clip only seeds pc2.
#[test]
fn tracker_trait_reproduces_golden_ids() {
    use ratrack::dataset::RadarPoint;
    use ratrack::tracker::{build_tracker, FrameInput, TrackerConfig, TrackerKind, TrackerOptions};

    let dir = default_golden_dir(Path::new(env!("CARGO_MANIFEST_DIR")));
    let set = GoldenSet::load(&dir).unwrap();
    let weights = dir.join("weights.t7");
    let mut tracker = build_tracker(TrackerKind::Ratrack, TrackerConfig::ratrack_rules(), &TrackerOptions { weights: Some(&weights) }).unwrap();
    assert_eq!(tracker.name(), "ratrack");
    for (k, f) in set.frames.iter().enumerate() {
        let pts: Vec<RadarPoint> = f
            .xyz
            .iter()
            .zip(&f.feat)
            .map(|(p, q)| RadarPoint { x: p[0], y: p[1], z: p[2], rcs: q[0], v_r: q[1], v_r_compensated: 0.0, time: 0.0 })
            .collect();
        let input = FrameInput { points: &pts, ego_motion: None, new_sequence: k == 0, dt_s: None };
        let r = tracker.process(&input).unwrap();
        assert_eq!(r.moving_score.len(), pts.len());
        if k == 0 {
            assert!(r.tracks.is_empty() && r.clusters.is_empty());
            continue;
        }
        let want: Vec<u64> = set.expected[&format!("frame{k}.track_ids")].to_vec1::<i64>().unwrap().into_iter().map(|x| x as u64).collect();
        assert_eq!(r.tracks.iter().map(|t| t.id).collect::<Vec<_>>(), want, "frame {k}");
        assert_eq!(r.clusters, set.clusters.iter().find(|(kk, _)| *kk == k).unwrap().1, "frame {k}");
        assert_eq!(r.scene_flow.as_ref().map(Vec::len), Some(pts.len()));
    }
    // A clip boundary resets the GRU and the objects: the next frame is again only a seed.
    let pts: Vec<RadarPoint> = Vec::new();
    let r = tracker.process(&FrameInput { points: &pts, ego_motion: None, new_sequence: true, dt_s: None }).unwrap();
    assert!(r.tracks.is_empty());
    // Without weights the ratrack tracker is a clear error, not a panic.
    assert!(build_tracker(TrackerKind::Ratrack, TrackerConfig::ratrack_rules(), &TrackerOptions { weights: None }).is_err());
}
