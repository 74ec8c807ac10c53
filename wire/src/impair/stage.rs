//! The impairment stage: any node behind the links it reads, the draws of
//! [`super::NetChannel`] applied on the wall clock by holding samples back,
//! in lockstep by handing them on at once with how [`Late`] they came.

use std::cmp::Reverse;
use std::collections::{BinaryHeap, HashMap, VecDeque};
use std::time::{Duration, Instant};

use super::{Fate, Links, NetChannel};
use crate::keys::Key;
use crate::msg::Tick;
use crate::protocol::{DropReason, Input, Late, Node, Output, Payload, Publication, Subscription};

/// Ticks whose latest arrival a lockstep stage remembers: a node answers a
/// tick within a few of its inputs.
const LATE_TICKS: usize = 8;

/// A node behind the impairment of the links it reads. Each sample on an
/// impaired link draws its fate from the link's stream; a loss or a
/// duplicate is counted under its injected [`DropReason`].
/// - On the wall clock each copy is held for its delay, then handed on.
/// - In lockstep each copy is handed on at once, [`Late`] by its delay (a
///   loss as [`Late::Never`], so the tick's handshake does not wait for it),
///   and what the node publishes for a tick goes out as late as the latest of
///   its inputs of that tick: a command is as late as the views it answers.
pub struct Impaired<N> {
    node: N,
    realtime: bool,
    channels: HashMap<Key, NetChannel>,
    /// Wall clock: copies not yet due, by (due, order of drawing).
    held: BinaryHeap<Reverse<Held>>,
    drawn: u64,
    /// Lockstep: the latest arrival of each recent tick's inputs.
    latest: VecDeque<(Tick, Duration)>,
    /// Its own counts of losses and duplicates, given before the node's outputs.
    drops: VecDeque<Output>,
}

/// A copy held until it is due.
struct Held {
    due: Instant,
    drawn: u64,
    input: Input,
}

impl PartialEq for Held {
    fn eq(&self, other: &Held) -> bool {
        (self.due, self.drawn) == (other.due, other.drawn)
    }
}

impl Eq for Held {}

impl PartialOrd for Held {
    fn partial_cmp(&self, other: &Held) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for Held {
    fn cmp(&self, other: &Held) -> std::cmp::Ordering {
        (self.due, self.drawn).cmp(&(other.due, other.drawn))
    }
}

impl<N: Node> Impaired<N> {
    /// `node` behind `links`, on the wall clock (`realtime`) or in lockstep.
    pub fn new(node: N, links: &Links, realtime: bool) -> Impaired<N> {
        Impaired {
            channels: links.channels(&node.subscriptions()),
            node,
            realtime,
            held: BinaryHeap::new(),
            drawn: 0,
            latest: VecDeque::with_capacity(LATE_TICKS),
            drops: VecDeque::new(),
        }
    }

    /// The node inside.
    pub fn node(&self) -> &N {
        &self.node
    }

    /// The node inside, for its figures at the end.
    pub fn into_node(self) -> N {
        self.node
    }

    /// Hands the node one copy, noting a lockstep copy's lateness for its tick.
    fn pass(&mut self, now: Instant, key: Key, payload: Payload, late: Late) {
        if let Late::By(by) = late {
            let tick = payload.tick();
            match self.latest.iter_mut().find(|(t, _)| *t == tick) {
                Some((_, d)) => *d = (*d).max(by),
                None => {
                    if self.latest.len() == LATE_TICKS {
                        self.latest.pop_front();
                    }
                    self.latest.push_back((tick, by));
                }
            }
        }
        self.node.handle(now, Input::Sample { key, payload, late });
    }

    /// Hands the node the held copies due by `now`.
    fn release(&mut self, now: Instant) {
        while self.held.peek().is_some_and(|Reverse(h)| h.due <= now) {
            let Reverse(held) = self.held.pop().expect("peeked");
            self.node.handle(now, held.input);
        }
    }

    /// How late the node's outputs of `tick` go out.
    fn late_of(&self, tick: Tick) -> Late {
        self.latest
            .iter()
            .find(|(t, _)| *t == tick)
            .map_or(Late::OnTime, |(_, d)| Late::By(*d))
    }
}

impl<N: Node> Node for Impaired<N> {
    fn subscriptions(&self) -> Vec<Subscription> {
        self.node.subscriptions()
    }

    fn publications(&self) -> Vec<Publication> {
        self.node.publications()
    }

    fn start(&mut self, now: Instant) {
        self.node.start(now);
    }

