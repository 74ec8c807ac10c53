//! `formation agent` (one agent per process, for several hosts) and `formation
//! run` (every agent of a scenario, each with its own Zenoh session, as tasks or
//! child processes, plus a monitor that ends with the metrics of `simulate`).

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::Stdio;
use std::time::Duration;

use anyhow::{Context, Result, anyhow, bail};
use clap::ValueEnum;
use formation_leader::ControllerKind;
use formation_robot::RobotId;
use formation_sim::{Report, RunMetrics, Scenario};
use formation_wire::keys::{DEFAULT_FLEET, Fleet};
use serde::{Deserialize, Serialize};
use tokio::io::AsyncBufReadExt;
use tokio::sync::watch;
use tokio::time::Instant;

use formation_runtime::ClockMode;
use formation_runtime::bus::{Bus, NetArgs, SessionMode, WireFormat};
use formation_runtime::leader::LeaderAgent;
use formation_runtime::monitor::Monitor;
use formation_runtime::netem::{NetRules, NetemArgs, check_matches_something, lockstep_unapplied};
use formation_runtime::robot::RobotAgent;
use formation_runtime::sim::SimAgent;
use formation_sim::SimStats;
use formation_wire::protocol::{DropReason, StopEvent};

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    Sim,
    Leader,
    Robot,
    /// Collects truth and estimates and prints the run's metrics as `simulate --json`.
    Monitor,
}

/// What every agent of a fleet must agree on.
#[derive(clap::Args, Clone, Debug, Serialize, Deserialize)]
pub struct FleetArgs {
    /// A built-in scenario (paper, paper-text) or a TOML file.
    #[arg(long, default_value = "paper")]
    pub scenario: String,
    /// Replace the scenario's followers by Q generated ones (as `simulate --followers`).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=10_000))]
    pub followers: Option<u64>,
    #[arg(long, value_enum, default_value = "lockstep")]
    pub clock: ClockMode,
    /// Payload format of everything this agent publishes.
    #[arg(long, value_enum, default_value = "bincode")]
    pub encoding: WireFormat,
    /// Lockstep: how long the sim waits for a robot, and the leader for a view (ms).
    /// Agents that leave are not waited for, so this only bounds a stall.
    #[arg(long, default_value_t = 5000, value_parser = clap::value_parser!(u64).range(1..=600_000))]
    pub deadline_ms: u64,
    /// Cut the scenario to this many seconds (its schedule is kept).
    #[arg(long, value_parser = parse_duration_s)]
    pub duration: Option<f64>,
    /// How long to wait for the other agents to come up (s).
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u64).range(1..=3600))]
    pub startup_s: u64,
    /// Injected network impairments (what every agent receives).
    #[command(flatten)]
    pub netem: NetemArgs,
    /// The sim also waits for these roles (`<fleet>/alive/<role>/0`) before the
    /// first tick, so that they miss nothing: `monitor`, `recorder`.
    #[arg(long = "await", value_name = "ROLE")]
    pub await_roles: Vec<String>,
    /// Rules set by a program (a study) instead of the flags; in-process agents only.
    #[arg(skip)]
    #[serde(skip)]
    pub rules: Option<NetRules>,
}

impl FleetArgs {
    pub fn scenario(&self) -> Result<Scenario> {
        let mut s = Scenario::load(&self.scenario)?;
        if let Some(d) = self.duration {
            s.duration = d;
        }
        Ok(match self.followers {
            Some(q) => s.with_generated_followers(q as usize),
            None => s,
        })
    }

    fn deadline(&self) -> Duration {
        Duration::from_millis(self.deadline_ms)
    }

    fn startup(&self) -> Duration {
        Duration::from_secs(self.startup_s)
    }

    /// The impairment rules, checked against the fleet of `s`.
    pub fn net_rules(&self, s: &Scenario) -> Result<NetRules> {
        let rules = match &self.rules {
            Some(rules) => rules.clone(),
            None => NetRules::from_args(&self.netem)?,
        };
        check_matches_something(&rules, s.followers() + 1)?;
        Ok(rules)
    }
}

fn parse_duration_s(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(d) if d.is_finite() && d > 0.0 => Ok(d),
        _ => Err(format!("`{text}` is not a duration in seconds > 0")),
    }
}

fn value_name(v: impl ValueEnum) -> String {
    v.to_possible_value()
        .expect("no skipped values")
        .get_name()
        .to_string()
}

