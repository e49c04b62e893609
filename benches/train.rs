//! Training steps per second vs inference frames per second, measured in the same run.
//!
//! `cargo bench --bench train` (release). Frames and GT: the golden training set's clip
//! (`tests/fixtures/ratrack-train`, 226–259 points per frame) with its weights; the three
//! pairs are cycled. Measured, interleaved pair by pair so that they share the machine load:
//! * `inference`: the fast path (`RatrackNet::step`, eval mode, BatchNorm folded);
//! * `stage 1 step`: forward in training mode + segmentation loss + backward + Adam;
//! * `stage 2 step`: the same with the full loss;
//!
//! each step in the fast arithmetic (what training runs use) and in the golden one (what the
//! parity tests run), so the speed-up of the fast one is measured in the same run. Each line
//! gives the mean, and the median and minimum over the timed steps (on a shared machine the
//! minimum carries the least of the other tenants' load).
//!
//! The target: a stage-2 step at most 4× an inference frame (10× the floor).
//! Threads as the tools run them: the inference frame on its default pool (`RAYON_NUM_THREADS`,
//! else the idle cores), the training steps as `ratrack-train` runs them.
//! Set `RATRACK_BENCH_STEPS` to change the number of timed steps per configuration (default 9),
//! `RATRACK_BENCH_ARITHMETIC=fast|golden` to time one arithmetic only (for profiling).

use std::path::PathBuf;
use std::time::Instant;

use ratrack::model::{NetOptions, NetState, RatrackNet};
use ratrack::train::golden::GoldenTrainSet;
use ratrack::train::losses::Stage;
use ratrack::train::step::MappingRule;
use ratrack::train::{
    train_step, Adam, AdamConfig, Arithmetic, Pass, StepConfig, TrackState, TrainNet,
};

// The binaries' allocator (src/bin/*), so that the figures are what the tools get.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() {
    // As `ratrack-train` does (`ratrack::util::allocator`).
    ratrack::util::allocator::keep_freed_memory();
    // As `ratrack-train` does; the inference frame runs on its default pool.
    ratrack::train::ops::configure_training_threads();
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
    // (arithmetic, stage) per timed configuration; the fast arithmetic is what training runs
    // use, the golden one what the parity tests run.
    // `RATRACK_BENCH_ARITHMETIC=fast` times only the fast one (for profiling).
    let only = std::env::var("RATRACK_BENCH_ARITHMETIC").ok();
    let configs: Vec<(Arithmetic, Stage)> = [
        (Arithmetic::Fast, Stage::Segmentation),
        (Arithmetic::Fast, Stage::Full),
        (Arithmetic::Golden, Stage::Segmentation),
        (Arithmetic::Golden, Stage::Full),
    ]
    .into_iter()
    .filter(|(a, _)| {
        only.as_deref()
            .is_none_or(|o| format!("{a:?}").eq_ignore_ascii_case(o))
    })
    .collect();
    let mut nets: Vec<TrainNet> = configs
        .iter()
        .map(|&(a, _)| {
            let mut net = TrainNet::load(&weights).unwrap();
            net.arithmetic = a;
            net
        })
        .collect();
    let mut adams: Vec<Adam> = configs
        .iter()
        .map(|_| Adam::new(AdamConfig::default()))
        .collect();
    let mut states: Vec<TrackState> = configs.iter().map(|_| TrackState::default()).collect();
    let mut t_inf = 0f64;
    let mut t = vec![0f64; configs.len()];
    // Each timed step, for the median and the minimum: on a shared machine the mean carries
    // the other tenants' load, the minimum the least of it.
    let mut each_inf: Vec<f64> = Vec::new();
    let mut each: Vec<Vec<f64>> = vec![Vec::new(); configs.len()];
    // Per configuration: forward (with the tracker's index work and the loss), backward, Adam.
    let mut split = vec![[0f64; 3]; configs.len()];
    for k in 0..n + 1 {
        let (a, b) = pair(k);
        let (pc1, pc2) = (&set.frames[a], &set.frames[b]);
        let t0 = Instant::now();
        inf.step(&mut inf_state, pc1, pc2, None).unwrap();
        let d0 = t0.elapsed().as_secs_f64();
        let mut d = vec![0f64; configs.len()];
        let mut ds = vec![[0f64; 3]; configs.len()];
        for (i, &(_, stage)) in configs.iter().enumerate() {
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
            let t2 = Instant::now();
            let g = res.backward().unwrap();
            let t3 = Instant::now();
            adams[i].step(&nets[i], &g).unwrap();
            d[i] = t1.elapsed().as_secs_f64();
            ds[i] = [
                (t2 - t1).as_secs_f64(),
                (t3 - t2).as_secs_f64(),
                t3.elapsed().as_secs_f64(),
            ];
        }
        if k > 0 {
            // The first round warms caches and allocations.
            t_inf += d0;
            t.iter_mut().zip(&d).for_each(|(t, d)| *t += d);
            each_inf.push(d0);
            each.iter_mut().zip(&d).for_each(|(e, d)| e.push(*d));
            for (s, d) in split.iter_mut().zip(&ds) {
                s.iter_mut().zip(d).for_each(|(s, d)| *s += d);
            }
        }
    }
    let per = |x: f64| x / n as f64;
    println!(
        "threads: inference pool {}; training step {} (large products, backbones), candle's element-wise maps CANDLE_NUM_THREADS={}",
        inf.threads(),
        ratrack::train::ops::step_threads(),
        std::env::var("CANDLE_NUM_THREADS").unwrap_or_default()
    );
    println!(
        "inference frame           {:>9.1} ms  ({:.2} frames/s)  median {:.1} ms, min {:.1} ms",
        per(t_inf) * 1e3,
        1.0 / per(t_inf),
        median(&each_inf) * 1e3,
        min(&each_inf) * 1e3
    );
    for (((&(a, stage), &ti), sp), e) in configs.iter().zip(&t).zip(&split).zip(&each) {
        let name = match stage {
            Stage::Segmentation => "stage 1",
            Stage::Full => "stage 2",
        };
        println!(
            "{name} step, {:<7}  {:>9.1} ms  ({:.2} steps/s)  {:.1}x an inference frame",
            format!("{a:?}").to_lowercase(),
            per(ti) * 1e3,
            1.0 / per(ti),
            ti / t_inf
        );
        println!(
            "    median {:.1} ms ({:.1}x the inference median), min {:.1} ms ({:.1}x the inference min)",
            median(e) * 1e3,
            median(e) / median(&each_inf),
            min(e) * 1e3,
            min(e) / min(&each_inf)
        );
        println!(
            "    forward + loss {:.1} ms, backward {:.1} ms, Adam {:.1} ms",
            per(sp[0]) * 1e3,
            per(sp[1]) * 1e3,
            per(sp[2]) * 1e3
        );
    }
}

/// The upper median, as the other benches take it (`v[n / 2]` of the sorted values).
fn median(v: &[f64]) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

fn min(v: &[f64]) -> f64 {
    v.iter().copied().fold(f64::INFINITY, f64::min)
}
