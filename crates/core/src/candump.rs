//! Streaming read/write of the `candump -l` / `candump -L` log format.
//! OWNER: frames helper.
//!
//! A line is `(1700000000.000500) can0 121#8561980800000087`: timestamp in seconds,
//! interface, id in hex (3 digits standard, 8 digits extended), `#`, payload in hex.
//!
//! [`Reader`] accepts, beyond what `candump -l` writes:
//! - any number of fractional digits (fewer are padded, more are truncated to microseconds),
//!   a timestamp without fraction, and a leading `-`;
//! - remote frames `123#R` / `123#R4` (id with [`CAN_RTR_FLAG`], zero payload, len from the
//!   digit) and extended ids `12345678#..` (id with [`CAN_EFF_FLAG`]); both are > 0x7FF, so the
//!   frame decoder rejects them as unknown ids and counts them;
//! - `.` between payload bytes, a classic `_<len8_dlc>` suffix (ignored), trailing fields
//!   after the frame (`candump -x` appends ` R`/` T`), `\r\n` line ends;
//! - blank lines and lines starting with `#` (comments) are skipped without counting.
//!
//! CAN FD lines (`123##1<up to 64 bytes>`, the flags digit not kept) are FD frames
//! ([`RawFrame::fd`]): a car's own bus may carry them and a vehicle mapping reads them; the
//! contract decoder refuses them. A payload longer than 64 bytes or of a length no FD
//! frame has is a malformed line.
//!
//! Plain `candump` output (what `candump can0` prints on a terminal, no `-l`:
//! `  can0  121   [8]  85 61 98 08 00 00 00 87`) is tried only for a line that is not in the
//! log format, so it costs the log format nothing. With timestamps (`candump -ta` absolute,
//! `-tz` since the start) it is read like the log format ([`Reader::plain_lines`] counts
//! such lines; also `-x` direction columns, `-a` ASCII, remote requests). Without them
//! ([`ParseError::PlainWithoutTime`]) or with local dates (`-tA`,
//! [`ParseError::PlainDateTime`]) it is named, not guessed: the engine integrates over
//! each frame's time, and inventing it from the nominal periods would hide every bus
//! delay and lost frame. `-td` (delta) timestamps cannot be told from `-tz` on one line;
//! [`Reader::plain_time_backwards`] counts the plain lines stamped before their predecessor,
//! which a delta log does about every other line.
//!
//! Why a parser of our own and not `socketcan::dump` (measured in `benches/frames.rs`,
//! `cargo bench --bench frames -- candump`): socketcan's reader allocates a `String` for the
//! interface and a `Vec` for the payload on every line, rejects timestamps without exactly six
//! fractional digits, stops at blank lines/comments with an error, and its errors carry no
//! line number; its writer formats the timestamp through `f64`, which has too few digits to
//! keep microseconds of a Unix time exactly, and allocates per byte. This module works on bytes
//! in one reused line buffer, never allocates per line, names the line of every error, and
//! writes with hand-rolled hex. The line buffer is capped at [`MAX_LINE`] bytes: a corrupt
//! log without newlines cannot exhaust memory (the over-long line is skipped and reported).
//! Measured on the same 100k-line log (2 shared vCPUs, thread CPU time): this reader
//! 5.0 M lines/s, `socketcan::dump::Reader` 2.0 M lines/s; this writer 9.1 M lines/s.

use std::io::{self, BufRead, BufWriter, Write};

use crate::frames::{MAX_FD_LEN, RawFrame};

/// Set in [`RawFrame::id`] for an extended (29-bit) frame read from a log.
pub const CAN_EFF_FLAG: u32 = 0x8000_0000;
/// Set in [`RawFrame::id`] for a remote (RTR) frame read from a log.
pub const CAN_RTR_FLAG: u32 = 0x4000_0000;
/// Longest line kept in memory; longer lines are consumed and reported as malformed.
pub const MAX_LINE: usize = 4096;
/// A "line" this long without a line break ends the log: one bad line, and the rest is not
/// read (`/dev/zero`, a disk image, a log's preallocated tail of NUL bytes would otherwise
/// be read forever as one line). A shorter over-long line is one bad line, skipped.
pub const MAX_UNBROKEN: usize = 64 << 20;

/// How much of a line [`Reader::read_line`] kept.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kept {
    Whole,
    /// Longer than [`MAX_LINE`]: cut, the rest consumed.
    Cut,
    /// No line break in [`MAX_UNBROKEN`] bytes: reading stops.
    Endless,
}

/// One log record: the frame, its timestamp in microseconds, and its interface.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LogFrame {
    pub t_us: i64,
    /// The interface, as an index into the reader's table of names
    /// ([`Reader::interface_name`]): 0 is the first name the log uses. Frames made in
    /// memory (the simulator) use 0.
    pub iface: u8,
    pub frame: RawFrame,
}

impl LogFrame {
    /// A frame on interface 0.
    pub fn new(t_us: i64, frame: RawFrame) -> Self {
        Self {
            t_us,
            iface: 0,
            frame,
        }
    }
}

/// Most distinct interface names a log may use (a frame's [`LogFrame::iface`] is a `u8`).
pub const MAX_INTERFACES: usize = 255;

/// A line that could not be read. Reading goes on with the next line after every variant
/// but [`ParseError::Io`].
#[derive(Debug, thiserror::Error)]
pub enum ParseError {
    #[error("line {line}: {reason}")]
    Malformed { line: u64, reason: &'static str },
    #[error("line {line}: plain `candump` output without timestamps (record with `candump -l`)")]
    PlainWithoutTime { line: u64 },
    #[error(
        "line {line}: plain `candump -tA` output (local date and time; record with `candump -l` or `-ta`)"
    )]
    PlainDateTime { line: u64 },
    #[error("line {line}: read error")]
    Io {
        line: u64,
        #[source]
        source: io::Error,
    },
}

