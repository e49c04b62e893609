//! Id keeping for the classical tracker through the two ways Doppler clustering loses an
//! object for a while:
//!
//! * **Merged clusters.** Two objects closer than DBSCAN's `eps` (pedestrians walking side by
//!   side, a cyclist passing a pedestrian) become one cluster: one track takes it, the other
//!   coasts, dies after `max_age` frames and comes back with a new id when they separate.
//!   [`IdKeeper::split_merged`] runs before matching: a cluster that covers the predictions of
//!   two or more confirmed tracks matched in the previous frame is split by assigning each
//!   point to the nearest prediction (in the ground plane), and matching then sees one
//!   sub-cluster per track.
//! * **Doppler dropouts.** An object moving across the beam has almost no radial velocity, so
//!   the segmenter calls its points static and no cluster exists. [`IdKeeper::readmit`] runs
//!   after matching: for a confirmed track left unmatched whose predicted motion is mostly
//!   tangential (so a dropout is what the radar should show), the static points inside a gate
//!   around its prediction become that track's detection, for at most
//!   `readmit_max_frames` consecutive frames.
//!
//! Each has its own flag in `[id_keeping]`; [`super::TrackerConfig::ratrack_rules`] (the
//! original's association and track rules) turns both off, while `--management ratrack` alone
//! keeps them (every live track counts as confirmed there). The defaults come from the synthetic train
//! clips (README, "Id keeping"): the split is on (it raised sAMOTA and HOTA there), the
//! re-admission is off (no gain there: synthetic objects seldom lose every Doppler return, and
//! the static points in a gate were as often clutter as the object).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::management::Track;
use super::{FrameInput, Segmentation};

/// `[id_keeping]` of the tracker config (the classical tracker only).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IdKeepingConfig {
    /// Split a cluster that covers the predictions of several confirmed tracks (each matched
    /// in the previous frame) by nearest prediction.
    pub split_merged: bool,
    /// A prediction is covered by a cluster when one of the cluster's points is within this
    /// ground-plane distance of it (m).
    pub split_gate_m: f64,
    /// Predictions closer together than this (m) are one object seen twice, not two objects:
    /// the track with fewer hits does not claim a share of the cluster.
    pub split_min_separation_m: f64,
    /// Give a confirmed, unmatched track the static points near its prediction while its
    /// predicted motion is mostly across the beam (off by default, see the module docs).
    pub readmit_static: bool,
    /// Gate around the prediction (m, ground plane), widened by the spread of the track's last
    /// cluster (√(σx² + σy²)).
    pub readmit_gate_m: f64,
    /// Fewest static points in the gate for a re-admission.
    pub readmit_min_points: usize,
    /// A re-admission needs the predicted radial speed |v·û| below this (m/s): a track moving
    /// along the beam would show Doppler, so its absence means the object stopped or left.
    pub readmit_max_radial_mps: f64,
    /// ... and the predicted ground speed at least this (m/s): an object that stopped is
    /// static for good, not crossing the beam.
    pub readmit_min_speed_mps: f64,
    /// Most consecutive frames a track may live on re-admitted points alone.
    pub readmit_max_frames: u32,
}

impl Default for IdKeepingConfig {
    fn default() -> Self {
        Self {
            split_merged: true,
            split_gate_m: 0.5,
            split_min_separation_m: 0.6,
            readmit_static: false,
            readmit_gate_m: 0.5,
            readmit_min_points: 2,
            readmit_max_radial_mps: 0.6,
            readmit_min_speed_mps: 0.5,
            readmit_max_frames: 20,
        }
    }
}

impl IdKeepingConfig {
    /// Both mechanisms off (RaTrack's rules, or the tracker before this stage existed).
    pub fn off() -> Self {
        Self {
            split_merged: false,
            readmit_static: false,
            ..Self::default()
        }
    }

    /// Range checks; the error names the key.
    pub fn validate(&self) -> Result<(), String> {
        for (name, v) in [
            ("id_keeping.split_gate_m", self.split_gate_m),
            (
                "id_keeping.split_min_separation_m",
                self.split_min_separation_m,
            ),
            ("id_keeping.readmit_gate_m", self.readmit_gate_m),
            (
                "id_keeping.readmit_max_radial_mps",
                self.readmit_max_radial_mps,
            ),
            (
                "id_keeping.readmit_min_speed_mps",
                self.readmit_min_speed_mps,
            ),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} must be a finite number >= 0 (got {v})"));
            }
        }
        if self.readmit_min_points == 0 {
            return Err("id_keeping.readmit_min_points must be >= 1 (got 0)".into());
        }
        Ok(())
    }
}

