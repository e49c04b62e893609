//! Log-domain Sinkhorn with a dustbin, and RaTrack's mutual-best matching with a gate.
//!
//! [`log_optimal_transport`] is SuperGlue's `log_optimal_transport` as RaTrack calls it
//! (`models/utils/track4d_utils.py`): the m×n score matrix is padded with one dustbin row and
//! one dustbin column, all holding the fixed score `alpha`; the marginals are 1 for every real
//! row and column, `n` for the dustbin row and `m` for the dustbin column, all divided by
//! `m + n`; `iters` alternating log-domain row and column normalisations follow; the result is
//! the log transport plan multiplied by `m + n`. So `exp` of a real row sums to 1, of the
//! dustbin row to `n`, of a real column to 1 and of the dustbin column to `m` (columns exactly,
//! rows up to convergence, because the column update comes last).
//!
//! RaTrack uses the affinities in (0, 1) directly as scores, `alpha = 0.9` and 500 iterations
//! (the learnable `bin_score` is never used). [`mutual_best`] then keeps (i, j) only if j is
//! the best column of row i and i the best row of column j over the inner m×n block (dustbins
//! ignored, first index wins ties as `torch.max` does), and [`SinkhornMatcher`] finally
//! rejects a match whose raw affinity is below the gate (RaTrack: 0.01).

use nalgebra::DMatrix;

use super::assignment::Matcher;

/// Result of [`log_optimal_transport_with_stats`].
#[derive(Debug, Clone, PartialEq)]
pub struct Transport {
    /// (m+1)×(n+1) log transport plan times (m+n); last row and column are the dustbins.
    pub log_plan: DMatrix<f64>,
    /// Iterations actually run: fewer than `iters` with a tolerance, or once an iteration
    /// changes no potential by a single bit (a fixed point: every later iteration would
    /// repeat it exactly, so stopping there gives the same bytes as running them all).
    pub iterations: usize,
}

#[inline]
fn log_sum_exp(it: impl Iterator<Item = f64> + Clone) -> f64 {
    let mx = it.clone().fold(f64::NEG_INFINITY, f64::max);
    if mx == f64::NEG_INFINITY {
        return f64::NEG_INFINITY;
    }
    if mx == f64::INFINITY {
        return f64::INFINITY;
    }
    mx + it.map(|x| (x - mx).exp()).sum::<f64>().ln()
}

/// SuperGlue/RaTrack log-domain optimal transport with a dustbin (see module docs).
///
/// `scores` is m×n (rows = previous objects, columns = current objects). Returns the
/// (m+1)×(n+1) log plan. With m = 0 or n = 0 the plan is just the dustbin entries.
pub fn log_optimal_transport(scores: &DMatrix<f64>, alpha: f64, iters: usize) -> DMatrix<f64> {
    log_optimal_transport_with_stats(scores, alpha, iters, 0.0).log_plan
}

/// As [`log_optimal_transport`], stopping early once an iteration changes the row potentials
/// by less than `tolerance` (a log-space bound on the row-marginal error); `tolerance = 0`
/// runs exactly `iters` iterations, as RaTrack.
pub fn log_optimal_transport_with_stats(
    scores: &DMatrix<f64>,
    alpha: f64,
    iters: usize,
    tolerance: f64,
) -> Transport {
    let (m, n) = scores.shape();
    let (rows, cols) = (m + 1, n + 1);
    let (mut z, log_mu, log_nu, norm) = padded_problem(scores, alpha);
    if m + n == 0 {
        return Transport {
            log_plan: z,
            iterations: 0,
        };
    }
    let (lo, hi) = z
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &x| {
            (l.min(x), h.max(x))
        });
    let (u, v, done) = if hi - lo <= SCALING_RANGE {
        scaling_iterations(&z, hi, &log_mu, &log_nu, iters, tolerance, true)
    } else {
        log_iterations(&z, &log_mu, &log_nu, iters, tolerance, true)
    };
    for i in 0..rows {
        for j in 0..cols {
            z[(i, j)] += u[i] + v[j] - norm;
        }
    }
    Transport {
        log_plan: z,
        iterations: done,
    }
}

/// The scores padded with the dustbin row and column (`alpha`), the log marginals of the rows
/// and columns, and the normaliser `−ln(m + n)` (see the module docs).
fn padded_problem(scores: &DMatrix<f64>, alpha: f64) -> (DMatrix<f64>, Vec<f64>, Vec<f64>, f64) {
    let (m, n) = scores.shape();
    let mut z = DMatrix::<f64>::from_element(m + 1, n + 1, alpha);
    z.view_mut((0, 0), (m, n)).copy_from(scores);
    let norm = -((m + n) as f64).ln();
    let mut log_mu = vec![norm; m + 1];
    log_mu[m] = (n as f64).ln() + norm;
    let mut log_nu = vec![norm; n + 1];
    log_nu[n] = (m as f64).ln() + norm;
    (z, log_mu, log_nu, norm)
}

