//! `formation`: the one command-line entry point. Subcommands parse arguments,
//! call the library crates and report; no math lives here.

mod bench;
mod chaos;
mod figures;
mod record;
mod router;
mod run;
mod secure;
mod soak;
mod watch;

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Mutex;

use anyhow::{Context, Result};
use clap::builder::{PossibleValue, PossibleValuesParser, TypedValueParser};
use clap::{Parser, Subcommand, ValueEnum};
use formation_leader::ControllerKind;
use formation_runtime::ClockMode;
use formation_sim::{Scenario, ScenarioError, Trace, run_batch, write_csv};
use indicatif::{ProgressBar, ProgressStyle};

#[derive(Parser)]
#[command(
    name = "formation",
    version,
    about = "Bearing-only leader-follower formation control with switching active sensing"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a scenario offline (one thread per run, deterministic) and print its metrics.
    Simulate(SimulateArgs),
    /// Monte Carlo studies: the delay study of fig. 11 and ablations past the paper.
    Study(StudyArgs),
    /// Draw the paper's figures (4, 6, 7, 8, 9, 11) from the same runs `simulate` makes.
    Figures(figures::FiguresArgs),
    /// Run the scenario over Zenoh: sim, leader and robots as agents, then the metrics.
    Run(Box<run::RunArgs>),
    /// One agent (sim, leader, a robot or the monitor) in this process, for several hosts.
    Agent(Box<formation_runtime::fleet::agent::AgentArgs>),
    /// One agent that `run --processes` or `chaos` started, its configuration in
    /// the environment.
    #[command(hide = true)]
    Spawned,
    /// A Zenoh router for fleets across hosts.
    Router(router::RouterArgs),
    /// Least privilege: the router's ACL and every agent's credentials, generated.
    Secure(secure::SecureArgs),
    /// Record a fleet's traffic to MCAP (raw payloads, decoded JSON, poses for Foxglove).
    Record(record::RecordArgs),
    /// Republish a recording with its original timing (or serve it to Foxglove).
    Replay(record::ReplayArgs),
    /// Watch a running fleet live in the Foxglove app (on this host with no flags).
    Watch(watch::WatchArgs),
    /// Measure every figure of BENCHMARKS.md against its goal.
    Bench(bench::BenchArgs),
    /// The fault campaign of RELIABILITY.md: loss, delay, duplication, kills, a pause, a router restart.
    Chaos(chaos::ChaosArgs),
}

/// `study KIND`: an offline study of the sim's ([`formation_sim::study::Kind`],
/// its help from there), or `None` for `safety`, which has cases of its own.
#[derive(Clone, Copy)]
struct StudyName(Option<formation_sim::study::Kind>);

fn study_kinds() -> impl TypedValueParser<Value = StudyName> {
    use formation_sim::study::Kind;
    let kinds = Kind::ALL.map(|k| PossibleValue::new(k.as_str()).help(k.about()));
    let safety = PossibleValue::new("safety").help(
        "The safety filter and the rejoin's governor on and off: wedge-100 under both laws, circle-10, chaos's restart and a rejoin across the formation.",
    );
    PossibleValuesParser::new(kinds.into_iter().chain([safety]))
        .map(|name| StudyName(Kind::parse(&name).ok()))
}

#[derive(clap::Args)]
struct StudyArgs {
    #[arg(value_parser = study_kinds())]
    kind: StudyName,
    /// A built-in scenario (paper, paper-text, chain-N, wedge-N) or a TOML file
    /// (not used by `schedule`); default paper, chain-10 for `depth`.
    #[arg(long)]
    scenario: Option<String>,
    /// Seeds per (variant, controller).
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u64).range(1..=100_000))]
    runs: u64,
    /// Seed of the first run; run i uses seed + i.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Delays in periods Tc for `delay`, comma separated; default 0 to 1 in steps of 0.1.
    #[arg(long, value_delimiter = ',', value_parser = parse_delay)]
    delays: Option<Vec<f64>>,
    /// Print the study as JSON instead of the table.
    #[arg(long)]
    json: bool,
    /// Write study-<kind>.csv and study-<kind>.json here, and for `depth` and
    /// `excitation` their figure (fig-depth.png, fig-excitation.png) with the
    /// plotted columns in a CSV beside it.
    #[arg(long)]
    out: Option<PathBuf>,
    /// `delay` only: run in-process (offline) or through the live agents over
    /// Zenoh, with the delay injected on the follower command and view keys.
    #[arg(long, value_enum, default_value = "offline")]
    runtime: Runtime,
    /// `--runtime zenoh`: lockstep (the offline numbers exactly) or realtime
    /// (wall-clock delay; every run takes the scenario's duration).
    #[arg(long, value_enum, default_value = "lockstep")]
    clock: ClockMode,
    /// `--runtime zenoh`: fleets at once (default 1 in lockstep, 4 in realtime).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=64))]
    jobs: Option<u64>,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Runtime {
    Offline,
    Zenoh,
}

