//! Cross-check of the codec against an independent DBC implementation, Python `cantools`
//! (driven by `tests/python/cantools_crosscheck.py`), using only `dbc/beacon_dr.dbc`:
//! 1. frames the project encodes decode in cantools to the project's physical values;
//! 2. frames cantools encodes from the same physical values are byte-identical to the
//!    project's and decode identically in the project;
//! 3. `python3 -m cantools decode dbc/beacon_dr.dbc` reads a candump log the project wrote.
//!
//! This test needs python3 with cantools and FAILS without them (it is never skipped):
//! run the test command of README.md (`tools/test.sh`), which installs cantools where missing.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Stdio};

use beacon_dr::candump::Writer;
use beacon_dr::frames::*;
use serde_json::{Value, json};

const DBC: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/dbc/beacon_dr.dbc");
const SCRIPT: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/python/cantools_crosscheck.py"
);

fn python() -> String {
    std::env::var("PYTHON").unwrap_or_else(|_| "python3".to_string())
}

/// Panics (fails the test) with instructions when python3 or cantools is missing.
fn require_cantools() {
    let ok = Command::new(python())
        .args(["-c", "import cantools"])
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        ok,
        "python3 with the `cantools` package is required by this test (it is not skipped).\n\
         Run the test command from README.md, `tools/test.sh`, which installs it (or `python3 -m pip install cantools`),\n\
         or set PYTHON to an interpreter that has cantools."
    );
}

fn run_script(mode: &str, dir: &Path, input: &Value) -> Value {
    let src = dir.join(format!("{mode}-in.json"));
    let dst = dir.join(format!("{mode}-out.json"));
    std::fs::write(&src, input.to_string()).unwrap();
    let out = Command::new(python())
        .arg(SCRIPT)
        .args([mode, DBC])
        .arg(&src)
        .arg(&dst)
        .output()
        .expect("python3 runs");
    assert!(
        out.status.success(),
        "cantools {mode} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(&std::fs::read_to_string(&dst).unwrap()).unwrap()
}

/// The physical value of every signal of `m` by DBC name (without the trailer).
fn signals_of(m: &Message) -> BTreeMap<&'static str, f64> {
    let b = |v: bool| f64::from(u8::from(v));
    let v: Vec<(&str, f64)> = match *m {
        Message::VehicleSpeedPulse(s) => vec![
            ("PulseCount", s.pulse_count.into()),
            ("Reverse", b(s.reverse)),
        ],
        Message::GyroYaw(s) => vec![
            ("RateVoltage", s.rate_voltage_mv),
            ("Temperature", s.temperature_c),
        ],
        Message::BeaconInfo(s) => match s.page {
            BeaconInfoPage::LatitudeDeg(lat) => vec![
                ("Page", 0.0),
                ("BeaconId", s.beacon_id.into()),
                ("Latitude", lat),
            ],
            BeaconInfoPage::LongitudeDeg(lon) => vec![
                ("Page", 1.0),
                ("BeaconId", s.beacon_id.into()),
                ("Longitude", lon),
            ],
        },
        Message::BeaconPassage(s) => vec![
            ("BeaconId", s.beacon_id.into()),
            ("DetectionDelay", s.detection_delay_s),
        ],
        Message::DrPosition(s) => {
            vec![("Latitude", s.latitude_deg), ("Longitude", s.longitude_deg)]
        }
        Message::DrStatus(s) => vec![
            ("Heading", s.heading_deg),
            ("Speed", s.speed_mps),
            ("ErrorRadius", s.error_radius_m),
            ("Mode", s.mode.into()),
            ("Stopped", b(s.stopped)),
            ("ZeroPointValid", b(s.zero_point_valid)),
            ("SensitivityValid", b(s.sensitivity_valid)),
            ("Corrected", b(s.corrected)),
        ],
        Message::DrLocal(s) => vec![("East", s.east_m), ("North", s.north_m)],
        Message::DrCalibration(s) => vec![
            ("ZeroPoint", s.zero_point_mv),
            ("Sensitivity", s.sensitivity_mv_per_dps),
            ("DistancePerPulse", s.distance_per_pulse_m),
        ],
        Message::DrDiag(s) => vec![
            ("CrcErrors", s.crc_errors.into()),
            ("DlcErrors", s.dlc_errors.into()),
            ("RangeErrors", s.range_errors.into()),
            ("CounterGaps", s.counter_gaps.into()),
            ("UnusablePassages", s.unusable_passages.into()),
            ("RejectedFixes", s.rejected_fixes.into()),
            ("DistanceSinceFix", s.distance_since_fix_m),
        ],
        Message::DrAccuracy(s) => vec![
            ("SigmaEast", s.sigma_east_m),
            ("SigmaNorth", s.sigma_north_m),
            ("Correlation", s.correlation),
            ("HeadingSigma", s.heading_sigma_deg),
        ],
        Message::DrFilter(s) => vec![
            ("YawBias", s.yaw_bias_dps),
            ("YawScaleError", s.yaw_scale_error),
            ("OdometerScaleError", s.odometer_scale_error),
            ("FixNis", s.fix_nis),
        ],
    };
    v.into_iter().collect()
}

