//! The three DBC statements a mapping needs, parsed line by line:
//!
//! - `SG_ NAME [M|mK|mKM] : START|SIZE@ORDER SIGN (FACTOR,OFFSET) [MIN|MAX] "UNIT" RECEIVERS`
//! - `SG_MUL_VAL_ ID SIGNAL SWITCH A-B, C-D ;`
//! - `VAL_ ID SIGNAL V "NAME" V "NAME" ... ;`
//!
//! Why not the `can-dbc` crate at run time (it generates the contract's codec at build
//! time, and the tests use it as the reference for this parser on every signal line of every
//! opendbc file, `tests/vehicle_dbc.rs`): its PEG parser for the whole DBC grammar is about
//! 190 KiB of the ECU image (`tools/check-service.sh`: 2 MiB budget) to read a handful of
//! one-line statements, and it refuses a line for what a mapping does not need (a signal
//! line without receivers, a value table cut off). These functions accept what `can-dbc`
//! accepts for these statements, tolerate a missing receiver list and trailing `;`, and
//! say what is wrong and where in the line.

/// Multiplexing of a signal, as its line writes it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mux {
    Plain,
    /// `M`: the message's multiplexor switch.
    Switch,
    /// `mK`: present when the switch has the value K.
    On(u64),
    /// `mKM`: present when its switch has the value K, and itself a switch.
    OnAndSwitch(u64),
}

impl Mux {
    /// The indicator as written (`m` alone, seen in published files, is plain).
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "" | "m" => Some(Mux::Plain),
            "M" => Some(Mux::Switch),
            _ => {
                let rest = s.strip_prefix('m')?;
                let (digits, both) = match rest.strip_suffix('M') {
                    Some(d) => (d, true),
                    None => (rest, false),
                };
                let v = digits.parse().ok()?;
                Some(if both {
                    Mux::OnAndSwitch(v)
                } else {
                    Mux::On(v)
                })
            }
        }
    }
}

/// One `SG_` line.
#[derive(Debug, Clone, PartialEq)]
pub struct SignalLine {
    pub name: String,
    pub mux: Mux,
    pub start_bit: u64,
    pub size: u64,
    /// `@0`: Motorola (big-endian).
    pub big_endian: bool,
    pub signed: bool,
    pub factor: f64,
    pub offset: f64,
    pub min: f64,
    pub max: f64,
    pub unit: String,
}

/// A cursor over one line, with the position for messages.
struct P<'a> {
    s: &'a str,
    i: usize,
}

impl<'a> P<'a> {
    fn ws(&mut self) {
        while self.s[self.i..].starts_with([' ', '\t']) {
            self.i += 1;
        }
    }
    fn err(&self, what: &str) -> String {
        let near: String = self.s[self.i..].chars().take(12).collect();
        if near.is_empty() {
            format!(
                "at character {}: expected {what}, the line ends",
                self.i + 1
            )
        } else {
            format!(
                "at character {}: expected {what}, found `{near}`",
                self.i + 1
            )
        }
    }
    fn lit(&mut self, c: char, what: &str) -> Result<(), String> {
        self.ws();
        if self.s[self.i..].starts_with(c) {
            self.i += c.len_utf8();
            Ok(())
        } else {
            Err(self.err(what))
        }
    }
    /// A run of characters matching `f`.
    fn token(&mut self, f: impl Fn(char) -> bool) -> &'a str {
        self.ws();
        let start = self.i;
        while let Some(c) = self.s[self.i..].chars().next() {
            if !f(c) {
                break;
            }
            self.i += c.len_utf8();
        }
        &self.s[start..self.i]
    }
    fn ident(&mut self, what: &str) -> Result<&'a str, String> {
        let t = self.token(|c| c.is_ascii_alphanumeric() || c == '_');
        if t.is_empty() {
            Err(self.err(what))
        } else {
            Ok(t)
        }
    }
    fn uint(&mut self, what: &str) -> Result<u64, String> {
        let at = self.i;
        let t = self.token(|c| c.is_ascii_digit());
        t.parse().map_err(|_| {
            self.i = at;
            self.ws();
            self.err(what)
        })
    }
    /// A number as DBC files write them (`-67.67`, `1e-07`, `+1`, `.5`).
    fn number(&mut self, what: &str) -> Result<f64, String> {
        let at = self.i;
        let t = self.token(|c| c.is_ascii_digit() || matches!(c, '+' | '-' | '.' | 'e' | 'E'));
        match t.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => {
                self.i = at;
                self.ws();
                Err(self.err(what))
            }
        }
    }
    fn quoted(&mut self, what: &str) -> Result<&'a str, String> {
        self.lit('"', what)?;
        let start = self.i;
        let end = self.s[start..]
            .find('"')
            .ok_or_else(|| self.err("the closing `\"`"))?;
        self.i = start + end + 1;
        Ok(&self.s[start..start + end])
    }
}

