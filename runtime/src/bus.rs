//! The agents' one door to Zenoh: the session configuration (peer mode on
//! explicit endpoints by default, a JSON5 file and `--connect`/`--listen` on top),
//! publishers that set the sample's encoding, decoding with every bad sample
//! dropped and counted by reason, and liveliness tokens.

use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use formation_wire::codec::{self, Format};
use formation_wire::impair::{Impaired, Links};
use formation_wire::keys::{Fleet, Key, Selector, Who};
use formation_wire::protocol::{DropReason, Input, Late, Node, Payload};

use crate::error::{Result, RuntimeError};
use crate::hops::HopTrace;
use crate::impair::NetRules;
use crate::tap::{Heard, Tap};
use zenoh::Session;
use zenoh::bytes::Encoding;
use zenoh::pubsub::Publisher;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::{Locality, Sample};

/// The Zenoh options every agent takes, after zenoh's own examples.
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct NetConfig {
    /// A Zenoh JSON5 configuration file; the flags below override it.
    pub zenoh_config: Option<PathBuf>,
    /// Zenoh mode: peer (default, no router needed) or client (of a router, for
    /// fleets across hosts: with --connect tcp/<router>:7447).
    pub mode: Option<SessionMode>,
    /// Endpoints to connect to, e.g. tcp/192.168.1.2:7447.
    pub connect: Vec<String>,
    /// Endpoints to listen on (default tcp/127.0.0.1:0, any free port on loopback).
    pub listen: Vec<String>,
    /// Turn multicast scouting off (it is off unless a config file turns it on).
    pub no_multicast_scouting: bool,
    /// User name for a router with user/password authentication (deploy/secure/).
    pub user: Option<String>,
    /// Password of --user (or the environment variable, which `ps` does not show).
    pub password: Option<String>,
    /// A file of one `user:password` line (`formation secure init` writes one
    /// per agent, mode 0600), instead of --user and --password.
    pub credentials: Option<PathBuf>,
    /// TLS (`tls/host:port` endpoints): the certificate authority that signed the
    /// router's certificate (PEM).
    pub tls_ca: Option<PathBuf>,
    /// TLS: this node's certificate (PEM), to listen on `tls/` endpoints.
    pub tls_cert: Option<PathBuf>,
    /// TLS: the private key of --tls-cert (PEM).
    pub tls_key: Option<PathBuf>,
    /// Mutual TLS: this node's client certificate (PEM), which a router that
    /// asks for one checks (`formation secure init --tls`).
    pub tls_client_cert: Option<PathBuf>,
    /// Mutual TLS: the private key of --tls-client-cert (PEM).
    pub tls_client_key: Option<PathBuf>,
    /// How long this session may go silent before the other end drops it,
    /// and its liveliness tokens with it (ms; Zenoh's default is 10 000). A
    /// standby leader takes over about this long after its leader is cut
    /// off; the session sends keep-alives four times as often.
    #[serde(default)]
    pub lease_ms: Option<u64>,
}

/// The loopback port where `formation run` waits for tools on the same host
/// (`record`, `view`, `agent monitor`), and where they look with no flags.
/// `FORMATION_LOCAL_PORT` sets another.
pub const LOCAL_PORT: u16 = 7450;

/// The port of [`LOCAL_PORT`], or of `FORMATION_LOCAL_PORT` when set.
pub fn local_port() -> Result<u16> {
    match std::env::var("FORMATION_LOCAL_PORT") {
        Ok(v) => v.parse().map_err(|_| {
            RuntimeError::Config(format!("FORMATION_LOCAL_PORT={v} is not a port number"))
        }),
        Err(_) => Ok(LOCAL_PORT),
    }
}

/// `tcp/127.0.0.1:<local port>`.
pub fn local_endpoint() -> Result<String> {
    Ok(format!("tcp/127.0.0.1:{}", local_port()?))
}

/// How a session takes part in Zenoh's routing.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SessionMode {
    /// Links directly to other peers (no router needed).
    Peer,
    /// Joins one router, which routes for it.
    Client,
    /// Routes for its clients and other routers.
    Router,
}

impl SessionMode {
    fn json5(self) -> &'static str {
        match self {
            SessionMode::Peer => "\"peer\"",
            SessionMode::Client => "\"client\"",
            SessionMode::Router => "\"router\"",
        }
    }
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
/// The payload format an agent publishes in.
#[serde(rename_all = "lowercase")]
pub enum WireFormat {
    /// Version byte + bincode 2 (compact, the default).
    #[default]
    Bincode,
    /// Plain JSON, readable by generic Zenoh tools.
    Json,
}

