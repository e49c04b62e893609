//! The analysis parts of a report: the region of interest, bootstrap intervals, paired
//! comparisons and the breakdowns (Markdown sections and CSV tables).

use std::fmt::Write as _;

use serde::Serialize;

use super::{csv_table, pcto, short_thr, Report, RunReport, TableError};
use crate::eval::breakdown::{BinRow, ClassRow};
use crate::eval::{BootstrapMetric, BootstrapUnit, Interval, SweepThreshold, BOOTSTRAP_METRICS};

/// The interval columns of a `summary.csv` COMBINED row (empty cells without a bootstrap).
#[derive(Serialize, Default)]
pub(super) struct IntervalColumns {
    #[serde(rename = "sAMOTA_lo")]
    samota_lo: Option<f64>,
    #[serde(rename = "sAMOTA_hi")]
    samota_hi: Option<f64>,
    #[serde(rename = "AMOTA_lo")]
    amota_lo: Option<f64>,
    #[serde(rename = "AMOTA_hi")]
    amota_hi: Option<f64>,
    #[serde(rename = "MOTA_lo")]
    mota_lo: Option<f64>,
    #[serde(rename = "MOTA_hi")]
    mota_hi: Option<f64>,
    #[serde(rename = "HOTA_lo")]
    hota_lo: Option<f64>,
    #[serde(rename = "HOTA_hi")]
    hota_hi: Option<f64>,
    #[serde(rename = "IDS_lo")]
    ids_lo: Option<f64>,
    #[serde(rename = "IDS_hi")]
    ids_hi: Option<f64>,
}

impl IntervalColumns {
    pub(super) fn of(r: &RunReport, level: Option<f64>) -> Self {
        let Some(level) = level else {
            return Self::default();
        };
        let i = |m| r.interval(m, level);
        let lo = |m| i(m).map(|x: Interval| x.lo);
        let hi = |m| i(m).map(|x: Interval| x.hi);
        use BootstrapMetric::*;
        IntervalColumns {
            samota_lo: lo(Samota),
            samota_hi: hi(Samota),
            amota_lo: lo(Amota),
            amota_hi: hi(Amota),
            mota_lo: lo(Mota),
            mota_hi: hi(Mota),
            hota_lo: lo(Hota),
            hota_hi: hi(Hota),
            ids_lo: lo(Ids),
            ids_hi: hi(Ids),
        }
    }
}

/// A metric value in the report's units: percent, or a count for IDS.
fn value(m: BootstrapMetric, v: f64) -> String {
    if m == BootstrapMetric::Ids {
        // Interval ends interpolate between counts: one decimal, none when whole.
        let t = format!("{v:.1}");
        t.strip_suffix(".0").map(str::to_string).unwrap_or(t)
    } else {
        format!("{:.2}", v * 100.0)
    }
}

fn value_o(m: BootstrapMetric, v: Option<f64>) -> String {
    v.map(|v| value(m, v)).unwrap_or_else(|| "–".into())
}

fn interval_text(m: BootstrapMetric, i: Option<Interval>) -> String {
    match i {
        Some(i) => format!("[{}, {}]", value(m, i.lo), value(m, i.hi)),
        None => "[–]".into(),
    }
}

pub(super) fn md_roi(o: &mut String, rep: &Report) {
    let c = &rep.config;
    let _ = writeln!(o, "## Region of interest\n");
    if c.roi == "none" {
        let _ = writeln!(
            o,
            "Region of interest: **none** (`--roi none`, the default): every object counts, \
             wherever it is. VoD labels only the camera's field of view, so a real moving object \
             that a tracker reports outside it is a false positive here; `--roi camera-fov` \
             evaluates inside VoD's annotated area only.\n"
        );
        return;
    }
    let _ = writeln!(
        o,
        "Region of interest: **`{}`**, applied to GT and predictions alike before matching: an \
         object is inside when at least {} % of its distinct points are. GT objects outside, \
         removed: {}. Predictions outside are ignored (neither TP nor FP, KITTI's DontCare \
         rule).\n",
        c.roi,
        c.roi_min_fraction * 100.0,
        c.roi_gt_removed
    );
    let _ = writeln!(o, "| run | predictions ignored |\n|---|---:|");
    for r in &rep.runs {
        let _ = writeln!(o, "| {} | {} |", r.label, r.roi_ignored.unwrap_or(0));
    }
    o.push('\n');
}

