//! `ratrack-model`: inspect and convert RaTrack checkpoints, and check the network port
//! against a golden forward set.
//!
//! `convert INPUT OUTPUT` reads either format (detected by content) and writes the format the
//! output's extension names: `.t7`, `.pth` or `.pt` the original PyTorch zip-pickle
//! (`torch.save(state_dict)`), anything else safetensors; `--to t7|safetensors` overrides it.
//!
//! Exit codes (`ratrack::cli`): 0 success; 1 a check found a difference (`inspect`: the file
//! does not match the Track4D architecture; `check`: some tensor above its tolerance) or the
//! output cannot be written; 2 usage or bad input (an unreadable or corrupt checkpoint, a
//! non-finite tensor, `convert` onto its own input, `convert`/`check` of weights that do not
//! match the architecture without --allow-partial).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand, ValueEnum};
use ratrack::cli::{self, VerbosityFlags};
use ratrack::model::arch::Architecture;
use ratrack::model::golden::{compare, format_table, GoldenSet};
use ratrack::model::weights::{
    average_checkpoints, convert_checkpoint, OutputFormat, WeightStore, WeightsError,
};
use ratrack::model::{ModelError, NetOptions, RatrackNet};

// mimalloc: the Rerun SDK and the evaluation allocate many small, short-lived buffers from
// several threads, where glibc's malloc spent a fifth of a `--rerun` replay (see Cargo.toml).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

const TOOL: &str = "ratrack-model";
/// `inspect`: the file does not match the architecture; `check`: a tensor above tolerance.
const EXIT_DIFFERENCE: u8 = 1;

#[derive(Parser)]
#[command(
    name = "ratrack-model",
    version,
    about = "Inspect, convert and average RaTrack (Track4D) checkpoints",
    after_help = "Exit codes: 0 ok; 1 a check found a difference (inspect: architecture mismatch; \
                  check: a tensor above its tolerance) or an output could not be written; 2 usage \
                  or bad input (unreadable, corrupt or non-finite checkpoint, convert or average \
                  onto an input, convert/check/average of mismatched weights without \
                  --allow-partial, average of one checkpoint or of checkpoints that differ in \
                  keys, shapes or dtypes)."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    #[command(flatten)]
    verbosity: VerbosityFlags,
}

#[derive(Subcommand)]
enum Command {
    /// List a weight file's tensors (key, shape, dtype) and check them against Track4D.
    Inspect(InspectArgs),
    /// Convert a checkpoint (PyTorch .t7/.pth zip, or safetensors) to safetensors or to the
    /// original PyTorch zip-pickle format, chosen by the output's extension.
    Convert(ConvertArgs),
    /// Run a golden forward set (frames.safetensors, expected*.safetensors, expected.json)
    /// through the network and print the max error per tensor against its tolerance.
    Check(CheckArgs),
    /// Average two or more checkpoints of one training trajectory (element-wise mean of every
    /// floating-point tensor, BatchNorm running statistics included; integer buffers take the
    /// largest value) into one file.
    Average(AverageArgs),
}

#[derive(Args)]
#[command(
    after_help = "Meant for the end points of consecutive runs or epochs of one training (each \
                  started from the weights before it): averaging them removes much of the noise \
                  of single-pair steps. Averaging independently trained networks gives nonsense. \
                  The BatchNorm running statistics are averaged too, which only approximates \
                  what the averaged network would measure, so validate the result \
                  (ratrack-train validate). The output format follows --out's extension as for \
                  convert; the same inputs give the same bytes."
)]
struct AverageArgs {
    /// Checkpoints to average (two or more; PyTorch zip-pickle or safetensors).
    #[arg(required = true, num_args = 2..)]
    inputs: Vec<PathBuf>,
    /// Output file (written atomically; must not be an input).
    #[arg(long, short)]
    out: PathBuf,
    /// Output format, instead of the one --out's extension names.
    #[arg(long, value_enum, value_name = "FORMAT")]
    to: Option<ToFormat>,
    /// Average even if keys are missing, unexpected or mis-shaped against Track4D (every input
    /// must still have the same keys and shapes as the others).
    #[arg(long)]
    allow_partial: bool,
}

