//! Checkpoint loading (PyTorch zip-pickle and safetensors) and architecture checks.
//!
//! [`WeightStore::load`] reads a whole `state_dict` into CPU tensors, detecting the format by
//! content, not by extension (the original checkpoint is called `.t7` but is a PyTorch zip):
//!
//! * a ZIP archive is a `torch.save` file: `<stem>/data.pkl` describes the tensors and
//!   `<stem>/data/<key>` holds each storage. [`pickle`] interprets the pickle (the tensors in
//!   true `state_dict` order; any storage location tag, so checkpoints saved from `cuda:0` load
//!   on a CPU-only machine; 0-d tensors; `LongStorage`; the `OrderedDict` whose `_metadata` is
//!   set through BUILD). candle's own `candle_core::pickle` reader is not used because it
//!   reverses the order of the entries (see [`pickle`]). Each storage record is read once with
//!   its CRC verified and its size checked against the storage's element count, and strided
//!   views are gathered.
//! * anything else whose first 8 bytes are a plausible little-endian header length followed by
//!   `{` is read as safetensors.
//!
//! [`WeightStore::to_t7_bytes`] / [`WeightStore::save_t7`] write the original format back (see
//! [`t7`] for the layout), and [`WeightStore::to_safetensors_bytes`] /
//! [`WeightStore::save_safetensors`] write safetensors; [`convert_checkpoint`] does either for
//! `ratrack-model convert`; [`average_checkpoints`] averages several checkpoints for
//! `ratrack-model average`.
//!
//! Unlike the original's `load_state_dict(strict=False)`, nothing is ignored silently:
//! [`WeightStore::check`] lists missing, unexpected and mis-shaped keys by name, and
//! [`WeightStore::load_checked`] refuses a mismatching file unless partial loading is allowed.

use std::collections::HashMap;
use std::fmt;
use std::path::{Path, PathBuf};

use candle_core::{DType, Tensor};

use super::arch::Architecture;

mod average;
mod convert;
mod formats;
pub mod pickle;
mod report;
pub mod t7;

pub use average::{average_checkpoints, average_stores, Averaging};
pub use convert::{convert_checkpoint, convert_to_safetensors, Conversion, OutputFormat};
pub use formats::detect_format;
use formats::{read_pytorch_zip, read_safetensors};
pub use report::{fmt_shape, ArchReport, Mismatch, TensorInfo};

/// The on-disk formats [`WeightStore::load`] understands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WeightFormat {
    /// `torch.save(state_dict)`: a ZIP with a pickled `OrderedDict` and raw storages.
    PyTorchZip,
    SafeTensors,
    /// Built in memory with [`WeightStore::from_tensors`].
    InMemory,
}

impl fmt::Display for WeightFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            WeightFormat::PyTorchZip => "PyTorch zip-pickle",
            WeightFormat::SafeTensors => "safetensors",
            WeightFormat::InMemory => "in-memory",
        })
    }
}

/// Everything that can go wrong reading or using a weight file. Every variant names the file,
/// and the key where one is involved.
#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: not a weight file: {reason}", path.display())]
    UnknownFormat { path: PathBuf, reason: String },
    #[error("{}: corrupt or truncated {format} file: {reason}", path.display())]
    Corrupt {
        path: PathBuf,
        format: WeightFormat,
        reason: String,
    },
    #[error("{}: tensor {key}: {reason}", path.display())]
    BadTensor {
        path: PathBuf,
        key: String,
        reason: String,
    },
    #[error("{}: key {key} stored twice", path.display())]
    DuplicateKey { path: PathBuf, key: String },
    #[error("{}: no tensor named {key}", path.display())]
    MissingKey { path: PathBuf, key: String },
    #[error("{}: tensor {key} is {dtype:?}, not a floating-point tensor", path.display())]
    NotFloat {
        path: PathBuf,
        key: String,
        dtype: DType,
    },
    #[error("{}: tensor {key} has shape {}, expected {}", path.display(), fmt_shape(found), fmt_shape(expected))]
    WrongShape {
        path: PathBuf,
        key: String,
        expected: Vec<usize>,
        found: Vec<usize>,
    },
    #[error("{}: does not match the architecture (pass --allow-partial to use it anyway): {report}", path.display())]
    ArchMismatch {
        path: PathBuf,
        report: Box<ArchReport>,
    },
    #[error("{}: cannot write: {reason}", path.display())]
    Write { path: PathBuf, reason: String },
    /// A conversion or average whose output is one of its inputs (it would be replaced).
    #[error("{}: the output is an input file; write the output to another path", path.display())]
    SameFile { path: PathBuf },
}

