//! The runtime DBC reader against what published DBC files contain.
//!
//! 1. Hand-written snippets, one per quirk found in opendbc's history (each would make
//!    `can-dbc` or strict cantools refuse the whole file): the mapping still finds what it
//!    needs, and a broken line of a signal it does need is reported with the file, the
//!    line, the message and the signal.
//! 2. Every real DBC under `../shared/realdata/` (and, when `BEACON_DR_DBC_DIR` names a
//!    directory, every `*.dbc` below it, e.g. a checkout of commaai/opendbc): every signal
//!    of every message is compiled or refused with an error, never a panic; with cantools
//!    available, random payloads of every message decode identically in both (ours and
//!    cantools loading the file non-strictly). Skipped with a line when there are none.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use beacon_dr::vehicle::field::Words;
use beacon_dr::vehicle::{DbcError, DbcFile, MessageRef};

fn name(s: &str) -> MessageRef {
    MessageRef::Name(s.to_string())
}

/// A DBC with the quirks seen in published opendbc files around two clean messages.
const QUIRKY: &str = "VERSION \"\"\r
\r
NS_ :\r
    CM_\r
    BA_DEF_\r
\r
BS_:\r
BU_: XXX NEO RADAR\r
\r
BO_ 36 KINEMATICS: 8 XXX\r
 SG_ YAW_RATE : 1|10@0+ (0.244,-125) [0|65535] \"deg/s\" XXX\r
 SG_ CAR_SPEED : 3|10@0- (1,0)  [1,0]\r
 SG_ LH3_Zaehler : 12|4@4+ (1,0) [0|15] \"\" XXX\r
 SG_ NO_RECEIVER : 40|8@1+ (1,0) [0|0] \"\"\r
\r
BO_ 180 SPEED: 8 XXX\r
 SG_ ENCODER : 39|8@0+ (1,0) [0|255] \"\" XXX\r
 SG_ SPEED : 47|16@0+ (0.01,0) [0|250] \"km/h\" XXX\r
\r
BO_TX_BU_ 0xE4 : NEO,RADAR;\r
CM BO_ STEERING_IPAS_COMMA \"Copy of msg 614 so we can do angle control\";\r
CM_ BO 456 \"not sure which bit enables cruise\";\r
CM_ SG_ 450 EPB_STATE \"3 \"engaged\" 2 \"disengaging\" 1 \"engaging\" 0 \"disengaged\"\";\r
CM_ SG_ 780 CRUISE_SPEED 255 \"no_speed\" 252 \"stopped\" ;\r
CM_ SG_ 835 PERMIT_BRAKING \"this was \"SET_ME_1\" and is hardcoded\";\r
CM_ SG_ 36 YAW_RATE \"a comment over\r
two lines, with a definition inside:\r
BO_ 999 FAKE: 8 XXX\r
 SG_ FAKE_SIG : 0|8@1+ (1,0) [0|0] \\\"\\\" XXX\";\r
VAL_ 934 SodSnsLeft_D_Stat 3 \"Second_Warning_Audio\" 2 \"System_Failure\" 1 \r
VAL_ 180 ENCODER 0 \"zero\" ;\r
";

#[test]
fn published_quirks_do_not_stop_the_signals_a_mapping_needs() {
    let f = DbcFile::index(QUIRKY, "quirky.dbc");
    // the two real messages and nothing from inside the comment
    let names: Vec<&str> = f.messages().map(|(_, n)| n).collect();
    assert_eq!(names, vec!["KINEMATICS", "SPEED"]);
    let yaw = f.signal(&name("KINEMATICS"), "YAW_RATE").unwrap();
    assert_eq!((yaw.line, yaw.factor, yaw.offset), (11, 0.244, -125.0));
    let enc = f.signal(&name("SPEED"), "ENCODER").unwrap();
    assert_eq!(enc.value_name(0), Some("zero"));
    // a signal line without receivers is read
    let nr = f.signal(&name("KINEMATICS"), "NO_RECEIVER").unwrap();
    assert_eq!((nr.field.shift, nr.field.len), (40, 8));
    assert!(
        f.signal(&MessageRef::Id(999), "FAKE_SIG").is_err(),
        "definitions inside a comment are not definitions"
    );
}

