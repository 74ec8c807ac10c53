//! Every key expression of a fleet (docs/method.md §8), built and parsed in one
//! place: agents name keys as [`Key`], subscribe with [`Selector`]s and say who
//! holds a token as [`Who`]; no key string is formatted anywhere else.

use std::fmt;

use thiserror::Error;

use crate::msg::RobotId;

/// A part of a fleet, in every layer alike: the role of a liveliness token
/// (`<fleet>/alive/<role>/<id>`), of `formation agent <role>`, of a role the
/// sim awaits (`--await recorder`), of a router's user and of a fault's
/// target. [`Role::static_name`] is the one place its names are spelled;
/// [`fmt::Display`] and [`std::str::FromStr`] go through it.
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Role {
    /// The world: clock, truth, camera frames.
    Sim,
    /// The leader: estimates and commands.
    Leader,
    /// A hot-standby leader: follows the leader's estimates, takes over when it goes.
    Standby,
    /// A robot: views and wheel reports.
    Robot,
    /// The monitor of `formation run`: collects truth and estimates into the
    /// run's metrics.
    Monitor,
    /// `formation record`.
    Recorder,
    /// `formation watch`: reads everything, declares nothing.
    Watcher,
    /// The sim, the leader nodes and some robots on one session: a fleet on
    /// one host, its nodes talking inside one process.
    Host,
    /// The fleet's ROS 2 face: what it hears of the fleet as ROS 2 topics.
    Ros2,
    /// A role another tool declares (e.g. `python`).
    Other(String),
}

/// A role's name that cannot be one: empty, or not one chunk of a key.
#[derive(Debug, Error, Clone, PartialEq, Eq)]
#[error("`{0}` is no role: a role is one chunk of a key, not empty, without / * $ ? #")]
pub struct RoleError(pub String);

impl Role {
    /// What `formation agent <role>` runs.
    pub const AGENTS: [Role; 6] = [
        Role::Sim,
        Role::Leader,
        Role::Robot,
        Role::Monitor,
        Role::Host,
        Role::Ros2,
    ];

    /// Every role with a name of its own: the agents', then the others'.
    fn named() -> impl Iterator<Item = Role> {
        Role::AGENTS
            .into_iter()
            .chain([Role::Standby, Role::Recorder, Role::Watcher])
    }

    /// Its name, for every role but [`Role::Other`] (whose name is its own).
    pub fn static_name(&self) -> Option<&'static str> {
        Some(match self {
            Role::Sim => "sim",
            Role::Leader => "leader",
            Role::Standby => "standby",
            Role::Robot => "robot",
            Role::Monitor => "monitor",
            Role::Recorder => "recorder",
            Role::Watcher => "watcher",
            Role::Host => "host",
            Role::Ros2 => "ros2",
            Role::Other(_) => return None,
        })
    }

    /// Its name, in keys, on the command line and in reports.
    pub fn as_str(&self) -> &str {
        match self {
            Role::Other(name) => name,
            named => named.static_name().expect("a role with a name"),
        }
    }

    /// The sim is in it: its end is the run's end.
    pub fn has_sim(&self) -> bool {
        matches!(self, Role::Sim | Role::Host)
    }
}

impl fmt::Display for Role {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Role {
    type Err = RoleError;

    /// The role called `name`; any other name that can be a key's chunk is
    /// [`Role::Other`].
    fn from_str(name: &str) -> Result<Role, RoleError> {
        if name.is_empty() || name.contains(['/', '*', '$', '?', '#']) {
            return Err(RoleError(name.to_string()));
        }
        Ok(Role::named()
            .find(|r| r.static_name() == Some(name))
            .unwrap_or_else(|| Role::Other(name.to_string())))
    }
}

impl serde::Serialize for Role {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> serde::Deserialize<'de> for Role {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Role, D::Error> {
        let name = String::deserialize(d)?;
        name.parse().map_err(serde::de::Error::custom)
    }
}

/// Who holds a liveliness token: a role and an id.
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Who {
    /// Its role.
    pub role: Role,
    /// Its id: a robot's id, 0 for the other roles.
    pub id: u32,
}

impl Who {
    /// `role` number `id`.
    pub fn new(role: Role, id: u32) -> Who {
        Who { role, id }
    }

    /// Robot `id`.
    pub fn robot(id: RobotId) -> Who {
        Who::new(Role::Robot, u32::from(id))
    }

    /// The leader.
    pub fn leader() -> Who {
        Who::new(Role::Leader, 0)
    }

    /// The sim.
    pub fn sim() -> Who {
        Who::new(Role::Sim, 0)
    }

    /// Parses `role/id`, as a user writes it (`--await robot/1`).
    pub fn parse(text: &str) -> Option<Who> {
        let (role, id) = text.split_once('/')?;
        Some(Who::new(role.parse().ok()?, id.parse().ok()?))
    }

