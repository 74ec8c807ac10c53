//! `formation`: the one command-line entry point. Subcommands parse arguments,
//! call the library crates and report; no math lives here.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Mutex;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use formation_leader::ControllerKind;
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
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum ControllerArg {
    Standard,
    Active,
    Switching,
    /// standard, active and switching.
    All,
}

#[derive(clap::Args)]
struct SimulateArgs {
    /// A built-in scenario (paper, paper-text) or a TOML file.
    #[arg(long, default_value = "paper")]
    scenario: String,
    /// The controller to run; by default standard and switching side by side.
    #[arg(long, value_enum)]
    controller: Option<ControllerArg>,
    /// Seed of the first run; run i uses seed + i.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Number of seeds, run in parallel; the report gives mean and spread.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=100_000))]
    runs: u64,
    /// Replace the scenario's followers by Q with evenly spaced desired bearings.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=10_000))]
    followers: Option<u64>,
    /// Print the metrics as one JSON object instead of the table.
    #[arg(long)]
    json: bool,
    /// Write per-tick CSV for each controller and follower, and metrics.json, here.
    #[arg(long)]
    out: Option<PathBuf>,
}

fn controllers(arg: Option<ControllerArg>) -> Vec<ControllerKind> {
    match arg {
        None => vec![ControllerKind::Standard, ControllerKind::Switching],
        Some(ControllerArg::Standard) => vec![ControllerKind::Standard],
        Some(ControllerArg::Active) => vec![ControllerKind::Active],
        Some(ControllerArg::Switching) => vec![ControllerKind::Switching],
        Some(ControllerArg::All) => ControllerKind::ALL.to_vec(),
    }
}

fn write_traces(dir: &Path, trace: &Trace, per_seed: bool) -> Result<()> {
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

fn simulate(args: SimulateArgs) -> Result<()> {
    let mut scenario = Scenario::load(&args.scenario)?;
    if let Some(q) = args.followers {
        scenario = scenario.with_generated_followers(q as usize);
    }
    let controllers = controllers(args.controller);
    let seeds: Vec<u64> = (0..args.runs).map(|i| args.seed.wrapping_add(i)).collect();
    let bar = if seeds.len() > 1 {
        let bar = ProgressBar::new((seeds.len() * controllers.len()) as u64);
        bar.set_style(
            ProgressStyle::with_template(
                "{spinner} {pos}/{len} runs [{elapsed_precise}] {wide_bar} eta {eta}",
            )
            .expect("a valid template"),
        );
        bar
    } else {
        ProgressBar::hidden()
    };
    let write_error: Mutex<Option<anyhow::Error>> = Mutex::new(None);
    let per_seed = seeds.len() > 1;
    let keep = |trace: &Trace| {
        if let Some(dir) = &args.out {
            if let Err(e) = write_traces(dir, trace, per_seed) {
                write_error.lock().expect("not poisoned").get_or_insert(e);
            }
        }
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
        print!("{}", report.table());
    }
    Ok(())
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Simulate(args) => simulate(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            // Bad input (a scenario) is a usage error, like clap's own.
            if e.downcast_ref::<ScenarioError>().is_some() {
                ExitCode::from(2)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}
