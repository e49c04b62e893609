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
    /// `Wᵀ` `(cin, cout)` row-major, for the small-K kernel.
    w_t: Vec<f32>,
}

/// Products with at most this many input channels run in a plain loop: gemm is inefficient
/// for tiny inner dimensions (the WeightNets' 3→8→8→256, the xyz blocks of split layers).
const SMALL_K: usize = 16;

impl Dense {
    pub fn from_parts(
        w: Vec<f32>,
        b: Option<Vec<f32>>,
        cout: usize,
        cin: usize,
        act: Act,
    ) -> Result<Self> {
        let has_bias = b.is_some();
        let b = b.unwrap_or_else(|| vec![0.0; cout]);
        let wt = Tensor::from_slice(&w, (cout, cin), &Device::Cpu)?
            .t()?
            .contiguous()?;
        let w_t = (0..cin)
            .flat_map(|i| (0..cout).map(move |o| (o, i)))
            .map(|(o, i)| w[o * cin + i])
            .collect();
        Ok(Self {
            w,
            b,
            has_bias,
            cin,
            cout,
            act,
            wt,
            w_t,
        })
    }

    /// A `Conv2d(cin, cout, 1, bias=False)` at `conv_key` followed by `BatchNorm` at
    /// `bn_prefix` (eval mode) and `act`.
    pub fn conv_bn(
        p: &Params,
        conv_key: &str,
        bn_prefix: &str,
        cout: usize,
        cin: usize,
        act: Act,
    ) -> Result<Self> {
        Self::conv_bn_partial(p, conv_key, bn_prefix, cout, cin, cin, act)
    }

    /// [`Dense::conv_bn`] where only the first `normalised` input columns pass through the
    /// BatchNorm: `BN(W[:, ..k]·x[..k]) + W[:, k..]·x[k..]`, the rest added after it (the
    /// `after-norm` temporal feature of the flow head).
    pub fn conv_bn_partial(
        p: &Params,
        conv_key: &str,
        bn_prefix: &str,
        cout: usize,
        cin: usize,
        normalised: usize,
        act: Act,
    ) -> Result<Self> {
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
                let k = if i < normalised { s } else { 1.0 };
                wf[o * cin + i] = (w[o * cin + i] as f64 * k) as f32;
            }
            bf[o] = (beta[o] as f64 - mean[o] as f64 * s) as f32;
        }
        Self::from_parts(wf, Some(bf), cout, cin, act)
    }

    /// A `Conv2d(cin, cout, 1)` with or without bias at `prefix.{weight,bias}`.
    pub fn conv(
        p: &Params,
        prefix: &str,
        cout: usize,
        cin: usize,
        bias: bool,
        act: Act,
    ) -> Result<Self> {
        let w = p.vec(&format!("{prefix}.weight"), &[cout, cin, 1, 1])?;
        let b = if bias {
            Some(p.vec(&format!("{prefix}.bias"), &[cout])?)
        } else {
            None
        };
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
    pub fn matmul(&self, x: &Mat) -> Result<Mat> {
        self.matmul_impl(x, None)
    }

    /// [`matmul`](Self::matmul) consuming `x`, whose buffer then moves into candle unchanged.
    pub fn matmul_owned(&self, x: Mat) -> Result<Mat> {
        let rows = x.rows;
        let shell = Mat {
            rows,
            cols: x.cols,
            data: Vec::new(),
        };
        self.matmul_impl(&shell, Some(x.data))
    }

    fn matmul_impl(&self, x: &Mat, owned: Option<Vec<f32>>) -> Result<Mat> {
        debug_assert_eq!(x.cols, self.cin);
        if x.rows == 0 {
            return Ok(Mat::zeros(0, self.cout));
        }
        if self.cin <= SMALL_K {
            let data = owned.as_deref().unwrap_or(&x.data);
            let (k, c) = (self.cin, self.cout);
            let mut y = Mat::zeros(x.rows, c);
            for r in 0..x.rows {
                let xr = &data[r * k..(r + 1) * k];
                let out = &mut y.data[r * c..(r + 1) * c];
                for (i, &xi) in xr.iter().enumerate() {
                    out.iter_mut()
                        .zip(&self.w_t[i * c..(i + 1) * c])
                        .for_each(|(o, &w)| *o += xi * w);
                }
            }
            return Ok(y);
        }
        let t = match owned {
            Some(v) => Tensor::from_vec(v, (x.rows, x.cols), &Device::Cpu)?,
            None => Tensor::from_slice(&x.data, (x.rows, x.cols), &Device::Cpu)?,
        };
        let y = t.matmul(&self.wt)?.flatten_all()?.to_vec1::<f32>()?;
        Ok(Mat {
            rows: x.rows,
            cols: self.cout,
            data: y,
        })
    }

    /// `act(x Wᵀ + b)` for `x` of shape `(rows, cin)`.
    pub fn forward(&self, x: &Mat) -> Result<Mat> {
        let y = self.matmul(x)?;
        Ok(self.finish(y))
    }

    /// [`forward`](Self::forward) consuming `x`.
    pub fn forward_owned(&self, x: Mat) -> Result<Mat> {
        let y = self.matmul_owned(x)?;
        Ok(self.finish(y))
    }

    /// Bias and activation in place.
    fn finish(&self, mut y: Mat) -> Mat {
        let b = &self.b;
        let c = self.cout;
        // One tight loop per activation (a `match` per element defeats vectorisation).
        match (self.has_bias, self.act) {
            (false, Act::Identity) => {}
            (_, Act::Identity) => {
                for row in y.data.chunks_exact_mut(c) {
                    row.iter_mut().zip(b).for_each(|(v, &bb)| *v += bb);
                }
            }
            (_, Act::Relu) => {
                for row in y.data.chunks_exact_mut(c) {
                    row.iter_mut()
                        .zip(b)
                        .for_each(|(v, &bb)| *v = (*v + bb).max(0.0));
                }
            }
            (_, Act::Leaky(slope)) => {
                let s = slope as f32;
                for row in y.data.chunks_exact_mut(c) {
                    row.iter_mut().zip(b).for_each(|(v, &bb)| {
                        let x = *v + bb;
                        *v = if x >= 0.0 { x } else { x * s };
                    });
                }
            }
        }
        y
    }
}

