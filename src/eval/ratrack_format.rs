//! RaTrack-format result directories: `<dir>/<clip>/<frame:05>.txt`, one line per tracked
//! object, `NA 1 -1 -1 <confidence> <track_id> x1 y1 z1 x2 y2 z2 …` (ratrack-model.md §5.1;
//! the original `src/main_utils.py` writes the cluster's original radar-frame coordinates as
//! Python float reprs). An empty file is a frame without objects.
//!
//! The files carry coordinates, not point indices: [`match_to_cloud`] finds each point in the
//! frame's radar cloud (|Δ| < tolerance, the original `iou_points` uses 1e-5), which turns a
//! result file into the index-based [`PredObject`]s the evaluator uses.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use super::{EvalError, PredObject, Predictions};

/// Coordinate tolerance of the original evaluator's point matching.
pub const MATCH_TOLERANCE: f64 = 1e-5;

/// One object line of a result file.
#[derive(Debug, Clone, PartialEq)]
pub struct RaTrackObject {
    pub track_id: i64,
    pub confidence: f64,
    pub points: Vec<[f64; 3]>,
    /// 1-based line number in its file (for error messages).
    pub line: usize,
}

/// Result files of one directory: clip → frame → objects.
pub type RaTrackResults = BTreeMap<String, BTreeMap<u32, Vec<RaTrackObject>>>;

/// Parse the text of one result file; `name` is used in error messages.
pub fn parse_file(text: &str, name: &str) -> Result<Vec<RaTrackObject>, EvalError> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let lineno = i + 1;
        let err = |msg: String| EvalError::Parse { path: name.to_string(), line: lineno, msg };
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.is_empty() {
            continue;
        }
        if f.len() < 6 || (f.len() - 6) % 3 != 0 {
            return Err(err(format!(
                "expected 'NA 1 -1 -1 <conf> <id>' followed by x y z triples, got {} fields",
                f.len()
            )));
        }
        let conf: f64 =
            f[4].parse().map_err(|_| err(format!("confidence '{}' is not a number", f[4])))?;
        if !conf.is_finite() {
            return Err(err(format!("confidence '{}' is not finite", f[4])));
        }
        let track_id = parse_id(f[5]).ok_or_else(|| err(format!("track id '{}' is not an integer", f[5])))?;
        let mut points = Vec::with_capacity((f.len() - 6) / 3);
        for c in f[6..].chunks(3) {
            let mut p = [0.0f64; 3];
            for (k, s) in c.iter().enumerate() {
                p[k] = s.parse().map_err(|_| err(format!("coordinate '{s}' is not a number")))?;
                if !p[k].is_finite() {
                    return Err(err(format!("coordinate '{s}' is not finite")));
                }
            }
            points.push(p);
        }
        out.push(RaTrackObject { track_id, confidence: conf, points, line: lineno });
    }
    Ok(out)
}

/// Integer ids, also written as `7.0` by some tools.
fn parse_id(s: &str) -> Option<i64> {
    if let Ok(v) = s.parse::<i64>() {
        return Some(v);
    }
    let v: f64 = s.parse().ok()?;
    (v.fract() == 0.0 && v.abs() < 9.0e15).then_some(v as i64)
}

/// Read a result directory: every sub-directory is a clip, every `<number>.txt` a frame.
/// Other files are ignored; a `.txt` file whose stem is not a number is an error.
pub fn read_dir(root: &Path) -> Result<RaTrackResults, EvalError> {
    let io = |p: &Path, e| EvalError::Io { path: p.display().to_string(), source: e };
    let mut out = RaTrackResults::new();
    let mut clips: Vec<_> = std::fs::read_dir(root)
        .map_err(|e| io(root, e))?
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| io(root, e))?;
    clips.sort_by_key(|e| e.file_name());
    for c in clips {
        let cpath = c.path();
        if !cpath.is_dir() {
            continue;
        }
        let clip = c.file_name().to_string_lossy().into_owned();
        let frames = out.entry(clip).or_default();
        let mut files: Vec<_> = std::fs::read_dir(&cpath)
            .map_err(|e| io(&cpath, e))?
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| io(&cpath, e))?;
        files.sort_by_key(|e| e.file_name());
        for f in files {
            let fpath = f.path();
            if fpath.extension().and_then(|e| e.to_str()) != Some("txt") {
                continue;
            }
            let stem = fpath.file_stem().and_then(|s| s.to_str()).unwrap_or("");
            let frame: u32 = stem.parse().map_err(|_| EvalError::Input {
                path: fpath.display().to_string(),
                msg: "result file name is not a frame number (expected <frame:05>.txt)".into(),
            })?;
            let text = std::fs::read_to_string(&fpath).map_err(|e| io(&fpath, e))?;
            frames.insert(frame, parse_file(&text, &fpath.display().to_string())?);
        }
    }
    Ok(out)
}

/// Index of a frame's cloud for coordinate look-up: points sorted by x.
pub struct CloudIndex {
    by_x: Vec<(f64, u32)>,
    xyz: Vec<[f64; 3]>,
}

impl CloudIndex {
    pub fn new(cloud: &[[f32; 3]]) -> Self {
        let xyz: Vec<[f64; 3]> =
            cloud.iter().map(|p| [p[0] as f64, p[1] as f64, p[2] as f64]).collect();
        let mut by_x: Vec<(f64, u32)> =
            xyz.iter().enumerate().map(|(i, p)| (p[0], i as u32)).collect();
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
    objs: &[RaTrackObject],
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
        out.push(PredObject { track_id: o.track_id, confidence: o.confidence, points: idx });
    }
    Ok(out)
}

