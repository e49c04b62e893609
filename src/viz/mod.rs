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

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use nalgebra::{Matrix4, UnitQuaternion, Vector3};
use rerun::{
    AnnotationContext, Arrows3D, Boxes3D, Clear, LineStrips3D, Points3D, Quaternion,
    RecordingStream, Scalars, TextDocument, Transform3D, ViewCoordinates,
};

use crate::dataset::{RadarBox, RadarPoint};
use crate::tracker::FrameResult;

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

const TRAIL_LEN: usize = 200;
const GT_CLASSES: [&str; 6] = ["Car", "Pedestrian", "Cyclist", "rider", "bicycle", "other"];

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

fn gt_class_id(class: &str) -> u16 {
    GT_CLASSES
        .iter()
        .position(|c| c.eq_ignore_ascii_case(class))
        .unwrap_or(GT_CLASSES.len() - 1) as u16
}

fn description() -> String {
    let doc = include_str!("mod.rs");
    // The module docs are the `//!` lines at the top of this file.
    let mut s = String::from("# ratrack-replay recording\n\n");
    for l in doc.lines().take_while(|l| l.starts_with("//!")) {
        s.push_str(l.trim_start_matches("//!").strip_prefix(' ').unwrap_or(""));
        s.push('\n');
    }
    s
}


/// Writes a `.rrd` recording frame by frame; the file appears only after [`Self::finish`].
pub struct RerunRecorder {
    rec: RecordingStream,
    dest: PathBuf,
    tmp: Option<tempfile::TempPath>,
    trails: BTreeMap<u64, Vec<[f32; 3]>>,
    shown: BTreeSet<u64>,
    named: BTreeSet<u64>,
    last_pose: Matrix4<f64>,
}

impl RerunRecorder {
    /// Start a recording that will be written to `dest`; `name` identifies it (e.g. the clip).
    pub fn create(dest: &Path, name: &str) -> Result<Self, VizError> {
        let cerr = |message: String| VizError::Create {
            path: dest.to_path_buf(),
            message,
        };
        let dir = match dest.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        std::fs::create_dir_all(&dir).map_err(|e| cerr(e.to_string()))?;
        let tmp = tempfile::Builder::new()
            .prefix(".ratrack-rrd.")
            .suffix(".tmp")
            .tempfile_in(&dir)
            .map_err(|e| cerr(e.to_string()))?
            .into_temp_path();
        let rec = rerun::RecordingStreamBuilder::new("ratrack_replay")
            .recording_id(format!("ratrack-replay-{name}"))
            .save(tmp.to_path_buf())
            .map_err(|e| cerr(e.to_string()))?;
        let r = Self::with_stream(rec, dest, Some(tmp));
        r.log_static_entities().map_err(|e| cerr(e.to_string()))?;
        Ok(r)
    }

    /// Log into an existing stream (e.g. an in-memory one in tests); `finish` then only flushes.
    pub fn from_stream(rec: RecordingStream) -> Result<Self, VizError> {
        let r = Self::with_stream(rec, Path::new("<memory>"), None);
        r.log_static_entities().map_err(|e| VizError::Create {
            path: r.dest.clone(),
            message: e.to_string(),
        })?;
        Ok(r)
    }

    fn with_stream(rec: RecordingStream, dest: &Path, tmp: Option<tempfile::TempPath>) -> Self {
        rec.set_log_time_enabled(false);
        Self {
            rec,
            dest: dest.to_path_buf(),
            tmp,
            trails: BTreeMap::new(),
            shown: BTreeSet::new(),
            named: BTreeSet::new(),
            last_pose: Matrix4::identity(),
        }
    }

