//! Free-running distance counters (speed-pulse counts, wheel encoders) -> count increments.
//!
//! A counter of `bits` bits wraps at `2^bits`; a frame carries its current value. The
//! tracker turns successive values into increments, and decides what a value that does
//! not fit means, using the one thing known about every car: it does not move faster than
//! [`MAX_SPEED_MPS`] nor change speed faster than [`MAX_ACCEL_MPS2`].
//!
//! For each value, the candidates are "the counter advanced by `fwd + k * 2^bits`" (k >= 0
//! wraps since the previous value) and "this value is `back` behind the previous one" (a
//! late or repeated frame). A forward candidate is possible if it is within what the car
//! can travel in the time since the previous value (plus [`TIME_SLACK_S`] for receive-time
//! jitter: batched frames can share a stamp); a backward one if it is within the slack.
//! - One possible forward candidate: that is the increment (this covers lost frames too,
//!   as long as the counter cannot have wrapped in the gap).
//! - Several (a gap long enough for the counter to wrap): the recent count rate predicts
//!   the increment and picks the number of wraps, if the prediction cannot be off by half
//!   a wrap (an acceleration of [`MAX_ACCEL_MPS2`] over the gap); otherwise the gap is
//!   unresolvable and the tracker restarts from the new value (no distance, counted).
//! - Several, and no count rate yet (the first values of a drive that starts rolling, or
//!   the first after a restart): the fewest wraps, if one more would need the car above
//!   [`MAX_SPEED_MPS`] over the stamped interval itself. The slack is left out here: a
//!   fine counter (an 8-bit wheel encoder of 2 cm a count wraps every 5 m) can wrap within
//!   a frame interval plus the slack at a speed no car drives, and without this it could
//!   only start counting at a standstill. Stamps are late by their jitter, never early
//!   by more than it, so the speed this needs over the true interval is off by only the
//!   jitter's share of the interval; an interval of a batch (frames stamped microseconds
//!   apart) says nothing, and is not used.
//!   Otherwise the value is unresolved: a restart, counted apart from jumps.
//! - A backward candidate that is nearer the prediction than any forward one: the frame
//!   is stale; it is ignored and the previous value kept.
//! - Nothing possible: a jump (a reset counter, a corrupted frame): the tracker restarts
//!   from the new value, without distance, and counts it.
//!
//! Counters count up, in either direction of travel: the direction comes from a separate
//! reverse signal. The contract's 16-bit `PulseCount` and a car's 8-bit wheel encoder go
//! through the same tracker.

/// No car moves faster (m/s): a larger count increment in the time is not distance.
pub const MAX_SPEED_MPS: f64 = 100.0;
/// No car changes speed faster (m/s^2): bounds how far a count-rate prediction can be off.
pub const MAX_ACCEL_MPS2: f64 = 10.0;
/// Receive stamps are jittery (a device reading frames in batches stamps several at once):
/// this much time is added to every interval before the speed bound applies (s).
pub const TIME_SLACK_S: f64 = 0.05;
/// A stamped interval shorter than this (s) is a batch's (a device stamping several frames
/// at once), not the frames' own: it cannot tell the wraps of a counter without a rate.
const MIN_BOOTSTRAP_INTERVAL_S: f64 = 0.001;
/// Time constant of the count-rate estimate (s).
const RATE_TAU_S: f64 = 0.5;

/// What one counter value meant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Step {
    /// The first value (or the first after a restart): the reference, no distance.
    Start,
    /// The counter advanced by this many counts since the previous value (0: standing).
    Advance(u64),
    /// A value behind the previous one (a late or repeated frame): ignored.
    Stale,
    /// A change no car can make in the time since the previous value, or a gap too long
    /// to tell how often the counter wrapped: restarted from this value, no distance.
    Jump,
}

/// What the tracker saw, by outcome.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct CounterStats {
    pub values: u64,
    pub starts: u64,
    /// Increments that crossed at least one whole wrap the frames in between would have
    /// shown (a gap resolved by the count rate).
    pub wraps_resolved: u64,
    pub stale: u64,
    /// Changes no car can make (a reset counter, a corrupted frame): restarts.
    pub jumps: u64,
    /// Gaps the counter may have wrapped in, with no count rate that could tell how often
    /// (a gap too long, or a counter that can wrap between two frames before its rate is
    /// known): restarts.
    pub unresolved: u64,
}

