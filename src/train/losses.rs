//! The original `track_4d_loss` (`losses/loss.py`) and the predicted → GT object mapping
//! (`map_gt_objects`), with the original's dtypes and rules:
//!
//! * scene flow: mean over all N1 points of `‖pc1_warp − target‖₂`, in **float64** (the target
//!   is float64);
//! * segmentation: `0.4·BCE(moving) + 0.6·BCE(static)` in float32; an empty mask makes the term
//!   NaN;
//! * tracking: BCE over the m·n (previous-major) affinities against the GT from the two
//!   mappings; `torch.tensor(0)` (int64, no graph) when either mapping is empty;
//! * any NaN term is replaced by a float32 constant 0 (only NaN: ±inf passes, as `.isnan()`);
//! * stage 1 (pretraining) total = segmentation only; stage 2 total =
//!   `0.5·flow + 0.5·tracking + 1.0·seg` (float64 through the flow term).

use candle_core::{DType, Device, Tensor};

use super::ops::{bce_mean, index_tensor};
use crate::model::ops::Xyz;

type Res<T> = candle_core::Result<T>;

/// A loss term as the original holds it: a tensor (with or without graph) and its dtype.
#[derive(Clone, Debug)]
pub struct LossTerm {
    pub value: Tensor,
    /// `float32`, `float64` or `int64` (the constant `torch.tensor(0)`).
    pub dtype: &'static str,
    /// False for constants (a replaced NaN, the int64 zero).
    pub has_graph: bool,
}

impl LossTerm {
    pub fn scalar(&self) -> Res<f64> {
        self.value.to_dtype(DType::F64)?.to_scalar::<f64>()
    }

    fn constant_zero_f32(dev: &Device) -> Res<Self> {
        Ok(Self {
            value: Tensor::new(0f32, dev)?,
            dtype: "float32",
            has_graph: false,
        })
    }

    fn int_zero(dev: &Device) -> Res<Self> {
        Ok(Self {
            value: Tensor::new(0f32, dev)?,
            dtype: "int64",
            has_graph: false,
        })
    }

    /// The original's NaN rule: `if x.isnan(): x = torch.tensor(0, float32, requires_grad)`.
    fn nan_to_zero(self) -> Res<Self> {
        if self.scalar()?.is_nan() {
            Self::constant_zero_f32(self.value.device())
        } else {
            Ok(self)
        }
    }
}

/// The four items of `track_4d_loss`.
#[derive(Clone, Debug)]
pub struct Losses {
    pub total: LossTerm,
    pub flow: LossTerm,
    pub tracking: LossTerm,
    pub seg: LossTerm,
}

/// Which loss the stage trains.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// Epochs below `pretrain_epochs`: segmentation only.
    Segmentation,
    /// The weighted sum.
    Full,
}

/// Loss weights of the full stage (the paper's and the original's 0.5 / 0.5 / 1.0) and the
/// segmentation balance β (0.4 on the moving points).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LossWeights {
    pub flow: f64,
    pub tracking: f64,
    pub seg: f64,
    pub beta: f64,
}

impl Default for LossWeights {
    fn default() -> Self {
        Self {
            flow: 0.5,
            tracking: 0.5,
            seg: 1.0,
            beta: 0.4,
        }
    }
}

/// Scene-flow loss: `mean_i ‖warp_i − target_i‖₂` in float64. `warp` is `(N, 3)` f32.
pub fn flow_loss(warp: &Tensor, target: &[[f64; 3]]) -> Res<LossTerm> {
    let n = target.len();
    let t = Tensor::from_vec(
        target.iter().flatten().copied().collect::<Vec<f64>>(),
        (n, 3),
        warp.device(),
    )?;
    let d = (warp.to_dtype(DType::F64)? - t)?;
    let value = d.sqr()?.sum(1)?.sqrt()?.mean_all()?;
    LossTerm {
        value,
        dtype: "float64",
        has_graph: true,
    }
    .nan_to_zero()
}

