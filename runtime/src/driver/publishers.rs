//! A node's publishers, each of which puts only while someone reads its key
//! (Zenoh's matching listener), holding the newest skipped sample of a key for
//! the reader that joins, so that skipping never costs a reader a sample it was
//! owed nor stalls a lockstep fleet.

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use formation_wire::keys::Key;
use formation_wire::protocol::{Late, Node, Payload};
use tokio::sync::mpsc;
use zenoh::matching::MatchingStatus;
use zenoh::pubsub::Publisher;

use super::{Event, Side};
use crate::bus::{Bus, encoding_of};
use crate::error::{Result, RuntimeError};
use crate::hops::Recorder;

/// One key's publisher and what it knows of its readers.
struct Entry {
    key: Key,
    /// It may drop (an observer's sample): put once the node is quiet.
    later: bool,
    /// Its matching listener lives as long as it does and sets `read`.
    publisher: Publisher<'static>,
    /// Some subscriber matches, as the listener (or a look at the tables) last said.
    read: Arc<AtomicBool>,
    /// The presence count at which the tables were last asked.
    asked: u64,
    /// The newest sample skipped since the last put, for a reader yet to come.
    held: Option<(Payload, Late)>,
    sent: u64,
    skipped: u64,
}

/// A node's publishers, by key.
///
/// Skipping must never cost a reader a sample it was owed, nor stall a
/// lockstep fleet that waits for one. Zenoh updates a listener from a task it
/// spawns after its routing tables change, so for a moment a new subscriber
/// is routed to but not yet reported. Two rules close that window:
/// - a skipped sample is held, the newest of its key; when the key gains a
///   reader the driver puts it then, so a reader that joins while a tick is in
///   flight gets that tick, and from its first sample on every later one;
/// - when a token of the fleet comes up, each publisher not known to be read
///   asks the routing tables once, at its next put. An agent declares its
///   subscriptions before its token, and the two travel the same link in
///   order, so everyone a node waits for is read from the token on, with no
///   lag (the monitor gets a lockstep run's first tick).
///
/// A listener may report a reader that has already left (Zenoh compares with
/// its last report); then samples go out that no one reads, which costs time,
/// never a sample.
pub(super) struct Publishers {
    by_key: HashMap<Key, usize>,
    entries: Vec<Entry>,
    /// Set by a listener when its key gained a reader: held samples are due.
    gained: Arc<AtomicBool>,
    /// Tokens of the fleet seen coming up.
    presences: u64,
    /// Entries that hold a sample.
    holding: Vec<usize>,
    /// Samples that may drop, to put once the node is quiet ([`Publishers::put_later`]).
    later: Vec<(usize, Payload, Late)>,
}

impl Publishers {
    /// Declares each of `node`'s publications; a listener that gains a
    /// reader wakes the driver through `wake`.
    pub(super) async fn declare<N: Node>(
        bus: &Bus,
        node: &N,
        wake: &mpsc::Sender<Event>,
    ) -> Result<Publishers> {
        let gained = Arc::new(AtomicBool::new(false));
        let mut by_key = HashMap::new();
        let mut entries = Vec::new();
        for p in node.publications() {
            let publisher = bus
                .publisher(
                    &p.key,
                    encoding_of(&p.key, bus.format),
                    p.must_arrive,
                    p.looped_back,
                )
                .await?;
            let read = Arc::new(AtomicBool::new(false));
            let callback = {
                let (read, gained, wake) = (read.clone(), gained.clone(), wake.clone());
                move |status: MatchingStatus| {
                    read.store(status.matching(), Ordering::Release);
                    if status.matching() {
                        gained.store(true, Ordering::Release);
                        // A full queue has events to serve: the driver sees `gained` after them.
                        let _ = wake.try_send(Event::Gained);
                    }
                }
            };
            publisher
                .matching_listener()
                .callback(callback)
                .background()
                .await
                .map_err(RuntimeError::declare(
                    "listen for readers of",
                    publisher.key_expr().clone(),
                ))?;
            by_key.insert(p.key.clone(), entries.len());
            entries.push(Entry {
                key: p.key,
                later: !p.must_arrive,
                publisher,
                read,
                asked: 0,
                held: None,
                sent: 0,
                skipped: 0,
            });
        }
        Ok(Publishers {
            by_key,
            entries,
            gained,
            presences: 0,
            holding: Vec::new(),
            later: Vec::new(),
        })
    }

    /// A token of the fleet came up: its agent's subscriptions are in the
    /// tables, to be looked up at each unread key's next put.
    pub(super) fn presence_up(&mut self) {
        self.presences += 1;
    }

