//! The sans-IO gateway core: raw frames and time in, output frames out.
//!
//! `Node` is everything the gateway does between the socket and the socket: decode and
//! validate ([`crate::frames::Decoder`]), turn messages into layout-free engine inputs,
//! run the [`Engine`], and produce the output frames on the contract's schedule
//! (DR_POSITION, DR_STATUS, DR_LOCAL every `output.period_ms` and at once after a fix;
//! DR_CALIBRATION and DR_DIAG every `output.slow_period_ms`, DR_DIAG also with a fix).
//! Output times are on the input clock: replaying a log and running live are the same
//! calls (`handle_frame` for every frame, `poll` when the live timer fires).
//!
//! Frames come with the [`Port`] of their interface ([`crate::bus`]): contract frames are
//! read only from the beacon bus, the car's frames only from the vehicle bus through the
//! [`VehicleMapping`] (`Node::with_vehicle`); with a vehicle mapping the contract's
//! VEHICLE_SPEED_PULSE and GYRO_YAW are ignored (the car gives the yaw rate and distance).
//! A vehicle bus without a mapping carries the contract's VEHICLE_SPEED_PULSE and GYRO_YAW
//! (sensors on a bus of their own), and no other id is read there.
//!
//! ```ignore
//! let mut node = Node::new(&config);
//! node.handle_frame(t_us, Port::Beacon, &raw, &mut out);   // out: Vec<(i64, RawFrame)>
//! node.poll(t_us, &mut out);                 // live timer: outputs due by t_us
//! node.next_deadline();                      // when the next output is due
//! ```
use crate::config::Config;
use crate::engine::{Engine, Estimate, Input, Mode};
use crate::frames::{
    BeaconInfoPage, Decoder, DrAccuracy, DrCalibration, DrDiag, DrFilter, DrLocal, DrPosition,
    DrStatus, Encoder, FrameError, ID_BEACON_INFO, ID_BEACON_PASSAGE, ID_GYRO_YAW,
    ID_VEHICLE_SPEED_PULSE, Message, RawFrame,
};
use crate::odometer::{CounterStats, CounterTracker, Step};
use crate::vehicle::{Outcome as VehicleOutcome, VehicleMapping, VehicleStats};

pub use crate::bus::Port;

pub use crate::engine::{PersistedPosition, PersistedState};

/// Input messages, in the order of [`NodeStats::accepted_by_input`].
pub const INPUT_NAMES: [&str; 4] = ["speed", "gyro", "info", "passage"];

/// Counters of everything the node received, rejected and sent.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct NodeStats {
    /// Frames offered to the node.
    pub received: u64,
    /// Frames that passed every check (inputs and any of the contract's other messages).
    pub accepted: u64,
    pub unknown_id: u64,
    pub crc_errors: u64,
    pub dlc_errors: u64,
    pub range_errors: u64,
    /// Alive-counter gap events and the frames lost in them.
    pub counter_gaps: u64,
    pub lost_frames: u64,
    /// Accepted input frames per input message (speed, gyro, info, passage).
    pub accepted_by_input: [u64; 4],
    /// Valid frames of the contract that are not inputs (e.g. another gateway's outputs).
    pub ignored: u64,
    pub unusable_passages: u64,
    pub rejected_fixes: u64,
    pub fixes: u64,
    /// Frames stamped before the previous frame (taken at the previous time).
    pub time_backwards: u64,
    /// Engine integration steps ended by a time gap or a backward step of one sensor.
    pub time_warnings: u64,
    /// Odometer counter values taken without distance: implausible (a sensor reset, a
    /// corrupt value) or a possible wrap the count rate could not tell (`unresolved`).
    pub odometer_jumps: u64,
    pub sent: u64,
    pub tx_dropped: u64,
    /// Frames of an interface the configuration does not read (e.g. a car's other buses
    /// in a whole-car recording).
    pub other_interface: u64,
    /// Frames of the vehicle bus whose id the mapping does not use (the car's other traffic).
    pub vehicle_unmapped: u64,
    /// BEACON_INFO / BEACON_PASSAGE frames with their CRC right on an interface
    /// that is not the beacon bus: a receiver on another bus than the configured one?
    /// (A car's own frame of such an id fails the CRC.)
    pub beacon_frames_elsewhere: u64,
    /// The vehicle mapping's counters (all zero without a `[vehicle_bus]`); its rejected
    /// frames are also in `dlc_errors` and `range_errors`.
    pub vehicle: VehicleStats,
}

