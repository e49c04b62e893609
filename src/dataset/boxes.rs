//! One box geometry for every stage: a KITTI label becomes an oriented box in the radar frame
//! under one of three named rules, and one inclusive point-in-box test decides membership.
//! The evaluator's GT, the training GT, `vod-synth`'s checks and `vod2mcap`'s `/labels/boxes`
//! all go through [`label_box`]. [`RadarBox`] is the `standard` rule's box in its compact
//! upright form (centre, size, heading), which the log records and the viewers carry;
//! [`OrientedBox::upright`] turns it into the general box with the same point test.
//!
//! The rules (shared docs: vod-format.md §3–4, ratrack-model.md §3.4):
//!
//! | rule | centre | axes | extrinsics |
//! |---|---|---|---|
//! | [`BoxRule::Standard`] | `T_radar_camera·loc + (0, 0, h/2)` | upright along radar z, heading −(rot_y + π/2) | as parsed (f64) |
//! | [`BoxRule::Devkit`] | `T_radar_lidar·(inv(T_camera_lidar)·loc + (0, 0, h/2))` | `R_radar_lidar·Rz(−(rot_y + π/2))` | float32, widened |
//! | [`BoxRule::Ratrack2024`] | `T_radar_camera·loc` (not lifted) | `R_radar_lidar·Rz(−(rot_y + π/2))` | float32, widened |
//!
//! * `standard` is what VoD's raw annotation exports say: boxes are upright in the radar frame
//!   and the KITTI location is the bottom centre (vod-format.md §3, last bullet).
//! * `devkit` is the box of the VoD devkit's `get_transformed_3d_label_corners(labels,
//!   t_radar_lidar, t_camera_lidar)`: built in the LiDAR frame (bottom centre
//!   `inv(t_camera_lidar)·loc`, z from 0 to h, yaw about LiDAR z) and mapped into the radar
//!   frame, so it tilts with the LiDAR's roll and pitch relative to the radar (about 0.5° on
//!   VoD's calibration). The devkit has no point-in-box test; this one is the same as for the
//!   other rules.
//! * `ratrack2024` is RaTrack's Open3D `OrientedBoundingBox` (`get_bbx_param`): the label
//!   location is used as the box *centre* (the box sits h/2 too low) and the rotation is
//!   `T_radar_lidar[:3,:3]·Rz(−(ry + π/2))`, so it tilts like `devkit`.
//!
//! The devkit's `FrameTransformMatrix` (which RaTrack bundles) parses calibration lines with
//! `dtype=np.float32` and widens them to float64 when it appends `[0 0 0 1]`; `devkit` and
//! `ratrack2024` therefore round every extrinsic value to f32 first. `np.array(str, float32)`
//! parses the text as a double and then rounds, which is exactly `(v as f32) as f64` on our
//! f64 parse. The matrices are then inverted and multiplied in f64, as numpy does.
//!
//! The test is Open3D's `GetPointIndicesWithinBoundingBox`: with `a_i` the i-th column of the
//! rotation (not re-orthonormalised), a point is inside when `|(p − c)·a_i| ≤ extent_i / 2` for
//! all three axes (inclusive), the dot product summed left to right.

use std::f64::consts::{FRAC_PI_2, PI};

use nalgebra::{Matrix3, Matrix4, Rotation3, UnitQuaternion, Vector3, Vector4};
use serde::{Deserialize, Serialize};

use super::calib::inverse;
use super::geometry::{transform_point, wrap_angle};
use super::{Calib, ObjectLabel, RadarPoint};

/// How a KITTI label becomes a radar-frame box (see the [module docs](self)).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum BoxRule {
    /// Upright along radar z, location lifted by h/2 (VoD's annotation convention).
    #[default]
    Standard,
    /// The VoD devkit's corners: upright along LiDAR z, bottom centre from the LiDAR calib.
    Devkit,
    /// RaTrack's box (ICRA 2024 code): not lifted, tilted with `T_radar_lidar`.
    Ratrack2024,
}

