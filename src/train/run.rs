//! The training loop over a VoD root and its run directory.
//!
//! ```text
//! RUN_DIR/
//!   config.toml              every setting of the run (the input config echoed)
//!   source.txt               `vod ROOT` or `logs DIR`
//!   model.last.safetensors   the latest weights: same keys as the original state_dict, loadable
//!                            by `ratrack-replay --weights` and `ratrack-model`
//!   checkpoints/epoch_NNN.safetensors
//!   state.json               next epoch, global step, max_id, per-parameter Adam steps
//!   state.safetensors        Adam moments (`adam.<param>.exp_avg|exp_avg_sq`)
//!   losses.csv               one row per step
//!   epochs.csv               one row per epoch: mean losses and validation metrics
//!   losses.svg|png, validation.svg|png, report.md
//! ```
//!
//! Every file is written atomically at the end of an epoch, and also when a run stops in the
//! middle of one ([`RunLimits`]: Ctrl-C / SIGTERM, `--steps-this-run`): the current step is
//! finished, then the weights, Adam state and the position in the epoch (clip, pair and the
//! clip's tracking state: GRU state, previous objects, id mapping) are saved. `--resume RUN_DIR`
//! continues bit-identically to an uninterrupted run: the weights, BatchNorm buffers, Adam
//! moments and `max_id` are restored exactly, the clip order of an epoch depends only on
//! (seed, epoch), and the step itself is deterministic.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::{anyhow, Context, Result};
use candle_core::{DType, Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::adam::{Adam, AdamState};

/// Training data, a run directory or a flag that cannot be used as given (exit 2 in the
/// binaries), as opposed to a failure while training.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct TrainInputError(pub String);

fn input_error(msg: String) -> anyhow::Error {
    TrainInputError(msg).into()
}
use super::config::TrainConfig;
use super::labels::{pair_ego_motion, pair_gt, GtRules, PairInputs};
use super::net::{Pass, TrainNet};
use super::ops::values;
use super::step::{train_step, StepConfig, TrackState};
use crate::dataset::{Frame, RadarVariant, Split, VodRoot};
use crate::eval::region::Roi;
use crate::model::arch::{Architecture, ParamKind};
use crate::model::weights::WeightStore;
use crate::model::{InputVelocity, RadarCloud};
use crate::util::write_atomic;

/// PyTorch's default initialisation of `Track4D` (seeded): SharedMLP convs kaiming-normal
/// (fan-in, gain √2), BatchNorm weight 1 / bias 0 / running mean 0 / var 1, every other weight
/// and bias uniform(±1/√fan_in) (`kaiming_uniform(a=√5)` and the bias rule), the GRUs
/// uniform(±1/√hidden), `bin_score` 1.
pub fn init_store(seed: u64) -> Result<WeightStore> {
    let arch = Architecture::track4d();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let dev = Device::Cpu;
    let bn_prefixes: Vec<String> = arch
        .params()
        .iter()
        .filter_map(|p| p.name.strip_suffix(".running_mean").map(String::from))
        .collect();
    let mut tensors = Vec::new();
    for spec in arch.params() {
        let n = spec.numel();
        let (prefix, field) = spec
            .name
            .rsplit_once('.')
            .unwrap_or(("", spec.name.as_str()));
        let is_bn = bn_prefixes.iter().any(|b| b == prefix);
        let t = if spec.kind == ParamKind::Buffer {
            match field {
                "running_mean" => Tensor::zeros(n, DType::F32, &dev)?,
                "running_var" => Tensor::ones(n, DType::F32, &dev)?,
                _ => Tensor::new(0i64, &dev)?,
            }
        } else if spec.name == "bin_score" {
            Tensor::new(1f32, &dev)?
        } else if is_bn {
            if field == "weight" {
                Tensor::ones(n, DType::F32, &dev)?
            } else {
                Tensor::zeros(n, DType::F32, &dev)?
            }
        } else {
            let gru = spec.name.contains("GRU") || spec.name.contains("gru2");
            let fan_in = if field == "weight" || field.starts_with("weight_") {
                spec.shape[1..].iter().product::<usize>()
            } else {
                // A bias takes its weight's fan-in.
                let w = arch
                    .get(&format!("{prefix}.weight"))
                    .map(|w| w.shape[1..].iter().product::<usize>())
                    .unwrap_or(n);
                w
            };
            let kaiming_normal =
                field == "weight" && (prefix.ends_with(".conv") || spec.name.contains(".sf_mlp."));
            let v: Vec<f32> = if gru {
                let b = 1.0 / (spec.shape[0] as f64 / 3.0).sqrt();
                (0..n).map(|_| rng.random_range(-b..b) as f32).collect()
            } else if kaiming_normal {
                let std = (2.0 / fan_in as f64).sqrt();
                (0..n)
                    .map(|_| (rng.sample::<f64, _>(rand_distr::StandardNormal) * std) as f32)
                    .collect()
            } else {
                let b = 1.0 / (fan_in.max(1) as f64).sqrt();
                (0..n).map(|_| rng.random_range(-b..b) as f32).collect()
            };
            Tensor::from_vec(v, spec.shape.as_slice(), &dev)?
        };
        tensors.push((spec.name.clone(), t));
    }
    Ok(WeightStore::from_tensors("init", tensors)?)
}

/// What persists between epochs besides the weights (`state.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    pub next_epoch: usize,
    pub global_step: u64,
    pub max_id: u64,
    pub lr: f64,
    pub adam_steps: BTreeMap<String, i64>,
    /// Where a run stopped inside epoch `next_epoch` (absent after a finished epoch).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mid_epoch: Option<MidEpoch>,
}

