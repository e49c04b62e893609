//! Golden training sets (`tests/fixtures/ratrack-train` layout): run the original's training
//! steps through the port and compare every recorded quantity with the README's tolerances.
//!
//! The run: stage 1 = three steps of the segmentation loss from the forward set's weights with
//! a fresh Adam (lr 1e-3); stage 2 = three steps of the full loss from the forward weights
//! overlaid with `stage2_start.safetensors` (state-dict entries, Adam state, `max_id`) at lr
//! `0.0009408999999999999`. Step 1 of each stage is compared sharply (the `sharp` and
//! per-parameter tolerances), steps 2 and 3 loosely (`trajectory`), because the original's own
//! trajectory is sensitive to summation order. The GT of each step (moving mask, flow targets,
//! GT objects) is read from the set, so that a failure here points at the forward, the losses,
//! the gradients or Adam, not at the label code (checked separately).

use std::collections::{BTreeMap, HashMap, HashSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};
use candle_core::{DType, Device, Tensor};
use serde_json::Value;

use super::adam::{Adam, AdamConfig, AdamState};
use super::losses::{MapKey, Stage};
use super::net::{Arithmetic, Pass, TrainNet};
use super::ops::values;
use super::step::{train_step, MappingRule, StepConfig, StepGt, StepResult, TrackState};
use crate::model::weights::WeightStore;
use crate::model::RadarCloud;

/// A golden training set and the forward set holding its weights.
pub struct GoldenTrainSet {
    pub dir: PathBuf,
    pub json: Value,
    pub tensors: HashMap<String, Tensor>,
    pub stage2_start: HashMap<String, Tensor>,
    /// `frame{t}.radar` as clouds (xyz, `[RCS, v_r]`).
    pub frames: Vec<RadarCloud>,
    pub weights: WeightStore,
}

fn load_st(path: &Path) -> Result<HashMap<String, Tensor>> {
    candle_core::safetensors::load(path, &Device::Cpu)
        .with_context(|| format!("{}: cannot read safetensors", path.display()))
}

fn f64s(t: &Tensor) -> Result<Vec<f64>> {
    Ok(t.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>()?)
}

fn i64s(t: &Tensor) -> Result<Vec<i64>> {
    Ok(t.to_dtype(DType::I64)?.flatten_all()?.to_vec1::<i64>()?)
}

impl GoldenTrainSet {
    /// `dir`: the training set; `forward`: the forward set with `weights.safetensors` or
    /// `weights.t7`.
    pub fn load(dir: &Path, forward: &Path) -> Result<Self> {
        let jpath = dir.join("train.json");
        let text =
            std::fs::read_to_string(&jpath).with_context(|| format!("{}", jpath.display()))?;
        let text = text
            .replace("-Infinity", "null")
            .replace("Infinity", "null")
            .replace("NaN", "null");
        let json: Value =
            serde_json::from_str(&text).with_context(|| format!("{}", jpath.display()))?;
        let tensors = load_st(&dir.join("train.safetensors"))?;
        let stage2_start = load_st(&dir.join("stage2_start.safetensors"))?;
        let fr = load_st(&dir.join("frames.safetensors"))?;
        let mut frames = Vec::new();
        for t in 0.. {
            let Some(r) = fr.get(&format!("frame{t}.radar")) else {
                break;
            };
            let rows: Vec<Vec<f32>> = r.to_dtype(DType::F32)?.to_vec2()?;
            frames.push(RadarCloud {
                xyz: rows.iter().map(|r| [r[0], r[1], r[2]]).collect(),
                feat: rows.iter().map(|r| [r[3], r[4]]).collect(),
                v_comp: rows.iter().map(|r| r[5]).collect(),
            });
        }
        let wpath = ["weights.safetensors", "weights.t7"]
            .iter()
            .map(|f| forward.join(f))
            .find(|p| p.exists())
            .ok_or_else(|| {
                anyhow!(
                    "{}: no weights.safetensors or weights.t7",
                    forward.display()
                )
            })?;
        let weights = WeightStore::load_checked(&wpath, false)?;
        Ok(Self {
            dir: dir.to_path_buf(),
            json,
            tensors,
            stage2_start,
            frames,
            weights,
        })
    }

    fn steps(&self) -> Result<&Vec<Value>> {
        self.json["steps"]
            .as_array()
            .ok_or_else(|| anyhow!("train.json has no steps"))
    }

