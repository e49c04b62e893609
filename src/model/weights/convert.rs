//! Converting any weight file to safetensors or to the original PyTorch zip-pickle format
//! (`ratrack-model convert`).

use std::fmt;
use std::path::Path;

use super::formats::{read_pytorch_zip, read_safetensors};
use super::{t7, ArchReport, WeightFormat, WeightStore, WeightsError};
use crate::model::arch::Architecture;

/// The formats [`convert_checkpoint`] writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OutputFormat {
    /// `torch.save(state_dict)`: the original `.t7` (see [`t7`](super::t7)).
    T7,
    SafeTensors,
}

impl OutputFormat {
    /// The format a file name asks for: `.t7`, `.pth` and `.pt` (any case) are PyTorch
    /// zip-pickle; anything else, `.safetensors` or no extension included, is safetensors.
    pub fn for_path(path: &Path) -> Self {
        match path.extension().and_then(|e| e.to_str()) {
            Some(e)
                if ["t7", "pth", "pt"]
                    .iter()
                    .any(|x| e.eq_ignore_ascii_case(x)) =>
            {
                OutputFormat::T7
            }
            _ => OutputFormat::SafeTensors,
        }
    }
}

impl From<OutputFormat> for WeightFormat {
    fn from(f: OutputFormat) -> Self {
        match f {
            OutputFormat::T7 => WeightFormat::PyTorchZip,
            OutputFormat::SafeTensors => WeightFormat::SafeTensors,
        }
    }
}

impl fmt::Display for OutputFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        WeightFormat::from(*self).fmt(f)
    }
}

/// What [`convert_checkpoint`] did.
#[derive(Clone, Debug)]
pub struct Conversion {
    pub input_format: WeightFormat,
    pub output_format: OutputFormat,
    pub tensors: usize,
    pub bytes_written: usize,
    /// The architecture check of the input (not ok only when partial files were allowed).
    pub report: ArchReport,
}

/// Convert any weight file to `format` at `output`, atomically. Refuses an output that is the
/// input file ([`WeightsError::SameFile`]), and an input that does not match `arch` unless
/// `allow_partial`. The encoded bytes are decoded again by this crate's own reader and compared
/// bitwise with the input before anything is written.
///
/// A PyTorch file gets its tensors in `state_dict` order: the input's order when the input is a
/// PyTorch file, `arch` order (unknown keys last) when it is safetensors, whose order means
/// nothing. Its archive folder is named after `output` ([`t7::t7_archive_name`]).
pub fn convert_checkpoint(
    input: impl AsRef<Path>,
    output: impl AsRef<Path>,
    format: OutputFormat,
    arch: &Architecture,
    allow_partial: bool,
) -> Result<Conversion, WeightsError> {
    let (input, output) = (input.as_ref(), output.as_ref());
    if crate::util::same_file(input, output) {
        return Err(WeightsError::SameFile {
            path: output.into(),
        });
    }
    let store = WeightStore::load(input)?;
    let report = store.ensure_matches(arch, allow_partial)?;
    let input_format = store.format();
    let bytes_written = write_verified(&store, input_format, arch, output, format)?;
    Ok(Conversion {
        input_format,
        output_format: format,
        tensors: store.len(),
        bytes_written,
        report,
    })
}

/// Encode `store` in `format`, decode the bytes again with this crate's own reader, compare
/// them bitwise with what was encoded, and only then write them to `output` atomically (a
/// `.t7`'s archive folder is named after `output`). Returns the bytes written.
///
/// A `.t7` gets `state_dict` order: `store`'s own when its order comes from a PyTorch file
/// (`order_from`), `arch` order (unknown keys last) otherwise, since a safetensors file's
/// order means nothing.
pub(super) fn write_verified(
    store: &WeightStore,
    order_from: WeightFormat,
    arch: &Architecture,
    output: &Path,
    format: OutputFormat,
) -> Result<usize, WeightsError> {
    let ordered;
    let store = if format == OutputFormat::T7 && order_from != WeightFormat::PyTorchZip {
        ordered = store.in_order_of(arch);
        &ordered
    } else {
        store
    };
    let (bytes, back) = match format {
        OutputFormat::SafeTensors => {
            let bytes = store.to_safetensors_bytes()?;
            let back = read_safetensors(output, &bytes)?;
            (bytes, back)
        }
        OutputFormat::T7 => {
            let bytes =
                t7::t7_bytes(&store.tensors, &t7::t7_archive_name(output)).map_err(|reason| {
                    WeightsError::Write {
                        path: output.into(),
                        reason,
                    }
                })?;
            let (back, _) = read_pytorch_zip(output, &bytes)?;
            (bytes, back)
        }
    };
    let back = WeightStore::build(output.into(), format.into(), back)?;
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
    Ok(bytes.len())
}

