//! `Track4D`: the whole network and its tracker, one frame pair per step.

use std::path::Path;

use nalgebra::{DMatrix, Matrix4};

use super::association::{
    cluster_objects, Affinity, AffinityCentroid, AFFINITY_GATE, OBJ, SINKHORN_ALPHA, SINKHORN_ITERS,
};
use super::capture::{idx_i64, Capture};
use super::classifier::ClsPredictor;
use super::cluster::{dbscan_features, DbscanSlice, DBSCAN_EPS, DBSCAN_MIN_SAMPLES, DESC};
use super::cost_volume::{CostVolume, Neighbours};
use super::dense::Mat;
use super::error::{ModelError, Result};
use super::flow::{FlowDecoder, TemporalFeature};
use super::geometry::Geometry;
use super::gru::{HIDDEN, LAYERS};
use super::ops::Xyz;
use super::params::{load_params, Params};
use super::pointnet::{with_global_max, PnHead};
use crate::tracker::classical::absorb_nearby;
use crate::tracker::config::ManagementConfig;
use crate::tracker::features::ClusterFeatures;
use crate::tracker::id_keeping::{IdKeeper, IdKeepingConfig};
use crate::tracker::sinkhorn::{log_optimal_transport, mutual_best};
use crate::tracker::{
    CoastingManager, Dbscan, Detection, RatrackManager, TrackManager, TrackReport,
};

/// A radar cloud as the network sees it: xyz and the two features `[RCS, v_r]`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RadarCloud {
    pub xyz: Vec<Xyz>,
    pub feat: Vec<[f32; 2]>,
    /// Ego-compensated radial velocity per point, when known (empty otherwise). The network
    /// does not read it; it only feeds the track manager's cluster features.
    pub v_comp: Vec<f32>,
}

impl RadarCloud {
    /// The network's view of a frame's points, with `v_r` taken as `velocity` says.
    pub fn from_points(points: &[crate::dataset::RadarPoint], velocity: InputVelocity) -> Self {
        Self {
            xyz: points.iter().map(|p| [p.x, p.y, p.z]).collect(),
            feat: points
                .iter()
                .map(|p| match velocity {
                    InputVelocity::Raw => [p.rcs, p.v_r],
                    InputVelocity::Compensated => [p.rcs, p.v_r_compensated],
                })
                .collect(),
            v_comp: points.iter().map(|p| p.v_r_compensated).collect(),
        }
    }

    pub fn len(&self) -> usize {
        self.xyz.len()
    }
    pub fn is_empty(&self) -> bool {
        self.xyz.is_empty()
    }
}

pub use crate::tracker::config::{InputVelocity, NetFirstFrame};

/// Options beyond the original. All off (the default) reproduces it exactly.
#[derive(Clone, Debug, PartialEq)]
pub struct NetOptions {
    /// Reuse the previous step's pc1 backbone output for this step's pc2 (the same frame),
    /// instead of recomputing it: identical numbers, half the backbone cost.
    pub reuse_backbone: bool,
    /// DBSCAN on `[xyz, flow, RCS, v_r]` instead of the original `[xyz, flow, v_r, prop0]`.
    pub dbscan_slice: DbscanSlice,
    /// Track management: `None` = RaTrack's rules ([`RatrackManager`]); `Some(cfg)` = coasting
    /// tracks ([`CoastingManager`]) from `ratrack::tracker`.
    pub coasting: Option<ManagementConfig>,
    /// Where the GRU output enters the flow head ([`TemporalFeature`]).
    pub temporal: TemporalFeature,
    /// Which centroid of a current object the affinity compares ([`AffinityCentroid`]).
    pub affinity_centroid: AffinityCentroid,
    /// Threads of the network's pool; 0 = `RAYON_NUM_THREADS` when set, else the idle cores
    /// ([`resolve_threads`]). The numbers do not depend on it.
    pub threads: usize,
    /// A point is moving iff its score is above this (the original: 0.5).
    pub moving_threshold: f32,
    /// Points in no cluster within this distance (xyz weighted by `absorb_weights`) of a
    /// cluster's points join the nearest cluster (`network.absorb_radius_m`; 0 = off, the
    /// original). The object vectors stay those of the moving points.
    pub absorb_radius_m: f64,
    pub absorb_weights: [f64; 3],
    /// A clip's first frame ([`NetFirstFrame`]); read by [`super::RatrackNetTracker`].
    pub first_frame: NetFirstFrame,
    /// Split a cluster that covers the predictions of several confirmed tracks, as the
    /// classical tracker's id keeping does (`network.split_merged`, with `[id_keeping]`'s
    /// gates); each share gets its own object vector from its points. `None` = off.
    pub split_merged: Option<IdKeepingConfig>,
}

