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

impl WeightedDbscanClusterer {
    /// The moving points' indices and their DBSCAN features `[w_x·x, w_y·y, w_z·z, w_v·v]`
    /// (v: the segmentation's radial velocity, else the file's compensated one), in point
    /// order: exactly what [`Clusterer::cluster`] hands to [`Dbscan::fit`].
    pub fn features(&self, frame: &FrameInput, seg: &Segmentation) -> (Vec<usize>, Vec<[f64; 4]>) {
        let c = &self.cfg;
        let w = c.position_weights;
        let idx: Vec<usize> = (0..frame.points.len())
            .filter(|&i| seg.moving.get(i).copied().unwrap_or(false))
            .collect();
        let feats: Vec<[f64; 4]> = idx
            .iter()
            .map(|&i| {
                let p = &frame.points[i];
                let v = seg
                    .radial_velocity
                    .get(i)
                    .copied()
                    .unwrap_or(p.v_r_compensated) as f64;
                [
                    p.x as f64 * w[0],
                    p.y as f64 * w[1],
                    p.z as f64 * w[2],
                    v * c.velocity_weight,
                ]
            })
            .collect();
        (idx, feats)
    }
}

impl Clusterer for WeightedDbscanClusterer {
    fn cluster(
        &self,
        frame: &FrameInput,
        seg: &Segmentation,
    ) -> Result<Vec<Vec<usize>>, TrackerError> {
        let c = &self.cfg;
        let w = c.position_weights;
        let (idx, feats) = self.features(frame, seg);
        let r = Dbscan::new(c.eps, c.min_samples)?.fit(&feats)?;
        let mut clusters: Vec<Vec<usize>> = clusters_from_labels(&r.labels, r.n_clusters)
            .into_iter()
            .filter(|cl| cl.len() >= c.min_cluster_points.max(1))
            .map(|cl| cl.into_iter().map(|k| idx[k]).collect())
            .collect();
        if c.max_azimuth_deg > 0.0 {
            let lim = c.max_azimuth_deg.to_radians();
            clusters.retain(|cl| {
                let (mut x, mut y) = (0.0f64, 0.0f64);
                for &i in cl {
                    x += frame.points[i].x as f64;
                    y += frame.points[i].y as f64;
                }
                y.atan2(x).abs() <= lim
            });
        }
        if c.absorb_radius_m > 0.0 && !clusters.is_empty() {
            let p = frame.points;
            absorb_nearby(p.len(), |i| p[i].xyz(), &mut clusters, w, c.absorb_radius_m);
        }
        Ok(clusters)
    }
}

/// Add every point not in a cluster to the cluster with the nearest member point, if that
/// point is within `radius` (weighted xyz). Only the original members attract points, so a
/// cluster cannot creep along a wall; the clusters stay ascending. `xyz(i)` is point `i` of
/// the `n` points of the frame (the RaTrack network's option `network.absorb_radius_m` uses
/// the same rule).
pub(crate) fn absorb_nearby(
    n: usize,
    xyz: impl Fn(usize) -> [f32; 3],
    clusters: &mut [Vec<usize>],
    w: [f64; 3],
    radius: f64,
) {
    let pos = |i: usize| {
        let p = xyz(i);
        [p[0] as f64 * w[0], p[1] as f64 * w[1], p[2] as f64 * w[2]]
    };
    let mut taken = vec![false; n];
    let mut members: Vec<(usize, [f64; 3])> = Vec::new();
    for (c, cl) in clusters.iter().enumerate() {
        for &i in cl {
            if i < n {
                taken[i] = true;
                members.push((c, pos(i)));
            }
        }
    }
    let r2 = radius * radius;
    let mut added = false;
    for (i, _) in taken.iter().enumerate().filter(|(_, t)| !**t) {
        let q = pos(i);
        let mut best: Option<(usize, f64)> = None;
        for &(c, m) in &members {
            let d = (q[0] - m[0]).powi(2) + (q[1] - m[1]).powi(2) + (q[2] - m[2]).powi(2);
            if d <= r2 && best.is_none_or(|(_, bd)| d < bd) {
                best = Some((c, d));
            }
        }
        if let Some((c, _)) = best {
            clusters[c].push(i);
            added = true;
        }
    }
    if added {
        for cl in clusters.iter_mut() {
            cl.sort_unstable();
        }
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
        MatcherKind::Hungarian => Box::new(HungarianMatcher {
            min_affinity: a.min_affinity,
        }),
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
        clusterer: Box::new(WeightedDbscanClusterer {
            cfg: cfg.clustering.clone(),
        }),
        affinity: Box::new(MotionAffinity::new(cfg.association.clone())),
        matcher: matcher_from_config(&cfg),
        manager: manager_from_config(&cfg),
        id_keeper: super::id_keeping::IdKeeper::new(cfg.id_keeping.clone()),
        config: cfg,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::RadarPoint;

    fn pt(x: f32, y: f32, v: f32) -> RadarPoint {
        RadarPoint {
            x,
            y,
            v_r_compensated: v,
            ..Default::default()
        }
    }

    #[test]
    fn absorb_adds_only_near_points_to_the_nearest_cluster() {
        // Two moving clusters; a static point beside each, one far away, one between.
        let pts = [
            pt(10.0, 0.0, 2.0),
            pt(10.3, 0.0, 2.0),
            pt(10.6, 0.2, 0.0), // 0.36 m from point 1: joins cluster 0
            pt(20.0, 0.0, 2.0),
            pt(20.2, 0.0, 2.0),
            pt(20.2, 0.4, 0.0), // joins cluster 1
            pt(15.0, 0.0, 0.0), // far from both
        ];
        let xyz = |i: usize| pts[i].xyz();
        let mut clusters = vec![vec![0, 1], vec![3, 4]];
        absorb_nearby(pts.len(), xyz, &mut clusters, [1.0, 1.0, 0.5], 0.5);
        assert_eq!(clusters, vec![vec![0, 1, 2], vec![3, 4, 5]]);
        // Off at radius 0.1.
        let mut c = vec![vec![0, 1], vec![3, 4]];
        absorb_nearby(pts.len(), xyz, &mut c, [1.0, 1.0, 0.5], 0.1);
        assert_eq!(c, vec![vec![0, 1], vec![3, 4]]);
    }

    #[test]
    fn region_of_interest_drops_wide_azimuth_clusters() {
        // Two moving pairs: one straight ahead, one at 45 degrees.
        let pts = vec![
            pt(10.0, 0.0, 2.0),
            pt(10.2, 0.0, 2.0),
            pt(10.0, 10.0, 2.0),
            pt(10.2, 10.0, 2.0),
        ];
        let frame = FrameInput::new(&pts);
        let seg = Segmentation {
            moving: vec![true; 4],
            radial_velocity: vec![2.0; 4],
            ..Default::default()
        };
        let mut cfg = ClusteringConfig::default();
        let all = WeightedDbscanClusterer { cfg: cfg.clone() }
            .cluster(&frame, &seg)
            .unwrap();
        assert_eq!(all.len(), 2);
        cfg.max_azimuth_deg = 32.0;
        let roi = WeightedDbscanClusterer { cfg }
            .cluster(&frame, &seg)
            .unwrap();
        assert_eq!(roi, vec![vec![0, 1]]);
    }
}
