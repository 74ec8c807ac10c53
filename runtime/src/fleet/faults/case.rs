//! One case of the campaign: its fault, the run it needs (lockstep with
//! in-process agents for a network fault, a [`WallClockRun`] for the others),
//! what came of it ([`Outcome`]) and the verdict.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Result;
use formation_leader::pairs::ControllerKind;
use formation_sim::{metrics::GuardCounts, metrics::RunMetrics, scenario::Scenario};
use formation_viz::playback::{Account, count_by_key};
use formation_wire::impair::Impairment;
use formation_wire::keys::Selector;
use formation_wire::protocol::StopEvent;
use serde::Serialize;

use super::checks::{Recording, detection, recovery, unexplained_stops};
use super::host::{Stall, in_a_host_stall};
use super::rig::{Extras, WallClockRun};
use super::{
    FAULT_AT_S, Fault, PARTITION, SECOND_FAULT_AFTER, SECOND_FAULT_FIRST_AT_S, SETTLED_TICKS,
    STOP_SLACK_MS, TOLERANCE_M,
};
use crate::ClockMode;
use crate::fleet::FleetRun;
use crate::impair::NetRules;

/// A case of the campaign: a fault under a name.
#[derive(Clone, Debug)]
pub struct Case {
    /// Its name in the table.
    pub name: String,
    /// Its fault.
    pub fault: Fault,
}

/// What one case gave.
#[derive(Clone, Debug, Serialize)]
pub struct Outcome {
    /// The case's name.
    pub case: String,
    /// Its fault.
    pub fault: Fault,
    /// `lockstep` or `realtime`.
    pub clock: &'static str,
    /// Panics anywhere: in this process (lockstep) or in a child's log.
    pub panics: u64,
    /// Agents that failed (not those killed on purpose).
    pub errors: Vec<String>,
    /// Follower mean of the RMS of the estimate's error of rho (m).
    pub est_err_rms: f64,
    /// Follower mean of the RMS of the tracking error of rho (m).
    pub track_rho_rms: f64,
    /// Follower mean of the share of straight ticks with det J above the threshold.
    pub detj_above_straight: f64,
    /// Follower mean of the share of ticks with a saturated command.
    pub saturated: f64,
    /// The smallest distance between the centres of any two robots (m).
    pub min_separation: f64,
    /// Where the scenario gives robots a radius.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub collisions: Option<u64>,
    /// What the robots' safety filters did, where the scenario runs them.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub safety: Option<GuardCounts>,
    /// Lockstep ticks on which a robot's answer did not come in time.
    pub deadline_misses: u64,
    /// Messages dropped, all reasons.
    pub messages_dropped: u64,
    /// Every agent's drops by reason, those injected on purpose included.
    pub dropped_by_reason: BTreeMap<String, u64>,
    /// Ticks the monitor recorded.
    pub ticks: usize,
    /// Every time a robot stopped itself.
    pub stops: Vec<StopEvent>,
    /// The host's stalls during the case ([`super::host::HostStalls`]).
    pub host_stalls: Vec<Stall>,
    /// The robot stops that came in a host stall.
    pub stops_in_host_stalls: usize,
    /// From the fault to the fleet noticing it (ms): the leader dropping the
    /// killed follower, or the last robot stopping.
    pub detection_ms: Option<f64>,
    /// From the repair (restart, SIGCONT) to every follower being back in formation (ms).
    pub recovery_ms: Option<f64>,
    /// Times the leader held a follower for gone (and restarted its filter
    /// when it came back).
    pub followers_lost: u32,
    /// Leader terms the monitor saw begin after the first: takeovers.
    pub takeovers: usize,
    /// From the fault to the monitor's first estimate of the new term (ms).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub takeover_ms: Option<f64>,
    /// The longest wall time a robot went between two commands it took (ms).
    pub command_gap_ms: f64,
    /// Commands (at the robots) and estimates (at the leaders) refused for an old term.
    pub refused_old_term: u64,
    /// Times a robot's commands changed term, over all robots.
    pub term_changes: u32,
    /// The recorders' files, where the case records.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub recordings: Vec<Recording>,
    /// What the recordings together hold of what the agents published.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub recorded: Option<Account>,
    /// Why the case failed; empty if it passed.
    pub failures: Vec<String>,
    /// Where the agents' logs are, for a case on the wall clock.
    pub logs: Option<PathBuf>,
}

