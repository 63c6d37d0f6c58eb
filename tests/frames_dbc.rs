//! The DBC against the contract (`docs/frame-contract.md`), written out here by hand and
//! independently of `build.rs`: a wrong edit of `dbc/beacon_dr.dbc` fails this test, and so
//! does a codec constant that drifted from the DBC.

use can_dbc::{
    AttributeValue, ByteOrder, Dbc, MessageId, MultiplexIndicator, NumericValue, ValueType,
};

/// (message, id, cycle ms, signals: (name, start, len, signed, factor, offset, min, max, unit))
type Sig = (
    &'static str,
    u64,
    u64,
    bool,
    f64,
    f64,
    f64,
    f64,
    &'static str,
);

const U: bool = false;
const S: bool = true;

fn contract() -> Vec<(&'static str, u32, u64, Vec<Sig>)> {
    let counter: Sig = ("Counter", 52, 4, U, 1.0, 0.0, 0.0, 15.0, "");
    let crc: Sig = ("Crc", 56, 8, U, 1.0, 0.0, 0.0, 255.0, "");
    let bit = |name| -> Sig { (name, 0, 1, U, 1.0, 0.0, 0.0, 1.0, "") };
    let at = |s: Sig, start| -> Sig { (s.0, start, s.2, s.3, s.4, s.5, s.6, s.7, s.8) };
    vec![
        (
            "VEHICLE_SPEED_PULSE",
            0x120,
            20,
            vec![
                ("PulseCount", 0, 16, U, 1.0, 0.0, 0.0, 65535.0, "pulse"),
                at(bit("Reverse"), 16),
                counter,
                crc,
            ],
        ),
        (
            "GYRO_YAW",
            0x121,
            10,
            vec![
                ("RateVoltage", 0, 16, U, 0.1, 0.0, 0.0, 6553.5, "mV"),
                ("Temperature", 16, 16, S, 0.01, 0.0, -327.68, 327.67, "degC"),
                counter,
                crc,
            ],
        ),
        (
            "BEACON_INFO",
            0x130,
            0,
            vec![
                ("Page", 0, 4, U, 1.0, 0.0, 0.0, 1.0, ""),
                ("BeaconId", 4, 16, U, 1.0, 0.0, 0.0, 65535.0, ""),
                ("Latitude", 20, 32, S, 1e-7, 0.0, -90.0, 90.0, "deg"),
                ("Longitude", 20, 32, S, 1e-7, 0.0, -180.0, 180.0, "deg"),
                counter,
                crc,
            ],
        ),
        (
            "BEACON_PASSAGE",
            0x131,
            0,
            vec![
                ("BeaconId", 0, 16, U, 1.0, 0.0, 0.0, 65535.0, ""),
                ("DetectionDelay", 16, 16, U, 0.0001, 0.0, 0.0, 6.5535, "s"),
                counter,
                crc,
            ],
        ),
        (
            "DR_POSITION",
            0x300,
            100,
            vec![
                ("Latitude", 0, 32, S, 1e-7, 0.0, -90.0, 90.0, "deg"),
                ("Longitude", 32, 32, S, 1e-7, 0.0, -180.0, 180.0, "deg"),
            ],
        ),
        (
            "DR_STATUS",
            0x301,
            100,
            vec![
                ("Heading", 0, 16, U, 0.01, 0.0, 0.0, 359.99, "deg"),
                ("Speed", 16, 16, U, 0.01, 0.0, 0.0, 655.35, "m/s"),
                ("ErrorRadius", 32, 12, U, 0.1, 0.0, 0.0, 409.5, "m"),
                ("Mode", 44, 4, U, 1.0, 0.0, 0.0, 3.0, ""),
                at(bit("Stopped"), 48),
                at(bit("ZeroPointValid"), 49),
                at(bit("SensitivityValid"), 50),
                at(bit("Corrected"), 51),
                counter,
                crc,
            ],
        ),
        (
            "DR_LOCAL",
            0x302,
            100,
            vec![
                ("East", 0, 32, S, 0.01, 0.0, -21474836.48, 21474836.47, "m"),
                (
                    "North",
                    32,
                    32,
                    S,
                    0.01,
                    0.0,
                    -21474836.48,
                    21474836.47,
                    "m",
                ),
            ],
        ),
        (
            "DR_CALIBRATION",
            0x303,
            1000,
            vec![
                ("ZeroPoint", 0, 16, U, 0.1, 0.0, 0.0, 6553.5, "mV"),
                (
                    "Sensitivity",
                    16,
                    16,
                    U,
                    0.001,
                    0.0,
                    0.0,
                    65.535,
                    "mV/(deg/s)",
                ),
                (
                    "DistancePerPulse",
                    32,
                    16,
                    U,
                    0.00001,
                    0.0,
                    0.0,
                    0.65535,
                    "m",
                ),
                counter,
                crc,
            ],
        ),
        (
            "DR_DIAG",
            0x304,
            1000,
            vec![
                ("CrcErrors", 0, 8, U, 1.0, 0.0, 0.0, 255.0, ""),
                ("DlcErrors", 8, 8, U, 1.0, 0.0, 0.0, 255.0, ""),
                ("RangeErrors", 16, 8, U, 1.0, 0.0, 0.0, 255.0, ""),
                ("CounterGaps", 24, 8, U, 1.0, 0.0, 0.0, 255.0, ""),
                ("UnusablePassages", 32, 4, U, 1.0, 0.0, 0.0, 15.0, ""),
                ("RejectedFixes", 36, 4, U, 1.0, 0.0, 0.0, 15.0, ""),
                ("DistanceSinceFix", 40, 12, U, 2.0, 0.0, 0.0, 8190.0, "m"),
                counter,
                crc,
            ],
        ),
        // the project's own outputs beyond the contract's list: the estimator's
        // uncertainty and calibration
        (
            "DR_ACCURACY",
            0x305,
            100,
            vec![
                ("SigmaEast", 0, 16, U, 0.01, 0.0, 0.0, 655.35, "m"),
                ("SigmaNorth", 16, 16, U, 0.01, 0.0, 0.0, 655.35, "m"),
                ("Correlation", 32, 8, S, 0.01, 0.0, -1.0, 1.0, ""),
                ("HeadingSigma", 40, 12, U, 0.01, 0.0, 0.0, 40.95, "deg"),
                counter,
                crc,
            ],
        ),
        (
            "DR_FILTER",
            0x306,
            1000,
            vec![
                ("YawBias", 0, 16, S, 0.0001, 0.0, -3.2768, 3.2767, "deg/s"),
                (
                    "YawScaleError",
                    16,
                    16,
                    S,
                    0.00001,
                    0.0,
                    -0.32768,
                    0.32767,
                    "",
                ),
                (
                    "OdometerScaleError",
                    32,
                    12,
                    S,
                    0.0001,
                    0.0,
                    -0.2048,
                    0.2047,
                    "",
                ),
                ("FixNis", 44, 8, U, 0.1, 0.0, 0.0, 25.5, ""),
                counter,
                crc,
            ],
        ),
    ]
}