/// A loaded `state_dict`: named CPU tensors in file order.
#[derive(Clone, Debug)]
pub struct WeightStore {
    path: PathBuf,
    format: WeightFormat,
    tensors: Vec<(String, Tensor)>,
    index: HashMap<String, usize>,
    locations: Vec<String>,
}

impl WeightStore {
    /// Load every tensor of a PyTorch zip-pickle `state_dict` or a safetensors file, detected
    /// by content.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, WeightsError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|source| WeightsError::Io {
            path: path.into(),
            source,
        })?;
        let store = match detect_format(&bytes) {
            Ok(WeightFormat::PyTorchZip) => {
                let (tensors, locations) = read_pytorch_zip(path, &bytes)?;
                let mut store = Self::build(path.into(), WeightFormat::PyTorchZip, tensors)?;
                store.locations = locations;
                store
            }
            Ok(_) => {
                let tensors = read_safetensors(path, &bytes)?;
                Self::build(path.into(), WeightFormat::SafeTensors, tensors)?
            }
            Err(reason) => {
                return Err(WeightsError::UnknownFormat {
                    path: path.into(),
                    reason,
                })
            }
        };
        store.check_finite()?;
        Ok(store)
    }

    /// Refuse a floating-point tensor holding NaN or ±inf (a diverged or corrupt checkpoint
    /// would otherwise run and print garbage), naming the key and the first bad element.
    fn check_finite(&self) -> Result<(), WeightsError> {
        for (key, t) in &self.tensors {
            if !t.dtype().is_float() {
                continue;
            }
            let bad = t
                .to_dtype(candle_core::DType::F64)
                .and_then(|t| t.flatten_all())
                .and_then(|t| t.to_vec1::<f64>())
                .map_err(|e| WeightsError::BadTensor {
                    path: self.path.clone(),
                    key: key.clone(),
                    reason: e.to_string(),
                })?
                .iter()
                .position(|v| !v.is_finite());
            if let Some(i) = bad {
                return Err(WeightsError::BadTensor {
                    path: self.path.clone(),
                    key: key.clone(),
                    reason: format!("element {i} is not finite (NaN or inf)"),
                });
            }
        }
        Ok(())
    }

    /// [`load`](Self::load), then [`check`](Self::check) against `Track4D`: a mismatch is an
    /// [`WeightsError::ArchMismatch`] unless `allow_partial`. Call `check` on the result for the
    /// report (to warn about what was allowed).
    pub fn load_checked(path: impl AsRef<Path>, allow_partial: bool) -> Result<Self, WeightsError> {
        Self::load_checked_against(path, &Architecture::track4d(), allow_partial)
    }

    /// [`load_checked`](Self::load_checked) against any architecture.
    pub fn load_checked_against(
        path: impl AsRef<Path>,
        arch: &Architecture,
        allow_partial: bool,
    ) -> Result<Self, WeightsError> {
        let store = Self::load(path)?;
        store.ensure_matches(arch, allow_partial)?;
        Ok(store)
    }

    /// A store from tensors built in memory (tests, synthetic weights); `label` stands in for
    /// the file name in errors.
    pub fn from_tensors(
        label: impl Into<PathBuf>,
        tensors: Vec<(String, Tensor)>,
    ) -> Result<Self, WeightsError> {
        Self::build(label.into(), WeightFormat::InMemory, tensors)
    }

    fn build(
        path: PathBuf,
        format: WeightFormat,
        tensors: Vec<(String, Tensor)>,
    ) -> Result<Self, WeightsError> {
        let mut index = HashMap::with_capacity(tensors.len());
        for (i, (name, _)) in tensors.iter().enumerate() {
            if index.insert(name.clone(), i).is_some() {
                return Err(WeightsError::DuplicateKey {
                    path,
                    key: name.clone(),
                });
            }
        }
        Ok(Self {
            path,
            format,
            tensors,
            index,
            locations: Vec::new(),
        })
    }

    /// Err([`WeightsError::ArchMismatch`]) if the store does not match `arch`, unless
    /// `allow_partial`.
    pub fn ensure_matches(
        &self,
        arch: &Architecture,
        allow_partial: bool,
    ) -> Result<ArchReport, WeightsError> {
        let report = self.check(arch);
        if report.is_ok() || allow_partial {
            Ok(report)
        } else {
            Err(WeightsError::ArchMismatch {
                path: self.path.clone(),
                report: Box::new(report),
            })
        }
    }

    /// The file this store was read from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn format(&self) -> WeightFormat {
        self.format
    }

    /// The distinct storage location tags of a PyTorch file (`cpu`, `cuda:0`, ...), in
    /// first-seen order; empty for other formats. Informational: every tensor is loaded to
    /// host memory whatever its tag.
    pub fn storage_locations(&self) -> &[String] {
        &self.locations
    }

    pub fn len(&self) -> usize {
        self.tensors.len()
    }

    pub fn is_empty(&self) -> bool {
        self.tensors.is_empty()
    }

    pub fn contains(&self, name: &str) -> bool {
        self.index.contains_key(name)
    }

    /// Keys in file order: `state_dict` order for a PyTorch file, data-offset order for
    /// safetensors.
    pub fn keys(&self) -> impl Iterator<Item = &str> {
        self.tensors.iter().map(|(n, _)| n.as_str())
    }

    /// Name, shape and dtype of every tensor, in file order.
    pub fn info(&self) -> Vec<TensorInfo> {
        self.tensors
            .iter()
            .map(|(name, t)| TensorInfo {
                name: name.clone(),
                shape: t.dims().to_vec(),
                dtype: t.dtype(),
            })
            .collect()
    }

    /// The tensor as stored (any dtype), or None.
    pub fn tensor(&self, name: &str) -> Option<&Tensor> {
        self.index.get(name).map(|&i| &self.tensors[i].1)
    }

    /// The named tensor as f32 on the CPU. Other float dtypes are converted; integer tensors
    /// (`num_batches_tracked`) are refused, since no layer computes with them.
    pub fn get(&self, name: &str) -> Result<Tensor, WeightsError> {
        let t = self.tensor(name).ok_or_else(|| WeightsError::MissingKey {
            path: self.path.clone(),
            key: name.into(),
        })?;
        match t.dtype() {
            DType::F32 => Ok(t.clone()),
            DType::F64 | DType::F16 | DType::BF16 => {
                t.to_dtype(DType::F32).map_err(|e| WeightsError::BadTensor {
                    path: self.path.clone(),
                    key: name.into(),
                    reason: e.to_string(),
                })
            }
            dtype => Err(WeightsError::NotFloat {
                path: self.path.clone(),
                key: name.into(),
                dtype,
            }),
        }
    }

    /// [`get`](Self::get), checking the shape: a layer asks for exactly what it needs.
    pub fn get_with_shape(&self, name: &str, shape: &[usize]) -> Result<Tensor, WeightsError> {
        let t = self.get(name)?;
        if t.dims() != shape {
            return Err(WeightsError::WrongShape {
                path: self.path.clone(),
                key: name.into(),
                expected: shape.to_vec(),
                found: t.dims().to_vec(),
            });
        }
        Ok(t)
    }

    /// Compare with `arch`: missing, unexpected and mis-shaped (or mis-typed) keys, by name.
    pub fn check(&self, arch: &Architecture) -> ArchReport {
        let mut missing = Vec::new();
        let mut mismatched = Vec::new();
        let mut matched = 0;
        for spec in arch.params() {
            match self.tensor(&spec.name) {
                None => missing.push(spec.clone()),
                Some(t) if t.dims() == spec.shape.as_slice() && t.dtype() == spec.dtype => {
                    matched += 1
                }
                Some(t) => mismatched.push(Mismatch {
                    name: spec.name.clone(),
                    expected_shape: spec.shape.clone(),
                    expected_dtype: spec.dtype,
                    found_shape: t.dims().to_vec(),
                    found_dtype: t.dtype(),
                }),
            }
        }
        let unexpected = self
            .info()
            .into_iter()
            .filter(|t| !arch.contains(&t.name))
            .collect();
        ArchReport {
            arch: arch.name().to_string(),
            missing,
            unexpected,
            mismatched,
            matched,
            expected: arch.len(),
        }
    }

    /// The safetensors encoding of every tensor (dtypes kept), with `{"format": "pt"}` metadata
    /// as Hugging Face files have. Deterministic: safetensors orders the data itself.
    pub fn to_safetensors_bytes(&self) -> Result<Vec<u8>, WeightsError> {
        let meta = HashMap::from([("format".to_string(), "pt".to_string())]);
        safetensors::serialize(
            self.tensors.iter().map(|(n, t)| (n.as_str(), t)),
            Some(meta),
        )
        .map_err(|e| WeightsError::Write {
            path: self.path.clone(),
            reason: e.to_string(),
        })
    }

    /// Write every tensor to `dest` as safetensors, atomically (a temporary file renamed into
    /// place, so a failure never leaves a partial file).
    pub fn save_safetensors(&self, dest: impl AsRef<Path>) -> Result<(), WeightsError> {
        let dest = dest.as_ref();
        let bytes = self.to_safetensors_bytes()?;
        crate::util::write_atomic(dest, &bytes).map_err(|e| WeightsError::Write {
            path: dest.into(),
            reason: e.to_string(),
        })
    }
}

