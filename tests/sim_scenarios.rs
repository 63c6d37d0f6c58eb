//! The scenarios are geometrically sound, the beacon receiver errs only within the paper's
//! error area, the faults come at the requested rates, and `beacon-dr simulate` writes the
//! files `replay` and `evaluate` read.

use beacon_dr::frames::{BeaconInfoPage, Decoder, Message, decode_frame};
use beacon_dr::sim::route::SegmentKind;
use beacon_dr::sim::truth::{self, truth_at};
use beacon_dr::sim::{SimRun, scenarios, simulate};
use std::sync::OnceLock;

/// Each scenario simulated once with its default seed, shared by the tests.
fn runs() -> &'static Vec<SimRun> {
    static RUNS: OnceLock<Vec<SimRun>> = OnceLock::new();
    RUNS.get_or_init(|| {
        scenarios::NAMES
            .iter()
            .map(|n| {
                let sc = scenarios::by_name(n).unwrap();
                simulate(&sc, sc.default_seed)
            })
            .collect()
    })
}

fn run(name: &str) -> &'static SimRun {
    runs().iter().find(|r| r.scenario == name).unwrap()
}

#[test]
fn loops_close_and_turn_whole_circles() {
    // net turn of each route: laps x 360 deg (the road to C turns right-left-right-left)
    for (name, laps) in [
        ("test-course", 5.0),
        ("loop-1800", 2.0),
        ("three-beacons", 1.0),
        ("long-drive", 4.0),
    ] {
        let sc = scenarios::by_name(name).unwrap();
        assert!(
            (sc.route.net_turn_deg() - 360.0 * laps).abs() < 1e-9,
            "{name}: {}",
            sc.route.net_turn_deg()
        );
        // every passage of a beacon is at the same point of the centre line, to < 1 cm
        for p in &sc.route.passes {
            let first = sc.route.passes.iter().find(|q| q.id == p.id).unwrap();
            let (a, b) = (sc.route.centre_at(first.s_m), sc.route.centre_at(p.s_m));
            let d = (a.east_m - b.east_m).hypot(a.north_m - b.north_m);
            assert!(d < 0.01, "{name}: beacon {} passages {d} m apart", p.id);
        }
    }
    // the test course ends 10 m past the start line, where it started 15 m before it,
    // heading the same way after five whole turns
    let sc = scenarios::by_name("test-course").unwrap();
    let (start, end) = (sc.route.start, sc.route.end_pose());
    let (e, n) = (
        start.east_m + 25.0 * start.psi_rad.cos(),
        start.north_m + 25.0 * start.psi_rad.sin(),
    );
    assert!(
        (end.east_m - e).abs() < 0.01 && (end.north_m - n).abs() < 0.01,
        "{end:?}"
    );
    assert!((end.psi_rad - start.psi_rad - 10.0 * std::f64::consts::PI).abs() < 1e-9);
}

#[test]
fn the_scenarios_are_the_papers_experiments() {
    let len = |n: &str| scenarios::by_name(n).unwrap().route.length_m();
    // 3.3: 5 laps of 300 m (+ 25 m to and from the start line)
    assert!((len("test-course") - 1525.0).abs() < 1e-6);
    let tc = run("test-course");
    assert_eq!(tc.passages.len(), 6);
    let max_speed = tc.truth.iter().map(|r| r.speed_mps).fold(0.0, f64::max);
    assert!(max_speed <= 30.0 / 3.6, "test course at {max_speed} m/s");
    // 4.2: 400 m + 1800 m, A three times, B once
    let l = run("loop-1800");
    let ids: Vec<u16> = l.passages.iter().map(|p| p.beacon_id).collect();
    assert_eq!(
        ids,
        [
            scenarios::BEACON_A,
            scenarios::BEACON_B,
            scenarios::BEACON_A,
            scenarios::BEACON_A
        ]
    );
    let a: Vec<f64> = l
        .passages
        .iter()
        .filter(|p| p.beacon_id == scenarios::BEACON_A)
        .map(|p| p.beacon_s_m)
        .collect();
    assert!((a[1] - a[0] - 400.0).abs() < 1e-6 && (a[2] - a[1] - 1800.0).abs() < 1e-6);
    assert!(l.stops.len() >= 6, "{} stops", l.stops.len());
    // 4.3: A, A, B, C
    let t = run("three-beacons");
    let ids: Vec<u16> = t.passages.iter().map(|p| p.beacon_id).collect();
    assert_eq!(
        ids,
        [
            scenarios::BEACON_A,
            scenarios::BEACON_A,
            scenarios::BEACON_B,
            scenarios::BEACON_C
        ]
    );
    // long drive: >= 30 min, many stops, a reverse, the temperature ramp
    let ld = run("long-drive");
    assert!(ld.duration_s >= 1800.0, "{} s", ld.duration_s);
    assert!(ld.stops.len() >= 20);
    let sc = scenarios::by_name("long-drive").unwrap();
    assert_eq!(
        sc.route
            .segments
            .iter()
            .filter(|s| matches!(s.kind, SegmentKind::Reverse { .. }))
            .count(),
        1
    );
    let temps: Vec<f64> = ld
        .frames
        .iter()
        .filter_map(|f| match decode_frame(&f.frame) {
            Ok(Message::GyroYaw(g)) => Some(g.temperature_c),
            _ => None,
        })
        .collect();
    assert!(
        temps[0] < 20.5 && *temps.last().unwrap() > 34.5,
        "{} .. {}",
        temps[0],
        temps.last().unwrap()
    );
}

