//! Injected delay, jitter, loss and duplication for the agents: the `--net-*`
//! flags and the TOML rules per key expression, made into the [`Links`] of a
//! fleet that [`formation_wire::impair::Impaired`] applies in front of every node.

use std::path::{Path, PathBuf};

use formation_wire::impair::{Impairment, Links};
use formation_wire::keys::Key;
use serde::Deserialize;
use zenoh::key_expr::{OwnedKeyExpr, keyexpr};

use crate::error::{Result, RuntimeError};

/// The impairment flags every agent takes; they apply to every key that no
/// rule of `--net-rules` matches.
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct ImpairConfig {
    /// Delay every received sample by this much, e.g. 20ms or 0.05s.
    pub net_delay: Option<f64>,
    /// Add a uniform draw in [-jitter, +jitter] to each delay (clipped at 0).
    pub net_jitter: Option<f64>,
    /// Lose this share of samples: 0.05 or 5%.
    pub net_loss: Option<f64>,
    /// Deliver this share of samples twice: 0.01 or 1%.
    pub net_duplicate: Option<f64>,
    /// Seed of the impairment draws (one stream per key).
    pub net_seed: Option<u64>,
    /// A TOML file of per-key rules: `[[rule]] key = "robot/2/cmd"`, `delay = "30ms"`,
    /// `jitter`, `loss`, `duplicate`; the first rule whose key expression matches wins.
    pub net_rules: Option<PathBuf>,
}

/// Parses `20ms`, `0.05s`, `250us` or `0` into seconds.
pub fn parse_duration(text: &str) -> Result<f64, String> {
    let t = text.trim();
    let (number, scale) = if let Some(n) = t.strip_suffix("ms") {
        (n, 1e-3)
    } else if let Some(n) = t.strip_suffix("us") {
        (n, 1e-6)
    } else if let Some(n) = t.strip_suffix('s') {
        (n, 1.0)
    } else if t == "0" {
        (t, 0.0)
    } else {
        return Err(format!(
            "`{text}` is not a duration: write a number with ms, s or us, e.g. 20ms"
        ));
    };
    match number.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(v * scale),
        _ => Err(format!(
            "`{text}` is not a duration: write a number >= 0 with ms, s or us, e.g. 20ms"
        )),
    }
}

/// Parses `0.05` or `5%` into a probability.
pub fn parse_probability(text: &str) -> Result<f64, String> {
    let t = text.trim();
    let (number, scale) = match t.strip_suffix('%') {
        Some(n) => (n, 0.01),
        None => (t, 1.0),
    };
    match number.trim().parse::<f64>().map(|v| v * scale) {
        Ok(p) if (0.0..=1.0).contains(&p) => Ok(p),
        _ => Err(format!(
            "`{text}` is not a probability: write 0 to 1 or 0% to 100%"
        )),
    }
}

/// One rule of a rules file, as written.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RuleFile {
    seed: Option<u64>,
    #[serde(default)]
    rule: Vec<RuleText>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RuleText {
    key: String,
    delay: Option<String>,
    jitter: Option<String>,
    loss: Option<f64>,
    duplicate: Option<f64>,
}

/// The impairment of every key: rules in order, then the flags for `**`.
#[derive(Clone, Debug, Default)]
pub struct NetRules {
    /// The seed of every impairment's draws.
    pub seed: u64,
    rules: Vec<(OwnedKeyExpr, Impairment)>,
}

impl NetRules {
    /// No impairment at all.
    pub fn none() -> NetRules {
        NetRules::default()
    }

    /// The rules of the flags: a rules file, then the flags' own for `**`.
    pub fn from_args(args: &ImpairConfig) -> Result<NetRules> {
        let mut rules = match &args.net_rules {
            Some(path) => NetRules::load(path)?,
            None => NetRules::none(),
        };
        if let Some(seed) = args.net_seed {
            rules.seed = seed;
        }
        let flags = Impairment {
            delay: args.net_delay.unwrap_or(0.0),
            jitter: args.net_jitter.unwrap_or(0.0),
            loss: args.net_loss.unwrap_or(0.0),
            duplicate: args.net_duplicate.unwrap_or(0.0),
        };
        if !flags.is_none() {
            rules.push("**", flags)?;
        }
        Ok(rules)
    }

    fn load(path: &Path) -> Result<NetRules> {
        let text = std::fs::read_to_string(path).map_err(|e| {
            RuntimeError::Rules(format!(
                "cannot read the rules file {}: {e}",
                path.display()
            ))
        })?;
        NetRules::parse(&text, &path.display().to_string())
    }

    /// The rules of a rules file's `text`; errors name `origin` (the file).
    pub fn parse(text: &str, origin: &str) -> Result<NetRules> {
        let file: RuleFile = toml::from_str(text).map_err(|e| {
            RuntimeError::Rules(format!("{origin}: {}", e.message().trim_end_matches('\n')))
        })?;
        let mut rules = NetRules {
            seed: file.seed.unwrap_or(0),
            rules: Vec::new(),
        };
        for (i, r) in file.rule.iter().enumerate() {
            let field = |name: &str| format!("{origin}: rule {} ({}), {name}", i + 1, r.key);
            let duration = |name: &str, v: &Option<String>| -> Result<f64> {
                v.as_deref()
                    .map(parse_duration)
                    .transpose()
                    .map_err(|e| RuntimeError::Rules(format!("{}: {e}", field(name))))
                    .map(|d| d.unwrap_or(0.0))
            };
            let imp = Impairment {
                delay: duration("delay", &r.delay)?,
                jitter: duration("jitter", &r.jitter)?,
                loss: r.loss.unwrap_or(0.0),
                duplicate: r.duplicate.unwrap_or(0.0),
            };
            imp.validate().map_err(|e| RuntimeError::Rules(field(&e)))?;
            rules
                .push(&r.key, imp)
                .map_err(|e| RuntimeError::Rules(format!("{}: {e}", field("key"))))?;
        }
        Ok(rules)
    }

