//! Access control: with deploy/secure/router.json5 agents join the router with
//! their credentials; a rogue client on a robot's command key is refused, so the
//! run's metrics are `formation simulate`'s, while the same client with the
//! leader's credentials changes them (the control: the ACL stops the rogue).
//! The same configs under zenohd (deploy/zenohd.sh, FORMATION_ZENOHD) are the
//! ignored tests, which fail without it.

use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use formation_wire::codec;
use formation_wire::geometry::Twist;
use formation_wire::msg::Command as Cmd;

use crate::cli::Scratch;
use crate::common::{formation_ok, simulate_json};
use formation_runtime::fleet::process::{Proc, free_port, wait_listening};

use crate::zenoh::runtime;

const EXE: &str = env!("CARGO_BIN_EXE_formation");
const SECURE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/deploy/secure");

/// A client of the router on `port`, without credentials.
fn anonymous_config(port: u16) -> zenoh::Config {
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", "\"client\"").unwrap();
    c.insert_json5("connect/endpoints", &format!("[\"tcp/127.0.0.1:{port}\"]"))
        .unwrap();
    c.insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    c
}

fn client_config(port: u16, user: &str, password: &str) -> zenoh::Config {
    let mut c = anonymous_config(port);
    c.insert_json5("transport/auth/usrpwd/user", &format!("\"{user}\""))
        .unwrap();
    c.insert_json5("transport/auth/usrpwd/password", &format!("\"{password}\""))
        .unwrap();
    c
}

/// The arguments an agent adds for a user: credentials, a CA.
type AgentExtra = Box<dyn Fn(&str) -> Vec<String>>;

/// Which router a fleet goes through.
#[derive(Clone, Copy)]
enum Router<'a> {
    /// `formation router`, the zenoh crate in router mode.
    Formation,
    /// The official router at this path.
    Zenohd(&'a str),
}

/// zenohd, where FORMATION_ZENOHD says, else on the PATH; why not if neither.
fn zenohd() -> Result<String, String> {
    let exe = std::env::var("FORMATION_ZENOHD").unwrap_or_else(|_| "zenohd".to_string());
    let out = Command::new(&exe)
        .arg("--version")
        .output()
        .map_err(|e| format!("cannot run {exe} ({e}): install it with deploy/zenohd.sh"))?;
    let version = String::from_utf8_lossy(&out.stdout);
    if !version.contains("1.10.2") {
        return Err(format!("{exe} is {version}, not 1.10.2"));
    }
    Ok(exe)
}

/// zenohd: a test that calls it is ignored unless asked for, and fails without it.
pub(crate) fn require_zenohd() -> String {
    crate::common::require(zenohd())
}

/// A router and the agents of a fleet, as client processes of it.
struct RouterFleet {
    _router: Proc,
    endpoint: String,
    extra: AgentExtra,
}

impl RouterFleet {
    /// `router` listening on `endpoint`, with `config` (a file in `cwd`) and
    /// more of its own flags `args`.
    fn start(
        router: Router,
        config: Option<&str>,
        args: &[&str],
        cwd: &str,
        port: u16,
        endpoint: String,
        extra: AgentExtra,
    ) -> RouterFleet {
        let mut command = match router {
            Router::Formation => {
                let mut c = Command::new(EXE);
                c.args(["router", "--listen", &endpoint]).args(args);
                if let Some(file) = config {
                    c.args(["--config", file]);
                }
                c
            }
            Router::Zenohd(exe) => {
                let mut c = Command::new(exe);
                c.args(["--listen", &endpoint]).args(args);
                if let Some(file) = config {
                    c.args(["--config", file]);
                }
                c
            }
        };
        let router = Proc::spawn(
            command
                .current_dir(cwd)
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::null()),
            "router",
        )
        .unwrap();
        wait_listening(port, Duration::from_secs(30)).unwrap();
        RouterFleet {
            _router: router,
            endpoint,
            extra,
        }
    }

    fn agent(&self, role: &[&str], user: &str, stdout: Stdio) -> Proc {
        Proc::spawn(
            Command::new(EXE)
                .arg("agent")
                .args(role)
                .args(["--mode", "client", "--connect", &self.endpoint])
                .args(["--controller", "switching", "--seed", "3"])
                .args((self.extra)(user))
                .stdin(Stdio::null())
                .stdout(stdout)
                .stderr(Stdio::null()),
            "formation",
        )
        .unwrap()
    }

    /// The monitor, the leader and the robots (the sim is left to the caller).
    fn monitor_leader_robots(&self) -> (Proc, Vec<Proc>) {
        let monitor = self.agent(&["monitor"], "monitor", Stdio::piped());
        let mut others = vec![self.agent(&["leader"], "leader", Stdio::null())];
        for i in 0..3 {
            let id = i.to_string();
            others.push(self.agent(&["robot", "--id", &id], &format!("robot{i}"), Stdio::null()));
        }
        (monitor, others)
    }
}

