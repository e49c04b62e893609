//! Ground-truth objects from labelled boxes: the radar points inside each moving object's box.
//!
//! Inputs per frame: the radar points and the frame's boxes in the radar frame (class, moving
//! flag from `label_2`, id from `label_2_tracking`, and the box with its *bottom* centre as the
//! label gives it). Rules:
//!
//! * only moving objects (`moving == true`) are GT objects;
//! * the box centre is lifted by h/2 (the KITTI location is the bottom centre; vod-format.md
//!   summary item 11) unless `lift_boxes` is false (ratrack2024: RaTrack used the bottom centre
//!   as the box centre, ratrack-model.md §3.4);
//! * point-in-box is inclusive, as Open3D's: |(p − c)·axis_i| ≤ extent_i / 2;
//! * `rider` boxes are merged into the vehicle they ride ([`RiderRule`]); the rider entry
//!   disappears and its points join the partner object (under the partner's id);
//! * objects with no point are not emitted (the validity threshold is the evaluator's job).

use super::GtObject;

/// A labelled box in the radar frame.
#[derive(Debug, Clone, PartialEq)]
pub struct LabeledBox {
    pub class: String,
    pub moving: bool,
    pub track_id: i64,
    /// Bottom centre of the box in the radar frame (the label location mapped by T_radar_camera).
    pub bottom_center: [f64; 3],
    /// Length (along heading), width, height.
    pub lwh: [f64; 3],
    /// Counter-clockwise about +z from +x.
    pub heading: f64,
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
    /// The deleted RaTrack evaluator's bug (ratrack-model.md §5.2): `best_dist` is never
    /// updated, so the partner is the last other moving object in the file.
    LastOtherLine,
}

/// Largest BEV centre distance between a rider and the vehicle it rides (m).
pub const RIDER_MAX_DIST: f64 = 2.0;

const RIDEABLE: [&str; 6] = ["Cyclist", "bicycle", "motor", "moped_scooter", "ride_other", "ride_uncertain"];

/// Options of the GT builder.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GtBuildOptions {
    pub lift_boxes: bool,
    pub rider_rule: RiderRule,
}

impl GtBuildOptions {
    pub fn standard() -> Self {
        Self { lift_boxes: true, rider_rule: RiderRule::NearestRideable }
    }
    pub fn ratrack2024() -> Self {
        Self { lift_boxes: false, rider_rule: RiderRule::LastOtherLine }
    }
}

impl LabeledBox {
    /// Geometric centre used for the point test.
    pub fn center(&self, lift: bool) -> [f64; 3] {
        let mut c = self.bottom_center;
        if lift {
            c[2] += self.lwh[2] / 2.0;
        }
        c
    }

    /// Inclusive point-in-box test (upright box, heading about +z).
    pub fn contains(&self, p: [f32; 3], lift: bool) -> bool {
        let c = self.center(lift);
        let (dx, dy, dz) = (p[0] as f64 - c[0], p[1] as f64 - c[1], p[2] as f64 - c[2]);
        let (s, co) = self.heading.sin_cos();
        let along = dx * co + dy * s;
        let across = -dx * s + dy * co;
        along.abs() <= self.lwh[0] / 2.0
            && across.abs() <= self.lwh[1] / 2.0
            && dz.abs() <= self.lwh[2] / 2.0
    }
}

/// GT objects of one frame.
pub fn frame_gt_objects(points: &[[f32; 3]], boxes: &[LabeledBox], opts: GtBuildOptions) -> Vec<GtObject> {
    let moving: Vec<&LabeledBox> = boxes.iter().filter(|b| b.moving).collect();
    let mut pts: Vec<Vec<u32>> = moving
        .iter()
        .map(|b| {
            (0..points.len() as u32).filter(|&i| b.contains(points[i as usize], opts.lift_boxes)).collect()
        })
        .collect();
    let mut alive = vec![true; moving.len()];
    for r in 0..moving.len() {
        if moving[r].class != "rider" {
            continue;
        }
        let partner = match opts.rider_rule {
            RiderRule::NearestRideable => {
                let rc = moving[r].bottom_center;
                moving
                    .iter()
                    .enumerate()
                    .filter(|(i, b)| *i != r && alive[*i] && RIDEABLE.contains(&b.class.as_str()))
                    .map(|(i, b)| {
                        let c = b.bottom_center;
                        (i, ((c[0] - rc[0]).powi(2) + (c[1] - rc[1]).powi(2)).sqrt())
                    })
                    .filter(|&(_, d)| d <= RIDER_MAX_DIST)
                    .min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)))
                    .map(|(i, _)| i)
            }
            RiderRule::LastOtherLine => (0..moving.len()).rev().find(|&i| i != r && alive[i]),
        };
        if let Some(pi) = partner {
            let mut merged = std::mem::take(&mut pts[r]);
            merged.extend_from_slice(&pts[pi]);
            merged.sort_unstable();
            merged.dedup();
            pts[pi] = merged;
            alive[r] = false;
        }
    }
    moving
        .iter()
        .zip(pts)
        .zip(alive)
        .filter(|((_, p), a)| *a && !p.is_empty())
        .map(|((b, p), _)| GtObject { id: b.track_id, points: p })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn b(class: &str, moving: bool, id: i64, c: [f64; 3], lwh: [f64; 3]) -> LabeledBox {
        LabeledBox { class: class.into(), moving, track_id: id, bottom_center: c, lwh, heading: 0.0 }
    }

    #[test]
    fn lift_and_moving_flag() {
        let pts = [[0.0, 0.0, 0.5], [0.0, 0.0, -0.5], [5.0, 0.0, 0.5]];
        let boxes = [b("Car", true, 1, [0.0, 0.0, 0.0], [2.0, 2.0, 1.2]), b("Car", false, 2, [5.0, 0.0, 0.0], [2.0, 2.0, 1.2])];
        let lifted = frame_gt_objects(&pts, &boxes, GtBuildOptions::standard());
        assert_eq!(lifted, vec![GtObject { id: 1, points: vec![0] }]);
        let low = frame_gt_objects(&pts, &boxes, GtBuildOptions::ratrack2024());
        assert_eq!(low, vec![GtObject { id: 1, points: vec![0, 1] }]);
    }

    #[test]
    fn heading_rotates_box() {
        let mut bx = b("Car", true, 1, [0.0, 0.0, 0.0], [4.0, 1.0, 2.0]);
        assert!(bx.contains([1.9, 0.0, 1.0], true));
        assert!(!bx.contains([0.0, 1.9, 1.0], true));
        bx.heading = std::f64::consts::FRAC_PI_2;
        assert!(bx.contains([0.0, 1.9, 1.0], true));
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
        // ratrack2024: the partner is the last other line (the Pedestrian).
        let objs = frame_gt_objects(&pts, &boxes, GtBuildOptions { lift_boxes: true, rider_rule: RiderRule::LastOtherLine });
        assert_eq!(objs.iter().find(|o| o.id == 5).unwrap().points, vec![0, 2]);
    }
}
