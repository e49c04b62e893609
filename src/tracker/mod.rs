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
//! [`management::TrackManager::tracks`]). It plugs into the replay tool through
//! [`build_tracker`].
//!
//! Frame conventions: everything is in the current frame's radar coordinates (x forward, y
//! left, z up). `ego_motion` is `T_prev←curr`: it maps a point of the current radar frame into
//! the previous radar frame (so a vehicle driving forward 1 m gives a translation of +1 m in x).

pub mod assignment;
pub mod association;
pub mod classical;
pub mod config;
pub mod dbscan;
pub mod features;
pub mod management;
pub mod segmentation;
pub mod sinkhorn;

use nalgebra::{DMatrix, Matrix4};
use serde::{Deserialize, Serialize};
use std::path::Path;

use crate::dataset::RadarPoint;
pub use assignment::{HungarianMatcher, Matcher};
pub use association::{AffinityModel, MotionAffinity};
pub use config::{TrackerConfig, TrackerKind};
pub use dbscan::{Dbscan, DbscanResult};
pub use management::{CoastingManager, CoastingTrack, Detection, RatrackManager, Track, TrackManager, TrackReport};
pub use sinkhorn::SinkhornMatcher;

/// Errors of the tracking stage.
#[derive(Debug, thiserror::Error)]
pub enum TrackerError {
    #[error("tracker config {origin}: {message}")]
    Config { origin: String, message: String },
    #[error(transparent)]
    Dbscan(#[from] dbscan::DbscanError),
    #[error("tracker '{0}' is not available yet: {1}")]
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
        Self { points, ego_motion: None, new_sequence: false, dt_s: None }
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
    /// Per point moving mask.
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
    fn cluster(&self, frame: &FrameInput, seg: &Segmentation) -> Result<Vec<Vec<usize>>, TrackerError>;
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
}

/// `T_prev←curr` for a sensor that moved `v·dt` without turning.
pub fn ego_motion_from_velocity(v: &[f64; 3], dt: f64) -> Matrix4<f64> {
    let mut t = Matrix4::identity();
    for k in 0..3 {
        t[(k, 3)] = v[k] * dt;
    }
    t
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
    }

    fn process(&mut self, frame: &FrameInput) -> Result<FrameResult, TrackerError> {
        if frame.new_sequence && self.config.management.reset_on_new_sequence {
            self.manager.reset();
        }
        let dt = frame.dt_s.filter(|d| d.is_finite() && *d > 0.0).unwrap_or(self.config.management.default_dt_s);
        let seg = self.segmenter.segment(frame)?;
        let clusters = self.clusterer.cluster(frame, &seg)?;
        let detections: Vec<Detection> = clusters
            .iter()
            .map(|idx| Detection {
                points: idx.clone(),
                features: features::cluster_features(frame.points, idx, &seg.radial_velocity, seg.flow.as_deref()),
                embedding: Vec::new(),
            })
            .collect();
        let ego = frame.ego_motion.or_else(|| seg.ego_velocity.map(|v| ego_motion_from_velocity(&v, dt)));
        self.manager.begin_frame(ego.as_ref(), dt);
        let aff: DMatrix<f64> = self.affinity.affinity(self.manager.tracks(), &detections);
        let matches = self.matcher.match_affinity(&aff);
        let tracks = self.manager.update(detections, &matches, &aff);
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

/// Options for [`build_tracker`] beyond the config.
#[derive(Debug, Clone, Default)]
pub struct TrackerOptions<'a> {
    /// Weights file of a learned tracker.
    pub weights: Option<&'a Path>,
}

/// The constructor hook per tracker kind, used by `ratrack-replay --tracker`.
///
/// `classical` needs no weights. `ratrack` is the RaTrack network: its constructor lives in
/// `crate::model` and is wired in here by the model engineer (replace the `Unavailable`
/// error with e.g. `crate::model::RatrackTracker::new(cfg, weights)`).
pub fn build_tracker(
    kind: TrackerKind,
    cfg: TrackerConfig,
    opts: &TrackerOptions,
) -> Result<Box<dyn Tracker>, TrackerError> {
    match kind {
        TrackerKind::Classical => Ok(Box::new(classical::classical_tracker(cfg))),
        TrackerKind::Ratrack => {
            let weights = opts.weights.ok_or_else(|| {
                TrackerError::Unavailable("ratrack".into(), "the RaTrack network needs a weights file (--weights FILE)".into())
            })?;
            let t = crate::model::RatrackNetTracker::from_config(weights, cfg).map_err(|e| TrackerError::Other(e.to_string()))?;
            Ok(Box::new(t))
        }
    }
}
