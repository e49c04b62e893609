//! End to end on the synthetic dataset: `vod-synth` → `vod2mcap` → `LogReader`, every frame
//! compared with the source files (points bit-exact, labels, poses, calibration).

use std::process::Command;

mod common;

use ratrack::dataset::{RadarPoint, RadarVariant, VodRoot};
use ratrack::log::{frame_time_ns, LogReader};

use common::run_ok as run;

fn bin_of(points: &[RadarPoint]) -> Vec<u8> {
    points
        .iter()
        .flat_map(|p| p.to_array())
        .flat_map(f32::to_le_bytes)
        .collect()
}

#[test]
fn synthetic_dataset_round_trips_through_vod2mcap() {
    let synth = env!("CARGO_BIN_EXE_vod-synth");
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("vod");
    let out = dir.path().join("logs");
    run(synth, &["--out", root.to_str().unwrap(), "--seed", "7"]);
    run(
        env!("CARGO_BIN_EXE_vod2mcap"),
        &[
            "--vod",
            root.to_str().unwrap(),
            "--frames",
            "0..99999",
            "--out-dir",
            out.to_str().unwrap(),
        ],
    );

    let vod = VodRoot::open(&root).unwrap();
    let mut n_frames = 0;
    let mut n_labels = 0;
    for clip in vod.clips().clips() {
        let ids = vod.frame_ids_in(clip);
        if ids.is_empty() {
            continue;
        }
        let path = out.join(format!("{}.mcap", clip.name));
        let r = LogReader::open(&path).unwrap();
        assert_eq!(r.metadata().clip, clip.name);
        assert_eq!(r.metadata().split, Some(clip.split));
        let (frames, trunc) = r.read_all().unwrap();
        assert!(trunc.is_none());
        assert_eq!(frames.iter().map(|f| f.frame_id).collect::<Vec<_>>(), ids);
        for f in &frames {
            let src = vod.load_frame(f.frame_id, RadarVariant::Single).unwrap();
            assert_eq!(f.timestamp_ns, frame_time_ns(f.frame_id));
            assert_eq!(
                bin_of(&f.points),
                std::fs::read(vod.radar_path(f.frame_id, RadarVariant::Single)).unwrap()
            );
            assert_eq!(f.to_frame(), src, "frame {}", f.frame_id);
            assert_eq!(
                f.pose,
                src.pose.map(|p| p.odom_camera * src.calib.t_camera_radar)
            );
            assert_eq!(f.label_boxes, src.radar_boxes());
            n_labels += f.labels.len();
        }
        n_frames += frames.len();
    }
    assert!(
        n_frames >= 100 && n_labels > 0,
        "{n_frames} frames, {n_labels} labels"
    );

    // The official Python client and Rerun's importer on one converted clip.
    if let Some(py) = common::python("the converted clip in the Python mcap client and Rerun") {
        let clip = vod
            .clips()
            .clips()
            .iter()
            .find(|c| !vod.frame_ids_in(c).is_empty())
            .unwrap();
        let log = out.join(format!("{}.mcap", clip.name));
        let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/check_mcap.py");
        let o = Command::new(py)
            .arg(script)
            .arg(&log)
            .arg("--vod")
            .arg(&root)
            .arg("--rerun")
            .env("XDG_CONFIG_HOME", dir.path())
            .output()
            .unwrap();
        let text = format!(
            "{}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        );
        assert!(
            o.status.success(),
            "check_mcap.py on {}:\n{text}",
            log.display()
        );
        println!("{text}");
    }
}
