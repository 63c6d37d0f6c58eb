//! Property tests of the vehicle mapping: random frames and DBC-edge payloads (all ones,
//! the sign bit alone, all zeros, a counter at its wrap, NaN and infinite floats) never
//! panic it, never give a non-finite or implausible input, and never make the node's
//! outputs non-finite; random DBC text never panics the reader.

use beacon_dr::bus::Port;
use beacon_dr::config::Config;
use beacon_dr::frames::{Message, RawFrame, decode_frame};
use beacon_dr::node::Node;
use beacon_dr::vehicle::{DbcFile, MessageRef, Outcome, VehicleMapping};
use proptest::prelude::*;

/// Every decoding path: Motorola and Intel, signed, 64-bit, IEEE floats, multiplexing, a
/// 29-bit id.
const DBC: &str = r#"
BO_ 36 KINEMATICS: 8 XXX
 SG_ YAW_RATE : 1|10@0+ (0.244,-125) [0|65535] "deg/s" XXX
BO_ 37 FLOATS: 8 XXX
 SG_ YAW_F32 : 0|32@1- (1,0) [0|0] "rad/s" XXX
 SG_ SPEED_F32 : 32|32@1- (1,0) [0|0] "m/s" XXX
BO_ 38 WIDE: 8 XXX
 SG_ YAW_I64 : 0|64@1- (1e-18,0) [0|0] "deg/s" XXX
BO_ 39 DOUBLE: 8 XXX
 SG_ SPEED_F64 : 7|64@0- (1,0) [0|0] "km/h" XXX
BO_ 180 SPEED: 8 XXX
 SG_ ENCODER : 39|8@0+ (1,0) [0|255] "" XXX
 SG_ SPEED : 47|16@0+ (0.01,0) [0|250] "km/h" XXX
BO_ 181 WHEELS: 8 XXX
 SG_ PAGE M : 0|2@1+ (1,0) [0|3] "" XXX
 SG_ FL m0 : 8|16@1+ (1,0) [0|65535] "" XXX
 SG_ FR m1 : 8|16@1+ (1,0) [0|65535] "" XXX
 SG_ RL : 24|12@1- (1,0) [0|0] "" XXX
BO_ 956 GEAR_PACKET: 8 XXX
 SG_ GEAR : 13|6@0+ (1,0) [0|63] "" XXX
BO_ 2566844926 EXT: 8 XXX
 SG_ S : 0|16@1- (0.5,-3) [0|0] "km/h" XXX
SIG_VALTYPE_ 37 YAW_F32 : 1;
SIG_VALTYPE_ 37 SPEED_F32 : 1;
SIG_VALTYPE_ 39 SPEED_F64 : 2;
"#;

/// A mapping per decoding path: (yaw message, yaw signal, yaw unit, distance section).
fn configs() -> Vec<Config> {
    let yaws = [
        ("KINEMATICS", "YAW_RATE", "deg/s"),
        ("FLOATS", "YAW_F32", "rad/s"),
        ("WIDE", "YAW_I64", "deg/s"),
    ];
    let distances = [
        "kind = \"counter\"\nmessage = \"SPEED\"\nsignals = [\"ENCODER\"]\nbits = 8\nmetres_per_count = 0.05",
        "kind = \"counter\"\nmessage = \"WHEELS\"\nsignals = [\"FL\", \"FR\", \"RL\"]\nbits = 12\nmetres_per_count = 0.02",
        "kind = \"speed\"\nmessage = \"FLOATS\"\nsignals = [\"SPEED_F32\"]\nunit = \"m/s\"",
        "kind = \"speed\"\nmessage = \"DOUBLE\"\nsignals = [\"SPEED_F64\"]\nunit = \"km/h\"",
        "kind = \"speed\"\nmessage = \"EXT\"\nsignals = [\"S\"]\nunit = \"km/h\"",
    ];
    let mut out = Vec::new();
    for (i, (m, s, u)) in yaws.iter().enumerate() {
        for (j, d) in distances.iter().enumerate() {
            let positive = if (i + j) % 2 == 0 { "left" } else { "right" };
            let text = format!(
                "[vehicle_bus]\ninterface = \"can0\"\ndbc = \"x.dbc\"\n\
                 [vehicle_bus.yaw_rate]\nmessage = \"{m}\"\nsignal = \"{s}\"\nunit = \"{u}\"\npositive = \"{positive}\"\n\
                 [vehicle_bus.distance]\n{d}\n\
                 [vehicle_bus.reverse]\nmessage = \"GEAR_PACKET\"\nsignal = \"GEAR\"\nvalues = [16, 63]\n"
            );
            out.push(Config::from_toml_str(&text, "props").unwrap());
        }
    }
    out
}

