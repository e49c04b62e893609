//! `ratrack-replay`: feed a ratrack MCAP log frame by frame through a tracker and write the
//! results (an output MCAP with the tracker channels, RaTrack-format result files, a Rerun
//! recording).
//!
//! Per frame: the ego motion `T_prev←curr` comes from the two frames' odom ← radar poses
//! (`inv(pose_prev) · pose_curr`), checked by the dataset's [`EgoGate`] (a re-anchored odom or
//! a broken pose gives `None`, and the classical tracker then falls back to the ego velocity
//! it estimates from the Doppler); `dt` from the frames' timestamps; a new sequence starts at
//! the first frame and whenever the clip changes.
//!
//! Outputs (each optional):
//! * `--out OUT.mcap`: every input channel and message, plus `/ratrack/config` (once),
//!   `/ratrack/segmentation` and `/ratrack/tracks` per frame (records of
//!   [`crate::log::tracks`]) and [`TOPIC_SCENE`] `/ratrack/scene` (`foxglove.SceneUpdate`: a
//!   box around each track's points with its id and confidence, for Foxglove).
//! * `--results DIR`: [`crate::tracker::results`] files `DIR/<clip>/<frame:05>.txt`, and the config
//!   echo `DIR/ratrack_replay_config.json`.
//! * `--rerun OUT.rrd`: [`crate::viz`].
//!
//! The MCAP and the recording appear only once complete; result files are written one by one,
//! each atomically.

use std::path::{Path, PathBuf};

use foxglove::messages::{
    Color, CubePrimitive, KeyValuePair, Pose as FgPose, Quaternion, SceneEntity, SceneUpdate,
    TextPrimitive, Vector3 as FgVector3,
};
use nalgebra::Matrix4;

use super::{build_tracker, TrackerOptions};
use crate::dataset::geometry::ego_step;
use crate::dataset::EgoGate;
use crate::log::records::{fg_timestamp, scene_update_replacing_all};
use crate::log::tracks::{SegmentationRecord, TrackChannels, TrackedObject, TracksRecord};
use crate::log::{LogError, LogFrame, LogReader, LogWriter, LogWriterOptions};
use crate::tracker::results::ResultDirWriter;
use crate::tracker::{FrameInput, FrameResult, TrackerConfig, TrackerError, TrackerKind};
#[cfg(feature = "rerun")]
use crate::viz::RerunRecorder;
use crate::viz::{FrameMarks, GtObject, VizError, VizFrame};

/// Topic of the Foxglove view of the tracks.
pub const TOPIC_SCENE: &str = "/ratrack/scene";
/// File name of the config echo in a results directory.
pub const RESULTS_CONFIG_FILE: &str = "ratrack_replay_config.json";

/// Errors of a replay run.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error(transparent)]
    Log(#[from] LogError),
    #[error(transparent)]
    Tracker(#[from] TrackerError),
    #[error(transparent)]
    Viz(#[from] VizError),
    #[error("{path}: {message}")]
    Io { path: PathBuf, message: String },
    #[error("{path}: frame {frame}: {source}")]
    Frame {
        path: PathBuf,
        frame: u32,
        source: TrackerError,
    },
}

/// What to run and where the outputs go.
#[derive(Debug, Clone, Default)]
pub struct ReplayOptions {
    pub input: PathBuf,
    pub tracker: TrackerKind,
    pub weights: Option<PathBuf>,
    pub config: TrackerConfig,
    pub out: Option<PathBuf>,
    pub results: Option<PathBuf>,
    pub rerun: Option<PathBuf>,
    /// Leave the evaluation markers out of the Rerun recording (`--no-eval-gt`); by default a
    /// log with labels gets them.
    pub no_eval_markers: bool,
    /// Show a progress bar (still hidden under `RATRACK_QUIET`).
    pub progress: bool,
}

/// What a replay did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ReplaySummary {
    pub clip: String,
    pub frames: usize,
    /// Distinct track ids reported.
    pub track_ids: usize,
    /// Object lines written (sum over frames of the reported tracks).
    pub objects: usize,
    /// Frames whose ego motion was unknown or rejected by the gate.
    pub frames_without_ego_motion: usize,
    /// The input's truncation warning, if it was cut off.
    pub truncation: Option<String>,
}

/// The JSON object echoed into every output: the tracker and its full config.
pub fn config_echo(kind: TrackerKind, cfg: &TrackerConfig, input: &Path) -> serde_json::Value {
    serde_json::json!({
        "tool": "ratrack-replay",
        "version": env!("CARGO_PKG_VERSION"),
        "tracker": kind.name(),
        // The file name only: the same log gives the same bytes however its path is spelled.
        "input": input
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| input.display().to_string()),
        "config": cfg,
    })
}

