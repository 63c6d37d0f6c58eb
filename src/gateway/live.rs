//! The live service loop: moves frames between the socket and the [`Node`], and time into
//! it. Nothing here decodes or schedules; the node does all of that, exactly as in replay.
//!
//! One task, one `select!` loop, in priority order: signals, a received frame, the node's
//! next output deadline (polled as of the due time, `[gateway] output_delay_ms` after it),
//! reopening the interface, the periodic save, the rejected-frame warning, the watchdog
//! ping. Every send is non-blocking: a frame the kernel does not take at once is dropped
//! and counted, so reading never waits for writing. The watchdog is pinged from this same loop, so a stuck loop
//! stops the pings and systemd restarts the service.
//!
//! Interface faults (down, deleted, re-created): any receive error other than "try again"
//! drops the socket; the loop retries opening every 100 ms .. 5 s (doubling) and keeps
//! the node, hence the estimate. While there is no socket the node keeps running on its
//! timer; its outputs are dropped and counted (`tx_dropped`).
use super::clock::{EngineClock, output_wake};
use super::diag::{self, IoCounters, RejectCounts, ResourceUsage};
use super::notify;
use super::persist::{Loaded, StateStore};
use super::socket::{self, Backoff, Bus, TxError};
use crate::config::Config;
use crate::frames::{ID_BEACON_PASSAGE, ID_DR_POSITION, RawFrame};
use crate::node::{Node, PersistedState};
use std::io;
use std::time::{Duration, SystemTime};
use tokio::signal::unix::{SignalKind, signal};
use tokio::time::{Instant, MissedTickBehavior};

/// Run the service on `iface` until SIGTERM/SIGINT; then save the state and return.
pub async fn serve(iface: &str, config: Config, gw: super::GatewayConfig) -> anyhow::Result<()> {
    // Handlers first: a SIGTERM during the restore must still be a clean shutdown.
    let mut sigterm = signal(SignalKind::terminate())?;
    let mut sigint = signal(SignalKind::interrupt())?;
    let store = StateStore::new(&gw.state_dir);
    let mut svc = Service::new(iface, Node::new(&config), gw.output_delay_ms);
    restore(&store, &mut svc.node);
    log_startup(iface, &gw.state_dir, &svc.node.persisted_state());

    let mut bus: Option<Bus> = None;
    let mut backoff = Backoff::reopen_policy();
    let mut reopen_at = Instant::now();
    let mut opened_once = false;
    let mut waiting_logged = false;
    let mut persist_tick = ticker(gw.persist_interval_s);
    let mut reject_tick = ticker(gw.reject_log_interval_s);
    let mut reject_prev = svc.reject_counts();
    let watchdog = notify::watchdog_period();
    let mut watchdog_tick = tokio::time::interval(watchdog.unwrap_or(Duration::from_secs(3600)));
    watchdog_tick.set_missed_tick_behavior(MissedTickBehavior::Delay);

    loop {
        let deadline = svc.deadline();
        tokio::select! {
            biased;
            _ = sigterm.recv() => { tracing::info!("SIGTERM: saving state and exiting"); break; }
            _ = sigint.recv() => { tracing::info!("SIGINT: saving state and exiting"); break; }
            r = recv(bus.as_ref()) => match r {
                Ok((frame, stamp)) => {
                    backoff.reset();
                    if svc.on_frame(&frame, stamp, bus.as_ref()) {
                        interface_lost(iface, "transmit: interface gone", &mut bus, &mut backoff, &mut reopen_at);
                    }
                }
                Err(e) if !socket::rx_error_needs_reopen(&e) => {}
                Err(e) => interface_lost(iface, &e.to_string(), &mut bus, &mut backoff, &mut reopen_at),
            },
            _ = sleep_until(deadline.map(|(_, wake)| wake)) => {
                let due = deadline.map_or(0, |(due, _)| due);
                if svc.on_timer(due, bus.as_ref()) {
                    interface_lost(iface, "transmit: interface gone", &mut bus, &mut backoff, &mut reopen_at);
                }
            }
            _ = tokio::time::sleep_until(reopen_at), if bus.is_none() => {
                match Bus::open(iface, gw.receive_all_ids) {
                    Ok(b) => {
                        if opened_once {
                            tracing::info!("interface {iface} back");
                        } else {
                            tracing::info!(
                                "listening on {iface} (kernel receive timestamps: {}, kernel filter: {})",
                                b.timestamps, !gw.receive_all_ids
                            );
                            notify::ready(&format!("listening on {iface}"));
                            opened_once = true;
                        }
                        notify::status(&format!("listening on {iface}"));
                        svc.bus_down = false;
                        bus = Some(b);
                    }
                    Err(e) => {
                        let delay = backoff.next_delay();
                        if !opened_once && !waiting_logged {
                            tracing::warn!("interface {iface} not available ({e}), retrying");
                            waiting_logged = true;
                        }
                        tracing::debug!("opening {iface} failed ({e}); next try in {delay:?}");
                        reopen_at = Instant::now() + delay;
                    }
                }
            }
            _ = tick(&mut persist_tick) => svc.save(&store),
            _ = tick(&mut reject_tick) => {
                let now = svc.reject_counts();
                if let Some(line) = diag::reject_summary(&reject_prev, &now, gw.reject_log_interval_s) {
                    match svc.last_tx_error.take() {
                        Some(e) => tracing::warn!("{line} (last transmit error: {e:?})"),
                        None => tracing::warn!("{line}"),
                    }
                }
                reject_prev = now;
            }
            _ = watchdog_tick.tick(), if watchdog.is_some() => notify::watchdog(),
        }
    }

    notify::stopping();
    svc.save(&store);
    svc.log_summary();
    Ok(())
}

