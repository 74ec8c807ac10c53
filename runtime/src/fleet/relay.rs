//! A TCP relay between one agent and its router that can be cut and healed:
//! the fault campaign's network partition. While cut it moves no byte either
//! way and closes nothing, as a partitioned network sends neither FIN nor
//! RST, so each end finds out only when its lease runs out; bytes already
//! read wait for the heal, as TCP would retransmit them. A side that closed
//! during the cut closes the other side at the heal.

use std::net::SocketAddr;

use anyhow::{Context, Result};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::tcp::{OwnedReadHalf, OwnedWriteHalf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::watch;
use tokio::task::JoinHandle;

/// A relay on a loopback port to one upstream address.
pub struct Relay {
    cut: watch::Sender<bool>,
    endpoint: String,
    task: JoinHandle<()>,
}

impl Relay {
    /// Listens on a free loopback port and relays each connection to `upstream`.
    pub async fn start(upstream: SocketAddr) -> Result<Relay> {
        let listener = TcpListener::bind("127.0.0.1:0")
            .await
            .context("cannot bind the relay's port")?;
        let endpoint = format!("tcp/{}", listener.local_addr()?);
        let (cut, cut_rx) = watch::channel(false);
        let task = tokio::spawn(async move {
            while let Ok((down, _)) = listener.accept().await {
                let cut = cut_rx.clone();
                tokio::spawn(async move {
                    let Ok(up) = TcpStream::connect(upstream).await else {
                        return;
                    };
                    let _ = (down.set_nodelay(true), up.set_nodelay(true));
                    let (down_read, down_write) = down.into_split();
                    let (up_read, up_write) = up.into_split();
                    tokio::join!(
                        pipe(down_read, up_write, cut.clone()),
                        pipe(up_read, down_write, cut),
                    );
                });
            }
        });
        Ok(Relay {
            cut,
            endpoint,
            task,
        })
    }

    /// The endpoint to connect to instead of the upstream: `tcp/127.0.0.1:<port>`.
    pub fn endpoint(&self) -> &str {
        &self.endpoint
    }

    /// From now on no byte moves.
    pub fn cut(&self) {
        self.cut.send_replace(true);
    }

    /// Bytes move again.
    pub fn heal(&self) {
        self.cut.send_replace(false);
    }
}

impl Drop for Relay {
    fn drop(&mut self) {
        self.task.abort();
    }
}

/// Copies `from` to `to`, holding each read while the relay is cut.
async fn pipe(mut from: OwnedReadHalf, mut to: OwnedWriteHalf, mut cut: watch::Receiver<bool>) {
    let mut buf = vec![0u8; 64 * 1024];
    loop {
        if cut.wait_for(|c| !c).await.is_err() {
            return;
        }
        let n = match from.read(&mut buf).await {
            Ok(0) | Err(_) => 0,
            Ok(n) => n,
        };
        if cut.wait_for(|c| !c).await.is_err() || n == 0 {
            let _ = to.shutdown().await;
            return;
        }
        if to.write_all(&buf[..n]).await.is_err() {
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[tokio::test]
    async fn a_cut_relay_holds_every_byte_until_it_heals() {
        let upstream = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let relay = Relay::start(upstream.local_addr().unwrap()).await.unwrap();
        let addr = relay.endpoint().trim_start_matches("tcp/").to_string();
        let mut client = TcpStream::connect(addr).await.unwrap();
        let (mut server, _) = upstream.accept().await.unwrap();
        let mut buf = [0u8; 5];
        client.write_all(b"hello").await.unwrap();
        server.read_exact(&mut buf).await.unwrap();
        assert_eq!(&buf, b"hello");
        relay.cut();
        client.write_all(b"again").await.unwrap();
        let held = tokio::time::timeout(Duration::from_millis(200), server.read(&mut buf)).await;
        assert!(held.is_err(), "a byte crossed the cut");
        relay.heal();
        tokio::time::timeout(Duration::from_secs(5), server.read_exact(&mut buf))
            .await
            .expect("healed in time")
            .unwrap();
        assert_eq!(&buf, b"again");
    }
}
