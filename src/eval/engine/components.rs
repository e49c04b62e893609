//! Gating at one IoU threshold: each frame's match graph split into isolated pairs and
//! connected components (the components are re-solved per pass; see the engine docs).

use super::*;

/// A connected component (more than one GT or prediction) of a frame's gated match graph.
pub(super) struct Comp {
    /// Index of the frame in its sequence.
    pub(super) frame: u32,
    pub(super) gts: Vec<u32>,
    pub(super) dets: Vec<u32>,
    /// `gts × dets` row-major, 0 where the pair shares no point.
    pub(super) iou: Vec<f64>,
}

/// A sequence gated at one IoU threshold.
pub(super) struct GSeq<'a> {
    pub(super) p: &'a PSeq,
    pub(super) thr: f64,
    /// Isolated allowed pairs (gt, det, IoU).
    pub(super) singles: Vec<(u32, u32, f64)>,
    pub(super) comps: Vec<Comp>,
}

impl<'a> GSeq<'a> {
    pub(super) fn build(p: &'a PSeq, thr: f64) -> GSeq<'a> {
        let mut singles = Vec::new();
        let mut comps = Vec::new();
        let mut gdeg: Vec<u32> = Vec::new();
        let mut ddeg: Vec<u32> = Vec::new();
        let mut parent: Vec<usize> = Vec::new();
        for (fi, f) in p.frames.iter().enumerate() {
            let edges: Vec<(u32, u32, f64)> = f
                .pairs
                .iter()
                .copied()
                .filter(|&(_, _, iou)| iou >= thr)
                .collect();
            if edges.is_empty() {
                continue;
            }
            let (ng, nd) = (f.ngt as usize, f.ndet as usize);
            gdeg.clear();
            gdeg.resize(ng, 0);
            ddeg.clear();
            ddeg.resize(nd, 0);
            for &(g, d, _) in &edges {
                gdeg[(g - f.gt0) as usize] += 1;
                ddeg[(d - f.det0) as usize] += 1;
            }
            parent.clear();
            parent.extend(0..ng + nd);
            let mut in_comp = vec![false; ng + nd];
            for &(g, d, iou) in &edges {
                let (gl, dl) = ((g - f.gt0) as usize, (d - f.det0) as usize);
                if gdeg[gl] == 1 && ddeg[dl] == 1 {
                    singles.push((g, d, iou));
                } else {
                    in_comp[gl] = true;
                    in_comp[ng + dl] = true;
                    let (a, b) = (find(&mut parent, gl), find(&mut parent, ng + dl));
                    if a != b {
                        parent[a.max(b)] = a.min(b);
                    }
                }
            }
            // Group component nodes by root, in index order (deterministic).
            let mut groups: BTreeMap<usize, (Vec<u32>, Vec<u32>)> = BTreeMap::new();
            for (node, _) in in_comp.iter().enumerate().filter(|(_, &c)| c) {
                let r = find(&mut parent, node);
                let e = groups.entry(r).or_default();
                if node < ng {
                    e.0.push(f.gt0 + node as u32);
                } else {
                    e.1.push(f.det0 + (node - ng) as u32);
                }
            }
            for (_, (gts, dets)) in groups {
                let mut iou = vec![0.0; gts.len() * dets.len()];
                for &(g, d, v) in &f.pairs {
                    if let (Some(r), Some(c)) = (
                        gts.iter().position(|&x| x == g),
                        dets.iter().position(|&x| x == d),
                    ) {
                        iou[r * dets.len() + c] = v;
                    }
                }
                comps.push(Comp {
                    frame: fi as u32,
                    gts,
                    dets,
                    iou,
                });
            }
        }
        GSeq {
            p,
            thr,
            singles,
            comps,
        }
    }
}

pub(super) fn find(parent: &mut [usize], mut x: usize) -> usize {
    while parent[x] != x {
        parent[x] = parent[parent[x]];
        x = parent[x];
    }
    x
}
