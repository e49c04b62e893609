//! `vod2mcap`'s `/labels/boxes` through the one box geometry: each cube's orientation is the
//! rotation of the box's whole transform (a rule that tilts the box tilts the cube).

use std::f64::consts::FRAC_PI_2;

use nalgebra::{Matrix3, Matrix4, UnitQuaternion, Vector3};
use ratrack::dataset::{label_box, BoxRule, Calib, ObjectLabel};

/// Camera on the radar axes; the LiDAR rolled by `roll` about radar x.
fn rolled_calib(roll: f64) -> Calib {
    let camera_from_radar = Matrix3::new(0.0, -1.0, 0.0, 0.0, 0.0, -1.0, 1.0, 0.0, 0.0);
    let (s, c) = roll.sin_cos();
    let rx = Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c);
    let h = |r: Matrix3<f64>| {
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
        m
    };
    Calib {
        p2: [[0.0; 4]; 3],
        t_camera_radar: h(camera_from_radar),
        t_camera_lidar: Some(h(camera_from_radar * rx)),
    }
}

#[test]
fn cubes_take_the_whole_rotation() {
    let c = rolled_calib(3f64.to_radians());
    let label = ObjectLabel {
        class: "Car".into(),
        moving: Some(true),
        track_id: Some(1),
        occluded: 0,
        alpha: 0.0,
        bbox: [0.0; 4],
        hwl: [1.5, 1.8, 4.2],
        // Radar (10, 0, 0) in the camera frame.
        location: [0.0, 0.0, 10.0],
        rot_y: -FRAC_PI_2 + 0.4,
        score: Some(1.0),
    };
    for rule in BoxRule::ALL {
        let b = label_box(&label, &c, rule).unwrap();
        let su = ratrack::log::records::scene_update(std::slice::from_ref(&label), &[b], 0);
        let pose = su.entities[0].cubes[0].pose.unwrap();
        let q = pose.orientation.unwrap();
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q.w, q.x, q.y, q.z));
        // The cube's axes are the box's axes, its position the box's centre.
        assert!(
            (q.to_rotation_matrix().matrix() - b.axes).abs().max() < 1e-6,
            "{rule}"
        );
        let p = pose.position.unwrap();
        assert!(
            (Vector3::new(p.x, p.y, p.z) - b.center).norm() < 1e-12,
            "{rule}"
        );
        let (axis, angle) = q.axis_angle().unwrap();
        assert_eq!(
            axis.z.abs() < 0.999,
            rule != BoxRule::Standard,
            "{rule}: axis {axis:?} angle {angle}"
        );
        if rule == BoxRule::Standard {
            // Upright: a rotation about z by the heading, as before.
            let old =
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -(label.rot_y + FRAC_PI_2));
            assert!(q.angle_to(&old) < 1e-7, "{}", q.angle_to(&old));
        }
    }
}
