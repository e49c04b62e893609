//! Weight loading against the golden checkpoint: architecture table, PyTorch zip-pickle versus
//! safetensors, the `cuda:0` variant of the released checkpoint, architecture mismatches,
//! corrupt files, and the `ratrack-model inspect` / `convert` binary.
//!
//! The golden data lives in `tests/fixtures/ratrack-forward/`: `weights.t7` as PyTorch wrote
//! it; the safetensors copy is derived from it (`common::golden_st`), and a digest of the
//! safetensors file PyTorch's side wrote checks what the pickle reader reads.

#![cfg(feature = "candle")]

use std::collections::HashMap;
use std::io::{Cursor, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

mod common;
use common::{golden_st, golden_t7};

use candle_core::{DType, Device, Tensor};
use ratrack::model::arch::{Architecture, ParamKind, ParamSpec};
use ratrack::model::weights::{convert_to_safetensors, WeightFormat, WeightStore, WeightsError};

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_ratrack-model")
}

fn run(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(bin())
        .args(args)
        .output()
        .expect("run ratrack-model")
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

// ---------------------------------------------------------------------------------------------
// Architecture table versus the golden files

#[test]
fn architecture_matches_golden_t7_in_order_and_safetensors_as_a_set() {
    let arch = Architecture::track4d();
    let t7 = WeightStore::load(golden_t7()).unwrap();
    assert_eq!(t7.format(), WeightFormat::PyTorchZip);
    // data.pkl holds the OrderedDict in true state_dict order: the table must follow it exactly.
    let file_keys: Vec<&str> = t7.keys().collect();
    let arch_keys: Vec<&str> = arch.params().iter().map(|p| p.name.as_str()).collect();
    assert_eq!(file_keys, arch_keys);
    for (info, spec) in t7.info().iter().zip(arch.params()) {
        assert_eq!(info.shape, spec.shape, "{}", spec.name);
        assert_eq!(info.dtype, spec.dtype, "{}", spec.name);
    }

    let st = WeightStore::load(golden_st()).unwrap();
    assert_eq!(st.format(), WeightFormat::SafeTensors);
    assert_eq!(st.len(), 361);
    let report = st.check(&arch);
    assert!(report.is_ok(), "{report}");
    assert_eq!(report.matched, 361);
    assert!(t7.check(&arch).is_ok());
}

/// FNV-1a (64 bits) over every tensor in name order: the name, the dtype, the shape (decimal,
/// comma-separated), each followed by a zero byte, then the raw little-endian data.
fn state_dict_digest(store: &WeightStore) -> u64 {
    use safetensors::View;
    let mut names: Vec<&str> = store.keys().collect();
    names.sort_unstable();
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut feed = |bytes: &[u8]| {
        for &b in bytes {
            h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
        }
    };
    for name in names {
        let t = store.tensor(name).unwrap();
        let shape: Vec<String> = t.dims().iter().map(|d| d.to_string()).collect();
        feed(format!("{name}\0{:?}\0{}\0", t.dtype(), shape.join(",")).as_bytes());
        feed(&t.data());
    }
    h
}

/// The `.t7` as our pickle reader reads it holds exactly the tensors of the safetensors file
/// written beside it on PyTorch's side (`weights.safetensors` of the original golden set, not
/// kept in the repository): the same digest, computed there in Python from that file's header
/// and data as [`state_dict_digest`] computes it here.
#[test]
fn t7_reads_the_tensors_pytorch_exported() {
    let t7 = WeightStore::load(golden_t7()).unwrap();
    assert_eq!(t7.len(), 361);
    assert_eq!(state_dict_digest(&t7), 0xbbba_d938_b2c5_1936);
    // The derived safetensors copy too (what the other tests load).
    assert_eq!(
        state_dict_digest(&WeightStore::load(golden_st()).unwrap()),
        0xbbba_d938_b2c5_1936
    );
}

#[test]
fn t7_and_safetensors_are_bitwise_identical_for_all_361_keys() {
    use safetensors::View;
    let t7 = WeightStore::load(golden_t7()).unwrap();
    let st = WeightStore::load(golden_st()).unwrap();
    assert_eq!(t7.len(), 361);
    let mut compared = 0;
    for name in t7.keys() {
        let a = t7.tensor(name).unwrap();
        let b = st
            .tensor(name)
            .unwrap_or_else(|| panic!("{name} missing from safetensors"));
        assert_eq!((a.dtype(), a.dims()), (b.dtype(), b.dims()), "{name}");
        assert!(a.data() == b.data(), "{name}: bytes differ");
        compared += 1;
    }
    assert_eq!(compared, 361);
    assert_eq!(t7.first_difference(&st), None);

    // Values the golden README documents, read through the typed API.
    assert_eq!(
        t7.get("bin_score").unwrap().to_scalar::<f32>().unwrap(),
        1.0
    );
    let nbt = t7
        .tensor("pn_head.fp1.mlp.layer0.bn.bn.num_batches_tracked")
        .unwrap();
    assert_eq!((nbt.dtype(), nbt.dims()), (DType::I64, &[][..]));
    assert_eq!(nbt.to_scalar::<i64>().unwrap(), 41112);
    let cls = t7.get_with_shape("fd_layer.cp.linear.bias", &[1]).unwrap();
    assert!((cls.to_vec1::<f32>().unwrap()[0] - 10.924).abs() < 1e-3);
    let w = t7
        .get_with_shape("fd_layer.cp.linear.weight", &[1, 3])
        .unwrap();
    let w = w.to_vec2::<f32>().unwrap();
    assert!(
        (w[0][0] - 204.79).abs() < 1e-2 && (w[0][2] - 120.605).abs() < 1e-2,
        "{w:?}"
    );
    assert!(matches!(
        t7.get("pn_head.fp1.mlp.layer0.bn.bn.num_batches_tracked"),
        Err(WeightsError::NotFloat { .. })
    ));
}

// ---------------------------------------------------------------------------------------------
// The released checkpoint's variant: storages tagged 'cuda:0'

/// Length of the argument that follows a pickle opcode at `pkl[i]` (the opcode byte itself
/// excluded), for the protocol-2 opcodes `torch.save` emits plus a few neighbours.
fn pickle_arg_len(pkl: &[u8], i: usize) -> usize {
    let u32_at = |j: usize| u32::from_le_bytes(pkl[j..j + 4].try_into().unwrap()) as usize;
    match pkl[i] {
        0x80 | b'q' | b'h' | b'K' => 1,
        b'r' | b'j' | b'J' => 4,
        b'M' => 2,
        b'G' => 8,
        b'X' | b'T' | b'B' => 4 + u32_at(i + 1),
        b'U' | b'C' | 0x8c => 1 + pkl[i + 1] as usize,
        0x8a => 1 + pkl[i + 1] as usize,
        b'c' => {
            let nl1 = pkl[i + 1..].iter().position(|&b| b == b'\n').unwrap();
            let nl2 = pkl[i + 2 + nl1..].iter().position(|&b| b == b'\n').unwrap();
            nl1 + 1 + nl2 + 1
        }
        b')'
        | b'R'
        | b'('
        | b't'
        | 0x85..=0x89
        | b'Q'
        | b's'
        | b'u'
        | b'}'
        | b'b'
        | b']'
        | b'a'
        | b'e'
        | b'N'
        | b'.'
        | 0x81
        | b'd'
        | b'l' => 0,
        op => panic!("opcode {op:#04x} at {i} not handled by the fixture rewriter"),
    }
}

fn binunicode(s: &str) -> Vec<u8> {
    let mut v = vec![b'X'];
    v.extend_from_slice(&(s.len() as u32).to_le_bytes());
    v.extend_from_slice(s.as_bytes());
    v
}

/// Re-encode `data.pkl` with every storage location `'cpu'` replaced by `location`, walking
/// the opcodes so that string lengths stay right. torch memoises the shared `'cpu'` string
/// (one BINUNICODE, then BINGETs), whereas a GPU save builds a fresh `'cuda:0'` string per
/// storage. With `expand_memo` every BINGET of the memoised tag becomes its own BINUNICODE,
/// as in the released file; without it only the first string changes and the memo carries it.
/// Returns the new pickle and the number of location slots that now read `location`.
fn rewrite_locations(pkl: &[u8], location: &str, expand_memo: bool) -> (Vec<u8>, usize) {
    let mut out = Vec::with_capacity(pkl.len() + 4096);
    let mut i = 0;
    let mut cpu_memo: Option<usize> = None;
    let mut after_cpu = false;
    let mut slots = 0;
    loop {
        let op = pkl[i];
        let n = pickle_arg_len(pkl, i);
        let (arg, next) = (&pkl[i + 1..i + 1 + n], i + 1 + n);
        let mut replaced = false;
        let mut this_is_cpu = false;
        match op {
            b'X' if &arg[4..] == b"cpu" => {
                out.extend(binunicode(location));
                slots += 1;
                replaced = true;
                this_is_cpu = true;
            }
            b'q' | b'r' if after_cpu => {
                let id = if op == b'q' {
                    arg[0] as usize
                } else {
                    u32::from_le_bytes(arg.try_into().unwrap()) as usize
                };
                cpu_memo = Some(id);
            }
            b'h' | b'j' => {
                let id = if op == b'h' {
                    arg[0] as usize
                } else {
                    u32::from_le_bytes(arg.try_into().unwrap()) as usize
                };
                if Some(id) == cpu_memo {
                    slots += 1;
                    if expand_memo {
                        out.extend(binunicode(location));
                        replaced = true;
                    }
                }
            }
            _ => {}
        }
        if !replaced {
            out.extend_from_slice(&pkl[i..next]);
        }
        after_cpu = this_is_cpu;
        i = next;
        if op == b'.' {
            break;
        }
    }
    assert_eq!(i, pkl.len(), "trailing bytes after STOP");
    (out, slots)
}

/// Copy `weights.t7` as `<dir>/model.last.t7` the way the released checkpoint looks: top-level
/// folder `model.last/`, locations rewritten, and without the bookkeeping records torch 2.2
/// did not write yet. Storages stay 64-byte aligned and uncompressed.
fn released_variant(dir: &Path, location: &str, expand_memo: bool) -> PathBuf {
    let bytes = std::fs::read(golden_t7()).unwrap();
    let mut zin = zip::ZipArchive::new(Cursor::new(bytes)).unwrap();
    let mut zout = zip::ZipWriter::new(Cursor::new(Vec::new()));
    let opts = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Stored)
        .with_alignment(64);
    let mut slots = None;
    for k in 0..zin.len() {
        let mut rec = zin.by_index(k).unwrap();
        let name = rec.name().unwrap().into_owned();
        let rest = name
            .strip_prefix("weights/")
            .expect("records under weights/");
        if rest == ".data/serialization_id" || rest == ".storage_alignment" {
            continue;
        }
        let mut data = Vec::new();
        rec.read_to_end(&mut data).unwrap();
        if rest == "data.pkl" {
            let (pkl, n) = rewrite_locations(&data, location, expand_memo);
            slots = Some(n);
            data = pkl;
        }
        zout.start_file(format!("model.last/{rest}"), opts).unwrap();
        zout.write_all(&data).unwrap();
    }
    assert_eq!(slots, Some(361), "every tensor's location slot rewritten");
    let path = dir.join("model.last.t7");
    std::fs::write(&path, zout.finish().unwrap().into_inner()).unwrap();
    path
}

