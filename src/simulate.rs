//! `formation simulate`: a scenario offline, one thread per run, and its
//! metrics; goal runs (`circle-N`, `swap-2`) have a table of their own.

use std::sync::Mutex;

use anyhow::{Context, Result};
use formation_runtime::impair::{NetRules, check_matches_something, lockstep_unapplied};
use formation_sim::{report::run_batch, trace::Trace};
use formation_wire::impair::Links;
use indicatif::ProgressBar;

use crate::output::{Controllers, MetricsOutput, controllers, progress_bar, seeds, write_traces};

#[derive(clap::Args)]
pub(crate) struct SimulateArgs {
    /// A built-in scenario (paper, paper-text, chain-N, wedge-N; circle-N and
    /// swap-2, robots that drive to goals with no leader) or a TOML file.
    #[arg(long, default_value = "paper")]
    scenario: String,
    /// The controller to run; by default standard and switching side by side.
    #[arg(long, value_parser = crate::output::controllers_parser())]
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
    #[arg(long, value_parser = crate::flags::choice::<formation_runtime::fleet::agent::SafetySwitch>())]
    safety: Option<formation_runtime::fleet::agent::SafetySwitch>,
    /// Where the bearings come from (default: the scenario's `[vision] mode`,
    /// `ideal` in every built-in one).
    #[arg(long, value_parser = crate::flags::choice::<formation_vision::config::VisionMode>())]
    vision: Option<formation_vision::config::VisionMode>,
    /// Impairments as the agents inject them, in simulation time as a
    /// lockstep run has them: the same seed gives the same numbers as `run`.
    #[command(flatten)]
    impair: crate::flags::ImpairFlags,
    #[command(flatten)]
    output: MetricsOutput,
}

/// `formation simulate`.
pub(crate) fn simulate(args: SimulateArgs) -> Result<()> {
    if let Some(goals) = formation_sim::goals::by_name(&args.scenario) {
        return simulate_goals(goals, &args);
    }
    let mut scenario =
        formation_sim::registry::load(&args.scenario)?.retimed(args.duration, None)?;
    if let Some(q) = args.followers {
        scenario = scenario.with_generated_followers(q as usize);
    }
    formation_runtime::fleet::agent::SafetySwitch::apply(args.safety, &mut scenario);
    let scenario = scenario.with_vision(args.vision)?;
    let links = lockstep_links(&args.impair, scenario.followers() + 1)?;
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
        if let Some(dir) = &args.output.out
            && let Err(e) = write_traces(dir, trace, per_seed)
        {
            write_error.lock().expect("not poisoned").get_or_insert(e);
        }
    };
    let keep: Option<&mut (dyn FnMut(&Trace) + Send)> = match args.output.out {
        Some(_) => Some(&mut keep),
        None => None,
    };
    let report = run_batch(&scenario, &controllers, &seeds, &links, keep, &|| {
        bar.inc(1)
    });
    bar.finish_and_clear();
    if let Some(e) = write_error.into_inner().expect("not poisoned") {
        return Err(e);
    }
    let json = serde_json::to_string_pretty(&report.to_json()).expect("metrics serialise");
    if let Some(dir) = &args.output.out {
        let path = dir.join("metrics.json");
        std::fs::write(&path, format!("{json}\n"))
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    if args.output.json {
        println!("{json}");
    } else {
        let table = report.table_for(&scenario, args.output.per_follower);
        print!("{table}\n{}", report.summary());
    }
    Ok(())
}

/// The links `flags` impair in a lockstep fleet of `robots`, warning of
/// those that lockstep leaves alone.
fn lockstep_links(flags: &crate::flags::ImpairFlags, robots: usize) -> Result<Links> {
    let rules = NetRules::from_args(&flags.clone().into())?;
    check_matches_something(&rules, robots)?;
    let unapplied = lockstep_unapplied(&rules, robots);
    if let Some(first) = unapplied.first() {
        tracing::warn!(
            "simulate impairs commands and views only, as lockstep does; {} other keys stay unimpaired, e.g. {first}",
            unapplied.len()
        );
    }
    Ok(rules.links(robots, true))
}

/// `simulate` of robots that drive to goals (`circle-N`, `swap-2`): no leader,
/// so no law to choose, no estimate and no followers to print.
fn simulate_goals(mut goals: formation_sim::goals::Goals, args: &SimulateArgs) -> Result<()> {
    let impaired = !NetRules::from_args(&args.impair.clone().into())?.is_empty();
    if args.controller.is_some()
        || args.followers.is_some()
        || args.output.out.is_some()
        || impaired
    {
        anyhow::bail!(
            "{} has no leader: --controller, --followers, --out and --net-* do not apply",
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
    if args.output.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&runs).expect("the runs serialise")
        );
    } else {
        print!("{}", formation_sim::goals::table(&goals, &runs));
    }
    Ok(())
}