impl Default for NetOptions {
    fn default() -> Self {
        Self {
            reuse_backbone: false,
            dbscan_slice: DbscanSlice::default(),
            coasting: None,
            temporal: TemporalFeature::default(),
            affinity_centroid: AffinityCentroid::default(),
            threads: 0,
            moving_threshold: crate::tracker::config::ORIGINAL_MOVING_THRESHOLD as f32,
            absorb_radius_m: 0.0,
            absorb_weights: crate::tracker::config::ClusteringConfig::default().position_weights,
            first_frame: NetFirstFrame::Skip,
            split_merged: None,
        }
    }
}

impl NetOptions {
    /// The options a tracker config asks for: its `[network]` section, and
    /// `management.mode = "coasting"` for coasting tracks.
    pub fn from_config(config: &crate::tracker::TrackerConfig) -> Self {
        use crate::tracker::config::{ManagementMode, NetDbscanFeatures};
        Self {
            coasting: (config.management.mode == ManagementMode::Coasting)
                .then(|| config.management.clone()),
            reuse_backbone: config.network.reuse_backbone,
            temporal: config.network.temporal_feature,
            affinity_centroid: config.network.affinity_centroid,
            dbscan_slice: match config.network.dbscan_features {
                NetDbscanFeatures::Original => DbscanSlice::Original,
                NetDbscanFeatures::RcsVr => DbscanSlice::RcsVr,
            },
            threads: config.network.threads,
            moving_threshold: config.network.moving_threshold as f32,
            absorb_radius_m: config.network.absorb_radius_m,
            absorb_weights: config.clustering.position_weights,
            first_frame: config.network.first_frame,
            split_merged: config.network.split_merged.then(|| IdKeepingConfig {
                split_merged: true,
                ..config.id_keeping.clone()
            }),
        }
    }
}

/// The threads a network with `requested` threads runs on: `requested` when non-zero, else
/// `RAYON_NUM_THREADS` when it is a positive number, else the cores this process may use less
/// the cores other processes kept busy over the last 50 ms ([`busy_cores`], rounded; at least
/// one). The last rule is a measurement: on two cores with one of them taken, a second
/// thread would share a core with the other process and make the frame slower than one
/// thread does (the model benchmark shows both cases).
pub fn resolve_threads(requested: usize) -> usize {
    if requested > 0 {
        return requested;
    }
    if let Some(n) = std::env::var("RAYON_NUM_THREADS")
        .ok()
        .and_then(|s| s.trim().parse::<usize>().ok())
        .filter(|&n| n > 0)
    {
        return n;
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    if cores == 1 {
        return 1;
    }
    let busy = busy_cores(std::time::Duration::from_millis(50)).unwrap_or(0.0);
    cores.saturating_sub(busy.round() as usize).max(1)
}

/// Cores kept busy (user + system + steal time) over `window`, from `/proc/stat` (Linux; `None`
/// elsewhere). Called while this process waits, so it measures the other processes.
pub fn busy_cores(window: std::time::Duration) -> Option<f64> {
    fn sample() -> Option<(u64, u64)> {
        let stat = std::fs::read_to_string("/proc/stat").ok()?;
        let line = stat.lines().find(|l| l.starts_with("cpu "))?;
        let v: Vec<u64> = line
            .split_whitespace()
            .skip(1)
            .filter_map(|x| x.parse().ok())
            .collect();
        // user nice system idle iowait irq softirq steal ...
        let idle = v.get(3)? + v.get(4).copied().unwrap_or(0);
        let total: u64 = v.iter().take(8).sum();
        Some((idle, total))
    }
    let (i0, t0) = sample()?;
    std::thread::sleep(window);
    let (i1, t1) = sample()?;
    let dt = t1.checked_sub(t0)?;
    if dt == 0 {
        return None;
    }
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get()) as f64;
    Some(cpus * (1.0 - (i1 - i0) as f64 / dt as f64))
}

