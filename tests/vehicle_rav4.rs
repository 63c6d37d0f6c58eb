//! The vehicle mapping on a real car: comma2k19's 2018 Toyota RAV4, 60 s of its four CAN
//! buses (`../shared/realdata/comma2k19-rav4/`, MIT; see its README). The project commits
//! none of the pack's files: where the pack is absent these tests print a line saying so
//! and pass without checking anything.
//!
//! 1. Every signal of every DBC message on the powertrain bus (the preset's mapped ones
//!    among them) decodes exactly as cantools decodes it, frame by frame.
//! 2. The preset compiles against the pack's DBC and maps the ids it should.
//! 3. With virtual beacons every 200 m (`beacons add`), the drive replays and evaluates end
//!    to end; the errors before each fix, the coverage and the NEES are printed and
//!    asserted (the engine is not tuned here) and the routing is checked: the Toyota's own
//!    0x130 on can3 is never read as BEACON_INFO.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use beacon_dr::analysis::evaluate::{OutputLog, evaluate};
use beacon_dr::analysis::truth::read_truth_file;
use beacon_dr::bus::Routing;
use beacon_dr::candump::{self, Reader};
use beacon_dr::config::Config;
use beacon_dr::gateway::replay::replay_with;
use beacon_dr::node::Node;
use beacon_dr::sim::virtual_beacons::{self, VirtualBeacons};
use beacon_dr::vehicle::config::{SpeedUnit, WheelYawRateConfig};
use beacon_dr::vehicle::field::Words;
use beacon_dr::vehicle::{DbcFile, MessageRef, VehicleMapping};

const PACK: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../shared/realdata/comma2k19-rav4"
);
const PRESET: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/config/vehicles/toyota-rav4-2018.toml"
);
const SCRIPT: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/python/vehicle_crosscheck.py"
);
const DBC_NAME: &str = "toyota_new_mc_pt_generated.dbc";

/// The pack's directory, or `None` (and a line on stderr) when it is absent.
fn pack(test: &str) -> Option<PathBuf> {
    let p = Path::new(PACK);
    if p.join("rav4-seg40.log").is_file() && p.join(DBC_NAME).is_file() {
        Some(p.to_path_buf())
    } else {
        eprintln!(
            "SKIPPED {test}: the comma2k19 RAV4 pack is not at {PACK} (../shared/realdata/ from the repository root)"
        );
        None
    }
}

fn python() -> String {
    std::env::var("PYTHON").unwrap_or_else(|_| "python3".to_string())
}

/// The preset with its DBC path pointing into the pack.
fn preset(pack: &Path) -> Config {
    let mut cfg = Config::load(Some(Path::new(PRESET))).expect("the preset parses");
    cfg.vehicle_bus.as_mut().expect("a vehicle bus").dbc = pack.join(DBC_NAME);
    cfg
}

