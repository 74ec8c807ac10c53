//! The ticks of a run assembled from what an observer hears of it, sans IO:
//! the truth and each leader node's estimate of a tick in any order, joined and
//! recorded into a [`Trace`] once complete (or overtaken), with the time each
//! came given as input. The runtime's monitor feeds it from the network.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use formation_leader::pairs::ControllerKind;
use formation_wire::msg::{Estimate, RobotId, Tick, Truth};
use formation_wire::pool::PooledVec;
use formation_wire::tree::Tree;

use crate::scenario::Scenario;
use crate::trace::Trace;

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

/// What an observer heard of a run: its trace, recorded as ticks complete, in
/// order, so that memory does not grow with the run unless the series is kept.
pub struct TickAssembly {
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
    /// Ticks the run takes.
    ticks: Tick,
    /// When the sim's end-of-run clock came.
    ended: Option<Instant>,
}

/// A leader of a higher term than the last heard, as an observer heard it.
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

impl TickAssembly {
    /// An empty assembly of a run of `s` under `controller` with `seed`. With
    /// `keep`, the trace keeps every sample and [`TickAssembly::ticks`] every
    /// tick; else only the metrics' sums.
    pub fn new(
        s: &Scenario,
        (controller, seed): (ControllerKind, u64),
        keep: bool,
    ) -> TickAssembly {
        TickAssembly {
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
            ticks: s.ticks(),
            ended: None,
        }
    }

    /// What is left at the end: every tick with a truth and an estimate, in order.
    pub fn record_the_rest(&mut self) {
        while let Some((tick, p)) = self.pending.pop_first() {
            self.record(tick, p);
        }
    }

    /// Whether samples of `tick` come too late: it is recorded already.
    pub fn too_late(&self, tick: Tick) -> bool {
        self.recorded.is_some_and(|r| tick <= r)
    }

    /// The truth of a tick.
    pub fn add_truth(&mut self, t: Truth) {
        if self.too_late(t.tick) {
            return;
        }
        let p = self.pending.entry(t.tick).or_default();
        if p.truth.is_none() {
            self.seen.0 += 1;
        }
        p.truth = Some(t);
    }

    /// One leader node's estimate of a tick, come at `now`, joined to the others'.
    pub fn add_estimate(&mut self, e: Estimate, now: Instant) {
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
                    at: now,
                    parent,
                    tick: e.tick,
                    term: e.term,
                });
            }
        }
        let nodes = self.nodes;
        let p = self.pending.entry(e.tick).or_default();
        p.arrival = Some(now);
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
    pub fn record_ready(&mut self) {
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

    /// The sim's clock of `tick`, come at `now`: the first past the run's last
    /// tick is its end.
    pub fn add_clock(&mut self, tick: Tick, now: Instant) {
        if tick >= self.ticks {
            self.ended.get_or_insert(now);
        }
    }

    /// Whether the run is over for an observer: its end clock came and every
    /// tick has had its truth and every leader node's estimate.
    pub fn is_done(&self) -> bool {
        self.ended.is_some() && self.complete >= self.ticks && self.seen.0 as u64 >= self.ticks
    }

    /// When to stop waiting for the ticks still missing: `grace` after the end
    /// clock (none before it came).
    pub fn give_up_at(&self, grace: Duration) -> Option<Instant> {
        self.ended.map(|t| t + grace)
    }

    /// The truth of `tick`, if it came and is not recorded yet.
    pub fn pending_truth(&self, tick: Tick) -> Option<&Truth> {
        self.pending.get(&tick).and_then(|p| p.truth.as_ref())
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
    use crate::offline::OfflineBus;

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
        let mut s = crate::registry::load("chain-3").unwrap();
        s.duration = 300.0 * s.tc;
        let offline = crate::offline::run(&s, ControllerKind::Switching, 2).metrics();
        let at = Instant::now();
        let mut m = TickAssembly::new(&s, (ControllerKind::Switching, 2), false);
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
                m.add_estimate(e.clone(), at);
            }
            m.record_ready();
            assert!(
                m.pending.len() <= 2,
                "tick {k}: {} pending",
                m.pending.len()
            );
        }
        // A late copy of a recorded tick changes nothing.
        m.add_estimate(all[5].1[0].clone(), at);
        m.record_the_rest();
        assert_eq!(m.trace().metrics(), offline);
        assert_eq!(m.trace().ticks, s.ticks());
        assert!(m.trace().followers.iter().all(Vec::is_empty));
        assert_eq!(m.ticks().count(), 0);
    }

    #[test]
    fn a_tick_that_never_completes_is_given_up_once_overtaken() {
        let mut s = Scenario::paper();
        s.duration = 300.0 * s.tc;
        let at = Instant::now();
        let mut m = TickAssembly::new(&s, (ControllerKind::Switching, 2), true);
        for (k, (truth, estimates)) in ticks(&s).into_iter().enumerate() {
            m.add_truth(truth);
            // Tick 10's estimate is lost.
            if k != 10 {
                estimates.into_iter().for_each(|e| m.add_estimate(e, at));
            }
            m.record_ready();
        }
        assert!(m.pending.len() as Tick <= GIVE_UP_AFTER + 1);
        m.record_the_rest();
        assert_eq!(m.trace().ticks, s.ticks() - 1);
        assert_eq!(m.ticks().count() as Tick, s.ticks() - 1);
    }

    #[test]
    fn the_run_is_done_at_its_end_clock_once_every_tick_is_in() {
        let mut s = Scenario::paper();
        s.duration = 20.0 * s.tc;
        let at = Instant::now();
        let grace = Duration::from_secs(10);
        let mut m = TickAssembly::new(&s, (ControllerKind::Switching, 2), false);
        let all = ticks(&s);
        let (last, rest) = all.split_last().unwrap();
        for (truth, estimates) in rest {
            m.add_truth(truth.clone());
            estimates.iter().for_each(|e| m.add_estimate(e.clone(), at));
            m.add_clock(truth.tick, at);
        }
        m.add_truth(last.0.clone());
        assert!(!m.is_done() && m.give_up_at(grace).is_none());
        // The end clock before the last tick's estimate: not done, but the wait has an end.
        let end = at + Duration::from_millis(5);
        m.add_clock(s.ticks(), end);
        assert!(!m.is_done());
        assert_eq!(m.give_up_at(grace), Some(end + grace));
        last.1.iter().for_each(|e| m.add_estimate(e.clone(), at));
        assert!(m.is_done());
        // A second end clock does not move the deadline.
        m.add_clock(s.ticks(), end + grace);
        assert_eq!(m.give_up_at(grace), Some(end + grace));
    }
}
