//! A 1×1 convolution / linear layer on row-major `(points, channels)` matrices, with an
//! inference-mode BatchNorm folded into its weight and bias, computed by the `gemm` crate (the
//! kernel candle's CPU matmul calls) into the layer's own output buffer.
//!
//! Folding `γ (Wx − μ)/√(σ² + ε) + β` into `W' = sW`, `b' = β − μs` with `s = γ/√(σ²+ε)`
//! (computed in f64) changes results by float rounding only (~1e-7 relative), far inside the
//! parity tolerance, and saves a pass over every activation.

use std::sync::atomic::{AtomicU64, Ordering};

use rayon::prelude::*;

use super::error::{ModelError, Result};
use super::params::{Params, BN_EPS};

/// Multiply-adds done by [`Dense`] products since the process started (every thread). The
/// benchmark reads it around a frame to state the frame's arithmetic; one relaxed add per
/// product call, a few hundred per frame.
static MACS: AtomicU64 = AtomicU64::new(0);

/// The multiply-adds of every [`Dense`] product so far (see [`MACS`]).
pub fn macs_done() -> u64 {
    MACS.load(Ordering::Relaxed)
}

/// The most rows per task of a large product. The split depends on the shapes only, never on
/// the number of threads, so a frame computes the same bytes on any pool; each task is one
/// single-threaded gemm, and idle threads steal tasks, so a core taken by another process
/// slows a product down to no worse than one thread's speed.
pub const CHUNK_ROWS: usize = 512;

/// Products below this many multiply-adds run as one task (splitting costs a repack of the
/// weight per task, ~cin·cout, and a wake-up).
const PARALLEL_MACS: usize = 1 << 21;

/// Multiply-adds per task of a split product: large enough that the weight's repack (cin·cout
/// copies) is a few percent of the task.
const TASK_MACS: usize = 1 << 23;

/// Rows per task of a `(rows, k)·(k, c)` product: `TASK_MACS` worth, a multiple of 16 (the
/// gemm kernel's row block), between 32 and [`CHUNK_ROWS`].
fn task_rows(k: usize, c: usize) -> usize {
    (TASK_MACS / (k * c).max(1)).clamp(32, CHUNK_ROWS) / 16 * 16
}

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
    /// `Wᵀ` `(cin, cout)` row-major: gemm's right-hand side and the small-K kernel's rows.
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
        if w.len() != cout * cin || b.len() != cout {
            return Err(ModelError::BadInput(format!(
                "a ({cout}, {cin}) layer got {} weights and {} biases",
                w.len(),
                b.len()
            )));
        }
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
        self.product(x, false)
    }

    /// `x Wᵀ`, plus `b` when `with_bias` (the output starts as the bias rows and gemm adds
    /// the product to it, so the bias costs no extra pass).
    fn product(&self, x: &Mat, with_bias: bool) -> Result<Mat> {
        if x.cols != self.cin || x.data.len() != x.rows * x.cols {
            return Err(ModelError::BadInput(format!(
                "a ({}, {}) layer got a {}x{} input of {} values",
                self.cout,
                self.cin,
                x.rows,
                x.cols,
                x.data.len()
            )));
        }
        let (rows, k, c) = (x.rows, self.cin, self.cout);
        let mut y = if with_bias && self.has_bias {
            self.b.repeat(rows)
        } else {
            vec![0.0; rows * c]
        };
        if rows == 0 || c == 0 {
            return Ok(Mat::from_vec(rows, c, y));
        }
        MACS.fetch_add((rows * k * c) as u64, Ordering::Relaxed);
        let kernel = |xc: &[f32], yc: &mut [f32]| {
            if k <= SMALL_K {
                small_k_accumulate(xc, &self.w_t, yc, k, c)
            } else {
                gemm_accumulate(xc, &self.w_t, yc, k, c)
            }
        };
        let per_task = task_rows(k, c);
        if rows * k * c >= PARALLEL_MACS && rows > per_task {
            y.par_chunks_mut(per_task * c)
                .zip(x.data.par_chunks(per_task * k))
                .for_each(|(yc, xc)| kernel(xc, yc));
        } else {
            kernel(&x.data, &mut y);
        }
        Ok(Mat::from_vec(rows, c, y))
    }

    /// `act(x Wᵀ + b)` for `x` of shape `(rows, cin)`.
    pub fn forward(&self, x: &Mat) -> Result<Mat> {
        let y = self.product(x, true)?;
        Ok(self.activate(y))
    }

    /// The activation in place (the bias is already in).
    fn activate(&self, mut y: Mat) -> Mat {
        activate_in_place(self.act, &mut y.data);
        y
    }
}

/// `act` on every value. One tight loop per activation (a `match` per element defeats
/// vectorisation), also compiled for AVX2 and picked at run time (`multiversion`; the same
/// bits: no multiply-add is fused).
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
fn activate_in_place(act: Act, y: &mut [f32]) {
    match act {
        Act::Identity => {}
        Act::Relu => y.iter_mut().for_each(|v| *v = v.max(0.0)),
        Act::Leaky(slope) => {
            let s = slope as f32;
            y.iter_mut()
                .for_each(|v| *v = if *v >= 0.0 { *v } else { *v * s });
        }
    }
}

/// `y += x · w_t` as a plain loop over the `k ≤ SMALL_K` inputs, vectorised over `c` (also
/// compiled for AVX2, picked at run time; each output still adds its products in `i` order,
/// unfused, so both versions give the same bits).
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
fn small_k_accumulate(x: &[f32], w_t: &[f32], y: &mut [f32], k: usize, c: usize) {
    for (xr, out) in x.chunks_exact(k).zip(y.chunks_exact_mut(c)) {
        for (i, &xi) in xr.iter().enumerate() {
            out.iter_mut()
                .zip(&w_t[i * c..(i + 1) * c])
                .for_each(|(o, &w)| *o += xi * w);
        }
    }
}

/// `y += x · w_t` for row-major `x (m, k)`, `w_t (k, c)`, `y (m, c)`, one thread.
fn gemm_accumulate(x: &[f32], w_t: &[f32], y: &mut [f32], k: usize, c: usize) {
    let m = x.len() / k;
    assert!(x.len() == m * k && y.len() == m * c && w_t.len() == k * c);
    // SAFETY: the three buffers hold exactly (m, k), (k, c) and (m, c) row-major elements
    // (checked above), `y` is borrowed mutably and does not alias the others, and gemm reads
    // and writes only inside those shapes with the strides given.
    unsafe {
        gemm::gemm(
            m,
            c,
            k,
            y.as_mut_ptr(),
            1,
            c as isize,
            true,
            x.as_ptr(),
            1,
            k as isize,
            w_t.as_ptr(),
            1,
            c as isize,
            1.0f32,
            1.0f32,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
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
        y = l.forward(&y)?;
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
}
