//! The live watch through an independent client: a few lines of the
//! Foxglove WebSocket protocol on tokio-tungstenite, not the server's code,
//! decoding Foxglove's protobuf types with their generated structs. And tools
//! that find a run on this host with no flags, in either start order.

use std::collections::{BTreeMap, BTreeSet};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use formation_runtime::fleet::process::{Proc, free_port};
use futures_util::{SinkExt, StreamExt};
use prost::Message as _;
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::{Message, http::HeaderValue};

use crate::app_rules::{Refused, check_channel, check_message, listed, refused_in_recording};
use crate::cli::Scratch;
use crate::zenoh::runtime;

const EXE: &str = env!("CARGO_BIN_EXE_formation");

/// What the client saw: the server's info, each channel's advertisement, each
/// channel's messages (decoded to JSON), and the server times.
#[derive(Default)]
struct Seen {
    /// The subprotocol the server answered with.
    protocol: Option<String>,
    info: Option<Value>,
    channels: BTreeMap<u64, Value>,
    messages: BTreeMap<String, Vec<Value>>,
    times: Vec<u64>,
}

/// A Foxglove message as JSON: JSON channels as they are, Foxglove's own
/// protobuf types through their generated structs.
fn decode(schema: &str, data: &[u8]) -> Value {
    use foxglove::messages::{FrameTransforms, Log, PosesInFrame, SceneUpdate};
    match schema {
        "foxglove.SceneUpdate" => {
            let s = SceneUpdate::decode(data).expect("a SceneUpdate");
            json!({"entities": s.entities.iter().map(|e| e.id.clone()).collect::<Vec<_>>(),
                   "deletions": s.deletions.len()})
        }
        "foxglove.PosesInFrame" => {
            json!({"poses": PosesInFrame::decode(data).expect("poses").poses.len()})
        }
        "foxglove.Log" => json!({"message": Log::decode(data).expect("a Log").message}),
        "foxglove.FrameTransforms" => {
            let tf = FrameTransforms::decode(data).expect("transforms");
            json!({"children": tf.transforms.iter().map(|t| t.child_frame_id.clone()).collect::<Vec<_>>()})
        }
        _ => serde_json::from_slice(data).expect("a JSON message"),
    }
}

/// Connects to ws://`addr` (retrying while the server comes up), subscribes
/// to every channel it advertises and reads until the server goes or `limit`.
async fn watch(addr: &str, limit: Duration) -> Seen {
    watch_some(addr, limit, &|_| true).await
}

/// As [`watch`], subscribing only to the topics `wanted` says.
async fn watch_some(addr: &str, limit: Duration, wanted: &dyn Fn(&str) -> bool) -> Seen {
    watch_as("foxglove.sdk.v1", addr, limit, wanted).await
}

/// As [`watch_some`], a client that offers only `subprotocol`.
async fn watch_as(
    subprotocol: &'static str,
    addr: &str,
    limit: Duration,
    wanted: &dyn Fn(&str) -> bool,
) -> Seen {
    let mut request = format!("ws://{addr}").into_client_request().unwrap();
    request.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        HeaderValue::from_static(subprotocol),
    );
    let start = Instant::now();
    let (mut ws, response) = loop {
        match tokio_tungstenite::connect_async(request.clone()).await {
            Ok(connected) => break connected,
            Err(e) if start.elapsed() > Duration::from_secs(60) => panic!("no server: {e}"),
            Err(_) => tokio::time::sleep(Duration::from_millis(50)).await,
        }
    };
    let mut seen = Seen {
        protocol: response
            .headers()
            .get("sec-websocket-protocol")
            .map(|v| v.to_str().unwrap().to_string()),
        ..Seen::default()
    };
    let mut subscriptions: BTreeMap<u32, u64> = BTreeMap::new();
    let deadline = tokio::time::Instant::now() + limit;
    loop {
        let msg = match tokio::time::timeout_at(deadline, ws.next()).await {
            Ok(Some(Ok(m))) => m,
            _ => break,
        };
        match msg {
            Message::Text(text) => {
                let v: Value = serde_json::from_str(&text).unwrap();
                match v["op"].as_str() {
                    Some("serverInfo") => seen.info = Some(v),
                    Some("advertise") => {
                        let mut subs = Vec::new();
                        for c in v["channels"].as_array().unwrap() {
                            let id = c["id"].as_u64().unwrap();
                            seen.channels.insert(id, c.clone());
                            if !wanted(c["topic"].as_str().unwrap()) {
                                continue;
                            }
                            let sub = subscriptions.len() as u32 + 1;
                            subscriptions.insert(sub, id);
                            subs.push(json!({"id": sub, "channelId": id}));
                        }
                        let subscribe = json!({"op": "subscribe", "subscriptions": subs});
                        ws.send(Message::Text(subscribe.to_string().into()))
                            .await
                            .unwrap();
                    }
                    _ => {}
                }
            }
            Message::Binary(data) => match data[0] {
                1 => {
                    let sub = u32::from_le_bytes(data[1..5].try_into().unwrap());
                    let channel = &seen.channels[&subscriptions[&sub]];
                    let schema = channel["schemaName"].as_str().unwrap();
                    let topic = channel["topic"].as_str().unwrap().to_string();
                    let value = decode(schema, &data[13..]);
                    seen.messages.entry(topic).or_default().push(value);
                }
                2 => seen
                    .times
                    .push(u64::from_le_bytes(data[1..9].try_into().unwrap())),
                _ => {}
            },
            Message::Close(_) => break,
            _ => {}
        }
    }
    seen
}

