//! The file formats a [`WeightStore`](super::WeightStore) reads: detection by content, the
//! PyTorch zip-pickle `torch.save` archive (storages with CRC and size checks, strided views
//! gathered) and safetensors.

use std::collections::HashMap;
use std::fmt;
use std::io::{Cursor, Read};
use std::path::Path;

use candle_core::{Device, Tensor};

use super::{fmt_shape, pickle, WeightFormat, WeightsError};

/// The format by magic bytes, or why the content is neither.
pub fn detect_format(bytes: &[u8]) -> Result<WeightFormat, String> {
    if bytes.starts_with(b"PK\x03\x04") || bytes.starts_with(b"PK\x05\x06") {
        return Ok(WeightFormat::PyTorchZip);
    }
    if bytes.len() >= 9 {
        let mut n = [0u8; 8];
        n.copy_from_slice(&bytes[..8]);
        let n = u64::from_le_bytes(n);
        if bytes[8] == b'{' && n >= 2 && n <= (bytes.len() as u64 - 8) {
            return Ok(WeightFormat::SafeTensors);
        }
        if bytes[8] == b'{' {
            return Err(format!(
                "safetensors header claims {n} bytes but the file has {}: truncated?",
                bytes.len()
            ));
        }
    }
    if bytes.is_empty() {
        return Err("the file is empty".into());
    }
    if bytes.len() >= 2 && bytes[0] == 0x80 && bytes[1] <= 5 {
        return Err(
            "a bare pickle: PyTorch's legacy (pre-1.6) format is not supported; \
                    re-save it with torch.save(..., _use_new_zipfile_serialization=True)"
                .into(),
        );
    }
    Err("neither a PyTorch zip checkpoint (no ZIP signature) nor safetensors".into())
}

fn corrupt(path: &Path, format: WeightFormat, reason: impl fmt::Display) -> WeightsError {
    WeightsError::Corrupt {
        path: path.into(),
        format,
        reason: reason.to_string(),
    }
}

fn bad_tensor(path: &Path, key: &str, reason: impl fmt::Display) -> WeightsError {
    WeightsError::BadTensor {
        path: path.into(),
        key: key.into(),
        reason: reason.to_string(),
    }
}

/// Read a `torch.save` zip: tensor descriptions from `data.pkl`, then each storage record,
/// in `state_dict` order. Also returns the distinct storage location tags, in first-seen order.
/// Named tensors in file order.
pub(super) type Tensors = Vec<(String, Tensor)>;

pub(super) fn read_pytorch_zip(
    path: &Path,
    bytes: &[u8],
) -> Result<(Tensors, Vec<String>), WeightsError> {
    const FMT: WeightFormat = WeightFormat::PyTorchZip;
    let mut zip = zip::ZipArchive::new(Cursor::new(bytes)).map_err(|e| corrupt(path, FMT, e))?;
    let names: Vec<String> = zip
        .file_names()
        .map(|n| n.map(|n| n.into_owned()))
        .collect::<Result<_, _>>()
        .map_err(|e| corrupt(path, FMT, e))?;
    // Records are found by suffix: the top folder is the file stem at save time.
    let pkl: Vec<&String> = names
        .iter()
        .filter(|n| n.ends_with("/data.pkl") || n.as_str() == "data.pkl")
        .collect();
    let pkl_name = match pkl.as_slice() {
        [one] => (*one).clone(),
        [] => {
            return Err(corrupt(
                path,
                FMT,
                "no data.pkl record: not a torch.save archive",
            ))
        }
        _ => {
            return Err(corrupt(
                path,
                FMT,
                format!("several data.pkl records: {pkl:?}"),
            ))
        }
    };
    let prefix = &pkl_name[..pkl_name.len() - "data.pkl".len()];
    let mut read_record = |name: &str| -> Result<Vec<u8>, String> {
        let mut rec = zip
            .by_name(name)
            .map_err(|e| format!("record {name}: {e}"))?;
        // A stored record cannot be larger than the archive; do not trust the header further.
        let mut buf = Vec::with_capacity(usize::try_from(rec.size()).unwrap_or(0).min(bytes.len()));
        // Reading to the end makes the zip reader verify the record's CRC-32.
        rec.read_to_end(&mut buf)
            .map_err(|e| format!("record {name}: {e}"))?;
        Ok(buf)
    };
    let order_name = format!("{prefix}byteorder");
    if names.contains(&order_name) {
        let order = read_record(&order_name).map_err(|e| corrupt(path, FMT, e))?;
        if order.trim_ascii() != b"little" {
            return Err(corrupt(
                path,
                FMT,
                format!(
                    "byte order {:?} is not supported",
                    String::from_utf8_lossy(&order)
                ),
            ));
        }
    }
    let pkl_bytes = read_record(&pkl_name).map_err(|e| corrupt(path, FMT, e))?;
    let records = pickle::read_state_dict(&pkl_bytes).map_err(|e| corrupt(path, FMT, e))?;

    let mut storages: HashMap<String, Vec<u8>> = HashMap::new();
    let mut locations: Vec<String> = Vec::new();
    let mut out = Vec::with_capacity(records.len());
    for rec in records {
        let rec_name = format!("{prefix}data/{}", rec.storage_key);
        if !storages.contains_key(&rec_name) {
            let buf = read_record(&rec_name).map_err(|e| bad_tensor(path, &rec.name, e))?;
            storages.insert(rec_name.clone(), buf);
        }
        if !locations.contains(&rec.location) {
            locations.push(rec.location.clone());
        }
        let tensor = tensor_from_storage(&storages[&rec_name], &rec_name, &rec)
            .map_err(|reason| bad_tensor(path, &rec.name, reason))?;
        out.push((rec.name, tensor));
    }
    Ok((out, locations))
}

