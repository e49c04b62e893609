//! The Rerun SDK side of [`super`]: a [`RerunRecorder`] logs [`VizFrame`]s to a `.rrd`.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::path::{Path, PathBuf};

use nalgebra::{Matrix4, UnitQuaternion, Vector3, Vector4};
use rerun::{
    Arrows3D, Boxes3D, Clear, Color, Ellipsoids3D, LineStrips3D, Points3D, Quaternion,
    RecordingStream, Scalars, TextDocument, Transform3D, TransformAxes3D, ViewCoordinates,
};

use super::{paths, score_color, track_color, FrameMarks, VizError, VizFrame};
use crate::dataset::RadarBox;

/// Positions kept per trajectory: a tail, not the whole history.
const TRAIL_LEN: usize = 20;
/// Positions kept of the ego's path (10 s at 10 Hz): logged whole every frame, so bounded.
const EGO_PATH_LEN: usize = 100;
/// Scene-flow arrows drawn per frame at most (every k-th moving point).
const MAX_FLOW_ARROWS: usize = 200;
/// VoD's radar rate: a flow per frame × this = m/s.
const FRAME_RATE_HZ: f32 = 10.0;
/// Frames between two flushes of the recording stream (see [`RerunRecorder::log_frame`]).
const FLUSH_FRAMES: u64 = 128;
/// The application id of every recording (the blueprint is sent for it).
const APP_ID: &str = "ratrack_replay";

const STATIC_GREY: [u8; 3] = [125, 125, 125];
const MOVING_YELLOW: [u8; 3] = [255, 220, 0];
const GT_MOVING: [u8; 3] = [215, 215, 215];
const GT_STATIC: [u8; 3] = [120, 120, 120];
const EGO_WHITE: [u8; 3] = [235, 235, 235];
const MARK_RED: [u8; 3] = [255, 40, 40];
const MARK_ORANGE: [u8; 3] = [255, 140, 0];

fn rgb([r, g, b]: [u8; 3]) -> Color {
    Color::from_rgb(r, g, b)
}

fn description() -> String {
    let doc = include_str!("mod.rs");
    // The module docs are the `//!` lines at the top of viz/mod.rs.
    let mut s = String::from("# ratrack-replay recording\n\n");
    for l in doc.lines().take_while(|l| l.starts_with("//!")) {
        s.push_str(l.trim_start_matches("//!").strip_prefix(' ').unwrap_or(""));
        s.push('\n');
    }
    s
}

fn f32x3(v: [f64; 3]) -> [f32; 3] {
    v.map(|x| x as f32)
}

/// A radar box as Rerun's (centre, half size, rotation about z).
fn box_parts(b: &RadarBox) -> ([f32; 3], [f32; 3], Quaternion) {
    let q = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), b.heading);
    (
        [b.center.x as f32, b.center.y as f32, b.center.z as f32],
        b.lwh.map(|x| (x / 2.0) as f32),
        Quaternion::from_xyzw([q.i as f32, q.j as f32, q.k as f32, q.w as f32]),
    )
}

/// One entity's per-frame scalars, buffered until the next flush and then sent as columns
/// (one chunk per series and flush instead of a row, a channel message and a wake-up of the
/// batcher per value).
#[derive(Default)]
struct ScalarSeries {
    frames: Vec<i64>,
    stamps: Vec<i64>,
    values: Vec<f64>,
}

/// Writes a `.rrd` recording frame by frame; the file appears only after [`Self::finish`].
pub struct RerunRecorder {
    rec: RecordingStream,
    dest: PathBuf,
    tmp: Option<tempfile::TempPath>,
    /// Removes `tmp` on Ctrl-C ([`crate::util::cleanup`]).
    _registered: Option<crate::util::cleanup::Registered>,
    /// Per track, its last filtered positions (odom).
    trails: BTreeMap<u64, VecDeque<[f32; 3]>>,
    shown: BTreeSet<u64>,
    last_pose: Matrix4<f64>,
    ego_path: VecDeque<[f32; 3]>,
    frames_logged: u64,
    /// Buffered time series by entity path, sent by [`Self::send_scalars`].
    scalars: BTreeMap<&'static str, ScalarSeries>,
    /// The current frame's (frame, sensor time), for the buffered scalars.
    now: (i64, i64),
}