/// `formation run` of the switching law in real time for `seconds`.
fn realtime_run(seconds: &str) -> [&str; 7] {
    [
        "run",
        "--controller",
        "switching",
        "--clock",
        "realtime",
        "--duration",
        seconds,
    ]
}

fn formation(args: &[&str], env: &[(&str, String)]) -> Proc {
    let mut c = Command::new(EXE);
    c.args(args).stdout(Stdio::null()).stderr(Stdio::null());
    for (k, v) in env {
        c.env(k, v);
    }
    Proc::spawn(&mut c, "formation").unwrap()
}

#[test]
fn a_foxglove_client_sees_the_scene_plots_and_logs_of_a_live_run_and_of_its_recording() {
    let dir = Scratch::new("foxglove");
    let addr = format!("127.0.0.1:{}", free_port().unwrap());
    let local = [("FORMATION_LOCAL_PORT", free_port().unwrap().to_string())];
    let mcap = dir.0.join("run.mcap");
    let recorder = formation(
        &[
            "record",
            "--out",
            mcap.to_str().unwrap(),
            "--duration-s",
            "30",
        ],
        &local,
    );
    let run_args = [&realtime_run("4")[..], &["--foxglove", &addr]].concat();
    let mut run = formation(&run_args, &local);
    let seen = runtime().block_on(watch(&addr, Duration::from_secs(60)));
    assert!(run.child().wait().unwrap().success(), "the run failed");

    let info = seen.info.expect("a serverInfo");
    assert!(info["capabilities"].to_string().contains("time"), "{info}");
    let schemas: BTreeMap<&str, &str> = seen
        .channels
        .values()
        .map(|c| {
            (
                c["topic"].as_str().unwrap(),
                c["schemaName"].as_str().unwrap(),
            )
        })
        .collect();
    let fleet = "/formation/default/switching";
    for (topic, schema) in [
        ("/scene", "foxglove.SceneUpdate"),
        ("/poses", "foxglove.PosesInFrame"),
        ("/log", "foxglove.Log"),
        ("/tf", "foxglove.FrameTransforms"),
        ("/fleet", "formation.FleetPlot"),
        ("/follower/1", "formation.FollowerPlot"),
        ("/follower/2", "formation.FollowerPlot"),
        (&format!("{fleet}/sim/truth"), "formation.Truth"),
        (&format!("{fleet}/leader/estimate"), "formation.Estimate"),
    ] {
        assert_eq!(schemas.get(topic), Some(&schema), "{topic}: {schemas:?}");
    }
    // The app opens every channel, and every JSON message is what its schema says.
    let mut refused = Vec::new();
    for c in seen.channels.values() {
        let (topic, schema) = (c["topic"].as_str().unwrap(), c["schema"].as_str().unwrap());
        assert!(!schema.is_empty(), "{c}");
        let schema_encoding = c["schemaEncoding"].as_str().unwrap_or_default();
        let data = if schema_encoding == "protobuf" {
            use base64::Engine as _;
            base64::engine::general_purpose::STANDARD
                .decode(schema)
                .unwrap()
        } else {
            schema.as_bytes().to_vec()
        };
        let name = c["schemaName"].as_str().unwrap();
        let encoding = c["encoding"].as_str().unwrap();
        if let Err(r) = check_channel(topic, encoding, name, schema_encoding, &data) {
            refused.push(r);
            continue;
        }
        if encoding == "json" {
            let schema: Value = serde_json::from_slice(&data).unwrap();
            let first_bad = seen
                .messages
                .get(topic)
                .into_iter()
                .flatten()
                .find_map(|m| check_message(&schema, m, "").err());
            if let Some(why) = first_bad {
                refused.push(Refused {
                    topic: topic.to_string(),
                    why,
                });
            }
        }
    }
    assert!(
        refused.is_empty(),
        "the app refuses {} of {} channels:{}",
        refused.len(),
        seen.channels.len(),
        listed(&refused)
    );
    // Messages of every channel, each decoded.
    for topic in schemas.keys() {
        assert!(seen.messages.contains_key(*topic), "nothing on {topic}");
    }
    // Each body goes once, locked to its robot's frame, which /tf moves.
    let robots: BTreeSet<&str> = seen.messages["/scene"]
        .iter()
        .flat_map(|scene| scene["entities"].as_array().unwrap())
        .filter_map(|e| e.as_str().filter(|id| id.starts_with("robot/")))
        .collect();
    assert_eq!(robots, BTreeSet::from(["robot/0", "robot/1", "robot/2"]));
    // The frames a 3D panel follows: the fleet's centre and every robot's.
    let tf = seen.messages["/tf"].last().unwrap();
    assert_eq!(
        tf["children"],
        json!(["fleet", "robot_0", "robot_1", "robot_2"])
    );
    let fleet_plot = seen.messages["/fleet"].last().unwrap();
    assert_eq!(fleet_plot["followers"], 2, "{fleet_plot}");
    assert!(fleet_plot["min_separation"].as_f64().unwrap() > 0.0);
    let plot = seen.messages["/follower/1"].last().unwrap();
    for field in [
        "rho_err",
        "two_sigma",
        "det_j",
        "threshold",
        "mode",
        "c",
        "v",
    ] {
        assert!(plot.get(field).is_some(), "{field} not in {plot}");
    }
    let logs = seen.messages["/log"]
        .iter()
        .map(|l| l["message"].to_string());
    assert!(
        logs.clone()
            .any(|l| l.contains("switches to the active law")),
        "{logs:?}"
    );
    // Server time is simulation time and goes forward, to about the run's 4 s.
    assert!(seen.times.windows(2).all(|w| w[0] <= w[1]));
    let end = *seen.times.last().unwrap();
    assert!(
        (3_500_000_000..=4_100_000_000).contains(&end),
        "time ends at {end} ns"
    );
    let mut recorder = recorder;
    recorder
        .signal(formation_runtime::fleet::process::Signal::SIGINT)
        .unwrap();
    recorder.wait_exit(Duration::from_secs(20)).unwrap();
    let (channels, refused) = refused_in_recording(&mcap);
    assert!(channels > 20, "{channels} channels in the recording");
    assert!(
        refused.is_empty(),
        "the app refuses in the recording:{}",
        listed(&refused)
    );

    // The recording, found with no flags, served to the same client.
    let replay_addr = format!("127.0.0.1:{}", free_port().unwrap());
    let _replay = formation(
        &[
            "replay",
            mcap.to_str().unwrap(),
            "--speed",
            "8",
            "--foxglove",
            &replay_addr,
        ],
        &[],
    );
    let replayed = runtime().block_on(watch(&replay_addr, Duration::from_secs(8)));
    let replayed_topics: BTreeSet<&str> = replayed
        .channels
        .values()
        .map(|c| c["topic"].as_str().unwrap())
        .collect();
    for topic in ["/scene", "/poses", "/follower/1"] {
        assert!(replayed_topics.contains(topic), "{replayed_topics:?}");
        assert!(
            replayed.messages.get(topic).is_some_and(|m| m.len() > 5),
            "few messages on {topic}"
        );
    }
    assert!(!replayed.times.is_empty());
}