/// The node and the service's own counters.
struct Service {
    node: Node,
    clock: EngineClock,
    io: IoCounters,
    out: Vec<(i64, RawFrame)>,
    /// Engine time of the last `poll`, to detect a deadline that does not advance.
    last_poll_us: Option<i64>,
    last_tx_error: Option<TxError>,
    /// The interface refuses to transmit (down, bus-off): logged once, and once when it
    /// takes frames again (or when a reopened socket replaces this one: `... back`).
    bus_down: bool,
    iface: String,
    save_failing: bool,
    /// The timer's wait past an output's due time (see `[gateway] output_delay_ms`).
    output_delay_us: i64,
    /// BEACON_PASSAGE kernel stamp -> DR_POSITION written, microseconds.
    fix_latency_us: Vec<i64>,
    rx_ages: diag::RxAges,
}

impl Service {
    fn new(iface: &str, node: Node, output_delay_ms: u32) -> Self {
        Self {
            iface: iface.to_owned(),
            bus_down: false,
            output_delay_us: i64::from(output_delay_ms) * 1000,
            rx_ages: diag::RxAges::default(),
            node,
            clock: EngineClock::start(),
            io: IoCounters::default(),
            out: Vec::new(),
            last_poll_us: None,
            last_tx_error: None,
            save_failing: false,
            fix_latency_us: Vec::new(),
        }
    }

    /// A received frame, exactly as replay feeds it (the node emits what became due).
    /// Returns true if a send found the interface gone.
    fn on_frame(&mut self, frame: &RawFrame, stamp: Option<SystemTime>, bus: Option<&Bus>) -> bool {
        self.io.received += 1;
        if let Some(age) = stamp.and_then(|s| SystemTime::now().duration_since(s).ok()) {
            let late_after = self.output_delay_us.max(0) as u64;
            self.rx_ages.record(age.as_micros() as u64, late_after);
        }
        let t = self.clock.frame(stamp);
        let fixes_before = self.node.stats().fixes;
        self.node.handle_frame(t, frame, &mut self.out);
        self.last_poll_us = Some(t);
        let fix = frame.id == ID_BEACON_PASSAGE
            && self.node.stats().fixes > fixes_before
            && self.out.iter().any(|(_, f)| f.id == ID_DR_POSITION);
        let gone = self.flush(bus);
        if fix {
            let done = self.clock.us_at(std::time::Instant::now());
            self.fix_latency_us.push(done - t);
        }
        gone
    }

    /// The timer for the outputs due at `due_us` fired (`output_delay_ms` after it): poll
    /// the node *at the due time*, so the outputs hold exactly the frames stamped up to
    /// then, as in replay (a frame stamped later already made the node emit them).
    fn on_timer(&mut self, due_us: i64, bus: Option<&Bus>) -> bool {
        let t = self.clock.advance(due_us);
        self.node.poll(t, &mut self.out);
        self.last_poll_us = Some(t);
        self.flush(bus)
    }

    /// The next outputs' due time and when to wake for them.
    fn deadline(&self) -> Option<(i64, Instant)> {
        let (due, wake) = output_wake(
            self.node.next_deadline(),
            self.last_poll_us,
            self.output_delay_us,
        )?;
        Some((due, Instant::from_std(self.clock.instant_at(wake))))
    }

    /// Write every pending output without waiting; refused frames are dropped and counted.
    fn flush(&mut self, bus: Option<&Bus>) -> bool {
        let mut gone = false;
        for (_, frame) in self.out.drain(..) {
            let result = match bus {
                Some(b) => b.send(&frame),
                None => Err(TxError::InterfaceGone),
            };
            match result {
                Ok(()) => {
                    self.io.sent += 1;
                    if self.bus_down {
                        tracing::info!("interface {} up again: transmitting", self.iface);
                        self.bus_down = false;
                    }
                }
                Err(e) => {
                    if e == TxError::BusDown && !self.bus_down {
                        tracing::warn!(
                            "interface {} down or bus-off: outputs are dropped and counted until it is up",
                            self.iface
                        );
                        self.bus_down = true;
                    }
                    self.io.tx_dropped += 1;
                    self.node.note_tx_dropped();
                    self.last_tx_error = Some(e);
                    gone |= bus.is_some() && e == TxError::InterfaceGone;
                }
            }
        }
        gone
    }

