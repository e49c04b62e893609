//! Track management: births, deaths, ids and confidences.
//!
//! A [`TrackManager`] owns the live tracks. Each frame the pipeline calls
//! [`TrackManager::begin_frame`] (move the tracks into the current radar frame with the ego
//! motion and predict them forward), builds the affinity matrix between
//! [`TrackManager::tracks`] (rows, in that order) and the frame's detections (columns), lets a
//! matcher pick matches, and hands everything to [`TrackManager::update`].
//!
//! * [`RatrackManager`]: RaTrack's rules exactly (§1.3/§2.7 of the model doc). Every current
//!   object that is unmatched (or whose affinity is < the gate, which the matcher already
//!   applied) gets id `max_id++` and confidence 0; a matched one inherits the previous id and
//!   takes the matched affinity as confidence; every previous track not matched dies; the live
//!   tracks after the update are exactly the current objects, in object order. `max_id`
//!   starts at 0 and is never reset (not at a new sequence either).
//! * [`CoastingManager`]: the default. A confirmed track that goes unmatched coasts on its
//!   constant-velocity prediction for up to `max_age` frames and keeps its id when it is
//!   matched again; a track is confirmed after `min_hits` matches (an unconfirmed one coasts
//!   for at most `max_age_tentative` frames, 0 = dies on its first miss); confidence = (1 − exp(−(hits − 1)/confidence_hits)) · smoothed match
//!   affinity, so it is 0 at birth as in RaTrack and grows with age and match quality.
//!
//! Both keep an opaque per-track `embedding` (copied from the detection), so a learned
//! affinity (the RaTrack network's 141-d object vector) can read the previous objects' features.

use nalgebra::{DMatrix, Matrix4, Vector3};
use serde::{Deserialize, Serialize};

use super::config::ManagementConfig;
use super::features::ClusterFeatures;

/// One cluster of the current frame, as the track stage sees it.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Detection {
    /// Point indices into the frame, ascending.
    pub points: Vec<usize>,
    pub features: ClusterFeatures,
    /// Free-form features of a learned affinity (RaTrack: its 141-d object vector); empty for
    /// the classical tracker.
    pub embedding: Vec<f32>,
}

/// A live track, in the current radar frame after [`TrackManager::begin_frame`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Track {
    pub id: u64,
    pub confidence: f64,
    /// Frames matched (1 at birth).
    pub hits: u32,
    /// Frames since birth (0 at birth).
    pub age: u32,
    /// Consecutive frames unmatched (0 when matched this frame).
    pub misses: u32,
    /// Last estimated centroid (after `begin_frame`: the prediction for this frame).
    pub centroid: [f64; 3],
    /// Ground velocity estimate (m/s) in the radar frame's axes.
    pub velocity: [f64; 3],
    /// Smoothed matched affinity.
    pub affinity: f64,
    /// Features of the last matched detection (in the frame it was seen in).
    pub features: ClusterFeatures,
    /// Embedding of the last matched detection.
    pub embedding: Vec<f32>,
    /// Point indices of the last matched detection (into the frame it was seen in).
    pub points: Vec<usize>,
    /// Smoothed cluster size (points) of the matched detections (coasting confidence).
    pub mean_points: f64,
    /// The filtered position, for display (the Rerun trajectories): [`CoastingManager`] blends
    /// each match into the constant-velocity prediction ([`POSITION_GAIN`]), so the estimate
    /// does not jump with the part of the object that happens to reflect; [`RatrackManager`]
    /// keeps the cluster centroid (RaTrack has no filter). Association never reads it.
    #[serde(default)]
    pub estimate: [f64; 3],
}

/// Share of a match's centroid residual that moves [`Track::estimate`] (an α-β filter's α;
/// the velocity is the manager's own estimate).
pub const POSITION_GAIN: f64 = 0.3;

/// One tracked object of a frame, as written to the outputs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrackReport {
    pub id: u64,
    pub confidence: f64,
    /// Index of its cluster in `FrameResult::clusters`.
    pub cluster: usize,
    /// Point indices into the frame, ascending.
    pub points: Vec<usize>,
    pub centroid: [f64; 3],
    pub velocity: [f64; 3],
    /// The track's filtered position ([`Track::estimate`]).
    pub estimate: [f64; 3],
    pub hits: u32,
    pub age: u32,
    /// Confirmed (hits >= min_hits; always true in RaTrack mode).
    pub confirmed: bool,
}

/// A track that was alive but not matched this frame (coasting on its prediction).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CoastingTrack {
    pub id: u64,
    pub predicted_centroid: [f64; 3],
    pub misses: u32,
}

