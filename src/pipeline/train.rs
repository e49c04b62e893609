//! The end of a training run: the trained network's tracking metrics on the val split, through
//! the same path a user takes (`vod2mcap` → `ratrack-replay --tracker ratrack` →
//! `ratrack-eval`), beside the classical tracker on the same frames.
//!
//! The val clips are converted to MCAP logs (or taken from `--logs`), replayed through both
//! trackers into a scratch directory, and evaluated with the standard protocol. The report
//! directory `RUN_DIR/tracking/` (report.md, summary.csv, metrics.json, plots) is written like
//! `ratrack-eval --out`.

use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};

use crate::dataset::select::{select, FrameSelection};
use crate::dataset::{RadarVariant, Split, VodRoot};
use crate::eval::EvalConfig;
use crate::log::{convert_and_commit, plan_jobs, ConvertOptions, OutputTarget};
use crate::pipeline::evaluate::{run as evaluate, EvalRequest};
use crate::pipeline::replay::{replay, ReplayOptions};
use crate::report::Report;
use crate::tracker::{TrackerConfig, TrackerKind};
use crate::train::run::{logs_in_split, DataSource};

fn source_label(s: &DataSource) -> String {
    match s {
        DataSource::Vod(p) => format!("VoD root {}", p.display()),
        DataSource::Logs(p) => format!("logs {}", p.display()),
    }
}

/// What [`tracking_metrics`] evaluated.
pub struct TrackingEval {
    pub report: Report,
    /// Where the report directory went.
    pub dir: PathBuf,
}

/// Replay the val split of `source` through the network with `weights` (RaTrack's track rules,
/// as `ratrack-replay --tracker ratrack`) and through the classical tracker (defaults), then
/// evaluate both (standard protocol) into `out_dir`. The network runs with the `[model]`
/// options it was trained with.
pub fn tracking_metrics(
    source: &DataSource,
    val_split: &str,
    weights: &Path,
    model: &crate::train::config::ModelConfig,
    out_dir: &Path,
) -> Result<TrackingEval> {
    let split: Split = val_split.parse().map_err(|e: String| anyhow!(e))?;
    let scratch = tempfile::tempdir().context("a scratch directory for the val replays")?;
    let logs: Vec<PathBuf> = match source {
        DataSource::Vod(root) => {
            let root = VodRoot::open(root)?;
            let sel = select(&root, &FrameSelection::Split(split), RadarVariant::Single)?;
            let dir = scratch.path().join("logs");
            let target = OutputTarget::Dir(dir);
            let jobs = plan_jobs(sel.clips, &target).map_err(|e| anyhow!(e))?;
            let opts = ConvertOptions {
                variant: RadarVariant::Single,
                source_root: root.path().display().to_string(),
                writer: Default::default(),
                prefetch: false,
            };
            convert_and_commit(&root, &jobs, &opts, &target, |_, _, _| {})?
        }
        DataSource::Logs(dir) => logs_in_split(dir, split)?
            .into_iter()
            .map(|(p, _)| p)
            .collect(),
    };
    if logs.is_empty() {
        bail!("no clip of split '{val_split}' to evaluate tracking on");
    }
    let runs = [
        ("ratrack", TrackerKind::Ratrack, Some(weights.to_path_buf())),
        ("classical", TrackerKind::Classical, None),
    ];
    let mut preds = Vec::new();
    for (label, kind, w) in &runs {
        let dir = scratch.path().join(label);
        for log in &logs {
            let mut config = match kind {
                TrackerKind::Ratrack => TrackerConfig::ratrack_rules(),
                TrackerKind::Classical | TrackerKind::Ab3dmot => TrackerConfig::default(),
            };
            config.tracker = *kind;
            model.apply_to(&mut config.network);
            let name = log
                .file_name()
                .ok_or_else(|| anyhow!("{}: no file name", log.display()))?;
            replay(&ReplayOptions {
                input: log.clone(),
                tracker: *kind,
                weights: w.clone(),
                config,
                out: Some(dir.join(name)),
                ..ReplayOptions::default()
            })
            .with_context(|| format!("replaying {} with the {label} tracker", log.display()))?;
        }
        preds.push(dir);
    }
    let req = EvalRequest {
        gt: vec![preds[0].clone()],
        pred: preds.clone(),
        labels: runs.iter().map(|r| r.0.to_string()).collect(),
        config: EvalConfig::default(),
        default_sweeps: true,
        ..EvalRequest::default()
    };
    let mut report = evaluate(&req, &mut |w| eprintln!("ratrack-train: warning: {w}"))?;
    // Name the inputs by what they are, not by the scratch directory (same run, same bytes).
    report.config.gt = format!(
        "{} (val split '{val_split}', GT of the replayed logs)",
        source_label(source)
    );
    report.config.pred = vec![
        format!(
            "ratrack-replay --tracker ratrack --weights {}",
            weights.display()
        ),
        "ratrack-replay --tracker classical".into(),
    ];
    report.config.tool = format!(
        "ratrack-train {} (end of training)",
        env!("CARGO_PKG_VERSION")
    );
    crate::report::write_dir(out_dir, &report)
        .with_context(|| format!("writing {}", out_dir.display()))?;
    Ok(TrackingEval {
        report,
        dir: out_dir.to_path_buf(),
    })
}

/// The end of a finished run in `run_dir`: [`tracking_metrics`] with its final weights
/// (`model.last.safetensors`) into `run_dir/tracking/`, and the summary table appended to the
/// run's `report.md`.
pub fn finish_run(run_dir: &Path) -> Result<TrackingEval> {
    let cfg = crate::train::run::read_config(&run_dir.join("config.toml"))?;
    let src_path = run_dir.join("source.txt");
    let source = DataSource::parse(
        &std::fs::read_to_string(&src_path).with_context(|| format!("{}", src_path.display()))?,
    )?;
    let weights = run_dir.join("model.last.safetensors");
    let t = tracking_metrics(
        &source,
        &cfg.data.val_split,
        &weights,
        &cfg.model,
        &run_dir.join("tracking"),
    )?;
    let md_path = run_dir.join("report.md");
    let mut md = std::fs::read_to_string(&md_path).unwrap_or_default();
    if let Some(i) = md.find(TRACKING_HEADING) {
        md.truncate(i);
    }
    md.push_str(TRACKING_HEADING);
    md.push_str(
        "\n\nThe final weights replayed on the val split (`ratrack-replay --tracker ratrack`, RaTrack's track \
         rules) beside the classical tracker (defaults) on the same logs, standard protocol; the whole \
         report is in [tracking/report.md](tracking/report.md).\n\n```text\n",
    );
    md.push_str(&crate::report::text_summary(&t.report));
    md.push_str("```\n");
    crate::util::write_atomic(&md_path, md.as_bytes())
        .with_context(|| format!("{}", md_path.display()))?;
    Ok(t)
}

const TRACKING_HEADING: &str = "## Tracking metrics (val split)";