/// A position inside an epoch: the next pair is `pairs[pair]` of the clip at `order[clip]`,
/// with the clip's tracking state as the previous step left it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MidEpoch {
    pub clip: usize,
    pub pair: usize,
    pub track: TrackState,
}

/// When an invocation stops early (the run stays resumable).
#[derive(Clone, Debug, Default)]
pub struct RunLimits {
    /// Stop after this many finished epochs of this invocation.
    pub epochs_this_run: Option<usize>,
    /// Stop after this many steps of this invocation (mid-epoch if need be).
    pub steps_this_run: Option<u64>,
    /// Stop after the current step once this is set (the Ctrl-C / SIGTERM handler sets it).
    pub interrupt: Option<Arc<AtomicBool>>,
}

/// One step's losses (a row of `losses.csv`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepRow {
    pub epoch: usize,
    pub step: u64,
    pub stage: String,
    pub clip: String,
    pub frame: u32,
    pub lr: f64,
    pub loss: f64,
    pub seg: f64,
    pub flow: f64,
    pub tracking: f64,
}

/// One epoch's summary (a row of `epochs.csv`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpochRow {
    pub epoch: usize,
    pub stage: String,
    pub lr: f64,
    pub steps: u64,
    pub loss: f64,
    pub seg: f64,
    pub flow: f64,
    pub tracking: f64,
    /// Validation (eval mode, standard GT): motion segmentation and scene-flow end-point error.
    pub val_pairs: u64,
    pub val_precision: f64,
    pub val_recall: f64,
    pub val_f1: f64,
    pub val_epe: f64,
}

/// Where the data comes from and where the run goes.
pub struct RunOptions {
    pub source: DataSource,
    pub out: PathBuf,
    pub config: TrainConfig,
    /// Start from these weights instead of the seeded initialisation.
    pub init_weights: Option<PathBuf>,
    /// When to stop early (the run stays resumable).
    pub limits: RunLimits,
    pub progress: bool,
}

/// A clip's training pairs: (pc1 frame, pc2 frame), consecutive frames of the clip.
struct ClipFrames {
    name: String,
    frames: BTreeMap<u32, Frame>,
    pairs: Vec<(u32, u32)>,
}

fn cloud(f: &Frame, velocity: InputVelocity) -> RadarCloud {
    RadarCloud::from_points(&f.points, velocity)
}

/// Where the training data comes from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum DataSource {
    /// A VoD root (real or `vod-synth`): the clip table's clips of each split.
    Vod(PathBuf),
    /// A directory of `vod2mcap` logs (`*.mcap`, one clip each, split from its metadata).
    Logs(PathBuf),
}

impl DataSource {
    fn describe(&self) -> String {
        match self {
            DataSource::Vod(p) => format!("vod {}", p.display()),
            DataSource::Logs(p) => format!("logs {}", p.display()),
        }
    }

    /// Parse `source.txt` (`vod PATH` or `logs PATH`).
    pub fn parse(text: &str) -> Result<Self> {
        let t = text.trim();
        if let Some(p) = t.strip_prefix("vod ") {
            Ok(DataSource::Vod(PathBuf::from(p)))
        } else if let Some(p) = t.strip_prefix("logs ") {
            Ok(DataSource::Logs(PathBuf::from(p)))
        } else {
            Err(input_error(format!(
                "source.txt: expected 'vod PATH' or 'logs PATH', got '{t}'"
            )))
        }
    }

    /// The clips of a split with their frames, in clip order.
    fn clips(&self, split: &str) -> Result<Vec<(String, BTreeMap<u32, Frame>)>> {
        let split: Split = split.parse().map_err(input_error)?;
        let mut out = Vec::new();
        match self {
            DataSource::Vod(dir) => {
                let root = VodRoot::open(dir)?;
                for clip in root.clips().in_split(split) {
                    let mut frames = BTreeMap::new();
                    for id in root.frame_ids_in(clip) {
                        frames.insert(id, root.load_frame(id, RadarVariant::Single)?);
                    }
                    out.push((clip.name.clone(), frames));
                }
            }
            DataSource::Logs(dir) => {
                for (p, log) in logs_in_split(dir, split)? {
                    let (frames, _trunc) =
                        log.read_all().with_context(|| format!("{}", p.display()))?;
                    let frames = frames.iter().map(|f| (f.frame_id, f.to_frame())).collect();
                    out.push((log.metadata().clip.clone(), frames));
                }
            }
        }
        Ok(out)
    }
}

