//! The hop trace of a fleet's drivers, and where a lockstep tick's time goes by it.
//!
//! A [`HopTrace`] handed to the drivers (one clock origin, so the agents must be
//! tasks of one process) records when each sample was handed over, woken for and
//! handled, each put and each timeout; [`TickChains`] follows each tick back from
//! the sim's clock through those steps and splits its time among them.

use std::collections::{BTreeMap, HashMap};
use std::fmt::Write as _;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use formation_wire::keys::Key;
use formation_wire::msg::Tick;
use serde::{Deserialize, Serialize};

/// Events kept at most (about 100 bytes each): past it, recording stops and says so.
const CAP: usize = 2_000_000;

/// What the drivers given it record: a handle, cloned into each driver's bus.
#[derive(Clone, Debug)]
pub struct HopTrace {
    origin: Instant,
    events: Arc<Mutex<Vec<Event>>>,
}

impl Default for HopTrace {
    fn default() -> HopTrace {
        HopTrace::new()
    }
}

impl HopTrace {
    /// An empty trace whose times count from now.
    pub fn new() -> HopTrace {
        HopTrace {
            origin: Instant::now(),
            events: Arc::default(),
        }
    }

    /// What was recorded so far, in no set order; the trace is left empty.
    pub fn take(&self) -> Vec<Event> {
        std::mem::take(&mut *self.events.lock().expect("not poisoned"))
    }

    fn ns(&self, at: Instant) -> u64 {
        at.saturating_duration_since(self.origin).as_nanos() as u64
    }

    fn record(&self, event: Event) {
        let mut events = self.events.lock().expect("not poisoned");
        if events.len() < CAP {
            events.push(event);
        } else if events.len() == CAP {
            tracing::warn!("the hop trace holds {CAP} events: recording stops here");
            events.push(event);
        }
    }
}

/// What a recorded event is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum What {
    /// A sample handed to the node.
    Fed,
    /// The node's timeout run.
    Timeout,
    /// A sample put on Zenoh.
    Put,
}

/// One recorded event of a driver; times in ns from its trace's origin.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Event {
    /// The agent whose driver it was.
    pub agent: String,
    /// What happened.
    pub what: What,
    /// The sample's key, relative to the fleet (none for a timeout).
    pub key: Option<String>,
    /// The sample's tick.
    pub tick: Option<Tick>,
    /// The driver's wake-up (counted per driver) it happened in.
    pub wake: u64,
    /// Fed: when Zenoh's callback had the sample (none for one held by an injected delay).
    pub arrived_ns: Option<u64>,
    /// Fed: the thread of that callback.
    pub arrived_on: Option<String>,
    /// Fed and timeout: the driver awake; put: the put called.
    pub start_ns: u64,
    /// Fed and timeout: the node done with it; put: the put returned.
    pub end_ns: u64,
    /// The driver's thread.
    pub thread: String,
}

/// When and on which thread Zenoh handed a sample over.
#[derive(Clone, Debug)]
pub(crate) struct Arrival {
    at: Instant,
    thread: String,
}

impl Arrival {
    /// Now and this thread, when `tracing`.
    pub(crate) fn now(tracing: bool) -> Option<Arrival> {
        tracing.then(|| Arrival {
            at: Instant::now(),
            thread: thread(),
        })
    }
}

/// This thread's name and number: `rx-1#12`.
fn thread() -> String {
    let t = std::thread::current();
    let id = format!("{:?}", t.id());
    let id = id.trim_start_matches("ThreadId(").trim_end_matches(')');
    format!("{}#{id}", t.name().unwrap_or("unnamed"))
}

/// One driver's recorder: its agent, its wake-ups, and the trace it records
/// into, if any.
pub(crate) struct Recorder {
    agent: String,
    wake: u64,
    trace: Option<HopTrace>,
}

impl Recorder {
    pub(crate) fn new(agent: &str, trace: Option<HopTrace>) -> Recorder {
        Recorder {
            agent: agent.to_string(),
            wake: 0,
            trace,
        }
    }

