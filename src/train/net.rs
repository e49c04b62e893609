//! The differentiable `Track4D` on candle autograd: every parameter a [`Var`] under its
//! checkpoint key, BatchNorm in training mode (batch statistics, biased variance for the
//! normalisation, running statistics updated with momentum 0.1 and the unbiased variance,
//! `num_batches_tracked` + 1) or in eval mode (running statistics).
//!
//! The layers follow `ratrack::model` (same architecture table, same key names, same
//! selections: FPS, ball query, three-NN and kNN are the inference port's exact index code in
//! [`crate::model::ops`]), but they run on every *position* of a level, the padding copies of
//! FPS and the ball-query repeats included, because in training mode those copies are part of
//! every BatchNorm batch (`(1, C, 512, nsample)` in the SA layers). The fast path's slot
//! algebra is only exact with fixed statistics, so it is not used here.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{backprop::GradStore, DType, Device, Tensor, Var};

use serde::{Deserialize, Serialize};

use super::ops::{
    batch_norm_train, batch_norm_weighted, batch_norm_weighted_relu, bias_add, bias_leaky_relu,
    bn_batch_stats, bn_update_running, bn_weighted_stats, gather_sum, index_tensor, linear_bias,
    linear_bias_leaky_relu, linear_block, linear_bn_relu, matmul, max_first, max_rows,
    max_segments, relu, sigmoid, step_threads, values, weighted_group_sum,
    weighted_group_sum_gathered, with_f32,
};
use crate::model::arch::{Architecture, ParamKind};
use crate::model::geometry::{NPOINT, SA_NSAMPLES, SA_RADII};
use crate::model::gru::{HIDDEN, LAYERS};
use crate::model::ops::{ball_query, farthest_point_sample, knn, three_nn_weights, Xyz};
use crate::model::weights::WeightStore;
use crate::model::{RadarCloud, TemporalFeature};

/// BatchNorm epsilon and momentum (PyTorch defaults).
pub const BN_EPS: f64 = 1e-5;
pub const BN_MOMENTUM: f64 = 0.1;
/// Neighbours of the cost volume.
const KNN: usize = 16;

type Res<T> = candle_core::Result<T>;

/// One BatchNorm's buffers.
#[derive(Clone, Debug, PartialEq)]
pub struct BnStats {
    pub running_mean: Vec<f32>,
    pub running_var: Vec<f32>,
    pub num_batches_tracked: i64,
}

/// The trainable parameters (every `Parameter` entry of the architecture, in `state_dict`
/// order) and the BatchNorm buffers.
pub struct TrainNet {
    pub params: Vec<(String, Var)>,
    index: HashMap<String, usize>,
    /// BatchNorm prefix (`…bn.bn`, `…sf_mlp.0.1`) → buffers, in `state_dict` order.
    pub bn: Vec<(String, BnStats)>,
    bn_index: HashMap<String, usize>,
    pub device: Device,
    /// [`Arithmetic::Golden`] as loaded; training runs set their configured one.
    pub arithmetic: Arithmetic,
    /// Where the GRU output enters the flow head (the original's as loaded; training runs
    /// set their `[model] temporal_feature`).
    pub temporal: TemporalFeature,
}

fn terr(m: impl std::fmt::Display) -> candle_core::Error {
    candle_core::Error::Msg(m.to_string())
}

impl TrainNet {
    /// From a loaded `state_dict` (every key of `Track4D` must be present).
    pub fn from_store(store: &WeightStore) -> Res<Self> {
        let arch = Architecture::track4d();
        let dev = Device::Cpu;
        let mut params = Vec::new();
        let mut bn: Vec<(String, BnStats)> = Vec::new();
        for spec in arch.params() {
            let t = store
                .tensor(&spec.name)
                .ok_or_else(|| terr(format!("weights: missing {}", spec.name)))?;
            if t.dims() != spec.shape.as_slice() {
                return Err(terr(format!(
                    "weights: {} has shape {:?}, expected {:?}",
                    spec.name,
                    t.dims(),
                    spec.shape
                )));
            }
            match spec.kind {
                ParamKind::Parameter => {
                    let v = Var::from_tensor(&t.to_dtype(DType::F32)?.to_device(&dev)?)?;
                    params.push((spec.name.clone(), v));
                }
                ParamKind::Buffer => {
                    let (prefix, field) = spec.name.rsplit_once('.').unwrap_or(("", ""));
                    if bn.last().map(|(p, _)| p.as_str()) != Some(prefix) {
                        bn.push((
                            prefix.to_string(),
                            BnStats {
                                running_mean: Vec::new(),
                                running_var: Vec::new(),
                                num_batches_tracked: 0,
                            },
                        ));
                    }
                    let s = &mut bn.last_mut().expect("just pushed").1;
                    match field {
                        "running_mean" => s.running_mean = values(t)?,
                        "running_var" => s.running_var = values(t)?,
                        "num_batches_tracked" => {
                            s.num_batches_tracked = t.to_dtype(DType::I64)?.to_scalar::<i64>()?
                        }
                        _ => return Err(terr(format!("unexpected buffer {}", spec.name))),
                    }
                }
            }
        }
        let index = params
            .iter()
            .enumerate()
            .map(|(i, (n, _))| (n.clone(), i))
            .collect();
        let bn_index = bn
            .iter()
            .enumerate()
            .map(|(i, (n, _))| (n.clone(), i))
            .collect();
        Ok(Self {
            params,
            index,
            bn,
            bn_index,
            device: dev,
            arithmetic: Arithmetic::Golden,
            temporal: TemporalFeature::Original,
        })
    }

