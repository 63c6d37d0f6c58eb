//! A DBC signal's bits, precomputed: extracting a signal from a frame is a shift and a mask
//! of one 64-bit word, whatever the byte order.
//!
//! A signal is read from an 8-byte window of the payload: bytes 0-7 for every signal of a
//! classic frame (and every signal of an FD frame that lies in them), else the window
//! that starts at the signal's first byte (at most byte 56 of a 64-byte CAN FD frame). The
//! window is read as a little-endian and as a big-endian word. An Intel (`@1`) signal with
//! start bit `s` (its least significant bit) is `(le >> (s - 8 * window)) & mask`. A
//! Motorola (`@0`) signal's start bit is its most significant bit in the DBC's "sawtooth"
//! numbering (byte `s / 8`, bit `s % 8` of that byte, bit 7 the byte's MSB); in the
//! big-endian word that bit is at `56 - 8 * (s / 8 - window) + s % 8`, and the signal's
//! least significant bit `len - 1` below it, so it is `(be >> shift) & mask` too. A
//! signal that spans more than 8 bytes is refused.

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

/// Largest payload a signal can be in (bytes): a CAN FD frame's.
pub const MAX_PAYLOAD_BYTES: u64 = 64;

/// One signal's position in the payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BitField {
    /// First byte of the 8-byte window the signal is read from (0 for a classic frame).
    pub window: u8,
    /// Right shift of the window's word that puts the signal's LSB at bit 0.
    pub shift: u8,
    /// Width in bits, 1..=64.
    pub len: u8,
    /// Motorola (`@0`): read from the big-endian word.
    pub big_endian: bool,
    pub kind: RawKind,
    /// Payload bytes the frame must have for the signal to be present.
    pub bytes: u8,
}

/// The payload a [`BitField`] reads from: a frame's data bytes (bytes past the frame's
/// length read as zero; the caller checks the length first).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Words<'a> {
    data: &'a [u8],
}

impl<'a> Words<'a> {
    #[inline(always)]
    pub fn new(data: &'a [u8]) -> Self {
        Self { data }
    }

    /// The 8 bytes from `at` (zero beyond the data).
    #[inline(always)]
    fn window(&self, at: usize) -> [u8; 8] {
        match self.data.get(at..).and_then(<[u8]>::first_chunk::<8>) {
            Some(w) => *w,
            None => {
                let mut w = [0u8; 8];
                if let Some(rest) = self.data.get(at..) {
                    w[..rest.len()].copy_from_slice(rest);
                }
                w
            }
        }
    }
}

