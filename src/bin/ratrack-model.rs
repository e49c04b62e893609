//! `ratrack-model`: inspect and convert RaTrack checkpoints, and check the network port
//! against a golden forward set.
//!
//! Exit codes: 0 success; 1 the file does not match the Track4D architecture; 2 usage error;
//! 3 the file cannot be read, is corrupt or the output cannot be written; 4 `check`: some
//! tensor is above its tolerance.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};
use ratrack::model::arch::Architecture;
use ratrack::model::golden::{compare, format_table, GoldenSet};
use ratrack::model::weights::{convert_to_safetensors, WeightStore, WeightsError};
use ratrack::model::{ModelError, NetOptions, RatrackNet};

const EXIT_MISMATCH: u8 = 1;
const EXIT_ERROR: u8 = 3;
const EXIT_PARITY: u8 = 4;

#[derive(Parser)]
#[command(
    name = "ratrack-model",
    version,
    about = "Inspect and convert RaTrack (Track4D) checkpoints",
    after_help = "Exit codes: 0 ok, 1 architecture mismatch, 2 usage error, 3 unreadable or corrupt \
                  input, or output not written, 4 check: a tensor above its tolerance."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// List a weight file's tensors (key, shape, dtype) and check them against Track4D.
    Inspect(InspectArgs),
    /// Convert a checkpoint (PyTorch .t7/.pth zip, or safetensors) to safetensors.
    Convert(ConvertArgs),
    /// Run a golden forward set (frames.safetensors, expected*.safetensors, expected.json)
    /// through the network and print the max error per tensor against its tolerance.
    Check(CheckArgs),
}

#[derive(Args)]
struct CheckArgs {
    /// Weights (PyTorch zip-pickle or safetensors).
    #[arg(long)]
    weights: PathBuf,
    /// Golden directory in the layout of shared/golden/ratrack-forward.
    #[arg(long)]
    golden: PathBuf,
    /// Run even if the weights have missing, unexpected or mis-shaped keys.
    #[arg(long)]
    allow_partial: bool,
}

#[derive(Args)]
struct InspectArgs {
    /// PyTorch zip-pickle state_dict (e.g. model.last.t7) or safetensors file.
    file: PathBuf,
}

#[derive(Args)]
struct ConvertArgs {
    /// Input checkpoint (format detected by content).
    input: PathBuf,
    /// Output safetensors file (written atomically).
    output: PathBuf,
    /// Convert even if keys are missing, unexpected or mis-shaped (they are listed as warnings).
    #[arg(long)]
    allow_partial: bool,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let arch = Architecture::track4d();
    let result = match cli.command {
        Command::Inspect(a) => inspect(&a, &arch),
        Command::Convert(a) => convert(&a, &arch),
        Command::Check(a) => return check(&a),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("ratrack-model: error: {e}");
            ExitCode::from(match e {
                WeightsError::ArchMismatch { .. } => EXIT_MISMATCH,
                _ => EXIT_ERROR,
            })
        }
    }
}

/// Write to stdout; a closed pipe (`ratrack-model inspect F | head`) is not an error.
fn emit(text: &str) -> Result<(), WeightsError> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(WeightsError::Write {
            path: "<stdout>".into(),
            reason: e.to_string(),
        }),
        _ => Ok(()),
    }
}

fn inspect(args: &InspectArgs, arch: &Architecture) -> Result<ExitCode, WeightsError> {
    let store = WeightStore::load(&args.file)?;
    let report = store.check(arch);
    let mut text = store.listing(arch);
    for p in report.problems() {
        text += &format!("{p}\n");
    }
    text += &format!("{}\n", report.summary());
    emit(&text)?;
    Ok(if report.is_ok() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(EXIT_MISMATCH)
    })
}

fn convert(args: &ConvertArgs, arch: &Architecture) -> Result<ExitCode, WeightsError> {
    let done = convert_to_safetensors(&args.input, &args.output, arch, args.allow_partial)?;
    for p in done.report.problems() {
        eprintln!("ratrack-model: warning: {}: {p}", args.input.display());
    }
    emit(&format!(
        "{} ({}, {} tensors) -> {} (safetensors, {} bytes); {}\n",
        args.input.display(),
        done.input_format,
        done.tensors,
        args.output.display(),
        done.bytes_written,
        done.report.summary()
    ))?;
    Ok(ExitCode::SUCCESS)
}

fn check(args: &CheckArgs) -> ExitCode {
    match run_check(args) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("ratrack-model: error: {e}");
            ExitCode::from(match e {
                ModelError::Weights(WeightsError::ArchMismatch { .. }) => EXIT_MISMATCH,
                _ => EXIT_ERROR,
            })
        }
    }
}

fn run_check(args: &CheckArgs) -> Result<ExitCode, ModelError> {
    let set = GoldenSet::load(&args.golden)?;
    let net = RatrackNet::from_weights_partial(&args.weights, NetOptions::default(), args.allow_partial)?;
    let run = set.run(&net)?;
    let rows = compare(&set, &run)?;
    let failed = rows.iter().filter(|r| !r.pass).count();
    let mut text = format_table(&rows);
    text += &format!(
        "{} comparisons over {} steps: {}\n",
        rows.len(),
        set.frames.len() - 1,
        if failed == 0 { "all within tolerance".to_string() } else { format!("{failed} above tolerance") }
    );
    emit(&text)?;
    Ok(if failed == 0 { ExitCode::SUCCESS } else { ExitCode::from(EXIT_PARITY) })
}