    fn tensor(&self, key: &str) -> Result<&Tensor> {
        self.tensors
            .get(key)
            .ok_or_else(|| anyhow!("train.safetensors has no {key}"))
    }

    /// The GT of a step as the original computed it (from the set, not from the labels).
    pub fn step_gt(&self, stage: u64, step: u64, rec: &Value) -> Result<StepGt> {
        let p = format!("s{stage}.step{step}");
        let moving = i64s(self.tensor(&format!("{p}.pc1.gt_cls"))?)?
            .into_iter()
            .map(|v| v != 0)
            .collect::<Vec<_>>();
        let gf = f64s(self.tensor(&format!("{p}.gt_flow"))?)?;
        let n = moving.len();
        let flow_target = (0..n).map(|i| [gf[i], gf[n + i], gf[2 * n + i]]).collect();
        let fop = &rec["fop_pc1"];
        let mut objects = Vec::new();
        for id in fop["gt_objects"].as_array().into_iter().flatten() {
            let id = id
                .as_i64()
                .ok_or_else(|| anyhow!("gt_objects: not an id"))?;
            let pts = fop["gt_objects_point_indices"][id.to_string()]
                .as_array()
                .ok_or_else(|| anyhow!("gt_objects_point_indices: no {id}"))?
                .iter()
                .map(|v| v.as_u64().map(|v| v as usize))
                .collect::<Option<Vec<_>>>()
                .ok_or_else(|| anyhow!("gt_objects_point_indices: not an index"))?;
            objects.push((id, pts));
        }
        Ok(StepGt {
            moving,
            flow_target,
            objects,
        })
    }
}

/// What the port recorded at one step.
pub struct StepRecord {
    pub stage: u64,
    pub step: u64,
    pub result: StepResult,
    /// Parameters with a gradient: (norm, sum) in f64 and the flat gradient.
    pub grads: BTreeMap<String, (f64, f64, Vec<f32>)>,
    pub grad_none: Vec<String>,
    /// Every parameter after the step.
    pub post: BTreeMap<String, Vec<f32>>,
    pub bn: Vec<(String, Vec<f32>, Vec<f32>, i64)>,
    pub adam_step: BTreeMap<String, i64>,
}

fn norm_sum(v: &[f32]) -> (f64, f64) {
    let n = v
        .iter()
        .map(|&x| (x as f64) * (x as f64))
        .sum::<f64>()
        .sqrt();
    let s = v.iter().map(|&x| x as f64).sum::<f64>();
    (n, s)
}

/// Run one stage's steps from a network and optimiser state.
fn run_stage(
    set: &GoldenTrainSet,
    net: &mut TrainNet,
    adam: &mut Adam,
    state: &mut TrackState,
    stage: u64,
) -> Result<Vec<StepRecord>> {
    let mut out = Vec::new();
    for rec in set
        .steps()?
        .iter()
        .filter(|s| s["stage"].as_u64() == Some(stage))
    {
        let step = rec["step"]
            .as_u64()
            .ok_or_else(|| anyhow!("step without number"))?;
        let f1 = rec["pc1_frame"]
            .as_u64()
            .ok_or_else(|| anyhow!("pc1_frame"))? as usize;
        let f2 = rec["pc2_frame"]
            .as_u64()
            .ok_or_else(|| anyhow!("pc2_frame"))? as usize;
        let (pc1, pc2) = (
            set.frames.get(f1).ok_or_else(|| anyhow!("no frame {f1}"))?,
            set.frames.get(f2).ok_or_else(|| anyhow!("no frame {f2}"))?,
        );
        if rec["new_seq"].as_bool() == Some(true) {
            state.reset_clip();
        }
        let gt = set.step_gt(stage, step, rec)?;
        let cfg = StepConfig {
            stage: if rec["pretrain"].as_bool() == Some(true) {
                Stage::Segmentation
            } else {
                Stage::Full
            },
            mapping: MappingRule::Greedy,
            ..StepConfig::default()
        };
        let result = {
            let mut pass = Pass::new(net, true);
            train_step(&mut pass, state, pc1, pc2, &gt, &cfg)?
        };
        let gs = result.backward()?;
        let mut grads = BTreeMap::new();
        let mut grad_none = Vec::new();
        for (name, var) in &net.params {
            match gs.get(var.as_tensor()) {
                Some(g) => {
                    let v = values(g)?;
                    let (n, s) = norm_sum(&v);
                    grads.insert(name.clone(), (n, s, v));
                }
                None => grad_none.push(name.clone()),
            }
        }
        adam.lr = rec["lr"].as_f64().ok_or_else(|| anyhow!("lr"))?;
        adam.step(net, &gs)?;
        let mut post = BTreeMap::new();
        for (name, var) in &net.params {
            post.insert(name.clone(), values(var.as_tensor())?);
        }
        let bn = net
            .bn
            .iter()
            .map(|(k, s)| {
                (
                    k.clone(),
                    s.running_mean.clone(),
                    s.running_var.clone(),
                    s.num_batches_tracked,
                )
            })
            .collect();
        let adam_step = adam
            .state
            .iter()
            .map(|(k, s)| (k.clone(), s.step))
            .collect();
        out.push(StepRecord {
            stage,
            step,
            result,
            grads,
            grad_none,
            post,
            bn,
            adam_step,
        });
    }
    Ok(out)
}