    /// Load a checkpoint file (zip-pickle `.t7` or safetensors).
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let store = WeightStore::load_checked(path, false)?;
        Ok(Self::from_store(&store)?)
    }

    pub fn var(&self, name: &str) -> Res<&Var> {
        self.index
            .get(name)
            .map(|&i| &self.params[i].1)
            .ok_or_else(|| terr(format!("no parameter {name}")))
    }

    fn w(&self, name: &str) -> Res<Tensor> {
        Ok(self.var(name)?.as_tensor().clone())
    }

    pub fn bn_stats(&self, prefix: &str) -> Option<&BnStats> {
        self.bn_index.get(prefix).map(|&i| &self.bn[i].1)
    }

    pub fn bn_stats_mut(&mut self, prefix: &str) -> Option<&mut BnStats> {
        self.bn_index.get(prefix).map(|&i| &mut self.bn[i].1)
    }

    /// Overwrite entries of the state dict (parameters and buffers) from named tensors;
    /// names that are not state-dict keys are ignored. Returns how many were set.
    pub fn overlay(&mut self, tensors: &HashMap<String, Tensor>) -> Res<usize> {
        let mut n = 0;
        for (k, t) in tensors {
            if let Some(&i) = self.index.get(k) {
                let v = &self.params[i].1;
                if v.dims() != t.dims() {
                    return Err(terr(format!("{k}: shape {:?} vs {:?}", t.dims(), v.dims())));
                }
                v.set(&t.to_dtype(DType::F32)?)?;
                n += 1;
            } else if let Some((prefix, field)) = k.rsplit_once('.') {
                if let Some(s) = self.bn_stats_mut(prefix) {
                    match field {
                        "running_mean" => s.running_mean = values(t)?,
                        "running_var" => s.running_var = values(t)?,
                        "num_batches_tracked" => {
                            s.num_batches_tracked = t.to_dtype(DType::I64)?.to_scalar::<i64>()?
                        }
                        _ => continue,
                    }
                    n += 1;
                }
            }
        }
        Ok(n)
    }

    /// The whole `state_dict` in the original's order (parameters, BatchNorm buffers,
    /// `num_batches_tracked` as 0-d int64), the layout `ratrack-model` and `ratrack-replay
    /// --weights` read.
    pub fn state_dict(&self) -> Res<Vec<(String, Tensor)>> {
        let arch = Architecture::track4d();
        let mut out = Vec::with_capacity(arch.len());
        for spec in arch.params() {
            let t = match spec.kind {
                ParamKind::Parameter => self.w(&spec.name)?.detach().copy()?,
                ParamKind::Buffer => {
                    let (prefix, field) = spec.name.rsplit_once('.').unwrap_or(("", ""));
                    let s = self
                        .bn_stats(prefix)
                        .ok_or_else(|| terr(format!("no buffer {}", spec.name)))?;
                    match field {
                        "running_mean" => Tensor::from_vec(
                            s.running_mean.clone(),
                            s.running_mean.len(),
                            &self.device,
                        )?,
                        "running_var" => Tensor::from_vec(
                            s.running_var.clone(),
                            s.running_var.len(),
                            &self.device,
                        )?,
                        _ => Tensor::new(s.num_batches_tracked, &self.device)?,
                    }
                }
            };
            out.push((spec.name.clone(), t));
        }
        Ok(out)
    }
}

/// How a training pass does its arithmetic. Both compute the same function and gradient;
/// they differ in rounding and in cost.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Arithmetic {
    /// The original's CPU arithmetic, for the golden parity tests: every position of a level
    /// (FPS padding copies and ball-query repeats included) is its own row, products are
    /// accumulated in f64, BatchNorm sums run in PyTorch's vectorised order.
    Golden,
    /// For training runs: every distinct row once, standing for all its copies as a
    /// BatchNorm weight (exact, since copies are equal and BatchNorm is the only thing that
    /// sees the batch), f32 products, f64 BatchNorm sums. A 300-point cloud has 300 distinct
    /// positions of 512 and far fewer distinct ball-query members than slots.
    #[default]
    Fast,
}

/// One SA layer scale's grouped rows: the input-level row of every member, `member − centre`,
/// the member rows of output row `g` at `offsets[g]..offsets[g + 1]` and (fast arithmetic)
/// how many rows of the full `(512·nsample)` batch each row stands for.
struct SaRows {
    member: Vec<usize>,
    rel: Tensor,
    offsets: Vec<usize>,
    weight: Option<Vec<f32>>,
}

/// One FP layer's three-NN: known-level rows flat `(U·3)` and weights `(U·3, 1)` per
/// unknown-level row.
struct FpRows {
    idx: Vec<u32>,
    w: Tensor,
}

/// The index structure of one cloud's PointNet++ pass: the level coordinates, ball-query
/// members with their relative coordinates, and the three-NN neighbours with weights. Shared
/// by `pn_head` and `fd_layer.mse`.
///
/// A level's features are held per *row*. With [`Arithmetic::Golden`] a row is a position
/// (512 per level above l0, FPS padding copies included); with [`Arithmetic::Fast`] a row is a
/// distinct point of the cloud (positions with the same origin have equal features, so one
/// row stands for them all, its multiplicity the BatchNorm weight).
pub struct TrainGeom {
    /// l0 (the cloud), l1, l2, l3 (512 positions each).
    pub levels: Vec<Vec<Xyz>>,
    /// FPS indices of each SA layer (into the input level's positions).
    pub fps: Vec<Vec<usize>>,
    /// Per SA layer and scale.
    sa: Vec<Vec<SaRows>>,
    /// fp3 (l3 → l2), fp2 (l2 → l1), fp1 (l1 → l0).
    fp: Vec<FpRows>,
    /// Per level: positions each row stands for (`None`: one each).
    mult: Vec<Option<Vec<f32>>>,
}

