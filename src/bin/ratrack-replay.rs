//! `ratrack-replay`: replay a ratrack MCAP log through a tracker (see `ratrack::pipeline::replay`).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Parser;
use ratrack::cli::{self, UsageError, VerbosityFlags};
use ratrack::pipeline::replay::{replay, ReplayOptions};
use ratrack::tracker::config::{
    AffinityCentroid, InputVelocity, NetFirstFrame, SegmentationMethod, TemporalFeature,
};
use ratrack::tracker::config::{
    ManagementMode, MatcherKind, NetDbscanFeatures, TrackerConfig, TrackerKind, VelocitySource,
};

// mimalloc: the Rerun SDK and the evaluation allocate many small, short-lived buffers from
// several threads, where glibc's malloc spent a fifth of a `--rerun` replay (see Cargo.toml).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// Replay a ratrack MCAP log (from vod2mcap) frame by frame through a tracker, and write the
/// tracker output as an MCAP (input channels + /ratrack/* channels), as RaTrack-format result
/// files and/or as a Rerun recording.
#[derive(Debug, Parser)]
#[command(
    name = "ratrack-replay",
    version,
    after_help = "Examples:\n  ratrack-replay logs/delft_1.mcap --out out/delft_1.mcap --results results --rerun out.rrd\n  \
                  ratrack-replay logs/delft_1.mcap --config tracker.toml --matcher hungarian --results results\n  \
                  ratrack-replay --print-config > tracker.toml\n\nOpen the recording with `rerun out.rrd`."
)]
struct Args {
    /// Input ratrack MCAP log (one clip, as written by vod2mcap).
    #[arg(value_name = "INPUT.mcap", required_unless_present = "print_config")]
    input: Option<PathBuf>,
    /// Tracker: classical (no weights) or ratrack (the RaTrack network, needs --weights).
    #[arg(long, value_enum, default_value_t = TrackerKind::Classical)]
    tracker: TrackerKind,
    /// Weights for --tracker ratrack or --segmentation network (.safetensors or the original .t7).
    #[arg(long, value_name = "FILE")]
    weights: Option<PathBuf>,
    /// Tracker configuration (TOML; missing keys take defaults; see --print-config).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// The training config of the weights (their run's config.toml, or the shipped model's):
    /// its [model] table sets network.input_velocity, temporal_feature, affinity_centroid and
    /// moving_threshold, so the network runs as it was trained (flags below still override)
    #[arg(long, value_name = "TRAIN.toml")]
    model_config: Option<PathBuf>,
    /// Output MCAP: the input plus /ratrack/segmentation, /ratrack/tracks, /ratrack/config, /ratrack/scene.
    #[arg(long, value_name = "OUT.mcap")]
    out: Option<PathBuf>,
    /// RaTrack-format result files DIR/<clip>/<frame:05>.txt.
    #[arg(long, value_name = "DIR")]
    results: Option<PathBuf>,
    /// Rerun recording (.rrd, rerun 0.36.3), with its default layout; on a log with labels it
    /// also marks each frame's false positives, missed objects and id switches (ratrack-eval's
    /// standard protocol, every track kept).
    #[arg(long, value_name = "OUT.rrd")]
    rerun: Option<PathBuf>,
    /// Leave the evaluation markers out of the --rerun recording.
    #[arg(long, requires = "rerun")]
    no_eval_gt: bool,
    /// Print the effective configuration as TOML and exit.
    #[arg(long)]
    print_config: bool,

