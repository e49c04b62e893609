//! Association (`affinity_module`): the 141-d object vectors and the affinity MLP on
//! `(curr − prev)`. Sinkhorn with the fixed 0.9 dustbin, the mutual argmax and the 0.01 gate
//! are [`crate::tracker::sinkhorn`]'s, and the id and confidence rules
//! [`crate::tracker::RatrackManager`]'s (the same algorithms; their f64 Sinkhorn is within
//! 1e-6 of the golden f32 one).

use super::cluster::DESC;
use super::dense::{chain, Act, Dense, Mat};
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
        let x = Mat::from_vec(m * n, OBJ, x);
        let logit = self.last.forward(&chain(&self.layers, &x)?)?;
        Ok(logit.data.into_iter().map(super::classifier::sigmoid).collect())
    }
}