/// The track stage (see the module docs).
pub trait TrackManager: Send {
    /// Move every track into the current radar frame (`ego_motion` = T_prev←curr, which maps
    /// current-frame points into the previous frame; `None` = no motion) and predict it `dt`
    /// seconds forward.
    fn begin_frame(&mut self, ego_motion: Option<&Matrix4<f64>>, dt: f64);
    /// The live tracks: the rows of the affinity matrix, in this order.
    fn tracks(&self) -> &[Track];
    /// Apply the matches (`matches[j] = Some(i)`: detection j continues track i) and return
    /// the reported objects in detection order.
    fn update(
        &mut self,
        detections: Vec<Detection>,
        matches: &[Option<usize>],
        affinity: &DMatrix<f64>,
    ) -> Vec<TrackReport>;
    /// Tracks alive but unmatched in the last update.
    fn coasting(&self) -> Vec<CoastingTrack>;
    /// Drop every track (a clip boundary). The id counter is kept, so ids stay unique.
    fn reset(&mut self);
    /// The next id to be given out (RaTrack's `max_id`).
    fn next_id(&self) -> u64;
}

/// Apply T_curr←prev (the inverse of `t_prev_curr`) to a track's state.
fn to_current_frame(t: &mut Track, t_prev_curr: &Matrix4<f64>) {
    let r = t_prev_curr.fixed_view::<3, 3>(0, 0).into_owned();
    let tr = Vector3::new(
        t_prev_curr[(0, 3)],
        t_prev_curr[(1, 3)],
        t_prev_curr[(2, 3)],
    );
    let rt = r.transpose();
    let c = rt * (Vector3::from(t.centroid) - tr);
    let v = rt * Vector3::from(t.velocity);
    let e = rt * (Vector3::from(t.estimate) - tr);
    t.centroid = [c.x, c.y, c.z];
    t.velocity = [v.x, v.y, v.z];
    t.estimate = [e.x, e.y, e.z];
}

fn new_track(id: u64, d: &Detection) -> Track {
    // The Doppler gives the radial part of the ground velocity: a better first guess than 0.
    let u = d.features.direction();
    let vr = d.features.mean_v_comp;
    Track {
        id,
        confidence: 0.0,
        hits: 1,
        age: 0,
        misses: 0,
        centroid: d.features.centroid,
        velocity: [u[0] * vr, u[1] * vr, u[2] * vr],
        affinity: 0.0,
        features: d.features.clone(),
        embedding: d.embedding.clone(),
        points: d.points.clone(),
        mean_points: d.features.n_points as f64,
        estimate: d.features.centroid,
    }
}

fn report(t: &Track, cluster: usize, confirmed: bool) -> TrackReport {
    TrackReport {
        id: t.id,
        confidence: t.confidence,
        cluster,
        points: t.points.clone(),
        centroid: t.centroid,
        velocity: t.velocity,
        estimate: t.estimate,
        hits: t.hits,
        age: t.age,
        confirmed,
    }
}

/// RaTrack's original rules (see the module docs). Serialisable so that an interrupted
/// training run can resume mid-clip (`ratrack-train`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RatrackManager {
    tracks: Vec<Track>,
    max_id: u64,
    dt: f64,
}

impl RatrackManager {
    pub fn new() -> Self {
        Self::default()
    }
    /// Start the id counter elsewhere (RaTrack's fresh module starts at 0).
    pub fn with_next_id(max_id: u64) -> Self {
        Self {
            max_id,
            ..Self::default()
        }
    }
}

/// Constant-velocity prediction of every track into the current frame (both managers).
fn predict(tracks: &mut [Track], ego_motion: Option<&Matrix4<f64>>, dt: f64) {
    for t in tracks {
        if let Some(m) = ego_motion {
            to_current_frame(t, m);
        }
        for k in 0..3 {
            t.centroid[k] += t.velocity[k] * dt;
            t.estimate[k] += t.velocity[k] * dt;
        }
    }
}

impl TrackManager for RatrackManager {
    fn begin_frame(&mut self, ego_motion: Option<&Matrix4<f64>>, dt: f64) {
        self.dt = dt;
        predict(&mut self.tracks, ego_motion, dt);
    }

    fn tracks(&self) -> &[Track] {
        &self.tracks
    }

