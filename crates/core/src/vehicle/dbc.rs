//! A car's DBC file at run time: find the messages and signals a mapping names, and
//! nothing else.
//!
//! Published DBC files are rarely clean. opendbc's history alone has comment lines that
//! cantools and `can-dbc` reject (`CM BO_ NAME "..."`, `CM_ BO 456 "..."`, a value table
//! written as a comment, quotes inside comments), value tables cut off mid-line, a
//! `BO_TX_BU_` with a hex id, signals with an invalid byte order, and files that load only
//! non-strictly (overlapping signals in a message no one uses). A gateway that refuses the
//! whole file over a comment on a HUD message cannot be installed, so this module reads the
//! file in two steps:
//!
//! 1. **Index** (this module, line by line, tolerant): every `BO_` header with its id, name,
//!    size and line, the `SG_` lines that follow it (name, multiplexer indicator, line),
//!    and the `VAL_`, `SIG_VALTYPE_` and `SG_MUL_VAL_` lines. Everything else (comments,
//!    attributes, node lists, `BO_TX_BU_`, environment variables, `IMPORT` lines, garbage) is
//!    skipped without being parsed; a quoted string left open at the end of a line is
//!    followed to its closing quote (a line ending in `"` or `";`), so a multi-line comment
//!    cannot be read as definitions; a quote that never closes is taken for a broken one,
//!    and the lines after it are read as definitions after all.
//! 2. **Parse what is used**: each `SG_` line a mapping needs (and the multiplexor switches
//!    it depends on) is parsed, one line at a time ([`super::lines`]; `can-dbc` is the
//!    tests' reference for it on every signal line of opendbc's files). A broken line of a
//!    signal nobody maps is never parsed; a broken line of a mapped signal is reported with
//!    the file, its line, the message and the signal.
//!
//! Errors name the file and line, and for a name that is not there, what is ([`DbcError`]).
//! Nothing here panics on any input (`tests/vehicle_dbc.rs` feeds it real opendbc files and
//! hand-written quirks; the property tests feed it garbage).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use super::field::{BitField, RawKind};
use super::lines::{self, Mux};

/// Set in a DBC message id (and in [`crate::frames::RawFrame::id`]) for a 29-bit id.
pub const EXTENDED_FLAG: u32 = 0x8000_0000;

/// A message as a mapping names it: by DBC name or by numeric id.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
#[serde(untagged)]
pub enum MessageRef {
    /// The id as written in the DBC (extended ids with bit 31 set, as DBC files write them,
    /// or simply above 0x7FF).
    Id(u32),
    /// The `BO_` name, or a number written as a string (`"0x0B4"`, `"180"`).
    Name(String),
}

/// By hand rather than `untagged`, so that a wrong value (`message = 36.5`) is told what
/// is expected instead of "did not match any variant".
impl<'de> serde::Deserialize<'de> for MessageRef {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl serde::de::Visitor<'_> for Visitor {
            type Value = MessageRef;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str(
                    "a message's DBC name (\"KINEMATICS\") or its id as a whole number (36, or \"0x24\")",
                )
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<MessageRef, E> {
                u32::try_from(v)
                    .map(MessageRef::Id)
                    .map_err(|_| E::invalid_value(serde::de::Unexpected::Signed(v), &self))
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<MessageRef, E> {
                u32::try_from(v)
                    .map(MessageRef::Id)
                    .map_err(|_| E::invalid_value(serde::de::Unexpected::Unsigned(v), &self))
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<MessageRef, E> {
                Ok(MessageRef::Name(v.to_string()))
            }
        }
        d.deserialize_any(Visitor)
    }
}

impl std::fmt::Display for MessageRef {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            MessageRef::Id(id) => write!(f, "{id:#X}"),
            MessageRef::Name(n) => write!(f, "{n}"),
        }
    }
}

impl MessageRef {
    /// The id this names, if it is a number (`180`, `"0xB4"`, `"180"`), normalised to a frame
    /// id ([`EXTENDED_FLAG`] for ids above 0x7FF).
    pub fn as_id(&self) -> Option<u32> {
        let raw = match self {
            MessageRef::Id(id) => Some(u64::from(*id)),
            MessageRef::Name(n) => parse_number(n.trim()),
        }?;
        frame_id(raw)
    }
}

