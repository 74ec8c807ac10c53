//! The flags of the runtime's options: clap's view of [`FleetConfig`],
//! [`AgentConfig`], [`NetConfig`], [`ImpairConfig`] and [`Ros2Config`], the
//! names of the runtime's choices, and the conversion into the runtime's own
//! types, which know nothing of clap.

use std::path::PathBuf;

use clap::builder::{PossibleValue, PossibleValuesParser, TypedValueParser};
use formation_leader::pairs::ControllerKind;
use formation_runtime::ClockMode;
use formation_runtime::bus::{NetConfig, SessionMode, WireFormat};
use formation_runtime::fleet::Topology;
use formation_runtime::fleet::agent::{
    AgentConfig, FleetConfig, RobotIds, SafetySwitch, parse_duration_s,
};
use formation_runtime::impair::{ImpairConfig, parse_duration, parse_probability};
use formation_runtime::ros2::{ROUTER, Ros2Config};
use formation_runtime::sched::Sched;
use formation_vision::camera::Model;
use formation_vision::config::VisionMode;
use formation_wire::keys::{DEFAULT_FLEET, Role};

/// A runtime enum as a flag's value: its name on the command line and the
/// help beside it.
pub trait Choice: Copy + Send + Sync + 'static {
    /// Every value, in the order the help lists them.
    const ALL: &'static [Self];
    /// The value as written.
    fn name(self) -> &'static str;
    /// One line for `--help`.
    fn help(self) -> &'static str;
}

/// The parser of a flag that takes one of `T`'s values.
pub fn choice<T: Choice>() -> impl TypedValueParser<Value = T> {
    let values = T::ALL
        .iter()
        .map(|c| PossibleValue::new(c.name()).help(c.help()));
    PossibleValuesParser::new(values).map(|name| {
        *T::ALL
            .iter()
            .find(|c| c.name() == name)
            .expect("one of the possible values")
    })
}

/// `Choice` for an enum: each value with its name and its help.
macro_rules! choices {
    ($t:ty { $($value:ident: $name:literal, $help:literal;)+ }) => {
        impl Choice for $t {
            const ALL: &'static [Self] = &[$(<$t>::$value),+];
            fn name(self) -> &'static str {
                match self {
                    $(<$t>::$value => $name,)+
                }
            }
            fn help(self) -> &'static str {
                match self {
                    $(<$t>::$value => $help,)+
                }
            }
        }
    };
}

choices!(ClockMode {
    Lockstep: "lockstep",
        "Tick k+1 only when every robot answered tick k (or a deadline passed): \
         deterministic, as fast as the machine allows";
    Realtime: "realtime", "Wall-clock ticks at Tc; commands apply when they arrive";
});

choices!(Sched {
    Realtime: "realtime",
        "With the realtime clock, SCHED_RR where the host allows it; \
         the ordinary class otherwise (said once in the log)";
    Normal: "normal", "The ordinary class, whatever the clock";
});

choices!(WireFormat {
    Bincode: "bincode", "Version byte + bincode 2 (compact, the default)";
    Json: "json", "Plain JSON, readable by generic Zenoh tools";
});

choices!(SessionMode {
    Peer: "peer", "Links directly to other peers (no router needed)";
    Client: "client", "Joins one router, which routes for it";
    Router: "router", "Routes for its clients and other routers";
});

choices!(SafetySwitch {
    On: "on",
        "Every robot filters its commands (where robots have a size and a sensor), \
         and a follower that comes back rejoins through the governor";
    Off: "off", "Neither";
});

choices!(Topology {
    Auto: "auto", "Star above 10 followers or when the sim awaits an outside agent";
    Mesh: "mesh",
        "Peers, linked directly after gossip: one hop less, but the links grow with \
         the square of the agents";
    Star: "star", "The monitor's session routes and every agent is its client, one link each";
});

choices!(VisionMode {
    Ideal: "ideal", "The geometry of the true poses plus the scenario's [noise]: the paper's simulation";
    Rendered: "rendered",
        "Each robot renders its camera's image of the others and finds them in it by their colours";
});

choices!(Model {
    Strip: "strip", "Equirectangular: the column is the bearing";
    Ring: "ring",
        "Central catadioptric: the bearing is the angle around the image centre, whatever the mirror";
});

