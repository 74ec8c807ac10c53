//! The scenarios a run can name: the paper's two, the built-in formations of
//! any size, and the goal runs (named to say they run elsewhere); any other
//! name is a TOML file's path.

use std::path::Path;

use crate::scenario::{Scenario, ScenarioError};

/// A built-in by name, or else a TOML file at that path.
pub fn load(name_or_path: &str) -> Result<Scenario, ScenarioError> {
    match name_or_path {
        "paper" => Ok(Scenario::paper()),
        "paper-text" => Ok(Scenario::paper_text()),
        other => match crate::formations::by_name(other) {
            Some(s) => s.validated(other),
            None if crate::goals::by_name(other).is_some() => {
                Err(ScenarioError::GoalsOnly(other.to_string()))
            }
            None if Path::new(other).is_file() => {
                let text = std::fs::read_to_string(other).map_err(|source| ScenarioError::Io {
                    path: other.to_string(),
                    source,
                })?;
                Scenario::parse(&text, other)
            }
            None => Err(ScenarioError::Unknown(other.to_string())),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_scenario_comes_back_from_its_value_unchanged() {
        for name in ["paper", "paper-text", "chain-10", "wedge-100"] {
            let s = load(name).unwrap();
            assert_eq!(
                Scenario::from_value(s.to_value(), name).unwrap(),
                s,
                "{name}"
            );
        }
    }

    #[test]
    fn an_unknown_name_is_said_to_be_one() {
        assert!(matches!(
            load("no-such-scenario"),
            Err(ScenarioError::Unknown(_))
        ));
        assert!(matches!(load("swap-2"), Err(ScenarioError::GoalsOnly(_))));
    }
}