fn dbc() -> Dbc {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/dbc/beacon_dr.dbc"))
        .expect("dbc/beacon_dr.dbc is readable");
    Dbc::try_from(text.as_str()).expect("dbc/beacon_dr.dbc parses")
}

fn num(v: &NumericValue) -> f64 {
    match *v {
        NumericValue::Uint(u) => u as f64,
        NumericValue::Int(i) => i as f64,
        NumericValue::Double(d) => d,
    }
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-12 * a.abs().max(b.abs()).max(1.0)
}

#[test]
fn dbc_has_exactly_the_contract_messages_and_signals() {
    let dbc = dbc();
    let expected = contract();
    let names: Vec<_> = dbc.messages.iter().map(|m| m.name.as_str()).collect();
    let want: Vec<_> = expected.iter().map(|m| m.0).collect();
    assert_eq!(names, want, "messages of the DBC");

    for (name, id, cycle, signals) in &expected {
        let m = dbc.messages.iter().find(|m| m.name == *name).unwrap();
        assert_eq!(m.id, MessageId::Standard(*id as u16), "{name}: 11-bit id");
        assert_eq!(m.size, 8, "{name}: DLC");
        let got: Vec<_> = m.signals.iter().map(|s| s.name.as_str()).collect();
        let want: Vec<_> = signals.iter().map(|s| s.0).collect();
        assert_eq!(got, want, "{name}: signals");
        for &(sig, start, len, signed, factor, offset, min, max, unit) in signals {
            let s = m.signals.iter().find(|s| s.name == sig).unwrap();
            let what = format!("{name}.{sig}");
            assert_eq!((s.start_bit, s.size), (start, len), "{what}: start|len");
            assert_eq!(s.byte_order, ByteOrder::LittleEndian, "{what}: Intel @1");
            let vt = if signed {
                ValueType::Signed
            } else {
                ValueType::Unsigned
            };
            assert_eq!(s.value_type, vt, "{what}: signedness");
            assert!(
                close(s.factor, factor) && close(s.offset, offset),
                "{what}: ({}, {})",
                s.factor,
                s.offset
            );
            assert!(
                close(num(&s.min), min) && close(num(&s.max), max),
                "{what}: [{}|{}]",
                s.min,
                s.max
            );
            assert_eq!(s.unit, unit, "{what}: unit");
            assert!(
                dbc.signal_comment(m.id, sig).is_some_and(|c| !c.is_empty()),
                "{what}: CM_"
            );
        }
        assert!(
            dbc.message_comment(m.id).is_some_and(|c| !c.is_empty()),
            "{name}: CM_"
        );
        match dbc.resolved_message_attribute(m.id, "GenMsgCycleTime") {
            Some(AttributeValue::Uint(v)) => assert_eq!(*v, *cycle, "{name}: GenMsgCycleTime"),
            Some(AttributeValue::Int(v)) => {
                assert_eq!(*v as u64, *cycle, "{name}: GenMsgCycleTime")
            }
            other => panic!("{name}: GenMsgCycleTime {other:?}"),
        }
    }
}