#[derive(clap::Args, Serialize, Deserialize)]
pub struct AgentArgs {
    #[arg(value_enum)]
    role: Role,
    /// The robot's id: 0 is the leader's body, followers are 1..=q.
    #[arg(long, default_value_t = 0)]
    id: RobotId,
    #[arg(long, default_value = DEFAULT_FLEET)]
    fleet: String,
    /// The leader's control law.
    #[arg(long, value_parser = crate::controller_parser(), default_value = "switching")]
    controller: ControllerKind,
    /// The sim's seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Print this agent's figures as one JSON line on stdout when it ends.
    #[arg(long)]
    report: bool,
    #[command(flatten)]
    fleet_args: FleetArgs,
    #[command(flatten)]
    net: NetArgs,
}

/// One agent's figures, as `--report` prints them.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct AgentReport {
    pub role: String,
    pub id: RobotId,
    pub dropped: BTreeMap<String, u64>,
    pub ticks: u64,
    pub deadline_misses: u64,
    pub latency_us: Vec<u64>,
    /// A robot's: from each camera frame's arrival to its tick's command (us).
    #[serde(default)]
    pub command_latency_us: Vec<u64>,
    /// A robot's: each time it stopped for want of commands.
    #[serde(default)]
    pub stops: Vec<StopEvent>,
    /// The sim's: wall time of the tick loop (s).
    #[serde(default)]
    pub loop_s: f64,
    /// The sim's: see [`SimOutcome::stalls`].
    #[serde(default)]
    pub stalls: u64,
    /// The monitor's: the run's metrics, as `simulate --json`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub metrics: Option<serde_json::Value>,
}

/// Who an agent is and what it runs.
#[derive(Clone, Copy)]
pub struct Part {
    pub role: Role,
    pub id: RobotId,
    pub controller: ControllerKind,
    pub seed: u64,
}

async fn agent_task(
    part: Part,
    fleet: Fleet,
    args: FleetArgs,
    net: NetArgs,
) -> Result<AgentReport> {
    let Part {
        role,
        id,
        controller,
        seed,
    } = part;
    let s = args.scenario()?;
    if role == Role::Robot && id as usize > s.followers() {
        bail!(
            "robot {id} is not in the scenario: it has robots 0 to {}",
            s.followers()
        );
    }
    let name = format!(
        "{}{}",
        value_name(role),
        if role == Role::Robot {
            id.to_string()
        } else {
            String::new()
        }
    );
    let rules = args.net_rules(&s)?;
    if role == Role::Sim && args.clock == ClockMode::Lockstep {
        let unapplied = lockstep_unapplied(&rules, s.followers() + 1);
        if !unapplied.is_empty() {
            tracing::warn!(
                "lockstep applies injected impairments to commands and views only; {} other keys stay unimpaired (use --clock realtime for those), e.g. {}",
                unapplied.len(),
                unapplied[0]
            );
        }
    }
    // The monitor observes: it is never impaired.
    let realtime = args.clock == ClockMode::Realtime;
    let rules = if role == Role::Monitor {
        NetRules::none()
    } else {
        rules
    };
    let bus = Bus::open(&net, fleet, args.encoding.into(), name)
        .await?
        .impaired(rules, realtime);
    let mut report = AgentReport {
        role: value_name(role),
        id,
        ..AgentReport::default()
    };
    let result = match role {
        Role::Sim => {
            let agent = SimAgent {
                bus: &bus,
                scenario: &s,
                seed,
                clock: args.clock,
                deadline: args.deadline(),
                startup: args.startup(),
                await_roles: args.await_roles.clone(),
            };
            agent.run().await.map(|o: SimStats| {
                report.ticks = o.ticks;
                report.deadline_misses = o.deadline_misses;
                report.latency_us = o.latency_us;
                report.loop_s = o.loop_s;
                report.stalls = o.stalls;
            })
        }
        Role::Leader => {
            LeaderAgent {
                bus: &bus,
                scenario: &s,
                controller,
                clock: args.clock,
                deadline: args.deadline(),
            }
            .run()
            .await
        }
        Role::Robot => RobotAgent {
            bus: &bus,
            scenario: &s,
            id,
            clock: args.clock,
            startup: args.startup(),
        }
        .run()
        .await
        .map(|o| {
            report.command_latency_us = o.latency_us;
            report.stops = o.stops;
        }),
        Role::Monitor => {
            let (_stop, never) = watch::channel(false);
            Monitor::collect(&bus, &s, Duration::from_secs(2), false, never)
                .await
                .map(|m| {
                    let trace = m.trace(&s, controller, seed);
                    report.metrics = Some(
                        Report {
                            scenario: s.name.clone(),
                            seeds: vec![seed],
                            controllers: vec![(controller, vec![RunMetrics::of(&trace)])],
                        }
                        .to_json(),
                    );
                    report.ticks = trace.followers.first().map_or(0, |f| f.len() as u64);
                })
        }
    };
    report.dropped = bus.drops.snapshot();
    // The run is over: a slow goodbye (many sessions closing at once) is not a failure.
    if let Err(e) = bus.close().await {
        tracing::warn!("{e:#}");
    }
    result.map(|()| report)
}