impl Outcome {
    fn new(case: &Case, metrics: &RunMetrics, ticks: usize) -> Outcome {
        let mean = |get: fn(&formation_sim::metrics::FollowerMetrics) -> f64| {
            metrics.followers.iter().map(get).sum::<f64>() / metrics.followers.len() as f64
        };
        Outcome {
            case: case.name.clone(),
            fault: case.fault,
            clock: match case.fault.clock() {
                ClockMode::Lockstep => "lockstep",
                ClockMode::Realtime => "realtime",
            },
            panics: 0,
            errors: Vec::new(),
            est_err_rms: mean(|f| f.est_err_rms.all),
            track_rho_rms: mean(|f| f.track_rho_rms.all),
            detj_above_straight: mean(|f| f.detj_above.straight),
            saturated: mean(|f| f.saturated.all),
            min_separation: metrics.min_separation,
            collisions: metrics.collisions,
            safety: metrics.safety,
            deadline_misses: metrics.deadline_misses,
            messages_dropped: metrics.messages_dropped,
            dropped_by_reason: BTreeMap::new(),
            ticks,
            stops: Vec::new(),
            host_stalls: Vec::new(),
            stops_in_host_stalls: 0,
            detection_ms: None,
            recovery_ms: None,
            followers_lost: 0,
            takeovers: 0,
            takeover_ms: None,
            command_gap_ms: 0.0,
            refused_old_term: 0,
            term_changes: 0,
            recordings: Vec::new(),
            recorded: None,
            failures: Vec::new(),
            logs: None,
        }
    }

    /// The verdict: nothing panicked or failed, no robot stopped without
    /// reason, and where the fault demands it the robots stopped in time and
    /// the formation came back.
    pub fn judge(&mut self) {
        let s = Scenario::paper();
        let timeout_ms = s.robot.timeout_ticks as f64 * s.tc * 1e3;
        let mut fail = |why: String| self.failures.push(why);
        if self.panics > 0 {
            fail(format!("{} panics", self.panics));
        }
        for e in &self.errors {
            fail(format!("agent failed: {e}"));
        }
        unexplained_stops(&self.stops)
            .into_iter()
            .for_each(&mut fail);
        if self.fault.robots_must_stop() {
            match self.detection_ms {
                None => fail("not every robot stopped".into()),
                Some(ms) if ms > timeout_ms + STOP_SLACK_MS => fail(format!(
                    "the last robot stopped {ms:.0} ms after the fault (limit {:.0} ms)",
                    timeout_ms + STOP_SLACK_MS
                )),
                Some(_) => {}
            }
        }
        if matches!(self.fault, Fault::KillFollower { .. }) && self.detection_ms.is_none() {
            fail("the leader never noticed the killed follower".into());
        }
        if self.fault.has_standby() {
            let (robots, takeovers) = (s.followers() as u32 + 1, self.fault.takeovers());
            if self.takeovers != takeovers as usize {
                fail(format!("{} takeovers, not {takeovers}", self.takeovers));
            }
            // Each robot went over to each new term once and never back.
            if self.term_changes != robots * takeovers {
                fail(format!(
                    "the robots' commands changed term {} times, not {takeovers} per robot ({robots} robots)",
                    self.term_changes
                ));
            }
        }
        if matches!(self.fault, Fault::KillRecorder) {
            match &self.recordings[..] {
                [killed, restarted] => {
                    if killed.lost_before_kill_s.is_none() {
                        fail("the killed recorder's file reads as whole".into());
                    }
                    killed
                        .problem(false)
                        .into_iter()
                        .chain(restarted.problem(true))
                        .for_each(&mut fail);
                }
                other => fail(format!("{} recordings, not two", other.len())),
            }
        }
        if matches!(self.fault, Fault::KillRouter { .. }) && self.followers_lost > 0 {
            fail(format!(
                "the leader held a follower for gone {} times: a failover is no leave",
                self.followers_lost
            ));
        }
        // A stop in a stall of the whole host says nothing of the fault.
        let own = self.stops.len() - self.stops_in_host_stalls;
        if self.fault.robots_must_go_on() && own > 0 {
            fail(format!("{own} robot stops: the fleet stalled"));
        }
        let repaired = matches!(
            self.fault,
            Fault::KillFollower { .. }
                | Fault::PauseSim
                | Fault::RestartRouter
                | Fault::KillLeaderWithStandby
                | Fault::PartitionLeader
                | Fault::KillRouter { .. }
        );
        if repaired && self.recovery_ms.is_none() {
            fail(format!(
                "the formation did not recover ({} ticks within {TOLERANCE_M} m)",
                SETTLED_TICKS
            ));
        }
    }
}

async fn network_case(case: &Case, on: &CaseRun<'_>) -> Result<Outcome> {
    let CaseRun {
        controller,
        seed,
        index,
        ..
    } = *on;
    let Fault::Network {
        loss,
        delay,
        jitter,
        duplicate,
    } = case.fault
    else {
        unreachable!("a network case")
    };
    let s = Scenario::paper();
    let imp = Impairment {
        delay: delay * s.tc,
        jitter: jitter * s.tc,
        loss,
        duplicate,
    };
    let mut rules = NetRules::none();
    rules.seed = seed;
    if !imp.is_none() {
        // Lockstep impairs the two links of the delay study: commands and views.
        rules.push(&Selector::Commands.relative(), imp)?;
        rules.push(&Selector::Views.relative(), imp)?;
    }
    let run = FleetRun {
        seed,
        rules,
        ..FleetRun::default()
    };
    Ok(match run.run(controller, &format!("chaos{index}")).await {
        Ok(finished) => {
            let trace = finished.trace();
            let mut o = Outcome::new(case, &finished.metrics(trace), trace.ticks as usize);
            o.stops = finished.stops();
            o.dropped_by_reason = finished.dropped();
            o
        }
        Err(e) => {
            let mut o = Outcome::new(
                case,
                &formation_sim::trace::Trace::new(&s, controller, seed).metrics(),
                0,
            );
            o.errors.push(format!("{e:#}"));
            o
        }
    })
}

