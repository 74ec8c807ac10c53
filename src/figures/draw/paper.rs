//! The paper's figures 4, 6, 7, 8 and 9: trajectories with their nominal
//! paths, det J with the threshold, and the panels of one follower each.

use std::ops::Range;

use formation_leader::pairs::ControllerKind;
use plotters::coord::Shift;
use plotters::prelude::*;

use super::{
    Chart, Drawn, NOMINAL, SHADE, chart, color, equal_aspect, legend, line, polyline, shade, span,
    thin, thresholds,
};
use crate::figures::series::{CONTROLLERS, Figure};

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

/// Fig. 4: the straight run's trajectories above, det J below, the drift shaded.
pub(super) fn fig4<DB: DrawingBackend>(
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
pub(super) fn fig6<DB: DrawingBackend>(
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

/// One follower's panel of a figure: its area, the follower, its law (in a
/// figure of a column per law) and its title.
type FollowerArea<DB> = (
    DrawingArea<DB, Shift>,
    usize,
    Option<ControllerKind>,
    String,
);

/// The panels of a figure with one per follower, and per law in `laws` (a
/// column each; none: one column).
fn follower_areas<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    followers: usize,
    laws: &[ControllerKind],
) -> Vec<FollowerArea<DB>> {
    let columns = laws.len().max(1);
    root.split_evenly((followers, columns))
        .into_iter()
        .enumerate()
        .map(|(i, area)| {
            let (f, k) = (i / columns + 1, laws.get(i % columns).copied());
            let title = match k {
                Some(k) => format!("follower {f}, {}", k.as_str()),
                None => format!("follower {f}"),
            };
            (area, f, k, title)
        })
        .collect()
}

/// One follower's panel over the run's time, `y` labelled `y_label`, with
/// `shaded` shaded.
fn follower_panel<'a, DB: DrawingBackend + 'a>(
    area: &'a DrawingArea<DB, Shift>,
    title: &str,
    t_range: &Range<f64>,
    (y, y_label): (&Range<f64>, &str),
    shaded: &[(f64, f64)],
) -> std::result::Result<Chart<'a, DB>, DrawingAreaErrorKind<DB::ErrorType>> {
    let mut ch = chart(area, title, t_range.clone(), y.clone(), ("t [s]", y_label))?;
    shade(&mut ch, shaded, SHADE)?;
    Ok(ch)
}

/// Fig. 7: rho - rho_hat within +-2 sigma, a panel per follower and law.
pub(super) fn fig7<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    fig: &Figure,
    (t, t_range): (&[f64], &Range<f64>),
    followers: &usize,
    straight: &[(f64, f64)],
) -> Drawn<DB> {
    let c = &fig.data;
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
    for (area, f, k, title) in follower_areas(root, *followers, &CONTROLLERS) {
        let k = k.expect("a panel per law");
        let y = (&y, "rho - rho_hat [m]");
        let mut ch = follower_panel(&area, &title, t_range, y, straight)?;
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
pub(super) fn fig8<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    fig: &Figure,
    (t, t_range): (&[f64], &Range<f64>),
    followers: &usize,
    straight: &[(f64, f64)],
) -> Drawn<DB> {
    let c = &fig.data;
    let y = 0.0..span(
        c.names
            .iter()
            .filter(|n| n.ends_with("_abs_err"))
            .map(|n| c.get(n)),
    )
    .end;
    for (area, f, _, title) in follower_areas(root, *followers, &[]) {
        let y = (&y, "|rho - rho_des| [m]");
        let mut ch = follower_panel(&area, &title, t_range, y, straight)?;
        law_lines(&mut ch, t, c, |k| format!("{k}_f{f}_abs_err"), 2)?;
        legend(&mut ch, SeriesLabelPosition::UpperRight)?;
    }
    Ok(())
}

/// Fig. 9: det J of follower 1 under both laws, the threshold, the active intervals shaded.
pub(super) fn fig9<DB: DrawingBackend>(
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
    law_lines(&mut ch, t, c, |k| format!("{k}_det_j"), 1)?;
    thresholds(&mut ch, *threshold, t_range, 2, "+-switching threshold")?;
    legend(&mut ch, SeriesLabelPosition::LowerRight)?;
    Ok(())
}

/// One line per law of its column `name(law)`, in the law's colour and
/// `width`, labelled with the law.
fn law_lines<'a, DB: DrawingBackend + 'a>(
    ch: &mut Chart<'a, DB>,
    t: &[f64],
    c: &crate::figures::series::Columns,
    name: impl Fn(&str) -> String,
    width: u32,
) -> Drawn<DB> {
    for k in CONTROLLERS {
        let style = color(k).stroke_width(width);
        line(ch, t, c.get(&name(k.as_str())), style, Some(k.as_str()))?;
    }
    Ok(())
}