/// The Foxglove scene of one frame's tracks: an axis-aligned box around each track's points
/// (at least 0.3 m a side), coloured by id, with a text label; all previous entities deleted.
pub fn tracks_scene(
    points: &[crate::dataset::RadarPoint],
    res: &FrameResult,
    t_ns: u64,
) -> SceneUpdate {
    let ts = fg_timestamp(t_ns);
    let entities = res
        .tracks
        .iter()
        .map(|t| {
            let mut lo = [f64::INFINITY; 3];
            let mut hi = [f64::NEG_INFINITY; 3];
            for p in t.points.iter().filter_map(|&i| points.get(i)) {
                for (k, v) in p.xyz().iter().enumerate() {
                    lo[k] = lo[k].min(*v as f64);
                    hi[k] = hi[k].max(*v as f64);
                }
            }
            if !lo[0].is_finite() {
                lo = t.centroid;
                hi = t.centroid;
            }
            let c: [f64; 3] = std::array::from_fn(|k| (lo[k] + hi[k]) / 2.0);
            let s: [f64; 3] = std::array::from_fn(|k| (hi[k] - lo[k]).max(0.3));
            let [r, g, b] = crate::viz::track_color(t.id);
            let color = Color {
                r: r as f64 / 255.0,
                g: g as f64 / 255.0,
                b: b as f64 / 255.0,
                a: 0.6,
            };
            let pose = |p: [f64; 3]| FgPose {
                position: Some(FgVector3 {
                    x: p[0],
                    y: p[1],
                    z: p[2],
                }),
                orientation: Some(Quaternion {
                    x: 0.0,
                    y: 0.0,
                    z: 0.0,
                    w: 1.0,
                }),
            };
            let kv = |k: &str, v: String| KeyValuePair {
                key: k.to_string(),
                value: v,
            };
            SceneEntity {
                timestamp: Some(ts),
                frame_id: crate::log::FRAME_RADAR.to_string(),
                id: format!("track/{}", t.id),
                lifetime: None,
                frame_locked: true,
                metadata: vec![
                    kv("track_id", t.id.to_string()),
                    kv("confidence", format!("{:.4}", t.confidence)),
                    kv("points", t.points.len().to_string()),
                ],
                cubes: vec![CubePrimitive {
                    pose: Some(pose(c)),
                    size: Some(FgVector3 {
                        x: s[0],
                        y: s[1],
                        z: s[2],
                    }),
                    color: Some(color),
                }],
                texts: vec![TextPrimitive {
                    pose: Some(pose([c[0], c[1], hi[2] + 0.5])),
                    billboard: true,
                    font_size: 14.0,
                    scale_invariant: true,
                    color: Some(Color {
                        r: 1.0,
                        g: 1.0,
                        b: 1.0,
                        a: 1.0,
                    }),
                    text: format!("{} ({:.2})", t.id, t.confidence),
                }],
                ..Default::default()
            }
        })
        .collect();
    scene_update_replacing_all(ts, entities)
}

fn tracks_record(clip: &str, frame: u32, kind: TrackerKind, res: &FrameResult) -> TracksRecord {
    TracksRecord {
        clip: clip.to_string(),
        frame,
        tracker: kind,
        objects: res
            .tracks
            .iter()
            .map(|t| TrackedObject {
                track_id: t.id as i64,
                confidence: t.confidence as f32,
                points: t.points.iter().map(|&i| i as u32).collect(),
                centroid: [
                    t.centroid[0] as f32,
                    t.centroid[1] as f32,
                    t.centroid[2] as f32,
                ],
            })
            .collect(),
    }
}

