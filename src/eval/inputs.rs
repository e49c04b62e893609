//! Choosing and loading evaluator inputs by what a path is, as `ratrack-eval` does:
//! `*.mcap` (or a directory of them) is a ratrack log (GT from its labels and radar points;
//! tracks from `/ratrack/tracks`), another directory is a RaTrack result directory
//! (`<clip>/<frame:05>.txt`), anything else is JSON-lines. Also the `--sweep` specs.

use std::path::{Path, PathBuf};

use anyhow::Result;

use super::gt::GtBuildOptions;
use super::mcap_input::{mcap_files, McapInput};
use super::{EvalError, GroundTruth, Predictions};

fn input_error(path: &Path, msg: impl Into<String>) -> anyhow::Error {
    EvalError::Input {
        path: path.display().to_string(),
        msg: msg.into(),
    }
    .into()
}

pub fn is_mcap(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("mcap"))
}

/// A directory that directly holds `.mcap` files.
pub fn is_mcap_dir(p: &Path) -> bool {
    p.is_dir()
        && std::fs::read_dir(p)
            .map(|rd| rd.filter_map(|e| e.ok()).any(|e| is_mcap(&e.path())))
            .unwrap_or(false)
}

/// Ground truth with what was read to build it (an MCAP source keeps the radar points, which
/// a RaTrack result directory needs to map coordinates to point indices).
pub enum GtSource {
    Jsonl(GroundTruth),
    Mcap(McapInput),
}

impl GtSource {
    pub fn gt(&self) -> &GroundTruth {
        match self {
            GtSource::Jsonl(g) => g,
            GtSource::Mcap(m) => &m.gt,
        }
    }
    pub fn gt_mut(&mut self) -> &mut GroundTruth {
        match self {
            GtSource::Jsonl(g) => g,
            GtSource::Mcap(m) => &mut m.gt,
        }
    }
}

/// Read every log of `paths` (files or directories of `.mcap`); `warn` gets each warning.
pub fn read_logs(
    paths: &[PathBuf],
    opts: GtBuildOptions,
    warn: &mut dyn FnMut(String),
) -> Result<McapInput> {
    let mut m = McapInput::default();
    for p in paths {
        for f in mcap_files(p)? {
            m.add_log(&f, opts)?;
        }
    }
    for w in &m.warnings {
        warn(w.to_string());
    }
    Ok(m)
}

/// Load the ground truth of `--gt` (one JSON-lines file, or MCAP logs).
pub fn load_gt(
    paths: &[PathBuf],
    opts: GtBuildOptions,
    warn: &mut dyn FnMut(String),
) -> Result<GtSource> {
    let mcap: Vec<bool> = paths.iter().map(|p| is_mcap(p) || is_mcap_dir(p)).collect();
    if mcap.iter().all(|&m| m) {
        let m = read_logs(paths, opts, warn)?;
        super::validate_gt(&m.gt, &paths[0].display().to_string())?;
        return Ok(GtSource::Mcap(m));
    }
    if paths.len() > 1 {
        return Err(input_error(
            &paths[0],
            "several --gt are only supported for MCAP logs (one per clip); give one JSON-lines file",
        ));
    }
    let path = &paths[0];
    if path.is_dir() {
        return Err(input_error(path, "--gt directory holds no .mcap files"));
    }
    let gt = super::jsonl::read_gt(path)?;
    super::validate_gt(&gt, &path.display().to_string())?;
    Ok(GtSource::Jsonl(gt))
}

/// Load one `--pred` run against the loaded ground truth.
pub fn load_pred(
    path: &Path,
    src: &GtSource,
    opts: GtBuildOptions,
    warn: &mut dyn FnMut(String),
) -> Result<Predictions> {
    let name = path.display().to_string();
    let pred = if is_mcap(path) || is_mcap_dir(path) {
        read_logs(&[path.to_path_buf()], opts, warn)?
            .tracks
            .ok_or_else(|| input_error(path, "this log has no /ratrack/tracks messages"))?
    } else if path.is_dir() {
        let results = super::ratrack_format::read_dir(path)?;
        if let GtSource::Mcap(m) = src {
            // A result file for a frame outside a GT clip's frames names a frame the evaluated
            // run cannot have produced from this log: an error. Files of clips the GT does not
            // hold are skipped (warned below).
            for (clip, frames) in &results {
                let range = m
                    .frames
                    .range((clip.clone(), 0)..=(clip.clone(), u32::MAX))
                    .map(|((_, f), _)| *f);
                let (lo, hi) = range.fold((u32::MAX, 0), |(a, b), f| (a.min(f), b.max(f)));
                if lo > hi {
                    continue;
                }
                if let Some(f) = frames.keys().find(|f| **f < lo || **f > hi) {
                    return Err(input_error(
                        &path.join(clip).join(format!("{f:05}.txt")),
                        format!(
                            "frame {f} is outside the ground truth's frames {lo}..={hi} of clip '{clip}'"
                        ),
                    ));
                }
            }
        }
        match src {
            GtSource::Mcap(m) if opts.point_matching == super::PointMatching::CoordinatePairs => {
                let p =
                    super::ratrack2024::to_pair_predictions(&results, path, |c, f| m.cloud(c, f));
                if let Some(first) = p.skipped_files.first() {
                    warn(format!(
                        "{} result files have no radar frame in the ground truth and are ignored (first: {first})",
                        p.skipped_files.len()
                    ));
                }
                if let Some(first) = &p.first_unmatched {
                    warn(format!(
                        "{} result points are not in their frame's radar cloud; as in the original, they \
                         count in their track's size and match no GT point (first: {first})",
                        p.unmatched_points
                    ));
                }
                p.pred
            }
            GtSource::Mcap(m) => {
                let (pred, skipped) =
                    super::ratrack_format::to_predictions(&results, path, |c, f| m.cloud(c, f))?;
                if let Some(first) = skipped.first() {
                    warn(format!(
                        "{} result files have no radar frame in the ground truth and are ignored (first: {first})",
                        skipped.len()
                    ));
                }
                pred
            }
            GtSource::Jsonl(_) => {
                return Err(input_error(
                    path,
                    "a RaTrack result directory holds point coordinates; matching them to point \
                     indices needs an MCAP ground truth with the radar points, not JSON-lines",
                ))
            }
        }
    } else {
        super::jsonl::read_predictions(path)?
    };
    super::validate_predictions(&pred, &name)?;
    Ok(pred)
}

