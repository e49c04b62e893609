//! Adam exactly as PyTorch's `_single_tensor_adam` (torch 2.x on CPU, `foreach` off,
//! `amsgrad` off), with the original's `weight_decay = 1e-10` added to the gradient:
//!
//! ```text
//! step += 1;  g = grad + wd·param
//! m = m + (1 − β1)·(g − m)                  (lerp_, one FMA)
//! v = fma((1 − β2)·g, g, v·β2)              (mul_ then addcmul_)
//! denom = √v / √(1 − β2^step) + eps
//! param = param + (−lr/(1 − β1^step))·m / denom   (addcdiv_)
//! ```
//!
//! A parameter without a gradient (PyTorch's `.grad is None`) is skipped: no state, no weight
//! decay, no update. Candle's own optimisers (candle-nn `AdamW`) decouple the weight decay and
//! do not skip, so this is written by hand.

use std::collections::BTreeMap;

use candle_core::{backprop::GradStore, DType, Tensor, Var};
use serde::{Deserialize, Serialize};

use super::net::TrainNet;
use super::ops::values;

type Res<T> = candle_core::Result<T>;

/// The hyper-parameters (`main.py`: `Adam(lr, betas=(0.9, 0.999), eps=1e-8, weight_decay=1e-10)`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AdamConfig {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub weight_decay: f64,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self {
            lr: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 1e-10,
        }
    }
}

/// One parameter's moments.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AdamState {
    pub exp_avg: Vec<f32>,
    pub exp_avg_sq: Vec<f32>,
    pub step: i64,
}

/// The optimiser: configuration, current learning rate and per-parameter state by name.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Adam {
    pub cfg: AdamConfig,
    pub lr: f64,
    pub state: BTreeMap<String, AdamState>,
}

impl Adam {
    pub fn new(cfg: AdamConfig) -> Self {
        Self {
            cfg,
            lr: cfg.lr,
            state: BTreeMap::new(),
        }
    }

    /// One `opt.step()` over every parameter of `net` that has a gradient in `grads`.
    /// Returns the names updated, in `state_dict` order. The parameters are independent, so
    /// they are updated on the training step's threads where it has two
    /// ([`super::ops::step_threads`]): the same values either way.
    pub fn step(&mut self, net: &TrainNet, grads: &GradStore) -> Res<Vec<String>> {
        let mut work = Vec::new();
        for (name, var) in &net.params {
            let Some(g) = grads.get(var.as_tensor()) else {
                continue;
            };
            let st = self.state.remove(name).unwrap_or_else(|| AdamState {
                exp_avg: vec![0.0; var.elem_count()],
                exp_avg_sq: vec![0.0; var.elem_count()],
                step: 0,
            });
            work.push((name, var, g, st));
        }
        let (cfg, lr) = (&self.cfg, self.lr);
        let one = |(_, var, g, st): &mut (&String, &Var, &Tensor, AdamState)| -> Res<()> {
            let grad = g.to_dtype(DType::F32)?.flatten_all()?.to_vec1::<f32>()?;
            let mut p = values(var.as_tensor())?;
            update(cfg, lr, &mut p, &grad, st);
            var.set(&Tensor::from_vec(p, var.shape(), var.device())?)
        };
        let done: Vec<Res<()>> = if super::ops::step_threads() > 1 {
            use rayon::prelude::*;
            work.par_iter_mut().map(one).collect()
        } else {
            work.iter_mut().map(one).collect()
        };
        let mut updated = Vec::with_capacity(work.len());
        for ((name, _, _, st), r) in work.into_iter().zip(done) {
            self.state.insert(name.clone(), st);
            r?;
            updated.push(name.clone());
        }
        Ok(updated)
    }
}

/// The update of one parameter tensor (flat) with its gradient and state.
pub fn update(c: &AdamConfig, lr: f64, p: &mut [f32], grad: &[f32], st: &mut AdamState) {
    st.step += 1;
    let k = Coefficients::new(c, lr, st.step);
    update_loop(&k, p, grad, &mut st.exp_avg, &mut st.exp_avg_sq);
}

/// The per-element constants of one [`update`].
struct Coefficients {
    w1: f32,
    b2: f32,
    one_m_b2: f32,
    wd: f32,
    eps: f32,
    step_size: f32,
    bc2_sqrt: f32,
}

impl Coefficients {
    /// For step `step` (1-based, after the increment) at learning rate `lr`.
    fn new(c: &AdamConfig, lr: f64, step: i64) -> Self {
        let bc1 = 1.0 - c.beta1.powi(step as i32);
        let bc2 = 1.0 - c.beta2.powi(step as i32);
        Self {
            w1: (1.0 - c.beta1) as f32,
            b2: c.beta2 as f32,
            one_m_b2: (1.0 - c.beta2) as f32,
            wd: c.weight_decay as f32,
            eps: c.eps as f32,
            step_size: (-(lr / bc1)) as f32,
            bc2_sqrt: bc2.sqrt() as f32,
        }
    }
}