/// Run both stages as the README's "Checking a port" describes, in the original's arithmetic.
pub fn run(set: &GoldenTrainSet) -> Result<Vec<StepRecord>> {
    run_with(set, Arithmetic::Golden)
}

/// [`run`] in the given arithmetic (the fast one is compared with the golden values to show
/// how far its rounding takes it).
pub fn run_with(set: &GoldenTrainSet, arithmetic: Arithmetic) -> Result<Vec<StepRecord>> {
    let mut net = TrainNet::from_store(&set.weights)?;
    net.arithmetic = arithmetic;
    let mut adam = Adam::new(AdamConfig::default());
    let mut state = TrackState::default();
    let mut recs = run_stage(set, &mut net, &mut adam, &mut state, 1)?;

    let mut net = TrainNet::from_store(&set.weights)?;
    net.arithmetic = arithmetic;
    let n = net.overlay(&set.stage2_start)?;
    if n == 0 {
        bail!("stage2_start.safetensors: no state-dict entry");
    }
    let mut adam = Adam::new(AdamConfig::default());
    for (k, t) in &set.stage2_start {
        if let Some(p) = k
            .strip_prefix("adam.")
            .and_then(|r| r.strip_suffix(".step"))
        {
            let get = |f: &str| -> Result<Vec<f32>> {
                values(
                    set.stage2_start
                        .get(&format!("adam.{p}.{f}"))
                        .ok_or_else(|| anyhow!("stage2_start: no adam.{p}.{f}"))?,
                )
                .map_err(Into::into)
            };
            adam.state.insert(
                p.to_string(),
                AdamState {
                    exp_avg: get("exp_avg")?,
                    exp_avg_sq: get("exp_avg_sq")?,
                    step: i64s(t)?[0],
                },
            );
        }
    }
    let max_id = set
        .stage2_start
        .get("max_id")
        .map(i64s)
        .transpose()?
        .and_then(|v| v.first().copied())
        .ok_or_else(|| anyhow!("stage2_start: no max_id"))?;
    let mut state = TrackState::with_max_id(max_id as u64);
    recs.extend(run_stage(set, &mut net, &mut adam, &mut state, 2)?);
    Ok(recs)
}

/// One compared quantity: its worst deviation, the tolerance at that element, and where.
#[derive(Clone, Debug)]
pub struct Row {
    pub stage: u64,
    pub step: u64,
    pub name: String,
    pub worst: f64,
    pub tol: f64,
    /// worst / tol (0 for exact matches, ∞ for an integer or shape mismatch).
    pub ratio: f64,
    pub pass: bool,
    pub detail: String,
}

struct Cmp<'a> {
    rows: Vec<Row>,
    stage: u64,
    step: u64,
    tols: &'a Value,
}