pub async fn agent(args: AgentArgs) -> Result<()> {
    let fleet = Fleet::new(&args.fleet)?;
    let part = Part {
        role: args.role,
        id: args.id,
        controller: args.controller,
        seed: args.seed,
    };
    let report = agent_task(part, fleet, args.fleet_args, args.net).await?;
    if args.report {
        println!("{}", serde_json::to_string(&report)?);
    } else if let Some(metrics) = &report.metrics {
        println!("{}", serde_json::to_string_pretty(metrics)?);
    }
    Ok(())
}

#[derive(clap::Args)]
pub struct RunArgs {
    /// The controller to run; by default standard and switching, one after the other.
    #[arg(long, value_parser = crate::controllers_parser())]
    controller: Option<crate::Controllers>,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Print the metrics as one JSON object (as `simulate --json`); runtime figures go to stderr.
    #[arg(long)]
    json: bool,
    /// Write per-tick CSV, metrics.json and runtime.json here.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Run each agent as a child process instead of a task.
    #[arg(long)]
    processes: bool,
    /// More endpoints for the monitor's session to listen on (outside tools can join).
    #[arg(long)]
    listen: Vec<String>,
    /// Endpoints for the monitor's session to connect to.
    #[arg(long)]
    connect: Vec<String>,
    #[command(flatten)]
    fleet_args: FleetArgs,
    /// How the agents' sessions link: mesh (peers, direct links), star (clients
    /// of the monitor's session as a router), or auto: star above 10 followers
    /// or when the sim awaits an outside agent (`--await`).
    #[arg(long, value_enum, default_value = "auto")]
    topology: Topology,
    /// No live status line (several fleets at once).
    #[arg(skip)]
    quiet: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Topology {
    Auto,
    Mesh,
    Star,
}

/// The runtime's own figures for one controller.
#[derive(Clone, Debug, Serialize)]
pub struct RuntimeFigures {
    pub controller: String,
    pub ticks: u64,
    pub deadline_misses: u64,
    pub dropped: BTreeMap<String, u64>,
    pub latency_us: Percentiles,
    /// At the robots: from a camera frame's arrival to the command of its tick.
    pub command_latency_us: Percentiles,
    pub wall_s: f64,
    /// The sim's tick loop alone, without start-up (s).
    pub loop_s: f64,
    /// Peak resident memory of this process so far (kB), from /proc/self/status.
    pub peak_rss_kb: Option<u64>,
    pub ticks_seen_by_monitor: (usize, usize),
    /// Realtime: times the sim found itself paused or starved and went on from there.
    pub stalls: u64,
    /// Every time a robot stopped itself for want of commands.
    pub stops: Vec<StopEvent>,
}

#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct Percentiles {
    pub p50: u64,
    pub p99: u64,
    pub max: u64,
    pub count: usize,
}

fn percentiles(mut xs: Vec<u64>) -> Percentiles {
    if xs.is_empty() {
        return Percentiles::default();
    }
    xs.sort_unstable();
    let at = |q: f64| xs[((xs.len() - 1) as f64 * q).round() as usize];
    Percentiles {
        p50: at(0.5),
        p99: at(0.99),
        max: *xs.last().expect("not empty"),
        count: xs.len(),
    }
}

/// How long the agents have to finish once the sim is done: they drain what is
/// in flight and leave in order (robots after the leader), which an overloaded
/// realtime fleet (100 followers at Tc = 10 ms) needs several seconds for.
const AFTER_THE_END: Duration = Duration::from_secs(30);

