//! What a fleet gave once it ended: every agent's report and the monitor's
//! trace ([`Finished`]), the runtime's figures of a run ([`RuntimeFigures`]),
//! and this process's peak memory.

use formation_vision::detect::Missed;
use std::collections::BTreeMap;
use std::path::PathBuf;

use formation_leader::pairs::ControllerKind;
use formation_sim::{metrics::RunMetrics, scenario::Scenario, trace::Trace};
use formation_wire::keys::Role;
use formation_wire::latency::Latencies;
use formation_wire::protocol::{DropReason, StopEvent};
use serde::Serialize;

use super::agent::AgentReport;
use formation_sim::assembly::TickAssembly;

/// A fleet that has ended: what each agent reported and what the monitor saw.
pub struct Finished {
    /// The scenario as the agents ran it.
    pub scenario: Scenario,
    /// The leader's law.
    pub controller: ControllerKind,
    /// The sim's seed.
    pub seed: u64,
    /// The agents that ended well, leader first, sim last.
    pub reports: Vec<AgentReport>,
    /// Every failure, when the plan did not fail fast.
    pub errors: Vec<String>,
    /// What the monitor saw.
    pub monitor: TickAssembly,
    /// The child processes' logs.
    pub logs: Vec<PathBuf>,
    /// From the start to the end of the monitor (s).
    pub wall_s: f64,
}

impl Finished {
    /// The sim's report, if it ended well.
    pub fn sim(&self) -> Option<&AgentReport> {
        self.reports
            .iter()
            .find(|r| r.role.parse::<Role>().is_ok_and(|role| role.has_sim()))
    }

    /// The ticks the monitor saw, as the offline simulator records them.
    pub fn trace(&self) -> &Trace {
        self.monitor.trace()
    }

    /// Every agent's drops, by reason.
    pub fn dropped(&self) -> BTreeMap<String, u64> {
        self.summed(|r| &r.dropped)
    }

    /// One count of every report's, summed key by key.
    fn summed(
        &self,
        counts: impl Fn(&AgentReport) -> &BTreeMap<String, u64>,
    ) -> BTreeMap<String, u64> {
        let mut sum = BTreeMap::new();
        for r in &self.reports {
            for (k, n) in counts(r) {
                *sum.entry(k.clone()).or_insert(0) += n;
            }
        }
        sum
    }

    /// Samples published by the agents that ended well, by key relative to the fleet.
    pub fn sent(&self) -> BTreeMap<String, u64> {
        self.summed(|r| &r.sent)
    }

    /// Times the robots' commands changed term, summed over the robots: one
    /// per robot per takeover, if no replaced leader ever commands again.
    pub fn term_changes(&self) -> u32 {
        self.reports.iter().map(|r| r.term_changes).sum()
    }

    /// Times the leaders held a follower for gone, over all leaders.
    pub fn followers_lost(&self) -> u32 {
        self.reports.iter().map(|r| r.followers_lost).sum()
    }

    /// The longest wall time any robot went between two commands it took (ms).
    pub fn command_gap_ms(&self) -> f64 {
        self.reports
            .iter()
            .map(|r| r.longest_gap_ms)
            .fold(0.0, f64::max)
    }

    /// Every time a robot stopped for want of commands.
    pub fn stops(&self) -> Vec<StopEvent> {
        self.reports
            .iter()
            .flat_map(|r| r.stops.iter().copied())
            .collect()
    }

    /// The metrics of docs/method.md of `trace` (this run's [`Finished::trace`], built
    /// once by the caller), with the runtime's counters.
    pub fn metrics(&self, trace: &Trace) -> RunMetrics {
        let mut m = trace.metrics();
        m.deadline_misses = self.sim().map_or(0, |s| s.deadline_misses);
        m.messages_dropped = real_drops(&self.dropped());
        // Only the robots of a rendered run report what they missed.
        for (name, n) in self.reports.iter().flat_map(|r| &r.missed) {
            if let Some(reason) = Missed::named(name) {
                m.missed.get_or_insert_default().add_n(reason, *n);
            }
        }
        m
    }

