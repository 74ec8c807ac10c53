//! `formation chaos`: the fault campaign of RELIABILITY.md. Each case runs the
//! paper scenario over Zenoh under one fault and says whether anything
//! panicked, the metrics of docs/method.md, how long the fleet took to notice the fault
//! and to recover from it, and whether the robots stopped when they should.
//!
//! Network faults (loss, delay with jitter, duplication, reordering) run in
//! lockstep with in-process agents: they are injected in simulation time, so
//! each case is deterministic. Process faults (a follower killed and
//! restarted, the leader killed, the sim paused, the router restarted) run on
//! the wall clock with every agent a child process joined through a
//! `formation router`, and are made with real signals: SIGKILL, SIGSTOP and
//! SIGCONT. The leader's cases with a hot standby kill the leader, or cut its
//! link to the router in a relay ([`Relay`]) and heal it later: the standby
//! must take over, and the leader cut off must never command again; one case
//! kills the new leader after the heal, and the old one must take over again.
//! `--load` runs busy threads beside the fleet; a thread that sleeps 1 ms at a
//! time measures the stalls of the whole host ([`HostStalls`]), in which a
//! robot's stop says nothing of the fault.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use formation_leader::ControllerKind;
use formation_robot::netem::Impairment;
use formation_runtime::ClockMode;
use formation_runtime::driver::unix_ms;
use formation_runtime::fleet::agent::{AgentRole, FleetArgs, RobotIds, controller_parser};
use formation_runtime::fleet::process::{Logs, Proc, Signal, free_port};
use formation_runtime::fleet::relay::Relay;
use formation_runtime::fleet::{Finished, FleetPlan, FleetRun, Hub, Launch, LiveFleet};
use formation_runtime::monitor::Monitor;
use formation_runtime::netem::NetRules;
use formation_sim::{GuardCounts, RunMetrics, Scenario};
use formation_wire::keys::{Fleet, Key, Selector};
use formation_wire::msg::{FollowerEstimate, RobotId};
use formation_wire::protocol::{Payload, StopEvent};
use serde::Serialize;
use tokio::time::Instant;

#[derive(clap::Args)]
pub struct ChaosArgs {
    /// Cut the wall-clock runs (process faults) to 20 s of the scenario, as CI does.
    #[arg(long)]
    quick: bool,
    /// Print the outcomes as JSON instead of the table.
    #[arg(long)]
    json: bool,
    #[arg(long, value_parser = controller_parser(), default_value = "switching")]
    controller: ControllerKind,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Only the cases whose name contains this text.
    #[arg(long)]
    only: Option<String>,
    /// Where the child agents' logs go (default: a new folder in the temp dir).
    #[arg(long)]
    logs: Option<PathBuf>,
    /// Also write the outcomes here: chaos.json and chaos.md (the table);
    /// with --soak, soak.json and soak.md.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Instead of the campaign: run after run of the fleet for this many
    /// minutes, each under 1 to 3 process faults drawn at random from --seed,
    /// checking the fleet's invariants after each (RELIABILITY.md).
    #[arg(long, value_name = "MINUTES", conflicts_with_all = ["quick", "only"])]
    soak: Option<f64>,
    /// Run this many busy threads beside the fleet for the whole campaign, so
    /// that the failovers are measured on a machine doing other work.
    #[arg(long, value_name = "THREADS", default_value_t = 0, value_parser = clap::value_parser!(u32).range(0..=64))]
    load: u32,
    /// Run each selected case this many times (a campaign's rare failures).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=1000))]
    repeat: u32,
}

/// Threads that each run a step over and over until dropped, then are joined.
struct Looping {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

impl Looping {
    fn start(threads: u32, step: impl Fn() + Clone + Send + 'static) -> Looping {
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let threads = (0..threads)
            .map(|_| {
                let (stop, step) = (stop.clone(), step.clone());
                std::thread::spawn(move || {
                    while !stop.load(Ordering::Relaxed) {
                        step();
                    }
                })
            })
            .collect();
        Looping { stop, threads }
    }
}

impl Drop for Looping {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// `threads` busy threads beside the campaign, until dropped.
fn busy_load(threads: u32) -> Looping {
    Looping::start(threads, || {
        std::hint::black_box((0..1000u64).fold(1u64, |x, _| {
            x.wrapping_mul(6364136223846793005).wrapping_add(1)
        }));
    })
}

/// A thread that sleeps 1 ms at a time and notes every wake-up later than
/// [`HOST_STALL_MS`]: when the whole host stood still (this machine's VM stalls
/// about 30 ms, twice, every other minute, a Python loop alike), so that robot
/// stops it caused are not taken for a fault's.
struct HostStalls {
    seen: std::sync::Arc<std::sync::Mutex<Vec<Stall>>>,
    _probe: Looping,
}

/// A wake-up later than [`HOST_STALL_MS`]: from when (Unix ms) and for how long (ms).
#[derive(Clone, Copy, Debug, Serialize)]
struct Stall {
    from_unix_ms: f64,
    ms: f64,
}

/// A sleep of 1 ms that takes longer than this is a stall of the host.
const HOST_STALL_MS: f64 = 15.0;

impl HostStalls {
    fn start() -> HostStalls {
        let seen = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let into = seen.clone();
        let probe = Looping::start(1, move || {
            let t0 = std::time::Instant::now();
            std::thread::sleep(Duration::from_millis(1));
            let ms = t0.elapsed().as_secs_f64() * 1e3;
            if ms > HOST_STALL_MS {
                let from_unix_ms = unix_ms() - ms;
                into.lock()
                    .expect("not poisoned")
                    .push(Stall { from_unix_ms, ms });
            }
        });
        HostStalls {
            seen,
            _probe: probe,
        }
    }