/// A DBC message id as a frame id: bit 31 (or an id above 0x7FF) means 29-bit.
pub fn frame_id(dbc_id: u64) -> Option<u32> {
    let id = u32::try_from(dbc_id).ok()?;
    let bare = id & !EXTENDED_FLAG;
    if bare > 0x1FFF_FFFF {
        return None;
    }
    Some(if id & EXTENDED_FLAG != 0 || bare > 0x7FF {
        bare | EXTENDED_FLAG
    } else {
        bare
    })
}

fn parse_number(s: &str) -> Option<u64> {
    if let Some(h) = s.strip_prefix("0x").or_else(|| s.strip_prefix("0X")) {
        u64::from_str_radix(h, 16).ok()
    } else if !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit()) {
        s.parse().ok()
    } else {
        None
    }
}

/// Why a DBC cannot serve a mapping. Every variant names the file; where a line is
/// concerned, its 1-based number.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum DbcError {
    #[error("cannot read DBC {path}: {reason}")]
    Read { path: String, reason: String },
    #[error("{path}: no message {message} (no `BO_` line names it{hint})")]
    NoMessage {
        path: String,
        message: String,
        hint: String,
    },
    #[error(
        "{path}:{line}: message {message} is defined again on line {other_line}: name it by id"
    )]
    AmbiguousMessage {
        path: String,
        line: u64,
        other_line: u64,
        message: String,
    },
    #[error("{path}:{line}: message {message} has no signal {signal} (it has: {available})")]
    NoSignal {
        path: String,
        line: u64,
        message: String,
        signal: String,
        available: String,
    },
    #[error("{path}:{line}: signal {signal} of message {message}: {reason}")]
    BadSignal {
        path: String,
        line: u64,
        message: String,
        signal: String,
        reason: String,
    },
}

impl DbcError {
    /// The message or signal name the lookup was for (what a configuration names).
    pub fn named(&self) -> Option<&str> {
        match self {
            DbcError::NoMessage { message, .. } | DbcError::AmbiguousMessage { message, .. } => {
                Some(message)
            }
            DbcError::NoSignal { signal, .. } | DbcError::BadSignal { signal, .. } => Some(signal),
            _ => None,
        }
    }
}

/// One `SG_` line of the index.
#[derive(Debug, Clone, PartialEq)]
struct SignalLine {
    name: String,
    /// The multiplexer indicator as written (`M`, `m3`, `m3M`), empty for a plain signal.
    mux: String,
    line: u64,
    text: String,
}

/// One `BO_` block of the index.
#[derive(Debug, Clone, PartialEq)]
struct MessageEntry {
    /// Frame id ([`EXTENDED_FLAG`] set for 29-bit ids).
    id: u32,
    /// The id as the file writes it (for the other statements that refer to it).
    dbc_id: u64,
    name: String,
    size: u64,
    line: u64,
    signals: Vec<SignalLine>,
}

/// A `SG_MUL_VAL_` line: `signal` is present when `switch` is in one of `ranges`.
#[derive(Debug, Clone, PartialEq)]
struct MuxValues {
    switch: String,
    ranges: Vec<(u64, u64)>,
}

/// A DBC file, indexed (not parsed): see the module documentation.
#[derive(Debug, Clone)]
pub struct DbcFile {
    path: String,
    messages: Vec<MessageEntry>,
    /// `BO_` lines the index could not read: (line, text), for the "no message" hint.
    bad_headers: Vec<(u64, String)>,
    /// Files an opendbc generator source imports (`CM_ "IMPORT _x.dbc";`): (line, file), for
    /// the "no message" hint (their messages are not in this file).
    imports: Vec<(u64, String)>,
    /// (DBC id, signal) -> value names, from `VAL_` lines (parsed lazily, text kept).
    value_lines: HashMap<(u64, String), (u64, String)>,
    /// (DBC id, signal) -> IEEE float width (1: 32-bit, 2: 64-bit), from `SIG_VALTYPE_`.
    float_types: HashMap<(u64, String), u8>,
    /// (DBC id, signal) -> extended multiplexing conditions (`SG_MUL_VAL_`).
    mux_values: HashMap<(u64, String), Vec<(u64, String)>>,
}

/// A multiplexing condition: the signal is present only when `switch` is in `ranges`.
#[derive(Debug, Clone, PartialEq)]
pub struct MuxCondition {
    pub switch_name: String,
    pub field: BitField,
    pub ranges: Vec<(u64, u64)>,
    /// The switch is marked a multiplexor (`M`, `m<k>M`) on its own line. An `SG_MUL_VAL_`
    /// may name a switch that is not (opendbc's `vw_pq.dbc` writes `m` alone): the
    /// condition is followed all the same (cantools then never decodes the signal).
    pub declared: bool,
}

