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
//! # Layout
//!
//! The recording carries its default layout (a blueprint, [`blueprint`]): a large 3D view whose
//! origin is the radar (ego-centric: the eye sits behind and above the ego, looking ahead, and
//! the world moves past), with a world-fixed 3D view and this text as tabs beside it, and one
//! time series below with the per-frame counts (points, moving points, clusters, tracks and,
//! when the log has labels, TP/FP/FN/IDS). `frame` is the time panel's timeline.
//!
//! # Entity tree
//!
//! | entity | archetype | content |
//! |---|---|---|
//! | `world` | static `ViewCoordinates` RIGHT_HAND_Z_UP | the odom frame of the drive (x forward at the start, z up) |
//! | `description` | static `TextDocument` | this text, in the recording itself |
//! | `world/radar` | `Transform3D` per frame, static `TransformAxes3D` | the ego pose odom ← radar (the last valid pose when a frame has none), drawn as axes |
//! | `world/radar/ego` | static `Boxes3D` | the ego vehicle, a 4.5 × 1.8 × 1.5 m box behind the radar |
//! | `world/ego_path` | `LineStrips3D` | the radar's path over its last 100 frames (10 s), odom coordinates |
//! | `world/radar/points` | `Points3D` | every radar point: static dim grey, moving yellow (a moving point in a cluster is drawn again in its track's colour) |
//! | `world/radar/tracks/<id>` | `Points3D`, `Arrows3D` | the points of track `<id>`'s cluster this frame, in the track's colour (a fixed palette of separated hues, by id), no labels; and one arrow from the track's filtered position along its estimated velocity (1 s of motion), labelled `<id> <confidence>`: the one label per track; both cleared on frames without a cluster |
//! | `world/trajectories/<id>` | `LineStrips3D` | the track's filtered positions (see below) over its last 20 frames, odom coordinates; cleared when the track ends |
//! | `world/radar/gt` | `Boxes3D` | ground-truth boxes, thin neutral wire frames labelled `#<id> <class>` (moving ones lighter) |
//! | `world/radar/scene_flow` | `Arrows3D` | `--tracker ratrack`: the predicted scene flow of moving points, at most 200 (every k-th), drawn as 1 s of motion (flow per frame × 10 Hz) |
//! | `world/radar/moving_score` | `Points3D` | `--tracker ratrack`: every point coloured by the network's moving score (dark blue 0 → yellow 1) |
//! | `world/radar/eval/false_positives` | `Ellipsoids3D` | red rings (1 m) around predictions the evaluation counts as false positives |
//! | `world/radar/eval/missed` | `Boxes3D` | GT boxes the evaluation counts as missed (FN), red |
//! | `world/radar/eval/id_switches` | `Ellipsoids3D` | orange rings where a GT object changes track (an id switch) |
//! | `metrics/points`, `metrics/moving_points`, `metrics/clusters`, `metrics/tracks` | `Scalars` | per-frame counts |
//! | `metrics/eval/tp`, `…/fp`, `…/fn`, `…/ids` | `Scalars` | per-frame evaluation counts (when the log has labels) |
//! | `metrics/mean_moving_score` | `Scalars` | `--tracker ratrack`: the frame's mean moving score |
//!
//! Trajectories are the tracks as the tracker sees them: with the default coasting track
//! manager, the filtered position (`Track::estimate` of [`crate::tracker::management`]: each
//! match moves the constant-velocity prediction 30 % of the way to the cluster centroid), not
//! the raw centroid, which jumps with whichever part of an object reflects; with RaTrack's
//! track rules (`--management ratrack`), the raw centroid (RaTrack has no filter).
//!
//! The evaluation markers are `ratrack-eval`'s own per-object outcome on this log (standard
//! protocol, validity 5 points, IoU 0.25, every track kept, KITTI id rules), computed after the
//! replay and logged at each frame; `ratrack-replay --no-eval-gt` leaves them out.

use std::path::PathBuf;

use nalgebra::Matrix4;

use crate::dataset::{RadarBox, RadarPoint};
use crate::tracker::FrameResult;

// The recorder needs the Rerun SDK (cargo feature `rerun`, on by default); the records,
// entity paths and colours above it do not, so other outputs can share them.
#[cfg(feature = "rerun")]
pub mod blueprint;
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
    /// Draw the network's extras (moving-score ramp, scene-flow arrows).
    pub network: bool,
}

