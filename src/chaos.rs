//! `formation chaos`: the fault campaign of RELIABILITY.md, its list of cases,
//! flags and table. Each case runs the paper scenario over Zenoh under one fault
//! and says whether anything panicked, the metrics, how long the fleet took to
//! notice and recover, and whether the robots stopped when they should.

use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};

use crate::flags::controller_parser;
use anyhow::{Context, Result, bail};
use formation_leader::pairs::ControllerKind;
use formation_runtime::ClockMode;
use formation_runtime::driver::unix_ms;
use formation_runtime::fleet::faults::case::{Case, CaseRun, Outcome};
use formation_runtime::fleet::faults::host::{HostStalls, busy_load};
use formation_runtime::fleet::faults::{Fault, PARTITION};

#[derive(clap::Args)]
pub struct ChaosArgs {
    /// Cut the wall-clock runs (process faults) to 20 s of the scenario, as CI does.
    #[arg(long)]
    quick: bool,
    /// Print the outcomes as JSON instead of the table.
    #[arg(long)]
    json: bool,
    #[arg(long, value_parser = controller_parser(), default_value = "switching")]
    controller: ControllerKind,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Only the cases whose name contains this text.
    #[arg(long)]
    only: Option<String>,
    /// Where the child agents' logs go (default: a new folder in the temp dir).
    #[arg(long)]
    logs: Option<PathBuf>,
    /// Also write the outcomes here: chaos.json and chaos.md (the table);
    /// with --soak, soak.json and soak.md.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Instead of the campaign: run after run of the fleet for this many
    /// minutes, each under 1 to 3 process faults drawn at random from --seed,
    /// checking the fleet's invariants after each (RELIABILITY.md).
    #[arg(long, value_name = "MINUTES", conflicts_with_all = ["quick", "only"])]
    soak: Option<f64>,
    /// Run this many busy threads beside the fleet for the whole campaign, so
    /// that the failovers are measured on a machine doing other work.
    #[arg(long, value_name = "THREADS", default_value_t = 0, value_parser = clap::value_parser!(u32).range(0..=64))]
    load: u32,
    /// Run each selected case this many times (a campaign's rare failures).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=1000))]
    repeat: u32,
}

/// The campaign: every case, in the table's order.
fn cases() -> Vec<Case> {
    let case = |name: String, fault| Case { name, fault };
    let mut v = vec![case("none".into(), Fault::net(0.0, 0.0, 0.0, 0.0))];
    for p in [0.01, 0.05, 0.10, 0.20] {
        v.push(case(
            format!("loss {:.0}%", p * 100.0),
            Fault::net(p, 0.0, 0.0, 0.0),
        ));
    }
    for d in [0.5, 1.0, 2.0, 5.0] {
        v.push(case(
            format!("delay {d} Tc ± {} Tc", d / 4.0),
            Fault::net(0.0, d, d / 4.0, 0.0),
        ));
    }
    v.push(case("duplicate 10%".into(), Fault::net(0.0, 0.0, 0.0, 0.1)));
    v.push(case(
        "reorder: delay 1 Tc ± 1 Tc".into(),
        Fault::net(0.0, 1.0, 1.0, 0.0),
    ));
    v.push(case("none, wall clock".into(), Fault::Realtime));
    v.push(case(
        "loss 10% on every key, wall clock".into(),
        Fault::RealtimeLoss { loss: 0.1 },
    ));
    v.push(case(
        "follower 1 killed, restarted".into(),
        Fault::KillFollower { robot: 1 },
    ));
    v.push(case("leader killed".into(), Fault::KillLeader));
    v.push(case("sim paused 1 s".into(), Fault::PauseSim));
    v.push(case("router restarted".into(), Fault::RestartRouter));
    for (router, whose) in ["the leader's", "the monitor's"].into_iter().enumerate() {
        v.push(case(
            format!("router {} of 2 killed ({whose})", router + 1),
            Fault::KillRouter { router },
        ));
    }
    v.push(case(
        "leader killed, standby takes over".into(),
        Fault::KillLeaderWithStandby,
    ));
    v.push(case(
        "recorder killed, restarted".into(),
        Fault::KillRecorder,
    ));
    v.push(case(
        format!(
            "leader cut off {} s, standby takes over, healed",
            PARTITION.as_secs()
        ),
        Fault::PartitionLeader,
    ));
    v.push(case(
        "leader cut off, healed, then the new leader killed".into(),
        Fault::PartitionThenKillNewLeader,
    ));
    v
}

