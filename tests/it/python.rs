//! The official Python Zenoh client (eclipse-zenoh, the Rust crate's version)
//! reads a running fleet's JSON samples on every documented key.
//! The test is ignored unless asked for and fails without the client; `.ci/run`
//! installs it and runs it.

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

#[test]
#[ignore = "needs Python's eclipse-zenoh 1.10.2 (pip install eclipse-zenoh==1.10.2)"]
fn the_python_client_decodes_every_documented_key() {
    crate::common::require(python_zenoh());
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