/// The fleet of one controller's run: `formation/default/<controller>[/<tag>]`.
fn fleet_of(controller: ControllerKind, tag: &str) -> Result<Fleet> {
    let name = format!("{DEFAULT_FLEET}/{}", controller.as_str());
    Ok(Fleet::new(&if tag.is_empty() {
        name
    } else {
        format!("{name}/{tag}")
    })?)
}

/// The SPEC.md metrics of a run over Zenoh, with the runtime's counters.
pub fn run_metrics(trace: &formation_sim::Trace, fig: &RuntimeFigures) -> RunMetrics {
    let mut m = RunMetrics::of(trace);
    m.deadline_misses = fig.deadline_misses;
    m.messages_dropped = real_drops(&fig.dropped);
    m
}

/// Every agent's drops, by reason.
pub fn merged_drops<'a>(
    reports: impl IntoIterator<Item = &'a AgentReport>,
) -> BTreeMap<String, u64> {
    let mut dropped = BTreeMap::new();
    for r in reports {
        for (k, v) in &r.dropped {
            *dropped.entry(k.clone()).or_insert(0) += v;
        }
    }
    dropped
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

pub fn free_port() -> Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").context("no free loopback port")?;
    Ok(l.local_addr()?.port())
}

/// Every agent of the fleet and the monitor; the metrics and the runtime figures.
async fn run_fleet(
    args: &RunArgs,
    s: &Scenario,
    controller: ControllerKind,
    fleet: Fleet,
) -> Result<(formation_sim::Trace, RuntimeFigures)> {
    let started = Instant::now();
    let port = free_port()?;
    let hub = format!("tcp/127.0.0.1:{port}");
    // Star: the monitor's session routes and every agent is its client, one
    // link each. Mesh: peers link directly after gossip, one hop less, but the
    // links grow with the square of the agents, and an outside observer the sim
    // waits for may not yet be linked to every peer when the first tick goes out.
    let star = match args.topology {
        Topology::Auto => s.followers() > 10 || !args.fleet_args.await_roles.is_empty(),
        Topology::Mesh => false,
        Topology::Star => true,
    };
    let (monitor_mode, agent_mode) = if star {
        (SessionMode::Router, SessionMode::Client)
    } else {
        (SessionMode::Peer, SessionMode::Peer)
    };
    let mut monitor_net = NetArgs {
        listen: vec![hub.clone()],
        connect: args.connect.clone(),
        mode: Some(monitor_mode),
        ..NetArgs::default()
    };
    monitor_net.listen.extend(args.listen.iter().cloned());
    let agent_net = NetArgs {
        connect: vec![hub.clone()],
        mode: Some(agent_mode),
        ..NetArgs::default()
    };
    let monitor_bus = Bus::open(
        &monitor_net,
        fleet.clone(),
        args.fleet_args.encoding.into(),
        "monitor",
    )
    .await?;
    let (stop_tx, stop_rx) = watch::channel(false);
    let collector = {
        let (bus, s, status) = (monitor_bus.clone(), s.clone(), !args.quiet);
        tokio::spawn(async move {
            Monitor::collect(&bus, &s, Duration::from_secs(2), status, stop_rx).await
        })
    };
    let mut roles: Vec<(Role, RobotId)> = vec![(Role::Leader, 0)];
    roles.extend((0..=s.followers() as RobotId).map(|id| (Role::Robot, id)));
    roles.push((Role::Sim, 0));
    // The sim starts only once the monitor is up too: it then sees every tick.
    let mut fleet_args = args.fleet_args.clone();
    fleet_args.await_roles.push("monitor".to_string());
    let reports: Vec<AgentReport> = if args.processes {
        run_processes(
            args,
            &fleet_args,
            &fleet,
            controller,
            &hub,
            agent_mode,
            &roles,
        )
        .await?
    } else {
        let mut tasks = tokio::task::JoinSet::new();
        for (role, id) in &roles {
            let (fleet, fa, net) = (fleet.clone(), fleet_args.clone(), agent_net.clone());
            let part = Part {
                role: *role,
                id: *id,
                controller,
                seed: args.seed,
            };
            let (role, id) = (*role, *id);
            tasks.spawn(async move {
                let r = agent_task(part, fleet, fa, net).await;
                r.with_context(|| format!("agent {} {id}", value_name(role)))
            });
        }
        // The first failure ends the run (dropping the set aborts the other agents);
        // once the sim is done, the others have a few seconds to see the end clock.
        let mut reports = Vec::new();
        let mut sim_done: Option<Instant> = None;
        while !tasks.is_empty() {
            let next = match sim_done {
                Some(at) => tokio::time::timeout_at(at + AFTER_THE_END, tasks.join_next())
                    .await
                    .map_err(|_| {
                        anyhow!("{} agents did not finish after the run ended", tasks.len())
                    })?,
                None => tasks.join_next().await,
            };
            let Some(joined) = next else { break };
            let report = joined.map_err(|e| anyhow!("an agent panicked: {e}"))??;
            if report.role == "sim" {
                sim_done = Some(Instant::now());
            }
            reports.push(report);
        }
        reports
    };
    // Every agent is done. The monitor ends on the end clock; if that was lost
    // (injected loss), nothing more can come after a moment's grace.
    let mut collector = collector;
    let collected = match tokio::time::timeout(Duration::from_secs(2), &mut collector).await {
        Ok(done) => done,
        Err(_) => {
            let _ = stop_tx.send(true);
            tokio::time::timeout(Duration::from_secs(10), collector)
                .await
                .map_err(|_| anyhow!("the monitor did not finish"))?
        }
    };
    let monitor = collected.map_err(|e| anyhow!("the monitor panicked: {e}"))??;
    monitor_bus.close().await?;
    let sim = reports
        .iter()
        .find(|r| r.role == "sim")
        .cloned()
        .unwrap_or_default();
    let dropped = merged_drops(&reports);
    let trace = monitor.trace(s, controller, args.seed);
    let figures = RuntimeFigures {
        controller: controller.as_str().to_string(),
        ticks: sim.ticks,
        deadline_misses: sim.deadline_misses,
        dropped,
        latency_us: percentiles(sim.latency_us),
        command_latency_us: percentiles(
            reports
                .iter()
                .flat_map(|r| r.command_latency_us.iter().copied())
                .collect(),
        ),
        wall_s: started.elapsed().as_secs_f64(),
        loop_s: sim.loop_s,
        peak_rss_kb: peak_rss_kb(),
        ticks_seen_by_monitor: monitor.ticks_seen(),
        stalls: sim.stalls,
        stops: reports
            .iter()
            .flat_map(|r| r.stops.iter().copied())
            .collect(),
    };
    Ok((trace, figures))
}

