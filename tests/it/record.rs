//! Recording and replay: `formation record` writes MCAP that other
//! readers open, with raw payloads, decoded JSON with schemas and Foxglove
//! poses; `formation replay` of the sim's outputs into a fresh leader and fresh
//! robots gives the recorded estimates and commands byte for byte; a recorder
//! killed mid-run leaves a file readable up to its last chunk.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::cli::Scratch;
use crate::common::formation_ok as formation;
use formation_runtime::fleet::process::{Proc, Signal, free_port, wait_listening};

use crate::zenoh::quiet;

const EXE: &str = env!("CARGO_BIN_EXE_formation");
const FLEET: &str = "formation/default/switching";

/// The raw payloads per key, in order, and the decoded channels' (topic, schema name, schema).
struct Recording {
    raw: BTreeMap<String, Vec<Vec<u8>>>,
    json: BTreeMap<String, (String, serde_json::Value, Vec<serde_json::Value>)>,
    /// Foxglove's protobuf channels: schema name and first message.
    foxglove: BTreeMap<String, (String, Vec<u8>)>,
    /// Whether the file ended before its summary (a killed recorder).
    error: Option<String>,
}

fn read(path: &Path) -> Recording {
    let bytes = std::fs::read(path).unwrap();
    let mut r = Recording {
        raw: BTreeMap::new(),
        json: BTreeMap::new(),
        foxglove: BTreeMap::new(),
        error: None,
    };
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                r.error = Some(e.to_string());
                break;
            }
        };
        if let Some(key) = m.channel.metadata.get("zenoh.key") {
            r.raw.entry(key.clone()).or_default().push(m.data.to_vec());
        } else {
            let schema = m
                .channel
                .schema
                .as_ref()
                .expect("decoded channels have a schema");
            if schema.encoding == "protobuf" {
                // Foxglove's own types (the scene, the poses, the log).
                assert_eq!(m.channel.message_encoding, "protobuf");
                let entry = r.foxglove.entry(m.channel.topic.clone());
                entry.or_insert_with(|| (schema.name.clone(), m.data.to_vec()));
                continue;
            }
            assert_eq!(schema.encoding, "jsonschema");
            assert_eq!(m.channel.message_encoding, "json");
            let entry = r.json.entry(m.channel.topic.clone()).or_insert_with(|| {
                (
                    schema.name.clone(),
                    serde_json::from_slice(&schema.data).unwrap(),
                    Vec::new(),
                )
            });
            if entry.2.len() < 3 {
                entry.2.push(serde_json::from_slice(&m.data).unwrap());
            }
        }
    }
    r
}

fn interrupt(agent: &mut Proc) {
    agent.signal(Signal::SIGINT).unwrap();
    agent.wait_exit(Duration::from_secs(20)).unwrap();
}

fn recorder(out: &Path, endpoint: &str, role: &str) -> Proc {
    Proc::spawn(
        Command::new(EXE)
            .args([
                "record",
                "--out",
                out.to_str().unwrap(),
                "--fleet",
                FLEET,
                role,
                endpoint,
            ])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
        "formation",
    )
    .unwrap()
}

#[test]
fn a_replayed_recording_gives_the_same_estimates_and_commands() {
    let dir = Scratch::new("record");
    let (first, second) = (dir.0.join("run.mcap"), dir.0.join("replay.mcap"));

    // 1. A lockstep run whose sim waits for the recorder.
    let p = free_port().unwrap();
    let run = Proc::spawn(
        Command::new(EXE)
            .args([
                "run",
                "--controller",
                "switching",
                "--seed",
                "3",
                "--json",
                "--await",
                "recorder",
            ])
            .args(["--listen", &format!("tcp/127.0.0.1:{p}")])
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
        "formation",
    )
    .unwrap();
    wait_listening(p, Duration::from_secs(30)).unwrap();
    let mut rec = recorder(&first, &format!("tcp/127.0.0.1:{p}"), "--connect");
    let mut run = run;
    assert!(
        run.child().wait().unwrap().success(),
        "the recorded run failed"
    );
    std::thread::sleep(Duration::from_millis(300));
    interrupt(&mut rec);
    let a = read(&first);
    assert_eq!(a.error, None, "a cleanly stopped recording is complete");
    assert_eq!(a.raw[&format!("{FLEET}/leader/estimate")].len(), 4000);
    assert_eq!(a.raw[&format!("{FLEET}/sim/clock")].len(), 4001);

    // Foxglove: every decoded message fits its schema, and the poses use the well-known one.
    for (topic, (name, schema, msgs)) in &a.json {
        let props = schema["properties"]
            .as_object()
            .unwrap_or_else(|| panic!("{topic}: {schema}"));
        for m in msgs {
            for field in m.as_object().unwrap().keys() {
                assert!(
                    props.contains_key(field),
                    "{topic}: {field} not in schema {name}"
                );
            }
        }
    }
    let poses = &a.foxglove["/poses"];
    assert_eq!(poses.0, "foxglove.PosesInFrame");
    let decoded = <foxglove::messages::PosesInFrame as prost::Message>::decode(&poses.1[..]);
    assert_eq!(decoded.unwrap().poses.len(), 3);
    assert_eq!(a.foxglove["/scene"].0, "foxglove.SceneUpdate");
    assert_eq!(a.json["/follower/1"].0, "formation.FollowerPlot");
    assert_eq!(
        a.json[&format!("/{FLEET}/leader/estimate")].0,
        "formation.Estimate"
    );

    // 2. The sim's outputs replayed into a fresh leader and robots, recorded again.
    let q = free_port().unwrap();
    let endpoint = format!("tcp/127.0.0.1:{q}");
    let mut rec2 = recorder(&second, &endpoint, "--listen");
    wait_listening(q, Duration::from_secs(30)).unwrap();
    let common = [
        "--fleet",
        FLEET,
        "--controller",
        "switching",
        "--connect",
        &endpoint,
    ];
    let leader = quiet(&[&["agent", "leader"][..], &common].concat());
    let robots: Vec<Proc> = (0..3)
        .map(|i| {
            let id = i.to_string();
            quiet(&[&["agent", "robot", "--id", &id][..], &common].concat())
        })
        .collect();
    formation(&[
        "replay",
        first.to_str().unwrap(),
        "--keys",
        &format!("{FLEET}/robot/*/camera"),
        "--keys",
        &format!("{FLEET}/sim/clock"),
        "--fleet",
        FLEET,
        "--await",
        "leader/0",
        "--await",
        "robot/0",
        "--await",
        "robot/1",
        "--await",
        "robot/2",
        "--connect",
        &endpoint,
    ]);
    // The fresh agents end on the replayed end clock, once their last tick is out.
    for mut agent in robots.into_iter().chain([leader]) {
        agent.wait_exit(Duration::from_secs(30)).unwrap();
    }
    std::thread::sleep(Duration::from_millis(300));
    interrupt(&mut rec2);
    let b = read(&second);
    for leaf in [
        "leader/estimate",
        "robot/0/cmd",
        "robot/1/cmd",
        "robot/2/cmd",
        "robot/1/view",
    ] {
        let key = format!("{FLEET}/{leaf}");
        assert_eq!(
            a.raw[&key].len(),
            b.raw.get(&key).map_or(0, Vec::len),
            "{key}"
        );
        let first = a.raw[&key]
            .iter()
            .zip(&b.raw[&key])
            .position(|(x, y)| x != y);
        assert_eq!(
            first, None,
            "{key}: the replay differs from sample {first:?} on"
        );
    }
}