impl TrainGeom {
    pub fn new(xyz: &[Xyz], dev: &Device, arithmetic: Arithmetic) -> Res<Self> {
        let dedup = arithmetic == Arithmetic::Fast;
        let mut levels: Vec<Vec<Xyz>> = vec![xyz.to_vec()];
        // Per level: each position's row, each row's first position, each position's origin.
        let mut row_of: Vec<Vec<usize>> = vec![(0..xyz.len()).collect()];
        let mut rep: Vec<Vec<usize>> = vec![(0..xyz.len()).collect()];
        let mut origin: Vec<usize> = (0..xyz.len()).collect();
        let mut mult: Vec<Option<Vec<f32>>> = vec![None];
        let mut fps_all = Vec::new();
        for k in 0..3 {
            let fps = farthest_point_sample(&levels[k], NPOINT);
            let out: Vec<Xyz> = fps.iter().map(|&i| levels[k][i]).collect();
            let org: Vec<usize> = fps.iter().map(|&i| origin[i]).collect();
            if dedup {
                let mut first: HashMap<usize, usize> = HashMap::new();
                let (mut rows, mut reps, mut m) = (Vec::new(), Vec::new(), Vec::<f32>::new());
                for (p, o) in org.iter().enumerate() {
                    let r = *first.entry(*o).or_insert_with(|| {
                        reps.push(p);
                        m.push(0.0);
                        reps.len() - 1
                    });
                    m[r] += 1.0;
                    rows.push(r);
                }
                row_of.push(rows);
                rep.push(reps);
                mult.push(Some(m));
            } else {
                row_of.push((0..out.len()).collect());
                rep.push((0..out.len()).collect());
                mult.push(None);
            }
            fps_all.push(fps);
            levels.push(out);
            origin = org;
        }
        let mut hits = Vec::new();
        let mut sa = Vec::new();
        for k in 0..3 {
            let (input, centres) = (&levels[k], &levels[k + 1]);
            let mut scales = Vec::new();
            for s in 0..2 {
                let ns = SA_NSAMPLES[k][s];
                let mut member = Vec::new();
                let mut rel = Vec::new();
                let mut offsets = vec![0];
                let mut weight = Vec::new();
                for (g, &p) in rep[k + 1].iter().enumerate() {
                    let c = centres[p];
                    ball_query(input, &c, SA_RADII[k][s], ns, &mut hits);
                    let start = member.len();
                    for &h in &hits {
                        let r = row_of[k][h];
                        if dedup {
                            // Rows in order of first appearance, so that the first maximal
                            // row is the one holding the first maximal slot.
                            if let Some(j) = member[start..].iter().position(|&m| m == r) {
                                weight[start + j] += 1.0;
                                continue;
                            }
                            weight.push(1.0);
                        }
                        member.push(r);
                        let q = input[h];
                        rel.extend_from_slice(&[q[0] - c[0], q[1] - c[1], q[2] - c[2]]);
                    }
                    if let Some(m) = &mult[k + 1] {
                        weight[start..].iter_mut().for_each(|w| *w *= m[g]);
                    }
                    offsets.push(member.len());
                }
                let n = member.len();
                scales.push(SaRows {
                    member,
                    rel: Tensor::from_vec(rel, (n, 3), dev)?,
                    offsets,
                    weight: dedup.then_some(weight),
                });
            }
            sa.push(scales);
        }
        let mut fp = Vec::new();
        for (unknown, known) in [(2usize, 3usize), (1, 2), (0, 1)] {
            let mut idx = Vec::new();
            let mut w = Vec::new();
            for &p in &rep[unknown] {
                let (i, wt) = three_nn_weights(&levels[known], &levels[unknown][p]);
                idx.extend(i.iter().map(|&i| row_of[known][i] as u32));
                w.extend_from_slice(&wt);
            }
            let n = w.len();
            fp.push(FpRows {
                idx,
                w: Tensor::from_vec(w, (n, 1), dev)?,
            });
        }
        Ok(Self {
            levels,
            fps: fps_all,
            sa,
            fp,
            mult,
        })
    }
}

/// A forward pass over the parameters, in training or eval mode. In training mode every
/// BatchNorm it runs updates its running statistics in `net`, in the order the original runs
/// them (each BatchNorm's batch statistics are recorded as it runs, and folded into the
/// running statistics after the forward).
pub struct Pass<'a> {
    pub net: &'a mut TrainNet,
    pub training: bool,
    /// The heads read the backbones' outputs through leaves ([`BackboneCut`]; the default).
    /// `false` builds one graph, for the test that both give the same gradients.
    pub cut_backbones: bool,
}

/// A BatchNorm's batch statistics, to be folded into its running statistics.
struct BnUpdate {
    prefix: String,
    mean: Vec<f32>,
    var_sum: Vec<f32>,
    rows: usize,
}

impl<'a> Pass<'a> {
    pub fn new(net: &'a mut TrainNet, training: bool) -> Self {
        Self {
            net,
            training,
            cut_backbones: true,
        }
    }

    /// `net(pc1, pc2, h)`; in training mode the BatchNorms' running statistics are updated
    /// afterwards, in call order (the same values as updating each as it runs: a training-mode
    /// BatchNorm normalises with its batch's statistics, never its running ones).
    pub fn forward(&mut self, pc1: &RadarCloud, pc2: &RadarCloud, h: &[f32]) -> Res<ForwardOut> {
        let mut layers = Layers::new(self.net, self.training);
        layers.cut_backbones = self.cut_backbones;
        let out = layers.forward(pc1, pc2, h)?;
        let updates = layers.updates;
        for u in updates {
            let st = self
                .net
                .bn_stats_mut(&u.prefix)
                .ok_or_else(|| terr(format!("no BatchNorm {}", u.prefix)))?;
            bn_update_running(
                &mut st.running_mean,
                &mut st.running_var,
                &u.mean,
                &u.var_sum,
                u.rows,
                BN_MOMENTUM,
            );
            st.num_batches_tracked += 1;
        }
        Ok(out)
    }

    /// The 141-d vector of an object (the points `rows` of pc1) with gradient through its
    /// max-pooled `prop_features` and mean flow; the rest (centroid, variances, mean RCS /
    /// v_r) carries none, as in the original.
    pub fn object_vector(
        &self,
        constant: &[f32; 141],
        prop: &Tensor,
        flow: &Tensor,
        rows: &[usize],
    ) -> Res<Tensor> {
        let dev = self.net.device.clone();
        let a = Tensor::from_vec(constant[0..6].to_vec(), (1, 6), &dev)?;
        let b = Tensor::from_vec(constant[137..141].to_vec(), (1, 4), &dev)?;
        let pmax = max_rows(prop, rows)?;
        let mflow = flow
            .index_select(&index_tensor(rows, &dev)?, 0)?
            .mean_keepdim(0)?;
        Tensor::cat(&[&a, &pmax, &mflow, &b], 1)
    }

    /// `Affinity` on all (prev i, curr j) pairs, previous-major: `(m·n)`.
    pub fn affinity(&self, prev: &[[f32; 141]], curr: &Tensor) -> Res<Tensor> {
        Layers::new(self.net, self.training).affinity(prev, curr)
    }
}

/// The layers of a pass, on shared parameters: two can run at once on different inputs (the
/// two clouds' backbones), each recording its BatchNorms' batch statistics in `updates`.
struct Layers<'n> {
    net: &'n TrainNet,
    training: bool,
    updates: Vec<BnUpdate>,
    /// See [`Pass::cut_backbones`].
    cut_backbones: bool,
}

