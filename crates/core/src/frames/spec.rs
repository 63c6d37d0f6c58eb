//! Signal layouts generated from the DBC, and the bit arithmetic to read and write them.
//!
//! `build.rs` parses `dbc/beacon_dr.dbc` and writes one `SignalSpec` const per signal into
//! [`sig`]; the codec never spells a start bit or a factor itself. All signals of the contract
//! are Intel (little-endian) in an 8-byte frame, so a frame payload is one `u64`
//! (`u64::from_le_bytes`) and a signal is `(word >> start) & mask`.

/// One signal of the DBC, as the codec needs it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SignalSpec {
    pub name: &'static str,
    /// DBC start bit (the least significant bit, Intel order).
    pub start: u8,
    pub len: u8,
    pub signed: bool,
    pub factor: f64,
    pub offset: f64,
    /// Physical range from the DBC `[min|max]`.
    pub min: f64,
    pub max: f64,
    /// The physical range in raw units: a received raw value outside it is rejected.
    pub raw_min: i64,
    pub raw_max: i64,
    /// `Some(page)` for a signal present only when the multiplexor has that value.
    pub mux: Option<u64>,
    pub unit: &'static str,
}

/// One message of the DBC.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MessageSpec {
    pub name: &'static str,
    pub id: u32,
    pub dlc: u8,
    /// `GenMsgCycleTime`; 0 for event messages.
    pub cycle_time_ms: u32,
    /// Carries the shared `Counter` (52|4) / `Crc` (56|8) trailer.
    pub has_trailer: bool,
    pub signals: &'static [SignalSpec],
}

/// Generated from the DBC: `sig::gyro_yaw::TEMPERATURE`, `sig::dr_status::ID`, `sig::MESSAGES`, ...
pub mod sig {
    #![allow(missing_docs)]
    use super::{MessageSpec, SignalSpec};
    include!(concat!(env!("OUT_DIR"), "/signals.rs"));
}

impl SignalSpec {
    #[inline(always)]
    const fn mask(&self) -> u64 {
        if self.len >= 64 {
            u64::MAX
        } else {
            (1u64 << self.len) - 1
        }
    }

    /// The raw (sign-extended when signed) value of this signal in a payload word.
    #[inline(always)]
    pub const fn extract(&self, word: u64) -> i64 {
        let v = (word >> self.start) & self.mask();
        if self.signed && self.len < 64 {
            let shift = 64 - self.len as u32;
            ((v << shift) as i64) >> shift
        } else {
            v as i64
        }
    }

    /// Writes `raw` (two's complement, truncated to the field) into `word`.
    #[inline(always)]
    pub const fn insert(&self, word: u64, raw: i64) -> u64 {
        let m = self.mask();
        (word & !(m << self.start)) | (((raw as u64) & m) << self.start)
    }

    #[inline(always)]
    pub const fn raw_in_range(&self, raw: i64) -> bool {
        raw >= self.raw_min && raw <= self.raw_max
    }

    /// Raw -> physical. For decimal resolutions (0.1, 0.01, 1e-7) this divides by the integer
    /// `1/factor`, which gives the double nearest to the decimal value (98765.43, where
    /// `raw * 0.01` gives 98765.43000000001). It differs from `raw * factor` by at most an ulp.
    /// `spec` is a const at every call site, so the branch and `1/factor` fold away.
    #[inline(always)]
    pub fn to_physical(&self, raw: i64) -> f64 {
        let divisor = (1.0 / self.factor).round();
        if self.factor < 1.0 && divisor * self.factor == 1.0 {
            raw as f64 / divisor + self.offset
        } else {
            raw as f64 * self.factor + self.offset
        }
    }

    /// Physical -> raw: rounded to the signal's resolution and clamped to its DBC range.
    /// NaN encodes as raw 0 (physical 0 for every signal of this contract, all offsets are 0):
    /// a frame must always be sendable, and 0 is the least surprising value on the bus.
    /// Infinities clamp to the range ends.
    #[inline]
    pub fn to_raw(&self, physical: f64) -> i64 {
        if physical.is_nan() {
            return 0_i64.clamp(self.raw_min, self.raw_max);
        }
        // `as i64` saturates for huge values; the clamp then applies the DBC range.
        (((physical - self.offset) / self.factor).round() as i64).clamp(self.raw_min, self.raw_max)
    }

    /// Half a resolution step: the encode/decode error bound inside the range.
    pub fn half_step(&self) -> f64 {
        self.factor.abs() / 2.0
    }
}

#[cfg(test)]
mod tests {
    use super::sig;

    #[test]
    fn generated_constants_carry_the_dbc_numbers() {
        let t = sig::gyro_yaw::TEMPERATURE;
        assert_eq!((t.start, t.len, t.signed, t.factor), (16, 16, true, 0.01));
        assert_eq!((t.raw_min, t.raw_max), (-32768, 32767));
        let h = sig::dr_status::HEADING;
        assert_eq!((h.raw_min, h.raw_max), (0, 35999));
        let lat = sig::beacon_info::LATITUDE;
        assert_eq!(
            (lat.raw_min, lat.raw_max, lat.mux),
            (-900_000_000, 900_000_000, Some(0))
        );
        assert_eq!(sig::MESSAGES.len(), 11);
        assert_eq!(
            (sig::dr_position::HAS_TRAILER, sig::dr_diag::HAS_TRAILER),
            (false, true)
        );
    }

    #[test]
    fn signed_fields_sign_extend_and_insert_truncates() {
        let t = sig::gyro_yaw::TEMPERATURE;
        let w = t.insert(0, -1);
        assert_eq!(w, 0xFFFF << 16);
        assert_eq!(t.extract(w), -1);
        assert_eq!(t.extract(t.insert(u64::MAX, 1234)), 1234);
    }

    #[test]
    fn to_raw_rounds_clamps_and_maps_nan_to_zero() {
        let r = sig::dr_status::ERROR_RADIUS;
        assert_eq!(r.to_raw(12.34), 123);
        assert_eq!(r.to_raw(1e9), 4095);
        assert_eq!(r.to_raw(-5.0), 0);
        assert_eq!(r.to_raw(f64::NAN), 0);
        assert_eq!(
            sig::dr_position::LATITUDE.to_raw(f64::NEG_INFINITY),
            -900_000_000
        );
    }
}
