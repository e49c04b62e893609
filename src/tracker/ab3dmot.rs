//! An AB3DMOT-style box tracker (Weng et al., IROS 2020) on the classical pipeline's moving
//! clusters: the box-tracking baseline family of the RaTrack paper, on the same point-IoU
//! evaluation as every other tracker here.
//!
//! Per frame:
//! 1. the classical Doppler segmentation and weighted DBSCAN give the moving clusters;
//! 2. each cluster becomes an oriented 3D box ([`cluster_box`]): the minimum-area rectangle
//!    of its points in the ground plane (rotating calipers on the convex hull), heading along
//!    the longer side, each extent raised to a class-agnostic minimum (`min_size_m`, radar
//!    clusters are sparse), z from the points' span;
//! 3. every track's 10-state constant-velocity Kalman filter (x, y, z, θ, l, w, h, vx, vy, vz;
//!    [`BoxKalman`], AB3DMOT's matrices) is moved into the current radar frame with the ego
//!    motion and predicted one frame ahead;
//! 4. tracks and boxes are matched by the Hungarian method on the association metric
//!    (`metric`: 3D IoU, the default and AB3DMOT's original, GIoU as in its later versions, or
//!    negative centre distance), pairs below `threshold` dropped;
//! 5. matched tracks are updated with AB3DMOT's orientation correction; unmatched boxes start
//!    tracks; a track is reported while `time_since_update < max_age` once it has `min_hits`
//!    hits (or in the first `min_hits` frames of a sequence), and dies at `max_age` misses
//!    (AB3DMOT's published defaults: `max_age` 2, `min_hits` 3, IoU threshold 0.01).
//!
//! A reported object is a point cluster, so `ratrack-eval` scores it like the others: the
//! points of the frame inside the track's box (the updated box, or the prediction while it
//! coasts). Its confidence is the score of the last matched detection, as AB3DMOT reports
//! it: a cluster of n points scores n / (n + `score_points`).

use nalgebra::{DMatrix, Matrix4, SMatrix, SVector, Vector3};
use serde::{Deserialize, Serialize};

use super::assignment::min_cost_assignment;
use super::classical::WeightedDbscanClusterer;
use super::config::TrackerConfig;
use super::management::TrackReport;
use super::segmentation::DopplerSegmenter;
use super::{
    ego_motion_from_velocity, CoastingTrack, FrameInput, FrameResult, Tracker, TrackerError,
};

/// The association metric.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum AssociationMetric {
    /// 3D IoU of the oriented boxes (AB3DMOT 2020).
    #[default]
    Iou3d,
    /// Generalised 3D IoU (AB3DMOT's later versions): IoU minus the share of the enclosing
    /// box that neither covers; in (−1, 1].
    Giou3d,
    /// Minus the centre distance in metres.
    Distance,
}

/// `[ab3dmot]` of the tracker config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Ab3dmotConfig {
    /// Frames a track survives without a match (AB3DMOT: 2).
    pub max_age: u32,
    /// Hits before a track is reported (AB3DMOT: 3).
    pub min_hits: u32,
    pub metric: AssociationMetric,
    /// A pair matches when its metric is at least this (AB3DMOT: IoU 0.01; GIoU: e.g. −0.5;
    /// distance: minus the gate in metres, e.g. −2).
    pub threshold: f64,
    /// Smallest box length, width and height (m): radar clusters are a few points.
    pub min_size_m: [f64; 3],
    /// A detection of n points scores n / (n + this).
    pub score_points: f64,
}

impl Default for Ab3dmotConfig {
    fn default() -> Self {
        Self {
            max_age: 2,
            min_hits: 3,
            metric: AssociationMetric::Iou3d,
            threshold: 0.01,
            min_size_m: [1.0, 0.6, 1.5],
            score_points: 10.0,
        }
    }
}

