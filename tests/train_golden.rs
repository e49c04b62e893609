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

/// Issue 8, item 9: in training mode the original's GRU output is removed by the BatchNorm
/// after it (constant over a frame's points), so the flow loss gives the GRU no gradient
/// (zero up to rounding); with `after-norm` it reaches the GRU and the flow head's GRU columns.
#[test]
fn after_norm_lets_the_flow_loss_reach_the_gru() {
    use ratrack::model::TemporalFeature;
    use ratrack::train::losses::Stage;
    use ratrack::train::step::MappingRule;
    use ratrack::train::{train_step, Pass, StepConfig, TrackState, TrainNet};

    let f = fixtures();
    let set = GoldenTrainSet::load(&f.join("ratrack-train"), &f.join("ratrack-forward")).unwrap();
    let steps = set.json["steps"].as_array().unwrap();
    let s = &steps[0];
    let gt = set.step_gt(1, s["step"].as_u64().unwrap(), s).unwrap();
    let (a, b) = (
        s["pc1_frame"].as_u64().unwrap() as usize,
        s["pc2_frame"].as_u64().unwrap() as usize,
    );
    let grad_norms = |temporal: TemporalFeature| -> (f64, f64, f64) {
        let mut net = TrainNet::load(&f.join("ratrack-forward/weights.t7")).unwrap();
        net.arithmetic = Arithmetic::Fast;
        net.temporal = temporal;
        let cfg = StepConfig {
            stage: Stage::Full,
            mapping: MappingRule::Greedy,
            ..StepConfig::default()
        };
        // The pair twice, so the GRU state is not zero the second time.
        let mut state = TrackState::default();
        let mut last = None;
        for (p1, p2) in [(a, b), (a, b)] {
            let res = {
                let mut pass = Pass::new(&mut net, true);
                train_step(
                    &mut pass,
                    &mut state,
                    &set.frames[p1],
                    &set.frames[p2],
                    &gt,
                    &cfg,
                )
                .unwrap()
            };
            last = Some(res.backward().unwrap());
        }
        let g = last.unwrap();
        let norm = |key: &str| -> f64 {
            let v = net.var(key).unwrap();
            g.get(v.as_tensor())
                .map(|t| {
                    ratrack::train::ops::values(t)
                        .unwrap()
                        .iter()
                        .map(|&x| (x as f64) * (x as f64))
                        .sum::<f64>()
                        .sqrt()
                })
                .unwrap_or(0.0)
        };
        (
            norm("fd_layer.torchGRU.weight_ih_l4"),
            norm("fd_layer.torchGRU.weight_hh_l0"),
            norm("fd_layer.fp.sf_mlp.0.0.weight"),
        )
    };
    let (orig_ih, orig_hh, orig_fp) = grad_norms(TemporalFeature::Original);
    let (an_ih, an_hh, an_fp) = grad_norms(TemporalFeature::AfterNorm);
    println!("original: GRU ih_l4 {orig_ih:.3e}, hh_l0 {orig_hh:.3e}; fp {orig_fp:.3e}");
    println!("after-norm: GRU ih_l4 {an_ih:.3e}, hh_l0 {an_hh:.3e}; fp {an_fp:.3e}");
    assert!(orig_fp > 0.0 && an_fp > 0.0, "the flow head learns in both");
    assert!(
        orig_ih < 1e-4 * orig_fp,
        "the original's GRU gets only rounding noise: {orig_ih:.3e}"
    );
    assert!(
        // Observed: 1.5e-3 against 2.1e-9 (the fp layer's: 0.54).
        an_ih > 1e-5 * an_fp && an_ih > 1e4 * orig_ih.max(1e-12),
        "after-norm: the GRU gets a gradient ({an_ih:.3e} vs the original's {orig_ih:.3e})"
    );
    assert!(an_hh > 0.0);
}
