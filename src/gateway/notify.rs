//! systemd `Type=notify` glue (sd-notify). Outside systemd (no `NOTIFY_SOCKET`) every
//! call is a no-op, so the service runs the same from a shell or a test.
use std::time::Duration;

/// READY=1 once the CAN socket is open (systemd then considers the unit started).
pub fn ready(status: &str) {
    send(&[
        sd_notify::NotifyState::Ready,
        sd_notify::NotifyState::Status(status),
    ]);
}

/// STATUS=... shown by `systemctl status`.
pub fn status(status: &str) {
    send(&[sd_notify::NotifyState::Status(status)]);
}

/// WATCHDOG=1: the main loop is alive.
pub fn watchdog() {
    send(&[sd_notify::NotifyState::Watchdog]);
}

/// STOPPING=1 at shutdown.
pub fn stopping() {
    send(&[sd_notify::NotifyState::Stopping]);
}

/// The ping period: half of `WATCHDOG_USEC`, or None when systemd's watchdog is off.
pub fn watchdog_period() -> Option<Duration> {
    let mut usec = 0u64;
    if sd_notify::watchdog_enabled(false, &mut usec) && usec > 0 {
        Some(Duration::from_micros(usec / 2))
    } else {
        None
    }
}

fn send(states: &[sd_notify::NotifyState]) {
    if let Err(e) = sd_notify::notify(false, states) {
        tracing::debug!("sd_notify failed: {e}");
    }
}
