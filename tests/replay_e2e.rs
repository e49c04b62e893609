//! End to end: `vod-synth` → `vod2mcap` → `ratrack-replay --out --results --rerun`, on a
//! synthetic clip, checked against the ground truth and between the outputs.
//!
//! Tracking quality is computed honestly from the labels: for every moving ground-truth object
//! with a track id, its points in a frame are the radar points inside its box; a frame counts
//! as *tracked* when some reported track covers those points with point IoU >= 0.25 (the
//! evaluator's threshold), and the object's *main id* is the track id matched most often.
//! Riders are skipped: they share their bicycle's points, and RaTrack's evaluator merges them.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::process::{Command, Output};

mod common;

use ratrack::log::LogReader;
use ratrack::tracker::results::{parse_file, result_path};

fn run(exe: &str, args: &[&str]) -> Output {
    Command::new(exe)
        .args(args)
        .env("RATRACK_QUIET", "1")
        .output()
        .unwrap()
}

fn ok(exe: &str, args: &[&str]) {
    let o = run(exe, args);
    assert!(
        o.status.success(),
        "{exe} {args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

const REPLAY: &str = env!("CARGO_BIN_EXE_ratrack-replay");

/// Synthetic clips converted to MCAP: (tempdir, one log path per clip).
fn synthetic_logs(
    clips: u32,
    frames: u32,
    seed: u32,
) -> (tempfile::TempDir, Vec<std::path::PathBuf>) {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("vod");
    let logs = dir.path().join("logs");
    let r = root.to_str().unwrap();
    ok(
        env!("CARGO_BIN_EXE_vod-synth"),
        &[
            "--out",
            r,
            "--seed",
            &seed.to_string(),
            "--clips",
            &clips.to_string(),
            "--frames-per-clip",
            &frames.to_string(),
        ],
    );
    ok(
        env!("CARGO_BIN_EXE_vod2mcap"),
        &[
            "--vod",
            r,
            "--frames",
            "0..99999",
            "--out-dir",
            logs.to_str().unwrap(),
        ],
    );
    let mut v: Vec<_> = std::fs::read_dir(&logs)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    v.sort();
    (dir, v)
}

fn synthetic_log(frames: u32, seed: u32) -> (tempfile::TempDir, std::path::PathBuf) {
    let (d, v) = synthetic_logs(1, frames, seed);
    (d, v[0].clone())
}

#[derive(Default, Debug)]
struct GtStats {
    frames: usize,
    tracked: usize,
    ids: BTreeMap<u64, usize>,
}

fn point_iou(a: &BTreeSet<u32>, b: &BTreeSet<u32>) -> f64 {
    let inter = a.intersection(b).count() as f64;
    let union = (a.len() + b.len()) as f64 - inter;
    if union == 0.0 {
        0.0
    } else {
        inter / union
    }
}

#[cfg(feature = "rerun")]
#[test]
fn replay_tracks_moving_objects_and_outputs_agree() {
    let seed: u32 = std::env::var("RATRACK_E2E_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(5);
    let (dir, logs) = synthetic_logs(2, 120, seed);
    let mut stats: BTreeMap<i64, GtStats> = BTreeMap::new();
    let mut empty_files = 0;
    for log in &logs {
        let name = log.file_stem().unwrap().to_string_lossy().into_owned();
        let out = dir.path().join(format!("{name}.out.mcap"));
        let res = dir.path().join("results");
        let rrd = dir.path().join(format!("{name}.rrd"));
        let extra = std::env::var("RATRACK_E2E_ARGS").unwrap_or_default();
        let mut args = vec![
            log.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--results",
            res.to_str().unwrap(),
            "--rerun",
            rrd.to_str().unwrap(),
        ];
        args.extend(extra.split_whitespace());
        ok(REPLAY, &args);
        assert!(rrd.metadata().unwrap().len() > 1000);

        let reader = LogReader::open(&out).unwrap();
        let cfg = reader.tracker_config().expect("/ratrack/config");
        assert_eq!(cfg["tracker"], "classical");
        if extra.is_empty() {
            assert_eq!(cfg["config"]["clustering"]["eps"], 1.5);
        }
        assert!(reader.has_channel("/ratrack/scene"));
        let (frames, trunc) = reader.read_all().unwrap();
        assert!(trunc.is_none());
        assert_eq!(frames.len(), 120);
        let echo: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(res.join("ratrack_replay_config.json")).unwrap(),
        )
        .unwrap();
        assert_eq!(&echo, cfg, "the same config is echoed into both outputs");

        for f in &frames {
            let seg = f.segmentation.as_ref().expect("segmentation record");
            let tr = f.tracks.as_ref().expect("tracks record");
            assert_eq!(seg.moving.len(), f.points.len());
            // Results file = tracks record, point for point.
            let text = std::fs::read_to_string(result_path(&res, &f.clip, f.frame_id)).unwrap();
            if text.is_empty() {
                empty_files += 1;
            }
            let parsed = parse_file(&text, "result file").unwrap();
            assert_eq!(parsed.len(), tr.objects.len(), "frame {}", f.frame_id);
            for (p, o) in parsed.iter().zip(&tr.objects) {
                assert_eq!(p.track_id, o.track_id);
                assert_eq!(p.confidence as f32, o.confidence);
                let xyz: Vec<[f32; 3]> = o
                    .points
                    .iter()
                    .map(|&i| f.points[i as usize].xyz())
                    .collect();
                let got: Vec<[f32; 3]> = p
                    .points
                    .iter()
                    .map(|q| [q[0] as f32, q[1] as f32, q[2] as f32])
                    .collect();
                assert_eq!(got, xyz);
                // Tracked points are moving points.
                assert!(o.points.iter().all(|&i| seg.moving[i as usize]));
            }
            // Ground truth: moving objects with a track id and >= 5 points (the evaluator's rule).
            let tracks: Vec<(u64, BTreeSet<u32>)> = tr
                .objects
                .iter()
                .map(|o| (o.track_id as u64, o.points.iter().copied().collect()))
                .collect();
            for (l, b) in f.labelled_boxes() {
                let (Some(true), Some(id)) = (l.moving, l.track_id) else {
                    continue;
                };
                // A rider shares its bicycle's points (RaTrack's evaluator merges the two).
                if l.class.eq_ignore_ascii_case("rider") {
                    continue;
                }
                let gt: BTreeSet<u32> = (0..f.points.len() as u32)
                    .filter(|&i| b.contains(&f.points[i as usize]))
                    .collect();
                if gt.len() < 5 {
                    continue;
                }
                let s = stats.entry(id).or_default();
                s.frames += 1;
                let best = tracks
                    .iter()
                    .map(|(tid, pts)| (*tid, point_iou(&gt, pts)))
                    .max_by(|a, b| a.1.total_cmp(&b.1));
                if let Some((tid, iou)) = best {
                    if iou >= 0.25 {
                        s.tracked += 1;
                        *s.ids.entry(tid).or_default() += 1;
                    }
                }
            }
        }
    }
    // Objects seen in at least 10 frames.
    let objs: Vec<(&i64, &GtStats)> = stats.iter().filter(|(_, s)| s.frames >= 10).collect();
    assert!(
        objs.len() >= 3,
        "the synthetic clip should have moving objects: {stats:?}"
    );
    let mostly_tracked = objs
        .iter()
        .filter(|(_, s)| s.tracked as f64 >= 0.5 * s.frames as f64)
        .count();
    let one_id = objs
        .iter()
        .filter(|(_, s)| {
            let main = s.ids.values().copied().max().unwrap_or(0);
            s.tracked > 0 && main as f64 >= 0.8 * s.tracked as f64
        })
        .count();
    let coverage: f64 = objs
        .iter()
        .map(|(_, s)| s.tracked as f64 / s.frames as f64)
        .sum::<f64>()
        / objs.len() as f64;
    eprintln!("{} moving GT objects: {mostly_tracked} tracked in >= 50% of their frames, {one_id} keep one id over >= 80% of their tracked frames, mean coverage {coverage:.2}; {empty_files} empty result files", objs.len());
    for (id, s) in &objs {
        eprintln!(
            "  gt {id}: {} frames, tracked {}, ids {:?}",
            s.frames, s.tracked, s.ids
        );
    }
    // Default config on this clip: 9/9 tracked in >= 50% of their frames, 7/9 keep one id,
    // mean coverage 0.98 (before `absorb_radius_m` and the 0.3 m/s threshold: 9/9, 6/9, 0.87).
    assert!(
        mostly_tracked as f64 >= 0.8 * objs.len() as f64,
        "most moving objects get tracked"
    );
    assert!(
        one_id as f64 >= 0.7 * objs.len() as f64,
        "most keep one id over their life"
    );
    assert!(
        coverage >= 0.9,
        "moving objects are tracked in most of their frames"
    );
}

#[cfg(feature = "candle")]
#[test]
fn ratrack_tracker_without_weights_is_a_clear_error() {
    let (_dir, log) = synthetic_log(5, 1);
    let o = run(REPLAY, &[log.to_str().unwrap(), "--tracker", "ratrack"]);
    assert_eq!(o.status.code(), Some(2), "usage error");
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("ratrack") && e.contains("--weights"), "{e}");
}

/// `--tracker ratrack` runs the RaTrack network (model module) through the same replay path,
/// here with the golden (random, untrained) weights of `tests/fixtures/ratrack-forward`, as
/// safetensors: outputs are written and tagged.
#[cfg(feature = "candle")]
#[test]
fn ratrack_network_replays_through_the_same_outputs() {
    let weights = common::golden_st();
    let (dir, log) = synthetic_log(4, 3);
    let out = dir.path().join("net.mcap");
    let res = dir.path().join("res");
    ok(
        REPLAY,
        &[
            log.to_str().unwrap(),
            "--tracker",
            "ratrack",
            "--weights",
            weights.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--results",
            res.to_str().unwrap(),
        ],
    );
    let r = LogReader::open(&out).unwrap();
    assert_eq!(r.tracker_config().unwrap()["tracker"], "ratrack");
    let (frames, _) = r.read_all().unwrap();
    assert_eq!(frames.len(), 4);
    for f in &frames {
        let tr = f.tracks.as_ref().unwrap();
        assert_eq!(tr.tracker, ratrack::log::tracks::TrackerKind::Ratrack);
        let text = std::fs::read_to_string(result_path(&res, &f.clip, f.frame_id)).unwrap();
        assert_eq!(
            parse_file(&text, "result file").unwrap().len(),
            tr.objects.len()
        );
    }
}

#[cfg(feature = "rerun")]
#[test]
fn bad_config_and_bad_input_are_clear_errors_and_leave_no_output() {
    let (dir, log) = synthetic_log(5, 2);
    let cfg = dir.path().join("bad.toml");
    std::fs::write(&cfg, "[clustering]\neps = -2\n").unwrap();
    let out = dir.path().join("o.mcap");
    let o = run(
        REPLAY,
        &[
            log.to_str().unwrap(),
            "--config",
            cfg.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
    );
    assert_eq!(o.status.code(), Some(2), "a bad config is bad input");
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("bad.toml") && e.contains("clustering.eps"),
        "{e}"
    );
    assert!(!out.exists());

    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"not an mcap file").unwrap();
    let rrd = dir.path().join("x.rrd");
    let o = run(
        REPLAY,
        &[junk.to_str().unwrap(), "--rerun", rrd.to_str().unwrap()],
    );
    assert_eq!(o.status.code(), Some(2), "a non-MCAP input is bad input");
    assert!(String::from_utf8_lossy(&o.stderr).contains("junk.mcap"));
    assert!(!rrd.exists());
    assert!(std::fs::read_dir(dir.path()).unwrap().all(|e| !e
        .unwrap()
        .file_name()
        .to_string_lossy()
        .ends_with(".tmp")));
}

