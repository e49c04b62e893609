//! Differentiable building blocks on candle's autograd with PyTorch's backward rules where
//! candle's own differ.
//!
//! * [`relu`] / [`leaky_relu`]: PyTorch passes no gradient at exactly 0 (`x > 0`), candle's
//!   `relu` does (`x >= 0`).
//! * [`sigmoid`]: `1/(1+exp(−x))` composed from candle ops gives `0·∞ = NaN` in the backward
//!   for saturated inputs; PyTorch's `sigmoid_backward` is `g·(1 − s)·s`.
//! * [`bce`]: PyTorch's `binary_cross_entropy` (each log clamped at −100, backward
//!   `g·(x − y)/max(x(1 − x), 1e-12)`), which stays finite at scores of exactly 0 or 1.
//! * [`max_first`]: max-pooling whose gradient goes to the FIRST maximal element, as PyTorch's
//!   `max_pool2d` and `max(dim)` do; candle's `max` backward gives it to every tied element,
//!   and ties are the rule here (ball-query padding repeats the first neighbour).
//!
//! Selections (argmax positions, masks) are computed from detached values: they are index
//! computations, exactly as in the original.
//!
//! Fused nodes ([`linear_bias_leaky_relu`], [`linear_bn_relu`], [`linear_block`],
//! [`batch_norm_weighted_relu`], [`bias_leaky_relu`], [`gather_sum`], …) compute a layer that
//! would otherwise be several candle nodes, with the same bits forward and backward (unit
//! tests compare them with the compositions bit for bit): candle's backward gives every
//! tensor in the graph a zero-filled gradient buffer and adds the incoming gradient into it,
//! so each intermediate tensor kept out of the graph saves that pass.
//!
//! Threads: [`matmul`] and the large element loops take a second thread where the step has
//! one ([`configure_training_threads`], [`step_threads`]), always split so that no value
//! depends on it (row blocks for row-wise work, column halves for sums over rows).

use std::mem::MaybeUninit;
use std::ops::Range;

use candle_core::{CpuStorage, CustomOp1, DType, Layout, Result, Shape, Tensor};

fn f32_slice<'a>(s: &'a CpuStorage, l: &Layout, op: &str) -> Result<&'a [f32]> {
    let v = match s {
        CpuStorage::F32(v) => v,
        _ => candle_core::bail!("{op}: expects f32"),
    };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&v[a..b]),
        None => candle_core::bail!("{op}: expects a contiguous input"),
    }
}

/// Elementwise `x > 0 ? x : slope·x` with PyTorch's backward (`x > 0 ? g : slope·g`).
struct Leaky(f32);

impl CustomOp1 for Leaky {
    fn name(&self) -> &'static str {
        "leaky-relu-torch"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = f32_slice(s, l, self.name())?;
        let k = self.0;
        let y: Vec<f32> = if k == 0.0 {
            x.iter().map(|&v| if v > 0.0 { v } else { 0.0 }).collect()
        } else {
            x.iter().map(|&v| if v > 0.0 { v } else { v * k }).collect()
        };
        Ok((CpuStorage::F32(y), l.shape().clone()))
    }
    fn bwd(&self, arg: &Tensor, _res: &Tensor, g: &Tensor) -> Result<Option<Tensor>> {
        let k = self.0;
        // `g · (x > 0 ? 1 : k)` in one pass over both, as candle's `g.mul(mask)` rounds it.
        let dx: Vec<f32> = with_f32(arg, |x| {
            with_f32(g, |g| {
                x.iter()
                    .zip(g)
                    .map(|(&v, &g)| if v > 0.0 { g * 1.0 } else { g * k })
                    .collect()
            })
        })??;
        Ok(Some(Tensor::from_vec(dx, arg.shape(), arg.device())?))
    }
}

/// ReLU with PyTorch's gradient rule.
pub fn relu(x: &Tensor) -> Result<Tensor> {
    x.contiguous()?.apply_op1(Leaky(0.0))
}

/// LeakyReLU(slope) with PyTorch's gradient rule.
pub fn leaky_relu(x: &Tensor, slope: f32) -> Result<Tensor> {
    x.contiguous()?.apply_op1(Leaky(slope))
}

struct Sigmoid;

impl CustomOp1 for Sigmoid {
    fn name(&self) -> &'static str {
        "sigmoid-torch"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = f32_slice(s, l, self.name())?;
        let y: Vec<f32> = x.iter().map(|&v| 1.0 / (1.0 + (-v).exp())).collect();
        Ok((CpuStorage::F32(y), l.shape().clone()))
    }
    fn bwd(&self, _arg: &Tensor, res: &Tensor, g: &Tensor) -> Result<Option<Tensor>> {
        // torch: grad * (1 - y) * y
        let one_minus = res.affine(-1.0, 1.0)?;
        Ok(Some(g.mul(&one_minus)?.mul(res)?))
    }
}

/// The logistic sigmoid with PyTorch's backward.
pub fn sigmoid(x: &Tensor) -> Result<Tensor> {
    x.contiguous()?.apply_op1(Sigmoid)
}

/// Per-element binary cross-entropy against fixed targets.
struct Bce {
    target: Vec<f32>,
}

impl CustomOp1 for Bce {
    fn name(&self) -> &'static str {
        "bce-torch"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = f32_slice(s, l, self.name())?;
        if x.len() != self.target.len() {
            candle_core::bail!("bce: {} scores but {} targets", x.len(), self.target.len());
        }
        // aten: (target - 1) * max(log(1 - input), -100) - target * max(log(input), -100)
        let y = x
            .iter()
            .zip(&self.target)
            .map(|(&p, &t)| (t - 1.0) * (1.0 - p).ln().max(-100.0) - t * p.ln().max(-100.0))
            .collect();
        Ok((CpuStorage::F32(y), l.shape().clone()))
    }
    fn bwd(&self, arg: &Tensor, _res: &Tensor, g: &Tensor) -> Result<Option<Tensor>> {
        let x = arg.flatten_all()?.to_vec1::<f32>()?;
        let g = g.flatten_all()?.to_vec1::<f32>()?;
        let d: Vec<f32> = x
            .iter()
            .zip(&self.target)
            .zip(&g)
            .map(|((&p, &t), &gg)| gg * (p - t) / ((1.0 - p) * p).max(1e-12))
            .collect();
        Ok(Some(Tensor::from_vec(d, arg.shape(), arg.device())?))
    }
}

/// `F.binary_cross_entropy(x, target)` with mean reduction, as PyTorch computes it (NaN for
/// an empty input, as the mean of nothing).
pub fn bce_mean(x: &Tensor, target: &[f32]) -> Result<Tensor> {
    let l = x.contiguous()?.apply_op1(Bce {
        target: target.to_vec(),
    })?;
    if target.is_empty() {
        return Tensor::new(f32::NAN, x.device());
    }
    l.mean_all()
}

/// Max over groups of `size` consecutive rows of `x` `(groups·size, C)` → `(groups, C)`, the
/// gradient going to the first maximal row of each group and channel (PyTorch's rule).
pub fn max_first(x: &Tensor, size: usize) -> Result<Tensor> {
    let (rows, c) = x.dims2()?;
    if size == 0 || rows % size != 0 {
        candle_core::bail!("max_first: {rows} rows are not groups of {size}");
    }
    let groups = rows / size;
    let v = x
        .detach()
        .to_dtype(DType::F32)?
        .flatten_all()?
        .to_vec1::<f32>()?;
    let mut idx = vec![0u32; groups * c];
    for g in 0..groups {
        for ch in 0..c {
            let mut best = g * size;
            let mut bv = v[best * c + ch];
            for r in g * size + 1..(g + 1) * size {
                let val = v[r * c + ch];
                // max_pool2d: (val > maxval) || isnan(val)
                if val > bv || val.is_nan() {
                    bv = val;
                    best = r;
                    if val.is_nan() {
                        break;
                    }
                }
            }
            idx[g * c + ch] = best as u32;
        }
    }
    let idx = Tensor::from_vec(idx, (groups, c), x.device())?;
    x.contiguous()?.gather(&idx, 0)
}

/// Max over the rows listed in `rows` (a set of points), `(1, C)`, first-maximum gradient.
pub fn max_rows(x: &Tensor, rows: &[usize]) -> Result<Tensor> {
    let idx = index_tensor(rows, x.device())?;
    max_first(&x.index_select(&idx, 0)?, rows.len())
}

/// A `u32` index tensor.
pub fn index_tensor(idx: &[usize], dev: &candle_core::Device) -> Result<Tensor> {
    Tensor::from_vec(
        idx.iter().map(|&i| i as u32).collect::<Vec<u32>>(),
        idx.len(),
        dev,
    )
}

/// A tensor's values as a flat f32 vector (detached).
pub fn values(t: &Tensor) -> Result<Vec<f32>> {
    t.detach()
        .to_dtype(DType::F32)?
        .flatten_all()?
        .to_vec1::<f32>()
}

/// `f` of a tensor's values as a flat f32 slice: borrowed from the storage when the tensor is
/// a contiguous f32 CPU tensor (the rule in a training step), copied by [`values`] otherwise.
/// The values are those [`values`] gives; only the copy (a few MB per large tensor) is saved.
pub fn with_f32<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> Result<R> {
    {
        let (storage, layout) = t.storage_and_layout();
        if let candle_core::Storage::Cpu(CpuStorage::F32(v)) = &*storage {
            if let Some((a, b)) = layout.contiguous_offsets() {
                return Ok(f(&v[a..b]));
            }
        }
    }
    Ok(f(&values(t)?))
}

/// Threads a training step's products may use ([`matmul`]); 1 until [`set_step_threads`].
/// Process-wide because candle's ops carry no context; the second thread is rayon's.
static STEP_THREADS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(1);

/// Sets [`step_threads`] (0 is taken as 1). No result depends on it.
pub fn set_step_threads(n: usize) {
    STEP_THREADS.store(n.max(1), std::sync::atomic::Ordering::Relaxed);
}

/// The threads a training step's products use.
pub fn step_threads() -> usize {
    STEP_THREADS.load(std::sync::atomic::Ordering::Relaxed)
}

/// Makes the calling thread (the one that runs the training steps) worker 0 of a pool of
/// [`step_threads`] threads, so that a step's `rayon::join`s (its two-thread products, loops
/// and backbones) start on a pool worker: the second half goes to the pool's other worker by
/// work stealing. A join from a thread outside any pool instead hands both halves to the global
/// pool and sleeps until they finish, a wake-up per join, a few hundred per step. The thread
/// stays in the pool (rayon's `use_current_thread`; the pool lives as long as the process).
/// Nothing to do on one step thread or on a thread already in a pool. No value depends on it
/// (the joins split the same way).
pub fn join_step_pool() {
    if step_threads() <= 1 || rayon::current_thread_index().is_some() {
        return;
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(step_threads())
        .thread_name(|i| format!("ratrack-train-{i}"))
        .use_current_thread()
        .build();
    // This thread is worker 0 now; the pool must outlive it, so it is never dropped. Without
    // a pool (the OS refused a thread), the joins go to the global pool as before.
    if let Ok(pool) = pool {
        std::mem::forget(pool);
    }
}

/// Sets up a training process's threads; call it before any thread starts (candle reads
/// `CANDLE_NUM_THREADS` when it starts its pool).
///
/// * Candle's own threaded ops (its element-wise maps, on its spinning worker pool) stay on
///   one thread, by `CANDLE_NUM_THREADS=1` unless that is set: a step's tensors are a few
///   hundred to a few thousand rows, where a second thread costs more in synchronisation than
///   it gains (`cargo bench --bench train`).
/// * [`step_threads`] follows the inference network's rule
///   ([`crate::model::network::resolve_threads`]: `RAYON_NUM_THREADS` when set, else the
///   cores other processes leave idle): the step's large products and its two backbones take
///   a second thread only where it has a core.
/// * The calling thread joins the step's pool ([`join_step_pool`]): call this on the thread
///   that will run the steps.
pub fn configure_training_threads() {
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        std::env::set_var("CANDLE_NUM_THREADS", "1");
    }
    set_step_threads(crate::model::network::resolve_threads(0));
    join_step_pool();
}

/// A rank-2 f32 operand as gemm takes it: values from its first element, row and column
/// strides.
#[derive(Clone, Copy)]
struct GemmOperand<'a> {
    v: &'a [f32],
    rs: isize,
    cs: isize,
}

impl<'a> GemmOperand<'a> {
    fn of(s: &'a CpuStorage, l: &Layout, op: &str) -> Result<Self> {
        let v = match s {
            CpuStorage::F32(v) => v,
            _ => candle_core::bail!("{op}: expects f32"),
        };
        match l.stride() {
            [rs, cs] => Ok(Self {
                v: &v[l.start_offset()..],
                rs: *rs as isize,
                cs: *cs as isize,
            }),
            d => candle_core::bail!("{op}: expects a matrix, got strides {d:?}"),
        }
    }
}

/// Products of at least this many multiply-adds are split in two row blocks on two threads.
const SPLIT_MIN_MACS: usize = 1 << 22;

/// A layer's two backward products (the input's and the weight's gradient) run on two threads
/// from this many multiply-adds each.
const PAIR_MIN_MACS: usize = 1 << 18;

