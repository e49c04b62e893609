//! One training iteration of `main_utils.epoch` (`mode='train'`): the differentiable forward,
//! the index computations of the tracker (moving points `cls > 0.5`, DBSCAN, Sinkhorn and
//! mutual best, RaTrack's id rules), the predicted → GT mapping and `track_4d_loss`. The
//! caller then runs the backward ([`StepResult::backward`]) and the optimiser step.
//!
//! Detach points as the original: the previous objects and the GRU state enter as constants
//! (one-step truncated backpropagation through time), DBSCAN and the matching see detached
//! values, and the gradient reaches the network through `cls`, `pc1_warp` and the current
//! objects' max-pooled `prop_features` and mean flow.

use candle_core::Tensor;
use nalgebra::DMatrix;

use super::losses::{
    flow_loss, map_gt_objects_greedy, map_gt_objects_iou, seg_loss, total_loss, tracking_loss,
    LossWeights, Losses, Mapping, Stage,
};
use super::net::{ForwardOut, Pass};
use super::ops::values;
use crate::model::association::{
    cluster_objects, AffinityCentroid, AFFINITY_GATE, OBJ, SINKHORN_ALPHA, SINKHORN_ITERS,
};
use crate::model::cluster::{dbscan_features, DbscanSlice, DBSCAN_EPS, DBSCAN_MIN_SAMPLES, DESC};
use crate::model::gru::{HIDDEN, LAYERS};
use crate::model::ops::Xyz;
use crate::model::RadarCloud;
use crate::tracker::sinkhorn::{log_optimal_transport, mutual_best};
use crate::tracker::{Detection, RatrackManager, TrackManager};

/// How predicted objects are assigned to GT objects for the affinity targets.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MappingRule {
    /// The paper's point-IoU > 0.25 (Hungarian, most matches then IoU).
    #[default]
    Iou25,
    /// The original code's greedy highest-IoU rule without fallback.
    Greedy,
}

/// The ground truth of one step, for pc1.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StepGt {
    /// Per pc1 point: inside a moving box.
    pub moving: Vec<bool>,
    /// Per pc1 point: its target position in the previous radar frame (float64).
    pub flow_target: Vec<[f64; 3]>,
    /// GT objects of pc1 (track id, point indices), in the original's order.
    pub objects: Vec<(i64, Vec<usize>)>,
}

/// What persists between steps of a clip (serialisable: an interrupted run saves it and
/// resumes mid-clip bit-identically).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrackState {
    /// GRU state `(5, 128)`, zeros at a clip start.
    pub h: Vec<f32>,
    /// The previous objects (their 141-d vectors as embeddings) and `max_id`.
    pub manager: RatrackManager,
    /// The previous step's `{gt_id: track_id}` mapping.
    pub mapping_prev: Mapping,
}

impl Default for TrackState {
    fn default() -> Self {
        Self {
            h: vec![0.0; LAYERS * HIDDEN],
            manager: RatrackManager::new(),
            mapping_prev: Vec::new(),
        }
    }
}

impl TrackState {
    /// Continue ids from `max_id` (the original never resets it).
    pub fn with_max_id(max_id: u64) -> Self {
        Self {
            manager: RatrackManager::with_next_id(max_id),
            ..Self::default()
        }
    }

    /// A clip start: h = None, no previous objects or mapping; `max_id` is kept.
    pub fn reset_clip(&mut self) {
        self.h.iter_mut().for_each(|x| *x = 0.0);
        self.manager.reset();
        self.mapping_prev.clear();
    }

    pub fn max_id(&self) -> i64 {
        self.manager.next_id() as i64
    }
}

