//! One agent: what every agent of a fleet agrees on ([`FleetConfig`]), who it is
//! ([`Part`]), its whole configuration as flags or as data ([`AgentConfig`],
//! serialised for a child process), running it on a session of its own
//! ([`run_agent`]) and the figures it reports when it ends ([`AgentReport`]).

use formation_wire::latency::Latencies;
use std::collections::BTreeMap;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use formation_leader::pairs::ControllerKind;
use formation_sim::node::SimStats;
use formation_sim::report::Report;
use formation_sim::scenario::{Scenario, VisionMode};
use formation_wire::keys::{Fleet, Role, Who};
use formation_wire::msg::RobotId;
use formation_wire::protocol::StopEvent;
use serde::{Deserialize, Serialize};
use tokio::sync::watch;

use crate::ClockMode;
use crate::bus::{Bus, NetConfig, WireFormat};
use crate::hops::HopTrace;
use crate::host::HostAgent;
use crate::impair::{ImpairConfig, NetRules, check_matches_something, lockstep_unapplied};
use crate::leader::{LeaderAgent, LeaderOutcome};
use crate::monitor::Monitor;
use crate::robot::{RobotAgent, RobotOutcome};
use crate::sched::Sched;
use crate::sim::SimAgent;

/// `--safety on|off`: what keeps robots apart (the robots' safety filter and
/// a rejoin's governor), over the scenario's choice.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum SafetySwitch {
    /// Every robot filters its commands (where robots have a size and a
    /// sensor), and a follower that comes back rejoins through the governor.
    On,
    /// Neither.
    Off,
}

impl SafetySwitch {
    /// Sets `s`'s filter and governor as `switch` says, or leaves them.
    pub fn apply(switch: Option<SafetySwitch>, s: &mut Scenario) {
        if let Some(switch) = switch {
            s.set_safety(switch == SafetySwitch::On);
        }
    }
}

/// What every agent of a fleet must agree on.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FleetConfig {
    /// A built-in scenario (paper, paper-text, chain-N, wedge-N) or a TOML file.
    pub scenario: String,
    /// Replace the scenario's followers by Q generated ones (as `simulate --followers`).
    pub followers: Option<u64>,
    /// How the fleet's time advances.
    pub clock: ClockMode,
    /// With the realtime clock, an agent process's threads take the realtime
    /// class SCHED_RR (priority 10) where the host allows it (root,
    /// CAP_SYS_NICE or an rtprio limit), so that other work on a busy machine
    /// cannot hold a control loop past its period; `normal` keeps the ordinary class.
    #[serde(default)]
    pub sched: Sched,
    /// Payload format of everything this agent publishes.
    pub encoding: WireFormat,
    /// Lockstep: how long the sim waits for a robot (ms); the leader waits half
    /// of it for a tick's views. Agents that leave, or fall silent
    /// (--gone-after-misses), are not waited for, so this only bounds a stall.
    pub deadline_ms: u64,
    /// Lockstep: a robot whose liveliness token is up but that misses this
    /// many deadlines in a row is treated as gone (not waited for, halted,
    /// counted) until it answers again; 0 trusts tokens alone.
    pub gone_after_misses: u32,
    /// Cut the scenario to this many seconds (its schedule is kept).
    pub duration: Option<f64>,
    /// The robots' safety filter and a rejoin's governor, where the scenario
    /// gives robots a radius and a proximity sensor (default: the scenario's
    /// `[safety] enabled` and `rejoin`).
    pub safety: Option<SafetySwitch>,
    /// Where the bearings come from (default: the scenario's `[vision] mode`).
    #[serde(default)]
    pub vision: Option<VisionMode>,
    /// Run the scenario at this control period Tc (s) instead of its own: a
    /// fleet too large for its period keeps a longer one (the schedule is
    /// kept in seconds; the laws and the filter run at the new period).
    pub tc: Option<f64>,
    /// How long to wait for the other agents to come up (s).
    pub startup_s: u64,
    /// Injected network impairments (what every agent receives).
    pub impair: ImpairConfig,
    /// The sim also waits for these roles (`<fleet>/alive/<role>/0`) before the
    /// first tick, so that they miss nothing: `monitor`, `recorder`.
    pub await_roles: Vec<Role>,
    /// How the fleet's ROS 2 face and ROS 2 bases join a ROS 2 graph.
    #[serde(default)]
    pub ros2: crate::ros2::Ros2Config,
    /// Rules set by a program (a study) instead of the flags; in-process agents only.
    #[serde(skip)]
    pub rules: Option<NetRules>,
}

