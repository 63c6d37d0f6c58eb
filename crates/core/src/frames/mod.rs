//! The bus contract (`dbc/beacon_dr.dbc`): typed messages, alive counter, CRC, validation.
//!
//! OWNER: frames helper. The public types below are the API other modules code against;
//! their fields and names are fixed, the implementation is free.
//!
//! How the DBC and the code are kept equal: `build.rs` parses the DBC with `can-dbc` and
//! generates one [`SignalSpec`] const per signal ([`sig`]); [`Encoder`] and [`Decoder`]
//! map the typed messages below onto those constants and never spell a bit position or a
//! factor themselves. `tests/frames_dbc.rs` compares the DBC with the contract's tables, and
//! `tests/cantools_crosscheck.rs` with an independent DBC implementation (Python cantools).
//!
//! - [`Encoder::encode`]: typed message -> frame, fills `Counter` and `Crc`.
//! - [`Decoder::decode`]: frame -> typed message + frames lost before it, or a [`FrameError`];
//!   counts everything in [`RxStats`].
//! - [`decode_frame`]: the same checks without counter tracking, for tools.

mod decode;
mod encode;
mod spec;

pub use decode::{Decoded, Decoder, FrameError, RxStats, decode_frame};
pub use encode::Encoder;
pub use spec::{MessageSpec, SignalSpec, sig};

/// CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF, not reflected), table driven.
const CRC8: crc::Crc<u8> = crc::Crc::<u8>::new(&crc::CRC_8_SAE_J1850);

/// The trailer CRC of the contract, computed over `bytes` (a frame's bytes 0..6).
#[inline]
pub fn crc8(bytes: &[u8]) -> u8 {
    CRC8.checksum(bytes)
}

/// Slice-by-7 tables for the trailer CRC, built at compile time with the `crc` crate.
/// The CRC is affine in the message: `crc(m) = crc(0) ^ T[0][m0] ^ ... ^ T[6][m6]` with
/// `T[i][b] = crc(b at position i, zeros elsewhere) ^ crc(0)`. Seven independent lookups
/// instead of a chain of seven dependent ones: the CRC was 3/4 of the decode cost.
static TRAILER_CRC: ([[u8; 256]; 7], u8) = {
    let zero = CRC8.checksum(&[0u8; 7]);
    let mut t = [[0u8; 256]; 7];
    let mut i = 0;
    while i < 7 {
        let mut b = 0;
        while b < 256 {
            let mut m = [0u8; 7];
            m[i] = b as u8;
            t[i][b] = CRC8.checksum(&m) ^ zero;
            b += 1;
        }
        i += 1;
    }
    (t, zero)
};

/// `crc8(&data[..7])`, fast: the CRC a frame's byte 7 must hold.
#[inline]
pub fn trailer_crc(data: &[u8; 8]) -> u8 {
    let (t, zero) = &TRAILER_CRC;
    zero ^ t[0][usize::from(data[0])]
        ^ t[1][usize::from(data[1])]
        ^ t[2][usize::from(data[2])]
        ^ t[3][usize::from(data[3])]
        ^ t[4][usize::from(data[4])]
        ^ t[5][usize::from(data[5])]
        ^ t[6][usize::from(data[6])]
}

/// Position of `id` in [`sig::MESSAGES`], evaluated at compile time: a contract id missing
/// from the DBC fails the build.
const fn index_of(id: u32) -> usize {
    let mut i = 0;
    while i < sig::MESSAGES.len() {
        if sig::MESSAGES[i].id == id {
            return i;
        }
        i += 1;
    }
    panic!("a contract message id is missing from dbc/beacon_dr.dbc");
}

pub(crate) const N_MESSAGES: usize = 11;
const _: () = assert!(
    sig::MESSAGES.len() == N_MESSAGES,
    "the DBC must have exactly 11 messages"
);

