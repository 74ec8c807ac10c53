//! The fault campaign: `formation chaos --quick` passes every case without a
//! panic, and its figures say what RELIABILITY.md says they mean.

use crate::common::*;

/// `formation chaos --quick --json`, where a wall-clock case that failed only
/// because robots stopped for want of commands is run once more on its own:
/// beside this binary's other tests a loaded machine can hold a wall-clock
/// agent past a robot's 50 ms command timeout. Stops in a stall of the whole
/// host (the campaign measures them) fail no case; a case that fails again
/// fails the test.
fn quick_campaign() -> serde_json::Value {
    let run = |args: &[&str]| {
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_formation"))
            .args(args)
            .output()
            .expect("the formation binary runs");
        let json: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap_or_else(|e| {
            panic!(
                "formation {args:?}: no JSON ({e}): {}",
                String::from_utf8_lossy(&o.stderr)
            )
        });
        (
            o.status.success(),
            json,
            String::from_utf8_lossy(&o.stderr).to_string(),
        )
    };
    let (ok, mut json, stderr) = run(&["chaos", "--quick", "--json"]);
    if ok {
        return json;
    }
    for c in json["cases"].as_array_mut().expect("cases") {
        let failures = c["failures"].as_array().cloned().unwrap_or_default();
        let only_stops = !failures.is_empty()
            && failures
                .iter()
                .all(|f| f.as_str().is_some_and(|f| f.contains("robot stops")));
        if failures.is_empty() || c["clock"] != "realtime" || !only_stops {
            continue;
        }
        let name = c["case"].as_str().unwrap().to_string();
        eprintln!("chaos: {name} failed on a loaded machine ({failures:?}); once more on its own");
        let (_, again, _) = run(&["chaos", "--quick", "--only", &name, "--json"]);
        *c = again["cases"]
            .as_array()
            .and_then(|cs| cs.iter().find(|a| a["case"] == name.as_str()))
            .cloned()
            .unwrap_or_else(|| panic!("no case {name:?} in its rerun: {again}"));
    }
    assert!(
        json["cases"]
            .as_array()
            .unwrap()
            .iter()
            .all(|c| c["failures"] == serde_json::json!([])),
        "formation chaos --quick: {stderr}"
    );
    json
}

#[test]
fn the_quick_chaos_campaign_passes_without_panics() {
    let json = quick_campaign();
    let cases = json["cases"].as_array().expect("cases");
    let case = |name: &str| {
        cases
            .iter()
            .find(|c| c["case"] == name)
            .unwrap_or_else(|| panic!("no case {name:?}"))
    };
    assert_eq!(cases.len(), 23, "every fault of the issues");
    // Stops of robots that must not stop, other than those in a stall of the
    // whole host, and whether the host stalled at all.
    let own_stops = |c: &serde_json::Value| {
        c["stops"].as_array().unwrap().len() as u64 - c["stops_in_host_stalls"].as_u64().unwrap()
    };
    let host_stalled = |c: &serde_json::Value| !c["host_stalls"].as_array().unwrap().is_empty();
    for c in cases {
        assert_eq!(c["panics"], 0, "{}", c["case"]);
        assert_eq!(c["failures"], serde_json::json!([]), "{}", c["case"]);
        assert!(
            c["ticks"].as_u64().unwrap() > 1000,
            "{}: the monitor saw too little",
            c["case"]
        );
    }
    // The lockstep case without a fault is the offline run, to the last digit.
    let sim: serde_json::Value = serde_json::from_str(&simulate_json("switching", 1)).unwrap();
    let offline = (0..2)
        .map(|f| metric(&sim, "controllers", "switching", f, "est_err_rms", "all"))
        .sum::<f64>()
        / 2.0;
    assert_eq!(case("none")["est_err_rms"].as_f64().unwrap(), offline);
    // Faults that cut the commands off stop every robot within its timeout;
    // the others stop none.
    for name in ["leader killed", "sim paused 1 s", "router restarted"] {
        let c = case(name);
        assert!(c["stops"].as_array().unwrap().len() >= 3, "{name}: {c}");
        assert!(c["detection_ms"].as_f64().unwrap() <= 150.0, "{name}: {c}");
    }
    // (Lockstep cases only: on a loaded machine a wall-clock robot may rightly stop
    // when 50 ms pass without a command.)
    for name in ["none", "delay 2 Tc ± 0.5 Tc", "duplicate 10%"] {
        assert_eq!(case(name)["stops"], serde_json::json!([]), "{name}");
    }
    // A standby takes over from a killed leader, and from a leader cut off
    // on its missing estimates (its token stays up for its 1 s lease), before
    // any robot stops; the robots go over to the new term once each and never
    // back. A leader cut off and healed stands by for the new one, and takes
    // over again when that one is killed.
    let k = case("leader killed, standby takes over");
    let p = case("leader cut off 3 s, standby takes over, healed");
    let twice = case("leader cut off, healed, then the new leader killed");
    for (c, takeovers) in [(k, 1), (p, 1), (twice, 2)] {
        assert_eq!(c["takeovers"], takeovers, "{c}");
        assert_eq!(c["term_changes"], 3 * takeovers, "{c}");
        assert!(c["takeover_ms"].as_f64().unwrap() < 100.0, "{c}");
        assert_eq!(own_stops(c), 0, "{c}");
    }
    // A killed recorder's file reads back up to its last chunk (closed every
    // second); the new recorder's file is whole; the fleet did not notice.
    let r = case("recorder killed, restarted");
    let files = r["recordings"].as_array().unwrap();
    assert_eq!(files.len(), 2, "{r}");
    assert!(files[0]["samples"].as_u64().unwrap() > 1000, "{r}");
    assert!(
        files[0]["lost_before_kill_s"].as_f64().unwrap() <= 1.5,
        "{r}"
    );
    assert_eq!(files[1]["complete"], true, "{r}");
    assert_eq!(own_stops(r), 0, "{r}");
    // Of two routers, either dies: its clients (the leader, the sim and
    // robots 0 and 2; or robot 1 and the monitor) fail over to the other
    // before any robot's command timeout, and the formation holds without a
    // leader's notice of a leave.
    for name in [
        "router 1 of 2 killed (the leader's)",
        "router 2 of 2 killed (the monitor's)",
    ] {
        let t = case(name);
        assert_eq!(own_stops(t), 0, "{t}");
        if !host_stalled(t) {
            assert!(t["command_gap_ms"].as_f64().unwrap() < 50.0, "{t}");
        }
        assert_eq!(t["takeovers"], 0, "{t}");
        assert_eq!(t["followers_lost"], 0, "{t}");
    }
    // A killed follower is held for gone (once its token has stayed away
    // for the grace), as is every follower when the only router restarts.
    assert_eq!(case("follower 1 killed, restarted")["followers_lost"], 1);
    assert!(case("router restarted")["followers_lost"].as_u64().unwrap() >= 2);
    // A restarted follower is noticed and back in formation within the run.
    let k = case("follower 1 killed, restarted");
    assert!(k["detection_ms"].as_f64().unwrap() < 1000.0, "{k}");
    assert!(k["recovery_ms"].as_f64().unwrap() < 4000.0, "{k}");
}
