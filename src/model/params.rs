//! Weights by checkpoint key name (Appendix A of the model doc), with shape checks.
//!
//! [`load_params`] is the single place that reads a weight file (through the checkpoint
//! loader [`WeightStore`]).

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Tensor};

use super::error::{ModelError, Result};
use super::weights::WeightStore;

/// Name → tensor map, f32 on the CPU.
pub struct Params {
    map: HashMap<String, Tensor>,
}

/// BatchNorm epsilon (PyTorch default, used by every BN of the model).
pub const BN_EPS: f64 = 1e-5;

impl Params {
    pub fn from_map(map: HashMap<String, Tensor>) -> Self {
        Self { map }
    }

    /// A tensor by exact key, checked against the architecture's shape, as f32.
    pub fn get(&self, name: &str, shape: &[usize]) -> Result<Tensor> {
        let t = self
            .map
            .get(name)
            .ok_or_else(|| ModelError::MissingWeight(name.to_string()))?;
        if t.dims() != shape {
            return Err(ModelError::WeightShape {
                name: name.to_string(),
                expected: shape.to_vec(),
                got: t.dims().to_vec(),
            });
        }
        Ok(t.to_dtype(DType::F32)?)
    }

    /// A tensor as a flat f32 vector.
    pub fn vec(&self, name: &str, shape: &[usize]) -> Result<Vec<f32>> {
        Ok(self.get(name, shape)?.flatten_all()?.to_vec1::<f32>()?)
    }

    pub fn keys(&self) -> impl Iterator<Item = &String> {
        self.map.keys()
    }
}

/// Read a weight file (the original `.t7`/`.pt` zip-pickle or safetensors, detected by
/// content) through [`WeightStore`], checked against the architecture: missing, unexpected
/// or mis-shaped keys are an error naming them, unless `allow_partial`.
pub fn load_params(path: &Path, allow_partial: bool) -> Result<Params> {
    let store = WeightStore::load_checked(path, allow_partial)?;
    Params::from_store(&store)
}

impl Params {
    /// Every tensor of a loaded store.
    pub fn from_store(store: &WeightStore) -> Result<Self> {
        let mut map = HashMap::new();
        for k in store.keys() {
            if let Some(t) = store.tensor(k) {
                map.insert(k.to_string(), t.clone());
            }
        }
        Ok(Self::from_map(map))
    }
}
