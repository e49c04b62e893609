//! The tracking pipeline: motion segmentation → clustering → association → track management.
//!
//! A [`Tracker`] takes one radar frame at a time ([`FrameInput`]: the points, the ego motion
//! since the previous frame, a new-sequence flag) and returns that frame's [`FrameResult`]
//! (per-point moving score and mask, optional scene flow, clusters as point-index sets, and
//! the tracked objects with id, confidence, points and centroid).
//!
//! [`Pipeline`] is a [`Tracker`] assembled from swappable stages:
//!
//! | stage | trait | classical implementation | reusable RaTrack pieces |
//! |---|---|---|---|
//! | motion segmentation | [`MotionSegmenter`] | [`segmentation::DopplerSegmenter`] (robust ego-velocity fit, \|v_comp\| > threshold) | |
//! | clustering | [`Clusterer`] | [`classical::WeightedDbscanClusterer`] | [`dbscan::Dbscan`] (scikit-learn exact, any feature dimension) |
//! | affinity | [`association::AffinityModel`] | [`association::MotionAffinity`] | |
//! | matching | [`assignment::Matcher`] | [`sinkhorn::SinkhornMatcher`], [`assignment::HungarianMatcher`] | [`sinkhorn::log_optimal_transport`], [`sinkhorn::mutual_best`], [`sinkhorn::SinkhornMatcher::RATRACK`] |
//! | track management | [`management::TrackManager`] | [`management::CoastingManager`] | [`management::RatrackManager`] |
//!
//! The RaTrack network (`crate::model`) computes its own segmentation, flow, per-point features
//! and affinity matrix, then reuses [`dbscan::Dbscan::fit`] on its 8-d features,
//! [`sinkhorn::SinkhornMatcher::RATRACK`] on its affinity matrix and
//! [`management::RatrackManager`] for ids and confidences (it stores each object's 141-d vector
//! in [`management::Detection::embedding`] and reads the previous ones back from
//! [`management::TrackManager::tracks`]). The tools choose and build a tracker in
//! `crate::pipeline` (`build_tracker`), the layer above this one.
//!
//! Frame conventions: everything is in the current frame's radar coordinates (x forward, y
//! left, z up). `ego_motion` is `T_prev←curr`: it maps a point of the current radar frame into
//! the previous radar frame (so a vehicle driving forward 1 m gives a translation of +1 m in x).

pub mod ab3dmot;
pub mod assignment;
pub mod association;
pub mod classical;
pub mod config;
pub mod dbscan;
pub mod features;
pub mod id_keeping;
pub mod management;
pub mod results;
pub mod segmentation;
pub mod sinkhorn;

use nalgebra::{DMatrix, Matrix4};
use serde::{Deserialize, Serialize};

use crate::dataset::RadarPoint;
pub use assignment::{HungarianMatcher, Matcher};
pub use association::{AffinityModel, MotionAffinity};
pub use config::{TrackerConfig, TrackerKind};
pub use dbscan::{Dbscan, DbscanResult};
pub use management::{
    CoastingManager, CoastingTrack, Detection, RatrackManager, Track, TrackManager, TrackReport,
};
pub use sinkhorn::SinkhornMatcher;

/// Errors of the tracking stage.
#[derive(Debug, thiserror::Error)]
pub enum TrackerError {
    #[error("tracker config {origin}: {message}")]
    Config { origin: String, message: String },
    #[error(transparent)]
    Dbscan(#[from] dbscan::DbscanError),
    #[error("tracker '{0}' is not available: {1}")]
    Unavailable(String, String),
    #[error("tracker: {0}")]
    Other(String),
}

/// One frame handed to a tracker.
#[derive(Debug, Clone, Copy)]
pub struct FrameInput<'a> {
    pub points: &'a [RadarPoint],
    /// `T_prev←curr` (see the module docs); `None` when unknown (e.g. a missing pose): the
    /// classical tracker then uses the ego velocity it estimates from the Doppler.
    pub ego_motion: Option<Matrix4<f64>>,
    /// True at the first frame of a clip: the tracker drops its state (not its id counter).
    pub new_sequence: bool,
    /// Seconds since the previous frame; `None` = the config's default (0.1 s).
    pub dt_s: Option<f64>,
}

impl<'a> FrameInput<'a> {
    /// A frame with no ego motion, not a new sequence, default dt.
    pub fn new(points: &'a [RadarPoint]) -> Self {
        Self {
            points,
            ego_motion: None,
            new_sequence: false,
            dt_s: None,
        }
    }
}

