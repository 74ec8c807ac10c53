//! `formation view` and `run --foxglove`: a live view of a fleet in the
//! Foxglove app (the view is [`formation_viz`], its Zenoh side
//! [`formation_runtime::view`]).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use anyhow::{Context, Result};
use formation_runtime::bus::NetArgs;
use formation_runtime::view::{LiveView, ViewStats};
use formation_sim::Scenario;
use formation_viz::{LiveServer, Viewer};
use formation_wire::keys::{DEFAULT_FLEET, Fleet};
use tokio::sync::oneshot;
use tokio::task::JoinHandle;

#[derive(clap::Args)]
pub struct ViewArgs {
    /// The fleet to show (default: any under formation/default, such as the
    /// fleets of `formation run`, one at a time).
    #[arg(long)]
    fleet: Option<String>,
    /// The scenario the fleet runs: the view draws its nominal positions and
    /// threshold from it.
    #[arg(long, default_value = "paper")]
    scenario: String,
    /// Where the Foxglove app connects (ws://ADDR).
    #[arg(long, value_name = "ADDR", default_value = formation_viz::DEFAULT_ADDR)]
    foxglove: String,
    /// Stop after this many seconds (default: at Ctrl-C).
    #[arg(long)]
    duration_s: Option<f64>,
    #[command(flatten)]
    net: NetArgs,
}

/// How long a view waits before it says it has heard nothing, and why.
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

/// A view running on a session.
pub struct Running {
    stop: oneshot::Sender<()>,
    task: JoinHandle<formation_runtime::error::Result<LiveView>>,
    heard: Arc<AtomicU64>,
    addr: String,
}

/// Starts a Foxglove server on `addr` showing `fleet` (or any fleet under the
/// default) as `session` hears it.
pub async fn start(
    addr: &str,
    s: &Scenario,
    fleet: Option<Fleet>,
    session: &zenoh::Session,
) -> Result<Running> {
    let server = LiveServer::start(addr, "formation", &[], None, None).await?;
    let addr = server.addr().to_string();
    eprintln!(
        "Foxglove: open the app, \"Open connection\", ws://{addr}; the layout is docs/foxglove-layout.json"
    );
    let expr = match &fleet {
        Some(f) => f.all(),
        None => Fleet::new(DEFAULT_FLEET)?.all(),
    };
    let heard = Arc::new(AtomicU64::new(0));
    let live = LiveView {
        viewer: Viewer::new(
            s.clone(),
            fleet.map(|f| f.name().to_string()),
            Duration::from_secs(1),
        ),
        server,
        logs: Some(formation_viz::logs::listen(1024)),
        stats: ViewStats::default(),
        heard: heard.clone(),
    };
    let (stop, stopped) = oneshot::channel();
    let session = session.clone();
    let task = tokio::spawn(async move {
        live.watch(&session, &expr, async {
            let _ = stopped.await;
        })
        .await
    });
    Ok(Running {
        stop,
        task,
        heard,
        addr,
    })
}

impl Running {
    /// Samples heard so far.
    pub fn heard(&self) -> u64 {
        self.heard.load(Ordering::Relaxed)
    }

    /// Stops the view; a line on what it did.
    pub async fn stop(self) -> Result<String> {
        let _ = self.stop.send(());
        let live = self.task.await.context("the view panicked")??;
        let s = &live.stats;
        let line = format!(
            "view on ws://{}: {} samples shown in {} frames, {} dropped (queue full), {} undecodable",
            self.addr, s.samples, s.frames, s.dropped, s.undecodable
        );
        live.server.stop().await;
        Ok(line)
    }
}

pub async fn view(args: ViewArgs) -> Result<()> {
    let s = Scenario::load(&args.scenario)?;
    let fleet = args.fleet.as_deref().map(Fleet::new).transpose()?;
    let shown = fleet
        .as_ref()
        .map_or(format!("{DEFAULT_FLEET}/**"), |f| f.name().to_string());
    let session = args.net.or_local()?.open().await?;
    let running = start(&args.foxglove, &s, fleet, &session).await?;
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
    eprintln!("{}", running.stop().await?);
    session
        .close()
        .await
        .map_err(|e| anyhow::anyhow!("closing the Zenoh session: {e}"))
}