impl Cmp<'_> {
    fn push(&mut self, name: &str, worst: f64, tol: f64, ratio: f64, detail: String) {
        self.rows.push(Row {
            stage: self.stage,
            step: self.step,
            name: name.to_string(),
            worst,
            tol,
            ratio,
            pass: ratio <= 1.0,
            detail,
        });
    }

    fn tol(&self, key: &str) -> Result<f64> {
        self.tols[key]
            .as_f64()
            .ok_or_else(|| anyhow!("tolerances: no {key}"))
    }

    /// Element-wise |got − want| ≤ tol.
    fn floats(&mut self, name: &str, got: &[f64], want: &[f64], tol: f64) {
        if got.len() != want.len() {
            let d = format!("length {} vs golden {}", got.len(), want.len());
            self.push(name, f64::INFINITY, tol, f64::INFINITY, d);
            return;
        }
        let (mut worst, mut at) = (0f64, 0usize);
        for (i, (a, b)) in got.iter().zip(want).enumerate() {
            let d = (a - b).abs();
            if d > worst || d.is_nan() {
                worst = if d.is_nan() { f64::INFINITY } else { d };
                at = i;
            }
        }
        let detail = if got.is_empty() {
            String::new()
        } else {
            format!("at [{at}]")
        };
        self.push(name, worst, tol, worst / tol, detail);
    }

    fn exact<T: PartialEq + std::fmt::Debug>(&mut self, name: &str, got: &T, want: &T) {
        if got == want {
            self.push(name, 0.0, 0.0, 0.0, "exact".into());
        } else {
            let g = format!("{got:?}");
            let w = format!("{want:?}");
            let cut = |s: &str| s.chars().take(120).collect::<String>();
            let d = format!("port {} vs golden {}", cut(&g), cut(&w));
            self.push(name, f64::INFINITY, 0.0, f64::INFINITY, d);
        }
    }
}

fn json_i64s(v: &Value) -> Option<Vec<i64>> {
    v.as_array()?.iter().map(|x| x.as_i64()).collect()
}

fn json_nested(v: &Value) -> Option<Vec<Vec<i64>>> {
    v.as_array()?.iter().map(json_i64s).collect()
}

fn mapping_json(v: &Value) -> Option<Vec<(Option<i64>, i64)>> {
    v.as_array()?
        .iter()
        .map(|e| {
            let a = e.as_array()?;
            let key = if a.first()?.as_str() == Some("__unmatched__") {
                None
            } else {
                Some(a.first()?.as_i64()?)
            };
            Some((key, a.get(1)?.as_i64()?))
        })
        .collect()
}

fn mapping_port(m: &[(MapKey, i64)]) -> Vec<(Option<i64>, i64)> {
    m.iter()
        .map(|(k, t)| {
            (
                match k {
                    MapKey::Gt(g) => Some(*g),
                    MapKey::Unmatched => None,
                },
                *t,
            )
        })
        .collect()
}

