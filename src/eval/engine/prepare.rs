//! Preparation: GT and predictions joined per frame, the point IoU of every pair with a
//! common point, then the validity filter and the dense trajectory/track indices of a pass.

use super::*;
use crate::eval::ratrack2024::{pair_iou, sorted_multiset, PointMatching};

/// One frame after joining GT and predictions; validity not yet applied.
pub(super) struct RawFrame {
    /// (gt id, number of distinct points)
    pub(super) gt: Vec<(i64, usize)>,
    /// (track id, confidence, number of distinct points)
    pub(super) det: Vec<(i64, f64, usize)>,
    /// (gt local, det local, IoU) for every pair with a common point.
    pub(super) pairs: Vec<(u32, u32, f64)>,
}

pub(super) struct RawSeq {
    pub(super) name: String,
    /// The frame number of each entry of `frames`.
    pub(super) frame_nums: Vec<u32>,
    pub(super) frames: Vec<RawFrame>,
}

pub(super) fn build_raw(gt: &GroundTruth, pred: &Predictions, cfg: &EvalConfig) -> Vec<RawSeq> {
    let empty_p = BTreeMap::new();
    let mut out = Vec::new();
    for (name, gframes) in &gt.sequences {
        let pframes = pred.sequences.get(name).unwrap_or(&empty_p);
        let mut frame_ids: Vec<u32> = gframes.keys().chain(pframes.keys()).copied().collect();
        frame_ids.sort_unstable();
        frame_ids.dedup();
        // The first kept frame of each side (ratrack2024 skips each side's first files).
        let (g_from, p_from) = if cfg.skip_per_side {
            let n = cfg.skip_first_frames;
            let g = gframes.keys().nth(n).copied().unwrap_or(u32::MAX);
            let p = pframes.keys().nth(n).copied().unwrap_or(u32::MAX);
            frame_ids.retain(|f| {
                (*f >= g && gframes.contains_key(f)) || (*f >= p && pframes.contains_key(f))
            });
            (g, p)
        } else {
            frame_ids.drain(..cfg.skip_first_frames.min(frame_ids.len()));
            (0, 0)
        };
        let points = |p: &[u32]| match cfg.point_matching {
            PointMatching::IndexSets => point_set(p),
            PointMatching::CoordinatePairs => sorted_multiset(p),
        };
        let mut frames = Vec::with_capacity(frame_ids.len());
        for &f in &frame_ids {
            let g: Vec<(i64, Vec<u32>)> = gframes
                .get(&f)
                .filter(|_| f >= g_from)
                .map(|v| v.iter().map(|o| (o.id, points(&o.points))).collect())
                .unwrap_or_default();
            let d: Vec<(i64, f64, Vec<u32>)> = pframes
                .get(&f)
                .filter(|_| f >= p_from)
                .map(|v| {
                    v.iter()
                        .map(|o| (o.track_id, o.confidence, points(&o.points)))
                        .collect()
                })
                .unwrap_or_default();
            let mut pairs = Vec::new();
            for (gi, (_, gp)) in g.iter().enumerate() {
                for (di, (_, _, dp)) in d.iter().enumerate() {
                    let iou = match cfg.point_matching {
                        PointMatching::IndexSets => {
                            let inter = intersection_len(gp, dp);
                            let union = gp.len() + dp.len() - inter;
                            (inter > 0).then(|| inter as f64 / union as f64)
                        }
                        PointMatching::CoordinatePairs => pair_iou(gp, dp),
                    };
                    if let Some(iou) = iou {
                        pairs.push((gi as u32, di as u32, iou));
                    }
                }
            }
            frames.push(RawFrame {
                gt: g.iter().map(|(id, p)| (*id, p.len())).collect(),
                det: d.iter().map(|(id, c, p)| (*id, *c, p.len())).collect(),
                pairs,
            });
        }
        out.push(RawSeq {
            name: name.clone(),
            frame_nums: frame_ids,
            frames,
        });
    }
    out
}

/// One frame after the validity filter; indices are sequence-global.
pub(crate) struct PFrame {
    pub gt0: u32,
    pub ngt: u32,
    pub det0: u32,
    pub ndet: u32,
    /// (gt, det, IoU > 0) with sequence-global indices.
    pub pairs: Vec<(u32, u32, f64)>,
    /// For each pair, the dense index of its (trajectory, track) combination.
    pub pair_keys: Vec<u32>,
}

/// A sequence ready for evaluation at one validity threshold.
pub(crate) struct PSeq {
    pub name: String,
    /// Frame index → frame number.
    pub frame_nums: Vec<u32>,
    /// GT object → (frame index, position in the input frame's object list).
    pub gt_src: Vec<(u32, u32)>,
    /// Detection → (frame index, position in the input frame's object list).
    pub det_src: Vec<(u32, u32)>,
    /// Trajectory → GT id.
    pub traj_ids: Vec<i64>,
    /// Track → track id.
    pub track_ids: Vec<i64>,
    /// GT object → trajectory.
    pub gt_traj: Vec<u32>,
    /// Trajectory → its GT objects in frame order.
    pub traj_objs: Vec<Vec<u32>>,
    /// Detection → track.
    pub det_track: Vec<u32>,
    /// Track → number of (valid) detections.
    pub track_count: Vec<u32>,
    /// Track → mean confidence of its valid detections, summed in frame order (§13).
    pub track_mean: Vec<f64>,
    pub frames: Vec<PFrame>,
    /// Dense (trajectory, track) combinations that share a point somewhere: key → trajectory.
    pub key_traj: Vec<u32>,
    /// key → track.
    pub key_track: Vec<u32>,
}

