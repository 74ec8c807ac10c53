//! `formation chaos --soak MINUTES`: run after run of the paper's fleet on
//! the wall clock, each under one to three of the campaign's process faults
//! drawn at random (at one instant or at several), with a hot standby, the
//! leader behind a relay and two routers in every run; after each run the
//! fleet's invariants are checked, and the table says which held.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use formation_leader::ControllerKind;
use formation_runtime::fleet::peak_rss_kb;
use formation_sim::GuardCounts;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use tokio::time::Instant;

use formation_runtime::monitor::Monitor;
use formation_wire::msg::RobotId;

use crate::chaos::{Extras, Fault, RecordingFile, settled, unexplained_stops, wall_clock_run};

/// Each run's length (s): the paper's whole scenario.
const RUN_S: f64 = 40.0;
/// Faults strike between these times (s), while the formation is in motion
/// and leaves time to recover before the end.
const STRIKE_S: (f64, f64) = (8.0, 24.0);
/// After the last repair, every follower's estimate must be back inside its
/// 2-sigma bound (for `SETTLED_TICKS` ticks in a row) within this (s).
const BACK_IN_2_SIGMA_S: f64 = 5.0;
/// No agent's resident memory may peak above this (MiB)...
const AGENT_RSS_MIB: f64 = 256.0;
/// ...and this process's may not grow by more than this over the soak (MiB).
const CAMPAIGN_GROWTH_MIB: f64 = 64.0;

/// One run of the soak.
#[derive(Debug, Serialize)]
struct SoakRun {
    run: usize,
    /// The faults drawn, each with the time it struck (s).
    faults: Vec<(f64, Fault)>,
    ticks: u64,
    takeovers: usize,
    term_changes: u32,
    refused_old_term: u64,
    robot_stops: usize,
    min_separation: f64,
    /// Where the two closest robots were closest, as the monitor saw the truth.
    #[serde(skip_serializing_if = "Option::is_none")]
    closest: Option<Closest>,
    /// What the robots' safety filters did, where the scenario runs them.
    #[serde(skip_serializing_if = "Option::is_none")]
    safety: Option<GuardCounts>,
    /// From the last repair to every estimate back inside 2 sigma (ms).
    back_in_2_sigma_ms: Option<f64>,
    /// The largest peak resident memory of the run's agents (MiB).
    agent_peak_rss_mib: f64,
    /// This process's peak resident memory after the run (MiB).
    campaign_rss_mib: f64,
    /// The invariants that did not hold; empty if all did.
    failures: Vec<String>,
    logs: PathBuf,
}

/// The closest approach of two robots in a run.
#[derive(Debug, Serialize)]
struct Closest {
    /// Simulation time (s).
    t: f64,
    robots: (RobotId, RobotId),
    distance: f64,
}

impl Closest {
    /// Over every tick the monitor kept with its truth.
    fn of(monitor: &Monitor) -> Option<Closest> {
        let mut best: Option<Closest> = None;
        for truth in monitor.ticks().filter_map(|(_, _, t)| t) {
            let poses = &truth.poses;
            for (a, p) in poses.iter().enumerate() {
                for (b, q) in poses.iter().enumerate().skip(a + 1) {
                    let distance = (p.x - q.x).hypot(p.y - q.y);
                    if best.as_ref().is_none_or(|c| distance < c.distance) {
                        best = Some(Closest {
                            t: truth.time,
                            robots: (a as RobotId, b as RobotId),
                            distance,
                        });
                    }
                }
            }
        }
        best
    }
}

/// What a soak gave.
#[derive(Debug, Serialize)]
struct Soak {
    minutes: f64,
    seed: u64,
    controller: &'static str,
    runs: Vec<SoakRun>,
    /// Faults drawn, by kind.
    drawn: BTreeMap<String, usize>,
    /// This process's growth in peak memory from the first run to the last (MiB).
    campaign_growth_mib: f64,
    failures: Vec<String>,
}

/// The faults a soak draws from: the campaign's process faults, each follower's kill.
fn kinds(followers: usize) -> Vec<Fault> {
    (1..=followers as u16)
        .map(|robot| Fault::KillFollower { robot })
        .chain([
            Fault::KillLeaderWithStandby,
            Fault::PartitionLeader,
            Fault::PauseSim,
            Fault::RestartRouter,
            Fault::KillRouter { router: 0 },
            Fault::KillRouter { router: 1 },
            Fault::KillRecorder,
        ])
        .collect()
}

