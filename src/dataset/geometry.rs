//! Geometry in the radar frame: transforms, angles and ego motion between frames. (Boxes and
//! the point-in-box test are [`super::boxes`].)

use std::f64::consts::PI;

use nalgebra::{Matrix4, Vector3, Vector4};

use super::calib::inverse;
use super::{Calib, Frame, Pose};

/// Wrap an angle to [−π, π).
pub fn wrap_angle(a: f64) -> f64 {
    let w = (a + PI).rem_euclid(2.0 * PI) - PI;
    if w >= PI {
        w - 2.0 * PI
    } else {
        w
    }
}

/// Apply a 4×4 transform to a point.
pub fn transform_point(t: &Matrix4<f64>, p: &Vector3<f64>) -> Vector3<f64> {
    let h = t * Vector4::new(p.x, p.y, p.z, 1.0);
    Vector3::new(h.x, h.y, h.z)
}

/// The radar's pose in the odom frame: `T_odom_radar = T_odom_camera · T_camera_radar`.
pub fn odom_radar(pose: &Pose, calib: &Calib) -> Matrix4<f64> {
    pose.odom_camera * calib.t_camera_radar
}

/// Thresholds of the ego-motion gate. A per-frame step larger than these is not physical at
/// 10 Hz and means the odom origin re-anchored (or the pose is broken).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EgoGate {
    /// Largest accepted translation per frame step (m). Default 3 m (108 km/h at 10 Hz).
    pub max_translation_m: f64,
    /// Largest accepted yaw change per frame step (rad). Default 10°.
    pub max_yaw_rad: f64,
}

impl Default for EgoGate {
    fn default() -> Self {
        Self {
            max_translation_m: 3.0,
            max_yaw_rad: 10f64.to_radians(),
        }
    }
}

/// One ego-motion step between two frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EgoStep {
    /// `T_radar(t) ← radar(t−1)`: maps points of the previous radar frame into the current one.
    pub t_curr_prev: Matrix4<f64>,
    /// How far the radar moved (m).
    pub translation_m: f64,
    /// The ego's yaw change over the step about radar z (rad), counter-clockwise positive
    /// (a left turn is positive).
    pub yaw_rad: f64,
    /// Frame-id distance of the two frames (1 for consecutive ids).
    pub frames_apart: u32,
}

impl EgoStep {
    /// The ego's displacement over the step, in current-frame axes (m): the current origin
    /// minus the previous origin seen from the current frame. Divide by Δt for velocity.
    pub fn displacement_in_current(&self) -> Vector3<f64> {
        -self.t_curr_prev.fixed_view::<3, 1>(0, 3).into_owned()
    }
}

/// Why no ego motion is available.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EgoMissing {
    /// The previous frame has no (usable) pose.
    PreviousPose,
    /// The current frame has no (usable) pose.
    CurrentPose,
    /// There is no previous frame (first frame of a clip).
    NoPreviousFrame,
}

/// Why a step was rejected by the gate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EgoRejection {
    /// Translation above the gate: odom re-anchored (or a time gap).
    Translation,
    /// Yaw change above the gate (a wrong-yaw pose, as VoD frame 06759).
    Yaw,
}

/// Ego motion between two frames, checked by the gate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EgoMotion {
    Valid(EgoStep),
    /// Unknown: the consumer should treat ego motion as unknown (or interpolate).
    Missing(EgoMissing),
    /// Computed but implausible; `step` is kept for diagnostics, do not use it.
    Rejected {
        step: EgoStep,
        why: EgoRejection,
    },
}

impl EgoMotion {
    /// The step when valid.
    pub fn valid(&self) -> Option<&EgoStep> {
        match self {
            EgoMotion::Valid(s) => Some(s),
            _ => None,
        }
    }

    /// A sentence for logs.
    pub fn describe(&self) -> String {
        match self {
            EgoMotion::Valid(s) => format!("{:.2} m, {:.2}° over {} frame(s)", s.translation_m, s.yaw_rad.to_degrees(), s.frames_apart),
            EgoMotion::Missing(m) => format!("ego motion unknown: {m:?}"),
            EgoMotion::Rejected { step, why } => format!(
                "ego step rejected ({why:?}): {:.2} m, {:.2}° over {} frame(s); odom re-anchored or broken pose",
                step.translation_m,
                step.yaw_rad.to_degrees(),
                step.frames_apart
            ),
        }
    }
}

