//! The fleet in a ROS 2 graph over rmw_zenoh, checked by a ROS 2 node that
//! independent code makes (`tests/ros2/ros_node.py`: the Python Zenoh client
//! and rosbags' Jazzy typestore) through zenohd in rmw_zenohd's place.
//! The tests are ignored unless asked for (`cargo test -- --ignored`), and fail
//! without the tools; `.ci/run` installs them and runs them.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::Duration;

use formation_runtime::fleet::process::{Proc, Signal, free_port, wait_listening};

use crate::cli::Scratch;
use crate::common::{PATIENT, formation_ok, require};

const NODE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/ros2/ros_node.py");
const FIXTURES: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/ros2/fixtures.py");

/// Python with the Zenoh client and rosbags, or why not.
fn python_ros() -> Result<(), String> {
    crate::python::python_zenoh()?;
    let o = Command::new("python3")
        .args(["-c", "import rosbags.typesys"])
        .output()
        .map_err(|e| e.to_string())?;
    if !o.status.success() {
        return Err("no rosbags (pip install rosbags)".to_string());
    }
    Ok(())
}

/// A router in rmw_zenohd's place on a free port; a failure without zenohd,
/// Python's Zenoh or rosbags.
fn graph() -> (Proc, String) {
    let zenohd = crate::secure::require_zenohd();
    require(python_ros());
    let port = free_port().unwrap();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let router = Proc::spawn(
        Command::new(zenohd)
            .args(["-l", &endpoint, "--no-multicast-scouting"])
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
        "zenohd",
    )
    .unwrap();
    wait_listening(port, Duration::from_secs(30)).unwrap();
    (router, endpoint)
}

/// `ros_node.py watch` on `topic` with `more` of its flags, once it says it
/// is subscribed.
fn watch(
    endpoint: &str,
    topic: &str,
    more: &[&str],
) -> (Proc, BufReader<std::process::ChildStdout>) {
    let mut node = Proc::spawn(
        Command::new("timeout")
            .args(["150", "python3", NODE, "watch", endpoint, "--topic", topic])
            .args(["--timeout", "120"])
            .args(more)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit()),
        "ros_node",
    )
    .unwrap();
    let mut out = BufReader::new(node.child().stdout.take().unwrap());
    let mut line = String::new();
    out.read_line(&mut line).unwrap();
    assert_eq!(line.trim(), "ready", "the ROS 2 node did not start");
    (node, out)
}

/// What `watch` printed at its end.
fn watched(mut node: Proc, mut out: BufReader<std::process::ChildStdout>) -> serde_json::Value {
    let mut line = String::new();
    out.read_line(&mut line).unwrap();
    node.wait_exit(Duration::from_secs(150)).unwrap();
    serde_json::from_str(&line).unwrap_or_else(|e| panic!("{e}: {line:?}"))
}

/// `watch` listed node `name` (fully qualified), as `ros2 node list` would.
fn assert_node(seen: &serde_json::Value, name: &str) {
    let nodes = seen["nodes"].as_array().unwrap();
    assert!(nodes.iter().any(|n| n == name), "{name} not in {nodes:?}");
}

/// `v_cmd, w_cmd` of a follower's per-tick CSV, by tick.
fn commands(csv: &std::path::Path) -> BTreeMap<u64, (f64, f64)> {
    let text = std::fs::read_to_string(csv).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (tick, v, w) = (col("tick"), col("v_cmd"), col("w_cmd"));
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (
                f[tick].parse().unwrap(),
                (f[v].parse().unwrap(), f[w].parse().unwrap()),
            )
        })
        .collect()
}

#[test]
#[ignore = "needs Python's eclipse-zenoh and rosbags (see .ci/run)"]
fn the_fixtures_are_what_rosbags_and_zenoh_ext_make_now() {
    require(python_ros());
    let o = Command::new("python3").arg(FIXTURES).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let committed = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/wire/src/ros2/fixtures.json"
    ))
    .unwrap();
    assert_eq!(
        String::from_utf8_lossy(&o.stdout),
        committed,
        "regenerate: python3 tests/ros2/fixtures.py > wire/src/ros2/fixtures.json"
    );
}

