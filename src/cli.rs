//! What every command-line tool shares: the `--quiet`/`--verbose` flags, the exit-code
//! convention and the one way an error is printed.
//!
//! Exit codes (README "Exit codes"), the same for all six binaries:
//!
//! * `0`: success;
//! * `1`: the work failed while running: an output could not be written, an internal error,
//!   or a check the tool was asked to make found a difference (`ratrack-model inspect` on a
//!   checkpoint that does not match the architecture, a parity check that failed);
//! * `2`: usage or bad input: a flag or argument clap refuses, an input that is missing,
//!   malformed or holds bad values, an invalid configuration, an output path that is an input;
//! * `130`: interrupted (Ctrl-C/SIGTERM), after cleaning up (`ratrack-train` saves a resumable
//!   checkpoint first).
//!
//! The class of an error is read from the typed library errors in its `anyhow` chain
//! ([`ErrorClass::of`]); an error the library does not type counts as a runtime failure.

use std::process::ExitCode;

use crate::util::{set_verbosity, Verbosity};

/// `-q/--quiet` and `-v/--verbose`, flattened into every tool's arguments.
#[derive(Debug, Clone, Copy, Default, clap::Args)]
pub struct VerbosityFlags {
    /// Print only warnings and errors: no progress bars, no summaries on stderr (stdout output,
    /// such as --json, is unchanged). The RATRACK_QUIET environment variable does the same.
    #[arg(short, long, global = true, conflicts_with = "verbose")]
    pub quiet: bool,
    /// Also print details: the effective settings, each input opened, timings.
    #[arg(short, long, global = true)]
    pub verbose: bool,
}

impl VerbosityFlags {
    /// Make these flags the process's verbosity (read by [`crate::util::verbosity`]).
    pub fn apply(&self) -> Verbosity {
        let v = if self.quiet {
            Verbosity::Quiet
        } else if self.verbose {
            Verbosity::Verbose
        } else {
            Verbosity::Normal
        };
        set_verbosity(v);
        crate::util::verbosity()
    }
}

/// What kind of failure an error is, which picks the exit code.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ErrorClass {
    /// Usage or bad input: exit 2.
    Input,
    /// A failure while doing valid work: exit 1.
    Runtime,
}

impl ErrorClass {
    pub fn exit_code(self) -> ExitCode {
        ExitCode::from(match self {
            ErrorClass::Input => 2,
            ErrorClass::Runtime => 1,
        })
    }

    /// The class of the first typed error in the chain (outermost first).
    pub fn of(err: &anyhow::Error) -> ErrorClass {
        for c in err.chain() {
            if let Some(k) = classify(c) {
                return k;
            }
        }
        ErrorClass::Runtime
    }
}

/// A usage error raised by a binary itself (conflicting outputs, a missing argument clap
/// cannot express): exit 2.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(pub String);

/// Bad input found by a binary (or an untyped library error that is about an input): exit 2,
/// without the `--help` hint.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct InputError(pub String);

/// Mark an error as bad input (exit 2), keeping its text.
pub fn bad_input(e: anyhow::Error) -> anyhow::Error {
    InputError(error_text(&e)).into()
}

/// `bail!` with a [`UsageError`].
#[macro_export]
macro_rules! usage_bail {
    ($($arg:tt)*) => {
        return Err($crate::cli::UsageError(format!($($arg)*)).into())
    };
}

