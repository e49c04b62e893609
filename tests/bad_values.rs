//! Every bad value is refused (or, for poses, warned) by name, the same in every input path
//! (README "Bad input"): one test per defect class, each able to fail.

use std::path::Path;
use std::process::Command;

use ratrack::dataset::limits::{MAX_POINTS_PER_FRAME, RCS_RANGE_DBSM};
use ratrack::dataset::{labels, parse_pose, parse_radar_bin, CalibFile, RadarPoint};

fn bin_of(points: &[[f32; 7]]) -> Vec<u8> {
    points
        .iter()
        .flat_map(|p| p.iter().flat_map(|v| v.to_le_bytes()))
        .collect()
}

const GOOD: [f32; 7] = [12.0, -3.0, 0.4, 5.0, -2.5, 0.2, 0.0];

#[test]
fn radar_values_out_of_range_are_refused_with_point_and_field() {
    let path = Path::new("radar/training/velodyne/00042.bin");
    assert!(parse_radar_bin(path, &bin_of(&[GOOD, GOOD])).is_ok());
    for (field, value, name) in [
        (0, f32::NAN, "x"),
        (1, 2.0e4, "y"),
        (2, f32::NEG_INFINITY, "z"),
        (3, (RCS_RANGE_DBSM.1 + 1.0) as f32, "rcs"),
        (4, 1.5e3, "v_r"),
        (5, -1.5e3, "v_r_compensated"),
        (6, 5e3, "time"),
    ] {
        let mut bad = GOOD;
        bad[field] = value;
        let e = parse_radar_bin(path, &bin_of(&[GOOD, bad]))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("00042.bin") && e.contains("point 1") && e.contains(name),
            "{name}: {e}"
        );
    }
}

#[test]
fn a_frame_beyond_the_point_cap_is_refused() {
    let path = Path::new("huge.bin");
    let ok = bin_of(&vec![GOOD; MAX_POINTS_PER_FRAME]);
    assert_eq!(
        parse_radar_bin(path, &ok).unwrap().len(),
        MAX_POINTS_PER_FRAME
    );
    let e = parse_radar_bin(path, &bin_of(&vec![GOOD; MAX_POINTS_PER_FRAME + 1]))
        .unwrap_err()
        .to_string();
    assert!(e.contains("huge.bin") && e.contains("20001 points"), "{e}");
}

#[test]
fn the_mcap_point_reader_applies_the_same_rules() {
    use ratrack::log::records::{decode_point_cloud, point_cloud};
    let mut bad = GOOD;
    bad[4] = 1e6;
    let pts: Vec<RadarPoint> = [GOOD, bad]
        .iter()
        .map(|a| RadarPoint::from_array(*a))
        .collect();
    let msg = prost::Message::encode_to_vec(&point_cloud(&pts, 0));
    let e = decode_point_cloud(&msg).unwrap_err();
    assert!(e.contains("point 1") && e.contains("v_r"), "{e}");
}

fn label(class: &str, field2: i64, hwl: [f64; 3]) -> String {
    format!(
        "{class} {field2} 0 0.1 10 20 30 40 {} {} {} 1.0 1.5 12.0 0.2 1",
        hwl[0], hwl[1], hwl[2]
    )
}

#[test]
fn label_boxes_classes_and_flags_are_checked_by_line() {
    let p = Path::new("label_2/00007.txt");
    let good = label("Car", 1, [1.5, 1.8, 4.2]);
    assert!(labels::parse_label_line(p, 3, &good).is_ok());
    for (text, needle) in [
        (label("Car", 1, [0.0, 1.8, 4.2]), "box size h"),
        (label("Car", 1, [1.5, -1.0, 4.2]), "box size w"),
        (label("Spaceship", 1, [1.5, 1.8, 4.2]), "unknown class"),
        (
            "Car 1 0 0.1 10 20 30 40 1.5 1.8 4.2 1.0 1.5 99999 0.2 1".to_string(),
            "location",
        ),
    ] {
        let e = labels::parse_label_line(p, 3, &text)
            .unwrap_err()
            .to_string();
        assert!(e.contains("00007.txt:3") && e.contains(needle), "{e}");
    }
    // KITTI's DontCare regions keep their -1 sizes.
    assert!(labels::parse_label_line(p, 1, &label("DontCare", -1, [-1.0, -1.0, -1.0])).is_ok());
}

