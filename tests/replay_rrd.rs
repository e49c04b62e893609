//! The Rerun recording of `ratrack-replay --rerun`: loaded with the `rerun-sdk` Python package
//! at the pinned version (scripts/check_rrd.py, via `RATRACK_PYTHON`), it must verify and hold
//! the documented entity tree (src/viz) and timelines.

#![cfg(feature = "rerun")]

use std::path::PathBuf;
use std::process::Command;

mod common;

use common::run_ok as ok;

#[test]
fn recording_loads_in_rerun_sdk_with_the_documented_tree() {
    let Some(py) = common::python("the recording in rerun-sdk") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("vod");
    let logs = dir.path().join("logs");
    ok(
        env!("CARGO_BIN_EXE_vod-synth"),
        &[
            "--out",
            root.to_str().unwrap(),
            "--seed",
            "3",
            "--clips",
            "1",
            "--frames-per-clip",
            "60",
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
    let rrd = dir.path().join("out.rrd");
    ok(
        env!("CARGO_BIN_EXE_ratrack-replay"),
        &[log.to_str().unwrap(), "--rerun", rrd.to_str().unwrap()],
    );

    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scripts/check_rrd.py");
    let mut cmd = Command::new(py);
    cmd.arg(&script).arg(&rrd).arg("--verify");
    for e in [
        "/world",
        "/world/radar",
        "/world/radar/points",
        "/world/radar/velocity",
        "/world/radar/gt",
        "/description",
    ] {
        cmd.args(["--expect-entity", e]);
    }
    for t in ["frame", "sensor_time"] {
        cmd.args(["--expect-timeline", t]);
    }
    let o = cmd.output().unwrap();
    assert!(
        o.status.success(),
        "check_rrd.py: {}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["rerun_version"], "0.36.3");
    assert_eq!(v["verified"], true);
    let tl: Vec<&str> = v["timelines"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_str().unwrap())
        .collect();
    assert_eq!(tl, ["frame", "sensor_time"], "no wall-clock timeline");
    let ents = v["entities"].as_object().unwrap();
    let has = |e: &str, arch: &str| {
        ents.get(e)
            .and_then(|a| a.as_array())
            .is_some_and(|a| a.iter().any(|x| x == arch))
    };
    assert!(has("/world", "ViewCoordinates"));
    assert!(has("/world/radar", "Transform3D") && has("/world/radar", "AnnotationContext"));
    assert!(has("/world/radar/points", "Points3D"));
    assert!(has("/world/radar/velocity", "Arrows3D"));
    assert!(has("/world/radar/gt", "Boxes3D") && has("/world/radar/gt", "AnnotationContext"));
    assert!(has("/description", "TextDocument"));
    for m in ["points", "moving_points", "clusters", "tracks"] {
        assert!(has(&format!("/metrics/{m}"), "Scalars"), "metric {m}");
    }
    // One entity per track: its cluster points with its own annotation context, cleared when
    // the cluster is absent; trajectories as line strips, cleared when the track ends.
    let tracks: Vec<&String> = ents
        .keys()
        .filter(|k| k.starts_with("/world/radar/tracks/") && !k.ends_with("/label"))
        .collect();
    assert!(tracks.len() >= 3, "{tracks:?}");
    assert!(tracks
        .iter()
        .all(|t| has(t, "Points3D") && has(t, "AnnotationContext")));
    assert!(tracks.iter().any(|t| has(t, "Clear")));
    let trails: Vec<&String> = ents
        .keys()
        .filter(|k| k.starts_with("/world/trajectories/"))
        .collect();
    assert_eq!(trails.len(), tracks.len());
    assert!(trails.iter().all(|t| has(t, "LineStrips3D")));
    assert!(
        trails.iter().any(|t| has(t, "Clear")),
        "ended tracks clear their trajectory"
    );
    let statics: Vec<&str> = v["static_entities"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_str().unwrap())
        .collect();
    assert!(statics.contains(&"/world") && statics.contains(&"/world/radar/gt"));
}

#[test]
fn recorder_handles_empty_and_unposed_frames_in_memory() {
    use ratrack::tracker::FrameResult;
    use ratrack::viz::{RerunRecorder, VizFrame};
    let (rec, _storage) = rerun::RecordingStreamBuilder::new("t").memory().unwrap();
    let mut r = RerunRecorder::from_stream(rec).unwrap();
    let res = FrameResult::default();
    for frame in 0..3 {
        r.log_frame(&VizFrame {
            frame,
            timestamp_ns: 1_000 + frame as u64,
            points: &[],
            pose: None,
            result: &res,
            gt: &[],
        })
        .unwrap();
    }
    r.finish().unwrap();
}

/// Same input, same recording: two replays of one log give recordings that
/// `rerun rrd compare --unordered` (the pinned rerun-sdk CLI) finds equal, and a replay with
/// another setting does not. The bytes themselves differ: Rerun gives every row and chunk a
/// TUID from the wall clock and a random part, and its batcher emits one flush's per-entity
/// chunks in no fixed order (see `viz::recorder`); Rerun's data model is unordered, so this
/// content comparison is the one that means "the same recording".
#[test]
fn two_replays_of_one_log_give_equal_recordings() {
    let Some(py) = common::python("rerun rrd compare") else {
        return;
    };
    let rerun_cli = std::path::Path::new(&py).with_file_name("rerun");
    let dir = tempfile::tempdir().unwrap();
    let (_, log) = common::synthetic_clip(dir.path(), 5, 1, 40);
    let rrds: Vec<PathBuf> = (0..3)
        .map(|i| dir.path().join(format!("r{i}.rrd")))
        .collect();
    for (i, r) in rrds.iter().enumerate() {
        let mut args = vec![log.to_str().unwrap(), "--rerun", r.to_str().unwrap()];
        if i == 2 {
            args.extend(["--max-age", "1"]);
        }
        ok(env!("CARGO_BIN_EXE_ratrack-replay"), &args);
    }
    let compare = |a: &PathBuf, b: &PathBuf| {
        Command::new(&rerun_cli)
            .args(["rrd", "compare", "--unordered"])
            .args([a, b])
            .output()
            .unwrap()
    };
    let o = compare(&rrds[0], &rrds[1]);
    assert!(
        o.status.success(),
        "rerun rrd compare: {}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        !compare(&rrds[0], &rrds[2]).status.success(),
        "the comparison must see another tracker setting"
    );
}
