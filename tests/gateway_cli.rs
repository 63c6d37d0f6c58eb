//! `beacon-dr run` on a host without CAN: the command line, the `[gateway]` keys, the log
//! lines the integration tests parse, and the process around the loop (signals, state
//! restore and save, exit code) with an interface that does not exist (it keeps retrying).
use beacon_dr::gateway::diag::{
    IoCounters, RejectCounts, ResourceUsage, RxAges, reject_summary, summary_line,
};
use beacon_dr::gateway::persist::{Loaded, StateStore};
use beacon_dr::gateway::{GatewayConfig, RunArgs, ServiceConfig, parse_interface_name};
use beacon_dr::node::{NodeStats, PersistedState};
use clap::Parser;
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

#[derive(Parser)]
struct Cli {
    #[command(flatten)]
    run: RunArgs,
}

#[test]
fn run_takes_the_interface_and_optional_config_and_state_dir() {
    let cli = Cli::try_parse_from(["run", "--can", "vcan0"]).unwrap();
    assert_eq!(cli.run.can, "vcan0");
    assert!(cli.run.config.is_none() && cli.run.state_dir.is_none());
    let cli = Cli::try_parse_from([
        "run",
        "--can",
        "can1",
        "--config",
        "/etc/beacon-dr/beacon-dr.toml",
        "--state-dir",
        "/tmp/s",
    ])
    .unwrap();
    assert_eq!(cli.run.can, "can1");
    assert_eq!(
        cli.run.config.unwrap().to_str(),
        Some("/etc/beacon-dr/beacon-dr.toml")
    );
    assert_eq!(cli.run.state_dir.unwrap().to_str(), Some("/tmp/s"));
    assert!(Cli::try_parse_from(["run"]).is_err(), "--can is required");
    assert!(Cli::try_parse_from(["run", "--can", "a/b"]).is_err());
}

#[test]
fn interface_names_follow_the_kernel_rules() {
    for ok in ["can0", "vcan0", "slcan12", "a", "fifteen_chars_x"] {
        assert_eq!(parse_interface_name(ok).as_deref(), Ok(ok));
    }
    for bad in [
        "",
        ".",
        "..",
        "can/0",
        "can 0",
        "can0:1",
        "sixteen_chars_xx",
    ] {
        assert!(parse_interface_name(bad).is_err(), "{bad:?}");
    }
}

#[test]
fn gateway_keys_have_defaults_and_unknown_keys_are_rejected() {
    let d = GatewayConfig::default();
    assert_eq!(d.state_dir.to_str(), Some("/var/lib/beacon-dr"));
    assert_eq!(
        (
            d.persist_interval_s,
            d.reject_log_interval_s,
            d.receive_all_ids,
            d.output_delay_ms
        ),
        (30, 10, false, 100)
    );
    let c = ServiceConfig::from_toml_str(
        "[gateway]\nstate_dir = \"/tmp/x\"\npersist_interval_s = 5\nreject_log_interval_s = 0\nreceive_all_ids = true\noutput_delay_ms = 5\n",
        "t",
    )
    .unwrap();
    assert_eq!(c.gateway.state_dir.to_str(), Some("/tmp/x"));
    assert_eq!(
        (
            c.gateway.persist_interval_s,
            c.gateway.reject_log_interval_s
        ),
        (5, 0)
    );
    assert!(c.gateway.receive_all_ids);
    assert_eq!(c.gateway.output_delay_ms, 5);
    assert!(ServiceConfig::from_toml_str("[gateway]\nstate_dri = \"/tmp\"\n", "t").is_err());
}

fn parse_summary(line: &str) -> Vec<(String, String)> {
    let rest = &line[line.find("summary: ").expect("summary line") + "summary: ".len()..];
    rest.split_whitespace()
        .map(|kv| {
            let (k, v) = kv.split_once('=').expect("key=value");
            (k.to_string(), v.to_string())
        })
        .collect()
}

