//! HOTA, DetA and AssA exactly as TrackEval's `trackeval/metrics/hota.py` defines them,
//! with point IoU as the similarity.
//!
//! Per sequence: (1) a global alignment score per (GT id, tracker id) from the per-frame
//! similarities normalised by their row and column sums; (2) per frame, a maximum-weight
//! assignment on `alignment × similarity` (not gated); (3) for each α in 0.05, 0.10, …, 0.95
//! (`np.arange(0.05, 0.99, 0.05)`), matched pairs with similarity ≥ α − ε are TPs;
//! AssA(α) = Σ_TP A(c) / TP with A(c) = |TPA| / (|TPA| + |FNA| + |FPA|). Sequences combine by
//! summing TP/FN/FP and TP-weighting AssA (`combine_sequences`). Reported values are the means
//! over the 19 α. The validity filter and the confidence cut are applied before (HOTA sees the
//! same objects as the CLEAR counts); HOTA has no IoU gate of its own.

use std::collections::{BTreeMap, HashMap};

use super::assign::max_weight_assignment;
use super::engine::PSeq;

/// Number of α thresholds.
pub const NUM_ALPHAS: usize = 19;
const EPS: f64 = f64::EPSILON;

/// α_i = 0.05 + i·0.05, as numpy's arange computes it.
pub fn alphas() -> [f64; NUM_ALPHAS] {
    let mut a = [0.0; NUM_ALPHAS];
    for (i, x) in a.iter_mut().enumerate() {
        *x = 0.05 + i as f64 * 0.05;
    }
    a
}

/// HOTA, DetA and AssA averaged over α.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HotaResult {
    pub hota: f64,
    pub deta: f64,
    pub assa: f64,
}

#[derive(Default, Clone)]
struct Acc {
    tp: [f64; NUM_ALPHAS],
    fn_: [f64; NUM_ALPHAS],
    fp: [f64; NUM_ALPHAS],
    assa: [f64; NUM_ALPHAS],
}

/// HOTA over the given sequences with `active[seq][track]` kept.
pub(crate) fn hota_for(seqs: &[&PSeq], active: &[Vec<bool>]) -> HotaResult {
    let al = alphas();
    let accs: Vec<Acc> = seqs.iter().zip(active).map(|(p, a)| hota_seq(p, a, &al)).collect();
    let mut tot = Acc::default();
    for a in &accs {
        for i in 0..NUM_ALPHAS {
            tot.tp[i] += a.tp[i];
            tot.fn_[i] += a.fn_[i];
            tot.fp[i] += a.fp[i];
        }
    }
    let (mut hs, mut ds, mut as_) = (0.0, 0.0, 0.0);
    for i in 0..NUM_ALPHAS {
        let w: f64 = accs.iter().map(|a| a.assa[i] * a.tp[i]).sum();
        let assa = w / tot.tp[i].max(1.0);
        let deta = tot.tp[i] / (tot.tp[i] + tot.fn_[i] + tot.fp[i]).max(1.0);
        hs += (deta * assa).sqrt();
        ds += deta;
        as_ += assa;
    }
    let n = NUM_ALPHAS as f64;
    HotaResult { hota: hs / n, deta: ds / n, assa: as_ / n }
}