/// Parsed `--sweep` specs.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct Sweeps {
    pub min_points: Option<Vec<usize>>,
    pub iou: Option<Vec<f64>>,
}

/// Parse `min-points=A:B[:STEP]` and `iou=A:B:STEP` specs.
pub fn parse_sweeps(specs: &[String]) -> Result<Sweeps> {
    let mut s = Sweeps::default();
    for spec in specs {
        let Some((name, range)) = spec.split_once('=') else {
            return Err(EvalError::Config(format!(
                "--sweep '{spec}': expected min-points=A:B[:STEP] or iou=A:B:STEP"
            ))
            .into());
        };
        let values =
            parse_range(range).map_err(|e| EvalError::Config(format!("--sweep '{spec}': {e}")))?;
        let twice = |what: &str| -> anyhow::Error {
            EvalError::Config(format!(
                "--sweep '{spec}': {what} is swept twice (give one --sweep per parameter)"
            ))
            .into()
        };
        match name.trim() {
            "min-points" | "min_points" => {
                if s.min_points.is_some() {
                    return Err(twice("min-points"));
                }
                let cap = crate::dataset::limits::MAX_POINTS_PER_FRAME as f64;
                if values
                    .iter()
                    .any(|v| v.fract() != 0.0 || *v < 0.0 || *v > cap)
                {
                    return Err(EvalError::Config(format!(
                        "--sweep '{spec}': min points must be integers in 0..={cap}"
                    ))
                    .into());
                }
                s.min_points = Some(values.iter().map(|&v| v as usize).collect());
            }
            "iou" => {
                if s.iou.is_some() {
                    return Err(twice("iou"));
                }
                if range.split(':').count() != 3 {
                    return Err(EvalError::Config(format!(
                        "--sweep '{spec}': an IoU sweep needs its step (iou=A:B:STEP, e.g. iou=0.05:0.95:0.05)"
                    ))
                    .into());
                }
                if values.iter().any(|&v| v <= 0.0 || v > 1.0) {
                    return Err(EvalError::Config(format!(
                        "--sweep '{spec}': IoU thresholds must be in (0, 1]"
                    ))
                    .into());
                }
                s.iou = Some(values);
            }
            other => {
                return Err(EvalError::Config(format!(
                    "--sweep '{spec}': unknown parameter '{other}' (expected min-points or iou)"
                ))
                .into())
            }
        }
    }
    Ok(s)
}

/// The most values one sweep may have (each is a full evaluation pass).
pub const MAX_SWEEP_VALUES: usize = 10_000;

/// Parse `a:b` (step 1) or `a:b:step` into the inclusive list of values. Values are rounded
/// to 12 decimals so that `0.05:0.95:0.05` gives exactly 0.15, not 0.15000000000000002.
pub fn parse_range(spec: &str) -> Result<Vec<f64>, String> {
    let parts: Vec<&str> = spec.split(':').collect();
    let num = |s: &str| -> Result<f64, String> {
        s.trim()
            .parse::<f64>()
            .map_err(|_| format!("'{s}' is not a number in range '{spec}'"))
    };
    let (a, b, step) = match parts.as_slice() {
        [a, b] => (num(a)?, num(b)?, 1.0),
        [a, b, s] => (num(a)?, num(b)?, num(s)?),
        _ => {
            return Err(format!(
                "range '{spec}' must be start:end or start:end:step"
            ))
        }
    };
    if !(a.is_finite() && b.is_finite() && step.is_finite() && step > 0.0 && b >= a) {
        return Err(format!(
            "range '{spec}' needs start <= end and a positive step"
        ));
    }
    // Counted in f64 first: a huge span over a tiny step must not overflow the conversion.
    let count = ((b - a) / step + 1e-9).floor() + 1.0;
    if !(count.is_finite() && count <= MAX_SWEEP_VALUES as f64) {
        return Err(format!(
            "range '{spec}' has more than {MAX_SWEEP_VALUES} values"
        ));
    }
    let n = count as usize;
    Ok((0..n)
        .map(|i| ((a + i as f64 * step) * 1e12).round() / 1e12)
        .collect())
}
