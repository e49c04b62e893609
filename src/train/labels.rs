//! Training ground truth from VoD labels (`main_utils.epoch` + `models/utils/track4d_utils.py`):
//! the moving mask, GT objects per track id, pseudo scene flow and (in [`super::losses`]) the
//! predicted → GT mapping. Two rule sets, side by side:
//!
//! | | `standard` (default) | `ratrack2024` (the original code) |
//! |---|---|---|
//! | labels of pc1 | label file of pc1's frame | file of pc1's frame **+ 1** (off by one) |
//! | labels of pc2 | file of pc2's frame | file of pc1's frame |
//! | box | KITTI bottom centre lifted by h/2, upright in the radar frame ([`crate::dataset::RadarBox`]) | label location used as the centre (h/2 low), rotation `T_radar_lidar[:3,:3]·Rz(−(ry+π/2))` (Open3D box) |
//! | rider | merged into the nearest bicycle-like object (`bicycle`, `Cyclist`, `motor`, `moped_scooter`, `ride_*`) | merged into the nearest object of any class |
//! | mapping | point IoU > 0.25, Hungarian (most matches, then IoU) | greedy highest IoU, no fallback |
//! | calibration / poses | as parsed (f64) | rounded to f32 as the original parses them |
//!
//! Common to both: only boxes with the moving flag count; a point's object is the last moving
//! box containing it (label order); objects with fewer than `min_obj_points` (2) points after
//! the rider merge are dropped; the flow target of a point inside a moving box whose id also has
//! points in pc2's boxes is `T_box2·T_box1⁻¹·p` (computed in f64, applied in f32 as the
//! original), every other point's target is its ego-compensated position
//! `T_ego⁻¹·p` with `T_ego = T_odom_radar(pc1)⁻¹·T_odom_radar(pc2)` (radar(pc2) → radar(pc1)).
//! Under `standard` that step must pass the dataset's ego gate (odom re-anchors within VoD
//! clips), else `mapToCamera` is used, else the pair is skipped ([`pair_ego_motion`]); under
//! `ratrack2024` it is taken unchecked, as the original does.

use nalgebra::{Matrix4, Vector3, Vector4};

use super::step::{MappingRule, StepGt};
use crate::dataset::boxes::{label_box, widened_f32, BoxError, BoxRule, OrientedBox};
use crate::dataset::{Calib, ObjectLabel, Pose};
use crate::model::ops::Xyz;

/// Which GT rules.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GtRules {
    #[default]
    Standard,
    Ratrack2024,
}

impl GtRules {
    /// The label file the labels of a frame come from.
    pub fn label_frame_for_pc1(self, pc1_frame: u32) -> u32 {
        match self {
            GtRules::Standard => pc1_frame,
            GtRules::Ratrack2024 => pc1_frame + 1,
        }
    }
    pub fn label_frame_for_pc2(self, pc1_frame: u32, pc2_frame: u32) -> u32 {
        match self {
            GtRules::Standard => pc2_frame,
            GtRules::Ratrack2024 => pc1_frame,
        }
    }
    pub fn mapping(self) -> MappingRule {
        match self {
            GtRules::Standard => MappingRule::Iou25,
            GtRules::Ratrack2024 => MappingRule::Greedy,
        }
    }
}

/// A moving GT box: its track id and class, and the box in the radar frame
/// ([`crate::dataset::boxes::label_box`] under the rule set's box rule).
#[derive(Clone, Debug, PartialEq)]
pub struct GtBox {
    pub id: i64,
    pub class: String,
    pub geometry: OrientedBox,
}

impl GtBox {
    /// Open3D's `get_point_indices_within_bounding_box`: `|(p − c)·R[:, i]| ≤ extent_i / 2`.
    pub fn contains(&self, p: &Xyz) -> bool {
        self.geometry.contains_f32(*p)
    }

    /// `T_box = [R | c]` (box → radar).
    pub fn transform(&self) -> Matrix4<f64> {
        let mut t = Matrix4::identity();
        t.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&self.geometry.axes);
        t.fixed_view_mut::<3, 1>(0, 3)
            .copy_from(&self.geometry.center);
        t
    }
}

impl GtRules {
    /// The box rule of `dataset::boxes` that the rule set uses: `standard` → the project's
    /// lifted upright box, `ratrack2024` → the original's unlifted Open3D box.
    pub fn box_rule(self) -> BoxRule {
        match self {
            GtRules::Standard => BoxRule::Standard,
            GtRules::Ratrack2024 => BoxRule::Ratrack2024,
        }
    }
}