/// A cloud's backbone pass, kept for reuse as the next step's pc2.
#[derive(Clone)]
pub struct Backbone {
    pub xyz: Vec<Xyz>,
    pub geom: Geometry,
    /// `pc*_features` `(N, 256)`: l0 and its global max.
    pub features: Mat,
}

/// What persists between steps: the GRU state, the tracks (the previous objects with their
/// 141-d vectors as embeddings, and the id counter `max_id`, which is never reset).
pub struct NetState {
    /// `(5, 128)`; zeros at a clip start.
    pub h: Vec<f32>,
    pub manager: Box<dyn TrackManager>,
    /// The previous step's pc1 backbone, reused as pc2 when [`NetOptions::reuse_backbone`].
    pub cached: Option<Backbone>,
    /// `T_prev←curr` and the frame period for the track manager's prediction (coasting only;
    /// RaTrack's rules ignore them). Set by the caller before each step.
    pub ego_motion: Option<Matrix4<f64>>,
    pub dt: f64,
}

impl Default for NetState {
    fn default() -> Self {
        Self::new(&NetOptions::default())
    }
}

impl NetState {
    pub fn new(options: &NetOptions) -> Self {
        let manager: Box<dyn TrackManager> = match &options.coasting {
            None => Box::new(RatrackManager::new()),
            Some(cfg) => Box::new(CoastingManager::new(cfg.clone())),
        };
        Self {
            h: vec![0.0; LAYERS * HIDDEN],
            manager,
            cached: None,
            ego_motion: None,
            dt: 0.1,
        }
    }

    /// A clip boundary: zero the GRU state and forget the previous objects (not `max_id`).
    pub fn reset_clip(&mut self) {
        self.h.iter_mut().for_each(|x| *x = 0.0);
        self.manager.reset();
        self.cached = None;
    }

    /// The next new track id (`Track4D.max_id`).
    pub fn max_id(&self) -> i64 {
        self.manager.next_id() as i64
    }
}

/// One step's results, per current-frame point and per current object.
#[derive(Clone, Debug, Default)]
pub struct StepOutput {
    pub cls: Vec<f32>,
    pub flow: Vec<Xyz>,
    pub moving_idx: Vec<usize>,
    /// Point indices (into the current frame, ascending) of each object.
    pub clusters: Vec<Vec<usize>>,
    pub track_ids: Vec<i64>,
    pub confs: Vec<f32>,
    /// The track manager's reports (id, confidence, points, centroid, ...) in cluster order.
    pub tracks: Vec<TrackReport>,
    pub timings: StageTimes,
}

/// Wall time per stage in seconds, for the benchmark's split.
#[derive(Clone, Copy, Debug, Default)]
pub struct StageTimes {
    pub geometry: f64,
    pub backbone: f64,
    pub cost_volume: f64,
    pub classifier: f64,
    pub flow_decoder: f64,
    pub clustering: f64,
    pub association: f64,
}