/// Everything one step produced (the integers the golden set checks, the losses with their
/// graph, the forward outputs).
pub struct StepResult {
    pub out: ForwardOut,
    pub losses: Losses,
    pub moving_idx: Vec<usize>,
    pub dbscan_features: Vec<[f64; 8]>,
    pub dbscan_labels: Vec<i64>,
    pub clusters: Vec<Vec<usize>>,
    pub track_ids: Vec<i64>,
    pub confs: Vec<f32>,
    /// `indices1` (−1 = no mutual match) when m > 0 and n > 0.
    pub indices1: Option<Vec<i64>>,
    pub m: usize,
    pub n: usize,
    /// The affinities `(m·n)` when m > 0 and n > 0, and their GT when the tracking loss ran.
    pub aff_list: Option<Vec<f32>>,
    pub aff_gt: Option<Vec<f32>>,
    pub mapping_prev: Mapping,
    pub mapping_curr: Mapping,
    pub iou: Vec<Vec<f64>>,
    pub max_id_before: i64,
    pub max_id_after: i64,
}

impl StepResult {
    /// The gradients of the step's total loss ([`ForwardOut::backward`]).
    pub fn backward(&self) -> candle_core::Result<candle_core::backprop::GradStore> {
        self.out.backward(&self.losses.total.value)
    }
}

/// The step's settings.
#[derive(Clone, Copy, Debug)]
pub struct StepConfig {
    pub stage: Stage,
    pub weights: LossWeights,
    pub mapping: MappingRule,
    pub dbscan_slice: DbscanSlice,
    /// Which centroid of a current object the affinity compares (`[model] affinity_centroid`).
    pub affinity_centroid: AffinityCentroid,
}

impl Default for StepConfig {
    fn default() -> Self {
        Self {
            stage: Stage::Full,
            weights: LossWeights::default(),
            mapping: MappingRule::Iou25,
            dbscan_slice: DbscanSlice::Original,
            affinity_centroid: AffinityCentroid::Current,
        }
    }
}

