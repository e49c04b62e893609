//! What `--protocol ratrack2024` takes from RaTrack's deleted evaluator (`evaluate.py`,
//! ratrack-model.md §5.2) beyond the metric quirks of the engine: how it builds GT objects
//! (the rider rule), which frames it skips, and how it counts common points.
//!
//! **GT objects** ([`frame_gt_objects`]), line by line in label-file order, with a skip list:
//! 1. a line whose id is on the skip list is skipped before anything else;
//! 2. its box (the protocol's [`BoxRule`](crate::dataset::BoxRule), `ratrack2024` by default)
//!    must hold at least `omit_p` (5) radar points, and its `label_2` moving flag must be 1;
//! 3. a `rider` that passed both is kept under its **own** id, with its own points followed
//!    by every point of its partner's box (no de-duplication, no second size test). The
//!    partner is the **last line of the file whose id differs from the rider's**, whatever its
//!    class, flag or point count (`best_dist` is never updated in the original). The id of the
//!    file's **last line** (not the partner's) then goes on the skip list.
//!
//! So a rider before the last line takes the last line as its partner, and the last line is
//! never emitted under its own id; a rider that is the last line takes the line before it (with
//! another id), adds its own id to the list (no effect), and the partner's points are in two
//! objects. A kept rider that is the only id of its file crashes the original (`best_match`
//! stays `None`); here it is left out and reported ([`FrameGt::lone_riders`]), and the caller
//! warns, naming the file and line.
//!
//! **Point matching** ([`PointMatching::CoordinatePairs`], [`pair_iou`]): the original compares
//! coordinates. Common points are the (GT point, track point) pairs closer than 1e-5 m,
//! duplicates included; IoU = common / (|A| + |B| − common), 0 when the denominator is 0 (the
//! caught `ZeroDivisionError`). Here every point is first mapped to a *canonical* cloud index
//! (the smallest index among the cloud points within the tolerance of each other,
//! [`coincident_canon`]), so that counting equal canonical indices, duplicates included, counts
//! exactly the original's coordinate pairs. Reading: where coincident points chain (a within
//! 1e-5 of b, b of c, but not a of c), one class is formed; the doc leaves such clouds open and
//! VoD's float32 scans have none in practice. A track point that is in no cloud point's
//! tolerance counts in |B| and matches nothing ([`NO_POINT`]), as in the original.
//!
//! **Size test and sweeps**: `omit_p` is the evaluator's `--min-points` (5), applied while the
//! GT is built, once. A `--sweep min-points` under this protocol therefore filters that GT
//! further for larger values but cannot bring back objects (or riders) below `--min-points`;
//! the rider decisions stay those of `--min-points`.
//!
//! **Frame skip** (`EvalConfig::skip_per_side`): per clip, the first two files of the sorted
//! result directory and, separately, the first two files of the GT directory are dropped, and
//! the rest are paired by frame number. The GT directory's files are the clip's labelled frames
//! (the frames of the GT), the result directory's files the prediction frames; the engine
//! applies the rule ([`super::evaluate`]).

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::gt::LabeledBox;
use super::ratrack_format::{CloudIndex, ResultDir, MATCH_TOLERANCE};
use super::{GtObject, PredObject, Predictions};

/// How the common points of a GT object and a prediction are counted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PointMatching {
    /// Distinct point indices: IoU = |A ∩ B| / |A ∪ B| (metrics.md §2).
    #[default]
    IndexSets,
    /// The original's coordinate pairs, duplicates included (see the [module docs](self)).
    CoordinatePairs,
}

/// A track point that is in no cloud point's tolerance: counts in the track's size, never
/// common with a GT point (GT points are cloud indices, always smaller).
pub const NO_POINT: u32 = u32::MAX;

/// The GT objects of one frame under the original's rules.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FrameGt {
    pub objects: Vec<GtObject>,
    /// Line indices (0-based, label-file order) of kept riders with no other id in the file:
    /// the original crashes on them; they are left out.
    pub lone_riders: Vec<usize>,
}

