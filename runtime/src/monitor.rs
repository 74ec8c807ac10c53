//! The monitor of `formation run`: it listens to the ground truth and the
//! estimates of every leader node, shows a live status line, and hands the
//! ticks it saw to the same trace recording and metrics as the offline simulator.

use std::collections::BTreeMap;
use std::io::{IsTerminal, Write};
use std::time::Duration;

use formation_leader::ControllerKind;
use formation_sim::{Scenario, Trace};
use formation_wire::keys::{Key, Role, Selector, Who};
use formation_wire::msg::{Estimate, RobotId, Tick, Truth};
use formation_wire::pool::PooledVec;
use formation_wire::protocol::{DropReason, Payload};
use formation_wire::tree::Tree;
use tokio::sync::watch;
use tokio::time::Instant;

use crate::bus::Bus;
use crate::error::Result;

/// How many samples wait for the monitor before new ones are lost (counted
/// as [`DropReason::Overflow`]): lockstep holds a few ticks at most, a
/// tick is the truth, an estimate per leader node and the clock.
const QUEUE: usize = 65_536;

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

/// A tick not yet recorded: what has come of it.
#[derive(Default)]
struct Pending {
    truth: Option<Truth>,
    /// Every leader node's estimate so far as one, followers in id order once complete.
    estimate: Option<Estimate>,
    /// How many leader nodes' estimates it has had.
    parts: usize,
    arrival: Option<Instant>,
}

/// A tick whose estimate is still missing is given up (recorded as it is)
/// once a tick this much later is complete: a lost sample (realtime) must
/// not hold the ticks after it, nor the memory they take.
const GIVE_UP_AFTER: Tick = 100;

/// One tick as the monitor heard it: when its estimate came, the estimate and the truth.
type Heard = (Instant, Estimate, Option<Truth>);

/// What the monitor saw of a run: its trace, recorded as ticks complete, in
/// order, so that memory does not grow with the run unless the series is kept.
pub struct Monitor {
    trace: Trace,
    nodes: usize,
    pending: BTreeMap<Tick, Pending>,
    /// The last tick recorded; older samples come too late.
    recorded: Option<Tick>,
    /// Ticks that have had every leader node's estimate.
    complete: u64,
    /// Ticks with a truth, and with an estimate.
    seen: (usize, usize),
    /// Kept when asked (the fault campaign times faults against them):
    /// each tick's arrival, estimate and truth.
    series: Option<BTreeMap<Tick, Heard>>,
    /// Each robot's parent: whose leader node an estimate is from.
    tree: Tree,
    /// The highest term heard from each parent's leader.
    terms: BTreeMap<RobotId, u64>,
    /// Each time a parent's leader term rose after the first.
    takeovers: Vec<Takeover>,
    /// Estimates of a term below one heard from the same parent: not used.
    old_term_estimates: u64,
}

/// A leader of a higher term than the last heard, seen by the monitor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Takeover {
    /// When its first estimate came.
    pub at: Instant,
    /// The parent it leads.
    pub parent: RobotId,
    /// The tick of that estimate.
    pub tick: Tick,
    /// Its term.
    pub term: u64,
}

impl Monitor {
    /// Collects until the sim's end-of-run clock and every estimate up to it
    /// have come, or `grace` after that clock, or `stop` fires. With `status`,
    /// a live status line goes to stderr when it is a terminal. With `keep`,
    /// the trace keeps every sample and [`Monitor::ticks`] every tick
    /// (`--out`, the fault campaign); else it keeps only the metrics' sums.
    #[allow(clippy::too_many_arguments)]
    pub async fn collect(
        bus: &Bus,
        s: &Scenario,
        run: (ControllerKind, u64),
        keep: bool,
        grace: Duration,
        status: bool,
        mut stop: watch::Receiver<bool>,
    ) -> Result<Monitor> {
        let mut tap = bus.tap(&Monitor::READS, QUEUE).await?;
        let _alive = bus.alive(&Who::new(Role::Monitor, 0)).await?;
        let mut m = Monitor::new(s, run, keep);
        let ticks = s.ticks();
        let mut ended: Option<Instant> = None;
        let status = status && std::io::stderr().is_terminal();
        let mut last_status = Instant::now();
        loop {
            let wake = ended.map(|t| t + grace);
            tokio::select! {
                heard = tap.recv() => {
                    let Some(heard) = heard else { break };
                    match bus.decode_heard(&heard) {
                        Some((_, Payload::Truth(t))) => m.add_truth(t),
                        Some((_, Payload::Estimate(e))) => {
                            if status && last_status.elapsed() > Duration::from_millis(200) {
                                last_status = Instant::now();
                                m.status_line(&e, s);
                            }
                            m.add_estimate(e);
                        }
                        Some((_, Payload::Clock(c))) if c.tick >= ticks => {
                            ended.get_or_insert_with(Instant::now);
                        }
                        _ => {}
                    }
                }
                _ = async { match wake { Some(w) => tokio::time::sleep_until(w).await, None => std::future::pending().await } } => break,
                _ = stop.changed() => break,
            }
            m.record_ready();
            let complete = m.complete >= ticks && m.seen.0 as u64 >= ticks;
            if ended.is_some() && complete {
                break;
            }
        }
        if status {
            eprint!("\r{:100}\r", "");
        }
        for (key, n) in tap.lost() {
            for _ in 0..n {
                bus.drop(
                    DropReason::Overflow,
                    &format!("the monitor's queue was full: {key}"),
                );
            }
        }
        m.record_the_rest();
        Ok(m)
    }