fn parse_delay(s: &str) -> Result<f64, String> {
    let d: f64 = s
        .trim()
        .parse()
        .map_err(|e| format!("{s:?} is not a number: {e}"))?;
    if d.is_finite() && (0.0..=1000.0).contains(&d) {
        Ok(d)
    } else {
        Err(format!("delay {d} is outside [0, 1000] periods"))
    }
}

/// Which controllers a command runs: one law, or all of them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Controllers {
    One(ControllerKind),
    All,
}

/// `--controller LAW|all`.
pub(crate) fn controllers_parser() -> impl TypedValueParser<Value = Controllers> {
    let laws = ControllerKind::ALL.map(|c| PossibleValue::new(c.as_str()));
    let all = PossibleValue::new("all").help("every law: standard, active, switching and gramian");
    PossibleValuesParser::new(laws.into_iter().chain([all]))
        .map(|name| ControllerKind::parse(&name).map_or(Controllers::All, Controllers::One))
}

#[derive(clap::Args)]
struct SimulateArgs {
    /// A built-in scenario (paper, paper-text, chain-N, wedge-N; circle-N and
    /// swap-2, robots that drive to goals with no leader) or a TOML file.
    #[arg(long, default_value = "paper")]
    scenario: String,
    /// The controller to run; by default standard and switching side by side.
    #[arg(long, value_parser = controllers_parser())]
    controller: Option<Controllers>,
    /// Seed of the first run; run i uses seed + i.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Number of seeds, run in parallel; the report gives mean and spread.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=100_000))]
    runs: u64,
    /// Replace the scenario's followers by Q with evenly spaced desired bearings.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=10_000))]
    followers: Option<u64>,
    /// Cut the scenario to this many seconds (its schedule is kept), as `run --duration`.
    #[arg(long, value_parser = formation_runtime::fleet::agent::parse_duration_s)]
    duration: Option<f64>,
    /// The robots' safety filter and a rejoin's governor, where the scenario
    /// gives robots a radius and a proximity sensor (default: the scenario's
    /// `[safety] enabled` and `rejoin`).
    #[arg(long, value_enum)]
    safety: Option<formation_runtime::fleet::agent::SafetySwitch>,
    /// Print the metrics as one JSON object instead of the table.
    #[arg(long)]
    json: bool,
    /// Past four followers the table gives the fleet's summary (each metric's
    /// mean, worst and worst follower, and the errors by depth in a tree); this
    /// prints every follower's table instead. `--json` and `--out` keep every follower.
    #[arg(long)]
    per_follower: bool,
    /// Write per-tick CSV for each controller and follower, and metrics.json, here.
    #[arg(long)]
    out: Option<PathBuf>,
}

pub(crate) fn controllers(arg: Option<Controllers>) -> Vec<ControllerKind> {
    match arg {
        None => vec![ControllerKind::Standard, ControllerKind::Switching],
        Some(Controllers::One(c)) => vec![c],
        Some(Controllers::All) => ControllerKind::ALL.to_vec(),
    }
}

pub(crate) fn write_traces(dir: &Path, trace: &Trace, per_seed: bool) -> Result<()> {
    let dir = if per_seed {
        dir.join(format!("seed-{}", trace.seed))
    } else {
        dir.to_path_buf()
    };
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    for f in 0..trace.followers.len() {
        let path = dir.join(format!(
            "{}-follower{}.csv",
            trace.controller.as_str(),
            f + 1
        ));
        let file = std::fs::File::create(&path)
            .with_context(|| format!("cannot create {}", path.display()))?;
        let mut w = std::io::BufWriter::new(file);
        write_csv(trace, f, &mut w).with_context(|| format!("cannot write {}", path.display()))?;
        std::io::Write::flush(&mut w)
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(())
}

/// A progress bar on stderr for `n` runs (hidden when stderr is not a terminal).
/// Writes each `(name, text)` into `dir`, which is made first if need be.
pub(crate) fn write_files(dir: &Path, files: &[(&str, &str)]) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    for (name, text) in files {
        let path = dir.join(name);
        std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(())
}

fn progress_bar(n: u64) -> ProgressBar {
    let bar = ProgressBar::new(n);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} {pos}/{len} runs [{elapsed_precise}] {wide_bar} eta {eta}",
        )
        .expect("a valid template"),
    );
    bar
}