#[test]
fn moving_flags_and_duplicate_track_ids_are_errors() {
    let mp = Path::new("label_2/00007.txt");
    let tp = Path::new("label_2_tracking/00007.txt");
    let line = |path, n, class, f2| {
        labels::parse_label_line(path, n, &label(class, f2, [1.5, 1.8, 4.2])).unwrap()
    };
    let moving = vec![line(mp, 1, "Car", 1), line(mp, 2, "Car", 2)];
    let tracking = vec![line(tp, 1, "Car", 5), line(tp, 2, "Car", 6)];
    let mut w = Vec::new();
    let e = labels::pair_labels(Some((mp, &moving)), Some((tp, &tracking)), Some(7), &mut w)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("label_2/00007.txt:2") && e.contains("moving flag 2"),
        "{e}"
    );

    let moving = vec![line(mp, 1, "Car", 1), line(mp, 2, "Car", 0)];
    let dup = vec![line(tp, 1, "Car", 5), line(tp, 2, "Car", 5)];
    let e = labels::pair_labels(Some((mp, &moving)), Some((tp, &dup)), Some(7), &mut w)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("label_2_tracking/00007.txt:2") && e.contains("track id 5 already used"),
        "{e}"
    );
    let e = labels::pair_labels(None, Some((tp, &dup)), Some(7), &mut w)
        .unwrap_err()
        .to_string();
    assert!(e.contains("track id 5"), "{e}");
}

const P2: &str = "P2: 1 0 0 0 0 1 0 0 0 0 1 0";

#[test]
fn calibration_that_is_not_rigid_or_has_duplicate_keys_is_refused() {
    let p = Path::new("calib/00001.txt");
    let rigid = format!("{P2}\nTr_velo_to_cam: 0 -1 0 0.1 0 0 -1 0.2 1 0 0 0.3\n");
    let c = CalibFile::parse(p, &rigid).unwrap();
    assert!(c.tr_velo_to_cam().is_ok());
    for (tr, needle) in [
        ("0 0 0 0 0 0 0 0 0 0 0 0", "not orthonormal"), // singular
        ("2 0 0 0 0 2 0 0 0 0 2 0", "not orthonormal"), // scaled
        ("-1 0 0 0 0 1 0 0 0 0 1 0", "determinant"),    // a reflection
    ] {
        let text = format!("{P2}\nTr_velo_to_cam: {tr}\n");
        let e = CalibFile::parse(p, &text)
            .unwrap()
            .tr_velo_to_cam()
            .unwrap_err()
            .to_string();
        assert!(e.contains("00001.txt:2") && e.contains(needle), "{e}");
    }
    let e = CalibFile::parse(p, &format!("{P2}\n{P2}\n"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("00001.txt:2") && e.contains("already given on line 1"),
        "{e}"
    );
}

#[test]
fn a_pose_that_is_not_rigid_is_a_pose_problem_not_a_pose() {
    let m = |s: f64| {
        format!("[{s}, 0.0, 0.0, 1.0, 0.0, {s}, 0.0, 2.0, 0.0, 0.0, {s}, 3.0, 0.0, 0.0, 0.0, 1.0]")
    };
    let text = |s: f64| {
        format!(
            "{{\"odomToCamera\": {}}}\n{{\"mapToCamera\": {}}}\n{{\"UTMToCamera\": {}}}\n",
            m(s),
            m(1.0),
            m(1.0)
        )
    };
    assert!(parse_pose(&text(1.0)).is_ok());
    let e = parse_pose(&text(3.0)).unwrap_err().to_string();
    assert!(e.contains("odomToCamera") && e.contains("rigid"), "{e}");
}

#[test]
fn confidences_outside_0_1_are_refused_in_jsonl_and_result_files() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("pred.jsonl");
    for c in ["1.5", "-0.1"] {
        std::fs::write(
            &p,
            format!(
                "{{\"seq\": \"a\", \"frame\": 0, \"track_id\": 1, \"confidence\": 0.5, \"points\": [1]}}\n\
                 {{\"seq\": \"a\", \"frame\": 1, \"track_id\": 1, \"confidence\": {c}, \"points\": [1]}}\n"
            ),
        )
        .unwrap();
        let e = ratrack::eval::jsonl::read_predictions(&p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("pred.jsonl:2") && e.contains("[0, 1]"), "{e}");
        let e = ratrack::tracker::results::parse_file(
            &format!("NA 1 -1 -1 {c} 7 1.0 2.0 3.0\n"),
            "r/clip/00001.txt",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("00001.txt:1") && e.contains("[0, 1]"), "{e}");
    }
}

