//! `FeatureCorrelator(nsample=16, in_channel=515, mlp=[256,256,256])`: the PointPWC-style cost
//! volume, point-to-patch then patch-to-patch, with the two WeightNets.
//!
//! The first conv sees `[f1_i (256), f2_j (256), p2_j − p1_i (3)]` per (pc1 point, pc2
//! neighbour). Its weight is split into the three column blocks, so `W_a f1_i + b` is computed
//! once per pc1 point, `W_b f2_j` once per pc2 point, and only the 3-column block per pair.

use super::dense::{chain, Act, Dense, Mat};
use super::error::Result;
use super::ops::{knn, Xyz};
use super::params::Params;

/// Neighbours per point, both stages.
pub const NSAMPLE: usize = 16;
const LEAKY: Act = Act::Leaky(0.1);

/// `WeightNet(3, 256)`: Conv 3→8→8→256, each with bias and ReLU. Its BN modules exist in the
/// checkpoint but are not applied by the original.
pub struct WeightNet {
    layers: Vec<Dense>,
}

impl WeightNet {
    fn load(p: &Params, prefix: &str) -> Result<Self> {
        let mut layers = Vec::new();
        for (i, (o, c)) in [(8, 3), (8, 8), (256, 8)].into_iter().enumerate() {
            layers.push(Dense::conv(p, &format!("{prefix}.mlp_convs.{i}"), o, c, true, Act::Relu)?);
        }
        Ok(Self { layers })
    }
}

/// The cost-volume outputs.
pub struct CostVolumeOutput {
    /// Point-to-patch cost `(N1, 256)`.
    pub p2p: Mat,
    /// Patch-to-patch cost, the correlator's output `(N1, 256)`.
    pub cor: Mat,
    /// The pc2 neighbours and the pc1 self-neighbours of each pc1 point (ascending distance).
    pub knn_p2p: Vec<Vec<usize>>,
    pub knn_self: Vec<Vec<usize>>,
}

pub struct CostVolume {
    first_f1: Dense,
    first_f2: Dense,
    first_dir: Dense,
    first_bias: Vec<f32>,
    rest: Vec<Dense>,
    wn1: WeightNet,
    wn2: WeightNet,
}

fn knn_all(cloud: &[Xyz], queries: &[Xyz]) -> Vec<Vec<usize>> {
    let mut scratch = Vec::new();
    queries.iter().map(|q| knn(cloud, q, NSAMPLE, &mut scratch)).collect()
}

/// Directions `cloud[nb] − centre` per (query, neighbour), flat `(rows, 3)`.
fn directions(cloud: &[Xyz], centres: &[Xyz], nbrs: &[Vec<usize>]) -> Vec<f32> {
    let mut d = Vec::new();
    for (c, nb) in centres.iter().zip(nbrs) {
        for &j in nb {
            let p = cloud[j];
            d.extend_from_slice(&[p[0] - c[0], p[1] - c[1], p[2] - c[2]]);
        }
    }
    d
}

impl CostVolume {
    pub fn load(p: &Params, prefix: &str) -> Result<Self> {
        let first = Dense::conv(p, &format!("{prefix}.mlp_convs.0"), 256, 515, true, LEAKY)?;
        let rest = vec![
            Dense::conv(p, &format!("{prefix}.mlp_convs.1"), 256, 256, true, LEAKY)?,
            Dense::conv(p, &format!("{prefix}.mlp_convs.2"), 256, 256, true, LEAKY)?,
        ];
        Ok(Self {
            first_f1: first.columns(0, 256)?,
            first_f2: first.columns(256, 512)?,
            first_dir: first.columns(512, 515)?,
            first_bias: first.b.clone(),
            rest,
            wn1: WeightNet::load(p, &format!("{prefix}.weightnet1"))?,
            wn2: WeightNet::load(p, &format!("{prefix}.weightnet2"))?,
        })
    }

    /// `xyz1`/`f1`: the current cloud and its `(N1, 256)` features; `xyz2`/`f2` the previous.
    /// With fewer than 16 points in a cloud the sums run over the neighbours that exist (the
    /// original crashed); with an empty pc2 the cost is 0.
    pub fn forward(&self, xyz1: &[Xyz], f1: &Mat, xyz2: &[Xyz], f2: &Mat) -> Result<CostVolumeOutput> {
        const C: usize = 256;
        let n1 = xyz1.len();
        let knn_p2p = knn_all(xyz2, xyz1);
        let knn_self = knn_all(xyz1, xyz1);
        let k = knn_p2p.first().map_or(0, Vec::len);
        let p2p = if k == 0 {
            Mat::zeros(n1, C)
        } else {
            let a = self.first_f1.matmul(f1)?;
            let b = self.first_f2.matmul(f2)?;
            let dir = Mat::from_vec(n1 * k, 3, directions(xyz2, xyz1, &knn_p2p));
            let wd = &self.first_dir.w; // (256, 3)
            let mut h = Mat::zeros(n1 * k, C);
            for i in 0..n1 {
                let ai = a.row(i);
                for (s, &j) in knn_p2p[i].iter().enumerate() {
                    let r = i * k + s;
                    let d = [dir.data[r * 3], dir.data[r * 3 + 1], dir.data[r * 3 + 2]];
                    let bj = b.row(j);
                    for (c, o) in h.row_mut(r).iter_mut().enumerate() {
                        let v = ai[c] + bj[c] + (wd[c * 3] * d[0] + wd[c * 3 + 1] * d[1] + wd[c * 3 + 2] * d[2]) + self.first_bias[c];
                        *o = LEAKY.apply(v);
                    }
                }
            }
            let h = chain(&self.rest, &h)?;
            let w = chain(&self.wn1.layers, &dir)?;
            weighted_sum(&w, &h, n1, k)
        };
        let ks = knn_self.first().map_or(0, Vec::len);
        let cor = if ks == 0 {
            Mat::zeros(n1, C)
        } else {
            let dir = Mat::from_vec(n1 * ks, 3, directions(xyz1, xyz1, &knn_self));
            let w = chain(&self.wn2.layers, &dir)?;
            let g = p2p.gather(knn_self.iter().flatten().copied());
            weighted_sum(&w, &g, n1, ks)
        };
        Ok(CostVolumeOutput { p2p, cor, knn_p2p, knn_self })
    }
}

/// `out[i] = Σ_s w[i·k+s] ⊙ h[i·k+s]`.
fn weighted_sum(w: &Mat, h: &Mat, n: usize, k: usize) -> Mat {
    let mut out = Mat::zeros(n, h.cols);
    for i in 0..n {
        let o = out.row_mut(i);
        for s in 0..k {
            for ((o, a), b) in o.iter_mut().zip(w.row(i * k + s)).zip(h.row(i * k + s)) {
                *o += a * b;
            }
        }
    }
    out
}
