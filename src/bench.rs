//! `formation bench`: every figure of BENCHMARKS.md, measured here and now,
//! each with its goal and the ratio to it. Offline figures are medians over
//! repeated runs in this process; Zenoh figures run live fleets on loopback,
//! and are given also as multiples of Zenoh's own one-way latency, measured
//! first with a ping/pong of a camera frame's size on the agents' session config.

use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow};
use formation_leader::ControllerKind;
use formation_sim::{OfflineBus, Scenario, run_batch, run_metrics};
use formation_wire::codec;
use formation_wire::msg::{CameraFrame, Sighting};
use serde::Serialize;

use formation_runtime::ClockMode;
use formation_runtime::fleet::{FleetRun, RuntimeFigures};
use formation_runtime::tap::Tap;

mod acl;

#[derive(clap::Args)]
pub struct BenchArgs {
    /// Fewer repetitions and shorter fleets: under a minute, for a smoke test.
    #[arg(long)]
    quick: bool,
    /// Print the figures as JSON instead of the table.
    #[arg(long)]
    json: bool,
    /// Also draw the leader's tick time against q (a PNG), with the line of
    /// linear growth through the q = 2 cost.
    #[arg(long, value_name = "FILE.png")]
    plot: Option<std::path::PathBuf>,
}

/// One measured figure: the median and the spread of its repetitions.
#[derive(Clone, Debug, Serialize)]
pub struct Figure {
    /// A stable name for scripts and BENCHMARKS.md: `<kind>.q<followers>.<what>`
    /// where the fleet size matters.
    pub id: String,
    pub name: String,
    pub unit: &'static str,
    pub median: f64,
    /// Smallest and largest repetition.
    pub min: f64,
    pub max: f64,
    pub runs: usize,
    /// The goal (an upper bound), if the figure has one.
    pub goal: Option<f64>,
    /// The figure over the goal: at most 1 is met.
    pub ratio: Option<f64>,
    /// The figure as a multiple of Zenoh's one-way latency, for runtime figures.
    pub zenoh_hops: Option<f64>,
    /// The one-way latency (us) it is counted in: Zenoh's p50 measured just
    /// before this figure's own runs, so that a slow day for Zenoh shows
    /// as such and not as a slower fleet.
    pub hop_us: Option<f64>,
    /// The figure as a multiple of this bench's offline tick (`offline.tick_ns`),
    /// for figures of time: what the machine's speed today does to them.
    pub offline_ticks: Option<f64>,
}

impl Figure {
    /// The figure of `xs`; a NaN is a repetition that measured nothing and is left out.
    fn of(
        id: impl Into<String>,
        name: impl Into<String>,
        unit: &'static str,
        xs: Vec<f64>,
        goal: Option<f64>,
    ) -> Figure {
        let mut xs: Vec<f64> = xs.into_iter().filter(|x| !x.is_nan()).collect();
        xs.sort_by(f64::total_cmp);
        let median = median(&xs);
        Figure {
            id: id.into(),
            name: name.into(),
            unit,
            median,
            min: xs.first().copied().unwrap_or(f64::NAN),
            max: xs.last().copied().unwrap_or(f64::NAN),
            runs: xs.len(),
            goal,
            ratio: goal.map(|g| median / g),
            zenoh_hops: None,
            hop_us: None,
            offline_ticks: None,
        }
    }

    fn in_hops(mut self, one_way_us: f64, unit_us: f64) -> Figure {
        self.zenoh_hops = Some(self.median * unit_us / one_way_us);
        self.hop_us = Some(one_way_us);
        self
    }

    /// Its median in ns, for a figure of time.
    fn median_ns(&self) -> Option<f64> {
        let per = match self.unit {
            "ns" => 1.0,
            "us" => 1e3,
            "ms" => 1e6,
            _ => return None,
        };
        Some(self.median * per)
    }
}

/// The median of `xs` (sorted or not, NaN left out); NaN if nothing is left.
fn median(xs: &[f64]) -> f64 {
    let mut xs: Vec<f64> = xs.iter().copied().filter(|x| !x.is_nan()).collect();
    xs.sort_by(f64::total_cmp);
    match xs.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => xs[n / 2],
        n => (xs[n / 2 - 1] + xs[n / 2]) / 2.0,
    }
}

