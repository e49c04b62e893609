//! Classical tracker throughput on 300-point frames (target: >= 5,000 frames/s).
//!
//! `cargo bench --bench tracker`. The scene: an ego driving at 8 m/s, ~220 static returns
//! (clutter with Doppler noise) and 5 moving objects of ~16 points each, 200 frames replayed
//! in order through `classical_tracker(TrackerConfig::default())`. Baselines measured in the
//! same run: cloning the frames (touching the input once) and each stage alone (criterion),
//! then what a Python user would run for the two heavy stages, on the same frames:
//! scikit-learn's `DBSCAN` (same eps, min_samples and features as ratrack's clustering) and a
//! NumPy log-domain Sinkhorn with mutual best and the gate (same iterations, tolerance,
//! temperature and dustbin as ratrack's matcher), run by `scripts/tracker_baseline.py` on the
//! exact DBSCAN inputs and affinity matrices that ratrack's tracker produced. ratrack's
//! `Dbscan::fit` and `SinkhornMatcher` are timed on the same inputs; the benchmark prints
//! ms/frame for both, their ratio, and checks that scikit-learn's labels and the NumPy matches
//! equal ratrack's. That baseline needs scikit-learn and NumPy (`scripts/py-env --bench`,
//! or `RATRACK_BENCH_PYTHON`); without them it says it was not run and why.

#[path = "common/bench_python.rs"]
mod bench_python;

use std::sync::{Arc, Mutex};
use std::time::Instant;

use criterion::{black_box, criterion_group, Criterion, Throughput};
use nalgebra::DMatrix;
use rand::{Rng, SeedableRng};
use ratrack::dataset::RadarPoint;
use ratrack::tracker::assignment::Matcher;
use ratrack::tracker::classical::classical_tracker;
use ratrack::tracker::classical::{matcher_from_config, WeightedDbscanClusterer};
use ratrack::tracker::dbscan::Dbscan;
use ratrack::tracker::segmentation::DopplerSegmenter;
use ratrack::tracker::{Clusterer, FrameResult, Pipeline, Segmentation, TrackerError};
use ratrack::tracker::{FrameInput, MotionSegmenter, Tracker, TrackerConfig};