/// The moving boxes of a label file, in label order (the original's dict keyed by track id:
/// a repeated id keeps its first position and its last values). Fails only where the box rule
/// needs a LiDAR calibration that the frame lacks (`ratrack2024`).
pub fn moving_boxes(
    labels: &[ObjectLabel],
    calib: &Calib,
    rules: GtRules,
) -> Result<Vec<GtBox>, BoxError> {
    let mut out: Vec<GtBox> = Vec::new();
    for (line, l) in labels.iter().enumerate() {
        if l.moving != Some(true) {
            continue;
        }
        let id = l.track_id.unwrap_or(-(line as i64) - 1);
        let b = GtBox {
            id,
            class: l.class.clone(),
            geometry: label_box(l, calib, rules.box_rule())?,
        };
        if let Some(e) = out.iter_mut().find(|e| e.id == id) {
            *e = b;
        } else {
            out.push(b);
        }
    }
    Ok(out)
}

/// `filter_object_points` for one cloud.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FrameObjects {
    /// Per point: inside a moving box.
    pub moving: Vec<bool>,
    /// Per point: id of the last moving box containing it, −1 for none.
    pub cls_obj_id: Vec<i64>,
    /// Boxes with ≥ 1 point, in box order: (id, ascending point indices), before merging.
    pub objs_idx: Vec<(i64, Vec<usize>)>,
    /// GT objects after the rider merge and the size rule: (id, point indices).
    pub objects: Vec<(i64, Vec<usize>)>,
}

fn is_bike_like(class: &str) -> bool {
    matches!(
        class,
        "bicycle" | "Cyclist" | "motor" | "moped_scooter" | "ride_other" | "ride_uncertain"
    )
}

/// Points of each moving box, the moving mask, and the GT objects.
pub fn frame_objects(
    points: &[Xyz],
    boxes: &[GtBox],
    rules: GtRules,
    min_obj_points: usize,
) -> FrameObjects {
    let n = points.len();
    let mut moving = vec![false; n];
    let mut cls_obj_id = vec![-1i64; n];
    let mut objs_idx = Vec::new();
    for b in boxes {
        let idx: Vec<usize> = (0..n).filter(|&i| b.contains(&points[i])).collect();
        for &i in &idx {
            moving[i] = true;
            cls_obj_id[i] = b.id;
        }
        if !idx.is_empty() {
            objs_idx.push((b.id, idx));
        }
    }
    let centre = |idx: &[usize]| -> Vector3<f64> {
        let mut c = Vector3::zeros();
        for &i in idx {
            c += Vector3::new(
                points[i][0] as f64,
                points[i][1] as f64,
                points[i][2] as f64,
            );
        }
        c / idx.len().max(1) as f64
    };
    let class_of = |id: i64| {
        boxes
            .iter()
            .find(|b| b.id == id)
            .map(|b| b.class.as_str())
            .unwrap_or("")
    };
    // (id, points, centre at first sight: the original keeps stale centres after a merge).
    let mut objs: Vec<(i64, Vec<usize>, Vector3<f64>)> = objs_idx
        .iter()
        .map(|(id, idx)| (*id, idx.clone(), centre(idx)))
        .collect();
    let riders: Vec<i64> = objs
        .iter()
        .filter(|o| class_of(o.0) == "rider")
        .map(|o| o.0)
        .collect();
    for rid in riders {
        let Some(ri) = objs.iter().position(|o| o.0 == rid) else {
            continue;
        };
        let rc = objs[ri].2;
        let mut best: Option<(usize, f64)> = None;
        for (k, o) in objs.iter().enumerate() {
            if k == ri {
                continue;
            }
            let ok = match rules {
                GtRules::Ratrack2024 => true,
                GtRules::Standard => is_bike_like(class_of(o.0)),
            };
            let d = (o.2 - rc).norm();
            if ok && best.is_none_or(|(_, bd)| d < bd) {
                best = Some((k, d));
            }
        }
        let Some((k, _)) = best else { continue };
        let rider_pts = objs[ri].1.clone();
        let merged = &mut objs[k].1;
        merged.extend(rider_pts);
        // torch.unique(dim=2): distinct points in lexicographic (x, y, z) order.
        merged.sort_by(|&a, &b| {
            let (p, q) = (points[a], points[b]);
            p[0].total_cmp(&q[0])
                .then(p[1].total_cmp(&q[1]))
                .then(p[2].total_cmp(&q[2]))
        });
        merged.dedup_by(|a, b| points[*a] == points[*b]);
        objs.remove(ri);
    }
    let objects = objs
        .into_iter()
        .filter(|o| o.1.len() >= min_obj_points)
        .map(|(id, idx, _)| (id, idx))
        .collect();
    FrameObjects {
        moving,
        cls_obj_id,
        objs_idx,
        objects,
    }
}