#[test]
fn every_signal_on_the_powertrain_bus_decodes_as_cantools_decodes_it() {
    let Some(pack) = pack("every_signal_on_the_powertrain_bus_decodes_as_cantools_decodes_it")
    else {
        return;
    };
    let ok = Command::new(python())
        .args(["-c", "import cantools"])
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        ok,
        "python3 with cantools is required when the RAV4 pack is present: run tools/test.sh \
         (tools/install-test-deps.sh installs it) or set PYTHON"
    );
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("cantools.json");
    let log = pack.join("rav4-seg40.log");
    let dbc_path = pack.join(DBC_NAME);
    let st = Command::new(python())
        .arg(SCRIPT)
        .args([
            "log".as_ref(),
            dbc_path.as_os_str(),
            log.as_os_str(),
            "can0".as_ref(),
        ])
        .arg(&out)
        .status()
        .expect("python3 runs");
    assert!(st.success(), "cantools decode failed");
    let theirs: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let theirs = theirs["frames"].as_array().unwrap();

    // ours: every signal of every message, compiled once
    let dbc = DbcFile::load(&dbc_path).unwrap();
    let mut plans = BTreeMap::new();
    for (id, name) in dbc.messages() {
        let r = MessageRef::Name(name.to_string());
        let sigs: Vec<_> = dbc
            .signal_names(&r)
            .unwrap()
            .iter()
            .map(|s| dbc.signal(&r, s).unwrap_or_else(|e| panic!("{e}")))
            .collect();
        plans.insert(id, sigs);
    }
    let mut reader = Reader::new(std::io::BufReader::new(std::fs::File::open(&log).unwrap()));
    let mut ours = Vec::new();
    while let Some(f) = reader.next() {
        let f = f.unwrap();
        if reader.interface_name(f.iface) != Some("can0") {
            continue;
        }
        if let Some(sigs) = plans.get(&f.frame.id) {
            let w = Words::new(&f.frame.data);
            let values: BTreeMap<String, f64> = sigs
                .iter()
                .filter_map(|s| s.decode(w).map(|v| (s.name.clone(), v)))
                .collect();
            ours.push((reader.line_number(), f.frame.id, values));
        }
    }
    assert_eq!(ours.len(), theirs.len(), "frames of DBC messages on can0");
    let mut values = 0usize;
    let mut per_signal: BTreeMap<(u32, String), usize> = BTreeMap::new();
    for ((line, id, mine), t) in ours.iter().zip(theirs) {
        assert_eq!(*line, t[0].as_u64().unwrap(), "line");
        assert_eq!(u64::from(*id), t[1].as_u64().unwrap(), "id at line {line}");
        let t = t[2].as_object().unwrap();
        assert_eq!(
            mine.keys().collect::<Vec<_>>(),
            t.keys().collect::<Vec<_>>(),
            "signals at line {line}"
        );
        for (name, v) in mine {
            let tv: f64 = t[name].as_str().unwrap().parse().unwrap();
            assert!(
                v.to_bits() == tv.to_bits() || (*v == 0.0 && tv == 0.0),
                "line {line} {id:#X} {name}: ours {v:?}, cantools {tv:?}"
            );
            values += 1;
            *per_signal.entry((*id, name.clone())).or_default() += 1;
        }
    }
    let cfg = preset(&pack);
    let v = cfg.vehicle_bus.unwrap();
    let (rev, steer, speed) = (v.reverse.unwrap(), v.steering.unwrap(), v.speed.unwrap());
    let yaw = v.yaw_rate.as_ref().unwrap();
    let mapped = [
        (&yaw.message, &yaw.signal),
        (v.distance.message(), &v.distance.signals()[0]),
        (&rev.message, &rev.signal),
        (&steer.message, &steer.signal),
        (&speed.message, &speed.signals[0]),
    ];
    let mut mapped_counts = Vec::new();
    for (m, sig) in mapped {
        let s = dbc.signal(m, sig).unwrap();
        let n = per_signal.get(&(s.id, sig.clone())).copied().unwrap_or(0);
        assert!(n > 0, "{m}.{sig} compared");
        mapped_counts.push(format!("{m}.{sig} {n}"));
    }
    let seen: std::collections::BTreeSet<u32> = ours.iter().map(|(_, id, _)| *id).collect();
    eprintln!(
        "RAV4 can0: {} frames of {} DBC messages (of the DBC's {}), {values} signal values ({} signals) bit-identical to cantools; mapped: {}",
        ours.len(),
        seen.len(),
        plans.len(),
        per_signal.len(),
        mapped_counts.join(", ")
    );
}