/// The differentiable outputs of one `net(pc1, pc2, …)` call.
pub struct ForwardOut {
    /// Motion score per pc1 point `(N1)`.
    pub cls: Tensor,
    /// Flow `(N1, 3)`.
    pub flow: Tensor,
    /// `pc1 + flow` `(N1, 3)`.
    pub warp: Tensor,
    /// `prop_features` `(N1, 128)`.
    pub prop: Tensor,
    /// `l0` of pc1 `(N1, 128)`, `cor_features` `(N1, 256)`, classifier `conv2` `(N1, 3)`.
    pub l0: Tensor,
    pub cor: Tensor,
    pub cls_conv2: Tensor,
    /// GRU state after the step, `(5, 128)` row-major (detached).
    pub h_out: Vec<f32>,
    /// FPS indices of pc1's SA layers.
    pub fps: Vec<Vec<usize>>,
    /// The two clouds' backbones (`pn_head` up to `l0`), cut from the rest of the graph so
    /// that [`ForwardOut::backward`] can run them on two threads.
    pub backbones: Vec<BackboneCut>,
}

/// A backbone's output `l0` and the leaf that stands for it in the rest of the graph: the
/// heads see `leaf` (the same values), so the loss's backward stops there, and
/// [`ForwardOut::backward`] carries the leaf's gradient on into the backbone.
pub struct BackboneCut {
    /// `l0` with the backbone's graph.
    root: Tensor,
    /// A copy of it with no graph, a [`Var`] so that the backward gives it a gradient.
    leaf: Var,
}

impl BackboneCut {
    fn new(root: Tensor) -> Res<Self> {
        let leaf = Var::from_tensor(&root)?;
        Ok(Self { root, leaf })
    }

    fn leaf(&self) -> &Tensor {
        self.leaf.as_tensor()
    }

    /// The backbone's parameter gradients for the gradient `g` of its output:
    /// `sum(root · g)` has exactly `g` as the gradient of `root` (1 · g).
    fn backward(&self, g: &Tensor) -> Res<GradStore> {
        (&self.root * g.detach())?.sum_all()?.backward()
    }
}

impl ForwardOut {
    /// The gradients of `loss`, a function of this forward's outputs: candle's backward of the
    /// heads down to the backbones' outputs, then the two backbones' backwards, pc2's on the
    /// step's second thread where it has one ([`step_threads`]), their gradients added into
    /// the heads'. candle runs a backward on one thread, and the two backbones are about a
    /// third of a stage-2 step's backward (`perf`, `cargo bench --bench train`).
    ///
    /// The same bits as one backward through the whole graph: the backbones share only
    /// parameters, each used once per backbone (or in disjoint column blocks), so a shared
    /// parameter's gradient is the sum of one value per backbone in either order, and a
    /// backbone's own part is the same graph from the same output gradient.
    pub fn backward(&self, loss: &Tensor) -> Res<GradStore> {
        let mut grads = loss.backward()?;
        let seeds: Vec<(&BackboneCut, Tensor)> = self
            .backbones
            .iter()
            .filter_map(|b| grads.remove(b.leaf()).map(|g| (b, g)))
            .collect();
        let parts = match seeds.as_slice() {
            [(b1, g1), (b2, g2)] if step_threads() > 1 => {
                let (p1, p2) = rayon::join(|| b1.backward(g1), || b2.backward(g2));
                vec![p1?, p2?]
            }
            _ => seeds
                .iter()
                .map(|(b, g)| b.backward(g))
                .collect::<Res<Vec<_>>>()?,
        };
        for part in parts {
            grads.extend(part)?;
        }
        Ok(grads)
    }
}

impl<'n> Layers<'n> {
    fn new(net: &'n TrainNet, training: bool) -> Self {
        Self {
            net,
            training,
            updates: Vec::new(),
            cut_backbones: true,
        }
    }

    fn dev(&self) -> Device {
        self.net.device.clone()
    }

    /// A matrix product in the net's arithmetic.
    fn mm(&self, a: &Tensor, b: &Tensor) -> Res<Tensor> {
        match self.net.arithmetic {
            Arithmetic::Golden => mm(a, b),
            Arithmetic::Fast => matmul(&a.contiguous()?, &b.contiguous()?),
        }
    }

    /// `x (R, cin) → x Wᵀ (+ b)` for a `(cout, cin[, 1, 1])` weight.
    fn conv(&self, x: &Tensor, wkey: &str, bkey: Option<&str>) -> Res<Tensor> {
        if self.net.arithmetic == Arithmetic::Fast {
            // The weight's reshape and transpose, the product and the bias as one node (the
            // same bits).
            let w = self.net.w(wkey)?;
            return match bkey {
                Some(b) => linear_bias(x, &w, &self.net.w(b)?),
                None => linear_block(x, &w, 0),
            };
        }
        let y = self.mm(x, &self.weight_2d(wkey)?.t()?)?;
        match bkey {
            Some(b) => bias_add(&y, &self.net.w(b)?),
            None => Ok(y),
        }
    }

    /// A conv weight `(cout, cin[, 1, 1])` as `(cout, cin)`.
    fn weight_2d(&self, key: &str) -> Res<Tensor> {
        let w = self.net.w(key)?;
        let cout = w.dim(0)?;
        w.reshape((cout, w.elem_count() / cout))
    }

    /// `[x_1[idx_1], x_2[idx_2], …] · Wᵀ` without building the concatenation: the weight's
    /// input columns split by part, each part's product taken on its own rows and then
    /// gathered (`None`: the part is already per output row).
    ///
    /// The gathers and sums are one node ([`gather_sum`]), the same bits as `index_select`
    /// per part and `+` in part order; each part's product is one node ([`linear_block`]), the
    /// same bits as the product with the weight's narrowed columns. Fast arithmetic; `w` is
    /// the conv weight `(cout, cin[, 1, 1])` as stored.
    fn split_product(&self, parts: &[(&Tensor, Option<&[u32]>)], w: &Tensor) -> Res<Tensor> {
        let mut col = 0;
        let mut products = Vec::with_capacity(parts.len());
        for (x, idx) in parts {
            let c = x.dim(1)?;
            products.push((linear_block(x, w, col)?, *idx));
            col += c;
        }
        if col != w.dim(1)? {
            return Err(terr(format!(
                "split product: {col} input columns, weight has {}",
                w.dim(1)?
            )));
        }
        match products.as_slice() {
            [] => Err(terr("split product of nothing")),
            [(y, None)] => Ok(y.clone()),
            _ => gather_sum(&products.iter().map(|(y, i)| (y, *i)).collect::<Vec<_>>()),
        }
    }