/// Every key of a run's fleet in a recording.
fn recorded_keys(path: &std::path::Path) -> BTreeSet<String> {
    let bytes = std::fs::read(path).unwrap();
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .filter_map(|m| m.ok())
        .filter_map(|m| m.channel.metadata.get("zenoh.key").cloned())
        .collect()
}

#[test]
fn record_and_run_find_each_other_with_no_flags_in_either_order() {
    let dir = Scratch::new("noflags");
    let fleet = "formation/default/switching";
    let mut expected: BTreeSet<String> = ["sim/clock", "sim/truth", "leader/estimate"]
        .iter()
        .map(|k| format!("{fleet}/{k}"))
        .collect();
    for id in 0..3 {
        for k in ["camera", "view", "cmd", "wheels"] {
            expected.insert(format!("{fleet}/robot/{id}/{k}"));
        }
    }
    let run = realtime_run("3");
    for recorder_first in [true, false] {
        let local = [("FORMATION_LOCAL_PORT", free_port().unwrap().to_string())];
        let out = dir.0.join(format!("first-{recorder_first}.mcap"));
        let record = [
            "record",
            "--out",
            out.to_str().unwrap(),
            "--duration-s",
            "8",
        ];
        let (mut first, second) = if recorder_first {
            let r = formation(&record, &local);
            std::thread::sleep(Duration::from_millis(500));
            (r, formation(&run, &local))
        } else {
            let r = formation(&run, &local);
            std::thread::sleep(Duration::from_millis(500));
            (r, formation(&record, &local))
        };
        let mut second = second;
        assert!(first.child().wait().unwrap().success());
        assert!(second.child().wait().unwrap().success());
        let keys = recorded_keys(&out);
        let missing: Vec<_> = expected.difference(&keys).collect();
        assert!(
            missing.is_empty(),
            "recorder first: {recorder_first}: missing {missing:?}"
        );
    }
}

