//! Golden parity: the 6-frame sequence of `tests/fixtures/ratrack-forward` through the port,
//! every captured tensor within the README's tolerances, every index exact.
//!
//! The golden directory is `tests/fixtures/ratrack-forward`; the safetensors weights are
//! derived from its `weights.t7` (`common::golden_st`).

#![cfg(feature = "candle")]

use std::path::{Path, PathBuf};

use ratrack::model::golden::{compare, default_golden_dir, format_table, GoldenSet};
use ratrack::model::{NetOptions, RatrackNet};

mod common;

/// The golden weights in the named format: the set's own `weights.t7`, or the safetensors
/// copy derived from it.
fn weights_file(dir: &Path, name: &str) -> PathBuf {
    match name {
        "weights.safetensors" => common::golden_st(),
        _ => dir.join(name),
    }
}

fn check(weights: &str, options: NetOptions) {
    let dir = default_golden_dir(Path::new(env!("CARGO_MANIFEST_DIR")));
    let set = GoldenSet::load(&dir).unwrap();
    let net = RatrackNet::from_weights(&weights_file(&dir, weights), options).unwrap();
    let run = set.run(&net).unwrap();
    let rows = compare(&set, &run).unwrap();
    println!("{weights}:\n{}", format_table(&rows));
    // 116 tensors + 8 step-3 internals + 5 cluster lists + max_id.
    assert!(rows.len() >= 130, "only {} rows compared", rows.len());
    let failed: Vec<_> = rows
        .iter()
        .filter(|r| !r.pass)
        .map(|r| format!("{} ({:.3e})", r.name, r.scaled))
        .collect();
    assert!(
        failed.is_empty(),
        "parity failures with {weights}: {failed:?}"
    );
}

#[test]
fn golden_sequence_matches_every_tensor() {
    check("weights.safetensors", NetOptions::default());
}

/// The original checkpoint format (zip-pickle `state_dict`) gives the same results.
#[test]
fn golden_sequence_from_the_t7_checkpoint() {
    check("weights.t7", NetOptions::default());
}

/// Reusing the previous frame's backbone for pc2 changes no number.
#[test]
fn backbone_reuse_keeps_parity() {
    check(
        "weights.safetensors",
        NetOptions {
            reuse_backbone: true,
            ..NetOptions::default()
        },
    );
}

/// The network's pool splits work by shapes, never by its size: 1, 2 and 3 threads give the
/// same bytes for every per-point and per-object output of the golden sequence (174-576
/// points a frame, so the cost volume and the backbone's larger layers run as several tasks).
#[test]
fn results_do_not_depend_on_the_threads() {
    use ratrack::model::NetState;
    let dir = default_golden_dir(Path::new(env!("CARGO_MANIFEST_DIR")));
    let set = GoldenSet::load(&dir).unwrap();
    let outputs: Vec<Vec<_>> = [1, 2, 3]
        .into_iter()
        .map(|threads| {
            let net = RatrackNet::from_weights(
                &common::golden_st(),
                NetOptions {
                    threads,
                    ..NetOptions::default()
                },
            )
            .unwrap();
            assert_eq!(net.threads(), threads);
            let mut state = NetState::new(&net.options);
            (1..set.frames.len())
                .map(|k| {
                    let o = net
                        .step(&mut state, &set.frames[k], &set.frames[k - 1], None)
                        .unwrap();
                    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                    (
                        bits(&o.cls),
                        bits(&o.flow.concat()),
                        o.clusters,
                        o.track_ids,
                        bits(&o.confs),
                        bits(&state.h),
                    )
                })
                .collect()
        })
        .collect();
    assert!(outputs[0].iter().any(|f| !f.2.is_empty()), "some objects");
    assert_eq!(outputs[0], outputs[1], "1 vs 2 threads");
    assert_eq!(outputs[0], outputs[2], "1 vs 3 threads");
}