#[test]
fn the_preset_compiles_against_the_pack_dbc() {
    let Some(pack) = pack("the_preset_compiles_against_the_pack_dbc") else {
        return;
    };
    let cfg = preset(&pack);
    let m = VehicleMapping::load(cfg.vehicle_bus.as_ref().unwrap(), None).unwrap();
    let mut ids = m.ids();
    ids.sort_unstable();
    // KINEMATICS, SPEED, GEAR_PACKET
    assert_eq!(ids, vec![0x024, 0x0B4, 0x3BC]);
    let r = Routing::new(&cfg);
    assert_eq!(r.vehicle_interface(), Some("can0"));
    assert_eq!(r.beacon_interface(), Some("can1"));
    assert_eq!(r.output_interface(), Some("can1"));
}

#[test]
fn the_drive_with_virtual_beacons_every_200_m_replays_and_evaluates() {
    let Some(pack) = pack("the_drive_with_virtual_beacons_every_200_m_replays_and_evaluates")
    else {
        return;
    };
    let BeaconDrive {
        placed,
        frames_added,
        summary: s,
        out_frames,
        evaluation: e,
    } = replay_with_beacons(&pack, 200.0, 1);
    assert_eq!(placed, 5, "200, 400, ..., 1000 m of a 1011 m drive");
    let st = &s.stats;
    // routing: can0 through the mapping, can1 the beacon bus (its radar frames are unknown
    // contract ids), can2/can3 not read: the Toyota's 0x130 on can3 never became BEACON_INFO
    let frames_of = |name: &str| {
        s.interfaces
            .iter()
            .find(|i| i.name == name)
            .map_or(0, |i| i.frames)
    };
    assert_eq!(st.other_interface, frames_of("can2") + frames_of("can3"));
    let pages = (frames_added - placed) as u64;
    assert_eq!(st.accepted_by_input[2], pages, "BEACON_INFO: only ours");
    assert_eq!(st.accepted_by_input[3], 5);
    assert_eq!(st.accepted_by_input[0] + st.accepted_by_input[1], 0);
    assert_eq!(st.vehicle.yaw_rate, 4974);
    assert_eq!(
        st.vehicle.odometer + 1,
        2487,
        "every SPEED frame but the first"
    );
    assert_eq!(st.vehicle.counters.jumps + st.vehicle.counters.stale, 0);
    assert_eq!((st.dlc_errors, st.range_errors, st.crc_errors), (0, 0, 0));
    // every passage reached the engine with its pages; whether it accepts each fix is the
    // engine's (its gate), printed below
    assert_eq!(st.unusable_passages, 0);
    // (a re-anchor counts a rejected fix and then a fix)
    assert!(s.engine.fixes + s.engine.rejected_fixes >= 5);
    eprintln!(
        "RAV4 engine: {} fixes, {} rejected by the gate, {} re-anchored, {} heading alignments",
        s.engine.fixes, s.engine.rejected_fixes, s.engine.reanchors, s.engine.heading_alignments
    );

    eprint!("{}", e.table());
    let before: Vec<String> = e
        .fixes
        .iter()
        .map(|f| format!("{:.2} m ({:.1} %)", f.error_m, f.percent))
        .collect();
    eprintln!(
        "RAV4 with virtual beacons every 200 m: error before each fix {}; ErrorRadius coverage {:.1} %",
        before.join(", "),
        100.0 * e.coverage
    );
    // DR_CALIBRATION's DistancePerPulse is the car's metres per count with the estimated
    // scale; DR_FILTER carries the yaw bias the filter found (the README's 0.41 deg/s)
    let last = |id: u32| {
        out_frames
            .iter()
            .rev()
            .find(|(_, f)| f.id == id)
            .map(|(_, f)| beacon_dr::frames::decode_frame(f).unwrap())
    };
    let Some(beacon_dr::frames::Message::DrCalibration(cal)) = last(0x303) else {
        panic!("no DR_CALIBRATION")
    };
    assert!(
        (0.045..0.053).contains(&cal.distance_per_pulse_m),
        "{cal:?}"
    );
    if let Some(beacon_dr::frames::Message::DrFilter(f)) = last(0x306) {
        eprintln!(
            "end of drive: DR_CALIBRATION {cal:?}; DR_FILTER yaw bias {:+.3} deg/s, yaw scale error {:+.4}, odometer scale error {:+.4}",
            f.yaw_bias_dps, f.yaw_scale_error, f.odometer_scale_error
        );
    }
    // the filter issue's targets on this real drive: the car never stops, so three fixes
    // make the bias observable; from the fourth fix on each arrives within 2 % of the leg,
    // and the ErrorRadius covers >= 95 % of the outputs
    assert_eq!(e.fixes.len(), 4, "errors before fixes 2-5: {before:?}");
    for f in &e.fixes {
        assert!(f.error_m.is_finite() && f.percent.is_finite());
    }
    for (i, f) in e.fixes.iter().enumerate().skip(2) {
        assert!(
            f.percent <= 2.0,
            "fix {}: {:.2} m, {:.2} % of {:.0} m",
            i + 2,
            f.error_m,
            f.percent,
            f.distance_since_prev_fix_m
        );
    }
    assert!(
        e.coverage >= 0.95,
        "ErrorRadius covers {:.1} %",
        100.0 * e.coverage
    );
    // and the covariance itself is honest: on the first aligned leg the heading is known
    // to degrees only (the bias is not yet seen), and the ellipse is widened across its
    // long axis by that (`observe::heading_spread`); without it 21.8 % of the NEES values
    // were above the band
    let c = &e.consistency;
    eprintln!(
        "NEES: mean {:.2}, {:.1} % of {} outputs in the 95 % band, {:.1} % above",
        c.nees_mean,
        100.0 * c.nees_in_band,
        c.nees_outputs,
        100.0 * c.nees_above
    );
    assert!(c.nees_outputs > 300, "{c:?}");
    assert!(c.nees_in_band >= 0.90 && c.nees_above <= 0.07, "{c:?}");
    assert_eq!(
        s.engine.rejected_fixes, 0,
        "a real beacon rejected by the gate"
    );
}