    /// [`Self::conv`] with its bias, then LeakyReLU(`slope`) (0: ReLU), as one node.
    fn conv_leaky(&self, x: &Tensor, wkey: &str, bkey: &str, slope: f32) -> Res<Tensor> {
        match self.net.arithmetic {
            // The product, the bias and the activation as one node (the same bits).
            Arithmetic::Fast => {
                linear_bias_leaky_relu(x, &self.net.w(wkey)?, &self.net.w(bkey)?, slope)
            }
            Arithmetic::Golden => {
                bias_leaky_relu(&self.conv(x, wkey, None)?, &self.net.w(bkey)?, slope)
            }
        }
    }

    fn linear(&self, x: &Tensor, prefix: &str) -> Res<Tensor> {
        self.conv(
            x,
            &format!("{prefix}.weight"),
            Some(&format!("{prefix}.bias")),
        )
    }

    /// BatchNorm over the rows of `x (R, C)`; row `r` stands for `weight[r]` rows of the
    /// batch (fast arithmetic only; `None`: one each).
    fn bn(&mut self, x: &Tensor, prefix: &str, weight: Option<&[f32]>) -> Res<Tensor> {
        let gamma = self.net.w(&format!("{prefix}.weight"))?;
        let beta = self.net.w(&format!("{prefix}.bias"))?;
        let (r, c) = x.dims2()?;
        if self.training {
            let arithmetic = self.net.arithmetic;
            let (y, m, s, rows) = match arithmetic {
                Arithmetic::Golden => {
                    if weight.is_some() {
                        return Err(terr("golden arithmetic has no weighted rows"));
                    }
                    let y = batch_norm_train(x, &gamma, &beta, BN_EPS)?;
                    // Running statistics (no gradient), as PyTorch's CPU kernel: the f32
                    // batch mean and the sum of squared deviations.
                    let (m, s) = bn_batch_stats(&values(x)?, r, c);
                    (y, m, s, r)
                }
                Arithmetic::Fast => {
                    let st = with_f32(x, |v| bn_weighted_stats(v, r, c, weight))?;
                    let y = batch_norm_weighted(x, &gamma, &beta, weight, &st, BN_EPS)?;
                    (y, st.mean, st.var_sum, st.total.round() as usize)
                }
            };
            self.push_bn_update(prefix, m, s, rows)?;
            Ok(y)
        } else {
            let st = self
                .net
                .bn_stats(prefix)
                .ok_or_else(|| terr(format!("no BatchNorm {prefix}")))?;
            let dev = self.dev();
            let rm = Tensor::from_vec(st.running_mean.clone(), (1, c), &dev)?;
            let inv: Vec<f32> = st
                .running_var
                .iter()
                .map(|&v| (1.0 / ((v as f64 + BN_EPS).sqrt())) as f32)
                .collect();
            let inv = Tensor::from_vec(inv, (1, c), &dev)?;
            x.broadcast_sub(&rm)?
                .broadcast_mul(&inv)?
                .broadcast_mul(&gamma)?
                .broadcast_add(&beta)
        }
    }

    /// The running-statistics update of BatchNorm `prefix` from a training batch.
    fn push_bn_update(
        &mut self,
        prefix: &str,
        mean: Vec<f32>,
        var_sum: Vec<f32>,
        rows: usize,
    ) -> Res<()> {
        if self.net.bn_stats(prefix).is_none() {
            return Err(terr(format!("no BatchNorm {prefix}")));
        }
        self.updates.push(BnUpdate {
            prefix: prefix.to_string(),
            mean,
            var_sum,
            rows,
        });
        Ok(())
    }

    /// `relu(BN(x))`: in training with the fast arithmetic one node (the same bits).
    fn bn_relu(&mut self, x: &Tensor, prefix: &str, weight: Option<&[f32]>) -> Res<Tensor> {
        if !(self.training && self.net.arithmetic == Arithmetic::Fast) {
            return relu(&self.bn(x, prefix, weight)?);
        }
        let gamma = self.net.w(&format!("{prefix}.weight"))?;
        let beta = self.net.w(&format!("{prefix}.bias"))?;
        let (r, c) = x.dims2()?;
        let st = with_f32(x, |v| bn_weighted_stats(v, r, c, weight))?;
        let y = batch_norm_weighted_relu(x, &gamma, &beta, weight, &st, BN_EPS)?;
        self.push_bn_update(prefix, st.mean, st.var_sum, st.total.round() as usize)?;
        Ok(y)
    }

    /// conv (no bias) → BN → ReLU: in training with the fast arithmetic one node (the same
    /// bits as the three).
    fn conv_bn_relu(
        &mut self,
        x: &Tensor,
        wkey: &str,
        prefix: &str,
        weight: Option<&[f32]>,
    ) -> Res<Tensor> {
        if !(self.training && self.net.arithmetic == Arithmetic::Fast) {
            let y = self.conv(x, wkey, None)?;
            return relu(&self.bn(&y, prefix, weight)?);
        }
        let gamma = self.net.w(&format!("{prefix}.weight"))?;
        let beta = self.net.w(&format!("{prefix}.bias"))?;
        let (y, st) = linear_bn_relu(x, &self.net.w(wkey)?, &gamma, &beta, weight, BN_EPS)?;
        self.push_bn_update(prefix, st.mean, st.var_sum, st.total.round() as usize)?;
        Ok(y)
    }

    /// One pointnet2 SharedMLP layer: conv (no bias) → BN → ReLU.
    fn shared_layer(&mut self, x: &Tensor, prefix: &str, weight: Option<&[f32]>) -> Res<Tensor> {
        self.conv_bn_relu(
            x,
            &format!("{prefix}.conv.weight"),
            &format!("{prefix}.bn.bn"),
            weight,
        )
    }