/// What the monitor printed once the run ended.
fn metrics_of(mut monitor: Proc) -> String {
    let mut out = monitor.child().stdout.take().unwrap();
    // Read while it runs: a large fleet's metrics overflow the pipe's buffer.
    let reader = std::thread::spawn(move || {
        let mut json = String::new();
        std::io::Read::read_to_string(&mut out, &mut json).map(|_| json)
    });
    monitor.wait_exit(Duration::from_secs(60)).unwrap();
    reader.join().unwrap().unwrap()
}

/// `formation secure init` of `args` into a scratch directory.
fn secure_init(name: &str, args: &[&str]) -> Scratch {
    // Tests run at once in one process: each its own directory.
    static NEXT: AtomicU64 = AtomicU64::new(0);
    let dir = Scratch::new(&format!("{name}-{}", NEXT.fetch_add(1, Ordering::Relaxed)));
    let out = dir.0.to_str().unwrap();
    formation_ok(&[&["secure", "init", "--out", out], args].concat());
    dir
}

/// `formation secure init --tls` for a router on a free loopback port: the port and the files.
fn tls_init(name: &str) -> (u16, Scratch) {
    let port = free_port().unwrap();
    let dir = secure_init(
        name,
        &["--tls", "--listen", &format!("tls/127.0.0.1:{port}")],
    );
    (port, dir)
}

/// `user`'s file of kind `ext` (txt, pem, key) that `secure init` wrote in `dir`.
fn agent_file(dir: &std::path::Path, user: &str, ext: &str) -> String {
    dir.join(format!("agents/{user}.{ext}"))
        .display()
        .to_string()
}

/// The flag that logs an agent in as `user` with the credentials in `dir`.
fn credentials_in(dir: &std::path::Path, user: &str) -> Vec<String> {
    vec!["--credentials".to_string(), agent_file(dir, user, "txt")]
}

/// The password `secure init` gave `user` in `dir`.
fn password(dir: &Scratch, user: &str) -> String {
    let line = std::fs::read_to_string(agent_file(&dir.0, user, "txt")).unwrap();
    let (name, password) = line.trim_end().split_once(':').unwrap();
    assert_eq!(name, user);
    password.to_string()
}

/// The router of a fresh `secure init` for paper on a free port, its
/// agents with their credentials files.
fn secure_router(router: Router) -> (u16, RouterFleet, Scratch) {
    let dir = secure_init("secure", &[]);
    let port = free_port().unwrap();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let root = dir.0.clone();
    let fleet = RouterFleet::start(
        router,
        Some("router.json5"),
        &[],
        dir.0.to_str().unwrap(),
        port,
        endpoint.clone(),
        Box::new(move |user| credentials_in(&root, user)),
    );
    (port, fleet, dir)
}