/// The drive with virtual beacons every `every_m` from beacon seed `seed`, replayed through
/// the preset and evaluated against the truth.
struct BeaconDrive {
    /// Units placed, and the frames added (their passages and pages).
    placed: usize,
    frames_added: usize,
    summary: beacon_dr::gateway::replay::ReplaySummary,
    out_frames: Vec<(i64, beacon_dr::frames::RawFrame)>,
    evaluation: beacon_dr::analysis::evaluate::Evaluation,
}

fn replay_with_beacons(pack: &Path, every_m: f64, seed: u64) -> BeaconDrive {
    replay_with_beacons_as(&preset(pack), pack, every_m, seed)
}

/// ... through `cfg`.
fn replay_with_beacons_as(cfg: &Config, pack: &Path, every_m: f64, seed: u64) -> BeaconDrive {
    let log = std::fs::read(pack.join("rav4-seg40.log")).unwrap();
    replay_log_with_beacons(cfg, pack, &log, every_m, seed)
}

/// ... of the drive's log as `log` has it.
fn replay_log_with_beacons(
    cfg: &Config,
    pack: &Path,
    log: &[u8],
    every_m: f64,
    seed: u64,
) -> BeaconDrive {
    let truth = read_truth_file(&pack.join("truth.csv")).unwrap();
    let virtual_beacons::Placement { placed, frames, .. } = virtual_beacons::place(
        &truth,
        &VirtualBeacons {
            every_m,
            first_m: every_m,
            seed,
            ..VirtualBeacons::default()
        },
    )
    .unwrap();
    let mut merged = Vec::new();
    virtual_beacons::merge(log, &frames, "can1", &mut merged).unwrap();
    let mapping = VehicleMapping::load(cfg.vehicle_bus.as_ref().unwrap(), None).unwrap();
    let mut out = Vec::new();
    let summary = replay_with(
        Node::with_vehicle(cfg, mapping),
        &Routing::new(cfg),
        &merged[..],
        &mut out,
        "can1",
        None::<std::io::Sink>,
        |_| {},
    )
    .unwrap();
    let out_frames: Vec<_> = Reader::new(&out[..])
        .map(|f| {
            let f = f.unwrap();
            (f.t_us, f.frame)
        })
        .collect();
    let evaluation = evaluate(&truth, &OutputLog::from_frames(&out_frames)).unwrap();
    BeaconDrive {
        placed: placed.len(),
        frames_added: frames.len(),
        summary,
        out_frames,
        evaluation,
    }
}

