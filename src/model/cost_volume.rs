//! `FeatureCorrelator(nsample=16, in_channel=515, mlp=[256,256,256])`: the PointPWC-style cost
//! volume, point-to-patch then patch-to-patch, with the two WeightNets.
//!
//! The first conv sees `[f1_i (256), f2_j (256), p2_j − p1_i (3)]` per (pc1 point, pc2
//! neighbour). Its weight is split into the three column blocks, so `W_a f1_i + b` is computed
//! once per pc1 point, `W_b f2_j` once per pc2 point, and only the 3-column block per pair.

use rayon::prelude::*;

use super::dense::{chain, Act, Dense, Mat, CHUNK_ROWS};
use super::error::Result;
use super::ops::{knn, Xyz};
use super::params::Params;

/// Neighbours per point, both stages.
pub const NSAMPLE: usize = 16;
/// pc1 points per parallel task: one task's pair rows are one gemm chunk of the dense layers
/// ([`CHUNK_ROWS`]), so the split depends on the cloud only, not on the threads.
const PATCH_POINTS: usize = CHUNK_ROWS / NSAMPLE;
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
            layers.push(Dense::conv(
                p,
                &format!("{prefix}.mlp_convs.{i}"),
                o,
                c,
                true,
                Act::Relu,
            )?);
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

/// The 16 nearest pc2 points and the 16 nearest pc1 points of every pc1 point.
pub struct Neighbours {
    pub knn_p2p: Vec<Vec<usize>>,
    pub knn_self: Vec<Vec<usize>>,
}

impl Neighbours {
    pub fn new(xyz1: &[Xyz], xyz2: &[Xyz]) -> Self {
        Self {
            knn_p2p: knn_all(xyz2, xyz1),
            knn_self: knn_all(xyz1, xyz1),
        }
    }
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
    queries
        .par_iter()
        .with_min_len(64)
        .map_init(Vec::new, |scratch, q| knn(cloud, q, NSAMPLE, scratch))
        .collect()
}

/// Directions `cloud[nb] − centre` per (query, neighbour), `(rows, 3)`.
fn directions(cloud: &[Xyz], centres: &[Xyz], nbrs: &[Vec<usize>]) -> Mat {
    let mut d = Vec::new();
    for (c, nb) in centres.iter().zip(nbrs) {
        for &j in nb {
            let p = cloud[j];
            d.extend_from_slice(&[p[0] - c[0], p[1] - c[1], p[2] - c[2]]);
        }
    }
    Mat::from_vec(d.len() / 3, 3, d)
}