impl Ab3dmotConfig {
    pub fn validate(&self) -> Result<(), String> {
        if self.max_age == 0 {
            return Err("ab3dmot.max_age must be at least 1".into());
        }
        if !self.threshold.is_finite() {
            return Err("ab3dmot.threshold must be finite".into());
        }
        if self
            .min_size_m
            .iter()
            .any(|s| !(s.is_finite() && *s > 0.0 && *s < 100.0))
        {
            return Err("ab3dmot.min_size_m: each size in (0, 100) m".into());
        }
        if !(self.score_points.is_finite() && self.score_points >= 0.0) {
            return Err("ab3dmot.score_points must be finite and not negative".into());
        }
        Ok(())
    }
}

/// An oriented 3D box: centre, heading about z (radar frame), length (along the heading),
/// width, height.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Box3 {
    pub center: [f64; 3],
    pub heading: f64,
    pub lwh: [f64; 3],
}

impl Box3 {
    /// The four ground-plane corners, counter-clockwise.
    pub fn corners(&self) -> [[f64; 2]; 4] {
        let (s, c) = self.heading.sin_cos();
        let (hl, hw) = (self.lwh[0] / 2.0, self.lwh[1] / 2.0);
        [(hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw)].map(|(a, b)| {
            [
                self.center[0] + a * c - b * s,
                self.center[1] + a * s + b * c,
            ]
        })
    }
    fn z_range(&self) -> (f64, f64) {
        (
            self.center[2] - self.lwh[2] / 2.0,
            self.center[2] + self.lwh[2] / 2.0,
        )
    }
    fn volume(&self) -> f64 {
        self.lwh[0] * self.lwh[1] * self.lwh[2]
    }
    /// Whether a point is inside (boundary included).
    pub fn contains(&self, p: [f64; 3]) -> bool {
        let (s, c) = self.heading.sin_cos();
        let (dx, dy) = (p[0] - self.center[0], p[1] - self.center[1]);
        let (u, v) = (dx * c + dy * s, -dx * s + dy * c);
        let (z0, z1) = self.z_range();
        u.abs() <= self.lwh[0] / 2.0 && v.abs() <= self.lwh[1] / 2.0 && (z0..=z1).contains(&p[2])
    }
}

fn cross(o: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
}

/// Area of a simple polygon (shoelace; positive when counter-clockwise).
fn area(poly: &[[f64; 2]]) -> f64 {
    let n = poly.len();
    (0..n)
        .map(|i| {
            let (a, b) = (poly[i], poly[(i + 1) % n]);
            a[0] * b[1] - a[1] * b[0]
        })
        .sum::<f64>()
        / 2.0
}

/// The intersection of two convex counter-clockwise polygons (Sutherland–Hodgman).
fn clip(subject: &[[f64; 2]], clipper: &[[f64; 2]]) -> Vec<[f64; 2]> {
    let mut out: Vec<[f64; 2]> = subject.to_vec();
    for i in 0..clipper.len() {
        if out.is_empty() {
            break;
        }
        let (a, b) = (clipper[i], clipper[(i + 1) % clipper.len()]);
        let input = std::mem::take(&mut out);
        for j in 0..input.len() {
            let (p, q) = (input[j], input[(j + 1) % input.len()]);
            let (sp, sq) = (cross(a, b, p), cross(a, b, q));
            if sp >= 0.0 {
                out.push(p);
            }
            if (sp >= 0.0) != (sq >= 0.0) {
                let t = sp / (sp - sq);
                out.push([p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])]);
            }
        }
    }
    out
}

/// 3D IoU of two oriented boxes (ground-plane polygon overlap × height overlap, as AB3DMOT's
/// `iou3d`).
pub fn iou_3d(a: &Box3, b: &Box3) -> f64 {
    let inter = intersection_volume(a, b);
    let union = a.volume() + b.volume() - inter;
    if union > 0.0 {
        inter / union
    } else {
        0.0
    }
}

fn intersection_volume(a: &Box3, b: &Box3) -> f64 {
    let (a0, a1) = a.z_range();
    let (b0, b1) = b.z_range();
    let dz = (a1.min(b1) - a0.max(b0)).max(0.0);
    if dz == 0.0 {
        return 0.0;
    }
    let poly = clip(&a.corners(), &b.corners());
    if poly.len() < 3 {
        return 0.0;
    }
    area(&poly).abs() * dz
}

