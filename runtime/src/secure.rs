//! Least privilege for a fleet of any size: who may do what on the router,
//! derived from the very nodes each agent runs, never written by hand; the
//! router's users and ACL and a password per agent (`formation secure init`),
//! and with [`Tls`] a certificate authority and certificates for mutual TLS.

use std::collections::{BTreeMap, BTreeSet};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Duration;

use formation_leader::{node::LeaderNode, pairs::ControllerKind};
use formation_robot::node::RobotNode;
use formation_sim::plan::{leader_node_config, robot_node_config};
use formation_sim::{node::SimNode, node::SimNodeConfig, scenario::Scenario};
use formation_wire::keys::{Fleet, Key, Role, Selector, Who};
use formation_wire::msg::RobotId;
use formation_wire::protocol::Node;
use rand::TryRngCore;
use rand::distr::{Alphanumeric, Distribution};
use rand::rngs::OsRng;
use serde_json::json;
use thiserror::Error;

use crate::bus::NetConfig;
use crate::fleet::agent::{AgentConfig, RobotIds};
use crate::monitor::Monitor;

/// Why a security configuration could not be made.
#[derive(Debug, Error)]
pub enum SecureError {
    /// A line of a host file is not one this command understands.
    #[error("{file}:{line}: {why}")]
    HostLine {
        /// The host file.
        file: String,
        /// Its line number (from 1).
        line: usize,
        /// What is wrong with it.
        why: String,
    },
    /// The agents do not make the scenario's fleet.
    #[error("{0}")]
    Layout(String),
    /// The output would replace credentials already there.
    #[error(
        "{0} already holds credentials: agents deployed with them would be locked out; \
         pass --force to replace them"
    )]
    Exists(PathBuf),
    /// A file could not be written or read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the system said.
        source: std::io::Error,
    },
    /// A certificate could not be made.
    #[error("making the certificate of {who}: {why}")]
    Certificate {
        /// Whose.
        who: String,
        /// What rcgen said.
        why: String,
    },
}

/// A result with a [`SecureError`].
pub type Result<T, E = SecureError> = std::result::Result<T, E>;

/// Who logs in to the router: an agent of the fleet (`formation agent <role>
/// --id <ids>`), or a read-only tool: the recorder (reads everything,
/// declares `alive/recorder/0`), the viewer (reads everything, declares nothing).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Member {
    /// Its role.
    pub role: Role,
    /// Its robots (`0` for the other roles).
    pub ids: RobotIds,
}

impl Member {
    /// `role`, with robot 0 only.
    pub fn of(role: Role) -> Member {
        Member {
            role,
            ids: RobotIds::one(0),
        }
    }

    /// The user name it logs in with: the agent's name in logs and reports
    /// (`sim`, `leader`, `robot1`, `robots1-50`, `host0-2`, `monitor`), or the tool's.
    pub fn user(&self) -> String {
        AgentConfig::named(&self.role, &self.ids)
    }
}

/// The members of a fleet of `s` with one agent per robot (as `formation
/// run --processes` starts it), its monitor, a recorder and a viewer.
pub fn members_of_scenario(s: &Scenario) -> Vec<Member> {
    [Role::Sim, Role::Leader, Role::Monitor]
        .map(Member::of)
        .into_iter()
        .chain((0..=s.followers() as RobotId).map(|id| Member {
            role: Role::Robot,
            ids: RobotIds::one(id),
        }))
        .chain([Role::Recorder, Role::Watcher].map(Member::of))
        .collect()
}

/// The members named by a host file (the format of `deploy/fleet.conf`:
/// `host address formation-arguments...`, `$ARGS` and `$ROUTER` standing for
/// what every agent shares). `command` reads one line's command as the CLI
/// would: its member, none for a line that names none (a router), or why not.
pub fn members_of_hosts(
    file: &Path,
    text: &str,
    command: impl Fn(&[&str]) -> std::result::Result<Option<Member>, String>,
) -> Result<Vec<Member>> {
    let mut members = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let bad = |why: String| SecureError::HostLine {
            file: file.display().to_string(),
            line: n + 1,
            why,
        };
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let words: Vec<&str> = line
            .split_whitespace()
            .skip(2)
            .filter(|w| !w.starts_with('$'))
            .collect();
        let Some(&first) = words.first() else {
            return Err(bad("expected `host address command...`".to_string()));
        };
        // Only the command and its own flags say who it is: a tool's other
        // flags do not matter here.
        let words = match first {
            "record" | "watch" | "router" => &words[..1],
            _ => &words[..],
        };
        let member = match command(words) {
            Ok(Some(member)) => member,
            Ok(None) => continue,
            Err(why) => return Err(bad(why)),
        };
        if members.contains(&member) {
            return Err(bad(format!("{} is named twice", member.user())));
        }
        members.push(member);
    }
    Ok(members)
}