    /// `robot 1, leader 0`, for messages.
    pub fn list(who: &[Who]) -> String {
        who.iter()
            .map(Who::to_string)
            .collect::<Vec<_>>()
            .join(", ")
    }
}

impl fmt::Display for Who {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} {}", self.role, self.id)
    }
}

/// A set of keys to subscribe to, relative to the fleet.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Selector {
    /// One key.
    Key(Key),
    /// `robot/*/view`: every robot's view-angles (the leader).
    Views,
    /// `robot/*/cmd`: every robot's commands (impairment rules, tools).
    Commands,
    /// `robot/*/wheels`: every robot's wheel report (the sim).
    AllWheels,
    /// `leader/**/estimate`: every leader node's estimate (monitors, tools).
    Estimates,
    /// `alive/**`: every liveliness token.
    Alive,
    /// `**`: everything the fleet says.
    All,
}

/// The fleet every command uses unless told otherwise.
impl Selector {
    /// Whether `key` is one of the selected keys.
    pub fn matches(&self, key: &Key) -> bool {
        match self {
            Selector::Key(k) => k == key,
            Selector::Views => matches!(key, Key::View(_)),
            Selector::Commands => matches!(key, Key::Cmd(_)),
            Selector::AllWheels => matches!(key, Key::Wheels(_)),
            Selector::Estimates => matches!(key, Key::Estimate(_)),
            Selector::Alive => matches!(key, Key::Alive(_)),
            Selector::All => true,
        }
    }

    /// The key expression, relative to the fleet (as impairment rules name keys).
    pub fn relative(&self) -> String {
        match self {
            Selector::Key(key) => key.relative(),
            Selector::Views => "robot/*/view".to_string(),
            Selector::Commands => "robot/*/cmd".to_string(),
            Selector::AllWheels => "robot/*/wheels".to_string(),
            Selector::Estimates => "leader/**/estimate".to_string(),
            Selector::Alive => "alive/**".to_string(),
            Selector::All => "**".to_string(),
        }
    }
}

/// The fleet every command uses unless told otherwise.
pub const DEFAULT_FLEET: &str = "formation/default";

/// A key of the fleet, without the fleet prefix.
///
/// | key | from -> to | payload |
/// |---|---|---|
/// | `<fleet>/sim/clock` | sim -> all | [`crate::msg::Clock`] |
/// | `<fleet>/robot/<id>/camera` | sim -> robot id | [`crate::msg::CameraFrame`] (raw bearings or a scene, proximity) |
/// | `<fleet>/robot/<id>/view` | robot id -> leader | [`crate::msg::View`] (view angles) |
/// | `<fleet>/robot/<id>/cmd` | leader -> robot id | [`crate::msg::Command`] |
/// | `<fleet>/robot/<id>/wheels` | robot id -> sim | [`crate::msg::Wheels`] |
/// | `<fleet>/leader/estimate` | leader node of robot 0 -> anyone | [`crate::msg::Estimate`] |
/// | `<fleet>/leader/<id>/estimate` | leader node of follower id's children -> anyone | [`crate::msg::Estimate`] |
/// | `<fleet>/sim/truth` | sim -> recorders | [`crate::msg::Truth`] |
/// | `<fleet>/alive/<role>/<id>` | liveliness tokens | none |
///
/// No key string is formatted anywhere else: agents name keys as [`Key`],
/// subscribe with [`Selector`]s and say who holds a token as [`Who`].
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub enum Key {
    /// `sim/clock`: the sim announces a tick.
    Clock,
    /// `robot/<id>/camera`: the sim's camera frame for a robot.
    Camera(RobotId),
    /// `robot/<id>/view`: a robot's view-angles, for the leader.
    View(RobotId),
    /// `robot/<id>/cmd`: the leader's command to a robot.
    Cmd(RobotId),
    /// `robot/<id>/wheels`: what a robot's wheels apply, for the sim.
    Wheels(RobotId),
    /// `leader/estimate` (parent 0) or `leader/<parent>/estimate`: the belief
    /// of the leader node of `parent` about each of its children.
    Estimate(RobotId),
    /// `sim/truth`: the ground truth, for recorders and the monitor.
    Truth,
    /// `alive/<role>/<id>`: a liveliness token.
    Alive(Who),
}

impl Key {
    /// The key without the fleet prefix, e.g. `robot/2/cmd`.
    pub fn relative(&self) -> String {
        match self {
            Key::Clock => "sim/clock".to_string(),
            Key::Camera(id) => format!("robot/{id}/camera"),
            Key::View(id) => format!("robot/{id}/view"),
            Key::Cmd(id) => format!("robot/{id}/cmd"),
            Key::Wheels(id) => format!("robot/{id}/wheels"),
            Key::Estimate(0) => "leader/estimate".to_string(),
            Key::Estimate(parent) => format!("leader/{parent}/estimate"),
            Key::Truth => "sim/truth".to_string(),
            Key::Alive(who) => format!("alive/{}/{}", who.role, who.id),
        }
    }