/// Wall time of `f` in ms, `reps` times.
fn time_ms(reps: usize, mut f: impl FnMut()) -> Vec<f64> {
    (0..reps)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect()
}

/// The leader's cost per follower and tick (ns) with q followers, over `ticks` ticks.
fn leader_cost_ns(q: usize, ticks: u64) -> f64 {
    let mut s = Scenario::paper().with_generated_followers(q);
    // Every timed tick inside the run (past its end a step does nothing), the
    // schedule's last segment held.
    s.duration = s.duration.max((ticks + 1) as f64 * s.tc);
    let mut lockstep = OfflineBus::new(&s, ControllerKind::Switching, 1);
    let mut spent = Duration::ZERO;
    for _ in 0..ticks {
        lockstep.step_wrapping_leader(
            |_| {},
            |leader_step| {
                let t = Instant::now();
                leader_step();
                spent += t.elapsed();
            },
        );
    }
    spent.as_secs_f64() * 1e9 / (ticks as f64 * q as f64)
}

/// The mean cost of filtering one command among 8 neighbours (ns), over
/// `n` commands: the filter of a `wedge-100` robot, neighbours in a ring
/// just outside its safety distance, the command turning through them.
fn safety_filter_ns(n: u32) -> f64 {
    use formation_robot::safety::{Neighbour, filter};
    let mut wedge = formation_sim::formations::wedge(100);
    wedge.safety.enabled = true;
    let cfg = wedge
        .safety(1)
        .expect("a wedge's robots have a size and a sensor");
    let ring: Vec<Neighbour> = (0..8)
        .map(|k| {
            let b = f64::from(k) * std::f64::consts::TAU / 8.0 + 0.1;
            Neighbour::seen(cfg.safety_distance + 0.02 + 0.01 * f64::from(k), b, b)
        })
        .collect();
    let t = Instant::now();
    for i in 0..n {
        let w = f64::from(i % 100) / 10.0 - 5.0;
        let nominal = formation_wire::geometry::Twist::new(1.0, w);
        std::hint::black_box(filter(&cfg, std::hint::black_box(nominal), &ring));
    }
    t.elapsed().as_secs_f64() * 1e9 / f64::from(n)
}

/// A camera frame of the paper scenario, as the sim publishes it to robot 0.
fn camera_frame() -> Vec<u8> {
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
    };
    codec::encode(&frame).expect("a frame encodes")
}

/// The fleet of a figure with `followers` followers: up to 10 the paper's
/// scenario with generated followers, one session per robot; from 100 on the
/// formation tree wedge-N with every node on one session (`run
/// --one-session`), at Tc = 100 ms in realtime from 1000 on (BENCHMARKS.md's table).
fn fleet_run(followers: u64, clock: ClockMode, seconds: f64) -> FleetRun {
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
fn sessions(followers: u64) -> &'static str {
    if followers >= 100 {
        ", wedge tree, one session"
    } else {
        ""
    }
}

/// The realtime period of a fleet of `followers` (ms).
fn period_ms(followers: u64) -> f64 {
    if followers >= 1000 { 100.0 } else { 10.0 }
}

fn percentile(xs: &[f64], q: f64) -> f64 {
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    v.get(((v.len().max(1) - 1) as f64 * q).round() as usize)
        .copied()
        .unwrap_or(f64::NAN)
}

async fn fleet(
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
fn fleet_sizes(quick: bool) -> &'static [u64] {
    if quick { &[2, 10] } else { &[2, 10, 100, 1000] }
}

/// Repetitions of each fleet's run.
fn fleet_reps(quick: bool) -> usize {
    if quick { 1 } else { 3 }
}