/// Compare every recorded step with the set.
pub fn compare(set: &GoldenTrainSet, recs: &[StepRecord]) -> Result<Vec<Row>> {
    let steps = set.steps()?;
    let tol_all = &set.json["tolerances"];
    let mut rows = Vec::new();
    for r in recs {
        let g = steps
            .iter()
            .find(|s| s["stage"].as_u64() == Some(r.stage) && s["step"].as_u64() == Some(r.step))
            .ok_or_else(|| anyhow!("no golden step {}.{}", r.stage, r.step))?;
        let sharp = r.step == 1;
        let tols = if sharp {
            &tol_all["sharp"]
        } else {
            &tol_all["trajectory"]
        };
        let mut c = Cmp {
            rows: Vec::new(),
            stage: r.stage,
            step: r.step,
            tols,
        };
        let res = &r.result;
        let p = format!("s{}.step{}", r.stage, r.step);
        let t = |k: &str| set.tensor(&format!("{p}.{k}"));

        // Integer fields: exact.
        c.exact(
            "n_moving",
            &(res.moving_idx.len() as i64),
            &g["n_moving"].as_i64().unwrap_or(-1),
        );
        let mv: Vec<i64> = res.moving_idx.iter().map(|&i| i as i64).collect();
        c.exact("moving_idx", &mv, &i64s(t("moving_idx")?)?);
        c.exact(
            "dbscan_labels",
            &res.dbscan_labels,
            &i64s(t("dbscan_labels")?)?,
        );
        let cl: Vec<Vec<i64>> = res
            .clusters
            .iter()
            .map(|c| c.iter().map(|&i| i as i64).collect())
            .collect();
        c.exact("clusters", &Some(cl), &json_nested(&g["clusters"]));
        c.exact(
            "track_ids",
            &Some(res.track_ids.clone()),
            &json_i64s(&g["track_ids"]),
        );
        c.exact("indices1", &res.indices1, &json_i64s(&g["indices1"]));
        c.exact(
            "m, n",
            &(res.m as i64, res.n as i64),
            &(g["m"].as_i64().unwrap_or(-1), g["n"].as_i64().unwrap_or(-1)),
        );
        c.exact(
            "max_id_after",
            &res.max_id_after,
            &g["max_id_after"].as_i64().unwrap_or(-1),
        );
        c.exact(
            "mapping_prev",
            &Some(mapping_port(&res.mapping_prev)),
            &mapping_json(&g["mapping_prev"]),
        );
        c.exact(
            "mapping_curr",
            &Some(mapping_port(&res.mapping_curr)),
            &mapping_json(&g["mapping_curr"]),
        );
        let aff_gt = res
            .aff_gt
            .as_ref()
            .map(|v| v.iter().map(|&x| x as i64).collect::<Vec<_>>());
        c.exact("aff_gt_list", &aff_gt, &json_i64s(&g["aff_gt_list"]));
        let want_none: HashSet<String> = g["grad_none"]
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(|v| v.as_str().map(String::from))
            .collect();
        let got_none: HashSet<String> = r.grad_none.iter().cloned().collect();
        let mut missing: Vec<_> = want_none.difference(&got_none).cloned().collect();
        let mut extra: Vec<_> = got_none.difference(&want_none).cloned().collect();
        missing.sort();
        extra.sort();
        c.exact(
            "grad_none set",
            &(extra, missing),
            &(Vec::new(), Vec::new()),
        );
        let want_steps: BTreeMap<String, i64> = g["adam_step"]
            .as_object()
            .into_iter()
            .flatten()
            .filter_map(|(k, v)| v.as_i64().map(|v| (k.clone(), v)))
            .collect();
        c.exact("adam_step", &r.adam_step, &want_steps);
        let want_nbt: BTreeMap<String, i64> = g["num_batches_tracked"]
            .as_object()
            .into_iter()
            .flatten()
            .filter_map(|(k, v)| v.as_i64().map(|v| (k.clone(), v)))
            .collect();
        let got_nbt: BTreeMap<String, i64> =
            r.bn.iter().map(|(k, _, _, n)| (k.clone(), *n)).collect();
        c.exact("num_batches_tracked", &got_nbt, &want_nbt);

        // Losses and their dtypes.
        let l = &res.losses;
        for (item, term) in [
            ("Loss", &l.total),
            ("SceneFlowLoss", &l.flow),
            ("TrackingLoss", &l.tracking),
            ("SegLoss", &l.seg),
        ] {
            let want = g["losses"][item]["value"].as_f64().unwrap_or(f64::NAN);
            let key = format!("loss.{item}");
            let tol = c.tol(&key)?;
            c.floats(&key, &[term.scalar()?], &[want], tol);
            c.exact(
                &format!("{key} dtype"),
                &term.dtype.to_string(),
                &g["losses"][item]["dtype"]
                    .as_str()
                    .unwrap_or("")
                    .to_string(),
            );
        }

        // Forward outputs.
        let cls: Vec<f64> = values(&res.out.cls)?.iter().map(|&x| x as f64).collect();
        let tol = c.tol("cls")?;
        c.floats("cls", &cls, &f64s(t("cls")?)?, tol);
        let w = values(&res.out.warp)?;
        let n1 = cls.len();
        let warp: Vec<f64> = (0..3)
            .flat_map(|ch| (0..n1).map(move |i| (ch, i)))
            .map(|(ch, i)| w[i * 3 + ch] as f64)
            .collect();
        let tol = c.tol("pc1_warp")?;
        c.floats("pc1_warp", &warp, &f64s(t("pc1_warp")?)?, tol);
        let h: Vec<f64> = res.out.h_out.iter().map(|&x| x as f64).collect();
        let tol = c.tol("h_out")?;
        c.floats("h_out", &h, &f64s(t("h_out")?)?, tol);
        let df: Vec<f64> = res.dbscan_features.iter().flatten().copied().collect();
        let tol = c.tol("dbscan_features")?;
        c.floats("dbscan_features", &df, &f64s(t("dbscan_features")?)?, tol);
        if let (Some(a), Ok(want)) = (&res.aff_list, t("aff_list")) {
            if let Ok(tol) = c.tol("aff_list") {
                let a: Vec<f64> = a.iter().map(|&x| x as f64).collect();
                c.floats("aff_list", &a, &f64s(want)?, tol);
            }
        }

        // BatchNorm running statistics (all 49).
        let (tm, tv) = (c.tol("bn.running_mean")?, c.tol("bn.running_var")?);
        let mut gm = Vec::new();
        let mut wm = Vec::new();
        let mut gv = Vec::new();
        let mut wv = Vec::new();
        for (k, m, v, _) in &r.bn {
            gm.extend(m.iter().map(|&x| x as f64));
            wm.extend(f64s(t(&format!("bn.{k}.running_mean"))?)?);
            gv.extend(v.iter().map(|&x| x as f64));
            wv.extend(f64s(t(&format!("bn.{k}.running_var"))?)?);
        }
        c.floats("bn.running_mean", &gm, &wm, tm);
        c.floats("bn.running_var", &gv, &wv, tv);

        // Gradients and post-step parameters.
        let gg = &g["grad"];
        let gp = &g["post"];
        if sharp {
            let pp = &tol_all["per_param_step1"][format!("stage{}", r.stage)];
            let mut worst: HashMap<&str, (f64, f64, f64, String)> = HashMap::new();
            let mut note = |q: &'static str, name: &str, d: f64, tol: f64| {
                let e = worst.entry(q).or_insert((0.0, 0.0, 0.0, String::new()));
                let ratio = if tol > 0.0 {
                    d / tol
                } else if d == 0.0 {
                    0.0
                } else {
                    f64::INFINITY
                };
                if ratio > e.2 || e.3.is_empty() {
                    *e = (d, tol, ratio, name.to_string());
                }
            };
            for (name, (n, s, v)) in &r.grads {
                let tp = &pp[name];
                let Some(gn) = gg[name]["norm"].as_f64() else {
                    continue;
                };
                let gs = gg[name]["sum"].as_f64().unwrap_or(f64::NAN);
                note(
                    "grad.norm",
                    name,
                    (n - gn).abs(),
                    tp["grad_norm_atol"].as_f64().unwrap_or(0.0),
                );
                note(
                    "grad.sum",
                    name,
                    (s - gs).abs(),
                    tp["grad_sum_atol"].as_f64().unwrap_or(0.0),
                );
                if let Ok(want) = t(&format!("grad.{name}")) {
                    let want = f64s(want)?;
                    let tol = tp["grad_elem_atol"].as_f64().unwrap_or(0.0);
                    let d = v
                        .iter()
                        .zip(&want)
                        .map(|(&a, b)| (a as f64 - b).abs())
                        .fold(
                            if v.len() == want.len() {
                                0.0
                            } else {
                                f64::INFINITY
                            },
                            f64::max,
                        );
                    note("grad (captured, element-wise)", name, d, tol);
                }
            }
            for (name, v) in &r.post {
                let (n, s) = norm_sum(v);
                let want_n = gp[name]["norm"].as_f64().unwrap_or(f64::NAN);
                let want_s = gp[name]["sum"].as_f64().unwrap_or(f64::NAN);
                let tp = &pp[name];
                let (tn, ts) = match (tp["post_norm_atol"].as_f64(), tp["post_sum_atol"].as_f64()) {
                    (Some(a), Some(b)) => (a, b),
                    // No gradient: the parameter must be unchanged (float print precision).
                    _ => (
                        1e-9 * want_n.abs().max(1.0),
                        1e-9 * want_s.abs().max(1.0) + 1e-6,
                    ),
                };
                note("post.norm", name, (n - want_n).abs(), tn);
                note("post.sum", name, (s - want_s).abs(), ts);
                if let Ok(want) = t(&format!("post.{name}")) {
                    let want = f64s(want)?;
                    let ggold = t(&format!("grad.{name}")).ok().map(f64s).transpose()?;
                    let ge = tp["grad_elem_atol"].as_f64().unwrap_or(0.0);
                    let pe = tp["post_elem_atol"].as_f64().unwrap_or(1e-6);
                    let ps = tp["post_elem_atol_sensitive"].as_f64().unwrap_or(pe);
                    let mut wr = (0.0f64, pe, 0.0f64);
                    if v.len() != want.len() {
                        wr = (f64::INFINITY, pe, f64::INFINITY);
                    } else {
                        for (i, (&a, b)) in v.iter().zip(&want).enumerate() {
                            let tol = match &ggold {
                                Some(gv) if gv[i].abs() <= ge => ps,
                                _ => pe,
                            };
                            let d = (a as f64 - b).abs();
                            if d / tol > wr.2 {
                                wr = (d, tol, d / tol);
                            }
                        }
                    }
                    note("post (captured, element-wise)", name, wr.0, wr.1);
                }
            }
            let mut keys: Vec<_> = worst.keys().copied().collect();
            keys.sort();
            for k in keys {
                let (d, tol, ratio, name) = worst[k].clone();
                c.push(k, d, tol, ratio, format!("worst: {name}"));
            }
        } else {
            let gmax = gg
                .as_object()
                .into_iter()
                .flatten()
                .filter_map(|(_, v)| v["norm"].as_f64())
                .fold(0.0, f64::max);
            let rel_tol = c.tol("grad_norm_rel_to_step_max")?;
            let mut wr = (0.0, String::new());
            for (name, (n, _, _)) in &r.grads {
                if let Some(gn) = gg[name]["norm"].as_f64() {
                    let d = (n - gn).abs() / gmax.max(f64::MIN_POSITIVE);
                    if d > wr.0 {
                        wr = (d, name.clone());
                    }
                }
            }
            c.push(
                "grad.norm / step max",
                wr.0,
                rel_tol,
                wr.0 / rel_tol,
                format!("worst: {}", wr.1),
            );
            let ptol = c.tol("post_norm_abs")?;
            let mut wp = (0.0, String::new());
            for (name, v) in &r.post {
                if let Some(want) = gp[name]["norm"].as_f64() {
                    let d = (norm_sum(v).0 - want).abs();
                    if d > wp.0 {
                        wp = (d, name.clone());
                    }
                }
            }
            c.push(
                "post.norm",
                wp.0,
                ptol,
                wp.0 / ptol,
                format!("worst: {}", wp.1),
            );
        }
        rows.extend(c.rows);
    }
    Ok(rows)
}