fn mapping(cfg: &Config) -> VehicleMapping {
    VehicleMapping::new(
        cfg.vehicle_bus.as_ref().unwrap(),
        &DbcFile::index(DBC, "props.dbc"),
    )
    .unwrap()
}

const IDS: [u32; 10] = [
    36,
    37,
    38,
    39,
    180,
    181,
    956,
    (2566844926 & 0x1FFF_FFFF) | 0x8000_0000,
    0x130,
    0x7FF,
];

/// DBC-edge bytes mixed with random ones.
fn byte() -> impl Strategy<Value = u8> {
    prop_oneof![
        Just(0x00u8),
        Just(0xFF),
        Just(0x80),
        Just(0x7F),
        Just(0x01),
        Just(0xFE),
        any::<u8>(),
    ]
}

/// Float bit patterns: NaN, infinities, huge, subnormal, negative zero.
fn float_bytes() -> impl Strategy<Value = [u8; 8]> {
    prop_oneof![
        Just(f32::NAN.to_le_bytes()),
        Just(f32::INFINITY.to_le_bytes()),
        Just(f32::MAX.to_le_bytes()),
        Just(f32::MIN_POSITIVE.to_le_bytes()),
        Just((-0.0f32).to_le_bytes()),
        any::<f32>().prop_map(f32::to_le_bytes),
    ]
    .prop_flat_map(|a| {
        prop_oneof![
            Just(f32::NAN.to_le_bytes()),
            Just(f32::NEG_INFINITY.to_le_bytes()),
            any::<f32>().prop_map(f32::to_le_bytes),
        ]
        .prop_map(move |b| {
            let mut d = [0u8; 8];
            d[..4].copy_from_slice(&a);
            d[4..].copy_from_slice(&b);
            d
        })
    })
}

fn frame() -> impl Strategy<Value = RawFrame> {
    (
        prop::sample::select(IDS.to_vec()),
        prop_oneof![Just(8u8), 0u8..=8],
        prop_oneof![
            prop::array::uniform8(byte()),
            float_bytes(),
            any::<f64>().prop_map(|x| x.to_be_bytes())
        ],
    )
        .prop_map(|(id, len, data)| {
            let mut f = RawFrame::classic(id, data);
            f.len = len;
            f
        })
}

