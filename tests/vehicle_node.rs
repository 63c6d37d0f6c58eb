//! The node with a vehicle mapping: which frames are read on which port, and the restored
//! position's proof from the car's own counter.

use beacon_dr::bus::{Port, Routing};
use beacon_dr::config::Config;
use beacon_dr::engine::Mode;
use beacon_dr::frames::{BeaconPassage, Encoder, GyroYaw, Message, RawFrame, VehicleSpeedPulse};
use beacon_dr::node::{Node, PersistedPosition, PersistedState};
use beacon_dr::vehicle::config::SpeedUnit;
use beacon_dr::vehicle::{DbcFile, MessageRef, VehicleMapping};

mod car_common;
use car_common::{CANFD_CAR_TOML, CAR_DBC, CAR_TOML, HYUNDAI_CANFD_DBC_LINES};

/// The car, and an id of its own that collides with the contract's BEACON_INFO.
fn dbc() -> String {
    format!("{CAR_DBC}BO_ 304 TOYOTA_OWN_0X130: 8 XXX\n SG_ X : 0|8@1+ (1,0) [0|0] \"\" XXX\n")
}

fn config(beacon_bus: Option<&str>) -> Config {
    let mut text = String::from(CAR_TOML);
    if let Some(b) = beacon_bus {
        text.push_str(&format!("[beacon_bus]\ninterface = \"{b}\"\n"));
    }
    Config::from_toml_str(&text, "test").unwrap()
}

fn node(cfg: &Config) -> Node {
    let m = VehicleMapping::new(
        cfg.vehicle_bus.as_ref().unwrap(),
        &DbcFile::index(&dbc(), "car.dbc"),
    )
    .unwrap();
    Node::with_vehicle(cfg, m)
}

fn encoder(v: u8) -> RawFrame {
    let mut d = [0u8; 8];
    d[4] = v;
    RawFrame::new(180, &d)
}

#[test]
fn each_port_reads_only_its_frames() {
    let cfg = config(Some("can1"));
    let r = Routing::new(&cfg);
    let mut n = node(&cfg);
    let mut out = Vec::new();
    let mut enc = Encoder::new();
    let contract_gyro = enc.encode(&Message::GyroYaw(GyroYaw {
        rate_voltage_mv: 2600.0,
        temperature_c: 20.0,
    }));
    let contract_speed = enc.encode(&Message::VehicleSpeedPulse(VehicleSpeedPulse {
        pulse_count: 10,
        reverse: false,
    }));
    let t = 1_000_000_000;
    // the car's frames on its bus
    n.handle_frame(t, r.port("can0"), &encoder(4), &mut out);
    n.handle_frame(t + 20_000, r.port("can0"), &encoder(8), &mut out);
    // the car's own id 0x130 on its bus is the car's traffic, not BEACON_INFO
    n.handle_frame(
        t + 30_000,
        r.port("can0"),
        &RawFrame::new(0x130, &[0; 8]),
        &mut out,
    );
    // the contract's sensor frames are not used while the car's are
    n.handle_frame(t + 40_000, r.port("can1"), &contract_gyro, &mut out);
    n.handle_frame(t + 50_000, r.port("can1"), &contract_speed, &mut out);
    // an interface the configuration does not read
    n.handle_frame(t + 60_000, r.port("can3"), &encoder(12), &mut out);
    // the car's ids on the beacon bus are unknown contract ids
    n.handle_frame(t + 70_000, r.port("can1"), &encoder(16), &mut out);
    // a receiver's frame (its CRC right) on the car's bus is not read, and counted as a
    // receiver on another bus than configured (replay's warning says so)
    let passage = enc.encode(&Message::BeaconPassage(BeaconPassage {
        beacon_id: 7,
        detection_delay_s: 0.01,
    }));
    n.handle_frame(t + 80_000, r.port("can0"), &passage, &mut out);
    let s = n.stats();
    assert_eq!(s.beacon_frames_elsewhere, 1, "not the car's own 0x130");
    assert_eq!(s.vehicle.frames, 2);
    assert_eq!(s.vehicle.odometer, 1);
    assert_eq!(s.vehicle_unmapped, 2);
    assert_eq!(s.ignored, 2);
    assert_eq!(s.accepted_by_input, [0, 0, 0, 0]);
    assert_eq!(s.other_interface, 1);
    assert_eq!(s.unknown_id, 1);
    assert_eq!(r.port("can3"), Port::Unused);
}

