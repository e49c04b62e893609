//! Training steps per second vs inference frames per second, measured in the same run.
//!
//! `cargo bench --bench train` (release). Frames and GT: the golden training set's clip
//! (`tests/fixtures/ratrack-train`, 226–259 points per frame) with its weights; the three
//! pairs are cycled. Measured, interleaved pair by pair so that they share the machine load:
//! * `inference`: the fast path (`RatrackNet::step`, eval mode, BatchNorm folded);
//! * `stage 1 step`: forward in training mode + segmentation loss + backward + Adam;
//! * `stage 2 step`: the same with the full loss.
//!
//! The target: a stage-2 step at most 4× an inference frame (10× the floor).
//! Set `RATRACK_BENCH_STEPS` to change the number of timed steps per configuration (default 9).

use std::path::PathBuf;
use std::time::Instant;

use ratrack::model::{NetOptions, NetState, RatrackNet};
use ratrack::train::golden::GoldenTrainSet;
use ratrack::train::losses::Stage;
use ratrack::train::step::MappingRule;
use ratrack::train::{train_step, Adam, AdamConfig, Pass, StepConfig, TrackState, TrainNet};

fn main() {
    let f = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
    let set = GoldenTrainSet::load(&f.join("ratrack-train"), &f.join("ratrack-forward"))
        .expect("golden set");
    let weights = f.join("ratrack-forward/weights.t7");
    let n: usize = std::env::var("RATRACK_BENCH_STEPS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(9);
    let steps: Vec<_> = set.json["steps"]
        .as_array()
        .unwrap()
        .iter()
        .take(3)
        .cloned()
        .collect();
    let gts: Vec<_> = steps
        .iter()
        .map(|s| set.step_gt(1, s["step"].as_u64().unwrap(), s).unwrap())
        .collect();
    let pair = |k: usize| {
        let s = &steps[k % 3];
        (
            s["pc1_frame"].as_u64().unwrap() as usize,
            s["pc2_frame"].as_u64().unwrap() as usize,
        )
    };
    let inf = RatrackNet::from_weights(&weights, NetOptions::default()).unwrap();
    let mut inf_state = NetState::new(&inf.options);
    let mut nets = [
        TrainNet::load(&weights).unwrap(),
        TrainNet::load(&weights).unwrap(),
    ];
    let mut adams = [
        Adam::new(AdamConfig::default()),
        Adam::new(AdamConfig::default()),
    ];
    let mut states = [TrackState::default(), TrackState::default()];
    let mut t = [0f64; 3];
    for k in 0..n + 1 {
        let (a, b) = pair(k);
        let (pc1, pc2) = (&set.frames[a], &set.frames[b]);
        let t0 = Instant::now();
        inf.step(&mut inf_state, pc1, pc2, None).unwrap();
        let d0 = t0.elapsed().as_secs_f64();
        let mut d = [0f64; 2];
        for (i, stage) in [Stage::Segmentation, Stage::Full].into_iter().enumerate() {
            let cfg = StepConfig {
                stage,
                mapping: MappingRule::Greedy,
                ..StepConfig::default()
            };
            let t1 = Instant::now();
            let res = {
                let mut pass = Pass::new(&mut nets[i], true);
                train_step(&mut pass, &mut states[i], pc1, pc2, &gts[k % 3], &cfg).unwrap()
            };
            let g = res.losses.total.value.backward().unwrap();
            adams[i].step(&nets[i], &g).unwrap();
            d[i] = t1.elapsed().as_secs_f64();
        }
        if k > 0 {
            // The first round warms caches and allocations.
            t[0] += d0;
            t[1] += d[0];
            t[2] += d[1];
        }
    }
    let per = |x: f64| x / n as f64;
    println!(
        "inference frame  {:>9.1} ms  ({:.2} frames/s)",
        per(t[0]) * 1e3,
        1.0 / per(t[0])
    );
    println!(
        "stage 1 step     {:>9.1} ms  ({:.2} steps/s)  {:.1}x an inference frame",
        per(t[1]) * 1e3,
        1.0 / per(t[1]),
        t[1] / t[0]
    );
    println!(
        "stage 2 step     {:>9.1} ms  ({:.2} steps/s)  {:.1}x an inference frame",
        per(t[2]) * 1e3,
        1.0 / per(t[2]),
        t[2] / t[0]
    );
}
