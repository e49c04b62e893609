//! The PointNet++ backbone `PNHead` (three MSG set-abstraction layers, three feature-propagation
//! layers, linear1..3), used twice: `pn_head` (5 input channels) and `fd_layer.mse` (517).
//!
//! The first conv of every SA scale sees `[neighbour − centroid (3), features (C)]`. Its weight
//! is split so that `W [p_j − c_i; f_j] = (W_x p_j + W_f f_j) − W_x c_i`: the first term once
//! per input point, the second once per centroid, instead of once per (centroid, neighbour).

use super::dense::{chain, Act, Dense, Mat};
use super::error::Result;
use super::geometry::Geometry;
use super::params::Params;

/// One MSG scale: the split first layer and the rest of its SharedMLP.
struct Scale {
    first_xyz: Dense,
    first_feat: Dense,
    first_bias: Vec<f32>,
    rest: Vec<Dense>,
    nsample: usize,
}

/// A `PointnetSAModuleMSG` with `use_xyz=True`.
pub struct SetAbstraction {
    scales: Vec<Scale>,
}

impl SetAbstraction {
    fn load(
        p: &Params,
        prefix: &str,
        cin: usize,
        mlps: [&[usize]; 2],
        nsamples: [usize; 2],
    ) -> Result<Self> {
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
                first_bias: first.b.clone(),
                rest: layers,
                nsample: nsamples[s],
            });
        }
        Ok(Self { scales })
    }

    /// Output per slot of the layer's level, `(slots, Σ widths)`.
    ///
    /// Each centroid's MLP runs only on the *distinct* slots of its ball (the padding repeats
    /// the first hit, and duplicate positions share a slot): max-pooling is insensitive to
    /// repeats, so the result is identical and small balls cost less.
    fn forward(&self, geom: &Geometry, k: usize, feat: &Mat) -> Result<Mat> {
        let input = geom.sa_input(k);
        let sa = &geom.sa[k];
        let in_xyz = Mat::from_vec(input.slots(), 3, input.slot_xyz());
        let out_xyz = Mat::from_vec(sa.level.slots(), 3, sa.level.slot_xyz());
        let u = sa.level.slots();
        // The two scales are independent: side by side on the network's pool.
        let scale = |s: usize| -> Result<Mat> {
            let sc = &self.scales[s];
            let mut per_point = sc.first_feat.matmul(feat)?;
            let px = sc.first_xyz.matmul(&in_xyz)?;
            per_point
                .data
                .iter_mut()
                .zip(&px.data)
                .for_each(|(a, b)| *a += b);
            let mut per_centre = sc.first_xyz.matmul(&out_xyz)?;
            let c1 = per_centre.cols;
            for r in 0..u {
                per_centre
                    .row_mut(r)
                    .iter_mut()
                    .zip(&sc.first_bias)
                    .for_each(|(a, b)| *a -= b);
            }
            // Distinct members of each group, in order, and the segment boundaries.
            let mut seg = Vec::with_capacity(u + 1);
            let mut members: Vec<u32> = Vec::with_capacity(u * sc.nsample);
            seg.push(0);
            for g in sa.groups[s].chunks_exact(sc.nsample) {
                let start = members.len();
                for &m in g {
                    if !members[start..].contains(&m) {
                        members.push(m);
                    }
                }
                seg.push(members.len());
            }
            let mut h = Mat::zeros(members.len(), c1);
            for r in 0..u {
                let pc = per_centre.row(r);
                for (p, &mem) in members.iter().enumerate().take(seg[r + 1]).skip(seg[r]) {
                    let src = per_point.row(mem as usize);
                    for ((o, a), b) in h.row_mut(p).iter_mut().zip(src).zip(pc) {
                        *o = (a - b).max(0.0);
                    }
                }
            }
            let h = chain(&sc.rest, &h)?;
            let c = h.cols;
            let mut pooled = Mat::from_vec(u, c, vec![f32::NEG_INFINITY; u * c]);
            for r in 0..u {
                let out = pooled.row_mut(r);
                for p in seg[r]..seg[r + 1] {
                    for (o, &v) in out.iter_mut().zip(h.row(p)) {
                        *o = o.max(v);
                    }
                }
            }
            Ok(pooled)
        };
        let (a, b) = rayon::join(|| scale(0), || scale(1));
        Ok(Mat::hcat(&[&a?, &b?]))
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
    fn forward(&self, geom: &Geometry, j: usize, known: &Mat, skip: Option<&Mat>) -> Result<Mat> {
        let fp = &geom.fp[j];
        let u = fp.idx.len() / 3;
        let c = known.cols;
        let mut interp = Mat::zeros(u, c);
        for r in 0..u {
            let (i, w) = (&fp.idx[r * 3..r * 3 + 3], &fp.w[r * 3..r * 3 + 3]);
            let (a, b, d) = (
                known.row(i[0] as usize),
                known.row(i[1] as usize),
                known.row(i[2] as usize),
            );
            for (ch, o) in interp.row_mut(r).iter_mut().enumerate() {
                *o = w[0] * a[ch] + w[1] * b[ch] + w[2] * d[ch];
            }
        }
        let x = match skip {
            Some(s) => Mat::hcat(&[&interp, s]),
            None => interp,
        };
        self.mlp.forward(&x)
    }
}