/// `T_ego` of a training pair under the rule set, or `None` when the pair has no usable ego
/// motion. `ratrack2024`: the original's, from `odomToCamera`, unchecked. `standard`: the same
/// step checked by the dataset's ego gate (3 m, 10° per frame: VoD's odom origin re-anchors
/// within clips, a jump of hundreds of metres that would make every static point's flow target
/// absurd), falling back to `mapToCamera` when the odom step fails and the map step passes;
/// `None` when both fail (the caller skips the pair).
pub fn pair_ego_motion(
    pose1: &Pose,
    calib1: &Calib,
    pose2: &Pose,
    calib2: &Calib,
    rules: GtRules,
) -> Option<Matrix4<f64>> {
    let odom = ego_motion(pose1, calib1, pose2, calib2, rules);
    if rules == GtRules::Ratrack2024 {
        return Some(odom);
    }
    let gate = crate::dataset::geometry::EgoGate::default();
    let passes = |t: &Matrix4<f64>| {
        // T_ego maps radar(pc2) (the previous scan) into radar(pc1): T_curr←prev.
        let step = crate::dataset::geometry::ego_step(*t, 1);
        t.iter().all(|v| v.is_finite())
            && step.translation_m <= gate.max_translation_m
            && step.yaw_rad.abs() <= gate.max_yaw_rad
    };
    if passes(&odom) {
        return Some(odom);
    }
    let o1 = pose1.map_camera * calib1.t_camera_radar;
    let o2 = pose2.map_camera * calib2.t_camera_radar;
    let map = crate::dataset::calib::inverse(&o1) * o2;
    passes(&map).then_some(map)
}

/// `T_ego` (radar(pc2) → radar(pc1)) from the two poses and calibrations.
pub fn ego_motion(
    pose1: &Pose,
    calib1: &Calib,
    pose2: &Pose,
    calib2: &Calib,
    rules: GtRules,
) -> Matrix4<f64> {
    let r = |m: &Matrix4<f64>| match rules {
        GtRules::Standard => *m,
        GtRules::Ratrack2024 => widened_f32(m),
    };
    let o1 = r(&pose1.odom_camera) * r(&calib1.t_camera_radar);
    let o2 = r(&pose2.odom_camera) * r(&calib2.t_camera_radar);
    crate::dataset::calib::inverse(&o1) * o2
}

/// pc1's points in pc2's radar frame: `T_ego⁻¹·p` (float64).
pub fn compensated(points: &[Xyz], t_ego: &Matrix4<f64>) -> Vec<[f64; 3]> {
    let inv = crate::dataset::calib::inverse(t_ego);
    points
        .iter()
        .map(|p| {
            let v = inv * Vector4::new(p[0] as f64, p[1] as f64, p[2] as f64, 1.0);
            [v.x, v.y, v.z]
        })
        .collect()
}

/// `get_gt_flow_new`: the target position of every pc1 point.
pub fn flow_targets(
    points: &[Xyz],
    obj1: &FrameObjects,
    boxes1: &[GtBox],
    obj2: &FrameObjects,
    boxes2: &[GtBox],
    comp: &[[f64; 3]],
) -> Vec<[f64; 3]> {
    (0..points.len())
        .map(|i| {
            let id = obj1.cls_obj_id[i];
            let in_pc2 = id >= 0 && obj2.objs_idx.iter().any(|(j, _)| *j == id);
            match (
                in_pc2,
                boxes1.iter().find(|b| b.id == id),
                boxes2.iter().find(|b| b.id == id),
            ) {
                (true, Some(b1), Some(b2)) => {
                    let t = b2.transform() * crate::dataset::calib::inverse(&b1.transform());
                    let t32 = t.map(|v| v as f32);
                    let p = points[i];
                    let mut out = [0f64; 3];
                    for (r, o) in out.iter_mut().enumerate() {
                        let v = t32[(r, 0)] * p[0]
                            + t32[(r, 1)] * p[1]
                            + t32[(r, 2)] * p[2]
                            + t32[(r, 3)];
                        *o = v as f64;
                    }
                    out
                }
                _ => comp[i],
            }
        })
        .collect()
}

