//! The bench's Zenoh figures: the one-way latency of a camera frame, live
//! fleets in lockstep and in realtime on loopback, `formation run`'s peak
//! memory, and the ROS 2 face's cost.

use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow};
use formation_leader::pairs::ControllerKind;
use formation_runtime::ClockMode;
use formation_runtime::fleet::{FleetRun, RuntimeFigures};
use formation_runtime::tap::Tap;
use formation_wire::codec;
use formation_wire::msg::{CameraFrame, Sighting};

use super::{Figure, percentile};

/// A camera frame of the paper scenario, as the sim publishes it to robot 0.
pub(super) fn camera_frame() -> Vec<u8> {
    let frame = CameraFrame {
        tick: 1234,
        robot: 0,
        sightings: (1..=2)
            .map(|target| Sighting {
                target,
                centre: 0.123_456_789,
                marker: Some(-0.987_654_321),
            })
            .collect(),
        proximity: Default::default(),
        scene: None,
    };
    codec::encode(&frame).expect("a frame encodes")
}

/// The fleet of a figure with `followers` followers: up to 10 the paper's
/// scenario with generated followers, one session per robot; from 100 on the
/// formation tree wedge-N with every node on one session (`run
/// --one-session`), at Tc = 100 ms in realtime from 1000 on (BENCHMARKS.md's table).
pub(super) fn fleet_run(followers: u64, clock: ClockMode, seconds: f64) -> FleetRun {
    let tree = followers >= 100;
    FleetRun {
        scenario: if tree {
            format!("wedge-{followers}")
        } else {
            "paper".to_string()
        },
        followers: (!tree).then_some(followers),
        duration: Some(seconds),
        tc: (followers >= 1000 && clock == ClockMode::Realtime).then_some(0.1),
        clock,
        one_session: tree,
        ..FleetRun::default()
    }
}

/// What a figure's name says of its fleet.
pub(super) fn sessions(followers: u64) -> &'static str {
    if followers >= 100 {
        ", wedge tree, one session"
    } else {
        ""
    }
}

/// The realtime period of a fleet of `followers` (ms).
pub(super) fn period_ms(followers: u64) -> f64 {
    if followers >= 1000 { 100.0 } else { 10.0 }
}

pub(super) async fn fleet(
    followers: u64,
    clock: ClockMode,
    seconds: f64,
    tag: &str,
) -> Result<RuntimeFigures> {
    let run = fleet_run(followers, clock, seconds);
    Ok(run.run(ControllerKind::Switching, tag).await?.figures())
}

/// The fleets' sizes of the Zenoh figures: --quick leaves out the large
/// fleets, as a smoke test should not load the machine that much (its other
/// tests share it).
pub(super) fn fleet_sizes(quick: bool) -> &'static [u64] {
    if quick { &[2, 10] } else { &[2, 10, 100, 1000] }
}

/// Repetitions of each fleet's run.
pub(super) fn fleet_reps(quick: bool) -> usize {
    if quick { 1 } else { 3 }
}

/// Zenoh's one-way latency p50 (us) now, from a short ping/pong: the hop
/// that the next fleet's figures are counted in.
pub(super) fn hop_now(rt: &tokio::runtime::Runtime) -> Result<f64> {
    let one_way = rt.block_on(formation_runtime::tools::one_way_latency_us(
        300,
        camera_frame(),
    ))?;
    Ok(percentile(&one_way, 0.5))
}

/// Zenoh's own one-way latency over the bench's longest ping/pong.
pub(super) fn zenoh_figures(rt: &tokio::runtime::Runtime, quick: bool) -> Result<Vec<Figure>> {
    let samples = if quick { 500 } else { 5000 };
    let one_way = rt.block_on(formation_runtime::tools::one_way_latency_us(
        samples,
        camera_frame(),
    ))?;
    let (p50, p99) = (percentile(&one_way, 0.5), percentile(&one_way, 0.99));
    let figures = vec![
        Figure::of(
            "zenoh.one_way_p50_us",
            "zenoh: one-way latency p50 (ping/pong, loopback)",
            "us",
            vec![p50],
            None,
        ),
        Figure::of(
            "zenoh.one_way_p99_us",
            "zenoh: one-way latency p99",
            "us",
            vec![p99],
            None,
        ),
    ];
    Ok(figures)
}

