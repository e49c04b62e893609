//! End to end: a VoD root → `vod2mcap` → `LogReader`, compared with the source files.

mod vod2mcap_fixture;

use ratrack::dataset::{RadarPoint, RadarVariant, Split, VodRoot};
use ratrack::log::{frame_time_ns, LogReader};
use vod2mcap_fixture::*;

fn bin_of(points: &[RadarPoint]) -> Vec<u8> {
    points
        .iter()
        .flat_map(|p| p.to_array())
        .flat_map(f32::to_le_bytes)
        .collect()
}

#[test]
fn converts_every_clip_and_reads_back_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let vod = write_vod(dir.path());
    let out = dir.path().join("logs");
    let o = vod2mcap(&[
        "--vod",
        s(&vod.root),
        "--clip",
        "clip_a",
        "--clip",
        "clip_b",
        "--clip",
        "clip_t",
        "--out-dir",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    // The empty pose file is a warning naming it, not an error.
    assert!(
        stderr(&o).contains(&format!("{}", vod.pose(10).display())),
        "{}",
        stderr(&o)
    );

    let root = VodRoot::open(&vod.root).unwrap();
    for (name, first, last, split) in CLIPS {
        let path = out.join(format!("{name}.mcap"));
        let r = LogReader::open(&path).unwrap();
        let md = r.metadata();
        assert_eq!(md.clip, name);
        assert_eq!(md.split, Some(split.parse::<Split>().unwrap()));
        assert_eq!(
            (md.first_frame, md.last_frame, md.frame_count),
            (first, last, (last - first + 1) as usize)
        );
        assert_eq!(md.radar_variant, RadarVariant::Single);
        assert_eq!(md.dataset, "View-of-Delft");
        assert_eq!(md.converter, "vod2mcap");
        assert_eq!(
            Some(md.source_root.as_str()),
            vod.root
                .canonicalize()
                .unwrap()
                .file_name()
                .and_then(|n| n.to_str())
        );
        assert!(md.has_summary);
        let (frames, trunc) = r.read_all().unwrap();
        assert!(trunc.is_none());
        assert_eq!(
            frames.iter().map(|f| f.frame_id).collect::<Vec<_>>(),
            (first..=last).collect::<Vec<_>>()
        );
        for f in &frames {
            assert_eq!(f.clip, name);
            assert_eq!(f.timestamp_ns, frame_time_ns(f.frame_id));
            // Points: the decoded floats are the .bin bytes.
            assert_eq!(
                bin_of(&f.points),
                std::fs::read(vod.radar_bin(f.frame_id)).unwrap(),
                "frame {}",
                f.frame_id
            );
            // Labels: equal to the dataset parser's reading, and to the text fields.
            let want = root.load_labels(f.frame_id, &mut Vec::new()).unwrap();
            assert_eq!(f.labelled, want.is_some());
            assert_eq!(f.labels, want.clone().unwrap_or_default());
            if split == "test" {
                assert!(!f.labelled && f.labels.is_empty());
            } else {
                let (m, t) = labels(f.frame_id);
                for ((l, ml), tl) in f.labels.iter().zip(m.lines()).zip(t.lines()) {
                    let mf: Vec<&str> = ml.split(' ').collect();
                    let tf: Vec<&str> = tl.split(' ').collect();
                    assert_eq!(l.class, mf[0]);
                    assert_eq!(l.moving, Some(mf[1] == "1"));
                    assert_eq!(l.track_id, Some(tf[1].parse::<i64>().unwrap()));
                    assert_eq!(l.location[2], mf[13].parse::<f64>().unwrap());
                    assert_eq!(l.rot_y, mf[14].parse::<f64>().unwrap());
                }
                assert_eq!(f.label_boxes, f.to_frame().radar_boxes());
            }
            // Poses: equal to the pose file's values; the broken one is absent with a warning.
            let want_pose = root.load_pose(f.frame_id, &mut Vec::new());
            assert_eq!(f.camera_pose, want_pose);
            if f.frame_id == 10 {
                assert!(f.pose.is_none() && f.camera_pose.is_none());
                assert!(
                    f.warnings.iter().any(|w| w.contains("00010.json")),
                    "{:?}",
                    f.warnings
                );
            } else {
                let p = f.camera_pose.unwrap();
                assert_eq!(p.odom_camera[(0, 3)], 0.5 * f64::from(f.frame_id) + 1.0);
                assert_eq!(f.pose, Some(p.odom_camera * f.calib.t_camera_radar));
            }
            assert_eq!(
                f.calib,
                root.load_calib(f.frame_id, RadarVariant::Single).unwrap()
            );
        }
    }
}

#[test]
fn one_file_frames_range_and_deterministic_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let vod = write_vod(dir.path());
    let a = dir.path().join("a.mcap");
    let b = dir.path().join("b.mcap");
    for p in [&a, &b] {
        let o = vod2mcap(&["--vod", s(&vod.root), "--frames", "2..6", "--out", s(p)]);
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(stdout(&o).contains("5 frames of clip_a"), "{}", stdout(&o));
    }
    assert_eq!(
        std::fs::read(&a).unwrap(),
        std::fs::read(&b).unwrap(),
        "same input, same bytes"
    );
    let (frames, _) = LogReader::open(&a).unwrap().read_all().unwrap();
    assert_eq!(
        frames.iter().map(|f| f.frame_id).collect::<Vec<_>>(),
        vec![2, 3, 4, 5, 6]
    );

    // A range across clips needs --out-dir ...
    let o = vod2mcap(&[
        "--vod",
        s(&vod.root),
        "--frames",
        "8..11",
        "--out",
        s(&dir.path().join("x.mcap")),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("--out-dir"), "{}", stderr(&o));
    assert!(!dir.path().join("x.mcap").exists());
    // ... and then gives one file per clip.
    let d = dir.path().join("split");
    let o = vod2mcap(&[
        "--vod",
        s(&vod.root),
        "--frames",
        "8..=11",
        "--out-dir",
        s(&d),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let (fa, _) = LogReader::open(d.join("clip_a.mcap"))
        .unwrap()
        .read_all()
        .unwrap();
    let (fb, _) = LogReader::open(d.join("clip_b.mcap"))
        .unwrap()
        .read_all()
        .unwrap();
    assert_eq!(
        fa.iter().map(|f| f.frame_id).collect::<Vec<_>>(),
        vec![8, 9]
    );
    assert_eq!(
        fb.iter().map(|f| f.frame_id).collect::<Vec<_>>(),
        vec![10, 11]
    );

    // --split selects clips by split.
    let d = dir.path().join("val");
    let o = vod2mcap(&["--vod", s(&vod.root), "--split", "val", "--out-dir", s(&d)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let names: Vec<_> = files_under(&d)
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, vec!["clip_b.mcap"]);
}

#[test]
fn list_and_inspect_convert_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let vod = write_vod(dir.path());
    let before = files_under(dir.path()).len();
    let o = vod2mcap(&["--vod", s(&vod.root), "--list"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    for (name, a, b, split) in CLIPS {
        let row = text
            .lines()
            .find(|l| l.starts_with(name))
            .unwrap_or_else(|| panic!("{name} missing:\n{text}"));
        assert!(
            row.contains(&format!("{a:05}-{b:05}")) && row.contains(split),
            "{row}"
        );
    }
    assert!(text.contains("label_2_tracking"), "{text}");
    assert_eq!(
        files_under(dir.path()).len(),
        before,
        "--list wrote something"
    );

    let log = dir.path().join("a.mcap");
    assert!(
        vod2mcap(&["--vod", s(&vod.root), "--clip", "clip_a", "--out", s(&log)])
            .status
            .success()
    );
    let o = vod2mcap(&["--inspect", s(&log)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    assert!(
        text.contains("10 frames (00000..00009)") && text.contains("/radar/points"),
        "{text}"
    );
}

#[test]
fn library_conversion_is_the_same_with_and_without_the_loader_thread() {
    use ratrack::log::{convert, ConvertJob, ConvertOptions, LogWriterOptions};
    let dir = tempfile::tempdir().unwrap();
    let vod = write_vod(dir.path());
    let root = VodRoot::open(&vod.root).unwrap();
    let mut outputs = Vec::new();
    for prefetch in [true, false] {
        let jobs: Vec<ConvertJob> = root
            .clips()
            .clips()
            .iter()
            .map(|c| ConvertJob {
                clip: c.clone(),
                frames: root.frame_ids_in(c),
                out: dir.path().join(format!("{prefetch}/{}.mcap", c.name)),
            })
            .collect();
        let options = ConvertOptions {
            variant: RadarVariant::Single,
            // What the binary records without --record-source-path: the directory's name.
            source_root: vod
                .root
                .canonicalize()
                .unwrap()
                .file_name()
                .unwrap()
                .to_string_lossy()
                .into_owned(),
            writer: LogWriterOptions {
                library: format!("vod2mcap {}", env!("CARGO_PKG_VERSION")),
                ..Default::default()
            },
            prefetch,
        };
        let mut n = 0;
        for p in convert(&root, &jobs, &options, |_, _, _| n += 1).unwrap() {
            p.commit().unwrap();
        }
        assert_eq!(n, 18);
        outputs.push(
            jobs.iter()
                .map(|j| std::fs::read(&j.out).unwrap())
                .collect::<Vec<_>>(),
        );
    }
    assert_eq!(outputs[0], outputs[1]);
    // ... and the same bytes as the binary writes.
    let out = dir.path().join("bin");
    let o = vod2mcap(&[
        "--vod",
        s(&vod.root),
        "--clip",
        "clip_a",
        "--out-dir",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        std::fs::read(out.join("clip_a.mcap")).unwrap(),
        outputs[0][0]
    );
}