impl StageTimes {
    pub fn add(&mut self, o: &StageTimes) {
        self.geometry += o.geometry;
        self.backbone += o.backbone;
        self.cost_volume += o.cost_volume;
        self.classifier += o.classifier;
        self.flow_decoder += o.flow_decoder;
        self.clustering += o.clustering;
        self.association += o.association;
    }
    pub fn total(&self) -> f64 {
        self.geometry
            + self.backbone
            + self.cost_volume
            + self.classifier
            + self.flow_decoder
            + self.clustering
            + self.association
    }
    pub fn rows(&self) -> [(&'static str, f64); 7] {
        [
            ("geometry (FPS, ball query, 3-NN)", self.geometry),
            ("backbone pn_head", self.backbone),
            ("cost volume", self.cost_volume),
            ("motion classifier", self.classifier),
            ("flow decoder (mse, GRU, flow)", self.flow_decoder),
            ("clustering (DBSCAN)", self.clustering),
            ("association (affinity, Sinkhorn)", self.association),
        ]
    }
}

/// The RaTrack network with its weights.
pub struct RatrackNet {
    pn_head: PnHead,
    fc_layer: CostVolume,
    classifier: ClsPredictor,
    fd_layer: FlowDecoder,
    affinity: Affinity,
    pub options: NetOptions,
    /// Every step runs inside this pool (the caller's thread waits): the large products split
    /// their rows over it ([`super::dense::CHUNK_ROWS`]) and independent stages run side by
    /// side. Its own pool, so the pool's size is the network's and nothing else's.
    pool: rayon::ThreadPool,
}

fn cloud_features(c: &RadarCloud) -> Mat {
    Mat::from_vec(c.len(), 2, c.feat.iter().flatten().copied().collect())
}

fn timed<T>(acc: &mut f64, f: impl FnOnce() -> Result<T>) -> Result<T> {
    let t = std::time::Instant::now();
    let r = f();
    *acc += t.elapsed().as_secs_f64();
    r
}

impl RatrackNet {
    pub fn from_params(p: &Params, options: NetOptions) -> Result<Self> {
        Ok(Self {
            pn_head: PnHead::load(p, "pn_head", 5)?,
            fc_layer: CostVolume::load(p, "fc_layer")?,
            classifier: ClsPredictor::load(p, "fd_layer.cp")?,
            fd_layer: FlowDecoder::load(p, "fd_layer", options.temporal)?,
            affinity: Affinity::load(p, "affinity.affinity")?,
            pool: rayon::ThreadPoolBuilder::new()
                .num_threads(resolve_threads(options.threads))
                .thread_name(|i| format!("ratrack-net-{i}"))
                .build()
                .map_err(|e| ModelError::BadInput(format!("the network's thread pool: {e}")))?,
            options,
        })
    }

    /// The threads the network's steps run on.
    pub fn threads(&self) -> usize {
        self.pool.current_num_threads()
    }

    /// Load a checkpoint (`.t7`/`.pt` zip-pickle or safetensors), refusing one whose keys or
    /// shapes do not match the architecture.
    pub fn from_weights(path: &Path, options: NetOptions) -> Result<Self> {
        Self::from_weights_partial(path, options, false)
    }

    /// As [`from_weights`](Self::from_weights); with `allow_partial` a mismatching file is
    /// accepted as long as every tensor the forward pass uses is present with its shape.
    pub fn from_weights_partial(
        path: &Path,
        options: NetOptions,
        allow_partial: bool,
    ) -> Result<Self> {
        Self::from_params(&load_params(path, allow_partial)?, options)
    }

