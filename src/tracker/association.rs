//! Affinity between live tracks and the current frame's clusters.
//!
//! An [`AffinityModel`] fills the m×n matrix (rows = [`super::TrackManager::tracks`] in
//! order, columns = detections in order) with values in [0, 1], higher = more likely the same
//! object: exactly the shape of RaTrack's `aff_mat`, so the same matchers and track rules apply
//! to a learned affinity. [`MotionAffinity`] is the classical one.

use nalgebra::DMatrix;

use super::config::AssociationConfig;
use super::management::{Detection, Track};

/// Builds the affinity matrix (see the module docs).
pub trait AffinityModel: Send {
    fn affinity(&self, tracks: &[Track], detections: &[Detection]) -> DMatrix<f64>;
}

/// Classical affinity: agreement of the cluster centroid with the track's constant-velocity
/// prediction and of the cluster's mean compensated radial velocity with the track's last one:
///
/// `a = exp(−½ (d²/σ_pos² + Δv²/σ_vel²))`, and 0 when `d > gate_distance_m`,
///
/// where d is the Euclidean distance between the cluster centroid and the predicted centroid
/// (both in the current radar frame) and Δv the difference of the mean compensated radial
/// velocities.
#[derive(Debug, Clone)]
pub struct MotionAffinity {
    pub cfg: AssociationConfig,
}

impl MotionAffinity {
    pub fn new(cfg: AssociationConfig) -> Self {
        Self { cfg }
    }

    /// Affinity of one (track, detection) pair.
    pub fn pair(&self, t: &Track, d: &Detection) -> f64 {
        let c = &d.features.centroid;
        let dx = c[0] - t.centroid[0];
        let dy = c[1] - t.centroid[1];
        let dz = c[2] - t.centroid[2];
        let d2 = dx * dx + dy * dy + dz * dz;
        if !(d2.sqrt() <= self.cfg.gate_distance_m) {
            return 0.0;
        }
        let dv = d.features.mean_v_comp - t.features.mean_v_comp;
        let sp = self.cfg.position_sigma_m;
        let sv = self.cfg.velocity_sigma_mps;
        let e = 0.5 * (d2 / (sp * sp) + dv * dv / (sv * sv));
        let a = (-e).exp();
        if a.is_finite() {
            a
        } else {
            0.0
        }
    }
}

impl AffinityModel for MotionAffinity {
    fn affinity(&self, tracks: &[Track], detections: &[Detection]) -> DMatrix<f64> {
        DMatrix::from_fn(tracks.len(), detections.len(), |i, j| self.pair(&tracks[i], &detections[j]))
    }
}
