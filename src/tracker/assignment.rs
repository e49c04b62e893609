//! Matching an affinity matrix: the [`Matcher`] trait and the Hungarian alternative.
//!
//! A matcher sees only the m×n affinity matrix (rows = previous tracks, columns = current
//! clusters, values in [0, 1], higher = more alike) and returns, per current cluster, the row
//! it continues or `None`. [`super::sinkhorn::SinkhornMatcher`] is RaTrack's;
//! [`HungarianMatcher`] is the optimal one-to-one assignment with the same gate.
//!
//! Why a hand-written Hungarian: `pathfinding::kuhn_munkres` needs `Ord` integer weights (so
//! f64 affinities would have to be quantised) and panics when rows > columns; `lapjv` takes
//! only square ndarray matrices. The shortest-augmenting-path algorithm below is ~40 lines,
//! O(n²m), exact on f64, handles rectangular input and is checked against brute force.

use nalgebra::DMatrix;

/// Turns an affinity matrix (rows = previous tracks, columns = current clusters) into matches.
pub trait Matcher {
    /// For each column j: `Some(i)` if current cluster j continues previous track i.
    /// Each row is used at most once.
    fn match_affinity(&self, affinity: &DMatrix<f64>) -> Vec<Option<usize>>;
}

/// Minimum-cost assignment of a rectangular cost matrix: each row to at most one column and
/// each column to at most one row, with min(rows, cols) pairs; `result[r]` is row r's column.
/// Costs must be finite.
pub fn linear_assignment(cost: &DMatrix<f64>) -> Vec<Option<usize>> {
    let (r, c) = cost.shape();
    let mut out = vec![None; r];
    for (row, col) in assignment_pairs(r, c, |i, j| cost[(i, j)]) {
        out[row] = Some(col);
    }
    out
}

/// The same on a dense row-major `rows × cols` slice; returns `(row, col)` pairs sorted by
/// row (the evaluator's per-frame matching uses this).
pub fn min_cost_assignment(cost: &[f64], rows: usize, cols: usize) -> Vec<(usize, usize)> {
    debug_assert_eq!(cost.len(), rows * cols);
    assignment_pairs(rows, cols, |i, j| cost[i * cols + j])
}

fn assignment_pairs(
    rows: usize,
    cols: usize,
    cost: impl Fn(usize, usize) -> f64,
) -> Vec<(usize, usize)> {
    if rows == 0 || cols == 0 {
        return Vec::new();
    }
    if rows <= cols {
        hungarian_rows_le_cols(rows, cols, cost)
            .into_iter()
            .enumerate()
            .collect()
    } else {
        let mut pairs: Vec<(usize, usize)> = hungarian_rows_le_cols(cols, rows, |i, j| cost(j, i))
            .into_iter()
            .enumerate()
            .map(|(c, r)| (r, c))
            .collect();
        pairs.sort_unstable();
        pairs
    }
}