impl ParseError {
    /// The 1-based line the error refers to.
    pub fn line(&self) -> u64 {
        match self {
            ParseError::Malformed { line, .. }
            | ParseError::PlainWithoutTime { line }
            | ParseError::PlainDateTime { line }
            | ParseError::Io { line, .. } => *line,
        }
    }

    /// What kind of problem this is, without the line (to count lines alike).
    pub fn reason(&self) -> &'static str {
        match self {
            ParseError::Malformed { reason, .. } => reason,
            ParseError::PlainWithoutTime { .. } => "plain `candump` output without timestamps",
            ParseError::PlainDateTime { .. } => "plain `candump -tA` output",
            ParseError::Io { .. } => "read error",
        }
    }
}

/// Why a line did not parse (the reader adds the line number).
enum Bad {
    Malformed(&'static str),
    PlainWithoutTime,
    PlainDateTime,
}

/// Streaming log reader: one line in memory at a time, in a reused buffer. Interface
/// names are interned: the first line naming an interface allocates its entry in the
/// table, every other line compares bytes.
pub struct Reader<R: BufRead> {
    inner: R,
    buf: Vec<u8>,
    line: u64,
    errors: u64,
    done: bool,
    plain: PlainStats,
    names: Vec<Box<str>>,
    last_name: u8,
}

/// What the reader saw of plain `candump` lines with timestamps.
#[derive(Debug, Default, Clone, Copy)]
struct PlainStats {
    lines: u64,
    backwards: u64,
    last_t_us: Option<i64>,
}

impl<R: BufRead> Reader<R> {
    pub fn new(inner: R) -> Self {
        Self {
            inner,
            buf: Vec::with_capacity(128),
            line: 0,
            errors: 0,
            done: false,
            plain: PlainStats::default(),
            names: Vec::new(),
            last_name: 0,
        }
    }

    /// The name of interface `iface` ([`LogFrame::iface`]), if the log used it.
    pub fn interface_name(&self, iface: u8) -> Option<&str> {
        self.names.get(usize::from(iface)).map(|n| &**n)
    }

    /// Every interface name seen so far, by index.
    pub fn interface_names(&self) -> &[Box<str>] {
        &self.names
    }

    /// Lines read so far in plain `candump` format with timestamps (see the module docs).
    pub fn plain_lines(&self) -> u64 {
        self.plain.lines
    }

    /// Plain `candump` lines stamped before the plain line before them.
    pub fn plain_time_backwards(&self) -> u64 {
        self.plain.backwards
    }

    /// A line that is not in the log format: plain `candump` output, or the error.
    #[cold]
    #[inline(never)]
    fn not_log_format(&mut self, bad: Bad) -> Result<LogFrame, Bad> {
        let frame = match parse_plain(&self.buf) {
            Some(Ok((mut frame, (a, b)))) => {
                frame.iface = intern(&mut self.names, &mut self.last_name, &self.buf[a..b])?;
                frame
            }
            Some(Err(plain_bad)) => return Err(plain_bad),
            None => return Err(bad),
        };
        let p = &mut self.plain;
        p.lines += 1;
        if p.last_t_us.is_some_and(|t| frame.t_us < t) {
            p.backwards += 1;
        }
        p.last_t_us = Some(frame.t_us);
        Ok(frame)
    }

    /// Number of the line read last (1-based; 0 before the first).
    pub fn line_number(&self) -> u64 {
        self.line
    }

    /// Lines that did not parse so far (including CAN FD lines and I/O errors).
    pub fn parse_errors(&self) -> u64 {
        self.errors
    }

    /// Reads the next line into `buf`, at most [`MAX_LINE`] bytes of it (the rest is consumed
    /// and dropped). Returns `Ok(None)` at the end of input, else how much of it was kept.
    fn read_line(&mut self) -> io::Result<Option<Kept>> {
        self.buf.clear();
        let mut any = false;
        let mut fits = true;
        let mut consumed = 0usize;
        loop {
            if consumed > MAX_UNBROKEN {
                return Ok(Some(Kept::Endless));
            }
            let chunk = match self.inner.fill_buf() {
                Ok(c) => c,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(e),
            };
            if chunk.is_empty() {
                return Ok(any.then_some(if fits { Kept::Whole } else { Kept::Cut }));
            }
            any = true;
            let (take, end) = match chunk.iter().position(|&b| b == b'\n') {
                Some(i) => (i, true),
                None => (chunk.len(), false),
            };
            let room = MAX_LINE.saturating_sub(self.buf.len());
            fits &= take <= room;
            self.buf.extend_from_slice(&chunk[..take.min(room)]);
            self.inner.consume(take + usize::from(end));
            consumed += take;
            if end {
                return Ok(Some(if fits { Kept::Whole } else { Kept::Cut }));
            }
        }
    }
}

/// The index of `name` in `names`, adding it if new (`last`: the previous line's, tried
/// first).
#[inline]
fn intern(names: &mut Vec<Box<str>>, last: &mut u8, name: &[u8]) -> Result<u8, Bad> {
    if names
        .get(usize::from(*last))
        .is_some_and(|n| n.as_bytes() == name)
    {
        return Ok(*last);
    }
    let i = match names.iter().position(|n| n.as_bytes() == name) {
        Some(i) => i,
        None => {
            if names.len() >= MAX_INTERFACES {
                return Err(Bad::Malformed("more than 255 distinct interface names"));
            }
            let Ok(s) = std::str::from_utf8(name) else {
                return Err(Bad::Malformed("interface name is not UTF-8"));
            };
            names.push(s.into());
            names.len() - 1
        }
    };
    *last = i as u8;
    Ok(*last)
}

/// A log-format line with its interface interned.
#[inline]
fn parse_interned(
    names: &mut Vec<Box<str>>,
    last: &mut u8,
    line: &[u8],
) -> Result<Option<LogFrame>, Bad> {
    match parse_line(line)? {
        Some((mut frame, (a, b))) => {
            frame.iface = intern(names, last, &line[a..b])?;
            Ok(Some(frame))
        }
        None => Ok(None),
    }
}

/// The first `\n` in `s`, eight bytes at a time (a word has a zero byte where it equals
/// `\n` after the XOR; the lowest flagged byte is always a true one).
#[inline]
fn find_newline(s: &[u8]) -> Option<usize> {
    const LO: u64 = 0x0101_0101_0101_0101;
    const HI: u64 = 0x8080_8080_8080_8080;
    const NL: u64 = LO * b'\n' as u64;
    let mut i = 0;
    while i + 8 <= s.len() {
        let mut w = [0u8; 8];
        w.copy_from_slice(&s[i..i + 8]);
        let x = u64::from_le_bytes(w) ^ NL;
        let z = x.wrapping_sub(LO) & !x & HI;
        if z != 0 {
            return Some(i + (z.trailing_zeros() / 8) as usize);
        }
        i += 8;
    }
    s[i..].iter().position(|&b| b == b'\n').map(|p| i + p)
}

impl<R: BufRead> Iterator for Reader<R> {
    type Item = Result<LogFrame, ParseError>;

