//! Detection by clustering (`Track4D.clustering`): the 139-d point descriptors of the moving
//! points, the 8 DBSCAN features, and DBSCAN itself.

/// Channels of a point descriptor (`pc1_features_warp`):
/// `[warp 0:3 | xyz 3:6 | flow 6:9 | RCS 9 | v_r 10 | prop_features 11:139]`.
pub const DESC: usize = 139;
/// DBSCAN `eps` and `min_samples` (config `min_obj_points`).
pub const DBSCAN_EPS: f64 = 1.5;
pub const DBSCAN_MIN_SAMPLES: usize = 2;

/// Which descriptor channels feed DBSCAN.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum DbscanSlice {
    /// The original `[3:9] ++ [10:12]` = `[x, y, z, fx, fy, fz, v_r, prop_features[0]]`
    /// (the checkpoint was used with it).
    #[default]
    Original,
    /// The probably intended `[3:9] ++ [9:11]` = `[x, y, z, fx, fy, fz, RCS, v_r]`.
    RcsVr,
}

/// The 8 DBSCAN features of each descriptor row.
pub fn dbscan_features(desc: &[f32], slice: DbscanSlice) -> Vec<[f32; 8]> {
    let extra = match slice {
        DbscanSlice::Original => 10,
        DbscanSlice::RcsVr => 9,
    };
    desc.chunks_exact(DESC)
        .map(|d| {
            let mut f = [0f32; 8];
            f[..6].copy_from_slice(&d[3..9]);
            f[6..].copy_from_slice(&d[extra..extra + 2]);
            f
        })
        .collect()
}

/// sklearn's `DBSCAN(eps, min_samples).fit_predict` on Euclidean features: neighbourhoods are
/// `d ≤ eps` including the point itself, a point is core with at least `min_samples`
/// neighbours, clusters grow from core points in index order (labels in order of their first
/// core point), border points take the first cluster that reaches them, the rest are −1.
/// Distances are direct differences in f64 (the features are f32).
pub fn dbscan(features: &[[f32; 8]], eps: f64, min_samples: usize) -> Vec<i64> {
    let n = features.len();
    let eps2 = eps * eps;
    let d2 = |a: &[f32; 8], b: &[f32; 8]| -> f64 {
        a.iter().zip(b).map(|(x, y)| {
            let d = *x as f64 - *y as f64;
            d * d
        }).sum()
    };
    let neighbours: Vec<Vec<usize>> = (0..n)
        .map(|i| (0..n).filter(|&j| d2(&features[i], &features[j]) <= eps2).collect())
        .collect();
    let core: Vec<bool> = neighbours.iter().map(|nb| nb.len() >= min_samples).collect();
    let mut labels = vec![-1i64; n];
    let mut next = 0i64;
    let mut stack = Vec::new();
    for i in 0..n {
        if labels[i] != -1 || !core[i] {
            continue;
        }
        labels[i] = next;
        stack.push(i);
        while let Some(p) = stack.pop() {
            if !core[p] {
                continue;
            }
            for &q in &neighbours[p] {
                if labels[q] == -1 {
                    labels[q] = next;
                    if core[q] {
                        stack.push(q);
                    }
                }
            }
        }
        next += 1;
    }
    labels
}

/// Cluster members (indices into the moving points, ascending) per label 0..K.
pub fn clusters_from_labels(labels: &[i64]) -> Vec<Vec<usize>> {
    let k = labels.iter().copied().max().map_or(0, |m| (m + 1).max(0) as usize);
    let mut out = vec![Vec::new(); k];
    for (i, &l) in labels.iter().enumerate() {
        if l >= 0 {
            out[l as usize].push(i);
        }
    }
    out
}
