//! Scenario simulator: a car driving a scripted route, and the frames its sensors put on
//! the bus. OWNER: sim helper.
//!
//! - [`route`]: the lane centre line (straights, arcs, stops, reversing), the speed profile
//!   and the beacons along it.
//! - [`sensors`]: speed pulses, the gyro and its temperature, the beacon receiver, bus
//!   timing, lane wander; every parameter with its default.
//! - [`faults`]: dropped, corrupted, malformed, foreign and spoofed frames, on request.
//! - [`scenarios`]: the paper's three experiments and a long mixed drive.
//! - [`truth`]: `truth.csv` / `beacons.csv` writers and readers.
//! - [`cli`]: `beacon-dr simulate`.
//!
//! [`simulate`] integrates the truth at 1 kHz: the route gives the centre line at route
//! coordinate `s(t)`; the car is offset from it by the lane wander `d(g)` (to its left, `g`
//! the ground under the car: `s` less twice what it backed up before, so backing up
//! retraces the wander), so its position is `C(s) + d(g) M(s)` and its heading the
//! direction of that curve's tangent (the nose, i.e. plus 180 deg while reversing). The
//! gyro sees the change of that heading over each 10 ms sample interval (an anti-alias
//! filter), the pulse counter the path length the car rolled. Everything random is drawn
//! from independent ChaCha8 streams of one seed, so a seed gives a bit-identical log on
//! every platform, and turning a fault on does not change the sensor noise.

pub mod beacons_cli;
pub mod cli;
pub mod day;
pub mod faults;
pub mod route;
pub mod scenarios;
pub mod sensors;
pub mod truth;
pub mod virtual_beacons;

use crate::candump::LogFrame;
use crate::frames::{
    BeaconInfo, BeaconInfoPage, BeaconPassage, Encoder, GyroYaw, ID_BEACON_PASSAGE, Message,
    VehicleSpeedPulse,
};
use crate::geo::LocalFrame;
use faults::{FaultReport, Tagged};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use route::Trajectory;
pub use scenarios::Scenario;
use sensors::{GyroModel, LaneWander, SpeedPulseModel, WanderTable};
use serde::Serialize;
pub use truth::{BeaconSite, TruthRow};

/// Truth is integrated at this rate.
const TICK_US: i64 = 1_000;
/// Truth rows in [`SimRun::truth`] (and `truth.csv`) every this many ticks (20 Hz).
const TRUTH_EVERY: i64 = 50;

/// One beacon passage as it really happened.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PassageTruth {
    pub beacon_id: u16,
    pub spoofed: bool,
    /// The IR cut-off instant (log clock, us).
    pub t_cutoff_us: i64,
    /// The BEACON_PASSAGE frame's log time (us).
    pub t_frame_us: i64,
    /// DetectionDelay carried by the frame (s).
    pub detection_delay_s: f64,
    /// Route coordinate of the roadside unit (m).
    pub beacon_s_m: f64,
    /// Along-track error of the fix: car position minus beacon point along the lane (m).
    pub longitudinal_error_m: f64,
    /// Lateral error of the fix: the car's offset from the lane centre, to its left (m).
    pub lateral_error_m: f64,
    /// The car's true position at the cut-off.
    pub east_m: f64,
    pub north_m: f64,
}

/// A scripted stop (the car stands still).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StopTruth {
    pub t_start_us: i64,
    pub t_end_us: i64,
    pub east_m: f64,
    pub north_m: f64,
}

/// The gyro's true state, once a second.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GyroTruthRow {
    pub t_us: i64,
    /// True zero point without white noise (mV): what an ideal stop would measure.
    pub zero_point_mv: f64,
    pub temperature_c: f64,
}

