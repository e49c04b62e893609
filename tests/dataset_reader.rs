//! The VoD reader on small hand-made roots in the real layout: layout detection, frame loading,
//! and the missing/broken-file policy.

use std::fs;
use std::path::Path;

use ratrack::dataset::calib::{vod_lidar_calib_text, VOD_RADAR_CALIB};
use ratrack::dataset::{
    encode_radar_bin, ClipTable, DatasetError, EgoGate, EgoMotion, RadarPoint, RadarVariant, Split,
    VodRoot, WarningKind,
};

const L2: &str = "Car 0 0 -1.695151 1024.9094 749.8022 1323.8103 1044.4847 1.6 1.8 4.2 1.5 2.777677 12.0 -1.5707963 1\n\
Pedestrian 1 1 0.218669 557.3240 723.0065 695.9474 1030.5854 1.75 0.6 0.7 -2.0 2.360129 9.0 0.0 1\n";
const L2T: &str = "Car 5 0 -1.695151 1024.9094 749.8022 1323.8103 1044.4847 1.6 1.8 4.2 1.5 2.777677 12.0 -1.5707963 1\n\
Pedestrian 6 1 0.218669 557.3240 723.0065 695.9474 1030.5854 1.75 0.6 0.7 -2.0 2.360129 9.0 0.0 1\n";

fn pose_line(x: f64) -> String {
    let m = format!(
        "[0.0, 0.0, 1.0, {x:?}, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.3, 0.0, 0.0, 0.0, 1.0]"
    );
    format!("{{\"odomToCamera\": {m}}}\n{{\"mapToCamera\": {m}}}\n{{\"UTMToCamera\": {m}}}\n")
}

fn write(p: &Path, bytes: impl AsRef<[u8]>) {
    fs::create_dir_all(p.parent().unwrap()).unwrap();
    fs::write(p, bytes).unwrap();
}

/// Frames 544..=548 (start of delft_2), with frame 546 missing its radar scan.
fn make_root(dir: &Path) {
    for id in 544u32..=548 {
        let n = format!("{id:05}");
        if id != 546 {
            let pts: Vec<RadarPoint> = (0..3)
                .map(|i| RadarPoint::from_array([10.0 + i as f32, 1.0, 0.0, -10.0, -2.0, 0.1, 0.0]))
                .collect();
            write(
                &dir.join(format!("radar/training/velodyne/{n}.bin")),
                encode_radar_bin(&pts),
            );
        }
        write(
            &dir.join(format!("radar/training/calib/{n}.txt")),
            VOD_RADAR_CALIB,
        );
        write(
            &dir.join(format!("lidar/training/calib/{n}.txt")),
            vod_lidar_calib_text(),
        );
        write(&dir.join(format!("lidar/training/label_2/{n}.txt")), L2);
        write(
            &dir.join(format!("lidar/training/label_2_tracking/{n}.txt")),
            L2T,
        );
        write(
            &dir.join(format!("lidar/training/pose/{n}.json")),
            pose_line(0.5 * f64::from(id - 544)),
        );
    }
    write(
        &dir.join("lidar/ImageSets/train.txt"),
        "00544\n00545\n00547\n00548\n",
    );
}

#[test]
fn reads_frames_labels_calib_pose() {
    let tmp = tempfile::tempdir().unwrap();
    make_root(tmp.path());
    let root = VodRoot::open(tmp.path()).unwrap();
    assert!(root.has_variant(RadarVariant::Single));
    assert!(!root.has_variant(RadarVariant::Accumulated5));
    let l = root.layout();
    assert!(
        l.label_2.is_some()
            && l.label_2_tracking.is_some()
            && l.pose.is_some()
            && l.lidar_calib.is_some()
    );
    assert!(
        l.clip_file.is_none(),
        "no ratrack_clips.csv: embedded table"
    );
    let clip = root.clips().by_frame(545).unwrap().clone();
    assert_eq!(clip.name, "delft_2");
    let mut w = Vec::new();
    let ids = root.frame_ids_in_variant(&clip, RadarVariant::Single, &mut w);
    assert_eq!(ids, vec![544, 545, 547, 548]);
    assert!(w
        .iter()
        .any(|w| w.kind == WarningKind::MissingRadar && w.frame == Some(546)));
    assert_eq!(root.frame_ids_in(&clip), ids);

    let f = root.load_frame(545, RadarVariant::Single).unwrap();
    assert_eq!(f.points.len(), 3);
    assert_eq!(f.points[1].x, 11.0);
    let labels = f.labels.as_ref().unwrap();
    assert_eq!(labels[0].track_id, Some(5));
    assert_eq!(labels[0].moving, Some(false));
    assert_eq!(labels[1].moving, Some(true));
    assert!(f.calib.t_camera_lidar.is_some());
    assert_eq!(f.pose.unwrap().odom_camera[(0, 3)], 0.5);
    assert_eq!(f.radar_boxes().len(), 2);

    let err = root.load_frame(546, RadarVariant::Single).unwrap_err();
    assert!(matches!(err, DatasetError::Missing { .. }));
    assert!(err.to_string().contains("00546.bin"), "{err}");
    assert_eq!(
        root.image_set(Split::Train).unwrap().unwrap(),
        vec![544, 545, 547, 548]
    );
    assert_eq!(root.image_set(Split::Test).unwrap(), None);

    // Ego motion: 0.5 m per frame along camera z = radar x (roughly).
    let f0 = root.load_frame(544, RadarVariant::Single).unwrap();
    let g = EgoGate::default();
    let s = *g.between_frames(Some(&f0), &f).valid().unwrap();
    assert!((s.translation_m - 0.5).abs() < 1e-6, "{s:?}");
    assert!(matches!(g.between_frames(None, &f0), EgoMotion::Missing(_)));
}

