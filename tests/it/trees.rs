//! Formation trees: the paper as a tree file, the built-in large
//! formations offline, and lockstep over Zenoh equal to `simulate` with one
//! session per robot, with every robot on one session, and with every node
//! of the fleet on one session.

use std::process::{Command, Stdio};
use std::time::Duration;

use formation_leader::pairs::ControllerKind;
use formation_runtime::fleet::process::{Proc, free_port, wait_listening};
use formation_sim::offline::run;

use crate::cli::Scratch;
use crate::common::{PATIENT, formation_ok as formation};
use crate::zenoh::{assert_run_equals_simulate, quiet};

#[test]
fn the_paper_written_as_a_tree_of_depth_one_is_the_paper() {
    let dir = Scratch::new("tree-paper");
    let text = crate::common::paper_toml();
    let tree = text.replace("[[follower]]\n", "[[follower]]\nparent = 0\n");
    assert_eq!(tree.matches("parent = 0").count(), 2);
    let path = dir.0.join("paper-tree.toml");
    std::fs::write(&path, tree).unwrap();
    for controller in ["standard", "switching"] {
        let args = |scenario: &str| {
            let o = formation(&[
                "simulate",
                "--scenario",
                scenario,
                "--controller",
                controller,
                "--json",
            ]);
            String::from_utf8(o.stdout).unwrap()
        };
        assert_eq!(args(path.to_str().unwrap()), args("paper"), "{controller}");
    }
}

