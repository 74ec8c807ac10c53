//! Many nodes behind one driver and one session (issue 12: a 100-robot fleet
//! is then a handful of sessions, not a hundred). A [`NodeSet`] is itself a
//! [`Node`]: its subscriptions and publications are the union of its nodes',
//! a sample goes to the nodes that subscribed to its key, presence to every
//! node, timeouts to the nodes that are due, and it is done once every node is.
//! Keys and payloads stay per node, so the fleet looks the same from outside.

use std::collections::HashMap;
use std::time::Instant;

use crate::keys::{Key, Selector};
use crate::protocol::{Input, Node, Output, Publication, Subscription};

/// Several nodes driven as one.
pub struct NodeSet<N> {
    nodes: Vec<N>,
    done: Vec<bool>,
    /// The nodes that read each single key.
    by_key: HashMap<Key, Vec<usize>>,
    /// Wildcard subscriptions, and whose.
    wide: Vec<(Selector, usize)>,
    /// The node whose outputs are taken next: outputs come out in node order.
    cursor: usize,
    /// The set's own `Done` has been given.
    finished: bool,
}

impl<N: Node> NodeSet<N> {
    /// The set of `nodes`, which keep their order.
    pub fn new(nodes: Vec<N>) -> NodeSet<N> {
        let mut by_key: HashMap<Key, Vec<usize>> = HashMap::new();
        let mut wide = Vec::new();
        for (i, node) in nodes.iter().enumerate() {
            for sub in node.subscriptions() {
                match sub.selector {
                    Selector::Key(key) => by_key.entry(key).or_default().push(i),
                    selector => wide.push((selector, i)),
                }
            }
        }
        NodeSet {
            done: vec![false; nodes.len()],
            nodes,
            by_key,
            wide,
            cursor: 0,
            finished: false,
        }
    }

    /// The nodes, to read their figures at the end.
    pub fn into_nodes(self) -> Vec<N> {
        self.nodes
    }

    fn recipients(&self, key: &Key) -> Vec<usize> {
        let mut to: Vec<usize> = self.by_key.get(key).cloned().unwrap_or_default();
        to.extend(
            self.wide
                .iter()
                .filter(|(selector, _)| selector.matches(key))
                .map(|(_, i)| *i),
        );
        to.sort_unstable();
        to.dedup();
        to.retain(|i| !self.done[*i]);
        to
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
        union
    }

    fn start(&mut self, now: Instant) {
        for node in &mut self.nodes {
            node.start(now);
        }
    }

    fn handle(&mut self, now: Instant, input: Input) {
        let to = match &input {
            Input::Sample { key, .. } => self.recipients(key),
            Input::Presence { .. } => (0..self.nodes.len()).filter(|i| !self.done[*i]).collect(),
        };
        if let Some((last, rest)) = to.split_last() {
            for i in rest {
                self.nodes[*i].handle(now, input.clone());
            }
            self.nodes[*last].handle(now, input);
        }
    }

    fn handle_timeout(&mut self, now: Instant) {
        for (node, done) in self.nodes.iter_mut().zip(&self.done) {
            if !done && node.poll_timeout().is_some_and(|t| t <= now) {
                node.handle_timeout(now);
            }
        }
    }

    fn poll_timeout(&self) -> Option<Instant> {
        self.nodes
            .iter()
            .zip(&self.done)
            .filter(|(_, done)| !**done)
            .filter_map(|(node, _)| node.poll_timeout())
            .min()
    }

    fn poll_output(&mut self) -> Option<Output> {
        let n = self.nodes.len();
        for _ in 0..n {
            let i = self.cursor;
            if !self.done[i] {
                match self.nodes[i].poll_output() {
                    Some(Output::Done) => self.done[i] = true,
                    Some(out) => return Some(out),
                    None => {}
                }
            }
            self.cursor = (self.cursor + 1) % n;
        }
        // Nothing anywhere: the next burst comes out in node order again.
        self.cursor = 0;
        if self.done.iter().all(|d| *d) && !self.finished {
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

    /// Reads its own key and the clock; says each clock tick on its key; done at tick 2.
    struct Echo {
        id: u16,
        out: Vec<Output>,
        seen: Vec<Key>,
    }

    impl Echo {
        fn new(id: u16) -> Echo {
            Echo {
                id,
                out: Vec::new(),
                seen: Vec::new(),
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
            vec![Publication {
                key: Key::Wheels(self.id),
                must_arrive: false,
            }]
        }
        fn start(&mut self, _: Instant) {
            self.out.push(Output::Ready(Who::robot(self.id)));
        }
        fn handle(&mut self, _: Instant, input: Input) {
            if let Input::Sample { key, payload } = input {
                self.seen.push(key.clone());
                if let (Key::Clock, Payload::Clock(c)) = (key, payload) {
                    self.out.push(Output::Publish {
                        key: Key::Wheels(self.id),
                        payload: Payload::Clock(c.clone()),
                    });
                    if c.tick >= 2 {
                        self.out.push(Output::Done);
                    }
                }
            }
        }
        fn handle_timeout(&mut self, _: Instant) {}
        fn poll_timeout(&self) -> Option<Instant> {
            None
        }
        fn poll_output(&mut self) -> Option<Output> {
            (!self.out.is_empty()).then(|| self.out.remove(0))
        }
    }

    fn drain(set: &mut NodeSet<Echo>) -> Vec<Output> {
        std::iter::from_fn(|| set.poll_output()).collect()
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
}
