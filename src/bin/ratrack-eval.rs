//! `ratrack-eval`: point-IoU tracking metrics, sweeps, CSV, plots and a readable report.
//!
//! Exit codes: 0 success, 2 bad input or usage, 1 any other failure.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Parser;
use ratrack::eval::{self, EvalConfig, EvalError, GroundTruth, Predictions, Protocol};
use ratrack::report::{self, Report, ReportConfig, RunReport};

#[derive(Parser, Debug)]
#[command(
    name = "ratrack-eval",
    version,
    about = "Point-IoU multi-object tracking metrics (sAMOTA, AMOTA, AMOTP, MOTA, MODA, MOTP, MT, ML, IDS, FRAG, HOTA, ...) with sweeps and a report",
    after_help = "Inputs are chosen by what the path is: a JSON-lines file (GT lines {\"seq\", \"frame\", \"gt_id\", \"points\"}, prediction lines {\"seq\", \"frame\", \"track_id\", \"confidence\", \"points\"}), or a RaTrack result directory <clip>/<frame:05>.txt for --pred (needs a GT with radar points).\n\nExamples:\n  ratrack-eval --gt gt.jsonl --pred tracks.jsonl --json\n  ratrack-eval --gt gt.jsonl --pred a.jsonl --pred b.jsonl --label A --label B --out reports/ab/"
)]
struct Args {
    /// Ground truth (JSON-lines).
    #[arg(long, value_name = "GT")]
    gt: PathBuf,
    /// Predictions (JSON-lines file or RaTrack result directory); repeat for several runs.
    #[arg(long, value_name = "PRED")]
    pred: Vec<PathBuf>,
    /// Name of each run, in --pred order (default: the file name).
    #[arg(long, value_name = "NAME")]
    label: Vec<String>,
    /// standard (every unmatched prediction is an FP) or ratrack2024 (the deleted RaTrack evaluator).
    #[arg(long, default_value = "standard")]
    protocol: Protocol,
    /// Validity threshold: objects with fewer distinct points are removed [default: 5].
    #[arg(long, value_name = "N")]
    min_points: Option<usize>,
    /// Point-IoU match threshold (a pair matches if IoU >= T) [default: 0.25].
    #[arg(long, value_name = "T")]
    iou: Option<f64>,
    /// Parameter sweep: min-points=A:B[:STEP] or iou=A:B:STEP (repeatable). With --out, both
    /// default to min-points=1:10 and iou=0.05:0.95:0.05.
    #[arg(long, value_name = "PARAM=A:B[:STEP]")]
    sweep: Vec<String>,
    /// Evaluate only these clips (repeatable).
    #[arg(long, value_name = "NAME")]
    clip: Vec<String>,
    /// Print the results as one JSON object on stdout.
    #[arg(long)]
    json: bool,
    /// Write summary.csv, sweep and recall CSVs, plots, metrics.json and report.md here.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    match run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("ratrack-eval: error: {e:#}");
            if e.chain().any(|c| c.downcast_ref::<EvalError>().is_some()) {
                ExitCode::from(2)
            } else {
                ExitCode::from(1)
            }
        }
    }
}

fn input_error(path: &Path, msg: impl Into<String>) -> anyhow::Error {
    EvalError::Input { path: path.display().to_string(), msg: msg.into() }.into()
}

fn is_mcap(p: &Path) -> bool {
    p.extension().and_then(|e| e.to_str()).is_some_and(|e| e.eq_ignore_ascii_case("mcap"))
}

fn load_gt(path: &Path) -> Result<GroundTruth> {
    if is_mcap(path) {
        return Err(input_error(
            path,
            "MCAP ground truth is not supported by this build yet (needs the log module); \
             use the JSON-lines format",
        ));
    }
    if path.is_dir() {
        return Err(input_error(path, "--gt must be a file (JSON-lines or MCAP), not a directory"));
    }
    let gt = eval::jsonl::read_gt(path)?;
    eval::validate_gt(&gt, &path.display().to_string())?;
    Ok(gt)
}

fn load_pred(path: &Path) -> Result<Predictions> {
    if path.is_dir() {
        // Validate the files now so that format errors are reported even without clouds.
        eval::ratrack_format::read_dir(path)?;
        return Err(input_error(
            path,
            "a RaTrack result directory holds point coordinates; matching them to point indices \
             needs a ground truth with radar points (an MCAP), not JSON-lines",
        ));
    }
    if is_mcap(path) {
        return Err(input_error(path, "MCAP predictions are not supported by this build yet"));
    }
    let p = eval::jsonl::read_predictions(path)?;
    eval::validate_predictions(&p, &path.display().to_string())?;
    Ok(p)
}

#[derive(Default)]
struct Sweeps {
    min_points: Option<Vec<usize>>,
    iou: Option<Vec<f64>>,
}