impl FleetConfig {
    /// The flags' defaults on `scenario`: what a program starts a fleet with.
    pub fn of(scenario: &str) -> FleetConfig {
        FleetConfig {
            scenario: scenario.to_string(),
            followers: None,
            clock: ClockMode::Lockstep,
            sched: Sched::Realtime,
            encoding: WireFormat::Bincode,
            deadline_ms: 5000,
            gone_after_misses: 3,
            duration: None,
            safety: None,
            vision: None,
            tc: None,
            startup_s: 30,
            impair: ImpairConfig::default(),
            await_roles: Vec::new(),
            ros2: crate::ros2::Ros2Config::default(),
            rules: None,
        }
    }

    /// The scenario, cut, at its period and with generated followers as asked.
    pub fn scenario(&self) -> Result<Scenario> {
        if self.ros2.leader_cmd_vel.is_some() && self.clock == ClockMode::Lockstep {
            bail!(
                "--leader-cmd-vel steers robot 0 from outside the fleet, which is no function \
                 of the seed: a lockstep run cannot take it; add --clock realtime"
            );
        }
        let s = formation_sim::registry::load(&self.scenario)?.retimed(self.duration, self.tc)?;
        let mut s = match self.followers {
            Some(q) => s.with_generated_followers(q as usize),
            None => s,
        };
        SafetySwitch::apply(self.safety, &mut s);
        Ok(s.with_vision(self.vision)?)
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
            None => NetRules::from_args(&self.impair)?,
        };
        check_matches_something(&rules, s.followers() + 1)?;
        Ok(rules)
    }
}

/// A duration in seconds > 0, as `--duration` takes it.
pub fn parse_duration_s(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(d) if d.is_finite() && d > 0.0 => Ok(d),
        _ => Err(format!("`{text}` is not a duration in seconds > 0")),
    }
}

/// Robot ids, in increasing order without repeats: written `3`, `1-50` or
/// `0,2,5-9`. A robot agent with several runs them all on one session.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "Vec<RobotId>", into = "Vec<RobotId>")]
pub struct RobotIds(Vec<RobotId>);

impl RobotIds {
    /// One robot.
    pub fn one(id: RobotId) -> RobotIds {
        RobotIds(vec![id])
    }

    /// `ids`, sorted, if there is at least one and none twice.
    pub fn new(mut ids: Vec<RobotId>) -> Result<RobotIds, String> {
        ids.sort_unstable();
        if ids.is_empty() {
            return Err("no robot id".to_string());
        }
        if let Some(w) = ids.windows(2).find(|w| w[0] == w[1]) {
            return Err(format!("robot {} is named twice", w[0]));
        }
        Ok(RobotIds(ids))
    }

    /// `3`, `1-50`, `0,2,5-9`.
    pub fn parse(text: &str) -> Result<RobotIds, String> {
        let bad = || format!("`{text}` is not robot ids: write 3, 1-50 or 0,2,5-9");
        let mut ids = Vec::new();
        for part in text.split(',') {
            let id = |t: &str| t.trim().parse::<RobotId>().map_err(|_| bad());
            match part.split_once('-') {
                Some((a, b)) => {
                    let (a, b) = (id(a)?, id(b)?);
                    if a > b {
                        return Err(bad());
                    }
                    ids.extend(a..=b);
                }
                None => ids.push(id(part)?),
            }
        }
        RobotIds::new(ids)
    }

