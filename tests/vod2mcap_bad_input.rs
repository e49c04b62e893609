//! Bad input: every case exits non-zero (or warns, where the dataset policy says skip), names
//! the file, and leaves no output behind.

mod vod2mcap_fixture;

use std::fs;
use std::path::Path;

use ratrack::log::LogReader;
use vod2mcap_fixture::*;

/// Run a conversion of clip_a + clip_b into `dir/out` and one of `clip` into a single file;
/// expect exit `code`, stderr naming `needle`, nothing written.
fn assert_fails(dir: &Path, vod: &Path, code: i32, needle: &str, clip: &str) -> String {
    let out = dir.join("out");
    let o = vod2mcap(&[
        "--vod",
        s(vod),
        "--clip",
        "clip_a",
        "--clip",
        "clip_b",
        "--out-dir",
        s(&out),
    ]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(code), "{err}");
    assert!(
        err.contains(needle),
        "stderr does not name {needle}:\n{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    assert!(
        files_under(&out).is_empty(),
        "output left behind: {:?}",
        files_under(&out)
    );
    assert!(!out.exists(), "output directory left behind");
    let single = dir.join("single.mcap");
    let o = vod2mcap(&["--vod", s(vod), "--clip", clip, "--out", s(&single)]);
    assert_eq!(o.status.code(), Some(code), "{}", stderr(&o));
    let left: Vec<_> = files_under(dir)
        .into_iter()
        .filter(|p| p.extension().is_some_and(|e| e == "mcap" || e == "tmp"))
        .collect();
    assert!(left.is_empty(), "output left behind: {left:?}");
    err
}

#[test]
fn not_a_vod_directory() {
    let dir = tempfile::tempdir().unwrap();
    let bogus = dir.path().join("photos");
    fs::create_dir_all(bogus.join("2024")).unwrap();
    fs::write(bogus.join("a.jpg"), b"x").unwrap();
    let err = assert_fails(dir.path(), &bogus, 2, s(&bogus), "clip_a");
    assert!(err.contains("not a View-of-Delft root"), "{err}");
}

#[test]
fn bin_size_not_a_multiple_of_28() {
    let dir = tempfile::tempdir().unwrap();
    let vod = write_vod(dir.path());
    // A later clip's file, so a first clip converts fully before the failure.
    let bin = vod.radar_bin(12);
    let mut b = fs::read(&bin).unwrap();
    b.truncate(b.len() - 5);
    fs::write(&bin, b).unwrap();
    let err = assert_fails(dir.path(), &vod.root, 2, s(&bin), "clip_b");
    assert!(err.contains("multiple of 28"), "{err}");
}

#[test]
fn nan_coordinates() {
    let dir = tempfile::tempdir().unwrap();
    let vod = write_vod(dir.path());
    let bin = vod.radar_bin(3);
    let mut b = fs::read(&bin).unwrap();
    b[28 * 2 + 4..28 * 2 + 8].copy_from_slice(&f32::NAN.to_le_bytes()); // point 2, y
    fs::write(&bin, b).unwrap();
    let err = assert_fails(dir.path(), &vod.root, 2, s(&bin), "clip_a");
    assert!(
        err.contains("point 2") && err.to_lowercase().contains("nan"),
        "{err}"
    );
}

#[test]
fn label_line_with_14_fields_is_an_error_naming_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let vod = write_vod(dir.path());
    let label = vod.label(2); // 3 lines; break the second
    let text = fs::read_to_string(&label).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let f: Vec<&str> = lines[1].split(' ').collect();
    lines[1] = f[..14].join(" ");
    fs::write(&label, lines.join("\n") + "\n").unwrap();
    let err = assert_fails(
        dir.path(),
        &vod.root,
        2,
        &format!("{}:2", label.display()),
        "clip_a",
    );
    assert!(err.contains("14 fields"), "{err}");
}