fn parse_sweeps(specs: &[String]) -> Result<Sweeps> {
    let mut s = Sweeps::default();
    for spec in specs {
        let Some((name, range)) = spec.split_once('=') else {
            return Err(EvalError::Config(format!(
                "--sweep '{spec}': expected min-points=A:B[:STEP] or iou=A:B:STEP"
            ))
            .into());
        };
        let values = eval::parse_range(range)
            .map_err(|e| EvalError::Config(format!("--sweep '{spec}': {e}")))?;
        match name.trim() {
            "min-points" | "min_points" => {
                if values.iter().any(|v| v.fract() != 0.0 || *v < 0.0) {
                    return Err(EvalError::Config(format!(
                        "--sweep '{spec}': min points must be non-negative integers"
                    ))
                    .into());
                }
                s.min_points = Some(values.iter().map(|&v| v as usize).collect());
            }
            "iou" => {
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

fn labels(args: &Args) -> Result<Vec<String>> {
    if !args.label.is_empty() && args.label.len() != args.pred.len() {
        return Err(EvalError::Config(format!(
            "{} --label for {} --pred: give one label per run or none",
            args.label.len(),
            args.pred.len()
        ))
        .into());
    }
    if !args.label.is_empty() {
        return Ok(args.label.clone());
    }
    let stems: Vec<String> = args
        .pred
        .iter()
        .map(|p| {
            p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| p.display().to_string())
        })
        .collect();
    let unique = stems.iter().enumerate().all(|(i, s)| !stems[..i].contains(s));
    Ok(if unique { stems } else { args.pred.iter().map(|p| p.display().to_string()).collect() })
}

fn run(args: Args) -> Result<()> {
    let mut cfg = EvalConfig::for_protocol(args.protocol);
    if let Some(m) = args.min_points {
        cfg.min_points = m;
    }
    if let Some(t) = args.iou {
        cfg.iou_threshold = t;
    }
    cfg.validate()?;
    let sweeps = parse_sweeps(&args.sweep)?;
    if args.pred.is_empty() {
        return Err(EvalError::Config(
            "--pred is required (a replay MCAP holding GT and tracks in one file is not supported by this build yet)"
                .into(),
        )
        .into());
    }
    let labels = labels(&args)?;
    let mut gt = load_gt(&args.gt)?;
    if !args.clip.is_empty() {
        for c in &args.clip {
            if !gt.sequences.contains_key(c) {
                return Err(input_error(&args.gt, format!("no clip '{c}' in the ground truth")));
            }
        }
        gt.retain_sequences(&args.clip);
    }
    let (mp_sweep, iou_sweep) = if args.out.is_some() {
        (
            Some(sweeps.min_points.clone().unwrap_or_else(|| (1..=10).collect())),
            Some(sweeps.iou.clone().unwrap_or_else(|| {
                eval::parse_range("0.05:0.95:0.05").unwrap_or_default()
            })),
        )
    } else {
        (sweeps.min_points.clone(), sweeps.iou.clone())
    };

    let mut rc = ReportConfig::new(
        cfg.clone(),
        args.gt.display().to_string(),
        args.pred.iter().map(|p| p.display().to_string()).collect(),
        labels.clone(),
    );
    rc.clips = (!args.clip.is_empty()).then(|| args.clip.clone());
    rc.sweep_min_points = mp_sweep.clone();
    rc.sweep_iou = iou_sweep.clone();

    let pb = ratrack::util::progress_bar(args.pred.len() as u64, "evaluating");
    let mut runs = Vec::new();
    for (path, label) in args.pred.iter().zip(&labels) {
        pb.set_message(label.clone());
        let mut pred = load_pred(path)?;
        let unknown: Vec<&String> =
            pred.sequences.keys().filter(|k| !gt.sequences.contains_key(*k)).collect();
        if !unknown.is_empty() && args.clip.is_empty() {
            eprintln!(
                "ratrack-eval: warning: {}: sequences not in the ground truth are ignored: {}",
                path.display(),
                unknown.iter().map(|s| s.as_str()).collect::<Vec<_>>().join(", ")
            );
        }
        if !args.clip.is_empty() {
            pred.retain_sequences(&args.clip);
        }
        let result = eval::evaluate(&gt, &pred, &cfg)?;
        let sweep_min_points = match &mp_sweep {
            Some(v) => eval::sweep_grid(&gt, &pred, &cfg, v, &[cfg.iou_threshold])?,
            None => Vec::new(),
        };
        let sweep_iou = match &iou_sweep {
            Some(v) => eval::sweep_grid(&gt, &pred, &cfg, &[cfg.min_points], v)?,
            None => Vec::new(),
        };
        runs.push(RunReport { label: label.clone(), result, sweep_min_points, sweep_iou });
        pb.inc(1);
    }
    pb.finish_and_clear();
    let rep = Report { config: rc, runs };
    if let Some(dir) = &args.out {
        let files = report::write_dir(dir, &rep)
            .with_context(|| format!("writing the report to {}", dir.display()))?;
        eprintln!("ratrack-eval: wrote {} files to {}", files.len(), dir.display());
    }
    if args.json {
        print!("{}", report::json_text(&rep));
    } else if args.out.is_none() {
        print!("{}", report::text_summary(&rep));
    }
    if rep.runs.iter().all(|r| r.result.all_counts.n_gt == 0) {
        eprintln!(
            "ratrack-eval: warning: the ground truth has no valid object (min points {}): MOTA and MODA are undefined",
            cfg.min_points
        );
    }
    Ok(())
}