pub fn bench(args: BenchArgs) -> Result<()> {
    let quick = args.quick;
    let progress = |what: &str| {
        if !args.json {
            eprintln!("bench: {what}");
        }
    };
    let mut figures = Vec::new();
    progress("offline runs");
    figures.extend(offline_figures(quick)?);
    progress("safety filter");
    figures.push(safety_figure(quick));
    progress("leader cost against q");
    figures.extend(leader_figures(quick, args.plot.as_deref())?);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    progress("Zenoh ping/pong");
    figures.extend(zenoh_figures(&rt, quick)?);
    for &q in fleet_sizes(quick) {
        progress(&format!("lockstep fleet, q = {q}"));
        let hop = hop_now(&rt)?;
        figures.extend(lockstep_figures(&rt, quick, q, hop)?);
    }
    for &q in fleet_sizes(quick) {
        progress(&format!("realtime fleet, q = {q}"));
        let hop = hop_now(&rt)?;
        figures.extend(realtime_figures(quick, q, hop)?);
    }
    progress("the ROS 2 face");
    figures.extend(ros2_face(&rt, quick)?);
    progress("the price of least privilege");
    figures.extend(acl::acl_figures(&rt, quick)?);
    progress("peak memory of formation run");
    figures.push(memory_figure(quick)?);
    in_offline_ticks(&mut figures);
    if args.json {
        println!("{}", serde_json::to_string_pretty(&figures)?);
    } else {
        print!("{}", table(&figures, quick));
    }
    Ok(())
}

/// One paper run and a batch of 30 seeds, offline.
fn offline_figures(quick: bool) -> Result<Vec<Figure>> {
    let paper = Scenario::paper();
    let mut figures = Vec::new();
    let reps = if quick { 10 } else { 100 };
    // What `simulate` does without --out: the metrics, no per-tick series.
    let single = time_ms(reps, || {
        std::hint::black_box(run_metrics(&paper, ControllerKind::Switching, 7));
    });
    let ticks = paper.ticks() as f64;
    figures.push(Figure::of(
        "offline.run_ms",
        "offline: one 40 s run (switching)",
        "ms",
        single.clone(),
        Some(0.8),
    ));
    figures.push(Figure::of(
        "offline.tick_ns",
        "offline: one tick (sim + 3 robots + leader, 2 followers)",
        "ns",
        single.iter().map(|ms| ms * 1e6 / ticks).collect(),
        Some(250.0),
    ));
    let seeds: Vec<u64> = (1..=30).collect();
    let controllers = [ControllerKind::Standard, ControllerKind::Switching];
    let batch_reps = if quick { 2 } else { 10 };
    let batch = || {
        time_ms(batch_reps, || {
            std::hint::black_box(run_batch(&paper, &controllers, &seeds, None, &|| {}));
        })
    };
    let on_all_cores = batch();
    let one_thread = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .context("a one-thread pool for the batch")?
        .install(batch);
    let cores = rayon::current_num_threads();
    let scaling: Vec<f64> = one_thread
        .iter()
        .zip(&on_all_cores)
        .map(|(one, all)| one / all)
        .collect();
    figures.push(Figure::of(
        "offline.runs30_ms",
        format!("offline: simulate --runs 30 (60 runs, 2 controllers, rayon, {cores} threads)"),
        "ms",
        on_all_cores,
        Some(30.0),
    ));
    figures.push(Figure::of(
        "offline.runs30_1thread_ms",
        "offline: simulate --runs 30 on one thread",
        "ms",
        one_thread,
        None,
    ));
    figures.push(Figure::of(
        "offline.runs30_speedup",
        format!("offline: simulate --runs 30, one thread over {cores} (ideal {cores})"),
        "x",
        scaling,
        None,
    ));

    Ok(figures)
}

/// The safety filter of one command.
fn safety_figure(quick: bool) -> Figure {
    Figure::of(
        "safety.filter_ns",
        "robot: safety filter of one command, 8 neighbours",
        "ns",
        (0..if quick { 3 } else { 10 })
            .map(|_| safety_filter_ns(200_000))
            .collect(),
        Some(1000.0),
    )
}