/// Independent check of the fixture itself: Python's own unpickler (stdlib only, no torch)
/// must read 361 storages tagged `location` from it. Needs RATRACK_PYTHON
/// (`common::python`: a skip outside CI).
fn python_reads_locations(path: &Path, location: &str) {
    let Some(py) = common::python(&format!("the {location} fixture")) else {
        return;
    };
    let script = r#"
import collections, pickle, sys, zipfile
class U(pickle.Unpickler):
    def find_class(self, module, name):
        if (module, name) == ("collections", "OrderedDict"):
            return collections.OrderedDict
        if (module, name) == ("torch._utils", "_rebuild_tensor_v2"):
            return lambda storage, *rest: storage
        if module == "torch":
            return name
        raise pickle.UnpicklingError(module + "." + name)
    def persistent_load(self, pid):
        return pid
z = zipfile.ZipFile(sys.argv[1])
z.testzip()
sd = U(z.open("model.last/data.pkl")).load()
locs = collections.Counter(v[3] for v in sd.values())
print(len(sd), dict(locs), len(sd._metadata))
"#;
    let out = Command::new(py)
        .arg("-c")
        .arg(script)
        .arg(path)
        .output()
        .expect("run RATRACK_PYTHON");
    assert!(out.status.success(), "python: {}", text(&out.stderr));
    assert!(
        text(&out.stdout).starts_with(&format!("361 {{'{location}': 361}}")),
        "{}",
        text(&out.stdout)
    );
}