/// `T_prev←curr` from two odom ← radar poses, or `None` when either is missing or the step
/// fails the gate.
pub fn ego_motion_between(
    prev: Option<&Matrix4<f64>>,
    curr: Option<&Matrix4<f64>>,
    frames_apart: u32,
) -> Option<Matrix4<f64>> {
    let (p, c) = (prev?, curr?);
    let t_prev_curr = p.try_inverse()? * c;
    let t_curr_prev = t_prev_curr.try_inverse()?;
    let step = ego_step(t_curr_prev, frames_apart);
    let g = EgoGate::default();
    let k = f64::from(frames_apart.max(1));
    let ok =
        step.translation_m <= g.max_translation_m * k && step.yaw_rad.abs() <= g.max_yaw_rad * k;
    ok.then_some(t_prev_curr)
}

/// Ground-truth objects of a log frame.
pub fn gt_objects(f: &LogFrame) -> Vec<GtObject> {
    f.labelled_boxes()
        .map(|(l, b)| GtObject {
            class: l.class.clone(),
            track_id: l.track_id,
            moving: l.moving,
            radar_box: *b,
        })
        .collect()
}

/// What the evaluation markers of the recording need, collected frame by frame: the
/// standard protocol's GT objects and the tracks of each labelled frame, with the boxes and
/// centroids to draw. [`EvalMarks::finish`] evaluates the whole log at once, as
/// `ratrack-eval` would (every track kept), and turns each object's outcome into markers.
#[derive(Default)]
struct EvalMarks {
    gt: crate::eval::GroundTruth,
    pred: crate::eval::Predictions,
    clip: String,
    frames: Vec<MarkedFrame>,
}

/// A labelled frame of [`EvalMarks`]: what its markers are drawn with.
struct MarkedFrame {
    frame: u32,
    timestamp_ns: u64,
    /// The box of each GT object, in the frame's GT order.
    boxes: Vec<crate::dataset::RadarBox>,
    /// The centroid of each prediction, in track order.
    centroids: Vec<[f32; 3]>,
}

impl EvalMarks {
    fn add_frame(&mut self, f: &LogFrame, res: &FrameResult) -> Result<(), crate::eval::EvalError> {
        use crate::eval::gt::{frame_gt_objects, GtBuildOptions};
        use crate::eval::mcap_input::{label_id, labeled_boxes};
        if !f.labelled {
            return Ok(());
        }
        let opts = GtBuildOptions::standard();
        let boxes = labeled_boxes(f, opts.box_rule).map_err(|e| crate::eval::EvalError::Input {
            path: f.clip.clone(),
            msg: format!("frame {}: {e}", f.frame_id),
        })?;
        let xyz: Vec<[f32; 3]> = f.points.iter().map(|p| p.xyz()).collect();
        let objects = frame_gt_objects(&xyz, &boxes, opts);
        let radar_boxes = objects
            .iter()
            .map(|o| {
                (0..f.labels.len())
                    .find(|&i| label_id(f, i) == o.id)
                    .and_then(|i| f.label_boxes.get(i).copied())
                    .unwrap_or_default()
            })
            .collect();
        *self.gt.frame_mut(&f.clip, f.frame_id) = objects;
        *self.pred.frame_mut(&f.clip, f.frame_id) = res
            .tracks
            .iter()
            .map(|t| crate::eval::PredObject {
                track_id: t.id as i64,
                confidence: t.confidence,
                points: t.points.iter().map(|&i| i as u32).collect(),
            })
            .collect();
        let centroids = res
            .tracks
            .iter()
            .map(|t| t.centroid.map(|x| x as f32))
            .collect();
        self.clip.clone_from(&f.clip);
        self.frames.push(MarkedFrame {
            frame: f.frame_id,
            timestamp_ns: f.timestamp_ns,
            boxes: radar_boxes,
            centroids,
        });
        Ok(())
    }