    /// The runtime's own figures.
    pub fn figures(&self) -> RuntimeFigures {
        let sim = self.sim().cloned().unwrap_or_default();
        RuntimeFigures {
            controller: self.controller.as_str().to_string(),
            ticks: sim.ticks,
            deadline_misses: sim.deadline_misses,
            dropped: self.dropped(),
            latency_us: Percentiles::of(&sim.latency_us),
            command_latency_us: Percentiles::of(&self.reports.iter().fold(
                Latencies::default(),
                |mut all, r| {
                    all.merge(&r.command_latency_us);
                    all
                },
            )),
            wall_s: self.wall_s,
            loop_s: sim.loop_s,
            peak_rss_kb: peak_rss_kb(),
            ticks_seen_by_monitor: self.monitor.ticks_seen(),
            stalls: sim.stalls,
            silenced: sim.silenced,
            stops: self.stops(),
            takeovers: self.monitor.takeovers().len(),
            command_gap_ms: self.command_gap_ms(),
            refused_old_term: self
                .dropped()
                .get(DropReason::OldTerm.as_str())
                .copied()
                .unwrap_or(0),
            late_ticks: self.reports.iter().map(|r| r.late_ticks).sum(),
            sched: crate::sched::current(),
            unread: self.summed(|r| &r.unread),
        }
    }
}

/// Above this share of robot-ticks without a wheel report in time, a
/// realtime fleet has not kept its period, and the user is told once.
pub const OVERLOADED_SHARE: f64 = 0.01;

impl RuntimeFigures {
    /// Lockstep only: a warning when a wait ran out, since the run then is
    /// no longer its seed's offline run; `None` if none did.
    pub fn lockstep_drift(&self, deadline_ms: u64) -> Option<String> {
        (self.deadline_misses > 0 || self.late_ticks > 0).then(|| {
            format!(
                "warning: {} wheel reports missed the sim's deadline and the leader ran {} ticks \
                 without every view (--deadline-ms {deadline_ms}): this lockstep run is no longer \
                 its seed's offline run (formation simulate). On a busy host, give a longer --deadline-ms.",
                self.deadline_misses, self.late_ticks
            )
        })
    }

    /// Realtime only: one paragraph saying that the fleet did not keep its
    /// period, by how much, and what to change; `None` if it kept it.
    pub fn overload(&self, robots: usize, tc: f64, one_session: bool) -> Option<String> {
        let robot_ticks = self.ticks * robots as u64;
        if robot_ticks == 0 {
            return None;
        }
        let share = self.deadline_misses as f64 / robot_ticks as f64;
        if share <= OVERLOADED_SHARE {
            return None;
        }
        let per_tick_ms = self.loop_s * 1e3 / self.ticks as f64;
        let mut advice = Vec::new();
        if !one_session {
            advice.push("on one host, put every node on one session (--one-session)".to_string());
        }
        advice.push("run fewer followers, or spread the agents over several hosts".to_string());
        advice.push(format!(
            "or run at a longer period than Tc = {:.0} ms (--tc)",
            tc * 1e3
        ));
        Some(format!(
            "warning: the fleet did not keep its period: {:.0}% of {robot_ticks} robot-ticks had no wheel report within Tc = {:.0} ms, \
             {} robot stops for want of commands; the sim's ticks took {per_tick_ms:.1} ms on average. To keep up: {}.",
            share * 100.0,
            tc * 1e3,
            self.stops.len(),
            advice.join(", "),
        ))
    }
}

/// The drops that count as lost messages: samples the impairment took on
/// purpose are reported, not counted.
pub fn real_drops(dropped: &BTreeMap<String, u64>) -> u64 {
    dropped
        .iter()
        .filter(|(reason, _)| !DropReason::label_is_injected(reason))
        .map(|(_, n)| n)
        .sum()
}

