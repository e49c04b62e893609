//! The View-of-Delft dataset: on-disk format, geometry, clips, and the synthetic generator.
//!
//! The types in this file are the contract every later stage builds on (the MCAP layer, the
//! tracker, the evaluator). Parsers and the directory reader live in submodules.
//!
//! Conventions (see `docs/vod-format.md` in the shared docs):
//! * radar frame: x forward, y left, z up, metres;
//! * labels: KITTI camera-frame bottom-centre boxes, `h w l`, `rot_y` unwrapped;
//! * a pose matrix maps camera-frame points into the world frame (the camera's pose);
//! * a transform named `t_a_b` maps points from frame `b` into frame `a`.
//!
//! # Reading a root
//! ```no_run
//! use ratrack::dataset::{RadarVariant, VodRoot, EgoGate, Split};
//! # fn main() -> Result<(), ratrack::dataset::DatasetError> {
//! let root = VodRoot::open("view_of_delft_PUBLIC")?;
//! let gate = EgoGate::default();
//! for clip in root.clips().in_split(Split::Val) {
//!     let mut warnings = Vec::new();
//!     let mut prev = None;
//!     for id in root.frame_ids_in_variant(clip, RadarVariant::Single, &mut warnings) {
//!         let frame = root.load_frame_with_warnings(id, RadarVariant::Single, &mut warnings)?;
//!         let ego = gate.between_frames(prev.as_ref(), &frame);
//!         // ... use frame.points, frame.labels, ego.valid() ...
//!         prev = Some(frame);
//!     }
//!     for w in &warnings { eprintln!("{w}"); }
//! }
//! # Ok(()) }
//! ```
//!
//! # Policy for missing and broken files
//! The reader never panics and never prints; non-fatal problems come back as
//! [`DatasetWarning`] values (kind, path, frame, reason) for the caller to print.
//! * **Radar `.bin` missing**: the frame is skipped. [`VodRoot::frame_ids_in_variant`] leaves
//!   the id out and returns a [`WarningKind::MissingRadar`] warning; [`VodRoot::load_frame`] on
//!   such an id is a [`DatasetError::Missing`].
//! * **Radar `.bin` broken** (size not a multiple of 28, NaN/inf values): an error naming the
//!   file (and the point index and field).
//! * **Labels missing** (no `label_2` and no `label_2_tracking` file, as for test frames):
//!   `labels = None`. One of the two present: the other side's field is `None`
//!   (`moving` or `track_id`). A malformed line (field count other than 15/16/17, a bad number)
//!   or a pair with different line counts: an error naming the file and line.
//! * **Pose missing or broken** (no file; empty, short or malformed file: the known broken
//!   files at clip starts): `pose = None` with a [`WarningKind::MissingPose`] /
//!   [`WarningKind::BrokenPose`] warning. The consumer treats ego motion as unknown
//!   ([`EgoMotion::Missing`]) or interpolates.
//! * **Odom re-anchoring** (a jump of the odom origin inside a clip): [`EgoGate`] rejects
//!   steps above 3 m or 10° per frame ([`EgoMotion::Rejected`]).
//! * **Calib missing**: an error ([`DatasetError::Missing`]): a frame cannot be placed without
//!   its radar → camera transform. The LiDAR calib is optional.
//! * **Frame ids outside every clip** (VoD 04048, 05086–06333) belong to no clip; clips use the
//!   table in `ROOT/ratrack_clips.csv` if present, else the embedded real table
//!   (`datasets/vod_clips.csv`).

pub mod boxes;
pub mod calib;
pub mod clips;
pub mod error;
pub mod geometry;
pub mod labels;
pub mod limits;
pub mod pose;
pub mod radar;
pub mod root;
pub mod select;
pub mod synth;

pub use boxes::RadarBox;
pub use boxes::{label_box, BoxError, BoxRule, OrientedBox};
pub use calib::{inverse, rigid_inverse, vod_example_calib, CalibFile, VOD_IMAGE_SIZE};
pub use clips::{ClipTable, CLIP_FILE_NAME, VOD_CLIPS_CSV};
pub use error::{DatasetError, DatasetWarning, WarningKind};
pub use geometry::{EgoGate, EgoMissing, EgoMotion, EgoRejection, EgoStep};
pub use labels::{parse_label_file, parse_label_line, LabelLine};
pub use pose::{parse_pose, PoseProblem};
pub use radar::{encode_radar_bin, parse_radar_bin, read_radar_bin};
pub use root::{VodLayout, VodRoot};
pub use select::{select, FrameSelection, Inventory, SelectError, Selected};

use nalgebra::Matrix4;
use serde::{Deserialize, Serialize};

/// One radar return, exactly the 7 little-endian f32 values of a VoD `.bin` record.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[repr(C)]
pub struct RadarPoint {
    pub x: f32,
    pub y: f32,
    pub z: f32,
    /// Radar cross section (presumably dBsm).
    pub rcs: f32,
    /// Relative radial velocity, m/s, positive when receding.
    pub v_r: f32,
    /// Radial velocity with ego motion removed, m/s.
    pub v_r_compensated: f32,
    /// Scan index: 0 for the current scan, −1, −2, … for older accumulated scans.
    pub time: f32,
}

