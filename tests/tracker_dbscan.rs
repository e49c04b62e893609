//! DBSCAN against an independent, declarative reference of scikit-learn's semantics on random
//! point sets (proptest), including many exact-`eps` ties (integer grids).
//!
//! The reference does not share code with the implementation: neighbourhoods by brute force
//! (`Σ (a_k − b_k)² <= eps²`, the point itself included), core = neighbourhood size >=
//! min_samples, clusters = connected components of core points, numbered by their lowest core
//! index, and each border point joins the lowest-numbered cluster with a core point within eps.

use proptest::prelude::*;
use ratrack::tracker::dbscan::{dbscan, NOISE};

fn reference<const D: usize>(p: &[[f64; D]], eps: f64, min_samples: usize) -> Vec<i32> {
    let n = p.len();
    let near = |a: usize, b: usize| {
        let s: f64 = p[a].iter().zip(&p[b]).map(|(x, y)| (x - y) * (x - y)).sum();
        s <= eps * eps
    };
    let core: Vec<bool> = (0..n)
        .map(|i| (0..n).filter(|&j| near(i, j)).count() >= min_samples)
        .collect();
    // Union-find over core points.
    let mut parent: Vec<usize> = (0..n).collect();
    fn find(parent: &mut [usize], x: usize) -> usize {
        let mut r = x;
        while parent[r] != r {
            r = parent[r];
        }
        parent[x] = r;
        r
    }
    for i in 0..n {
        for j in 0..i {
            if core[i] && core[j] && near(i, j) {
                let (a, b) = (find(&mut parent, i), find(&mut parent, j));
                parent[a.max(b)] = a.min(b);
            }
        }
    }
    let mut label_of_root = vec![NOISE; n];
    let mut labels = vec![NOISE; n];
    let mut next = 0;
    for i in 0..n {
        if core[i] {
            let r = find(&mut parent, i);
            if label_of_root[r] == NOISE {
                label_of_root[r] = next;
                next += 1;
            }
            labels[i] = label_of_root[r];
        }
    }
    for i in 0..n {
        if !core[i] {
            labels[i] = (0..n)
                .filter(|&j| core[j] && near(i, j))
                .map(|j| labels[j])
                .min()
                .unwrap_or(NOISE);
        }
    }
    labels
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, ..ProptestConfig::default() })]

    #[test]
    fn matches_reference_continuous(
        pts in proptest::collection::vec((0.0f64..12.0, 0.0f64..12.0, 0.0f64..3.0), 0..120),
        eps in 0.3f64..2.5,
        min_samples in 1usize..6,
    ) {
        let p: Vec<[f64; 3]> = pts.iter().map(|&(x, y, z)| [x, y, z]).collect();
        let got = dbscan(&p, eps, min_samples).unwrap();
        prop_assert_eq!(&got.labels, &reference(&p, eps, min_samples));
        let n_clusters = got.labels.iter().copied().max().map_or(0, |m| (m + 1) as usize);
        prop_assert_eq!(got.n_clusters, n_clusters);
    }

    /// Integer coordinates with integer eps: many distances are exactly eps.
    #[test]
    fn matches_reference_with_ties(
        pts in proptest::collection::vec((0i32..8, 0i32..8), 0..80),
        eps in 1i32..3,
        min_samples in 1usize..7,
    ) {
        let p: Vec<[f64; 2]> = pts.iter().map(|&(x, y)| [x as f64, y as f64]).collect();
        let got = dbscan(&p, eps as f64, min_samples).unwrap();
        prop_assert_eq!(got.labels, reference(&p, eps as f64, min_samples));
    }

    /// 8-d features, as RaTrack clusters them, large enough to use the k-d tree.
    #[test]
    fn matches_reference_8d(
        pts in proptest::collection::vec(proptest::collection::vec(0.0f64..4.0, 8), 17..90),
        min_samples in 2usize..4,
    ) {
        let p: Vec<[f64; 8]> = pts.iter().map(|v| std::array::from_fn(|k| v[k])).collect();
        let got = dbscan(&p, 1.5, min_samples).unwrap();
        prop_assert_eq!(got.labels, reference(&p, 1.5, min_samples));
    }
}

/// With min_samples = 2 (RaTrack), DBSCAN is connected components of the `<= eps` graph with
/// singletons as noise, labelled by each component's smallest index, points ascending.
#[test]
fn ratrack_setting_is_connected_components() {
    let p = [[9.0], [0.0], [9.5], [30.0], [1.5], [20.0], [21.0]];
    let r = dbscan(&p, 1.5, 2).unwrap();
    assert_eq!(r.labels, vec![0, 1, 0, -1, 1, 2, 2]);
    assert_eq!(r.clusters(), vec![vec![0, 2], vec![1, 4], vec![5, 6]]);
}