/// The `vod2mcap` logs (`*.mcap`) of `dir` whose metadata puts them in `split`, in path order,
/// opened.
pub fn logs_in_split(dir: &Path, split: Split) -> Result<Vec<(PathBuf, crate::log::LogReader)>> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|source| crate::dataset::DatasetError::Io {
            path: dir.to_path_buf(),
            source,
        })?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    paths.sort();
    let mut out = Vec::new();
    for p in paths {
        let log = crate::log::LogReader::open(&p).with_context(|| format!("{}", p.display()))?;
        if log.metadata().split == Some(split) {
            out.push((p, log));
        }
    }
    Ok(out)
}

fn load_clips(
    src: &DataSource,
    split: &str,
    rules: GtRules,
    max_pairs: usize,
) -> Result<Vec<ClipFrames>> {
    let mut out = Vec::new();
    let mut no_ego = Vec::new();
    for (name, frames) in src.clips(split)? {
        let ids: Vec<u32> = frames.keys().copied().collect();
        let mut pairs = Vec::new();
        for w in ids.windows(2) {
            let (f2, f1) = (w[0], w[1]);
            if f1 != f2 + 1 {
                continue;
            }
            let l1 = rules.label_frame_for_pc1(f1);
            let l2 = rules.label_frame_for_pc2(f1, f2);
            let ok = |id: u32| frames.get(&id).is_some_and(|f: &Frame| f.labels.is_some());
            let posed = |id: u32| frames.get(&id).is_some_and(|f: &Frame| f.pose.is_some());
            // A pair needs both scans' poses and both label files (the original skipped such
            // frames silently; here they are skipped too).
            if ok(l1) && ok(l2) && posed(f1) && posed(f2) && !frames[&f1].points.is_empty() {
                if pair_t_ego(&frames[&f1], &frames[&f2], rules).is_some() {
                    pairs.push((f1, f2));
                } else {
                    no_ego.push(format!("{name} {f2:05}->{f1:05}"));
                }
            }
            if max_pairs > 0 && pairs.len() >= max_pairs {
                break;
            }
        }
        if !pairs.is_empty() {
            out.push(ClipFrames {
                name,
                frames,
                pairs,
            });
        }
    }
    if !no_ego.is_empty() {
        // A warning (printed under --quiet too), in the tools' `TOOL: warning:` form; the
        // library does not depend on `cli`.
        eprintln!(
            "ratrack-train: warning: split '{split}': {} pair(s) skipped, their ego motion fails \
             the gate in both odom and map poses (3 m / 10 deg per frame): {}",
            no_ego.len(),
            no_ego.join(", ")
        );
    }
    Ok(out)
}

/// The pair's `T_ego` ([`pair_ego_motion`]); `None` also for a missing pose.
fn pair_t_ego(fr1: &Frame, fr2: &Frame, rules: GtRules) -> Option<nalgebra::Matrix4<f64>> {
    pair_ego_motion(
        fr1.pose.as_ref()?,
        &fr1.calib,
        fr2.pose.as_ref()?,
        &fr2.calib,
        rules,
    )
}

fn pair_step_gt(
    c: &ClipFrames,
    f1: u32,
    f2: u32,
    rules: GtRules,
    min_pts: usize,
) -> Result<super::step::StepGt> {
    let fr1 = &c.frames[&f1];
    let fr2 = &c.frames[&f2];
    let lb1 = &c.frames[&rules.label_frame_for_pc1(f1)];
    let lb2 = &c.frames[&rules.label_frame_for_pc2(f1, f2)];
    let pc1: Vec<_> = fr1.points.iter().map(|p| p.xyz()).collect();
    let pc2: Vec<_> = fr2.points.iter().map(|p| p.xyz()).collect();
    let t_ego = pair_t_ego(fr1, fr2, rules).ok_or_else(|| {
        anyhow!("frames {f2}->{f1}: no pose or no ego motion that passes the gate")
    })?;
    let g = pair_gt(
        &PairInputs {
            pc1: &pc1,
            pc2: &pc2,
            labels1: lb1.labels.as_deref().unwrap_or(&[]),
            calib_labels1: &lb1.calib,
            labels2: lb2.labels.as_deref().unwrap_or(&[]),
            calib_labels2: &lb2.calib,
            t_ego,
        },
        rules,
        min_pts,
    )
    .map_err(|e| input_error(format!("frames {f1}/{f2}: {e}")))?;
    Ok(g.step)
}

fn save_weights(net: &TrainNet, path: &Path) -> Result<()> {
    let store = WeightStore::from_tensors(path, net.state_dict()?)?;
    write_atomic(path, &store.to_safetensors_bytes()?)
        .with_context(|| format!("{}", path.display()))
}

fn save_state(dir: &Path, state: &TrainState, adam: &Adam) -> Result<()> {
    let dev = Device::Cpu;
    let mut tensors = Vec::new();
    for (k, s) in &adam.state {
        tensors.push((
            format!("adam.{k}.exp_avg"),
            Tensor::from_vec(s.exp_avg.clone(), s.exp_avg.len(), &dev)?,
        ));
        tensors.push((
            format!("adam.{k}.exp_avg_sq"),
            Tensor::from_vec(s.exp_avg_sq.clone(), s.exp_avg_sq.len(), &dev)?,
        ));
    }
    let store = WeightStore::from_tensors("state", tensors)?;
    write_atomic(
        dir.join("state.safetensors"),
        &store.to_safetensors_bytes()?,
    )?;
    write_atomic(
        dir.join("state.json"),
        serde_json::to_string_pretty(state)?.as_bytes(),
    )?;
    Ok(())
}

