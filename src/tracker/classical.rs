//! The weight-free classical tracker: Doppler motion segmentation, weighted DBSCAN, motion
//! affinity, Sinkhorn (or Hungarian) matching, coasting (or RaTrack) track management.

use super::assignment::{HungarianMatcher, Matcher};
use super::association::MotionAffinity;
use super::config::{ClusteringConfig, ManagementMode, MatcherKind, TrackerConfig};
use super::dbscan::{clusters_from_labels, Dbscan};
use super::management::{CoastingManager, RatrackManager, TrackManager};
use super::segmentation::DopplerSegmenter;
use super::sinkhorn::SinkhornMatcher;
use super::{Clusterer, FrameInput, Pipeline, Segmentation, TrackerError};

/// DBSCAN over the moving points' `[w_x·x, w_y·y, w_z·z, w_v·v_comp]`.
#[derive(Debug, Clone)]
pub struct WeightedDbscanClusterer {
    pub cfg: ClusteringConfig,
}

impl Clusterer for WeightedDbscanClusterer {
    fn cluster(&self, frame: &FrameInput, seg: &Segmentation) -> Result<Vec<Vec<usize>>, TrackerError> {
        let c = &self.cfg;
        let w = c.position_weights;
        let idx: Vec<usize> = (0..frame.points.len()).filter(|&i| seg.moving.get(i).copied().unwrap_or(false)).collect();
        let feats: Vec<[f64; 4]> = idx
            .iter()
            .map(|&i| {
                let p = &frame.points[i];
                let v = seg.radial_velocity.get(i).copied().unwrap_or(p.v_r_compensated) as f64;
                [p.x as f64 * w[0], p.y as f64 * w[1], p.z as f64 * w[2], v * c.velocity_weight]
            })
            .collect();
        let r = Dbscan::new(c.eps, c.min_samples)?.fit(&feats)?;
        Ok(clusters_from_labels(&r.labels, r.n_clusters)
            .into_iter()
            .filter(|cl| cl.len() >= c.min_cluster_points.max(1))
            .map(|cl| cl.into_iter().map(|k| idx[k]).collect())
            .collect())
    }
}

/// The matcher a config asks for.
pub fn matcher_from_config(cfg: &TrackerConfig) -> Box<dyn Matcher + Send> {
    let a = &cfg.association;
    match a.matcher {
        MatcherKind::Sinkhorn => Box::new(SinkhornMatcher {
            dustbin_score: a.dustbin_score,
            iterations: a.sinkhorn_iterations,
            tolerance: a.sinkhorn_tolerance,
            temperature: a.temperature,
            min_affinity: a.min_affinity,
        }),
        MatcherKind::Hungarian => Box::new(HungarianMatcher { min_affinity: a.min_affinity }),
    }
}

/// The track manager a config asks for.
pub fn manager_from_config(cfg: &TrackerConfig) -> Box<dyn TrackManager> {
    match cfg.management.mode {
        ManagementMode::Ratrack => Box::new(RatrackManager::new()),
        ManagementMode::Coasting => Box::new(CoastingManager::new(cfg.management.clone())),
    }
}

/// The classical tracker for a config.
pub fn classical_tracker(cfg: TrackerConfig) -> Pipeline {
    Pipeline {
        name: "classical".into(),
        segmenter: Box::new(DopplerSegmenter::new(cfg.segmentation.clone())),
        clusterer: Box::new(WeightedDbscanClusterer { cfg: cfg.clustering.clone() }),
        affinity: Box::new(MotionAffinity::new(cfg.association.clone())),
        matcher: matcher_from_config(&cfg),
        manager: manager_from_config(&cfg),
        config: cfg,
    }
}
