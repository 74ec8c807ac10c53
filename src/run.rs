//! `formation run`: every agent of a scenario, each with its own Zenoh
//! session, as tasks or child processes, plus a monitor that ends with the
//! metrics of `simulate` (the fleet orchestrator is [`formation_runtime::fleet`]).

use std::path::PathBuf;
use std::time::Duration;

use formation_viz::logs::LogTap;

use crate::output::MetricsOutput;
use formation_viz::playback::{Account, count_by_key};

use anyhow::{Context, Result};
use formation_leader::pairs::ControllerKind;
use formation_runtime::ClockMode;
use formation_runtime::bus::NetConfig;
use formation_runtime::fleet::agent::FleetConfig;
use formation_runtime::fleet::process::{Logs, Proc, Signal};
use formation_runtime::fleet::{
    Finished, FleetPlan, Hub, Launch, LiveFleet, LocalHub, RuntimeFigures, Topology, fleet_of,
};
use formation_runtime::hops::{Event, HopTrace, TickChains};
use formation_sim::report::Report;
use formation_wire::keys::Role;

use crate::flags::{FleetFlags, choice};

#[derive(clap::Args)]
pub struct RunArgs {
    /// The controller to run; by default standard and switching, one after the other.
    #[arg(long, value_parser = crate::output::controllers_parser())]
    controller: Option<crate::output::Controllers>,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[command(flatten)]
    output: MetricsOutput,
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
    fleet_flags: FleetFlags,
    /// How the agents' sessions link: mesh (peers, direct links), star (clients
    /// of the monitor's session as a router), or auto: star above 10 followers
    /// or when the sim awaits an outside agent (`--await`).
    #[arg(long, value_parser = choice::<Topology>(), default_value = "auto")]
    topology: Topology,
    /// Robots per agent session: 1 gives each robot its own session, as on
    /// separate hosts; more puts their nodes on one session (one process with
    /// --processes), which a large fleet on one machine needs.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    robots_per_session: u64,
    /// Every node of the fleet (sim, leader nodes, robots) on one session, one
    /// agent: on one host they talk inside the process, and Zenoh carries only
    /// what other sessions (the monitor, tools) read. The way to run a large
    /// fleet on one machine in real time.
    #[arg(long, conflicts_with = "robots_per_session")]
    one_session: bool,
    /// Start a hot-standby leader agent beside the leader: it follows the
    /// leader's estimates and takes over, in a higher term, if the leader goes.
    #[arg(long, conflicts_with = "one_session")]
    standby_leader: bool,
    /// Record the fleet's traffic to this MCAP file (a `formation record`
    /// process, which the sim waits for) and say, key by key, how much of what
    /// the agents published it holds. With several controllers, one file
    /// each: FILE's name with `-<controller>` before its extension.
    #[arg(long, value_name = "FILE")]
    record: Option<PathBuf>,
    /// Serve a live watch to the Foxglove app on this address (default
    /// 127.0.0.1:8765; open the app, "Open connection", ws://ADDR, and load
    /// docs/foxglove-layout.json, or the layout `formation watch --layout`
    /// writes for a larger fleet).
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = formation_viz::DEFAULT_ADDR)]
    foxglove: Option<String>,
    #[command(flatten)]
    display: crate::watch::DisplayArgs,
    /// Show the fleet to ROS 2 (rmw_zenoh): each robot's pose, command and
    /// estimate, /tf and rviz2 markers, on the graph of --ros2-connect
    /// (docs/ros2.md). It only reads: a lockstep run stays its offline run.
    #[arg(long)]
    ros2: bool,
    /// Trace every sample's way through the agents' drivers (when Zenoh had
    /// it, on which thread, when the driver woke, when the node was done,
    /// each put) to this file, one JSON object a line, and print where each
    /// lockstep tick's time went, hop by hop and stage by stage. With several
    /// controllers, one file each, as `--record`.
    #[arg(long, value_name = "FILE", conflicts_with = "processes")]
    trace_hops: Option<PathBuf>,
}

impl RunArgs {
    /// What every agent of the fleet agrees on, as the runtime takes it.
    fn fleet_config(&self) -> FleetConfig {
        self.fleet_flags.clone().into()
    }
}

