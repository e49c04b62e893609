//! The result records: the metrics of one set of counts ([`CountMetrics`]), shared by a row of
//! the recall sweep ([`SweepRow`]) and the metric block of a run ([`BlockMetrics`]). Both
//! reach the shared fields through `Deref` (`row.mota`, `block.ids`), and serialize them in
//! place (`#[serde(flatten)]`), so JSON keys and CSV columns come from these structs alone.

use super::*;

/// The single-threshold metrics of one pass's counts (metrics.md §5–§7, §10). A value whose
/// denominator is 0 is `None` (JSON `null`, an empty CSV cell, a gap in a plot), never 0;
/// inside the recall sweep AB3DMOT's conventions still hold (MOTP 0 without TPs, in AMOTP).
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct CountMetrics {
    #[serde(rename = "MOTA")]
    pub mota: Option<f64>,
    #[serde(rename = "MODA")]
    pub moda: Option<f64>,
    /// Mean IoU of the TPs; `None` without TPs.
    #[serde(rename = "MOTP")]
    pub motp: Option<f64>,
    /// Shares of the GT trajectories; `None` without GT trajectories.
    #[serde(rename = "MT")]
    pub mt: Option<f64>,
    #[serde(rename = "PT")]
    pub pt: Option<f64>,
    #[serde(rename = "ML")]
    pub ml: Option<f64>,
    #[serde(rename = "IDS")]
    pub ids: u64,
    #[serde(rename = "FRAG")]
    pub frag: u64,
    #[serde(rename = "TP")]
    pub tp: u64,
    #[serde(rename = "FP")]
    pub fp: u64,
    #[serde(rename = "FN")]
    pub fn_: u64,
    /// TP / (TP + FP); `None` without kept predictions.
    pub precision: Option<f64>,
    /// Recall actually reached, TP / N; `None` without GT.
    pub recall: Option<f64>,
    /// `None` when precision or recall is.
    #[serde(rename = "F1")]
    pub f1: Option<f64>,
}

impl CountMetrics {
    pub fn from_counts(c: &Counts) -> CountMetrics {
        let (precision, recall) = c.precision_recall();
        CountMetrics {
            mota: c.mota(),
            moda: c.moda(),
            motp: (c.tp > 0).then(|| c.motp()),
            mt: c.ratio(c.mt),
            pt: c.ratio(c.pt),
            ml: c.ratio(c.ml),
            ids: c.ids,
            frag: c.frag,
            tp: c.tp,
            fp: c.fp,
            fn_: c.fn_,
            precision,
            recall,
            f1: c.f1(),
        }
    }
}

/// One row of the recall sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct SweepRow {
    /// Confidence threshold: tracks whose mean confidence is below it are removed.
    pub threshold: f64,
    /// The nominal recall label r of this point (k/40 by repeated addition).
    pub recall_target: f64,
    #[serde(rename = "sMOTA")]
    pub smota: f64,
    #[serde(flatten)]
    pub counts: CountMetrics,
}

impl std::ops::Deref for SweepRow {
    type Target = CountMetrics;
    fn deref(&self) -> &CountMetrics {
        &self.counts
    }
}

/// The metric block of the `--json` output and of every summary table.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct BlockMetrics {
    #[serde(rename = "sAMOTA")]
    pub samota: f64,
    #[serde(rename = "AMOTA")]
    pub amota: f64,
    #[serde(rename = "AMOTP")]
    pub amotp: f64,
    #[serde(flatten)]
    pub counts: CountMetrics,
    #[serde(rename = "HOTA")]
    pub hota: f64,
    #[serde(rename = "DetA")]
    pub deta: f64,
    #[serde(rename = "AssA")]
    pub assa: f64,
    pub best_threshold: Option<f64>,
    pub num_sweep_points: usize,
}

impl std::ops::Deref for BlockMetrics {
    type Target = CountMetrics;
    fn deref(&self) -> &CountMetrics {
        &self.counts
    }
}

impl BlockMetrics {
    pub(super) fn new(
        c: &Counts,
        sweep: &SweepSummary,
        h: &HotaResult,
        best_threshold: Option<f64>,
    ) -> BlockMetrics {
        BlockMetrics {
            samota: sweep.samota,
            amota: sweep.amota,
            amotp: sweep.amotp,
            counts: CountMetrics::from_counts(c),
            hota: h.hota,
            deta: h.deta,
            assa: h.assa,
            best_threshold,
            num_sweep_points: sweep.num_points,
        }
    }
}
