//! Frames per second of the RaTrack network on 300-point radar frames, with a per-stage split.
//!
//! `cargo bench --bench model` (release). Weights: the golden set's random weights (speed does
//! not depend on their values, only the number of moving points does, and the golden weights'
//! classifier was fitted to call ~40% of synthetic points moving). Frames: a synthetic drive,
//! 220 static points of a persistent world plus 4 moving objects of 20 points.
//!
//! Configurations, all measured in the same run on the same frames, interleaved frame by frame
//! (so that they share the machine load):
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
        .map(|_| {
            [
                rng.random_range(0.0..400.0),
                rng.random_range(-25.0..25.0),
                rng.random_range(-1.5..3.0),
            ]
        })
        .collect();
    let rcs_world: Vec<f32> = (0..world.len())
        .map(|_| rng.random_range(-25.0..10.0))
        .collect();
    let objs: Vec<([f32; 2], [f32; 2])> = (0..4)
        .map(|_| {
            (
                [rng.random_range(10.0..40.0), rng.random_range(-8.0..8.0)],
                [rng.random_range(-1.5..1.5), rng.random_range(-0.5..0.5)],
            )
        })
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
                let i = visible[rng.random_range(0..visible.len())];
                let p = [
                    world[i][0] - ego_x + rng.random_range(-0.05..0.05),
                    world[i][1] + rng.random_range(-0.05..0.05),
                    world[i][2],
                ];
                let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
                c.xyz.push(p);
                c.feat.push([
                    rcs_world[i],
                    -v_ego * p[0] / r + rng.random_range(-0.1..0.1),
                ]);
            }
            for (o, v) in &objs {
                // v in m/frame over ground; positions relative to the ego, wrapped to stay in view.
                let ox = 10.0 + (o[0] - 10.0 + (v[0] - 0.45) * f as f32).rem_euclid(30.0);
                let oy = o[1] + v[1] * (f % 10) as f32;
                for _ in 0..20 {
                    let p = [
                        ox + rng.random_range(-2.0..2.0),
                        oy + rng.random_range(-0.9..0.9),
                        rng.random_range(-1.0..0.7),
                    ];
                    let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
                    c.xyz.push(p);
                    c.feat.push([
                        rng.random_range(-5.0..15.0),
                        ((v[0] * 10.0 - v_ego) * p[0] + v[1] * 10.0 * p[1]) / r,
                    ]);
                }
            }
            c
        })
        .collect()
}

/// CPU time of the calling thread (ns), from `/proc/thread-self/schedstat` (Linux). On a
/// shared machine this measures the work done regardless of time spent waiting for a core.
fn thread_cpu_ns() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    s.split_whitespace().next()?.parse().ok()
}

struct Result {
    name: String,
    fps: f64,
    ms: f64,
    stages: StageTimes,
    frames: usize,
    cpu_ms: Option<f64>,
    median_ms: f64,
    min_ms: f64,
    objects: f64,
    moving: f64,
}

/// One configuration's accumulators.
struct Run<'a> {
    name: String,
    net: &'a RatrackNet,
    one_thread: bool,
    state: NetState,
    stages: StageTimes,
    wall: Vec<f64>,
    cpu_ns: Option<u64>,
    objects: usize,
    moving: usize,
}

/// All configurations step through the same frames in lockstep (frame k of every
/// configuration, then frame k+1), so that they see the same machine load: on a shared
/// machine, running them one after the other makes their ratios meaningless.
fn run_interleaved(runs: &mut [Run], frames: &[RadarCloud], warm: usize) -> Vec<Result> {
    for k in 1..frames.len() {
        for r in runs.iter_mut() {
            // candle reads this per matmul to pick its gemm parallelism.
            if r.one_thread {
                std::env::set_var("RAYON_NUM_THREADS", "1");
            } else {
                std::env::remove_var("RAYON_NUM_THREADS");
            }
            let c0 = thread_cpu_ns();
            let t = Instant::now();
            let out = match r.net.step(&mut r.state, &frames[k], &frames[k - 1], None) {
                Ok(o) => o,
                Err(e) => panic!("{} step {k}: {e}", r.name),
            };
            let wall = t.elapsed().as_secs_f64();
            let c1 = thread_cpu_ns();
            if k > warm {
                r.wall.push(wall);
                r.stages.add(&out.timings);
                r.objects += out.clusters.len();
                r.moving += out.moving_idx.len();
                r.cpu_ns = match (r.cpu_ns, c0, c1) {
                    (Some(acc), Some(a), Some(b)) => Some(acc + (b - a)),
                    _ => None,
                };
            }
        }
    }
    std::env::remove_var("RAYON_NUM_THREADS");
    runs.iter_mut()
        .map(|r| {
            let n = r.wall.len();
            let total: f64 = r.wall.iter().sum();
            let mut w = r.wall.clone();
            w.sort_by(f64::total_cmp);
            Result {
                name: r.name.clone(),
                fps: n as f64 / total,
                ms: total * 1e3 / n as f64,
                stages: r.stages,
                frames: n,
                cpu_ms: r.cpu_ns.map(|c| c as f64 / 1e6 / n as f64),
                median_ms: w[n / 2] * 1e3,
                min_ms: w[0] * 1e3,
                objects: r.objects as f64 / n as f64,
                moving: r.moving as f64 / n as f64,
            }
        })
        .collect()
}

