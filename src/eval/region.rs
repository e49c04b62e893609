//! The region of interest (`--roi`): which objects the evaluator considers at all, applied to
//! GT and predictions alike before anything else.
//!
//! VoD annotates only what the camera sees, so a tracker that reports real moving objects
//! outside the image is charged false positives it cannot avoid. KITTI's DontCare rule, in
//! point form: an object (GT or prediction) whose points lie mostly outside the region is
//! *removed* (GT) or *ignored* (a prediction: neither a TP nor an FP). "Mostly" is
//! [`Roi::min_fraction`] (default 0.5: an object is inside when at least half of its distinct
//! points are).
//!
//! A point is inside when it passes every part given:
//! * `camera-fov`: through the frame's calibration it has positive depth in the camera and
//!   projects into the image (VoD: 1936 × 1216 px, `0 ≤ u < 1936`, `0 ≤ v < 1216`);
//! * `azimuth=A:B`: `A ≤ atan2(y, x) ≤ B` in degrees, radar frame (x forward, y left);
//! * `range=R0:R1`: `R0 ≤ |p| ≤ R1` in metres (3-D distance from the radar).

use std::collections::BTreeMap;

use nalgebra::Vector3;
use serde::Serialize;

use super::{point_set, EvalError, GroundTruth, Predictions};
use crate::dataset::{Calib, VOD_IMAGE_SIZE};

/// What the analyses need of a frame besides point indices.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FramePoints {
    pub xyz: Vec<[f32; 3]>,
    /// Ego-motion-compensated radial velocity (m/s), parallel to `xyz`.
    pub v_r_compensated: Vec<f32>,
    pub calib: Option<Calib>,
}

/// Per (clip, frame).
pub type PointClouds = BTreeMap<(String, u32), FramePoints>;

/// The default share of an object's points that must be inside.
pub const DEFAULT_MIN_FRACTION: f64 = 0.5;

/// A region of interest; every `None`/`false` part means "no limit".
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Roi {
    pub camera_fov: bool,
    /// Degrees, radar frame.
    pub azimuth_deg: Option<(f64, f64)>,
    /// Metres.
    pub range_m: Option<(f64, f64)>,
    /// An object is inside when at least this share of its distinct points is.
    pub min_fraction: f64,
}

impl Default for Roi {
    fn default() -> Self {
        Roi {
            camera_fov: false,
            azimuth_deg: None,
            range_m: None,
            min_fraction: DEFAULT_MIN_FRACTION,
        }
    }
}

impl Roi {
    /// No limit at all (`--roi none`, the default).
    pub fn is_none(&self) -> bool {
        !self.camera_fov && self.azimuth_deg.is_none() && self.range_m.is_none()
    }

    /// Parse `--roi` values: each `none`, `camera-fov`, `azimuth=A:B` or `range=R0:R1`, or
    /// several of them joined by `,`; the parts combine (a point must pass all).
    pub fn parse(specs: &[String], min_fraction: f64) -> Result<Roi, EvalError> {
        let bad = |m: String| EvalError::Config(format!("--roi: {m}"));
        if !(min_fraction > 0.0 && min_fraction <= 1.0) {
            return Err(bad(format!(
                "the inside fraction must be in (0, 1], got {min_fraction}"
            )));
        }
        let mut roi = Roi {
            min_fraction,
            ..Roi::default()
        };
        let pair = |part: &str, v: &str| -> Result<(f64, f64), EvalError> {
            let nums: Vec<Result<f64, _>> = v.split(':').map(|x| x.trim().parse::<f64>()).collect();
            match nums.as_slice() {
                [Ok(a), Ok(b)] if a.is_finite() && b.is_finite() && a <= b => Ok((*a, *b)),
                _ => Err(bad(format!(
                    "'{part}': expected two numbers A:B with A <= B"
                ))),
            }
        };
        for part in specs.iter().flat_map(|s| s.split(',')).map(str::trim) {
            match part.split_once('=') {
                None if part == "none" => {}
                None if part == "camera-fov" => roi.camera_fov = true,
                Some(("azimuth", v)) => {
                    let (a, b) = pair(part, v)?;
                    if a < -180.0 || b > 180.0 {
                        return Err(bad(format!("'{part}': azimuths lie in [-180, 180] degrees")));
                    }
                    roi.azimuth_deg = Some((a, b));
                }
                Some(("range", v)) => {
                    let (a, b) = pair(part, v)?;
                    if a < 0.0 {
                        return Err(bad(format!("'{part}': a range is not negative")));
                    }
                    roi.range_m = Some((a, b));
                }
                _ => {
                    return Err(bad(format!(
                        "unknown region '{part}' (expected none, camera-fov, azimuth=A:B or range=R0:R1)"
                    )))
                }
            }
        }
        Ok(roi)
    }