/// A periodic output: next due time on the input clock.
#[derive(Debug, Clone, Copy)]
struct Schedule {
    period_us: i64,
    next_us: Option<i64>,
}

/// At most this many missed periods are caught up after an input gap; beyond it the
/// schedule skips ahead (a log with an hour's gap must not emit 36,000 frames at once).
const MAX_CATCH_UP: i64 = 50;

/// Input times are clamped to +-2^61 us (73,000 years around the epoch), so that no time
/// difference in the node or the engine can overflow.
const MAX_TIME_US: i64 = 1 << 61;

impl Schedule {
    fn new(period_ms: u32) -> Self {
        Self {
            period_us: i64::from(period_ms) * 1000,
            next_us: None,
        }
    }

    /// Start on the period grid after `t_us`.
    fn start(&mut self, t_us: i64) {
        if self.next_us.is_none() {
            self.next_us = Some((t_us.div_euclid(self.period_us) + 1) * self.period_us);
        }
    }

    /// The next due time at or before `t_us`, advancing the schedule.
    fn due(&mut self, t_us: i64) -> Option<i64> {
        let next = self.next_us?;
        if next > t_us {
            return None;
        }
        let behind = t_us.saturating_sub(next) / self.period_us;
        let at = if behind > MAX_CATCH_UP {
            next + behind * self.period_us
        } else {
            next
        };
        self.next_us = Some(at + self.period_us);
        Some(at)
    }
}

pub struct Node {
    decoder: Decoder,
    encoder: Encoder,
    engine: Engine,
    fast: Schedule,
    slow: Schedule,
    last_t_us: Option<i64>,
    pending_restore: Option<PersistedState>,
    contract: ContractInputs,
    vehicle: Option<VehicleMapping>,
    /// The pulse count saved with a restored position, checked against the first pulse
    /// frame (`Some(None)`: a position was restored without a count: it cannot be proven).
    restored_pulse_count: Option<Option<u16>>,
    stats: NodeStats,
}

/// The contract's sensor frames as physical engine inputs.
#[derive(Debug, Clone)]
struct ContractInputs {
    zero_point_mv: f64,
    sensitivity_mv_per_dps: f64,
    distance_per_pulse_m: f64,
    pulses: CounterTracker,
}

impl ContractInputs {
    fn new(config: &Config) -> Self {
        Self {
            zero_point_mv: config.gyro.zero_point_mv,
            sensitivity_mv_per_dps: config.gyro.sensitivity_mv_per_dps,
            distance_per_pulse_m: config.vehicle.distance_per_pulse_m,
            pulses: CounterTracker::new(16, config.vehicle.distance_per_pulse_m),
        }
    }

    /// A decoded message as an engine input (and its slot in the counters), or `None` for
    /// the contract's other messages and for a pulse frame that gives no increment (the
    /// first one, an implausible jump). The gateway's own outputs are not inputs.
    fn message_input(&mut self, t_us: i64, m: &Message) -> Option<(usize, Option<Input>)> {
        Some(match *m {
            Message::VehicleSpeedPulse(p) => {
                let input = match self.pulses.update(u64::from(p.pulse_count), t_us) {
                    Step::Advance(delta) => {
                        let m = delta as f64 * self.distance_per_pulse_m;
                        Some(Input::Odometer {
                            metres: if p.reverse { -m } else { m },
                        })
                    }
                    // the distance since the previous value is lost
                    Step::Jump => Some(Input::OdometerLost { restarted: true }),
                    Step::Start | Step::Stale => None,
                };
                (0, input)
            }
            Message::GyroYaw(g) => (
                1,
                Some(Input::YawRate {
                    deg_s: (g.rate_voltage_mv - self.zero_point_mv) / self.sensitivity_mv_per_dps,
                    temperature_c: Some(g.temperature_c),
                }),
            ),
            Message::BeaconInfo(b) => (
                2,
                Some(match b.page {
                    BeaconInfoPage::LatitudeDeg(v) => Input::BeaconLatitude {
                        beacon_id: b.beacon_id,
                        latitude_deg: v,
                    },
                    BeaconInfoPage::LongitudeDeg(v) => Input::BeaconLongitude {
                        beacon_id: b.beacon_id,
                        longitude_deg: v,
                    },
                }),
            ),
            Message::BeaconPassage(p) => (
                3,
                Some(Input::BeaconPassage {
                    beacon_id: p.beacon_id,
                    detection_delay_s: p.detection_delay_s,
                }),
            ),
            _ => return None,
        })
    }
}