/// One frame's evaluation markers (`RerunRecorder::log_evaluation`).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FrameMarks {
    pub frame: u32,
    pub timestamp_ns: u64,
    pub tp: u64,
    pub fp: u64,
    pub fn_: u64,
    pub ids: u64,
    /// Centroids (radar frame) of the false positives, with their track ids.
    pub false_positives: Vec<([f32; 3], i64)>,
    /// Missed GT boxes, with their ids.
    pub missed: Vec<(RadarBox, i64)>,
    /// Centres of the GT objects where an id switch is counted, with the GT id.
    pub id_switches: Vec<([f32; 3], i64)>,
}

/// Entity paths, in one place (see the module docs).
pub mod paths {
    pub const WORLD: &str = "world";
    pub const DESCRIPTION: &str = "description";
    pub const RADAR: &str = "world/radar";
    pub const POINTS: &str = "world/radar/points";
    pub const TRACKS: &str = "world/radar/tracks";
    pub const TRAJECTORIES: &str = "world/trajectories";
    pub const GT: &str = "world/radar/gt";
    pub const EGO: &str = "world/radar/ego";
    pub const EGO_PATH: &str = "world/ego_path";
    pub const SCENE_FLOW: &str = "world/radar/scene_flow";
    pub const MOVING_SCORE: &str = "world/radar/moving_score";
    pub const EVAL_FP: &str = "world/radar/eval/false_positives";
    pub const EVAL_MISSED: &str = "world/radar/eval/missed";
    pub const EVAL_IDS: &str = "world/radar/eval/id_switches";
    pub const METRICS: &str = "metrics";
    pub const METRIC_POINTS: &str = "metrics/points";
    pub const METRIC_MOVING: &str = "metrics/moving_points";
    pub const METRIC_CLUSTERS: &str = "metrics/clusters";
    pub const METRIC_TRACKS: &str = "metrics/tracks";
    pub const METRIC_TP: &str = "metrics/eval/tp";
    pub const METRIC_FP: &str = "metrics/eval/fp";
    pub const METRIC_FN: &str = "metrics/eval/fn";
    pub const METRIC_IDS: &str = "metrics/eval/ids";
    pub const METRIC_MOVING_SCORE: &str = "metrics/mean_moving_score";
    pub const TIMELINE_FRAME: &str = "frame";
    pub const TIMELINE_SENSOR: &str = "sensor_time";
}

/// The track palette: twelve well-separated hues, none of them the markers' red and orange,
/// the moving points' yellow or the neutral greys of GT boxes and static points.
pub const TRACK_PALETTE: [[u8; 3]; 12] = [
    [31, 119, 255],
    [44, 200, 90],
    [170, 100, 240],
    [0, 200, 210],
    [240, 90, 200],
    [140, 220, 40],
    [100, 160, 255],
    [200, 140, 255],
    [0, 150, 120],
    [255, 120, 170],
    [70, 230, 200],
    [120, 90, 220],
];

/// A colour per track id, from [`TRACK_PALETTE`]: ids that follow each other (as new tracks
/// do) get different colours, and one object keeps one colour.
pub fn track_color(id: u64) -> [u8; 3] {
    TRACK_PALETTE[(id % TRACK_PALETTE.len() as u64) as usize]
}

/// The moving-score ramp: dark blue (0) through teal and green to yellow (1), like viridis.
pub fn score_color(score: f32) -> [u8; 3] {
    const STOPS: [[f32; 3]; 5] = [
        [68.0, 1.0, 84.0],
        [59.0, 82.0, 139.0],
        [33.0, 145.0, 140.0],
        [94.0, 201.0, 98.0],
        [253.0, 231.0, 37.0],
    ];
    let x = if score.is_finite() {
        score.clamp(0.0, 1.0)
    } else {
        0.0
    } * 4.0;
    let i = (x.floor() as usize).min(3);
    let f = x - i as f32;
    std::array::from_fn(|k| (STOPS[i][k] + (STOPS[i + 1][k] - STOPS[i][k]) * f).round() as u8)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn neighbouring_ids_get_distinct_colours_and_the_ramp_ends() {
        for id in 0..50u64 {
            assert_ne!(track_color(id), track_color(id + 1));
        }
        assert_eq!(score_color(0.0), [68, 1, 84]);
        assert_eq!(score_color(1.0), [253, 231, 37]);
        assert_eq!(score_color(f32::NAN), [68, 1, 84]);
    }
}