#[test]
fn missing_and_broken_files_follow_policy() {
    let tmp = tempfile::tempdir().unwrap();
    make_root(tmp.path());
    let d = tmp.path();
    // Empty pose (like VoD 01312.json) and a missing pose: pose None with a warning.
    fs::write(d.join("lidar/training/pose/00544.json"), "").unwrap();
    fs::remove_file(d.join("lidar/training/pose/00545.json")).unwrap();
    // Test-like frame: no labels at all.
    fs::remove_file(d.join("lidar/training/label_2/00547.txt")).unwrap();
    fs::remove_file(d.join("lidar/training/label_2_tracking/00547.txt")).unwrap();
    let root = VodRoot::open(d).unwrap();
    let mut w = Vec::new();
    let f = root
        .load_frame_with_warnings(544, RadarVariant::Single, &mut w)
        .unwrap();
    assert!(f.pose.is_none());
    assert_eq!(w.len(), 1);
    assert_eq!(w[0].kind, WarningKind::BrokenPose);
    assert!(
        w[0].to_string().contains("00544.json") && w[0].to_string().contains("empty"),
        "{}",
        w[0]
    );
    let f = root
        .load_frame_with_warnings(545, RadarVariant::Single, &mut w)
        .unwrap();
    assert!(f.pose.is_none());
    assert_eq!(w[1].kind, WarningKind::MissingPose);
    let f = root.load_frame(547, RadarVariant::Single).unwrap();
    assert!(f.labels.is_none());
    let f1 = root.load_frame(545, RadarVariant::Single).unwrap();
    assert!(matches!(
        EgoGate::default().between_frames(Some(&f1), &f),
        EgoMotion::Missing(_)
    ));

    // A 14-field label line: error with file:line.
    fs::write(
        d.join("lidar/training/label_2/00548.txt"),
        "Car 0 0 0 1 2 3 4 1 1 1 1 1 1\n",
    )
    .unwrap();
    let e = root
        .load_frame(548, RadarVariant::Single)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("label_2/00548.txt:1") && e.contains("14 fields"),
        "{e}"
    );
    // Mismatched pair.
    fs::write(
        d.join("lidar/training/label_2/00548.txt"),
        &L2[..L2.find('\n').unwrap() + 1],
    )
    .unwrap();
    let e = root
        .load_frame(548, RadarVariant::Single)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("label_2/00548.txt") && e.contains("label_2_tracking/00548.txt"),
        "{e}"
    );
    // Truncated bin.
    let bin = d.join("radar/training/velodyne/00545.bin");
    let bytes = fs::read(&bin).unwrap();
    fs::write(&bin, &bytes[..bytes.len() - 3]).unwrap();
    let e = root
        .load_frame(545, RadarVariant::Single)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("00545.bin") && e.contains("multiple of 28"),
        "{e}"
    );
    // NaN coordinate.
    let mut pts = vec![RadarPoint::default(); 4];
    pts[3].z = f32::NAN;
    fs::write(&bin, encode_radar_bin(&pts)).unwrap();
    let e = root
        .load_frame(545, RadarVariant::Single)
        .unwrap_err()
        .to_string();
    assert!(e.contains("00545.bin") && e.contains("point 3"), "{e}");
    // Missing calib is an error.
    fs::remove_file(d.join("radar/training/calib/00547.txt")).unwrap();
    let e = root
        .load_frame(547, RadarVariant::Single)
        .unwrap_err()
        .to_string();
    assert!(e.contains("calib/00547.txt"), "{e}");
}

#[test]
fn not_vod_directories() {
    let tmp = tempfile::tempdir().unwrap();
    let e = VodRoot::open(tmp.path()).unwrap_err();
    assert!(matches!(e, DatasetError::NotVod { .. }));
    assert!(
        e.to_string().contains(&tmp.path().display().to_string()),
        "{e}"
    );
    let e = VodRoot::open(tmp.path().join("nope"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("does not exist"), "{e}");
    // Pointed at the radar sub-tree: hint to pass the parent.
    make_root(tmp.path());
    let e = VodRoot::open(tmp.path().join("radar"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("parent"), "{e}");
    // A file.
    let e = VodRoot::open(tmp.path().join("lidar/ImageSets/train.txt"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("not a directory"), "{e}");
}

#[test]
fn own_clip_table_and_accumulated_spelling() {
    let tmp = tempfile::tempdir().unwrap();
    make_root(tmp.path());
    let d = tmp.path();
    // radar_5_scans (the docs' spelling) is found as Accumulated5; calib falls back to radar/.
    write(
        &d.join("radar_5_scans/training/velodyne/00544.bin"),
        encode_radar_bin(&[RadarPoint::default()]),
    );
    let t = ClipTable::from_clips(
        vec![ratrack::dataset::Clip {
            name: "delft_2".into(),
            first: 544,
            last: 548,
            split: Split::Train,
        }],
        "x",
    );
    write(&d.join("ratrack_clips.csv"), t.to_csv());
    let root = VodRoot::open(d).unwrap();
    assert!(root.has_variant(RadarVariant::Accumulated5));
    assert_eq!(root.clips().len(), 1);
    assert_eq!(root.clips().by_name("delft_2").unwrap().last, 548);
    assert!(root.clips().by_frame(549).is_none());
    let f = root.load_frame(544, RadarVariant::Accumulated5).unwrap();
    assert_eq!(f.points.len(), 1);
    // A broken clip file is an error naming it.
    write(
        &d.join("ratrack_clips.csv"),
        "name,first,last,split\ndelft_2,1,x,train\n",
    );
    let e = VodRoot::open(d).unwrap_err().to_string();
    assert!(e.contains("ratrack_clips.csv"), "{e}");
}
