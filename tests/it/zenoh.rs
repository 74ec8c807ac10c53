//! The agents over Zenoh (issue 4), on loopback only, each test on its own
//! ports, every await under a timeout, every child process killed on drop.

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use formation_robot::Twist;
use formation_wire::codec::{self, Format};
use formation_wire::keys::Fleet;
use formation_wire::msg::{Command as Cmd, Estimate, Message, Sighting, ViewAngles, Wheels};

use crate::cli::Scratch;
use crate::common::formation_ok as formation;

const EXE: &str = env!("CARGO_BIN_EXE_formation");

pub(crate) fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A child process killed when the test ends, however it ends.
pub(crate) struct Agent(pub Child);

impl Agent {
    pub(crate) fn start<S: AsRef<std::ffi::OsStr>>(args: &[S]) -> Agent {
        let child = Command::new(EXE)
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("the agent starts");
        Agent(child)
    }
}

impl Agent {
    /// Waits for the child to exit by itself, failing the test after `limit`.
    pub(crate) fn wait_exit(&mut self, limit: Duration, what: &str) {
        let start = Instant::now();
        while self.0.try_wait().unwrap().is_none() {
            assert!(
                start.elapsed() < limit,
                "{what} did not end within {limit:?}"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

/// Waits until something listens on loopback `port`, failing the test after 30 s.
pub(crate) fn wait_for_port(port: u16) {
    let start = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "nothing listens on {port}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

impl Drop for Agent {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// A Zenoh session of the test itself: peer, loopback, no multicast.
pub(crate) async fn session(listen: Option<u16>, connect: Option<u16>) -> zenoh::Session {
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", "\"peer\"").unwrap();
    c.insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    let listen = listen.map_or("tcp/127.0.0.1:0".to_string(), |p| {
        format!("tcp/127.0.0.1:{p}")
    });
    c.insert_json5("listen/endpoints", &format!("[\"{listen}\"]"))
        .unwrap();
    if let Some(p) = connect {
        c.insert_json5("connect/endpoints", &format!("[\"tcp/127.0.0.1:{p}\"]"))
            .unwrap();
    }
    tokio::time::timeout(Duration::from_secs(10), zenoh::open(c))
        .await
        .expect("session in time")
        .expect("a session")
}

pub(crate) fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

#[test]
fn lockstep_over_zenoh_equals_simulate_for_two_seeds() {
    for seed in ["3", "4"] {
        let run = formation(&["run", "--clock", "lockstep", "--seed", seed, "--json"]);
        let sim = formation(&["simulate", "--seed", seed, "--json"]);
        assert_eq!(
            String::from_utf8_lossy(&run.stdout),
            String::from_utf8_lossy(&sim.stdout),
            "seed {seed}"
        );
    }
}

#[test]
fn lockstep_with_agent_processes_and_json_payloads_equals_simulate() {
    let run = formation(&[
        "run",
        "--processes",
        "--encoding",
        "json",
        "--seed",
        "5",
        "--json",
        "--controller",
        "switching",
    ]);
    let sim = formation(&[
        "simulate",
        "--seed",
        "5",
        "--json",
        "--controller",
        "switching",
    ]);
    assert_eq!(
        String::from_utf8_lossy(&run.stdout),
        String::from_utf8_lossy(&sim.stdout)
    );
}

pub(crate) fn short_scenario(dir: &Scratch, seconds: f64) -> String {
    let text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/paper.toml"))
            .unwrap();
    let path = dir.0.join("short.toml");
    std::fs::write(
        &path,
        text.replacen("\nduration = 40.0", &format!("\nduration = {seconds}"), 1),
    )
    .unwrap();
    path.to_str().unwrap().to_string()
}

#[test]
fn realtime_converges_and_reports_misses_and_latency() {
    let dir = Scratch::new("realtime");
    let scenario = short_scenario(&dir, 4.0);
    let out = dir.0.join("out");
    let o = formation(&[
        "run",
        "--clock",
        "realtime",
        "--scenario",
        &scenario,
        "--controller",
        "switching",
        "--json",
        "--out",
        out.to_str().unwrap(),
    ]);
    let json: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let runtime: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("runtime.json")).unwrap()).unwrap();
    let r = &runtime[0];
    assert_eq!(r["ticks"], 400);
    assert!(r["deadline_misses"].is_u64());
    let lat = &r["latency_us"];
    // 400 ticks x 3 robots; a loaded machine may answer some ticks late.
    assert!(lat["count"].as_u64().unwrap() > 600, "{lat}");
    assert!(lat["p50"].as_u64().unwrap() <= lat["p99"].as_u64().unwrap());
    assert!(lat["p99"].as_u64().unwrap() <= lat["max"].as_u64().unwrap());
    // Converged: the last second's estimate and tracking errors are small.
    for f in 1..=2 {
        let csv = std::fs::read_to_string(out.join(format!("switching-follower{f}.csv"))).unwrap();
        let rows: Vec<Vec<f64>> = csv
            .lines()
            .skip(1)
            .map(|l| l.split(',').filter_map(|x| x.parse().ok()).collect())
            .collect();
        assert!(
            rows.len() > 350,
            "the monitor saw only {} ticks",
            rows.len()
        );
        let tail = &rows[rows.len() - 100..];
        let err = tail
            .iter()
            .map(|r| (r[9] - r[12]).abs())
            .fold(0.0, f64::max);
        let track = tail.iter().map(|r| (r[9] - 0.3).abs()).fold(0.0, f64::max);
        assert!(
            err < 0.05 && track < 0.05,
            "follower {f}: |rho - rho_hat| {err}, |rho - rho_des| {track} in the last second"
        );
    }
    assert!(
        json["controllers"]["switching"]["followers"][0]["est_err_rms"]["all"]
            .as_f64()
            .unwrap()
            < 0.1
    );
}

fn garbage_for(key: &str) -> Vec<(Vec<u8>, zenoh::bytes::Encoding)> {
    use zenoh::bytes::Encoding;
    let bin = |schema: &str| Encoding::APPLICATION_OCTET_STREAM.with_schema(schema.to_string());
    let nan_view = ViewAngles {
        tick: 1,
        robot: 0,
        sightings: vec![Sighting {
            target: 1,
            centre: f64::NAN,
            marker: None,
        }],
    };
    let mut out = vec![
        (Vec::new(), Encoding::APPLICATION_OCTET_STREAM),
        (b"\x09garbage".to_vec(), Encoding::APPLICATION_OCTET_STREAM),
        (
            vec![1, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff],
            Encoding::APPLICATION_OCTET_STREAM,
        ),
        (b"{not json".to_vec(), Encoding::APPLICATION_JSON),
        (
            codec::encode(&nan_view).unwrap(),
            bin(&codec::encoding_name::<ViewAngles>()),
        ),
        (
            codec::encode(&Cmd {
                tick: 0,
                seq: 1,
                robot: 1,
                twist: Twist::ZERO,
            })
            .unwrap(),
            bin("formation/Bogus;v1"),
        ),
    ];
    if key.ends_with("/wheels") {
        let w = |robot, tick| Wheels {
            tick,
            robot,
            twist: Twist::new(9.0, 9.0),
            stopped: false,
            from_substep: 0,
        };
        let own: u16 = key.split('/').rev().nth(1).unwrap().parse().unwrap();
        for bad in [w(own, 1_000_000_000), w(own + 1, 1)] {
            out.push((
                codec::encode(&bad).unwrap(),
                bin(&codec::encoding_name::<Wheels>()),
            ));
        }
    }
    if key.ends_with("/cmd") {
        let c = Cmd {
            tick: 1,
            seq: u64::MAX,
            robot: 7,
            twist: Twist::new(1.0, 1.0),
        };
        out.push((
            codec::encode(&c).unwrap(),
            bin(&codec::encoding_name::<Cmd>()),
        ));
        let nan = Cmd {
            twist: Twist::new(f64::NAN, 0.0),
            robot: 1,
            ..c
        };
        out.push((
            codec::encode_as(&nan, Format::Json).unwrap(),
            zenoh::bytes::Encoding::APPLICATION_JSON.with_schema(codec::encoding_name::<Cmd>()),
        ));
    }
    out
}

/// A well-formed sample of tick 1 for a view or wheels key: stale later in a run.
fn stale_for(key: &str) -> Option<(Vec<u8>, zenoh::bytes::Encoding)> {
    let robot: u16 = key.split('/').rev().nth(1)?.parse().ok()?;
    let enc = |schema: String| zenoh::bytes::Encoding::APPLICATION_OCTET_STREAM.with_schema(schema);
    if key.ends_with("/view") {
        let v = ViewAngles {
            tick: 1,
            robot,
            sightings: vec![],
        };
        return Some((
            codec::encode(&v).unwrap(),
            enc(codec::encoding_name::<ViewAngles>()),
        ));
    }
    if key.ends_with("/wheels") {
        let w = Wheels {
            tick: 1,
            robot,
            twist: Twist::new(1.0, 1.0),
            stopped: false,
            from_substep: 0,
        };
        return Some((
            codec::encode(&w).unwrap(),
            enc(codec::encoding_name::<Wheels>()),
        ));
    }
    None
}

#[test]
fn garbage_on_every_key_is_counted_and_changes_nothing() {
    let dir = Scratch::new("garbage");
    let out = dir.0.join("out");
    let port = free_port();
    let stdout = dir.0.join("stdout.json");
    let mut child = Agent(
        Command::new(EXE)
            .args([
                "run",
                "--controller",
                "standard",
                "--seed",
                "6",
                "--json",
                "--out",
                out.to_str().unwrap(),
            ])
            .args(["--listen", &format!("tcp/127.0.0.1:{port}")])
            .stdout(std::fs::File::create(&stdout).unwrap())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let fleet = Fleet::new("formation/default/standard").unwrap();
    let keys: Vec<String> = ["sim/clock", "sim/truth", "leader/estimate"]
        .iter()
        .map(|k| format!("{}/{k}", fleet.name()))
        .chain((0..3).flat_map(|id| {
            ["camera", "view", "cmd", "wheels"].map(|k| format!("{}/robot/{id}/{k}", fleet.name()))
        }))
        .collect();
    let rt = runtime();
    let sent = rt.block_on(async {
        // Connect to the run's monitor once it listens, then spray until the run ends.
        let start = Instant::now();
        let s = loop {
            if std::net::TcpStream::connect(("127.0.0.1", port)).is_ok() {
                break session(None, Some(port)).await;
            }
            assert!(
                start.elapsed() < Duration::from_secs(30),
                "the run never listened"
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        };
        // Once the run is well past tick 1, valid-looking samples of tick 1 are stale.
        let progress = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
        let p = progress.clone();
        let _estimates = s
            .declare_subscriber(format!("{}/leader/estimate", fleet.name()))
            .callback(move |sample| {
                if let Some(e) = decode::<Estimate>(&sample) {
                    p.fetch_max(e.tick, std::sync::atomic::Ordering::Relaxed);
                }
            })
            .await
            .unwrap();
        let mut sent = 0;
        while child.0.try_wait().unwrap().is_none() && start.elapsed() < Duration::from_secs(120) {
            let late = progress.load(std::sync::atomic::Ordering::Relaxed) > 100;
            for key in &keys {
                let stale = late.then(|| stale_for(key)).flatten();
                for (payload, enc) in garbage_for(key).into_iter().chain(stale) {
                    let put = s.put(key.clone(), payload).encoding(enc);
                    tokio::time::timeout(Duration::from_secs(5), put)
                        .await
                        .unwrap()
                        .unwrap();
                    sent += 1;
                }
            }
            // A steady trickle: a flood would only measure back-pressure.
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        tokio::time::timeout(Duration::from_secs(10), s.close())
            .await
            .unwrap()
            .unwrap();
        sent
    });
    let status = child.0.wait().unwrap();
    assert!(status.success(), "the run under garbage failed");
    assert!(sent > 1000, "sent only {sent} bad samples");
    let runtime: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("runtime.json")).unwrap()).unwrap();
    let dropped = &runtime[0]["dropped"];
    for reason in [
        "empty",
        "version",
        "malformed",
        "non_finite",
        "schema",
        "future",
        "stale",
        "key_mismatch",
        "unknown_robot",
    ] {
        assert!(
            dropped[reason].as_u64().unwrap_or(0) > 0,
            "nothing dropped as {reason}: {dropped}"
        );
    }
    // The metrics are those of the clean run, but for the count of dropped messages.
    let clean = formation(&[
        "simulate",
        "--controller",
        "standard",
        "--seed",
        "6",
        "--json",
    ]);
    let mut dirty: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&stdout).unwrap()).unwrap();
    assert!(
        dirty["controllers"]["standard"]["messages_dropped"]
            .as_f64()
            .unwrap()
            > 0.0
    );
    dirty["controllers"]["standard"]["messages_dropped"] = serde_json::json!(0.0);
    let clean: serde_json::Value = serde_json::from_slice(&clean.stdout).unwrap();
    assert_eq!(dirty, clean);
}

/// The newest estimate seen on the fleet, shared with the test's thread.
type Latest = std::sync::Arc<std::sync::Mutex<Option<Estimate>>>;

fn decode<T: Message>(sample: &zenoh::sample::Sample) -> Option<T> {
    codec::decode(&sample.payload().to_bytes()).ok()
}

#[test]
fn followers_leave_and_come_back_and_robots_stop_without_a_leader() {
    let dir = Scratch::new("presence");
    let scenario = short_scenario(&dir, 60.0);
    let hub = free_port();
    let fleet = "formation/presence-test";
    let agent = |role: &str, id: u16| -> Agent {
        let mut a: Vec<String> = [
            "agent",
            role,
            "--id",
            &id.to_string(),
            "--fleet",
            fleet,
            "--clock",
            "realtime",
        ]
        .map(String::from)
        .to_vec();
        a.extend([
            "--scenario".into(),
            scenario.clone(),
            "--connect".into(),
            format!("tcp/127.0.0.1:{hub}"),
        ]);
        Agent::start(&a)
    };
    let rt = runtime();
    rt.block_on(async {
        let s = session(Some(hub), None).await;
        let latest: Latest = Default::default();
        let l = latest.clone();
        let _est = s
            .declare_subscriber(format!("{fleet}/leader/estimate"))
            .callback(move |sample| {
                if let Some(e) = decode::<Estimate>(&sample) {
                    *l.lock().unwrap() = Some(e);
                }
            })
            .await
            .unwrap();
        let cmds = s
            .declare_subscriber(format!("{fleet}/robot/*/cmd"))
            .await
            .unwrap();
        let wheels = s
            .declare_subscriber(format!("{fleet}/robot/*/wheels"))
            .await
            .unwrap();
        let present = |robot: u16| {
            latest.lock().unwrap().as_ref().and_then(|e| {
                e.followers
                    .iter()
                    .find(|f| f.robot == robot)
                    .map(|f| f.present)
            })
        };
        // Waits up to `limit` for `cond`, returning how long it took.
        async fn within(limit: Duration, mut cond: impl FnMut() -> bool) -> Option<Duration> {
            let t = Instant::now();
            while t.elapsed() < limit {
                if cond() {
                    return Some(t.elapsed());
                }
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
            None
        }
        let mut leader = Some(agent("leader", 0));
        let _robots: Vec<Agent> = (0..2).map(|id| agent("robot", id)).collect();
        let mut follower2 = Some(agent("robot", 2));
        let _sim = agent("sim", 0);
        within(Duration::from_secs(30), || present(2) == Some(true))
            .await
            .expect("the fleet came up");

        drop(follower2.take());
        let gone = within(Duration::from_secs(3), || present(2) == Some(false)).await;
        let gone = gone.expect("the leader never reported follower 2 gone");
        assert!(
            gone < Duration::from_secs(1),
            "follower 2 reported gone after {gone:?}"
        );
        // The other follower is still commanded.
        let until = Instant::now() + Duration::from_millis(300);
        let mut to_1 = 0;
        while let Ok(Ok(sample)) = tokio::time::timeout_at(until.into(), cmds.recv_async()).await {
            if sample.key_expr().as_str().ends_with("robot/1/cmd") {
                to_1 += 1;
            }
        }
        assert!(
            to_1 > 10,
            "follower 1 got {to_1} commands in 300 ms after follower 2 left"
        );

        follower2 = Some(agent("robot", 2));
        within(Duration::from_secs(10), || present(2) == Some(true))
            .await
            .expect("follower 2 was not picked up again");
        let back = within(Duration::from_secs(3), || {
            latest.lock().unwrap().as_ref().is_some_and(|e| {
                e.followers[1].present
                    && e.followers[1].measured
                    && e.followers[1].command != Twist::ZERO
            })
        })
        .await;
        assert!(back.is_some(), "follower 2 is present but not commanded");

        // Without a leader every robot stops within its timeout (5 periods) plus transport.
        drop(leader.take());
        let stopped_at = Instant::now();
        let mut stopped = std::collections::BTreeSet::new();
        while stopped.len() < 3 && stopped_at.elapsed() < Duration::from_secs(3) {
            if let Ok(Ok(sample)) =
                tokio::time::timeout(Duration::from_millis(100), wheels.recv_async()).await
            {
                if let Some(w) = decode::<Wheels>(&sample) {
                    if w.stopped && w.twist == Twist::ZERO {
                        stopped.insert(w.robot);
                    }
                }
            }
        }
        assert_eq!(
            stopped.len(),
            3,
            "robots {stopped:?} stopped within {:?} of the leader's end",
            stopped_at.elapsed()
        );
        assert!(
            stopped_at.elapsed() < Duration::from_secs(1),
            "stopping took {:?}",
            stopped_at.elapsed()
        );
        drop(follower2);
        tokio::time::timeout(Duration::from_secs(10), s.close())
            .await
            .unwrap()
            .unwrap();
    });
}
