//! Benchmark of ratrack's evaluation against two baselines run on the same data in the same run.
//!
//! `cargo bench --bench eval` generates a deterministic 1,300-frame, 4-clip run, then:
//!
//! 1. **Full sweep vs the plain-Python reference.** ratrack evaluates the full grid (10
//!    validity thresholds × 19 IoU thresholds, each with its 40-point recall sweep,
//!    best-threshold pass and HOTA); `scripts/eval_reference.py` evaluates the same grid on the
//!    same data (written as JSON-lines); the benchmark checks that both give the same numbers
//!    and prints both times and their ratio.
//! 2. **One CLEAR pass vs py-motmetrics.** `scripts/eval_motmetrics.py` builds one
//!    `motmetrics.MOTAccumulator` per clip (distance 1 − point-IoU, NaN below the IoU
//!    threshold: the same gate) and computes the CLEAR metrics at (min points 5, IoU 0.25) with
//!    every track kept; ratrack does the same work with [`eval::clear_pass`] (CLEAR id rules, as
//!    py-motmetrics counts them). The benchmark compares the counts (TP, FP, FN, IDSW, FRAG,
//!    MT/PT/ML, MOTA, MOTP), explains any difference, and prints the time ratio. py-motmetrics
//!    computes no confidence sweep, so it is compared on a single pass, not on the sweep.
//!
//! Environment: `RATRACK_PYTHON` (default `python3`) runs the plain-Python reference (standard
//! library only); `RATRACK_BENCH_PYTHON` (default: the bench venv of `scripts/py-env --bench`)
//! runs the py-motmetrics baseline. A baseline that cannot run is reported as not run, with the
//! reason. `RATRACK_BENCH_PY_GRID=full|cell` runs the reference on the full grid (default) or on
//! the single (5, 0.25) cell, compared with ratrack on that same cell (for quick runs).

#[path = "common/bench_python.rs"]
mod bench_python;

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use ratrack::eval::{self, synth, Counts, EvalConfig, IdRules};

// The binaries' allocator (src/bin/*), so that the figures are what the tools get.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() {
    let spec = synth::SynthSpec::bench();
    let (gt, pred) = synth::generate(&spec);
    let frames: usize = gt.sequences.values().map(|f| f.len()).sum();
    println!(
        "data: {} clips, {frames} frames, {} GT objects, {} predicted objects (seed {})",
        gt.sequences.len(),
        gt.num_objects(),
        pred.num_objects(),
        spec.seed
    );
    let cfg = EvalConfig::standard();
    let mps: Vec<usize> = (1..=10).collect();
    let ious = eval::parse_range("0.05:0.95:0.05").expect("range");

    // ratrack: best of 5.
    let mut best = f64::INFINITY;
    let mut grid = Vec::new();
    for _ in 0..5 {
        let t = Instant::now();
        grid = eval::sweep_grid(
            &gt,
            &pred,
            &cfg,
            &mps,
            &ious,
            eval::OperatingPoint::BestMota,
        )
        .expect("sweep");
        best = best.min(t.elapsed().as_secs_f64());
    }
    let cells = grid.len();
    let sweep_points: usize = grid.iter().map(|g| g.combined.num_sweep_points).sum();
    println!(
        "ratrack full sweep: {cells} (min points, IoU) cells, {sweep_points} recall points in all: {best:.3} s (best of 5) {}",
        if best < 2.0 { "[< 2 s: ok]" } else { "[>= 2 s: TOO SLOW]" }
    );

    let dir = tempfile::tempdir().expect("tempdir");
    let (gp, pp) = (dir.path().join("gt.jsonl"), dir.path().join("pred.jsonl"));
    let mut b = Vec::new();
    eval::jsonl::write_gt(&mut b, &gt).expect("write");
    std::fs::write(&gp, &b).expect("write");
    b.clear();
    eval::jsonl::write_predictions(&mut b, &pred).expect("write");
    std::fs::write(&pp, &b).expect("write");

    println!("\n== baseline 1: plain-Python reference (scripts/eval_reference.py) ==");
    reference_baseline(&gt, &pred, &cfg, &grid, best, &gp, &pp);
    println!("\n== baseline 2: py-motmetrics (scripts/eval_motmetrics.py) ==");
    motmetrics_baseline(&gt, &pred, &gp, &pp);
    println!("\n== 3: the whole report analysis (ratrack-eval --out's work, without writing) ==");
    report_analysis();
}