#[test]
fn the_exit_summary_has_the_fixed_keys_in_order() {
    let stats = NodeStats {
        received: 100,
        accepted: 90,
        unknown_id: 1,
        crc_errors: 2,
        dlc_errors: 3,
        range_errors: 4,
        counter_gaps: 5,
        lost_frames: 6,
        accepted_by_input: [40, 45, 3, 2],
        tx_dropped: 7,
        ..NodeStats::default()
    };
    let io = IoCounters {
        received: 101,
        sent: 55,
        tx_dropped: 7,
    };
    let usage = ResourceUsage {
        cpu_s: 1.25,
        user_s: 1.0,
        sys_s: 0.25,
        max_rss_kb: 4321,
    };
    let kv = parse_summary(&summary_line(&stats, &io, &usage));
    let keys: Vec<&str> = kv.iter().map(|(k, _)| k.as_str()).collect();
    assert_eq!(
        keys,
        [
            "received",
            "accepted",
            "unknown_id",
            "crc",
            "dlc",
            "range",
            "counter_gaps",
            "lost",
            "speed",
            "gyro",
            "info",
            "passage",
            "sent",
            "tx_dropped",
            "cpu_s",
            "max_rss_kb"
        ]
    );
    let m: BTreeMap<_, _> = kv.into_iter().collect();
    let want = [
        ("received", "101"),
        ("accepted", "90"),
        ("unknown_id", "1"),
        ("crc", "2"),
        ("dlc", "3"),
        ("range", "4"),
        ("counter_gaps", "5"),
        ("lost", "6"),
        ("speed", "40"),
        ("gyro", "45"),
        ("info", "3"),
        ("passage", "2"),
        ("sent", "55"),
        ("tx_dropped", "7"),
        ("cpu_s", "1.250"),
        ("max_rss_kb", "4321"),
    ];
    for (k, v) in want {
        assert_eq!(m[k], v, "{k}");
    }
}

#[test]
fn rejected_frames_are_summarised_by_kind_only_when_they_grew() {
    let before = RejectCounts {
        crc: 4,
        dlc: 1,
        ..RejectCounts::default()
    };
    assert_eq!(reject_summary(&before, &before, 10), None);
    let after = RejectCounts {
        crc: 7,
        dlc: 1,
        unknown_id: 2,
        tx_dropped: 5,
        ..before
    };
    assert_eq!(
        reject_summary(&before, &after, 10).as_deref(),
        Some("rejected in the last 10 s: unknown_id=2 crc=3 tx_dropped=5")
    );
}

#[test]
fn receive_ages_are_summarised_with_the_late_ones_counted() {
    let mut a = RxAges::default();
    assert_eq!(a.line(), None);
    for age in [500, 1_500, 120_000, 1_000] {
        a.record(age, 100_000);
    }
    assert_eq!(
        a.line().as_deref(),
        Some("latency: rx_age n=4 mean_us=30750 max_us=120000 late=1")
    );
}

#[test]
fn resource_usage_is_measured() {
    let burn: u64 = (0..3_000_000u64).fold(0, |a, b| a.wrapping_mul(31).wrapping_add(b));
    assert_ne!(burn, 1);
    let u = ResourceUsage::now();
    assert!(u.cpu_s > 0.0 && u.max_rss_kb > 1000, "{u:?}");
    assert!((u.user_s + u.sys_s - u.cpu_s).abs() < 1e-9);
    assert!(
        u.line().starts_with("resources: cpu_user_s="),
        "{}",
        u.line()
    );
}

/// The service binary with its stderr lines delivered through a channel.
struct Service {
    child: Child,
    lines: mpsc::Receiver<String>,
    seen: Vec<String>,
}

impl Service {
    fn start(args: &[&str]) -> Service {
        let mut child = Command::new(env!("CARGO_BIN_EXE_beacon-dr"))
            .args(args)
            .env("RUST_LOG", "info")
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let stderr = child.stderr.take().unwrap();
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Service {
            child,
            lines,
            seen: Vec::new(),
        }
    }

