//! Cross-check of the Rust evaluator against the independent plain-Python implementation
//! `scripts/eval_reference.py` on random data, both protocols, with a sweep grid.

use std::path::{Path, PathBuf};
use std::process::Command;

use ratrack::eval::{self, synth, EvalConfig};
use serde_json::Value;

mod common;

fn python() -> Option<String> {
    common::python("the Python reference evaluator")
}

fn script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/eval_reference.py")
}

fn compare(path: &str, a: &Value, b: &Value, diffs: &mut Vec<String>) {
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            let mut kx: Vec<&String> = x.keys().collect();
            let mut ky: Vec<&String> = y.keys().collect();
            kx.sort();
            ky.sort();
            if kx != ky {
                diffs.push(format!("{path}: keys {kx:?} vs {ky:?}"));
                return;
            }
            for k in kx {
                compare(&format!("{path}.{k}"), &x[k], &y[k], diffs);
            }
        }
        (Value::Array(x), Value::Array(y)) => {
            if x.len() != y.len() {
                diffs.push(format!("{path}: length {} vs {}", x.len(), y.len()));
                return;
            }
            for (i, (p, q)) in x.iter().zip(y).enumerate() {
                compare(&format!("{path}[{i}]"), p, q, diffs);
            }
        }
        (Value::Number(x), Value::Number(y)) => {
            let (p, q) = (
                x.as_f64().unwrap_or(f64::NAN),
                y.as_f64().unwrap_or(f64::NAN),
            );
            if (p - q).abs() > 1e-9 {
                diffs.push(format!("{path}: {p} vs {q}"));
            }
        }
        _ => {
            if a != b {
                diffs.push(format!("{path}: {a} vs {b}"));
            }
        }
    }
}

fn run_python(py: &str, gt: &Path, pred: &Path, args: &[&str]) -> Value {
    let out = Command::new(py)
        .arg(script())
        .arg("--gt")
        .arg(gt)
        .arg("--pred")
        .arg(pred)
        .args(args)
        .output()
        .expect("run python");
    assert!(
        out.status.success(),
        "reference failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("reference JSON")
}

#[test]
fn rust_matches_python_reference() {
    let Some(py) = python() else { return };
    let dir = tempfile::tempdir().unwrap();
    let spec = synth::SynthSpec {
        sequences: 2,
        frames_per_sequence: 40,
        objects: 4,
        seed: 11,
    };
    let (gt, pred) = synth::generate(&spec);
    let (gp, pp) = (dir.path().join("gt.jsonl"), dir.path().join("pred.jsonl"));
    let mut buf = Vec::new();
    eval::jsonl::write_gt(&mut buf, &gt).unwrap();
    std::fs::write(&gp, &buf).unwrap();
    buf.clear();
    eval::jsonl::write_predictions(&mut buf, &pred).unwrap();
    std::fs::write(&pp, &buf).unwrap();
    // Both sides evaluate what the files hold: JSON-lines has no line for a frame without
    // objects, and the ratrack2024 frame skip counts each side's frames.
    let gt = eval::jsonl::read_gt(&gp).unwrap();
    let pred = eval::jsonl::read_predictions(&pp).unwrap();

    let mut diffs = Vec::new();
    for (proto, cfg) in [
        ("standard", EvalConfig::standard()),
        ("ratrack2024", EvalConfig::ratrack2024()),
    ] {
        for (mp, iou) in [(5usize, 0.25f64), (3, 0.5)] {
            let cfg = EvalConfig {
                min_points: mp,
                iou_threshold: iou,
                ..cfg.clone()
            };
            let rust = serde_json::to_value(eval::evaluate(&gt, &pred, &cfg).unwrap()).unwrap();
            let (m, i) = (mp.to_string(), iou.to_string());
            let pyv = run_python(
                &py,
                &gp,
                &pp,
                &["--protocol", proto, "--min-points", &m, "--iou", &i],
            );
            assert!(
                rust["sweep"].as_array().is_some_and(|s| s.len() > 10),
                "sweep too short"
            );
            compare(&format!("{proto}/{mp}/{iou}"), &rust, &pyv, &mut diffs);
        }
    }
    // The CLEAR (py-motmetrics) ID rules.
    let cfg = EvalConfig {
        id_rules: eval::IdRules::Clear,
        ..EvalConfig::standard()
    };
    let rust = serde_json::to_value(eval::evaluate(&gt, &pred, &cfg).unwrap()).unwrap();
    let pyv = run_python(&py, &gp, &pp, &["--id-rules", "clear"]);
    compare("clear", &rust, &pyv, &mut diffs);
    // A small grid.
    let cfg = EvalConfig::standard();
    let grid = eval::sweep_grid(
        &gt,
        &pred,
        &cfg,
        &[2, 6],
        &[0.1, 0.45],
        eval::OperatingPoint::BestMota,
    )
    .unwrap();
    let rust = serde_json::json!({ "grid": grid });
    let pyv = run_python(
        &py,
        &gp,
        &pp,
        &["--grid-min-points", "2:6:4", "--grid-iou", "0.1:0.45:0.35"],
    );
    compare("grid", &rust, &pyv, &mut diffs);
    assert!(
        diffs.is_empty(),
        "{} differences:\n{}",
        diffs.len(),
        diffs.join("\n")
    );
}
