//! The agents over Zenoh, on loopback only, each test on its own
//! ports, every await under a timeout, every child process killed on drop.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use formation_runtime::bus::{Bus, NetConfig, SessionMode};
use formation_runtime::fleet::process::{Proc, free_port};
use formation_wire::codec::{self, Format};
use formation_wire::geometry::Twist;
use formation_wire::keys::{Fleet, Key, Selector};
use formation_wire::msg::{Command as Cmd, Estimate, Guard, Sighting, View, Wheels};
use formation_wire::protocol::Payload;

use crate::cli::Scratch;
use crate::common::{PATIENT, formation_ok as formation};

const EXE: &str = env!("CARGO_BIN_EXE_formation");

/// `formation ARGS`, quiet, killed when the test ends however it ends.
pub(crate) fn quiet<S: AsRef<std::ffi::OsStr>>(args: &[S]) -> Proc {
    Proc::quiet(std::path::Path::new(EXE), args).expect("formation starts")
}

/// The test's own session on `fleet`, through the runtime's bus: peer,
/// loopback, no multicast, listening on `listen` (or any port), connecting to `connect`.
pub(crate) async fn test_bus(fleet: &str, listen: Option<u16>, connect: Option<u16>) -> Bus {
    let net = NetConfig {
        mode: Some(SessionMode::Peer),
        listen: vec![format!("tcp/127.0.0.1:{}", listen.unwrap_or(0))],
        connect: connect
            .map(|p| format!("tcp/127.0.0.1:{p}"))
            .into_iter()
            .collect(),
        no_multicast_scouting: true,
        ..NetConfig::default()
    };
    let fleet = Fleet::new(fleet).unwrap();
    tokio::time::timeout(
        Duration::from_secs(10),
        Bus::open(&net, fleet, Format::Bincode, "test"),
    )
    .await
    .expect("session in time")
    .expect("a session")
}

/// Decodes every sample on `selector` into `seen`, until the session closes.
pub(crate) async fn watch(
    bus: &Bus,
    selector: Selector,
    mut seen: impl FnMut(Key, Payload) + Send + 'static,
) -> tokio::task::JoinHandle<()> {
    let mut tap = bus.tap(&[selector], 65_536).await.unwrap();
    let bus = bus.clone();
    tokio::spawn(async move {
        while let Some(heard) = tap.recv().await {
            if let Some((key, payload)) = bus.decode_heard(&heard) {
                seen(key, payload);
            }
        }
    })
}

/// Closes the test's session, in time.
pub(crate) async fn close(bus: Bus) {
    tokio::time::timeout(Duration::from_secs(10), bus.close())
        .await
        .unwrap()
        .unwrap();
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
        let run = formation(
            &[
                &["run", "--clock", "lockstep", "--seed", seed, "--json"][..],
                &PATIENT,
            ]
            .concat(),
        );
        let sim = formation(&["simulate", "--seed", seed, "--json"]);
        assert_eq!(
            String::from_utf8_lossy(&run.stdout),
            String::from_utf8_lossy(&sim.stdout),
            "seed {seed}"
        );
    }
}

/// `formation run` with `run_args` and `simulate`, both with `common` (the
/// scenario), the seed and the controller, print the same JSON; if not, the
/// run's own account (its stderr) says why.
pub(crate) fn assert_run_equals_simulate(
    run_args: &[&str],
    common: &[&str],
    seed: &str,
    controller: &str,
) {
    let common = [
        common,
        &["--seed", seed, "--json", "--controller", controller],
    ]
    .concat();
    let run = formation(&[&["run"], run_args, &PATIENT, &common[..]].concat());
    let sim = formation(&[&["simulate"], &common[..]].concat());
    let (run_json, sim_json) = (
        String::from_utf8_lossy(&run.stdout),
        String::from_utf8_lossy(&sim.stdout),
    );
    if run_json != sim_json {
        let first = run_json
            .lines()
            .zip(sim_json.lines())
            .position(|(a, b)| a != b);
        panic!(
            "formation run {run_args:?} {common:?} differs from simulate, first at line {first:?}:\n\
             run's stderr:\n{}\nrun:\n{run_json}\nsimulate:\n{sim_json}",
            String::from_utf8_lossy(&run.stderr)
        );
    }
}