    /// The name of the wire type the key carries (see [`crate::msg`]); none
    /// for a liveliness token.
    pub fn message_name(&self) -> Option<&'static str> {
        use crate::msg::{CameraFrame, Clock, Command, Estimate, Message, Truth, View, Wheels};
        Some(match self {
            Key::Clock => Clock::NAME,
            Key::Camera(_) => CameraFrame::NAME,
            Key::View(_) => View::NAME,
            Key::Cmd(_) => Command::NAME,
            Key::Wheels(_) => Wheels::NAME,
            Key::Estimate(_) => Estimate::NAME,
            Key::Truth => Truth::NAME,
            Key::Alive(_) => return None,
        })
    }

    /// The data keys of a fleet of `robots` robots (no liveliness), with the
    /// estimate of robot 0's leader node only.
    pub fn data_keys(robots: usize) -> impl Iterator<Item = Key> {
        [Key::Clock, Key::Truth, Key::Estimate(0)]
            .into_iter()
            .chain(
                (0..robots as RobotId)
                    .flat_map(|i| [Key::Camera(i), Key::View(i), Key::Cmd(i), Key::Wheels(i)]),
            )
    }
}

/// A fleet name that cannot prefix keys.
#[derive(Debug, Error, Clone, PartialEq, Eq)]
#[error("invalid fleet name {name:?}: {why}")]
pub struct FleetNameError {
    /// The name given.
    pub name: String,
    /// What is wrong with it.
    pub why: &'static str,
}

/// A fleet name: the prefix of all its keys, e.g. `formation/default`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Fleet(String);

impl Fleet {
    /// The fleet `name` (for example `formation/default`), checked as a key prefix.
    pub fn new(name: &str) -> Result<Fleet, FleetNameError> {
        let bad = |why| {
            Err(FleetNameError {
                name: name.to_string(),
                why,
            })
        };
        if name.is_empty() {
            return bad("it is empty");
        }
        if name.starts_with('/') || name.ends_with('/') || name.contains("//") {
            return bad("it has an empty chunk");
        }
        if name.contains(['*', '$', '?', '#']) {
            return bad("it contains a wildcard or reserved character (* $ ? #)");
        }
        Ok(Fleet(name.to_string()))
    }

    /// The fleet's prefix.
    pub fn name(&self) -> &str {
        &self.0
    }

    /// `<fleet>/**`: everything the fleet says.
    pub fn all(&self) -> String {
        self.select(&Selector::All)
    }

    /// The key expression of `selector` in this fleet.
    pub fn select(&self, selector: &Selector) -> String {
        format!("{}/{}", self.0, selector.relative())
    }

    /// The key expression of `selector` in this fleet and in every fleet
    /// under it (`formation/default/**/sim/truth`): what a watch that
    /// follows the fleets of `formation run` by turns hears.
    pub fn within(&self, selector: &Selector) -> String {
        format!("{}/**/{}", self.0, selector.relative())
    }

    /// The key of `key` relative to the fleet, if it is under it.
    pub fn relative<'a>(&self, key: &'a str) -> Option<&'a str> {
        key.strip_prefix(self.0.as_str())?.strip_prefix('/')
    }

    /// The full key expression of `key` in this fleet.
    pub fn key(&self, key: &Key) -> String {
        format!("{}/{}", self.0, key.relative())
    }

    /// The inverse of [`Fleet::key`]; `None` for a key outside the fleet or unknown.
    pub fn parse(&self, key: &str) -> Option<Key> {
        Key::parse_relative(self.relative(key)?)
    }
}

impl Key {
    /// A full key of any fleet, split into the fleet's name and the key: what
    /// a recorder needs, which may listen to several fleets at once.
    pub fn split(full: &str) -> Option<(&str, Key)> {
        // Fleet keys end in two or three chunks after the fleet name.
        [2, 3].into_iter().find_map(|chunks| {
            let cut = full.rmatch_indices('/').nth(chunks - 1)?.0;
            let key = Key::parse_relative(&full[cut + 1..])?;
            Some((&full[..cut], key))
        })
    }

