//! Association (`affinity_module`, `sinkhorn_module`, `association_module`): the 141-d object
//! vectors, the affinity MLP on `(curr − prev)`, log-domain Sinkhorn with the fixed 0.9
//! dustbin, mutual argmax, the 0.01 gate, and RaTrack's id and confidence rules.

use candle_core::{Device, Tensor};

use super::cluster::DESC;
use super::dense::{chain, Act, Dense};
use super::error::Result;
use super::params::Params;

/// Length of an object vector.
pub const OBJ: usize = 141;
/// Sinkhorn dustbin score (`alpha`) and iterations.
pub const SINKHORN_ALPHA: f32 = 0.9;
pub const SINKHORN_ITERS: usize = 500;
/// A mutual match is rejected when its raw affinity is below this.
pub const AFFINITY_GATE: f32 = 0.01;

/// The aggregated vector of one object from its points' descriptors (rows of 139):
/// `[centroid xyz (3) | population variance xyz (3) | max prop (128) | mean flow (3) |
/// mean (RCS, v_r) (2) | population variance (RCS, v_r) (2)]`.
pub fn object_vector(desc_rows: &[&[f32]]) -> [f32; OBJ] {
    let k = desc_rows.len().max(1) as f64;
    let mean = |c: usize| desc_rows.iter().map(|d| d[c] as f64).sum::<f64>() / k;
    let var = |c: usize, m: f64| desc_rows.iter().map(|d| (d[c] as f64 - m).powi(2)).sum::<f64>() / k;
    let mut v = [0f32; OBJ];
    for c in 0..3 {
        let m = mean(3 + c);
        v[c] = m as f32;
        v[3 + c] = var(3 + c, m) as f32;
        v[134 + c] = mean(6 + c) as f32;
    }
    for c in 0..128 {
        v[6 + c] = desc_rows.iter().map(|d| d[11 + c]).fold(f32::NEG_INFINITY, f32::max);
    }
    for c in 0..2 {
        let m = mean(9 + c);
        v[137 + c] = m as f32;
        v[139 + c] = var(9 + c, m) as f32;
    }
    debug_assert_eq!(DESC, 139);
    v
}

/// `Affinity(141)`: Linear 141→564→282→70→35 with ReLUs, then 35→1 and sigmoid.
pub struct Affinity {
    layers: Vec<Dense>,
    last: Dense,
}

impl Affinity {
    pub fn load(p: &Params, prefix: &str) -> Result<Self> {
        let dims = [(564, 141), (282, 564), (70, 282), (35, 70)];
        let layers = dims
            .iter()
            .enumerate()
            .map(|(i, &(o, c))| Dense::linear(p, &format!("{prefix}.{}", 2 * i), o, c, Act::Relu))
            .collect::<Result<Vec<_>>>()?;
        let last = Dense::linear(p, &format!("{prefix}.8"), 1, 35, Act::Identity)?;
        Ok(Self { layers, last })
    }

    /// `aff[i][j]` = affinity(curr_j − prev_i), row-major `(m, n)`.
    pub fn matrix(&self, prev: &[[f32; OBJ]], curr: &[[f32; OBJ]]) -> Result<Vec<f32>> {
        let (m, n) = (prev.len(), curr.len());
        if m == 0 || n == 0 {
            return Ok(Vec::new());
        }
        let mut x = Vec::with_capacity(m * n * OBJ);
        for p in prev {
            for c in curr {
                x.extend(c.iter().zip(p).map(|(a, b)| a - b));
            }
        }
        let x = Tensor::from_vec(x, (m * n, OBJ), &Device::Cpu)?;
        let logit = self.last.forward(&chain(&self.layers, &x)?)?;
        Ok(logit.flatten_all()?.to_vec1::<f32>()?.into_iter().map(super::classifier::sigmoid).collect())
    }
}

fn logsumexp(xs: impl Iterator<Item = f32> + Clone) -> f32 {
    let mx = xs.clone().fold(f32::NEG_INFINITY, f32::max);
    let mx0 = if mx.is_finite() { mx } else { 0.0 };
    xs.map(|x| (x - mx0).exp()).sum::<f32>().ln() + mx0
}

