//! The live service loop: moves frames between the CAN interfaces and the [`Node`], and
//! time into it. Nothing here decodes or schedules; the node does all of that, exactly as
//! in replay.
//!
//! The loop is driven by its caller (as tokio's mini-redis `run(listener, shutdown)`):
//! [`run`] takes a [`CanBackend`] that opens the interfaces (SocketCAN in `beacon-dr run`,
//! the in-memory bus of [`super::membus`] in the host tests), a [`WallClock`], and a
//! shutdown future (SIGTERM/SIGINT in `beacon-dr run`). Its monotonic time is tokio's, so
//! tests run it in paused, virtual time.
//!
//! One task, one `select!` loop, in priority order: shutdown; the periodic work, each due at
//! most once a period (the watchdog ping, the save, the rejected-frame warning, reopening
//! interfaces), so that a bus that always has a frame ready cannot starve it; received
//! frames (the one that woke the loop and whatever the 1..=3 interfaces hold already, fed
//! in the order of their kernel stamps as replay reads a capture: [`collect_ready`]); the
//! node's next output deadline (polled as of the due time, `[gateway] output_delay_ms`
//! after it; under a flood the frames' own times bring the outputs due). Every send is non-blocking: a frame the kernel
//! does not take at once is dropped and counted, so reading never waits for writing. The
//! watchdog is pinged from this same loop, so a stuck loop stops the pings and systemd
//! restarts the service.
//!
//! Interface faults (down, deleted, re-created): any receive error other than "try again"
//! drops that interface's socket; the loop retries opening it every 100 ms .. 5 s
//! (doubling), logs `still waiting for IFACE (N s)` every 10 s meanwhile, and keeps the
//! node, hence the estimate. While the output interface has no socket the node keeps
//! running on its timer; its outputs are dropped and counted (`tx_dropped`). A permanent
//! error (no CAN in the kernel, a name that is not a CAN interface, no permission) ends
//! the loop with a [`Fatal`] error, whose [`Fatal::exit_code`] `beacon-dr run` exits with.
//!
//! Nothing here grows with uptime: the output batch is drained at every flush, latencies
//! are a fixed-size histogram ([`LatencyStats`]), the NMEA clients' queues are bounded.
use super::GatewayConfig;
use super::clock::{EngineClock, output_wake};
use super::diag::{self, IoCounters, LatencyStats, RejectCounts, ResourceUsage, RxAges};
use super::nmea_server::{NmeaCounters, NmeaServer};
use super::notify;
use super::persist::{Loaded, StateStore};
use super::port::{CanBackend, CanPort, Filter, OpenError, OpenErrorKind, WallClock};
use super::socket::{Backoff, INPUT_IDS, TxError};
use crate::config::Config;
use crate::frames::{ID_BEACON_PASSAGE, ID_DR_POSITION, RawFrame};
use crate::node::{Node, NodeStats, PersistedState};
use std::collections::VecDeque;
use std::future::Future;
use std::io;
use std::time::{Duration, SystemTime};
use tokio::time::{Instant, MissedTickBehavior};

/// What each interface is for (several roles may share one interface).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Roles {
    /// The car's own frames are read here.
    pub vehicle: bool,
    /// The beacon receiver's contract frames are read here.
    pub beacon: bool,
    /// The DR_* outputs are sent here.
    pub output: bool,
}

/// One interface to open: its name, roles and kernel filter.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IfaceSpec {
    pub name: String,
    pub roles: Roles,
    pub filter: Filter,
}

/// The interfaces the service opens: 1..=3 distinct names, exactly one of them the output.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InterfacePlan {
    pub ifaces: Vec<IfaceSpec>,
}

impl InterfacePlan {
    /// The configuration's interfaces ([`crate::bus::Routing::interfaces`]: vehicle,
    /// beacon and output bus with their kernel filters); `single` is the one a one-bus
    /// configuration serves (`--can`).
    pub fn from_config(
        config: &Config,
        single: &str,
        mapping: Option<&crate::vehicle::VehicleMapping>,
        receive_all_ids: bool,
    ) -> Result<Self, String> {
        let uses =
            crate::bus::Routing::new(config).interfaces(Some(single), mapping, receive_all_ids)?;
        let entries: Vec<(&str, bool, bool, bool, Filter)> = uses
            .iter()
            .map(|u| {
                let filter = match u.filters.as_slice() {
                    [] => Filter::Nothing,
                    [(0, 0)] => Filter::All,
                    pairs => Filter::Ids(pairs.to_vec()),
                };
                (u.name.as_str(), u.vehicle, u.beacon, u.output, filter)
            })
            .collect();
        Ok(Self::from_roles(&entries))
    }

