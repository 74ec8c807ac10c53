//! Access control (issue 5): with deploy/secure/router.json5, agents join the
//! router as clients with their credentials; a rogue client that publishes on a
//! robot's command key is refused, so the run's metrics are those of
//! `formation simulate`, while the same client with the leader's credentials
//! does change them (the control: it is the ACL that stops the rogue).

use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use formation_robot::Twist;
use formation_robot::codec;
use formation_robot::msg::Command as Cmd;

use crate::common::formation_ok as formation;
use crate::zenoh::{Agent, free_port, runtime};

const EXE: &str = env!("CARGO_BIN_EXE_formation");
const SECURE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/deploy/secure");

fn client_config(port: u16, user: &str, password: &str) -> zenoh::Config {
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", "\"client\"").unwrap();
    c.insert_json5("connect/endpoints", &format!("[\"tcp/127.0.0.1:{port}\"]"))
        .unwrap();
    c.insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    c.insert_json5("transport/auth/usrpwd/user", &format!("\"{user}\""))
        .unwrap();
    c.insert_json5("transport/auth/usrpwd/password", &format!("\"{password}\""))
        .unwrap();
    c
}

/// The secure fleet's metrics while a client with `rogue`'s credentials sprays
/// robot 1's command key, and how many clock ticks that client saw.
fn run_with_rogue(rogue: (&str, &str)) -> (String, u64) {
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let _router = Agent(
        Command::new(EXE)
            .args(["router", "--config", "router.json5", "--listen", &endpoint])
            .current_dir(SECURE)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let start = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "the router never listened"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let agent = |role: &[&str], user: &str, stdout: Stdio| {
        let password = format!("{user}-secret");
        Agent(
            Command::new(EXE)
                .arg("agent")
                .args(role)
                .args([
                    "--mode",
                    "client",
                    "--connect",
                    &endpoint,
                    "--controller",
                    "switching",
                ])
                .args(["--seed", "3", "--user", user, "--password", &password])
                .stdin(Stdio::null())
                .stdout(stdout)
                .stderr(Stdio::null())
                .spawn()
                .unwrap(),
        )
    };
    let mut monitor = agent(&["monitor"], "monitor", Stdio::piped());
    let _leader = agent(&["leader"], "leader", Stdio::null());
    let _robots: Vec<Agent> = (0..3)
        .map(|i| {
            let id = i.to_string();
            agent(&["robot", "--id", &id], &format!("robot{i}"), Stdio::null())
        })
        .collect();

    let rt = runtime();
    let seen = rt.block_on(async {
        let s = tokio::time::timeout(
            Duration::from_secs(10),
            zenoh::open(client_config(port, rogue.0, rogue.1)),
        )
        .await
        .expect("the rogue connects in time")
        .expect("the rogue has valid credentials");
        let ticks = Arc::new(AtomicU64::new(0));
        let t = ticks.clone();
        let _clock = s
            .declare_subscriber("formation/default/sim/clock")
            .callback(move |_| {
                t.fetch_add(1, Ordering::Relaxed);
            })
            .await
            .unwrap();
        // The sim starts once the monitor and the robots are up; spray all along.
        let _sim = agent(&["sim", "--await", "monitor"], "sim", Stdio::null());
        let mut seq = 1u64 << 40;
        while start.elapsed() < Duration::from_secs(90) {
            let c = Cmd {
                tick: 0,
                seq,
                robot: 1,
                twist: Twist::new(1.0, 1.0),
            };
            seq += 1;
            let put = s.put("formation/default/robot/1/cmd", codec::encode(&c).unwrap());
            tokio::time::timeout(Duration::from_secs(5), put)
                .await
                .unwrap()
                .unwrap();
            if ticks.load(Ordering::Relaxed) > 4000 {
                break;
            }
            tokio::time::sleep(Duration::from_millis(2)).await;
        }
        tokio::time::timeout(Duration::from_secs(10), s.close())
            .await
            .unwrap()
            .unwrap();
        ticks.load(Ordering::Relaxed)
    });
    let out = monitor.0.stdout.take().unwrap();
    let start = Instant::now();
    while monitor.0.try_wait().unwrap().is_none() {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "the monitor did not finish"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let mut json = String::new();
    std::io::Read::read_to_string(&mut { out }, &mut json).unwrap();
    (json, seen)
}

#[test]
fn the_acl_refuses_a_rogue_command_and_lets_the_leader_through() {
    let sim = formation(&[
        "simulate",
        "--seed",
        "3",
        "--controller",
        "switching",
        "--json",
    ]);
    let expected = String::from_utf8_lossy(&sim.stdout).to_string();
    let (refused, seen) = run_with_rogue(("monitor", "monitor-secret"));
    assert!(
        seen > 1000,
        "the rogue saw only {seen} ticks: was it connected?"
    );
    assert_eq!(refused, expected, "the rogue's commands got through");
    let (allowed, _) = run_with_rogue(("leader", "leader-secret"));
    assert_ne!(
        allowed, expected,
        "with the leader's credentials the same commands count"
    );

    // A wrong password does not even get a session.
    let rt = runtime();
    rt.block_on(async {
        let port = free_port();
        let _router = Agent(
            Command::new(EXE)
                .args(["router", "--config", "router.json5"])
                .args(["--listen", &format!("tcp/127.0.0.1:{port}")])
                .current_dir(SECURE)
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .unwrap(),
        );
        let start = Instant::now();
        while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
            assert!(start.elapsed() < Duration::from_secs(30));
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let open = zenoh::open(client_config(port, "leader", "wrong"));
        let result = tokio::time::timeout(Duration::from_secs(20), open).await;
        assert!(
            !matches!(result, Ok(Ok(_))),
            "a wrong password opened a session"
        );
    });
}
