//! The soak's part of the campaign: its random draws of one to three
//! process faults a run, and the invariants each run must keep, whatever was
//! drawn (RELIABILITY.md).

use std::path::PathBuf;

use formation_sim::metrics::GuardCounts;
use formation_wire::msg::RobotId;
use rand::Rng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::Fault;
use super::checks::{Recording, settled, unexplained_stops};
use super::rig::{Extras, WallRun};
use crate::fleet::peak_rss_kb;
use formation_sim::assembly::TickAssembly;

/// Each run's length (s): the paper's whole scenario.
pub const RUN_S: f64 = 40.0;
/// Faults strike between these times (s), while the formation is in motion
/// and leaves time to recover before the end.
pub const STRIKE_S: (f64, f64) = (8.0, 24.0);
/// After the last repair, every follower's estimate must be back inside its
/// 2-sigma bound (for `SETTLED_TICKS` ticks in a row) within this (s).
pub const BACK_IN_2_SIGMA_S: f64 = 5.0;
/// No agent's resident memory may peak above this (MiB)...
pub const AGENT_RSS_MIB: f64 = 256.0;
/// ...and this process's may not grow by more than this over the soak (MiB).
pub const CAMPAIGN_GROWTH_MIB: f64 = 64.0;

/// What every run of the soak has beside its agents: all of it.
pub const EXTRAS: Extras = Extras {
    standby: true,
    relay: true,
    loss: None,
    recorder: true,
    two_routers: true,
};

/// One run of the soak.
#[derive(Debug, Serialize)]
pub struct SoakRun {
    /// Its index in the soak.
    pub run: usize,
    /// The faults drawn, each with the time it struck (s).
    pub faults: Vec<(f64, Fault)>,
    /// Ticks the monitor recorded.
    pub ticks: u64,
    /// Leader terms after the first.
    pub takeovers: usize,
    /// Times a robot's commands changed term, over all robots.
    pub term_changes: u32,
    /// Commands and estimates refused for an old term.
    pub refused_old_term: u64,
    /// Times a robot stopped itself.
    pub robot_stops: usize,
    /// The closest two robots came (m).
    pub min_separation: f64,
    /// Where the two closest robots were closest, as the monitor saw the truth.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub closest: Option<Closest>,
    /// What the robots' safety filters did, where the scenario runs them.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub safety: Option<GuardCounts>,
    /// From the last repair to every estimate back inside 2 sigma (ms).
    pub back_in_2_sigma_ms: Option<f64>,
    /// The largest peak resident memory of the run's agents (MiB).
    pub agent_peak_rss_mib: f64,
    /// This process's peak resident memory after the run (MiB).
    pub campaign_rss_mib: f64,
    /// The invariants that did not hold; empty if all did.
    pub failures: Vec<String>,
    /// Where its logs are.
    pub logs: PathBuf,
}

/// The closest approach of two robots in a run.
#[derive(Debug, Serialize)]
pub struct Closest {
    /// Simulation time (s).
    pub t: f64,
    /// The two robots.
    pub robots: (RobotId, RobotId),
    /// Their distance (m).
    pub distance: f64,
}

impl Closest {
    /// Over every tick the monitor kept with its truth.
    pub fn of(monitor: &TickAssembly) -> Option<Closest> {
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

/// The faults a soak draws from: the campaign's process faults, each follower's kill.
pub fn kinds(followers: usize) -> Vec<Fault> {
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
pub fn draw(rng: &mut ChaCha8Rng, followers: usize) -> Vec<(f64, Fault)> {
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

/// The invariants after one run.
pub fn check(index: usize, faults: Vec<(f64, Fault)>, run: &WallRun) -> SoakRun {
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
        let file = Recording::read(path, killed.filter(|_| i == 0));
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

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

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
