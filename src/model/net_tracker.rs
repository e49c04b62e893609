//! The network as a [`Tracker`] for `ratrack-replay --tracker ratrack --weights FILE`.
//!
//! Frame pairing follows the original eval loop: each step runs (pc1 = this frame, pc2 = the
//! previous frame of the same clip). The first frame of a clip only becomes the previous
//! frame: the original makes no step and writes no result for it, so its [`FrameResult`] has
//! scores 0, no clusters and no tracks. At a clip boundary (`new_sequence`) the GRU state and
//! the previous objects are reset; the id counter is not (as in the original).

use std::path::Path;

use super::error::Result;
use super::network::{NetOptions, NetState, RadarCloud, RatrackNet};
use crate::tracker::{FrameInput, FrameResult, Tracker, TrackerConfig, TrackerError};

pub struct RatrackNetTracker {
    net: RatrackNet,
    state: NetState,
    prev: Option<RadarCloud>,
    config: TrackerConfig,
}

impl RatrackNetTracker {
    /// The network with explicit options; RaTrack's rules unless `options.coasting`.
    pub fn from_weights(path: &Path, options: NetOptions) -> Result<Self> {
        let mut config = TrackerConfig::ratrack_rules();
        config.tracker = crate::tracker::TrackerKind::Ratrack;
        if let Some(m) = &options.coasting {
            config.management = m.clone();
        }
        let net = RatrackNet::from_weights(path, options)?;
        let state = NetState::new(&net.options);
        Ok(Self {
            net,
            state,
            prev: None,
            config,
        })
    }

    /// The network configured from a tracker config: `management.mode = "ratrack"` gives the
    /// original's id rules, `"coasting"` the coasting tracks of `ratrack::tracker` with that
    /// config's `max_age`/`min_hits`. The segmentation, clustering and association sections
    /// do not apply (the network has its own).
    pub fn from_config(path: &Path, config: TrackerConfig) -> Result<Self> {
        let net = RatrackNet::from_weights_partial(
            path,
            NetOptions::from_config(&config),
            config.network.allow_partial,
        )?;
        let state = NetState::new(&net.options);
        Ok(Self {
            net,
            state,
            prev: None,
            config,
        })
    }

    pub fn network(&self) -> &RatrackNet {
        &self.net
    }
}

impl Tracker for RatrackNetTracker {
    fn name(&self) -> &str {
        "ratrack"
    }

    fn config(&self) -> &TrackerConfig {
        &self.config
    }

    fn process(&mut self, frame: &FrameInput) -> std::result::Result<FrameResult, TrackerError> {
        if frame.new_sequence {
            self.state.reset_clip();
            self.prev = None;
        }
        let pts = frame.points;
        let cloud = RadarCloud::from_points(pts, self.config.network.input_velocity);
        self.state.ego_motion = frame.ego_motion;
        self.state.dt = frame
            .dt_s
            .filter(|d| d.is_finite() && *d > 0.0)
            .unwrap_or(self.config.management.default_dt_s);
        let n = cloud.len();
        let result = match self.prev.take() {
            None => FrameResult {
                moving_score: vec![0.0; n],
                moving: vec![false; n],
                radial_velocity: cloud.v_comp.clone(),
                ..FrameResult::default()
            },
            Some(prev) => {
                let out = self
                    .net
                    .step(&mut self.state, &cloud, &prev, None)
                    .map_err(|e| TrackerError::Other(format!("ratrack network: {e}")))?;
                FrameResult {
                    moving: out
                        .cls
                        .iter()
                        .map(|&c| c > self.net.options.moving_threshold)
                        .collect(),
                    moving_score: out.cls,
                    scene_flow: Some(out.flow),
                    radial_velocity: cloud.v_comp.clone(),
                    clusters: out.clusters,
                    tracks: out.tracks,
                    coasting: self.state.manager.coasting(),
                    ego_velocity: None,
                }
            }
        };
        self.prev = Some(cloud);
        Ok(result)
    }

    fn reset(&mut self) {
        self.state.reset_clip();
        self.prev = None;
    }
}