    fn update(
        &mut self,
        detections: Vec<Detection>,
        matches: &[Option<usize>],
        affinity: &DMatrix<f64>,
    ) -> Vec<TrackReport> {
        let prev = std::mem::take(&mut self.tracks);
        let mut out = Vec::with_capacity(detections.len());
        let mut used = vec![false; prev.len()];
        for (j, d) in detections.into_iter().enumerate() {
            let m = matches
                .get(j)
                .copied()
                .flatten()
                .filter(|&i| i < prev.len() && !used[i]);
            let t = match m {
                Some(i) => {
                    used[i] = true;
                    let p = &prev[i];
                    let conf = affinity.get((i, j)).copied().unwrap_or(0.0);
                    let mut vel = p.velocity;
                    if self.dt > 0.0 {
                        // `p.centroid` is the prediction; correct the velocity by the residual.
                        for (k, v) in vel.iter_mut().enumerate() {
                            *v += (d.features.centroid[k] - p.centroid[k]) / self.dt;
                        }
                    }
                    Track {
                        id: p.id,
                        confidence: conf,
                        hits: p.hits + 1,
                        age: p.age + 1,
                        misses: 0,
                        centroid: d.features.centroid,
                        velocity: vel,
                        affinity: conf,
                        estimate: d.features.centroid,
                        features: d.features,
                        embedding: d.embedding,
                        points: d.points,
                        mean_points: p.mean_points,
                    }
                }
                None => {
                    let id = self.max_id;
                    self.max_id += 1;
                    new_track(id, &d)
                }
            };
            out.push(report(&t, j, true));
            self.tracks.push(t);
        }
        out
    }

    fn coasting(&self) -> Vec<CoastingTrack> {
        Vec::new()
    }

    fn reset(&mut self) {
        self.tracks.clear();
    }

    fn next_id(&self) -> u64 {
        self.max_id
    }
}

/// Coasting tracks with max_age / min_hits (see the module docs).
#[derive(Debug, Clone)]
pub struct CoastingManager {
    cfg: ManagementConfig,
    tracks: Vec<Track>,
    next_id: u64,
    dt: f64,
}

impl CoastingManager {
    pub fn new(cfg: ManagementConfig) -> Self {
        Self {
            cfg,
            tracks: Vec::new(),
            next_id: 0,
            dt: 0.0,
        }
    }

    fn confidence(&self, hits: u32, affinity: f64, points: f64) -> f64 {
        let h = hits.saturating_sub(1) as f64;
        let size = if self.cfg.confidence_points > 0.0 {
            1.0 - (-points / self.cfg.confidence_points).exp()
        } else {
            1.0
        };
        (1.0 - (-h / self.cfg.confidence_hits).exp()) * affinity * size
    }
}

impl TrackManager for CoastingManager {
    fn begin_frame(&mut self, ego_motion: Option<&Matrix4<f64>>, dt: f64) {
        self.dt = dt;
        predict(&mut self.tracks, ego_motion, dt);
    }

    fn tracks(&self) -> &[Track] {
        &self.tracks
    }

