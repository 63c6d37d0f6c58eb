//! Unit tests of the codec: the contract's trailer rules and every rejection path.

use super::*;

fn gyro(mv: f64, c: f64) -> Message {
    Message::GyroYaw(GyroYaw {
        rate_voltage_mv: mv,
        temperature_c: c,
    })
}

fn speed(n: u16) -> Message {
    Message::VehicleSpeedPulse(VehicleSpeedPulse {
        pulse_count: n,
        reverse: false,
    })
}

/// A frame with the given payload (bytes 0..6) and counter, with a correct CRC.
fn frame_with_counter(id: u32, mut data: [u8; 8], counter: u8) -> RawFrame {
    data[6] = (data[6] & 0x0F) | (counter << 4);
    data[7] = crc8(&data[..7]);
    RawFrame::classic(id, data)
}

fn one_of_each() -> Vec<Message> {
    vec![
        Message::VehicleSpeedPulse(VehicleSpeedPulse {
            pulse_count: 65535,
            reverse: true,
        }),
        gyro(2496.5, -12.34),
        Message::BeaconInfo(BeaconInfo {
            beacon_id: 4711,
            page: BeaconInfoPage::LatitudeDeg(35.6812362),
        }),
        Message::BeaconInfo(BeaconInfo {
            beacon_id: 4711,
            page: BeaconInfoPage::LongitudeDeg(-139.7671248),
        }),
        Message::BeaconPassage(BeaconPassage {
            beacon_id: 4711,
            detection_delay_s: 0.0123,
        }),
        Message::DrPosition(DrPosition {
            latitude_deg: -90.0,
            longitude_deg: 180.0,
        }),
        Message::DrStatus(DrStatus {
            heading_deg: 359.99,
            speed_mps: 16.67,
            error_radius_m: 12.3,
            mode: 3,
            stopped: false,
            zero_point_valid: true,
            sensitivity_valid: true,
            corrected: true,
        }),
        Message::DrLocal(DrLocal {
            east_m: -1234.56,
            north_m: 98765.43,
        }),
        Message::DrCalibration(DrCalibration {
            zero_point_mv: 2501.3,
            sensitivity_mv_per_dps: 24.875,
            distance_per_pulse_m: 0.39326,
        }),
        Message::DrDiag(DrDiag {
            crc_errors: 1,
            dlc_errors: 2,
            range_errors: 3,
            counter_gaps: 4,
            unusable_passages: 5,
            rejected_fixes: 6,
            distance_since_fix_m: 1234.0,
        }),
    ]
}

#[test]
fn crc_is_sae_j1850_with_check_value_0x4b() {
    assert_eq!(crc8(b"123456789"), 0x4B);
}

#[test]
fn the_fast_trailer_crc_equals_the_crc_crate() {
    let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
    for _ in 0..10_000 {
        // xorshift: arbitrary payloads
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        let data = x.to_le_bytes();
        assert_eq!(trailer_crc(&data), crc8(&data[..7]), "{data:02X?}");
    }
    assert_eq!(trailer_crc(&[0; 8]), crc8(&[0; 7]));
}

#[test]
fn the_contract_example_frame_decodes() {
    // `(1700000000.000500) can0 121#8561980800000087` from the contract/issue.
    let f = RawFrame::new(0x121, &[0x85, 0x61, 0x98, 0x08, 0x00, 0x00, 0x00, 0x87]);
    let m = decode_frame(&f).expect("the example frame is valid");
    let Message::GyroYaw(g) = m else {
        panic!("not GYRO_YAW: {m:?}")
    };
    assert!((g.rate_voltage_mv - 2496.5).abs() < 1e-9);
    assert!((g.temperature_c - 22.0).abs() < 1e-9);
}

#[test]
fn every_message_round_trips_within_resolution() {
    let mut enc = Encoder::new();
    let mut dec = Decoder::new();
    for m in one_of_each() {
        let f = enc.encode(&m);
        assert_eq!((f.id, f.len), (m.id(), 8));
        let d = dec.decode(&f).unwrap_or_else(|e| panic!("{m:?}: {e}"));
        assert_eq!(d.message, m, "{}", m.name());
    }
    assert_eq!(dec.stats().accepted, 10);
}

