//! Round-trip tests of the log layer: write records, read them back equal.

use std::collections::BTreeMap;

use nalgebra::Matrix4;

use super::tracks::{SegmentationRecord, TrackChannels, TrackedObject, TrackerKind, TracksRecord};
use super::*;
use crate::dataset::{Calib, Frame, ObjectLabel, Pose, RadarPoint, RadarVariant, Split};

fn calib() -> Calib {
    let p = [
        1495.468642,
        0.0,
        961.272442,
        0.0,
        0.0,
        1495.468642,
        624.89592,
        0.0,
        0.0,
        0.0,
        1.0,
        0.0,
    ];
    let mut p2 = [[0.0; 4]; 3];
    for r in 0..3 {
        p2[r].copy_from_slice(&p[r * 4..r * 4 + 4]);
    }
    let tr = [
        -0.013857,
        -0.9997468,
        0.01772762,
        0.05283124,
        0.10934269,
        -0.01913807,
        -0.99381983,
        0.98100483,
        0.99390751,
        -0.01183297,
        0.1095802,
        1.44445002,
        0.0,
        0.0,
        0.0,
        1.0,
    ];
    let tl = [
        -0.0079802, -0.9998541, 0.0151049, 0.151, 0.118497, -0.0159445, -0.9928264, -0.461,
        0.9929224, -0.0061331, 0.1186069, -0.915, 0.0, 0.0, 0.0, 1.0,
    ];
    Calib {
        p2,
        t_camera_radar: Matrix4::from_row_slice(&tr),
        t_camera_lidar: Some(Matrix4::from_row_slice(&tl)),
    }
}

fn pose(i: u32) -> Pose {
    let x = 0.5 * f64::from(i) + 0.123456789;
    let m = Matrix4::from_row_slice(&[
        0.0, 0.0, 1.0, x, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.2994, 0.0, 0.0, 0.0, 1.0,
    ]);
    Pose {
        odom_camera: m,
        map_camera: m,
        utm_camera: m,
    }
}

fn label(i: usize, frame: u32) -> ObjectLabel {
    ObjectLabel {
        class: ["Car", "Pedestrian", "Cyclist", "rider"][i % 4].to_string(),
        moving: Some(i.is_multiple_of(2)),
        track_id: Some(1000 + i as i64),
        occluded: (i % 3) as i32,
        alpha: -1.695151,
        bbox: [1024.9094, 749.8022, 1323.8103, 1044.4847 + f64::from(frame)],
        hwl: [1.6, 1.8, 4.2],
        location: [1.5 + i as f64, 2.777677, 12.0 + 0.1 * f64::from(frame)],
        rot_y: -1.4137167,
        score: if i == 1 { None } else { Some(1.0) },
    }
}

/// Frame `id`: every 5th frame has no pose, every 7th no labels, frame 3 has zero labels
/// and a NaN coordinate.
fn frame(id: u32) -> Frame {
    let n = 20 + (id as usize * 7) % 50;
    let mut points: Vec<RadarPoint> = (0..n)
        .map(|k| {
            let k = k as f32;
            RadarPoint::from_array([
                5.0 + k * 0.37 + id as f32 * 0.01,
                -3.0 + k * 0.11,
                0.1 * k - 1.0,
                -13.0 + k,
                -2.5 + 0.01 * k,
                0.3 - 0.02 * k,
                0.0,
            ])
        })
        .collect();
    if id == 3 {
        // Edge values inside the readers' ranges (dataset::limits) must survive exactly.
        points[0].x = -1e4;
        points[1].y = f32::from_bits(0x8000_0000); // -0.0
    }
    let labels = if id % 7 == 6 {
        None
    } else if id == 3 {
        Some(Vec::new())
    } else {
        Some((0..(id as usize % 5 + 1)).map(|i| label(i, id)).collect())
    };
    Frame {
        id,
        points,
        labels,
        calib: calib(),
        pose: if id % 5 == 4 { None } else { Some(pose(id)) },
    }
}