#[test]
fn a_shared_bus_reads_the_car_first_and_the_contract_for_other_ids() {
    let cfg = config(None);
    let r = Routing::new(&cfg);
    assert_eq!(r.port("can0"), Port::VehicleAndBeacon);
    let mut n = node(&cfg);
    let mut out = Vec::new();
    n.handle_frame(0, Port::VehicleAndBeacon, &encoder(4), &mut out);
    // 0x130 is neither mapped nor a valid BEACON_INFO (no CRC): counted, not used
    n.handle_frame(
        10,
        Port::VehicleAndBeacon,
        &RawFrame::new(0x130, &[0; 8]),
        &mut out,
    );
    let s = n.stats();
    assert_eq!(s.vehicle.frames, 1);
    assert_eq!(s.crc_errors, 1);
    assert_eq!(s.vehicle_unmapped, 0);
}

fn restored(count: u16) -> PersistedState {
    PersistedState {
        zero_point_mv: 2500.0,
        zero_point_valid: false,
        sensitivity_mv_per_dps: 25.0,
        sensitivity_valid: false,
        distance_per_pulse_m: 70.0 / 178.0,
        calibration: None,
        position: Some(PersistedPosition {
            latitude_deg: 35.0,
            longitude_deg: 139.0,
            origin_latitude_deg: 35.0,
            origin_longitude_deg: 139.0,
            heading_deg: 90.0,
            mode: 2,
            error_radius_m: 3.0,
            heading_sigma_deg: Some(1.0),
            pulse_count: Some(count),
        }),
    }
}

#[test]
fn a_restored_position_stands_only_if_the_car_counter_did_not_move() {
    let cfg = config(Some("can1"));
    for (first, kept) in [(200u8, true), (204, false)] {
        let mut n = node(&cfg);
        n.restore(restored(200));
        let mut out = Vec::new();
        n.handle_frame(1_000_000, Port::Vehicle, &encoder(first), &mut out);
        let mode = n.estimate().mode;
        assert_eq!(mode != Mode::NoPosition, kept, "first counter {first}");
        if kept {
            // and the proof saved again is the car's counter
            let p = n.persisted_state();
            assert_eq!(p.position.unwrap().pulse_count, Some(200));
        }
    }
}

#[test]
fn a_vehicle_bus_without_a_mapping_carries_the_contract_sensors_only() {
    let mut n = Node::new(&Config::default());
    let mut out = Vec::new();
    let mut enc = Encoder::new();
    let gyro = enc.encode(&Message::GyroYaw(GyroYaw {
        rate_voltage_mv: 2500.0,
        temperature_c: 20.0,
    }));
    n.handle_frame(0, Port::Vehicle, &gyro, &mut out);
    // a car's own 0x130 there is not a beacon page, not even a CRC error
    n.handle_frame(10, Port::Vehicle, &RawFrame::new(0x130, &[0; 8]), &mut out);
    let s = n.stats();
    assert_eq!(s.accepted_by_input[1], 1);
    assert_eq!((s.vehicle_unmapped, s.crc_errors), (1, 0));
}

/// The Civic preset against the lines of opendbc's honda_civic_touring_2016_can_generated.dbc
/// it maps (copied from commaai/openpilot's opendbc/, MIT): the names resolve, the rear
/// wheels' difference turns the car (the right one faster: left) and the gear says reverse.
const CIVIC_DBC_LINES: &str = r#"
BO_ 464 WHEEL_SPEEDS: 8 VSA
 SG_ WHEEL_SPEED_FL : 7|15@0+ (0.01,0) [0|250] "kph" EON
 SG_ WHEEL_SPEED_FR : 8|15@0+ (0.01,0) [0|250] "kph" EON
 SG_ WHEEL_SPEED_RL : 25|15@0+ (0.01,0) [0|250] "kph" EON
 SG_ WHEEL_SPEED_RR : 42|15@0+ (0.01,0) [0|250] "kph" EON
 SG_ CHECKSUM : 59|4@0+ (1,0) [0|3] "" EON

BO_ 330 STEERING_SENSORS: 8 EPS
 SG_ STEER_ANGLE : 7|16@0- (-0.1,0) [-500|500] "deg" EON
 SG_ STEER_ANGLE_RATE : 23|16@0- (-1,0) [-3000|3000] "deg/s" EON

BO_ 344 ENGINE_DATA: 8 PCM
 SG_ XMISSION_SPEED : 7|16@0+ (0.01,0) [0|250] "kph" EON
 SG_ ENGINE_RPM : 23|16@0+ (1,0) [0|15000] "rpm" EON