/// Shortest augmenting path Hungarian (potentials u, v), n <= m; returns each row's column.
fn hungarian_rows_le_cols(n: usize, m: usize, a: impl Fn(usize, usize) -> f64) -> Vec<usize> {
    const INF: f64 = f64::INFINITY;
    let mut u = vec![0.0; n + 1];
    let mut v = vec![0.0; m + 1];
    let mut p = vec![0usize; m + 1]; // p[j] = row (1-based) assigned to column j, 0 = none
    let mut way = vec![0usize; m + 1];
    // Scratch reused across rows: the evaluator calls this once per frame and component.
    let mut minv = vec![INF; m + 1];
    let mut used = vec![false; m + 1];
    for i in 1..=n {
        p[0] = i;
        let mut j0 = 0usize;
        minv.iter_mut().for_each(|x| *x = INF);
        used.iter_mut().for_each(|x| *x = false);
        loop {
            used[j0] = true;
            let i0 = p[j0];
            let mut delta = INF;
            let mut j1 = 0usize;
            for j in 1..=m {
                if !used[j] {
                    let cur = a(i0 - 1, j - 1) - u[i0] - v[j];
                    if cur < minv[j] {
                        minv[j] = cur;
                        way[j] = j0;
                    }
                    if minv[j] < delta {
                        delta = minv[j];
                        j1 = j;
                    }
                }
            }
            if j1 == 0 {
                // Only possible with non-finite costs; stop rather than loop.
                break;
            }
            for j in 0..=m {
                if used[j] {
                    u[p[j]] += delta;
                    v[j] -= delta;
                } else {
                    minv[j] -= delta;
                }
            }
            j0 = j1;
            if p[j0] == 0 {
                break;
            }
        }
        loop {
            let j1 = way[j0];
            p[j0] = p[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    let mut ans = vec![0usize; n];
    for j in 1..=m {
        if p[j] != 0 {
            ans[p[j] - 1] = j - 1;
        }
    }
    ans
}

/// Optimal one-to-one matching maximising the total affinity over the pairs that pass the
/// gate (affinity >= `min_affinity`); every row and column may also stay unmatched.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HungarianMatcher {
    pub min_affinity: f64,
}

impl Matcher for HungarianMatcher {
    fn match_affinity(&self, affinity: &DMatrix<f64>) -> Vec<Option<usize>> {
        let (m, n) = affinity.shape();
        if m == 0 || n == 0 {
            return vec![None; n];
        }
        // Square (m+n) problem: rows = m tracks + n "cluster unmatched" dummies, columns = n
        // clusters + m "track unmatched" dummies. Forbidden pairs cost more than any
        // all-unmatched solution, so they are never chosen.
        let forbid = 1.0 + (m + n) as f64 * 2.0;
        let size = m + n;
        let cost = DMatrix::from_fn(size, size, |r, c| match (r < m, c < n) {
            (true, true) => {
                let a = affinity[(r, c)];
                if a >= self.min_affinity && a.is_finite() {
                    -a.min(1.0)
                } else {
                    forbid
                }
            }
            (true, false) => {
                if c - n == r {
                    0.0
                } else {
                    forbid
                }
            }
            (false, true) => {
                if r - m == c {
                    0.0
                } else {
                    forbid
                }
            }
            (false, false) => 0.0,
        });
        let asg = linear_assignment(&cost);
        let mut out = vec![None; n];
        for (r, c) in asg.iter().enumerate().take(m) {
            if let Some(c) = *c {
                if c < n && cost[(r, c)] < forbid {
                    out[c] = Some(r);
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn brute_min(cost: &DMatrix<f64>) -> f64 {
        // rows <= cols assumed; try every injective map rows → cols.
        fn rec(cost: &DMatrix<f64>, row: usize, used: &mut Vec<bool>) -> f64 {
            if row == cost.nrows() {
                return 0.0;
            }
            let mut best = f64::INFINITY;
            for c in 0..cost.ncols() {
                if !used[c] {
                    used[c] = true;
                    best = best.min(cost[(row, c)] + rec(cost, row + 1, used));
                    used[c] = false;
                }
            }
            best
        }
        rec(cost, 0, &mut vec![false; cost.ncols()])
    }

    proptest! {
        #[test]
        fn hungarian_is_optimal(r in 1usize..6, extra in 0usize..3, vals in proptest::collection::vec(-5.0f64..5.0, 64)) {
            let c = r + extra;
            let cost = DMatrix::from_fn(r, c, |i, j| vals[i * 8 + j]);
            let asg = linear_assignment(&cost);
            let mut seen = vec![false; c];
            let mut total = 0.0;
            for (i, a) in asg.iter().enumerate() {
                let j = a.unwrap();
                prop_assert!(!seen[j]);
                seen[j] = true;
                total += cost[(i, j)];
            }
            prop_assert!((total - brute_min(&cost)).abs() < 1e-9);
            // Transposed input gives the same optimum.
            let t = linear_assignment(&cost.transpose());
            let total_t: f64 = t.iter().enumerate().filter_map(|(j, i)| i.map(|i| cost[(i, j)])).sum();
            prop_assert!((total_t - total).abs() < 1e-9);
        }
    }

    #[test]
    fn hungarian_matcher_prefers_global_optimum_and_gates() {
        // Greedy would take (0,0)=0.9 then (1,1)=0.1; optimal is (0,1)+(1,0) = 0.8+0.8.
        let aff = DMatrix::from_row_slice(2, 2, &[0.9, 0.8, 0.8, 0.1]);
        assert_eq!(
            HungarianMatcher { min_affinity: 0.01 }.match_affinity(&aff),
            vec![Some(1), Some(0)]
        );
        // Gate: (1,1) is below the gate and must not be used.
        let aff = DMatrix::from_row_slice(2, 2, &[0.9, 0.0, 0.0, 0.005]);
        assert_eq!(
            HungarianMatcher { min_affinity: 0.01 }.match_affinity(&aff),
            vec![Some(0), None]
        );
        let aff = DMatrix::from_row_slice(3, 1, &[0.2, 0.7, 0.3]);
        assert_eq!(
            HungarianMatcher { min_affinity: 0.01 }.match_affinity(&aff),
            vec![Some(1)]
        );
    }
}
