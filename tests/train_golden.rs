//! Golden parity of the training step: the original's stage-1 and stage-2 steps
//! (`tests/fixtures/ratrack-train`, weights from `tests/fixtures/ratrack-forward`) through
//! `ratrack::train`, compared with the README's tolerances.
//!
//! * every integer field (moving points, DBSCAN labels, clusters, track ids, `indices1`,
//!   mappings, affinity GT, no-grad sets, Adam steps, `num_batches_tracked`, dtypes) exact at
//!   all six steps;
//! * step 1 of each stage (stage 2 from `stage2_start.safetensors`) within the sharp and
//!   per-parameter tolerances; the one exception is bounded instead of strict: the element-wise
//!   stage-1 gradient of `pn_head.sa1.mlps.0.layer0.conv.weight` sits at the noise floor
//!   (0.99× its tolerance on the machine that wrote this test; the tolerance is 10× the spread
//!   of the original's own reruns, and the port's products are accumulated in f64, not in
//!   oneDNN's order), so another CPU's kernels may push it over 1× — allowed up to 2×;
//! * steps 2 and 3 within the trajectory tolerances (observed: every ratio ≤ 0.1).

#![cfg(feature = "candle")]

use std::path::PathBuf;

use ratrack::train::golden::{compare, format_table, run, run_with, GoldenTrainSet};
use ratrack::train::Arithmetic;

/// (stage, quantity, bound on worst/tolerance) accepted at step 1; see the module docs.
const KNOWN: &[(u64, &str, f64)] = &[(1, "grad (captured, element-wise)", 2.0)];

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

#[test]
fn check_cli_reports_and_exits_by_tolerance() {
    let f = fixtures();
    let bin = env!("CARGO_BIN_EXE_ratrack-train");
    let args = |extra: &[&str]| {
        let mut v = vec![
            "check".to_string(),
            "--golden".into(),
            f.join("ratrack-train").display().to_string(),
            "--forward".into(),
            f.join("ratrack-forward").display().to_string(),
        ];
        v.extend(extra.iter().map(|s| s.to_string()));
        v
    };
    // Within the test's bound (see KNOWN) the check passes (exit 0) ...
    let out = std::process::Command::new(bin)
        .args(args(&["--max-ratio", "2"]))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("loss.SegLoss") && text.contains("track_ids"),
        "{text}"
    );
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // ... and a quantity above the (here artificially tight) bound is exit 1, named on stderr.
    let out = std::process::Command::new(bin)
        .args(args(&["--max-ratio", "0.001"]))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("above tolerance"));
    // A missing set is an input error.
    let out = std::process::Command::new(bin)
        .args(["check", "--golden", "/nonexistent"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn training_steps_match_the_original() {
    let f = fixtures();
    let set = GoldenTrainSet::load(&f.join("ratrack-train"), &f.join("ratrack-forward")).unwrap();
    let recs = run(&set).unwrap();
    assert_eq!(recs.len(), 6, "3 steps per stage");
    let rows = compare(&set, &recs).unwrap();
    println!("{}", format_table(&rows));
    assert!(rows.len() > 150, "only {} rows", rows.len());
    let mut failed = Vec::new();
    for r in &rows {
        if r.pass {
            continue;
        }
        let known = KNOWN
            .iter()
            .find(|(s, q, _)| *s == r.stage && *q == r.name && r.step == 1);
        match known {
            Some((_, _, bound)) if r.ratio <= *bound => {}
            _ => failed.push(format!(
                "{}.{} {} ({:.3e} vs tolerance {:.3e}) {}",
                r.stage, r.step, r.name, r.worst, r.tol, r.detail
            )),
        }
    }
    assert!(failed.is_empty(), "parity failures: {failed:#?}");
}

/// The fast arithmetic (what training runs use: distinct rows with BatchNorm weights, f32
/// products, split first-layer products) computes the same steps: at step 1 of each stage
/// every integer field is exact and every quantity within `FAST_BOUND`× the golden tolerance
/// (observed ≤ 7.3×, the f32 products' rounding in the first `pn_head` layers; the golden
/// path itself needs f64 products for ≤ 1×). Later steps drift apart as any rerun does.
const FAST_BOUND: f64 = 12.0;

#[test]
fn fast_arithmetic_computes_the_same_steps() {
    let f = fixtures();
    let set = GoldenTrainSet::load(&f.join("ratrack-train"), &f.join("ratrack-forward")).unwrap();
    let recs = run_with(&set, Arithmetic::Fast).unwrap();
    let rows = compare(&set, &recs).unwrap();
    let worst = rows
        .iter()
        .filter(|r| r.step == 1)
        .map(|r| r.ratio)
        .fold(0.0f64, f64::max);
    println!("fast arithmetic, step 1: worst ratio {worst:.2}");
    let over: Vec<String> = rows
        .iter()
        .filter(|r| r.step == 1 && (r.ratio.is_nan() || r.ratio > FAST_BOUND))
        .map(|r| {
            format!(
                "{}.{} {} ratio {:.2} {}",
                r.stage, r.step, r.name, r.ratio, r.detail
            )
        })
        .collect();
    assert!(
        over.is_empty(),
        "fast arithmetic off the golden steps: {over:#?}"
    );
    // It is a different computation, not the golden one renamed.
    assert!(worst > 0.0);
}
