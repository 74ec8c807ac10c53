//! How rmw_zenoh names ROS 2 things on Zenoh (its docs/design.md and
//! liveliness_utils.cpp): a topic's data key, the liveliness tokens that put
//! a node and its publishers and subscriptions in the ROS graph (what
//! `ros2 node list` and `ros2 topic list` read), and the attachment without
//! which an rmw_zenoh subscriber drops a sample.

use super::Ros2Error;
use super::msg::RosMessage;

/// Where rmw_zenoh's liveliness tokens live.
pub const ADMIN_SPACE: &str = "@ros2_lv";

/// `package/msg/Type` as rmw_zenoh's keys spell it: `package::msg::dds_::Type_`.
pub fn dds_type(ros_type: &str) -> String {
    match ros_type.rsplit_once('/') {
        Some((path, name)) => format!("{}::dds_::{name}_", path.replace('/', "::")),
        None => ros_type.to_string(),
    }
}

/// `package::msg::dds_::Type_` back to `package/msg/Type`.
pub fn ros_type(dds_type: &str) -> Option<String> {
    let (path, name) = dds_type.rsplit_once("::dds_::")?;
    Some(format!(
        "{}/{}",
        path.replace("::", "/"),
        name.strip_suffix('_')?
    ))
}

/// A name part of a token: every `/` becomes `%`, and an empty part is `%`.
pub fn mangle(name: &str) -> String {
    if name.is_empty() {
        "%".to_string()
    } else {
        name.replace('/', "%")
    }
}

/// A fully qualified ROS 2 name: `name` as it is if it starts with `/`,
/// else under `namespace` (`""` or `/` is the root). Tokens of letters,
/// digits and `_`, none starting with a digit, as rcl checks them.
pub fn qualify(namespace: &str, name: &str) -> Result<String, Ros2Error> {
    let full = if name.starts_with('/') {
        name.to_string()
    } else {
        let ns = namespace.trim_end_matches('/');
        if !ns.is_empty() && !ns.starts_with('/') {
            format!("/{ns}/{name}")
        } else {
            format!("{ns}/{name}")
        }
    };
    let bad = |why| {
        Err(Ros2Error::Name {
            name: full.clone(),
            why,
        })
    };
    if full.len() < 2 || full.ends_with('/') {
        return bad("it must name something after a /");
    }
    for token in full[1..].split('/') {
        if token.is_empty() {
            return bad("it has an empty part (//)");
        }
        if token.starts_with(|c: char| c.is_ascii_digit()) {
            return bad("a part starts with a digit");
        }
        if !token.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
            return bad("only letters, digits, _ and / may appear");
        }
    }
    Ok(full)
}

/// A namespace as a node declares it: `/` for the root, else `/a/b`.
pub fn namespace(ns: &str) -> Result<String, Ros2Error> {
    let ns = ns.trim_end_matches('/');
    if ns.is_empty() {
        return Ok("/".to_string());
    }
    let probe = qualify(ns, "x")?;
    Ok(probe[..probe.len() - 2].to_string())
}

/// The data key of topic `topic` (fully qualified) of type `M` in `domain`:
/// `<domain>/<topic without its leading />/<dds type>/<type hash>`.
pub fn topic_key<M: RosMessage>(domain: u32, topic: &str) -> String {
    format!(
        "{domain}/{}/{}/{}",
        topic.trim_start_matches('/'),
        dds_type(M::TYPE),
        M::HASH
    )
}

/// The selector of every type's data on `topic`, for a subscriber that takes
/// several (e.g. `Twist` and `TwistStamped` on `cmd_vel`).
pub fn topic_selector(domain: u32, topic: &str) -> String {
    format!("{domain}/{}/*/*", topic.trim_start_matches('/'))
}

/// The type (`package/msg/Type`) a data key carries: its last but one chunk.
pub fn key_type(key: &str) -> Option<String> {
    let mut chunks = key.rsplit('/');
    let _hash = chunks.next()?;
    ros_type(chunks.next()?)
}

/// A node of the ROS graph: what its tokens say of it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RosNode {
    /// `ROS_DOMAIN_ID`.
    pub domain: u32,
    /// The Zenoh session's id as Zenoh prints it (lower-case hex).
    pub zid: String,
    /// The node's id within its session.
    pub id: u32,
    /// Its namespace: `/` or `/a/b` ([`namespace`]).
    pub namespace: String,
    /// Its name.
    pub name: String,
}

/// Whether an endpoint publishes or subscribes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EntityKind {
    /// `MP`.
    Publisher,
    /// `MS`.
    Subscription,
}

impl EntityKind {
    fn as_str(self) -> &'static str {
        match self {
            EntityKind::Publisher => "MP",
            EntityKind::Subscription => "MS",
        }
    }
}

/// The QoS of an endpoint, as much of it as the fleet sets: reliable or
/// best effort, volatile, keep-last of `depth`; liveliness automatic, no
/// deadline or lifespan.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Qos {
    /// Reliable (rmw_zenoh's default) or best effort.
    pub reliable: bool,
    /// History depth.
    pub depth: u32,
}

impl Qos {
    /// rclcpp's default: reliable, volatile, keep last 10.
    pub const DEFAULT: Qos = Qos {
        reliable: true,
        depth: 10,
    };

    /// The token's QoS part, `<rel>:<dur>:<hist>,<depth>:<deadline>:<lifespan>:<liveliness>`,
    /// each value left empty where it is rmw_zenoh's default (reliable,
    /// volatile, keep last, depth 42, infinite durations, automatic).
    pub fn encode(&self) -> String {
        let reliability = if self.reliable { "" } else { "2" };
        let depth = if self.depth == 42 {
            String::new()
        } else {
            self.depth.to_string()
        };
        format!("{reliability}::,{depth}:,:,:,,")
    }
}

