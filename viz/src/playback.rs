//! Recordings of `formation record`: read back (the raw samples, the
//! recorder's account of itself, what they hold of what was published), and
//! served to Foxglove: their watch channels (everything but the raw Zenoh
//! samples) at their recorded times, with the app's play, pause, speed and seek.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use formation_wire::codec::{WIRE_VERSION, version_of};
use formation_wire::keys::Key;
use foxglove::websocket::{
    Capability, ChannelView, Client, PlaybackCommand, PlaybackControlRequest, PlaybackState,
    PlaybackStatus, ServerListener,
};
use tokio::time::Instant;

use crate::live::{LiveServer, VizError};
use crate::scene::ChannelMessage;

/// Every message of an MCAP recording to `f`, in file order, and why the
/// file ended early if it did (a recorder that was killed): what was written
/// before is still read.
pub fn each_message(
    path: &Path,
    f: impl FnMut(mcap::Message<'_>),
) -> Result<Option<String>, VizError> {
    RecordingFile::read(path)?.each_message(f)
}

/// The raw samples of a recording in time order, and why the file ended
/// early if it did: [`RecordingFile::raw_samples`].
pub fn raw_samples(path: &Path) -> Result<(Vec<Recorded>, Option<String>), VizError> {
    RecordingFile::read(path)?.raw_samples()
}

/// The metadata record in which the recorder accounts for itself: samples
/// recorded and lost by key (`recorded/<key>`, `lost/<key>`), and its queue.
pub const RECORDER_METADATA: &str = "formation.recorder";

/// One raw sample of a recording: the key and encoding it was published
/// with, when it was received (ns since the epoch) and its bytes.
pub struct Recorded {
    /// The sample's full Zenoh key.
    pub key: String,
    /// Its Zenoh encoding, as text.
    pub encoding: String,
    /// Its receive time (ns).
    pub log_time: u64,
    /// Its payload, exactly as published.
    pub payload: Vec<u8>,
}

/// A recording read into memory once, for all that is asked of it.
pub struct RecordingFile {
    path: std::path::PathBuf,
    bytes: Vec<u8>,
}

impl RecordingFile {
    /// The file at `path`.
    pub fn read(path: &Path) -> Result<RecordingFile, VizError> {
        let bytes = std::fs::read(path)
            .map_err(|e| VizError::Recording(format!("cannot read {}: {e}", path.display())))?;
        Ok(RecordingFile {
            path: path.to_path_buf(),
            bytes,
        })
    }

    fn not_mcap(&self, e: mcap::McapError) -> VizError {
        VizError::Recording(format!(
            "{} is not an MCAP recording: {e}",
            self.path.display()
        ))
    }

    /// Every message to `f`, in file order, and why the file ended early if it did.
    pub fn each_message(
        &self,
        mut f: impl FnMut(mcap::Message<'_>),
    ) -> Result<Option<String>, VizError> {
        let stream = mcap::MessageStream::new(&self.bytes).map_err(|e| self.not_mcap(e))?;
        for m in stream {
            match m {
                Ok(m) => f(m),
                Err(e) => return Ok(Some(e.to_string())),
            }
        }
        Ok(None)
    }

    /// The raw samples in time order, and why the file ended early if it
    /// did (a recorder that was killed): what was written before is still read.
    pub fn raw_samples(&self) -> Result<(Vec<Recorded>, Option<String>), VizError> {
        let mut out = Vec::new();
        let truncated = self.each_message(|m| {
            let meta = &m.channel.metadata;
            if crate::raw::is_raw(meta)
                && let Some(payload) = crate::raw::payload(&m.channel.message_encoding, &m.data)
            {
                out.push(Recorded {
                    key: meta[crate::raw::META_KEY].clone(),
                    encoding: meta[crate::raw::META_ENCODING].clone(),
                    log_time: m.log_time,
                    payload,
                });
            }
        })?;
        if let (true, Some(why)) = (out.is_empty(), &truncated) {
            return Err(VizError::Recording(format!(
                "{} holds no readable sample: {why}",
                self.path.display()
            )));
        }
        let other = out
            .iter()
            .find_map(|r| version_of(&r.encoding, &r.payload).filter(|v| *v != WIRE_VERSION));
        if let Some(version) = other {
            return Err(VizError::Recording(format!(
                "{} was recorded in wire version {version}, and this formation reads version \
                 {WIRE_VERSION} only: replay it with the formation that recorded it",
                self.path.display()
            )));
        }
        out.sort_by_key(|r| r.log_time);
        Ok((out, truncated))
    }

    /// The recorder's account ([`RECORDER_METADATA`]); `None` when the
    /// recorder did not end the file (it was killed).
    pub fn recorder_account(&self) -> Result<Option<BTreeMap<String, String>>, VizError> {
        let options = mcap::read::Options::IgnoreEndMagic.into();
        let records = mcap::read::LinearReader::new_with_options(&self.bytes, options)
            .map_err(|e| self.not_mcap(e))?;
        // A cut file ends in an error where the cut is: no account lies past it.
        Ok(records.map_while(Result::ok).find_map(|r| match r {
            mcap::records::Record::Metadata(m) if m.name == RECORDER_METADATA => Some(m.metadata),
            _ => None,
        }))
    }
}

/// Samples of `fleet` in recordings, by key relative to the fleet: what
/// each file reads back, a killed recorder's up to its last chunk.
pub fn count_by_key(paths: &[PathBuf], fleet: &str) -> Result<BTreeMap<String, u64>, VizError> {
    let mut counts = BTreeMap::new();
    for path in paths {
        let (samples, _) = raw_samples(path)?;
        for r in samples {
            if let Some((f, key)) = Key::split(&r.key)
                && f == fleet
            {
                *counts.entry(key.relative()).or_default() += 1;
            }
        }
    }
    Ok(counts)
}

/// What a recording holds of what the publishers sent, by key.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Account {
    /// Samples published on the recorded keys.
    pub published: u64,
    /// Samples the recording holds of them.
    pub recorded: u64,
    /// Keys with fewer samples recorded than published, and how many fewer.
    pub lost: BTreeMap<String, u64>,
    /// Keys with more recorded than published (a publisher that did not
    /// report, as one killed), and how many more.
    pub unaccounted: BTreeMap<String, u64>,
}

impl Account {
    /// `recorded` against `sent`, key by key.
    pub fn of(sent: &BTreeMap<String, u64>, recorded: &BTreeMap<String, u64>) -> Account {
        let mut a = Account::default();
        for key in sent.keys().chain(recorded.keys()) {
            if a.lost.contains_key(key) || a.unaccounted.contains_key(key) {
                continue;
            }
            let (s, r) = (
                sent.get(key).copied().unwrap_or(0),
                recorded.get(key).copied().unwrap_or(0),
            );
            if s > r {
                a.lost.insert(key.clone(), s - r);
            } else if r > s {
                a.unaccounted.insert(key.clone(), r - s);
            }
        }
        a.published = sent.values().sum();
        a.recorded = recorded.values().sum();
        a
    }

    /// One line: how much of what was published the recording holds, and what it lost.
    pub fn line(&self) -> String {
        let list = |m: &BTreeMap<String, u64>| {
            let mut v: Vec<String> = m.iter().map(|(k, n)| format!("{k} {n}")).collect();
            if v.len() > 8 {
                let more = v.len() - 8;
                v.truncate(8);
                v.push(format!("and {more} more keys"));
            }
            v.join(", ")
        };
        let lost: u64 = self.lost.values().sum();
        let mut line = format!(
            "{} of {} samples published; lost {}",
            self.recorded,
            self.published,
            if lost == 0 {
                "none".to_string()
            } else {
                format!("{lost}: {}", list(&self.lost))
            }
        );
        if !self.unaccounted.is_empty() {
            line += &format!("; more than published: {}", list(&self.unaccounted));
        }
        line
    }
}

/// The watch messages of a recording in time order (each stamped with its
/// record time), and why it ended early if it did.
pub fn read(path: &Path) -> Result<(Vec<ChannelMessage>, Option<String>), VizError> {
    let mut out = Vec::new();
    // One schema per channel, shared by its messages.
    let mut schemas: HashMap<u16, Arc<foxglove::Schema>> = HashMap::new();
    let truncated = each_message(path, |m| {
        let Some(schema) = m.channel.schema.as_ref() else {
            return; // no view channel
        };
        if crate::raw::is_raw(&m.channel.metadata) {
            return; // a raw Zenoh sample, for `formation replay`
        }
        let schema = schemas.entry(m.channel.id).or_insert_with(|| {
            Arc::new(foxglove::Schema::new(
                schema.name.clone(),
                schema.encoding.clone(),
                schema.data.to_vec(),
            ))
        });
        out.push(ChannelMessage {
            topic: m.channel.topic.clone(),
            schema: schema.clone(),
            encoding: if m.channel.message_encoding == "protobuf" {
                "protobuf"
            } else {
                "json"
            },
            data: m.data.into_owned(),
            time_ns: m.log_time,
        });
    })?;
    if out.is_empty() {
        return Err(VizError::Recording(format!(
            "{} holds no view message{}",
            path.display(),
            truncated.map_or(String::new(), |t| format!(": {t}"))
        )));
    }
    out.sort_by_key(|f| f.time_ns);
    Ok((out, truncated))
}

/// What the app asked for, shared between its requests and the player.
struct Control {
    playing: bool,
    speed: f32,
    seek: Option<u64>,
    current: u64,
    subscribed: bool,
}

struct Listener(Arc<Mutex<Control>>);

impl ServerListener for Listener {
    fn on_subscribe(&self, _client: Client, _channel: ChannelView) {
        self.0.lock().expect("not poisoned").subscribed = true;
    }

    fn on_playback_control_request(&self, r: PlaybackControlRequest) -> Option<PlaybackState> {
        let mut c = self.0.lock().expect("not poisoned");
        c.playing = r.playback_command == PlaybackCommand::Play;
        if r.playback_speed.is_finite() && r.playback_speed > 0.0 {
            c.speed = r.playback_speed;
        }
        if let Some(t) = r.seek_time {
            c.seek = Some(t);
            c.current = t;
        }
        Some(PlaybackState {
            status: if c.playing {
                PlaybackStatus::Playing
            } else {
                PlaybackStatus::Paused
            },
            current_time: c.current,
            playback_speed: c.speed,
            did_seek: r.seek_time.is_some(),
            request_id: Some(r.request_id),
        })
    }
}

/// What a playback did.
#[derive(Debug, Default)]
pub struct PlaybackStats {
    /// Messages sent.
    pub sent: u64,
    /// Seeks the app asked for.
    pub seeks: u64,
}

/// Serves `messages` on `addr` until `stop` resolves: it waits for a viewer to
/// subscribe, then plays at `speed` (the app may pause, seek and change speed);
/// at the end it holds, and a seek plays again. `ready` hears the address.
pub async fn serve(
    messages: &[ChannelMessage],
    addr: &str,
    speed: f32,
    ready: impl FnOnce(&str),
    stop: impl std::future::Future<Output = ()>,
) -> Result<PlaybackStats, VizError> {
    let (first, last) = (messages[0].time_ns, messages[messages.len() - 1].time_ns);
    let control = Arc::new(Mutex::new(Control {
        playing: true,
        speed,
        seek: None,
        current: first,
        subscribed: false,
    }));
    let mut server = LiveServer::start(
        addr,
        "formation replay",
        &[Capability::PlaybackControl],
        Some(Arc::new(Listener(control.clone()))),
        Some((first, last)),
    )
    .await?;
    // Every channel is advertised before the first message, so none is missed.
    for m in messages {
        server.channel(&m.topic, &m.schema, m.encoding)?;
    }
    ready(server.addr());
    let mut stats = PlaybackStats::default();
    tokio::pin!(stop);
    let tick = Duration::from_millis(20);
    // Until a viewer subscribes, nothing plays.
    while !control.lock().expect("not poisoned").subscribed {
        tokio::select! {
            _ = &mut stop => { server.stop().await; return Ok(stats); }
            _ = tokio::time::sleep(tick) => {}
        }
    }
    let mut next = 0;
    let mut anchor = (Instant::now(), first);
    let mut ended = false;
    loop {
        let (playing, speed, seek) = {
            let mut c = control.lock().expect("not poisoned");
            (c.playing, c.speed, c.seek.take())
        };
        if let Some(t) = seek {
            stats.seeks += 1;
            next = messages.partition_point(|m| m.time_ns < t);
            anchor = (Instant::now(), t);
            ended = false;
            server.set_time(t);
        }
        if !playing {
            anchor = (
                Instant::now(),
                control.lock().expect("not poisoned").current,
            );
        }
        let due = messages.get(next).filter(|_| playing).map(|m| {
            let ahead = Duration::from_nanos(m.time_ns.saturating_sub(anchor.1));
            anchor.0 + ahead.div_f32(speed)
        });
        match due {
            Some(due) if due <= Instant::now() => {
                let m = &messages[next];
                server.publish(m)?;
                server.set_time(m.time_ns);
                control.lock().expect("not poisoned").current = m.time_ns;
                stats.sent += 1;
                next += 1;
                continue;
            }
            None if playing && !ended => {
                ended = true;
                if let Some(h) = server.handle() {
                    h.broadcast_playback_state(PlaybackState {
                        status: PlaybackStatus::Ended,
                        current_time: last,
                        playback_speed: speed,
                        did_seek: false,
                        request_id: None,
                    });
                }
            }
            _ => {}
        }
        let wake = due.map_or(Instant::now() + tick, |d| d.min(Instant::now() + tick));
        tokio::select! {
            _ = &mut stop => break,
            _ = tokio::time::sleep_until(wake) => {}
        }
    }
    server.stop().await;
    Ok(stats)
}
