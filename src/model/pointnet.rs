//! The PointNet++ backbone `PNHead` (three MSG set-abstraction layers, three feature-propagation
//! layers, linear1..3), used twice: `pn_head` (5 input channels) and `fd_layer.mse` (517).
//!
//! The first conv of every SA scale sees `[neighbour − centroid (3), features (C)]`. Its weight
//! is split so that `W [p_j − c_i; f_j] = (W_x p_j + W_f f_j) − W_x c_i`: the first term once
//! per input point, the second once per centroid, instead of once per (centroid, neighbour).

use candle_core::{Device, Tensor, D};

use super::dense::{chain, Act, Dense};
use super::error::Result;
use super::geometry::Geometry;
use super::params::Params;

/// One MSG scale: the split first layer and the rest of its SharedMLP.
struct Scale {
    first_xyz: Dense,
    first_feat: Dense,
    first_bias: Tensor,
    rest: Vec<Dense>,
    nsample: usize,
}

/// A `PointnetSAModuleMSG` with `use_xyz=True`.
pub struct SetAbstraction {
    scales: Vec<Scale>,
}

impl SetAbstraction {
    fn load(p: &Params, prefix: &str, cin: usize, mlps: [&[usize]; 2], nsamples: [usize; 2]) -> Result<Self> {
        let mut scales = Vec::new();
        for (s, widths) in mlps.iter().enumerate() {
            let mut layers = Vec::new();
            let mut c = cin;
            for (l, &w) in widths.iter().enumerate() {
                layers.push(Dense::conv_bn(
                    p,
                    &format!("{prefix}.mlps.{s}.layer{l}.conv.weight"),
                    &format!("{prefix}.mlps.{s}.layer{l}.bn.bn"),
                    w,
                    c,
                    Act::Relu,
                )?);
                c = w;
            }
            let first = layers.remove(0);
            scales.push(Scale {
                first_xyz: first.columns(0, 3)?,
                first_feat: first.columns(3, cin)?,
                first_bias: first.bias().clone(),
                rest: layers,
                nsample: nsamples[s],
            });
        }
        Ok(Self { scales })
    }

    /// Output per slot of the layer's level, `(slots, Σ widths)`.
    fn forward(&self, geom: &Geometry, k: usize, feat: &Tensor) -> Result<Tensor> {
        let input = geom.sa_input(k);
        let sa = &geom.sa[k];
        let dev = Device::Cpu;
        let in_xyz = Tensor::from_vec(input.slot_xyz(), (input.slots(), 3), &dev)?;
        let out_xyz = Tensor::from_vec(sa.level.slot_xyz(), (sa.level.slots(), 3), &dev)?;
        let u = sa.level.slots();
        let mut outs = Vec::new();
        for (s, sc) in self.scales.iter().enumerate() {
            let per_point = (sc.first_feat.matmul(feat)? + sc.first_xyz.matmul(&in_xyz)?)?;
            let per_centre = sc.first_xyz.matmul(&out_xyz)?.broadcast_sub(&sc.first_bias)?;
            let c1 = per_point.dim(1)?;
            let idx = Tensor::from_slice(&sa.groups[s], sa.groups[s].len(), &dev)?;
            let grouped = per_point.index_select(&idx, 0)?.reshape((u, sc.nsample, c1))?;
            let h = grouped.broadcast_sub(&per_centre.unsqueeze(1)?)?.relu()?;
            let h = chain(&sc.rest, &h.reshape((u * sc.nsample, c1))?)?;
            let c = h.dim(1)?;
            outs.push(h.reshape((u, sc.nsample, c))?.max(1)?);
        }
        Ok(Tensor::cat(&outs, 1)?)
    }
}

/// A `PointnetFPModule` with a single conv+BN+ReLU layer.
pub struct FeaturePropagation {
    mlp: Dense,
}

impl FeaturePropagation {
    fn load(p: &Params, prefix: &str, cout: usize, cin: usize) -> Result<Self> {
        Ok(Self {
            mlp: Dense::conv_bn(
                p,
                &format!("{prefix}.mlp.layer0.conv.weight"),
                &format!("{prefix}.mlp.layer0.bn.bn"),
                cout,
                cin,
                Act::Relu,
            )?,
        })
    }