/// Output of the motion-segmentation stage.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Segmentation {
    /// Per point, in [0, 1].
    pub score: Vec<f32>,
    /// Per point: moving (these points are clustered).
    pub moving: Vec<bool>,
    /// Per point scene flow (m per frame), when the segmenter predicts it.
    pub flow: Option<Vec<[f32; 3]>>,
    /// Per point ego-compensated radial velocity (m/s) the segmenter used.
    pub radial_velocity: Vec<f32>,
    /// Ego velocity estimated from the frame (m/s, radar frame), when available.
    pub ego_velocity: Option<[f64; 3]>,
    /// True when the file's `v_r_compensated` was replaced by the re-estimated compensation.
    pub used_estimated_compensation: bool,
}

/// Everything a tracker outputs for one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct FrameResult {
    /// Per point moving score in [0, 1].
    pub moving_score: Vec<f32>,
    /// Per point moving mask: the segmenter's, plus the points a clusterer added to a moving
    /// object (`clustering.absorb_radius_m`).
    pub moving: Vec<bool>,
    /// Per point scene flow (m per frame), when the tracker predicts it.
    pub scene_flow: Option<Vec<[f32; 3]>>,
    /// Per point ego-compensated radial velocity (m/s).
    pub radial_velocity: Vec<f32>,
    /// Clusters (detected objects) as ascending point-index sets, in cluster order.
    pub clusters: Vec<Vec<usize>>,
    /// Tracked objects of this frame, in cluster order.
    pub tracks: Vec<TrackReport>,
    /// Tracks alive but not seen this frame.
    pub coasting: Vec<CoastingTrack>,
    /// Ego velocity estimated from the frame (m/s).
    pub ego_velocity: Option<[f64; 3]>,
}

/// A frame-by-frame tracker.
pub trait Tracker: Send {
    /// Short name (`classical`, `ratrack`).
    fn name(&self) -> &str;
    /// The configuration it runs with (echoed into outputs).
    fn config(&self) -> &TrackerConfig;
    /// Process the next frame.
    fn process(&mut self, frame: &FrameInput) -> Result<FrameResult, TrackerError>;
    /// Drop all state, as at a new sequence.
    fn reset(&mut self);
}

/// Stage 1: per-point motion.
pub trait MotionSegmenter: Send {
    fn segment(&mut self, frame: &FrameInput) -> Result<Segmentation, TrackerError>;
}

/// Stage 2: clusters of moving points (ascending point indices, in cluster order).
pub trait Clusterer: Send {
    fn cluster(
        &self,
        frame: &FrameInput,
        seg: &Segmentation,
    ) -> Result<Vec<Vec<usize>>, TrackerError>;
}

/// A [`Tracker`] made of the four stages.
pub struct Pipeline {
    pub name: String,
    pub config: TrackerConfig,
    pub segmenter: Box<dyn MotionSegmenter>,
    pub clusterer: Box<dyn Clusterer>,
    pub affinity: Box<dyn AffinityModel>,
    pub matcher: Box<dyn Matcher + Send>,
    pub manager: Box<dyn TrackManager>,
    /// Splits merged clusters and re-admits Doppler dropouts (`[id_keeping]`).
    pub id_keeper: id_keeping::IdKeeper,
}

/// The frame's time step: its own when valid, else `management.default_dt_s`.
pub(crate) fn frame_dt(frame: &FrameInput, cfg: &TrackerConfig) -> f64 {
    frame
        .dt_s
        .filter(|d| d.is_finite() && *d > 0.0)
        .unwrap_or(cfg.management.default_dt_s)
}

/// Stages 1 and 2: the segmentation and the clusters of its moving points. A clusterer may
/// add points the segmenter left static (`clustering.absorb_radius_m`): they belong to a
/// moving object, so the returned mask says moving.
pub(crate) fn segment_and_cluster(
    frame: &FrameInput,
    segmenter: &mut dyn MotionSegmenter,
    clusterer: &dyn Clusterer,
) -> Result<(Segmentation, Vec<Vec<usize>>), TrackerError> {
    let mut seg = segmenter.segment(frame)?;
    let clusters = clusterer.cluster(frame, &seg)?;
    for &i in clusters.iter().flatten() {
        if let Some(m) = seg.moving.get_mut(i) {
            *m = true;
        }
    }
    Ok((seg, clusters))
}