/// The leader's tick against q, per follower, and how far from linear.
fn leader_figures(quick: bool, plot: Option<&std::path::Path>) -> Result<Vec<Figure>> {
    let mut figures = Vec::new();
    let qs: &[usize] = &[2, 10, 100, 1000];
    let mut per_follower = Vec::new();
    for &q in qs {
        let ticks = (if quick { 20_000 } else { 200_000 } / q).max(20) as u64;
        let costs: Vec<f64> = (0..if quick { 1 } else { 3 })
            .map(|_| leader_cost_ns(q, ticks))
            .collect();
        let f = Figure::of(
            if q == 1000 {
                "leader.per_child_ns".to_string()
            } else {
                format!("leader.q{q}.per_child_ns")
            },
            format!("leader: cost per follower and tick, q = {q}"),
            "ns",
            costs,
            None,
        );
        per_follower.push(f.median);
        figures.push(f);
    }
    if let Some(path) = plot {
        crate::figures::plot_scaling(path, qs, &per_follower)?;
    }
    figures.push(Figure::of(
        "leader.linearity",
        "leader: per-follower cost at q = 1000 over q = 2 (1 = linear)",
        "x",
        vec![per_follower[3] / per_follower[0]],
        Some(1.5),
    ));

    Ok(figures)
}

/// Every figure of time but the offline ones as a multiple of this bench's
/// offline tick.
fn in_offline_ticks(figures: &mut [Figure]) {
    let Some(tick_ns) = figures
        .iter()
        .find(|f| f.id == "offline.tick_ns")
        .map(|f| f.median)
    else {
        return;
    };
    for f in figures.iter_mut().filter(|f| !f.id.starts_with("offline.")) {
        f.offline_ticks = f.median_ns().map(|ns| ns / tick_ns);
    }
}

/// Zenoh's one-way latency p50 (us) now, from a short ping/pong: the hop
/// that the next fleet's figures are counted in.
fn hop_now(rt: &tokio::runtime::Runtime) -> Result<f64> {
    let one_way = rt.block_on(formation_runtime::tools::one_way_latency_us(
        300,
        camera_frame(),
    ))?;
    Ok(percentile(&one_way, 0.5))
}

/// Zenoh's own one-way latency over the bench's longest ping/pong.
fn zenoh_figures(rt: &tokio::runtime::Runtime, quick: bool) -> Result<Vec<Figure>> {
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
fn lockstep_figures(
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
fn realtime_figures(quick: bool, q: u64, hop_us: f64) -> Result<Vec<Figure>> {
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
fn realtime_run(q: u64, seconds: f64, sched: &str) -> Result<serde_json::Value> {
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
fn formation_run(args: &[String]) -> Result<Vec<serde_json::Value>> {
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
fn memory_figure(quick: bool) -> Result<Figure> {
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
fn ros2_face(rt: &tokio::runtime::Runtime, quick: bool) -> Result<Vec<Figure>> {
    let exe = std::env::current_exe().context("cannot find the formation executable")?;
    let port = formation_runtime::fleet::process::free_port()?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let (reader, tap) = rt.block_on(async {
        let reader = formation_runtime::bus::NetArgs {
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

fn table(figures: &[Figure], quick: bool) -> String {
    let mut t = format!(
        "formation bench{}: median [min, max] over the runs; ratio = median / goal (<= 1 is met); hops = multiples of Zenoh's one-way p50 measured just before the figure's runs (hop, us); ticks = multiples of this bench's offline tick\n",
        if quick { " --quick" } else { "" }
    );
    t += &format!(
        "{:<36} {:<72} {:>24} {:>10} {:>7} {:>7} {:>7} {:>9}\n",
        "id", "figure", "value", "goal", "ratio", "hops", "hop", "ticks"
    );
    let num = |x: f64| {
        if x.is_nan() {
            "none".to_string()
        } else if x.abs() >= 100.0 {
            format!("{x:.0}")
        } else if x.abs() >= 1.0 {
            format!("{x:.2}")
        } else {
            format!("{x:.4}")
        }
    };
    for f in figures {
        let value = if f.runs > 1 {
            format!(
                "{} [{}, {}] {}",
                num(f.median),
                num(f.min),
                num(f.max),
                f.unit
            )
        } else {
            format!("{} {}", num(f.median), f.unit)
        };
        t += &format!(
            "{:<36} {:<72} {:>24} {:>10} {:>7} {:>7} {:>7} {:>9}\n",
            f.id,
            f.name,
            value,
            f.goal.map_or(String::new(), num),
            f.ratio.map_or(String::new(), |r| format!("{r:.2}")),
            f.zenoh_hops.map_or(String::new(), |h| format!("{h:.1}")),
            f.hop_us.map_or(String::new(), |h| format!("{h:.0}")),
            f.offline_ticks.map_or(String::new(), num),
        );
    }
    t
}