    /// The ids, in order.
    pub fn ids(&self) -> &[RobotId] {
        &self.0
    }

    /// The smallest.
    pub fn first(&self) -> RobotId {
        self.0[0]
    }
}

impl TryFrom<Vec<RobotId>> for RobotIds {
    type Error = String;
    fn try_from(ids: Vec<RobotId>) -> Result<RobotIds, String> {
        RobotIds::new(ids)
    }
}

impl From<RobotIds> for Vec<RobotId> {
    fn from(ids: RobotIds) -> Vec<RobotId> {
        ids.0
    }
}

impl std::fmt::Display for RobotIds {
    /// Runs of consecutive ids as ranges: `0,2,5-9`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mut runs: Vec<(RobotId, RobotId)> = Vec::new();
        for &id in &self.0 {
            match runs.last_mut() {
                Some((_, end)) if *end + 1 == id => *end = id,
                _ => runs.push((id, id)),
            }
        }
        let text: Vec<String> = runs
            .iter()
            .map(|&(a, b)| {
                if a == b {
                    a.to_string()
                } else {
                    format!("{a}-{b}")
                }
            })
            .collect();
        write!(f, "{}", text.join(","))
    }
}

/// Who an agent is and what it runs.
#[derive(Clone, Debug)]
pub struct Part {
    /// What it runs.
    pub role: Role,
    /// A robot agent's robots (`0` for the other roles).
    pub ids: RobotIds,
    /// The leader's law (the monitor reports under it too).
    pub controller: ControllerKind,
    /// The sim's seed (the monitor reports under it too).
    pub seed: u64,
    /// A leader that starts as the hot standby of another.
    pub standby: bool,
}

impl Part {
    /// `sim`, `leader`, `standby`, `monitor`, `robot<id>` or `robots<ids>`:
    /// the agent's name in logs and reports.
    pub fn name(&self) -> String {
        if self.standby {
            return Role::Standby.to_string();
        }
        AgentConfig::named(&self.role, &self.ids)
    }

    /// Whether it is `who`: a standby leader is [`Role::Standby`], a robot
    /// agent robot `who.id` only when that is its one robot.
    pub fn is(&self, who: &Who) -> bool {
        match &who.role {
            Role::Standby => self.standby,
            Role::Robot => self.role == Role::Robot && self.ids.ids() == [who.id as RobotId],
            role => !self.standby && self.role == *role,
        }
    }
}

/// One agent's whole configuration: `formation agent`'s flags, or the data a
/// fleet hands a child process.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct AgentConfig {
    /// What the agent runs.
    pub role: Role,
    /// The robot's id (0 is the leader's body, followers are 1..=q), or several
    /// robots on one session: `1-50`, `0,2,5-9`.
    pub ids: RobotIds,
    /// The fleet: every key is under this prefix.
    pub fleet: String,
    /// The leader's control law.
    pub controller: ControllerKind,
    /// The sim's seed.
    pub seed: u64,
    /// The leader starts as a hot standby: it follows the leader's estimates
    /// and takes over, in a higher term, when the leader's token goes.
    #[serde(default)]
    pub standby: bool,
    /// Print this agent's figures as one JSON line on stdout when it ends.
    pub report: bool,
    /// What every agent of the fleet agrees on.
    pub fleet_config: FleetConfig,
    /// How this agent's session links.
    pub net: NetConfig,
}

impl AgentConfig {
    /// The name of the agent of `role` running `ids`: `sim`, `leader`,
    /// `monitor`, `robot<id>`, `robots<ids>` or `host<ids>`.
    pub fn named(role: &Role, ids: &RobotIds) -> String {
        match (role, ids.ids()) {
            (Role::Robot, [id]) => format!("robot{id}"),
            (Role::Robot, _) => format!("robots{ids}"),
            (Role::Host, _) => format!("host{ids}"),
            (role, _) => role.as_str().to_string(),
        }
    }