    /// Whether it records.
    pub(crate) fn on(&self) -> bool {
        self.trace.is_some()
    }

    /// The driver woke from a wait.
    pub(crate) fn woke(&mut self) {
        self.wake += 1;
    }

    fn record(
        &self,
        what: What,
        key: Option<&Key>,
        tick: Option<Tick>,
        start: Instant,
        arrival: Option<&Arrival>,
    ) {
        if let Some(trace) = &self.trace {
            trace.record(Event {
                agent: self.agent.clone(),
                what,
                key: key.map(Key::relative),
                tick,
                wake: self.wake,
                arrived_ns: arrival.map(|a| trace.ns(a.at)),
                arrived_on: arrival.map(|a| a.thread.clone()),
                start_ns: trace.ns(start),
                end_ns: trace.ns(Instant::now()),
                thread: thread(),
            });
        }
    }

    /// The node has just handled a sample of `key` at `tick`, which Zenoh
    /// handed over at `arrival`, since the driver woke at `woke`.
    pub(crate) fn fed(&self, key: &Key, tick: Tick, arrival: Option<&Arrival>, woke: Instant) {
        self.record(What::Fed, Some(key), Some(tick), woke, arrival);
    }

    /// The node has just run its timeout, since `start`.
    pub(crate) fn timeout(&self, start: Instant) {
        self.record(What::Timeout, None, None, start, None);
    }

    /// A put of `key` at `tick` has just returned, called at `begun` ([`Recorder::begin`]).
    pub(crate) fn put(&self, key: &Key, tick: Tick, begun: Option<Instant>) {
        if let Some(start) = begun {
            self.record(What::Put, Some(key), Some(tick), start, None);
        }
    }

    /// Now, when recording: the start of a put to record.
    pub(crate) fn begin(&self) -> Option<Instant> {
        self.on().then(Instant::now)
    }
}

/// One step of a tick's chain.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Stage {
    /// The node's work, from the input handled to its first put of the wake-up.
    Node,
    /// The puts of the same wake-up before this one.
    EarlierPuts,
    /// From the put called to Zenoh's callback in the reader's session.
    Wire,
    /// From that callback to the reader's driver awake.
    Wake,
    /// The reader's node handling the sample.
    Handle,
}

impl Stage {
    fn as_str(self) -> &'static str {
        match self {
            Stage::Node => "node",
            Stage::EarlierPuts => "earlier puts",
            Stage::Wire => "wire",
            Stage::Wake => "wake-up",
            Stage::Handle => "handle",
        }
    }
}

/// A step of one tick's chain: which hop, which stage, how long (ns).
#[derive(Clone, Debug)]
struct Step {
    /// `camera sim -> robot`: the key's kind, its writer and reader by role.
    hop: String,
    stage: Stage,
    ns: u64,
    /// Wake-up: Zenoh's thread and the driver's.
    threads: Option<(String, String)>,
}

/// Where each lockstep tick's time went, from a hop trace.
#[derive(Debug, Default)]
pub struct TickChains {
    chains: Vec<Vec<Step>>,
    /// Each chained tick's length: the sim's clock put to the next (ns).
    ticks: Vec<u64>,
}

/// The role part of an agent's name: `robot` of `robot2`.
fn role(agent: &str) -> &str {
    agent.trim_end_matches(|c: char| c.is_ascii_digit() || c == ',' || c == '-')
}

/// The kind of a relative key: `camera` of `robot/2/camera`.
fn kind(key: &str) -> &str {
    key.rsplit('/').next().unwrap_or(key)
}