fn info(first: u32, last: u32) -> ClipInfo {
    ClipInfo {
        dataset: "View-of-Delft".into(),
        clip: "delft_test".into(),
        split: Some(Split::Val),
        first_frame: first,
        last_frame: last,
        frame_count: (last - first + 1) as usize,
        radar_variant: RadarVariant::Single,
        source_root: "/data/vod".into(),
    }
}

fn write_log(path: &std::path::Path, frames: &[Frame], chunk_size: u64) {
    let opts = LogWriterOptions {
        chunk_size,
        ..Default::default()
    };
    let first = frames.first().map_or(0, |f| f.id);
    let last = frames.last().map_or(0, |f| f.id);
    let mut w = VodLogWriter::create(path, info(first, last), &opts).unwrap();
    for f in frames {
        let warnings = if f.pose.is_none() {
            vec![format!("pose/{:05}.json: empty file", f.id)]
        } else {
            vec![]
        };
        w.write_frame(f, &warnings).unwrap();
    }
    w.finish().unwrap();
}

fn bits(p: &[RadarPoint]) -> Vec<[u32; 7]> {
    p.iter().map(|p| p.to_array().map(f32::to_bits)).collect()
}

fn assert_frame_eq(got: &LogFrame, want: &Frame) {
    assert_eq!(got.frame_id, want.id);
    assert_eq!(got.clip, "delft_test");
    assert_eq!(got.timestamp_ns, frame_time_ns(want.id));
    assert_eq!(bits(&got.points), bits(&want.points), "frame {}", want.id);
    assert_eq!(got.labelled, want.labels.is_some());
    assert_eq!(&got.labels, want.labels.as_ref().unwrap_or(&Vec::new()));
    assert_eq!(got.label_boxes.len(), got.labels.len());
    assert_eq!(got.camera_pose, want.pose);
    assert_eq!(got.calib, want.calib);
    assert_eq!(
        got.pose,
        want.pose.map(|p| p.odom_camera * want.calib.t_camera_radar)
    );
    assert_eq!(got.warnings.is_empty(), want.pose.is_some());
    if want
        .points
        .iter()
        .all(|p| p.to_array().iter().all(|v| !v.is_nan()))
    {
        assert_eq!(&got.to_frame(), want);
    }
}

#[test]
fn frames_round_trip_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.mcap");
    let frames: Vec<Frame> = (0..30).map(frame).collect();
    write_log(&path, &frames, CHUNK_SIZE_FOR_TESTS);
    let r = LogReader::open(&path).unwrap();
    let md = r.metadata();
    assert_eq!(md.clip, "delft_test");
    assert_eq!(md.split, Some(Split::Val));
    assert_eq!((md.first_frame, md.last_frame, md.frame_count), (0, 29, 30));
    assert_eq!(md.radar_variant, RadarVariant::Single);
    assert_eq!(md.converter, "vod2mcap");
    assert_eq!(md.calibration.as_ref(), Some(&calib()));
    assert!(md.has_summary);
    assert!(r.tracker_config().is_none());
    let (got, trunc) = r.read_all().unwrap();
    assert!(trunc.is_none());
    assert_eq!(got.len(), frames.len());
    for (g, w) in got.iter().zip(&frames) {
        assert_frame_eq(g, w);
    }
    // Radar-frame box: bottom-centre lifted by h/2, heading −(rot_y + π/2).
    let b = &got[1].label_boxes[0];
    let l = &got[1].labels[0];
    assert_eq!(*b, l.radar_box(&calib()));
    assert_eq!(got[1].label_boxes, frames[1].radar_boxes());
}

const CHUNK_SIZE_FOR_TESTS: u64 = 4096;

#[test]
fn output_is_deterministic() {
    let dir = tempfile::tempdir().unwrap();
    let frames: Vec<Frame> = (10..20).map(frame).collect();
    let a = dir.path().join("a.mcap");
    let b = dir.path().join("b.mcap");
    write_log(&a, &frames, CHUNK_SIZE_FOR_TESTS);
    write_log(&b, &frames, CHUNK_SIZE_FOR_TESTS);
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
}