/// Score ranges up to this use the multiplicative form of the same iterations.
const SCALING_RANGE: f64 = 40.0;

/// The log-domain iterations, exactly as SuperGlue writes them; returns (u, v, iterations).
/// `fixed_point_exit`: stop after an iteration that changed no potential (see
/// [`Transport::iterations`]).
fn log_iterations(
    z: &DMatrix<f64>,
    log_mu: &[f64],
    log_nu: &[f64],
    iters: usize,
    tolerance: f64,
    fixed_point_exit: bool,
) -> (Vec<f64>, Vec<f64>, usize) {
    let (rows, cols) = z.shape();
    let mut u = vec![0.0; rows];
    let mut v = vec![0.0; cols];
    let mut done = 0;
    for _ in 0..iters {
        let mut max_du: f64 = 0.0;
        let mut changed = false;
        for i in 0..rows {
            let lse = log_sum_exp((0..cols).map(|j| z[(i, j)] + v[j]));
            let nu = log_mu[i] - lse;
            let du = (nu - u[i]).abs();
            if du.is_finite() {
                max_du = max_du.max(du);
            }
            changed |= nu.to_bits() != u[i].to_bits();
            u[i] = nu;
        }
        for j in 0..cols {
            let lse = log_sum_exp((0..rows).map(|i| z[(i, j)] + u[i]));
            let nv = log_nu[j] - lse;
            changed |= nv.to_bits() != v[j].to_bits();
            v[j] = nv;
        }
        done += 1;
        if (tolerance > 0.0 && done > 1 && max_du < tolerance) || (fixed_point_exit && !changed) {
            break;
        }
    }
    (u, v, done)
}

/// The same iterations with `a = exp(u + c)`, `b = exp(v)`, `K = exp(Z − c)`: each log-sum-exp
/// becomes a dot product, so an iteration costs multiplications instead of exponentials. With
/// the score range bounded by [`SCALING_RANGE`] nothing under- or overflows and the result
/// equals the log-domain one to rounding (checked in the tests).
fn scaling_iterations(
    z: &DMatrix<f64>,
    c: f64,
    log_mu: &[f64],
    log_nu: &[f64],
    iters: usize,
    tolerance: f64,
    fixed_point_exit: bool,
) -> (Vec<f64>, Vec<f64>, usize) {
    let (rows, cols) = z.shape();
    let k: Vec<f64> = (0..rows)
        .flat_map(|i| (0..cols).map(move |j| (i, j)))
        .map(|(i, j)| (z[(i, j)] - c).exp())
        .collect();
    let mu: Vec<f64> = log_mu.iter().map(|x| x.exp()).collect();
    let nu: Vec<f64> = log_nu.iter().map(|x| x.exp()).collect();
    // Start from u = v = 0, i.e. a = e^c·1 absorbed: b = 1.
    let mut a = vec![0.0f64; rows];
    let mut b = vec![1.0f64; cols];
    let mut done = 0;
    let log_tol = tolerance;
    for _ in 0..iters {
        let mut max_du: f64 = 0.0;
        let mut changed = false;
        for i in 0..rows {
            let row = &k[i * cols..(i + 1) * cols];
            let s: f64 = row.iter().zip(&b).map(|(x, y)| x * y).sum();
            let na = mu[i] / s;
            changed |= na.to_bits() != a[i].to_bits();
            if a[i] > 0.0 {
                let du = (na / a[i]).ln().abs();
                if du.is_finite() {
                    max_du = max_du.max(du);
                }
            } else {
                max_du = f64::INFINITY;
            }
            a[i] = na;
        }
        for j in 0..cols {
            let mut s = 0.0;
            for i in 0..rows {
                s += k[i * cols + j] * a[i];
            }
            let nb = nu[j] / s;
            changed |= nb.to_bits() != b[j].to_bits();
            b[j] = nb;
        }
        done += 1;
        if (log_tol > 0.0 && done > 1 && max_du < log_tol) || (fixed_point_exit && !changed) {
            break;
        }
    }
    if done == 0 {
        return (vec![0.0; rows], vec![0.0; cols], 0);
    }
    // Back to the log potentials of the log-domain form: u = ln a − c, v = ln b.
    let u = a.iter().map(|x| x.ln() - c).collect();
    let v = b.iter().map(|x| x.ln()).collect();
    (u, v, done)
}