fn has_trailer(id: u32) -> bool {
    sig::MESSAGES.iter().any(|m| m.id == id && m.has_trailer)
}

/// `signals_of` plus the trailer as read from the frame.
fn all_signals(f: &RawFrame) -> BTreeMap<&'static str, f64> {
    let mut s = signals_of(&decode_frame(f).expect("the project decodes its own frame"));
    if has_trailer(f.id) {
        s.insert("Counter", f64::from(f.data[6] >> 4));
        s.insert("Crc", f64::from(f.data[7]));
    }
    s
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 * a.abs().max(1.0)
}

/// Values on the signals' grids, covering both BEACON_INFO pages, negative Temperature and
/// the Latitude/Longitude extremes.
fn cases() -> Vec<Message> {
    let info = |beacon_id, page| Message::BeaconInfo(BeaconInfo { beacon_id, page });
    let status = |heading_deg, mode, flags: bool| {
        Message::DrStatus(DrStatus {
            heading_deg,
            speed_mps: 27.78,
            error_radius_m: 409.5,
            mode,
            stopped: flags,
            zero_point_valid: !flags,
            sensitivity_valid: flags,
            corrected: !flags,
        })
    };
    vec![
        Message::VehicleSpeedPulse(VehicleSpeedPulse {
            pulse_count: 0,
            reverse: false,
        }),
        Message::VehicleSpeedPulse(VehicleSpeedPulse {
            pulse_count: 65535,
            reverse: true,
        }),
        Message::GyroYaw(GyroYaw {
            rate_voltage_mv: 2496.5,
            temperature_c: 22.0,
        }),
        Message::GyroYaw(GyroYaw {
            rate_voltage_mv: 0.0,
            temperature_c: -40.5,
        }),
        Message::GyroYaw(GyroYaw {
            rate_voltage_mv: 6553.5,
            temperature_c: -327.68,
        }),
        Message::GyroYaw(GyroYaw {
            rate_voltage_mv: 1.2,
            temperature_c: 327.67,
        }),
        info(1, BeaconInfoPage::LatitudeDeg(35.6812362)),
        info(1, BeaconInfoPage::LongitudeDeg(139.7671248)),
        info(2, BeaconInfoPage::LatitudeDeg(90.0)),
        info(2, BeaconInfoPage::LongitudeDeg(180.0)),
        info(65535, BeaconInfoPage::LatitudeDeg(-90.0)),
        info(65535, BeaconInfoPage::LongitudeDeg(-180.0)),
        info(3, BeaconInfoPage::LatitudeDeg(-0.0000001)),
        Message::BeaconPassage(BeaconPassage {
            beacon_id: 65535,
            detection_delay_s: 6.5535,
        }),
        Message::BeaconPassage(BeaconPassage {
            beacon_id: 1,
            detection_delay_s: 0.0123,
        }),
        Message::DrPosition(DrPosition {
            latitude_deg: 90.0,
            longitude_deg: -180.0,
        }),
        Message::DrPosition(DrPosition {
            latitude_deg: -90.0,
            longitude_deg: 180.0,
        }),
        Message::DrPosition(DrPosition {
            latitude_deg: 35.0000001,
            longitude_deg: -0.0000001,
        }),
        status(359.99, 3, true),
        status(0.0, 0, false),
        status(123.45, 2, true),
        Message::DrLocal(DrLocal {
            east_m: -21474836.48,
            north_m: 21474836.47,
        }),
        Message::DrLocal(DrLocal {
            east_m: -0.01,
            north_m: 1234.56,
        }),
        Message::DrCalibration(DrCalibration {
            zero_point_mv: 2501.3,
            sensitivity_mv_per_dps: 24.875,
            distance_per_pulse_m: 0.39326,
        }),
        Message::DrDiag(DrDiag {
            crc_errors: 255,
            dlc_errors: 1,
            range_errors: 2,
            counter_gaps: 3,
            unusable_passages: 15,
            rejected_fixes: 4,
            distance_since_fix_m: 8190.0,
        }),
        Message::DrAccuracy(DrAccuracy {
            sigma_east_m: 655.35,
            sigma_north_m: 0.01,
            correlation: -1.0,
            heading_sigma_deg: 40.95,
        }),
        Message::DrAccuracy(DrAccuracy {
            sigma_east_m: 0.37,
            sigma_north_m: 1.25,
            correlation: 0.42,
            heading_sigma_deg: 0.31,
        }),
        Message::DrFilter(DrFilter {
            yaw_bias_dps: -0.4104,
            yaw_scale_error: 0.08,
            odometer_scale_error: -0.0123,
            fix_nis: 25.5,
        }),
        Message::DrFilter(DrFilter {
            yaw_bias_dps: -3.2768,
            yaw_scale_error: 0.32767,
            odometer_scale_error: 0.2047,
            fix_nis: 0.0,
        }),
    ]
}

