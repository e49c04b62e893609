//! The Rerun recording (`ratrack-replay --rerun out.rrd`), for rerun 0.36.3.
//!
//! Open it with `rerun out.rrd` (the `rerun` CLI ships with `pip install rerun-sdk==0.36.3`).
//!
//! # Timelines
//!
//! * `frame`: sequence, the VoD frame number;
//! * `sensor_time`: timestamp, the frame's log time (VoD has none: `ratrack::log` stamps frame
//!   `F` at 2021-01-01T00:00:00Z + F × 100 ms).
//!
//! The wall-clock `log_time` timeline is disabled, so nothing depends on when the replay ran.
//!
//! # Entity tree
//!
//! | entity | archetype | content |
//! |---|---|---|
//! | `world` | static `ViewCoordinates` RIGHT_HAND_Z_UP | the odom frame of the drive (x forward at the start, z up) |
//! | `description` | static `TextDocument` | this table, in the recording itself |
//! | `world/radar` | `Transform3D` per frame | the ego pose odom ← radar (the last valid pose when a frame has none); static `AnnotationContext`: class 0 `static` (grey), 1 `moving` (orange) |
//! | `world/radar/points` | `Points3D` | every radar point, `class_ids` = motion segmentation (0 static, 1 moving) |
//! | `world/radar/velocity` | `Arrows3D` | moving points only: the scene flow when the tracker predicts it, else û·v_comp × 0.5 s (the radial velocity over half a second) |
//! | `world/radar/tracks/<id>` | `Points3D` | the points of track `<id>`'s cluster this frame, coloured by id; a static `AnnotationContext` with one class (`<id> mod 65536`, label `track <id>`) names it; label `track <id> (conf)` at the centroid; cleared on frames where the track has no cluster |
//! | `world/trajectories/<id>` | `LineStrips3D` | the track's centroid history in odom coordinates (last 200 positions), `Clear`ed (recursively) when the track ends |
//! | `world/radar/gt` | `Boxes3D` | ground-truth boxes in the radar frame, label `<class> #<track id>` (+ `moving`), `class_ids` by class with a static `AnnotationContext` (Car, Pedestrian, Cyclist, rider, bicycle, other); empty on unlabelled frames |
//! | `metrics/points`, `metrics/moving_points`, `metrics/clusters`, `metrics/tracks` | `Scalars` | per-frame counts |
//!
//! Track colours come from the id (golden-ratio hues), so one object keeps one colour.

use std::path::PathBuf;

use nalgebra::Matrix4;

use crate::dataset::{RadarBox, RadarPoint};
use crate::tracker::FrameResult;

// The recorder needs the Rerun SDK (cargo feature `rerun`, on by default); the records,
// entity paths and colours above it do not, so other outputs can share them.
#[cfg(feature = "rerun")]
mod recorder;
#[cfg(feature = "rerun")]
pub use recorder::RerunRecorder;

/// Errors writing the recording.
#[derive(Debug, thiserror::Error)]
pub enum VizError {
    #[error("{path}: cannot create the Rerun recording: {message}")]
    Create { path: PathBuf, message: String },
    #[error("{path}: writing the Rerun recording failed: {message}")]
    Write { path: PathBuf, message: String },
}

/// Ground-truth object for the recording.
#[derive(Debug, Clone, PartialEq)]
pub struct GtObject {
    pub class: String,
    pub track_id: Option<i64>,
    pub moving: Option<bool>,
    pub radar_box: RadarBox,
}

/// One frame to log.
#[derive(Debug, Clone, Copy)]
pub struct VizFrame<'a> {
    pub frame: u32,
    pub timestamp_ns: u64,
    pub points: &'a [RadarPoint],
    /// odom ← radar, when known.
    pub pose: Option<&'a Matrix4<f64>>,
    pub result: &'a FrameResult,
    pub gt: &'a [GtObject],
}

/// Entity paths, in one place (see the module docs).
pub mod paths {
    pub const WORLD: &str = "world";
    pub const DESCRIPTION: &str = "description";
    pub const RADAR: &str = "world/radar";
    pub const POINTS: &str = "world/radar/points";
    pub const VELOCITY: &str = "world/radar/velocity";
    pub const TRACKS: &str = "world/radar/tracks";
    pub const TRAJECTORIES: &str = "world/trajectories";
    pub const GT: &str = "world/radar/gt";
    pub const METRIC_POINTS: &str = "metrics/points";
    pub const METRIC_MOVING: &str = "metrics/moving_points";
    pub const METRIC_CLUSTERS: &str = "metrics/clusters";
    pub const METRIC_TRACKS: &str = "metrics/tracks";
    pub const TIMELINE_FRAME: &str = "frame";
    pub const TIMELINE_SENSOR: &str = "sensor_time";
}

/// A colour per track id (golden-ratio hue steps, full saturation, bright).
pub fn track_color(id: u64) -> [u8; 3] {
    let h = (id as f64 * 0.618_033_988_749_895).fract() * 6.0;
    let (s, v) = (0.75, 0.95);
    let c = v * s;
    let x = c * (1.0 - ((h % 2.0) - 1.0).abs());
    let (r, g, b) = match h as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    let f = |t: f64| ((t + m) * 255.0).round().clamp(0.0, 255.0) as u8;
    [f(r), f(g), f(b)]
}
