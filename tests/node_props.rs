//! A hostile bus never panics the node and never corrupts the estimate: frames that fail
//! validation (unknown id, wrong DLC, bad CRC) are counted and change nothing, and even
//! arbitrary frames that pass the CRC (contract ids with any payload and its CRC) leave
//! every output and the estimate finite. And a drive is the same drive whenever it
//! happened: its outputs do not depend on when the clock started.

use beacon_dr::config::Config;
use beacon_dr::frames::{Message, RawFrame, decode_frame};
use beacon_dr::node::{Node, Port};
use proptest::prelude::*;
use std::sync::OnceLock;

/// The first ~100 s of the test-course drive (a fix, a stop, driving).
fn drive() -> &'static [beacon_dr::candump::LogFrame] {
    static D: OnceLock<Vec<beacon_dr::candump::LogFrame>> = OnceLock::new();
    D.get_or_init(|| {
        let sc = beacon_dr::sim::scenarios::by_name("test-course").unwrap();
        let run = beacon_dr::sim::simulate(&sc, sc.default_seed);
        run.frames.into_iter().take(15_000).collect()
    })
}

fn replay(extra: &[(usize, RawFrame)]) -> (Vec<(i64, RawFrame)>, Node) {
    let mut node = Node::new(&Config::default());
    let mut out = Vec::new();
    let mut k = 0;
    for (i, f) in drive().iter().enumerate() {
        while k < extra.len() && extra[k].0 <= i {
            node.handle_frame(f.t_us, Port::Beacon, &extra[k].1, &mut out);
            k += 1;
        }
        node.handle_frame(f.t_us, Port::Beacon, &f.frame, &mut out);
    }
    (out, node)
}

fn garbage() -> impl Strategy<Value = RawFrame> {
    // classic and CAN FD frames, any length byte (also ones no frame has)
    let data = prop::collection::vec(any::<u8>(), 64);
    (0u32..0x900, 0u8..=70, any::<bool>(), data).prop_map(|(id, len, fd, data)| RawFrame {
        id,
        len,
        fd,
        data: data.try_into().unwrap(),
    })
}

/// Frames the node accepts: a contract input id, eight bytes of anything with the CRC
/// right (the alive counter and every signal whatever they are).
fn valid_crc() -> impl Strategy<Value = RawFrame> {
    use beacon_dr::frames::{
        ID_BEACON_INFO, ID_BEACON_PASSAGE, ID_GYRO_YAW, ID_VEHICLE_SPEED_PULSE, crc8,
    };
    let ids = prop::sample::select(vec![
        ID_VEHICLE_SPEED_PULSE,
        ID_GYRO_YAW,
        ID_BEACON_INFO,
        ID_BEACON_PASSAGE,
    ]);
    (ids, prop::collection::vec(any::<u8>(), 7)).prop_map(|(id, payload)| {
        let mut data = [0u8; 64];
        data[..7].copy_from_slice(&payload);
        data[7] = crc8(&payload);
        RawFrame {
            id,
            len: 8,
            fd: false,
            data,
        }
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 12, .. ProptestConfig::default() })]

    #[test]
    fn rejected_frames_change_nothing(mut extra in prop::collection::vec((0usize..15_000, garbage()), 1..400)) {
        extra.sort_by_key(|e| e.0);
        // keep only what validation rejects: those must leave the estimate bit-identical
        extra.retain(|(_, f)| decode_frame(f).is_err());
        let (clean, _) = replay(&[]);
        let (dirty, node) = replay(&extra);
        let s = node.stats();
        prop_assert_eq!(s.unknown_id + s.dlc_errors + s.crc_errors + s.range_errors, extra.len() as u64);
        // the same output frames, apart from DR_DIAG (which counts the rejections)
        let strip = |v: &[(i64, RawFrame)]| -> Vec<(i64, RawFrame)> {
            v.iter().filter(|(_, f)| f.id != beacon_dr::frames::ID_DR_DIAG).copied().collect()
        };
        prop_assert_eq!(strip(&clean), strip(&dirty));
    }

    #[test]
    fn any_frames_leave_every_output_finite(
        extra in prop::collection::vec(
            (0usize..15_000, prop_oneof![garbage(), valid_crc()]),
            1..300,
        )
    ) {
        let mut extra = extra;
        extra.sort_by_key(|e| e.0);
        // about half of them have the CRC right: their signals, counters and beacon ids
        // are arbitrary, accepted or rejected as out of range
        let (out, node) = replay(&extra);
        prop_assert!(node.stats().received > 0);
        for (_, f) in &out {
            match decode_frame(f) {
                Ok(Message::DrPosition(p)) => prop_assert!(p.latitude_deg.is_finite() && p.longitude_deg.is_finite()),
                Ok(Message::DrLocal(l)) => prop_assert!(l.east_m.is_finite() && l.north_m.is_finite()),
                Ok(_) => {}
                Err(e) => prop_assert!(false, "the node sent an invalid frame: {e}"),
            }
        }
        let e = node.estimate();
        prop_assert!(e.east_m.is_finite() && e.north_m.is_finite() && e.heading_deg.is_finite());
        prop_assert!(e.error_radius_m >= 0.0 && !e.error_radius_m.is_nan());
        prop_assert!(e.covariance_m2.iter().all(|v| v.is_finite()), "{:?}", e.covariance_m2);
        prop_assert!(e.yaw_bias_dps.is_finite() && e.yaw_scale_error.is_finite() && e.odometer_scale_error.is_finite());
    }
}

/// The node has no clock of its own: a drive gives the same outputs whenever it happened,
/// its clock started at 1 s or at a log's Unix time (1.7e15 us). Shifted by whole seconds,
/// so that the outputs' schedule keeps its phase to the inputs. The drive: no stop at all
/// and a gyro 0.8 deg/s off, where the fixes alone teach the bias and show how fast it
/// walks (seed 2 takes a faster walk up at 321 s). The bias walk's sensitivity once took
/// the time since 1970 as walked; raising the walk then threw the covariance out (a bias
/// sigma of 9.5 deg/s and an ErrorRadius of 336 m after an ordinary fix at 366 s).
#[test]
fn a_drive_gives_the_same_outputs_whenever_it_happened() {
    let mut sc = beacon_dr::sim::scenarios::by_name("no-stop-bias").unwrap();
    sc.sensors.gyro.zero_offset_mv = 20.0;
    sc.sensors.gyro.zero_offset_max_mv = 0.0;
    let run = beacon_dr::sim::simulate(&sc, 2);
    let outputs = |offset_us: i64| {
        let mut node = Node::new(&Config::default());
        let mut out = Vec::new();
        for f in &run.frames {
            node.handle_frame(f.t_us + offset_us, Port::Beacon, &f.frame, &mut out);
        }
        out.iter()
            .map(|(t, f)| (t - offset_us, *f))
            .collect::<Vec<_>>()
    };
    let logged = outputs(0);
    assert!(logged.len() > 10_000, "{} outputs", logged.len());
    let whole_s = run.t0_us - run.t0_us.rem_euclid(1_000_000);
    for (when, offset_us) in [
        ("from 1 s", 1_000_000 - whole_s),
        ("a year later", 365 * 86_400 * 1_000_000),
    ] {
        let shifted = outputs(offset_us);
        assert_eq!(shifted.len(), logged.len(), "{when}");
        let first = logged.iter().zip(&shifted).position(|(a, b)| a != b);
        assert_eq!(
            first, None,
            "{when}: the outputs differ from output {first:?} on"
        );
    }
}