    fn finish(self) -> Result<Vec<FrameMarks>, crate::eval::EvalError> {
        use crate::eval::{outcomes, EvalConfig, OperatingPoint};
        let o = outcomes(
            &self.gt,
            &self.pred,
            &EvalConfig::standard(),
            OperatingPoint::Fixed(None),
        )?;
        let mut by_frame: std::collections::BTreeMap<u32, FrameMarks> = self
            .frames
            .iter()
            .map(|f| {
                let m = FrameMarks {
                    frame: f.frame,
                    timestamp_ns: f.timestamp_ns,
                    ..FrameMarks::default()
                };
                (f.frame, m)
            })
            .collect();
        let frame_of = |n: u32| self.frames.iter().find(|f| f.frame == n);
        for s in o.sequences.iter().filter(|s| s.name == self.clip) {
            for g in &s.gt {
                let (Some(m), Some(fr)) = (by_frame.get_mut(&g.frame), frame_of(g.frame)) else {
                    continue;
                };
                let Some(id) = self
                    .gt
                    .sequences
                    .get(&s.name)
                    .and_then(|fs| fs.get(&g.frame))
                    .and_then(|objs| objs.get(g.index as usize))
                    .map(|o| o.id)
                else {
                    continue;
                };
                let b = fr.boxes.get(g.index as usize).copied().unwrap_or_default();
                match g.iou {
                    Some(_) => m.tp += 1,
                    None => {
                        m.fn_ += 1;
                        m.missed.push((b, id));
                    }
                }
                if g.id_switch {
                    m.ids += 1;
                    let c = [b.center.x as f32, b.center.y as f32, b.center.z as f32];
                    m.id_switches.push((c, id));
                }
            }
            for p in s.pred.iter().filter(|p| p.false_positive) {
                let (Some(m), Some(fr)) = (by_frame.get_mut(&p.frame), frame_of(p.frame)) else {
                    continue;
                };
                m.fp += 1;
                let c = fr
                    .centroids
                    .get(p.index as usize)
                    .copied()
                    .unwrap_or_default();
                m.false_positives.push((c, p.track_id));
            }
        }
        Ok(by_frame.into_values().collect())
    }
}

#[cfg(feature = "rerun")]
type Recorder = RerunRecorder;
#[cfg(not(feature = "rerun"))]
type Recorder = NoRecorder;

/// Stands in for the recorder in a build without Rerun (never constructed).
#[cfg(not(feature = "rerun"))]
enum NoRecorder {}

#[cfg(not(feature = "rerun"))]
impl NoRecorder {
    fn log_frame(&mut self, _: &VizFrame) -> Result<(), VizError> {
        match *self {}
    }
    fn log_evaluation(&mut self, _: &[FrameMarks]) -> Result<(), VizError> {
        match *self {}
    }
    fn finish(self) -> Result<(), VizError> {
        match self {}
    }
}

