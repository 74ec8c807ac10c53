//! The one fleet orchestrator. [`LiveFleet::start`] brings up a monitor and
//! every agent of a scenario (leader, robots, then the sim) as tasks of this
//! process or as child processes, joined through the monitor's session or an
//! outside router, the configuration handed to each as data;
//! [`LiveFleet::finish`] waits for the sim, gives the others [`AFTER_THE_END`]
//! to leave in order, stops the monitor, and returns every report with the
//! monitor's trace ([`Finished`]). `run`, `chaos`, the benchmarks, the Zenoh
//! delay study and the integration tests all start fleets here. Its errors
//! are for a person (which agent failed, where its log is) and carry that as
//! `anyhow` context; the layers under it have typed errors ([`crate::error`]).

pub mod agent;
pub mod faults;
pub mod process;
pub mod relay;
pub mod study;

use formation_wire::latency::Latencies;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result, anyhow, bail};
use clap::ValueEnum;
use formation_leader::ControllerKind;
use formation_sim::{RunMetrics, Scenario, Trace};
use formation_wire::RobotId;
use formation_wire::keys::{DEFAULT_FLEET, Fleet, Role, Who};
use formation_wire::protocol::{DropReason, StopEvent};
use serde::Serialize;
use tokio::sync::watch;
use tokio::task::JoinHandle;
use tokio::time::Instant;

use crate::ClockMode;
use crate::bus::{Bus, NetArgs, SessionMode};
use crate::monitor::Monitor;
use crate::netem::NetRules;
use agent::{AgentArgs, AgentReport, FleetArgs, Part, RobotIds, run_agent};
use process::{Logs, Proc, Signal, free_port};

/// How long the agents have to finish once the sim is done: they drain what is
/// in flight and leave in order (robots after the leader), which an overloaded
/// realtime fleet (100 followers at Tc = 10 ms) needs several seconds for.
pub const AFTER_THE_END: Duration = Duration::from_secs(30);

/// How the agents' sessions link when the monitor is the hub.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Topology {
    /// Star above 10 followers or when the sim awaits an outside agent.
    Auto,
    /// Peers, linked directly after gossip: one hop less, but the links grow
    /// with the square of the agents, and an outside observer the sim waits
    /// for may not yet be linked to every peer when the first tick goes out.
    Mesh,
    /// The monitor's session routes and every agent is its client, one link each.
    Star,
}

/// Where the agents meet.
#[derive(Clone, Debug)]
pub enum Hub {
    /// The monitor's session, on a free loopback port, plus `listen` and
    /// `connect` endpoints for outside tools.
    Monitor {
        /// How the agents link to the monitor's session.
        topology: Topology,
        /// More endpoints for the monitor's session to listen on.
        listen: Vec<String>,
        /// Endpoints for the monitor's session to connect to.
        connect: Vec<String>,
    },
    /// Outside routers (`formation router`, zenohd), linked to each other,
    /// that the monitor and every agent join as clients of one, failing over
    /// to the next when it goes ([`Hub::primary`] says which comes first).
    Router(Vec<String>),
}

impl Hub {
    /// Which of several routers an agent joins first: the leader, the sim and
    /// the even robots the first, the standby and the odd robots the second,
    /// so that traffic crosses between routers and the loss of either one
    /// leaves a leader on the other.
    pub fn primary(part: &Part) -> usize {
        match part.role {
            Role::Leader => usize::from(part.standby),
            Role::Robot => usize::from(part.ids.first()) % 2,
            _ => 0,
        }
    }
}

/// The routers' endpoints as an observer (the monitor, a recorder) lists
/// them: from the last, so that it watches a fault of the first rather than
/// taking part in it.
pub fn observing(endpoints: &[String]) -> Vec<String> {
    rotated(endpoints, endpoints.len().saturating_sub(1))
}