/// Index of a known 11-bit id into [`sig::MESSAGES`] (and the codec's per-message state).
#[inline]
pub(crate) fn message_index(id: u32) -> Option<usize> {
    const I: [usize; N_MESSAGES] = [
        index_of(ID_VEHICLE_SPEED_PULSE),
        index_of(ID_GYRO_YAW),
        index_of(ID_BEACON_INFO),
        index_of(ID_BEACON_PASSAGE),
        index_of(ID_DR_POSITION),
        index_of(ID_DR_STATUS),
        index_of(ID_DR_LOCAL),
        index_of(ID_DR_CALIBRATION),
        index_of(ID_DR_DIAG),
        index_of(ID_DR_ACCURACY),
        index_of(ID_DR_FILTER),
    ];
    Some(match id {
        ID_VEHICLE_SPEED_PULSE => I[0],
        ID_GYRO_YAW => I[1],
        ID_BEACON_INFO => I[2],
        ID_BEACON_PASSAGE => I[3],
        ID_DR_POSITION => I[4],
        ID_DR_STATUS => I[5],
        ID_DR_LOCAL => I[6],
        ID_DR_CALIBRATION => I[7],
        ID_DR_DIAG => I[8],
        ID_DR_ACCURACY => I[9],
        ID_DR_FILTER => I[10],
        _ => return None,
    })
}

impl RawFrame {
    /// A classic frame from up to 8 payload bytes (longer input is truncated to 8).
    pub fn new(id: u32, payload: &[u8]) -> Self {
        Self::with_payload(id, payload, false)
    }

    /// A classic frame of 8 bytes.
    pub fn classic(id: u32, data: [u8; 8]) -> Self {
        Self::new(id, &data)
    }

    /// A CAN FD frame from up to 64 payload bytes (longer input is truncated to 64).
    pub fn fd(id: u32, payload: &[u8]) -> Self {
        Self::with_payload(id, payload, true)
    }

    /// The most payload bytes a frame of this kind has: 64 for CAN FD, 8 for classic.
    pub const fn capacity(fd: bool) -> usize {
        if fd { MAX_FD_LEN } else { 8 }
    }

    fn with_payload(id: u32, payload: &[u8], fd: bool) -> Self {
        let n = payload.len().min(Self::capacity(fd));
        let mut data = [0u8; MAX_FD_LEN];
        data[..n].copy_from_slice(&payload[..n]);
        Self {
            id,
            len: n as u8,
            fd,
            data,
        }
    }

    /// The `len` payload bytes (capped at 8 for a classic frame, 64 for FD).
    pub fn payload(&self) -> &[u8] {
        &self.data[..usize::from(self.len).min(Self::capacity(self.fd))]
    }

    /// The first 8 payload bytes (a classic frame's whole data field).
    #[inline(always)]
    pub fn first8(&self) -> [u8; 8] {
        let mut d = [0u8; 8];
        d.copy_from_slice(&self.data[..8]);
        d
    }
}

impl Message {
    /// The CAN id this message is sent with.
    pub fn id(&self) -> u32 {
        match self {
            Message::VehicleSpeedPulse(_) => ID_VEHICLE_SPEED_PULSE,
            Message::GyroYaw(_) => ID_GYRO_YAW,
            Message::BeaconInfo(_) => ID_BEACON_INFO,
            Message::BeaconPassage(_) => ID_BEACON_PASSAGE,
            Message::DrPosition(_) => ID_DR_POSITION,
            Message::DrStatus(_) => ID_DR_STATUS,
            Message::DrLocal(_) => ID_DR_LOCAL,
            Message::DrCalibration(_) => ID_DR_CALIBRATION,
            Message::DrDiag(_) => ID_DR_DIAG,
            Message::DrAccuracy(_) => ID_DR_ACCURACY,
            Message::DrFilter(_) => ID_DR_FILTER,
        }
    }

    /// The DBC name of this message (`"GYRO_YAW"`, ...).
    pub fn name(&self) -> &'static str {
        // Every variant's id is in the DBC (checked at compile time by `index_of`).
        message_index(self.id()).map_or("?", |i| sig::MESSAGES[i].name)
    }
}

#[cfg(test)]
mod tests;

/// Largest CAN FD payload (bytes).
pub const MAX_FD_LEN: usize = 64;

