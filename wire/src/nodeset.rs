//! Many nodes behind one driver and one session ([`NodeSet`], itself a
//! [`Node`]), so that a 100-robot fleet is a handful of sessions, not a
//! hundred; what one of its nodes publishes and another reads it hands over
//! itself, and the fleet looks the same from outside.

use std::collections::{HashMap, VecDeque};
use std::time::Instant;

use foldhash::fast::FixedState;

use crate::keys::{Key, Selector, Who};
use crate::protocol::{Input, Node, Output, Publication, Subscription};

/// Several nodes driven as one. A driver asks for the next timeout and the
/// next output after every event, so both cost O(1) here, not O(nodes): each
/// node's timeout is kept and their earliest cached, and only the nodes an
/// event touched are asked for outputs.
pub struct NodeSet<N> {
    nodes: Vec<N>,
    done: Vec<bool>,
    done_count: usize,
    /// The nodes that read each single key. Looked up for every sample:
    /// foldhash, not SipHash (the keys are the fleet's own, not an attacker's).
    by_key: HashMap<Key, Vec<usize>, FixedState>,
    /// Wildcard subscriptions, and whose.
    wide: Vec<(Selector, usize)>,
    /// Each node's `poll_timeout`, as of the last call into it.
    timeouts: Vec<Option<Instant>>,
    /// The earliest of `timeouts`.
    earliest: Option<Instant>,
    /// Nodes called since their outputs were last drained.
    touched: Vec<usize>,
    is_touched: Vec<bool>,
    /// The place in `touched` whose outputs are taken next.
    cursor: usize,
    /// The set's own `Done` has been given.
    finished: bool,
    /// The recipients of the input at hand, kept to spare an allocation per sample.
    to: Vec<usize>,
    /// Samples one node published that others read, and presence one node
    /// gave, with who gave it: delivered to the others before the set goes quiet.
    looped: VecDeque<(Input, usize)>,
    /// Who each node said it is when it got ready.
    whos: Vec<Option<Who>>,
    /// The time of the last call in: looped inputs are due from then.
    now: Option<Instant>,
}

impl<N: Node> NodeSet<N> {
    /// The set of `nodes`, which keep their order.
    pub fn new(nodes: Vec<N>) -> NodeSet<N> {
        let mut by_key: HashMap<Key, Vec<usize>, FixedState> = HashMap::default();
        let mut wide = Vec::new();
        for (i, node) in nodes.iter().enumerate() {
            for sub in node.subscriptions() {
                match sub.selector {
                    Selector::Key(key) => by_key.entry(key).or_default().push(i),
                    selector => wide.push((selector, i)),
                }
            }
        }
        let n = nodes.len();
        NodeSet {
            done: vec![false; n],
            done_count: 0,
            nodes,
            by_key,
            wide,
            timeouts: vec![None; n],
            earliest: None,
            touched: Vec::new(),
            is_touched: vec![false; n],
            cursor: 0,
            finished: false,
            to: Vec::new(),
            looped: VecDeque::new(),
            whos: vec![None; n],
            now: None,
        }
    }

    /// Whether some node of the set reads `key`.
    fn read_here(&self, key: &Key) -> bool {
        self.by_key.contains_key(key) || self.wide.iter().any(|(s, _)| s.matches(key))
    }

    /// Delivers one looped input, at `now`, to its readers but the node it came from.
    fn deliver_looped(&mut self, now: Instant, input: Input, from: usize) {
        let mut to = std::mem::take(&mut self.to);
        self.recipients(&input, &mut to);
        to.retain(|i| *i != from);
        for &i in &to {
            self.nodes[i].handle(now, input.clone());
            self.touch(i);
        }
        self.to = to;
    }

    /// After a call into node `i`: its outputs are to be drained, its timeout re-read.
    fn touch(&mut self, i: usize) {
        if !self.is_touched[i] {
            self.is_touched[i] = true;
            self.touched.push(i);
        }
        let new = if self.done[i] {
            None
        } else {
            self.nodes[i].poll_timeout()
        };
        let old = std::mem::replace(&mut self.timeouts[i], new);
        match (new, self.earliest) {
            (Some(t), Some(e)) if t < e => self.earliest = Some(t),
            (Some(t), None) => self.earliest = Some(t),
            // It held the earliest, and that moved on: find the next one.
            _ if old.is_some() && old == self.earliest && new != old => {
                self.earliest = self.timeouts.iter().flatten().min().copied();
            }
            _ => {}
        }
    }

    /// The nodes, to read their figures at the end.
    pub fn into_nodes(self) -> Vec<N> {
        self.nodes
    }

