//! Errors and warnings of the dataset layer. Every variant names the file it is about (and the
//! line for text files), so a binary can print it as is.

use std::fmt;
use std::path::{Path, PathBuf};

/// A problem that stops one read (a file, a frame, a root).
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// The file or directory could not be read.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The directory given as a VoD root is not one.
    #[error("{}: not a View-of-Delft root: {reason}", path.display())]
    NotVod { path: PathBuf, reason: String },
    /// A required per-frame file does not exist.
    #[error("{}: missing {what}", path.display())]
    Missing { path: PathBuf, what: &'static str },
    /// A radar `.bin` whose size is not a whole number of 28-byte records.
    #[error(
        "{}: size {len} bytes is not a multiple of 28 (7 little-endian f32 per point); truncated?",
        path.display()
    )]
    BinSize { path: PathBuf, len: u64 },
    /// A radar point with a NaN or infinite value.
    #[error("{}: point {index}: {field} is {value} (not finite)", path.display())]
    NonFinite {
        path: PathBuf,
        index: usize,
        field: &'static str,
        value: f32,
    },
    /// A malformed line of a text file (labels, calib, pose, ImageSets, clip table). `line` is
    /// 1-based; 0 means the file as a whole.
    /// A value or a count outside the documented range (`dataset::limits`).
    #[error("{}{}: {reason}", path.display(), match index { Some(i) => format!(": point {i}"), None => String::new() })]
    OutOfRange {
        path: PathBuf,
        index: Option<usize>,
        reason: String,
    },
    #[error("{}{}: {reason}", path.display(), LineSuffix(*line))]
    Parse {
        path: PathBuf,
        line: usize,
        reason: String,
    },
    /// `label_2` and `label_2_tracking` of one frame disagree on the number of objects.
    #[error(
        "{}: {moving_lines} label lines, but {}: {tracking_lines}; the files are paired by line index",
        moving.display(),
        tracking.display()
    )]
    LabelCountMismatch {
        moving: PathBuf,
        moving_lines: usize,
        tracking: PathBuf,
        tracking_lines: usize,
    },
    /// A clip name that is not in the clip table.
    #[error("unknown clip '{name}' (clip table: {table})")]
    UnknownClip { name: String, table: String },
}

struct LineSuffix(usize);
impl fmt::Display for LineSuffix {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.0 > 0 {
            write!(f, ":{}", self.0)
        } else {
            Ok(())
        }
    }
}

impl DatasetError {
    /// The file this error is about, when there is one.
    pub fn path(&self) -> Option<&Path> {
        match self {
            DatasetError::Io { path, .. }
            | DatasetError::NotVod { path, .. }
            | DatasetError::Missing { path, .. }
            | DatasetError::BinSize { path, .. }
            | DatasetError::NonFinite { path, .. }
            | DatasetError::OutOfRange { path, .. }
            | DatasetError::Parse { path, .. } => Some(path),
            DatasetError::LabelCountMismatch { moving, .. } => Some(moving),
            DatasetError::UnknownClip { .. } => None,
        }
    }

    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        DatasetError::Io {
            path: path.to_path_buf(),
            source,
        }
    }

    pub(crate) fn parse(path: &Path, line: usize, reason: impl Into<String>) -> Self {
        DatasetError::Parse {
            path: path.to_path_buf(),
            line,
            reason: reason.into(),
        }
    }
}

/// What kind of non-fatal problem a [`DatasetWarning`] reports, for callers that match on it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum WarningKind {
    /// A frame id of a clip has no radar `.bin`: the frame is skipped.
    MissingRadar,
    /// A frame has no pose file: its pose is `None`.
    MissingPose,
    /// A pose file is empty, short or malformed (the known broken files at clip starts): its pose
    /// is `None`.
    BrokenPose,
    /// A label file could not be read; the frame's labels are `None`.
    BrokenLabels,
    /// A `label_2` file whose field 2 is not a 0/1 moving flag (it was overwritten with the
    /// tracking release); the values are taken as track ids.
    LabelsAreTrackIds,
    /// Anything else the reader tolerated.
    Other,
}

/// A non-fatal problem, returned as a value so binaries can print it. The reader never panics
/// and never prints on its own.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetWarning {
    pub kind: WarningKind,
    /// The file the warning is about.
    pub path: PathBuf,
    /// The frame id, when the warning is about one frame.
    pub frame: Option<u32>,
    pub reason: String,
}

impl DatasetWarning {
    pub fn new(
        kind: WarningKind,
        path: impl Into<PathBuf>,
        frame: Option<u32>,
        reason: impl Into<String>,
    ) -> Self {
        Self {
            kind,
            path: path.into(),
            frame,
            reason: reason.into(),
        }
    }
}

impl fmt::Display for DatasetWarning {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "warning: {}: {}", self.path.display(), self.reason)
    }
}