/// The radius is honest for other beacons too, not only the README's: beacons every 150
/// and 200 m from three seeds of their errors. A car's distance signal is tens of
/// milliseconds old when it arrives (the pack's SPEED leads its truth by 0.05 s); without
/// `[vehicle_bus] signal_age_sigma_s` three of these drives cover 87.0-90.9 % (70-87 % when
/// the key was added, at 672c843).
#[test]
fn other_beacon_seeds_and_spacings_are_covered_too() {
    let Some(pack) = pack("other_beacon_seeds_and_spacings_are_covered_too") else {
        return;
    };
    for every_m in [150.0, 200.0] {
        for seed in 1..=3 {
            let e = replay_with_beacons(&pack, every_m, seed).evaluation;
            let c = &e.consistency;
            eprintln!(
                "every {every_m} m, seed {seed}: coverage {:.1} %, NEES in band {:.1} % (mean {:.2})",
                100.0 * e.coverage,
                100.0 * c.nees_in_band,
                c.nees_mean
            );
            assert!(
                e.coverage >= 0.95,
                "every {every_m} m, seed {seed}: {:.3}",
                e.coverage
            );
            assert!(
                c.nees_in_band >= 0.80,
                "every {every_m} m, seed {seed}: {c:?}"
            );
        }
    }
}

/// The pack's log with every KINEMATICS frame's YAW_RATE moved by `steps` of its
/// 0.244 deg/s (held within the field's range): the
/// DBC's `SG_ YAW_RATE : 1|10@0+ (0.244,-125)`, big-endian from bit 1 of byte 0, so
/// byte 0's two low bits and byte 1 hold the raw value.
fn with_yaw_moved(pack: &Path, steps: i32) -> Vec<u8> {
    let log = std::fs::read_to_string(pack.join("rav4-seg40.log")).unwrap();
    let mut out = Vec::with_capacity(log.len());
    let mut rewritten = 0;
    for line in log.lines() {
        match candump::parse_log_line(line).unwrap() {
            Some((mut f, "can0")) if f.frame.id == 0x024 => {
                let b = &mut f.frame.data;
                let raw = (i32::from(b[0] & 0x03) << 8) | i32::from(b[1]);
                let moved = (raw + steps).clamp(0, 1023);
                b[0] = (b[0] & 0xFC) | (moved >> 8) as u8;
                b[1] = (moved & 0xFF) as u8;
                candump::format_line(&mut out, f.t_us, b"can0", &f.frame);
                rewritten += 1;
            }
            _ => {
                out.extend_from_slice(line.as_bytes());
                out.push(b'\n');
            }
        }
    }
    assert!(rewritten > 4000, "{rewritten} KINEMATICS frames");
    out
}