    /// Everything on one interface (`--can IFACE`): the four contract inputs are read
    /// there (every id with `receive_all_ids`) and the outputs sent there.
    pub fn single(name: &str, receive_all_ids: bool) -> Self {
        let filter = if receive_all_ids {
            Filter::All
        } else {
            Filter::standard_ids(INPUT_IDS)
        };
        Self::from_roles(&[
            (name, true, true, false, filter),
            (name, false, false, true, Filter::Nothing),
        ])
    }

    /// From `(name, vehicle, beacon, output, filter)` entries: entries of one name are
    /// merged (roles or-ed, filters united), so a bus serving several roles is opened once.
    pub fn from_roles(entries: &[(&str, bool, bool, bool, Filter)]) -> Self {
        let mut ifaces: Vec<IfaceSpec> = Vec::new();
        for (name, vehicle, beacon, output, filter) in entries {
            let spec = match ifaces.iter_mut().find(|s| s.name == *name) {
                Some(s) => s,
                None => {
                    ifaces.push(IfaceSpec {
                        name: name.to_string(),
                        roles: Roles::default(),
                        filter: Filter::Nothing,
                    });
                    ifaces.last_mut().expect("just pushed")
                }
            };
            spec.roles.vehicle |= vehicle;
            spec.roles.beacon |= beacon;
            spec.roles.output |= output;
            spec.filter = union(&spec.filter, filter);
        }
        Self { ifaces }
    }

    /// Where the outputs go.
    pub fn output_index(&self) -> Option<usize> {
        self.ifaces.iter().position(|s| s.roles.output)
    }

    /// The names, comma-separated (for log lines).
    pub fn names(&self) -> String {
        let names: Vec<&str> = self.ifaces.iter().map(|s| s.name.as_str()).collect();
        names.join(",")
    }

    fn check(&self) -> Result<usize, String> {
        if self.ifaces.is_empty() || self.ifaces.len() > MAX_INTERFACES {
            return Err(format!(
                "1..={MAX_INTERFACES} interfaces are served, not {}",
                self.ifaces.len()
            ));
        }
        match self.ifaces.iter().filter(|s| s.roles.output).count() {
            1 => Ok(self.output_index().expect("counted one")),
            n => Err(format!("exactly one output interface is needed, not {n}")),
        }
    }
}

/// Vehicle bus, beacon bus, output bus.
pub const MAX_INTERFACES: usize = 3;

fn union(a: &Filter, b: &Filter) -> Filter {
    match (a, b) {
        (Filter::All, _) | (_, Filter::All) => Filter::All,
        (Filter::Nothing, x) | (x, Filter::Nothing) => x.clone(),
        (Filter::Ids(x), Filter::Ids(y)) => {
            let mut v = x.clone();
            v.extend(y.iter().filter(|p| !x.contains(p)));
            Filter::Ids(v)
        }
    }
}

/// Everything `run` needs besides the bus, the clock and the shutdown.
pub struct LiveSetup {
    pub config: Config,
    pub gateway: GatewayConfig,
    pub plan: InterfacePlan,
    /// The `[vehicle_bus]` mapping, compiled from its DBC ([`crate::gateway::replay::node_for`]
    /// builds the same node for replay); `None`: the contract's sensor frames.
    pub vehicle: Option<crate::vehicle::VehicleMapping>,
    /// The NMEA 0183 TCP server (`[nmea] listen`), already bound, if configured.
    pub nmea: Option<NmeaServer>,
}

/// A permanent error: the service stops and `beacon-dr run` exits with [`Fatal::exit_code`].
#[derive(Debug, thiserror::Error)]
#[error("{message}")]
pub struct Fatal {
    pub kind: OpenErrorKind,
    pub iface: String,
    pub message: String,
}