impl BitField {
    /// The field of a DBC signal `start|len@order`, or why it cannot be read from a frame
    /// of at most 64 bytes.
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
        if start >= 8 * MAX_PAYLOAD_BYTES {
            return Err(format!(
                "start bit {start} is beyond the 64 bytes of a CAN FD frame"
            ));
        }
        let first = start / 8;
        // the byte of the signal's other end: an Intel signal runs up from its LSB, a
        // Motorola one down from its MSB into the following bytes
        let last = if big_endian {
            first + (len - 1 + 7 - start % 8) / 8
        } else {
            (start + len - 1) / 8
        };
        if last >= MAX_PAYLOAD_BYTES {
            return Err(format!(
                "a {} signal of {len} bits from start bit {start} runs past byte 63",
                if big_endian { "Motorola" } else { "Intel" }
            ));
        }
        if last - first >= 8 {
            return Err(format!(
                "a signal of {len} bits from start bit {start} spans more than 8 bytes"
            ));
        }
        // bytes 0-7 if the signal lies in them, else the 8 bytes from its first byte (held
        // within the 64): with the checks above the signal lies in the window either way
        let window = if last < 8 {
            0
        } else {
            first.min(MAX_PAYLOAD_BYTES - 8)
        };
        let shift = if big_endian {
            // the MSB's bit in the window's big-endian word, the LSB `len - 1` below it
            56 + start % 8 - 8 * (first - window) + 1 - len
        } else {
            start - 8 * window
        };
        let bytes = last + 1;
        Ok(Self {
            window: window as u8,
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
        let bytes = w.window(usize::from(self.window));
        let word = if self.big_endian {
            u64::from_be_bytes(bytes)
        } else {
            u64::from_le_bytes(bytes)
        };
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

    /// Writes `bits` (truncated to the field) into `data` (for tests and tools). A window
    /// that runs past the end of `data` is written where it overlaps it.
    ///
    /// # Panics
    /// If `data` is shorter than the field's `bytes`.
    pub fn insert(&self, data: &mut [u8], bits: u64) {
        assert!(
            data.len() >= usize::from(self.bytes),
            "a payload of {} bytes has no room for a field that needs {}",
            data.len(),
            self.bytes
        );
        let m = self.mask();
        let at = usize::from(self.window);
        let end = (at + 8).min(data.len());
        let win = Words::new(data).window(at);
        let w = if self.big_endian {
            u64::from_be_bytes(win)
        } else {
            u64::from_le_bytes(win)
        };
        let w = (w & !(m << self.shift)) | ((bits & m) << self.shift);
        let win = if self.big_endian {
            w.to_be_bytes()
        } else {
            w.to_le_bytes()
        };
        data[at..end].copy_from_slice(&win[..end - at]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn intel_fields_are_shift_and_mask_of_the_little_endian_word() {
        let f = BitField::new(4, 12, false, RawKind::Unsigned).unwrap();
        assert_eq!(f.bytes, 2);
        assert_eq!(f.bits(Words::new(&[0xA0, 0xCB, 0, 0, 0, 0, 0, 0])), 0xCBA);
        let s = BitField::new(8, 8, false, RawKind::Signed).unwrap();
        assert_eq!(s.raw(Words::new(&[0, 0xFF, 0, 0, 0, 0, 0, 0])), -1);
        assert_eq!(s.value(Words::new(&[0, 0x80, 0, 0, 0, 0, 0, 0])), -128.0);
    }

    #[test]
    fn motorola_fields_follow_the_sawtooth_numbering() {
        // Toyota KINEMATICS YAW_RATE 1|10@0+: byte 0 bits 1..0 then byte 1
        let f = BitField::new(1, 10, true, RawKind::Unsigned).unwrap();
        assert_eq!((f.shift, f.bytes), (48, 2));
        assert_eq!(f.bits(Words::new(&[0x02, 0x01, 0, 0, 0, 0, 0, 0])), 0x201);
        // Toyota SPEED ENCODER 39|8@0+: exactly byte 4
        let e = BitField::new(39, 8, true, RawKind::Unsigned).unwrap();
        assert_eq!(e.bits(Words::new(&[0, 0, 0, 0, 0xC7, 0, 0, 0])), 0xC7);
        assert_eq!(e.bytes, 5);
        // STEER_ANGLE 3|12@0-: byte 0 bits 3..0, byte 1; signed
        let s = BitField::new(3, 12, true, RawKind::Signed).unwrap();
        assert_eq!(s.raw(Words::new(&[0x0F, 0xFE, 0, 0, 0, 0, 0, 0])), -2);
        // a single bit in the middle of a byte
        let b = BitField::new(13, 1, true, RawKind::Unsigned).unwrap();
        assert_eq!(b.bits(Words::new(&[0, 0b0010_0000, 0, 0, 0, 0, 0, 0])), 1);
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
        assert!(BitField::new(3, 12, true, RawKind::Unsigned).is_ok());
        // beyond 64 bytes, or spanning more than 8
        assert!(BitField::new(512, 1, false, RawKind::Unsigned).is_err());
        assert!(BitField::new(500, 16, false, RawKind::Unsigned).is_err());
        assert!(BitField::new(4, 64, false, RawKind::Unsigned).is_err());
        // Motorola from byte 63 bit 0 has one bit left
        assert!(BitField::new(504, 2, true, RawKind::Unsigned).is_err());
        assert!(BitField::new(0, 0, false, RawKind::Unsigned).is_err());
        assert!(BitField::new(0, 16, false, RawKind::Float32).is_err());
        // past byte 7: a field of an FD frame, which a classic message's size refuses
        // (`DbcFile`)
        assert_eq!(
            BitField::new(60, 8, false, RawKind::Unsigned)
                .unwrap()
                .bytes,
            9
        );
        assert_eq!(
            BitField::new(56, 2, true, RawKind::Unsigned).unwrap().bytes,
            9
        );
    }

    /// Every field a DBC can name in 64 bytes, against the DBC's definition bit by bit: an
    /// Intel signal's bit `i` is payload bit `start + i` (byte `k / 8`, bit `k % 8`); a
    /// Motorola signal runs from its MSB at `start` down each byte and on into bit 7 of
    /// the next.
    #[test]
    fn every_field_reads_the_bits_the_dbc_defines() {
        let mut d = [0u8; 64];
        let mut x = 0x9E37_79B9_7F4A_7C15u64;
        for b in d.iter_mut() {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            *b = x as u8;
        }
        let bit = |k: u64| u64::from(d[(k / 8) as usize] >> (k % 8)) & 1;
        let (mut read, mut refused) = (0, 0);
        for big_endian in [false, true] {
            for start in 0..512u64 {
                for len in 1..=64u64 {
                    // the payload bits from the LSB up, or None past byte 63
                    let positions: Option<Vec<u64>> = if big_endian {
                        let mut p = vec![start];
                        for _ in 1..len {
                            let k = *p.last().unwrap();
                            p.push(if k % 8 == 0 { k + 15 } else { k - 1 });
                        }
                        p.reverse();
                        p.iter().all(|&k| k < 512).then_some(p)
                    } else {
                        (start + len <= 512).then(|| (start..start + len).collect())
                    };
                    let spans = positions.as_ref().map(|p| {
                        let (lo, hi) = (p.iter().min().unwrap() / 8, p.iter().max().unwrap() / 8);
                        (hi - lo + 1, hi + 1)
                    });
                    match (
                        BitField::new(start, len, big_endian, RawKind::Unsigned),
                        spans,
                    ) {
                        (Ok(f), Some((span, bytes))) => {
                            assert!(span <= 8, "{start}|{len}@{big_endian} spans {span} bytes");
                            assert_eq!(u64::from(f.bytes), bytes, "{start}|{len}@{big_endian}");
                            let want = positions
                                .unwrap()
                                .iter()
                                .enumerate()
                                .fold(0u64, |v, (i, &k)| v | (bit(k) << i));
                            assert_eq!(f.bits(Words::new(&d)), want, "{start}|{len}@{big_endian}");
                            read += 1;
                        }
                        (Err(_), None) => refused += 1,
                        (Err(_), Some((span, _))) => {
                            assert!(span > 8, "{start}|{len}@{big_endian} refused");
                            refused += 1;
                        }
                        (Ok(_), None) => panic!("{start}|{len}@{big_endian} runs past byte 63"),
                    }
                }
            }
        }
        assert_eq!(read + refused, 2 * 512 * 64);
        assert!(read > 40_000, "{read} fields read");
    }

    #[test]
    fn fd_fields_are_read_from_the_window_at_their_first_byte() {
        let mut d = [0u8; 64];
        for (i, b) in d.iter_mut().enumerate() {
            *b = i as u8;
        }
        // Intel 16 bits at byte 20: bytes 20, 21
        let f = BitField::new(160, 16, false, RawKind::Unsigned).unwrap();
        assert_eq!((f.window, f.shift, f.bytes), (20, 0, 22));
        assert_eq!(f.bits(Words::new(&d)), 0x1514);
        // Motorola 16 bits, MSB at byte 30 bit 7: bytes 30, 31
        let m = BitField::new(247, 16, true, RawKind::Unsigned).unwrap();
        assert_eq!((m.window, m.bytes), (30, 32));
        assert_eq!(m.bits(Words::new(&d)), 0x1E1F);
        // the last byte of a 64-byte frame
        let l = BitField::new(504, 8, false, RawKind::Unsigned).unwrap();
        assert_eq!((l.window, l.bytes), (56, 64));
        assert_eq!(l.bits(Words::new(&d)), 63);
        // a classic field reads the same from an 8-byte payload as from the full 64
        let c = BitField::new(39, 8, true, RawKind::Unsigned).unwrap();
        assert_eq!(c.window, 0);
        assert_eq!(c.bits(Words::new(&d[..8])), c.bits(Words::new(&d)));
        // insert is the inverse of bits in a window too
        for f in [f, m, l] {
            let mut e = [0xA5u8; 64];
            f.insert(&mut e, 0x0BCD);
            assert_eq!(f.bits(Words::new(&e)), 0x0BCD & f.max_bits());
        }
        // a payload shorter than the window reads zeros past its end, and is written
        // where the window overlaps it
        assert_eq!(f.bits(Words::new(&d[..21])), 0x14);
        let mut short = [0u8; 24];
        f.insert(&mut short, 0xBEEF);
        assert_eq!(f.bits(Words::new(&short)), 0xBEEF);
        assert_eq!(&short[20..22], &[0xEF, 0xBE]);
    }

    #[test]
    fn floats_read_their_bit_pattern() {
        let f = BitField::new(0, 32, false, RawKind::Float32).unwrap();
        let mut d = [0u8; 8];
        d[..4].copy_from_slice(&1.5f32.to_le_bytes());
        assert_eq!(f.value(Words::new(&d)), 1.5);
    }
}