    /// Enters the scheduling class the agent asks for: first in `main`, as
    /// [`crate::sched::enter`] says.
    pub fn enter_sched(&self) -> crate::sched::Entered {
        let realtime = self.fleet_config.clock == ClockMode::Realtime;
        crate::sched::enter_and_say(self.fleet_config.sched, realtime)
    }

    /// Who this agent is.
    pub fn part(&self) -> Part {
        Part {
            role: self.role.clone(),
            ids: self.ids.clone(),
            controller: self.controller,
            seed: self.seed,
            standby: self.standby,
        }
    }
}

impl AgentReport {
    fn add_sim(&mut self, o: SimStats) {
        self.ticks = o.ticks;
        self.deadline_misses = o.deadline_misses;
        self.latency_us = o.latency_us;
        self.loop_s = o.loop_s;
        self.stalls = o.stalls;
        self.silenced = o.silenced;
    }

    fn add_robots(&mut self, o: RobotOutcome) {
        self.command_latency_us = o.latency_us;
        self.stops = o.stops;
        self.longest_gap_ms = o.longest_gap_ms;
        self.term_changes = o.term_changes;
        self.missed = o
            .missed
            .iter()
            .flat_map(|m| m.iter())
            .map(|(reason, n)| (reason.as_str().to_string(), n))
            .collect();
    }

    fn add_leader(&mut self, o: LeaderOutcome) {
        self.followers_lost = o.followers_lost;
        self.late_ticks = o.late_ticks;
    }
}

/// One agent's figures, as `--report` prints them.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct AgentReport {
    /// Its role's name ([`Role`]: `sim`, `leader`, `robot`, `monitor` or `host`).
    pub role: String,
    /// A robot agent's first robot.
    pub id: RobotId,
    /// Samples it refused, by reason.
    pub dropped: BTreeMap<String, u64>,
    /// The sim's ticks, or the ticks the monitor saw.
    pub ticks: u64,
    /// The sim's: see [`SimStats::deadline_misses`].
    pub deadline_misses: u64,
    /// The sim's: from a tick's camera frames to each wheel report of it (us).
    pub latency_us: Latencies,
    /// A robot's: from each camera frame's arrival to its tick's command (us).
    #[serde(default)]
    pub command_latency_us: Latencies,
    /// A robot's: each time it stopped for want of commands.
    #[serde(default)]
    pub stops: Vec<StopEvent>,
    /// A robot's: the longest wall time between two commands it took (ms).
    #[serde(default)]
    pub longest_gap_ms: f64,
    /// A robot's: how many times the term of its commands changed (takeovers).
    #[serde(default)]
    pub term_changes: u32,
    /// A robot's, where it renders its images: the robots its camera did
    /// not find, by reason.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub missed: BTreeMap<String, u64>,
    /// A leader's: how many times it held a follower for gone (and stopped
    /// commanding it) and so restarted its filter when it came back.
    #[serde(default)]
    pub followers_lost: u32,
    /// A leader's, in lockstep: ticks its nodes ran at their deadline
    /// without every view (see [`formation_wire::protocol::Notice::PastDeadline`]).
    #[serde(default)]
    pub late_ticks: u32,
    /// The agent's peak resident memory (kB; Linux only).
    #[serde(default)]
    pub peak_rss_kb: Option<u64>,
    /// Samples it published, by key relative to the fleet.
    #[serde(default)]
    pub sent: BTreeMap<String, u64>,
    /// Samples it did not put because no other session read the key then, by key.
    #[serde(default)]
    pub unread: BTreeMap<String, u64>,
    /// The sim's: wall time of the tick loop (s).
    #[serde(default)]
    pub loop_s: f64,
    /// The sim's: see [`SimStats::stalls`].
    #[serde(default)]
    pub stalls: u64,
    /// The sim's: see [`SimStats::silenced`].
    #[serde(default)]
    pub silenced: u64,
    /// The monitor's: the run's metrics, as `simulate --json`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub metrics: Option<serde_json::Value>,
}