#[test]
fn encoder_counts_per_message_and_wraps_15_to_0_without_a_gap() {
    let mut enc = Encoder::new();
    let mut dec = Decoder::new();
    for i in 0..40u16 {
        // Interleave another message: counters are per message id.
        let s = enc.encode(&speed(i));
        let g = enc.encode(&gyro(2500.0, 20.0));
        assert_eq!(s.data[6] >> 4, (i % 16) as u8);
        assert_eq!(g.data[6] >> 4, (i % 16) as u8);
        assert_eq!(dec.decode(&s).unwrap().lost, 0, "frame {i}");
        assert_eq!(dec.decode(&g).unwrap().lost, 0, "frame {i}");
    }
    assert_eq!(dec.stats().counter_gaps, 0);
}

#[test]
fn a_gap_of_three_frames_is_reported_and_counted() {
    let mut enc = Encoder::new();
    let mut dec = Decoder::new();
    let frames: Vec<_> = (0..8).map(|i| enc.encode(&speed(i))).collect();
    assert_eq!(dec.decode(&frames[0]).unwrap().lost, 0);
    assert_eq!(dec.decode(&frames[1]).unwrap().lost, 0);
    // frames 2, 3, 4 are lost
    assert_eq!(dec.decode(&frames[5]).unwrap().lost, 3);
    assert_eq!(dec.decode(&frames[6]).unwrap().lost, 0);
    assert_eq!((dec.stats().counter_gaps, dec.stats().lost_frames), (1, 3));
}

#[test]
fn a_gap_across_the_wrap_and_a_repeated_counter() {
    let mut dec = Decoder::new();
    let d = [0u8; 8];
    assert_eq!(
        dec.decode(&frame_with_counter(ID_GYRO_YAW, d, 14))
            .unwrap()
            .lost,
        0
    );
    assert_eq!(
        dec.decode(&frame_with_counter(ID_GYRO_YAW, d, 1))
            .unwrap()
            .lost,
        2
    );
    // A repeated value reads as a gap of 15 (documented on `Decoded::lost`).
    assert_eq!(
        dec.decode(&frame_with_counter(ID_GYRO_YAW, d, 1))
            .unwrap()
            .lost,
        15
    );
    // reset: the next frame starts afresh
    dec.reset_counters();
    assert_eq!(
        dec.decode(&frame_with_counter(ID_GYRO_YAW, d, 9))
            .unwrap()
            .lost,
        0
    );
}

#[test]
fn wrong_dlc_is_rejected_and_counted() {
    let mut enc = Encoder::new();
    let mut dec = Decoder::new();
    let mut f = enc.encode(&speed(1));
    f.len = 7;
    assert_eq!(dec.decode(&f), Err(FrameError::Dlc { id: 0x120, len: 7 }));
    assert_eq!((dec.stats().dlc, dec.stats().accepted), (1, 0));
}

#[test]
fn bad_crc_is_rejected_and_counted() {
    let mut enc = Encoder::new();
    let mut dec = Decoder::new();
    let mut f = enc.encode(&gyro(2500.0, 25.0));
    let good = f.data[7];
    f.data[0] ^= 0x01;
    let Err(FrameError::Crc {
        id,
        expected,
        actual,
    }) = dec.decode(&f)
    else {
        panic!("a flipped bit must fail the CRC")
    };
    assert_eq!((id, actual), (0x121, good));
    assert_ne!(expected, actual);
    assert_eq!(dec.stats().crc, 1);
}

#[test]
fn latitude_beyond_90_degrees_is_rejected() {
    let mut dec = Decoder::new();
    let s = sig::beacon_info::LATITUDE;
    let w = s.insert(sig::beacon_info::BEACON_ID.insert(0, 7), 900_000_001); // 90.0000001 deg
    let f = frame_with_counter(ID_BEACON_INFO, w.to_le_bytes(), 0);
    assert_eq!(
        dec.decode(&f),
        Err(FrameError::OutOfRange {
            id: 0x130,
            signal: "Latitude"
        })
    );
    assert_eq!(dec.stats().out_of_range, 1);
    // exactly 90 is accepted
    let w = s.insert(0, 900_000_000);
    assert!(
        dec.decode(&frame_with_counter(ID_BEACON_INFO, w.to_le_bytes(), 0))
            .is_ok()
    );
}

#[test]
fn invalid_page_mode_and_heading_are_rejected() {
    let page = sig::beacon_info::PAGE.insert(0, 2);
    let f = frame_with_counter(ID_BEACON_INFO, page.to_le_bytes(), 0);
    assert_eq!(
        decode_frame(&f),
        Err(FrameError::OutOfRange {
            id: 0x130,
            signal: "Page"
        })
    );
    let mode = sig::dr_status::MODE.insert(0, 4);
    let f = frame_with_counter(ID_DR_STATUS, mode.to_le_bytes(), 0);
    assert_eq!(
        decode_frame(&f),
        Err(FrameError::OutOfRange {
            id: 0x301,
            signal: "Mode"
        })
    );
    let heading = sig::dr_status::HEADING.insert(0, 36000);
    let f = frame_with_counter(ID_DR_STATUS, heading.to_le_bytes(), 0);
    assert_eq!(
        decode_frame(&f),
        Err(FrameError::OutOfRange {
            id: 0x301,
            signal: "Heading"
        })
    );
}