/// A CAN frame, independent of any socket library: classic (up to 8 data bytes) or CAN FD
/// (up to 64). The contract's frames are classic; a car's own buses may carry FD frames,
/// which only a vehicle mapping reads (the contract decoder refuses them).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RawFrame {
    /// 11-bit identifier (an extended or remote frame is represented with `id > 0x7FF`
    /// by the reader and is rejected as unknown by the decoder).
    pub id: u32,
    /// Payload length in bytes: a classic frame's data length code (0..=8), or an FD
    /// frame's length (0..=8, 12, 16, 20, 24, 32, 48, 64).
    pub len: u8,
    /// A CAN FD frame.
    pub fd: bool,
    /// The payload; bytes beyond `len` are zero.
    pub data: [u8; MAX_FD_LEN],
}

pub const ID_VEHICLE_SPEED_PULSE: u32 = 0x120;
pub const ID_GYRO_YAW: u32 = 0x121;
pub const ID_BEACON_INFO: u32 = 0x130;
pub const ID_BEACON_PASSAGE: u32 = 0x131;
pub const ID_DR_POSITION: u32 = 0x300;
pub const ID_DR_STATUS: u32 = 0x301;
pub const ID_DR_LOCAL: u32 = 0x302;
pub const ID_DR_CALIBRATION: u32 = 0x303;
pub const ID_DR_DIAG: u32 = 0x304;
pub const ID_DR_ACCURACY: u32 = 0x305;
pub const ID_DR_FILTER: u32 = 0x306;

/// 0x120, every 20 ms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleSpeedPulse {
    /// Cumulative pulse count, wraps 65535 -> 0.
    pub pulse_count: u16,
    pub reverse: bool,
}

/// 0x121, every 10 ms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GyroYaw {
    pub rate_voltage_mv: f64,
    pub temperature_c: f64,
}

/// 0x130 page payload (the multiplexer).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BeaconInfoPage {
    LatitudeDeg(f64),
    LongitudeDeg(f64),
}

/// 0x130, while in the communication area.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BeaconInfo {
    pub beacon_id: u16,
    pub page: BeaconInfoPage,
}

/// 0x131, at the IR cut-off directly below the roadside unit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BeaconPassage {
    pub beacon_id: u16,
    pub detection_delay_s: f64,
}

/// 0x300.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DrPosition {
    pub latitude_deg: f64,
    pub longitude_deg: f64,
}

/// 0x301.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DrStatus {
    pub heading_deg: f64,
    pub speed_mps: f64,
    pub error_radius_m: f64,
    /// 0 no position, 1 one beacon, 2 heading aligned, 3 aligned + sensitivity calibrated.
    pub mode: u8,
    pub stopped: bool,
    pub zero_point_valid: bool,
    pub sensitivity_valid: bool,
    pub corrected: bool,
}

/// 0x302.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DrLocal {
    pub east_m: f64,
    pub north_m: f64,
}

/// 0x303, every 1 s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DrCalibration {
    pub zero_point_mv: f64,
    pub sensitivity_mv_per_dps: f64,
    pub distance_per_pulse_m: f64,
}

/// 0x304, every 1 s and with the burst after a fix. Counters saturate at their field's maximum.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DrDiag {
    pub crc_errors: u32,
    pub dlc_errors: u32,
    pub range_errors: u32,
    pub counter_gaps: u32,
    pub unusable_passages: u32,
    pub rejected_fixes: u32,
    pub distance_since_fix_m: f64,
}

/// 0x305, with DR_STATUS: the position and heading uncertainty (1 sigma).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DrAccuracy {
    pub sigma_east_m: f64,
    pub sigma_north_m: f64,
    pub correlation: f64,
    pub heading_sigma_deg: f64,
}

/// 0x306, every 1 s and with the burst after a fix: the estimator's sensor calibration.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DrFilter {
    pub yaw_bias_dps: f64,
    pub yaw_scale_error: f64,
    pub odometer_scale_error: f64,
    pub fix_nis: f64,
}

/// Any message of the contract.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Message {
    VehicleSpeedPulse(VehicleSpeedPulse),
    GyroYaw(GyroYaw),
    BeaconInfo(BeaconInfo),
    BeaconPassage(BeaconPassage),
    DrPosition(DrPosition),
    DrStatus(DrStatus),
    DrLocal(DrLocal),
    DrCalibration(DrCalibration),
    DrDiag(DrDiag),
    DrAccuracy(DrAccuracy),
    DrFilter(DrFilter),
}
