//! The network as a [`Tracker`] for `ratrack-replay --tracker ratrack --weights FILE`.
//!
//! Frame pairing follows the original eval loop: each step runs (pc1 = this frame, pc2 = the
//! previous frame of the same clip). The first frame of a clip only becomes the previous
//! frame: the original makes no step and writes no result for it, so its [`FrameResult`] has
//! scores 0, no clusters and no tracks (unless `network.first_frame = "self-pair"`, which
//! steps it with itself as its previous frame). At a clip boundary (`new_sequence`) the GRU state and
//! the previous objects are reset; the id counter is not (as in the original).

use std::path::Path;

use super::error::Result;
use super::network::{NetFirstFrame, NetOptions, NetState, RadarCloud, RatrackNet};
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
    /// do not apply (the network has its own), except where a `[network]` tracker aid borrows
    /// the classical rule's parameters: `absorb_radius_m` reads `clustering.position_weights`,
    /// `split_merged` the `[id_keeping]` gates.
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
        let prev = match self.prev.take() {
            None if self.net.options.first_frame == NetFirstFrame::SelfPair => Some(cloud.clone()),
            p => p,
        };
        let result = match prev {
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
                let mut moving: Vec<bool> = out
                    .cls
                    .iter()
                    .map(|&c| c > self.net.options.moving_threshold)
                    .collect();
                // Points a cluster absorbed (`network.absorb_radius_m`) belong to a moving
                // object, as in the classical tracker's mask.
                for &i in out.clusters.iter().flatten() {
                    if let Some(m) = moving.get_mut(i) {
                        *m = true;
                    }
                }
                FrameResult {
                    moving,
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