/// The comparison as a table, one line per quantity and step.
pub fn format_table(rows: &[Row]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<5} {:<34} {:>12} {:>12} {:>9}  {:<4}  detail",
        "step", "quantity", "worst", "tolerance", "ratio", ""
    );
    for r in rows {
        let _ = writeln!(
            s,
            "{:<5} {:<34} {:>12.3e} {:>12.3e} {:>9.3}  {:<4}  {}",
            format!("{}.{}", r.stage, r.step),
            r.name,
            r.worst,
            r.tol,
            r.ratio,
            if r.pass { "ok" } else { "FAIL" },
            r.detail
        );
    }
    s
}

/// The rows a check fails on: an integer field (any step) that differs, or a step-1 quantity
/// above `max_ratio` × its tolerance (1 = the README's rule). Steps 2 and 3 are reported
/// only: the original's own trajectory diverges there under float perturbations.
// `!(a <= b)` on purpose: a NaN ratio is a failure.
#[allow(clippy::neg_cmp_op_on_partial_ord)]
pub fn failures(rows: &[Row], max_ratio: f64) -> Vec<&Row> {
    rows.iter()
        .filter(|r| (r.tol == 0.0 || r.step == 1) && !(r.ratio <= max_ratio))
        .collect()
}

/// The worst row per (quantity, sharp/trajectory) over both stages.
// `!(a > b)` on purpose: a NaN ratio is the worst.
#[allow(clippy::neg_cmp_op_on_partial_ord)]
pub fn summary(rows: &[Row]) -> String {
    let mut worst: BTreeMap<(bool, String), &Row> = BTreeMap::new();
    for r in rows {
        let k = (r.step != 1, r.name.clone());
        match worst.get(&k) {
            Some(w) if !(r.ratio > w.ratio) => {}
            _ => {
                worst.insert(k, r);
            }
        }
    }
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<11} {:<34} {:>12} {:>12} {:>9}  {:<5} detail",
        "checked at", "quantity", "worst", "tolerance", "ratio", "step"
    );
    for ((traj, name), r) in worst {
        let _ = writeln!(
            s,
            "{:<11} {:<34} {:>12.3e} {:>12.3e} {:>9.3}  {:<5} {}",
            if traj { "steps 2-3" } else { "step 1" },
            name,
            r.worst,
            r.tol,
            r.ratio,
            format!("{}.{}", r.stage, r.step),
            r.detail
        );
    }
    s
}