impl MuxCondition {
    #[inline]
    pub fn holds(&self, w: super::field::Words) -> bool {
        let v = self.field.bits(w);
        self.ranges.iter().any(|&(lo, hi)| v >= lo && v <= hi)
    }
}

/// One signal, ready to decode.
#[derive(Debug, Clone, PartialEq)]
pub struct DbcSignal {
    pub message: String,
    /// Frame id ([`EXTENDED_FLAG`] for 29-bit).
    pub id: u32,
    /// The message's DLC in the DBC.
    pub message_size: u64,
    pub name: String,
    pub field: BitField,
    pub factor: f64,
    pub offset: f64,
    /// The DBC's `[min|max]` (often `[0|0]`, "unspecified", in published files).
    pub min: f64,
    pub max: f64,
    pub unit: String,
    /// Every condition must hold for the signal to be in a frame (multiplexing; the
    /// outermost switch last).
    pub conditions: Vec<MuxCondition>,
    /// The value names of the DBC's `VAL_` line, if any.
    pub value_names: Vec<(i64, String)>,
    pub line: u64,
}

impl DbcSignal {
    /// The payload bytes a frame needs to carry this signal and its multiplexers.
    pub fn bytes_needed(&self) -> u8 {
        self.conditions
            .iter()
            .map(|c| c.field.bytes)
            .chain([self.field.bytes])
            .max()
            .unwrap_or(1)
    }

    /// Raw -> physical, as the DBC says: `raw * factor + offset` (exactly what cantools
    /// computes, so the two agree to the bit).
    #[inline(always)]
    pub fn physical(&self, raw_value: f64) -> f64 {
        raw_value * self.factor + self.offset
    }

    /// The physical value of this signal in `w`, if the frame carries it (its multiplexor
    /// conditions hold).
    #[inline]
    pub fn decode(&self, w: super::field::Words) -> Option<f64> {
        if self.conditions.iter().all(|c| c.holds(w)) {
            Some(self.physical(self.field.value(w)))
        } else {
            None
        }
    }

    /// The values the DBC's `[min|max]` says are valid, where it says so: a range narrower
    /// than the field can carry (VW's yaw rate `[0|163.82]` in 14 bits of 0.01, whose
    /// 163.83 is "invalid"). `[0|0]`, or a range as wide as the field's or wider (Toyota's
    /// `[0|65535]` on a rate of -125..+124.6 deg/s: the raw counts), says nothing: `None`.
    pub fn valid_range(&self) -> Option<(f64, f64)> {
        use super::field::RawKind;
        if self.min >= self.max || !(self.min.is_finite() && self.max.is_finite()) {
            return None;
        }
        let bits = u32::from(self.field.len);
        let (lo, hi) = match self.field.kind {
            RawKind::Unsigned if bits < 64 => (0.0, ((1u64 << bits) - 1) as f64),
            RawKind::Signed if bits < 64 => {
                let half = (1u64 << (bits - 1)) as f64;
                (-half, half - 1.0)
            }
            _ => return None,
        };
        let (a, b) = (self.physical(lo), self.physical(hi));
        let (field_min, field_max) = (a.min(b), a.max(b));
        // half a step of slack: a range written with rounded decimals
        let slack = 0.5 * self.factor.abs();
        let narrower = self.min > field_min + slack || self.max < field_max - slack;
        let inside = self.min >= field_min - slack && self.max <= field_max + slack;
        (narrower && inside).then_some((self.min - slack, self.max + slack))
    }

    /// This signal's value with the direction `sign` gives it (sign-magnitude encoding):
    /// negated while `sign`'s raw value is not 0. `None` when either is absent from the
    /// frame (another multiplexed page).
    #[inline]
    pub fn decode_signed(&self, sign: Option<&DbcSignal>, w: super::field::Words) -> Option<f64> {
        Self::with_sign(self.decode(w)?, sign, w)
    }

    /// `v`, this signal's value in `w`, with the direction `sign` gives it
    /// ([`Self::decode_signed`]).
    #[inline]
    pub fn with_sign(v: f64, sign: Option<&DbcSignal>, w: super::field::Words) -> Option<f64> {
        match sign {
            None => Some(v),
            Some(s) if s.conditions.iter().all(|c| c.holds(w)) => {
                Some(if s.field.raw(w) != 0 { -v } else { v })
            }
            Some(_) => None,
        }
    }