/// `formation agent ROLE`, one of [`Role::AGENTS`].
pub fn agent_role_parser() -> impl TypedValueParser<Value = Role> {
    let about = |role: &Role| match role {
        Role::Sim => "The world",
        Role::Leader => "The leader: estimates and commands",
        Role::Robot => "A robot, the leader's body (id 0) or a follower",
        Role::Monitor => {
            "Collects truth and estimates and prints the run's metrics as `simulate --json`"
        }
        Role::Host => {
            "The sim, the leader nodes and the robots of `--id` on one session: a fleet on one host, its nodes talking inside one process"
        }
        Role::Ros2 => {
            "The fleet's ROS 2 face: what it hears of the fleet as ROS 2 topics (docs/ros2.md), until Ctrl-C"
        }
        _ => "",
    };
    let values = Role::AGENTS.map(|r| {
        PossibleValue::new(r.static_name().expect("an agent's role has a name")).help(about(&r))
    });
    PossibleValuesParser::new(values).map(|name| name.parse().expect("one of the possible values"))
}

/// `--controller LAW`, one of [`ControllerKind::ALL`].
pub fn controller_parser() -> impl TypedValueParser<Value = ControllerKind> {
    PossibleValuesParser::new(ControllerKind::ALL.map(|c| c.as_str()))
        .map(|name| ControllerKind::parse(&name).expect("one of the possible values"))
}

/// What every agent of a fleet must agree on.
#[derive(clap::Args, Clone, Debug)]
pub struct FleetFlags {
    /// A built-in scenario (paper, paper-text, chain-N, wedge-N) or a TOML file.
    #[arg(long, default_value = "paper")]
    pub scenario: String,
    /// Replace the scenario's followers by Q generated ones (as `simulate --followers`).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=10_000))]
    pub followers: Option<u64>,
    /// How the fleet's time advances.
    #[arg(long, value_parser = choice::<ClockMode>(), default_value = "lockstep")]
    pub clock: ClockMode,
    /// With the realtime clock, an agent process's threads take the realtime
    /// class SCHED_RR (priority 10) where the host allows it (root,
    /// CAP_SYS_NICE or an rtprio limit), so that other work on a busy machine
    /// cannot hold a control loop past its period; `normal` keeps the ordinary class.
    #[arg(long, value_parser = choice::<Sched>(), default_value = "realtime")]
    pub sched: Sched,
    /// Payload format of everything this agent publishes.
    #[arg(long, value_parser = choice::<WireFormat>(), default_value = "bincode")]
    pub encoding: WireFormat,
    /// Lockstep: how long the sim waits for a robot (ms); the leader waits half
    /// of it for a tick's views. Agents that leave, or fall silent
    /// (--gone-after-misses), are not waited for, so this only bounds a stall.
    #[arg(long, default_value_t = 5000, value_parser = clap::value_parser!(u64).range(1..=600_000))]
    pub deadline_ms: u64,
    /// Lockstep: a robot whose liveliness token is up but that misses this
    /// many deadlines in a row is treated as gone (not waited for, halted,
    /// counted) until it answers again; 0 trusts tokens alone.
    #[arg(long, default_value_t = 3)]
    pub gone_after_misses: u32,
    /// Cut the scenario to this many seconds (its schedule is kept).
    #[arg(long, value_parser = parse_duration_s)]
    pub duration: Option<f64>,
    /// The robots' safety filter and a rejoin's governor, where the scenario
    /// gives robots a radius and a proximity sensor (default: the scenario's
    /// `[safety] enabled` and `rejoin`).
    #[arg(long, value_parser = choice::<SafetySwitch>())]
    pub safety: Option<SafetySwitch>,
    /// Where the bearings come from (default: the scenario's `[vision] mode`,
    /// `ideal` in every built-in one).
    #[arg(long, value_parser = choice::<VisionMode>())]
    pub vision: Option<VisionMode>,
    /// Run the scenario at this control period Tc (s) instead of its own: a
    /// fleet too large for its period keeps a longer one (the schedule is
    /// kept in seconds; the laws and the filter run at the new period).
    #[arg(long, value_parser = parse_duration_s)]
    pub tc: Option<f64>,
    /// How long to wait for the other agents to come up (s).
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u64).range(1..=3600))]
    pub startup_s: u64,
    /// Injected network impairments (what every agent receives).
    #[command(flatten)]
    pub impair: ImpairFlags,
    /// The sim also waits for these roles (`<fleet>/alive/<role>/0`) before the
    /// first tick, so that they miss nothing: `monitor`, `recorder`.
    #[arg(long = "await", value_name = "ROLE")]
    pub await_roles: Vec<Role>,
    /// How the fleet's ROS 2 face and ROS 2 bases join a ROS 2 graph.
    #[command(flatten)]
    pub ros2: Ros2Flags,
}