    /// The stalls seen so far.
    fn seen(&self) -> Vec<Stall> {
        self.seen.lock().expect("not poisoned").clone()
    }
}

/// Whether a host stall falls in the time `stop` went without a command.
fn in_a_host_stall(stop: &StopEvent, stalls: &[Stall]) -> bool {
    let without_from = stop.at_unix_ms - stop.ms_without_command;
    stalls
        .iter()
        .any(|s| s.from_unix_ms <= stop.at_unix_ms && s.from_unix_ms + s.ms >= without_from)
}

/// The fault of one case.
#[derive(Clone, Copy, Debug, Serialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub(crate) enum Fault {
    /// Impairments on every robot's commands and views, in simulation time.
    Network {
        loss: f64,
        /// In periods Tc.
        delay: f64,
        jitter: f64,
        duplicate: f64,
    },
    /// The reference for the process faults: the same fleet on the wall clock, no fault.
    Realtime,
    /// Loss on every key each agent receives (camera frames, wheel reports, the
    /// clock too), on the wall clock.
    RealtimeLoss { loss: f64 },
    /// A follower's process gets SIGKILL, and a new one starts `RESTART` later.
    KillFollower { robot: RobotId },
    /// The leader's process gets SIGKILL and stays dead: every robot must stop.
    KillLeader,
    /// The sim gets SIGSTOP, and SIGCONT `RESTART` later.
    PauseSim,
    /// The router gets SIGKILL, and a new one starts on the same port `ROUTER_DOWN` later.
    RestartRouter,
    /// The leader's process gets SIGKILL with a hot standby beside it: the
    /// standby takes over, and no robot stops.
    KillLeaderWithStandby,
    /// The leader's link to the router is cut for `PARTITION`, then healed,
    /// with a hot standby beside it: the standby takes over on the missing
    /// estimates, before any robot stops, and the healed leader's commands
    /// are all refused; it becomes the new leader's standby.
    PartitionLeader,
    /// `PartitionLeader`, then `SECOND_FAULT_AFTER` after the heal the new
    /// leader (the standby's process) gets SIGKILL: the old leader, its
    /// standby since the heal, takes over again, and no robot stops.
    PartitionThenKillNewLeader,
    /// The standby's process (the leader since its takeover) gets SIGKILL:
    /// the second fault of `PartitionThenKillNewLeader`.
    KillNewLeader,
    /// `formation record` gets SIGKILL, and a new one starts `RESTART` later
    /// on a new file: the first file must be readable up to the kill.
    KillRecorder,
    /// With two routers linked to each other and the agents spread over them
    /// ([`Hub::primary`]), router `router` (0: the leader's and the sim's, 1:
    /// the standby's, the monitor's and robot 1's) gets SIGKILL and stays
    /// dead: its clients fail over to the other, and no robot stops.
    KillRouter { router: usize },
}

/// When a process fault strikes: on the straight tract (14, 20] s, in active mode.
const FAULT_AT_S: f64 = 15.0;
const RESTART: Duration = Duration::from_secs(1);
/// The two faults of the leader in one run: the cut at this time (s), and
/// the new leader killed this long after the heal.
const SECOND_FAULT_FIRST_AT_S: f64 = 8.0;
const SECOND_FAULT_AFTER: Duration = Duration::from_secs(3);
const ROUTER_DOWN: Duration = Duration::from_millis(500);
const PARTITION: Duration = Duration::from_secs(3);
/// The leaders' session lease in the standby cases (ms): how long the router
/// waits on a silent leader before its token goes.
const LEADER_LEASE_MS: u64 = 1000;
/// In formation again: estimate and tracking errors of rho both within this (m)...
const TOLERANCE_M: f64 = 0.05;
/// ...for this many ticks in a row.
const SETTLED_TICKS: usize = 100;
/// A robot must stop within its command timeout plus this.
const STOP_SLACK_MS: f64 = 100.0;

impl Fault {
    fn net(loss: f64, delay: f64, jitter: f64, duplicate: f64) -> Fault {
        Fault::Network {
            loss,
            delay,
            jitter,
            duplicate,
        }
    }

    fn clock(&self) -> ClockMode {
        match self {
            Fault::Network { .. } => ClockMode::Lockstep,
            _ => ClockMode::Realtime,
        }
    }

    /// Whether every robot must stop for want of commands.
    fn robots_must_stop(&self) -> bool {
        matches!(
            self,
            Fault::KillLeader | Fault::PauseSim | Fault::RestartRouter
        )
    }

    /// Whether no robot may stop: the fault has a part to take over.
    fn robots_must_go_on(&self) -> bool {
        matches!(
            self,
            Fault::KillLeaderWithStandby
                | Fault::PartitionLeader
                | Fault::PartitionThenKillNewLeader
                | Fault::KillRecorder
                | Fault::KillRouter { .. }
        )
    }

    /// It acts on a router.
    pub(crate) fn is_a_routers(&self) -> bool {
        matches!(self, Fault::RestartRouter | Fault::KillRouter { .. })
    }

