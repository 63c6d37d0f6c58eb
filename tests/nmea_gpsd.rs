//! The NMEA 0183 server read by the real gpsd (Debian `gpsd`, `gpsd-clients`; installed by
//! `tools/install-test-deps.sh`, which `tools/test.sh` runs): the three-beacons drive is
//! replayed through the node, its output frames go to [`NmeaServer`] on 127.0.0.1, gpsd
//! reads it as `tcp://127.0.0.1:PORT`, and `gpspipe -w` must report TPV with mode 2/3,
//! status DR, the lat/lon of the same instant's DR_POSITION within 1e-6 deg and eph equal
//! to that instant's ErrorRadius. Also `replay --nmea` writes the same sentences.
use beacon_dr::config::Config;
use beacon_dr::frames::{Message, RawFrame, decode_frame};
use beacon_dr::gateway::nmea_server::{NmeaConfig, NmeaServer};
use beacon_dr::gateway::replay::run_frames;
use beacon_dr::nmea::Utc;
use beacon_dr::node::Node;
use std::collections::HashMap;
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::Duration;

fn have(cmd: &str) -> bool {
    Command::new("sh")
        .args(["-c", &format!("command -v {cmd}")])
        .stdout(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// gpsd's TPV time for an epoch at `t_us` (our sentences carry hundredths).
fn tpv_time(t_us: i64) -> String {
    let u = Utc::of(t_us);
    format!(
        "{:04}-{:02}-{:02}T{:02}:{:02}:{:02}.{:03}Z",
        u.year,
        u.month,
        u.day,
        u.hour,
        u.minute,
        u.second,
        u.centi * 10
    )
}

/// TPV time -> (lat, lon, ErrorRadius, mode) of each epoch with a position.
type Epochs = HashMap<String, (f64, f64, f64, u8)>;

/// The output frames of the three-beacons drive, and its epochs.
fn drive_outputs() -> (Vec<(i64, RawFrame)>, Epochs) {
    let sc = beacon_dr::sim::scenarios::by_name("three-beacons").unwrap();
    let run = beacon_dr::sim::simulate(&sc, sc.default_seed);
    let mut node = Node::new(&Config::default());
    let mut out = Vec::new();
    run_frames(&mut node, run.frames, |t, f| out.push((t, *f)));
    let mut epochs = HashMap::new();
    let mut pos = None;
    for (t, f) in &out {
        match decode_frame(f) {
            Ok(Message::DrPosition(p)) => pos = Some((*t, p.latitude_deg, p.longitude_deg)),
            Ok(Message::DrStatus(s)) => {
                if let Some((tp, lat, lon)) = pos.take().filter(|p| p.0 == *t) {
                    epochs.insert(tpv_time(tp), (lat, lon, s.error_radius_m, s.mode));
                }
            }
            _ => {}
        }
    }
    (out, epochs)
}

#[test]
fn gpsd_reads_the_dead_reckoned_position_as_dr_fixes() {
    if !(have("gpsd") && have("gpspipe")) {
        eprintln!(
            "SKIP: gpsd / gpspipe not installed (tools/install-test-deps.sh installs gpsd and gpsd-clients)"
        );
        return;
    }
    let (out, epochs) = drive_outputs();
    // from the first aligned epoch on (RMC status A), 300 epochs: 30 s of drive
    let first = out
        .iter()
        .position(|(_, f)| matches!(decode_frame(f), Ok(Message::DrStatus(s)) if s.mode >= 2))
        .expect("the drive aligns the heading at beacon B");
    let start = out[..first]
        .iter()
        .rposition(|(t, _)| *t < out[first].0)
        .map_or(0, |i| i + 1);
    let frames: Vec<(i64, RawFrame)> = out[start..].to_vec();

    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let tpvs = rt.block_on(async {
        let cfg = NmeaConfig {
            listen: Some("127.0.0.1:0".into()),
            ..NmeaConfig::default()
        };
        let mut server = NmeaServer::bind(&cfg).await.unwrap().unwrap();
        let port = server.local_addr().port();
        let gpsd_port = free_port();
        let mut gpsd = Command::new("gpsd")
            .args(["-N", "-n", "-S", &gpsd_port.to_string()])
            .arg(format!("tcp://127.0.0.1:{port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start gpsd");
        // gpsd connects to its source at once (-n)
        for _ in 0..100 {
            if server.connected() > 0 {
                break;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        assert!(
            server.connected() > 0,
            "gpsd did not connect to tcp://127.0.0.1:{port}"
        );
        let mut pipe = Command::new("gpspipe")
            .args(["-w", &format!("127.0.0.1:{gpsd_port}")])
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("start gpspipe");
        let stdout = pipe.stdout.take().unwrap();
        let reader = std::thread::spawn(move || {
            BufReader::new(stdout)
                .lines()
                .map_while(Result::ok)
                .filter(|l| l.contains("\"class\":\"TPV\""))
                .collect::<Vec<String>>()
        });
        tokio::time::sleep(Duration::from_millis(500)).await;
        // 300 epochs at 50 per second of wall time
        let mut epochs_sent = 0;
        for (t, f) in &frames {
            server.observe(*t, f);
            if f.id == beacon_dr::frames::ID_DR_STATUS {
                epochs_sent += 1;
                tokio::time::sleep(Duration::from_millis(20)).await;
                if epochs_sent == 300 {
                    break;
                }
            }
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
        let _ = pipe.kill();
        let _ = pipe.wait();
        let _ = gpsd.kill();
        let _ = gpsd.wait();
        assert_eq!(server.counters().dropped, 0);
        reader.join().unwrap()
    });

    let mut matched = 0;
    for line in &tpvs {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        let mode = v["mode"].as_i64().unwrap_or(0);
        let Some(time) = v["time"].as_str() else {
            continue;
        };
        let Some(&(lat, lon, radius, dr_mode)) = epochs.get(time) else {
            panic!("TPV at {time} matches no DR_POSITION epoch: {line}");
        };
        assert!(
            mode == 2 || mode == 3,
            "TPV mode {mode} (want a 2D/3D fix): {line}"
        );
        assert_eq!(
            v["status"].as_i64(),
            Some(5),
            "status 5 = dead reckoning: {line}"
        );
        let (la, lo) = (v["lat"].as_f64().unwrap(), v["lon"].as_f64().unwrap());
        assert!(
            (la - lat).abs() <= 1e-6 && (lo - lon).abs() <= 1e-6,
            "{time}: gpsd {la},{lo} vs DR_POSITION {lat},{lon}"
        );
        let eph = v["eph"].as_f64().expect("eph from HDOP");
        assert!(
            (eph - radius).abs() <= 0.02,
            "{time}: eph {eph} vs ErrorRadius {radius} (mode {dr_mode})"
        );
        matched += 1;
    }
    eprintln!(
        "gpsd: {} TPV, {matched} matched DR_POSITION epochs",
        tpvs.len()
    );
    assert!(
        matched >= 200,
        "gpsd reported {matched} of 300 epochs: {tpvs:?}"
    );
}

#[test]
fn replay_nmea_writes_the_same_sentences_for_a_recorded_drive() {
    let dir = tempfile::tempdir().unwrap();
    let sc = beacon_dr::sim::scenarios::by_name("test-course").unwrap();
    let run = beacon_dr::sim::simulate(&sc, sc.default_seed);
    let input = dir.path().join("in.log");
    let mut w = beacon_dr::candump::Writer::new(std::fs::File::create(&input).unwrap(), "can0");
    for f in &run.frames {
        w.write(f.t_us, &f.frame).unwrap();
    }
    w.flush().unwrap();
    drop(w);
    let nmea = dir.path().join("drive.nmea");
    let status = Command::new(env!("CARGO_BIN_EXE_beacon-dr"))
        .arg("replay")
        .arg(&input)
        .arg("-o")
        .arg(dir.path().join("out.log"))
        .arg("--nmea")
        .arg(&nmea)
        .stderr(Stdio::null())
        .status()
        .unwrap();
    assert!(status.success());
    let text = std::fs::read_to_string(&nmea).unwrap();
    // the same formatting over the same outputs, in process
    let mut node = Node::new(&Config::default());
    let mut fixes = beacon_dr::nmea::FixAssembler::new();
    let mut writer = beacon_dr::nmea::SentenceWriter::new();
    let mut want = String::new();
    run_frames(&mut node, run.frames, |t, f| {
        if let Some(fix) = fixes.observe(t, f) {
            want.push_str(writer.epoch(&fix));
        }
    });
    if let Some(fix) = fixes.finish() {
        want.push_str(writer.epoch(&fix));
    }
    assert_eq!(text, want);
    assert!(
        text.lines().any(|l| l.starts_with("$GPGST")),
        "GST from DR_ACCURACY"
    );
    let ggas = text.lines().filter(|l| l.starts_with("$GPGGA")).count();
    assert!(ggas > 1000, "one GGA per 100 ms epoch: {ggas}");
    assert!(
        text.contains(",6,00,") && text.contains(",,,E*"),
        "DR quality and mode"
    );
}

/// A stuck client (never reads) and a slow one never delay the sender: it only puts epochs
/// on a bounded ring; the stuck one loses the oldest (counted), a reader gets every epoch,
/// clients come and go.
#[test]
fn a_stuck_client_never_delays_the_loop_and_its_drops_are_counted() {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let (got, c, epochs, worst) = rt.block_on(async {
        let cfg = NmeaConfig {
            listen: Some("127.0.0.1:0".into()),
            queue_epochs: 16,
            stall_timeout_s: 600,
            ..NmeaConfig::default()
        };
        let mut server = NmeaServer::bind(&cfg).await.unwrap().unwrap();
        let addr = server.local_addr();
        let stuck = std::net::TcpStream::connect(addr).unwrap();
        stuck.set_nonblocking(true).unwrap();
        let reader = std::net::TcpStream::connect(addr).unwrap();
        let got = std::thread::spawn(move || {
            BufReader::new(reader)
                .lines()
                .map_while(Result::ok)
                .filter(|l| l.starts_with("$GPGGA"))
                .count()
        });
        while server.connected() < 2 {
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        let (out, _) = drive_outputs();
        let mut worst = Duration::ZERO;
        let mut epochs = 0u64;
        for round in 0..40 {
            for (t, f) in &out[..out.len().min(4000)] {
                let t0 = std::time::Instant::now();
                server.observe(*t + round * 1_000_000_000, f);
                worst = worst.max(t0.elapsed());
                epochs += u64::from(f.id == beacon_dr::frames::ID_DR_STATUS);
                if f.id == beacon_dr::frames::ID_DR_STATUS && epochs.is_multiple_of(8) {
                    tokio::task::yield_now().await;
                    tokio::time::sleep(Duration::from_micros(200)).await;
                }
            }
        }
        server.end_batch();
        tokio::time::sleep(Duration::from_millis(300)).await;
        let c = server.counters();
        assert_eq!(c.epochs, epochs);
        assert!(
            c.dropped > 0,
            "the stuck client lost the oldest epochs: {c:?}"
        );
        // A sender that waited for the stuck client would wait for good (it never reads;
        // its stall timeout is 600 s): a bound of a second tells that apart from the
        // scheduler taking the core from this thread in a loaded test run (20 ms was
        // exceeded once so, with every client served)
        assert!(
            worst < Duration::from_secs(1),
            "observe took {worst:?}: it must never wait for a client"
        );
        drop(stuck);
        (got, c, epochs, worst)
    });
    drop(rt); // the client tasks end: the reader's stream closes
    let read = got.join().unwrap() as u64;
    assert!(
        read >= epochs * 9 / 10,
        "the reading client got {read} of {epochs} epochs"
    );
    eprintln!(
        "nmea: {} epochs, {} dropped (the stuck client), reader got {read}, worst observe {worst:?}",
        c.epochs, c.dropped
    );
}
