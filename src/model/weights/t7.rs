//! Writing the original checkpoint format: the ZIP archive `torch.save(state_dict, path)` writes
//! (what RaTrack's `model.last.t7` is), laid out as PyTorch 2.x lays it out.
//!
//! Records, all under `<archive>/` (PyTorch uses the output file's name less its last
//! extension), in this order: `data.pkl` ([`pickle::write_state_dict`]: protocol 2, the opcodes
//! and memo numbering CPython's pickler uses), `.format_version` (`1`), `.storage_alignment`
//! (`64`), `byteorder` (`little`), `data/0` … `data/<n-1>` (one contiguous little-endian storage
//! per tensor, numbered in state-dict order), `version` (`3\n`) and `.data/serialization_id`.
//! Every record is stored (not compressed) and its data starts at a multiple of 64 bytes from
//! the start of the file, as in PyTorch's writer, so a reader can map storages in place.
//!
//! What differs from a PyTorch file, none of which a reader uses: the padding is the standard
//! data-stream-alignment extra field (`0xa11e`) where PyTorch writes its own (`FB`, filled with
//! `Z`); sizes are in the local headers rather than in data descriptors; timestamps are
//! 1980-01-01 00:00 (PyTorch writes a zero date); every storage is tagged `cpu` (the bytes are
//! host memory, so the file loads without `map_location`); the pickled `OrderedDict` has no
//! `_metadata` (module versions) attribute; and `serialization_id`, random in PyTorch, is
//! derived from the content. The output is therefore a pure function of the tensors and the
//! archive name: the same input gives the same bytes.

use std::io::{Cursor, Write};
use std::path::Path;

use candle_core::Tensor;
use zip::write::SimpleFileOptions;
use zip::{CompressionMethod, DateTime, System, ZipWriter};

use super::pickle::{self, TensorRecord};

/// PyTorch's storage alignment (`.storage_alignment`), in bytes.
pub const T7_ALIGNMENT: u16 = 64;

/// The top-level folder PyTorch gives the archive of `path`: the file name less its last
/// extension (`model.last.t7` → `model.last`), or `archive` when that is empty.
pub fn t7_archive_name(path: &Path) -> String {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let stem = match name.rfind('.') {
        Some(i) => &name[..i],
        None => &name[..],
    };
    if stem.is_empty() {
        "archive".to_string()
    } else {
        stem.to_string()
    }
}

/// Row-major strides as PyTorch computes them for a contiguous tensor (a zero-length dimension
/// counts as 1).
fn contiguous_stride(size: &[usize]) -> Vec<usize> {
    let mut stride = vec![1usize; size.len()];
    for i in (0..size.len().saturating_sub(1)).rev() {
        stride[i] = stride[i + 1] * size[i + 1].max(1);
    }
    stride
}