impl TickChains {
    /// Follows every tick of `events` whose sim put its clock back to the tick
    /// before: from the first put of the sim's wake-up to the next's.
    pub fn of(events: &[Event]) -> TickChains {
        let mut by_agent: HashMap<&str, Vec<&Event>> = HashMap::new();
        let mut puts: HashMap<(&str, Tick), Vec<&Event>> = HashMap::new();
        for e in events {
            by_agent.entry(&e.agent).or_default().push(e);
            if let (What::Put, Some(key), Some(tick)) = (e.what, &e.key, e.tick) {
                puts.entry((key, tick)).or_default().push(e);
            }
        }
        // A driver's wake-ups follow one another: each one's events lie together.
        for list in by_agent.values_mut() {
            list.sort_by_key(|e| (e.wake, e.start_ns, e.end_ns));
        }
        let mut clocks: Vec<&Event> = events
            .iter()
            .filter(|e| e.what == What::Put && e.key.as_deref() == Some("sim/clock"))
            .collect();
        clocks.sort_by_key(|e| e.tick);
        let mut out = TickChains::default();
        for pair in clocks.windows(2) {
            if pair[1].tick != pair[0].tick.map(|t| t + 1) {
                continue;
            }
            // A tick from the first put of its wake-up (the clock need not be it).
            let sim = &by_agent[pair[0].agent.as_str()];
            let (before, end) = (
                first_put_of_wake(wake_of(sim, pair[0].wake), pair[0]),
                first_put_of_wake(wake_of(sim, pair[1].wake), pair[1]),
            );
            if let Some(chain) = chain(end, &by_agent, &puts) {
                out.ticks.push(end.start_ns - before.start_ns);
                out.chains.push(chain);
            }
        }
        out
    }

    /// How many ticks were followed.
    pub fn len(&self) -> usize {
        self.chains.len()
    }

    /// Whether none was.
    pub fn is_empty(&self) -> bool {
        self.chains.is_empty()
    }

    /// The median of each hop's stages over the ticks, in chain order, with
    /// the threads of each wake-up; and the ticks' own median for comparison.
    pub fn table(&self) -> String {
        let mut rows: BTreeMap<(usize, String, Stage), Vec<u64>> = BTreeMap::new();
        let mut order: HashMap<String, usize> = HashMap::new();
        let mut threads: HashMap<String, BTreeMap<(String, String), usize>> = HashMap::new();
        let mut sums = Vec::new();
        for chain in &self.chains {
            sums.push(chain.iter().map(|s| s.ns).sum::<u64>());
            for step in chain {
                let next = order.len();
                let at = *order.entry(step.hop.clone()).or_insert(next);
                rows.entry((at, step.hop.clone(), step.stage))
                    .or_default()
                    .push(step.ns);
                if let Some(pair) = &step.threads {
                    *threads
                        .entry(step.hop.clone())
                        .or_default()
                        .entry(pair.clone())
                        .or_default() += 1;
                }
            }
        }
        let mut s = String::new();
        let _ = writeln!(
            s,
            "where a lockstep tick's time goes: {} ticks followed from the sim's clock back to the tick before; us",
            self.len()
        );
        let _ = writeln!(
            s,
            "{:<26} {:<13} {:>9} {:>9} {:>7}",
            "hop", "stage", "median", "p90", "ticks"
        );
        for ((_, hop, stage), mut v) in rows {
            let (p50, p90) = (quantile(&mut v, 0.5), quantile(&mut v, 0.9));
            let _ = writeln!(
                s,
                "{hop:<26} {:<13} {:>9.1} {:>9.1} {:>7}",
                stage.as_str(),
                p50 / 1e3,
                p90 / 1e3,
                v.len()
            );
        }
        for (what, mut v) in [
            ("the chain's sum", sums),
            ("the tick (clock to clock)", self.ticks.clone()),
        ] {
            let (p50, p90) = (quantile(&mut v, 0.5), quantile(&mut v, 0.9));
            let _ = writeln!(
                s,
                "{what:<26} {:<13} {:>9.1} {:>9.1}",
                "",
                p50 / 1e3,
                p90 / 1e3
            );
        }
        let mut hops: Vec<_> = threads.into_iter().collect();
        hops.sort_by_key(|(hop, _)| order.get(hop).copied());
        for (hop, pairs) in hops {
            let total: usize = pairs.values().sum();
            let same: usize = pairs
                .iter()
                .filter(|((a, b), _)| a == b)
                .map(|(_, n)| n)
                .sum();
            let mut top: Vec<_> = pairs.into_iter().collect();
            top.sort_by_key(|(_, n)| std::cmp::Reverse(*n));
            let named: Vec<String> = top
                .iter()
                .take(2)
                .map(|((a, b), n)| format!("{a} -> {b} {:.0}%", 100.0 * *n as f64 / total as f64))
                .collect();
            let _ = writeln!(
                s,
                "wake-up of {hop}: on the callback's own thread {:.0}% of ticks; {}",
                100.0 * same as f64 / total as f64,
                named.join(", ")
            );
        }
        s
    }
}