/// Index of the first maximum (NaN never wins).
fn first_argmax(it: impl Iterator<Item = f64>) -> Option<usize> {
    let mut best: Option<(usize, f64)> = None;
    for (k, x) in it.enumerate() {
        match best {
            _ if x.is_nan() => {}
            Some((_, b)) if x <= b => {}
            _ => best = Some((k, x)),
        }
    }
    best.map(|(k, _)| k)
}

/// Mutual best over the inner m×n block of an (m+1)×(n+1) plan (dustbins ignored).
///
/// Returns, for each column j (current object), `Some(i)` if row i's best column is j and
/// column j's best row is i; RaTrack's `indices1` with −1 as `None`.
pub fn mutual_best(plan: &DMatrix<f64>, m: usize, n: usize) -> Vec<Option<usize>> {
    if m == 0 || n == 0 {
        return vec![None; n];
    }
    let max0: Vec<Option<usize>> = (0..m)
        .map(|i| first_argmax((0..n).map(|j| plan[(i, j)])))
        .collect();
    (0..n)
        .map(|j| {
            let i = first_argmax((0..m).map(|i| plan[(i, j)]))?;
            (max0[i] == Some(j)).then_some(i)
        })
        .collect()
}

/// RaTrack's matcher: Sinkhorn with a fixed dustbin, mutual best, affinity gate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SinkhornMatcher {
    /// Dustbin score `alpha` in affinity units (RaTrack: 0.9); the score used is
    /// `dustbin_score / temperature`, like the affinities.
    pub dustbin_score: f64,
    /// Iterations (RaTrack: 500).
    pub iterations: usize,
    /// Early-stop tolerance (RaTrack: 0, never).
    pub tolerance: f64,
    /// Scores = affinity / temperature (RaTrack: 1).
    pub temperature: f64,
    /// Matches with raw affinity below this are rejected (RaTrack: 0.01).
    pub min_affinity: f64,
}

impl SinkhornMatcher {
    /// Exactly RaTrack's constants.
    pub const RATRACK: SinkhornMatcher = SinkhornMatcher {
        dustbin_score: 0.9,
        iterations: 500,
        tolerance: 0.0,
        temperature: 1.0,
        min_affinity: 0.01,
    };

    /// The log plan for an affinity matrix (rows = previous, columns = current).
    pub fn transport(&self, affinity: &DMatrix<f64>) -> Transport {
        let scores = affinity / self.temperature;
        let alpha = self.dustbin_score / self.temperature;
        log_optimal_transport_with_stats(&scores, alpha, self.iterations, self.tolerance)
    }
}

impl Matcher for SinkhornMatcher {
    fn match_affinity(&self, affinity: &DMatrix<f64>) -> Vec<Option<usize>> {
        let (m, n) = affinity.shape();
        if m == 0 || n == 0 {
            return vec![None; n];
        }
        let plan = self.transport(affinity).log_plan;
        mutual_best(&plan, m, n)
            .into_iter()
            .enumerate()
            .map(|(j, mi)| mi.filter(|&i| affinity[(i, j)] >= self.min_affinity))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn random_matrix(m: usize, n: usize, seed: u64) -> DMatrix<f64> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        DMatrix::from_fn(m, n, |_, _| rng.random_range(0.0..1.0))
    }

    #[test]
    fn marginals_match_superglue() {
        for (m, n, seed) in [(1, 1, 1), (3, 5, 2), (6, 2, 3), (4, 4, 4)] {
            let s = random_matrix(m, n, seed);
            let z = log_optimal_transport(&s, 0.9, 500);
            let p = z.map(f64::exp);
            for i in 0..m {
                let r: f64 = p.row(i).sum();
                assert!((r - 1.0).abs() < 1e-9, "row {i} sums to {r}");
            }
            assert!((p.row(m).sum() - n as f64).abs() < 1e-9);
            for j in 0..n {
                assert!((p.column(j).sum() - 1.0).abs() < 1e-9);
            }
            assert!((p.column(n).sum() - m as f64).abs() < 1e-9);
        }
    }

    #[test]
    fn dustbin_absorbs_unmatched_rows() {
        // One strong pair; a second previous object that resembles nothing.
        let aff = DMatrix::from_row_slice(2, 1, &[0.95, 0.02]);
        let plan = log_optimal_transport(&(&aff / 0.05), 0.5 / 0.05, 200).map(f64::exp);
        assert!(plan[(0, 0)] > 0.9, "{plan}");
        assert!(
            plan[(1, 1)] > 0.9,
            "unmatched row should go to the dustbin: {plan}"
        );
        // A high dustbin score pushes everything into the dustbins.
        let plan = log_optimal_transport(&aff, 50.0, 200).map(f64::exp);
        assert!(plan[(0, 0)] < 1e-6 && plan[(0, 1)] > 0.99);
    }

