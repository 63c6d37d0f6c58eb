//! Typed message -> raw frame, with the alive counter and CRC filled in.

use super::spec::{SignalSpec, sig};
use super::{Message, RawFrame, message_index, trailer_crc};

/// Encodes typed messages into frames, keeping one alive counter per message.
///
/// Physical values are rounded to the signal's resolution and clamped to its DBC range
/// (ErrorRadius saturates at 409.5 m, DR_DIAG counters at their field maximum, a latitude
/// beyond +-90 deg clamps). Heading is normalised into [0, 360) first, so 360.0 and -0.001
/// both encode as 0. NaN (and, for heading, an infinity) encodes as raw 0: a frame is always
/// produced, never a panic. The DLC is always 8; reserved bits are 0.
#[derive(Debug, Clone, Default)]
pub struct Encoder {
    /// Next `Counter` value per message (index from [`message_index`]).
    counters: [u8; super::N_MESSAGES],
}

impl Encoder {
    pub fn new() -> Self {
        Self::default()
    }

    /// Encodes `msg`. For messages with the trailer, `Counter` takes the next value of this
    /// message's alive counter (starting at 0, +1 mod 16 per call) and `Crc` is computed.
    pub fn encode(&mut self, msg: &Message) -> RawFrame {
        let (id, word) = pack(msg);
        let idx = message_index(id).expect("every Message variant has an id of the DBC");
        let word = if sig::MESSAGES[idx].has_trailer {
            let counter = self.counters[idx];
            self.counters[idx] = (counter + 1) & 0x0F;
            word | (u64::from(counter) << 52)
        } else {
            word
        };
        let mut data = word.to_le_bytes();
        if sig::MESSAGES[idx].has_trailer {
            data[7] = trailer_crc(&data);
        }
        RawFrame::classic(id, data)
    }
}

#[inline]
fn put(word: u64, spec: &SignalSpec, physical: f64) -> u64 {
    spec.insert(word, spec.to_raw(physical))
}

#[inline]
fn put_bool(word: u64, spec: &SignalSpec, v: bool) -> u64 {
    spec.insert(word, i64::from(v))
}

#[inline]
fn put_int(word: u64, spec: &SignalSpec, v: u64) -> u64 {
    let raw = i64::try_from(v)
        .unwrap_or(i64::MAX)
        .clamp(spec.raw_min, spec.raw_max);
    spec.insert(word, raw)
}

/// The multiplexor value under which `spec` is sent.
fn page(spec: &SignalSpec) -> u64 {
    spec.mux.expect("a multiplexed signal of the DBC")
}

/// Heading in raw units of 0.01 deg, normalised into [0, 360).
fn heading_raw(spec: &SignalSpec, deg: f64) -> i64 {
    if !deg.is_finite() {
        return 0;
    }
    let full_turn = ((360.0 - spec.offset) / spec.factor).round() as i64;
    let raw = (deg.rem_euclid(360.0) / spec.factor).round() as i64;
    // 359.996 rounds up to a full turn, which is 0.
    if raw >= full_turn {
        0
    } else {
        raw.clamp(spec.raw_min, spec.raw_max)
    }
}

