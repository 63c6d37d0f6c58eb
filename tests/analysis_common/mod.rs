//! Synthetic drives with known errors, shared by the analysis tests.
#![allow(dead_code)]

use beacon_dr::analysis::evaluate::OutputLog;
use beacon_dr::frames::{DrDiag, DrLocal, DrPosition, DrStatus, Message};
use beacon_dr::geo::LocalFrame;
use beacon_dr::sim::truth::{BeaconSite, TruthRow};

pub const T0: i64 = 1_700_000_000_000_000;
pub const LAT0: f64 = 35.0;
pub const LON0: f64 = 139.0;
pub const SPEED: f64 = 10.0;

pub fn frame() -> LocalFrame {
    LocalFrame::new(LAT0, LON0)
}

/// A car driving due east at 10 m/s from the origin for `seconds`, truth every 50 ms.
pub fn straight_truth(seconds: f64) -> Vec<TruthRow> {
    let f = frame();
    let n = (seconds / 0.05).round() as i64;
    (0..=n)
        .map(|k| {
            let t = k as f64 * 0.05;
            let e = SPEED * t;
            let (lat, lon) = f.to_wgs84(e, 0.0);
            TruthRow {
                t_us: T0 + k * 50_000,
                east_m: e,
                north_m: 0.0,
                heading_deg: 90.0,
                speed_mps: SPEED,
                latitude_deg: lat,
                longitude_deg: lon,
                distance_m: e,
            }
        })
        .collect()
}

/// What one output of the synthetic gateway says.
#[derive(Clone, Copy)]
pub struct Out {
    pub t_us: i64,
    pub east_m: f64,
    pub north_m: f64,
    pub heading_deg: f64,
    pub radius_m: f64,
    pub mode: u8,
    pub distance_since_fix_m: f64,
}

fn status(o: &Out) -> DrStatus {
    DrStatus {
        heading_deg: o.heading_deg,
        speed_mps: SPEED,
        error_radius_m: o.radius_m,
        mode: o.mode,
        stopped: false,
        zero_point_valid: true,
        sensitivity_valid: false,
        corrected: false,
    }
}

/// The messages a gateway sends for `outs`: DR_POSITION + DR_STATUS + DR_LOCAL at every
/// output, DR_DIAG at the ones flagged `diag` (every second and in fix bursts).
pub fn messages(outs: &[(Out, bool)]) -> Vec<(i64, Message)> {
    let f = frame();
    let mut v = Vec::new();
    for (o, diag) in outs {
        let (lat, lon) = f.to_wgs84(o.east_m, o.north_m);
        v.push((
            o.t_us,
            Message::DrPosition(DrPosition {
                latitude_deg: lat,
                longitude_deg: lon,
            }),
        ));
        v.push((o.t_us, Message::DrStatus(status(o))));
        v.push((
            o.t_us,
            Message::DrLocal(DrLocal {
                east_m: o.east_m,
                north_m: o.north_m,
            }),
        ));
        if *diag {
            v.push((
                o.t_us,
                Message::DrDiag(DrDiag {
                    distance_since_fix_m: o.distance_since_fix_m,
                    ..Default::default()
                }),
            ));
        }
    }
    v
}

pub fn log_of(msgs: &[(i64, Message)]) -> OutputLog {
    OutputLog::from_messages(msgs.iter().map(|(t, m)| (*t, m)))
}

/// Outputs every 100 ms over `[t_start, t_end]` s (relative to T0) placed at `pos(t)`, with
/// DR_DIAG every whole second carrying `since(t)`.
pub fn periodic(
    t_start: f64,
    t_end: f64,
    pos: impl Fn(f64) -> (f64, f64),
    since: impl Fn(f64) -> f64,
    radius: impl Fn(f64) -> f64,
) -> Vec<(Out, bool)> {
    let k0 = (t_start * 10.0).round() as i64;
    let k1 = (t_end * 10.0).round() as i64;
    (k0..=k1)
        .map(|k| {
            let t = k as f64 / 10.0;
            let (e, n) = pos(t);
            (
                Out {
                    t_us: T0 + k * 100_000,
                    east_m: e,
                    north_m: n,
                    heading_deg: 90.0,
                    radius_m: radius(t),
                    mode: 2,
                    distance_since_fix_m: since(t),
                },
                k % 10 == 0,
            )
        })
        .collect()
}

pub fn beacons() -> Vec<BeaconSite> {
    let f = frame();
    [(1u16, 100.5), (2, 400.5), (3, 700.5)]
        .iter()
        .map(|&(id, e)| {
            let (lat, lon) = f.to_wgs84(e, 0.0);
            BeaconSite {
                id,
                latitude_deg: lat,
                longitude_deg: lon,
                east_m: e,
                north_m: 0.0,
                spoofed: false,
            }
        })
        .collect()
}

/// A drive with fixes at 10.05 s, 40.05 s and 70.05 s (east 100.5, 400.5, 700.5 m); between
/// fixes the estimate drifts north by 1 % of the distance since the fix, so the error just
/// before the fixes at 40.05 and 70.05 s (last output at 40.0 / 70.0 s, 299.5 m after the
/// previous fix) is 2.995 m over 300 m driven between bursts. ErrorRadius is 2 % of the
/// distance since the fix plus 0.5 m: always covering.
pub fn three_fix_drive() -> (Vec<TruthRow>, Vec<(i64, Message)>) {
    let truth = straight_truth(100.0);
    let fixes = [10.05, 40.05, 70.05];
    let last_fix = |t: f64| fixes.iter().copied().rfind(|&f| f <= t + 1e-9);
    let since = move |t: f64| last_fix(t).map_or(0.0, |f| SPEED * (t - f));
    let pos = move |t: f64| (SPEED * t, 0.01 * since(t));
    let mut outs: Vec<(Out, bool)> = periodic(10.1, 99.0, pos, since, |t| 0.5 + 0.02 * since(t));
    for &fx in &fixes {
        let burst = Out {
            t_us: T0 + (fx * 1e6).round() as i64,
            east_m: SPEED * fx,
            north_m: 0.0,
            heading_deg: 90.0,
            radius_m: 0.5,
            mode: 2,
            distance_since_fix_m: 0.0,
        };
        outs.push((burst, true));
    }
    outs.sort_by_key(|(o, _)| o.t_us);
    (truth, messages(&outs))
}