/// A file of a run directory, read for `--resume`: unreadable is bad input (exit 2), named.
fn read_run_file(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|e| crate::dataset::DatasetError::io(path, e).into())
}

/// A training configuration file (`--config`, a run directory's `config.toml`), read and
/// checked; either failure is bad input naming the file.
pub fn read_config(path: &Path) -> Result<TrainConfig> {
    TrainConfig::from_toml(&read_run_file(path)?)
        .map_err(|e| input_error(format!("{}: {e}", path.display())))
}

fn load_state(dir: &Path, cfg: &TrainConfig) -> Result<(TrainState, Adam)> {
    let state_path = dir.join("state.json");
    let text = read_run_file(&state_path)?;
    let st: TrainState =
        serde_json::from_str(&text).with_context(|| format!("{}", state_path.display()))?;
    let tensors_path = dir.join("state.safetensors");
    let t = candle_core::safetensors::load(&tensors_path, &Device::Cpu)
        .with_context(|| format!("{}", tensors_path.display()))?;
    let mut adam = Adam::new(cfg.adam);
    adam.lr = st.lr;
    for (k, &step) in &st.adam_steps {
        let get = |f: &str| -> Result<Vec<f32>> {
            Ok(values(
                t.get(&format!("adam.{k}.{f}"))
                    .ok_or_else(|| anyhow!("state: no adam.{k}.{f}"))?,
            )?)
        };
        adam.state.insert(
            k.clone(),
            AdamState {
                exp_avg: get("exp_avg")?,
                exp_avg_sq: get("exp_avg_sq")?,
                step,
            },
        );
    }
    Ok((st, adam))
}

fn write_csv<T: Serialize>(path: &Path, rows: &[T]) -> Result<()> {
    let mut w = csv::Writer::from_writer(Vec::new());
    for r in rows {
        w.serialize(r)?;
    }
    write_atomic(path, &w.into_inner().map_err(|e| anyhow!("{e}"))?)?;
    Ok(())
}

fn read_csv<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<Vec<T>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let mut r = csv::Reader::from_path(path)?;
    Ok(r.deserialize().collect::<Result<Vec<T>, _>>()?)
}

/// Motion-segmentation counts of one rule against the GT moving mask.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct SegmentationScore {
    /// The rule's threshold (the network's score, or |v_r_compensated| in m/s).
    pub threshold: f64,
    pub tp: u64,
    pub fp: u64,
    #[serde(rename = "fn")]
    pub fn_: u64,
    pub tn: u64,
    pub precision: f64,
    pub recall: f64,
    pub f1: f64,
}

impl SegmentationScore {
    fn from_counts(threshold: f64, [tp, fp, fn_, tn]: [u64; 4]) -> Self {
        let ratio = |a: u64, b: u64| if b > 0 { a as f64 / b as f64 } else { 0.0 };
        let (precision, recall) = (ratio(tp, tp + fp), ratio(tp, tp + fn_));
        let f1 = if precision + recall > 0.0 {
            2.0 * precision * recall / (precision + recall)
        } else {
            0.0
        };
        Self {
            threshold,
            tp,
            fp,
            fn_,
            tn,
            precision,
            recall,
            f1,
        }
    }

    /// The score of `score > threshold` over `(score, is_moving)` pairs.
    fn of(points: &[(f32, bool)], threshold: f64) -> Self {
        let mut counts = [0u64; 4];
        for &(s, m) in points {
            counts[match (s as f64 > threshold, m) {
                (true, true) => 0,
                (true, false) => 1,
                (false, true) => 2,
                (false, false) => 3,
            }] += 1;
        }
        Self::from_counts(threshold, counts)
    }
}

/// The thresholds of [`Validation::sweep`]: 0.05, 0.10, …, 0.95.
pub const SWEEP_THRESHOLDS: std::ops::RangeInclusive<u32> = 1..=19;

/// What [`validate`] measures on a split.
struct ValStats {
    pairs: u64,
    /// The network at `[model] moving_threshold`.
    network: SegmentationScore,
    /// The network at each of [`SWEEP_THRESHOLDS`] × 0.05.
    sweep: Vec<SegmentationScore>,
    /// |v_r_compensated| > the classical tracker's default threshold, on the same points.
    doppler: SegmentationScore,
    epe: f64,
}