/// Exit codes of `beacon-dr run` on a permanent error (documented in deploy/INSTALL.md;
/// the systemd unit does not restart on them: `RestartPreventExitStatus=`).
pub const EXIT_NOT_CAN_INTERFACE: i32 = 68;
pub const EXIT_NO_CAN_SUPPORT: i32 = 69;
pub const EXIT_PERMISSION_DENIED: i32 = 77;

impl Fatal {
    pub fn exit_code(&self) -> i32 {
        match self.kind {
            OpenErrorKind::NoCanSupport => EXIT_NO_CAN_SUPPORT,
            OpenErrorKind::NotCan => EXIT_NOT_CAN_INTERFACE,
            OpenErrorKind::PermissionDenied => EXIT_PERMISSION_DENIED,
            _ => 1,
        }
    }

    /// The message for a permanent open error: what is wrong and what to do about it.
    pub fn of(iface: &str, e: &OpenError) -> Self {
        let message = match e.kind {
            OpenErrorKind::NoCanSupport => format!(
                "cannot open a CAN socket for {iface}: this kernel has no CAN support ({e}). \
                 Load the modules: `modprobe can can_raw` (and `modprobe vcan` for a virtual \
                 bus); `lsmod | grep can` shows what is loaded. Under systemd, \
                 RestrictAddressFamilies= must include AF_CAN. Exit code {EXIT_NO_CAN_SUPPORT}."
            ),
            OpenErrorKind::NotCan => format!(
                "{iface} is not a CAN interface ({e}). `ip -details link show type can` (and \
                 `type vcan`) lists the CAN interfaces; point --can (or the configuration's \
                 interface keys) at one of them. Exit code {EXIT_NOT_CAN_INTERFACE}."
            ),
            OpenErrorKind::PermissionDenied => format!(
                "not allowed to open a CAN socket on {iface} ({e}). CAN_RAW needs no \
                 capability; a security policy (seccomp, SELinux/AppArmor, systemd's \
                 RestrictAddressFamilies=) refuses it. Exit code {EXIT_PERMISSION_DENIED}."
            ),
            _ => format!("cannot open {iface}: {e}"),
        };
        Self {
            kind: e.kind,
            iface: iface.to_string(),
            message,
        }
    }
}

/// What a run did, for the caller (the exit summary is also logged).
#[derive(Debug, Clone, Default)]
pub struct LiveReport {
    pub io: IoCounters,
    pub stats: NodeStats,
    pub fix_latency: LatencyStats,
    pub rx_ages: RxAges,
    pub nmea: NmeaCounters,
    /// Successful opens of any interface (the first ones included).
    pub opens: u64,
}