impl Node {
    pub fn new(config: &Config) -> Self {
        Self {
            decoder: Decoder::new(),
            encoder: Encoder::new(),
            engine: Engine::new(config),
            fast: Schedule::new(config.output.period_ms),
            slow: Schedule::new(config.output.slow_period_ms),
            last_t_us: None,
            pending_restore: None,
            contract: ContractInputs::new(config),
            vehicle: None,
            restored_pulse_count: None,
            stats: NodeStats::default(),
        }
    }

    /// A node that reads the car's yaw rate and distance through `mapping` (frames of a
    /// [`Port::Vehicle`] interface) instead of the contract's GYRO_YAW and
    /// VEHICLE_SPEED_PULSE.
    pub fn with_vehicle(config: &Config, mapping: VehicleMapping) -> Self {
        let mut n = Self::new(config);
        n.engine.set_odometer_step(mapping.odometer_step());
        n.engine.set_yaw_rate_step(mapping.yaw_rate_step_deg_s());
        if let Some(sigma) = mapping.speed_proportional_bias_sigma() {
            n.engine.set_speed_proportional_bias(sigma);
        }
        n.vehicle = Some(mapping);
        n
    }

    pub fn vehicle_mapping(&self) -> Option<&VehicleMapping> {
        self.vehicle.as_ref()
    }

    /// Feed one received frame stamped `t_us` from an interface of role `port`; output
    /// frames that became due (stamped on the same clock) are appended to `out`.
    pub fn handle_frame(
        &mut self,
        t_us: i64,
        port: Port,
        frame: &RawFrame,
        out: &mut Vec<(i64, RawFrame)>,
    ) {
        let t_us = self.advance_clock(t_us);
        if let Some(p) = self.pending_restore.take() {
            self.engine.restore(&p, t_us);
            if self.engine.estimate().mode != Mode::NoPosition {
                self.restored_pulse_count = Some(p.position.and_then(|q| q.pulse_count));
            }
        }
        self.emit_due(t_us, out);
        self.stats.received += 1;
        if port.vehicle()
            && let Some(v) = self.vehicle.as_mut()
        {
            match v.handle(t_us, frame) {
                VehicleOutcome::Mapped(m) => {
                    self.stats.accepted += 1;
                    self.vehicle_inputs(t_us, m);
                    return;
                }
                VehicleOutcome::Dlc => {
                    self.stats.dlc_errors += 1;
                    return;
                }
                VehicleOutcome::OutOfRange => {
                    self.stats.range_errors += 1;
                    return;
                }
                VehicleOutcome::Unmapped if !port.beacon() => {
                    if is_receivers_frame(frame) {
                        self.stats.beacon_frames_elsewhere += 1;
                    }
                    self.stats.vehicle_unmapped += 1;
                    return;
                }
                // the receiver shares the car's bus: the contract decoder's turn
                VehicleOutcome::Unmapped => {}
            }
        }
        if !port.beacon() {
            if is_receivers_frame(frame) {
                self.stats.beacon_frames_elsewhere += 1;
            }
            // a vehicle bus without a mapping carries the contract's sensor frames (speed
            // pulses, gyro) and nothing else the node reads
            let sensor = frame.id == ID_VEHICLE_SPEED_PULSE || frame.id == ID_GYRO_YAW;
            if !port.vehicle() {
                self.stats.other_interface += 1;
                return;
            }
            if self.vehicle.is_some() || !sensor {
                self.stats.vehicle_unmapped += 1;
                return;
            }
        }
        let decoded = match self.decoder.decode(frame) {
            Ok(d) => d,
            Err(e) => {
                match e {
                    FrameError::UnknownId { .. } => self.stats.unknown_id += 1,
                    FrameError::Dlc { .. } | FrameError::CanFd { .. } => self.stats.dlc_errors += 1,
                    FrameError::Crc { .. } => self.stats.crc_errors += 1,
                    FrameError::OutOfRange { .. } => self.stats.range_errors += 1,
                }
                return;
            }
        };
        self.stats.accepted += 1;
        if decoded.lost > 0 {
            self.stats.counter_gaps += 1;
            self.stats.lost_frames += u64::from(decoded.lost);
        }
        if self.vehicle.is_some()
            && matches!(
                decoded.message,
                Message::VehicleSpeedPulse(_) | Message::GyroYaw(_)
            )
        {
            // the car's own sensors are in use
            self.stats.ignored += 1;
            return;
        }
        let Some((slot, input)) = self.contract.message_input(t_us, &decoded.message) else {
            self.stats.ignored += 1;
            return;
        };
        self.stats.accepted_by_input[slot] += 1;
        if let Message::VehicleSpeedPulse(p) = decoded.message
            && let Some(saved) = self.restored_pulse_count.take()
            && saved != Some(p.pulse_count)
        {
            // the car moved while the gateway was off: the restored position is void
            self.engine.discard_restored_position();
        }
        let Some(input) = input else { return };
        let outcome = self.engine.handle(t_us, input);
        if outcome.fixed {
            let e = self.engine.estimate_at(t_us);
            self.emit_fast(t_us, &e, out);
            self.emit_diag(t_us, &e, out);
            self.emit_filter(t_us, &e, out);
        }
    }