/// The ROS 2 face of `fleet`, on the tools' peer of the hub and the ROS 2
/// graph's session; where ROS 2 users find it, said.
async fn start_face(
    sessions: &[formation_runtime::tools::Session; 2],
    s: &formation_sim::scenario::Scenario,
    fleet: &formation_wire::keys::Fleet,
    args: &formation_runtime::ros2::Ros2Config,
) -> Result<formation_runtime::ros2::RunningFace> {
    let [tools, ros] = sessions;
    let face = formation_runtime::ros2::start_face(tools, ros, s, fleet, args).await?;
    eprintln!(
        "ROS 2: node {} in domain {} with {} topics, via {} (ros2 topic list; docs/ros2.md)",
        face.node(),
        args.domain,
        face.topics(),
        args.connect.join(", ")
    );
    Ok(face)
}

/// Enters the agents' scheduling class where they are this process's tasks:
/// first in `main`, before any thread is made ([`formation_runtime::sched`]).
pub fn enter_sched(args: &RunArgs) {
    if !args.processes {
        let realtime = args.fleet_flags.clock == ClockMode::Realtime;
        formation_runtime::sched::enter_and_say(args.fleet_flags.sched, realtime);
    }
}

pub async fn run(args: RunArgs, logs: LogTap) -> Result<()> {
    let config = args.fleet_config();
    if config.ros2.cmd_vel.is_some() {
        anyhow::bail!(
            "--ros2-cmd-vel drives one ROS 2 base with one robot's commands: run that robot \
             as `formation agent robot --id I --ros2-cmd-vel TOPIC` beside the others"
        );
    }
    let s = config.scenario()?;
    args.display.pace()?;
    // A bad rules file is one error before any fleet starts.
    config.net_rules(&s)?;
    let launch = if args.processes {
        Launch::Processes {
            exe: std::env::current_exe().context("cannot find the formation executable")?,
            logs: Logs::Inherit,
        }
    } else {
        Launch::Tasks
    };
    let hub = LocalHub::open().await?;
    let mut notice = Some(hub.notice());
    // The watch and the ROS 2 face join the hub as a tool would, on one peer
    // session, which links to the fleet's peers itself (the hub routes only
    // what routers and clients send).
    let tools = match args.foxglove.is_some() || args.ros2 {
        true => Some(
            NetConfig {
                connect: vec![hub.endpoint.clone()],
                ..NetConfig::default()
            }
            .open()
            .await?,
        ),
        false => None,
    };
    let view = match (&args.foxglove, &tools) {
        (Some(addr), Some(session)) => {
            Some(crate::watch::start(addr, &s, None, session, &logs, args.display).await?)
        }
        _ => None,
    };
    let ros2 = match (args.ros2, &tools) {
        (true, Some(tools)) => Some([tools.clone(), config.ros2.open().await?]),
        _ => None,
    };
    let mut traces = Vec::new();
    let mut metrics = Vec::new();
    let mut figures = Vec::new();
    let mut accounts = Vec::new();
    let controllers = crate::output::controllers(args.controller);
    for c in controllers.iter().copied() {
        let recording = args.record.as_ref().map(|path| {
            if controllers.len() > 1 {
                suffixed(path, c.as_str())
            } else {
                path.clone()
            }
        });
        let on = OneLaw {
            hub: &hub.endpoint,
            launch: &launch,
            ros2: ros2.as_ref(),
            recording,
            hops: args.trace_hops.as_ref().map(|_| HopTrace::new()),
        };
        let hops = on.hops.clone();
        let (finished, fig, account) = run_law(&args, &s, c, on, &mut notice).await?;
        if let (Some(path), Some(hops)) = (&args.trace_hops, hops) {
            let path = match controllers.len() {
                1 => path.clone(),
                _ => suffixed(path, c.as_str()),
            };
            write_hops(&path, c, &hops.take())?;
        }
        accounts.extend(account);
        let trace = finished.trace();
        metrics.push((c, vec![finished.metrics(trace)]));
        if args.output.out.is_some() {
            traces.push(trace.clone());
        }
        figures.push(fig);
    }
    if let Some(view) = view {
        eprintln!("{}", crate::watch::stop(view).await?);
    }
    let ros = ros2.map(|[_, ros]| ros);
    for session in [tools, ros].into_iter().flatten() {
        if let Err(e) = session.close().await {
            tracing::warn!("closing the view's or the ROS 2 face's session: {e}");
        }
    }
    if let Err(e) = hub.session.close().await {
        tracing::warn!("closing the local hub: {e}");
    }
    let report = Report {
        scenario: s.name.clone(),
        seeds: vec![args.seed],
        controllers: metrics,
    };
    let json = serde_json::to_string_pretty(&report.to_json()).expect("metrics serialise");
    let runtime = serde_json::to_string_pretty(&figures).expect("figures serialise");
    if let Some(dir) = &args.output.out {
        for t in &traces {
            crate::output::write_traces(dir, t, false)?;
        }
        crate::output::write_files(
            dir,
            &[
                ("metrics.json", &format!("{json}\n")),
                ("runtime.json", &format!("{runtime}\n")),
            ],
        )?;
    }
    let runtime_table = runtime_table(&figures, &accounts);
    if args.output.json {
        println!("{json}");
        eprint!("{runtime_table}");
    } else {
        print!("{}", report.table_for(&s, args.output.per_follower));
        print!("\n{runtime_table}\n{}", report.summary());
    }
    Ok(())
}