/// A re-admission: the static points given to a track (its row in the affinity matrix).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Readmission {
    pub track: usize,
    pub points: Vec<usize>,
}

/// The id-keeping stage and its one piece of state: how many consecutive frames each track
/// has lived on re-admitted points.
#[derive(Debug, Clone)]
pub struct IdKeeper {
    pub cfg: IdKeepingConfig,
    readmitted: BTreeMap<u64, u32>,
}

fn ground_dist2(frame: &FrameInput, i: usize, c: &[f64; 3]) -> f64 {
    ground_dist2_xyz(frame.points[i].xyz(), c)
}

fn ground_dist2_xyz(p: [f32; 3], c: &[f64; 3]) -> f64 {
    (p[0] as f64 - c[0]).powi(2) + (p[1] as f64 - c[1]).powi(2)
}

impl IdKeeper {
    pub fn new(cfg: IdKeepingConfig) -> Self {
        Self {
            cfg,
            readmitted: BTreeMap::new(),
        }
    }

    /// Forget every track (a clip boundary).
    pub fn reset(&mut self) {
        self.readmitted.clear();
    }

    /// Split every cluster that covers two or more eligible predictions (see the module
    /// docs); `tracks` are the manager's tracks after `begin_frame` (centroids predicted into
    /// this frame). Sub-clusters take the cluster's place in the order, ascending within; a
    /// share smaller than `min_points` goes to the nearest remaining prediction, and a cluster
    /// left with one share stays whole. `xyz(i)` is the position of the point a cluster calls
    /// `i` (the RaTrack network's clusters index its moving points, the classical tracker's
    /// the frame's points).
    pub fn split_merged(
        &self,
        xyz: impl Fn(usize) -> [f32; 3] + Copy,
        tracks: &[Track],
        min_hits: u32,
        min_points: usize,
        clusters: Vec<Vec<usize>>,
    ) -> Vec<Vec<usize>> {
        if !self.cfg.split_merged {
            return clusters;
        }
        // Most-established tracks claim first, so a duplicate of an object yields to it.
        let mut eligible: Vec<usize> = (0..tracks.len())
            .filter(|&i| tracks[i].hits >= min_hits && tracks[i].misses == 0)
            .collect();
        if eligible.len() < 2 {
            return clusters;
        }
        eligible.sort_by(|&a, &b| tracks[b].hits.cmp(&tracks[a].hits).then(a.cmp(&b)));
        let gate2 = self.cfg.split_gate_m.powi(2);
        let sep2 = self.cfg.split_min_separation_m.powi(2);
        let mut out = Vec::with_capacity(clusters.len());
        for cl in clusters {
            let mut claims: Vec<[f64; 3]> = Vec::new();
            for &t in &eligible {
                let c = tracks[t].centroid;
                let covered = cl.iter().any(|&i| ground_dist2_xyz(xyz(i), &c) <= gate2);
                let apart = claims
                    .iter()
                    .all(|q| (q[0] - c[0]).powi(2) + (q[1] - c[1]).powi(2) >= sep2);
                if covered && apart {
                    claims.push(c);
                }
            }
            if claims.len() < 2 {
                out.push(cl);
                continue;
            }
            let shares = partition(xyz, &cl, &mut claims, min_points.max(1));
            if shares.len() < 2 {
                out.push(cl);
                continue;
            }
            out.extend(shares);
        }
        out
    }