/// Balanced segmentation BCE on `cls (N)` against the GT moving mask.
pub fn seg_loss(cls: &Tensor, gt_moving: &[bool], beta: f64) -> Res<LossTerm> {
    let dev = cls.device();
    let pos: Vec<usize> = (0..gt_moving.len()).filter(|&i| gt_moving[i]).collect();
    let neg: Vec<usize> = (0..gt_moving.len()).filter(|&i| !gt_moving[i]).collect();
    if pos.is_empty() || neg.is_empty() {
        // BCE of an empty selection is NaN, so the whole term is NaN and becomes 0.
        return LossTerm::constant_zero_f32(dev);
    }
    let sel = |idx: &[usize]| cls.index_select(&index_tensor(idx, dev)?, 0);
    let lp = bce_mean(&sel(&pos)?, &vec![1.0; pos.len()])?;
    let ln = bce_mean(&sel(&neg)?, &vec![0.0; neg.len()])?;
    let value = ((lp * beta)? + (ln * (1.0 - beta))?)?;
    LossTerm {
        value,
        dtype: "float32",
        has_graph: true,
    }
    .nan_to_zero()
}

/// A key of a `{gt_id: track_id}` mapping: a GT id, or the original's random negative key of
/// an unmatched object (which never equals another key).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum MapKey {
    Gt(i64),
    Unmatched,
}

impl MapKey {
    fn same(self, o: MapKey) -> bool {
        matches!((self, o), (MapKey::Gt(a), MapKey::Gt(b)) if a == b)
    }
}

/// One mapping entry, in object order.
pub type Mapping = Vec<(MapKey, i64)>;

/// The affinity GT `gt[i·n + j] = 1` iff previous key i equals current key j.
pub fn affinity_gt(prev: &Mapping, curr: &Mapping) -> Vec<f32> {
    prev.iter()
        .flat_map(|(a, _)| {
            curr.iter()
                .map(move |(b, _)| if a.same(*b) { 1.0 } else { 0.0 })
        })
        .collect()
}

/// Tracking loss over `aff_list (m·n)`; the int64 zero when a mapping is empty.
pub fn tracking_loss(
    aff_list: Option<&Tensor>,
    prev: &Mapping,
    curr: &Mapping,
    dev: &Device,
) -> Res<(LossTerm, Option<Vec<f32>>)> {
    let aff = match aff_list {
        Some(a) if !prev.is_empty() && !curr.is_empty() => a,
        _ => return Ok((LossTerm::int_zero(dev)?, None)),
    };
    let gt = affinity_gt(prev, curr);
    if gt.len() != aff.elem_count() {
        candle_core::bail!(
            "tracking loss: {} affinities but {}×{} mapping pairs",
            aff.elem_count(),
            prev.len(),
            curr.len()
        );
    }
    let value = bce_mean(aff, &gt)?;
    let t = LossTerm {
        value,
        dtype: "float32",
        has_graph: true,
    }
    .nan_to_zero()?;
    Ok((t, Some(gt)))
}

/// The total of a stage, with the original's type promotion.
pub fn total_loss(
    stage: Stage,
    w: &LossWeights,
    flow: &LossTerm,
    tracking: &LossTerm,
    seg: &LossTerm,
) -> Res<LossTerm> {
    match stage {
        Stage::Segmentation => Ok(seg.clone()),
        Stage::Full => {
            let f64_any = [flow, tracking, seg].iter().any(|t| t.dtype == "float64");
            let dt = if f64_any { DType::F64 } else { DType::F32 };
            let v = ((flow.value.to_dtype(dt)? * w.flow)?
                + (tracking.value.to_dtype(dt)? * w.tracking)?)?;
            let v = (v + (seg.value.to_dtype(dt)? * w.seg)?)?;
            Ok(LossTerm {
                value: v,
                dtype: if f64_any { "float64" } else { "float32" },
                has_graph: flow.has_graph || tracking.has_graph || seg.has_graph,
            })
        }
    }
}

/// `iou_points`: common = number of (a, b) pairs closer than 1e-5, IoU = common /
/// (|A| + |B| − common), 0 when the denominator is 0.
pub fn point_iou(a: &[Xyz], b: &[Xyz]) -> f64 {
    let mut common = 0usize;
    for p in a {
        for q in b {
            let d = ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt();
            if d < 1e-5 {
                common += 1;
            }
        }
    }
    let total = a.len() + b.len();
    if total <= common {
        return 0.0;
    }
    common as f64 / (total - common) as f64
}

