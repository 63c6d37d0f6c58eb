//! The socket side of the live service, as pure functions: kernel filters, frame
//! conversion, transmit-error classes, the reopen backoff.
use beacon_dr::frames::RawFrame;
use beacon_dr::gateway::socket::{
    Backoff, INPUT_IDS, TxError, can_from_raw, classify_tx_error, fd_mode_missing_in,
    input_filters, passes_input_filter, raw_from_can, raw_from_canfd, rx_error_needs_reopen,
};
use std::io;
use std::time::Duration;

/// The kernel's CAN_RAW filter rule: a frame passes if any filter matches.
fn kernel_passes(can_id: u32) -> bool {
    input_filters()
        .iter()
        .any(|&(id, mask)| can_id & mask == id & mask)
}

#[test]
fn the_kernel_passes_exactly_the_four_input_messages() {
    assert_eq!(INPUT_IDS, [0x120, 0x121, 0x130, 0x131]);
    for id in INPUT_IDS {
        assert!(kernel_passes(id), "{id:#x}");
        assert!(!kernel_passes(id | libc::CAN_EFF_FLAG), "extended {id:#x}");
        assert!(!kernel_passes(id | libc::CAN_RTR_FLAG), "remote {id:#x}");
    }
    for id in [
        0x000, 0x122, 0x12F, 0x132, 0x300, 0x301, 0x304, 0x520, 0x7FF,
    ] {
        assert!(!kernel_passes(id), "{id:#x}");
    }
    // An extended id whose low 11 bits are an input id does not pass either.
    assert!(!kernel_passes(0x1ABC_D120 | libc::CAN_EFF_FLAG));
}

#[test]
fn user_space_applies_the_same_filter_as_the_kernel() {
    let probes = [0x120, 0x121, 0x130, 0x131, 0x122, 0x300, 0x7FF, 0x0];
    for id in probes {
        for flags in [0, libc::CAN_EFF_FLAG, libc::CAN_RTR_FLAG] {
            assert_eq!(
                passes_input_filter(id | flags),
                kernel_passes(id | flags),
                "{:#x}",
                id | flags
            );
        }
    }
    assert!(passes_input_filter(0x131) && !passes_input_filter(0x132));
}

#[test]
fn frames_convert_both_ways_and_odd_frames_stay_odd() {
    let f = RawFrame::classic(0x301, [1, 2, 3, 4, 5, 6, 7, 8]);
    let c = can_from_raw(&f);
    assert_eq!((c.can_id, c.can_dlc, c.data), (0x301, 8, f.first8()));
    assert_eq!(raw_from_can(&c), f);
    // A short frame keeps its DLC (the node rejects it as a DLC error).
    let short = RawFrame::new(0x120, &[9, 9, 9, 9, 9]);
    assert_eq!(raw_from_can(&can_from_raw(&short)), short);
    // Extended and remote frames keep their flags, so their id is > 0x7FF (unknown).
    let mut ext = can_from_raw(&RawFrame::classic(0x120, [0; 8]));
    ext.can_id |= libc::CAN_EFF_FLAG;
    assert!(raw_from_can(&ext).id > 0x7FF);
    let mut rtr = ext;
    rtr.can_id = 0x121 | libc::CAN_RTR_FLAG;
    assert!(raw_from_can(&rtr).id > 0x7FF);
    // A DLC above 8 (CAN FD length field misuse) is clamped to the 8 data bytes.
    let mut long = can_from_raw(&f);
    long.can_dlc = 15;
    assert_eq!(raw_from_can(&long).len, 8);
}