/// What a part cannot run with, said before its session opens: a role no
/// agent has, flags for another role, robots the scenario does not have. The
/// injected impairments' rules, the unapplied ones warned of.
fn check_part(part: &Part, args: &FleetConfig, s: &Scenario) -> Result<NetRules> {
    let (role, ids, standby) = (&part.role, &part.ids, part.standby);
    if !Role::AGENTS.contains(role) {
        bail!(
            "`{role}` is no agent's role: an agent is one of {}",
            Role::AGENTS.map(|r| r.to_string()).join(", ")
        );
    }
    if standby && *role != Role::Leader {
        bail!(
            "--standby is for the leader agent, not the {}",
            role.as_str()
        );
    }
    if args.ros2.leader_cmd_vel.is_some() && *role == Role::Host {
        bail!(
            "--leader-cmd-vel steers the leader agent's robot 0: run the leader as its own \
             agent (not in a host agent or with --one-session)"
        );
    }
    if args.ros2.cmd_vel.is_some() && *role != Role::Robot {
        bail!(
            "--ros2-cmd-vel drives a ROS 2 base with a robot's commands: give it to \
             `formation agent robot --id I`, not the {}",
            role.as_str()
        );
    }
    let outside = ids.ids().iter().find(|id| **id as usize > s.followers());
    if let (Role::Robot | Role::Host, Some(id)) = (role, outside) {
        bail!(
            "robot {id} is not in the scenario: it has robots 0 to {}",
            s.followers()
        );
    }
    let rules = args.net_rules(s)?;
    if role.has_sim() && args.clock == ClockMode::Lockstep {
        let unapplied = lockstep_unapplied(&rules, s.followers() + 1);
        if !unapplied.is_empty() {
            tracing::warn!(
                "lockstep applies injected impairments to commands and views only; {} other keys stay unimpaired (use --clock realtime for those), e.g. {}",
                unapplied.len(),
                unapplied[0]
            );
        }
    }
    Ok(rules)
}