/// Validation on a split in eval mode: motion-segmentation precision / recall / F1 (cls >
/// `[model] moving_threshold`, and a sweep of thresholds, against the GT moving mask; beside
/// it the classical tracker's Doppler rule on the same points) and the scene-flow end-point
/// error (mean ‖warp − target‖). Only the points inside `roi` count (VoD labels only what the
/// camera sees, so a mover outside it is "static" in the GT; `--roi camera-fov` leaves those
/// points out, as `ratrack-eval --roi` leaves out such objects).
fn validate(
    net: &mut TrainNet,
    clips: &[ClipFrames],
    cfg: &TrainConfig,
    roi: &Roi,
) -> Result<ValStats> {
    let rules = GtRules::Standard;
    let doppler_threshold =
        crate::tracker::config::SegmentationConfig::default().moving_threshold_mps;
    let mut scores: Vec<(f32, bool)> = Vec::new();
    let mut doppler: Vec<(f32, bool)> = Vec::new();
    let (mut epe, mut npts, mut pairs) = (0f64, 0u64, 0u64);
    for c in clips {
        let mut h = vec![0f32; 5 * 128];
        for &(f1, f2) in &c.pairs {
            let gt = pair_step_gt(c, f1, f2, rules, cfg.data.min_obj_points)?;
            let out = Pass::new(net, false).forward(
                &cloud(&c.frames[&f1], cfg.model.input_velocity),
                &cloud(&c.frames[&f2], cfg.model.input_velocity),
                &h,
            )?;
            h = out.h_out.clone();
            let cls = values(&out.cls)?;
            let w = values(&out.warp)?;
            let frame = &c.frames[&f1];
            let points = &frame.points;
            for (i, &m) in gt.moving.iter().enumerate() {
                if !roi.is_none() && !roi.contains(points[i].xyz(), Some(&frame.calib)) {
                    continue;
                }
                scores.push((cls[i], m));
                doppler.push((points[i].v_r_compensated.abs(), m));
                let t = gt.flow_target[i];
                epe += ((w[i * 3] as f64 - t[0]).powi(2)
                    + (w[i * 3 + 1] as f64 - t[1]).powi(2)
                    + (w[i * 3 + 2] as f64 - t[2]).powi(2))
                .sqrt();
                npts += 1;
            }
            pairs += 1;
        }
    }
    Ok(ValStats {
        pairs,
        network: SegmentationScore::of(&scores, cfg.model.moving_threshold),
        sweep: SWEEP_THRESHOLDS
            .map(|k| SegmentationScore::of(&scores, f64::from(k) / 20.0))
            .collect(),
        doppler: SegmentationScore::of(&doppler, doppler_threshold),
        epe: if npts > 0 {
            epe / npts as f64
        } else {
            f64::NAN
        },
    })
}

/// Motion segmentation and scene flow of `weights` on a split (what the per-epoch validation
/// computes, on any data): `ratrack-train validate`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Validation {
    pub split: String,
    pub clips: usize,
    pub pairs: u64,
    /// The region whose points count (`ratrack-eval --roi` syntax; `none` = every point).
    pub roi: String,
    /// Points counted (inside the region).
    pub points: u64,
    /// The network's moving threshold (`[model] moving_threshold`) and its scores.
    pub threshold: f64,
    pub precision: f64,
    pub recall: f64,
    pub f1: f64,
    /// Mean scene-flow end-point error (m) against the standard GT.
    pub epe: f64,
    /// The network's scores at the thresholds 0.05, 0.10, …, 0.95 (to calibrate
    /// `moving_threshold` on a split the model was not trained on).
    pub sweep: Vec<SegmentationScore>,
    /// The classical tracker's default rule (|v_r_compensated| > 0.3 m/s) on the same points:
    /// what the Doppler velocity alone separates.
    pub doppler: SegmentationScore,
}

/// [`Validation`] of a weight file on a split of `source` (standard GT rules, eval mode).
pub fn validate_weights(
    source: &DataSource,
    split: &str,
    weights: &Path,
    cfg: &TrainConfig,
    roi: &Roi,
) -> Result<Validation> {
    let max = cfg.data.val_pairs_limit();
    let clips = load_clips(source, split, GtRules::Standard, max)?;
    if clips.is_empty() {
        return Err(input_error(format!(
            "{}: no pair with labels and poses in split '{split}'",
            source.describe()
        )));
    }
    let mut net = TrainNet::load(weights)?;
    net.arithmetic = cfg.compute.arithmetic;
    net.temporal = cfg.model.temporal_feature;
    let v = validate(&mut net, &clips, cfg, roi)?;
    Ok(Validation {
        split: split.to_string(),
        clips: clips.len(),
        pairs: v.pairs,
        roi: roi.describe(),
        points: v.network.tp + v.network.fp + v.network.tn + v.network.fn_,
        threshold: v.network.threshold,
        precision: v.network.precision,
        recall: v.network.recall,
        f1: v.network.f1,
        epe: v.epe,
        sweep: v.sweep,
        doppler: v.doppler,
    })
}

/// The clip order of an epoch: table order, or (with `shuffle`) a Fisher–Yates permutation
/// seeded by (seed, epoch) alone, so a resumed run shuffles exactly as an uninterrupted one.
pub fn clip_order(n: usize, shuffle: bool, seed: u64, epoch: usize) -> Vec<usize> {
    let mut order: Vec<usize> = (0..n).collect();
    if shuffle {
        let mut rng = ChaCha8Rng::seed_from_u64(
            seed ^ 0x9E37_79B9_7F4A_7C15u64.wrapping_mul(epoch as u64 + 1),
        );
        for i in (1..n).rev() {
            order.swap(i, rng.random_range(0..=i));
        }
    }
    order
}