fn hota_seq(p: &PSeq, active: &[bool], al: &[f64; NUM_ALPHAS]) -> Acc {
    let mut acc = Acc::default();
    let det_on = |d: u32| active[p.det_track[d as usize] as usize];
    let num_gt = p.n_gt() as f64;
    let num_trk = (0..p.n_det() as u32).filter(|&d| det_on(d)).count() as f64;
    if num_trk == 0.0 {
        acc.fn_ = [num_gt; NUM_ALPHAS];
        return acc;
    }
    if num_gt == 0.0 {
        acc.fp = [num_trk; NUM_ALPHAS];
        return acc;
    }
    let gt_count: Vec<f64> = p.traj_objs.iter().map(|o| o.len() as f64).collect();
    let trk_count: Vec<f64> = p
        .track_count
        .iter()
        .zip(active)
        .map(|(&c, &a)| if a { c as f64 } else { 0.0 })
        .collect();

    // (1) potential matches, weighted by the normalised similarity.
    let mut potential: HashMap<(u32, u32), f64> = HashMap::new();
    let mut rowsum: Vec<f64> = Vec::new();
    let mut colsum: Vec<f64> = Vec::new();
    for f in &p.frames {
        rowsum.clear();
        rowsum.resize(f.ngt as usize, 0.0);
        colsum.clear();
        colsum.resize(f.ndet as usize, 0.0);
        for &(g, d, s) in &f.pairs {
            if det_on(d) {
                rowsum[(g - f.gt0) as usize] += s;
                colsum[(d - f.det0) as usize] += s;
            }
        }
        for &(g, d, s) in &f.pairs {
            if det_on(d) {
                let denom = colsum[(d - f.det0) as usize] + rowsum[(g - f.gt0) as usize] - s;
                if denom > EPS {
                    let key = (p.gt_traj[g as usize], p.det_track[d as usize]);
                    *potential.entry(key).or_insert(0.0) += s / denom;
                }
            }
        }
    }
    let align = |gt: u32, trk: u32| -> f64 {
        let pm = potential.get(&(gt, trk)).copied().unwrap_or(0.0);
        let den = gt_count[gt as usize] + trk_count[trk as usize] - pm;
        if den > 0.0 {
            pm / den
        } else {
            0.0
        }
    };

    // (2) per-frame assignment and (3) counts per α.
    let mut matches: BTreeMap<(u32, u32), [u32; NUM_ALPHAS]> = BTreeMap::new();
    let mut nm: [usize; NUM_ALPHAS];
    let mut record = |g: u32, d: u32, s: f64, nm: &mut [usize; NUM_ALPHAS]| {
        let key = (p.gt_traj[g as usize], p.det_track[d as usize]);
        for (i, &a) in al.iter().enumerate() {
            if s >= a - EPS {
                nm[i] += 1;
                matches.entry(key).or_insert([0; NUM_ALPHAS])[i] += 1;
            }
        }
    };
    let mut dets_on: Vec<u32> = Vec::new();
    let mut frame_pairs: Vec<(u32, u32, f64)> = Vec::new();
    for f in &p.frames {
        dets_on.clear();
        dets_on.extend((f.det0..f.det0 + f.ndet).filter(|&d| det_on(d)));
        let (ng, nd) = (f.ngt as f64, dets_on.len() as f64);
        if f.ngt == 0 {
            acc.fp.iter_mut().for_each(|x| *x += nd);
            continue;
        }
        if dets_on.is_empty() {
            acc.fn_.iter_mut().for_each(|x| *x += ng);
            continue;
        }
        nm = [0; NUM_ALPHAS];
        frame_pairs.clear();
        frame_pairs.extend(f.pairs.iter().copied().filter(|&(_, d, _)| det_on(d)));
        // Components of the positive-similarity graph; zero-similarity pairs can never pass
        // α ≥ 0.05, so solving each component alone gives the same matches.
        for (gts, dts) in components(&frame_pairs, f.gt0, f.ngt as usize, f.det0, f.ndet as usize)
        {
            if gts.len() == 1 && dts.len() == 1 {
                let s = frame_pairs
                    .iter()
                    .find(|e| e.0 == gts[0] && e.1 == dts[0])
                    .map_or(0.0, |e| e.2);
                record(gts[0], dts[0], s, &mut nm);
                continue;
            }
            let (r, c) = (gts.len(), dts.len());
            let mut sim = vec![0.0; r * c];
            for &(g, d, s) in &frame_pairs {
                if let (Some(i), Some(j)) =
                    (gts.iter().position(|&x| x == g), dts.iter().position(|&x| x == d))
                {
                    sim[i * c + j] = s;
                }
            }
            let score: Vec<f64> = (0..r * c)
                .map(|k| {
                    align(p.gt_traj[gts[k / c] as usize], p.det_track[dts[k % c] as usize])
                        * sim[k]
                })
                .collect();
            for (i, j) in max_weight_assignment(&score, r, c) {
                record(gts[i], dts[j], sim[i * c + j], &mut nm);
            }
        }
        for i in 0..NUM_ALPHAS {
            acc.tp[i] += nm[i] as f64;
            acc.fn_[i] += ng - nm[i] as f64;
            acc.fp[i] += nd - nm[i] as f64;
        }
    }
    for i in 0..NUM_ALPHAS {
        let mut sum = 0.0;
        for (&(g, t), m) in &matches {
            let mc = m[i] as f64;
            if mc > 0.0 {
                sum += mc * (mc / (gt_count[g as usize] + trk_count[t as usize] - mc).max(1.0));
            }
        }
        acc.assa[i] = sum / acc.tp[i].max(1.0);
    }
    acc
}

/// Connected components (GT list, detection list) of one frame's pairs, in index order.
fn components(
    pairs: &[(u32, u32, f64)],
    gt0: u32,
    ngt: usize,
    det0: u32,
    ndet: usize,
) -> Vec<(Vec<u32>, Vec<u32>)> {
    let mut parent: Vec<usize> = (0..ngt + ndet).collect();
    let mut used = vec![false; ngt + ndet];
    fn find(p: &mut [usize], mut x: usize) -> usize {
        while p[x] != x {
            p[x] = p[p[x]];
            x = p[x];
        }
        x
    }
    for &(g, d, _) in pairs {
        let (a, b) = ((g - gt0) as usize, ngt + (d - det0) as usize);
        used[a] = true;
        used[b] = true;
        let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
        if ra != rb {
            parent[ra.max(rb)] = ra.min(rb);
        }
    }
    let mut groups: BTreeMap<usize, (Vec<u32>, Vec<u32>)> = BTreeMap::new();
    for node in 0..ngt + ndet {
        if used[node] {
            let r = find(&mut parent, node);
            let e = groups.entry(r).or_default();
            if node < ngt {
                e.0.push(gt0 + node as u32);
            } else {
                e.1.push(det0 + (node - ngt) as u32);
            }
        }
    }
    groups.into_values().collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alphas_match_numpy_arange() {
        let a = alphas();
        assert_eq!(a[0], 0.05);
        assert_eq!(a[18], 0.05 + 18.0 * 0.05);
        assert!((a[18] - 0.95).abs() < 1e-12);
    }
}
