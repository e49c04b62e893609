//! The run directory's figures and `report.md`: the loss curves (per step) and the validation
//! metrics (per epoch), as SVG and PNG, rewritten after every epoch.

use std::fmt::Write as _;
use std::path::Path;

#[cfg(feature = "plotters")]
use anyhow::anyhow;
use anyhow::Result;
#[cfg(feature = "plotters")]
use plotters::coord::Shift;
#[cfg(feature = "plotters")]
use plotters::prelude::*;

use super::config::TrainConfig;
use super::run::{EpochRow, StepRow};
use crate::util::write_atomic;

#[cfg(feature = "plotters")]
static FONT: &[u8] = include_bytes!("../report/DejaVuSans.ttf");

#[cfg(feature = "plotters")]
fn ensure_font() -> Result<()> {
    static OK: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    OK.get_or_init(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, FONT)
            .map_err(|_| "the bundled DejaVuSans.ttf is not a valid font".to_string())
    })
    .clone()
    .map_err(|e| anyhow!(e))
}

#[cfg(feature = "plotters")]
const COLORS: [RGBColor; 4] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
];

type Series = (String, Vec<(f64, f64)>);

#[cfg(feature = "plotters")]
fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    xlabel: &str,
    series: &[Series],
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    root.fill(&WHITE)?;
    let pts = || {
        series
            .iter()
            .flat_map(|s| s.1.iter())
            .filter(|p| p.1.is_finite())
    };
    let x1 = pts().map(|p| p.0).fold(1.0f64, f64::max);
    let x0 = pts().map(|p| p.0).fold(x1, f64::min).min(x1 - 1.0);
    let y1 = pts().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max);
    let y0 = pts().map(|p| p.1).fold(f64::INFINITY, f64::min);
    let (y0, y1) = if y0.is_finite() && y1 > y0 {
        (y0, y1)
    } else {
        (0.0, 1.0)
    };
    let pad = (y1 - y0) * 0.08;
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", 18))
        .margin(14)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))?;
    chart
        .configure_mesh()
        .x_desc(xlabel)
        .label_style(("sans-serif", 12))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    for (i, (label, p)) in series.iter().enumerate() {
        let c = COLORS[i % COLORS.len()];
        chart
            .draw_series(LineSeries::new(
                p.iter().copied().filter(|q| q.1.is_finite()),
                c.stroke_width(2),
            ))?
            .label(label.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 12))
        .draw()?;
    root.present()?;
    Ok(())
}

/// Write `NAME.svg` and `NAME.png` into `dir` (atomically).
#[cfg(feature = "plotters")]
fn figure(dir: &Path, name: &str, title: &str, xlabel: &str, series: &[Series]) -> Result<()> {
    ensure_font()?;
    let size = (720, 420);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        draw(&root, title, xlabel, series).map_err(|e| anyhow!("{name}.svg: {e}"))?;
    }
    write_atomic(dir.join(format!("{name}.svg")), svg.as_bytes())?;
    let tmp = tempfile::Builder::new().suffix(".png").tempfile_in(dir)?;
    {
        let root = BitMapBackend::new(tmp.path(), size).into_drawing_area();
        draw(&root, title, xlabel, series).map_err(|e| anyhow!("{name}.png: {e}"))?;
    }
    tmp.persist(dir.join(format!("{name}.png")))
        .map_err(|e| anyhow!("{name}.png: {e}"))?;
    crate::util::make_readable(&dir.join(format!("{name}.png")))?;
    Ok(())
}

/// Without the `plotters` feature a run directory has no figures (report.md says so).
#[cfg(not(feature = "plotters"))]
fn figure(_dir: &Path, _name: &str, _title: &str, _xlabel: &str, _series: &[Series]) -> Result<()> {
    Ok(())
}

/// The figures and `report.md` of a run directory.
pub fn write_report(
    dir: &Path,
    cfg: &TrainConfig,
    steps: &[StepRow],
    epochs: &[EpochRow],
) -> Result<()> {
    let s = |f: fn(&StepRow) -> f64| {
        steps
            .iter()
            .map(|r| (r.step as f64, f(r)))
            .collect::<Vec<_>>()
    };
    figure(
        dir,
        "losses",
        "Training losses per step",
        "step",
        &[
            ("total".into(), s(|r| r.loss)),
            ("segmentation".into(), s(|r| r.seg)),
            ("scene flow".into(), s(|r| r.flow)),
            ("tracking".into(), s(|r| r.tracking)),
        ],
    )?;
    let e = |f: fn(&EpochRow) -> f64| {
        epochs
            .iter()
            .map(|r| (r.epoch as f64 + 1.0, f(r)))
            .collect::<Vec<_>>()
    };
    figure(
        dir,
        "validation",
        "Validation (eval mode, standard GT)",
        "epoch",
        &[
            ("motion F1".into(), e(|r| r.val_f1)),
            ("precision".into(), e(|r| r.val_precision)),
            ("recall".into(), e(|r| r.val_recall)),
            ("scene-flow EPE (m)".into(), e(|r| r.val_epe)),
        ],
    )?;
    let mut md = String::new();
    let _ = writeln!(md, "# Training run\n");
    let _ = writeln!(
        md,
        "Schedule `{}`, GT rules `{:?}`, {} epochs planned, {} finished, {} steps. Every setting is in `config.toml`.\n",
        cfg.schedule.name,
        cfg.data.gt_rules,
        cfg.total_epochs(),
        epochs.len(),
        steps.len()
    );
    if cfg!(feature = "plotters") {
        let _ = writeln!(
            md,
            "![losses](losses.svg)\n\n![validation](validation.svg)\n"
        );
    } else {
        let _ = writeln!(md, "(No figures: built without the `plotters` feature.)\n");
    }
    let _ = writeln!(
        md,
        "Validation after each epoch: the `{}` split in eval mode, a point moving when its score is above {}, the points of region `{}` (`data.val_roi`); EPE over the same points. `ratrack-train validate` computes the same on any split, with a sweep of thresholds and the Doppler rule beside it.\n",
        cfg.data.val_split, cfg.model.moving_threshold, cfg.data.val_roi
    );
    let _ = writeln!(
        md,
        "| epoch | stage | lr | steps | loss | seg | flow | tracking | val pairs | precision | recall | F1 | EPE (m) |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    );
    for r in epochs {
        let _ = writeln!(
            md,
            "| {} | {} | {:.3e} | {} | {:.4} | {:.4} | {:.4} | {:.4} | {} | {:.3} | {:.3} | {:.3} | {:.3} |",
            r.epoch + 1,
            r.stage,
            r.lr,
            r.steps,
            r.loss,
            r.seg,
            r.flow,
            r.tracking,
            r.val_pairs,
            r.val_precision,
            r.val_recall,
            r.val_f1,
            r.val_epe
        );
    }
    write_atomic(dir.join("report.md"), md.as_bytes())?;
    Ok(())
}
