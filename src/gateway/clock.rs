//! The engine clock of the live service: kernel receive stamps mapped onto a clock that
//! never goes back, whatever the wall clock does.
//!
//! The rule:
//! - Engine time is `CLOCK_MONOTONIC` (Rust's `Instant`) in microseconds, shifted once, at
//!   start, by the wall clock (so that at start it reads like a `candump -l` stamp). It is
//!   never re-shifted: a wall-clock step (NTP, RTC, manual `date`) does not move it.
//! - The kernel stamps every received frame with the wall clock (`SO_TIMESTAMPNS`). Right
//!   after reading, the service takes the wall clock again; the difference is the frame's
//!   *age* (time spent in the socket buffer), measured on one clock within microseconds.
//!   The frame's engine time is `engine_now - age`.
//! - If the age is negative or above [`MAX_RX_AGE_US`] the wall clock stepped between the
//!   stamp and the read (or the stamp is missing): the frame gets `engine_now`.
//! - Finally every time handed to the node is clamped to be >= the previous one.
//!
//! So a step costs at most the frames that straddle it a few milliseconds of accuracy and
//! never a backwards or jumping engine time.
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// Receive ages above this are taken as a wall-clock step, not as a late read.
pub const MAX_RX_AGE_US: i64 = 5_000_000;

/// Engine time of a frame read at `engine_now_us` / `wall_now`, stamped `stamp` by the
/// kernel (pure; see the module doc for the rule). Not yet clamped.
pub fn rx_time_us(engine_now_us: i64, wall_now: SystemTime, stamp: Option<SystemTime>) -> i64 {
    let Some(stamp) = stamp else {
        return engine_now_us;
    };
    match wall_now.duration_since(stamp) {
        Ok(age) if age.as_micros() <= MAX_RX_AGE_US as u128 => {
            engine_now_us - age.as_micros() as i64
        }
        _ => engine_now_us,
    }
}

/// Monotonic engine clock (see the module doc).
#[derive(Debug, Clone)]
pub struct EngineClock {
    base: Instant,
    base_us: i64,
    last_us: i64,
}

impl EngineClock {
    /// Start now; engine time = the wall clock at this moment, then monotonic.
    pub fn start() -> Self {
        Self::start_at(Instant::now(), SystemTime::now())
    }

    /// Start at the monotonic instant `now`, reading the wall clock's `wall_now` there.
    pub fn start_at(now: Instant, wall_now: SystemTime) -> Self {
        let wall_us = wall_now
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_micros() as i64);
        Self::with_base(now, wall_us)
    }

    /// A clock that reads `base_us` at `base`.
    pub fn with_base(base: Instant, base_us: i64) -> Self {
        Self {
            base,
            base_us,
            last_us: i64::MIN,
        }
    }

    /// Engine time of the monotonic instant `at` (unclamped).
    pub fn us_at(&self, at: Instant) -> i64 {
        match at.checked_duration_since(self.base) {
            Some(d) => self.base_us + d.as_micros() as i64,
            None => self.base_us - self.base.duration_since(at).as_micros() as i64,
        }
    }

    /// The monotonic instant at which the engine clock reads `t_us` (for timers).
    pub fn instant_at(&self, t_us: i64) -> Instant {
        let d = t_us - self.base_us;
        if d >= 0 {
            self.base + Duration::from_micros(d as u64)
        } else {
            self.base
                .checked_sub(Duration::from_micros(d.unsigned_abs()))
                .unwrap_or(self.base)
        }
    }

    /// Clamp `t_us` to be >= every time returned before, and remember it.
    pub fn advance(&mut self, t_us: i64) -> i64 {
        self.last_us = self.last_us.max(t_us);
        self.last_us
    }

    /// Engine time for a timer event now (clamped).
    pub fn tick(&mut self) -> i64 {
        let now = self.us_at(Instant::now());
        self.advance(now)
    }

    /// Engine time for a frame just read with kernel stamp `stamp` (clamped).
    pub fn frame(&mut self, stamp: Option<SystemTime>) -> i64 {
        self.frame_at(Instant::now(), SystemTime::now(), stamp)
    }

    /// [`EngineClock::frame`] with the two clocks' readings given (the live loop reads
    /// them from its own clocks, which tests run in virtual time).
    pub fn frame_at(
        &mut self,
        now: Instant,
        wall_now: SystemTime,
        stamp: Option<SystemTime>,
    ) -> i64 {
        let t = rx_time_us(self.us_at(now), wall_now, stamp);
        self.advance(t)
    }
}

/// When the live timer wakes for the node's next outputs (pure): `(due, wake)` in engine
/// microseconds, `wake = due + delay_us`. A due time at or before the last poll (a node
/// that did not advance its schedule) is moved 1 ms past that poll, so the loop never spins.
pub fn output_wake(
    next_deadline: Option<i64>,
    last_poll_us: Option<i64>,
    delay_us: i64,
) -> Option<(i64, i64)> {
    let due = next_deadline?;
    let due = match last_poll_us {
        Some(last) if due <= last => last + 1_000,
        _ => due,
    };
    Some((due, due + delay_us.max(0)))
}
