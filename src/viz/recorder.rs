//! The Rerun SDK side of [`super`]: a [`RerunRecorder`] logs [`VizFrame`]s to a `.rrd`.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use nalgebra::{Matrix4, UnitQuaternion, Vector3};
use rerun::{
    AnnotationContext, Arrows3D, Boxes3D, Clear, LineStrips3D, Points3D, Quaternion,
    RecordingStream, Scalars, TextDocument, Transform3D, ViewCoordinates,
};

use super::{paths, track_color, VizError, VizFrame};

/// Positions kept per trajectory.
const TRAIL_LEN: usize = 200;

const GT_CLASSES: [&str; 6] = ["Car", "Pedestrian", "Cyclist", "rider", "bicycle", "other"];

fn gt_class_id(class: &str) -> u16 {
    GT_CLASSES
        .iter()
        .position(|c| c.eq_ignore_ascii_case(class))
        .unwrap_or(GT_CLASSES.len() - 1) as u16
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

/// Writes a `.rrd` recording frame by frame; the file appears only after [`Self::finish`].
pub struct RerunRecorder {
    rec: RecordingStream,
    dest: PathBuf,
    tmp: Option<tempfile::TempPath>,
    /// Removes `tmp` on Ctrl-C ([`crate::util::cleanup`]).
    _registered: Option<crate::util::cleanup::Registered>,
    trails: BTreeMap<u64, Vec<[f32; 3]>>,
    shown: BTreeSet<u64>,
    named: BTreeSet<u64>,
    last_pose: Matrix4<f64>,
}

impl RerunRecorder {
    /// Start a recording that will be written to `dest`; `name` identifies it (e.g. the clip),
    /// `started_ns` (nanoseconds since the Unix epoch, e.g. the clip's first frame time) is its
    /// start time.
    ///
    /// Determinism: the recording id, the start time and the chunk boundaries (the batcher
    /// never flushes on its own; [`Self::log_frame`] flushes after each frame) follow from the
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
        let rec = rerun::RecordingStreamBuilder::new("ratrack_replay")
            .recording_id(format!("ratrack-replay-{name}"))
            .recording_started(rerun::components::Timestamp::from(
                i64::try_from(started_ns).unwrap_or(i64::MAX),
            ))
            .batcher_config(rerun::log::ChunkBatcherConfig::NEVER)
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
            _registered: tmp.as_ref().map(|t| crate::util::cleanup::register(t)),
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
        self.log_frame_inner(f).map_err(|e| self.werr(e))?;
        // An explicit flush point per frame: chunk boundaries follow the frames, not timers.
        self.rec.flush_blocking().map_err(|e| self.werr(e))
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