BO_ 401 GEARBOX: 8 PCM
 SG_ GEAR_SHIFTER : 5|6@0+ (1,0) [0|63] "" EON
 SG_ GEAR : 43|4@0+ (1,0) [0|15] "" EON

VAL_ 401 GEAR_SHIFTER 32 "L" 16 "S" 8 "D" 4 "N" 2 "R" 1 "P" ;
"#;

#[test]
fn the_civic_preset_turns_with_its_rear_wheels() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/config/vehicles/honda-civic-2016.toml"
    );
    let cfg = Config::load(Some(std::path::Path::new(path))).expect("the preset parses");
    assert_eq!(cfg.filter.angle_random_walk_deg_per_sqrt_s, 0.15);
    let vb = cfg.vehicle_bus.as_ref().unwrap();
    let dbc = DbcFile::index(
        CIVIC_DBC_LINES,
        "honda_civic_touring_2016_can_generated.dbc",
    );
    let mut m = VehicleMapping::new(vb, &dbc).expect("the preset compiles against the DBC");
    assert_eq!(m.speed_proportional_bias_sigma(), Some(0.1));
    let mut ids = m.ids();
    ids.sort_unstable();
    // the steering angle is for `vehicle check` only, not read by the gateway
    assert_eq!(ids, vec![401, 464]);
    let steering = vb.steering.as_ref().unwrap();
    assert!(dbc.signal(&steering.message, &steering.signal).is_ok());
    let speed = vb.speed.as_ref().unwrap();
    let xmission = dbc.signal(&speed.message, &speed.signals[0]).unwrap();
    // the DBC's "kph" is the preset's km/h
    for s in [
        &xmission,
        &dbc.signal(&MessageRef::Name("WHEEL_SPEEDS".into()), "WHEEL_SPEED_RL")
            .unwrap(),
    ] {
        assert_eq!(
            SpeedUnit::from_dbc(&s.unit),
            Some(SpeedUnit::KmPerH),
            "{}",
            s.name
        );
    }
    // Motorola fields: RL starts at bit 25, RR at 42, both 15 bits of 0.01 km/h
    let field = |start| {
        beacon_dr::vehicle::field::BitField::new(
            start,
            15,
            true,
            beacon_dr::vehicle::field::RawKind::Unsigned,
        )
        .unwrap()
    };
    let wheels = |rl_kmh: f64, rr_kmh: f64| {
        let mut d = [0u8; 8];
        field(25).insert(&mut d, (rl_kmh / 0.01).round() as u64);
        field(42).insert(&mut d, (rr_kmh / 0.01).round() as u64);
        RawFrame::new(464, &d)
    };
    let rate = |m: &mut VehicleMapping, f: &RawFrame, t: i64| match m.handle(t, f) {
        beacon_dr::vehicle::Outcome::Mapped(o) => o.yaw_rate_deg_s.unwrap(),
        o => panic!("{o:?}"),
    };
    // 36.36 km/h on the right, 36 on the left: 0.1 m/s over 1.56 m, to the left
    let left = (0.1f64 / 1.56).to_degrees();
    assert!((rate(&mut m, &wheels(36.0, 36.36), 0) - left).abs() < 1e-9);
    // reverse (GEAR_SHIFTER 2, bits 5..0 of byte 0): the turn and the distance flip
    let mut d = [0u8; 8];
    d[0] = 2;
    m.handle(10_000, &RawFrame::new(401, &d));
    assert!(m.reversing());
    assert!((rate(&mut m, &wheels(36.0, 36.36), 20_000) + left).abs() < 1e-9);
}

