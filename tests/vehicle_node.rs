//! The node with a vehicle mapping: which frames are read on which port, and the restored
//! position's proof from the car's own counter.

use beacon_dr::bus::{Port, Routing};
use beacon_dr::config::Config;
use beacon_dr::engine::Mode;
use beacon_dr::frames::{Encoder, GyroYaw, Message, RawFrame, VehicleSpeedPulse};
use beacon_dr::node::{Node, PersistedPosition, PersistedState};
use beacon_dr::vehicle::{DbcFile, VehicleMapping};

mod car_common;
use car_common::{CAR_DBC, CAR_TOML};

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
    let s = n.stats();
    assert_eq!(s.vehicle.frames, 2);
    assert_eq!(s.vehicle.odometer, 1);
    assert_eq!(s.vehicle_unmapped, 1);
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