/// Run the service until `shutdown` completes or a permanent error; then save the state,
/// log the exit summary and return it.
pub async fn run<B: CanBackend, W: WallClock>(
    mut backend: B,
    wall: W,
    setup: LiveSetup,
    shutdown: impl Future<Output = ()>,
) -> Result<LiveReport, Fatal> {
    let LiveSetup {
        config,
        gateway: gw,
        plan,
        vehicle,
        mut nmea,
    } = setup;
    let output = plan.check().map_err(|message| Fatal {
        kind: OpenErrorKind::Transient,
        iface: plan.names(),
        message,
    })?;
    let store = StateStore::new(&gw.state_dir);
    let clock = EngineClock::start_at(Instant::now().into_std(), wall.now());
    let car = vehicle.is_some();
    let node = match vehicle {
        Some(m) => Node::with_vehicle(&config, m),
        None => Node::new(&config),
    };
    let mut svc = Service::new(node, clock, gw.output_delay_ms, output);
    restore(&store, &mut svc.node);
    log_startup(
        &plan.names(),
        &gw.state_dir,
        &svc.node.persisted_state(),
        car,
    );

    let started = Instant::now();
    let mut slots: Vec<Slot<B::Port>> = plan
        .ifaces
        .iter()
        .map(|spec| Slot::new(spec.clone(), started))
        .collect();
    let mut ready = false;
    let mut persist_tick = ticker(gw.persist_interval_s);
    let mut reject_tick = ticker(gw.reject_log_interval_s);
    let mut reject_prev = svc.reject_counts();
    let watchdog = notify::watchdog_period();
    let mut watchdog_tick = tokio::time::interval(watchdog.unwrap_or(Duration::from_secs(3600)));
    watchdog_tick.set_missed_tick_behavior(MissedTickBehavior::Delay);
    let mut shutdown = std::pin::pin!(shutdown);
    let mut fatal = None;
    // frames read but not fed yet, per interface in the order read (`collect_ready`)
    let mut queued: Vec<VecDeque<Rx>> = (0..slots.len())
        .map(|_| VecDeque::with_capacity(MAX_BATCH))
        .collect();

    while fatal.is_none() {
        let deadline = svc.deadline();
        let reopen_at = slots
            .iter()
            .filter(|s| s.port.is_none())
            .map(|s| s.reopen_at)
            .min();
        tokio::select! {
            biased;
            _ = &mut shutdown => break,
            // the periodic work first: each is due at most once a period, and a bus that
            // always has a frame ready must not starve the watchdog (systemd would restart
            // the service) or the save
            _ = watchdog_tick.tick(), if watchdog.is_some() => notify::watchdog(),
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
            _ = sleep_until(reopen_at) => {
                let now = Instant::now();
                for slot in slots.iter_mut().filter(|s| s.port.is_none() && s.reopen_at <= now) {
                    if let Err(f) = slot.try_open(&mut backend, now) {
                        fatal = Some(f);
                        break;
                    }
                    svc.opens += u64::from(slot.port.is_some());
                }
                if !ready && slots.iter().all(|s| s.opened_once) {
                    notify::ready(&format!("listening on {}", plan.names()));
                    ready = true;
                }
                if slots.iter().all(|s| s.port.is_some()) {
                    notify::status(&format!("listening on {}", plan.names()));
                }
            }
            // a frame wakes the loop; it and what else is queued are fed in the next pass
            (i, r) = recv_any(&slots), if queued.iter().all(VecDeque::is_empty) => {
                queued[i].push_back(r);
            }
            () = std::future::ready(()), if queued.iter().any(|q| !q.is_empty()) => {
                let more = collect_ready(&slots, &mut queued).await;
                feed_in_stamp_order(&mut queued, &more, |i, r| {
                    svc.on_rx(i, r, &wall, &mut slots, output, nmea.as_mut());
                });
            }
            _ = sleep_until(deadline.map(|(_, wake)| wake)) => {
                let due = deadline.map_or(0, |(due, _)| due);
                if svc.on_timer(due, &mut slots, nmea.as_mut()) {
                    slots[output].lost("transmit: interface gone");
                }
            }
        }
    }

    notify::stopping();
    if let Some(f) = &fatal {
        tracing::error!("{}", f.message);
    }
    // A permanent error before any frame leaves the restored state as it was.
    if fatal.is_none() || svc.io.received > 0 {
        svc.save(&store);
    }
    if let Some(server) = &nmea {
        svc.nmea = server.counters();
    }
    svc.log_summary();
    match fatal {
        Some(f) => Err(f),
        None => Ok(svc.report()),
    }
}

/// One interface: its socket (if open) and its reopen state.
struct Slot<P> {
    spec: IfaceSpec,
    port: Option<P>,
    backoff: Backoff,
    reopen_at: Instant,
    opened_once: bool,
    /// Since when it has been unavailable (for "still waiting for IFACE (N s)").
    waiting_since: Instant,
    next_wait_log: Instant,
    warned: bool,
    /// The interface refuses to transmit (down, bus-off): logged once, and once when it
    /// takes frames again (or when a reopened socket replaces this one: `... back`).
    tx_refused: bool,
}

/// How often "still waiting for IFACE (N s)" is logged while an interface is unavailable.
const WAIT_LOG_PERIOD: Duration = Duration::from_secs(10);

impl<P: CanPort> Slot<P> {
    fn new(spec: IfaceSpec, now: Instant) -> Self {
        Self {
            spec,
            port: None,
            backoff: Backoff::reopen_policy(),
            reopen_at: now,
            opened_once: false,
            waiting_since: now,
            next_wait_log: now + WAIT_LOG_PERIOD,
            warned: false,
            tx_refused: false,
        }
    }

    fn name(&self) -> &str {
        &self.spec.name
    }