/// Convert a whole result directory with the GT's clouds. `cloud(clip, frame)` returns the
/// frame's radar points; a result frame without a cloud is an error.
pub fn to_predictions<'c>(
    results: &RaTrackResults,
    root: &Path,
    mut cloud: impl FnMut(&str, u32) -> Option<&'c [[f32; 3]]>,
) -> Result<Predictions, EvalError> {
    let mut pred = Predictions::new();
    for (clip, frames) in results {
        for (&frame, objs) in frames {
            let name = root.join(clip).join(format!("{frame:05}.txt")).display().to_string();
            let pts = cloud(clip, frame).ok_or_else(|| EvalError::Input {
                path: name.clone(),
                msg: format!("the ground truth has no radar frame {frame} in clip '{clip}'"),
            })?;
            let idx = CloudIndex::new(pts);
            let objs = match_to_cloud(objs, &idx, MATCH_TOLERANCE, &name)?;
            *pred.frame_mut(clip, frame) = objs;
        }
    }
    Ok(pred)
}

/// Python's float repr for the values we write (shortest round-trip, with a `.0` on integers).
fn py_float(v: f64) -> String {
    let s = format!("{v:?}");
    if s.contains(['.', 'e', 'E', 'n', 'i']) {
        s
    } else {
        format!("{s}.0")
    }
}

/// Format one frame in the original format (`NA 1 -1 -1 <conf> <id> x y z …`).
pub fn format_frame(objs: &[(i64, f64, Vec<[f32; 3]>)]) -> String {
    let mut s = String::new();
    for (id, conf, pts) in objs {
        let _ = write!(s, "NA 1 -1 -1 {} {}", py_float(*conf), id);
        for p in pts {
            for c in p {
                let _ = write!(s, " {}", py_float(*c as f64));
            }
        }
        s.push('\n');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    // Lines as the original `main_utils.py` writes them: float32 values promoted to Python
    // floats (long reprs), integer ids, a newborn track with confidence 0.0.
    const SAMPLE: &str = "NA 1 -1 -1 0.8734512329101562 3 12.436567306518555 -3.1180691719055176 -0.6549193859100342 12.7012939453125 -3.2493088245391846 -0.5410218834877014\n\
NA 1 -1 -1 0.0 11 30.110000610351562 4.019999980926514 1.0\n";

    #[test]
    fn parses_original_format() {
        let objs = parse_file(SAMPLE, "00012.txt").unwrap();
        assert_eq!(objs.len(), 2);
        assert_eq!(objs[0].track_id, 3);
        assert_eq!(objs[0].confidence, 0.8734512329101562);
        assert_eq!(objs[0].points.len(), 2);
        assert_eq!(objs[1].points, vec![[30.110000610351562, 4.019999980926514, 1.0]]);
        assert!(parse_file("", "e.txt").unwrap().is_empty());
    }

    #[test]
    fn bad_lines_name_file_and_line() {
        let e = parse_file("NA 1 -1 -1 0.5 3 1.0 2.0\n", "x/00001.txt").unwrap_err().to_string();
        assert!(e.starts_with("x/00001.txt:1:"), "{e}");
        let e = parse_file("NA 1 -1 -1 0.5 3 1 2 3\nNA 1 -1 -1 nan 4 1 2 3\n", "f")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("f:2:"), "{e}");
        assert!(parse_file("NA 1 -1 -1 0.5 abc 1 2 3\n", "f").is_err());
    }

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
        let e = match_to_cloud(&far, &idx, MATCH_TOLERANCE, "f.txt").unwrap_err().to_string();
        assert!(e.contains("f.txt:1") && e.contains("not in the frame"), "{e}");
    }

    #[test]
    fn directory_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let clip = dir.path().join("delft_1");
        std::fs::create_dir_all(&clip).unwrap();
        let cloud: Vec<[f32; 3]> = vec![[1.5, 2.25, -0.125], [3.1, 4.2, 5.3], [7.0, 8.0, 9.0]];
        let text = format_frame(&[(5, 0.25, vec![cloud[0], cloud[2]]), (6, 1.0, vec![cloud[1]])]);
        assert!(text.starts_with("NA 1 -1 -1 0.25 5 1.5 2.25 -0.125 7.0 8.0 9.0\n"), "{text}");
        std::fs::write(clip.join("00100.txt"), &text).unwrap();
        std::fs::write(clip.join("00101.txt"), "").unwrap();
        std::fs::write(clip.join("notes.md"), "ignored").unwrap();
        let res = read_dir(dir.path()).unwrap();
        assert_eq!(res["delft_1"].len(), 2);
        let pred = to_predictions(&res, dir.path(), |_, _| Some(&cloud[..])).unwrap();
        let f = &pred.sequences["delft_1"][&100];
        assert_eq!(f[0].points, vec![0, 2]);
        assert_eq!(f[1].points, vec![1]);
        assert!(pred.sequences["delft_1"][&101].is_empty());
        let e = to_predictions(&res, dir.path(), |_, _| None).unwrap_err().to_string();
        assert!(e.contains("00100.txt"), "{e}");
    }
}