#[test]
fn lockstep_with_agent_processes_and_json_payloads_equals_simulate() {
    assert_run_equals_simulate(
        &["--processes", "--encoding", "json"],
        &[],
        "5",
        "switching",
    );
}

#[test]
fn lockstep_with_several_robots_per_session_equals_simulate() {
    // Robots 0 and 1 on one session (one child process), robot 2 on another.
    assert_run_equals_simulate(
        &["--processes", "--robots-per-session", "2"],
        &[],
        "7",
        "switching",
    );
}

#[test]
fn lockstep_with_rendered_images_equals_simulate() {
    // Each robot renders its camera's image from the scene its frame
    // brings and detects its sightings in it, in its own process.
    assert_run_equals_simulate(
        &["--processes"],
        &["--vision", "rendered", "--duration", "4"],
        "6",
        "switching",
    );
}

pub(crate) fn short_scenario(dir: &Scratch, seconds: f64) -> String {
    let text = crate::common::paper_toml();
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

fn garbage_for(key: &Key) -> Vec<(Vec<u8>, zenoh::bytes::Encoding)> {
    use zenoh::bytes::Encoding;
    let bin = |schema: &str| Encoding::APPLICATION_OCTET_STREAM.with_schema(schema.to_string());
    let nan_view = View {
        tick: 1,
        robot: 0,
        sightings: vec![Sighting {
            target: 1,
            centre: f64::NAN,
            marker: None,
        }]
        .into(),
        applied: None,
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
            bin(&codec::encoding_name::<View>()),
        ),
        (
            codec::encode(&Cmd {
                tick: 0,
                seq: 1,
                robot: 1,
                twist: Twist::ZERO,
                term: 1,
            })
            .unwrap(),
            bin("formation/Bogus;v1"),
        ),
    ];
    if let Key::Wheels(own) = *key {
        let w = |robot, tick| Wheels {
            tick,
            robot,
            twist: Twist::new(9.0, 9.0),
            stopped: false,
            from_substep: 0,
            guard: Guard::Clear,
        };
        for bad in [w(own, 1_000_000_000), w(own + 1, 1)] {
            out.push((
                codec::encode(&bad).unwrap(),
                bin(&codec::encoding_name::<Wheels>()),
            ));
        }
    }
    if let Key::Cmd(_) = key {
        let c = Cmd {
            tick: 1,
            seq: u64::MAX,
            robot: 7,
            twist: Twist::new(1.0, 1.0),
            term: 1,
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
fn stale_for(key: &Key) -> Option<(Vec<u8>, zenoh::bytes::Encoding)> {
    let enc = |schema: String| zenoh::bytes::Encoding::APPLICATION_OCTET_STREAM.with_schema(schema);
    if let Key::View(robot) = *key {
        let v = View {
            tick: 1,
            robot,
            sightings: vec![].into(),
            applied: None,
        };
        return Some((
            codec::encode(&v).unwrap(),
            enc(codec::encoding_name::<View>()),
        ));
    }
    if let Key::Wheels(robot) = *key {
        let w = Wheels {
            tick: 1,
            robot,
            twist: Twist::new(1.0, 1.0),
            stopped: false,
            from_substep: 0,
            guard: Guard::Clear,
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
    let port = free_port().unwrap();
    let stdout = dir.0.join("stdout.json");
    let mut child = Proc::spawn(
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
            .args(PATIENT)
            .args(["--listen", &format!("tcp/127.0.0.1:{port}")])
            .stdout(std::fs::File::create(&stdout).unwrap())
            .stderr(Stdio::null()),
        "formation",
    )
    .unwrap();
    let keys: Vec<Key> = [Key::Clock, Key::Truth, Key::Estimate(0)]
        .into_iter()
        .chain((0..3).flat_map(|id| {
            [
                Key::Camera(id),
                Key::View(id),
                Key::Cmd(id),
                Key::Wheels(id),
            ]
        }))
        .collect();
    let rt = runtime();
    let sent = rt.block_on(async {
        // Connect to the run's monitor once it listens, then spray until the run ends.
        let start = Instant::now();
        let s = loop {
            if std::net::TcpStream::connect(("127.0.0.1", port)).is_ok() {
                break test_bus("formation/default/standard", None, Some(port)).await;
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
        let _estimates = watch(&s, Selector::Key(Key::Estimate(0)), move |_, payload| {
            if let Payload::Estimate(e) = payload {
                p.fetch_max(e.tick, std::sync::atomic::Ordering::Relaxed);
            }
        })
        .await;
        let mut sent = 0;
        while child.child().try_wait().unwrap().is_none()
            && start.elapsed() < Duration::from_secs(120)
        {
            let late = progress.load(std::sync::atomic::Ordering::Relaxed) > 100;
            for key in &keys {
                let stale = late.then(|| stale_for(key)).flatten();
                for (payload, enc) in garbage_for(key).into_iter().chain(stale) {
                    let put = s.session.put(s.fleet.key(key), payload).encoding(enc);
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
        close(s).await;
        sent
    });
    let status = child.child().wait().unwrap();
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

/// What the presence test sees of the fleet, shared with its checks.
#[derive(Default)]
struct Seen {
    /// The newest estimate.
    latest: Option<Estimate>,
    /// Commands to follower 1 so far.
    commands_to_1: u64,
    /// When each robot reported itself stopped with zero wheels.
    stopped: Vec<(Instant, u16)>,
}

#[test]
fn followers_leave_and_come_back_and_robots_stop_without_a_leader() {
    let dir = Scratch::new("presence");
    let scenario = short_scenario(&dir, 60.0);
    let hub = free_port().unwrap();
    let fleet = "formation/presence-test";
    let agent = |role: &str, id: u16| -> Proc {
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
        quiet(&a)
    };
    let rt = runtime();
    rt.block_on(async {
        let s = test_bus(fleet, Some(hub), None).await;
        let seen: std::sync::Arc<std::sync::Mutex<Seen>> = Default::default();
        let into = seen.clone();
        let _watch = watch(&s, Selector::All, move |key, payload| {
            let mut seen = into.lock().unwrap();
            match (key, payload) {
                (Key::Estimate(0), Payload::Estimate(e)) => seen.latest = Some(e),
                (Key::Cmd(1), Payload::Command(_)) => seen.commands_to_1 += 1,
                (Key::Wheels(robot), Payload::Wheels(w)) if w.stopped && w.twist == Twist::ZERO => {
                    seen.stopped.push((Instant::now(), robot))
                }
                _ => {}
            }
        })
        .await;
        let present = |robot: u16| {
            seen.lock().unwrap().latest.as_ref().and_then(|e| {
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
        let _robots: Vec<Proc> = (0..2).map(|id| agent("robot", id)).collect();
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
        let before = seen.lock().unwrap().commands_to_1;
        tokio::time::sleep(Duration::from_millis(300)).await;
        let to_1 = seen.lock().unwrap().commands_to_1 - before;
        assert!(
            to_1 > 10,
            "follower 1 got {to_1} commands in 300 ms after follower 2 left"
        );

        follower2 = Some(agent("robot", 2));
        within(Duration::from_secs(10), || present(2) == Some(true))
            .await
            .expect("follower 2 was not picked up again");
        let back = within(Duration::from_secs(3), || {
            seen.lock().unwrap().latest.as_ref().is_some_and(|e| {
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
        let stopped = || {
            let seen = seen.lock().unwrap();
            let robots = seen.stopped.iter().filter(|(at, _)| *at >= stopped_at);
            robots
                .map(|(_, r)| *r)
                .collect::<std::collections::BTreeSet<u16>>()
        };
        let all = within(Duration::from_secs(3), || stopped().len() == 3).await;
        let stopped = stopped();
        assert_eq!(
            stopped.len(),
            3,
            "robots {stopped:?} stopped within {:?} of the leader's end",
            stopped_at.elapsed()
        );
        let all = all.unwrap();
        assert!(all < Duration::from_secs(1), "stopping took {all:?}");
        drop(follower2);
        close(s).await;
    });
}

/// A client that starts before its router (or whose one try the router could not
/// take in time) keeps trying, and joins once the router listens.
#[test]
fn a_client_joins_a_router_that_comes_up_late() {
    runtime().block_on(async {
        let port = free_port().unwrap();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let client = NetConfig {
            mode: Some(SessionMode::Client),
            connect: vec![endpoint.clone()],
            ..NetConfig::default()
        };
        let joining = tokio::spawn(async move { client.open().await });
        tokio::time::sleep(Duration::from_millis(1500)).await;
        assert!(!joining.is_finished(), "the client gave up at once");
        let router = NetConfig {
            mode: Some(SessionMode::Router),
            listen: vec![endpoint],
            ..NetConfig::default()
        };
        let router = tokio::time::timeout(Duration::from_secs(10), router.open())
            .await
            .expect("router in time")
            .expect("a router");
        let client = tokio::time::timeout(Duration::from_secs(20), joining)
            .await
            .expect("the client joins in time")
            .unwrap()
            .expect("a client session");
        for session in [client, router] {
            tokio::time::timeout(Duration::from_secs(10), session.close())
                .await
                .unwrap()
                .unwrap();
        }
    });
}

#[test]
fn gramian_law_in_lockstep_equals_simulate() {
    assert_run_equals_simulate(&[], &[], "6", "gramian");
}

/// `run --trace-hops`: every sample of the agents' drivers is in the file,
/// and each lockstep tick is followed back hop by hop (camera, view,
/// command, wheels) with stages that add up to the tick.
#[test]
fn a_hop_trace_follows_each_lockstep_tick_through_its_four_hops() {
    let dir = Scratch::new("trace-hops");
    let file = dir.0.join("hops.jsonl");
    let o = formation(&[
        "run",
        "--followers",
        "2",
        "--duration",
        "1",
        "--controller",
        "switching",
        "--trace-hops",
        file.to_str().unwrap(),
    ]);
    let events: Vec<formation_runtime::hops::Event> = std::fs::read_to_string(&file)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).expect("an event a line"))
        .collect();
    let puts = |key: &str| {
        events
            .iter()
            .filter(|e| {
                e.what == formation_runtime::hops::What::Put && e.key.as_deref() == Some(key)
            })
            .count()
    };
    // 100 ticks: each robot's view and wheels put once a tick.
    for key in ["robot/1/view", "robot/2/wheels", "robot/0/cmd"] {
        assert_eq!(puts(key), 100, "{key}");
    }
    let table = String::from_utf8_lossy(&o.stderr).to_string();
    let followed: usize = table
        .split("time goes: ")
        .nth(1)
        .and_then(|s| s.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no count of ticks followed in {table}"));
    assert!(followed >= 99, "{followed} ticks followed: {table}");
    for hop in [
        "camera sim -> robot",
        "view robot -> leader",
        "cmd leader -> robot",
        "wheels robot -> sim",
    ] {
        for stage in ["wire", "wake-up", "handle"] {
            assert!(
                table
                    .lines()
                    .any(|l| l.starts_with(hop) && l.contains(stage)),
                "no {stage} of {hop} in {table}"
            );
        }
    }
    let medians = |what: &str| -> String {
        let line = table.lines().find(|l| l.starts_with(what)).unwrap();
        line[what.len()..].split_whitespace().take(2).collect()
    };
    assert_eq!(
        medians("the chain's sum"),
        medians("the tick (clock to clock)"),
        "the stages add up to the tick: {table}"
    );
}
