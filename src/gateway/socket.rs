//! The SocketCAN side: open with kernel filters and receive stamps, non-blocking send,
//! error classification and the reopen backoff. No engine logic here.
use super::port::{CanBackend, CanPort, Filter, OpenError, OpenErrorKind};
use crate::frames::{
    ID_BEACON_INFO, ID_BEACON_PASSAGE, ID_GYRO_YAW, ID_VEHICLE_SPEED_PULSE, RawFrame,
};
use socketcan::SocketOptions;
use socketcan::tokio::{CanFdSocket, CanSocket};
use std::io;
use std::time::{Duration, SystemTime};

/// The four input messages the kernel lets through to us.
pub const INPUT_IDS: [u32; 4] = [
    ID_VEHICLE_SPEED_PULSE,
    ID_GYRO_YAW,
    ID_BEACON_INFO,
    ID_BEACON_PASSAGE,
];

/// Kernel receive filters `(can_id, can_mask)`: exactly the input IDs as standard data
/// frames (the mask includes the EFF and RTR flags, so an extended or remote frame with
/// the same number does not pass).
pub fn input_filters() -> Vec<(u32, u32)> {
    match Filter::standard_ids(INPUT_IDS) {
        Filter::Ids(pairs) => pairs,
        _ => unreachable!("standard_ids gives ids"),
    }
}

/// The kernel filter's rule for a received `can_id` (flags included), in user space.
pub fn passes_input_filter(can_id: u32) -> bool {
    Filter::standard_ids(INPUT_IDS).passes(can_id)
}

/// Why a frame could not be sent. Every case means: drop it, count it, go on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TxError {
    /// ENOBUFS (qdisc/driver queue full) or EAGAIN (socket send buffer full).
    QueueFull,
    /// ENETDOWN / ENETUNREACH / EIO: interface down or controller bus-off.
    BusDown,
    /// ENODEV / ENXIO / EBADF: the interface is gone; the socket must be reopened.
    InterfaceGone,
    /// Anything else (errno).
    Other(i32),
}

/// Classify a send error (pure).
pub fn classify_tx_error(e: &io::Error) -> TxError {
    if e.kind() == io::ErrorKind::WouldBlock {
        return TxError::QueueFull;
    }
    match e.raw_os_error() {
        Some(libc::ENOBUFS) | Some(libc::EAGAIN) => TxError::QueueFull,
        Some(libc::ENETDOWN) | Some(libc::ENETUNREACH) | Some(libc::EIO) => TxError::BusDown,
        Some(libc::ENODEV) | Some(libc::ENXIO) | Some(libc::EBADF) => TxError::InterfaceGone,
        Some(n) => TxError::Other(n),
        None => TxError::Other(0),
    }
}

/// A receive error means either "try again" or "this socket is dead, reopen" (pure).
pub fn rx_error_needs_reopen(e: &io::Error) -> bool {
    !matches!(
        e.kind(),
        io::ErrorKind::WouldBlock | io::ErrorKind::Interrupted
    )
}

/// RawFrame from the kernel's frame: flags (EFF, RTR) stay in `id`, so such frames have
/// `id > 0x7FF` and the node rejects them as unknown.
pub fn raw_from_can(f: &libc::can_frame) -> RawFrame {
    RawFrame::new(f.can_id, &f.data[..usize::from(f.can_dlc.min(8))])
}

/// RawFrame from the kernel's CAN FD frame (flags in `id` as for classic frames; the FD
/// flags byte, bit-rate switch and error state, is not kept).
pub fn raw_from_canfd(f: &libc::canfd_frame) -> RawFrame {
    RawFrame::fd(f.can_id, &f.data[..usize::from(f.len).min(f.data.len())])
}

/// RawFrame from whatever an FD-mode socket received.
fn raw_from_any(f: &socketcan::CanAnyFrame) -> RawFrame {
    use socketcan::CanAnyFrame as Any;
    match f {
        Any::Normal(d) => raw_from_can(d.as_ref()),
        Any::Remote(r) => raw_from_can(r.as_ref()),
        Any::Error(e) => raw_from_can(e.as_ref()),
        Any::Fd(d) => raw_from_canfd(d.as_ref()),
    }
}

/// The kernel's frame for a RawFrame to send (a classic frame: the gateway sends only the
/// contract's frames).
pub fn can_from_raw(f: &RawFrame) -> libc::can_frame {
    debug_assert!(!f.fd, "the gateway sends classic frames only");
    // SAFETY: can_frame is plain old data; all-zero is a valid value.
    let mut c: libc::can_frame = unsafe { std::mem::zeroed() };
    c.can_id = if f.id > libc::CAN_SFF_MASK && f.id & libc::CAN_EFF_FLAG == 0 {
        f.id | libc::CAN_EFF_FLAG
    } else {
        f.id
    };
    c.can_dlc = f.len.min(8);
    c.data = f.first8();
    c
}

/// A CAN_RAW socket in CAN FD mode (it receives classic and FD frames: a car's own bus
/// may carry FD frames a vehicle mapping reads), or classic where the kernel has no FD.
enum Sock {
    Fd(CanFdSocket),
    Classic(CanSocket),
}

