//! The live engine clock: kernel receive stamps mapped onto a clock that never goes back,
//! whatever the wall clock does (rule in `src/gateway/clock.rs`).
use beacon_dr::gateway::clock::{EngineClock, MAX_RX_AGE_US, output_wake, rx_time_us};
use std::time::{Duration, Instant, SystemTime};

const ENGINE_NOW: i64 = 1_000_000_000;

fn wall() -> SystemTime {
    SystemTime::UNIX_EPOCH + Duration::from_secs(1_765_000_000)
}

#[test]
fn a_frame_is_dated_by_its_age_in_the_socket_buffer() {
    let stamp = wall() - Duration::from_micros(3_250);
    assert_eq!(
        rx_time_us(ENGINE_NOW, wall(), Some(stamp)),
        ENGINE_NOW - 3_250
    );
    assert_eq!(rx_time_us(ENGINE_NOW, wall(), Some(wall())), ENGINE_NOW);
}

#[test]
fn without_a_kernel_stamp_the_frame_is_dated_now() {
    assert_eq!(rx_time_us(ENGINE_NOW, wall(), None), ENGINE_NOW);
}

#[test]
fn a_wall_clock_step_between_stamp_and_read_dates_the_frame_now() {
    // Clock stepped back 1 h after the kernel stamped: the stamp lies in the "future".
    let stamped_before_step_back = wall() + Duration::from_secs(3600);
    assert_eq!(
        rx_time_us(ENGINE_NOW, wall(), Some(stamped_before_step_back)),
        ENGINE_NOW
    );
    // Clock stepped forward 1 h: the frame looks an hour old.
    let stamped_before_step_forward = wall() - Duration::from_secs(3600);
    assert_eq!(
        rx_time_us(ENGINE_NOW, wall(), Some(stamped_before_step_forward)),
        ENGINE_NOW
    );
}

#[test]
fn ages_up_to_the_limit_are_trusted_beyond_it_not() {
    let at_limit = wall() - Duration::from_micros(MAX_RX_AGE_US as u64);
    assert_eq!(
        rx_time_us(ENGINE_NOW, wall(), Some(at_limit)),
        ENGINE_NOW - MAX_RX_AGE_US
    );
    let beyond = at_limit - Duration::from_micros(1);
    assert_eq!(rx_time_us(ENGINE_NOW, wall(), Some(beyond)), ENGINE_NOW);
}

#[test]
fn engine_time_handed_out_never_goes_back() {
    let mut clock = EngineClock::with_base(Instant::now(), 5_000_000);
    assert_eq!(clock.advance(7_000_000), 7_000_000);
    assert_eq!(
        clock.advance(6_999_000),
        7_000_000,
        "an older frame gets the last time"
    );
    assert_eq!(clock.advance(7_000_010), 7_000_010);
    // Real reads: a frame stamped far in the past (older than the limit) and one without
    // stamp are dated now, and each time is >= the previous one.
    let mut last = clock.tick();
    for stamp in [
        Some(SystemTime::now() - Duration::from_secs(7200)),
        None,
        Some(SystemTime::now() + Duration::from_secs(7200)),
        Some(SystemTime::now()),
    ] {
        let t = clock.frame(stamp);
        assert!(t >= last, "{t} < {last}");
        last = t;
    }
}

#[test]
fn the_engine_clock_is_the_monotonic_clock_shifted_once() {
    let base = Instant::now();
    let clock = EngineClock::with_base(base, 1_000_000);
    assert_eq!(clock.us_at(base), 1_000_000);
    assert_eq!(clock.us_at(base + Duration::from_millis(250)), 1_250_000);
    assert_eq!(
        clock.instant_at(1_250_000),
        base + Duration::from_millis(250)
    );
    assert_eq!(clock.us_at(clock.instant_at(987_654_321)), 987_654_321);
    // Timers: a deadline before the base maps to an instant not after the base.
    assert!(clock.instant_at(0) <= base);
}

#[test]
fn a_started_clock_reads_like_a_candump_stamp() {
    let wall_us = SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .unwrap()
        .as_micros() as i64;
    let mut clock = EngineClock::start();
    let t = clock.tick();
    assert!(
        (t - wall_us).abs() < 1_000_000,
        "engine {t} vs wall {wall_us}"
    );
}

#[test]
fn outputs_are_polled_at_their_due_time_after_waiting_the_delay() {
    // Due at 1.0 s, 20 ms delay: wake at 1.020 s, poll as of 1.0 s.
    assert_eq!(
        output_wake(Some(1_000_000), Some(950_000), 20_000),
        Some((1_000_000, 1_020_000))
    );
    assert_eq!(
        output_wake(Some(1_000_000), None, 0),
        Some((1_000_000, 1_000_000))
    );
    // Nothing scheduled yet (no frame seen): no wake-up.
    assert_eq!(output_wake(None, Some(5), 20_000), None);
    // A schedule that did not advance past the last poll cannot make the loop spin.
    assert_eq!(
        output_wake(Some(900_000), Some(1_000_000), 20_000),
        Some((1_001_000, 1_021_000))
    );
    assert_eq!(
        output_wake(Some(1_000_000), Some(1_000_000), 0),
        Some((1_001_000, 1_001_000))
    );
}