    pub fn value_name(&self, raw: i64) -> Option<&str> {
        self.value_names
            .iter()
            .find(|(v, _)| *v == raw)
            .map(|(_, n)| n.as_str())
    }
}

/// The number of unescaped double quotes in `s`.
fn quotes(s: &str) -> usize {
    let b = s.as_bytes();
    (0..b.len())
        .filter(|&i| b[i] == b'"' && (i == 0 || b[i - 1] != b'\\'))
        .count()
}

/// `BO_ <id> <name>: <size> <transmitter>` -> (id, name, size).
fn parse_header(rest: &str) -> Option<(u64, String, u64)> {
    let rest = rest.trim_start();
    let (id_text, rest) = rest.split_once(|c: char| c.is_whitespace())?;
    let id = parse_number(id_text)?;
    let (name, rest) = rest.split_once(':')?;
    let name = name.trim();
    if name.is_empty() || !name.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_') {
        return None;
    }
    let size_text = rest.split_whitespace().next()?;
    let size = size_text.parse().ok()?;
    Some((id, name.to_string(), size))
}

/// ` SG_ <name> [<mux>] : ...` -> (name, mux).
fn parse_signal_head(rest: &str) -> Option<(String, String)> {
    let (head, _) = rest.split_once(':')?;
    let mut it = head.split_whitespace();
    let name = it.next()?;
    let mux = it.next().unwrap_or("");
    if it.next().is_some()
        || !name.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_')
        || name.is_empty()
    {
        return None;
    }
    Some((name.to_string(), mux.to_string()))
}

/// The keyword a statement starts with, if the line starts one.
fn keyword(t: &str) -> &str {
    t.split(|c: char| c.is_whitespace() || c == ':')
        .next()
        .unwrap_or("")
}

impl DbcFile {
    /// Reads and indexes `path` (bytes that are not UTF-8, e.g. cp1252 comments, are
    /// replaced; names are ASCII).
    pub fn load(path: &Path) -> Result<Self, DbcError> {
        let bytes = std::fs::read(path).map_err(|e| DbcError::Read {
            path: path.display().to_string(),
            reason: if e.kind() == std::io::ErrorKind::NotFound {
                // the presets name their car's DBC, which the repository does not ship
                format!(
                    "{e} ([vehicle_bus] dbc is relative to the configuration file: put the car's DBC there, e.g. opendbc's, or give its path)"
                )
            } else {
                e.to_string()
            },
        })?;
        Ok(Self::index(
            &String::from_utf8_lossy(&bytes),
            &path.display().to_string(),
        ))
    }