/// Runs one agent on a session of its own until its role's end of the run,
/// its drivers' hops recorded into `hops` if given.
pub async fn run_agent(
    part: Part,
    fleet: Fleet,
    args: FleetConfig,
    net: NetConfig,
    hops: Option<HopTrace>,
) -> Result<AgentReport> {
    let Part {
        ref role,
        ref ids,
        controller,
        seed,
        standby,
    } = part;
    let s = args.scenario()?;
    let rules = check_part(&part, &args, &s)?;
    // The monitor and the ROS 2 face observe: they are never impaired, and
    // as tools, with no flags they look for `formation run` on this host.
    let realtime = args.clock == ClockMode::Realtime;
    let observer = matches!(role, Role::Monitor | Role::Ros2);
    let rules = if observer { NetRules::none() } else { rules };
    let net = if observer { net.or_local()? } else { net };
    // A host of the whole fleet hands a lockstep tick's samples round inside
    // its node set; what it sends out (truth and estimates, some 960 samples a
    // tick at wedge-1000) is for observers, on no tick's chain, so batching
    // holds up no tick: 42 ms a tick there express, 17 ms batched (BENCHMARKS.md).
    let whole_fleet = *role == Role::Host && ids.ids().len() == s.followers() + 1;
    let bus = Bus::open(&net, fleet, args.encoding.into(), part.name())
        .await?
        .impaired(&rules, s.followers() + 1, realtime)
        .batched(realtime || whole_fleet)
        .traced(hops);
    let mut report = AgentReport {
        role: role.to_string(),
        id: ids.first(),
        ..AgentReport::default()
    };
    let sim = || SimAgent {
        bus: &bus,
        scenario: &s,
        seed,
        clock: args.clock,
        deadline: args.deadline(),
        gone_after_misses: args.gone_after_misses,
        startup: args.startup(),
        await_roles: args.await_roles.clone(),
    };
    let leader = || LeaderAgent {
        bus: &bus,
        scenario: &s,
        controller,
        clock: args.clock,
        deadline: args.deadline(),
        gone_after_misses: args.gone_after_misses,
        standby,
        ros2: (*role == Role::Leader).then_some(&args.ros2),
    };
    let robots = || RobotAgent {
        bus: &bus,
        scenario: &s,
        ids: ids.ids().to_vec(),
        clock: args.clock,
        startup: args.startup(),
        ros2: (*role == Role::Robot).then_some(&args.ros2),
    };
    let result = match role {
        Role::Sim => sim().run().await.map(|o| report.add_sim(o)),
        Role::Leader => leader().run().await.map(|o| report.add_leader(o)),
        Role::Robot => robots().run().await.map(|o| report.add_robots(o)),
        Role::Host => HostAgent {
            sim: sim(),
            leader: leader(),
            robots: robots(),
        }
        .run()
        .await
        .map(|(sim, robots, leader)| {
            report.add_sim(sim);
            report.add_robots(robots);
            report.add_leader(leader);
        }),
        Role::Ros2 => ros2_face(&bus, &s, &args.ros2).await,
        Role::Monitor => {
            let (_stop, never) = watch::channel(false);
            let run = (controller, seed);
            Monitor::collect(&bus, &s, run, false, crate::monitor::GRACE, false, never)
                .await
                .map(|m| {
                    let trace = m.trace();
                    report.metrics = Some(
                        Report {
                            scenario: s.name.clone(),
                            seeds: vec![seed],
                            controllers: vec![(controller, vec![trace.metrics()])],
                        }
                        .to_json(),
                    );
                    report.ticks = trace.ticks;
                })
        }
        other => unreachable!("checked first: {other} is an agent's role"),
    };
    report.dropped = bus.drops.snapshot();
    report.peak_rss_kb = super::peak_rss_kb();
    report.sent = bus.sent.lock().expect("not poisoned").clone();
    report.unread = bus.unread.lock().expect("not poisoned").clone();
    // The run is over: a slow goodbye (many sessions closing at once) is not a failure.
    if let Err(e) = bus.close().await {
        tracing::warn!("{e:#}");
    }
    result?;
    Ok(report)
}

/// The ROS 2 face of the fleet `bus` hears, until Ctrl-C or SIGTERM.
async fn ros2_face(
    bus: &Bus,
    s: &Scenario,
    args: &crate::ros2::Ros2Config,
) -> crate::error::Result<()> {
    use tokio::signal::unix::{SignalKind, signal};
    let ros = args.open().await?;
    let face = crate::ros2::start_face(&bus.session, &ros, s, &bus.fleet, args).await?;
    eprintln!(
        "ROS 2: node {} in domain {}, {} topics, via {}; Ctrl-C ends it",
        face.node(),
        args.domain,
        face.topics(),
        args.connect.join(", ")
    );
    let mut term = signal(SignalKind::terminate())
        .map_err(|e| crate::error::RuntimeError::Config(format!("cannot watch SIGTERM: {e}")))?;
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {}
        _ = term.recv() => {}
    }
    let stats = face.stop().await?;
    eprintln!(
        "ROS 2: {} messages published from {} fleet samples ({} dropped, {} undecodable)",
        stats.published, stats.samples, stats.dropped, stats.undecodable
    );
    if let Err(e) = crate::tools::close(ros, Duration::from_secs(5)).await {
        tracing::warn!("the ROS 2 session: {e}");
    }
    Ok(())
}

