//! The one driver: runs any sans-IO node on a Zenoh session. It declares the
//! node's subscriptions and publishers, feeds it decoded samples and presence
//! with the wall-clock time through one bounded queue, wakes it at its
//! timeouts, and carries out what it asks: publish, count a drop, log a
//! notice, declare its token, end.

mod publishers;

use std::collections::{HashMap, HashSet};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use formation_wire::keys::{Key, Selector, Who};
use formation_wire::protocol::{DropReason, Input, Node, Notice, Output, Payload};
use tokio::sync::mpsc;
use zenoh::sample::{Sample, SampleKind};

use crate::bus::{Bus, Drops};
use crate::error::{Result, RuntimeError};
use crate::hops::{Arrival, Recorder};
use publishers::Publishers;

/// How many samples may wait for a node before new ones are dropped as overflow.
const QUEUE: usize = 1 << 14;

/// A notice of the node, with the Unix time (ms) at which it was made.
pub type Stamped = (Notice, f64);

enum Event {
    /// With when Zenoh's callback had it, when tracing ([`crate::hops`]).
    Sample(Sample, Option<Arrival>),
    /// The keep-newest slot of subscription `i` holds a sample.
    Newest(usize),
    Presence(Who, bool),
    Side(Input),
    /// A publisher's key gained a reader (see [`publishers`]).
    Gained,
}

fn overflow(drops: &Drops, agent: &str, what: &dyn std::fmt::Display) {
    drops.count(agent, DropReason::Overflow, what);
}

/// What a node exchanges with the world besides its fleet: a copy of each
/// of its publications (a ROS 2 base takes the wheel commands), and inputs
/// from elsewhere (a ROS 2 joystick's velocity for the leader's body).
#[derive(Default)]
pub struct Side {
    /// Gets a copy of each publication; a full queue loses the copy, never
    /// holds up the node.
    pub tap: Option<mpsc::Sender<(Key, Payload)>>,
    /// Handed to the node as they come.
    pub inputs: Option<mpsc::Receiver<Input>>,
}

/// Runs `node` on `bus` until it is done; the notices it made, stamped.
pub async fn drive<N: Node>(bus: &Bus, node: &mut N) -> Result<Vec<Stamped>> {
    drive_with(bus, node, Side::default()).await
}

/// [`drive`], with what `side` gives and takes.
pub async fn drive_with<N: Node>(bus: &Bus, node: &mut N, mut side: Side) -> Result<Vec<Stamped>> {
    let (tx, rx) = mpsc::channel::<Event>(QUEUE);
    // Subscriptions first: Zenoh checks each declaration against every
    // matching listener of the session, which at a thousand robots on one
    // session is 4000 times 4000 key comparisons (16 s of start-up).
    let mut intake = Intake::declare(bus, node, tx.clone(), rx).await?;
    let mut publishers = Publishers::declare(bus, node, &tx).await?;
    let mut notices = Vec::new();
    let mut tokens = HashMap::new();
    let mut rec = Recorder::new(&bus.agent, bus.hops.clone());
    node.start(Instant::now());
    'run: loop {
        while let Some(out) = node.poll_output() {
            match out {
                Output::Publish { key, payload, late } => {
                    publishers.put(bus, &rec, &side, key, payload, late).await?
                }
                Output::Drop { reason, detail } => bus.drop(reason, &detail),
                Output::Notice(notice) => {
                    if notice.is_warning() {
                        tracing::warn!(agent = bus.agent, "{notice}");
                    } else {
                        tracing::info!(agent = bus.agent, "{notice}");
                    }
                    notices.push((notice, unix_ms()));
                }
                Output::Ready(who) => {
                    let token = bus.alive(&who).await?;
                    tokens.insert(who, token);
                }
                Output::Withdraw(who) => {
                    tokens.remove(&who);
                }
                Output::Done => {
                    publishers.put_later(bus, &rec).await?;
                    break 'run;
                }
                Output::Failed(e) => return Err(e.into()),
            }
        }
        // What is due runs at once: a timer set for now would round up to the
        // timer wheel's next millisecond, a millisecond per lockstep tick.
        let now = Instant::now();
        if timeout_due(&rec, node, now) {
            continue;
        }
        // The node is quiet: what may drop goes now, after what may not.
        publishers.put_later(bus, &rec).await?;
        let wake = node.poll_timeout();
        let event = tokio::select! {
            biased;
            event = intake.rx.recv() => event,
            Some(input) = recv_side(&mut side.inputs) => Some(Event::Side(input)),
            _ = sleep_until(wake) => None,
        };
        let now = Instant::now();
        rec.woke();
        match event {
            Some(Event::Sample(sample, arrival)) => {
                feed(bus, &rec, node, now, &sample, arrival.as_ref())
            }
            Some(Event::Newest(i)) => {
                let held = intake.slots[i].lock().expect("not poisoned").take();
                if let Some((sample, arrival)) = held {
                    feed(bus, &rec, node, now, &sample, arrival.as_ref());
                }
            }
            Some(Event::Presence(who, up)) => {
                // Another agent's, not one of this node's own.
                if up && !tokens.contains_key(&who) {
                    publishers.presence_up();
                }
                node.handle(now, Input::Presence { who, up })
            }
            Some(Event::Side(input)) => node.handle(now, input),
            Some(Event::Gained) | None => {}
        }
        publishers.put_gained(bus, &rec).await?;
        // Serve what is due even while samples keep coming.
        timeout_due(&rec, node, now);
    }
    drop(tokens);
    // The listeners before the subscriptions: Zenoh checks each subscription's
    // end against every listener of the session.
    publishers.count(bus);
    drop(intake);
    Ok(notices)
}