    fn new(s: &Scenario, (controller, seed): (ControllerKind, u64), keep: bool) -> Monitor {
        Monitor {
            trace: if keep {
                Trace::new(s, controller, seed)
            } else {
                Trace::streaming(s, controller, seed)
            },
            nodes: s.tree().parents().count(),
            pending: BTreeMap::new(),
            recorded: None,
            complete: 0,
            seen: (0, 0),
            series: keep.then(BTreeMap::new),
            tree: s.tree(),
            terms: BTreeMap::new(),
            takeovers: Vec::new(),
            old_term_estimates: 0,
        }
    }

    /// What is left at the end: every tick with a truth and an estimate, in order.
    fn record_the_rest(&mut self) {
        while let Some((tick, p)) = self.pending.pop_first() {
            self.record(tick, p);
        }
    }

    /// Whether samples of `tick` come too late: it is recorded already.
    fn too_late(&self, tick: Tick) -> bool {
        self.recorded.is_some_and(|r| tick <= r)
    }

    fn add_truth(&mut self, t: Truth) {
        if self.too_late(t.tick) {
            return;
        }
        let p = self.pending.entry(t.tick).or_default();
        if p.truth.is_none() {
            self.seen.0 += 1;
        }
        p.truth = Some(t);
    }

    /// One leader node's estimate of a tick, joined to the others'.
    fn add_estimate(&mut self, e: Estimate) {
        if self.too_late(e.tick) {
            return;
        }
        if let Some(f) = e.followers.first() {
            let parent = self.tree.parent(f.robot);
            let heard = self.terms.entry(parent).or_insert(e.term);
            if e.term < *heard {
                self.old_term_estimates += 1;
                return;
            }
            if e.term > *heard {
                *heard = e.term;
                self.takeovers.push(Takeover {
                    at: Instant::now(),
                    parent,
                    tick: e.tick,
                    term: e.term,
                });
            }
        }
        let nodes = self.nodes;
        let p = self.pending.entry(e.tick).or_default();
        p.arrival = Some(Instant::now());
        p.parts += 1;
        // The joined estimate is the followers' beliefs; each node's term,
        // seq and frame are its own and stay in its part.
        let joined = p.estimate.get_or_insert_with(|| Estimate {
            tick: e.tick,
            term: e.term,
            followers: PooledVec::new(),
            ..Estimate::default()
        });
        joined.followers.extend_from_slice(&e.followers);
        let complete = p.parts == nodes;
        if complete {
            joined.followers.sort_by_key(|f| f.robot);
        }
        let first = p.parts == 1;
        self.seen.1 += usize::from(first);
        self.complete += u64::from(complete);
    }

    /// Records the ticks at the front that are complete, and gives up on
    /// those a much later complete tick has overtaken.
    fn record_ready(&mut self) {
        while let Some((&tick, p)) = self.pending.first_key_value() {
            let whole = p.truth.is_some() && p.parts == self.nodes;
            let overtaken = self
                .pending
                .range(tick + GIVE_UP_AFTER..)
                .any(|(_, later)| later.truth.is_some() && later.parts == self.nodes);
            if !(whole || overtaken) {
                return;
            }
            let p = self.pending.remove(&tick).expect("the first entry");
            self.record(tick, p);
        }
    }

