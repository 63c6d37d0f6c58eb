//! Virtual beacons on a recorded drive: `beacon-dr beacons add`.
//!
//! A drive recorded with a reference receiver (any candump log plus a truth track) becomes
//! a test drive for the gateway: roadside units are placed on the truth track every
//! `every` metres of path from `first`, and their frames are merged into the log as the
//! beacon receiver would have sent them, on the beacon interface:
//! - **BEACON_INFO** pages (latitude and longitude alternating every 50 ms) from the point
//!   the car enters the communication area (30 m before the unit) until the passage;
//! - **BEACON_PASSAGE** `DetectionDelay` after the cut-off instant.
//!
//! With the paper's fix error area (sec. 4.3, Fig. 19/21), drawn per unit from a seeded
//! generator: the cut-off is seen when the car is `U(-0.29, +0.11)` m along the road from
//! the unit, and the car is `N(0, 0.295)` m across the lane from it (99 % within
//! +-0.76 m), so the fix the engine makes (the unit's surveyed position, at the cut-off
//! instant) is off the truth by that much; `DetectionDelay` is `U(0, 20 ms)` in 0.1 ms
//! steps. Frames are encoded with the project's [`Encoder`] (alive counters, CRC).
//!
//! The surveyed position is the point of the truth track at the unit's path distance,
//! moved by the lateral draw; the truth is interpolated linearly between its rows.

use crate::candump::{self, LogFrame};
use crate::config::shown_number;
use crate::frames::{BeaconInfo, BeaconInfoPage, BeaconPassage, Encoder, Message, RawFrame};
use crate::geo::LocalFrame;
use crate::sim::truth::{BeaconSite, TruthRow};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// Where and how the units are placed.
#[derive(Debug, Clone, PartialEq)]
pub struct VirtualBeacons {
    /// Path distance of the first unit from the truth's start (m).
    pub first_m: f64,
    /// Path distance between units (m).
    pub every_m: f64,
    /// Id of the first unit; the next ones count up.
    pub first_id: u16,
    pub seed: u64,
    /// The communication area starts this far before the unit (m).
    pub area_before_m: f64,
    /// BEACON_INFO page period (ms).
    pub info_period_ms: u32,
    /// Lateral fix error, 1 sigma (m): the paper's 99 % within +-0.76 m.
    pub lateral_sigma_m: f64,
    /// Longitudinal fix error U(min, max) (m).
    pub longitudinal_min_m: f64,
    pub longitudinal_max_m: f64,
    /// DetectionDelay U(0, max) (s).
    pub max_detection_delay_s: f64,
    /// Only units whose passage frame falls inside this span (us, log clock: the recorded
    /// drive's first and last frame) are placed, and no page goes before its start: a
    /// truth that runs longer than the log must not put frames where the log has no motion.
    /// `None`: the whole truth.
    pub window_us: Option<(i64, i64)>,
}

impl Default for VirtualBeacons {
    fn default() -> Self {
        Self {
            first_m: 200.0,
            every_m: 200.0,
            first_id: 1,
            seed: 1,
            area_before_m: 30.0,
            info_period_ms: 50,
            lateral_sigma_m: 0.76 / 2.5758,
            longitudinal_min_m: -0.29,
            longitudinal_max_m: 0.11,
            max_detection_delay_s: 0.020,
            window_us: None,
        }
    }
}

/// One placed unit and its passage.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlacedBeacon {
    pub site: BeaconSite,
    /// Path distance of the unit along the truth (m).
    pub at_m: f64,
    /// The car's offset from the unit when the cut-off is seen: along the road, to the
    /// left (m): the fix error.
    pub longitudinal_error_m: f64,
    pub lateral_error_m: f64,
    /// Cut-off instant and the passage frame's time (us, log clock).
    pub t_cutoff_us: i64,
    pub t_frame_us: i64,
    pub detection_delay_s: f64,
}

/// Frames with their time (us), in time order.
pub type TimedFrames = Vec<(i64, RawFrame)>;