    /// A `PointnetSAModuleMSG` layer `k` on per-position input features.
    fn set_abstraction(
        &mut self,
        prefix: &str,
        g: &TrainGeom,
        k: usize,
        feat: &Tensor,
        layers: [usize; 2],
    ) -> Res<Tensor> {
        let mut outs = Vec::new();
        for (s, &nl) in layers.iter().enumerate() {
            let rows = &g.sa[k][s];
            let weight = rows.weight.as_deref();
            let mut x = match self.net.arithmetic {
                Arithmetic::Golden => {
                    let idx = index_tensor(&rows.member, &self.dev())?;
                    let grouped = feat.index_select(&idx, 0)?;
                    Tensor::cat(&[&rows.rel, &grouped], 1)?
                }
                Arithmetic::Fast => {
                    // The first conv of `[rel, feat[member]]` as `rel·W_relᵀ + (feat·W_featᵀ)
                    // [member]`: the feature product once per input row, not per member.
                    let layer0 = format!("{prefix}.mlps.{s}.layer0");
                    let w = self.net.w(&format!("{layer0}.conv.weight"))?;
                    let member: Vec<u32> = rows.member.iter().map(|&i| i as u32).collect();
                    let y = self.split_product(&[(&rows.rel, None), (feat, Some(&member))], &w)?;
                    self.bn_relu(&y, &format!("{layer0}.bn.bn"), weight)?
                }
            };
            let first = match self.net.arithmetic {
                Arithmetic::Golden => 0,
                Arithmetic::Fast => 1,
            };
            for l in first..nl {
                let prefix = format!("{prefix}.mlps.{s}.layer{l}");
                x = self.shared_layer(&x, &prefix, weight)?;
            }
            outs.push(match self.net.arithmetic {
                Arithmetic::Golden => max_first(&x, SA_NSAMPLES[k][s])?,
                Arithmetic::Fast => max_segments(&x, &rows.offsets)?,
            });
        }
        Tensor::cat(&outs, 1)
    }

    /// A `PointnetFPModule` (`j` = 0 for fp3, 1 fp2, 2 fp1).
    fn feature_propagation(
        &mut self,
        prefix: &str,
        g: &TrainGeom,
        j: usize,
        known: &Tensor,
        skip: Option<&Tensor>,
    ) -> Res<Tensor> {
        let rows = &g.fp[j];
        // Σ of the three neighbours' rows times their weights, as one node: the same bits as
        // index_select, broadcast_mul, reshape and sum(1).
        let interp = weighted_group_sum_gathered(&rows.w, known, &rows.idx, 3)?;
        let x = match skip {
            Some(s) => Tensor::cat(&[&interp, s], 1)?,
            None => interp,
        };
        // fp3 writes l2, fp2 l1, fp1 l0.
        let weight = g.mult[2 - j].as_deref();
        self.shared_layer(&x, &format!("{prefix}.mlp.layer0"), weight)
    }

    /// `PNHead`: per-point input features `(N, C)` → `l0_points` `(N, 128)`.
    pub fn pn_head(&mut self, prefix: &str, g: &TrainGeom, feat: &Tensor) -> Res<Tensor> {
        let sa1 = self.set_abstraction(&format!("{prefix}.sa1"), g, 0, feat, [3, 3])?;
        let l1 = self.linear(&sa1, &format!("{prefix}.linear1"))?;
        let sa2 = self.set_abstraction(&format!("{prefix}.sa2"), g, 1, &l1, [2, 2])?;
        let l2 = self.linear(&sa2, &format!("{prefix}.linear2"))?;
        let sa3 = self.set_abstraction(&format!("{prefix}.sa3"), g, 2, &l2, [2, 2])?;
        let l3 = self.linear(&sa3, &format!("{prefix}.linear3"))?;
        let fp3 = self.feature_propagation(&format!("{prefix}.fp3"), g, 0, &l3, Some(&l2))?;
        let fp2 = self.feature_propagation(&format!("{prefix}.fp2"), g, 1, &fp3, Some(&l1))?;
        self.feature_propagation(&format!("{prefix}.fp1"), g, 2, &fp2, None)
    }

    /// `WeightNet`: 3 biased convs with ReLU on directions `(R, 3)`.
    fn weight_net(&self, prefix: &str, dir: &Tensor) -> Res<Tensor> {
        let mut x = dir.clone();
        for i in 0..3 {
            x = self.conv_leaky(
                &x,
                &format!("{prefix}.mlp_convs.{i}.weight"),
                &format!("{prefix}.mlp_convs.{i}.bias"),
                0.0,
            )?;
        }
        Ok(x)
    }

    /// `FeatureCorrelator`: point-to-patch then patch-to-patch cost, `(N1, 256)`.
    fn cost_volume(&self, xyz1: &[Xyz], f1: &Tensor, xyz2: &[Xyz], f2: &Tensor) -> Res<Tensor> {
        let dev = self.dev();
        let n1 = xyz1.len();
        let mut scratch = Vec::new();
        if xyz2.is_empty() {
            return Tensor::zeros((n1, 256), DType::F32, &dev);
        }
        let nb: Vec<Vec<usize>> = xyz1
            .iter()
            .map(|q| knn(xyz2, q, KNN, &mut scratch))
            .collect();
        let k = nb[0].len();
        let rep: Vec<usize> = (0..n1).flat_map(|i| std::iter::repeat_n(i, k)).collect();
        let flat: Vec<usize> = nb.iter().flatten().copied().collect();
        let dir = directions(xyz2, xyz1, &nb, &dev)?;
        let (mut h, first) = match self.net.arithmetic {
            Arithmetic::Golden => {
                let (rep, flat) = (index_tensor(&rep, &dev)?, index_tensor(&flat, &dev)?);
                let x = Tensor::cat(
                    &[
                        &f1.index_select(&rep, 0)?,
                        &f2.index_select(&flat, 0)?,
                        &dir,
                    ],
                    1,
                )?;
                (x, 0)
            }
            Arithmetic::Fast => {
                // The first conv of `[f1[i], f2[nb], dir]` as three products, the two
                // feature ones per point (N1 and N2 rows, not N1·k): most of the cost
                // volume's arithmetic otherwise.
                let w = self.net.w("fc_layer.mlp_convs.0.weight")?;
                let u32s = |v: &[usize]| v.iter().map(|&i| i as u32).collect::<Vec<u32>>();
                let (rep, flat) = (u32s(&rep), u32s(&flat));
                let y =
                    self.split_product(&[(f1, Some(&rep)), (f2, Some(&flat)), (&dir, None)], &w)?;
                let b = self.net.w("fc_layer.mlp_convs.0.bias")?;
                (bias_leaky_relu(&y, &b, 0.1)?, 1)
            }
        };
        for i in first..3 {
            h = self.conv_leaky(
                &h,
                &format!("fc_layer.mlp_convs.{i}.weight"),
                &format!("fc_layer.mlp_convs.{i}.bias"),
                0.1,
            )?;
        }
        let w = self.weight_net("fc_layer.weightnet1", &dir)?;
        let p2p = weighted_group_sum(&w, &h, k)?;
        let nb1: Vec<Vec<usize>> = xyz1
            .iter()
            .map(|q| knn(xyz1, q, KNN, &mut scratch))
            .collect();
        let ks = nb1[0].len();
        let flat1: Vec<u32> = nb1.iter().flatten().map(|&i| i as u32).collect();
        let dir1 = directions(xyz1, xyz1, &nb1, &dev)?;
        let w1 = self.weight_net("fc_layer.weightnet2", &dir1)?;
        weighted_group_sum_gathered(&w1, &p2p, &flat1, ks)
    }