/// The inputs of one training pair's GT.
pub struct PairInputs<'a> {
    pub pc1: &'a [Xyz],
    pub pc2: &'a [Xyz],
    /// Labels and calibration for pc1's and pc2's boxes (chosen by the rule set's frames).
    pub labels1: &'a [ObjectLabel],
    pub calib_labels1: &'a Calib,
    pub labels2: &'a [ObjectLabel],
    pub calib_labels2: &'a Calib,
    /// `T_ego` radar(pc2) → radar(pc1).
    pub t_ego: Matrix4<f64>,
}

/// Everything the GT of a pair consists of (for the loss and for checking).
pub struct PairGt {
    pub step: StepGt,
    pub boxes1: Vec<GtBox>,
    pub boxes2: Vec<GtBox>,
    pub obj1: FrameObjects,
    pub obj2: FrameObjects,
    pub compensated: Vec<[f64; 3]>,
}

/// GT of a training pair under a rule set.
pub fn pair_gt(
    inp: &PairInputs<'_>,
    rules: GtRules,
    min_obj_points: usize,
) -> Result<PairGt, BoxError> {
    let boxes1 = moving_boxes(inp.labels1, inp.calib_labels1, rules)?;
    let boxes2 = moving_boxes(inp.labels2, inp.calib_labels2, rules)?;
    let obj1 = frame_objects(inp.pc1, &boxes1, rules, min_obj_points);
    let obj2 = frame_objects(inp.pc2, &boxes2, rules, min_obj_points);
    let comp = compensated(inp.pc1, &inp.t_ego);
    let flow_target = flow_targets(inp.pc1, &obj1, &boxes1, &obj2, &boxes2, &comp);
    Ok(PairGt {
        step: StepGt {
            moving: obj1.moving.clone(),
            flow_target,
            objects: obj1.objects.clone(),
        },
        boxes1,
        boxes2,
        obj1,
        obj2,
        compensated: comp,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    fn label(id: i64, class: &str, loc: [f64; 3], moving: bool) -> ObjectLabel {
        ObjectLabel {
            class: class.into(),
            moving: Some(moving),
            track_id: Some(id),
            occluded: 0,
            alpha: 0.0,
            bbox: [0.0; 4],
            hwl: [1.5, 2.0, 4.0],
            location: loc,
            rot_y: -FRAC_PI_2,
            score: None,
        }
    }

    /// Camera = radar axes permuted as KITTI (x right, y down, z forward ↔ radar x forward,
    /// y left, z up), no offset.
    fn calib() -> Calib {
        let t = Matrix4::new(
            0.0, -1.0, 0.0, 0.0, //
            0.0, 0.0, -1.0, 0.0, //
            1.0, 0.0, 0.0, 0.0, //
            0.0, 0.0, 0.0, 1.0,
        );
        Calib {
            p2: [[0.0; 4]; 3],
            t_camera_radar: t,
            t_camera_lidar: Some(t),
        }
    }

    #[test]
    fn a_box_moving_one_metre_gives_one_metre_of_flow_and_static_points_the_ego_target() {
        // The box is at radar x = 10 in pc1 and x = 9 in pc2 (it moved 1 m forward); the ego
        // moved 0.5 m forward, so a static point at radar x has target x + 0.5 in pc2's frame.
        let c = calib();
        // camera z = radar x; the bottom centre is h/2 below the centre (camera y down).
        let l1 = vec![
            label(7, "Car", [0.0, 0.75, 10.0], true),
            label(8, "Car", [5.0, 0.75, 30.0], false),
        ];
        let l2 = vec![label(7, "Car", [0.0, 0.75, 9.0], true)];
        let pc1: Vec<Xyz> = vec![
            [10.0, 0.0, 0.0],
            [10.5, 0.3, 0.2],
            [20.0, 5.0, 0.0],
            [30.0, -5.0, 0.0],
        ];
        let pc2: Vec<Xyz> = vec![[9.0, 0.0, 0.0], [9.2, 0.1, 0.0]];
        let mut t_ego = Matrix4::identity();
        t_ego[(0, 3)] = -0.5; // radar(pc2) → radar(pc1): points move back by the ego's 0.5 m
        let g = pair_gt(
            &PairInputs {
                pc1: &pc1,
                pc2: &pc2,
                labels1: &l1,
                calib_labels1: &c,
                labels2: &l2,
                calib_labels2: &c,
                t_ego,
            },
            GtRules::Standard,
            2,
        )
        .unwrap();
        assert_eq!(
            g.step.moving,
            vec![true, true, false, false],
            "the parked car is not moving"
        );
        assert_eq!(g.step.objects, vec![(7, vec![0, 1])]);
        for (t, p) in g.step.flow_target.iter().zip(&pc1).take(2) {
            let d = t[0] - p[0] as f64;
            assert!((d + 1.0).abs() < 1e-5, "box flow: {d}");
            assert!((t[1] - p[1] as f64).abs() < 1e-5);
        }
        for (t, p) in g.step.flow_target.iter().zip(&pc1).skip(2).take(2) {
            assert!((t[0] - (p[0] as f64 + 0.5)).abs() < 1e-9);
        }
    }

    #[test]
    fn riders_merge_and_small_objects_drop() {
        let c = calib();
        let mut bike = label(1, "bicycle", [0.0, 0.75, 10.0], true);
        bike.hwl = [1.5, 1.0, 2.0];
        let mut rider = label(2, "rider", [0.0, 0.75, 10.0], true);
        rider.hwl = [1.8, 1.0, 1.0];
        let ped = label(3, "Pedestrian", [4.0, 0.75, 20.0], true);
        let pts: Vec<Xyz> = vec![
            [10.0, 0.0, 0.0],
            [10.2, 0.0, 0.8],
            [9.7, 0.1, -0.2],
            [20.0, -4.0, 0.0],
        ];
        let boxes = moving_boxes(&[bike, rider, ped], &c, GtRules::Standard).unwrap();
        let o = frame_objects(&pts, &boxes, GtRules::Standard, 2);
        // The rider holds 0, 1 (the top point only the rider box reaches), merged into the bicycle.
        assert_eq!(o.objects.len(), 1, "{:?}", o.objects);
        assert_eq!(o.objects[0].0, 1);
        let mut m = o.objects[0].1.clone();
        m.sort();
        assert_eq!(m, vec![0, 1, 2]);
        assert_eq!(
            o.cls_obj_id[3], 3,
            "a 1-point pedestrian keeps its mask but is no object"
        );
    }

    #[test]
    fn an_odom_jump_falls_back_to_the_map_pose_and_both_jumping_skip_the_pair() {
        let c = calib();
        let at = |x: f64| {
            let mut m = Matrix4::identity();
            m[(0, 3)] = x;
            m
        };
        let pose = |odom: f64, map: f64| Pose {
            odom_camera: at(odom),
            map_camera: at(map),
            utm_camera: at(map),
        };
        // The step's length (the calibration turns camera x into some radar axis).
        let dx = |t: &Matrix4<f64>| t.fixed_view::<3, 1>(0, 3).norm();
        // A 0.5 m step in both: odom is used.
        let t = pair_ego_motion(
            &pose(10.5, 100.5),
            &c,
            &pose(10.0, 100.0),
            &c,
            GtRules::Standard,
        );
        assert!((dx(&t.unwrap()) - 0.5).abs() < 1e-9);
        // Odom re-anchors by 850 m, map moves 0.5 m: map is used.
        let t = pair_ego_motion(
            &pose(860.5, 100.5),
            &c,
            &pose(10.0, 100.0),
            &c,
            GtRules::Standard,
        );
        assert!((dx(&t.unwrap()) - 0.5).abs() < 1e-9);
        // Both jump: no ego motion, the pair is skipped.
        let both = pair_ego_motion(
            &pose(860.5, 900.0),
            &c,
            &pose(10.0, 100.0),
            &c,
            GtRules::Standard,
        );
        assert!(both.is_none());
        // The original takes the odom step unchecked.
        let t = pair_ego_motion(
            &pose(860.5, 900.0),
            &c,
            &pose(10.0, 100.0),
            &c,
            GtRules::Ratrack2024,
        );
        assert!((dx(&t.unwrap()) - 850.5).abs() < 1e-3);
    }
}
