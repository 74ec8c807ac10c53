//! Drawing a [`Figure`] with plotters from its columns: charts, shaded
//! intervals, thresholds, legends, trajectories with equal aspect.

use std::ops::Range;

use formation_leader::ControllerKind;
use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

use super::series::{CONTROLLERS, Figure, Kind};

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

fn trajectories<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    fig: &Figure,
    title: &str,
    followers: usize,
    prefixes: &[(&str, RGBColor, &str)],
) -> Drawn<DB> {
    let c = &fig.data;
    let mut xs = vec![c.get("leader_x")];
    let mut ys = vec![c.get("leader_y")];
    for f in 1..=followers {
        xs.push(c.get(&format!("f{f}_nominal_x")));
        ys.push(c.get(&format!("f{f}_nominal_y")));
        for (p, _, _) in prefixes {
            xs.push(c.get(&format!("{p}f{f}_x")));
            ys.push(c.get(&format!("{p}f{f}_y")));
        }
    }
    let (w, h) = area.dim_in_pixel();
    let (x, y) = equal_aspect(
        span(xs),
        span(ys),
        (w.saturating_sub(100), h.saturating_sub(100)),
    );
    let mut ch = chart(area, title, x, y, ("x [m]", "y [m]"))?;
    let path = |name: &str| {
        (
            thin(c.get(&format!("{name}_x"))),
            thin(c.get(&format!("{name}_y"))),
        )
    };
    let (lx, ly) = path("leader");
    line(&mut ch, &lx, &ly, BLACK.stroke_width(2), Some("leader"))?;
    for f in 1..=followers {
        let label = (f == 1).then_some("nominal (desired) marker paths");
        let (nx, ny) = path(&format!("f{f}_nominal"));
        polyline(&mut ch, &nx, &ny, NOMINAL.stroke_width(2), true, label)?;
        for (p, color, name) in prefixes {
            let label = (f == 1).then_some(*name);
            let (px, py) = path(&format!("{p}f{f}"));
            line(&mut ch, &px, &py, color.stroke_width(2), label)?;
        }
    }
    legend(&mut ch, SeriesLabelPosition::UpperLeft)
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

/// Fig. 4: the straight run's trajectories above, det J below, the drift shaded.
fn fig4<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    fig: &Figure,
    (t, t_range): (&[f64], &Range<f64>),
    followers: &usize,
    threshold: &f64,
    drift: &[(f64, f64)],
) -> Drawn<DB> {
    let c = &fig.data;
    let (top, bottom) = root.split_vertically(560);
    trajectories(
        &top,
        fig,
        "(a) marker paths drift from the nominal ones",
        *followers,
        &[(
            "",
            color(ControllerKind::Standard),
            "followers' markers (standard law)",
        )],
    )?;
    let series: Vec<&[f64]> = (1..=*followers)
        .map(|f| c.get(&format!("f{f}_det_j")))
        .collect();
    let mut y = span(series.iter().copied());
    y = y.start.min(-1.5 * threshold)..y.end.max(1.5 * threshold);
    let mut ch = chart(
        &bottom,
        "(b) det J drops to zero; unobservable interval shaded",
        0.0..t_range.end,
        y,
        ("t [s]", "det J [1/(m s)]"),
    )?;
    shade(&mut ch, drift, SHADE)?;
    let palette = [RGBColor(200, 30, 30), RGBColor(230, 130, 20)];
    for f in 1..=*followers {
        let col = palette[(f - 1) % palette.len()];
        line(
            &mut ch,
            t,
            c.get(&format!("f{f}_det_j")),
            col.stroke_width(1),
            Some(&format!("follower {f}")),
        )?;
    }
    thresholds(
        &mut ch,
        *threshold,
        &(0.0..t_range.end),
        1,
        "switching threshold",
    )?;
    legend(&mut ch, SeriesLabelPosition::UpperRight)?;
    Ok(())
}

/// Fig. 6: trajectories of both laws with the nominal paths.
fn fig6<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    fig: &Figure,
    followers: &usize,
) -> Drawn<DB> {
    let prefixes: Vec<(String, RGBColor, String)> = CONTROLLERS
        .iter()
        .map(|k| {
            (
                format!("{}_", k.as_str()),
                color(*k),
                format!("followers' markers, {}", k.as_str()),
            )
        })
        .collect();
    let refs: Vec<(&str, RGBColor, &str)> = prefixes
        .iter()
        .map(|(a, b, c)| (a.as_str(), *b, c.as_str()))
        .collect();
    trajectories(
        root,
        fig,
        "leader, followers' markers and their nominal paths",
        *followers,
        &refs,
    )?;
    Ok(())
}