/// `pipeline::evaluate::run` as `ratrack-eval --out` calls it (both sweeps, breakdowns, 1,000
/// bootstrap resamples with paired comparisons): on the demo's logs (`out/demo`, 4 runs) when
/// `scripts/demo` has been run, else on generated JSON-lines of the demo's size (2 clips × 150
/// frames, 4 runs). Timed on every core and, as the baseline of the parallel split, on one.
fn report_analysis() {
    use ratrack::pipeline::evaluate::{run, EvalRequest};
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let demo = root.join("out/demo");
    let dir = tempfile::tempdir().expect("tempdir");
    let (gt, pred, what): (Vec<_>, Vec<_>, String) = if demo.join("replay").is_dir() {
        let runs = [
            "replay",
            "replay-ratrack-rules",
            "replay-camera-fov",
            "replay-net",
        ];
        let pred: Vec<_> = runs
            .iter()
            .map(|r| demo.join(r))
            .filter(|p| p.is_dir())
            .collect();
        (
            vec![demo.join("replay")],
            pred,
            "the demo's logs (out/demo)".into(),
        )
    } else {
        let spec = synth::SynthSpec {
            sequences: 2,
            frames_per_sequence: 150,
            ..synth::SynthSpec::bench()
        };
        let (g, p) = synth::generate(&spec);
        let gp = dir.path().join("gt.jsonl");
        let mut b = Vec::new();
        eval::jsonl::write_gt(&mut b, &g).expect("write");
        std::fs::write(&gp, &b).expect("write");
        // Four runs: the generated one and three degraded copies (tracks dropped).
        let mut preds = Vec::new();
        for k in 0..4u64 {
            let mut q = p.clone();
            for frames in q.sequences.values_mut() {
                for objs in frames.values_mut() {
                    objs.retain(|o| (o.track_id as u64).wrapping_mul(2654435761) % 7 >= k);
                }
            }
            let pp = dir.path().join(format!("run{k}.jsonl"));
            b.clear();
            eval::jsonl::write_predictions(&mut b, &q).expect("write");
            std::fs::write(&pp, &b).expect("write");
            preds.push(pp);
        }
        let what = "generated JSON-lines, 2 clips x 150 frames (no out/demo: run scripts/demo for the demo's logs)";
        (vec![gp], preds, what.into())
    };
    let req = EvalRequest {
        gt,
        pred: pred.clone(),
        config: EvalConfig::standard(),
        default_sweeps: true,
        ..EvalRequest::default()
    };
    let time = |threads: Option<usize>| -> f64 {
        let mut best = f64::INFINITY;
        for _ in 0..3 {
            let t = Instant::now();
            let rep = match threads {
                None => run(&req, &mut |_| {}),
                Some(n) => rayon::ThreadPoolBuilder::new()
                    .num_threads(n)
                    .build()
                    .expect("pool")
                    .install(|| run(&req, &mut |_| {})),
            }
            .expect("evaluation");
            best = best.min(t.elapsed().as_secs_f64());
            assert_eq!(rep.runs.len(), pred.len());
        }
        best
    };
    let all = time(None);
    let one = time(Some(1));
    println!(
        "data: {what}; {} runs, 10 validity x 19 IoU cells, breakdowns, {} bootstrap resamples",
        pred.len(),
        req.bootstrap.resamples
    );
    println!(
        "ratrack-eval analysis: {all:.2} s on {} threads {}, {one:.2} s on 1 thread ({:.2}x), best of 3",
        rayon::current_num_threads(),
        if all < 5.0 { "[< 5 s: ok]" } else { "[>= 5 s: TOO SLOW]" },
        one / all
    );
}