#[test]
fn a_broken_line_of_a_mapped_signal_names_file_line_message_and_signal() {
    let f = DbcFile::index(QUIRKY, "quirky.dbc");
    let e = f.signal(&name("KINEMATICS"), "CAR_SPEED").unwrap_err();
    let text = e.to_string();
    assert!(
        text.starts_with(
            "quirky.dbc:12: signal CAR_SPEED of message KINEMATICS: not a valid `SG_` line"
        ),
        "{text}"
    );
    let e = f.signal(&name("KINEMATICS"), "LH3_Zaehler").unwrap_err();
    assert!(matches!(e, DbcError::BadSignal { line: 13, .. }), "{e}");
}

#[test]
fn an_unclosed_quote_does_not_swallow_the_definitions_after_it() {
    let text = "CM_ SG_ 1 X \"a comment that never ends;\n\
                more comment\n\
                BO_ 100 AFTER: 8 XXX\n \
                SG_ A : 0|8@1+ (1,0) [0|0] \"\" XXX\n\
                SIG_VALTYPE_ 100 A : 1;\n";
    let f = DbcFile::index(text, "open.dbc");
    let names: Vec<&str> = f.messages().map(|(_, n)| n).collect();
    assert_eq!(names, vec!["AFTER"]);
    assert!(
        f.signal(&name("AFTER"), "A").is_err(),
        "8 bits cannot be a 32-bit float"
    );
}

#[test]
fn missing_files_messages_and_duplicates_are_reported_not_panicked_on() {
    let e = DbcFile::load(Path::new("/nonexistent/car.dbc")).unwrap_err();
    assert!(
        e.to_string()
            .starts_with("cannot read DBC /nonexistent/car.dbc:"),
        "{e}"
    );
    let f = DbcFile::index("garbage\n\u{0}\u{1}BO_ x\nBO_ 12 NAME 8\n", "bad.dbc");
    let e = f.signal(&name("NAME"), "A").unwrap_err();
    assert_eq!(
        e.to_string(),
        "bad.dbc: no message NAME (no `BO_` line names it; 1 unreadable `BO_` line(s), the first on line 3: `BO_ 12 NAME 8`)"
    );
    // an opendbc generator source without the files it imports
    let f = DbcFile::index(
        "CM_ \"IMPORT _honda_common.dbc\";\nBO_ 464 WHEEL_SPEEDS: 8 VSA\n",
        "honda_civic_touring_2016_can.dbc",
    );
    let e = f.signal(&name("GEARBOX"), "GEAR_SHIFTER").unwrap_err();
    assert_eq!(
        e.to_string(),
        "honda_civic_touring_2016_can.dbc: no message GEARBOX (no `BO_` line names it; this file \
         imports 1 other file(s) (line 1: `_honda_common.dbc`) whose messages it does not hold: \
         concatenate them into one DBC, as opendbc's generator does)"
    );
    let dup = "BO_ 1 TWICE: 8 X\n SG_ A : 0|8@1+ (1,0) [0|0] \"\" X\nBO_ 2 TWICE: 8 X\n SG_ A : 8|8@1+ (1,0) [0|0] \"\" X\n SG_ B : 0|8@1+ (1,0) [0|0] \"\" X\n SG_ B : 16|2@1+ (1,0) [0|0] \"\" X\n";
    let f = DbcFile::index(dup, "dup.dbc");
    let e = f.signal(&name("TWICE"), "A").unwrap_err();
    assert_eq!(
        e.to_string(),
        "dup.dbc:1: message TWICE is defined again on line 3: name it by id"
    );
    assert_eq!(f.signal(&MessageRef::Id(2), "A").unwrap().field.shift, 8);
    assert_eq!(f.signal(&name("0x2"), "A").unwrap().field.shift, 8);
    // a signal name twice in one message (seen in opendbc's history)
    let e = f.signal(&MessageRef::Id(2), "B").unwrap_err();
    assert_eq!(
        e.to_string(),
        "dup.dbc:5: signal B of message TWICE: defined again on line 6 (another layout): which one is meant cannot be told"
    );
}