    /// The engine inputs of a mapped vehicle frame.
    fn vehicle_inputs(&mut self, t_us: i64, m: crate::vehicle::Mapped) {
        if m.distance_frame
            && let Some(saved) = self.restored_pulse_count.take()
        {
            // a restored position stands only if the car's counter shows it did not move
            // (a speed signal cannot prove it)
            let now = self.vehicle_counter();
            if now.is_none() || now != saved {
                self.engine.discard_restored_position();
            }
        }
        if m.odometer_lost {
            self.engine
                .handle(t_us, Input::OdometerLost { restarted: true });
        }
        if let Some(metres) = m.odometer_m {
            self.engine.handle(t_us, Input::Odometer { metres });
        }
        if let Some(deg_s) = m.yaw_rate_deg_s {
            self.engine.handle(
                t_us,
                Input::YawRate {
                    deg_s,
                    temperature_c: None,
                },
            );
        }
    }

    /// The vehicle's first distance counter's last value, as the persisted proof.
    fn vehicle_counter(&self) -> Option<u16> {
        self.vehicle
            .as_ref()
            .and_then(|v| v.counter_value())
            .map(|c| c as u16)
    }

    /// Advance the clock without input (the live timer); emits outputs due by `t_us`.
    pub fn poll(&mut self, t_us: i64, out: &mut Vec<(i64, RawFrame)>) {
        let t_us = self.advance_clock(t_us);
        self.engine.tick(t_us);
        self.emit_due(t_us, out);
    }

    /// When the next output is due (us on the input clock), for the live timer.
    pub fn next_deadline(&self) -> Option<i64> {
        match (self.fast.next_us, self.slow.next_us) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    }

    pub fn stats(&self) -> NodeStats {
        let mut s = self.stats.clone();
        let c = self.engine.counters();
        s.unusable_passages = c.unusable_passages;
        s.rejected_fixes = c.rejected_fixes;
        s.fixes = c.fixes;
        s.time_warnings = c.time_backwards + c.time_gaps;
        let lost = |c: &CounterStats| c.jumps + c.unresolved;
        s.odometer_jumps = lost(self.contract.pulses.stats());
        if let Some(v) = &self.vehicle {
            s.vehicle = *v.stats();
            s.odometer_jumps += lost(&v.stats().counters);
        }
        s
    }

    /// The engine's own counters (fixes, calibrations, corrections, warnings).
    pub fn engine_counters(&self) -> &crate::engine::EngineCounters {
        self.engine.counters()
    }