// The binaries' allocator (src/bin/*), so that the figures are what the tools get.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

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
            black_box(tracked_objects(&mut tr, &frames))
        })
    });
    // The default minus id keeping (`[id_keeping]` off): what the cluster split costs.
    g.bench_function("classical_id_keeping_off", |b| {
        b.iter(|| {
            let mut tr = classical_tracker(TrackerConfig {
                id_keeping: ratrack::tracker::id_keeping::IdKeepingConfig::off(),
                ..TrackerConfig::default()
            });
            black_box(tracked_objects(&mut tr, &frames))
        })
    });
    g.bench_function("classical_ratrack_rules_500_iters", |b| {
        b.iter(|| {
            let mut tr = classical_tracker(TrackerConfig::ratrack_rules());
            black_box(tracked_objects(&mut tr, &frames))
        })
    });
    g.bench_function("ab3dmot_full", |b| {
        b.iter(|| {
            let mut tr = ratrack::tracker::ab3dmot::Ab3dmotTracker::new(TrackerConfig::default());
            black_box(tracked_objects(&mut tr, &frames))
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

fn main() {
    benches();
    Criterion::default().configure_from_args().final_summary();
    println!(
        "\n== baseline: scikit-learn DBSCAN + NumPy Sinkhorn (scripts/tracker_baseline.py) =="
    );
    let frames = frames();
    for (name, cfg) in [
        ("default config", TrackerConfig::default()),
        (
            "RaTrack rules (500 iterations)",
            TrackerConfig::ratrack_rules(),
        ),
    ] {
        python_baseline(name, cfg, &frames);
    }
}

/// One pass of `tr` over `frames` (a new sequence at the first): the tracked objects reported.
fn tracked_objects(tr: &mut dyn Tracker, frames: &[Vec<RadarPoint>]) -> usize {
    let mut n = 0;
    for (i, f) in frames.iter().enumerate() {
        let mut input = FrameInput::new(f);
        input.new_sequence = i == 0;
        n += tr.process(&input).map(|r| r.tracks.len()).unwrap_or(0);
    }
    n
}

/// Per frame: the DBSCAN features ratrack clustered and the affinity matrix it matched.
#[derive(Default)]
struct StageLog {
    features: Vec<Vec<[f64; 4]>>,
    affinity: Vec<DMatrix<f64>>,
}

/// ratrack's clusterer, recording the DBSCAN input of every frame.
struct RecordingClusterer {
    inner: WeightedDbscanClusterer,
    log: Arc<Mutex<StageLog>>,
}

impl Clusterer for RecordingClusterer {
    fn cluster(
        &self,
        frame: &FrameInput,
        seg: &Segmentation,
    ) -> Result<Vec<Vec<usize>>, TrackerError> {
        let (_, f) = self.inner.features(frame, seg);
        self.log.lock().unwrap().features.push(f);
        self.inner.cluster(frame, seg)
    }
}

/// ratrack's matcher, recording the affinity matrix of every frame.
struct RecordingMatcher {
    inner: Box<dyn Matcher + Send>,
    log: Arc<Mutex<StageLog>>,
}

impl Matcher for RecordingMatcher {
    fn match_affinity(&self, affinity: &DMatrix<f64>) -> Vec<Option<usize>> {
        self.log.lock().unwrap().affinity.push(affinity.clone());
        self.inner.match_affinity(affinity)
    }
}

fn run_tracker(tr: &mut Pipeline, frames: &[Vec<RadarPoint>]) -> Vec<FrameResult> {
    frames
        .iter()
        .enumerate()
        .map(|(i, f)| {
            let mut input = FrameInput::new(f);
            input.new_sequence = i == 0;
            tr.process(&input).expect("tracker")
        })
        .collect()
}

/// Best of `reps` wall times of `f`, in seconds.
fn best_of(reps: usize, mut f: impl FnMut() -> usize) -> f64 {
    let mut best = f64::INFINITY;
    for _ in 0..reps {
        let t = Instant::now();
        black_box(f());
        best = best.min(t.elapsed().as_secs_f64());
    }
    best
}

fn python_baseline(name: &str, cfg: TrackerConfig, frames: &[Vec<RadarPoint>]) {
    println!("\n-- {name} --");
    // 1. Record the DBSCAN inputs and affinity matrices of ratrack's own run.
    let log = Arc::new(Mutex::new(StageLog::default()));
    let mut tr = classical_tracker(cfg.clone());
    tr.clusterer = Box::new(RecordingClusterer {
        inner: WeightedDbscanClusterer {
            cfg: cfg.clustering.clone(),
        },
        log: log.clone(),
    });
    tr.matcher = Box::new(RecordingMatcher {
        inner: matcher_from_config(&cfg),
        log: log.clone(),
    });
    run_tracker(&mut tr, frames);
    let log = std::mem::take(&mut *log.lock().unwrap());
    assert_eq!(log.features.len(), frames.len());
    assert_eq!(log.affinity.len(), frames.len());

    // 2. ratrack on exactly those inputs.
    let c = &cfg.clustering;
    let a = &cfg.association;
    let db = Dbscan::new(c.eps, c.min_samples).expect("dbscan");
    let matcher = matcher_from_config(&cfg);
    let sk = ratrack::tracker::SinkhornMatcher {
        dustbin_score: a.dustbin_score,
        iterations: a.sinkhorn_iterations,
        tolerance: a.sinkhorn_tolerance,
        temperature: a.temperature,
        min_affinity: a.min_affinity,
    };
    let labels: Vec<Vec<i32>> = log
        .features
        .iter()
        .map(|f| db.fit(f).expect("dbscan").labels)
        .collect();
    let matches: Vec<Vec<Option<usize>>> = log
        .affinity
        .iter()
        .map(|m| matcher.match_affinity(m))
        .collect();
    let iterations: Vec<usize> = log
        .affinity
        .iter()
        .map(|m| {
            if m.nrows() == 0 || m.ncols() == 0 {
                0
            } else {
                sk.transport(m).iterations
            }
        })
        .collect();
    let reps = 10;
    let r_db = best_of(reps, || {
        log.features
            .iter()
            .map(|f| db.fit(f).map(|r| r.n_clusters).unwrap_or(0))
            .sum()
    });
    let r_sk = best_of(reps, || {
        log.affinity
            .iter()
            .map(|m| matcher.match_affinity(m).iter().flatten().count())
            .sum()
    });
    let r_full = best_of(5, || {
        let mut tr = classical_tracker(cfg.clone());
        run_tracker(&mut tr, frames)
            .iter()
            .map(|r| r.tracks.len())
            .sum()
    });
    let nf = frames.len() as f64;
    let points: usize = log.features.iter().map(|f| f.len()).sum();
    let mats = log.affinity.iter().filter(|m| !m.is_empty()).count();
    let shapes = log
        .affinity
        .iter()
        .map(|m| m.nrows() * m.ncols())
        .sum::<usize>() as f64
        / mats.max(1) as f64;
    println!(
        "inputs from ratrack's run: {} frames, {:.1} moving points/frame clustered (eps {}, min_samples {}, \
         features [x, y, {}·z, {}·v]); {mats} non-empty affinity matrices, {shapes:.1} entries on average \
         (Sinkhorn: {} iterations max, tolerance {}, temperature {}, dustbin {}); {} Sinkhorn iterations run in all",
        frames.len(),
        points as f64 / nf,
        c.eps,
        c.min_samples,
        c.position_weights[2],
        c.velocity_weight,
        a.sinkhorn_iterations,
        a.sinkhorn_tolerance,
        a.temperature,
        a.dustbin_score,
        iterations.iter().sum::<usize>()
    );
    if c.position_weights[0] != 1.0 || c.position_weights[1] != 1.0 {
        println!("  (x, y weights {:?})", &c.position_weights[..2]);
    }
    println!(
        "ratrack: DBSCAN {:.4} ms/frame, Sinkhorn matcher {:.4} ms/frame (best of {reps}); \
         whole classical tracker {:.4} ms/frame (best of 5)",
        r_db * 1e3 / nf,
        r_sk * 1e3 / nf,
        r_full * 1e3 / nf
    );

    // 3. The Python baseline on the same inputs.
    let (py, from) = bench_python::bench_python();
    if let Err(why) = bench_python::check_imports(&py, &["sklearn", "numpy"]) {
        println!(
            "baseline not run: {why}; {} (interpreter from {from})",
            bench_python::HOW_TO_INSTALL
        );
        return;
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let input = dir.path().join("tracker_stages.json");
    let json_frames: Vec<serde_json::Value> = (0..frames.len())
        .map(|k| {
            let m = &log.affinity[k];
            let aff: Vec<f64> = (0..m.nrows())
                .flat_map(|i| (0..m.ncols()).map(move |j| m[(i, j)]))
                .collect();
            serde_json::json!({
                "features": log.features[k],
                "labels": labels[k],
                "affinity_shape": [m.nrows(), m.ncols()],
                "affinity": aff,
                "matches": matches[k],
                "iterations": iterations[k],
            })
        })
        .collect();
    let doc = serde_json::json!({
        "dbscan": {"eps": c.eps, "min_samples": c.min_samples},
        "sinkhorn": {
            "iterations": a.sinkhorn_iterations,
            "tolerance": a.sinkhorn_tolerance,
            "temperature": a.temperature,
            "dustbin_score": a.dustbin_score,
            "min_affinity": a.min_affinity,
        },
        "frames": json_frames,
    });
    std::fs::write(&input, serde_json::to_vec(&doc).expect("json")).expect("write");
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/tracker_baseline.py");
    let args = vec!["--input".to_string(), input.display().to_string()];
    let out = match bench_python::run_script(&py, script, &args) {
        Ok((o, _)) => o,
        Err(why) => {
            println!("baseline not run: {why}");
            return;
        }
    };
    let v: serde_json::Value = match serde_json::from_slice(&out.stdout) {
        Ok(v) => v,
        Err(e) => {
            println!("baseline not run: tracker_baseline.py printed no JSON ({e})");
            return;
        }
    };
    let p_db = v["dbscan_s"].as_f64().unwrap_or(f64::NAN);
    let p_sk = v["sinkhorn_s"].as_f64().unwrap_or(f64::NAN);
    println!(
        "python ({py}, scikit-learn {}, NumPy {}): DBSCAN {:.4} ms/frame, Sinkhorn {:.4} ms/frame (best of {})",
        v["sklearn_version"].as_str().unwrap_or("?"),
        v["numpy_version"].as_str().unwrap_or("?"),
        p_db * 1e3 / nf,
        p_sk * 1e3 / nf,
        v["repeat"]
    );
    let diff = |k: &str| v[k].as_array().cloned().unwrap_or_default();
    let (ld, md, id) = (
        diff("label_mismatch_frames"),
        diff("match_mismatch_frames"),
        diff("iteration_mismatch_frames"),
    );
    println!(
        "agreement: DBSCAN labels equal in {}/{} frames, matches equal in {}/{} frames, \
         Sinkhorn iteration counts equal in {}/{} frames (NumPy ran {} iterations in all)",
        frames.len() - ld.len(),
        frames.len(),
        frames.len() - md.len(),
        frames.len(),
        frames.len() - id.len(),
        frames.len(),
        v["sinkhorn_iterations"]
    );
    for (what, d) in [("labels", &ld), ("matches", &md), ("iterations", &id)] {
        if !d.is_empty() {
            let first: Vec<String> = d.iter().take(10).map(|x| x.to_string()).collect();
            println!(
                "  {what} differ in frames {}{}",
                first.join(", "),
                if d.len() > 10 { ", ..." } else { "" }
            );
        }
    }
    println!(
        "speed-up (python time / ratrack time, same inputs): DBSCAN {:.1}x, Sinkhorn {:.1}x, both stages {:.1}x; \
         python's two stages / ratrack's whole tracker (which also segments, builds affinities, manages tracks): {:.1}x",
        p_db / r_db,
        p_sk / r_sk,
        (p_db + p_sk) / (r_db + r_sk),
        (p_db + p_sk) / r_full
    );
}