/// A lockstep fleet of q followers over Zenoh: its tick, in hops too, and its real-time factor.
pub(super) fn lockstep_figures(
    rt: &tokio::runtime::Runtime,
    quick: bool,
    q: u64,
    hop_us: f64,
) -> Result<Vec<Figure>> {
    let mut figures = Vec::new();
    let reps = fleet_reps(quick);
    let seconds = match (quick, q) {
        (true, _) => 1.0,
        (false, 1000) => 2.0,
        (false, _) => 10.0,
    };
    let mut tick_us = Vec::new();
    let mut rtf = Vec::new();
    for r in 0..reps {
        let fig = rt.block_on(fleet(
            q,
            ClockMode::Lockstep,
            seconds,
            &format!("bench-l{q}-{r}"),
        ))?;
        tick_us.push(fig.loop_s * 1e6 / fig.ticks as f64);
        rtf.push(seconds / fig.loop_s);
    }
    // A lockstep tick is a chain of four hops: camera, view, command, wheels.
    figures.push(
        Figure::of(
            format!("lockstep.q{q}.tick_us"),
            format!("lockstep over Zenoh: one tick, q = {q}{}", sessions(q)),
            "us",
            tick_us,
            // q = 2: a tick is its four hops; q = 1000: real time, a tick within Tc.
            match q {
                2 => Some(1.5 * 4.0 * hop_us),
                1000 => Some(10_000.0),
                _ => None,
            },
        )
        .in_hops(hop_us, 1.0),
    );
    if q == 2 {
        let tick = figures.last().expect("just pushed").median;
        figures.push(Figure::of(
            "lockstep.q2.hops",
            "lockstep over Zenoh: one tick at q = 2 in Zenoh one-way hops (4 is the chain)",
            "hops",
            vec![tick / hop_us],
            Some(6.0),
        ));
    }
    figures.push(Figure::of(
        format!("lockstep.q{q}.rtf"),
        format!(
            "lockstep over Zenoh: real-time factor, q = {q}{}",
            sessions(q)
        ),
        "x",
        rtf,
        None,
    ));
    Ok(figures)
}

