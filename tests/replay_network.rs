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

/// `ratrack-replay LOG --out DIR/NAME.mcap ARGS...`, and the frames of the log it wrote.
fn replay_frames(log: &Path, dir: &Path, name: &str, args: &[&str]) -> Vec<ratrack::log::LogFrame> {
    let out = dir.join(format!("{name}.mcap"));
    let (log_s, out_s) = (log.to_str().unwrap(), out.to_str().unwrap());
    let mut a = vec![log_s, "--out", out_s];
    a.extend_from_slice(args);
    ok(env!("CARGO_BIN_EXE_ratrack-replay"), &a);
    ratrack::log::LogReader::open(&out)
        .unwrap()
        .read_all()
        .unwrap()
        .0
}

#[test]
fn backbone_reuse_is_exact_and_options_are_echoed() {
    let weights = common::golden_t7();
    let w = weights.to_str().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let (_, log) = common::synthetic_clip(dir.path(), 4, 1, 8);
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
            "--affinity-centroid",
            "warped",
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
    assert_eq!(
        cfg["config"]["network"]["affinity_centroid"], "warped",
        "{cfg}"
    );
}

/// `--segmentation network`: the classical tracker on the network's motion classifier. From
/// the second frame of the clip on, its scores are the network tracker's, bit for bit (same
/// weights, same pairs), and `--net-moving-threshold` decides which points are moving; the
/// first frame, which the network cannot score, is the Doppler rule's. The tracks are the
/// classical tracker's own (its clustering, association and coasting).
#[test]
fn network_segmentation_feeds_the_classical_tracker() {
    let weights = common::golden_t7();
    let w = weights.to_str().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let (_, log) = common::synthetic_clip(dir.path(), 5, 1, 6);
    let replay = env!("CARGO_BIN_EXE_ratrack-replay");
    let run = |name: &str, args: &[&str]| {
        let mut a = vec!["--weights", w];
        a.extend_from_slice(args);
        replay_frames(&log, dir.path(), name, &a)
    };
    let net = run("net", &["--tracker", "ratrack"]);
    let seg = run(
        "seg",
        &["--segmentation", "network", "--net-moving-threshold", "0.3"],
    );
    let doppler = run("doppler", &[]);
    assert_eq!(net.len(), 6);
    let scores = |f: &ratrack::log::LogFrame| f.segmentation.as_ref().unwrap().clone();
    assert_eq!(
        scores(&seg[0]),
        scores(&doppler[0]),
        "the first frame is the Doppler rule's"
    );
    let mut moving = 0;
    for (a, b) in net.iter().zip(&seg).skip(1) {
        let (a, b) = (scores(a), scores(b));
        assert_eq!(a.scores, b.scores, "frame {}", a.frame);
        let expect: Vec<bool> = a.scores.iter().map(|&c| c > 0.3).collect();
        assert_eq!(b.moving, expect, "frame {}", a.frame);
        moving += expect.iter().filter(|&&m| m).count();
    }
    assert!(moving > 0, "the network called nothing moving");
    // The tracks are the classical tracker's, made of the points the network called moving.
    let mut tracked = 0;
    for f in &seg {
        let t = f.tracks.as_ref().unwrap();
        assert_eq!(t.tracker, ratrack::log::tracks::TrackerKind::Classical);
        let m = &scores(f).moving;
        for o in &t.objects {
            assert!(
                o.points.iter().all(|&i| m[i as usize]),
                "frame {}: {o:?}",
                f.frame_id
            );
            tracked += o.points.len();
        }
    }
    assert!(tracked > 0, "no tracked points");
    let r = ratrack::log::LogReader::open(dir.path().join("seg.mcap")).unwrap();
    let cfg = r.tracker_config().unwrap();
    assert_eq!(cfg["config"]["segmentation"]["method"], "network", "{cfg}");
    assert_eq!(cfg["config"]["network"]["moving_threshold"], 0.3, "{cfg}");

    // --model-config: the [model] table of a training config sets the same threshold.
    let mut train = ratrack::train::config::TrainConfig::paper();
    train.model.moving_threshold = 0.3;
    let train_toml = dir.path().join("train.toml");
    std::fs::write(&train_toml, train.to_toml()).unwrap();
    let from_model = run(
        "model-config",
        &[
            "--segmentation",
            "network",
            "--model-config",
            &s(&train_toml),
        ],
    );
    assert_eq!(
        from_model.iter().map(scores).collect::<Vec<_>>(),
        seg.iter().map(scores).collect::<Vec<_>>()
    );

    // Without weights, and on another tracker, a clear usage error.
    let out = std::process::Command::new(replay)
        .args([s(&log).as_str(), "--segmentation", "network"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--weights"), "{err}");
    let out = std::process::Command::new(replay)
        .args([
            s(&log).as_str(),
            "--segmentation",
            "network",
            "--tracker",
            "ab3dmot",
            "--weights",
            w,
        ])
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The network's tracker aids (`--net-first-frame self-pair`, `--net-absorb-radius`,
/// `--net-split-merged`, all off by default), each against the plain network on the shipped
/// trained model: each changes what it says and nothing else.
#[test]
fn tracker_aids_change_only_what_they_say() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/models/ratrack-synth");
    let (w, cfg) = (root.join("model.safetensors"), root.join("config.toml"));
    let dir = tempfile::tempdir().unwrap();
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let (_, log) = common::synthetic_clip(dir.path(), 0, 1, 24);
    let (w, cfg) = (s(&w), s(&cfg));
    let run = |name: &str, args: &[&str]| {
        let mut a = vec![
            "--tracker",
            "ratrack",
            "--weights",
            &w,
            "--model-config",
            &cfg,
        ];
        a.extend_from_slice(args);
        replay_frames(&log, dir.path(), name, &a)
    };
    let objects = |f: &ratrack::log::LogFrame| -> Vec<Vec<u32>> {
        let t = f.tracks.as_ref().unwrap();
        t.objects.iter().map(|o| o.points.clone()).collect()
    };
    let plain = run("plain", &[]);
    assert_eq!(plain.len(), 24);
    assert!(
        objects(&plain[0]).is_empty(),
        "the original skips the first frame"
    );

    // Self-pair: the first frame gets scores and tracks; the rest are later steps.
    let ff = run("ff", &["--net-first-frame", "self-pair"]);
    let seg0 = ff[0].segmentation.as_ref().unwrap();
    assert!(seg0.scores.iter().any(|&c| c > 0.0));
    assert!(
        !objects(&ff[0]).is_empty(),
        "no object in the self-paired first frame"
    );

    // Absorb: the clusters, hence under RaTrack's rules the objects, keep their count and
    // order and only grow; every absorbed point is marked moving; some object grew.
    let abs = run("abs", &["--net-absorb-radius", "0.5"]);
    let mut grown = 0;
    for (a, b) in plain.iter().zip(&abs) {
        let (oa, ob) = (objects(a), objects(b));
        assert_eq!(oa.len(), ob.len(), "frame {}", a.frame_id);
        let moving = &b.segmentation.as_ref().unwrap().moving;
        for (pa, pb) in oa.iter().zip(&ob) {
            assert!(pa.iter().all(|i| pb.contains(i)), "frame {}", a.frame_id);
            assert!(
                pb.iter().all(|&i| moving[i as usize]),
                "frame {}",
                a.frame_id
            );
            grown += pb.len() - pa.len();
        }
    }
    assert!(grown > 0, "no cluster absorbed a point");

    // Split: up to the first frame that differs the runs are equal; there, some objects of the
    // plain run are cut into more objects with the same points.
    let split = run("split", &["--net-split-merged"]);
    let k = (0..24)
        .find(|&k| objects(&plain[k]) != objects(&split[k]))
        .expect("no merged cluster was split in this clip");
    let (oa, ob) = (objects(&plain[k]), objects(&split[k]));
    assert!(ob.len() > oa.len(), "frame {k}: {oa:?} -> {ob:?}");
    let union = |o: &[Vec<u32>]| {
        let mut u: Vec<u32> = o.iter().flatten().copied().collect();
        u.sort_unstable();
        u
    };
    assert_eq!(union(&oa), union(&ob), "frame {k}");
    for p in ob.iter().filter(|p| !oa.contains(p)) {
        assert!(
            oa.iter().any(|q| p.iter().all(|i| q.contains(i))),
            "frame {k}: {p:?} is not a share of one plain object"
        );
    }
    let r = ratrack::log::LogReader::open(dir.path().join("split.mcap")).unwrap();
    let c = r.tracker_config().unwrap();
    assert_eq!(c["config"]["network"]["split_merged"], true, "{c}");
    let r = ratrack::log::LogReader::open(dir.path().join("ff.mcap")).unwrap();
    let c = r.tracker_config().unwrap();
    assert_eq!(c["config"]["network"]["first_frame"], "self-pair", "{c}");
}