    /// Try to open; a permanent error is fatal, any other is retried with backoff.
    fn try_open<B: CanBackend<Port = P>>(
        &mut self,
        backend: &mut B,
        now: Instant,
    ) -> Result<(), Fatal> {
        match backend.open(&self.spec.name, &self.spec.filter) {
            Ok(port) => {
                let iface = &self.spec.name;
                if self.opened_once {
                    tracing::info!("interface {iface} back");
                } else {
                    tracing::info!(
                        "listening on {iface} (kernel receive timestamps: {}, kernel filter: {})",
                        port.kernel_timestamps(),
                        describe(&self.spec.filter)
                    );
                    self.opened_once = true;
                }
                self.tx_refused = false;
                self.warned = false;
                self.port = Some(port);
                Ok(())
            }
            Err(e) if e.kind.is_permanent() => Err(Fatal::of(&self.spec.name, &e)),
            Err(e) => {
                let delay = self.backoff.next_delay();
                let iface = &self.spec.name;
                if !self.opened_once && !self.warned {
                    tracing::warn!("interface {iface} not available ({e}), retrying");
                    self.warned = true;
                }
                if now >= self.next_wait_log {
                    let waited = now.duration_since(self.waiting_since).as_secs();
                    tracing::info!("still waiting for {iface} ({waited} s): {e}");
                    notify::status(&format!("waiting for {iface} ({waited} s)"));
                    self.next_wait_log = now + WAIT_LOG_PERIOD;
                }
                tracing::debug!("opening {iface} failed ({e}); next try in {delay:?}");
                // one try falls on each "still waiting" instant, so the line says it as is
                self.reopen_at = (now + delay).min(self.next_wait_log);
                Ok(())
            }
        }
    }

    /// The socket failed: drop it and retry opening after the backoff.
    fn lost(&mut self, why: &str) {
        let iface = &self.spec.name;
        tracing::warn!("interface {iface} down, retrying ({why})");
        notify::status(&format!("interface {iface} down, retrying"));
        self.port = None;
        let now = Instant::now();
        self.reopen_at = now + self.backoff.next_delay();
        self.waiting_since = now;
        self.next_wait_log = now + WAIT_LOG_PERIOD;
    }
}

fn describe(f: &Filter) -> String {
    match f {
        Filter::All => "none (every id)".into(),
        Filter::Nothing => "receive nothing (output only)".into(),
        Filter::Ids(p) => format!("{} ids", p.len()),
    }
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
    output: usize,
    save_failing: bool,
    /// The timer's wait past an output's due time (see `[gateway] output_delay_ms`).
    output_delay_us: i64,
    /// BEACON_PASSAGE kernel stamp -> DR_POSITION written, microseconds.
    fix_latency: LatencyStats,
    rx_ages: RxAges,
    nmea: NmeaCounters,
    opens: u64,
}

impl Service {
    fn new(node: Node, clock: EngineClock, output_delay_ms: u32, output: usize) -> Self {
        Self {
            output_delay_us: i64::from(output_delay_ms) * 1000,
            rx_ages: RxAges::default(),
            node,
            clock,
            io: IoCounters::default(),
            out: Vec::with_capacity(16),
            last_poll_us: None,
            last_tx_error: None,
            output,
            save_failing: false,
            fix_latency: LatencyStats::default(),
            nmea: NmeaCounters::default(),
            opens: 0,
        }
    }

    /// A received frame, exactly as replay feeds it (the node emits what became due).
    /// Returns true if a send found the output interface gone.
    /// A receive result of interface `i`: a frame is fed to the node; an error that needs
    /// it drops the interface's socket (once: a send in the same pass may have dropped it).
    fn on_rx<P: CanPort>(
        &mut self,
        i: usize,
        r: Rx,
        wall: &impl WallClock,
        slots: &mut [Slot<P>],
        output: usize,
        nmea: Option<&mut NmeaServer>,
    ) {
        match r {
            Ok((frame, stamp)) => {
                if slots[i].port.is_some() {
                    slots[i].backoff.reset();
                }
                let from = slots[i].spec.roles;
                let gone = self.on_frame(from, &frame, stamp, wall, slots, nmea);
                if gone && slots[output].port.is_some() {
                    slots[output].lost("transmit: interface gone");
                }
            }
            Err(e) if !super::socket::rx_error_needs_reopen(&e) => {}
            Err(e) if slots[i].port.is_some() => slots[i].lost(&e.to_string()),
            Err(_) => {}
        }
    }