fn quantile(v: &mut [u64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_unstable();
    v[((v.len() - 1) as f64 * q).round() as usize] as f64
}

/// The chain that ends at the put `end`, back to its agent's previous tick;
/// `None` where a step's cause is not in the trace.
fn chain<'a>(
    end: &'a Event,
    by_agent: &HashMap<&str, Vec<&'a Event>>,
    puts: &HashMap<(&str, Tick), Vec<&'a Event>>,
) -> Option<Vec<Step>> {
    let mut steps = Vec::new();
    let mut put = end;
    // A tick is a few hops; a chain that does not come back is cut.
    for _ in 0..32 {
        let wake = wake_of(by_agent.get(put.agent.as_str())?, put.wake);
        let first = first_put_of_wake(wake, put);
        steps.push(Step {
            hop: hop_of(put, None),
            stage: Stage::EarlierPuts,
            ns: put.start_ns - first.start_ns,
            threads: None,
        });
        if put.agent == end.agent && !std::ptr::eq(put, end) {
            steps.reverse();
            return Some(steps);
        }
        let cause = wake
            .iter()
            .rev()
            .find(|e| e.what == What::Fed && e.end_ns <= first.start_ns)?;
        steps.push(Step {
            hop: hop_of(put, None),
            stage: Stage::Node,
            ns: first.start_ns - cause.end_ns,
            threads: None,
        });
        let arrived = cause.arrived_ns?;
        let from = puts
            .get(&(cause.key.as_deref()?, cause.tick?))?
            .iter()
            .rev()
            .find(|p| p.start_ns <= arrived)?;
        let hop = hop_of(from, Some(&cause.agent));
        steps.push(Step {
            hop: hop.clone(),
            stage: Stage::Handle,
            ns: cause.end_ns - cause.start_ns,
            threads: None,
        });
        steps.push(Step {
            hop: hop.clone(),
            stage: Stage::Wake,
            ns: cause.start_ns.saturating_sub(arrived),
            threads: Some((cause.arrived_on.clone()?, cause.thread.clone())),
        });
        steps.push(Step {
            hop,
            stage: Stage::Wire,
            ns: arrived - from.start_ns,
            threads: None,
        });
        put = from;
    }
    None
}

/// The events of wake-up `wake` among a driver's, sorted by wake-up.
fn wake_of<'s, 'a>(mine: &'s [&'a Event], wake: u64) -> &'s [&'a Event] {
    let from = mine.partition_point(|e| e.wake < wake);
    let to = mine.partition_point(|e| e.wake <= wake);
    &mine[from..to]
}

/// The first put of `put`'s wake-up, given its events (`put` itself if it was the first).
fn first_put_of_wake<'a>(wake: &[&'a Event], put: &'a Event) -> &'a Event {
    wake.iter()
        .find(|e| e.what == What::Put)
        .copied()
        .unwrap_or(put)
}

