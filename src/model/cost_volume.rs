//! `FeatureCorrelator(nsample=16, in_channel=515, mlp=[256,256,256])`: the PointPWC-style cost
//! volume, point-to-patch then patch-to-patch, with the two WeightNets.
//!
//! The first conv sees `[f1_i (256), f2_j (256), p2_j − p1_i (3)]` per (pc1 point, pc2
//! neighbour). Its weight is split into the three column blocks, so `W_a f1_i + b` is computed
//! once per pc1 point, `W_b f2_j` once per pc2 point, and only the 3-column block per pair.

use candle_core::{Device, Tensor};

use super::dense::{apply_act, chain, Act, Dense};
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
    pub p2p: Tensor,
    /// Patch-to-patch cost, the correlator's output `(N1, 256)`.
    pub cor: Tensor,
    /// The pc2 neighbours and the pc1 self-neighbours of each pc1 point (ascending distance).
    pub knn_p2p: Vec<Vec<usize>>,
    pub knn_self: Vec<Vec<usize>>,
}

pub struct CostVolume {
    first_f1: Dense,
    first_f2: Dense,
    first_dir: Dense,
    first_bias: Tensor,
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
            first_bias: first.bias().clone(),
            rest,
            wn1: WeightNet::load(p, &format!("{prefix}.weightnet1"))?,
            wn2: WeightNet::load(p, &format!("{prefix}.weightnet2"))?,
        })
    }

    /// `xyz1`/`f1`: the current cloud and its `(N1, 256)` features; `xyz2`/`f2` the previous.
    /// With fewer than 16 points in a cloud the sums run over the neighbours that exist (the
    /// original crashed); with an empty pc2 the cost is 0.
    pub fn forward(&self, xyz1: &[Xyz], f1: &Tensor, xyz2: &[Xyz], f2: &Tensor) -> Result<CostVolumeOutput> {
        let dev = Device::Cpu;
        let n1 = xyz1.len();
        let knn_p2p = knn_all(xyz2, xyz1);
        let knn_self = knn_all(xyz1, xyz1);
        let k = knn_p2p.first().map_or(0, Vec::len);
        let p2p = if k == 0 {
            Tensor::zeros((n1, 256), candle_core::DType::F32, &dev)?
        } else {
            let a = self.first_f1.matmul(f1)?.broadcast_add(&self.first_bias)?;
            let b = self.first_f2.matmul(f2)?;
            let dir = Tensor::from_vec(directions(xyz2, xyz1, &knn_p2p), (n1 * k, 3), &dev)?;
            let nb: Vec<u32> = knn_p2p.iter().flatten().map(|&j| j as u32).collect();
            let nb = Tensor::from_vec(nb, n1 * k, &dev)?;
            let h = b
                .index_select(&nb, 0)?
                .reshape((n1, k, 256))?
                .broadcast_add(&a.unsqueeze(1)?)?
                .reshape((n1 * k, 256))?;
            let h = apply_act(&(h + self.first_dir.matmul(&dir)?)?, LEAKY)?;
            let h = chain(&self.rest, &h)?;
            let w = chain(&self.wn1.layers, &dir)?;
            (w * h)?.reshape((n1, k, 256))?.sum(1)?
        };
        let ks = knn_self.first().map_or(0, Vec::len);
        let cor = if ks == 0 {
            p2p.zeros_like()?
        } else {
            let dir = Tensor::from_vec(directions(xyz1, xyz1, &knn_self), (n1 * ks, 3), &dev)?;
            let w = chain(&self.wn2.layers, &dir)?;
            let nb: Vec<u32> = knn_self.iter().flatten().map(|&j| j as u32).collect();
            let nb = Tensor::from_vec(nb, n1 * ks, &dev)?;
            let g = p2p.index_select(&nb, 0)?;
            (w * g)?.reshape((n1, ks, 256))?.sum(1)?
        };
        Ok(CostVolumeOutput { p2p, cor, knn_p2p, knn_self })
    }
}