/// 64-bit FNV-1a, continuing from `h`.
fn fnv1a(mut h: u64, bytes: &[u8]) -> u64 {
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// The archive bytes for `tensors` (in that order) under the top folder `archive`.
pub(super) fn t7_bytes(tensors: &[(String, Tensor)], archive: &str) -> Result<Vec<u8>, String> {
    use safetensors::View;
    if archive.is_empty() || archive.contains(['/', '\\']) {
        return Err(format!(
            "archive name {archive:?} is not a plain folder name"
        ));
    }
    if cfg!(target_endian = "big") {
        return Err("writing a PyTorch file needs a little-endian host".into());
    }
    let mut records = Vec::with_capacity(tensors.len());
    let mut storages = Vec::with_capacity(tensors.len());
    for (i, (name, t)) in tensors.iter().enumerate() {
        // Checked before the data is taken: candle's byte view panics on some other dtypes.
        if pickle::storage_class(t.dtype()).is_none() {
            return Err(format!(
                "tensor {name}: PyTorch has no storage type for {:?}",
                t.dtype()
            ));
        }
        let size = t.dims().to_vec();
        records.push(TensorRecord {
            name: name.clone(),
            dtype: t.dtype(),
            storage_key: i.to_string(),
            location: "cpu".into(),
            storage_numel: t.elem_count(),
            offset: 0,
            stride: contiguous_stride(&size),
            size,
        });
        let data = t.data();
        if data.len() != t.elem_count() * t.dtype().size_in_bytes() {
            return Err(format!(
                "tensor {name}: {} bytes of data for its shape",
                data.len()
            ));
        }
        storages.push(data);
    }
    let pkl = pickle::write_state_dict(&records)?;

    let mut id = (0xcbf2_9ce4_8422_2325u64, 0x6c62_272e_07bb_0142u64);
    for bytes in std::iter::once(&pkl[..]).chain(storages.iter().map(|s| &s[..])) {
        id = (fnv1a(id.0, bytes), fnv1a(id.1, bytes));
        // Separate the records so that moving bytes between them changes the id.
        id = (fnv1a(id.0, &[0xff]), fnv1a(id.1, &[0xfe]));
    }
    let serialization_id = format!("{:020}{:020}", id.0, id.1);

    let total: usize = pkl.len() + storages.iter().map(|s| s.len() + 256).sum::<usize>() + 4096;
    let mut zip = ZipWriter::new(Cursor::new(Vec::with_capacity(total)));
    let options = SimpleFileOptions::default()
        .compression_method(CompressionMethod::Stored)
        .last_modified_time(DateTime::DEFAULT)
        .system(System::Unix)
        .unix_permissions(0o644)
        .with_alignment(T7_ALIGNMENT);
    let mut add = |name: String, bytes: &[u8]| -> Result<(), String> {
        let large = bytes.len() as u64 >= u64::from(u32::MAX);
        zip.start_file(name.as_str(), options.large_file(large))
            .and_then(|()| zip.write_all(bytes).map_err(Into::into))
            .map_err(|e| format!("record {name}: {e}"))
    };
    add(format!("{archive}/data.pkl"), &pkl)?;
    add(format!("{archive}/.format_version"), b"1")?;
    add(
        format!("{archive}/.storage_alignment"),
        T7_ALIGNMENT.to_string().as_bytes(),
    )?;
    add(format!("{archive}/byteorder"), b"little")?;
    for (rec, data) in records.iter().zip(&storages) {
        add(format!("{archive}/data/{}", rec.storage_key), data)?;
    }
    add(format!("{archive}/version"), b"3\n")?;
    add(
        format!("{archive}/.data/serialization_id"),
        serialization_id.as_bytes(),
    )?;
    let out = zip.finish().map_err(|e| e.to_string())?;
    Ok(out.into_inner())
}

#[cfg(test)]
mod tests {
    //! Fixture: `tests/fixtures/ratrack-forward/weights.t7`, the golden state dict as PyTorch
    //! wrote it (`torch.save(net.state_dict(), path)`); its `data.pkl` record is what our writer
    //! must reproduce.

    use super::*;
    use crate::model::arch::Architecture;
    use crate::model::weights::{WeightFormat, WeightStore};
    use candle_core::{DType, Device};
    use std::io::Read;
    use std::path::PathBuf;

    fn fixtures() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/ratrack-forward")
    }

    /// The golden `.t7` written by PyTorch.
    fn real_t7() -> PathBuf {
        fixtures().join("weights.t7")
    }

    /// The golden weights in state-dict order.
    fn golden() -> WeightStore {
        WeightStore::load(real_t7())
            .unwrap()
            .in_order_of(&Architecture::track4d())
    }

    /// Record names in archive order, with the file offset where each one's data starts.
    fn records(bytes: &[u8]) -> Vec<(String, u64, CompressionMethod)> {
        let mut z = zip::ZipArchive::new(Cursor::new(bytes)).unwrap();
        (0..z.len())
            .map(|i| {
                let f = z.by_index(i).unwrap();
                let h = f.header_start() as usize;
                let le = |at: usize| u16::from_le_bytes([bytes[at], bytes[at + 1]]) as u64;
                let data = h as u64 + 30 + le(h + 26) + le(h + 28);
                (f.name().unwrap().into_owned(), data, f.compression())
            })
            .collect()
    }

    fn record(bytes: &[u8], name: &str) -> Vec<u8> {
        let mut z = zip::ZipArchive::new(Cursor::new(bytes)).unwrap();
        let mut v = Vec::new();
        z.by_name(name).unwrap().read_to_end(&mut v).unwrap();
        v
    }

    fn expected_names(archive: &str, n: usize) -> Vec<String> {
        let mut v: Vec<String> = [
            "data.pkl",
            ".format_version",
            ".storage_alignment",
            "byteorder",
        ]
        .iter()
        .map(|r| format!("{archive}/{r}"))
        .collect();
        v.extend((0..n).map(|i| format!("{archive}/data/{i}")));
        v.push(format!("{archive}/version"));
        v.push(format!("{archive}/.data/serialization_id"));
        v
    }

    #[test]
    fn archive_names_follow_pytorch() {
        assert_eq!(t7_archive_name(Path::new("/x/model.last.t7")), "model.last");
        assert_eq!(t7_archive_name(Path::new("weights.pth")), "weights");
        assert_eq!(t7_archive_name(Path::new("ckpt")), "ckpt");
        assert_eq!(t7_archive_name(Path::new("dir/.t7")), "archive");
        assert_eq!(t7_archive_name(Path::new("")), "archive");
        assert_eq!(contiguous_stride(&[16, 5, 1, 1]), [5, 1, 1, 1]);
        assert_eq!(contiguous_stride(&[2, 0, 3]), [3, 3, 1]);
        assert!(contiguous_stride(&[]).is_empty());
    }

    #[test]
    fn golden_weights_round_trip_through_t7() {
        let store = golden();
        let arch = Architecture::track4d();
        let bytes = store.to_t7_bytes("weights").unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("weights.t7");
        std::fs::write(&path, &bytes).unwrap();
        let back = WeightStore::load(&path).unwrap();
        assert_eq!(back.format(), WeightFormat::PyTorchZip);
        assert_eq!(back.storage_locations(), ["cpu"]);
        assert_eq!(store.first_difference(&back), None);
        assert!(back.check(&arch).is_ok());
        // State-dict order, as the architecture lists it.
        let order: Vec<&str> = back.keys().collect();
        let arch_order: Vec<&str> = arch.params().iter().map(|p| p.name.as_str()).collect();
        assert_eq!(order, arch_order);
        // num_batches_tracked stays int64, value included.
        let key = "pn_head.sa1.mlps.0.layer0.bn.bn.num_batches_tracked";
        let (a, b) = (store.tensor(key).unwrap(), back.tensor(key).unwrap());
        assert_eq!((b.dtype(), b.dims()), (DType::I64, &[][..]));
        assert_eq!(a.to_scalar::<i64>().unwrap(), b.to_scalar::<i64>().unwrap());
        let ints = back.info().iter().filter(|t| t.dtype == DType::I64).count();
        let arch_ints = arch
            .params()
            .iter()
            .filter(|p| p.dtype == DType::I64)
            .count();
        assert_eq!((ints, arch_ints), (49, 49));

        // PyTorch's layout: record names and order, stored, every data start 64-byte aligned.
        let recs = records(&bytes);
        let names: Vec<&str> = recs.iter().map(|r| r.0.as_str()).collect();
        assert_eq!(names, expected_names("weights", 361));
        for (name, data, method) in &recs {
            assert_eq!(*method, CompressionMethod::Stored, "{name}");
            assert_eq!(data % 64, 0, "{name} starts at {data}");
        }
        assert_eq!(record(&bytes, "weights/version"), b"3\n");
        assert_eq!(record(&bytes, "weights/byteorder"), b"little");
        assert_eq!(record(&bytes, "weights/.format_version"), b"1");
        assert_eq!(record(&bytes, "weights/.storage_alignment"), b"64");
        let id = record(&bytes, "weights/.data/serialization_id");
        assert!(
            id.len() == 40 && id.iter().all(u8::is_ascii_digit),
            "{id:?}"
        );
    }

    #[test]
    fn t7_to_t7_is_byte_identical() {
        let dir = tempfile::tempdir().unwrap();
        let first = dir.path().join("model.last.t7");
        golden().save_t7(&first).unwrap();
        let bytes = std::fs::read(&first).unwrap();
        assert!(records(&bytes)[0].0 == "model.last/data.pkl");
        // Read back and written again: the same bytes, twice over.
        let second = dir.path().join("again").join("model.last.t7");
        std::fs::create_dir(second.parent().unwrap()).unwrap();
        let back = WeightStore::load(&first).unwrap();
        back.save_t7(&second).unwrap();
        assert_eq!(std::fs::read(&second).unwrap(), bytes);
        assert_eq!(back.to_t7_bytes("model.last").unwrap(), bytes);
        assert_eq!(
            WeightStore::load(&second)
                .unwrap()
                .to_t7_bytes("model.last")
                .unwrap(),
            bytes
        );
        // Nothing but the two files: the temporary was renamed into place.
        let mut left: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        left.sort();
        assert_eq!(left, ["again", "model.last.t7"]);
        // Another tensor value gives another serialization id.
        let mut tensors: Vec<(String, Tensor)> = back
            .keys()
            .map(|k| (k.to_string(), back.tensor(k).unwrap().clone()))
            .collect();
        tensors[0].1 = (&tensors[0].1 + 1.0).unwrap();
        let other = WeightStore::from_tensors("mem", tensors).unwrap();
        let other = other.to_t7_bytes("model.last").unwrap();
        let id = "model.last/.data/serialization_id";
        assert_ne!(record(&other, id), record(&bytes, id));
    }

    /// Our `data.pkl` for the golden weights is PyTorch's, byte for byte, up to the end of the
    /// items: PyTorch then sets `_metadata` through BUILD, which we do not write.
    fn assert_pytorch_pickle(ours: &[u8], real: &[u8]) {
        assert_eq!(&ours[ours.len() - 2..], b"u.");
        let items = ours.len() - 1;
        assert!(real.len() > items, "{} / {}", ours.len(), real.len());
        if let Some(i) = (0..items).find(|&i| ours[i] != real[i]) {
            panic!(
                "data.pkl differs from PyTorch's at byte {i}: {:?} vs {:?}",
                &ours[i.saturating_sub(8)..(i + 8).min(items)],
                &real[i.saturating_sub(8)..i + 8]
            );
        }
        // What follows in PyTorch's file: EMPTY_DICT, BINUNICODE '_metadata', ..., BUILD, STOP.
        assert_eq!(real[items], b'}');
        assert_eq!(&real[real.len() - 2..], b"b.");
        assert_eq!(
            pickle::read_state_dict(ours).unwrap(),
            pickle::read_state_dict(real).unwrap()
        );
    }

    #[test]
    fn data_pkl_is_pytorchs_byte_for_byte() {
        let real = record(&std::fs::read(real_t7()).unwrap(), "weights/data.pkl");
        let bytes = golden().to_t7_bytes("weights").unwrap();
        assert_pytorch_pickle(&record(&bytes, "weights/data.pkl"), &real);
    }

    #[test]
    fn real_pytorch_t7_converts_and_reads_back_identical() {
        let real = real_t7();
        let original = WeightStore::load(&real).unwrap();
        assert_eq!(original.format(), WeightFormat::PyTorchZip);
        let bytes = original.to_t7_bytes("weights").unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("weights.t7");
        std::fs::write(&path, &bytes).unwrap();
        let back = WeightStore::load(&path).unwrap();
        assert_eq!(original.first_difference(&back), None);
        assert!(original.keys().eq(back.keys()), "state-dict order kept");
        let real_bytes = std::fs::read(&real).unwrap();
        assert_pytorch_pickle(
            &record(&bytes, "weights/data.pkl"),
            &record(&real_bytes, "weights/data.pkl"),
        );
        // The same file from a safetensors copy of the same weights (another reader).
        let st = dir.path().join("weights.safetensors");
        original.save_safetensors(&st).unwrap();
        let copy = WeightStore::load(&st).unwrap();
        assert_eq!(copy.format(), WeightFormat::SafeTensors);
        let copy = copy.in_order_of(&Architecture::track4d());
        assert_eq!(copy.to_t7_bytes("weights").unwrap(), bytes);
        // Record names and order as PyTorch's.
        let theirs: Vec<String> = records(&real_bytes).into_iter().map(|r| r.0).collect();
        assert_eq!(theirs, expected_names("weights", 361));
    }

    #[test]
    fn unsupported_dtypes_and_names_are_refused() {
        let t = Tensor::zeros(3, DType::U32, &Device::Cpu).unwrap();
        let s = WeightStore::from_tensors("mem", vec![("ids".into(), t)]).unwrap();
        let e = s.to_t7_bytes("a").unwrap_err().to_string();
        assert!(
            e.contains("mem: cannot write: tensor ids") && e.contains("U32"),
            "{e}"
        );
        let t = Tensor::zeros(3, DType::F32, &Device::Cpu).unwrap();
        let s = WeightStore::from_tensors("mem", vec![("w".into(), t)]).unwrap();
        assert!(s.to_t7_bytes("a/b").is_err() && s.to_t7_bytes("").is_err());
        // An empty state dict is a valid file.
        let empty = WeightStore::from_tensors("mem", vec![]).unwrap();
        let bytes = empty.to_t7_bytes("e").unwrap();
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("e.t7"), &bytes).unwrap();
        assert!(WeightStore::load(dir.path().join("e.t7"))
            .unwrap()
            .is_empty());
    }

    /// Python's own unpickler, with stubs for the torch names, reads what we write.
    const PY_CHECK: &str = r#"