/// The payload word of `msg` without the trailer, and its id.
fn pack(msg: &Message) -> (u32, u64) {
    match msg {
        Message::VehicleSpeedPulse(m) => {
            use sig::vehicle_speed_pulse as s;
            let w = put_int(0, &s::PULSE_COUNT, m.pulse_count.into());
            (s::ID, put_bool(w, &s::REVERSE, m.reverse))
        }
        Message::GyroYaw(m) => {
            use sig::gyro_yaw as s;
            let w = put(0, &s::RATE_VOLTAGE, m.rate_voltage_mv);
            (s::ID, put(w, &s::TEMPERATURE, m.temperature_c))
        }
        Message::BeaconInfo(m) => {
            use super::BeaconInfoPage;
            use sig::beacon_info as s;
            let w = put_int(0, &s::BEACON_ID, m.beacon_id.into());
            let w = match m.page {
                // The page numbers are the DBC's multiplexer values (`m0`, `m1`).
                BeaconInfoPage::LatitudeDeg(v) => {
                    put(put_int(w, &s::PAGE, page(&s::LATITUDE)), &s::LATITUDE, v)
                }
                BeaconInfoPage::LongitudeDeg(v) => {
                    put(put_int(w, &s::PAGE, page(&s::LONGITUDE)), &s::LONGITUDE, v)
                }
            };
            (s::ID, w)
        }
        Message::BeaconPassage(m) => {
            use sig::beacon_passage as s;
            let w = put_int(0, &s::BEACON_ID, m.beacon_id.into());
            (s::ID, put(w, &s::DETECTION_DELAY, m.detection_delay_s))
        }
        Message::DrPosition(m) => {
            use sig::dr_position as s;
            let w = put(0, &s::LATITUDE, m.latitude_deg);
            (s::ID, put(w, &s::LONGITUDE, m.longitude_deg))
        }
        Message::DrStatus(m) => {
            use sig::dr_status as s;
            let w = s::HEADING.insert(0, heading_raw(&s::HEADING, m.heading_deg));
            let w = put(w, &s::SPEED, m.speed_mps);
            let w = put(w, &s::ERROR_RADIUS, m.error_radius_m);
            let w = put_int(w, &s::MODE, m.mode.into());
            let w = put_bool(w, &s::STOPPED, m.stopped);
            let w = put_bool(w, &s::ZERO_POINT_VALID, m.zero_point_valid);
            let w = put_bool(w, &s::SENSITIVITY_VALID, m.sensitivity_valid);
            (s::ID, put_bool(w, &s::CORRECTED, m.corrected))
        }
        Message::DrLocal(m) => {
            use sig::dr_local as s;
            let w = put(0, &s::EAST, m.east_m);
            (s::ID, put(w, &s::NORTH, m.north_m))
        }
        Message::DrCalibration(m) => {
            use sig::dr_calibration as s;
            let w = put(0, &s::ZERO_POINT, m.zero_point_mv);
            let w = put(w, &s::SENSITIVITY, m.sensitivity_mv_per_dps);
            (
                s::ID,
                put(w, &s::DISTANCE_PER_PULSE, m.distance_per_pulse_m),
            )
        }
        Message::DrDiag(m) => {
            use sig::dr_diag as s;
            let w = put_int(0, &s::CRC_ERRORS, m.crc_errors.into());
            let w = put_int(w, &s::DLC_ERRORS, m.dlc_errors.into());
            let w = put_int(w, &s::RANGE_ERRORS, m.range_errors.into());
            let w = put_int(w, &s::COUNTER_GAPS, m.counter_gaps.into());
            let w = put_int(w, &s::UNUSABLE_PASSAGES, m.unusable_passages.into());
            let w = put_int(w, &s::REJECTED_FIXES, m.rejected_fixes.into());
            (
                s::ID,
                put(w, &s::DISTANCE_SINCE_FIX, m.distance_since_fix_m),
            )
        }
        Message::DrAccuracy(m) => {
            use sig::dr_accuracy as s;
            let w = put(0, &s::SIGMA_EAST, m.sigma_east_m);
            let w = put(w, &s::SIGMA_NORTH, m.sigma_north_m);
            let w = put(w, &s::CORRELATION, m.correlation);
            (s::ID, put(w, &s::HEADING_SIGMA, m.heading_sigma_deg))
        }
        Message::DrFilter(m) => {
            use sig::dr_filter as s;
            let w = put(0, &s::YAW_BIAS, m.yaw_bias_dps);
            let w = put(w, &s::YAW_SCALE_ERROR, m.yaw_scale_error);
            let w = put(w, &s::ODOMETER_SCALE_ERROR, m.odometer_scale_error);
            (s::ID, put(w, &s::FIX_NIS, m.fix_nis))
        }
    }
}
