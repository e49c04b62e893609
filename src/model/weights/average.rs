//! Checkpoint averaging (`ratrack-model average`): the element-wise mean of several weight
//! files of one architecture.
//!
//! Why: a training step here is one frame pair (batch size 1), so the weights at the end of an
//! epoch carry the noise of its last few hundred steps; the synthetic model's held-out F1 swung
//! by several points from one epoch to the next. Averaging the end points of consecutive runs
//! of one trajectory (each run started from the previous one's weights, so they share a basin)
//! removes much of that noise, as checkpoint averaging does in machine translation and SWA does
//! for SGD. It is not meaningful for independently initialised networks.
//!
//! Rules, so that the result is well defined and the same bytes every time:
//! * every input has the same keys, dtypes and shapes (else an error naming the file and key);
//! * a floating-point tensor becomes the mean of the inputs, summed in f64 in input order and
//!   rounded once to its dtype;
//! * the BatchNorm running statistics (`running_mean`, `running_var`) are floating-point
//!   buffers and are averaged like the parameters. This approximates, and does not equal, the
//!   statistics the averaged network would measure (SWA re-estimates them on data); the
//!   averaged model is validated as it is;
//! * an integer tensor (`num_batches_tracked`, unused in eval mode) takes the largest value of
//!   the inputs;
//! * the output is checked finite, read back, and written atomically, in the format its
//!   extension names ([`OutputFormat::for_path`]).

use std::path::{Path, PathBuf};

use candle_core::DType;

use super::{ArchReport, OutputFormat, WeightFormat, WeightStore, WeightsError};
use crate::model::arch::Architecture;

/// What [`average_checkpoints`] did.
#[derive(Clone, Debug)]
pub struct Averaging {
    pub inputs: usize,
    pub tensors: usize,
    /// Tensors averaged (floating point); the rest are integer buffers (their maximum).
    pub averaged: usize,
    pub output_format: OutputFormat,
    pub bytes_written: usize,
    /// The architecture check of the first input.
    pub report: ArchReport,
}

/// The mean of `stores` (at least one), by the rules of the [module](self). The result keeps
/// the first store's tensor order; `label` names it in errors.
pub fn average_stores(
    stores: &[WeightStore],
    label: impl Into<PathBuf>,
) -> Result<WeightStore, WeightsError> {
    let label = label.into();
    let Some(first) = stores.first() else {
        return Err(WeightsError::Write {
            path: label,
            reason: "no checkpoint to average".into(),
        });
    };
    for other in &stores[1..] {
        for key in other.keys() {
            if !first.contains(key) {
                return Err(WeightsError::MissingKey {
                    path: first.path().into(),
                    key: key.into(),
                });
            }
        }
    }
    let bad = |path: &Path, key: &str, e: candle_core::Error| WeightsError::BadTensor {
        path: path.into(),
        key: key.into(),
        reason: e.to_string(),
    };
    let mut tensors = Vec::with_capacity(first.len());
    for (key, t0) in &first.tensors {
        // Floats are summed in f64, integer buffers compared as i64.
        let float = t0.dtype().is_float();
        let wide = if float { DType::F64 } else { DType::I64 };
        let mut sum = t0.to_dtype(wide).map_err(|e| bad(first.path(), key, e))?;
        for store in &stores[1..] {
            let t = store.tensor(key).ok_or_else(|| WeightsError::MissingKey {
                path: store.path().into(),
                key: key.clone(),
            })?;
            if t.dims() != t0.dims() {
                return Err(WeightsError::WrongShape {
                    path: store.path().into(),
                    key: key.clone(),
                    expected: t0.dims().to_vec(),
                    found: t.dims().to_vec(),
                });
            }
            if t.dtype() != t0.dtype() {
                return Err(WeightsError::BadTensor {
                    path: store.path().into(),
                    key: key.clone(),
                    reason: format!(
                        "dtype {:?}, but {:?} in {}",
                        t.dtype(),
                        t0.dtype(),
                        first.path().display()
                    ),
                });
            }
            let t = t.to_dtype(wide).map_err(|e| bad(store.path(), key, e))?;
            sum = if float { sum.add(&t) } else { sum.maximum(&t) }
                .map_err(|e| bad(store.path(), key, e))?;
        }
        let mean = if float {
            (sum / stores.len() as f64).and_then(|m| m.to_dtype(t0.dtype()))
        } else {
            sum.to_dtype(t0.dtype())
        }
        .map_err(|e| bad(&label, key, e))?;
        tensors.push((key.clone(), mean));
    }
    let store = WeightStore::build(label, WeightFormat::InMemory, tensors)?;
    store.check_finite()?;
    Ok(store)
}

