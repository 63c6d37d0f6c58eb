//! `[nmea] listen = "127.0.0.1:10110"`: the NMEA 0183 sentences ([`crate::nmea`]) of every
//! output epoch, as a TCP stream to any number of clients (gpsd: `gpsd -N
//! tcp://127.0.0.1:10110`; `nc 127.0.0.1 10110`).
//!
//! The CAN loop never waits for a client: it formats an epoch once and puts it on a
//! broadcast ring of `queue_epochs` entries (tokio's `broadcast`), which never blocks the
//! sender. Each client has its own task that writes from the ring; a client that falls
//! `queue_epochs` behind loses the oldest epochs (counted: `dropped`), one that cannot take
//! anything for `stall_timeout_s` is disconnected (its queued epochs counted as dropped).
//! At most `max_clients` at once; more are refused (counted). Clients come and go.
use crate::frames::RawFrame;
use crate::nmea::{FixAssembler, SentenceWriter};
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;
use tokio::io::AsyncWriteExt;
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::broadcast;

/// `[nmea]` section of the configuration (parsed by the service; off by default).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct NmeaConfig {
    /// Address to serve NMEA 0183 on (e.g. "127.0.0.1:10110"); none: no server.
    pub listen: Option<String>,
    /// Clients served at once; more are refused.
    pub max_clients: u32,
    /// Epochs queued per client before the oldest are dropped.
    pub queue_epochs: u32,
    /// A client that takes nothing for this long is disconnected (seconds).
    pub stall_timeout_s: u32,
}

impl Default for NmeaConfig {
    fn default() -> Self {
        Self {
            listen: None,
            max_clients: 16,
            queue_epochs: 64,
            stall_timeout_s: 10,
        }
    }
}

/// The ranges of `[nmea]`'s numbers (checked with the rest of the configuration).
pub const NMEA_CHECKS: &[crate::config::Check<NmeaConfig>] = {
    use crate::config::Range;
    use beacon_dr_core::config_check as check;
    &[
        check!([nmea] max_clients, Range::from(1.0).to(1024.0)),
        check!([nmea] queue_epochs, Range::from(1.0).to(100_000.0)),
        check!([nmea] stall_timeout_s, Range::from(1.0).to(3600.0)),
    ]
};

impl NmeaConfig {
    /// Every problem of the section: the ranges, and `listen` as an address.
    pub fn problems(&self) -> Vec<crate::config::Problem> {
        let mut out = crate::config::problems(self, NMEA_CHECKS, &[]);
        if let Some(l) = &self.listen
            && l.parse::<SocketAddr>().is_err()
        {
            out.push(crate::config::Problem {
                key: "[nmea] listen".into(),
                value: format!("{l:?}"),
                allowed: "an IP address and port, such as \"127.0.0.1:10110\"".into(),
            });
        }
        out
    }
}

/// What the server did (the exit summary's `nmea:` line).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct NmeaCounters {
    /// Epochs formatted (each a group of GGA, RMC, VTG, HDT, GST).
    pub epochs: u64,
    /// Clients accepted / refused (over `max_clients`) / disconnected for stalling.
    pub clients: u64,
    pub refused: u64,
    pub stalled: u64,
    /// Epochs a slow client did not get (oldest dropped from its queue).
    pub dropped: u64,
}

impl NmeaCounters {
    pub fn line(&self) -> String {
        format!(
            "nmea: epochs={} clients={} refused={} stalled={} dropped={}",
            self.epochs, self.clients, self.refused, self.stalled, self.dropped
        )
    }
}

#[derive(Debug, Default)]
struct Shared {
    clients: AtomicU64,
    connected: AtomicU64,
    refused: AtomicU64,
    stalled: AtomicU64,
    dropped: AtomicU64,
}

/// The server: the epoch formatter on the CAN loop's side, the clients on their tasks.
pub struct NmeaServer {
    assembler: FixAssembler,
    writer: SentenceWriter,
    tx: broadcast::Sender<Arc<[u8]>>,
    shared: Arc<Shared>,
    epochs: u64,
    local: SocketAddr,
    accept: tokio::task::JoinHandle<()>,
}

impl Drop for NmeaServer {
    fn drop(&mut self) {
        self.accept.abort();
    }
}

