//! The runs side by side in the layout of the RaTrack paper's Table I (sAMOTA, AMOTA, AMOTP,
//! MOTA, MODA, MT, ML, plus HOTA and IDS), once per protocol (`ratrack-eval --table-one`):
//! the paper's numbers come from the original evaluator (`ratrack2024`), whose FP rule makes
//! them incomparable with `standard` ones, so both are shown and never mixed in one column.

use std::fmt::Write as _;

use serde::Serialize;

use super::{csv_table, pct, pcto, Report, TableError};
use crate::eval::{BlockMetrics, EvalConfig, Protocol};

/// One protocol's rows (all clips combined, at that protocol's best-MOTA threshold).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TableOneBlock {
    pub protocol: Protocol,
    /// The metric configuration of this block (the protocol's, with the command's
    /// validity, IoU and id-rule choices).
    pub config: EvalConfig,
    /// (run label, combined metrics), in run order.
    pub rows: Vec<(String, BlockMetrics)>,
}

/// Every protocol's block, the report's own protocol first.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct TableOne {
    pub blocks: Vec<TableOneBlock>,
}

/// A row of `table1.csv` (fractions, counts as integers; metric columns named as in
/// `summary.csv`).
#[derive(Serialize, Default)]
struct TableOneRow {
    protocol: &'static str,
    run: String,
    #[serde(rename = "sAMOTA")]
    samota: f64,
    #[serde(rename = "AMOTA")]
    amota: f64,
    #[serde(rename = "AMOTP")]
    amotp: f64,
    #[serde(rename = "MOTA")]
    mota: Option<f64>,
    #[serde(rename = "MODA")]
    moda: Option<f64>,
    #[serde(rename = "MT")]
    mt: Option<f64>,
    #[serde(rename = "ML")]
    ml: Option<f64>,
    #[serde(rename = "HOTA")]
    hota: f64,
    #[serde(rename = "IDS")]
    ids: u64,
    min_points: usize,
    iou_threshold: f64,
    best_threshold: Option<f64>,
    roi: String,
}

/// `table1.csv`: one row per (protocol, run).
pub fn table_one_csv(rep: &Report, t: &TableOne) -> Result<Vec<u8>, TableError> {
    let mut rows = Vec::new();
    for b in &t.blocks {
        for (label, m) in &b.rows {
            rows.push(TableOneRow {
                protocol: b.protocol.name(),
                run: label.clone(),
                samota: m.samota,
                amota: m.amota,
                amotp: m.amotp,
                mota: m.mota,
                moda: m.moda,
                mt: m.mt,
                ml: m.ml,
                hota: m.hota,
                ids: m.ids,
                min_points: b.config.min_points,
                iou_threshold: b.config.iou_threshold,
                best_threshold: m.best_threshold,
                roi: rep.config.roi.clone(),
            });
        }
    }
    csv_table(&rows)
}

/// The Markdown section (also `table1.md` on its own).
pub fn md_table_one(out: &mut String, t: &TableOne) {
    let _ = writeln!(out, "## Table I layout: every run under both protocols\n");
    let _ = writeln!(
        out,
        "The columns of the RaTrack paper's Table I (all clips combined; MOTA, MODA, MT, ML, \
         HOTA and IDS at each block's best-MOTA threshold), plus HOTA and IDS. `ratrack2024` \
         is the original evaluator, quirks included: an unmatched prediction is rarely a false \
         positive there, so its MOTA is higher, while HOTA (TrackEval's, which has no such \
         rule) counts every unmatched prediction, and `ratrack2024` keeps predictions of any \
         size, so its HOTA is lower. Compare runs within a block, not across blocks. Values \
         are percentages, IDS a count. Written by `ratrack-eval --table-one`.\n"
    );
    for b in &t.blocks {
        let _ = writeln!(
            out,
            "**Protocol `{}`** (validity ≥ {} points, point IoU ≥ {}):\n",
            b.protocol.name(),
            b.config.min_points,
            b.config.iou_threshold
        );
        let _ = writeln!(
            out,
            "| method | sAMOTA ↑ | AMOTA ↑ | AMOTP ↑ | MOTA ↑ | MODA ↑ | MT ↑ | ML ↓ | HOTA ↑ | IDS ↓ |"
        );
        let _ = writeln!(out, "|---|{}", "---:|".repeat(9));
        for (label, m) in &b.rows {
            let _ = writeln!(
                out,
                "| {label} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                pct(m.samota),
                pct(m.amota),
                pct(m.amotp),
                pcto(m.mota),
                pcto(m.moda),
                pcto(m.mt),
                pcto(m.ml),
                pct(m.hota),
                m.ids
            );
        }
        out.push('\n');
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blocks_keep_their_protocol_and_rows() {
        let m = BlockMetrics {
            samota: 0.5,
            counts: crate::eval::CountMetrics {
                mota: Some(0.25),
                ids: 3,
                ..Default::default()
            },
            ..BlockMetrics::default()
        };
        let t = TableOne {
            blocks: vec![
                TableOneBlock {
                    protocol: Protocol::Standard,
                    config: EvalConfig::standard(),
                    rows: vec![("a".into(), m.clone())],
                },
                TableOneBlock {
                    protocol: Protocol::Ratrack2024,
                    config: EvalConfig::ratrack2024(),
                    rows: vec![("a".into(), m)],
                },
            ],
        };
        let mut s = String::new();
        md_table_one(&mut s, &t);
        assert!(s.contains("**Protocol `standard`**") && s.contains("**Protocol `ratrack2024`**"));
        assert!(s.contains("| a | 50.00 | 0.00 | 0.00 | 25.00 | – |"), "{s}");
        assert_eq!(Protocol::Standard.others(), vec![Protocol::Ratrack2024]);
    }
}