async fn run_processes(
    args: &RunArgs,
    fleet_args: &FleetArgs,
    fleet: &Fleet,
    controller: ControllerKind,
    hub: &str,
    agent_mode: SessionMode,
    roles: &[(Role, RobotId)],
) -> Result<Vec<AgentReport>> {
    let exe = std::env::current_exe().context("cannot find the formation executable")?;
    let mut children = Vec::new();
    for (role, id) in roles {
        let part = Part {
            role: *role,
            id: *id,
            controller,
            seed: args.seed,
        };
        let mut cmd = agent_command(&exe, part, fleet, hub, agent_mode, fleet_args)?;
        cmd.stdout(Stdio::piped())
            .stdin(Stdio::null())
            .kill_on_drop(true);
        children.push((
            *role,
            *id,
            cmd.spawn()
                .with_context(|| format!("cannot start {}", exe.display()))?,
        ));
    }
    // The sim (started last) ends the run: wait for it first, so that a failure
    // anywhere surfaces as the sim's, and the rest are killed on return.
    children.reverse();
    let mut reports = Vec::new();
    let mut limit = None;
    for (role, id, child) in children {
        let name = format!("agent {} {id}", value_name(role));
        let report = match limit {
            None => child_report(child, &name).await?,
            Some(at) => tokio::time::timeout_at(at, child_report(child, &name))
                .await
                .map_err(|_| anyhow!("{name} did not finish after the run ended"))??,
        };
        limit.get_or_insert(Instant::now() + AFTER_THE_END);
        reports.push(report);
    }
    Ok(reports)
}

/// The environment variable that carries a child agent's whole configuration.
pub const AGENT_SPEC: &str = "FORMATION_AGENT_SPEC";

