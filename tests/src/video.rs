//! A `/ws/video` viewer for tests: binary frames in, `{"type":"shown"}` out,
//! and the frame counter the simulator draws, read back from the JPEG.

use std::net::SocketAddr;
use std::time::Duration;

use anyhow::{Context as _, Result};
use futures_util::{SinkExt as _, StreamExt as _};
use tokio_tungstenite::tungstenite::Message;

type Socket =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// The counter drawn into a simulator JPEG (`sim::camera`), `None` if unreadable.
pub fn counter_in(jpeg: &[u8]) -> Option<u32> {
    let mut d = zune_jpeg::JpegDecoder::new(zune_jpeg::zune_core::bytestream::ZCursor::new(jpeg));
    let rgb = d.decode().ok()?;
    let (w, h) = d.dimensions()?;
    sim::camera::read_counter(&rgb, u32::try_from(w).ok()?, u32::try_from(h).ok()?)
}

/// One connected viewer.
pub struct Viewer {
    ws: Socket,
}

impl Viewer {
    /// Connect to `ws://addr/ws/video{query}`.
    pub async fn connect(addr: SocketAddr, query: &str) -> Result<Self> {
        let (ws, _) = tokio_tungstenite::connect_async(format!("ws://{addr}/ws/video{query}"))
            .await
            .context("opening /ws/video")?;
        Ok(Self { ws })
    }

    /// Connect through `via` (a proxy in front of the gateway), naming the gateway at `host`.
    pub async fn connect_via(via: SocketAddr, host: SocketAddr) -> Result<Self> {
        use tokio_tungstenite::tungstenite::client::IntoClientRequest as _;
        let mut req = format!("ws://{via}/ws/video").into_client_request()?;
        req.headers_mut().insert("host", host.to_string().parse()?);
        let (ws, _) = tokio_tungstenite::connect_async(req)
            .await
            .context("opening /ws/video")?;
        Ok(Self { ws })
    }

    /// The next binary message (status texts skipped), `None` if none comes `within`.
    pub async fn next_frame(&mut self, within: Duration) -> Result<Option<Vec<u8>>> {
        let deadline = tokio::time::Instant::now() + within;
        loop {
            match tokio::time::timeout_at(deadline, self.ws.next()).await {
                Err(_) => return Ok(None),
                Ok(Some(Ok(Message::Binary(b)))) => return Ok(Some(b.to_vec())),
                Ok(Some(Ok(_))) => continue,
                Ok(other) => anyhow::bail!("the video socket ended: {other:?}"),
            }
        }
    }

    /// The next status message.
    pub async fn next_status(&mut self, within: Duration) -> Result<serde_json::Value> {
        let deadline = tokio::time::Instant::now() + within;
        loop {
            match tokio::time::timeout_at(deadline, self.ws.next()).await {
                Err(_) => anyhow::bail!("no status message within {within:?}"),
                Ok(Some(Ok(Message::Text(t)))) => {
                    let v: serde_json::Value = serde_json::from_str(t.as_str())?;
                    if v["type"] == "status" {
                        return Ok(v);
                    }
                }
                Ok(Some(Ok(_))) => continue,
                Ok(other) => anyhow::bail!("the video socket ended: {other:?}"),
            }
        }
    }

    /// Say a frame was displayed: one more may come.
    pub async fn shown(&mut self, seq: u64) -> Result<()> {
        self.ws
            .send(Message::text(format!(r#"{{"type":"shown","seq":{seq}}}"#)))
            .await
            .context("acknowledging a frame")
    }

    /// Send any text (for tests of bad input).
    pub async fn send_text(&mut self, text: String) -> Result<()> {
        self.ws.send(Message::text(text)).await.context("sending")
    }

    /// The next message of any kind.
    pub async fn next_message(&mut self, within: Duration) -> Result<Option<Message>> {
        match tokio::time::timeout(within, self.ws.next()).await {
            Err(_) => Ok(None),
            Ok(Some(m)) => Ok(Some(m?)),
            Ok(None) => Ok(None),
        }
    }
}

/// A TCP hop in front of `to` whose way back (server → client) carries
/// `bytes_per_s` (a slow wifi link); the way there is not limited. Returns
/// the address to connect to; it serves until the process ends.
pub async fn slow_link(to: SocketAddr, bytes_per_s: f64) -> Result<SocketAddr> {
    use tokio::io::{AsyncReadExt as _, AsyncWriteExt as _};
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
    let addr = listener.local_addr()?;
    tokio::spawn(async move {
        while let Ok((client, _)) = listener.accept().await {
            let Ok(server) = tokio::net::TcpStream::connect(to).await else {
                continue;
            };
            let (mut cr, mut cw) = client.into_split();
            let (mut sr, mut sw) = server.into_split();
            tokio::spawn(async move {
                let _ = tokio::io::copy(&mut cr, &mut sw).await;
            });
            tokio::spawn(async move {
                let mut buf = [0u8; 2048];
                while let Ok(n) = sr.read(&mut buf).await {
                    if n == 0 || cw.write_all(&buf[..n]).await.is_err() {
                        break;
                    }
                    tokio::time::sleep(Duration::from_secs_f64(n as f64 / bytes_per_s)).await;
                }
            });
        }
    });
    Ok(addr)
}
