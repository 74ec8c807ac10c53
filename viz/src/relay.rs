//! What stands between the SDK's server and each client: the protocol's old
//! name (`foxglove.websocket.v1`, all Lichtblick up to 1.21 offers) renamed in
//! each handshake, both ways; then every message relayed through a bounded
//! [`Backlog`] per client, so that a slow client gets fewer messages, counted,
//! and is never let go for it (the SDK's own queue drops them unsaid).

use std::collections::VecDeque;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use futures_util::{SinkExt, StreamExt};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::Notify;
use tokio::task::JoinHandle;
use tokio_tungstenite::WebSocketStream;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::protocol::Role;

/// The subprotocol's old name.
pub const OLD_NAME: &str = "foxglove.websocket.v1";
/// The name the SDK's server takes for the same protocol.
pub const NEW_NAME: &str = "foxglove.sdk.v1";

/// The longest handshake head a relay reads before it gives up on a peer.
const MAX_HEAD: usize = 16 * 1024;

/// How long a peer has to send its handshake head.
const HEAD_TIME: std::time::Duration = std::time::Duration::from_secs(10);

/// The header that names the subprotocols.
const HEADER: &str = "sec-websocket-protocol";

/// A client's request head with the old name put as the new, when it offers
/// no name the server takes; whether it did.
pub fn rename_request(head: &str) -> (String, bool) {
    let mut renamed = false;
    let out = map_header(head, |value| {
        let offered: Vec<&str> = value.split(',').map(str::trim).collect();
        let takes = offered.iter().any(|p| p.starts_with("foxglove.sdk."));
        if !takes && offered.contains(&OLD_NAME) {
            renamed = true;
            NEW_NAME.to_string()
        } else {
            value.to_string()
        }
    });
    (out, renamed)
}

/// The server's response head with the new name put back as the old.
pub fn rename_response(head: &str) -> String {
    map_header(head, |value| match value.trim() {
        NEW_NAME => OLD_NAME.to_string(),
        other => other.to_string(),
    })
}

/// `head` with the value of each subprotocol header mapped by `f`.
fn map_header(head: &str, mut f: impl FnMut(&str) -> String) -> String {
    head.split("\r\n")
        .map(|line| match line.split_once(':') {
            Some((name, value)) if name.trim().eq_ignore_ascii_case(HEADER) => {
                format!("{}: {}", name, f(value.trim()))
            }
            _ => line.to_string(),
        })
        .collect::<Vec<_>>()
        .join("\r\n")
}

/// How many messages wait for a client before its oldest message data go.
pub const BACKLOG: usize = 4096;

/// The protocol's binary opcodes a slow client may miss: message data
/// (counted), and the server's time, of which only the newest matters.
const MESSAGE_DATA: u8 = 0x01;
const TIME: u8 = 0x02;

/// What waits to be written to one client. Past [`BACKLOG`] messages the
/// oldest message data (or an older time) goes; a client that falls that
/// far behind on what must arrive (advertisements, status) is let go.
#[derive(Default)]
pub struct Backlog {
    queue: VecDeque<Message>,
    dropped: u64,
}

/// A client's backlog holds [`BACKLOG`] messages that must all arrive.
#[derive(Debug, PartialEq, Eq)]
pub struct Overrun;

impl Backlog {
    /// Queues `m`, making room if need be.
    pub fn push(&mut self, m: Message) -> Result<(), Overrun> {
        self.queue.push_back(m);
        if self.queue.len() <= BACKLOG {
            return Ok(());
        }
        let oldest = self.queue.iter().position(|m| opcode(m).is_some());
        let gone = oldest.and_then(|i| self.queue.remove(i)).ok_or(Overrun)?;
        self.dropped += u64::from(opcode(&gone) == Some(MESSAGE_DATA));
        Ok(())
    }

    /// The next message to write.
    pub fn pop(&mut self) -> Option<Message> {
        self.queue.pop_front()
    }

    /// Message data dropped so far.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }
}

/// The opcode of a message a slow client may miss.
fn opcode(m: &Message) -> Option<u8> {
    match m {
        Message::Binary(b) => b
            .first()
            .copied()
            .filter(|op| [MESSAGE_DATA, TIME].contains(op)),
        _ => None,
    }
}

/// A relay taking connections on `listener` to the server at `server`.
pub struct Relay {
    task: JoinHandle<()>,
    dropped: Arc<AtomicU64>,
}

impl Relay {
    /// Relays every connection `listener` takes, each on a task of its own.
    pub fn start(listener: TcpListener, server: SocketAddr) -> Relay {
        let dropped = Arc::new(AtomicU64::new(0));
        let total = dropped.clone();
        let task = tokio::spawn(async move {
            while let Ok((client, peer)) = listener.accept().await {
                let total = total.clone();
                tokio::spawn(async move {
                    if let Err(e) = relay(client, peer, server, &total).await {
                        tracing::debug!("a Foxglove client's relay ended: {e}");
                    }
                });
            }
        });
        Relay { task, dropped }
    }