    /// The live nodes that read `input`, in node order, into `to`.
    fn recipients(&self, input: &Input, to: &mut Vec<usize>) {
        to.clear();
        match input {
            Input::Sample { key, .. } => {
                to.extend(self.by_key.get(key).into_iter().flatten());
                to.extend(
                    self.wide
                        .iter()
                        .filter(|(selector, _)| selector.matches(key))
                        .map(|(_, i)| *i),
                );
                to.sort_unstable();
                to.dedup();
            }
            Input::Presence { .. } | Input::Drive(_) => to.extend(0..self.nodes.len()),
        }
        to.retain(|i| !self.done[*i]);
    }
}

impl<N: Node> Node for NodeSet<N> {
    fn subscriptions(&self) -> Vec<Subscription> {
        let mut union: Vec<Subscription> = Vec::new();
        for sub in self.nodes.iter().flat_map(Node::subscriptions) {
            match union.iter_mut().find(|s| s.selector == sub.selector) {
                // Keep-newest only if every node that reads the key wants it so.
                Some(s) => s.newest_only &= sub.newest_only,
                None => union.push(sub),
            }
        }
        union
    }

    fn publications(&self) -> Vec<Publication> {
        let mut union: Vec<Publication> = Vec::new();
        for p in self.nodes.iter().flat_map(Node::publications) {
            match union.iter_mut().find(|u| u.key == p.key) {
                Some(u) => u.must_arrive |= p.must_arrive,
                None => union.push(p),
            }
        }
        for p in &mut union {
            p.looped_back |= self.read_here(&p.key);
        }
        union
    }

    fn start(&mut self, now: Instant) {
        self.now = Some(now);
        for i in 0..self.nodes.len() {
            self.nodes[i].start(now);
            self.touch(i);
        }
    }

    fn handle(&mut self, now: Instant, input: Input) {
        self.now = Some(now);
        let mut to = std::mem::take(&mut self.to);
        self.recipients(&input, &mut to);
        if let Some((&last, rest)) = to.split_last() {
            for &i in rest {
                self.nodes[i].handle(now, input.clone());
                self.touch(i);
            }
            self.nodes[last].handle(now, input);
            self.touch(last);
        }
        self.to = to;
    }

    fn handle_timeout(&mut self, now: Instant) {
        self.now = Some(now);
        // What the nodes said to each other so far is heard first.
        for _ in 0..self.looped.len() {
            let (input, from) = self.looped.pop_front().expect("counted");
            self.deliver_looped(now, input, from);
        }
        if self.earliest.is_none_or(|t| t > now) {
            return;
        }
        let due: Vec<usize> = (0..self.nodes.len())
            .filter(|&i| self.timeouts[i].is_some_and(|t| t <= now))
            .collect();
        for i in due {
            self.nodes[i].handle_timeout(now);
            self.touch(i);
        }
    }

    fn poll_timeout(&self) -> Option<Instant> {
        // Looped inputs are due from the call that made them.
        let looped = self.now.filter(|_| !self.looped.is_empty());
        [self.earliest, looped].into_iter().flatten().min()
    }

