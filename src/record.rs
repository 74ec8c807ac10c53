//! `formation record` and `formation replay`: the fleet's traffic in MCAP, a raw
//! channel per (key, encoding) for exact replay, a decoded JSON channel per key
//! and the robots' poses for Foxglove; chunks closed every second, and what a
//! recorder could not keep up with dropped and counted by key.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use formation_viz::playback::Recorded;
use formation_viz::{raw, scene::ChannelMessage, watch::Watch};
use formation_wire::codec::Format;
use formation_wire::keys::{DEFAULT_FLEET, Fleet, Key, Role, Who};
use formation_wire::protocol::Payload;

use formation_runtime::bus::NetConfig;
use formation_runtime::tap::{Heard, Tap};
use formation_runtime::tools::{self, KeyFilter, Replayer};

use crate::flags::NetFlags;

/// Samples held between the network and the disk (about 10 s of a
/// 100-follower fleet); beyond it they are dropped and counted by key.
const QUEUE: usize = 65_536;

/// A recording holds, for every sample, a raw channel per (key, encoding) with
/// the original payload bytes (for exact replay), a decoded JSON channel per key
/// with a JSON Schema of its type (so that Foxglove plots every number), and the
/// robots' poses as `foxglove.PosesInFrame` for its 3D panel. Chunks are closed
/// every second, so a recorder that dies leaves a file readable up to its last
/// chunk; Ctrl-C (or SIGTERM) writes the summary and ends the file cleanly.
///
/// Between the network and the disk sits the runtime's bounded queue (a
/// `tap`): a recorder that
/// cannot keep up drops samples and counts them by key rather than push back
/// on the fleet's publishers. What it recorded and lost by key goes into the
/// file's metadata (`formation.recorder`) and the last line it prints.
#[derive(clap::Args)]
pub struct RecordArgs {
    /// The MCAP file to write.
    #[arg(long, default_value = "formation.mcap")]
    out: PathBuf,
    /// Key expressions to record (default `<fleet>/**` of every --fleet).
    #[arg(long)]
    keys: Vec<String>,
    /// Fleets to record; a sim started with `--await recorder` waits for this
    /// recorder (default formation/default).
    #[arg(long)]
    fleet: Vec<String>,
    /// Stop after this many seconds (default: at Ctrl-C).
    #[arg(long)]
    duration_s: Option<f64>,
    /// The scenario the fleet runs, for the watch channels' nominal positions
    /// and threshold.
    #[arg(long, default_value = "paper")]
    scenario: String,
    #[command(flatten)]
    net: NetFlags,
}

/// The MCAP file being written: channels are made as keys first appear.
struct Sink {
    writer: mcap::Writer<BufWriter<File>>,
    raw: HashMap<(String, String), u16>,
    /// The schema of the raw channels, once one is made.
    raw_schema: Option<u16>,
    /// The watch's channels by topic.
    views: HashMap<String, u16>,
    schemas: HashMap<(String, String), u16>,
    viewer: Watch,
    sequence: u32,
    samples: u64,
    /// Samples written, by key.
    per_key: BTreeMap<String, u64>,
}

impl Sink {
    fn create(path: &Path, viewer: Watch) -> Result<Sink> {
        let file =
            File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
        let writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .profile("")
            .library(concat!("formation ", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(file))
            .context("cannot start the MCAP file")?;
        Ok(Sink {
            writer,
            raw: HashMap::new(),
            raw_schema: None,
            views: HashMap::new(),
            schemas: HashMap::new(),
            viewer,
            sequence: 0,
            samples: 0,
            per_key: BTreeMap::new(),
        })
    }

    /// The channel of a watch message's topic, made with its schema the first time.
    fn view_channel(&mut self, frame: &ChannelMessage) -> Result<u16> {
        if let Some(id) = self.views.get(&frame.topic) {
            return Ok(*id);
        }
        let schema_key = (frame.schema.name.clone(), frame.schema.encoding.clone());
        let schema_id = match self.schemas.get(&schema_key) {
            Some(id) => *id,
            None => {
                let id = self.writer.add_schema(
                    &frame.schema.name,
                    &frame.schema.encoding,
                    &frame.schema.data,
                )?;
                self.schemas.insert(schema_key, id);
                id
            }
        };
        let id =
            self.writer
                .add_channel(schema_id, &frame.topic, frame.encoding, &BTreeMap::new())?;
        self.views.insert(frame.topic.clone(), id);
        Ok(id)
    }

    fn put(
        &mut self,
        channel_id: u16,
        log_time: u64,
        publish_time: u64,
        data: &[u8],
    ) -> Result<()> {
        self.sequence = self.sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time,
            publish_time,
        };
        Ok(self.writer.write_to_known_channel(&header, data)?)
    }