    // Overrides of the most-tuned config keys (applied after --config).
    /// segmentation.method: the classical tracker's motion segmentation, doppler or network
    /// (the RaTrack network's classifier, needs --weights; its [network] section applies)
    #[arg(long, value_enum, value_name = "METHOD")]
    segmentation: Option<SegmentationMethod>,
    /// segmentation.moving_threshold_mps
    #[arg(long, value_name = "M/S")]
    moving_threshold: Option<f64>,
    /// segmentation.velocity_source
    #[arg(long, value_enum)]
    velocity_source: Option<VelocitySource>,
    /// clustering.eps
    #[arg(long)]
    eps: Option<f64>,
    /// clustering.min_samples
    #[arg(long)]
    min_samples: Option<usize>,
    /// clustering.velocity_weight
    #[arg(long)]
    velocity_weight: Option<f64>,
    /// association.matcher
    #[arg(long, value_enum)]
    matcher: Option<MatcherKind>,
    /// association.gate_distance_m
    #[arg(long, value_name = "M")]
    gate_distance: Option<f64>,
    /// association.min_affinity
    #[arg(long)]
    min_affinity: Option<f64>,
    /// management.mode
    #[arg(long, value_enum)]
    management: Option<ManagementMode>,
    /// management.max_age
    #[arg(long)]
    max_age: Option<u32>,
    /// management.min_hits
    #[arg(long)]
    min_hits: Option<u32>,
    /// network.reuse_backbone: reuse the previous frame's backbone pass (identical numbers;
    /// the default)
    #[arg(long)]
    reuse_backbone: bool,
    /// network.reuse_backbone = false: recompute the previous frame's backbone pass, as the
    /// original does (same results, slower)
    #[arg(long, conflicts_with = "reuse_backbone")]
    no_reuse_backbone: bool,
    /// network.dbscan_features: the original slice, or the corrected (RCS, v_r) one
    #[arg(long, value_enum)]
    dbscan_features: Option<NetDbscanFeatures>,
    /// network.allow_partial: accept weights with missing/unexpected/mis-shaped keys when every
    /// tensor the forward pass uses is there
    #[arg(long)]
    allow_partial: bool,
    /// network.input_velocity: the network's v_r input, raw (the original's) or compensated;
    /// use the one the weights were trained with
    #[arg(long, value_enum)]
    input_velocity: Option<InputVelocity>,
    /// network.temporal_feature: where the GRU output enters the flow head, original or
    /// after-norm; use the one the weights were trained with
    #[arg(long, value_enum)]
    temporal_feature: Option<TemporalFeature>,
    /// network.affinity_centroid: which centroid of a current object the affinity compares,
    /// current (the original's) or warped (that of pc1 + flow, in the previous frame)
    #[arg(long, value_enum)]
    affinity_centroid: Option<AffinityCentroid>,
    /// network.moving_threshold: a point is moving iff the network's score is above this
    /// (0.5, the original's, by default); use the value the weights' run calibrated
    #[arg(long, value_name = "SCORE")]
    net_moving_threshold: Option<f64>,
    /// network.absorb_radius_m: points in no cluster within this distance of a cluster's
    /// points join it (the classical clusterer's absorb rule, in metres weighted by
    /// clustering.position_weights); 0 (the default) is the original
    #[arg(long, value_name = "M")]
    net_absorb_radius: Option<f64>,
    /// network.first_frame: a clip's first frame, skip (the original's: no result) or
    /// self-pair (a step with the frame as its own previous frame)
    #[arg(long, value_enum, value_name = "MODE")]
    net_first_frame: Option<NetFirstFrame>,
    /// network.split_merged: split a cluster that covers the predictions of several confirmed
    /// tracks by nearest prediction (the classical tracker's id-keeping split)
    #[arg(long)]
    net_split_merged: bool,
    /// network.threads: the network's threads (0 = RAYON_NUM_THREADS when set, else the
    /// cores other processes leave idle); the results are the same bytes on any number
    #[arg(long, value_name = "N")]
    threads: Option<usize>,
    #[command(flatten)]
    verbosity: VerbosityFlags,
}

#[cfg(feature = "candle")]
fn model_config(path: &std::path::Path, c: &mut TrackerConfig) -> anyhow::Result<()> {
    ratrack::train::run::read_config(path)?
        .model
        .apply_to(&mut c.network);
    Ok(())
}

#[cfg(not(feature = "candle"))]
fn model_config(_: &std::path::Path, _: &mut TrackerConfig) -> anyhow::Result<()> {
    Err(UsageError(
        "--model-config: this build has no RaTrack network (cargo feature `candle`)".into(),
    )
    .into())
}

