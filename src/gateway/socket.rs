//! The SocketCAN side: open with kernel filters and receive stamps, non-blocking send,
//! error classification and the reopen backoff. No engine logic here.
use crate::frames::{
    ID_BEACON_INFO, ID_BEACON_PASSAGE, ID_GYRO_YAW, ID_VEHICLE_SPEED_PULSE, RawFrame,
};
use socketcan::SocketOptions;
use socketcan::tokio::CanSocket;
use std::io;
use std::os::fd::AsRawFd;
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
    let mask = libc::CAN_SFF_MASK | libc::CAN_EFF_FLAG | libc::CAN_RTR_FLAG;
    INPUT_IDS.iter().map(|&id| (id, mask)).collect()
}

/// The kernel filter's rule for a received `can_id` (flags included), in user space.
pub fn passes_input_filter(can_id: u32) -> bool {
    input_filters()
        .iter()
        .any(|&(id, mask)| can_id & mask == id & mask)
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
    RawFrame {
        id: f.can_id,
        len: f.can_dlc.min(8),
        data: f.data,
    }
}

/// The kernel's frame for a RawFrame to send.
pub fn can_from_raw(f: &RawFrame) -> libc::can_frame {
    // SAFETY: can_frame is plain old data; all-zero is a valid value.
    let mut c: libc::can_frame = unsafe { std::mem::zeroed() };
    c.can_id = if f.id > libc::CAN_SFF_MASK && f.id & libc::CAN_EFF_FLAG == 0 {
        f.id | libc::CAN_EFF_FLAG
    } else {
        f.id
    };
    c.can_dlc = f.len.min(8);
    c.data = f.data;
    c
}

/// An open, filtered, non-blocking CAN_RAW socket.
pub struct Bus {
    sock: CanSocket,
    /// Kernel receive stamps are enabled (else the service stamps on read).
    pub timestamps: bool,
    all_ids: bool,
}

/// Requested receive buffer (bytes): about 10,000 queued frames.
const RCVBUF_BYTES: libc::c_int = 1 << 20;

impl Bus {
    /// Open `iface`: bind, check it is up, set the filters (unless `all_ids`) and enable
    /// `SO_TIMESTAMPNS`. An interface that exists but is down is an error (ENETDOWN).
    pub fn open(iface: &str, all_ids: bool) -> io::Result<Bus> {
        let sock = CanSocket::open(iface)?;
        if !interface_is_up(sock.as_raw_fd(), iface)? {
            return Err(io::Error::from_raw_os_error(libc::ENETDOWN));
        }
        if !all_ids {
            let filters: Vec<socketcan::CanFilter> = input_filters()
                .into_iter()
                .map(|(id, mask)| socketcan::CanFilter::new(id, mask))
                .collect();
            sock.set_filters(&filters)?;
        }
        // A deeper receive queue rides out a slow fsync of the state file; the kernel caps
        // the request at net.core.rmem_max without error.
        let _ = sock.set_socket_option(libc::SOL_SOCKET, libc::SO_RCVBUF, &RCVBUF_BYTES);
        let timestamps = match sock.set_recv_timestamp(true) {
            Ok(()) => true,
            Err(e) => {
                tracing::warn!("no kernel receive timestamps on {iface} ({e}); stamping on read");
                false
            }
        };
        Ok(Bus {
            sock,
            timestamps,
            all_ids,
        })
    }

    /// Next frame and its kernel receive stamp (wall clock), if any. Frames the kernel
    /// queued between bind and setting the filters are skipped here by the same rule.
    pub async fn recv(&self) -> io::Result<(RawFrame, Option<SystemTime>)> {
        loop {
            let (frame, stamp) = if self.timestamps {
                let (frame, ts) = self.sock.read_frame_with_timestamps().await?;
                (raw_from_can(frame.as_ref()), ts.socket)
            } else {
                let frame = self.sock.read_frame().await?;
                (raw_from_can(frame.as_ref()), None)
            };
            if self.all_ids || passes_input_filter(frame.id) {
                return Ok((frame, stamp));
            }
        }
    }

    /// Send without ever waiting: a frame the kernel does not take at once is an error.
    pub fn send(&self, frame: &RawFrame) -> Result<(), TxError> {
        let f = socketcan::CanFrame::from(can_from_raw(frame));
        self.sock
            .try_write_frame(f)
            .map_err(|e| classify_tx_error(&e))
    }
}

/// SIOCGIFFLAGS: is `iface` administratively up?
fn interface_is_up(fd: i32, iface: &str) -> io::Result<bool> {
    // SAFETY: ifreq is plain old data; zeroed is valid; the name is NUL-terminated below.
    let mut req: libc::ifreq = unsafe { std::mem::zeroed() };
    let name = iface.as_bytes();
    if name.len() >= req.ifr_name.len() {
        return Err(io::Error::from_raw_os_error(libc::ENAMETOOLONG));
    }
    for (dst, &src) in req.ifr_name.iter_mut().zip(name) {
        *dst = src as libc::c_char;
    }
    // SAFETY: SIOCGIFFLAGS reads ifr_name and writes ifr_flags of our local ifreq.
    let rc = unsafe { libc::ioctl(fd, libc::SIOCGIFFLAGS as _, &mut req) };
    if rc < 0 {
        return Err(io::Error::last_os_error());
    }
    // SAFETY: the kernel filled the flags member of the union.
    let flags = unsafe { req.ifr_ifru.ifru_flags };
    Ok(i32::from(flags) & libc::IFF_UP != 0)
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
