//! The custom point ops of the original network (`lib/src/*.cu` of the vendored
//! Pointnet2.PyTorch), reproduced with the kernels' exact selection semantics on plain slices.
//!
//! Every distance here is computed the way the kernels compute it, in `f32` as
//! `(a.x-b.x)² + (a.y-b.y)² + (a.z-b.z)²` (no expansion, no fused multiply-add), because the
//! selections (FPS order, first-k ball hits, three nearest neighbours) decide which points
//! feed each layer and must match index for index.

/// A point in radar coordinates (metres).
pub type Xyz = [f32; 3];

/// Squared Euclidean distance, summed in the kernels' order.
#[inline]
pub fn dist2(a: &Xyz, b: &Xyz) -> f32 {
    let dx = a[0] - b[0];
    let dy = a[1] - b[1];
    let dz = a[2] - b[2];
    dx * dx + dy * dy + dz * dz
}

/// The CUDA launch width of `furthest_point_sampling`: the largest power of two ≤ n, capped
/// at 1024 (`opt_n_threads`).
fn fps_threads(n: usize) -> usize {
    let mut t = 1usize;
    while t * 2 <= n && t * 2 <= 1024 {
        t *= 2;
    }
    t
}

/// Farthest point sampling exactly as `sampling_gpu.cu`: starts at index 0, keeps the squared
/// distance to the selected set in `temp` (initially 1e10), and picks the argmax of
/// `min(temp, d²(last))` at each step. Ties are broken as the kernel breaks them: within a
/// thread (indices `t, t+T, …`) the first index wins (strict `>`), and the tree reduction keeps
/// the lower slot. When `npoint > n`, once every point is selected all of `temp` is 0 and the
/// kernel returns index 0 for the remaining slots.
///
/// An empty input gives an empty output (the kernel would read out of bounds).
pub fn farthest_point_sample(xyz: &[Xyz], npoint: usize) -> Vec<usize> {
    let n = xyz.len();
    if n == 0 || npoint == 0 {
        return Vec::new();
    }
    let threads = fps_threads(n);
    let mut temp = vec![1e10f32; n];
    let mut out = Vec::with_capacity(npoint);
    let mut best_v = vec![0f32; threads];
    let mut best_i = vec![0usize; threads];
    let mut old = 0usize;
    out.push(old);
    for _ in 1..npoint {
        let p = xyz[old];
        for t in 0..threads {
            let mut best = -1f32;
            let mut besti = 0usize;
            let mut k = t;
            while k < n {
                let d = dist2(&xyz[k], &p);
                let d2 = d.min(temp[k]);
                temp[k] = d2;
                if d2 > best {
                    best = d2;
                    besti = k;
                }
                k += threads;
            }
            best_v[t] = best;
            best_i[t] = besti;
        }
        // The kernel's shared-memory tree reduction: slot i merges slot i + s, keeping i on ties.
        let mut s = threads / 2;
        while s >= 1 {
            for i in 0..s {
                let (v1, v2) = (best_v[i], best_v[i + s]);
                if v2 > v1 {
                    best_v[i] = v2;
                    best_i[i] = best_i[i + s];
                }
            }
            s /= 2;
        }
        old = best_i[0];
        out.push(old);
        if best_v[0] <= 0.0 {
            // Every remaining temp is 0: the kernel now returns index 0 for every later step
            // (each thread's first index wins, the reduction keeps slot 0, whose first index is 0).
            out.resize(npoint, 0);
            break;
        }
    }
    out
}

/// Ball query exactly as `ball_query_gpu.cu`: scan `xyz` in index order, keep the first
/// `nsample` points with `d² < r²` (strict); on the first hit every slot is filled with it, so
/// short lists are padded with the first neighbour. With no hit the slots stay 0 (the kernel's
/// zero-initialised output); that cannot happen when the centre is a member of `xyz`.
pub fn ball_query(xyz: &[Xyz], centre: &Xyz, radius: f32, nsample: usize, out: &mut Vec<usize>) {
    out.clear();
    out.resize(nsample, 0);
    let r2 = radius * radius;
    let mut cnt = 0usize;
    for (k, p) in xyz.iter().enumerate() {
        if cnt >= nsample {
            break;
        }
        if dist2(centre, p) < r2 {
            if cnt == 0 {
                out.iter_mut().for_each(|o| *o = k);
            }
            out[cnt] = k;
            cnt += 1;
        }
    }
}