impl From<WireFormat> for Format {
    fn from(w: WireFormat) -> Format {
        match w {
            WireFormat::Bincode => Format::Bincode,
            WireFormat::Json => Format::Json,
        }
    }
}

impl NetConfig {
    /// Whether no flag or file says where the fleet is.
    pub fn is_unset(&self) -> bool {
        self.connect.is_empty()
            && self.listen.is_empty()
            && self.zenoh_config.is_none()
            && self.mode.is_none()
    }

    /// A tool's configuration: as given, or with nothing given, a peer that
    /// looks for `formation run` on this host at [`local_endpoint`] and keeps
    /// looking, so the tool and the run may start in either order.
    pub fn or_local(&self) -> Result<NetConfig> {
        if !self.is_unset() {
            return Ok(self.clone());
        }
        Ok(NetConfig {
            connect: vec![local_endpoint()?],
            ..self.clone()
        })
    }

    /// A Zenoh session with this configuration; a failure is one plain sentence.
    /// A client of several routers starts on one that answers (see
    /// [`answering_first`]).
    pub async fn open(&self) -> Result<zenoh::Session> {
        let mut net = self.clone();
        if self.mode == Some(SessionMode::Client) && self.connect.len() > 1 {
            net.connect = answering_first(&self.connect).await;
        }
        zenoh::open(net.config()?)
            .await
            .map_err(|e| RuntimeError::Open(zenoh_message(&e)))
    }

    /// The Zenoh configuration these flags make.
    pub fn config(&self) -> Result<zenoh::Config> {
        for endpoint in self.listen.iter().chain(&self.connect) {
            check_endpoint(endpoint)?;
        }
        let mut config = match &self.zenoh_config {
            Some(path) => zenoh::Config::from_file(path).map_err(|e| {
                RuntimeError::Config(format!(
                    "cannot read Zenoh config {}: {}",
                    path.display(),
                    zenoh_message(&e)
                ))
            })?,
            None => {
                let mut c = zenoh::Config::default();
                set(&mut c, "mode", "\"peer\"")?;
                set(&mut c, "scouting/multicast/enabled", "false")?;
                // A client tries its router once by default. A hundred clients
                // handshaking at once on a loaded host can miss that one try, so
                // a client keeps trying for a while, and a router takes them all.
                set(
                    &mut c,
                    "connect/timeout_ms",
                    "{ router: -1, peer: -1, client: 20000 }",
                )?;
                set(&mut c, "transport/unicast/accept_pending", "1024")?;
                c
            }
        };
        if let Some(mode) = self.mode {
            set(&mut config, "mode", mode.json5())?;
        }
        // A client listens for no one: it talks to its router only.
        let listen = if self.listen.is_empty()
            && self.zenoh_config.is_none()
            && self.mode != Some(SessionMode::Client)
        {
            vec!["tcp/127.0.0.1:0".to_string()]
        } else {
            self.listen.clone()
        };
        if !listen.is_empty() {
            set(&mut config, "listen/endpoints", &json5_string(&listen))?;
        }
        if !self.connect.is_empty() {
            set(
                &mut config,
                "connect/endpoints",
                &json5_string(&self.connect),
            )?;
        }
        let login = match &self.credentials {
            Some(path) => Some(read_credentials(path)?),
            None => self.user.clone().zip(self.password.clone()),
        };
        if let Some((user, password)) = &login {
            set(
                &mut config,
                "transport/auth/usrpwd/user",
                &json5_string(user),
            )?;
            set(
                &mut config,
                "transport/auth/usrpwd/password",
                &json5_string(password),
            )?;
        }
        let tls = [
            ("root_ca_certificate", &self.tls_ca),
            ("listen_certificate", &self.tls_cert),
            ("listen_private_key", &self.tls_key),
            ("connect_certificate", &self.tls_client_cert),
            ("connect_private_key", &self.tls_client_key),
        ];
        for (name, path) in tls {
            if let Some(path) = path {
                if !path.is_file() {
                    return Err(RuntimeError::Config(format!(
                        "cannot read the TLS file {}",
                        path.display()
                    )));
                }
                let value = json5_string(&path.display().to_string());
                set(&mut config, &format!("transport/link/tls/{name}"), &value)?;
            }
        }
        if self.tls_client_cert.is_some() {
            set(&mut config, "transport/link/tls/enable_mtls", "true")?;
        }
        if self.zenoh_config.is_none() {
            set(&mut config, "connect/retry", CONNECT_RETRY)?;
        }
        if self.no_multicast_scouting {
            set(&mut config, "scouting/multicast/enabled", "false")?;
        }
        if let Some(ms) = self.lease_ms {
            set(&mut config, "transport/link/tx/lease", &ms.to_string())?;
            set(&mut config, "transport/link/tx/keep_alive", "4")?;
        }
        Ok(config)
    }
}