    fn wait_for(&mut self, needle: &str) -> String {
        let end = Instant::now() + Duration::from_secs(20);
        while let Ok(line) = self
            .lines
            .recv_timeout(end.saturating_duration_since(Instant::now()))
        {
            self.seen.push(line.clone());
            if line.contains(needle) {
                return line;
            }
        }
        panic!("no line with {needle:?}; got:\n{}", self.seen.join("\n"));
    }

    /// Send `sig`, return (exit code, seconds until exit).
    fn signal_and_wait(&mut self, sig: i32) -> (Option<i32>, f64) {
        let t0 = Instant::now();
        // SAFETY: plain kill(2) on our own child's pid.
        assert_eq!(unsafe { libc::kill(self.child.id() as i32, sig) }, 0);
        let status = self.child.wait().unwrap();
        (status.code(), t0.elapsed().as_secs_f64())
    }
}

/// `run` on a host without CAN support exits at once with 69 and says what to load; on a
/// host with CAN a missing interface is waited for instead (issue 8 item 4). The other
/// permanent errors (not a CAN interface: 68, permission: 77) are tested through the
/// in-memory bus (`tests/gateway_live.rs`) and, for `lo`, on the VM's kernel.
#[test]
fn without_can_support_run_exits_69_and_names_the_modules() {
    let dir = tempfile::tempdir().unwrap();
    let state = dir.path().join("state");
    let mut svc = Service::start(&[
        "run",
        "--can",
        "bdrnone9",
        "--state-dir",
        state.to_str().unwrap(),
    ]);
    let can_in_kernel = std::path::Path::new("/proc/net/can").exists();
    if can_in_kernel {
        svc.wait_for("interface bdrnone9 not available");
        let (code, _) = svc.signal_and_wait(libc::SIGTERM);
        assert_eq!(code, Some(0));
        return;
    }
    let line = svc.wait_for("no CAN support");
    assert!(
        line.contains("ERROR") && line.contains("modprobe can can_raw"),
        "{line}"
    );
    assert!(line.contains("vcan"), "{line}");
    let status = svc.child.wait().unwrap();
    assert_eq!(
        status.code(),
        Some(69),
        "EAFNOSUPPORT is permanent: exit 69"
    );
    assert!(
        !state.exists(),
        "a service that never started leaves no state directory behind"
    );
}

/// A state directory that cannot be one is a configuration error, said before the bus is
/// opened: the service used to warn once and run on without ever saving its calibration.
#[test]
fn a_state_dir_that_is_a_file_or_empty_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("not-a-dir");
    std::fs::write(&file, b"x").unwrap();
    let cfg = dir.path().join("empty.toml");
    std::fs::write(&cfg, "[gateway]\nstate_dir = \"\"\n").unwrap();
    for (args, says) in [
        (
            vec![
                "run",
                "--can",
                "vcan0",
                "--state-dir",
                file.to_str().unwrap(),
            ],
            "is not a directory",
        ),
        // in the file, the configuration's own check says so, for every command
        (
            vec!["run", "--can", "vcan0", "--config", cfg.to_str().unwrap()],
            "[gateway] state_dir = \"\": allowed a directory name",
        ),
        (
            vec!["replay", "--config", cfg.to_str().unwrap(), "-", "-o", "-"],
            "[gateway] state_dir = \"\": allowed a directory name",
        ),
    ] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_beacon-dr"))
            .args(&args)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {stderr}");
        assert!(stderr.contains(says), "{args:?}: {stderr}");
        assert_eq!(std::fs::read(&file).unwrap(), b"x");
    }
    // `run --state-dir` stands in for the file's: the empty one in the file does not matter
    // (checked on the configuration `run` loads: the service itself would start here)
    let ok = dir.path().join("state");
    let loaded = beacon_dr::gateway::ServiceConfig::load_with(Some(&cfg), Some(&ok)).unwrap();
    assert_eq!(loaded.gateway.state_dir, ok);
    assert!(beacon_dr::gateway::ServiceConfig::load(Some(&cfg)).is_err());
}