/// The same call on either kind of socket.
macro_rules! on_sock {
    ($sock:expr, $s:ident => $e:expr) => {
        match $sock {
            Sock::Fd($s) => $e,
            Sock::Classic($s) => $e,
        }
    };
}

/// An open, filtered, non-blocking CAN_RAW socket.
pub struct Bus {
    sock: Sock,
    /// Kernel receive stamps are enabled (else the service stamps on read).
    pub timestamps: bool,
    filter: Filter,
}

/// Requested receive buffer (bytes): about 10,000 queued frames.
const RCVBUF_BYTES: libc::c_int = 1 << 20;

/// `ARPHRD_CAN`: the link type of every CAN interface (can, vcan, vxcan, slcan).
const ARPHRD_CAN: u32 = 280;

/// What sysfs says of an interface name (`/sys/class/net/NAME/{type,flags}`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkInfo {
    /// sysfs is not there or unreadable: the socket calls decide.
    Unknown,
    Missing,
    /// It exists: its ARPHRD link type and whether it is administratively up.
    Present {
        link_type: u32,
        up: bool,
    },
}

/// Look an interface up in sysfs (no ioctl, no netlink: plain files any user can read).
pub fn link_info(iface: &str) -> LinkInfo {
    link_info_in(std::path::Path::new("/sys/class/net"), iface)
}

/// Why `iface` will not deliver the CAN FD frames a mapping needs (`bytes` > 8): its MTU in
/// sysfs is a classic bus's 16 (an FD bus's is 72). `None` when it is FD, when no frame
/// needs FD, or when sysfs cannot tell.
pub fn fd_mode_missing(iface: &str, bytes: u8) -> Option<String> {
    fd_mode_missing_in(std::path::Path::new("/sys/class/net"), iface, bytes)
}

/// [`fd_mode_missing`] under another sysfs root (tests).
pub fn fd_mode_missing_in(root: &std::path::Path, iface: &str, bytes: u8) -> Option<String> {
    if bytes <= 8 {
        return None;
    }
    let mtu: u32 = std::fs::read_to_string(root.join(iface).join("mtu"))
        .ok()?
        .trim()
        .parse()
        .ok()?;
    (mtu < 72).then(|| {
        format!(
            "{iface} is a classic CAN bus (MTU {mtu}), but the [vehicle_bus] mapping reads signals \
             up to byte {bytes} of its frames: CAN FD frames will not arrive until it is in FD mode \
             (`ip link set {iface} type can bitrate 500000 dbitrate 2000000 fd on`; a vcan: \
             `ip link set {iface} mtu 72`, while it is down)"
        )
    })
}

/// [`link_info`] under another sysfs root (tests).
pub fn link_info_in(root: &std::path::Path, iface: &str) -> LinkInfo {
    if !root.is_dir() {
        return LinkInfo::Unknown;
    }
    let dir = root.join(iface);
    let read = |name: &str| std::fs::read_to_string(dir.join(name));
    match (read("type"), read("flags")) {
        (Ok(t), Ok(f)) => {
            let link_type = t.trim().parse().unwrap_or(0);
            let flags = u32::from_str_radix(f.trim().trim_start_matches("0x"), 16).unwrap_or(0);
            LinkInfo::Present {
                link_type,
                up: flags & libc::IFF_UP as u32 != 0,
            }
        }
        (Err(e), _) | (_, Err(e)) if e.kind() == io::ErrorKind::NotFound => LinkInfo::Missing,
        _ => LinkInfo::Unknown,
    }
}

/// Open `iface` with `filter`: first a CAN socket at all (so a kernel without CAN support
/// is told apart from a missing interface), then the name (missing / not CAN / down, from
/// sysfs), then bind, filters and `SO_TIMESTAMPNS`.
pub fn open_bus(iface: &str, filter: &Filter) -> Result<Bus, OpenError> {
    // Interface index 0: any CAN interface. Fails with EAFNOSUPPORT / EPROTONOSUPPORT
    // without the `can` / `can_raw` modules, EACCES / EPERM when not allowed.
    drop(<socketcan::CanSocket as socketcan::Socket>::open_iface(0).map_err(OpenError::from_io)?);
    let not = |kind, msg: String| OpenError::new(kind, io::Error::other(msg));
    match link_info(iface) {
        LinkInfo::Missing => {
            return Err(not(
                OpenErrorKind::Missing,
                format!("no interface named {iface}"),
            ));
        }
        LinkInfo::Present { link_type, .. } if link_type != ARPHRD_CAN => {
            return Err(not(
                OpenErrorKind::NotCan,
                format!("link type {link_type}; CAN interfaces are {ARPHRD_CAN}"),
            ));
        }
        LinkInfo::Present { up: false, .. } => {
            return Err(OpenError::new(
                OpenErrorKind::Down,
                io::Error::from_raw_os_error(libc::ENETDOWN),
            ));
        }
        _ => {}
    }
    Bus::open_filtered(iface, filter).map_err(OpenError::from_io)
}

