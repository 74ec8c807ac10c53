//! What the fuzz targets of `fuzz/` check on what the runtime parses, and the
//! bounded proptest twins below check on every run: a rules file's text and an
//! endpoint, any text in, no panic out; accepted rules hold only valid
//! impairments and give one for every key of a fleet; an accepted endpoint has
//! the form the error messages promise.

use formation_wire::keys::Key;

use crate::bus::check_endpoint;
use crate::impair::NetRules;

/// The fuzz targets of this crate.
pub const TARGETS: [&str; 2] = ["net_rules", "endpoint"];

/// The rules-file property; panics (what a fuzzer looks for) where it fails.
pub fn net_rules(text: &str) {
    let Ok(rules) = NetRules::parse(text, "fuzz.toml") else {
        return;
    };
    let links = rules.links(4, false);
    for key in Key::data_keys(4) {
        let relative = key.relative();
        if let Some(imp) = rules.impairment(&relative) {
            assert!(
                imp.validate().is_ok(),
                "{relative}: an invalid {imp:?} accepted"
            );
            assert_eq!(links.impairment(&key), Some(imp), "{relative}");
        }
    }
}

/// The endpoint property.
pub fn endpoint(text: &str) {
    if check_endpoint(text).is_ok() {
        let (protocol, address) = text.split_once('/').expect("accepted: protocol/address");
        assert!(
            !protocol.is_empty() && !address.is_empty(),
            "{text:?} accepted"
        );
    }
}

/// The property of the target named `target` (one of [`TARGETS`]).
pub fn target(target: &str, bytes: &[u8]) {
    let text = String::from_utf8_lossy(bytes);
    match target {
        "net_rules" => net_rules(&text),
        "endpoint" => endpoint(&text),
        other => panic!("no fuzz target {other}"),
    }
}

/// The seed corpus: (target, file name, text).
pub fn seed_corpus() -> Vec<(&'static str, &'static str, &'static str)> {
    vec![
        (
            "net_rules",
            "two-rules",
            "seed = 7\n[[rule]]\nkey = \"robot/2/cmd\"\ndelay = \"30ms\"\njitter = \"10ms\"\nloss = 0.05\nduplicate = 0.01\n\n[[rule]]\nkey = \"robot/*/view\"\ndelay = \"1ms\"\n",
        ),
        ("endpoint", "tcp", "tcp/127.0.0.1:7447"),
        ("endpoint", "tls", "tls/localhost:7448"),
        ("endpoint", "unix", "unixsock-stream//tmp/formation.sock"),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A seed with a few characters overwritten, inserted or cut off.
    fn mutated() -> impl Strategy<Value = (usize, String)> {
        let n = seed_corpus().len();
        let edits = proptest::collection::vec((any::<usize>(), any::<char>(), 0..3u8), 0..6);
        (0..n, edits, any::<usize>()).prop_map(|(i, edits, cut)| {
            let mut chars: Vec<char> = seed_corpus()[i].2.chars().collect();
            for (at, c, kind) in edits {
                let at = at % (chars.len() + 1);
                match kind {
                    0 if at < chars.len() => chars[at] = c,
                    1 => chars.insert(at, c),
                    _ => {}
                }
            }
            if cut % 4 == 0 {
                chars.truncate(cut % (chars.len() + 1));
            }
            (i, chars.into_iter().collect())
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(1000))]

        #[test]
        fn the_parsers_survive_mutated_seeds((i, text) in mutated()) {
            target(seed_corpus()[i].0, text.as_bytes());
        }

        #[test]
        fn the_parsers_survive_random_text(text in "\\PC{0,120}") {
            for t in TARGETS {
                target(t, text.as_bytes());
            }
        }
    }
}