    /// Adds a rule for `key`, a key expression relative to the fleet.
    pub fn push(&mut self, key: &str, imp: Impairment) -> Result<()> {
        imp.validate().map_err(RuntimeError::Rules)?;
        let expr = OwnedKeyExpr::autocanonize(key.to_string())
            .map_err(|e| RuntimeError::Rules(format!("`{key}` is not a key expression: {e}")))?;
        self.rules.push((expr, imp));
        Ok(())
    }

    /// No rule at all.
    pub fn is_empty(&self) -> bool {
        self.rules.is_empty()
    }

    /// The impairment of `key` (relative to the fleet), if any.
    pub fn impairment(&self, key: &str) -> Option<Impairment> {
        let key = keyexpr::new(key).ok()?;
        self.rules
            .iter()
            .find(|(expr, _)| expr.includes(key))
            .map(|(_, imp)| *imp)
            .filter(|imp| !imp.is_none())
    }

    /// The impaired links of a fleet of `robots`. Lockstep impairs commands
    /// and views alone: the nodes that read them know what a late one means
    /// ([`lockstep_unapplied`] names the rest).
    pub fn links(&self, robots: usize, lockstep: bool) -> Links {
        Key::data_keys(robots)
            .filter(|k| !lockstep || matches!(k, Key::Cmd(_) | Key::View(_)))
            .fold(Links::new(self.seed), |links, key| {
                match self.impairment(&key.relative()) {
                    Some(imp) => links.with(key, imp),
                    None => links,
                }
            })
    }
}

/// Fails on a rules set that names no key the fleet uses, which is almost
/// always a typo (keys are relative to the fleet: `robot/2/cmd`, not the full key).
pub fn check_matches_something(rules: &NetRules, robots: usize) -> Result<()> {
    for (expr, _) in &rules.rules {
        let used = Key::data_keys(robots)
            .any(|k| keyexpr::new(&k.relative()).is_ok_and(|k| expr.intersects(k)));
        if !used {
            return Err(RuntimeError::Rules(format!(
                "the impairment rule for `{expr}` matches no key of this fleet; keys are relative to the fleet, e.g. robot/2/cmd or robot/*/view"
            )));
        }
    }
    Ok(())
}

/// The keys some rule impairs that lockstep leaves alone: all but commands and views.
pub fn lockstep_unapplied(rules: &NetRules, robots: usize) -> Vec<String> {
    Key::data_keys(robots)
        .filter(|k| !matches!(k, Key::Cmd(_) | Key::View(_)))
        .map(|k| k.relative())
        .filter(|k| rules.impairment(k).is_some())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_and_probabilities_parse() {
        assert_eq!(parse_duration("20ms"), Ok(0.02));
        assert_eq!(parse_duration("0.5s"), Ok(0.5));
        assert_eq!(parse_duration("250us"), Ok(0.000_25));
        assert_eq!(parse_duration("0"), Ok(0.0));
        assert!(parse_duration("20").unwrap_err().contains("ms, s or us"));
        assert!(parse_duration("-1ms").is_err());
        assert_eq!(parse_probability("5%"), Ok(0.05));
        assert_eq!(parse_probability("0.2"), Ok(0.2));
        assert!(parse_probability("120%").is_err());
    }

    #[test]
    fn first_matching_rule_wins_then_the_flags() {
        let dir = std::env::temp_dir().join(format!("formation-impair-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("rules.toml");
        std::fs::write(
            &file,
            "seed = 9\n[[rule]]\nkey = \"robot/2/cmd\"\ndelay = \"30ms\"\nloss = 0.1\n\n[[rule]]\nkey = \"robot/*/cmd\"\njitter = \"5ms\"\n",
        )
        .unwrap();
        let args = ImpairConfig {
            net_delay: Some(0.001),
            net_rules: Some(file.clone()),
            ..ImpairConfig::default()
        };
        let rules = NetRules::from_args(&args).unwrap();
        assert_eq!(rules.seed, 9);
        assert_eq!(rules.impairment("robot/2/cmd").unwrap().delay, 0.03);
        assert_eq!(rules.impairment("robot/1/cmd").unwrap().jitter, 0.005);
        assert_eq!(rules.impairment("truth").unwrap().delay, 0.001);
        check_matches_something(&rules, 3).unwrap();

        std::fs::write(&file, "[[rule]]\nkey = \"robot/1/cmd\"\nloss = 2.0\n").unwrap();
        let e = NetRules::from_args(&args).unwrap_err().to_string();
        assert!(
            e.contains("rule 1 (robot/1/cmd)") && e.contains("loss"),
            "{e}"
        );
        std::fs::write(
            &file,
            "[[rule]]\nkey = \"robot/1/cmd\"\nlatency = \"1ms\"\n",
        )
        .unwrap();
        let e = NetRules::from_args(&args).unwrap_err().to_string();
        assert!(e.contains("latency"), "{e}");
        std::fs::write(
            &file,
            "[[rule]]\nkey = \"formation/default/robot/1/cmd\"\ndelay = \"1ms\"\n",
        )
        .unwrap();
        let rules = NetRules::from_args(&ImpairConfig {
            net_rules: Some(file),
            ..ImpairConfig::default()
        })
        .unwrap();
        assert!(
            check_matches_something(&rules, 3)
                .unwrap_err()
                .to_string()
                .contains("relative")
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