    /// The region as the command line writes it (`none` when unlimited).
    pub fn describe(&self) -> String {
        let mut parts = Vec::new();
        if self.camera_fov {
            parts.push("camera-fov".to_string());
        }
        if let Some((a, b)) = self.azimuth_deg {
            parts.push(format!("azimuth={a}:{b}"));
        }
        if let Some((a, b)) = self.range_m {
            parts.push(format!("range={a}:{b}"));
        }
        if parts.is_empty() {
            "none".into()
        } else {
            parts.join(",")
        }
    }

    /// Whether one radar-frame point is inside.
    pub fn contains(&self, p: [f32; 3], calib: Option<&Calib>) -> bool {
        let (x, y, z) = (f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
        if let Some((a, b)) = self.azimuth_deg {
            let az = y.atan2(x).to_degrees();
            if !(a <= az && az <= b) {
                return false;
            }
        }
        if let Some((a, b)) = self.range_m {
            let r = (x * x + y * y + z * z).sqrt();
            if !(a <= r && r <= b) {
                return false;
            }
        }
        if self.camera_fov {
            let Some(c) = calib else { return false };
            let q = c.t_camera_radar * nalgebra::Vector4::new(x, y, z, 1.0);
            let Some([u, v]) = c.project(&Vector3::new(q.x, q.y, q.z)) else {
                return false;
            };
            if !(q.z > 0.0
                && (0.0..VOD_IMAGE_SIZE[0]).contains(&u)
                && (0.0..VOD_IMAGE_SIZE[1]).contains(&v))
            {
                return false;
            }
        }
        true
    }

    /// Whether an object (point indices into `frame`) is inside: at least `min_fraction` of
    /// its distinct points are. An object without points is kept (the validity filter drops it).
    fn object_inside(&self, points: &[u32], inside: &[bool]) -> bool {
        let pts = point_set(points);
        if pts.is_empty() {
            return true;
        }
        let n_in = pts
            .iter()
            .filter(|&&i| inside.get(i as usize).copied().unwrap_or(false))
            .count();
        n_in as f64 >= self.min_fraction * pts.len() as f64
    }
}

/// How many objects the region removed.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct RoiEffect {
    pub gt_removed: usize,
    pub gt_kept: usize,
    /// Per run, in run order.
    pub predictions_ignored: Vec<usize>,
}

