//! DBSCAN with exactly scikit-learn's semantics, on kiddo radius queries.
//!
//! This reproduces `sklearn.cluster.DBSCAN(eps, min_samples).fit_predict(X)` (Euclidean metric,
//! no sample weights) label for label:
//!
//! * the neighbourhood of a point is every point (itself included) at distance `<= eps`,
//!   computed in f64 as `Σ (a_k − b_k)² <= eps²` (what scikit-learn's k-d tree compares);
//! * a point is *core* iff its neighbourhood has at least `min_samples` points, the point
//!   itself counted;
//! * clusters are grown in scikit-learn's `dbscan_inner` order: scan the points by index, and
//!   from every core point that has no label yet run a depth-first expansion that labels every
//!   reachable point and continues only through core points. So cluster labels are numbered in
//!   order of each cluster's **lowest core-point index**, and a border point reachable from
//!   several clusters belongs to the one numbered first (the lowest-numbered cluster reaching
//!   it). With `min_samples <= 2` every clustered point is core, so labels follow each
//!   cluster's lowest point index, which is what RaTrack relies on.
//! * non-core points reached by no cluster are noise (label −1).
//!
//! Because a whole cluster is expanded before the next one starts, the labels do not depend
//! on the order in which a radius query returns neighbours.
//!
//! The feature dimension is a const generic: `D = 4` for the classical tracker's weighted
//! `[x, y, z, v]`, `D = 8` for RaTrack's `[x, y, z, fx, fy, fz, v_r, f0]`.

use kiddo::{ImmutableKdTree, SquaredEuclidean};

/// Label of a point that belongs to no cluster.
pub const NOISE: i32 = -1;

/// Invalid DBSCAN input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DbscanError {
    #[error("DBSCAN eps must be finite and > 0 (got {0})")]
    Eps(f64),
    #[error("DBSCAN min_samples must be >= 1")]
    MinSamples,
    #[error("DBSCAN input point {index} has a non-finite feature")]
    NonFinite { index: usize },
}

/// Checked DBSCAN parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dbscan {
    eps: f64,
    min_samples: usize,
}

/// Labels and core flags of one DBSCAN run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DbscanResult {
    /// Per input point: its cluster (0, 1, …) or [`NOISE`].
    pub labels: Vec<i32>,
    /// Per input point: whether it is a core point.
    pub core: Vec<bool>,
    /// Number of clusters.
    pub n_clusters: usize,
}

impl DbscanResult {
    /// The clusters as point-index lists, cluster `k` at position `k`, indices ascending.
    pub fn clusters(&self) -> Vec<Vec<usize>> {
        clusters_from_labels(&self.labels, self.n_clusters)
    }
}

/// Group point indices by label (labels `0..n_clusters`, noise dropped), indices ascending.
pub fn clusters_from_labels(labels: &[i32], n_clusters: usize) -> Vec<Vec<usize>> {
    let mut out = vec![Vec::new(); n_clusters];
    for (i, &l) in labels.iter().enumerate() {
        if l >= 0 && (l as usize) < n_clusters {
            out[l as usize].push(i);
        }
    }
    out
}

impl Dbscan {
    /// `eps` > 0 and finite, `min_samples` >= 1 (scikit-learn's constraints).
    pub fn new(eps: f64, min_samples: usize) -> Result<Self, DbscanError> {
        if !(eps.is_finite() && eps > 0.0) {
            return Err(DbscanError::Eps(eps));
        }
        if min_samples == 0 {
            return Err(DbscanError::MinSamples);
        }
        Ok(Self { eps, min_samples })
    }

    pub fn eps(&self) -> f64 {
        self.eps
    }
    pub fn min_samples(&self) -> usize {
        self.min_samples
    }