/// The full sweep (or one cell) against the plain-Python reference.
fn reference_baseline(
    gt: &eval::GroundTruth,
    pred: &eval::Predictions,
    cfg: &EvalConfig,
    grid: &[eval::GridPoint],
    best: f64,
    gp: &Path,
    pp: &Path,
) {
    let py = std::env::var("RATRACK_PYTHON").unwrap_or_else(|_| "python3".into());
    let full = std::env::var("RATRACK_BENCH_PY_GRID").map_or(true, |v| v != "cell");
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/eval_reference.py");
    let mut cmd = Command::new(&py);
    cmd.arg(script)
        .arg("--gt")
        .arg(gp)
        .arg("--pred")
        .arg(pp)
        .arg("--time");
    let (rust_time, what) = if full {
        cmd.args(["--grid-min-points", "1:10", "--grid-iou", "0.05:0.95:0.05"]);
        (best, "full sweep")
    } else {
        cmd.args(["--grid-min-points", "5:5", "--grid-iou", "0.25:0.25"]);
        let mut b1 = f64::INFINITY;
        for _ in 0..5 {
            let t = Instant::now();
            let _ = eval::sweep_grid(gt, pred, cfg, &[5], &[0.25], eval::OperatingPoint::BestMota)
                .expect("sweep");
            b1 = b1.min(t.elapsed().as_secs_f64());
        }
        (b1, "one cell (5, 0.25)")
    };
    println!("running the Python reference ({what}) with {py} ...");
    let t = Instant::now();
    let out = match cmd.output() {
        Ok(o) if o.status.success() => o,
        Ok(o) => {
            println!(
                "baseline not run: the python reference failed: {}",
                String::from_utf8_lossy(&o.stderr)
            );
            return;
        }
        Err(e) => {
            println!("baseline not run: python reference not started ({py}: {e})");
            return;
        }
    };
    let py_time = t.elapsed().as_secs_f64();
    let inner_s = bench_python::inner_seconds(&out, "eval_reference: ");
    // Same numbers?
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("reference JSON");
    let pg = v["grid"].as_array().cloned().unwrap_or_default();
    let mut max_diff = 0.0f64;
    for g in &pg {
        let (m, i) = (
            g["min_points"].as_u64().unwrap_or(0) as usize,
            g["iou_threshold"].as_f64().unwrap_or(0.0),
        );
        if let Some(r) = grid
            .iter()
            .find(|x| x.min_points == m && (x.iou_threshold - i).abs() < 1e-12)
        {
            let rv = serde_json::to_value(&r.combined).expect("json");
            for (k, x) in rv.as_object().into_iter().flatten() {
                if let (Some(a), Some(b)) = (x.as_f64(), g["combined"][k].as_f64()) {
                    max_diff = max_diff.max((a - b).abs());
                }
            }
        }
    }
    println!(
        "python reference ({what}): {py_time:.2} s wall, {} s inside",
        inner_s.map_or("?".into(), |s| format!("{s:.2}"))
    );
    println!(
        "agreement on {} cells: max |difference| = {max_diff:.2e}",
        pg.len()
    );
    let ratio = inner_s.unwrap_or(py_time) / rust_time;
    println!(
        "speed-up (reference evaluation time / ratrack time, same work): {ratio:.0}x {}",
        if ratio >= 50.0 {
            "[>= 50x: ok]"
        } else {
            "[< 50x: NOT MET]"
        }
    );
}