    /// The leader is lost (killed or cut off) with a hot standby beside it.
    pub(crate) fn has_standby(&self) -> bool {
        matches!(
            self,
            Fault::KillLeaderWithStandby
                | Fault::PartitionLeader
                | Fault::PartitionThenKillNewLeader
        )
    }

    /// The takeovers the fault must cause.
    fn takeovers(&self) -> u32 {
        match self {
            Fault::PartitionThenKillNewLeader => 2,
            _ => u32::from(self.has_standby()),
        }
    }
}

#[derive(Clone)]
struct Case {
    name: String,
    fault: Fault,
}

fn cases() -> Vec<Case> {
    let case = |name: String, fault| Case { name, fault };
    let mut v = vec![case("none".into(), Fault::net(0.0, 0.0, 0.0, 0.0))];
    for p in [0.01, 0.05, 0.10, 0.20] {
        v.push(case(
            format!("loss {:.0}%", p * 100.0),
            Fault::net(p, 0.0, 0.0, 0.0),
        ));
    }
    for d in [0.5, 1.0, 2.0, 5.0] {
        v.push(case(
            format!("delay {d} Tc ± {} Tc", d / 4.0),
            Fault::net(0.0, d, d / 4.0, 0.0),
        ));
    }
    v.push(case("duplicate 10%".into(), Fault::net(0.0, 0.0, 0.0, 0.1)));
    v.push(case(
        "reorder: delay 1 Tc ± 1 Tc".into(),
        Fault::net(0.0, 1.0, 1.0, 0.0),
    ));
    v.push(case("none, wall clock".into(), Fault::Realtime));
    v.push(case(
        "loss 10% on every key, wall clock".into(),
        Fault::RealtimeLoss { loss: 0.1 },
    ));
    v.push(case(
        "follower 1 killed, restarted".into(),
        Fault::KillFollower { robot: 1 },
    ));
    v.push(case("leader killed".into(), Fault::KillLeader));
    v.push(case("sim paused 1 s".into(), Fault::PauseSim));
    v.push(case("router restarted".into(), Fault::RestartRouter));
    for (router, whose) in ["the leader's", "the monitor's"].into_iter().enumerate() {
        v.push(case(
            format!("router {} of 2 killed ({whose})", router + 1),
            Fault::KillRouter { router },
        ));
    }
    v.push(case(
        "leader killed, standby takes over".into(),
        Fault::KillLeaderWithStandby,
    ));
    v.push(case(
        "recorder killed, restarted".into(),
        Fault::KillRecorder,
    ));
    v.push(case(
        format!(
            "leader cut off {} s, standby takes over, healed",
            PARTITION.as_secs()
        ),
        Fault::PartitionLeader,
    ));
    v.push(case(
        "leader cut off, healed, then the new leader killed".into(),
        Fault::PartitionThenKillNewLeader,
    ));
    v
}

/// What one case gave.
#[derive(Clone, Debug, Serialize)]
struct Outcome {
    case: String,
    fault: Fault,
    clock: &'static str,
    /// Panics anywhere: in this process (lockstep) or in a child's log.
    panics: u64,
    /// Agents that failed (not those killed on purpose).
    errors: Vec<String>,
    /// Follower means over the whole run.
    est_err_rms: f64,
    track_rho_rms: f64,
    detj_above_straight: f64,
    saturated: f64,
    min_separation: f64,
    /// Where the scenario gives robots a radius.
    #[serde(skip_serializing_if = "Option::is_none")]
    collisions: Option<u64>,
    /// What the robots' safety filters did, where the scenario runs them.
    #[serde(skip_serializing_if = "Option::is_none")]
    safety: Option<GuardCounts>,
    deadline_misses: u64,
    messages_dropped: u64,
    /// Every agent's drops by reason, those injected on purpose included.
    dropped_by_reason: BTreeMap<String, u64>,
    ticks: usize,
    /// Every time a robot stopped itself.
    stops: Vec<StopEvent>,
    /// The host's stalls during the case ([`HostStalls`]).
    host_stalls: Vec<Stall>,
    /// The robot stops that came in a host stall.
    stops_in_host_stalls: usize,
    /// From the fault to the fleet noticing it (ms): the leader dropping the
    /// killed follower, or the last robot stopping.
    detection_ms: Option<f64>,
    /// From the repair (restart, SIGCONT) to every follower being back in formation (ms).
    recovery_ms: Option<f64>,
    /// Times the leader held a follower for gone (and restarted its filter
    /// when it came back).
    followers_lost: u32,
    /// Leader terms the monitor saw begin after the first: takeovers.
    takeovers: usize,
    /// From the fault to the monitor's first estimate of the new term (ms).
    #[serde(skip_serializing_if = "Option::is_none")]
    takeover_ms: Option<f64>,
    /// The longest wall time a robot went between two commands it took (ms).
    command_gap_ms: f64,
    /// Commands (at the robots) and estimates (at the leaders) refused for an old term.
    refused_old_term: u64,
    /// Times a robot's commands changed term, over all robots.
    term_changes: u32,
    /// The recorders' files, where the case records.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    recordings: Vec<RecordingFile>,
    /// What the recordings together hold of what the agents published.
    #[serde(skip_serializing_if = "Option::is_none")]
    recorded: Option<crate::record::Account>,
    /// Why the case failed; empty if it passed.
    failures: Vec<String>,
    logs: Option<PathBuf>,
}

static PANICS: AtomicU64 = AtomicU64::new(0);

/// Counts every panic of this process, then reports it as before.
fn count_panics() {
    let previous = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        PANICS.fetch_add(1, Ordering::SeqCst);
        previous(info);
    }));
}

