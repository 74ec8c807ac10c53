//! `formation figures`: the paper's figures 4, 6, 7, 8, 9 and 11 from the same
//! runs and delay study as `simulate` and `study delay`: series as named columns
//! ([`series`]), drawn from them ([`draw`]) and written beside each image as CSV;
//! and the bench's plot of the leader's cost against q ([`plot_scaling`]).

mod draw;
mod series;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow};
use clap::ValueEnum;
use formation_sim::study::{cases, default_delays, delay_variants, run_study};
use formation_sim::{offline::run, scenario::Scenario, trace::Trace};
use plotters::prelude::*;

pub(crate) use draw::chart;
use draw::draw;
use formation_sim::study::Study;
use series::{
    CONTROLLERS, Figure, depth, excitation, fig4, fig6, fig7, fig8, fig9, fig11, safety, vision,
};

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Format {
    Png,
    Svg,
    Both,
}

#[derive(clap::Args)]
pub struct FiguresArgs {
    /// A built-in scenario (paper, paper-text, chain-N, wedge-N) or a TOML file.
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

/// The depth study's figure, as PNG with its columns as CSV, into `dir`.
pub fn depth_figure(study: &Study, dir: &Path) -> Result<Vec<PathBuf>> {
    register_font()?;
    render(&depth(study), dir, Format::Png)
}

/// The vision study's figure, as PNG with its columns as CSV, into `dir`.
pub fn vision_figure(study: &Study, dir: &Path) -> Result<Vec<PathBuf>> {
    register_font()?;
    render(&vision(study), dir, Format::Png)
}

/// The excitation study's Pareto figure, as PNG with its columns as CSV, into `dir`.
pub fn excitation_figure(study: &Study, base: &Scenario, dir: &Path) -> Result<Vec<PathBuf>> {
    register_font()?;
    render(&excitation(study, base), dir, Format::Png)
}

/// The safety study's figure, as PNG with its columns as CSV, into `dir`.
pub fn safety_figure(
    rows: &[formation_sim::safety_study::Row],
    contact: f64,
    dir: &Path,
) -> Result<Vec<PathBuf>> {
    register_font()?;
    render(&safety(rows, contact), dir, Format::Png)
}

pub fn figures(args: FiguresArgs) -> Result<()> {
    let s = formation_sim::registry::load(&args.scenario)?;
    register_font()?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let traces: Vec<Trace> = CONTROLLERS.iter().map(|c| run(&s, *c, args.seed)).collect();
    let seeds = crate::output::seeds(args.seed, args.runs);
    let cases = cases(&delay_variants(&s, &default_delays()), &CONTROLLERS);
    let bar = crate::output::progress_bar((cases.len() * seeds.len()) as u64);
    bar.set_message("fig. 11 delay study");
    let study = run_study("delay", &cases, &seeds, &|| bar.inc(1));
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

/// The leader's tick (us) against q, and the line q times the q = 2 per-follower cost.
pub(crate) fn plot_scaling(
    path: &std::path::Path,
    qs: &[usize],
    per_follower_ns: &[f64],
) -> Result<()> {
    use plotters::prelude::*;
    register_font()?;
    let tick_us: Vec<(f64, f64)> = qs
        .iter()
        .zip(per_follower_ns)
        .map(|(q, ns)| (*q as f64, *q as f64 * ns / 1e3))
        .collect();
    let q_max = *qs.last().unwrap_or(&1) as f64;
    let y_max = tick_us.iter().map(|p| p.1).fold(0.0, f64::max) * 1.15;
    let root = BitMapBackend::new(path, (1200, 800)).into_drawing_area();
    let draw = || -> std::result::Result<(), Box<dyn std::error::Error + '_>> {
        root.fill(&WHITE)?;
        let mut chart = crate::figures::chart(
            &root,
            "leader tick against the number of followers q (one 3-state EKF each)",
            0.0..q_max * 1.05,
            0.0..y_max,
            ("followers q", "leader tick [us]"),
        )?;
        let slope = per_follower_ns[0] / 1e3;
        chart
            .draw_series(LineSeries::new(
                [(0.0, 0.0), (q_max, q_max * slope)],
                BLUE.stroke_width(2),
            ))?
            .label(format!(
                "linear: q x {:.0} ns (the q = 2 cost per follower)",
                per_follower_ns[0]
            ))
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLUE.stroke_width(2)));
        chart
            .draw_series(tick_us.iter().map(|p| Circle::new(*p, 7, RED.filled())))?
            .label("measured (formation bench)")
            .legend(|(x, y)| Circle::new((x + 10, y), 6, RED.filled()));
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.9))
            .border_style(BLACK)
            .label_font(("sans-serif", 18))
            .position(SeriesLabelPosition::UpperLeft)
            .draw()?;
        root.present()?;
        Ok(())
    };
    draw().map_err(|e| anyhow!("cannot draw {}: {e}", path.display()))
}