fn encoded_cases() -> Vec<RawFrame> {
    let mut enc = Encoder::new();
    cases().iter().map(|m| enc.encode(m)).collect()
}

fn hex(d: &[u8]) -> String {
    d.iter().map(|b| format!("{b:02X}")).collect()
}

fn tempdir() -> tempfile::TempDir {
    tempfile::tempdir().unwrap()
}

#[test]
fn frames_the_project_encodes_decode_to_the_same_values_in_cantools() {
    require_cantools();
    let frames = encoded_cases();
    let input: Vec<Value> = frames
        .iter()
        .map(|f| json!({"id": f.id, "data": hex(f.payload())}))
        .collect();
    let out = run_script("decode", tempdir().path(), &Value::from(input));
    let out = out.as_array().unwrap();
    assert_eq!(out.len(), frames.len());
    for (f, got) in frames.iter().zip(out) {
        let name = got["name"].as_str().unwrap();
        let ours = decode_frame(f).unwrap();
        assert_eq!(name, ours.name());
        let theirs: BTreeMap<&str, f64> = got["signals"]
            .as_object()
            .unwrap()
            .iter()
            .map(|(k, v)| (k.as_str(), v.as_f64().unwrap()))
            .collect();
        let expected = all_signals(f);
        assert_eq!(
            theirs.keys().collect::<Vec<_>>(),
            expected.keys().collect::<Vec<_>>(),
            "{name}: signal set"
        );
        for (sig, want) in &expected {
            assert!(
                close(theirs[sig], *want),
                "{name}.{sig}: cantools {} vs project {want}",
                theirs[sig]
            );
        }
    }
}