    /// `sf_mlp` + `conv2` of the classifier (`fd_layer.cp`) or the flow predictor (`fd_layer.fp`).
    fn sf_predictor(&mut self, prefix: &str, x: &Tensor) -> Res<Tensor> {
        self.sf_predictor_from(prefix, x, 0)
    }

    /// [`Self::sf_predictor`] from `sf_mlp` layer `first` on (`x` is that layer's input).
    fn sf_predictor_from(&mut self, prefix: &str, x: &Tensor, first: usize) -> Res<Tensor> {
        let mut h = x.clone();
        for i in first..3 {
            h = self.conv_bn_relu(
                &h,
                &format!("{prefix}.sf_mlp.{i}.0.weight"),
                &format!("{prefix}.sf_mlp.{i}.1"),
                None,
            )?;
        }
        self.conv(&h, &format!("{prefix}.conv2.weight"), None)
    }

    /// One step of the 5-layer GRU from the (constant) state `h`; returns the new state
    /// `(5, 128)` as a tensor (row k = layer k).
    fn gru(&self, x: &Tensor, h: &[f32]) -> Res<Tensor> {
        let dev = self.dev();
        let mut input = x.clone(); // (1, 128)
        let mut rows = Vec::new();
        for k in 0..LAYERS {
            let hk = Tensor::from_vec(h[k * HIDDEN..(k + 1) * HIDDEN].to_vec(), (1, HIDDEN), &dev)?;
            let p = |s: &str| format!("fd_layer.torchGRU.{s}_l{k}");
            let gi = self
                .mm(&input, &self.net.w(&p("weight_ih"))?.t()?)?
                .broadcast_add(&self.net.w(&p("bias_ih"))?)?;
            let gh = self
                .mm(&hk, &self.net.w(&p("weight_hh"))?.t()?)?
                .broadcast_add(&self.net.w(&p("bias_hh"))?)?;
            let part = |t: &Tensor, i: usize| t.narrow(1, i * HIDDEN, HIDDEN);
            let r = sigmoid(&(part(&gi, 0)? + part(&gh, 0)?)?)?;
            let z = sigmoid(&(part(&gi, 1)? + part(&gh, 1)?)?)?;
            let n = (part(&gi, 2)? + (r * part(&gh, 2)?)?)?.tanh()?;
            let out = ((z.affine(-1.0, 1.0)? * n)? + (z * &hk)?)?;
            rows.push(out.clone());
            input = out;
        }
        Tensor::cat(&rows, 0)
    }

    /// `Track4D.forward` up to the flow (the differentiable part): `h` is the GRU state
    /// `(5, 128)` (zeros at a clip start).
    fn forward(&mut self, pc1: &RadarCloud, pc2: &RadarCloud, h: &[f32]) -> Res<ForwardOut> {
        let dev = self.dev();
        let n1 = pc1.len();
        let feats = |c: &RadarCloud| {
            Tensor::from_vec(
                c.feat.iter().flatten().copied().collect::<Vec<f32>>(),
                (c.len(), 2),
                &dev,
            )
        };
        let ft1 = feats(pc1)?;
        let arithmetic = self.net.arithmetic;
        let with_max = |l0: &Tensor| -> Res<Tensor> {
            let n = l0.dim(0)?;
            let gmax = max_first(l0, n)?;
            Tensor::cat(&[l0, &gmax.broadcast_as((n, l0.dim(1)?))?], 1)
        };
        // The two clouds' geometry and backbones are independent: pc2's runs on a second
        // thread where the step has one ([`step_threads`]); the same values either way, and
        // its BatchNorm updates follow pc1's (the original's order).
        let (net, training) = (self.net, self.training);
        let mut branch1 = || -> Res<_> {
            let g1 = TrainGeom::new(&pc1.xyz, &dev, arithmetic)?;
            let l0_1 = self.pn_head("pn_head", &g1, &ft1)?;
            Ok((g1, l0_1))
        };
        let branch2 = || -> Res<_> {
            if pc2.is_empty() {
                return Ok((None, Vec::new()));
            }
            let mut side = Layers::new(net, training);
            let g2 = TrainGeom::new(&pc2.xyz, &dev, arithmetic)?;
            let l0_2 = side.pn_head("pn_head", &g2, &feats(pc2)?)?;
            Ok((Some(l0_2), side.updates))
        };
        let (branch1, branch2) = if step_threads() > 1 {
            rayon::join(branch1, branch2)
        } else {
            (branch1(), branch2())
        };
        let (g1, l0_1) = branch1?;
        let (l0_2, updates2) = branch2?;
        self.updates.extend(updates2);
        // The heads read the backbones' outputs through leaves (see `BackboneCut`).
        let mut backbones = Vec::new();
        let mut cut = |l0: Tensor| -> Res<Tensor> {
            if !self.cut_backbones {
                return Ok(l0);
            }
            let b = BackboneCut::new(l0)?;
            let leaf = b.leaf().clone();
            backbones.push(b);
            Ok(leaf)
        };
        let l0_1 = cut(l0_1)?;
        let f2 = match l0_2 {
            Some(l0_2) => with_max(&cut(l0_2)?)?,
            None => Tensor::zeros((0, 256), DType::F32, &dev)?,
        };
        let f1 = with_max(&l0_1)?;
        let cor = self.cost_volume(&pc1.xyz, &f1, &pc2.xyz, &f2)?;
        let cls_conv2 = self.sf_predictor("fd_layer.cp", &cor)?;
        let logit = self.linear(&cls_conv2, "fd_layer.cp.linear")?;
        let cls = sigmoid(&logit)?.reshape(n1)?;
        let emb = Tensor::cat(&[&ft1, &f1, &cor], 1)?;
        let prop = self.pn_head("fd_layer.mse", &g1, &emb)?;
        let gfeat = max_first(&prop, n1)?;
        let hn = self.gru(&gfeat, h)?;
        let h_out = values(&hn)?;
        let g = hn.narrow(0, LAYERS - 1, 1)?;
        let flow = match self.net.temporal {
            TemporalFeature::Original => {
                let x = Tensor::cat(&[&prop, &g.broadcast_as((n1, HIDDEN))?], 1)?;
                self.sf_predictor("fd_layer.fp", &x)?
            }
            TemporalFeature::AfterNorm => {
                // ReLU(BN(W_prop·prop) + W_gru·g): the GRU's part of the first conv is added
                // after the BatchNorm, which would otherwise subtract it (constant per frame).
                let w = self.weight_2d("fd_layer.fp.sf_mlp.0.0.weight")?;
                let yp = self.mm(&prop, &w.narrow(1, 0, HIDDEN)?.t()?)?;
                let yg = self.mm(&g, &w.narrow(1, HIDDEN, HIDDEN)?.t()?)?;
                let y = self
                    .bn(&yp, "fd_layer.fp.sf_mlp.0.1", None)?
                    .broadcast_add(&yg)?;
                self.sf_predictor_from("fd_layer.fp", &relu(&y)?, 1)?
            }
        };
        let xyz = Tensor::from_vec(
            pc1.xyz.iter().flatten().copied().collect::<Vec<f32>>(),
            (n1, 3),
            &dev,
        )?;
        let warp = (xyz + &flow)?;
        Ok(ForwardOut {
            cls,
            flow,
            warp,
            prop,
            l0: l0_1,
            cor,
            cls_conv2,
            h_out,
            fps: g1.fps.clone(),
            backbones,
        })
    }