fn classify(e: &(dyn std::error::Error + 'static)) -> Option<ErrorClass> {
    use crate::dataset::DatasetError;
    use crate::eval::EvalError;
    use crate::log::LogError;
    use crate::tracker::results::ResultsError;
    use crate::tracker::TrackerError;
    use ErrorClass::{Input, Runtime};
    if e.is::<UsageError>() || e.is::<InputError>() || e.is::<clap::Error>() {
        return Some(Input);
    }
    // Every dataset error is about what was read (its I/O errors are reads of inputs).
    if e.is::<DatasetError>() {
        return Some(Input);
    }
    if let Some(l) = e.downcast_ref::<LogError>() {
        return Some(match l {
            LogError::Write { .. } => Runtime,
            _ => Input,
        });
    }
    if let Some(c) = e.downcast_ref::<crate::log::ConvertError>() {
        return Some(match c {
            crate::log::ConvertError::Dataset(_) => Input,
            crate::log::ConvertError::Log(LogError::Write { .. }) => Runtime,
            crate::log::ConvertError::Log(_) => Input,
        });
    }
    if e.is::<EvalError>() || e.is::<ResultsError>() || e.is::<TrackerError>() {
        return Some(Input);
    }
    if e.is::<crate::tracker::dbscan::DbscanError>()
        || e.is::<crate::dataset::select::SelectError>()
        || e.is::<crate::dataset::boxes::BoxError>()
    {
        return Some(Input);
    }
    if let Some(s) = e.downcast_ref::<crate::dataset::synth::SynthError>() {
        use crate::dataset::synth::SynthError as S;
        return Some(match s {
            S::Io { .. } => Runtime,
            _ => Input,
        });
    }
    if let Some(r) = e.downcast_ref::<crate::pipeline::replay::ReplayError>() {
        use crate::pipeline::replay::ReplayError as R;
        return match r {
            // The wrapped error decides (its class is found further down the chain, or here).
            R::Log(l) => classify(l),
            R::Tracker(_) | R::Frame { .. } => Some(Input),
            R::Viz(_) | R::Io { .. } => Some(Runtime),
        };
    }
    if e.is::<crate::viz::VizError>() || e.is::<crate::report::table::TableError>() {
        return Some(Runtime);
    }
    #[cfg(feature = "candle")]
    {
        if e.is::<crate::train::run::TrainInputError>() {
            return Some(Input);
        }
        use crate::model::weights::WeightsError as W;
        use crate::model::ModelError as M;
        if let Some(w) = e.downcast_ref::<W>() {
            return Some(match w {
                W::Write { .. } => Runtime,
                _ => Input,
            });
        }
        if let Some(m) = e.downcast_ref::<M>() {
            return match m {
                M::Weights(w) => classify(w),
                M::Load { .. }
                | M::MissingWeight(_)
                | M::WeightShape { .. }
                | M::BadInput(_)
                | M::Golden { .. }
                | M::Tracker(_)
                | M::Dbscan(_) => Some(Input),
                _ => Some(Runtime),
            };
        }
    }
    // A bare I/O error (not wrapped by a reader) comes from writing an output.
    if e.is::<std::io::Error>() {
        return Some(Runtime);
    }
    None
}

/// The error's message with each cause appended once: library errors already quote their
/// cause (`{path}: {source}`), so a cause whose text is already there is not repeated.
pub fn error_text(err: &anyhow::Error) -> String {
    let mut msg = err.to_string();
    for c in err.chain().skip(1) {
        let c = c.to_string();
        if !msg.contains(&c) {
            msg = format!("{msg}: {c}");
        }
    }
    msg
}

/// Print `tool: error: ...` once and return the exit code of its class.
pub fn fail(tool: &str, err: &anyhow::Error) -> ExitCode {
    let class = ErrorClass::of(err);
    eprintln!("{tool}: error: {}", error_text(err));
    if class == ErrorClass::Input && err.chain().any(|c| c.is::<UsageError>()) {
        eprintln!("Run `{tool} --help` for usage.");
    }
    class.exit_code()
}

/// Print a warning (shown at every verbosity).
pub fn warn(tool: &str, msg: impl std::fmt::Display) {
    eprintln!("{tool}: warning: {msg}");
}

/// Print a progress/summary line on stderr, unless `--quiet`.
pub fn info(msg: impl std::fmt::Display) {
    if crate::util::verbosity() >= Verbosity::Normal {
        eprintln!("{msg}");
    }
}

/// Print a detail on stderr, only with `--verbose`.
pub fn detail(msg: impl std::fmt::Display) {
    if crate::util::verbosity() >= Verbosity::Verbose {
        eprintln!("{msg}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn classes_follow_the_typed_error() {
        let e: anyhow::Error = UsageError("x".into()).into();
        assert_eq!(ErrorClass::of(&e), ErrorClass::Input);
        let e: anyhow::Error = crate::dataset::DatasetError::Missing {
            path: "a".into(),
            what: "labels",
        }
        .into();
        assert_eq!(ErrorClass::of(&e.context("reading")), ErrorClass::Input);
        let e: anyhow::Error = std::io::Error::other("disk full").into();
        assert_eq!(ErrorClass::of(&e), ErrorClass::Runtime);
        let e = anyhow::anyhow!("untyped");
        assert_eq!(ErrorClass::of(&e), ErrorClass::Runtime);
    }

    #[test]
    fn a_cause_already_quoted_is_printed_once() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "No such file or directory");
        let e = crate::dataset::DatasetError::Io {
            path: "x.bin".into(),
            source: io,
        };
        let text = error_text(&anyhow::Error::from(e));
        assert_eq!(text.matches("No such file").count(), 1, "{text}");
    }
}