    /// The neighbourhood lists (each including the point itself, ascending) via kiddo.
    ///
    /// kiddo is queried with a radius a hair larger than `eps²` and every candidate is then
    /// re-tested with the exact f64 `<=` rule, so boundary cases do not depend on kiddo's
    /// internal arithmetic.
    pub fn neighbourhoods<const D: usize>(
        &self,
        points: &[[f64; D]],
    ) -> Result<Vec<Vec<u32>>, DbscanError> {
        for (index, p) in points.iter().enumerate() {
            if p.iter().any(|v| !v.is_finite()) {
                return Err(DbscanError::NonFinite { index });
            }
        }
        let n = points.len();
        let eps2 = self.eps * self.eps;
        let mut out: Vec<Vec<u32>> = Vec::with_capacity(n);
        if n == 0 {
            return Ok(out);
        }
        // Tiny sets: a tree costs more than it saves; the exact test is the same either way.
        if n <= 16 {
            for a in points {
                let nb: Vec<u32> = (0..n as u32)
                    .filter(|&j| squared_distance(a, &points[j as usize]) <= eps2)
                    .collect();
                out.push(nb);
            }
            return Ok(out);
        }
        let tree: ImmutableKdTree<f64, D> = match ImmutableKdTree::new_from_slice(points) {
            Ok(t) => t,
            Err(_) => return Ok(brute_neighbourhoods(points, eps2)),
        };
        let query_r2 = eps2 * (1.0 + 1e-9) + f64::MIN_POSITIVE;
        for a in points {
            let found = tree
                .query(a)
                .within::<SquaredEuclidean<f64>>(query_r2)
                .unsorted()
                .execute();
            let mut nb: Vec<u32> = found
                .into_iter()
                .map(|r| r.item)
                .filter(|&j| squared_distance(a, &points[j as usize]) <= eps2)
                .collect();
            nb.sort_unstable();
            out.push(nb);
        }
        Ok(out)
    }

    /// Cluster `points`; see the module docs for the exact rules.
    pub fn fit<const D: usize>(&self, points: &[[f64; D]]) -> Result<DbscanResult, DbscanError> {
        let nbhd = self.neighbourhoods(points)?;
        Ok(self.fit_neighbourhoods(&nbhd))
    }

    /// scikit-learn's `dbscan_inner` on precomputed neighbourhoods (each including the point).
    pub fn fit_neighbourhoods(&self, nbhd: &[Vec<u32>]) -> DbscanResult {
        let n = nbhd.len();
        let core: Vec<bool> = nbhd.iter().map(|nb| nb.len() >= self.min_samples).collect();
        let mut labels = vec![NOISE; n];
        let mut label = 0i32;
        let mut stack: Vec<usize> = Vec::new();
        for start in 0..n {
            if labels[start] != NOISE || !core[start] {
                continue;
            }
            let mut i = start;
            loop {
                if labels[i] == NOISE {
                    labels[i] = label;
                    if core[i] {
                        for &v in &nbhd[i] {
                            if labels[v as usize] == NOISE {
                                stack.push(v as usize);
                            }
                        }
                    }
                }
                match stack.pop() {
                    Some(v) => i = v,
                    None => break,
                }
            }
            label += 1;
        }
        DbscanResult {
            labels,
            core,
            n_clusters: label as usize,
        }
    }
}

/// Convenience: `Dbscan::new(eps, min_samples)?.fit(points)`.
pub fn dbscan<const D: usize>(
    points: &[[f64; D]],
    eps: f64,
    min_samples: usize,
) -> Result<DbscanResult, DbscanError> {
    Dbscan::new(eps, min_samples)?.fit(points)
}

/// `Σ (a_k − b_k)²`, summed in index order (scikit-learn's reduced Euclidean distance).
#[inline]
pub fn squared_distance<const D: usize>(a: &[f64; D], b: &[f64; D]) -> f64 {
    let mut s = 0.0;
    for k in 0..D {
        let d = a[k] - b[k];
        s += d * d;
    }
    s
}

fn brute_neighbourhoods<const D: usize>(points: &[[f64; D]], eps2: f64) -> Vec<Vec<u32>> {
    let n = points.len();
    points
        .iter()
        .map(|a| {
            (0..n as u32)
                .filter(|&j| squared_distance(a, &points[j as usize]) <= eps2)
                .collect()
        })
        .collect()
}

