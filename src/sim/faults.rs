//! Bus faults injected on request: what a gateway meets on a real vehicle bus.
//!
//! Faults are applied to already encoded frames (after the alive counters were assigned),
//! the way a real transmission error or a lost frame looks. Each kind hits distinct frames,
//! so the [`FaultReport`] counts are exact and a test can compare them with what the engine
//! counted. All faults are off by default.

use crate::frames::{ID_BEACON_INFO, RawFrame, crc8};
use rand::Rng;
use rand::seq::index::sample;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

/// Which faults to inject.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct Faults {
    /// Fraction of eligible frames that never reach the log (alive-counter gaps).
    pub drop_fraction: f64,
    /// Fraction of eligible frames whose CRC byte has one bit flipped.
    pub crc_fraction: f64,
    /// Number of eligible frames sent with a wrong DLC (2..=7).
    pub wrong_dlc_count: usize,
    /// Frames per second of ids that are not in the contract (other ECUs' traffic).
    pub unknown_id_rate_hz: f64,
    /// Number of BEACON_INFO latitude pages of real beacons re-encoded with latitude 95 deg
    /// (outside the signal's -90..90 range, correct CRC).
    pub out_of_range_count: usize,
    /// Extra timestamp jitter U(0, max) on top of the bus jitter (us). Keep it below half
    /// the shortest period (5 ms) so no message overtakes its own predecessor.
    pub extra_jitter_us: u32,
    /// A roadside unit that announces a position far away, passed once.
    pub spoofed_beacon: Option<SpoofedBeacon>,
    /// Let drop/CRC/DLC faults hit BEACON_PASSAGE frames too (off: every scripted fix
    /// reaches the engine, so scenario results stay comparable).
    pub include_passages: bool,
}

/// A spoofed beacon: its pages are sent for 2 s before its passage, which is reported when
/// the car reaches route coordinate `at_s_m`; it announces the car's true position there
/// plus the offset.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SpoofedBeacon {
    pub id: u16,
    pub at_s_m: f64,
    pub offset_east_m: f64,
    pub offset_north_m: f64,
}

/// What was injected (exact counts).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct FaultReport {
    /// Frames the faults could hit (periodic sensor frames, and passages if enabled).
    pub eligible: usize,
    pub dropped: usize,
    pub crc_corrupted: usize,
    pub wrong_dlc: usize,
    pub out_of_range: usize,
    pub unknown_ids: usize,
    /// BEACON_INFO pages and the BEACON_PASSAGE of the spoofed beacon.
    pub spoofed_frames: usize,
}

/// A frame on its way to the log, with what the fault injector may do to it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tagged {
    pub t_us: i64,
    pub frame: RawFrame,
    pub eligible: bool,
    /// A BEACON_INFO latitude page of a real beacon (target of out-of-range faults).
    pub lat_page: bool,
}

/// Ids used for unknown-frame noise: none is in the contract.
pub const UNKNOWN_IDS: [u32; 6] = [0x0A0, 0x1F0, 0x2A5, 0x3E8, 0x500, 0x7DF];

/// Applies drop, CRC, DLC and range faults in place (dropped frames are removed).
pub fn apply(frames: &mut Vec<Tagged>, f: &Faults, rng: &mut ChaCha8Rng, report: &mut FaultReport) {
    report.eligible = frames.iter().filter(|t| t.eligible).count();
    let mut keep = vec![true; frames.len()];
    let mut touched = vec![false; frames.len()];
    for (i, t) in frames.iter().enumerate() {
        if t.eligible && f.drop_fraction > 0.0 && rng.random_bool(f.drop_fraction.clamp(0.0, 1.0)) {
            keep[i] = false;
            touched[i] = true;
            report.dropped += 1;
        }
    }
    for (i, t) in frames.iter_mut().enumerate() {
        if t.eligible
            && !touched[i]
            && f.crc_fraction > 0.0
            && rng.random_bool(f.crc_fraction.clamp(0.0, 1.0))
        {
            t.frame.data[7] ^= 1 << rng.random_range(0..8);
            touched[i] = true;
            report.crc_corrupted += 1;
        }
    }
    let pick = |pred: &dyn Fn(usize) -> bool,
                n: usize,
                rng: &mut ChaCha8Rng,
                touched: &mut Vec<bool>|
     -> Vec<usize> {
        let cands: Vec<usize> = (0..touched.len())
            .filter(|&i| !touched[i] && pred(i))
            .collect();
        let n = n.min(cands.len());
        let mut chosen: Vec<usize> = sample(rng, cands.len(), n)
            .into_iter()
            .map(|k| cands[k])
            .collect();
        chosen.sort_unstable();
        for &i in &chosen {
            touched[i] = true;
        }
        chosen
    };
    let eligible: Vec<bool> = frames.iter().map(|t| t.eligible).collect();
    for i in pick(&|i| eligible[i], f.wrong_dlc_count, rng, &mut touched) {
        let len: u8 = rng.random_range(2..=7);
        let f = &mut frames[i].frame;
        f.len = len;
        // bytes beyond the DLC are not on the wire (a log read back has zeros there)
        f.data[usize::from(len)..].fill(0);
        report.wrong_dlc += 1;
    }
    let lat: Vec<bool> = frames.iter().map(|t| t.lat_page).collect();
    for i in pick(&|i| lat[i], f.out_of_range_count, rng, &mut touched) {
        set_latitude_raw(&mut frames[i].frame, 950_000_000);
        report.out_of_range += 1;
    }
    let mut k = keep.into_iter();
    frames.retain(|_| k.next().unwrap_or(true));
}