#[test]
fn beacon_fixes_err_only_within_the_papers_error_area() {
    let mut laterals = Vec::new();
    for r in runs() {
        for p in r.passages.iter().filter(|p| !p.spoofed) {
            assert!(
                (-0.29..=0.11).contains(&p.longitudinal_error_m),
                "{}: {p:?}",
                r.scenario
            );
            assert!((0.0..=0.020).contains(&p.detection_delay_s));
            laterals.push(p.lateral_error_m);
            // end to end: the car's truth at (frame time - delay), seen from the beacon
            let site = r.beacons.iter().find(|b| b.id == p.beacon_id).unwrap();
            let frame = r
                .frames
                .iter()
                .find(|f| f.t_us >= p.t_frame_us && f.frame.id == 0x131)
                .expect("the passage frame is in the log");
            let Ok(Message::BeaconPassage(bp)) = decode_frame(&frame.frame) else {
                panic!("bad passage frame")
            };
            assert_eq!(bp.beacon_id, p.beacon_id);
            let t_fix = frame.t_us - (bp.detection_delay_s * 1e6).round() as i64;
            assert!(
                (t_fix - p.t_cutoff_us).abs() <= 1_000,
                "fix instant off by {} us",
                t_fix - p.t_cutoff_us
            );
            let car = truth_at(&r.truth, t_fix).unwrap();
            let psi = (90.0 - car.heading_deg).to_radians();
            let (de, dn) = (car.east_m - site.east_m, car.north_m - site.north_m);
            let along = de * psi.cos() + dn * psi.sin();
            let left = -de * psi.sin() + dn * psi.cos();
            // +-1 cm for the interpolation of the 20 Hz truth and the bus jitter
            assert!(
                (-0.30..=0.12).contains(&along),
                "{}: along {along}",
                r.scenario
            );
            assert!(
                left.abs() < 0.95 && (left - p.lateral_error_m).abs() < 0.05,
                "{}: left {left} vs {}",
                r.scenario,
                p.lateral_error_m
            );
        }
    }
    assert!(laterals.len() >= 30);
    let inside = laterals.iter().filter(|l| l.abs() <= 0.76).count();
    assert!(
        inside as f64 >= 0.9 * laterals.len() as f64,
        "{inside} of {} within 0.76 m",
        laterals.len()
    );
    assert!(
        laterals.iter().any(|l| l.abs() > 0.1),
        "the lane wander is not felt at the beacons"
    );
}

#[test]
fn beacon_pages_announce_the_site_in_the_communication_area() {
    let r = run("three-beacons");
    for p in &r.passages {
        let site = r.beacons.iter().find(|b| b.id == p.beacon_id).unwrap();
        // pages of this beacon in the 5 s before its passage frame
        let pages: Vec<(i64, BeaconInfoPage)> = r
            .frames
            .iter()
            .filter(|f| f.t_us <= p.t_frame_us && f.t_us > p.t_frame_us - 5_000_000)
            .filter_map(|f| match decode_frame(&f.frame) {
                Ok(Message::BeaconInfo(b)) if b.beacon_id == p.beacon_id => Some((f.t_us, b.page)),
                _ => None,
            })
            .collect();
        assert!(
            pages.len() >= 20,
            "beacon {}: {} pages",
            p.beacon_id,
            pages.len()
        );
        for (_, page) in &pages {
            match *page {
                BeaconInfoPage::LatitudeDeg(x) => assert!((x - site.latitude_deg).abs() < 1e-7),
                BeaconInfoPage::LongitudeDeg(x) => assert!((x - site.longitude_deg).abs() < 1e-7),
            }
        }
        // the pages alternate, every 50 ms
        assert!(
            pages
                .windows(2)
                .all(|w| std::mem::discriminant(&w[0].1) != std::mem::discriminant(&w[1].1))
        );
        let dt = (pages[pages.len() - 1].0 - pages[0].0) as f64 / (pages.len() - 1) as f64;
        assert!((dt - 50_000.0).abs() < 500.0, "page period {dt} us");
    }
}

