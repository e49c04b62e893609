//! What a checkpoint holds against an [`Architecture`]: per-tensor info, mismatches and the
//! report `ratrack-model inspect` prints.

use std::fmt;

use candle_core::DType;

use crate::model::arch::ParamSpec;

/// Name, shape and dtype of one stored tensor.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TensorInfo {
    pub name: String,
    pub shape: Vec<usize>,
    pub dtype: DType,
}

/// A stored tensor whose shape or dtype differs from the architecture's.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Mismatch {
    pub name: String,
    pub expected_shape: Vec<usize>,
    pub expected_dtype: DType,
    pub found_shape: Vec<usize>,
    pub found_dtype: DType,
}

/// The result of comparing a [`WeightStore`] with an [`Architecture`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ArchReport {
    /// The architecture's name, e.g. `Track4D`.
    pub arch: String,
    /// Expected keys absent from the file, in architecture order.
    pub missing: Vec<ParamSpec>,
    /// Stored keys the architecture does not have, in file order.
    pub unexpected: Vec<TensorInfo>,
    /// Keys present in both with a different shape or dtype, in architecture order.
    pub mismatched: Vec<Mismatch>,
    /// Keys present in both with the expected shape and dtype.
    pub matched: usize,
    /// Number of entries the architecture expects.
    pub expected: usize,
}

impl ArchReport {
    /// True when every expected key is present with the right shape and dtype and nothing else
    /// is stored.
    pub fn is_ok(&self) -> bool {
        self.missing.is_empty() && self.unexpected.is_empty() && self.mismatched.is_empty()
    }

    /// One line: `Track4D: 361/361 keys match` or `Track4D: 358/361 keys match, 1 missing, ...`.
    pub fn summary(&self) -> String {
        let mut s = format!(
            "{}: {}/{} keys match",
            self.arch, self.matched, self.expected
        );
        if !self.missing.is_empty() {
            s += &format!(", {} missing", self.missing.len());
        }
        if !self.unexpected.is_empty() {
            s += &format!(", {} unexpected", self.unexpected.len());
        }
        if !self.mismatched.is_empty() {
            s += &format!(", {} with the wrong shape or dtype", self.mismatched.len());
        }
        s
    }

    /// Every problem, one per line, each naming its key.
    pub fn problems(&self) -> Vec<String> {
        let mut out = Vec::new();
        for p in &self.missing {
            out.push(format!(
                "missing key {} {} {:?}",
                p.name,
                fmt_shape(&p.shape),
                p.dtype
            ));
        }
        for t in &self.unexpected {
            out.push(format!(
                "unexpected key {} {} {:?}",
                t.name,
                fmt_shape(&t.shape),
                t.dtype
            ));
        }
        for m in &self.mismatched {
            out.push(format!(
                "wrong shape or dtype for key {}: expected {} {:?}, found {} {:?}",
                m.name,
                fmt_shape(&m.expected_shape),
                m.expected_dtype,
                fmt_shape(&m.found_shape),
                m.found_dtype
            ));
        }
        out
    }
}

/// How many problems an error message lists before "and N more".
const MAX_LISTED: usize = 12;

impl fmt::Display for ArchReport {
    /// The summary, then up to a dozen problems; use [`ArchReport::problems`] for all of them.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.summary())?;
        let problems = self.problems();
        for p in problems.iter().take(MAX_LISTED) {
            write!(f, "\n  {p}")?;
        }
        if problems.len() > MAX_LISTED {
            write!(f, "\n  ... and {} more", problems.len() - MAX_LISTED)?;
        }
        Ok(())
    }
}

/// `(16, 5, 1, 1)`, `()` for a 0-d tensor, `(3,)` for one dimension, as PyTorch prints them.
pub fn fmt_shape(shape: &[usize]) -> String {
    match shape {
        [] => "()".into(),
        [d] => format!("({d},)"),
        _ => {
            let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
            format!("({})", dims.join(", "))
        }
    }
}
