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
//! * `reuse (default)`: pc2's backbone taken from the previous step (identical numbers; what
//!   `ratrack-replay --tracker ratrack` runs unless `network.reuse_backbone = false`);
//! * each on the default pool (`network.threads = 0`: the cores other processes leave idle) and
//!   on one thread.
//!
//! The interleaved pass runs twice: on the machine as it is, and with one core kept busy by a
//! spinning thread of this process (a stand-in for "other work running"), so that the default
//! threading is compared with one thread under both conditions.
//!
//! The frame's arithmetic is counted, not estimated: the multiply-adds of every dense product
//! the frame ran (`ratrack::model::dense::macs_done`), set against the GFLOP/s of a gemm probe
//! measured in the same run. A scaling table times the network and the classical tracker on
//! 300 to 5,000 points per frame.
//!
//! Set `RATRACK_BENCH_FRAMES` to change the number of timed frames (default 60).

use std::path::Path;
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use ratrack::dataset::RadarPoint;
use ratrack::model::dense::{macs_done, Act, Dense, Mat};
use ratrack::model::golden::default_golden_dir;
use ratrack::model::network::StageTimes;
use ratrack::model::{InputVelocity, NetOptions, NetState, RadarCloud, RatrackNet};
use ratrack::tracker::classical::classical_tracker;
use ratrack::tracker::{FrameInput, Tracker, TrackerConfig};

// The binaries' allocator (src/bin/*), so that the figures are what the tools get.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

const POINTS: usize = 300;

/// The drive as radar points (`v_r` raw, `v_r_compensated` from the ego speed).
fn synthetic_drive(frames: usize, seed: u64, points: usize) -> Vec<Vec<RadarPoint>> {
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
    // 4 objects of points/15 returns each (20 at 300 points), the rest static.
    let per_object = points / 15;
    let push = |c: &mut Vec<RadarPoint>, p: [f32; 3], rcs: f32, v_r: f32| {
        let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        c.push(RadarPoint {
            x: p[0],
            y: p[1],
            z: p[2],
            rcs,
            v_r,
            v_r_compensated: v_r + v_ego * p[0] / r,
            time: 0.0,
        });
    };
    (0..frames)
        .map(|f| {
            let ego_x = 0.45 * f as f32;
            let mut c = Vec::with_capacity(points);
            let visible: Vec<usize> = (0..world.len())
                .filter(|&i| {
                    let x = world[i][0] - ego_x;
                    x > 2.0 && x < 50.0 && world[i][1].abs() < 0.6 * x
                })
                .collect();
            for _ in 0..points - 4 * per_object {
                let i = visible[rng.random_range(0..visible.len())];
                let p = [
                    world[i][0] - ego_x + rng.random_range(-0.05..0.05),
                    world[i][1] + rng.random_range(-0.05..0.05),
                    world[i][2],
                ];
                let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
                let v_r = -v_ego * p[0] / r + rng.random_range(-0.1..0.1);
                push(&mut c, p, rcs_world[i], v_r);
            }
            for (o, v) in &objs {
                // v in m/frame over ground; positions relative to the ego, wrapped to stay in view.
                let ox = 10.0 + (o[0] - 10.0 + (v[0] - 0.45) * f as f32).rem_euclid(30.0);
                let oy = o[1] + v[1] * (f % 10) as f32;
                for _ in 0..per_object {
                    let p = [
                        ox + rng.random_range(-2.0..2.0),
                        oy + rng.random_range(-0.9..0.9),
                        rng.random_range(-1.0..0.7),
                    ];
                    let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
                    let rcs = rng.random_range(-5.0..15.0);
                    push(
                        &mut c,
                        p,
                        rcs,
                        ((v[0] * 10.0 - v_ego) * p[0] + v[1] * 10.0 * p[1]) / r,
                    );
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
    median_ms: f64,
    min_ms: f64,
    objects: f64,
    moving: f64,
    /// Dense multiply-adds per frame.
    macs: f64,
    threads: usize,
}

/// One configuration's accumulators.
struct Run<'a> {
    name: String,
    net: &'a RatrackNet,
    state: NetState,
    stages: StageTimes,
    wall: Vec<f64>,
    objects: usize,
    moving: usize,
    macs: u64,
}

impl<'a> Run<'a> {
    fn new(name: &str, net: &'a RatrackNet) -> Self {
        Run {
            name: name.to_string(),
            net,
            state: NetState::new(&net.options),
            stages: StageTimes::default(),
            wall: Vec::new(),
            objects: 0,
            moving: 0,
            macs: 0,
        }
    }
}

/// All configurations step through the same frames in lockstep (frame k of every
/// configuration, then frame k+1), so that they see the same machine load: on a shared
/// machine, running them one after the other makes their ratios meaningless.
fn run_interleaved(runs: &mut [Run], frames: &[RadarCloud], warm: usize) -> Vec<Result> {
    for k in 1..frames.len() {
        for r in runs.iter_mut() {
            let m0 = macs_done();
            let t = Instant::now();
            let out = match r.net.step(&mut r.state, &frames[k], &frames[k - 1], None) {
                Ok(o) => o,
                Err(e) => panic!("{} step {k}: {e}", r.name),
            };
            let wall = t.elapsed().as_secs_f64();
            let macs = macs_done() - m0;
            if k > warm {
                r.wall.push(wall);
                r.stages.add(&out.timings);
                r.objects += out.clusters.len();
                r.moving += out.moving_idx.len();
                r.macs += macs;
            }
        }
    }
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
                median_ms: w[n / 2] * 1e3,
                min_ms: w[0] * 1e3,
                objects: r.objects as f64 / n as f64,
                moving: r.moving as f64 / n as f64,
                macs: r.macs as f64 / n as f64,
                threads: r.net.threads(),
            }
        })
        .collect()
}