#[test]
fn label_line_with_15_fields_is_accepted_without_score() {
    let dir = tempfile::tempdir().unwrap();
    let vod = write_vod(dir.path());
    for p in [vod.label(1), vod.tracking_label(1)] {
        let text = fs::read_to_string(&p).unwrap();
        let cut: Vec<String> = text
            .lines()
            .map(|l| l.rsplit_once(' ').unwrap().0.to_string())
            .collect();
        fs::write(&p, cut.join("\n") + "\n").unwrap();
    }
    let out = dir.path().join("a.mcap");
    let o = vod2mcap(&["--vod", s(&vod.root), "--clip", "clip_a", "--out", s(&out)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let (frames, _) = LogReader::open(&out).unwrap().read_all().unwrap();
    let f1 = &frames[1];
    assert_eq!(f1.labels.len(), 2);
    assert!(f1.labels.iter().all(|l| l.score.is_none()));
    assert!(frames[2].labels.iter().all(|l| l.score == Some(1.0)));
}

#[test]
fn empty_pose_file_is_a_warning_and_a_frame_without_pose() {
    let dir = tempfile::tempdir().unwrap();
    let vod = write_vod(dir.path());
    fs::write(vod.pose(4), b"").unwrap();
    let out = dir.path().join("a.mcap");
    let o = vod2mcap(&["--vod", s(&vod.root), "--clip", "clip_a", "--out", s(&out)]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains(s(&vod.pose(4))), "{}", stderr(&o));
    let (frames, _) = LogReader::open(&out).unwrap().read_all().unwrap();
    assert_eq!(frames.len(), 10);
    assert!(frames[4].pose.is_none() && frames[3].pose.is_some());
}

#[test]
fn missing_radar_calib_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let vod = write_vod(dir.path());
    let calib = vod.root.join("radar/training/calib/00007.txt");
    fs::remove_file(&calib).unwrap();
    assert_fails(dir.path(), &vod.root, 2, s(&calib), "clip_a");
}

#[test]
fn usage_errors_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let vod = write_vod(dir.path());
    let out = dir.path().join("o.mcap");
    for args in [
        vec!["--vod", s(&vod.root), "--out", s(&out)], // no selection
        vec![
            "--vod",
            s(&vod.root),
            "--clip",
            "delft_99",
            "--out",
            s(&out),
        ], // unknown clip
        vec![
            "--vod",
            s(&vod.root),
            "--clip",
            "clip_a",
            "--split",
            "val",
            "--out",
            s(&out),
        ], // two selections
        vec!["--vod", s(&vod.root), "--frames", "9..3", "--out", s(&out)], // reversed range
        vec![
            "--vod",
            s(&vod.root),
            "--clip",
            "clip_a",
            "--radar",
            "radar_7frames",
            "--out",
            s(&out),
        ],
        vec!["--vod", s(&vod.root), "--clip", "clip_a"], // no output
    ] {
        let o = vod2mcap(&args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(!out.exists());
    }
    // A variant the root lacks is a usage error (exit 2) naming the root.
    let o = vod2mcap(&[
        "--vod",
        s(&vod.root),
        "--clip",
        "clip_a",
        "--radar",
        "radar_5frames",
        "--out",
        s(&out),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("radar_5frames") && stderr(&o).contains(s(&vod.root)),
        "{}",
        stderr(&o)
    );
}

#[test]
fn truncated_mcap_yields_the_complete_frames_and_a_warning() {
    let dir = tempfile::tempdir().unwrap();
    let vod = write_vod(dir.path());
    let full = dir.path().join("full.mcap");
    // Small chunks so that a cut keeps some complete frames.
    let o = vod2mcap(&[
        "--vod",
        s(&vod.root),
        "--clip",
        "clip_a",
        "--out",
        s(&full),
        "--chunk-size",
        "2048",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let bytes = fs::read(&full).unwrap();
    let (all, _) = LogReader::open(&full).unwrap().read_all().unwrap();
    let cut = dir.path().join("cut.mcap");
    fs::write(&cut, &bytes[..bytes.len() * 6 / 10]).unwrap();

    let r = LogReader::open(&cut).unwrap();
    let (got, trunc) = r.read_all().unwrap();
    let t = trunc.expect("truncation warning");
    assert!(
        !got.is_empty() && got.len() < all.len(),
        "{} of {}",
        got.len(),
        all.len()
    );
    for (g, a) in got.iter().zip(&all) {
        assert_eq!(g.frame_id, a.frame_id);
        assert_eq!(g.points, a.points);
        assert_eq!(g.labels, a.labels);
        assert_eq!(g.pose, a.pose);
    }
    assert_eq!(t.last_frame, Some(got.last().unwrap().frame_id));

    let o = vod2mcap(&["--inspect", s(&cut)]);
    let err = stderr(&o);
    assert!(o.status.success(), "{err}");
    assert!(err.contains(s(&cut)) && err.contains("cut off"), "{err}");
    assert!(
        err.contains(&format!(
            "stopped after frame {:05}",
            got.last().unwrap().frame_id
        )),
        "{err}"
    );
    assert!(
        stdout(&o).contains(&format!("{} frames", got.len())),
        "{}",
        stdout(&o)
    );
}

#[test]
fn mcap_from_another_tool_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let other = dir.path().join("rosbag.mcap");
    {
        let f = std::io::BufWriter::new(fs::File::create(&other).unwrap());
        let mut w = mcap::WriteOptions::new()
            .profile("ros2")
            .library("rosbag2")
            .create(f)
            .unwrap();
        let sch = w
            .add_schema("sensor_msgs/msg/PointCloud2", "ros2msg", b"")
            .unwrap();
        let c = w
            .add_channel(sch, "/velodyne_points", "cdr", &Default::default())
            .unwrap();
        let h = mcap::records::MessageHeader {
            channel_id: c,
            sequence: 1,
            log_time: 5,
            publish_time: 5,
        };
        w.write_to_known_channel(&h, &[0u8; 16]).unwrap();
        w.finish().unwrap();
    }
    let o = vod2mcap(&["--inspect", s(&other)]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains(s(&other))
            && err.contains("not a ratrack log")
            && err.contains("/velodyne_points"),
        "{err}"
    );

    let junk = dir.path().join("junk.mcap");
    fs::write(&junk, b"PK\x03\x04 definitely a zip").unwrap();
    let o = vod2mcap(&["--inspect", s(&junk)]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains(s(&junk)) && stderr(&o).contains("not an MCAP file"),
        "{}",
        stderr(&o)
    );
}
