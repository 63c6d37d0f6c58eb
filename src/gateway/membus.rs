//! An in-memory CAN "kernel" for host tests of the live loop: interfaces that can be
//! created, deleted, taken down and up, made to refuse transmits (ENOBUFS), a kernel
//! without CAN support or a caller without permission, and frames delivered with the
//! receive stamp the test chooses. Single-threaded (the loop runs on one task).
//!
//! It behaves as SocketCAN does where the loop can tell: a socket of a deleted interface
//! fails with ENODEV, of a downed one with ENETDOWN (receive) / is refused (send), and a
//! re-created interface needs a new socket.
use super::port::{CanBackend, CanPort, Filter, OpenError, OpenErrorKind};
use super::socket::TxError;
use crate::frames::RawFrame;
use std::cell::RefCell;
use std::collections::{BTreeMap, VecDeque};
use std::io;
use std::rc::{Rc, Weak};
use std::time::SystemTime;
use tokio::sync::Notify;

/// What a send does on an interface that is up.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TxMode {
    #[default]
    Accept,
    /// Every send fails with ENOBUFS (transmit queue full).
    QueueFull,
}

#[derive(Debug)]
struct Iface {
    is_can: bool,
    up: bool,
    /// Bumped when the interface is deleted: sockets of an older generation are dead.
    generation: u64,
    tx: TxMode,
    /// Frames sent, with the tokio instant (kept only while `record` is on).
    sent: Vec<(tokio::time::Instant, RawFrame)>,
    sent_count: u64,
    refused_count: u64,
    ports: Vec<Weak<RefCell<PortState>>>,
}

#[derive(Debug)]
struct PortState {
    queue: VecDeque<(RawFrame, Option<SystemTime>)>,
    /// A pending socket error (ENETDOWN at link down, ENODEV at deletion).
    error: Option<i32>,
    filter: Filter,
}

#[derive(Debug, Default)]
struct Net {
    ifaces: BTreeMap<String, Iface>,
    no_can_support: bool,
    permission_denied: bool,
    record: bool,
    opens: u64,
}

/// The test's handle and the backend the loop opens ports with (clones share one bus).
#[derive(Clone, Default)]
pub struct MemBus {
    net: Rc<RefCell<Net>>,
    notify: Rc<Notify>,
}

/// Bound on frames queued per socket, like a socket receive buffer: older ones are kept,
/// newer ones dropped when it is full (the kernel drops on a full buffer).
const RX_QUEUE_LIMIT: usize = 10_000;

impl MemBus {
    pub fn new() -> Self {
        let bus = Self::default();
        bus.net.borrow_mut().record = true;
        bus
    }

    /// Keep every sent frame for [`MemBus::sent`] (on by default; off for long runs).
    pub fn set_record(&self, on: bool) {
        self.net.borrow_mut().record = on;
    }

    /// `ip link add NAME type vcan && ip link set NAME up` (or re-create after a delete).
    pub fn add_can(&self, name: &str) {
        self.add(name, true);
    }

    /// An interface that is not CAN (like `lo`).
    pub fn add_other(&self, name: &str) {
        self.add(name, false);
    }

    fn add(&self, name: &str, is_can: bool) {
        let mut net = self.net.borrow_mut();
        let generation = net.ifaces.get(name).map_or(0, |i| i.generation + 1);
        net.ifaces.insert(
            name.to_string(),
            Iface {
                is_can,
                up: true,
                generation,
                tx: TxMode::Accept,
                sent: Vec::new(),
                sent_count: 0,
                refused_count: 0,
                ports: Vec::new(),
            },
        );
        drop(net);
        self.notify.notify_waiters();
    }

    /// `ip link del NAME`: its sockets fail with ENODEV.
    pub fn delete(&self, name: &str) {
        if let Some(i) = self.net.borrow_mut().ifaces.remove(name) {
            for p in i.ports.iter().filter_map(Weak::upgrade) {
                p.borrow_mut().error = Some(libc::ENODEV);
            }
        }
        self.notify.notify_waiters();
    }

    /// `ip link set NAME down|up`: at down, its sockets get ENETDOWN once and sends are
    /// refused (ENETDOWN) while it is down.
    pub fn set_up(&self, name: &str, up: bool) {
        if let Some(i) = self.net.borrow_mut().ifaces.get_mut(name) {
            if i.up && !up {
                for p in i.ports.iter().filter_map(Weak::upgrade) {
                    p.borrow_mut().error = Some(libc::ENETDOWN);
                }
            }
            i.up = up;
        }
        self.notify.notify_waiters();
    }

    pub fn set_tx_mode(&self, name: &str, mode: TxMode) {
        if let Some(i) = self.net.borrow_mut().ifaces.get_mut(name) {
            i.tx = mode;
        }
    }

    /// No `can`/`can_raw` in this kernel: every open fails with EAFNOSUPPORT.
    pub fn set_no_can_support(&self, on: bool) {
        self.net.borrow_mut().no_can_support = on;
    }

