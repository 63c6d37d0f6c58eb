//! The bus contract (`dbc/beacon_dr.dbc`): typed messages, alive counter, CRC, validation.
//!
//! OWNER: frames helper. The public types below are the API other modules code against;
//! their fields and names are fixed, the implementation is free.

/// A classic CAN 2.0A frame, independent of any socket library.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RawFrame {
    /// 11-bit identifier (an extended or remote frame is represented with `id > 0x7FF`
    /// by the reader and is rejected as unknown by the decoder).
    pub id: u32,
    /// Data length code (0..=8).
    pub len: u8,
    pub data: [u8; 8],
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
}
