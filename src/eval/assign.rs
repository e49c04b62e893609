//! The evaluator's assignment objectives, on the tracker's exact f64 Hungarian solver
//! ([`crate::tracker::assignment::min_cost_assignment`]; why hand-written: see there).
//! Scaling IoU to integers for a crate's integer solver would make the lexicographic
//! "most pairs, then largest IoU sum" objective approximate.

pub use crate::tracker::assignment::min_cost_assignment;

/// The AB3DMOT matching objective (metrics.md §3.1): among pairs with `allowed`, the largest
/// number of pairs, and among those the largest IoU sum. `iou` is `rows × cols` row-major.
///
/// Implemented as Hungarian on `1 − IoU` with forbidden pairs at cost `min(rows, cols) + 1`
/// (metrics.md §13): allowed costs lie in [0, 1), so one more allowed pair always outweighs any
/// change of the IoU sum. Forbidden pairs in the solution are dropped.
pub fn match_most_then_iou(
    iou: &[f64],
    rows: usize,
    cols: usize,
    allowed: impl Fn(f64) -> bool,
) -> Vec<(usize, usize)> {
    // ratrack2024's pair-counted IoU can exceed 1 (negative costs): widen the forbidden cost
    // so that one more allowed pair still outweighs any change of the IoU sum. With IoU ≤ 1
    // this is `min(rows, cols) + 1`, as before.
    let min_cost = iou
        .iter()
        .filter(|&&x| allowed(x))
        .fold(0.0f64, |m, &x| m.min(1.0 - x));
    let big = rows.min(cols) as f64 * (1.0 - min_cost) + 1.0;
    let cost: Vec<f64> = iou
        .iter()
        .map(|&x| if allowed(x) { 1.0 - x } else { big })
        .collect();
    min_cost_assignment(&cost, rows, cols)
        .into_iter()
        .filter(|&(r, c)| allowed(iou[r * cols + c]))
        .collect()
}

/// Maximum-weight assignment (TrackEval's `linear_sum_assignment(-score)`): every row or column
/// assigned, zero-weight pairs included.
pub fn max_weight_assignment(score: &[f64], rows: usize, cols: usize) -> Vec<(usize, usize)> {
    let cost: Vec<f64> = score.iter().map(|&x| -x).collect();
    min_cost_assignment(&cost, rows, cols)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn brute_min(cost: &[f64], rows: usize, cols: usize) -> f64 {
        // try all injections of the smaller side
        fn rec(
            cost: &[f64],
            rows: usize,
            cols: usize,
            r: usize,
            used: &mut Vec<bool>,
            acc: f64,
            best: &mut f64,
        ) {
            if r == rows {
                *best = best.min(acc);
                return;
            }
            for c in 0..cols {
                if !used[c] {
                    used[c] = true;
                    rec(
                        cost,
                        rows,
                        cols,
                        r + 1,
                        used,
                        acc + cost[r * cols + c],
                        best,
                    );
                    used[c] = false;
                }
            }
        }
        let (cost, rows, cols) = if rows <= cols {
            (cost.to_vec(), rows, cols)
        } else {
            let mut t = vec![0.0; rows * cols];
            for r in 0..rows {
                for c in 0..cols {
                    t[c * rows + r] = cost[r * cols + c];
                }
            }
            (t, cols, rows)
        };
        let mut best = f64::INFINITY;
        rec(&cost, rows, cols, 0, &mut vec![false; cols], 0.0, &mut best);
        best
    }

    #[test]
    fn prefers_more_pairs_over_iou() {
        // GT0 overlaps P0 strongly and P1 weakly, GT1 only P0 weakly: two pairs beat one.
        let iou = [0.9, 0.3, 0.3, 0.0];
        let m = match_most_then_iou(&iou, 2, 2, |x| x >= 0.25);
        assert_eq!(m, vec![(0, 1), (1, 0)]);
    }

    #[test]
    fn forbidden_pairs_dropped() {
        let iou = [0.1, 0.2];
        assert!(match_most_then_iou(&iou, 1, 2, |x| x >= 0.25).is_empty());
        assert!(match_most_then_iou(&[], 0, 3, |x| x >= 0.25).is_empty());
    }

    proptest! {
        #[test]
        fn optimal_on_random_matrices(rows in 1usize..5, cols in 1usize..5, seed in any::<u64>()) {
            let mut s = seed;
            let cost: Vec<f64> = (0..rows * cols).map(|_| {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((s >> 33) % 1000) as f64 / 100.0
            }).collect();
            let pairs = min_cost_assignment(&cost, rows, cols);
            prop_assert_eq!(pairs.len(), rows.min(cols));
            let mut rs: Vec<usize> = pairs.iter().map(|p| p.0).collect();
            let mut cs: Vec<usize> = pairs.iter().map(|p| p.1).collect();
            rs.sort(); rs.dedup(); cs.sort(); cs.dedup();
            prop_assert_eq!(rs.len(), pairs.len());
            prop_assert_eq!(cs.len(), pairs.len());
            let total: f64 = pairs.iter().map(|&(r, c)| cost[r * cols + c]).sum();
            prop_assert!((total - brute_min(&cost, rows, cols)).abs() < 1e-9);
        }
    }
}