#[test]
fn a_killed_recorder_leaves_a_readable_file_and_replay_says_so() {
    let dir = Scratch::new("record-crash");
    let file = dir.0.join("crash.mcap");
    let p = free_port().unwrap();
    let mut run = Proc::spawn(
        Command::new(EXE)
            .args(["run", "--controller", "switching", "--await", "recorder"])
            .args(["--listen", &format!("tcp/127.0.0.1:{p}")])
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
        "formation",
    )
    .unwrap();
    wait_listening(p, Duration::from_secs(30)).unwrap();
    let mut rec = recorder(&file, &format!("tcp/127.0.0.1:{p}"), "--connect");
    // Past the first chunks (closed every second), then SIGKILL: no summary is written.
    let start = Instant::now();
    while std::fs::metadata(&file).map_or(0, |m| m.len()) < 200_000 {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "the recording does not grow"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    // Chunks are closed every second: two seconds more make sure some are whole.
    std::thread::sleep(Duration::from_secs(2));
    rec.child().kill().unwrap();
    rec.child().wait().unwrap();
    let _ = run.child().wait();
    let r = read(&file);
    assert!(r.error.is_some(), "a killed recorder's file has no end");
    let estimates = r
        .raw
        .get(&format!("{FLEET}/leader/estimate"))
        .map_or(0, Vec::len);
    assert!(
        estimates > 100,
        "only {estimates} estimates survived the crash"
    );
    let o = Command::new(EXE)
        .args(["replay", file.to_str().unwrap(), "--speed", "0"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stderr).contains("ends early"));
    // Not a recording at all: one clear sentence and a failure.
    let bogus = dir.0.join("bogus.mcap");
    std::fs::write(&bogus, b"not an mcap file").unwrap();
    let o = Command::new(EXE)
        .args(["replay", bogus.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("bogus.mcap") && err.lines().count() == 1,
        "{err}"
    );
}

/// `run --record`: the recording holds every sample the agents published, key
/// by key, and `run` says so against the publishers' own counts.
#[test]
fn a_recorded_run_holds_every_sample_published() {
    let dir = Scratch::new("run-record");
    let file = dir.0.join("sub").join("run.mcap");
    let out = formation(&[
        "run",
        "--controller",
        "switching",
        "--duration",
        "3",
        "--record",
        file.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout
        .lines()
        .find(|l| l.contains("samples published"))
        .unwrap_or_else(|| panic!("no recording line in {stdout}"));
    let counts: Vec<u64> = line
        .split(": ")
        .nth(1)
        .unwrap()
        .split_whitespace()
        .filter_map(|w| w.parse().ok())
        .take(2)
        .collect();
    assert_eq!(counts.len(), 2, "{line}");
    // Three robots' camera, view, command and wheels, the clock, truth and
    // estimate, over 300 ticks.
    assert!(counts[0] > 300 * 12, "{line}");
    assert_eq!(counts[0], counts[1], "{line}");
    assert!(line.ends_with("lost none"), "{line}");
    let recorded: usize = read(&file).raw.values().map(Vec::len).sum();
    assert_eq!(recorded as u64, counts[0]);
}