impl PSeq {
    pub(super) fn build(raw: &RawSeq, min_points: usize, filter_predictions: bool) -> PSeq {
        Self::build_frames(
            &raw.name,
            &raw.frames,
            &raw.frame_nums,
            min_points,
            filter_predictions,
        )
    }

    /// [`PSeq::build`] on a run of consecutive frames of a sequence (a bootstrap block).
    pub(super) fn build_frames(
        name: &str,
        raw_frames: &[RawFrame],
        frame_nums: &[u32],
        min_points: usize,
        filter_predictions: bool,
    ) -> PSeq {
        let (mut gt_src, mut det_src) = (Vec::new(), Vec::new());
        let (mut traj_ids, mut track_ids) = (Vec::new(), Vec::new());
        let mut traj_of: HashMap<i64, u32> = HashMap::new();
        let mut track_of: HashMap<i64, u32> = HashMap::new();
        let mut gt_traj = Vec::new();
        let mut traj_objs: Vec<Vec<u32>> = Vec::new();
        let mut det_track = Vec::new();
        let mut track_count: Vec<u32> = Vec::new();
        let mut track_sum: Vec<f64> = Vec::new();
        let mut frames = Vec::with_capacity(raw_frames.len());
        let mut gmap: Vec<u32> = Vec::new();
        let mut key_of: HashMap<(u32, u32), u32> = HashMap::new();
        let (mut key_traj, mut key_track) = (Vec::new(), Vec::new());
        let mut dmap: Vec<u32> = Vec::new();
        for (fi, f) in raw_frames.iter().enumerate() {
            let gt0 = gt_traj.len() as u32;
            let det0 = det_track.len() as u32;
            gmap.clear();
            for (local, &(id, n)) in f.gt.iter().enumerate() {
                if n >= min_points && n > 0 {
                    let next = traj_objs.len() as u32;
                    let t = *traj_of.entry(id).or_insert(next);
                    if t == next {
                        traj_objs.push(Vec::new());
                        traj_ids.push(id);
                    }
                    gt_src.push((fi as u32, local as u32));
                    traj_objs[t as usize].push(gt_traj.len() as u32);
                    gmap.push(gt_traj.len() as u32);
                    gt_traj.push(t);
                } else {
                    gmap.push(NONE);
                }
            }
            dmap.clear();
            for (local, &(id, conf, n)) in f.det.iter().enumerate() {
                if (!filter_predictions || n >= min_points) && n > 0 {
                    let next = track_count.len() as u32;
                    let t = *track_of.entry(id).or_insert(next);
                    if t == next {
                        track_count.push(0);
                        track_sum.push(0.0);
                        track_ids.push(id);
                    }
                    det_src.push((fi as u32, local as u32));
                    track_count[t as usize] += 1;
                    track_sum[t as usize] += conf;
                    dmap.push(det_track.len() as u32);
                    det_track.push(t);
                } else {
                    dmap.push(NONE);
                }
            }
            let pairs: Vec<(u32, u32, f64)> = f
                .pairs
                .iter()
                .filter_map(|&(g, d, iou)| {
                    let (g, d) = (gmap[g as usize], dmap[d as usize]);
                    (g != NONE && d != NONE).then_some((g, d, iou))
                })
                .collect();
            let pair_keys = pairs
                .iter()
                .map(|&(g, d, _)| {
                    let k = (gt_traj[g as usize], det_track[d as usize]);
                    let next = key_traj.len() as u32;
                    let id = *key_of.entry(k).or_insert(next);
                    if id == next {
                        key_traj.push(k.0);
                        key_track.push(k.1);
                    }
                    id
                })
                .collect();
            frames.push(PFrame {
                gt0,
                ngt: gt_traj.len() as u32 - gt0,
                det0,
                ndet: det_track.len() as u32 - det0,
                pairs,
                pair_keys,
            });
        }
        let track_mean = track_sum
            .iter()
            .zip(&track_count)
            .map(|(s, &c)| s / c as f64)
            .collect();
        PSeq {
            name: name.to_string(),
            frame_nums: frame_nums.to_vec(),
            gt_src,
            det_src,
            traj_ids,
            track_ids,
            gt_traj,
            traj_objs,
            det_track,
            track_count,
            track_mean,
            frames,
            key_traj,
            key_track,
        }
    }

    pub fn n_gt(&self) -> usize {
        self.gt_traj.len()
    }
    pub fn n_det(&self) -> usize {
        self.det_track.len()
    }
}