#[test]
fn bytes_that_are_not_utf8_are_tolerated() {
    let mut bytes = b"BO_ 5 TEMP: 8 X\n SG_ T : 0|8@1- (0.5,-40) [0|0] \"".to_vec();
    bytes.push(0xB0); // cp1252 degree sign
    bytes.extend_from_slice(b"C\" X\nCM_ SG_ 5 T \"caf\xe9\";\n");
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("cp1252.dbc");
    std::fs::write(&p, &bytes).unwrap();
    let f = DbcFile::load(&p).unwrap();
    let t = f.signal(&name("TEMP"), "T").unwrap();
    assert_eq!(
        t.decode(Words::new(&[0xFE, 0, 0, 0, 0, 0, 0, 0])),
        Some(-41.0)
    );
}

#[test]
fn extended_ids_either_way_and_a_message_above_8_bytes() {
    let text = "BO_ 2566844926 J1939: 8 X\n SG_ S : 0|16@1+ (0.1,0) [0|0] \"\" X\n\
                BO_ 4096 BARE_29BIT: 8 X\n SG_ S : 0|8@1+ (1,0) [0|0] \"\" X\n\
                BO_ 80 FD: 64 X\n SG_ LATE : 500|8@1+ (1,0) [0|0] \"\" X\n";
    let f = DbcFile::index(text, "ext.dbc");
    let s = f.signal(&name("J1939"), "S").unwrap();
    assert_eq!(s.id, 0x18FE_F1FE | 0x8000_0000);
    let s = f.signal(&name("BARE_29BIT"), "S").unwrap();
    assert_eq!(s.id, 0x1000 | 0x8000_0000);
    // a CAN FD message's signal past byte 7 is read from its own 8-byte window
    let late = f.signal(&name("FD"), "LATE").unwrap();
    assert_eq!(
        (late.field.window, late.field.shift, late.field.bytes),
        (56, 52, 64)
    );
    let mut d = [0u8; 64];
    d[62] = 0xA0;
    d[63] = 0x0B;
    assert_eq!(late.decode(Words::new(&d)), Some(f64::from(0xBAu8)));
    // ... and beyond 64 bytes it is refused
    let text = "BO_ 81 FD2: 64 X\n SG_ PAST : 510|8@1+ (1,0) [0|0] \"\" X\n";
    let e = DbcFile::index(text, "fd.dbc")
        .signal(&name("FD2"), "PAST")
        .unwrap_err();
    assert!(e.to_string().contains("past byte 63"), "{e}");
}

// ---- real files -------------------------------------------------------------------------

fn dbc_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return;
    };
    let mut entries: Vec<_> = rd.flatten().map(|e| e.path()).collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            dbc_files(&p, out);
        } else if p.extension().is_some_and(|e| e.eq_ignore_ascii_case("dbc")) {
            out.push(p);
        }
    }
}

fn python() -> String {
    std::env::var("PYTHON").unwrap_or_else(|_| "python3".to_string())
}

fn have_cantools() -> bool {
    Command::new(python())
        .args(["-c", "import cantools"])
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// A small deterministic generator (xorshift) for payloads.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
}

#[derive(Default)]
struct Tally {
    files: usize,
    messages: usize,
    signals: usize,
    refused: Vec<String>,
    compared_values: usize,
    cantools_unloadable: Vec<String>,
    /// Signals whose `SG_MUL_VAL_` switch is not marked `M`: we follow the condition,
    /// cantools never decodes them.
    undeclared_mux: usize,
    /// Signals whose line our parser and `can-dbc` both read, compared field by field.
    same_as_can_dbc: usize,
    /// Files `can-dbc` refuses as a whole (our reader reads their signals regardless).
    can_dbc_refused: usize,
}

