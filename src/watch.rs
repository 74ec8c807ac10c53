//! `formation watch`: a running fleet live in the Foxglove app (what it shows
//! is [`formation_viz`]'s, its Zenoh side [`formation_runtime::watch`]).

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result};
use formation_runtime::bus::NetConfig;
use formation_runtime::watch::{self, Running};
use formation_sim::scenario::Scenario;
use formation_viz::logs::LogTap;
use formation_viz::pace::Pace;
use formation_wire::keys::{DEFAULT_FLEET, Fleet};

use crate::flags::NetFlags;

#[derive(clap::Args)]
pub struct WatchArgs {
    /// The fleet to show (default: any under formation/default, such as the
    /// fleets of `formation run`, one at a time).
    #[arg(long)]
    fleet: Option<String>,
    /// The scenario the fleet runs: the watch draws its nominal positions and
    /// threshold from it.
    #[arg(long, default_value = "paper")]
    scenario: String,
    /// Where the Foxglove app connects (ws://ADDR).
    #[arg(long, value_name = "ADDR", default_value = formation_viz::DEFAULT_ADDR)]
    foxglove: String,
    /// Stop after this many seconds (default: at Ctrl-C).
    #[arg(long)]
    duration_s: Option<f64>,
    /// Write the Foxglove layout for a fleet running --scenario to FILE and
    /// exit: plots of each follower up to four, of the fleet's worst and mean
    /// and its deepest follower beyond (import it in the app: Layout, Import).
    #[arg(long, value_name = "FILE")]
    layout: Option<PathBuf>,
    #[command(flatten)]
    display: DisplayArgs,
    #[command(flatten)]
    net: NetFlags,
}

/// How often a live watch sends, the same flag for `watch` and `run`.
#[derive(clap::Args, Clone, Copy, Debug)]
pub struct DisplayArgs {
    /// Frames a second of each of the watch's channels (the scene, the
    /// poses, every plot), in simulation time; each plot keeps, per period,
    /// its latest value and its worst error or closest pair. `formation
    /// record` keeps every sample.
    #[arg(long, value_name = "HZ", default_value_t = formation_viz::pace::DISPLAY_HZ)]
    pub display_hz: f64,
}

impl DisplayArgs {
    /// The pace it asks for, or why not.
    pub fn pace(&self) -> Result<Pace> {
        Ok(Pace::display(self.display_hz)?)
    }
}

/// How long a tool waits before it says it has heard nothing, and why.
pub const SILENCE: Duration = Duration::from_secs(5);

/// What to tell someone whose tool heard nothing.
pub fn silence_hint(what: &str, fleet: &str) -> String {
    format!(
        "{what} has heard nothing of {fleet} in {} s. Is `formation run` (or a fleet's \
         agents) running? On this host they are found with no flags; a fleet on other \
         hosts needs --connect tcp/ROUTER:7447, a fleet of another name --fleet NAME.",
        SILENCE.as_secs()
    )
}

/// Starts a watch and says where the app connects.
pub async fn start(
    addr: &str,
    s: &Scenario,
    fleet: Option<Fleet>,
    session: &formation_runtime::tools::Session,
    logs: &LogTap,
    display: DisplayArgs,
) -> Result<Running> {
    let running = watch::start(addr, s, fleet, session, logs, display.pace()?).await?;
    eprintln!(
        "Foxglove: open the app, \"Open connection\", ws://{}; load the layout {}",
        running.addr(),
        layout_hint(s)
    );
    Ok(running)
}

/// Which layout to load for a watch of `s`.
fn layout_hint(s: &Scenario) -> String {
    match s.name.as_str() {
        "paper" | "paper-text" => "docs/foxglove-layout.json".to_string(),
        "wedge-100" => "docs/foxglove-layout-fleet.json".to_string(),
        name => {
            format!("that `formation watch --layout FILE --scenario {name}` writes for this fleet")
        }
    }
}

/// Stops a watch; a line on what it did.
pub async fn stop(running: Running) -> Result<String> {
    let addr = running.addr().to_string();
    let s = running.stop().await?;
    Ok(format!(
        "view on ws://{addr}: {} samples shown in {} messages, {} dropped (queue full), {} not sent to slow clients, {} undecodable",
        s.samples, s.messages, s.dropped, s.held_back, s.undecodable
    ))
}

/// `formation watch`; the log panel shows the events of `logs`.
pub async fn watch(args: WatchArgs, logs: LogTap) -> Result<()> {
    let s = formation_sim::registry::load(&args.scenario)?;
    if let Some(file) = &args.layout {
        std::fs::write(file, formation_viz::layout::layout_file(&s))
            .with_context(|| format!("cannot write {}", file.display()))?;
        eprintln!(
            "wrote {}: the layout for {} ({} followers); in the app: Layout, Import from file",
            file.display(),
            s.name,
            s.followers()
        );
        return Ok(());
    }
    args.display.pace()?;
    let fleet = args.fleet.as_deref().map(Fleet::new).transpose()?;
    let shown = fleet
        .as_ref()
        .map_or(format!("{DEFAULT_FLEET}/**"), |f| f.name().to_string());
    let session = NetConfig::from(args.net.clone()).or_local()?.open().await?;
    let running = start(&args.foxglove, &s, fleet, &session, &logs, args.display).await?;
    let until = async {
        match args.duration_s {
            Some(t) => tokio::time::sleep(Duration::from_secs_f64(t.max(0.0))).await,
            None => std::future::pending().await,
        }
    };
    let silence = async {
        tokio::time::sleep(SILENCE).await;
        if running.heard() == 0 {
            eprintln!("{}", silence_hint("the view", &shown));
        }
        std::future::pending::<()>().await
    };
    tokio::select! {
        _ = until => {}
        _ = silence => {}
        _ = tokio::signal::ctrl_c() => {}
    }
    eprintln!("{}", stop(running).await?);
    Ok(formation_runtime::tools::close(session, Duration::from_secs(5)).await?)
}