/// `formation agent`'s flags.
#[derive(clap::Args, Clone, Debug)]
pub struct AgentFlags {
    /// What the agent runs.
    #[arg(value_parser = agent_role_parser())]
    pub role: Role,
    /// The robot's id (0 is the leader's body, followers are 1..=q), or several
    /// robots on one session: `1-50`, `0,2,5-9`.
    #[arg(long = "id", value_name = "IDS", value_parser = RobotIds::parse, default_value = "0")]
    pub ids: RobotIds,
    /// The fleet: every key is under this prefix.
    #[arg(long, default_value = DEFAULT_FLEET)]
    pub fleet: String,
    /// The leader's control law.
    #[arg(long, value_parser = controller_parser(), default_value = "switching")]
    pub controller: ControllerKind,
    /// The sim's seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The leader starts as a hot standby: it follows the leader's estimates
    /// and takes over, in a higher term, when the leader's token goes.
    #[arg(long)]
    pub standby: bool,
    /// Print this agent's figures as one JSON line on stdout when it ends.
    #[arg(long)]
    pub report: bool,
    /// What every agent of the fleet agrees on.
    #[command(flatten)]
    pub fleet_flags: FleetFlags,
    /// How this agent's session links.
    #[command(flatten)]
    pub net: NetFlags,
}

/// The Zenoh options every agent takes, after zenoh's own examples.
#[derive(clap::Args, Clone, Debug)]
pub struct NetFlags {
    /// A Zenoh JSON5 configuration file; the flags below override it.
    #[arg(long)]
    pub zenoh_config: Option<PathBuf>,
    /// Zenoh mode: peer (default, no router needed) or client (of a router, for
    /// fleets across hosts: with --connect tcp/<router>:7447).
    #[arg(long, value_parser = choice::<SessionMode>())]
    pub mode: Option<SessionMode>,
    /// Endpoints to connect to, e.g. tcp/192.168.1.2:7447.
    #[arg(long)]
    pub connect: Vec<String>,
    /// Endpoints to listen on (default tcp/127.0.0.1:0, any free port on loopback).
    #[arg(long)]
    pub listen: Vec<String>,
    /// Turn multicast scouting off (it is off unless a config file turns it on).
    #[arg(long)]
    pub no_multicast_scouting: bool,
    /// User name for a router with user/password authentication (deploy/secure/).
    #[arg(long, requires = "password")]
    pub user: Option<String>,
    /// Password of --user (or the environment variable, which `ps` does not show).
    #[arg(
        long,
        env = "FORMATION_ZENOH_PASSWORD",
        hide_env_values = true,
        requires = "user"
    )]
    pub password: Option<String>,
    /// A file of one `user:password` line (`formation secure init` writes one
    /// per agent, mode 0600), instead of --user and --password.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["user", "password"])]
    pub credentials: Option<PathBuf>,
    /// TLS (`tls/host:port` endpoints): the certificate authority that signed the
    /// router's certificate (PEM).
    #[arg(long, value_name = "PEM")]
    pub tls_ca: Option<PathBuf>,
    /// TLS: this node's certificate (PEM), to listen on `tls/` endpoints.
    #[arg(long, value_name = "PEM", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// TLS: the private key of --tls-cert (PEM).
    #[arg(long, value_name = "PEM", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// Mutual TLS: this node's client certificate (PEM), which a router that
    /// asks for one checks (`formation secure init --tls`).
    #[arg(long, value_name = "PEM", requires = "tls_client_key")]
    pub tls_client_cert: Option<PathBuf>,
    /// Mutual TLS: the private key of --tls-client-cert (PEM).
    #[arg(long, value_name = "PEM", requires = "tls_client_cert")]
    pub tls_client_key: Option<PathBuf>,
    /// How long this session may go silent before the other end drops it,
    /// and its liveliness tokens with it (ms; Zenoh's default is 10 000). A
    /// standby leader takes over about this long after its leader is cut
    /// off; the session sends keep-alives four times as often.
    #[arg(long, value_parser = clap::value_parser!(u64).range(200..=600_000))]
    pub lease_ms: Option<u64>,
}