/// candle's own reader (`candle_core::pickle`) returns the same tensors, bitwise, by name.
/// (Only by name: it reverses the order of the entries, which is why it is not used.)
fn same_as_candle_reader(store: &WeightStore, path: &Path) {
    use safetensors::View;
    let theirs = candle_core::pickle::read_all(path).unwrap();
    assert_eq!(theirs.len(), store.len());
    for (name, t) in &theirs {
        let ours = store.tensor(name).unwrap_or_else(|| panic!("{name}"));
        assert_eq!((ours.dtype(), ours.dims()), (t.dtype(), t.dims()), "{name}");
        assert!(ours.data() == t.data(), "{name}");
    }
}

#[test]
fn cuda0_checkpoint_variant_loads_bitwise_equal() {
    let dir = tempfile::tempdir().unwrap();
    let golden = WeightStore::load(golden_st()).unwrap();
    for (location, expand) in [("cuda:0", true), ("cuda:0", false), ("cuda:1", true)] {
        let path = released_variant(dir.path(), location, expand);
        // The fixture really has the GPU tags and no 'cpu' left.
        let mut z = zip::ZipArchive::new(std::fs::File::open(&path).unwrap()).unwrap();
        let mut pkl = Vec::new();
        z.by_name("model.last/data.pkl")
            .unwrap()
            .read_to_end(&mut pkl)
            .unwrap();
        let tag = binunicode(location);
        let count = pkl.windows(tag.len()).filter(|w| *w == &tag[..]).count();
        assert_eq!(count, if expand { 361 } else { 1 });
        assert!(!pkl.windows(7).any(|w| w == b"\x03\x00\x00\x00cpu"));

        python_reads_locations(&path, location);

        let store =
            WeightStore::load_checked(&path, false).unwrap_or_else(|e| panic!("{location}: {e}"));
        assert_eq!(store.format(), WeightFormat::PyTorchZip);
        assert_eq!(store.storage_locations(), [location]);
        assert_eq!(store.first_difference(&golden), None, "{location}");
        same_as_candle_reader(&store, &path);
        let arch = Architecture::track4d();
        let order: Vec<&str> = arch.params().iter().map(|p| p.name.as_str()).collect();
        assert_eq!(store.keys().collect::<Vec<_>>(), order);
    }
}

