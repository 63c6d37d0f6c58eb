//! The state file: what is saved loads back, damage is set aside (never fatal), and a
//! `kill -9` at any moment of a save leaves a file that loads.
use beacon_dr::engine::{PersistedCalibration, PersistedNoise};
use beacon_dr::gateway::persist::{self, Loaded, Rejected, StateStore};
use beacon_dr::node::{PersistedPosition, PersistedState};
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

fn calibrated_state() -> PersistedState {
    PersistedState {
        zero_point_mv: 2503.25,
        zero_point_valid: true,
        sensitivity_mv_per_dps: 24.31,
        sensitivity_valid: true,
        distance_per_pulse_m: 0.39385,
        calibration: Some(PersistedCalibration {
            yaw_bias_dps: 0.13,
            bias_drift_dps_per_s: 1e-5,
            temperature_coefficient_dps_per_c: 0.036,
            reference_temperature_c: Some(30.0),
            yaw_scale_error: -0.0276,
            odometer_scale_error: 0.0015,
            covariance: (0..25)
                .map(|i| if i % 6 == 0 { 1e-4 } else { 0.0 })
                .collect(),
            bias_per_speed: false,
            standstill_noise: Some(PersistedNoise {
                angle_random_walk_deg_per_sqrt_s: 0.012,
                blocks: 120,
            }),
            bias_walk_stops: vec![[4.1e-6, 62.5, 3.0e-5], [5.0e-6, 118.0, 1.2e-6]],
        }),
        position: Some(PersistedPosition {
            latitude_deg: 35.6812362,
            longitude_deg: 139.7671248,
            origin_latitude_deg: 35.68,
            origin_longitude_deg: 139.76,
            heading_deg: 271.5,
            mode: 3,
            error_radius_m: 2.4,
            heading_sigma_deg: Some(0.8),
            pulse_count: Some(40123),
        }),
    }
}

/// A state whose file is large (~0.7 MB), so that a save takes long enough to be killed
/// in the middle of writing it.
fn big_state(marker: f64) -> PersistedState {
    let mut s = calibrated_state();
    s.distance_per_pulse_m = marker;
    // a covariance of the wrong length is ignored by a restore, but saved and loaded whole
    s.calibration.as_mut().unwrap().covariance = (0..50_000).map(|i| i as f64 * 1e-4).collect();
    s
}

/// The names in `dir` that start with `prefix`, sorted.
fn files_starting_with(dir: &Path, prefix: &str) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(prefix))
        .collect();
    v.sort();
    v
}

fn corrupt_files(dir: &Path) -> Vec<String> {
    files_starting_with(dir, "state.json.corrupt-")
}

#[test]
fn a_saved_state_loads_back_unchanged() {
    let dir = tempfile::tempdir().unwrap();
    let store = StateStore::new(dir.path());
    let state = calibrated_state();
    store.save(&state).unwrap();
    match store.load().unwrap() {
        Loaded::Restored(s) => assert_eq!(s, state),
        other => panic!("expected the saved state, got {other:?}"),
    }
    // A second save replaces the first.
    let mut newer = state.clone();
    newer.position = None;
    newer.zero_point_mv = 2499.5;
    store.save(&newer).unwrap();
    assert!(matches!(store.load().unwrap(), Loaded::Restored(s) if s == newer));
}

#[test]
fn the_file_is_a_versioned_envelope_with_a_checksum() {
    let text = persist::encode(&calibrated_state(), 1_700_000_000_000);
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(v["format"], persist::FORMAT);
    assert_eq!(v["version"], persist::VERSION);
    assert_eq!(v["saved_unix_ms"], 1_700_000_000_000u64);
    let crc = v["crc32"].as_str().unwrap();
    assert_eq!(crc.len(), 8);
    let body = v["state"].as_str().unwrap();
    let expected = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC).checksum(body.as_bytes());
    assert_eq!(crc, format!("{expected:08x}"));
    let inner: PersistedState = serde_json::from_str(body).unwrap();
    assert_eq!(inner, calibrated_state());
    assert_eq!(
        persist::decode(text.as_bytes()).unwrap(),
        calibrated_state()
    );
}

/// A stop's bias-walk evidence that is not three numbers (`null` is what JSON makes of a
/// NaN; another version's shape) is left out; the rest of the state loads.
#[test]
fn odd_bias_walk_evidence_is_left_out_not_the_state() {
    let state = calibrated_state();
    let mut v = serde_json::to_value(&state).unwrap();
    let stops = &mut v["calibration"]["bias_walk_stops"];
    let mut odd = stops.as_array().unwrap().clone();
    odd.insert(1, serde_json::json!([1.0, 2.0]));
    odd.insert(0, serde_json::json!(null));
    odd.push(serde_json::json!([null, 60.0, 1e-6]));
    odd.push(serde_json::json!("x"));
    *stops = serde_json::Value::Array(odd);
    let back: PersistedState = serde_json::from_value(v.clone()).unwrap();
    assert_eq!(back, state);
    // and a list that is no list is none
    v["calibration"]["bias_walk_stops"] = serde_json::json!({"q": 1});
    let back: PersistedState = serde_json::from_value(v).unwrap();
    let mut expected = state;
    expected
        .calibration
        .as_mut()
        .unwrap()
        .bias_walk_stops
        .clear();
    assert_eq!(back, expected);
}