/// What [`place`] made.
#[derive(Debug, Clone, PartialEq)]
pub struct Placement {
    /// The units placed, in path order.
    pub placed: Vec<PlacedBeacon>,
    /// Their pages and passages.
    pub frames: TimedFrames,
    /// Path distances (m) of the units the truth would have had where its passage falls
    /// outside [`VirtualBeacons::window_us`]: not placed.
    pub outside_m: Vec<f64>,
}

/// The truth at path distance `d` (linear between rows), with the direction of travel
/// there (unit vector east, north). `None` beyond the track.
fn at_distance(rows: &[TruthRow], d: f64) -> Option<(i64, f64, f64, f64, f64)> {
    // the first row at or beyond `d` (the track's start itself for d = 0)
    let i = rows.partition_point(|r| r.distance_m < d).max(1);
    if i >= rows.len() || d < rows[0].distance_m {
        return None;
    }
    let (a, b) = (rows[i - 1], rows[i]);
    let span = b.distance_m - a.distance_m;
    let f = if span > 0.0 {
        (d - a.distance_m) / span
    } else {
        0.0
    };
    let (de, dn) = (b.east_m - a.east_m, b.north_m - a.north_m);
    let len = de.hypot(dn);
    let (ue, un) = if len > 0.0 {
        (de / len, dn / len)
    } else {
        let h = a.heading_deg.to_radians();
        (h.sin(), h.cos())
    };
    let t = a.t_us as f64 + f * (b.t_us - a.t_us) as f64;
    Some((
        t.round() as i64,
        a.east_m + f * de,
        a.north_m + f * dn,
        ue,
        un,
    ))
}

/// The truth time at path distance `d` (the first time the car is there).
fn time_at(rows: &[TruthRow], d: f64) -> Option<i64> {
    at_distance(rows, d).map(|x| x.0)
}

