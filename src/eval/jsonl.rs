//! The generic JSON-lines object format, so that any tracker can be evaluated.
//!
//! GT lines:         `{"seq": "delft_1", "frame": 0, "gt_id": 3, "points": [12, 40, 41]}`
//!                   (optionally `"class": "Car"`, for the per-class breakdown)
//! prediction lines: `{"seq": "delft_1", "frame": 0, "track_id": 7, "confidence": 0.83, "points": [12, 40, 58]}`
//!
//! `seq` is optional (default [`DEFAULT_SEQ`]); ids must be unique per (seq, frame); points
//! are indices into that frame's radar cloud. Blank lines are skipped; other fields are
//! ignored. A line with `"points": []` still marks the frame as present.

use std::io::{BufRead, BufReader, Write};
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::{EvalError, GroundTruth, GtObject, PredObject, Predictions};

/// Sequence name used when a line has no `seq`.
pub const DEFAULT_SEQ: &str = "default";

#[derive(Deserialize)]
struct Line {
    seq: Option<String>,
    frame: i64,
    gt_id: Option<i64>,
    track_id: Option<i64>,
    confidence: Option<f64>,
    points: Vec<i64>,
    /// GT lines only, optional: the object's class (for the per-class breakdown).
    class: Option<String>,
}

fn lines(path: &Path) -> Result<Vec<(usize, Line)>, EvalError> {
    let name = path.display().to_string();
    let f = std::fs::File::open(path).map_err(|e| EvalError::Io {
        path: name.clone(),
        source: e,
    })?;
    let mut out = Vec::new();
    for (i, l) in BufReader::new(f).lines().enumerate() {
        let lineno = i + 1;
        let l = l.map_err(|e| EvalError::Io {
            path: format!("{name}:{lineno}"),
            source: e,
        })?;
        if l.trim().is_empty() {
            continue;
        }
        let v: Line = serde_json::from_str(&l).map_err(|e| EvalError::Parse {
            path: name.clone(),
            line: lineno,
            msg: format!("not a valid object line: {e}"),
        })?;
        if v.frame < 0 || v.frame > u32::MAX as i64 {
            return Err(EvalError::Parse {
                path: name.clone(),
                line: lineno,
                msg: format!("frame {} out of range", v.frame),
            });
        }
        if let Some(p) = v.points.iter().find(|&&p| p < 0 || p > u32::MAX as i64) {
            return Err(EvalError::Parse {
                path: name.clone(),
                line: lineno,
                msg: format!("point index {p} out of range"),
            });
        }
        out.push((lineno, v));
    }
    Ok(out)
}

fn pts(v: &[i64]) -> Vec<u32> {
    v.iter().map(|&p| p as u32).collect()
}

/// Read a GT file: every line needs `gt_id`.
pub fn read_gt(path: &Path) -> Result<GroundTruth, EvalError> {
    let name = path.display().to_string();
    let mut gt = GroundTruth::new();
    for (lineno, l) in lines(path)? {
        let id = l.gt_id.ok_or_else(|| EvalError::Parse {
            path: name.clone(),
            line: lineno,
            msg: "GT line without \"gt_id\"".into(),
        })?;
        let seq = l.seq.as_deref().unwrap_or(DEFAULT_SEQ);
        let frame = gt.frame_mut(seq, l.frame as u32);
        if frame.iter().any(|o| o.id == id) {
            return Err(EvalError::Parse {
                path: name,
                line: lineno,
                msg: format!("duplicate gt_id {id} in sequence '{seq}' frame {}", l.frame),
            });
        }
        frame.push(GtObject {
            id,
            points: pts(&l.points),
            class: l.class,
        });
    }
    Ok(gt)
}

