//! The point ops against brute-force references on random inputs (N < npoint, N > npoint,
//! ties, fewer than nsample neighbours), and the network on degenerate frames (fewer than 16
//! points, which crashed the original; a single point; an empty frame).

#![cfg(feature = "candle")]

use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use ratrack::model::golden::default_golden_dir;
use ratrack::model::ops::{
    ball_query, dist2, farthest_point_sample, gather_rows, knn, three_interpolate,
    three_nn_weights, Xyz,
};
use ratrack::model::{NetOptions, NetState, RadarCloud, RatrackNet};

fn cloud(rng: &mut ChaCha8Rng, n: usize, scale: f32, grid: bool) -> Vec<Xyz> {
    (0..n)
        .map(|_| {
            let mut p = [0f32; 3];
            for c in &mut p {
                *c = if grid {
                    rng.random_range(-3i32..=3) as f32
                } else {
                    rng.random_range(-scale..scale)
                };
            }
            p
        })
        .collect()
}

/// FPS by definition: each step the point farthest from the selected set (lowest index among
/// equals), 0 once every point is selected.
fn fps_reference(xyz: &[Xyz], npoint: usize) -> Vec<usize> {
    let mut sel = vec![0usize];
    while sel.len() < npoint {
        let mut best = (0usize, -1f32);
        for (k, p) in xyz.iter().enumerate() {
            let d = sel
                .iter()
                .map(|&s| dist2(p, &xyz[s]))
                .fold(1e10f32, f32::min);
            if d > best.1 {
                best = (k, d);
            }
        }
        sel.push(if best.1 <= 0.0 { 0 } else { best.0 });
    }
    sel
}

#[test]
fn fps_matches_the_definition_on_random_clouds() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for &(n, npoint) in &[
        (1, 8),
        (7, 16),
        (50, 512),
        (300, 512),
        (600, 512),
        (1500, 64),
        (33, 33),
    ] {
        let xyz = cloud(&mut rng, n, 40.0, false);
        let got = farthest_point_sample(&xyz, npoint);
        assert_eq!(got, fps_reference(&xyz, npoint), "n={n} npoint={npoint}");
        assert_eq!(got.len(), npoint);
        if n <= npoint {
            let mut first = got[..n].to_vec();
            first.sort_unstable();
            assert_eq!(
                first,
                (0..n).collect::<Vec<_>>(),
                "all points once, then index 0"
            );
            assert!(got[n..].iter().all(|&i| i == 0));
        } else {
            let mut s = got.clone();
            s.sort_unstable();
            s.dedup();
            assert_eq!(s.len(), npoint, "distinct when N > npoint");
        }
    }
    assert!(farthest_point_sample(&[], 16).is_empty());
}

/// A literal emulation of `furthest_point_sampling_kernel`: T threads (largest power of two
/// ≤ n, ≤ 1024), thread t scanning k = t, t+T, … with strict `>`, then the shared-memory tree
/// reduction `slot i ← max(slot i, slot i+s)` keeping slot i on ties.
fn fps_kernel_literal(xyz: &[Xyz], npoint: usize) -> Vec<usize> {
    let n = xyz.len();
    let mut t = 1;
    while t * 2 <= n && t * 2 <= 1024 {
        t *= 2;
    }
    let mut temp = vec![1e10f32; n];
    let mut out = vec![0usize; npoint];
    let mut old = 0;
    for slot in out.iter_mut().skip(1) {
        let mut bv = vec![-1f32; t];
        let mut bi = vec![0usize; t];
        for th in 0..t {
            let mut k = th;
            while k < n {
                let d2 = dist2(&xyz[k], &xyz[old]).min(temp[k]);
                temp[k] = d2;
                if d2 > bv[th] {
                    bv[th] = d2;
                    bi[th] = k;
                }
                k += t;
            }
        }
        let mut s = t / 2;
        while s >= 1 {
            for i in 0..s {
                if bv[i + s] > bv[i] {
                    bv[i] = bv[i + s];
                    bi[i] = bi[i + s];
                }
            }
            s /= 2;
        }
        old = bi[0];
        *slot = old;
    }
    out
}