/// The impairment flags every agent takes; they apply to every key that no
/// rule of `--net-rules` matches.
#[derive(clap::Args, Clone, Debug)]
pub struct ImpairFlags {
    /// Delay every received sample by this much, e.g. 20ms or 0.05s.
    #[arg(long, value_name = "DURATION", value_parser = parse_duration)]
    pub net_delay: Option<f64>,
    /// Add a uniform draw in [-jitter, +jitter] to each delay (clipped at 0).
    #[arg(long, value_name = "DURATION", value_parser = parse_duration)]
    pub net_jitter: Option<f64>,
    /// Lose this share of samples: 0.05 or 5%.
    #[arg(long, value_name = "P", value_parser = parse_probability)]
    pub net_loss: Option<f64>,
    /// Deliver this share of samples twice: 0.01 or 1%.
    #[arg(long, value_name = "P", value_parser = parse_probability)]
    pub net_duplicate: Option<f64>,
    /// Seed of the impairment draws (one stream per key).
    #[arg(long, value_name = "N")]
    pub net_seed: Option<u64>,
    /// A TOML file of per-key rules: `[[rule]] key = "robot/2/cmd"`, `delay = "30ms"`,
    /// `jitter`, `loss`, `duplicate`; the first rule whose key expression matches wins.
    #[arg(long, value_name = "FILE")]
    pub net_rules: Option<PathBuf>,
}

/// How a fleet's agents join a ROS 2 graph.
#[derive(clap::Args, Clone, Debug)]
pub struct Ros2Flags {
    /// The ROS 2 domain (ROS_DOMAIN_ID) of the topics.
    #[arg(
        id = "ros2_domain",
        long = "domain",
        env = "ROS_DOMAIN_ID",
        default_value_t = 0
    )]
    pub domain: u32,
    /// The ROS 2 namespace of the fleet's topics (default: the root);
    /// `/tf` and `/clock` stay global.
    #[arg(
        id = "ros2_namespace",
        long = "namespace",
        value_name = "NS",
        default_value = ""
    )]
    pub namespace: String,
    /// A robot agent (one --id): send every command the robot applies to
    /// this ROS 2 base's velocity topic, e.g. `/cmd_vel`, as
    /// geometry_msgs/TwistStamped (Jazzy's bases, a TurtleBot 4), zero when
    /// the commands stop.
    #[arg(id = "ros2_cmd_vel", long = "ros2-cmd-vel", value_name = "TOPIC")]
    pub cmd_vel: Option<String>,
    /// With --ros2-cmd-vel: geometry_msgs/Twist instead, for older bases.
    #[arg(long, requires = "ros2_cmd_vel", conflicts_with = "twist_stamped")]
    pub twist: bool,
    /// With --ros2-cmd-vel: geometry_msgs/TwistStamped (the default).
    #[arg(long, requires = "ros2_cmd_vel")]
    pub twist_stamped: bool,
    /// The leader agent, on the wall clock: robot 0 takes its velocity from
    /// this ROS 2 topic (geometry_msgs/Twist or TwistStamped, e.g. from
    /// teleop_twist_keyboard) instead of the scenario's schedule, clipped to
    /// its limits, and stops when none came for half a second.
    #[arg(id = "leader_cmd_vel", long = "leader-cmd-vel", value_name = "TOPIC")]
    pub leader_cmd_vel: Option<String>,
    /// Where the ROS 2 graph is: rmw_zenoh's router (or any of its peers).
    #[arg(id = "ros2_connect", long = "ros2-connect", value_name = "ENDPOINT", default_value = ROUTER)]
    pub connect: Vec<String>,
}

impl From<FleetFlags> for FleetConfig {
    fn from(f: FleetFlags) -> FleetConfig {
        FleetConfig {
            scenario: f.scenario,
            followers: f.followers,
            clock: f.clock,
            sched: f.sched,
            encoding: f.encoding,
            deadline_ms: f.deadline_ms,
            gone_after_misses: f.gone_after_misses,
            duration: f.duration,
            safety: f.safety,
            vision: f.vision,
            tc: f.tc,
            startup_s: f.startup_s,
            impair: f.impair.into(),
            await_roles: f.await_roles,
            ros2: f.ros2.into(),
            rules: None,
        }
    }
}