fn unit_text(rep: &Report) -> String {
    let Some(b) = &rep.config.bootstrap else {
        return String::new();
    };
    let what = match b.unit {
        BootstrapUnit::Clip => format!("{} whole clips", b.units),
        _ => format!(
            "{} blocks of {} consecutive frames within the clips ({}; a trajectory cut by a \
             block boundary counts as two there, and each track keeps its whole-clip score)",
            b.units,
            b.config.block_frames,
            if b.config.unit == BootstrapUnit::Block {
                "`--bootstrap-unit block`".to_string()
            } else {
                format!("fewer than {} clips", b.config.min_clips)
            }
        ),
    };
    format!(
        "Resampled: {what}. {} resamples drawn with replacement (seed {}); each runs the whole \
         procedure, its own best-MOTA threshold included. Percentile intervals{}.",
        b.config.resamples,
        b.config.seed,
        if b.unit == BootstrapUnit::Clip {
            ""
        } else {
            ", shifted by the difference between the headline value and the value of the \
             blocks evaluated one by one (what the cuts themselves change)"
        }
    )
}

pub(super) fn md_intervals(o: &mut String, rep: &Report) {
    let Some(level) = rep.level() else {
        return;
    };
    let _ = writeln!(o, "### {:.0} % confidence intervals\n", level * 100.0);
    let _ = writeln!(
        o,
        "`value [lo, hi]`: the value on all data and its bootstrap interval; IDS is a count. {}\n",
        unit_text(rep)
    );
    let names: Vec<&str> = BOOTSTRAP_METRICS.iter().map(|m| m.name()).collect();
    let _ = writeln!(o, "| run | {} |", names.join(" | "));
    let _ = writeln!(o, "|---|{}", "---:|".repeat(names.len()));
    for r in &rep.runs {
        let cells: Vec<String> = BOOTSTRAP_METRICS
            .iter()
            .map(|&m| {
                format!(
                    "{} {}",
                    value_o(m, m.of(&r.result.combined)),
                    interval_text(m, r.interval(m, level))
                )
            })
            .collect();
        let _ = writeln!(o, "| {} | {} |", r.label, cells.join(" | "));
    }
    o.push('\n');
}

pub(super) fn md_paired(o: &mut String, rep: &Report) {
    let Some(level) = rep.level() else {
        return;
    };
    if rep.paired.is_empty() {
        return;
    }
    let _ = writeln!(o, "### Paired comparisons\n");
    let _ = writeln!(
        o,
        "Each pair of runs on the same resamples (paired bootstrap): the difference A − B on \
         all data, its {:.0} % interval, and the share of resamples in which A is better (higher; \
         for IDS, fewer; ties count for neither). An interval that excludes 0 says the \
         difference is larger than what the choice of {} explains.\n",
        level * 100.0,
        rep.config
            .bootstrap
            .as_ref()
            .map(|b| if b.unit == BootstrapUnit::Clip {
                "clips"
            } else {
                "frames"
            })
            .unwrap_or("data")
    );
    #[cfg(feature = "plotters")]
    {
        let names: Vec<String> = rep
            .runs
            .iter()
            .enumerate()
            .map(|(i, r)| format!("{} = {}", i + 1, r.label))
            .collect();
        let _ = writeln!(
            o,
            "![paired differences](paired.svg)\n\nIn the figure the runs are numbered: {}.\n",
            names.join(", ")
        );
    }
    let _ = writeln!(o, "| A | B | metric | A − B | interval | A better in |");
    let _ = writeln!(o, "|---|---|---|---:|---:|---:|");
    for c in &rep.paired {
        let _ = writeln!(
            o,
            "| {} | {} | {} | {} | {} | {} |",
            c.a,
            c.b,
            c.metric.name(),
            value_o(c.metric, c.difference),
            interval_text(c.metric, c.interval),
            c.a_better
                .map(|f| format!("{:.1} %", f * 100.0))
                .unwrap_or_else(|| "–".into())
        );
    }
    o.push('\n');
}