/// Average the weight files `inputs` (two or more, any format, each matching `arch` unless
/// `allow_partial`) into `output`, atomically, in `format`. Refuses an output that is one of
/// the inputs. What is encoded is decoded again and compared bitwise before it is written.
pub fn average_checkpoints(
    inputs: &[PathBuf],
    output: impl AsRef<Path>,
    format: OutputFormat,
    arch: &Architecture,
    allow_partial: bool,
) -> Result<Averaging, WeightsError> {
    let output = output.as_ref();
    if inputs.len() < 2 {
        return Err(WeightsError::Write {
            path: output.into(),
            reason: format!(
                "averaging needs two or more checkpoints, {} given",
                inputs.len()
            ),
        });
    }
    if let Some(input) = inputs.iter().find(|i| crate::util::same_file(i, output)) {
        return Err(WeightsError::SameFile {
            path: input.clone(),
        });
    }
    let stores = inputs
        .iter()
        .map(|input| WeightStore::load_checked_against(input, arch, allow_partial))
        .collect::<Result<Vec<_>, _>>()?;
    let report = stores[0].check(arch);
    // The mean keeps the first input's tensor order, so that input's format says whether the
    // order is a `state_dict`'s.
    let mean = average_stores(&stores, output)?;
    let averaged = mean
        .tensors
        .iter()
        .filter(|(_, t)| t.dtype().is_float())
        .count();
    let bytes_written =
        super::convert::write_verified(&mean, stores[0].format(), arch, output, format)?;
    Ok(Averaging {
        inputs: inputs.len(),
        tensors: mean.len(),
        averaged,
        output_format: format,
        bytes_written,
        report,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Tensor};

    fn store(label: &str, w: &[f32], n: i64) -> WeightStore {
        let d = Device::Cpu;
        WeightStore::from_tensors(
            label,
            vec![
                (
                    "a.weight".into(),
                    Tensor::from_slice(w, (w.len(),), &d).unwrap(),
                ),
                ("a.num_batches_tracked".into(), Tensor::new(n, &d).unwrap()),
            ],
        )
        .unwrap()
    }

    #[test]
    fn floats_are_averaged_and_integers_take_the_maximum() {
        let a = store("a", &[1.0, 2.0, -4.0], 7);
        let b = store("b", &[3.0, 2.0, 4.0], 9);
        let c = store("c", &[2.0, 5.0, 0.5], 8);
        let m = average_stores(&[a, b, c], "mean").unwrap();
        let w = m.tensor("a.weight").unwrap().to_vec1::<f32>().unwrap();
        assert_eq!(w, vec![2.0, 3.0, 0.5 / 3.0]);
        let n = m.tensor("a.num_batches_tracked").unwrap();
        assert_eq!(n.dtype(), DType::I64);
        assert_eq!(n.to_scalar::<i64>().unwrap(), 9);
    }

    #[test]
    fn the_mean_of_copies_is_the_copy() {
        let a = store("a", &[0.1, -7.25, 1e-8], 3);
        let m = average_stores(&[a.clone(), a.clone(), a.clone()], "mean").unwrap();
        assert_eq!(m.first_difference(&a), None);
    }

    #[test]
    fn mismatched_inputs_are_refused_by_name() {
        let a = store("a.safetensors", &[1.0, 2.0], 1);
        let b = store("b.safetensors", &[1.0, 2.0, 3.0], 1);
        let e = average_stores(&[a.clone(), b], "m")
            .unwrap_err()
            .to_string();
        assert!(e.contains("b.safetensors") && e.contains("a.weight"), "{e}");
        let extra = WeightStore::from_tensors(
            "c.safetensors",
            vec![("other".into(), Tensor::new(&[1f32], &Device::Cpu).unwrap())],
        )
        .unwrap();
        let e = average_stores(&[a, extra], "m").unwrap_err().to_string();
        assert!(e.contains("other"), "{e}");
        let e = average_stores(&[], "m").unwrap_err().to_string();
        assert!(e.contains("no checkpoint"), "{e}");
    }
}
