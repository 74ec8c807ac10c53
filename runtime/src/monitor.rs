//! The monitor of `formation run`: it listens to the ground truth and the
//! estimates of every leader node, shows a live status line, and hands the
//! ticks it saw to the same trace recording and metrics as the offline simulator.

use std::collections::BTreeMap;
use std::io::{IsTerminal, Write};
use std::time::Duration;

use formation_leader::ControllerKind;
use formation_sim::{Scenario, Trace};
use formation_wire::keys::{Key, Role, Selector, Who};
use formation_wire::msg::{Estimate, Tick, Truth};
use formation_wire::protocol::Payload;
use tokio::sync::watch;
use tokio::time::Instant;

use crate::bus::Bus;
use crate::error::Result;

/// How long a monitor waits, after the sim's end-of-run clock, for the last
/// ticks' estimates. It ends as soon as every tick is in, so the wait costs
/// only a run that lost some; 2 s lost the last tick of a TLS fleet on a
/// loaded CI machine.
pub const GRACE: Duration = Duration::from_secs(10);

impl Monitor {
    /// What the monitor subscribes to (and all it may read on a secured router).
    pub const READS: [Selector; 3] = [
        Selector::Key(Key::Truth),
        Selector::Estimates,
        Selector::Key(Key::Clock),
    ];
}

/// What the monitor saw of a run: truths and estimates by tick.
pub struct Monitor {
    truths: BTreeMap<Tick, Truth>,
    /// Each tick's estimates of every leader node as one, followers in id order.
    estimates: BTreeMap<Tick, Estimate>,
    /// How many leader nodes' estimates each tick has had.
    parts: BTreeMap<Tick, usize>,
    /// Ticks that have had every leader node's.
    complete: u64,
    /// When each estimate arrived, to time faults against.
    arrivals: BTreeMap<Tick, Instant>,
}

impl Monitor {
    /// Collects until the sim's end-of-run clock and every estimate up to it
    /// have come, or `grace` after that clock, or `stop` fires. With `status`,
    /// a live status line goes to stderr when it is a terminal.
    pub async fn collect(
        bus: &Bus,
        s: &Scenario,
        grace: Duration,
        status: bool,
        mut stop: watch::Receiver<bool>,
    ) -> Result<Monitor> {
        let [truth, estimate, clock] = &Monitor::READS;
        let mut truth = bus.subscribe(truth).await?;
        let mut estimate = bus.subscribe(estimate).await?;
        let nodes = s.tree().parents().count();
        let mut clock = bus.subscribe(clock).await?;
        let _alive = bus.alive(&Who::new(Role::Monitor, 0)).await?;
        let mut m = Monitor {
            truths: BTreeMap::new(),
            estimates: BTreeMap::new(),
            parts: BTreeMap::new(),
            complete: 0,
            arrivals: BTreeMap::new(),
        };
        let ticks = s.ticks();
        let mut ended: Option<Instant> = None;
        let status = status && std::io::stderr().is_terminal();
        let mut last_status = Instant::now();
        loop {
            let wake = ended.map(|t| t + grace);
            tokio::select! {
                sample = truth.recv() => {
                    let Some(sample) = sample else { break };
                    if let Some((_, Payload::Truth(t))) = bus.decode(&sample) {
                        m.truths.insert(t.tick, t);
                    }
                }
                sample = estimate.recv() => {
                    let Some(sample) = sample else { break };
                    if let Some((_, Payload::Estimate(e))) = bus.decode(&sample) {
                        if status && last_status.elapsed() > Duration::from_millis(200) {
                            last_status = Instant::now();
                            m.status_line(&e, s);
                        }
                        m.arrivals.insert(e.tick, Instant::now());
                        m.add(e, nodes);
                    }
                }
                sample = clock.recv() => {
                    let Some(sample) = sample else { break };
                    if matches!(bus.decode(&sample), Some((_, Payload::Clock(c))) if c.tick >= ticks) {
                        ended.get_or_insert_with(Instant::now);
                    }
                }
                _ = async { match wake { Some(w) => tokio::time::sleep_until(w).await, None => std::future::pending().await } } => break,
                _ = stop.changed() => break,
            }
            let complete = m.complete >= ticks && m.truths.len() as u64 >= ticks;
            if ended.is_some() && complete {
                break;
            }
        }
        if status {
            eprint!("\r{:100}\r", "");
        }
        Ok(m)
    }

    /// One leader node's estimate of a tick, joined to the others'.
    fn add(&mut self, e: Estimate, nodes: usize) {
        let parts = self.parts.entry(e.tick).or_default();
        *parts += 1;
        let joined = self.estimates.entry(e.tick).or_insert_with(|| Estimate {
            tick: e.tick,
            followers: Vec::new(),
        });
        joined.followers.extend(e.followers);
        if *parts == nodes {
            self.complete += 1;
            joined.followers.sort_by_key(|f| f.robot);
        }
    }

    /// At most this many followers on the status line: it must fit a terminal.
    const STATUS_FOLLOWERS: usize = 3;

    fn status_line(&self, e: &Estimate, s: &Scenario) {
        let mut line = format!("t {:6.2} s", e.tick as f64 * s.tc);
        if e.followers.len() > Self::STATUS_FOLLOWERS {
            line += &format!(" | {} followers, the first:", s.followers());
        }
        for f in e.followers.iter().take(Self::STATUS_FOLLOWERS) {
            let err = self
                .truths
                .get(&e.tick)
                .and_then(|t| t.polar.get(f.robot as usize - 1))
                .map(|p| p.rho - f.s_hat.rho);
            let err = err.map_or("  ?   ".to_string(), |x| format!("{x:+.3}"));
            let state = if f.present { f.mode.as_str() } else { "gone" };
            line += &format!(
                " | f{} {state:<8} det J {:+6.2} rho err {err} m",
                f.robot, f.det_j
            );
        }
        eprint!("\r{line}");
        let _ = std::io::stderr().flush();
    }

    /// Ticks with both a truth and an estimate, recorded in order.
    pub fn trace(&self, s: &Scenario, controller: ControllerKind, seed: u64) -> Trace {
        let mut trace = Trace::new(s, controller, seed);
        for (tick, truth) in &self.truths {
            if let Some(e) = self.estimates.get(tick) {
                trace.record(truth, std::slice::from_ref(e));
            }
        }
        trace
    }

    /// Every tick with an estimate: its arrival, the estimate and the truth, if it came.
    pub fn ticks(&self) -> impl Iterator<Item = (Instant, &Estimate, Option<&Truth>)> {
        self.estimates
            .iter()
            .map(|(tick, e)| (self.arrivals[tick], e, self.truths.get(tick)))
    }

    /// Ticks seen: (truths, estimates).
    pub fn ticks_seen(&self) -> (usize, usize) {
        (self.truths.len(), self.estimates.len())
    }
}