    fn update(
        &mut self,
        detections: Vec<Detection>,
        matches: &[Option<usize>],
        affinity: &DMatrix<f64>,
    ) -> Vec<TrackReport> {
        let n_prev = self.tracks.len();
        let mut det_of_track: Vec<Option<usize>> = vec![None; n_prev];
        for (j, m) in matches.iter().enumerate().take(detections.len()) {
            if let Some(i) = *m {
                if i < n_prev && det_of_track[i].is_none() {
                    det_of_track[i] = Some(j);
                }
            }
        }
        let a_s = self.cfg.affinity_smoothing;
        let v_s = self.cfg.velocity_smoothing;
        let min_hits = self.cfg.min_hits;
        let mut slots: Vec<Option<(Track, bool)>> = vec![None; detections.len()];
        let mut survivors: Vec<Track> = Vec::new();
        let prev = std::mem::take(&mut self.tracks);
        let mut dets: Vec<Option<Detection>> = detections.into_iter().map(Some).collect();
        for (i, mut t) in prev.into_iter().enumerate() {
            match det_of_track[i] {
                Some(j) => {
                    let Some(d) = dets[j].take() else { continue };
                    let a = affinity.get((i, j)).copied().unwrap_or(0.0);
                    // Time since the last match: the prediction covered (misses + 1) frames.
                    let span = self.dt * (t.misses as f64 + 1.0);
                    if span > 0.0 {
                        // t.centroid is the prediction; the residual corrects the velocity.
                        // Radar centroids jump by metres when a different part of an object
                        // reflects, so the correction is bounded (`max_velocity_change_mps`).
                        let mut dv = [0.0; 3];
                        for (k, x) in dv.iter_mut().enumerate() {
                            *x = v_s * (d.features.centroid[k] - t.centroid[k]) / span;
                        }
                        let norm = (dv[0] * dv[0] + dv[1] * dv[1] + dv[2] * dv[2]).sqrt();
                        let cap = self.cfg.max_velocity_change_mps;
                        let scale = if cap > 0.0 && norm > cap {
                            cap / norm
                        } else {
                            1.0
                        };
                        for (v, d) in t.velocity.iter_mut().zip(dv) {
                            *v += d * scale;
                        }
                    }
                    if self.cfg.doppler_velocity {
                        // The Doppler measures the radial part of the ground velocity directly
                        // and with little noise: take it, keep the tangential estimate.
                        let u = d.features.direction();
                        let along: f64 = (0..3).map(|k| u[k] * t.velocity[k]).sum();
                        let vr = d.features.mean_v_comp;
                        for (v, uk) in t.velocity.iter_mut().zip(u) {
                            *v += (vr - along) * uk;
                        }
                    }
                    t.affinity = if t.hits <= 1 {
                        a
                    } else {
                        (1.0 - a_s) * t.affinity + a_s * a
                    };
                    t.hits += 1;
                    t.age += 1;
                    t.misses = 0;
                    // `t.estimate` is the estimate's own prediction here.
                    for k in 0..3 {
                        t.estimate[k] += POSITION_GAIN * (d.features.centroid[k] - t.estimate[k]);
                    }
                    t.centroid = d.features.centroid;
                    t.features = d.features;
                    t.embedding = d.embedding;
                    t.points = d.points;
                    let n = t.features.n_points as f64;
                    t.mean_points = if t.hits <= 1 {
                        n
                    } else {
                        (1.0 - a_s) * t.mean_points + a_s * n
                    };
                    t.confidence = self.confidence(t.hits, t.affinity, t.mean_points);
                    let confirmed = t.hits >= min_hits;
                    slots[j] = Some((t, confirmed));
                }
                None => {
                    t.age += 1;
                    t.misses += 1;
                    // Confirmed tracks coast up to max_age frames, tentative ones up to
                    // max_age_tentative (sparse far objects flicker before they confirm).
                    let limit = if t.hits >= min_hits {
                        self.cfg.max_age
                    } else {
                        self.cfg.max_age_tentative
                    };
                    if t.misses <= limit {
                        survivors.push(t);
                    }
                }
            }
        }
        let mut out = Vec::new();
        let mut matched_tracks = Vec::new();
        for (j, slot) in slots.into_iter().enumerate() {
            let (t, confirmed) = match slot {
                Some(s) => s,
                None => {
                    let Some(d) = dets[j].take() else { continue };
                    let id = self.next_id;
                    self.next_id += 1;
                    let t = new_track(id, &d);
                    let confirmed = t.hits >= min_hits;
                    (t, confirmed)
                }
            };
            if confirmed || self.cfg.report_tentative {
                out.push(report(&t, j, confirmed));
            }
            matched_tracks.push(t);
        }
        // Matched tracks first (detection order), then the coasting ones (previous order).
        matched_tracks.extend(survivors);
        self.tracks = matched_tracks;
        out
    }

    fn coasting(&self) -> Vec<CoastingTrack> {
        self.tracks
            .iter()
            .filter(|t| t.misses > 0)
            .map(|t| CoastingTrack {
                id: t.id,
                predicted_centroid: t.centroid,
                misses: t.misses,
            })
            .collect()
    }

    fn reset(&mut self) {
        self.tracks.clear();
    }