/// GT objects of one frame, as the original evaluator builds them (see the [module docs](self)).
/// `boxes` are the frame's labels in file order; `omit_p` is the size test (5).
pub fn frame_gt_objects(points: &[[f32; 3]], boxes: &[LabeledBox], omit_p: usize) -> FrameGt {
    let mut out = FrameGt::default();
    let mut line_to_skip: Vec<i64> = Vec::new();
    let Some(last) = boxes.last() else { return out };
    for (i, b) in boxes.iter().enumerate() {
        if line_to_skip.contains(&b.track_id) {
            continue;
        }
        let mut pts = b.geometry.points_inside(points);
        if pts.len() < omit_p || !b.moving {
            continue;
        }
        if b.class == "rider" {
            // `best_match` ends as the last line with another id.
            let Some(partner) = boxes.iter().rposition(|o| o.track_id != b.track_id) else {
                out.lone_riders.push(i);
                continue;
            };
            pts.extend(boxes[partner].geometry.points_inside(points));
            // `fields_` is the loop variable of the partner search: the file's last line.
            line_to_skip.push(last.track_id);
        }
        out.objects.push(GtObject {
            id: b.track_id,
            points: pts,
            class: Some(b.class.clone()),
        });
    }
    out
}

/// Point IoU of two sorted multisets of canonical point indices, counting pairs: common =
/// Σ over indices of (copies in `a`) × (copies in `b`); IoU = common / (|a| + |b| − common).
/// `None` when nothing is common or the IoU is not positive (a zero denominator gives 0 in the
/// original, a negative one a negative IoU: neither can ever match).
pub fn pair_iou(a: &[u32], b: &[u32]) -> Option<f64> {
    let (mut i, mut j, mut common) = (0, 0, 0u64);
    while i < a.len() && j < b.len() {
        match a[i].cmp(&b[j]) {
            std::cmp::Ordering::Less => i += 1,
            std::cmp::Ordering::Greater => j += 1,
            std::cmp::Ordering::Equal => {
                let v = a[i];
                let i0 = i;
                while i < a.len() && a[i] == v {
                    i += 1;
                }
                let j0 = j;
                while j < b.len() && b[j] == v {
                    j += 1;
                }
                common += ((i - i0) * (j - j0)) as u64;
            }
        }
    }
    let total = a.len() as i64 + b.len() as i64 - common as i64;
    (common > 0 && total > 0).then(|| common as f64 / total as f64)
}

/// Sorted copy of a multiset of indices (duplicates kept).
pub fn sorted_multiset(points: &[u32]) -> Vec<u32> {
    let mut v = points.to_vec();
    v.sort_unstable();
    v
}

/// The canonical index of every cloud point: the smallest index of the points linked to it
/// by distances below `tol`. `None` when no two points are that close (the canonical index of
/// every point is itself), which is the usual case.
pub fn coincident_canon(cloud: &[[f32; 3]], tol: f64) -> Option<Vec<u32>> {
    let xyz: Vec<[f64; 3]> = cloud.iter().map(|p| p.map(f64::from)).collect();
    let mut by_x: Vec<u32> = (0..cloud.len() as u32).collect();
    by_x.sort_by(|&a, &b| {
        xyz[a as usize][0]
            .total_cmp(&xyz[b as usize][0])
            .then(a.cmp(&b))
    });
    let mut parent: Vec<u32> = (0..cloud.len() as u32).collect();
    fn root(parent: &mut [u32], mut x: u32) -> u32 {
        while parent[x as usize] != x {
            parent[x as usize] = parent[parent[x as usize] as usize];
            x = parent[x as usize];
        }
        x
    }
    let mut any = false;
    for (k, &a) in by_x.iter().enumerate() {
        let pa = xyz[a as usize];
        for &b in &by_x[k + 1..] {
            let pb = xyz[b as usize];
            if pb[0] - pa[0] >= tol {
                break;
            }
            let d2 = (pa[0] - pb[0]).powi(2) + (pa[1] - pb[1]).powi(2) + (pa[2] - pb[2]).powi(2);
            if d2 < tol * tol {
                let (ra, rb) = (root(&mut parent, a), root(&mut parent, b));
                if ra != rb {
                    parent[ra.max(rb) as usize] = ra.min(rb);
                }
                any = true;
            }
        }
    }
    any.then(|| {
        (0..cloud.len() as u32)
            .map(|i| root(&mut parent, i))
            .collect()
    })
}