#[test]
fn truncated_log_yields_complete_frames_and_a_warning() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("full.mcap");
    let frames: Vec<Frame> = (0..60).map(frame).collect();
    write_log(&path, &frames, CHUNK_SIZE_FOR_TESTS);
    let bytes = std::fs::read(&path).unwrap();
    let mut seen_partial = false;
    for frac in [0.2, 0.35, 0.5, 0.77, 0.9, 0.97] {
        let cut = (bytes.len() as f64 * frac) as usize;
        let p = dir.path().join(format!("cut{cut}.mcap"));
        std::fs::write(&p, &bytes[..cut]).unwrap();
        let r = LogReader::open(&p).unwrap();
        assert!(!r.metadata().has_summary);
        let (got, trunc) = r.read_all().unwrap();
        for (g, w) in got.iter().zip(&frames) {
            assert_frame_eq(g, w);
        }
        let Some(t) = trunc else {
            // Cut inside the summary section: the data section is whole.
            assert_eq!(
                got.len(),
                frames.len(),
                "cut at {cut}: frames lost without a warning"
            );
            continue;
        };
        assert!(
            got.len() < frames.len(),
            "cut at {cut}: {} frames",
            got.len()
        );
        assert_eq!(t.frames_read, got.len());
        assert_eq!(t.last_frame, got.last().map(|f| f.frame_id));
        let msg = t.to_string();
        assert!(
            msg.contains(&p.display().to_string()) && msg.contains("cut off"),
            "{msg}"
        );
        if !got.is_empty() {
            seen_partial = true;
            assert!(
                msg.contains(&format!(
                    "stopped after frame {:05}",
                    got.last().unwrap().frame_id
                )),
                "{msg}"
            );
        }
    }
    assert!(
        seen_partial,
        "no cut kept any frame: chunks too large for the test"
    );
}

#[test]
fn frame_is_complete_only_with_all_its_messages() {
    // Cut inside the last chunk of a log whose every frame is its own chunk: the frame whose
    // messages are partly missing must not be returned.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("full.mcap");
    let frames: Vec<Frame> = (0..8).map(frame).collect();
    write_log(&path, &frames, 64);
    let bytes = std::fs::read(&path).unwrap();
    let r = LogReader::open(&path).unwrap();
    let n_full = r.read_all().unwrap().0.len();
    assert_eq!(n_full, 8);
    let mut counts = Vec::new();
    for cut in (200..bytes.len()).step_by(97) {
        let p = dir.path().join("cut.mcap");
        std::fs::write(&p, &bytes[..cut]).unwrap();
        match LogReader::open(&p) {
            Ok(r) => match r.read_all() {
                Ok((got, _)) => {
                    for (g, w) in got.iter().zip(&frames) {
                        assert_frame_eq(g, w);
                    }
                    counts.push(got.len());
                }
                Err(e) => panic!("cut at {cut}: {e}"),
            },
            Err(e) => assert!(
                matches!(e, LogError::Foreign { .. } | LogError::Corrupt { .. }),
                "cut at {cut}: {e}"
            ),
        }
    }
    assert!(counts.windows(2).all(|w| w[0] <= w[1]), "{counts:?}");
    assert!(counts.iter().any(|&c| c > 0 && c < 8), "{counts:?}");
}

#[test]
fn foreign_mcap_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("other.mcap");
    {
        let f = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
        let mut w = mcap::WriteOptions::new()
            .library("some-other-tool")
            .create(f)
            .unwrap();
        let s = w.add_schema("Foo", "jsonschema", b"{}").unwrap();
        let c = w
            .add_channel(s, "/camera/foo", "json", &BTreeMap::new())
            .unwrap();
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: c,
                sequence: 0,
                log_time: 1,
                publish_time: 1,
            },
            b"{}",
        )
        .unwrap();
        w.finish().unwrap();
    }
    let e = LogReader::open(&path).err().expect("must fail");
    let msg = e.to_string();
    assert!(matches!(e, LogError::Foreign { .. }), "{msg}");
    assert!(
        msg.contains("other.mcap")
            && msg.contains("/camera/foo")
            && msg.contains("some-other-tool"),
        "{msg}"
    );
}