    fn next(&mut self) -> Option<Self::Item> {
        while !self.done {
            // Fast path: the whole line is in the reader's buffer: parse it in place.
            let chunk = match self.inner.fill_buf() {
                Ok(c) => c,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(source) => {
                    self.done = true;
                    self.errors += 1;
                    return Some(Err(ParseError::Io {
                        line: self.line + 1,
                        source,
                    }));
                }
            };
            if chunk.is_empty() {
                self.done = true;
                return None;
            }
            if let Some(i) = find_newline(chunk).filter(|&i| i <= MAX_LINE) {
                self.line += 1;
                let result = parse_interned(&mut self.names, &mut self.last_name, &chunk[..i]);
                let result = match result {
                    Ok(r) => Ok(r),
                    Err(bad) => {
                        // not the log format: plain `candump` output is tried on a copy
                        self.buf.clear();
                        self.buf.extend_from_slice(&chunk[..i]);
                        Err(bad)
                    }
                };
                self.inner.consume(i + 1);
                match result {
                    Ok(Some(frame)) => return Some(Ok(frame)),
                    Ok(None) => continue,
                    Err(bad) => return Some(self.bad_line(bad)),
                }
            }
            // Slow path: the line continues past the buffer (or is over-long): copy it.
            let kept = match self.read_line() {
                Ok(Some(kept)) => kept,
                Ok(None) => {
                    self.done = true;
                    return None;
                }
                Err(source) => {
                    // An I/O error may repeat forever: report it once and end.
                    self.done = true;
                    self.errors += 1;
                    return Some(Err(ParseError::Io {
                        line: self.line + 1,
                        source,
                    }));
                }
            };
            self.line += 1;
            let result = match kept {
                Kept::Whole => parse_interned(&mut self.names, &mut self.last_name, &self.buf),
                Kept::Cut => Err(Bad::Malformed("line too long")),
                Kept::Endless => {
                    self.done = true;
                    Err(Bad::Malformed(
                        "no line break in 64 MiB: the rest of the file is not read",
                    ))
                }
            };
            match result {
                Ok(Some(frame)) => return Some(Ok(frame)),
                Ok(None) => continue, // blank or comment
                Err(bad) => return Some(self.bad_line(bad)),
            }
        }
        None
    }
}

impl<R: BufRead> Reader<R> {
    /// A line (in `buf`) that is not in the log format: plain `candump` output, or the error
    /// of the line read last.
    #[cold]
    #[inline(never)]
    fn bad_line(&mut self, bad: Bad) -> Result<LogFrame, ParseError> {
        let line = self.line;
        let bad = match self.not_log_format(bad) {
            Ok(frame) => return Ok(frame),
            Err(bad) => bad,
        };
        self.errors += 1;
        Err(match bad {
            Bad::Malformed(reason) => ParseError::Malformed { line, reason },
            Bad::PlainWithoutTime => ParseError::PlainWithoutTime { line },
            Bad::PlainDateTime => ParseError::PlainDateTime { line },
        })
    }
}

/// Parses one line without its `\n`. `Ok(None)` for blank lines and comments. The frame's
/// `iface` is 0; the interface name is returned beside it.
pub fn parse_log_line(line: &str) -> Result<Option<(LogFrame, &str)>, String> {
    match parse_line(line.as_bytes()) {
        Ok(Some((f, (a, b)))) => Ok(Some((f, &line[a..b]))),
        Ok(None) => Ok(None),
        Err(b) => Err(match b {
            Bad::Malformed(r) => r.to_string(),
            Bad::PlainWithoutTime => "plain candump output without timestamps".to_string(),
            Bad::PlainDateTime => "plain candump -tA output".to_string(),
        }),
    }
}

/// Reads one line of plain `candump` output (`[(TIME)]  IFACE  [RX - -]  ID   [LEN]  XX XX
/// ...`): `None` if it is not that format, else the frame (interface 0) and the interface
/// name's byte range in `raw`, or why it cannot be used.
fn parse_plain(raw: &[u8]) -> Option<Result<Parsed, Bad>> {
    /// The timestamp column of a plain line.
    enum Time {
        Absent,
        LocalDate,
        At(i64),
    }
    let line = raw.trim_ascii();
    let mut c = Cur { s: line, i: 0 };
    let time = if c.peek() == Some(b'(') {
        match parse_timestamp(&mut c) {
            Ok(t) => Time::At(t),
            Err(_) => {
                // `(2023-11-14 22:13:20.000500)`: candump -tA
                let rest = &line[1..];
                let date = rest.len() > 11
                    && rest[..4].iter().all(u8::is_ascii_digit)
                    && rest[4] == b'-'
                    && rest[7] == b'-';
                if !date {
                    return None;
                }
                c.i = line.iter().position(|&b| b == b')')? + 1;
                Time::LocalDate
            }
        }
    } else {
        Time::Absent
    };
    if !matches!(time, Time::Absent) && c.blanks() == 0 {
        return None;
    }
    let mut tokens = line[c.i..]
        .split(|b| *b == b' ' || *b == b'\t')
        .filter(|t| !t.is_empty());
    let iface = tokens.next()?;
    let iface_at = iface.as_ptr() as usize - raw.as_ptr() as usize;
    let iface_range = (iface_at, iface_at + iface.len());
    let mut id_token = tokens.next()?;
    if id_token == b"RX" || id_token == b"TX" {
        // candump -x: direction and two flag columns
        tokens.next()?;
        tokens.next()?;
        id_token = tokens.next()?;
    }
    let len_token = tokens.next()?;
    if !matches!(id_token.len(), 3 | 8) || !id_token.iter().all(|b| hex(*b).is_some()) {
        return None;
    }
    let id = id_token
        .iter()
        .fold(0u32, |a, b| (a << 4) | u32::from(hex(*b).unwrap_or(0)));
    let id = if id_token.len() == 8 {
        id | CAN_EFF_FLAG
    } else if id <= 0x7FF {
        id
    } else {
        return None;
    };
    let digits = len_token.strip_prefix(b"[")?.strip_suffix(b"]")?;
    if digits.is_empty() || !digits.iter().all(u8::is_ascii_digit) {
        return None;
    }
    // `[8]` classic, `[08]` / `[64]` (two digits) CAN FD
    let fd = match digits.len() {
        1 => false,
        2 => true,
        _ => return None,
    };
    let len = digits.iter().fold(0u8, |a, d| a * 10 + (d - b'0'));
    if (!fd && len > 8) || (fd && !is_fd_len(usize::from(len))) {
        return None;
    }
    let mut data = [0u8; MAX_FD_LEN];
    let mut id = id;
    let mut rest = tokens.peekable();
    if rest.peek() == Some(&&b"remote"[..]) {
        if fd {
            // CAN FD has no remote frames
            return None;
        }
        id |= CAN_RTR_FLAG;
    } else {
        for d in data.iter_mut().take(usize::from(len)) {
            match rest.next()? {
                &[hi, lo] => *d = (hex(hi)? << 4) | hex(lo)?,
                _ => return None,
            }
        }
    }
    Some(match time {
        Time::Absent => Err(Bad::PlainWithoutTime),
        Time::LocalDate => Err(Bad::PlainDateTime),
        Time::At(t_us) => Ok((
            LogFrame {
                t_us,
                iface: 0,
                frame: RawFrame { id, len, fd, data },
            },
            iface_range,
        )),
    })
}

/// Hex digit values, 0xFF for anything else.
static HEX: [u8; 256] = {
    let mut t = [0xFFu8; 256];
    let mut i = 0;
    while i < 10 {
        t[b'0' as usize + i] = i as u8;
        i += 1;
    }
    let mut i = 0;
    while i < 6 {
        t[b'A' as usize + i] = 10 + i as u8;
        t[b'a' as usize + i] = 10 + i as u8;
        i += 1;
    }
    t
};

#[inline(always)]
fn hex(b: u8) -> Option<u8> {
    let v = HEX[usize::from(b)];
    (v != 0xFF).then_some(v)
}

/// A cursor over the bytes of one line.
struct Cur<'a> {
    s: &'a [u8],
    i: usize,
}