impl WeightStore {
    /// The PyTorch zip-pickle encoding, as `torch.save(state_dict, "<archive_name>.t7")` writes
    /// it (the format of the original `model.last.t7`), tensors in store order under the top
    /// folder `archive_name` (PyTorch uses the file name less its extension:
    /// [`t7::t7_archive_name`]). Dtypes are kept (`num_batches_tracked` stays a `LongStorage`);
    /// every storage is tagged `cpu`. Deterministic: the same tensors and name give the same
    /// bytes.
    pub fn to_t7_bytes(&self, archive_name: &str) -> Result<Vec<u8>, WeightsError> {
        t7::t7_bytes(&self.tensors, archive_name).map_err(|reason| WeightsError::Write {
            path: self.path.clone(),
            reason,
        })
    }

    /// Write every tensor to `dest` in the PyTorch zip-pickle format ([`to_t7_bytes`] with the
    /// archive named after `dest`), atomically.
    ///
    /// [`to_t7_bytes`]: Self::to_t7_bytes
    pub fn save_t7(&self, dest: impl AsRef<Path>) -> Result<(), WeightsError> {
        let dest = dest.as_ref();
        let bytes = t7::t7_bytes(&self.tensors, &t7::t7_archive_name(dest)).map_err(|reason| {
            WeightsError::Write {
                path: dest.into(),
                reason,
            }
        })?;
        crate::util::write_atomic(dest, &bytes).map_err(|e| WeightsError::Write {
            path: dest.into(),
            reason: e.to_string(),
        })
    }