/// A law's recording: where, and what it holds of what the fleet sent.
type LawRecording = (ControllerKind, PathBuf, Account);

/// Where one law's fleet of `formation run` starts: the local hub, how the
/// agents launch, the ROS 2 face's sessions, the recording.
struct OneLaw<'a> {
    hub: &'a str,
    launch: &'a Launch,
    ros2: Option<&'a [formation_runtime::tools::Session; 2]>,
    recording: Option<PathBuf>,
    hops: Option<HopTrace>,
}

/// One law's fleet, from its start to its end, with its face and its
/// recorder: what it gave, and what its recording holds of what was sent.
async fn run_law(
    args: &RunArgs,
    s: &formation_sim::scenario::Scenario,
    c: ControllerKind,
    on: OneLaw<'_>,
    notice: &mut Option<String>,
) -> Result<(Finished, RuntimeFigures, Option<LawRecording>)> {
    let recording = on.recording;
    let fleet = fleet_of(c, "")?;
    let mut fleet_config = args.fleet_config();
    if recording.is_some() {
        fleet_config.await_roles.push(Role::Recorder);
    }
    // The face hears the whole run: the sim waits for it.
    let face = match on.ros2 {
        Some(r) => {
            fleet_config.await_roles.push(Role::Ros2);
            Some(start_face(r, s, &fleet, &fleet_config.ros2).await?)
        }
        None => None,
    };
    let fleet_name = fleet.name().to_string();
    let mut plan = FleetPlan::new(fleet, fleet_config, c, args.seed);
    plan.hub = Hub::Monitor {
        topology: args.topology,
        listen: args.listen.clone(),
        connect: args
            .connect
            .iter()
            .cloned()
            .chain([on.hub.to_string()])
            .collect(),
    };
    plan.launch = on.launch.clone();
    plan.robots_per_session = args.robots_per_session as usize;
    plan.one_session = args.one_session;
    plan.standby_leader = args.standby_leader;
    plan.status = true;
    plan.keep_series = args.output.out.is_some();
    plan.hops = on.hops;
    let live = LiveFleet::start(plan).await?;
    // Said once the fleet is up: a run that cannot start says only why.
    if let Some(n) = notice.take() {
        eprintln!("{n}");
    }
    let mut recorder = match &recording {
        Some(path) => Some(start_recorder(path, &fleet_name, on.hub)?),
        None => None,
    };
    let finished = live.finish().await?;
    if let Some(face) = face {
        let topics = face.topics();
        let stats = face.stop().await?;
        eprintln!(
            "ROS 2: {} messages on {topics} topics from {} fleet samples ({} dropped)",
            stats.published, stats.samples, stats.dropped
        );
    }
    let mut account = None;
    if let (Some(path), Some(mut proc)) = (&recording, recorder.take()) {
        // SIGTERM: the recorder drains its queue and ends the file cleanly.
        proc.signal(Signal::SIGTERM)?;
        proc.wait_exit(Duration::from_secs(60))?;
        let recorded = count_by_key(std::slice::from_ref(path), &fleet_name)?;
        account = Some((c, path.clone(), Account::of(&finished.sent(), &recorded)));
    }
    let fig = finished.figures();
    if args.fleet_flags.clock == ClockMode::Realtime {
        let robots = finished.scenario.followers() + 1;
        if let Some(warning) = fig.overload(robots, finished.scenario.tc, args.one_session) {
            eprintln!("{warning}");
        }
    } else if let Some(warning) = fig.lockstep_drift(args.fleet_flags.deadline_ms) {
        eprintln!("{warning}");
    }
    Ok((finished, fig, account))
}