/// Intermediate outputs of a backbone pass, per slot of their level.
pub struct PnHeadOutput {
    /// `l0_points` per point, `(N, 128)`.
    pub l0: Mat,
    /// Raw SA outputs (before linear1..3) and fp3/fp2 outputs, when requested.
    pub internals: Option<PnInternals>,
}

pub struct PnInternals {
    pub sa: [Mat; 3],
    pub fp3: Mat,
    pub fp2: Mat,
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
        let sa1 = SetAbstraction::load(
            p,
            &format!("{prefix}.sa1"),
            in_channels,
            [&[16, 16, 32], &[16, 16, 32]],
            [4, 8],
        )?;
        let sa2 = SetAbstraction::load(
            p,
            &format!("{prefix}.sa2"),
            35,
            [&[32, 32], &[32, 64]],
            [8, 16],
        )?;
        let sa3 = SetAbstraction::load(
            p,
            &format!("{prefix}.sa3"),
            67,
            [&[64, 64], &[64, 64]],
            [16, 32],
        )?;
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
    pub fn forward(
        &self,
        geom: &Geometry,
        feat: &Mat,
        keep_internals: bool,
    ) -> Result<PnHeadOutput> {
        let sa1 = self.sa[0].forward(geom, 0, feat)?;
        let l1 = self.linear[0].forward(&sa1)?;
        let sa2 = self.sa[1].forward(geom, 1, &l1)?;
        let l2 = self.linear[1].forward(&sa2)?;
        let sa3 = self.sa[2].forward(geom, 2, &l2)?;
        let l3 = self.linear[2].forward(&sa3)?;
        let fp3 = self.fp3.forward(geom, 0, &l3, Some(&l2))?;
        let fp2 = self.fp2.forward(geom, 1, &fp3, Some(&l1))?;
        let l0 = self.fp1.forward(geom, 2, &fp2, None)?;
        let internals = keep_internals.then_some(PnInternals {
            sa: [sa1, sa2, sa3],
            fp3,
            fp2,
        });
        Ok(PnHeadOutput { l0, internals })
    }
}

/// `cat(f, max over points of f)` per point: `(N, C)` → `(N, 2C)`.
pub fn with_global_max(f: &Mat) -> Mat {
    let g = f.col_max();
    let mut out = Mat::zeros(f.rows, 2 * f.cols);
    for r in 0..f.rows {
        let o = out.row_mut(r);
        o[..f.cols].copy_from_slice(f.row(r));
        o[f.cols..].copy_from_slice(&g);
    }
    out
}