    /// The same store with its tensors in `arch` order (a PyTorch `state_dict`'s order), the
    /// keys `arch` does not know after them in their current order. Used before writing a file
    /// read from safetensors, whose order is by data offset.
    pub fn in_order_of(&self, arch: &Architecture) -> WeightStore {
        let mut tensors = self.tensors.clone();
        // Stable: unknown keys keep their relative order.
        tensors.sort_by_key(|(name, _)| arch.position(name).unwrap_or(usize::MAX));
        let index = tensors
            .iter()
            .enumerate()
            .map(|(i, (n, _))| (n.clone(), i))
            .collect();
        WeightStore {
            path: self.path.clone(),
            format: self.format,
            tensors,
            index,
            locations: self.locations.clone(),
        }
    }

    /// The first difference from `other` (a key present in one only, or a different dtype,
    /// shape or byte content), or None when both hold bitwise-identical tensors under the same
    /// keys. Order does not matter.
    pub fn first_difference(&self, other: &WeightStore) -> Option<String> {
        use safetensors::View;
        for (name, a) in &self.tensors {
            let Some(b) = other.tensor(name) else {
                return Some(format!("key {name} is in {} only", self.path.display()));
            };
            if a.dtype() != b.dtype() || a.dims() != b.dims() {
                return Some(format!(
                    "key {name}: {} {:?} in {}, {} {:?} in {}",
                    fmt_shape(a.dims()),
                    a.dtype(),
                    self.path.display(),
                    fmt_shape(b.dims()),
                    b.dtype(),
                    other.path.display()
                ));
            }
            if a.data() != b.data() {
                return Some(format!("key {name}: the values differ"));
            }
        }
        other
            .keys()
            .find(|k| !self.contains(k))
            .map(|k| format!("key {k} is in {} only", other.path.display()))
    }

