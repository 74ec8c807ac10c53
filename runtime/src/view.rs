//! The live Foxglove view over Zenoh: every sample and presence change under a
//! key expression, through a bounded queue (a slow viewer drops samples, counted,
//! and never holds up the fleet), into a [`Viewer`] and its Foxglove server.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use formation_viz::logs::LogLine;
use formation_viz::{LiveServer, Viewer};
use formation_wire::codec::Format;
use formation_wire::keys::Key;
use formation_wire::protocol::Payload;
use tokio::sync::mpsc;
use zenoh::Session;
use zenoh::sample::{Sample, SampleKind};

use crate::error::{Result, RuntimeError};

/// How many samples wait for the view before new ones are dropped.
pub const QUEUE: usize = 8192;

/// What a view has done so far.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct ViewStats {
    /// Samples shown.
    pub samples: u64,
    /// Frames sent to the viewers.
    pub frames: u64,
    /// Samples dropped because the view's queue was full.
    pub dropped: u64,
    /// Samples that were no formation payload.
    pub undecodable: u64,
}

/// A Foxglove server and what it shows, carried from one fleet to the next.
pub struct LiveView {
    /// Which fleet is shown and how.
    pub viewer: Viewer,
    /// Where the viewers connect.
    pub server: LiveServer,
    /// This process's log, if it goes to the view too.
    pub logs: Option<mpsc::Receiver<LogLine>>,
    /// Counts so far.
    pub stats: ViewStats,
    /// Samples heard, for whoever waits to know the view hears the fleet.
    pub heard: Arc<AtomicU64>,
}

enum Heard {
    Sample(Sample),
    Presence(Sample),
}

fn format_of(sample: &Sample) -> Format {
    if sample
        .encoding()
        .to_string()
        .starts_with("application/json")
    {
        Format::Json
    } else {
        Format::Bincode
    }
}

impl LiveView {
    /// Shows what `session` hears under `expr` until `stop` resolves.
    pub async fn watch(
        mut self,
        session: &Session,
        expr: &str,
        stop: impl std::future::Future<Output = ()>,
    ) -> Result<LiveView> {
        let (tx, mut rx) = mpsc::channel::<Heard>(QUEUE);
        let dropped = Arc::new(AtomicU64::new(0));
        let declare_error = |e: zenoh::Error| RuntimeError::Declare {
            what: "watch",
            key: expr.to_string(),
            reason: e.to_string(),
        };
        let samples = {
            let (tx, dropped) = (tx.clone(), dropped.clone());
            session
                .declare_subscriber(expr.to_string())
                .callback(move |s| {
                    if tx.try_send(Heard::Sample(s)).is_err() {
                        dropped.fetch_add(1, Ordering::Relaxed);
                    }
                })
                .await
                .map_err(declare_error)?
        };
        let presence = {
            let (tx, dropped) = (tx.clone(), dropped.clone());
            session
                .liveliness()
                .declare_subscriber(expr.to_string())
                .history(true)
                .callback(move |s| {
                    if tx.try_send(Heard::Presence(s)).is_err() {
                        dropped.fetch_add(1, Ordering::Relaxed);
                    }
                })
                .await
                .map_err(declare_error)?
        };
        drop(tx);
        let started = Instant::now();
        let mut frames = Vec::new();
        tokio::pin!(stop);
        loop {
            let mut logs = self.logs.take();
            let line = async {
                match logs.as_mut() {
                    Some(rx) => rx.recv().await,
                    None => std::future::pending().await,
                }
            };
            tokio::select! {
                heard = rx.recv() => {
                    self.logs = logs;
                    let Some(heard) = heard else { break };
                    self.heard(heard, started.elapsed(), &mut frames);
                }
                Some(line) = line => {
                    self.logs = logs;
                    self.viewer.log(line.level, &line.target, &line.message, &mut frames);
                }
                _ = &mut stop => { self.logs = logs; break; }
            }
            for f in frames.drain(..) {
                self.server
                    .publish(&f)
                    .map_err(|e| RuntimeError::Config(e.to_string()))?;
                self.stats.frames += 1;
            }
            self.server.set_time(self.viewer.time_ns());
        }
        drop(samples);
        drop(presence);
        self.stats.dropped += dropped.load(Ordering::Relaxed);
        Ok(self)
    }

    fn heard(&mut self, heard: Heard, now: Duration, out: &mut Vec<formation_viz::Frame>) {
        let now = now.as_nanos() as u64;
        match heard {
            Heard::Sample(s) => {
                let Some((fleet, key)) = Key::split(s.key_expr().as_str()) else {
                    self.stats.undecodable += 1;
                    return;
                };
                let bytes = s.payload().to_bytes();
                match Payload::decode(&key, &bytes, format_of(&s)) {
                    Some(Ok(payload)) => {
                        self.stats.samples += 1;
                        self.heard.fetch_add(1, Ordering::Relaxed);
                        self.viewer.sample(fleet, &key, &payload, now, out);
                    }
                    _ => self.stats.undecodable += 1,
                }
            }
            Heard::Presence(s) => {
                if let Some((fleet, Key::Alive(who))) = Key::split(s.key_expr().as_str()) {
                    let up = s.kind() == SampleKind::Put;
                    self.viewer.presence(fleet, &who, up, out);
                }
            }
        }
    }
}
