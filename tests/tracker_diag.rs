//! Diagnostic of a classical-tracker run against the labels (not run by default).
//!
//! `RATRACK_DIAG_DIR=out/demo/replay cargo test --test tracker_diag -- --ignored --nocapture`
//! prints, for a directory of `ratrack-replay --out` logs, where the false negatives and false
//! positives of the point-IoU evaluation come from (missed objects with no predicted point,
//! objects split over several tracks, clutter tracks) and how well the per-track mean
//! confidence separates tracks that match an object from those that do not.

use ratrack::eval::gt::GtBuildOptions;
use ratrack::eval::mcap_input::{mcap_files, McapInput};
use ratrack::eval::{intersection_len, point_iou, point_set};
use std::collections::BTreeMap;

mod common;

#[test]
#[ignore = "a diagnostic printout, not a check: needs RATRACK_DIAG_DIR (see the module docs)"]
fn diagnose() {
    let Ok(dir) = std::env::var("RATRACK_DIAG_DIR") else {
        common::skip_or_fail("RATRACK_DIAG_DIR not set");
        return;
    };
    let min_points: usize = std::env::var("RATRACK_DIAG_MIN_POINTS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(5);
    let mut input = McapInput::default();
    for f in mcap_files(std::path::Path::new(&dir)).unwrap() {
        input.add_log(&f, GtBuildOptions::standard()).unwrap();
    }
    let pred = input.tracks.clone().unwrap();
    // FN causes
    let (mut gt_n, mut tp, mut fn_none, mut fn_low, mut fn_split, mut fn_merged) =
        (0, 0, 0, 0, 0, 0);
    let mut fn_by_size: BTreeMap<usize, (usize, usize)> = BTreeMap::new();
    let (mut fp_n, mut fp_clutter, mut fp_partial, mut fp_small_gt) = (0, 0, 0, 0);
    // per track: (sum conf, n, matched frames)
    let mut tp_small_pred = 0usize;
    let mut gt_overlap = 0usize;
    let mut clutter_where: BTreeMap<(i32, i32), usize> = BTreeMap::new();
    let mut low_detail: Vec<(usize, usize, usize, f64)> = Vec::new();
    let mut tracks: BTreeMap<(String, i64), (f64, usize, usize)> = BTreeMap::new();
    for (seq, frames) in &input.gt.sequences {
        for (frame, gts) in frames {
            let preds = pred
                .sequences
                .get(seq)
                .and_then(|s| s.get(frame))
                .cloned()
                .unwrap_or_default();
            let gsets: Vec<Vec<u32>> = gts.iter().map(|g| point_set(&g.points)).collect();
            let psets: Vec<Vec<u32>> = preds.iter().map(|p| point_set(&p.points)).collect();
            let mut pmatched = vec![false; preds.len()];
            for a in 0..gsets.len() {
                for b in a + 1..gsets.len() {
                    if gsets[a].len() >= min_points
                        && gsets[b].len() >= min_points
                        && point_iou(&gsets[a], &gsets[b]) >= 0.25
                    {
                        gt_overlap += 1;
                    }
                }
            }
            for g in &gsets {
                if g.len() < min_points {
                    continue;
                }
                gt_n += 1;
                let best = psets
                    .iter()
                    .enumerate()
                    .map(|(k, p)| (k, point_iou(g, p)))
                    .max_by(|a, b| a.1.total_cmp(&b.1));
                let e = fn_by_size.entry(g.len().min(30) / 5 * 5).or_default();
                e.0 += 1;
                match best {
                    Some((k, iou)) if iou >= 0.25 => {
                        tp += 1;
                        if psets[k].len() < min_points {
                            tp_small_pred += 1;
                        }
                        pmatched[k] = true;
                    }
                    _ => {
                        e.1 += 1;
                        let overl: Vec<usize> = psets
                            .iter()
                            .map(|p| intersection_len(g, p))
                            .filter(|&n| n > 0)
                            .collect();
                        if overl.is_empty() {
                            fn_none += 1;
                        } else if overl.len() > 1 {
                            fn_split += 1;
                        } else if let Some((k, iou)) = best {
                            low_detail.push((
                                g.len(),
                                psets[k].len(),
                                intersection_len(g, &psets[k]),
                                iou,
                            ));
                            if psets[k].len() > 2 * g.len() {
                                fn_merged += 1;
                            } else {
                                fn_low += 1;
                            }
                        }
                    }
                }
            }
            for (k, p) in psets.iter().enumerate() {
                let e = tracks
                    .entry((seq.clone(), preds[k].track_id))
                    .or_insert((0.0, 0, 0));
                e.0 += preds[k].confidence;
                e.1 += 1;
                if pmatched[k] {
                    e.2 += 1;
                    continue;
                }
                // overlaps a sub-threshold GT object only: the evaluator drops it
                let small = gsets
                    .iter()
                    .any(|g| g.len() < min_points && intersection_len(g, p) * 2 > p.len());
                if small {
                    fp_small_gt += 1;
                    continue;
                }
                if p.len() < min_points {
                    continue;
                }
                fp_n += 1;
                let inside: usize = gsets.iter().map(|g| intersection_len(g, p)).sum();
                if inside == 0 {
                    fp_clutter += 1;
                    if let Some(c) = input.cloud(seq, *frame) {
                        let (mut x, mut y) = (0.0f64, 0.0f64);
                        for &i in p {
                            x += c[i as usize][0] as f64;
                            y += c[i as usize][1] as f64;
                        }
                        let n = p.len() as f64;
                        let az = (y / n).atan2(x / n).to_degrees().abs();
                        let r = (x / n).hypot(y / n);
                        let b = clutter_where
                            .entry(((az / 10.0) as i32 * 10, (r / 10.0) as i32 * 10))
                            .or_insert(0usize);
                        *b += 1;
                    }
                } else {
                    fp_partial += 1;
                }
            }
        }
    }
    println!("GT objects (>= {min_points} pts): {gt_n}, matched (greedy best IoU>=0.25): {tp}");
    println!("of these, matched by a prediction of < {min_points} points (the evaluator drops it): {tp_small_pred}");
    println!("pairs of GT objects (both >= {min_points} points) with point IoU >= 0.25 to each other (only one can be matched): {gt_overlap}");
    println!("FN: no predicted point {fn_none}, split over >1 tracks {fn_split}, inside a much larger track {fn_merged}, one low-IoU track {fn_low}");
    println!("FN share by GT size (bucket: n, missed): {fn_by_size:?}");
    println!("unmatched predictions: {fp_n} (clutter, no GT point: {fp_clutter}; partial: {fp_partial}); on sub-threshold objects (dropped): {fp_small_gt}");
    println!("clutter FP by (|azimuth| deg bucket, range m bucket): {clutter_where:?}");
    println!("low-IoU FN (gt pts, pred pts, common, iou): {low_detail:?}");
    let mut rows: Vec<(f64, usize, usize)> = tracks
        .values()
        .map(|&(s, n, m)| (s / n as f64, n, m))
        .collect();
    rows.sort_by(|a, b| b.0.total_cmp(&a.0));
    println!("tracks by mean confidence (conf, frames, matched frames):");
    for r in &rows {
        print!("{:.2}/{}/{} ", r.0, r.1, r.2);
    }
    println!();
}