/// Gather a (possibly strided) view out of a raw little-endian storage.
pub(super) fn tensor_from_storage(
    storage: &[u8],
    rec_name: &str,
    rec: &pickle::TensorRecord,
) -> Result<Tensor, String> {
    let es = rec.dtype.size_in_bytes();
    let need = rec
        .storage_numel
        .checked_mul(es)
        .ok_or("storage size overflows")?;
    if storage.len() < need {
        return Err(format!(
            "storage record {rec_name} holds {} bytes, the {}-element {:?} storage needs {need}",
            storage.len(),
            rec.storage_numel,
            rec.dtype
        ));
    }
    let (dims, stride, offset) = (&rec.size, &rec.stride, rec.offset);
    let numel = dims
        .iter()
        .try_fold(1usize, |a, &d| a.checked_mul(d))
        .ok_or("tensor size overflows")?;
    if numel > rec.storage_numel {
        // Only an overlapping (expanded, stride-0) view can be larger than its storage; a
        // state_dict never holds one, and a damaged size must not trigger a huge allocation.
        return Err(format!(
            "a view of size {} has more elements than its {}-element storage",
            fmt_shape(dims),
            rec.storage_numel
        ));
    }
    let data: Vec<u8> = if numel == 0 {
        Vec::new()
    } else {
        // The largest element index the view touches must lie inside the storage.
        let last = dims
            .iter()
            .zip(stride)
            .try_fold(offset, |a, (&d, &s)| {
                (d - 1).checked_mul(s).and_then(|x| x.checked_add(a))
            })
            .ok_or("view extent overflows")?;
        if last >= rec.storage_numel {
            return Err(format!(
                "view (size {}, stride {:?}, offset {offset}) reaches element {last} of a {}-element storage",
                fmt_shape(dims),
                stride,
                rec.storage_numel
            ));
        }
        let contiguous = {
            let mut expect = 1;
            dims.iter().zip(stride).rev().all(|(&d, &s)| {
                let ok = d == 1 || s == expect;
                expect *= d;
                ok
            })
        };
        if contiguous {
            storage[offset * es..(offset + numel) * es].to_vec()
        } else {
            let mut data = Vec::with_capacity(numel * es);
            let mut idx = vec![0usize; dims.len()];
            for _ in 0..numel {
                let e = offset + idx.iter().zip(stride).map(|(&i, &s)| i * s).sum::<usize>();
                data.extend_from_slice(&storage[e * es..(e + 1) * es]);
                for d in (0..dims.len()).rev() {
                    idx[d] += 1;
                    if idx[d] < dims[d] {
                        break;
                    }
                    idx[d] = 0;
                }
            }
            data
        }
    };
    Tensor::from_raw_buffer(&data, rec.dtype, dims, &Device::Cpu).map_err(|e| e.to_string())
}

pub(super) fn read_safetensors(
    path: &Path,
    bytes: &[u8],
) -> Result<Vec<(String, Tensor)>, WeightsError> {
    use candle_core::safetensors::Load;
    const FMT: WeightFormat = WeightFormat::SafeTensors;
    let st = safetensors::SafeTensors::deserialize(bytes).map_err(|e| corrupt(path, FMT, e))?;
    let (_, meta) =
        safetensors::SafeTensors::read_metadata(bytes).map_err(|e| corrupt(path, FMT, e))?;
    let mut out = Vec::with_capacity(st.len());
    for name in meta.offset_keys() {
        let view = st.tensor(&name).map_err(|e| bad_tensor(path, &name, e))?;
        let t = view
            .load(&Device::Cpu)
            .map_err(|e| bad_tensor(path, &name, e))?;
        out.push((name, t));
    }
    Ok(out)
}