/// A node's way in: its subscriptions and its fleet's presence, each sample
/// into one bounded queue (or a keep-newest slot that wakes the queue).
/// Its fields drop in order: the subscriptions before the queue they fill.
struct Intake {
    _presence: zenoh::pubsub::Subscriber<()>,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    rx: mpsc::Receiver<Event>,
    slots: Vec<Slot>,
}

/// A keep-newest subscription's newest sample, not yet handed over.
type Slot = Arc<Mutex<Option<(Sample, Option<Arrival>)>>>;

impl Intake {
    async fn declare<N: Node>(
        bus: &Bus,
        node: &N,
        tx: mpsc::Sender<Event>,
        rx: mpsc::Receiver<Event>,
    ) -> Result<Intake> {
        let mut subscribers = Vec::new();
        let mut slots: Vec<Slot> = Vec::new();
        for (i, sub) in node.subscriptions().into_iter().enumerate() {
            let expr = bus.fleet.select(&sub.selector);
            let (tx, drops, agent) = (tx.clone(), bus.drops.clone(), bus.agent.clone());
            let tracing = bus.hops.is_some();
            let slot: Slot = Arc::default();
            slots.push(slot.clone());
            let newest_only = sub.newest_only;
            let callback = move |sample: Sample| {
                let arrival = Arrival::now(tracing);
                if newest_only {
                    let mut held = slot.lock().expect("not poisoned");
                    if held.replace((sample, arrival)).is_some() {
                        let what = format!(
                            "older sample on {}",
                            held.as_ref().map_or("", |(s, _)| s.key_expr().as_str())
                        );
                        drops.count(&agent, DropReason::Superseded, &what);
                    } else if tx.try_send(Event::Newest(i)).is_err() {
                        overflow(&drops, &agent, &"a keep-newest wake-up");
                    }
                } else if let Err(e) = tx.try_send(Event::Sample(sample, arrival)) {
                    let key = match &e {
                        mpsc::error::TrySendError::Full(Event::Sample(s, _)) => {
                            s.key_expr().to_string()
                        }
                        _ => String::new(),
                    };
                    overflow(&drops, &agent, &key);
                }
            };
            let subscriber = bus
                .session
                .declare_subscriber(expr.clone())
                .callback(callback)
                .await
                .map_err(RuntimeError::declare("subscribe to", expr.clone()))?;
            subscribers.push(subscriber);
        }
        let presence = Intake::presence(bus, tx).await?;
        Ok(Intake {
            _presence: presence,
            _subscribers: subscribers,
            rx,
            slots,
        })
    }

    /// Every change of a token of the fleet, each once.
    async fn presence(bus: &Bus, tx: mpsc::Sender<Event>) -> Result<zenoh::pubsub::Subscriber<()>> {
        let expr = bus.fleet.select(&Selector::Alive);
        let (fleet, drops, agent) = (bus.fleet.clone(), bus.drops.clone(), bus.agent.clone());
        let seen: Mutex<HashSet<Who>> = Mutex::default();
        bus.session
            .liveliness()
            .declare_subscriber(expr.clone())
            .history(true)
            .callback(move |sample| {
                let Some(Key::Alive(who)) = fleet.parse(sample.key_expr().as_str()) else {
                    return;
                };
                let up = sample.kind() == SampleKind::Put;
                let changed = {
                    let mut seen = seen.lock().expect("not poisoned");
                    if up {
                        seen.insert(who.clone())
                    } else {
                        seen.remove(&who)
                    }
                };
                if changed && tx.try_send(Event::Presence(who, up)).is_err() {
                    overflow(&drops, &agent, &"a presence change");
                }
            })
            .await
            .map_err(RuntimeError::declare("watch", expr))
    }
}

/// Runs the node's timeout if it is due by `now`; whether it was.
fn timeout_due<N: Node>(rec: &Recorder, node: &mut N, now: Instant) -> bool {
    if node.poll_timeout().is_some_and(|t| t <= now) {
        node.handle_timeout(now);
        rec.timeout(now);
        return true;
    }
    false
}

/// Decodes `sample` by its key and hands it to `node` (the bus counts why
/// not); traced as handed over by Zenoh at `arrival`.
fn feed<N: Node>(
    bus: &Bus,
    rec: &Recorder,
    node: &mut N,
    now: Instant,
    sample: &Sample,
    arrival: Option<&Arrival>,
) {
    if let Some(input) = bus.input(sample) {
        let tick = match (&input, rec.on()) {
            (Input::Sample { key, payload, .. }, true) => Some((key.clone(), payload.tick())),
            _ => None,
        };
        node.handle(now, input);
        if let Some((key, tick)) = tick {
            rec.fed(&key, tick, arrival, now);
        }
    }
}

/// The next side input; never, without a queue or once it closed.
async fn recv_side(inputs: &mut Option<mpsc::Receiver<Input>>) -> Option<Input> {
    match inputs {
        Some(rx) => match rx.recv().await {
            Some(input) => Some(input),
            None => {
                *inputs = None;
                std::future::pending().await
            }
        },
        None => std::future::pending().await,
    }
}

async fn sleep_until(at: Option<Instant>) {
    match at {
        Some(at) => tokio::time::sleep_until(at.into()).await,
        None => std::future::pending().await,
    }
}

/// Now as Unix time (ms): the one wall-clock reading, to line a robot's stop
/// up with a fault made by another process.
pub fn unix_ms() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::SystemTime::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64() * 1e3)
}
