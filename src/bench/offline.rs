//! The bench's offline figures: the paper's run and a batch of seeds, the
//! safety filter's cost, and the leader's tick against the number of followers.

use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use formation_leader::pairs::ControllerKind;
use formation_sim::{
    offline::OfflineBus, offline::run_metrics, report::run_batch, scenario::Scenario,
};

use super::{Figure, time_ms};

/// The leader's cost per follower and tick (ns) with q followers, over `ticks` ticks.
pub(super) fn leader_cost_ns(q: usize, ticks: u64) -> f64 {
    let mut s = Scenario::paper().with_generated_followers(q);
    // Every timed tick inside the run (past its end a step does nothing), the
    // schedule's last segment held.
    s.duration = s.duration.max((ticks + 1) as f64 * s.tc);
    let mut lockstep = OfflineBus::new(&s, ControllerKind::Switching, 1);
    let mut spent = Duration::ZERO;
    for _ in 0..ticks {
        lockstep.step_wrapping_leader(
            |_| {},
            |leader_step| {
                let t = Instant::now();
                leader_step();
                spent += t.elapsed();
            },
        );
    }
    spent.as_secs_f64() * 1e9 / (ticks as f64 * q as f64)
}

/// The mean cost of filtering one command among 8 neighbours (ns), over
/// `n` commands: the filter of a `wedge-100` robot, neighbours in a ring
/// just outside its safety distance, the command turning through them.
pub(super) fn safety_filter_ns(n: u32) -> f64 {
    use formation_robot::safety::{Neighbour, filter};
    let mut wedge = formation_sim::formations::wedge(100);
    wedge.safety.enabled = true;
    let cfg = wedge
        .safety(1)
        .expect("a wedge's robots have a size and a sensor");
    let ring: Vec<Neighbour> = (0..8)
        .map(|k| {
            let b = f64::from(k) * std::f64::consts::TAU / 8.0 + 0.1;
            Neighbour::seen(cfg.safety_distance + 0.02 + 0.01 * f64::from(k), b, b)
        })
        .collect();
    let t = Instant::now();
    for i in 0..n {
        let w = f64::from(i % 100) / 10.0 - 5.0;
        let nominal = formation_wire::geometry::Twist::new(1.0, w);
        std::hint::black_box(filter(&cfg, std::hint::black_box(nominal), &ring));
    }
    t.elapsed().as_secs_f64() * 1e9 / f64::from(n)
}

/// One paper run and a batch of 30 seeds, offline.
pub(super) fn offline_figures(quick: bool) -> Result<Vec<Figure>> {
    let paper = Scenario::paper();
    let mut figures = Vec::new();
    let reps = if quick { 10 } else { 100 };
    // What `simulate` does without --out: the metrics, no per-tick series.
    let single = time_ms(reps, || {
        std::hint::black_box(run_metrics(&paper, ControllerKind::Switching, 7));
    });
    let ticks = paper.ticks() as f64;
    figures.push(Figure::of(
        "offline.run_ms",
        "offline: one 40 s run (switching)",
        "ms",
        single.clone(),
        Some(0.8),
    ));
    figures.push(Figure::of(
        "offline.tick_ns",
        "offline: one tick (sim + 3 robots + leader, 2 followers)",
        "ns",
        single.iter().map(|ms| ms * 1e6 / ticks).collect(),
        Some(250.0),
    ));
    let seeds: Vec<u64> = (1..=30).collect();
    let controllers = [ControllerKind::Standard, ControllerKind::Switching];
    let batch_reps = if quick { 2 } else { 10 };
    let batch = || {
        time_ms(batch_reps, || {
            std::hint::black_box(run_batch(
                &paper,
                &controllers,
                &seeds,
                &Default::default(),
                None,
                &|| {},
            ));
        })
    };
    let on_all_cores = batch();
    let one_thread = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .context("a one-thread pool for the batch")?
        .install(batch);
    let cores = rayon::current_num_threads();
    let scaling: Vec<f64> = one_thread
        .iter()
        .zip(&on_all_cores)
        .map(|(one, all)| one / all)
        .collect();
    figures.push(Figure::of(
        "offline.runs30_ms",
        format!("offline: simulate --runs 30 (60 runs, 2 controllers, rayon, {cores} threads)"),
        "ms",
        on_all_cores,
        Some(30.0),
    ));
    figures.push(Figure::of(
        "offline.runs30_1thread_ms",
        "offline: simulate --runs 30 on one thread",
        "ms",
        one_thread,
        None,
    ));
    figures.push(Figure::of(
        "offline.runs30_speedup",
        format!("offline: simulate --runs 30, one thread over {cores} (ideal {cores})"),
        "x",
        scaling,
        None,
    ));

    Ok(figures)
}

/// The safety filter of one command.
pub(super) fn safety_figure(quick: bool) -> Figure {
    Figure::of(
        "safety.filter_ns",
        "robot: safety filter of one command, 8 neighbours",
        "ns",
        (0..if quick { 3 } else { 10 })
            .map(|_| safety_filter_ns(200_000))
            .collect(),
        Some(1000.0),
    )
}

/// The leader's tick against q, per follower, and how far from linear.
pub(super) fn leader_figures(quick: bool, plot: Option<&std::path::Path>) -> Result<Vec<Figure>> {
    let mut figures = Vec::new();
    let qs: &[usize] = &[2, 10, 100, 1000];
    let mut per_follower = Vec::new();
    for &q in qs {
        let ticks = (if quick { 20_000 } else { 200_000 } / q).max(20) as u64;
        let costs: Vec<f64> = (0..if quick { 1 } else { 3 })
            .map(|_| leader_cost_ns(q, ticks))
            .collect();
        let f = Figure::of(
            if q == 1000 {
                "leader.per_child_ns".to_string()
            } else {
                format!("leader.q{q}.per_child_ns")
            },
            format!("leader: cost per follower and tick, q = {q}"),
            "ns",
            costs,
            None,
        );
        per_follower.push(f.median);
        figures.push(f);
    }
    if let Some(path) = plot {
        crate::figures::plot_scaling(path, qs, &per_follower)?;
    }
    figures.push(Figure::of(
        "leader.linearity",
        "leader: per-follower cost at q = 1000 over q = 2 (1 = linear)",
        "x",
        vec![per_follower[3] / per_follower[0]],
        Some(1.5),
    ));

    Ok(figures)
}