import collections, io, json, pickle, pickletools, struct, sys, zipfile
t7, st, root, keys_file = sys.argv[1:5]
order = open(keys_file).read().splitlines()
raw = open(st, 'rb').read()
n = struct.unpack('<Q', raw[:8])[0]
header = json.loads(raw[8:8 + n]); header.pop('__metadata__', None)
base = 8 + n

class FloatStorage: pass
class LongStorage: pass
STORAGES = {'FloatStorage': FloatStorage, 'LongStorage': LongStorage}
DTYPES = {'F32': FloatStorage, 'I64': LongStorage}

def rebuild_tensor_v2(storage, offset, size, stride, requires_grad, hooks):
    return (storage, offset, size, stride, requires_grad, hooks)

class Unpickler(pickle.Unpickler):
    def find_class(self, module, name):
        if (module, name) == ('torch._utils', '_rebuild_tensor_v2'):
            return rebuild_tensor_v2
        if module == 'torch' and name in STORAGES:
            return STORAGES[name]
        if (module, name) == ('collections', 'OrderedDict'):
            return collections.OrderedDict
        raise pickle.UnpicklingError(f'unexpected global {module}.{name}')
    def persistent_load(self, pid):
        return pid

z = zipfile.ZipFile(t7)
assert z.testzip() is None, 'CRC error'
names = z.namelist()
expect = [f'{root}/{r}' for r in ('data.pkl', '.format_version', '.storage_alignment', 'byteorder')]
expect += [f'{root}/data/{i}' for i in range(len(order))] + [f'{root}/version', f'{root}/.data/serialization_id']
assert names == expect, names[:6]
blob = open(t7, 'rb').read()
for zi in z.infolist():
    assert zi.compress_type == zipfile.ZIP_STORED, zi.filename
    h = zi.header_offset
    nl, el = struct.unpack('<HH', blob[h + 26:h + 30])
    assert (h + 30 + nl + el) % 64 == 0, zi.filename