    /// The angle random walk the stops measured and the one the filter uses (deg/sqrt(s)):
    /// [`crate::engine::Engine::angle_random_walk`].
    pub fn angle_random_walk(&self) -> (Option<f64>, f64) {
        self.engine.angle_random_walk()
    }

    /// [`crate::engine::Engine::bias_random_walk`].
    pub fn bias_random_walk(&self) -> (Option<f64>, f64) {
        self.engine.bias_random_walk()
    }

    pub fn estimate(&self) -> Estimate {
        self.engine.estimate()
    }

    /// A frame the socket could not send (ENOBUFS, bus-off): counted in the stats.
    pub fn note_tx_dropped(&mut self) {
        self.stats.tx_dropped += 1;
        self.stats.sent = self.stats.sent.saturating_sub(1);
    }

    pub fn persisted_state(&self) -> PersistedState {
        if let Some(p) = &self.pending_restore {
            return p.clone();
        }
        let mut p = self.engine.persisted_state();
        if let Some(pos) = p.position.as_mut() {
            // a restored count not yet checked by a pulse frame stays the proof
            let last = if self.vehicle.is_some() {
                self.vehicle_counter()
            } else {
                self.contract.pulses.last_value().map(|c| c as u16)
            };
            pos.pulse_count = last.or(self.restored_pulse_count.flatten());
        }
        p
    }

    /// Restore persisted state; it takes effect at the next frame (whose time anchors it).
    pub fn restore(&mut self, state: PersistedState) {
        self.pending_restore = Some(state);
    }

    /// The node's clock never runs backwards, whatever the input stamps do: a frame
    /// stamped before the previous one is taken at the previous time (and counted).
    fn advance_clock(&mut self, t_us: i64) -> i64 {
        // a hostile log can stamp anything: keep every time difference far from overflow
        let t_us = t_us.clamp(-MAX_TIME_US, MAX_TIME_US);
        let t = match self.last_t_us {
            Some(last) if t_us < last => {
                self.stats.time_backwards += 1;
                last
            }
            _ => t_us,
        };
        self.last_t_us = Some(t);
        self.fast.start(t);
        self.slow.start(t);
        t
    }

    fn emit_due(&mut self, t_us: i64, out: &mut Vec<(i64, RawFrame)>) {
        loop {
            let fast = self.fast.next_us.filter(|&n| n <= t_us);
            let slow = self.slow.next_us.filter(|&n| n <= t_us);
            match (fast, slow) {
                (Some(f), s) if s.is_none_or(|s| f <= s) => {
                    let at = self.fast.due(t_us).unwrap_or(f);
                    let e = self.engine.estimate_at(at);
                    self.emit_fast(at, &e, out);
                }
                (_, Some(_)) => {
                    let at = self.slow.due(t_us).unwrap_or(t_us);
                    let e = self.engine.estimate();
                    self.emit_calibration(at, &e, out);
                    self.emit_diag(at, &e, out);
                    self.emit_filter(at, &e, out);
                }
                _ => break,
            }
        }
    }

    fn push(&mut self, t_us: i64, msg: Message, out: &mut Vec<(i64, RawFrame)>) {
        out.push((t_us, self.encoder.encode(&msg)));
        self.stats.sent += 1;
    }

    fn emit_fast(&mut self, t_us: i64, e: &Estimate, out: &mut Vec<(i64, RawFrame)>) {
        let known = e.mode != Mode::NoPosition;
        if known {
            self.push(
                t_us,
                Message::DrPosition(DrPosition {
                    latitude_deg: e.latitude_deg,
                    longitude_deg: e.longitude_deg,
                }),
                out,
            );
        }
        let corrected = self.engine.take_corrected();
        self.push(
            t_us,
            Message::DrStatus(DrStatus {
                heading_deg: e.heading_deg,
                speed_mps: e.speed_mps,
                error_radius_m: if e.error_radius_m.is_finite() {
                    e.error_radius_m
                } else {
                    409.5
                },
                mode: e.mode as u8,
                stopped: e.stopped,
                zero_point_valid: e.zero_point_valid,
                sensitivity_valid: e.sensitivity_valid,
                corrected,
            }),
            out,
        );
        if known {
            self.push(
                t_us,
                Message::DrLocal(DrLocal {
                    east_m: e.east_m,
                    north_m: e.north_m,
                }),
                out,
            );
            self.push(t_us, Message::DrAccuracy(accuracy(e)), out);
        }
    }