/// What one member may do, as key expressions of the fleet.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Grant {
    /// Its user name.
    pub user: String,
    /// Keys it may publish on.
    pub publishes: BTreeSet<String>,
    /// Key expressions it may subscribe to and be sent samples of.
    pub reads: BTreeSet<String>,
    /// Liveliness tokens it may declare.
    pub tokens: BTreeSet<String>,
    /// The others' subscriptions that match what it publishes: Zenoh tells a
    /// publisher of them (write-side filtering), or it sends nothing.
    pub readers: BTreeSet<String>,
    keys: Vec<Key>,
    selectors: Vec<Selector>,
}

impl Grant {
    fn of_node(&mut self, fleet: &Fleet, node: &dyn Node, who: Who) {
        for p in node.publications() {
            self.publishes.insert(fleet.key(&p.key));
            self.keys.push(p.key);
        }
        for s in node.subscriptions() {
            self.read(fleet, s.selector);
        }
        self.tokens.insert(fleet.key(&Key::Alive(who)));
    }

    fn read(&mut self, fleet: &Fleet, selector: Selector) {
        self.reads.insert(fleet.select(&selector));
        self.selectors.push(selector);
    }
}

/// What each member may do in a fleet of `s` named `fleet`: what its nodes
/// publish, read and declare, and nothing more. Checks that the agents make
/// the fleet: every robot hosted once, the sim and the leader once each.
pub fn grants(s: &Scenario, fleet: &Fleet, members: &[Member]) -> Result<Vec<Grant>> {
    let robots = s.followers() + 1;
    let never = Duration::from_secs(1);
    let sim = || {
        SimNode::new(SimNodeConfig {
            scenario: s.clone(),
            seed: 0,
            realtime: false,
            deadline: never,
            gone_after_misses: 0,
            startup: never,
            awaited: Vec::new(),
        })
    };
    let mut hosted: BTreeMap<RobotId, String> = BTreeMap::new();
    let (mut sims, mut leaders) = (0, 0);
    let mut out = Vec::new();
    for m in members {
        let mut g = Grant {
            user: m.user(),
            ..Grant::default()
        };
        let (role, ids) = (&m.role, m.ids.ids());
        if matches!(role, Role::Recorder | Role::Watcher) {
            g.read(fleet, Selector::All);
            if *role == Role::Recorder {
                g.tokens
                    .insert(fleet.key(&Key::Alive(Who::new(Role::Recorder, 0))));
            }
            out.push(g);
            continue;
        }
        if role.has_sim() {
            sims += 1;
            let node = sim();
            g.of_node(fleet, &node, node.who());
        }
        if matches!(role, Role::Leader | Role::Host) {
            leaders += 1;
            for parent in s.tree().parents() {
                let node =
                    LeaderNode::new(leader_node_config(s, parent, ControllerKind::Switching));
                let who = node.who();
                g.of_node(fleet, &node, who);
                // The same user may run the leader's hot standby.
                g.tokens
                    .insert(fleet.key(&Key::Alive(Who::new(Role::Standby, u32::from(parent)))));
            }
        }
        if matches!(role, Role::Robot | Role::Host) {
            for &id in ids {
                if id as usize >= robots {
                    return Err(SecureError::Layout(format!(
                        "{} names robot {id}, but the scenario has robots 0 to {}",
                        g.user,
                        robots - 1
                    )));
                }
                if let Some(other) = hosted.insert(id, g.user.clone()) {
                    return Err(SecureError::Layout(format!(
                        "robot {id} is in both {other} and {}",
                        g.user
                    )));
                }
                let node = RobotNode::new(robot_node_config(s, id));
                g.of_node(fleet, &node, Who::robot(id));
            }
        }
        if *role == Role::Monitor {
            for selector in Monitor::READS {
                g.read(fleet, selector);
            }
            g.tokens
                .insert(fleet.key(&Key::Alive(Who::new(Role::Monitor, 0))));
        }
        out.push(g);
    }
    let missing: Vec<String> = (0..robots as RobotId)
        .filter(|id| !hosted.contains_key(id))
        .map(|id| id.to_string())
        .collect();
    if !missing.is_empty() {
        return Err(SecureError::Layout(format!(
            "no agent runs robot {}",
            missing.join(", ")
        )));
    }
    if sims != 1 || leaders != 1 {
        return Err(SecureError::Layout(format!(
            "a fleet has one sim and one leader agent (or one host agent with both); \
             these members have {sims} and {leaders}"
        )));
    }
    let readers: Vec<BTreeSet<String>> = out
        .iter()
        .map(|g| {
            out.iter()
                .flat_map(|h| &h.selectors)
                .filter(|sel| g.keys.iter().any(|k| sel.matches(k)))
                .map(|sel| fleet.select(sel))
                .collect()
        })
        .collect();
    for (g, readers) in out.iter_mut().zip(readers) {
        g.readers = readers;
    }
    Ok(out)
}