#[test]
fn beacon_info_is_multiplexed_by_page() {
    let dbc = dbc();
    let m = dbc
        .messages
        .iter()
        .find(|m| m.name == "BEACON_INFO")
        .unwrap();
    let mux = |n: &str| {
        m.signals
            .iter()
            .find(|s| s.name == n)
            .unwrap()
            .multiplexer_indicator
    };
    assert_eq!(mux("Page"), MultiplexIndicator::Multiplexor);
    assert_eq!(mux("Latitude"), MultiplexIndicator::MultiplexedSignal(0));
    assert_eq!(mux("Longitude"), MultiplexIndicator::MultiplexedSignal(1));
    for plain in ["BeaconId", "Counter", "Crc"] {
        assert_eq!(mux(plain), MultiplexIndicator::Plain, "{plain}");
    }
    // No other message is multiplexed.
    for other in dbc.messages.iter().filter(|o| o.name != "BEACON_INFO") {
        assert!(
            other
                .signals
                .iter()
                .all(|s| s.multiplexer_indicator == MultiplexIndicator::Plain),
            "{}",
            other.name
        );
    }
}

#[test]
fn nodes_senders_and_mode_values() {
    let dbc = dbc();
    let nodes: Vec<_> = dbc.nodes.iter().map(|n| n.0.as_str()).collect();
    for n in [
        "SPEED_ECU",
        "GYRO_ECU",
        "BEACON_RX",
        "DR_GATEWAY",
        "DR_CONSUMER",
    ] {
        assert!(nodes.contains(&n), "node {n} in {nodes:?}");
    }
    let sender = |name: &str| {
        dbc.messages
            .iter()
            .find(|m| m.name == name)
            .unwrap()
            .transmitter
            .clone()
    };
    assert_eq!(sender("VEHICLE_SPEED_PULSE").as_deref(), Some("SPEED_ECU"));
    assert_eq!(sender("GYRO_YAW").as_deref(), Some("GYRO_ECU"));
    assert_eq!(sender("BEACON_INFO").as_deref(), Some("BEACON_RX"));
    assert_eq!(sender("BEACON_PASSAGE").as_deref(), Some("BEACON_RX"));
    for out in [
        "DR_POSITION",
        "DR_STATUS",
        "DR_LOCAL",
        "DR_CALIBRATION",
        "DR_DIAG",
        "DR_ACCURACY",
        "DR_FILTER",
    ] {
        assert_eq!(sender(out).as_deref(), Some("DR_GATEWAY"), "{out}");
    }
    let modes = dbc
        .value_descriptions_for_signal(MessageId::Standard(0x301), "Mode")
        .expect("VAL_ for Mode");
    let ids: Vec<i64> = modes.iter().map(|v| v.id).collect();
    assert_eq!(ids, vec![0, 1, 2, 3]);
}

#[test]
fn the_codec_constants_are_the_dbc_numbers() {
    use beacon_dr::frames::sig;
    let dbc = dbc();
    assert_eq!(sig::MESSAGES.len(), dbc.messages.len());
    for (spec, m) in sig::MESSAGES.iter().zip(&dbc.messages) {
        assert_eq!((spec.name, spec.id), (m.name.as_str(), m.id.raw()));
        assert_eq!(spec.signals.len(), m.signals.len(), "{}", m.name);
        for (c, s) in spec.signals.iter().zip(&m.signals) {
            assert_eq!(
                (c.name, u64::from(c.start), u64::from(c.len)),
                (s.name.as_str(), s.start_bit, s.size)
            );
            assert_eq!(c.signed, s.value_type == ValueType::Signed, "{}", s.name);
            assert!(
                close(c.factor, s.factor) && close(c.min, num(&s.min)) && close(c.max, num(&s.max))
            );
        }
    }
}
