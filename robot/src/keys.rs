//! Every key expression of a fleet (SPEC.md §8), built and parsed in one place.
//!
//! | key | from -> to | payload |
//! |---|---|---|
//! | `<fleet>/sim/clock` | sim -> all | [`crate::msg::Clock`] |
//! | `<fleet>/robot/<id>/camera` | sim -> robot id | [`crate::msg::ViewAngles`] (raw bearings) |
//! | `<fleet>/robot/<id>/view` | robot id -> leader | [`crate::msg::ViewAngles`] |
//! | `<fleet>/robot/<id>/cmd` | leader -> robot id | [`crate::msg::Command`] |
//! | `<fleet>/robot/<id>/wheels` | robot id -> sim | [`crate::msg::Wheels`] |
//! | `<fleet>/leader/estimate` | leader -> anyone | [`crate::msg::Estimate`] |
//! | `<fleet>/sim/truth` | sim -> recorders | [`crate::msg::Truth`] |
//! | `<fleet>/alive/<role>/<id>` | liveliness tokens | none |

use thiserror::Error;

use crate::msg::RobotId;

pub const DEFAULT_FLEET: &str = "formation/default";

/// A key of the fleet, without the fleet prefix.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub enum Key {
    Clock,
    Camera(RobotId),
    View(RobotId),
    Cmd(RobotId),
    Wheels(RobotId),
    Estimate,
    Truth,
    Alive { role: String, id: u32 },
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
            Key::Estimate => "leader/estimate".to_string(),
            Key::Truth => "sim/truth".to_string(),
            Key::Alive { role, id } => format!("alive/{role}/{id}"),
        }
    }

    /// The data keys of a fleet of `robots` robots (no liveliness).
    pub fn data_keys(robots: usize) -> impl Iterator<Item = Key> {
        [Key::Clock, Key::Truth, Key::Estimate].into_iter().chain(
            (0..robots as RobotId)
                .flat_map(|i| [Key::Camera(i), Key::View(i), Key::Cmd(i), Key::Wheels(i)]),
        )
    }
}

#[derive(Debug, Error, Clone, PartialEq, Eq)]
#[error("invalid fleet name {name:?}: {why}")]
pub struct FleetNameError {
    pub name: String,
    pub why: &'static str,
}

/// A fleet name: the prefix of all its keys, e.g. `formation/default`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Fleet(String);

impl Fleet {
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

    pub fn name(&self) -> &str {
        &self.0
    }

    /// `<fleet>/**`: everything the fleet says.
    pub fn all(&self) -> String {
        format!("{}/**", self.0)
    }

    pub fn key(&self, key: &Key) -> String {
        format!("{}/{}", self.0, key.relative())
    }

    /// The inverse of [`Fleet::key`]; `None` for a key outside the fleet or unknown.
    pub fn parse(&self, key: &str) -> Option<Key> {
        let rest = key.strip_prefix(self.0.as_str())?.strip_prefix('/')?;
        let parts: Vec<&str> = rest.split('/').collect();
        Some(match parts.as_slice() {
            ["sim", "clock"] => Key::Clock,
            ["sim", "truth"] => Key::Truth,
            ["leader", "estimate"] => Key::Estimate,
            ["robot", id, leaf] => {
                let id: RobotId = id.parse().ok()?;
                match *leaf {
                    "camera" => Key::Camera(id),
                    "view" => Key::View(id),
                    "cmd" => Key::Cmd(id),
                    "wheels" => Key::Wheels(id),
                    _ => return None,
                }
            }
            ["alive", role, id] if !role.is_empty() => Key::Alive {
                role: role.to_string(),
                id: id.parse().ok()?,
            },
            _ => return None,
        })
    }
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
    fn build_and_parse_every_key() {
        let fleet = Fleet::default();
        let keys = [
            Key::Clock,
            Key::Camera(0),
            Key::View(3),
            Key::Cmd(2),
            Key::Wheels(1),
            Key::Estimate,
            Key::Truth,
            Key::Alive {
                role: "robot".into(),
                id: 2,
            },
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
    }

    #[test]
    fn bad_fleet_names() {
        for name in ["", "/a", "a/", "a//b", "a/*", "a/$b"] {
            assert!(Fleet::new(name).is_err(), "{name:?} accepted");
        }
        assert!(Fleet::new("lab/bench-2").is_ok());
    }
}