/// The real bus: SocketCAN, through [`open_bus`].
#[derive(Debug, Clone, Copy, Default)]
pub struct SocketCan;

impl CanBackend for SocketCan {
    type Port = Bus;
    fn open(&mut self, iface: &str, filter: &Filter) -> Result<Bus, OpenError> {
        open_bus(iface, filter)
    }
}

impl Bus {
    /// Open `iface` with the four contract inputs (or every id if `all_ids`).
    pub fn open(iface: &str, all_ids: bool) -> io::Result<Bus> {
        let filter = if all_ids {
            Filter::All
        } else {
            Filter::standard_ids(INPUT_IDS)
        };
        Self::open_filtered(iface, &filter)
    }

    /// Open `iface` in CAN FD mode (classic if the kernel refuses it): bind, set the
    /// filter and enable `SO_TIMESTAMPNS`.
    pub fn open_filtered(iface: &str, filter: &Filter) -> io::Result<Bus> {
        let sock = match CanFdSocket::open(iface) {
            Ok(s) => Sock::Fd(s),
            Err(e) => {
                let s = CanSocket::open(iface)?;
                tracing::warn!("{iface}: no CAN FD ({e}); classic frames only");
                Sock::Classic(s)
            }
        };
        match filter {
            Filter::All => {}
            Filter::Nothing => on_sock!(&sock, s => s.set_filter_drop_all())?,
            Filter::Ids(pairs) => {
                let filters: Vec<socketcan::CanFilter> = pairs
                    .iter()
                    .map(|&(id, mask)| socketcan::CanFilter::new(id, mask))
                    .collect();
                on_sock!(&sock, s => s.set_filters(&filters))?;
            }
        }
        // A deeper receive queue rides out a slow fsync of the state file; the kernel caps
        // the request at net.core.rmem_max without error.
        let _ = on_sock!(&sock, s => s.set_socket_option(libc::SOL_SOCKET, libc::SO_RCVBUF, &RCVBUF_BYTES));
        let timestamps = match on_sock!(&sock, s => s.set_recv_timestamp(true)) {
            Ok(()) => true,
            Err(e) => {
                tracing::warn!("no kernel receive timestamps on {iface} ({e}); stamping on read");
                false
            }
        };
        Ok(Bus {
            sock,
            timestamps,
            filter: filter.clone(),
        })
    }

    /// Next frame and its kernel receive stamp (wall clock), if any. Frames the kernel
    /// queued between bind and setting the filters are skipped here by the same rule.
    pub async fn recv(&self) -> io::Result<(RawFrame, Option<SystemTime>)> {
        loop {
            let (frame, stamp) = match (&self.sock, self.timestamps) {
                (Sock::Fd(s), true) => {
                    let (frame, ts) = s.read_frame_with_timestamps().await?;
                    (raw_from_any(&frame), ts.socket)
                }
                (Sock::Fd(s), false) => (raw_from_any(&s.read_frame().await?), None),
                (Sock::Classic(s), true) => {
                    let (frame, ts) = s.read_frame_with_timestamps().await?;
                    (raw_from_can(frame.as_ref()), ts.socket)
                }
                (Sock::Classic(s), false) => (raw_from_can(s.read_frame().await?.as_ref()), None),
            };
            if self.filter.passes(frame.id) {
                return Ok((frame, stamp));
            }
        }
    }

    /// Send without ever waiting: a frame the kernel does not take at once is an error.
    pub fn send(&self, frame: &RawFrame) -> Result<(), TxError> {
        let f = socketcan::CanFrame::from(can_from_raw(frame));
        match &self.sock {
            Sock::Fd(s) => s.try_write_frame(&f),
            Sock::Classic(s) => s.try_write_frame(f),
        }
        .map_err(|e| classify_tx_error(&e))
    }
}

impl CanPort for Bus {
    async fn recv(&self) -> io::Result<(RawFrame, Option<SystemTime>)> {
        Bus::recv(self).await
    }
    fn send(&self, frame: &RawFrame) -> Result<(), TxError> {
        Bus::send(self, frame)
    }
    fn kernel_timestamps(&self) -> bool {
        self.timestamps
    }
}

/// Exponential backoff for reopening the interface: `initial`, doubling, capped at `max`.
#[derive(Debug, Clone)]
pub struct Backoff {
    initial: Duration,
    max: Duration,
    next: Duration,
}

impl Backoff {
    /// The service's policy: 100 ms, 200 ms, 400 ms, ... capped at 5 s.
    pub fn reopen_policy() -> Self {
        Self::new(Duration::from_millis(100), Duration::from_secs(5))
    }

    pub fn new(initial: Duration, max: Duration) -> Self {
        Self {
            initial,
            max,
            next: initial,
        }
    }

    /// The delay before the next attempt; each call doubles the following one.
    pub fn next_delay(&mut self) -> Duration {
        let d = self.next;
        self.next = (self.next * 2).min(self.max);
        d
    }

    /// After a success: start again from `initial`.
    pub fn reset(&mut self) {
        self.next = self.initial;
    }
}