fn saved(store: &StateStore) -> PersistedState {
    match store.load().unwrap() {
        Loaded::Restored(s) => s,
        other => panic!("state.json did not load: {other:?}"),
    }
}

#[test]
fn sigterm_saves_the_state_prints_the_summary_and_exits_0_within_a_second() {
    let dir = tempfile::tempdir().unwrap();
    let state_dir = dir.path().join("state");
    let mut svc = Service::start(&[
        "run",
        "--test-bus",
        "--can",
        "bdrnone0",
        "--state-dir",
        state_dir.to_str().unwrap(),
    ]);
    svc.wait_for("starting on interface bdrnone0");
    std::thread::sleep(Duration::from_millis(300)); // a few reopen attempts
    let (code, secs) = svc.signal_and_wait(libc::SIGTERM);
    assert_eq!(code, Some(0));
    assert!(secs < 1.0, "exit took {secs} s");
    let summary = svc.wait_for("summary: ");
    let keys: Vec<String> = parse_summary(&summary)
        .into_iter()
        .map(|(k, _)| k)
        .collect();
    assert_eq!(keys.first().map(String::as_str), Some("received"));
    assert_eq!(keys.last().map(String::as_str), Some("max_rss_kb"));
    saved(&StateStore::new(&state_dir));
}

#[test]
fn sigint_is_a_clean_shutdown_too() {
    let dir = tempfile::tempdir().unwrap();
    let mut svc = Service::start(&[
        "run",
        "--test-bus",
        "--can",
        "bdrnone1",
        "--state-dir",
        dir.path().to_str().unwrap(),
    ]);
    svc.wait_for("starting on interface");
    let (code, _) = svc.signal_and_wait(libc::SIGINT);
    assert_eq!(code, Some(0));
    svc.wait_for("summary: ");
}

#[test]
fn a_saved_state_is_restored_and_reported() {
    let dir = tempfile::tempdir().unwrap();
    let store = StateStore::new(dir.path());
    store.save(&PersistedState::default()).unwrap();
    let mut svc = Service::start(&[
        "run",
        "--test-bus",
        "--can",
        "bdrnone2",
        "--state-dir",
        dir.path().to_str().unwrap(),
    ]);
    let line = svc.wait_for("state restored from");
    assert!(line.contains(store.path().to_str().unwrap()), "{line}");
    assert_eq!(svc.signal_and_wait(libc::SIGTERM).0, Some(0));
    saved(&store);
}

#[test]
fn a_corrupt_state_file_is_reported_set_aside_and_replaced() {
    let dir = tempfile::tempdir().unwrap();
    let store = StateStore::new(dir.path());
    std::fs::write(
        store.path(),
        b"{\"format\":\"beacon-dr-state\",\"version\":1,\"crc32\":\"00000000\",\"sta",
    )
    .unwrap();
    let mut svc = Service::start(&[
        "run",
        "--test-bus",
        "--can",
        "bdrnone3",
        "--state-dir",
        dir.path().to_str().unwrap(),
    ]);
    let warn = svc.wait_for("unusable");
    assert!(warn.contains("WARN") && warn.contains("corrupt-"), "{warn}");
    svc.wait_for("starting on interface bdrnone3");
    assert_eq!(svc.signal_and_wait(libc::SIGTERM).0, Some(0));
    saved(&store);
    let aside = std::fs::read_dir(dir.path())
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .starts_with("state.json.corrupt-")
        })
        .count();
    assert_eq!(aside, 1);
}

#[test]
fn a_bad_configuration_is_an_error_not_a_default() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("bad.toml");
    std::fs::write(&cfg, "[gateway]\nstate_directory = \"/tmp\"\n").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_beacon-dr"))
        .args(["run", "--can", "vcan0", "--config", cfg.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("state_directory"));
}
