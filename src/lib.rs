//! ratrack: a toolkit for 4D-radar moving-object tracking research on View-of-Delft.
//!
//! The library follows the data's path, one module per stage:
//!
//! * [`dataset`]: the VoD on-disk format (radar scans, labels, calibration, poses, clips)
//!   and the synthetic VoD generator;
//! * [`log`]: the MCAP layer: writing converted frames and reading them back as typed records;
//! * [`tracker`]: the tracking pipeline (motion segmentation, DBSCAN, association, track management);
//! * [`model`]: the RaTrack network on candle, checkpoint-compatible with the original;
//! * [`eval`]: point-IoU tracking metrics and sweeps;
//! * [`report`]: CSV, plots and the readable report;
//! * [`viz`]: the Rerun recording;
//! * `train` (feature `candle`): training the RaTrack network (differentiable forward, losses,
//!   Adam, GT from labels, the training loop and its run directory);
//! * [`pipeline`]: the application layer above them all (building the tracker a tool asked
//!   for, the replay loop and its outputs);
//! * [`cli`]: what the binaries share (`--quiet`/`--verbose`, exit codes, error printing).
//!
//! No stage imports a later one, and nothing but [`pipeline`] imports more than the stages it
//! consumes (`tests/module_graph.rs` fails on a cycle). The binaries under `src/bin/` are thin
//! command-line front ends over these modules.

pub mod cli;
pub mod dataset;
pub mod eval;
pub mod log;
#[cfg(feature = "candle")]
pub mod model;
pub mod pipeline;
pub mod report;
pub mod tracker;
#[cfg(feature = "candle")]
pub mod train;
pub mod util;
pub mod viz;

/// The skip rule of the integration tests (`tests/common/skip.rs`), for the unit tests.
#[cfg(test)]
#[path = "../tests/common/skip.rs"]
pub(crate) mod test_skip;