/// The network behind the `Tracker` trait (what `ratrack-replay --tracker ratrack` runs)
/// reproduces the golden track ids and clusters; the first frame of a clip only seeds pc2.
#[test]
fn tracker_trait_reproduces_golden_ids() {
    use ratrack::dataset::RadarPoint;
    use ratrack::pipeline::{build_tracker, TrackerOptions};
    use ratrack::tracker::{FrameInput, TrackerConfig, TrackerKind};

    let dir = default_golden_dir(Path::new(env!("CARGO_MANIFEST_DIR")));
    let set = GoldenSet::load(&dir).unwrap();
    let weights = dir.join("weights.t7");
    let mut tracker = build_tracker(
        TrackerKind::Ratrack,
        TrackerConfig::ratrack_rules(),
        &TrackerOptions {
            weights: Some(&weights),
        },
    )
    .unwrap();
    assert_eq!(tracker.name(), "ratrack");
    for (k, f) in set.frames.iter().enumerate() {
        let pts: Vec<RadarPoint> = f
            .xyz
            .iter()
            .zip(&f.feat)
            .map(|(p, q)| RadarPoint {
                x: p[0],
                y: p[1],
                z: p[2],
                rcs: q[0],
                v_r: q[1],
                v_r_compensated: 0.0,
                time: 0.0,
            })
            .collect();
        let input = FrameInput {
            points: &pts,
            ego_motion: None,
            new_sequence: k == 0,
            dt_s: None,
        };
        let r = tracker.process(&input).unwrap();
        assert_eq!(r.moving_score.len(), pts.len());
        if k == 0 {
            assert!(r.tracks.is_empty() && r.clusters.is_empty());
            continue;
        }
        let want: Vec<u64> = set.expected[&format!("frame{k}.track_ids")]
            .to_vec1::<i64>()
            .unwrap()
            .into_iter()
            .map(|x| x as u64)
            .collect();
        assert_eq!(
            r.tracks.iter().map(|t| t.id).collect::<Vec<_>>(),
            want,
            "frame {k}"
        );
        assert_eq!(
            r.clusters,
            set.clusters.iter().find(|(kk, _)| *kk == k).unwrap().1,
            "frame {k}"
        );
        assert_eq!(r.scene_flow.as_ref().map(Vec::len), Some(pts.len()));
    }
    // A clip boundary resets the GRU and the objects: the next frame is again only a seed.
    let pts: Vec<RadarPoint> = Vec::new();
    let r = tracker
        .process(&FrameInput {
            points: &pts,
            ego_motion: None,
            new_sequence: true,
            dt_s: None,
        })
        .unwrap();
    assert!(r.tracks.is_empty());
    // Without weights the ratrack tracker is a clear error, not a panic.
    assert!(build_tracker(
        TrackerKind::Ratrack,
        TrackerConfig::ratrack_rules(),
        &TrackerOptions { weights: None }
    )
    .is_err());
}

/// `ratrack-model check` prints the table and exits 0 on the golden set, and exits 4 naming
/// the tensor when one is perturbed beyond its tolerance.
#[test]
fn ratrack_model_check_cli() {
    use std::process::Command;
    let dir = default_golden_dir(Path::new(env!("CARGO_MANIFEST_DIR")));
    let bin = env!("CARGO_BIN_EXE_ratrack-model");
    let out = Command::new(bin)
        .args(["check", "--weights"])
        .arg(common::golden_st())
        .arg("--golden")
        .arg(&dir)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("frame3.knn_p2p") && stdout.contains("all within tolerance"),
        "{stdout}"
    );

    let tmp = tempfile::tempdir().unwrap();
    for f in ["frames.safetensors", "expected.json"] {
        std::fs::copy(dir.join(f), tmp.path().join(f)).unwrap();
    }
    let mut exp =
        candle_core::safetensors::load(dir.join("expected.safetensors"), &candle_core::Device::Cpu)
            .unwrap();
    let cls = exp["frame2.cls"].affine(1.0, 1e-3).unwrap();
    exp.insert("frame2.cls".into(), cls);
    candle_core::safetensors::save(&exp, tmp.path().join("expected.safetensors")).unwrap();
    let out = Command::new(bin)
        .args(["check", "--weights"])
        .arg(common::golden_st())
        .arg("--golden")
        .arg(tmp.path())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{stdout}");
    assert!(
        stdout
            .lines()
            .any(|l| l.starts_with("frame2.cls ") && l.contains("FAIL")),
        "{stdout}"
    );
    assert!(stdout.contains("1 above tolerance"), "{stdout}");

    // A missing golden directory is bad input (exit 2), not a panic.
    let out = Command::new(bin)
        .args(["check", "--weights"])
        .arg(common::golden_st())
        .arg("--golden")
        .arg(tmp.path().join("nope"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("frames.safetensors"));
}