/// One CLEAR pass (every track kept, min points 5, IoU 0.25) against py-motmetrics.
fn motmetrics_baseline(gt: &eval::GroundTruth, pred: &eval::Predictions, gp: &Path, pp: &Path) {
    let cfg = EvalConfig {
        id_rules: IdRules::Clear,
        ..EvalConfig::standard()
    };
    let (mp, thr) = (cfg.min_points, cfg.iou_threshold);
    let reps = 20;
    let mut rust_time = f64::INFINITY;
    let mut c = Counts::default();
    for _ in 0..reps {
        let t = Instant::now();
        c = eval::clear_pass(gt, pred, &cfg).expect("clear pass");
        rust_time = rust_time.min(t.elapsed().as_secs_f64());
    }
    println!(
        "work compared: one CLEAR pass over all {} clips at min points {mp}, IoU >= {thr}, every track kept \
         (validity filter, point IoUs, gated per-frame matching, CLEAR counts); no confidence sweep, no HOTA",
        gt.sequences.len()
    );
    println!("ratrack eval::clear_pass (CLEAR id rules): {rust_time:.4} s (best of {reps})");
    let (py, from) = bench_python::bench_python();
    if let Err(why) = bench_python::check_imports(&py, &["motmetrics", "numpy"]) {
        println!(
            "baseline not run: {why}; {} (interpreter from {from})",
            bench_python::HOW_TO_INSTALL
        );
        return;
    }
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/eval_motmetrics.py");
    let args: Vec<String> = vec![
        "--gt".into(),
        gp.display().to_string(),
        "--pred".into(),
        pp.display().to_string(),
        "--min-points".into(),
        mp.to_string(),
        "--iou".into(),
        thr.to_string(),
        "--repeat".into(),
        "3".into(),
        "--time".into(),
    ];
    println!("running py-motmetrics with {py} ({from}) ...");
    let (out, wall) = match bench_python::run_script(&py, script, &args) {
        Ok(x) => x,
        Err(why) => {
            println!("baseline not run: {why}");
            return;
        }
    };
    let inner = bench_python::inner_seconds(&out, "eval_motmetrics: ");
    let v: serde_json::Value = match serde_json::from_slice(&out.stdout) {
        Ok(v) => v,
        Err(e) => {
            println!("baseline not run: eval_motmetrics.py printed no JSON ({e})");
            return;
        }
    };
    let o = &v["overall"];
    println!(
        "py-motmetrics {}: {wall:.2} s wall for 3 runs, {} s inside (accumulators + compute_many, best of 3; first run {} s)",
        v["motmetrics_version"].as_str().unwrap_or("?"),
        inner.map_or("?".into(), |s| format!("{s:.3}")),
        bench_python::inner_seconds(&out, "eval_motmetrics first run: ")
            .map_or("?".into(), |s| format!("{s:.3}"))
    );
    // Counts side by side.
    let n = |k: &str| o[k].as_f64();
    let rows: [(&str, f64, Option<f64>); 10] = [
        ("GT objects (N)", c.n_gt as f64, n("num_objects")),
        ("TP", c.tp as f64, n("num_detections")),
        ("FP", c.fp as f64, n("num_false_positives")),
        ("FN (misses)", c.fn_ as f64, n("num_misses")),
        ("IDSW", c.ids as f64, n("num_switches")),
        ("FRAG", c.frag as f64, n("num_fragmentations")),
        ("GT trajectories", c.n_traj as f64, n("num_unique_objects")),
        ("MT", c.mt as f64, n("mostly_tracked")),
        ("PT", c.pt as f64, n("partially_tracked")),
        ("ML", c.ml as f64, n("mostly_lost")),
    ];
    println!("{:<18} {:>12} {:>14}", "count", "ratrack", "py-motmetrics");
    let mut differ = Vec::new();
    for (name, r, m) in rows {
        let same = m == Some(r);
        println!(
            "{name:<18} {r:>12} {:>14} {}",
            m.map_or("?".into(), |m| m.to_string()),
            if same { "" } else { "DIFFERS" }
        );
        if !same {
            differ.push(name);
        }
    }
    let mota = c.mota().unwrap_or(f64::NAN);
    // py-motmetrics' MOTP is the mean matched distance, 1 − IoU here.
    let motp = 1.0 - n("motp").unwrap_or(f64::NAN);
    println!(
        "MOTA: ratrack {mota:.6}, py-motmetrics {:.6}; MOTP (mean IoU): ratrack {:.6}, py-motmetrics 1 − motp = {motp:.6}",
        n("mota").unwrap_or(f64::NAN),
        c.motp()
    );
    if differ.is_empty() {
        println!("agreement: every count equal");
    } else {
        println!("disagreement in: {}", differ.join(", "));
        // Frames whose optimal assignment is not unique (ratrack's own diagnostic).
        let ties = eval::evaluate(gt, pred, &cfg).expect("evaluate");
        explain(
            &c,
            &v["optimal_matching_variant"],
            o["num_switches"].as_u64(),
            ties.tied_frames,
            ties.tie_unchecked_frames,
        );
    }
    let ratio = inner.unwrap_or(wall) / rust_time;
    println!(
        "speed-up (py-motmetrics evaluation time / ratrack time, same work: one CLEAR pass): {ratio:.0}x"
    );
}

