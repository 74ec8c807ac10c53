//! What least privilege costs the router: the same fleet, an
//! agent per robot, through a `formation router` with no ACL, with the
//! configuration `formation secure init` generates for it (every agent its
//! own user and rules), and with that over mutual TLS; the three runs in
//! turn, so that the machine's load falls on each alike.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use formation_leader::pairs::ControllerKind;
use formation_runtime::ClockMode;
use formation_runtime::fleet::agent::FleetConfig;
use formation_runtime::fleet::process::{Logs, Proc, free_port, wait_listening};
use formation_runtime::fleet::{FleetPlan, Hub, Launch, LiveFleet, RuntimeFigures, fleet_of};

use super::Figure;

/// How the router is set up.
#[derive(Clone, Copy, PartialEq)]
enum Guard {
    /// No authentication, no ACL.
    Open,
    /// `secure init`'s users and ACL.
    Acl,
    /// The same over mutual TLS.
    AclTls,
}

impl Guard {
    const ALL: [Guard; 3] = [Guard::Open, Guard::Acl, Guard::AclTls];

    fn name(self) -> &'static str {
        match self {
            Guard::Open => "open",
            Guard::Acl => "acl",
            Guard::AclTls => "acl_tls",
        }
    }
}

/// The lockstep tick (and in the full bench the realtime camera-to-command
/// p99) of the scenario through each router, and the ACL's cost as a ratio.
pub(super) fn acl_figures(rt: &tokio::runtime::Runtime, quick: bool) -> Result<Vec<Figure>> {
    let exe = std::env::current_exe().context("cannot find the formation executable")?;
    // --quick: the paper's fleet, lockstep only, enough to see the rules apply.
    let (scenario, q, seconds, reps) = if quick {
        ("paper", 2, 1.0, 1)
    } else {
        ("wedge-100", 100, 5.0, 2)
    };
    let clocks: &[ClockMode] = if quick {
        &[ClockMode::Lockstep]
    } else {
        &[ClockMode::Lockstep, ClockMode::Realtime]
    };
    let mut figures = Vec::new();
    for &clock in clocks {
        let mut values: Vec<Vec<f64>> = vec![Vec::new(); Guard::ALL.len()];
        for rep in 0..reps {
            for (i, guard) in Guard::ALL.into_iter().enumerate() {
                let tag = format!("bench-acl-{}-{rep}", guard.name());
                // Realtime at Tc = 100 ms: twice the scenario's time, 100 ticks.
                let seconds = if clock == ClockMode::Realtime && !quick {
                    2.0 * seconds
                } else {
                    seconds
                };
                let fig =
                    rt.block_on(guarded_fleet(&exe, scenario, clock, seconds, guard, &tag))?;
                values[i].push(match clock {
                    ClockMode::Lockstep => fig.loop_s * 1e6 / fig.ticks as f64,
                    ClockMode::Realtime if fig.command_latency_us.count == 0 => f64::NAN,
                    ClockMode::Realtime => fig.command_latency_us.p99 as f64,
                });
            }
        }
        let (what, unit_id) = match clock {
            ClockMode::Lockstep => ("lockstep tick", "tick_us"),
            ClockMode::Realtime => ("realtime (Tc = 100 ms) camera-to-command p99", "p99_us"),
        };
        let clock_id = match clock {
            ClockMode::Lockstep => "lockstep",
            ClockMode::Realtime => "realtime",
        };
        let open = super::median(&values[0]);
        for (guard, xs) in Guard::ALL.into_iter().zip(&values) {
            figures.push(Figure::of(
                format!("secure.q{q}.{clock_id}.{}_{unit_id}", guard.name()),
                format!(
                    "secure: {what} through a router, {}, q = {q}, an agent per robot",
                    match guard {
                        Guard::Open => "no ACL",
                        Guard::Acl => "secure init's ACL",
                        Guard::AclTls => "secure init's ACL over mutual TLS",
                    }
                ),
                "us",
                xs.clone(),
                None,
            ));
        }
        let acl = super::median(&values[1]);
        let tls = super::median(&values[2]);
        let lockstep = clock == ClockMode::Lockstep;
        figures.push(Figure::of(
            format!("secure.q{q}.{clock_id}.acl_overhead"),
            format!("secure: {what} with the ACL over without, q = {q}"),
            "x",
            vec![acl / open],
            lockstep.then_some(1.1),
        ));
        figures.push(Figure::of(
            format!("secure.q{q}.{clock_id}.tls_overhead"),
            format!("secure: {what} with the ACL over mutual TLS over without, q = {q}"),
            "x",
            vec![tls / open],
            None,
        ));
    }
    Ok(figures)
}

/// One run of `scenario` through a router set up by `guard`, every agent a
/// child process logged in as its own user where the router asks for one.
async fn guarded_fleet(
    exe: &Path,
    scenario: &str,
    clock: ClockMode,
    seconds: f64,
    guard: Guard,
    tag: &str,
) -> Result<RuntimeFigures> {
    let dir = std::env::temp_dir().join(format!("formation-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let fleet = fleet_of(ControllerKind::Switching, tag)?;
    let port = free_port()?;
    let tls = guard == Guard::AclTls;
    let endpoint = format!("{}/127.0.0.1:{port}", if tls { "tls" } else { "tcp" });
    if guard != Guard::Open {
        let mut init = Command::new(exe);
        init.args(["secure", "init", "--scenario", scenario, "--fleet"])
            .arg(fleet.name())
            .args(["--listen", &endpoint, "--out"])
            .arg(&dir)
            .arg("--force");
        if tls {
            init.arg("--tls");
        }
        let out = init.output().context("cannot run formation secure init")?;
        if !out.status.success() {
            bail!(
                "formation secure init failed: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
    }
    // The generated configuration names its files relative to its folder.
    let mut router = Command::new(exe);
    router
        .current_dir(&dir)
        .args(["router", "--listen", &endpoint])
        .stdout(Stdio::null())
        .stderr(Stdio::null());
    if guard != Guard::Open {
        router.args(["--config", formation_runtime::secure::ROUTER_CONFIG]);
    }
    let _router = Proc::spawn(&mut router, "router")?;
    wait_listening(port, Duration::from_secs(30))?;
    // An agent per robot: at 100 of them two cores keep Tc = 100 ms, not 10.
    let slow = clock == ClockMode::Realtime && scenario != "paper";
    let args = FleetConfig {
        clock,
        duration: Some(seconds),
        tc: slow.then_some(0.1),
        startup_s: 120,
        ..FleetConfig::of(scenario)
    };
    let mut plan = FleetPlan::new(fleet, args, ControllerKind::Switching, 1);
    plan.hub = Hub::Router(vec![endpoint]);
    plan.launch = Launch::Processes {
        exe: exe.to_path_buf(),
        logs: Logs::Dir(dir.clone()),
    };
    plan.login = (guard != Guard::Open).then(|| (dir.clone(), tls));
    let figures = LiveFleet::start(plan).await?.finish().await?.figures();
    let _ = std::fs::remove_dir_all(&dir);
    Ok(figures)
}