impl BoxRule {
    pub const ALL: [BoxRule; 3] = [BoxRule::Standard, BoxRule::Devkit, BoxRule::Ratrack2024];

    pub fn name(self) -> &'static str {
        match self {
            BoxRule::Standard => "standard",
            BoxRule::Devkit => "devkit",
            BoxRule::Ratrack2024 => "ratrack2024",
        }
    }

    /// Whether the rule needs the LiDAR calibration (`T_camera_lidar`).
    pub fn needs_lidar_calib(self) -> bool {
        self != BoxRule::Standard
    }
}

impl std::fmt::Display for BoxRule {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for BoxRule {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        BoxRule::ALL
            .into_iter()
            .find(|r| r.name() == s)
            .ok_or_else(|| {
                format!("unknown box rule '{s}' (expected standard, devkit or ratrack2024)")
            })
    }
}

/// Why a label has no box under a rule.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BoxError {
    #[error("box rule '{0}' needs the LiDAR calibration (lidar/training/calib, T_camera_lidar), which this frame lacks")]
    NoLidarCalib(BoxRule),
}

/// A box in the radar frame: centre, axes and extent (Open3D's `OrientedBoundingBox`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrientedBox {
    /// Geometric centre.
    pub center: Vector3<f64>,
    /// Columns: the box's length, width and height directions in the radar frame. Kept as
    /// computed (a product of float32-rounded extrinsics is orthonormal only to ~1e-7),
    /// because the point test uses them as they are.
    pub axes: Matrix3<f64>,
    /// Length, width, height (extent along the three axes).
    pub lwh: [f64; 3],
}

/// An upright 3D box in the radar frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RadarBox {
    /// Geometric centre.
    pub center: Vector3<f64>,
    /// Length (along heading), width, height.
    pub lwh: [f64; 3],
    /// Counter-clockwise about +z from +x.
    pub heading: f64,
}

impl ObjectLabel {
    /// The label's box in the radar frame: centre = T_radar_camera·location + (0, 0, h/2)
    /// (the KITTI location is the bottom centre; boxes are upright along radar z), heading =
    /// −(rot_y + π/2) wrapped to [−π, π).
    pub fn radar_box(&self, calib: &Calib) -> RadarBox {
        let loc = Vector3::new(self.location[0], self.location[1], self.location[2]);
        let bottom = transform_point(&calib.t_radar_camera(), &loc);
        let [h, w, l] = self.hwl;
        RadarBox {
            center: bottom + Vector3::new(0.0, 0.0, h / 2.0),
            lwh: [l, w, h],
            heading: wrap_angle(-(self.rot_y + FRAC_PI_2)),
        }
    }
}

impl RadarBox {
    /// rot_y of a KITTI label with this box's heading (inverse of [`ObjectLabel::radar_box`]),
    /// in VoD's unwrapped range (−3π/2, π/2].
    pub fn rot_y(&self) -> f64 {
        let r = -wrap_angle(self.heading) - FRAC_PI_2;
        if r <= -1.5 * PI {
            r + 2.0 * PI
        } else {
            r
        }
    }

    /// `p` in box coordinates (x along the length, y along the width, z up, origin at the centre).
    pub fn to_local(&self, p: &Vector3<f64>) -> Vector3<f64> {
        let d = p - self.center;
        let (s, c) = self.heading.sin_cos();
        Vector3::new(c * d.x + s * d.y, -s * d.x + c * d.y, d.z)
    }

    /// Box coordinates back to the radar frame.
    pub fn to_radar(&self, local: &Vector3<f64>) -> Vector3<f64> {
        let (s, c) = self.heading.sin_cos();
        self.center
            + Vector3::new(
                c * local.x - s * local.y,
                s * local.x + c * local.y,
                local.z,
            )
    }