/// `map_gt_objects` with the original's rule (`ratrack2024`): predicted objects in order,
/// each takes the GT object of largest IoU (strict `>`, so ties keep the first); if that GT
/// is already taken or the IoU is 0 the object is unmatched (no second-best fallback). No GT
/// object at all gives an empty mapping. Returns the mapping and the IoU matrix (rows =
/// predicted, columns = GT).
pub fn map_gt_objects_greedy(
    pred: &[(i64, Vec<Xyz>)],
    gt: &[(i64, Vec<Xyz>)],
) -> (Mapping, Vec<Vec<f64>>) {
    let iou: Vec<Vec<f64>> = pred
        .iter()
        .map(|(_, p)| gt.iter().map(|(_, g)| point_iou(p, g)).collect())
        .collect();
    if gt.is_empty() {
        return (Vec::new(), iou);
    }
    let mut taken = vec![false; gt.len()];
    let mut out = Vec::with_capacity(pred.len());
    for (r, (tid, _)) in pred.iter().enumerate() {
        let mut best = None;
        let mut best_iou = 0.0;
        for (c, &v) in iou[r].iter().enumerate() {
            if v > best_iou {
                best_iou = v;
                best = Some(c);
            }
        }
        match best {
            Some(c) if !taken[c] => {
                taken[c] = true;
                out.push((MapKey::Gt(gt[c].0), *tid));
            }
            _ => out.push((MapKey::Unmatched, *tid)),
        }
    }
    (out, iou)
}

