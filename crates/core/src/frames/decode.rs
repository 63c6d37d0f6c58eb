//! Raw frame -> typed message: validation, alive-counter tracking and rejection statistics.

use super::spec::{SignalSpec, sig};
use super::{
    BeaconInfo, BeaconInfoPage, BeaconPassage, DrAccuracy, DrCalibration, DrDiag, DrFilter,
    DrLocal, DrPosition, DrStatus, GyroYaw, Message, RawFrame, VehicleSpeedPulse, message_index,
    trailer_crc,
};

/// Why a frame was rejected. Every rejection is counted in [`RxStats`].
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum FrameError {
    /// Not a message of the DBC (also: extended, remote or error frames, `id > 0x7FF`).
    #[error("unknown CAN id {id:#X}")]
    UnknownId { id: u32 },
    #[error("frame {id:#05X}: DLC {len}, expected 8")]
    Dlc { id: u32, len: u8 },
    /// A CAN FD frame with a contract id: the contract is classic CAN (counted with the
    /// DLC errors: the frame's format is wrong).
    #[error("frame {id:#05X}: a CAN FD frame, the contract's frames are classic CAN")]
    CanFd { id: u32 },
    #[error("frame {id:#05X}: CRC {actual:#04X}, expected {expected:#04X}")]
    Crc { id: u32, expected: u8, actual: u8 },
    /// A signal outside its DBC `[min|max]`, or a multiplexor value without a page
    /// (`signal` is then the multiplexor, `Page`).
    #[error("frame {id:#05X}: signal {signal} out of its physical range")]
    OutOfRange { id: u32, signal: &'static str },
}

/// A frame that passed every check.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decoded {
    pub message: Message,
    /// Frames of this message missed just before this one, from its alive counter:
    /// `(counter - previous - 1) mod 16`. 0 on the first frame of a message after
    /// [`Decoder::new`]/[`Decoder::reset_counters`] and for messages without a counter.
    /// A repeated counter value therefore reads as a gap of 15 (a duplicate and 15 lost
    /// frames look the same on a 4-bit counter; the larger reading is the safe one).
    pub lost: u8,
}

/// What the decoder saw, by outcome. `counter_gaps` counts gap events, `lost_frames` the
/// frames missed in them.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct RxStats {
    pub accepted: u64,
    pub unknown_id: u64,
    pub dlc: u64,
    pub crc: u64,
    pub out_of_range: u64,
    pub counter_gaps: u64,
    pub lost_frames: u64,
}

/// Stateful decoder: validates frames, tracks every message's alive counter, counts.
///
/// Checks, in order: known id, a classic frame (not CAN FD), DLC == 8, CRC (messages with the trailer), every signal
/// within its DBC range, multiplexor value. A rejected frame changes only the statistics,
/// never the alive-counter tracking (so a corrupted frame cannot fake or hide a gap).
#[derive(Debug, Clone, Default)]
pub struct Decoder {
    last_counter: [Option<u8>; super::N_MESSAGES],
    stats: RxStats,
}

impl Decoder {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn decode(&mut self, f: &RawFrame) -> Result<Decoded, FrameError> {
        match decode_checked(f) {
            Ok((message, idx)) => {
                let lost = if sig::MESSAGES[idx].has_trailer {
                    let counter = f.data[6] >> 4;
                    let lost = match self.last_counter[idx] {
                        Some(prev) => counter.wrapping_sub(prev).wrapping_sub(1) & 0x0F,
                        None => 0,
                    };
                    self.last_counter[idx] = Some(counter);
                    lost
                } else {
                    0
                };
                self.stats.accepted += 1;
                if lost > 0 {
                    self.stats.counter_gaps += 1;
                    self.stats.lost_frames += u64::from(lost);
                }
                Ok(Decoded { message, lost })
            }
            Err(e) => {
                let s = &mut self.stats;
                match e {
                    FrameError::UnknownId { .. } => s.unknown_id += 1,
                    FrameError::Dlc { .. } | FrameError::CanFd { .. } => s.dlc += 1,
                    FrameError::Crc { .. } => s.crc += 1,
                    FrameError::OutOfRange { .. } => s.out_of_range += 1,
                }
                Err(e)
            }
        }
    }