/// `dst (m, n) = a (m, k) · b (k, n)`, one thread, `dst` row-major; every value of `dst` is
/// written and none read (gemm's `read_dst` false), so it need not be initialised.
fn gemm_into(
    a: &GemmOperand,
    b: &GemmOperand,
    m: usize,
    n: usize,
    k: usize,
    dst: &mut [MaybeUninit<f32>],
) {
    assert!(dst.len() == m * n);
    // SAFETY: the operands hold (m−1)·rs + (k−1)·cs + 1 (`a`) and (k−1)·rs + (n−1)·cs + 1
    // (`b`) values from their first, as the layouts of tensors of these shapes in these
    // storages do (a row block of `a` starts at its first row's element); `dst` holds m·n
    // values with strides (n, 1).
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr().cast::<f32>(),
            1,
            n as isize,
            false,
            a.v.as_ptr(),
            a.cs,
            a.rs,
            b.v.as_ptr(),
            b.cs,
            b.rs,
            0f32,
            1f32,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// `a (m, k) · b (k, n)` row-major: [`MatMul`]'s product (and the fused layers').
fn product(a: &GemmOperand, b: &GemmOperand, m: usize, n: usize, k: usize) -> Vec<f32> {
    if k == 0 {
        return vec![0f32; m * n];
    }
    // Not zero-filled first: gemm writes every value (a serial fill was a tenth of a step).
    let mut dst = Vec::with_capacity(m * n);
    let out = &mut dst.spare_capacity_mut()[..m * n];
    if m * n > 0 {
        // A large product runs as two row blocks, one per thread, where the step has two
        // (candle's own split synchronises per block and loses on two cores). The split is at
        // a multiple of the kernel's 16-row tile, so every row block is a tile of the whole
        // product as well: the same arithmetic per element, the same bits.
        let h = (m / 2) & !15;
        if step_threads() > 1 && m * n * k >= SPLIT_MIN_MACS && h > 0 {
            let (d1, d2) = out.split_at_mut(h * n);
            let a2 = GemmOperand {
                v: &a.v[h * a.rs as usize..],
                ..*a
            };
            rayon::join(
                || gemm_into(a, b, h, n, k, d1),
                || gemm_into(&a2, b, m - h, n, k, d2),
            );
        } else {
            gemm_into(a, b, m, n, k, out);
        }
    }
    // SAFETY: gemm wrote all m·n values (k > 0).
    unsafe { dst.set_len(m * n) };
    dst
}

/// `a (m, k) · b (k, n)` for f32 matrices: the gemm call candle's `Tensor::matmul` makes for
/// rank-2 operands on one thread (same strides, α, β: the same bits), a large product split
/// in two row blocks where the step has two threads ([`step_threads`]). Candle instead threads
/// its products over `RAYON_NUM_THREADS` with gemm's own split, which synchronises per block
/// and made a training step slower on two cores than on one (`cargo bench --bench train`,
/// stage 2: 156–174 ms on one thread, 174–208 ms on two). The backward is candle's (`g·bᵀ`,
/// `aᵀ·g`, through this op), except that an operand without a gradient (the input cloud's
/// coordinates and features) gets none: 0.7 % of a step's backward multiply-adds.
struct MatMul;

impl candle_core::CustomOp2 for MatMul {
    fn name(&self) -> &'static str {
        "matmul"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let ((m, k), (k2, n)) = (dims2_of(l1)?, dims2_of(l2)?);
        if k != k2 {
            candle_core::bail!("matmul: ({m}, {k}) · ({k2}, {n})");
        }
        let a = GemmOperand::of(s1, l1, self.name())?;
        let b = GemmOperand::of(s2, l2, self.name())?;
        let dst = product(&a, &b, m, n, k);
        Ok((CpuStorage::F32(dst), Shape::from((m, n))))
    }
    fn bwd(
        &self,
        a: &Tensor,
        b: &Tensor,
        _res: &Tensor,
        g: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let da = match a.track_op() {
            true => Some(g.apply_op2_no_bwd(&b.t()?, &MatMul)?),
            false => None,
        };
        let db = match b.track_op() {
            true => Some(a.t()?.apply_op2_no_bwd(g, &MatMul)?),
            false => None,
        };
        Ok((da, db))
    }
}

/// `a (m, k) · b (k, n)`, f32, differentiable in both: the same bits as `a.matmul(b)` forward
/// and backward on one thread, on any number of [`step_threads`]: a large product runs as two
/// row blocks split at a multiple of gemm's 16-row tile, so each block is a tile of the whole.
/// An operand without a gradient (data) gets none, where candle's backward computes both.
pub fn matmul(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    a.apply_op2(b, MatMul)
}

/// `x (R, C) + b (C)` broadcast over the rows, with the backward written out: `dx = g`,
/// `db` = the column sums of `g`, added row by row from 0 as candle's broadcast backward
/// adds them (the same bits), but in one pass over `g` instead of candle's generic reduction,
/// which divides two indices per element for a reduction over rows, and without the
/// broadcast node's zero-filled `(R, C)` gradient buffer.
struct BiasAdd;

impl candle_core::CustomOp2 for BiasAdd {
    fn name(&self) -> &'static str {
        "bias-add"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let x = f32_slice(s1, l1, self.name())?;
        let b = f32_slice(s2, l2, self.name())?;
        let (_, c) = dims2_of(l1)?;
        if b.len() != c {
            candle_core::bail!("bias-add: {c} columns, {} biases", b.len());
        }
        Ok((CpuStorage::F32(add_bias_rows(x, b)), l1.shape().clone()))
    }
    fn bwd(
        &self,
        _x: &Tensor,
        b: &Tensor,
        _res: &Tensor,
        g: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let db = with_f32(g, |g| bias_gradient(g, b.elem_count()))?;
        Ok((
            Some(g.clone()),
            Some(Tensor::from_vec(db, b.shape(), b.device())?),
        ))
    }
}

/// Each row of row-major `x (R, b.len())` plus `b`.
fn add_bias_rows(x: &[f32], b: &[f32]) -> Vec<f32> {
    let mut y = Vec::with_capacity(x.len());
    for row in x.chunks_exact(b.len().max(1)) {
        y.extend(row.iter().zip(b).map(|(x, b)| x + b));
    }
    y
}

/// A bias's gradient from the output's `g (R, c)`: the column sums, added row by row from 0
/// (as candle's broadcast backward adds them).
fn bias_gradient(g: &[f32], c: usize) -> Vec<f32> {
    let mut db = vec![0f32; c];
    for row in g.chunks_exact(c.max(1)) {
        db.iter_mut().zip(row).for_each(|(d, g)| *d += g);
    }
    db
}

/// `x (R, C) + b` for a bias `b` of `C` values (any shape with that many), differentiable in
/// both; the same bits as `x.broadcast_add(b)` forward and backward.
pub fn bias_add(x: &Tensor, b: &Tensor) -> Result<Tensor> {
    x.contiguous()?.apply_op2(&b.contiguous()?, BiasAdd)
}

/// `leaky(x (R, C) + b (C))` (`slope` 0: ReLU), the composition [`bias_add`] then
/// [`leaky_relu`] as one node: the backward masks `g` by the output's sign (`y > 0` exactly
/// when `x + b > 0`, NaN included) and sums the masked rows for `db`, the same bits as the two
/// ops, without the intermediate `(R, C)` tensor and its zero-filled gradient buffer.
struct BiasLeaky {
    slope: f32,
}

impl candle_core::CustomOp2 for BiasLeaky {
    fn name(&self) -> &'static str {
        "bias-leaky-relu"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let x = f32_slice(s1, l1, self.name())?;
        let b = f32_slice(s2, l2, self.name())?;
        let (_, c) = dims2_of(l1)?;
        if b.len() != c {
            candle_core::bail!("bias-leaky-relu: {c} columns, {} biases", b.len());
        }
        let k = self.slope;
        let y = rows_written(x.len(), c, |r, out| bias_leaky_rows(&x[r], b, k, out));
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }
    fn bwd(
        &self,
        x: &Tensor,
        b: &Tensor,
        res: &Tensor,
        g: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let c = b.elem_count();
        let k = self.slope;
        let (dx, db) = with_f32(res, |y| with_f32(g, |g| bias_leaky_backward(y, g, k, c)))??;
        Ok((
            Some(Tensor::from_vec(dx, x.shape(), x.device())?),
            Some(Tensor::from_vec(db, b.shape(), b.device())?),
        ))
    }
}

/// `out = leaky(x + b)` row by row (`k` 0: ReLU).
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
fn bias_leaky_rows(x: &[f32], b: &[f32], k: f32, out: &mut [MaybeUninit<f32>]) {
    let c = b.len().max(1);
    assert!(out.len() == x.len() && x.len().is_multiple_of(c));
    for (orow, row) in out.chunks_exact_mut(c).zip(x.chunks_exact(c)) {
        for ((o, x), b) in orow.iter_mut().zip(row).zip(b) {
            let v = x + b;
            o.write(if v > 0.0 {
                v
            } else if k == 0.0 {
                0.0
            } else {
                v * k
            });
        }
    }
}

/// [`BiasLeaky`]'s backward on values: `dx = g·(y > 0 ? 1 : k)` and its column sums (each
/// column added row by row from 0, on any number of threads).
fn bias_leaky_backward(y: &[f32], g: &[f32], k: f32, c: usize) -> (Vec<f32>, Vec<f32>) {
    let dx = rows_written(y.len(), c, |r, out| {
        leaky_masked(&y[r.clone()], &g[r], k, out)
    });
    let db = column_sums(&dx, c);
    (dx, db)
}

/// `out = g·(y > 0 ? 1 : k)` elementwise.
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
fn leaky_masked(y: &[f32], g: &[f32], k: f32, out: &mut [MaybeUninit<f32>]) {
    assert!(out.len() == y.len() && g.len() == y.len());
    for ((o, &v), &g) in out.iter_mut().zip(y).zip(g) {
        o.write(if v > 0.0 { g * 1.0 } else { g * k });
    }
}

/// The column sums of row-major `x (R, c)`, each column added row by row from 0: two column
/// halves on two threads where the step has them (the same order per column, the same bits).
fn column_sums(x: &[f32], c: usize) -> Vec<f32> {
    let c = c.max(1);
    let half = c / 2;
    if step_threads() > 1 && x.len() >= PAR_MIN_VALUES && half > 0 {
        let (a, b) = rayon::join(
            || column_range_sums(x, c, 0, half),
            || column_range_sums(x, c, half, c),
        );
        [a, b].concat()
    } else {
        column_range_sums(x, c, 0, c)
    }
}

#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
fn column_range_sums(x: &[f32], c: usize, c0: usize, c1: usize) -> Vec<f32> {
    let mut s = vec![0f32; c1 - c0];
    for row in x.chunks_exact(c) {
        s.iter_mut().zip(&row[c0..c1]).for_each(|(d, g)| *d += g);
    }
    s
}

/// Element-wise work of at least this many values is split over the step's threads.
const PAR_MIN_VALUES: usize = 1 << 16;

/// A new vector of `n` values (rows of `c`) written by `f(range, out)` over its row blocks
/// (`range` in values, for slicing the inputs alike; `out` the block, not yet written): two
/// blocks on two threads where the step has them and `n` is large, else one. For row-wise
/// kernels, whose values do not depend on the split. The vector is not zero-filled first:
/// that fill was a tenth of a step's time, and a serial one.
///
/// `f` must write every value of its block; the kernels passed here write `out` row by row
/// over exactly as many rows as their inputs, and check that the lengths agree.
fn rows_written(
    n: usize,
    c: usize,
    f: impl Fn(Range<usize>, &mut [MaybeUninit<f32>]) + Sync,
) -> Vec<f32> {
    let c = c.max(1);
    assert!(
        n.is_multiple_of(c),
        "rows_written: {n} values in rows of {c}"
    );
    let mut y = Vec::with_capacity(n);
    let out = &mut y.spare_capacity_mut()[..n];
    let h = n / c / 2 * c;
    if step_threads() > 1 && n >= PAR_MIN_VALUES && h > 0 {
        let (a, b) = out.split_at_mut(h);
        rayon::join(|| f(0..h, a), || f(h..n, b));
    } else {
        f(0..n, out);
    }
    // SAFETY: `f` wrote all `n` values (the contract above).
    unsafe { y.set_len(n) };
    y
}

/// [`BiasLeaky`]: `leaky_relu(bias_add(x, b), slope)` (`slope` 0: `relu`) in one node.
pub fn bias_leaky_relu(x: &Tensor, b: &Tensor, slope: f32) -> Result<Tensor> {
    x.contiguous()?
        .apply_op2(&b.contiguous()?, BiasLeaky { slope })
}

/// `Σ_p x_p[idx_p]`: rows gathered from each part (`None`: the part's rows as they are) and
/// added in part order, `(rows, C)`. The same bits as `index_select` per part and `+` in that
/// order, forward and backward (a gathered part's gradient adds the rows that used it, in row
/// order, into zeros, as candle's `index_add` does), as one node instead of one per gather and
/// per sum, each of which held an `(rows, C)` tensor and its zero-filled gradient buffer.
struct GatherSum {
    idx: Vec<Option<Vec<u32>>>,
    rows: usize,
}

impl GatherSum {
    fn forward(&self, parts: &[(&[f32], &Layout)]) -> Result<(CpuStorage, Shape)> {
        let c = match parts.first() {
            Some((_, l)) => dims2_of(l)?.1,
            None => candle_core::bail!("gather-sum of nothing"),
        };
        let rows = self.rows;
        let mut out: Vec<f32> = Vec::new();
        for (p, ((x, l), idx)) in parts.iter().zip(&self.idx).enumerate() {
            let (n, cp) = dims2_of(l)?;
            if cp != c {
                candle_core::bail!("gather-sum: part {p} has {cp} columns, not {c}");
            }
            let src = |r: usize| -> Result<&[f32]> {
                let i = match idx {
                    Some(ix) => ix[r] as usize,
                    None => r,
                };
                if i >= n {
                    candle_core::bail!("gather-sum: part {p} has {n} rows, row {i} asked");
                }
                Ok(&x[i * c..(i + 1) * c])
            };
            if idx.as_ref().map_or(n, Vec::len) != rows {
                candle_core::bail!("gather-sum: part {p} does not give {rows} rows");
            }
            if p == 0 {
                out.reserve(rows * c);
                for r in 0..rows {
                    out.extend_from_slice(src(r)?);
                }
            } else {
                for (r, o) in out.chunks_exact_mut(c.max(1)).enumerate() {
                    o.iter_mut().zip(src(r)?).for_each(|(o, v)| *o += v);
                }
            }
        }
        Ok((CpuStorage::F32(out), Shape::from((rows, c))))
    }

    /// The gradient of part `p` (`n` rows) from the output's gradient `g`.
    fn part_grad(&self, p: usize, x: &Tensor, g: &Tensor) -> Result<Tensor> {
        let Some(idx) = &self.idx[p] else {
            return Ok(g.clone());
        };
        let (n, c) = x.dims2()?;
        let d = with_f32(g, |g| index_add_rows(n, c, idx, g))?;
        Tensor::from_vec(d, (n, c), x.device())
    }
}

/// `(n, c)` zeros with row `r` of `src` added into row `idx[r]`, in `r` order: candle's
/// `index_add` into zeros, the backward of a row gather.
fn index_add_rows(n: usize, c: usize, idx: &[u32], src: &[f32]) -> Vec<f32> {
    let mut d = vec![0f32; n * c];
    for (r, &i) in idx.iter().enumerate() {
        let i = i as usize;
        d[i * c..(i + 1) * c]
            .iter_mut()
            .zip(&src[r * c..(r + 1) * c])
            .for_each(|(d, s)| *d += s);
    }
    d
}

