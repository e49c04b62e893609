//! `ratrack-train`: train the RaTrack network, or check the training step against a golden
//! training set of the original code.
//!
//! ```text
//! ratrack-train --vod ROOT | --logs DIR --out RUN_DIR [--config train.toml | --schedule paper|ratrack2024]
//! ratrack-train --resume RUN_DIR
//! ratrack-train --print-config [--schedule ratrack2024] > train.toml
//! ratrack-train check --golden DIR [--forward DIR]
//! ```
//!
//! Exit codes: 0 success; 2 usage error; 3 unreadable input or unwritable output; 4 `check`:
//! a quantity above its tolerance (an integer field at any step, a float at step 1).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};
use ratrack::train::golden::{compare, failures, format_table, run, summary, GoldenTrainSet};

const EXIT_ERROR: u8 = 3;
const EXIT_PARITY: u8 = 4;

#[derive(Parser)]
#[command(
    name = "ratrack-train",
    version,
    about = "Train the RaTrack network (Track4D) and check the training step against the original",
    after_help = "Exit codes: 0 ok, 2 usage error, 3 unreadable input or unwritable output, \
                  4 check: a quantity above its tolerance."
)]
#[command(args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    train: TrainArgs,
}

#[derive(Args)]
struct TrainArgs {
    /// VoD root (real or vod-synth) to train on (train split; validation on the val split).
    #[arg(long, conflicts_with_all = ["resume", "logs"])]
    vod: Option<PathBuf>,
    /// Or a directory of vod2mcap logs (one clip per .mcap; split from the log's metadata).
    #[arg(long, conflicts_with = "resume")]
    logs: Option<PathBuf>,
    /// Run directory (created; must not hold a run yet).
    #[arg(long, conflicts_with = "resume")]
    out: Option<PathBuf>,
    /// Training configuration (TOML, see --print-config); default: the --schedule preset.
    #[arg(long, conflicts_with = "resume")]
    config: Option<PathBuf>,
    /// Preset: `paper` (two stages, 16 + 8 epochs, standard GT) or `ratrack2024` (the
    /// original code's configuration and GT rules).
    #[arg(long, default_value = "paper")]
    schedule: String,
    /// Initial weights (checkpoint) instead of the seeded PyTorch-style initialisation.
    #[arg(long, conflicts_with = "resume")]
    init: Option<PathBuf>,
    /// Continue the run in this directory from its last finished epoch.
    #[arg(long)]
    resume: Option<PathBuf>,
    /// Stop after this many epochs (the run stays resumable).
    #[arg(long)]
    epochs_this_run: Option<usize>,
    /// Print the configuration (preset or --config) as TOML and exit.
    #[arg(long)]
    print_config: bool,
}

#[derive(Subcommand)]
enum Command {
    /// Run a golden training set (train.json, train.safetensors, stage2_start.safetensors,
    /// frames.safetensors) through the port's training step and print the worst deviation
    /// per quantity against its tolerance.
    Check(CheckArgs),
}

#[derive(Args)]
struct CheckArgs {
    /// Golden training set in the layout of tests/fixtures/ratrack-train.
    #[arg(long)]
    golden: PathBuf,
    /// The forward set holding its weights (weights.safetensors or weights.t7); default: the
    /// sibling directory `ratrack-forward`.
    #[arg(long)]
    forward: Option<PathBuf>,
    /// Accept step-1 deviations up to this multiple of the tolerance (1 = the set's rule).
    #[arg(long, default_value_t = 1.0)]
    max_ratio: f64,
    /// Print every step's table, not only the worst per quantity.
    #[arg(long)]
    all: bool,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Some(Command::Check(a)) => check(&a),
        None => train(&cli.train),
    }
}

fn train(a: &TrainArgs) -> ExitCode {
    use ratrack::train::config::TrainConfig;
    use ratrack::train::run::{resume, train, DataSource, RunOptions};
    let progress = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let result = (|| -> anyhow::Result<Option<ratrack::train::run::RunSummary>> {
        let config = match &a.config {
            Some(p) => TrainConfig::from_toml(&std::fs::read_to_string(p)?)
                .map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?,
            None => TrainConfig::by_name(&a.schedule)
                .ok_or_else(|| anyhow::anyhow!("--schedule: unknown preset '{}' (paper, ratrack2024)", a.schedule))?,
        };
        if a.print_config {
            print!("{}", config.to_toml());
            return Ok(None);
        }
        if let Some(dir) = &a.resume {
            return Ok(Some(resume(dir, a.epochs_this_run, progress)?));
        }
        let source = match (&a.vod, &a.logs) {
            (Some(v), _) => DataSource::Vod(v.clone()),
            (None, Some(l)) => DataSource::Logs(l.clone()),
            _ => anyhow::bail!("give --vod ROOT or --logs DIR, and --out RUN_DIR (or --resume RUN_DIR, or the check subcommand)"),
        };
        let Some(out) = &a.out else {
            anyhow::bail!("give --out RUN_DIR");
        };
        Ok(Some(train(&RunOptions {
            source,
            out: out.clone(),
            config,
            init_weights: a.init.clone(),
            epochs_this_run: a.epochs_this_run,
            progress,
        })?))
    })();
    match result {
        Ok(None) => ExitCode::SUCCESS,
        Ok(Some(s)) => {
            for e in &s.epochs {
                println!(
                    "epoch {:>3} {:<12} lr {:.3e}  loss {:.4} (seg {:.4} flow {:.4} tracking {:.4})  val F1 {:.3} EPE {:.3} m",
                    e.epoch, e.stage, e.lr, e.loss, e.seg, e.flow, e.tracking, e.val_f1, e.val_epe
                );
            }
            println!("{}", if s.finished { "finished" } else { "stopped (resumable with --resume)" });
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("ratrack-train: {e:#}");
            ExitCode::from(EXIT_ERROR)
        }
    }
}

fn check(a: &CheckArgs) -> ExitCode {
    let forward = a.forward.clone().unwrap_or_else(|| {
        a.golden
            .parent()
            .map(|p| p.join("ratrack-forward"))
            .unwrap_or_else(|| PathBuf::from("ratrack-forward"))
    });
    let result = (|| -> anyhow::Result<_> {
        let set = GoldenTrainSet::load(&a.golden, &forward)?;
        let recs = run(&set)?;
        Ok(compare(&set, &recs)?)
    })();
    let rows = match result {
        Ok(r) => r,
        Err(e) => {
            eprintln!("ratrack-train check: {e:#}");
            return ExitCode::from(EXIT_ERROR);
        }
    };
    if a.all {
        println!("{}", format_table(&rows));
    }
    print!("{}", summary(&rows));
    let bad = failures(&rows, a.max_ratio);
    if bad.is_empty() {
        println!("ok: every integer field exact, every step-1 quantity within {}x its tolerance", a.max_ratio);
        ExitCode::SUCCESS
    } else {
        for r in &bad {
            eprintln!(
                "above tolerance: {}.{} {} ({:.3e} > {:.3e}, ratio {:.2}) {}",
                r.stage, r.step, r.name, r.worst, r.tol, r.ratio, r.detail
            );
        }
        ExitCode::from(EXIT_PARITY)
    }
}
