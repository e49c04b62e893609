//! End-to-end tests of the `ratrack-eval` binary on generated JSON-lines data.

use std::path::Path;
use std::process::{Command, Output};

use ratrack::eval::{jsonl, synth};
use serde_json::Value;

/// The metric block's keys come from `BlockMetrics` itself (one list, the struct); the
/// headline metrics the README promises must be among them.
fn block_keys() -> Vec<String> {
    let keys = ratrack::report::table::columns::<ratrack::eval::BlockMetrics>().unwrap();
    for k in [
        "sAMOTA", "AMOTA", "AMOTP", "MOTA", "MODA", "MOTP", "MT", "PT", "ML", "IDS", "FRAG", "HOTA",
    ] {
        assert!(
            keys.iter().any(|x| x == k),
            "BlockMetrics lost {k}: {keys:?}"
        );
    }
    keys
}

fn bin(args: &[&str], cwd: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ratrack-eval"))
        .args(args)
        .current_dir(cwd)
        .env("RATRACK_QUIET", "1")
        .output()
        .expect("run ratrack-eval")
}

fn write_data(dir: &Path) {
    let spec = synth::SynthSpec {
        sequences: 2,
        frames_per_sequence: 30,
        objects: 3,
        seed: 5,
    };
    let (gt, pred) = synth::generate(&spec);
    let mut b = Vec::new();
    jsonl::write_gt(&mut b, &gt).unwrap();
    std::fs::write(dir.join("gt.jsonl"), &b).unwrap();
    b.clear();
    jsonl::write_predictions(&mut b, &pred).unwrap();
    std::fs::write(dir.join("pred.jsonl"), &b).unwrap();
}

fn check_block(b: &Value) {
    let keys: Vec<&str> = b.as_object().unwrap().keys().map(String::as_str).collect();
    let expected = block_keys();
    assert_eq!(keys.len(), expected.len(), "{keys:?}");
    for k in &expected {
        assert!(b.get(k).is_some(), "missing {k}");
    }
    for k in ["IDS", "FRAG", "TP", "FP", "FN", "num_sweep_points"] {
        assert!(b[k].is_u64(), "{k} must be an integer: {}", b[k]);
    }
    for k in [
        "sAMOTA",
        "AMOTP",
        "MOTP",
        "MT",
        "PT",
        "ML",
        "precision",
        "recall",
        "F1",
        "HOTA",
        "DetA",
        "AssA",
    ] {
        let v = b[k].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&v), "{k} = {v} is not a fraction");
    }
}