#[test]
fn frames_cantools_encodes_are_identical_and_decode_identically_in_the_project() {
    require_cantools();
    let ours = encoded_cases();
    let input: Vec<Value> = cases()
        .iter()
        .zip(&ours)
        .map(|(m, f)| {
            let mut s = signals_of(m);
            if has_trailer(f.id) {
                s.insert("Counter", f64::from(f.data[6] >> 4));
            }
            json!({"name": m.name(), "signals": s})
        })
        .collect();
    let out = run_script("encode", tempdir().path(), &Value::from(input));
    let out = out.as_array().unwrap();
    assert_eq!(out.len(), ours.len());
    for ((m, mine), theirs) in cases().iter().zip(&ours).zip(out) {
        let mut data = [0u8; 8];
        let text = theirs["data"].as_str().unwrap();
        for (i, b) in data.iter_mut().enumerate() {
            *b = u8::from_str_radix(&text[2 * i..2 * i + 2], 16).unwrap();
        }
        let frame = RawFrame::classic(theirs["id"].as_u64().unwrap() as u32, data);
        assert_eq!(
            frame,
            *mine,
            "{}: cantools bytes {text} vs project {}",
            m.name(),
            hex(mine.payload())
        );
        let decoded = decode_frame(&frame).unwrap_or_else(|e| panic!("{}: {e}", m.name()));
        let (want, got) = (signals_of(m), signals_of(&decoded));
        for (sig, v) in &want {
            let spec = sig::MESSAGES
                .iter()
                .find(|s| s.id == frame.id)
                .and_then(|s| s.signals.iter().find(|x| x.name == *sig))
                .unwrap();
            assert!(
                (got[sig] - v).abs() <= spec.half_step() * 1.000001,
                "{}.{sig}: {} vs {v}",
                m.name(),
                got[sig]
            );
        }
    }
}

/// Parses one `cantools decode --single-line -c` line:
/// `(ts) can0 121#... :: GYRO_YAW(RateVoltage: 2496.5 mV, Temperature: 22.0 degC, ...)`.
fn parse_cantools_line(line: &str) -> (String, BTreeMap<String, f64>) {
    let (_, decoded) = line
        .split_once(" :: ")
        .unwrap_or_else(|| panic!("not decoded: {line}"));
    let (name, rest) = decoded.split_once('(').unwrap();
    let body = rest.strip_suffix(')').unwrap();
    let signals = body
        .split(", ")
        .map(|kv| {
            let (k, v) = kv.split_once(": ").unwrap();
            let number = v.split(' ').next().unwrap();
            (
                k.to_string(),
                number
                    .parse::<f64>()
                    .unwrap_or_else(|_| panic!("{kv} in {line}")),
            )
        })
        .collect();
    (name.to_string(), signals)
}

#[test]
fn cantools_decode_reads_a_candump_log_the_project_wrote() {
    require_cantools();
    let frames = encoded_cases();
    let dir = tempdir();
    let log = dir.path().join("drive.log");
    let mut w = Writer::new(std::fs::File::create(&log).unwrap(), "can0");
    for (i, f) in frames.iter().enumerate() {
        w.write(1_700_000_000_000_000 + 10_000 * i as i64, f)
            .unwrap();
    }
    w.flush().unwrap();
    drop(w);

    let decode = |extra: &[&str]| -> String {
        let out = Command::new(python())
            .args(["-m", "cantools", "decode"])
            .args(extra)
            .arg(DBC)
            .stdin(std::fs::File::open(&log).unwrap())
            .output()
            .expect("python3 -m cantools runs");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8(out.stdout).unwrap()
    };

    // Human-readable output (choices decoded): spot checks a reader would look for.
    let text = decode(&[]);
    for needle in [
        "GYRO_YAW(",
        "Temperature: -40.5 degC",
        "Temperature: -327.68 degC",
        "Latitude: 90.0 deg",
        "Latitude: -90.0 deg",
        "Longitude: 180.0 deg",
        "Longitude: -180.0 deg",
        "Page: 1",
        "Heading: 359.99 deg",
        "Mode: Calibrated",
        "DistanceSinceFix: 8190 m",
    ] {
        assert!(
            text.contains(needle),
            "`{needle}` missing in cantools decode output:\n{text}"
        );
    }

    // Machine comparison, line by line, against the project's own decode.
    let text = decode(&["--single-line", "--no-decode-choices"]);
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), frames.len(), "{text}");
    for (f, line) in frames.iter().zip(lines) {
        let (name, theirs) = parse_cantools_line(line);
        assert_eq!(name, decode_frame(f).unwrap().name());
        let expected = all_signals(f);
        assert_eq!(theirs.len(), expected.len(), "{line}");
        for (sig, want) in expected {
            assert!(
                close(theirs[sig], want),
                "{name}.{sig}: {} vs {want} in {line}",
                theirs[sig]
            );
        }
    }
}