impl candle_core::CustomOp2 for GatherSum {
    fn name(&self) -> &'static str {
        "gather-sum"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let a = f32_slice(s1, l1, "gather-sum")?;
        let b = f32_slice(s2, l2, "gather-sum")?;
        self.forward(&[(a, l1), (b, l2)])
    }
    fn bwd(
        &self,
        a: &Tensor,
        b: &Tensor,
        _res: &Tensor,
        g: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        Ok((
            Some(self.part_grad(0, a, g)?),
            Some(self.part_grad(1, b, g)?),
        ))
    }
}

impl candle_core::CustomOp3 for GatherSum {
    fn name(&self) -> &'static str {
        "gather-sum"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let a = f32_slice(s1, l1, "gather-sum")?;
        let b = f32_slice(s2, l2, "gather-sum")?;
        let c = f32_slice(s3, l3, "gather-sum")?;
        self.forward(&[(a, l1), (b, l2), (c, l3)])
    }
    fn bwd(
        &self,
        a: &Tensor,
        b: &Tensor,
        c: &Tensor,
        _res: &Tensor,
        g: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        Ok((
            Some(self.part_grad(0, a, g)?),
            Some(self.part_grad(1, b, g)?),
            Some(self.part_grad(2, c, g)?),
        ))
    }
}

/// [`GatherSum`] of two or three `(n_p, C)` parts, `idx[p]` the rows taken from part `p`
/// (`None`: all, in order); every part gives the same number of rows.
pub fn gather_sum(parts: &[(&Tensor, Option<&[u32]>)]) -> Result<Tensor> {
    let rows = match parts.first() {
        Some((x, i)) => i.map_or(x.dim(0)?, <[u32]>::len),
        None => candle_core::bail!("gather-sum of nothing"),
    };
    let op = GatherSum {
        idx: parts.iter().map(|(_, i)| i.map(<[u32]>::to_vec)).collect(),
        rows,
    };
    let x: Vec<Tensor> = parts
        .iter()
        .map(|(x, _)| x.contiguous())
        .collect::<Result<_>>()?;
    match x.as_slice() {
        [a, b] => a.apply_op2(b, op),
        [a, b, c] => a.apply_op3(b, c, op),
        _ => candle_core::bail!("gather-sum takes 2 or 3 parts, not {}", x.len()),
    }
}

/// `out[i] = Σ_{s<k} w[i·k+s] ⊙ h[i·k+s]` for `w`, `h` `(n·k, C)` → `(n, C)`: the weighted
/// pooling of the cost volume. The products are rounded and summed from 0 in `s` order, as
/// `(w * h).reshape((n, k, C)).sum(1)` computes them, and the backward is that of the
/// composition (`dw = g[i] ⊙ h`, `dh = g[i] ⊙ w`), without the `(n·k, C)` product and its
/// gradients as tensors and without candle's generic middle-dimension reduction.
///
/// With `rows`, position `r` reads row `rows[r]` of `h (m, C)`: the same bits as
/// `h.index_select(rows)` first, forward and backward (`dh` adds `g[i] ⊙ w[r]` into row
/// `rows[r]` from 0 in `r` order, as candle's `index_add` into zeros does), without the
/// gathered `(n·k, C)` tensor and its gradient.
///
/// `w` may also be `(n·k, 1)`, one weight per position for every channel, as
/// `broadcast_mul` takes it (then without a gradient: the three-NN interpolation weights).
struct WeightedGroupSum {
    k: usize,
    rows: Option<Vec<u32>>,
}

impl WeightedGroupSum {
    /// The row of `h` that position `r` reads.
    fn h_row(&self, r: usize) -> usize {
        self.rows.as_ref().map_or(r, |rows| rows[r] as usize)
    }
}

impl candle_core::CustomOp2 for WeightedGroupSum {
    fn name(&self) -> &'static str {
        "weighted-group-sum"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let w = f32_slice(s1, l1, self.name())?;
        let h = f32_slice(s2, l2, self.name())?;
        let (rows, wc) = dims2_of(l1)?;
        let (h_rows, c) = dims2_of(l2)?;
        let gathered_ok = match &self.rows {
            None => h_rows == rows,
            Some(idx) => idx.len() == rows && idx.iter().all(|&i| (i as usize) < h_rows),
        };
        if (wc != c && wc != 1) || !gathered_ok || self.k == 0 || rows % self.k != 0 {
            candle_core::bail!(
                "weighted-group-sum: weights {:?}, values {:?}, groups of {}{}",
                l1.dims(),
                l2.dims(),
                self.k,
                if self.rows.is_some() {
                    ", gathered rows"
                } else {
                    ""
                }
            );
        }
        let n = rows / self.k;
        let mut out = vec![0f32; n * c];
        for (i, o) in out.chunks_exact_mut(c.max(1)).enumerate() {
            for s in 0..self.k {
                let r = i * self.k + s;
                let b = self.h_row(r) * c;
                if wc == 1 {
                    let a = w[r];
                    o.iter_mut()
                        .zip(&h[b..b + c])
                        .for_each(|(o, b)| *o += b * a);
                } else {
                    let a = r * c;
                    for ((o, a), b) in o.iter_mut().zip(&w[a..a + c]).zip(&h[b..b + c]) {
                        *o += a * b;
                    }
                }
            }
        }
        Ok((CpuStorage::F32(out), Shape::from((n, c))))
    }
    fn bwd(
        &self,
        w: &Tensor,
        h: &Tensor,
        _res: &Tensor,
        g: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (rows, wc) = w.dims2()?;
        let h_shape = h.dims2()?;
        let c = h_shape.1;
        let k = self.k;
        if wc != c && w.track_op() {
            candle_core::bail!("weighted-group-sum: per-row weights take no gradient");
        }
        // One output row's gradient times the other factor's row `row(r)` (`oc` values: 1 for
        // per-row weights, broadcast), for each of its k input rows.
        let times_g = |other: &[f32], oc: usize, g: &[f32], row: &dyn Fn(usize) -> usize| {
            let mut d = Vec::with_capacity(rows * c);
            for r in 0..rows {
                let gi = &g[(r / k) * c..(r / k + 1) * c];
                if oc == 1 {
                    let o = other[row(r)];
                    d.extend(gi.iter().map(|g| g * o));
                } else {
                    let o = row(r) * c;
                    d.extend(gi.iter().zip(&other[o..o + c]).map(|(g, o)| g * o));
                }
            }
            d
        };
        let (dw, dh) = with_f32(g, |g| -> Result<_> {
            let dw = if w.track_op() {
                Some(with_f32(h, |h| times_g(h, c, g, &|r| self.h_row(r)))?)
            } else {
                None
            };
            let dh = if h.track_op() {
                let d = with_f32(w, |w| times_g(w, wc, g, &|r| r))?;
                Some(match &self.rows {
                    None => d,
                    Some(idx) => index_add_rows(h_shape.0, c, idx, &d),
                })
            } else {
                None
            };
            Ok((dw, dh))
        })??;
        let dw = dw
            .map(|d| Tensor::from_vec(d, (rows, c), w.device()))
            .transpose()?;
        let dh = dh
            .map(|d| Tensor::from_vec(d, h_shape, h.device()))
            .transpose()?;
        Ok((dw, dh))
    }
}

/// [`WeightedGroupSum`]: `(w * h).reshape((n, k, C)).sum(1)`, the same bits forward and
/// backward.
pub fn weighted_group_sum(w: &Tensor, h: &Tensor, k: usize) -> Result<Tensor> {
    w.contiguous()?
        .apply_op2(&h.contiguous()?, WeightedGroupSum { k, rows: None })
}

/// [`weighted_group_sum`] of `w` and the rows `rows` of `h`: the same bits as
/// `weighted_group_sum(w, &h.index_select(rows, 0), k)`, forward and backward.
pub fn weighted_group_sum_gathered(
    w: &Tensor,
    h: &Tensor,
    rows: &[u32],
    k: usize,
) -> Result<Tensor> {
    w.contiguous()?.apply_op2(
        &h.contiguous()?,
        WeightedGroupSum {
            k,
            rows: Some(rows.to_vec()),
        },
    )
}

/// Lanes of PyTorch's vectorised float reductions (`vec::reduce_all`): 8 (AVX2, the
/// default) or 16 (AVX-512), overridable with `RATRACK_TORCH_LANES` for experiments.
fn torch_lanes() -> usize {
    static L: std::sync::OnceLock<usize> = std::sync::OnceLock::new();
    *L.get_or_init(|| {
        std::env::var("RATRACK_TORCH_LANES")
            .ok()
            .and_then(|v| v.parse().ok())
            .filter(|&l: &usize| l.is_power_of_two() && l <= 64)
            .unwrap_or(8)
    })
}

/// `vec::reduce_all(+)` over `n` values in PyTorch's order: lane-wise accumulation of
/// consecutive blocks, then the butterfly `v[i] += v[i ^ step]` for step = lanes/2 … 1.
fn torch_sum(n: usize, f: impl Fn(usize) -> f32) -> f32 {
    let lanes = torch_lanes();
    if n < lanes {
        let mut acc = if n > 0 { f(0) } else { 0.0 };
        for i in 1..n {
            acc += f(i);
        }
        return acc;
    }
    let mut acc = vec![0f32; lanes];
    for (l, a) in acc.iter_mut().enumerate() {
        *a = f(l);
    }
    let mut d = lanes;
    while d + lanes <= n {
        for (l, a) in acc.iter_mut().enumerate() {
            *a += f(d + l);
        }
        d += lanes;
    }
    for (l, a) in acc.iter_mut().enumerate().take(n - d) {
        *a += f(d + l);
    }
    let mut step = lanes / 2;
    while step >= 1 {
        let prev = acc.clone();
        for i in 0..lanes {
            acc[i] = prev[i] + prev[i ^ step];
        }
        step /= 2;
    }
    acc[0]
}

/// Per-channel batch statistics of `x (R, C)` as PyTorch's CPU kernel
/// (`batch_norm_cpu_collect_stats_contiguous_impl`): the mean summed in f64 and rounded to f32,
/// `Σ ((x − mean)·(x − mean))` with the product in f32, the sum in f64, stored as f32.
pub fn bn_batch_stats(x: &[f32], rows: usize, c: usize) -> (Vec<f32>, Vec<f32>) {
    let mut mean = vec![0f32; c];
    let mut var_sum = vec![0f32; c];
    for ch in 0..c {
        let mut s = 0f64;
        for r in 0..rows {
            s += x[r * c + ch] as f64;
        }
        let m = (s / rows as f64) as f32;
        mean[ch] = m;
        let mut v = 0f64;
        for r in 0..rows {
            let d = x[r * c + ch] - m;
            v += (d * d) as f64;
        }
        var_sum[ch] = v as f32;
    }
    (mean, var_sum)
}

/// PyTorch's running-statistics update (`batch_norm_cpu_update_stats_template`, float
/// momentum): `rm = m·mean + (1 − m)·rm` in f32, `rv = m·(var_sum / (n − 1)) + (1 − m)·rv` with
/// the unbiased variance in f64.
pub fn bn_update_running(
    running_mean: &mut [f32],
    running_var: &mut [f32],
    mean: &[f32],
    var_sum: &[f32],
    rows: usize,
    momentum: f64,
) {
    let m = momentum as f32;
    let n1 = (rows.max(2) - 1) as f64;
    for ch in 0..mean.len() {
        running_mean[ch] = m * mean[ch] + (1.0 - m) * running_mean[ch];
        let unbiased = var_sum[ch] as f64 / n1;
        running_var[ch] = (m as f64 * unbiased + ((1.0 - m) * running_var[ch]) as f64) as f32;
    }
}

/// Training-mode BatchNorm over the rows of `x (R, C)` with PyTorch's CPU arithmetic:
/// forward `x·α + β'` with `α = invstd·γ`, `β' = β − mean·α` (f32), backward
/// `dx = (dy − Σdy/N − (x − mean)·k)·invstd·γ` with `k = Σ(x − mean)·dy · invstd² / N`, the
/// sums in f32 in the vectorised order ([`torch_sum`]); `dγ = Σ(x − mean)·dy · invstd`,
/// `dβ = Σdy`.
struct BnTrain {
    eps: f64,
}

struct BnTerms {
    rows: usize,
    c: usize,
    mean: Vec<f32>,
    invstd: Vec<f32>,
}

impl BnTrain {
    fn terms(&self, x: &[f32], rows: usize, c: usize) -> BnTerms {
        let (mean, var_sum) = bn_batch_stats(x, rows, c);
        // InvStd<double>(var_sum_f32 / n (in f32), eps), stored as f32.
        let invstd = var_sum
            .iter()
            .map(|&v| (1.0 / ((v / rows as f32) as f64 + self.eps).sqrt()) as f32)
            .collect();
        BnTerms {
            rows,
            c,
            mean,
            invstd,
        }
    }
}

fn dims2_of(l: &Layout) -> Result<(usize, usize)> {
    match l.shape().dims() {
        [r, c] => Ok((*r, *c)),
        d => candle_core::bail!("expects a (rows, channels) matrix, got {d:?}"),
    }
}

impl candle_core::CustomOp3 for BnTrain {
    fn name(&self) -> &'static str {
        "batch-norm-train-torch"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let x = f32_slice(s1, l1, self.name())?;
        let g = f32_slice(s2, l2, self.name())?;
        let b = f32_slice(s3, l3, self.name())?;
        let (rows, c) = dims2_of(l1)?;
        let t = self.terms(x, rows, c);
        let y = bn_affine(x, g, b, &t.mean, &t.invstd, c);
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }
    fn bwd(
        &self,
        x: &Tensor,
        gamma: &Tensor,
        _beta: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (rows, c) = x.dims2()?;
        let xv = values(x)?;
        let gv = values(gamma)?;
        let dy = values(&grad.contiguous()?)?;
        let t = self.terms(&xv, rows, c);
        let n = t.rows as f32;
        let mut dx = vec![0f32; rows * c];
        let mut dg = vec![0f32; t.c];
        let mut db = vec![0f32; t.c];
        for ch in 0..c {
            let m = t.mean[ch];
            let sum = torch_sum(rows, |r| dy[r * c + ch]);
            let dotp = torch_sum(rows, |r| (xv[r * c + ch] - m) * dy[r * c + ch]);
            let inv = t.invstd[ch];
            let k = dotp * inv * inv / n;
            let grad_mean = sum / n;
            let w = gv[ch];
            for r in 0..rows {
                let d = (xv[r * c + ch] - m) * k;
                dx[r * c + ch] = (dy[r * c + ch] - grad_mean - d) * inv * w;
            }
            dg[ch] = dotp * inv;
            db[ch] = sum;
        }
        let dev = x.device();
        Ok((
            Some(Tensor::from_vec(dx, (rows, c), dev)?),
            Some(Tensor::from_vec(dg, c, dev)?),
            Some(Tensor::from_vec(db, c, dev)?),
        ))
    }
}