/// Places the units on `truth` and makes their frames, in time order. The truth's
/// east/north are re-projected from its lat/lon (tangent plane at the first row), and the
/// path length taken from consecutive rows, so any truth format serves.
pub fn place(truth: &[TruthRow], cfg: &VirtualBeacons) -> Result<Placement, String> {
    let first = truth.first().ok_or("the truth is empty")?;
    // a car is in one unit's communication area at a time
    if !(cfg.every_m.is_finite() && cfg.every_m >= cfg.area_before_m) {
        return Err(format!(
            "--every must be at least the communication area's {} m (the receiver reads one unit at a time), got {}",
            cfg.area_before_m,
            shown_number(cfg.every_m)
        ));
    }
    if !(cfg.first_m.is_finite() && cfg.first_m >= 0.0) {
        return Err(format!(
            "--first must be 0 or more, got {}",
            shown_number(cfg.first_m)
        ));
    }
    let plane = LocalFrame::new(first.latitude_deg, first.longitude_deg);
    let mut rows: Vec<TruthRow> = Vec::with_capacity(truth.len());
    let mut dist = 0.0;
    for r in truth {
        let (e, n) = plane.to_local(r.latitude_deg, r.longitude_deg);
        if let Some(p) = rows.last() {
            dist += (e - p.east_m).hypot(n - p.north_m);
        }
        rows.push(TruthRow {
            east_m: e,
            north_m: n,
            distance_m: dist,
            ..*r
        });
    }
    let total = dist;
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let lateral = Normal::new(0.0, cfg.lateral_sigma_m.max(0.0)).map_err(|e| e.to_string())?;
    let mut enc = Encoder::new();
    let mut placed = Vec::new();
    let mut outside_m = Vec::new();
    let mut pending: Vec<(i64, Message)> = Vec::new();
    let page_us = i64::from(cfg.info_period_ms.max(1)) * 1000;
    let mut k = 0u32;
    loop {
        let at = cfg.first_m + f64::from(k) * cfg.every_m;
        // the cut-off may be up to the longitudinal maximum beyond the unit
        if at + cfg.longitudinal_max_m.max(0.0) >= total {
            break;
        }
        // the placed units count up from the first id (one skipped before the log's start
        // takes none)
        let id = cfg
            .first_id
            .checked_add(u16::try_from(placed.len()).map_err(|_| {
                "more than 65535 units: place them further apart (--every)"
            })?)
            .ok_or("beacon ids beyond 65535: place the units further apart (--every) or start lower (--first-id)")?;
        let long = rng.random_range(cfg.longitudinal_min_m..=cfg.longitudinal_max_m);
        let lat_err = lateral.sample(&mut rng);
        let delay = (rng.random_range(0.0..=cfg.max_detection_delay_s) * 1e4).round() / 1e4;
        let Some((_, e, n, ue, un)) = at_distance(&rows, at) else {
            break;
        };
        let cut = (at + long).max(0.0);
        let Some(t_cut) = time_at(&rows, cut) else {
            break;
        };
        // the car is `lat_err` to the left of the unit: the unit is to its right
        let (left_e, left_n) = (-un, ue);
        let (se, sn) = (e - lat_err * left_e, n - lat_err * left_n);
        let (slat, slon) = plane.to_wgs84(se, sn);
        let t_frame = t_cut + (delay * 1e6).round() as i64;
        let (log_start, log_end) = cfg.window_us.unwrap_or((i64::MIN, i64::MAX));
        if !(log_start..=log_end).contains(&t_frame) {
            outside_m.push(at);
            k += 1;
            continue;
        }
        let area_start = time_at(&rows, (at - cfg.area_before_m).max(0.0)).unwrap_or(first.t_us);
        let mut tp = area_start.max(first.t_us).max(log_start);
        let mut page = 0u8;
        while tp < t_frame {
            let p = if page == 0 {
                BeaconInfoPage::LatitudeDeg(slat)
            } else {
                BeaconInfoPage::LongitudeDeg(slon)
            };
            pending.push((
                tp,
                Message::BeaconInfo(BeaconInfo {
                    beacon_id: id,
                    page: p,
                }),
            ));
            page ^= 1;
            tp += page_us;
        }
        pending.push((
            t_frame,
            Message::BeaconPassage(BeaconPassage {
                beacon_id: id,
                detection_delay_s: delay,
            }),
        ));
        placed.push(PlacedBeacon {
            site: BeaconSite {
                id,
                latitude_deg: slat,
                longitude_deg: slon,
                east_m: se,
                north_m: sn,
                spoofed: false,
            },
            at_m: at,
            longitudinal_error_m: long,
            lateral_error_m: lat_err,
            t_cutoff_us: t_cut,
            t_frame_us: t_frame,
            detection_delay_s: delay,
        });
        k += 1;
    }
    // encode in time order: the alive counters count in the order the bus sees frames
    pending.sort_by_key(|(t, _)| *t);
    let frames = pending
        .into_iter()
        .map(|(t, m)| (t, enc.encode(&m)))
        .collect();
    Ok(Placement {
        placed,
        frames,
        outside_m,
    })
}