    /// Indexes DBC text; `path` is only for messages.
    pub fn index(text: &str, path: &str) -> Self {
        let mut f = DbcFile {
            path: path.to_string(),
            messages: Vec::new(),
            bad_headers: Vec::new(),
            imports: Vec::new(),
            value_lines: HashMap::new(),
            float_types: HashMap::new(),
            mux_values: HashMap::new(),
        };
        let lines: Vec<&str> = text.split('\n').collect();
        // inside a quoted string that started on an earlier line (its index)
        let mut open_string: Option<usize> = None;
        // quotes found never closed: their lines are read as if the string ended there
        let mut unclosed: Vec<usize> = Vec::new();
        let mut in_message = false;
        let mut i = 0;
        while i < lines.len() {
            let line = lines[i].trim_end_matches('\r');
            let n = i as u64 + 1;
            i += 1;
            let t = line.trim_start();
            if let Some(from) = open_string {
                let end = line.trim_end();
                if quotes(line) % 2 == 1 && (end.ends_with('"') || end.ends_with(';')) {
                    open_string = None;
                } else if i == lines.len() {
                    // the end of the file inside the string: the quote was broken, not a
                    // multi-line string; read on from the line after it
                    tracing::warn!(
                        "{path}:{}: a quoted string is never closed; the lines after it are read as definitions",
                        from + 1
                    );
                    unclosed.push(from);
                    open_string = None;
                    i = from + 1;
                }
                continue;
            }
            if t.is_empty() || t.starts_with("//") {
                continue;
            }
            if let Some(rest) = t.strip_prefix("CM_ \"IMPORT ") {
                let file = rest.split('"').next().unwrap_or("").trim();
                f.imports.push((n, file.to_string()));
            }
            let kw = keyword(t);
            match kw {
                "BO_" => {
                    in_message = false;
                    match parse_header(&t[3..]) {
                        Some((dbc_id, name, size)) => match frame_id(dbc_id) {
                            Some(id) => {
                                f.messages.push(MessageEntry {
                                    id,
                                    dbc_id,
                                    name,
                                    size,
                                    line: n,
                                    signals: Vec::new(),
                                });
                                in_message = true;
                            }
                            None => f.bad_headers.push((n, t.to_string())),
                        },
                        None => f.bad_headers.push((n, t.to_string())),
                    }
                    continue;
                }
                "SG_" if in_message => {
                    if let Some((name, mux)) = parse_signal_head(&t[3..])
                        && let Some(m) = f.messages.last_mut()
                    {
                        m.signals.push(SignalLine {
                            name,
                            mux,
                            line: n,
                            text: t.to_string(),
                        });
                    }
                    // an unreadable SG_ line is kept out; the message goes on
                    continue;
                }
                _ => in_message = false,
            }
            let words: Vec<&str> = t
                .split(|c: char| c.is_whitespace() || c == ':' || c == ';')
                .filter(|w| !w.is_empty())
                .collect();
            match kw {
                "VAL_" if words.len() >= 3 => {
                    if let Some(id) = parse_number(words[1]) {
                        f.value_lines
                            .insert((id, words[2].to_string()), (n, t.to_string()));
                    }
                }
                "SIG_VALTYPE_" if words.len() >= 4 => {
                    if let (Some(id), Ok(kind)) = (parse_number(words[1]), words[3].parse::<u8>()) {
                        f.float_types.insert((id, words[2].to_string()), kind);
                    }
                }
                "SG_MUL_VAL_" if words.len() >= 4 => {
                    if let Some(id) = parse_number(words[1]) {
                        f.mux_values
                            .entry((id, words[2].to_string()))
                            .or_default()
                            .push((n, t.to_string()));
                    }
                }
                _ => {}
            }
            if quotes(line) % 2 == 1 && !unclosed.contains(&(i - 1)) {
                open_string = Some(i - 1);
            }
        }
        if let Some(from) = open_string {
            // a string opened on the last line: the file was cut short there (what followed,
            // value tables often, is missing)
            tracing::warn!(
                "{path}:{}: the file ends inside a quoted string: is it cut short?",
                from + 1
            );
        }
        f
    }

    pub fn path(&self) -> &str {
        &self.path
    }

    /// Number of messages indexed.
    pub fn message_count(&self) -> usize {
        self.messages.len()
    }

    /// (frame id, name) of every message, in file order.
    pub fn messages(&self) -> impl Iterator<Item = (u32, &str)> {
        self.messages.iter().map(|m| (m.id, m.name.as_str()))
    }

    /// The names of the signals of a message, in file order.
    pub fn signal_names(&self, message: &MessageRef) -> Result<Vec<String>, DbcError> {
        let m = self.message(message)?;
        Ok(m.signals.iter().map(|s| s.name.clone()).collect())
    }

    fn message(&self, r: &MessageRef) -> Result<&MessageEntry, DbcError> {
        let found: Vec<&MessageEntry> = match (r, r.as_id()) {
            (MessageRef::Name(name), _) if self.messages.iter().any(|m| &m.name == name) => {
                self.messages.iter().filter(|m| &m.name == name).collect()
            }
            (_, Some(id)) => self.messages.iter().filter(|m| m.id == id).collect(),
            _ => Vec::new(),
        };
        match found.as_slice() {
            [m] => Ok(m),
            [a, b, ..] => Err(DbcError::AmbiguousMessage {
                path: self.path.clone(),
                line: a.line,
                other_line: b.line,
                message: r.to_string(),
            }),
            [] => {
                let mut hint = String::new();
                if let MessageRef::Name(name) = r {
                    let lower = name.to_ascii_lowercase();
                    let similar: Vec<&str> = self
                        .messages
                        .iter()
                        .filter(|m| {
                            let l = m.name.to_ascii_lowercase();
                            l.contains(&lower) || lower.contains(&l)
                        })
                        .map(|m| m.name.as_str())
                        .take(5)
                        .collect();
                    if !similar.is_empty() {
                        hint = format!("; similar: {}", similar.join(", "));
                    }
                }
                if let Some((line, file)) = self.imports.first() {
                    hint.push_str(&format!(
                        "; this file imports {} other file(s) (line {line}: `{file}`) whose messages \
                         it does not hold: concatenate them into one DBC, as opendbc's generator does",
                        self.imports.len()
                    ));
                }
                if let Some((line, text)) = self.bad_headers.first() {
                    hint.push_str(&format!(
                        "; {} unreadable `BO_` line(s), the first on line {line}: `{}`",
                        self.bad_headers.len(),
                        text.chars().take(60).collect::<String>()
                    ));
                }
                Err(DbcError::NoMessage {
                    path: self.path.clone(),
                    message: r.to_string(),
                    hint,
                })
            }
        }
    }

