//! `formation figures`: the paper's figures 4, 6, 7, 8, 9 and 11, drawn with
//! plotters from the same runs (`formation_sim::run`) and the same delay study
//! that `simulate` and `study delay` use. Each figure's plotted series are built
//! first as named columns, drawn from those columns (trajectories thinned to
//! every fifth point) and written whole beside the image as CSV.

use std::ops::Range;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow};
use clap::ValueEnum;
use formation_leader::ControllerKind;
use formation_robot::Unicycle;
use formation_sim::scenario::LeaderSegment;
use formation_sim::study::{Study, default_delays, delay_variants, run_study};
use formation_sim::{Sample, Scenario, Trace, run};
use formation_wire::msg::Mode;
use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Format {
    Png,
    Svg,
    Both,
}

#[derive(clap::Args)]
pub struct FiguresArgs {
    /// A built-in scenario (paper, paper-text) or a TOML file.
    #[arg(long, default_value = "paper")]
    scenario: String,
    /// Seed of the single runs (figs. 4 to 9) and of the first run of fig. 11.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Seeds per delay in fig. 11.
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u64).range(1..=100_000))]
    runs: u64,
    /// Where the figures go.
    #[arg(long, default_value = "docs/figures")]
    out: PathBuf,
    #[arg(long, value_enum, default_value = "png")]
    format: Format,
}

/// Named columns of equal length: the data of one figure.
#[derive(Default)]
struct Columns {
    names: Vec<String>,
    values: Vec<Vec<f64>>,
}

impl Columns {
    fn push(&mut self, name: impl Into<String>, values: Vec<f64>) {
        self.names.push(name.into());
        self.values.push(values);
    }

    fn get(&self, name: &str) -> &[f64] {
        let i = self
            .names
            .iter()
            .position(|n| n == name)
            .unwrap_or_else(|| panic!("no column {name}"));
        &self.values[i]
    }

    fn csv(&self) -> String {
        let rows = self.values.first().map_or(0, Vec::len);
        let mut out = self.names.join(",") + "\n";
        for r in 0..rows {
            let row: Vec<String> = self.values.iter().map(|c| c[r].to_string()).collect();
            out += &row.join(",");
            out.push('\n');
        }
        out
    }
}

/// Which figure, with what its drawing needs beyond the columns.
enum Kind {
    /// Straight run, standard law: trajectories and det J, drift shaded.
    Fig4 {
        followers: usize,
        threshold: f64,
        drift: Vec<(f64, f64)>,
    },
    /// Trajectories, standard vs switching, with the nominal follower paths.
    Fig6 { followers: usize },
    /// rho - rho_hat with +-2 sigma, per follower and controller.
    Fig7 {
        followers: usize,
        straight: Vec<(f64, f64)>,
    },
    /// |rho - rho_des| per follower, both controllers.
    Fig8 {
        followers: usize,
        straight: Vec<(f64, f64)>,
    },
    /// det J of follower 1, both controllers, threshold and active intervals.
    Fig9 {
        threshold: f64,
        active: Vec<(f64, f64)>,
    },
    /// Tracking and estimation error against delay.
    Fig11 { runs: usize },
}

struct Figure {
    name: &'static str,
    size: (u32, u32),
    caption: String,
    data: Columns,
    kind: Kind,
}

const CONTROLLERS: [ControllerKind; 2] = [ControllerKind::Standard, ControllerKind::Switching];

fn color(c: ControllerKind) -> RGBColor {
    match c {
        ControllerKind::Standard => RGBColor(200, 30, 30),
        _ => RGBColor(20, 70, 200),
    }
}

const NOMINAL: RGBColor = RGBColor(120, 120, 120);
const SHADE: RGBColor = RGBColor(225, 225, 225);

fn times(t: &Trace) -> Vec<f64> {
    t.leader
        .iter()
        .enumerate()
        .map(|(k, _)| k as f64 * t.tc)
        .collect()
}

/// [start, end) times of the maximal runs of `mask`, dropping runs shorter than `min`.
fn intervals(mask: &[bool], tc: f64, min: f64) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    let mut start = None;
    for (k, m) in mask.iter().chain(std::iter::once(&false)).enumerate() {
        match (m, start) {
            (true, None) => start = Some(k),
            (false, Some(s)) => {
                if (k - s) as f64 * tc >= min {
                    out.push((s as f64 * tc, k as f64 * tc));
                }
                start = None;
            }
            _ => {}
        }
    }
    out
}

