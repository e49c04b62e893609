//! Association (`affinity_module`): the 141-d object vectors and the affinity MLP on
//! `(curr − prev)`. Sinkhorn with the fixed 0.9 dustbin, the mutual argmax and the 0.01 gate
//! are [`crate::tracker::sinkhorn`]'s, and the id and confidence rules
//! [`crate::tracker::RatrackManager`]'s (the same algorithms; their f64 Sinkhorn, which runs the
//! iterations in the multiplicative form for bounded scores, is within 1e-6 of the golden f32 one).

use super::cluster::DESC;
use super::dense::{chain, Act, Dense, Mat};
use super::error::Result;
use super::params::Params;
pub use crate::tracker::config::AffinityCentroid;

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
    let var = |c: usize, m: f64| {
        desc_rows
            .iter()
            .map(|d| (d[c] as f64 - m).powi(2))
            .sum::<f64>()
            / k
    };
    let mut v = [0f32; OBJ];
    for c in 0..3 {
        let m = mean(3 + c);
        v[c] = m as f32;
        v[3 + c] = var(3 + c, m) as f32;
        v[134 + c] = mean(6 + c) as f32;
    }
    for c in 0..128 {
        v[6 + c] = desc_rows
            .iter()
            .map(|d| d[11 + c])
            .fold(f32::NEG_INFINITY, f32::max);
    }
    for c in 0..2 {
        let m = mean(9 + c);
        v[137 + c] = m as f32;
        v[139 + c] = var(9 + c, m) as f32;
    }
    debug_assert_eq!(DESC, 139);
    v
}

/// The vector a current object enters the affinity with: its [`object_vector`] `v`, with the
/// centroid of its warped points (descriptor channels 0:3, `pc1 + flow`) in place of its own
/// under [`AffinityCentroid::Warped`]; `v` itself under the original's `Current`.
pub fn affinity_query(
    v: &[f32; OBJ],
    desc_rows: &[&[f32]],
    centroid: AffinityCentroid,
) -> [f32; OBJ] {
    let mut q = *v;
    if centroid == AffinityCentroid::Warped {
        let k = desc_rows.len().max(1) as f64;
        for (c, out) in q[0..3].iter_mut().enumerate() {
            // The same f64 mean as `object_vector`'s centroid.
            *out = (desc_rows.iter().map(|d| d[c] as f64).sum::<f64>() / k) as f32;
        }
    }
    q
}

/// Per cluster (`members`: its rows of `desc`, [`DESC`] values a row), its [`object_vector`]
/// (what a track keeps) and the vector it enters the affinity with ([`affinity_query`]).
pub fn cluster_objects(
    desc: &[f32],
    members: &[Vec<usize>],
    centroid: AffinityCentroid,
) -> (Vec<[f32; OBJ]>, Vec<[f32; OBJ]>) {
    members
        .iter()
        .map(|mem| {
            let rows: Vec<&[f32]> = mem
                .iter()
                .map(|&r| &desc[r * DESC..(r + 1) * DESC])
                .collect();
            let v = object_vector(&rows);
            (v, affinity_query(&v, &rows, centroid))
        })
        .unzip()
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
    ///
    /// The first layer is linear in the difference, `W (c_j − p_i) + b = W c_j − W p_i + b`,
    /// so it runs once per object instead of once per pair; only the pair sum and the later
    /// layers are per pair.
    pub fn matrix(&self, prev: &[[f32; OBJ]], curr: &[[f32; OBJ]]) -> Result<Vec<f32>> {
        let (m, n) = (prev.len(), curr.len());
        if m == 0 || n == 0 {
            return Ok(Vec::new());
        }
        let first = &self.layers[0];
        let flat =
            |v: &[[f32; OBJ]]| Mat::from_vec(v.len(), OBJ, v.iter().flatten().copied().collect());
        let wp = first.matmul(&flat(prev))?;
        let wc = first.matmul(&flat(curr))?;
        let c1 = first.cout;
        let mut h = Mat::zeros(m * n, c1);
        for i in 0..m {
            for j in 0..n {
                let out = h.row_mut(i * n + j);
                for (((o, a), b), bias) in
                    out.iter_mut().zip(wc.row(j)).zip(wp.row(i)).zip(&first.b)
                {
                    *o = first.act.apply(a - b + bias);
                }
            }
        }
        let logit = self.last.forward(&chain(&self.layers[1..], &h)?)?;
        Ok(logit
            .data
            .into_iter()
            .map(super::classifier::sigmoid)
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn warped_query_takes_the_warped_centroid_and_keeps_the_rest() {
        // Two descriptors: warp (0:3) = xyz (3:6) + flow (6:9).
        let mut a = [0f32; DESC];
        let mut b = [0f32; DESC];
        a[..9].copy_from_slice(&[1.5, 2.0, 0.0, 1.0, 2.0, 0.0, 0.5, 0.0, 0.0]);
        b[..9].copy_from_slice(&[3.5, 4.0, 1.0, 3.0, 4.0, 1.0, 0.5, 0.0, 0.0]);
        a[11] = 7.0;
        b[11] = 9.0;
        let rows = [&a[..], &b[..]];
        let v = object_vector(&rows);
        assert_eq!(v[0..3], [2.0, 3.0, 0.5]);
        assert_eq!(affinity_query(&v, &rows, AffinityCentroid::Current), v);
        let q = affinity_query(&v, &rows, AffinityCentroid::Warped);
        assert_eq!(q[0..3], [2.5, 3.0, 0.5]);
        assert_eq!(q[3..], v[3..], "only the centroid changes");
        assert_eq!(q[6], 9.0);
    }
}