    /// The signal `signal` of `message`, parsed and ready to decode, with the multiplexor
    /// conditions under which a frame carries it.
    pub fn signal(&self, message: &MessageRef, signal: &str) -> Result<DbcSignal, DbcError> {
        let m = self.message(message)?;
        self.signal_of(m, signal, 0)
    }

    fn signal_of(&self, m: &MessageEntry, signal: &str, depth: u8) -> Result<DbcSignal, DbcError> {
        let Some(sl) = m.signals.iter().find(|s| s.name == signal) else {
            let available: Vec<&str> = m.signals.iter().map(|s| s.name.as_str()).collect();
            return Err(DbcError::NoSignal {
                path: self.path.clone(),
                line: m.line,
                message: m.name.clone(),
                signal: signal.to_string(),
                available: if available.is_empty() {
                    "no readable signals".into()
                } else {
                    available.join(", ")
                },
            });
        };
        let bad = |reason: String| DbcError::BadSignal {
            path: self.path.clone(),
            line: sl.line,
            message: m.name.clone(),
            signal: signal.to_string(),
            reason,
        };
        if let Some(again) = m.signals.iter().filter(|s| s.name == signal).nth(1) {
            return Err(bad(format!(
                "defined again on line {} (another layout): which one is meant cannot be told",
                again.line
            )));
        }
        if depth > 8 {
            return Err(bad(
                "multiplexing nested more than 8 deep (or a cycle)".into()
            ));
        }
        let parsed =
            lines::signal(&sl.text).map_err(|e| bad(format!("not a valid `SG_` line ({e})")))?;
        let key = (m.dbc_id, signal.to_string());
        let kind = match self.float_types.get(&key) {
            Some(1) => RawKind::Float32,
            Some(2) => RawKind::Float64,
            _ if parsed.signed => RawKind::Signed,
            _ => RawKind::Unsigned,
        };
        let field =
            BitField::new(parsed.start_bit, parsed.size, parsed.big_endian, kind).map_err(bad)?;
        if u64::from(field.bytes) > m.size {
            return Err(bad(format!(
                "needs {} bytes, the message has {} (`BO_` line {})",
                field.bytes, m.size, m.line
            )));
        }
        if !(parsed.factor.is_finite() && parsed.offset.is_finite()) {
            return Err(bad("factor or offset is not a finite number".into()));
        }
        let conditions = self.conditions(m, sl, parsed.mux, depth)?;
        let value_names = self.value_names(m.dbc_id, signal);
        Ok(DbcSignal {
            message: m.name.clone(),
            id: m.id,
            message_size: m.size,
            name: signal.to_string(),
            field,
            factor: parsed.factor,
            offset: parsed.offset,
            min: parsed.min,
            max: parsed.max,
            unit: parsed.unit,
            conditions,
            value_names,
            line: sl.line,
        })
    }

