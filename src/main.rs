//! `formation`: the one command-line entry point. Subcommands parse arguments,
//! call the library crates and report; no math lives here.

mod bench;
mod camera;
mod chaos;
mod figures;
mod flags;
mod output;
mod record;
mod router;
mod run;
mod secure;
mod simulate;
mod soak;
mod study;
mod watch;

use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use formation_sim::scenario::ScenarioError;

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
    Simulate(simulate::SimulateArgs),
    /// Monte Carlo studies: the delay study of fig. 11 and ablations past the paper.
    Study(study::StudyArgs),
    /// Draw the paper's figures (4, 6, 7, 8, 9, 11) from the same runs `simulate` makes.
    Figures(figures::FiguresArgs),
    /// What one robot's panoramic camera sees at one moment of a run: the image, its blobs, their bearings against the truth.
    Camera(camera::CameraArgs),
    /// Run the scenario over Zenoh: sim, leader and robots as agents, then the metrics.
    Run(Box<run::RunArgs>),
    /// One agent (sim, leader, a robot or the monitor) in this process, for several hosts.
    Agent(Box<flags::AgentFlags>),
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
    let logs = formation_viz::logs::LogTap::default();
    let view = logs
        .clone()
        .with_filter(tracing_subscriber::EnvFilter::new("warn,formation=info"));
    tracing_subscriber::registry()
        .with(terminal)
        .with(view)
        .init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Simulate(args) => simulate::simulate(args),
        Command::Study(args) => study::study(args),
        Command::Figures(args) => figures::figures(args),
        Command::Camera(args) => camera::camera(args),
        Command::Run(args) => {
            run::enter_sched(&args);
            tokio_main(run::run(*args, logs))
        }
        Command::Agent(args) => {
            let args: formation_runtime::fleet::agent::AgentConfig = (*args).into();
            args.enter_sched();
            tokio_main(formation_runtime::fleet::agent::agent(args))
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
        Command::Watch(args) => tokio_main(watch::watch(args, logs)),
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