fn seeds(first: u64, runs: u64) -> Vec<u64> {
    (0..runs).map(|i| first.wrapping_add(i)).collect()
}

fn study(args: StudyArgs) -> Result<()> {
    use formation_sim::study::*;
    let kind = match args.kind.0 {
        Some(kind) => kind,
        None => return safety_study(&args),
    };
    let scenario = (args.scenario.as_deref())
        .unwrap_or(kind.default_scenario())
        .to_string();
    let base = Scenario::load(&scenario)?;
    let both = [ControllerKind::Standard, ControllerKind::Switching];
    if args.runtime == Runtime::Zenoh && kind != Kind::Delay {
        anyhow::bail!("--runtime zenoh applies to `study delay` only");
    }
    let cases = kind.cases(&base, args.delays.as_deref())?;
    let name = kind.as_str();
    let seeds = seeds(args.seed, args.runs);
    let bar = progress_bar(kind.runs(&cases, &seeds) as u64);
    let result = match args.runtime {
        Runtime::Offline => run(kind, &base, &cases, &seeds, &|| bar.inc(1)),
        Runtime::Zenoh => {
            let z = formation_runtime::fleet::study::ZenohStudy {
                scenario,
                clock: args.clock,
                jobs: args.jobs.unwrap_or(match args.clock {
                    ClockMode::Lockstep => 1,
                    ClockMode::Realtime => 4,
                }) as usize,
            };
            let delays = args.delays.clone().unwrap_or_else(default_delays);
            formation_runtime::fleet::study::delay_study(&z, &delays, &both, &seeds, &|| {
                bar.inc(1)
            })?
        }
    };
    bar.finish_and_clear();
    let json = serde_json::to_string_pretty(&result.to_json()).expect("a study serialises");
    if let Some(dir) = &args.out {
        write_files(
            dir,
            &[
                (&format!("study-{name}.csv"), &result.csv()),
                (&format!("study-{name}.json"), &format!("{json}\n")),
            ],
        )?;
        match kind {
            Kind::Depth => drop(figures::depth_figure(&result, dir)?),
            Kind::Excitation => drop(figures::excitation_figure(&result, &base, dir)?),
            _ => {}
        }
    }
    if args.json {
        println!("{json}");
    } else if kind == Kind::Excitation {
        print!(
            "{}\n{}",
            result.table_of(&EXCITATION_TABLE),
            excitation_comparison(&result)
        );
    } else if kind == Kind::Estimator {
        print!("{}", result.table_of(&ESTIMATOR_TABLE));
    } else {
        print!("{}", result.table());
    }
    Ok(())
}

/// `study safety`: its own cases, each under the settings that matter to it.
fn safety_study(args: &StudyArgs) -> Result<()> {
    use formation_sim::safety_study::{cases, csv, jobs, run, table, to_json};
    for (given, flag) in [
        (args.scenario.is_some(), "--scenario"),
        (args.delays.is_some(), "--delays"),
        (args.runtime == Runtime::Zenoh, "--runtime zenoh"),
    ] {
        if given {
            anyhow::bail!("`study safety` runs its own cases: {flag} does not apply");
        }
    }
    let cases = cases();
    let seeds = seeds(args.seed, args.runs);
    let bar = progress_bar(jobs(&cases, &seeds) as u64);
    let rows = run(&cases, &seeds, &|| bar.inc(1));
    bar.finish_and_clear();
    let contact = 2.0 * Scenario::paper().robot.radius.unwrap_or(0.0);
    let json = serde_json::to_string_pretty(&to_json(&rows)).expect("a study serialises");
    if let Some(dir) = &args.out {
        write_files(
            dir,
            &[
                ("study-safety.csv", &csv(&rows)),
                ("study-safety.json", &format!("{json}\n")),
            ],
        )?;
        figures::safety_figure(&rows, contact, dir)?;
    }
    if args.json {
        println!("{json}");
    } else {
        print!("{}", table(&rows, contact));
    }
    Ok(())
}

