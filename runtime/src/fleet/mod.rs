//! The one fleet orchestrator: [`LiveFleet::start`] brings up a monitor and
//! every agent of a scenario as tasks or child processes, configured by data;
//! [`LiveFleet::finish`] waits for the sim, lets the others leave in order and
//! returns every report with the monitor's trace. `run`, `chaos`, the bench,
//! the Zenoh study and the tests all start fleets here.

pub mod agent;
pub mod faults;
mod finished;
pub mod process;
pub mod relay;
pub mod study;

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result, anyhow, bail};
use formation_leader::pairs::ControllerKind;
use formation_sim::scenario::Scenario;
use formation_wire::keys::{DEFAULT_FLEET, Fleet, Role, Who};
use formation_wire::msg::RobotId;
use tokio::sync::watch;
use tokio::task::JoinHandle;
use tokio::time::Instant;

use crate::ClockMode;
use crate::bus::{Bus, NetConfig, SessionMode};
use crate::hops::HopTrace;
use crate::impair::NetRules;
use crate::monitor::Monitor;
use agent::{AgentConfig, AgentReport, FleetConfig, Part, RobotIds, run_agent};
use formation_sim::assembly::TickAssembly;
use process::{Logs, Proc, Signal, free_port};

pub use finished::{
    Finished, OVERLOADED_SHARE, Percentiles, RuntimeFigures, peak_rss_kb, real_drops,
};

/// How long the agents have to finish once the sim is done: they drain what is
/// in flight and leave in order (robots after the leader), which an overloaded
/// realtime fleet (100 followers at Tc = 10 ms) needs several seconds for.
pub const AFTER_THE_END: Duration = Duration::from_secs(30);

/// How the agents' sessions link when the monitor is the hub.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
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
    pub args: FleetConfig,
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
    /// The leader agents' session lease (see [`NetConfig::lease_ms`]): how soon
    /// a standby learns that a cut-off leader is gone.
    pub leader_lease_ms: Option<u64>,
    /// Every agent and the monitor log in to the router as their own user
    /// with the credentials `formation secure init` wrote in this directory,
    /// over mutual TLS if the flag is set ([`crate::secure::login`]).
    pub login: Option<(PathBuf, bool)>,
    /// Every agent's drivers record their hops here; agents as tasks only,
    /// for one clock origin.
    pub hops: Option<HopTrace>,
}

impl FleetPlan {
    /// Agents as tasks meeting at the monitor, failing fast, no status line.
    pub fn new(
        fleet: Fleet,
        args: FleetConfig,
        controller: ControllerKind,
        seed: u64,
    ) -> FleetPlan {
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
            login: None,
            hops: None,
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
        let listen = |endpoint: &str| NetConfig {
            mode: Some(SessionMode::Router),
            listen: vec![endpoint.to_string()],
            ..NetConfig::default()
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
    args: FleetConfig,
    agent_net: NetConfig,
    members: Vec<Member>,
    monitor_bus: Bus,
    collector: Option<JoinHandle<Result<TickAssembly>>>,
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
                let monitor = NetConfig {
                    listen: [hub.clone()]
                        .into_iter()
                        .chain(listen.iter().cloned())
                        .collect(),
                    connect: connect.clone(),
                    mode: Some(monitor_mode),
                    ..NetConfig::default()
                };
                (monitor, client_of(vec![hub], agent_mode))
            }
            Hub::Router(endpoints) => (
                client_of(observing(endpoints), SessionMode::Client),
                client_of(endpoints.clone(), SessionMode::Client),
            ),
        };
        let mut monitor_net = monitor_net;
        if let Some((dir, tls)) = &plan.login {
            crate::secure::login(&mut monitor_net, dir, Role::Monitor.as_str(), *tls);
        }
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
        if let Some((dir, tls)) = &self.plan.login {
            // A standby logs in as the leader: the same user may run it.
            let user = AgentConfig::named(&part.role, &part.ids);
            crate::secure::login(&mut net, dir, &user, *tls);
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
                self.plan.hops.clone(),
            ))),
            Launch::Processes { exe, logs } => {
                let spec = AgentConfig {
                    role: part.role.clone(),
                    ids: part.ids.clone(),
                    fleet: self.plan.fleet.name().to_string(),
                    controller: part.controller,
                    seed: part.seed,
                    standby,
                    report: true,
                    fleet_config: self.args.clone(),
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

fn client_of(connect: Vec<String>, mode: SessionMode) -> NetConfig {
    NetConfig {
        connect,
        mode: Some(mode),
        ..NetConfig::default()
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
        let args = FleetConfig {
            followers: self.followers,
            clock: self.clock,
            duration: self.duration,
            tc: self.tc,
            rules: Some(self.rules.clone()),
            ..FleetConfig::of(&self.scenario)
        };
        let mut plan = FleetPlan::new(fleet_of(controller, tag)?, args, controller, self.seed);
        plan.robots_per_session = self.robots_per_session;
        plan.one_session = self.one_session;
        LiveFleet::start(plan).await?.finish().await
    }
}