/// Run a replay (see the module docs).
pub fn replay(opts: &ReplayOptions) -> Result<ReplaySummary, ReplayError> {
    let reader = LogReader::open(&opts.input)?;
    let meta = reader.metadata().clone();
    let mut tracker = build_tracker(
        opts.tracker,
        opts.config.clone(),
        &TrackerOptions {
            weights: opts.weights.as_deref(),
        },
    )?;
    let echo = config_echo(opts.tracker, tracker.config(), &opts.input);

    let mut out = match &opts.out {
        Some(path) => {
            let wopts = LogWriterOptions {
                library: format!("ratrack-replay {}", env!("CARGO_PKG_VERSION")),
                ..LogWriterOptions::default()
            };
            let mut w = LogWriter::create(path, &wopts)?;
            w.copy_metadata(&reader)?;
            w.copy_channels(&reader)?;
            let tc = TrackChannels::register(&mut w)?;
            let scene = w.add_protobuf_channel::<SceneUpdate>(TOPIC_SCENE)?;
            tc.write_config(&mut w, meta.first_frame, &echo)?;
            Some((w, tc, scene))
        }
        None => None,
    };
    let results = match &opts.results {
        Some(dir) => {
            Some(
                ResultDirWriter::create(dir, &meta.clip).map_err(|e| ReplayError::Io {
                    path: dir.join(&meta.clip),
                    message: e.to_string(),
                })?,
            )
        }
        None => None,
    };
    let mut rrd: Option<Recorder> = match &opts.rerun {
        #[cfg(feature = "rerun")]
        Some(path) => Some(RerunRecorder::create(
            path,
            &meta.clip,
            crate::log::frame_time_ns(meta.first_frame),
        )?),
        #[cfg(not(feature = "rerun"))]
        Some(path) => {
            return Err(ReplayError::Io {
                path: path.clone(),
                message: "this build has no Rerun recorder (rebuild with the cargo feature `rerun`, on by default)"
                    .into(),
            })
        }
        None => None,
    };

    let pb = crate::util::progress_bar(meta.frame_count as u64, "replay");
    if !opts.progress {
        pb.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let mut summary = ReplaySummary {
        clip: meta.clip.clone(),
        ..Default::default()
    };
    let mut ids = std::collections::BTreeSet::new();
    let mut marks = (rrd.is_some() && !opts.no_eval_markers).then(EvalMarks::default);
    let mut prev: Option<(String, u32, u64, Option<Matrix4<f64>>)> = None;
    let mut frames = reader.frames();
    for f in frames.by_ref() {
        let f = f?;
        let (new_sequence, ego, dt) = match &prev {
            Some((clip, id, ts, pose)) if *clip == f.clip && f.frame_id > *id => {
                let apart = f.frame_id - id;
                let dt = (f.timestamp_ns.saturating_sub(*ts)) as f64 * 1e-9;
                (
                    false,
                    ego_motion_between(pose.as_ref(), f.pose.as_ref(), apart),
                    (dt > 0.0).then_some(dt),
                )
            }
            _ => (true, None, None),
        };
        if !new_sequence && ego.is_none() {
            summary.frames_without_ego_motion += 1;
        }
        let input = FrameInput {
            points: &f.points,
            ego_motion: ego,
            new_sequence,
            dt_s: dt,
        };
        let res = tracker
            .process(&input)
            .map_err(|source| ReplayError::Frame {
                path: opts.input.clone(),
                frame: f.frame_id,
                source,
            })?;
        for t in &res.tracks {
            ids.insert(t.id);
        }
        summary.objects += res.tracks.len();
        if let Some((w, tc, scene)) = out.as_mut() {
            w.copy_frame(&f)?;
            tc.write_segmentation(
                w,
                &SegmentationRecord {
                    clip: f.clip.clone(),
                    frame: f.frame_id,
                    scores: res.moving_score.clone(),
                    moving: res.moving.clone(),
                },
            )?;
            tc.write_tracks(w, &tracks_record(&f.clip, f.frame_id, opts.tracker, &res))?;
            w.write_protobuf(
                *scene,
                f.frame_id,
                &tracks_scene(&f.points, &res, f.timestamp_ns),
            )?;
        }
        if let Some(w) = &results {
            w.write_frame(f.frame_id, &f.points, &res.tracks)
                .map_err(|e| ReplayError::Io {
                    path: w.final_path(f.frame_id),
                    message: e.to_string(),
                })?;
        }
        if let Some(r) = rrd.as_mut() {
            let gt = gt_objects(&f);
            r.log_frame(&VizFrame {
                frame: f.frame_id,
                timestamp_ns: f.timestamp_ns,
                points: &f.points,
                pose: f.pose.as_ref(),
                result: &res,
                gt: &gt,
                network: opts.tracker == TrackerKind::Ratrack,
            })?;
        }
        if let Some(m) = marks.as_mut() {
            m.add_frame(&f, &res).map_err(|e| ReplayError::Io {
                path: opts.input.clone(),
                message: e.to_string(),
            })?;
        }
        summary.frames += 1;
        pb.inc(1);
        prev = Some((f.clip.clone(), f.frame_id, f.timestamp_ns, f.pose));
    }
    pb.finish_and_clear();
    summary.truncation = frames.truncation().map(|t| t.to_string());
    summary.track_ids = ids.len();
    if let Some((w, _, _)) = out {
        w.finish()?;
    }
    if let Some(mut r) = rrd {
        if let Some(m) = marks.filter(|m| !m.frames.is_empty()) {
            let frame_marks = m.finish().map_err(|e| ReplayError::Io {
                path: opts.input.clone(),
                message: e.to_string(),
            })?;
            r.log_evaluation(&frame_marks)?;
        }
        r.finish()?;
    }
    if let (Some(w), Some(dir)) = (results, &opts.results) {
        w.commit().map_err(|e| ReplayError::Io {
            path: dir.join(&meta.clip),
            message: e.to_string(),
        })?;
        let text = serde_json::to_string_pretty(&echo).unwrap_or_default() + "\n";
        let path = dir.join(RESULTS_CONFIG_FILE);
        crate::util::write_atomic(&path, text.as_bytes()).map_err(|e| ReplayError::Io {
            path: path.clone(),
            message: e.to_string(),
        })?;
    }
    Ok(summary)
}
