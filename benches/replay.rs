//! End-to-end replay throughput on a 1,000-frame log (targets: >= 500 frames/s with --out and
//! --rerun; issue 12 asks >= 1,000 with --rerun). `cargo bench --bench replay`.
//!
//! Setup (not timed): `vod-synth --clips 2 --frames-per-clip 544` (delft_1 + delft_2, frame ids
//! 0..1087 contiguous), the clip table rewritten to one 1,088-frame clip, `vod2mcap --frames
//! 0..999 --out` → one 1,000-frame MCAP (~256 points per scan). Then each configuration runs
//! `ratrack::pipeline::replay::replay` (what the binary calls, minus process start-up) 5 times;
//! the median is reported. Baseline in the same run: reading the log and writing it back
//! unchanged (`LogWriter::copy_log`), i.e. the MCAP I/O every replay with --out pays anyway.

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use ratrack::log::{LogReader, LogWriter, LogWriterOptions};
use ratrack::pipeline::replay::{replay, ReplayOptions};
use ratrack::tracker::TrackerConfig;

// The binaries' allocator (src/bin/*), so that the figures are what the tools get.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn ok(exe: &str, args: &[&str]) {
    let o = Command::new(exe)
        .args(args)
        .env("RATRACK_QUIET", "1")
        .output()
        .expect(exe);
    assert!(
        o.status.success(),
        "{exe} {args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn time<F: FnMut()>(reps: usize, mut f: F) -> f64 {
    median(
        (0..reps)
            .map(|_| {
                let t = Instant::now();
                f();
                t.elapsed().as_secs_f64()
            })
            .collect(),
    )
}

fn main() {
    // `cargo bench` passes --bench; `cargo test --benches` passes nothing: run a short smoke.
    let smoke = !std::env::args().any(|a| a == "--bench");
    std::env::set_var("RATRACK_QUIET", "1");
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("vod");
    let r = root.to_str().unwrap();
    let per_clip = if smoke { "30" } else { "544" };
    ok(
        env!("CARGO_BIN_EXE_vod-synth"),
        &[
            "--out",
            r,
            "--seed",
            "1",
            "--clips",
            "2",
            "--frames-per-clip",
            per_clip,
        ],
    );
    let last = if smoke { 59 } else { 1087 };
    std::fs::write(
        root.join("ratrack_clips.csv"),
        format!("name,first,last,split\nbench_1k,00000,{last:05},train\n"),
    )
    .unwrap();
    let log = dir.path().join("bench_1k.mcap");
    let range = if smoke {
        "0..59".to_string()
    } else {
        "0..999".to_string()
    };
    ok(
        env!("CARGO_BIN_EXE_vod2mcap"),
        &[
            "--vod",
            r,
            "--frames",
            &range,
            "--out",
            log.to_str().unwrap(),
        ],
    );
    let n_frames = LogReader::open(&log).unwrap().metadata().frame_count;
    let reps = if smoke { 1 } else { 5 };
    let out = |name: &str| dir.path().join(name);

    let copy = time(reps, || {
        let rd = LogReader::open(&log).unwrap();
        let mut w = LogWriter::create(out("copy.mcap"), &LogWriterOptions::default()).unwrap();
        w.copy_log(&rd).unwrap();
        w.finish().unwrap();
    });
    let run = |o: Option<&Path>, rrd: Option<&Path>, res: Option<&Path>| {
        let opts = ReplayOptions {
            input: log.clone(),
            config: TrackerConfig::default(),
            out: o.map(Path::to_path_buf),
            rerun: rrd.map(Path::to_path_buf),
            results: res.map(Path::to_path_buf),
            ..Default::default()
        };
        let s = replay(&opts).unwrap();
        assert_eq!(s.frames, n_frames);
    };
    let t_none = time(reps, || run(None, None, None));
    let t_out = time(reps, || run(Some(&out("o.mcap")), None, None));
    let t_rrd = time(reps, || run(None, Some(&out("r.rrd")), None));
    let t_out_rrd = time(reps, || {
        run(Some(&out("o.mcap")), Some(&out("o.rrd")), None)
    });
    let t_all = time(reps, || {
        run(
            Some(&out("o.mcap")),
            Some(&out("o.rrd")),
            Some(&out("results")),
        )
    });

    let fps = |t: f64| n_frames as f64 / t;
    println!("replay of a {n_frames}-frame log (median of {reps}):");
    let rows = [
        ("baseline: read + copy the MCAP (no tracker)", copy),
        ("replay, no outputs (read + track)", t_none),
        ("replay --out", t_out),
        ("replay --rerun", t_rrd),
        ("replay --out --rerun", t_out_rrd),
        ("replay --out --rerun --results", t_all),
    ];
    for (name, t) in rows {
        println!(
            "  {name:<46} {:>8.1} frames/s  {:>7.3} s  {:>5.2}x baseline time",
            fps(t),
            t,
            t / copy
        );
    }
    if smoke {
        println!("(smoke run under `cargo test`: unoptimised, 60 frames; run `cargo bench --bench replay` for figures)");
    } else {
        println!(
            "target: replay --out --rerun >= 500 frames/s: {}",
            if fps(t_out_rrd) >= 500.0 {
                "met"
            } else {
                "NOT met"
            }
        );
        println!(
            "target: replay --rerun >= 1,000 frames/s: {}",
            if fps(t_rrd) >= 1000.0 {
                "met"
            } else {
                "NOT met"
            }
        );
    }
}