#[test]
fn can_fd_frames_from_the_kernel_keep_their_length_and_flags() {
    // SAFETY: canfd_frame is plain old data; all-zero is a valid value.
    let mut k: libc::canfd_frame = unsafe { std::mem::zeroed() };
    k.can_id = 0x04A;
    k.len = 32;
    for (i, b) in k.data.iter_mut().enumerate() {
        *b = i as u8;
    }
    let f = raw_from_canfd(&k);
    assert!(f.fd);
    assert_eq!((f.id, f.len), (0x04A, 32));
    assert_eq!(f.payload(), &k.data[..32]);
    // bytes past the length are not the frame's
    assert!(f.data[32..].iter().all(|&b| b == 0));
    // a length field past 64 (never from a kernel) is held to the 64 data bytes
    k.len = 200;
    assert_eq!(raw_from_canfd(&k).len, 64);
    // an extended FD frame keeps its flag: not a contract id
    k.can_id = 0x18FE_F100 | libc::CAN_EFF_FLAG;
    assert!(raw_from_canfd(&k).id > 0x7FF);
}

#[test]
fn transmit_errors_all_mean_drop_and_count_and_some_mean_reopen() {
    let os = io::Error::from_raw_os_error;
    assert_eq!(classify_tx_error(&os(libc::ENOBUFS)), TxError::QueueFull);
    assert_eq!(classify_tx_error(&os(libc::EAGAIN)), TxError::QueueFull);
    assert_eq!(
        classify_tx_error(&io::Error::from(io::ErrorKind::WouldBlock)),
        TxError::QueueFull
    );
    assert_eq!(classify_tx_error(&os(libc::ENETDOWN)), TxError::BusDown);
    assert_eq!(classify_tx_error(&os(libc::EIO)), TxError::BusDown);
    assert_eq!(classify_tx_error(&os(libc::ENODEV)), TxError::InterfaceGone);
    assert_eq!(classify_tx_error(&os(libc::ENXIO)), TxError::InterfaceGone);
    assert_eq!(
        classify_tx_error(&os(libc::EINVAL)),
        TxError::Other(libc::EINVAL)
    );
}

#[test]
fn receive_errors_other_than_try_again_reopen_the_socket() {
    let os = io::Error::from_raw_os_error;
    assert!(rx_error_needs_reopen(&os(libc::ENETDOWN)), "interface down");
    assert!(
        rx_error_needs_reopen(&os(libc::ENODEV)),
        "interface deleted"
    );
    assert!(rx_error_needs_reopen(&os(libc::EIO)));
    assert!(!rx_error_needs_reopen(&os(libc::EINTR)));
    assert!(!rx_error_needs_reopen(&io::Error::from(
        io::ErrorKind::WouldBlock
    )));
}

#[test]
fn reopening_backs_off_from_100_ms_doubling_to_5_s() {
    let mut b = Backoff::reopen_policy();
    let ms: Vec<u128> = (0..9).map(|_| b.next_delay().as_millis()).collect();
    assert_eq!(ms, [100, 200, 400, 800, 1600, 3200, 5000, 5000, 5000]);
    b.reset();
    assert_eq!(b.next_delay(), Duration::from_millis(100));
    let mut custom = Backoff::new(Duration::from_millis(30), Duration::from_millis(100));
    let ms: Vec<u128> = (0..4).map(|_| custom.next_delay().as_millis()).collect();
    assert_eq!(ms, [30, 60, 100, 100]);
}

#[test]
fn a_classic_bus_under_a_mapping_of_fd_frames_is_named_with_the_fix() {
    let root = tempfile::tempdir().unwrap();
    for (iface, mtu) in [("can0", "16\n"), ("can1", "72\n")] {
        std::fs::create_dir_all(root.path().join(iface)).unwrap();
        std::fs::write(root.path().join(iface).join("mtu"), mtu).unwrap();
    }
    let why = fd_mode_missing_in(root.path(), "can0", 32).expect("MTU 16 carries no FD frame");
    assert!(
        why.contains("MTU 16") && why.contains("up to byte 32") && why.contains("fd on"),
        "{why}"
    );
    // an FD bus, a mapping of classic frames, an interface sysfs does not know: nothing
    assert_eq!(fd_mode_missing_in(root.path(), "can1", 32), None);
    assert_eq!(fd_mode_missing_in(root.path(), "can0", 8), None);
    assert_eq!(fd_mode_missing_in(root.path(), "vcan9", 32), None);
}
