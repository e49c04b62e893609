//! The RaTrack network on candle-core, checkpoint-compatible with the original code.

pub mod arch;
pub mod weights;
