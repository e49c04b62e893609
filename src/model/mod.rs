//! The RaTrack network on candle-core, checkpoint-compatible with the original code.
//!
//! One module per layer, weights loaded by their checkpoint key names:
//! [`ops`] (the custom CUDA point ops), [`geometry`] (FPS levels, ball-query groups, three-NN
//! weights of a cloud), [`pointnet`] (PNHead), [`cost_volume`] (FeatureCorrelator),
//! [`classifier`] (ClsPredictor), [`gru`], [`flow`] (FlowDecoder), [`cluster`] (descriptors and
//! DBSCAN), [`association`] (object vectors, Affinity, Sinkhorn, matching, ids), and
//! [`network`] (Track4D). [`golden`] compares a run with a golden forward set, and
//! [`net_tracker`] puts the network behind [`crate::tracker::Tracker`] for `ratrack-replay`.
//! Clustering, Sinkhorn matching and the id rules are `ratrack::tracker`'s ([`crate::tracker::Dbscan`],
//! [`crate::tracker::sinkhorn::mutual_best`], [`crate::tracker::RatrackManager`]).
//!
//! # Parity
//! With [`NetOptions::default`] the port reproduces the original (golden set
//! `tests/fixtures/ratrack-forward`: every tensor within ~1e-6 relative, every index exact;
//! `tests/model_parity.rs`, `ratrack-model check`). The algebra that makes it fast keeps the
//! numbers (to float rounding):
//! * BatchNorm folded into the preceding 1×1 conv;
//! * the first layer of every SA scale, of the cost volume and of the affinity MLP split by
//!   input blocks, so per-point (per-object) terms are computed once instead of once per pair;
//! * FPS padding copies (N < 512) share one feature row ("slots" in [`geometry`]), and each
//!   ball's MLP runs only on its distinct members (max-pooling ignores repeats);
//! * the selections (FPS, ball query, three-NN) computed once per cloud for both PointNet++
//!   heads; with [`NetOptions::reuse_backbone`] also carried from a frame's pc1 to the next
//!   frame's pc2;
//!
//! # Options beyond the original (all off by default)
//! [`NetOptions::reuse_backbone`] (identical numbers), [`NetOptions::dbscan_slice`]
//! (`RcsVr`: cluster on `[xyz, flow, RCS, v_r]` instead of the original's `[xyz, flow, v_r,
//! prop0]`), [`NetOptions::coasting`] (coasting tracks from `ratrack::tracker`).
//!
//! # Degenerate input (where the original crashed or is undefined)
//! * fewer than 16 points in a cloud: the cost-volume kNN takes all points there are, and the
//!   sums run over them (the original's `topk` failed and the run crashed);
//! * an empty previous frame: zero cost volume; an empty current frame: no objects (the
//!   previous objects end, or coast with the coasting option);
//! * a NaN/inf coordinate or feature, or a feature/point count mismatch: an error.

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
pub mod net_segmenter;
pub mod net_tracker;
pub mod network;
pub mod ops;
pub mod params;
pub mod pointnet;

pub use association::AffinityCentroid;
pub use error::{ModelError, Result};
pub use flow::TemporalFeature;
pub use net_segmenter::NetworkSegmenter;
pub use net_tracker::RatrackNetTracker;
pub use network::{InputVelocity, NetOptions, NetState, RadarCloud, RatrackNet, StepOutput};