/// A car's yaw-rate signal may read degrees per second at rest (an ESC sensor's data sheet
/// allows 3.75 deg/s over life and temperature), and this drive never stops, so only the
/// fixes can show it. Told so (`[filter] bias_sigma_dps = 1.25`, that limit at 3 sigma),
/// the filter learns the drive with its yaw rate moved by 8 steps, +-1.95 deg/s (-1.54 and
/// +2.36 deg/s at rest in all) like the drive as recorded: the radius covers the error and
/// the error before each fix from the fourth on is within 2 % of the leg. (With the default
/// prior, 0.5 deg/s, -1.95 deg/s covers 89.8 and 37.8 % of the outputs at 120 and 150 m: a
/// prior that small is trusted over the fixes. Printed, not asserted: `--nocapture`.)
#[test]
fn a_yaw_rate_offset_of_degrees_per_second_is_learnt_from_the_fixes() {
    let Some(pack) = pack("a_yaw_rate_offset_of_degrees_per_second_is_learnt_from_the_fixes")
    else {
        return;
    };
    let default_prior = preset(&pack);
    let low = with_yaw_moved(&pack, -8);
    for every_m in [120.0, 150.0] {
        let e = replay_log_with_beacons(&default_prior, &pack, &low, every_m, 1).evaluation;
        eprintln!(
            "offset -1.952 deg/s, every {every_m} m, the default prior: coverage {:.1} %",
            100.0 * e.coverage
        );
    }
    let mut cfg = preset(&pack);
    cfg.filter.bias_sigma_dps = 1.25;
    for steps in [-8, 8] {
        let offset_dps = f64::from(steps) * 0.244;
        let log = with_yaw_moved(&pack, steps);
        for every_m in [120.0, 150.0] {
            let e = replay_log_with_beacons(&cfg, &pack, &log, every_m, 1).evaluation;
            let worst = e
                .fixes
                .iter()
                .skip(2)
                .map(|f| f.percent)
                .fold(0.0, f64::max);
            eprintln!(
                "offset {offset_dps:+.3} deg/s, every {every_m} m: coverage {:.1} %, worst error before fixes 4- {worst:.2} % of the leg",
                100.0 * e.coverage
            );
            assert!(
                e.coverage >= 0.95,
                "{offset_dps} / {every_m}: {:.3}",
                e.coverage
            );
            assert!(worst <= 2.0, "{offset_dps} / {every_m}: {worst:.2} %");
        }
    }
}

/// The preset with its yaw rate from the rear wheels' speeds (`swapped`: left and right
/// exchanged, the likeliest mistake).
fn wheels_preset(pack: &Path, swapped: bool) -> Config {
    let mut cfg = preset(pack);
    let vb = cfg.vehicle_bus.as_mut().unwrap();
    vb.yaw_rate = None;
    let (left, right) = if swapped {
        ("WHEEL_SPEED_RR", "WHEEL_SPEED_RL")
    } else {
        ("WHEEL_SPEED_RL", "WHEEL_SPEED_RR")
    };
    vb.wheel_yaw_rate = Some(WheelYawRateConfig {
        message: MessageRef::Name("WHEEL_SPEEDS".into()),
        left: left.into(),
        right: right.into(),
        unit: SpeedUnit::KmPerH,
        track_m: 1.57,
        tyre_mismatch_sigma_deg_per_m: 0.1,
        max_abs_deg_s: 180.0,
    });
    cfg
}

/// `vehicle check` judges a wheels' rate's sign on its half-second mean (sample by sample
/// it is too noisy to correlate with the steering) and catches left and right swapped.
#[test]
fn vehicle_check_tells_the_rear_wheels_the_right_way_round() {
    let Some(pack) = pack("vehicle_check_tells_the_rear_wheels_the_right_way_round") else {
        return;
    };
    for (swapped, expected) in [(false, "ok"), (true, "check")] {
        let cfg = wheels_preset(&pack, swapped);
        let r = beacon_dr::analysis::vehicle_check::check_file(
            &cfg,
            None,
            &pack.join("rav4-seg40.log"),
        )
        .unwrap();
        let sign = r
            .verdicts
            .iter()
            .find(|v| v.what == "yaw-rate sign")
            .unwrap();
        assert_eq!(sign.verdict, expected, "swapped {swapped}: {}", r.text());
        if swapped {
            assert!(
                sign.detail.contains("swap `left` and `right`"),
                "{}",
                sign.detail
            );
        }
    }
}