/// A child `formation spawned` joining `hub` as one agent, printing its report.
/// Its configuration goes as data (the JSON of [`AgentArgs`] in [`AGENT_SPEC`]),
/// not as an argument list rebuilt by hand, so it cannot drift from the flags.
pub fn agent_command(
    exe: &std::path::Path,
    part: Part,
    fleet: &Fleet,
    hub: &str,
    mode: SessionMode,
    fleet_args: &FleetArgs,
) -> Result<tokio::process::Command> {
    let spec = AgentArgs {
        role: part.role,
        id: part.id,
        fleet: fleet.name().to_string(),
        controller: part.controller,
        seed: part.seed,
        report: true,
        fleet_args: fleet_args.clone(),
        net: NetArgs {
            connect: vec![hub.to_string()],
            mode: Some(mode),
            ..NetArgs::default()
        },
    };
    if spec.fleet_args.rules.is_some() {
        bail!("impairment rules set by a program reach in-process agents only");
    }
    let mut cmd = tokio::process::Command::new(exe);
    cmd.arg("spawned")
        .env(AGENT_SPEC, serde_json::to_string(&spec)?);
    Ok(cmd)
}

/// `formation spawned`: the agent whose configuration [`agent_command`] put in
/// the environment.
pub async fn spawned() -> Result<()> {
    let json = std::env::var(AGENT_SPEC).with_context(|| {
        format!("{AGENT_SPEC} is not set: `formation spawned` is started by run and chaos")
    })?;
    let args: AgentArgs = serde_json::from_str(&json)
        .with_context(|| format!("{AGENT_SPEC} is not an agent's configuration"))?;
    agent(args).await
}

/// Reads a child agent's report line and checks how it exited.
pub async fn child_report(mut child: tokio::process::Child, name: &str) -> Result<AgentReport> {
    let stdout = child.stdout.take().expect("piped");
    let mut lines = tokio::io::BufReader::new(stdout).lines();
    let mut last = None;
    while let Some(line) = lines.next_line().await? {
        last = Some(line);
    }
    let status = child.wait().await?;
    if !status.success() {
        bail!("{name} exited with {status}");
    }
    let line = last.ok_or_else(|| anyhow!("{name} printed no report"))?;
    serde_json::from_str(&line).with_context(|| format!("{name}'s report"))
}

pub async fn run(args: RunArgs) -> Result<()> {
    let s = args.fleet_args.scenario()?;
    // A bad rules file is one error before any agent starts, not one per agent.
    args.fleet_args.net_rules(&s)?;
    let controllers = crate::controllers(args.controller);
    let mut traces = Vec::new();
    let mut figures = Vec::new();
    for c in &controllers {
        let (trace, fig) = run_fleet(&args, &s, *c, fleet_of(*c, "")?).await?;
        traces.push(trace);
        figures.push(fig);
    }
    let report = Report {
        scenario: s.name.clone(),
        seeds: vec![args.seed],
        controllers: traces
            .iter()
            .zip(&figures)
            .map(|(t, fig)| (t.controller, vec![run_metrics(t, fig)]))
            .collect(),
    };
    let json = serde_json::to_string_pretty(&report.to_json()).expect("metrics serialise");
    let runtime = serde_json::to_string_pretty(&figures).expect("figures serialise");
    if let Some(dir) = &args.out {
        for t in &traces {
            crate::write_traces(dir, t, false)?;
        }
        for (name, text) in [("metrics.json", &json), ("runtime.json", &runtime)] {
            let path = dir.join(name);
            std::fs::write(&path, format!("{text}\n"))
                .with_context(|| format!("cannot write {}", path.display()))?;
        }
    }
    let mut runtime_table = String::from("runtime over Zenoh\n");
    for f in &figures {
        runtime_table += &format!(
            "  {:<10} ticks {} in {:.2} s, deadline misses {}, dropped {:?}, camera-to-wheels latency p50 {} us, p99 {} us, max {} us\n",
            f.controller,
            f.ticks,
            f.wall_s,
            f.deadline_misses,
            f.dropped,
            f.latency_us.p50,
            f.latency_us.p99,
            f.latency_us.max
        );
        // Only when something happened: a clean run's line stays as it was.
        if !f.stops.is_empty() || f.stalls > 0 {
            runtime_table += &format!(
                "  {:<10} robot stops for want of commands {}, sim stalls {}\n",
                "",
                f.stops.len(),
                f.stalls
            );
        }
    }
    if args.json {
        println!("{json}");
        eprint!("{runtime_table}");
    } else {
        print!("{}", report.table());
        print!("\n{runtime_table}");
    }
    Ok(())
}