/// Parses one `SG_` line (leading blanks allowed).
pub fn signal(line: &str) -> Result<SignalLine, String> {
    let mut p = P { s: line, i: 0 };
    p.ws();
    if !p.s[p.i..].starts_with("SG_") {
        return Err(p.err("`SG_`"));
    }
    p.i += 3;
    let name = p.ident("the signal's name")?.to_string();
    p.ws();
    let mux = if p.s[p.i..].starts_with(':') {
        Mux::Plain
    } else {
        let at = p.i;
        let t = p.token(|c| c.is_ascii_alphanumeric());
        Mux::parse(t).ok_or_else(|| {
            p.i = at;
            p.err("a multiplexer indicator (M, mK or mKM)")
        })?
    };
    p.lit(':', "`:`")?;
    let start_bit = p.uint("the start bit")?;
    p.lit('|', "`|` and the length")?;
    let size = p.uint("the length in bits")?;
    p.lit('@', "`@` and the byte order")?;
    let big_endian = match p.s[p.i..].chars().next() {
        Some('0') => true,
        Some('1') => false,
        _ => return Err(p.err("the byte order 0 (Motorola) or 1 (Intel)")),
    };
    p.i += 1;
    let signed = match p.s[p.i..].chars().next() {
        Some('-') => true,
        Some('+') => false,
        _ => return Err(p.err("the sign + or -")),
    };
    p.i += 1;
    p.lit('(', "`(` and the factor")?;
    let factor = p.number("the factor")?;
    p.lit(',', "`,` and the offset")?;
    let offset = p.number("the offset")?;
    p.lit(')', "`)`")?;
    p.lit('[', "`[` and the minimum")?;
    let min = p.number("the minimum")?;
    p.lit('|', "`|` and the maximum")?;
    let max = p.number("the maximum")?;
    p.lit(']', "`]`")?;
    let unit = p.quoted("the unit in quotes")?.to_string();
    // receivers: names separated by `,` or blanks; not needed, not required
    Ok(SignalLine {
        name,
        mux,
        start_bit,
        size,
        big_endian,
        signed,
        factor,
        offset,
        min,
        max,
        unit,
    })
}

/// `SG_MUL_VAL_ ID SIGNAL SWITCH A-B, C-D;` -> (switch, ranges).
pub fn mul_val(line: &str) -> Result<(String, Vec<(u64, u64)>), String> {
    let mut p = P { s: line, i: 0 };
    p.ws();
    if !p.s[p.i..].starts_with("SG_MUL_VAL_") {
        return Err(p.err("`SG_MUL_VAL_`"));
    }
    p.i += "SG_MUL_VAL_".len();
    p.uint("the message id")?;
    p.ident("the signal's name")?;
    let switch = p.ident("the multiplexor's name")?.to_string();
    let mut ranges = Vec::new();
    loop {
        let lo = p.uint("a value range A-B")?;
        p.lit('-', "`-` in the value range")?;
        let hi = p.uint("the end of the value range")?;
        ranges.push((lo, hi));
        p.ws();
        if p.s[p.i..].starts_with(',') {
            p.i += 1;
            continue;
        }
        break;
    }
    Ok((switch, ranges))
}

