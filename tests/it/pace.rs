//! A live watch for a person: at a screen's rate, with every plot's extremes
//! kept, set against the same samples sent in full as a recording sends them.

use std::collections::BTreeMap;

use formation_leader::pairs::ControllerKind;
use formation_sim::offline::OfflineBus;
use formation_viz::layout::plotted_followers;
use formation_viz::pace::Pace;
use formation_viz::scene::ChannelMessage;
use formation_viz::watch::Watch;
use serde_json::Value;

/// Every message a watch at `pace` sends of `seconds` of wedge-20.
fn messages(pace: Pace, seconds: f64) -> Vec<ChannelMessage> {
    let mut s = formation_sim::registry::load("wedge-20").unwrap();
    s.duration = seconds;
    let mut bus = OfflineBus::new(&s, ControllerKind::Switching, 3).keeping_samples();
    let mut watch = Watch::new(s.clone(), None, std::time::Duration::from_secs(1)).paced(pace);
    let mut out = Vec::new();
    for k in 0..s.ticks() {
        let now = k * 10_000_000;
        bus.step(|r| {
            for (key, payload) in &r.samples {
                watch.sample("formation/default", key, payload, now, &mut out);
            }
        });
    }
    watch.flush(&mut out);
    out
}

/// The JSON messages of `topic`, with their times (ns).
fn plots(messages: &[ChannelMessage], topic: &str) -> Vec<(u64, Value)> {
    messages
        .iter()
        .filter(|m| m.topic == topic)
        .map(|m| (m.time_ns, serde_json::from_slice(&m.data).unwrap()))
        .collect()
}

/// Per second of simulation time, the largest of `field` (negated: the least).
fn worst_per_second(plots: &[(u64, Value)], field: &str, sign: f64) -> BTreeMap<u64, f64> {
    let mut out = BTreeMap::new();
    for (t, v) in plots {
        if let Some(x) = v[field].as_f64() {
            let w = out.entry(t / 1_000_000_000).or_insert(f64::MIN);
            *w = f64::max(*w, sign * x);
        }
    }
    out
}

#[test]
fn a_paced_watch_sends_a_screens_rate_and_keeps_every_extreme() {
    let seconds = 6.0;
    let every = messages(Pace::Every, seconds);
    let paced = messages(Pace::display(30.0).unwrap(), seconds);
    let per_second = |f: &[ChannelMessage]| f.len() as f64 / seconds;
    let bytes =
        |f: &[ChannelMessage]| f.iter().map(|m| m.data.len()).sum::<usize>() as f64 / seconds;
    eprintln!(
        "wedge-20: {:.0} messages/s, {:.0} kB/s in full; {:.0} messages/s, {:.0} kB/s at 30 Hz",
        per_second(&every),
        bytes(&every) / 1e3,
        per_second(&paced),
        bytes(&paced) / 1e3
    );
    // A channel sends at most 30 messages a second, a plot up to three (its
    // latest and two extremes); the trails once a second.
    let mut by_topic: BTreeMap<&str, usize> = BTreeMap::new();
    for f in &paced {
        *by_topic.entry(&f.topic).or_default() += 1;
    }
    for (topic, n) in &by_topic {
        let most = match *topic {
            "/fleet" => 3.0,
            t if t.starts_with("/follower/") => 2.0,
            "/log" => f64::INFINITY,
            _ => 1.0,
        } * 31.0
            * seconds;
        assert!((*n as f64) <= most, "{topic}: {n} messages in {seconds} s");
    }
    assert!(per_second(&paced) < per_second(&every) / 5.0);
    assert!(bytes(&paced) < bytes(&every) / 2.0);

    // Only the followers the layout plots have a channel of their own.
    let plotted: Vec<String> =
        plotted_followers(&formation_sim::registry::load("wedge-20").unwrap())
            .iter()
            .map(|i| format!("/follower/{i}"))
            .collect();
    let followers: Vec<&str> = by_topic
        .keys()
        .copied()
        .filter(|t| t.starts_with("/follower/"))
        .collect();
    assert_eq!(followers, plotted);

    // Nothing a person must see is hidden: each second's worst error, and
    // its closest pair, is in the paced plots as in the full ones.
    for (field, sign) in [("rho_err_max", 1.0), ("min_separation", -1.0)] {
        let full = worst_per_second(&plots(&every, "/fleet"), field, sign);
        assert_eq!(
            full,
            worst_per_second(&plots(&paced, "/fleet"), field, sign),
            "{field}"
        );
    }
    let abs = |plots: &[(u64, Value)]| {
        let mut out = BTreeMap::new();
        for (t, v) in plots {
            if let Some(x) = v["rho_err"].as_f64() {
                let w = out.entry(t / 1_000_000_000).or_insert(0.0f64);
                *w = w.max(x.abs());
            }
        }
        out
    };
    assert_eq!(
        abs(&plots(&every, &plotted[0])),
        abs(&plots(&paced, &plotted[0])),
        "{}: each second's largest |rho - rho_hat|",
        plotted[0]
    );
    // The last picture is the last truth's.
    let last = |f: &[ChannelMessage]| f.iter().rfind(|m| m.topic == "/scene").map(|m| m.time_ns);
    assert_eq!(last(&every), last(&paced));
}