    pub fn set_permission_denied(&self, on: bool) {
        self.net.borrow_mut().permission_denied = on;
    }

    /// A frame on the wire of `name`, stamped `stamp` by the "kernel": queued on every open
    /// socket of it whose filter passes it. Returns how many sockets took it.
    pub fn deliver(&self, name: &str, frame: RawFrame, stamp: Option<SystemTime>) -> usize {
        let mut n = 0;
        if let Some(i) = self.net.borrow_mut().ifaces.get_mut(name) {
            i.ports.retain(|w| w.strong_count() > 0);
            if !i.up {
                return 0;
            }
            for p in i.ports.iter().filter_map(Weak::upgrade) {
                let mut p = p.borrow_mut();
                if p.filter.passes(frame.id) && p.queue.len() < RX_QUEUE_LIMIT {
                    p.queue.push_back((frame, stamp));
                    n += 1;
                }
            }
        }
        if n > 0 {
            self.notify.notify_waiters();
        }
        n
    }

    /// The frames sent on `name` so far (while recording), with the tokio instant.
    pub fn sent(&self, name: &str) -> Vec<(tokio::time::Instant, RawFrame)> {
        self.net
            .borrow()
            .ifaces
            .get(name)
            .map(|i| i.sent.clone())
            .unwrap_or_default()
    }

    /// (taken, refused) sends on `name` since it was (re-)created.
    pub fn send_counts(&self, name: &str) -> (u64, u64) {
        self.net
            .borrow()
            .ifaces
            .get(name)
            .map_or((0, 0), |i| (i.sent_count, i.refused_count))
    }

    /// How many sockets are open on `name` now.
    pub fn open_sockets(&self, name: &str) -> usize {
        self.net.borrow().ifaces.get(name).map_or(0, |i| {
            i.ports.iter().filter(|w| w.strong_count() > 0).count()
        })
    }

    /// How many opens succeeded so far.
    pub fn opens(&self) -> u64 {
        self.net.borrow().opens
    }
}

/// A socket on the in-memory bus.
pub struct MemPort {
    name: String,
    generation: u64,
    state: Rc<RefCell<PortState>>,
    net: Rc<RefCell<Net>>,
    notify: Rc<Notify>,
}

impl CanBackend for MemBus {
    type Port = MemPort;

    fn open(&mut self, iface: &str, filter: &Filter) -> Result<MemPort, OpenError> {
        let err = |kind, errno| OpenError::new(kind, io::Error::from_raw_os_error(errno));
        let mut net = self.net.borrow_mut();
        if net.no_can_support {
            return Err(err(OpenErrorKind::NoCanSupport, libc::EAFNOSUPPORT));
        }
        if net.permission_denied {
            return Err(err(OpenErrorKind::PermissionDenied, libc::EACCES));
        }
        let Some(i) = net.ifaces.get_mut(iface) else {
            return Err(err(OpenErrorKind::Missing, libc::ENODEV));
        };
        if !i.is_can {
            return Err(err(OpenErrorKind::NotCan, libc::ENODEV));
        }
        if !i.up {
            return Err(err(OpenErrorKind::Down, libc::ENETDOWN));
        }
        let state = Rc::new(RefCell::new(PortState {
            queue: VecDeque::new(),
            error: None,
            filter: filter.clone(),
        }));
        i.ports.retain(|w| w.strong_count() > 0);
        i.ports.push(Rc::downgrade(&state));
        let generation = i.generation;
        net.opens += 1;
        Ok(MemPort {
            name: iface.to_string(),
            generation,
            state,
            net: self.net.clone(),
            notify: self.notify.clone(),
        })
    }
}

impl CanPort for MemPort {
    async fn recv(&self) -> io::Result<(RawFrame, Option<SystemTime>)> {
        loop {
            let notified = self.notify.notified();
            {
                let mut s = self.state.borrow_mut();
                if let Some(errno) = s.error.take() {
                    return Err(io::Error::from_raw_os_error(errno));
                }
                if let Some(f) = s.queue.pop_front() {
                    return Ok(f);
                }
            }
            notified.await;
        }
    }

    fn send(&self, frame: &RawFrame) -> Result<(), TxError> {
        let mut net = self.net.borrow_mut();
        let record = net.record;
        let Some(i) = net
            .ifaces
            .get_mut(&self.name)
            .filter(|i| i.generation == self.generation)
        else {
            return Err(TxError::InterfaceGone);
        };
        let result = if !i.up {
            Err(TxError::BusDown)
        } else if i.tx == TxMode::QueueFull {
            Err(TxError::QueueFull)
        } else {
            Ok(())
        };
        match result {
            Ok(()) => {
                i.sent_count += 1;
                if record {
                    i.sent.push((tokio::time::Instant::now(), *frame));
                }
            }
            Err(_) => i.refused_count += 1,
        }
        result
    }
}
