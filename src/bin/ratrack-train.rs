//! `ratrack-train`: train the RaTrack network, or check the training step against a golden
//! training set of the original code.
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
struct Cli {
    #[command(subcommand)]
    command: Command,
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
    /// Golden training set in the layout of shared/golden/ratrack-train.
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
        Command::Check(a) => check(&a),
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
