//! What the `scenario` fuzz target of `fuzz/` checks on the scenario parser,
//! and its bounded proptest twin checks on every run: any text in, no panic
//! out, and a scenario that is accepted also runs: a few ticks of every
//! controller give finite commands within every robot's limits.

use formation_leader::pairs::ControllerKind;

use crate::offline::OfflineBus;
use crate::scenario::Scenario;

/// Ticks of each controller an accepted scenario must survive.
const TICKS: u64 = 20;

/// The scenario property; panics (what a fuzzer looks for) where it fails.
pub fn scenario_text(text: &str) {
    let Ok(mut s) = Scenario::parse(text, "fuzz") else {
        return;
    };
    s.duration = s.duration.min(TICKS as f64 * s.tc);
    for controller in ControllerKind::ALL {
        let mut run = OfflineBus::new(&s, controller, 1);
        for _ in 0..s.ticks() {
            run.step(|tick| {
                for c in &tick.commands {
                    let limits = s.limits(c.robot);
                    assert!(
                        c.twist.is_finite()
                            && c.twist.v.abs() <= limits.v_max
                            && c.twist.w.abs() <= limits.w_max,
                        "{controller:?} commands {:?} to robot {} (limits {limits:?})",
                        c.twist,
                        c.robot
                    );
                }
            });
        }
    }
}

/// The seed corpus of the target: the built-in scenarios' files.
pub fn seed_corpus() -> [(&'static str, &'static str); 2] {
    [
        ("paper.toml", include_str!("../../scenarios/paper.toml")),
        (
            "paper-text.toml",
            include_str!("../../scenarios/paper-text.toml"),
        ),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The paper's file with lines dropped, values replaced by odd ones, or a line
    /// duplicated: near-valid texts that reach the validation, not just the parser.
    fn mutated() -> impl Strategy<Value = String> {
        let lines: Vec<String> = seed_corpus()[0].1.lines().map(String::from).collect();
        let n = lines.len();
        let odd = prop_oneof![
            Just("0".to_string()),
            Just("-1.0".to_string()),
            Just("1e308".to_string()),
            Just("-1e-308".to_string()),
            Just("nan".to_string()),
            Just("inf".to_string()),
            Just("4294967295".to_string()),
            Just("\"x\"".to_string()),
            Just("[]".to_string()),
            (-1e3..1e3f64).prop_map(|x| x.to_string()),
        ];
        proptest::collection::vec((0..n, 0..3u8, odd), 1..5).prop_map(move |edits| {
            let mut lines = lines.clone();
            for (at, kind, value) in edits {
                let at = at % lines.len();
                match kind {
                    0 => {
                        lines.remove(at);
                    }
                    1 => {
                        if let Some((key, _)) = lines[at].split_once('=') {
                            lines[at] = format!("{key}= {value}");
                        }
                    }
                    _ => {
                        let line = lines[at].clone();
                        lines.insert(at, line);
                    }
                }
            }
            lines.join("\n")
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(500))]

        #[test]
        fn the_parser_survives_mutated_scenarios(text in mutated()) {
            scenario_text(&text);
        }

        #[test]
        fn the_parser_survives_random_text(text in "\\PC{0,200}") {
            scenario_text(&text);
        }
    }
}