/// Fig. 7: rho - rho_hat within +-2 sigma, a panel per follower and law.
fn fig7<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    fig: &Figure,
    (t, t_range): (&[f64], &Range<f64>),
    followers: &usize,
    straight: &[(f64, f64)],
) -> Drawn<DB> {
    let c = &fig.data;
    let areas = root.split_evenly((*followers, CONTROLLERS.len()));
    let all: Vec<&[f64]> = c
        .names
        .iter()
        .filter(|n| n.ends_with("_2sigma"))
        .map(|n| c.get(n))
        .collect();
    let bound = all
        .iter()
        .flat_map(|s| s.iter())
        .fold(0.0f64, |m, v| m.max(*v))
        .min(0.5);
    let errs = span(
        c.names
            .iter()
            .filter(|n| n.ends_with("_err"))
            .map(|n| c.get(n)),
    );
    let y = (errs.start.min(-bound) * 1.05)..(errs.end.max(bound) * 1.05);
    for (i, area) in areas.iter().enumerate() {
        let (f, k) = (
            i / CONTROLLERS.len() + 1,
            CONTROLLERS[i % CONTROLLERS.len()],
        );
        let title = format!("follower {f}, {}", k.as_str());
        let mut ch = chart(
            area,
            &title,
            t_range.clone(),
            y.clone(),
            ("t [s]", "rho - rho_hat [m]"),
        )?;
        shade(&mut ch, straight, SHADE)?;
        let two_sigma = c.get(&format!("{}_f{f}_2sigma", k.as_str()));
        let neg: Vec<f64> = two_sigma.iter().map(|v| -v).collect();
        line(
            &mut ch,
            t,
            two_sigma,
            BLACK.stroke_width(1),
            Some("+-2 sigma"),
        )?;
        line(&mut ch, t, &neg, BLACK.stroke_width(1), None)?;
        line(
            &mut ch,
            t,
            c.get(&format!("{}_f{f}_err", k.as_str())),
            color(k).stroke_width(2),
            Some("rho - rho_hat"),
        )?;
        legend(&mut ch, SeriesLabelPosition::LowerRight)?;
    }
    Ok(())
}

/// Fig. 8: |rho - rho_des|, a panel per follower, both laws.
fn fig8<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    fig: &Figure,
    (t, t_range): (&[f64], &Range<f64>),
    followers: &usize,
    straight: &[(f64, f64)],
) -> Drawn<DB> {
    let c = &fig.data;
    let areas = root.split_evenly((*followers, 1));
    let y = 0.0..span(
        c.names
            .iter()
            .filter(|n| n.ends_with("_abs_err"))
            .map(|n| c.get(n)),
    )
    .end;
    for (i, area) in areas.iter().enumerate() {
        let f = i + 1;
        let mut ch = chart(
            area,
            &format!("follower {f}"),
            t_range.clone(),
            y.clone(),
            ("t [s]", "|rho - rho_des| [m]"),
        )?;
        shade(&mut ch, straight, SHADE)?;
        for k in CONTROLLERS {
            line(
                &mut ch,
                t,
                c.get(&format!("{}_f{f}_abs_err", k.as_str())),
                color(k).stroke_width(2),
                Some(k.as_str()),
            )?;
        }
        legend(&mut ch, SeriesLabelPosition::UpperRight)?;
    }
    Ok(())
}

/// Fig. 9: det J of follower 1 under both laws, the threshold, the active intervals shaded.
fn fig9<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    fig: &Figure,
    (t, t_range): (&[f64], &Range<f64>),
    threshold: &f64,
    active: &[(f64, f64)],
) -> Drawn<DB> {
    let c = &fig.data;
    let y = span(
        CONTROLLERS
            .iter()
            .map(|k| c.get(&format!("{}_det_j", k.as_str()))),
    );
    let title = "det J, follower 1; active law intervals shaded";
    let mut ch = chart(
        root,
        title,
        t_range.clone(),
        y,
        ("t [s]", "det J [1/(m s)]"),
    )?;
    shade(&mut ch, active, RGBColor(215, 225, 245))?;
    for k in CONTROLLERS {
        line(
            &mut ch,
            t,
            c.get(&format!("{}_det_j", k.as_str())),
            color(k).stroke_width(1),
            Some(k.as_str()),
        )?;
    }
    thresholds(&mut ch, *threshold, t_range, 2, "+-switching threshold")?;
    legend(&mut ch, SeriesLabelPosition::LowerRight)?;
    Ok(())
}