/// The paper's assignment (`standard`): a predicted object maps to a GT object when their
/// point IoU exceeds 0.25, by the Hungarian method over those pairs (most matches, then the
/// largest IoU sum), so a GT object taken by one prediction can still go to its second best.
pub fn map_gt_objects_iou(
    pred: &[(i64, Vec<Xyz>)],
    gt: &[(i64, Vec<Xyz>)],
    threshold: f64,
) -> (Mapping, Vec<Vec<f64>>) {
    let iou: Vec<Vec<f64>> = pred
        .iter()
        .map(|(_, p)| gt.iter().map(|(_, g)| point_iou(p, g)).collect())
        .collect();
    if gt.is_empty() {
        return (Vec::new(), iou);
    }
    let (n, m) = (pred.len(), gt.len());
    let flat: Vec<f64> = iou.iter().flatten().copied().collect();
    let pairs = crate::eval::assign::match_most_then_iou(&flat, n, m, |x| x > threshold);
    let mut of_pred = vec![None; n];
    for (r, c) in pairs {
        of_pred[r] = Some(c);
    }
    let out = pred
        .iter()
        .zip(&of_pred)
        .map(|((tid, _), c)| match c {
            Some(c) => (MapKey::Gt(gt[*c].0), *tid),
            None => (MapKey::Unmatched, *tid),
        })
        .collect();
    (out, iou)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Var;

    #[test]
    fn segmentation_without_moving_points_is_a_constant_zero() {
        let dev = Device::Cpu;
        let cls = Var::new(&[0.2f32, 0.7, 0.9], &dev).unwrap();
        let t = seg_loss(cls.as_tensor(), &[false, false, false], 0.4).unwrap();
        assert_eq!(t.scalar().unwrap(), 0.0);
        assert!(!t.has_graph);
        assert_eq!(t.dtype, "float32");
        let t = seg_loss(cls.as_tensor(), &[true, false, false], 0.4).unwrap();
        let want = 0.4 * -(0.2f64.ln()) + 0.6 * 0.5 * (-(0.3f64.ln()) - (0.1f64.ln()));
        assert!(
            (t.scalar().unwrap() - want).abs() < 1e-5,
            "{}",
            t.scalar().unwrap()
        );
    }

    #[test]
    fn no_previous_objects_gives_the_int_zero() {
        let dev = Device::Cpu;
        let curr: Mapping = vec![(MapKey::Gt(3), 0)];
        let (t, gt) = tracking_loss(None, &Vec::new(), &curr, &dev).unwrap();
        assert_eq!(t.dtype, "int64");
        assert!(gt.is_none());
        // Stage 2 total: flow f64 + int zero + seg f32 = float64.
        let flow = LossTerm {
            value: Tensor::new(2.0f64, &dev).unwrap(),
            dtype: "float64",
            has_graph: true,
        };
        let seg = LossTerm {
            value: Tensor::new(1.5f32, &dev).unwrap(),
            dtype: "float32",
            has_graph: true,
        };
        let tot = total_loss(Stage::Full, &LossWeights::default(), &flow, &t, &seg).unwrap();
        assert_eq!(tot.dtype, "float64");
        assert_eq!(tot.scalar().unwrap(), 2.5);
        let tot = total_loss(
            Stage::Segmentation,
            &LossWeights::default(),
            &flow,
            &t,
            &seg,
        )
        .unwrap();
        assert_eq!(tot.dtype, "float32");
        assert_eq!(tot.scalar().unwrap(), 1.5);
    }

    #[test]
    fn a_nan_term_is_replaced_by_zero() {
        let dev = Device::Cpu;
        let warp = Tensor::new(&[[f32::NAN, 0.0, 0.0]], &dev).unwrap();
        let t = flow_loss(&warp, &[[0.0, 0.0, 0.0]]).unwrap();
        assert_eq!(t.scalar().unwrap(), 0.0);
        assert_eq!(t.dtype, "float32");
        // ±inf is not NaN: it passes, as in the original.
        let warp = Tensor::new(&[[f32::INFINITY, 0.0, 0.0]], &dev).unwrap();
        assert!(flow_loss(&warp, &[[0.0, 0.0, 0.0]])
            .unwrap()
            .scalar()
            .unwrap()
            .is_infinite());
    }

    #[test]
    fn flow_loss_is_the_mean_euclidean_distance_in_f64() {
        let dev = Device::Cpu;
        let warp = Var::new(&[[3.0f32, 4.0, 0.0], [0.0, 0.0, 1.0]], &dev).unwrap();
        let t = flow_loss(warp.as_tensor(), &[[0.0; 3], [0.0; 3]]).unwrap();
        assert_eq!(t.dtype, "float64");
        assert!((t.scalar().unwrap() - 3.0).abs() < 1e-12);
        let g = t.value.backward().unwrap();
        let g = g.get(warp.as_tensor()).unwrap().to_vec2::<f32>().unwrap();
        assert_eq!(g, vec![vec![0.3, 0.4, 0.0], vec![0.0, 0.0, 0.5]]);
    }

    #[test]
    fn greedy_mapping_has_no_second_best_fallback() {
        let p = |v: &[f32]| v.iter().map(|&x| [x, 0.0, 0.0]).collect::<Vec<Xyz>>();
        let gt = vec![(10, p(&[1.0, 2.0, 3.0])), (11, p(&[4.0, 5.0]))];
        let pred = vec![
            (0, p(&[1.0, 2.0])),      // IoU 2/3 with 10
            (1, p(&[1.0, 4.0, 5.0])), // IoU 1/4 with 10, 2/3 with 11
            (2, p(&[3.0, 4.0])),      // best 10 (1/4) tie with 11 (1/3)? 11 wins: 1/3 > 1/4
            (3, p(&[9.0])),
        ];
        let (m, iou) = map_gt_objects_greedy(&pred, &gt);
        assert!((iou[0][0] - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!(m[0], (MapKey::Gt(10), 0));
        assert_eq!(m[1], (MapKey::Gt(11), 1));
        assert_eq!(
            m[2],
            (MapKey::Unmatched, 2),
            "its best (11) is taken: unmatched"
        );
        assert_eq!(m[3], (MapKey::Unmatched, 3));
        let gtv = affinity_gt(&m, &m);
        assert_eq!(
            gtv.iter().filter(|&&x| x == 1.0).count(),
            2,
            "unmatched keys never match"
        );
        let (m0, _) = map_gt_objects_greedy(&pred, &[]);
        assert!(m0.is_empty(), "no GT object: empty mapping");
        let (s, _) = map_gt_objects_iou(&pred, &gt, 0.25);
        assert_eq!(s[0], (MapKey::Gt(10), 0));
        assert_eq!(s[1], (MapKey::Gt(11), 1));
        assert_eq!(s[2], (MapKey::Unmatched, 2));
    }
}
