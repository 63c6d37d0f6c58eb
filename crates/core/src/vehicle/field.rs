//! A DBC signal's bits, precomputed: extracting a signal from a frame is a shift and a mask
//! of one 64-bit word, whatever the byte order.
//!
//! A frame's payload is read as two words, little-endian (`u64::from_le_bytes`) and
//! big-endian (`u64::from_be_bytes`). An Intel (`@1`) signal with start bit `s` (its least
//! significant bit) is `(le >> s) & mask`. A Motorola (`@0`) signal's start bit is its most
//! significant bit in the DBC's "sawtooth" numbering (byte `s / 8`, bit `s % 8` of that
//! byte, bit 7 the byte's MSB); in the big-endian word that bit is at
//! `56 - 8 * (s / 8) + s % 8`, and the signal's least significant bit `len - 1` below it, so
//! it is `(be >> shift) & mask` too. Both words cost one byte swap at most per frame.

/// How the raw bits are read as a number.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RawKind {
    Unsigned,
    /// Two's complement, sign-extended from the field's width.
    Signed,
    /// IEEE 754 single precision (`SIG_VALTYPE_ ... : 1`), 32 bits.
    Float32,
    /// IEEE 754 double precision (`SIG_VALTYPE_ ... : 2`), 64 bits.
    Float64,
}

/// One signal's position in the payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BitField {
    /// Right shift of the word that puts the signal's LSB at bit 0.
    pub shift: u8,
    /// Width in bits, 1..=64.
    pub len: u8,
    /// Motorola (`@0`): read from the big-endian word.
    pub big_endian: bool,
    pub kind: RawKind,
    /// Payload bytes the frame must have for the signal to be present.
    pub bytes: u8,
}

/// The two views of a payload a [`BitField`] reads from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Words {
    pub le: u64,
    pub be: u64,
}

impl Words {
    #[inline(always)]
    pub fn new(data: &[u8; 8]) -> Self {
        Self {
            le: u64::from_le_bytes(*data),
            be: u64::from_be_bytes(*data),
        }
    }
}

impl BitField {
    /// The field of a DBC signal `start|len@order`, or why it cannot be read from a classic
    /// (8-byte) frame.
    pub fn new(start: u64, len: u64, big_endian: bool, kind: RawKind) -> Result<Self, String> {
        if len == 0 || len > 64 {
            return Err(format!("length {len} is not 1..64 bits"));
        }
        match kind {
            RawKind::Float32 if len != 32 => {
                return Err(format!("a 32-bit float signal has {len} bits"));
            }
            RawKind::Float64 if len != 64 => {
                return Err(format!("a 64-bit float signal has {len} bits"));
            }
            _ => {}
        }
        if start > 63 {
            return Err(format!(
                "start bit {start} is beyond the 8 bytes of a classic CAN frame"
            ));
        }
        let (shift, bytes) = if big_endian {
            let msb = 56 - 8 * (start / 8) + start % 8;
            if len > msb + 1 {
                return Err(format!(
                    "a Motorola signal of {len} bits from start bit {start} runs past byte 7"
                ));
            }
            let lsb = msb + 1 - len;
            // the LSB's byte counted from byte 0
            (lsb, (63 - lsb) / 8 + 1)
        } else {
            if start + len > 64 {
                return Err(format!(
                    "an Intel signal of {len} bits from start bit {start} runs past byte 7"
                ));
            }
            (start, (start + len - 1) / 8 + 1)
        };
        Ok(Self {
            shift: shift as u8,
            len: len as u8,
            big_endian,
            kind,
            bytes: bytes as u8,
        })
    }

    #[inline(always)]
    fn mask(&self) -> u64 {
        if self.len >= 64 {
            u64::MAX
        } else {
            (1u64 << self.len) - 1
        }
    }

    /// The field's bits, right-aligned (no sign extension).
    #[inline(always)]
    pub fn bits(&self, w: Words) -> u64 {
        let word = if self.big_endian { w.be } else { w.le };
        (word >> self.shift) & self.mask()
    }

    /// The raw value as an integer: sign-extended for signed fields, the bit pattern for
    /// floats (use [`BitField::value`] for those).
    #[inline(always)]
    pub fn raw(&self, w: Words) -> i128 {
        let v = self.bits(w);
        match self.kind {
            RawKind::Signed if self.len < 64 => {
                let s = 64 - u32::from(self.len);
                i128::from(((v << s) as i64) >> s)
            }
            RawKind::Signed => i128::from(v as i64),
            _ => i128::from(v),
        }
    }