#[test]
fn json_output_shape() {
    let dir = tempfile::tempdir().unwrap();
    write_data(dir.path());
    let out = bin(
        &["--gt", "gt.jsonl", "--pred", "pred.jsonl", "--json"],
        dir.path(),
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    let mut top: Vec<&str> = v.as_object().unwrap().keys().map(String::as_str).collect();
    top.sort();
    assert_eq!(
        top,
        [
            "all_tracks",
            "breakdowns",
            "combined",
            "config",
            "per_clip",
            "sweep"
        ]
    );
    // Without --out there is no bootstrap unless asked for.
    assert!(v.get("intervals").is_none());
    // Keys are written in the documented order (serde_json's Value would sort them).
    let text = String::from_utf8_lossy(&out.stdout);
    let pos: Vec<usize> = [
        "combined",
        "all_tracks",
        "per_clip",
        "sweep",
        "breakdowns",
        "config",
    ]
    .iter()
    .map(|k| text.find(&format!("\n  \"{k}\": ")).unwrap())
    .collect();
    assert!(pos.windows(2).all(|w| w[0] < w[1]), "{pos:?}");
    let samota = text.find("\"sAMOTA\"").unwrap();
    assert!(samota < text.find("\"num_sweep_points\"").unwrap());
    check_block(&v["combined"]);
    check_block(&v["all_tracks"]);
    assert!(v["all_tracks"]["best_threshold"].is_null());
    assert_eq!(v["per_clip"].as_object().unwrap().len(), 2);
    for b in v["per_clip"].as_object().unwrap().values() {
        check_block(b);
    }
    let sweep = v["sweep"].as_array().unwrap();
    assert_eq!(
        sweep.len() as u64,
        v["combined"]["num_sweep_points"].as_u64().unwrap()
    );
    assert_eq!(v["config"]["protocol"], "standard");
    assert_eq!(v["config"]["min_points"], 5);
    assert_eq!(v["config"]["iou_threshold"], 0.25);
    // Same input, same bytes.
    let again = bin(
        &["--gt", "gt.jsonl", "--pred", "pred.jsonl", "--json"],
        dir.path(),
    );
    assert_eq!(out.stdout, again.stdout);
    // Sweeps appear only when asked for.
    let out = bin(
        &[
            "--gt",
            "gt.jsonl",
            "--pred",
            "pred.jsonl",
            "--json",
            "--sweep",
            "min-points=2:4",
            "--sweep",
            "iou=0.15:0.35:0.1",
        ],
        dir.path(),
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["sweep_min_points"].as_array().unwrap().len(), 3);
    assert_eq!(v["sweep_grid"].as_array().unwrap().len(), 9);
    let ious: Vec<f64> = v["sweep_iou"]
        .as_array()
        .unwrap()
        .iter()
        .map(|g| g["iou_threshold"].as_f64().unwrap())
        .collect();
    assert_eq!(ious, vec![0.15, 0.25, 0.35]);
    // The sweep point at the configured parameters equals the main result.
    let at: Vec<&Value> = v["sweep_iou"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|g| g["iou_threshold"] == 0.25)
        .collect();
    assert_eq!(at.len(), 1);
    assert_eq!(at[0]["combined"], v["combined"]);
    let at5: Vec<&Value> = v["sweep_min_points"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|g| g["min_points"] == 5)
        .collect();
    assert!(at5.is_empty(), "min-points=2:4 has no 5");
}

#[test]
fn report_directory_and_several_runs() {
    let dir = tempfile::tempdir().unwrap();
    write_data(dir.path());
    let args = [
        "--gt",
        "gt.jsonl",
        "--pred",
        "pred.jsonl",
        "--pred",
        "pred.jsonl",
        "--label",
        "A",
        "--label",
        "B",
        "--sweep",
        "min-points=1:3",
        "--sweep",
        "iou=0.2:0.5:0.15",
        "--out",
        "rep",
    ];
    let out = bin(&args, dir.path());
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rep = dir.path().join("rep");
    let names = [
        "summary.csv",
        "sweep_min_points.csv",
        "sweep_iou.csv",
        "recall_curve.csv",
        "metrics.json",
        "report.md",
        "recall_curve.svg",
        "recall_curve.png",
        "sweep_min_points.svg",
        "sweep_min_points.png",
        "sweep_iou.svg",
        "sweep_iou.png",
        "sweep_grid.csv",
        "breakdown_class.csv",
        "breakdown_points.csv",
        "paired.csv",
        "breakdowns.svg",
        "breakdowns.png",
        "paired.svg",
        "paired.png",
    ];
    let first: Vec<Vec<u8>> = names
        .iter()
        .map(|n| std::fs::read(rep.join(n)).unwrap())
        .collect();
    let entries = std::fs::read_dir(&rep).unwrap().count();
    assert_eq!(entries, names.len(), "no temporary files left behind");
    let summary = String::from_utf8(first[0].clone()).unwrap();
    let lines: Vec<&str> = summary.lines().collect();
    assert!(lines[0].starts_with("run,clip,sAMOTA,AMOTA,AMOTP,MOTA"));
    assert!(
        lines[0].starts_with(&format!("run,clip,{},sAMOTA_lo,", block_keys().join(","))),
        "summary.csv and the JSON block share their columns, then the intervals: {}",
        lines[0]
    );
    assert_eq!(lines.len(), 1 + 2 * 3, "2 runs × (2 clips + COMBINED)");
    assert!(lines.iter().any(|l| l.starts_with("B,COMBINED,")));
    let mp = String::from_utf8(first[1].clone()).unwrap();
    assert_eq!(mp.lines().count(), 1 + 2 * 3);
    let grid = String::from_utf8(first[12].clone()).unwrap();
    assert_eq!(
        grid.lines().count(),
        1 + 2 * 3 * 3,
        "2 runs × 3 min points × 3 IoU"
    );
    let md = String::from_utf8(first[5].clone()).unwrap();
    for needle in [
        "## Operating point",
        "max recall reached",
        "![recall curve](recall_curve.svg)",
        "## Configuration",
        "| A |",
    ] {
        assert!(md.contains(needle), "report.md lacks {needle}");
    }
    assert!(first[7].starts_with(b"\x89PNG"));
    assert!(String::from_utf8_lossy(&first[6]).contains("<svg"));
    let v: Value = serde_json::from_slice(&first[4]).unwrap();
    assert_eq!(v["runs"].as_array().unwrap().len(), 2);
    assert_eq!(v["runs"][1]["label"], "B");
    assert_eq!(v["runs"][0]["combined"], v["runs"][1]["combined"]);
    // --out bootstraps (1,000 resamples by default); a run against itself differs by exactly 0.
    assert_eq!(v["config"]["bootstrap"]["resamples"], 1000);
    let paired = v["paired"].as_array().unwrap();
    assert_eq!(paired.len(), 5, "one pair x 5 metrics");
    for c in paired {
        assert_eq!(c["difference"], 0.0, "{c}");
        assert_eq!(
            (&c["interval"]["lo"], &c["interval"]["hi"]),
            (&0.0.into(), &0.0.into())
        );
    }
    assert!(v["runs"][0]["intervals"]["MOTA"]["lo"].is_number());
    // JSON-lines GT carries no coordinates: no range or speed breakdown, and the report says so.
    assert!(v["runs"][0]["breakdowns"]["by_range"].is_null());
    assert!(md.contains("Not available: the range and speed breakdowns need the radar points"));
    assert!(md.contains("### 95 % confidence intervals") && md.contains("### Paired comparisons"));
    // Deterministic bytes, plots included.
    let out = bin(&args, dir.path());
    assert!(out.status.success());
    for (n, bytes) in names.iter().zip(&first) {
        assert_eq!(
            &std::fs::read(rep.join(n)).unwrap(),
            bytes,
            "{n} changed between runs"
        );
    }
}

#[test]
fn bad_input_exits_2_naming_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    write_data(dir.path());
    std::fs::write(
        dir.path().join("bad.jsonl"),
        "{\"frame\": 0, \"track_id\": 1, \"confidence\": 0.5, \"points\": [1, 2]}\n{\"frame\": 0, \"track_id\": 2, \"points\": [1]}\n",
    )
    .unwrap();
    let out = bin(&["--gt", "gt.jsonl", "--pred", "bad.jsonl"], dir.path());
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("bad.jsonl:2") && err.contains("confidence"),
        "{err}"
    );
    std::fs::write(
        dir.path().join("dup.jsonl"),
        "{\"frame\": 0, \"gt_id\": 1, \"points\": [1]}\n{\"frame\": 0, \"gt_id\": 1, \"points\": [2]}\n",
    )
    .unwrap();
    let out = bin(&["--gt", "dup.jsonl", "--pred", "pred.jsonl"], dir.path());
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("duplicate gt_id 1"));
    // A region of interest needs coordinates, which JSON-lines lacks; a bad region is named.
    let out = bin(
        &[
            "--gt",
            "gt.jsonl",
            "--pred",
            "pred.jsonl",
            "--roi",
            "camera-fov",
        ],
        dir.path(),
    );
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--roi needs the radar points") && err.contains("frame"),
        "{err}"
    );
    let out = bin(
        &[
            "--gt",
            "gt.jsonl",
            "--pred",
            "pred.jsonl",
            "--roi",
            "azimuth=5:1",
        ],
        dir.path(),
    );
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("'azimuth=5:1'"));
    let out = bin(
        &["--gt", "missing.jsonl", "--pred", "pred.jsonl"],
        dir.path(),
    );
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("missing.jsonl"));
    let out = bin(
        &[
            "--gt",
            "gt.jsonl",
            "--pred",
            "pred.jsonl",
            "--sweep",
            "depth=1:2",
        ],
        dir.path(),
    );
    assert_eq!(out.status.code(), Some(2));
    let out = bin(
        &[
            "--gt",
            "gt.jsonl",
            "--pred",
            "pred.jsonl",
            "--protocol",
            "nope",
        ],
        dir.path(),
    );
    assert_eq!(out.status.code(), Some(2));
    // A RaTrack result directory with a malformed file is reported with file and line.
    let rd = dir.path().join("res/delft_1");
    std::fs::create_dir_all(&rd).unwrap();
    std::fs::write(
        rd.join("00003.txt"),
        "NA 1 -1 -1 0.5 7 1.0 2.0 3.0\nNA 1 -1 -1 0.5 8 1.0\n",
    )
    .unwrap();
    let out = bin(&["--gt", "gt.jsonl", "--pred", "res"], dir.path());
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("00003.txt:2"), "{err}");
}

#[test]
fn protocol_and_clip_selection() {
    let dir = tempfile::tempdir().unwrap();
    write_data(dir.path());
    let out = bin(
        &[
            "--gt",
            "gt.jsonl",
            "--pred",
            "pred.jsonl",
            "--json",
            "--protocol",
            "ratrack2024",
            "--clip",
            "clip_01",
        ],
        dir.path(),
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["config"]["protocol"], "ratrack2024");
    assert_eq!(v["config"]["skip_first_frames"], 2);
    let clips: Vec<&String> = v["per_clip"].as_object().unwrap().keys().collect();
    assert_eq!(clips, ["clip_01"]);
    // Unmatched tracker objects are not FPs in pass 0.
    assert_eq!(v["all_tracks"]["FP"], 0);
    let out = bin(
        &["--gt", "gt.jsonl", "--pred", "pred.jsonl", "--clip", "nope"],
        dir.path(),
    );
    assert_eq!(out.status.code(), Some(2));
}
