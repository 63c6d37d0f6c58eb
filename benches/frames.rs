//! Codec and log I/O cost. Run: `cargo bench --bench frames`
//! (criterion reports time per iteration and, via `Throughput::Elements`, frames or lines/s).
//!
//! - `decode/mix`: `Decoder::decode` over a realistic input mix (GYRO_YAW every 10 ms,
//!   VEHICLE_SPEED_PULSE every 20 ms, BEACON_INFO/BEACON_PASSAGE now and then).
//! - `encode/outputs`: `Encoder::encode` of the five output messages.
//! - `candump/parse`: our `candump::Reader` over a ~100k-line in-memory log, against
//!   `socketcan::dump::Reader` on the same bytes (why we do not use it: see `src/candump.rs`).
//! - `candump/write`: our `candump::Writer`.
//!
//! The `decode`/`encode`/`candump` groups measure wall time; `*_cpu` groups repeat them with
//! the thread's CPU time (`CLOCK_THREAD_CPUTIME_ID`), which a loaded machine (CI, parallel
//! builds on 2 cores) does not inflate with time spent waiting for a core.

use std::hint::black_box;

use beacon_dr::candump::{Reader, Writer};
use beacon_dr::frames::*;
#[path = "common/cpu_time.rs"]
mod cpu_time;
use cpu_time::ThreadCpuTime;
use criterion::measurement::{Measurement, WallTime};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};

/// One second of input traffic: 100 gyro, 50 speed, 2 beacon pages, 1 passage.
fn input_mix() -> Vec<RawFrame> {
    let mut enc = Encoder::new();
    let mut frames = Vec::new();
    for i in 0..100u16 {
        let mv = 2500.0 + f64::from(i % 7) * 3.1;
        frames.push(enc.encode(&Message::GyroYaw(GyroYaw {
            rate_voltage_mv: mv,
            temperature_c: 23.4,
        })));
        if i % 2 == 0 {
            let m = VehicleSpeedPulse {
                pulse_count: i * 3,
                reverse: false,
            };
            frames.push(enc.encode(&Message::VehicleSpeedPulse(m)));
        }
        if i == 40 {
            let lat = BeaconInfo {
                beacon_id: 17,
                page: BeaconInfoPage::LatitudeDeg(35.6812362),
            };
            let lon = BeaconInfo {
                beacon_id: 17,
                page: BeaconInfoPage::LongitudeDeg(139.7671248),
            };
            frames.push(enc.encode(&Message::BeaconInfo(lat)));
            frames.push(enc.encode(&Message::BeaconInfo(lon)));
        }
        if i == 60 {
            let p = BeaconPassage {
                beacon_id: 17,
                detection_delay_s: 0.0042,
            };
            frames.push(enc.encode(&Message::BeaconPassage(p)));
        }
    }
    frames
}

fn outputs() -> Vec<Message> {
    vec![
        Message::DrPosition(DrPosition {
            latitude_deg: 35.6812362,
            longitude_deg: 139.7671248,
        }),
        Message::DrStatus(DrStatus {
            heading_deg: 271.35,
            speed_mps: 13.9,
            error_radius_m: 4.2,
            mode: 3,
            stopped: false,
            zero_point_valid: true,
            sensitivity_valid: true,
            corrected: false,
        }),
        Message::DrLocal(DrLocal {
            east_m: 1234.56,
            north_m: -789.01,
        }),
        Message::DrCalibration(DrCalibration {
            zero_point_mv: 2501.3,
            sensitivity_mv_per_dps: 24.9,
            distance_per_pulse_m: 0.39326,
        }),
        Message::DrDiag(DrDiag {
            crc_errors: 3,
            distance_since_fix_m: 512.0,
            ..Default::default()
        }),
    ]
}

/// ~100k lines of `candump -l` text, written by our own Writer.
fn log_text() -> (Vec<u8>, u64) {
    let mix = input_mix();
    let mut w = Writer::new(Vec::new(), "can0");
    let mut t = 1_700_000_000_000_000i64;
    let mut n = 0u64;
    while n < 100_000 {
        for f in &mix {
            w.write(t, f).unwrap();
            t += 6_500;
            n += 1;
        }
    }
    (w.into_inner().unwrap(), n)
}

fn bench_codec<M: Measurement>(c: &mut Criterion<M>, suffix: &str) {
    let frames = input_mix();
    let mut g = c.benchmark_group(format!("decode{suffix}"));
    g.throughput(Throughput::Elements(frames.len() as u64));
    g.bench_function("mix", |b| {
        let mut dec = Decoder::new();
        b.iter(|| {
            for f in &frames {
                let _ = black_box(dec.decode(black_box(f)));
            }
        })
    });
    g.bench_function("mix_stateless", |b| {
        b.iter(|| {
            for f in &frames {
                let _ = black_box(decode_frame(black_box(f)));
            }
        })
    });
    g.finish();

    let msgs = outputs();
    let mut g = c.benchmark_group(format!("encode{suffix}"));
    g.throughput(Throughput::Elements(msgs.len() as u64));
    g.bench_function("outputs", |b| {
        let mut enc = Encoder::new();
        b.iter(|| {
            for m in &msgs {
                black_box(enc.encode(black_box(m)));
            }
        })
    });
    g.finish();
}

fn bench_candump<M: Measurement>(c: &mut Criterion<M>, suffix: &str) {
    let (text, lines) = log_text();
    let mut g = c.benchmark_group(format!("candump{suffix}"));
    g.sample_size(20);
    g.throughput(Throughput::Elements(lines));
    g.bench_function("parse", |b| {
        b.iter(|| {
            let mut r = Reader::new(&text[..]);
            let n = r.by_ref().filter(|x| x.is_ok()).count();
            assert_eq!(n as u64, lines);
        })
    });
    g.bench_function("parse_socketcan_dump", |b| {
        b.iter(|| {
            let r = socketcan::dump::Reader::from_reader(&text[..]);
            let n = r.filter(|x| x.is_ok()).count();
            assert_eq!(n as u64, lines);
        })
    });
    let frames = input_mix();
    g.bench_function("write", |b| {
        b.iter(|| {
            let mut w = Writer::new(std::io::sink(), "can0");
            let mut t = 1_700_000_000_000_000i64;
            for f in frames.iter().cycle().take(lines as usize) {
                w.write(t, f).unwrap();
                t += 6_500;
            }
            w.flush().unwrap();
        })
    });
    g.finish();
}

fn codec_wall(c: &mut Criterion<WallTime>) {
    bench_codec(c, "");
}
fn candump_wall(c: &mut Criterion<WallTime>) {
    bench_candump(c, "");
}
fn codec_cpu(c: &mut Criterion<ThreadCpuTime>) {
    bench_codec(c, "_cpu");
}
fn candump_cpu(c: &mut Criterion<ThreadCpuTime>) {
    bench_candump(c, "_cpu");
}

criterion_group!(wall, codec_wall, candump_wall);
criterion_group! {
    name = cpu;
    config = Criterion::default().with_measurement(ThreadCpuTime);
    targets = codec_cpu, candump_cpu
}
criterion_main!(wall, cpu);
