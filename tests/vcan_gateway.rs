//! The live gateway on a real SocketCAN bus: the five integration checks of issue 4, check 6
//! (permanent errors) and check 7 (a real car on its own buses, issue 9).
//!
//! What it does: simulates a drive with `beacon-dr simulate` (the paper's test course),
//! prepares the comma2k19 RAV4 drive for check 7, then
//! runs `vcan-scripts/integration.sh` on `vcan0` through `vcan-scripts/run-in-vm.sh`, which
//! boots a small qemu VM with a Debian kernel when this host's kernel has no CAN support (this
//! machine and CI) and runs natively where vcan exists. The script drives the real binary
//! (`beacon-dr run --can vcan0`) with canplayer, candump, cangen and cansend, and prints a
//! `PASS:`/`FAIL:` line per check:
//!   1. a drive played in real time gives the same estimates as `beacon-dr replay` of its capture;
//!   2. the same under full bus load (`cangen -g 0`): no input frame lost, estimates unchanged;
//!   3. `ip link set vcan0 down`, then up, mid-drive: the service resumes;
//!   4. SIGTERM + restart restores the calibration; `kill -9` during state writes, restart: it starts;
//!   5. corrupted and unknown frames are counted, never fatal;
//!   6. permanent errors: `run --can lo` exits 68 with advice, a missing interface is waited for;
//!   7. the RAV4 recording (`../shared/realdata/comma2k19-rav4/`, four buses) with virtual
//!      beacons every 200 m merged into its can1 (`beacon-dr beacons add`), played in real time
//!      with each recorded bus canN on vcanN: `beacon-dr run` with the preset
//!      `config/vehicles/toyota-rav4-2018.toml` renamed onto the VM's buses (car on vcan0,
//!      beacons and outputs on vcan1) accepts only the virtual beacons' BEACON_INFO (the car's
//!      own 0x130 is on can3), its DR_LOCAL equals the replay of its captured input (check 1's
//!      comparison and tolerance) and, within check 2's 1 m, the replay of the recording itself;
//!   8. the same for a car that sends CAN FD frames (the simulated drive's yaw rate, speed and
//!      gear as opendbc's `hyundai_canfd.dbc` lays them out, the gear in the car's own 0x130,
//!      beacons on a second bus), played on FD-mode vcans (MTU 72).
//!
//! The RAV4 pack is read from `../shared/realdata/` and never copied into the repository
//! (the VM gets the prepared drive, the preset and the pack's DBC from the scratch directory);
//! where the pack is absent, check 7 is skipped with a line saying so and checks 1-6 still run.
//!
//! It takes 5-7 minutes (the drives are played in real time, the VM runs under TCG). Missing VM
//! prerequisites are a failure, not a skip: run `tools/install-test-deps.sh`. Everything the
//! checks captured and logged stays in `target/tmp/vcan_gateway/` for inspection.
use std::path::{Path, PathBuf};
use std::process::Command;

use beacon_dr::candump::{Reader, format_line};
use beacon_dr::frames::{
    ID_BEACON_INFO, ID_BEACON_PASSAGE, ID_GYRO_YAW, ID_VEHICLE_SPEED_PULSE, Message, RawFrame,
    decode_frame,
};

mod car_common;
use car_common::{CANFD_CAR_TOML, HYUNDAI_CANFD_DBC_LINES};

const BIN: &str = env!("CARGO_BIN_EXE_beacon-dr");
/// The checks integration.sh runs; each must print at least one PASS line and no FAIL line
/// (check 7 only where the RAV4 pack is present).
const CHECKS: [u32; 8] = [1, 2, 3, 4, 5, 6, 7, 8];
/// The check that plays the RAV4 recording.
const RAV4_CHECK: u32 = 7;
/// The VM is killed after this long (the checks take about 6 minutes under TCG).
const VM_TIMEOUT_S: u32 = 660;
/// The comma2k19 RAV4 pack (see its README), and the files of it check 7 uses.
const PACK: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../shared/realdata/comma2k19-rav4"
);
const PACK_LOG: &str = "rav4-seg40.log";
const PACK_TRUTH: &str = "truth.csv";
/// The DBC the preset names (by file name, relative to the configuration).
const DBC_NAME: &str = "toyota_new_mc_pt_generated.dbc";

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn script(name: &str) -> PathBuf {
    repo().join("vcan-scripts").join(name)
}