/// How often a session tries an endpoint again, unless a Zenoh config file
/// says otherwise: from a tenth of a second, doubling, to a second at most.
/// Zenoh's default (1 s, to 4 s) left a robot whose router died without
/// commands for 1.7 s on a loaded host, when its first try of the other
/// router failed; a tool waiting for a fleet finds it as soon.
const CONNECT_RETRY: &str =
    "{ period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2 }";

/// The `user:password` of a credentials file. A file others may read is
/// refused, as ssh refuses such a key: its password is no longer a secret.
fn read_credentials(path: &std::path::Path) -> Result<(String, String)> {
    use std::os::unix::fs::PermissionsExt;
    let shown = path.display();
    let fail = |why: String| RuntimeError::Config(format!("credentials {shown}: {why}"));
    let meta = std::fs::metadata(path).map_err(|e| fail(e.to_string()))?;
    if meta.permissions().mode() & 0o077 != 0 {
        return Err(fail(format!(
            "others may read it (mode {:o}): chmod 600 {shown}",
            meta.permissions().mode() & 0o777
        )));
    }
    let text = std::fs::read_to_string(path).map_err(|e| fail(e.to_string()))?;
    let line = text.lines().next().unwrap_or("").trim_end();
    match line.split_once(':') {
        Some((user, password)) if !user.is_empty() && !password.is_empty() => {
            Ok((user.to_string(), password.to_string()))
        }
        _ => Err(fail("expected one line `user:password`".to_string())),
    }
}

/// Strings and lists of strings as JSON5 values: they always serialise.
fn json5_string<T: serde::Serialize + ?Sized>(value: &T) -> String {
    serde_json::to_string(value).expect("strings serialise")
}

fn set(config: &mut zenoh::Config, key: &str, json5: &str) -> Result<()> {
    config.insert_json5(key, json5).map_err(|e| {
        RuntimeError::Config(format!(
            "invalid Zenoh setting {key} = {json5}: {}",
            zenoh_message(&e)
        ))
    })
}

/// `endpoints` with those whose TCP port accepts a connection first, each
/// group in its order. A Zenoh client opens on the first endpoint of its list
/// and keeps retrying that one alone (Zenoh's `oneOf` groups are not built
/// yet), so an agent started while its first router is down would wait for it
/// rather than join the second; once open, a client that loses its router
/// tries every endpoint at once. Endpoints other than `tcp/` keep their place.
async fn answering_first(endpoints: &[String]) -> Vec<String> {
    const PROBE: Duration = Duration::from_millis(300);
    let mut probes = tokio::task::JoinSet::new();
    for (i, endpoint) in endpoints.iter().enumerate() {
        let address = endpoint
            .strip_prefix("tcp/")
            .map(|a| a.split('#').next().unwrap_or(a).to_string());
        probes.spawn(async move {
            let up = match address {
                Some(address) => matches!(
                    tokio::time::timeout(PROBE, tokio::net::TcpStream::connect(address)).await,
                    Ok(Ok(_))
                ),
                None => true,
            };
            (i, up)
        });
    }
    let mut up = vec![false; endpoints.len()];
    while let Some(Ok((i, answered))) = probes.join_next().await {
        up[i] = answered;
    }
    let mut ordered: Vec<(bool, &String)> = up.into_iter().zip(endpoints).collect();
    // Stable: the answering ones, then the others, each in the given order.
    ordered.sort_by_key(|(up, _)| !up);
    ordered.into_iter().map(|(_, e)| e.clone()).collect()
}

/// The transports this build has (see the zenoh features in Cargo.toml).
const PROTOCOLS: [&str; 4] = ["tcp", "udp", "tls", "unixsock-stream"];