    fn backbone(
        &self,
        cloud: &RadarCloud,
        times: &mut StageTimes,
        cap: Option<(&mut Capture, usize)>,
    ) -> Result<Backbone> {
        let geom = timed(&mut times.geometry, || Ok(Geometry::new(&cloud.xyz)))?;
        let keep = cap.as_ref().is_some_and(|(c, _)| c.internals);
        let out = timed(&mut times.backbone, || {
            self.pn_head.forward(&geom, &cloud_features(cloud), keep)
        })?;
        let features = timed(&mut times.backbone, || Ok(with_global_max(&out.l0)))?;
        if let Some((cap, k)) = cap {
            cap.channels_first(format!("frame{k}.l0"), &out.l0)?;
            for (s, sa) in geom.sa.iter().enumerate() {
                cap.i64(
                    format!("frame{k}.fps_sa{}", s + 1),
                    vec![sa.fps.len()],
                    idx_i64(&sa.fps),
                );
            }
            if let Some(int) = &out.internals {
                let per_pos = |t: &Mat, lvl: &super::geometry::Level| -> Result<Mat> {
                    Ok(t.gather(lvl.pos_slot.iter().map(|&s| s as usize)))
                };
                for s in 0..3 {
                    cap.channels_first(
                        format!("frame{k}.pc1_sa{}", s + 1),
                        &per_pos(&int.sa[s], &geom.sa[s].level)?,
                    )?;
                }
                cap.channels_first(
                    format!("frame{k}.pc1_fp3"),
                    &per_pos(&int.fp3, &geom.sa[1].level)?,
                )?;
                cap.channels_first(
                    format!("frame{k}.pc1_fp2"),
                    &per_pos(&int.fp2, &geom.sa[0].level)?,
                )?;
            }
        }
        Ok(Backbone {
            xyz: cloud.xyz.clone(),
            geom,
            features,
        })
    }

    /// pc2's `(N2, 256)` features: none for an empty cloud, the reused pass, or a new pass
    /// (captured under `frame{k-1}` when the capture does not hold that frame yet).
    fn pc2_features(
        &self,
        pc2: &RadarCloud,
        reuse: Option<Backbone>,
        t: &mut StageTimes,
        capture: &mut Option<(&mut Capture, usize)>,
    ) -> Result<Option<Mat>> {
        if pc2.is_empty() {
            return Ok(None);
        }
        if let Some(bb) = reuse {
            return Ok(Some(bb.features));
        }
        let prev_cap = match capture.as_mut() {
            Some((c, k)) if *k > 0 && !c.contains(&format!("frame{}.l0", *k - 1)) => {
                Some((&mut **c, *k - 1))
            }
            _ => None,
        };
        Ok(Some(self.backbone(pc2, t, prev_cap)?.features))
    }

    /// One forward call `net(pc1, pc2, feat1, feat2, h, objects_prev)`: `pc1` is the current
    /// frame, `pc2` the previous one (of the same clip). `capture` records the golden tensors
    /// under `frame{k}` where `k` is pc1's frame index (pc2's under `frame{k-1}`).
    ///
    /// An empty pc1 gives no objects (the previous objects are then forgotten, since the
    /// original's `objects` would be empty too); an empty pc2 gives a zero cost volume.
    pub fn step(
        &self,
        state: &mut NetState,
        pc1: &RadarCloud,
        pc2: &RadarCloud,
        capture: Option<(&mut Capture, usize)>,
    ) -> Result<StepOutput> {
        self.pool
            .install(|| self.step_in_pool(state, pc1, pc2, capture))
    }