/// VmHWM of /proc/self/status: the peak resident set (Linux only).
pub fn peak_rss_kb() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// The runtime's own figures for one controller.
#[derive(Clone, Debug, Serialize)]
pub struct RuntimeFigures {
    /// The law.
    pub controller: String,
    /// Ticks the sim ran.
    pub ticks: u64,
    /// See [`formation_sim::node::SimStats::deadline_misses`].
    pub deadline_misses: u64,
    /// Every agent's refused samples, by reason.
    pub dropped: BTreeMap<String, u64>,
    /// From a tick's camera frames to its wheel reports, at the sim.
    pub latency_us: Percentiles,
    /// At the robots: from a camera frame's arrival to the command of its tick.
    pub command_latency_us: Percentiles,
    /// From the start to the end of the monitor (s).
    pub wall_s: f64,
    /// The sim's tick loop alone, without start-up (s).
    pub loop_s: f64,
    /// Peak resident memory of this process so far (kB), from /proc/self/status.
    pub peak_rss_kb: Option<u64>,
    /// Ticks the monitor saw: (truths, estimates).
    pub ticks_seen_by_monitor: (usize, usize),
    /// Realtime: times the sim found itself paused or starved and went on from there.
    pub stalls: u64,
    /// Lockstep: times a robot with a token fell silent and was treated as gone.
    pub silenced: u64,
    /// Every time a robot stopped itself for want of commands.
    pub stops: Vec<StopEvent>,
    /// Times a standby leader took over (the monitor saw a leader's term rise).
    pub takeovers: usize,
    /// The longest wall time a robot went between two commands it took (ms).
    pub command_gap_ms: f64,
    /// Commands and estimates refused for an old term.
    pub refused_old_term: u64,
    /// Lockstep: ticks the leader nodes ran at their deadline without every view.
    pub late_ticks: u32,
    /// The scheduling class of this process's threads ([`crate::sched::current`]):
    /// the agents' when they are its tasks.
    pub sched: &'static str,
    /// Samples the agents did not put as no other session read the key then,
    /// by key relative to the fleet (`runtime::driver`'s publishers).
    pub unread: BTreeMap<String, u64>,
}

/// Percentiles of a latency sample (us).
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct Percentiles {
    /// The median.
    pub p50: u64,
    /// The 99th percentile.
    pub p99: u64,
    /// The largest.
    pub max: u64,
    /// How many there were.
    pub count: usize,
}

impl Percentiles {
    /// The percentiles of `l` (all zero when empty), within 1%.
    pub fn of(l: &Latencies) -> Percentiles {
        Percentiles {
            p50: l.quantile(0.5),
            p99: l.quantile(0.99),
            max: l.max(),
            count: l.count() as usize,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn figures(ticks: u64, misses: u64, loop_s: f64) -> RuntimeFigures {
        RuntimeFigures {
            controller: "switching".into(),
            ticks,
            deadline_misses: misses,
            dropped: BTreeMap::new(),
            latency_us: Percentiles::default(),
            command_latency_us: Percentiles::default(),
            wall_s: loop_s,
            loop_s,
            peak_rss_kb: None,
            ticks_seen_by_monitor: (0, 0),
            stalls: 0,
            silenced: 0,
            stops: Vec::new(),
            takeovers: 0,
            command_gap_ms: 0.0,
            refused_old_term: 0,
            late_ticks: 0,
            sched: "ordinary",
            unread: BTreeMap::new(),
        }
    }

    #[test]
    fn a_lockstep_run_that_waited_out_a_deadline_is_told_it_left_its_offline_run() {
        assert_eq!(figures(100, 0, 1.0).lockstep_drift(5000), None);
        let mut late = figures(100, 0, 1.0);
        late.late_ticks = 2;
        let told = late.lockstep_drift(5000).expect("a warning");
        assert!(
            told.contains("ran 2 ticks") && told.contains("--deadline-ms 5000"),
            "{told}"
        );
        assert!(figures(100, 3, 1.0).lockstep_drift(5000).is_some());
    }

    #[test]
    fn an_overloaded_fleet_is_told_once_by_how_much_and_what_to_change() {
        // 300 ticks of 101 robots at Tc = 10 ms, 2/3 of the reports late, 30 ms a tick.
        let f = figures(300, 20_200, 9.0);
        let text = f.overload(101, 0.01, false).expect("overloaded");
        assert!(text.contains("67% of 30300 robot-ticks"), "{text}");
        assert!(text.contains("Tc = 10 ms"), "{text}");
        assert!(text.contains("took 30.0 ms"), "{text}");
        assert!(text.contains("--one-session"), "{text}");
        assert!(text.contains("(--tc)"), "{text}");
        assert_eq!(text.lines().count(), 1);
        // Already on one session: that advice is not given again.
        assert!(
            !f.overload(101, 0.01, true)
                .unwrap()
                .contains("--one-session")
        );
        // A fleet that kept its period, or barely missed, hears nothing.
        assert_eq!(figures(1000, 30, 10.0).overload(3, 0.01, false), None);
        assert_eq!(figures(0, 0, 0.0).overload(3, 0.01, false), None);
    }
}