impl EgoGate {
    /// Compute `T_radar(t) ← radar(t−1)` from the two frames' odom poses and radar calibs and
    /// check it. `frames_apart` scales the thresholds (a gap of k ids allows k times the step).
    pub fn ego_motion(
        &self,
        prev: Option<(&Pose, &Calib)>,
        curr: Option<(&Pose, &Calib)>,
        frames_apart: u32,
    ) -> EgoMotion {
        let Some((pp, pc)) = prev else {
            return EgoMotion::Missing(EgoMissing::PreviousPose);
        };
        let Some((cp, cc)) = curr else {
            return EgoMotion::Missing(EgoMissing::CurrentPose);
        };
        let t_curr_prev = inverse(&odom_radar(cp, cc)) * odom_radar(pp, pc);
        let step = ego_step(t_curr_prev, frames_apart);
        let k = f64::from(frames_apart.max(1));
        // NaN steps fail both tests and are rejected.
        if step.translation_m.is_nan() || step.translation_m > self.max_translation_m * k {
            EgoMotion::Rejected {
                step,
                why: EgoRejection::Translation,
            }
        } else if step.yaw_rad.is_nan() || step.yaw_rad.abs() > self.max_yaw_rad * k {
            EgoMotion::Rejected {
                step,
                why: EgoRejection::Yaw,
            }
        } else {
            EgoMotion::Valid(step)
        }
    }
}

impl EgoGate {
    /// Ego motion from the previous loaded frame (`None` for the first frame of a clip) to
    /// `curr`; `frames_apart` is the id distance.
    pub fn between_frames(&self, prev: Option<&Frame>, curr: &Frame) -> EgoMotion {
        let Some(prev) = prev else {
            return EgoMotion::Missing(EgoMissing::NoPreviousFrame);
        };
        self.ego_motion(
            prev.pose.as_ref().map(|p| (p, &prev.calib)),
            curr.pose.as_ref().map(|p| (p, &curr.calib)),
            curr.id.saturating_sub(prev.id),
        )
    }
}

/// Measure a relative transform.
pub fn ego_step(t_curr_prev: Matrix4<f64>, frames_apart: u32) -> EgoStep {
    let translation_m = t_curr_prev.fixed_view::<3, 1>(0, 3).norm();
    // T_curr_prev rotates by minus the ego's yaw change.
    let yaw_rad = -t_curr_prev[(1, 0)].atan2(t_curr_prev[(0, 0)]);
    EgoStep {
        t_curr_prev,
        translation_m,
        yaw_rad,
        frames_apart,
    }
}

/// Interpolate between two rigid transforms (translation linearly, rotation by slerp);
/// `t` = 0 gives `a`, 1 gives `b`.
pub fn interpolate_transform(a: &Matrix4<f64>, b: &Matrix4<f64>, t: f64) -> Matrix4<f64> {
    use nalgebra::{Rotation3, UnitQuaternion};
    let rot = |m: &Matrix4<f64>| {
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(
            &m.fixed_view::<3, 3>(0, 0).into_owned(),
        ))
    };
    let (qa, qb) = (rot(a), rot(b));
    let q = qa
        .try_slerp(&qb, t, 1e-12)
        .unwrap_or(if t < 0.5 { qa } else { qb });
    let ta = a.fixed_view::<3, 1>(0, 3).into_owned();
    let tb = b.fixed_view::<3, 1>(0, 3).into_owned();
    let mut out = Matrix4::identity();
    out.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(q.to_rotation_matrix().matrix());
    out.fixed_view_mut::<3, 1>(0, 3)
        .copy_from(&(ta + (tb - ta) * t));
    out
}

impl Pose {
    /// The pose a fraction `t` of the way from `self` to `other` (each of odom, map, UTM), for
    /// filling a missing or broken pose between two good ones. Do not interpolate across an
    /// odom re-anchoring (check the [`EgoGate`] first).
    pub fn interpolate(&self, other: &Pose, t: f64) -> Pose {
        Pose {
            odom_camera: interpolate_transform(&self.odom_camera, &other.odom_camera, t),
            map_camera: interpolate_transform(&self.map_camera, &other.map_camera, t),
            utm_camera: interpolate_transform(&self.utm_camera, &other.utm_camera, t),
        }
    }
}