#[derive(Args)]
struct CheckArgs {
    /// Weights (PyTorch zip-pickle or safetensors).
    #[arg(long)]
    weights: PathBuf,
    /// Golden directory in the layout of tests/fixtures/ratrack-forward.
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

/// `convert --to`.
#[derive(Clone, Copy, ValueEnum)]
enum ToFormat {
    /// PyTorch zip-pickle state dict, as `torch.save(state_dict)` writes it (the original .t7).
    T7,
    /// safetensors.
    Safetensors,
}

#[derive(Args)]
#[command(
    after_help = "The output format follows OUTPUT's extension: .t7, .pth or .pt (any case) \
                        write the PyTorch zip-pickle format of the original model.last.t7, anything \
                        else (.safetensors, no extension, ...) writes safetensors. --to overrides it. \
                        What is written is read back and compared bitwise with the input first."
)]
struct ConvertArgs {
    /// Input checkpoint (format detected by content).
    input: PathBuf,
    /// Output file (written atomically; must not be the input).
    output: PathBuf,
    /// Output format, instead of the one OUTPUT's extension names.
    #[arg(long, value_enum, value_name = "FORMAT")]
    to: Option<ToFormat>,
    /// Convert even if keys are missing, unexpected or mis-shaped (they are listed as warnings).
    #[arg(long)]
    allow_partial: bool,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    cli.verbosity.apply();
    ratrack::util::interrupt::install_cleanup(TOOL);
    let arch = Architecture::track4d();
    let result = match cli.command {
        Command::Inspect(a) => inspect(&a, &arch),
        Command::Convert(a) => convert(&a, &arch),
        Command::Check(a) => return check(&a),
        Command::Average(a) => average(&a, &arch),
    };
    match result {
        Ok(code) => code,
        Err(e) => cli::fail(TOOL, &e.into()),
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
        ExitCode::from(EXIT_DIFFERENCE)
    })
}

/// `--to`, else the format `path`'s extension names.
fn output_format(to: Option<ToFormat>, path: &std::path::Path) -> OutputFormat {
    match to {
        Some(ToFormat::T7) => OutputFormat::T7,
        Some(ToFormat::Safetensors) => OutputFormat::SafeTensors,
        None => OutputFormat::for_path(path),
    }
}

fn convert(args: &ConvertArgs, arch: &Architecture) -> Result<ExitCode, WeightsError> {
    let format = output_format(args.to, &args.output);
    let done = convert_checkpoint(&args.input, &args.output, format, arch, args.allow_partial)?;
    for p in done.report.problems() {
        cli::warn(TOOL, format_args!("{}: {p}", args.input.display()));
    }
    emit(&format!(
        "{} ({}, {} tensors) -> {} ({}, {} bytes); {}\n",
        args.input.display(),
        done.input_format,
        done.tensors,
        args.output.display(),
        done.output_format,
        done.bytes_written,
        done.report.summary()
    ))?;
    Ok(ExitCode::SUCCESS)
}

fn average(args: &AverageArgs, arch: &Architecture) -> Result<ExitCode, WeightsError> {
    let format = output_format(args.to, &args.out);
    let done = average_checkpoints(&args.inputs, &args.out, format, arch, args.allow_partial)?;
    for p in done.report.problems() {
        cli::warn(TOOL, format_args!("{}: {p}", args.inputs[0].display()));
    }
    emit(&format!(
        "mean of {} checkpoints ({} tensors, {} averaged, {} integer buffers at their maximum) \
         -> {} ({}, {} bytes)\n",
        done.inputs,
        done.tensors,
        done.averaged,
        done.tensors - done.averaged,
        args.out.display(),
        done.output_format,
        done.bytes_written,
    ))?;
    Ok(ExitCode::SUCCESS)
}

fn check(args: &CheckArgs) -> ExitCode {
    match run_check(args) {
        Ok(code) => code,
        Err(e) => cli::fail(TOOL, &e.into()),
    }
}

fn run_check(args: &CheckArgs) -> Result<ExitCode, ModelError> {
    let set = GoldenSet::load(&args.golden)?;
    let net =
        RatrackNet::from_weights_partial(&args.weights, NetOptions::default(), args.allow_partial)?;
    let run = set.run(&net)?;
    let rows = compare(&set, &run)?;
    let failed = rows.iter().filter(|r| !r.pass).count();
    let mut text = format_table(&rows);
    text += &format!(
        "{} comparisons over {} steps: {}\n",
        rows.len(),
        set.frames.len() - 1,
        if failed == 0 {
            "all within tolerance".to_string()
        } else {
            format!("{failed} above tolerance")
        }
    );
    emit(&text)?;
    Ok(if failed == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(EXIT_DIFFERENCE)
    })
}