/// Frames with times that mostly advance (jitter, repeats, gaps, going backwards).
fn drive() -> impl Strategy<Value = Vec<(i64, RawFrame)>> {
    prop::collection::vec(
        (
            prop_oneof![Just(0i64), 1i64..30_000, Just(5_000_000), -20_000i64..0],
            frame(),
        ),
        1..400,
    )
    .prop_map(|steps| {
        let mut t = 1_700_000_000_000_000i64;
        steps
            .into_iter()
            .map(|(dt, f)| {
                t += dt;
                (t, f)
            })
            .collect()
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, .. ProptestConfig::default() })]

    #[test]
    fn the_mapping_gives_only_finite_plausible_inputs(drive in drive(), which in 0usize..15) {
        let cfg = &configs()[which];
        let mut m = mapping(cfg);
        let mut t_last = i64::MIN;
        for (t, f) in &drive {
            // the node's clock never goes backwards; the mapping is fed that clock
            let t = (*t).max(t_last);
            t_last = t;
            match m.handle(t, f) {
                Outcome::Mapped(o) => {
                    if let Some(y) = o.yaw_rate_deg_s {
                        prop_assert!(y.is_finite() && y.abs() <= 180.0, "yaw {y}");
                    }
                    if let Some(d) = o.odometer_m {
                        // 100 m/s over the time since the previous frame, with slack
                        prop_assert!(d.is_finite() && d.abs() <= 100.0 * 6.0, "distance {d}");
                    }
                }
                Outcome::Unmapped | Outcome::Dlc | Outcome::OutOfRange => {}
            }
        }
        let s = m.stats();
        prop_assert!(s.yaw_rate + s.odometer + s.dlc_errors + s.range_errors <= 2 * s.frames);
    }

    #[test]
    fn the_node_outputs_stay_finite_on_any_vehicle_traffic(drive in drive(), which in 0usize..15) {
        let cfg = &configs()[which];
        let mut node = Node::with_vehicle(cfg, mapping(cfg));
        let mut out = Vec::new();
        for (i, (t, f)) in drive.iter().enumerate() {
            let port = match i % 5 { 0 => Port::VehicleAndBeacon, 1 => Port::Beacon, 2 => Port::Unused, _ => Port::Vehicle };
            node.handle_frame(*t, port, f, &mut out);
        }
        for (_, f) in &out {
            let m = decode_frame(f).expect("the node's outputs decode");
            if let Message::DrStatus(s) = m {
                prop_assert!(s.heading_deg.is_finite() && s.speed_mps.is_finite());
            }
        }
        let e = node.estimate();
        prop_assert!(e.heading_deg.is_finite() && e.speed_mps.is_finite() && e.distance_since_fix_m.is_finite());
    }

    #[test]
    fn random_dbc_text_never_panics_the_reader(lines in prop::collection::vec(
        prop_oneof![
            Just("BO_ 36 KINEMATICS: 8 XXX".to_string()),
            Just(" SG_ YAW_RATE : 1|10@0+ (0.244,-125) [0|65535] \"deg/s\" XXX".to_string()),
            Just(" SG_ MUXED m3 : 8|8@1+ (1,0) [0|0] \"\" XXX".to_string()),
            Just(" SG_ SW M : 0|4@1+ (1,0) [0|0] \"\" XXX".to_string()),
            Just("SG_MUL_VAL_ 36 MUXED SW 3-3;".to_string()),
            Just("SIG_VALTYPE_ 36 YAW_RATE : 1;".to_string()),
            Just("CM_ SG_ 36 YAW_RATE \"open".to_string()),
            Just("VAL_ 36 YAW_RATE 0 \"x\" 1".to_string()),
            "[ -~]{0,60}",
        ],
        0..30,
    ), name in prop_oneof![Just("YAW_RATE".to_string()), Just("MUXED".to_string()), Just("SW".to_string()), "[A-Z_]{1,8}"]) {
        let text = lines.join("\n");
        let f = DbcFile::index(&text, "random.dbc");
        for r in [MessageRef::Name("KINEMATICS".into()), MessageRef::Id(36), MessageRef::Name(name.clone())] {
            let _ = f.signal(&r, &name);
            let _ = f.signal_names(&r);
        }
    }
}

#[test]
fn edge_payloads_of_every_path_are_rejected_or_finite() {
    for cfg in configs() {
        let mut m = mapping(&cfg);
        for (k, id) in IDS.iter().enumerate() {
            for fill in [0x00u8, 0xFF, 0x80, 0x7F] {
                let f = RawFrame::classic(*id, [fill; 8]);
                if let Outcome::Mapped(o) = m.handle(k as i64 * 10_000, &f) {
                    assert!(o.yaw_rate_deg_s.is_none_or(f64::is_finite));
                    assert!(o.odometer_m.is_none_or(f64::is_finite));
                }
            }
        }
    }
}