/// A sweep: a panel per metric, mean +- sd against the swept value.
fn sweep<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    fig: &Figure,
    (t, t_range): (&[f64], &Range<f64>),
    runs: &usize,
    x: &(&str, &str),
    panels: &[super::series::Panel],
) -> Drawn<DB> {
    let c = &fig.data;
    let areas = root.split_evenly((panels.len(), 1));
    for (area, panel) in areas.iter().zip(panels) {
        let hi = CONTROLLERS
            .iter()
            .flat_map(|k| {
                let m = c.get(&format!("{}_{}_mean", k.as_str(), panel.metric));
                let s = c.get(&format!("{}_{}_sd", k.as_str(), panel.metric));
                m.iter().zip(s).map(|(a, b)| a + b).collect::<Vec<_>>()
            })
            .fold(0.0f64, f64::max);
        let title = format!("{}, mean +- sd over {runs} runs", panel.title);
        let pad = 0.05 * (t_range.end - t_range.start).max(1.0);
        let mut ch = chart(
            area,
            &title,
            (t_range.start - pad)..(t_range.end + pad),
            0.0..hi * 1.1,
            (x.1, panel.y_label),
        )?;
        for k in CONTROLLERS {
            let m = c.get(&format!("{}_{}_mean", k.as_str(), panel.metric));
            let s = c.get(&format!("{}_{}_sd", k.as_str(), panel.metric));
            let style = color(k).stroke_width(2);
            ch.draw_series(
                t.iter()
                    .zip(m)
                    .zip(s)
                    .map(|((x, m), s)| ErrorBar::new_vertical(*x, m - s, *m, m + s, style, 10)),
            )?;
            line(&mut ch, t, m, style, Some(k.as_str()))?;
        }
        let corner = if panel.legend_right {
            SeriesLabelPosition::UpperRight
        } else {
            SeriesLabelPosition::UpperLeft
        };
        legend(&mut ch, corner)?;
    }
    Ok(())
}

const GRAMIAN: RGBColor = RGBColor(20, 140, 60);
const SIGNAL: RGBColor = RGBColor(120, 160, 230);
const DOMINATED: RGBColor = RGBColor(225, 245, 228);

/// The 2 x 2 panels of the excitation study: error (top) and effort (bottom)
/// against excursion, for the scenario's Q (left) and a slip-matched Q (right).
/// The region that would dominate each half's default is shaded.
fn pareto<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    c: &super::series::Columns,
    notes: &[String],
) -> Drawn<DB> {
    let areas = root.split_evenly((2, 2));
    let (half, group, psi) = (c.get("half"), c.get("group"), c.get("psi"));
    let panels = [
        (
            "err",
            "(a) estimate error",
            "RMS of rho - rho_hat, straight [m]",
        ),
        (
            "effort",
            "(b) control effort",
            "RMS of commanded wF, straight [rad/s]",
        ),
    ];
    let halves = ["the scenario's Q", "Q matched to the slip"];
    for (h, q) in halves.iter().enumerate() {
        let rows: Vec<usize> = (0..psi.len()).filter(|&i| half[i] == h as f64).collect();
        let Some(&default) = rows.first() else {
            continue;
        };
        for (p, (column, title, y_label)) in panels.iter().enumerate() {
            let y = c.get(column);
            let x_hi = rows.iter().map(|&i| psi[i]).fold(0.0, f64::max) * 1.15;
            let y_hi = rows.iter().map(|&i| y[i]).fold(0.0, f64::max) * 1.15;
            let mut ch = chart(
                &areas[2 * p + h],
                &format!("{title}, {q}"),
                0.0..x_hi,
                0.0..y_hi,
                ("RMS of psi - psi_des, straight [rad]", y_label),
            )?;
            ch.draw_series(std::iter::once(Rectangle::new(
                [(0.0, 0.0), (psi[default], y[default])],
                DOMINATED.filled(),
            )))?
            .label("better than the default on both axes")
            .legend(|(x, y)| Rectangle::new([(x, y - 6), (x + 24, y + 6)], DOMINATED.filled()));
            let of = |g: f64| {
                let mut v: Vec<usize> = rows.iter().copied().filter(|&i| group[i] == g).collect();
                v.sort_by(|a, b| psi[*a].total_cmp(&psi[*b]));
                v
            };
            let paper = color(ControllerKind::Switching);
            for (g, col, name) in [
                (0.0, paper, "paper's law, square wave, amplitude swept"),
                (2.0, GRAMIAN, "gramian law, bound b swept"),
            ] {
                let v = of(g);
                let (xs, ys): (Vec<f64>, Vec<f64>) = v.iter().map(|&i| (psi[i], y[i])).unzip();
                line(&mut ch, &xs, &ys, col.stroke_width(2), Some(name))?;
                ch.draw_series(
                    xs.iter()
                        .zip(&ys)
                        .map(|(a, b)| Circle::new((*a, *b), 4, col.filled())),
                )?;
            }
            ch.draw_series(
                of(1.0)
                    .into_iter()
                    .map(|i| TriangleMarker::new((psi[i], y[i]), 6, SIGNAL.filled())),
            )?
            .label("paper's law, other period or shape")
            .legend(|(x, y)| TriangleMarker::new((x + 12, y), 6, SIGNAL.filled()));
            ch.draw_series(std::iter::once(Circle::new(
                (psi[default], y[default]),
                9,
                BLACK.stroke_width(2),
            )))?
            .label("the shipped default (square, A=0.4, T=1)")
            .legend(|(x, y)| Circle::new((x + 12, y), 6, BLACK.stroke_width(2)));
            ch.draw_series(rows.iter().map(|&i| {
                EmptyElement::at((psi[i], y[i]))
                    + Text::new(notes[i].clone(), (6, -16), ("sans-serif", 13))
            }))?;
            legend(&mut ch, SeriesLabelPosition::LowerRight)?;
        }
    }
    Ok(())
}

