//! Classical tracker throughput on 300-point frames (target: >= 5,000 frames/s).
//!
//! `cargo bench --bench tracker`. The scene: an ego driving at 8 m/s, ~220 static returns
//! (clutter with Doppler noise) and 5 moving objects of ~16 points each, 200 frames replayed
//! in order through `classical_tracker(TrackerConfig::default())`. Baselines measured in the
//! same run: cloning the frames (touching the input once) and each stage alone.

use criterion::{black_box, criterion_group, criterion_main, Criterion, Throughput};
use rand::{Rng, SeedableRng};
use ratrack::dataset::RadarPoint;
use ratrack::tracker::classical::classical_tracker;
use ratrack::tracker::dbscan::Dbscan;
use ratrack::tracker::segmentation::DopplerSegmenter;
use ratrack::tracker::{FrameInput, MotionSegmenter, Tracker, TrackerConfig};

const FRAMES: usize = 200;
const POINTS: usize = 300;

fn frames() -> Vec<Vec<RadarPoint>> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let ego = [8.0f64, 0.0];
    let statics: Vec<[f64; 3]> = (0..220)
        .map(|_| {
            let r: f64 = rng.random_range(3.0..60.0);
            let az: f64 = rng.random_range(-1.0..1.0);
            [r * az.cos(), r * az.sin(), rng.random_range(-1.0..2.0)]
        })
        .collect();
    let objs: Vec<([f64; 2], [f64; 2])> = (0..5)
        .map(|k| {
            (
                [12.0 + 6.0 * k as f64, -8.0 + 4.0 * k as f64],
                [rng.random_range(-6.0..6.0), rng.random_range(-3.0..3.0)],
            )
        })
        .collect();
    (0..FRAMES)
        .map(|f| {
            let t = f as f64 * 0.1;
            let mut pts = Vec::with_capacity(POINTS);
            let push = |pts: &mut Vec<RadarPoint>,
                        p: [f64; 3],
                        v_obj: [f64; 2],
                        rng: &mut rand_chacha::ChaCha8Rng| {
                let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
                let v_rc = (p[0] * v_obj[0] + p[1] * v_obj[1]) / r + rng.random_range(-0.05..0.05);
                let v_r = v_rc - (p[0] * ego[0] + p[1] * ego[1]) / r;
                pts.push(RadarPoint {
                    x: p[0] as f32,
                    y: p[1] as f32,
                    z: p[2] as f32,
                    rcs: 1.0,
                    v_r: v_r as f32,
                    v_r_compensated: v_rc as f32,
                    time: 0.0,
                });
            };
            for s in &statics {
                // Static world seen from the moving ego: shift by the travelled distance.
                let p = [s[0] - ego[0] * t % 50.0 + 10.0, s[1], s[2]];
                push(&mut pts, p, [0.0, 0.0], &mut rng);
            }
            while pts.len() < POINTS {
                let k = pts.len() % objs.len();
                let (c0, v) = objs[k];
                let p = [
                    c0[0] + v[0] * t % 20.0 + rng.random_range(-1.0..1.0),
                    c0[1] + rng.random_range(-0.8..0.8),
                    rng.random_range(0.0..1.5),
                ];
                push(&mut pts, p, v, &mut rng);
            }
            pts
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let frames = frames();
    let mut g = c.benchmark_group("tracker_300pt");
    g.throughput(Throughput::Elements(FRAMES as u64));
    g.bench_function("classical_full", |b| {
        b.iter(|| {
            let mut tr = classical_tracker(TrackerConfig::default());
            let mut n = 0;
            for (i, f) in frames.iter().enumerate() {
                let mut input = FrameInput::new(f);
                input.new_sequence = i == 0;
                n += tr.process(&input).map(|r| r.tracks.len()).unwrap_or(0);
            }
            black_box(n)
        })
    });
    g.bench_function("classical_ratrack_rules_500_iters", |b| {
        b.iter(|| {
            let mut tr = classical_tracker(TrackerConfig::ratrack_rules());
            let mut n = 0;
            for (i, f) in frames.iter().enumerate() {
                let mut input = FrameInput::new(f);
                input.new_sequence = i == 0;
                n += tr.process(&input).map(|r| r.tracks.len()).unwrap_or(0);
            }
            black_box(n)
        })
    });
    g.bench_function("stage_segmentation_only", |b| {
        let mut seg = DopplerSegmenter::new(TrackerConfig::default().segmentation);
        b.iter(|| {
            let mut n = 0;
            for f in &frames {
                n += seg
                    .segment(&FrameInput::new(f))
                    .map(|s| s.moving.len())
                    .unwrap_or(0);
            }
            black_box(n)
        })
    });
    g.bench_function("stage_dbscan_all_points_4d", |b| {
        let db = Dbscan::new(1.5, 2).unwrap();
        let feats: Vec<Vec<[f64; 4]>> = frames
            .iter()
            .map(|f| {
                f.iter()
                    .map(|p| {
                        [
                            p.x as f64,
                            p.y as f64,
                            0.5 * p.z as f64,
                            0.5 * p.v_r_compensated as f64,
                        ]
                    })
                    .collect()
            })
            .collect();
        b.iter(|| {
            let mut n = 0;
            for f in &feats {
                n += db.fit(f).map(|r| r.n_clusters).unwrap_or(0);
            }
            black_box(n)
        })
    });
    g.bench_function("baseline_clone_frames", |b| {
        b.iter(|| {
            let mut n = 0;
            for f in &frames {
                n += black_box(f.clone()).len();
            }
            black_box(n)
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
