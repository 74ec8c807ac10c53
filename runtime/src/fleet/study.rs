//! The delay study through the live agents. In lockstep each delay is the
//! study's own scenario variant (the offline study's numbers exactly); in
//! realtime it is injected, as a fraction of Tc, on every follower's command
//! and view keys and held on the wall clock.

use anyhow::{Context, Result, anyhow};
use formation_leader::pairs::ControllerKind;
use std::path::PathBuf;

use formation_sim::scenario::Scenario;
use formation_sim::study::{Study, cases, delay_variants, jobs};
use formation_wire::impair::Impairment;
use formation_wire::keys::Key;
use formation_wire::msg::RobotId;

use super::FleetRun;
use crate::ClockMode;
use crate::impair::NetRules;

/// How `study delay` runs over Zenoh.
pub struct ZenohStudy {
    /// The scenario as the agents load it (a built-in name or a file).
    pub scenario: String,
    /// How time advances.
    pub clock: ClockMode,
    /// Fleets at once, each on its own hub.
    pub jobs: usize,
}

/// Every delay x controller x seed as a fleet of its own, `z.jobs` at a time.
pub fn delay_study(
    z: &ZenohStudy,
    delays: &[f64],
    controllers: &[ControllerKind],
    seeds: &[u64],
    progress: &(dyn Fn() + Sync),
) -> Result<Study> {
    let base = formation_sim::registry::load(&z.scenario)?;
    let cases = cases(&delay_variants(&base, delays), controllers);
    let jobs = jobs(&cases, seeds);
    let variants = VariantFiles::new()?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let metrics = runtime.block_on(async {
        let limit = std::sync::Arc::new(tokio::sync::Semaphore::new(z.jobs.max(1)));
        let mut set = tokio::task::JoinSet::new();
        for (i, (c, seed)) in jobs.iter().copied().enumerate() {
            let controller = cases[c].controller;
            let delay = cases[c]
                .variant
                .value
                .expect("a delay variant has its delay");
            let (scenario, rules) = match z.clock {
                ClockMode::Lockstep => (
                    variants.file(c, &cases[c].variant.scenario)?,
                    NetRules::none(),
                ),
                ClockMode::Realtime => (z.scenario.clone(), injected(&base, delay)?),
            };
            let run = FleetRun {
                scenario,
                clock: z.clock,
                seed,
                rules,
                ..FleetRun::default()
            };
            let limit = limit.clone();
            set.spawn(async move {
                let _permit = limit.acquire().await.expect("never closed");
                let finished = run.run(controller, &format!("study{i}")).await?;
                anyhow::Ok((i, finished.metrics(finished.trace())))
            });
        }
        let mut metrics = vec![None; jobs.len()];
        while let Some(done) = set.join_next().await {
            let (i, m) = done.map_err(|e| anyhow!("a study run panicked: {e}"))??;
            metrics[i] = Some(m);
            progress();
        }
        anyhow::Ok(
            metrics
                .into_iter()
                .map(|m| m.expect("every job ran"))
                .collect(),
        )
    })?;
    Ok(Study::assemble("delay", &cases, seeds, metrics))
}

/// `delay` periods injected on every follower's command and view keys.
fn injected(base: &Scenario, delay: f64) -> Result<NetRules> {
    let mut rules = NetRules::none();
    for f in 1..=base.followers() as RobotId {
        let imp = Impairment {
            delay: delay * base.tc,
            ..Default::default()
        };
        rules.push(&Key::Cmd(f).relative(), imp)?;
        rules.push(&Key::View(f).relative(), imp)?;
    }
    Ok(rules)
}

/// The study's scenario variants as files the agents load, in a directory
/// of their own that goes with the study.
struct VariantFiles(PathBuf);

impl VariantFiles {
    fn new() -> Result<VariantFiles> {
        let dir = std::env::temp_dir().join(format!(
            "formation-study-{}-{}",
            std::process::id(),
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .unwrap_or_default()
                .as_nanos()
        ));
        std::fs::create_dir_all(&dir).with_context(|| format!("cannot make {}", dir.display()))?;
        Ok(VariantFiles(dir))
    }

    /// Case `c`'s scenario, written once; its path.
    fn file(&self, c: usize, s: &Scenario) -> Result<String> {
        let path = self.0.join(format!("case-{c}.toml"));
        if !path.exists() {
            let text = toml::to_string(s).context("a scenario is a TOML table")?;
            std::fs::write(&path, text)
                .with_context(|| format!("cannot write {}", path.display()))?;
        }
        Ok(path.display().to_string())
    }
}

impl Drop for VariantFiles {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