/// Unwraps one free-running counter. See the module documentation.
#[derive(Debug, Clone)]
pub struct CounterTracker {
    modulus: u64,
    /// Most counts per second a car can make (from [`MAX_SPEED_MPS`]).
    max_rate: f64,
    /// Largest change of the count rate per second (from [`MAX_ACCEL_MPS2`]).
    max_rate_change: f64,
    last: Option<(u64, i64)>,
    /// Exponentially weighted counts and seconds: their ratio is the recent count rate.
    rate_counts: f64,
    rate_time: f64,
    stats: CounterStats,
}

impl CounterTracker {
    /// A counter of `bits` bits (1..=32; wider ones are treated as 32 bits' worth of
    /// wrap, which no drive reaches) of `metres_per_count` metres per count.
    pub fn new(bits: u8, metres_per_count: f64) -> Self {
        let bits = bits.clamp(1, 32);
        let mpc = if metres_per_count.is_finite() && metres_per_count > 0.0 {
            metres_per_count
        } else {
            1.0
        };
        Self {
            modulus: 1u64 << bits,
            max_rate: MAX_SPEED_MPS / mpc,
            max_rate_change: MAX_ACCEL_MPS2 / mpc,
            last: None,
            rate_counts: 0.0,
            rate_time: 0.0,
            stats: CounterStats::default(),
        }
    }

    pub fn modulus(&self) -> u64 {
        self.modulus
    }

    /// The last value taken (not a stale one).
    pub fn last_value(&self) -> Option<u64> {
        self.last.map(|(v, _)| v)
    }

    pub fn stats(&self) -> &CounterStats {
        &self.stats
    }

    /// Forget the previous value: the next one is a [`Step::Start`].
    pub fn reset(&mut self) {
        self.last = None;
        self.rate_counts = 0.0;
        self.rate_time = 0.0;
    }

    /// The recent count rate (counts/s), if one is known.
    fn rate(&self) -> Option<f64> {
        (self.rate_time > 0.05).then(|| self.rate_counts / self.rate_time)
    }

    fn restart(&mut self, value: u64, t_us: i64) {
        self.last = Some((value, t_us));
        self.rate_counts = 0.0;
        self.rate_time = 0.0;
    }

    /// Takes the counter's value `raw` (only its low `bits` bits count) received at `t_us`.
    pub fn update(&mut self, raw: u64, t_us: i64) -> Step {
        let value = raw & (self.modulus - 1);
        self.stats.values += 1;
        let Some((prev, prev_t)) = self.last else {
            self.restart(value, t_us);
            self.stats.starts += 1;
            return Step::Start;
        };
        // a stamp before the previous one is taken as simultaneous
        let dt = (t_us.saturating_sub(prev_t)).max(0) as f64 * 1e-6;
        let m = self.modulus;
        let fwd = value.wrapping_sub(prev) & (m - 1);
        let back = (m - fwd) & (m - 1);
        if fwd == 0 {
            self.advance(0, value, t_us, dt);
            return Step::Advance(0);
        }
        let max_fwd = self.max_rate * (dt + TIME_SLACK_S);
        let max_back = self.max_rate * TIME_SLACK_S;
        let back_ok = (back as f64) <= max_back;
        // how many wraps are physically possible on top of `fwd`
        let max_wraps = if (fwd as f64) <= max_fwd {
            ((max_fwd - fwd as f64) / m as f64).floor() as u64
        } else {
            // no forward reading is possible
            if back_ok {
                self.stats.stale += 1;
                return Step::Stale;
            }
            self.restart(value, t_us);
            self.stats.jumps += 1;
            return Step::Jump;
        };
        let predicted = self.rate().map(|r| r * dt);
        let wraps = if max_wraps == 0 {
            0
        } else {
            // the counter may have wrapped in the gap: the count rate must tell how often
            match predicted {
                Some(p)
                    if 0.5 * self.max_rate_change * (dt + TIME_SLACK_S).powi(2)
                        < m as f64 / 2.0 =>
                {
                    ((p - fwd as f64) / m as f64)
                        .round()
                        .clamp(0.0, max_wraps as f64) as u64
                }
                // no rate yet: one more wrap than none would need more than the top speed
                // (over an interval that is not a batch's: those say nothing of the true one)
                None if dt >= MIN_BOOTSTRAP_INTERVAL_S
                    && ((fwd + m) as f64) > self.max_rate * dt =>
                {
                    0
                }
                _ => {
                    self.restart(value, t_us);
                    self.stats.unresolved += 1;
                    return Step::Jump;
                }
            }
        };
        let counts = fwd + wraps * m;
        if back_ok {
            // a late frame reads as (almost) a whole wrap forward: the nearer reading wins
            let p = predicted.unwrap_or(0.0);
            if (-(back as f64) - p).abs() < (counts as f64 - p).abs() {
                self.stats.stale += 1;
                return Step::Stale;
            }
        }
        if wraps > 0 {
            self.stats.wraps_resolved += 1;
        }
        self.advance(counts, value, t_us, dt);
        Step::Advance(counts)
    }