// ---------------------------------------------------------------------------------------------
// Architecture mismatches, on small fixtures written with candle

fn spec(name: &str, shape: &[usize]) -> ParamSpec {
    ParamSpec {
        name: name.into(),
        shape: shape.to_vec(),
        dtype: DType::F32,
        kind: ParamKind::Parameter,
        used_in_forward: true,
    }
}

fn small_arch() -> Architecture {
    Architecture::new(
        "Small",
        vec![
            spec("a.weight", &[4, 3]),
            spec("a.bias", &[4]),
            spec("b.weight", &[2, 4]),
        ],
    )
    .unwrap()
}

fn write_st(dir: &Path, file: &str, tensors: &[(&str, &[usize])]) -> PathBuf {
    let map: HashMap<String, Tensor> = tensors
        .iter()
        .map(|(n, s)| {
            (
                n.to_string(),
                Tensor::ones(*s, DType::F32, &Device::Cpu).unwrap(),
            )
        })
        .collect();
    let path = dir.join(file);
    candle_core::safetensors::save(&map, &path).unwrap();
    path
}

fn mismatch_report(e: WeightsError) -> (String, ratrack::model::weights::ArchReport) {
    let msg = e.to_string();
    match e {
        WeightsError::ArchMismatch { report, .. } => (msg, *report),
        other => panic!("expected ArchMismatch, got {other}"),
    }
}

#[test]
fn missing_extra_and_misshaped_keys_give_named_errors() {
    let dir = tempfile::tempdir().unwrap();
    let arch = small_arch();

    let ok = write_st(
        dir.path(),
        "ok.safetensors",
        &[
            ("a.weight", &[4, 3]),
            ("a.bias", &[4]),
            ("b.weight", &[2, 4]),
        ],
    );
    let store = WeightStore::load_checked_against(&ok, &arch, false).unwrap();
    assert!(store.check(&arch).is_ok());

    let missing = write_st(
        dir.path(),
        "missing.safetensors",
        &[("a.weight", &[4, 3]), ("b.weight", &[2, 4])],
    );
    let (msg, r) =
        mismatch_report(WeightStore::load_checked_against(&missing, &arch, false).unwrap_err());
    assert_eq!(
        r.missing
            .iter()
            .map(|p| p.name.as_str())
            .collect::<Vec<_>>(),
        ["a.bias"]
    );
    assert!(r.unexpected.is_empty() && r.mismatched.is_empty());
    assert!(
        msg.contains("missing.safetensors") && msg.contains("missing key a.bias (4,) F32"),
        "{msg}"
    );
    assert!(msg.contains("Small: 2/3 keys match, 1 missing"), "{msg}");

    let extra = write_st(
        dir.path(),
        "extra.safetensors",
        &[
            ("a.weight", &[4, 3]),
            ("a.bias", &[4]),
            ("b.weight", &[2, 4]),
            ("module.c", &[1]),
        ],
    );
    let (msg, r) =
        mismatch_report(WeightStore::load_checked_against(&extra, &arch, false).unwrap_err());
    assert_eq!(
        r.unexpected
            .iter()
            .map(|t| t.name.as_str())
            .collect::<Vec<_>>(),
        ["module.c"]
    );
    assert!(r.missing.is_empty() && r.mismatched.is_empty());
    assert!(msg.contains("unexpected key module.c (1,) F32"), "{msg}");

    let shape = write_st(
        dir.path(),
        "shape.safetensors",
        &[
            ("a.weight", &[3, 4]),
            ("a.bias", &[4]),
            ("b.weight", &[2, 4]),
        ],
    );
    let (msg, r) =
        mismatch_report(WeightStore::load_checked_against(&shape, &arch, false).unwrap_err());
    assert_eq!(r.mismatched.len(), 1);
    assert_eq!(
        (
            r.mismatched[0].name.as_str(),
            &r.mismatched[0].found_shape[..]
        ),
        ("a.weight", &[3, 4][..])
    );
    assert!(
        msg.contains(
            "wrong shape or dtype for key a.weight: expected (4, 3) F32, found (3, 4) F32"
        ),
        "{msg}"
    );

    // allow_partial loads anyway; the layer that asks for the bad key still gets a named error.
    let store = WeightStore::load_checked_against(&shape, &arch, true).unwrap();
    let e = store.get_with_shape("a.weight", &[4, 3]).unwrap_err();
    assert!(matches!(e, WeightsError::WrongShape { .. }));
    assert!(
        e.to_string()
            .contains("tensor a.weight has shape (3, 4), expected (4, 3)"),
        "{e}"
    );
    let store = WeightStore::load_checked_against(&missing, &arch, true).unwrap();
    let e = store.get("a.bias").unwrap_err();
    assert!(matches!(e, WeightsError::MissingKey { .. }));
    assert!(
        e.to_string()
            .ends_with("missing.safetensors: no tensor named a.bias"),
        "{e}"
    );

    // A dtype change is a mismatch too (num_batches_tracked saved as float, say).
    let wrong_dtype = Architecture::new(
        "Dtype",
        vec![
            ParamSpec {
                dtype: DType::I64,
                ..spec("a.bias", &[4])
            },
            spec("a.weight", &[4, 3]),
            spec("b.weight", &[2, 4]),
        ],
    )
    .unwrap();
    let (msg, _) =
        mismatch_report(WeightStore::load_checked_against(&ok, &wrong_dtype, false).unwrap_err());
    assert!(msg.contains("expected (4,) I64, found (4,) F32"), "{msg}");
}

