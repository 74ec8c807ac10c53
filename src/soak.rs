//! `formation chaos --soak MINUTES`: run after run of the paper's fleet on
//! the wall clock, each under one to three of the campaign's process faults
//! drawn at random (at one instant or at several), with a hot standby, the
//! leader behind a relay and two routers in every run; after each run the
//! fleet's invariants are checked, and the table says which held.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use formation_leader::pairs::ControllerKind;
use formation_runtime::fleet::faults::rig::WallClockRun;
use formation_runtime::fleet::faults::soak::{
    CAMPAIGN_GROWTH_MIB, EXTRAS, RUN_S, SoakRun, check, draw,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use tokio::time::Instant;

/// What a soak gave.
#[derive(Debug, Serialize)]
struct Soak {
    minutes: f64,
    seed: u64,
    controller: &'static str,
    runs: Vec<SoakRun>,
    /// Faults drawn, by kind.
    drawn: BTreeMap<String, usize>,
    /// This process's growth in peak memory from the first run to the last (MiB).
    campaign_growth_mib: f64,
    failures: Vec<String>,
}

/// Runs the soak for `minutes` (the run under way when they are up is finished).
pub fn soak(
    minutes: f64,
    controller: ControllerKind,
    seed: u64,
    logs: &Path,
    out: Option<&Path>,
    json: bool,
) -> Result<()> {
    if !(minutes > 0.0 && minutes.is_finite()) {
        bail!("--soak wants a positive number of minutes, not {minutes}");
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let exe = std::env::current_exe().context("cannot find the formation executable")?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let followers = formation_sim::scenario::Scenario::paper().followers();
    let started = Instant::now();
    let until = started + Duration::from_secs_f64(minutes * 60.0);
    let mut runs = Vec::new();
    let mut drawn: BTreeMap<String, usize> = BTreeMap::new();
    while Instant::now() < until {
        let index = runs.len();
        let faults = draw(&mut rng, followers);
        let names: Vec<String> = faults
            .iter()
            .map(|(at, f)| format!("{} at {at} s", f.label()))
            .collect();
        eprintln!(
            "soak run {} ({:.1} of {minutes} min): {}",
            index + 1,
            started.elapsed().as_secs_f64() / 60.0,
            names.join(", ")
        );
        for (_, f) in &faults {
            *drawn.entry(f.label()).or_default() += 1;
        }
        let run = WallClockRun {
            exe: exe.clone(),
            schedule: faults.clone(),
            extras: EXTRAS,
            controller,
            seed: seed + index as u64,
            duration: RUN_S,
            dir: logs.join(format!("soak{index:03}")),
            tag: format!("soak{index}"),
        };
        let run = runtime
            .block_on(run.run())
            .with_context(|| format!("soak run {}", index + 1))?;
        let r = check(index, faults, &run);
        // A run that held keeps its logs; its recordings (10 MB each) go.
        if r.failures.is_empty() {
            for file in &run.recordings {
                let _ = std::fs::remove_file(file);
            }
        }
        eprintln!(
            "  {}{}",
            if r.failures.is_empty() {
                "invariants held"
            } else {
                "INVARIANTS BROKEN"
            },
            r.failures
                .iter()
                .map(|f| format!("\n  - {f}"))
                .collect::<String>()
        );
        runs.push(r);
    }
    let growth = match (runs.first(), runs.last()) {
        (Some(a), Some(b)) => b.campaign_rss_mib - a.campaign_rss_mib,
        _ => 0.0,
    };
    let mut failures: Vec<String> = runs
        .iter()
        .filter(|r| !r.failures.is_empty())
        .map(|r| format!("run {}: {}", r.run + 1, r.failures.join("; ")))
        .collect();
    if growth > CAMPAIGN_GROWTH_MIB {
        failures.push(format!(
            "this process's memory grew by {growth:.0} MiB over the soak (limit {CAMPAIGN_GROWTH_MIB} MiB)"
        ));
    }
    let soak = Soak {
        minutes,
        seed,
        controller: controller.as_str(),
        runs,
        drawn,
        campaign_growth_mib: growth,
        failures,
    };
    let text = serde_json::to_string_pretty(&soak)?;
    let table = table(&soak);
    if let Some(dir) = out {
        crate::output::write_files(dir, &[("soak.json", &text), ("soak.md", &table)])?;
    }
    if json {
        println!("{text}");
    } else {
        print!("{table}");
    }
    if !soak.failures.is_empty() {
        bail!(
            "{} of {} soak runs broke an invariant",
            soak.runs.iter().filter(|r| !r.failures.is_empty()).count(),
            soak.runs.len()
        );
    }
    Ok(())
}

/// The soak as Markdown: a row a run, then the summary.
fn table(soak: &Soak) -> String {
    let mut t = String::from(
        "| run | faults (time struck) | ticks | takeovers | term changes | refused, old term | \
         robot stops | min separation [m] (robots, t [s]) | filter changed, held [robot-ticks] | back in 2σ [ms] | \
         agents' peak RSS [MiB] | invariants |\n\
         |---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in &soak.runs {
        let faults: Vec<String> = r
            .faults
            .iter()
            .map(|(at, f)| format!("{} ({at} s)", f.label()))
            .collect();
        t += &format!(
            "| {} | {} | {} | {} | {} | {} | {} | {:.3}{} | {} | {} | {:.0} | {} |\n",
            r.run + 1,
            faults.join(", "),
            r.ticks,
            r.takeovers,
            r.term_changes,
            r.refused_old_term,
            r.robot_stops,
            r.min_separation,
            r.closest.as_ref().map_or(String::new(), |c| format!(
                " ({}–{}, {:.2})",
                c.robots.0, c.robots.1, c.t
            )),
            r.safety.map_or("off".to_string(), |g| format!(
                "{}, {}",
                g.interventions(),
                g.held
            )),
            r.back_in_2_sigma_ms
                .map_or("–".to_string(), |ms| format!("{ms:.0}")),
            r.agent_peak_rss_mib,
            if r.failures.is_empty() {
                "held".to_string()
            } else {
                format!("BROKEN: {}", r.failures.join("; "))
            }
        );
    }
    let held = soak.runs.iter().filter(|r| r.failures.is_empty()).count();
    let faults: usize = soak.drawn.values().sum();
    t += &format!(
        "\n{} runs in {} min (seed {}, {}): {faults} faults drawn ({}); invariants held in {held} of {} runs; \
         this process's peak memory grew {:.1} MiB.\n",
        soak.runs.len(),
        soak.minutes,
        soak.seed,
        soak.controller,
        soak.drawn
            .iter()
            .map(|(k, n)| format!("{k} {n}"))
            .collect::<Vec<_>>()
            .join(", "),
        soak.runs.len(),
        soak.campaign_growth_mib,
    );
    t
}
