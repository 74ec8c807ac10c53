//! `formation record` and `formation replay`: the fleet's traffic in MCAP.
//!
//! A recording holds, for every sample, a raw channel per (key, encoding) with
//! the original payload bytes (for exact replay), a decoded JSON channel per key
//! with a JSON Schema of its type (so that Foxglove plots every number), and the
//! robots' poses as `foxglove.PosesInFrame` for its 3D panel. Chunks are closed
//! every second, so a recorder that dies leaves a file readable up to its last
//! chunk; Ctrl-C (or SIGTERM) writes the summary and ends the file cleanly.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result, anyhow, bail};
use formation_wire::codec::Format;
use formation_wire::keys::{DEFAULT_FLEET, Fleet, Key, Role, Who};
use formation_wire::msg::{Message, Truth};
use formation_wire::protocol::Payload;
use serde_json::{Value, json};
use tokio::sync::mpsc;
use zenoh::bytes::Encoding;
use zenoh::key_expr::{OwnedKeyExpr, keyexpr};
use zenoh::qos::CongestionControl;

use formation_runtime::bus::NetArgs;

/// The metadata of a raw channel: the sample's key and encoding, as received.
const META_KEY: &str = "zenoh.key";
const META_ENCODING: &str = "zenoh.encoding";
const RAW_ENCODING: &str = "zenoh";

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
    #[command(flatten)]
    net: NetArgs,
}

/// The raw sample as received, with its receive time.
struct Received {
    key: String,
    encoding: String,
    payload: Vec<u8>,
    log_time: u64,
    publish_time: u64,
}