    fn advance(&mut self, counts: u64, value: u64, t_us: i64, dt: f64) {
        let decay = (-dt / RATE_TAU_S).exp();
        self.rate_counts = self.rate_counts * decay + counts as f64;
        self.rate_time = self.rate_time * decay + dt;
        self.last = Some((value, t_us));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: i64 = 1000;

    /// An 8-bit encoder of 0.0484 m/count (the RAV4's), in steps of 4.
    fn encoder() -> CounterTracker {
        CounterTracker::new(8, 0.0484)
    }

    /// Feeds `n` frames every `period` ms advancing `step` counts each; returns the sum.
    fn drive(c: &mut CounterTracker, start: u64, t0: i64, n: u64, period: i64, step: u64) -> u64 {
        let mut total = 0;
        for i in 0..n {
            if let Step::Advance(k) = c.update(start + i * step, t0 + i as i64 * period * MS) {
                total += k;
            }
        }
        total
    }

    #[test]
    fn the_first_value_is_a_reference_and_wraps_unwrap() {
        let mut c = encoder();
        assert_eq!(c.update(250, 0), Step::Start);
        assert_eq!(c.update(254, 24 * MS), Step::Advance(4));
        assert_eq!(c.update(2, 48 * MS), Step::Advance(4));
        assert_eq!(c.update(2, 72 * MS), Step::Advance(0));
        // 100 frames of 8 counts: 800 counts, three wraps and more
        assert_eq!(drive(&mut c, 2, 96 * MS, 101, 24, 8), 800);
        assert_eq!(c.stats().jumps, 0);
    }

    #[test]
    fn lost_frames_within_a_wrap_keep_their_distance() {
        let mut c = encoder();
        drive(&mut c, 0, 0, 50, 24, 8);
        // five frames lost: 6 x 8 = 48 counts in 144 ms
        let last = c.last_value().unwrap();
        assert_eq!(
            c.update(last + 48, 49 * 24 * MS + 144 * MS),
            Step::Advance(48)
        );
    }

    #[test]
    fn a_gap_over_a_wrap_is_resolved_by_the_count_rate() {
        let mut c = encoder();
        // 20 m/s = 413 counts/s
        drive(&mut c, 0, 0, 60, 24, 10);
        let last = c.last_value().unwrap();
        let t_last = 59 * 24 * MS;
        // 0.6 s without frames: 250 counts... plus one wrap would be 506 at 843 c/s: the
        // rate (417 c/s) says 250
        assert_eq!(
            c.update((last + 250) % 256, t_last + 600 * MS),
            Step::Advance(250)
        );
        let last = c.last_value().unwrap();
        // 1.0 s: 417 counts = one wrap + 161
        assert_eq!(
            c.update((last + 417) % 256, t_last + 1600 * MS),
            Step::Advance(417)
        );
        assert_eq!(c.stats().wraps_resolved, 1);
    }

    #[test]
    fn a_gap_too_long_to_resolve_restarts_without_distance() {
        let mut c = encoder();
        drive(&mut c, 0, 0, 60, 24, 10);
        let last = c.last_value().unwrap();
        // 3 s: an acceleration of 10 m/s^2 could change the count by more than half a wrap
        assert_eq!(c.update(last + 7, 59 * 24 * MS + 3000 * MS), Step::Jump);
        assert_eq!(
            c.update(last + 17, 59 * 24 * MS + 3024 * MS),
            Step::Advance(10)
        );
        assert_eq!((c.stats().unresolved, c.stats().jumps), (1, 0));
    }

    #[test]
    fn a_fine_encoder_starts_counting_while_the_car_rolls() {
        // 8 bits of 2 cm: a wrap every 5.12 m, which 100 m/s covers in 20 ms plus the
        // stamps' slack; the drive starts at 30 m/s (30 counts a frame)
        let mut c = CounterTracker::new(8, 0.02);
        assert_eq!(c.update(100, 0), Step::Start);
        // one more wrap would be 286 counts (5.7 m) in 20 ms: 286 m/s
        assert_eq!(c.update(130, 20 * MS), Step::Advance(30));
        assert_eq!(drive(&mut c, 160, 40 * MS, 200, 20, 30), 200 * 30);
        assert_eq!((c.stats().jumps, c.stats().unresolved), (0, 0));
        // after a gap that cannot be told (3 s) it starts again at the next frame
        let last = c.last_value().unwrap();
        let t = 219 * 20 * MS + 3000 * MS;
        assert_eq!(c.update(last + 5, t), Step::Jump);
        assert_eq!(c.update(last + 35, t + 20 * MS), Step::Advance(30));
        assert_eq!(c.stats().unresolved, 1);
    }

    #[test]
    fn two_frames_stamped_in_one_batch_cannot_start_a_fine_counter() {
        // 4.9 mm a count, 293 counts between two frames a batch stamped 10 us apart: the
        // stamps cannot tell one wrap from none
        let mut c = CounterTracker::new(8, 0.0049);
        c.update(0, 0);
        assert_eq!(c.update(293 % 256, 10), Step::Jump);
        assert_eq!(c.stats().unresolved, 1);
    }

    #[test]
    fn a_counter_that_can_wrap_between_frames_waits_for_a_standstill() {
        // 8 bits of 4.9 mm wrap every 1.25 m: 52 m/s does it between two frames 24 ms apart
        let mut c = CounterTracker::new(8, 0.0049);
        c.update(0, 0);
        // 20 m/s: 98 counts a frame, or 354, or 610: nothing tells them apart
        for k in 1..10u64 {
            assert_eq!(c.update((k * 98) % 256, k as i64 * 24 * MS), Step::Jump);
        }
        assert_eq!(c.stats().unresolved, 9);
        // standing still gives the count rate (zero), and from there it counts
        let t0 = 10 * 24 * MS;
        for k in 0..5 {
            c.update(200, t0 + k * 24 * MS);
        }
        let mut total = 0;
        let mut value = 200u64;
        for k in 0..200u64 {
            // 2 m/s^2 from rest: the increments grow by 2 counts a frame
            let step = 2 * (k + 1) / 2 + k % 2;
            value += step;
            total += step;
            let got = c.update(value % 256, t0 + (5 + k as i64) * 24 * MS);
            assert_eq!(got, Step::Advance(step), "frame {k}");
        }
        assert!(total > 10 * 256, "{total} counts: many wraps");
        // the only other unresolved value: the first at rest, after the last moving one
        assert_eq!(c.stats().unresolved, 10);
    }

    #[test]
    fn a_16_bit_counter_never_needs_the_rate() {
        let mut c = CounterTracker::new(16, 70.0 / 178.0);
        assert_eq!(c.update(65530, 0), Step::Start);
        assert_eq!(c.update(3, 20 * MS), Step::Advance(9));
        // 10 s without frames at 20 m/s: 508 counts, one reading only
        assert_eq!(c.update(511, 10_020 * MS), Step::Advance(508));
    }

    #[test]
    fn an_impossible_jump_restarts_and_a_late_frame_is_ignored() {
        let mut c = CounterTracker::new(16, 0.4);
        c.update(1000, 0);
        c.update(1003, 20 * MS);
        // 40,000 counts in 20 ms
        assert_eq!(c.update(41_003, 40 * MS), Step::Jump);
        assert_eq!(c.update(41_005, 60 * MS), Step::Advance(2));
        // a late frame: 41,004 after 41,005
        assert_eq!(c.update(41_004, 61 * MS), Step::Stale);
        assert_eq!(c.last_value(), Some(41_005));
        assert_eq!(c.update(41_007, 80 * MS), Step::Advance(2));
        assert_eq!((c.stats().jumps, c.stats().stale), (1, 1));
    }

    #[test]
    fn batched_stamps_do_not_look_like_impossible_speed() {
        // a device that reads frames in batches stamps them within microseconds
        let mut c = encoder();
        c.update(0, 0);
        assert_eq!(c.update(12, 10), Step::Advance(12));
        assert_eq!(c.update(24, 20), Step::Advance(12));
        // and a stamp before the previous one is taken as the same instant
        assert_eq!(c.update(36, 5), Step::Advance(12));
    }

    #[test]
    fn a_late_encoder_frame_is_stale_not_a_wrap() {
        let mut c = encoder();
        drive(&mut c, 0, 0, 40, 24, 8);
        let last = c.last_value().unwrap();
        // the frame before the last one arrives again: 8 counts behind
        assert_eq!(c.update((last + 256 - 8) % 256, 40 * 24 * MS), Step::Stale);
        assert_eq!(c.update((last + 8) % 256, 41 * 24 * MS), Step::Advance(8));
    }

    #[test]
    fn a_frame_stamped_backwards_keeps_the_distance_and_values_are_reduced_to_the_width() {
        let mut c = CounterTracker::new(16, 0.4);
        c.update(10, 1_000_000);
        // stamped 10 ms before the previous frame: taken as simultaneous
        assert_eq!(c.update(12, 990_000), Step::Advance(2));
        assert_eq!(c.update(14, 1_020_000), Step::Advance(2));
        let mut c = encoder();
        c.update(250, 0);
        assert_eq!(c.update(256 + 6, 24 * MS), Step::Advance(12));
    }

    proptest::proptest! {
        /// A counter that no car takes half round between two frames (else a late frame
        /// reads as well as a new one) gives every count of a drive, from the first frame
        /// on, whatever speed the drive starts at: also one that the car can wrap within a
        /// frame interval plus the stamps' slack.
        #[test]
        fn a_drive_rolling_from_its_first_frame_gives_every_count(
            bits in 8u8..=16,
            // where between the two bounds below the wrap lies
            within in 0.0f64..1.0,
            period_ms in 10i64..=40,
            start_mps in 0.0f64..60.0,
            accels in proptest::collection::vec(-4.0f64..4.0, 1..20),
            jitter_us in proptest::collection::vec(0i64..1000, 50),
            first in 0u64..65536,
        ) {
            let period_s = period_ms as f64 * 1e-3;
            // at least twice what 100 m/s covers between two frames (with the jitter), and
            // within what it covers in a frame interval plus the stamps' slack, where the
            // count rate was needed from the first frame
            let (lo, hi) = (
                2.0 * MAX_SPEED_MPS * (period_s + 0.001),
                MAX_SPEED_MPS * (period_s + TIME_SLACK_S),
            );
            let wrap_m = lo + within * (hi - lo);
            let metres_per_count = wrap_m / (1u64 << bits) as f64;
            let mut c = CounterTracker::new(bits, metres_per_count);
            let (mut v, mut metres, mut taken) = (start_mps, 0.0f64, 0u64);
            let counts_at = |m: f64| first + (m / metres_per_count).floor() as u64;
            c.update(counts_at(0.0), 0);
            for k in 1..1000i64 {
                // a new acceleration every second, within what a car can
                v = (v + accels[(k as usize * period_ms as usize / 1000) % accels.len()] * period_s)
                    .clamp(0.0, 60.0);
                metres += v * period_s;
                let t_us = k * period_ms * 1000 + jitter_us[k as usize % jitter_us.len()];
                if let Step::Advance(n) = c.update(counts_at(metres), t_us) {
                    taken += n;
                }
            }
            proptest::prop_assert_eq!(taken, counts_at(metres) - first);
            proptest::prop_assert_eq!((c.stats().jumps, c.stats().unresolved), (0, 0));
        }
    }

    #[test]
    fn reset_forgets_the_reference() {
        let mut c = encoder();
        c.update(5, 0);
        c.reset();
        assert_eq!(c.update(200, 24 * MS), Step::Start);
    }
}