#[test]
fn fps_matches_a_literal_kernel_emulation_on_tie_heavy_grids() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for trial in 0..40 {
        let n = rng.random_range(1..120);
        let xyz = cloud(&mut rng, n, 0.0, true); // integer grid in [-3, 3]³: many equal distances
        let npoint = [16usize, 64, 150][trial % 3];
        assert_eq!(
            farthest_point_sample(&xyz, npoint),
            fps_kernel_literal(&xyz, npoint),
            "trial {trial}, n={n}"
        );
    }
}

#[test]
fn fps_breaks_ties_like_the_kernel() {
    // N = 6 runs on 4 threads: thread 0 scans {0, 4}, thread 1 {1, 5}. Points 1 and 4 are
    // equally far from point 0; thread 0's candidate (4) sits in the lower reduction slot and
    // wins, although 1 is the lower index.
    let xyz: Vec<Xyz> = vec![
        [0.0, 0.0, 0.0],
        [10.0, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, 10.0, 0.0],
        [0.0, 0.0, 1.0],
    ];
    let got = farthest_point_sample(&xyz, 8);
    assert_eq!(got[1], 4);
    assert_eq!(&got[6..], &[0, 0]);
    // Exact duplicates are never picked while a positive distance remains.
    let xyz: Vec<Xyz> = vec![[0.0; 3], [0.0; 3], [5.0, 0.0, 0.0], [5.0, 0.0, 0.0]];
    assert_eq!(farthest_point_sample(&xyz, 6), vec![0, 2, 0, 0, 0, 0]);
}

fn ball_reference(xyz: &[Xyz], c: &Xyz, r: f32, ns: usize) -> Vec<usize> {
    let hits: Vec<usize> = (0..xyz.len())
        .filter(|&k| dist2(c, &xyz[k]) < r * r)
        .take(ns)
        .collect();
    let first = hits.first().copied().unwrap_or(0);
    (0..ns)
        .map(|i| hits.get(i).copied().unwrap_or(first))
        .collect()
}

#[test]
fn ball_query_matches_the_definition() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let mut out = Vec::new();
    for trial in 0..200 {
        let grid = trial % 4 == 0;
        let n = rng.random_range(1..200);
        let xyz = cloud(&mut rng, n, 10.0, grid);
        let c = if trial % 3 == 0 {
            [100.0, 0.0, 0.0]
        } else {
            xyz[rng.random_range(0..n)]
        };
        let r = [1.0f32, 2.0, 4.0, 8.0][trial % 4];
        let ns = [4usize, 8, 16, 32][(trial / 4) % 4];
        ball_query(&xyz, &c, r, ns, &mut out);
        assert_eq!(out, ball_reference(&xyz, &c, r, ns), "trial {trial}");
    }
    // Strict boundary: a point at exactly r is outside.
    ball_query(&[[0.0; 3], [2.0, 0.0, 0.0]], &[0.0; 3], 2.0, 3, &mut out);
    assert_eq!(out, vec![0, 0, 0]);
}

#[test]
fn three_nn_matches_a_stable_sort() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for trial in 0..300 {
        let n = rng.random_range(1..60);
        let known = cloud(&mut rng, n, 5.0, trial % 2 == 0);
        let q = if trial % 5 == 0 {
            known[0]
        } else {
            cloud(&mut rng, 1, 5.0, trial % 2 == 0)[0]
        };
        let mut order: Vec<(f32, usize)> = known
            .iter()
            .enumerate()
            .map(|(i, p)| (dist2(&q, p), i))
            .collect();
        order.sort_by(|a, b| a.0.total_cmp(&b.0)); // stable: the earliest index wins ties
        let (idx, w) = three_nn_weights(&known, &q);
        for s in 0..3.min(n) {
            assert_eq!(idx[s], order[s].1, "trial {trial} slot {s}");
        }
        for s in n..3 {
            assert_eq!(
                (idx[s], w[s]),
                (0, 0.0),
                "missing neighbours keep index 0 with weight 0"
            );
        }
        let sum: f32 = w.iter().sum();
        assert!((sum - 1.0).abs() < 1e-5, "weights sum to {sum}");
        let r: Vec<f64> = (0..3.min(n))
            .map(|s| 1.0 / ((order[s].0 as f64).sqrt() + 1e-8))
            .collect();
        let rs: f64 = r.iter().sum();
        for s in 0..3.min(n) {
            assert!((w[s] as f64 - r[s] / rs).abs() < 1e-5);
        }
    }
}

