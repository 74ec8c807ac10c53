//! Injected network delay, jitter, loss and duplication: in lockstep
//! they act in simulation time, as the offline bus applies them; in
//! realtime they act on the wall clock without blocking the agents.

use std::time::{Duration, Instant};

use formation_runtime::fleet::process::free_port;
use formation_wire::codec;
use formation_wire::geometry::Twist;
use formation_wire::keys::{Key, Role, Selector, Who};
use formation_wire::msg::{CameraFrame, Command as Cmd, Sighting, Wheels};
use formation_wire::protocol::Payload;

use crate::cli::Scratch;
use crate::common::formation_ok as formation;
use crate::zenoh::{
    assert_run_equals_simulate, close, quiet, runtime, short_scenario, test_bus, watch,
};

#[test]
fn zenoh_delay_study_in_lockstep_is_the_offline_study() {
    let args = [
        "study",
        "delay",
        "--runs",
        "1",
        "--seed",
        "2",
        "--delays",
        "0,0.5,1.3",
        "--json",
    ];
    let offline = formation(&args);
    let zenoh = formation(&[&args[..], &["--runtime", "zenoh", "--clock", "lockstep"]].concat());
    assert_eq!(
        String::from_utf8_lossy(&zenoh.stdout),
        String::from_utf8_lossy(&offline.stdout)
    );
}

/// The impairment every impaired run here injects.
const IMPAIRED: [&str; 10] = [
    "--net-delay",
    "15ms",
    "--net-jitter",
    "10ms",
    "--net-loss",
    "10%",
    "--net-duplicate",
    "5%",
    "--net-seed",
    "4",
];

#[test]
fn an_impaired_lockstep_run_is_its_offline_run_on_any_topology() {
    let dir = Scratch::new("impair-offline");
    let scenario = short_scenario(&dir, 6.0);
    let common = [&["--scenario", scenario.as_str()][..], &IMPAIRED].concat();
    for topology in [&[][..], &["--one-session"]] {
        assert_run_equals_simulate(topology, &common, "3", "switching");
    }
    // And the impairment is felt: the same run unimpaired is another.
    let clean = |args: &[&str]| {
        let o = formation(&[&["simulate", "--json", "--seed", "3"], args].concat());
        String::from_utf8(o.stdout).unwrap()
    };
    assert_ne!(
        clean(&["--scenario", scenario.as_str()]),
        clean(&common),
        "the impairment changed nothing"
    );
}

fn impaired_run(
    dir: &Scratch,
    scenario: &str,
    seed: &str,
) -> (serde_json::Value, serde_json::Value) {
    let out = dir.0.join(format!("out-{seed}"));
    let run = [
        "run",
        "--scenario",
        scenario,
        "--controller",
        "switching",
        "--json",
        "--out",
        out.to_str().unwrap(),
    ];
    let o = formation(&[&run[..], &IMPAIRED[..8], &["--net-seed", seed]].concat());
    let runtime: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("runtime.json")).unwrap()).unwrap();
    (serde_json::from_slice(&o.stdout).unwrap(), runtime)
}

#[test]
fn lockstep_impairments_are_seeded_counted_and_survived() {
    let dir = Scratch::new("impair-lockstep");
    let scenario = short_scenario(&dir, 10.0);
    let (a, ra) = impaired_run(&dir, &scenario, "4");
    let (b, _) = impaired_run(&dir, &scenario, "4");
    let (c, _) = impaired_run(&dir, &scenario, "5");
    assert_eq!(a, b, "the same seed gives the same drops and delays");
    assert_ne!(a, c, "another seed, other drops");
    // Lockstep impairs the 3 command and 3 view links: 6 x 1000 samples.
    let dropped = &ra[0]["dropped"];
    let lost = dropped["injected_loss"].as_u64().unwrap();
    let twice = dropped["injected_duplicate"].as_u64().unwrap();
    assert!((480..=720).contains(&lost), "lost {lost} of 6000 at 10%");
    assert!(
        (200..=350).contains(&twice),
        "duplicated {twice} of ~5400 at 5%"
    );
    // Not a runtime failure: no deadline missed, and the loss is not counted as drops.
    assert_eq!(ra[0]["deadline_misses"], 0);
    let sw = &a["controllers"]["switching"];
    assert_eq!(sw["deadline_misses"], 0.0);
    for f in 0..2 {
        let err = sw["followers"][f]["est_err_rms"]["all"].as_f64().unwrap();
        assert!(
            err < 0.1,
            "follower {f}: estimate error {err} m under impairment"
        );
    }
}

