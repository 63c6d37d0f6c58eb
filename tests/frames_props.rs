//! Properties of the codec and the log reader over arbitrary input.

use beacon_dr::candump::{CAN_EFF_FLAG, CAN_RTR_FLAG, Reader, Writer, parse_log_line};
use beacon_dr::frames::*;
use proptest::prelude::*;

fn any_frame() -> impl Strategy<Value = RawFrame> {
    let id = prop_oneof![
        any::<u32>(),
        0u32..0x800,
        prop::sample::select(sig::MESSAGES.iter().map(|m| m.id).collect::<Vec<_>>()),
    ];
    let data = prop::collection::vec(any::<u8>(), 64);
    (id, any::<u8>(), any::<bool>(), data).prop_map(|(id, len, fd, data)| RawFrame {
        id,
        len,
        fd,
        data: data.try_into().unwrap(),
    })
}

/// A frame of a known message with a valid CRC: exercises the range checks behind it.
fn known_frame_with_crc() -> impl Strategy<Value = RawFrame> {
    let ids: Vec<u32> = sig::MESSAGES.iter().map(|m| m.id).collect();
    (prop::sample::select(ids), any::<[u8; 8]>()).prop_map(|(id, mut data)| {
        data[7] = crc8(&data[..7]);
        RawFrame::classic(id, data)
    })
}

/// Physical values inside a signal's DBC range.
fn in_range(s: &SignalSpec) -> std::ops::RangeInclusive<f64> {
    s.min..=s.max
}

/// Asserts the decoded value is the input to within half a resolution step.
fn near(s: &SignalSpec, got: f64, want: f64) -> Result<(), TestCaseError> {
    let tol = s.half_step() * (1.0 + 1e-9) + 1e-12 * want.abs();
    prop_assert!((got - want).abs() <= tol, "{}: {got} vs {want}", s.name);
    Ok(())
}