impl Cur<'_> {
    #[inline]
    fn peek(&self) -> Option<u8> {
        self.s.get(self.i).copied()
    }
    #[inline]
    fn eat(&mut self, b: u8) -> bool {
        let hit = self.peek() == Some(b);
        self.i += usize::from(hit);
        hit
    }
    /// Skips spaces/tabs; returns how many.
    #[inline]
    fn blanks(&mut self) -> usize {
        let start = self.i;
        while matches!(self.peek(), Some(b' ' | b'\t')) {
            self.i += 1;
        }
        self.i - start
    }
}

/// A parsed line: the frame (interface 0) and the interface name's byte range in the line.
type Parsed = (LogFrame, (usize, usize));

/// The frame (interface 0) and the interface name's byte range in `raw`.
fn parse_line(raw: &[u8]) -> Result<Option<Parsed>, Bad> {
    let lead = raw.len() - raw.trim_ascii_start().len();
    let line = raw.trim_ascii();
    if line.is_empty() || line[0] == b'#' {
        return Ok(None);
    }
    let mut c = Cur { s: line, i: 0 };
    let t_us = parse_timestamp(&mut c)?;
    if c.blanks() == 0 {
        return Err(Bad::Malformed("expected a blank after the timestamp"));
    }
    // interface name: any non-blank token
    let start = c.i;
    while matches!(c.peek(), Some(b) if b != b' ' && b != b'\t') {
        c.i += 1;
    }
    let name = (lead + start, lead + c.i);
    if c.i == start || c.blanks() == 0 {
        return Err(Bad::Malformed("expected an interface name and a frame"));
    }
    let frame = parse_frame(&mut c)?;
    // Anything after a blank (e.g. `candump -x` direction flags) is ignored.
    if c.peek().is_some() && c.blanks() == 0 {
        return Err(Bad::Malformed("unexpected characters after the frame"));
    }
    Ok(Some((
        LogFrame {
            t_us,
            iface: 0,
            frame,
        },
        name,
    )))
}

