//! The live Foxglove view over Zenoh: every sample and presence change under a
//! key expression, through a [`Tap`] (a slow viewer drops samples, counted,
//! and never holds up the fleet), into a [`Watch`] and its Foxglove server.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use formation_sim::scenario::Scenario;
use formation_viz::logs::{LogLine, LogTap};
use formation_viz::{live::LiveServer, pace::Pace, scene::ChannelMessage, watch::Watch};
use formation_wire::codec::Format;
use formation_wire::keys::{DEFAULT_FLEET, Fleet, Key};
use formation_wire::protocol::Payload;
use tokio::sync::{mpsc, oneshot};
use zenoh::Session;

use crate::error::{Result, RuntimeError};
use crate::tap::{Heard, Tap};

/// How many samples wait for the watch before new ones are dropped.
pub const QUEUE: usize = 8192;

/// How often a paced watch sends what it holds, on the wall clock, if no
/// sample has made it send, and looks at what its clients read.
const FLUSH: Duration = Duration::from_millis(250);

/// What a watch did.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct WatchStats {
    /// Samples shown.
    pub samples: u64,
    /// Messages sent to the viewers.
    pub messages: u64,
    /// Samples dropped because the watch's queue was full.
    pub dropped: u64,
    /// Messages not sent to clients that read slower than the watch sent.
    pub held_back: u64,
    /// Samples that were no formation payload.
    pub undecodable: u64,
}

/// A live watch running on a session, on a thread of its own.
pub struct Running {
    stop: oneshot::Sender<()>,
    done: oneshot::Receiver<Result<WatchStats>>,
    thread: std::thread::JoinHandle<()>,
    heard: Arc<AtomicU64>,
    addr: String,
}

/// Starts a Foxglove server on `addr` (HOST:PORT) showing `fleet`, or the
/// fleets under the default one by turns (those of `formation run`), as
/// `session` hears them; `s` gives the nominal positions and the threshold.
/// The watch's log panel gets the events of `logs` too; it sends at `pace`.
/// It runs on a thread of its own in the ordinary scheduling class, so that
/// a fleet in the realtime class in this process never waits behind it.
pub async fn start(
    addr: &str,
    s: &Scenario,
    fleet: Option<Fleet>,
    session: &Session,
    logs: &LogTap,
    pace: Pace,
) -> Result<Running> {
    let viewer = Watch::new(
        s.clone(),
        fleet.as_ref().map(|f| f.name().to_string()),
        Duration::from_secs(1),
    )
    .paced(pace);
    let heard = Arc::new(AtomicU64::new(0));
    let expr = match &fleet {
        Some(f) => f.all(),
        None => Fleet::new(DEFAULT_FLEET).expect("the default fleet").all(),
    };
    let (logs, session, addr) = (logs.listen(1024), session.clone(), addr.to_string());
    let (started_tx, started) = oneshot::channel();
    let (stop, stopped) = oneshot::channel();
    let (done_tx, done) = oneshot::channel();
    let counter = heard.clone();
    let thread = move || {
        if let Err(why) = crate::sched::leave_realtime() {
            tracing::warn!("the watch keeps the fleet's scheduling class: {why}");
        }
        let rt = match tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
        {
            Ok(rt) => rt,
            Err(e) => {
                let why = format!("cannot start the watch's runtime: {e}");
                let _ = started_tx.send(Err(RuntimeError::Config(why)));
                return;
            }
        };
        let watched = rt.block_on(async {
            let server = match LiveServer::start(&addr, "formation", &[], None, None).await {
                Ok(server) => server,
                Err(e) => {
                    let _ = started_tx.send(Err(e.into()));
                    return None;
                }
            };
            let _ = started_tx.send(Ok(server.addr().to_string()));
            let view = WatchServer {
                viewer,
                server,
                stats: WatchStats::default(),
                heard: counter,
                fleet,
                advertised: None,
            };
            Some(view.watch(&session, &expr, logs, stopped).await)
        });
        // If this is the session's last handle, dropping it closes the
        // session, which Zenoh refuses to do inside a current-thread runtime:
        // it goes first, outside, and then the watch says it is done.
        drop(session);
        if let Some(watched) = watched {
            let _ = done_tx.send(watched);
        }
    };
    let thread = std::thread::Builder::new()
        .name("watch".into())
        .spawn(thread)
        .map_err(|e| RuntimeError::Config(format!("cannot start the watch's thread: {e}")))?;
    let addr = started
        .await
        .map_err(|_| RuntimeError::Config("the watch's thread ended at its start".into()))??;
    Ok(Running {
        stop,
        done,
        thread,
        heard,
        addr,
    })
}

impl Running {
    /// Where the Foxglove app connects, HOST:PORT.
    pub fn addr(&self) -> &str {
        &self.addr
    }

    /// Samples shown so far.
    pub fn heard(&self) -> u64 {
        self.heard.load(Ordering::Relaxed)
    }

    /// Stops the watch and its server, and waits for its thread to end.
    pub async fn stop(self) -> Result<WatchStats> {
        let _ = self.stop.send(());
        let failed = || RuntimeError::Config("the watch's thread failed".into());
        let stats = self.done.await.map_err(|_| failed())?;
        // What the thread does after it reported (closing its session) may fail too.
        let thread = self.thread;
        tokio::task::spawn_blocking(move || thread.join())
            .await
            .map_err(|_| failed())?
            .map_err(|_| failed())?;
        stats
    }
}

