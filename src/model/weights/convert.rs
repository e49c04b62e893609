//! Converting any weight file to safetensors (`ratrack-model convert`).

use std::path::Path;

use super::formats::read_safetensors;
use super::{ArchReport, WeightFormat, WeightStore, WeightsError};
use crate::model::arch::Architecture;

/// What [`convert_to_safetensors`] did.
#[derive(Clone, Debug)]
pub struct Conversion {
    pub input_format: WeightFormat,
    pub tensors: usize,
    pub bytes_written: usize,
    /// The architecture check of the input (not ok only when partial files were allowed).
    pub report: ArchReport,
}

/// Convert any weight file to safetensors at `output`, atomically. Refuses an input that does
/// not match `arch` unless `allow_partial`. The encoded bytes are decoded again and compared
/// bitwise with the input before anything is written.
pub fn convert_to_safetensors(
    input: impl AsRef<Path>,
    output: impl AsRef<Path>,
    arch: &Architecture,
    allow_partial: bool,
) -> Result<Conversion, WeightsError> {
    let output = output.as_ref();
    let store = WeightStore::load(input)?;
    let report = store.ensure_matches(arch, allow_partial)?;
    let bytes = store.to_safetensors_bytes()?;
    let back = WeightStore::build(
        output.into(),
        WeightFormat::SafeTensors,
        read_safetensors(output, &bytes)?,
    )?;
    if let Some(diff) = store.first_difference(&back) {
        return Err(WeightsError::Write {
            path: output.into(),
            reason: format!("round trip failed: {diff}"),
        });
    }
    crate::util::write_atomic(output, &bytes).map_err(|e| WeightsError::Write {
        path: output.into(),
        reason: e.to_string(),
    })?;
    Ok(Conversion {
        input_format: store.format(),
        tensors: store.len(),
        bytes_written: bytes.len(),
        report,
    })
}