fn parse_timestamp(c: &mut Cur) -> Result<i64, Bad> {
    const BAD: Bad = Bad::Malformed("bad timestamp");
    if !c.eat(b'(') {
        return Err(Bad::Malformed("expected `(` and a timestamp"));
    }
    let negative = c.eat(b'-');
    let mut secs: i64 = 0;
    let mut digits = 0;
    while let Some(d @ b'0'..=b'9') = c.peek() {
        // up to 18 digits cannot overflow an i64
        secs = if digits < 18 {
            secs * 10 + i64::from(d - b'0')
        } else {
            secs.checked_mul(10)
                .and_then(|s| s.checked_add(i64::from(d - b'0')))
                .ok_or(BAD)?
        };
        digits += 1;
        c.i += 1;
    }
    if digits == 0 {
        return Err(BAD);
    }
    let mut micros: i64 = 0;
    if c.eat(b'.') {
        let mut n = 0;
        while let Some(d @ b'0'..=b'9') = c.peek() {
            if n < 6 {
                micros = micros * 10 + i64::from(d - b'0');
            }
            n += 1;
            c.i += 1;
        }
        for _ in n..6 {
            micros *= 10;
        }
    }
    if !c.eat(b')') {
        return Err(BAD);
    }
    let t = secs
        .checked_mul(1_000_000)
        .and_then(|s| s.checked_add(micros))
        .ok_or(BAD)?;
    Ok(if negative { -t } else { t })
}

fn parse_frame(c: &mut Cur) -> Result<RawFrame, Bad> {
    let start = c.i;
    let mut id: u32 = 0;
    while let Some(h) = c.peek().and_then(hex) {
        if c.i - start == 8 {
            return Err(Bad::Malformed("CAN id longer than 8 hex digits"));
        }
        id = (id << 4) | u32::from(h);
        c.i += 1;
    }
    let id = match c.i - start {
        1..=3 if id <= 0x7FF => id,
        1..=3 => return Err(Bad::Malformed("standard CAN id above 0x7FF")),
        8 => id | CAN_EFF_FLAG,
        _ => return Err(Bad::Malformed("CAN id must have 3 or 8 hex digits")),
    };
    if !c.eat(b'#') {
        return Err(Bad::Malformed("expected `#` after the CAN id"));
    }
    let fd = c.eat(b'#');
    if fd {
        // `ID##<flags><payload>`: one hex digit of FD flags (bit-rate switch, error state
        // indicator), not kept
        if c.peek().and_then(hex).is_none() {
            return Err(Bad::Malformed("expected a hex flags digit after `##`"));
        }
        c.i += 1;
    }
    if !fd && c.eat(b'R') {
        let len = match c.peek().and_then(hex) {
            Some(l) => {
                c.i += 1;
                l.min(8)
            }
            None => 0,
        };
        return Ok(RawFrame {
            id: id | CAN_RTR_FLAG,
            len,
            fd: false,
            data: [0; MAX_FD_LEN],
        });
    }
    let mut data = [0u8; MAX_FD_LEN];
    let max = RawFrame::capacity(fd);
    let mut len = 0usize;
    while let Some(&b) = c.s.get(c.i) {
        let hi = HEX[usize::from(b)];
        if hi == 0xFF {
            if b == b'.' {
                c.i += 1;
                continue;
            }
            break;
        }
        let lo = c.s.get(c.i + 1).map_or(0xFF, |&x| HEX[usize::from(x)]);
        if lo == 0xFF {
            return Err(Bad::Malformed(if fd {
                "odd number of payload hex digits (an FD line has one flags digit after `##`, then the payload)"
            } else {
                "odd number of payload hex digits"
            }));
        }
        if len == max {
            return Err(Bad::Malformed(if fd {
                "more than 64 payload bytes"
            } else {
                "more than 8 payload bytes"
            }));
        }
        data[len] = (hi << 4) | lo;
        len += 1;
        c.i += 2;
    }
    if fd {
        if !is_fd_len(len) {
            return Err(Bad::Malformed(
                "a CAN FD payload of a length no FD frame has (0-8, 12, 16, 20, 24, 32, 48, 64)",
            ));
        }
        return Ok(RawFrame {
            id,
            len: len as u8,
            fd: true,
            data,
        });
    }
    // Classic CAN with a len8_dlc (DLC 9..F on an 8-byte frame): `_<dlc>`, ignored.
    if c.eat(b'_') {
        match c.peek().and_then(hex) {
            Some(dlc) if len == 8 && dlc > 8 => c.i += 1,
            _ => return Err(Bad::Malformed("bad `_` len8_dlc suffix")),
        }
    }
    Ok(RawFrame {
        id,
        len: len as u8,
        fd: false,
        data,
    })
}

/// The payload lengths a CAN FD frame can have (its DLC codes 0-15).
pub fn is_fd_len(len: usize) -> bool {
    matches!(len, 0..=8 | 12 | 16 | 20 | 24 | 32 | 48 | 64)
}