#[test]
fn result_directories_with_duplicate_or_no_frames_are_refused() {
    use ratrack::tracker::results::read_dir;
    let dir = tempfile::tempdir().unwrap();
    let clip = dir.path().join("delft_1");
    std::fs::create_dir(&clip).unwrap();
    let e = read_dir(dir.path()).unwrap_err().to_string();
    assert!(e.contains("no result file"), "{e}");
    let line = "NA 1 -1 -1 0.5 7 1.0 2.0 3.0\n";
    std::fs::write(clip.join("00042.txt"), line).unwrap();
    assert_eq!(read_dir(dir.path()).unwrap()["delft_1"].len(), 1);
    std::fs::write(clip.join("42.txt"), line).unwrap();
    let e = read_dir(dir.path()).unwrap_err().to_string();
    assert!(e.contains("second result file for frame 42"), "{e}");
}

#[cfg(feature = "candle")]
#[test]
fn weights_with_a_non_finite_tensor_are_refused_by_inspect_convert_and_loading() {
    use candle_core::{Device, Tensor};
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("nan.safetensors");
    let t = Tensor::new(&[1.0f32, f32::NAN, 3.0], &Device::Cpu).unwrap();
    candle_core::safetensors::save(
        &std::collections::HashMap::from([("fd_layer.w".to_string(), t)]),
        &p,
    )
    .unwrap();
    let e = ratrack::model::weights::WeightStore::load(&p)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("nan.safetensors") && e.contains("fd_layer.w") && e.contains("element 1"),
        "{e}"
    );
    let bin = env!("CARGO_BIN_EXE_ratrack-model");
    let out = dir.path().join("out.safetensors");
    for args in [
        vec!["inspect", p.to_str().unwrap()],
        vec!["convert", p.to_str().unwrap(), out.to_str().unwrap()],
    ] {
        let o = Command::new(bin).args(&args).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains("not finite"), "{err}");
    }
    assert!(!out.exists());
}

#[test]
fn tracker_configuration_ranges_are_checked_by_key() {
    use ratrack::tracker::config::TrackerConfig;
    for (toml, key) in [
        (
            "[association]\nsinkhorn_iterations = 0\n",
            "association.sinkhorn_iterations",
        ),
        (
            "[association]\nsinkhorn_iterations = 100000000\n",
            "association.sinkhorn_iterations",
        ),
        (
            "[association]\nmin_affinity = 1.5\n",
            "association.min_affinity",
        ),
        ("[clustering]\nmin_samples = 0\n", "clustering.min_samples"),
        (
            "[clustering]\nmax_azimuth_deg = 720.0\n",
            "clustering.max_azimuth_deg",
        ),
        (
            "[network]\nmoving_threshold = 1.0\n",
            "network.moving_threshold",
        ),
        (
            "[network]\nmoving_threshold = nan\n",
            "network.moving_threshold",
        ),
        (
            "tracker = \"ab3dmot\"\n[segmentation]\nmethod = \"network\"\n",
            "segmentation.method",
        ),
    ] {
        let e = TrackerConfig::from_toml_str(toml, "t.toml")
            .and_then(|c| {
                c.validate()
                    .map(|()| c)
                    .map_err(|m| ratrack::tracker::TrackerError::Config {
                        origin: "t.toml".into(),
                        message: m,
                    })
            })
            .unwrap_err()
            .to_string();
        assert!(e.contains(key), "{toml}: {e}");
    }
}

#[test]
fn sweep_specs_are_bounded_and_unambiguous() {
    use ratrack::eval::inputs::parse_sweeps;
    let s = |v: &[&str]| parse_sweeps(&v.iter().map(|s| s.to_string()).collect::<Vec<_>>());
    assert!(s(&["iou=0.1:0.9:0.1", "min-points=1:10"]).is_ok());
    for (specs, needle) in [
        (vec!["iou=0.1:0.9"], "needs its step"),
        (vec!["iou=0.1:0.9:0.1", "iou=0.2:0.3:0.1"], "swept twice"),
        (vec!["min-points=1:3", "min-points=2:4"], "swept twice"),
        (vec!["min-points=0:1e300:1e-300"], "more than 10000 values"),
        (vec!["min-points=0:1e12:1e9"], "integers in 0..="),
    ] {
        let e = format!("{:#}", s(&specs).unwrap_err());
        assert!(e.contains(needle), "{specs:?}: {e}");
    }
    // --label without --pred (and no tracks in the GT to name) is a usage error.
    let dir = tempfile::tempdir().unwrap();
    let gt = dir.path().join("gt.jsonl");
    std::fs::write(
        &gt,
        "{\"seq\": \"a\", \"frame\": 0, \"gt_id\": 1, \"points\": [1, 2, 3, 4, 5]}\n",
    )
    .unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_ratrack-eval"))
        .args(["--gt", gt.to_str().unwrap(), "--label", "A"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("--label names a --pred run"), "{err}");
}