/// What a sweep section says about its single-threshold metrics.
pub(super) fn sweep_threshold_text(t: SweepThreshold) -> &'static str {
    match t {
        SweepThreshold::Fixed => {
            "sAMOTA and AMOTA average the cell's own recall sweep; the single-threshold metrics \
             (MOTA, MODA, HOTA, MT/ML, IDS, FP, FN) are read at the headline operating point's \
             confidence threshold, held fixed in every cell (`--sweep-threshold fixed`, the \
             default), so that a change comes from the swept parameter alone."
        }
        SweepThreshold::PerCell => {
            "sAMOTA and AMOTA average the cell's own recall sweep; the single-threshold metrics \
             (MOTA, MODA, HOTA, MT/ML, IDS, FP, FN) are read at each cell's own best-MOTA \
             threshold (`--sweep-threshold per-cell`), so they move with both the parameter and \
             the re-chosen threshold (last column)."
        }
    }
}

fn md_bin_table(o: &mut String, rep: &Report, pick: impl Fn(&RunReport) -> Option<&Vec<BinRow>>) {
    let _ = writeln!(
        o,
        "| run | bin | GT | TP | FN | FP | IDS | MOTA | recall | precision |"
    );
    let _ = writeln!(o, "|---|---|{}", "---:|".repeat(8));
    for r in &rep.runs {
        for b in pick(r).into_iter().flatten() {
            let _ = writeln!(
                o,
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                r.label,
                b.bin,
                b.n_gt,
                b.tp,
                b.fn_,
                b.fp,
                b.ids,
                pcto(b.mota),
                pcto(b.recall),
                pcto(b.precision)
            );
        }
    }
    o.push('\n');
}

pub(super) fn md_breakdowns(o: &mut String, rep: &Report) {
    if rep.runs.iter().all(|r| r.breakdowns.is_none()) {
        return;
    }
    let _ = writeln!(o, "## Breakdowns at the operating point\n");
    let thr: Vec<String> = rep
        .runs
        .iter()
        .filter_map(|r| {
            let b = r.breakdowns.as_ref()?;
            Some(format!("{} {}", r.label, short_thr(b.threshold)))
        })
        .collect();
    let _ = writeln!(
        o,
        "Every table here is the headline pass (confidence threshold per run: {}) split by the \
         object's attributes; nothing is re-matched, so the rows add up to the headline counts. \
         TP, FN, IDS and FRAG belong to the GT object, an FP to the prediction (its own bin; it \
         has no class, so FP and MOTA appear in the `all` row of the class table only). \
         Precision in a bin is the share of the bin's predictions that were matched. An empty \
         bin's rates are `–`.\n",
        thr.join(", ")
    );
    #[cfg(feature = "plotters")]
    let _ = writeln!(o, "![breakdowns](breakdowns.svg)\n");
    let _ = writeln!(o, "### By class\n");
    let _ = writeln!(
        o,
        "VoD classes grouped: car, pedestrian, cyclist (`Cyclist` with its rider merged, and a \
         lone `rider`), other (every other moving class). A trajectory's MT/PT/ML counts in the \
         class of most of its objects.\n"
    );
    let _ = writeln!(
        o,
        "| run | class | trajectories | GT | TP | FN | recall | MT | PT | ML | IDS | FRAG | MOTP | FP | MOTA |"
    );
    let _ = writeln!(o, "|---|---|{}", "---:|".repeat(13));
    for r in &rep.runs {
        for c in r.breakdowns.iter().flat_map(|b| &b.by_class) {
            let _ = writeln!(
                o,
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                r.label,
                if c.class == "all" {
                    "**all**"
                } else {
                    c.class.as_str()
                },
                c.trajectories,
                c.n_gt,
                c.tp,
                c.fn_,
                pcto(c.recall),
                pcto(c.mt),
                pcto(c.pt),
                pcto(c.ml),
                c.ids,
                c.frag,
                pcto(c.motp),
                c.fp.map(|f| f.to_string()).unwrap_or_else(|| "–".into()),
                pcto(c.mota)
            );
        }
    }
    o.push('\n');
    let bins = &rep.config.breakdown_bins;
    let has_coords = rep
        .runs
        .iter()
        .any(|r| r.breakdowns.as_ref().is_some_and(|b| b.by_range.is_some()));
    let _ = writeln!(o, "### By range\n");
    if has_coords {
        let _ = writeln!(
            o,
            "Distance of the object's point centroid from the radar (bin edges {:?} m, \
             `--range-bins`).\n",
            bins.range_m
        );
        md_bin_table(o, rep, |r| r.breakdowns.as_ref()?.by_range.as_ref());
        let _ = writeln!(o, "### By radial speed\n");
        let _ = writeln!(
            o,
            "Absolute mean ego-motion-compensated radial velocity of the object's points (bin \
             edges {:?} m/s, `--speed-bins`). An object crossing the beam has a radial speed \
             near 0 whatever its real speed.\n",
            bins.speed_mps
        );
        md_bin_table(o, rep, |r| r.breakdowns.as_ref()?.by_speed.as_ref());
    } else {
        let _ = writeln!(
            o,
            "Not available: the range and speed breakdowns need the radar points, which a \
             JSON-lines ground truth does not carry (give MCAP logs).\n"
        );
    }
    let _ = writeln!(o, "### By points per object\n");
    let _ = writeln!(
        o,
        "Distinct radar points of the object (bin edges {:?}, `--points-bins`). Objects below \
         the validity threshold ({} points) were removed before matching, so the first bin \
         starts there in effect; the validity sweep above moves that threshold itself.\n",
        bins.points, rep.config.eval.min_points
    );
    md_bin_table(o, rep, |r| r.breakdowns.as_ref().map(|b| &b.by_points));
}