/// BatchNorm's forward as PyTorch's CPU kernel computes it: `x·α + β'` with
/// `α = invstd·γ`, `β' = β − mean·α` (f32), row-major `x (R, C)`.
fn bn_affine(
    x: &[f32],
    gamma: &[f32],
    beta: &[f32],
    mean: &[f32],
    invstd: &[f32],
    c: usize,
) -> Vec<f32> {
    let alpha: Vec<f32> = (0..c).map(|ch| invstd[ch] * gamma[ch]).collect();
    let shift: Vec<f32> = (0..c).map(|ch| beta[ch] - mean[ch] * alpha[ch]).collect();
    rows_written(x.len(), c, |r, out| affine_rows(&x[r], &alpha, &shift, out))
}

/// `out = x·α + shift` per column, row by row.
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
fn affine_rows(x: &[f32], alpha: &[f32], shift: &[f32], out: &mut [MaybeUninit<f32>]) {
    let c = alpha.len().max(1);
    assert!(out.len() == x.len() && x.len().is_multiple_of(c) && shift.len() == alpha.len());
    for (yr, xr) in out.chunks_exact_mut(c).zip(x.chunks_exact(c)) {
        for ch in 0..c {
            yr[ch].write(xr[ch] * alpha[ch] + shift[ch]);
        }
    }
}

/// Training-mode BatchNorm of `x (R, C)` with weight and bias `(C)` ([`BnTrain`]).
pub fn batch_norm_train(x: &Tensor, gamma: &Tensor, beta: &Tensor, eps: f64) -> Result<Tensor> {
    x.contiguous()?
        .apply_op3(&gamma.contiguous()?, &beta.contiguous()?, BnTrain { eps })
}

/// Per-channel weighted batch statistics of `x (R, C)` for the fast arithmetic: row `r`
/// stands for `w[r]` identical rows of the full batch (all 1 without weights). Returns the
/// mean and `Σ w·(x − mean)²`, summed in f64 row by row (channels innermost, so the loop
/// streams through memory), and the total weight: the full batch's row count.
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
pub fn bn_weighted_stats(x: &[f32], rows: usize, c: usize, w: Option<&[f32]>) -> BnWeighted {
    let wt = |r: usize| w.map_or(1.0, |w| w[r] as f64);
    let total: f64 = (0..rows).map(wt).sum();
    let mut sum = vec![0f64; c];
    for r in 0..rows {
        let k = wt(r);
        for (s, &v) in sum.iter_mut().zip(&x[r * c..(r + 1) * c]) {
            *s += k * v as f64;
        }
    }
    let mean: Vec<f32> = sum.iter().map(|&s| (s / total.max(1.0)) as f32).collect();
    let mut var = vec![0f64; c];
    for r in 0..rows {
        let k = wt(r);
        for ((s, &v), &m) in var.iter_mut().zip(&x[r * c..(r + 1) * c]).zip(&mean) {
            let d = (v - m) as f64;
            *s += k * d * d;
        }
    }
    BnWeighted {
        total,
        mean,
        var_sum: var.iter().map(|&v| v as f32).collect(),
    }
}

/// The result of [`bn_weighted_stats`].
pub struct BnWeighted {
    /// Rows of the full batch (`Σ w`).
    pub total: f64,
    pub mean: Vec<f32>,
    /// `Σ w·(x − mean)²` per channel.
    pub var_sum: Vec<f32>,
}

/// Training-mode BatchNorm over weighted rows (the fast arithmetic): the forward normalises
/// with the weighted batch statistics; the backward is the full batch's, summed over the
/// copies each row stands for: with `x̂ = (x − mean)·invstd`, `G` the row's gradient (already
/// the sum over its copies), `S1 = Σ G`, `S2 = Σ G·x̂` and `W = Σ w`,
/// `dx = γ·invstd·(G − w·(S1 + x̂·S2)/W)`, `dγ = S2`, `dβ = S1`.
/// With `relu`, the ReLU that follows is the same node ([`batch_norm_weighted_relu`]).
struct BnWeightedOp {
    w: Option<Vec<f32>>,
    total: f64,
    mean: Vec<f32>,
    invstd: Vec<f32>,
    relu: bool,
}

impl candle_core::CustomOp3 for BnWeightedOp {
    fn name(&self) -> &'static str {
        "batch-norm-train-weighted"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let x = f32_slice(s1, l1, self.name())?;
        let g = f32_slice(s2, l2, self.name())?;
        let b = f32_slice(s3, l3, self.name())?;
        let (_, c) = dims2_of(l1)?;
        Ok((
            CpuStorage::F32(self.forward(x, g, b, c)),
            l1.shape().clone(),
        ))
    }
    fn bwd(
        &self,
        x: &Tensor,
        gamma: &Tensor,
        _beta: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (rows, c) = x.dims2()?;
        let gv = values(gamma)?;
        // The input read in place (a copy otherwise, a few MB).
        let (dx, dg, db) = with_f32(x, |xv| self.gradients(xv, &gv, res, grad, c))??;
        let dev = x.device();
        Ok((
            Some(Tensor::from_vec(dx, (rows, c), dev)?),
            Some(Tensor::from_vec(dg, c, dev)?),
            Some(Tensor::from_vec(db, c, dev)?),
        ))
    }
}

/// ReLU in place, as [`relu`] computes it (`v > 0 ? v : 0`, NaN to 0).
fn relu_in_place(y: &mut [f32]) {
    y.iter_mut()
        .for_each(|v| *v = if *v > 0.0 { *v } else { 0.0 });
}

/// The gradient through a ReLU from its output `res` and the output's gradient `g`, as
/// [`relu`]'s backward computes it from the input (`y > 0` exactly where the input is `> 0`).
fn relu_backward(res: &Tensor, g: &Tensor, c: usize) -> Result<Vec<f32>> {
    with_f32(res, |y| {
        with_f32(g, |g| {
            rows_written(y.len(), c, |r, o| {
                leaky_masked(&y[r.clone()], &g[r], 0.0, o)
            })
        })
    })?
}

impl BnWeightedOp {
    /// The op for the weighted batch statistics `st` of rows weighted by `w`.
    fn new(w: Option<&[f32]>, st: &BnWeighted, eps: f64, relu: bool) -> Self {
        Self {
            w: w.map(<[f32]>::to_vec),
            total: st.total,
            mean: st.mean.clone(),
            invstd: bn_invstd(st, eps),
            relu,
        }
    }

    /// The forward on row-major `x (rows, c)` with `γ`, `β`.
    fn forward(&self, x: &[f32], gamma: &[f32], beta: &[f32], c: usize) -> Vec<f32> {
        let mut y = bn_affine(x, gamma, beta, &self.mean, &self.invstd, c);
        if self.relu {
            relu_in_place(&mut y);
        }
        y
    }

    /// `dx`, `dγ`, `dβ` from the input `xv`, `γ` (`gv`), the output `res` (for the ReLU's
    /// mask) and the output's gradient, all row-major `(rows, c)`.
    fn gradients(
        &self,
        xv: &[f32],
        gv: &[f32],
        res: &Tensor,
        grad: &Tensor,
        c: usize,
    ) -> Result<(Vec<f32>, Vec<f32>, Vec<f32>)> {
        let bwd = |dy: &[f32]| {
            bn_weighted_backward(
                xv,
                dy,
                gv,
                &self.mean,
                &self.invstd,
                self.w.as_deref(),
                self.total,
                c,
            )
        };
        match self.relu {
            true => Ok(bwd(&relu_backward(res, grad, c)?)),
            // The gradient read in place.
            false => with_f32(grad, bwd),
        }
    }
}

/// The weighted BatchNorm's backward ([`BnWeightedOp`]) on row-major values: `dx`, `dγ`, `dβ`.
/// The column sums run on two column halves and `dx` on two row blocks where the step has two
/// threads: each sum keeps its order over the rows, so the bits do not depend on the split.
#[allow(clippy::too_many_arguments)]
fn bn_weighted_backward(
    xv: &[f32],
    dy: &[f32],
    gv: &[f32],
    mean: &[f32],
    invstd: &[f32],
    w: Option<&[f32]>,
    total: f64,
    c: usize,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    if c == 0 {
        return (Vec::new(), Vec::new(), Vec::new());
    }
    let (mean, invstd, gv) = (&mean[..c], &invstd[..c], &gv[..c]);
    let half = c / 2;
    let (s1, s2) = if step_threads() > 1 && xv.len() >= PAR_MIN_VALUES && half > 0 {
        let ((mut s1, mut s2), (t1, t2)) = rayon::join(
            || bn_backward_sums(xv, dy, mean, invstd, c, 0..half),
            || bn_backward_sums(xv, dy, mean, invstd, c, half..c),
        );
        s1.extend(t1);
        s2.extend(t2);
        (s1, s2)
    } else {
        bn_backward_sums(xv, dy, mean, invstd, c, 0..c)
    };
    let total = total.max(1.0);
    let a: Vec<f32> = s1.iter().map(|&s| (s / total) as f32).collect();
    let b: Vec<f32> = s2.iter().map(|&s| (s / total) as f32).collect();
    let k: Vec<f32> = gv.iter().zip(invstd).map(|(&g, &i)| g * i).collect();
    let coef = BnBackwardRows {
        mean,
        invstd,
        a: &a,
        b: &b,
        k: &k,
    };
    let dx = rows_written(xv.len(), c, |r, out| {
        let rows = r.start / c..r.end / c;
        bn_backward_rows(&xv[r.clone()], &dy[r], w.map(|w| &w[rows]), &coef, out)
    });
    let dg = s2.iter().map(|&v| v as f32).collect();
    let db = s1.iter().map(|&v| v as f32).collect();
    (dx, dg, db)
}

/// `Σ_r dy` and `Σ_r dy·x̂` (float64, rows in order) for the channels `chs` of row-major
/// `(R, c)` values. Compiled for AVX2+FMA too and picked at run time (`multiversion`): no
/// multiply-add is fused, so both versions give the same bits.
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
fn bn_backward_sums(
    xv: &[f32],
    dy: &[f32],
    mean: &[f32],
    invstd: &[f32],
    c: usize,
    chs: Range<usize>,
) -> (Vec<f64>, Vec<f64>) {
    let mut s1 = vec![0f64; chs.len()];
    let mut s2 = vec![0f64; chs.len()];
    let (mean, invstd) = (&mean[chs.clone()], &invstd[chs.clone()]);
    for (xr, gr) in xv.chunks_exact(c).zip(dy.chunks_exact(c)) {
        for ((((s1, s2), &x), &g), (&m, &inv)) in s1
            .iter_mut()
            .zip(s2.iter_mut())
            .zip(&xr[chs.clone()])
            .zip(&gr[chs.clone()])
            .zip(mean.iter().zip(invstd))
        {
            let g = g as f64;
            let xh = ((x - m) * inv) as f64;
            *s1 += g;
            *s2 += g * xh;
        }
    }
    (s1, s2)
}

/// The per-channel coefficients of [`bn_backward_rows`].
struct BnBackwardRows<'a> {
    mean: &'a [f32],
    invstd: &'a [f32],
    a: &'a [f32],
    b: &'a [f32],
    k: &'a [f32],
}

/// `dx = k·(dy − w·(a + x̂·b))` for row blocks of `(R, c)` values (`w` per row, 1 without).
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
fn bn_backward_rows(
    xv: &[f32],
    dy: &[f32],
    w: Option<&[f32]>,
    t: &BnBackwardRows,
    out: &mut [MaybeUninit<f32>],
) {
    let c = t.mean.len();
    assert!(out.len() == xv.len() && dy.len() == xv.len() && xv.len().is_multiple_of(c));
    for (r, ((dr, xr), gr)) in out
        .chunks_exact_mut(c)
        .zip(xv.chunks_exact(c))
        .zip(dy.chunks_exact(c))
        .enumerate()
    {
        let w = w.map_or(1.0, |w| w[r]);
        for (((((d, &x), &g), (&m, &inv)), (&a, &b)), &k) in dr
            .iter_mut()
            .zip(xr)
            .zip(gr)
            .zip(t.mean.iter().zip(t.invstd))
            .zip(t.a.iter().zip(t.b))
            .zip(t.k)
        {
            let xh = (x - m) * inv;
            d.write(k * (g - w * (a + xh * b)));
        }
    }
}

/// Training-mode BatchNorm of weighted rows `x (R, C)` (see [`BnWeightedOp`]) with statistics
/// `st` from [`bn_weighted_stats`] of the same `x` and `w`.
pub fn batch_norm_weighted(
    x: &Tensor,
    gamma: &Tensor,
    beta: &Tensor,
    w: Option<&[f32]>,
    st: &BnWeighted,
    eps: f64,
) -> Result<Tensor> {
    bn_weighted_node(x, gamma, beta, w, st, eps, false)
}

/// `relu(batch_norm_weighted(…))` as one node: the same bits forward and backward as the two
/// ops, without the BatchNorm output's `(R, C)` tensor and its zero-filled gradient buffer.
pub fn batch_norm_weighted_relu(
    x: &Tensor,
    gamma: &Tensor,
    beta: &Tensor,
    w: Option<&[f32]>,
    st: &BnWeighted,
    eps: f64,
) -> Result<Tensor> {
    bn_weighted_node(x, gamma, beta, w, st, eps, true)
}

/// `1 / sqrt(var + eps)` per channel from the weighted statistics.
fn bn_invstd(st: &BnWeighted, eps: f64) -> Vec<f32> {
    let total = st.total.max(1.0);
    st.var_sum
        .iter()
        .map(|&v| (1.0 / (v as f64 / total + eps).sqrt()) as f32)
        .collect()
}