#[test]
fn a_car_that_sends_can_fd_frames_is_read_from_a_candump_log() {
    use beacon_dr::candump::Reader;
    let cfg = Config::from_toml_str(CANFD_CAR_TOML, "canfd.toml").unwrap();
    let dbc = DbcFile::index(HYUNDAI_CANFD_DBC_LINES, "hyundai_canfd.dbc");
    let m = VehicleMapping::new(cfg.vehicle_bus.as_ref().unwrap(), &dbc)
        .expect("signals past byte 7 of FD messages compile");
    // IMU_YawRtVal ends in byte 9, the rear wheels' speeds in byte 15, the gear in byte 8
    assert_eq!(m.largest_frame(), 16);
    let mut node = Node::with_vehicle(&cfg, m);
    let t0 = 1_700_000_000_000_000i64;
    let log = canfd_log(t0);
    let mut reader = Reader::new(log.as_bytes());
    let mut out = Vec::new();
    let mut first_heading = None;
    for item in reader.by_ref() {
        let f = item.expect("FD lines parse");
        assert!(f.frame.fd);
        node.handle_frame(f.t_us, Port::Vehicle, &f.frame, &mut out);
        first_heading.get_or_insert(node.estimate().heading_deg);
    }
    assert_eq!(reader.parse_errors(), 0);
    // the DBC's "km^h" is km/h
    assert_eq!(SpeedUnit::from_dbc("km^h"), Some(SpeedUnit::KmPerH));
    let s = node.stats();
    assert_eq!((s.vehicle.frames, s.vehicle.reverse), (3003, 1001));
    assert_eq!((s.vehicle.yaw_rate, s.vehicle.odometer), (1001, 1000));
    assert_eq!(
        (s.dlc_errors, s.range_errors, s.vehicle_unmapped),
        (0, 0, 0)
    );
    // 10 s at 9 deg/s to the left: heading (clockwise from north) 90 deg less
    let turned = (first_heading.unwrap() - node.estimate().heading_deg).rem_euclid(360.0);
    assert!((turned - 90.0).abs() < 0.5, "turned {turned} deg");
    // an FD frame with a contract id is refused by the contract decoder, and counted
    let mut shared = Node::new(&Config::default());
    let fd_gyro = RawFrame::fd(0x121, &[0x85, 0x61, 0x98, 0x08, 0, 0, 0, 0x87]);
    shared.handle_frame(t0, Port::VehicleAndBeacon, &fd_gyro, &mut out);
    assert_eq!(shared.stats().dlc_errors, 1);
}

/// 10 s at 100 Hz of the CAN FD car ([`HYUNDAI_CANFD_DBC_LINES`]) turning 9 deg/s to the left
/// at 36 km/h in D, as `candump -l` writes FD frames (`##` and a flags digit), from `t0`.
fn canfd_log(t0: i64) -> String {
    let mut log = String::new();
    let hex = |d: &[u8]| d.iter().map(|b| format!("{b:02X}")).collect::<String>();
    for k in 0..=1000i64 {
        let t = t0 + k * 10_000;
        // raw 32768 is zero, 0.005 deg/s per step
        let mut imu = [0u8; 32];
        imu[8..10].copy_from_slice(&(32768u16 + 1800).to_le_bytes());
        let mut wheels = [0u8; 24];
        let v = (36.0f64 / 0.03125) as u16;
        wheels[12..14].copy_from_slice(&v.to_le_bytes());
        wheels[14..16].copy_from_slice(&v.to_le_bytes());
        let mut gear = [0u8; 16];
        gear[8] = 5;
        let (s, us) = (t / 1_000_000, t % 1_000_000);
        log.push_str(&format!("({s}.{us:06}) can0 04A##1{}\n", hex(&imu)));
        log.push_str(&format!("({s}.{us:06}) can0 0A0##1{}\n", hex(&wheels)));
        log.push_str(&format!("({s}.{us:06}) can0 130##1{}\n", hex(&gear)));
    }
    log
}

#[test]
fn vehicle_check_reads_can_fd_frames_and_names_a_speed_in_the_wrong_unit() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("hyundai_canfd.dbc"),
        HYUNDAI_CANFD_DBC_LINES,
    )
    .unwrap();
    std::fs::write(
        dir.path().join("drive.log"),
        canfd_log(1_700_000_000_000_000),
    )
    .unwrap();
    let config_path = dir.path().join("car.toml");
    for (unit, verdict) in [("km/h", "ok"), ("m/s", "check")] {
        let text = CANFD_CAR_TOML.replace("unit = \"km/h\"", &format!("unit = \"{unit}\""));
        let cfg = Config::from_toml_str(&text, "car.toml").unwrap();
        let r = beacon_dr::analysis::vehicle_check::check_file(
            &cfg,
            Some(&config_path),
            &dir.path().join("drive.log"),
        )
        .unwrap();
        let v = r.verdicts.iter().find(|v| v.what == "speed unit").unwrap();
        assert_eq!(v.verdict, verdict, "{unit}: {}", r.text());
        if unit == "m/s" {
            // the DBC's "km^h" against m/s, both rear wheels
            assert!(
                v.detail.contains("a factor of 3.60") && v.detail.contains("1 more"),
                "{}",
                v.detail
            );
        }
        // the FD frames' signals are read: 9 deg/s on every IMU frame (min, max and mean)
        let text = r.text();
        let row = text
            .lines()
            .find(|l| l.contains("IMU_01_10ms.IMU_YawRtVal"))
            .unwrap_or_else(|| panic!("{text}"));
        assert_eq!(row.matches(" 9.0000").count(), 3, "{row}");
    }
}