/// Measured, not asserted: the script also matched the same frames per frame optimally with
/// py-motmetrics' own solver but without CLEAR MOT's "keep the previous partner" step, and
/// counted MT both ways (ratio >= 0.8 as py-motmetrics, > 0.8 as KITTI/ratrack). A count that
/// this variant brings to ratrack's value is explained by that protocol difference.
fn explain(
    c: &Counts,
    var: &serde_json::Value,
    acc_ids: Option<u64>,
    tied: usize,
    tie_unchecked: usize,
) {
    let g = |k: &str| var[k].as_u64();
    if var.is_null() {
        println!("  (no diagnosis: eval_motmetrics.py printed no optimal_matching_variant)");
        return;
    }
    println!(
        "  diagnosis: py-motmetrics' solver on each frame optimally, without CLEAR MOT's keep-the-previous-partner step:"
    );
    let rows = [
        ("TP", c.tp, g("num_detections")),
        ("IDSW", c.ids, g("num_switches")),
        ("FRAG", c.frag, g("num_fragmentations")),
        ("MT (ratio >= 0.8)", c.mt, g("mostly_tracked")),
        (
            "MT (ratio > 0.8)",
            c.mt,
            g("mostly_tracked_ratio_above_0.8"),
        ),
        (
            "PT (ratio > 0.8 rule)",
            c.pt,
            g("partially_tracked_ratio_above_0.8"),
        ),
    ];
    for (name, r, m) in rows {
        println!(
            "    {name:<22} ratrack {r:>6}  variant {:>6} {}",
            m.map_or("?".into(), |m| m.to_string()),
            if m == Some(r) { "= ratrack" } else { "differs" }
        );
    }
    let var_iou = var["mean_iou"].as_f64().unwrap_or(f64::NAN);
    println!(
        "    mean IoU of the matches  ratrack {:.12}  variant {var_iou:.12}; frames with more than one optimal \
         assignment (ratrack's tie check): {tied}, {tie_unchecked} too large to check",
        c.motp()
    );
    println!(
        "  => IDSW/FRAG/TP: py-motmetrics' MOTAccumulator first keeps each GT object's previous partner whenever \
         it is still a candidate (CLEAR MOT's rule) and assigns only the rest; ratrack (metrics.md §3.1) matches \
         every frame optimally (most matches, then the largest IoU sum). Without that step py-motmetrics' own \
         solver gives IDSW {} (accumulator {}, ratrack {}).",
        g("num_switches").map_or("?".into(), |x| x.to_string()),
        acc_ids.map_or("?".into(), |x| x.to_string()),
        c.ids
    );
    if g("num_switches") != Some(c.ids) {
        println!(
            "     The remaining IDSW difference is in the choice among equally good assignments: {} \
             (same TP, same IoU sum to {:.1e}, {tied} frames with tied optima, where solvers may pick differently).",
            if g("num_detections") == Some(c.tp) && (var_iou - c.motp()).abs() < 1e-9 {
                "consistent with ties"
            } else {
                "NOT explained by ties (TP or IoU sum differ)"
            },
            (var_iou - c.motp()).abs()
        );
    }
    if g("mostly_tracked_ratio_above_0.8") == Some(c.mt)
        && g("partially_tracked_ratio_above_0.8") == Some(c.pt)
    {
        println!(
            "  => MT/PT: protocol difference, explained: on the same matching py-motmetrics' rule (MT iff tracked \
             ratio >= 0.8) gives {} MT and KITTI/AB3DMOT's (> 0.8, ratrack's) gives {}.",
            g("mostly_tracked").map_or("?".into(), |x| x.to_string()),
            c.mt
        );
    }
}