pub fn chaos(args: ChaosArgs) -> Result<()> {
    count_panics();
    let controller: ControllerKind = args.controller;
    let logs = match &args.logs {
        Some(dir) => dir.clone(),
        None => std::env::temp_dir().join(format!("formation-chaos-{}", std::process::id())),
    };
    let _load = busy_load(args.load);
    let stalls = HostStalls::start();
    if args.load > 0 {
        eprintln!("{} busy threads beside the fleet", args.load);
    }
    if let Some(minutes) = args.soak {
        return crate::soak::soak(
            minutes,
            controller,
            args.seed,
            &logs,
            args.out.as_deref(),
            args.json,
        );
    }
    let duration = if args.quick { 20.0 } else { 40.0 };
    let selected: Vec<Case> = cases()
        .into_iter()
        .filter(|c| args.only.as_deref().is_none_or(|o| c.name.contains(o)))
        .flat_map(|c| std::iter::repeat_n(c, args.repeat as usize))
        .collect();
    if selected.is_empty() {
        bail!(
            "no case matches --only {:?}; the cases are: {}",
            args.only.unwrap_or_default(),
            cases()
                .iter()
                .map(|c| c.name.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let mut outcomes = Vec::new();
    for (i, case) in selected.iter().enumerate() {
        eprintln!(
            "chaos {}/{}: {} ({})",
            i + 1,
            selected.len(),
            case.name,
            match case.fault.clock() {
                ClockMode::Lockstep => "lockstep, in-process agents",
                ClockMode::Realtime => "wall clock, agent processes",
            }
        );
        let started = std::time::Instant::now();
        let panics_before = PANICS.load(Ordering::SeqCst);
        let outcome = runtime.block_on(async {
            match case.fault {
                Fault::Network { .. } => network_case(case, controller, args.seed, i).await,
                _ => process_case(case, controller, args.seed, duration, &logs, i).await,
            }
        });
        let mut outcome = outcome.with_context(|| format!("chaos case {}", case.name))?;
        outcome.panics += PANICS.load(Ordering::SeqCst) - panics_before;
        let since = unix_ms() - started.elapsed().as_secs_f64() * 1e3;
        outcome.host_stalls = stalls
            .seen()
            .into_iter()
            .filter(|s| s.from_unix_ms >= since)
            .collect();
        outcome.stops_in_host_stalls = outcome
            .stops
            .iter()
            .filter(|stop| in_a_host_stall(stop, &outcome.host_stalls))
            .count();
        outcome.judge();
        eprintln!(
            "  {} in {:.1} s{}",
            if outcome.failures.is_empty() {
                "passed"
            } else {
                "FAILED"
            },
            started.elapsed().as_secs_f64(),
            outcome
                .failures
                .iter()
                .map(|f| format!("\n  - {f}"))
                .collect::<String>()
        );
        outcomes.push(outcome);
    }
    let json = serde_json::to_string_pretty(&serde_json::json!({
        "scenario": "paper",
        "controller": controller.as_str(),
        "seed": args.seed,
        "busy_threads": args.load,
        "wall_clock_duration_s": duration,
        "cases": outcomes,
    }))?;
    let table = table(&outcomes);
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        for (name, text) in [("chaos.json", &json), ("chaos.md", &table)] {
            let path = dir.join(name);
            std::fs::write(&path, text)
                .with_context(|| format!("cannot write {}", path.display()))?;
        }
    }
    if args.json {
        println!("{json}");
    } else {
        print!("{table}");
    }
    let failed: Vec<&str> = outcomes
        .iter()
        .filter(|o| !o.failures.is_empty())
        .map(|o| o.case.as_str())
        .collect();
    if !failed.is_empty() {
        bail!(
            "{} of {} chaos cases failed: {}",
            failed.len(),
            outcomes.len(),
            failed.join(", ")
        );
    }
    Ok(())
}

impl Outcome {
    fn new(case: &Case, metrics: &RunMetrics, ticks: usize) -> Outcome {
        let mean = |get: fn(&formation_sim::FollowerMetrics) -> f64| {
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
    fn judge(&mut self) {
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

async fn network_case(
    case: &Case,
    controller: ControllerKind,
    seed: u64,
    index: usize,
) -> Result<Outcome> {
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
                &RunMetrics::of(&formation_sim::Trace::new(&s, controller, seed)),
                0,
            );
            o.errors.push(format!("{e:#}"));
            o
        }
    })
}

/// What a recorder's file holds, read back as `formation replay` reads it.
#[derive(Clone, Debug, Serialize)]
pub(crate) struct RecordingFile {
    path: PathBuf,
    /// Samples read back.
    samples: usize,
    /// It ends with its summary (the recorder was stopped, not killed).
    complete: bool,
    /// From its last sample to the kill (s): what the kill cost it, when it was killed.
    #[serde(skip_serializing_if = "Option::is_none")]
    lost_before_kill_s: Option<f64>,
    /// Why it could not be read at all.
    #[serde(skip_serializing_if = "Option::is_none")]
    error: Option<String>,
}

impl RecordingFile {
    /// What is wrong with it: unreadable; the last file (`last`) not whole;
    /// a killed one's end too long before the kill.
    pub(crate) fn problem(&self, last: bool) -> Option<String> {
        let name = self.path.display();
        if let Some(e) = &self.error {
            return Some(format!("{name} cannot be read: {e}"));
        }
        if last && (!self.complete || self.samples == 0) {
            return Some(format!("{name}, the last recording, is not whole"));
        }
        match self.lost_before_kill_s {
            Some(s) if !(0.0..=RECORDING_LOSS_S).contains(&s) => Some(format!(
                "{name} ends {s:.2} s before the kill (limit {RECORDING_LOSS_S} s)"
            )),
            _ => None,
        }
    }

    pub(crate) fn read(path: &Path, killed_unix_ms: Option<f64>) -> RecordingFile {
        let mut file = RecordingFile {
            path: path.to_path_buf(),
            samples: 0,
            complete: false,
            lost_before_kill_s: None,
            error: None,
        };
        match formation_viz::playback::raw_samples(path) {
            Ok((samples, truncated)) => {
                file.samples = samples.len();
                file.complete = truncated.is_none();
                let last_ms = samples.last().map(|r| r.log_time as f64 / 1e6);
                if !file.complete {
                    file.lost_before_kill_s = killed_unix_ms
                        .zip(last_ms)
                        .map(|(kill, last)| (kill - last) / 1e3);
                }
            }
            Err(e) => file.error = Some(format!("{e:#}")),
        }
        file
    }
}

/// A killed recorder's file is readable up to at most this before the kill
/// (s): it closes a chunk every second.
const RECORDING_LOSS_S: f64 = 1.5;

/// When the fault struck and when it was repaired, on this process's clock and as Unix time.
#[derive(Clone, Copy, Default)]
pub(crate) struct Timeline {
    pub(crate) fault: Option<(Instant, f64)>,
    pub(crate) repair: Option<(Instant, f64)>,
}

/// A wall-clock run under a schedule of faults: what came of it.
pub(crate) struct WallRun {
    pub(crate) finished: Finished,
    pub(crate) scenario: Scenario,
    /// One per fault of the schedule, in its order.
    pub(crate) timelines: Vec<Timeline>,
    /// `panicked at` in the children's logs and the router's.
    pub(crate) panics: u64,
    pub(crate) dir: PathBuf,
    /// The recorders' files, in the order they were started.
    pub(crate) recordings: Vec<PathBuf>,
    /// The fleet's name, its keys' prefix.
    pub(crate) fleet: String,
}

/// What a wall-clock run has beside its agents.
#[derive(Clone, Copy, Default)]
pub(crate) struct Extras {
    /// A hot standby beside the leader, the leaders on a short lease.
    pub(crate) standby: bool,
    /// The leader linked through a relay the schedule can cut.
    pub(crate) relay: bool,
    /// Loss on every key each agent receives.
    pub(crate) loss: Option<f64>,
    /// A `formation record` of the fleet from its start (the sim waits for it).
    pub(crate) recorder: bool,
    /// Two routers, linked, the agents spread over them, instead of one.
    pub(crate) two_routers: bool,
}

/// The fleet of a wall-clock run, and the routers and relay its faults act on.
struct Rig {
    live: LiveFleet,
    /// The routers, in the order of `endpoints`.
    routers: Vec<Proc>,
    relay: Option<Relay>,
    /// The recorder running, and every file a recorder was started on.
    recorder: Option<Proc>,
    recordings: Vec<PathBuf>,
    fleet: String,
    exe: PathBuf,
    endpoints: Vec<String>,
    logs: Logs,
    dir: PathBuf,
}

impl Fault {
    /// How long after it strikes the fault is repaired; `None`: never.
    fn repair_after(&self) -> Option<Duration> {
        match self {
            Fault::KillFollower { .. } | Fault::PauseSim | Fault::KillRecorder => Some(RESTART),
            Fault::RestartRouter => Some(ROUTER_DOWN),
            Fault::PartitionLeader | Fault::PartitionThenKillNewLeader => Some(PARTITION),
            // The standby, or the other router, is the repair: the formation
            // is judged from the kill.
            Fault::KillLeaderWithStandby | Fault::KillRouter { .. } | Fault::KillNewLeader => {
                Some(Duration::ZERO)
            }
            Fault::KillLeader
            | Fault::Network { .. }
            | Fault::Realtime
            | Fault::RealtimeLoss { .. } => None,
        }
    }
}

impl Rig {
    /// A recorder of the whole fleet on a new file, `recording-<n>.mcap`.
    fn start_recorder(&mut self) -> Result<()> {
        let n = self.recordings.len() + 1;
        let out = self.dir.join(format!("recording-{n}.mcap"));
        let mut args = [
            "record",
            "--out",
            &out.display().to_string(),
            "--fleet",
            &self.fleet,
            "--mode",
            "client",
        ]
        .map(String::from)
        .to_vec();
        for endpoint in formation_runtime::fleet::observing(&self.endpoints) {
            args.extend(["--connect".to_string(), endpoint]);
        }
        self.recorder = Some(Proc::formation(
            &self.exe,
            &args,
            &format!("recorder{n}"),
            &self.logs,
        )?);
        self.recordings.push(out);
        Ok(())
    }

    fn kill_router(&mut self, i: usize) -> Result<()> {
        let router = self
            .routers
            .get_mut(i)
            .with_context(|| format!("no router {}", i + 1))?;
        router.signal(Signal::SIGKILL)?;
        router.wait_exit(Duration::from_secs(5)).map(drop)
    }

    async fn strike(&mut self, fault: Fault) -> Result<()> {
        match fault {
            Fault::KillFollower { robot } => {
                self.live.signal(&format!("robot{robot}"), Signal::SIGKILL)
            }
            Fault::KillLeader | Fault::KillLeaderWithStandby => {
                self.live.signal("leader", Signal::SIGKILL)
            }
            Fault::PauseSim => self.live.signal("sim", Signal::SIGSTOP),
            Fault::RestartRouter => self.kill_router(0),
            Fault::KillRouter { router } => self.kill_router(router),
            Fault::PartitionLeader | Fault::PartitionThenKillNewLeader => {
                self.relay.as_ref().context("no relay to cut")?.cut();
                Ok(())
            }
            Fault::KillNewLeader => self.live.signal("standby", Signal::SIGKILL),
            Fault::KillRecorder => self
                .recorder
                .as_mut()
                .context("no recorder to kill")?
                .signal(Signal::SIGKILL),
            Fault::Network { .. } | Fault::Realtime | Fault::RealtimeLoss { .. } => {
                unreachable!("not a fault that strikes")
            }
        }
    }

    async fn repair(&mut self, fault: Fault) -> Result<()> {
        match fault {
            Fault::KillFollower { robot } => self
                .live
                .start_agent(AgentRole::Robot, RobotIds::one(robot)),
            Fault::PauseSim => self.live.signal("sim", Signal::SIGCONT),
            Fault::RestartRouter => {
                self.routers[0] = start_router(&self.exe, &self.endpoints, 0, &self.logs)?;
                Ok(())
            }
            Fault::PartitionLeader | Fault::PartitionThenKillNewLeader => {
                self.relay.as_ref().context("no relay to heal")?.heal();
                Ok(())
            }
            Fault::KillRecorder => self.start_recorder(),
            _ => Ok(()),
        }
    }
}

/// Router `i` of `endpoints`, `router<i+1>`, linked to those before it.
fn start_router(exe: &Path, endpoints: &[String], i: usize, logs: &Logs) -> Result<Proc> {
    let extra: Vec<&str> = endpoints[..i]
        .iter()
        .flat_map(|e| ["--connect", e.as_str()])
        .collect();
    Proc::router(
        exe,
        &format!("router{}", i + 1),
        &endpoints[i],
        &extra,
        logs,
    )
}

/// The paper's fleet on the wall clock, every agent a child process through a
/// `formation router`, under `schedule`: each fault strikes at its time (s);
/// the first once the sim's clock passes it, the others that long after on
/// the wall clock (the sim's clock stands still while it is paused).
#[allow(clippy::too_many_arguments)]
pub(crate) async fn wall_clock_run(
    schedule: &[(f64, Fault)],
    extras: Extras,
    controller: ControllerKind,
    seed: u64,
    duration: f64,
    dir: PathBuf,
    tag: &str,
) -> Result<WallRun> {
    let exe = std::env::current_exe().context("cannot find the formation executable")?;
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let logs = Logs::Dir(dir.clone());
    let endpoints = (0..if extras.two_routers { 2 } else { 1 })
        .map(|_| Ok(format!("tcp/127.0.0.1:{}", free_port()?)))
        .collect::<Result<Vec<String>>>()?;
    let routers = (0..endpoints.len())
        .map(|i| start_router(&exe, &endpoints, i, &logs))
        .collect::<Result<Vec<Proc>>>()?;
    let relay = if extras.relay {
        let upstream = endpoints[0].trim_start_matches("tcp/").parse()?;
        Some(Relay::start(upstream).await?)
    } else {
        None
    };
    let mut args = FleetArgs {
        clock: ClockMode::Realtime,
        duration: Some(duration),
        startup_s: 60,
        ..FleetArgs::of("paper")
    };
    if extras.recorder {
        args.await_roles.push("recorder".to_string());
    }
    if let Some(loss) = extras.loss {
        args.netem.net_loss = Some(loss);
        args.netem.net_seed = Some(seed);
    }
    let fleet = Fleet::new(&format!("formation/{tag}/{}", controller.as_str()))?;
    let fleet_name = fleet.name().to_string();
    let mut plan = FleetPlan::new(fleet, args, controller, seed);
    plan.hub = Hub::Router(endpoints.clone());
    plan.launch = Launch::Processes {
        exe: exe.clone(),
        logs: logs.clone(),
    };
    plan.fail_fast = false;
    plan.sim_limit = Some(Duration::from_secs_f64(duration + 90.0));
    plan.monitor_grace = Duration::from_secs(3);
    // Detection and recovery are timed against every tick's arrival.
    plan.keep_series = true;
    plan.standby_leader = extras.standby;
    plan.leader_lease_ms = extras.standby.then_some(LEADER_LEASE_MS);
    plan.leader_connect = relay.as_ref().map(|r| r.endpoint().to_string());
    let live = LiveFleet::start(plan).await?;
    let s = live.scenario().clone();
    let mut rig = Rig {
        live,
        routers,
        relay,
        recorder: None,
        recordings: Vec::new(),
        fleet: fleet_name,
        exe,
        endpoints,
        logs,
        dir: dir.clone(),
    };
    if extras.recorder {
        rig.start_recorder()?;
    }

    // Each strike and each repair, in time order.
    let mut events: Vec<(f64, usize, bool)> = Vec::new();
    for (i, (at, fault)) in schedule.iter().enumerate() {
        events.push((*at, i, true));
        if let Some(after) = fault.repair_after() {
            events.push((at + after.as_secs_f64(), i, false));
        }
    }
    events.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut timelines = vec![Timeline::default(); schedule.len()];
    if let Some(&(first, _, _)) = events.first() {
        let bus = rig.live.bus().clone();
        let mut clock = bus.subscribe(&Selector::Key(Key::Clock)).await?;
        let first_tick = (first / s.tc).round() as u64;
        let reached = tokio::time::timeout(Duration::from_secs(120), async {
            while let Some(sample) = clock.recv().await {
                if matches!(bus.decode(&sample), Some((_, Payload::Clock(c))) if c.tick >= first_tick) {
                    return true;
                }
            }
            false
        })
        .await
        .unwrap_or(false);
        // Unread, its queue would fill and stall the session's delivery.
        drop(clock);
        if !reached {
            bail!(
                "the run never reached t = {first} s: see the logs in {}",
                dir.display()
            );
        }
        let base = Instant::now();
        for (at, i, strike) in events {
            tokio::time::sleep_until(base + Duration::from_secs_f64(at - first)).await;
            let fault = schedule[i].1;
            if strike {
                timelines[i].fault = Some((Instant::now(), unix_ms()));
                rig.strike(fault).await?;
            } else {
                rig.repair(fault).await?;
                timelines[i].repair = Some((Instant::now(), unix_ms()));
            }
        }
    }

    // The sim ends the run; the others follow it.
    let Rig {
        live,
        routers,
        relay,
        recorder,
        recordings,
        fleet,
        ..
    } = rig;
    let finished = live.finish().await?;
    // SIGTERM: the recorder writes its summary and ends the file cleanly.
    // One that ended early is judged by its file, which is then not whole.
    if let Some(mut recorder) = recorder
        && recorder.try_exit()?.is_none()
    {
        recorder.signal(Signal::SIGTERM)?;
        recorder.wait_exit(Duration::from_secs(20))?;
    }
    let router_logs: Vec<PathBuf> = routers
        .iter()
        .filter_map(|r| r.log().map(Path::to_path_buf))
        .collect();
    drop((routers, relay));
    let panics = finished
        .logs
        .iter()
        .chain(&router_logs)
        .map(|p| {
            std::fs::read_to_string(p).map_or(0, |text| text.matches("panicked at").count() as u64)
        })
        .sum();
    Ok(WallRun {
        finished,
        scenario: s,
        timelines,
        panics,
        dir,
        recordings,
        fleet,
    })
}

async fn process_case(
    case: &Case,
    controller: ControllerKind,
    seed: u64,
    duration: f64,
    logs: &Path,
    index: usize,
) -> Result<Outcome> {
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
    let run = wall_clock_run(
        &schedule,
        extras,
        controller,
        seed,
        duration,
        dir,
        &format!("chaos{index}"),
    )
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
        .map(|((at, _), t)| t.at.saturating_duration_since(at).as_secs_f64() * 1e3);
    o.command_gap_ms = finished.command_gap_ms();
    o.term_changes = finished.term_changes();
    o.refused_old_term = o.dropped_by_reason.get("old_term").copied().unwrap_or(0);
    o.recordings = run
        .recordings
        .iter()
        .map(|p| RecordingFile::read(p, timeline.fault.map(|(_, unix)| unix)))
        .collect();
    if !run.recordings.is_empty() {
        let recorded = crate::record::count_by_key(&run.recordings, &run.fleet)?;
        o.recorded = Some(crate::record::Account::of(&finished.sent(), &recorded));
    }
    Ok(o)
}

/// From the fault to the fleet noticing it (ms).
fn detection(
    fault: Fault,
    timeline: &Timeline,
    monitor: &Monitor,
    stops: &[StopEvent],
    followers: usize,
) -> Option<f64> {
    let (at, at_unix) = timeline.fault?;
    match fault {
        Fault::KillFollower { robot } => monitor
            .ticks()
            .find(|(arrived, e, _)| {
                *arrived >= at && e.followers.iter().any(|f| f.robot == robot && !f.present)
            })
            .map(|(arrived, _, _)| arrived.duration_since(at).as_secs_f64() * 1e3),
        // Every robot (the leader's body too) stops: the time of the last one.
        _ => (0..=followers as RobotId)
            .map(|robot| {
                stops
                    .iter()
                    .filter(|e| e.robot == robot && e.at_unix_ms >= at_unix)
                    .map(|e| e.at_unix_ms - at_unix)
                    .reduce(f64::min)
            })
            .collect::<Option<Vec<f64>>>()
            .and_then(|each| each.into_iter().reduce(f64::max)),
    }
}

/// From the repair to the first of `SETTLED_TICKS` ticks in a row on which
/// every follower is present and within `TOLERANCE_M` in estimate and in rho (ms).
fn recovery(monitor: &Monitor, s: &Scenario, repaired: Instant) -> Option<f64> {
    settled(monitor, repaired, |f, rho| {
        (rho - f.s_hat.rho).abs() <= TOLERANCE_M
            && (rho - s.follower[f.robot as usize - 1].rho_des).abs() <= TOLERANCE_M
    })
}

/// Why each stop in `stops` had no reason: a robot stops only after its
/// timeout without a command (in ticks, or on the wall clock).
pub(crate) fn unexplained_stops(stops: &[StopEvent]) -> Vec<String> {
    let s = Scenario::paper();
    let timeout_ms = s.robot.timeout_ticks as f64 * s.tc * 1e3;
    stops
        .iter()
        .filter(|stop| {
            stop.ticks_without_command < s.robot.timeout_ticks
                && stop.ms_without_command < 0.95 * timeout_ms
        })
        .map(|stop| {
            format!(
                "robot {} stopped at tick {} after only {} ticks and {:.0} ms without a command",
                stop.robot, stop.tick, stop.ticks_without_command, stop.ms_without_command
            )
        })
        .collect()
}

/// From `after` to the first of `SETTLED_TICKS` ticks in a row on which every
/// follower is present and `good` (given its estimate and its true rho) (ms).
pub(crate) fn settled(
    monitor: &Monitor,
    after: Instant,
    good: impl Fn(&FollowerEstimate, f64) -> bool,
) -> Option<f64> {
    let mut run: Option<(Instant, usize)> = None;
    for (arrived, e, truth) in monitor.ticks().filter(|(a, _, _)| *a >= after) {
        let good = truth.is_some_and(|t| {
            e.followers
                .iter()
                .all(|f| f.present && good(f, t.polar[f.robot as usize - 1].rho))
        });
        run = match (good, run) {
            (false, _) => None,
            (true, None) => Some((arrived, 1)),
            (true, Some((first, n))) => Some((first, n + 1)),
        };
        if let Some((first, n)) = run
            && n >= SETTLED_TICKS
        {
            return Some(first.duration_since(after).as_secs_f64() * 1e3);
        }
    }
    None
}

/// The outcomes as the Markdown table of RELIABILITY.md.
fn table(outcomes: &[Outcome]) -> String {
    let ms = |v: Option<f64>| v.map_or("–".to_string(), |x| format!("{x:.0}"));
    let mut t = String::from(
        "| case | clock | panics | rho err RMS [m] | rho trk RMS [m] | det J > thr, straight | \
         min separation [m] | saturated | misses | dropped | robot stops | detection [ms] | \
         recovery [ms] | standby, recorder | verdict |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for o in outcomes {
        let verdict = if o.failures.is_empty() {
            "pass".to_string()
        } else {
            format!("FAIL: {}", o.failures.join("; "))
        };
        let longest = o
            .stops
            .iter()
            .map(|e| e.ms_without_command)
            .reduce(f64::max);
        let stops = match (o.stops.len(), o.clock) {
            (0, _) => "0".to_string(),
            (n, "realtime") => {
                let stalled = match o.stops_in_host_stalls {
                    0 => String::new(),
                    k => {
                        let worst = o.host_stalls.iter().map(|s| s.ms).fold(0.0, f64::max);
                        format!(", {k} in a stall of the whole host of up to {worst:.0} ms")
                    }
                };
                format!(
                    "{n} (≤ {:.0} ms without a command{stalled})",
                    longest.unwrap_or(0.0)
                )
            }
            (n, _) => format!(
                "{n} (after {} ticks without a command)",
                o.stops
                    .iter()
                    .map(|e| e.ticks_without_command)
                    .max()
                    .unwrap_or(0)
            ),
        };
        let standby = if matches!(o.fault, Fault::KillRouter { .. }) {
            format!("longest gap in commands {:.0} ms", o.command_gap_ms)
        } else if o.fault.has_standby() {
            format!(
                "took over in {} ms; longest gap in commands {:.0} ms; {} refused for an old term",
                ms(o.takeover_ms),
                o.command_gap_ms,
                o.refused_old_term
            )
        } else if !o.recordings.is_empty() {
            o.recordings
                .iter()
                .enumerate()
                .map(|(i, r)| {
                    format!(
                        "file {}: {} samples, {}",
                        i + 1,
                        r.samples,
                        match (r.complete, r.lost_before_kill_s) {
                            (true, _) => "complete".to_string(),
                            (false, Some(s)) => format!("readable to {s:.2} s before the kill"),
                            (false, None) => "cut short".to_string(),
                        }
                    )
                })
                .collect::<Vec<_>>()
                .join("; ")
                + &o.recorded
                    .as_ref()
                    .map_or(String::new(), |a| format!("; together {}", a.line()))
        } else {
            "–".to_string()
        };
        t += &format!(
            "| {} | {} | {} | {:.4} | {:.4} | {:.3} | {:.3}{} | {:.1} | {} | {} | {stops} | {} | {} | {standby} | {verdict} |\n",
            o.case,
            o.clock,
            o.panics,
            o.est_err_rms,
            o.track_rho_rms,
            o.detj_above_straight,
            o.min_separation,
            o.collisions
                .map_or(String::new(), |c| format!(" ({c} collisions)"))
                + &o.safety.map_or(String::new(), |g| format!(
                    "; filter changed {} robot-ticks, held {}",
                    g.interventions(),
                    g.held
                )),
            o.saturated,
            o.deadline_misses,
            o.messages_dropped,
            ms(o.detection_ms),
            ms(o.recovery_ms),
        );
    }
    t
}