/// Generalised 3D IoU: IoU − (enclosing − union)/enclosing, the enclosing volume being the
/// convex hull of both footprints times the joint height span.
pub fn giou_3d(a: &Box3, b: &Box3) -> f64 {
    let inter = intersection_volume(a, b);
    let union = a.volume() + b.volume() - inter;
    let mut pts: Vec<[f64; 2]> = a.corners().to_vec();
    pts.extend(b.corners());
    let hull = convex_hull(&pts);
    let (a0, a1) = a.z_range();
    let (b0, b1) = b.z_range();
    let enclosing = area(&hull).abs() * (a1.max(b1) - a0.min(b0));
    if union <= 0.0 || enclosing <= 0.0 {
        return 0.0;
    }
    inter / union - (enclosing - union) / enclosing
}

/// Convex hull, counter-clockwise (Andrew's monotone chain); collinear points dropped.
fn convex_hull(points: &[[f64; 2]]) -> Vec<[f64; 2]> {
    let mut p = points.to_vec();
    p.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    p.dedup();
    if p.len() < 3 {
        return p;
    }
    let mut hull: Vec<[f64; 2]> = Vec::with_capacity(2 * p.len());
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &[f64; 2]>> = if pass == 0 {
            Box::new(p.iter())
        } else {
            Box::new(p.iter().rev())
        };
        for &q in iter {
            while hull.len() >= start + 2
                && cross(hull[hull.len() - 2], hull[hull.len() - 1], q) <= 0.0
            {
                hull.pop();
            }
            hull.push(q);
        }
        hull.pop();
    }
    hull
}

/// The box of a cluster (see the module docs).
pub fn cluster_box(points: &[[f64; 3]], min_size: [f64; 3]) -> Box3 {
    let xy: Vec<[f64; 2]> = points.iter().map(|p| [p[0], p[1]]).collect();
    let hull = convex_hull(&xy);
    let (z0, z1) = points
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
            (a.min(p[2]), b.max(p[2]))
        });
    let n = points.len().max(1) as f64;
    let mean = |k: usize| points.iter().map(|p| p[k]).sum::<f64>() / n;
    // Rotating calipers: the smallest rectangle has a side on a hull edge.
    let mut best: Option<(f64, f64, [f64; 2], [f64; 2])> = None; // (area, angle, u-range, v-range)
    let edges = if hull.len() >= 2 { hull.len() } else { 0 };
    for i in 0..edges {
        let (a, b) = (hull[i], hull[(i + 1) % hull.len()]);
        let ang = (b[1] - a[1]).atan2(b[0] - a[0]);
        let (s, c) = ang.sin_cos();
        let (mut u0, mut u1, mut v0, mut v1) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        for q in &hull {
            let (u, v) = (q[0] * c + q[1] * s, -q[0] * s + q[1] * c);
            u0 = u0.min(u);
            u1 = u1.max(u);
            v0 = v0.min(v);
            v1 = v1.max(v);
        }
        let ar = (u1 - u0) * (v1 - v0);
        if best.is_none_or(|b| ar < b.0 - 1e-12) {
            best = Some((ar, ang, [u0, u1], [v0, v1]));
        }
    }
    let (mut heading, mut l, mut w, center) = match best {
        Some((_, ang, u, v)) => {
            let (s, c) = ang.sin_cos();
            let (cu, cv) = ((u[0] + u[1]) / 2.0, (v[0] + v[1]) / 2.0);
            (
                ang,
                u[1] - u[0],
                v[1] - v[0],
                [cu * c - cv * s, cu * s + cv * c],
            )
        }
        None => (0.0, 0.0, 0.0, [mean(0), mean(1)]),
    };
    if w > l {
        std::mem::swap(&mut l, &mut w);
        heading += std::f64::consts::FRAC_PI_2;
    }
    let h = if z1 >= z0 { z1 - z0 } else { 0.0 };
    let zc = if z1 >= z0 { (z0 + z1) / 2.0 } else { mean(2) };
    Box3 {
        center: [center[0], center[1], zc],
        heading: within_range(heading),
        lwh: [l.max(min_size[0]), w.max(min_size[1]), h.max(min_size[2])],
    }
}

