//! End-to-end `--protocol ratrack2024` on generated data: riders that reflect enter the GT
//! under the original's rider rule, a RaTrack result directory that starts two frames in is
//! skipped per side, `--gt-box` overrides the protocol's box, and `--compare-gt-boxes`
//! counts what the box rule changes.

use std::collections::BTreeSet;
use std::path::Path;
use std::process::{Command, Output};

use ratrack::eval::gt::GtBuildOptions;
use ratrack::eval::mcap_input::McapInput;
use ratrack::log::LogReader;
use ratrack::tracker::results::result_line;
use serde_json::Value;

fn run(exe: &str, args: &[&str], cwd: &Path) -> Output {
    Command::new(exe)
        .args(args)
        .current_dir(cwd)
        .env("RATRACK_QUIET", "1")
        .output()
        .expect("run binary")
}

fn json(o: &Output) -> Value {
    assert!(
        o.status.success(),
        "failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).expect("JSON on stdout")
}

#[test]
fn ratrack2024_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let synth = run(
        env!("CARGO_BIN_EXE_vod-synth"),
        &[
            "--out",
            "vod",
            "--clips",
            "1",
            "--frames-per-clip",
            "60",
            "--seed",
            "5",
        ],
        d,
    );
    assert!(
        synth.status.success(),
        "{}",
        String::from_utf8_lossy(&synth.stderr)
    );
    let clips = std::fs::read_to_string(d.join("vod/ratrack_clips.csv")).unwrap();
    let clip = clips
        .lines()
        .nth(1)
        .unwrap()
        .split(',')
        .next()
        .unwrap()
        .to_string();
    let conv = run(
        env!("CARGO_BIN_EXE_vod2mcap"),
        &["--vod", "vod", "--clip", &clip, "--out", "in.mcap"],
        d,
    );
    assert!(
        conv.status.success(),
        "{}",
        String::from_utf8_lossy(&conv.stderr)
    );

    // Riders with their own returns: under the original's rule some are GT objects of their
    // own id; the standard rule merges every rider into its Cyclist.
    let mut rider_ids = BTreeSet::new();
    for f in LogReader::open(d.join("in.mcap")).unwrap().frames() {
        for l in &f.unwrap().labels {
            if l.class == "rider" {
                rider_ids.insert(l.track_id.unwrap());
            }
        }
    }
    let gt_of = |opts: GtBuildOptions| {
        let mut m = McapInput::default();
        m.add_log(&d.join("in.mcap"), opts).unwrap();
        m
    };
    let m = gt_of(GtBuildOptions::ratrack2024());
    let std_gt = gt_of(GtBuildOptions::standard()).gt;
    let frames = &m.gt.sequences[&clip];
    let rider_objs = frames
        .values()
        .flatten()
        .filter(|o| rider_ids.contains(&o.id))
        .count();
    assert!(
        rider_objs > 0,
        "no rider with >= 5 points in {} frames",
        frames.len()
    );
    assert_eq!(
        std_gt.sequences[&clip]
            .values()
            .flatten()
            .filter(|o| rider_ids.contains(&o.id))
            .count(),
        0
    );

    // A RaTrack result directory shaped like the original's: it starts two frames in. Every
    // GT object is tracked perfectly (its distinct points, as coordinates).
    let ids: Vec<u32> = frames.keys().copied().collect();
    std::fs::create_dir_all(d.join("res").join(&clip)).unwrap();
    for &f in &ids[2..] {
        let cloud = m.cloud(&clip, f).unwrap();
        let objs: Vec<(i64, f64, Vec<[f32; 3]>)> = frames[&f]
            .iter()
            .map(|o| {
                let pts: BTreeSet<u32> = o.points.iter().copied().collect();
                (
                    o.id + 100_000,
                    0.75,
                    pts.iter().map(|&i| cloud[i as usize]).collect(),
                )
            })
            .collect();
        std::fs::write(
            d.join("res").join(&clip).join(format!("{f:05}.txt")),
            objs.iter()
                .map(|(id, conf, pts)| result_line(*id, *conf as f32, pts.iter().copied()))
                .collect::<String>(),
        )
        .unwrap();
    }
    let n = |fs: &[u32]| fs.iter().map(|f| frames[f].len() as u64).sum::<u64>();
    // GT drops frames 0, 1; the results drop their own first two files (frames 2, 3), whose
    // GT objects are then missed.
    let (missed, tracked) = (n(&ids[2..4]), n(&ids[4..]));
    eprintln!(
        "{} frames, {rider_objs} rider objects, {missed} GT objects in frames 2-3, {tracked} after",
        ids.len()
    );
    assert!(missed > 0 && tracked > 20, "{missed} {tracked}");
    let eval = env!("CARGO_BIN_EXE_ratrack-eval");
    let r = json(&run(
        eval,
        &[
            "--gt",
            "in.mcap",
            "--pred",
            "res",
            "--protocol",
            "ratrack2024",
            "--json",
        ],
        d,
    ));
    let a = &r["all_tracks"];
    assert_eq!(
        (a["TP"].as_u64(), a["FN"].as_u64(), a["FP"].as_u64()),
        (Some(tracked), Some(missed), Some(0)),
        "{a}"
    );
    assert_eq!(r["config"]["skip_per_side"], true);
    assert_eq!(r["config"]["gt_box"], "ratrack2024");

    // --gt-box overrides the protocol's box: other GT, so other counts.
    for rule in ["standard", "devkit"] {
        let o = json(&run(
            eval,
            &[
                "--gt",
                "in.mcap",
                "--pred",
                "res",
                "--protocol",
                "ratrack2024",
                "--gt-box",
                rule,
                "--json",
            ],
            d,
        ));
        assert_eq!(o["config"]["gt_box"], rule);
        let n_gt = |v: &Value| {
            v["all_tracks"]["TP"].as_u64().unwrap() + v["all_tracks"]["FN"].as_u64().unwrap()
        };
        assert_ne!(
            n_gt(&o),
            n_gt(&r),
            "{rule}: the box rule should change the GT"
        );
    }
    let bad = run(eval, &["--gt", "in.mcap", "--gt-box", "upright"], d);
    assert_eq!(bad.status.code(), Some(2));

    // The box comparison: three rules, every pair, computed from the logs.
    let c = json(&run(
        eval,
        &["--gt", "in.mcap", "--compare-gt-boxes", "--json"],
        d,
    ));
    assert_eq!(c["objects"].as_array().unwrap().len(), 3);
    assert_eq!(c["changed"].as_array().unwrap().len(), 3);
    let md = run(eval, &["--gt", "in.mcap", "--compare-gt-boxes"], d);
    let md = String::from_utf8_lossy(&md.stdout);
    assert!(
        md.contains("| `devkit` |") && md.contains("changed vs ratrack2024"),
        "{md}"
    );
}