const SETTING_COLORS: [RGBColor; 3] = [
    RGBColor(20, 140, 60),
    RGBColor(120, 160, 230),
    RGBColor(200, 30, 30),
];

/// Grouped bars, one group per case and a bar per setting it ran, with
/// +-sd; a panel per metric. The case names label the groups.
fn bars<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    c: &super::series::Columns,
    cases: &[String],
    settings: &[(&str, &str)],
    contact: f64,
    panels: &[super::series::Panel],
) -> Drawn<DB> {
    let areas = root.split_evenly((panels.len(), 1));
    for (area, panel) in areas.iter().zip(panels) {
        let column = |key: &str, what: &str| c.get(&format!("{key}_{}_{what}", panel.metric));
        // Each case's bars side by side, as many as settings it ran.
        let ran = |i: usize| -> Vec<bool> {
            settings
                .iter()
                .map(|(k, _)| column(k, "mean")[i].is_finite())
                .collect()
        };
        let at = |i: usize, j: usize| {
            let ran = ran(i);
            let width = 0.8 / ran.iter().filter(|r| **r).count() as f64;
            let rank = ran[..j].iter().filter(|r| **r).count();
            (i as f64 - 0.4 + width * (rank as f64 + 0.5), width)
        };
        let hi = settings
            .iter()
            .flat_map(|(k, _)| {
                let (m, s) = (column(k, "mean"), column(k, "sd"));
                m.iter().zip(s).map(|(a, b)| a + b).collect::<Vec<_>>()
            })
            .filter(|v| v.is_finite())
            .fold(
                if panel.metric == "closest" {
                    contact
                } else {
                    0.0
                },
                f64::max,
            );
        let mut ch = ChartBuilder::on(area)
            .caption(panel.title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(75)
            .build_cartesian_2d(-0.5..cases.len() as f64 - 0.5, 0.0..(hi * 1.15).max(1e-3))?;
        ch.configure_mesh()
            .disable_x_mesh()
            .x_labels(cases.len())
            .x_label_formatter(&|x| {
                let i = x.round();
                if (x - i).abs() < 1e-6 && i >= 0.0 {
                    cases.get(i as usize).cloned().unwrap_or_default()
                } else {
                    String::new()
                }
            })
            .y_desc(panel.y_label)
            .y_label_formatter(&tick_label)
            .label_style(("sans-serif", 16))
            .axis_desc_style(("sans-serif", 18))
            .light_line_style(RGBColor(240, 240, 240))
            .draw()?;
        for (j, ((key, name), colour)) in settings.iter().zip(SETTING_COLORS).enumerate() {
            let (m, s) = (column(key, "mean"), column(key, "sd"));
            let shown: Vec<usize> = (0..cases.len()).filter(|&i| m[i].is_finite()).collect();
            ch.draw_series(shown.iter().map(|&i| {
                let (x, w) = at(i, j);
                Rectangle::new([(x - w * 0.45, 0.0), (x + w * 0.45, m[i])], colour.filled())
            }))?
            .label(*name)
            .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 24, y + 6)], colour.filled()));
            ch.draw_series(shown.iter().map(|&i| {
                ErrorBar::new_vertical(
                    at(i, j).0,
                    (m[i] - s[i]).max(0.0),
                    m[i],
                    m[i] + s[i],
                    BLACK.stroke_width(1),
                    8,
                )
            }))?;
        }
        if panel.metric == "closest" {
            polyline(
                &mut ch,
                &[-0.5, cases.len() as f64 - 0.5],
                &[contact, contact],
                BLACK.stroke_width(2),
                true,
                Some("contact: twice the radius"),
            )?;
        }
        let corner = if panel.legend_right {
            SeriesLabelPosition::UpperRight
        } else {
            SeriesLabelPosition::UpperLeft
        };
        legend(&mut ch, corner)?;
    }
    Ok(())
}