/// One to three distinct faults, at most one of them the leader's (its
/// standby covers one loss) and one a router's, all at one instant
/// or each at its own.
fn draw(rng: &mut ChaCha8Rng, followers: usize) -> Vec<(f64, Fault)> {
    let mut pool = kinds(followers);
    pool.shuffle(rng);
    let n = rng.random_range(1..=3);
    let mut chosen: Vec<Fault> = Vec::new();
    for fault in pool {
        let exclusive = [Fault::has_standby, Fault::is_a_routers];
        if chosen.len() < n
            && !exclusive
                .iter()
                .any(|of| of(&fault) && chosen.iter().any(of))
        {
            chosen.push(fault);
        }
    }
    let together = rng.random_bool(0.5);
    let at = rng.random_range(STRIKE_S.0..STRIKE_S.1);
    let mut faults: Vec<(f64, Fault)> = chosen
        .into_iter()
        .map(|f| {
            let t = if together {
                at
            } else {
                rng.random_range(STRIKE_S.0..STRIKE_S.1)
            };
            ((t * 10.0).round() / 10.0, f)
        })
        .collect();
    faults.sort_by(|a, b| a.0.total_cmp(&b.0));
    faults
}

fn name(fault: &Fault) -> String {
    match fault {
        Fault::KillFollower { robot } => format!("follower {robot} killed"),
        Fault::KillLeaderWithStandby => "leader killed".into(),
        Fault::PartitionLeader => "leader cut off".into(),
        Fault::PauseSim => "sim paused".into(),
        Fault::RestartRouter => "router restarted".into(),
        Fault::KillRouter { router } => format!("router {} of 2 killed", router + 1),
        Fault::KillRecorder => "recorder killed".into(),
        other => format!("{other:?}"),
    }
}

