//! `formation secure init`: the router configuration and every agent's
//! credentials for a scenario or a host file, by least privilege
//! (formation_runtime::secure derives the rights from the agents' nodes).

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;
use formation_runtime::secure::{self, AGENTS, Init, Member, Tls};
use formation_wire::keys::{DEFAULT_FLEET, Fleet, Role};

use crate::flags::AgentFlags;

#[derive(clap::Args)]
pub struct SecureArgs {
    #[command(subcommand)]
    command: SecureCommand,
}

#[derive(clap::Subcommand)]
enum SecureCommand {
    /// Write router.json5, the router's credentials.txt and agents/<user>.txt
    /// (a random password each, mode 0600) for every agent of a fleet.
    Init(InitArgs),
}

#[derive(clap::Args)]
struct InitArgs {
    /// A built-in scenario (paper, paper-text, chain-N, wedge-N) or a TOML file.
    #[arg(long, default_value = "paper")]
    scenario: String,
    /// Replace the scenario's followers by Q generated ones (as `simulate --followers`).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=10_000))]
    followers: Option<u64>,
    /// A host file (as deploy/fleet.conf): one user per agent line; default one
    /// agent per robot, the sim, the leader, the monitor, a recorder and a viewer.
    #[arg(long, value_name = "FILE")]
    hosts: Option<PathBuf>,
    /// The fleet: every key is under this prefix.
    #[arg(long, default_value = DEFAULT_FLEET)]
    fleet: String,
    /// Endpoints the router listens on (default tcp/0.0.0.0:7447, or
    /// tls/0.0.0.0:7447 with --tls).
    #[arg(long)]
    listen: Vec<String>,
    /// Mutual TLS as well: a CA, the router's certificate and one client
    /// certificate per agent (agents/<user>.pem, .key); the ACL then asks for
    /// both the user and the certificate of that name.
    #[arg(long)]
    tls: bool,
    /// With --tls: the names agents reach the router by (DNS or IP).
    #[arg(long = "tls-name", default_values_t = ["localhost".to_string(), "127.0.0.1".to_string()])]
    tls_names: Vec<String>,
    /// The directory to write.
    #[arg(long)]
    out: PathBuf,
    /// Replace credentials already in --out.
    #[arg(long)]
    force: bool,
}

pub fn secure(args: SecureArgs) -> Result<()> {
    let SecureCommand::Init(args) = args.command;
    let fleet = Fleet::new(&args.fleet)?;
    let mut s = formation_sim::registry::load(&args.scenario)?;
    if let Some(q) = args.followers {
        s = s.with_generated_followers(q as usize);
    }
    let members = match &args.hosts {
        Some(file) => {
            let text = std::fs::read_to_string(file)
                .with_context(|| format!("cannot read {}", file.display()))?;
            secure::members_of_hosts(file, &text, host_member)?
        }
        None => secure::members_of_scenario(&s),
    };
    let grants = secure::grants(&s, &fleet, &members)?;
    let listen = if args.listen.is_empty() {
        let protocol = if args.tls { "tls" } else { "tcp" };
        vec![format!("{protocol}/0.0.0.0:7447")]
    } else {
        args.listen
    };
    for endpoint in &listen {
        formation_runtime::bus::check_endpoint(endpoint)?;
    }
    let init = Init {
        fleet: &fleet,
        grants: &grants,
        listen: &listen,
        tls: args.tls.then_some(Tls {
            router_names: args.tls_names,
        }),
        force: args.force,
    };
    let written = init.write(&args.out)?;
    let out = args.out.display();
    println!(
        "{} users, {} files in {out} (passwords not shown: {out}/{AGENTS}/<user>.txt, mode 0600)",
        grants.len(),
        written.len()
    );
    println!("  router: cd {out} && formation router --config router.json5");
    let flags = if args.tls {
        format!(
            " --tls-ca {out}/ca.pem --tls-client-cert {out}/{AGENTS}/leader.pem \
             --tls-client-key {out}/{AGENTS}/leader.key"
        )
    } else {
        String::new()
    };
    println!(
        "  agent:  formation agent leader --mode client --connect {} --credentials {out}/{AGENTS}/leader.txt{flags}",
        listen[0].replace("0.0.0.0", "<router>")
    );
    Ok(())
}

/// One line of a host file, parsed as `formation` would parse it.
#[derive(Parser)]
#[command(name = "formation", no_binary_name = true)]
enum HostCommand {
    Agent(Box<AgentFlags>),
    Record,
    Watch,
    Router,
}

/// Who a host file's command runs: none for a router.
fn host_member(words: &[&str]) -> Result<Option<Member>, String> {
    match HostCommand::try_parse_from(words) {
        Ok(HostCommand::Agent(a)) => Ok(Some(Member {
            role: a.role,
            ids: a.ids,
        })),
        Ok(HostCommand::Record) => Ok(Some(Member::of(Role::Recorder))),
        Ok(HostCommand::Watch) => Ok(Some(Member::of(Role::Watcher))),
        Ok(HostCommand::Router) => Ok(None),
        Err(e) => Err(e.to_string().lines().next().unwrap_or("").to_string()),
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;

    #[test]
    fn the_host_file_of_deploy_names_every_agent() {
        let file = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/deploy/fleet.conf"));
        let text = std::fs::read_to_string(file).unwrap();
        let users: Vec<String> = secure::members_of_hosts(file, &text, host_member)
            .unwrap()
            .iter()
            .map(Member::user)
            .collect();
        assert_eq!(
            users,
            ["monitor", "leader", "robot0", "robot1", "robot2", "sim"]
        );
        let err = secure::members_of_hosts(Path::new("h"), "a 1.2.3.4 agent pilot\n", host_member)
            .unwrap_err();
        assert!(err.to_string().starts_with("h:1: "), "{err}");
    }
}