    fn handle(&mut self, now: Instant, input: Input) {
        let Input::Sample { key, payload, late } = input else {
            return self.node.handle(now, input);
        };
        // What a sample says of its lateness means something in lockstep only.
        let late = if self.realtime { Late::OnTime } else { late };
        let Some(fate) = self.channels.get_mut(&key).map(NetChannel::fate) else {
            return self.pass(now, key, payload, late);
        };
        let reason = match fate {
            Fate::Lost => Some(DropReason::InjectedLoss),
            Fate::Twice(..) => Some(DropReason::InjectedDuplicate),
            Fate::Once(_) => None,
        };
        if let Some(reason) = reason {
            self.drops.push_back(Output::Drop {
                reason,
                detail: format!("{} of tick {}", key.relative(), payload.tick()),
            });
        }
        let mut delays: Vec<Duration> = fate.delays().map(Duration::from_secs_f64).collect();
        delays.sort();
        if self.realtime {
            for delay in delays {
                self.drawn += 1;
                self.held.push(Reverse(Held {
                    due: now + delay,
                    drawn: self.drawn,
                    input: Input::Sample {
                        key: key.clone(),
                        payload: payload.clone(),
                        late,
                    },
                }));
            }
            self.release(now);
        } else if delays.is_empty() {
            self.pass(now, key, payload, Late::Never);
        } else {
            for delay in delays {
                self.pass(now, key.clone(), payload.clone(), late.after(delay));
            }
        }
    }

    fn handle_timeout(&mut self, now: Instant) {
        self.release(now);
        if self.node.poll_timeout().is_some_and(|t| t <= now) {
            self.node.handle_timeout(now);
        }
    }

    fn poll_timeout(&self) -> Option<Instant> {
        let held = self.held.peek().map(|Reverse(h)| h.due);
        [self.node.poll_timeout(), held].into_iter().flatten().min()
    }

