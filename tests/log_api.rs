//! The log API as `ratrack-replay` and `ratrack-eval` use it, through the public exports only:
//! convert with vod2mcap, copy the input log into an output log frame by frame with tracker
//! channels, read the output back.

#[path = "vod2mcap_fixture/mod.rs"]
mod vod2mcap_fixture;

use ratrack::log::tracks::{
    SegmentationRecord, TrackChannels, TrackedObject, TrackerKind, TracksRecord,
};
use ratrack::log::{LogError, LogReader, LogWriter, LogWriterOptions, TOPIC_POINTS};
use vod2mcap_fixture::*;

#[test]
fn replay_then_evaluate_through_the_public_api() {
    let dir = tempfile::tempdir().unwrap();
    let vod = write_vod(dir.path());
    let input = dir.path().join("clip_a.mcap");
    let o = vod2mcap(&[
        "--vod",
        s(&vod.root),
        "--clip",
        "clip_a",
        "--out",
        s(&input),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));

    // Replay side.
    let reader = LogReader::open(&input).unwrap();
    let output = dir.path().join("tracked.mcap");
    let mut w = LogWriter::create(&output, &LogWriterOptions::default()).unwrap();
    w.copy_metadata(&reader).unwrap();
    w.copy_channels(&reader).unwrap();
    let tc = TrackChannels::register(&mut w).unwrap();
    tc.write_config(
        &mut w,
        reader.metadata().first_frame,
        &serde_json::json!({"tracker": "classical", "min_points": 2}),
    )
    .unwrap();
    let mut frames = reader.frames();
    for f in frames.by_ref() {
        let f = f.unwrap();
        w.copy_frame(&f).unwrap();
        let n = f.points.len();
        let moving: Vec<bool> = f
            .points
            .iter()
            .map(|p| p.v_r_compensated.abs() > 0.5)
            .collect();
        tc.write_segmentation(
            &mut w,
            &SegmentationRecord {
                clip: f.clip.clone(),
                frame: f.frame_id,
                scores: vec![0.5; n],
                moving: moving.clone(),
            },
        )
        .unwrap();
        let idx: Vec<u32> = (0..n as u32).filter(|&i| moving[i as usize]).collect();
        let objects = vec![TrackedObject {
            track_id: 1,
            confidence: 0.9,
            points: idx,
            centroid: [0.0; 3],
        }];
        tc.write_tracks(
            &mut w,
            &TracksRecord {
                clip: f.clip.clone(),
                frame: f.frame_id,
                tracker: TrackerKind::Ratrack,
                objects,
            },
        )
        .unwrap();
    }
    assert!(frames.truncation().is_none());
    // Writing the config late is refused.
    let late = tc.write_config(&mut w, 0, &serde_json::json!({}));
    assert!(matches!(late, Err(LogError::Usage { .. })));
    w.finish().unwrap();

    // Evaluation side.
    let out = LogReader::open(&output).unwrap();
    assert!(out.has_channel(TOPIC_POINTS) && out.has_channel(ratrack::log::tracks::TOPIC_TRACKS));
    assert_eq!(out.tracker_config().unwrap()["min_points"], 2);
    let (frames, trunc) = out.read_all().unwrap();
    assert!(trunc.is_none());
    assert_eq!(frames.len(), 10);
    for f in &frames {
        let seg = f.segmentation.as_ref().unwrap();
        let tr = f.tracks.as_ref().unwrap();
        assert_eq!(seg.moving.len(), f.points.len());
        assert_eq!(tr.tracker, TrackerKind::Ratrack);
        let moving_idx: Vec<u32> = seg
            .moving
            .iter()
            .enumerate()
            .filter(|(_, m)| **m)
            .map(|(i, _)| i as u32)
            .collect();
        assert_eq!(tr.objects[0].points, moving_idx);
        assert!(f.labelled && !f.labels.is_empty());
        assert_eq!(f.label_boxes.len(), f.labels.len());
    }

    // An output whose tracks point past the frame's points is rejected on reading.
    let bad = dir.path().join("bad.mcap");
    let mut w = LogWriter::create(&bad, &LogWriterOptions::default()).unwrap();
    w.copy_metadata(&reader).unwrap();
    w.copy_channels(&reader).unwrap();
    let tc = TrackChannels::register(&mut w).unwrap();
    let f0 = reader.frames().next().unwrap().unwrap();
    w.copy_frame(&f0).unwrap();
    let objects = vec![TrackedObject {
        track_id: 1,
        confidence: 1.0,
        points: vec![f0.points.len() as u32],
        centroid: [0.0; 3],
    }];
    tc.write_tracks(
        &mut w,
        &TracksRecord {
            clip: f0.clip.clone(),
            frame: f0.frame_id,
            tracker: TrackerKind::Classical,
            objects,
        },
    )
    .unwrap();
    w.finish().unwrap();
    let e = LogReader::open(&bad).unwrap().read_all().unwrap_err();
    assert!(
        e.to_string().contains("bad.mcap") && e.to_string().contains("out of range"),
        "{e}"
    );
}