/// Checks an endpoint's form before Zenoh sees it, so that the error says what
/// to write rather than where in Zenoh's source it was found.
pub fn check_endpoint(endpoint: &str) -> Result<()> {
    let example = "e.g. tcp/127.0.0.1:7447";
    let Some((protocol, address)) = endpoint.split_once('/') else {
        return Err(RuntimeError::Endpoint(format!(
            "`{endpoint}` is not an endpoint: write <protocol>/<address>, {example}"
        )));
    };
    if !PROTOCOLS.contains(&protocol) {
        return Err(RuntimeError::Endpoint(format!(
            "`{endpoint}`: this build speaks {}, not {protocol}",
            PROTOCOLS.join(", ")
        )));
    }
    let address = address.split(['?', '#']).next().unwrap_or_default();
    if protocol != "unixsock-stream" {
        let port = address
            .rsplit_once(':')
            .map(|(host, port)| (host.is_empty(), port));
        match port {
            Some((false, port)) if port.parse::<u16>().is_ok() => {}
            Some((false, port)) => {
                return Err(RuntimeError::Endpoint(format!(
                    "`{endpoint}`: the port `{port}` is not a number from 0 to 65535"
                )));
            }
            _ => {
                return Err(RuntimeError::Endpoint(format!(
                    "`{endpoint}` has no <host>:<port> after {protocol}/, {example}"
                )));
            }
        }
    } else if address.is_empty() {
        return Err(RuntimeError::Endpoint(format!(
            "`{endpoint}` names no socket file"
        )));
    }
    Ok(())
}

/// A Zenoh error as one sentence: the message without the source locations
/// and debug wrappers Zenoh appends, and a port in use said as such.
pub fn zenoh_message(e: &dyn std::fmt::Display) -> String {
    let text = strip_locations(&e.to_string());
    if text.contains("Address already in use") {
        let endpoint = text
            .split_once("bound to ")
            .and_then(|(_, rest)| rest.split(": [").next())
            .unwrap_or("the endpoint");
        return format!(
            "{endpoint} is already in use (another router or agent listens there; pick another port)"
        );
    }
    // A JSON5 syntax error comes as a drawing over several lines: keep the
    // position and the expectation.
    if text.contains('\n') {
        let position = text
            .split_once("--> ")
            .and_then(|(_, rest)| rest.split_whitespace().next())
            .and_then(|lc| lc.split_once(':'));
        let expected = text.lines().find_map(|l| l.trim().strip_prefix("= "));
        return match (position, expected) {
            (Some((line, column)), Some(expected)) => {
                format!("line {line}, column {column}: {expected}")
            }
            _ => text.split_whitespace().collect::<Vec<_>>().join(" "),
        };
    }
    // Json5Err(Message { msg: "...", location: ... }): the quoted message.
    let text = match text.split_once("msg: \"") {
        Some((_, rest)) => rest
            .split("\", location")
            .next()
            .unwrap_or(rest)
            .to_string(),
        None => text,
    };
    text.replace(['[', ']'], "")
        .trim()
        .trim_end_matches('.')
        .to_string()
}

/// `text` without the " at /path/file.rs:NN." Zenoh appends to its messages.
fn strip_locations(text: &str) -> String {
    let mut out = String::new();
    let mut rest = text;
    while let Some(i) = rest.find(" at /") {
        out.push_str(&rest[..i]);
        let tail = &rest[i + 5..];
        let end = tail.find(".rs:").map_or(tail.len(), |j| {
            let digits = &tail[j + 4..];
            j + 4
                + digits
                    .find(|c: char| !c.is_ascii_digit())
                    .unwrap_or(digits.len())
        });
        rest = tail[end..].strip_prefix('.').unwrap_or(&tail[end..]);
    }
    out.push_str(rest);
    out
}

/// Dropped samples, counted by reason and logged at most once per reason per second.
#[derive(Debug, Default)]
pub struct Drops {
    counts: Mutex<BTreeMap<String, u64>>,
    logged: Mutex<HashMap<String, Instant>>,
}

