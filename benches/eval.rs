//! Benchmark of the full evaluation sweep against the plain-Python reference.
//!
//! `cargo bench --bench eval` generates a deterministic 1,300-frame, 4-clip run, evaluates the
//! full grid (10 validity thresholds × 19 IoU thresholds, each with its 40-point recall sweep,
//! best-threshold pass and HOTA) with ratrack, then runs `scripts/eval_reference.py` on the
//! same data (the same grid, written as JSON-lines) in the same process run, checks that both
//! give the same numbers, and prints both times and their ratio.
//!
//! Environment: `RATRACK_PYTHON` (default `python3`) picks the interpreter;
//! `RATRACK_BENCH_PY_GRID=full|cell` runs the reference on the full grid (default) or on the
//! single (5, 0.25) cell, compared with ratrack on that same cell (for quick runs).

use std::process::Command;
use std::time::Instant;

use ratrack::eval::{self, synth, EvalConfig};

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
        grid = eval::sweep_grid(&gt, &pred, &cfg, &mps, &ious).expect("sweep");
        best = best.min(t.elapsed().as_secs_f64());
    }
    let cells = grid.len();
    let sweep_points: usize = grid.iter().map(|g| g.combined.num_sweep_points).sum();
    println!(
        "ratrack full sweep: {cells} (min points, IoU) cells, {sweep_points} recall points in all: {best:.3} s (best of 5) {}",
        if best < 2.0 { "[< 2 s: ok]" } else { "[>= 2 s: TOO SLOW]" }
    );

    let py = std::env::var("RATRACK_PYTHON").unwrap_or_else(|_| "python3".into());
    let full = std::env::var("RATRACK_BENCH_PY_GRID").map_or(true, |v| v != "cell");
    let dir = tempfile::tempdir().expect("tempdir");
    let (gp, pp) = (dir.path().join("gt.jsonl"), dir.path().join("pred.jsonl"));
    let mut b = Vec::new();
    eval::jsonl::write_gt(&mut b, &gt).expect("write");
    std::fs::write(&gp, &b).expect("write");
    b.clear();
    eval::jsonl::write_predictions(&mut b, &pred).expect("write");
    std::fs::write(&pp, &b).expect("write");
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/eval_reference.py");
    let mut cmd = Command::new(&py);
    cmd.arg(script)
        .arg("--gt")
        .arg(&gp)
        .arg("--pred")
        .arg(&pp)
        .arg("--time");
    let (rust_time, what) = if full {
        cmd.args(["--grid-min-points", "1:10", "--grid-iou", "0.05:0.95:0.05"]);
        (best, "full sweep")
    } else {
        cmd.args(["--grid-min-points", "5:5", "--grid-iou", "0.25:0.25"]);
        let mut b1 = f64::INFINITY;
        for _ in 0..5 {
            let t = Instant::now();
            let _ = eval::sweep_grid(&gt, &pred, &cfg, &[5], &[0.25]).expect("sweep");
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
                "python reference failed: {}",
                String::from_utf8_lossy(&o.stderr)
            );
            return;
        }
        Err(e) => {
            println!("python reference not run ({py}: {e})");
            return;
        }
    };
    let py_time = t.elapsed().as_secs_f64();
    let inner = String::from_utf8_lossy(&out.stderr);
    let inner_s: Option<f64> = inner
        .lines()
        .find_map(|l| l.strip_prefix("eval_reference: "))
        .and_then(|l| l.trim_end_matches(" s").parse().ok());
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