/// Runs the soak for `minutes` (the run under way when they are up is finished).
pub fn soak(
    minutes: f64,
    controller: ControllerKind,
    seed: u64,
    logs: &Path,
    out: Option<&Path>,
    json: bool,
) -> Result<()> {
    if !(minutes > 0.0 && minutes.is_finite()) {
        bail!("--soak wants a positive number of minutes, not {minutes}");
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let followers = formation_sim::Scenario::paper().followers();
    let started = Instant::now();
    let until = started + Duration::from_secs_f64(minutes * 60.0);
    let mut runs = Vec::new();
    let mut drawn: BTreeMap<String, usize> = BTreeMap::new();
    while Instant::now() < until {
        let index = runs.len();
        let faults = draw(&mut rng, followers);
        let names: Vec<String> = faults
            .iter()
            .map(|(at, f)| format!("{} at {at} s", name(f)))
            .collect();
        eprintln!(
            "soak run {} ({:.1} of {minutes} min): {}",
            index + 1,
            started.elapsed().as_secs_f64() / 60.0,
            names.join(", ")
        );
        for (_, f) in &faults {
            *drawn.entry(name(f)).or_default() += 1;
        }
        let extras = Extras {
            standby: true,
            relay: true,
            loss: None,
            recorder: true,
            two_routers: true,
        };
        let dir = logs.join(format!("soak{index:03}"));
        let run = runtime
            .block_on(wall_clock_run(
                &faults,
                extras,
                controller,
                seed + index as u64,
                RUN_S,
                dir,
                &format!("soak{index}"),
            ))
            .with_context(|| format!("soak run {}", index + 1))?;
        let r = check(index, faults, &run);
        // A run that held keeps its logs; its recordings (10 MB each) go.
        if r.failures.is_empty() {
            for file in &run.recordings {
                let _ = std::fs::remove_file(file);
            }
        }
        eprintln!(
            "  {}{}",
            if r.failures.is_empty() {
                "invariants held"
            } else {
                "INVARIANTS BROKEN"
            },
            r.failures
                .iter()
                .map(|f| format!("\n  - {f}"))
                .collect::<String>()
        );
        runs.push(r);
    }
    let growth = match (runs.first(), runs.last()) {
        (Some(a), Some(b)) => b.campaign_rss_mib - a.campaign_rss_mib,
        _ => 0.0,
    };
    let mut failures: Vec<String> = runs
        .iter()
        .filter(|r| !r.failures.is_empty())
        .map(|r| format!("run {}: {}", r.run + 1, r.failures.join("; ")))
        .collect();
    if growth > CAMPAIGN_GROWTH_MIB {
        failures.push(format!(
            "this process's memory grew by {growth:.0} MiB over the soak (limit {CAMPAIGN_GROWTH_MIB} MiB)"
        ));
    }
    let soak = Soak {
        minutes,
        seed,
        controller: controller.as_str(),
        runs,
        drawn,
        campaign_growth_mib: growth,
        failures,
    };
    let text = serde_json::to_string_pretty(&soak)?;
    let table = table(&soak);
    if let Some(dir) = out {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        for (file, body) in [("soak.json", &text), ("soak.md", &table)] {
            let path = dir.join(file);
            std::fs::write(&path, body)
                .with_context(|| format!("cannot write {}", path.display()))?;
        }
    }
    if json {
        println!("{text}");
    } else {
        print!("{table}");
    }
    if !soak.failures.is_empty() {
        bail!(
            "{} of {} soak runs broke an invariant",
            soak.runs.iter().filter(|r| !r.failures.is_empty()).count(),
            soak.runs.len()
        );
    }
    Ok(())
}

/// The invariants after one run.
fn check(index: usize, faults: Vec<(f64, Fault)>, run: &crate::chaos::WallRun) -> SoakRun {
    let f = &run.finished;
    let trace = f.trace();
    let metrics = f.metrics(trace);
    let stops = f.stops();
    let takeovers = f.monitor.takeovers().len();
    let term_changes = f.term_changes();
    let robots = run.scenario.followers() as u32 + 1;
    let closest = Closest::of(&f.monitor);
    let mut failures = Vec::new();
    if run.panics > 0 {
        failures.push(format!("{} panics", run.panics));
    }
    failures.extend(f.errors.iter().map(|e| format!("agent failed: {e}")));
    // Two robots' centres closer than twice the scenario's radius collide.
    if let Some(contact) = trace.contact.filter(|c| metrics.min_separation < *c) {
        let near = closest.as_ref().map_or(String::new(), |c| {
            format!(
                ", robots {} and {} at t = {:.2} s",
                c.robots.0, c.robots.1, c.t
            )
        });
        failures.push(format!(
            "two robots came within {:.3} m (collision below {contact} m){near}",
            metrics.min_separation
        ));
    }
    // A robot takes a term once per takeover and never goes back to an older one.
    if term_changes > robots * takeovers as u32 {
        failures.push(format!(
            "the robots' commands changed term {term_changes} times in {takeovers} takeovers"
        ));
    }
    let leader_lost = faults.iter().any(|(_, f)| f.has_standby());
    if leader_lost && takeovers == 0 {
        failures.push("the leader was lost and no standby took over".into());
    }
    failures.extend(unexplained_stops(&stops));
    // Every recording reads back; a killed recorder's up to its last chunk.
    let killed = run
        .timelines
        .iter()
        .zip(&faults)
        .find(|(_, (_, f))| matches!(f, Fault::KillRecorder))
        .and_then(|(t, _)| t.fault.map(|(_, unix)| unix));
    for (i, path) in run.recordings.iter().enumerate() {
        let file = RecordingFile::read(path, killed.filter(|_| i == 0));
        failures.extend(file.problem(i + 1 == run.recordings.len()));
    }
    let last = run
        .timelines
        .iter()
        .filter_map(|t| t.repair.or(t.fault))
        .map(|(at, _)| at)
        .max();
    let back = last.and_then(|at| {
        settled(&f.monitor, at, |e, rho| {
            (e.s_hat.rho - rho).abs() <= 2.0 * e.p[0][0].max(0.0).sqrt()
        })
    });
    match back {
        Some(ms) if ms <= BACK_IN_2_SIGMA_S * 1e3 => {}
        Some(ms) => failures.push(format!(
            "the estimate came back inside 2 sigma {ms:.0} ms after the last repair (limit {BACK_IN_2_SIGMA_S} s)"
        )),
        None => failures.push("the estimate never came back inside 2 sigma".into()),
    }
    let agent_peak = f
        .reports
        .iter()
        .filter_map(|r| r.peak_rss_kb)
        .max()
        .unwrap_or(0) as f64
        / 1024.0;
    if agent_peak > AGENT_RSS_MIB {
        failures.push(format!(
            "an agent's memory peaked at {agent_peak:.0} MiB (limit {AGENT_RSS_MIB} MiB)"
        ));
    }
    SoakRun {
        run: index,
        faults,
        ticks: trace.ticks,
        takeovers,
        term_changes,
        refused_old_term: f.dropped().get("old_term").copied().unwrap_or(0),
        robot_stops: stops.len(),
        min_separation: metrics.min_separation,
        closest,
        safety: metrics.safety,
        back_in_2_sigma_ms: back,
        agent_peak_rss_mib: agent_peak,
        campaign_rss_mib: peak_rss_kb().unwrap_or(0) as f64 / 1024.0,
        failures,
        logs: run.dir.clone(),
    }
}

/// The soak as Markdown: a row a run, then the summary.
fn table(soak: &Soak) -> String {
    let mut t = String::from(
        "| run | faults (time struck) | ticks | takeovers | term changes | refused, old term | \
         robot stops | min separation [m] (robots, t [s]) | filter changed, held [robot-ticks] | back in 2σ [ms] | \
         agents' peak RSS [MiB] | invariants |\n\
         |---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in &soak.runs {
        let faults: Vec<String> = r
            .faults
            .iter()
            .map(|(at, f)| format!("{} ({at} s)", name(f)))
            .collect();
        t += &format!(
            "| {} | {} | {} | {} | {} | {} | {} | {:.3}{} | {} | {} | {:.0} | {} |\n",
            r.run + 1,
            faults.join(", "),
            r.ticks,
            r.takeovers,
            r.term_changes,
            r.refused_old_term,
            r.robot_stops,
            r.min_separation,
            r.closest.as_ref().map_or(String::new(), |c| format!(
                " ({}–{}, {:.2})",
                c.robots.0, c.robots.1, c.t
            )),
            r.safety.map_or("off".to_string(), |g| format!(
                "{}, {}",
                g.interventions(),
                g.held
            )),
            r.back_in_2_sigma_ms
                .map_or("–".to_string(), |ms| format!("{ms:.0}")),
            r.agent_peak_rss_mib,
            if r.failures.is_empty() {
                "held".to_string()
            } else {
                format!("BROKEN: {}", r.failures.join("; "))
            }
        );
    }
    let held = soak.runs.iter().filter(|r| r.failures.is_empty()).count();
    let faults: usize = soak.drawn.values().sum();
    t += &format!(
        "\n{} runs in {} min (seed {}, {}): {faults} faults drawn ({}); invariants held in {held} of {} runs; \
         this process's peak memory grew {:.1} MiB.\n",
        soak.runs.len(),
        soak.minutes,
        soak.seed,
        soak.controller,
        soak.drawn
            .iter()
            .map(|(k, n)| format!("{k} {n}"))
            .collect::<Vec<_>>()
            .join(", "),
        soak.runs.len(),
        soak.campaign_growth_mib,
    );
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_are_repeatable_and_lose_the_leader_and_a_router_at_most_once() {
        let mut a = ChaCha8Rng::seed_from_u64(7);
        let mut b = ChaCha8Rng::seed_from_u64(7);
        let mut sizes = [0usize; 4];
        for _ in 0..200 {
            let d = draw(&mut a, 2);
            assert_eq!(format!("{d:?}"), format!("{:?}", draw(&mut b, 2)));
            sizes[d.len()] += 1;
            let leader = d.iter().filter(|(_, f)| f.has_standby()).count();
            let router = d.iter().filter(|(_, f)| f.is_a_routers()).count();
            assert!(leader <= 1 && router <= 1, "{d:?}");
            assert!(d.iter().all(|(t, _)| (STRIKE_S.0..=STRIKE_S.1).contains(t)));
            assert!(d.windows(2).all(|w| w[0].0 <= w[1].0), "in time order");
        }
        assert_eq!(sizes[0], 0);
        assert!(sizes[1..].iter().all(|&n| n > 20), "{sizes:?}");
    }
}