fn simulate(args: SimulateArgs) -> Result<()> {
    if let Some(goals) = formation_sim::goals::by_name(&args.scenario) {
        return simulate_goals(goals, &args);
    }
    let mut scenario = Scenario::load(&args.scenario)?.retimed(args.duration, None)?;
    if let Some(q) = args.followers {
        scenario = scenario.with_generated_followers(q as usize);
    }
    formation_runtime::fleet::agent::SafetySwitch::apply(args.safety, &mut scenario);
    let controllers = controllers(args.controller);
    let seeds = seeds(args.seed, args.runs);
    let bar = if seeds.len() > 1 {
        progress_bar((seeds.len() * controllers.len()) as u64)
    } else {
        ProgressBar::hidden()
    };
    let write_error: Mutex<Option<anyhow::Error>> = Mutex::new(None);
    let per_seed = seeds.len() > 1;
    let mut keep = |trace: &Trace| {
        if let Some(dir) = &args.out
            && let Err(e) = write_traces(dir, trace, per_seed)
        {
            write_error.lock().expect("not poisoned").get_or_insert(e);
        }
    };
    let keep: Option<&mut (dyn FnMut(&Trace) + Send)> = match args.out {
        Some(_) => Some(&mut keep),
        None => None,
    };
    let report = run_batch(&scenario, &controllers, &seeds, keep, &|| bar.inc(1));
    bar.finish_and_clear();
    if let Some(e) = write_error.into_inner().expect("not poisoned") {
        return Err(e);
    }
    let json = serde_json::to_string_pretty(&report.to_json()).expect("metrics serialise");
    if let Some(dir) = &args.out {
        let path = dir.join("metrics.json");
        std::fs::write(&path, format!("{json}\n"))
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    if args.json {
        println!("{json}");
    } else {
        let table = report.table_for(&scenario, args.per_follower);
        print!("{table}\n{}", report.summary());
    }
    Ok(())
}

/// `simulate` of robots that drive to goals (`circle-N`, `swap-2`): no leader,
/// so no law to choose, no estimate and no followers to print.
fn simulate_goals(mut goals: formation_sim::goals::Goals, args: &SimulateArgs) -> Result<()> {
    if args.controller.is_some() || args.followers.is_some() || args.out.is_some() {
        anyhow::bail!(
            "{} has no leader: --controller, --followers and --out do not apply",
            args.scenario
        );
    }
    if let Some(d) = args.duration {
        goals.scenario.duration = d;
    }
    formation_runtime::fleet::agent::SafetySwitch::apply(args.safety, &mut goals.scenario);
    let seeds = seeds(args.seed, args.runs);
    let bar = if seeds.len() > 1 {
        progress_bar(seeds.len() as u64)
    } else {
        ProgressBar::hidden()
    };
    let runs = formation_sim::goals::run_seeds(&goals, &seeds, &|| bar.inc(1));
    bar.finish_and_clear();
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&runs).expect("the runs serialise")
        );
    } else {
        print!("{}", formation_sim::goals::table(&goals, &runs));
    }
    Ok(())
}

fn tokio_main(f: impl std::future::Future<Output = Result<()>>) -> Result<()> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?
        .block_on(f)
}

fn main() -> ExitCode {
    use tracing_subscriber::prelude::*;
    let terminal = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_filter(tracing_subscriber::EnvFilter::from_default_env());
    // A live view's log panel gets our own info and everyone's warnings.
    let view = formation_viz::logs::LogTap
        .with_filter(tracing_subscriber::EnvFilter::new("warn,formation=info"));
    tracing_subscriber::registry()
        .with(terminal)
        .with(view)
        .init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Simulate(args) => simulate(args),
        Command::Study(args) => study(args),
        Command::Figures(args) => figures::figures(args),
        Command::Run(args) => {
            run::enter_sched(&args);
            tokio_main(run::run(*args))
        }
        Command::Agent(args) => {
            args.enter_sched();
            tokio_main(formation_runtime::fleet::agent::agent(*args))
        }
        Command::Spawned => formation_runtime::fleet::agent::spawned().and_then(|args| {
            args.enter_sched();
            tokio_main(formation_runtime::fleet::agent::agent(args))
        }),
        Command::Router(args) => {
            router::enter_sched(&args);
            tokio_main(router::router(args))
        }
        Command::Secure(args) => secure::secure(args),
        Command::Record(args) => tokio_main(record::record(args)),
        Command::Replay(args) => tokio_main(record::replay(args)),
        Command::Watch(args) => tokio_main(watch::watch(args)),
        Command::Bench(args) => bench::bench(args),
        Command::Chaos(args) => chaos::chaos(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            // Bad input (a scenario, a fleet name) is a usage error, like clap's own.
            if e.downcast_ref::<ScenarioError>().is_some()
                || e.downcast_ref::<formation_wire::keys::FleetNameError>()
                    .is_some()
            {
                ExitCode::from(2)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}