#[test]
fn ratrack_metadata_without_the_channels_names_the_missing_channel() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("partial.mcap");
    let mut w = LogWriter::create(&path, &LogWriterOptions::default()).unwrap();
    let mut md = BTreeMap::new();
    md.insert("format".to_string(), FORMAT.to_string());
    w.write_metadata(METADATA_NAME, &md).unwrap();
    w.add_json_channel(TOPIC_FRAME, "ratrack.FrameInfo", "{}")
        .unwrap();
    w.finish().unwrap();
    let msg = LogReader::open(&path).err().expect("must fail").to_string();
    assert!(
        msg.contains("partial.mcap") && msg.contains("no channel /radar/points"),
        "{msg}"
    );
}

#[test]
fn not_mcap_and_corrupt_files_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let empty = dir.path().join("empty.mcap");
    std::fs::write(&empty, b"").unwrap();
    let e = LogReader::open(&empty).err().unwrap();
    assert!(
        matches!(e, LogError::NotMcap { .. }) && e.to_string().contains("empty.mcap"),
        "{e}"
    );
    let text = dir.path().join("text.mcap");
    std::fs::write(&text, b"hello, this is not an mcap file at all").unwrap();
    assert!(matches!(
        LogReader::open(&text),
        Err(LogError::NotMcap { .. })
    ));
    let missing = dir.path().join("missing.mcap");
    assert!(matches!(
        LogReader::open(&missing),
        Err(LogError::Io { .. })
    ));

    // Damage the middle of the file: a CRC or parse error, reported, never a panic.
    let path = dir.path().join("ok.mcap");
    write_log(
        &path,
        &(0..40).map(frame).collect::<Vec<_>>(),
        CHUNK_SIZE_FOR_TESTS,
    );
    let good = std::fs::read(&path).unwrap();
    let data_end = mcap::read::footer(&good).unwrap().summary_start as usize;
    for frac in [0.3, 0.5, 0.7, 0.9] {
        let mut bytes = good.clone();
        let at = (data_end as f64 * frac) as usize;
        for b in &mut bytes[at..at + 64] {
            *b ^= 0x5a;
        }
        let bad = dir.path().join("bad.mcap");
        std::fs::write(&bad, &bytes).unwrap();
        // Damage inside the data section is an error (chunk/data CRC or a broken record),
        // never a silent success nor a mere cut-off warning.
        let e = match LogReader::open(&bad) {
            Err(e) => e,
            Ok(r) => r
                .read_all()
                .map(|(f, t)| (f.len(), t))
                .expect_err("damage must be an error"),
        };
        assert!(e.to_string().contains("bad.mcap"), "{e}");
    }
}