/// A copy of the golden weights with one key dropped, one added and one reshaped.
fn broken_track4d(dir: &Path) -> PathBuf {
    let st = WeightStore::load(golden_st()).unwrap();
    let mut map: HashMap<String, Tensor> = HashMap::new();
    for name in st.keys() {
        map.insert(name.to_string(), st.tensor(name).unwrap().clone());
    }
    map.remove("pn_head.linear1.bias");
    map.insert(
        "module.extra".into(),
        Tensor::zeros(2, DType::F32, &Device::Cpu).unwrap(),
    );
    let w = map["fd_layer.cp.linear.weight"].reshape((3, 1)).unwrap();
    map.insert("fd_layer.cp.linear.weight".into(), w);
    let path = dir.join("broken.safetensors");
    candle_core::safetensors::save(&map, &path).unwrap();
    path
}

#[test]
fn track4d_mismatch_is_refused_unless_partial() {
    let dir = tempfile::tempdir().unwrap();
    let path = broken_track4d(dir.path());
    let (msg, r) = mismatch_report(WeightStore::load_checked(&path, false).unwrap_err());
    assert_eq!(
        r.missing
            .iter()
            .map(|p| p.name.as_str())
            .collect::<Vec<_>>(),
        ["pn_head.linear1.bias"]
    );
    assert_eq!(
        r.unexpected
            .iter()
            .map(|t| t.name.as_str())
            .collect::<Vec<_>>(),
        ["module.extra"]
    );
    assert_eq!(
        r.mismatched
            .iter()
            .map(|m| m.name.as_str())
            .collect::<Vec<_>>(),
        ["fd_layer.cp.linear.weight"]
    );
    assert_eq!(r.matched, 359);
    assert!(msg.contains("--allow-partial"), "{msg}");
    let store = WeightStore::load_checked(&path, true).unwrap();
    assert_eq!(store.check(&Architecture::track4d()), r);
}

// ---------------------------------------------------------------------------------------------
// Corrupt and truncated files

fn expect_error_naming(path: &Path) -> WeightsError {
    let e = WeightStore::load(path).expect_err("corrupt file must not load");
    let msg = e.to_string();
    assert!(
        msg.contains(&path.display().to_string()),
        "error does not name the file: {msg}"
    );
    e
}

#[test]
fn truncated_and_corrupt_files_give_clear_errors_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let t7 = std::fs::read(golden_t7()).unwrap();
    let st = std::fs::read(golden_st()).unwrap();

    for (i, cut) in [10, 100, 60_000, t7.len() / 2, t7.len() - 30]
        .into_iter()
        .enumerate()
    {
        let p = dir.path().join(format!("cut{i}.t7"));
        std::fs::write(&p, &t7[..cut]).unwrap();
        let e = expect_error_naming(&p);
        assert!(
            matches!(
                e,
                WeightsError::Corrupt {
                    format: WeightFormat::PyTorchZip,
                    ..
                }
            ),
            "{e}"
        );
    }
    for (i, cut) in [9, 1000, st.len() / 2, st.len() - 1]
        .into_iter()
        .enumerate()
    {
        let p = dir.path().join(format!("cut{i}.safetensors"));
        std::fs::write(&p, &st[..cut]).unwrap();
        let e = expect_error_naming(&p);
        assert!(
            matches!(
                e,
                WeightsError::Corrupt { .. } | WeightsError::UnknownFormat { .. }
            ),
            "{e}"
        );
    }

    // A flipped byte inside a storage record: the CRC check catches it and names the tensor.
    let mut z = zip::ZipArchive::new(Cursor::new(&t7[..])).unwrap();
    let rec = z.by_name("weights/data/1").unwrap();
    let at = rec.data_start().unwrap() as usize + 17;
    drop(rec);
    let mut flipped = t7.clone();
    flipped[at] ^= 0x40;
    let p = dir.path().join("flipped.t7");
    std::fs::write(&p, &flipped).unwrap();
    let e = expect_error_naming(&p);
    let msg = e.to_string();
    assert!(matches!(e, WeightsError::BadTensor { .. }), "{msg}");
    assert!(
        msg.contains("pn_head.sa1.mlps.0.layer0.conv.weight"),
        "{msg}"
    );

    // A damaged pickle.
    let rec = z.by_name("weights/data.pkl").unwrap();
    let at = rec.data_start().unwrap() as usize;
    drop(rec);
    let mut bad = t7.clone();
    bad[at + 2] = 0xff; // the GLOBAL opcode after PROTO becomes an unknown opcode
    let p = dir.path().join("badpickle.t7");
    std::fs::write(&p, &bad).unwrap();
    let e = expect_error_naming(&p);
    assert!(
        matches!(
            e,
            WeightsError::Corrupt { .. } | WeightsError::BadTensor { .. }
        ),
        "{e}"
    );

    for (name, bytes) in [
        ("empty.t7", &b""[..]),
        ("text.t7", b"this is not a checkpoint\n"),
        ("legacy.pth", b"\x80\x02\x8a\x0al\xfc\x9cF\xf9 j\xa8P\x19."),
    ] {
        let p = dir.path().join(name);
        std::fs::write(&p, bytes).unwrap();
        let e = expect_error_naming(&p);
        assert!(matches!(e, WeightsError::UnknownFormat { .. }), "{e}");
    }
    let e = expect_error_naming(&dir.path().join("does-not-exist.t7"));
    assert!(matches!(e, WeightsError::Io { .. }), "{e}");
}