fn bn_weighted_node(
    x: &Tensor,
    gamma: &Tensor,
    beta: &Tensor,
    w: Option<&[f32]>,
    st: &BnWeighted,
    eps: f64,
    relu: bool,
) -> Result<Tensor> {
    x.contiguous()?.apply_op3(
        &gamma.contiguous()?,
        &beta.contiguous()?,
        BnWeightedOp::new(w, st, eps, relu),
    )
}

/// `v (r, c)` row-major, transposed to `(c, r)`; in 16 × 16 tiles, so that the strided side
/// of the copy stays in cache, and in two blocks of output rows on two threads where the step
/// has them and `v` is large.
fn transposed(v: &[f32], r: usize, c: usize) -> Vec<f32> {
    assert!(v.len() == r * c);
    let mut t = Vec::with_capacity(v.len());
    let out = &mut t.spare_capacity_mut()[..v.len()];
    let h = (c / 2) & !(TILE - 1);
    if step_threads() > 1 && v.len() >= PAR_MIN_VALUES && h > 0 {
        let (a, b) = out.split_at_mut(h * r);
        rayon::join(
            || transpose_rows(v, r, c, 0, a),
            || transpose_rows(v, r, c, h, b),
        );
    } else {
        transpose_rows(v, r, c, 0, out);
    }
    // SAFETY: the blocks cover every output row and their tiles every (i, j), so all r·c
    // values were written.
    unsafe { t.set_len(v.len()) };
    t
}

/// The tile side of [`transposed`].
const TILE: usize = 16;

/// Rows `j0..j0 + out.len() / r` of `v (r, c)`'s transpose into `out`.
fn transpose_rows(v: &[f32], r: usize, c: usize, j0: usize, out: &mut [MaybeUninit<f32>]) {
    let j1 = j0 + out.len() / r.max(1);
    assert!(out.len() == (j1 - j0) * r && j1 <= c);
    for i0 in (0..r).step_by(TILE) {
        for jt in (j0..j1).step_by(TILE) {
            for i in i0..(i0 + TILE).min(r) {
                for j in jt..(jt + TILE).min(j1) {
                    out[(j - j0) * r + i].write(v[i * c + j]);
                }
            }
        }
    }
}

/// The columns `c0..c0 + cin` of a conv or linear weight `W (cout, cols[, 1, 1])` as a
/// `(cout, cin)` block: its shape, checked.
#[derive(Clone, Copy)]
struct WeightBlock {
    cout: usize,
    cols: usize,
    c0: usize,
    cin: usize,
}

impl WeightBlock {
    fn of(l: &Layout, c0: usize, cin: usize, op: &str) -> Result<Self> {
        let d = l.shape().dims();
        let (cout, cols) = match d {
            [o, i] | [o, i, 1, 1] => (*o, *i),
            _ => candle_core::bail!("{op}: weight {d:?} is not (cout, cin[, 1, 1])"),
        };
        if c0 + cin > cols {
            candle_core::bail!("{op}: columns {c0}..{} of a weight {d:?}", c0 + cin);
        }
        Ok(Self {
            cout,
            cols,
            c0,
            cin,
        })
    }

    /// With `whole`, an error unless the block is all of the weight's columns.
    fn check_whole(&self, whole: bool, op: &str) -> Result<()> {
        if whole && self.cin != self.cols {
            candle_core::bail!("{op}: {} input channels, weight of {}", self.cin, self.cols);
        }
        Ok(())
    }

    /// The block transposed, `(cin, cout)` row-major: what the unfused layers get from
    /// `W.reshape((cout, cols)).narrow(1, c0, cin).t().contiguous()`.
    fn transposed(&self, w: &[f32]) -> Vec<f32> {
        if self.c0 == 0 && self.cin == self.cols {
            return transposed(w, self.cout, self.cols);
        }
        let block: Vec<f32> = w
            .chunks_exact(self.cols.max(1))
            .flat_map(|row| &row[self.c0..self.c0 + self.cin])
            .copied()
            .collect();
        transposed(&block, self.cout, self.cin)
    }

    /// `(cin, cout)` gradient values of the transposed block as the gradient of the whole
    /// weight: the block's columns, exact zeros elsewhere (what narrow's backward pads).
    fn gradient(&self, dwt: &[f32]) -> Vec<f32> {
        let d = transposed(dwt, self.cin, self.cout);
        if self.c0 == 0 && self.cin == self.cols {
            return d;
        }
        let mut full = vec![0f32; self.cout * self.cols];
        for (row, drow) in full
            .chunks_exact_mut(self.cols.max(1))
            .zip(d.chunks_exact(self.cin.max(1)))
        {
            row[self.c0..self.c0 + self.cin].copy_from_slice(drow);
        }
        full
    }
}

/// `pre = x (R, cin) · Bᵀ` for the weight block `B (cout, cin)`: the product [`matmul`]
/// computes from the block's transposed copy, on the same operand layout (the same bits).
fn linear_forward(x: &[f32], w: &[f32], rows: usize, blk: &WeightBlock) -> Vec<f32> {
    let wt = blk.transposed(w);
    let a = GemmOperand {
        v: x,
        rs: blk.cin as isize,
        cs: 1,
    };
    let b = GemmOperand {
        v: &wt,
        rs: blk.cout as isize,
        cs: 1,
    };
    product(&a, &b, rows, blk.cout, blk.cin)
}

/// The backward of [`linear_forward`] from `dpre (R, cout)`, as [`MatMul`]'s backward computes
/// it through the block's transposed copy (the same gemm calls on the same layouts):
/// `dx = dpre·B` (`None` where `x` has no gradient) and `dW = (xᵀ·dpre)ᵀ` in the block's
/// columns of `W`'s shape.
fn linear_backward(
    x: &Tensor,
    w: &Tensor,
    dpre: &[f32],
    blk: &WeightBlock,
) -> Result<(Option<Tensor>, Tensor)> {
    let (rows, cin, cout) = (x.dims2()?.0, blk.cin, blk.cout);
    let g = GemmOperand {
        v: dpre,
        rs: cout as isize,
        cs: 1,
    };
    let input_gradient = || -> Result<Option<Vec<f32>>> {
        if !x.track_op() {
            return Ok(None);
        }
        let wt = with_f32(w, |w| blk.transposed(w))?;
        // The copy's transpose: the block as a strided view.
        let b = GemmOperand {
            v: &wt,
            rs: 1,
            cs: cout as isize,
        };
        Ok(Some(product(&g, &b, rows, cin, cout)))
    };
    let weight_gradient = || {
        with_f32(x, |xv| {
            // `x`'s transpose as a strided view.
            let a = GemmOperand {
                v: xv,
                rs: 1,
                cs: cin as isize,
            };
            blk.gradient(&product(&a, &g, cin, cout, rows))
        })
    };
    // The two products are independent: on two threads where the step has them (each may
    // split further), the same gemm calls either way.
    let (dx, dw) = if step_threads() > 1 && rows * cin * cout >= PAIR_MIN_MACS {
        rayon::join(input_gradient, weight_gradient)
    } else {
        (input_gradient(), weight_gradient())
    };
    let dx = match dx? {
        Some(dx) => Some(Tensor::from_vec(dx, (rows, cin), x.device())?),
        None => None,
    };
    let dw = Tensor::from_vec(dw?, w.shape(), w.device())?;
    Ok((dx, dw))
}

/// A conv or linear layer's product `x·Bᵀ` with the weight block `B` = columns
/// `c0..c0 + cin` of `W (cout, cols[, 1, 1])`, as one node: without a bias (two inputs), or
/// with a bias `b (cout)` and then, with `slope`, LeakyReLU(slope) (0: ReLU) (three inputs).
/// The same bits forward and backward as [`matmul`] of `W`'s reshape, narrow, transpose and
/// copy, then [`bias_add`] or [`bias_leaky_relu`], without the weight's four intermediate
/// tensors, the product's `(R, cout)` tensor where a bias follows, and their zero-filled
/// gradient buffers.
struct Linear {
    /// The block's first column; `None`: the whole weight (its columns checked against `x`).
    c0: Option<usize>,
    slope: Option<f32>,
}

impl Linear {
    /// The op's name: without a bias (two inputs) or with one (three).
    fn label(&self, bias: bool) -> &'static str {
        match (bias, self.slope) {
            (false, _) => "linear",
            (true, None) => "linear-bias",
            (true, Some(_)) => "linear-bias-leaky-relu",
        }
    }

    fn block(&self, lx: &Layout, lw: &Layout, bias: bool) -> Result<(usize, WeightBlock)> {
        let (rows, cin) = dims2_of(lx)?;
        let op = self.label(bias);
        let blk = WeightBlock::of(lw, self.c0.unwrap_or(0), cin, op)?;
        blk.check_whole(self.c0.is_none(), op)?;
        Ok((rows, blk))
    }
}

impl candle_core::CustomOp2 for Linear {
    fn name(&self) -> &'static str {
        self.label(false)
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (rows, blk) = self.block(l1, l2, false)?;
        let x = f32_slice(s1, l1, self.label(false))?;
        let w = f32_slice(s2, l2, self.label(false))?;
        let y = linear_forward(x, w, rows, &blk);
        Ok((CpuStorage::F32(y), Shape::from((rows, blk.cout))))
    }
    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _res: &Tensor,
        g: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let blk = self.block(x.layout(), w.layout(), false)?.1;
        let (dx, dw) = with_f32(g, |g| linear_backward(x, w, g, &blk))??;
        Ok((dx, Some(dw)))
    }
}

impl candle_core::CustomOp3 for Linear {
    fn name(&self) -> &'static str {
        self.label(true)
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (rows, blk) = self.block(l1, l2, true)?;
        let x = f32_slice(s1, l1, self.label(true))?;
        let w = f32_slice(s2, l2, self.label(true))?;
        let b = f32_slice(s3, l3, self.label(true))?;
        if b.len() != blk.cout {
            candle_core::bail!(
                "{}: {} outputs, {} biases",
                self.label(true),
                blk.cout,
                b.len()
            );
        }
        let pre = linear_forward(x, w, rows, &blk);
        let y = match self.slope {
            // As `bias_add`: each row plus the bias.
            None => add_bias_rows(&pre, b),
            Some(k) => rows_written(pre.len(), blk.cout, |r, out| {
                bias_leaky_rows(&pre[r], b, k, out)
            }),
        };
        Ok((CpuStorage::F32(y), Shape::from((rows, blk.cout))))
    }
    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        b: &Tensor,
        res: &Tensor,
        g: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let blk = self.block(x.layout(), w.layout(), true)?.1;
        let cout = blk.cout;
        let (dx, dw, db) = match self.slope {
            // As `bias_add`'s backward: the gradient as it is, the bias's the column sums
            // added row by row from 0.
            None => with_f32(g, |g| -> Result<_> {
                let (dx, dw) = linear_backward(x, w, g, &blk)?;
                Ok((dx, dw, bias_gradient(g, cout)))
            })??,
            Some(k) => {
                let (dpre, db) =
                    with_f32(res, |y| with_f32(g, |g| bias_leaky_backward(y, g, k, cout)))??;
                let (dx, dw) = linear_backward(x, w, &dpre, &blk)?;
                (dx, dw, db)
            }
        };
        Ok((
            dx,
            Some(dw),
            Some(Tensor::from_vec(db, b.shape(), b.device())?),
        ))
    }
}

/// `x·Bᵀ` for the block `B` = columns `c0..c0 + x.cols` of a weight `W (cout, cols[, 1, 1])`
/// (the `Linear` node): one part of a layer whose input is a concatenation, or (`c0` 0, all
/// columns) the layer `x·Wᵀ`.
pub fn linear_block(x: &Tensor, w: &Tensor, c0: usize) -> Result<Tensor> {
    x.contiguous()?.apply_op2(
        &w.contiguous()?,
        Linear {
            c0: Some(c0),
            slope: None,
        },
    )
}

/// `x·Wᵀ + b` for a conv or linear weight `W (cout, cin[, 1, 1])` (the `Linear` node).
pub fn linear_bias(x: &Tensor, w: &Tensor, b: &Tensor) -> Result<Tensor> {
    x.contiguous()?.apply_op3(
        &w.contiguous()?,
        &b.contiguous()?,
        Linear {
            c0: None,
            slope: None,
        },
    )
}

/// `leaky_relu(x·Wᵀ + b, slope)` for a conv weight `W (cout, cin[, 1, 1])` (the `Linear` node).
pub fn linear_bias_leaky_relu(x: &Tensor, w: &Tensor, b: &Tensor, slope: f32) -> Result<Tensor> {
    x.contiguous()?.apply_op3(
        &w.contiguous()?,
        &b.contiguous()?,
        Linear {
            c0: None,
            slope: Some(slope),
        },
    )
}

/// What [`LinearBnRelu`]'s forward keeps for its backward and for the running statistics:
/// the product, its BatchNorm + ReLU (with the batch statistics) and their `Σ w·(x − mean)²`.
struct LinearBnSaved {
    pre: Vec<f32>,
    bn: BnWeightedOp,
    var_sum: Vec<f32>,
}

/// `relu(BN(x·Wᵀ))` in training mode over weighted rows, for a conv weight `W (cout, cin[, 1,
/// 1])` and `γ‖β` as one `(2·cout)` tensor: [`matmul`] of the transposed weight, then
/// [`batch_norm_weighted_relu`] with the product's statistics ([`bn_weighted_stats`]), as one
/// node with the same bits forward and backward, without the product's and the BatchNorm's
/// `(R, cout)` tensors, the weight's reshape, transpose and copy, and their zero-filled
/// gradient buffers.
struct LinearBnRelu {
    w: Option<Vec<f32>>,
    eps: f64,
    saved: std::sync::Arc<std::sync::OnceLock<LinearBnSaved>>,
}