/// Our signal lines against `can-dbc`'s reading of the whole file (where it reads it):
/// layout, sign, scaling, range and unit of every signal we compile.
fn compare_with_can_dbc(path: &Path, f: &DbcFile, t: &mut Tally) {
    let bytes = std::fs::read(path).unwrap();
    let text = String::from_utf8_lossy(&bytes);
    let Ok(d) = can_dbc::Dbc::try_from(text.as_ref()) else {
        t.can_dbc_refused += 1;
        return;
    };
    for m in &d.messages {
        let Some(id) = beacon_dr::vehicle::dbc::frame_id(u64::from(m.id.raw())) else {
            continue;
        };
        let r = MessageRef::Id(id);
        for s in &m.signals {
            // duplicates and signals beyond a classic frame are refused by us, named
            let Ok(ours) = f.signal(&r, &s.name) else {
                continue;
            };
            let num = |v: &can_dbc::NumericValue| match *v {
                can_dbc::NumericValue::Uint(u) => u as f64,
                can_dbc::NumericValue::Int(i) => i as f64,
                can_dbc::NumericValue::Double(d) => d,
            };
            let field = beacon_dr::vehicle::field::BitField::new(
                s.start_bit,
                s.size,
                s.byte_order == can_dbc::ByteOrder::BigEndian,
                ours.field.kind,
            )
            .unwrap();
            let signed = s.value_type == can_dbc::ValueType::Signed;
            let ours_signed = ours.field.kind == beacon_dr::vehicle::field::RawKind::Signed;
            let floats = matches!(
                ours.field.kind,
                beacon_dr::vehicle::field::RawKind::Float32
                    | beacon_dr::vehicle::field::RawKind::Float64
            );
            assert!(
                ours.field == field
                    && (floats || ours_signed == signed)
                    && ours.factor.to_bits() == s.factor.to_bits()
                    && ours.offset.to_bits() == s.offset.to_bits()
                    && ours.min == num(&s.min)
                    && ours.max == num(&s.max)
                    && ours.unit == s.unit,
                "{}:{} {}.{}: ours {ours:?}, can-dbc {s:?}",
                path.display(),
                ours.line,
                m.name,
                s.name
            );
            t.same_as_can_dbc += 1;
        }
    }
}

/// Compiles every signal of `path`; with cantools, compares random payloads.
fn check_file(path: &Path, cantools: bool, t: &mut Tally) {
    let f = match DbcFile::load(path) {
        Ok(f) => f,
        Err(e) => {
            t.refused.push(e.to_string());
            return;
        }
    };
    t.files += 1;
    let mut compiled = Vec::new();
    for (id, msg) in f.messages() {
        t.messages += 1;
        let r = MessageRef::Id(id);
        let sigs = match f.signal_names(&r) {
            Ok(s) => s,
            Err(e) => {
                // duplicate ids: named by the error, the file is still usable otherwise
                t.refused.push(e.to_string());
                continue;
            }
        };
        let mut ok = Vec::new();
        for s in sigs {
            t.signals += 1;
            match f.signal(&r, &s) {
                Ok(sig) => ok.push(sig),
                Err(e) => t.refused.push(e.to_string()),
            }
        }
        compiled.push((id, msg.to_string(), ok));
    }
    compare_with_can_dbc(path, &f, t);
    if !cantools {
        return;
    }
    // random payloads of every message, classic and CAN FD, with the multiplexors' values
    // drawn too
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15 ^ path.to_string_lossy().len() as u64);
    let mut frames = Vec::new();
    for (id, _, sigs) in &compiled {
        if sigs.is_empty() || sigs[0].message_size > 64 {
            continue;
        }
        for _ in 0..8 {
            let mut data = [0u8; 64];
            for chunk in data.chunks_mut(8) {
                chunk.copy_from_slice(&rng.next().to_le_bytes());
            }
            let size = sigs[0].message_size as usize;
            data[size..].fill(0);
            frames.push((*id, data, size));
        }
    }
    if frames.is_empty() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("in.json");
    let output = dir.path().join("out.json");
    let items: Vec<serde_json::Value> = frames
        .iter()
        .map(|(id, d, n)| {
            let hex: String = d[..*n].iter().map(|b| format!("{b:02X}")).collect();
            serde_json::json!([id, hex])
        })
        .collect();
    std::fs::write(&input, serde_json::Value::Array(items).to_string()).unwrap();
    let st = Command::new(python())
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/python/vehicle_crosscheck.py"
        ))
        .arg("frames")
        .arg(path)
        .arg(&input)
        .arg(&output)
        .stderr(Stdio::null())
        .status()
        .unwrap();
    if !st.success() {
        t.cantools_unloadable.push(path.display().to_string());
        return;
    }
    let theirs: Vec<serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(&output).unwrap()).unwrap();
    let by_id: BTreeMap<u32, &Vec<_>> = compiled.iter().map(|(id, _, s)| (*id, s)).collect();
    for ((id, data, _), t_values) in frames.iter().zip(&theirs) {
        let Some(tv) = t_values.as_object() else {
            continue; // cantools could not decode this frame
        };
        let w = Words::new(&data[..]);
        for s in by_id[id].iter() {
            if s.conditions.iter().any(|c| !c.declared) {
                t.undeclared_mux += 1;
                continue;
            }
            let ours = s.decode(w);
            let theirs = tv
                .get(&s.name)
                .map(|v| v.as_str().unwrap().parse::<f64>().unwrap());
            match (ours, theirs) {
                (Some(a), Some(b)) => {
                    assert!(
                        a.to_bits() == b.to_bits() || (a == b) || (a.is_nan() && b.is_nan()),
                        "{}: {} {}.{} on {:02X?}: ours {a:?}, cantools {b:?}",
                        path.display(),
                        id,
                        s.message,
                        s.name,
                        &data[..]
                    );
                    t.compared_values += 1;
                }
                (None, None) => {}
                (a, b) => panic!(
                    "{}: {}.{} on {:02X?}: present ours {}, cantools {}",
                    path.display(),
                    s.message,
                    s.name,
                    &data[..],
                    a.is_some(),
                    b.is_some()
                ),
            }
        }
    }
}