static PANICS: AtomicU64 = AtomicU64::new(0);

/// Counts every panic of this process, then reports it as before.
fn count_panics() {
    let previous = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        PANICS.fetch_add(1, Ordering::SeqCst);
        previous(info);
    }));
}

pub fn chaos(args: ChaosArgs) -> Result<()> {
    count_panics();
    let controller: ControllerKind = args.controller;
    let logs = match &args.logs {
        Some(dir) => dir.clone(),
        None => std::env::temp_dir().join(format!("formation-chaos-{}", std::process::id())),
    };
    let _load = busy_load(args.load);
    let stalls = HostStalls::start();
    if args.load > 0 {
        eprintln!("{} busy threads beside the fleet", args.load);
    }
    if let Some(minutes) = args.soak {
        return crate::soak::soak(
            minutes,
            controller,
            args.seed,
            &logs,
            args.out.as_deref(),
            args.json,
        );
    }
    let duration = if args.quick { 20.0 } else { 40.0 };
    let selected = selected(&args)?;
    let exe = std::env::current_exe().context("cannot find the formation executable")?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let mut outcomes = Vec::new();
    for (i, case) in selected.iter().enumerate() {
        eprintln!(
            "chaos {}/{}: {} ({})",
            i + 1,
            selected.len(),
            case.name,
            match case.fault.clock() {
                ClockMode::Lockstep => "lockstep, in-process agents",
                ClockMode::Realtime => "wall clock, agent processes",
            }
        );
        let on = CaseRun {
            exe: &exe,
            controller,
            seed: args.seed,
            duration,
            logs: &logs,
            index: i,
        };
        outcomes.push(run_case(&runtime, case, &on, &stalls)?);
    }
    let json = serde_json::to_string_pretty(&serde_json::json!({
        "scenario": "paper",
        "controller": controller.as_str(),
        "seed": args.seed,
        "busy_threads": args.load,
        "wall_clock_duration_s": duration,
        "cases": outcomes,
    }))?;
    let table = table(&outcomes);
    if let Some(dir) = &args.out {
        crate::output::write_files(dir, &[("chaos.json", &json), ("chaos.md", &table)])?;
    }
    if args.json {
        println!("{json}");
    } else {
        print!("{table}");
    }
    let failed: Vec<&str> = outcomes
        .iter()
        .filter(|o| !o.failures.is_empty())
        .map(|o| o.case.as_str())
        .collect();
    if !failed.is_empty() {
        bail!(
            "{} of {} chaos cases failed: {}",
            failed.len(),
            outcomes.len(),
            failed.join(", ")
        );
    }
    Ok(())
}

