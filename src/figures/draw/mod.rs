//! Drawing a [`Figure`] with plotters from its columns: charts, shaded
//! intervals, thresholds, legends, trajectories with equal aspect.

use std::ops::Range;

use formation_leader::pairs::ControllerKind;
use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

use super::series::{Figure, Kind};

mod paper;
mod studies;

use paper::{fig4, fig6, fig7, fig8, fig9};
use studies::{bars, pareto, sweep};

fn color(c: ControllerKind) -> RGBColor {
    match c {
        ControllerKind::Standard => RGBColor(200, 30, 30),
        _ => RGBColor(20, 70, 200),
    }
}

const NOMINAL: RGBColor = RGBColor(120, 120, 120);
const SHADE: RGBColor = RGBColor(225, 225, 225);

type Chart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;
type Drawn<DB> = std::result::Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

/// The range of some series, padded by 5% (and never empty).
fn span<'a>(series: impl IntoIterator<Item = &'a [f64]>) -> Range<f64> {
    let (lo, hi) = series
        .into_iter()
        .flatten()
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(*v), hi.max(*v))
        });
    if !lo.is_finite() {
        return -1.0..1.0;
    }
    let pad = ((hi - lo) * 0.05).max(1e-6);
    (lo - pad)..(hi + pad)
}

/// x and y ranges with the same scale per pixel, for trajectories.
fn equal_aspect(x: Range<f64>, y: Range<f64>, size: (u32, u32)) -> (Range<f64>, Range<f64>) {
    let (w, h) = (f64::from(size.0.max(1)), f64::from(size.1.max(1)));
    let scale = ((x.end - x.start) / w).max((y.end - y.start) / h);
    let (cx, cy) = ((x.start + x.end) / 2.0, (y.start + y.end) / 2.0);
    (
        (cx - scale * w / 2.0)..(cx + scale * w / 2.0),
        (cy - scale * h / 2.0)..(cy + scale * h / 2.0),
    )
}

/// An axis label without a "-0.0".
fn tick_label(v: &f64) -> String {
    let v = if v.abs() < 1e-9 { 0.0 } else { *v };
    // The fewest decimals (up to 4) that show the tick exactly.
    let digits = (0..4)
        .find(|d| {
            let scaled = v * 10f64.powi(*d);
            (scaled - scaled.round()).abs() < 1e-6 * scaled.abs().max(1.0)
        })
        .unwrap_or(4) as usize;
    format!("{v:.digits$}")
}

pub(crate) fn chart<'a, DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    title: &str,
    x: Range<f64>,
    y: Range<f64>,
    labels: (&str, &str),
) -> std::result::Result<Chart<'a, DB>, DrawingAreaErrorKind<DB::ErrorType>> {
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(75)
        .build_cartesian_2d(x, y)?;
    chart
        .configure_mesh()
        .x_desc(labels.0)
        .y_desc(labels.1)
        .label_style(("sans-serif", 16))
        .axis_desc_style(("sans-serif", 18))
        .light_line_style(RGBColor(240, 240, 240))
        .x_label_formatter(&tick_label)
        .y_label_formatter(&tick_label)
        .draw()?;
    Ok(chart)
}

fn shade<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart<'a, DB>,
    spans: &[(f64, f64)],
    color: RGBColor,
) -> Drawn<DB> {
    let y = chart.y_range();
    chart.draw_series(
        spans
            .iter()
            .map(|(a, b)| Rectangle::new([(*a, y.start), (*b, y.end)], color.filled())),
    )?;
    Ok(())
}

/// Points per polyline: the bitmap backend fills a thick polyline as one
/// polygon, so a path that crosses itself would cancel where it overlaps.
const CHUNK: usize = 64;

fn line<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart<'a, DB>,
    x: &[f64],
    y: &[f64],
    style: ShapeStyle,
    label: Option<&str>,
) -> Drawn<DB> {
    polyline(chart, x, y, style, false, label)
}

/// Dashed lines at +-`threshold` across `x`, the upper one labelled.
fn thresholds<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart<'a, DB>,
    threshold: f64,
    x: &Range<f64>,
    width: u32,
    label: &str,
) -> Drawn<DB> {
    for thr in [threshold, -threshold] {
        let label = (thr > 0.0).then_some(label);
        polyline(
            chart,
            &[x.start, x.end],
            &[thr, thr],
            BLACK.stroke_width(width),
            true,
            label,
        )?;
    }
    Ok(())
}

/// Draws (x, y) in chunks of [`CHUNK`] points, the first one labelled.
fn polyline<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart<'a, DB>,
    x: &[f64],
    y: &[f64],
    style: ShapeStyle,
    dash: bool,
    label: Option<&str>,
) -> Drawn<DB> {
    let points: Vec<(f64, f64)> = x.iter().copied().zip(y.iter().copied()).collect();
    for start in (0..points.len().saturating_sub(1).max(1)).step_by(CHUNK - 1) {
        let chunk = points[start..(start + CHUNK).min(points.len())]
            .iter()
            .copied();
        let series = if dash {
            chart.draw_series(DashedLineSeries::new(chunk, 8, 6, style))?
        } else {
            chart.draw_series(LineSeries::new(chunk, style))?
        };
        if let (0, Some(label)) = (start, label) {
            series
                .label(label)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], style));
        }
    }
    Ok(())
}

fn legend<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart<'a, DB>,
    position: SeriesLabelPosition,
) -> Drawn<DB> {
    chart
        .configure_series_labels()
        .position(position)
        .label_font(("sans-serif", 16))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
}

/// Every fifth point and the last: trajectories are smooth at that spacing
/// (1.5 cm), and the SVG files stay small.
fn thin(v: &[f64]) -> Vec<f64> {
    let mut out: Vec<f64> = v.iter().step_by(5).copied().collect();
    if v.len() % 5 != 1 {
        out.extend(v.last());
    }
    out
}

pub(super) fn draw<DB: DrawingBackend>(fig: &Figure, root: &DrawingArea<DB, Shift>) -> Drawn<DB> {
    root.fill(&WHITE)?;
    let root = root.titled(&fig.caption, ("sans-serif", 26))?;
    let c = &fig.data;
    let t = match &fig.kind {
        Kind::Sweep { x, .. } => c.get(x.0),
        Kind::Pareto { .. } => c.get("psi"),
        Kind::Bars { .. } => c.get("case"),
        _ => c.get("t"),
    };
    let t_range = span([t]);
    match &fig.kind {
        Kind::Fig4 {
            followers,
            threshold,
            drift,
        } => fig4(&root, fig, (t, &t_range), followers, threshold, drift)?,
        Kind::Fig6 { followers } => fig6(&root, fig, followers)?,
        Kind::Fig7 {
            followers,
            straight,
        } => fig7(&root, fig, (t, &t_range), followers, straight)?,
        Kind::Fig8 {
            followers,
            straight,
        } => fig8(&root, fig, (t, &t_range), followers, straight)?,
        Kind::Fig9 { threshold, active } => fig9(&root, fig, (t, &t_range), threshold, active)?,
        Kind::Sweep { runs, x, panels } => sweep(&root, fig, (t, &t_range), runs, x, panels)?,
        Kind::Pareto { notes } => pareto(&root, c, notes)?,
        Kind::Bars {
            cases,
            settings,
            contact,
            panels,
        } => bars(&root, c, cases, settings, *contact, panels)?,
    }
    root.present()
}