#[test]
fn a_follower_that_follows_itself_is_refused_with_its_field() {
    let dir = Scratch::new("tree-cycle");
    let text = crate::common::paper_toml();
    let path = dir.0.join("cycle.toml");
    std::fs::write(
        &path,
        text.replacen("[[follower]]\n", "[[follower]]\nparent = 2\n", 1)
            .replacen(
                "rho_des = 0.3\npsi_des = 3.9",
                "parent = 1\nrho_des = 0.3\npsi_des = 3.9",
                1,
            ),
    )
    .unwrap();
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_formation"))
        .args(["simulate", "--scenario", path.to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains("follower[0].parent") && err.contains("cycle"),
        "{err}"
    );
}

/// On wedge-100 the switching law keeps every robot apart and every pair
/// observable on most straight ticks. The standard law, which loses the
/// distances on the straight tracts (the paper's point), is measured and
/// printed: in a wedge of 0.4 m rows its drift brings neighbours into contact.
#[test]
fn wedge_100_offline_switching_keeps_every_robot_apart_and_every_pair_observable() {
    // The laws alone: the safety filter's own test is in the sim's runner.
    let mut s = formation_sim::registry::load("wedge-100").unwrap();
    s.safety.enabled = false;
    let contact = 2.0 * s.robot.radius.unwrap();
    for c in [ControllerKind::Standard, ControllerKind::Switching] {
        let m = run(&s, c, 1).metrics();
        let above: Vec<f64> = m.followers.iter().map(|f| f.detj_above.straight).collect();
        let least = above.iter().copied().fold(f64::INFINITY, f64::min);
        let saturated: f64 = m.followers.iter().map(|f| f.saturated.all).sum();
        println!(
            "wedge-100 {c:?}: {} collisions, closest {:.3} m (contact {contact} m), \
             |det J| above the threshold on >= {least:.3} of every pair's straight ticks, \
             {saturated} saturated commands",
            m.collisions.unwrap(),
            m.min_separation
        );
        if c == ControllerKind::Switching {
            assert_eq!(m.collisions, Some(0));
            assert!(m.min_separation > contact, "{}", m.min_separation);
            assert!(
                least > 0.5,
                "a pair observable on only {least} of its straight ticks"
            );
            // Commands stay within the limits nearly always, down to the 13th level.
            assert!(
                saturated < 0.01 * 4000.0 * 100.0,
                "{saturated} saturated commands"
            );
        }
    }
}

#[test]
fn lockstep_trees_over_zenoh_equal_simulate() {
    // chain-10: one session per robot; ten leader nodes on the leader's session.
    assert_run_equals_simulate(
        &[],
        &["--scenario", "chain-10", "--duration", "4"],
        "3",
        "switching",
    );
    // wedge-100 with every robot node on one session, and with one session each.
    let wedge = ["--scenario", "wedge-100", "--duration", "1"];
    assert_run_equals_simulate(&["--robots-per-session", "101"], &wedge, "4", "switching");
    assert_run_equals_simulate(&[], &wedge, "5", "standard");
    // Every node of the fleet on one session, talking inside the process.
    assert_run_equals_simulate(&["--one-session"], &wedge, "6", "switching");
    // With the robots' safety filter, their proximity frames and the leaders'
    // predictions of what the wheels applied.
    let safe = [&wedge[..2], &["--duration", "3", "--safety", "on"]].concat();
    assert_run_equals_simulate(&["--one-session"], &safe, "8", "standard");
    assert_run_equals_simulate(
        &["--one-session", "--processes"],
        &["--scenario", "chain-10", "--duration", "4"],
        "7",
        "standard",
    );
}

/// One host runs the sim, the leader nodes and robots 0 to 5 on one session;
/// another agent runs robots 6 to 10; an outside monitor records: one fleet,
/// whose metrics are those of `simulate`.
#[test]
fn a_host_agent_and_a_robot_agent_on_another_session_make_one_fleet() {
    let port = free_port().unwrap();
    let (listen, connect) = (
        format!("tcp/127.0.0.1:{port}"),
        format!("tcp/127.0.0.1:{port}"),
    );
    let common = [
        "--scenario",
        "chain-10",
        "--duration",
        "2",
        "--controller",
        "switching",
        "--seed",
        "3",
        "--no-multicast-scouting",
        PATIENT[0],
        PATIENT[1],
    ];
    let dir = Scratch::new("tree-hosts");
    let metrics = dir.0.join("monitor.json");
    let mut monitor = Proc::spawn(
        Command::new(env!("CARGO_BIN_EXE_formation"))
            .args(["agent", "monitor", "--listen", &listen])
            .args(common)
            .stdout(std::fs::File::create(&metrics).unwrap())
            .stderr(Stdio::null()),
        "monitor",
    )
    .unwrap();
    wait_listening(port, Duration::from_secs(30)).unwrap();
    let _robots = quiet(
        &[
            &["agent", "robot", "--id", "6-10", "--connect", &connect][..],
            &common,
        ]
        .concat(),
    );
    formation(
        &[
            &[
                "agent",
                "host",
                "--id",
                "0-5",
                "--await",
                "monitor",
                "--connect",
                &connect,
            ][..],
            &common,
        ]
        .concat(),
    );
    assert!(
        monitor
            .wait_exit(Duration::from_secs(60))
            .unwrap()
            .success()
    );
    let sim = formation(&[&["simulate", "--json"][..], &common[..8]].concat());
    let parse = |b: &[u8]| serde_json::from_slice::<serde_json::Value>(b).unwrap();
    assert_eq!(parse(&std::fs::read(&metrics).unwrap()), parse(&sim.stdout));
}

/// Every node on one session: the camera frames, views, commands and wheels
/// go round inside the process, so none is put on Zenoh, and runtime.json
/// counts each as unread; the truth, which the monitor reads, is not.
#[test]
fn a_fleet_on_one_session_counts_what_no_other_session_read() {
    let dir = crate::cli::Scratch::new("unread");
    let out = dir.0.join("out");
    crate::common::formation_ok(&[
        "run",
        "--scenario",
        "chain-10",
        "--duration",
        "1",
        "--controller",
        "switching",
        "--one-session",
        "--out",
        out.to_str().unwrap(),
    ]);
    let runtime: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("runtime.json")).unwrap()).unwrap();
    let unread = &runtime[0]["unread"];
    // 100 ticks of 1 s at Tc = 10 ms.
    for key in [
        "robot/0/camera",
        "robot/10/camera",
        "robot/3/view",
        "robot/3/cmd",
        "robot/10/wheels",
    ] {
        assert_eq!(unread[key], 100, "{key}: {unread}");
    }
    assert!(unread.get("sim/truth").is_none(), "{unread}");
    assert!(runtime[0]["sched"].is_string(), "{runtime}");
}