    fn step_in_pool(
        &self,
        state: &mut NetState,
        pc1: &RadarCloud,
        pc2: &RadarCloud,
        mut capture: Option<(&mut Capture, usize)>,
    ) -> Result<StepOutput> {
        for (name, c) in [("pc1", pc1), ("pc2", pc2)] {
            if c.feat.len() != c.xyz.len() {
                return Err(ModelError::BadInput(format!(
                    "{name}: {} points but {} feature rows",
                    c.xyz.len(),
                    c.feat.len()
                )));
            }
            if c.xyz
                .iter()
                .flatten()
                .chain(c.feat.iter().flatten())
                .any(|x| !x.is_finite())
            {
                return Err(ModelError::BadInput(format!(
                    "{name}: non-finite coordinate or feature"
                )));
            }
        }
        let mut out = StepOutput::default();
        let mut t = StageTimes::default();
        if pc1.is_empty() {
            state
                .manager
                .begin_frame(state.ego_motion.as_ref(), state.dt);
            out.tracks = state.manager.update(
                Vec::new(),
                &[],
                &DMatrix::zeros(state.manager.tracks().len(), 0),
            );
            state.cached = None;
            return Ok(out);
        }
        let k = capture.as_ref().map_or(0, |(_, k)| *k);
        let reuse = match &state.cached {
            Some(c) if self.options.reuse_backbone && c.xyz == pc2.xyz => state.cached.take(),
            _ => None,
        };
        // The cost volume's neighbour lists depend on the xyz only: found while the backbones
        // run (the FPS levels of a backbone are sequential and leave the other threads idle).
        let backbones = |t: &mut StageTimes,
                         capture: &mut Option<(&mut Capture, usize)>|
         -> Result<(Backbone, Option<Mat>)> {
            // Without a capture and without a reusable pc2 pass, the two backbones are
            // independent and run side by side too.
            if capture.is_none() && reuse.is_none() && !pc2.is_empty() {
                let mut t2 = StageTimes::default();
                let (b1, b2) = rayon::join(
                    || self.backbone(pc1, t, None),
                    || self.backbone(pc2, &mut t2, None),
                );
                t.add(&t2);
                Ok((b1?, Some(b2?.features)))
            } else {
                let bb1 = self.backbone(pc1, t, capture.as_mut().map(|(c, k)| (&mut **c, *k)))?;
                let f2 = self.pc2_features(pc2, reuse, t, capture)?;
                Ok((bb1, f2))
            }
        };
        let mut knn_time = 0.0;
        let (bbs, nbrs) = rayon::join(
            || backbones(&mut t, &mut capture),
            || timed(&mut knn_time, || Ok(Neighbours::new(&pc1.xyz, &pc2.xyz))),
        );
        let (bb1, f2) = bbs?;
        let nbrs = nbrs?;
        t.cost_volume += knn_time;
        let f1 = &bb1.features;
        let f2 = match f2 {
            Some(f) => f,
            None => Mat::zeros(0, 256),
        };
        let cv = timed(&mut t.cost_volume, || {
            self.fc_layer.forward(&pc1.xyz, f1, &pc2.xyz, &f2, nbrs)
        })?;
        // The motion classifier and the flow decoder both read the cost volume only.
        let (cls, fl) = rayon::join(
            || timed(&mut t.classifier, || self.classifier.forward(&cv.cor)),
            || {
                timed(&mut t.flow_decoder, || {
                    let emb = Mat::hcat(&[&cloud_features(pc1), f1, &cv.cor]);
                    self.fd_layer.forward(&bb1.geom, &emb, &mut state.h)
                })
            },
        );
        let (cls, fl) = (cls?, fl?);
        let n1 = pc1.len();
        let flow: Vec<f32> = fl.flow.data.clone();
        let prop: Vec<f32> = fl.prop.data.clone();

        // Clustering of the moving points.
        let t0 = std::time::Instant::now();
        let threshold = self.options.moving_threshold;
        let moving: Vec<usize> = (0..n1).filter(|&i| cls.cls[i] > threshold).collect();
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
        let feats = dbscan_features(&desc, self.options.dbscan_slice);
        let db = Dbscan::new(DBSCAN_EPS, DBSCAN_MIN_SAMPLES)?.fit::<8>(&feats)?;
        let labels: Vec<i64> = db.labels.iter().map(|&l| l as i64).collect();
        let mut members = db.clusters();
        // The tracks predicted into this frame (the split below reads them).
        state
            .manager
            .begin_frame(state.ego_motion.as_ref(), state.dt);
        if let Some(cfg) = &self.options.split_merged {
            // `coasting` is `Some` exactly when the management mode is coasting.
            let min_hits = self
                .options
                .coasting
                .as_ref()
                .map_or(1, ManagementConfig::confirmed_hits);
            members = IdKeeper::new(cfg.clone()).split_merged(
                |r| pc1.xyz[moving[r]],
                state.manager.tracks(),
                min_hits,
                DBSCAN_MIN_SAMPLES,
                members,
            );
        }
        let (objects, queries) = cluster_objects(&desc, &members, self.options.affinity_centroid);
        let mut clusters: Vec<Vec<usize>> = members
            .iter()
            .map(|mem| mem.iter().map(|&r| moving[r]).collect())
            .collect();
        let r = self.options.absorb_radius_m;
        if r > 0.0 && !clusters.is_empty() {
            let w = self.options.absorb_weights;
            absorb_nearby(n1, |i| pc1.xyz[i], &mut clusters, w, r);
        }
        t.clustering += t0.elapsed().as_secs_f64();

        // Association with the previous objects (the live tracks' embeddings, in order).
        let t0 = std::time::Instant::now();
        let prev_vecs: Vec<[f32; OBJ]> = state
            .manager
            .tracks()
            .iter()
            .map(|tr| <[f32; OBJ]>::try_from(tr.embedding.as_slice()))
            .collect::<std::result::Result<_, _>>()
            .map_err(|_| ModelError::BadInput("a live track has no 141-d object vector".into()))?;
        let (m, n) = (prev_vecs.len(), objects.len());
        let aff = self.affinity.matrix(&prev_vecs, &queries)?;
        let aff64 = DMatrix::from_fn(m, n, |i, j| aff[i * n + j] as f64);
        let mut assoc = None;
        let matches: Vec<Option<usize>> = if m > 0 && n > 0 {
            let plan = log_optimal_transport(&aff64, SINKHORN_ALPHA as f64, SINKHORN_ITERS);
            let ind = mutual_best(&plan, m, n);
            let gated = ind
                .iter()
                .enumerate()
                .map(|(j, mi)| mi.filter(|&i| aff[i * n + j] >= AFFINITY_GATE))
                .collect();
            assoc = Some((plan, ind));
            gated
        } else {
            vec![None; n]
        };
        let detections: Vec<Detection> = clusters
            .iter()
            .zip(&objects)
            .map(|(pts, v)| Detection {
                points: pts.clone(),
                features: cluster_features(pc1, pts, &flow),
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
        t.association += t0.elapsed().as_secs_f64();

        if let Some((cap, _)) = capture.as_mut() {
            let cap = &mut **cap;
            let f = |s: &str| format!("frame{k}.{s}");
            cap.channels_first(f("pc1_features"), f1)?;
            cap.channels_first(f("cor_features"), &cv.cor)?;
            cap.channels_first(f("cls_conv2"), &cls.conv2)?;
            cap.f32(f("cls"), vec![n1], cls.cls.clone());
            cap.channels_first(f("prop_features"), &fl.prop)?;
            cap.f32(f("h"), vec![LAYERS, HIDDEN], state.h.clone());
            cap.channels_first(f("flow"), &fl.flow)?;
            let warp: Vec<f32> = (0..3)
                .flat_map(|c| (0..n1).map(move |i| (c, i)))
                .map(|(c, i)| pc1.xyz[i][c] + flow[i * 3 + c])
                .collect();
            cap.f32(f("pc1_warp"), vec![3, n1], warp);
            let mv = moving.len();
            cap.i64(f("moving_idx"), vec![mv], idx_i64(&moving));
            let desc_cf: Vec<f32> = (0..DESC)
                .flat_map(|c| (0..mv).map(move |r| (c, r)))
                .map(|(c, r)| desc[r * DESC + c])
                .collect();
            cap.f32(f("moving_desc"), vec![DESC, mv], desc_cf);
            cap.f32(
                f("dbscan_features"),
                vec![mv, 8],
                feats.iter().flatten().map(|&x| x as f32).collect(),
            );
            cap.i64(f("dbscan_labels"), vec![mv], labels.clone());
            cap.f32(
                f("obj_vec"),
                vec![n, OBJ],
                objects.iter().flatten().copied().collect(),
            );
            if let Some((plan, ind)) = &assoc {
                cap.f32(f("aff_mat"), vec![m, n], aff.clone());
                let z: Vec<f32> = (0..=m)
                    .flat_map(|i| (0..=n).map(move |j| (i, j)))
                    .map(|(i, j)| plan[(i, j)] as f32)
                    .collect();
                cap.f32(f("sinkhorn"), vec![m + 1, n + 1], z);
                cap.i64(
                    f("indices1"),
                    vec![n],
                    ind.iter().map(|i| i.map_or(-1, |i| i as i64)).collect(),
                );
            }
            cap.i64(f("track_ids"), vec![n], ids.clone());
            cap.f32(f("confs"), vec![n], confs.clone());
            cap.i64(f("max_id"), vec![], vec![state.max_id()]);
            if cap.internals {
                cap.channels_first(f("cost_p2p"), &cv.p2p)?;
                for (name, sets) in [("knn_p2p", &cv.knn_p2p), ("knn_self", &cv.knn_self)] {
                    let kk = sets.first().map_or(0, Vec::len);
                    let mut flat = Vec::with_capacity(n1 * kk);
                    for s in sets.iter() {
                        let mut s = s.clone();
                        s.sort_unstable();
                        flat.extend(idx_i64(&s));
                    }
                    cap.i64(f(name), vec![n1, kk], flat);
                }
            }
        }

        state.cached = Some(bb1);
        out.cls = cls.cls;
        out.flow = flow.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
        out.clusters = clusters;
        out.moving_idx = moving;
        out.tracks = reports;
        out.track_ids = ids;
        out.confs = confs;
        out.timings = t;
        Ok(out)
    }
}

/// The track manager's summary of a cluster: population statistics of its points, the mean
/// (backward, t → t−1) flow, and the compensated radial velocity when the cloud has it.
fn cluster_features(c: &RadarCloud, pts: &[usize], flow: &[f32]) -> ClusterFeatures {
    let n = pts.len().max(1) as f64;
    let mean = |f: &dyn Fn(usize) -> f64| pts.iter().map(|&i| f(i)).sum::<f64>() / n;
    let var =
        |f: &dyn Fn(usize) -> f64, m: f64| pts.iter().map(|&i| (f(i) - m).powi(2)).sum::<f64>() / n;
    let mut centroid = [0.0; 3];
    let mut variance = [0.0; 3];
    let mut mflow = [0.0; 3];
    for k in 0..3 {
        centroid[k] = mean(&|i| c.xyz[i][k] as f64);
        variance[k] = var(&|i| c.xyz[i][k] as f64, centroid[k]);
        mflow[k] = mean(&|i| flow[i * 3 + k] as f64);
    }
    let vc = |i: usize| c.v_comp.get(i).copied().unwrap_or(0.0) as f64;
    let mean_v_comp = mean(&vc);
    ClusterFeatures {
        centroid,
        variance,
        mean_v_r: mean(&|i| c.feat[i][1] as f64),
        mean_v_comp,
        var_v_comp: var(&vc, mean_v_comp),
        mean_rcs: mean(&|i| c.feat[i][0] as f64),
        mean_flow: Some(mflow),
        n_points: pts.len(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::RadarPoint;

    #[test]
    fn input_velocity_picks_the_second_channel() {
        let p = RadarPoint {
            x: 1.0,
            y: 2.0,
            z: 3.0,
            rcs: -4.0,
            v_r: -5.5,
            v_r_compensated: 0.25,
            time: 0.0,
        };
        let raw = RadarCloud::from_points(&[p], InputVelocity::Raw);
        let comp = RadarCloud::from_points(&[p], InputVelocity::Compensated);
        assert_eq!(raw.xyz, vec![[1.0, 2.0, 3.0]]);
        assert_eq!(raw.feat, vec![[-4.0, -5.5]], "the original's [RCS, v_r]");
        assert_eq!(comp.feat, vec![[-4.0, 0.25]]);
        assert_eq!(raw.v_comp, vec![0.25]);
        assert_eq!(comp.v_comp, raw.v_comp);
    }
}