    /// Inclusive point-in-box test in the radar frame.
    pub fn contains_xyz(&self, p: &Vector3<f64>) -> bool {
        let d = self.to_local(p);
        d.x.abs() <= self.lwh[0] / 2.0
            && d.y.abs() <= self.lwh[1] / 2.0
            && d.z.abs() <= self.lwh[2] / 2.0
    }

    /// Inclusive point-in-box test for a radar point.
    pub fn contains(&self, p: &RadarPoint) -> bool {
        self.contains_xyz(&Vector3::new(
            f64::from(p.x),
            f64::from(p.y),
            f64::from(p.z),
        ))
    }

    /// The 8 corners: bottom face first (front-left, rear-left, rear-right, front-right seen from
    /// above with x = front, y = left), then the top face in the same order.
    pub fn corners(&self) -> [Vector3<f64>; 8] {
        let [l, w, h] = self.lwh;
        let xy = [
            (l / 2.0, w / 2.0),
            (-l / 2.0, w / 2.0),
            (-l / 2.0, -w / 2.0),
            (l / 2.0, -w / 2.0),
        ];
        let mut out = [Vector3::zeros(); 8];
        for (k, z) in [-h / 2.0, h / 2.0].into_iter().enumerate() {
            for (i, (x, y)) in xy.iter().enumerate() {
                out[4 * k + i] = self.to_radar(&Vector3::new(*x, *y, z));
            }
        }
        out
    }
}