#[test]
fn a_missing_directory_means_no_state_and_the_first_save_creates_it() {
    let dir = tempfile::tempdir().unwrap();
    let nested = dir.path().join("var/lib/beacon-dr");
    let store = StateStore::new(&nested);
    assert!(matches!(store.load().unwrap(), Loaded::Missing));
    assert!(!nested.exists(), "loading creates nothing");
    store.save(&calibrated_state()).unwrap();
    assert!(store.path().is_file());
    let other = StateStore::new(dir.path().join("fresh/dir"));
    other.save(&calibrated_state()).unwrap();
    assert!(other.path().is_file());
}

/// Every kind of damage is reported with its reason, moved aside with its bytes intact,
/// and the next save and load work again.
#[test]
fn damaged_or_foreign_files_are_set_aside_never_fatal() {
    let good = persist::encode(&calibrated_state(), 1);
    let flipped = good.replacen("2503.25", "2503.26", 1);
    let half = good[..good.len() / 2].to_string();
    let crc_of = |s: &str| {
        format!(
            "{:08x}",
            crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC).checksum(s.as_bytes())
        )
    };
    let wrong_body = serde_json::json!({
        "format": persist::FORMAT, "version": persist::VERSION, "saved_unix_ms": 1,
        "crc32": crc_of("{\"x\":1}"), "state": "{\"x\":1}"
    })
    .to_string();
    let newer_version = good.replacen("\"version\":1", "\"version\":2", 1);
    type Case = (&'static str, Vec<u8>, fn(&Rejected) -> bool);
    let cases: Vec<Case> = vec![
        ("empty", Vec::new(), |r| matches!(r, Rejected::NotJson(_))),
        ("binary", vec![0xff, 0x00, 0x13, 0x37], |r| {
            matches!(r, Rejected::NotJson(_))
        }),
        ("torn", half.into_bytes(), |r| {
            matches!(r, Rejected::NotJson(_))
        }),
        (
            "foreign",
            b"{\"name\":\"someone else\",\"version\":1}".to_vec(),
            |r| matches!(r, Rejected::Foreign),
        ),
        ("array", b"[1,2,3]".to_vec(), |r| {
            matches!(r, Rejected::Foreign)
        }),
        ("version", newer_version.into_bytes(), |r| {
            matches!(r, Rejected::Version { .. })
        }),
        ("bitflip", flipped.into_bytes(), |r| {
            matches!(r, Rejected::Checksum { .. })
        }),
        ("body", wrong_body.into_bytes(), |r| {
            matches!(r, Rejected::Body(_))
        }),
    ];
    for (name, bytes, expected) in cases {
        let dir = tempfile::tempdir().unwrap();
        let store = StateStore::new(dir.path());
        std::fs::write(store.path(), &bytes).unwrap();
        match store.load().unwrap() {
            Loaded::SetAside { reason, moved_to } => {
                assert!(expected(&reason), "{name}: unexpected reason {reason:?}");
                let moved = moved_to.unwrap_or_else(|| panic!("{name}: not moved aside"));
                assert_eq!(std::fs::read(&moved).unwrap(), bytes, "{name}: bytes kept");
            }
            other => panic!("{name}: expected SetAside, got {other:?}"),
        }
        assert!(!store.path().exists(), "{name}: bad file still in place");
        assert_eq!(corrupt_files(dir.path()).len(), 1, "{name}");
        assert!(matches!(store.load().unwrap(), Loaded::Missing), "{name}");
        store.save(&calibrated_state()).unwrap();
        assert!(
            matches!(store.load().unwrap(), Loaded::Restored(_)),
            "{name}"
        );
    }
}

#[test]
fn two_bad_files_in_the_same_second_are_both_kept() {
    let dir = tempfile::tempdir().unwrap();
    let store = StateStore::new(dir.path());
    std::fs::write(store.path(), b"garbage one").unwrap();
    assert!(matches!(store.load().unwrap(), Loaded::SetAside { .. }));
    std::fs::write(store.path(), b"garbage two").unwrap();
    assert!(matches!(store.load().unwrap(), Loaded::SetAside { .. }));
    assert_eq!(corrupt_files(dir.path()).len(), 2);
}

/// An interrupted save leaves at most a partial temp file beside the old state.json:
/// the old state loads, and the leftover is cleaned up.
#[test]
fn a_torn_temp_file_does_not_affect_the_saved_state() {
    let dir = tempfile::tempdir().unwrap();
    let store = StateStore::new(dir.path());
    store.save(&calibrated_state()).unwrap();
    let full = persist::encode(&calibrated_state(), 2);
    let torn = dir.path().join(".state.json.tmp-999999");
    std::fs::write(&torn, &full.as_bytes()[..full.len() / 3]).unwrap();
    assert!(matches!(store.load().unwrap(), Loaded::Restored(s) if s == calibrated_state()));
    assert!(!torn.exists(), "leftover temp file removed");
}