#[test]
#[ignore = "needs zenohd (deploy/zenohd.sh) and Python's eclipse-zenoh and rosbags (see .ci/run)"]
fn a_ros2_node_lists_the_fleets_topics_and_echoes_every_command_it_sent() {
    let (_router, endpoint) = graph();
    let (node, out) = watch(&endpoint, "/robot_1/command", &["--count", "300"]);
    let dir = Scratch::new("ros2-face");
    let common = [
        "--controller",
        "switching",
        "--seed",
        "2",
        "--duration",
        "3",
        "--json",
    ];
    let run = formation_ok(
        &[
            &["run", "--ros2", "--ros2-connect", &endpoint, "--out"][..],
            &[dir.0.to_str().unwrap()],
            &PATIENT,
            &common,
        ]
        .concat(),
    );
    // The face only reads: the run is still its seed's offline run.
    let sim = formation_ok(&[&["simulate"][..], &common].concat());
    assert_eq!(
        String::from_utf8_lossy(&run.stdout),
        String::from_utf8_lossy(&sim.stdout)
    );
    let seen = watched(node, out);
    assert_node(&seen, "/formation");
    let mut want: BTreeMap<String, &str> = BTreeMap::new();
    for i in 0..3 {
        want.insert(format!("/robot_{i}/pose"), "geometry_msgs/msg/PoseStamped");
        want.insert(
            format!("/robot_{i}/command"),
            "geometry_msgs/msg/TwistStamped",
        );
    }
    for i in 1..3 {
        want.insert(
            format!("/robot_{i}/estimate"),
            "geometry_msgs/msg/PoseWithCovarianceStamped",
        );
    }
    want.insert("/tf".into(), "tf2_msgs/msg/TFMessage");
    want.insert("/markers".into(), "visualization_msgs/msg/MarkerArray");
    want.insert("/clock".into(), "rosgraph_msgs/msg/Clock");
    for (topic, ty) in &want {
        assert_eq!(
            seen["topics"][topic],
            serde_json::json!([ty]),
            "{topic} in {}",
            seen["topics"]
        );
    }
    // Every command robot 1 took, in order, with the fleet's own numbers.
    let fleet = commands(&dir.0.join("switching-follower1.csv"));
    let samples = seen["samples"].as_array().unwrap();
    assert_eq!(samples.len(), fleet.len(), "one TwistStamped per tick");
    for (k, s) in samples.iter().enumerate() {
        assert_eq!(s["seq"], k as u64 + 1, "sequence numbers from 1");
        assert_eq!(s["gid"], samples[0]["gid"], "one publisher");
        let m = &s["msg"];
        assert_eq!(m["header"]["frame_id"], "robot_1");
        let stamp = m["header"]["stamp"]["sec"].as_f64().unwrap()
            + m["header"]["stamp"]["nanosec"].as_f64().unwrap() * 1e-9;
        let tick = (stamp / 0.01).round() as u64;
        let (v, w) = fleet[&tick];
        assert_eq!(
            m["twist"]["linear"]["x"].as_f64().unwrap(),
            v,
            "v at tick {tick}"
        );
        assert_eq!(
            m["twist"]["angular"]["z"].as_f64().unwrap(),
            w,
            "w at tick {tick}"
        );
    }
    assert_eq!(seen["refused"]["bad_attachment"], 0);
}

/// A robot agent with a ROS 2 base: every command the robot applies reaches
/// the base's `cmd_vel` as a TwistStamped, in order, and zero at the end (a
/// base keeps its last command otherwise). The fleet's face runs beside it as
/// `formation agent ros2`, which the sim awaits, until Ctrl-C.
#[test]
#[ignore = "needs zenohd (deploy/zenohd.sh) and Python's eclipse-zenoh and rosbags (see .ci/run)"]
fn a_ros2_base_gets_every_command_its_robot_applies_then_zero() {
    let (_router, graph) = graph();
    let (node, out) = watch(
        &graph,
        "/base/cmd_vel",
        &["--count", "100000", "--idle", "3"],
    );
    let port = free_port().unwrap();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let common = [
        "--controller",
        "switching",
        "--seed",
        "4",
        "--duration",
        "2",
        "--no-multicast-scouting",
    ];
    let mut monitor = Proc::spawn(
        Command::new(env!("CARGO_BIN_EXE_formation"))
            .args(["agent", "monitor", "--listen", &endpoint])
            .args(common)
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
        "monitor",
    )
    .unwrap();
    wait_listening(port, Duration::from_secs(30)).unwrap();
    let mut base = crate::zenoh::quiet(
        &[
            &["agent", "robot", "--id", "1", "--connect", &endpoint][..],
            &["--ros2-cmd-vel", "/base/cmd_vel", "--ros2-connect", &graph],
            &common,
        ]
        .concat(),
    );
    // The fleet's face as an agent of its own, which the sim waits for.
    let mut face = crate::zenoh::quiet(
        &[
            &["agent", "ros2", "--connect", &endpoint][..],
            &["--ros2-connect", &graph],
            &common,
        ]
        .concat(),
    );
    formation_ok(
        &[
            &["agent", "host", "--id", "0,2", "--await", "monitor"][..],
            &["--await", "ros2", "--connect", &endpoint],
            &common,
        ]
        .concat(),
    );
    face.signal(Signal::SIGINT).unwrap();
    assert!(face.wait_exit(Duration::from_secs(30)).unwrap().success());
    assert!(base.wait_exit(Duration::from_secs(60)).unwrap().success());
    assert!(
        monitor
            .wait_exit(Duration::from_secs(60))
            .unwrap()
            .success()
    );
    let seen = watched(node, out);
    assert_node(&seen, "/formation_robot_1");
    assert_node(&seen, "/formation");
    assert_eq!(
        seen["topics"]["/base/cmd_vel"],
        serde_json::json!(["geometry_msgs/msg/TwistStamped"])
    );
    let dir = Scratch::new("ros2-base");
    formation_ok(
        &[
            &["simulate", "--out", dir.0.to_str().unwrap()][..],
            &common[..6],
        ]
        .concat(),
    );
    let fleet: Vec<(f64, f64)> = commands(&dir.0.join("switching-follower1.csv"))
        .into_values()
        .collect();
    let twists: Vec<(f64, f64)> = seen["samples"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| {
            let t = &s["msg"]["twist"];
            assert_eq!(s["msg"]["header"]["frame_id"], "base_link");
            (
                t["linear"]["x"].as_f64().unwrap(),
                t["angular"]["z"].as_f64().unwrap(),
            )
        })
        .collect();
    assert_eq!(twists.last(), Some(&(0.0, 0.0)), "zero at the end");
    // Zeros only while the robot waits for its first command and after its last.
    let moving: Vec<(f64, f64)> = twists
        .iter()
        .copied()
        .skip_while(|t| *t == (0.0, 0.0))
        .collect();
    let last = moving.iter().rposition(|t| *t != (0.0, 0.0)).unwrap();
    assert_eq!(
        &moving[..=last],
        &fleet[..],
        "the base took every command, in order"
    );
}