/// `VAL_ ID SIGNAL V "NAME" ... ;` -> the value names that could be read (a table cut off
/// keeps its complete pairs).
pub fn value_names(line: &str) -> Vec<(i64, String)> {
    let mut p = P { s: line, i: 0 };
    p.ws();
    let mut out = Vec::new();
    if !p.s[p.i..].starts_with("VAL_") {
        return out;
    }
    p.i += 4;
    if p.uint("the message id").is_err() || p.ident("the signal's name").is_err() {
        return out;
    }
    while let Ok(v) = p.number("a raw value") {
        if v.fract() != 0.0 {
            break;
        }
        let Ok(name) = p.quoted("a value name in quotes") else {
            break;
        };
        out.push((v as i64, name.to_string()));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn signal_lines_as_published_files_write_them() {
        let s = signal(r#" SG_ YAW_RATE : 1|10@0+ (0.244,-125) [0|65535] "deg/s" XXX"#).unwrap();
        assert_eq!(
            (
                s.start_bit,
                s.size,
                s.big_endian,
                s.signed,
                s.factor,
                s.offset
            ),
            (1, 10, true, false, 0.244, -125.0)
        );
        assert_eq!(
            (s.min, s.max, s.unit.as_str(), s.mux),
            (0.0, 65535.0, "deg/s", Mux::Plain)
        );
        let s = signal(r#"SG_ X m12M: 8|8@1- (1e-07,+0) [-1.5E3|.5] "°C""#).unwrap();
        assert_eq!(
            (s.mux, s.factor, s.min, s.max),
            (Mux::OnAndSwitch(12), 1e-7, -1500.0, 0.5)
        );
        assert_eq!(s.unit, "°C");
        assert_eq!(
            signal(r#"SG_ P M : 0|2@1+ (1,0) [0|3] "" A,B"#)
                .unwrap()
                .mux,
            Mux::Switch
        );
        assert_eq!(
            signal(r#"SG_ P m : 0|2@1+ (1,0) [0|3] "" A"#).unwrap().mux,
            Mux::Plain
        );
    }

    #[test]
    fn broken_lines_say_where() {
        assert_eq!(
            signal(" SG_ CAR_SPEED : 3|10@0- (1,0)  [1,0]").unwrap_err(),
            "at character 35: expected `|` and the maximum, found `,0]`"
        );
        assert_eq!(
            signal(r#" SG_ LH3_Zaehler : 12|4@4+ (1,0) [0|15] "" XXX"#).unwrap_err(),
            "at character 25: expected the byte order 0 (Motorola) or 1 (Intel), found `4+ (1,0) [0|`"
        );
        assert!(signal(r#"SG_ A : 0|8@1+ (1,0) [0|0] "unclosed"#).is_err());
        assert!(signal(r#"SG_ A : 0|8@1+ (nan,0) [0|0] """#).is_err());
    }

    #[test]
    fn multiplexor_values_and_value_names() {
        assert_eq!(
            mul_val("SG_MUL_VAL_ 2147483650 muxed_A_1 MUX_A 1-1, 3-5 ;").unwrap(),
            ("MUX_A".to_string(), vec![(1, 1), (3, 5)])
        );
        assert_eq!(
            value_names(r#"VAL_ 956 GEAR 0 "D" 1 "S" 16 "R" ;"#),
            vec![(0, "D".into()), (1, "S".into()), (16, "R".into())]
        );
        // cut off mid-table: the complete pairs
        assert_eq!(
            value_names(r#"VAL_ 934 X 3 "Second_Warning_Audio" 2 "System_Failure" 1 "#),
            vec![
                (3, "Second_Warning_Audio".into()),
                (2, "System_Failure".into())
            ]
        );
        assert_eq!(
            value_names(r#"VAL_ 1 X -1 "minus" ;"#),
            vec![(-1, "minus".into())]
        );
    }
}