/// `three_nn` + the Python-side weights of `PointnetFPModule`: the three smallest squared
/// distances by strict `<` insertion (the earliest index wins ties), then
/// `w_i = (1/(√d_i + 1e-8)) / Σ_j (1/(√d_j + 1e-8))`.
///
/// With fewer than three known points the kernel's initial values remain: index 0 at distance
/// 1e40 (which is `inf` in `f32`), giving weight 0 for those slots.
pub fn three_nn_weights(known: &[Xyz], query: &Xyz) -> ([usize; 3], [f32; 3]) {
    let (mut b1, mut b2, mut b3) = (f32::INFINITY, f32::INFINITY, f32::INFINITY);
    let (mut i1, mut i2, mut i3) = (0usize, 0usize, 0usize);
    for (k, p) in known.iter().enumerate() {
        let d = dist2(query, p);
        if d < b1 {
            b3 = b2;
            i3 = i2;
            b2 = b1;
            i2 = i1;
            b1 = d;
            i1 = k;
        } else if d < b2 {
            b3 = b2;
            i3 = i2;
            b2 = d;
            i2 = k;
        } else if d < b3 {
            b3 = d;
            i3 = k;
        }
    }
    let r = [
        1.0 / (b1.sqrt() + 1e-8),
        1.0 / (b2.sqrt() + 1e-8),
        1.0 / (b3.sqrt() + 1e-8),
    ];
    let norm = r[0] + r[1] + r[2];
    // norm is 0 only without any known point; then every weight is 0.
    let w = if norm > 0.0 {
        [r[0] / norm, r[1] / norm, r[2] / norm]
    } else {
        [0.0; 3]
    };
    ([i1, i2, i3], w)
}

/// `three_interpolate`: `out[c] = Σ_k w_k · feat[idx_k][c]` over rows of a row-major
/// `(n, channels)` matrix.
pub fn three_interpolate(feat: &[f32], channels: usize, idx: &[usize; 3], w: &[f32; 3], out: &mut [f32]) {
    let (a, b, c) = (
        &feat[idx[0] * channels..(idx[0] + 1) * channels],
        &feat[idx[1] * channels..(idx[1] + 1) * channels],
        &feat[idx[2] * channels..(idx[2] + 1) * channels],
    );
    for ch in 0..channels {
        out[ch] = w[0] * a[ch] + w[1] * b[ch] + w[2] * c[ch];
    }
}

/// Gather rows of a row-major `(n, channels)` matrix.
pub fn gather_rows(feat: &[f32], channels: usize, idx: &[usize]) -> Vec<f32> {
    let mut out = Vec::with_capacity(idx.len() * channels);
    for &i in idx {
        out.extend_from_slice(&feat[i * channels..(i + 1) * channels]);
    }
    out
}

/// The `k` nearest points of `cloud` to `query`, ranked by direct differences `(x−y)²`
/// summed in `f64` (the golden data's advice: the original's `−2ab + a² + b²` expansion is
/// less accurate than the gap between the 16th and 17th neighbours). Returned ascending by
/// (distance, index). With fewer than `k` points, all of them are returned (the original
/// crashed there); the cost volume then sums over the neighbours that exist.
pub fn knn(cloud: &[Xyz], query: &Xyz, k: usize, scratch: &mut Vec<(f64, usize)>) -> Vec<usize> {
    scratch.clear();
    scratch.extend(cloud.iter().enumerate().map(|(i, p)| {
        let dx = p[0] as f64 - query[0] as f64;
        let dy = p[1] as f64 - query[1] as f64;
        let dz = p[2] as f64 - query[2] as f64;
        (dx * dx + dy * dy + dz * dz, i)
    }));
    let cmp = |a: &(f64, usize), b: &(f64, usize)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
    let k = k.min(scratch.len());
    if k == 0 {
        return Vec::new();
    }
    if k < scratch.len() {
        scratch.select_nth_unstable_by(k - 1, cmp);
        scratch.truncate(k);
    }
    scratch.sort_unstable_by(cmp);
    scratch.iter().map(|&(_, i)| i).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fps_matches_documented_kernel_emulation() {
        // §2.8 of the model doc: an exact kernel emulation with N=10, npoint=16 gives this
        // order for its points; here we only check the structural rules on a fixed cloud.
        let pts: Vec<Xyz> = (0..10).map(|i| [i as f32, (i * i) as f32 * 0.1, 0.0]).collect();
        let idx = farthest_point_sample(&pts, 16);
        assert_eq!(idx.len(), 16);
        assert_eq!(idx[0], 0);
        let mut first: Vec<usize> = idx[..10].to_vec();
        first.sort_unstable();
        assert_eq!(first, (0..10).collect::<Vec<_>>());
        assert!(idx[10..].iter().all(|&i| i == 0));
        assert_eq!(idx[1], 9, "farthest from point 0 is the last point");
    }

    #[test]
    fn ball_query_pads_with_first_hit() {
        let pts: Vec<Xyz> = vec![[10.0, 0.0, 0.0], [0.5, 0.0, 0.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]];
        let mut out = Vec::new();
        ball_query(&pts, &[0.0, 0.0, 0.0], 1.0, 4, &mut out);
        // [1.0,0,0] is at d² = 1 = r²: excluded by the strict test.
        assert_eq!(out, vec![1, 2, 1, 1]);
    }

    #[test]
    fn three_nn_earliest_wins_ties() {
        let known: Vec<Xyz> = vec![[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]];
        let (idx, w) = three_nn_weights(&known, &[0.0, 0.0, 0.0]);
        assert_eq!(idx, [0, 1, 2]);
        for x in w {
            assert!((x - 1.0 / 3.0).abs() < 1e-6);
        }
    }
}