/// One in-process fleet run, for the studies and benchmarks.
#[derive(Clone, Debug)]
pub struct FleetRun {
    pub scenario: String,
    pub followers: Option<u64>,
    pub duration: Option<f64>,
    pub clock: ClockMode,
    pub seed: u64,
    pub rules: NetRules,
}

impl Default for FleetRun {
    fn default() -> FleetRun {
        FleetRun {
            scenario: "paper".to_string(),
            followers: None,
            duration: None,
            clock: ClockMode::Lockstep,
            seed: 1,
            rules: NetRules::none(),
        }
    }
}

impl FleetRun {
    /// Runs every agent and the monitor on a fleet of its own (`tag` tells it
    /// from others running at the same time); no status line.
    pub async fn run(
        &self,
        controller: ControllerKind,
        tag: &str,
    ) -> Result<(formation_sim::Trace, RuntimeFigures)> {
        let args = RunArgs {
            controller: None,
            seed: self.seed,
            json: false,
            out: None,
            processes: false,
            listen: Vec::new(),
            connect: Vec::new(),
            fleet_args: FleetArgs {
                scenario: self.scenario.clone(),
                followers: self.followers,
                clock: self.clock,
                encoding: WireFormat::Bincode,
                deadline_ms: 5000,
                duration: self.duration,
                startup_s: 30,
                netem: NetemArgs::default(),
                await_roles: Vec::new(),
                rules: Some(self.rules.clone()),
            },
            topology: Topology::Auto,
            quiet: true,
        };
        let s = args.fleet_args.scenario()?;
        run_fleet(&args, &s, controller, fleet_of(controller, tag)?).await
    }
}

/// How `study delay` runs over Zenoh.
pub struct ZenohStudy {
    /// The scenario as the agents load it (a built-in name or a file).
    pub scenario: String,
    pub clock: ClockMode,
    /// Fleets at once, each on its own hub.
    pub jobs: usize,
}

/// The delay study through the live agents: each delay, as a fraction of Tc, is
/// injected on every follower's command and view keys, which in lockstep the
/// agents apply in simulation time (the offline study's numbers exactly) and in
/// realtime on the wall clock.
pub fn delay_study(
    z: &ZenohStudy,
    delays: &[f64],
    controllers: &[ControllerKind],
    seeds: &[u64],
    progress: &(dyn Fn() + Sync),
) -> Result<formation_sim::study::Study> {
    use formation_sim::study::{Study, delay_variants, jobs};
    let base = Scenario::load(&z.scenario)?;
    let variants = delay_variants(&base, delays);
    let jobs = jobs(&variants, controllers, seeds);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let metrics = runtime.block_on(async {
        let limit = std::sync::Arc::new(tokio::sync::Semaphore::new(z.jobs.max(1)));
        let mut set = tokio::task::JoinSet::new();
        for (i, (v, controller, seed)) in jobs.iter().copied().enumerate() {
            let mut rules = NetRules::none();
            for f in 1..=base.followers() as RobotId {
                let imp = formation_robot::netem::Impairment {
                    delay: delays[v] * base.tc,
                    ..Default::default()
                };
                rules.push(&formation_wire::keys::Key::Cmd(f).relative(), imp)?;
                rules.push(&formation_wire::keys::Key::View(f).relative(), imp)?;
            }
            let run = FleetRun {
                scenario: z.scenario.clone(),
                clock: z.clock,
                seed,
                rules,
                ..FleetRun::default()
            };
            let limit = limit.clone();
            set.spawn(async move {
                let _permit = limit.acquire().await.expect("never closed");
                let (trace, fig) = run.run(controller, &format!("study{i}")).await?;
                anyhow::Ok((i, run_metrics(&trace, &fig)))
            });
        }
        let mut metrics = vec![None; jobs.len()];
        while let Some(done) = set.join_next().await {
            let (i, m) = done.map_err(|e| anyhow!("a study run panicked: {e}"))??;
            metrics[i] = Some(m);
            progress();
        }
        anyhow::Ok(
            metrics
                .into_iter()
                .map(|m| m.expect("every job ran"))
                .collect(),
        )
    })?;
    Ok(Study::assemble(
        "delay",
        &variants,
        controllers,
        seeds,
        metrics,
    ))
}
