//! The tracker channels of a ratrack log, shared by `ratrack-replay` (writer) and
//! `ratrack-eval` (reader): one definition of the records and their JSON schemas.
//!
//! Per frame, after that frame's input messages (see [`LogWriter::copy_frame`]):
//! * [`TOPIC_SEGMENTATION`] `/ratrack/segmentation`: [`SegmentationRecord`];
//! * [`TOPIC_TRACKS`] `/ratrack/tracks`: [`TracksRecord`].
//!
//! Once, before the first frame's messages (at that frame's timestamp):
//! * [`TOPIC_CONFIG`] `/ratrack/config`: the tracker configuration in force, any JSON object;
//!   readers get it from [`LogReader::tracker_config`](super::LogReader::tracker_config).
//!
//! Point indices refer to the order of the frame's `/radar/points` (the `.bin` order).

use serde::{Deserialize, Serialize};

use super::{ChannelId, LogError, LogWriter};

pub const TOPIC_SEGMENTATION: &str = "/ratrack/segmentation";
pub const TOPIC_TRACKS: &str = "/ratrack/tracks";
pub const TOPIC_CONFIG: &str = "/ratrack/config";

pub const SEGMENTATION_SCHEMA_NAME: &str = "ratrack.Segmentation";
pub const TRACKS_SCHEMA_NAME: &str = "ratrack.Tracks";
pub const CONFIG_SCHEMA_NAME: &str = "ratrack.TrackerConfig";

/// `/ratrack/segmentation`: the motion segmentation of one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SegmentationRecord {
    pub clip: String,
    pub frame: u32,
    /// Moving score per point, in `/radar/points` order.
    pub scores: Vec<f32>,
    /// Moving decision per point, in `/radar/points` order.
    pub moving: Vec<bool>,
}

/// Which tracker produced a [`TracksRecord`]: the tracker's own kind, so the record and the
/// `--tracker` choice cannot drift apart.
pub use crate::tracker::TrackerKind;

/// One tracked object of a frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrackedObject {
    pub track_id: i64,
    pub confidence: f32,
    /// Indices into the frame's `/radar/points`.
    pub points: Vec<u32>,
    /// Centroid in the radar frame (m).
    pub centroid: [f32; 3],
}

/// `/ratrack/tracks`: the tracker output of one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TracksRecord {
    pub clip: String,
    pub frame: u32,
    pub tracker: TrackerKind,
    pub objects: Vec<TrackedObject>,
}

pub const SEGMENTATION_SCHEMA: &str = r#"{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"ratrack.Segmentation","description":"Motion segmentation of one frame; arrays are in /radar/points order.","type":"object","required":["clip","frame","scores","moving"],"properties":{"clip":{"type":"string"},"frame":{"type":"integer","minimum":0},"scores":{"type":"array","items":{"type":"number"}},"moving":{"type":"array","items":{"type":"boolean"}}}}"#;

pub const TRACKS_SCHEMA: &str = r#"{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"ratrack.Tracks","description":"Tracked objects of one frame; points are indices into the frame's /radar/points.","type":"object","required":["clip","frame","tracker","objects"],"properties":{"clip":{"type":"string"},"frame":{"type":"integer","minimum":0},"tracker":{"enum":["classical","ratrack","ab3dmot"]},"objects":{"type":"array","items":{"type":"object","required":["track_id","confidence","points","centroid"],"properties":{"track_id":{"type":"integer"},"confidence":{"type":"number"},"points":{"type":"array","items":{"type":"integer","minimum":0}},"centroid":{"type":"array","items":{"type":"number"},"minItems":3,"maxItems":3}}}}}}"#;

pub const CONFIG_SCHEMA: &str = r#"{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"ratrack.TrackerConfig","description":"The tracker configuration in force for this log (written once).","type":"object"}"#;

/// The three tracker channels of an output log.
#[derive(Debug, Clone, Copy)]
pub struct TrackChannels {
    pub segmentation: ChannelId,
    pub tracks: ChannelId,
    pub config: ChannelId,
}

impl TrackChannels {
    /// Register the tracker channels in `w`.
    pub fn register(w: &mut LogWriter) -> Result<Self, LogError> {
        Ok(Self {
            segmentation: w.add_json_channel(
                TOPIC_SEGMENTATION,
                SEGMENTATION_SCHEMA_NAME,
                SEGMENTATION_SCHEMA,
            )?,
            tracks: w.add_json_channel(TOPIC_TRACKS, TRACKS_SCHEMA_NAME, TRACKS_SCHEMA)?,
            config: w.add_json_channel(TOPIC_CONFIG, CONFIG_SCHEMA_NAME, CONFIG_SCHEMA)?,
        })
    }

    /// Write the tracker configuration once, at `first_frame`'s timestamp, before that
    /// frame's messages. `config` must serialize to a JSON object.
    pub fn write_config<T: Serialize>(
        &self,
        w: &mut LogWriter,
        first_frame: u32,
        config: &T,
    ) -> Result<(), LogError> {
        let v = serde_json::to_value(config).map_err(|e| LogError::Usage {
            path: w.path().to_path_buf(),
            reason: format!("tracker config: {e}"),
        })?;
        if w.messages_written() > 0 {
            return Err(LogError::Usage {
                path: w.path().to_path_buf(),
                reason: "write the tracker config before the first frame's messages".into(),
            });
        }
        if !v.is_object() {
            return Err(LogError::Usage {
                path: w.path().to_path_buf(),
                reason: "tracker config must be a JSON object".into(),
            });
        }
        w.write_json(self.config, first_frame, &v)
    }

    pub fn write_segmentation(
        &self,
        w: &mut LogWriter,
        rec: &SegmentationRecord,
    ) -> Result<(), LogError> {
        if rec.scores.len() != rec.moving.len() {
            return Err(LogError::Usage {
                path: w.path().to_path_buf(),
                reason: format!(
                    "frame {}: segmentation has {} scores but {} moving flags",
                    rec.frame,
                    rec.scores.len(),
                    rec.moving.len()
                ),
            });
        }
        w.write_json(self.segmentation, rec.frame, rec)
    }

    pub fn write_tracks(&self, w: &mut LogWriter, rec: &TracksRecord) -> Result<(), LogError> {
        w.write_json(self.tracks, rec.frame, rec)
    }
}