    fn write(&mut self, r: &Heard) -> Result<()> {
        let raw_key = (r.key.clone(), r.encoding.clone());
        let raw = match self.raw.get(&raw_key) {
            Some(id) => *id,
            None => {
                let schema = raw::schema();
                let schema = match self.raw_schema {
                    Some(id) => id,
                    None => *self.raw_schema.insert(self.writer.add_schema(
                        &schema.name,
                        &schema.encoding,
                        &schema.data,
                    )?),
                };
                let meta = raw::metadata(&r.key, &r.encoding);
                let id = self.writer.add_channel(
                    schema,
                    &format!("raw/{}", r.key),
                    raw::ENCODING,
                    &meta,
                )?;
                self.raw.insert(raw_key, id);
                id
            }
        };
        self.put(raw, r.received_ns, r.published_ns, &raw::wrap(&r.payload))?;
        // The live watch's channels too, stamped with the receive time like the raw ones.
        if let Some((fleet, key)) = Key::split(&r.key)
            && let Some(Ok(payload)) =
                Payload::decode(&key, &r.payload, Format::of_encoding(&r.encoding))
        {
            let mut frames = Vec::new();
            self.viewer
                .sample(fleet, &key, &payload, r.received_ns, &mut frames);
            for f in &frames {
                let id = self.view_channel(f)?;
                self.put(id, r.received_ns, r.published_ns, &f.data)?;
            }
        }
        self.samples += 1;
        *self.per_key.entry(r.key.clone()).or_default() += 1;
        Ok(())
    }

    /// The file's account of itself: samples recorded and lost by key, and the queue.
    fn write_account(&mut self, tap: &Tap) -> Result<()> {
        let mut metadata = BTreeMap::from([
            ("samples".to_string(), self.samples.to_string()),
            ("queue_capacity".to_string(), tap.capacity().to_string()),
            ("queue_peak".to_string(), tap.peak().to_string()),
        ]);
        for (key, n) in &self.per_key {
            metadata.insert(format!("recorded/{key}"), n.to_string());
        }
        for (key, n) in &tap.lost() {
            metadata.insert(format!("lost/{key}"), n.to_string());
        }
        self.writer.write_metadata(&mcap::records::Metadata {
            name: formation_viz::playback::RECORDER_METADATA.to_string(),
            metadata,
        })?;
        Ok(())
    }
}