#[test]
fn the_long_drive_faults_come_at_the_requested_rates() {
    let r = run("long-drive");
    let f = r.faults;
    assert!(f.eligible > 300_000);
    let rate = f.dropped as f64 / f.eligible as f64;
    assert!((0.004..0.006).contains(&rate), "drop rate {rate}");
    let rate = f.crc_corrupted as f64 / f.eligible as f64;
    assert!((0.0015..0.0025).contains(&rate), "crc rate {rate}");
    assert_eq!((f.wrong_dlc, f.out_of_range), (6, 4));
    assert!((f.unknown_ids as f64 - 2.0 * r.duration_s).abs() <= 1.0);
    // a decoder sees exactly what was injected
    let mut dec = Decoder::new();
    for lf in &r.frames {
        let _ = dec.decode(&lf.frame);
    }
    let s = dec.stats();
    assert_eq!(s.crc as usize, f.crc_corrupted);
    assert_eq!(s.dlc as usize, f.wrong_dlc);
    assert_eq!(s.out_of_range as usize, f.out_of_range);
    assert_eq!(s.unknown_id as usize, f.unknown_ids);
    // every frame that did not arrive intact shows up as an alive-counter gap
    assert_eq!(
        s.lost_frames as usize,
        f.dropped + f.crc_corrupted + f.wrong_dlc + f.out_of_range
    );
    // the clean scenarios have none of it
    for n in ["test-course", "loop-1800", "three-beacons"] {
        let mut dec = Decoder::new();
        for lf in &run(n).frames {
            assert!(
                dec.decode(&lf.frame).is_ok(),
                "{n}: a clean scenario has a bad frame"
            );
        }
        assert_eq!(dec.stats().lost_frames, 0, "{n}");
    }
}

#[test]
fn the_spoofed_beacon_claims_a_point_two_kilometres_away() {
    let r = run("long-drive");
    let spoof = r
        .beacons
        .iter()
        .find(|b| b.spoofed)
        .expect("a spoofed beacon");
    assert!(
        r.beacons.iter().filter(|b| b.id == spoof.id).count() == 1,
        "its id is no real beacon's"
    );
    let p = r.passages.iter().find(|p| p.spoofed).unwrap();
    let car = truth_at(&r.truth, p.t_frame_us).unwrap();
    let d = (spoof.east_m - car.east_m).hypot(spoof.north_m - car.north_m);
    assert!((1900.0..2100.0).contains(&d), "spoofer {d} m from the car");
    // its pages carry that far point
    let lat_pages: Vec<f64> = r
        .frames
        .iter()
        .filter_map(|f| match decode_frame(&f.frame) {
            Ok(Message::BeaconInfo(b)) if b.beacon_id == spoof.id => match b.page {
                BeaconInfoPage::LatitudeDeg(x) => Some(x),
                _ => None,
            },
            _ => None,
        })
        .collect();
    assert!(
        !lat_pages.is_empty()
            && lat_pages
                .iter()
                .all(|x| (x - spoof.latitude_deg).abs() < 1e-7)
    );
}

#[test]
fn truth_heading_speed_and_distance_agree_with_the_track() {
    let r = run("loop-1800");
    let mut checked = 0;
    for w in r.truth.windows(2) {
        let (de, dn) = (w[1].east_m - w[0].east_m, w[1].north_m - w[0].north_m);
        let step = de.hypot(dn);
        let dt = (w[1].t_us - w[0].t_us) as f64 * 1e-6;
        assert!(
            (w[1].distance_m - w[0].distance_m - step).abs() < 1e-3,
            "distance is the rolled path"
        );
        if step > 0.3 {
            let course = de.atan2(dn).to_degrees().rem_euclid(360.0);
            let mid = truth_at(&r.truth, (w[0].t_us + w[1].t_us) / 2)
                .unwrap()
                .heading_deg;
            let err = (course - mid + 540.0).rem_euclid(360.0) - 180.0;
            assert!(err.abs() < 0.5, "heading {mid} vs course {course}");
            let v = (w[0].speed_mps + w[1].speed_mps) / 2.0;
            assert!((v - step / dt).abs() < 0.05, "speed {v} vs {}", step / dt);
            checked += 1;
        }
    }
    assert!(checked > 3000, "{checked} rows checked");
}