#[test]
fn unknown_extended_and_remote_ids_are_rejected() {
    let mut dec = Decoder::new();
    for id in [0x000, 0x122, 0x7FF, 0x8000_0120, 0x4000_0121] {
        let f = RawFrame::new(id, &[0; 8]);
        assert_eq!(dec.decode(&f), Err(FrameError::UnknownId { id }));
    }
    assert_eq!(dec.stats().unknown_id, 5);
}

#[test]
fn a_rejected_frame_does_not_advance_the_counter_tracking() {
    let mut enc = Encoder::new();
    let mut dec = Decoder::new();
    let f0 = enc.encode(&speed(0));
    let f1 = enc.encode(&speed(1));
    let mut bad = enc.encode(&speed(2)); // counter 2, corrupted
    bad.data[1] ^= 0x80;
    dec.decode(&f0).unwrap();
    assert!(dec.decode(&bad).is_err());
    // f1 (counter 1) follows counter 0 directly: no gap, as if `bad` never arrived.
    assert_eq!(dec.decode(&f1).unwrap().lost, 0);
}

#[test]
fn messages_without_trailer_have_no_counter_and_no_crc() {
    let mut enc = Encoder::new();
    let mut dec = Decoder::new();
    let m = Message::DrLocal(DrLocal {
        east_m: 1.0,
        north_m: 2.0,
    });
    let a = enc.encode(&m);
    let b = enc.encode(&m);
    assert_eq!(a, b, "DR_LOCAL has no counter");
    assert_eq!(dec.decode(&a).unwrap().lost, 0);
    assert_eq!(dec.decode(&b).unwrap().lost, 0);
}

#[test]
fn encoder_clamps_normalises_and_saturates() {
    let mut enc = Encoder::new();
    let status = |heading_deg: f64, error_radius_m: f64| {
        Message::DrStatus(DrStatus {
            heading_deg,
            speed_mps: -3.0,
            error_radius_m,
            mode: 9,
            stopped: false,
            zero_point_valid: false,
            sensitivity_valid: false,
            corrected: false,
        })
    };
    let decode = |f: &RawFrame| match decode_frame(f).unwrap() {
        Message::DrStatus(s) => s,
        m => panic!("{m:?}"),
    };
    let s = decode(&enc.encode(&status(-90.0, 1e6)));
    assert!((s.heading_deg - 270.0).abs() < 1e-9);
    assert_eq!((s.error_radius_m, s.speed_mps, s.mode), (409.5, 0.0, 3));
    assert_eq!(decode(&enc.encode(&status(359.996, 0.0))).heading_deg, 0.0);
    assert_eq!(
        decode(&enc.encode(&status(720.0, f64::NAN))).heading_deg,
        0.0
    );
    assert_eq!(decode(&enc.encode(&status(f64::NAN, 0.0))).heading_deg, 0.0);

    let diag = DrDiag {
        crc_errors: 100_000,
        unusable_passages: 99,
        distance_since_fix_m: 1e9,
        ..Default::default()
    };
    let Message::DrDiag(d) = decode_frame(&enc.encode(&Message::DrDiag(diag))).unwrap() else {
        panic!()
    };
    assert_eq!(
        (d.crc_errors, d.unusable_passages, d.distance_since_fix_m),
        (255, 15, 8190.0)
    );

    let lat = Message::DrPosition(DrPosition {
        latitude_deg: 91.0,
        longitude_deg: f64::NAN,
    });
    let Message::DrPosition(p) = decode_frame(&enc.encode(&lat)).unwrap() else {
        panic!()
    };
    assert_eq!((p.latitude_deg, p.longitude_deg), (90.0, 0.0));
}

#[test]
fn reserved_bits_are_zero_and_dlc_is_eight() {
    let mut enc = Encoder::new();
    let f = enc.encode(&speed(0xFFFF));
    assert_eq!(f.len, 8);
    // PulseCount 0..15, Reverse 16: bits 17..51 reserved.
    let w = u64::from_le_bytes(f.first8());
    assert_eq!(w & (((1u64 << 35) - 1) << 17), 0);
}
