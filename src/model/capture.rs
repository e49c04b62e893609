//! Named intermediate tensors of a forward pass, in the golden files' layout (channels-first,
//! batch dimension dropped), for parity checks.

use std::collections::BTreeMap;

use super::dense::Mat;
use super::error::Result;

#[derive(Clone, Debug, PartialEq)]
pub enum CapData {
    F32(Vec<f32>),
    I64(Vec<i64>),
}

#[derive(Clone, Debug, PartialEq)]
pub struct Captured {
    pub shape: Vec<usize>,
    pub data: CapData,
}

/// `frame{k}.<name>` → tensor. Collecting is only done when a capture is passed in, so a
/// normal forward pass pays nothing for it.
#[derive(Default, Debug)]
pub struct Capture {
    pub tensors: BTreeMap<String, Captured>,
    /// Also record the step-level internals (`pc1_sa*`, `pc1_fp*`, `cost_p2p`, `knn_*`).
    pub internals: bool,
}

impl Capture {
    pub fn new(internals: bool) -> Self {
        Self { tensors: BTreeMap::new(), internals }
    }

    pub fn f32(&mut self, name: String, shape: Vec<usize>, data: Vec<f32>) {
        self.tensors.insert(name, Captured { shape, data: CapData::F32(data) });
    }

    pub fn i64(&mut self, name: String, shape: Vec<usize>, data: Vec<i64>) {
        self.tensors.insert(name, Captured { shape, data: CapData::I64(data) });
    }

    /// A `(rows, C)` tensor stored transposed as `(C, rows)`.
    pub fn channels_first(&mut self, name: String, t: &Mat) -> Result<()> {
        let (r, c) = (t.rows, t.cols);
        let data = (0..c).flat_map(|ch| (0..r).map(move |i| (ch, i))).map(|(ch, i)| t.data[i * c + ch]).collect();
        self.f32(name, vec![c, r], data);
        Ok(())
    }

    pub fn contains(&self, name: &str) -> bool {
        self.tensors.contains_key(name)
    }
}

pub fn idx_i64(v: &[usize]) -> Vec<i64> {
    v.iter().map(|&i| i as i64).collect()
}