pub async fn record(args: RecordArgs) -> Result<()> {
    let fleets: Vec<Fleet> = if args.fleet.is_empty() {
        vec![Fleet::new(DEFAULT_FLEET)?]
    } else {
        args.fleet
            .iter()
            .map(|f| Fleet::new(f))
            .collect::<Result<_, _>>()?
    };
    let keys: Vec<String> = if args.keys.is_empty() {
        fleets.iter().map(Fleet::all).collect()
    } else {
        args.keys.clone()
    };
    KeyFilter::parse(&keys)?;
    // What is subscribed already says which fleets; the watch follows them one at a time.
    let viewer = Watch::new(
        formation_sim::registry::load(&args.scenario)?,
        None,
        Duration::from_secs(1),
    );
    let mut sink = Sink::create(&args.out, viewer)?;
    let session = NetConfig::from(args.net.clone()).or_local()?.open().await?;
    let mut tap = Tap::new(QUEUE);
    for k in &keys {
        tap = tap.with_samples(&session, k).await?;
    }
    let mut tokens = Vec::new();
    for f in &fleets {
        let key = f.key(&Key::Alive(Who::new(Role::Recorder, 0)));
        tokens.push(tools::alive(&session, &key).await?);
    }
    eprintln!("recording {} to {}", keys.join(", "), args.out.display());
    let started = tokio::time::Instant::now();
    let until = args
        .duration_s
        .map(|s| started + Duration::from_secs_f64(s.max(0.0)));
    let mut flush = tokio::time::interval(Duration::from_secs(1));
    let silence = tokio::time::sleep(crate::watch::SILENCE);
    tokio::pin!(silence);
    let mut hinted = false;
    // Registered once, before the loop: a signal between two turns is kept, not lost.
    use tokio::signal::unix::{SignalKind, signal};
    let mut term = signal(SignalKind::terminate()).context("cannot watch SIGTERM")?;
    let mut interrupt = signal(SignalKind::interrupt()).context("cannot watch Ctrl-C")?;
    loop {
        tokio::select! {
            r = tap.recv() => match r {
                Some(r) => sink.write(&r)?,
                None => break,
            },
            // A closed chunk is on disk: a crash loses at most the last second.
            _ = flush.tick() => sink.writer.flush()?,
            _ = &mut silence, if !hinted => {
                hinted = true;
                if sink.samples == 0 {
                    let names: Vec<&str> = fleets.iter().map(Fleet::name).collect();
                    eprintln!("{}", crate::watch::silence_hint("the recorder", &names.join(", ")));
                }
            }
            _ = interrupt.recv() => break,
            _ = term.recv() => break,
            _ = async { match until { Some(t) => tokio::time::sleep_until(t).await, None => std::future::pending().await } } => break,
        }
    }
    tap.close();
    drop(tokens);
    while let Some(r) = tap.try_recv() {
        sink.write(&r)?;
    }
    sink.write_account(&tap)?;
    sink.writer
        .finish()
        .context("cannot finish the MCAP file")?;
    let size = std::fs::metadata(&args.out).map_or(0, |m| m.len());
    let lost = tap.lost();
    eprintln!(
        "recorded {} samples on {} keys in {:.1} s: {} ({:.1} MB); queue peak {} of {QUEUE}; lost to a full queue: {}",
        sink.samples,
        sink.raw.len(),
        started.elapsed().as_secs_f64(),
        args.out.display(),
        size as f64 / 1e6,
        tap.peak(),
        if lost.is_empty() {
            "none".to_string()
        } else {
            lost.iter()
                .map(|(k, n)| format!("{k} {n}"))
                .collect::<Vec<_>>()
                .join(", ")
        }
    );
    // The file is complete: a slow goodbye to a fleet that is gone is only a warning.
    if let Err(e) = tools::close(session, Duration::from_secs(5)).await {
        tracing::warn!("{e}");
    }
    Ok(())
}

#[derive(clap::Args)]
pub struct ReplayArgs {
    /// A recording of `formation record`.
    file: PathBuf,
    /// Time scale: 2 plays twice as fast; 0 as fast as the network takes it.
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    /// Republish only keys matching these expressions (default: everything recorded).
    #[arg(long)]
    keys: Vec<String>,
    /// Before starting, wait for these agents of --fleet to be up, e.g. `leader/0`, `robot/2`.
    #[arg(long = "await", value_name = "ROLE/ID", value_parser = parse_who)]
    await_agents: Vec<Who>,
    /// The fleet of the agents to --await.
    #[arg(long, default_value = DEFAULT_FLEET)]
    fleet: String,
    /// How long to wait for them (s).
    #[arg(long, default_value_t = 30.0)]
    startup_s: f64,
    /// Serve the recording's watch channels to the Foxglove app on this
    /// address (default 127.0.0.1:8765) instead of republishing on Zenoh; the
    /// app's play, pause, speed and seek work. Ends at Ctrl-C.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = formation_viz::DEFAULT_ADDR)]
    foxglove: Option<String>,
    #[command(flatten)]
    net: NetFlags,
}