    /// The multiplexing conditions of a signal (its own switch's conditions after it).
    fn conditions(
        &self,
        m: &MessageEntry,
        sl: &SignalLine,
        mux: Mux,
        depth: u8,
    ) -> Result<Vec<MuxCondition>, DbcError> {
        let value = match mux {
            Mux::On(v) | Mux::OnAndSwitch(v) => v,
            Mux::Plain | Mux::Switch => return Ok(Vec::new()),
        };
        let bad = |reason: String| DbcError::BadSignal {
            path: self.path.clone(),
            line: sl.line,
            message: m.name.clone(),
            signal: sl.name.clone(),
            reason,
        };
        // extended multiplexing: SG_MUL_VAL_ names the switch and its value ranges
        let explicit: Vec<MuxValues> = self
            .mux_values
            .get(&(m.dbc_id, sl.name.clone()))
            .map(|found| {
                found
                    .iter()
                    .filter_map(|(_, t)| lines::mul_val(t).ok())
                    .map(|(switch, ranges)| MuxValues { switch, ranges })
                    .collect()
            })
            .unwrap_or_default();
        let switches: Vec<(String, Vec<(u64, u64)>)> = if explicit.is_empty() {
            let candidates: Vec<&SignalLine> = m
                .signals
                .iter()
                .filter(|s| s.mux == "M" || (s.mux.starts_with('m') && s.mux.ends_with('M')))
                .collect();
            let plain: Vec<&&SignalLine> = candidates.iter().filter(|s| s.mux == "M").collect();
            let switch = match (plain.as_slice(), candidates.as_slice()) {
                ([one], _) => one.name.clone(),
                ([], [one]) => one.name.clone(),
                ([], []) => {
                    return Err(bad(format!(
                        "multiplexed (`{}`) but the message has no multiplexor `M`",
                        sl.mux
                    )));
                }
                _ => {
                    return Err(bad(
                        "the message has several multiplexors and no `SG_MUL_VAL_` line says which one applies"
                            .into(),
                    ));
                }
            };
            vec![(switch, vec![(value, value)])]
        } else {
            explicit
                .into_iter()
                .map(|mv| (mv.switch, mv.ranges))
                .collect()
        };
        let mut out = Vec::new();
        for (switch, ranges) in switches {
            if switch == sl.name {
                return Err(bad("multiplexed by itself".into()));
            }
            let sw = self.signal_of(m, &switch, depth + 1)?;
            if !matches!(sw.field.kind, RawKind::Unsigned | RawKind::Signed) {
                return Err(bad(format!("its multiplexor {switch} is a float")));
            }
            let declared = m
                .signals
                .iter()
                .any(|s| s.name == switch && s.mux.ends_with('M'));
            out.push(MuxCondition {
                switch_name: switch,
                field: sw.field,
                ranges,
                declared,
            });
            out.extend(sw.conditions);
        }
        Ok(out)
    }

    fn value_names(&self, dbc_id: u64, signal: &str) -> Vec<(i64, String)> {
        self.value_lines
            .get(&(dbc_id, signal.to_string()))
            .map(|(_, text)| lines::value_names(text))
            .unwrap_or_default()
    }
}