/// Replace every index by its canonical index (indices outside `canon`, such as
/// [`NO_POINT`], stay as they are).
pub fn canonicalize(points: &mut [u32], canon: &[u32]) {
    for p in points {
        if let Some(&c) = canon.get(*p as usize) {
            *p = c;
        }
    }
}

/// A RaTrack result directory as coordinate-pair predictions.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PairPredictions {
    pub pred: Predictions,
    /// Result files of frames the GT has no radar points for (not evaluated).
    pub skipped_files: Vec<String>,
    /// Track points in no cloud point's tolerance, and the first file:line with one.
    pub unmatched_points: usize,
    pub first_unmatched: Option<String>,
}

/// Turn a result directory into predictions for [`PointMatching::CoordinatePairs`]: one entry
/// per listed point, in file order and with duplicates, each the canonical index of the
/// cloud points within 1e-5 m (the lowest such index's class), or [`NO_POINT`].
pub fn to_pair_predictions<'c>(
    results: &ResultDir,
    root: &Path,
    mut cloud: impl FnMut(&str, u32) -> Option<&'c [[f32; 3]]>,
) -> PairPredictions {
    let mut out = PairPredictions::default();
    for (clip, frames) in results {
        for (&frame, objs) in frames {
            let name = root
                .join(clip)
                .join(format!("{frame:05}.txt"))
                .display()
                .to_string();
            let Some(pts) = cloud(clip, frame) else {
                out.skipped_files.push(name);
                continue;
            };
            let index = CloudIndex::new(pts);
            let canon = coincident_canon(pts, MATCH_TOLERANCE);
            let mut preds = Vec::with_capacity(objs.len());
            for o in objs {
                let mut idx = Vec::with_capacity(o.points.len());
                for p in &o.points {
                    match index.lookup(*p, MATCH_TOLERANCE).first() {
                        Some(&i) => idx.push(canon.as_ref().map_or(i, |c| c[i as usize])),
                        None => {
                            out.unmatched_points += 1;
                            out.first_unmatched
                                .get_or_insert_with(|| format!("{name}:{}", o.line));
                            idx.push(NO_POINT);
                        }
                    }
                }
                preds.push(PredObject {
                    track_id: o.track_id,
                    confidence: o.confidence,
                    points: idx,
                });
            }
            *out.pred.frame_mut(clip, frame) = preds;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::{OrientedBox, RadarBox};
    use nalgebra::Vector3;

    /// An upright box whose bottom centre is at (x, y, 0): 1 × 1 × 2 m.
    fn lb(class: &str, moving: bool, id: i64, x: f64, y: f64) -> LabeledBox {
        let rb = RadarBox {
            center: Vector3::new(x, y, 1.0),
            lwh: [1.0, 1.0, 2.0],
            heading: 0.0,
        };
        LabeledBox {
            class: class.into(),
            moving,
            track_id: id,
            geometry: OrientedBox::upright(&rb),
        }
    }

    /// `n` points in the box at (x, y), then a marker index range.
    fn cloud(spec: &[(f64, f64, usize)]) -> Vec<[f32; 3]> {
        let mut v = Vec::new();
        for &(x, y, n) in spec {
            for k in 0..n {
                v.push([x as f32 + 0.01 * k as f32, y as f32, 0.5]);
            }
        }
        v
    }

    fn ids(f: &FrameGt) -> Vec<i64> {
        f.objects.iter().map(|o| o.id).collect()
    }

    #[test]
    fn rider_before_its_partner_takes_the_last_line() {
        // Lines: Cyclist 1 (6 pts), rider 2 (5 pts), Pedestrian 3 (6 pts, last line).
        let pts = cloud(&[(10.0, 0.0, 6), (20.0, 0.0, 5), (30.0, 0.0, 6)]);
        let boxes = [
            lb("Cyclist", true, 1, 10.0, 0.0),
            lb("rider", true, 2, 20.0, 0.0),
            lb("Pedestrian", true, 3, 30.0, 0.0),
        ];
        let f = frame_gt_objects(&pts, &boxes, 5);
        // The Cyclist is emitted; the rider takes the Pedestrian (the last line) as partner,
        // and the Pedestrian's id goes on the skip list, so it never appears on its own.
        assert_eq!(ids(&f), vec![1, 2]);
        assert_eq!(
            f.objects[1].points,
            (6..11).chain(11..17).collect::<Vec<u32>>()
        );
        assert!(f.lone_riders.is_empty());
    }

    #[test]
    fn rider_after_its_partner_shares_its_points() {
        // Lines: Pedestrian 3, Cyclist 1, rider 2 (last line). The partner is the Cyclist (the
        // last line with another id); the rider's own id goes on the list (no effect).
        let pts = cloud(&[(30.0, 0.0, 6), (10.0, 0.0, 7), (20.0, 0.0, 5)]);
        let boxes = [
            lb("Pedestrian", true, 3, 30.0, 0.0),
            lb("Cyclist", true, 1, 10.0, 0.0),
            lb("rider", true, 2, 20.0, 0.0),
        ];
        let f = frame_gt_objects(&pts, &boxes, 5);
        assert_eq!(ids(&f), vec![3, 1, 2]);
        // The Cyclist's points are in two objects: its own and the rider's.
        assert_eq!(f.objects[1].points, (6..13).collect::<Vec<u32>>());
        assert_eq!(
            f.objects[2].points,
            (13..18).chain(6..13).collect::<Vec<u32>>()
        );
    }

    #[test]
    fn partner_that_is_not_moving_still_gives_its_points() {
        // The last line is a parked car: not a GT object of its own (flag 0), but the rider
        // before it still takes all of its points; the ≥ 5 test is not repeated.
        let pts = cloud(&[(20.0, 0.0, 5), (30.0, 0.0, 2)]);
        let boxes = [
            lb("rider", true, 2, 20.0, 0.0),
            lb("Car", false, 8, 30.0, 0.0),
        ];
        let f = frame_gt_objects(&pts, &boxes, 5);
        assert_eq!(ids(&f), vec![2]);
        assert_eq!(f.objects[0].points, vec![0, 1, 2, 3, 4, 5, 6]);
        // A rider with 4 points, or one that is not moving, is dropped and touches nothing.
        let pts = cloud(&[(20.0, 0.0, 4), (30.0, 0.0, 6)]);
        let boxes = [
            lb("rider", true, 2, 20.0, 0.0),
            lb("Car", true, 8, 30.0, 0.0),
        ];
        assert_eq!(ids(&frame_gt_objects(&pts, &boxes, 5)), vec![8]);
        let pts = cloud(&[(20.0, 0.0, 6), (30.0, 0.0, 6)]);
        let boxes = [
            lb("rider", false, 2, 20.0, 0.0),
            lb("Car", true, 8, 30.0, 0.0),
        ];
        assert_eq!(ids(&frame_gt_objects(&pts, &boxes, 5)), vec![8]);
    }

    #[test]
    fn rider_sharing_points_with_its_partner_counts_them_twice() {
        // The rider box (x 19.5..20.5) overlaps its Cyclist's (x 20.0..21.0): the 3 points at
        // x 20.0, 20.01, 20.02 are in both.
        let pts = cloud(&[(19.6, 0.0, 3), (20.0, 0.0, 3), (20.8, 0.0, 3)]);
        let boxes = [
            lb("Cyclist", true, 1, 20.5, 0.0),
            lb("rider", true, 2, 20.0, 0.0),
        ];
        let f = frame_gt_objects(&pts, &boxes, 5);
        assert_eq!(ids(&f), vec![1, 2]);
        assert_eq!(f.objects[0].points, vec![3, 4, 5, 6, 7, 8]);
        assert_eq!(
            f.objects[1].points,
            vec![0, 1, 2, 3, 4, 5, 3, 4, 5, 6, 7, 8]
        );
        // A track on the rider's 6 own points: 9 pairs (3 points have 2 copies), |A| = 12,
        // |B| = 6: IoU 9 / 9 = 1. A track on all 9 points: 12 / 9 > 1.
        let a = sorted_multiset(&f.objects[1].points);
        assert_eq!(pair_iou(&a, &[0, 1, 2, 3, 4, 5]), Some(1.0));
        assert_eq!(pair_iou(&a, &(0..9).collect::<Vec<_>>()), Some(12.0 / 9.0));
        // Index sets would give 6/9 for the first.
        assert_eq!(
            super::super::point_iou(&super::super::point_set(&a), &[0, 1, 2, 3, 4, 5]),
            6.0 / 9.0
        );
    }

    #[test]
    fn lone_rider_is_reported_and_skip_list_applies_to_later_riders() {
        let pts = cloud(&[(20.0, 0.0, 6)]);
        let f = frame_gt_objects(&pts, &[lb("rider", true, 2, 20.0, 0.0)], 5);
        assert!(f.objects.is_empty());
        assert_eq!(f.lone_riders, vec![0]);
        // Two riders before a last-line rider: both take it as partner; it is skipped.
        let pts = cloud(&[(10.0, 0.0, 5), (20.0, 0.0, 5), (30.0, 0.0, 5)]);
        let boxes = [
            lb("rider", true, 4, 10.0, 0.0),
            lb("rider", true, 5, 20.0, 0.0),
            lb("rider", true, 6, 30.0, 0.0),
        ];
        let f = frame_gt_objects(&pts, &boxes, 5);
        assert_eq!(ids(&f), vec![4, 5]);
        assert_eq!(f.objects[0].points, vec![0, 1, 2, 3, 4, 10, 11, 12, 13, 14]);
        assert!(frame_gt_objects(&pts, &[], 5).objects.is_empty());
    }

    #[test]
    fn pair_iou_edge_cases() {
        assert_eq!(pair_iou(&[1, 2, 3], &[2, 3, 4]), Some(0.5));
        assert_eq!(pair_iou(&[1], &[2]), None);
        assert_eq!(pair_iou(&[], &[]), None);
        // 2 copies × 2 copies = 4 pairs, |A| + |B| − 4 = 0: the original's ZeroDivisionError → 0.
        assert_eq!(pair_iou(&[7, 7], &[7, 7]), None);
        // Unmatched track points only grow |B|.
        assert_eq!(pair_iou(&[1, 2], &[1, 2, NO_POINT, NO_POINT]), Some(0.5));
    }

    #[test]
    fn coincident_points_share_a_canonical_index() {
        let c = vec![
            [1.0f32, 2.0, 3.0],
            [5.0, 5.0, 5.0],
            [1.0, 2.0, 3.000001],
            [9.0, 9.0, 9.0],
        ];
        let canon = coincident_canon(&c, MATCH_TOLERANCE).unwrap();
        assert_eq!(canon, vec![0, 1, 0, 3]);
        assert!(coincident_canon(&c[..2], MATCH_TOLERANCE).is_none());
        let mut v = vec![2, 3, NO_POINT];
        canonicalize(&mut v, &canon);
        assert_eq!(v, vec![0, 3, NO_POINT]);
        // A GT object holding both coincident points, a track listing the point once: the
        // original counts 2 pairs, |A| = 2, |B| = 1 → IoU 2 / 1.
        assert_eq!(pair_iou(&[0, 0], &[0]), Some(2.0));
    }

    #[test]
    fn result_points_become_canonical_indices_with_duplicates() {
        use super::super::ratrack_format::parse_file;
        let c = [[1.5f32, 2.25, -0.125], [3.1, 4.2, 5.3], [1.5, 2.25, -0.125]];
        let objs = parse_file(
            "NA 1 -1 -1 0.5 7 3.1 4.2 5.3 1.5 2.25 -0.125 3.1 4.2 5.3 99.0 0.0 0.0\n",
            "f",
        )
        .unwrap();
        let mut res = ResultDir::new();
        res.entry("s".into()).or_default().insert(4, objs.clone());
        res.entry("s".into()).or_default().insert(5, objs);
        let p = to_pair_predictions(&res, Path::new("r"), |_, f| (f == 4).then_some(&c[..]));
        let got = &p.pred.sequences["s"][&4][0];
        assert_eq!(got.points, vec![1, 0, 1, NO_POINT]);
        assert_eq!(p.unmatched_points, 1);
        assert_eq!(p.first_unmatched.as_deref(), Some("r/s/00004.txt:1"));
        assert_eq!(p.skipped_files, vec!["r/s/00005.txt".to_string()]);
    }
}
