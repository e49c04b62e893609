use std::path::PathBuf;

/// Errors of the MCAP layer. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },

    /// The file is not MCAP at all (bad magic, empty, too short).
    #[error("{path}: not an MCAP file: {reason}")]
    NotMcap { path: PathBuf, reason: String },

    /// A valid MCAP that was not written by ratrack, or lacks a channel a ratrack log must have.
    #[error("{path}: not a ratrack log: {reason}")]
    Foreign { path: PathBuf, reason: String },

    /// The MCAP structure is damaged (not merely cut off at the end).
    #[error("{path}: corrupt MCAP: {reason}")]
    Corrupt { path: PathBuf, reason: String },

    /// A message that does not decode or contradicts its frame's `/vod/frame` record.
    #[error("{path}: frame {frame:05}: bad {topic} message: {reason}")]
    BadMessage {
        path: PathBuf,
        frame: u32,
        topic: String,
        reason: String,
    },

    /// Writing failed (the partial output is removed).
    #[error("{path}: writing MCAP: {reason}")]
    Write { path: PathBuf, reason: String },

    /// The caller used the writer API wrongly (unknown channel, invalid record).
    #[error("{path}: {reason}")]
    Usage { path: PathBuf, reason: String },
}

impl LogError {
    pub fn path(&self) -> &std::path::Path {
        match self {
            LogError::Io { path, .. }
            | LogError::NotMcap { path, .. }
            | LogError::Foreign { path, .. }
            | LogError::Corrupt { path, .. }
            | LogError::BadMessage { path, .. }
            | LogError::Write { path, .. }
            | LogError::Usage { path, .. } => path,
        }
    }
}