impl candle_core::CustomOp3 for LinearBnRelu {
    fn name(&self) -> &'static str {
        "linear-batch-norm-relu"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let x = f32_slice(s1, l1, self.name())?;
        let (rows, cin) = dims2_of(l1)?;
        let w = f32_slice(s2, l2, self.name())?;
        let blk = WeightBlock::of(l2, 0, cin, self.name())?;
        blk.check_whole(true, self.name())?;
        let cout = blk.cout;
        let gb = f32_slice(s3, l3, self.name())?;
        if gb.len() != 2 * cout {
            candle_core::bail!("{}: {cout} outputs, {} of γ‖β", self.name(), gb.len());
        }
        if self.w.as_ref().is_some_and(|w| w.len() != rows) {
            candle_core::bail!("{}: {rows} rows, row weights of another batch", self.name());
        }
        let pre = linear_forward(x, w, rows, &blk);
        let st = bn_weighted_stats(&pre, rows, cout, self.w.as_deref());
        let bn = BnWeightedOp::new(self.w.as_deref(), &st, self.eps, true);
        let (gamma, beta) = gb.split_at(cout);
        let y = bn.forward(&pre, gamma, beta, cout);
        let saved = LinearBnSaved {
            pre,
            bn,
            var_sum: st.var_sum,
        };
        if self.saved.set(saved).is_err() {
            candle_core::bail!("{}: one forward per node", self.name());
        }
        Ok((CpuStorage::F32(y), Shape::from((rows, cout))))
    }
    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        gb: &Tensor,
        res: &Tensor,
        g: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let Some(saved) = self.saved.get() else {
            candle_core::bail!("{}: backward before forward", self.name());
        };
        let cout = gb.elem_count() / 2;
        let gamma = values(gb)?;
        let (dpre, dg, db) = saved
            .bn
            .gradients(&saved.pre, &gamma[..cout], res, g, cout)?;
        let blk = WeightBlock::of(w.layout(), 0, x.dims2()?.1, self.name())?;
        let (dx, dw) = linear_backward(x, w, &dpre, &blk)?;
        let dgb = Tensor::from_vec([dg, db].concat(), gb.shape(), gb.device())?;
        Ok((dx, Some(dw), Some(dgb)))
    }
}

/// The `LinearBnRelu` node: `relu(BN(x·Wᵀ))` over rows weighted by `w` (`None`: one each),
/// and the product's batch statistics for the running-statistics update.
pub fn linear_bn_relu(
    x: &Tensor,
    weight: &Tensor,
    gamma: &Tensor,
    beta: &Tensor,
    w: Option<&[f32]>,
    eps: f64,
) -> Result<(Tensor, BnWeighted)> {
    let saved = std::sync::Arc::new(std::sync::OnceLock::new());
    let gb = Tensor::cat(&[&gamma.flatten_all()?, &beta.flatten_all()?], 0)?;
    let y = x.contiguous()?.apply_op3(
        &weight.contiguous()?,
        &gb,
        LinearBnRelu {
            w: w.map(<[f32]>::to_vec),
            eps,
            saved: saved.clone(),
        },
    )?;
    let Some(s) = saved.get() else {
        candle_core::bail!("linear-batch-norm-relu: no forward");
    };
    let st = BnWeighted {
        total: s.bn.total,
        mean: s.bn.mean.clone(),
        var_sum: s.var_sum.clone(),
    };
    Ok((y, st))
}

/// Max over variable groups of consecutive rows: group `g` is rows `offsets[g]..offsets[g+1]`
/// of `x (R, C)` → `(groups, C)`, the gradient to the first maximal row (as [`max_first`]).
pub fn max_segments(x: &Tensor, offsets: &[usize]) -> Result<Tensor> {
    let (rows, c) = x.dims2()?;
    if offsets.first() != Some(&0) || offsets.last() != Some(&rows) {
        candle_core::bail!("max_segments: offsets do not cover {rows} rows");
    }
    let idx = with_f32(x, |v| -> Result<Vec<u32>> {
        // Two halves of the groups on two threads where the step has them: index work, the
        // same result either way.
        let groups = offsets.len() - 1;
        let h = groups / 2;
        if step_threads() > 1 && v.len() >= PAR_MIN_VALUES && h > 0 {
            let (a, b) = rayon::join(
                || segment_argmax(v, &offsets[..=h], c),
                || segment_argmax(v, &offsets[h..], c),
            );
            let mut a = a?;
            a.extend(b?);
            Ok(a)
        } else {
            segment_argmax(v, offsets, c)
        }
    })??;
    let idx = Tensor::from_vec(idx, (offsets.len() - 1, c), x.device())?;
    x.contiguous()?.gather(&idx, 0)
}

