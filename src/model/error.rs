//! Errors of the network port.

use std::path::PathBuf;

/// What can go wrong building or running the network.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("weights {path}: {message}")]
    Load { path: PathBuf, message: String },
    #[error("missing weight `{0}`")]
    MissingWeight(String),
    #[error("weight `{name}` has shape {got:?}, the architecture needs {expected:?}")]
    WeightShape {
        name: String,
        expected: Vec<usize>,
        got: Vec<usize>,
    },
    #[error("bad input: {0}")]
    BadInput(String),
    #[error("golden data {path}: {message}")]
    Golden { path: PathBuf, message: String },
    #[error(transparent)]
    Weights(#[from] super::weights::WeightsError),
    #[error(transparent)]
    Tracker(#[from] crate::tracker::TrackerError),
    #[error(transparent)]
    Dbscan(#[from] crate::tracker::dbscan::DbscanError),
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

pub type Result<T> = std::result::Result<T, ModelError>;