/// The element loop of [`update`]. Also compiled for AVX2+FMA and picked at run time
/// (`multiversion`): there `mul_add` is one instruction instead of a call to the library's
/// `fmaf` and the loop vectorises; the same bits, since a fused multiply-add, `sqrt` and `/`
/// are correctly rounded in every form (unit test against a plain loop).
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
fn update_loop(k: &Coefficients, p: &mut [f32], grad: &[f32], m: &mut [f32], v: &mut [f32]) {
    let (w1, b2, one_m_b2, wd) = (k.w1, k.b2, k.one_m_b2, k.wd);
    let (eps, step_size, bc2_sqrt) = (k.eps, k.step_size, k.bc2_sqrt);
    let n = p.len().min(grad.len()).min(m.len()).min(v.len());
    let (p, grad, m, v) = (&mut p[..n], &grad[..n], &mut m[..n], &mut v[..n]);
    for i in 0..n {
        let gi = if wd != 0.0 {
            p[i].mul_add(wd, grad[i])
        } else {
            grad[i]
        };
        let m = &mut m[i];
        *m = (gi - *m).mul_add(w1, *m);
        let v = &mut v[i];
        *v = (one_m_b2 * gi).mul_add(gi, *v * b2);
        let denom = v.sqrt() / bc2_sqrt + eps;
        p[i] += (step_size * *m) / denom;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_step_moves_by_lr_in_the_gradient_sign_then_decays() {
        // Adam's first update is lr·g/(|g| + eps) ≈ ±lr for |g| ≫ eps.
        let cfg = AdamConfig::default();
        let mut st = AdamState {
            exp_avg: vec![0.0; 3],
            exp_avg_sq: vec![0.0; 3],
            step: 0,
        };
        let mut p = [1.0f32, 1.0, 1.0];
        update(&cfg, 1e-3, &mut p, &[0.5, -2.0, 0.0], &mut st);
        assert_eq!(st.step, 1);
        assert!((p[0] - 0.999).abs() < 1e-6, "{p:?}");
        assert!((p[1] - 1.001).abs() < 1e-6, "{p:?}");
        // A zero gradient still decays the weight by wd·p: a step of lr·(1e-10)/(1e-10 + 1e-8).
        assert!(p[2] < 1.0 && p[2] > 1.0 - 2e-5, "{p:?}");
        // Second step with the same gradient: m and v are bias-corrected, so again ≈ lr.
        update(&cfg, 1e-3, &mut p, &[0.5, -2.0, 0.0], &mut st);
        assert!((p[0] - 0.998).abs() < 2e-6, "{p:?}");
    }

    fn plain_loop(k: &Coefficients, p: &mut [f32], grad: &[f32], m: &mut [f32], v: &mut [f32]) {
        for i in 0..p.len() {
            let gi = p[i].mul_add(k.wd, grad[i]);
            m[i] = (gi - m[i]).mul_add(k.w1, m[i]);
            v[i] = (k.one_m_b2 * gi).mul_add(gi, v[i] * k.b2);
            p[i] += (k.step_size * m[i]) / (v[i].sqrt() / k.bc2_sqrt + k.eps);
        }
    }

    #[test]
    fn the_vectorised_update_is_the_scalar_one_bit_for_bit() {
        let cfg = AdamConfig::default();
        let n = 1037;
        let val = |i: usize, s: f32| ((i as f32 * s).sin() * 3.0).powi(3);
        let grads: Vec<Vec<f32>> = (0..3)
            .map(|t| (0..n).map(|i| val(i + t, 0.37)).collect())
            .collect();
        let mut p1: Vec<f32> = (0..n).map(|i| val(i, 0.11)).collect();
        let mut p2 = p1.clone();
        let new_state = || AdamState {
            exp_avg: vec![0.0; n],
            exp_avg_sq: vec![0.0; n],
            step: 0,
        };
        let (mut s1, mut s2) = (new_state(), new_state());
        for g in &grads {
            update(&cfg, 1e-3, &mut p1, g, &mut s1);
            // The update written out again, compiled for the baseline CPU only.
            s2.step += 1;
            let k = Coefficients::new(&cfg, 1e-3, s2.step);
            plain_loop(&k, &mut p2, g, &mut s2.exp_avg, &mut s2.exp_avg_sq);
        }
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&p1), bits(&p2));
        assert_eq!(bits(&s1.exp_avg), bits(&s2.exp_avg));
        assert_eq!(bits(&s1.exp_avg_sq), bits(&s2.exp_avg_sq));
    }
}