fn nanos(t: SystemTime) -> u64 {
    t.duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// The decoded JSON of a formation payload on `key`, and its type's name and schema.
fn decode_json(key: &str, encoding: &str, payload: &[u8]) -> Option<(Value, &'static str, Value)> {
    let format = if encoding.starts_with("application/json") {
        Format::Json
    } else {
        Format::Bincode
    };
    fn typed<T: Message>(msg: &T) -> Option<(Value, &'static str, Value)> {
        Some((serde_json::to_value(msg).ok()?, T::NAME, schema_of::<T>()))
    }
    let (_, key) = Key::split(key)?;
    match Payload::decode(&key, payload, format)?.ok()? {
        Payload::Clock(m) => typed(&m),
        Payload::Truth(m) => typed(&m),
        Payload::Estimate(m) => typed(&m),
        Payload::ViewAngles(m) => typed(&m),
        Payload::Command(m) => typed(&m),
        Payload::Wheels(m) => typed(&m),
    }
}

/// A draft-07 JSON Schema with every definition inlined, as Foxglove reads them.
fn schema_of<T: schemars::JsonSchema>() -> Value {
    let mut settings = schemars::generate::SchemaSettings::draft07();
    settings.inline_subschemas = true;
    settings
        .into_generator()
        .into_root_schema_for::<T>()
        .to_value()
}

/// foxglove.PosesInFrame, the well-known schema of a set of poses.
fn poses_schema() -> Value {
    let vec3 = json!({"type": "object", "properties": {
        "x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}}});
    let quat = json!({"type": "object", "properties": {
        "x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}, "w": {"type": "number"}}});
    json!({
        "title": "foxglove.PosesInFrame",
        "type": "object",
        "properties": {
            "timestamp": {"type": "object", "properties": {
                "sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
            "frame_id": {"type": "string"},
            "poses": {"type": "array", "items": {"type": "object", "properties": {
                "position": vec3, "orientation": quat}}}
        }
    })
}

/// The robots of a Truth as foxglove.PosesInFrame, stamped with simulation time.
fn poses_in_frame(truth: &Value) -> Option<Value> {
    let time = truth["time"].as_f64()?;
    let poses: Vec<Value> = truth["poses"]
        .as_array()?
        .iter()
        .map(|p| {
            let (x, y, th) = (p["x"].as_f64()?, p["y"].as_f64()?, p["th"].as_f64()?);
            Some(json!({
                "position": {"x": x, "y": y, "z": 0.0},
                "orientation": {"x": 0.0, "y": 0.0, "z": (th / 2.0).sin(), "w": (th / 2.0).cos()}
            }))
        })
        .collect::<Option<_>>()?;
    Some(json!({
        "timestamp": {"sec": time.trunc() as u64, "nsec": (time.fract() * 1e9).round() as u64},
        "frame_id": "world",
        "poses": poses,
    }))
}

/// The MCAP file being written: channels are made as keys first appear.
struct Sink {
    writer: mcap::Writer<BufWriter<File>>,
    raw: HashMap<(String, String), u16>,
    decoded: HashMap<String, u16>,
    schemas: HashMap<&'static str, u16>,
    sequence: u32,
    samples: u64,
}

impl Sink {
    fn create(path: &Path) -> Result<Sink> {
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
            decoded: HashMap::new(),
            schemas: HashMap::new(),
            sequence: 0,
            samples: 0,
        })
    }

    fn schema(&mut self, name: &'static str, schema: &Value) -> Result<u16> {
        if let Some(id) = self.schemas.get(name) {
            return Ok(*id);
        }
        let full = if name.starts_with("foxglove.") {
            name.to_string()
        } else {
            format!("formation.{name}")
        };
        let id = self
            .writer
            .add_schema(&full, "jsonschema", &serde_json::to_vec(schema)?)?;
        self.schemas.insert(name, id);
        Ok(id)
    }

    fn json_channel(
        &mut self,
        topic: String,
        type_name: &'static str,
        schema: &Value,
    ) -> Result<u16> {
        if let Some(id) = self.decoded.get(&topic) {
            return Ok(*id);
        }
        let schema_id = self.schema(type_name, schema)?;
        let id = self
            .writer
            .add_channel(schema_id, &topic, "json", &BTreeMap::new())?;
        self.decoded.insert(topic, id);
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

    fn write(&mut self, r: &Received) -> Result<()> {
        let raw_key = (r.key.clone(), r.encoding.clone());
        let raw = match self.raw.get(&raw_key) {
            Some(id) => *id,
            None => {
                let meta = BTreeMap::from([
                    (META_KEY.to_string(), r.key.clone()),
                    (META_ENCODING.to_string(), r.encoding.clone()),
                ]);
                let id =
                    self.writer
                        .add_channel(0, &format!("raw/{}", r.key), RAW_ENCODING, &meta)?;
                self.raw.insert(raw_key, id);
                id
            }
        };
        self.put(raw, r.log_time, r.publish_time, &r.payload)?;
        if let Some((value, name, schema)) = decode_json(&r.key, &r.encoding, &r.payload) {
            let topic = format!("/{}", r.key);
            let id = self.json_channel(topic, name, &schema)?;
            self.put(id, r.log_time, r.publish_time, &serde_json::to_vec(&value)?)?;
            if name == Truth::NAME {
                if let Some(poses) = poses_in_frame(&value) {
                    let fleet = Key::split(&r.key).map_or("", |(fleet, _)| fleet);
                    let id = self.json_channel(
                        format!("/{fleet}/poses"),
                        "foxglove.PosesInFrame",
                        &poses_schema(),
                    )?;
                    self.put(id, r.log_time, r.publish_time, &serde_json::to_vec(&poses)?)?;
                }
            }
        }
        self.samples += 1;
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
    for k in &keys {
        OwnedKeyExpr::autocanonize(k.clone())
            .map_err(|e| anyhow!("`{k}` is not a key expression: {e}"))?;
    }
    let mut sink = Sink::create(&args.out)?;
    let session = args.net.open().await?;
    let (tx, mut rx) = mpsc::unbounded_channel::<Received>();
    let mut subscribers = Vec::new();
    for k in &keys {
        let tx = tx.clone();
        let sub = session
            .declare_subscriber(k.clone())
            .callback(move |sample| {
                let log_time = nanos(SystemTime::now());
                let publish_time = sample
                    .timestamp()
                    .map_or(log_time, |t| nanos(t.get_time().to_system_time()));
                let _ = tx.send(Received {
                    key: sample.key_expr().to_string(),
                    encoding: sample.encoding().to_string(),
                    payload: sample.payload().to_bytes().into_owned(),
                    log_time,
                    publish_time,
                });
            })
            .await
            .map_err(|e| anyhow!("cannot subscribe to {k}: {e}"))?;
        subscribers.push(sub);
    }
    drop(tx);
    let mut tokens = Vec::new();
    for f in &fleets {
        let key = f.key(&Key::Alive(Who::new(Role::Recorder, 0)));
        tokens.push(
            session
                .liveliness()
                .declare_token(key.clone())
                .await
                .map_err(|e| anyhow!("cannot declare {key}: {e}"))?,
        );
    }
    eprintln!("recording {} to {}", keys.join(", "), args.out.display());
    let started = tokio::time::Instant::now();
    let until = args
        .duration_s
        .map(|s| started + Duration::from_secs_f64(s.max(0.0)));
    let mut flush = tokio::time::interval(Duration::from_secs(1));
    // Registered once, before the loop: a signal between two turns is kept, not lost.
    use tokio::signal::unix::{SignalKind, signal};
    let mut term = signal(SignalKind::terminate()).context("cannot watch SIGTERM")?;
    let mut interrupt = signal(SignalKind::interrupt()).context("cannot watch Ctrl-C")?;
    loop {
        tokio::select! {
            r = rx.recv() => match r {
                Some(r) => sink.write(&r)?,
                None => break,
            },
            // A closed chunk is on disk: a crash loses at most the last second.
            _ = flush.tick() => sink.writer.flush()?,
            _ = interrupt.recv() => break,
            _ = term.recv() => break,
            _ = async { match until { Some(t) => tokio::time::sleep_until(t).await, None => std::future::pending().await } } => break,
        }
    }
    drop(subscribers);
    drop(tokens);
    while let Ok(r) = rx.try_recv() {
        sink.write(&r)?;
    }
    sink.writer
        .finish()
        .context("cannot finish the MCAP file")?;
    let size = std::fs::metadata(&args.out).map_or(0, |m| m.len());
    eprintln!(
        "recorded {} samples on {} keys in {:.1} s: {} ({:.1} MB)",
        sink.samples,
        sink.raw.len(),
        started.elapsed().as_secs_f64(),
        args.out.display(),
        size as f64 / 1e6
    );
    // The file is complete: a slow goodbye to a fleet that is gone is only a warning.
    match tokio::time::timeout(Duration::from_secs(5), session.close()).await {
        Ok(Ok(())) => {}
        Ok(Err(e)) => tracing::warn!("closing the Zenoh session: {e}"),
        Err(_) => tracing::warn!("closing the Zenoh session took over 5 s"),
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
    #[command(flatten)]
    net: NetArgs,
}

/// One raw sample of a recording.
pub struct Recorded {
    pub key: String,
    pub encoding: String,
    pub log_time: u64,
    pub payload: Vec<u8>,
}

/// The raw samples of a recording in time order, and whether the file ended
/// early (a recorder that was killed): what was written before is still read.
pub fn read_raw(path: &Path) -> Result<(Vec<Recorded>, Option<String>)> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let stream = mcap::MessageStream::new(&bytes)
        .map_err(|e| anyhow!("{} is not an MCAP recording: {e}", path.display()))?;
    let mut out = Vec::new();
    let mut truncated = None;
    for m in stream {
        match m {
            Ok(m) => {
                let meta = &m.channel.metadata;
                if let (Some(key), Some(encoding)) = (meta.get(META_KEY), meta.get(META_ENCODING)) {
                    out.push(Recorded {
                        key: key.clone(),
                        encoding: encoding.clone(),
                        log_time: m.log_time,
                        payload: m.data.into_owned(),
                    });
                }
            }
            Err(e) => {
                truncated = Some(e.to_string());
                break;
            }
        }
    }
    if out.is_empty() && truncated.is_some() {
        bail!(
            "{} holds no readable sample: {}",
            path.display(),
            truncated.unwrap_or_default()
        );
    }
    out.sort_by_key(|r| r.log_time);
    Ok((out, truncated))
}

/// The fleets of the recorded keys.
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
    let filters: Vec<OwnedKeyExpr> = args
        .keys
        .iter()
        .map(|k| {
            OwnedKeyExpr::autocanonize(k.clone())
                .map_err(|e| anyhow!("`{k}` is not a key expression: {e}"))
        })
        .collect::<Result<_>>()?;
    let (samples, truncated) = read_raw(&args.file)?;
    if let Some(why) = &truncated {
        eprintln!(
            "warning: {} ends early ({why}); replaying the {} samples before that",
            args.file.display(),
            samples.len()
        );
    }
    let samples: Vec<Recorded> = samples
        .into_iter()
        .filter(|r| {
            filters.is_empty()
                || keyexpr::new(&r.key).is_ok_and(|k| filters.iter().any(|f| f.intersects(k)))
        })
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
    let session = args.net.open().await?;
    let deadline = tokio::time::Instant::now() + Duration::from_secs_f64(args.startup_s);
    for who in &args.await_agents {
        let key = fleet.key(&Key::Alive(who.clone()));
        loop {
            let replies = session
                .liveliness()
                .get(key.clone())
                .await
                .map_err(|e| anyhow!("cannot query {key}: {e}"))?;
            let up = tokio::time::timeout(Duration::from_secs(1), replies.recv_async())
                .await
                .is_ok_and(|r| r.is_ok_and(|r| r.result().is_ok()));
            if up {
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
    // A publisher per key, declared before the first sample so none is lost to discovery.
    let mut publishers = HashMap::new();
    for r in &samples {
        if !publishers.contains_key(&r.key) {
            let p = session
                .declare_publisher(r.key.clone())
                .congestion_control(CongestionControl::Block)
                .express(true)
                .await
                .map_err(|e| anyhow!("cannot declare a publisher on {}: {e}", r.key))?;
            publishers.insert(r.key.clone(), p);
        }
    }
    eprintln!(
        "replaying {} samples on {} keys at speed {}",
        samples.len(),
        publishers.len(),
        args.speed
    );
    let start = tokio::time::Instant::now();
    let t0 = samples[0].log_time;
    for r in &samples {
        if args.speed > 0.0 {
            let at = Duration::from_nanos(r.log_time - t0).div_f64(args.speed);
            tokio::time::sleep_until(start + at).await;
        }
        publishers[&r.key]
            .put(r.payload.clone())
            .encoding(Encoding::from(r.encoding.clone()))
            .await
            .map_err(|e| anyhow!("cannot publish on {}: {e}", r.key))?;
    }
    drop(publishers);
    session
        .close()
        .await
        .map_err(|e| anyhow!("closing the Zenoh session: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use formation_robot::Pose;
    use formation_wire::codec;

    fn truth() -> Truth {
        Truth {
            tick: 3,
            time: 1.25,
            poses: vec![Pose {
                x: 1.0,
                y: 2.0,
                th: std::f64::consts::FRAC_PI_2,
            }],
            polar: vec![],
        }
    }

    #[test]
    fn every_key_decodes_to_json_with_a_schema() {
        let bytes = codec::encode(&truth()).unwrap();
        let fleet = Fleet::default();
        let (value, name, schema) =
            decode_json(&fleet.key(&Key::Truth), "application/octet-stream", &bytes).unwrap();
        assert_eq!(name, Truth::NAME);
        assert_eq!(value["poses"][0]["x"], 1.0);
        let props = schema["properties"].as_object().unwrap();
        for field in value.as_object().unwrap().keys() {
            assert!(props.contains_key(field), "{field} not in the schema");
        }
        // Inlined, as Foxglove needs: no references left.
        assert!(!schema.to_string().contains("$ref"));
        assert!(
            decode_json(&fleet.key(&Key::Cmd(1)), "application/octet-stream", &bytes).is_none()
        );
        assert!(decode_json("other/thing", "application/octet-stream", &bytes).is_none());
    }

    #[test]
    fn poses_are_quaternions_and_sim_time() {
        let value = serde_json::to_value(truth()).unwrap();
        let p = poses_in_frame(&value).unwrap();
        assert_eq!(p["timestamp"]["sec"], 1);
        assert_eq!(p["timestamp"]["nsec"], 250_000_000);
        let q = &p["poses"][0]["orientation"];
        assert!((q["z"].as_f64().unwrap() - (0.5f64).sqrt()).abs() < 1e-12);
        assert!((q["w"].as_f64().unwrap() - (0.5f64).sqrt()).abs() < 1e-12);
    }
}