/// `T_prev←curr` for a sensor that moved `v·dt` without turning.
pub fn ego_motion_from_velocity(v: &[f64; 3], dt: f64) -> Matrix4<f64> {
    let mut t = Matrix4::identity();
    for k in 0..3 {
        t[(k, 3)] = v[k] * dt;
    }
    t
}

/// The detection of the points `idx` (ascending) of a frame.
fn detection(frame: &FrameInput, idx: &[usize], seg: &Segmentation) -> Detection {
    Detection {
        points: idx.to_vec(),
        features: features::cluster_features(
            frame.points,
            idx,
            &seg.radial_velocity,
            seg.flow.as_deref(),
        ),
        embedding: Vec::new(),
    }
}

impl Pipeline {
    /// Doppler dropouts (`id_keeping.readmit_static`): the static points near an unmatched
    /// track crossing the beam become its detection, appended after the clusters and matched
    /// to it when the affinity passes the matcher's gate; their points count as moving.
    /// Returns the ids that live on re-admitted points this frame and those matched to a
    /// cluster, for [`id_keeping::IdKeeper::end_frame`].
    fn readmit_dropouts(
        &self,
        frame: &FrameInput,
        seg: &mut Segmentation,
        min_hits: u32,
        associated: &mut MergedDetections,
    ) -> (Vec<u64>, Vec<u64>) {
        let (detections, matches, aff, clusters) = associated;
        let tracks = self.manager.tracks();
        let mut matched = vec![false; tracks.len()];
        for &i in matches.iter().flatten() {
            if let Some(m) = matched.get_mut(i) {
                *m = true;
            }
        }
        let mut taken = vec![false; frame.points.len()];
        for &p in detections.iter().flat_map(|d| &d.points) {
            if let Some(t) = taken.get_mut(p) {
                *t = true;
            }
        }
        let matched_ids: Vec<u64> = matches
            .iter()
            .flatten()
            .filter_map(|&i| tracks.get(i).map(|t| t.id))
            .collect();
        let re = self
            .id_keeper
            .readmit(frame, seg, tracks, min_hits, &matched, &taken);
        let new: Vec<Detection> = re
            .iter()
            .map(|r| detection(frame, &r.points, seg))
            .collect();
        let extra = self.affinity.affinity(tracks, &new);
        let mut readmitted_ids = Vec::new();
        let mut cols: Vec<usize> = Vec::new();
        matches.resize(detections.len(), None);
        for (k, (r, d)) in re.iter().zip(new).enumerate() {
            if extra[(r.track, k)] < self.config.association.min_affinity {
                continue;
            }
            for &p in &d.points {
                if let Some(m) = seg.moving.get_mut(p) {
                    *m = true;
                }
            }
            readmitted_ids.push(tracks[r.track].id);
            matches.push(Some(r.track));
            clusters.push(d.points.clone());
            detections.push(d);
            cols.push(k);
        }
        if !cols.is_empty() {
            let n0 = aff.ncols();
            let mut grown = DMatrix::zeros(aff.nrows(), n0 + cols.len());
            grown.columns_mut(0, n0).copy_from(aff);
            for (c, &k) in cols.iter().enumerate() {
                grown.set_column(n0 + c, &extra.column(k));
            }
            *aff = grown;
        }
        (readmitted_ids, matched_ids)
    }
}

impl Tracker for Pipeline {
    fn name(&self) -> &str {
        &self.name
    }
    fn config(&self) -> &TrackerConfig {
        &self.config
    }
    fn reset(&mut self) {
        self.manager.reset();
        self.id_keeper.reset();
    }