    /// The `inspect` listing: one line per tensor (name, shape, dtype) in `arch` order, then
    /// the keys `arch` does not know in file order, then a summary line.
    pub fn listing(&self, arch: &Architecture) -> String {
        let mut infos = self.info();
        // Stable sort: known keys by architecture position, unknown ones after, in file order.
        infos.sort_by_key(|t| arch.position(&t.name).unwrap_or(usize::MAX));
        let width = infos.iter().map(|t| t.name.len()).max().unwrap_or(0);
        let mut out = String::new();
        for t in &infos {
            out += &format!(
                "{:<width$}  {:<16}  {}\n",
                t.name,
                fmt_shape(&t.shape),
                t.dtype.as_str()
            );
        }
        let (mut floats, mut ints, mut bytes) = (0usize, 0usize, 0usize);
        for t in &infos {
            let n: usize = t.shape.iter().product();
            if t.dtype.is_float() {
                floats += n;
            } else {
                ints += n;
            }
            bytes += n * t.dtype.size_in_bytes();
        }
        let tags = if self.locations.is_empty() {
            String::new()
        } else {
            format!(", storages saved from {}", self.locations.join(", "))
        };
        out += &format!(
            "{}: {} format, {} tensors, {} float and {} integer elements, {} bytes of data{tags}\n",
            self.path.display(),
            self.format,
            infos.len(),
            floats,
            ints,
            bytes
        );
        out
    }
}

impl WeightStore {
    /// A view of the keys under `prefix` (`"pn_head.sa1"`), so that a layer asks for its own
    /// tensors by their local names; errors still name the full key.
    pub fn scope(&self, prefix: &str) -> WeightScope<'_> {
        WeightScope {
            store: self,
            prefix: prefix.to_string(),
        }
    }
}

/// The tensors of one module, addressed relative to its `state_dict` prefix.
#[derive(Clone, Debug)]
pub struct WeightScope<'a> {
    store: &'a WeightStore,
    prefix: String,
}

impl<'a> WeightScope<'a> {
    /// The full key of `name` in this scope.
    pub fn key(&self, name: &str) -> String {
        if self.prefix.is_empty() {
            name.to_string()
        } else {
            format!("{}.{name}", self.prefix)
        }
    }

    /// A nested scope: `store.scope("pn_head").sub("sa1")` is `store.scope("pn_head.sa1")`.
    pub fn sub(&self, name: &str) -> WeightScope<'a> {
        WeightScope {
            store: self.store,
            prefix: self.key(name),
        }
    }

    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    pub fn store(&self) -> &'a WeightStore {
        self.store
    }

    pub fn contains(&self, name: &str) -> bool {
        self.store.contains(&self.key(name))
    }

    /// [`WeightStore::get`] of the full key.
    pub fn get(&self, name: &str) -> Result<Tensor, WeightsError> {
        self.store.get(&self.key(name))
    }

    /// [`WeightStore::get_with_shape`] of the full key.
    pub fn get_with_shape(&self, name: &str, shape: &[usize]) -> Result<Tensor, WeightsError> {
        self.store.get_with_shape(&self.key(name), shape)
    }
}

#[cfg(test)]
mod tests {
    use super::formats::tensor_from_storage;
    use super::*;
    use candle_core::Device;

    #[test]
    fn shapes_print_like_pytorch() {
        assert_eq!(fmt_shape(&[]), "()");
        assert_eq!(fmt_shape(&[3]), "(3,)");
        assert_eq!(fmt_shape(&[16, 5, 1, 1]), "(16, 5, 1, 1)");
    }

