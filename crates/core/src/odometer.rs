//! Free-running odometer counters (the contract's 16-bit PulseCount, a car's wheel-pulse or
//! encoder counters): raw values in, count increments out.
//!
//! A counter of `bits` bits wraps at `2^bits`; the increment between two frames is the
//! difference modulo `2^bits`, so a counter may wrap any number of times over a drive but
//! must not advance by half its range between two frames (no car does: the jump guard below
//! is far tighter). An increment that would mean a speed beyond `max_counts_per_s` is a
//! sensor reset or a corrupt frame, not distance: it is dropped and counted, and counting
//! starts again from the new value.

/// Unwraps one counter into increments.
#[derive(Debug, Clone, PartialEq)]
pub struct CounterTracker {
    modulus: u64,
    /// (time, raw value) of the last frame the increment was taken at.
    last: Option<(i64, u64)>,
    /// Increments dropped as implausible (sensor reset, corrupt value).
    pub jumps: u64,
    /// Frames stamped before the previous one (their count carries into the next increment).
    pub backwards: u64,
}

/// Slack of the jump guard (counts): a frame may arrive a little early or carry a few
/// counts of jitter without being taken for a reset.
const JUMP_SLACK_COUNTS: f64 = 5.0;

impl CounterTracker {
    /// A counter of `bits` bits (1..=64).
    pub fn new(bits: u32) -> Self {
        let bits = bits.clamp(1, 64);
        Self {
            modulus: if bits == 64 { 0 } else { 1u64 << bits },
            last: None,
            jumps: 0,
            backwards: 0,
        }
    }

    /// The counts advanced since the previous frame at `t_us`, or `None` for the first
    /// value, a frame stamped before the previous one (its count carries into the next
    /// increment) or an implausible jump (counted; counting restarts from `raw`).
    pub fn advance(&mut self, t_us: i64, raw: u64, max_counts_per_s: f64) -> Option<u64> {
        let raw = if self.modulus == 0 {
            raw
        } else {
            raw % self.modulus
        };
        let Some((t0, r0)) = self.last else {
            self.last = Some((t_us, raw));
            return None;
        };
        if t_us < t0 {
            self.backwards += 1;
            return None;
        }
        self.last = Some((t_us, raw));
        let delta = if self.modulus == 0 {
            raw.wrapping_sub(r0)
        } else {
            raw.wrapping_sub(r0) % self.modulus
        };
        let dt = (t_us - t0) as f64 * 1e-6;
        if delta as f64 > dt * max_counts_per_s + JUMP_SLACK_COUNTS {
            self.jumps += 1;
            return None;
        }
        Some(delta)
    }

    /// The raw value of the last frame taken, if any.
    pub fn last_raw(&self) -> Option<u64> {
        self.last.map(|l| l.1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_16_bit_counter_wraps_through_zero() {
        let mut c = CounterTracker::new(16);
        assert_eq!(c.advance(0, 65_530, 1e4), None);
        assert_eq!(c.advance(20_000, 4, 1e4), Some(10));
    }

    #[test]
    fn an_8_bit_counter_wraps_at_256() {
        let mut c = CounterTracker::new(8);
        c.advance(0, 250, 1e4);
        assert_eq!(c.advance(24_000, 2, 1e4), Some(8));
        // values beyond the width are reduced first
        assert_eq!(c.advance(48_000, 256 + 6, 1e4), Some(4));
    }

    #[test]
    fn a_jump_beyond_the_guard_is_dropped_counted_and_restarts_counting() {
        let mut c = CounterTracker::new(16);
        c.advance(0, 100, 500.0);
        // 20 ms at 500 counts/s allows 10 + 5 slack counts
        assert_eq!(c.advance(20_000, 30_000, 500.0), None);
        assert_eq!(c.jumps, 1);
        assert_eq!(c.advance(40_000, 30_004, 500.0), Some(4));
    }

    #[test]
    fn a_frame_stamped_backwards_carries_its_count_into_the_next_increment() {
        let mut c = CounterTracker::new(16);
        c.advance(1_000_000, 10, 1e4);
        assert_eq!(c.advance(990_000, 12, 1e4), None);
        assert_eq!(c.backwards, 1);
        assert_eq!(c.advance(1_020_000, 14, 1e4), Some(4));
    }
}
