//! Evaluation inputs from ratrack MCAP logs (one clip per file): the GT objects built from the
//! labels and radar points ([`super::gt`]), the radar clouds (for RaTrack result files, which
//! carry coordinates), and the tracker output on `/ratrack/tracks` when the log was written by
//! `ratrack-replay --out`.
//!
//! Policies (each reported as a warning, never silently):
//! * a cut-off log is evaluated up to its last complete frame;
//! * frames without labels (test split) are not GT frames and are left out;
//! * a label without a moving flag (`label_2` missing) is not a moving object; a label without
//!   a track id (`label_2_tracking` missing) gets the id `-(line index + 1)`, unique per frame
//!   but not across frames.

use std::path::Path;

use super::gt::{frame_gt_objects, GtBuildOptions, LabeledBox, RiderRule};
use super::ratrack2024::{self, PointMatching};
use super::region::{FramePoints, PointClouds};
use super::{EvalError, GroundTruth, GtObject, PredObject, Predictions};
use crate::log::LogReader;

/// Everything the evaluator takes from MCAP logs.
#[derive(Debug, Default)]
pub struct McapInput {
    pub gt: GroundTruth,
    /// `Some` when at least one log has `/ratrack/tracks` messages.
    pub tracks: Option<Predictions>,
    /// Radar points (coordinates, compensated radial velocity) and calibration per
    /// (clip, frame): the coordinates of RaTrack result files, the region of interest and the
    /// range/speed breakdowns.
    pub frames: PointClouds,
    pub warnings: Vec<String>,
}

impl McapInput {
    /// Read one log and add its clip.
    pub fn add_log(&mut self, path: &Path, opts: GtBuildOptions) -> Result<(), EvalError> {
        let name = path.display().to_string();
        let err = |e: crate::log::LogError| EvalError::Input {
            path: name.clone(),
            msg: e.to_string(),
        };
        let reader = LogReader::open(path).map_err(err)?;
        let (frames, trunc) = reader.read_all().map_err(err)?;
        if let Some(t) = trunc {
            self.warnings.push(format!(
                "{name}: cut-off log ({}); evaluating the {} complete frames",
                t.reason, t.frames_read
            ));
        }
        if frames.is_empty() {
            // Metrics over nothing would read as all zeros: refuse instead.
            return Err(EvalError::Input {
                path: name.clone(),
                msg: "the log holds no complete frame: nothing to evaluate".into(),
            });
        }
        let (mut unlabelled, mut no_moving, mut no_id) = (0usize, 0usize, 0usize);
        for f in &frames {
            if self
                .gt
                .sequences
                .get(&f.clip)
                .is_some_and(|s| s.contains_key(&f.frame_id))
            {
                return Err(EvalError::Input {
                    path: name.clone(),
                    msg: format!(
                        "clip '{}' frame {} appears in more than one log",
                        f.clip, f.frame_id
                    ),
                });
            }
            let xyz: Vec<[f32; 3]> = f.points.iter().map(|p| p.xyz()).collect();
            // Coordinate matching: coincident points share one canonical index.
            let canon = (opts.point_matching == PointMatching::CoordinatePairs)
                .then(|| {
                    ratrack2024::coincident_canon(&xyz, super::ratrack_format::MATCH_TOLERANCE)
                })
                .flatten();
            let canonical = |mut p: Vec<u32>| {
                if let Some(c) = &canon {
                    ratrack2024::canonicalize(&mut p, c);
                }
                p
            };
            if let Some(tr) = &f.tracks {
                let preds = self.tracks.get_or_insert_with(Predictions::new);
                *preds.frame_mut(&f.clip, f.frame_id) = tr
                    .objects
                    .iter()
                    .map(|o| PredObject {
                        track_id: o.track_id,
                        confidence: o.confidence as f64,
                        points: canonical(o.points.clone()),
                    })
                    .collect();
            }
            if !f.labelled {
                unlabelled += 1;
                self.frames
                    .insert((f.clip.clone(), f.frame_id), frame_points(f, xyz));
                continue;
            }
            no_moving += f.labels.iter().filter(|l| l.moving.is_none()).count();
            no_id += f.labels.iter().filter(|l| l.track_id.is_none()).count();
            let boxes = labeled_boxes(f, opts.box_rule).map_err(|e| EvalError::Input {
                path: name.clone(),
                msg: format!("clip '{}' frame {}: {e}", f.clip, f.frame_id),
            })?;
            let objects = if opts.rider_rule == RiderRule::Ratrack2024 {
                let fg = ratrack2024::frame_gt_objects(&xyz, &boxes, opts.min_points);
                for i in fg.lone_riders {
                    self.warnings.push(format!(
                        "{name}: clip '{}' frame {:05} label line {}: a moving rider with no other id in the frame \
                         is left out (the original evaluator crashes on it)",
                        f.clip,
                        f.frame_id,
                        i + 1
                    ));
                }
                fg.objects
            } else {
                frame_gt_objects(&xyz, &boxes, opts)
            };
            *self.gt.frame_mut(&f.clip, f.frame_id) = objects
                .into_iter()
                .map(|o| GtObject {
                    points: canonical(o.points),
                    ..o
                })
                .collect();
            self.frames
                .insert((f.clip.clone(), f.frame_id), frame_points(f, xyz));
        }
        if unlabelled > 0 {
            self.warnings.push(format!(
                "{name}: {unlabelled} frames without labels are not evaluated"
            ));
        }
        if no_moving > 0 {
            self.warnings.push(format!(
                "{name}: {no_moving} labels without a moving flag (label_2) are treated as not moving"
            ));
        }
        if no_id > 0 {
            self.warnings.push(format!(
                "{name}: {no_id} labels without a track id (label_2_tracking) get per-frame ids"
            ));
        }
        Ok(())
    }