/// A thread of this process that keeps one core busy until dropped.
struct BusyCore {
    stop: Arc<AtomicBool>,
    handle: Option<std::thread::JoinHandle<()>>,
}

impl BusyCore {
    fn start() -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let handle = std::thread::spawn(move || {
            let mut x = 1u64;
            while !flag.load(Ordering::Relaxed) {
                for _ in 0..10_000 {
                    x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
                }
            }
        });
        Self {
            stop,
            handle: Some(handle),
        }
    }
}

impl Drop for BusyCore {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// GFLOP/s of the cost volume's dominant product shape, (16·300 × 256)·(256 × 256), through
/// the network's own dense layer on a pool of `threads` (0 = the default).
fn gemm_probe(threads: usize) -> f64 {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(ratrack::model::network::resolve_threads(threads))
        .build()
        .expect("a thread pool");
    let layer = Dense::from_parts(vec![0.01; 256 * 256], None, 256, 256, Act::Identity).unwrap();
    let x = Mat::from_vec(
        4800,
        256,
        (0..4800 * 256).map(|i| (i % 7) as f32 * 0.1).collect(),
    );
    pool.install(|| {
        std::hint::black_box(layer.matmul(&x).unwrap());
        let reps = 20;
        let t = Instant::now();
        for _ in 0..reps {
            std::hint::black_box(layer.matmul(&x).unwrap());
        }
        let s = t.elapsed().as_secs_f64() / reps as f64;
        2.0 * 4800.0 * 256.0 * 256.0 / s / 1e9
    })
}

/// The same product through candle's `Tensor::matmul` (gemm's own whole-matrix split over
/// `RAYON_NUM_THREADS` threads), the path the layers took before they called gemm directly.
fn candle_probe() -> f64 {
    use candle_core::{Device, Tensor};
    let w = Tensor::from_slice(&vec![0.01f32; 256 * 256], (256, 256), &Device::Cpu).unwrap();
    let data: Vec<f32> = (0..4800 * 256).map(|i| (i % 7) as f32 * 0.1).collect();
    let run = || {
        let x = Tensor::from_slice(&data, (4800, 256), &Device::Cpu).unwrap();
        std::hint::black_box(
            x.matmul(&w)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>(),
        )
        .unwrap();
    };
    run();
    let reps = 20;
    let t = Instant::now();
    for _ in 0..reps {
        run();
    }
    let s = t.elapsed().as_secs_f64() / reps as f64;
    2.0 * 4800.0 * 256.0 * 256.0 / s / 1e9
}

fn print_results(results: &[Result], probe_all: f64, probe_one: f64) {
    let base = results[0].median_ms;
    println!(
        "\n{:<22} {:>7} {:>9} {:>9} {:>10} {:>8} {:>10} {:>12} {:>11}",
        "configuration",
        "threads",
        "frames/s",
        "mean ms",
        "median ms",
        "min ms",
        "vs parity",
        "GFLOP/frame",
        "% of probe"
    );
    for r in results {
        let gflop = 2.0 * r.macs / 1e9;
        let achieved = gflop / (r.ms / 1e3);
        let probe = if r.threads == 1 { probe_one } else { probe_all };
        println!(
            "{:<22} {:>7} {:>9.1} {:>9.2} {:>10.2} {:>8.2} {:>9.2}x {:>12.3} {:>10.0}%",
            r.name,
            r.threads,
            r.fps,
            r.ms,
            r.median_ms,
            r.min_ms,
            base / r.median_ms,
            gflop,
            100.0 * achieved / probe
        );
    }
}

fn print_stages(results: &[Result]) {
    for r in results {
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

fn clouds(frames: &[Vec<RadarPoint>]) -> Vec<RadarCloud> {
    frames
        .iter()
        .map(|f| RadarCloud::from_points(f, InputVelocity::Raw))
        .collect()
}

/// Frame time of the network (backbone reuse, default pool) and of the classical tracker
/// (default config) against points per frame.
fn scaling_table(load: &dyn Fn(bool, usize) -> RatrackNet) {
    println!("\nscaling with points per frame (network: reuse, default pool; classical: default config; medians):");
    println!(
        "{:>7} {:>7} {:>12} {:>12} {:>12} {:>14} {:>10}",
        "points", "frames", "network ms", "x 300 pts", "GFLOP/frame", "classical ms", "x 300 pts"
    );
    let net = load(true, 0);
    let (mut net300, mut cls300) = (0.0, 0.0);
    for (points, n) in [(300usize, 24usize), (600, 16), (1000, 10), (5000, 4)] {
        let drive = synthetic_drive(n + 2, 11, points);
        let cl = clouds(&drive);
        let mut state = NetState::new(&net.options);
        let (mut wall, mut macs) = (Vec::new(), 0u64);
        for k in 1..cl.len() {
            let m0 = macs_done();
            let t = Instant::now();
            net.step(&mut state, &cl[k], &cl[k - 1], None)
                .unwrap_or_else(|e| panic!("{points} points, step {k}: {e}"));
            if k > 1 {
                wall.push(t.elapsed().as_secs_f64() * 1e3);
                macs += macs_done() - m0;
            }
        }
        let mut tracker = classical_tracker(TrackerConfig::default());
        let mut cwall = Vec::new();
        for _rep in 0..5 {
            for (i, f) in drive.iter().enumerate() {
                let mut input = FrameInput::new(f);
                input.new_sequence = i == 0;
                let t = Instant::now();
                tracker
                    .process(&input)
                    .unwrap_or_else(|e| panic!("classical, {points} points: {e}"));
                cwall.push(t.elapsed().as_secs_f64() * 1e3);
            }
        }
        let median = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        let (nm, cm) = (median(&mut wall), median(&mut cwall));
        if points == 300 {
            (net300, cls300) = (nm, cm);
        }
        println!(
            "{:>7} {:>7} {:>12.2} {:>11.2}x {:>12.3} {:>14.3} {:>9.2}x",
            points,
            wall.len(),
            nm,
            nm / net300,
            2.0 * macs as f64 / wall.len() as f64 / 1e9,
            cm,
            cm / cls300
        );
    }
}

fn main() {
    let dir = default_golden_dir(Path::new(env!("CARGO_MANIFEST_DIR")));
    let weights = dir.join("weights.t7");
    let n: usize = std::env::var("RATRACK_BENCH_FRAMES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(60);
    let frames = clouds(&synthetic_drive(n + 4, 7, POINTS));
    println!(
        "RaTrack network, {n} timed frames of {POINTS} points; default pool: RAYON_NUM_THREADS, else the \
         cores other processes leave idle"
    );
    let load = |reuse: bool, threads: usize| match RatrackNet::from_weights(
        &weights,
        NetOptions {
            reuse_backbone: reuse,
            threads,
            ..NetOptions::default()
        },
    ) {
        Ok(n) => n,
        Err(e) => panic!("{}: {e}", weights.display()),
    };
    let names = [
        "parity",
        "reuse (default)",
        "parity [1 thread]",
        "reuse [1 thread]",
    ];
    for busy in [false, true] {
        let _busy = busy.then(BusyCore::start);
        let label = if busy {
            "one core kept busy by a spinning thread"
        } else {
            "machine as it is"
        };
        // Loaded under the condition they run in: the default pool's size is measured then.
        std::thread::sleep(std::time::Duration::from_millis(200));
        let nets = [load(false, 0), load(true, 0), load(false, 1), load(true, 1)];
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let (probe_all, probe_one, probe_candle) =
            (gemm_probe(cores), gemm_probe(1), candle_probe());
        println!(
            "\n== {label}: the default pool has {} thread(s) ==",
            nets[0].threads()
        );
        println!(
            "gemm probe 4800x256x256: {probe_all:.1} GFLOP/s on {cores} threads, {probe_one:.1} GFLOP/s on 1 \
             (candle Tensor::matmul, gemm's own split over RAYON_NUM_THREADS: {probe_candle:.1})"
        );
        let mut runs: Vec<Run> = names
            .iter()
            .zip(&nets)
            .map(|(name, net)| Run::new(name, net))
            .collect();
        let results = run_interleaved(&mut runs, &frames, 3);
        print_results(&results, probe_all, probe_one);
        println!(
            "(frames/s = 1000 / mean wall ms; 'vs parity' compares medians with the first row; GFLOP/frame = 2 x the\n \
             multiply-adds of the frame's dense products, counted; '% of probe' = the frame's GFLOP/s over the probe\n \
             of its thread count; load average now: {})",
            std::fs::read_to_string("/proc/loadavg")
                .unwrap_or_default()
                .trim()
        );
        if !busy {
            print_stages(&results);
        }
    }
    scaling_table(&load);
    println!("\n{}", pytorch_note());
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
