//! The MCAP layer: ratrack logs written by `vod2mcap` (and extended by `ratrack-replay`),
//! read back frame by frame as typed records.
//!
//! # Log layout
//!
//! One MCAP file per clip, chunked, zstd-compressed, indexed, with a summary section. Every
//! per-frame message of frame `F` carries `sequence = F` and
//! `log_time = publish_time = `[`frame_time_ns`]`(F)`; messages are written frame by frame, so
//! all messages of one frame are contiguous in the data section.
//!
//! | topic | schema (encoding) | content |
//! |---|---|---|
//! | [`TOPIC_FRAME`] `/vod/frame` | `ratrack.FrameInfo` (jsonschema/json) | clip, frame id, ego pose status, exact pose + calibration matrices, point and label counts; first message of each frame |
//! | [`TOPIC_POINTS`] `/radar/points` | `foxglove.PointCloud` (protobuf) | frame_id `radar`, fields x,y,z,rcs,v_r,v_r_compensated,time FLOAT32, stride 28: `data` is the exact `.bin` bytes |
//! | [`TOPIC_TF`] `/tf` | `foxglove.FrameTransform` (protobuf) | `odom→radar` (ego pose, when valid), `radar→camera` (inverse of `Tr_velo_to_cam` of the radar calib), `camera→lidar` (the lidar calib's `Tr_velo_to_cam`), every frame |
//! | [`TOPIC_BOXES`] `/labels/boxes` | `foxglove.SceneUpdate` (protobuf) | one cube per labelled object in the radar frame, entity id = track id, metadata class/moving/track_id (Foxglove only: Rerun does not draw SceneUpdate) |
//! | [`TOPIC_OBJECTS`] `/labels/objects` | `ratrack.LabelObjects` (jsonschema/json) | lossless: every label field (as in the files), moving flag, track id, line index; the radar-frame box follows from label + calib (the reader computes it) |
//! | [`tracks::TOPIC_SEGMENTATION`], [`tracks::TOPIC_TRACKS`], [`tracks::TOPIC_CONFIG`] | JSON | tracker output, written by `ratrack-replay` |
//!
//! Labelled frames (train/val) carry `/labels/*` messages even when they have zero objects;
//! frames without a label file (test split) carry none.
//!
//! MCAP metadata records (written before any message): [`METADATA_NAME`] `ratrack` (format,
//! dataset, clip, split, frame range, radar variant, source root, converter and version, time
//! base) and [`METADATA_CALIBRATION`] `calibration` (P2, radar→camera, lidar→camera of the first
//! frame, as JSON arrays; the per-frame values are in `/vod/frame`).
//!
//! # Reading and writing
//! ```no_run
//! use ratrack::log::tracks::{TrackChannels, TrackedObject, TrackerKind, TracksRecord};
//! use ratrack::log::{LogReader, LogWriter, LogWriterOptions};
//! # fn main() -> Result<(), ratrack::log::LogError> {
//! let input = LogReader::open("delft_1.mcap")?;
//! let mut out = LogWriter::create("delft_1.tracked.mcap", &LogWriterOptions::default())?;
//! out.copy_metadata(&input)?;
//! out.copy_channels(&input)?;
//! let tc = TrackChannels::register(&mut out)?;
//! tc.write_config(&mut out, input.metadata().first_frame, &serde_json::json!({"eps_m": 1.5}))?;
//! let mut frames = input.frames();
//! for frame in frames.by_ref() {
//!     let frame = frame?; // points, pose (odom <- radar), calib, labels, label_boxes, ...
//!     out.copy_frame(&frame)?;
//!     let objects = vec![TrackedObject { track_id: 1, confidence: 0.9, points: vec![0, 1], centroid: [0.0; 3] }];
//!     tc.write_tracks(&mut out, &TracksRecord { clip: frame.clip.clone(), frame: frame.frame_id, tracker: TrackerKind::Classical, objects })?;
//! }
//! if let Some(t) = frames.truncation() {
//!     eprintln!("warning: {t}");
//! }
//! out.finish()?;
//! # Ok(()) }
//! ```
//!
//! # Time
//!
//! VoD has no timestamps. Frame `F` is stamped `EPOCH_NS + F × 100 ms` (the nominal 10 Hz of
//! the LiDAR-led frames), with [`EPOCH_NS`] = 2021-01-01T00:00:00Z: a fixed, documented epoch so
//! that viewers show a plausible date and the same input always gives the same bytes. Never the
//! wall clock.

mod convert;
mod error;
pub mod inspect;
mod reader;
pub mod records;
pub mod tracks;
mod vod;
mod writer;

pub use convert::{
    convert, convert_and_commit, plan_jobs, ConvertError, ConvertJob, ConvertOptions, OutputTarget,
};
pub use error::LogError;
pub use inspect::{summarize, LogSummary};
pub use reader::{Frames, LogFrame, LogMetadata, LogReader, RawMessage, Truncation};
pub use records::{FrameInfo, LabelObject, LabelObjects, PoseStatus};
pub use vod::{
    ClipInfo, EncodedFrame, FrameEncoder, VodLogWriter, VodTopic, CONVERTER_NAME, CONVERTER_VERSION,
};
pub use writer::{
    ChannelDef, ChannelId, LogWriter, LogWriterOptions, PendingLog, CHUNK_SIZE, ZSTD_LEVEL,
};

/// Fixed epoch of the synthetic time base: 2021-01-01T00:00:00Z in ns since the Unix epoch.
pub const EPOCH_NS: u64 = 1_609_459_200_000_000_000;
/// Nominal frame period of VoD (10 Hz).
pub const FRAME_PERIOD_NS: u64 = 100_000_000;

/// The deterministic timestamp of frame `frame`: `EPOCH_NS + frame × 100 ms`.
pub fn frame_time_ns(frame: u32) -> u64 {
    EPOCH_NS + u64::from(frame) * FRAME_PERIOD_NS
}

/// The frame number a [`frame_time_ns`] timestamp stands for, if it is one.
pub fn frame_of_time_ns(t: u64) -> Option<u32> {
    let d = t.checked_sub(EPOCH_NS)?;
    if d % FRAME_PERIOD_NS != 0 {
        return None;
    }
    u32::try_from(d / FRAME_PERIOD_NS).ok()
}

pub const TOPIC_FRAME: &str = "/vod/frame";
pub const TOPIC_POINTS: &str = "/radar/points";
pub const TOPIC_TF: &str = "/tf";
pub const TOPIC_BOXES: &str = "/labels/boxes";
pub const TOPIC_OBJECTS: &str = "/labels/objects";

/// Coordinate frame names used in `frame_id` / `/tf`.
pub const FRAME_ODOM: &str = "odom";
pub const FRAME_RADAR: &str = "radar";
pub const FRAME_CAMERA: &str = "camera";
pub const FRAME_LIDAR: &str = "lidar";

/// Name of the MCAP metadata record that marks a ratrack log.
pub const METADATA_NAME: &str = "ratrack";
/// Name of the metadata record with the (first frame's) calibration.
pub const METADATA_CALIBRATION: &str = "calibration";
/// Value of the `format` key of the `ratrack` metadata record.
pub const FORMAT: &str = "ratrack-vod-mcap/1";

#[cfg(test)]
mod tests;
