//! RaTrack-format result directories as predictions. The format itself (writer and reader,
//! one strictness policy) is [`crate::tracker::results`]; this module turns what it reads into
//! the evaluator's index-based [`PredObject`]s.
//!
//! The files carry coordinates, not point indices: [`match_to_cloud`] finds each point in the
//! frame's radar cloud (|Δ| < tolerance, the original `iou_points` uses 1e-5).

use std::path::Path;

pub use crate::tracker::results::{parse_file, ResultDir, ResultObject, ResultsError};

use super::{EvalError, PredObject, Predictions};

impl From<ResultsError> for EvalError {
    fn from(e: ResultsError) -> Self {
        match e {
            ResultsError::Parse { path, line, msg } => EvalError::Parse { path, line, msg },
            ResultsError::Input { path, msg } => EvalError::Input { path, msg },
            ResultsError::Io { path, source } => EvalError::Io { path, source },
        }
    }
}

/// Read a result directory (see [`crate::tracker::results::read_dir`]).
pub fn read_dir(root: &Path) -> Result<ResultDir, EvalError> {
    Ok(crate::tracker::results::read_dir(root)?)
}

/// Coordinate tolerance of the original evaluator's point matching.
pub const MATCH_TOLERANCE: f64 = 1e-5;

/// Index of a frame's cloud for coordinate look-up: points sorted by x.
pub struct CloudIndex {
    by_x: Vec<(f64, u32)>,
    xyz: Vec<[f64; 3]>,
}

impl CloudIndex {
    pub fn new(cloud: &[[f32; 3]]) -> Self {
        let xyz: Vec<[f64; 3]> = cloud
            .iter()
            .map(|p| [p[0] as f64, p[1] as f64, p[2] as f64])
            .collect();
        let mut by_x: Vec<(f64, u32)> = xyz
            .iter()
            .enumerate()
            .map(|(i, p)| (p[0], i as u32))
            .collect();
        by_x.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        Self { by_x, xyz }
    }

    /// Every cloud index within `tol` (Euclidean) of `p`, ascending.
    pub fn lookup(&self, p: [f64; 3], tol: f64) -> Vec<u32> {
        let start = self.by_x.partition_point(|e| e.0 < p[0] - tol);
        let mut hits: Vec<u32> = self.by_x[start..]
            .iter()
            .take_while(|e| e.0 <= p[0] + tol)
            .filter(|e| {
                let q = self.xyz[e.1 as usize];
                let d2 = (q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2) + (q[2] - p[2]).powi(2);
                d2 < tol * tol
            })
            .map(|e| e.1)
            .collect();
        hits.sort_unstable();
        hits
    }
}

/// Turn one frame's result objects into index-based predictions. Every point must be found
/// in the cloud; points with several coincident cloud points take all of them (the original
/// counts every coordinate pair within the tolerance).
pub fn match_to_cloud(
    objs: &[ResultObject],
    cloud: &CloudIndex,
    tol: f64,
    name: &str,
) -> Result<Vec<PredObject>, EvalError> {
    let mut out = Vec::with_capacity(objs.len());
    for o in objs {
        let mut idx = Vec::with_capacity(o.points.len());
        for p in &o.points {
            let hits = cloud.lookup(*p, tol);
            if hits.is_empty() {
                return Err(EvalError::Parse {
                    path: name.to_string(),
                    line: o.line,
                    msg: format!(
                        "point ({}, {}, {}) of track {} is not in the frame's radar cloud \
                         (tolerance {tol})",
                        p[0], p[1], p[2], o.track_id
                    ),
                });
            }
            idx.extend(hits);
        }
        idx.sort_unstable();
        idx.dedup();
        out.push(PredObject {
            track_id: o.track_id,
            confidence: o.confidence,
            points: idx,
        });
    }
    Ok(out)
}

