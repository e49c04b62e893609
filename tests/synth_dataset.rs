//! vod-synth → VodRoot: the reader loads every frame the generator wrote, and the data has
//! the properties the generator promises (see `ratrack::dataset::synth`).

use std::collections::BTreeMap;
use std::f64::consts::PI;
use std::path::{Path, PathBuf};
use std::process::Command;

use nalgebra::{Matrix3, Vector3};
use ratrack::dataset::synth::{generate, SynthConfig};
use ratrack::dataset::{
    label_box, BoxRule, EgoGate, EgoMotion, EgoRejection, Frame, RadarVariant, Split, VodRoot,
    WarningKind,
};

fn files(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            let meta = std::fs::symlink_metadata(&p).unwrap();
            if meta.file_type().is_symlink() {
                out.insert(
                    p.strip_prefix(dir).unwrap().to_path_buf(),
                    std::fs::read_link(&p)
                        .unwrap()
                        .into_os_string()
                        .into_encoded_bytes(),
                );
            } else if meta.is_dir() {
                stack.push(p);
            } else {
                out.insert(
                    p.strip_prefix(dir).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    out
}

/// Least-squares ego velocity from one scan: v_r − v_comp = −û·v_ego. Returns (v, max residual).
fn fit_ego(f: &Frame) -> (Vector3<f64>, f64) {
    let mut ata = Matrix3::zeros();
    let mut atb = Vector3::zeros();
    let rows: Vec<(Vector3<f64>, f64)> = f
        .points
        .iter()
        .map(|p| {
            let u = Vector3::new(p.x as f64, p.y as f64, p.z as f64).normalize();
            (u, -(p.v_r as f64 - p.v_r_compensated as f64))
        })
        .collect();
    for (u, b) in &rows {
        ata += u * u.transpose();
        atb += u * *b;
    }
    let v = ata.try_inverse().unwrap() * atb;
    let res = rows
        .iter()
        .map(|(u, b)| (u.dot(&v) - b).abs())
        .fold(0.0, f64::max);
    (v, res)
}

#[test]
fn synthetic_dataset_reads_back_and_is_realistic() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("vod");
    let seed = std::env::var("RATRACK_SYNTH_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(7);
    let cfg = SynthConfig {
        seed,
        clips: 2,
        frames_per_clip: 120,
        ..Default::default()
    };
    let sum = generate(&out, &cfg, false).unwrap();
    assert_eq!(sum.frames, 240);
    let root = VodRoot::open(&out).unwrap();
    assert!(root.layout().clip_file.is_some());
    let clips = root.clips().clips().to_vec();
    assert_eq!(
        clips.iter().map(|c| c.name.as_str()).collect::<Vec<_>>(),
        ["delft_1", "delft_2"]
    );
    assert_eq!(clips[1].first, 544);
    assert_eq!(
        root.image_set(Split::Val).unwrap().unwrap(),
        (0..120).collect::<Vec<_>>()
    );
    assert_eq!(
        root.image_set(Split::Train).unwrap().unwrap(),
        (544..664).collect::<Vec<_>>()
    );
    assert_eq!(
        root.image_set(Split::Test).unwrap().unwrap(),
        Vec::<u32>::new()
    );

    let gate = EgoGate::default();
    let mut ids_by_clip: BTreeMap<i64, &str> = BTreeMap::new();
    let mut track_class: BTreeMap<i64, (String, [f64; 3])> = BTreeMap::new();
    let (mut n_frames, mut n_points, mut max_res, mut max_dv) = (0, 0, 0.0f64, 0.0f64);
    let (mut near_moving, mut near_moving_found, mut near_car_pts) = (0usize, 0usize, Vec::new());
    let mut near_moving_doppler = 0usize;
    let (mut moving_flags, mut static_flags, mut tall_boxes, mut riders) = (0, 0, 0, 0);
    // Moving riders within 20 m: how many, how many with >= 5 points in their own box.
    let (mut near_riders, mut near_riders_5) = (0usize, 0usize);
    let mut moving_vcomp = Vec::new();
    for clip in &clips {
        let mut w = Vec::new();
        let ids = root.frame_ids_in_variant(clip, RadarVariant::Single, &mut w);
        assert!(w.is_empty(), "{w:?}");
        assert_eq!(ids.len(), clip.len());
        let (mut prev, mut rejected, mut stopped, mut yaw_total) = (None::<Frame>, 0, 0, 0.0f64);
        for id in ids {
            let mut w = Vec::new();
            let f = root
                .load_frame_with_warnings(id, RadarVariant::Single, &mut w)
                .unwrap();
            assert!(w.is_empty(), "{w:?}");
            n_frames += 1;
            n_points += f.points.len();
            assert!(
                (150..=400).contains(&f.points.len()),
                "frame {id}: {} points",
                f.points.len()
            );
            for p in &f.points {
                let r = ((p.x * p.x + p.y * p.y + p.z * p.z) as f64).sqrt();
                assert!((1.6..=100.0).contains(&r), "range {r}");
                assert!((p.y as f64).atan2(p.x as f64).abs() <= 60f64.to_radians() + 1e-6);
                assert!((-57.0..=51.0).contains(&p.rcs) && p.time == 0.0);
            }
            let (v_fit, res) = fit_ego(&f);
            max_res = max_res.max(res);
            match gate.between_frames(prev.as_ref(), &f) {
                EgoMotion::Valid(s) => {
                    let v_pose = s.displacement_in_current() / 0.1;
                    max_dv = max_dv.max((v_pose - v_fit).norm());
                    stopped += usize::from(s.translation_m < 0.005);
                    yaw_total += s.yaw_rad.abs();
                }
                EgoMotion::Rejected { .. } => rejected += 1,
                EgoMotion::Missing(_) => assert!(prev.is_none()),
            }
            let labels = f.labels.clone().unwrap();
            let boxes = f.radar_boxes();
            for (l, b) in labels.iter().zip(&boxes) {
                let tid = l.track_id.unwrap();
                assert_eq!(
                    *ids_by_clip.entry(tid / 10_000).or_insert(&clip.name),
                    clip.name,
                    "track id {tid} in two clips"
                );
                let e = track_class.entry(tid).or_insert((l.class.clone(), l.hwl));
                assert_eq!(
                    e,
                    &mut (l.class.clone(), l.hwl),
                    "track {tid} changed class or size"
                );
                assert!(
                    l.rot_y > -1.5 * PI - 1e-6 && l.rot_y <= PI / 2.0 + 1e-6,
                    "rot_y {}",
                    l.rot_y
                );
                assert!(l.bbox[2] > l.bbox[0] && l.bbox[3] > l.bbox[1]);
                tall_boxes += usize::from(l.bbox[3] - l.bbox[1] > 40.0);
                // Labelled only in the camera field of view and within 50 m.
                let loc = Vector3::from(l.location);
                assert!(loc.z > 0.0 && loc.x.atan2(loc.z).abs() <= 32f64.to_radians() + 1e-6);
                assert!(b.center.norm() < 55.0);
                if l.moving == Some(true) {
                    moving_flags += 1;
                } else {
                    static_flags += 1;
                }
                if l.class == "rider" {
                    riders += 1;
                    // The rider box overlaps its Cyclist box.
                    assert!(boxes
                        .iter()
                        .zip(&labels)
                        .any(|(cb, cl)| cl.class == "Cyclist" && cb.contains_xyz(&b.center)));
                    // Riders reflect (like pedestrians): count their own returns through the
                    // one box geometry.
                    let rb = label_box(l, &f.calib, BoxRule::Standard).unwrap();
                    if l.moving == Some(true) && rb.center.xy().norm() < 20.0 {
                        near_riders += 1;
                        near_riders_5 +=
                            usize::from(f.points.iter().filter(|p| rb.contains(p)).count() >= 5);
                    }
                }
                // Nothing stands inside the ego car (radar at the front bumper, body behind it).
                let ego = |p: &Vector3<f64>| p.x > -4.6 && p.x < 0.5 && p.y.abs() < 1.0;
                assert!(
                    !ego(&b.center) && !b.corners().iter().any(ego),
                    "frame {id}: {} {tid} inside the ego",
                    l.class
                );
                // Vehicles and standing objects never stand inside another object (a rider inside
                // its Cyclist is meant; moving pedestrians and cyclists may brush past each other).
                let solid = |l: &ratrack::dataset::ObjectLabel| {
                    ["Car", "truck"].contains(&l.class.as_str()) || l.moving == Some(false)
                };
                for (l2, b2) in labels.iter().zip(&boxes) {
                    if l2.track_id != l.track_id
                        && l.class != "rider"
                        && l2.class != "rider"
                        && (solid(l) || solid(l2))
                    {
                        assert!(
                            (b2.center - b.center).xy().norm() > 0.8,
                            "frame {id}: {l:?} and {l2:?} overlap"
                        );
                    }
                }
                let n_in = f.points.iter().filter(|p| b.contains(p)).count();
                let range = b.center.x.hypot(b.center.y);
                if l.moving == Some(true)
                    && ["Car", "Cyclist", "Pedestrian"].contains(&l.class.as_str())
                    && range < 25.0
                    && l.occluded == 0
                {
                    near_moving += 1;
                    near_moving_found += usize::from(n_in >= 2);
                    let fast = f
                        .points
                        .iter()
                        .filter(|p| b.contains(p) && p.v_r_compensated.abs() > 0.4)
                        .count();
                    near_moving_doppler += usize::from(fast >= 2);
                    for p in f.points.iter().filter(|p| b.contains(p)) {
                        moving_vcomp.push((p.v_r_compensated as f64).abs());
                    }
                }
                if l.class == "Car" && l.moving == Some(true) && range < 15.0 && l.occluded == 0 {
                    near_car_pts.push(n_in);
                }
            }
            prev = Some(f);
        }
        eprintln!(
            "{}: {rejected} rejected ego steps, {stopped} stopped frames, {:.0}° turned",
            clip.name,
            yaw_total.to_degrees()
        );
        assert_eq!(
            rejected, 1,
            "{}: one odom re-anchoring per clip of 100+ frames",
            clip.name
        );
        assert!(stopped >= 10, "{}: the ego stops", clip.name);
        assert!(
            yaw_total.to_degrees() > 15.0,
            "{}: the ego turns",
            clip.name
        );
    }
    near_car_pts.sort_unstable();
    moving_vcomp.sort_by(f64::total_cmp);
    let med = |v: &[usize]| v.get(v.len() / 2).copied().unwrap_or(0);
    eprintln!(
        "{n_frames} frames, {:.0} points/scan, v_r residual {max_res:.2e}, ego fit vs pose {max_dv:.3} m/s, \
         {near_moving_found}/{near_moving} near moving objects with >= 2 points ({near_moving_doppler} with >= 2 at |v_comp| > 0.4), near moving cars: median {} points (n={}), \
         labels: {moving_flags} moving / {static_flags} static, {riders} riders ({near_riders_5}/{near_riders} moving within 20 m with >= 5 points), {tall_boxes} boxes > 40 px, {} tracks, \
         moving |v_comp| median {:.2}",
        n_points as f64 / n_frames as f64,
        med(&near_car_pts),
        near_car_pts.len(),
        track_class.len(),
        moving_vcomp.get(moving_vcomp.len() / 2).copied().unwrap_or(0.0),
    );
    assert_eq!(n_frames, 240);
    assert!(
        max_res < 1e-4,
        "v_r − v_r_comp = −û·v_ego violated: {max_res}"
    );
    assert!(
        max_dv < 0.5,
        "ego velocity from Doppler disagrees with the poses: {max_dv}"
    );
    assert!(
        near_moving > 20 && near_moving_found * 10 >= near_moving * 8,
        "{near_moving_found}/{near_moving}"
    );
    assert!((5..=40).contains(&med(&near_car_pts)), "{near_car_pts:?}");
    assert!(
        near_moving_doppler * 10 >= near_moving * 6,
        "moving objects must stand out by Doppler: {near_moving_doppler}/{near_moving}"
    );
    assert!(moving_vcomp[moving_vcomp.len() / 2] > 0.5);
    assert!(moving_flags > 100 && static_flags > 100 && riders > 0 && tall_boxes > 100);
    // The original evaluator's rider branch needs riders with >= 5 points of their own.
    assert!(
        near_riders > 10 && near_riders_5 * 5 >= near_riders,
        "riders with >= 5 points: {near_riders_5}/{near_riders}"
    );
    assert!(track_class.values().any(|(c, _)| c == "Pedestrian"));
    assert!(track_class.values().any(|(c, _)| c == "Cyclist"));
    assert!(track_class.values().any(|(c, _)| c == "Car"));
}

#[test]
fn same_seed_same_bytes() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = SynthConfig {
        seed: 3,
        clips: 2,
        frames_per_clip: 30,
        ..Default::default()
    };
    generate(&tmp.path().join("a"), &cfg, false).unwrap();
    generate(&tmp.path().join("b"), &cfg, false).unwrap();
    generate(
        &tmp.path().join("c"),
        &SynthConfig { seed: 4, ..cfg },
        false,
    )
    .unwrap();
    let (a, b, c) = (
        files(&tmp.path().join("a")),
        files(&tmp.path().join("b")),
        files(&tmp.path().join("c")),
    );
    assert!(a.len() > 200);
    assert!(a == b, "same seed gave different files");
    assert_eq!(a.keys().collect::<Vec<_>>(), c.keys().collect::<Vec<_>>());
    assert!(a != c, "a different seed gave the same data");
    // A clip's content does not depend on which other clips are generated.
    generate(
        &tmp.path().join("d"),
        &SynthConfig { clips: 1, ..cfg },
        false,
    )
    .unwrap();
    let d = files(&tmp.path().join("d"));
    let bin = PathBuf::from("radar/training/velodyne/00550.bin");
    assert_eq!(a[&bin], d[&bin]);
}

#[test]
fn binary_errors_and_atomic_output() {
    let exe = env!("CARGO_BIN_EXE_vod-synth");
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("ds");
    let ok = Command::new(exe)
        .args([
            "--out",
            out.to_str().unwrap(),
            "--clips",
            "1",
            "--frames-per-clip",
            "5",
        ])
        .env("RATRACK_QUIET", "1")
        .output()
        .unwrap();
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    assert!(String::from_utf8_lossy(&ok.stdout).contains("5 frames"));
    // Existing output: refused without --force, replaced with it.
    let again = Command::new(exe)
        .args([
            "--out",
            out.to_str().unwrap(),
            "--clips",
            "1",
            "--frames-per-clip",
            "6",
        ])
        .output()
        .unwrap();
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains(out.to_str().unwrap()));
    let forced = Command::new(exe)
        .args([
            "--out",
            out.to_str().unwrap(),
            "--clips",
            "1",
            "--frames-per-clip",
            "6",
            "--force",
        ])
        .env("RATRACK_QUIET", "1")
        .output()
        .unwrap();
    assert!(forced.status.success());
    assert_eq!(
        std::fs::read_dir(out.join("radar/training/velodyne"))
            .unwrap()
            .count(),
        6
    );
    // A directory not written by vod-synth is never replaced.
    let other = tmp.path().join("other");
    std::fs::create_dir_all(&other).unwrap();
    std::fs::write(other.join("keep.txt"), "x").unwrap();
    let r = Command::new(exe)
        .args(["--out", other.to_str().unwrap(), "--force"])
        .output()
        .unwrap();
    assert!(!r.status.success());
    assert!(other.join("keep.txt").exists());
    // Bad flags: non-zero exit, nothing written.
    let bad = tmp.path().join("bad");
    let r = Command::new(exe)
        .args(["--out", bad.to_str().unwrap(), "--clips", "25"])
        .output()
        .unwrap();
    assert!(!r.status.success());
    assert!(String::from_utf8_lossy(&r.stderr).contains("--clips"));
    assert!(!bad.exists());
    // No temporary directories left beside the outputs.
    let leftovers: Vec<_> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

#[test]
fn accumulated_trees_and_quirks() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("vod");
    // 17 clips × 4 frames reach delft_19 (06759) in the selection order.
    let cfg = SynthConfig {
        seed: 1,
        clips: 17,
        frames_per_clip: 4,
        accumulated: true,
        quirks: true,
    };
    generate(&out, &cfg, false).unwrap();
    let root = VodRoot::open(&out).unwrap();
    assert!(
        root.has_variant(RadarVariant::Accumulated3)
            && root.has_variant(RadarVariant::Accumulated5)
    );
    assert!(root.clips().by_name("delft_19").is_some());

    // Accumulated scans: the current scan first (time 0), then older scans moved into the
    // current frame by the ego motion (checked against the continuous map poses).
    // (Frame 544's pose is broken by the quirk; 545 and 547 have poses.)
    let single: Vec<Frame> = (544..=547)
        .map(|i| root.load_frame(i, RadarVariant::Single).unwrap())
        .collect();
    let acc5 = root.load_frame(547, RadarVariant::Accumulated5).unwrap();
    let acc3 = root.load_frame(547, RadarVariant::Accumulated3).unwrap();
    assert_eq!(
        acc5.points.len(),
        single.iter().map(|f| f.points.len()).sum::<usize>(),
        "only 4 scans exist at frame 3 of the clip"
    );
    assert_eq!(
        acc3.points.len(),
        single[1..].iter().map(|f| f.points.len()).sum::<usize>()
    );
    assert_eq!(
        acc3.points.iter().filter(|p| p.time == -2.0).count(),
        single[1].points.len()
    );
    assert_eq!(
        &acc5.points[..single[3].points.len()],
        &single[3].points[..]
    );
    let t_map_radar = |f: &Frame| f.pose.unwrap().map_camera * f.calib.t_camera_radar;
    let m = ratrack::dataset::inverse(&t_map_radar(&single[3])) * t_map_radar(&single[1]);
    let old: Vec<_> = acc5.points.iter().filter(|p| p.time == -2.0).collect();
    assert_eq!(old.len(), single[1].points.len());
    for (p, q) in old.iter().zip(&single[1].points) {
        let moved = ratrack::dataset::geometry::transform_point(
            &m,
            &Vector3::new(q.x as f64, q.y as f64, q.z as f64),
        );
        assert!((moved - Vector3::new(p.x as f64, p.y as f64, p.z as f64)).norm() < 1e-3);
        assert_eq!(
            (p.v_r, p.v_r_compensated, p.rcs),
            (q.v_r, q.v_r_compensated, q.rcs)
        );
    }

    // Quirks: the broken poses give warnings and pose None; the wrong yaw is rejected by the gate.
    for (frame, kind) in [
        (544, WarningKind::BrokenPose),
        (1312, WarningKind::BrokenPose),
    ] {
        let mut w = Vec::new();
        let f = root
            .load_frame_with_warnings(frame, RadarVariant::Single, &mut w)
            .unwrap();
        assert!(f.pose.is_none());
        assert_eq!(w.len(), 1, "{w:?}");
        assert_eq!(w[0].kind, kind);
        assert!(w[0]
            .path
            .ends_with(format!("lidar/training/pose/{frame:05}.json")));
    }
    let a = root.load_frame(6759, RadarVariant::Single).unwrap();
    let b = root.load_frame(6760, RadarVariant::Single).unwrap();
    assert!(matches!(
        EgoGate::default().between_frames(Some(&a), &b),
        EgoMotion::Rejected {
            why: EgoRejection::Yaw,
            ..
        }
    ));
    let c = root.load_frame(6761, RadarVariant::Single).unwrap();
    assert!(EgoGate::default()
        .between_frames(Some(&b), &c)
        .valid()
        .is_some());
}