/// The cases `--only` and `--repeat` select, in order.
fn selected(args: &ChaosArgs) -> Result<Vec<Case>> {
    let selected: Vec<Case> = cases()
        .into_iter()
        .filter(|c| args.only.as_deref().is_none_or(|o| c.name.contains(o)))
        .flat_map(|c| std::iter::repeat_n(c, args.repeat as usize))
        .collect();
    if selected.is_empty() {
        bail!(
            "no case matches --only {:?}; the cases are: {}",
            args.only.clone().unwrap_or_default(),
            cases()
                .iter()
                .map(|c| c.name.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    Ok(selected)
}

/// One case run and judged, with this process's panics and the host's
/// stalls during it; its verdict said.
fn run_case(
    runtime: &tokio::runtime::Runtime,
    case: &Case,
    on: &CaseRun<'_>,
    stalls: &HostStalls,
) -> Result<Outcome> {
    let started = std::time::Instant::now();
    let panics_before = PANICS.load(Ordering::SeqCst);
    let outcome = runtime.block_on(case.run(on));
    let mut outcome = outcome.with_context(|| format!("chaos case {}", case.name))?;
    outcome.panics += PANICS.load(Ordering::SeqCst) - panics_before;
    let since = unix_ms() - started.elapsed().as_secs_f64() * 1e3;
    outcome.in_host_stalls(
        stalls
            .seen()
            .into_iter()
            .filter(|s| s.from_unix_ms >= since)
            .collect(),
    );
    outcome.judge();
    eprintln!(
        "  {} in {:.1} s{}",
        if outcome.failures.is_empty() {
            "passed"
        } else {
            "FAILED"
        },
        started.elapsed().as_secs_f64(),
        outcome
            .failures
            .iter()
            .map(|f| format!("\n  - {f}"))
            .collect::<String>()
    );
    Ok(outcome)
}

/// The outcomes as the Markdown table of RELIABILITY.md.
fn table(outcomes: &[Outcome]) -> String {
    let ms = |v: Option<f64>| v.map_or("–".to_string(), |x| format!("{x:.0}"));
    let mut t = String::from(
        "| case | clock | panics | rho err RMS [m] | rho trk RMS [m] | det J > thr, straight | \
         min separation [m] | saturated | misses | dropped | robot stops | detection [ms] | \
         recovery [ms] | standby, recorder | verdict |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for o in outcomes {
        let verdict = if o.failures.is_empty() {
            "pass".to_string()
        } else {
            format!("FAIL: {}", o.failures.join("; "))
        };
        let longest = o
            .stops
            .iter()
            .map(|e| e.ms_without_command)
            .reduce(f64::max);
        let stops = match (o.stops.len(), o.clock) {
            (0, _) => "0".to_string(),
            (n, "realtime") => {
                let stalled = match o.stops_in_host_stalls {
                    0 => String::new(),
                    k => {
                        let worst = o.host_stalls.iter().map(|s| s.ms).fold(0.0, f64::max);
                        format!(", {k} in a stall of the whole host of up to {worst:.0} ms")
                    }
                };
                format!(
                    "{n} (≤ {:.0} ms without a command{stalled})",
                    longest.unwrap_or(0.0)
                )
            }
            (n, _) => format!(
                "{n} (after {} ticks without a command)",
                o.stops
                    .iter()
                    .map(|e| e.ticks_without_command)
                    .max()
                    .unwrap_or(0)
            ),
        };
        let standby = if matches!(o.fault, Fault::KillRouter { .. }) {
            format!("longest gap in commands {:.0} ms", o.command_gap_ms)
        } else if o.fault.has_standby() {
            format!(
                "took over in {} ms; longest gap in commands {:.0} ms; {} refused for an old term",
                ms(o.takeover_ms),
                o.command_gap_ms,
                o.refused_old_term
            )
        } else if !o.recordings.is_empty() {
            o.recordings
                .iter()
                .enumerate()
                .map(|(i, r)| {
                    format!(
                        "file {}: {} samples, {}",
                        i + 1,
                        r.samples,
                        match (r.complete, r.lost_before_kill_s) {
                            (true, _) => "complete".to_string(),
                            (false, Some(s)) => format!("readable to {s:.2} s before the kill"),
                            (false, None) => "cut short".to_string(),
                        }
                    )
                })
                .collect::<Vec<_>>()
                .join("; ")
                + &o.recorded
                    .as_ref()
                    .map_or(String::new(), |a| format!("; together {}", a.line()))
        } else {
            "–".to_string()
        };
        t += &format!(
            "| {} | {} | {} | {:.4} | {:.4} | {:.3} | {:.3}{} | {:.1} | {} | {} | {stops} | {} | {} | {standby} | {verdict} |\n",
            o.case,
            o.clock,
            o.panics,
            o.est_err_rms,
            o.track_rho_rms,
            o.detj_above_straight,
            o.min_separation,
            o.collisions
                .map_or(String::new(), |c| format!(" ({c} collisions)"))
                + &o.safety.map_or(String::new(), |g| format!(
                    "; filter changed {} robot-ticks, held {}",
                    g.interventions(),
                    g.held
                )),
            o.saturated,
            o.deadline_misses,
            o.messages_dropped,
            ms(o.detection_ms),
            ms(o.recovery_ms),
        );
    }
    t
}