assert z.read(f'{root}/version') == b'3\n'
assert z.read(f'{root}/byteorder') == b'little'
pkl = z.read(f'{root}/data.pkl')
assert max(op.proto for op, _, _ in pickletools.genops(pkl)) == 2
sd = Unpickler(io.BytesIO(pkl)).load()
assert type(sd) is collections.OrderedDict
assert list(sd) == order, 'keys or order differ'
ints = 0
for i, (key, value) in enumerate(sd.items()):
    pid, offset, size, stride, requires_grad, hooks = value
    info = header[key]
    shape = info['shape']
    numel = 1
    for d in shape: numel *= d
    assert pid == ('storage', DTYPES[info['dtype']], str(i), 'cpu', numel), (key, pid)
    assert offset == 0 and requires_grad is False, key
    assert type(hooks) is collections.OrderedDict and not hooks, key
    assert type(size) is tuple and list(size) == shape, (key, size, shape)
    want = [1] * len(shape)
    for d in range(len(shape) - 2, -1, -1):
        want[d] = want[d + 1] * max(shape[d + 1], 1)
    assert type(stride) is tuple and list(stride) == want, (key, stride)
    a, b = info['data_offsets']
    assert z.read(f'{root}/data/{i}') == raw[base + a:base + b], key
    ints += info['dtype'] == 'I64'