    pub fn stats(&self) -> &RxStats {
        &self.stats
    }

    /// Forgets every message's last counter (e.g. after a bus-off or a jump in a replayed log):
    /// the next frame of each message then reports `lost == 0`. Statistics are kept.
    pub fn reset_counters(&mut self) {
        self.last_counter = [None; super::N_MESSAGES];
    }
}

/// Stateless decode with every check but the alive counter, for tools.
pub fn decode_frame(f: &RawFrame) -> Result<Message, FrameError> {
    decode_checked(f).map(|(m, _)| m)
}

/// The typed message and its index in `sig::MESSAGES`.
#[inline]
fn decode_checked(f: &RawFrame) -> Result<(Message, usize), FrameError> {
    let id = f.id;
    let idx = message_index(id).ok_or(FrameError::UnknownId { id })?;
    let spec = &sig::MESSAGES[idx];
    if f.fd {
        return Err(FrameError::CanFd { id });
    }
    if f.len != spec.dlc {
        return Err(FrameError::Dlc { id, len: f.len });
    }
    if spec.has_trailer {
        let expected = trailer_crc(&f.first8());
        if f.data[7] != expected {
            return Err(FrameError::Crc {
                id,
                expected,
                actual: f.data[7],
            });
        }
    }
    let w = u64::from_le_bytes(f.first8());
    Ok((unpack(id, w)?, idx))
}

/// The raw value of `s`, rejected when outside the DBC range.
#[inline(always)]
fn raw(id: u32, w: u64, s: &SignalSpec) -> Result<i64, FrameError> {
    let r = s.extract(w);
    if s.raw_in_range(r) {
        Ok(r)
    } else {
        Err(FrameError::OutOfRange { id, signal: s.name })
    }
}

#[inline(always)]
fn phys(id: u32, w: u64, s: &SignalSpec) -> Result<f64, FrameError> {
    raw(id, w, s).map(|r| s.to_physical(r))
}

#[inline(always)]
fn flag(id: u32, w: u64, s: &SignalSpec) -> Result<bool, FrameError> {
    raw(id, w, s).map(|r| r != 0)
}

/// Narrowing of an already range-checked raw value (the DBC range fits the field type).
#[inline(always)]
fn int<T: TryFrom<i64> + Default>(r: i64) -> T {
    T::try_from(r).unwrap_or_default()
}