/// `endpoints` starting at `first` (modulo their count), the others after it in order.
fn rotated(endpoints: &[String], first: usize) -> Vec<String> {
    let mut v = endpoints.to_vec();
    if !endpoints.is_empty() {
        v.rotate_left(first % endpoints.len());
    }
    v
}

/// What runs the agents.
#[derive(Clone, Debug)]
pub enum Launch {
    /// Tasks of this process, each with a session of its own.
    Tasks,
    /// Child processes of `exe` (`formation spawned`).
    Processes {
        /// The `formation` executable.
        exe: PathBuf,
        /// Where their logs go.
        logs: Logs,
    },
}

/// Everything a fleet is started from.
#[derive(Clone, Debug)]
pub struct FleetPlan {
    /// The fleet's key prefix.
    pub fleet: Fleet,
    /// What every agent agrees on.
    pub args: FleetArgs,
    /// The leader's law.
    pub controller: ControllerKind,
    /// The sim's seed.
    pub seed: u64,
    /// Where the agents meet.
    pub hub: Hub,
    /// What runs them.
    pub launch: Launch,
    /// A live status line on stderr (when it is a terminal).
    pub status: bool,
    /// The first agent that fails ends the run with its error; otherwise
    /// every failure is collected in [`Finished::errors`].
    pub fail_fast: bool,
    /// How long the sim may take, start-up included; `None`: as long as it takes.
    pub sim_limit: Option<Duration>,
    /// How long the monitor waits after the end clock for the last ticks.
    pub monitor_grace: Duration,
    /// The monitor keeps every tick (`--out`, the fault campaign): memory
    /// grows with the run. Otherwise it keeps only the metrics' sums.
    pub keep_series: bool,
    /// Robots per agent, each agent one session (robot nodes as one node set):
    /// 1 is a session per robot, as on separate hosts.
    pub robots_per_session: usize,
    /// Every node (sim, leader nodes, robots) on one session, one host agent
    /// ([`Role::Host`]): they talk inside one process, and Zenoh carries
    /// only what other sessions read. Overrides `robots_per_session`.
    pub one_session: bool,
    /// A hot-standby leader agent beside the leader: it takes over when the
    /// leader goes. Not with `one_session`, whose host is one process.
    pub standby_leader: bool,
    /// The leader agent (not its standby) connects here instead of the hub:
    /// a relay the fault campaign can cut ([`relay::Relay`]).
    pub leader_connect: Option<String>,
    /// The leader agents' session lease (see [`NetArgs::lease_ms`]): how soon
    /// a standby learns that a cut-off leader is gone.
    pub leader_lease_ms: Option<u64>,
}

impl FleetPlan {
    /// Agents as tasks meeting at the monitor, failing fast, no status line.
    pub fn new(fleet: Fleet, args: FleetArgs, controller: ControllerKind, seed: u64) -> FleetPlan {
        FleetPlan {
            fleet,
            args,
            controller,
            seed,
            hub: Hub::Monitor {
                topology: Topology::Auto,
                listen: Vec::new(),
                connect: Vec::new(),
            },
            launch: Launch::Tasks,
            status: false,
            fail_fast: true,
            sim_limit: None,
            monitor_grace: crate::monitor::GRACE,
            keep_series: false,
            robots_per_session: 1,
            one_session: false,
            standby_leader: false,
            leader_connect: None,
            leader_lease_ms: None,
        }
    }
}

/// The session of a `formation run` that tools on this host find with no
/// flags: a router on the local endpoint ([`crate::bus::local_endpoint`]) when
/// that port is free, else on any port. It lives as long as the command, so a
/// tool stays linked while the run's fleets come and go; each fleet's monitor
/// connects to it.
pub struct LocalHub {
    /// The router's session.
    pub session: zenoh::Session,
    /// Where it listens.
    pub endpoint: String,
    /// Whether that is the well-known local endpoint.
    pub well_known: bool,
    /// The local port, taken or not.
    port: u16,
}