impl RerunRecorder {
    /// Start a recording that will be written to `dest`; `name` identifies it (e.g. the clip),
    /// `started_ns` (nanoseconds since the Unix epoch, e.g. the clip's first frame time) is its
    /// start time.
    ///
    /// Determinism: the recording id, the start time and the chunk boundaries (the batcher
    /// never flushes on its own; [`Self::log_frame`] flushes every 128 frames) follow from the
    /// input alone. What stays different between two runs are Rerun's row and chunk ids (TUIDs:
    /// wall-clock nanoseconds plus a random part, which the SDK assigns to every logged row and
    /// no public API fixes) and the order in which one flush's per-entity chunks are written,
    /// so two recordings of one input are equal in content (`rerun rrd compare --unordered`),
    /// not in bytes (tests/replay_rrd.rs).
    pub fn create(dest: &Path, name: &str, started_ns: u64) -> Result<Self, VizError> {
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
        let recording_id = format!("ratrack-replay-{name}");
        let rec = rerun::RecordingStreamBuilder::new(APP_ID)
            .recording_id(recording_id.as_str())
            .recording_started(rerun::components::Timestamp::from(
                i64::try_from(started_ns).unwrap_or(i64::MAX),
            ))
            .batcher_config(rerun::log::ChunkBatcherConfig::NEVER)
            .save(tmp.to_path_buf())
            .map_err(|e| cerr(e.to_string()))?;
        super::blueprint::send_default(&rec, APP_ID, &recording_id)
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
            _registered: tmp.as_ref().map(|t| crate::util::cleanup::register(t)),
            tmp,
            trails: BTreeMap::new(),
            shown: BTreeSet::new(),
            last_pose: Matrix4::identity(),
            ego_path: VecDeque::new(),
            frames_logged: 0,
            scalars: BTreeMap::new(),
            now: (0, 0),
        }
    }

    fn log_static_entities(&self) -> Result<(), rerun::RecordingStreamError> {
        let rec = &self.rec;
        rec.log_static(paths::WORLD, &ViewCoordinates::RIGHT_HAND_Z_UP())?;
        rec.log_static(
            paths::DESCRIPTION,
            &TextDocument::from_markdown(description()),
        )?;
        rec.log_static(paths::RADAR, &TransformAxes3D::new(1.5))?;
        // The ego vehicle: the radar sits behind the front bumper, about 0.5 m up.
        rec.log_static(
            paths::EGO,
            &Boxes3D::from_centers_and_half_sizes([[-2.0f32, 0.0, 0.25]], [[2.25f32, 0.9, 0.75]])
                .with_colors([rgb(EGO_WHITE)])
                .with_radii([0.03f32])
                .with_labels(["ego"]),
        )?;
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
        self.log_frame_inner(f).map_err(|e| self.werr(e))?;
        // Explicit flush points every FLUSH_FRAMES frames: chunk boundaries follow the frame
        // count, not timers (same input, same chunks), and each entity's chunk holds that many
        // rows. A flush per frame made every row its own chunk, and encoding ~25 chunks per
        // frame held the replay to ~190 frames/s.
        self.frames_logged += 1;
        if self.frames_logged.is_multiple_of(FLUSH_FRAMES) {
            self.send_scalars().map_err(|e| self.werr(e))?;
            self.rec.flush_blocking().map_err(|e| self.werr(e))?;
        }
        Ok(())
    }

    /// Buffer `value` of the time series `path` at the current frame.
    fn scalar(&mut self, path: &'static str, value: f64) {
        let s = self.scalars.entry(path).or_default();
        s.frames.push(self.now.0);
        s.stamps.push(self.now.1);
        s.values.push(value);
    }

    /// Send every buffered series as columns (in path order) and empty the buffers.
    fn send_scalars(&mut self) -> Result<(), rerun::RecordingStreamError> {
        for (path, s) in std::mem::take(&mut self.scalars) {
            if s.values.is_empty() {
                continue;
            }
            self.rec.send_columns(
                path,
                [
                    rerun::TimeColumn::new_sequence(paths::TIMELINE_FRAME, s.frames),
                    rerun::TimeColumn::new_timestamp_nanos_since_epoch(
                        paths::TIMELINE_SENSOR,
                        s.stamps,
                    ),
                ],
                Scalars::new(s.values).columns_of_unit_batches()?,
            )?;
        }
        Ok(())
    }

    fn log_frame_inner(&mut self, f: &VizFrame) -> Result<(), rerun::RecordingStreamError> {
        self.now = (i64::from(f.frame), f.timestamp_ns as i64);
        let mut series: Vec<(&'static str, f64)> = Vec::with_capacity(5);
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
        self.ego_path.push_back(t);
        if self.ego_path.len() > EGO_PATH_LEN {
            self.ego_path.pop_front();
        }
        rec.log(
            paths::EGO_PATH,
            &LineStrips3D::new([self.ego_path.iter().copied().collect::<Vec<_>>()])
                .with_colors([rgb(EGO_WHITE)])
                .with_radii([0.04f32]),
        )?;
        let to_world =
            |p: [f64; 3]| f32x3((pose * Vector4::new(p[0], p[1], p[2], 1.0)).xyz().into());

        let res = f.result;
        let xyz: Vec<[f32; 3]> = f.points.iter().map(|p| p.xyz()).collect();
        let colors: Vec<Color> = (0..xyz.len())
            .map(|i| {
                if res.moving.get(i).copied().unwrap_or(false) {
                    rgb(MOVING_YELLOW)
                } else {
                    rgb(STATIC_GREY)
                }
            })
            .collect();
        rec.log(
            paths::POINTS,
            &Points3D::new(xyz.iter().copied())
                .with_colors(colors)
                .with_radii([0.07f32]),
        )?;

        if f.network {
            let ramp: Vec<Color> = (0..xyz.len())
                .map(|i| {
                    let [r, g, b] = score_color(res.moving_score.get(i).copied().unwrap_or(0.0));
                    Color::from_rgb(r, g, b)
                })
                .collect();
            rec.log(
                paths::MOVING_SCORE,
                &Points3D::new(xyz.iter().copied())
                    .with_colors(ramp)
                    .with_radii([0.05f32]),
            )?;
            let n = res.moving_score.len().max(1) as f64;
            let mean = res.moving_score.iter().map(|&s| f64::from(s)).sum::<f64>() / n;
            series.push((paths::METRIC_MOVING_SCORE, mean));
            if let Some(flow) = &res.scene_flow {
                let moving: Vec<usize> = (0..xyz.len())
                    .filter(|&i| res.moving.get(i).copied().unwrap_or(false) && i < flow.len())
                    .collect();
                let step = moving.len().div_ceil(MAX_FLOW_ARROWS).max(1);
                let picked: Vec<usize> = moving.into_iter().step_by(step).collect();
                rec.log(
                    paths::SCENE_FLOW,
                    &Arrows3D::from_vectors(
                        picked.iter().map(|&i| flow[i].map(|v| v * FRAME_RATE_HZ)),
                    )
                    .with_origins(picked.iter().map(|&i| xyz[i]))
                    .with_colors([Color::from_rgb(255, 255, 255)])
                    .with_radii([0.03f32]),
                )?;
            }
        }

        // Tracks: cluster points per id, one labelled velocity arrow, filtered trails (odom).
        let mut present = BTreeSet::new();
        for t in &res.tracks {
            present.insert(t.id);
            let path = format!("{}/{}", paths::TRACKS, t.id);
            let [cr, cg, cb] = track_color(t.id);
            let color = Color::from_rgb(cr, cg, cb);
            let pts: Vec<[f32; 3]> = t
                .points
                .iter()
                .filter_map(|&i| f.points.get(i))
                .map(|p| p.xyz())
                .collect();
            rec.log(
                path.as_str(),
                &Points3D::new(pts)
                    .with_colors([color])
                    .with_radii([0.15f32]),
            )?;
            // The arrow shares the track's entity (Rerun tags components by archetype): one
            // entity, so one chunk per flush, per track instead of two.
            rec.log(
                path.as_str(),
                &Arrows3D::from_vectors([f32x3(t.velocity)])
                    .with_origins([f32x3(t.estimate)])
                    .with_colors([color])
                    .with_radii([0.06f32])
                    .with_labels([format!("{} {:.2}", t.id, t.confidence)]),
            )?;
            let trail = self.trails.entry(t.id).or_default();
            trail.push_back(to_world(t.estimate));
            if trail.len() > TRAIL_LEN {
                trail.pop_front();
            }
            rec.log(
                format!("{}/{}", paths::TRAJECTORIES, t.id).as_str(),
                &LineStrips3D::new([trail.iter().copied().collect::<Vec<_>>()])
                    .with_colors([color])
                    .with_radii([0.06f32]),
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

        // Ground truth: thin neutral wire boxes (moving ones lighter), `#id class`.
        let (mut centers, mut halves, mut quats, mut labels, mut cols) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for g in f.gt {
            let (c, h, q) = box_parts(&g.radar_box);
            centers.push(c);
            halves.push(h);
            quats.push(q);
            let id = g.track_id.map_or("?".to_string(), |i| i.to_string());
            labels.push(format!("#{id} {}", g.class));
            cols.push(rgb(if g.moving == Some(true) {
                GT_MOVING
            } else {
                GT_STATIC
            }));
        }
        rec.log(
            paths::GT,
            &Boxes3D::from_centers_and_half_sizes(centers, halves)
                .with_quaternions(quats)
                .with_labels(labels)
                .with_colors(cols)
                .with_radii([0.02f32]),
        )?;

        let n_moving = res.moving.iter().filter(|m| **m).count();
        series.extend([
            (paths::METRIC_POINTS, f.points.len() as f64),
            (paths::METRIC_MOVING, n_moving as f64),
            (paths::METRIC_CLUSTERS, res.clusters.len() as f64),
            (paths::METRIC_TRACKS, res.tracks.len() as f64),
        ]);
        for (path, v) in series {
            self.scalar(path, v);
        }
        Ok(())
    }

    /// Log the evaluation's per-frame markers and counts (after the replay: they come from the
    /// whole log's evaluation), each at its frame's time.
    pub fn log_evaluation(&mut self, marks: &[FrameMarks]) -> Result<(), VizError> {
        self.log_evaluation_inner(marks).map_err(|e| self.werr(e))?;
        self.send_scalars().map_err(|e| self.werr(e))?;
        self.rec.flush_blocking().map_err(|e| self.werr(e))
    }

    fn log_evaluation_inner(
        &mut self,
        marks: &[FrameMarks],
    ) -> Result<(), rerun::RecordingStreamError> {
        // The frames' own series first, so that each flush sends whole series in path order.
        self.send_scalars()?;
        let ring = |c: &[([f32; 3], i64)], what: &str| {
            Ellipsoids3D::from_centers_and_half_sizes(
                c.iter().map(|x| x.0),
                c.iter().map(|_| [1.0f32, 1.0, 0.05]),
            )
            .with_labels(c.iter().map(|x| format!("{what} {}", x.1)))
        };
        for m in marks {
            let rec = &self.rec;
            rec.set_time_sequence(paths::TIMELINE_FRAME, i64::from(m.frame));
            rec.set_timestamp_nanos_since_epoch(paths::TIMELINE_SENSOR, m.timestamp_ns as i64);
            rec.log(
                paths::EVAL_FP,
                &ring(&m.false_positives, "FP").with_colors([rgb(MARK_RED)]),
            )?;
            rec.log(
                paths::EVAL_IDS,
                &ring(&m.id_switches, "ID switch").with_colors([rgb(MARK_ORANGE)]),
            )?;
            let parts: Vec<_> = m.missed.iter().map(|(b, _)| box_parts(b)).collect();
            rec.log(
                paths::EVAL_MISSED,
                &Boxes3D::from_centers_and_half_sizes(
                    parts.iter().map(|p| p.0),
                    parts.iter().map(|p| p.1),
                )
                .with_quaternions(parts.iter().map(|p| p.2))
                .with_labels(m.missed.iter().map(|(_, id)| format!("missed #{id}")))
                .with_colors([rgb(MARK_RED)])
                .with_radii([0.05f32]),
            )?;
            self.now = (i64::from(m.frame), m.timestamp_ns as i64);
            for (path, v) in [
                (paths::METRIC_TP, m.tp),
                (paths::METRIC_FP, m.fp),
                (paths::METRIC_FN, m.fn_),
                (paths::METRIC_IDS, m.ids),
            ] {
                self.scalar(path, v as f64);
            }
        }
        Ok(())
    }

    /// Flush everything, close the file and move it into place.
    pub fn finish(mut self) -> Result<(), VizError> {
        self.send_scalars().map_err(|e| self.werr(e))?;
        let Self { rec, dest, tmp, .. } = self;
        rec.flush_blocking().map_err(|e| VizError::Write {
            path: dest.clone(),
            message: e.to_string(),
        })?;
        drop(rec);
        if let Some(tmp) = tmp {
            crate::util::make_readable(&tmp).map_err(|e| VizError::Write {
                path: dest.clone(),
                message: e.to_string(),
            })?;
            tmp.persist(&dest).map_err(|e| VizError::Write {
                path: dest.clone(),
                message: e.error.to_string(),
            })?;
        }
        Ok(())
    }
}