#[derive(Serialize, Default)]
struct ClassCsvRow {
    run: String,
    threshold: Option<f64>,
    #[serde(flatten)]
    row: ClassRow,
    roi: String,
}

#[derive(Serialize, Default)]
struct BinCsvRow {
    run: String,
    threshold: Option<f64>,
    #[serde(flatten)]
    row: BinRow,
    roi: String,
}

#[derive(Serialize, Default)]
struct PairedCsvRow {
    a: String,
    b: String,
    metric: String,
    difference: Option<f64>,
    lo: Option<f64>,
    hi: Option<f64>,
    resamples: Option<usize>,
    a_better: Option<f64>,
    roi: String,
}

/// `breakdown_class.csv`, `breakdown_range.csv`, `breakdown_speed.csv`,
/// `breakdown_points.csv` (with breakdowns) and `paired.csv` (with paired comparisons).
pub(super) fn csv_files(rep: &Report) -> Result<Vec<(String, Vec<u8>)>, TableError> {
    let mut files = Vec::new();
    if rep.runs.iter().any(|r| r.breakdowns.is_some()) {
        let mut rows = Vec::new();
        for r in &rep.runs {
            if let Some(b) = &r.breakdowns {
                rows.extend(b.by_class.iter().map(|row| ClassCsvRow {
                    run: r.label.clone(),
                    threshold: b.threshold,
                    row: row.clone(),
                    roi: rep.config.roi.clone(),
                }));
            }
        }
        files.push(("breakdown_class.csv".to_string(), csv_table(&rows)?));
        type Pick = fn(&crate::eval::breakdown::Breakdowns) -> Option<&Vec<BinRow>>;
        let tables: [(&str, Pick); 3] = [
            ("breakdown_range.csv", |b| b.by_range.as_ref()),
            ("breakdown_speed.csv", |b| b.by_speed.as_ref()),
            ("breakdown_points.csv", |b| Some(&b.by_points)),
        ];
        for (name, pick) in tables {
            let mut rows = Vec::new();
            for r in &rep.runs {
                if let Some(b) = &r.breakdowns {
                    rows.extend(pick(b).into_iter().flatten().map(|row| BinCsvRow {
                        run: r.label.clone(),
                        threshold: b.threshold,
                        row: row.clone(),
                        roi: rep.config.roi.clone(),
                    }));
                }
            }
            if !rows.is_empty() {
                files.push((name.to_string(), csv_table(&rows)?));
            }
        }
    }
    if !rep.paired.is_empty() {
        let rows: Vec<PairedCsvRow> = rep
            .paired
            .iter()
            .map(|c| PairedCsvRow {
                a: c.a.clone(),
                b: c.b.clone(),
                metric: c.metric.name().into(),
                difference: c.difference,
                lo: c.interval.map(|i| i.lo),
                hi: c.interval.map(|i| i.hi),
                resamples: c.interval.map(|i| i.resamples),
                a_better: c.a_better,
                roi: rep.config.roi.clone(),
            })
            .collect();
        files.push(("paired.csv".to_string(), csv_table(&rows)?));
    }
    Ok(files)
}