/// Mutual TLS: the names the router's certificate is valid for.
#[derive(Clone, Debug)]
pub struct Tls {
    /// DNS names or IP addresses of the router, as agents connect to it.
    pub router_names: Vec<String>,
}

/// What `formation secure init` writes.
pub struct Init<'a> {
    /// The fleet's prefix.
    pub fleet: &'a Fleet,
    /// What each member may do.
    pub grants: &'a [Grant],
    /// Where the router listens.
    pub listen: &'a [String],
    /// Mutual TLS, or user/password alone.
    pub tls: Option<Tls>,
    /// Replace credentials already in the directory.
    pub force: bool,
}

/// The router's configuration file in the output directory.
pub const ROUTER_CONFIG: &str = "router.json5";
/// The router's user/password dictionary (`user:password` lines).
pub const DICTIONARY: &str = "credentials.txt";
/// The directory of the agents' own credentials (`<user>.txt`, and with TLS
/// `<user>.pem` and `<user>.key`).
pub const AGENTS: &str = "agents";

/// Logs `net` in as `user` with the credentials `formation secure init`
/// wrote in `dir`: its password, and with `tls` the fleet's CA and the
/// user's own certificate (mutual TLS).
pub fn login(net: &mut NetConfig, dir: &Path, user: &str, tls: bool) {
    let own = |ext: &str| Some(dir.join(AGENTS).join(format!("{user}.{ext}")));
    net.credentials = own("txt");
    if tls {
        net.tls_ca = Some(dir.join("ca.pem"));
        net.tls_client_cert = own("pem");
        net.tls_client_key = own("key");
    }
}