// ---------------------------------------------------------------------------------------------
// The binary

#[test]
fn inspect_lists_every_key_and_checks_the_architecture() {
    let out = run(&["inspect".as_ref(), golden_t7().as_os_str()]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let stdout = text(&out.stdout);
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), 361 + 2, "{stdout}");
    assert!(
        lines[0].starts_with("bin_score ") && lines[0].ends_with("()                f32"),
        "{}",
        lines[0]
    );
    assert!(lines
        .iter()
        .any(|l| l.starts_with("pn_head.sa1.mlps.0.layer0.conv.weight ")
            && l.contains("(16, 5, 1, 1)")));
    assert!(lines.iter().any(
        |l| l.contains("fc_layer.weightnet2.mlp_bns.2.num_batches_tracked") && l.ends_with("i64")
    ));
    assert!(
        lines[361].contains(
            "PyTorch zip-pickle format, 361 tensors, 1822495 float and 49 integer elements"
        ),
        "{}",
        lines[361]
    );
    assert_eq!(lines[362], "Track4D: 361/361 keys match");

    // Same listing for the safetensors copy (architecture order), apart from the summary line.
    let out2 = run(&["inspect".as_ref(), golden_st().as_os_str()]);
    assert!(out2.status.success());
    let stdout2 = text(&out2.stdout);
    let lines2: Vec<&str> = stdout2.lines().collect();
    assert_eq!(lines[..361], lines2[..361]);

    let dir = tempfile::tempdir().unwrap();
    let broken = broken_track4d(dir.path());
    let out = run(&["inspect".as_ref(), broken.as_os_str()]);
    assert_eq!(out.status.code(), Some(1), "mismatch exits 1");
    let stdout = text(&out.stdout);
    assert!(
        stdout.contains("missing key pn_head.linear1.bias (32,) F32"),
        "{stdout}"
    );
    assert!(
        stdout.contains("unexpected key module.extra (2,) F32"),
        "{stdout}"
    );
    assert!(stdout.contains("wrong shape or dtype for key fd_layer.cp.linear.weight: expected (1, 3) F32, found (3, 1) F32"), "{stdout}");
    assert!(
        stdout.trim_end().ends_with(
            "Track4D: 359/361 keys match, 1 missing, 1 unexpected, 1 with the wrong shape or dtype"
        ),
        "{stdout}"
    );

    let cut = dir.path().join("cut.t7");
    std::fs::write(&cut, &std::fs::read(golden_t7()).unwrap()[..5000]).unwrap();
    let out = run(&["inspect".as_ref(), cut.as_os_str()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        text(&out.stderr).contains(&cut.display().to_string()),
        "{}",
        text(&out.stderr)
    );
    assert!(out.stdout.is_empty());
}