    /// The re-admissions of this frame (see the module docs). `tracks` are the manager's
    /// tracks after `begin_frame`, `matched[i]` whether track i got a detection, and
    /// `taken[p]` whether point p already belongs to a detection. Each point goes to the
    /// nearest gate it is in; the result is in track order.
    pub fn readmit(
        &self,
        frame: &FrameInput,
        seg: &Segmentation,
        tracks: &[Track],
        min_hits: u32,
        matched: &[bool],
        taken: &[bool],
    ) -> Vec<Readmission> {
        let c = &self.cfg;
        if !c.readmit_static {
            return Vec::new();
        }
        let eligible: Vec<(usize, f64)> = tracks
            .iter()
            .enumerate()
            .filter(|&(i, t)| {
                if matched.get(i).copied().unwrap_or(true) || t.hits < min_hits {
                    return false;
                }
                if self.readmitted.get(&t.id).copied().unwrap_or(0) >= c.readmit_max_frames {
                    return false;
                }
                let v = t.velocity;
                let speed = v[0].hypot(v[1]);
                let r = t.centroid[0].hypot(t.centroid[1]);
                let radial = if r > 1e-9 {
                    (v[0] * t.centroid[0] + v[1] * t.centroid[1]) / r
                } else {
                    speed
                };
                speed.is_finite()
                    && speed >= c.readmit_min_speed_mps
                    && radial.abs() <= c.readmit_max_radial_mps
            })
            .map(|(i, t)| {
                let spread = (t.features.variance[0] + t.features.variance[1])
                    .max(0.0)
                    .sqrt();
                (i, (c.readmit_gate_m + spread).powi(2))
            })
            .collect();
        if eligible.is_empty() {
            return Vec::new();
        }
        let mut shares: Vec<Vec<usize>> = vec![Vec::new(); eligible.len()];
        for p in 0..frame.points.len() {
            if taken.get(p).copied().unwrap_or(true) || seg.moving.get(p).copied().unwrap_or(true) {
                continue;
            }
            let mut best: Option<(usize, f64)> = None;
            for (k, &(t, gate2)) in eligible.iter().enumerate() {
                let d = ground_dist2(frame, p, &tracks[t].centroid);
                if d <= gate2 && best.is_none_or(|(_, bd)| d < bd) {
                    best = Some((k, d));
                }
            }
            if let Some((k, _)) = best {
                shares[k].push(p);
            }
        }
        eligible
            .iter()
            .zip(shares)
            .filter(|(_, s)| s.len() >= c.readmit_min_points)
            .map(|(&(track, _), points)| Readmission { track, points })
            .collect()
    }

    /// Record the frame's outcome: `readmitted_ids` lived on re-admitted points this frame,
    /// `matched_ids` on a real cluster (their count restarts); ids of tracks no longer alive
    /// (`alive`) are forgotten.
    pub fn end_frame(&mut self, readmitted_ids: &[u64], matched_ids: &[u64], alive: &[u64]) {
        for id in matched_ids {
            self.readmitted.remove(id);
        }
        for &id in readmitted_ids {
            *self.readmitted.entry(id).or_insert(0) += 1;
        }
        self.readmitted.retain(|id, _| alive.contains(id));
    }
}