fn camera_frame(tick: u64) -> CameraFrame {
    CameraFrame {
        tick,
        robot: 1,
        sightings: vec![Sighting {
            target: 0,
            centre: 0.1,
            marker: None,
        }]
        .into(),
        proximity: Default::default(),
        scene: None,
    }
}

#[test]
fn realtime_delay_is_wall_clock_and_never_blocks_the_robot() {
    let dir = Scratch::new("impair-realtime");
    let rules = dir.0.join("rules.toml");
    std::fs::write(
        &rules,
        "[[rule]]\nkey = \"robot/1/cmd\"\ndelay = \"60ms\"\n",
    )
    .unwrap();
    let port = free_port().unwrap();
    let rt = runtime();
    rt.block_on(async {
        let s = test_bus("formation/default", Some(port), None).await;
        let _leader = s.alive(&Who::new(Role::Leader, 0)).await.unwrap();
        let _robot = quiet(
            &[
                "agent",
                "robot",
                "--id",
                "1",
                "--clock",
                "realtime",
                "--connect",
                &format!("tcp/127.0.0.1:{port}"),
                "--net-rules",
                rules.to_str().unwrap(),
            ]
            .map(String::from),
        );
        let start = Instant::now();
        loop {
            let replies = s
                .session
                .liveliness()
                .get(s.fleet.key(&Key::Alive(Who::new(Role::Robot, 1))))
                .await
                .unwrap();
            let up = tokio::time::timeout(Duration::from_secs(2), replies.recv_async())
                .await
                .is_ok_and(|r| r.is_ok());
            if up {
                break;
            }
            assert!(
                start.elapsed() < Duration::from_secs(30),
                "robot 1 never came up"
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        let (tx, rx) = std::sync::mpsc::channel();
        let _wheels = watch(&s, Selector::Key(Key::Wheels(1)), move |_, payload| {
            if let Payload::Wheels(w) = payload {
                let _ = tx.send((Instant::now(), w));
            }
        })
        .await;
        // Give the robot's session time to learn of the subscription.
        tokio::time::sleep(Duration::from_millis(300)).await;
        let mut sent = Vec::new();
        let mut command_at = None;
        for k in 0..40u64 {
            let frame = codec::encode(&camera_frame(k)).unwrap();
            s.session
                .put(s.fleet.key(&Key::Camera(1)), frame)
                .await
                .unwrap();
            sent.push(Instant::now());
            if k == 10 {
                let c = Cmd {
                    tick: 10,
                    seq: 1,
                    robot: 1,
                    twist: Twist::new(0.2, 0.1),
                    term: 1,
                };
                s.session
                    .put(s.fleet.key(&Key::Cmd(1)), codec::encode(&c).unwrap())
                    .await
                    .unwrap();
                command_at = Some(Instant::now());
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        tokio::time::sleep(Duration::from_millis(300)).await;
        let reports: Vec<(Instant, Wheels)> = rx.try_iter().collect();
        let command_at = command_at.unwrap();
        let applied = reports
            .iter()
            .find(|(_, w)| w.twist.v == 0.2)
            .expect("the delayed command arrived");
        let late = applied.0.duration_since(command_at);
        assert!(
            late >= Duration::from_millis(60) && late < Duration::from_millis(250),
            "the command took effect after {late:?}, not 60 ms"
        );
        // While the command waited, the robot went on answering its camera frames.
        let waiting: Vec<&(Instant, Wheels)> = reports
            .iter()
            .filter(|(at, w)| {
                *at > command_at && *at < command_at + Duration::from_millis(55) && w.twist.v == 0.0
            })
            .collect();
        assert!(
            waiting.len() >= 4,
            "only {} reports while the command was delayed",
            waiting.len()
        );
        for (at, w) in waiting {
            let lag = at.duration_since(sent[w.tick as usize]);
            assert!(
                lag < Duration::from_millis(50),
                "frame {} answered after {lag:?}",
                w.tick
            );
        }
        close(s).await;
    });
}