/// A planar pose (x, y, yaw about +z) at height z as a 4×4 transform.
pub fn planar(x: f64, y: f64, z: f64, yaw: f64) -> Matrix4<f64> {
    let (s, c) = yaw.sin_cos();
    Matrix4::new(
        c, -s, 0.0, x, s, c, 0.0, y, 0.0, 0.0, 1.0, z, 0.0, 0.0, 0.0, 1.0,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::calib::{CalibFile, VOD_RADAR_CALIB};
    use crate::dataset::{ObjectLabel, RadarBox};
    use std::f64::consts::FRAC_PI_2;
    use std::path::Path;

    fn calib() -> Calib {
        let f = CalibFile::parse(Path::new("c"), VOD_RADAR_CALIB).unwrap();
        Calib::from_files(&f, None).unwrap()
    }

    fn label(loc: [f64; 3], hwl: [f64; 3], rot_y: f64) -> ObjectLabel {
        ObjectLabel {
            class: "Car".into(),
            moving: Some(true),
            track_id: Some(1),
            occluded: 0,
            alpha: 0.0,
            bbox: [0.0; 4],
            hwl,
            location: loc,
            rot_y,
            score: Some(1.0),
        }
    }

    #[test]
    fn box_geometry_matches_doc() {
        let c = calib();
        // Place a box whose radar bottom-centre is known: map it into the camera first.
        let bottom_radar = Vector3::new(12.0, -1.5, -0.48);
        let loc = transform_point(&c.t_camera_radar, &bottom_radar);
        let l = label([loc.x, loc.y, loc.z], [1.6, 1.8, 4.2], -FRAC_PI_2);
        let b = l.radar_box(&c);
        assert!((b.center - (bottom_radar + Vector3::new(0.0, 0.0, 0.8))).norm() < 1e-9);
        assert!(
            b.heading.abs() < 1e-12,
            "rot_y = −π/2 means heading 0 (length along +x)"
        );
        assert_eq!(b.lwh, [4.2, 1.8, 1.6]);
        assert!((b.rot_y() + FRAC_PI_2).abs() < 1e-12);
        // Length along x: a point 2.0 m ahead of the centre is inside, 2.2 m is not.
        assert!(b.contains_xyz(&(b.center + Vector3::new(2.0, 0.0, 0.0))));
        assert!(!b.contains_xyz(&(b.center + Vector3::new(2.2, 0.0, 0.0))));
        assert!(!b.contains_xyz(&(b.center + Vector3::new(0.0, 1.0, 0.0))));
        // Inclusive on the faces.
        assert!(b.contains_xyz(&(b.center + Vector3::new(2.1, 0.9, 0.8))));
        // rot_y = 0 means heading −π/2: the length runs along radar y.
        let b2 = label([loc.x, loc.y, loc.z], [1.6, 1.8, 4.2], 0.0).radar_box(&c);
        assert!((b2.heading + FRAC_PI_2).abs() < 1e-12);
        assert!(b2.contains_xyz(&(b2.center + Vector3::new(0.0, 2.0, 0.0))));
        assert!(!b2.contains_xyz(&(b2.center + Vector3::new(2.0, 0.0, 0.0))));
        for p in b2.corners() {
            assert!(b2.contains_xyz(&(b2.center + (p - b2.center) * (1.0 - 1e-9))));
            assert!(
                ((p - b2.center).norm()
                    - (4.2f64.powi(2) + 1.8f64.powi(2) + 1.6f64.powi(2)).sqrt() / 2.0)
                    .abs()
                    < 1e-9
            );
        }
        let cs = b.corners();
        assert!((cs[0] - (b.center + Vector3::new(2.1, 0.9, -0.8))).norm() < 1e-9);
        assert!((cs[6] - (b.center + Vector3::new(-2.1, -0.9, 0.8))).norm() < 1e-9);
    }

    #[test]
    fn rot_y_range_is_unwrapped_vod_range() {
        for k in 0..64 {
            let h = -PI + k as f64 * (2.0 * PI / 64.0);
            let b = RadarBox {
                center: Vector3::zeros(),
                lwh: [1.0; 3],
                heading: h,
            };
            let r = b.rot_y();
            assert!(r > -1.5 * PI - 1e-12 && r <= FRAC_PI_2 + 1e-12, "{r}");
            assert!((wrap_angle(-(r + FRAC_PI_2)) - wrap_angle(h)).abs() < 1e-9);
        }
        assert!((wrap_angle(3.0 * PI) + PI).abs() < 1e-12);
    }

    fn pose_at(c: &Calib, x: f64, y: f64, yaw: f64) -> Pose {
        // Radar planar in odom at height 0.48: odom_camera = odom_radar · radar_camera.
        let odom_camera = planar(x, y, 0.48, yaw) * c.t_radar_camera();
        Pose {
            odom_camera,
            map_camera: odom_camera,
            utm_camera: odom_camera,
        }
    }

    #[test]
    fn pose_interpolation() {
        let c = calib();
        let a = pose_at(&c, 10.0, 5.0, 0.3);
        let b = pose_at(&c, 11.0, 5.4, 0.5);
        let m = a.interpolate(&b, 0.5);
        let g = EgoGate::default();
        let s1 = *g
            .ego_motion(Some((&a, &c)), Some((&m, &c)), 1)
            .valid()
            .unwrap();
        let s2 = *g
            .ego_motion(Some((&m, &c)), Some((&b, &c)), 1)
            .valid()
            .unwrap();
        assert!(
            (s1.yaw_rad - 0.1).abs() < 1e-6 && (s2.yaw_rad - 0.1).abs() < 1e-6,
            "{s1:?} {s2:?}"
        );
        assert!(
            (a.interpolate(&b, 0.0).odom_camera - a.odom_camera)
                .abs()
                .max()
                < 1e-6
        );
        assert!(
            (a.interpolate(&b, 1.0).utm_camera - b.utm_camera)
                .abs()
                .max()
                < 1e-6
        );
    }

    #[test]
    fn ego_motion_and_gate() {
        let c = calib();
        let g = EgoGate::default();
        let p0 = pose_at(&c, 10.0, 5.0, 0.3);
        let p1 = pose_at(
            &c,
            10.0 + 0.5 * 0.3f64.cos(),
            5.0 + 0.5 * 0.3f64.sin(),
            0.32,
        );
        let m = g.ego_motion(Some((&p0, &c)), Some((&p1, &c)), 1);
        let s = m.valid().unwrap();
        assert!((s.translation_m - 0.5).abs() < 1e-9);
        assert!((s.yaw_rad - 0.02).abs() < 1e-9);
        // A static world point seen from both frames maps consistently.
        let world = Vector3::new(30.0, 8.0, 0.2);
        let in0 = transform_point(&inverse(&odom_radar(&p0, &c)), &world);
        let in1 = transform_point(&inverse(&odom_radar(&p1, &c)), &world);
        assert!((transform_point(&s.t_curr_prev, &in0) - in1).norm() < 1e-9);
        // Ego moved 0.5 m forward (approximately +x of the current frame).
        let d = s.displacement_in_current();
        assert!((d.norm() - 0.5).abs() < 1e-9 && d.x > 0.49, "{d}");
        // Re-anchoring: an 850 m jump is rejected; 12° yaw is rejected; missing poses are reported.
        let p2 = pose_at(&c, 860.0, 5.0, 0.3);
        assert!(matches!(
            g.ego_motion(Some((&p1, &c)), Some((&p2, &c)), 1),
            EgoMotion::Rejected {
                why: EgoRejection::Translation,
                ..
            }
        ));
        let p3 = pose_at(&c, p1.odom_camera[(0, 3)], 5.0, 0.32 + 12f64.to_radians());
        let p1b = pose_at(&c, p1.odom_camera[(0, 3)], 5.0, 0.32);
        assert!(matches!(
            g.ego_motion(Some((&p1b, &c)), Some((&p3, &c)), 1),
            EgoMotion::Rejected {
                why: EgoRejection::Yaw,
                ..
            }
        ));
        // A gap of 2 frames allows twice the yaw.
        assert!(g
            .ego_motion(Some((&p1b, &c)), Some((&p3, &c)), 2)
            .valid()
            .is_some());
        assert_eq!(
            g.ego_motion(None, Some((&p1, &c)), 1),
            EgoMotion::Missing(EgoMissing::PreviousPose)
        );
        assert_eq!(
            g.ego_motion(Some((&p1, &c)), None, 1),
            EgoMotion::Missing(EgoMissing::CurrentPose)
        );
    }

    proptest::proptest! {
        #[test]
        fn label_box_round_trip_and_containment(
            x in 2.0f64..60.0, y in -30.0f64..30.0, heading in -3.2f64..3.2,
            l in 0.4f64..9.0, w in 0.4f64..3.0, h in 0.5f64..4.0,
            u in -0.49f64..0.49, v in -0.49f64..0.49, t in -0.49f64..0.49,
        ) {
            let c = calib();
            let b = RadarBox { center: Vector3::new(x, y, h / 2.0 - 0.48), lwh: [l, w, h], heading };
            // Box → label → box.
            let bottom = b.center - Vector3::new(0.0, 0.0, h / 2.0);
            let loc = transform_point(&c.t_camera_radar, &bottom);
            let back = label([loc.x, loc.y, loc.z], [h, w, l], b.rot_y()).radar_box(&c);
            proptest::prop_assert!((back.center - b.center).norm() < 1e-6);
            proptest::prop_assert!(wrap_angle(back.heading - b.heading).abs() < 1e-9);
            // Points strictly inside in box coordinates are inside; just outside are not.
            let inside = b.to_radar(&Vector3::new(u * l, v * w, t * h));
            proptest::prop_assert!(b.contains_xyz(&inside));
            let outside = b.to_radar(&Vector3::new(0.5 * l + 0.01, v * w, t * h));
            proptest::prop_assert!(!b.contains_xyz(&outside));
            proptest::prop_assert!((b.to_local(&inside) - Vector3::new(u * l, v * w, t * h)).norm() < 1e-9);
        }
    }
}