/// Resolves a DBC path given in a configuration file: relative to that file's directory.
pub fn resolve(config_path: Option<&Path>, dbc: &Path) -> PathBuf {
    if dbc.is_absolute() {
        return dbc.to_path_buf();
    }
    match config_path.and_then(Path::parent) {
        Some(dir) => dir.join(dbc),
        None => dbc.to_path_buf(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vehicle::field::Words;

    const TOYOTA: &str = r#"VERSION ""
BO_ 36 KINEMATICS: 8 XXX
 SG_ ACCEL_Y : 33|10@0+ (0.03589,-18.375) [0|65535] "m/s^2" XXX
 SG_ YAW_RATE : 1|10@0+ (0.244,-125) [0|65535] "deg/s" XXX

BO_ 180 SPEED: 8 XXX
 SG_ ENCODER : 39|8@0+ (1,0) [0|255] "" XXX
 SG_ SPEED : 47|16@0+ (0.01,0) [0|250] "km/h" XXX

BO_ 956 GEAR_PACKET: 8 XXX
 SG_ GEAR : 13|6@0+ (1,0) [0|63] "" XXX

CM_ SG_ 36 YAW_RATE "verify";
VAL_ 956 GEAR 0 "P" 1 "R" 2 "N" 3 "D" 4 "B" 16 "R" ;
"#;

    #[test]
    fn finds_messages_by_name_or_id_and_decodes_motorola_signals() {
        let f = DbcFile::index(TOYOTA, "toyota.dbc");
        assert_eq!(f.message_count(), 3);
        let yaw = f
            .signal(&MessageRef::Name("KINEMATICS".into()), "YAW_RATE")
            .unwrap();
        assert_eq!(
            (yaw.id, yaw.line, yaw.factor, yaw.offset),
            (36, 4, 0.244, -125.0)
        );
        // raw 512 -> 0.244 * 512 - 125
        let mut d = [0u8; 8];
        yaw.field.insert(&mut d, 512);
        assert_eq!(yaw.decode(Words::new(&d)), Some(512.0 * 0.244 - 125.0));
        let enc = f.signal(&MessageRef::Id(180), "ENCODER").unwrap();
        assert_eq!(enc.message, "SPEED");
        let by_hex = f.signal(&MessageRef::Name("0xB4".into()), "SPEED").unwrap();
        assert_eq!(by_hex.unit, "km/h");
        let gear = f
            .signal(&MessageRef::Name("GEAR_PACKET".into()), "GEAR")
            .unwrap();
        assert_eq!(gear.value_name(16), Some("R"));
    }

    #[test]
    fn a_missing_message_or_signal_names_the_file_the_line_and_what_is_there() {
        let f = DbcFile::index(TOYOTA, "toyota.dbc");
        let e = f
            .signal(&MessageRef::Name("SPEEDO".into()), "SPEED")
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "toyota.dbc: no message SPEEDO (no `BO_` line names it; similar: SPEED)"
        );
        let e = f
            .signal(&MessageRef::Name("SPEED".into()), "ENCODR")
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "toyota.dbc:6: message SPEED has no signal ENCODR (it has: ENCODER, SPEED)"
        );
    }

    #[test]
    fn extended_ids_are_frame_ids_with_the_flag() {
        let text = "BO_ 2566844926 WHEEL: 8 XXX\n SG_ W : 0|16@1+ (1,0) [0|0] \"\" XXX\n";
        let f = DbcFile::index(text, "x.dbc");
        let s = f.signal(&MessageRef::Name("WHEEL".into()), "W").unwrap();
        assert_eq!(s.id, (2566844926u32 & 0x1FFF_FFFF) | EXTENDED_FLAG);
        assert_eq!(frame_id(0x18FE_F100), Some(0x18FE_F100 | EXTENDED_FLAG));
        assert_eq!(frame_id(0x123), Some(0x123));
        assert_eq!(frame_id(u64::from(u32::MAX)), None);
    }

    #[test]
    fn simple_and_extended_multiplexing_become_conditions() {
        let text = r#"BO_ 100 MUXED: 8 XXX
 SG_ PAGE M : 0|4@1+ (1,0) [0|15] "" XXX
 SG_ A m0 : 8|8@1+ (1,0) [0|0] "" XXX
 SG_ B m1 : 8|8@1- (1,0) [0|0] "" XXX
BO_ 101 EXT: 8 XXX
 SG_ S1 M : 0|4@1+ (1,0) [0|0] "" XXX
 SG_ S2 m2M : 4|4@1+ (1,0) [0|0] "" XXX
 SG_ X m5 : 8|8@1+ (1,0) [0|0] "" XXX
SG_MUL_VAL_ 101 S2 S1 2-3;
SG_MUL_VAL_ 101 X S2 5-5, 7-9;
"#;
        let f = DbcFile::index(text, "m.dbc");
        let b = f.signal(&MessageRef::Name("MUXED".into()), "B").unwrap();
        assert_eq!(b.conditions.len(), 1);
        assert_eq!(
            b.decode(Words::new(&[1, 0xFE, 0, 0, 0, 0, 0, 0])),
            Some(-2.0)
        );
        assert_eq!(b.decode(Words::new(&[0, 0xFE, 0, 0, 0, 0, 0, 0])), None);
        let x = f.signal(&MessageRef::Name("EXT".into()), "X").unwrap();
        assert_eq!(x.conditions.len(), 2);
        // S1 = 3, S2 = 8, X = 0x42
        assert_eq!(
            x.decode(Words::new(&[0x83, 0x42, 0, 0, 0, 0, 0, 0])),
            Some(66.0)
        );
        // S1 = 4: S2 not present, neither is X
        assert_eq!(x.decode(Words::new(&[0x84, 0x42, 0, 0, 0, 0, 0, 0])), None);
        // S2 = 6: not in 5-5, 7-9
        assert_eq!(x.decode(Words::new(&[0x63, 0x42, 0, 0, 0, 0, 0, 0])), None);
    }

    #[test]
    fn float_signals_follow_sig_valtype() {
        let text = "BO_ 5 F: 8 XXX\n SG_ V : 0|32@1- (1,0) [0|0] \"\" XXX\nSIG_VALTYPE_ 5 V : 1;\n";
        let f = DbcFile::index(text, "f.dbc");
        let v = f.signal(&MessageRef::Id(5), "V").unwrap();
        assert_eq!(v.field.kind, RawKind::Float32);
        let mut d = [0u8; 8];
        d[..4].copy_from_slice(&(-2.25f32).to_le_bytes());
        assert_eq!(v.decode(Words::new(&d)), Some(-2.25));
    }

    #[test]
    fn resolve_is_relative_to_the_configuration_file() {
        assert_eq!(
            resolve(
                Some(Path::new("/etc/beacon-dr/car.toml")),
                Path::new("car.dbc")
            ),
            PathBuf::from("/etc/beacon-dr/car.dbc")
        );
        assert_eq!(
            resolve(Some(Path::new("car.toml")), Path::new("car.dbc")),
            PathBuf::from("car.dbc")
        );
        assert_eq!(
            resolve(None, Path::new("/x/car.dbc")),
            PathBuf::from("/x/car.dbc")
        );
    }
}