    fn reject_counts(&self) -> RejectCounts {
        let mut c = RejectCounts::of(&self.node.stats());
        c.tx_dropped = self.io.tx_dropped;
        c
    }

    /// Save the node's state; a failure is logged once until a save succeeds again.
    fn save(&mut self, store: &StateStore) {
        match store.save(&self.node.persisted_state()) {
            Ok(()) => {
                if self.save_failing {
                    tracing::info!("state saved to {} again", store.path().display());
                }
                self.save_failing = false;
            }
            Err(e) => {
                if !self.save_failing {
                    tracing::warn!("{e}");
                }
                self.save_failing = true;
            }
        }
    }

    fn log_summary(&self) {
        let stats = self.node.stats();
        let usage = ResourceUsage::now();
        tracing::info!("{}", diag::summary_line(&stats, &self.io, &usage));
        tracing::info!("{}", usage.line());
        if !self.fix_latency_us.is_empty() {
            let n = self.fix_latency_us.len();
            let mean = self.fix_latency_us.iter().sum::<i64>() / n as i64;
            let max = self.fix_latency_us.iter().max().copied().unwrap_or(0);
            tracing::info!("latency: passage_to_position n={n} mean_us={mean} max_us={max}");
        }
        if let Some(line) = self.rx_ages.line() {
            tracing::info!("{line}");
        }
    }
}

/// Load the saved state into the node (never fatal).
fn restore(store: &StateStore, node: &mut Node) {
    let path = store.path();
    match store.load() {
        Ok(Loaded::Restored(state)) => {
            node.restore(state);
            tracing::info!("state restored from {}", path.display());
        }
        Ok(Loaded::Missing) => tracing::info!(
            "no saved state at {}; starting from the configured calibration",
            path.display()
        ),
        Ok(Loaded::SetAside { reason, moved_to }) => tracing::warn!(
            "state file {} unusable ({reason}); moved to {}; starting from the configured calibration",
            path.display(),
            moved_to.map_or_else(
                || "nowhere (rename failed)".to_string(),
                |p| p.display().to_string()
            )
        ),
        Err(e) => tracing::warn!("{e}; starting from the configured calibration"),
    }
}

fn log_startup(iface: &str, state_dir: &std::path::Path, s: &PersistedState) {
    let position = match &s.position {
        Some(p) => format!(
            "{:.7},{:.7} heading={:.2} mode={} error_radius={:.1} m",
            p.latitude_deg, p.longitude_deg, p.heading_deg, p.mode, p.error_radius_m
        ),
        None => "none".to_string(),
    };
    tracing::info!(
        "starting on interface {iface} (state dir {}): zero_point={:.1} mV ({}), \
         sensitivity={:.3} mV/(deg/s) ({}), distance_per_pulse={:.5} m, \
         position={position}",
        state_dir.display(),
        s.zero_point_mv,
        if s.zero_point_valid {
            "measured"
        } else {
            "nominal"
        },
        s.sensitivity_mv_per_dps,
        if s.sensitivity_valid {
            "calibrated"
        } else {
            "nominal"
        },
        s.distance_per_pulse_m,
    );
}

fn interface_lost(
    iface: &str,
    why: &str,
    bus: &mut Option<Bus>,
    backoff: &mut Backoff,
    reopen_at: &mut Instant,
) {
    tracing::warn!("interface {iface} down, retrying ({why})");
    notify::status(&format!("interface {iface} down, retrying"));
    *bus = None;
    *reopen_at = Instant::now() + backoff.next_delay();
}

async fn recv(bus: Option<&Bus>) -> io::Result<(RawFrame, Option<SystemTime>)> {
    match bus {
        Some(b) => b.recv().await,
        None => std::future::pending().await,
    }
}

async fn sleep_until(at: Option<Instant>) {
    match at {
        Some(t) => tokio::time::sleep_until(t).await,
        None => std::future::pending().await,
    }
}

/// A periodic timer whose first tick is one period from now; None (never) for 0 s.
fn ticker(period_s: u64) -> Option<tokio::time::Interval> {
    (period_s > 0).then(|| {
        let p = Duration::from_secs(period_s);
        let mut i = tokio::time::interval_at(Instant::now() + p, p);
        i.set_missed_tick_behavior(MissedTickBehavior::Delay);
        i
    })
}

async fn tick(t: &mut Option<tokio::time::Interval>) {
    match t {
        Some(i) => {
            i.tick().await;
        }
        None => std::future::pending().await,
    }
}
