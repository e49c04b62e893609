//! How much the box rule changes the ground truth: the GT of the same MCAP logs built under
//! each [`BoxRule`] (with one protocol's rider rule and validity threshold), and for every
//! pair of rules the number of GT objects that differ (`ratrack-eval --compare-gt-boxes`).
//!
//! A GT object is keyed by (clip, frame, id) and counts once it has at least `min_points`
//! points. Two rules *change* an object when it is valid under one and not the other, or
//! valid under both with different points.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;

use serde::Serialize;

use super::gt::GtBuildOptions;
use super::inputs::read_logs;
use super::{EvalConfig, GroundTruth};
use crate::dataset::BoxRule;

/// The GT of one rule, flattened: (clip, frame, id) → sorted points.
type Keyed = BTreeMap<(String, u32, i64), Vec<u32>>;

/// The comparison of the three box rules on one set of logs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BoxComparison {
    pub protocol: String,
    pub min_points: usize,
    pub frames: usize,
    /// Valid GT objects per rule, in [`BoxRule::ALL`] order.
    pub objects: Vec<(BoxRule, usize)>,
    /// For every pair of rules (a before b in [`BoxRule::ALL`]): GT objects that change.
    pub changed: Vec<PairChange>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PairChange {
    pub a: BoxRule,
    pub b: BoxRule,
    /// Valid under both, with different points.
    pub different_points: usize,
    /// Valid under `a` only.
    pub only_a: usize,
    /// Valid under `b` only.
    pub only_b: usize,
}

impl PairChange {
    pub fn total(&self) -> usize {
        self.different_points + self.only_a + self.only_b
    }
}

fn keyed(gt: &GroundTruth, min_points: usize) -> (Keyed, usize) {
    let mut out = Keyed::new();
    let mut frames = 0;
    for (seq, fr) in &gt.sequences {
        frames += fr.len();
        for (&f, objs) in fr {
            for o in objs {
                let mut p = o.points.clone();
                p.sort_unstable();
                let distinct = super::point_set(&p).len();
                if distinct >= min_points && distinct > 0 {
                    out.insert((seq.clone(), f, o.id), p);
                }
            }
        }
    }
    (out, frames)
}

/// Build the GT of `paths` (ratrack MCAP logs) under every box rule, with `cfg`'s protocol
/// (rider rule) and validity threshold, and count the changes.
pub fn compare_gt_boxes(
    paths: &[PathBuf],
    cfg: &EvalConfig,
    warn: &mut dyn FnMut(String),
) -> anyhow::Result<BoxComparison> {
    let mut per_rule = Vec::new();
    let mut frames = 0;
    for rule in BoxRule::ALL {
        let c = EvalConfig {
            gt_box: rule,
            ..cfg.clone()
        };
        // Each rule's warnings, tagged with the rule.
        let mut ws = Vec::new();
        let m = read_logs(paths, GtBuildOptions::for_config(&c), &mut |w| ws.push(w))?;
        for w in ws {
            warn(format!("[{rule}] {w}"));
        }
        let (k, n) = keyed(&m.gt, cfg.min_points);
        frames = n;
        per_rule.push((rule, k));
    }
    let mut changed = Vec::new();
    for i in 0..per_rule.len() {
        for j in i + 1..per_rule.len() {
            let (a, ka) = (&per_rule[i].0, &per_rule[i].1);
            let (b, kb) = (&per_rule[j].0, &per_rule[j].1);
            let mut pc = PairChange {
                a: *a,
                b: *b,
                different_points: 0,
                only_a: 0,
                only_b: 0,
            };
            for (key, pa) in ka {
                match kb.get(key) {
                    Some(pb) if pb != pa => pc.different_points += 1,
                    Some(_) => {}
                    None => pc.only_a += 1,
                }
            }
            pc.only_b = kb.keys().filter(|k| !ka.contains_key(*k)).count();
            changed.push(pc);
        }
    }
    Ok(BoxComparison {
        protocol: cfg.protocol.name().to_string(),
        min_points: cfg.min_points,
        frames,
        objects: per_rule.iter().map(|(r, k)| (*r, k.len())).collect(),
        changed,
    })
}

impl BoxComparison {
    /// A Markdown table: GT objects per rule, then the changes between every pair.
    pub fn markdown(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "GT objects with at least {} points under each box rule ({} frames, `{}` rider rule), \
             and how many change between two rules (valid under one only, or different points):\n",
            self.min_points, self.frames, self.protocol
        );
        let _ = writeln!(s, "| box rule | GT objects | changed vs standard | changed vs devkit | changed vs ratrack2024 |");
        let _ = writeln!(s, "|---|---:|---:|---:|---:|");
        for (r, n) in &self.objects {
            let _ = write!(s, "| `{r}` | {n} |");
            for other in BoxRule::ALL {
                if other == *r {
                    s.push_str(" – |");
                    continue;
                }
                let pc = self
                    .changed
                    .iter()
                    .find(|p| (p.a == *r && p.b == other) || (p.b == *r && p.a == other));
                let _ = write!(s, " {} |", pc.map_or(0, PairChange::total));
            }
            s.push('\n');
        }
        s
    }
}