/// SuperGlue's `log_optimal_transport(scores, alpha, iters)` in f32, as RaTrack calls it: the
/// `(m, n)` scores are augmented with a dustbin row and column of constant `alpha`, and
/// `iters` log-domain Sinkhorn iterations run against marginals `1/(m+n)` (`n/(m+n)`,
/// `m/(m+n)` for the dustbins). Returns the `(m+1, n+1)` log-assignment, scaled by `m+n`.
pub fn log_optimal_transport(scores: &[f32], m: usize, n: usize, alpha: f32, iters: usize) -> Vec<f32> {
    let (r, c) = (m + 1, n + 1);
    let mut z = vec![alpha; r * c];
    for i in 0..m {
        z[i * c..i * c + n].copy_from_slice(&scores[i * n..(i + 1) * n]);
    }
    let (ms, ns) = (m as f32, n as f32);
    let norm = -(ms + ns).ln();
    let log_mu: Vec<f32> = (0..r).map(|i| if i < m { norm } else { ns.ln() + norm }).collect();
    let log_nu: Vec<f32> = (0..c).map(|j| if j < n { norm } else { ms.ln() + norm }).collect();
    let mut u = vec![0f32; r];
    let mut v = vec![0f32; c];
    for _ in 0..iters {
        for i in 0..r {
            let row = &z[i * c..(i + 1) * c];
            u[i] = log_mu[i] - logsumexp(row.iter().zip(&v).map(|(a, b)| a + b));
        }
        for j in 0..c {
            v[j] = log_nu[j] - logsumexp((0..r).map(|i| z[i * c + j] + u[i]));
        }
    }
    let mut out = z;
    for i in 0..r {
        for j in 0..c {
            out[i * c + j] = out[i * c + j] + u[i] + v[j] - norm;
        }
    }
    out
}

/// Mutual argmax on the inner `(m, n)` block of the `(m+1, n+1)` Sinkhorn output: for each
/// current object j, the previous object i that is its argmax and whose argmax is j, else −1.
/// Ties go to the first index, like `torch.max`.
pub fn mutual_matches(z: &[f32], m: usize, n: usize) -> Vec<i64> {
    let c = n + 1;
    let argmax = |it: &mut dyn Iterator<Item = (usize, f32)>| {
        let mut best = (0usize, f32::NEG_INFINITY);
        for (i, x) in it {
            if x > best.1 {
                best = (i, x);
            }
        }
        best.0
    };
    let max0: Vec<usize> = (0..m).map(|i| argmax(&mut (0..n).map(|j| (j, z[i * c + j])))).collect();
    let max1: Vec<usize> = (0..n).map(|j| argmax(&mut (0..m).map(|i| (i, z[i * c + j])))).collect();
    (0..n)
        .map(|j| {
            let i = max1[j];
            if m > 0 && max0[i] == j {
                i as i64
            } else {
                -1
            }
        })
        .collect()
}

/// Ids and confidences by RaTrack's rules: a current object inherits the matched previous
/// track's id with conf = the raw affinity, unless unmatched or the affinity is below the
/// gate; otherwise it gets `max_id` (post-incremented) and conf 0.
pub fn assign_ids(indices1: &[i64], aff: &[f32], n: usize, prev_ids: &[i64], max_id: &mut i64) -> (Vec<i64>, Vec<f32>) {
    let mut ids = Vec::with_capacity(indices1.len());
    let mut confs = Vec::with_capacity(indices1.len());
    for (j, &i) in indices1.iter().enumerate() {
        let conf = if i >= 0 { aff[i as usize * n + j] } else { 0.0 };
        if i < 0 || conf < AFFINITY_GATE {
            ids.push(*max_id);
            *max_id += 1;
            confs.push(0.0);
        } else {
            ids.push(prev_ids[i as usize]);
            confs.push(conf);
        }
    }
    (ids, confs)
}