impl LocalHub {
    /// Opens the hub.
    pub async fn open() -> Result<LocalHub> {
        let port = crate::bus::local_port()?;
        let listen = |endpoint: &str| NetArgs {
            mode: Some(SessionMode::Router),
            listen: vec![endpoint.to_string()],
            ..NetArgs::default()
        };
        // A probe, not a promise: another run may take the port between the
        // probe and the router's bind (runs started together do).
        if std::net::TcpListener::bind(("127.0.0.1", port)).is_ok() {
            let endpoint = crate::bus::local_endpoint()?;
            match listen(&endpoint).open().await {
                Ok(session) => {
                    return Ok(LocalHub {
                        session,
                        endpoint,
                        well_known: true,
                        port,
                    });
                }
                Err(e) => tracing::debug!("the local port went to another run: {e}"),
            }
        }
        // Taken: this run listens on a free port, and says where.
        let endpoint = format!("tcp/127.0.0.1:{}", free_port()?);
        Ok(LocalHub {
            session: listen(&endpoint).open().await?,
            endpoint,
            well_known: false,
            port,
        })
    }

    /// What a person is told: where tools find the run.
    pub fn notice(&self) -> String {
        if self.well_known {
            format!(
                "tools on this host find this run with no flags (formation record, view, \
                 agent monitor), at {}",
                self.endpoint
            )
        } else {
            format!(
                "the local port {} is taken (another run?): tools find this run with \
                 --connect {}",
                self.port, self.endpoint
            )
        }
    }
}

