//! The Foxglove WebSocket server of a live watch: channels made as their first
//! frame comes, messages stamped and the server's time set to simulation time.
//!
//! A slow viewer never holds the caller up: clients reach the server through
//! a [`Relay`], which queues each one's messages and drops its oldest message
//! data, counted, when it falls behind ([`crate::relay::Backlog`]).

use std::collections::HashMap;
use std::sync::Arc;

use foxglove::websocket::{Capability, ServerListener};
use foxglove::{ChannelBuilder, Context, PartialMetadata, RawChannel, WebSocketServer};

use crate::relay::Relay;
use crate::scene::ChannelMessage;

/// Errors of the Foxglove view.
#[derive(Debug, thiserror::Error)]
pub enum VizError {
    /// The address is not HOST:PORT.
    #[error("`{0}` is not HOST:PORT, e.g. 127.0.0.1:8765")]
    Address(String),
    /// The server did not start (the port is taken, most often).
    #[error("cannot start the Foxglove server on {addr}: {reason}")]
    Start {
        /// Where it was to listen.
        addr: String,
        /// Why not.
        reason: String,
    },
    /// A channel could not be made.
    #[error("cannot open the Foxglove channel {topic}: {reason}")]
    Channel {
        /// Its topic.
        topic: String,
        /// Why not.
        reason: String,
    },
    /// A recording could not be read.
    #[error("{0}")]
    Recording(String),
}

/// How many messages the SDK's queue of a client holds; the relay, which
/// reads it at once, keeps the client's own ([`crate::relay::BACKLOG`]).
pub const BACKLOG: usize = 4096;

/// A running Foxglove server.
pub struct LiveServer {
    ctx: Arc<Context>,
    handle: Option<foxglove::WebSocketServerHandle>,
    channels: HashMap<String, Arc<RawChannel>>,
    addr: String,
    /// The last time told to the viewers.
    time_sent: Option<u64>,
    /// What clients connect to.
    relay: Relay,
}

/// HOST:PORT split, with a clear error.
pub fn split_addr(addr: &str) -> Result<(String, u16), VizError> {
    let (host, port) = addr
        .rsplit_once(':')
        .ok_or_else(|| VizError::Address(addr.to_string()))?;
    let port = port
        .parse()
        .map_err(|_| VizError::Address(addr.to_string()))?;
    if host.is_empty() {
        return Err(VizError::Address(addr.to_string()));
    }
    Ok((host.trim_matches(['[', ']']).to_string(), port))
}

impl LiveServer {
    /// Starts a server on `addr` (HOST:PORT; port 0 takes any free port)
    /// with the server time capability, plus `extra` capabilities, `listener`
    /// and the playback range `range` (ns) for a recording.
    pub async fn start(
        addr: &str,
        name: &str,
        extra: &[Capability],
        listener: Option<Arc<dyn ServerListener>>,
        range: Option<(u64, u64)>,
    ) -> Result<LiveServer, VizError> {
        let (host, port) = split_addr(addr)?;
        let cannot = |e: &dyn std::fmt::Display| VizError::Start {
            addr: addr.to_string(),
            reason: e.to_string(),
        };
        let public = tokio::net::TcpListener::bind((host.as_str(), port))
            .await
            .map_err(|e| cannot(&e))?;
        let port = public.local_addr().map_err(|e| cannot(&e))?.port();
        let ctx = Context::new();
        // The SDK's own server, on loopback behind the relay.
        let mut server = WebSocketServer::new()
            .name(name)
            .bind("127.0.0.1", 0)
            .context(&ctx)
            .message_backlog_size(BACKLOG)
            .capabilities([Capability::Time].into_iter().chain(extra.iter().copied()));
        if let Some(l) = listener {
            server = server.listener(l);
        }
        if let Some((start, end)) = range {
            server = server.playback_time_range(start, end);
        }
        let handle = server.start().await.map_err(|e| cannot(&e))?;
        let relay = Relay::start(public, ([127, 0, 0, 1], handle.port()).into());
        Ok(LiveServer {
            ctx,
            handle: Some(handle),
            channels: HashMap::new(),
            addr: format!("{host}:{port}"),
            time_sent: None,
            relay,
        })
    }

    /// Where the server listens, HOST:PORT.
    pub fn addr(&self) -> &str {
        &self.addr
    }

    /// How many viewers are connected.
    pub fn viewers(&self) -> usize {
        self.handle.as_ref().map_or(0, |h| h.client_count())
    }

    /// Messages not sent to clients that read slower than the server sent.
    pub fn held_back(&self) -> u64 {
        self.relay.dropped()
    }

    /// Whether some client reads the channel of `topic`.
    pub fn reads(&self, topic: &str) -> bool {
        self.channels.get(topic).is_some_and(|c| c.has_sinks())
    }

    /// The channel of `topic`, made with this schema and encoding the first time.
    pub fn channel(
        &mut self,
        topic: &str,
        schema: &foxglove::Schema,
        encoding: &str,
    ) -> Result<Arc<RawChannel>, VizError> {
        if let Some(c) = self.channels.get(topic) {
            return Ok(c.clone());
        }
        let channel = ChannelBuilder::new(topic)
            .context(&self.ctx)
            .schema(schema.clone())
            .message_encoding(encoding)
            .build_raw()
            .map_err(|e| VizError::Channel {
                topic: topic.to_string(),
                reason: e.to_string(),
            })?;
        self.channels.insert(topic.to_string(), channel.clone());
        Ok(channel)
    }

    /// Sends a frame, stamped with its time.
    pub fn publish(&mut self, frame: &ChannelMessage) -> Result<(), VizError> {
        let channel = self.channel(&frame.topic, &frame.schema, frame.encoding)?;
        channel.log_with_meta(&frame.data, PartialMetadata::with_log_time(frame.time_ns));
        Ok(())
    }

    /// Tells the viewers the time now (ns), if it moved: the app's timeline
    /// follows it. A time goes to every client's control queue, which the SDK
    /// holds to [`BACKLOG`] and disconnects a client over: one a frame of a
    /// large fleet (hundreds a tick) filled a browser's in a second.
    pub fn set_time(&mut self, ns: u64) {
        if self.time_sent == Some(ns) {
            return;
        }
        self.time_sent = Some(ns);
        if let Some(h) = &self.handle {
            h.broadcast_time(ns);
        }
    }

    /// The server handle, for playback state.
    pub(crate) fn handle(&self) -> Option<&foxglove::WebSocketServerHandle> {
        self.handle.as_ref()
    }

    /// Stops the server and waits for it to close its connections.
    pub async fn stop(mut self) {
        if let Some(h) = self.handle.take() {
            h.stop().wait().await;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn addresses_are_checked() {
        assert_eq!(
            split_addr("127.0.0.1:8765").unwrap(),
            ("127.0.0.1".into(), 8765)
        );
        assert_eq!(split_addr("[::1]:9").unwrap(), ("::1".into(), 9));
        for bad in ["8765", ":8765", "host:port", "host:99999"] {
            assert!(split_addr(bad).is_err(), "{bad}");
        }
    }
}