/// Fails (never skips) with the runner's own explanation when neither vcan nor the VM is here.
fn require_a_can_bus() {
    let out = Command::new("bash")
        .arg(script("run-in-vm.sh"))
        .arg("--check")
        .output()
        .expect("bash runs vcan-scripts/run-in-vm.sh");
    assert!(
        out.status.success(),
        "no CAN bus to test on: this host has no vcan and the VM prerequisites are missing.\n\
         Run tools/install-test-deps.sh (as root) first.\nrun-in-vm.sh --check said:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A fresh directory under cargo's per-target scratch space, kept after the run.
fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    if dir.exists() {
        std::fs::remove_dir_all(&dir).expect("clear the previous run's scratch directory");
    }
    std::fs::create_dir_all(&dir).expect("create the scratch directory");
    dir
}

/// `beacon-dr simulate` of the test course into `dir`; returns the directory holding only
/// `input.log` (all the VM needs of it).
fn simulated_drive(dir: &Path) -> PathBuf {
    let sim = dir.join("simulated");
    let out = Command::new(BIN)
        .args(["simulate", "--scenario", "test-course", "--out"])
        .arg(&sim)
        .env("NO_COLOR", "1")
        .output()
        .expect("run beacon-dr simulate");
    assert!(
        out.status.success(),
        "beacon-dr simulate failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let data = dir.join("data");
    std::fs::create_dir_all(&data).unwrap();
    std::fs::copy(sim.join("input.log"), data.join("input.log")).expect("simulate wrote input.log");
    data
}

/// Check 7's input in `data/rav4/` (the VM gets `data` whole): `drive.log`, the pack's log
/// with virtual beacons every 200 m merged into its can1 by `beacon-dr beacons add`;
/// `vehicle.toml`, the preset as it is; and the DBC it names, beside it. `false` (and a
/// line saying so) where the pack is absent.
fn rav4_drive(data: &Path) -> bool {
    let pack = Path::new(PACK);
    let files = [PACK_LOG, PACK_TRUTH, DBC_NAME];
    if !files.iter().all(|f| pack.join(f).is_file()) {
        eprintln!(
            "SKIPPED check {RAV4_CHECK} (the RAV4 drive on vcan0 + vcan1): the comma2k19 RAV4 pack \
             is not at {PACK} (../shared/realdata/ from the repository root)"
        );
        return false;
    }
    let dir = data.join("rav4");
    std::fs::create_dir_all(&dir).unwrap();
    let out = Command::new(BIN)
        .args(["beacons", "add", "--truth"])
        .arg(pack.join(PACK_TRUTH))
        .args(["--every", "200", "--interface", "can1"])
        .arg(pack.join(PACK_LOG))
        .arg("-o")
        .arg(dir.join("drive.log"))
        .env("NO_COLOR", "1")
        .output()
        .expect("run beacon-dr beacons add");
    assert!(
        out.status.success(),
        "beacon-dr beacons add failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    print!("{}", String::from_utf8_lossy(&out.stderr));
    std::fs::copy(
        repo().join("config/vehicles/toyota-rav4-2018.toml"),
        dir.join("vehicle.toml"),
    )
    .expect("copy the preset");
    std::fs::copy(pack.join(DBC_NAME), dir.join(DBC_NAME)).expect("copy the pack's DBC");
    true
}

/// Check 8's input in `data/canfd/`: the simulated drive from 30 s to 90 s as a car that
/// sends CAN FD frames would carry it, on two buses. On can0 the car's frames in the layout
/// of opendbc's `hyundai_canfd.dbc` ([`HYUNDAI_CANFD_DBC_LINES`]): each GYRO_YAW becomes an
/// IMU_01_10ms (32 bytes) with the nominal yaw rate, each VEHICLE_SPEED_PULSE a
/// WHEEL_SPEEDS (24 bytes) with the speed since the previous pulse frame and a
/// GEAR_SHIFTER (16 bytes, id 0x130 as the contract's BEACON_INFO) with D or R. On can1
/// the beacon receiver's frames as they are. `vehicle.toml` maps it ([`CANFD_CAR_TOML`],
/// beacons on can1) and `hyundai_canfd.dbc` is beside it.
fn canfd_drive(data: &Path) {
    const FROM_US: i64 = 30_000_000;
    const TO_US: i64 = 90_000_000;
    let defaults = beacon_dr::config::Config::default();
    let (gyro, dpp) = (defaults.gyro, defaults.vehicle.distance_per_pulse_m);
    let dir = data.join("canfd");
    std::fs::create_dir_all(&dir).unwrap();
    let log = std::fs::read(data.join("input.log")).expect("the simulated drive");
    let mut out = Vec::new();
    let mut t0 = None;
    let mut last_pulse: Option<(i64, u16)> = None;
    for item in Reader::new(&log[..]) {
        let f = item.expect("simulate writes clean logs");
        let t = f.t_us - *t0.get_or_insert(f.t_us);
        if !(FROM_US..TO_US).contains(&t) {
            continue;
        }
        let mut car_frames = Vec::new();
        match (f.frame.id, decode_frame(&f.frame)) {
            (ID_GYRO_YAW, Ok(Message::GyroYaw(g))) => {
                let dps = (g.rate_voltage_mv - gyro.zero_point_mv) / gyro.sensitivity_mv_per_dps;
                let raw = ((dps + 163.84) / 0.005).round().clamp(0.0, 65534.0) as u16;
                let mut imu = [0u8; 32];
                imu[8..10].copy_from_slice(&raw.to_le_bytes());
                car_frames.push(RawFrame::fd(0x04A, &imu));
            }
            (ID_VEHICLE_SPEED_PULSE, Ok(Message::VehicleSpeedPulse(p))) => {
                let kmh = match last_pulse {
                    Some((tp, c)) if f.t_us > tp => {
                        f64::from(p.pulse_count.wrapping_sub(c)) * dpp * 3.6e6
                            / (f.t_us - tp) as f64
                    }
                    _ => 0.0,
                };
                last_pulse = Some((f.t_us, p.pulse_count));
                let raw = (kmh / 0.03125).round().min(16383.0) as u16;
                let mut wheels = [0u8; 24];
                wheels[12..14].copy_from_slice(&raw.to_le_bytes());
                wheels[14..16].copy_from_slice(&raw.to_le_bytes());
                car_frames.push(RawFrame::fd(0x0A0, &wheels));
                let mut gear = [0u8; 16];
                gear[8] = if p.reverse { 7 } else { 5 };
                car_frames.push(RawFrame::fd(0x130, &gear));
            }
            (ID_BEACON_INFO | ID_BEACON_PASSAGE, _) => {
                format_line(&mut out, f.t_us, b"can1", &f.frame)
            }
            _ => {}
        }
        for c in car_frames {
            format_line(&mut out, f.t_us, b"can0", &c);
        }
    }
    std::fs::write(dir.join("drive.log"), out).unwrap();
    std::fs::write(dir.join("hyundai_canfd.dbc"), HYUNDAI_CANFD_DBC_LINES).unwrap();
    std::fs::write(
        dir.join("vehicle.toml"),
        format!("{CANFD_CAR_TOML}\n[beacon_bus]\ninterface = \"can1\"\n"),
    )
    .unwrap();
}

/// The `PASS: check N: ...` / `FAIL: check N: ...` lines of integration.sh, as (N, passed, line).
fn verdicts(stdout: &str) -> Vec<(u32, bool, String)> {
    stdout
        .lines()
        .filter_map(|l| {
            let (passed, rest) = if let Some(r) = l.strip_prefix("PASS: check ") {
                (true, r)
            } else if let Some(r) = l.strip_prefix("FAIL: check ") {
                (false, r)
            } else {
                return None;
            };
            let n = rest.split(':').next()?.trim().parse().ok()?;
            Some((n, passed, l.to_string()))
        })
        .collect()
}

#[test]
fn the_gateway_passes_the_five_checks_of_issue_4_on_a_real_vcan_bus() {
    require_a_can_bus();
    let dir = scratch("vcan_gateway");
    let data = simulated_drive(&dir);
    let rav4 = rav4_drive(&data);
    canfd_drive(&data);
    let artifacts = dir.join("out");

    let out = Command::new("bash")
        .arg(script("run-in-vm.sh"))
        .args(["--timeout", &VM_TIMEOUT_S.to_string()])
        .arg("--copy")
        .arg(BIN)
        .arg("--copy")
        .arg(script("integration.sh"))
        .arg("--copy")
        .arg(&data)
        .arg("--out")
        .arg(&artifacts)
        .arg("--console")
        .arg(dir.join("vm-console.log"))
        .args(["--", "bash", "integration.sh", "--data", "data"])
        .output()
        .expect("run vcan-scripts/run-in-vm.sh");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    // Shown by `cargo test -- --nocapture`, and always when the test fails.
    println!("{stdout}");
    eprintln!("{stderr}");
    let where_ = format!(
        "(captures and gateway logs: {}/integration)",
        artifacts.display()
    );

    let code = out.status.code();
    assert_ne!(
        code,
        Some(125),
        "the VM runner failed before the checks ran (see its ERROR above; missing prerequisites: \
         run tools/install-test-deps.sh)"
    );
    assert_ne!(
        code,
        Some(124),
        "the VM ran longer than {VM_TIMEOUT_S} s and was killed {where_}"
    );

    let verdicts = verdicts(&stdout);
    let failed: Vec<&str> = verdicts
        .iter()
        .filter(|(_, ok, _)| !ok)
        .map(|(_, _, l)| l.as_str())
        .collect();
    assert!(
        failed.is_empty(),
        "failed checks {where_}:\n{}",
        failed.join("\n")
    );
    for n in CHECKS.into_iter().filter(|&n| rav4 || n != RAV4_CHECK) {
        assert!(
            verdicts.iter().any(|(m, ok, _)| *m == n && *ok),
            "check {n} printed no PASS line {where_}"
        );
    }
    assert!(
        stdout.contains("integration: ") && stdout.contains(" passed, 0 failed"),
        "integration.sh printed no closing count {where_}"
    );
    assert_eq!(
        code,
        Some(0),
        "integration.sh exited with {code:?} {where_}"
    );
}

#[test]
fn verdict_lines_are_read_by_check_number() {
    let v = verdicts(
        "info: x\nPASS: check 1: live == replay\nFAIL: check 4: kill -9: bad\nPASS: check 4: ok\nPASS: checker\n",
    );
    assert_eq!(
        v.iter().map(|(n, ok, _)| (*n, *ok)).collect::<Vec<_>>(),
        vec![(1, true), (4, false), (4, true)]
    );
}