/// Steps between two lines of [`PlainProgress`].
const LOG_EVERY: usize = 100;

/// The progress bar's stand-in when stderr is not a terminal: one line every
/// [`LOG_EVERY`] steps with the mean loss of those steps, the pace and the time left.
struct PlainProgress {
    todo: usize,
    done: usize,
    loss_sum: f64,
    started: std::time::Instant,
}

impl PlainProgress {
    fn new(todo: usize) -> Self {
        Self {
            todo,
            done: 0,
            loss_sum: 0.0,
            started: std::time::Instant::now(),
        }
    }

    fn step(&mut self, epoch: usize, epochs: usize, loss: f64) {
        self.done += 1;
        self.loss_sum += loss;
        if !self.done.is_multiple_of(LOG_EVERY) && self.done != self.todo {
            return;
        }
        let per_step = self.started.elapsed().as_secs_f64() / self.done as f64;
        let left = (self.todo.saturating_sub(self.done) as f64 * per_step).round() as u64;
        let n = match self.done % LOG_EVERY {
            0 => LOG_EVERY,
            r => r,
        };
        eprintln!(
            "ratrack-train: epoch {epoch}/{epochs}, step {}/{} of this run, loss {:.4} (mean of the last {n}), {per_step:.2} s/step, {}m{:02}s left",
            self.done,
            self.todo,
            self.loss_sum / n as f64,
            left / 60,
            left % 60
        );
        self.loss_sum = 0.0;
    }
}

/// Summary of a finished invocation.
#[derive(Clone, Debug)]
pub struct RunSummary {
    pub epochs: Vec<EpochRow>,
    pub next_epoch: usize,
    pub global_step: u64,
    pub finished: bool,
    /// Stopped inside an epoch (interrupt or `steps_this_run`).
    pub mid_epoch: bool,
}

/// Start a new run in `opts.out` (which must not hold a run yet).
pub fn train(opts: &RunOptions) -> Result<RunSummary> {
    opts.config
        .validate()
        .map_err(|e| input_error(format!("training configuration: {e}")))?;
    if opts.out.join("state.json").exists() {
        return Err(input_error(format!(
            "{}: already holds a run (use --resume)",
            opts.out.display()
        )));
    }
    std::fs::create_dir_all(opts.out.join("checkpoints"))
        .with_context(|| format!("{}", opts.out.display()))?;
    write_atomic(
        opts.out.join("config.toml"),
        opts.config.to_toml().as_bytes(),
    )?;
    write_atomic(
        opts.out.join("source.txt"),
        format!("{}\n", opts.source.describe()).as_bytes(),
    )?;
    let store = match &opts.init_weights {
        Some(p) => WeightStore::load_checked(p, false)?,
        None => init_store(opts.config.data.seed)?,
    };
    let mut net = TrainNet::from_store(&store)?;
    let adam = Adam::new(opts.config.adam);
    let state = TrainState {
        next_epoch: 0,
        global_step: 0,
        max_id: 0,
        lr: opts.config.adam.lr,
        adam_steps: BTreeMap::new(),
        mid_epoch: None,
    };
    run_epochs(opts, &mut net, adam, state)
}

/// Continue a run from its last finished epoch.
pub fn resume(run_dir: &Path, limits: RunLimits, progress: bool) -> Result<RunSummary> {
    let cfg = read_config(&run_dir.join("config.toml"))?;
    let src_path = run_dir.join("source.txt");
    let source = DataSource::parse(&read_run_file(&src_path)?)
        .with_context(|| format!("{}", src_path.display()))?;
    let (state, adam) = load_state(run_dir, &cfg)?;
    let mut net = TrainNet::load(&run_dir.join("model.last.safetensors"))?;
    let opts = RunOptions {
        source,
        out: run_dir.to_path_buf(),
        config: cfg,
        init_weights: None,
        limits,
        progress,
    };
    run_epochs(&opts, &mut net, adam, state)
}