    /// A key relative to its fleet, e.g. `robot/2/cmd`.
    pub fn parse_relative(rest: &str) -> Option<Key> {
        let parts: Vec<&str> = rest.split('/').collect();
        Some(match parts.as_slice() {
            ["sim", "clock"] => Key::Clock,
            ["sim", "truth"] => Key::Truth,
            ["leader", "estimate"] => Key::Estimate(0),
            ["leader", id, "estimate"] => match canonical(id)? {
                0 => return None,
                parent => Key::Estimate(parent),
            },
            ["robot", id, leaf] => {
                let id: RobotId = canonical(id)?;
                match *leaf {
                    "camera" => Key::Camera(id),
                    "view" => Key::View(id),
                    "cmd" => Key::Cmd(id),
                    "wheels" => Key::Wheels(id),
                    _ => return None,
                }
            }
            ["alive", role, id] => Key::Alive(Who::new(role.parse().ok()?, canonical(id)?)),
            _ => return None,
        })
    }
}

/// A number written as the keys write it: `robot/00/cmd` and `robot/+1/cmd`
/// are other keys than `robot/0/cmd` and `robot/1/cmd`, not aliases of them.
fn canonical<T: std::str::FromStr + ToString>(text: &str) -> Option<T> {
    text.parse().ok().filter(|n: &T| n.to_string() == text)
}

impl Default for Fleet {
    fn default() -> Self {
        Fleet(DEFAULT_FLEET.to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_role_reads_back_from_its_name() {
        for role in Role::named().chain([Role::Other("python".into())]) {
            let name = role.to_string();
            assert_eq!(name.parse::<Role>(), Ok(role.clone()), "{name}");
            let json = serde_json::to_string(&role).unwrap();
            assert_eq!(json, format!("\"{name}\""));
            assert_eq!(serde_json::from_str::<Role>(&json).unwrap(), role);
        }
        assert_eq!(Role::named().count(), 9, "every variant but Other");
        for bad in ["", "a/b", "*", "x$", "who?", "#"] {
            assert_eq!(bad.parse::<Role>(), Err(RoleError(bad.to_string())));
        }
        assert_eq!(Who::parse("recorder/0"), Some(Who::new(Role::Recorder, 0)));
        assert_eq!(Who::parse("/0"), None);
    }

    #[test]
    fn a_selector_within_a_fleet_reaches_the_fleets_under_it() {
        let truth = Selector::Key(Key::Truth);
        assert_eq!(
            Fleet::default().within(&truth),
            "formation/default/**/sim/truth"
        );
        assert_eq!(
            Fleet::default().select(&truth),
            "formation/default/sim/truth"
        );
    }

    #[test]
    fn build_and_parse_every_key() {
        let fleet = Fleet::default();
        let keys = [
            Key::Clock,
            Key::Camera(0),
            Key::View(3),
            Key::Cmd(2),
            Key::Wheels(1),
            Key::Estimate(0),
            Key::Estimate(4),
            Key::Truth,
            Key::Alive(Who::robot(2)),
            Key::Alive(Who::new(Role::Other("python".into()), 0)),
        ];
        for k in keys {
            let s = fleet.key(&k);
            assert!(s.starts_with("formation/default/"));
            assert_eq!(fleet.parse(&s), Some(k));
        }
        assert_eq!(fleet.key(&Key::Cmd(2)), "formation/default/robot/2/cmd");
        assert_eq!(fleet.parse("formation/default/robot/x/cmd"), None);
        assert_eq!(fleet.parse("formation/other/sim/clock"), None);
        assert_eq!(fleet.parse("formation/default/robot/1/teleport"), None);
        assert_eq!(fleet.all(), "formation/default/**");
        assert_eq!(
            fleet.select(&Selector::Views),
            "formation/default/robot/*/view"
        );
        assert_eq!(
            fleet.relative("formation/default/sim/clock"),
            Some("sim/clock")
        );
        assert_eq!(fleet.relative("formation/defaultx/sim/clock"), None);
        assert_eq!(
            Key::split("lab/a/robot/3/view"),
            Some(("lab/a", Key::View(3)))
        );
        assert_eq!(Key::split("lab/sim/truth"), Some(("lab", Key::Truth)));
        assert_eq!(Key::split("sim/truth"), None);
        assert_eq!(Key::split("lab/robot/x/view"), None);
        assert_eq!(fleet.parse("formation/default/robot/01/cmd"), None);
        assert_eq!(fleet.parse("formation/default/leader/0/estimate"), None);
        assert_eq!(
            Key::split("lab/leader/3/estimate"),
            Some(("lab", Key::Estimate(3)))
        );
        assert_eq!(
            fleet.key(&Key::Estimate(0)),
            "formation/default/leader/estimate"
        );
        assert_eq!(fleet.parse("formation/default/robot/+1/cmd"), None);
        assert_eq!(Who::parse("robot/2"), Some(Who::robot(2)));
        assert_eq!(Who::parse("/2"), None);
    }

    #[test]
    fn bad_fleet_names() {
        for name in ["", "/a", "a/", "a//b", "a/*", "a/$b"] {
            assert!(Fleet::new(name).is_err(), "{name:?} accepted");
        }
        assert!(Fleet::new("lab/bench-2").is_ok());
    }
}
