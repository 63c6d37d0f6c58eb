//! The live loop on an in-memory bus, in virtual time (no kernel CAN, no VM, seconds):
//! the same frames give the same outputs as replay, and link faults, ENOBUFS, a deleted
//! and re-created interface, permanent errors and shutdown behave as specified. The real
//! kernel is tested by `tests/vcan_gateway.rs` in the VM.
use beacon_dr::candump::LogFrame;
use beacon_dr::config::Config;
use beacon_dr::frames::{ID_DR_POSITION, ID_DR_STATUS, RawFrame};
use beacon_dr::gateway::GatewayConfig;
use beacon_dr::gateway::live::{self, Fatal, InterfacePlan, LiveReport, LiveSetup};
use beacon_dr::gateway::membus::{MemBus, TxMode};
use beacon_dr::gateway::persist::{Loaded, StateStore};
use beacon_dr::gateway::port::{Filter, TokioWallClock};
use beacon_dr::gateway::replay::run_frames;
use beacon_dr::gateway::socket::INPUT_IDS;
use beacon_dr::node::Node;
use std::time::{Duration, SystemTime, UNIX_EPOCH};
use tokio::time::Instant;

mod log_common;
use log_common::Logs;

/// The test course from 30 s to 30 s + `secs` (the end of the first stop, then the first fix).
fn drive(secs: f64) -> Vec<LogFrame> {
    let sc = beacon_dr::sim::scenarios::by_name("test-course").unwrap();
    let run = beacon_dr::sim::simulate(&sc, sc.default_seed);
    let t0 = run.t0_us + 30_000_000;
    let t1 = t0 + (secs * 1e6) as i64;
    run.frames
        .into_iter()
        .filter(|f| f.t_us >= t0 && f.t_us < t1)
        .collect()
}

fn gateway(dir: &std::path::Path) -> GatewayConfig {
    GatewayConfig {
        state_dir: dir.to_path_buf(),
        persist_interval_s: 0,
        ..GatewayConfig::default()
    }
}

fn setup(dir: &std::path::Path, plan: InterfacePlan) -> LiveSetup {
    LiveSetup {
        config: Config::default(),
        gateway: gateway(dir),
        plan,
        vehicle: None,
        nmea: None,
    }
}

fn stamp(t_us: i64) -> SystemTime {
    UNIX_EPOCH + Duration::from_micros(t_us as u64)
}

/// The virtual instant of log time `t_us`, the wall clock reading `t0_us` at `start`.
fn at(start: Instant, t0_us: i64, t_us: i64) -> Instant {
    start + Duration::from_micros((t_us - t0_us) as u64)
}

/// Runs the service on `bus` while `script` plays; `script` ends the run by returning.
async fn serve<F: std::future::Future<Output = ()>>(
    bus: &MemBus,
    t0_us: i64,
    setup: LiveSetup,
    script: impl FnOnce(Instant) -> F,
) -> Result<LiveReport, Fatal> {
    let start = Instant::now();
    let wall = TokioWallClock {
        base: stamp(t0_us),
        at: start,
    };
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let svc = live::run(bus.clone(), wall, setup, async {
        let _ = rx.await;
    });
    let driver = async {
        script(start).await;
        // let the loop read what was delivered last before it is told to stop
        tokio::time::sleep(Duration::from_millis(1)).await;
        let _ = tx.send(());
    };
    let (report, ()) = tokio::join!(svc, driver);
    report
}

/// Plays `frames` on `iface` at their log times (each stamped with it by the "kernel").
async fn play(bus: &MemBus, iface: &str, frames: &[LogFrame], start: Instant, t0_us: i64) {
    for f in frames {
        tokio::time::sleep_until(at(start, t0_us, f.t_us)).await;
        bus.deliver(iface, f.frame, Some(stamp(f.t_us)));
    }
}

fn replay(frames: &[LogFrame]) -> Vec<RawFrame> {
    let mut node = Node::new(&Config::default());
    let mut out = Vec::new();
    run_frames(&mut node, frames.iter().copied(), |_, f| out.push(*f));
    out
}

fn sent(bus: &MemBus, iface: &str) -> Vec<RawFrame> {
    bus.sent(iface).into_iter().map(|(_, f)| f).collect()
}