    fn process(&mut self, frame: &FrameInput) -> Result<FrameResult, TrackerError> {
        if frame.new_sequence && self.config.management.reset_on_new_sequence {
            self.manager.reset();
            self.id_keeper.reset();
        }
        let dt = frame_dt(frame, &self.config);
        let (mut seg, clusters) =
            segment_and_cluster(frame, self.segmenter.as_mut(), self.clusterer.as_ref())?;
        let ego = frame
            .ego_motion
            .or_else(|| seg.ego_velocity.map(|v| ego_motion_from_velocity(&v, dt)));
        self.manager.begin_frame(ego.as_ref(), dt);
        let min_hits = self.config.management.confirmed_hits();
        let p = frame.points;
        let clusters = self.id_keeper.split_merged(
            |i| p[i].xyz(),
            self.manager.tracks(),
            min_hits,
            self.config.clustering.min_cluster_points,
            clusters,
        );
        let detections: Vec<Detection> =
            clusters.iter().map(|c| detection(frame, c, &seg)).collect();
        let aff: DMatrix<f64> = self.affinity.affinity(self.manager.tracks(), &detections);
        let matches = self.matcher.match_affinity(&aff);
        let a = &self.config.association;
        let mut associated = if a.merge_gap_m > 0.0 {
            merge_fragments(
                frame,
                &seg,
                detections,
                matches,
                aff,
                a.merge_gap_m,
                a.merge_velocity_mps,
            )
        } else {
            (detections, matches, aff, clusters)
        };
        let readmitted = self
            .id_keeper
            .cfg
            .readmit_static
            .then(|| self.readmit_dropouts(frame, &mut seg, min_hits, &mut associated));
        let (detections, matches, aff, clusters) = associated;
        let tracks = self.manager.update(detections, &matches, &aff);
        if let Some((readmitted_ids, matched_ids)) = readmitted {
            let alive: Vec<u64> = self.manager.tracks().iter().map(|t| t.id).collect();
            self.id_keeper
                .end_frame(&readmitted_ids, &matched_ids, &alive);
        }
        Ok(FrameResult {
            moving_score: seg.score,
            moving: seg.moving,
            scene_flow: seg.flow,
            radial_velocity: seg.radial_velocity,
            clusters,
            tracks,
            coasting: self.manager.coasting(),
            ego_velocity: seg.ego_velocity,
        })
    }
}

/// Detections, matches, affinity columns and clusters after [`merge_fragments`].
pub type MergedDetections = (
    Vec<Detection>,
    Vec<Option<usize>>,
    DMatrix<f64>,
    Vec<Vec<usize>>,
);

/// Merge each unmatched detection into the matched detection whose points come closest (gap
/// <= `gap_m`, mean compensated radial velocities within `dv_mps`); returns the detections,
/// matches, affinity columns and clusters without the merged fragments (cluster order kept).
pub fn merge_fragments(
    frame: &FrameInput,
    seg: &Segmentation,
    mut detections: Vec<Detection>,
    matches: Vec<Option<usize>>,
    aff: DMatrix<f64>,
    gap_m: f64,
    dv_mps: f64,
) -> MergedDetections {
    let n = detections.len();
    let xyz = |i: usize| {
        let p = &frame.points[i];
        [p.x as f64, p.y as f64, p.z as f64]
    };
    let gap2 = |a: &[usize], b: &[usize]| {
        let mut best = f64::INFINITY;
        for &i in a {
            let p = xyz(i);
            for &j in b {
                let q = xyz(j);
                let d = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2);
                best = best.min(d);
            }
        }
        best
    };
    let mut into: Vec<Option<usize>> = vec![None; n];
    for j in 0..n {
        if matches.get(j).copied().flatten().is_some() {
            continue;
        }
        let mut best: Option<(usize, f64)> = None;
        for k in 0..n {
            if matches.get(k).copied().flatten().is_none() {
                continue;
            }
            let dv =
                (detections[j].features.mean_v_comp - detections[k].features.mean_v_comp).abs();
            if dv > dv_mps {
                continue;
            }
            let g = gap2(&detections[j].points, &detections[k].points);
            if g <= gap_m * gap_m && best.is_none_or(|(_, bg)| g < bg) {
                best = Some((k, g));
            }
        }
        into[j] = best.map(|(k, _)| k);
    }
    if into.iter().all(Option::is_none) {
        let clusters = detections.iter().map(|d| d.points.clone()).collect();
        return (detections, matches, aff, clusters);
    }
    for j in 0..n {
        if let Some(k) = into[j] {
            let pts = std::mem::take(&mut detections[j].points);
            detections[k].points.extend(pts);
        }
    }
    let keep: Vec<usize> = (0..n).filter(|&j| into[j].is_none()).collect();
    let mut out = Vec::with_capacity(keep.len());
    for &j in &keep {
        let mut d = std::mem::take(&mut detections[j]);
        if into.contains(&Some(j)) {
            d.points.sort_unstable();
            d.features = features::cluster_features(
                frame.points,
                &d.points,
                &seg.radial_velocity,
                seg.flow.as_deref(),
            );
        }
        out.push(d);
    }
    let new_matches = keep
        .iter()
        .map(|&j| matches.get(j).copied().flatten())
        .collect();
    let new_aff = aff.select_columns(keep.iter());
    let clusters = out.iter().map(|d| d.points.clone()).collect();
    (out, new_matches, new_aff, clusters)
}