/// The options beyond the original run on the golden sequence: the corrected DBSCAN slice
/// changes only the clustering (scores and flow stay golden), coasting keeps ids unique.
#[test]
fn options_beyond_the_original() {
    use ratrack::model::cluster::DbscanSlice;
    use ratrack::model::NetState;
    use ratrack::tracker::config::ManagementConfig;
    let dir = default_golden_dir(Path::new(env!("CARGO_MANIFEST_DIR")));
    let set = GoldenSet::load(&dir).unwrap();
    let opts = NetOptions {
        dbscan_slice: DbscanSlice::RcsVr,
        coasting: Some(ManagementConfig::default()),
        ..NetOptions::default()
    };
    let net = RatrackNet::from_weights(&common::golden_st(), opts).unwrap();
    let run = set.run(&net).unwrap();
    let rows = compare(&set, &run).unwrap();
    for r in &rows {
        let base = r.name.split_once('.').map_or("", |x| x.1);
        if ["cls", "flow", "prop_features", "cor_features", "h", "l0"].contains(&base) {
            assert!(r.pass, "{} changed with the clustering options", r.name);
        }
    }
    let mut state = NetState::new(&net.options);
    for k in 1..set.frames.len() {
        let out = net
            .step(&mut state, &set.frames[k], &set.frames[k - 1], None)
            .unwrap();
        let mut ids = out.track_ids.clone();
        ids.sort_unstable();
        ids.dedup();
        assert_eq!(ids.len(), out.track_ids.len(), "ids unique within a frame");
    }
}

/// `vod-synth` → `vod2mcap` → `ratrack-replay --tracker ratrack --weights weights.t7`: the
/// network runs inside the replay pipeline and writes result files, the MCAP and a recording;
/// the first frame of the clip only seeds pc2, as in the original.
#[test]
fn replay_with_the_network() {
    use std::process::Command;
    let golden = default_golden_dir(Path::new(env!("CARGO_MANIFEST_DIR")));
    let dir = tempfile::tempdir().unwrap();
    let (root, logs) = (dir.path().join("vod"), dir.path().join("logs"));
    let run = |exe: &str, args: &[&str]| {
        let o = Command::new(exe)
            .args(args)
            .env("RATRACK_QUIET", "1")
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "{exe} {args:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        o
    };
    let r = root.to_str().unwrap();
    run(
        env!("CARGO_BIN_EXE_vod-synth"),
        &[
            "--out",
            r,
            "--seed",
            "3",
            "--clips",
            "1",
            "--frames-per-clip",
            "8",
        ],
    );
    run(
        env!("CARGO_BIN_EXE_vod2mcap"),
        &[
            "--vod",
            r,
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
    let (out, res, rrd) = (
        dir.path().join("out.mcap"),
        dir.path().join("results"),
        dir.path().join("out.rrd"),
    );
    let weights = golden.join("weights.t7");
    run(
        env!("CARGO_BIN_EXE_ratrack-replay"),
        &[
            log.to_str().unwrap(),
            "--tracker",
            "ratrack",
            "--weights",
            weights.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--results",
            res.to_str().unwrap(),
            "--rerun",
            rrd.to_str().unwrap(),
        ],
    );
    assert!(out.exists() && rrd.exists());
    let files: Vec<_> = walk(&res)
        .into_iter()
        .filter(|p| p.extension().is_some_and(|e| e == "txt"))
        .collect();
    assert!(files.len() >= 7, "result files: {files:?}");
    // The random golden weights call a large share of points moving, so objects appear.
    let lines: usize = files
        .iter()
        .map(|f| std::fs::read_to_string(f).unwrap().lines().count())
        .sum();
    assert!(lines > 0, "no objects in any result file");
}

fn walk(d: &Path) -> Vec<std::path::PathBuf> {
    let mut v = Vec::new();
    for e in std::fs::read_dir(d).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            v.extend(walk(&p));
        } else {
            v.push(p);
        }
    }
    v
}
