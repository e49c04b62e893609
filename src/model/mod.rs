//! The RaTrack network on candle-core, checkpoint-compatible with the original code.
//!
//! One module per layer, weights loaded by their checkpoint key names:
//! [`ops`] (the custom CUDA point ops), [`geometry`] (FPS levels, ball-query groups, three-NN
//! weights of a cloud), [`pointnet`] (PNHead), [`cost_volume`] (FeatureCorrelator),
//! [`classifier`] (ClsPredictor), [`gru`], [`flow`] (FlowDecoder), [`cluster`] (descriptors and
//! DBSCAN), [`association`] (object vectors, Affinity, Sinkhorn, matching, ids), and
//! [`network`] (Track4D). [`golden`] compares a run with a golden forward set.

pub mod arch;
pub mod weights;

pub mod association;
pub mod capture;
pub mod classifier;
pub mod cluster;
pub mod cost_volume;
pub mod dense;
pub mod error;
pub mod flow;
pub mod geometry;
pub mod golden;
pub mod gru;
pub mod net_tracker;
pub mod network;
pub mod ops;
pub mod params;
pub mod pointnet;

pub use error::{ModelError, Result};
pub use net_tracker::RatrackNetTracker;
pub use network::{NetOptions, NetState, RadarCloud, RatrackNet, StepOutput};
