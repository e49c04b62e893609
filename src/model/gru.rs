//! `nn.GRU(128, 128, num_layers=5)` (`fd_layer.torchGRU`) for a length-1 sequence, with
//! PyTorch's equations and gate order (r, z, n):
//! `r = σ(W_ir x + b_ir + W_hr h + b_hr)`, `z = σ(W_iz x + b_iz + W_hz h + b_hz)`,
//! `n = tanh(W_in x + b_in + r ⊙ (W_hn h + b_hn))`, `h' = (1 − z) ⊙ n + z ⊙ h`.

use super::classifier::sigmoid;
use super::error::Result;
use super::params::Params;

pub const HIDDEN: usize = 128;
pub const LAYERS: usize = 5;

struct GruLayer {
    w_ih: Vec<f32>,
    w_hh: Vec<f32>,
    b_ih: Vec<f32>,
    b_hh: Vec<f32>,
}

pub struct Gru {
    layers: Vec<GruLayer>,
}

fn matvec(w: &[f32], b: &[f32], x: &[f32]) -> Vec<f32> {
    let c = x.len();
    b.iter()
        .enumerate()
        .map(|(o, &bo)| {
            let row = &w[o * c..(o + 1) * c];
            row.iter().zip(x).map(|(a, b)| a * b).sum::<f32>() + bo
        })
        .collect()
}

impl Gru {
    pub fn load(p: &Params, prefix: &str) -> Result<Self> {
        let g = 3 * HIDDEN;
        let layers = (0..LAYERS)
            .map(|k| {
                Ok(GruLayer {
                    w_ih: p.vec(&format!("{prefix}.weight_ih_l{k}"), &[g, HIDDEN])?,
                    w_hh: p.vec(&format!("{prefix}.weight_hh_l{k}"), &[g, HIDDEN])?,
                    b_ih: p.vec(&format!("{prefix}.bias_ih_l{k}"), &[g])?,
                    b_hh: p.vec(&format!("{prefix}.bias_hh_l{k}"), &[g])?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self { layers })
    }

    /// One time step. `h` is `(5, 128)` row-major and is updated in place; returns the
    /// top layer's output (= the new `h[4]`).
    pub fn step(&self, x: &[f32], h: &mut [f32]) -> Vec<f32> {
        let mut input = x.to_vec();
        for (k, l) in self.layers.iter().enumerate() {
            let hk = &mut h[k * HIDDEN..(k + 1) * HIDDEN];
            let gi = matvec(&l.w_ih, &l.b_ih, &input);
            let gh = matvec(&l.w_hh, &l.b_hh, hk);
            let mut out = vec![0f32; HIDDEN];
            for c in 0..HIDDEN {
                let r = sigmoid(gi[c] + gh[c]);
                let z = sigmoid(gi[HIDDEN + c] + gh[HIDDEN + c]);
                let n = (gi[2 * HIDDEN + c] + r * gh[2 * HIDDEN + c]).tanh();
                out[c] = (1.0 - z) * n + z * hk[c];
            }
            hk.copy_from_slice(&out);
            input = out;
        }
        input
    }
}