const HEX_UPPER: &[u8; 16] = b"0123456789ABCDEF";

/// Writes frames in exactly the `candump -l` format, buffered.
pub struct Writer<W: Write> {
    out: BufWriter<W>,
    iface: Vec<u8>,
    line: Vec<u8>,
}

impl<W: Write> Writer<W> {
    pub fn new(w: W, iface: &str) -> Self {
        Self {
            out: BufWriter::with_capacity(64 * 1024, w),
            iface: iface.as_bytes().to_vec(),
            line: Vec::with_capacity(64),
        }
    }

    /// Writes `(SSSSSSSSSS.uuuuuu) iface ID#DATA\n` ([`format_line`]).
    pub fn write(&mut self, t_us: i64, f: &RawFrame) -> io::Result<()> {
        self.line.clear();
        format_line(&mut self.line, t_us, &self.iface, f);
        self.out.write_all(&self.line)
    }

    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }

    /// Flushes and returns the underlying writer.
    pub fn into_inner(self) -> io::Result<W> {
        self.out.into_inner().map_err(|e| e.into_error())
    }
}

/// Appends one `candump -l` line for `f` at `t_us` on `iface` to `l`:
/// `(SSSSSSSSSS.uuuuuu) iface ID#DATA\n`, seconds zero-padded to 10 digits as candump does,
/// 6 fractional digits, uppercase hex, 3-digit standard / 8-digit extended ids, `ID#R[len]`
/// for remote frames.
pub fn format_line(l: &mut Vec<u8>, t_us: i64, iface: &[u8], f: &RawFrame) {
    l.push(b'(');
    if t_us < 0 {
        l.push(b'-');
    }
    let t = t_us.unsigned_abs();
    push_decimal(l, t / 1_000_000, 10);
    l.push(b'.');
    push_decimal(l, t % 1_000_000, 6);
    l.extend_from_slice(b") ");
    l.extend_from_slice(iface);
    l.push(b' ');
    if f.id & CAN_EFF_FLAG != 0 {
        let id = f.id & !(CAN_EFF_FLAG | CAN_RTR_FLAG);
        for shift in (0..8).rev() {
            l.push(HEX_UPPER[((id >> (shift * 4)) & 0xF) as usize]);
        }
    } else {
        let id = f.id & 0x7FF;
        for shift in (0..3).rev() {
            l.push(HEX_UPPER[((id >> (shift * 4)) & 0xF) as usize]);
        }
    }
    l.push(b'#');
    if f.fd {
        // flags digit 0: no bit-rate switch (not kept), no error state
        l.extend_from_slice(b"#0");
    }
    if f.id & CAN_RTR_FLAG != 0 && !f.fd {
        l.push(b'R');
        if f.len > 0 {
            l.push(HEX_UPPER[usize::from(f.len.min(8))]);
        }
    } else {
        for &b in f.payload() {
            l.push(HEX_UPPER[usize::from(b >> 4)]);
            l.push(HEX_UPPER[usize::from(b & 0xF)]);
        }
    }
    l.push(b'\n');
}

