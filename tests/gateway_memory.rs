//! The live loop runs 10^6 frames (a 1.9 h drive, streamed) on the in-memory bus in virtual
//! time with flat memory: RSS after 10^6 frames within 1 MB of RSS after 10^5. In its own
//! test binary, so that no other test's allocations move the process's RSS.
use beacon_dr::config::Config;
use beacon_dr::gateway::GatewayConfig;
use beacon_dr::gateway::live::{self, InterfacePlan, LiveSetup};
use beacon_dr::gateway::membus::MemBus;
use beacon_dr::gateway::port::TokioWallClock;
use beacon_dr::sim::day::DayDrive;
use std::time::{Duration, UNIX_EPOCH};
use tokio::time::Instant;

fn rss_kb() -> i64 {
    let s = std::fs::read_to_string("/proc/self/status").unwrap();
    s.lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap()
}

#[tokio::test(start_paused = true)]
async fn a_million_frames_through_the_live_loop_with_flat_memory() {
    const N: u64 = 1_000_000;
    let drive = DayDrive::new(2.0, 8, 2400);
    let dir = tempfile::tempdir().unwrap();
    let bus = MemBus::new();
    bus.set_record(false);
    bus.add_can("can0");
    let mut frames = drive.peekable();
    let t0 = frames.peek().unwrap().t_us;
    let start = Instant::now();
    let wall = TokioWallClock {
        base: UNIX_EPOCH + Duration::from_micros(t0 as u64),
        at: start,
    };
    let setup = LiveSetup {
        config: Config::default(),
        gateway: GatewayConfig {
            state_dir: dir.path().to_path_buf(),
            ..GatewayConfig::default()
        },
        plan: InterfacePlan::single("can0", false),
        vehicle: None,
        nmea: None,
    };
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let svc = live::run(bus.clone(), wall, setup, async {
        let _ = rx.await;
    });
    let driver = async {
        let mut rss = (0, 0);
        for (n, f) in frames.by_ref().take(N as usize).enumerate() {
            tokio::time::sleep_until(start + Duration::from_micros((f.t_us - t0) as u64)).await;
            bus.deliver(
                "can0",
                f.frame,
                Some(UNIX_EPOCH + Duration::from_micros(f.t_us as u64)),
            );
            if n as u64 == N / 10 {
                rss.0 = rss_kb();
            }
        }
        tokio::time::sleep(Duration::from_millis(1)).await;
        rss.1 = rss_kb();
        let _ = tx.send(());
        rss
    };
    let (report, (at_1e5, at_1e6)) = tokio::join!(svc, driver);
    let report = report.unwrap();
    eprintln!(
        "live loop: {} frames received, {} sent, {} fixes; RSS {at_1e5} kB after 10^5 frames, {at_1e6} kB after 10^6 ({:+} kB)",
        report.io.received,
        report.io.sent,
        report.stats.fixes,
        at_1e6 - at_1e5
    );
    assert_eq!(report.io.received, N);
    assert!(report.stats.fixes > 10, "{:?}", report.stats);
    assert!(
        at_1e6 - at_1e5 <= 1024,
        "memory grew by {} kB",
        at_1e6 - at_1e5
    );
}