impl Act {
    #[inline]
    pub fn apply(self, v: f32) -> f32 {
        match self {
            Act::Identity => v,
            Act::Relu => v.max(0.0),
            Act::Leaky(s) => {
                if v >= 0.0 {
                    v
                } else {
                    v * s as f32
                }
            }
        }
    }
}

/// Run a chain of layers.
pub fn chain(layers: &[Dense], x: &Mat) -> Result<Mat> {
    let mut it = layers.iter();
    let Some(first) = it.next() else {
        return Ok(x.clone());
    };
    let mut y = first.forward(x)?;
    for l in it {
        y = l.forward_owned(y)?;
    }
    Ok(y)
}

/// [`chain`] consuming its input.
pub fn chain_owned(layers: &[Dense], x: Mat) -> Result<Mat> {
    let mut y = x;
    for l in layers {
        y = l.forward_owned(y)?;
    }
    Ok(y)
}

/// A row-major `(rows, cols)` f32 matrix: one row per point (or per point pair).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mat {
    pub rows: usize,
    pub cols: usize,
    pub data: Vec<f32>,
}

impl Mat {
    pub fn zeros(rows: usize, cols: usize) -> Self {
        Self {
            rows,
            cols,
            data: vec![0.0; rows * cols],
        }
    }

    pub fn from_vec(rows: usize, cols: usize, data: Vec<f32>) -> Self {
        debug_assert_eq!(data.len(), rows * cols);
        Self { rows, cols, data }
    }

    #[inline]
    pub fn row(&self, r: usize) -> &[f32] {
        &self.data[r * self.cols..(r + 1) * self.cols]
    }

    #[inline]
    pub fn row_mut(&mut self, r: usize) -> &mut [f32] {
        &mut self.data[r * self.cols..(r + 1) * self.cols]
    }

    /// Rows `idx` of `self`.
    pub fn gather(&self, idx: impl IntoIterator<Item = usize>) -> Mat {
        let mut data = Vec::new();
        let mut rows = 0;
        for i in idx {
            data.extend_from_slice(self.row(i));
            rows += 1;
        }
        Mat {
            rows,
            cols: self.cols,
            data,
        }
    }

    /// `[a | b | …]` column-wise (every part has the same rows).
    pub fn hcat(parts: &[&Mat]) -> Mat {
        let rows = parts.first().map_or(0, |p| p.rows);
        let cols = parts.iter().map(|p| p.cols).sum();
        let mut data = Vec::with_capacity(rows * cols);
        for r in 0..rows {
            for p in parts {
                data.extend_from_slice(p.row(r));
            }
        }
        Mat { rows, cols, data }
    }

    /// Column-wise max over all rows (−inf for no rows).
    pub fn col_max(&self) -> Vec<f32> {
        let mut m = vec![f32::NEG_INFINITY; self.cols];
        for r in 0..self.rows {
            for (a, &b) in m.iter_mut().zip(self.row(r)) {
                *a = a.max(b);
            }
        }
        m
    }

    /// As a candle tensor `(rows, cols)`.
    pub fn to_tensor(&self) -> Result<Tensor> {
        Ok(Tensor::from_slice(
            &self.data,
            (self.rows, self.cols),
            &Device::Cpu,
        )?)
    }
}