    /// The cloud of (clip, frame), if that frame was read.
    pub fn cloud(&self, clip: &str, frame: u32) -> Option<&[[f32; 3]]> {
        self.frames
            .get(&(clip.to_string(), frame))
            .map(|f| f.xyz.as_slice())
    }
}

/// A log frame's labels as the GT builder takes them: the box under `rule`, the moving flag
/// (`false` without `label_2`), the track id (`-(line index + 1)` without
/// `label_2_tracking`: unique in the frame, not across frames).
pub fn labeled_boxes(
    f: &crate::log::LogFrame,
    rule: crate::dataset::BoxRule,
) -> Result<Vec<LabeledBox>, crate::dataset::BoxError> {
    f.labels
        .iter()
        .enumerate()
        .map(|(i, l)| {
            Ok(LabeledBox {
                class: l.class.clone(),
                moving: l.moving.unwrap_or(false),
                track_id: label_id(f, i),
                geometry: crate::dataset::label_box(l, &f.calib, rule)?,
            })
        })
        .collect()
}

/// The GT id of label line `i` (see [`labeled_boxes`]).
pub fn label_id(f: &crate::log::LogFrame, i: usize) -> i64 {
    f.labels[i].track_id.unwrap_or(-(i as i64 + 1))
}

fn frame_points(f: &crate::log::LogFrame, xyz: Vec<[f32; 3]>) -> FramePoints {
    FramePoints {
        xyz,
        v_r_compensated: f.points.iter().map(|p| p.v_r_compensated).collect(),
        calib: Some(f.calib.clone()),
    }
}

/// Expand a path into its MCAP files: the file itself, or every `*.mcap` of a directory
/// (sorted).
pub fn mcap_files(path: &Path) -> Result<Vec<std::path::PathBuf>, EvalError> {
    if !path.is_dir() {
        return Ok(vec![path.to_path_buf()]);
    }
    let rd = std::fs::read_dir(path).map_err(|e| EvalError::Io {
        path: path.display().to_string(),
        source: e,
    })?;
    let mut v: Vec<std::path::PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| e.eq_ignore_ascii_case("mcap"))
        })
        .collect();
    v.sort();
    if v.is_empty() {
        return Err(EvalError::Input {
            path: path.display().to_string(),
            msg: "no .mcap files in this directory".into(),
        });
    }
    Ok(v)
}
