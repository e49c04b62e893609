//! `ratrack-model convert` to the original PyTorch format and back, on the fixture weights
//! (`tests/fixtures/ratrack-forward/weights.t7`, as safetensors: `common::golden_st`): the
//! output format follows the extension or `--to`, and converting a file onto itself is a usage
//! error.

#![cfg(feature = "candle")]

use std::path::Path;
use std::process::{Command, Output};

use ratrack::model::weights::{WeightFormat, WeightStore};

mod common;
use common::golden_st;

fn run(args: &[&Path]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ratrack-model"))
        .args(args)
        .output()
        .expect("run ratrack-model")
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

#[test]
fn convert_writes_t7_by_extension_or_flag_and_refuses_its_input() {
    let dir = tempfile::tempdir().unwrap();
    let convert = Path::new("convert");
    let golden = WeightStore::load(golden_st()).unwrap();

    // .t7 by extension.
    let t7 = dir.path().join("model.last.t7");
    let o = run(&[convert, &golden_st(), &t7]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let out = text(&o.stdout);
    assert!(
        out.contains("-> ") && out.contains("(PyTorch zip-pickle, "),
        "{out}"
    );
    let back = WeightStore::load(&t7).unwrap();
    assert_eq!(back.format(), WeightFormat::PyTorchZip);
    assert_eq!(golden.first_difference(&back), None);

    // --to overrides the extension both ways.
    let forced = dir.path().join("forced.safetensors");
    let o = run(&[convert, &t7, &forced, Path::new("--to"), Path::new("t7")]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert_eq!(
        WeightStore::load(&forced).unwrap().format(),
        WeightFormat::PyTorchZip
    );
    let st = dir.path().join("back.t7");
    let o = run(&[
        convert,
        &t7,
        &st,
        Path::new("--to"),
        Path::new("safetensors"),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert_eq!(
        std::fs::read(&st).unwrap(),
        golden.to_safetensors_bytes().unwrap()
    );
    // No extension: safetensors.
    let plain = dir.path().join("plain");
    let o = run(&[convert, &t7, &plain]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert_eq!(
        WeightStore::load(&plain).unwrap().format(),
        WeightFormat::SafeTensors
    );

    // t7 -> t7 is byte-identical (same file name, so the same archive folder).
    std::fs::create_dir(dir.path().join("again")).unwrap();
    let again = dir.path().join("again/model.last.t7");
    let o = run(&[convert, &t7, &again]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert_eq!(std::fs::read(&again).unwrap(), std::fs::read(&t7).unwrap());

    // convert A A: exit 2, a clear message, the file untouched.
    let before = std::fs::read(&t7).unwrap();
    let o = run(&[convert, &t7, &dir.path().join("again/../model.last.t7")]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o.stderr));
    assert!(
        text(&o.stderr).contains("the output is an input file"),
        "{}",
        text(&o.stderr)
    );
    assert_eq!(std::fs::read(&t7).unwrap(), before);

    // A bad --to value is a clap usage error.
    let o = run(&[convert, &t7, &st, Path::new("--to"), Path::new("onnx")]);
    assert_eq!(o.status.code(), Some(2));
    let o = run(&[convert, Path::new("--help")]);
    assert!(text(&o.stdout).contains("t7") && text(&o.stdout).contains(".pth"));
}

/// `ratrack-model average`: the mean of two checkpoints, element by element (floats) and the
/// larger count (integer buffers), the same bytes twice, in either format; one input, or an
/// output that is an input, is a usage error.
#[test]
fn average_is_the_elementwise_mean_and_refuses_bad_arguments() {
    let dir = tempfile::tempdir().unwrap();
    let average = Path::new("average");
    let a = golden_st();
    let b = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("datasets/models/ratrack-synth/model.safetensors");
    let out = dir.path().join("mean.safetensors");
    let o = run(&[average, &a, &b, Path::new("--out"), &out]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(
        text(&o.stdout).contains("mean of 2 checkpoints"),
        "{}",
        text(&o.stdout)
    );
    let (sa, sb, mean) = (
        WeightStore::load(&a).unwrap(),
        WeightStore::load(&b).unwrap(),
        WeightStore::load(&out).unwrap(),
    );
    assert_eq!(mean.len(), sa.len());
    for key in [
        "pn_head.sa1.mlps.0.layer0.conv.weight",
        "pn_head.sa1.mlps.0.layer0.bn.bn.running_var",
        "affinity.affinity.8.bias",
    ] {
        let v = |s: &WeightStore| {
            s.get(key)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap()
        };
        let (va, vb, vm) = (v(&sa), v(&sb), v(&mean));
        assert!(
            va != vb,
            "{key}: the two inputs must differ for the test to mean anything"
        );
        for i in 0..va.len() {
            let want = ((va[i] as f64 + vb[i] as f64) / 2.0) as f32;
            assert_eq!(vm[i], want, "{key}[{i}]");
        }
    }
    let count = |s: &WeightStore| {
        s.tensor("pn_head.sa1.mlps.0.layer0.bn.bn.num_batches_tracked")
            .unwrap()
            .to_scalar::<i64>()
            .unwrap()
    };
    assert_eq!(count(&mean), count(&sa).max(count(&sb)));

    // Deterministic, and the .t7 output holds the same tensors.
    let again = dir.path().join("again.safetensors");
    assert!(run(&[average, &a, &b, Path::new("--out"), &again])
        .status
        .success());
    assert_eq!(std::fs::read(&out).unwrap(), std::fs::read(&again).unwrap());
    let t7 = dir.path().join("mean.t7");
    assert!(run(&[average, &a, &b, Path::new("-o"), &t7])
        .status
        .success());
    let back = WeightStore::load(&t7).unwrap();
    assert_eq!(back.format(), WeightFormat::PyTorchZip);
    assert_eq!(mean.first_difference(&back), None);

    // Usage errors (exit 2), nothing written.
    let none = dir.path().join("none.safetensors");
    let o = run(&[average, &a, Path::new("--out"), &none]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o.stderr));
    let o = run(&[average, &a, &out, Path::new("--out"), &out]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o.stderr));
    assert!(
        text(&o.stderr).contains("the output is an input file"),
        "{}",
        text(&o.stderr)
    );
    assert!(!none.exists());
}