/// The first maximal row of each segment and channel of the row-major `v` (`c` columns).
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
fn segment_argmax(v: &[f32], offsets: &[usize], c: usize) -> Result<Vec<u32>> {
    let groups = offsets.len() - 1;
    let mut idx = vec![0u32; groups * c];
    for g in 0..groups {
        let (a, b) = (offsets[g], offsets[g + 1]);
        if a >= b {
            candle_core::bail!("max_segments: group {g} is empty");
        }
        let out = &mut idx[g * c..(g + 1) * c];
        let mut best: Vec<f32> = v[a * c..(a + 1) * c].to_vec();
        out.iter_mut().for_each(|o| *o = a as u32);
        for r in a + 1..b {
            for ch in 0..c {
                let val = v[r * c + ch];
                // Strict `>`: the first maximal row keeps it; a NaN wins once (max_pool2d).
                if (val > best[ch] || val.is_nan()) && !best[ch].is_nan() {
                    best[ch] = val;
                    out[ch] = r as u32;
                }
            }
        }
    }
    Ok(idx)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    /// Central finite differences of `f` at `x0` against the autograd gradient.
    fn fd_check(x0: Vec<f32>, shape: &[usize], f: impl Fn(&Tensor) -> Result<Tensor>) {
        let dev = Device::Cpu;
        let xv = Var::from_tensor(
            &Tensor::from_vec(x0.clone(), shape, &dev)
                .unwrap()
                .to_dtype(DType::F64)
                .unwrap()
                .to_dtype(DType::F32)
                .unwrap(),
        )
        .unwrap();
        let y = f(xv.as_tensor()).unwrap().sum_all().unwrap();
        let g = y.backward().unwrap();
        let g = g
            .get(xv.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let h = 1e-2f32;
        for i in 0..x0.len() {
            let eval = |d: f32| {
                let mut x = x0.clone();
                x[i] += d;
                let t = Tensor::from_vec(x, shape, &dev).unwrap();
                f(&t)
                    .unwrap()
                    .sum_all()
                    .unwrap()
                    .to_scalar::<f32>()
                    .unwrap() as f64
            };
            let fd = (eval(h) - eval(-h)) / (2.0 * h as f64);
            assert!(
                (fd - g[i] as f64).abs() < 2e-3 * (1.0 + fd.abs()),
                "element {i}: finite difference {fd} vs autograd {}",
                g[i]
            );
        }
    }

    /// Deterministic values in [-1, 1) with some exact zeros and repeated values.
    fn pseudo(n: usize, seed: u32) -> Vec<f32> {
        let mut x = seed.wrapping_mul(2654435761).wrapping_add(12345);
        (0..n)
            .map(|i| {
                x ^= x << 13;
                x ^= x >> 17;
                x ^= x << 5;
                if i % 11 == 3 {
                    0.0
                } else {
                    (x % 2001) as f32 / 1000.0 - 1.0
                }
            })
            .collect()
    }

    /// Values and gradients (w.r.t. each var, under a fixed upstream weighting) of `f`, as bits.
    fn bits_and_grads(vars: &[&Var], f: impl Fn() -> Result<Tensor>) -> (Vec<u32>, Vec<Vec<u32>>) {
        let y = f().unwrap();
        let up = Tensor::from_vec(pseudo(y.elem_count(), 99), y.shape(), y.device()).unwrap();
        let g = (&y * &up).unwrap().sum_all().unwrap().backward().unwrap();
        let bits =
            |t: &Tensor| -> Vec<u32> { values(t).unwrap().iter().map(|v| v.to_bits()).collect() };
        let grads = vars
            .iter()
            .map(|v| bits(g.get(v.as_tensor()).unwrap()))
            .collect();
        (bits(&y), grads)
    }

    #[test]
    fn matmul_is_candles_matmul_bit_for_bit() {
        let dev = Device::Cpu;
        // Past gemm's blocking (k > 256 splits the depth) and with a transposed weight made
        // contiguous, as the step's layers call it.
        for (m, k, n) in [(300, 515, 70), (7, 3, 5), (1, 9, 1)] {
            let a = Var::from_vec(pseudo(m * k, 5), (m, k), &dev).unwrap();
            let w = Var::from_vec(pseudo(n * k, 6), (n, k), &dev).unwrap();
            let wt = || w.as_tensor().t().unwrap().contiguous().unwrap();
            let ours = bits_and_grads(&[&a, &w], || matmul(a.as_tensor(), &wt()));
            let candle = bits_and_grads(&[&a, &w], || a.as_tensor().matmul(&wt()));
            assert_eq!(ours, candle, "({m}, {k}) · ({k}, {n})");
        }
    }

    #[test]
    fn two_step_threads_give_the_same_bits_as_one() {
        // Sizes past the split thresholds (PAR_MIN_VALUES values, SPLIT_MIN_MACS products),
        // with a row count that is no multiple of the 16-row tile.
        let dev = Device::Cpu;
        let (r, c) = (603, 256);
        let x = Var::from_vec(pseudo(r * c, 11), (r, c), &dev).unwrap();
        let w = Var::from_vec(pseudo(c * c, 12), (c, c), &dev).unwrap();
        let b = Var::from_vec(pseudo(c, 13), c, &dev).unwrap();
        let g = Var::from_vec(pseudo(c, 14), c, &dev).unwrap();
        let run = |threads: usize| {
            set_step_threads(threads);
            let out = bits_and_grads(&[&x, &w, &b, &g], || {
                let y = matmul(x.as_tensor(), w.as_tensor())?;
                let y = bias_leaky_relu(&y, b.as_tensor(), 0.1)?;
                let st = with_f32(&y, |v| bn_weighted_stats(v, r, c, None))?;
                let y = batch_norm_weighted(&y, g.as_tensor(), b.as_tensor(), None, &st, 1e-5)?;
                // Groups of 1 to 23 rows, split in two halves of the groups.
                let mut offsets = vec![0];
                while *offsets.last().unwrap() < r {
                    let next = offsets.last().unwrap() + 1 + offsets.len() % 23;
                    offsets.push(next.min(r));
                }
                max_segments(&y, &offsets)
            });
            set_step_threads(1);
            out
        };
        assert_eq!(run(2), run(1));
        // The same on the step's pool, from a thread that joins it (a test thread of its own).
        let on_pool = std::thread::scope(|sc| {
            sc.spawn(|| {
                set_step_threads(2);
                join_step_pool();
                let worker = rayon::current_thread_index();
                let out = bits_and_grads(&[&x, &w, &b], || {
                    let y = matmul(x.as_tensor(), w.as_tensor())?;
                    bias_leaky_relu(&y, b.as_tensor(), 0.1)
                });
                set_step_threads(1);
                (worker, out)
            })
            .join()
            .unwrap()
        });
        set_step_threads(1);
        let alone = bits_and_grads(&[&x, &w, &b], || {
            let y = matmul(x.as_tensor(), w.as_tensor())?;
            bias_leaky_relu(&y, b.as_tensor(), 0.1)
        });
        assert_eq!(on_pool.1, alone);
        // Other tests set the step threads too, so the pool may not have been joined; where it
        // was, the step ran as its worker 0.
        assert!(matches!(on_pool.0, None | Some(0)), "{:?}", on_pool.0);
    }

    #[test]
    fn matmul_gives_no_gradient_to_an_operand_without_one() {
        let dev = Device::Cpu;
        let x = Tensor::from_vec(pseudo(40 * 6, 7), (40, 6), &dev).unwrap();
        let w = Var::from_vec(pseudo(6 * 4, 8), (6, 4), &dev).unwrap();
        let g = matmul(&x, w.as_tensor())
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        assert!(g.get(&x).is_none());
        let ours = values(g.get(w.as_tensor()).unwrap()).unwrap();
        let g = x
            .matmul(w.as_tensor())
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        assert_eq!(ours, values(g.get(w.as_tensor()).unwrap()).unwrap());
        // A shape mismatch is an error, not a panic.
        assert!(x.apply_op2(&x, MatMul).is_err());
    }

    #[test]
    fn bias_add_is_candles_broadcast_add_bit_for_bit() {
        let dev = Device::Cpu;
        let (r, c) = (37, 13);
        let x = Var::from_vec(pseudo(r * c, 1), (r, c), &dev).unwrap();
        let b = Var::from_vec(pseudo(c, 2), c, &dev).unwrap();
        let ours = bits_and_grads(&[&x, &b], || bias_add(x.as_tensor(), b.as_tensor()));
        let candle = bits_and_grads(&[&x, &b], || x.as_tensor().broadcast_add(b.as_tensor()));
        assert_eq!(ours, candle);
        // Gradients through both inputs, by finite differences.
        let b0 = Tensor::from_vec(pseudo(c, 2), c, &dev).unwrap();
        fd_check(pseudo(r * c, 1), &[r, c], |x| bias_add(x, &b0)?.sqr());
        let x0 = Tensor::from_vec(pseudo(r * c, 1), (r, c), &dev).unwrap();
        fd_check(pseudo(c, 2), &[c], |b| bias_add(&x0, b)?.sqr());
        // A bias of the wrong length is an error, not a panic.
        let short = Tensor::from_vec(pseudo(c - 1, 2), c - 1, &dev).unwrap();
        assert!(bias_add(&x0, &short).is_err());
    }

    #[test]
    fn bias_leaky_relu_is_the_two_ops_bit_for_bit() {
        let dev = Device::Cpu;
        let (r, c) = (41, 9);
        let x = Var::from_vec(pseudo(r * c, 7), (r, c), &dev).unwrap();
        // Biases that cancel some inputs exactly: pre-activations of exactly 0.
        let mut bv = pseudo(c, 8);
        bv[0] = -pseudo(r * c, 7)[0];
        let b = Var::from_vec(bv.clone(), c, &dev).unwrap();
        for slope in [0.0f32, 0.1] {
            let ours = bits_and_grads(&[&x, &b], || {
                bias_leaky_relu(x.as_tensor(), b.as_tensor(), slope)
            });
            let two = bits_and_grads(&[&x, &b], || {
                leaky_relu(&bias_add(x.as_tensor(), b.as_tensor())?, slope)
            });
            assert_eq!(ours, two, "slope {slope}");
        }
        // Finite differences away from the kink: |x + b| >= 0.05 with b = 0, steps of 0.01.
        let away: Vec<f32> = pseudo(r * c, 7)
            .iter()
            .map(|&v| if v >= 0.0 { v + 0.05 } else { v - 0.05 })
            .collect();
        let b0 = Tensor::zeros(c, DType::F32, &dev).unwrap();
        fd_check(away.clone(), &[r, c], |x| bias_leaky_relu(x, &b0, 0.1));
        let x0 = Tensor::from_vec(away, (r, c), &dev).unwrap();
        fd_check(vec![0.0; c], &[c], |b| bias_leaky_relu(&x0, b, 0.1));
    }

    #[test]
    fn transposed_is_the_transpose() {
        // The last two are large enough for two row blocks on two threads (below, in a pool).
        let shapes = [
            (0, 3),
            (1, 1),
            (5, 17),
            (33, 16),
            (40, 70),
            (300, 257),
            (515, 256),
        ];
        let check = || {
            for (r, c) in shapes {
                let v = pseudo(r * c, 5);
                let t = transposed(&v, r, c);
                for i in 0..r {
                    for j in 0..c {
                        assert_eq!(t[j * r + i].to_bits(), v[i * c + j].to_bits());
                    }
                }
            }
        };
        check();
        set_step_threads(2);
        check();
        set_step_threads(1);
    }

    /// `x · W.reshape((cout, cin)).t()` as the unfused layers compute it.
    fn unfused_product(x: &Tensor, w: &Tensor) -> Result<Tensor> {
        let cout = w.dim(0)?;
        let wt = w.reshape((cout, w.elem_count() / cout))?.t()?;
        matmul(&x.contiguous()?, &wt.contiguous()?)
    }

    #[test]
    fn linear_bias_leaky_relu_is_the_product_then_bias_leaky_bit_for_bit() {
        let dev = Device::Cpu;
        // The large case crosses the two-thread split of a product (≥ 2²² multiply-adds).
        for (r, cin, cout, threads) in [(37, 6, 5, 1), (1100, 64, 64, 2)] {
            set_step_threads(threads);
            let x = Var::from_vec(pseudo(r * cin, 31), (r, cin), &dev).unwrap();
            let w = Var::from_vec(pseudo(cout * cin, 32), (cout, cin, 1, 1), &dev).unwrap();
            let b = Var::from_vec(pseudo(cout, 33), cout, &dev).unwrap();
            for slope in [0.0f32, 0.1] {
                let ours = bits_and_grads(&[&x, &w, &b], || {
                    linear_bias_leaky_relu(x.as_tensor(), w.as_tensor(), b.as_tensor(), slope)
                });
                let two = bits_and_grads(&[&x, &w, &b], || {
                    let y = unfused_product(x.as_tensor(), w.as_tensor())?;
                    bias_leaky_relu(&y, b.as_tensor(), slope)
                });
                assert_eq!(ours, two, "({r}, {cin}) → {cout}, slope {slope}");
            }
            // An input without a gradient (data) gets none; the weights' are the same.
            let data = Tensor::from_vec(pseudo(r * cin, 31), (r, cin), &dev).unwrap();
            let ours = bits_and_grads(&[&w, &b], || {
                linear_bias_leaky_relu(&data, w.as_tensor(), b.as_tensor(), 0.1)
            });
            let two = bits_and_grads(&[&w, &b], || {
                bias_leaky_relu(&unfused_product(&data, w.as_tensor())?, b.as_tensor(), 0.1)
            });
            assert_eq!(ours, two);
        }
        set_step_threads(1);
        // A weight or bias of the wrong size is an error, not a panic.
        let x = Tensor::from_vec(pseudo(12, 1), (4, 3), &dev).unwrap();
        let w = Tensor::from_vec(pseudo(10, 2), (5, 2), &dev).unwrap();
        let b = Tensor::from_vec(pseudo(5, 3), 5, &dev).unwrap();
        assert!(linear_bias_leaky_relu(&x, &w, &b, 0.1).is_err());
        let w = Tensor::from_vec(pseudo(15, 2), (5, 3), &dev).unwrap();
        assert!(linear_bias_leaky_relu(&x, &w, &b.narrow(0, 0, 4).unwrap(), 0.1).is_err());
    }

    #[test]
    fn linear_blocks_and_bias_are_the_unfused_products_bit_for_bit() {
        let dev = Device::Cpu;
        let (r, cout) = (23, 6);
        // A conv weight over a concatenation of 3 + 5 + 4 input columns.
        let w = Var::from_vec(pseudo(cout * 12, 51), (cout, 12, 1, 1), &dev).unwrap();
        let b = Var::from_vec(pseudo(cout, 52), cout, &dev).unwrap();
        let parts: Vec<Var> = [(3, 53), (5, 54), (4, 55)]
            .iter()
            .map(|&(c, seed)| Var::from_vec(pseudo(r * c, seed), (r, c), &dev).unwrap())
            .collect();
        let vars: Vec<&Var> = parts.iter().chain([&w, &b]).collect();
        let ours = bits_and_grads(&vars, || {
            let mut y = linear_block(parts[0].as_tensor(), w.as_tensor(), 0)?;
            y = (y + linear_block(parts[1].as_tensor(), w.as_tensor(), 3)?)?;
            y = (y + linear_block(parts[2].as_tensor(), w.as_tensor(), 8)?)?;
            bias_add(&y, b.as_tensor())
        });
        let unfused = bits_and_grads(&vars, || {
            let w2 = w.as_tensor().reshape((cout, 12))?;
            let part = |x: &Var, c0: usize, c: usize| -> Result<Tensor> {
                matmul(x.as_tensor(), &w2.narrow(1, c0, c)?.t()?.contiguous()?)
            };
            let y = ((part(&parts[0], 0, 3)? + part(&parts[1], 3, 5)?)? + part(&parts[2], 8, 4)?)?;
            bias_add(&y, b.as_tensor())
        });
        assert_eq!(ours, unfused);
        // The whole weight with its bias.
        let x = Var::from_vec(pseudo(r * 12, 56), (r, 12), &dev).unwrap();
        let ours = bits_and_grads(&[&x, &w, &b], || {
            linear_bias(x.as_tensor(), w.as_tensor(), b.as_tensor())
        });
        let unfused = bits_and_grads(&[&x, &w, &b], || {
            bias_add(
                &unfused_product(x.as_tensor(), w.as_tensor())?,
                b.as_tensor(),
            )
        });
        assert_eq!(ours, unfused);
        // Columns past the weight's, or a whole layer of other width: errors, not panics.
        assert!(linear_block(parts[1].as_tensor(), w.as_tensor(), 8).is_err());
        assert!(linear_bias(parts[1].as_tensor(), w.as_tensor(), b.as_tensor()).is_err());
        let w3 = Tensor::from_vec(pseudo(24, 57), (2, 3, 4), &dev).unwrap();
        assert!(linear_block(parts[0].as_tensor(), &w3, 0).is_err());
    }

    #[test]
    fn linear_bn_relu_is_the_product_then_batch_norm_then_relu_bit_for_bit() {
        let dev = Device::Cpu;
        let (r, cin, cout) = (29, 7, 6);
        let x = Var::from_vec(pseudo(r * cin, 41), (r, cin), &dev).unwrap();
        let w = Var::from_vec(pseudo(cout * cin, 42), (cout, cin, 1, 1), &dev).unwrap();
        let gamma = Var::from_vec(pseudo(cout, 43), cout, &dev).unwrap();
        let beta = Var::from_vec(pseudo(cout, 44), cout, &dev).unwrap();
        // Rows standing for 1–3 copies each, and none.
        let rw: Vec<f32> = (0..r).map(|i| (1 + i % 3) as f32).collect();
        for weight in [None, Some(rw.as_slice())] {
            let ours = bits_and_grads(&[&x, &w, &gamma, &beta], || {
                let (y, _) = linear_bn_relu(
                    x.as_tensor(),
                    w.as_tensor(),
                    gamma.as_tensor(),
                    beta.as_tensor(),
                    weight,
                    1e-5,
                )?;
                Ok(y)
            });
            let three = bits_and_grads(&[&x, &w, &gamma, &beta], || {
                let y = unfused_product(x.as_tensor(), w.as_tensor())?;
                let st = with_f32(&y, |v| bn_weighted_stats(v, r, cout, weight))?;
                let bn = batch_norm_weighted(
                    &y,
                    gamma.as_tensor(),
                    beta.as_tensor(),
                    weight,
                    &st,
                    1e-5,
                )?;
                relu(&bn)
            });
            assert_eq!(ours, three, "row weights {}", weight.is_some());
            // The statistics handed back for the running averages are the product's.
            let y = unfused_product(x.as_tensor(), w.as_tensor()).unwrap();
            let st = with_f32(&y, |v| bn_weighted_stats(v, r, cout, weight)).unwrap();
            let (_, got) = linear_bn_relu(
                x.as_tensor(),
                w.as_tensor(),
                gamma.as_tensor(),
                beta.as_tensor(),
                weight,
                1e-5,
            )
            .unwrap();
            assert_eq!(got.total, st.total);
            assert_eq!(got.mean, st.mean);
            assert_eq!(got.var_sum, st.var_sum);
            // And the fused BatchNorm + ReLU alone.
            let z = Var::from_vec(pseudo(r * cout, 45), (r, cout), &dev).unwrap();
            let st = bn_weighted_stats(&values(z.as_tensor()).unwrap(), r, cout, weight);
            let (g, b) = (gamma.as_tensor(), beta.as_tensor());
            let ours = bits_and_grads(&[&z, &gamma, &beta], || {
                batch_norm_weighted_relu(z.as_tensor(), g, b, weight, &st, 1e-5)
            });
            let two = bits_and_grads(&[&z, &gamma, &beta], || {
                relu(&batch_norm_weighted(
                    z.as_tensor(),
                    g,
                    b,
                    weight,
                    &st,
                    1e-5,
                )?)
            });
            assert_eq!(ours, two, "BN + ReLU, row weights {}", weight.is_some());
        }
        // Row weights of another batch, or γ‖β of the wrong size: errors, not panics.
        let short = vec![1.0; r - 1];
        assert!(linear_bn_relu(
            x.as_tensor(),
            w.as_tensor(),
            gamma.as_tensor(),
            beta.as_tensor(),
            Some(&short),
            1e-5
        )
        .is_err());
        let g5 = gamma.as_tensor().narrow(0, 0, cout - 1).unwrap();
        assert!(linear_bn_relu(
            x.as_tensor(),
            w.as_tensor(),
            &g5,
            beta.as_tensor(),
            None,
            1e-5
        )
        .is_err());
    }

    #[test]
    fn gather_sum_is_index_select_and_add_bit_for_bit() {
        let dev = Device::Cpu;
        let c = 7;
        let a = Var::from_vec(pseudo(5 * c, 21), (5, c), &dev).unwrap();
        let b = Var::from_vec(pseudo(9 * c, 22), (9, c), &dev).unwrap();
        let d = Var::from_vec(pseudo(12 * c, 23), (12, c), &dev).unwrap();
        // Repeated and unused rows in both index lists.
        let ia: Vec<u32> = vec![0, 0, 1, 1, 1, 2, 4, 4, 0, 2, 3, 3];
        let ib: Vec<u32> = vec![8, 1, 1, 5, 0, 0, 7, 2, 2, 2, 6, 1];
        let t = |i: &[u32]| Tensor::from_vec(i.to_vec(), i.len(), &dev).unwrap();
        let three = bits_and_grads(&[&a, &b, &d], || {
            gather_sum(&[
                (a.as_tensor(), Some(&ia)),
                (b.as_tensor(), Some(&ib)),
                (d.as_tensor(), None),
            ])
        });
        let candle = bits_and_grads(&[&a, &b, &d], || {
            let s = a.as_tensor().index_select(&t(&ia), 0)?;
            let s = (s + b.as_tensor().index_select(&t(&ib), 0)?)?;
            s + d.as_tensor()
        });
        assert_eq!(three, candle);
        let two = bits_and_grads(&[&d, &b], || {
            gather_sum(&[(d.as_tensor(), None), (b.as_tensor(), Some(&ib))])
        });
        let candle2 = bits_and_grads(&[&d, &b], || {
            d.as_tensor() + b.as_tensor().index_select(&t(&ib), 0)?
        });
        assert_eq!(two, candle2);
        // An index past a part's rows, or parts of different widths: errors, not panics.
        let bad: Vec<u32> = vec![9; 12];
        assert!(gather_sum(&[(d.as_tensor(), None), (b.as_tensor(), Some(&bad))]).is_err());
        let narrow = Tensor::from_vec(pseudo(12 * 3, 24), (12, 3), &dev).unwrap();
        assert!(gather_sum(&[(d.as_tensor(), None), (&narrow, None)]).is_err());
    }

    #[test]
    fn weighted_group_sum_is_candles_composition_bit_for_bit() {
        let dev = Device::Cpu;
        let (n, k, c) = (7, 5, 11);
        let w = Var::from_vec(pseudo(n * k * c, 3), (n * k, c), &dev).unwrap();
        let h = Var::from_vec(pseudo(n * k * c, 4), (n * k, c), &dev).unwrap();
        let ours = bits_and_grads(&[&w, &h], || {
            weighted_group_sum(w.as_tensor(), h.as_tensor(), k)
        });
        let candle = bits_and_grads(&[&w, &h], || {
            (w.as_tensor() * h.as_tensor())?.reshape((n, k, c))?.sum(1)
        });
        assert_eq!(ours, candle);
        let h0 = Tensor::from_vec(pseudo(n * k * c, 4), (n * k, c), &dev).unwrap();
        fd_check(pseudo(n * k * c, 3), &[n * k, c], |w| {
            weighted_group_sum(w, &h0, k)?.sqr()
        });
        let w0 = Tensor::from_vec(pseudo(n * k * c, 3), (n * k, c), &dev).unwrap();
        fd_check(pseudo(n * k * c, 4), &[n * k, c], |h| {
            weighted_group_sum(&w0, h, k)?.sqr()
        });
        // Rows that are not groups of k, or mismatched shapes: errors.
        assert!(weighted_group_sum(&w0, &h0, 4).is_err());
        let other = Tensor::from_vec(pseudo(n * k * (c - 1), 5), (n * k, c - 1), &dev).unwrap();
        assert!(weighted_group_sum(&w0, &other, k).is_err());
    }

    #[test]
    fn gathered_weighted_group_sum_is_index_select_then_the_sum_bit_for_bit() {
        let dev = Device::Cpu;
        let (n, k, c, m) = (7, 5, 11, 9);
        let w = Var::from_vec(pseudo(n * k * c, 3), (n * k, c), &dev).unwrap();
        let h = Var::from_vec(pseudo(m * c, 4), (m, c), &dev).unwrap();
        // Repeats, and rows 7 and 8 of h never read (their gradient is 0).
        let rows: Vec<u32> = (0..n * k).map(|r| ((r * 5) % 7) as u32).collect();
        let idx = Tensor::from_vec(rows.clone(), n * k, &dev).unwrap();
        let ours = bits_and_grads(&[&w, &h], || {
            weighted_group_sum_gathered(w.as_tensor(), h.as_tensor(), &rows, k)
        });
        let composed = bits_and_grads(&[&w, &h], || {
            weighted_group_sum(w.as_tensor(), &h.as_tensor().index_select(&idx, 0)?, k)
        });
        assert_eq!(ours, composed);
        let candle = bits_and_grads(&[&w, &h], || {
            let g = h.as_tensor().index_select(&idx, 0)?;
            (w.as_tensor() * g)?.reshape((n, k, c))?.sum(1)
        });
        assert_eq!(ours, candle);
        // An index past h's rows, or a wrong number of them: errors, not panics.
        let mut bad = rows.clone();
        bad[3] = m as u32;
        assert!(weighted_group_sum_gathered(w.as_tensor(), h.as_tensor(), &bad, k).is_err());
        assert!(weighted_group_sum_gathered(w.as_tensor(), h.as_tensor(), &rows[1..], k).is_err());
        // Per-row weights (the three-NN interpolation): the composition with broadcast_mul.
        let wr = Tensor::from_vec(pseudo(n * k, 6), (n * k, 1), &dev).unwrap();
        let ours = bits_and_grads(&[&h], || {
            weighted_group_sum_gathered(&wr, h.as_tensor(), &rows, k)
        });
        let candle = bits_and_grads(&[&h], || {
            let g = h.as_tensor().index_select(&idx, 0)?.broadcast_mul(&wr)?;
            g.reshape((n, k, c))?.sum(1)
        });
        assert_eq!(ours, candle);
        // ... which take no gradient: asking for one is an error.
        let wv = Var::from_vec(pseudo(n * k, 6), (n * k, 1), &dev).unwrap();
        let y = weighted_group_sum_gathered(wv.as_tensor(), h.as_tensor(), &rows, k).unwrap();
        assert!(y.sum_all().unwrap().backward().is_err());
    }

    #[test]
    fn leaky_backward_is_the_masked_product_bit_for_bit() {
        let dev = Device::Cpu;
        let x = Var::from_vec(pseudo(200, 6), (20, 10), &dev).unwrap();
        for slope in [0.0f32, 0.1] {
            let (_, ours) = bits_and_grads(&[&x], || leaky_relu(x.as_tensor(), slope));
            // PyTorch's rule as a candle composition: g · (x > 0 ? 1 : slope).
            let mask: Vec<f32> = pseudo(200, 6)
                .iter()
                .map(|&v| if v > 0.0 { 1.0 } else { slope })
                .collect();
            let up = Tensor::from_vec(pseudo(200, 99), (20, 10), &dev).unwrap();
            let want: Vec<u32> = (up * Tensor::from_vec(mask, (20, 10), &dev).unwrap())
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap()
                .iter()
                // candle adds each gradient to a zero-filled buffer: -0 becomes +0.
                .map(|v| (v + 0.0).to_bits())
                .collect();
            assert_eq!(ours[0], want, "slope {slope}");
        }
    }

    #[test]
    fn relu_has_no_gradient_at_zero() {
        let x = Var::new(&[-1.0f32, 0.0, 2.0], &Device::Cpu).unwrap();
        let g = relu(x.as_tensor())
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        let g = g.get(x.as_tensor()).unwrap().to_vec1::<f32>().unwrap();
        assert_eq!(g, vec![0.0, 0.0, 1.0]);
    }

    #[test]
    fn max_first_routes_ties_to_the_first_row() {
        // Two groups of three rows, two channels; group 0 channel 0 is a three-way tie.
        let x = Var::new(
            &[
                [1.0f32, 0.0],
                [1.0, 5.0],
                [1.0, 2.0],
                [3.0, 1.0],
                [4.0, 1.0],
                [2.0, 1.0],
            ],
            &Device::Cpu,
        )
        .unwrap();
        let y = max_first(x.as_tensor(), 3).unwrap();
        assert_eq!(
            y.to_vec2::<f32>().unwrap(),
            vec![vec![1.0, 5.0], vec![4.0, 1.0]]
        );
        let g = y.sum_all().unwrap().backward().unwrap();
        let g = g.get(x.as_tensor()).unwrap().to_vec2::<f32>().unwrap();
        assert_eq!(
            g,
            vec![
                vec![1.0, 0.0],
                vec![0.0, 1.0],
                vec![0.0, 0.0],
                vec![0.0, 1.0],
                vec![1.0, 0.0],
                vec![0.0, 0.0]
            ]
        );
    }

    #[test]
    fn finite_differences_of_the_custom_ops() {
        let x0 = vec![-1.3f32, -0.4, 0.3, 0.9, 2.1, -2.5];
        fd_check(x0.clone(), &[6], sigmoid);
        fd_check(x0.clone(), &[6], |x| leaky_relu(x, 0.1));
        fd_check(x0.clone(), &[6], relu);
        let t = [1.0f32, 0.0, 1.0, 0.0, 1.0, 0.0];
        fd_check(x0.clone(), &[6], |x| bce_mean(&sigmoid(x)?, &t));
        // Max pooling over groups of 3 rows (no ties: the derivative exists).
        let m: Vec<f32> = (0..12)
            .map(|i| ((i * 7) % 12) as f32 * 0.37 - 1.0)
            .collect();
        fd_check(m.clone(), &[6, 2], |x| max_first(x, 3)?.sqr());
        // Gathers with repeated indices (ball-query padding): the gradient accumulates.
        let idx = Tensor::new(&[0u32, 2, 2, 2, 5, 0], &Device::Cpu).unwrap();
        fd_check(m.clone(), &[6, 2], |x| x.index_select(&idx, 0)?.sqr());
        // Three-NN interpolation: Σ_k w_k f[idx_k] with fixed weights.
        let nn = Tensor::new(&[1u32, 3, 4, 0, 0, 5], &Device::Cpu).unwrap();
        let w = Tensor::new(&[[0.5f32], [0.3], [0.2], [0.6], [0.2], [0.2]], &Device::Cpu).unwrap();
        fd_check(m.clone(), &[6, 2], |x| {
            let g = x.index_select(&nn, 0)?.broadcast_mul(&w)?;
            g.reshape((2, 3, 2))?.sum(1)?.sqr()
        });
        // Products, as the left and as the right operand.
        let r = Tensor::new(&[[0.4f32, -1.2, 0.7], [0.9, 0.3, -0.5]], &Device::Cpu).unwrap();
        fd_check(m.clone(), &[6, 2], |x| matmul(x, &r)?.sqr());
        let l = Tensor::new(&[[0.2f32, -0.6, 1.1, 0.5, -0.3, 0.8]], &Device::Cpu).unwrap();
        fd_check(m, &[6, 2], |x| matmul(&l, x)?.sqr());
    }

    #[test]
    fn batch_norm_train_matches_finite_differences() {
        let x0: Vec<f32> = (0..15)
            .map(|i| ((i * 5) % 7) as f32 * 0.3 - 0.8 + 0.01 * i as f32)
            .collect();
        let g = Tensor::new(&[1.3f32, -0.7, 0.4], &Device::Cpu).unwrap();
        let b = Tensor::new(&[0.1f32, 0.2, -0.3], &Device::Cpu).unwrap();
        let wts = Tensor::new(&[[0.3f32, -1.1, 0.7]], &Device::Cpu).unwrap();
        // A weighted sum of the outputs (a plain sum has zero gradient through BN).
        fd_check(x0, &[5, 3], |x| {
            batch_norm_train(x, &g, &b, 1e-5)?
                .sqr()?
                .broadcast_mul(&wts)
        });
        // The batch statistics are normalised: per-channel mean β, variance γ²·(biased var/(var+eps)).
        let x = Tensor::new(&[[1.0f32, 2.0, 3.0], [3.0, 2.0, 1.0]], &Device::Cpu).unwrap();
        let y = batch_norm_train(&x, &g, &b, 1e-5)
            .unwrap()
            .to_vec2::<f32>()
            .unwrap();
        assert!((y[0][0] + y[1][0] - 0.2).abs() < 1e-5, "{y:?}");
        // x·α + β' cancels for a constant channel (α = γ/√eps): PyTorch's rounding, ~1e-5.
        assert!(
            (y[0][1] - 0.2).abs() < 1e-4,
            "a constant channel maps to β: {y:?}"
        );
    }

    #[test]
    fn bce_is_finite_at_saturated_scores() {
        let x = Var::new(&[0.0f32, 1.0, 0.0, 1.0], &Device::Cpu).unwrap();
        let l = bce_mean(x.as_tensor(), &[1.0, 0.0, 0.0, 1.0]).unwrap();
        // Two misclassified saturated scores: each adds 100 to the sum.
        assert!((l.to_scalar::<f32>().unwrap() - 50.0).abs() < 1e-4);
        let g = l.backward().unwrap();
        let g = g.get(x.as_tensor()).unwrap().to_vec1::<f32>().unwrap();
        assert!(g.iter().all(|v| v.is_finite()), "{g:?}");
        assert!(
            bce_mean(&Tensor::zeros(0, DType::F32, &Device::Cpu).unwrap(), &[])
                .unwrap()
                .to_scalar::<f32>()
                .unwrap()
                .is_nan()
        );
    }

    /// Weighted BatchNorm on distinct rows equals the plain one on the full batch where each
    /// row is repeated `w` times: outputs, running statistics and gradients (the distinct
    /// row's gradient being the sum over its copies).
    #[test]
    fn weighted_batch_norm_equals_the_expanded_batch() {
        let dev = Device::Cpu;
        let distinct: Vec<f32> = (0..12)
            .map(|i| ((i * 7) % 5) as f32 * 0.4 - 0.9 + 0.03 * i as f32)
            .collect();
        let w = [1.0f32, 3.0, 2.0, 1.0];
        let copies: Vec<usize> = (0..4)
            .flat_map(|r| std::iter::repeat_n(r, w[r] as usize))
            .collect();
        let full: Vec<f32> = copies
            .iter()
            .flat_map(|&r| distinct[r * 3..r * 3 + 3].to_vec())
            .collect();
        let g = Tensor::new(&[1.3f32, -0.7, 0.4], &dev).unwrap();
        let b = Tensor::new(&[0.1f32, 0.2, -0.3], &dev).unwrap();
        // The upstream gradient of a copy depends on the copy (a max-pool would route it to
        // one of them), so weight the loss per full-batch row.
        let per_copy: Vec<f32> = (0..copies.len()).map(|i| 0.2 + 0.37 * i as f32).collect();
        let loss_full = |x: &Tensor| -> Result<Tensor> {
            let y = batch_norm_train(x, &g, &b, 1e-5)?;
            let k = Tensor::from_vec(per_copy.clone(), (copies.len(), 1), &dev)?;
            y.sqr()?.broadcast_mul(&k)?.sum_all()
        };
        let xf =
            Var::from_tensor(&Tensor::from_vec(full.clone(), (copies.len(), 3), &dev).unwrap())
                .unwrap();
        let lf = loss_full(xf.as_tensor()).unwrap();
        let gf = values(lf.backward().unwrap().get(xf.as_tensor()).unwrap()).unwrap();

        let xd =
            Var::from_tensor(&Tensor::from_vec(distinct.clone(), (4, 3), &dev).unwrap()).unwrap();
        let st = bn_weighted_stats(&distinct, 4, 3, Some(&w));
        assert_eq!(st.total, copies.len() as f64);
        let (m_full, v_full) = bn_batch_stats(&full, copies.len(), 3);
        for ch in 0..3 {
            assert!((st.mean[ch] - m_full[ch]).abs() < 1e-6);
            assert!((st.var_sum[ch] - v_full[ch]).abs() < 1e-5);
        }
        let y = batch_norm_weighted(xd.as_tensor(), &g, &b, Some(&w), &st, 1e-5).unwrap();
        let idx = index_tensor(&copies, &dev).unwrap();
        let k = Tensor::from_vec(per_copy.clone(), (copies.len(), 1), &dev).unwrap();
        let ld = y
            .index_select(&idx, 0)
            .unwrap()
            .sqr()
            .unwrap()
            .broadcast_mul(&k)
            .unwrap()
            .sum_all()
            .unwrap();
        let lv = |t: &Tensor| t.to_scalar::<f32>().unwrap();
        assert!((lv(&ld) - lv(&lf)).abs() < 1e-4 * lv(&lf).abs().max(1.0));
        let gd = values(ld.backward().unwrap().get(xd.as_tensor()).unwrap()).unwrap();
        for r in 0..4 {
            for ch in 0..3 {
                let want: f32 = copies
                    .iter()
                    .enumerate()
                    .filter(|(_, &c)| c == r)
                    .map(|(i, _)| gf[i * 3 + ch])
                    .sum();
                let got = gd[r * 3 + ch];
                assert!(
                    (got - want).abs() < 1e-4 * (1.0 + want.abs()),
                    "row {r} ch {ch}: {got} vs {want}"
                );
            }
        }
    }

    #[test]
    fn max_segments_routes_ties_to_the_first_row() {
        // Groups [0, 1, 2) and [2, 5); channel 0 of group 1 is a tie between rows 2 and 4.
        let x = Var::new(
            &[
                [1.0f32, 0.0],
                [2.0, -1.0],
                [5.0, 1.0],
                [4.0, 3.0],
                [5.0, 2.0],
            ],
            &Device::Cpu,
        )
        .unwrap();
        let y = max_segments(x.as_tensor(), &[0, 2, 5]).unwrap();
        assert_eq!(
            y.to_vec2::<f32>().unwrap(),
            vec![vec![2.0, 0.0], vec![5.0, 3.0]]
        );
        let g = y.sum_all().unwrap().backward().unwrap();
        let gx = g.get(x.as_tensor()).unwrap().to_vec2::<f32>().unwrap();
        assert_eq!(
            gx,
            vec![
                vec![0.0, 1.0],
                vec![1.0, 0.0],
                vec![1.0, 0.0],
                vec![0.0, 1.0],
                vec![0.0, 0.0]
            ]
        );
        assert!(
            max_segments(x.as_tensor(), &[0, 2, 2, 5]).is_err(),
            "an empty group"
        );
        assert!(
            max_segments(x.as_tensor(), &[0, 4]).is_err(),
            "rows left out"
        );
    }
}
