//! Training the RaTrack network in Rust (issue 8): a differentiable `Track4D` on candle's
//! autograd ([`net`], with PyTorch's backward rules for the custom pieces in [`ops`]), the
//! original `track_4d_loss` and the predicted → GT mapping ([`losses`]), one training
//! iteration of the original loop ([`step`]), Adam exactly as PyTorch ([`adam`]), and the
//! comparison with a golden training set of the original code ([`golden`]).
//!
//! The architecture and the checkpoint key names are the inference port's
//! ([`crate::model::arch::Architecture::track4d`]); the selections (FPS, ball query, three-NN,
//! kNN, DBSCAN, Sinkhorn / mutual best, the id rules) are its exact index code, run on
//! detached values.

pub mod adam;
pub mod config;
pub mod golden;
pub mod labels;
pub mod losses;
pub mod net;
pub mod ops;
pub mod report;
pub mod run;
pub mod step;

pub use adam::{Adam, AdamConfig};
pub use losses::{LossWeights, Stage};
pub use net::{Arithmetic, Pass, TrainNet};
pub use step::{train_step, StepConfig, StepGt, TrackState};