/// A car without a yaw-rate signal turns at its rear wheels' speed difference over the
/// track (`[vehicle_bus.wheel_yaw_rate]`): the RAV4's own WHEEL_SPEEDS (0.01 km/h steps,
/// 0.1 deg/s over its 1.57 m track) instead of its YAW_RATE. Unequal tyres read a rate
/// proportional to the speed (here about -0.014 deg/s per m/s, -0.24 deg/s at 60 km/h); the
/// filter learns it as the bias per m/s, so the numbers hold as with the car's yaw
/// sensor: from the fourth fix on within 2 % of the leg, and the radius covers >= 95 %.
#[test]
fn without_a_yaw_rate_signal_the_rear_wheels_give_the_turn_rate() {
    let Some(pack) = pack("without_a_yaw_rate_signal_the_rear_wheels_give_the_turn_rate") else {
        return;
    };
    let mut cfg = wheels_preset(&pack, false);
    let vb = cfg.vehicle_bus.as_ref().unwrap();
    assert!(vb.problems().is_empty(), "{:?}", vb.problems());
    // a rate from two wheels is noisier than a yaw-rate sensor: over 1 s its heading is
    // 0.10-0.14 deg off the reference's (after its offset per m/s; 0.05 for this car's
    // YAW_RATE), so the sensor's angle random walk is 0.15 deg/sqrt(s) (README "Your car")
    cfg.filter.angle_random_walk_deg_per_sqrt_s = 0.15;
    for every_m in [150.0, 200.0] {
        for seed in 1..=3 {
            let d = replay_with_beacons_as(&cfg, &pack, every_m, seed);
            let e = &d.evaluation;
            let before: Vec<String> = e
                .fixes
                .iter()
                .map(|f| format!("{:.2} %", f.percent))
                .collect();
            eprintln!(
                "wheels, every {every_m} m, seed {seed}: before fixes 2..: {before:?}; coverage {:.1} %",
                100.0 * e.coverage
            );
            assert_eq!(
                d.summary.stats.vehicle.yaw_rate, 4974,
                "every WHEEL_SPEEDS frame"
            );
            assert!(e.fixes.len() >= 4, "{before:?}");
            for (i, f) in e.fixes.iter().enumerate().skip(2) {
                assert!(
                    f.percent <= 2.0,
                    "every {every_m} m, seed {seed}, fix {}: {:.2} % of {:.0} m",
                    i + 2,
                    f.percent,
                    f.distance_since_prev_fix_m
                );
            }
            assert!(
                e.coverage >= 0.95,
                "every {every_m} m, seed {seed}: {:.3}",
                e.coverage
            );
        }
    }
}

#[test]
fn vehicle_check_finds_the_preset_right_on_the_drive() {
    let Some(pack) = pack("vehicle_check_finds_the_preset_right_on_the_drive") else {
        return;
    };
    let cfg = preset(&pack);
    let r =
        beacon_dr::analysis::vehicle_check::check_file(&cfg, None, &pack.join("rav4-seg40.log"))
            .unwrap();
    eprint!("{}", r.text());
    let verdict = |what: &str| {
        r.verdicts
            .iter()
            .find(|v| v.what == what)
            .map(|v| v.verdict)
            .unwrap()
    };
    assert_eq!(verdict("yaw-rate sign"), "ok");
    assert_eq!(verdict("yaw-rate level"), "ok");
    assert_eq!(verdict("counter wrap and step"), "ok");
    assert_eq!(verdict("distance against speed"), "ok");
    // the drive never stops, and never reverses: said, not passed off as checked
    assert_eq!(verdict("yaw-rate zero"), "n/a");
    assert!(r.verdicts.iter().all(|v| v.verdict != "check"));
    // the preset's metres_per_count is the one the speed signal implies, rounded
    let implied = r.metres_per_count_from_speed.unwrap();
    assert!((implied - 0.049).abs() < 0.0001, "{implied}");
}