/// The secure fleet's metrics while a client with `rogue`'s credentials sprays
/// robot 1's command key, and how many clock ticks that client saw.
fn run_with_rogue(router: Router, rogue: &str) -> (String, u64) {
    let (port, fleet, dir) = secure_router(router);
    let rogue = (rogue, password(&dir, rogue));
    let (monitor, _others) = fleet.monitor_leader_robots();
    let start = Instant::now();
    let rt = runtime();
    let seen = rt.block_on(async {
        let s = tokio::time::timeout(
            Duration::from_secs(10),
            zenoh::open(client_config(port, rogue.0, &rogue.1)),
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
        let _sim = fleet.agent(&["sim", "--await", "monitor"], "sim", Stdio::null());
        let mut seq = 1u64 << 40;
        while start.elapsed() < Duration::from_secs(90) {
            let c = Cmd {
                tick: 0,
                seq,
                robot: 1,
                twist: Twist::new(1.0, 1.0),
                term: 1,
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
    (metrics_of(monitor), seen)
}

#[test]
fn the_acl_refuses_a_rogue_command_and_lets_the_leader_through() {
    assert_the_acl_holds(Router::Formation);
}

#[test]
#[ignore = "needs zenohd 1.10.2 (deploy/zenohd.sh, then FORMATION_ZENOHD)"]
fn zenohd_with_the_secure_config_refuses_a_rogue_command() {
    assert_the_acl_holds(Router::Zenohd(&require_zenohd()));
}

#[test]
#[ignore = "needs zenohd 1.10.2 (deploy/zenohd.sh, then FORMATION_ZENOHD)"]
fn a_fleet_through_zenohd_gives_the_offline_metrics() {
    let exe = require_zenohd();
    let port = free_port().unwrap();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let fleet = RouterFleet::start(
        Router::Zenohd(&exe),
        Some("router.json5"),
        &[],
        concat!(env!("CARGO_MANIFEST_DIR"), "/deploy"),
        port,
        endpoint,
        Box::new(|_| Vec::new()),
    );
    let (monitor, _others) = fleet.monitor_leader_robots();
    let _sim = fleet.agent(&["sim", "--await", "monitor"], "sim", Stdio::null());
    assert_eq!(metrics_of(monitor), simulate_json("switching", 3));
}

#[test]
#[ignore = "needs zenohd 1.10.2 with its REST and storage plugins (deploy/zenohd.sh) and curl"]
fn curl_reads_the_latest_estimate_from_zenohd_rest_and_storage() {
    let exe = require_zenohd();
    // deploy/zenohd.sh puts the plugins beside zenohd's bin/, in lib/.
    let plugins = std::path::Path::new(&exe).parent().unwrap().join("../lib");
    assert!(
        plugins.join("libzenoh_plugin_rest.so").is_file(),
        "this test needs zenohd's REST plugin in {} (deploy/zenohd.sh builds it)",
        plugins.display()
    );
    let port = free_port().unwrap();
    let http = free_port().unwrap();
    let fleet = RouterFleet::start(
        Router::Zenohd(&exe),
        Some("zenohd.json5"),
        &[
            "--plugin-search-dir",
            plugins.to_str().unwrap(),
            "--rest-http-port",
            &format!("127.0.0.1:{http}"),
        ],
        concat!(env!("CARGO_MANIFEST_DIR"), "/deploy"),
        port,
        format!("tcp/127.0.0.1:{port}"),
        Box::new(|_| vec!["--encoding".to_string(), "json".to_string()]),
    );
    let (monitor, _others) = fleet.monitor_leader_robots();
    let _sim = fleet.agent(&["sim", "--await", "monitor"], "sim", Stdio::null());
    assert_eq!(metrics_of(monitor), simulate_json("switching", 3));
    // The storage holds the latest sample of every key; the REST plugin serves it.
    let url = format!("http://127.0.0.1:{http}/formation/default/leader/estimate");
    let out = Command::new("curl")
        .args([
            "--silent",
            "--show-error",
            "--fail",
            "--max-time",
            "10",
            &url,
        ])
        .output()
        .expect("curl runs");
    assert!(
        out.status.success(),
        "curl {url}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let replies: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let reply = &replies[0];
    assert_eq!(
        reply["key"], "formation/default/leader/estimate",
        "{replies}"
    );
    // Our encoding names the schema, so the plugin passes the JSON on as base64.
    let value = match &reply["value"] {
        serde_json::Value::String(b64) => {
            use base64::Engine;
            let bytes = base64::engine::general_purpose::STANDARD
                .decode(b64)
                .unwrap();
            serde_json::from_slice(&bytes).unwrap()
        }
        v => v.clone(),
    };
    let last = formation_sim::scenario::Scenario::paper().ticks() - 1;
    assert_eq!(value["tick"], last, "{value}");
    assert_eq!(value["followers"].as_array().unwrap().len(), 2);
}

/// Under `router` with deploy/secure/: a rogue with the monitor's credentials
/// changes nothing, with the leader's it does; a wrong password gets no session.
fn assert_the_acl_holds(router: Router) {
    let expected = simulate_json("switching", 3);
    let (refused, seen) = run_with_rogue(router, "monitor");
    assert!(
        seen > 1000,
        "the rogue saw only {seen} ticks: was it connected?"
    );
    assert_eq!(refused, expected, "the rogue's commands got through");
    let (allowed, _) = run_with_rogue(router, "leader");
    assert_ne!(
        allowed, expected,
        "with the leader's credentials the same commands count"
    );

    // A wrong password, or none, does not even get a session.
    let (port, _fleet, _dir) = secure_router(router);
    runtime().block_on(async {
        let open = zenoh::open(client_config(port, "leader", "wrong"));
        let result = tokio::time::timeout(Duration::from_secs(20), open).await;
        assert!(
            !matches!(result, Ok(Ok(_))),
            "a wrong password opened a session"
        );
        let open = zenoh::open(anonymous_config(port));
        let result = tokio::time::timeout(Duration::from_secs(20), open).await;
        assert!(
            !matches!(result, Ok(Ok(_))),
            "a client without credentials opened a session"
        );
    });
}

/// A CA and a certificate for `localhost` signed by it, made with openssl.
fn certificates(dir: &std::path::Path) -> Result<(), String> {
    let run = |args: &[&str]| -> Result<(), String> {
        let o = Command::new("openssl")
            .args(args)
            .current_dir(dir)
            .output()
            .map_err(|e| format!("no openssl: {e}"))?;
        if o.status.success() {
            Ok(())
        } else {
            Err(format!(
                "openssl {args:?}: {}",
                String::from_utf8_lossy(&o.stderr)
            ))
        }
    };
    std::fs::write(
        dir.join("ext.cnf"),
        "subjectAltName=DNS:localhost,IP:127.0.0.1\n",
    )
    .unwrap();
    run(&[
        "req",
        "-x509",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        "ca.key",
        "-out",
        "ca.pem",
        "-days",
        "2",
        "-subj",
        "/CN=formation test CA",
    ])?;
    run(&[
        "req",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        "router.key",
        "-out",
        "router.csr",
        "-subj",
        "/CN=localhost",
    ])?;
    run(&[
        "x509",
        "-req",
        "-in",
        "router.csr",
        "-CA",
        "ca.pem",
        "-CAkey",
        "ca.key",
        "-CAcreateserial",
        "-out",
        "router.pem",
        "-days",
        "2",
        "-extfile",
        "ext.cnf",
    ])
}

#[test]
#[ignore = "needs the openssl command, to make the certificates"]
fn a_fleet_over_tls_gives_the_offline_metrics() {
    let dir = Scratch::new("tls");
    crate::common::require(certificates(&dir.0));
    let file = |name: &str| dir.0.join(name).to_str().unwrap().to_string();
    let port = free_port().unwrap();
    let endpoint = format!("tls/localhost:{port}");
    let ca = file("ca.pem");
    let fleet = RouterFleet::start(
        Router::Formation,
        None,
        &[
            "--tls-cert",
            &file("router.pem"),
            "--tls-key",
            &file("router.key"),
        ],
        dir.0.to_str().unwrap(),
        port,
        endpoint.clone(),
        Box::new(move |_| vec!["--tls-ca".to_string(), ca.clone()]),
    );
    let (monitor, _others) = fleet.monitor_leader_robots();
    let _sim = fleet.agent(&["sim", "--await", "monitor"], "sim", Stdio::null());
    assert_eq!(metrics_of(monitor), simulate_json("switching", 3));
    // Without the CA the router's certificate is not trusted: no session.
    runtime().block_on(async {
        let mut c = zenoh::Config::default();
        c.insert_json5("mode", "\"client\"").unwrap();
        c.insert_json5("connect/endpoints", &format!("[\"{endpoint}\"]"))
            .unwrap();
        c.insert_json5("scouting/multicast/enabled", "false")
            .unwrap();
        let open = tokio::time::timeout(Duration::from_secs(20), zenoh::open(c)).await;
        assert!(
            !matches!(open, Ok(Ok(_))),
            "an untrusted router was accepted"
        );
    });
}

#[test]
fn deploy_secure_is_what_secure_init_writes_for_paper() {
    let dir = secure_init("secure-paper", &["--scenario", "paper"]);
    let committed = std::path::Path::new(SECURE);
    let read = |root: &std::path::Path, file: &str| {
        std::fs::read_to_string(root.join(file)).unwrap_or_else(|e| panic!("{file}: {e}"))
    };
    assert_eq!(
        read(committed, "router.json5"),
        read(&dir.0, "router.json5"),
        "deploy/secure/router.json5 is stale: formation secure init --scenario paper --out deploy/secure --force"
    );
    let users = |root: &std::path::Path| -> Vec<String> {
        read(root, "credentials.txt")
            .lines()
            .map(|l| l.split(':').next().unwrap().to_string())
            .collect()
    };
    assert_eq!(users(committed), users(&dir.0));
    let listing = |root: &std::path::Path| -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(root.join("agents"))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        names
    };
    assert_eq!(listing(committed), listing(&dir.0));
    // The passwords are drawn afresh each time.
    assert_ne!(
        read(committed, "credentials.txt"),
        read(&dir.0, "credentials.txt")
    );
}

/// What the rogue matrix tries.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
enum Try {
    Publish,
    Subscribe,
    Token,
}

/// Paper's users, as `secure init` names them.
const USERS: [&str; 8] = [
    "sim", "leader", "monitor", "robot0", "robot1", "robot2", "recorder", "watcher",
];

/// The keys of paper's fleet, relative to it.
fn data_keys() -> Vec<String> {
    formation_wire::keys::Key::data_keys(3)
        .map(|k| k.relative())
        .collect()
}

/// Every kind of token a user might declare.
fn tokens() -> Vec<String> {
    ["sim", "leader", "monitor", "recorder", "watcher"]
        .iter()
        .map(|r| format!("alive/{r}/0"))
        .chain((0..3).map(|i| format!("alive/robot/{i}")))
        .collect()
}

/// What the design lets `user` do with `key` (docs/method.md §8's roles, written
/// out here by hand, not derived from the generator that is under test).
fn designed(user: &str, what: Try, key: &str) -> bool {
    let robot = user.strip_prefix("robot");
    let own = |leaf: &str| robot.is_some_and(|i| key == format!("robot/{i}/{leaf}"));
    match what {
        Try::Publish => match user {
            "sim" => ["sim/clock", "sim/truth"].contains(&key) || key.ends_with("/camera"),
            "leader" => key == "leader/estimate" || key.ends_with("/cmd"),
            _ => own("view") || own("wheels"),
        },
        Try::Subscribe => match user {
            "sim" => key.ends_with("/wheels"),
            // Its own estimate key too: a standby follows it, a leader steps down on a newer term.
            "leader" => key.ends_with("/view") || key == "sim/clock" || key == "leader/estimate",
            "monitor" => ["sim/truth", "leader/estimate", "sim/clock"].contains(&key),
            "recorder" | "watcher" => true,
            _ => own("camera") || own("cmd") || key == "sim/clock",
        },
        Try::Token => match (user, robot) {
            ("watcher", _) => false,
            ("leader", None) => key == "alive/leader/0" || key == "alive/standby/0",
            (_, Some(i)) => key == format!("alive/robot/{i}"),
            (role, None) => key == format!("alive/{role}/0"),
        },
    }
}

/// Which user published on a key, from the owners of paper's keys.
fn owner(key: &str) -> &'static str {
    USERS
        .iter()
        .find(|u| designed(u, Try::Publish, key))
        .expect("every data key has a publisher")
}

/// For every user of paper's generated configuration: publish on every key,
/// subscribe to every key, declare every kind of token, through `router`.
/// The entries allowed, as (what, user, key).
fn rogue_matrix(router: Router) -> std::collections::BTreeSet<(Try, String, String)> {
    use std::collections::BTreeSet;
    use std::sync::Mutex;
    let (port, _fleet, dir) = secure_router(router);
    let fleet = "formation/default";
    let rt = runtime();
    rt.block_on(async {
        let open = |user: &str| {
            let config = client_config(port, user, &password(&dir, user));
            async move {
                tokio::time::timeout(Duration::from_secs(20), zenoh::open(config))
                    .await
                    .expect("a session in time")
                    .expect("valid credentials")
            }
        };
        let mut sessions = Vec::new();
        for user in USERS {
            sessions.push((user, open(user).await));
        }
        let allowed: Arc<Mutex<BTreeSet<(Try, String, String)>>> = Arc::default();
        let settle = || tokio::time::sleep(Duration::from_millis(1500));

        // Subscribe: each user to each key; each key's owner publishes once.
        let mut subscribers = Vec::new();
        for (user, s) in &sessions {
            for key in data_keys() {
                let (allowed, user) = (allowed.clone(), user.to_string());
                let k = key.clone();
                let sub = s
                    .declare_subscriber(format!("{fleet}/{key}"))
                    .allowed_origin(zenoh::sample::Locality::Remote)
                    .callback(move |_| {
                        allowed
                            .lock()
                            .unwrap()
                            .insert((Try::Subscribe, user.clone(), k.clone()));
                    })
                    .await
                    .unwrap();
                subscribers.push(sub);
            }
        }
        let owners: Vec<_> = ["sim", "leader", "robot0", "robot1", "robot2"]
            .iter()
            .map(|u| (*u, open(u)))
            .collect();
        let mut owner_sessions = Vec::new();
        for (u, s) in owners {
            owner_sessions.push((u, s.await));
        }
        settle().await;
        for key in data_keys() {
            let (_, s) = owner_sessions
                .iter()
                .find(|(u, _)| *u == owner(&key))
                .unwrap();
            s.put(format!("{fleet}/{key}"), "probe").await.unwrap();
        }
        settle().await;
        drop(subscribers);

        // Publish: the recorder's credentials watch everything.
        let watcher = open("recorder").await;
        let heard = allowed.clone();
        let _watch = watcher
            .declare_subscriber(format!("{fleet}/**"))
            .callback(move |sample| {
                let key = sample.key_expr().as_str()[fleet.len() + 1..].to_string();
                let user = String::from_utf8(sample.payload().to_bytes().into_owned()).unwrap();
                heard.lock().unwrap().insert((Try::Publish, user, key));
            })
            .await
            .unwrap();
        settle().await;
        for (user, s) in &sessions {
            for key in data_keys() {
                s.put(format!("{fleet}/{key}"), user.to_string())
                    .await
                    .unwrap();
            }
        }
        settle().await;

        // Tokens: one user at a time, so that the watcher knows whose.
        let up: Arc<Mutex<BTreeSet<String>>> = Arc::default();
        let seen = up.clone();
        let _presence = watcher
            .liveliness()
            .declare_subscriber(format!("{fleet}/alive/**"))
            .callback(move |sample| {
                let key = sample.key_expr().as_str()[fleet.len() + 1..].to_string();
                if sample.kind() == zenoh::sample::SampleKind::Put {
                    seen.lock().unwrap().insert(key);
                }
            })
            .await
            .unwrap();
        // The watch must be in place at the router before the first token.
        settle().await;
        for (user, s) in &sessions {
            let mut declared = Vec::new();
            for token in tokens() {
                declared.push(
                    s.liveliness()
                        .declare_token(format!("{fleet}/{token}"))
                        .await
                        .unwrap(),
                );
            }
            tokio::time::sleep(Duration::from_millis(1000)).await;
            for token in std::mem::take(&mut *up.lock().unwrap()) {
                allowed
                    .lock()
                    .unwrap()
                    .insert((Try::Token, user.to_string(), token));
            }
            for t in declared {
                t.undeclare().await.unwrap();
            }
            tokio::time::sleep(Duration::from_millis(300)).await;
            up.lock().unwrap().clear();
        }
        for (_, s) in sessions.into_iter().chain(owner_sessions) {
            s.close().await.unwrap();
        }
        watcher.close().await.unwrap();
        allowed.lock().unwrap().clone()
    })
}

/// The rogue matrix through `router` equals the design, entry for entry.
fn assert_least_privilege(router: Router) {
    let allowed = rogue_matrix(router);
    let mut tried = 0;
    let mut wrong = Vec::new();
    for user in USERS {
        for (what, keys) in [
            (Try::Publish, data_keys()),
            (Try::Subscribe, data_keys()),
            (Try::Token, tokens()),
        ] {
            for key in keys {
                tried += 1;
                let entry = (what, user.to_string(), key.clone());
                let (want, got) = (designed(user, what, &key), allowed.contains(&entry));
                if want != got {
                    wrong.push(format!(
                        "{user} {what:?} {key}: designed {want}, router {got}"
                    ));
                }
            }
        }
    }
    let refused = tried - allowed.len();
    eprintln!(
        "rogue matrix: {tried} tried, {refused} refused, {} allowed",
        allowed.len()
    );
    assert!(
        wrong.is_empty(),
        "{} entries differ:\n{}",
        wrong.len(),
        wrong.join("\n")
    );
}

#[test]
fn every_user_may_do_what_it_was_designed_for_and_nothing_else() {
    assert_least_privilege(Router::Formation);
}

#[test]
#[ignore = "needs zenohd 1.10.2 (deploy/zenohd.sh, then FORMATION_ZENOHD)"]
fn zenohd_enforces_the_same_least_privilege() {
    assert_least_privilege(Router::Zenohd(&require_zenohd()));
}

/// A spoofed token: robot 2's agent is not running, but a client
/// holding robot 2's credentials declares its token. The sim starts (it sees
/// every token), robot 2 misses three deadlines, and the fleet goes on
/// without it: the metrics are those of the offline run with robot 2 hung
/// (up, never answering), which equal a run whose robot 2 left after three ticks.
#[test]
fn a_token_without_data_no_longer_holds_the_fleet() {
    use formation_sim::{report::Report, scenario::Scenario};
    let s = Scenario::paper();
    let trace = formation_sim::offline::run_hung(
        &s,
        formation_leader::pairs::ControllerKind::Switching,
        3,
        &[2],
        3,
    );
    let report = Report {
        scenario: s.name.clone(),
        seeds: vec![3],
        controllers: vec![(
            formation_leader::pairs::ControllerKind::Switching,
            vec![trace.metrics()],
        )],
    };
    let expected = format!(
        "{}\n",
        serde_json::to_string_pretty(&report.to_json()).unwrap()
    );

    let (port, mut fleet, dir) = secure_router(Router::Formation);
    let credentials = std::mem::replace(&mut fleet.extra, Box::new(|_| Vec::new()));
    fleet.extra = Box::new(move |user| {
        let mut args = credentials(user);
        // The leader runs a tick short of robot 2 at half of it: the robots
        // then have 500 ms to answer within the sim's, even on a loaded machine.
        args.extend(["--deadline-ms", "1000", "--gone-after-misses", "3"].map(String::from));
        args
    });
    let rt = runtime();
    let rogue = rt.block_on(async {
        let s = tokio::time::timeout(
            Duration::from_secs(20),
            zenoh::open(client_config(port, "robot2", &password(&dir, "robot2"))),
        )
        .await
        .unwrap()
        .unwrap();
        let token = s
            .liveliness()
            .declare_token("formation/default/alive/robot/2")
            .await
            .unwrap();
        (s, token)
    });
    let monitor = fleet.agent(&["monitor"], "monitor", Stdio::piped());
    let _others = [
        fleet.agent(&["leader"], "leader", Stdio::null()),
        fleet.agent(&["robot", "--id", "0"], "robot0", Stdio::null()),
        fleet.agent(&["robot", "--id", "1"], "robot1", Stdio::null()),
    ];
    let _sim = fleet.agent(&["sim", "--await", "monitor"], "sim", Stdio::null());
    let metrics = metrics_of(monitor);
    rt.block_on(async {
        drop(rogue.1);
        tokio::time::timeout(Duration::from_secs(10), rogue.0.close())
            .await
            .unwrap()
            .unwrap();
    });
    assert_eq!(metrics, expected);
    assert_ne!(metrics, simulate_json("switching", 3));
}

/// `secure init --tls`: the fleet runs over mutual TLS with its users'
/// certificates; a client without a certificate gets no session, and one
/// with another agent's certificate gets a session but none of the rights
/// of the user it logs in as (the ACL asks for both names).
#[test]
fn mutual_tls_asks_for_the_certificate_of_the_user() {
    let (port, dir) = tls_init("mtls");
    let file = |name: &str| dir.0.join(name).display().to_string();
    let endpoint = format!("tls/localhost:{port}");
    let (ca, root) = (file("ca.pem"), dir.0.clone());
    let fleet = RouterFleet::start(
        Router::Formation,
        Some("router.json5"),
        &[],
        dir.0.to_str().unwrap(),
        port,
        endpoint.clone(),
        Box::new(move |user| {
            let mut args = vec![
                "--tls-ca".to_string(),
                ca.clone(),
                "--tls-client-cert".to_string(),
                agent_file(&root, user, "pem"),
                "--tls-client-key".to_string(),
                agent_file(&root, user, "key"),
            ];
            args.extend(credentials_in(&root, user));
            args
        }),
    );
    let (monitor, _others) = fleet.monitor_leader_robots();
    let _sim = fleet.agent(&["sim", "--await", "monitor"], "sim", Stdio::null());
    assert_eq!(metrics_of(monitor), simulate_json("switching", 3));

    // user, the certificate it shows (none: no client certificate).
    let config = |user: &str, cert: Option<&str>| {
        let mut c = client_config(port, user, &password(&dir, user));
        c.insert_json5("connect/endpoints", &format!("[\"{endpoint}\"]"))
            .unwrap();
        let mut set = |key: &str, value: String| {
            c.insert_json5(&format!("transport/link/tls/{key}"), &value)
                .unwrap()
        };
        let quoted = |path: String| serde_json::to_string(&path).unwrap();
        set("root_ca_certificate", quoted(file("ca.pem")));
        if let Some(cert) = cert {
            set(
                "connect_certificate",
                quoted(agent_file(&dir.0, cert, "pem")),
            );
            set(
                "connect_private_key",
                quoted(agent_file(&dir.0, cert, "key")),
            );
            set("enable_mtls", "true".to_string());
        }
        c
    };
    runtime().block_on(async {
        let open = |c| async move {
            tokio::time::timeout(Duration::from_secs(20), zenoh::open(c))
                .await
                .expect("an answer in time")
        };
        assert!(
            open(config("leader", None)).await.is_err(),
            "a client without a certificate got a session"
        );
        let sim = open(config("sim", Some("sim"))).await.unwrap();
        let heard = |s: zenoh::Session| async move {
            let count = Arc::new(AtomicU64::new(0));
            let c = count.clone();
            let sub = s
                .declare_subscriber("formation/default/sim/clock")
                .callback(move |_| {
                    c.fetch_add(1, Ordering::Relaxed);
                })
                .await
                .unwrap();
            (s, sub, count)
        };
        let own = heard(open(config("leader", Some("leader"))).await.unwrap()).await;
        let borrowed = heard(open(config("leader", Some("robot1"))).await.unwrap()).await;
        tokio::time::sleep(Duration::from_millis(1500)).await;
        for _ in 0..5 {
            sim.put("formation/default/sim/clock", "probe")
                .await
                .unwrap();
        }
        tokio::time::sleep(Duration::from_millis(1500)).await;
        assert_eq!(
            own.2.load(Ordering::Relaxed),
            5,
            "the leader with its own certificate"
        );
        assert_eq!(
            borrowed.2.load(Ordering::Relaxed),
            0,
            "the leader's password with robot 1's certificate"
        );
        for s in [sim, own.0, borrowed.0] {
            s.close().await.unwrap();
        }
    });
}

/// A generated configuration for a 100-follower fleet: the one-agent-per-robot
/// layout loads in Zenoh, and the layout of a host file (robots hosted 51 and
/// 50 to an agent) lets that fleet run through the secured router, with the
/// offline metrics.
#[test]
fn a_generated_configuration_for_a_100_follower_fleet_lets_it_run() {
    let per_robot = secure_init("wedge-100", &["--scenario", "wedge-100"]);
    let config = per_robot.0.join("router.json5");
    zenoh::Config::from_file(&config).unwrap_or_else(|e| panic!("{}: {e}", config.display()));
    let users = std::fs::read_to_string(per_robot.0.join("credentials.txt")).unwrap();
    assert_eq!(
        users.lines().count(),
        101 + 5,
        "a user per robot, sim, leader, monitor, recorder, viewer"
    );

    let hosts = Scratch::new("wedge-100-hosts");
    let file = hosts.0.join("fleet.conf");
    std::fs::write(
        &file,
        "# host address formation ...\n\
         router  10.0.0.1  router --listen tcp/10.0.0.1:7447\n\
         monitor 10.0.0.2  agent monitor $ARGS\n\
         leader  10.0.0.3  agent leader $ARGS\n\
         hosta   10.0.0.4  agent robot --id 0-50 $ARGS\n\
         hostb   10.0.0.5  agent robot --id 51-100 $ARGS\n\
         sim     10.0.0.6  agent sim --await monitor $ARGS\n",
    )
    .unwrap();
    let dir = secure_init(
        "wedge-100-secure",
        &["--scenario", "wedge-100", "--hosts", file.to_str().unwrap()],
    );
    let port = free_port().unwrap();
    let root = dir.0.clone();
    let fleet = RouterFleet::start(
        Router::Formation,
        Some("router.json5"),
        &[],
        dir.0.to_str().unwrap(),
        port,
        format!("tcp/127.0.0.1:{port}"),
        Box::new(move |user| {
            let mut args = credentials_in(&root, user);
            args.extend(["--scenario", "wedge-100", "--duration", "1"].map(String::from));
            args.extend(crate::common::PATIENT.map(String::from));
            args
        }),
    );
    let monitor = fleet.agent(&["monitor"], "monitor", Stdio::piped());
    let _others = [
        fleet.agent(&["leader"], "leader", Stdio::null()),
        fleet.agent(&["robot", "--id", "0-50"], "robots0-50", Stdio::null()),
        fleet.agent(&["robot", "--id", "51-100"], "robots51-100", Stdio::null()),
    ];
    let _sim = fleet.agent(&["sim", "--await", "monitor"], "sim", Stdio::null());
    let offline = formation_ok(&[
        "simulate",
        "--scenario",
        "wedge-100",
        "--duration",
        "1",
        "--seed",
        "3",
        "--controller",
        "switching",
        "--json",
    ]);
    assert_eq!(
        metrics_of(monitor),
        String::from_utf8(offline.stdout).unwrap()
    );
}

/// A TLS link busy both ways at once stays up and loses nothing: zenoh-link-tls
/// 1.10.2 let the reading and the writing task share the one rustls
/// connection, and a write that met a read mid-record failed with "handshake
/// not complete" and closed the link (third_party/zenoh-link-tls/PATCHED.md).
/// Two peers each stream 20 000 numbered samples of 4 KiB to the other,
/// reliable and blocking, at once; each counts the other's token going and
/// any sample missing or out of order.
#[test]
fn a_tls_link_busy_both_ways_stays_up_and_loses_nothing() {
    let (port, dir) = tls_init("tls-race");
    let file = |name: &str| serde_json::to_string(&dir.0.join(name).display().to_string()).unwrap();
    let peer = |listen: bool| {
        let mut c = zenoh::Config::default();
        let set =
            |c: &mut zenoh::Config, key: &str, value: &str| c.insert_json5(key, value).unwrap();
        set(&mut c, "mode", "\"peer\"");
        set(&mut c, "scouting/multicast/enabled", "false");
        set(
            &mut c,
            "transport/link/tls/root_ca_certificate",
            &file("ca.pem"),
        );
        if listen {
            set(
                &mut c,
                "listen/endpoints",
                &format!("[\"tls/localhost:{port}\"]"),
            );
            set(
                &mut c,
                "transport/link/tls/listen_certificate",
                &file("router.pem"),
            );
            set(
                &mut c,
                "transport/link/tls/listen_private_key",
                &file("router.key"),
            );
        } else {
            set(
                &mut c,
                "connect/endpoints",
                &format!("[\"tls/localhost:{port}\"]"),
            );
        }
        c
    };
    // Per side: samples heard in order, faults (a gap, a sample out of
    // order, the other's token gone).
    type Tally = Arc<(AtomicU64, AtomicU64)>;
    const SAMPLES: u64 = 20_000;
    const PAYLOAD: usize = 4096;
    let side = |s: zenoh::Session, me: &'static str, other: &'static str| async move {
        let tally: Tally = Arc::default();
        let t = tally.clone();
        let sub = s
            .declare_subscriber(format!("tls-race/{other}"))
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes();
                let n = u64::from_le_bytes(bytes[..8].try_into().unwrap());
                if t.0.fetch_add(1, Ordering::SeqCst) != n {
                    t.1.fetch_add(1, Ordering::SeqCst);
                }
            })
            .await
            .unwrap();
        let t = tally.clone();
        let watch = s
            .liveliness()
            .declare_subscriber(format!("tls-race/alive/{other}"))
            .callback(move |sample| {
                if sample.kind() == zenoh::sample::SampleKind::Delete {
                    t.1.fetch_add(1, Ordering::SeqCst);
                }
            })
            .await
            .unwrap();
        let token = s
            .liveliness()
            .declare_token(format!("tls-race/alive/{me}"))
            .await
            .unwrap();
        (s, sub, watch, token, tally)
    };
    runtime().block_on(async {
        let open = |c| tokio::time::timeout(Duration::from_secs(20), zenoh::open(c));
        let a = open(peer(true)).await.unwrap().unwrap();
        let b = open(peer(false)).await.unwrap().unwrap();
        let a = side(a, "a", "b").await;
        let b = side(b, "b", "a").await;
        tokio::time::sleep(Duration::from_millis(500)).await;
        let stream = |s: zenoh::Session, me: &'static str| async move {
            let p = s
                .declare_publisher(format!("tls-race/{me}"))
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .await
                .unwrap();
            let mut payload = vec![0u8; PAYLOAD];
            for n in 0..SAMPLES {
                payload[..8].copy_from_slice(&n.to_le_bytes());
                p.put(payload.clone()).await.unwrap();
            }
        };
        let started = Instant::now();
        let (ra, rb) = tokio::join!(
            tokio::spawn(stream(a.0.clone(), "a")),
            tokio::spawn(stream(b.0.clone(), "b"))
        );
        ra.unwrap();
        rb.unwrap();
        // Everything sent is heard unless the link closed under it.
        let heard = |t: &Tally| t.0.load(Ordering::SeqCst);
        while (heard(&a.4) < SAMPLES || heard(&b.4) < SAMPLES)
            && started.elapsed() < Duration::from_secs(60)
        {
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        for (name, t) in [("a", &a.4), ("b", &b.4)] {
            assert_eq!(
                (heard(t), t.1.load(Ordering::SeqCst)),
                (SAMPLES, 0),
                "{name}: samples heard, faults (gaps, disorder, the other's token gone)"
            );
        }
        eprintln!(
            "{} samples of {PAYLOAD} bytes each way over TLS in {:.1} s",
            SAMPLES,
            started.elapsed().as_secs_f64()
        );
        for s in [a.0, b.0] {
            tokio::time::timeout(Duration::from_secs(20), s.close())
                .await
                .unwrap()
                .unwrap();
        }
    });
}