/// Waits (a few seconds at most) until `session` has linked to another
/// session, so that what listens there (a tool at the local hub) hears the
/// fleet from its first tick; a warning if it does not.
async fn linked(session: &zenoh::Session, endpoints: &[String]) {
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        let info = session.info();
        if info.routers_zid().await.next().is_some() || info.peers_zid().await.next().is_some() {
            return;
        }
        if Instant::now() >= deadline {
            tracing::warn!(
                "the monitor has not linked to {} in 5 s",
                endpoints.join(", ")
            );
            return;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// The fleet of one controller's run: `formation/default/<controller>[/<tag>]`,
/// `tag` telling it from others running at the same time.
pub fn fleet_of(controller: ControllerKind, tag: &str) -> Result<Fleet> {
    let name = format!("{DEFAULT_FLEET}/{}", controller.as_str());
    Ok(Fleet::new(&if tag.is_empty() {
        name
    } else {
        format!("{name}/{tag}")
    })?)
}

enum Runner {
    Task(JoinHandle<Result<AgentReport>>),
    Proc(Proc),
}

struct Member {
    part: Part,
    runner: Runner,
    /// Its outcome has been taken.
    done: bool,
}

impl Member {
    /// Its report or failure, once it has ended.
    async fn try_finish(&mut self) -> Option<Result<AgentReport>> {
        let outcome = match &mut self.runner {
            Runner::Task(task) if task.is_finished() => match task.await {
                Ok(r) => r.with_context(|| format!("agent {}", self.part.name())),
                Err(e) => Err(anyhow!("agent {} panicked: {e}", self.part.name())),
            },
            Runner::Task(_) => return None,
            Runner::Proc(p) => match p.try_exit() {
                Ok(None) => return None,
                Ok(Some(status)) => p.report(status),
                Err(e) => Err(e),
            },
        };
        self.done = true;
        Some(outcome)
    }

    fn killed(&self) -> bool {
        matches!(&self.runner, Runner::Proc(p) if p.killed())
    }
}

impl Drop for Member {
    fn drop(&mut self) {
        // A process is killed by its own Drop; a task must be told.
        if let Runner::Task(task) = &self.runner {
            task.abort();
        }
    }
}

/// A fleet that is running.
pub struct LiveFleet {
    plan: FleetPlan,
    scenario: Scenario,
    /// What every agent is started with: the plan's, awaiting the monitor.
    args: FleetArgs,
    agent_net: NetArgs,
    members: Vec<Member>,
    monitor_bus: Bus,
    collector: Option<JoinHandle<Result<Monitor>>>,
    stop_monitor: watch::Sender<bool>,
    started: Instant,
}

impl LiveFleet {
    /// The monitor, then the leader, the robots and the sim, which waits for
    /// all of them (the monitor too, so that it sees every tick).
    pub async fn start(plan: FleetPlan) -> Result<LiveFleet> {
        let started = Instant::now();
        let scenario = plan.args.scenario()?;
        // A bad rules file is one error before any agent starts, not one per agent.
        plan.args.net_rules(&scenario)?;
        let (monitor_net, agent_net) = match &plan.hub {
            Hub::Monitor {
                topology,
                listen,
                connect,
            } => {
                let hub = format!("tcp/127.0.0.1:{}", free_port()?);
                let star = match topology {
                    Topology::Auto => {
                        scenario.followers() > 10 || !plan.args.await_roles.is_empty()
                    }
                    Topology::Mesh => false,
                    Topology::Star => true,
                };
                let (monitor_mode, agent_mode) = if star {
                    (SessionMode::Router, SessionMode::Client)
                } else {
                    (SessionMode::Peer, SessionMode::Peer)
                };
                let monitor = NetArgs {
                    listen: [hub.clone()]
                        .into_iter()
                        .chain(listen.iter().cloned())
                        .collect(),
                    connect: connect.clone(),
                    mode: Some(monitor_mode),
                    ..NetArgs::default()
                };
                (monitor, client_of(vec![hub], agent_mode))
            }
            Hub::Router(endpoints) => (
                client_of(observing(endpoints), SessionMode::Client),
                client_of(endpoints.clone(), SessionMode::Client),
            ),
        };
        let monitor_bus = Bus::open(
            &monitor_net,
            plan.fleet.clone(),
            plan.args.encoding.into(),
            Role::Monitor.to_string(),
        )
        .await?;
        if let Hub::Monitor { connect, .. } = &plan.hub
            && !connect.is_empty()
        {
            linked(&monitor_bus.session, connect).await;
        }
        let (stop_monitor, stop_rx) = watch::channel(false);
        let collector = {
            let (bus, s, grace, status) = (
                monitor_bus.clone(),
                scenario.clone(),
                plan.monitor_grace,
                plan.status,
            );
            let (run, keep) = ((plan.controller, plan.seed), plan.keep_series);
            tokio::spawn(async move {
                Ok(Monitor::collect(&bus, &s, run, keep, grace, status, stop_rx).await?)
            })
        };
        let mut args = plan.args.clone();
        args.await_roles.push(Role::Monitor);
        let mut live = LiveFleet {
            plan,
            scenario,
            args,
            agent_net,
            members: Vec::new(),
            monitor_bus,
            collector: Some(collector),
            stop_monitor,
            started,
        };
        let robots: Vec<RobotId> = (0..=live.scenario.followers() as RobotId).collect();
        if live.plan.one_session {
            let all = RobotIds::new(robots).expect("distinct ids");
            live.start_agent(Role::Host, all)?;
            return Ok(live);
        }
        let zero = RobotIds::one(0);
        live.start_agent(Role::Leader, zero.clone())?;
        if live.plan.standby_leader {
            live.start_part(Role::Leader, zero.clone(), true)?;
        }
        for group in robots.chunks(live.plan.robots_per_session.max(1)) {
            let ids = RobotIds::new(group.to_vec()).expect("distinct ids");
            live.start_agent(Role::Robot, ids)?;
        }
        live.start_agent(Role::Sim, zero)?;
        Ok(live)
    }

    /// The scenario the agents run, cut and generated as the plan says.
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// The monitor's session, to watch the fleet on.
    pub fn bus(&self) -> &Bus {
        &self.monitor_bus
    }

    /// Starts one more agent (a robot again, after it was killed).
    pub fn start_agent(&mut self, role: Role, ids: RobotIds) -> Result<()> {
        self.start_part(role, ids, false)
    }

    /// Starts one more agent, a standby leader if `standby`.
    pub fn start_part(&mut self, role: Role, ids: RobotIds, standby: bool) -> Result<()> {
        let leader = role == Role::Leader;
        let part = Part {
            role,
            ids,
            controller: self.plan.controller,
            seed: self.plan.seed,
            standby,
        };
        let mut net = self.agent_net.clone();
        if let Hub::Router(endpoints) = &self.plan.hub {
            net.connect = rotated(endpoints, Hub::primary(&part));
        }
        if leader {
            net.lease_ms = self.plan.leader_lease_ms.or(net.lease_ms);
            if let (false, Some(relay)) = (standby, &self.plan.leader_connect) {
                net.connect = vec![relay.clone()];
            }
        }
        let runner = match &self.plan.launch {
            Launch::Tasks => Runner::Task(tokio::spawn(run_agent(
                part.clone(),
                self.plan.fleet.clone(),
                self.args.clone(),
                net,
            ))),
            Launch::Processes { exe, logs } => {
                let spec = AgentArgs {
                    role: part.role.clone(),
                    ids: part.ids.clone(),
                    fleet: self.plan.fleet.name().to_string(),
                    controller: part.controller,
                    seed: part.seed,
                    standby,
                    report: true,
                    fleet_args: self.args.clone(),
                    net,
                };
                Runner::Proc(Proc::agent(exe, &spec, logs)?)
            }
        };
        self.members.push(Member {
            part,
            runner,
            done: false,
        });
        Ok(())
    }

    /// Signals the newest agent that is `who` ([`Part::is`]: the sim, the
    /// leader, its standby, robot `id`'s agent); child processes only.
    pub fn signal(&mut self, who: &Who, signal: Signal) -> Result<()> {
        let member = self
            .members
            .iter_mut()
            .rev()
            .find(|m| m.part.is(who))
            .ok_or_else(|| anyhow!("no agent is {who} in this fleet"))?;
        match &mut member.runner {
            Runner::Proc(p) => p.signal(signal),
            Runner::Task(_) => bail!("{who} is a task: only child processes take signals"),
        }
    }

    /// Waits for the sim to end the run, for the others to follow within
    /// [`AFTER_THE_END`], and for the monitor.
    pub async fn finish(mut self) -> Result<Finished> {
        let mut reports = Vec::new();
        let mut errors = Vec::new();
        let mut sim_done: Option<Instant> = None;
        loop {
            let mut pending = Vec::new();
            for m in self.members.iter_mut().filter(|m| !m.done) {
                match m.try_finish().await {
                    None => pending.push(m.part.name()),
                    Some(Ok(report)) => {
                        if m.part.role.has_sim() {
                            sim_done = Some(Instant::now());
                        }
                        reports.push((m.part.clone(), report));
                    }
                    // Killed on purpose: its end is the fault, not a failure.
                    Some(Err(_)) if m.killed() => {}
                    Some(Err(e)) if self.plan.fail_fast => return Err(e),
                    Some(Err(e)) => {
                        if m.part.role.has_sim() {
                            sim_done = Some(Instant::now());
                        }
                        errors.push(format!("{e:#}"));
                    }
                }
            }
            if pending.is_empty() {
                break;
            }
            let late = match (sim_done, self.plan.sim_limit) {
                (Some(at), _) if at.elapsed() > AFTER_THE_END => Some(format!(
                    "{} did not finish after the run ended",
                    pending.join(", ")
                )),
                (None, Some(limit)) if self.started.elapsed() > limit => Some(format!(
                    "the sim did not finish within {} s",
                    limit.as_secs()
                )),
                _ => None,
            };
            if let Some(why) = late {
                if self.plan.fail_fast {
                    bail!(why);
                }
                errors.push(why);
                break;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        // Every agent is done. The monitor ends on the end clock; if that was
        // lost (injected loss, a dead sim), nothing more can come after a moment's grace.
        let mut collector = self.collector.take().expect("finished once");
        let collected = match tokio::time::timeout(Duration::from_secs(2), &mut collector).await {
            Ok(done) => done,
            Err(_) => {
                let _ = self.stop_monitor.send(true);
                tokio::time::timeout(Duration::from_secs(10), collector)
                    .await
                    .map_err(|_| anyhow!("the monitor did not finish"))?
            }
        };
        let monitor = collected.map_err(|e| anyhow!("the monitor panicked: {e}"))??;
        if let Err(e) = self.monitor_bus.clone().close().await {
            tracing::warn!("{e:#}");
        }
        // In the order the agents were started, whatever order they ended in.
        reports.sort_by_key(|(part, _)| {
            (
                part.role != Role::Leader,
                part.role == Role::Sim,
                part.ids.first(),
            )
        });
        let logs = self
            .members
            .iter()
            .filter_map(|m| match &m.runner {
                Runner::Proc(p) => p.log().map(PathBuf::from),
                Runner::Task(_) => None,
            })
            .collect();
        Ok(Finished {
            scenario: self.scenario.clone(),
            controller: self.plan.controller,
            seed: self.plan.seed,
            reports: reports.into_iter().map(|(_, r)| r).collect(),
            errors,
            monitor,
            logs,
            wall_s: self.started.elapsed().as_secs_f64(),
        })
    }
}

impl Drop for LiveFleet {
    fn drop(&mut self) {
        if let Some(collector) = &self.collector {
            collector.abort();
        }
    }
}

fn client_of(connect: Vec<String>, mode: SessionMode) -> NetArgs {
    NetArgs {
        connect,
        mode: Some(mode),
        ..NetArgs::default()
    }
}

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
    pub monitor: Monitor,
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
        let mut m = RunMetrics::of(trace);
        m.deadline_misses = self.sim().map_or(0, |s| s.deadline_misses);
        m.messages_dropped = real_drops(&self.dropped());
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
    /// See [`formation_sim::SimStats::deadline_misses`].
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

/// One in-process fleet run, for the studies and benchmarks.
#[derive(Clone, Debug)]
pub struct FleetRun {
    /// A built-in scenario or a file.
    pub scenario: String,
    /// Generated followers in place of the scenario's.
    pub followers: Option<u64>,
    /// The scenario cut to this many seconds.
    pub duration: Option<f64>,
    /// The scenario at this control period (s).
    pub tc: Option<f64>,
    /// How time advances.
    pub clock: ClockMode,
    /// The sim's seed.
    pub seed: u64,
    /// The injected impairments.
    pub rules: NetRules,
    /// Robots per agent session (see [`FleetPlan::robots_per_session`]).
    pub robots_per_session: usize,
    /// Every node on one session (see [`FleetPlan::one_session`]).
    pub one_session: bool,
}

impl Default for FleetRun {
    fn default() -> FleetRun {
        FleetRun {
            scenario: "paper".to_string(),
            followers: None,
            duration: None,
            tc: None,
            clock: ClockMode::Lockstep,
            seed: 1,
            rules: NetRules::none(),
            robots_per_session: 1,
            one_session: false,
        }
    }
}

impl FleetRun {
    /// Runs every agent and the monitor on a fleet of its own (`tag` tells it
    /// from others running at the same time).
    pub async fn run(&self, controller: ControllerKind, tag: &str) -> Result<Finished> {
        let args = FleetArgs {
            followers: self.followers,
            clock: self.clock,
            duration: self.duration,
            tc: self.tc,
            rules: Some(self.rules.clone()),
            ..FleetArgs::of(&self.scenario)
        };
        let mut plan = FleetPlan::new(fleet_of(controller, tag)?, args, controller, self.seed);
        plan.robots_per_session = self.robots_per_session;
        plan.one_session = self.one_session;
        LiveFleet::start(plan).await?.finish().await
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