    /// The raw value as a number (before the DBC's factor and offset). Floats may be NaN
    /// or infinite: the caller checks.
    #[inline(always)]
    pub fn value(&self, w: Words) -> f64 {
        let v = self.bits(w);
        match self.kind {
            RawKind::Unsigned => v as f64,
            RawKind::Signed if self.len < 64 => {
                let s = 64 - u32::from(self.len);
                (((v << s) as i64) >> s) as f64
            }
            RawKind::Signed => (v as i64) as f64,
            RawKind::Float32 => f64::from(f32::from_bits(v as u32)),
            RawKind::Float64 => f64::from_bits(v),
        }
    }

    /// Largest raw value of the field (for tests and edge cases).
    pub fn max_bits(&self) -> u64 {
        self.mask()
    }

    /// Writes `bits` (truncated to the field) into `data` (for tests and tools).
    pub fn insert(&self, data: &mut [u8; 8], bits: u64) {
        let m = self.mask();
        if self.big_endian {
            let w = u64::from_be_bytes(*data);
            let w = (w & !(m << self.shift)) | ((bits & m) << self.shift);
            *data = w.to_be_bytes();
        } else {
            let w = u64::from_le_bytes(*data);
            let w = (w & !(m << self.shift)) | ((bits & m) << self.shift);
            *data = w.to_le_bytes();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn words(d: [u8; 8]) -> Words {
        Words::new(&d)
    }

    #[test]
    fn intel_fields_are_shift_and_mask_of_the_little_endian_word() {
        let f = BitField::new(4, 12, false, RawKind::Unsigned).unwrap();
        assert_eq!(f.bytes, 2);
        assert_eq!(f.bits(words([0xA0, 0xCB, 0, 0, 0, 0, 0, 0])), 0xCBA);
        let s = BitField::new(8, 8, false, RawKind::Signed).unwrap();
        assert_eq!(s.raw(words([0, 0xFF, 0, 0, 0, 0, 0, 0])), -1);
        assert_eq!(s.value(words([0, 0x80, 0, 0, 0, 0, 0, 0])), -128.0);
    }

    #[test]
    fn motorola_fields_follow_the_sawtooth_numbering() {
        // Toyota KINEMATICS YAW_RATE 1|10@0+: byte 0 bits 1..0 then byte 1
        let f = BitField::new(1, 10, true, RawKind::Unsigned).unwrap();
        assert_eq!((f.shift, f.bytes), (48, 2));
        assert_eq!(f.bits(words([0x02, 0x01, 0, 0, 0, 0, 0, 0])), 0x201);
        // Toyota SPEED ENCODER 39|8@0+: exactly byte 4
        let e = BitField::new(39, 8, true, RawKind::Unsigned).unwrap();
        assert_eq!(e.bits(words([0, 0, 0, 0, 0xC7, 0, 0, 0])), 0xC7);
        assert_eq!(e.bytes, 5);
        // STEER_ANGLE 3|12@0-: byte 0 bits 3..0, byte 1; signed
        let s = BitField::new(3, 12, true, RawKind::Signed).unwrap();
        assert_eq!(s.raw(words([0x0F, 0xFE, 0, 0, 0, 0, 0, 0])), -2);
        // a single bit in the middle of a byte
        let b = BitField::new(13, 1, true, RawKind::Unsigned).unwrap();
        assert_eq!(b.bits(words([0, 0b0010_0000, 0, 0, 0, 0, 0, 0])), 1);
    }

    #[test]
    fn insert_is_the_inverse_of_bits() {
        for &(start, len, be) in &[(1, 10, true), (39, 8, true), (7, 64, true), (0, 64, false)] {
            let f = BitField::new(start, len, be, RawKind::Unsigned).unwrap();
            let mut d = [0x5Au8; 8];
            f.insert(&mut d, 0x1234_5678_9ABC_DEF0);
            assert_eq!(f.bits(Words::new(&d)), 0x1234_5678_9ABC_DEF0 & f.max_bits());
        }
    }

    #[test]
    fn fields_outside_the_frame_are_refused() {
        assert!(BitField::new(60, 8, false, RawKind::Unsigned).is_err());
        assert!(BitField::new(3, 12, true, RawKind::Unsigned).is_ok());
        // Motorola from byte 7 bit 0 has one bit left
        assert!(BitField::new(56, 2, true, RawKind::Unsigned).is_err());
        assert!(BitField::new(64, 1, false, RawKind::Unsigned).is_err());
        assert!(BitField::new(0, 0, false, RawKind::Unsigned).is_err());
        assert!(BitField::new(0, 16, false, RawKind::Float32).is_err());
    }

    #[test]
    fn floats_read_their_bit_pattern() {
        let f = BitField::new(0, 32, false, RawKind::Float32).unwrap();
        let mut d = [0u8; 8];
        d[..4].copy_from_slice(&1.5f32.to_le_bytes());
        assert_eq!(f.value(Words::new(&d)), 1.5);
    }
}