#[test]
fn replay_output_round_trips_tracker_channels() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("in.mcap");
    let frames: Vec<Frame> = (100..112).map(frame).collect();
    write_log(&input, &frames, CHUNK_SIZE_FOR_TESTS);
    let r = LogReader::open(&input).unwrap();

    let output = dir.path().join("out.mcap");
    let mut w = LogWriter::create(&output, &LogWriterOptions::default()).unwrap();
    w.copy_metadata(&r).unwrap();
    w.copy_channels(&r).unwrap();
    let tc = TrackChannels::register(&mut w).unwrap();
    let cfg = serde_json::json!({"tracker": "classical", "eps_m": 1.5});
    tc.write_config(&mut w, 100, &cfg).unwrap();
    let mut want = Vec::new();
    for f in r.frames() {
        let f = f.unwrap();
        w.copy_frame(&f).unwrap();
        let n = f.points.len();
        let seg = SegmentationRecord {
            clip: f.clip.clone(),
            frame: f.frame_id,
            scores: (0..n).map(|i| i as f32 / n as f32).collect(),
            moving: (0..n).map(|i| i % 3 == 0).collect(),
        };
        let tr = TracksRecord {
            clip: f.clip.clone(),
            frame: f.frame_id,
            tracker: TrackerKind::Classical,
            objects: vec![TrackedObject {
                track_id: 7,
                confidence: 0.75,
                points: vec![0, 3, 6],
                centroid: [1.0, 2.5, -0.25],
            }],
        };
        tc.write_segmentation(&mut w, &seg).unwrap();
        tc.write_tracks(&mut w, &tr).unwrap();
        want.push((seg, tr));
    }
    w.finish().unwrap();

    let r2 = LogReader::open(&output).unwrap();
    assert_eq!(
        r2.metadata(),
        &LogMetadata {
            library: r2.metadata().library.clone(),
            ..r.metadata().clone()
        }
    );
    assert_eq!(r2.tracker_config(), Some(&cfg));
    let (got, trunc) = r2.read_all().unwrap();
    assert!(trunc.is_none());
    assert_eq!(got.len(), frames.len());
    for ((g, f), (seg, tr)) in got.iter().zip(&frames).zip(&want) {
        assert_frame_eq(g, f);
        assert_eq!(g.segmentation.as_ref(), Some(seg));
        assert_eq!(g.tracks.as_ref(), Some(tr));
    }

    // copy_log of the output again keeps everything but the config.
    let again = dir.path().join("again.mcap");
    let mut w = LogWriter::create(&again, &LogWriterOptions::default()).unwrap();
    let (n, t) = w.copy_log(&r2).unwrap();
    w.finish().unwrap();
    assert_eq!((n, t), (frames.len(), None));
    let (got2, _) = LogReader::open(&again).unwrap().read_all().unwrap();
    for (a, b) in got2.iter().zip(&got) {
        assert_eq!(a.tracks, b.tracks);
        assert_eq!(bits(&a.points), bits(&b.points));
    }
}

#[test]
fn writer_rejects_out_of_order_frames_and_leaves_nothing_behind() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("x.mcap");
    {
        let mut w = VodLogWriter::create(&path, info(0, 9), &LogWriterOptions::default()).unwrap();
        w.write_frame(&frame(5), &[]).unwrap();
        let e = w.write_frame(&frame(4), &[]).expect_err("out of order");
        assert!(e.to_string().contains("frame order"), "{e}");
        // dropped without finish
    }
    assert!(!path.exists());
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        0,
        "temp file left behind"
    );
}

#[test]
fn frame_times_are_fixed_from_the_frame_number() {
    assert_eq!(frame_time_ns(0), EPOCH_NS);
    assert_eq!(frame_time_ns(544) - EPOCH_NS, 54_400_000_000);
    assert_eq!(frame_of_time_ns(frame_time_ns(9930)), Some(9930));
    assert_eq!(frame_of_time_ns(EPOCH_NS + 1), None);
}

proptest::proptest! {
    #[test]
    fn point_bytes_round_trip(raw in proptest::collection::vec(proptest::prelude::any::<u32>(), 0..70)) {
        let n = raw.len() / 7 * 7;
        let pts: Vec<RadarPoint> = raw[..n].chunks(7).map(|c| {
            let mut a = [0f32; 7];
            for (v, b) in a.iter_mut().zip(c) { *v = f32::from_bits(*b); }
            RadarPoint::from_array(a)
        }).collect();
        let bytes = records::points_to_bytes(&pts);
        let msg = records::point_cloud(&pts, 5);
        proptest::prop_assert_eq!(&msg.data[..], &bytes[..]);
        // Values within the reader's ranges come back bit-exactly; any other is refused by
        // name, as the `.bin` reader refuses it.
        let valid = pts
            .iter()
            .all(|p| crate::dataset::limits::check_point_values(&p.to_array()).is_ok());
        match records::decode_point_cloud(&prost::Message::encode_to_vec(&msg)) {
            Ok(back) => {
                proptest::prop_assert!(valid);
                proptest::prop_assert_eq!(bits(&back), bits(&pts));
            }
            Err(e) => {
                proptest::prop_assert!(!valid);
                proptest::prop_assert!(e.contains("point "), "{}", e);
            }
        }
    }
}