/// Read a prediction file: every line needs `track_id` and a finite `confidence`.
pub fn read_predictions(path: &Path) -> Result<Predictions, EvalError> {
    let name = path.display().to_string();
    let mut pred = Predictions::new();
    for (lineno, l) in lines(path)? {
        let err = |msg: String| EvalError::Parse {
            path: name.clone(),
            line: lineno,
            msg,
        };
        let id = l
            .track_id
            .ok_or_else(|| err("prediction line without \"track_id\"".into()))?;
        let conf = l
            .confidence
            .ok_or_else(|| err("prediction line without \"confidence\"".into()))?;
        if !(0.0..=1.0).contains(&conf) {
            return Err(err(format!(
                "confidence {conf} is not a finite number in [0, 1]"
            )));
        }
        let seq = l.seq.as_deref().unwrap_or(DEFAULT_SEQ);
        let frame = pred.frame_mut(seq, l.frame as u32);
        if frame.iter().any(|o| o.track_id == id) {
            return Err(err(format!(
                "duplicate track_id {id} in sequence '{seq}' frame {}",
                l.frame
            )));
        }
        frame.push(PredObject {
            track_id: id,
            confidence: conf,
            points: pts(&l.points),
        });
    }
    Ok(pred)
}

#[derive(Serialize)]
struct GtOut<'a> {
    seq: &'a str,
    frame: u32,
    gt_id: i64,
    points: &'a [u32],
    #[serde(skip_serializing_if = "Option::is_none")]
    class: Option<&'a str>,
}

#[derive(Serialize)]
struct PredOut<'a> {
    seq: &'a str,
    frame: u32,
    track_id: i64,
    confidence: f64,
    points: &'a [u32],
}

/// Write GT in the JSON-lines format (sequence, frame, then object order).
pub fn write_gt(w: &mut impl Write, gt: &GroundTruth) -> std::io::Result<()> {
    for (seq, frames) in &gt.sequences {
        for (&frame, objs) in frames {
            for o in objs {
                let l = GtOut {
                    seq,
                    frame,
                    gt_id: o.id,
                    points: &o.points,
                    class: o.class.as_deref(),
                };
                serde_json::to_writer(&mut *w, &l)?;
                w.write_all(b"\n")?;
            }
        }
    }
    Ok(())
}

/// Write predictions in the JSON-lines format.
pub fn write_predictions(w: &mut impl Write, pred: &Predictions) -> std::io::Result<()> {
    for (seq, frames) in &pred.sequences {
        for (&frame, objs) in frames {
            for o in objs {
                let l = PredOut {
                    seq,
                    frame,
                    track_id: o.track_id,
                    confidence: o.confidence,
                    points: &o.points,
                };
                serde_json::to_writer(&mut *w, &l)?;
                w.write_all(b"\n")?;
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_errors() {
        let dir = tempfile::tempdir().unwrap();
        let g = dir.path().join("gt.jsonl");
        std::fs::write(
            &g,
            "{\"seq\": \"delft_1\", \"frame\": 0, \"gt_id\": 3, \"points\": [12, 40, 41]}\n\n\
             {\"frame\": 2, \"gt_id\": 4, \"points\": [1]}\n",
        )
        .unwrap();
        let gt = read_gt(&g).unwrap();
        assert_eq!(gt.sequences["delft_1"][&0][0].points, vec![12, 40, 41]);
        assert_eq!(gt.sequences[DEFAULT_SEQ][&2][0].id, 4);
        let mut buf = Vec::new();
        write_gt(&mut buf, &gt).unwrap();
        std::fs::write(&g, &buf).unwrap();
        assert_eq!(read_gt(&g).unwrap(), gt);

        let p = dir.path().join("p.jsonl");
        std::fs::write(&p, "{\"frame\": 0, \"track_id\": 7, \"points\": [1]}\n").unwrap();
        let e = read_predictions(&p).unwrap_err().to_string();
        assert!(e.contains("p.jsonl:1") && e.contains("confidence"), "{e}");
        std::fs::write(
            &p,
            "{\"frame\": 0, \"track_id\": 7, \"confidence\": 1, \"points\": [1]}\n\
             {\"frame\": 0, \"track_id\": 7, \"confidence\": 1, \"points\": [2]}\n",
        )
        .unwrap();
        let e = read_predictions(&p).unwrap_err().to_string();
        assert!(e.contains("p.jsonl:2") && e.contains("duplicate"), "{e}");
        std::fs::write(
            &p,
            "{\"frame\": 0, \"track_id\": 7, \"confidence\": 1, \"points\": [1]\n",
        )
        .unwrap();
        let e = read_predictions(&p).unwrap_err().to_string();
        assert!(e.contains("p.jsonl:1"), "{e}");
    }
}
