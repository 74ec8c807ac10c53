//! A fleet across hosts: the router, the sim, the leader, the robots
//! and the monitor each in its own network namespace (deploy/netns.sh), in
//! lockstep through the router, give the metrics of `formation simulate`.
//! Ignored unless asked for (it needs root); it fails where namespaces cannot be made.

use std::process::Command;

use crate::common::simulate_json;

const NETNS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/deploy/netns.sh");
/// Not the script's default, so that a user's own hosts are left alone.
const PREFIX: &str = "fmtest";

fn netns(args: &[&str]) -> std::process::Output {
    Command::new("bash")
        .arg(NETNS)
        .args(args)
        .env("NETNS_PREFIX", PREFIX)
        .env("FORMATION", env!("CARGO_BIN_EXE_formation"))
        .output()
        .expect("bash runs")
}

/// Why namespaces cannot be made here, if they cannot.
fn unavailable() -> Option<String> {
    let probe = format!("{PREFIX}-probe-{}", std::process::id());
    match Command::new("ip").args(["netns", "add", &probe]).output() {
        Err(e) => Some(format!("no `ip` command: {e}")),
        Ok(o) if !o.status.success() => Some(format!(
            "cannot make a network namespace: {}",
            String::from_utf8_lossy(&o.stderr).trim()
        )),
        Ok(_) => {
            let _ = Command::new("ip")
                .args(["netns", "delete", &probe])
                .output();
            None
        }
    }
}

/// Takes the hosts down however the test ends.
struct Hosts;

impl Drop for Hosts {
    fn drop(&mut self) {
        let o = netns(&["down"]);
        assert!(
            o.status.success(),
            "down: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
}

#[test]
#[ignore = "needs root (or CAP_NET_ADMIN) and the ip command, for network namespaces"]
fn a_fleet_in_network_namespaces_gives_the_offline_metrics() {
    if let Some(why) = unavailable() {
        panic!("this test needs network namespaces: {why}");
    }
    let _hosts = Hosts;
    for _ in 0..2 {
        // `up` twice: it is idempotent.
        let o = netns(&["up"]);
        assert!(
            o.status.success(),
            "up: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
    let run = netns(&["run", "--seed", "3", "--controller", "switching"]);
    assert!(
        run.status.success(),
        "run: {}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert_eq!(
        String::from_utf8_lossy(&run.stdout),
        simulate_json("switching", 3)
    );
    // No address of the fleet leaked into the machine's own namespace.
    let addrs = Command::new("ip").args(["-o", "addr"]).output().unwrap();
    assert!(!String::from_utf8_lossy(&addrs.stdout).contains("10.77.0."));
}

#[test]
fn every_deploy_config_loads() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/deploy");
    for name in [
        "router.json5",
        "router2.json5",
        "client.json5",
        "client2.json5",
        "peer.json5",
        "zenohd.json5",
        "secure/router.json5",
    ] {
        let path = format!("{dir}/{name}");
        if let Err(e) = zenoh::Config::from_file(&path) {
            panic!("{name}: {e}");
        }
    }
}