#[test]
fn borrowed_label_serialization_matches_the_record_type() {
    let labels: Vec<ObjectLabel> = (0..4).map(|i| label(i, 7)).collect();
    let owned = LabelObjects {
        clip: "delft_9".into(),
        frame: 7,
        objects: labels
            .iter()
            .enumerate()
            .map(|(index, l)| LabelObject {
                index,
                label: l.clone(),
            })
            .collect(),
    };
    let borrowed = records::LabelObjectsRef {
        clip: "delft_9",
        frame: 7,
        labels: &labels,
    };
    assert_eq!(
        serde_json::to_string(&borrowed).unwrap(),
        serde_json::to_string(&owned).unwrap()
    );
    let back: LabelObjects =
        serde_json::from_slice(serde_json::to_string(&borrowed).unwrap().as_bytes()).unwrap();
    assert_eq!(back, owned);
}

/// The JSON channels carry computed f64 values with 17 significant digits; with serde_json's
/// `float_roundtrip` feature they parse back to the same bits (without it serde_json's fast
/// path can be one ulp off).
#[test]
fn json_floats_round_trip_exactly() {
    let mut rng = 0x9E37_79B9_7F4A_7C15u64;
    let mut vals = vec![
        -1.6072741184496555f64,
        0.1,
        1e-300,
        -0.0,
        5e-324,
        1.7976931348623157e308,
    ];
    for _ in 0..20_000 {
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        let v = f64::from_bits(rng);
        if v.is_finite() {
            vals.push(v);
        }
    }
    let text = serde_json::to_string(&vals).unwrap();
    let back: Vec<f64> = serde_json::from_str(&text).unwrap();
    assert_eq!(
        back.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
        vals.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
    );
}

/// Found by `tests/fuzz_parsers.rs`: a record that overruns its uncompressed chunk made mcap's
/// linear reader overflow (a panic in debug builds). Now a corrupt-MCAP error naming the file.
#[test]
fn record_overrunning_an_uncompressed_chunk_is_corrupt() {
    fn record(out: &mut Vec<u8>, opcode: u8, body: &[u8]) {
        out.push(opcode);
        out.extend_from_slice(&(body.len() as u64).to_le_bytes());
        out.extend_from_slice(body);
    }
    let mut b = mcap::MAGIC.to_vec();
    let mut header = Vec::new();
    header.extend_from_slice(&0u32.to_le_bytes()); // profile ""
    header.extend_from_slice(&1u32.to_le_bytes());
    header.push(b'x'); // library "x"
    record(&mut b, mcap::records::op::HEADER, &header);
    // One inner record that claims 10 bytes of body, with 8 inside the chunk.
    let mut inner = vec![mcap::records::op::METADATA];
    inner.extend_from_slice(&10u64.to_le_bytes());
    inner.extend_from_slice(&[0; 8]);
    let mut chunk = Vec::new();
    chunk.extend_from_slice(&[0; 24]); // start, end, uncompressed size
    chunk.extend_from_slice(&0u32.to_le_bytes()); // no CRC
    chunk.extend_from_slice(&0u32.to_le_bytes()); // uncompressed
    chunk.extend_from_slice(&(inner.len() as u64).to_le_bytes());
    chunk.extend_from_slice(&inner);
    record(&mut b, mcap::records::op::CHUNK, &chunk);
    record(&mut b, mcap::records::op::DATA_END, &0u32.to_le_bytes());
    record(&mut b, mcap::records::op::FOOTER, &[0; 20]);
    b.extend_from_slice(mcap::MAGIC);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("overrun.mcap");
    std::fs::write(&path, &b).unwrap();
    let err = LogReader::open(&path).err().expect("a corrupt log");
    let msg = err.to_string();
    assert!(matches!(err, LogError::Corrupt { .. }), "{msg}");
    assert!(
        msg.contains(&path.display().to_string()) && msg.contains("overruns its chunk"),
        "{msg}"
    );
}