/// An angle in [−π, π).
pub fn within_range(a: f64) -> f64 {
    let pi = std::f64::consts::PI;
    let r = (a + pi).rem_euclid(2.0 * pi) - pi;
    if r >= pi {
        r - 2.0 * pi
    } else {
        r
    }
}

/// AB3DMOT's Kalman filter: state (x, y, z, θ, l, w, h, vx, vy, vz), constant velocity per
/// frame, the 7 box parameters measured. P0 = 10·I with the velocity block ×1000, Q = I with
/// the velocity block ×0.01, R = I (filterpy's defaults as AB3DMOT sets them).
#[derive(Debug, Clone, PartialEq)]
pub struct BoxKalman {
    pub x: SVector<f64, 10>,
    pub p: SMatrix<f64, 10, 10>,
}

impl BoxKalman {
    pub fn new(b: &Box3) -> Self {
        let mut x = SVector::<f64, 10>::zeros();
        let z = measurement(b);
        for k in 0..7 {
            x[k] = z[k];
        }
        let mut p = SMatrix::<f64, 10, 10>::identity() * 10.0;
        for k in 7..10 {
            p[(k, k)] *= 1000.0;
        }
        Self { x, p }
    }

    /// x ← F x, P ← F P Fᵀ + Q.
    pub fn predict(&mut self) {
        let f = transition();
        let mut q = SMatrix::<f64, 10, 10>::identity();
        for k in 7..10 {
            q[(k, k)] = 0.01;
        }
        self.x = f * self.x;
        self.p = f * self.p * f.transpose() + q;
    }

    /// The standard update with AB3DMOT's orientation correction: the prediction's heading is
    /// turned by π when it is more than 90° off the detection's (a box's front is ambiguous),
    /// then by 2π to the same side, so the innovation is the acute angle.
    pub fn update(&mut self, b: &Box3) {
        let pi = std::f64::consts::PI;
        let mut z = measurement(b);
        self.x[3] = within_range(self.x[3]);
        z[3] = within_range(z[3]);
        let d = (z[3] - self.x[3]).abs();
        if d > pi / 2.0 && d < 3.0 * pi / 2.0 {
            self.x[3] = within_range(self.x[3] + pi);
        }
        if (z[3] - self.x[3]).abs() >= 3.0 * pi / 2.0 {
            self.x[3] += if z[3] > 0.0 { 2.0 * pi } else { -2.0 * pi };
        }
        let h = observation();
        let s = h * self.p * h.transpose() + SMatrix::<f64, 7, 7>::identity();
        let Some(s_inv) = s.try_inverse() else {
            return;
        };
        let k = self.p * h.transpose() * s_inv;
        let y = z - h * self.x;
        self.x += k * y;
        self.p = (SMatrix::<f64, 10, 10>::identity() - k * h) * self.p;
        self.x[3] = within_range(self.x[3]);
    }

    pub fn state_box(&self) -> Box3 {
        Box3 {
            center: [self.x[0], self.x[1], self.x[2]],
            heading: self.x[3],
            lwh: [
                self.x[4].max(1e-3),
                self.x[5].max(1e-3),
                self.x[6].max(1e-3),
            ],
        }
    }

    /// Move the state into the current radar frame (`t_prev_curr` maps current-frame points
    /// into the previous frame): position and velocity rotated, heading turned by the yaw.
    pub fn to_current_frame(&mut self, t_prev_curr: &Matrix4<f64>) {
        let r = t_prev_curr.fixed_view::<3, 3>(0, 0).into_owned();
        let t = Vector3::new(
            t_prev_curr[(0, 3)],
            t_prev_curr[(1, 3)],
            t_prev_curr[(2, 3)],
        );
        let rt = r.transpose();
        let c = rt * (Vector3::new(self.x[0], self.x[1], self.x[2]) - t);
        let v = rt * Vector3::new(self.x[7], self.x[8], self.x[9]);
        let yaw = r[(1, 0)].atan2(r[(0, 0)]);
        self.x[0] = c.x;
        self.x[1] = c.y;
        self.x[2] = c.z;
        self.x[3] = within_range(self.x[3] - yaw);
        self.x[7] = v.x;
        self.x[8] = v.y;
        self.x[9] = v.z;
    }
}