#[test]
fn interpolate_and_gather() {
    let feat: Vec<f32> = (0..12).map(|x| x as f32).collect(); // 4 rows × 3
    let mut out = [0f32; 3];
    three_interpolate(&feat, 3, &[0, 2, 3], &[0.5, 0.25, 0.25], &mut out);
    assert_eq!(
        out,
        [
            0.5 * 0.0 + 0.25 * 6.0 + 0.25 * 9.0,
            0.5 + 0.25 * 7.0 + 0.25 * 10.0,
            1.0 + 0.25 * 8.0 + 0.25 * 11.0
        ]
    );
    assert_eq!(
        gather_rows(&feat, 3, &[3, 0]),
        vec![9.0, 10.0, 11.0, 0.0, 1.0, 2.0]
    );
}

#[test]
fn knn_matches_a_full_sort() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut scratch = Vec::new();
    for trial in 0..100 {
        let n = rng.random_range(0..80);
        let pts = cloud(&mut rng, n, 50.0, trial % 3 == 0);
        let q = cloud(&mut rng, 1, 50.0, false)[0];
        let got = knn(&pts, &q, 16, &mut scratch);
        let mut all: Vec<(f64, usize)> = pts
            .iter()
            .enumerate()
            .map(|(i, p)| {
                (
                    (0..3)
                        .map(|c| (p[c] as f64 - q[c] as f64).powi(2))
                        .sum::<f64>(),
                    i,
                )
            })
            .collect();
        all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let want: Vec<usize> = all.iter().take(16).map(|x| x.1).collect();
        assert_eq!(
            got, want,
            "trial {trial}: fewer than 16 points give all of them"
        );
    }
}

fn golden_net() -> RatrackNet {
    let dir = default_golden_dir(Path::new(env!("CARGO_MANIFEST_DIR")));
    RatrackNet::from_weights(&dir.join("weights.t7"), NetOptions::default()).unwrap()
}

fn random_frame(rng: &mut ChaCha8Rng, n: usize) -> RadarCloud {
    RadarCloud {
        xyz: (0..n)
            .map(|_| {
                [
                    rng.random_range(2.0..30.0),
                    rng.random_range(-5.0..5.0),
                    rng.random_range(-1.0..2.0),
                ]
            })
            .collect(),
        feat: (0..n)
            .map(|_| [rng.random_range(-20.0..10.0), rng.random_range(-5.0..5.0)])
            .collect(),
        v_comp: Vec::new(),
    }
}

/// Fewer than 16 points crashed the original (`topk` in the kNN). Here the cost-volume sums
/// run over the neighbours that exist, an empty previous frame gives a zero cost volume and an
/// empty current frame gives no objects.
#[test]
fn degenerate_frames_run_and_keep_ids_consistent() {
    let net = golden_net();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut state = NetState::default();
    let sizes = [20usize, 15, 3, 1, 0, 1, 0, 0, 40, 12];
    let mut prev = random_frame(&mut rng, sizes[0]);
    let mut last_max = 0;
    for &n in &sizes[1..] {
        let cur = random_frame(&mut rng, n);
        let out = net.step(&mut state, &cur, &prev, None).unwrap();
        assert_eq!(out.cls.len(), n);
        assert_eq!(out.flow.len(), n);
        assert!(out
            .cls
            .iter()
            .all(|c| c.is_finite() && (0.0..=1.0).contains(c)));
        assert!(out.flow.iter().flatten().all(|f| f.is_finite()));
        assert_eq!(out.track_ids.len(), out.clusters.len());
        assert!(state.max_id() >= last_max);
        last_max = state.max_id();
        prev = cur;
    }
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let net = golden_net();
    let mut state = NetState::default();
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let good = random_frame(&mut rng, 10);
    let mut nan = good.clone();
    nan.xyz[3][1] = f32::NAN;
    assert!(net.step(&mut state, &nan, &good, None).is_err());
    let mut short = good.clone();
    short.feat.pop();
    assert!(net.step(&mut state, &good, &short, None).is_err());
}