/// Robot 0 driven from ROS 2 (a teleop node's Twist on `--leader-cmd-vel`):
/// it moves at that velocity rather than the schedule's, a sample without an
/// attachment is refused and counted, and lockstep refuses the flag.
#[test]
#[ignore = "needs zenohd (deploy/zenohd.sh) and Python's eclipse-zenoh and rosbags (see .ci/run)"]
fn a_ros2_teleop_drives_the_leader_and_bare_samples_are_refused() {
    let lockstep = Command::new(env!("CARGO_BIN_EXE_formation"))
        .args(["run", "--leader-cmd-vel", "/teleop/cmd_vel"])
        .output()
        .unwrap();
    assert!(!lockstep.status.success());
    assert!(
        String::from_utf8_lossy(&lockstep.stderr).contains("--clock realtime"),
        "{}",
        String::from_utf8_lossy(&lockstep.stderr)
    );
    let (_router, graph) = graph();
    let (v, w) = (0.13, -0.21);
    let mut teleop = Proc::spawn(
        Command::new("timeout")
            .args([
                "60",
                "python3",
                NODE,
                "drive",
                &graph,
                "--topic",
                "/teleop/cmd_vel",
            ])
            .args(["--type", "geometry_msgs/msg/Twist", "--seconds", "12"])
            .args([
                "--v",
                &v.to_string(),
                "--w",
                &w.to_string(),
                "--bare-every",
                "10",
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::inherit()),
        "teleop",
    )
    .unwrap();
    let dir = Scratch::new("ros2-teleop");
    formation_ok(&[
        "run",
        "--clock",
        "realtime",
        "--duration",
        "6",
        "--controller",
        "switching",
        "--leader-cmd-vel",
        "/teleop/cmd_vel",
        "--ros2-connect",
        &graph,
        "--out",
        dir.0.to_str().unwrap(),
    ]);
    teleop.wait_exit(Duration::from_secs(60)).unwrap();
    // Robot 0's velocity, tick by tick, from its poses; the middle of the run.
    let text = std::fs::read_to_string(dir.0.join("switching-follower1.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (x, y, th) = (col("leader_x"), col("leader_y"), col("leader_th"));
    let poses: Vec<[f64; 3]> = lines
        .map(|l| {
            let f: Vec<f64> = l
                .split(',')
                .map(|c| c.parse().unwrap_or(f64::NAN))
                .collect();
            [f[x], f[y], f[th]]
        })
        .collect();
    // Medians, so that a stall of a loaded host (a few ticks without a
    // command) does not move them.
    let tc = 0.01;
    let middle = &poses[100..poses.len() - 100];
    let median = |mut xs: Vec<f64>| {
        xs.sort_by(f64::total_cmp);
        xs[xs.len() / 2]
    };
    let speed = median(
        middle
            .windows(2)
            .map(|p| (p[1][0] - p[0][0]).hypot(p[1][1] - p[0][1]) / tc)
            .collect(),
    );
    let turn = median(
        middle
            .windows(2)
            .map(|p| formation_wire::angle::wrap(p[1][2] - p[0][2]) / tc)
            .collect(),
    );
    assert!(
        (speed - v).abs() < 0.1 * v,
        "robot 0 at {speed} m/s, not {v}"
    );
    assert!(
        (turn - w).abs() < 0.1 * w.abs(),
        "robot 0 at {turn} rad/s, not {w}"
    );
    let runtime: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.0.join("runtime.json")).unwrap())
            .unwrap();
    let refused = runtime[0]["dropped"]["no_attachment"].as_u64().unwrap_or(0);
    assert!(
        refused > 0,
        "no bare sample refused: {}",
        runtime[0]["dropped"]
    );
}