    /// Puts `payload` on `key` if someone reads it, else holds it; a copy
    /// to `side`'s tap either way. A sample that may drop waits for
    /// [`Publishers::put_later`].
    pub(super) async fn put(
        &mut self,
        bus: &Bus,
        rec: &Recorder,
        side: &Side,
        key: Key,
        payload: Payload,
        late: Late,
    ) -> Result<()> {
        let Some(&i) = self.by_key.get(&key) else {
            return Err(RuntimeError::Publish {
                key: key.relative(),
                reason: "the node never declared it".to_string(),
            });
        };
        if let Some(tap) = &side.tap {
            let _ = tap.try_send((key, payload.clone()));
        }
        if self.entries[i].later {
            self.later.push((i, payload, late));
            return Ok(());
        }
        self.put_now(bus, rec, i, payload, late).await
    }

    /// Puts the samples that may drop, kept since the node last went quiet:
    /// in realtime the truth and the estimates, which only observers read,
    /// so that a whole fleet's node set hands its robots their commands
    /// before it encodes a hundred estimates (BENCHMARKS.md).
    pub(super) async fn put_later(&mut self, bus: &Bus, rec: &Recorder) -> Result<()> {
        let mut later = std::mem::take(&mut self.later);
        for (i, payload, late) in later.drain(..) {
            self.put_now(bus, rec, i, payload, late).await?;
        }
        self.later = later;
        Ok(())
    }

    async fn put_now(
        &mut self,
        bus: &Bus,
        rec: &Recorder,
        i: usize,
        payload: Payload,
        late: Late,
    ) -> Result<()> {
        let entry = &mut self.entries[i];
        if !entry.read.load(Ordering::Acquire) && entry.asked < self.presences {
            entry.asked = self.presences;
            // Only ever raise: a stale "no" here must not undo a newer "yes" of the listener.
            if entry
                .publisher
                .matching_status()
                .await
                .is_ok_and(|s| s.matching())
            {
                entry.read.store(true, Ordering::Release);
            }
        }
        if entry.read.load(Ordering::Acquire) {
            entry.held = None;
            entry.put(bus, rec, &payload, late).await
        } else {
            if entry.held.replace((payload, late)).is_none() {
                self.holding.push(i);
            }
            entry.skipped += 1;
            Ok(())
        }
    }

    /// Puts the held samples of keys that gained a reader since the last call.
    pub(super) async fn put_gained(&mut self, bus: &Bus, rec: &Recorder) -> Result<()> {
        if !self.gained.swap(false, Ordering::AcqRel) {
            return Ok(());
        }
        let mut still = Vec::new();
        for i in std::mem::take(&mut self.holding) {
            let entry = &mut self.entries[i];
            if !entry.read.load(Ordering::Acquire) {
                still.push(i);
                continue;
            }
            if let Some((payload, late)) = entry.held.take() {
                entry.skipped -= 1;
                entry.put(bus, rec, &payload, late).await?;
            }
        }
        self.holding = still;
        Ok(())
    }

    /// Adds what each put, and what each skipped as unread, to the bus's counts, by key.
    pub(super) fn count(self, bus: &Bus) {
        let (all_sent, all_skipped) = self
            .entries
            .iter()
            .fold((0, 0), |(s, k), e| (s + e.sent, k + e.skipped));
        tracing::debug!(
            agent = bus.agent,
            sent = all_sent,
            unread = all_skipped,
            "samples put, and skipped as no one read them"
        );
        let mut sent = bus.sent.lock().expect("not poisoned");
        let mut unread = bus.unread.lock().expect("not poisoned");
        for (key, i) in self.by_key {
            let entry = &self.entries[i];
            if entry.sent > 0 {
                *sent.entry(key.relative()).or_default() += entry.sent;
            }
            if entry.skipped > 0 {
                *unread.entry(key.relative()).or_default() += entry.skipped;
            }
        }
    }
}