/// The follower's marker P, true and nominal (the leader's pose plus the desired
/// polar state), in world coordinates.
fn marker_paths(t: &Trace, f: usize, d: f64, cols: &mut Columns, prefix: &str, nominal: bool) {
    let samples = &t.followers[f];
    let (rho_des, psi_des) = t.desired[f];
    cols.push(
        format!("{prefix}f{}_x", f + 1),
        samples.iter().map(|s| s.pose.marker(d).0).collect(),
    );
    cols.push(
        format!("{prefix}f{}_y", f + 1),
        samples.iter().map(|s| s.pose.marker(d).1).collect(),
    );
    if nominal {
        let at = |l: &formation_robot::Pose| {
            let a = l.th + psi_des;
            (l.x + rho_des * a.cos(), l.y + rho_des * a.sin())
        };
        cols.push(
            format!("f{}_nominal_x", f + 1),
            t.leader.iter().map(|l| at(l).0).collect(),
        );
        cols.push(
            format!("f{}_nominal_y", f + 1),
            t.leader.iter().map(|l| at(l).1).collect(),
        );
    }
}

fn leader_path(t: &Trace, cols: &mut Columns) {
    cols.push("t", times(t));
    cols.push("leader_x", t.leader.iter().map(|p| p.x).collect());
    cols.push("leader_y", t.leader.iter().map(|p| p.y).collect());
}

fn fig4(base: &Scenario, seed: u64) -> Figure {
    let mut s = base.clone();
    s.duration = 15.0;
    let v = base.leader.first().map_or(0.3, |l| l.v);
    s.leader = vec![LeaderSegment {
        until: s.duration,
        v,
        w: 0.0,
    }];
    let t = run(&s, ControllerKind::Standard, seed);
    let mut cols = Columns::default();
    leader_path(&t, &mut cols);
    for f in 0..t.followers.len() {
        marker_paths(&t, f, s.d, &mut cols, "", true);
        cols.push(
            format!("f{}_det_j", f + 1),
            t.followers[f].iter().map(|x| x.det_j).collect(),
        );
        cols.push(
            format!("f{}_det_j_true", f + 1),
            t.followers[f].iter().map(|x| x.det_j_true).collect(),
        );
        cols.push(
            format!("f{}_rho_err", f + 1),
            t.followers[f].iter().map(|x| x.rho_err()).collect(),
        );
    }
    let thr = s.switching.threshold;
    // Unobservable where every follower's |det J|, averaged over 0.5 s, is below the threshold.
    let half = (0.25 / s.tc).round() as usize;
    let quiet: Vec<bool> = (0..t.leader.len())
        .map(|k| {
            let window = k.saturating_sub(half)..(k + half + 1).min(t.leader.len());
            t.followers.iter().all(|f| {
                let w = &f[window.clone()];
                w.iter().map(|x| x.det_j.abs()).sum::<f64>() / (w.len() as f64) < thr
            })
        })
        .collect();
    let kind = Kind::Fig4 {
        followers: t.followers.len(),
        threshold: thr,
        drift: intervals(&quiet, s.tc, 0.5),
    };
    of_runs(
        "fig4",
        (1200, 1000),
        "Fig. 4: straight line, standard law",
        base,
        seed,
        kind,
        cols,
    )
}

fn fig6(s: &Scenario, traces: &[Trace]) -> Figure {
    let mut cols = Columns::default();
    leader_path(&traces[0], &mut cols);
    for (i, t) in traces.iter().enumerate() {
        for f in 0..t.followers.len() {
            marker_paths(
                t,
                f,
                s.d,
                &mut cols,
                &format!("{}_", t.controller.as_str()),
                i == 0,
            );
        }
    }
    let kind = Kind::Fig6 {
        followers: s.followers(),
    };
    of_runs(
        "fig6",
        (1200, 1000),
        "Fig. 6: trajectories",
        s,
        traces[0].seed,
        kind,
        cols,
    )
}

fn straight_mask(t: &Trace) -> Vec<bool> {
    t.followers[0].iter().map(|x| x.straight).collect()
}

/// A figure of single runs; the caption says which scenario and seed.
fn of_runs(
    name: &'static str,
    size: (u32, u32),
    title: &str,
    s: &Scenario,
    seed: u64,
    kind: Kind,
    data: Columns,
) -> Figure {
    Figure {
        name,
        size,
        caption: format!("{title} (scenario {}, seed {seed})", s.name),
        kind,
        data,
    }
}

/// One column `<controller>_f<i>_<what>` per run and follower.
fn per_follower(
    cols: &mut Columns,
    traces: &[Trace],
    what: &str,
    value: impl Fn(&Sample, &Trace, usize) -> f64,
) {
    for t in traces {
        for (f, samples) in t.followers.iter().enumerate() {
            let name = format!("{}_f{}_{what}", t.controller.as_str(), f + 1);
            cols.push(name, samples.iter().map(|x| value(x, t, f)).collect());
        }
    }
}