/// Merges `frames` (time-sorted, written on `iface`) into the candump log `input`, line by
/// line: input lines are copied unchanged, and each new frame goes before the first input
/// line stamped after it. Returns the number of input lines copied.
pub fn merge<R: std::io::BufRead, W: std::io::Write>(
    mut input: R,
    frames: &[(i64, RawFrame)],
    iface: &str,
    mut output: W,
) -> std::io::Result<u64> {
    let mut line = Vec::with_capacity(128);
    let mut next = 0;
    let mut lines = 0u64;
    let mut buf = Vec::with_capacity(64);
    let mut write_frame = |out: &mut W, t: i64, f: &RawFrame| -> std::io::Result<()> {
        buf.clear();
        candump::format_line(&mut buf, t, iface.as_bytes(), f);
        out.write_all(&buf)
    };
    loop {
        line.clear();
        if input.read_until(b'\n', &mut line)? == 0 {
            break;
        }
        lines += 1;
        let t = std::str::from_utf8(&line)
            .ok()
            .and_then(|s| candump::parse_log_line(s.trim_end()).ok().flatten())
            .map(|(f, _): (LogFrame, &str)| f.t_us);
        if let Some(t) = t {
            while next < frames.len() && frames[next].0 < t {
                write_frame(&mut output, frames[next].0, &frames[next].1)?;
                next += 1;
            }
        }
        output.write_all(&line)?;
        if !line.ends_with(b"\n") {
            output.write_all(b"\n")?;
        }
    }
    for (t, f) in &frames[next..] {
        write_frame(&mut output, *t, f)?;
    }
    output.flush()?;
    Ok(lines)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frames::{Decoder, decode_frame};

    /// A straight drive north at 10 m/s for 100 s, 20 Hz.
    fn straight() -> Vec<TruthRow> {
        let plane = LocalFrame::new(35.0, 139.0);
        (0..2000)
            .map(|i| {
                let n = i as f64 * 0.5;
                let (lat, lon) = plane.to_wgs84(0.0, n);
                TruthRow {
                    t_us: 1_000_000_000 + i * 50_000,
                    east_m: 0.0,
                    north_m: n,
                    heading_deg: 0.0,
                    speed_mps: 10.0,
                    latitude_deg: lat,
                    longitude_deg: lon,
                    distance_m: n,
                }
            })
            .collect()
    }

    #[test]
    fn units_sit_every_so_many_metres_within_the_paper_error_area() {
        let truth = straight();
        let cfg = VirtualBeacons {
            first_m: 100.0,
            every_m: 200.0,
            ..Default::default()
        };
        let Placement { placed, frames, .. } = place(&truth, &cfg).unwrap();
        // 100, 300, ..., 900 on a 999.5 m drive
        assert_eq!(placed.len(), 5);
        for (k, p) in placed.iter().enumerate() {
            assert_eq!(p.site.id, 1 + k as u16);
            assert!((p.at_m - (100.0 + 200.0 * k as f64)).abs() < 1e-9);
            assert!((-0.29..=0.11).contains(&p.longitudinal_error_m));
            // the unit is beside the track by the lateral error (the car is to its left)
            assert!((p.site.east_m - p.lateral_error_m).abs() < 1e-6, "{p:?}");
            assert!((p.site.north_m - p.at_m).abs() < 1e-6);
            // the cut-off when the car is at the unit + the longitudinal error
            let expect_t = 1_000_000_000 + ((p.at_m + p.longitudinal_error_m) / 10.0 * 1e6) as i64;
            assert!(
                (p.t_cutoff_us - expect_t).abs() <= 1,
                "{} {}",
                p.t_cutoff_us,
                expect_t
            );
            assert!(p.detection_delay_s <= 0.020);
        }
        // frames decode, pages precede each passage, counters run without gaps
        let mut dec = Decoder::new();
        let mut last_t = i64::MIN;
        let mut passages = 0;
        for (t, f) in &frames {
            assert!(*t >= last_t);
            last_t = *t;
            let d = dec.decode(f).unwrap();
            assert_eq!(d.lost, 0);
            if let Message::BeaconPassage(p) = d.message {
                let pl = &placed[passages];
                assert_eq!(p.beacon_id, pl.site.id);
                assert_eq!(*t, pl.t_frame_us);
                passages += 1;
            }
        }
        assert_eq!(passages, 5);
        // 30 m at 10 m/s = 3 s of pages every 50 ms before the first passage
        let pages_first = frames
            .iter()
            .filter(
                |(_, f)| matches!(decode_frame(f), Ok(Message::BeaconInfo(b)) if b.beacon_id == 1),
            )
            .count();
        assert!((59..=61).contains(&pages_first), "{pages_first}");
        // the same seed gives the same drive, another seed another one
        assert_eq!(place(&truth, &cfg).unwrap().placed, placed);
        let other = place(&truth, &VirtualBeacons { seed: 2, ..cfg })
            .unwrap()
            .placed;
        assert_ne!(other[0].lateral_error_m, placed[0].lateral_error_m);
    }

    #[test]
    fn merging_keeps_every_input_line_and_orders_new_frames_by_time() {
        let log =
            "(10.000000) can0 024#00\n# comment\n(10.200000) can0 024#01\n(10.400000) can0 024#02";
        let f = RawFrame::new(0x131, &[1, 2, 3, 4, 5, 6, 7, 8]);
        let frames = vec![(10_100_000, f), (10_200_000, f), (11_000_000, f)];
        let mut out = Vec::new();
        let n = merge(log.as_bytes(), &frames, "can1", &mut out).unwrap();
        assert_eq!(n, 4);
        let text = String::from_utf8(out).unwrap();
        assert_eq!(
            text,
            "(10.000000) can0 024#00\n# comment\n\
             (0000000010.100000) can1 131#0102030405060708\n\
             (10.200000) can0 024#01\n\
             (0000000010.200000) can1 131#0102030405060708\n\
             (10.400000) can0 024#02\n\
             (0000000011.000000) can1 131#0102030405060708\n"
        );
    }

    #[test]
    fn a_unit_at_the_start_of_the_track_is_placed() {
        let truth = straight();
        let cfg = VirtualBeacons {
            first_m: 0.0,
            every_m: 500.0,
            ..Default::default()
        };
        let placed = place(&truth, &cfg).unwrap().placed;
        assert_eq!(placed.len(), 2);
        assert_eq!(placed[0].at_m, 0.0);
        assert!(placed[0].t_cutoff_us >= truth[0].t_us);
    }

    #[test]
    fn units_outside_the_logs_span_are_not_placed() {
        // the truth runs 100 s, the log from 25 s to 75 s: the units every 100 m (10 s) that
        // pass before 25 s or after 75 s get no frame, the first inside gets the first id,
        // and no page goes before the log's start
        let truth = straight();
        let t0 = truth[0].t_us;
        let window = (t0 + 25_000_000, t0 + 75_000_000);
        let cfg = VirtualBeacons {
            first_m: 100.0,
            every_m: 100.0,
            first_id: 7,
            window_us: Some(window),
            ..Default::default()
        };
        let Placement {
            placed,
            frames,
            outside_m,
        } = place(&truth, &cfg).unwrap();
        let at: Vec<f64> = placed.iter().map(|p| p.at_m).collect();
        assert_eq!(at, [300.0, 400.0, 500.0, 600.0, 700.0]);
        // the others are said, before the span and after it
        assert_eq!(outside_m, [100.0, 200.0, 800.0, 900.0]);
        assert_eq!(placed[0].site.id, 7);
        assert_eq!(placed[4].site.id, 11);
        assert!(
            placed
                .iter()
                .all(|p| p.t_frame_us >= window.0 && p.t_frame_us <= window.1)
        );
        assert!(frames.iter().all(|(t, _)| *t >= window.0 && *t <= window.1));
        // the same units inside the span as without one
        let all = place(
            &truth,
            &VirtualBeacons {
                window_us: None,
                ..cfg
            },
        )
        .unwrap()
        .placed;
        assert_eq!(all.len(), 9);
        assert_eq!(all[2].at_m, 300.0);
        assert_eq!(all[2].lateral_error_m, placed[0].lateral_error_m);
    }

    #[test]
    fn a_drive_shorter_than_the_first_unit_gets_none() {
        let truth = straight();
        let cfg = VirtualBeacons {
            first_m: 5000.0,
            ..Default::default()
        };
        let Placement { placed, frames, .. } = place(&truth, &cfg).unwrap();
        assert!(placed.is_empty() && frames.is_empty());
        assert!(
            place(
                &truth,
                &VirtualBeacons {
                    every_m: 29.0,
                    ..cfg
                }
            )
            .is_err()
        );
    }
}