fn config(a: &Args) -> anyhow::Result<TrackerConfig> {
    let mut c = match &a.config {
        Some(p) => TrackerConfig::from_toml_file(p)?,
        // The network runs the original's track rules unless asked otherwise (--management
        // coasting): coasting is an option beyond the original, off for parity.
        None if a.tracker == TrackerKind::Ratrack => TrackerConfig::ratrack_rules(),
        None => TrackerConfig::default(),
    };
    c.tracker = a.tracker;
    if let Some(p) = &a.model_config {
        model_config(p, &mut c)?;
    }
    macro_rules! set {
        ($flag:expr, $field:expr) => {
            if let Some(v) = $flag {
                $field = v;
            }
        };
    }
    set!(a.segmentation, c.segmentation.method);
    set!(a.moving_threshold, c.segmentation.moving_threshold_mps);
    set!(a.velocity_source, c.segmentation.velocity_source);
    set!(a.eps, c.clustering.eps);
    set!(a.min_samples, c.clustering.min_samples);
    set!(a.velocity_weight, c.clustering.velocity_weight);
    set!(a.matcher, c.association.matcher);
    set!(a.gate_distance, c.association.gate_distance_m);
    set!(a.min_affinity, c.association.min_affinity);
    set!(a.management, c.management.mode);
    set!(a.max_age, c.management.max_age);
    set!(a.min_hits, c.management.min_hits);
    set!(a.dbscan_features, c.network.dbscan_features);
    set!(a.input_velocity, c.network.input_velocity);
    set!(a.temporal_feature, c.network.temporal_feature);
    set!(a.affinity_centroid, c.network.affinity_centroid);
    set!(a.net_moving_threshold, c.network.moving_threshold);
    set!(a.net_absorb_radius, c.network.absorb_radius_m);
    set!(a.net_first_frame, c.network.first_frame);
    set!(a.threads, c.network.threads);
    c.network.reuse_backbone =
        (c.network.reuse_backbone || a.reuse_backbone) && !a.no_reuse_backbone;
    c.network.allow_partial |= a.allow_partial;
    c.network.split_merged |= a.net_split_merged;
    // An invalid configuration is bad input (exit 2), like a flag clap refuses.
    c.validate().map_err(|m| {
        UsageError(format!(
            "invalid tracker config (after command-line flags): {m}"
        ))
    })?;
    Ok(c)
}

fn run(a: Args) -> anyhow::Result<()> {
    let cfg = config(&a)?;
    if a.print_config {
        print!("{}", cfg.to_toml_string());
        return Ok(());
    }
    let input = a.input.clone().context("missing INPUT.mcap")?;
    if a.out.is_none() && a.results.is_none() && a.rerun.is_none() {
        cli::warn(
            TOOL,
            "no --out, --results or --rerun given: the replay only prints a summary",
        );
    }
    {
        use ratrack::util::{check_output_paths, OutputKind};
        let mut inputs = vec![("INPUT", input.as_path())];
        inputs.extend(a.weights.as_deref().map(|p| ("--weights", p)));
        inputs.extend(a.config.as_deref().map(|p| ("--config", p)));
        inputs.extend(a.model_config.as_deref().map(|p| ("--model-config", p)));
        let mut outputs = Vec::new();
        outputs.extend(a.out.as_deref().map(|p| ("--out", p, OutputKind::File)));
        outputs.extend(a.rerun.as_deref().map(|p| ("--rerun", p, OutputKind::File)));
        // --results DIR only gains DIR/<clip>/ (replaced whole) and the config echo: an input
        // elsewhere in DIR is safe, so DIR counts as a file here; the clip directory is checked
        // by the replay once the clip name is known.
        outputs.extend(
            a.results
                .as_deref()
                .map(|p| ("--results", p, OutputKind::File)),
        );
        check_output_paths(&inputs, &outputs).map_err(UsageError)?;
    }
    cli::detail(format!(
        "{TOOL}: tracker configuration:\n{}",
        cfg.to_toml_string()
    ));
    let started = std::time::Instant::now();
    let opts = ReplayOptions {
        input,
        tracker: a.tracker,
        weights: a.weights.clone(),
        config: cfg,
        out: a.out.clone(),
        results: a.results.clone(),
        rerun: a.rerun.clone(),
        no_eval_markers: a.no_eval_gt,
        progress: true,
    };
    let s = replay(&opts)?;
    if let Some(t) = &s.truncation {
        cli::warn(TOOL, t);
    }
    cli::info(format!(
        "{}: {} frames, {} objects, {} track ids{}",
        s.clip,
        s.frames,
        s.objects,
        s.track_ids,
        if s.frames_without_ego_motion > 0 {
            format!(
                ", {} frames without usable ego motion (Doppler estimate used)",
                s.frames_without_ego_motion
            )
        } else {
            String::new()
        }
    ));
    cli::detail(format!("{TOOL}: {:.2} s", started.elapsed().as_secs_f64()));
    Ok(())
}

const TOOL: &str = "ratrack-replay";

fn main() -> ExitCode {
    let a = Args::parse();
    a.verbosity.apply();
    ratrack::util::interrupt::install_cleanup(TOOL);
    match run(a) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => cli::fail(TOOL, &e),
    }
}