    /// `Affinity` on all (prev i, curr j) pairs, previous-major: `(m·n)`.
    fn affinity(&self, prev: &[[f32; 141]], curr: &Tensor) -> Res<Tensor> {
        let dev = self.dev();
        let n = curr.dim(0)?;
        let m = prev.len();
        let ci: Vec<usize> = (0..m).flat_map(|_| 0..n).collect();
        let pv: Vec<f32> = prev
            .iter()
            .flat_map(|p| std::iter::repeat_n(p, n))
            .flatten()
            .copied()
            .collect();
        let p = Tensor::from_vec(pv, (m * n, 141), &dev)?;
        let mut x = (curr.index_select(&index_tensor(&ci, &dev)?, 0)? - p)?;
        for (i, last) in [(0, false), (2, false), (4, false), (6, false), (8, true)] {
            x = self.linear(&x, &format!("affinity.affinity.{i}"))?;
            x = if last { sigmoid(&x)? } else { relu(&x)? };
        }
        x.reshape(m * n)
    }
}

/// `a · b` of f32 tensors, accumulated in f64 and rounded to f32 (forward and backward).
///
/// Why: with candle's f32 CPU matmul the stage-1 gradients of the first `pn_head` layers
/// deviated from the original's (oneDNN, f32) by 3–7× the golden tolerance (~3e-4 relative);
/// with f64 accumulation every step-1 gradient is within tolerance (ratio ≤ 0.5). The products
/// feed BatchNorms whose backward cancels most of the signal, which amplifies accumulation
/// error.
pub fn mm(a: &Tensor, b: &Tensor) -> Res<Tensor> {
    a.to_dtype(DType::F64)?
        .matmul(&b.to_dtype(DType::F64)?)?
        .to_dtype(DType::F32)
}

/// `cloud[nb] − centre` per (query, neighbour) as a `(rows, 3)` tensor.
fn directions(cloud: &[Xyz], centres: &[Xyz], nbrs: &[Vec<usize>], dev: &Device) -> Res<Tensor> {
    let mut d = Vec::new();
    for (c, nb) in centres.iter().zip(nbrs) {
        for &j in nb {
            let p = cloud[j];
            d.extend_from_slice(&[p[0] - c[0], p[1] - c[1], p[2] - c[2]]);
        }
    }
    let n = d.len() / 3;
    Tensor::from_vec(d, (n, 3), dev)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::ops::set_step_threads;
    use crate::train::run::init_store;

    fn cloud(n: usize, seed: u64) -> RadarCloud {
        let mut x = seed;
        let mut next = move || {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((x >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        };
        let xyz = (0..n)
            .map(|_| [20.0 * next() + 25.0, 15.0 * next(), next()])
            .collect();
        let feat = (0..n).map(|_| [5.0 * next(), 3.0 * next()]).collect();
        RadarCloud {
            xyz,
            feat,
            v_comp: Vec::new(),
        }
    }

    /// Every parameter's gradient of a loss that reaches every head, bit patterns.
    fn gradients(net: &mut TrainNet, cut: bool) -> Vec<(String, Option<Vec<u32>>)> {
        let (pc1, pc2) = (cloud(150, 1), cloud(140, 2));
        let mut pass = Pass::new(net, true);
        pass.cut_backbones = cut;
        let out = pass
            .forward(&pc1, &pc2, &vec![0.1; LAYERS * HIDDEN])
            .unwrap();
        assert_eq!(out.backbones.len(), if cut { 2 } else { 0 });
        let loss = (out.cls.sum_all().unwrap()
            + out.flow.sqr().unwrap().sum_all().unwrap()
            + out.prop.sum_all().unwrap())
        .unwrap();
        let grads = out.backward(&loss).unwrap();
        net.params
            .iter()
            .map(|(name, var)| {
                let g = grads
                    .get(var.as_tensor())
                    .map(|g| values(g).unwrap().iter().map(|v| v.to_bits()).collect());
                (name.clone(), g)
            })
            .collect()
    }

    #[test]
    fn cut_backbones_give_the_one_graph_gradients_bit_for_bit() {
        let mut net = TrainNet::from_store(&init_store(3).unwrap()).unwrap();
        net.arithmetic = Arithmetic::Fast;
        let whole = gradients(&mut net, false);
        assert!(whole
            .iter()
            .any(|(n, g)| n.starts_with("pn_head.") && g.is_some()));
        for threads in [1, 2] {
            set_step_threads(threads);
            let cut = gradients(&mut net, true);
            set_step_threads(1);
            for ((name, a), (_, b)) in whole.iter().zip(&cut) {
                assert!(a == b, "{name}: {threads} thread(s)");
            }
        }
    }
}
