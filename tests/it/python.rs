//! The official Python Zenoh client (eclipse-zenoh, the Rust crate's version)
//! reads a running fleet's JSON samples on every documented key (issue 5).
//! `.ci/run` installs it and sets FORMATION_REQUIRE_PYTHON_ZENOH=1, so there
//! a missing client fails the test; elsewhere the test says why it skips.

use std::process::{Command, Stdio};

use std::time::Duration;

use formation_runtime::fleet::process::{Proc, free_port, wait_listening};

const SCRIPT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/python/subscribe.py");
/// The zenoh crate's version, which the Python client must match.
const ZENOH: &str = "1.10.2";

pub(crate) fn python_zenoh() -> Result<(), String> {
    let o = Command::new("python3")
        .args([
            "-c",
            "import importlib.metadata as m, zenoh; print(m.version('eclipse-zenoh'))",
        ])
        .output()
        .map_err(|e| format!("no python3: {e}"))?;
    if !o.status.success() {
        return Err(format!(
            "no Python Zenoh client (pip install eclipse-zenoh=={ZENOH}): {}",
            String::from_utf8_lossy(&o.stderr)
                .lines()
                .last()
                .unwrap_or("")
        ));
    }
    let version = String::from_utf8_lossy(&o.stdout).trim().to_string();
    if version != ZENOH {
        return Err(format!(
            "eclipse-zenoh {version} is installed, the crate is {ZENOH}"
        ));
    }
    Ok(())
}

/// Whether `test` can run with the Python tools `ready` says of: a failure
/// where CI requires them (FORMATION_REQUIRE_PYTHON_ZENOH), else why it skips.
pub(crate) fn python_ready(test: &str, ready: Result<(), String>) -> bool {
    crate::common::ready_or_skip(test, ready, "FORMATION_REQUIRE_PYTHON_ZENOH").is_some()
}

#[test]
fn the_python_client_decodes_every_documented_key() {
    let test = "the_python_client_decodes_every_documented_key";
    if !python_ready(test, python_zenoh()) {
        return;
    }
    let port = free_port().unwrap();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    // The sim waits for the Python client's liveliness token: it misses nothing.
    let mut run = Proc::spawn(
        Command::new(env!("CARGO_BIN_EXE_formation"))
            .args([
                "run",
                "--controller",
                "switching",
                "--encoding",
                "json",
                "--await",
                "python",
            ])
            .args(["--listen", &endpoint])
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
        "formation",
    )
    .unwrap();
    wait_listening(port, Duration::from_secs(30)).unwrap();
    let o = Command::new("timeout")
        .args([
            "120",
            "python3",
            SCRIPT,
            &endpoint,
            "formation/default/switching",
        ])
        .output()
        .unwrap();
    let summary = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{summary}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let json: serde_json::Value = serde_json::from_str(&summary).unwrap();
    assert_eq!(json["keys"].as_object().unwrap().len(), 15, "{summary}");
    assert!(run.child().wait().unwrap().success());
}
