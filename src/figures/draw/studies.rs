//! The studies' figures: a sweep's mean and spread against the swept value,
//! the excitation study's Pareto front, and the safety study's bars.

use std::ops::Range;

use formation_leader::pairs::ControllerKind;
use plotters::coord::Shift;
use plotters::prelude::*;

use super::{Drawn, chart, color, legend, line, polyline, tick_label};
use crate::figures::series::{CONTROLLERS, Figure};

/// A sweep: a panel per metric, mean +- sd against the swept value.
pub(super) fn sweep<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    fig: &Figure,
    (t, t_range): (&[f64], &Range<f64>),
    runs: &usize,
    x: &(&str, &str),
    panels: &[crate::figures::series::Panel],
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
        legend(&mut ch, corner(panel))?;
    }
    Ok(())
}

const GRAMIAN: RGBColor = RGBColor(20, 140, 60);
const SIGNAL: RGBColor = RGBColor(120, 160, 230);
const DOMINATED: RGBColor = RGBColor(225, 245, 228);

/// The 2 x 2 panels of the excitation study: error (top) and effort (bottom)
/// against excursion, for the scenario's Q (left) and a slip-matched Q (right).
/// The region that would dominate each half's default is shaded.
pub(super) fn pareto<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    c: &crate::figures::series::Columns,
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
pub(super) fn bars<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    c: &crate::figures::series::Columns,
    cases: &[String],
    settings: &[(&str, &str)],
    contact: f64,
    panels: &[crate::figures::series::Panel],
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
            .caption(&panel.title, ("sans-serif", 22))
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
        legend(&mut ch, corner(panel))?;
    }
    Ok(())
}

/// Where a panel's legend goes: the upper corner its data leave free.
fn corner(panel: &crate::figures::series::Panel) -> SeriesLabelPosition {
    if panel.legend_right {
        SeriesLabelPosition::UpperRight
    } else {
        SeriesLabelPosition::UpperLeft
    }
}