/// JSON cannot carry NaN (serde_json writes null): such a state is refused and the
/// previous file stays, so a save never produces a file that fails to load.
#[test]
fn a_state_that_would_not_load_back_is_not_written() {
    let dir = tempfile::tempdir().unwrap();
    let store = StateStore::new(dir.path());
    store.save(&calibrated_state()).unwrap();
    let mut bad = calibrated_state();
    bad.sensitivity_mv_per_dps = f64::NAN;
    assert!(matches!(
        store.save(&bad),
        Err(persist::PersistError::NotRoundTrip(_))
    ));
    assert!(matches!(store.load().unwrap(), Loaded::Restored(s) if s == calibrated_state()));
}

#[test]
fn the_state_file_is_private_to_the_service_user() {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir().unwrap();
    let store = StateStore::new(dir.path());
    store.save(&calibrated_state()).unwrap();
    let mode = std::fs::metadata(store.path())
        .unwrap()
        .permissions()
        .mode();
    assert_eq!(mode & 0o777, 0o600);
}

const CHILD_DIR_ENV: &str = "BEACON_DR_TEST_PERSIST_CHILD_DIR";

/// Not a test of its own: the writer process of the two tests below. Without the
/// environment variable (a normal test run) it returns at once.
#[test]
fn child_process_saving_in_a_loop() {
    let Ok(dir) = std::env::var(CHILD_DIR_ENV) else {
        return;
    };
    let store = StateStore::new(dir);
    println!("child saving");
    for i in 1.. {
        store.save(&big_state(i as f64)).unwrap();
        println!("saved {i}");
    }
}

/// Start the writer process; returns once it has completed its first save.
fn spawn_writer(dir: &Path) -> std::process::Child {
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "child_process_saving_in_a_loop",
            "--nocapture",
            "--test-threads=1",
        ])
        .env(CHILD_DIR_ENV, dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    assert!(
        lines.any(|l| l.unwrap().starts_with("saved ")),
        "child saved once"
    );
    // Keep draining its output so that it never blocks on a full pipe.
    std::thread::spawn(move || lines.for_each(drop));
    child
}

/// What is on disk at any instant is what a `kill -9` or a power cut at that instant
/// leaves: a reader looking again and again while another process saves must only ever
/// see complete files. (A save that writes state.json in place fails this at once.)
#[test]
fn at_every_instant_of_a_save_the_file_on_disk_is_complete() {
    let dir = tempfile::tempdir().unwrap();
    let store = StateStore::new(dir.path());
    store.save(&big_state(0.0)).unwrap();
    let mut child = spawn_writer(dir.path());
    let end = std::time::Instant::now() + Duration::from_secs(20);
    let mut reads = 0;
    let mut markers = std::collections::BTreeSet::new();
    while (reads < 50 || markers.len() < 4) && std::time::Instant::now() < end {
        let bytes = std::fs::read(store.path()).unwrap();
        let s = persist::decode(&bytes)
            .unwrap_or_else(|e| panic!("read {reads}: a reader saw a broken file: {e}"));
        assert_eq!(s.calibration.as_ref().unwrap().covariance.len(), 50_000);
        markers.insert(s.distance_per_pulse_m.to_bits());
        reads += 1;
    }
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(reads >= 50, "only {reads} reads");
    assert!(
        markers.len() >= 4,
        "the writer made little progress: {} states seen",
        markers.len()
    );
}

/// A child process saves a large state as fast as it can and is killed with SIGKILL at
/// varying moments; after every kill the file must load, complete, and the next start
/// cleans up the temp file the killed save left.
#[test]
fn kill_9_during_saves_never_leaves_a_file_that_fails_to_load() {
    let dir = tempfile::tempdir().unwrap();
    let store = StateStore::new(dir.path());
    store.save(&big_state(0.0)).unwrap();
    let mut markers = Vec::new();
    for round in 0..16u64 {
        let mut child = spawn_writer(dir.path());
        std::thread::sleep(Duration::from_micros(round * 2_700 % 31_000 + 500));
        child.kill().unwrap(); // SIGKILL
        child.wait().unwrap();
        match store.load().unwrap() {
            Loaded::Restored(s) => {
                assert_eq!(
                    s.calibration.as_ref().unwrap().covariance.len(),
                    50_000,
                    "round {round}: complete state"
                );
                markers.push(s.distance_per_pulse_m);
            }
            other => panic!("round {round}: state did not load after kill -9: {other:?}"),
        }
        assert!(corrupt_files(dir.path()).is_empty(), "round {round}");
        let leftovers = files_starting_with(dir.path(), ".state.json.tmp-");
        assert!(
            leftovers.is_empty(),
            "round {round}: temp file of the killed save not cleaned up: {leftovers:?}"
        );
    }
    assert!(
        markers.iter().all(|&m| m >= 1.0),
        "a child's save was lost: {markers:?}"
    );
}
