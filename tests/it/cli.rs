//! `formation simulate` from the outside: determinism of its output (test 7) and
//! one clear message with exit code 2 for every class of bad scenario (test 8).

use std::path::PathBuf;
use std::process::{Command, Output};

use crate::common::metric;

fn formation(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_formation"))
        .args(args)
        .output()
        .expect("the formation binary runs")
}

fn stdout(o: &Output) -> String {
    String::from_utf8(o.stdout.clone()).expect("utf-8 output")
}

/// A scratch directory of this test, emptied first and removed at the end.
pub struct Scratch(pub PathBuf);

impl Scratch {
    pub fn new(name: &str) -> Scratch {
        let dir = std::env::temp_dir().join(format!("formation-it-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Scratch(dir)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

#[test]
fn same_seed_same_bytes_other_seed_other_numbers() {
    let a = formation(&["simulate", "--json", "--seed", "7"]);
    let b = formation(&["simulate", "--json", "--seed", "7"]);
    let c = formation(&["simulate", "--json", "--seed", "8"]);
    assert!(a.status.success(), "{}", String::from_utf8_lossy(&a.stderr));
    assert_eq!(
        a.stdout, b.stdout,
        "same (scenario, seed), different output"
    );
    assert_ne!(a.stdout, c.stdout, "another seed gave the same numbers");
    let json: serde_json::Value = serde_json::from_slice(&a.stdout).unwrap();
    assert_eq!(json["scenario"], "paper");
    assert_eq!(json["seed"], 7);
    let f = &json["controllers"]["switching"]["followers"][0];
    for name in formation_sim::metrics::FollowerMetrics::NAMES {
        assert!(
            f[name]["all"].is_number() && f[name]["straight"].is_number(),
            "{name}: {}",
            f[name]
        );
    }
    assert!(
        metric(
            &json,
            "controllers",
            "standard",
            1,
            "est_err_rms",
            "straight"
        ) > 0.0
    );
}

#[test]
fn parallel_runs_are_deterministic_and_match_single_runs() {
    let args = [
        "simulate",
        "--json",
        "--runs",
        "4",
        "--seed",
        "3",
        "--controller",
        "switching",
    ];
    let (many, again) = (formation(&args), formation(&args));
    assert!(
        many.status.success(),
        "{}",
        String::from_utf8_lossy(&many.stderr)
    );
    assert_eq!(many.stdout, again.stdout);
    let json: serde_json::Value = serde_json::from_slice(&many.stdout).unwrap();
    assert_eq!(json["runs"], 4);
    // The mean over runs is the mean of the single runs.
    let single: Vec<f64> = (3..7)
        .map(|seed| {
            let o = formation(&[
                "simulate",
                "--json",
                "--seed",
                &seed.to_string(),
                "--controller",
                "switching",
            ]);
            let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
            metric(&j, "controllers", "switching", 0, "est_err_rms", "all")
        })
        .collect();
    let mean = metric(&json, "controllers", "switching", 0, "est_err_rms", "all");
    assert!((mean - single.iter().sum::<f64>() / 4.0).abs() < 1e-12);
    assert!(metric(&json, "spread", "switching", 0, "est_err_rms", "all") > 0.0);
}

#[test]
fn table_and_csv_output() {
    let dir = Scratch::new("csv");
    let out = dir.0.join("out");
    let o = formation(&["simulate", "--out", out.to_str().unwrap(), "--seed", "2"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let table = stdout(&o);
    assert!(
        table.contains("standard")
            && table.contains("switching")
            && table.contains("rho-rho_hat RMS [m]"),
        "{table}"
    );
    for name in [
        "standard-follower1.csv",
        "standard-follower2.csv",
        "switching-follower1.csv",
        "switching-follower2.csv",
    ] {
        let text = std::fs::read_to_string(out.join(name)).unwrap();
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        assert!(
            header.contains(&"rho_hat")
                && header.contains(&"rho_2sigma")
                && header.contains(&"det_j")
                && header.contains(&"mode")
        );
        let rows: Vec<&str> = lines.collect();
        assert_eq!(rows.len(), 4000, "{name}");
        assert!(rows.iter().all(|r| r.split(',').count() == header.len()));
    }
    let metrics: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(metrics["seed"], 2);
}

#[test]
fn generated_followers_run() {
    let o = formation(&[
        "simulate",
        "--json",
        "--followers",
        "5",
        "--controller",
        "standard",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let json: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(
        json["controllers"]["standard"]["followers"]
            .as_array()
            .unwrap()
            .len(),
        5
    );
}

/// The shipped paper scenario with the first `key = ` line replaced.
fn paper_with(key: &str, value: &str) -> String {
    let text = crate::common::paper_toml();
    let at = format!("\n{key} = ");
    assert!(text.contains(&at), "no {key} in paper.toml");
    text.replacen(&at, &format!("\n{key} = {value} # was "), 1)
}

#[test]
fn bad_scenarios_exit_2_naming_the_field() {
    let dir = Scratch::new("bad");
    let cases = [
        (
            "unknown-key",
            crate::common::paper_toml().replace("[slip]\n", "[slip]\nsigma_q = 1.0\n"),
            "sigma_q",
        ),
        ("d", paper_with("d", "0.0"), "`d`"),
        ("tc", paper_with("tc", "-0.01"), "`tc`"),
        ("rho0", paper_with("rho0", "-0.2"), "follower[0].rho0"),
        ("nan", paper_with("sigma_w", "nan"), "slip.sigma_w"),
        ("inf", paper_with("k1", "inf"), "control.k1"),
        ("type", paper_with("substeps", "\"ten\""), "substeps"),
        (
            "missing",
            paper_with("description", "\"x\"").replace("description = ", "descr = "),
            "descr",
        ),
    ];
    for (name, text, field) in cases {
        let path = dir.0.join(format!("{name}.toml"));
        std::fs::write(&path, text).unwrap();
        let out = dir.0.join(format!("out-{name}"));
        let o = formation(&[
            "simulate",
            "--scenario",
            path.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{name}: {err}");
        assert!(
            err.contains(field),
            "{name}: message {err:?} does not name {field}"
        );
        assert!(!err.contains("panicked"), "{name}: {err}");
        assert!(o.stdout.is_empty(), "{name}: partial output {}", stdout(&o));
        assert!(
            !out.exists(),
            "{name}: wrote {} despite the error",
            out.display()
        );
    }
    let o = formation(&["simulate", "--scenario", "no-such-scenario"]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("unknown scenario \"no-such-scenario\""),
        "{err}"
    );
    assert_eq!(err.lines().count(), 1, "one clear message: {err}");
}

/// Every mistake a user can make on the command line or in a file: one line,
/// `error: ` and a sentence that names the culprit, a non-zero exit, no panic,
/// and none of Zenoh's source locations or debug wrappers.
#[test]
fn user_errors_are_one_sentence_and_a_non_zero_exit() {
    let dir = Scratch::new("user-errors");
    let file = |name: &str, bytes: &[u8]| {
        let path = dir.0.join(name);
        std::fs::write(&path, bytes).unwrap();
        path.to_str().unwrap().to_string()
    };
    let busy = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let busy = format!("tcp/127.0.0.1:{}", busy.local_addr().unwrap().port());
    let bad_scenario = file("bad.toml", paper_with("tc", "0.0").as_bytes());
    let bad_zenoh = file("bad.json5", b"{ mode: ");
    let bad_rules = file(
        "rules.toml",
        b"[[rule]]\nkey = \"robot/1/cmd\"\nloss = 2.0\n",
    );
    let not_mcap = file("not.mcap", b"hello");
    let recording = file(
        "one.mcap",
        &one_sample_recording(formation_wire::codec::WIRE_VERSION),
    );
    let old = file("old.mcap", &one_sample_recording(4));
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec!["simulate", "--scenario", "nope"],
            "unknown scenario \"nope\"",
        ),
        (vec!["simulate", "--scenario", &bad_scenario], "`tc`"),
        (vec!["run", "--scenario", &bad_scenario], "`tc`"),
        (
            vec!["run", "--foxglove", "--display-hz", "0"],
            "a display rate must be in (0, 1000] Hz, not 0",
        ),
        (
            vec!["agent", "sim", "--connect", "localhost"],
            "`localhost` is not an endpoint",
        ),
        (
            vec!["router", "--listen", "tcp/127.0.0.1:70000"],
            "the port `70000`",
        ),
        (
            vec!["router", "--listen", "quic/127.0.0.1:7447"],
            "not quic",
        ),
        (vec!["router", "--listen", &busy], "is already in use"),
        (
            vec!["run", "--listen", &busy, "--duration", "0.1"],
            "is already in use",
        ),
        (
            vec!["agent", "sim", "--zenoh-config", &bad_zenoh],
            "line 1, column",
        ),
        (
            vec!["agent", "sim", "--zenoh-config", "/no/such.json5"],
            "cannot read Zenoh config",
        ),
        (
            vec!["run", "--net-rules", &bad_rules],
            "loss must be a probability",
        ),
        (vec!["replay", "/no/such.mcap"], "cannot read /no/such.mcap"),
        (vec!["replay", &not_mcap], "holds no readable sample"),
        (
            vec!["replay", &old],
            "was recorded in wire version 4, and this formation reads version 6 only",
        ),
        (
            vec![
                "replay",
                &recording,
                "--fleet",
                "formation/elsewhere",
                "--await",
                "leader/0",
            ],
            "holds no sample of fleet formation/elsewhere",
        ),
        (
            vec!["agent", "leader", "--fleet", "a/*"],
            "invalid fleet name",
        ),
        (
            vec!["record", "--fleet", "a/**", "--duration-s", "1"],
            "invalid fleet name",
        ),
        (vec!["chaos", "--only", "no such case"], "no case matches"),
    ];
    for (args, says) in cases {
        let o = formation(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{args:?} succeeded");
        assert!(err.starts_with("error: "), "{args:?}: {err}");
        assert_eq!(
            err.trim_end().lines().count(),
            1,
            "{args:?}: one line: {err}"
        );
        assert!(
            err.contains(says),
            "{args:?}: {err:?} does not say {says:?}"
        );
        for noise in ["panicked", ".rs:", "Json5Err", "Location {"] {
            assert!(!err.contains(noise), "{args:?}: {err}");
        }
    }
}

/// A valid MCAP with one raw clock sample of `formation/default/switching`,
/// in wire `version`.
fn one_sample_recording(version: u8) -> Vec<u8> {
    let mut out = std::io::Cursor::new(Vec::new());
    let mut w = mcap::Writer::new(&mut out).unwrap();
    let key = "formation/default/switching/sim/clock";
    let meta = std::collections::BTreeMap::from([
        ("zenoh.key".to_string(), key.to_string()),
        (
            "zenoh.encoding".to_string(),
            "application/octet-stream".to_string(),
        ),
    ]);
    let channel = w
        .add_channel(0, &format!("raw/{key}"), "zenoh", &meta)
        .unwrap();
    w.write_to_known_channel(
        &mcap::records::MessageHeader {
            channel_id: channel,
            sequence: 1,
            log_time: 1,
            publish_time: 1,
        },
        &[version, 0, 0],
    )
    .unwrap();
    w.finish().unwrap();
    drop(w);
    out.into_inner()
}

/// The pages give no usage of their own: every flag they name must be one a
/// command's `--help` (that is, clap) knows, so they cannot drift from it.
#[test]
fn every_flag_the_documentation_names_is_one_clap_knows() {
    let commands: [&[&str]; 12] = [
        &["simulate"],
        &["camera"],
        &["figures"],
        &["study", "delay"],
        &["run"],
        &["agent", "sim"],
        &["router"],
        &["record"],
        &["replay"],
        &["bench"],
        &["chaos"],
        &["secure", "init"],
    ];
    let help: String = commands
        .iter()
        .map(|args| {
            let mut a = args.to_vec();
            a.push("--help");
            stdout(&formation(&a))
        })
        .collect();
    // The flags of cargo, libtest and rustfmt, which the pages name in build commands,
    // of ros2, in the ROS 2 side's commands (docs/ros2.md), and of the Python
    // package's benchmark (docs/python.md).
    let cargo = [
        "--cli",
        "--release",
        "--bin",
        "--workspace",
        "--check",
        "--all-targets",
        "--test",
        "--bench",
        "--ros-args",
        "--ignored",
    ];
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let mut pages = vec![root.join("README.md"), root.join("SECURITY.md")];
    for entry in std::fs::read_dir(root.join("docs")).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "md") {
            pages.push(path);
        }
    }
    let mut unknown = Vec::new();
    for page in &pages {
        let text = std::fs::read_to_string(page).unwrap();
        for (i, _) in text.match_indices("--") {
            let before = text[..i].chars().next_back();
            if before.is_some_and(|c| c.is_ascii_alphanumeric() || c == '-') {
                continue;
            }
            let flag: String = text[i..]
                .chars()
                .take_while(|c| c.is_ascii_alphanumeric() || *c == '-')
                .collect();
            let known = help
                .split(|c: char| !(c.is_ascii_alphanumeric() || c == '-'))
                .any(|w| w == flag);
            let named = flag[2..].starts_with(|c: char| c.is_ascii_lowercase());
            if named && !known && !cargo.contains(&flag.as_str()) {
                unknown.push(format!("{}: {flag}", page.display()));
            }
        }
    }
    assert!(pages.len() >= 5, "the docs pages are missing: {pages:?}");
    assert!(unknown.is_empty(), "flags no --help knows: {unknown:?}");
}
