//! Memory in long runs: `formation run` keeps no per-tick series
//! unless asked (`--out`), so its peak resident memory does not grow with
//! the run's length. Its latencies are histograms, its metrics sums.

use crate::common::formation_ok;

/// The peak RSS (MiB) `formation run` reports for a lockstep run of `seconds`
/// of simulated time (the paper's schedule, its last segment held on).
fn peak_rss_mib(seconds: &str) -> f64 {
    let o = formation_ok(&[
        "run",
        "--controller",
        "switching",
        "--duration",
        seconds,
        "--json",
    ]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    let line = stderr
        .lines()
        .find(|l| l.contains("peak RSS"))
        .unwrap_or_else(|| panic!("no peak RSS in: {stderr}"));
    let mib = line.rsplit("peak RSS ").next().unwrap();
    mib.trim_end_matches(" MiB")
        .trim()
        .parse()
        .unwrap_or_else(|_| panic!("{line}"))
}

#[test]
fn a_run_six_times_longer_takes_no_more_memory() {
    let short = peak_rss_mib("60");
    let long = peak_rss_mib("360");
    eprintln!("peak RSS: 60 s {short:.1} MiB, 360 s {long:.1} MiB");
    // A per-tick series (770 bytes a tick before) added 33 MiB from 60 s to
    // 360 s; start-up alone varies a run's peak by up to 7 MiB.
    assert!(
        long < short + 12.0,
        "60 s of simulated time took {short:.1} MiB, 360 s {long:.1} MiB"
    );
}