/// Samples dropped for a routine reason ([`DropReason::is_routine`]) by every
/// agent of this process since the last summary, and when that was.
struct Routine {
    since: Option<Instant>,
    counts: BTreeMap<(&'static str, String), u64>,
}

static ROUTINE: Mutex<Routine> = Mutex::new(Routine {
    since: None,
    counts: BTreeMap::new(),
});

impl Routine {
    /// Counts a routine drop at `now`; once a second at most, the line that
    /// says what was dropped since the last, by reason and agent.
    fn add(&mut self, agent: &str, reason: DropReason, now: Instant) -> Option<String> {
        *self
            .counts
            .entry((reason.as_str(), agent.to_string()))
            .or_default() += 1;
        let since = *self.since.get_or_insert(now);
        let window = now.duration_since(since);
        if window < Duration::from_secs(1) {
            return None;
        }
        self.since = Some(now);
        let mut by_reason: BTreeMap<&str, (u64, Vec<String>)> = BTreeMap::new();
        for ((reason, agent), n) in std::mem::take(&mut self.counts) {
            let e = by_reason.entry(reason).or_default();
            e.0 += n;
            e.1.push(format!("{agent} {n}"));
        }
        let parts: Vec<String> = by_reason
            .into_iter()
            .map(|(reason, (n, agents))| format!("{reason} {n} ({})", agents.join(", ")))
            .collect();
        Some(format!(
            "normal in real time, dropped in the last {:.1} s: {}",
            window.as_secs_f64(),
            parts.join("; ")
        ))
    }
}

impl Drops {
    /// Counts a sample refused for `reason`, logging it at most once a second
    /// per reason, or in the process's summary of routine drops.
    pub fn count(&self, agent: &str, reason: DropReason, detail: &dyn std::fmt::Display) {
        let routine_drop = reason.is_routine();
        let reason_label = reason.as_str();
        *self
            .counts
            .lock()
            .expect("not poisoned")
            .entry(reason_label.to_string())
            .or_default() += 1;
        if routine_drop {
            let line = ROUTINE
                .lock()
                .expect("not poisoned")
                .add(agent, reason, Instant::now());
            if let Some(line) = line {
                tracing::info!("{line}");
            }
            return;
        }
        let reason = reason_label;
        let mut logged = self.logged.lock().expect("not poisoned");
        let now = Instant::now();
        if logged
            .get(reason)
            .is_none_or(|t| now.duration_since(*t) >= Duration::from_secs(1))
        {
            logged.insert(reason.to_string(), now);
            tracing::warn!(agent, reason, "dropped a sample: {detail}");
        }
    }

    /// The counts so far, by reason.
    pub fn snapshot(&self) -> BTreeMap<String, u64> {
        self.counts.lock().expect("not poisoned").clone()
    }
}

/// A session of one agent on one fleet.
#[derive(Clone)]
pub struct Bus {
    /// The Zenoh session.
    pub session: Session,
    /// The fleet its keys are under.
    pub fleet: Fleet,
    /// The format it publishes in.
    pub format: Format,
    /// Its refused samples, by reason.
    pub drops: Arc<Drops>,
    /// What its nodes published, by key (relative to the fleet), once each has ended.
    pub sent: Arc<Mutex<BTreeMap<String, u64>>>,
    /// What its nodes did not put because no one read the key then, by key.
    pub unread: Arc<Mutex<BTreeMap<String, u64>>>,
    /// The agent's name, for the log.
    pub agent: String,
    /// The links whose impairment this agent applies to what it receives.
    links: Links,
    /// On the wall clock (realtime), else in simulation time.
    realtime: bool,
    /// Publishers let Zenoh batch (see [`Bus::batched`]).
    batched: bool,
    /// Where its drivers record their hops ([`Bus::traced`]), if anywhere.
    pub(crate) hops: Option<HopTrace>,
}

/// The encoding a sample on `key` carries in `format`: the payload's layout,
/// and the schema of the key's type; [`Format::of_encoding`] reads it back.
pub fn encoding_of(key: &Key, format: Format) -> Encoding {
    let base = match format {
        Format::Bincode => Encoding::APPLICATION_OCTET_STREAM,
        Format::Json => Encoding::APPLICATION_JSON,
    };
    match key.message_name() {
        Some(name) => base.with_schema(codec::schema(name)),
        None => base,
    }
}

impl Bus {
    /// A session configured by `net`, for `agent` on `fleet`, publishing in `format`.
    pub async fn open(
        net: &NetConfig,
        fleet: Fleet,
        format: Format,
        agent: impl Into<String>,
    ) -> Result<Bus> {
        let session = net.open().await?;
        Ok(Bus {
            session,
            fleet,
            format,
            drops: Arc::new(Drops::default()),
            sent: Arc::default(),
            unread: Arc::default(),
            agent: agent.into(),
            links: Links::default(),
            realtime: false,
            batched: false,
            hops: None,
        })
    }