fn main() {
    let dir = default_golden_dir(Path::new(env!("CARGO_MANIFEST_DIR")));
    let weights = dir.join("weights.t7");
    let n: usize = std::env::var("RATRACK_BENCH_FRAMES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(60);
    let frames = synthetic_drive(n + 4, 7);
    let threads = std::env::var("RAYON_NUM_THREADS")
        .ok()
        .and_then(|s| s.parse::<usize>().ok())
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |p| p.get()));
    println!(
        "RaTrack network, {} timed frames of {POINTS} points, {threads} core(s) available to gemm",
        n
    );
    // Calibration: the cost volume's dominant product, (16·300 × 256) · (256 × 256).
    let probe = |label: &str| {
        let layer = ratrack::model::dense::Dense::from_parts(
            vec![0.01; 256 * 256],
            None,
            256,
            256,
            ratrack::model::dense::Act::Identity,
        )
        .unwrap();
        let x = ratrack::model::dense::Mat::from_vec(
            4800,
            256,
            (0..4800 * 256).map(|i| (i % 7) as f32 * 0.1).collect(),
        );
        let t = Instant::now();
        let reps = 20;
        for _ in 0..reps {
            std::hint::black_box(layer.matmul(&x).unwrap());
        }
        let s = t.elapsed().as_secs_f64() / reps as f64;
        println!(
            "gemm probe{label}: 4800x256x256 in {:.2} ms = {:.1} GFLOP/s",
            s * 1e3,
            2.0 * 4800.0 * 256.0 * 256.0 / s / 1e9
        );
    };
    probe("");
    let mut results = Vec::new();
    std::env::set_var("RAYON_NUM_THREADS", "1");
    probe(" [1 thread]");
    std::env::remove_var("RAYON_NUM_THREADS");
    let load = |reuse: bool| match RatrackNet::from_weights(
        &weights,
        NetOptions {
            reuse_backbone: reuse,
            ..NetOptions::default()
        },
    ) {
        Ok(n) => n,
        Err(e) => panic!("{}: {e}", weights.display()),
    };
    let (parity, reuse) = (load(false), load(true));
    let mut runs: Vec<Run> = [
        ("parity", &parity, false),
        ("reuse", &reuse, false),
        ("parity [gemm 1 thread]", &parity, true),
        ("reuse [gemm 1 thread]", &reuse, true),
    ]
    .into_iter()
    .map(|(name, net, one_thread)| Run {
        name: name.to_string(),
        net,
        one_thread,
        state: NetState::new(&net.options),
        stages: StageTimes::default(),
        wall: Vec::new(),
        cpu_ns: Some(0),
        objects: 0,
        moving: 0,
    })
    .collect();
    results.extend(run_interleaved(&mut runs, &frames, 3));
    let base = results[0].median_ms;
    println!(
        "\n{:<28} {:>9} {:>10} {:>10} {:>8} {:>11} {:>10}",
        "configuration",
        "frames/s",
        "mean ms",
        "median ms",
        "min ms",
        "vs parity",
        "main-thread CPU ms"
    );
    for r in &results {
        println!(
            "{:<28} {:>9.1} {:>10.2} {:>10.2} {:>8.2} {:>10.2}x {:>10}",
            r.name,
            r.fps,
            r.ms,
            r.median_ms,
            r.min_ms,
            base / r.median_ms,
            r.cpu_ms.map_or("n/a".to_string(), |c| format!("{c:.2}"))
        );
    }
    println!("(frames/s = 1000 / mean wall ms; 'vs parity' compares medians with the first row. With gemm on");
    println!(" 1 thread all work runs on the main thread, so its CPU ms is the frame's compute time even when");
    println!(
        " other processes share the cores; load average now: {})",
        std::fs::read_to_string("/proc/loadavg")
            .unwrap_or_default()
            .trim()
    );
    for r in &results {
        if let (true, Some(c)) = (r.name.contains("1 thread"), r.cpu_ms) {
            println!(
                "  {}: {:.1} frames/s of compute on one core (1000 / CPU ms)",
                r.name,
                1000.0 / c
            );
        }
    }
    println!("{}", pytorch_note());
    for r in &results {
        println!(
            "\nstage split, {} (ms/frame; untimed glue {:.2} ms; {:.0} moving points and {:.1} objects per frame):",
            r.name,
            r.ms - r.stages.total() * 1e3 / r.frames as f64,
            r.moving,
            r.objects
        );
        for (stage, s) in r.stages.rows() {
            println!("  {:<36} {:>8.2}", stage, s * 1e3 / r.frames as f64);
        }
    }
}

/// No PyTorch figure is quoted: this benchmark runs no PyTorch implementation of the network
/// (the original RaTrack code is not part of ratrack), so it says so, and whether PyTorch is
/// even importable here.
fn pytorch_note() -> String {
    let py = std::env::var("RATRACK_PYTHON").unwrap_or_else(|_| "python3".into());
    let torch = match std::process::Command::new(&py)
        .args(["-c", "import torch; print(torch.__version__)"])
        .output()
    {
        Ok(o) if o.status.success() => format!(
            "torch {} is importable by {py}",
            String::from_utf8_lossy(&o.stdout).trim()
        ),
        Ok(_) => format!("torch is not importable by {py}"),
        Err(e) => format!("{py} could not be started: {e}"),
    };
    format!(
        "(PyTorch: not measured in this run: the benchmark has no PyTorch implementation of the \
         network to run ({torch}); every ratio above compares configurations measured here)"
    )
}
