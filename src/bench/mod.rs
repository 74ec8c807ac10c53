//! `formation bench`: every figure of BENCHMARKS.md, measured here and now,
//! each with its goal and the ratio to it. Offline figures are medians over
//! repeated runs in this process; Zenoh figures run live fleets on loopback,
//! and are given also as multiples of Zenoh's own one-way latency, measured
//! first with a ping/pong of a camera frame's size on the agents' session config.

use std::time::Instant;

use anyhow::{Context, Result};
use serde::Serialize;

use fleet::{
    fleet_sizes, hop_now, lockstep_figures, memory_figure, realtime_figures, ros2_face,
    zenoh_figures,
};
use offline::{leader_figures, offline_figures, safety_figure};

mod acl;
mod fleet;
mod offline;
mod view;
mod vision;

#[derive(clap::Args)]
pub struct BenchArgs {
    /// Fewer repetitions and shorter fleets: under a minute, for a smoke test.
    #[arg(long)]
    quick: bool,
    /// Print the figures as JSON instead of the table.
    #[arg(long)]
    json: bool,
    /// Also draw the leader's tick time against q (a PNG), with the line of
    /// linear growth through the q = 2 cost.
    #[arg(long, value_name = "FILE.png")]
    plot: Option<std::path::PathBuf>,
    /// Only the figures of this group: offline, safety, leader, zenoh,
    /// lockstep, realtime, ros2, acl, memory, view or vision.
    #[arg(long, value_name = "GROUP", value_parser = clap::builder::PossibleValuesParser::new(GROUPS))]
    only: Option<String>,
}

/// The bench's groups of figures, in the order they run.
const GROUPS: [&str; 11] = [
    "offline", "safety", "leader", "zenoh", "lockstep", "realtime", "ros2", "acl", "memory",
    "view", "vision",
];

/// One measured figure: the median and the spread of its repetitions.
#[derive(Clone, Debug, Serialize)]
pub struct Figure {
    /// A stable name for scripts and BENCHMARKS.md: `<kind>.q<followers>.<what>`
    /// where the fleet size matters.
    pub id: String,
    pub name: String,
    pub unit: &'static str,
    pub median: f64,
    /// Smallest and largest repetition.
    pub min: f64,
    pub max: f64,
    pub runs: usize,
    /// The goal (an upper bound), if the figure has one.
    pub goal: Option<f64>,
    /// The figure over the goal: at most 1 is met.
    pub ratio: Option<f64>,
    /// The figure as a multiple of Zenoh's one-way latency, for runtime figures.
    pub zenoh_hops: Option<f64>,
    /// The one-way latency (us) it is counted in: Zenoh's p50 measured just
    /// before this figure's own runs, so that a slow day for Zenoh shows
    /// as such and not as a slower fleet.
    pub hop_us: Option<f64>,
    /// The figure as a multiple of this bench's offline tick (`offline.tick_ns`),
    /// for figures of time: what the machine's speed today does to them.
    pub offline_ticks: Option<f64>,
}

impl Figure {
    /// The figure of `xs`; a NaN is a repetition that measured nothing and is left out.
    fn of(
        id: impl Into<String>,
        name: impl Into<String>,
        unit: &'static str,
        xs: Vec<f64>,
        goal: Option<f64>,
    ) -> Figure {
        let mut xs: Vec<f64> = xs.into_iter().filter(|x| !x.is_nan()).collect();
        xs.sort_by(f64::total_cmp);
        let median = median(&xs);
        Figure {
            id: id.into(),
            name: name.into(),
            unit,
            median,
            min: xs.first().copied().unwrap_or(f64::NAN),
            max: xs.last().copied().unwrap_or(f64::NAN),
            runs: xs.len(),
            goal,
            ratio: goal.map(|g| median / g),
            zenoh_hops: None,
            hop_us: None,
            offline_ticks: None,
        }
    }

    fn in_hops(mut self, one_way_us: f64, unit_us: f64) -> Figure {
        self.zenoh_hops = Some(self.median * unit_us / one_way_us);
        self.hop_us = Some(one_way_us);
        self
    }

    /// Its median in ns, for a figure of time.
    fn median_ns(&self) -> Option<f64> {
        let per = match self.unit {
            "ns" => 1.0,
            "us" => 1e3,
            "ms" => 1e6,
            _ => return None,
        };
        Some(self.median * per)
    }
}

/// The median of `xs` (sorted or not, NaN left out); NaN if nothing is left.
fn median(xs: &[f64]) -> f64 {
    let mut xs: Vec<f64> = xs.iter().copied().filter(|x| !x.is_nan()).collect();
    xs.sort_by(f64::total_cmp);
    match xs.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => xs[n / 2],
        n => (xs[n / 2 - 1] + xs[n / 2]) / 2.0,
    }
}

