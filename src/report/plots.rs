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

/// A line's points; `None` is an undefined value.
type Points = Vec<(f64, Option<f64>)>;

struct Panel {
    title: String,
    xlabel: String,
    ylabel: String,
    /// Per series, (x, y) points; an undefined y (`None`) is a gap in the line, not a 0.
    series: Vec<(String, Points)>,
    /// Names of the integer x positions 0, 1, … (categorical axes: bins, classes, pairs).
    x_names: Option<Vec<String>>,
    /// Per series, vertical intervals (x, lo, hi) drawn as error bars.
    intervals: Vec<Vec<(f64, f64, f64)>>,
    /// Join the points of a series (false: unrelated categories, points only, and a line at 0).
    lines: bool,
}

impl Panel {
    fn new(title: String, xlabel: &str, ylabel: &str) -> Panel {
        Panel {
            title,
            xlabel: xlabel.to_string(),
            ylabel: ylabel.to_string(),
            series: Vec::new(),
            x_names: None,
            intervals: Vec::new(),
            lines: true,
        }
    }
}

fn bounds(p: &Panel) -> (f64, f64, f64, f64) {
    let pts = p
        .series
        .iter()
        .flat_map(|s| s.1.iter().filter_map(|&(x, y)| Some((x, y?))))
        .chain(
            p.intervals
                .iter()
                .flatten()
                .flat_map(|&(x, lo, hi)| [(x, lo), (x, hi)]),
        );
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for (x, y) in pts {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if let Some(n) = &p.x_names {
        // Every category keeps its place, defined or not.
        (x0, x1) = (-0.3, n.len().saturating_sub(1) as f64 + 0.3);
        if !y0.is_finite() {
            return (x0, x1, 0.0, 1.0);
        }
    }
    if !x0.is_finite() || !y0.is_finite() {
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
        let names = p.x_names.clone();
        let x_fmt = move |x: &f64| match &names {
            Some(n) if (x - x.round()).abs() < 1e-6 && *x >= 0.0 => {
                n.get(x.round() as usize).cloned().unwrap_or_default()
            }
            Some(_) => String::new(),
            None => format!("{x}"),
        };
        let mut mesh = chart.configure_mesh();
        mesh.x_desc(p.xlabel.as_str())
            .y_desc(p.ylabel.as_str())
            .label_style(("sans-serif", 12))
            .light_line_style(RGBColor(235, 235, 235))
            .x_label_formatter(&x_fmt);
        if let Some(n) = &p.x_names {
            mesh.x_labels(n.len().max(2));
        }
        mesh.draw()?;
        for (i, (label, pts)) in p.series.iter().enumerate() {
            let color = COLORS[i % COLORS.len()];
            // One line per run of defined values: an undefined value is a gap.
            let mut segments: Vec<Vec<(f64, f64)>> = vec![Vec::new()];
            for &(x, y) in pts {
                match y {
                    Some(y) => segments.last_mut().into_iter().for_each(|s| s.push((x, y))),
                    None => segments.push(Vec::new()),
                }
            }
            let mut first = true;
            if !p.lines {
                let zero = vec![(x0, 0.0), (x1, 0.0)];
                chart.draw_series(std::iter::once(PathElement::new(
                    zero,
                    BLACK.stroke_width(1),
                )))?;
                segments = segments.concat().into_iter().map(|q| vec![q]).collect();
            }
            for seg in segments.iter().filter(|s| !s.is_empty()) {
                let drawn = chart
                    .draw_series(LineSeries::new(seg.iter().copied(), color.stroke_width(2)))?;
                if std::mem::take(&mut first) {
                    drawn.label(label.as_str()).legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
                    });
                }
                chart.draw_series(seg.iter().map(|&q| Circle::new(q, 3, color.filled())))?;
            }
            if let Some(iv) = p.intervals.get(i) {
                chart.draw_series(iv.iter().map(|&(x, lo, hi)| {
                    PathElement::new(vec![(x, lo), (x, hi)], color.stroke_width(2))
                }))?;
                chart.draw_series(iv.iter().flat_map(|&(x, lo, hi)| {
                    [lo, hi].map(|y| Cross::new((x, y), 4, color.stroke_width(2)))
                }))?;
            }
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
    let png =
        std::fs::read(&png_path).with_context(|| format!("reading {}", png_path.display()))?;
    Ok(vec![
        (format!("{name}.svg"), svg.into_bytes()),
        (format!("{name}.png"), png),
    ])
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
    type Getter = fn(&BlockMetrics) -> Option<f64>;
    let at = match rep.config.sweep_threshold {
        crate::eval::SweepThreshold::Fixed => "headline threshold",
        crate::eval::SweepThreshold::PerCell => "cell's best threshold",
    };
    let metrics: [(&str, Getter, bool); 4] = [
        ("sAMOTA", |b| Some(pct(b.samota)), false),
        ("AMOTA", |b| Some(pct(b.amota)), false),
        ("MOTA", |b| b.mota.map(pct), true),
        ("HOTA", |b| Some(pct(b.hota)), true),
    ];
    metrics
        .iter()
        .map(|&(m, get, thresholded)| {
            let title = if thresholded {
                format!("{m} ({at}) vs {xlabel}")
            } else {
                format!("{m} vs {xlabel}")
            };
            let mut p = Panel::new(title, xlabel, &format!("{m} (%)"));
            p.series = rep
                .runs
                .iter()
                .map(|r| {
                    (
                        r.label.clone(),
                        pick(r).iter().map(|g| (x(g), get(&g.combined))).collect(),
                    )
                })
                .collect();
            p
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
    .map(|(k, (title, ylabel))| {
        let mut p = Panel::new(title.to_string(), "normalised recall r", ylabel);
        p.series = rep
            .runs
            .iter()
            .map(|r| {
                let pts = r
                    .result
                    .sweep
                    .iter()
                    .map(|s| {
                        let y = match k {
                            0 => s.mota.map(pct),
                            1 => Some(s.fp as f64),
                            _ => Some(s.fn_ as f64),
                        };
                        (s.recall_target, y)
                    })
                    .collect();
                (r.label.clone(), pts)
            })
            .collect();
        p
    })
    .collect();
    out.extend(render("recall_curve", "Recall sweep", &recall, 3, scratch)?);
    let mp = sweep_panels(
        rep,
        |r| &r.sweep_min_points,
        |g| g.min_points as f64,
        "min points per object",
    );
    out.extend(render(
        "sweep_min_points",
        "Sensitivity to the validity threshold",
        &mp,
        2,
        scratch,
    )?);
    let iou = sweep_panels(
        rep,
        |r| &r.sweep_iou,
        |g| g.iou_threshold,
        "point-IoU threshold",
    );
    out.extend(render(
        "sweep_iou",
        "Sensitivity to the IoU threshold",
        &iou,
        2,
        scratch,
    )?);
    if rep.runs.iter().any(|r| r.breakdowns.is_some()) {
        let panels = breakdown_panels(rep);
        let title = "Breakdowns at the operating point";
        out.extend(render("breakdowns", title, &panels, 2, scratch)?);
    }
    if !rep.paired.is_empty() {
        let panels = paired_panels(rep);
        let title = "Paired differences A − B with bootstrap intervals";
        out.extend(render("paired", title, &panels, 2, scratch)?);
    }
    Ok(out)
}

/// Recall and MOTA by range and speed, recall by size and class, one line per run.
fn breakdown_panels(rep: &Report) -> Vec<Panel> {
    use crate::eval::breakdown::{BinRow, Breakdowns};
    type Pick = fn(&Breakdowns) -> Option<&Vec<BinRow>>;
    type Get = fn(&BinRow) -> Option<f64>;
    let recall: Get = |b| b.recall.map(pct);
    let mota: Get = |b| b.mota.map(pct);
    let specs: [(&str, &str, Pick, Get, &str); 5] = [
        (
            "Recall by range",
            "range",
            |b| b.by_range.as_ref(),
            recall,
            "recall (%)",
        ),
        (
            "MOTA by range",
            "range",
            |b| b.by_range.as_ref(),
            mota,
            "MOTA (%)",
        ),
        (
            "Recall by radial speed",
            "radial speed",
            |b| b.by_speed.as_ref(),
            recall,
            "recall (%)",
        ),
        (
            "MOTA by radial speed",
            "radial speed",
            |b| b.by_speed.as_ref(),
            mota,
            "MOTA (%)",
        ),
        (
            "Recall by points per object",
            "points",
            |b| Some(&b.by_points),
            recall,
            "recall (%)",
        ),
    ];
    let mut panels = Vec::new();
    for (title, xlabel, pick, get, ylabel) in specs {
        let mut p = Panel::new(title.to_string(), xlabel, ylabel);
        for r in &rep.runs {
            let Some(rows) = r.breakdowns.as_ref().and_then(pick) else {
                continue;
            };
            p.x_names = Some(rows.iter().map(|b| b.bin.clone()).collect());
            let pts = rows
                .iter()
                .enumerate()
                .map(|(i, b)| (i as f64, get(b)))
                .collect();
            p.series.push((r.label.clone(), pts));
        }
        if !p.series.is_empty() {
            panels.push(p);
        }
    }
    // Recall by class over the classes any run has (a class a run lacks is a gap).
    let mut classes: Vec<String> = Vec::new();
    for r in &rep.runs {
        for c in r.breakdowns.iter().flat_map(|b| &b.by_class) {
            if !classes.contains(&c.class) {
                classes.push(c.class.clone());
            }
        }
    }
    let mut p = Panel::new("Recall by class".into(), "class", "recall (%)");
    for r in &rep.runs {
        let rows = r
            .breakdowns
            .as_ref()
            .map(|b| &b.by_class[..])
            .unwrap_or(&[]);
        let pts = classes
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let v = rows.iter().find(|x| &x.class == c).and_then(|x| x.recall);
                (i as f64, v.map(pct))
            })
            .collect();
        p.series.push((r.label.clone(), pts));
    }
    p.x_names = Some(classes);
    panels.push(p);
    panels
}

/// One panel per metric: each pair's difference with its interval.
fn paired_panels(rep: &Report) -> Vec<Panel> {
    use crate::eval::{BootstrapMetric, BOOTSTRAP_METRICS};
    BOOTSTRAP_METRICS
        .iter()
        .map(|&m| {
            let scale = if m == BootstrapMetric::Ids {
                1.0
            } else {
                100.0
            };
            let unit = if m == BootstrapMetric::Ids {
                ""
            } else {
                " (points)"
            };
            let rows: Vec<_> = rep.paired.iter().filter(|c| c.metric == m).collect();
            let mut p = Panel::new(
                format!("{} difference", m.name()),
                "A − B",
                &format!("Δ{}{unit}", m.name()),
            );
            // Runs by number (report.md names them): long labels would overlap.
            let num = |l: &str| {
                rep.runs
                    .iter()
                    .position(|r| r.label == l)
                    .map_or(0, |i| i + 1)
            };
            p.x_names = Some(
                rows.iter()
                    .map(|c| format!("{} − {}", num(&c.a), num(&c.b)))
                    .collect(),
            );
            p.lines = false;
            let pts = rows
                .iter()
                .enumerate()
                .map(|(i, c)| (i as f64, c.difference.map(|d| d * scale)))
                .collect();
            p.series.push((m.name().to_string(), pts));
            p.intervals.push(
                rows.iter()
                    .enumerate()
                    .filter_map(|(i, c)| {
                        let iv = c.interval?;
                        Some((i as f64, iv.lo * scale, iv.hi * scale))
                    })
                    .collect(),
            );
            p
        })
        .collect()
}
