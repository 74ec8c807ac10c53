//! The Foxglove protocol's old name: Lichtblick up to 1.21, and every client of
//! `@foxglove/ws-protocol` before 0.7.5, offers only `foxglove.websocket.v1`,
//! which the SDK's server refuses though it speaks the same protocol as
//! `foxglove.sdk.v1`. A relay on the server's address renames it in each
//! handshake, both ways, then copies bytes untouched.

use std::net::SocketAddr;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::task::JoinHandle;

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

/// A relay taking connections on `listener` to the server at `server`.
pub struct Relay {
    task: JoinHandle<()>,
}

impl Relay {
    /// Relays every connection `listener` takes, each on a task of its own.
    pub fn start(listener: TcpListener, server: SocketAddr) -> Relay {
        let task = tokio::spawn(async move {
            while let Ok((client, _)) = listener.accept().await {
                tokio::spawn(async move {
                    if let Err(e) = relay(client, server).await {
                        tracing::debug!("a Foxglove client's relay ended: {e}");
                    }
                });
            }
        });
        Relay { task }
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

async fn relay(mut client: TcpStream, server: SocketAddr) -> std::io::Result<()> {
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
    client.write_all(&after).await?;
    tokio::io::copy_bidirectional(&mut client, &mut upstream).await?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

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