/// Appends `v` in decimal, zero-padded to at least `width` digits.
fn push_decimal(out: &mut Vec<u8>, mut v: u64, width: usize) {
    let mut digits = [0u8; 20];
    let mut n = 0;
    while v > 0 || n < width {
        digits[n] = b'0' + (v % 10) as u8;
        v /= 10;
        n += 1;
    }
    out.extend(digits[..n].iter().rev());
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read_all(text: &str) -> (Vec<Result<LogFrame, ParseError>>, u64) {
        let mut r = Reader::new(text.as_bytes());
        let items: Vec<_> = r.by_ref().collect();
        (items, r.parse_errors())
    }

    #[test]
    fn reads_the_contract_example_line() {
        let (items, errors) = read_all("(1700000000.000500) can0 121#8561980800000087\n");
        assert_eq!(errors, 0);
        let f = items[0].as_ref().unwrap();
        assert_eq!(f.t_us, 1_700_000_000_000_500);
        assert_eq!(
            f.frame,
            RawFrame::new(0x121, &[0x85, 0x61, 0x98, 0x08, 0, 0, 0, 0x87])
        );
    }

    #[test]
    fn accepts_the_variants_of_the_format() {
        let text = "\
# a comment

(1.5) vcan0 120#0102\r
(2.1234567) can1  7FF#
(3.000001) can0 12345678#DEADBEEF R
(4) can0 123#R
(5.0) can0 123#R8
(6.0) can0 0AB#11.22.33
(7.0) can0 100#1122334455667788_9
";
        let (items, errors) = read_all(text);
        assert_eq!(errors, 0, "{items:?}");
        let got: Vec<_> = items.into_iter().map(Result::unwrap).collect();
        assert_eq!(
            got[0],
            LogFrame {
                t_us: 1_500_000,
                iface: 0,
                frame: RawFrame::new(0x120, &[1, 2])
            }
        );
        assert_eq!(
            got[1],
            LogFrame {
                t_us: 2_123_456,
                iface: 1,
                frame: RawFrame::new(0x7FF, &[])
            }
        );
        assert_eq!(
            got[2].frame,
            RawFrame::new(0x1234_5678 | CAN_EFF_FLAG, &[0xDE, 0xAD, 0xBE, 0xEF])
        );
        assert_eq!(got[3].frame, RawFrame::new(0x123 | CAN_RTR_FLAG, &[]));
        assert_eq!(got[4].frame.len, 8);
        assert_eq!(got[5].frame, RawFrame::new(0xAB, &[0x11, 0x22, 0x33]));
        assert_eq!(got[6].frame.len, 8);
    }

    #[test]
    fn bad_lines_name_their_line_are_counted_and_reading_goes_on() {
        let text = "\
(1.000000) can0 120#0000000000000000
garbage
(2.000000) can0 120##1001122334455667788
(3.000000) can0 800#00
(4.000000) can0 120#0
(5.000000) can0 120#112233445566778899
(6.000000) can0 121#0000000000000000
";
        let (items, errors) = read_all(text);
        assert_eq!(items.len(), 7);
        assert_eq!(errors, 5);
        let lines: Vec<u64> = items
            .iter()
            .filter_map(|r| r.as_ref().err())
            .map(ParseError::line)
            .collect();
        assert_eq!(lines, vec![2, 3, 4, 5, 6]);
        // nine bytes: no CAN FD frame has that length
        assert!(matches!(
            items[2],
            Err(ParseError::Malformed { line: 3, .. })
        ));
        assert_eq!(
            items[1].as_ref().unwrap_err().to_string(),
            "line 2: expected `(` and a timestamp"
        );
        assert_eq!(items[6].as_ref().unwrap().t_us, 6_000_000);
    }

    #[test]
    fn can_fd_lines_are_fd_frames_and_are_written_back_without_their_flags() {
        let payload: Vec<u8> = (0..32).collect();
        let hex: String = payload.iter().map(|b| format!("{b:02X}")).collect();
        let text = format!(
            "(1.000000) can0 1A0##1{hex}\n\
             (2.000000) can0 12345678##0\n\
             (3.000000)  can1  1A0  [32]  {}\n",
            payload
                .iter()
                .map(|b| format!("{b:02X}"))
                .collect::<Vec<_>>()
                .join(" ")
        );
        let mut r = Reader::new(text.as_bytes());
        let got: Vec<_> = r.by_ref().map(Result::unwrap).collect();
        assert_eq!(got[0].frame, RawFrame::fd(0x1A0, &payload));
        assert_eq!(got[0].frame.payload(), &payload[..]);
        assert_eq!(got[1].frame, RawFrame::fd(0x1234_5678 | CAN_EFF_FLAG, &[]));
        assert_eq!(got[2].frame, got[0].frame);
        let mut line = Vec::new();
        format_line(&mut line, 1_000_000, b"can0", &got[0].frame);
        assert_eq!(
            String::from_utf8(line).unwrap(),
            format!("(0000000001.000000) can0 1A0##0{hex}\n")
        );
        // more than 64 bytes, a length no FD frame has, no flags digit, a remote FD frame
        // (CAN FD has none), plain or in the log format
        let (_, errors) = read_all(&format!(
            "(1.0) can0 1A0##1{}\n(1.0) can0 1A0##1{}\n(1.0) can0 1A0##\n\
             (1.0) can0 1A0##1R\n(1.0)  can0  1A0  [08]  remote request\n",
            "00".repeat(65),
            "00".repeat(10)
        ));
        assert_eq!(errors, 5);
    }

    #[test]
    fn plain_candump_with_timestamps_is_read_and_without_them_named() {
        let text = "\
(1700000000.000500)  can0  121   [8]  85 61 98 08 00 00 00 87
(1700000000.010000)  vcan0  RX - -  120   [2]  01 02   '..'
(0000000000.020000)  can0  123   [0]  remote request
(1700000000.030000)  can0  12345678   [1]  AB
";
        let mut r = Reader::new(text.as_bytes());
        let got: Vec<_> = r.by_ref().map(Result::unwrap).collect();
        assert_eq!(got.len(), 4);
        assert_eq!(
            got[0],
            LogFrame {
                t_us: 1_700_000_000_000_500,
                iface: 0,
                frame: RawFrame::new(0x121, &[0x85, 0x61, 0x98, 0x08, 0, 0, 0, 0x87])
            }
        );
        assert_eq!(got[1].frame, RawFrame::new(0x120, &[1, 2]));
        // plain lines' interfaces are interned too
        assert_eq!((got[1].iface, r.interface_name(1)), (1, Some("vcan0")));
        assert_eq!(got[2].frame.id, 0x123 | CAN_RTR_FLAG);
        assert_eq!(
            got[3].frame,
            RawFrame::new(0x1234_5678 | CAN_EFF_FLAG, &[0xAB])
        );
        assert_eq!((r.plain_lines(), r.plain_time_backwards()), (4, 1));
        assert_eq!(r.parse_errors(), 0);

        let (items, errors) = read_all(
            "  can0  121   [8]  85 61 98 08 00 00 00 87\n\
             (2023-11-14 22:13:20.000500)  can0  121   [2]  85 61\n\
             (1.0)  can0  121  [12]  85 61 98 08 00 00 00 87\n\
             (1.0)  can0  121   [3]  85 61\n",
        );
        assert_eq!(errors, 4);
        assert!(matches!(
            items[0],
            Err(ParseError::PlainWithoutTime { line: 1 })
        ));
        assert!(matches!(
            items[1],
            Err(ParseError::PlainDateTime { line: 2 })
        ));
        // an FD length of 12 with 8 bytes shown
        assert!(matches!(
            items[2],
            Err(ParseError::Malformed { line: 3, .. })
        ));
        assert!(matches!(
            items[3],
            Err(ParseError::Malformed { line: 4, .. })
        ));
        assert!(
            items[0]
                .as_ref()
                .unwrap_err()
                .to_string()
                .contains("candump -l")
        );
    }

    #[test]
    fn an_overlong_line_is_skipped_without_keeping_it_in_memory() {
        let text = format!(
            "({}) can0 120#00\n(1.0) can0 120#00\n",
            "1".repeat(3 * MAX_LINE)
        );
        let mut r = Reader::new(io::BufReader::with_capacity(256, text.as_bytes()));
        assert!(matches!(
            r.next(),
            Some(Err(ParseError::Malformed {
                line: 1,
                reason: "line too long"
            }))
        ));
        assert!(r.buf.capacity() <= 2 * MAX_LINE);
        assert_eq!(r.next().unwrap().unwrap().t_us, 1_000_000);
        assert!(r.next().is_none());
        assert_eq!(r.line_number(), 2);
    }

    #[test]
    fn a_stream_without_line_breaks_ends_as_one_bad_line_not_never() {
        // `/dev/zero` as the log: one "line" that never ends
        let mut r = Reader::new(io::BufReader::new(io::repeat(0)));
        match r.next() {
            Some(Err(ParseError::Malformed { line: 1, reason })) => {
                assert!(reason.contains("no line break in 64 MiB"), "{reason}")
            }
            other => panic!("{other:?}"),
        }
        assert!(r.next().is_none());
        // a log whose tail is a long run without a line break: its frames, then that
        let mut log = b"(1.000000) can0 120#00\n".to_vec();
        log.extend(std::iter::repeat_n(0u8, MAX_UNBROKEN + 10));
        let mut r = Reader::new(io::BufReader::new(&log[..]));
        assert!(r.next().unwrap().is_ok());
        assert!(r.next().unwrap().is_err());
        assert!(r.next().is_none());
    }

    #[test]
    fn writes_exactly_the_candump_log_format_and_reads_it_back() {
        let frames = [
            (
                1_700_000_000_000_500,
                RawFrame::new(0x121, &[0x85, 0x61, 0x98, 0x08, 0, 0, 0, 0x87]),
            ),
            (5, RawFrame::new(0x00A, &[0xAB])),
            (42_000_000, RawFrame::new(0x1ABC_DEF0 | CAN_EFF_FLAG, &[])),
            (43_000_000, {
                let mut f = RawFrame::new(0x300 | CAN_RTR_FLAG, &[]);
                f.len = 8;
                f
            }),
        ];
        let mut w = Writer::new(Vec::new(), "can0");
        for (t, f) in &frames {
            w.write(*t, f).unwrap();
        }
        let text = String::from_utf8(w.into_inner().unwrap()).unwrap();
        assert_eq!(
            text,
            "(1700000000.000500) can0 121#8561980800000087\n\
             (0000000000.000005) can0 00A#AB\n\
             (0000000042.000000) can0 1ABCDEF0#\n\
             (0000000043.000000) can0 300#R8\n"
        );
        let back: Vec<_> = Reader::new(text.as_bytes()).map(Result::unwrap).collect();
        let expected: Vec<_> = frames
            .iter()
            .map(|&(t_us, frame)| LogFrame::new(t_us, frame))
            .collect();
        assert_eq!(back, expected);
    }

    #[test]
    fn interfaces_are_interned_in_order_of_appearance() {
        let text = "\
(1.0) can0 024#00
(2.0) can3 130#00
(3.0) can0 024#00
(4.0) vcan1 131#00
(5.0) can3 130#00
";
        let mut r = Reader::new(text.as_bytes());
        let ifaces: Vec<u8> = r.by_ref().map(|f| f.unwrap().iface).collect();
        assert_eq!(ifaces, vec![0, 1, 0, 2, 1]);
        assert_eq!(r.interface_name(1), Some("can3"));
        assert_eq!(r.interface_name(3), None);
        let names: Vec<&str> = r.interface_names().iter().map(|n| &**n).collect();
        assert_eq!(names, vec!["can0", "can3", "vcan1"]);
        let (f, name) = parse_log_line("  (1.0) can2 024#00").unwrap().unwrap();
        assert_eq!((f.iface, name), (0, "can2"));
    }

    #[test]
    fn newlines_are_found_in_every_position() {
        for len in 0..40 {
            for at in 0..len {
                let mut s = vec![b'x'; len];
                s[at] = b'\n';
                if at + 1 < len {
                    s[at + 1] = b'\n';
                }
                assert_eq!(find_newline(&s), Some(at), "{len} {at}");
            }
            assert_eq!(find_newline(&vec![0x8A; len]), None);
        }
    }

    #[test]
    fn lines_across_buffer_refills_read_as_in_one_piece() {
        let mut text = String::new();
        for i in 0..500 {
            text.push_str(&format!(
                "({}.{:06}) can{} 1{:02X}#0011223344556677\n",
                1000 + i,
                i,
                i % 3,
                i % 256
            ));
        }
        let whole: Vec<_> = Reader::new(text.as_bytes()).map(Result::unwrap).collect();
        // a 7-byte buffer cuts nearly every line
        let small: Vec<_> = Reader::new(io::BufReader::with_capacity(7, text.as_bytes()))
            .map(Result::unwrap)
            .collect();
        assert_eq!(whole.len(), 500);
        assert_eq!(whole, small);
        assert_eq!(whole[499].iface, 1, "can1: 499 % 3");
    }

    #[test]
    fn negative_timestamps_round_trip() {
        let mut w = Writer::new(Vec::new(), "x");
        w.write(-1_500_000, &RawFrame::new(0x120, &[1])).unwrap();
        let text = w.into_inner().unwrap();
        assert_eq!(text, b"(-0000000001.500000) x 120#01\n");
        let f = Reader::new(&text[..]).next().unwrap().unwrap();
        assert_eq!(f.t_us, -1_500_000);
    }
}