async fn process_case(case: &Case, on: &CaseRun<'_>) -> Result<Outcome> {
    let CaseRun {
        exe,
        controller,
        seed,
        duration,
        logs,
        index,
    } = *on;
    let schedule = match case.fault {
        Fault::Realtime | Fault::RealtimeLoss { .. } => Vec::new(),
        // Both within a quick run's 20 s.
        Fault::PartitionThenKillNewLeader => vec![
            (SECOND_FAULT_FIRST_AT_S, case.fault),
            (
                SECOND_FAULT_FIRST_AT_S + (PARTITION + SECOND_FAULT_AFTER).as_secs_f64(),
                Fault::KillNewLeader,
            ),
        ],
        fault => vec![(FAULT_AT_S, fault)],
    };
    let extras = Extras {
        standby: case.fault.has_standby(),
        relay: matches!(
            case.fault,
            Fault::PartitionLeader | Fault::PartitionThenKillNewLeader
        ),
        recorder: matches!(case.fault, Fault::KillRecorder),
        two_routers: matches!(case.fault, Fault::KillRouter { .. }),
        loss: match case.fault {
            Fault::RealtimeLoss { loss } => Some(loss),
            _ => None,
        },
    };
    let dir = logs.join(format!("{index:02}"));
    let run = WallClockRun {
        exe: exe.to_path_buf(),
        schedule,
        extras,
        controller,
        seed,
        duration,
        dir,
        tag: format!("chaos{index}"),
    }
    .run()
    .await?;
    let (finished, s) = (&run.finished, &run.scenario);
    let timeline = run.timelines.first().copied().unwrap_or_default();
    let trace = finished.trace();
    let mut o = Outcome::new(case, &finished.metrics(trace), trace.ticks as usize);
    o.panics = run.panics;
    o.errors = finished.errors.clone();
    o.stops = finished.stops();
    o.dropped_by_reason = finished.dropped();
    o.logs = Some(run.dir.clone());
    o.detection_ms = detection(
        case.fault,
        &timeline,
        &finished.monitor,
        &o.stops,
        s.followers(),
    );
    o.followers_lost = finished.followers_lost();
    o.recovery_ms = timeline
        .repair
        .and_then(|(at, _)| recovery(&finished.monitor, s, at));
    let takeovers = finished.monitor.takeovers();
    o.takeovers = takeovers.len();
    o.takeover_ms = timeline
        .fault
        .zip(takeovers.first())
        .map(|((at, _), t)| t.at.saturating_duration_since(at.into_std()).as_secs_f64() * 1e3);
    o.command_gap_ms = finished.command_gap_ms();
    o.term_changes = finished.term_changes();
    o.refused_old_term = o.dropped_by_reason.get("old_term").copied().unwrap_or(0);
    o.recordings = run
        .recordings
        .iter()
        .map(|p| Recording::read(p, timeline.fault.map(|(_, unix)| unix)))
        .collect();
    if !run.recordings.is_empty() {
        let recorded = count_by_key(&run.recordings, &run.fleet)?;
        o.recorded = Some(Account::of(&finished.sent(), &recorded));
    }
    Ok(o)
}

/// How the cases of a campaign run.
#[derive(Clone, Copy, Debug)]
pub struct CaseRun<'a> {
    /// The `formation` executable of the agents on the wall clock.
    pub exe: &'a Path,
    /// The leader's law.
    pub controller: ControllerKind,
    /// Every case's seed.
    pub seed: u64,
    /// How much of the scenario a wall-clock case runs (s).
    pub duration: f64,
    /// Where the wall-clock cases' logs go, a folder per case.
    pub logs: &'a Path,
    /// The case's place in the campaign: its folder and its fleet's name.
    pub index: usize,
}

impl Case {
    /// Runs the case: what came of it, not yet judged ([`Outcome::judge`]).
    pub async fn run(&self, on: &CaseRun<'_>) -> Result<Outcome> {
        match self.fault {
            Fault::Network { .. } => network_case(self, on).await,
            _ => process_case(self, on).await,
        }
    }
}

impl Outcome {
    /// Notes the host's stalls during the case and which robot stops came in one.
    pub fn in_host_stalls(&mut self, stalls: Vec<Stall>) {
        self.stops_in_host_stalls = self
            .stops
            .iter()
            .filter(|stop| in_a_host_stall(stop, &stalls))
            .count();
        self.host_stalls = stalls;
    }
}
