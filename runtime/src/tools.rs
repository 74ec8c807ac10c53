//! What the command line's tools do on Zenoh besides running a fleet: the
//! key expressions a user gives to filter on, a recording replayed on its
//! keys, a tool's token, waiting for an agent's token, closing a session, and the loopback
//! ping-pong that `formation bench` measures Zenoh's own latency with.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::key_expr::{OwnedKeyExpr, keyexpr};
use zenoh::pubsub::Publisher;
use zenoh::qos::{CongestionControl, Priority};

pub use zenoh::Session;

use crate::bus::NetConfig;
use crate::error::{Result, RuntimeError};

/// Key expressions a user gave (`--keys`): a key matches when one of them
/// intersects it, or when none was given.
pub struct KeyFilter(Vec<OwnedKeyExpr>);

impl KeyFilter {
    /// The filter of `keys`, or the first that is not a key expression, said.
    pub fn parse(keys: &[String]) -> Result<KeyFilter> {
        keys.iter()
            .map(|k| {
                OwnedKeyExpr::autocanonize(k.clone()).map_err(|e| {
                    RuntimeError::Config(format!("`{k}` is not a key expression: {e}"))
                })
            })
            .collect::<Result<_>>()
            .map(KeyFilter)
    }

    /// Whether `key` passes.
    pub fn matches(&self, key: &str) -> bool {
        self.0.is_empty() || keyexpr::new(key).is_ok_and(|k| self.0.iter().any(|f| f.intersects(k)))
    }
}

/// A publisher per recorded key, declared before the first sample is put,
/// so that none is lost to discovery.
pub struct Replayer {
    publishers: HashMap<String, Publisher<'static>>,
}

impl Replayer {
    /// Publishers on every key of `keys`.
    pub async fn declare<'a>(
        session: &Session,
        keys: impl IntoIterator<Item = &'a str>,
    ) -> Result<Replayer> {
        let mut publishers = HashMap::new();
        for key in keys {
            if publishers.contains_key(key) {
                continue;
            }
            let p = session
                .declare_publisher(key.to_string())
                .congestion_control(CongestionControl::Block)
                .express(true)
                .await
                .map_err(RuntimeError::declare("declare a publisher on", key))?;
            publishers.insert(key.to_string(), p);
        }
        Ok(Replayer { publishers })
    }

    /// How many keys it publishes on.
    pub fn keys(&self) -> usize {
        self.publishers.len()
    }

    /// Puts `payload` on `key` (one of those it was declared with) as `encoding`.
    pub async fn put(&self, key: &str, encoding: &str, payload: Vec<u8>) -> Result<()> {
        let publisher = self
            .publishers
            .get(key)
            .ok_or_else(|| RuntimeError::Publish {
                key: key.to_string(),
                reason: "not a key of the replay".to_string(),
            })?;
        publisher
            .put(payload)
            .encoding(Encoding::from(encoding.to_string()))
            .await
            .map_err(|e| RuntimeError::Publish {
                key: key.to_string(),
                reason: e.to_string(),
            })
    }
}

/// Whether a liveliness token on `key` answers within a second.
pub async fn token_is_up(session: &Session, key: &str) -> Result<bool> {
    let replies = session
        .liveliness()
        .get(key)
        .await
        .map_err(RuntimeError::declare("query", key))?;
    Ok(
        tokio::time::timeout(Duration::from_secs(1), replies.recv_async())
            .await
            .is_ok_and(|r| r.is_ok_and(|r| r.result().is_ok())),
    )
}

/// Declares a liveliness token on `key` until dropped: a tool's presence
/// in a fleet (`formation record`'s `alive/recorder/0`).
pub async fn alive(session: &Session, key: &str) -> Result<zenoh::liveliness::LivelinessToken> {
    session
        .liveliness()
        .declare_token(key.to_string())
        .await
        .map_err(RuntimeError::declare("declare", key.to_string()))
}

/// Closes `session`, within `within`.
pub async fn close(session: Session, within: Duration) -> Result<()> {
    match tokio::time::timeout(within, session.close()).await {
        Ok(closed) => closed.map_err(|e| RuntimeError::Close(e.to_string())),
        Err(_) => Err(RuntimeError::Close(format!(
            "not closed within {} s",
            within.as_secs_f64()
        ))),
    }
}

/// Zenoh's one-way latency (us) on loopback: half the round trip of
/// `payload`, `samples` times after a warm-up, with the agents' session
/// config and QoS.
pub async fn one_way_latency_us(samples: usize, payload: Vec<u8>) -> Result<Vec<f64>> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map_err(|e| RuntimeError::Endpoint(format!("no free loopback port: {e}")))?
        .port();
    let hub = format!("tcp/127.0.0.1:{port}");
    let a = NetConfig {
        listen: vec![hub.clone()],
        ..NetConfig::default()
    }
    .open()
    .await?;
    let b = NetConfig {
        connect: vec![hub],
        ..NetConfig::default()
    }
    .open()
    .await?;
    let declare = |s: &Session, key: &'static str| {
        s.declare_publisher(key)
            .congestion_control(CongestionControl::Block)
            .priority(Priority::RealTime)
            .express(true)
            .wait()
            .map_err(RuntimeError::declare("declare a publisher on", key))
    };
    let pong = declare(&b, "formation/bench/pong")?;
    let _echo = b
        .declare_subscriber("formation/bench/ping")
        .callback(move |sample| {
            let _ = pong.put(sample.payload().clone()).wait();
        })
        .await
        .map_err(RuntimeError::declare(
            "subscribe to",
            "formation/bench/ping",
        ))?;
    let back =
        a.declare_subscriber("formation/bench/pong")
            .await
            .map_err(RuntimeError::declare(
                "subscribe to",
                "formation/bench/pong",
            ))?;
    let ping = declare(&a, "formation/bench/ping")?;
    let put = || async {
        ping.put(payload.clone())
            .await
            .map_err(|e| RuntimeError::Publish {
                key: "formation/bench/ping".to_string(),
                reason: e.to_string(),
            })
    };
    let no_pong = |within: &str| RuntimeError::Publish {
        key: "formation/bench/ping".to_string(),
        reason: format!("no pong within {within}"),
    };
    // Until the route is up both ways, then a warm-up, then the samples.
    let start = Instant::now();
    loop {
        put().await?;
        if tokio::time::timeout(Duration::from_millis(100), back.recv_async())
            .await
            .is_ok()
        {
            break;
        }
        if start.elapsed() > Duration::from_secs(10) {
            return Err(no_pong("10 s"));
        }
    }
    let mut out = Vec::with_capacity(samples);
    for i in 0..samples + 100 {
        let t = Instant::now();
        put().await?;
        tokio::time::timeout(Duration::from_secs(5), back.recv_async())
            .await
            .map_err(|_| no_pong("5 s"))?
            .map_err(|e| no_pong(&e.to_string()))?;
        if i >= 100 {
            out.push(t.elapsed().as_secs_f64() * 1e6 / 2.0);
        }
    }
    drop(ping);
    for s in [a, b] {
        close(s, Duration::from_secs(5)).await?;
    }
    Ok(out)
}