    fn emit_filter(&mut self, t_us: i64, e: &Estimate, out: &mut Vec<(i64, RawFrame)>) {
        self.push(
            t_us,
            Message::DrFilter(DrFilter {
                yaw_bias_dps: e.yaw_bias_dps,
                yaw_scale_error: e.yaw_scale_error,
                odometer_scale_error: e.odometer_scale_error,
                fix_nis: e.last_fix_nis.unwrap_or(0.0),
            }),
            out,
        );
    }

    fn emit_calibration(&mut self, t_us: i64, e: &Estimate, out: &mut Vec<(i64, RawFrame)>) {
        // With the car's own sensors, ZeroPoint and Sensitivity stay on the [gyro] nominal
        // scale (a virtual contract gyro: the DBC says so), and DistancePerPulse is the car's
        // metres per count with the estimated scale (0 for speed signals: no count).
        let distance_per_pulse_m = match &self.vehicle {
            Some(v) => v.metres_per_count().map_or(0.0, |mpc| {
                mpc * e.distance_per_pulse_m / self.contract.distance_per_pulse_m
            }),
            None => e.distance_per_pulse_m,
        };
        self.push(
            t_us,
            Message::DrCalibration(DrCalibration {
                zero_point_mv: e.zero_point_mv,
                sensitivity_mv_per_dps: e.sensitivity_mv_per_dps,
                distance_per_pulse_m,
            }),
            out,
        );
    }

    fn emit_diag(&mut self, t_us: i64, e: &Estimate, out: &mut Vec<(i64, RawFrame)>) {
        let s = self.stats();
        let c = |v: u64| u32::try_from(v).unwrap_or(u32::MAX);
        self.push(
            t_us,
            Message::DrDiag(DrDiag {
                crc_errors: c(s.crc_errors),
                dlc_errors: c(s.dlc_errors),
                range_errors: c(s.range_errors),
                counter_gaps: c(s.counter_gaps),
                unusable_passages: c(s.unusable_passages),
                rejected_fixes: c(s.rejected_fixes),
                distance_since_fix_m: e.distance_since_fix_m,
            }),
            out,
        );
    }
}

/// DR_ACCURACY of an estimate: the filter's position covariance (with the odometer's
/// reading step) once the heading is aligned; before, a circle of the ErrorRadius (the
/// covariance of the unaligned frame does not hold the unknown rotation).
pub fn accuracy(e: &Estimate) -> DrAccuracy {
    let [pee, pen, pnn] = e.covariance_m2;
    if e.mode >= Mode::Aligned {
        let (se, sn) = (pee.max(0.0).sqrt(), pnn.max(0.0).sqrt());
        DrAccuracy {
            sigma_east_m: se,
            sigma_north_m: sn,
            correlation: if se > 0.0 && sn > 0.0 {
                (pen / (se * sn)).clamp(-1.0, 1.0)
            } else {
                0.0
            },
            heading_sigma_deg: e.heading_sigma_deg,
        }
    } else {
        // a circular error whose 95 % radius is the ErrorRadius
        let s = e.error_radius_m / crate::engine::radius::radius95(1.0, 0.0, 1.0);
        DrAccuracy {
            sigma_east_m: s,
            sigma_north_m: s,
            correlation: 0.0,
            heading_sigma_deg: e.heading_sigma_deg,
        }
    }
}

/// A beacon receiver's frame (BEACON_INFO / BEACON_PASSAGE): its 8 bytes end in their CRC
/// (a car's own frame of such an id, 1 in 256 aside, does not).
fn is_receivers_frame(frame: &RawFrame) -> bool {
    (frame.id == ID_BEACON_INFO || frame.id == ID_BEACON_PASSAGE)
        && frame.len == 8
        && !frame.fd
        && frame.data[7] == crate::frames::trailer_crc(&frame.first8())
}
