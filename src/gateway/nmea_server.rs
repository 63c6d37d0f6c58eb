//! `[nmea] listen = "127.0.0.1:10110"`: the NMEA 0183 sentences ([`crate::nmea`]) of every
//! output epoch, as a TCP stream to any number of clients (gpsd: `gpsd -N
//! tcp://127.0.0.1:10110`; `nc 127.0.0.1 10110`).
//!
//! The CAN loop never waits for a client: it formats an epoch once (only while someone is
//! connected) and pushes it onto each client's queue of at most `queue_epochs` entries,
//! dropping that queue's oldest epoch when it is full (counted: `dropped`). Each client has
//! its own task that writes from its queue; one that cannot take anything for
//! `stall_timeout_s` is disconnected (`stalled`).
//! At most `max_clients` at once; more are refused (counted). Clients come and go.
use crate::frames::RawFrame;
use crate::nmea::{FixAssembler, SentenceWriter};
use std::collections::VecDeque;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::io::AsyncWriteExt;
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::Notify;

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
    /// Each connected client's queue (the loop pushes, the client's task pops).
    queues: Mutex<Vec<Arc<ClientQueue>>>,
}

/// One client's bounded queue of epochs: full, the oldest is dropped (and counted).
#[derive(Debug, Default)]
struct ClientQueue {
    epochs: Mutex<(VecDeque<Arc<[u8]>>, bool)>,
    ready: Notify,
}

impl ClientQueue {
    fn close(&self) {
        self.epochs.lock().expect("queue lock").1 = true;
        self.ready.notify_one();
    }
}

/// The server: the epoch formatter on the CAN loop's side, the clients on their tasks.
pub struct NmeaServer {
    assembler: FixAssembler,
    writer: SentenceWriter,
    shared: Arc<Shared>,
    queue_epochs: usize,
    epochs: u64,
    local: SocketAddr,
    accept: tokio::task::JoinHandle<()>,
}

impl Drop for NmeaServer {
    fn drop(&mut self) {
        self.accept.abort();
        for q in self.shared.queues.lock().expect("queues lock").drain(..) {
            q.close();
        }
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
        let shared = Arc::new(Shared::default());
        let accept = tokio::spawn(accept_loop(
            listener,
            shared.clone(),
            u64::from(cfg.max_clients),
            Duration::from_secs(u64::from(cfg.stall_timeout_s)),
        ));
        tracing::info!("NMEA 0183 on tcp://{local}");
        Ok(Some(NmeaServer {
            assembler: FixAssembler::new(),
            writer: SentenceWriter::new(),
            shared,
            queue_epochs: cfg.queue_epochs.max(1) as usize,
            epochs: 0,
            local,
            accept,
        }))
    }

    /// The bound address (the port, when `listen` asked for port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.local
    }

    /// An output frame of the node; a completed epoch's sentences go out. Never waits: each
    /// client's queue takes the epoch, dropping its oldest when full.
    pub fn observe(&mut self, t_us: i64, frame: &RawFrame) {
        if let Some(fix) = self.assembler.observe(t_us, frame) {
            self.publish(&fix);
        }
    }

    /// The end of the node's output batch: the last epoch in it is complete.
    pub fn end_batch(&mut self) {
        if let Some(fix) = self.assembler.finish() {
            self.publish(&fix);
        }
    }

    fn publish(&mut self, fix: &crate::nmea::Fix) {
        self.epochs += 1;
        let queues = self.shared.queues.lock().expect("queues lock");
        if queues.is_empty() {
            return;
        }
        let epoch: Arc<[u8]> = Arc::from(self.writer.epoch(fix).as_bytes());
        for q in queues.iter() {
            let mut e = q.epochs.lock().expect("queue lock");
            if e.0.len() >= self.queue_epochs {
                e.0.pop_front();
                self.shared.dropped.fetch_add(1, Ordering::Relaxed);
            }
            e.0.push_back(epoch.clone());
            drop(e);
            q.ready.notify_one();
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
        let queue = Arc::new(ClientQueue::default());
        shared
            .queues
            .lock()
            .expect("queues lock")
            .push(queue.clone());
        tracing::info!("NMEA client {peer} connected");
        tokio::spawn(serve_client(stream, peer, queue, shared.clone(), stall));
    }
}

async fn serve_client(
    mut stream: TcpStream,
    peer: SocketAddr,
    queue: Arc<ClientQueue>,
    shared: Arc<Shared>,
    stall: Duration,
) {
    let _ = stream.set_nodelay(true);
    let why = loop {
        let next = {
            let mut e = queue.epochs.lock().expect("queue lock");
            match e.0.pop_front() {
                Some(epoch) => Ok(epoch),
                None => Err(e.1),
            }
        };
        match next {
            Ok(epoch) => match tokio::time::timeout(stall, stream.write_all(&epoch)).await {
                Ok(Ok(())) => {}
                Ok(Err(e)) => break format!("{e}"),
                Err(_) => {
                    shared.stalled.fetch_add(1, Ordering::Relaxed);
                    break format!("took nothing for {} s", stall.as_secs());
                }
            },
            Err(true) => break "service stopping".into(),
            Err(false) => queue.ready.notified().await,
        }
    };
    shared
        .queues
        .lock()
        .expect("queues lock")
        .retain(|q| !Arc::ptr_eq(q, &queue));
    shared.connected.fetch_sub(1, Ordering::Relaxed);
    tracing::info!("NMEA client {peer} gone ({why})");
}