impl RadarPoint {
    /// Size of one record in a `.bin` file.
    pub const RECORD_BYTES: usize = 28;
    /// Field names in file order, as used in MCAP point-cloud fields.
    pub const FIELD_NAMES: [&'static str; 7] =
        ["x", "y", "z", "rcs", "v_r", "v_r_compensated", "time"];

    pub fn from_array(a: [f32; 7]) -> Self {
        Self {
            x: a[0],
            y: a[1],
            z: a[2],
            rcs: a[3],
            v_r: a[4],
            v_r_compensated: a[5],
            time: a[6],
        }
    }
    pub fn to_array(&self) -> [f32; 7] {
        [
            self.x,
            self.y,
            self.z,
            self.rcs,
            self.v_r,
            self.v_r_compensated,
            self.time,
        ]
    }
    pub fn xyz(&self) -> [f32; 3] {
        [self.x, self.y, self.z]
    }
}

/// Which radar point clouds to read: the single scan or an accumulated variant.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default, clap::ValueEnum,
)]
#[serde(rename_all = "snake_case")]
pub enum RadarVariant {
    /// `radar/`: one scan per frame.
    #[default]
    #[value(name = "radar")]
    Single,
    /// `radar_3frames/` (also spelled `radar_3_scans`).
    #[value(name = "radar_3frames", alias = "radar_3_scans")]
    Accumulated3,
    /// `radar_5frames/` (also spelled `radar_5_scans`).
    #[value(name = "radar_5frames", alias = "radar_5_scans")]
    Accumulated5,
}

impl RadarVariant {
    /// Directory names under the VoD root that hold this variant, preferred spelling first
    /// (the shipped data says `radar_3frames`, the docs `radar_3_scans`).
    pub fn dir_names(self) -> &'static [&'static str] {
        match self {
            RadarVariant::Single => &["radar"],
            RadarVariant::Accumulated3 => &["radar_3frames", "radar_3_scans"],
            RadarVariant::Accumulated5 => &["radar_5frames", "radar_5_scans"],
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            RadarVariant::Single => "radar",
            RadarVariant::Accumulated3 => "radar_3frames",
            RadarVariant::Accumulated5 => "radar_5frames",
        }
    }
    /// The variant a name or directory name stands for (`radar_3frames`, `radar_3_scans`, ...).
    pub fn from_name(s: &str) -> Option<Self> {
        [
            RadarVariant::Single,
            RadarVariant::Accumulated3,
            RadarVariant::Accumulated5,
        ]
        .into_iter()
        .find(|v| v.dir_names().contains(&s) || v.name() == s)
    }
}

/// Dataset split of a clip.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Train,
    Val,
    Test,
}

impl Split {
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }
}

impl std::str::FromStr for Split {
    type Err = String;
    /// `train`, `val`, `test`, through clap's `ValueEnum`.
    fn from_str(s: &str) -> Result<Self, String> {
        <Self as clap::ValueEnum>::from_str(s, false)
            .map_err(|_| format!("unknown split '{s}' (expected train, val or test)"))
    }
}

/// A named, contiguous range of frame ids (VoD has no clip file on disk: see `datasets/`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Clip {
    pub name: String,
    pub first: u32,
    /// Inclusive.
    pub last: u32,
    pub split: Split,
}

impl Clip {
    pub fn contains(&self, frame: u32) -> bool {
        (self.first..=self.last).contains(&frame)
    }
    pub fn len(&self) -> usize {
        (self.last - self.first + 1) as usize
    }
    pub fn is_empty(&self) -> bool {
        false
    }
    pub fn frames(&self) -> std::ops::RangeInclusive<u32> {
        self.first..=self.last
    }
}

/// One object of a frame: a `label_2` line paired (by line index) with its `label_2_tracking` line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectLabel {
    /// Class string exactly as in the file (`Car`, `Pedestrian`, `Cyclist`, `rider`, …).
    pub class: String,
    /// Field 2 of `label_2`: 1 = moving. `None` when only tracking labels exist.
    pub moving: Option<bool>,
    /// Field 2 of `label_2_tracking`. `None` when only `label_2` exists.
    pub track_id: Option<i64>,
    pub occluded: i32,
    pub alpha: f64,
    /// 2D box in the image: left, top, right, bottom (px).
    pub bbox: [f64; 4],
    /// Height, width, length (m), in file order.
    pub hwl: [f64; 3],
    /// Bottom-centre of the box in the camera frame (m).
    pub location: [f64; 3],
    /// Rotation about camera +Y, unwrapped, as in the file.
    pub rot_y: f64,
    /// Field 16; `None` if the line had 15 fields.
    pub score: Option<f64>,
}

/// Calibration of one frame, parsed by key.
#[derive(Debug, Clone, PartialEq)]
pub struct Calib {
    /// Camera projection matrix P2 (3×4, row-major).
    pub p2: [[f64; 4]; 3],
    /// radar → camera (`Tr_velo_to_cam` of the radar calib file).
    pub t_camera_radar: Matrix4<f64>,
    /// lidar → camera (`Tr_velo_to_cam` of the lidar calib file), when present.
    pub t_camera_lidar: Option<Matrix4<f64>>,
}

/// The three camera poses of a pose file; each maps camera-frame points into its world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub odom_camera: Matrix4<f64>,
    pub map_camera: Matrix4<f64>,
    pub utm_camera: Matrix4<f64>,
}

/// Everything the toolkit reads for one frame id.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub id: u32,
    pub points: Vec<RadarPoint>,
    /// `None` when the frame has no label file (test frames).
    pub labels: Option<Vec<ObjectLabel>>,
    pub calib: Calib,
    /// `None` when the pose file is missing or broken (policy: see the reader docs).
    pub pose: Option<Pose>,
}

impl Frame {
    /// The labels' boxes in the radar frame (empty when the frame has no labels).
    pub fn radar_boxes(&self) -> Vec<RadarBox> {
        self.labels
            .iter()
            .flatten()
            .map(|l| l.radar_box(&self.calib))
            .collect()
    }
}