/// Everything a simulated drive produced.
#[derive(Debug, Clone)]
pub struct SimRun {
    pub scenario: String,
    pub seed: u64,
    /// Log clock at simulation time 0 (us since the Unix epoch): [`start_instant_us`].
    pub t0_us: i64,
    /// Sensor frames in strictly increasing log time (candump -l content, iface can0).
    pub frames: Vec<LogFrame>,
    /// True track at 20 Hz on the log clock.
    pub truth: Vec<TruthRow>,
    /// Roadside units, real ones first, then the spoofer (if any).
    pub beacons: Vec<BeaconSite>,
    /// Every passage, in time order, with its true errors.
    pub passages: Vec<PassageTruth>,
    pub stops: Vec<StopTruth>,
    pub gyro_truth: Vec<GyroTruthRow>,
    /// True gyro sensitivity (mV per deg/s) and true distance per pulse (m).
    pub true_sensitivity_mv_per_dps: f64,
    pub true_distance_per_pulse_m: f64,
    /// Counter value of the pulse generator at power-up.
    pub initial_pulse_count: u16,
    /// Local plane origin (latitude, longitude) in degrees; east/north are relative to it.
    pub origin: (f64, f64),
    /// Centre-line length of the route (m) and the drive's duration (s).
    pub route_length_m: f64,
    pub duration_s: f64,
    /// Path length the car actually rolled (m; includes lane wander and reversing).
    pub distance_m: f64,
    pub faults: FaultReport,
}

/// Independent random streams of one seed.
fn stream(seed: u64, k: u64) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(k);
    r
}

/// A frame before encoding.
struct Pending {
    t_us: i64,
    msg: Message,
    eligible: bool,
    lat_page: bool,
}

/// A beacon passage in progress: from the communication area to the passage frame.
struct ActivePass {
    id: u16,
    spoofed: bool,
    lat: f64,
    lon: f64,
    beacon_s: f64,
    target_s: f64,
    draw: sensors::PassageDraw,
    next_page_us: i64,
    page: u8,
}

/// The span of [`start_instant_us`]'s offsets: ten years, in whole milliseconds.
pub const START_SPAN_MS: u64 = 10 * 365 * 86_400_000;

/// When a simulated drive starts on the log clock: the bus's `t0_us` plus an offset below
/// ten years (whole milliseconds) drawn from the scenario's name and the seed (FNV-1a,
/// the same on every platform). Each drive has its own instant, so the truth of one drive
/// cannot silently score another drive's outputs: their time spans do not overlap
/// (`evaluate` refuses a truth that covers less than half of the outputs).
pub fn start_instant_us(bus_t0_us: i64, scenario: &str, seed: u64) -> i64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in scenario.bytes().chain(seed.to_le_bytes()) {
        h = (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3);
    }
    bus_t0_us + ((h % START_SPAN_MS) * 1000) as i64
}