    /// Interpolate `known` (per known slot) to the unknown slots, concat `skip`, run the MLP.
    fn forward(&self, geom: &Geometry, j: usize, known: &Tensor, skip: Option<&Tensor>) -> Result<Tensor> {
        let fp = &geom.fp[j];
        let dev = Device::Cpu;
        let u = fp.idx.len() / 3;
        let c = known.dim(1)?;
        let idx = Tensor::from_slice(&fp.idx, fp.idx.len(), &dev)?;
        let w = Tensor::from_slice(&fp.w, (u, 3, 1), &dev)?;
        let g = known.index_select(&idx, 0)?.reshape((u, 3, c))?;
        let interp = g.broadcast_mul(&w)?.sum(1)?;
        let x = match skip {
            Some(s) => Tensor::cat(&[&interp, s], 1)?,
            None => interp,
        };
        self.mlp.forward(&x)
    }
}

/// Intermediate outputs of a backbone pass, per slot of their level.
pub struct PnHeadOutput {
    /// `l0_points` per point, `(N, 128)`.
    pub l0: Tensor,
    /// Raw SA outputs (before linear1..3) and fp3/fp2 outputs, when requested.
    pub internals: Option<PnInternals>,
}

pub struct PnInternals {
    pub sa: [Tensor; 3],
    pub fp3: Tensor,
    pub fp2: Tensor,
}

/// `PNHead(npoint=512, in_channels)`.
pub struct PnHead {
    sa: [SetAbstraction; 3],
    fp3: FeaturePropagation,
    fp2: FeaturePropagation,
    fp1: FeaturePropagation,
    linear: [Dense; 3],
}

impl PnHead {
    /// `in_channels` counts the 3 xyz channels (5 for `pn_head`, 517 for `fd_layer.mse`).
    pub fn load(p: &Params, prefix: &str, in_channels: usize) -> Result<Self> {
        let sa1 = SetAbstraction::load(p, &format!("{prefix}.sa1"), in_channels, [&[16, 16, 32], &[16, 16, 32]], [4, 8])?;
        let sa2 = SetAbstraction::load(p, &format!("{prefix}.sa2"), 35, [&[32, 32], &[32, 64]], [8, 16])?;
        let sa3 = SetAbstraction::load(p, &format!("{prefix}.sa3"), 67, [&[64, 64], &[64, 64]], [16, 32])?;
        Ok(Self {
            sa: [sa1, sa2, sa3],
            fp3: FeaturePropagation::load(p, &format!("{prefix}.fp3"), 128, 128)?,
            fp2: FeaturePropagation::load(p, &format!("{prefix}.fp2"), 128, 160)?,
            fp1: FeaturePropagation::load(p, &format!("{prefix}.fp1"), 128, 128)?,
            linear: [
                Dense::linear(p, &format!("{prefix}.linear1"), 32, 64, Act::Identity)?,
                Dense::linear(p, &format!("{prefix}.linear2"), 64, 96, Act::Identity)?,
                Dense::linear(p, &format!("{prefix}.linear3"), 64, 128, Act::Identity)?,
            ],
        })
    }

    /// Run on a cloud's geometry with per-point input features `(N, in_channels − 3)`.
    pub fn forward(&self, geom: &Geometry, feat: &Tensor, keep_internals: bool) -> Result<PnHeadOutput> {
        let sa1 = self.sa[0].forward(geom, 0, feat)?;
        let l1 = self.linear[0].forward(&sa1)?;
        let sa2 = self.sa[1].forward(geom, 1, &l1)?;
        let l2 = self.linear[1].forward(&sa2)?;
        let sa3 = self.sa[2].forward(geom, 2, &l2)?;
        let l3 = self.linear[2].forward(&sa3)?;
        let fp3 = self.fp3.forward(geom, 0, &l3, Some(&l2))?;
        let fp2 = self.fp2.forward(geom, 1, &fp3, Some(&l1))?;
        let l0 = self.fp1.forward(geom, 2, &fp2, None)?;
        let internals = keep_internals.then_some(PnInternals { sa: [sa1, sa2, sa3], fp3, fp2 });
        Ok(PnHeadOutput { l0, internals })
    }
}

/// `cat(f, max over points of f)` per point: `(N, C)` → `(N, 2C)`.
pub fn with_global_max(f: &Tensor) -> Result<Tensor> {
    let n = f.dim(0)?;
    let g = f.max_keepdim(0)?.broadcast_as(f.shape())?.contiguous()?;
    let _ = n;
    Ok(Tensor::cat(&[f, &g], D::Minus1)?)
}