    #[test]
    fn the_fixed_point_exit_gives_the_same_bytes_as_every_iteration() {
        // RaTrack's 500 iterations without a tolerance, both forms (affinities in (0, 1):
        // the multiplicative form; ×100: the log form), with and without the exit.
        let mut exits = 0;
        for (m, n, scale, seed) in [
            (3, 4, 1.0, 5),
            (6, 2, 1.0, 6),
            (22, 23, 1.0, 8),
            (5, 5, 100.0, 9),
        ] {
            let (z, mu, nu, _) = padded_problem(&(random_matrix(m, n, seed) * scale), 0.9);
            let (hi, lo) = (z.max(), z.min());
            let bits = |x: &[f64]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            let (full, early) = if hi - lo <= SCALING_RANGE {
                (
                    scaling_iterations(&z, hi, &mu, &nu, 500, 0.0, false),
                    scaling_iterations(&z, hi, &mu, &nu, 500, 0.0, true),
                )
            } else {
                (
                    log_iterations(&z, &mu, &nu, 500, 0.0, false),
                    log_iterations(&z, &mu, &nu, 500, 0.0, true),
                )
            };
            assert_eq!(bits(&full.0), bits(&early.0), "u, {m}x{n}");
            assert_eq!(bits(&full.1), bits(&early.1), "v, {m}x{n}");
            assert_eq!(full.2, 500);
            exits += usize::from(early.2 < 500);
        }
        assert!(
            exits > 0,
            "no case reached a fixed point: the exit is untested"
        );
    }

    #[test]
    fn scaling_and_log_iterations_agree() {
        for (m, n, scale, seed) in [(3, 4, 1.0, 5), (6, 2, 10.0, 6), (1, 7, 30.0, 7)] {
            let (z, mu, nu, _) = padded_problem(&(random_matrix(m, n, seed) * scale), 0.9);
            let (u1, v1, _) = log_iterations(&z, &mu, &nu, 300, 0.0, false);
            let c = z.max();
            let (u2, v2, _) = scaling_iterations(&z, c, &mu, &nu, 300, 0.0, false);
            for (a, b) in u1.iter().zip(&u2).chain(v1.iter().zip(&v2)) {
                assert!((a - b).abs() < 1e-9, "{a} vs {b}");
            }
        }
    }

    #[test]
    fn wide_score_ranges_use_the_log_domain() {
        // Range 200: exp would underflow; the log path must still give exact marginals.
        let s = DMatrix::from_row_slice(2, 2, &[100.0, -100.0, -100.0, 100.0]);
        let p = log_optimal_transport(&s, 0.0, 100).map(f64::exp);
        // Columns are exact after every iteration (rows converge slowly on such input).
        assert!((p.column(0).sum() - 1.0).abs() < 1e-9, "{p}");
        assert!((p.column(2).sum() - 2.0).abs() < 1e-9, "{p}");
        assert!(p[(0, 0)] > 0.99 && p[(1, 1)] > 0.99);
    }

    #[test]
    fn early_stop_converges_to_the_same_plan() {
        let s = random_matrix(5, 4, 9) * 10.0;
        let full = log_optimal_transport(&s, 3.0, 2000);
        let t = log_optimal_transport_with_stats(&s, 3.0, 2000, 1e-10);
        assert!(t.iterations < 2000);
        assert!((full - t.log_plan).abs().max() < 1e-8);
    }

    #[test]
    fn mutual_best_and_gate() {
        // Row 0 prefers col 0, col 0 prefers row 0; row 1 prefers col 0 too (not mutual) and
        // col 1 prefers row 1 (not mutual from row 1's side).
        let plan = DMatrix::from_row_slice(3, 3, &[0.9, 0.1, 0.0, 0.5, 0.4, 0.0, 0.0, 0.0, 0.0]);
        assert_eq!(mutual_best(&plan, 2, 2), vec![Some(0), None]);
        let aff = DMatrix::from_row_slice(1, 2, &[0.005, 0.004]);
        let m = SinkhornMatcher::RATRACK.match_affinity(&aff);
        assert_eq!(m, vec![None, None], "gated at 0.01");
        assert_eq!(
            SinkhornMatcher::RATRACK.match_affinity(&DMatrix::zeros(0, 3)),
            vec![None; 3]
        );
        assert_eq!(
            SinkhornMatcher::RATRACK.match_affinity(&DMatrix::zeros(2, 0)),
            vec![]
        );
    }

    #[test]
    fn ties_pick_the_first_index() {
        let plan = DMatrix::from_row_slice(3, 3, &[0.5, 0.5, 0.0, 0.5, 0.5, 0.0, 0.0, 0.0, 0.0]);
        assert_eq!(mutual_best(&plan, 2, 2), vec![Some(0), None]);
    }
}