/// The `(n, 256)` result of `task(i0, nbrs[i0..], out)` run on every block of PATCH_POINTS
/// pc1 points in parallel, `out` being the block's rows. Every pc1 point's patch is
/// independent, so a task builds, transforms and pools its own pair rows, in cache.
fn per_patch(
    nbrs: &[Vec<usize>],
    task: impl Fn(usize, &[Vec<usize>], &mut [f32]) -> Result<()> + Sync,
) -> Result<Mat> {
    const C: usize = 256;
    let mut m = Mat::zeros(nbrs.len(), C);
    m.data
        .par_chunks_mut(PATCH_POINTS * C)
        .enumerate()
        .try_for_each(|(t, out)| {
            let i0 = t * PATCH_POINTS;
            task(i0, &nbrs[i0..i0 + out.len() / C], out)
        })?;
    Ok(m)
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
    /// original crashed); with an empty pc2 the cost is 0. `nbrs` are [`Neighbours::new`]`(xyz1,
    /// xyz2)`, found beforehand because they depend on the xyz only (the network finds them
    /// while the backbone runs).
    pub fn forward(
        &self,
        xyz1: &[Xyz],
        f1: &Mat,
        xyz2: &[Xyz],
        f2: &Mat,
        nbrs: Neighbours,
    ) -> Result<CostVolumeOutput> {
        const C: usize = 256;
        let n1 = xyz1.len();
        let Neighbours { knn_p2p, knn_self } = nbrs;
        let k = knn_p2p.first().map_or(0, Vec::len);
        let p2p = if k == 0 {
            Mat::zeros(n1, C)
        } else {
            // First layer: W_a f1_i + W_b f2_j + W_d (p2_j − p1_i) + b
            //           = (W_a f1_i − W_d p1_i + b) + (W_b f2_j + W_d p2_j) = α_i + β_j.
            let xyz_mat =
                |x: &[Xyz]| Mat::from_vec(x.len(), 3, x.iter().flatten().copied().collect());
            let mut alpha = self.first_f1.matmul(f1)?;
            let d1 = self.first_dir.matmul(&xyz_mat(xyz1))?;
            for i in 0..n1 {
                for ((a, d), b) in alpha
                    .row_mut(i)
                    .iter_mut()
                    .zip(d1.row(i))
                    .zip(&self.first_bias)
                {
                    *a = *a - d + b;
                }
            }
            let mut beta = self.first_f2.matmul(f2)?;
            let d2 = self.first_dir.matmul(&xyz_mat(xyz2))?;
            beta.data
                .iter_mut()
                .zip(&d2.data)
                .for_each(|(b, d)| *b += d);
            // Per patch: the first layer `leaky(α_i + β_j)`, the other two layers, the
            // WeightNet on the directions and the weighted pooling.
            per_patch(&knn_p2p, |i0, nb, out| {
                let h = pair_rows(&alpha, &beta, i0, nb);
                let h = chain(&self.rest, &Mat::from_vec(nb.len() * k, C, h))?;
                let dir = directions(xyz2, &xyz1[i0..i0 + nb.len()], nb);
                let w = chain(&self.wn1.layers, &dir)?;
                weighted_sum_into(&w, &h, k, out);
                Ok(())
            })?
        };
        let ks = knn_self.first().map_or(0, Vec::len);
        let cor = if ks == 0 {
            Mat::zeros(n1, C)
        } else {
            per_patch(&knn_self, |i0, nb, out| {
                let dir = directions(xyz1, &xyz1[i0..i0 + nb.len()], nb);
                let w = chain(&self.wn2.layers, &dir)?;
                let g = p2p.gather(nb.iter().flatten().copied());
                weighted_sum_into(&w, &g, ks, out);
                Ok(())
            })?
        };
        Ok(CostVolumeOutput {
            p2p,
            cor,
            knn_p2p,
            knn_self,
        })
    }
}

/// The first layer's rows `leaky(α_i + β_j)` for the pc1 points `i0..` and their neighbours
/// `nb`, row-major `(pairs, α.cols)`. Also compiled for AVX2 and picked at run time
/// (`multiversion`; the same bits).
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
fn pair_rows(alpha: &Mat, beta: &Mat, i0: usize, nb: &[Vec<usize>]) -> Vec<f32> {
    let pairs: usize = nb.iter().map(Vec::len).sum();
    let mut h = Vec::with_capacity(pairs * alpha.cols);
    for (i, nb) in (i0..).zip(nb) {
        let ai = alpha.row(i);
        for &j in nb {
            h.extend(ai.iter().zip(beta.row(j)).map(|(a, b)| LEAKY.apply(a + b)));
        }
    }
    h
}

/// `out[i] = Σ_s w[i·k+s] ⊙ h[i·k+s]` into the zeroed rows `out` `(n, h.cols)` (also
/// compiled for AVX2 and picked at run time; products unfused, summed in `s` order).
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
fn weighted_sum_into(w: &Mat, h: &Mat, k: usize, out: &mut [f32]) {
    for (i, o) in out.chunks_exact_mut(h.cols).enumerate() {
        for s in 0..k {
            for ((o, a), b) in o.iter_mut().zip(w.row(i * k + s)).zip(h.row(i * k + s)) {
                *o += a * b;
            }
        }
    }
}