/// Time and the straight-tract flag of a set of runs (the leader's plan is shared).
fn time_columns(traces: &[Trace]) -> Columns {
    let mut cols = Columns::default();
    cols.push("t", times(&traces[0]));
    cols.push(
        "straight",
        straight_mask(&traces[0])
            .iter()
            .map(|b| f64::from(u8::from(*b)))
            .collect(),
    );
    cols
}

fn fig7(s: &Scenario, traces: &[Trace]) -> Figure {
    let mut cols = time_columns(traces);
    per_follower(&mut cols, traces, "err", |x, _, _| x.rho_err());
    per_follower(&mut cols, traces, "2sigma", |x, _, _| {
        2.0 * x.p[0][0].sqrt()
    });
    let straight = intervals(&straight_mask(&traces[0]), s.tc, 0.0);
    let kind = Kind::Fig7 {
        followers: s.followers(),
        straight,
    };
    of_runs(
        "fig7",
        (1200, 900),
        "Fig. 7: distance estimation error",
        s,
        traces[0].seed,
        kind,
        cols,
    )
}

fn fig8(s: &Scenario, traces: &[Trace]) -> Figure {
    let mut cols = time_columns(traces);
    per_follower(&mut cols, traces, "abs_err", |x, t, f| {
        (x.truth.rho - t.desired[f].0).abs()
    });
    let straight = intervals(&straight_mask(&traces[0]), s.tc, 0.0);
    let kind = Kind::Fig8 {
        followers: s.followers(),
        straight,
    };
    of_runs(
        "fig8",
        (1200, 900),
        "Fig. 8: formation tracking error",
        s,
        traces[0].seed,
        kind,
        cols,
    )
}

fn fig9(s: &Scenario, traces: &[Trace]) -> Figure {
    let mut cols = Columns::default();
    cols.push("t", times(&traces[0]));
    for t in traces {
        cols.push(
            format!("{}_det_j", t.controller.as_str()),
            t.followers[0].iter().map(|x| x.det_j).collect(),
        );
    }
    let switching = traces
        .iter()
        .find(|t| t.controller == ControllerKind::Switching)
        .expect("a switching run");
    let active: Vec<bool> = switching.followers[0]
        .iter()
        .map(|x| x.mode == Mode::Active)
        .collect();
    cols.push(
        "switching_active",
        active.iter().map(|b| f64::from(u8::from(*b))).collect(),
    );
    let kind = Kind::Fig9 {
        threshold: s.switching.threshold,
        active: intervals(&active, s.tc, 0.0),
    };
    of_runs(
        "fig9",
        (1200, 700),
        "Fig. 9: observability index, follower 1",
        s,
        traces[0].seed,
        kind,
        cols,
    )
}

fn fig11(study: &Study) -> Figure {
    let mut cols = Columns::default();
    let delays: Vec<f64> = study
        .rows
        .iter()
        .filter(|r| r.controller == CONTROLLERS[0])
        .filter_map(|r| r.value)
        .collect();
    cols.push("delay", delays);
    for c in CONTROLLERS {
        let rows: Vec<_> = study.rows.iter().filter(|r| r.controller == c).collect();
        for metric in ["track_rho_rms", "est_err_rms"] {
            let stats: Vec<_> = rows.iter().map(|r| r.metric(metric).0).collect();
            cols.push(
                format!("{}_{metric}_mean", c.as_str()),
                stats.iter().map(|x| x.mean).collect(),
            );
            cols.push(
                format!("{}_{metric}_sd", c.as_str()),
                stats.iter().map(|x| x.sd).collect(),
            );
        }
    }
    Figure {
        name: "fig11",
        size: (1200, 900),
        caption: format!(
            "Fig. 11: error against delay, {} runs per point (scenario {}, seeds from {})",
            study.seeds.len(),
            study.scenario,
            study.seeds[0]
        ),
        kind: Kind::Fig11 {
            runs: study.seeds.len(),
        },
        data: cols,
    }
}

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
    let digits = if v.abs() >= 10.0 || v == v.round() {
        0
    } else if (v * 10.0 - (v * 10.0).round()).abs() < 1e-9 {
        1
    } else {
        2
    };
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