    /// Message data not sent to clients that read slower than the server sent, in all.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

impl Drop for Relay {
    fn drop(&mut self) {
        self.task.abort();
    }
}

/// Reads up to the end of an HTTP head within [`HEAD_TIME`]: the head, and
/// what came after it.
async fn read_head(s: &mut TcpStream) -> std::io::Result<(String, Vec<u8>)> {
    tokio::time::timeout(HEAD_TIME, read_head_now(s))
        .await
        .map_err(|_| bad("no head within 10 s"))?
}

async fn read_head_now(s: &mut TcpStream) -> std::io::Result<(String, Vec<u8>)> {
    let mut buf = Vec::with_capacity(1024);
    let mut chunk = [0u8; 1024];
    loop {
        if let Some(end) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            let rest = buf.split_off(end + 4);
            let head = String::from_utf8(buf).map_err(|_| bad("a head that is not UTF-8"))?;
            return Ok((head, rest));
        }
        if buf.len() > MAX_HEAD {
            return Err(bad("a head longer than 16 KiB"));
        }
        let n = s.read(&mut chunk).await?;
        if n == 0 {
            return Err(bad("closed before the end of its head"));
        }
        buf.extend_from_slice(&chunk[..n]);
    }
}

fn bad(why: &str) -> std::io::Error {
    std::io::Error::new(std::io::ErrorKind::InvalidData, why)
}

async fn relay(
    mut client: TcpStream,
    peer: SocketAddr,
    server: SocketAddr,
    total: &AtomicU64,
) -> std::io::Result<()> {
    client.set_nodelay(true)?;
    let (request, early) = read_head(&mut client).await.inspect_err(|why| {
        // A peer that is no WebSocket client: said, as the SDK's server says its refusals.
        tracing::info!("refused a Foxglove connection: {why}");
    })?;
    let (request, renamed) = rename_request(&request);
    let mut upstream = TcpStream::connect(server).await?;
    upstream.set_nodelay(true)?;
    upstream.write_all(request.as_bytes()).await?;
    upstream.write_all(&early).await?;
    let (response, after) = read_head(&mut upstream).await?;
    let response = match renamed {
        true => rename_response(&response),
        false => response,
    };
    client.write_all(response.as_bytes()).await?;
    let up = WebSocketStream::from_partially_read(upstream, after, Role::Client, None).await;
    let down = WebSocketStream::from_raw_socket(client, Role::Server, None).await;
    let backlog = Mutex::new(Backlog::default());
    let ended = pump(up, down, &backlog, total).await;
    let dropped = backlog.lock().expect("not poisoned").dropped();
    if dropped > 0 {
        tracing::info!(
            "Foxglove client {peer} read slower than the view sends: {dropped} messages not sent to it"
        );
    }
    ended
}

