//! `formation bench --quick` as a smoke test: every figure of
//! BENCHMARKS.md comes out with its goal and ratio. No timing is asserted:
//! these machines are shared and noisy.

use crate::common::formation_ok as formation;

#[test]
fn bench_quick_reports_every_figure() {
    let dir = crate::cli::Scratch::new("bench");
    let png = dir.0.join("scaling.png");
    let o = formation(&[
        "bench",
        "--quick",
        "--json",
        "--plot",
        png.to_str().unwrap(),
    ]);
    // The scaling figure: a 1200 x 800 PNG (width and height follow the signature and IHDR).
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[1..4], b"PNG");
    let be = |at: usize| u32::from_be_bytes(bytes[at..at + 4].try_into().unwrap());
    assert_eq!((be(16), be(20)), (1200, 800));
    let figures: Vec<serde_json::Value> = serde_json::from_slice(&o.stdout).unwrap();
    let names: Vec<&str> = figures
        .iter()
        .map(|f| f["name"].as_str().unwrap())
        .collect();
    for wanted in [
        "offline: one 40 s run",
        "offline: simulate --runs 30",
        "leader: cost per follower and tick, q = 1000",
        "zenoh: one-way latency p50",
        "lockstep over Zenoh: one tick, q = 10",
        "lockstep over Zenoh: real-time factor, q = 10",
        "realtime Tc = 10 ms: camera-to-command p99, q = 2",
        "realtime Tc = 10 ms: deadline misses per robot-tick, q = 10",
        "peak RSS of formation run",
    ] {
        assert!(
            names.iter().any(|n| n.starts_with(wanted)),
            "no figure {wanted}: {names:?}"
        );
    }
    // Every figure has a stable id, once; the ids of BENCHMARKS.md are there.
    let ids: Vec<&str> = figures.iter().map(|f| f["id"].as_str().unwrap()).collect();
    let unique: std::collections::BTreeSet<&&str> = ids.iter().collect();
    assert_eq!(unique.len(), ids.len(), "{ids:?}");
    for wanted in [
        "offline.run_ms",
        "offline.tick_ns",
        "offline.runs30_ms",
        "offline.runs30_1thread_ms",
        "offline.runs30_speedup",
        "leader.per_child_ns",
        "leader.q2.per_child_ns",
        "zenoh.one_way_p50_us",
        "lockstep.q2.hops",
        "lockstep.q10.rtf",
        "realtime.q2.p99_us",
        "realtime.q10.misses",
        "memory.peak_rss_mib",
        "secure.q2.lockstep.open_tick_us",
        "secure.q2.lockstep.acl_tick_us",
        "secure.q2.lockstep.acl_tls_tick_us",
        "secure.q2.lockstep.acl_overhead",
    ] {
        assert!(ids.contains(&wanted), "no figure {wanted}: {ids:?}");
    }
    for f in &figures {
        // A figure is a number, or null where nothing could be measured (an overloaded fleet).
        let median = &f["median"];
        assert!(median.is_null() || f["runs"].as_u64().unwrap() >= 1, "{f}");
        assert!(
            median.is_null() || median.as_f64().is_some_and(f64::is_finite),
            "{f}"
        );
        if let (Some(goal), Some(m)) = (f["goal"].as_f64(), median.as_f64()) {
            let ratio = f["ratio"].as_f64().unwrap();
            assert!(
                (ratio - m / goal).abs() <= 1e-9 * ratio.abs().max(1.0),
                "{f}"
            );
        }
    }
    // The offline figures always measure something.
    let single = figures
        .iter()
        .find(|f| f["name"].as_str().unwrap().starts_with("offline: one 40 s"))
        .unwrap();
    assert!(single["median"].as_f64().unwrap() > 0.0);
    // Each runtime figure is counted in the hop measured just before its own
    // runs, and every figure of time in this bench's offline tick.
    let by_id = |id: &str| figures.iter().find(|f| f["id"] == id).unwrap();
    let tick_ns = by_id("offline.tick_ns")["median"].as_f64().unwrap();
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1.0);
    for f in figures.iter().filter(|f| f["median"].is_number()) {
        let m = f["median"].as_f64().unwrap();
        if let Some(hops) = f["zenoh_hops"].as_f64() {
            let hop = f["hop_us"]
                .as_f64()
                .unwrap_or_else(|| panic!("no hop: {f}"));
            assert!(hop > 0.0 && close(hops, m / hop), "{f}");
        }
        let ns = match f["unit"].as_str().unwrap() {
            "ns" => Some(1.0),
            "us" => Some(1e3),
            "ms" => Some(1e6),
            _ => None,
        };
        match (ns, f["id"].as_str().unwrap().starts_with("offline.")) {
            (Some(per), false) => {
                let ticks = f["offline_ticks"].as_f64().unwrap();
                assert!(close(ticks, m * per / tick_ns), "{f}");
            }
            _ => assert!(f["offline_ticks"].is_null(), "{f}"),
        }
    }
    let q2 = by_id("lockstep.q2.tick_us");
    let hops = by_id("lockstep.q2.hops")["median"].as_f64().unwrap();
    let (tick, hop) = (
        q2["median"].as_f64().unwrap(),
        q2["hop_us"].as_f64().unwrap(),
    );
    assert!(
        close(hops, tick / hop),
        "{hops} hops of {tick} us at {hop} us"
    );
}