/// Rotation by `a` about +z.
fn rot_z(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

/// `m` with every value rounded to f32 and widened back (the devkit's float32 calib parse).
pub fn widened_f32(m: &Matrix4<f64>) -> Matrix4<f64> {
    m.map(|v| v as f32 as f64)
}

fn apply(t: &Matrix4<f64>, p: &Vector3<f64>) -> Vector3<f64> {
    let h = t * Vector4::new(p.x, p.y, p.z, 1.0);
    Vector3::new(h.x, h.y, h.z)
}

impl OrientedBox {
    /// An upright box (heading about +z), with the same axes as [`RadarBox::to_local`] uses,
    /// so that [`OrientedBox::contains_xyz`] gives bit-for-bit the same answers as
    /// [`RadarBox::contains_xyz`].
    pub fn upright(b: &RadarBox) -> Self {
        Self {
            center: b.center,
            axes: rot_z(b.heading),
            lwh: b.lwh,
        }
    }

    /// `p` in box coordinates: `((p − c)·a_0, (p − c)·a_1, (p − c)·a_2)`.
    pub fn to_local(&self, p: &Vector3<f64>) -> Vector3<f64> {
        let d = p - self.center;
        let dot = |i: usize| {
            let a = self.axes.column(i);
            // Left to right, as Eigen's dot product of two 3-vectors.
            d.x * a[0] + d.y * a[1] + d.z * a[2]
        };
        Vector3::new(dot(0), dot(1), dot(2))
    }

    /// Box coordinates back to the radar frame.
    pub fn to_radar(&self, local: &Vector3<f64>) -> Vector3<f64> {
        self.center + self.axes * local
    }

    /// Open3D's inclusive test: `|(p − c)·a_i| ≤ extent_i / 2` on all three axes.
    pub fn contains_xyz(&self, p: &Vector3<f64>) -> bool {
        let d = self.to_local(p);
        d.x.abs() <= self.lwh[0] / 2.0
            && d.y.abs() <= self.lwh[1] / 2.0
            && d.z.abs() <= self.lwh[2] / 2.0
    }

    /// The test for an `f32` point (widened to f64 first, as Open3D's `Vector3dVector`).
    pub fn contains_f32(&self, p: [f32; 3]) -> bool {
        self.contains_xyz(&Vector3::new(
            f64::from(p[0]),
            f64::from(p[1]),
            f64::from(p[2]),
        ))
    }

    /// The test for a radar point.
    pub fn contains(&self, p: &RadarPoint) -> bool {
        self.contains_f32([p.x, p.y, p.z])
    }

    /// Indices of the points inside, ascending (Open3D's order).
    pub fn points_inside(&self, points: &[[f32; 3]]) -> Vec<u32> {
        (0..points.len() as u32)
            .filter(|&i| self.contains_f32(points[i as usize]))
            .collect()
    }

    /// The rotation nearest to the axes, as a unit quaternion (for a cube's orientation).
    pub fn orientation(&self) -> UnitQuaternion<f64> {
        let r = Rotation3::from_matrix_eps(&self.axes, 1e-12, 100, Rotation3::identity());
        UnitQuaternion::from_rotation_matrix(&r)
    }

    /// Heading of the length axis in the radar x–y plane (counter-clockwise from +x).
    pub fn heading(&self) -> f64 {
        self.axes[(1, 0)].atan2(self.axes[(0, 0)])
    }

    /// The 8 corners, in the same order as [`RadarBox::corners`]: bottom face first
    /// (front-left, rear-left, rear-right, front-right), then the top face.
    pub fn corners(&self) -> [Vector3<f64>; 8] {
        let [l, w, h] = self.lwh;
        let xy = [
            (l / 2.0, w / 2.0),
            (-l / 2.0, w / 2.0),
            (-l / 2.0, -w / 2.0),
            (l / 2.0, -w / 2.0),
        ];
        let mut out = [Vector3::zeros(); 8];
        for (k, z) in [-h / 2.0, h / 2.0].into_iter().enumerate() {
            for (i, (x, y)) in xy.iter().enumerate() {
                out[4 * k + i] = self.to_radar(&Vector3::new(*x, *y, z));
            }
        }
        out
    }
}

/// The label's box in the radar frame under `rule` (see the [module docs](self)).
pub fn label_box(
    label: &ObjectLabel,
    calib: &Calib,
    rule: BoxRule,
) -> Result<OrientedBox, BoxError> {
    let loc = Vector3::new(label.location[0], label.location[1], label.location[2]);
    let [h, w, l] = label.hwl;
    match rule {
        // Exactly the box every other stage has always used (ObjectLabel::radar_box).
        BoxRule::Standard => Ok(OrientedBox::upright(&label.radar_box(calib))),
        BoxRule::Devkit | BoxRule::Ratrack2024 => {
            let t_camera_lidar =
                widened_f32(&calib.t_camera_lidar.ok_or(BoxError::NoLidarCalib(rule))?);
            let t_camera_radar = widened_f32(&calib.t_camera_radar);
            let t_radar_camera = inverse(&t_camera_radar);
            // The devkit's t_radar_lidar = t_radar_camera · t_camera_lidar.
            let t_radar_lidar = t_radar_camera * t_camera_lidar;
            let r_radar_lidar: Matrix3<f64> = t_radar_lidar.fixed_view::<3, 3>(0, 0).into_owned();
            let axes = r_radar_lidar * rot_z(-(label.rot_y + FRAC_PI_2));
            let center = if rule == BoxRule::Devkit {
                // get_transformed_3d_label_corners: bottom centre in the LiDAR frame, the box
                // from 0 to h along LiDAR z, then every point mapped by t_radar_lidar.
                let bottom_lidar = apply(&inverse(&t_camera_lidar), &loc);
                apply(
                    &t_radar_lidar,
                    &(bottom_lidar + Vector3::new(0.0, 0.0, h / 2.0)),
                )
            } else {
                // get_bbx_param: the label location itself is the centre (not lifted).
                apply(&t_radar_camera, &loc)
            };
            Ok(OrientedBox {
                center,
                axes,
                lwh: [l, w, h],
            })
        }
    }
}

/// The boxes of a frame's labels under `rule`, in label order.
pub fn label_boxes(
    labels: &[ObjectLabel],
    calib: &Calib,
    rule: BoxRule,
) -> Result<Vec<OrientedBox>, BoxError> {
    labels.iter().map(|l| label_box(l, calib, rule)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::calib::{CalibFile, VOD_RADAR_CALIB};
    use crate::dataset::geometry::transform_point;
    use std::path::Path;

    /// radar (x forward, y left, z up) → camera (x right, y down, z forward).
    fn camera_from_radar() -> Matrix3<f64> {
        Matrix3::new(0.0, -1.0, 0.0, 0.0, 0.0, -1.0, 1.0, 0.0, 0.0)
    }

    fn rot_x(a: f64) -> Matrix3<f64> {
        let (s, c) = a.sin_cos();
        Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
    }

    fn homogeneous(r: Matrix3<f64>, t: Vector3<f64>) -> Matrix4<f64> {
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&t);
        m
    }

    /// A hand-built rig: the camera exactly on the radar axes, the LiDAR rolled by `roll`
    /// about radar x (so T_radar_lidar = Rx(roll)).
    fn rolled_calib(roll: f64) -> Calib {
        let t_camera_radar = homogeneous(camera_from_radar(), Vector3::zeros());
        let t_camera_lidar = homogeneous(camera_from_radar() * rot_x(roll), Vector3::zeros());
        Calib {
            p2: [[0.0; 4]; 3],
            t_camera_radar,
            t_camera_lidar: Some(t_camera_lidar),
        }
    }

    /// A 4 × 2 × 2 m box whose radar-frame bottom centre is (10, 0, 0), length along radar x.
    fn label_at_10m(calib: &Calib) -> ObjectLabel {
        let loc = transform_point(&calib.t_camera_radar, &Vector3::new(10.0, 0.0, 0.0));
        ObjectLabel {
            class: "Car".into(),
            moving: Some(true),
            track_id: Some(1),
            occluded: 0,
            alpha: 0.0,
            bbox: [0.0; 4],
            hwl: [2.0, 2.0, 4.0],
            location: [loc.x, loc.y, loc.z],
            rot_y: -FRAC_PI_2,
            score: Some(1.0),
        }
    }

    fn inside(calib: &Calib, label: &ObjectLabel, p: [f64; 3]) -> [bool; 3] {
        BoxRule::ALL.map(|r| {
            label_box(label, calib, r)
                .unwrap()
                .contains_xyz(&Vector3::from(p))
        })
    }

    #[test]
    fn three_rules_differ_on_known_points_with_3_degrees_of_roll() {
        let c = rolled_calib(3f64.to_radians());
        let l = label_at_10m(&c);
        // [standard, devkit, ratrack2024]. Worked by hand with sin 3° = 0.0523, cos 3° = 0.9986;
        // every point is at least 1.5 cm from the faces that decide it.
        // Below the ground, under the centre: only the unlifted box holds it.
        assert_eq!(inside(&c, &l, [10.0, 0.0, -0.5]), [false, false, true]);
        // Near the top left edge: the tilted devkit box leans away from it (local y 1.07).
        assert_eq!(inside(&c, &l, [10.0, 0.97, 1.97]), [true, false, false]);
        // Near the top right edge, lower: inside both lifted boxes, above the unlifted one.
        assert_eq!(inside(&c, &l, [10.0, -0.97, 1.9]), [true, true, false]);
        // Just below the ground at the right: the tilted bottom faces reach it (local z −0.98).
        assert_eq!(inside(&c, &l, [10.0, -0.9, -0.03]), [false, true, true]);
        // The centre of the standard box is in all three; a point beyond the length in none.
        assert_eq!(inside(&c, &l, [10.0, 0.0, 0.6]), [true, true, true]);
        assert_eq!(inside(&c, &l, [12.1, 0.0, 0.5]), [false, false, false]);

        let s = label_box(&l, &c, BoxRule::Standard).unwrap();
        let d = label_box(&l, &c, BoxRule::Devkit).unwrap();
        let r = label_box(&l, &c, BoxRule::Ratrack2024).unwrap();
        assert!((s.center - Vector3::new(10.0, 0.0, 1.0)).norm() < 1e-12);
        assert!((r.center - Vector3::new(10.0, 0.0, 0.0)).norm() < 1e-6);
        let (sn, cs) = 3f64.to_radians().sin_cos();
        assert!(
            (d.center - Vector3::new(10.0, -sn, cs)).norm() < 1e-6,
            "{}",
            d.center
        );
        // Orientation: the devkit and ratrack2024 cubes are rolled by 3° about x.
        for b in [d, r] {
            let (axis, angle) = b.orientation().axis_angle().unwrap();
            assert!(
                (angle - 3f64.to_radians()).abs() < 1e-6 && (axis.x - 1.0).abs() < 1e-6,
                "{axis:?} {angle}"
            );
        }
        assert!(s.orientation().angle().abs() < 1e-12);
        // Without a LiDAR calib only `standard` has a box.
        let no_lidar = Calib {
            t_camera_lidar: None,
            ..c
        };
        assert!(label_box(&l, &no_lidar, BoxRule::Standard).is_ok());
        assert_eq!(
            label_box(&l, &no_lidar, BoxRule::Devkit),
            Err(BoxError::NoLidarCalib(BoxRule::Devkit))
        );
        assert!(label_box(&l, &no_lidar, BoxRule::Ratrack2024)
            .unwrap_err()
            .to_string()
            .contains("lidar/training/calib"));
    }

    #[test]
    fn heading_and_roll_compose() {
        // rot_y = 0 means heading −π/2: the length runs along −y/+y, then the roll applies.
        let c = rolled_calib(4f64.to_radians());
        let mut l = label_at_10m(&c);
        l.rot_y = 0.0;
        let r = label_box(&l, &c, BoxRule::Ratrack2024).unwrap();
        assert!((r.heading() + FRAC_PI_2).abs() < 1e-6, "{}", r.heading());
        // 1.9 m along the length (radar −y, tilted by the roll) is inside; 2.1 m is not.
        let along = r.axes.column(0).into_owned();
        assert!(r.contains_xyz(&(r.center + along * 1.9)));
        assert!(!r.contains_xyz(&(r.center + along * 2.1)));
        let s = label_box(&l, &c, BoxRule::Standard).unwrap();
        assert!((s.heading() + FRAC_PI_2).abs() < 1e-12);
    }

    fn vod_calib() -> Calib {
        let r = CalibFile::parse(Path::new("radar"), VOD_RADAR_CALIB).unwrap();
        let l = CalibFile::parse(
            Path::new("lidar"),
            &crate::dataset::calib::vod_lidar_calib_text(),
        )
        .unwrap();
        Calib::from_files(&r, Some(&l)).unwrap()
    }

    #[test]
    fn devkit_is_about_half_a_degree_from_standard_on_vod_calibration() {
        let c = vod_calib();
        let loc = transform_point(&c.t_camera_radar, &Vector3::new(15.0, 2.0, -0.9));
        let mut l = label_at_10m(&c);
        l.location = [loc.x, loc.y, loc.z];
        let s = label_box(&l, &c, BoxRule::Standard).unwrap();
        let d = label_box(&l, &c, BoxRule::Devkit).unwrap();
        let tilt = s
            .axes
            .column(2)
            .dot(&d.axes.column(2))
            .clamp(-1.0, 1.0)
            .acos()
            .to_degrees();
        assert!((0.2..1.0).contains(&tilt), "tilt {tilt}°");
        // Same bottom-centre point, the same lift along (nearly) the same axis.
        assert!(
            (s.center - d.center).norm() < 0.02,
            "{} vs {}",
            s.center,
            d.center
        );
        let r = label_box(&l, &c, BoxRule::Ratrack2024).unwrap();
        assert!((r.center - (s.center - Vector3::new(0.0, 0.0, 1.0))).norm() < 1e-5);
    }

    #[test]
    fn ratrack2024_uses_float32_extrinsics() {
        let c = vod_calib();
        let mut l = label_at_10m(&c);
        let loc = transform_point(&c.t_camera_radar, &Vector3::new(12.0, -1.0, -0.5));
        l.location = [loc.x, loc.y, loc.z];
        let r = label_box(&l, &c, BoxRule::Ratrack2024).unwrap();
        // The same box from the f64 extrinsics.
        let t_rc = inverse(&c.t_camera_radar);
        let r64 = OrientedBox {
            center: apply(&t_rc, &loc),
            axes: (t_rc * c.t_camera_lidar.unwrap())
                .fixed_view::<3, 3>(0, 0)
                .into_owned()
                * rot_z(-(l.rot_y + FRAC_PI_2)),
            lwh: r.lwh,
        };
        assert_ne!(
            r.center, r64.center,
            "float32 rounding must move the centre"
        );
        assert!((r.center - r64.center).norm() < 1e-5);
        // A point on r's length axis midway between the two front faces (r's at local x = 2,
        // r64's where its local x is 2): inside one box, outside the other.
        let a0 = r.axes.column(0).into_owned();
        let a0_64 = r64.axes.column(0).into_owned();
        let t_r = 2.0 / a0.norm_squared();
        let t_64 = (2.0 - (r.center - r64.center).dot(&a0_64)) / a0.dot(&a0_64);
        assert!(
            (t_r - t_64).abs() > 1e-9 && (t_r - t_64).abs() < 1e-5,
            "{t_r} {t_64}"
        );
        let mid = r.center + a0 * ((t_r + t_64) / 2.0);
        assert_ne!(
            r.contains_xyz(&mid),
            r64.contains_xyz(&mid),
            "{} {}",
            r.to_local(&mid).x,
            r64.to_local(&mid).x
        );
    }

    #[test]
    fn corners_and_points_inside() {
        let c = rolled_calib(2f64.to_radians());
        let l = label_at_10m(&c);
        for rule in BoxRule::ALL {
            let b = label_box(&l, &c, rule).unwrap();
            for p in b.corners() {
                // (1 − 1e-5: float32 extrinsics leave the axes orthonormal only to ~1e-7.)
                assert!(
                    b.contains_xyz(&(b.center + (p - b.center) * (1.0 - 1e-5))),
                    "{rule}"
                );
                assert!(
                    !b.contains_xyz(&(b.center + (p - b.center) * 1.01)),
                    "{rule}"
                );
            }
        }
        let b = label_box(&l, &c, BoxRule::Standard).unwrap();
        let pts = [[10.0f32, 0.0, 0.5], [20.0, 0.0, 0.5], [9.0, 0.5, 1.5]];
        assert_eq!(b.points_inside(&pts), vec![0, 2]);
        assert_eq!("devkit".parse::<BoxRule>(), Ok(BoxRule::Devkit));
        assert!("upright".parse::<BoxRule>().is_err());
    }

    proptest::proptest! {
        /// `standard` through this module answers exactly as the upright RadarBox test.
        #[test]
        fn standard_matches_radar_box_bit_for_bit(
            x in 2.0f64..60.0, y in -30.0f64..30.0, heading in -3.2f64..3.2,
            l in 0.4f64..9.0, w in 0.4f64..3.0, h in 0.5f64..4.0,
            px in -5.0f64..5.0, py in -5.0f64..5.0, pz in -3.0f64..3.0,
        ) {
            let rb = RadarBox { center: Vector3::new(x, y, 0.3), lwh: [l, w, h], heading };
            let ob = OrientedBox::upright(&rb);
            let p = rb.center + Vector3::new(px, py, pz);
            proptest::prop_assert_eq!(rb.contains_xyz(&p), ob.contains_xyz(&p));
            // On the faces too.
            let face = rb.to_radar(&Vector3::new(l / 2.0, py.clamp(-w / 2.0, w / 2.0), 0.0));
            proptest::prop_assert_eq!(rb.contains_xyz(&face), ob.contains_xyz(&face));
            proptest::prop_assert_eq!(rb.to_local(&p), ob.to_local(&p));
        }
    }
}
