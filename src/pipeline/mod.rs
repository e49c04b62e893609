//! The application layer: what the tools run, assembled from the stage modules below it.
//!
//! Every other module is one stage of the data's path and knows nothing of the stages after it
//! (`dataset` → `log` → `tracker` / `model` → `eval` → `report`, with `viz` beside them).
//! This module is the one place that puts them together:
//!
//! * [`build_tracker`]: the tracker a tool asked for ([`TrackerKind`]), the classical pipeline
//!   of `crate::tracker` or the RaTrack network of `crate::model`;
//! * [`replay`]: a log fed frame by frame through a tracker, with its outputs (MCAP tracker
//!   channels, RaTrack result files, the Rerun recording of `crate::viz`);
//! * [`evaluate`]: `ratrack-eval`'s run: inputs, runs, clip filter, default sweeps, and the
//!   `crate::report::Report` the output writers take;
//! * `train` (feature `candle`): the end of a training run (`crate::train`), the trained
//!   network's tracking metrics on the val split beside the classical tracker's.
//!
//! A new tracker is a `crate::tracker::Tracker` implementation plus one arm in
//! [`build_tracker`]; a new output of a replay is one more writer in [`replay`].

pub mod evaluate;
pub mod replay;
#[cfg(feature = "candle")]
pub mod train;

use std::path::Path;

use crate::tracker::{classical, Tracker, TrackerConfig, TrackerError, TrackerKind};

/// Options for [`build_tracker`] beyond the config.
#[derive(Debug, Clone, Default)]
pub struct TrackerOptions<'a> {
    /// Weights file of a learned tracker.
    pub weights: Option<&'a Path>,
}

/// The classical tracker on the RaTrack network's motion segmentation
/// ([`crate::model::NetworkSegmenter`]).
fn network_segmented(
    cfg: TrackerConfig,
    opts: &TrackerOptions,
) -> Result<Box<dyn Tracker>, TrackerError> {
    #[cfg(feature = "candle")]
    {
        let weights = opts.weights.ok_or_else(|| {
            TrackerError::Unavailable(
                "classical".into(),
                "segmentation.method = \"network\" needs the network's weights (--weights FILE)"
                    .into(),
            )
        })?;
        let segmenter = crate::model::NetworkSegmenter::from_config(weights, &cfg)
            .map_err(|e| TrackerError::Other(e.to_string()))?;
        let mut t = classical::classical_tracker(cfg);
        t.segmenter = Box::new(segmenter);
        Ok(Box::new(t))
    }
    #[cfg(not(feature = "candle"))]
    {
        let _ = (cfg, opts);
        Err(TrackerError::Unavailable(
            "classical".into(),
            "segmentation.method = \"network\": this build has no RaTrack network (rebuild with the cargo feature `candle`, on by default)".into(),
        ))
    }
}

/// The constructor hook per tracker kind, used by `ratrack-replay --tracker`.
///
/// `classical` needs no weights (`crate::tracker::classical::classical_tracker`). `ratrack` is the RaTrack
/// network, `crate::model::RatrackNetTracker::from_config(weights, cfg)`; it needs
/// `opts.weights` and reuses the tracker stages (DBSCAN, Sinkhorn matcher and track managers).
pub fn build_tracker(
    kind: TrackerKind,
    cfg: TrackerConfig,
    opts: &TrackerOptions,
) -> Result<Box<dyn Tracker>, TrackerError> {
    use crate::tracker::config::SegmentationMethod;
    let network_segmentation = cfg.segmentation.method == SegmentationMethod::Network;
    match kind {
        TrackerKind::Classical if network_segmentation => network_segmented(cfg, opts),
        TrackerKind::Classical => Ok(Box::new(classical::classical_tracker(cfg))),
        TrackerKind::Ab3dmot | TrackerKind::Ratrack if network_segmentation => {
            Err(TrackerError::Config {
                origin: "segmentation.method".into(),
                message: format!(
                    "\"network\" applies to the classical tracker, not to {}",
                    kind.name()
                ),
            })
        }
        TrackerKind::Ab3dmot => Ok(Box::new(crate::tracker::ab3dmot::Ab3dmotTracker::new(cfg))),
        #[cfg(feature = "candle")]
        TrackerKind::Ratrack => {
            let weights = opts.weights.ok_or_else(|| {
                TrackerError::Unavailable(
                    "ratrack".into(),
                    "the RaTrack network needs a weights file (--weights FILE)".into(),
                )
            })?;
            let t = crate::model::RatrackNetTracker::from_config(weights, cfg)
                .map_err(|e| TrackerError::Other(e.to_string()))?;
            Ok(Box::new(t))
        }
        #[cfg(not(feature = "candle"))]
        TrackerKind::Ratrack => {
            let _ = (cfg, opts);
            Err(TrackerError::Unavailable(
                "ratrack".into(),
                "this build has no RaTrack network (rebuild with the cargo feature `candle`, on by default)".into(),
            ))
        }
    }
}
