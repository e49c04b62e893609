//! Ground-truth objects from labelled boxes: the radar points inside each moving object's box.
//!
//! Inputs per frame: the radar points and the frame's boxes in the radar frame (class, moving
//! flag from `label_2`, id from `label_2_tracking`, and the box the chosen [`BoxRule`] gives,
//! [`crate::dataset::boxes`]). Rules of the standard builder:
//!
//! * only moving objects (`moving == true`) are GT objects;
//! * point-in-box is inclusive, as Open3D's: |(p − c)·axis_i| ≤ extent_i / 2;
//! * `rider` boxes are merged into the vehicle they ride ([`RiderRule::NearestRideable`]); the
//!   rider entry disappears and its points join the partner object (under the partner's id);
//! * objects with no point are not emitted (the validity threshold is the evaluator's job).
//!
//! `ratrack2024` builds its GT with the original's rules instead ([`RiderRule::Ratrack2024`],
//! [`super::ratrack2024::frame_gt_objects`]).

use super::ratrack2024::PointMatching;
use super::{EvalConfig, GtObject, Protocol};
use crate::dataset::{BoxRule, OrientedBox};

/// A labelled box in the radar frame.
#[derive(Debug, Clone, PartialEq)]
pub struct LabeledBox {
    pub class: String,
    pub moving: bool,
    pub track_id: i64,
    /// The box under the chosen [`BoxRule`].
    pub geometry: OrientedBox,
}

/// How `rider` boxes find the vehicle they ride.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RiderRule {
    /// VoD semantics (#25): `Cyclist` is a ridden bicycle whose box includes the rider, and
    /// `rider` is the human on it. A rider joins the moving ridden-vehicle box (`Cyclist`,
    /// `bicycle`, `motor`, `moped_scooter`, `ride_other`, `ride_uncertain`) whose centre is
    /// nearest in bird's-eye view, if it is within [`RIDER_MAX_DIST`]; otherwise it stays an
    /// object of its own.
    NearestRideable,
    /// The deleted RaTrack evaluator's rule, exactly (ratrack-model.md §5.2; see
    /// [`super::ratrack2024`]).
    Ratrack2024,
}

/// Largest BEV centre distance between a rider and the vehicle it rides (m).
pub const RIDER_MAX_DIST: f64 = 2.0;

const RIDEABLE: [&str; 6] = [
    "Cyclist",
    "bicycle",
    "motor",
    "moped_scooter",
    "ride_other",
    "ride_uncertain",
];

/// Options of the GT builder.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GtBuildOptions {
    pub box_rule: BoxRule,
    pub rider_rule: RiderRule,
    /// The original's size test (`omit_p`), used by [`RiderRule::Ratrack2024`] only: the
    /// evaluator's `--min-points` (the standard builder leaves validity to the engine).
    pub min_points: usize,
    /// How the evaluator counts common points; with [`PointMatching::CoordinatePairs`] the
    /// readers map point indices to canonical ones.
    pub point_matching: PointMatching,
}

impl GtBuildOptions {
    pub fn standard() -> Self {
        Self::for_config(&EvalConfig::standard())
    }
    pub fn ratrack2024() -> Self {
        Self::for_config(&EvalConfig::ratrack2024())
    }
    /// The options an evaluation config implies: its box rule, its protocol's rider rule, its
    /// validity threshold and its point matching.
    pub fn for_config(cfg: &EvalConfig) -> Self {
        Self {
            box_rule: cfg.gt_box,
            rider_rule: match cfg.protocol {
                Protocol::Standard => RiderRule::NearestRideable,
                Protocol::Ratrack2024 => RiderRule::Ratrack2024,
            },
            min_points: cfg.min_points,
            point_matching: cfg.point_matching,
        }
    }
}