/// A Foxglove server and what it shows.
struct WatchServer {
    viewer: Watch,
    server: LiveServer,
    stats: WatchStats,
    heard: Arc<AtomicU64>,
    /// The fleet asked for, if one was.
    fleet: Option<Fleet>,
    /// The fleet whose channels were advertised last (`Some("")`: the
    /// watch's own, before any fleet).
    advertised: Option<String>,
}

impl WatchServer {
    /// Tells the clients of every channel the watch may send on, once for
    /// each fleet it shows: a client subscribes only to what it was told of.
    fn advertise(&mut self) -> Result<()> {
        let shown = self.viewer.fleet().map(str::to_string);
        if self.advertised.is_some() && self.advertised == shown {
            return Ok(());
        }
        for c in self.viewer.channels() {
            self.server.channel(&c.topic, &c.schema, c.encoding)?;
        }
        self.advertised = Some(shown.unwrap_or_default());
        Ok(())
    }

    /// Hears from Zenoh what the channels the clients read are made from,
    /// and no more: a watch with no client hears the clock alone.
    async fn follow(&mut self, session: &Session, tap: &mut Tap) -> Result<()> {
        let server = &self.server;
        let wanted: Vec<String> = self
            .viewer
            .wanted(&|topic| server.reads(topic))
            .iter()
            .map(|selector| match &self.fleet {
                Some(f) => f.select(selector),
                None => Fleet::new(DEFAULT_FLEET)
                    .expect("the default fleet")
                    .within(selector),
            })
            .collect();
        let gone: Vec<String> = tap
            .hearing()
            .filter(|e| !wanted.iter().any(|w| w == e))
            .map(str::to_string)
            .collect();
        for expr in gone {
            tap.unhear(&expr);
        }
        for expr in &wanted {
            tap.hear(session, expr).await?;
        }
        Ok(())
    }

    /// Shows what `session` hears under `expr`, and `logs`, until `stop`.
    async fn watch(
        mut self,
        session: &Session,
        expr: &str,
        mut logs: mpsc::Receiver<LogLine>,
        mut stop: oneshot::Receiver<()>,
    ) -> Result<WatchStats> {
        let mut tap = Tap::new(QUEUE).with_presence(session, expr).await?;
        self.advertise()?;
        self.follow(session, &mut tap).await?;
        let started = Instant::now();
        let mut messages = Vec::new();
        // A paced watch holds the last period until the next sample: when
        // the fleet pauses or ends, this sends it.
        let mut flush = tokio::time::interval(FLUSH);
        loop {
            tokio::select! {
                heard = tap.recv() => match heard {
                    Some(heard) => self.heard(heard, started.elapsed(), &mut messages),
                    None => break,
                },
                Some(line) = logs.recv() => {
                    self.viewer.log(line.level, &line.target, &line.message, &mut messages);
                }
                _ = flush.tick() => {
                    self.viewer.flush(&mut messages);
                    self.advertise()?;
                    self.follow(session, &mut tap).await?;
                }
                _ = &mut stop => break,
            }
            if messages.is_empty() {
                continue;
            }
            for m in messages.drain(..) {
                self.server.publish(&m)?;
                self.stats.messages += 1;
            }
            self.server.set_time(self.viewer.time_ns());
        }
        tap.close();
        self.stats.dropped += tap.lost().values().sum::<u64>();
        self.stats.held_back = self.server.held_back();
        self.server.stop().await;
        Ok(self.stats)
    }

    fn heard(&mut self, heard: Heard, now: Duration, out: &mut Vec<ChannelMessage>) {
        let now = now.as_nanos() as u64;
        if let Some(up) = heard.presence {
            if let Some((fleet, Key::Alive(who))) = Key::split(&heard.key) {
                self.viewer.presence(fleet, &who, up, out);
            }
            return;
        }
        let Some((fleet, key)) = Key::split(&heard.key) else {
            self.stats.undecodable += 1;
            return;
        };
        let format = Format::of_encoding(&heard.encoding);
        match Payload::decode(&key, &heard.payload, format) {
            Some(Ok(payload)) => {
                self.stats.samples += 1;
                self.heard.fetch_add(1, Ordering::Relaxed);
                self.viewer.sample(fleet, &key, &payload, now, out);
            }
            _ => self.stats.undecodable += 1,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bus::NetConfig;

    /// The run that started the watch may close its own handle of the
    /// session first: the watch's is then the last, and closes the session
    /// off its current-thread runtime (inside it, Zenoh panics).
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_watch_whose_session_handle_is_the_last_stops_cleanly() {
        let net = NetConfig {
            listen: vec!["tcp/127.0.0.1:0".into()],
            no_multicast_scouting: true,
            ..NetConfig::default()
        };
        let session = net.open().await.unwrap();
        let logs = LogTap::default();
        let watch = start(
            "127.0.0.1:0",
            &Scenario::paper(),
            None,
            &session,
            &logs,
            Pace::Every,
        )
        .await
        .unwrap();
        drop(session);
        let stats = tokio::time::timeout(Duration::from_secs(20), watch.stop())
            .await
            .expect("the watch stops in time")
            .expect("the watch's thread ends well");
        assert_eq!(stats.undecodable, 0);
    }
}