#[test]
fn simulate_command_writes_the_four_files() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("tc");
    let st = std::process::Command::new(env!("CARGO_BIN_EXE_beacon-dr"))
        .args([
            "simulate",
            "--scenario",
            "test-course",
            "--seed",
            "9",
            "--out",
        ])
        .arg(&out)
        .status()
        .unwrap();
    assert!(st.success());
    let text = std::fs::read_to_string(out.join("truth.csv")).unwrap();
    assert_eq!(
        text.lines().next().unwrap(),
        "time_s,east_m,north_m,heading_deg,speed_mps,latitude_deg,longitude_deg,distance_m"
    );
    let rows = truth::read_truth_csv(&out.join("truth.csv")).unwrap();
    let t0 = beacon_dr::sim::start_instant_us(1_700_000_000_000_000, "test-course", 9);
    assert_eq!(rows[0].t_us, t0);
    assert!(
        rows.windows(2).all(|w| w[1].t_us - w[0].t_us == 50_000),
        "20 Hz rows"
    );
    let beacons = truth::read_beacons_csv(&out.join("beacons.csv")).unwrap();
    assert_eq!(beacons.len(), 1);
    assert_eq!(
        (beacons[0].latitude_deg, beacons[0].longitude_deg),
        scenarios::ORIGIN
    );
    let log = std::fs::File::open(out.join("input.log")).unwrap();
    let frames: Vec<_> = beacon_dr::candump::Reader::new(std::io::BufReader::new(log))
        .collect::<Result<_, _>>()
        .unwrap();
    // the in-process API gives the very same frames for the same seed
    let mem = simulate(&scenarios::by_name("test-course").unwrap(), 9);
    assert_eq!(frames, mem.frames);
    let first = std::fs::read_to_string(out.join("input.log")).unwrap();
    let second = t0 / 1_000_000;
    assert!(
        first.starts_with(&format!("({second}.")),
        "{}",
        &first[..40]
    );
    assert!(first.lines().next().unwrap().contains(" can0 "));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("scenario.json")).unwrap()).unwrap();
    assert_eq!(json["name"], "test-course");
    assert_eq!(json["seed"], 9);
    assert!((json["route_length_m"].as_f64().unwrap() - 1525.0).abs() < 1e-6);
    assert!(json["duration_s"].as_f64().unwrap() > 300.0);
    assert_eq!(json["origin"]["latitude_deg"], 34.7);
    // an unknown scenario is an error, not a panic
    let st = std::process::Command::new(env!("CARGO_BIN_EXE_beacon-dr"))
        .args(["simulate", "--scenario", "nope", "--out"])
        .arg(dir.path().join("x"))
        .output()
        .unwrap();
    assert!(
        !st.status.success() && String::from_utf8_lossy(&st.stderr).contains("unknown scenario")
    );
}

#[test]
fn the_long_drive_log_reads_back_as_the_frames_in_memory() {
    let r = run("long-drive");
    let sc = scenarios::by_name("long-drive").unwrap();
    let dir = tempfile::tempdir().unwrap();
    beacon_dr::sim::cli::write_run(dir.path(), &sc, r).unwrap();
    let log = std::fs::File::open(dir.path().join("input.log")).unwrap();
    let mut reader = beacon_dr::candump::Reader::new(std::io::BufReader::new(log));
    let mut n = 0;
    for (i, lf) in reader.by_ref().enumerate() {
        assert_eq!(lf.unwrap(), r.frames[i], "frame {i}");
        n += 1;
    }
    assert_eq!(n, r.frames.len());
    assert_eq!(reader.parse_errors(), 0);
    let beacons = truth::read_beacons_csv(&dir.path().join("beacons.csv")).unwrap();
    assert_eq!(beacons.iter().filter(|b| b.spoofed).count(), 1);
}

#[test]
fn no_faults_gives_the_same_drive_without_the_faults() {
    let dir = tempfile::tempdir().unwrap();
    let st = std::process::Command::new(env!("CARGO_BIN_EXE_beacon-dr"))
        .args([
            "simulate",
            "--scenario",
            "long-drive",
            "--no-faults",
            "--out",
        ])
        .arg(dir.path())
        .status()
        .unwrap();
    assert!(st.success());
    let beacons = truth::read_beacons_csv(&dir.path().join("beacons.csv")).unwrap();
    assert!(beacons.iter().all(|b| !b.spoofed));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("scenario.json")).unwrap())
            .unwrap();
    assert_eq!(json["injected"]["dropped"], 0);
    assert_eq!(json["injected"]["unknown_ids"], 0);
    // the same truth as the faulty drive: faults never change the car or its sensors' noise
    let rows = truth::read_truth_csv(&dir.path().join("truth.csv")).unwrap();
    let faulty = run("long-drive");
    assert_eq!(rows.len(), faulty.truth.len());
    assert!((rows[20_000].east_m - faulty.truth[20_000].east_m).abs() < 1e-3);
}