/// `formation agent`: one agent; its report as one JSON line with `--report`,
/// a monitor's metrics otherwise.
pub async fn agent(args: AgentConfig) -> Result<()> {
    let fleet = Fleet::new(&args.fleet)?;
    let report = run_agent(args.part(), fleet, args.fleet_config, args.net, None).await?;
    if args.report {
        println!("{}", serde_json::to_string(&report)?);
    } else if let Some(metrics) = &report.metrics {
        println!("{}", serde_json::to_string_pretty(metrics)?);
    }
    Ok(())
}

/// The environment variable that carries a child agent's whole configuration.
pub const AGENT_SPEC: &str = "FORMATION_AGENT_SPEC";

/// `formation spawned`: the agent whose configuration a fleet put in the
/// environment ([`AGENT_SPEC`]) as the JSON of [`AgentConfig`], not as an
/// argument list rebuilt by hand, so it cannot drift from the flags.
pub fn spawned() -> Result<AgentConfig> {
    let json = std::env::var(AGENT_SPEC).with_context(|| {
        format!("{AGENT_SPEC} is not set: `formation spawned` is started by run and chaos")
    })?;
    serde_json::from_str(&json)
        .with_context(|| format!("{AGENT_SPEC} is not an agent's configuration"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn robot_ids_parse_as_written_and_print_as_ranges() {
        let ids = RobotIds::parse("5-9,0,2").unwrap();
        assert_eq!(ids.ids(), &[0, 2, 5, 6, 7, 8, 9]);
        assert_eq!(ids.to_string(), "0,2,5-9");
        assert_eq!(RobotIds::parse(&ids.to_string()).unwrap(), ids);
        assert_eq!(RobotIds::parse("3").unwrap(), RobotIds::one(3));
        for bad in ["", "a", "3-1", "1,1", "1-", "70000"] {
            assert!(RobotIds::parse(bad).is_err(), "{bad:?}");
        }
        // As data for a child agent: a list, checked on the way back in.
        let json = serde_json::to_string(&ids).unwrap();
        assert_eq!(json, "[0,2,5,6,7,8,9]");
        assert!(serde_json::from_str::<RobotIds>("[1,1]").is_err());
        let part = Part {
            role: Role::Robot,
            ids,
            controller: ControllerKind::Switching,
            seed: 1,
            standby: false,
        };
        assert_eq!(part.name(), "robots0,2,5-9");
    }

    #[test]
    fn a_part_is_who_it_names_and_only_an_agents_role_runs() {
        let part = |role: Role, ids: &str, standby: bool| Part {
            role,
            ids: RobotIds::parse(ids).unwrap(),
            controller: ControllerKind::Switching,
            seed: 1,
            standby,
        };
        let standby = Who::new(Role::Standby, 0);
        assert!(part(Role::Robot, "2", false).is(&Who::robot(2)));
        assert!(!part(Role::Robot, "2", false).is(&Who::robot(1)));
        assert!(!part(Role::Robot, "1-2", false).is(&Who::robot(2)));
        assert!(part(Role::Leader, "0", false).is(&Who::leader()));
        assert!(!part(Role::Leader, "0", false).is(&standby));
        assert!(part(Role::Leader, "0", true).is(&standby));
        assert!(!part(Role::Leader, "0", true).is(&Who::leader()));
        assert!(part(Role::Sim, "0", false).is(&Who::sim()));
        assert_eq!(part(Role::Leader, "0", true).name(), "standby");

        let s = Scenario::paper();
        let args = FleetConfig::of("paper");
        let err = check_part(&part(Role::Watcher, "0", false), &args, &s).unwrap_err();
        assert_eq!(
            err.to_string(),
            "`watcher` is no agent's role: an agent is one of sim, leader, robot, monitor, host, ros2"
        );
        assert!(check_part(&part(Role::Robot, "0-2", false), &args, &s).is_ok());
        let outside = check_part(&part(Role::Robot, "3", false), &args, &s).unwrap_err();
        assert!(
            outside
                .to_string()
                .contains("robot 3 is not in the scenario")
        );
    }
}