/// Writes a raw latitude (1e-7 deg) into a BEACON_INFO page-0 frame and re-computes its CRC
/// (the Encoder clamps to the DBC range, so an out-of-range value is made by hand).
pub fn set_latitude_raw(f: &mut RawFrame, raw: i32) {
    debug_assert_eq!(f.id, ID_BEACON_INFO);
    let mut w = u64::from_le_bytes(f.first8());
    let mask = 0xFFFF_FFFFu64 << 20;
    w = (w & !mask) | ((u64::from(raw as u32)) << 20);
    f.data[..8].copy_from_slice(&w.to_le_bytes());
    f.data[7] = crc8(&f.data[..7]);
}

/// Frames of ids outside the contract, at `rate_hz` over `[0, duration_us)`.
pub fn unknown_frames(
    rate_hz: f64,
    duration_us: i64,
    rng: &mut ChaCha8Rng,
) -> Vec<(i64, RawFrame)> {
    let n = (rate_hz * duration_us as f64 / 1e6).round().max(0.0) as usize;
    let mut out: Vec<(i64, RawFrame)> = (0..n)
        .map(|_| {
            let t = rng.random_range(0..duration_us.max(1));
            let id = UNKNOWN_IDS[rng.random_range(0..UNKNOWN_IDS.len())];
            let len: u8 = rng.random_range(0..=8);
            let mut data = [0u8; 8];
            rng.fill(&mut data[..usize::from(len)]);
            (t, RawFrame::new(id, &data[..usize::from(len)]))
        })
        .collect();
    out.sort_by_key(|x| x.0);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frames::{BeaconInfo, BeaconInfoPage, Encoder, FrameError, Message, decode_frame};
    use rand::SeedableRng;

    #[test]
    fn an_out_of_range_latitude_has_a_valid_crc_and_is_rejected_for_its_range() {
        let mut enc = Encoder::new();
        let mut f = enc.encode(&Message::BeaconInfo(BeaconInfo {
            beacon_id: 3,
            page: BeaconInfoPage::LatitudeDeg(34.7),
        }));
        set_latitude_raw(&mut f, 950_000_000);
        assert_eq!(f.data[7], crc8(&f.data[..7]));
        let r = decode_frame(&f);
        assert!(matches!(r, Err(FrameError::OutOfRange { .. })), "{r:?}");
    }

    #[test]
    fn fault_counts_match_the_requested_rates() {
        let mut enc = Encoder::new();
        let mut v: Vec<Tagged> = (0..20_000)
            .map(|i| Tagged {
                t_us: i * 10_000,
                frame: enc.encode(&Message::BeaconInfo(BeaconInfo {
                    beacon_id: 1,
                    page: BeaconInfoPage::LatitudeDeg(34.0),
                })),
                eligible: i % 10 != 0,
                lat_page: true,
            })
            .collect();
        let f = Faults {
            drop_fraction: 0.01,
            crc_fraction: 0.005,
            wrong_dlc_count: 5,
            out_of_range_count: 3,
            ..Default::default()
        };
        let mut rep = FaultReport::default();
        apply(&mut v, &f, &mut ChaCha8Rng::seed_from_u64(1), &mut rep);
        assert_eq!(rep.eligible, 18_000);
        assert!((130..=230).contains(&rep.dropped), "{rep:?}");
        assert!((55..=125).contains(&rep.crc_corrupted), "{rep:?}");
        assert_eq!((rep.wrong_dlc, rep.out_of_range), (5, 3));
        assert_eq!(v.len(), 20_000 - rep.dropped);
        let bad_crc = v
            .iter()
            .filter(|t| t.frame.len == 8 && t.frame.data[7] != crc8(&t.frame.data[..7]))
            .count();
        assert_eq!(bad_crc, rep.crc_corrupted);
        assert_eq!(v.iter().filter(|t| t.frame.len != 8).count(), 5);
        // ineligible frames are never touched
        assert!(
            v.iter()
                .filter(|t| !t.eligible)
                .all(|t| t.frame.len == 8 && t.frame.data[7] == crc8(&t.frame.data[..7]))
        );
        assert_eq!(v.iter().filter(|t| !t.eligible).count(), 2_000);
    }

    #[test]
    fn unknown_frames_come_at_the_requested_rate_with_foreign_ids() {
        let v = unknown_frames(2.0, 600_000_000, &mut ChaCha8Rng::seed_from_u64(2));
        assert_eq!(v.len(), 1200);
        assert!(
            v.iter()
                .all(|(_, f)| UNKNOWN_IDS.contains(&f.id) && f.len <= 8)
        );
        assert!(v.windows(2).all(|w| w[0].0 <= w[1].0));
    }
}