/// Multiply each feature column by its weight (e.g. to put m and m/s on one scale).
pub fn weighted<const D: usize>(points: &[[f64; D]], weights: &[f64; D]) -> Vec<[f64; D]> {
    points
        .iter()
        .map(|p| {
            let mut q = *p;
            for k in 0..D {
                q[k] *= weights[k];
            }
            q
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn labels<const D: usize>(p: &[[f64; D]], eps: f64, ms: usize) -> Vec<i32> {
        dbscan(p, eps, ms).unwrap().labels
    }

    #[test]
    fn eps_boundary_is_inclusive() {
        let p = [[0.0, 0.0], [1.5, 0.0], [10.0, 0.0]];
        assert_eq!(labels(&p, 1.5, 2), vec![0, 0, -1]);
        let p = [[0.0, 0.0], [1.5000001, 0.0]];
        assert_eq!(labels(&p, 1.5, 2), vec![-1, -1]);
    }

    #[test]
    fn min_samples_counts_the_point_itself() {
        // Three collinear points 1 apart: the middle one has 3 neighbours (itself included).
        let p = [[0.0], [1.0], [2.0]];
        assert_eq!(labels(&p, 1.0, 3), vec![0, 0, 0]);
        assert_eq!(dbscan(&p, 1.0, 3).unwrap().core, vec![false, true, false]);
        assert_eq!(labels(&p, 1.0, 4), vec![-1, -1, -1]);
        // min_samples = 1: every point is a cluster of its own at least.
        assert_eq!(labels(&[[0.0], [5.0]], 1.0, 1), vec![0, 1]);
    }

    #[test]
    fn labels_follow_lowest_core_index() {
        // Cluster B (points 1,2) has its first core point before cluster A's (3,4,0):
        // point 0 is a border point of A, A's first core point is 3.
        let p = [[10.0], [0.0], [0.5], [11.0], [11.5]];
        // eps 1: neighbourhoods: 0:{0,3} 1:{1,2} 2:{1,2} 3:{0,3,4} 4:{3,4}
        // min_samples 3: core = 3 only → cluster 0 = {0,3,4}; 1, 2 noise.
        assert_eq!(labels(&p, 1.0, 3), vec![0, -1, -1, 0, 0]);
        // min_samples 2: all core; the cluster containing point 0 comes first.
        assert_eq!(labels(&p, 1.0, 2), vec![0, 1, 1, 0, 0]);
        // Now make point 0 a border point whose cluster starts at index 3, after cluster {1,2,5}.
        let p = [[10.0], [0.0], [0.5], [11.0], [11.5], [0.9]];
        // 0:{0,3} border, 1:{1,2,5} core, 2:{1,2,5} core, 3:{0,3,4} core, 4:{3,4} border,
        // 5:{1,2,5} core. Cluster {1,2,5} starts at core point 1, so it is cluster 0 although
        // the other cluster holds the lowest point index (0).
        assert_eq!(labels(&p, 1.0, 3), vec![1, 0, 0, 1, 1, 0]);
    }

    #[test]
    fn border_point_goes_to_first_expanded_cluster() {
        // Two dense groups and a border point (index 2) exactly eps from one core point of
        // each group, itself not core. Values are exact in binary, so the `<=` ties are exact.
        let p = [[0.0], [0.5], [1.5], [2.5], [3.0], [-0.5], [3.5]];
        let r = dbscan(&p, 1.0, 4).unwrap();
        // 0:{0,1,5} 1:{0,1,2,5} core 2:{1,2,3} border 3:{2,3,4,6} core 4:{3,4,6} 5:{0,1,5} 6:{3,4,6}
        assert_eq!(r.core, vec![false, true, false, true, false, false, false]);
        // Cluster 0 starts at core point 1 and takes 0, 2, 5; cluster 1 starts at core point 3
        // and takes 4, 6, but not 2, which is already labelled.
        assert_eq!(r.labels, vec![0, 0, 0, 1, 1, 0, 1]);
    }

    #[test]
    fn tree_and_brute_paths_agree() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let pts: Vec<[f64; 3]> = (0..300)
            .map(|_| {
                [
                    rng.random_range(0.0..20.0),
                    rng.random_range(0.0..20.0),
                    rng.random_range(0.0..2.0),
                ]
            })
            .collect();
        let d = Dbscan::new(1.0, 3).unwrap();
        let a = d.neighbourhoods(&pts).unwrap();
        let b = brute_neighbourhoods(&pts, 1.0);
        assert_eq!(a, b);
    }

    #[test]
    fn rejects_bad_input() {
        assert!(Dbscan::new(0.0, 2).is_err());
        assert!(Dbscan::new(f64::NAN, 2).is_err());
        assert!(Dbscan::new(1.0, 0).is_err());
        assert_eq!(
            dbscan(&[[0.0], [f64::NAN]], 1.0, 2).unwrap_err(),
            DbscanError::NonFinite { index: 1 }
        );
        assert_eq!(dbscan::<2>(&[], 1.0, 2).unwrap().n_clusters, 0);
    }
}
