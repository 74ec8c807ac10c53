//! One way in for whoever only listens (the recorder, the watch, the monitor,
//! the ROS 2 face, the fault rig): every sample under some key expressions, and
//! their tokens' changes, through one bounded queue that loses and counts by key
//! rather than hold up the fleet. Nodes get their inputs from the driver.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{SystemTime, UNIX_EPOCH};

use tokio::sync::mpsc;
use zenoh::Session;
use zenoh::pubsub::Subscriber;
use zenoh::sample::{Sample, SampleKind};

use crate::error::{Result, RuntimeError};

/// One sample as a tap heard it.
#[derive(Clone, Debug)]
pub struct Heard {
    /// Its full key.
    pub key: String,
    /// Its encoding, as text.
    pub encoding: String,
    /// Its payload, exactly as published.
    pub payload: Vec<u8>,
    /// When the tap received it (ns since the epoch).
    pub received_ns: u64,
    /// When it was published, where the sample carries a timestamp (ns since
    /// the epoch); else the receive time.
    pub published_ns: u64,
    /// For a token under the tap's expressions: whether it came (`true`) or went.
    pub presence: Option<bool>,
}

/// The queue's account: samples lost to a full queue by key, and its peak.
#[derive(Default)]
struct Counts {
    heard: AtomicU64,
    lost: Mutex<BTreeMap<String, u64>>,
    peak: AtomicUsize,
}

/// A bounded, counted intake of everything under some key expressions.
pub struct Tap {
    rx: mpsc::Receiver<Heard>,
    tx: Option<mpsc::Sender<Heard>>,
    /// For subscribers added while it is read ([`Tap::hear`]).
    weak: mpsc::WeakSender<Heard>,
    subscribers: Vec<Subscriber<()>>,
    /// Those of [`Tap::hear`], by key expression.
    hearing: BTreeMap<String, Subscriber<()>>,
    counts: Arc<Counts>,
    capacity: usize,
}

fn nanos(t: SystemTime) -> u64 {
    t.duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

impl Tap {
    /// A tap whose queue holds `capacity` samples, hearing nothing yet: add
    /// what it hears with [`Tap::with_samples`] and [`Tap::with_presence`].
    pub fn new(capacity: usize) -> Tap {
        let (tx, rx) = mpsc::channel(capacity.max(1));
        Tap {
            rx,
            weak: tx.downgrade(),
            tx: Some(tx),
            subscribers: Vec::new(),
            hearing: BTreeMap::new(),
            counts: Arc::new(Counts::default()),
            capacity: capacity.max(1),
        }
    }

    /// The callback that queues a sample, or counts it lost.
    fn enqueue(&self, presence: bool) -> impl Fn(Sample) + Send + Sync + 'static {
        // Read already, a tap lives while some subscriber does.
        let tx = self
            .tx
            .clone()
            .or_else(|| self.weak.upgrade())
            .expect("open while a subscriber lives");
        let (counts, capacity) = (self.counts.clone(), self.capacity);
        move |sample: Sample| {
            counts.heard.fetch_add(1, Ordering::Relaxed);
            let received_ns = nanos(SystemTime::now());
            let heard = Heard {
                key: sample.key_expr().to_string(),
                encoding: sample.encoding().to_string(),
                payload: sample.payload().to_bytes().into_owned(),
                received_ns,
                published_ns: sample
                    .timestamp()
                    .map_or(received_ns, |t| nanos(t.get_time().to_system_time())),
                presence: presence.then(|| sample.kind() == SampleKind::Put),
            };
            match tx.try_send(heard) {
                Ok(()) => {
                    let held = capacity - tx.capacity();
                    counts.peak.fetch_max(held, Ordering::Relaxed);
                }
                Err(mpsc::error::TrySendError::Full(h)) => {
                    *counts
                        .lost
                        .lock()
                        .expect("not poisoned")
                        .entry(h.key)
                        .or_default() += 1;
                }
                Err(mpsc::error::TrySendError::Closed(_)) => {}
            }
        }
    }

    /// Also hears every sample under `expr`.
    pub async fn with_samples(mut self, session: &Session, expr: &str) -> Result<Tap> {
        let subscriber = session
            .declare_subscriber(expr.to_string())
            .callback(self.enqueue(false))
            .await
            .map_err(RuntimeError::declare("subscribe to", expr.to_string()))?;
        self.subscribers.push(subscriber);
        Ok(self)
    }

    /// Also hears every token under `expr` come and go, those up already first.
    pub async fn with_presence(mut self, session: &Session, expr: &str) -> Result<Tap> {
        let subscriber = session
            .liveliness()
            .declare_subscriber(expr.to_string())
            .history(true)
            .callback(self.enqueue(true))
            .await
            .map_err(RuntimeError::declare("watch", expr.to_string()))?;
        self.subscribers.push(subscriber);
        Ok(self)
    }

    /// Hears every sample under `expr` from now on, while it is read (a
    /// watch follows what its clients read); nothing new if it does.
    pub async fn hear(&mut self, session: &Session, expr: &str) -> Result<()> {
        if self.hearing.contains_key(expr) || self.weak.strong_count() == 0 {
            return Ok(());
        }
        let subscriber = session
            .declare_subscriber(expr.to_string())
            .callback(self.enqueue(false))
            .await
            .map_err(RuntimeError::declare("subscribe to", expr.to_string()))?;
        self.hearing.insert(expr.to_string(), subscriber);
        Ok(())
    }

    /// Stops hearing what [`Tap::hear`] added for `expr`.
    pub fn unhear(&mut self, expr: &str) {
        self.hearing.remove(expr);
    }

    /// The expressions [`Tap::hear`] hears.
    pub fn hearing(&self) -> impl Iterator<Item = &str> {
        self.hearing.keys().map(String::as_str)
    }

    /// The next sample; `None` once the tap is closed and its queue drained.
    pub async fn recv(&mut self) -> Option<Heard> {
        // Its own sender only makes the callbacks: without it, the queue
        // ends when the subscribers go.
        self.tx = None;
        self.rx.recv().await
    }

    /// The next sample already queued, if any.
    pub fn try_recv(&mut self) -> Option<Heard> {
        self.rx.try_recv().ok()
    }

    /// Stops hearing: what is queued can still be read.
    pub fn close(&mut self) {
        self.subscribers.clear();
        self.hearing.clear();
        self.tx = None;
    }

    /// Samples heard so far, those queued and those lost.
    pub fn heard(&self) -> u64 {
        self.counts.heard.load(Ordering::Relaxed)
    }

    /// Samples lost to a full queue, by key.
    pub fn lost(&self) -> BTreeMap<String, u64> {
        self.counts.lost.lock().expect("not poisoned").clone()
    }

    /// The most samples the queue held at once.
    pub fn peak(&self) -> usize {
        self.counts.peak.load(Ordering::Relaxed)
    }

    /// How many samples the queue holds before it loses them.
    pub fn capacity(&self) -> usize {
        self.capacity
    }
}