/// One training (or evaluation) iteration: pc1 = current frame, pc2 = previous frame.
pub fn train_step(
    pass: &mut Pass<'_>,
    state: &mut TrackState,
    pc1: &RadarCloud,
    pc2: &RadarCloud,
    gt: &StepGt,
    cfg: &StepConfig,
) -> anyhow::Result<StepResult> {
    let n1 = pc1.len();
    if n1 == 0 {
        anyhow::bail!("train step: the current frame has no point");
    }
    if gt.moving.len() != n1 || gt.flow_target.len() != n1 {
        anyhow::bail!(
            "train step: {} points but GT for {} / {}",
            n1,
            gt.moving.len(),
            gt.flow_target.len()
        );
    }
    let max_id_before = state.max_id();
    let out = pass.forward(pc1, pc2, &state.h)?;
    let cls = values(&out.cls)?;
    let flow = values(&out.flow)?;
    let prop = values(&out.prop)?;

    // Clustering of the moving points on detached values (as the inference port).
    let moving: Vec<usize> = (0..n1).filter(|&i| cls[i] > 0.5).collect();
    let mut desc = Vec::with_capacity(moving.len() * DESC);
    for &i in &moving {
        let (p, f) = (pc1.xyz[i], &flow[i * 3..i * 3 + 3]);
        desc.extend_from_slice(&[
            p[0] + f[0],
            p[1] + f[1],
            p[2] + f[2],
            p[0],
            p[1],
            p[2],
            f[0],
            f[1],
            f[2],
        ]);
        desc.extend_from_slice(&pc1.feat[i]);
        desc.extend_from_slice(&prop[i * 128..(i + 1) * 128]);
    }
    let feats = dbscan_features(&desc, cfg.dbscan_slice);
    let db = crate::tracker::Dbscan::new(DBSCAN_EPS, DBSCAN_MIN_SAMPLES)?.fit::<8>(&feats)?;
    let labels: Vec<i64> = db.labels.iter().map(|&l| l as i64).collect();
    let members = db.clusters();
    // `constants`: what the tracks keep; `queries`: what the affinity reads (the same, or the
    // warped centroid in place of the own one).
    let (constants, queries) = cluster_objects(&desc, &members, cfg.affinity_centroid);
    let clusters: Vec<Vec<usize>> = members
        .iter()
        .map(|mem| mem.iter().map(|&r| moving[r]).collect())
        .collect();

    // Association: affinities with gradient through the current objects.
    state.manager.begin_frame(None, 0.1);
    let prev_vecs: Vec<[f32; OBJ]> = state
        .manager
        .tracks()
        .iter()
        .map(|tr| <[f32; OBJ]>::try_from(tr.embedding.as_slice()))
        .collect::<Result<_, _>>()
        .map_err(|_| anyhow::anyhow!("a previous object has no 141-d vector"))?;
    let (m, n) = (prev_vecs.len(), clusters.len());
    let mut aff_tensor: Option<Tensor> = None;
    let mut aff_vals: Vec<f32> = Vec::new();
    if m > 0 && n > 0 {
        let rows = clusters
            .iter()
            .zip(&queries)
            .map(|(c, q)| pass.object_vector(q, &out.prop, &out.flow, c))
            .collect::<candle_core::Result<Vec<_>>>()?;
        let curr = Tensor::cat(&rows, 0)?;
        let a = pass.affinity(&prev_vecs, &curr)?;
        aff_vals = values(&a)?;
        aff_tensor = Some(a);
    }
    let aff64 = DMatrix::from_fn(m, n, |i, j| aff_vals[i * n + j] as f64);
    let mut indices1 = None;
    let matches: Vec<Option<usize>> = if m > 0 && n > 0 {
        let plan = log_optimal_transport(&aff64, SINKHORN_ALPHA as f64, SINKHORN_ITERS);
        let ind = mutual_best(&plan, m, n);
        indices1 = Some(ind.iter().map(|i| i.map_or(-1, |i| i as i64)).collect());
        ind.iter()
            .enumerate()
            .map(|(j, mi)| mi.filter(|&i| aff_vals[i * n + j] >= AFFINITY_GATE))
            .collect()
    } else {
        vec![None; n]
    };
    let detections: Vec<Detection> = clusters
        .iter()
        .zip(&constants)
        .map(|(pts, v)| Detection {
            points: pts.clone(),
            features: Default::default(),
            embedding: v.to_vec(),
        })
        .collect();
    let reports = state.manager.update(detections, &matches, &aff64);
    let mut ids = vec![-1i64; n];
    let mut confs = vec![0f32; n];
    for r in &reports {
        if r.cluster < n {
            ids[r.cluster] = r.id as i64;
            confs[r.cluster] = r.confidence as f32;
        }
    }

    // Mapping of the predicted objects to the GT objects.
    let pts = |idx: &[usize]| idx.iter().map(|&i| pc1.xyz[i]).collect::<Vec<Xyz>>();
    let pred: Vec<(i64, Vec<Xyz>)> = clusters
        .iter()
        .zip(&ids)
        .map(|(c, &id)| (id, pts(c)))
        .collect();
    let gto: Vec<(i64, Vec<Xyz>)> = gt.objects.iter().map(|(id, p)| (*id, pts(p))).collect();
    let (mapping_curr, iou) = match cfg.mapping {
        MappingRule::Greedy => map_gt_objects_greedy(&pred, &gto),
        MappingRule::Iou25 => map_gt_objects_iou(&pred, &gto, 0.25),
    };

    // Losses.
    let dev = out.cls.device().clone();
    let fl = flow_loss(&out.warp, &gt.flow_target)?;
    let (tr, aff_gt) = tracking_loss(
        aff_tensor.as_ref(),
        &state.mapping_prev,
        &mapping_curr,
        &dev,
    )?;
    let sg = seg_loss(&out.cls, &gt.moving, cfg.weights.beta)?;
    let total = total_loss(cfg.stage, &cfg.weights, &fl, &tr, &sg)?;
    let mapping_prev = std::mem::replace(&mut state.mapping_prev, mapping_curr.clone());
    state.h.copy_from_slice(&out.h_out);
    Ok(StepResult {
        out,
        losses: Losses {
            total,
            flow: fl,
            tracking: tr,
            seg: sg,
        },
        moving_idx: moving,
        dbscan_features: feats,
        dbscan_labels: labels,
        clusters,
        track_ids: ids,
        confs,
        indices1,
        m,
        n,
        aff_list: (m > 0 && n > 0).then_some(aff_vals),
        aff_gt,
        mapping_prev,
        mapping_curr,
        iou,
        max_id_before,
        max_id_after: state.max_id(),
    })
}
