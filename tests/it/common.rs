//! Scenario builders and trace helpers shared by the integration tests.

use formation_leader::pairs::ControllerKind;
use formation_sim::scenario::LeaderSegment;
use formation_sim::{metrics::Sample, offline::run, scenario::Scenario, trace::Trace};
use formation_wire::geometry::Twist;
use rayon::prelude::*;

pub const SEEDS: std::ops::Range<u64> = 1..31;

/// The text of the shipped `scenarios/paper.toml`, for tests that write variants of it.
pub fn paper_toml() -> String {
    std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/paper.toml"))
        .expect("the shipped paper scenario")
}

/// The paper scenario with the leader holding one velocity for `duration` s.
pub fn constant_leader(u: Twist, duration: f64) -> Scenario {
    let mut s = Scenario::paper();
    s.duration = duration;
    s.leader = vec![LeaderSegment {
        until: duration,
        v: u.v,
        w: u.w,
    }];
    s
}

/// Runs `seeds` in parallel, in seed order.
pub fn runs(s: &Scenario, c: ControllerKind, seeds: std::ops::Range<u64>) -> Vec<Trace> {
    seeds
        .collect::<Vec<_>>()
        .into_par_iter()
        .map(|seed| run(s, c, seed))
        .collect()
}

pub fn after(samples: &[Sample], tc: f64, t0: f64) -> impl Iterator<Item = &Sample> {
    samples.iter().filter(move |s| s.tick as f64 * tc >= t0)
}

pub fn mean(xs: impl Iterator<Item = f64>) -> f64 {
    let (n, sum) = xs.fold((0usize, 0.0), |(n, s), x| (n + 1, s + x));
    sum / n as f64
}

/// [first, last] tick of every maximal run of straight ticks.
pub fn straight_tracts(samples: &[Sample]) -> Vec<(u64, u64)> {
    let mut tracts: Vec<(u64, u64)> = Vec::new();
    for s in samples.iter().filter(|s| s.straight) {
        match tracts.last_mut() {
            Some((_, end)) if *end + 1 == s.tick => *end = s.tick,
            _ => tracts.push((s.tick, s.tick)),
        }
    }
    tracts
}

/// A follower's metric in a `simulate --json` object; `section` is
/// "controllers" (values or means) or "spread" (standard deviations).
pub fn metric(
    json: &serde_json::Value,
    section: &str,
    controller: &str,
    follower: usize,
    name: &str,
    part: &str,
) -> f64 {
    json[section][controller]["followers"][follower][name][part]
        .as_f64()
        .unwrap_or_else(|| {
            panic!("no number at {section}.{controller}.followers[{follower}].{name}.{part}")
        })
}

/// What `ready` holds (an outside tool a test needs); a failure saying why it
/// is missing otherwise. Such tests are `#[ignore]`d with what they need, so
/// that `cargo test` counts them, and `bash .ci/run` installs it and runs them.
pub fn require<T>(ready: Result<T, String>) -> T {
    ready.unwrap_or_else(|why| panic!("this test needs what is missing: {why}"))
}

/// For a lockstep run that must equal its offline run: waits (the sim's and
/// the leader's) long enough that no stall of a loaded host cuts a tick short.
pub const PATIENT: [&str; 2] = ["--deadline-ms", "120000"];

/// `formation simulate --json` of one controller and seed: what a fleet's
/// metrics must equal.
pub fn simulate_json(controller: &str, seed: u64) -> String {
    let seed = seed.to_string();
    let o = formation_ok(&[
        "simulate",
        "--seed",
        &seed,
        "--controller",
        controller,
        "--json",
    ]);
    String::from_utf8(o.stdout).expect("utf-8 JSON")
}

/// Runs the `formation` binary and insists that it succeeds.
pub fn formation_ok(args: &[&str]) -> std::process::Output {
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_formation"))
        .args(args)
        .output()
        .expect("the formation binary runs");
    assert!(
        o.status.success(),
        "formation {args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    o
}