/// GT objects of one frame, in label order ([`RiderRule::NearestRideable`]; for
/// [`RiderRule::Ratrack2024`] use [`super::ratrack2024::frame_gt_objects`], which also reports
/// riders the original would crash on).
pub fn frame_gt_objects(
    points: &[[f32; 3]],
    boxes: &[LabeledBox],
    opts: GtBuildOptions,
) -> Vec<GtObject> {
    if opts.rider_rule == RiderRule::Ratrack2024 {
        return super::ratrack2024::frame_gt_objects(points, boxes, opts.min_points).objects;
    }
    // Points of every moving box (indices follow `boxes`; non-moving boxes stay empty).
    let mut pts: Vec<Vec<u32>> = boxes
        .iter()
        .map(|b| {
            if !b.moving {
                return Vec::new();
            }
            b.geometry.points_inside(points)
        })
        .collect();
    let mut alive: Vec<bool> = boxes.iter().map(|b| b.moving).collect();
    for r in 0..boxes.len() {
        if !alive[r] || boxes[r].class != "rider" {
            continue;
        }
        let partner = match opts.rider_rule {
            RiderRule::NearestRideable => {
                let rc = boxes[r].geometry.center;
                boxes
                    .iter()
                    .enumerate()
                    .filter(|(i, b)| *i != r && alive[*i] && RIDEABLE.contains(&b.class.as_str()))
                    .map(|(i, b)| {
                        let c = b.geometry.center;
                        (i, ((c[0] - rc[0]).powi(2) + (c[1] - rc[1]).powi(2)).sqrt())
                    })
                    .filter(|&(_, d)| d <= RIDER_MAX_DIST)
                    .min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)))
                    .map(|(i, _)| i)
            }
            // Handled above.
            RiderRule::Ratrack2024 => None,
        };
        let Some(pi) = partner else { continue };
        let rider_pts = std::mem::take(&mut pts[r]);
        alive[r] = false;
        if alive[pi] {
            let merged = &mut pts[pi];
            merged.extend_from_slice(&rider_pts);
            merged.sort_unstable();
            merged.dedup();
        }
    }
    boxes
        .iter()
        .zip(pts)
        .zip(alive)
        .filter(|((_, p), a)| *a && !p.is_empty())
        .map(|((b, p), _)| GtObject {
            id: b.track_id,
            points: p,
            class: Some(b.class.clone()),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::RadarBox;
    use nalgebra::Vector3;

    /// An upright box with bottom centre `c` (the standard rule's geometry).
    fn b(class: &str, moving: bool, id: i64, c: [f64; 3], lwh: [f64; 3]) -> LabeledBox {
        let rb = RadarBox {
            center: Vector3::new(c[0], c[1], c[2] + lwh[2] / 2.0),
            lwh,
            heading: 0.0,
        };
        LabeledBox {
            class: class.into(),
            moving,
            track_id: id,
            geometry: OrientedBox::upright(&rb),
        }
    }

    #[test]
    fn moving_flag() {
        let pts = [[0.0, 0.0, 0.5], [0.0, 0.0, -0.5], [5.0, 0.0, 0.5]];
        let boxes = [
            b("Car", true, 1, [0.0, 0.0, 0.0], [2.0, 2.0, 1.2]),
            b("Car", false, 2, [5.0, 0.0, 0.0], [2.0, 2.0, 1.2]),
        ];
        let objs = frame_gt_objects(&pts, &boxes, GtBuildOptions::standard());
        assert_eq!(
            objs,
            vec![GtObject {
                id: 1,
                points: vec![0],
                class: Some("Car".into()),
            }]
        );
        // ratrack2024 also needs 5 points per box.
        assert!(frame_gt_objects(&pts, &boxes, GtBuildOptions::ratrack2024()).is_empty());
        let opts = GtBuildOptions {
            min_points: 1,
            ..GtBuildOptions::ratrack2024()
        };
        assert_eq!(frame_gt_objects(&pts, &boxes, opts).len(), 1);
    }

    #[test]
    fn heading_rotates_box() {
        let mut bx = b("Car", true, 1, [0.0, 0.0, 0.0], [4.0, 1.0, 2.0]);
        assert!(bx.geometry.contains_f32([1.9, 0.0, 1.0]));
        assert!(!bx.geometry.contains_f32([0.0, 1.9, 1.0]));
        let rb = RadarBox {
            center: Vector3::new(0.0, 0.0, 1.0),
            lwh: [4.0, 1.0, 2.0],
            heading: std::f64::consts::FRAC_PI_2,
        };
        bx.geometry = OrientedBox::upright(&rb);
        assert!(bx.geometry.contains_f32([0.0, 1.9, 1.0]));
    }

    #[test]
    fn rider_joins_nearest_cyclist() {
        // rider (id 9) at x=10, a Cyclist at x=10.3 (id 4) and a Pedestrian nearer at x=10.1.
        let pts = [[10.0, 0.0, 1.5], [10.3, 0.0, 0.5], [10.1, 0.6, 0.5]];
        let boxes = [
            b("Cyclist", true, 4, [10.3, 0.0, 0.0], [1.8, 0.6, 1.9]),
            b("rider", true, 9, [10.0, 0.0, 1.0], [0.4, 0.4, 0.9]),
            b("Pedestrian", true, 5, [10.1, 0.6, 0.0], [0.2, 0.2, 1.8]),
        ];
        let objs = frame_gt_objects(&pts, &boxes, GtBuildOptions::standard());
        let ids: Vec<i64> = objs.iter().map(|o| o.id).collect();
        assert_eq!(ids, vec![4, 5]);
        assert_eq!(objs[0].points, vec![0, 1]);
        // ratrack2024 (size test 1 here): the rider keeps its own id and takes the last other
        // line (the Pedestrian), which is then skipped.
        let opts = GtBuildOptions {
            min_points: 1,
            ..GtBuildOptions::ratrack2024()
        };
        let objs = frame_gt_objects(&pts, &boxes, opts);
        let ids: Vec<i64> = objs.iter().map(|o| o.id).collect();
        assert_eq!(ids, vec![4, 9]);
        assert_eq!(objs[1].points, vec![0, 2]);
    }
}