    /// Lets this session's publishers batch: a realtime tick is a burst of
    /// samples (at 100 followers some 400 from the sim, the robots and the
    /// leader), and one frame per sample costs more than the period; in
    /// lockstep each sample is alone on the wire and express is fastest.
    /// Measured at 100 followers, realtime, 3 s of scenario: the sim's tick
    /// loop takes 8.0 s express and 3.0 to 3.4 s batched (see the issue-12 note).
    pub fn batched(mut self, batched: bool) -> Bus {
        self.batched = batched;
        self
    }

    /// Records the hops of this session's drivers into `trace`, if given.
    pub fn traced(mut self, trace: Option<HopTrace>) -> Bus {
        self.hops = trace;
        self
    }

    /// Applies `net` to what this agent's nodes receive in a fleet of
    /// `robots`: on the wall clock if `realtime`, else in simulation time.
    pub fn impaired(mut self, net: &NetRules, robots: usize, realtime: bool) -> Bus {
        self.links = net.links(robots, !realtime);
        self.realtime = realtime;
        self
    }

    /// `node` behind the impairment of what it reads ([`Bus::impaired`]).
    pub fn behind<N: Node>(&self, node: N) -> Impaired<N> {
        Impaired::new(node, &self.links, self.realtime)
    }

    /// A publisher on `key` of samples in `encoding`. `must_arrive` blocks
    /// instead of dropping under congestion (commands and the lockstep chain);
    /// otherwise samples may drop. A batched bus ([`Bus::batched`]) lets
    /// Zenoh put a burst of samples in few frames; otherwise each goes express.
    /// `remote_only` keeps the samples from this session's own subscribers:
    /// the node set that publishes them has delivered them itself.
    pub async fn publisher(
        &self,
        key: &Key,
        encoding: Encoding,
        must_arrive: bool,
        remote_only: bool,
    ) -> Result<Publisher<'static>> {
        let (congestion, priority) = if must_arrive {
            (CongestionControl::Block, Priority::RealTime)
        } else {
            (CongestionControl::Drop, Priority::DataLow)
        };
        let publisher = self
            .session
            .declare_publisher(self.fleet.key(key))
            .encoding(encoding)
            .congestion_control(congestion)
            .priority(priority)
            .express(!self.batched)
            .allowed_destination(if remote_only {
                Locality::Remote
            } else {
                Locality::Any
            })
            .await
            .map_err(RuntimeError::declare(
                "declare a publisher on",
                self.fleet.key(key),
            ))?;
        Ok(publisher)
    }

    /// A [`Tap`] of `capacity` samples on everything under `selectors`, for
    /// collectors (the monitor) that are no node; nodes get theirs from the driver.
    pub async fn tap(&self, selectors: &[Selector], capacity: usize) -> Result<Tap> {
        let mut tap = Tap::new(capacity);
        for selector in selectors {
            tap = tap
                .with_samples(&self.session, &self.fleet.select(selector))
                .await?;
        }
        Ok(tap)
    }

    /// Declares `who` alive under `<fleet>/alive/<role>/<id>` until dropped.
    pub async fn alive(&self, who: &Who) -> Result<zenoh::liveliness::LivelinessToken> {
        let key = self.fleet.key(&Key::Alive(who.clone()));
        self.session
            .liveliness()
            .declare_token(key.clone())
            .await
            .map_err(RuntimeError::declare("declare", key))
    }

    /// The sample as the type its key carries, or `None` after counting why
    /// not: the one decoding path of the agents, the driver and the collectors.
    pub fn decode(&self, sample: &Sample) -> Option<(Key, Payload)> {
        let payload = sample.payload().to_bytes();
        self.decode_parts(
            sample.key_expr().as_str(),
            &sample.encoding().to_string(),
            &payload,
        )
    }

    /// The input a node is handed for `sample`: decoded, and as late as its
    /// attachment says (lockstep); `None` after counting why not.
    pub fn input(&self, sample: &Sample) -> Option<Input> {
        let (key, payload) = self.decode(sample)?;
        let late = match sample.attachment() {
            None => Late::OnTime,
            Some(bytes) => match Late::from_attachment(&bytes.to_bytes()) {
                Some(late) => late,
                None => {
                    let detail = format!("{}: an attachment that says no lateness", key.relative());
                    self.drop(DropReason::Malformed, &detail);
                    return None;
                }
            },
        };
        Some(Input::Sample { key, payload, late })
    }