    fn poll_output(&mut self) -> Option<Output> {
        if self.cursor == 0 {
            // Outputs come out in node order, whatever order the nodes were called in.
            self.touched.sort_unstable();
        }
        while let Some(&i) = self.touched.get(self.cursor) {
            match self.nodes[i].poll_output().filter(|_| !self.done[i]) {
                Some(Output::Done) => {
                    self.done[i] = true;
                    self.done_count += 1;
                    self.touch(i);
                    if let Some(who) = self.whos[i].clone() {
                        self.looped
                            .push_back((Input::Presence { who, up: false }, i));
                    }
                }
                Some(out) => {
                    match &out {
                        Output::Publish { key, payload, late } if self.read_here(key) => {
                            let sample = Input::Sample {
                                key: key.clone(),
                                payload: payload.clone(),
                                late: *late,
                            };
                            self.looped.push_back((sample, i));
                        }
                        Output::Ready(who) => {
                            self.whos[i] = Some(who.clone());
                            let up = Input::Presence {
                                who: who.clone(),
                                up: true,
                            };
                            self.looped.push_back((up, i));
                        }
                        Output::Withdraw(who) => {
                            if self.whos[i].as_ref() == Some(who) {
                                self.whos[i] = None;
                            }
                            let down = Input::Presence {
                                who: who.clone(),
                                up: false,
                            };
                            self.looped.push_back((down, i));
                        }
                        _ => {}
                    }
                    return Some(out);
                }
                None => self.cursor += 1,
            }
        }
        for &i in &self.touched {
            self.is_touched[i] = false;
        }
        self.touched.clear();
        self.cursor = 0;
        if self.done_count == self.nodes.len() && !self.finished {
            self.finished = true;
            return Some(Output::Done);
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::keys::Who;
    use crate::msg::Clock;
    use crate::protocol::Payload;
    use std::time::Duration;

    /// Reads its own command key and the clock; says each clock tick on its
    /// key (its wheels unless told); done at tick `until` (2 unless told).
    struct Echo {
        id: u16,
        says: Key,
        until: u64,
        out: Vec<Output>,
        seen: Vec<Key>,
        /// Its timeout, and how many times it came.
        deadline: Option<Instant>,
        woken: u32,
    }

    impl Echo {
        fn new(id: u16) -> Echo {
            Echo {
                id,
                says: Key::Wheels(id),
                until: 2,
                out: Vec::new(),
                seen: Vec::new(),
                deadline: None,
                woken: 0,
            }
        }
    }

    impl Node for Echo {
        fn subscriptions(&self) -> Vec<Subscription> {
            [Selector::Key(Key::Cmd(self.id)), Selector::Key(Key::Clock)]
                .map(|selector| Subscription {
                    selector,
                    newest_only: self.id == 1,
                })
                .to_vec()
        }
        fn publications(&self) -> Vec<Publication> {
            vec![Publication::of(self.says.clone(), false)]
        }
        fn start(&mut self, _: Instant) {
            self.out.push(Output::Ready(Who::robot(self.id)));
        }
        fn handle(&mut self, _: Instant, input: Input) {
            if let Input::Sample { key, payload, .. } = input {
                self.seen.push(key.clone());
                if let (Key::Clock, Payload::Clock(c)) = (key, payload) {
                    self.out.push(Output::publish(
                        self.says.clone(),
                        Payload::Clock(c.clone()),
                    ));
                    if c.tick >= self.until {
                        self.out.push(Output::Done);
                    }
                }
            }
        }
        fn handle_timeout(&mut self, now: Instant) {
            self.woken += 1;
            // A node may be woken late; it then moves its timeout on.
            self.deadline = self.deadline.map(|_| now + Duration::from_millis(100));
        }
        fn poll_timeout(&self) -> Option<Instant> {
            self.deadline
        }
        fn poll_output(&mut self) -> Option<Output> {
            (!self.out.is_empty()).then(|| self.out.remove(0))
        }
    }

    /// As a driver does: every output, and what the set says is due at once
    /// (its nodes' looped inputs) handled, until it is quiet.
    fn drain<N: Node>(set: &mut NodeSet<N>) -> Vec<Output> {
        let mut out = Vec::new();
        loop {
            out.extend(std::iter::from_fn(|| set.poll_output()));
            match set.now.filter(|_| !set.looped.is_empty()) {
                Some(now) => set.handle_timeout(now),
                None => return out,
            }
        }
    }

    fn clock(tick: u64) -> Input {
        Input::sample(Key::Clock, Payload::Clock(Clock { tick, time: 0.0 }))
    }

    #[test]
    fn samples_reach_their_readers_and_the_set_ends_with_its_last_node() {
        let now = Instant::now();
        let mut set = NodeSet::new(vec![Echo::new(1), Echo::new(2)]);
        // One subscription per key, the shared clock once; keep-newest only where all want it.
        let subs = set.subscriptions();
        assert_eq!(subs.len(), 3);
        assert!(
            subs.iter()
                .all(|s| s.newest_only == (s.selector == Selector::Key(Key::Cmd(1))))
        );
        assert_eq!(set.publications().len(), 2);
        set.start(now);
        assert_eq!(
            drain(&mut set),
            vec![Output::Ready(Who::robot(1)), Output::Ready(Who::robot(2))]
        );
        let cmd = Payload::Clock(Clock { tick: 0, time: 0.0 });
        set.handle(now, Input::sample(Key::Cmd(2), cmd));
        set.handle(now, clock(2));
        let out = drain(&mut set);
        // Both answered the clock on their own keys, then the set was done, once.
        let published: Vec<&Key> = out
            .iter()
            .filter_map(|o| match o {
                Output::Publish { key, .. } => Some(key),
                _ => None,
            })
            .collect();
        assert_eq!(published, vec![&Key::Wheels(1), &Key::Wheels(2)]);
        assert_eq!(out.last(), Some(&Output::Done));
        assert_eq!(out.iter().filter(|o| **o == Output::Done).count(), 1);
        assert_eq!(set.poll_output(), None);
        let nodes = set.into_nodes();
        assert_eq!(nodes[0].seen, vec![Key::Clock]);
        assert_eq!(nodes[1].seen, vec![Key::Cmd(2), Key::Clock]);
    }

    /// Node 1 speaks on the key node 2 reads: the set hands it over at once,
    /// and tells the network to take it only to the others.
    #[test]
    fn what_one_node_says_to_another_is_delivered_inside_the_set() {
        let now = Instant::now();
        let mut talker = Echo::new(1);
        talker.says = Key::Cmd(2);
        let mut set = NodeSet::new(vec![talker, Echo::new(2)]);
        let looped: Vec<(Key, bool)> = set
            .publications()
            .into_iter()
            .map(|p| (p.key, p.looped_back))
            .collect();
        assert_eq!(looped, [(Key::Cmd(2), true), (Key::Wheels(2), false)]);
        set.start(now);
        drain(&mut set);
        set.handle(now, clock(1));
        let published: Vec<Key> = drain(&mut set)
            .into_iter()
            .filter_map(|o| match o {
                Output::Publish { key, .. } => Some(key),
                _ => None,
            })
            .collect();
        assert_eq!(published, [Key::Cmd(2), Key::Wheels(2)]);
        let nodes = set.into_nodes();
        assert_eq!(nodes[0].seen, [Key::Clock], "not its own sample");
        assert_eq!(nodes[1].seen, [Key::Clock, Key::Cmd(2)]);
    }

    /// A node's readiness and its end reach the others as presence, as its
    /// token would (the driver holds every token until the whole set is done).
    #[test]
    fn the_nodes_hear_each_other_come_and_go() {
        struct Listener(Vec<(Who, bool)>, Echo);
        impl Node for Listener {
            fn subscriptions(&self) -> Vec<Subscription> {
                self.1.subscriptions()
            }
            fn publications(&self) -> Vec<Publication> {
                self.1.publications()
            }
            fn start(&mut self, now: Instant) {
                self.1.start(now)
            }
            fn handle(&mut self, now: Instant, input: Input) {
                if let Input::Presence { who, up } = &input {
                    self.0.push((who.clone(), *up));
                }
                self.1.handle(now, input)
            }
            fn handle_timeout(&mut self, now: Instant) {
                self.1.handle_timeout(now)
            }
            fn poll_timeout(&self) -> Option<Instant> {
                self.1.poll_timeout()
            }
            fn poll_output(&mut self) -> Option<Output> {
                self.1.poll_output()
            }
        }
        let now = Instant::now();
        let mut late = Echo::new(2);
        late.until = 5;
        let mut set = NodeSet::new(vec![Listener(vec![], Echo::new(1)), Listener(vec![], late)]);
        set.start(now);
        drain(&mut set);
        // Node 1 ends at tick 2; node 2 goes on.
        set.handle(now, clock(2));
        drain(&mut set);
        let heard: Vec<Vec<(Who, bool)>> = set.into_nodes().into_iter().map(|l| l.0).collect();
        assert_eq!(heard[0], [(Who::robot(2), true)]);
        assert_eq!(heard[1], [(Who::robot(1), true), (Who::robot(1), false)]);
    }

    #[test]
    fn a_node_that_is_done_gets_nothing_more() {
        let now = Instant::now();
        let mut set = NodeSet::new(vec![Echo::new(1), Echo::new(2)]);
        set.start(now);
        drain(&mut set);
        set.handle(now, clock(2));
        drain(&mut set);
        set.handle(now, clock(3));
        assert_eq!(drain(&mut set), vec![]);
        assert!(set.into_nodes().iter().all(|n| n.seen.len() == 1));
    }

    #[test]
    fn timeouts_wake_only_the_nodes_that_are_due_and_the_earliest_moves_on() {
        let t0 = Instant::now();
        let ms = |n| t0 + Duration::from_millis(n);
        let mut nodes: Vec<Echo> = (1..=3).map(Echo::new).collect();
        nodes[0].deadline = Some(ms(30));
        nodes[1].deadline = Some(ms(10));
        let mut set = NodeSet::new(nodes);
        set.start(t0);
        drain(&mut set);
        assert_eq!(set.poll_timeout(), Some(ms(10)));
        set.handle_timeout(ms(5));
        assert_eq!(set.poll_timeout(), Some(ms(10)), "nothing was due");
        set.handle_timeout(ms(10));
        // Node 2 moved on to 110 ms: node 1's 30 ms is the earliest now.
        assert_eq!(set.poll_timeout(), Some(ms(30)));
        set.handle_timeout(ms(40));
        assert_eq!(set.poll_timeout(), Some(ms(110)));
        let woken: Vec<u32> = set.into_nodes().iter().map(|n| n.woken).collect();
        assert_eq!(woken, vec![1, 1, 0]);
    }
}