impl Init<'_> {
    /// The router's configuration: authentication, the ACL (default deny,
    /// then each member's grant), and with TLS the certificates.
    pub fn router_config(&self) -> String {
        let fleet = self.fleet;
        let mut rules = vec![
            // Everyone watches presence; tokens are declared under the grants.
            json!({
                "id": "presence-watch",
                "messages": ["declare_liveliness_subscriber", "liveliness_query"],
                "flows": ["ingress"],
                "permission": "allow",
                "key_exprs": [fleet.all()],
            }),
            json!({
                "id": "presence-deliver",
                "messages": ["liveliness_token", "reply"],
                "flows": ["egress"],
                "permission": "allow",
                "key_exprs": [fleet.select(&Selector::Alive)],
            }),
        ];
        let mut subjects = Vec::new();
        let mut policies = vec![json!({
            "rules": ["presence-watch", "presence-deliver"],
            "subjects": self.grants.iter().map(|g| g.user.clone()).collect::<Vec<_>>(),
        })];
        for g in self.grants {
            let u = &g.user;
            let mut names = Vec::new();
            let mut rule = |what: &str, messages: &[&str], flow: &str, keys: &BTreeSet<String>| {
                if keys.is_empty() {
                    return;
                }
                let id = format!("{u}-{what}");
                rules.push(json!({
                    "id": id,
                    "messages": messages,
                    "flows": [flow],
                    "permission": "allow",
                    "key_exprs": keys,
                }));
                names.push(id);
            };
            rule("publishes", &["put"], "ingress", &g.publishes);
            // A publisher learns who reads its keys (Zenoh's write-side filtering).
            rule(
                "learns-readers",
                &["declare_subscriber"],
                "egress",
                &g.readers,
            );
            rule("declares", &["liveliness_token"], "ingress", &g.tokens);
            rule("subscribes", &["declare_subscriber"], "ingress", &g.reads);
            rule("receives", &["put"], "egress", &g.reads);
            let mut subject = json!({ "id": u, "usernames": [u] });
            if self.tls.is_some() {
                subject["cert_common_names"] = json!([u]);
            }
            subjects.push(subject);
            if !names.is_empty() {
                policies.push(json!({ "rules": names, "subjects": [u] }));
            }
        }
        let mut config = json!({
            "mode": "router",
            "listen": { "endpoints": self.listen },
            "scouting": { "multicast": { "enabled": false } },
            "transport": {
                "auth": { "usrpwd": { "dictionary_file": DICTIONARY } },
            },
            "access_control": {
                "enabled": true,
                "default_permission": "deny",
                "rules": rules,
                "subjects": subjects,
                "policies": policies,
            },
        });
        if self.tls.is_some() {
            config["transport"]["link"] = json!({
                "tls": {
                    "root_ca_certificate": "ca.pem",
                    "listen_certificate": "router.pem",
                    "listen_private_key": "router.key",
                    "enable_mtls": true,
                },
            });
        }
        let users: Vec<&str> = self.grants.iter().map(|g| g.user.as_str()).collect();
        format!(
            "// Generated by `formation secure init`: do not edit, run it again.\n\
             // Fleet {fleet}; users {users}.\n\
             // Each user may publish only its own keys, declare only its own\n\
             // liveliness tokens and subscribe only to what its nodes read.\n\
             // Passwords are in {DICTIONARY} (the router's) and {AGENTS}/<user>.txt.\n{json}\n",
            fleet = fleet.name(),
            users = users.join(", "),
            json = render(&config, 0),
        )
    }

    /// Writes the router's configuration, the dictionary, each agent's
    /// credentials (mode 0600, never printed) and with TLS the certificates,
    /// into `dir`. Returns the files written.
    pub fn write(&self, dir: &Path) -> Result<Vec<PathBuf>> {
        let dictionary = dir.join(DICTIONARY);
        if dictionary.exists() && !self.force {
            return Err(SecureError::Exists(dir.to_path_buf()));
        }
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |source| SecureError::Io { path, source }
        };
        let agents = dir.join(AGENTS);
        std::fs::create_dir_all(&agents).map_err(io(&agents))?;
        let mut written = Vec::new();
        let config = dir.join(ROUTER_CONFIG);
        std::fs::write(&config, self.router_config()).map_err(io(&config))?;
        written.push(config);
        let mut rng = OsRng.unwrap_err();
        let mut lines = String::new();
        for g in self.grants {
            let password: String = Alphanumeric
                .sample_iter(&mut rng)
                .take(24)
                .map(char::from)
                .collect();
            let line = format!("{}:{password}\n", g.user);
            lines.push_str(&line);
            let own = agents.join(format!("{}.txt", g.user));
            write_private(&own, line.as_bytes())?;
            written.push(own);
        }
        write_private(&dictionary, lines.as_bytes())?;
        written.push(dictionary);
        if let Some(tls) = &self.tls {
            written.extend(certificates(dir, tls, self.grants)?);
        }
        Ok(written)
    }
}

/// JSON laid out for reading: objects and lists indented down to the ACL's
/// entries, each entry on one line (a 100-robot fleet's ACL stays scrollable).
fn render(value: &serde_json::Value, depth: usize) -> String {
    use serde_json::Value;
    let compact = || serde_json::to_string(value).expect("JSON values serialise");
    let pad = "  ".repeat(depth + 1);
    let close = "  ".repeat(depth);
    match value {
        Value::Object(map) if depth < 3 && !map.is_empty() => {
            let fields: Vec<String> = map
                .iter()
                .map(|(k, v)| format!("{pad}{}: {}", Value::from(k.as_str()), render(v, depth + 1)))
                .collect();
            format!("{{\n{}\n{close}}}", fields.join(",\n"))
        }
        Value::Array(items) if depth < 3 && !items.is_empty() => {
            let items: Vec<String> = items
                .iter()
                .map(|v| format!("{pad}{}", render(v, 3)))
                .collect();
            format!("[\n{}\n{close}]", items.join(",\n"))
        }
        _ => compact(),
    }
}

/// Writes a file only its owner may read.
fn write_private(path: &Path, bytes: &[u8]) -> Result<()> {
    use std::os::unix::fs::OpenOptionsExt;
    let io = |source| SecureError::Io {
        path: path.to_path_buf(),
        source,
    };
    // Replacing a file keeps its mode: remove it first, so that it is 0600.
    match std::fs::remove_file(path) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => return Err(io(e)),
    }
    std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)
        .and_then(|mut f| f.write_all(bytes))
        .map_err(io)
}

