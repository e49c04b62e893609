//! `ratrack-replay --tracker ratrack` options beyond the original: backbone reuse must give the
//! same outputs byte for byte, and the options are echoed into the output config.
//! Uses the golden (random, untrained) weights of `tests/fixtures/ratrack-forward`.

#![cfg(feature = "candle")]

use std::path::{Path, PathBuf};

mod common;
use common::run_ok as ok;

fn files(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push((
                    p.strip_prefix(dir).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                ));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn backbone_reuse_is_exact_and_options_are_echoed() {
    let weights =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/ratrack-forward/weights.t7");
    let w = weights.to_str().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("vod");
    let logs = dir.path().join("logs");
    ok(
        env!("CARGO_BIN_EXE_vod-synth"),
        &[
            "--out",
            root.to_str().unwrap(),
            "--clips",
            "1",
            "--frames-per-clip",
            "8",
            "--seed",
            "4",
        ],
    );
    ok(
        env!("CARGO_BIN_EXE_vod2mcap"),
        &[
            "--vod",
            root.to_str().unwrap(),
            "--frames",
            "0..99999",
            "--out-dir",
            logs.to_str().unwrap(),
        ],
    );
    let log = std::fs::read_dir(&logs)
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    let log = log.to_str().unwrap();
    let replay = env!("CARGO_BIN_EXE_ratrack-replay");

    let plain = dir.path().join("plain");
    let reuse = dir.path().join("reuse");
    ok(
        replay,
        &[
            log,
            "--tracker",
            "ratrack",
            "--weights",
            w,
            "--no-reuse-backbone",
            "--results",
            plain.to_str().unwrap(),
        ],
    );
    // The default reuses the backbone.
    ok(
        replay,
        &[
            log,
            "--tracker",
            "ratrack",
            "--weights",
            w,
            "--results",
            reuse.to_str().unwrap(),
        ],
    );
    let (a, b) = (files(&plain), files(&reuse));
    // The echoed config differs (reuse_backbone = false / true); every result file must not.
    let strip = |v: Vec<(PathBuf, Vec<u8>)>| -> Vec<(PathBuf, Vec<u8>)> {
        v.into_iter()
            .filter(|(p, _)| p.extension().is_some_and(|e| e == "txt"))
            .collect()
    };
    let (a, b) = (strip(a), strip(b));
    assert_eq!(
        a.len(),
        8,
        "one result file per frame: {:?}",
        a.iter().map(|x| &x.0).collect::<Vec<_>>()
    );
    assert!(
        a.iter().any(|(_, bytes)| !bytes.is_empty()),
        "the network produced no objects at all"
    );
    assert_eq!(a, b, "reusing the backbone changed the results");

    let out = dir.path().join("rcs.mcap");
    ok(
        replay,
        &[
            log,
            "--tracker",
            "ratrack",
            "--weights",
            w,
            "--dbscan-features",
            "rcs-vr",
            "--reuse-backbone",
            "--input-velocity",
            "compensated",
            "--out",
            out.to_str().unwrap(),
        ],
    );
    let r = ratrack::log::LogReader::open(&out).unwrap();
    let cfg = r.tracker_config().unwrap();
    assert_eq!(
        cfg["config"]["network"]["dbscan_features"], "rcs_vr",
        "{cfg}"
    );
    assert_eq!(cfg["config"]["network"]["reuse_backbone"], true, "{cfg}");
    assert_eq!(
        cfg["config"]["network"]["input_velocity"], "compensated",
        "{cfg}"
    );
}