fn unpack(id: u32, w: u64) -> Result<Message, FrameError> {
    Ok(match id {
        sig::vehicle_speed_pulse::ID => {
            use sig::vehicle_speed_pulse as s;
            Message::VehicleSpeedPulse(VehicleSpeedPulse {
                pulse_count: int(raw(id, w, &s::PULSE_COUNT)?),
                reverse: flag(id, w, &s::REVERSE)?,
            })
        }
        sig::gyro_yaw::ID => {
            use sig::gyro_yaw as s;
            Message::GyroYaw(GyroYaw {
                rate_voltage_mv: phys(id, w, &s::RATE_VOLTAGE)?,
                temperature_c: phys(id, w, &s::TEMPERATURE)?,
            })
        }
        sig::beacon_info::ID => {
            use sig::beacon_info as s;
            let page_value = raw(id, w, &s::PAGE)?;
            let beacon_id = int(raw(id, w, &s::BEACON_ID)?);
            let page = if Some(page_value as u64) == s::LATITUDE.mux {
                BeaconInfoPage::LatitudeDeg(phys(id, w, &s::LATITUDE)?)
            } else if Some(page_value as u64) == s::LONGITUDE.mux {
                BeaconInfoPage::LongitudeDeg(phys(id, w, &s::LONGITUDE)?)
            } else {
                return Err(FrameError::OutOfRange {
                    id,
                    signal: s::PAGE.name,
                });
            };
            Message::BeaconInfo(BeaconInfo { beacon_id, page })
        }
        sig::beacon_passage::ID => {
            use sig::beacon_passage as s;
            Message::BeaconPassage(BeaconPassage {
                beacon_id: int(raw(id, w, &s::BEACON_ID)?),
                detection_delay_s: phys(id, w, &s::DETECTION_DELAY)?,
            })
        }
        sig::dr_position::ID => {
            use sig::dr_position as s;
            Message::DrPosition(DrPosition {
                latitude_deg: phys(id, w, &s::LATITUDE)?,
                longitude_deg: phys(id, w, &s::LONGITUDE)?,
            })
        }
        sig::dr_status::ID => {
            use sig::dr_status as s;
            Message::DrStatus(DrStatus {
                heading_deg: phys(id, w, &s::HEADING)?,
                speed_mps: phys(id, w, &s::SPEED)?,
                error_radius_m: phys(id, w, &s::ERROR_RADIUS)?,
                mode: int(raw(id, w, &s::MODE)?),
                stopped: flag(id, w, &s::STOPPED)?,
                zero_point_valid: flag(id, w, &s::ZERO_POINT_VALID)?,
                sensitivity_valid: flag(id, w, &s::SENSITIVITY_VALID)?,
                corrected: flag(id, w, &s::CORRECTED)?,
            })
        }
        sig::dr_local::ID => {
            use sig::dr_local as s;
            Message::DrLocal(DrLocal {
                east_m: phys(id, w, &s::EAST)?,
                north_m: phys(id, w, &s::NORTH)?,
            })
        }
        sig::dr_calibration::ID => {
            use sig::dr_calibration as s;
            Message::DrCalibration(DrCalibration {
                zero_point_mv: phys(id, w, &s::ZERO_POINT)?,
                sensitivity_mv_per_dps: phys(id, w, &s::SENSITIVITY)?,
                distance_per_pulse_m: phys(id, w, &s::DISTANCE_PER_PULSE)?,
            })
        }
        sig::dr_diag::ID => {
            use sig::dr_diag as s;
            Message::DrDiag(DrDiag {
                crc_errors: int(raw(id, w, &s::CRC_ERRORS)?),
                dlc_errors: int(raw(id, w, &s::DLC_ERRORS)?),
                range_errors: int(raw(id, w, &s::RANGE_ERRORS)?),
                counter_gaps: int(raw(id, w, &s::COUNTER_GAPS)?),
                unusable_passages: int(raw(id, w, &s::UNUSABLE_PASSAGES)?),
                rejected_fixes: int(raw(id, w, &s::REJECTED_FIXES)?),
                distance_since_fix_m: phys(id, w, &s::DISTANCE_SINCE_FIX)?,
            })
        }
        sig::dr_accuracy::ID => {
            use sig::dr_accuracy as s;
            Message::DrAccuracy(DrAccuracy {
                sigma_east_m: phys(id, w, &s::SIGMA_EAST)?,
                sigma_north_m: phys(id, w, &s::SIGMA_NORTH)?,
                correlation: phys(id, w, &s::CORRELATION)?,
                heading_sigma_deg: phys(id, w, &s::HEADING_SIGMA)?,
            })
        }
        sig::dr_filter::ID => {
            use sig::dr_filter as s;
            Message::DrFilter(DrFilter {
                yaw_bias_dps: phys(id, w, &s::YAW_BIAS)?,
                yaw_scale_error: phys(id, w, &s::YAW_SCALE_ERROR)?,
                odometer_scale_error: phys(id, w, &s::ODOMETER_SCALE_ERROR)?,
                fix_nis: phys(id, w, &s::FIX_NIS)?,
            })
        }
        _ => return Err(FrameError::UnknownId { id }),
    })
}