/// A realtime fleet of q followers over Zenoh: camera-to-command latency
/// and deadline misses, as `formation run` gives them ([`realtime_run`]); at
/// q = 100 also in the ordinary scheduling class, to show what the class does.
pub(super) fn realtime_figures(quick: bool, q: u64, hop_us: f64) -> Result<Vec<Figure>> {
    let mut figures = Vec::new();
    let reps = fleet_reps(quick);
    // 500 ticks at Tc = 10 ms, 200 at 100 ms.
    let seconds = match (quick, q) {
        (true, _) => 1.0,
        (false, 1000) => 20.0,
        (false, _) => 5.0,
    };
    let tc = period_ms(q);
    let classes: &[&str] = if q == 100 && !quick {
        &["realtime", "normal"]
    } else {
        &["realtime"]
    };
    for &sched in classes {
        let (mut p50s, mut p99s, mut maxs, mut misses) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut class = String::new();
        for _ in 0..reps {
            let fig = realtime_run(q, seconds, sched)?;
            let l = &fig["command_latency_us"];
            let at = |what: &str| l[what].as_f64().unwrap_or(f64::NAN);
            // No command reached its own tick: no latency to speak of (shown as none).
            let some = |x: f64| if at("count") > 0.0 { x } else { f64::NAN };
            p50s.push(some(at("p50")));
            p99s.push(some(at("p99")));
            maxs.push(some(at("max")));
            let robot_ticks = fig["ticks"].as_f64().unwrap_or(0.0) * (q + 1) as f64;
            misses.push(fig["deadline_misses"].as_f64().unwrap_or(f64::NAN) / robot_ticks);
            class = fig["sched"].as_str().unwrap_or("unknown").to_string();
        }
        let of = |what: &str| {
            format!(
                "realtime Tc = {tc} ms: {what}, q = {q}{}, {class} class",
                sessions(q)
            )
        };
        if sched == "normal" {
            figures.push(
                Figure::of(
                    format!("realtime.q{q}.ordinary_p99_us"),
                    of("camera-to-command p99 (--sched normal)"),
                    "us",
                    p99s,
                    None,
                )
                .in_hops(hop_us, 1.0),
            );
            continue;
        }
        // Camera frame -> view -> leader -> command: two hops and the leader.
        let goal = (q == 2).then_some(1.5 * 2.0 * hop_us);
        figures.push(
            Figure::of(
                format!("realtime.q{q}.p50_us"),
                of("camera-to-command p50"),
                "us",
                p50s,
                goal,
            )
            .in_hops(hop_us, 1.0),
        );
        figures.push(
            Figure::of(
                format!("realtime.q{q}.p99_us"),
                of("camera-to-command p99"),
                "us",
                p99s,
                Some(if q == 100 { 3000.0 } else { tc * 1000.0 }),
            )
            .in_hops(hop_us, 1.0),
        );
        figures.push(Figure::of(
            format!("realtime.q{q}.max_us"),
            of("camera-to-command max"),
            "us",
            maxs,
            None,
        ));
        figures.push(Figure::of(
            format!("realtime.q{q}.misses"),
            of("deadline misses per robot-tick"),
            "share",
            misses,
            Some(0.001),
        ));
    }
    Ok(figures)
}

/// A realtime fleet of q followers as a user runs it: `formation run` in a
/// process of its own, whose threads take the scheduling class `sched`
/// names (`realtime`, the default: SCHED_RR where the host allows it;
/// `normal`: the ordinary class). Its runtime figures.
pub(super) fn realtime_run(q: u64, seconds: f64, sched: &str) -> Result<serde_json::Value> {
    let run = fleet_run(q, ClockMode::Realtime, seconds);
    let mut args: Vec<String> = [
        "--clock",
        "realtime",
        "--controller",
        "switching",
        "--sched",
        sched,
        "--scenario",
        &run.scenario,
        "--duration",
        &seconds.to_string(),
    ]
    .map(String::from)
    .to_vec();
    if let Some(f) = run.followers {
        args.extend(["--followers".to_string(), f.to_string()]);
    }
    if let Some(tc) = run.tc {
        args.extend(["--tc".to_string(), tc.to_string()]);
    }
    if run.one_session {
        args.push("--one-session".to_string());
    }
    formation_run(&args)?
        .into_iter()
        .next()
        .ok_or_else(|| anyhow!("formation run {} gave no figures", args.join(" ")))
}

/// `formation run ARGS --json --out DIR` in a process of its own: each
/// law's runtime figures (`runtime.json`).
pub(super) fn formation_run(args: &[String]) -> Result<Vec<serde_json::Value>> {
    let exe = std::env::current_exe().context("cannot find the formation executable")?;
    let dir = std::env::temp_dir().join(format!("formation-bench-{}", std::process::id()));
    let o = std::process::Command::new(&exe)
        .arg("run")
        .args(args)
        .args(["--json", "--out"])
        .arg(&dir)
        .output()
        .context("cannot run formation run")?;
    if !o.status.success() {
        return Err(anyhow!(
            "formation run {} failed: {}",
            args.join(" "),
            String::from_utf8_lossy(&o.stderr)
        ));
    }
    let text = std::fs::read_to_string(dir.join("runtime.json"))
        .context("formation run wrote no runtime.json");
    let _ = std::fs::remove_dir_all(&dir);
    match serde_json::from_str(&text?)? {
        serde_json::Value::Array(figures) => Ok(figures),
        other => Err(anyhow!("runtime.json holds no list of figures: {other}")),
    }
}