/// Convert a whole result directory with the GT's clouds. `cloud(clip, frame)` returns the
/// frame's radar points. Result files of frames the GT does not have (another clip, a frame
/// outside the converted range) cannot be matched and are skipped: their paths are returned
/// so that the caller can warn.
pub fn to_predictions<'c>(
    results: &ResultDir,
    root: &Path,
    mut cloud: impl FnMut(&str, u32) -> Option<&'c [[f32; 3]]>,
) -> Result<(Predictions, Vec<String>), EvalError> {
    let mut pred = Predictions::new();
    let mut skipped = Vec::new();
    for (clip, frames) in results {
        for (&frame, objs) in frames {
            let name = root
                .join(clip)
                .join(format!("{frame:05}.txt"))
                .display()
                .to_string();
            let Some(pts) = cloud(clip, frame) else {
                skipped.push(name);
                continue;
            };
            let idx = CloudIndex::new(pts);
            let objs = match_to_cloud(objs, &idx, MATCH_TOLERANCE, &name)?;
            *pred.frame_mut(clip, frame) = objs;
        }
    }
    Ok((pred, skipped))
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::tracker::results::result_line;

    const SAMPLE: &str = "NA 1 -1 -1 0.8734512329101562 3 12.436567306518555 -3.1180691719055176 -0.6549193859100342 12.7012939453125 -3.2493088245391846 -0.5410218834877014\n\
NA 1 -1 -1 0.0 11 30.110000610351562 4.019999980926514 1.0\n";

    #[test]
    fn matches_coordinates_to_indices() {
        let cloud: Vec<[f32; 3]> = vec![
            [30.11, 4.02, 1.0],
            [12.436567, -3.118069, -0.6549194],
            [0.0, 0.0, 0.0],
            [12.701294, -3.2493088, -0.5410219],
        ];
        let idx = CloudIndex::new(&cloud);
        let objs = parse_file(SAMPLE, "00012.txt").unwrap();
        let p = match_to_cloud(&objs, &idx, MATCH_TOLERANCE, "00012.txt").unwrap();
        assert_eq!(p[0].points, vec![1, 3]);
        assert_eq!(p[1].points, vec![0]);
        assert_eq!(p[1].confidence, 0.0);
        let far = parse_file("NA 1 -1 -1 0.5 3 1 2 3\n", "f.txt").unwrap();
        let e = match_to_cloud(&far, &idx, MATCH_TOLERANCE, "f.txt")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("f.txt:1") && e.contains("not in the frame"),
            "{e}"
        );
    }

    #[test]
    fn directory_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let clip = dir.path().join("delft_1");
        std::fs::create_dir_all(&clip).unwrap();
        let cloud: Vec<[f32; 3]> = vec![[1.5, 2.25, -0.125], [3.1, 4.2, 5.3], [7.0, 8.0, 9.0]];
        let text = result_line(5, 0.25, [cloud[0], cloud[2]]) + &result_line(6, 1.0, [cloud[1]]);
        assert!(
            text.starts_with("NA 1 -1 -1 0.25 5 1.5 2.25 -0.125 7.0 8.0 9.0\n"),
            "{text}"
        );
        std::fs::write(clip.join("00100.txt"), &text).unwrap();
        std::fs::write(clip.join("00101.txt"), "").unwrap();
        std::fs::write(clip.join("notes.md"), "ignored").unwrap();
        let res = read_dir(dir.path()).unwrap();
        assert_eq!(res["delft_1"].len(), 2);
        let (pred, skipped) = to_predictions(&res, dir.path(), |_, _| Some(&cloud[..])).unwrap();
        assert!(skipped.is_empty());
        let f = &pred.sequences["delft_1"][&100];
        assert_eq!(f[0].points, vec![0, 2]);
        assert_eq!(f[1].points, vec![1]);
        assert!(pred.sequences["delft_1"][&101].is_empty());
        let (pred, skipped) = to_predictions(&res, dir.path(), |_, _| None).unwrap();
        assert_eq!(pred.num_objects(), 0);
        assert_eq!(skipped.len(), 2);
        assert!(skipped[0].ends_with("00100.txt"), "{skipped:?}");
    }
}
