//! What the live loop needs of a CAN bus, as two small traits, so that the caller chooses
//! the bus: SocketCAN in `beacon-dr run` ([`super::socket::SocketCan`]), an in-memory bus in
//! the host tests ([`super::membus::MemBus`]). Also the wall clock, for the same reason.
//!
//! - [`CanBackend::open`] opens one interface with its kernel filter, or says why not, in
//!   classes the loop acts on ([`OpenErrorKind`]): wait for it, or stop the service.
//! - [`CanPort::recv`] gives the next frame with its kernel receive stamp; an error other
//!   than "try again" means the socket is dead and is reopened.
//! - [`CanPort::send`] never waits: a frame the kernel does not take at once is an error of
//!   a [`TxError`] class, dropped and counted by the loop.
use super::socket::TxError;
use crate::frames::RawFrame;
use std::io;
use std::time::SystemTime;

/// Which frames an interface's socket lets through: `(can_id, can_mask)` pairs with the
/// kernel's CAN_RAW rule (a frame passes if any pair matches), or every frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Filter {
    All,
    Ids(Vec<(u32, u32)>),
    /// An interface only written to (the output bus): receives nothing.
    Nothing,
}

impl Filter {
    /// Exactly these standard-format data frame ids (the mask includes the EFF and RTR
    /// flags, so an extended or remote frame with the same number does not pass).
    pub fn standard_ids(ids: impl IntoIterator<Item = u32>) -> Self {
        let mask = libc::CAN_SFF_MASK | libc::CAN_EFF_FLAG | libc::CAN_RTR_FLAG;
        Filter::Ids(ids.into_iter().map(|id| (id, mask)).collect())
    }

    /// The kernel filter's rule for a received `can_id` (flags included), in user space.
    pub fn passes(&self, can_id: u32) -> bool {
        match self {
            Filter::All => true,
            Filter::Nothing => false,
            Filter::Ids(pairs) => pairs.iter().any(|&(id, mask)| can_id & mask == id & mask),
        }
    }
}

/// Why an interface could not be opened, in the classes the service acts on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OpenErrorKind {
    /// No such interface (yet): waited for, with a periodic "still waiting" line.
    Missing,
    /// It exists but is down: waited for.
    Down,
    /// Another error that may pass (ENOBUFS, ENOMEM, ...): retried.
    Transient,
    /// Permanent: this kernel has no CAN support (EAFNOSUPPORT / EPROTONOSUPPORT).
    NoCanSupport,
    /// Permanent: the interface exists and is not a CAN interface (e.g. `lo`, `eth0`).
    NotCan,
    /// Permanent: not allowed to open a CAN socket (EACCES / EPERM).
    PermissionDenied,
}

impl OpenErrorKind {
    pub fn is_permanent(self) -> bool {
        matches!(
            self,
            Self::NoCanSupport | Self::NotCan | Self::PermissionDenied
        )
    }
}

/// An open failure: its class and the underlying error.
#[derive(Debug)]
pub struct OpenError {
    pub kind: OpenErrorKind,
    pub source: io::Error,
}

impl std::fmt::Display for OpenError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.source)
    }
}

impl std::error::Error for OpenError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        Some(&self.source)
    }
}

impl OpenError {
    pub fn new(kind: OpenErrorKind, source: io::Error) -> Self {
        Self { kind, source }
    }

    /// Classify a socket/bind error by errno (the NotCan and Missing cases that errno
    /// alone cannot tell apart are decided by the backend, which can look the name up).
    pub fn from_io(e: io::Error) -> Self {
        let kind = match e.raw_os_error() {
            Some(libc::EAFNOSUPPORT) | Some(libc::EPROTONOSUPPORT) => OpenErrorKind::NoCanSupport,
            Some(libc::EACCES) | Some(libc::EPERM) => OpenErrorKind::PermissionDenied,
            Some(libc::ENODEV) | Some(libc::ENXIO) => OpenErrorKind::Missing,
            Some(libc::ENETDOWN) => OpenErrorKind::Down,
            _ => OpenErrorKind::Transient,
        };
        Self { kind, source: e }
    }
}

/// One open CAN interface.
#[allow(async_fn_in_trait)] // used with generics only, on one thread
pub trait CanPort {
    /// Next frame that passes the port's filter, with its kernel receive stamp (wall
    /// clock) if there is one.
    async fn recv(&self) -> io::Result<(RawFrame, Option<SystemTime>)>;
    /// Send without ever waiting.
    fn send(&self, frame: &RawFrame) -> Result<(), TxError>;
    /// Whether receive stamps come from the kernel (for the start-up line).
    fn kernel_timestamps(&self) -> bool {
        true
    }
}

/// Opens interfaces by name.
pub trait CanBackend {
    type Port: CanPort;
    fn open(&mut self, iface: &str, filter: &Filter) -> Result<Self::Port, OpenError>;
}

/// The wall clock the kernel stamps frames with. The loop's monotonic time is tokio's
/// (`tokio::time::Instant`), which tests pause and advance; a test clock derives the wall
/// clock from it so that both agree.
pub trait WallClock {
    fn now(&self) -> SystemTime;
}

/// The real wall clock.
#[derive(Debug, Clone, Copy, Default)]
pub struct SystemWallClock;

impl WallClock for SystemWallClock {
    fn now(&self) -> SystemTime {
        SystemTime::now()
    }
}

/// A wall clock that reads `base` at the tokio instant `at` and runs with tokio's clock
/// (virtual time when paused).
#[derive(Debug, Clone, Copy)]
pub struct TokioWallClock {
    pub base: SystemTime,
    pub at: tokio::time::Instant,
}

impl TokioWallClock {
    pub fn starting_at(base: SystemTime) -> Self {
        Self {
            base,
            at: tokio::time::Instant::now(),
        }
    }
}

impl WallClock for TokioWallClock {
    fn now(&self) -> SystemTime {
        self.base + tokio::time::Instant::now().duration_since(self.at)
    }
}