    /// [`Bus::decode`] of a sample a [`Tap`] heard.
    pub fn decode_heard(&self, heard: &Heard) -> Option<(Key, Payload)> {
        self.decode_parts(&heard.key, &heard.encoding, &heard.payload)
    }

    fn decode_parts(&self, key_expr: &str, enc: &str, bytes: &[u8]) -> Option<(Key, Payload)> {
        let Some(key) = self.fleet.parse(key_expr) else {
            self.drop(DropReason::KeyMismatch, &format!("no such key: {key_expr}"));
            return None;
        };
        let schema = key.message_name().map(codec::schema)?;
        if enc.contains("formation/") && !enc.ends_with(schema.as_str()) {
            let detail = format!("{key_expr} carries {enc}, expected {schema}");
            self.drop(DropReason::Schema, &detail);
            return None;
        }
        match Payload::decode(&key, bytes, Format::of_encoding(enc))? {
            Ok(payload) => Some((key, payload)),
            Err(e) => {
                self.drop(DropReason::from(&e), &format!("{key_expr}: {e}"));
                None
            }
        }
    }

    /// Counts a refused sample.
    pub fn drop(&self, reason: DropReason, detail: &dyn std::fmt::Display) {
        self.drops.count(&self.agent, reason, detail);
    }

    /// Closes the session.
    pub async fn close(self) -> Result<()> {
        self.session
            .close()
            .await
            .map_err(|e| RuntimeError::Close(e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    #[tokio::test]
    async fn a_client_of_several_routers_starts_on_one_that_answers() {
        let open = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let up = format!("tcp/{}", open.local_addr().unwrap());
        // A port just freed: nobody listens there.
        let closed = {
            let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
            format!("tcp/{}", l.local_addr().unwrap())
        };
        let other = "udp/127.0.0.1:9".to_string();
        let ordered = answering_first(&[closed.clone(), other.clone(), up.clone()]).await;
        assert_eq!(ordered, [other, up, closed]);
    }

    #[test]
    fn routine_drops_make_one_line_a_second_for_every_agent() {
        let mut r = Routine {
            since: None,
            counts: BTreeMap::new(),
        };
        let t0 = Instant::now();
        let at = |ms: u64| t0 + Duration::from_millis(ms);
        assert_eq!(r.add("robot 1", DropReason::Superseded, at(0)), None);
        assert_eq!(r.add("robot 2", DropReason::Superseded, at(400)), None);
        assert_eq!(r.add("robot 1", DropReason::Stale, at(900)), None);
        let line = r.add("robot 1", DropReason::Superseded, at(1000)).unwrap();
        assert_eq!(
            line,
            "normal in real time, dropped in the last 1.0 s: stale 1 (robot 1 1); \
             superseded 3 (robot 1 2, robot 2 1)"
        );
        // The next window starts empty.
        assert_eq!(r.add("robot 2", DropReason::Stale, at(1500)), None);
        let line = r.add("robot 2", DropReason::Stale, at(2100)).unwrap();
        assert!(line.ends_with("1.1 s: stale 2 (robot 2 2)"), "{line}");
        assert!(!DropReason::Malformed.is_routine());
    }

    #[test]
    fn a_credentials_file_is_read_only_when_private_and_well_formed() {
        let dir =
            std::env::temp_dir().join(format!("formation-credentials-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = |name: &str, text: &str, mode: u32| {
            let path = dir.join(name);
            std::fs::write(&path, text).unwrap();
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(mode)).unwrap();
            path
        };
        let good = file("good.txt", "robot1:s3cret:with-colon\n", 0o600);
        assert_eq!(
            read_credentials(&good).unwrap(),
            ("robot1".to_string(), "s3cret:with-colon".to_string())
        );
        let open = file("open.txt", "robot1:s3cret\n", 0o644);
        let err = read_credentials(&open).unwrap_err().to_string();
        assert!(err.contains("others may read it (mode 644)"), "{err}");
        let bad = file("bad.txt", "no colon here\n", 0o600);
        assert!(
            read_credentials(&bad)
                .unwrap_err()
                .to_string()
                .contains("user:password")
        );
        let missing = read_credentials(&dir.join("none.txt"))
            .unwrap_err()
            .to_string();
        assert!(missing.contains("none.txt"), "{missing}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