    fn next_id(&self) -> u64 {
        self.next_id
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(x: f64) -> Detection {
        Detection {
            points: vec![0],
            features: ClusterFeatures {
                centroid: [x, 0.0, 0.0],
                n_points: 1,
                ..Default::default()
            },
            embedding: vec![],
        }
    }

    /// An object moving straight along x at 3 m/s whose cluster centroid zig-zags ±0.5 m
    /// sideways (a different part reflects each frame): the filtered estimate stays within a
    /// fraction of that, the raw centroid does not.
    #[test]
    fn estimate_smooths_a_zig_zag() {
        let mut m = CoastingManager::new(ManagementConfig::default());
        let (mut raw_dev, mut est_dev) = (0.0f64, 0.0f64);
        for k in 0..40 {
            m.begin_frame(None, 0.1);
            let y = if k % 2 == 0 { 0.5 } else { -0.5 };
            let x = 0.3 * k as f64;
            let mut d = det(x);
            d.features.centroid[1] = y;
            // Receding along x: the Doppler measures the speed.
            d.features.mean_v_comp = 3.0;
            let matches = [(!m.tracks().is_empty()).then_some(0)];
            let aff = DMatrix::from_element(m.tracks().len(), 1, 1.0);
            let r = m.update(vec![d], &matches, &aff);
            if k >= 10 {
                let t = r.first().expect("the track is reported once confirmed");
                assert_eq!(t.id, 0);
                raw_dev = raw_dev.max(t.centroid[1].abs());
                est_dev = est_dev.max(t.estimate[1].abs());
                // Along the motion it keeps up (within the zig-zag's size).
                assert!((t.estimate[0] - x).abs() < 0.5, "{k}: {:?}", t.estimate);
            }
        }
        assert_eq!(raw_dev, 0.5);
        assert!(est_dev < 0.2, "filtered sideways deviation {est_dev}");
    }

    #[test]
    fn ratrack_rules() {
        let mut m = RatrackManager::new();
        m.begin_frame(None, 0.1);
        let r = m.update(
            vec![det(0.0), det(5.0)],
            &[None, None],
            &DMatrix::zeros(0, 2),
        );
        assert_eq!(r.iter().map(|t| t.id).collect::<Vec<_>>(), vec![0, 1]);
        assert!(r.iter().all(|t| t.confidence == 0.0));
        m.begin_frame(None, 0.1);
        let aff = DMatrix::from_row_slice(2, 2, &[0.0, 0.0, 0.0, 0.7]);
        let r = m.update(vec![det(0.1), det(5.1)], &[None, Some(1)], &aff);
        assert_eq!(r.iter().map(|t| t.id).collect::<Vec<_>>(), vec![2, 1]);
        assert_eq!(r[1].confidence, 0.7);
        assert_eq!(m.next_id(), 3);
        m.reset();
        assert_eq!(m.next_id(), 3, "max_id is never reset");
        assert!(m.tracks().is_empty());
    }

    #[test]
    fn coasting_survives_a_missed_frame() {
        let cfg = ManagementConfig {
            min_hits: 2,
            max_age: 1,
            ..Default::default()
        };
        let mut m = CoastingManager::new(cfg);
        let one = |m: &mut CoastingManager, dets: Vec<Detection>, matches: &[Option<usize>]| {
            let aff = DMatrix::from_element(m.tracks().len(), dets.len(), 0.9);
            m.update(dets, matches, &aff)
        };
        m.begin_frame(None, 0.1);
        let r = one(&mut m, vec![det(0.0)], &[None]);
        assert_eq!((r[0].id, r[0].confirmed, r[0].confidence), (0, false, 0.0));
        m.begin_frame(None, 0.1);
        let r = one(&mut m, vec![det(1.0)], &[Some(0)]);
        assert!(r[0].confirmed && r[0].confidence > 0.0);
        // Missed frame: coasts.
        m.begin_frame(None, 0.1);
        let r = one(&mut m, vec![], &[]);
        assert!(r.is_empty());
        assert_eq!(m.coasting().len(), 1);
        m.begin_frame(None, 0.1);
        let r = one(&mut m, vec![det(3.0)], &[Some(0)]);
        assert_eq!(r[0].id, 0);
        let c1 = r[0].confidence;
        // Two misses in a row with max_age 1: dies.
        for _ in 0..2 {
            m.begin_frame(None, 0.1);
            one(&mut m, vec![], &[]);
        }
        assert!(m.tracks().is_empty());
        assert!(c1 > 0.0);
    }

    #[test]
    fn tentative_tracks_die_on_first_miss() {
        let mut m = CoastingManager::new(ManagementConfig {
            max_age_tentative: 0,
            ..Default::default()
        });
        m.begin_frame(None, 0.1);
        m.update(vec![det(0.0)], &[None], &DMatrix::zeros(0, 1));
        m.begin_frame(None, 0.1);
        m.update(vec![], &[], &DMatrix::zeros(1, 0));
        assert!(m.tracks().is_empty());
    }

    #[test]
    fn ego_motion_moves_tracks_into_the_current_frame() {
        let mut m = RatrackManager::new();
        m.begin_frame(None, 0.1);
        let mut d = det(10.0);
        d.features.mean_v_comp = 0.0;
        m.update(vec![d], &[None], &DMatrix::zeros(0, 1));
        // The sensor moved 1 m forward: the static object is now 1 m closer.
        let mut t = Matrix4::identity();
        t[(0, 3)] = 1.0;
        m.begin_frame(Some(&t), 0.1);
        assert!((m.tracks()[0].centroid[0] - 9.0).abs() < 1e-12);
    }
}