/// `camera sim -> robot` for a put read by `reader`; `camera sim` by its writer alone.
fn hop_of(put: &Event, reader: Option<&str>) -> String {
    let key = put.key.as_deref().unwrap_or("");
    match reader {
        Some(r) => format!("{} {} -> {}", kind(key), role(&put.agent), role(r)),
        None => format!("{} {}", kind(key), role(&put.agent)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn event(agent: &str, what: What, key: &str, tick: Tick, wake: u64, t: [u64; 3]) -> Event {
        Event {
            agent: agent.to_string(),
            what,
            key: (!key.is_empty()).then(|| key.to_string()),
            tick: Some(tick),
            wake,
            arrived_ns: (what == What::Fed).then_some(t[0]),
            arrived_on: (what == What::Fed).then(|| "rx#1".to_string()),
            start_ns: t[1],
            end_ns: t[2],
            thread: "worker#2".to_string(),
        }
    }

    /// Two ticks of a sim and one robot that answers each camera frame with
    /// its wheels: the chain of the second is each stage as laid out, and
    /// its sum is the tick.
    #[test]
    fn a_tick_is_followed_back_through_each_cause_and_its_stages_add_up_to_it() {
        use What::{Fed, Put};
        let events = vec![
            // Tick 0: the sim puts its clock and the camera frame.
            event("sim", Put, "sim/clock", 0, 1, [0, 1_000, 1_100]),
            event("sim", Put, "robot/1/camera", 0, 1, [0, 1_200, 1_300]),
            // The robot: Zenoh has the frame at 1 500, the driver wakes at
            // 1 700, the node is done at 1 800, its wheels put at 1 900.
            event("robot1", Fed, "robot/1/camera", 0, 1, [1_500, 1_700, 1_800]),
            event("robot1", Put, "robot/1/wheels", 0, 1, [0, 1_900, 2_000]),
            // The sim: the wheels arrive at 2 300, handled 2 400 to 2 450,
            // and the next tick's clock goes at 2 600.
            event("sim", Fed, "robot/1/wheels", 0, 2, [2_300, 2_400, 2_450]),
            event("sim", Put, "sim/clock", 1, 2, [0, 2_600, 2_700]),
            event("sim", Put, "robot/1/camera", 1, 2, [0, 2_750, 2_800]),
        ];
        let chains = TickChains::of(&events);
        assert_eq!(chains.len(), 1);
        let steps: Vec<(String, Stage, u64)> = chains.chains[0]
            .iter()
            .map(|s| (s.hop.clone(), s.stage, s.ns))
            .collect();
        let expected = [
            ("camera sim", Stage::EarlierPuts, 200),
            ("camera sim -> robot", Stage::Wire, 300),
            ("camera sim -> robot", Stage::Wake, 200),
            ("camera sim -> robot", Stage::Handle, 100),
            ("wheels robot", Stage::Node, 100),
            ("wheels robot", Stage::EarlierPuts, 0),
            ("wheels robot -> sim", Stage::Wire, 400),
            ("wheels robot -> sim", Stage::Wake, 100),
            ("wheels robot -> sim", Stage::Handle, 50),
            ("clock sim", Stage::Node, 150),
            ("clock sim", Stage::EarlierPuts, 0),
        ];
        let expected: Vec<(String, Stage, u64)> = expected
            .iter()
            .map(|(h, s, n)| (h.to_string(), *s, *n))
            .collect();
        assert_eq!(steps, expected);
        let sum: u64 = steps.iter().map(|s| s.2).sum();
        assert_eq!(sum, chains.ticks[0], "the stages add up to the tick");
        let table = chains.table();
        assert!(table.contains("on the callback's own thread 0%"), "{table}");
    }

    /// A put whose driver fed its node nothing in that wake-up (a timer's
    /// tick) starts no chain: there is nothing to follow.
    #[test]
    fn a_chain_without_a_cause_in_the_trace_is_left_out() {
        use What::Put;
        let events = vec![
            event("sim", Put, "sim/clock", 0, 1, [0, 1_000, 1_100]),
            event("sim", Put, "sim/clock", 1, 2, [0, 11_000, 11_100]),
        ];
        assert!(TickChains::of(&events).is_empty());
    }
}