    /// Tick `tick` into the trace (when it has a truth and an estimate) and the series.
    fn record(&mut self, tick: Tick, p: Pending) {
        self.recorded = Some(tick);
        if let (Some(truth), Some(e)) = (&p.truth, &p.estimate) {
            self.trace.record(truth, std::slice::from_ref(e));
        }
        if let (Some(series), Some(e), Some(at)) = (&mut self.series, p.estimate, p.arrival) {
            series.insert(tick, (at, e, p.truth));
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
                .pending
                .get(&e.tick)
                .and_then(|p| p.truth.as_ref())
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
    pub fn trace(&self) -> &Trace {
        &self.trace
    }

    /// Every tick with an estimate: its arrival, the estimate and the truth,
    /// if it came; none unless the monitor was asked to keep them.
    pub fn ticks(&self) -> impl Iterator<Item = (Instant, &Estimate, Option<&Truth>)> {
        self.series
            .iter()
            .flatten()
            .map(|(_, (at, e, truth))| (*at, e, truth.as_ref()))
    }

    /// Ticks seen: (truths, estimates).
    pub fn ticks_seen(&self) -> (usize, usize) {
        self.seen
    }

    /// Each rise of a leader's term after its first: a standby taking over.
    pub fn takeovers(&self) -> &[Takeover] {
        &self.takeovers
    }

    /// Estimates left out for a term below one heard (a replaced leader's).
    pub fn old_term_estimates(&self) -> u64 {
        self.old_term_estimates
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use formation_sim::{OfflineBus, RunMetrics};

    /// A chain's ticks as the offline bus publishes them: truth and one
    /// estimate per leader node.
    fn ticks(s: &Scenario) -> Vec<(Truth, Vec<Estimate>)> {
        let mut bus = OfflineBus::new(s, ControllerKind::Switching, 2);
        (0..s.ticks())
            .map(|_| {
                let mut tick = None;
                bus.step(|t| tick = Some((t.truth.clone().unwrap(), t.estimates.clone())));
                tick.unwrap()
            })
            .collect()
    }

    #[test]
    fn ticks_out_of_order_and_in_parts_give_the_offline_metrics_and_keep_nothing() {
        let mut s = Scenario::load("chain-3").unwrap();
        s.duration = 300.0 * s.tc;
        let offline = RunMetrics::of(&formation_sim::run(&s, ControllerKind::Switching, 2));
        let mut m = Monitor::new(&s, (ControllerKind::Switching, 2), false);
        let all = ticks(&s);
        // Each tick's truth comes after the next tick's, its estimates in reverse order.
        for k in 0..all.len() {
            if k + 1 < all.len() {
                m.add_truth(all[k + 1].0.clone());
            }
            if k == 0 {
                m.add_truth(all[0].0.clone());
            }
            for e in all[k].1.iter().rev() {
                m.add_estimate(e.clone());
            }
            m.record_ready();
            assert!(
                m.pending.len() <= 2,
                "tick {k}: {} pending",
                m.pending.len()
            );
        }
        // A late copy of a recorded tick changes nothing.
        m.add_estimate(all[5].1[0].clone());
        m.record_the_rest();
        assert_eq!(RunMetrics::of(m.trace()), offline);
        assert_eq!(m.trace().ticks, s.ticks());
        assert!(m.trace().followers.iter().all(Vec::is_empty));
        assert_eq!(m.ticks().count(), 0);
    }

    #[test]
    fn a_tick_that_never_completes_is_given_up_once_overtaken() {
        let mut s = Scenario::paper();
        s.duration = 300.0 * s.tc;
        let mut m = Monitor::new(&s, (ControllerKind::Switching, 2), true);
        for (k, (truth, estimates)) in ticks(&s).into_iter().enumerate() {
            m.add_truth(truth);
            // Tick 10's estimate is lost.
            if k != 10 {
                estimates.into_iter().for_each(|e| m.add_estimate(e));
            }
            m.record_ready();
        }
        assert!(m.pending.len() as Tick <= GIVE_UP_AFTER + 1);
        m.record_the_rest();
        assert_eq!(m.trace().ticks, s.ticks() - 1);
        assert_eq!(m.ticks().count() as Tick, s.ticks() - 1);
    }
}