/// Moves messages both ways until either side ends: the client's straight
/// to the server, the server's through `backlog`, each drop added to `total`.
async fn pump(
    up: WebSocketStream<TcpStream>,
    down: WebSocketStream<TcpStream>,
    backlog: &Mutex<Backlog>,
    total: &AtomicU64,
) -> std::io::Result<()> {
    let (mut up_tx, mut up_rx) = up.split();
    let (mut down_tx, mut down_rx) = down.split();
    let ready = Notify::new();
    let io = |e: tokio_tungstenite::tungstenite::Error| std::io::Error::other(e.to_string());
    let from_server = async {
        while let Some(m) = up_rx.next().await {
            let m = m.map_err(io)?;
            // Each end answers its own pings.
            if matches!(m, Message::Ping(_) | Message::Pong(_)) {
                continue;
            }
            let mut b = backlog.lock().expect("not poisoned");
            let before = b.dropped();
            b.push(m).map_err(|_| {
                std::io::Error::other(
                    "a client that read none of the last messages that must arrive",
                )
            })?;
            total.fetch_add(b.dropped() - before, Ordering::Relaxed);
            drop(b);
            ready.notify_one();
        }
        Ok(())
    };
    let to_client = async {
        loop {
            let next = backlog.lock().expect("not poisoned").pop();
            match next {
                Some(m) => down_tx.send(m).await.map_err(io)?,
                None => ready.notified().await,
            }
        }
    };
    let from_client = async {
        while let Some(m) = down_rx.next().await {
            let m = m.map_err(io)?;
            if !matches!(m, Message::Ping(_) | Message::Pong(_)) {
                up_tx.send(m).await.map_err(io)?;
            }
        }
        Ok(())
    };
    tokio::select! {
        r = from_server => r,
        r = to_client => r,
        r = from_client => r,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    fn data(i: u64) -> Message {
        let mut bytes = vec![0u8; 1024];
        bytes[0] = MESSAGE_DATA;
        bytes[1..9].copy_from_slice(&i.to_le_bytes());
        Message::binary(bytes)
    }

    #[test]
    fn a_full_backlog_drops_the_oldest_data_and_keeps_what_must_arrive() {
        let mut b = Backlog::default();
        for i in 0..BACKLOG as u64 + 100 {
            if i % 10 == 0 {
                b.push(Message::text(format!("advertise {i}"))).unwrap();
            }
            b.push(data(i)).unwrap();
        }
        let kept: Vec<Message> = std::iter::from_fn(|| b.pop()).collect();
        assert_eq!(kept.len(), BACKLOG);
        let texts = kept.iter().filter(|m| m.is_text()).count();
        assert_eq!(
            texts,
            (BACKLOG + 100).div_ceil(10),
            "every advertisement kept"
        );
        assert_eq!(b.dropped() as usize + kept.len() - texts, BACKLOG + 100);
        // The newest data are those kept.
        let Some(Message::Binary(last)) = kept.last() else {
            panic!("data last");
        };
        assert_eq!(last[1..9], (BACKLOG as u64 + 99).to_le_bytes());
        // A time is dropped as an older one, uncounted.
        let mut b = Backlog::default();
        b.push(Message::binary(vec![TIME, 0, 0])).unwrap();
        for _ in 0..BACKLOG {
            b.push(Message::text("status")).unwrap();
        }
        assert_eq!((b.dropped(), b.pop()), (0, Some(Message::text("status"))));
        // Full again of what must arrive: nothing may go, and the client is let go.
        b.push(Message::text("status")).unwrap();
        assert_eq!(b.push(Message::text("status")), Err(Overrun));
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_slow_client_gets_fewer_messages_counted_every_status_and_is_kept() {
        const SENT: u64 = 40_000;
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let server_addr = listener.local_addr().unwrap();
        let server = tokio::spawn(async move {
            let (s, _) = listener.accept().await.unwrap();
            let mut ws = tokio_tungstenite::accept_async(s).await.unwrap();
            for i in 0..SENT {
                if i % 1000 == 0 {
                    ws.send(Message::text(format!("status {i}"))).await.unwrap();
                }
                ws.send(data(i)).await.unwrap();
            }
            ws.send(Message::text("end")).await.unwrap();
            // What the client says after all that still comes through.
            loop {
                match ws.next().await {
                    Some(Ok(Message::Text(t))) => return t.to_string(),
                    Some(Ok(_)) => continue,
                    other => panic!("the client went: {other:?}"),
                }
            }
        });
        let front = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let url = format!("ws://{}/", front.local_addr().unwrap());
        let relay = Relay::start(front, server_addr);
        let (mut client, _) = tokio_tungstenite::connect_async(url).await.unwrap();
        // Reads nothing until the relay has had to drop: 40 MB outgrow every buffer.
        let waiting = std::time::Instant::now();
        while relay.dropped() == 0 {
            assert!(
                waiting.elapsed() < Duration::from_secs(60),
                "nothing dropped"
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let (mut statuses, mut received) = (0, 0);
        loop {
            match client.next().await.expect("open").unwrap() {
                Message::Text(t) if t.as_str() == "end" => break,
                Message::Text(_) => statuses += 1,
                Message::Binary(_) => received += 1,
                _ => {}
            }
        }
        assert_eq!(statuses, SENT / 1000, "every status came");
        assert!(received < SENT, "the slow client got all {received}");
        assert_eq!(
            received + relay.dropped(),
            SENT,
            "each one not sent is counted"
        );
        client.send(Message::text("still here")).await.unwrap();
        assert_eq!(server.await.unwrap(), "still here");
    }

    const REQUEST: &str = "GET / HTTP/1.1\r\nHost: x\r\nSec-WebSocket-Protocol: foxglove.websocket.v1\r\nUpgrade: websocket\r\n\r\n";

    #[test]
    fn the_old_name_alone_is_renamed_and_renamed_back() {
        let (out, renamed) = rename_request(REQUEST);
        assert!(renamed);
        assert!(
            out.contains("Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n"),
            "{out}"
        );
        assert!(out.ends_with("\r\n\r\n") && out.contains("Upgrade: websocket"));
        let response =
            "HTTP/1.1 101 Switching Protocols\r\nsec-websocket-protocol: foxglove.sdk.v1\r\n\r\n";
        assert_eq!(
            rename_response(response),
            "HTTP/1.1 101 Switching Protocols\r\nsec-websocket-protocol: foxglove.websocket.v1\r\n\r\n"
        );
    }

    #[test]
    fn a_client_that_offers_a_new_name_is_left_as_it_is() {
        for offer in [
            "foxglove.sdk.v1",
            "foxglove.sdk.v1.1, foxglove.sdk.v1",
            "foxglove.websocket.v1, foxglove.sdk.v1",
        ] {
            let head = format!("GET / HTTP/1.1\r\nsec-websocket-protocol: {offer}\r\n\r\n");
            let (out, renamed) = rename_request(&head);
            assert!(!renamed, "{offer}");
            assert_eq!(out, head);
        }
        let none = "GET / HTTP/1.1\r\nHost: x\r\n\r\n";
        assert_eq!(rename_request(none), (none.to_string(), false));
    }
}