fn run_epochs(
    opts: &RunOptions,
    net: &mut TrainNet,
    mut adam: Adam,
    mut state: TrainState,
) -> Result<RunSummary> {
    let cfg = &opts.config;
    net.arithmetic = cfg.compute.arithmetic;
    net.temporal = cfg.model.temporal_feature;
    let rules = cfg.data.gt_rules;
    let train_clips = load_clips(
        &opts.source,
        &cfg.data.train_split,
        rules,
        cfg.data.max_pairs_per_clip,
    )?;
    let val_max = cfg.data.val_pairs_limit();
    let val_clips = load_clips(
        &opts.source,
        &cfg.data.val_split,
        GtRules::Standard,
        val_max,
    )?;
    if train_clips.is_empty() {
        return Err(input_error(format!(
            "{}: no training pair in split '{}'",
            opts.source.describe(),
            cfg.data.train_split
        )));
    }
    // Rows up to the saved step (a crash after a step but before the state could leave more).
    let mut steps: Vec<StepRow> = read_csv::<StepRow>(&opts.out.join("losses.csv"))?
        .into_iter()
        .filter(|r| r.step <= state.global_step)
        .collect();
    let mut epochs: Vec<EpochRow> = read_csv::<EpochRow>(&opts.out.join("epochs.csv"))?
        .into_iter()
        .filter(|r| r.epoch < state.next_epoch)
        .collect();
    let total = cfg.total_epochs();
    let pairs_per_epoch: usize = train_clips.iter().map(|c| c.pairs.len()).sum();
    let limits = &opts.limits;
    let last = match limits.epochs_this_run {
        Some(n) => (state.next_epoch + n).min(total),
        None => total,
    };
    let done_in_epoch = steps.iter().filter(|r| r.epoch == state.next_epoch).count();
    let todo = (last - state.next_epoch.min(last)) * pairs_per_epoch;
    let pb = crate::util::progress_bar(todo.saturating_sub(done_in_epoch) as u64, "train");
    if !opts.progress {
        pb.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    // Without a terminal (a log file, a scheduled job) a line every LOG_EVERY steps stands in
    // for the bar, so a long run still shows where it is.
    let mut plain_log = (!opts.progress
        && crate::util::verbosity() > crate::util::Verbosity::Quiet)
        .then(|| PlainProgress::new(todo.saturating_sub(done_in_epoch)));
    let val_roi = cfg.data.val_roi().map_err(input_error)?;
    let mut track = TrackState::with_max_id(state.max_id);
    let mut mid = state.mid_epoch.take();
    let mut steps_this_run = 0u64;
    let stop_requested = |n: u64| {
        limits
            .interrupt
            .as_ref()
            .is_some_and(|f| f.load(Ordering::SeqCst))
            || limits.steps_this_run.is_some_and(|m| n >= m)
    };
    let mut stop = false;
    for epoch in state.next_epoch..last {
        let (stage, lr) = cfg
            .epoch_plan(epoch)
            .ok_or_else(|| anyhow!("epoch {epoch} beyond the schedule"))?;
        adam.lr = lr;
        let order = clip_order(
            train_clips.len(),
            cfg.data.shuffle_clips,
            cfg.data.seed,
            epoch,
        );
        let step_cfg = StepConfig {
            stage,
            weights: cfg.loss,
            mapping: rules.mapping(),
            affinity_centroid: cfg.model.affinity_centroid,
            ..StepConfig::default()
        };
        let first_row = steps
            .iter()
            .position(|r| r.epoch == epoch)
            .unwrap_or(steps.len());
        let (start_clip, start_pair) = match &mid {
            Some(m) => (m.clip, m.pair),
            None => (0, 0),
        };
        'clips: for (k, &ci) in order.iter().enumerate().skip(start_clip) {
            let c = &train_clips[ci];
            let first_pair = if k == start_clip { start_pair } else { 0 };
            match mid.take() {
                Some(m) if k == start_clip => track = m.track,
                _ => track.reset_clip(),
            }
            for (j, &(f1, f2)) in c.pairs.iter().enumerate().skip(first_pair) {
                let gt = pair_step_gt(c, f1, f2, rules, cfg.data.min_obj_points)?;
                let res = {
                    let mut pass = Pass::new(net, true);
                    train_step(
                        &mut pass,
                        &mut track,
                        &cloud(&c.frames[&f1], cfg.model.input_velocity),
                        &cloud(&c.frames[&f2], cfg.model.input_velocity),
                        &gt,
                        &step_cfg,
                    )
                    .with_context(|| format!("{} frame {f1}", c.name))?
                };
                let grads = res.backward()?;
                adam.step(net, &grads)?;
                state.global_step += 1;
                let l = &res.losses;
                let row = StepRow {
                    epoch,
                    step: state.global_step,
                    stage: format!("{stage:?}").to_lowercase(),
                    clip: c.name.clone(),
                    frame: f1,
                    lr,
                    loss: l.total.scalar()?,
                    seg: l.seg.scalar()?,
                    flow: l.flow.scalar()?,
                    tracking: l.tracking.scalar()?,
                };
                pb.set_message(format!(
                    "epoch {}/{} loss {:.4}",
                    epoch + 1,
                    total,
                    row.loss
                ));
                pb.inc(1);
                if let Some(p) = plain_log.as_mut() {
                    p.step(epoch + 1, total, row.loss);
                }
                steps.push(row);
                steps_this_run += 1;
                if stop_requested(steps_this_run) {
                    stop = true;
                    // The epoch's last step: finish the epoch (validation, checkpoint) first.
                    let (next_clip, next_pair) = if j + 1 < c.pairs.len() {
                        (k, j + 1)
                    } else {
                        (k + 1, 0)
                    };
                    if next_clip >= order.len() {
                        break 'clips;
                    }
                    state.mid_epoch = Some(MidEpoch {
                        clip: next_clip,
                        pair: next_pair,
                        track: {
                            let mut t = track.clone();
                            if next_pair == 0 {
                                t.reset_clip();
                            }
                            t
                        },
                    });
                    state.max_id = track.max_id() as u64;
                    state.lr = lr;
                    state.adam_steps = adam
                        .state
                        .iter()
                        .map(|(k, s)| (k.clone(), s.step))
                        .collect();
                    save_weights(net, &opts.out.join("model.last.safetensors"))?;
                    write_csv(&opts.out.join("losses.csv"), &steps)?;
                    save_state(&opts.out, &state, &adam)?;
                    pb.finish_and_clear();
                    return Ok(RunSummary {
                        epochs,
                        next_epoch: state.next_epoch,
                        global_step: state.global_step,
                        finished: false,
                        mid_epoch: true,
                    });
                }
            }
        }
        let ep = &steps[first_row..];
        let mean =
            |f: &dyn Fn(&StepRow) -> f64| ep.iter().map(f).sum::<f64>() / ep.len().max(1) as f64;
        let v = validate(net, &val_clips, cfg, &val_roi)?;
        let (vp, prec, rec, f1, epe) = (
            v.pairs,
            v.network.precision,
            v.network.recall,
            v.network.f1,
            v.epe,
        );
        epochs.push(EpochRow {
            epoch,
            stage: format!("{stage:?}").to_lowercase(),
            lr,
            steps: ep.len() as u64,
            loss: mean(&|r| r.loss),
            seg: mean(&|r| r.seg),
            flow: mean(&|r| r.flow),
            tracking: mean(&|r| r.tracking),
            val_pairs: vp,
            val_precision: prec,
            val_recall: rec,
            val_f1: f1,
            val_epe: epe,
        });
        // Checkpoint, then the state that points past it.
        save_weights(
            net,
            &opts
                .out
                .join("checkpoints")
                .join(format!("epoch_{epoch:03}.safetensors")),
        )?;
        save_weights(net, &opts.out.join("model.last.safetensors"))?;
        write_csv(&opts.out.join("losses.csv"), &steps)?;
        write_csv(&opts.out.join("epochs.csv"), &epochs)?;
        super::report::write_report(&opts.out, cfg, &steps, &epochs)?;
        state.next_epoch = epoch + 1;
        state.max_id = track.max_id() as u64;
        state.lr = lr;
        state.adam_steps = adam
            .state
            .iter()
            .map(|(k, s)| (k.clone(), s.step))
            .collect();
        state.mid_epoch = None;
        save_state(&opts.out, &state, &adam)?;
        if stop {
            break;
        }
    }
    pb.finish_and_clear();
    Ok(RunSummary {
        epochs,
        next_epoch: state.next_epoch,
        global_step: state.global_step,
        finished: state.next_epoch >= total,
        mid_epoch: false,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn segmentation_scores_count_strictly_above_the_threshold() {
        // (score, moving): 2 TP, 1 FP, 1 FN (0.5 is not above 0.5), 2 TN.
        let pts = [
            (0.9, true),
            (0.6, true),
            (0.7, false),
            (0.5, true),
            (0.1, false),
            (0.5, false),
        ];
        let s = SegmentationScore::of(&pts, 0.5);
        assert_eq!((s.tp, s.fp, s.fn_, s.tn), (2, 1, 1, 2));
        assert_eq!((s.precision, s.recall), (2.0 / 3.0, 2.0 / 3.0));
        assert!((s.f1 - 2.0 / 3.0).abs() < 1e-15);
        // Nothing predicted: precision and F1 are 0, not NaN.
        let none = SegmentationScore::of(&pts, 0.95);
        assert_eq!(
            (none.tp, none.fp, none.precision, none.f1),
            (0, 0, 0.0, 0.0)
        );
        assert_eq!(none.recall, 0.0);
        // The sweep's thresholds are exact twentieths (its 0.50 row is the default's).
        let t: Vec<f64> = SWEEP_THRESHOLDS.map(|k| f64::from(k) / 20.0).collect();
        assert_eq!((t.len(), t[0], t[9], t[18]), (19, 0.05, 0.5, 0.95));
    }

    #[test]
    fn clip_order_is_a_seeded_permutation_per_epoch() {
        assert_eq!(clip_order(5, false, 1, 3), vec![0, 1, 2, 3, 4]);
        let a = clip_order(13, true, 1234, 0);
        let mut s = a.clone();
        s.sort_unstable();
        assert_eq!(s, (0..13).collect::<Vec<_>>());
        assert_eq!(a, clip_order(13, true, 1234, 0), "deterministic");
        assert_ne!(
            a,
            clip_order(13, true, 1234, 1),
            "another epoch, another order"
        );
        assert_ne!(
            a,
            clip_order(13, true, 99, 0),
            "another seed, another order"
        );
    }

    #[test]
    fn init_is_seeded_and_complete() {
        let a = init_store(7).unwrap();
        let b = init_store(7).unwrap();
        assert!(a.first_difference(&b).is_none());
        assert!(a.first_difference(&init_store(8).unwrap()).is_some());
        assert!(a.check(&Architecture::track4d()).is_ok());
        let net = TrainNet::from_store(&a).unwrap();
        let s = net.bn_stats("pn_head.sa1.mlps.0.layer0.bn.bn").unwrap();
        assert!(s.running_var.iter().all(|&v| v == 1.0) && s.num_batches_tracked == 0);
    }
}
