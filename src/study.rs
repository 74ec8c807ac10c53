//! `formation study KIND`: the sim's Monte Carlo studies (offline, or the
//! delay study through the agents over Zenoh) and the safety study's cases;
//! a table, JSON, CSV and, for some, a figure.

use std::path::PathBuf;

use anyhow::Result;
use clap::ValueEnum;
use clap::builder::{PossibleValue, PossibleValuesParser, TypedValueParser};
use formation_leader::pairs::ControllerKind;
use formation_runtime::ClockMode;
use formation_sim::scenario::Scenario;

use crate::figures;
use crate::output::{progress_bar, seeds, write_files};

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
pub(crate) struct StudyArgs {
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
    /// Where the bearings come from (default: the scenario's `[vision] mode`,
    /// `ideal` in every built-in one); offline only.
    #[arg(long, value_parser = crate::flags::choice::<formation_vision::config::VisionMode>())]
    vision: Option<formation_vision::config::VisionMode>,
    /// Print the study as JSON instead of the table.
    #[arg(long)]
    json: bool,
    /// Write study-<kind>.csv and study-<kind>.json here, and for `depth`,
    /// `excitation` and `vision` their figure (fig-depth.png,
    /// fig-excitation.png, fig-vision.png) with the plotted columns in a CSV
    /// beside it.
    #[arg(long)]
    out: Option<PathBuf>,
    /// `delay` only: run in-process (offline) or through the live agents over
    /// Zenoh, with the delay injected on the follower command and view keys.
    #[arg(long, value_enum, default_value = "offline")]
    runtime: Runtime,
    /// `--runtime zenoh`: lockstep (the offline numbers exactly) or realtime
    /// (wall-clock delay; every run takes the scenario's duration).
    #[arg(long, value_parser = crate::flags::choice::<ClockMode>(), default_value = "lockstep")]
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

/// `formation study KIND`.
pub(crate) fn study(args: StudyArgs) -> Result<()> {
    use formation_sim::study::*;
    let kind = match args.kind.0 {
        Some(kind) => kind,
        None => return safety_study(&args),
    };
    let scenario = (args.scenario.as_deref())
        .unwrap_or(kind.default_scenario())
        .to_string();
    let base = formation_sim::registry::load(&scenario)?.with_vision(args.vision)?;
    let both = [ControllerKind::Standard, ControllerKind::Switching];
    if args.runtime == Runtime::Zenoh && kind != Kind::Delay {
        anyhow::bail!("--runtime zenoh applies to `study delay` only");
    }
    if args.runtime == Runtime::Zenoh && args.vision.is_some() {
        anyhow::bail!(
            "--vision applies offline: the agents of `--runtime zenoh` take the scenario's [vision] mode"
        );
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
            Kind::Vision => drop(figures::vision_figure(&result, dir)?),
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
        (args.vision.is_some(), "--vision"),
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