    fn on_frame<P: CanPort>(
        &mut self,
        from: Roles,
        frame: &RawFrame,
        stamp: Option<SystemTime>,
        wall: &impl WallClock,
        slots: &mut [Slot<P>],
        nmea: Option<&mut NmeaServer>,
    ) -> bool {
        self.io.received += 1;
        let wall_now = wall.now();
        if let Some(age) = stamp.and_then(|s| wall_now.duration_since(s).ok()) {
            let late_after = self.output_delay_us.max(0) as u64;
            self.rx_ages.record(age.as_micros() as u64, late_after);
        }
        let t = self
            .clock
            .frame_at(Instant::now().into_std(), wall_now, stamp);
        let fixes_before = self.node.stats().fixes;
        feed(&mut self.node, from, t, frame, &mut self.out);
        self.last_poll_us = Some(t);
        let fix = frame.id == ID_BEACON_PASSAGE
            && self.node.stats().fixes > fixes_before
            && self.out.iter().any(|(_, f)| f.id == ID_DR_POSITION);
        let gone = self.flush(slots, nmea);
        if fix {
            let done = self.clock.us_at(Instant::now().into_std());
            self.fix_latency.record((done - t).max(0) as u64);
        }
        gone
    }

    /// The timer for the outputs due at `due_us` fired (`output_delay_ms` after it): poll
    /// the node *at the due time*, so the outputs hold exactly the frames stamped up to
    /// then, as in replay (a frame stamped later already made the node emit them).
    fn on_timer<P: CanPort>(
        &mut self,
        due_us: i64,
        slots: &mut [Slot<P>],
        nmea: Option<&mut NmeaServer>,
    ) -> bool {
        let t = self.clock.advance(due_us);
        self.node.poll(t, &mut self.out);
        self.last_poll_us = Some(t);
        self.flush(slots, nmea)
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
    /// The NMEA server sees the same frames (sent or not: the estimate is the same).
    fn flush<P: CanPort>(
        &mut self,
        slots: &mut [Slot<P>],
        mut nmea: Option<&mut NmeaServer>,
    ) -> bool {
        let slot = &mut slots[self.output];
        let mut gone = false;
        for (t, frame) in self.out.drain(..) {
            if let Some(n) = nmea.as_deref_mut() {
                n.observe(t, &frame);
            }
            let result = match &slot.port {
                Some(p) => p.send(&frame),
                None => Err(TxError::InterfaceGone),
            };
            match result {
                Ok(()) => {
                    self.io.sent += 1;
                    if slot.tx_refused {
                        tracing::info!("interface {} up again: transmitting", slot.name());
                        slot.tx_refused = false;
                    }
                }
                Err(e) => {
                    if e == TxError::BusDown && !slot.tx_refused {
                        tracing::warn!(
                            "interface {} down or bus-off: outputs are dropped and counted until it is up",
                            slot.name()
                        );
                        slot.tx_refused = true;
                    }
                    self.io.tx_dropped += 1;
                    self.node.note_tx_dropped();
                    self.last_tx_error = Some(e);
                    gone |= slot.port.is_some() && e == TxError::InterfaceGone;
                }
            }
        }
        if let Some(n) = nmea {
            n.end_batch();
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

    fn report(&self) -> LiveReport {
        LiveReport {
            io: self.io,
            stats: self.node.stats(),
            fix_latency: self.fix_latency,
            rx_ages: self.rx_ages,
            nmea: self.nmea,
            opens: self.opens,
        }
    }

    fn log_summary(&self) {
        let stats = self.node.stats();
        let usage = ResourceUsage::now();
        tracing::info!("{}", diag::summary_line(&stats, &self.io, &usage));
        tracing::info!("{}", usage.line());
        if let Some(line) = self.fix_latency.line("passage_to_position") {
            tracing::info!("{line}");
        }
        if let Some(line) = self.rx_ages.line() {
            tracing::info!("{line}");
        }
        if self.nmea != NmeaCounters::default() {
            tracing::info!("{}", self.nmea.line());
        }
    }
}

/// Hand a received frame to the node. The interface it came from decides how it is read:
/// the car's frames through the vehicle mapping, contract frames only from the beacon bus
/// ([`crate::bus::Port`]).
fn feed(node: &mut Node, from: Roles, t_us: i64, frame: &RawFrame, out: &mut Vec<(i64, RawFrame)>) {
    let port = crate::bus::Port::from_flags(from.vehicle, from.beacon);
    node.handle_frame(t_us, port, frame, out);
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

/// The start line: the restored calibration, on the contract sensors' scales (mV, metres per
/// pulse) or, for a car's own signals (`car`), as the filter's bias and scale errors.
fn log_startup(iface: &str, state_dir: &std::path::Path, s: &PersistedState, car: bool) {
    let position = match &s.position {
        Some(p) => format!(
            "{:.7},{:.7} heading={:.2} mode={} error_radius={:.1} m",
            p.latitude_deg, p.longitude_deg, p.heading_deg, p.mode, p.error_radius_m
        ),
        None => "none".to_string(),
    };
    if car {
        let (bias, scale, odo) = s.calibration.as_ref().map_or((0.0, 0.0, 0.0), |c| {
            (c.yaw_bias_dps, c.yaw_scale_error, c.odometer_scale_error)
        });
        tracing::info!(
            "starting on interface {iface} (state dir {}): the car's yaw-rate bias={bias:.3} deg/s ({}), \
             yaw scale error={:+.2} % ({}), odometer scale error={:+.2} %, position={position}",
            state_dir.display(),
            if s.zero_point_valid {
                "measured"
            } else {
                "nominal"
            },
            scale * 100.0,
            if s.sensitivity_valid {
                "calibrated"
            } else {
                "nominal"
            },
            odo * 100.0,
        );
        return;
    }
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

/// A receive result.
type Rx = io::Result<(RawFrame, Option<SystemTime>)>;

/// At most this many frames are held at once (the one that woke the loop and those already
/// queued), so that a flood cannot hold the loop in one pass.
const MAX_BATCH: usize = 256;

/// Read what the open interfaces hold right now, without waiting, into `queued` (per
/// interface, in the order read), a frame from each in turn up to [`MAX_BATCH`] in all.
/// When the loop falls behind (a slow disk, a busy core) each interface's socket queues
/// frames, and reading them one interface at a time would feed the node a beacon passage
/// before a car frame stamped earlier on another bus, which replay of a capture feeds in
/// time order. Returns which interfaces may hold more (the pass stopped at the bound).
async fn collect_ready<P: CanPort>(slots: &[Slot<P>], queued: &mut [VecDeque<Rx>]) -> Vec<bool> {
    // an interface whose read failed is left to the loop
    let mut open: Vec<bool> = slots
        .iter()
        .zip(queued.iter())
        .map(|(s, q)| s.port.is_some() && !q.back().is_some_and(|r| r.is_err()))
        .collect();
    let mut held: usize = queued.iter().map(VecDeque::len).sum();
    // tokio's cooperative budget would make a socket with frames queued look empty after
    // a hundred reads without a yield: this pass must see what is really there
    tokio::task::unconstrained(async {
        while held < MAX_BATCH && open.iter().any(|&o| o) {
            for (i, slot) in slots.iter().enumerate() {
                let Some(port) = slot.port.as_ref().filter(|_| open[i] && held < MAX_BATCH) else {
                    continue;
                };
                let r = tokio::select! {
                    biased;
                    r = port.recv() => r,
                    () = std::future::ready(()) => {
                        open[i] = false;
                        continue;
                    }
                };
                open[i] = r.is_ok();
                queued[i].push_back(r);
                held += 1;
            }
        }
    })
    .await;
    open
}

/// Feed the frames of `queued` in the order of their kernel receive stamps: always the
/// earliest head of the interfaces' queues, so each interface's frames keep their own
/// order whatever the wall clock did (a frame without a stamp goes first; an interface's
/// error after its frames). A frame is held back while an interface that `may_hold_more`
/// has not shown a frame stamped after it (the next pass reads on).
fn feed_in_stamp_order(
    queued: &mut [VecDeque<Rx>],
    may_hold_more: &[bool],
    mut feed: impl FnMut(usize, Rx),
) {
    let key = |r: &Rx| match r {
        Ok((_, stamp)) => (false, *stamp),
        Err(_) => (true, None),
    };
    // the latest stamp read from each interface that stopped at the bound
    let horizon = queued
        .iter()
        .zip(may_hold_more)
        .filter(|(_, more)| **more)
        .filter_map(|(q, _)| q.back().map(key))
        .min();
    let mut fed = false;
    loop {
        let next = queued
            .iter()
            .enumerate()
            .filter_map(|(i, q)| q.front().map(|r| (key(r), i)))
            .min();
        let Some((k, i)) = next else {
            return;
        };
        // (at least one frame per pass, whatever the stamps: the loop always moves on)
        if fed && horizon.is_some_and(|h| k > h) {
            return;
        }
        fed = true;
        if let Some(r) = queued[i].pop_front() {
            feed(i, r);
        }
    }
}

/// The next frame of any open interface (fair between them: tokio picks the branch order
/// at random), with its index.
async fn recv_any<P: CanPort>(
    slots: &[Slot<P>],
) -> (usize, io::Result<(RawFrame, Option<SystemTime>)>) {
    let port = |i: usize| slots.get(i).and_then(|s| s.port.as_ref());
    tokio::select! {
        r = recv(port(0)) => (0, r),
        r = recv(port(1)) => (1, r),
        r = recv(port(2)) => (2, r),
    }
}

async fn recv<P: CanPort>(port: Option<&P>) -> io::Result<(RawFrame, Option<SystemTime>)> {
    match port {
        Some(p) => p.recv().await,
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

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(id: u32, stamp_ms: u64) -> Rx {
        Ok((
            RawFrame::new(id, &[0; 8]),
            Some(SystemTime::UNIX_EPOCH + Duration::from_millis(stamp_ms)),
        ))
    }

    fn fed(queued: &mut [VecDeque<Rx>], more: &[bool]) -> Vec<(usize, u32)> {
        let mut out = Vec::new();
        feed_in_stamp_order(queued, more, |i, r| {
            out.push((i, r.map_or(0, |(f, _)| f.id)));
        });
        out
    }

    #[test]
    fn frames_are_fed_by_stamp_each_interface_in_its_own_order() {
        // interface 1's clock stepped back between its two frames: they keep their order
        let mut q = vec![
            VecDeque::from([frame(0x10, 1), frame(0x11, 4)]),
            VecDeque::from([frame(0x20, 3), frame(0x21, 2)]),
        ];
        assert_eq!(
            fed(&mut q, &[false, false]),
            [(0, 0x10), (1, 0x20), (1, 0x21), (0, 0x11)]
        );
    }

    #[test]
    fn an_error_comes_after_its_interfaces_frames_and_nothing_is_lost() {
        let mut q = vec![
            VecDeque::from([frame(0x10, 5)]),
            VecDeque::from([
                frame(0x20, 1),
                Err(io::Error::from_raw_os_error(libc::ENODEV)),
            ]),
        ];
        assert_eq!(fed(&mut q, &[false, false]), [(1, 0x20), (0, 0x10), (1, 0)]);
        assert!(q.iter().all(VecDeque::is_empty));
    }

    #[test]
    fn frames_after_what_a_full_interface_showed_wait_for_the_next_pass() {
        // interface 0 stopped at the bound at 3 ms: it may hold frames between 3 and 7 ms
        let mut q = vec![
            VecDeque::from([frame(0x10, 1), frame(0x11, 3)]),
            VecDeque::from([frame(0x20, 2), frame(0x21, 7)]),
        ];
        assert_eq!(
            fed(&mut q, &[true, false]),
            [(0, 0x10), (1, 0x20), (0, 0x11)]
        );
        assert_eq!(q[1].len(), 1, "0x21 waits");
        // a pass always feeds something, whatever the stamps
        let mut q = vec![
            VecDeque::from([frame(0x10, 9)]),
            VecDeque::from([frame(0x20, 8)]),
        ];
        q[0].push_front(frame(0x12, 10));
        assert_eq!(fed(&mut q, &[true, true])[0], (1, 0x20));
    }
}