#[test]
fn real_dbc_files_compile_or_are_refused_and_decode_as_cantools_does() {
    let mut files = Vec::new();
    dbc_files(
        Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/realdata")),
        &mut files,
    );
    if let Ok(dir) = std::env::var("BEACON_DR_DBC_DIR") {
        dbc_files(Path::new(&dir), &mut files);
    }
    if files.is_empty() {
        eprintln!(
            "SKIPPED real_dbc_files_compile_or_are_refused_and_decode_as_cantools_does: no DBC under ../shared/realdata and BEACON_DR_DBC_DIR unset"
        );
        return;
    }
    let cantools = have_cantools();
    if !cantools {
        eprintln!("(cantools not available: real DBCs compiled, not cross-checked)");
    }
    let mut t = Tally::default();
    for f in &files {
        check_file(f, cantools, &mut t);
    }
    let mut summary = std::io::stderr().lock();
    let _ = writeln!(
        summary,
        "real DBCs: {} files, {} messages, {} signals; {} refused with an error; {} signal lines read as can-dbc reads them ({} files can-dbc refuses); {} values compared with cantools ({} files cantools could not load; {} decodes skipped: multiplexed by a switch not marked `M`)",
        t.files,
        t.messages,
        t.signals,
        t.refused.len(),
        t.same_as_can_dbc,
        t.can_dbc_refused,
        t.compared_values,
        t.cantools_unloadable.len(),
        t.undeclared_mux
    );
    // refusals by kind (the reason without names and numbers), with one example each
    let mut kinds: BTreeMap<String, (usize, &String)> = BTreeMap::new();
    for r in &t.refused {
        let reason = r.rsplit(": ").next().unwrap_or(r);
        let kind: String = reason
            .chars()
            .map(|c| if c.is_ascii_digit() { '#' } else { c })
            .collect();
        kinds.entry(kind).or_insert((0, r)).0 += 1;
    }
    for (kind, (n, example)) in &kinds {
        let _ = writeln!(
            summary,
            "  refused {n:>5} x {kind}\n          e.g. {example}"
        );
    }
    assert!(t.files > 0);
}