fn dir_entries(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

#[test]
fn convert_round_trips_bitwise_and_refuses_mismatches() {
    let dir = tempfile::tempdir().unwrap();
    let outdir = dir.path().join("out");
    std::fs::create_dir(&outdir).unwrap();

    // The released-checkpoint variant (cuda:0) converts; the output reloads bitwise equal.
    let src_dir = dir.path().join("src");
    std::fs::create_dir(&src_dir).unwrap();
    let released = released_variant(&src_dir, "cuda:0", true);
    let out1 = outdir.join("model.safetensors");
    let o = run(&["convert".as_ref(), released.as_os_str(), out1.as_os_str()]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(
        text(&o.stdout).contains("361 tensors"),
        "{}",
        text(&o.stdout)
    );
    let back = WeightStore::load(&out1).unwrap();
    assert_eq!(back.format(), WeightFormat::SafeTensors);
    let input = WeightStore::load(&released).unwrap();
    assert_eq!(input.first_difference(&back), None);
    assert_eq!(
        back.first_difference(&WeightStore::load(golden_st()).unwrap()),
        None
    );

    // Deterministic: the golden CPU file gives the same bytes.
    let out2 = outdir.join("again.safetensors");
    let o = run(&[
        "convert".as_ref(),
        golden_t7().as_os_str(),
        out2.as_os_str(),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert_eq!(std::fs::read(&out1).unwrap(), std::fs::read(&out2).unwrap());

    // A mismatching input is refused: exit 2 (bad input), the keys named, nothing written.
    let broken = broken_track4d(dir.path());
    let refused = outdir.join("refused.safetensors");
    let o = run(&["convert".as_ref(), broken.as_os_str(), refused.as_os_str()]);
    assert_eq!(o.status.code(), Some(2));
    let err = text(&o.stderr);
    assert!(
        err.contains("missing key pn_head.linear1.bias") && err.contains("--allow-partial"),
        "{err}"
    );
    assert!(!refused.exists());

    // --allow-partial writes it, warning about each problem.
    let o = run(&[
        "convert".as_ref(),
        broken.as_os_str(),
        refused.as_os_str(),
        "--allow-partial".as_ref(),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(
        text(&o.stderr).contains("warning")
            && text(&o.stderr).contains("unexpected key module.extra")
    );
    let partial = WeightStore::load(&refused).unwrap();
    assert_eq!(
        partial.first_difference(&WeightStore::load(&broken).unwrap()),
        None
    );

    // A corrupt input: exit 2, the file named, no output and no temporary left behind.
    let cut = dir.path().join("cut.t7");
    std::fs::write(&cut, &std::fs::read(golden_t7()).unwrap()[..3_000_000]).unwrap();
    let never = outdir.join("never.safetensors");
    let o = run(&["convert".as_ref(), cut.as_os_str(), never.as_os_str()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        text(&o.stderr).contains(&cut.display().to_string()),
        "{}",
        text(&o.stderr)
    );
    assert_eq!(
        dir_entries(&outdir),
        [
            "again.safetensors",
            "model.safetensors",
            "refused.safetensors"
        ]
    );

    // Usage errors exit 2.
    let o = run(&["convert".as_ref(), golden_t7().as_os_str()]);
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn library_convert_matches_binary() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("w.safetensors");
    let done = convert_to_safetensors(golden_t7(), &out, &Architecture::track4d(), false).unwrap();
    assert_eq!(done.tensors, 361);
    assert_eq!(done.input_format, WeightFormat::PyTorchZip);
    assert!(done.report.is_ok());
    assert_eq!(
        std::fs::metadata(&out).unwrap().len() as usize,
        done.bytes_written
    );
    let store = WeightStore::load(&out).unwrap();
    store
        .save_safetensors(dir.path().join("w2.safetensors"))
        .unwrap();
    assert_eq!(
        std::fs::read(&out).unwrap(),
        std::fs::read(dir.path().join("w2.safetensors")).unwrap()
    );
}

// ---------------------------------------------------------------------------------------------
// Fuzzing the pickle reader and the loader: damaged input gives an error, never a panic.

mod fuzz {
    use super::*;
    use proptest::prelude::*;
    use ratrack::model::weights::pickle::read_state_dict;
    use std::sync::OnceLock;

    fn golden_pkl() -> &'static [u8] {
        static PKL: OnceLock<Vec<u8>> = OnceLock::new();
        PKL.get_or_init(|| {
            let mut z = zip::ZipArchive::new(std::fs::File::open(golden_t7()).unwrap()).unwrap();
            let mut v = Vec::new();
            z.by_name("weights/data.pkl")
                .unwrap()
                .read_to_end(&mut v)
                .unwrap();
            v
        })
    }

    fn golden_file() -> &'static [u8] {
        static T7: OnceLock<Vec<u8>> = OnceLock::new();
        T7.get_or_init(|| std::fs::read(golden_t7()).unwrap())
    }

    #[test]
    fn golden_pickle_reads_in_order() {
        let recs = read_state_dict(golden_pkl()).unwrap();
        let arch = Architecture::track4d();
        assert_eq!(recs.len(), 361);
        for (i, (r, p)) in recs.iter().zip(arch.params()).enumerate() {
            assert_eq!(r.name, p.name);
            assert_eq!(r.size, p.shape);
            assert_eq!(r.dtype, p.dtype);
            assert_eq!(r.location, "cpu");
            // torch numbers storages in the order it first meets them.
            assert_eq!(r.storage_key, i.to_string());
            assert_eq!((r.offset, r.storage_numel), (0, p.numel()));
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

        #[test]
        fn mutated_pickles_never_panic(
            edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..6),
            inserts in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..3),
        ) {
            let mut pkl = golden_pkl().to_vec();
            for (at, b) in edits {
                let n = pkl.len();
                pkl[at % n] = b;
            }
            for (at, b) in inserts {
                let n = pkl.len();
                pkl.insert(at % n, b);
            }
            if let Ok(recs) = read_state_dict(&pkl) {
                // Whatever parses is still a list of tensors with consistent views.
                for r in recs {
                    prop_assert_eq!(r.size.len(), r.stride.len());
                }
            }
        }

        #[test]
        fn every_strict_prefix_is_an_error(cut in 0usize..59_983) {
            let pkl = golden_pkl();
            let cut = cut % pkl.len();
            prop_assert!(read_state_dict(&pkl[..cut]).is_err());
        }

        #[test]
        fn opcode_soup_never_panics(body in proptest::collection::vec(
            prop_oneof![
                // Mostly opcodes torch uses, so that the machine gets somewhere.
                prop::sample::select(b"}]()tRbsuaeqhjrKMJX.\x85\x86\x87\x88\x89NQc0129".to_vec()),
                any::<u8>(),
            ],
            0..200,
        )) {
            let mut pkl = vec![0x80, 2];
            pkl.extend(body);
            let _ = read_state_dict(&pkl);
        }
    }

    proptest! {
        // Each case writes and loads a 7 MB file: few cases.
        #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

        #[test]
        fn damaged_checkpoints_load_or_fail_cleanly(
            flips in proptest::collection::vec((any::<usize>(), 1u8..=255), 1..4),
            in_pickle in any::<bool>(),
        ) {
            let mut bytes = golden_file().to_vec();
            // Aim half of the cases at data.pkl (the first ~60 kB), the rest anywhere.
            let span = if in_pickle { 60_100 } else { bytes.len() };
            for (at, x) in flips {
                bytes[at % span] ^= x;
            }
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("damaged.t7");
            std::fs::write(&path, &bytes).unwrap();
            match WeightStore::load(&path) {
                Ok(store) => {
                    // A flip that survives (e.g. in a record name or a timestamp) must not
                    // change any tensor silently: the CRC guards the data.
                    let golden = WeightStore::load(golden_st()).unwrap();
                    for name in store.keys() {
                        if let Some(g) = golden.tensor(name) {
                            use safetensors::View;
                            let t = store.tensor(name).unwrap();
                            if t.dims() == g.dims() && t.dtype() == g.dtype() && t.data() != g.data() {
                                // Only a flipped view offset or stride can reach here.
                                prop_assert!(in_pickle, "{} changed without a pickle edit", name);
                            }
                        }
                    }
                }
                Err(e) => prop_assert!(e.to_string().contains("damaged.t7"), "{}", e),
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Round trip of arbitrary tensors through safetensors (what `convert` writes).

mod round_trip {
    use super::*;
    use proptest::prelude::*;

    fn tensor_strategy() -> impl Strategy<Value = (Vec<usize>, u8, Vec<u8>)> {
        // shape up to 3 dims (0-d and empty dims included), a dtype tag, raw bytes
        (proptest::collection::vec(0usize..4, 0..4), 0u8..5).prop_flat_map(|(shape, dt)| {
            let numel: usize = shape.iter().product();
            let es = [4, 8, 8, 2, 4][dt as usize];
            (
                Just(shape),
                Just(dt),
                proptest::collection::vec(any::<u8>(), numel * es),
            )
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

        #[test]
        fn safetensors_round_trip_is_bitwise(
            tensors in proptest::collection::btree_map("[a-z]{1,3}(\\.[a-z0-9]{1,3}){0,2}", tensor_strategy(), 0..6)
        ) {
            use safetensors::View;
            let dtypes = [DType::F32, DType::F64, DType::I64, DType::F16, DType::I32];
            let list: Vec<(String, Tensor)> = tensors
                .iter()
                .map(|(name, (shape, dt, bytes))| {
                    let t = Tensor::from_raw_buffer(bytes, dtypes[*dt as usize], shape, &Device::Cpu).unwrap();
                    (name.clone(), t)
                })
                .collect();
            let store = WeightStore::from_tensors("mem", list).unwrap();
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("rt.safetensors");
            store.save_safetensors(&path).unwrap();
            // Random bytes may spell NaN or inf, which loading refuses by key.
            let non_finite = store.keys().any(|k| {
                let t = store.tensor(k).unwrap();
                t.dtype().is_float()
                    && t.to_dtype(DType::F64)
                        .and_then(|t| t.flatten_all())
                        .and_then(|t| t.to_vec1::<f64>())
                        .unwrap()
                        .iter()
                        .any(|v| !v.is_finite())
            });
            let back = match WeightStore::load(&path) {
                Ok(b) => {
                    prop_assert!(!non_finite);
                    b
                }
                Err(e) => {
                    prop_assert!(non_finite && e.to_string().contains("not finite"), "{}", e);
                    return Ok(());
                }
            };
            prop_assert_eq!(back.len(), store.len());
            prop_assert_eq!(store.first_difference(&back), None);
            for (name, (shape, _, bytes)) in &tensors {
                let t = back.tensor(name).unwrap();
                prop_assert_eq!(t.dims(), &shape[..]);
                prop_assert_eq!(&t.data()[..], &bytes[..]);
            }
            // Same tensors, same bytes.
            prop_assert_eq!(std::fs::read(&path).unwrap(), back.to_safetensors_bytes().unwrap());
        }
    }
}
