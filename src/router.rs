//! `formation router`: a Zenoh router (the zenoh crate in router mode) for
//! fleets that span hosts. Agents join it as clients (or peers) with
//! `--connect tcp/<host>:7447`; it routes every fleet's keys until Ctrl-C.

use std::path::PathBuf;

use anyhow::{Context, Result, anyhow};

use formation_runtime::bus::{NetConfig, SessionMode};
use formation_runtime::sched::Sched;

#[derive(clap::Args)]
pub struct RouterArgs {
    /// Endpoints to listen on (default tcp/0.0.0.0:7447, as zenohd).
    #[arg(long)]
    listen: Vec<String>,
    /// A Zenoh JSON5 configuration (e.g. deploy/router.json5 or deploy/secure/router.json5);
    /// --listen overrides its endpoints.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Routers or peers to connect to (a second router, for example).
    #[arg(long)]
    connect: Vec<String>,
    /// TLS: the router's certificate and key (PEM), to listen on `tls/` endpoints.
    #[arg(long, value_name = "PEM", requires = "tls_key")]
    tls_cert: Option<PathBuf>,
    #[arg(long, value_name = "PEM", requires = "tls_cert")]
    tls_key: Option<PathBuf>,
    /// The router carries the control loops' samples: its threads take the
    /// realtime class SCHED_RR where the host allows it, as a realtime
    /// agent's do (docs/running.md); `normal` keeps the ordinary class.
    #[arg(long, value_parser = crate::flags::choice::<Sched>(), default_value = "realtime")]
    sched: Sched,
}

/// Enters the router's scheduling class: first in `main`, before any thread.
pub fn enter_sched(args: &RouterArgs) {
    formation_runtime::sched::enter_and_say(args.sched, true);
}

pub async fn router(args: RouterArgs) -> Result<()> {
    let listen = if args.listen.is_empty() && args.config.is_none() {
        vec!["tcp/0.0.0.0:7447".to_string()]
    } else {
        args.listen
    };
    let shown = if listen.is_empty() {
        "the endpoints of its config".to_string()
    } else {
        listen.join(", ")
    };
    let net = NetConfig {
        zenoh_config: args.config,
        mode: Some(SessionMode::Router),
        connect: args.connect,
        listen,
        tls_cert: args.tls_cert,
        tls_key: args.tls_key,
        ..NetConfig::default()
    };
    let session = net.open().await.context("cannot start the router")?;
    // One line on stdout, once listening, for scripts that wait for the router.
    println!("router {} listening on {shown}", session.zid());
    tokio::signal::ctrl_c()
        .await
        .map_err(|e| anyhow!("cannot wait for Ctrl-C: {e}"))?;
    session
        .close()
        .await
        .map_err(|e| anyhow!("closing the router: {e}"))
}
