//! End-to-end: vod-synth → vod2mcap → a replay-style output log with tracks (and the same
//! tracks as a RaTrack result directory) → ratrack-eval on every input kind.

use std::path::Path;
use std::process::{Command, Output};

use ratrack::eval::gt::GtBuildOptions;
use ratrack::eval::mcap_input::McapInput;
use ratrack::log::tracks::{TrackChannels, TrackedObject, TrackerKind, TracksRecord};
use ratrack::log::{LogReader, LogWriter, LogWriterOptions};
use ratrack::tracker::results::result_line;
use serde_json::Value;

fn run(exe: &str, args: &[&str], cwd: &Path) -> Output {
    Command::new(exe)
        .args(args)
        .current_dir(cwd)
        .env("RATRACK_QUIET", "1")
        .output()
        .expect("run binary")
}

fn ok(o: &Output) -> &Output {
    assert!(
        o.status.success(),
        "failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

fn json(o: &Output) -> Value {
    serde_json::from_slice(&ok(o).stdout).expect("JSON on stdout")
}

#[test]
fn evaluates_replay_logs_result_dirs_and_jsonl() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    ok(&run(
        env!("CARGO_BIN_EXE_vod-synth"),
        &[
            "--out",
            "vod",
            "--clips",
            "1",
            "--frames-per-clip",
            "25",
            "--seed",
            "3",
        ],
        d,
    ));
    let clips = std::fs::read_to_string(d.join("vod/ratrack_clips.csv")).unwrap();
    let clip = clips
        .lines()
        .nth(1)
        .unwrap()
        .split(',')
        .next()
        .unwrap()
        .to_string();
    ok(&run(
        env!("CARGO_BIN_EXE_vod2mcap"),
        &["--vod", "vod", "--clip", &clip, "--out", "in.mcap"],
        d,
    ));

    // GT as the evaluator builds it.
    let mut m = McapInput::default();
    m.add_log(&d.join("in.mcap"), GtBuildOptions::standard())
        .unwrap();
    let frames = &m.gt.sequences[&clip];
    let n_obj: usize = frames
        .values()
        .map(|v| v.iter().filter(|o| o.points.len() >= 5).count())
        .sum();
    assert!(
        n_obj > 20,
        "the synthetic clip should have moving objects with points ({n_obj})"
    );

    // A replay-style output with perfect tracks, and the same tracks in the RaTrack format.
    let reader = LogReader::open(d.join("in.mcap")).unwrap();
    let mut w = LogWriter::create(d.join("out.mcap"), &LogWriterOptions::default()).unwrap();
    w.copy_metadata(&reader).unwrap();
    w.copy_channels(&reader).unwrap();
    let tc = TrackChannels::register(&mut w).unwrap();
    tc.write_config(
        &mut w,
        reader.metadata().first_frame,
        &serde_json::json!({"tracker": "perfect"}),
    )
    .unwrap();
    std::fs::create_dir_all(d.join("res").join(&clip)).unwrap();
    for f in reader.frames() {
        let f = f.unwrap();
        w.copy_frame(&f).unwrap();
        let objs = frames.get(&f.frame_id).cloned().unwrap_or_default();
        let tracked: Vec<TrackedObject> = objs
            .iter()
            .map(|o| TrackedObject {
                track_id: o.id + 1000,
                confidence: 0.75,
                points: o.points.clone(),
                centroid: [0.0; 3],
            })
            .collect();
        tc.write_tracks(
            &mut w,
            &TracksRecord {
                clip: f.clip.clone(),
                frame: f.frame_id,
                tracker: TrackerKind::Classical,
                objects: tracked,
            },
        )
        .unwrap();
        let rt: Vec<(i64, f64, Vec<[f32; 3]>)> = objs
            .iter()
            .map(|o| {
                (
                    o.id + 1000,
                    0.75,
                    o.points
                        .iter()
                        .map(|&i| f.points[i as usize].xyz())
                        .collect(),
                )
            })
            .collect();
        std::fs::write(
            d.join("res")
                .join(&clip)
                .join(format!("{:05}.txt", f.frame_id)),
            rt.iter()
                .map(|(id, conf, pts)| result_line(*id, *conf as f32, pts.iter().copied()))
                .collect::<String>(),
        )
        .unwrap();
    }
    w.finish().unwrap();

    let eval = env!("CARGO_BIN_EXE_ratrack-eval");
    // 1. The replay output alone.
    let a = json(&run(eval, &["--gt", "out.mcap", "--json"], d));
    let c = &a["combined"];
    assert_eq!(c["MOTA"], 1.0);
    assert_eq!(
        (c["IDS"].as_u64(), c["FP"].as_u64(), c["FN"].as_u64()),
        (Some(0), Some(0), Some(0))
    );
    assert_eq!(c["TP"].as_u64(), Some(n_obj as u64));
    assert_eq!(
        a["per_clip"]
            .as_object()
            .unwrap()
            .keys()
            .collect::<Vec<_>>(),
        [&clip]
    );
    // 2. GT log + RaTrack result directory (coordinates matched to the clouds).
    let b = json(&run(
        eval,
        &["--gt", "in.mcap", "--pred", "res", "--json"],
        d,
    ));
    assert_eq!(a["combined"], b["combined"]);
    assert_eq!(a["sweep"], b["sweep"]);
    // 3. GT log + the replay log as predictions; a directory of logs works as --gt too.
    std::fs::create_dir_all(d.join("logs")).unwrap();
    std::fs::copy(d.join("in.mcap"), d.join("logs/in.mcap")).unwrap();
    let c3 = json(&run(
        eval,
        &["--gt", "logs", "--pred", "out.mcap", "--json"],
        d,
    ));
    assert_eq!(a["combined"], c3["combined"]);
    // 4. ratrack2024: unlifted boxes give other GT objects; unmatched tracks are never FP.
    let r = json(&run(
        eval,
        &["--gt", "out.mcap", "--protocol", "ratrack2024", "--json"],
        d,
    ));
    assert_eq!(r["all_tracks"]["FP"], 0);
    assert_eq!(r["config"]["gt_box"], "ratrack2024");
    assert_eq!(r["config"]["point_matching"], "coordinate_pairs");
    assert_ne!(
        r["all_tracks"]["TP"], a["all_tracks"]["TP"],
        "unlifted boxes should change the GT"
    );
    // 4b. A region of interest: GT outside removed, the (perfect) tracks outside ignored, so
    //     nothing becomes an FP or an FN; the region is echoed in the output.
    let roi = json(&run(
        eval,
        &["--gt", "out.mcap", "--roi", "azimuth=-8:8", "--json"],
        d,
    ));
    let tp_in = roi["combined"]["TP"].as_u64().unwrap();
    assert!(tp_in > 0 && tp_in < n_obj as u64, "{tp_in} of {n_obj}");
    assert_eq!(roi["combined"]["MOTA"], 1.0);
    assert_eq!(roi["config"]["roi"], "azimuth=-8:8");
    let removed = roi["config"]["roi_gt_removed"].as_u64().unwrap();
    assert!(removed > 0);
    assert_eq!(roi["roi_ignored_predictions"].as_u64(), Some(removed));
    // VoD labels only the camera's view: camera-fov keeps (nearly) every GT object.
    let fov = json(&run(
        eval,
        &["--gt", "out.mcap", "--roi", "camera-fov", "--json"],
        d,
    ));
    assert!(fov["combined"]["TP"].as_u64().unwrap() + 3 >= n_obj as u64);
    // The breakdowns have range and speed bins from the log's points.
    assert!(a["breakdowns"]["by_range"].as_array().unwrap().len() == 5);
    let in_bins: u64 = a["breakdowns"]["by_range"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| b["TP"].as_u64().unwrap())
        .sum();
    assert_eq!(in_bins, n_obj as u64);
    // 5. A cut-off log: evaluated up to its last complete frame with a warning, or rejected
    //    with a message naming the file; never a panic.
    let bytes = std::fs::read(d.join("out.mcap")).unwrap();
    std::fs::write(d.join("cut.mcap"), &bytes[..bytes.len() * 2 / 3]).unwrap();
    let o = run(eval, &["--gt", "cut.mcap", "--json"], d);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(matches!(o.status.code(), Some(0) | Some(2)), "{err}");
    assert!(err.contains("cut.mcap"), "{err}");
    // 6. A result file of a frame outside the GT clip's frames is an error naming it ...
    let stray = d.join("res").join(&clip).join("99999.txt");
    std::fs::write(&stray, "NA 1 -1 -1 0.5 1 1.0 2.0 3.0\n").unwrap();
    let o = run(eval, &["--gt", "in.mcap", "--pred", "res", "--json"], d);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("99999.txt") && err.contains("outside the ground truth"),
        "{err}"
    );
    std::fs::remove_file(&stray).unwrap();
    // ... and files of a clip the GT does not hold are skipped with a warning.
    let other = d.join("res").join("another_clip");
    std::fs::create_dir_all(&other).unwrap();
    std::fs::write(other.join("00001.txt"), "NA 1 -1 -1 0.5 1 1.0 2.0 3.0\n").unwrap();
    let o = run(eval, &["--gt", "in.mcap", "--pred", "res", "--json"], d);
    assert!(String::from_utf8_lossy(&o.stderr).contains("1 result files have no radar frame"));
    assert_eq!(json(&o)["combined"], a["combined"]);
    std::fs::remove_dir_all(&other).unwrap();
    // 7. A result file with a point that is not in the cloud.
    let mut files: Vec<_> = std::fs::read_dir(d.join("res").join(&clip))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    let f0 = files[0].clone();
    std::fs::write(&f0, "NA 1 -1 -1 0.5 1 999.0 999.0 999.0\n").unwrap();
    let o = run(eval, &["--gt", "in.mcap", "--pred", "res"], d);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains(":1:") && err.contains("not in the frame"),
        "{err}"
    );
}