    fn poll_output(&mut self) -> Option<Output> {
        if let Some(drop) = self.drops.pop_front() {
            return Some(drop);
        }
        let mut out = self.node.poll_output()?;
        if let Output::Publish { payload, late, .. } = &mut out
            && !self.realtime
        {
            *late = (*late).max(self.late_of(payload.tick()));
        }
        Some(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Twist;
    use crate::impair::Impairment;
    use crate::keys::Selector;
    use crate::msg::{Clock, Command, Wheels};

    /// Reads robot 1's commands and the clock; answers each command with
    /// wheels of its tick; keeps what it was handed.
    #[derive(Default)]
    struct Probe {
        got: Vec<(Key, Tick, Late, Instant)>,
        out: VecDeque<Output>,
    }

    impl Node for Probe {
        fn subscriptions(&self) -> Vec<Subscription> {
            [Key::Cmd(1), Key::Clock]
                .map(|key| Subscription {
                    selector: Selector::Key(key),
                    newest_only: false,
                })
                .to_vec()
        }
        fn publications(&self) -> Vec<Publication> {
            Vec::new()
        }
        fn start(&mut self, _: Instant) {}
        fn handle(&mut self, now: Instant, input: Input) {
            let Input::Sample { key, payload, late } = input else {
                return;
            };
            let tick = payload.tick();
            self.got.push((key.clone(), tick, late, now));
            if key == Key::Cmd(1) {
                let wheels = Wheels {
                    tick,
                    robot: 1,
                    twist: Twist::ZERO,
                    stopped: false,
                    from_substep: 0,
                    guard: Default::default(),
                };
                self.out
                    .push_back(Output::publish(Key::Wheels(1), Payload::Wheels(wheels)));
            }
        }
        fn handle_timeout(&mut self, _: Instant) {}
        fn poll_timeout(&self) -> Option<Instant> {
            None
        }
        fn poll_output(&mut self) -> Option<Output> {
            self.out.pop_front()
        }
    }

    fn command(tick: Tick) -> Input {
        let c = Command {
            tick,
            seq: tick + 1,
            robot: 1,
            twist: Twist::ZERO,
            term: 1,
        };
        Input::sample(Key::Cmd(1), Payload::Command(c))
    }

    fn late_command(tick: Tick, late: Late) -> Input {
        let Input::Sample { key, payload, .. } = command(tick) else {
            unreachable!("a sample");
        };
        Input::Sample { key, payload, late }
    }

    fn clock(tick: Tick) -> Input {
        let c = Clock {
            tick,
            time: tick as f64,
        };
        Input::sample(Key::Clock, Payload::Clock(c))
    }

    fn probe(imp: Impairment, realtime: bool) -> Impaired<Probe> {
        let links = Links::new(9).with(Key::Cmd(1), imp);
        Impaired::new(Probe::default(), &links, realtime)
    }

    fn outputs<N: Node>(n: &mut N) -> Vec<Output> {
        std::iter::from_fn(|| n.poll_output()).collect()
    }

    const MS: Duration = Duration::from_millis(1);

    #[test]
    fn lockstep_hands_a_copy_on_at_once_and_its_tick_goes_out_as_late() {
        let delay = Impairment {
            delay: 0.02,
            ..Impairment::default()
        };
        let mut n = probe(delay, false);
        let t0 = Instant::now();
        n.handle(t0, clock(3));
        n.handle(t0, command(3));
        let got: Vec<Late> = n.node().got.iter().map(|g| g.2).collect();
        assert_eq!(
            got,
            [Late::OnTime, Late::By(20 * MS)],
            "the clock is not impaired"
        );
        let [Output::Publish { late, .. }] = outputs(&mut n)[..] else {
            panic!("one answer");
        };
        assert_eq!(
            late,
            Late::By(20 * MS),
            "the answer is as late as the command"
        );
        // A sample late already comes later still.
        n.handle(t0, late_command(4, Late::By(5 * MS)));
        assert_eq!(n.node().got[2].2, Late::By(25 * MS));
        assert_eq!(n.poll_timeout(), None, "lockstep holds nothing");
    }

    #[test]
    fn a_loss_is_counted_and_comes_as_never_in_lockstep_and_not_at_all_on_the_wall_clock() {
        let lost = Impairment {
            loss: 1.0,
            ..Impairment::default()
        };
        for realtime in [false, true] {
            let mut n = probe(lost, realtime);
            n.handle(Instant::now(), command(0));
            let reasons: Vec<_> = outputs(&mut n)
                .iter()
                .filter_map(Output::drop_reason)
                .collect();
            assert_eq!(reasons, [DropReason::InjectedLoss]);
            let got: Vec<Late> = n.node().got.iter().map(|g| g.2).collect();
            let expected: &[Late] = if realtime { &[] } else { &[Late::Never] };
            assert_eq!(got, expected, "realtime {realtime}");
        }
    }

    #[test]
    fn the_wall_clock_holds_each_copy_for_its_delay_and_hands_it_on_on_time() {
        let delay = Impairment {
            delay: 0.02,
            ..Impairment::default()
        };
        let mut n = probe(delay, true);
        let t0 = Instant::now();
        n.handle(t0, late_command(0, Late::By(MS)));
        assert!(n.node().got.is_empty());
        assert_eq!(n.poll_timeout(), Some(t0 + 20 * MS));
        n.handle_timeout(t0 + 19 * MS);
        assert!(n.node().got.is_empty());
        n.handle_timeout(t0 + 20 * MS);
        let got = &n.node().got;
        assert_eq!(got.len(), 1);
        assert_eq!(
            (got[0].2, got[0].3),
            (Late::OnTime, t0 + 20 * MS),
            "a lateness means nothing on the wall clock"
        );
        assert_eq!(n.poll_timeout(), None);
    }

    #[test]
    fn lockstep_and_the_wall_clock_draw_the_same_fates() {
        let imp = Impairment {
            delay: 0.01,
            jitter: 0.008,
            loss: 0.2,
            duplicate: 0.2,
        };
        let t0 = Instant::now();
        let run = |realtime: bool| {
            let mut n = probe(imp, realtime);
            let mut drops = Vec::new();
            for k in 0..300 {
                n.handle(t0, command(k));
                drops.extend(outputs(&mut n).iter().filter_map(Output::drop_reason));
            }
            while let Some(due) = n.poll_timeout() {
                n.handle_timeout(due);
            }
            let mut delivered: Vec<(Tick, Duration)> = n
                .node()
                .got
                .iter()
                .filter_map(|(_, tick, late, at)| match (realtime, late) {
                    (true, _) => Some((*tick, *at - t0)),
                    (false, Late::By(d)) => Some((*tick, *d)),
                    (false, Late::OnTime) => Some((*tick, Duration::ZERO)),
                    (false, Late::Never) => None,
                })
                .collect();
            delivered.sort();
            (drops, delivered)
        };
        let (lockstep, realtime) = (run(false), run(true));
        assert_eq!(lockstep.0, realtime.0, "the same losses and duplicates");
        assert_eq!(lockstep.1.len(), realtime.1.len());
        for ((k, d), (j, e)) in lockstep.1.iter().zip(&realtime.1) {
            assert_eq!(k, j);
            // The wall clock's copy is due at the same delay, to the nanosecond's rounding.
            assert!(
                d.abs_diff(*e) < Duration::from_micros(1),
                "tick {k}: {d:?} vs {e:?}"
            );
        }
        let lost = lockstep
            .0
            .iter()
            .filter(|r| **r == DropReason::InjectedLoss)
            .count();
        assert!((40..=80).contains(&lost), "{lost} of 300 lost at 20%");
    }
}