impl From<AgentFlags> for AgentConfig {
    fn from(f: AgentFlags) -> AgentConfig {
        AgentConfig {
            role: f.role,
            ids: f.ids,
            fleet: f.fleet,
            controller: f.controller,
            seed: f.seed,
            standby: f.standby,
            report: f.report,
            fleet_config: f.fleet_flags.into(),
            net: f.net.into(),
        }
    }
}

impl From<NetFlags> for NetConfig {
    fn from(f: NetFlags) -> NetConfig {
        NetConfig {
            zenoh_config: f.zenoh_config,
            mode: f.mode,
            connect: f.connect,
            listen: f.listen,
            no_multicast_scouting: f.no_multicast_scouting,
            user: f.user,
            password: f.password,
            credentials: f.credentials,
            tls_ca: f.tls_ca,
            tls_cert: f.tls_cert,
            tls_key: f.tls_key,
            tls_client_cert: f.tls_client_cert,
            tls_client_key: f.tls_client_key,
            lease_ms: f.lease_ms,
        }
    }
}

impl From<ImpairFlags> for ImpairConfig {
    fn from(f: ImpairFlags) -> ImpairConfig {
        ImpairConfig {
            net_delay: f.net_delay,
            net_jitter: f.net_jitter,
            net_loss: f.net_loss,
            net_duplicate: f.net_duplicate,
            net_seed: f.net_seed,
            net_rules: f.net_rules,
        }
    }
}

impl From<Ros2Flags> for Ros2Config {
    fn from(f: Ros2Flags) -> Ros2Config {
        Ros2Config {
            domain: f.domain,
            namespace: f.namespace,
            cmd_vel: f.cmd_vel,
            // clap refuses both; --twist-stamped only says the default aloud.
            twist: f.twist && !f.twist_stamped,
            leader_cmd_vel: f.leader_cmd_vel,
            connect: f.connect,
        }
    }
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;

    #[derive(Parser)]
    #[command(no_binary_name = true)]
    struct Agent {
        #[command(flatten)]
        agent: AgentFlags,
    }

    fn agent(words: &[&str]) -> AgentConfig {
        Agent::try_parse_from(words).unwrap().agent.into()
    }

    #[test]
    fn the_flags_defaults_are_the_runtimes() {
        let a = agent(&["sim"]);
        fn json(v: &impl serde::Serialize) -> serde_json::Value {
            serde_json::to_value(v).unwrap()
        }
        assert_eq!(
            json(&a.fleet_config),
            json(&FleetConfig::of("paper")),
            "`formation agent` with no flags runs FleetConfig::of's fleet"
        );
        assert_eq!(json(&a.net), json(&NetConfig::default()));
    }

    #[test]
    fn every_choice_parses_back_to_itself() {
        fn check<T: Choice + PartialEq + std::fmt::Debug>() {
            for &c in T::ALL {
                let parsed = choice::<T>()
                    .parse_ref(
                        &clap::Command::new("t"),
                        None,
                        std::ffi::OsStr::new(c.name()),
                    )
                    .unwrap();
                assert_eq!(parsed, c);
                assert!(!c.help().is_empty());
            }
        }
        check::<ClockMode>();
        check::<Sched>();
        check::<WireFormat>();
        check::<SessionMode>();
        check::<SafetySwitch>();
        check::<Topology>();
        check::<VisionMode>();
        check::<Model>();
    }

    #[test]
    fn flags_reach_the_runtime_types() {
        let a = agent(&[
            "robot",
            "--id",
            "2-4",
            "--clock",
            "realtime",
            "--sched",
            "normal",
            "--safety",
            "off",
            "--vision",
            "rendered",
            "--mode",
            "client",
            "--net-loss",
            "5%",
            "--ros2-cmd-vel",
            "/cmd_vel",
            "--twist",
        ]);
        assert_eq!(a.role, Role::Robot);
        assert_eq!(a.ids.ids(), [2, 3, 4]);
        let f = &a.fleet_config;
        assert_eq!(
            (f.clock, f.sched, f.safety),
            (ClockMode::Realtime, Sched::Normal, Some(SafetySwitch::Off))
        );
        assert_eq!(f.vision, Some(VisionMode::Rendered));
        assert_eq!(a.net.mode, Some(SessionMode::Client));
        assert_eq!(f.impair.net_loss, Some(0.05));
        assert_eq!(f.ros2.cmd_vel.as_deref(), Some("/cmd_vel"));
        assert!(f.ros2.twist);
    }
}