/// [`convert_checkpoint`] to safetensors.
pub fn convert_to_safetensors(
    input: impl AsRef<Path>,
    output: impl AsRef<Path>,
    arch: &Architecture,
    allow_partial: bool,
) -> Result<Conversion, WeightsError> {
    convert_checkpoint(
        input,
        output,
        OutputFormat::SafeTensors,
        arch,
        allow_partial,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    /// The golden weights (the fixture `weights.t7`) as safetensors, written into `dir`.
    fn golden_st(dir: &Path) -> PathBuf {
        let t7 =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/ratrack-forward/weights.t7");
        let path = dir.join("golden.safetensors");
        WeightStore::load(t7)
            .unwrap()
            .save_safetensors(&path)
            .unwrap();
        path
    }

    #[test]
    fn output_format_follows_the_extension() {
        for (name, f) in [
            ("model.last.t7", OutputFormat::T7),
            ("a/b.PTH", OutputFormat::T7),
            ("w.pt", OutputFormat::T7),
            ("w.safetensors", OutputFormat::SafeTensors),
            ("w.st", OutputFormat::SafeTensors),
            ("w", OutputFormat::SafeTensors),
            ("t7", OutputFormat::SafeTensors),
        ] {
            assert_eq!(OutputFormat::for_path(Path::new(name)), f, "{name}");
        }
        assert_eq!(OutputFormat::T7.to_string(), "PyTorch zip-pickle");
    }

    #[test]
    fn converts_both_ways_and_refuses_its_own_input() {
        let arch = Architecture::track4d();
        let dir = tempfile::tempdir().unwrap();
        let src = tempfile::tempdir().unwrap();
        let golden_st = golden_st(src.path());
        let t7 = dir.path().join("model.last.t7");
        let done = convert_checkpoint(&golden_st, &t7, OutputFormat::T7, &arch, false).unwrap();
        assert_eq!(
            (done.input_format, done.output_format, done.tensors),
            (WeightFormat::SafeTensors, OutputFormat::T7, 361)
        );
        assert_eq!(
            std::fs::metadata(&t7).unwrap().len() as usize,
            done.bytes_written
        );
        let back = WeightStore::load(&t7).unwrap();
        assert_eq!(back.format(), WeightFormat::PyTorchZip);
        // Safetensors back: the same bytes as the golden file's own encoding.
        let st = dir.path().join("back.safetensors");
        convert_checkpoint(&t7, &st, OutputFormat::SafeTensors, &arch, false).unwrap();
        let golden = WeightStore::load(&golden_st).unwrap();
        assert_eq!(
            std::fs::read(&st).unwrap(),
            golden.to_safetensors_bytes().unwrap()
        );
        // t7 -> t7 (same archive name): byte-identical.
        std::fs::create_dir(dir.path().join("sub")).unwrap();
        let again = dir.path().join("sub/model.last.t7");
        convert_checkpoint(&t7, &again, OutputFormat::T7, &arch, false).unwrap();
        assert_eq!(std::fs::read(&again).unwrap(), std::fs::read(&t7).unwrap());

        // The output is the input: refused, under any spelling, and the file is untouched.
        let before = std::fs::read(&t7).unwrap();
        let link = dir.path().join("link.t7");
        #[cfg(unix)]
        std::os::unix::fs::symlink(&t7, &link).unwrap();
        #[cfg(not(unix))]
        let link = t7.clone();
        let hard = dir.path().join("hard.t7");
        std::fs::hard_link(&t7, &hard).unwrap();
        for out in [
            t7.clone(),
            dir.path().join("sub/../model.last.t7"),
            // A folder that does not exist yet: the writer would create it, then go up.
            dir.path().join("new/../model.last.t7"),
            dir.path().join("new/deeper/../../sub/./../model.last.t7"),
            link,
            hard,
        ] {
            let e = convert_checkpoint(&t7, &out, OutputFormat::T7, &arch, false).unwrap_err();
            assert!(matches!(e, WeightsError::SameFile { .. }), "{e}");
            assert!(e.to_string().contains("the output is an input file"), "{e}");
            let e = convert_to_safetensors(&t7, &out, &arch, false).unwrap_err();
            assert!(matches!(e, WeightsError::SameFile { .. }), "{e}");
        }
        assert_eq!(std::fs::read(&t7).unwrap(), before);
        assert!(!dir.path().join("new").exists());
        // A relative spelling of the same file, and a different file in a missing folder.
        let cwd = std::env::current_dir().unwrap();
        let rel = pathdiff(&t7, &cwd);
        assert!(crate::util::same_file(&t7, &rel), "{}", rel.display());
        assert!(!crate::util::same_file(
            &t7,
            &dir.path().join("new/model.last.t7")
        ));
    }

    /// `target` relative to `base` (both absolute), through `..` as needed.
    fn pathdiff(target: &Path, base: &Path) -> PathBuf {
        let (t, b): (Vec<_>, Vec<_>) = (target.components().collect(), base.components().collect());
        let common = t.iter().zip(&b).take_while(|(x, y)| x == y).count();
        let mut out = PathBuf::new();
        for _ in common..b.len() {
            out.push("..");
        }
        out.extend(&t[common..]);
        out
    }
}
