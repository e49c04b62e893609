//! SVG and PNG figures: metrics vs validity threshold, metrics vs IoU threshold, and MOTA, FP
//! and FN vs normalised recall, one line per run.

use std::path::Path;
use std::sync::OnceLock;

use anyhow::{anyhow, Context};
use plotters::coord::Shift;
use plotters::prelude::*;

use super::{Report, RunReport};
use crate::eval::{BlockMetrics, GridPoint};

static FONT: &[u8] = include_bytes!("DejaVuSans.ttf");
static FONT_OK: OnceLock<Result<(), String>> = OnceLock::new();

fn ensure_font() -> anyhow::Result<()> {
    FONT_OK
        .get_or_init(|| {
            plotters::style::register_font("sans-serif", FontStyle::Normal, FONT)
                .map_err(|_| "the bundled DejaVuSans.ttf is not a valid font".to_string())
        })
        .clone()
        .map_err(|e| anyhow!(e))
}

const COLORS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];

struct Panel {
    title: String,
    xlabel: String,
    ylabel: String,
    series: Vec<(String, Vec<(f64, f64)>)>,
}

fn bounds(p: &Panel) -> (f64, f64, f64, f64) {
    let pts = p.series.iter().flat_map(|s| s.1.iter());
    let (mut x0, mut x1, mut y0, mut y1) =
        (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for &(x, y) in pts {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if !x0.is_finite() {
        return (0.0, 1.0, 0.0, 1.0);
    }
    if x1 - x0 < 1e-9 {
        x0 -= 0.5;
        x1 += 0.5;
    }
    let pad = ((y1 - y0) * 0.08).max(1e-6);
    if y1 - y0 < 1e-9 {
        y0 -= 1.0;
        y1 += 1.0;
    }
    (x0, x1, y0 - pad, y1 + pad)
}

fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    panels: &[Panel],
    cols: usize,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 22))?;
    let rows = panels.len().div_ceil(cols);
    let areas = root.split_evenly((rows, cols));
    for (area, p) in areas.iter().zip(panels) {
        let (x0, x1, y0, y1) = bounds(p);
        let mut chart = ChartBuilder::on(area)
            .caption(&p.title, ("sans-serif", 16))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(x0..x1, y0..y1)?;
        chart
            .configure_mesh()
            .x_desc(p.xlabel.as_str())
            .y_desc(p.ylabel.as_str())
            .label_style(("sans-serif", 12))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()?;
        for (i, (label, pts)) in p.series.iter().enumerate() {
            let color = COLORS[i % COLORS.len()];
            chart
                .draw_series(LineSeries::new(pts.iter().copied(), color.stroke_width(2)))?
                .label(label.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2)));
            chart.draw_series(pts.iter().map(|&q| Circle::new(q, 3, color.filled())))?;
        }
        if !p.series.is_empty() {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .label_font(("sans-serif", 12))
                .draw()?;
        }
    }
    root.present()?;
    Ok(())
}

fn render(
    name: &str,
    title: &str,
    panels: &[Panel],
    cols: usize,
    scratch: &Path,
) -> anyhow::Result<Vec<(String, Vec<u8>)>> {
    let rows = panels.len().div_ceil(cols) as u32;
    let size = (560 * cols as u32, 40 + 380 * rows);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        draw(&root, title, panels, cols).map_err(|e| anyhow!("drawing {name}.svg: {e}"))?;
    }
    let png_path = scratch.join(format!("{name}.png"));
    {
        let root = BitMapBackend::new(&png_path, size).into_drawing_area();
        draw(&root, title, panels, cols).map_err(|e| anyhow!("drawing {name}.png: {e}"))?;
    }
    let png = std::fs::read(&png_path).with_context(|| format!("reading {}", png_path.display()))?;
    Ok(vec![(format!("{name}.svg"), svg.into_bytes()), (format!("{name}.png"), png)])
}

fn pct(v: f64) -> f64 {
    v * 100.0
}

fn sweep_panels(
    rep: &Report,
    pick: impl Fn(&RunReport) -> &Vec<GridPoint>,
    x: impl Fn(&GridPoint) -> f64,
    xlabel: &str,
) -> Vec<Panel> {
    let metrics: [(&str, fn(&BlockMetrics) -> f64); 4] = [
        ("sAMOTA", |b| pct(b.samota)),
        ("AMOTA", |b| pct(b.amota)),
        ("MOTA (best threshold)", |b| b.mota.map_or(0.0, pct)),
        ("HOTA (best threshold)", |b| pct(b.hota)),
    ];
    metrics
        .iter()
        .map(|(m, get)| Panel {
            title: format!("{m} vs {xlabel}"),
            xlabel: xlabel.to_string(),
            ylabel: format!("{} (%)", m.split(' ').next().unwrap_or(m)),
            series: rep
                .runs
                .iter()
                .map(|r| {
                    (r.label.clone(), pick(r).iter().map(|g| (x(g), get(&g.combined))).collect())
                })
                .collect(),
        })
        .collect()
}

/// Render every figure; returns (file name, bytes).
pub(super) fn render_all(rep: &Report, scratch: &Path) -> anyhow::Result<Vec<(String, Vec<u8>)>> {
    ensure_font()?;
    let mut out = Vec::new();
    let recall: Vec<Panel> = [
        ("MOTA vs recall", "MOTA (%)"),
        ("False positives vs recall", "FP"),
        ("False negatives vs recall", "FN"),
    ]
    .iter()
    .enumerate()
    .map(|(k, (title, ylabel))| Panel {
        title: title.to_string(),
        xlabel: "normalised recall r".into(),
        ylabel: ylabel.to_string(),
        series: rep
            .runs
            .iter()
            .map(|r| {
                let pts = r
                    .result
                    .sweep
                    .iter()
                    .map(|s| {
                        let y = match k {
                            0 => s.mota.map_or(0.0, pct),
                            1 => s.fp as f64,
                            _ => s.fn_ as f64,
                        };
                        (s.recall_target, y)
                    })
                    .collect();
                (r.label.clone(), pts)
            })
            .collect(),
    })
    .collect();
    out.extend(render("recall_curve", "Recall sweep", &recall, 3, scratch)?);
    let mp = sweep_panels(rep, |r| &r.sweep_min_points, |g| g.min_points as f64, "min points per object");
    out.extend(render("sweep_min_points", "Sensitivity to the validity threshold", &mp, 2, scratch)?);
    let iou = sweep_panels(rep, |r| &r.sweep_iou, |g| g.iou_threshold, "point-IoU threshold");
    out.extend(render("sweep_iou", "Sensitivity to the IoU threshold", &iou, 2, scratch)?);
    Ok(out)
}
