//! Deterministic random evaluation data (GT and a tracker's output with misses, partial
//! clusters, splits, id switches, clutter and tied confidences), for benchmarks, property tests
//! and the cross-check against `scripts/eval_reference.py`. Not a radar simulator: it only
//! produces point-index sets with the error patterns a point-cluster tracker makes.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{GroundTruth, GtObject, PredObject, Predictions};

/// Shape of the generated run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SynthSpec {
    pub sequences: usize,
    pub frames_per_sequence: usize,
    /// Objects alive at a time, roughly.
    pub objects: usize,
    pub seed: u64,
}

impl SynthSpec {
    /// The benchmark run: 4 clips, 1,300 frames in all.
    pub fn bench() -> Self {
        Self {
            sequences: 4,
            frames_per_sequence: 325,
            objects: 8,
            seed: 2024,
        }
    }
}

/// Generate GT and predictions. Same spec, same data.
pub fn generate(spec: &SynthSpec) -> (GroundTruth, Predictions) {
    let mut rng = ChaCha8Rng::seed_from_u64(spec.seed);
    let mut gt = GroundTruth::new();
    let mut pred = Predictions::new();
    for s in 0..spec.sequences {
        let seq = format!("clip_{s:02}");
        // Trajectories: (gt id, first frame, last frame, track id, mean size)
        let mut trajs: Vec<(i64, usize, usize, i64, usize)> = Vec::new();
        let n_traj = spec.objects * 3;
        let mut next_track = 1000i64 * (s as i64 + 1);
        for k in 0..n_traj {
            let len = rng.random_range(3..=spec.frames_per_sequence.max(4) / 2 + 3);
            let first = rng.random_range(0..spec.frames_per_sequence);
            let last = (first + len).min(spec.frames_per_sequence - 1);
            next_track += 1;
            trajs.push((
                k as i64 + 1,
                first,
                last,
                next_track,
                rng.random_range(3..25),
            ));
        }
        let mut track_conf: std::collections::HashMap<i64, f64> = Default::default();
        for f in 0..spec.frames_per_sequence {
            let frame = f as u32 + 100;
            gt.frame_mut(&seq, frame);
            let mut next_point = 0u32;
            let mut frame_preds: Vec<PredObject> = Vec::new();
            for t in trajs.iter_mut() {
                if f < t.1 || f > t.2 {
                    continue;
                }
                // The object sometimes vanishes for a frame (occlusion): no GT object at all.
                if rng.random_bool(0.03) {
                    continue;
                }
                let n = (t.4 as i64 + rng.random_range(-2i64..=2)).max(1) as u32;
                let pts: Vec<u32> = (next_point..next_point + n).collect();
                next_point += n + rng.random_range(0..4);
                gt.push(
                    &seq,
                    frame,
                    GtObject {
                        id: t.0,
                        points: pts.clone(),
                        // A class per id, so that the per-class breakdown has two groups.
                        class: Some(if t.0 % 3 == 0 { "Pedestrian" } else { "Car" }.into()),
                    },
                );
                // Tracker behaviour.
                if rng.random_bool(0.12) {
                    continue; // miss
                }
                if rng.random_bool(0.03) {
                    next_track += 1; // id switch / re-initialisation
                    t.3 = next_track;
                }
                let mut cl: Vec<u32> = pts
                    .iter()
                    .copied()
                    .filter(|_| rng.random_bool(0.85))
                    .collect();
                if rng.random_bool(0.3) {
                    // bleed into neighbouring points
                    for _ in 0..rng.random_range(1..4) {
                        cl.push(next_point + rng.random_range(0..3));
                    }
                }
                if cl.is_empty() {
                    continue;
                }
                let conf = *track_conf.entry(t.3).or_insert_with(|| quantised(&mut rng));
                let c = if rng.random_bool(0.1) {
                    0.0
                } else {
                    (conf + rng.random_range(-0.1..0.1)).clamp(0.0, 1.0)
                };
                let c = (c * 100.0).round() / 100.0;
                if cl.len() >= 6 && rng.random_bool(0.05) {
                    // split into two clusters
                    let half = cl.split_off(cl.len() / 2);
                    next_track += 1;
                    frame_preds.push(PredObject {
                        track_id: next_track,
                        confidence: c,
                        points: half,
                    });
                }
                frame_preds.push(PredObject {
                    track_id: t.3,
                    confidence: c,
                    points: cl,
                });
            }
            // Clutter clusters, short-lived tracks.
            for _ in 0..rng.random_range(0..3) {
                let n = rng.random_range(2..9);
                let start = next_point + rng.random_range(0..5);
                next_point = start + n + 1;
                next_track += 1;
                frame_preds.push(PredObject {
                    track_id: next_track,
                    confidence: quantised(&mut rng) * 0.6,
                    points: (start..start + n).collect(),
                });
            }
            // Occasionally merge two predictions (one cluster covering two objects).
            if frame_preds.len() >= 2 && rng.random_bool(0.05) {
                let b = frame_preds.remove(1);
                frame_preds[0].points.extend(b.points);
            }
            *pred.frame_mut(&seq, frame) = frame_preds;
        }
    }
    (gt, pred)
}

fn quantised(rng: &mut ChaCha8Rng) -> f64 {
    (rng.random_range(0.0..1.0f64) * 20.0).round() / 20.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deterministic() {
        let s = SynthSpec {
            sequences: 2,
            frames_per_sequence: 20,
            objects: 3,
            seed: 7,
        };
        assert_eq!(generate(&s), generate(&s));
        let (gt, pred) = generate(&s);
        assert!(gt.num_objects() > 20 && pred.num_objects() > 20);
        crate::eval::validate_gt(&gt, "synth").unwrap();
        crate::eval::validate_predictions(&pred, "synth").unwrap();
    }
}