#[cfg(feature = "rerun")]
#[test]
fn same_input_same_output_bytes() {
    let (dir, log) = synthetic_log(20, 4);
    let a = dir.path().join("a");
    let b = dir.path().join("b");
    for d in [&a, &b] {
        ok(
            REPLAY,
            &[
                log.to_str().unwrap(),
                "--out",
                d.join("o.mcap").to_str().unwrap(),
                "--results",
                d.join("r").to_str().unwrap(),
            ],
        );
    }
    assert_eq!(
        std::fs::read(a.join("o.mcap")).unwrap(),
        std::fs::read(b.join("o.mcap")).unwrap()
    );
    let list = |d: &Path| {
        let mut v: Vec<_> = walk(d);
        v.sort();
        v
    };
    fn walk(d: &Path) -> Vec<(String, Vec<u8>)> {
        let mut out = Vec::new();
        for e in std::fs::read_dir(d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                out.extend(walk(&p));
            } else {
                out.push((
                    p.file_name().unwrap().to_string_lossy().into_owned(),
                    std::fs::read(&p).unwrap(),
                ));
            }
        }
        out
    }
    assert_eq!(list(&a.join("r")), list(&b.join("r")));
}

/// `ratrack-eval --table-one`: the classical tracker and ab3dmot replayed on one log, evaluated
/// once with Table I; each protocol's block must equal that protocol evaluated on its own.
#[test]
fn table_one_blocks_equal_each_protocol_evaluated_alone() {
    let (dir, log) = synthetic_log(40, 5);
    let d = dir.path();
    let a = d.join("classical.mcap");
    let b = d.join("ab3dmot.mcap");
    ok(
        REPLAY,
        &[log.to_str().unwrap(), "--out", a.to_str().unwrap()],
    );
    ok(
        REPLAY,
        &[
            log.to_str().unwrap(),
            "--tracker",
            "ab3dmot",
            "--out",
            b.to_str().unwrap(),
        ],
    );
    let (a, b) = (a.to_str().unwrap(), b.to_str().unwrap());
    let runs = [
        "--gt",
        a,
        "--pred",
        a,
        "--pred",
        b,
        "--label",
        "classical",
        "--label",
        "ab3dmot",
    ];
    let eval = |extra: &[&str]| -> serde_json::Value {
        let args: Vec<&str> = runs
            .iter()
            .chain(&["--json"])
            .chain(extra)
            .copied()
            .collect();
        let o = run(env!("CARGO_BIN_EXE_ratrack-eval"), &args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        serde_json::from_slice(&o.stdout).unwrap()
    };
    let both = eval(&["--table-one"]);
    let blocks = both["table_one"]["blocks"].as_array().unwrap();
    assert_eq!(blocks.len(), 2);
    for (block, protocol) in blocks.iter().zip(["standard", "ratrack2024"]) {
        assert_eq!(block["protocol"], protocol);
        let alone = eval(&["--protocol", protocol]);
        let rows = block["rows"].as_array().unwrap();
        assert_eq!(rows.len(), 2);
        for (k, label) in ["classical", "ab3dmot"].iter().enumerate() {
            assert_eq!(rows[k][0], *label);
            assert_eq!(
                rows[k][1], alone["runs"][k]["combined"],
                "{protocol} / {label}: the block differs from the protocol alone"
            );
        }
    }
    // The two protocols do give different numbers here (else the test proves little).
    assert_ne!(blocks[0]["rows"][0][1], blocks[1]["rows"][0][1]);
    // --out: table1.csv has one row per (protocol, run), and report.md the section.
    let out = d.join("report");
    let extra = [
        "--table-one",
        "--bootstrap",
        "0",
        "--out",
        out.to_str().unwrap(),
    ];
    let args: Vec<&str> = runs.iter().chain(&extra).copied().collect();
    ok(env!("CARGO_BIN_EXE_ratrack-eval"), &args);
    let csv = std::fs::read_to_string(out.join("table1.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 5, "{csv}");
    assert!(lines[0].starts_with("protocol,run,sAMOTA,AMOTA,AMOTP,MOTA,MODA,MT,ML,HOTA,IDS"));
    assert!(lines[1].starts_with("standard,") && lines[4].starts_with("ratrack2024,"));
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("## Table I layout") && md.contains("**Protocol `ratrack2024`**"));
}