/// The peak memory of `formation run`.
pub(super) fn memory_figure(quick: bool) -> Result<Figure> {
    let mut rss = Vec::new();
    for _ in 0..fleet_reps(quick) {
        let args: Vec<String> = if quick {
            vec!["--duration".to_string(), "2".to_string()]
        } else {
            Vec::new()
        };
        let kb = formation_run(&args)?
            .iter()
            .filter_map(|f| f["peak_rss_kb"].as_f64())
            .reduce(f64::max)
            .ok_or_else(|| anyhow!("no peak_rss_kb in runtime.json"))?;
        rss.push(kb / 1024.0);
    }
    let what = if quick {
        "formation run --duration 2"
    } else {
        "formation run (paper, 2 controllers)"
    };
    Ok(Figure::of(
        "memory.peak_rss_mib",
        format!("peak RSS of {what}"),
        "MiB",
        rss,
        None,
    ))
}

/// What `formation run --ros2` costs: a lockstep paper run (switching) with
/// the face, its ROS 2 messages read by a subscriber on loopback, against the
/// same run without; runs of the two alternate so that the host's load falls
/// on both alike. The face's messages per second of the run, too.
pub(super) fn ros2_face(rt: &tokio::runtime::Runtime, quick: bool) -> Result<Vec<Figure>> {
    let exe = std::env::current_exe().context("cannot find the formation executable")?;
    let port = formation_runtime::fleet::process::free_port()?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let (reader, tap) = rt.block_on(async {
        let reader = formation_runtime::bus::NetConfig {
            mode: Some(formation_runtime::bus::SessionMode::Peer),
            listen: vec![endpoint.clone()],
            ..Default::default()
        }
        .open()
        .await?;
        // Only counted, never read: a queue of one.
        let tap = Tap::new(1).with_samples(&reader, "0/**").await?;
        anyhow::Ok((reader, tap))
    })?;
    let duration = if quick { "10" } else { "40" };
    let run = |ros2: bool| -> Result<f64> {
        let mut c = std::process::Command::new(&exe);
        c.args([
            "run",
            "--controller",
            "switching",
            "--json",
            "--duration",
            duration,
        ]);
        if ros2 {
            c.args(["--ros2", "--ros2-connect", &endpoint]);
        }
        let t = Instant::now();
        let o = c.output().context("cannot run formation run")?;
        let wall = t.elapsed().as_secs_f64() * 1e3;
        if !o.status.success() {
            return Err(anyhow!(
                "formation run failed: {}",
                String::from_utf8_lossy(&o.stderr)
            ));
        }
        Ok(wall)
    };
    let (mut ratios, mut rates, mut with_ms) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..if quick { 2 } else { 5 } {
        let without = run(false)?;
        let before = tap.heard();
        let with = run(true)?;
        // What the reader got, not what the face says it sent.
        let got = tap.heard() - before;
        if got == 0 {
            return Err(anyhow!("the ROS 2 reader heard nothing of the face"));
        }
        ratios.push(with / without);
        rates.push(got as f64 / (with / 1e3));
        with_ms.push(with);
    }
    drop(tap);
    rt.block_on(formation_runtime::tools::close(
        reader,
        Duration::from_secs(5),
    ))?;
    Ok(vec![
        Figure::of(
            "ros2.run_ms",
            format!("ros2: formation run --ros2, lockstep {duration} s (switching)"),
            "ms",
            with_ms,
            None,
        ),
        Figure::of(
            "ros2.run_ratio",
            "ros2: formation run --ros2 over the same run without",
            "x",
            ratios,
            None,
        ),
        Figure::of(
            "ros2.messages_per_s",
            "ros2: messages a ROS 2 reader got from the face per second of run",
            "1/s",
            rates,
            None,
        ),
    ])
}