fn recorded_fleets(samples: &[Recorded]) -> std::collections::BTreeSet<&str> {
    samples
        .iter()
        .filter_map(|r| Key::split(&r.key).map(|(fleet, _)| fleet))
        .collect()
}

fn parse_who(text: &str) -> Result<Who, String> {
    Who::parse(text).ok_or_else(|| format!("`{text}` is not ROLE/ID, e.g. leader/0 or robot/2"))
}

pub async fn replay(args: ReplayArgs) -> Result<()> {
    if !(args.speed.is_finite() && args.speed >= 0.0) {
        bail!("--speed must be a number >= 0, not {}", args.speed);
    }
    if let Some(addr) = &args.foxglove {
        return replay_to_foxglove(&args, addr).await;
    }
    let filter = KeyFilter::parse(&args.keys)?;
    let (samples, truncated) = formation_viz::playback::raw_samples(&args.file)?;
    if let Some(why) = &truncated {
        eprintln!(
            "warning: {} ends early ({why}); replaying the {} samples before that",
            args.file.display(),
            samples.len()
        );
    }
    let samples: Vec<Recorded> = samples
        .into_iter()
        .filter(|r| filter.matches(&r.key))
        .collect();
    if samples.is_empty() {
        bail!("no recorded sample matches {}", args.keys.join(", "));
    }
    let fleet = Fleet::new(&args.fleet)?;
    let recorded = recorded_fleets(&samples);
    if !args.await_agents.is_empty() && !recorded.contains(fleet.name()) {
        bail!(
            "{} holds no sample of fleet {} to await agents of; it holds {}",
            args.file.display(),
            fleet.name(),
            recorded.into_iter().collect::<Vec<_>>().join(", ")
        );
    }
    let session = NetConfig::from(args.net).open().await?;
    let deadline = tokio::time::Instant::now() + Duration::from_secs_f64(args.startup_s);
    for who in &args.await_agents {
        let key = fleet.key(&Key::Alive(who.clone()));
        loop {
            if tools::token_is_up(&session, &key).await? {
                break;
            }
            if tokio::time::Instant::now() >= deadline {
                bail!(
                    "{who} of {} did not come up in {} s",
                    fleet.name(),
                    args.startup_s
                );
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }
    let replayer = Replayer::declare(&session, samples.iter().map(|r| r.key.as_str())).await?;
    eprintln!(
        "replaying {} samples on {} keys at speed {}",
        samples.len(),
        replayer.keys(),
        args.speed
    );
    let start = tokio::time::Instant::now();
    let t0 = samples[0].log_time;
    for r in &samples {
        if args.speed > 0.0 {
            let at = Duration::from_nanos(r.log_time - t0).div_f64(args.speed);
            tokio::time::sleep_until(start + at).await;
        }
        replayer.put(&r.key, &r.encoding, r.payload.clone()).await?;
    }
    drop(replayer);
    Ok(tools::close(session, Duration::from_secs(5)).await?)
}

/// `replay --foxglove`: the recording's watch channels to the Foxglove app.
async fn replay_to_foxglove(args: &ReplayArgs, addr: &str) -> Result<()> {
    if args.speed == 0.0 {
        bail!("--foxglove plays at a speed > 0 (the app can change it)");
    }
    let (messages, truncated) = formation_viz::playback::read(&args.file)?;
    if let Some(why) = &truncated {
        eprintln!(
            "warning: {} ends early ({why}); serving the {} messages before that",
            args.file.display(),
            messages.len()
        );
    }
    let stats = formation_viz::playback::serve(
        &messages,
        addr,
        args.speed as f32,
        |addr| {
            eprintln!(
                "serving {} messages of {} to Foxglove: open the app, \"Open connection\", \
                 ws://{addr}; it plays once the app subscribes; Ctrl-C ends",
                messages.len(),
                args.file.display()
            )
        },
        async {
            let _ = tokio::signal::ctrl_c().await;
        },
    )
    .await?;
    eprintln!(
        "sent {} messages, {} seeks from the app",
        stats.sent, stats.seeks
    );
    Ok(())
}