print(f'python {sys.version.split()[0]}: {len(sd)} keys ({ints} int64) read by pickle.Unpickler, '
      'shapes, strides and storages as in the safetensors file')
"#;

    #[test]
    fn python_pickle_reads_our_t7() {
        // Standard library only: the venv's interpreter, else the system's python3.
        let python = std::env::var("RATRACK_PYTHON")
            .ok()
            .filter(|p| !p.is_empty())
            .unwrap_or_else(|| "python3".into());
        if std::process::Command::new(&python)
            .arg("--version")
            .output()
            .is_err()
        {
            crate::test_skip::skip_or_fail(&format!(
                "{python} not found (set RATRACK_PYTHON), the Python check of the .t7 writer \
                 not run"
            ));
            return;
        }
        let store = golden();
        let dir = tempfile::tempdir().unwrap();
        let t7 = dir.path().join("model.last.t7");
        store.save_t7(&t7).unwrap();
        let st = dir.path().join("golden.safetensors");
        store.save_safetensors(&st).unwrap();
        let keys = dir.path().join("keys.txt");
        let list: String = store.keys().map(|k| format!("{k}\n")).collect();
        std::fs::write(&keys, list).unwrap();
        let out = std::process::Command::new(&python)
            .arg("-c")
            .arg(PY_CHECK)
            .arg(&t7)
            .arg(&st)
            .arg("model.last")
            .arg(&keys)
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout).into_owned()
            + &String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{text}");
        println!("{}", text.trim());
        assert!(text.contains("361 keys"), "{text}");
    }
}
