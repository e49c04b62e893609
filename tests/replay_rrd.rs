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
    let out = dir.path().join("out.mcap");
    ok(
        env!("CARGO_BIN_EXE_ratrack-replay"),
        &[
            log.to_str().unwrap(),
            "--rerun",
            rrd.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
    );

    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scripts/check_rrd.py");
    let mut cmd = Command::new(py);
    cmd.arg(&script).arg(&rrd).arg("--verify");
    for e in [
        "/world",
        "/world/radar",
        "/world/radar/points",
        "/world/radar/ego",
        "/world/ego_path",
        "/world/radar/gt",
        "/world/radar/eval/false_positives",
        "/world/radar/eval/missed",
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
    assert!(has("/world/radar", "Transform3D") && has("/world/radar", "TransformAxes3D"));
    assert!(has("/world/radar/points", "Points3D"));
    assert!(has("/world/radar/ego", "Boxes3D") && has("/world/ego_path", "LineStrips3D"));
    assert!(has("/world/radar/gt", "Boxes3D"));
    assert!(has("/world/radar/eval/false_positives", "Ellipsoids3D"));
    assert!(has("/world/radar/eval/missed", "Boxes3D"));
    assert!(has("/description", "TextDocument"));
    for m in [
        "points",
        "moving_points",
        "clusters",
        "tracks",
        "eval/tp",
        "eval/fp",
        "eval/fn",
        "eval/ids",
    ] {
        assert!(has(&format!("/metrics/{m}"), "Scalars"), "metric {m}");
    }
    // No text on points: the only track label is its velocity arrow's.
    assert_eq!(
        v["labelled_points"],
        serde_json::json!([]),
        "Points3D with labels"
    );
    assert!(
        !ents
            .values()
            .flat_map(|a| a.as_array().unwrap())
            .any(|x| x == "AnnotationContext"),
        "no annotation context (its class names would label every point)"
    );
    // One entity per track: its cluster points and one labelled velocity arrow, cleared when
    // the cluster is absent; trajectories as line strips, cleared when the track ends.
    let tracks: Vec<&String> = ents
        .keys()
        .filter(|k| k.starts_with("/world/radar/tracks/"))
        .collect();
    assert!(tracks.len() >= 3, "{tracks:?}");
    assert!(tracks
        .iter()
        .all(|t| has(t, "Points3D") && has(t, "Arrows3D")));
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
    assert!(statics.contains(&"/world") && statics.contains(&"/world/radar/ego"));
    // The default layout: one blueprint store naming the ego-centric 3D view, the world view,
    // the text and the time series.
    let bps = v["blueprints"].as_array().unwrap();
    assert_eq!(bps.len(), 1, "{bps:?}");
    let views = bps[0]["views"].as_array().unwrap();
    let view = |name: &str| {
        views
            .iter()
            .find(|x| x["name"] == name)
            .unwrap_or_else(|| panic!("no view {name} in {views:?}"))
    };
    use ratrack::viz::blueprint::{EGO_VIEW_NAME, SERIES_VIEW_NAME, WORLD_VIEW_NAME};
    assert_eq!(view(EGO_VIEW_NAME)["class"], "3D");
    assert!(view(EGO_VIEW_NAME)["origin"]
        .as_str()
        .unwrap()
        .ends_with("world/radar"));
    assert_eq!(view(WORLD_VIEW_NAME)["class"], "3D");
    assert_eq!(view(SERIES_VIEW_NAME)["class"], "TimeSeries");
    // The markers are ratrack-eval's outcome: summed over frames they are its all-tracks
    // counts on the same log.
    let e = Command::new(env!("CARGO_BIN_EXE_ratrack-eval"))
        .args(["--gt", out.to_str().unwrap(), "--json"])
        .output()
        .unwrap();
    assert!(e.status.success(), "{}", String::from_utf8_lossy(&e.stderr));
    let ev: serde_json::Value = serde_json::from_slice(&e.stdout).unwrap();
    let all = &ev["all_tracks"];
    for (m, k) in [("tp", "TP"), ("fp", "FP"), ("fn", "FN"), ("ids", "IDS")] {
        assert_eq!(
            v["eval_sums"][format!("/metrics/eval/{m}")].as_f64(),
            all[k].as_f64(),
            "{m}"
        );
    }
    assert!(all["FP"].as_u64().unwrap() > 0 && all["FN"].as_u64().unwrap() > 0);
    let bp_ents = bps[0]["entities"].as_object().unwrap();
    assert!(
        bp_ents
            .values()
            .any(|a| a.as_array().unwrap().iter().any(|x| x == "EyeControls3D")),
        "the ego view's eye is set: {bp_ents:?}"
    );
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
            network: frame == 1,
        })
        .unwrap();
    }
    r.log_evaluation(&[ratrack::viz::FrameMarks::default()])
        .unwrap();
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

/// With the RaTrack network, the recording also holds its extras: the per-point moving score
/// as a colour ramp, the predicted scene flow as arrows and the mean moving score per frame.
#[cfg(feature = "candle")]
#[test]
fn network_recording_has_scores_and_scene_flow() {
    let Some(py) = common::python("the network's recording in rerun-sdk") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let (_, log) = common::synthetic_clip(dir.path(), 7, 1, 6);
    let rrd = dir.path().join("net.rrd");
    let weights = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("datasets/models/ratrack-synth/model.safetensors");
    ok(
        env!("CARGO_BIN_EXE_ratrack-replay"),
        &[
            log.to_str().unwrap(),
            "--tracker",
            "ratrack",
            "--weights",
            weights.to_str().unwrap(),
            "--input-velocity",
            "compensated",
            "--rerun",
            rrd.to_str().unwrap(),
        ],
    );
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scripts/check_rrd.py");
    let mut cmd = Command::new(py);
    cmd.arg(&script).arg(&rrd);
    for e in [
        "/world/radar/moving_score",
        "/world/radar/scene_flow",
        "/metrics/mean_moving_score",
    ] {
        cmd.args(["--expect-entity", e]);
    }
    let o = cmd.output().unwrap();
    assert!(
        o.status.success(),
        "check_rrd.py: {}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let ents = v["entities"].as_object().unwrap();
    assert!(ents["/world/radar/scene_flow"]
        .as_array()
        .unwrap()
        .iter()
        .any(|x| x == "Arrows3D"));
    assert_eq!(v["labelled_points"], serde_json::json!([]));
}