/// Assign each point of `cl` to the nearest of `claims` (ground plane); drop the claim with
/// the smallest share while any share is below `min_points`, and reassign. Returns the
/// shares (ascending indices) in claim order; one share when the cluster cannot be split.
fn partition(
    xyz: impl Fn(usize) -> [f32; 3],
    cl: &[usize],
    claims: &mut Vec<[f64; 3]>,
    min_points: usize,
) -> Vec<Vec<usize>> {
    loop {
        let mut shares: Vec<Vec<usize>> = vec![Vec::new(); claims.len()];
        for &i in cl {
            let k = (0..claims.len())
                .min_by(|&a, &b| {
                    ground_dist2_xyz(xyz(i), &claims[a])
                        .total_cmp(&ground_dist2_xyz(xyz(i), &claims[b]))
                })
                .unwrap_or(0);
            shares[k].push(i);
        }
        let smallest = (0..shares.len()).min_by_key(|&k| (shares[k].len(), usize::MAX - k));
        match smallest {
            Some(k) if shares[k].len() < min_points && claims.len() > 1 => {
                claims.remove(k);
            }
            _ => return shares,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::RadarPoint;
    use crate::tracker::features::ClusterFeatures;

    fn pt(x: f32, y: f32) -> RadarPoint {
        RadarPoint {
            x,
            y,
            ..Default::default()
        }
    }

    fn track(id: u64, c: [f64; 3], v: [f64; 3], hits: u32, misses: u32) -> Track {
        Track {
            id,
            confidence: 0.5,
            hits,
            age: hits,
            misses,
            centroid: c,
            velocity: v,
            affinity: 0.5,
            features: ClusterFeatures::default(),
            embedding: Vec::new(),
            points: Vec::new(),
            mean_points: 4.0,
            estimate: c,
        }
    }

    #[test]
    fn a_cluster_over_two_predictions_splits_by_nearest_prediction() {
        // Two pedestrians 1 m apart in y, three points each, one cluster.
        let pts: Vec<RadarPoint> = [0.4f32, 0.5, 0.6, -0.4, -0.5, -0.6]
            .iter()
            .map(|&y| pt(10.0, y))
            .collect();
        let xyz = |i: usize| pts[i].xyz();
        let tracks = vec![
            track(1, [10.0, 0.5, 0.0], [1.0, 0.0, 0.0], 5, 0),
            track(2, [10.0, -0.5, 0.0], [1.0, 0.0, 0.0], 3, 0),
        ];
        let whole = vec![0, 1, 2, 3, 4, 5];
        let split = |k: &IdKeeper, tracks: &[Track], min_points: usize| {
            k.split_merged(xyz, tracks, 2, min_points, vec![whole.clone()])
        };
        let k = IdKeeper::new(IdKeepingConfig::default());
        assert_eq!(split(&k, &tracks, 2), vec![vec![0, 1, 2], vec![3, 4, 5]]);
        // A tentative track, a coasting one, or a prediction outside the cluster: no split.
        for t2 in [
            track(2, [10.0, -0.5, 0.0], [1.0, 0.0, 0.0], 1, 0),
            track(2, [10.0, -0.5, 0.0], [1.0, 0.0, 0.0], 3, 1),
            track(2, [10.0, -2.0, 0.0], [1.0, 0.0, 0.0], 3, 0),
        ] {
            assert_eq!(split(&k, &[tracks[0].clone(), t2], 2), vec![whole.clone()]);
        }
        // Predictions closer than the separation: one object, no split.
        let close = vec![
            tracks[0].clone(),
            track(2, [10.0, 0.1, 0.0], [1.0, 0.0, 0.0], 3, 0),
        ];
        assert_eq!(split(&k, &close, 2), vec![whole.clone()]);
        // A share below min_points: the cluster stays whole.
        assert_eq!(split(&k, &tracks, 4), vec![whole.clone()]);
        // Off: nothing changes.
        let off = IdKeeper::new(IdKeepingConfig::off());
        assert_eq!(split(&off, &tracks, 2), vec![whole.clone()]);
    }

    #[test]
    fn static_points_are_readmitted_only_for_a_track_crossing_the_beam() {
        // Three static points at (10, 0.2 ± 0.2), one far away.
        let pts = vec![pt(10.0, 0.0), pt(10.0, 0.2), pt(10.0, 0.4), pt(20.0, 5.0)];
        let frame = FrameInput::new(&pts);
        let seg = Segmentation {
            moving: vec![false; 4],
            ..Default::default()
        };
        let on = IdKeepingConfig {
            readmit_static: true,
            ..IdKeepingConfig::default()
        };
        let k = IdKeeper::new(on.clone());
        let readmit = |k: &IdKeeper, t: &Track, matched: bool, taken: &[bool]| {
            k.readmit(&frame, &seg, std::slice::from_ref(t), 2, &[matched], taken)
        };
        let lateral = track(7, [10.0, 0.2, 0.0], [0.0, 1.4, 0.0], 4, 1);
        assert_eq!(
            readmit(&k, &lateral, false, &[false; 4]),
            vec![Readmission {
                track: 0,
                points: vec![0, 1, 2]
            }]
        );
        // Moving along the beam (the Doppler would see it), stopped, matched, or taken points.
        let radial = track(7, [10.0, 0.2, 0.0], [1.4, 0.0, 0.0], 4, 1);
        assert!(readmit(&k, &radial, false, &[false; 4]).is_empty());
        let stopped = track(7, [10.0, 0.2, 0.0], [0.0, 0.1, 0.0], 4, 1);
        assert!(readmit(&k, &stopped, false, &[false; 4]).is_empty());
        assert!(readmit(&k, &lateral, true, &[false; 4]).is_empty());
        assert!(readmit(&k, &lateral, false, &[true, true, false, false]).is_empty());
        // At most readmit_max_frames consecutive frames, restarted by a real match.
        let mut k = IdKeeper::new(IdKeepingConfig {
            readmit_max_frames: 2,
            ..on
        });
        k.end_frame(&[7], &[], &[7]);
        k.end_frame(&[7], &[], &[7]);
        assert!(readmit(&k, &lateral, false, &[false; 4]).is_empty());
        k.end_frame(&[], &[7], &[7]);
        assert_eq!(readmit(&k, &lateral, false, &[false; 4]).len(), 1);
    }
}
