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
        text(&o.stderr).contains("the output is the input file"),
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