/// A CA, the router's certificate for `tls.router_names`, and a client
/// certificate per member whose common name is its user.
fn certificates(dir: &Path, tls: &Tls, grants: &[Grant]) -> Result<Vec<PathBuf>> {
    use rcgen::{BasicConstraints, CertificateParams, DnType, IsCa, Issuer, KeyPair};
    let fail = |who: &str| {
        let who = who.to_string();
        move |e: rcgen::Error| SecureError::Certificate {
            who,
            why: e.to_string(),
        }
    };
    let mut ca = CertificateParams::new(Vec::<String>::new()).map_err(fail("the CA"))?;
    ca.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca.distinguished_name
        .push(DnType::CommonName, "formation fleet CA");
    let ca_key = KeyPair::generate().map_err(fail("the CA"))?;
    let ca_cert = ca.self_signed(&ca_key).map_err(fail("the CA"))?;
    let mut written = Vec::new();
    let mut put = |name: &str, text: String, private: bool| -> Result<()> {
        let path = dir.join(name);
        if private {
            write_private(&path, text.as_bytes())?;
        } else {
            std::fs::write(&path, text).map_err(|source| SecureError::Io {
                path: path.clone(),
                source,
            })?;
        }
        written.push(path);
        Ok(())
    };
    put("ca.pem", ca_cert.pem(), false)?;
    put("ca.key", ca_key.serialize_pem(), true)?;
    let issuer = Issuer::new(ca, ca_key);
    let leaf = |who: &str, names: Vec<String>| -> Result<(String, String)> {
        let mut params = CertificateParams::new(names).map_err(fail(who))?;
        params.distinguished_name.push(DnType::CommonName, who);
        let key = KeyPair::generate().map_err(fail(who))?;
        let cert = params.signed_by(&key, &issuer).map_err(fail(who))?;
        Ok((cert.pem(), key.serialize_pem()))
    };
    let (cert, key) = leaf("router", tls.router_names.clone())?;
    put("router.pem", cert, false)?;
    put("router.key", key, true)?;
    for g in grants {
        let (cert, key) = leaf(&g.user, Vec::new())?;
        put(&format!("{AGENTS}/{}.pem", g.user), cert, false)?;
        put(&format!("{AGENTS}/{}.key", g.user), key, true)?;
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper_grants() -> Vec<Grant> {
        let s = Scenario::paper();
        grants(&s, &Fleet::default(), &members_of_scenario(&s)).unwrap()
    }

    fn grant<'a>(grants: &'a [Grant], user: &str) -> &'a Grant {
        grants.iter().find(|g| g.user == user).unwrap()
    }

    fn set(keys: &[&str]) -> BTreeSet<String> {
        keys.iter()
            .map(|k| format!("formation/default/{k}"))
            .collect()
    }

    #[test]
    fn each_role_gets_what_its_nodes_use_and_no_more() {
        let g = paper_grants();
        let robot1 = grant(&g, "robot1");
        assert_eq!(robot1.publishes, set(&["robot/1/view", "robot/1/wheels"]));
        assert_eq!(
            robot1.reads,
            set(&["robot/1/camera", "robot/1/cmd", "sim/clock"])
        );
        assert_eq!(robot1.tokens, set(&["alive/robot/1"]));
        let leader = grant(&g, "leader");
        assert!(!leader.reads.iter().any(|k| k.ends_with("sim/truth")));
        assert_eq!(
            leader.publishes,
            set(&[
                "robot/0/cmd",
                "robot/1/cmd",
                "robot/2/cmd",
                "leader/estimate"
            ])
        );
        let sim = grant(&g, "sim");
        assert!(sim.publishes.contains("formation/default/sim/truth"));
        assert_eq!(sim.reads, set(&["robot/*/wheels"]));
        for tool in ["monitor", "recorder", "watcher"] {
            assert!(grant(&g, tool).publishes.is_empty(), "{tool} publishes");
        }
        assert!(grant(&g, "watcher").tokens.is_empty());
    }

    #[test]
    fn a_layout_that_misses_or_repeats_a_robot_is_refused() {
        let s = Scenario::paper();
        let robot = |ids: &str| Member {
            role: Role::Robot,
            ids: RobotIds::parse(ids).unwrap(),
        };
        let base = [Member::of(Role::Sim), Member::of(Role::Leader)];
        let with = |robots: &[&str]| {
            let mut m = base.to_vec();
            m.extend(robots.iter().map(|r| robot(r)));
            grants(&s, &Fleet::default(), &m)
                .map(|_| ())
                .map_err(|e| e.to_string())
        };
        assert_eq!(with(&["0-2"]), Ok(()));
        assert_eq!(with(&["0-1"]), Err("no agent runs robot 2".to_string()));
        assert_eq!(
            with(&["0-1", "1-2"]),
            Err("robot 1 is in both robots0-1 and robots1-2".to_string())
        );
        assert!(with(&["0-3"]).unwrap_err().contains("robot 3"));
    }
}
