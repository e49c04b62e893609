//! A 1×1 convolution / linear layer on row-major `(points, channels)` matrices, with an
//! inference-mode BatchNorm folded into its weight and bias.
//!
//! Folding `γ (Wx − μ)/√(σ² + ε) + β` into `W' = sW`, `b' = β − μs` with `s = γ/√(σ²+ε)`
//! (computed in f64) changes results by float rounding only (~1e-7 relative), far inside the
//! parity tolerance, and saves a pass over every activation.

use candle_core::{Device, Tensor};

use super::error::Result;
use super::params::{Params, BN_EPS};

/// The activation after a layer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Act {
    Identity,
    Relu,
    /// LeakyReLU with the given negative slope (0.1 in the cost volume).
    Leaky(f64),
}

/// `y = act(x Wᵀ + b)`.
pub struct Dense {
    /// `(cout, cin)` row-major, BN folded.
    pub w: Vec<f32>,
    /// `(cout)`, BN folded; zeros when the layer has no bias and no BN.
    pub b: Vec<f32>,
    pub has_bias: bool,
    pub cin: usize,
    pub cout: usize,
    pub act: Act,
    wt: Tensor,
    bt: Tensor,
}

impl Dense {
    pub fn from_parts(w: Vec<f32>, b: Option<Vec<f32>>, cout: usize, cin: usize, act: Act) -> Result<Self> {
        let has_bias = b.is_some();
        let b = b.unwrap_or_else(|| vec![0.0; cout]);
        let wt = Tensor::from_slice(&w, (cout, cin), &Device::Cpu)?.t()?.contiguous()?;
        let bt = Tensor::from_slice(&b, (1, cout), &Device::Cpu)?;
        Ok(Self { w, b, has_bias, cin, cout, act, wt, bt })
    }

    /// A `Conv2d(cin, cout, 1, bias=False)` at `conv_key` followed by `BatchNorm` at
    /// `bn_prefix` (eval mode) and `act`.
    pub fn conv_bn(p: &Params, conv_key: &str, bn_prefix: &str, cout: usize, cin: usize, act: Act) -> Result<Self> {
        let w = p.vec(conv_key, &[cout, cin, 1, 1])?;
        let gamma = p.vec(&format!("{bn_prefix}.weight"), &[cout])?;
        let beta = p.vec(&format!("{bn_prefix}.bias"), &[cout])?;
        let mean = p.vec(&format!("{bn_prefix}.running_mean"), &[cout])?;
        let var = p.vec(&format!("{bn_prefix}.running_var"), &[cout])?;
        let mut wf = vec![0f32; cout * cin];
        let mut bf = vec![0f32; cout];
        for o in 0..cout {
            let s = gamma[o] as f64 / (var[o] as f64 + BN_EPS).sqrt();
            for i in 0..cin {
                wf[o * cin + i] = (w[o * cin + i] as f64 * s) as f32;
            }
            bf[o] = (beta[o] as f64 - mean[o] as f64 * s) as f32;
        }
        Self::from_parts(wf, Some(bf), cout, cin, act)
    }

    /// A `Conv2d(cin, cout, 1)` with or without bias at `prefix.{weight,bias}`.
    pub fn conv(p: &Params, prefix: &str, cout: usize, cin: usize, bias: bool, act: Act) -> Result<Self> {
        let w = p.vec(&format!("{prefix}.weight"), &[cout, cin, 1, 1])?;
        let b = if bias { Some(p.vec(&format!("{prefix}.bias"), &[cout])?) } else { None };
        Self::from_parts(w, b, cout, cin, act)
    }

    /// An `nn.Linear(cin, cout)` at `prefix.{weight,bias}`.
    pub fn linear(p: &Params, prefix: &str, cout: usize, cin: usize, act: Act) -> Result<Self> {
        let w = p.vec(&format!("{prefix}.weight"), &[cout, cin])?;
        let b = p.vec(&format!("{prefix}.bias"), &[cout])?;
        Self::from_parts(w, Some(b), cout, cin, act)
    }

    /// The input columns `c0..c1` of this layer as a layer of its own, without bias or
    /// activation: the building block of the split first layers (`W[x;y] = W_x x + W_y y`).
    pub fn columns(&self, c0: usize, c1: usize) -> Result<Dense> {
        let w: Vec<f32> = (0..self.cout)
            .flat_map(|o| self.w[o * self.cin + c0..o * self.cin + c1].iter().copied())
            .collect();
        Dense::from_parts(w, None, self.cout, c1 - c0, Act::Identity)
    }

    /// `x Wᵀ` only (no bias, no activation).
    pub fn matmul(&self, x: &Tensor) -> Result<Tensor> {
        Ok(x.matmul(&self.wt)?)
    }

    /// The bias as a `(1, cout)` tensor.
    pub fn bias(&self) -> &Tensor {
        &self.bt
    }

    /// `act(x Wᵀ + b)` for `x` of shape `(rows, cin)`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut y = x.matmul(&self.wt)?;
        if self.has_bias {
            y = y.broadcast_add(&self.bt)?;
        }
        apply_act(&y, self.act)
    }
}

pub fn apply_act(y: &Tensor, act: Act) -> Result<Tensor> {
    Ok(match act {
        Act::Identity => y.clone(),
        Act::Relu => y.relu()?,
        Act::Leaky(slope) => y.maximum(&y.affine(slope, 0.0)?)?,
    })
}

/// Run a chain of layers.
pub fn chain(layers: &[Dense], x: &Tensor) -> Result<Tensor> {
    let mut y = x.clone();
    for l in layers {
        y = l.forward(&y)?;
    }
    Ok(y)
}