/// Simulates `sc` with `seed`. Deterministic: the same scenario and seed give the same run.
pub fn simulate(sc: &Scenario, seed: u64) -> SimRun {
    let cfg = &sc.sensors;
    let t0_us = start_instant_us(cfg.bus.t0_us, sc.name, seed);
    let route = &sc.route;
    let plane = LocalFrame::new(sc.origin.0, sc.origin.1);
    let traj = Trajectory::new(route);
    let mut rng_wander = stream(seed, 1);
    let mut rng_gyro = stream(seed, 2);
    let mut rng_temp = stream(seed, 3);
    let mut rng_speed = stream(seed, 4);
    let mut rng_beacon = stream(seed, 5);
    let mut rng_bus = stream(seed, 6);
    let mut rng_fault = stream(seed, 7);
    let mut rng_noise = stream(seed, 8);

    let wander = WanderTable::new(
        &LaneWander::new(&cfg.wander, &mut rng_wander),
        route.length_m(),
    );
    let mut gyro = GyroModel::new(&cfg.gyro, cfg.temperature.ambient_c, &mut rng_gyro);
    let pulses = SpeedPulseModel::new(&cfg.speed, &mut rng_speed);
    let gyro_period = i64::from(cfg.gyro.period_ms.max(1));
    let speed_period = i64::from(cfg.speed.period_ms.max(1));
    let page_period_us = i64::from(cfg.beacon.info_period_ms.max(1)) * 1000;
    let gyro_phase = rng_bus.random_range(0..gyro_period);
    let speed_phase = rng_bus.random_range(0..speed_period);

    // Beacon sites (real), and the passes to come in route order.
    let points = route.beacon_points().unwrap_or_default();
    let mut beacons: Vec<BeaconSite> = points
        .iter()
        .map(|b| {
            let (lat, lon) = plane.to_wgs84(b.east_m, b.north_m);
            BeaconSite {
                id: b.id,
                latitude_deg: lat,
                longitude_deg: lon,
                east_m: b.east_m,
                north_m: b.north_m,
                spoofed: false,
            }
        })
        .collect();
    let mut upcoming: Vec<ActivePass> = route
        .passes
        .iter()
        .filter_map(|p| {
            // a pass without a site (a route edited after `build`) has nothing to announce
            let site = beacons.iter().find(|b| b.id == p.id).copied()?;
            let draw = cfg.beacon.draw(&mut rng_beacon);
            Some(ActivePass {
                id: p.id,
                spoofed: false,
                lat: site.latitude_deg,
                lon: site.longitude_deg,
                beacon_s: p.s_m,
                target_s: p.s_m + draw.longitudinal_m,
                draw,
                next_page_us: -1,
                page: 0,
            })
        })
        .collect();
    upcoming.reverse(); // pop() takes the next one
    let mut spoof = sc.faults.spoofed_beacon.clone();

    let duration_s = traj.duration_s();
    let n_ticks = (duration_s * 1e6 / TICK_US as f64).ceil() as i64 + 1;
    let mut pending: Vec<Pending> =
        Vec::with_capacity((n_ticks / gyro_period + n_ticks / speed_period) as usize + 1024);
    let mut truth = Vec::with_capacity((n_ticks / TRUTH_EVERY + 1) as usize);
    let mut gyro_truth = Vec::new();
    let mut passages = Vec::new();
    let mut active: Vec<ActivePass> = Vec::new();
    let mut spoof_frames = 0usize;

    let mut tcur = traj.cursor();
    let mut ccur = route.cursor();
    let (mut prev_e, mut prev_n, mut prev_s) = (f64::NAN, f64::NAN, 0.0);
    let mut psi_unwrapped = 0.0;
    let mut psi_last_raw = f64::NAN;
    let mut psi_at_gyro = f64::NAN;
    let mut odometer = 0.0;
    let (mut last_dx, mut last_dy) = (1.0, 0.0);
    for k in 0..n_ticks {
        let t_us = k * TICK_US;
        let t_s = t_us as f64 * 1e-6;
        let st = tcur.at(t_s);
        // Standing still: the pose is the previous tick's (no geometry to evaluate).
        let moved = k == 0 || st.s_m != prev_s;
        let (e, n, dx, dy) = if moved {
            let c = ccur.at(st.s_m);
            // the wander is the road's: read where the car is on it, and while backing up
            // the car retraces it (its offset changes with the ground it rolls back over)
            let (d, dd) = wander.at(c.ground_s_m);
            let rho = if c.reverse { -1.0 } else { 1.0 };
            let dd = rho * dd;
            let (ts, tc) = c.tangent_psi_rad.sin_cos();
            let (mx, my) = (-ts * rho, tc * rho); // the car's left
            let e = c.east_m + d * mx;
            let n = c.north_m + d * my;
            let stretch = 1.0 - rho * c.curvature * d;
            let (dx, dy) = (tc * stretch + dd * mx, ts * stretch + dd * my);
            let psi_raw = dy.atan2(dx) + if c.reverse { std::f64::consts::PI } else { 0.0 };
            if psi_last_raw.is_nan() {
                psi_unwrapped = psi_raw;
            } else {
                psi_unwrapped += route::wrap_pi(psi_raw - psi_last_raw);
            }
            psi_last_raw = psi_raw;
            if !prev_e.is_nan() {
                odometer += (e - prev_e).hypot(n - prev_n);
            }
            (e, n, dx, dy)
        } else {
            (prev_e, prev_n, last_dx, last_dy)
        };
        last_dx = dx;
        last_dy = dy;

        // truth rows
        if k % TRUTH_EVERY == 0 {
            let (lat, lon) = plane.to_wgs84(e, n);
            truth.push(TruthRow {
                t_us: t0_us + t_us,
                east_m: e,
                north_m: n,
                heading_deg: route::heading_deg_from_psi(psi_unwrapped),
                speed_mps: st.v_mps * dx.hypot(dy),
                latitude_deg: lat,
                longitude_deg: lon,
                distance_m: odometer,
            });
        }
        if k % 1000 == 0 {
            let temp_true = cfg.temperature.true_c(t_s);
            gyro_truth.push(GyroTruthRow {
                t_us: t0_us + t_us,
                zero_point_mv: gyro.zero_point_mv(t_s, temp_true),
                temperature_c: temp_true,
            });
        }

        // gyro: the mean yaw rate over the last sample interval
        if (k - gyro_phase) % gyro_period == 0 && k >= gyro_phase {
            if !psi_at_gyro.is_nan() {
                let temp_true = cfg.temperature.true_c(t_s);
                let yaw_dps =
                    (psi_unwrapped - psi_at_gyro).to_degrees() / (gyro_period as f64 * 1e-3);
                let v = gyro.sample(t_s, temp_true, yaw_dps, &mut rng_gyro);
                let tn: f64 = StandardNormal.sample(&mut rng_temp);
                let temperature_c = temp_true + cfg.temperature.noise_c * tn;
                pending.push(Pending {
                    t_us,
                    msg: Message::GyroYaw(GyroYaw {
                        rate_voltage_mv: v,
                        temperature_c,
                    }),
                    eligible: true,
                    lat_page: false,
                });
            }
            psi_at_gyro = psi_unwrapped;
        }

        // speed pulses
        if (k - speed_phase) % speed_period == 0 && k >= speed_phase {
            pending.push(Pending {
                t_us,
                msg: Message::VehicleSpeedPulse(VehicleSpeedPulse {
                    pulse_count: pulses.count(odometer),
                    reverse: st.reverse,
                }),
                eligible: true,
                lat_page: false,
            });
        }

        // beacon receiver: entering communication areas
        while upcoming
            .last()
            .is_some_and(|p| st.s_m >= p.beacon_s - cfg.beacon.area_before_m)
        {
            let mut p = upcoming.pop().expect("checked");
            p.next_page_us = t_us;
            active.push(p);
        }
        // the spoofer: pages for 2 s before its passage
        if let Some(sp) = &spoof
            && st.s_m >= sp.at_s_m
        {
            let (se, sn) = (e + sp.offset_east_m, n + sp.offset_north_m);
            let (lat, lon) = plane.to_wgs84(se, sn);
            beacons.push(BeaconSite {
                id: sp.id,
                latitude_deg: lat,
                longitude_deg: lon,
                east_m: se,
                north_m: sn,
                spoofed: true,
            });
            let draw = cfg.beacon.draw(&mut rng_beacon);
            let t_frame = t_us + (draw.delay_s * 1e6).round() as i64;
            let mut tp = (t_us - 2_000_000).max(0);
            let mut page = 0u8;
            while tp < t_frame {
                pending.push(page_msg(tp, sp.id, page, lat, lon, false));
                spoof_frames += 1;
                page ^= 1;
                tp += page_period_us;
            }
            pending.push(passage_msg(t_frame, sp.id, draw.delay_s, false));
            spoof_frames += 1;
            passages.push(PassageTruth {
                beacon_id: sp.id,
                spoofed: true,
                t_cutoff_us: t0_us + t_us,
                t_frame_us: t0_us + t_frame,
                detection_delay_s: draw.delay_s,
                beacon_s_m: sp.at_s_m,
                longitudinal_error_m: 0.0,
                lateral_error_m: 0.0,
                east_m: e,
                north_m: n,
            });
            spoof = None;
        }
        // pages while in the area, and the passage at the cut-off
        let mut i = 0;
        while i < active.len() {
            let p = &mut active[i];
            let cut = st.s_m >= p.target_s;
            let t_frame = if cut {
                // the cut-off instant between the previous tick and this one
                let f = if st.s_m > prev_s {
                    ((p.target_s - prev_s) / (st.s_m - prev_s)).clamp(0.0, 1.0)
                } else {
                    1.0
                };
                let t_cut = t_us as f64 - (1.0 - f) * TICK_US as f64;
                let t_cut_us = t_cut.round() as i64;
                let t_frame = t_cut_us + (p.draw.delay_s * 1e6).round() as i64;
                passages.push(PassageTruth {
                    beacon_id: p.id,
                    spoofed: p.spoofed,
                    t_cutoff_us: t0_us + t_cut_us,
                    t_frame_us: t0_us + t_frame,
                    detection_delay_s: p.draw.delay_s,
                    beacon_s_m: p.beacon_s,
                    longitudinal_error_m: p.target_s - p.beacon_s,
                    lateral_error_m: wander.at(route.centre_at(p.target_s).ground_s_m).0,
                    east_m: prev_e + f * (e - prev_e),
                    north_m: prev_n + f * (n - prev_n),
                });
                Some(t_frame)
            } else {
                None
            };
            let page_until = t_frame.unwrap_or(t_us + 1);
            while p.next_page_us < page_until {
                pending.push(page_msg(p.next_page_us, p.id, p.page, p.lat, p.lon, true));
                p.page ^= 1;
                p.next_page_us += page_period_us;
            }
            if let Some(tf) = t_frame {
                pending.push(passage_msg(tf, p.id, p.draw.delay_s, true));
                active.swap_remove(i);
            } else {
                i += 1;
            }
        }
        prev_e = e;
        prev_n = n;
        prev_s = st.s_m;
    }
    passages.sort_by_key(|p| p.t_cutoff_us);

    // Bus timing, then counters and CRC in log order, then faults.
    let jitter_max = i64::from(cfg.bus.jitter_max_us) + i64::from(sc.faults.extra_jitter_us);
    for p in &mut pending {
        p.t_us += rng_bus.random_range(0..=jitter_max);
    }
    pending.sort_by_key(|p| p.t_us);
    let mut enc = Encoder::new();
    let mut tagged: Vec<Tagged> = pending
        .iter()
        .map(|p| {
            let frame = enc.encode(&p.msg);
            let eligible =
                p.eligible && (frame.id != ID_BEACON_PASSAGE || sc.faults.include_passages);
            Tagged {
                t_us: p.t_us,
                frame,
                eligible,
                lat_page: p.lat_page,
            }
        })
        .collect();
    drop(pending);
    let mut report = FaultReport {
        spoofed_frames: spoof_frames,
        ..Default::default()
    };
    faults::apply(&mut tagged, &sc.faults, &mut rng_fault, &mut report);
    let noise = faults::unknown_frames(
        sc.faults.unknown_id_rate_hz,
        (duration_s * 1e6) as i64,
        &mut rng_noise,
    );
    report.unknown_ids = noise.len();
    let mut frames: Vec<LogFrame> = Vec::with_capacity(tagged.len() + noise.len());
    // merge the two time-sorted lists, then make the clock strictly increasing
    let (mut a, mut b) = (tagged.into_iter().peekable(), noise.into_iter().peekable());
    loop {
        let take_a = match (a.peek(), b.peek()) {
            (Some(x), Some(y)) => x.t_us <= y.0,
            (Some(_), None) => true,
            (None, Some(_)) => false,
            (None, None) => break,
        };
        let (t, frame) = if take_a {
            let x = a.next().expect("peeked");
            (x.t_us, x.frame)
        } else {
            b.next().expect("peeked")
        };
        let mut t_us = t0_us + t;
        if let Some(last) = frames.last()
            && t_us <= last.t_us
        {
            t_us = last.t_us + 1;
        }
        frames.push(LogFrame::new(t_us, frame));
    }

    let stops = traj
        .stops()
        .into_iter()
        .map(|(a, b, s)| {
            let c = route.centre_at(s);
            let (d, _) = wander.at(c.ground_s_m);
            let rho = if c.reverse { -1.0 } else { 1.0 };
            let (ts, tc) = c.tangent_psi_rad.sin_cos();
            StopTruth {
                t_start_us: t0_us + (a * 1e6).round() as i64,
                t_end_us: t0_us + (b * 1e6).round() as i64,
                east_m: c.east_m - d * ts * rho,
                north_m: c.north_m + d * tc * rho,
            }
        })
        .collect();

    SimRun {
        scenario: sc.name.to_string(),
        seed,
        t0_us,
        frames,
        truth,
        beacons,
        passages,
        stops,
        gyro_truth,
        true_sensitivity_mv_per_dps: cfg.gyro.sensitivity_mv_per_dps,
        true_distance_per_pulse_m: cfg.speed.true_distance_per_pulse_m(),
        initial_pulse_count: pulses.initial(),
        origin: sc.origin,
        route_length_m: route.length_m(),
        duration_s,
        distance_m: odometer,
        faults: report,
    }
}

fn page_msg(t_us: i64, id: u16, page: u8, lat: f64, lon: f64, real: bool) -> Pending {
    let page = if page == 0 {
        BeaconInfoPage::LatitudeDeg(lat)
    } else {
        BeaconInfoPage::LongitudeDeg(lon)
    };
    Pending {
        t_us,
        msg: Message::BeaconInfo(BeaconInfo {
            beacon_id: id,
            page,
        }),
        eligible: real,
        lat_page: real && matches!(page, BeaconInfoPage::LatitudeDeg(_)),
    }
}

fn passage_msg(t_us: i64, id: u16, delay_s: f64, real: bool) -> Pending {
    Pending {
        t_us,
        msg: Message::BeaconPassage(BeaconPassage {
            beacon_id: id,
            detection_delay_s: delay_s,
        }),
        eligible: real,
        lat_page: false,
    }
}