/// Remove the GT objects and predictions outside `roi`. Every frame with objects needs its
/// points in `frames` (and its calibration for `camera-fov`): otherwise an error naming the
/// frame.
pub fn apply_roi(
    roi: &Roi,
    frames: &PointClouds,
    gt: &mut GroundTruth,
    preds: &mut [&mut Predictions],
    source: &str,
) -> Result<RoiEffect, EvalError> {
    let mut effect = RoiEffect::default();
    if roi.is_none() {
        effect.gt_kept = gt.num_objects();
        effect.predictions_ignored = vec![0; preds.len()];
        return Ok(effect);
    }
    let mut masks: BTreeMap<(String, u32), Vec<bool>> = BTreeMap::new();
    let mut mask_of = |seq: &str, frame: u32| -> Result<Vec<bool>, EvalError> {
        let key = (seq.to_string(), frame);
        if let Some(m) = masks.get(&key) {
            return Ok(m.clone());
        }
        let f = frames.get(&key).ok_or_else(|| EvalError::Input {
            path: source.to_string(),
            msg: format!(
                "--roi needs the radar points of clip '{seq}' frame {frame}; give the ground truth as MCAP logs"
            ),
        })?;
        if roi.camera_fov && f.calib.is_none() {
            return Err(EvalError::Input {
                path: source.to_string(),
                msg: format!("--roi camera-fov: clip '{seq}' frame {frame} has no calibration"),
            });
        }
        let m: Vec<bool> = f
            .xyz
            .iter()
            .map(|&p| roi.contains(p, f.calib.as_ref()))
            .collect();
        masks.insert(key, m.clone());
        Ok(m)
    };
    for (seq, fr) in gt.sequences.iter_mut() {
        for (&frame, objs) in fr.iter_mut() {
            if objs.is_empty() {
                continue;
            }
            let m = mask_of(seq, frame)?;
            let before = objs.len();
            objs.retain(|o| roi.object_inside(&o.points, &m));
            effect.gt_removed += before - objs.len();
            effect.gt_kept += objs.len();
        }
    }
    for pred in preds.iter_mut() {
        let mut ignored = 0;
        for (seq, fr) in pred.sequences.iter_mut() {
            for (&frame, objs) in fr.iter_mut() {
                if objs.is_empty() {
                    continue;
                }
                // A prediction of a frame the GT does not have is ignored by the evaluator
                // anyway (unknown sequence) or has no points to test: keep it as it is.
                let Ok(m) = mask_of(seq, frame) else { continue };
                let before = objs.len();
                objs.retain(|o| roi.object_inside(&o.points, &m));
                ignored += before - objs.len();
            }
        }
        effect.predictions_ignored.push(ignored);
    }
    Ok(effect)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::{GtObject, PredObject};

    fn frame(xyz: Vec<[f32; 3]>) -> PointClouds {
        let n = xyz.len();
        let mut m = PointClouds::new();
        m.insert(
            ("s".into(), 0),
            FramePoints {
                xyz,
                v_r_compensated: vec![0.0; n],
                calib: None,
            },
        );
        m
    }

    #[test]
    fn parses_and_combines() {
        let r = Roi::parse(&["azimuth=-32:32,range=0:50".into()], 0.5).unwrap();
        assert_eq!(r.azimuth_deg, Some((-32.0, 32.0)));
        assert_eq!(r.range_m, Some((0.0, 50.0)));
        assert_eq!(r.describe(), "azimuth=-32:32,range=0:50");
        assert!(Roi::parse(&["none".into()], 0.5).unwrap().is_none());
        for bad in ["azimuth=10:5", "range=-1:3", "fov", "azimuth=x:1"] {
            assert!(Roi::parse(&[bad.into()], 0.5).is_err(), "{bad}");
        }
        assert!(Roi::parse(&[], 0.0).is_err());
    }

    #[test]
    fn an_object_half_inside_is_inside() {
        // Points at azimuth 0°, 0°, 45°, 45°; the region is ±30°.
        let pts = vec![
            [5.0, 0.0, 0.0],
            [6.0, 0.0, 0.0],
            [5.0, 5.0, 0.0],
            [6.0, 6.0, 0.0],
        ];
        let frames = frame(pts);
        let roi = Roi::parse(&["azimuth=-30:30".into()], 0.5).unwrap();
        let mut gt = GroundTruth::new();
        let obj = |id, points: Vec<u32>| GtObject {
            id,
            points,
            class: None,
        };
        gt.push("s", 0, obj(1, vec![0, 2])); // half inside: kept
        gt.push("s", 0, obj(2, vec![2, 3, 0])); // a third inside: removed
        gt.push("s", 0, obj(3, vec![0, 1, 0])); // duplicates count once: all inside
        let mut pred = Predictions::new();
        pred.push(
            "s",
            0,
            PredObject {
                track_id: 7,
                confidence: 1.0,
                points: vec![2, 3],
            },
        );
        let e = apply_roi(&roi, &frames, &mut gt, &mut [&mut pred], "gt").unwrap();
        let ids: Vec<i64> = gt.sequences["s"][&0].iter().map(|o| o.id).collect();
        assert_eq!(ids, vec![1, 3]);
        assert_eq!(
            (e.gt_removed, e.gt_kept, e.predictions_ignored),
            (1, 2, vec![1])
        );
        // A stricter fraction removes the half-inside object too.
        let strict = Roi::parse(&["azimuth=-30:30".into()], 0.75).unwrap();
        apply_roi(&strict, &frames, &mut gt, &mut [], "gt").unwrap();
        assert_eq!(gt.sequences["s"][&0].len(), 1);
    }

    #[test]
    fn camera_fov_projects_through_the_calibration() {
        let calib = crate::dataset::vod_example_calib().unwrap();
        let roi = Roi::parse(&["camera-fov".into()], 0.5).unwrap();
        // Straight ahead is in the image, behind the radar and far to the side are not.
        assert!(roi.contains([10.0, 0.0, 0.0], Some(&calib)));
        assert!(!roi.contains([-10.0, 0.0, 0.0], Some(&calib)));
        assert!(!roi.contains([5.0, 8.0, 0.0], Some(&calib)));
        assert!(!roi.contains([10.0, 0.0, 0.0], None));
        // Missing points are an error naming the frame.
        let mut gt = GroundTruth::new();
        gt.push(
            "s",
            3,
            GtObject {
                id: 1,
                points: vec![0],
                class: None,
            },
        );
        let e = apply_roi(&roi, &PointClouds::new(), &mut gt, &mut [], "gt.jsonl").unwrap_err();
        assert!(e.to_string().contains("clip 's' frame 3"), "{e}");
    }
}