fn round_trip(m: Message) -> Message {
    let mut enc = Encoder::new();
    let mut dec = Decoder::new();
    let f = enc.encode(&m);
    assert_eq!(f.len, 8);
    dec.decode(&f)
        .unwrap_or_else(|e| panic!("{m:?} -> {f:?}: {e}"))
        .message
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn decoding_arbitrary_frames_never_panics(frames in prop::collection::vec(any_frame(), 1..50)) {
        let mut dec = Decoder::new();
        for f in &frames {
            let _ = dec.decode(f);
            let _ = decode_frame(f);
        }
        let s = dec.stats();
        prop_assert_eq!(s.accepted + s.unknown_id + s.dlc + s.crc + s.out_of_range, frames.len() as u64);
    }

    #[test]
    fn a_known_frame_with_valid_crc_is_accepted_or_out_of_range_and_re_encodes(f in known_frame_with_crc()) {
        match decode_frame(&f) {
            Ok(m) => {
                // Whatever was accepted re-encodes to a frame that decodes to the same message.
                let again = decode_frame(&Encoder::new().encode(&m)).unwrap();
                prop_assert_eq!(again, m);
            }
            Err(FrameError::OutOfRange { id, .. }) => prop_assert_eq!(id, f.id),
            Err(e) => prop_assert!(false, "unexpected {e}"),
        }
    }

    #[test]
    fn parsing_arbitrary_text_never_panics(s in ".{0,80}") {
        let _ = parse_log_line(&s);
    }

    #[test]
    fn parsing_line_like_text_never_panics(
        s in r"\(-?[0-9]{0,20}(\.[0-9]{0,12})?\)[ \t]{0,2}[a-z0-9]{0,5}[ \t]{0,2}[0-9A-Fa-f]{0,9}#{0,2}[R_.0-9A-Fa-f]{0,20}( [RT])?"
    ) {
        let _ = parse_log_line(&s);
    }

    #[test]
    fn reading_arbitrary_bytes_never_panics_and_counts_every_line(bytes in prop::collection::vec(any::<u8>(), 0..2000)) {
        let mut r = Reader::new(&bytes[..]);
        let n = r.by_ref().count() as u64;
        prop_assert!(r.parse_errors() <= n);
        prop_assert!(r.line_number() <= bytes.iter().filter(|&&b| b == b'\n').count() as u64 + 1);
    }

    #[test]
    fn written_logs_read_back_identically(
        records in prop::collection::vec((0i64..4_000_000_000_000_000, any_frame()), 0..50)
    ) {
        let records: Vec<_> = records
            .into_iter()
            .map(|(t, mut f)| {
                // A log holds what candump can write: 11-bit or flagged 29-bit ids, len <= 8
                // (classic) or an FD length (no remote FD frames).
                f.id = if f.id & CAN_EFF_FLAG != 0 { f.id & 0x9FFF_FFFF } else { f.id & 0x7FF };
                if f.fd {
                    f.id &= !CAN_RTR_FLAG;
                    const FD_LENS: [u8; 16] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64];
                    f.len = FD_LENS[usize::from(f.len % 16)];
                } else {
                    f.len %= 9;
                }
                let f = if f.fd { RawFrame::fd(f.id, f.payload()) } else { RawFrame::new(f.id, f.payload()) };
                (t, f)
            })
            .collect();
        let mut w = Writer::new(Vec::new(), "can0");
        for (t, f) in &records {
            w.write(*t, f).unwrap();
        }
        let text = w.into_inner().unwrap();
        let back: Vec<_> = Reader::new(&text[..]).map(|r| r.map(|l| (l.t_us, l.frame)).unwrap()).collect();
        prop_assert_eq!(back, records);
    }

    // ---- encode -> decode is the identity over each signal's range, to its resolution ----

    #[test]
    fn vehicle_speed_pulse_round_trips(pulse_count in any::<u16>(), reverse in any::<bool>()) {
        let m = VehicleSpeedPulse { pulse_count, reverse };
        prop_assert_eq!(round_trip(Message::VehicleSpeedPulse(m)), Message::VehicleSpeedPulse(m));
    }

    #[test]
    fn gyro_yaw_round_trips(
        v in in_range(&sig::gyro_yaw::RATE_VOLTAGE),
        t in in_range(&sig::gyro_yaw::TEMPERATURE),
    ) {
        let Message::GyroYaw(g) = round_trip(Message::GyroYaw(GyroYaw { rate_voltage_mv: v, temperature_c: t })) else {
            panic!()
        };
        near(&sig::gyro_yaw::RATE_VOLTAGE, g.rate_voltage_mv, v)?;
        near(&sig::gyro_yaw::TEMPERATURE, g.temperature_c, t)?;
    }

    #[test]
    fn beacon_info_round_trips_on_both_pages(
        beacon_id in any::<u16>(),
        lat in in_range(&sig::beacon_info::LATITUDE),
        lon in in_range(&sig::beacon_info::LONGITUDE),
    ) {
        let m = round_trip(Message::BeaconInfo(BeaconInfo { beacon_id, page: BeaconInfoPage::LatitudeDeg(lat) }));
        let Message::BeaconInfo(BeaconInfo { beacon_id: id, page: BeaconInfoPage::LatitudeDeg(got) }) = m else {
            panic!("{m:?}")
        };
        prop_assert_eq!(id, beacon_id);
        near(&sig::beacon_info::LATITUDE, got, lat)?;
        let m = round_trip(Message::BeaconInfo(BeaconInfo { beacon_id, page: BeaconInfoPage::LongitudeDeg(lon) }));
        let Message::BeaconInfo(BeaconInfo { beacon_id: id, page: BeaconInfoPage::LongitudeDeg(got) }) = m else {
            panic!("{m:?}")
        };
        prop_assert_eq!(id, beacon_id);
        near(&sig::beacon_info::LONGITUDE, got, lon)?;
    }

    #[test]
    fn beacon_passage_round_trips(beacon_id in any::<u16>(), d in in_range(&sig::beacon_passage::DETECTION_DELAY)) {
        let Message::BeaconPassage(p) = round_trip(Message::BeaconPassage(BeaconPassage { beacon_id, detection_delay_s: d }))
        else { panic!() };
        prop_assert_eq!(p.beacon_id, beacon_id);
        near(&sig::beacon_passage::DETECTION_DELAY, p.detection_delay_s, d)?;
    }

    #[test]
    fn dr_position_round_trips(lat in in_range(&sig::dr_position::LATITUDE), lon in in_range(&sig::dr_position::LONGITUDE)) {
        let Message::DrPosition(p) = round_trip(Message::DrPosition(DrPosition { latitude_deg: lat, longitude_deg: lon }))
        else { panic!() };
        near(&sig::dr_position::LATITUDE, p.latitude_deg, lat)?;
        near(&sig::dr_position::LONGITUDE, p.longitude_deg, lon)?;
    }

    #[test]
    fn dr_status_round_trips(
        heading in in_range(&sig::dr_status::HEADING),
        speed in in_range(&sig::dr_status::SPEED),
        radius in in_range(&sig::dr_status::ERROR_RADIUS),
        mode in 0u8..=3,
        flags in any::<[bool; 4]>(),
    ) {
        let m = DrStatus {
            heading_deg: heading,
            speed_mps: speed,
            error_radius_m: radius,
            mode,
            stopped: flags[0],
            zero_point_valid: flags[1],
            sensitivity_valid: flags[2],
            corrected: flags[3],
        };
        let Message::DrStatus(s) = round_trip(Message::DrStatus(m)) else { panic!() };
        near(&sig::dr_status::HEADING, s.heading_deg, heading)?;
        near(&sig::dr_status::SPEED, s.speed_mps, speed)?;
        near(&sig::dr_status::ERROR_RADIUS, s.error_radius_m, radius)?;
        prop_assert_eq!(
            (s.mode, s.stopped, s.zero_point_valid, s.sensitivity_valid, s.corrected),
            (mode, flags[0], flags[1], flags[2], flags[3])
        );
    }

    #[test]
    fn dr_status_heading_is_normalised_into_0_360(heading in -1e6f64..1e6) {
        let status = DrStatus {
            heading_deg: heading,
            speed_mps: 0.0,
            error_radius_m: 0.0,
            mode: 0,
            stopped: false,
            zero_point_valid: false,
            sensitivity_valid: false,
            corrected: false,
        };
        let Message::DrStatus(s) = round_trip(Message::DrStatus(status)) else { panic!() };
        prop_assert!((0.0..360.0).contains(&s.heading_deg));
        // The angular distance to the input is within half a resolution step.
        let diff = (s.heading_deg - heading).rem_euclid(360.0);
        prop_assert!(diff.min(360.0 - diff) <= 0.005 + 1e-9, "{heading} -> {}", s.heading_deg);
    }

    #[test]
    fn dr_local_round_trips(e in in_range(&sig::dr_local::EAST), n in in_range(&sig::dr_local::NORTH)) {
        let Message::DrLocal(l) = round_trip(Message::DrLocal(DrLocal { east_m: e, north_m: n })) else { panic!() };
        near(&sig::dr_local::EAST, l.east_m, e)?;
        near(&sig::dr_local::NORTH, l.north_m, n)?;
    }

    #[test]
    fn dr_calibration_round_trips(
        z in in_range(&sig::dr_calibration::ZERO_POINT),
        s in in_range(&sig::dr_calibration::SENSITIVITY),
        d in in_range(&sig::dr_calibration::DISTANCE_PER_PULSE),
    ) {
        let m = DrCalibration { zero_point_mv: z, sensitivity_mv_per_dps: s, distance_per_pulse_m: d };
        let Message::DrCalibration(c) = round_trip(Message::DrCalibration(m)) else { panic!() };
        near(&sig::dr_calibration::ZERO_POINT, c.zero_point_mv, z)?;
        near(&sig::dr_calibration::SENSITIVITY, c.sensitivity_mv_per_dps, s)?;
        near(&sig::dr_calibration::DISTANCE_PER_PULSE, c.distance_per_pulse_m, d)?;
    }

    #[test]
    fn dr_diag_round_trips_and_saturates(counts in any::<[u32; 6]>(), dist in 0.0f64..20000.0) {
        use sig::dr_diag as s;
        let m = DrDiag {
            crc_errors: counts[0],
            dlc_errors: counts[1],
            range_errors: counts[2],
            counter_gaps: counts[3],
            unusable_passages: counts[4],
            rejected_fixes: counts[5],
            distance_since_fix_m: dist,
        };
        let Message::DrDiag(d) = round_trip(Message::DrDiag(m)) else { panic!() };
        let sat = |v: u32, spec: &SignalSpec| v.min(spec.raw_max as u32);
        prop_assert_eq!(d.crc_errors, sat(counts[0], &s::CRC_ERRORS));
        prop_assert_eq!(d.dlc_errors, sat(counts[1], &s::DLC_ERRORS));
        prop_assert_eq!(d.range_errors, sat(counts[2], &s::RANGE_ERRORS));
        prop_assert_eq!(d.counter_gaps, sat(counts[3], &s::COUNTER_GAPS));
        prop_assert_eq!(d.unusable_passages, sat(counts[4], &s::UNUSABLE_PASSAGES));
        prop_assert_eq!(d.rejected_fixes, sat(counts[5], &s::REJECTED_FIXES));
        near(&s::DISTANCE_SINCE_FIX, d.distance_since_fix_m, dist.min(s::DISTANCE_SINCE_FIX.max))?;
    }

    #[test]
    fn lost_frames_equal_the_frames_dropped_between_two_received(
        drops in prop::collection::vec(0usize..16, 1..20)
    ) {
        // Send k frames, deliver the first and then one after each run of `d < 16` drops.
        let mut enc = Encoder::new();
        let mut dec = Decoder::new();
        let m = Message::GyroYaw(GyroYaw { rate_voltage_mv: 2500.0, temperature_c: 20.0 });
        dec.decode(&enc.encode(&m)).unwrap();
        let mut expected = 0u64;
        for &d in &drops {
            for _ in 0..d {
                enc.encode(&m);
            }
            let got = dec.decode(&enc.encode(&m)).unwrap().lost;
            prop_assert_eq!(usize::from(got), d % 16);
            expected += d as u64;
        }
        prop_assert_eq!(dec.stats().lost_frames, expected);
    }
}