impl RosNode {
    /// The node's own token: `@ros2_lv/<domain>/<zid>/<id>/<id>/NN/%/<ns>/<name>`
    /// (no enclave).
    pub fn token(&self) -> String {
        format!(
            "{ADMIN_SPACE}/{}/{}/{}/{}/NN/%/{}/{}",
            self.domain,
            self.zid,
            self.id,
            self.id,
            self.mangled_namespace(),
            mangle(&self.name)
        )
    }

    /// The token of endpoint `entity` of this node on `topic` (fully
    /// qualified) of type `ros_type` with hash `hash`.
    pub fn endpoint_token(
        &self,
        entity: u32,
        kind: EntityKind,
        topic: &str,
        ros_type: &str,
        hash: &str,
        qos: Qos,
    ) -> String {
        format!(
            "{ADMIN_SPACE}/{}/{}/{}/{entity}/{}/%/{}/{}/{}/{}/{hash}/{}",
            self.domain,
            self.zid,
            self.id,
            kind.as_str(),
            self.mangled_namespace(),
            mangle(&self.name),
            mangle(topic),
            dds_type(ros_type),
            qos.encode()
        )
    }

    /// [`RosNode::endpoint_token`] of a message type.
    pub fn token_of<M: RosMessage>(
        &self,
        entity: u32,
        kind: EntityKind,
        topic: &str,
        qos: Qos,
    ) -> String {
        self.endpoint_token(entity, kind, topic, M::TYPE, M::HASH, qos)
    }

    fn mangled_namespace(&self) -> String {
        if self.namespace == "/" {
            "%".to_string()
        } else {
            mangle(&self.namespace)
        }
    }
}

/// What an rmw_zenoh token says, as `ros2 node list` and `ros2 topic list`
/// read it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Token {
    /// `ROS_DOMAIN_ID`.
    pub domain: u32,
    /// `NN`, `MP`, `MS`, `SS` or `SC`.
    pub kind: String,
    /// The node's namespace (`/` for the root).
    pub namespace: String,
    /// The node's name.
    pub node: String,
    /// An endpoint's topic, type (`package/msg/Type`) and hash.
    pub topic: Option<(String, String, String)>,
}

impl Token {
    /// The token of key `key`, or `None` if it is not one.
    pub fn parse(key: &str) -> Option<Token> {
        let parts: Vec<&str> = key.split('/').collect();
        if parts.len() < 9 || parts[0] != ADMIN_SPACE {
            return None;
        }
        let unmangle = |s: &str| {
            if s == "%" {
                String::new()
            } else {
                s.replace('%', "/")
            }
        };
        let namespace = match unmangle(parts[7]) {
            ns if ns.is_empty() => "/".to_string(),
            ns => ns,
        };
        let topic = match parts[5] {
            "NN" => None,
            _ if parts.len() >= 13 => Some((
                unmangle(parts[9]),
                ros_type(parts[10])?,
                parts[11].to_string(),
            )),
            _ => return None,
        };
        Some(Token {
            domain: parts[1].parse().ok()?,
            kind: parts[5].to_string(),
            namespace,
            node: unmangle(parts[8]),
            topic,
        })
    }
}

/// A publisher's id in the ROS graph: its session's id with its entity id
/// folded into the first bytes, so every endpoint of every session differs.
pub fn gid(zid: [u8; 16], entity: u32) -> [u8; 16] {
    let mut g = zid;
    for (b, e) in g.iter_mut().zip(entity.to_le_bytes()) {
        *b ^= e;
    }
    g
}

/// What every rmw_zenoh sample carries beside its payload.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Attachment {
    /// The publisher's count of samples, from 1.
    pub sequence_number: i64,
    /// When it was published (ns since the Unix epoch).
    pub source_timestamp: i64,
    /// The publisher's id ([`gid`]).
    pub source_gid: [u8; 16],
}

/// The attachment's size: two i64 and a length-prefixed 16-byte id.
pub const ATTACHMENT_LEN: usize = 8 + 8 + 1 + 16;

impl Attachment {
    /// The bytes as zenoh-ext serialises `(i64, i64, [u8; 16])`: little-endian
    /// integers, then the id's length (one byte, 16) and the id.
    pub fn encode(&self) -> [u8; ATTACHMENT_LEN] {
        let mut out = [0u8; ATTACHMENT_LEN];
        out[..8].copy_from_slice(&self.sequence_number.to_le_bytes());
        out[8..16].copy_from_slice(&self.source_timestamp.to_le_bytes());
        out[16] = 16;
        out[17..].copy_from_slice(&self.source_gid);
        out
    }

    /// The attachment of a sample, or why it is not rmw_zenoh's (0.2.4 and
    /// later; older releases sent a key-value map, refused here).
    pub fn decode(bytes: &[u8]) -> Result<Attachment, Ros2Error> {
        if bytes.len() != ATTACHMENT_LEN || bytes[16] != 16 {
            return Err(Ros2Error::Attachment(format!(
                "an attachment of {} bytes is not rmw_zenoh's ({ATTACHMENT_LEN}: sequence number, \
                 time, 16-byte id)",
                bytes.len()
            )));
        }
        let i64_at = |at: usize| i64::from_le_bytes(bytes[at..at + 8].try_into().expect("8 bytes"));
        Ok(Attachment {
            sequence_number: i64_at(0),
            source_timestamp: i64_at(8),
            source_gid: bytes[17..].try_into().expect("16 bytes"),
        })
    }
}