fn measurement(b: &Box3) -> SVector<f64, 7> {
    SVector::<f64, 7>::from_column_slice(&[
        b.center[0],
        b.center[1],
        b.center[2],
        b.heading,
        b.lwh[0],
        b.lwh[1],
        b.lwh[2],
    ])
}

fn transition() -> SMatrix<f64, 10, 10> {
    let mut f = SMatrix::<f64, 10, 10>::identity();
    for k in 0..3 {
        f[(k, 7 + k)] = 1.0;
    }
    f
}

fn observation() -> SMatrix<f64, 7, 10> {
    let mut h = SMatrix::<f64, 7, 10>::zeros();
    for k in 0..7 {
        h[(k, k)] = 1.0;
    }
    h
}

struct BoxTrack {
    id: u64,
    kf: BoxKalman,
    hits: u32,
    age: u32,
    time_since_update: u32,
    score: f64,
}

/// The tracker (see the module docs).
pub struct Ab3dmotTracker {
    config: TrackerConfig,
    segmenter: DopplerSegmenter,
    clusterer: WeightedDbscanClusterer,
    tracks: Vec<BoxTrack>,
    next_id: u64,
    /// Frames since the sequence started (AB3DMOT reports every track in the first
    /// `min_hits` frames).
    frame_count: u32,
}

impl Ab3dmotTracker {
    pub fn new(config: TrackerConfig) -> Self {
        Self {
            segmenter: DopplerSegmenter::new(config.segmentation.clone()),
            clusterer: WeightedDbscanClusterer {
                cfg: config.clustering.clone(),
            },
            config,
            tracks: Vec::new(),
            next_id: 0,
            frame_count: 0,
        }
    }

    fn metric(&self, a: &Box3, b: &Box3) -> f64 {
        match self.config.ab3dmot.metric {
            AssociationMetric::Iou3d => iou_3d(a, b),
            AssociationMetric::Giou3d => giou_3d(a, b),
            AssociationMetric::Distance => -((a.center[0] - b.center[0]).powi(2)
                + (a.center[1] - b.center[1]).powi(2)
                + (a.center[2] - b.center[2]).powi(2))
            .sqrt(),
        }
    }
}

impl Tracker for Ab3dmotTracker {
    fn name(&self) -> &str {
        "ab3dmot"
    }
    fn config(&self) -> &TrackerConfig {
        &self.config
    }
    fn reset(&mut self) {
        self.tracks.clear();
        self.frame_count = 0;
    }

