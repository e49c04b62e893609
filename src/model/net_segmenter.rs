//! The network's motion classifier as the classical tracker's segmenter
//! (`segmentation.method = "network"`, `ratrack-replay --segmentation network --weights FILE`).
//!
//! It separates what the network's segmentation is worth from what its clustering and
//! association are worth: the classical tracker then clusters, associates and manages tracks
//! exactly as with the Doppler rule, on the points the network calls moving. Each frame runs
//! the network's step (pc1 = this frame, pc2 = the previous one of the clip, as
//! [`super::RatrackNetTracker`] does) and reads its scores with `network.moving_threshold`.
//! A clip's first frame has no previous frame for the network: it uses the Doppler rule. The
//! radial velocity, the ego-velocity estimate and the compensation flag are always the
//! Doppler segmenter's, since the clustering and the association read them.

use std::path::Path;

use super::error::Result;
use super::network::{NetOptions, NetState, RadarCloud, RatrackNet};
use crate::tracker::segmentation::DopplerSegmenter;
use crate::tracker::{FrameInput, MotionSegmenter, Segmentation, TrackerConfig, TrackerError};

pub struct NetworkSegmenter {
    net: RatrackNet,
    state: NetState,
    prev: Option<RadarCloud>,
    doppler: DopplerSegmenter,
    input_velocity: crate::model::InputVelocity,
}

impl NetworkSegmenter {
    /// The network of `weights`, run with `config`'s `[network]` section.
    pub fn from_config(weights: &Path, config: &TrackerConfig) -> Result<Self> {
        let net = RatrackNet::from_weights_partial(
            weights,
            NetOptions::from_config(config),
            config.network.allow_partial,
        )?;
        Ok(Self {
            state: NetState::new(&net.options),
            net,
            prev: None,
            doppler: DopplerSegmenter::new(config.segmentation.clone()),
            input_velocity: config.network.input_velocity,
        })
    }
}

impl MotionSegmenter for NetworkSegmenter {
    fn segment(&mut self, frame: &FrameInput) -> std::result::Result<Segmentation, TrackerError> {
        if frame.new_sequence {
            self.state.reset_clip();
            self.prev = None;
        }
        let mut seg = self.doppler.segment(frame)?;
        let cloud = RadarCloud::from_points(frame.points, self.input_velocity);
        self.state.ego_motion = frame.ego_motion;
        if let Some(prev) = self.prev.take() {
            let out = self
                .net
                .step(&mut self.state, &cloud, &prev, None)
                .map_err(|e| TrackerError::Other(format!("ratrack network: {e}")))?;
            let threshold = self.net.options.moving_threshold;
            seg.moving = out.cls.iter().map(|&c| c > threshold).collect();
            seg.score = out.cls;
            seg.flow = Some(out.flow);
        }
        self.prev = Some(cloud);
        Ok(seg)
    }
}