    fn log_static_entities(&self) -> Result<(), rerun::RecordingStreamError> {
        let rec = &self.rec;
        rec.log_static(paths::WORLD, &ViewCoordinates::RIGHT_HAND_Z_UP())?;
        rec.log_static(
            paths::DESCRIPTION,
            &TextDocument::from_markdown(description()),
        )?;
        rec.log_static(
            paths::RADAR,
            &AnnotationContext::new([
                (0u16, "static", rerun::Rgba32::from_rgb(150, 150, 150)),
                (1u16, "moving", rerun::Rgba32::from_rgb(255, 140, 0)),
            ]),
        )?;
        let gt_ctx: Vec<(u16, &str, rerun::Rgba32)> = GT_CLASSES
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let col = [
                    [0, 200, 255],
                    [255, 80, 200],
                    [80, 255, 80],
                    [255, 255, 0],
                    [180, 255, 120],
                    [200, 200, 200],
                ][i];
                (
                    i as u16,
                    *c,
                    rerun::Rgba32::from_rgb(col[0], col[1], col[2]),
                )
            })
            .collect();
        rec.log_static(paths::GT, &AnnotationContext::new(gt_ctx))?;
        Ok(())
    }

    fn werr(&self, e: impl std::fmt::Display) -> VizError {
        VizError::Write {
            path: self.dest.clone(),
            message: e.to_string(),
        }
    }

    /// Log one frame (see the module docs for what goes where).
    pub fn log_frame(&mut self, f: &VizFrame) -> Result<(), VizError> {
        self.log_frame_inner(f).map_err(|e| self.werr(e))
    }

    fn log_frame_inner(&mut self, f: &VizFrame) -> Result<(), rerun::RecordingStreamError> {
        let rec = &self.rec;
        rec.set_time_sequence(paths::TIMELINE_FRAME, i64::from(f.frame));
        rec.set_timestamp_nanos_since_epoch(paths::TIMELINE_SENSOR, f.timestamp_ns as i64);
        if let Some(p) = f.pose {
            self.last_pose = *p;
        }
        let pose = self.last_pose;
        let r = pose.fixed_view::<3, 3>(0, 0);
        let cols: [[f32; 3]; 3] =
            std::array::from_fn(|c| std::array::from_fn(|k| r[(k, c)] as f32));
        let t = [
            pose[(0, 3)] as f32,
            pose[(1, 3)] as f32,
            pose[(2, 3)] as f32,
        ];
        rec.log(paths::RADAR, &Transform3D::from_translation_mat3x3(t, cols))?;

        let res = f.result;
        let xyz: Vec<[f32; 3]> = f.points.iter().map(|p| p.xyz()).collect();
        let classes: Vec<u16> = (0..xyz.len())
            .map(|i| u16::from(res.moving.get(i).copied().unwrap_or(false)))
            .collect();
        rec.log(
            paths::POINTS,
            &Points3D::new(xyz.iter().copied())
                .with_class_ids(classes)
                .with_radii([0.08f32]),
        )?;

        // Velocity arrows for moving points.
        let mut origins = Vec::new();
        let mut vecs = Vec::new();
        for (i, p) in f.points.iter().enumerate() {
            if !res.moving.get(i).copied().unwrap_or(false) {
                continue;
            }
            let v = match res.scene_flow.as_ref().and_then(|fl| fl.get(i)) {
                Some(fl) => *fl,
                None => {
                    let r = (p.x * p.x + p.y * p.y + p.z * p.z).sqrt().max(1e-6);
                    let s = res
                        .radial_velocity
                        .get(i)
                        .copied()
                        .unwrap_or(p.v_r_compensated)
                        * 0.5
                        / r;
                    [p.x * s, p.y * s, p.z * s]
                }
            };
            origins.push(p.xyz());
            vecs.push(v);
        }
        rec.log(
            paths::VELOCITY,
            &Arrows3D::from_vectors(vecs)
                .with_origins(origins)
                .with_colors([rerun::Color::from_rgb(255, 200, 0)]),
        )?;

        // Tracks: cluster points per id, trails in odom coordinates.
        let mut present = BTreeSet::new();
        for t in &res.tracks {
            present.insert(t.id);
            let path = format!("{}/{}", paths::TRACKS, t.id);
            let cls = (t.id % 65536) as u16;
            let [cr, cg, cb] = track_color(t.id);
            if self.named.insert(t.id) {
                rec.log_static(
                    path.as_str(),
                    &AnnotationContext::new([(
                        cls,
                        format!("track {}", t.id).as_str(),
                        rerun::Rgba32::from_rgb(cr, cg, cb),
                    )]),
                )?;
            }
            let pts: Vec<[f32; 3]> = t
                .points
                .iter()
                .filter_map(|&i| f.points.get(i))
                .map(|p| p.xyz())
                .collect();
            let n = pts.len();
            rec.log(
                path.as_str(),
                &Points3D::new(pts)
                    .with_class_ids(vec![cls; n])
                    .with_radii([0.15f32]),
            )?;
            rec.log(
                format!("{path}/label").as_str(),
                &Points3D::new([[
                    t.centroid[0] as f32,
                    t.centroid[1] as f32,
                    t.centroid[2] as f32,
                ]])
                .with_class_ids([cls])
                .with_labels([format!("track {} ({:.2})", t.id, t.confidence)])
                .with_radii([0.05f32]),
            )?;
            let w = pose * nalgebra::Vector4::new(t.centroid[0], t.centroid[1], t.centroid[2], 1.0);
            let trail = self.trails.entry(t.id).or_default();
            trail.push([w.x as f32, w.y as f32, w.z as f32]);
            if trail.len() > TRAIL_LEN {
                trail.drain(..trail.len() - TRAIL_LEN);
            }
            rec.log(
                format!("{}/{}", paths::TRAJECTORIES, t.id).as_str(),
                &LineStrips3D::new([trail.clone()])
                    .with_colors([rerun::Color::from_rgb(cr, cg, cb)])
                    .with_radii([0.05f32]),
            )?;
        }
        // Tracks without a cluster this frame: hide their points; ended tracks: clear the trail.
        let alive: BTreeSet<u64> = present
            .iter()
            .copied()
            .chain(res.coasting.iter().map(|c| c.id))
            .collect();
        for id in self.shown.difference(&present) {
            rec.log(
                format!("{}/{}", paths::TRACKS, id).as_str(),
                &Clear::recursive(),
            )?;
        }
        let ended: Vec<u64> = self
            .trails
            .keys()
            .copied()
            .filter(|id| !alive.contains(id))
            .collect();
        for id in ended {
            rec.log(
                format!("{}/{}", paths::TRAJECTORIES, id).as_str(),
                &Clear::recursive(),
            )?;
            self.trails.remove(&id);
        }
        self.shown = present;

        // Ground truth.
        let mut centers = Vec::new();
        let mut halves = Vec::new();
        let mut quats = Vec::new();
        let mut labels = Vec::new();
        let mut cls = Vec::new();
        for g in f.gt {
            let b = &g.radar_box;
            centers.push([b.center.x as f32, b.center.y as f32, b.center.z as f32]);
            halves.push([
                (b.lwh[0] / 2.0) as f32,
                (b.lwh[1] / 2.0) as f32,
                (b.lwh[2] / 2.0) as f32,
            ]);
            let q = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), b.heading);
            quats.push(Quaternion::from_xyzw([
                q.i as f32, q.j as f32, q.k as f32, q.w as f32,
            ]));
            let id = g.track_id.map_or("?".to_string(), |i| i.to_string());
            let mv = if g.moving == Some(true) {
                " moving"
            } else {
                ""
            };
            labels.push(format!("{} #{id}{mv}", g.class));
            cls.push(gt_class_id(&g.class));
        }
        rec.log(
            paths::GT,
            &Boxes3D::from_centers_and_half_sizes(centers, halves)
                .with_quaternions(quats)
                .with_labels(labels)
                .with_class_ids(cls),
        )?;

        let n_moving = res.moving.iter().filter(|m| **m).count();
        rec.log(
            paths::METRIC_POINTS,
            &Scalars::single(f.points.len() as f64),
        )?;
        rec.log(paths::METRIC_MOVING, &Scalars::single(n_moving as f64))?;
        rec.log(
            paths::METRIC_CLUSTERS,
            &Scalars::single(res.clusters.len() as f64),
        )?;
        rec.log(
            paths::METRIC_TRACKS,
            &Scalars::single(res.tracks.len() as f64),
        )?;
        Ok(())
    }

    /// Flush everything, close the file and move it into place.
    pub fn finish(self) -> Result<(), VizError> {
        let Self { rec, dest, tmp, .. } = self;
        rec.flush_blocking().map_err(|e| VizError::Write {
            path: dest.clone(),
            message: e.to_string(),
        })?;
        drop(rec);
        if let Some(tmp) = tmp {
            crate::util::make_readable(&tmp).map_err(|e| VizError::Write { path: dest.clone(), message: e.to_string() })?;
            tmp.persist(&dest).map_err(|e| VizError::Write {
                path: dest.clone(),
                message: e.error.to_string(),
            })?;
        }
        Ok(())
    }
}