impl Entry {
    async fn put(
        &mut self,
        bus: &Bus,
        rec: &Recorder,
        payload: &Payload,
        late: Late,
    ) -> Result<()> {
        let begun = rec.begin();
        let bytes = payload.encode(bus.format)?;
        let attachment = late.to_attachment().map(|a| a.to_vec());
        self.publisher
            .put(bytes)
            .attachment(attachment)
            .await
            .map_err(|e| RuntimeError::Publish {
                key: self.publisher.key_expr().to_string(),
                reason: e.to_string(),
            })?;
        self.sent += 1;
        rec.put(&self.key, payload.tick(), begun);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use std::collections::VecDeque;
    use std::time::{Duration, Instant};

    use formation_wire::codec::Format;
    use formation_wire::geometry::Twist;
    use formation_wire::keys::{Fleet, Role, Selector, Who};
    use formation_wire::msg::{Clock, Wheels};
    use formation_wire::protocol::{Input, Output, Publication, Subscription};
    use tokio::sync::mpsc::UnboundedSender;
    use zenoh::sample::Sample;

    use super::*;
    use crate::bus::{NetConfig, SessionMode};
    use crate::driver::drive;

    const LAST: u64 = 40;

    /// A lockstep in miniature: tick k+1 goes out once robot 1 answered tick
    /// k; robot 2's wheels, which no one reads, go out every tick too.
    #[derive(Default)]
    struct Ticker {
        tick: u64,
        out: VecDeque<Output>,
    }

    impl Ticker {
        fn publish(&mut self) {
            let clock = Clock {
                tick: self.tick,
                time: self.tick as f64,
            };
            self.out
                .push_back(Output::publish(Key::Clock, Payload::Clock(clock)));
            self.out.push_back(Output::publish(
                Key::Wheels(2),
                Payload::Wheels(wheels(2, self.tick)),
            ));
        }
    }

    fn wheels(robot: u16, tick: u64) -> Wheels {
        Wheels {
            tick,
            robot,
            twist: Twist::default(),
            stopped: false,
            from_substep: 0,
            guard: Default::default(),
        }
    }

    impl Node for Ticker {
        fn subscriptions(&self) -> Vec<Subscription> {
            vec![Subscription {
                selector: Selector::Key(Key::Wheels(1)),
                newest_only: false,
            }]
        }
        fn publications(&self) -> Vec<Publication> {
            [Key::Clock, Key::Wheels(2)]
                .map(|key| Publication::of(key, true))
                .into()
        }
        fn start(&mut self, _: Instant) {
            self.out.push_back(Output::Ready(Who::new(Role::Sim, 0)));
            self.publish();
        }
        fn handle(&mut self, _: Instant, input: Input) {
            if let Input::Sample {
                payload: Payload::Wheels(w),
                ..
            } = input
                && w.tick == self.tick
            {
                self.tick += 1;
                if self.tick > LAST {
                    self.out.push_back(Output::Done);
                } else {
                    self.publish();
                }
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

    /// Once a reader's token is up, says an estimate (which may drop) and a
    /// clock (which may not), and its timer, due at once, another clock.
    #[derive(Default)]
    struct Cascade {
        out: VecDeque<Output>,
        due: Option<Instant>,
    }

    impl Node for Cascade {
        fn subscriptions(&self) -> Vec<Subscription> {
            Vec::new()
        }
        fn publications(&self) -> Vec<Publication> {
            [(Key::Estimate(0), false), (Key::Clock, true)]
                .map(|(key, must_arrive)| Publication::of(key, must_arrive))
                .into()
        }
        fn start(&mut self, _: Instant) {
            self.out.push_back(Output::Ready(Who::new(Role::Sim, 0)));
        }
        fn handle(&mut self, now: Instant, input: Input) {
            if let Input::Presence { who, up: true } = input
                && who.role == Role::Monitor
            {
                self.out.push_back(Output::publish(
                    Key::Estimate(0),
                    Payload::Estimate(Default::default()),
                ));
                self.out.push_back(Output::publish(
                    Key::Clock,
                    Payload::Clock(Clock { tick: 0, time: 0.0 }),
                ));
                self.due = Some(now);
            }
        }
        fn handle_timeout(&mut self, _: Instant) {
            self.due = None;
            self.out.push_back(Output::publish(
                Key::Clock,
                Payload::Clock(Clock { tick: 1, time: 1.0 }),
            ));
            self.out.push_back(Output::Done);
        }
        fn poll_timeout(&self) -> Option<Instant> {
            self.due
        }
        fn poll_output(&mut self) -> Option<Output> {
            self.out.pop_front()
        }
    }

    /// What may drop waits until the node is quiet: the estimate said first
    /// is put after both clocks, the second of which came of a timer in the
    /// same wake-up (the driver's trace says in which order the puts went).
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn what_may_drop_is_put_after_what_may_not_once_the_node_is_quiet() {
        let port = crate::fleet::process::free_port().unwrap();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let fleet = Fleet::new("later-test").unwrap();
        let node = open(&fleet, &endpoint, true, "cascade").await;
        let reader = open(&fleet, &endpoint, false, "reader").await;
        let _all = reader
            .session
            .declare_subscriber(reader.fleet.select(&Selector::All))
            .await
            .unwrap();
        let trace = crate::hops::HopTrace::new();
        let run = {
            let bus = node.clone().traced(Some(trace.clone()));
            tokio::spawn(async move { drive(&bus, &mut Cascade::default()).await })
        };
        // Its subscription first, then its token: the node's tables have the reader.
        let _token = reader.alive(&Who::new(Role::Monitor, 0)).await.unwrap();
        tokio::time::timeout(Duration::from_secs(10), run)
            .await
            .expect("the node ends")
            .unwrap()
            .unwrap();
        let puts: Vec<(String, Option<u64>)> = trace
            .take()
            .into_iter()
            .filter(|e| e.agent == "cascade" && e.what == crate::hops::What::Put)
            .map(|e| (e.key.unwrap_or_default(), e.tick))
            .collect();
        let expected = [("sim/clock", 0), ("sim/clock", 1), ("leader/estimate", 0)]
            .map(|(k, t)| (k.to_string(), Some(t)));
        assert_eq!(puts, expected);
        for bus in [node, reader] {
            bus.session.close().await.unwrap();
        }
    }

    async fn open(fleet: &Fleet, endpoint: &str, listen: bool, agent: &str) -> Bus {
        let (listen, connect) = if listen {
            (vec![endpoint.to_string()], vec![])
        } else {
            (vec![], vec![endpoint.to_string()])
        };
        let net = NetConfig {
            mode: Some(SessionMode::Peer),
            listen,
            connect,
            no_multicast_scouting: true,
            ..NetConfig::default()
        };
        Bus::open(&net, fleet.clone(), Format::Bincode, agent)
            .await
            .unwrap()
    }

    /// The clock's ticks as `bus` hears them, into `to`.
    async fn clock_reader(bus: &Bus, to: UnboundedSender<u64>) -> zenoh::pubsub::Subscriber<()> {
        let reader = bus.clone();
        bus.session
            .declare_subscriber(bus.fleet.key(&Key::Clock))
            .callback(move |s: Sample| {
                if let Some((_, Payload::Clock(c))) = reader.decode(&s) {
                    let _ = to.send(c.tick);
                }
            })
            .await
            .unwrap()
    }

    /// The first tick goes out before anyone reads the clock, so only the
    /// held sample, put when the reader comes, lets the run start; a second
    /// reader that joins mid-run sees every tick from its first; robot 2's
    /// wheels, unread, are never put.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_reader_that_joins_late_gets_the_tick_in_flight_and_every_one_after() {
        let port = crate::fleet::process::free_port().unwrap();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let fleet = Fleet::new("publishers-test").unwrap();
        let ticker = open(&fleet, &endpoint, true, "ticker").await;
        let run = {
            let bus = ticker.clone();
            tokio::spawn(async move { drive(&bus, &mut Ticker::default()).await })
        };
        let robot = open(&fleet, &endpoint, false, "robot").await;
        let late = open(&fleet, &endpoint, false, "late").await;
        tokio::time::sleep(Duration::from_millis(300)).await;

        let (tx, mut heard) = tokio::sync::mpsc::unbounded_channel();
        let _reader = clock_reader(&robot, tx).await;
        let answer = robot
            .publisher(
                &Key::Wheels(1),
                encoding_of(&Key::Wheels(1), Format::Bincode),
                true,
                false,
            )
            .await
            .unwrap();
        let (late_tx, mut late_heard) = tokio::sync::mpsc::unbounded_channel();
        let mut late_reader = None;
        let mut ticks = Vec::new();
        while let Some(tick) = tokio::time::timeout(Duration::from_secs(10), heard.recv())
            .await
            .unwrap_or_else(|_| panic!("no tick after {ticks:?}: the run stalled"))
        {
            ticks.push(tick);
            if tick == LAST / 2 {
                late_reader = Some(clock_reader(&late, late_tx.clone()).await);
            }
            let bytes = Payload::Wheels(wheels(1, tick))
                .encode(Format::Bincode)
                .unwrap();
            answer.put(bytes).await.unwrap();
            if tick == LAST {
                break;
            }
        }
        tokio::time::timeout(Duration::from_secs(10), run)
            .await
            .expect("the ticker ends")
            .unwrap()
            .unwrap();
        assert_eq!(ticks, (0..=LAST).collect::<Vec<_>>());
        drop(late_reader);
        let late_ticks: Vec<u64> = std::iter::from_fn(|| late_heard.try_recv().ok()).collect();
        let first = *late_ticks.first().expect("the late reader heard the clock");
        assert_eq!(late_ticks, (first..=LAST).collect::<Vec<_>>());

        let sent = ticker.sent.lock().unwrap().clone();
        let unread = ticker.unread.lock().unwrap().clone();
        assert_eq!(sent.get("sim/clock"), Some(&(LAST + 1)), "{sent:?}");
        assert_eq!(sent.get("robot/2/wheels"), None, "{sent:?}");
        assert_eq!(
            unread.get("robot/2/wheels"),
            Some(&(LAST + 1)),
            "{unread:?}"
        );
        assert_eq!(unread.get("sim/clock"), None, "{unread:?}");
        for bus in [ticker, robot, late] {
            bus.session.close().await.unwrap();
        }
    }
}