fn draw<DB: DrawingBackend>(fig: &Figure, root: &DrawingArea<DB, Shift>) -> Drawn<DB> {
    root.fill(&WHITE)?;
    let root = root.titled(&fig.caption, ("sans-serif", 26))?;
    let c = &fig.data;
    let t = if fig.name == "fig11" {
        c.get("delay")
    } else {
        c.get("t")
    };
    let t_range = span([t]);
    match &fig.kind {
        Kind::Fig4 {
            followers,
            threshold,
            drift,
        } => {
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
        }
        Kind::Fig6 { followers } => {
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
                &root,
                fig,
                "leader, followers' markers and their nominal paths",
                *followers,
                &refs,
            )?;
        }
        Kind::Fig7 {
            followers,
            straight,
        } => {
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
        }
        Kind::Fig8 {
            followers,
            straight,
        } => {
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
        }
        Kind::Fig9 { threshold, active } => {
            let y = span(
                CONTROLLERS
                    .iter()
                    .map(|k| c.get(&format!("{}_det_j", k.as_str()))),
            );
            let title = "det J, follower 1; active law intervals shaded";
            let mut ch = chart(
                &root,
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
            thresholds(&mut ch, *threshold, &t_range, 2, "+-switching threshold")?;
            legend(&mut ch, SeriesLabelPosition::LowerRight)?;
        }
        Kind::Fig11 { runs } => {
            let (top, bottom) = root.split_vertically(root.dim_in_pixel().1 / 2);
            let panels = [
                (
                    &top,
                    "track_rho_rms",
                    "(a) formation tracking error",
                    "RMS of rho - rho_des [m]",
                ),
                (
                    &bottom,
                    "est_err_rms",
                    "(b) distance estimation error",
                    "RMS of rho - rho_hat [m]",
                ),
            ];
            for (area, metric, title, y_label) in panels {
                let hi = CONTROLLERS
                    .iter()
                    .flat_map(|k| {
                        let m = c.get(&format!("{}_{metric}_mean", k.as_str()));
                        let s = c.get(&format!("{}_{metric}_sd", k.as_str()));
                        m.iter().zip(s).map(|(a, b)| a + b).collect::<Vec<_>>()
                    })
                    .fold(0.0f64, f64::max);
                let title = format!("{title}, mean +- sd over {runs} runs");
                let mut ch = chart(
                    area,
                    &title,
                    -0.05..(t_range.end + 0.05),
                    0.0..hi * 1.1,
                    ("delay [Tc]", y_label),
                )?;
                for k in CONTROLLERS {
                    let m = c.get(&format!("{}_{metric}_mean", k.as_str()));
                    let s = c.get(&format!("{}_{metric}_sd", k.as_str()));
                    let style = color(k).stroke_width(2);
                    ch.draw_series(t.iter().zip(m).zip(s).map(|((x, m), s)| {
                        ErrorBar::new_vertical(*x, m - s, *m, m + s, style, 10)
                    }))?;
                    line(&mut ch, t, m, style, Some(k.as_str()))?;
                }
                legend(&mut ch, SeriesLabelPosition::UpperLeft)?;
            }
        }
    }
    root.present()
}

fn render(fig: &Figure, dir: &Path, format: Format) -> Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    if format != Format::Svg {
        let path = dir.join(format!("{}.png", fig.name));
        draw(
            fig,
            &BitMapBackend::new(&path, fig.size).into_drawing_area(),
        )
        .map_err(|e| anyhow!("cannot draw {}: {e}", path.display()))?;
        written.push(path);
    }
    if format != Format::Png {
        let path = dir.join(format!("{}.svg", fig.name));
        draw(fig, &SVGBackend::new(&path, fig.size).into_drawing_area())
            .map_err(|e| anyhow!("cannot draw {}: {e}", path.display()))?;
        written.push(path);
    }
    let path = dir.join(format!("{}.csv", fig.name));
    std::fs::write(&path, fig.data.csv())
        .with_context(|| format!("cannot write {}", path.display()))?;
    written.push(path);
    Ok(written)
}

/// The embedded DejaVu Sans as "sans-serif": no system fonts needed.
pub(crate) fn register_font() -> Result<()> {
    plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular())
        .map_err(|_| anyhow!("the embedded DejaVu Sans font did not load"))
}

pub fn figures(args: FiguresArgs) -> Result<()> {
    let s = Scenario::load(&args.scenario)?;
    register_font()?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let traces: Vec<Trace> = CONTROLLERS.iter().map(|c| run(&s, *c, args.seed)).collect();
    let seeds = crate::seeds(args.seed, args.runs);
    let variants = delay_variants(&s, &default_delays());
    let bar = crate::progress_bar((variants.len() * CONTROLLERS.len() * seeds.len()) as u64);
    bar.set_message("fig. 11 delay study");
    let study = run_study("delay", &variants, &CONTROLLERS, &seeds, &|| bar.inc(1));
    bar.finish_and_clear();
    let figures = [
        fig4(&s, args.seed),
        fig6(&s, &traces),
        fig7(&s, &traces),
        fig8(&s, &traces),
        fig9(&s, &traces),
        fig11(&study),
    ];
    for fig in &figures {
        for path in render(fig, &args.out, args.format)? {
            println!("{}", path.display());
        }
    }
    Ok(())
}