#[tokio::test(start_paused = true)]
async fn live_outputs_are_replays_outputs_for_the_same_frames() {
    let frames = drive(40.0);
    let t0 = frames[0].t_us;
    let dir = tempfile::tempdir().unwrap();
    let bus = MemBus::new();
    bus.add_can("can0");
    let report = serve(
        &bus,
        t0,
        setup(dir.path(), InterfacePlan::single("can0", false)),
        |start| {
            let (bus, frames) = (bus.clone(), frames.clone());
            async move {
                play(&bus, "can0", &frames, start, t0).await;
                // the last outputs are due within a period; the timer writes them after 100 ms
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
        },
    )
    .await
    .unwrap();

    let want = replay(&frames);
    let got = sent(&bus, "can0");
    assert!(
        want.len() > 500,
        "a 40 s drive gives hundreds of outputs: {}",
        want.len()
    );
    assert_eq!(report.io.received, frames.len() as u64);
    assert_eq!(report.io.tx_dropped, 0);
    assert!(report.stats.fixes >= 1, "the drive has a beacon fix");
    assert_eq!(&got[..want.len()], &want[..], "live and replay differ");
    assert!(
        got.len() - want.len() <= 8,
        "after the last frame at most one timer epoch: {}",
        got.len() - want.len()
    );
}

#[tokio::test(start_paused = true)]
async fn enobufs_drops_and_counts_the_outputs_and_never_the_inputs() {
    let frames = drive(20.0);
    let t0 = frames[0].t_us;
    let dir = tempfile::tempdir().unwrap();
    let bus = MemBus::new();
    bus.add_can("can0");
    let report = serve(
        &bus,
        t0,
        setup(dir.path(), InterfacePlan::single("can0", false)),
        |start| {
            let bus = bus.clone();
            async move {
                let (a, rest) = frames.split_at(frames.len() / 3);
                let (b, c) = rest.split_at(rest.len() / 2);
                play(&bus, "can0", a, start, t0).await;
                bus.set_tx_mode("can0", TxMode::QueueFull);
                play(&bus, "can0", b, start, t0).await;
                bus.set_tx_mode("can0", TxMode::Accept);
                play(&bus, "can0", c, start, t0).await;
            }
        },
    )
    .await
    .unwrap();
    let want = replay(&drive(20.0));
    let (taken, refused) = bus.send_counts("can0");
    assert_eq!(
        report.io.received,
        drive(20.0).len() as u64,
        "every input frame read"
    );
    assert!(refused > 50, "a third of the drive refused: {refused}");
    assert_eq!(report.io.tx_dropped, refused);
    assert_eq!(report.stats.tx_dropped, refused);
    assert_eq!(report.io.sent, taken);
    // what went out is replay's outputs less the refused ones, in order
    let got = sent(&bus, "can0");
    let mut it = want.iter();
    assert!(
        got.iter().all(|g| it.any(|w| w == g)),
        "sent frames are a subsequence of replay's"
    );
    assert_eq!(bus.opens(), 1, "ENOBUFS does not reopen the socket");
}

#[tokio::test(start_paused = true)]
async fn link_down_then_up_reopens_and_resumes() {
    let frames = drive(20.0);
    let t0 = frames[0].t_us;
    let dir = tempfile::tempdir().unwrap();
    let bus = MemBus::new();
    bus.add_can("can0");
    let (logs, _g) = Logs::capture();
    let half = frames.len() / 2;
    let report = serve(
        &bus,
        t0,
        setup(dir.path(), InterfacePlan::single("can0", false)),
        |start| {
            let bus = bus.clone();
            let frames = frames.clone();
            async move {
                play(&bus, "can0", &frames[..half], start, t0).await;
                tokio::time::sleep(Duration::from_millis(1)).await;
                bus.set_up("can0", false);
                // frames on a downed link are lost; the service retries opening meanwhile
                tokio::time::sleep(Duration::from_secs(2)).await;
                bus.set_up("can0", true);
                // reopened within the backoff's cap (5 s); frames before that have no socket
                tokio::time::sleep(Duration::from_secs(5)).await;
                assert_eq!(bus.open_sockets("can0"), 1);
                let later: Vec<LogFrame> = frames[half..]
                    .iter()
                    .map(|f| LogFrame {
                        t_us: f.t_us + 7_000_000,
                        ..*f
                    })
                    .collect();
                play(&bus, "can0", &later, start, t0).await;
            }
        },
    )
    .await
    .unwrap();
    let text = logs.text();
    assert!(text.contains("interface can0 down, retrying"), "{text}");
    assert!(text.contains("interface can0 back"), "{text}");
    assert_eq!(bus.opens(), 2);
    assert_eq!(report.io.received, frames.len() as u64);
    let after_up = bus
        .sent("can0")
        .iter()
        .filter(|(t, f)| f.id == ID_DR_POSITION && *t > Instant::now() - Duration::from_secs(5))
        .count();
    assert!(
        after_up > 20,
        "DR_POSITION flows again after the link is up: {after_up}"
    );
}

#[tokio::test(start_paused = true)]
async fn a_deleted_and_recreated_interface_is_waited_for_and_reopened() {
    let frames = drive(10.0);
    let t0 = frames[0].t_us;
    let dir = tempfile::tempdir().unwrap();
    let bus = MemBus::new();
    bus.add_can("vcan0");
    let (logs, _g) = Logs::capture();
    let report = serve(
        &bus,
        t0,
        setup(dir.path(), InterfacePlan::single("vcan0", false)),
        |start| {
            let bus = bus.clone();
            async move {
                play(&bus, "vcan0", &frames, start, t0).await;
                bus.delete("vcan0");
                tokio::time::sleep(Duration::from_secs(25)).await;
                assert_eq!(bus.open_sockets("vcan0"), 0);
                bus.add_can("vcan0");
                tokio::time::sleep(Duration::from_secs(6)).await;
                assert_eq!(
                    bus.open_sockets("vcan0"),
                    1,
                    "reopened within the 5 s backoff cap"
                );
            }
        },
    )
    .await
    .unwrap();
    let text = logs.text();
    assert!(text.contains("interface vcan0 down, retrying"), "{text}");
    assert!(text.contains("still waiting for vcan0 (10 s)"), "{text}");
    assert!(text.contains("still waiting for vcan0 (20 s)"), "{text}");
    assert!(text.contains("interface vcan0 back"), "{text}");
    assert_eq!(report.opens, 2);
    assert!(
        report.io.tx_dropped > 0,
        "outputs while it was gone are dropped and counted"
    );
}

#[tokio::test(start_paused = true)]
async fn a_missing_interface_is_waited_for_with_a_periodic_line() {
    let dir = tempfile::tempdir().unwrap();
    let bus = MemBus::new();
    let (logs, _g) = Logs::capture();
    let report = serve(
        &bus,
        1_700_000_000_000_000,
        setup(dir.path(), InterfacePlan::single("can0", false)),
        |_| {
            let bus = bus.clone();
            async move {
                tokio::time::sleep(Duration::from_secs(31)).await;
                bus.add_can("can0");
                tokio::time::sleep(Duration::from_secs(6)).await;
            }
        },
    )
    .await
    .expect("a missing interface is not fatal");
    let text = logs.text();
    assert!(text.contains("interface can0 not available"), "{text}");
    for n in [10, 20, 30] {
        assert!(
            text.contains(&format!("still waiting for can0 ({n} s)")),
            "{n}: {text}"
        );
    }
    assert!(text.contains("listening on can0"), "{text}");
    assert_eq!(report.opens, 1);
}

async fn fatal_of(bus: MemBus, iface: &str) -> (Fatal, String) {
    let dir = tempfile::tempdir().unwrap();
    let (logs, _g) = Logs::capture();
    let wall = TokioWallClock {
        base: stamp(1_700_000_000_000_000),
        at: Instant::now(),
    };
    // no shutdown ever: the service must end by itself, at once (on the runtime's paused
    // clock an hour passes as soon as nothing else is waited for)
    let r = tokio::time::timeout(
        Duration::from_secs(3600),
        live::run(
            bus,
            wall,
            setup(dir.path(), InterfacePlan::single(iface, false)),
            std::future::pending::<()>(),
        ),
    )
    .await
    .expect("a permanent error ends the service, not an hour's wait");
    (
        r.expect_err("a permanent error ends the service"),
        logs.text(),
    )
}

#[tokio::test(start_paused = true)]
async fn permanent_errors_end_the_service_with_their_own_exit_code_and_advice() {
    let bus = MemBus::new();
    bus.add_can("can0");
    bus.set_no_can_support(true);
    let (f, text) = fatal_of(bus, "can0").await;
    assert_eq!(f.exit_code(), 69);
    assert!(
        f.message.contains("modprobe can can_raw") && f.message.contains("vcan"),
        "{}",
        f.message
    );
    assert!(
        text.contains("ERROR") && text.contains("no CAN support"),
        "{text}"
    );

    let bus = MemBus::new();
    bus.add_other("lo");
    let (f, _) = fatal_of(bus, "lo").await;
    assert_eq!(f.exit_code(), 68);
    assert!(
        f.message.contains("lo is not a CAN interface") && f.message.contains("ip -details link"),
        "{}",
        f.message
    );

    let bus = MemBus::new();
    bus.add_can("can0");
    bus.set_permission_denied(true);
    let (f, _) = fatal_of(bus, "can0").await;
    assert_eq!(f.exit_code(), 77);
    assert!(f.message.contains("not allowed"), "{}", f.message);
}

#[tokio::test(start_paused = true)]
async fn shutdown_saves_the_state_and_a_restart_restores_it() {
    let frames = drive(20.0);
    let t0 = frames[0].t_us;
    let dir = tempfile::tempdir().unwrap();
    let bus = MemBus::new();
    bus.add_can("can0");
    serve(
        &bus,
        t0,
        setup(dir.path(), InterfacePlan::single("can0", false)),
        |start| {
            let bus = bus.clone();
            let frames = frames.clone();
            async move { play(&bus, "can0", &frames, start, t0).await }
        },
    )
    .await
    .unwrap();
    let store = StateStore::new(dir.path());
    let Ok(Loaded::Restored(saved)) = store.load() else {
        panic!("no state saved at shutdown");
    };
    assert!(
        saved.zero_point_valid,
        "the stop before the clip measured the zero point: {saved:?}"
    );
    assert!(saved.position.is_some(), "the fix gave a position");

    let (logs, _g) = Logs::capture();
    serve(
        &bus,
        t0,
        setup(dir.path(), InterfacePlan::single("can0", false)),
        |_| async {
            tokio::time::sleep(Duration::from_millis(10)).await;
        },
    )
    .await
    .unwrap();
    assert!(
        logs.text().contains("state restored from"),
        "{}",
        logs.text()
    );
}

#[tokio::test(start_paused = true)]
async fn three_interfaces_each_filtered_outputs_only_on_the_output_bus() {
    let frames = drive(20.0);
    let t0 = frames[0].t_us;
    let dir = tempfile::tempdir().unwrap();
    let bus = MemBus::new();
    for i in ["can0", "can1", "can2"] {
        bus.add_can(i);
    }
    let speed_gyro = Filter::standard_ids([0x120, 0x121]);
    let beacons = Filter::standard_ids([0x130, 0x131]);
    let plan = InterfacePlan::from_roles(&[
        ("can0", true, false, false, speed_gyro),
        ("can1", false, true, false, beacons),
        ("can2", false, false, true, Filter::Nothing),
    ]);
    let report = serve(&bus, t0, setup(dir.path(), plan), |start| {
        let bus = bus.clone();
        let frames = frames.clone();
        async move {
            for f in &frames {
                tokio::time::sleep_until(at(start, t0, f.t_us)).await;
                let on = if f.frame.id >= 0x130 { "can1" } else { "can0" };
                bus.deliver(on, f.frame, Some(stamp(f.t_us)));
                // frames of one instant on two buses have no order the loop could know (it
                // reads the ready interfaces fairly, at random): let it read each frame
                // before the next arrives, as the log's order says
                tokio::task::yield_now().await;
                // a foreign frame on each input bus is filtered out by its socket
                assert_eq!(bus.deliver(on, RawFrame::classic(0x7DF, [0; 8]), None), 0);
                // contract ids of the other bus are not read here
                let other = if on == "can0" { "can1" } else { "can0" };
                assert_eq!(bus.deliver(other, f.frame, None), 0);
            }
        }
    })
    .await
    .unwrap();
    assert_eq!(report.io.received, frames.len() as u64);
    assert!(sent(&bus, "can0").is_empty() && sent(&bus, "can1").is_empty());
    let want = replay(&frames);
    let got = sent(&bus, "can2");
    assert_eq!(
        &got[..want.len()],
        &want[..],
        "three buses, the same estimate as one"
    );
    assert_eq!(bus.open_sockets("can2"), 0, "closed at exit");
    let _ = INPUT_IDS;
    let _ = ID_DR_STATUS;
}

#[test]
fn the_example_configuration_holds_the_service_defaults() {
    let text = include_str!("../config/beacon-dr.toml");
    let cfg =
        beacon_dr::gateway::ServiceConfig::from_toml_str(text, "config/beacon-dr.toml").unwrap();
    assert_eq!(cfg.gateway, GatewayConfig::default());
    assert_eq!(
        cfg.nmea,
        beacon_dr::gateway::nmea_server::NmeaConfig::default()
    );
    let on = beacon_dr::gateway::ServiceConfig::from_toml_str(
        "[nmea]\nlisten = \"127.0.0.1:10110\"\n",
        "x",
    )
    .unwrap();
    assert_eq!(on.nmea.listen.as_deref(), Some("127.0.0.1:10110"));
    for bad in [
        "[nmea]\nlisten = \"localhost\"\n",
        "[nmea]\nlisten = \"127.0.0.1:10110\"\nqueue_epochs = 0\n",
        "[nmea]\nlisten_on = \"127.0.0.1:1\"\n",
    ] {
        assert!(
            beacon_dr::gateway::ServiceConfig::from_toml_str(bad, "x").is_err(),
            "{bad}"
        );
    }
}

/// `[nmea] listen`: a client of the live service gets exactly the sentences that
/// `replay --nmea` writes for the same frames (both format the same output frames).
#[tokio::test(start_paused = true)]
async fn the_live_nmea_stream_is_replays_nmea_for_the_same_frames() {
    use std::io::Read;
    let frames = drive(20.0);
    let t0 = frames[0].t_us;
    let dir = tempfile::tempdir().unwrap();
    let bus = MemBus::new();
    bus.add_can("can0");
    let cfg = beacon_dr::gateway::nmea_server::NmeaConfig {
        listen: Some("127.0.0.1:0".into()),
        queue_epochs: 100_000,
        ..Default::default()
    };
    let server = beacon_dr::gateway::nmea_server::NmeaServer::bind(&cfg)
        .await
        .unwrap()
        .unwrap();
    let client = std::net::TcpStream::connect(server.local_addr()).unwrap();
    let reader = std::thread::spawn(move || {
        let mut text = String::new();
        let mut c = client;
        let _ = c.read_to_string(&mut text);
        text
    });
    let mut s = setup(dir.path(), InterfacePlan::single("can0", false));
    s.nmea = Some(server);
    let report = serve(&bus, t0, s, |start| {
        let (bus, frames) = (bus.clone(), frames.clone());
        async move {
            // the accept task takes the client before the drive starts
            tokio::task::yield_now().await;
            tokio::time::sleep(Duration::from_millis(1)).await;
            play(&bus, "can0", &frames, start, t0).await;
        }
    })
    .await
    .unwrap();
    // the server went with the loop: let the client's task see it and close the stream
    tokio::time::sleep(Duration::from_millis(10)).await;
    let text = reader.join().unwrap();
    // replay's NMEA for the same frames
    let mut node = Node::new(&Config::default());
    let mut fixes = beacon_dr::nmea::FixAssembler::new();
    let mut w = beacon_dr::nmea::SentenceWriter::new();
    let mut want = String::new();
    run_frames(&mut node, frames.iter().copied(), |t, f| {
        if let Some(fix) = fixes.observe(t, f) {
            want.push_str(w.epoch(&fix));
        }
    });
    assert_eq!(report.nmea.clients, 1);
    assert_eq!(report.nmea.dropped, 0);
    assert!(want.len() > 10_000);
    assert!(
        text.starts_with(&want),
        "live NMEA differs from replay's: {} vs {} bytes",
        text.len(),
        want.len()
    );
}

/// A car on can0 read through its DBC, the beacon receiver and the outputs on can1: 20 s
/// north at 10 m/s turning gently, beacons at 5 s and 15 s; with replay's outputs for the
/// same frames, routed by interface.
struct TwoBusDrive {
    /// The in-memory bus with can0 and can1.
    bus: MemBus,
    setup: LiveSetup,
    t0: i64,
    frames: Vec<(&'static str, i64, RawFrame)>,
    want: Vec<RawFrame>,
}

fn two_bus_drive(dir: &std::path::Path) -> TwoBusDrive {
    use beacon_dr::bus::Routing;
    use beacon_dr::frames::{BeaconInfo, BeaconInfoPage, BeaconPassage, Encoder, Message};
    use beacon_dr::vehicle::VehicleMapping;
    std::fs::write(
        dir.join("car.dbc"),
        "BO_ 36 KINEMATICS: 8 XXX\n SG_ YAW_RATE : 1|10@0+ (0.244,-125) [0|65535] \"deg/s\" XXX\n\
         BO_ 180 SPEED: 8 XXX\n SG_ ENCODER : 39|8@0+ (1,0) [0|255] \"\" XXX\n",
    )
    .unwrap();
    let cfg_path = dir.join("car.toml");
    std::fs::write(
        &cfg_path,
        "[vehicle_bus]\ninterface = \"can0\"\ndbc = \"car.dbc\"\n\
         [vehicle_bus.yaw_rate]\nmessage = \"KINEMATICS\"\nsignal = \"YAW_RATE\"\nunit = \"deg/s\"\npositive = \"left\"\n\
         [vehicle_bus.distance]\nkind = \"counter\"\nmessage = \"SPEED\"\nsignals = [\"ENCODER\"]\nbits = 8\nmetres_per_count = 0.05\n\
         [beacon_bus]\ninterface = \"can1\"\n",
    )
    .unwrap();
    let cfg = Config::load(Some(&cfg_path)).unwrap();
    let mapping = VehicleMapping::load(cfg.vehicle_bus.as_ref().unwrap(), Some(&cfg_path)).unwrap();
    let plan = InterfacePlan::from_config(&cfg, "ignored", Some(&mapping), false).unwrap();
    // 20 s north at 10 m/s turning gently; beacons at 5 s and 15 s
    let t0 = 1_700_000_000_000_000i64;
    let mut frames: Vec<(&'static str, i64, RawFrame)> = Vec::new();
    let mut count = 0.0f64;
    for i in 0..2000i64 {
        let t = t0 + i * 10_000;
        let mut d = [0u8; 8];
        let raw = 512u16 + 2; // +0.5 deg/s
        d[0] = (raw >> 8) as u8;
        d[1] = raw as u8;
        frames.push(("can0", t, RawFrame::new(36, &d)));
        if i % 2 == 0 {
            count += 10.0 * 0.02 / 0.05;
            let mut d = [0u8; 8];
            d[4] = (count.round() as u64 % 256) as u8;
            frames.push(("can0", t + 3, RawFrame::new(180, &d)));
        }
        // the car's own id 0x130 on its bus, never to be read as BEACON_INFO
        if i % 100 == 0 {
            frames.push(("can0", t + 5, RawFrame::new(0x130, &[0x55; 8])));
        }
    }
    let mut enc = Encoder::new();
    for (id, at_s, north) in [(7u16, 5.0, 50.0), (8u16, 15.0, 150.0)] {
        let plane = beacon_dr::geo::LocalFrame::new(35.0, 139.0);
        let (lat, lon) = plane.to_wgs84(0.0, north);
        for k in 0..20 {
            // 5 ms between the car's frames: two buses are ordered by time only across
            // the loop's reads (a millisecond here), not within one
            let t = t0 + ((at_s - 2.0) * 1e6) as i64 + k * 50_000 + 5_000;
            let page = if k % 2 == 0 {
                BeaconInfoPage::LatitudeDeg(lat)
            } else {
                BeaconInfoPage::LongitudeDeg(lon)
            };
            let m = Message::BeaconInfo(BeaconInfo {
                beacon_id: id,
                page,
            });
            frames.push(("can1", t, enc.encode(&m)));
        }
        let m = Message::BeaconPassage(BeaconPassage {
            beacon_id: id,
            detection_delay_s: 0.0,
        });
        frames.push(("can1", t0 + (at_s * 1e6) as i64 + 5_000, enc.encode(&m)));
    }
    frames.sort_by_key(|f| f.1);
    // replay of the same frames, routed by interface
    let mut log = Vec::new();
    for (iface, t, f) in &frames {
        beacon_dr::candump::format_line(&mut log, *t, iface.as_bytes(), f);
    }
    let mut replayed = Vec::new();
    beacon_dr::gateway::replay::replay_with(
        Node::with_vehicle(&cfg, mapping.clone()),
        &Routing::new(&cfg),
        &log[..],
        &mut replayed,
        "can1",
        None::<std::io::Sink>,
        |_| {},
    )
    .unwrap();
    let want: Vec<RawFrame> = beacon_dr::candump::Reader::new(&replayed[..])
        .map(|f| f.unwrap().frame)
        .collect();
    let mut setup = setup(dir, plan);
    setup.config = cfg;
    setup.vehicle = Some(mapping);
    let bus = MemBus::new();
    bus.add_can("can0");
    bus.add_can("can1");
    TwoBusDrive {
        bus,
        setup,
        t0,
        frames,
        want,
    }
}

/// The live outputs of a [`TwoBusDrive`] are replay's, exactly.
fn assert_live_is_replay(bus: &MemBus, report: &LiveReport, want: &[RawFrame]) {
    assert!(report.stats.vehicle.yaw_rate > 1900 && report.stats.vehicle.odometer > 900);
    assert_eq!(report.stats.accepted_by_input[3], 2, "both passages");
    assert!(
        sent(bus, "can0").is_empty(),
        "nothing sent on the car's bus"
    );
    let got = sent(bus, "can1");
    assert!(want.len() > 100);
    let first = want.iter().zip(&got).position(|(a, b)| a != b);
    assert_eq!(
        first,
        None,
        "live == replay, routed by interface: {} and {} frames, first difference {:?}",
        want.len(),
        got.len(),
        first.map(|i| (&want[i], &got[i]))
    );
}

/// A `[vehicle_bus]` configuration through `InterfacePlan::from_config`: the car's frames
/// on can0 through its DBC (kernel-filtered to the mapped ids), the beacon receiver and the
/// outputs on can1; the outputs are replay's for the same frames, routed by interface.
#[tokio::test(start_paused = true)]
async fn a_vehicle_bus_and_a_beacon_bus_give_replays_outputs() {
    let dir = tempfile::tempdir().unwrap();
    let TwoBusDrive {
        bus,
        setup,
        t0,
        frames,
        want,
    } = two_bus_drive(dir.path());
    let report = serve(&bus, t0, setup, |start| {
        let bus = bus.clone();
        let frames = frames.clone();
        async move {
            for (iface, t, f) in &frames {
                tokio::time::sleep_until(at(start, t0, *t)).await;
                let took = bus.deliver(iface, *f, Some(stamp(*t)));
                // one frame at a time, in the log's order across the two buses (see
                // three_interfaces_each_filtered_outputs_only_on_the_output_bus)
                tokio::task::yield_now().await;
                // the vehicle bus's kernel filter lets only the mapped ids through
                assert_eq!(
                    took,
                    usize::from(f.id != 0x130 || *iface == "can1"),
                    "{f:?}"
                );
            }
        }
    })
    .await
    .unwrap();
    assert_live_is_replay(&bus, &report, &want);
}

/// A loop that falls behind finds frames queued on both buses at once: it reads them in the
/// order of their kernel stamps, as replay reads the capture, never a beacon's frame before
/// a car frame stamped earlier on the other bus. The drive of the test above, delivered in
/// bursts of 30 ms (each burst's frames queued on their sockets together, at its end).
#[tokio::test(start_paused = true)]
async fn a_loop_behind_reads_both_buses_in_the_order_of_their_stamps() {
    let dir = tempfile::tempdir().unwrap();
    let TwoBusDrive {
        bus,
        setup,
        t0,
        frames,
        want,
    } = two_bus_drive(dir.path());
    let report = serve(&bus, t0, setup, |start| {
        let bus = bus.clone();
        let frames = frames.clone();
        async move {
            for burst in frames.chunk_by(|a, b| (a.1 - t0) / 30_000 == (b.1 - t0) / 30_000) {
                let last = burst.last().map_or(t0, |f| f.1);
                tokio::time::sleep_until(at(start, t0, last)).await;
                for (iface, t, f) in burst {
                    bus.deliver(iface, *f, Some(stamp(*t)));
                }
                tokio::task::yield_now().await;
            }
        }
    })
    .await
    .unwrap();
    // read one interface at a time, a passage taken before the car's frames stamped
    // before it moves the fix by what the car drove meanwhile, and a DR_STATUS differs
    assert_live_is_replay(&bus, &report, &want);
}
