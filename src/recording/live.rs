//! A live Foxglove view: the Foxglove WebSocket protocol (the `foxglove`
//! SDK's server) with exactly the channels, schemas and messages of
//! `run.mcap` — the recorder writes each message to both. The server runs
//! on its own threads with a bounded queue per client (the oldest messages
//! are dropped for a client that cannot keep up), so a slow viewer never
//! holds up the recorder, and the recorder never the loop.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow};
use foxglove::{ChannelBuilder, PartialMetadata, RawChannel, Schema, WebSocketServer};

/// Default address: this machine only, Foxglove's usual port.
pub const DEFAULT_ADDR: &str = "127.0.0.1:8765";

/// Messages queued per client before the oldest are dropped.
const BACKLOG: usize = 4096;

/// Plant states go out at most this often (run time, ns): 100 per second
/// of run time, more than a viewer draws, a tenth of a 1 kHz plant's.
/// Serialising and sending all of them live costs the loop's machine
/// what the loop needs; the recording keeps every one.
pub const STATE_INTERVAL_NS: u64 = 10_000_000;

/// The server and its channels, keyed by the recording's channel ids.
pub struct LiveView {
    ctx: Arc<foxglove::Context>,
    server: Option<foxglove::WebSocketServerHandle>,
    channels: HashMap<u16, Arc<RawChannel>>,
    addr: SocketAddr,
    /// The channel thinned to [`STATE_INTERVAL_NS`] and its last log time.
    thinned: Option<(u16, Option<u64>)>,
}

impl LiveView {
    /// Serve on `addr` (`HOST:PORT`; port 0 picks a free one).
    pub fn start(addr: &str) -> Result<Self> {
        let sock: SocketAddr = addr.parse().with_context(|| {
            format!("--foxglove {addr}: expected HOST:PORT, e.g. {DEFAULT_ADDR}")
        })?;
        let ctx = foxglove::Context::new();
        let server = WebSocketServer::new()
            .name("sprout")
            .context(&ctx)
            .bind(sock.ip().to_string(), sock.port())
            .message_backlog_size(BACKLOG)
            .start_blocking()
            .map_err(|e| anyhow!("--foxglove {addr}: cannot serve: {e}"))?;
        let addr = SocketAddr::new(sock.ip(), server.port());
        Ok(Self {
            ctx,
            server: Some(server),
            channels: HashMap::new(),
            addr,
            thinned: None,
        })
    }

    /// Where the server listens (the port it got if 0 was asked for).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Advertise the recording's channel `id` on `topic` with its JSON
    /// schema `schema` named `name`.
    pub(super) fn add_channel(
        &mut self,
        id: u16,
        topic: &str,
        name: &str,
        schema: &[u8],
    ) -> Result<()> {
        let ch = ChannelBuilder::new(topic)
            .context(&self.ctx)
            .message_encoding("json")
            .schema(Schema::new(name, "jsonschema", schema.to_vec()))
            .build_raw()
            .map_err(|e| anyhow!("Foxglove channel {topic}: {e}"))?;
        self.channels.insert(id, ch);
        Ok(())
    }

    /// Thin channel `id` (the plant states) to [`STATE_INTERVAL_NS`].
    pub(super) fn thin(&mut self, id: u16) {
        self.thinned = Some((id, None));
    }

    /// Send one message of channel `id` (JSON bytes) stamped `log_time`.
    pub(super) fn log(&mut self, id: u16, log_time: u64, data: &[u8]) {
        if let Some((thin, last)) = &mut self.thinned
            && *thin == id
        {
            if last.is_some_and(|l| log_time < l + STATE_INTERVAL_NS) {
                return;
            }
            *last = Some(log_time);
        }
        if let Some(ch) = self.channels.get(&id) {
            ch.log_with_meta(
                data,
                PartialMetadata {
                    log_time: Some(log_time),
                },
            );
        }
    }

    /// Wait up to `timeout` for a viewer to subscribe to the channel on
    /// `topic`; whether one did.
    pub fn wait_for_viewer(&self, topic: &str, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        let Some(ch) = self.channels.values().find(|c| c.topic() == topic) else {
            return false;
        };
        while Instant::now() < deadline {
            if ch.has_sinks() {
                return true;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        false
    }
}

impl Drop for LiveView {
    fn drop(&mut self) {
        if let Some(s) = self.server.take() {
            // Close the clients' connections now (the handle would abort them).
            let _ = s.stop();
        }
    }
}