impl NmeaServer {
    /// Bind `cfg.listen` and start accepting (must run inside a tokio runtime).
    pub async fn bind(cfg: &NmeaConfig) -> std::io::Result<Option<NmeaServer>> {
        let Some(addr) = &cfg.listen else {
            return Ok(None);
        };
        let listener = TcpListener::bind(addr.as_str()).await?;
        let local = listener.local_addr()?;
        let (tx, _) = broadcast::channel(cfg.queue_epochs.max(1) as usize);
        let shared = Arc::new(Shared::default());
        let accept = tokio::spawn(accept_loop(
            listener,
            tx.clone(),
            shared.clone(),
            u64::from(cfg.max_clients),
            Duration::from_secs(u64::from(cfg.stall_timeout_s)),
        ));
        tracing::info!("NMEA 0183 on tcp://{local}");
        Ok(Some(NmeaServer {
            assembler: FixAssembler::new(),
            writer: SentenceWriter::new(),
            tx,
            shared,
            epochs: 0,
            local,
            accept,
        }))
    }

    /// The bound address (the port, when `listen` asked for port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.local
    }

    /// An output frame of the node: at each epoch's DR_STATUS the sentences go out.
    pub fn observe(&mut self, t_us: i64, frame: &RawFrame) {
        if let Some(fix) = self.assembler.observe(t_us, frame) {
            self.epochs += 1;
            if self.tx.receiver_count() > 0 {
                let text = self.writer.epoch(&fix);
                // Err only when no receiver is left: nothing to do.
                let _ = self.tx.send(Arc::from(text.as_bytes()));
            }
        }
    }

    pub fn counters(&self) -> NmeaCounters {
        let s = &self.shared;
        NmeaCounters {
            epochs: self.epochs,
            clients: s.clients.load(Ordering::Relaxed),
            refused: s.refused.load(Ordering::Relaxed),
            stalled: s.stalled.load(Ordering::Relaxed),
            dropped: s.dropped.load(Ordering::Relaxed),
        }
    }

    /// Clients connected now.
    pub fn connected(&self) -> u64 {
        self.shared.connected.load(Ordering::Relaxed)
    }
}

async fn accept_loop(
    listener: TcpListener,
    tx: broadcast::Sender<Arc<[u8]>>,
    shared: Arc<Shared>,
    max_clients: u64,
    stall: Duration,
) {
    loop {
        let (stream, peer) = match listener.accept().await {
            Ok(c) => c,
            Err(e) => {
                // EMFILE and the like: wait a little rather than spin.
                tracing::warn!("NMEA accept failed: {e}");
                tokio::time::sleep(Duration::from_millis(100)).await;
                continue;
            }
        };
        if shared.connected.load(Ordering::Relaxed) >= max_clients {
            shared.refused.fetch_add(1, Ordering::Relaxed);
            tracing::info!("NMEA client {peer} refused: {max_clients} clients already");
            continue;
        }
        shared.clients.fetch_add(1, Ordering::Relaxed);
        shared.connected.fetch_add(1, Ordering::Relaxed);
        tracing::info!("NMEA client {peer} connected");
        tokio::spawn(serve_client(
            stream,
            peer,
            tx.subscribe(),
            shared.clone(),
            stall,
        ));
    }
}

async fn serve_client(
    mut stream: TcpStream,
    peer: SocketAddr,
    mut rx: broadcast::Receiver<Arc<[u8]>>,
    shared: Arc<Shared>,
    stall: Duration,
) {
    let _ = stream.set_nodelay(true);
    let why = loop {
        match rx.recv().await {
            Ok(epoch) => match tokio::time::timeout(stall, stream.write_all(&epoch)).await {
                Ok(Ok(())) => {}
                Ok(Err(e)) => break format!("{e}"),
                Err(_) => {
                    shared.stalled.fetch_add(1, Ordering::Relaxed);
                    shared.dropped.fetch_add(rx.len() as u64, Ordering::Relaxed);
                    break format!("took nothing for {} s", stall.as_secs());
                }
            },
            Err(broadcast::error::RecvError::Lagged(n)) => {
                shared.dropped.fetch_add(n, Ordering::Relaxed);
            }
            Err(broadcast::error::RecvError::Closed) => break "service stopping".into(),
        }
    };
    shared.connected.fetch_sub(1, Ordering::Relaxed);
    tracing::info!("NMEA client {peer} gone ({why})");
}