/// Wall time of `f` in ms, `reps` times.
fn time_ms(reps: usize, mut f: impl FnMut()) -> Vec<f64> {
    (0..reps)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect()
}

fn percentile(xs: &[f64], q: f64) -> f64 {
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    v.get(((v.len().max(1) - 1) as f64 * q).round() as usize)
        .copied()
        .unwrap_or(f64::NAN)
}

pub fn bench(args: BenchArgs) -> Result<()> {
    let quick = args.quick;
    let progress = |what: &str| {
        if !args.json {
            eprintln!("bench: {what}");
        }
    };
    let want = |group: &str| args.only.as_deref().is_none_or(|o| o == group);
    let mut figures = Vec::new();
    if want("offline") {
        progress("offline runs");
        figures.extend(offline_figures(quick)?);
    }
    if want("safety") {
        progress("safety filter");
        figures.push(safety_figure(quick));
    }
    if want("leader") {
        progress("leader cost against q");
        figures.extend(leader_figures(quick, args.plot.as_deref())?);
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    if want("zenoh") {
        progress("Zenoh ping/pong");
        figures.extend(zenoh_figures(&rt, quick)?);
    }
    for &q in fleet_sizes(quick).iter().filter(|_| want("lockstep")) {
        progress(&format!("lockstep fleet, q = {q}"));
        let hop = hop_now(&rt)?;
        figures.extend(lockstep_figures(&rt, quick, q, hop)?);
    }
    for &q in fleet_sizes(quick).iter().filter(|_| want("realtime")) {
        progress(&format!("realtime fleet, q = {q}"));
        let hop = hop_now(&rt)?;
        figures.extend(realtime_figures(quick, q, hop)?);
    }
    if want("ros2") {
        progress("the ROS 2 face");
        figures.extend(ros2_face(&rt, quick)?);
    }
    if want("acl") {
        progress("the price of least privilege");
        figures.extend(acl::acl_figures(&rt, quick)?);
    }
    if want("memory") {
        progress("peak memory of formation run");
        figures.push(memory_figure(quick)?);
    }
    if want("view") {
        progress("a live watch of a large fleet");
        figures.extend(view::view_figures(quick)?);
    }
    if want("vision") {
        progress("the robots' vision");
        figures.extend(vision::vision_figures(quick)?);
    }
    in_offline_ticks(&mut figures);
    if args.json {
        println!("{}", serde_json::to_string_pretty(&figures)?);
    } else {
        print!("{}", table(&figures, quick));
    }
    Ok(())
}

/// Every figure of time but the offline ones as a multiple of this bench's
/// offline tick.
fn in_offline_ticks(figures: &mut [Figure]) {
    let Some(tick_ns) = figures
        .iter()
        .find(|f| f.id == "offline.tick_ns")
        .map(|f| f.median)
    else {
        return;
    };
    for f in figures.iter_mut().filter(|f| !f.id.starts_with("offline.")) {
        f.offline_ticks = f.median_ns().map(|ns| ns / tick_ns);
    }
}

fn table(figures: &[Figure], quick: bool) -> String {
    let mut t = format!(
        "formation bench{}: median [min, max] over the runs; ratio = median / goal (<= 1 is met); hops = multiples of Zenoh's one-way p50 measured just before the figure's runs (hop, us); ticks = multiples of this bench's offline tick\n",
        if quick { " --quick" } else { "" }
    );
    t += &format!(
        "{:<36} {:<72} {:>24} {:>10} {:>7} {:>7} {:>7} {:>9}\n",
        "id", "figure", "value", "goal", "ratio", "hops", "hop", "ticks"
    );
    let num = |x: f64| {
        if x.is_nan() {
            "none".to_string()
        } else if x.abs() >= 100.0 {
            format!("{x:.0}")
        } else if x.abs() >= 1.0 {
            format!("{x:.2}")
        } else {
            format!("{x:.4}")
        }
    };
    for f in figures {
        let value = if f.runs > 1 {
            format!(
                "{} [{}, {}] {}",
                num(f.median),
                num(f.min),
                num(f.max),
                f.unit
            )
        } else {
            format!("{} {}", num(f.median), f.unit)
        };
        t += &format!(
            "{:<36} {:<72} {:>24} {:>10} {:>7} {:>7} {:>7} {:>9}\n",
            f.id,
            f.name,
            value,
            f.goal.map_or(String::new(), num),
            f.ratio.map_or(String::new(), |r| format!("{r:.2}")),
            f.zenoh_hops.map_or(String::new(), |h| format!("{h:.1}")),
            f.hop_us.map_or(String::new(), |h| format!("{h:.0}")),
            f.offline_ticks.map_or(String::new(), num),
        );
    }
    t
}
