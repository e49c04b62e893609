//! Frames per second of the RaTrack network on 300-point radar frames, with a per-stage split.
//!
//! `cargo bench --bench model` (release). Weights: the golden set's random weights (speed does
//! not depend on their values, only the number of moving points does, and the golden weights'
//! classifier was fitted to call ~40% of synthetic points moving). Frames: a synthetic drive,
//! 220 static points of a persistent world plus 4 moving objects of 20 points.
//!
//! Configurations, all measured in the same run on the same frames:
//! * `parity`: every option off (the original's computation, golden-exact);
//! * `reuse`: pc2's backbone taken from the previous step (identical numbers);
//! * each again with matmuls forced single-threaded (`RAYON_NUM_THREADS=1` for candle's gemm).
//!
//! Set `RATRACK_BENCH_FRAMES` to change the number of timed frames (default 60).

use std::path::Path;
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use ratrack::model::golden::default_golden_dir;
use ratrack::model::network::StageTimes;
use ratrack::model::{NetOptions, NetState, RadarCloud, RatrackNet};

const POINTS: usize = 300;

fn synthetic_drive(frames: usize, seed: u64) -> Vec<RadarCloud> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // A world of static reflectors along a road; the ego drives +x at 4.5 m/s (0.45 m/frame).
    let world: Vec<[f32; 3]> = (0..4000)
        .map(|_| [rng.gen_range(0.0..400.0), rng.gen_range(-25.0..25.0), rng.gen_range(-1.5..3.0)])
        .collect();
    let rcs_world: Vec<f32> = (0..world.len()).map(|_| rng.gen_range(-25.0..10.0)).collect();
    let objs: Vec<([f32; 2], [f32; 2])> = (0..4)
        .map(|_| ([rng.gen_range(10.0..40.0), rng.gen_range(-8.0..8.0)], [rng.gen_range(-1.5..1.5), rng.gen_range(-0.5..0.5)]))
        .collect();
    let v_ego = 4.5f32;
    (0..frames)
        .map(|f| {
            let ego_x = 0.45 * f as f32;
            let mut c = RadarCloud::default();
            let visible: Vec<usize> = (0..world.len())
                .filter(|&i| {
                    let x = world[i][0] - ego_x;
                    x > 2.0 && x < 50.0 && world[i][1].abs() < 0.6 * x
                })
                .collect();
            for _ in 0..POINTS - 80 {
                let i = visible[rng.gen_range(0..visible.len())];
                let p = [world[i][0] - ego_x + rng.gen_range(-0.05..0.05), world[i][1] + rng.gen_range(-0.05..0.05), world[i][2]];
                let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
                c.xyz.push(p);
                c.feat.push([rcs_world[i], -v_ego * p[0] / r + rng.gen_range(-0.1..0.1)]);
            }
            for (o, v) in &objs {
                // v in m/frame over ground; positions relative to the ego, wrapped to stay in view.
                let ox = 10.0 + (o[0] - 10.0 + (v[0] - 0.45) * f as f32).rem_euclid(30.0);
                let oy = o[1] + v[1] * (f % 10) as f32;
                for _ in 0..20 {
                    let p = [ox + rng.gen_range(-2.0..2.0), oy + rng.gen_range(-0.9..0.9), rng.gen_range(-1.0..0.7)];
                    let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
                    c.xyz.push(p);
                    c.feat.push([rng.gen_range(-5.0..15.0), ((v[0] * 10.0 - v_ego) * p[0] + v[1] * 10.0 * p[1]) / r]);
                }
            }
            c
        })
        .collect()
}

struct Result {
    name: String,
    fps: f64,
    ms: f64,
    stages: StageTimes,
    frames: usize,
}

fn run(net: &RatrackNet, frames: &[RadarCloud], name: &str) -> Result {
    let mut state = NetState::new(&net.options);
    let warm = 3;
    let mut stages = StageTimes::default();
    let mut t0 = Instant::now();
    for k in 1..frames.len() {
        if k == warm + 1 {
            t0 = Instant::now();
            stages = StageTimes::default();
        }
        let out = match net.step(&mut state, &frames[k], &frames[k - 1], None) {
            Ok(o) => o,
            Err(e) => panic!("step {k}: {e}"),
        };
        stages.add(&out.timings);
    }
    let n = frames.len() - 1 - warm;
    let secs = t0.elapsed().as_secs_f64();
    Result { name: name.to_string(), fps: n as f64 / secs, ms: secs * 1e3 / n as f64, stages, frames: n }
}

fn main() {
    let dir = default_golden_dir(Path::new(env!("CARGO_MANIFEST_DIR")));
    let weights = dir.join("weights.safetensors");
    let n: usize = std::env::var("RATRACK_BENCH_FRAMES").ok().and_then(|s| s.parse().ok()).unwrap_or(60);
    let frames = synthetic_drive(n + 4, 7);
    let threads = std::env::var("RAYON_NUM_THREADS").ok().and_then(|s| s.parse::<usize>().ok()).unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |p| p.get()));
    println!("RaTrack network, {} timed frames of {POINTS} points, {threads} core(s) available to gemm", n);
    let mut results = Vec::new();
    for (tag, one_thread) in [("", false), (" [gemm 1 thread]", true)] {
        if one_thread {
            // candle reads this per matmul to pick its gemm parallelism.
            std::env::set_var("RAYON_NUM_THREADS", "1");
        }
        for (name, reuse) in [("parity", false), ("reuse", true)] {
            let net = match RatrackNet::from_weights(&weights, NetOptions { reuse_backbone: reuse, ..NetOptions::default() }) {
                Ok(n) => n,
                Err(e) => panic!("{}: {e}", weights.display()),
            };
            results.push(run(&net, &frames, &format!("{name}{tag}")));
        }
    }
    let base = results[0].ms;
    println!("\n{:<28} {:>9} {:>10} {:>16}", "configuration", "frames/s", "ms/frame", "vs parity (2 thr)");
    for r in &results {
        println!("{:<28} {:>9.1} {:>10.2} {:>15.2}x", r.name, r.fps, r.ms, base / r.ms);
    }
    println!("(PyTorch eager on the original code, same kind of 2-core machine, per the model doc: ~660 ms/frame, 1.5 frames/s)");
    for r in &results {
        println!("\nstage split, {} (ms/frame; untimed glue {:.2} ms):", r.name, r.ms - r.stages.total() * 1e3 / r.frames as f64);
        for (stage, s) in r.stages.rows() {
            println!("  {:<36} {:>8.2}", stage, s * 1e3 / r.frames as f64);
        }
    }
}