    #[test]
    fn format_detection() {
        assert_eq!(
            detect_format(b"PK\x03\x04rest"),
            Ok(WeightFormat::PyTorchZip)
        );
        let mut st = 2u64.to_le_bytes().to_vec();
        st.extend_from_slice(b"{}");
        assert_eq!(detect_format(&st), Ok(WeightFormat::SafeTensors));
        let mut cut = 100u64.to_le_bytes().to_vec();
        cut.extend_from_slice(b"{\"a\"");
        assert!(detect_format(&cut).unwrap_err().contains("truncated"));
        assert!(detect_format(b"").unwrap_err().contains("empty"));
        assert!(detect_format(b"\x80\x02}q\x00.")
            .unwrap_err()
            .contains("legacy"));
        assert!(detect_format(b"hello world, not weights").is_err());
    }

    #[test]
    fn strided_storage_views_are_gathered() {
        // A (2, 3) view with stride (1, 2) of a 7-element storage, offset 1: a transposed view.
        let storage: Vec<u8> = (0..7u8).flat_map(|v| f32::from(v).to_le_bytes()).collect();
        let rec = pickle::TensorRecord {
            name: "t".into(),
            dtype: DType::F32,
            storage_key: "0".into(),
            location: "cuda:0".into(),
            storage_numel: 7,
            offset: 1,
            size: vec![2, 3],
            stride: vec![1, 2],
        };
        let t = tensor_from_storage(&storage, "x/data/0", &rec).unwrap();
        assert_eq!(
            t.to_vec2::<f32>().unwrap(),
            vec![vec![1., 3., 5.], vec![2., 4., 6.]]
        );
        let contiguous = pickle::TensorRecord {
            size: vec![2, 3],
            stride: vec![3, 1],
            ..rec.clone()
        };
        let t = tensor_from_storage(&storage, "x/data/0", &contiguous).unwrap();
        assert_eq!(
            t.to_vec2::<f32>().unwrap(),
            vec![vec![1., 2., 3.], vec![4., 5., 6.]]
        );
        let zero_d = pickle::TensorRecord {
            size: vec![],
            stride: vec![],
            offset: 6,
            ..rec.clone()
        };
        let t = tensor_from_storage(&storage, "x/data/0", &zero_d).unwrap();
        assert_eq!(t.to_scalar::<f32>().unwrap(), 6.0);
        let e = tensor_from_storage(&storage[..20], "x/data/0", &rec).unwrap_err();
        assert!(e.contains("x/data/0 holds 20 bytes"), "{e}");
        let expanded = pickle::TensorRecord {
            size: vec![100],
            stride: vec![0],
            ..rec.clone()
        };
        let e = tensor_from_storage(&storage, "x/data/0", &expanded).unwrap_err();
        assert!(
            e.contains("more elements than its 7-element storage"),
            "{e}"
        );
        let far = pickle::TensorRecord {
            storage_numel: 6,
            ..rec
        };
        let e = tensor_from_storage(&storage, "x/data/0", &far).unwrap_err();
        assert!(e.contains("reaches element 6"), "{e}");
    }

    #[test]
    fn in_memory_store_checks_and_gets() {
        let t = Tensor::zeros((2, 3), DType::F32, &Device::Cpu).unwrap();
        let n = Tensor::new(5i64, &Device::Cpu).unwrap();
        let s = WeightStore::from_tensors("mem", vec![("a".into(), t.clone()), ("n".into(), n)])
            .unwrap();
        assert_eq!(s.keys().collect::<Vec<_>>(), ["a", "n"]);
        assert_eq!(s.get("a").unwrap().dims(), &[2, 3]);
        assert!(matches!(s.get("n"), Err(WeightsError::NotFloat { .. })));
        let e = s.get("b").unwrap_err();
        assert!(matches!(e, WeightsError::MissingKey { .. }));
        assert_eq!(e.to_string(), "mem: no tensor named b");
        let e = s.get_with_shape("a", &[3, 2]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "mem: tensor a has shape (2, 3), expected (3, 2)"
        );
        let sc = s.scope("");
        assert_eq!(sc.key("a"), "a");
        let e = s.scope("m").sub("layer0").get("a").unwrap_err();
        assert_eq!(e.to_string(), "mem: no tensor named m.layer0.a");
        assert!(sc.contains("a") && !s.scope("m").contains("a"));
        assert_eq!(sc.get_with_shape("a", &[2, 3]).unwrap().dims(), &[2, 3]);
        let dup = WeightStore::from_tensors("mem", vec![("a".into(), t.clone()), ("a".into(), t)]);
        assert!(matches!(dup, Err(WeightsError::DuplicateKey { .. })));
    }
}