#[test]
fn a_viewer_that_never_reads_does_not_change_a_lockstep_run() {
    let port = free_port().unwrap();
    let addr = format!("127.0.0.1:{port}");
    // Asks for the stream, then never reads a byte of it.
    let stuck = std::thread::spawn(move || {
        use std::io::Write;
        let start = Instant::now();
        let mut tcp = loop {
            match std::net::TcpStream::connect(("127.0.0.1", port)) {
                Ok(t) => break t,
                Err(_) if start.elapsed() < Duration::from_secs(60) => {
                    std::thread::sleep(Duration::from_millis(5))
                }
                Err(e) => panic!("no server: {e}"),
            }
        };
        let handshake = format!(
            "GET / HTTP/1.1\r\nHost: {port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
             Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\
             Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n"
        );
        tcp.write_all(handshake.as_bytes()).unwrap();
        std::thread::sleep(Duration::from_secs(30));
    });
    crate::zenoh::assert_run_equals_simulate(
        &["--foxglove", &addr],
        &["--duration", "20"],
        "2",
        "switching",
    );
    drop(stuck);
}

/// The samples a watch heard, from the line `formation run` ends with.
fn samples_shown(stderr: &[u8]) -> u64 {
    let text = String::from_utf8_lossy(stderr);
    let line = text
        .lines()
        .find(|l| l.contains("samples shown"))
        .unwrap_or_else(|| panic!("no watch line in {text}"));
    let words: Vec<&str> = line.split_whitespace().collect();
    let at = words.iter().position(|w| *w == "samples").unwrap();
    words[at - 1].parse().unwrap()
}

/// `formation run` of 3 s in real time with a watch on `addr`, its stderr.
fn run_with_watch(addr: &str) -> std::thread::JoinHandle<Vec<u8>> {
    let args = [&realtime_run("3")[..], &["--foxglove", addr]].concat();
    let args: Vec<String> = args.iter().map(|a| a.to_string()).collect();
    let local = free_port().unwrap().to_string();
    std::thread::spawn(move || {
        let out = Command::new(EXE)
            .args(&args)
            .env("FORMATION_LOCAL_PORT", local)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        out.stderr
    })
}

#[test]
fn a_watch_hears_what_its_clients_read_and_takes_the_next_client() {
    // No client: the clock alone, about 300 samples in 3 s.
    let addr = format!("127.0.0.1:{}", free_port().unwrap());
    let idle = samples_shown(&run_with_watch(&addr).join().unwrap());
    assert!((1..=400).contains(&idle), "{idle} samples with no client");

    // A client of the fleet's plot: the truth and the estimates too (some
    // 900), not every camera frame, view, command and wheel report (some 4 500).
    let addr = format!("127.0.0.1:{}", free_port().unwrap());
    let run = run_with_watch(&addr);
    let (first, second) = runtime().block_on(async {
        let first = watch_some(&addr, Duration::from_millis(1500), &|t| t == "/fleet").await;
        // It went away: the next one is taken, and sees every channel, though
        // it offers only the protocol's old name (Lichtblick up to 1.21).
        let old = formation_viz::relay::OLD_NAME;
        let second = watch_as(old, &addr, Duration::from_millis(1000), &|_| true).await;
        (first, second)
    });
    let plotted = samples_shown(&run.join().unwrap());
    eprintln!(
        "a watch of 3 s: {idle} samples heard with no client, {plotted} with a client of /fleet"
    );
    assert!(first.messages.get("/fleet").is_some_and(|m| m.len() > 5));
    assert_eq!(first.messages.keys().collect::<Vec<_>>(), ["/fleet"]);
    assert!(
        (500..3000).contains(&plotted),
        "{plotted} samples for a plot of the fleet (idle {idle})"
    );
    assert!(second.info.is_some(), "the second client was refused");
    assert_eq!(
        second.protocol.as_deref(),
        Some(formation_viz::relay::OLD_NAME)
    );
    assert_eq!(first.protocol.as_deref(), Some("foxglove.sdk.v1"));
    assert!(second.messages.get("/scene").is_some_and(|m| !m.is_empty()));
}