    fn process(&mut self, frame: &FrameInput) -> Result<FrameResult, TrackerError> {
        let cfg = self.config.ab3dmot.clone();
        if frame.new_sequence && self.config.management.reset_on_new_sequence {
            self.reset();
        }
        self.frame_count += 1;
        let dt = super::frame_dt(frame, &self.config);
        let (seg, clusters) =
            super::segment_and_cluster(frame, &mut self.segmenter, &self.clusterer)?;
        let xyz: Vec<[f64; 3]> = frame
            .points
            .iter()
            .map(|p| [p.x as f64, p.y as f64, p.z as f64])
            .collect();
        let boxes: Vec<Box3> = clusters
            .iter()
            .map(|c| {
                let pts: Vec<[f64; 3]> = c.iter().map(|&i| xyz[i]).collect();
                cluster_box(&pts, cfg.min_size_m)
            })
            .collect();
        let scores: Vec<f64> = clusters
            .iter()
            .map(|c| {
                let n = c.len() as f64;
                n / (n + cfg.score_points)
            })
            .collect();
        // Predict every track into this frame.
        let ego = frame
            .ego_motion
            .or_else(|| seg.ego_velocity.map(|v| ego_motion_from_velocity(&v, dt)));
        for t in &mut self.tracks {
            if let Some(m) = &ego {
                t.kf.to_current_frame(m);
            }
            t.kf.predict();
            t.age += 1;
        }
        // Hungarian on −metric; pairs below the threshold dropped.
        let (nt, nd) = (self.tracks.len(), boxes.len());
        let mut sim = DMatrix::<f64>::zeros(nt, nd);
        for (i, t) in self.tracks.iter().enumerate() {
            let tb = t.kf.state_box();
            for (j, b) in boxes.iter().enumerate() {
                sim[(i, j)] = self.metric(&tb, b);
            }
        }
        let cost: Vec<f64> = (0..nt)
            .flat_map(|i| (0..nd).map(move |j| (i, j)))
            .map(|(i, j)| -sim[(i, j)])
            .collect();
        let mut det_track: Vec<Option<usize>> = vec![None; nd];
        for (i, j) in min_cost_assignment(&cost, nt, nd) {
            if sim[(i, j)] >= cfg.threshold {
                det_track[j] = Some(i);
            }
        }
        let mut updated = vec![false; nt];
        for (j, m) in det_track.iter().enumerate() {
            if let Some(i) = *m {
                let t = &mut self.tracks[i];
                t.kf.update(&boxes[j]);
                t.hits += 1;
                t.time_since_update = 0;
                t.score = scores[j];
                updated[i] = true;
            }
        }
        for (i, t) in self.tracks.iter_mut().enumerate() {
            if !updated[i] {
                t.time_since_update += 1;
            }
        }
        let mut cluster_of_track: Vec<Option<usize>> = vec![None; nt];
        for (j, m) in det_track.iter().enumerate() {
            if let Some(i) = *m {
                cluster_of_track[i] = Some(j);
            }
        }
        for (j, b) in boxes.iter().enumerate() {
            if det_track[j].is_none() {
                self.tracks.push(BoxTrack {
                    id: self.next_id,
                    kf: BoxKalman::new(b),
                    hits: 1,
                    age: 0,
                    time_since_update: 0,
                    score: scores[j],
                });
                cluster_of_track.push(Some(j));
                self.next_id += 1;
            }
        }
        // Report, then drop the dead (AB3DMOT's order).
        let mut reports = Vec::new();
        let mut coasting = Vec::new();
        for (i, t) in self.tracks.iter().enumerate() {
            let b = t.kf.state_box();
            let shown = t.time_since_update < cfg.max_age
                && (t.hits >= cfg.min_hits || self.frame_count <= cfg.min_hits);
            if !shown {
                continue;
            }
            let points: Vec<usize> = (0..xyz.len()).filter(|&k| b.contains(xyz[k])).collect();
            if points.is_empty() {
                coasting.push(CoastingTrack {
                    id: t.id,
                    predicted_centroid: b.center,
                    misses: t.time_since_update,
                });
                continue;
            }
            reports.push(TrackReport {
                id: t.id,
                confidence: t.score,
                cluster: cluster_of_track[i].unwrap_or(usize::MAX),
                points,
                centroid: b.center,
                velocity: [t.kf.x[7] / dt, t.kf.x[8] / dt, t.kf.x[9] / dt],
                estimate: b.center,
                hits: t.hits,
                age: t.age,
                confirmed: t.hits >= cfg.min_hits,
            });
        }
        let max_age = cfg.max_age;
        self.tracks.retain(|t| t.time_since_update < max_age);
        // Reports in cluster order (coasting ones last), as the other trackers give them.
        reports.sort_by_key(|r| (r.cluster, r.id));
        for r in &mut reports {
            if r.cluster == usize::MAX {
                r.cluster = clusters.len();
            }
        }
        Ok(FrameResult {
            moving_score: seg.score,
            moving: seg.moving,
            scene_flow: None,
            radial_velocity: seg.radial_velocity,
            clusters,
            tracks: reports,
            coasting,
            ego_velocity: seg.ego_velocity,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bx(x: f64, y: f64, heading: f64, l: f64, w: f64) -> Box3 {
        Box3 {
            center: [x, y, 0.0],
            heading,
            lwh: [l, w, 2.0],
        }
    }

    /// IoU by counting grid samples inside both boxes.
    fn brute_iou(a: &Box3, b: &Box3) -> f64 {
        let (mut ia, mut ib, mut both) = (0u64, 0u64, 0u64);
        let n = 400;
        for i in 0..n {
            for j in 0..n {
                for k in 0..8 {
                    let p = [
                        -6.0 + 12.0 * (i as f64 + 0.5) / n as f64,
                        -6.0 + 12.0 * (j as f64 + 0.5) / n as f64,
                        -2.0 + 4.0 * (k as f64 + 0.5) / 8.0,
                    ];
                    let (x, y) = (a.contains(p), b.contains(p));
                    ia += u64::from(x);
                    ib += u64::from(y);
                    both += u64::from(x && y);
                }
            }
        }
        both as f64 / (ia + ib - both) as f64
    }

    #[test]
    fn oriented_iou_matches_sampling() {
        let cases = [
            (bx(0.0, 0.0, 0.0, 4.0, 2.0), bx(1.0, 0.5, 0.0, 4.0, 2.0)),
            (bx(0.0, 0.0, 0.3, 4.0, 2.0), bx(0.5, -0.4, -0.6, 3.0, 1.5)),
            (bx(0.0, 0.0, 1.2, 2.0, 2.0), bx(0.0, 0.0, 0.4, 2.0, 2.0)),
            (bx(0.0, 0.0, 0.0, 1.0, 1.0), bx(3.0, 0.0, 0.0, 1.0, 1.0)),
        ];
        for (a, b) in cases {
            let (exact, sampled) = (iou_3d(&a, &b), brute_iou(&a, &b));
            assert!((exact - sampled).abs() < 0.01, "{exact} vs {sampled}");
            assert!((iou_3d(&b, &a) - exact).abs() < 1e-12);
        }
        let a = bx(0.0, 0.0, 0.7, 3.0, 1.0);
        assert!((iou_3d(&a, &a) - 1.0).abs() < 1e-12);
        assert!((giou_3d(&a, &a) - 1.0).abs() < 1e-12);
        // Apart, GIoU goes negative with the gap; IoU stays 0.
        let (far, farther) = (bx(2.5, 0.0, 0.0, 1.0, 1.0), bx(5.0, 0.0, 0.0, 1.0, 1.0));
        let b0 = bx(0.0, 0.0, 0.0, 1.0, 1.0);
        assert_eq!(iou_3d(&b0, &far), 0.0);
        assert!(giou_3d(&b0, &farther) < giou_3d(&b0, &far) && giou_3d(&b0, &far) < 0.0);
    }

    #[test]
    fn kalman_steps_by_hand() {
        let b = bx(1.0, 2.0, 0.0, 4.0, 2.0);
        let mut kf = BoxKalman::new(&b);
        kf.predict();
        // Velocities start at 0: the position stays; P grows by Q (10 + 1, 10000 + 0.01) and
        // the position picks up the velocity variance (10 + 10000 + 1).
        assert_eq!((kf.x[0], kf.x[1]), (1.0, 2.0));
        assert!((kf.p[(0, 0)] - 10011.0).abs() < 1e-9, "{}", kf.p[(0, 0)]);
        assert!((kf.p[(0, 7)] - 10000.0).abs() < 1e-9);
        assert!((kf.p[(7, 7)] - 10000.01).abs() < 1e-9);
        assert!((kf.p[(3, 3)] - 11.0).abs() < 1e-9);
        // Update with x = 2: gain on x is P/(P + 1) = 10011/10012, on vx 10000/10012.
        kf.update(&bx(2.0, 2.0, 0.0, 4.0, 2.0));
        assert!(
            (kf.x[0] - (1.0 + 10011.0 / 10012.0)).abs() < 1e-9,
            "{}",
            kf.x[0]
        );
        assert!((kf.x[7] - 10000.0 / 10012.0).abs() < 1e-9, "{}", kf.x[7]);
        assert_eq!(kf.x[1], 2.0);
    }

    #[test]
    fn orientation_correction_takes_the_acute_turn() {
        let mut kf = BoxKalman::new(&bx(0.0, 0.0, 0.1, 4.0, 2.0));
        kf.predict();
        // The detection's front is the other end (θ + π − 0.05): the filter turns its
        // heading by π first and moves by 0.05 rad at most, not by ~π.
        kf.update(&bx(0.0, 0.0, 0.1 + std::f64::consts::PI - 0.05, 4.0, 2.0));
        let expected = within_range(0.1 + std::f64::consts::PI);
        let d = within_range(kf.x[3] - expected).abs();
        assert!(d < 0.06, "heading {} vs {expected}", kf.x[3]);
    }

    /// One object receding at 5 m/s, its cluster of 8 points jittering by ±0.2 m: one id
    /// from the third frame on (`min_hits` 3, reported from the start in the first 3), and
    /// the reported points are the object's.
    #[test]
    fn one_moving_object_keeps_one_id() {
        use crate::dataset::RadarPoint;
        let mut tr = Ab3dmotTracker::new(TrackerConfig::default());
        let mut ids = Vec::new();
        for k in 0..20 {
            let x = 10.0 + 0.5 * k as f32;
            let mut pts: Vec<RadarPoint> = (0..8)
                .map(|i| RadarPoint {
                    x: x + 0.2 * ((i * 7 + k) % 3) as f32 - 0.2,
                    y: 0.3 * (i % 4) as f32 - 0.45,
                    z: 0.2 * (i % 2) as f32,
                    v_r: 5.0,
                    v_r_compensated: 5.0,
                    ..Default::default()
                })
                .collect();
            // Static background far away.
            pts.extend((0..30).map(|i| RadarPoint {
                x: 5.0 + i as f32,
                y: 15.0,
                ..Default::default()
            }));
            let mut input = FrameInput::new(&pts);
            input.new_sequence = k == 0;
            let r = tr.process(&input).unwrap();
            assert_eq!(r.clusters.len(), 1, "frame {k}");
            assert!(r.tracks.len() <= 1);
            if let Some(t) = r.tracks.first() {
                assert!(t.points.iter().all(|&i| i < 8), "frame {k}: {:?}", t.points);
                ids.push(t.id);
            }
        }
        assert_eq!(ids.len(), 20, "reported every frame");
        assert!(ids.iter().all(|&i| i == ids[0]), "{ids:?}");
    }

    #[test]
    fn cluster_box_is_the_minimum_rectangle() {
        // Points of a 4 × 1 m rectangle turned by 30°.
        let a = 30f64.to_radians();
        let (s, c) = a.sin_cos();
        let pts: Vec<[f64; 3]> = [
            (-2.0, -0.5),
            (2.0, -0.5),
            (2.0, 0.5),
            (-2.0, 0.5),
            (0.0, 0.0),
        ]
        .iter()
        .map(|&(u, v)| [10.0 + u * c - v * s, 5.0 + u * s + v * c, 0.2])
        .collect();
        let b = cluster_box(&pts, [0.1, 0.1, 1.5]);
        assert!(
            (b.lwh[0] - 4.0).abs() < 1e-9 && (b.lwh[1] - 1.0).abs() < 1e-9,
            "{b:?}"
        );
        let d = within_range(b.heading - a);
        assert!(
            d.abs() < 1e-9 || (d.abs() - std::f64::consts::PI).abs() < 1e-9,
            "{b:?}"
        );
        assert!((b.center[0] - 10.0).abs() < 1e-9 && (b.center[1] - 5.0).abs() < 1e-9);
        assert_eq!(b.lwh[2], 1.5, "height raised to the minimum");
        // One point: a box of the minimum size around it.
        let one = cluster_box(&[[1.0, 2.0, 0.0]], [1.0, 0.6, 1.5]);
        assert_eq!((one.center, one.lwh), ([1.0, 2.0, 0.0], [1.0, 0.6, 1.5]));
    }
}