/// The runtime's figures of each law, and what each recording holds.
fn runtime_table(figures: &[RuntimeFigures], accounts: &[LawRecording]) -> String {
    let mut runtime_table = String::from("runtime over Zenoh\n");
    for f in figures {
        runtime_table += &format!(
            "  {:<10} ticks {} in {:.2} s, deadline misses {}, dropped {:?}, camera-to-wheels latency p50 {} us, p99 {} us, max {} us, peak RSS {}\n",
            f.controller,
            f.ticks,
            f.wall_s,
            f.deadline_misses,
            f.dropped,
            f.latency_us.p50,
            f.latency_us.p99,
            f.latency_us.max,
            f.peak_rss_kb.map_or("unknown".to_string(), |kb| format!(
                "{:.1} MiB",
                kb as f64 / 1024.0
            ))
        );
        // Only when something happened: a clean run's line stays as it was.
        if !f.stops.is_empty() || f.stalls > 0 || f.silenced > 0 {
            runtime_table += &format!(
                "  {:<10} robot stops for want of commands {}, sim stalls {}, robots fallen silent {}\n",
                "",
                f.stops.len(),
                f.stalls,
                f.silenced
            );
        }
        if f.takeovers > 0 || f.refused_old_term > 0 {
            runtime_table += &format!(
                "  {:<10} leader takeovers {}, longest gap in a robot's commands {:.0} ms, refused for an old term {}\n",
                "", f.takeovers, f.command_gap_ms, f.refused_old_term
            );
        }
    }
    for (c, path, account) in accounts {
        runtime_table += &format!(
            "  {:<10} recording {}: {}\n",
            c.as_str(),
            path.display(),
            account.line()
        );
    }
    runtime_table
}

/// `path` with `-<tag>` before its extension: `run.mcap` -> `run-switching.mcap`.
/// Writes `events` to `path` a line each; says on stderr where `c`'s
/// lockstep ticks went by them.
fn write_hops(path: &std::path::Path, c: ControllerKind, events: &[Event]) -> Result<()> {
    use std::io::Write as _;
    let file =
        std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let mut out = std::io::BufWriter::new(file);
    let cannot = || format!("cannot write {}", path.display());
    for e in events {
        serde_json::to_writer(&mut out, e).with_context(cannot)?;
        writeln!(out).with_context(cannot)?;
    }
    out.flush().with_context(cannot)?;
    let chains = TickChains::of(events);
    eprintln!(
        "{}: {} driver events traced to {}",
        c.as_str(),
        events.len(),
        path.display()
    );
    if chains.is_empty() {
        eprintln!(
            "no tick could be followed back to the one before: a realtime tick starts at \
             the sim's timer, and nodes on one session hand their samples round themselves"
        );
    } else {
        eprint!("{}", chains.table());
    }
    Ok(())
}

fn suffixed(path: &std::path::Path, tag: &str) -> PathBuf {
    let stem = path
        .file_stem()
        .map_or("recording".into(), |s| s.to_string_lossy());
    let name = match path.extension() {
        Some(ext) => format!("{stem}-{tag}.{}", ext.to_string_lossy()),
        None => format!("{stem}-{tag}"),
    };
    path.with_file_name(name)
}

/// `formation record` of `fleet` to `path`, joined through the run's hub.
fn start_recorder(path: &std::path::Path, fleet: &str, hub: &str) -> Result<Proc> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let exe = std::env::current_exe().context("cannot find the formation executable")?;
    let args = [
        "record",
        "--out",
        &path.display().to_string(),
        "--fleet",
        fleet,
        "--connect",
        hub,
    ]
    .map(String::from);
    Proc::formation(&exe, &args, Role::Recorder.as_str(), &Logs::Inherit)
}
