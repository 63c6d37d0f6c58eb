//! Replay throughput: input frames per second through the whole node (decode, engine with
//! the retrospective corrections, output scheduling and encoding, candump writing), on
//! one core (the filter issue asks >= 3 M input frames/s for `long-drive frames (node only)`).
//! Run: `cargo bench --bench replay`.
//!
//! `replay/rav4 ...`: the comma2k19 RAV4 drive (`../shared/realdata/comma2k19-rav4`, real
//! traffic of four buses: 2,258 frames/s, 90 ids on the powertrain bus) with virtual
//! beacons every 200 m, through the preset's vehicle mapping: candump log -> log in log
//! lines per second (target: >= 5 M). Skipped with a line when the pack is absent.
use beacon_dr::candump::Writer;
use beacon_dr::config::Config;
use beacon_dr::node::{Node, Port};
use criterion::measurement::{Measurement, WallTime};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};

#[path = "common/cpu_time.rs"]
mod cpu_time;
use cpu_time::ThreadCpuTime;

fn replay_wall(c: &mut Criterion<WallTime>) {
    replay(c, "");
}
fn replay_cpu(c: &mut Criterion<ThreadCpuTime>) {
    replay(c, " (thread CPU time)");
}

/// The long drive, in wall time and in the thread's CPU time (on a shared machine the
/// wall time also counts what other work took the core).
fn replay<M: Measurement>(c: &mut Criterion<M>, suffix: &str) {
    let sc = beacon_dr::sim::scenarios::by_name("long-drive").expect("scenario");
    let run = beacon_dr::sim::simulate(&sc, sc.default_seed);
    let mut log = Vec::new();
    {
        let mut w = Writer::new(&mut log, "can0");
        for f in &run.frames {
            w.write(f.t_us, &f.frame).expect("in memory");
        }
        w.flush().expect("in memory");
    }
    let cfg = Config::default();
    let mut g = c.benchmark_group("replay");
    g.sample_size(10);
    g.throughput(Throughput::Elements(run.frames.len() as u64));
    g.bench_function(format!("long-drive frames (node only){suffix}"), |b| {
        b.iter(|| {
            let mut node = Node::new(&cfg);
            let mut out = Vec::new();
            for f in &run.frames {
                node.handle_frame(f.t_us, Port::Beacon, &f.frame, &mut out);
                out.clear();
            }
        })
    });
    g.bench_function(
        format!("long-drive candump log -> candump log{suffix}"),
        |b| {
            b.iter(|| {
                let mut sink = Vec::with_capacity(log.len() / 4);
                beacon_dr::gateway::replay::replay_stream(&cfg, &log[..], &mut sink, "can0", |_| {})
                    .expect("replay")
            })
        },
    );
    g.finish();
}

fn replay_rav4_wall(c: &mut Criterion<WallTime>) {
    replay_rav4(c, "");
}
fn replay_rav4_cpu(c: &mut Criterion<ThreadCpuTime>) {
    replay_rav4(c, " (thread CPU time)");
}

fn replay_rav4<M: Measurement>(c: &mut Criterion<M>, suffix: &str) {
    let pack = std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../shared/realdata/comma2k19-rav4"
    ));
    if !pack.join("rav4-seg40.log").is_file() {
        eprintln!(
            "SKIPPED replay/rav4: the comma2k19 RAV4 pack is not at {}",
            pack.display()
        );
        return;
    }
    let truth =
        beacon_dr::analysis::truth::read_truth_file(&pack.join("truth.csv")).expect("truth");
    let frames = beacon_dr::sim::virtual_beacons::place(
        &truth,
        &beacon_dr::sim::virtual_beacons::VirtualBeacons::default(),
    )
    .expect("beacons")
    .frames;
    let raw = std::fs::File::open(pack.join("rav4-seg40.log")).expect("log");
    let mut log = Vec::new();
    let lines = beacon_dr::sim::virtual_beacons::merge(
        std::io::BufReader::new(raw),
        &frames,
        "can1",
        &mut log,
    )
    .expect("merge")
        + frames.len() as u64;
    let mut cfg = Config::load(Some(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/config/vehicles/toyota-rav4-2018.toml"
    ))))
    .expect("preset");
    cfg.vehicle_bus.as_mut().expect("vehicle bus").dbc =
        pack.join("toyota_new_mc_pt_generated.dbc");
    let mapping = beacon_dr::vehicle::VehicleMapping::load(cfg.vehicle_bus.as_ref().unwrap(), None)
        .expect("mapping");
    let routing = beacon_dr::bus::Routing::new(&cfg);
    let mut g = c.benchmark_group("replay");
    g.sample_size(20);
    g.throughput(Throughput::Elements(lines));
    g.bench_function(
        format!("rav4 candump log -> candump log (log lines){suffix}"),
        |b| {
            b.iter(|| {
                let node = Node::with_vehicle(&cfg, mapping.clone());
                let mut sink = Vec::with_capacity(1 << 16);
                beacon_dr::gateway::replay::replay_with(
                    node,
                    &routing,
                    &log[..],
                    &mut sink,
                    "can1",
                    None::<std::io::Sink>,
                    |_| {},
                )
                .expect("replay")
            })
        },
    );
    g.finish();
}

criterion_group!(benches, replay_wall, replay_rav4_wall);
criterion_group! {
    name = cpu;
    config = Criterion::default().with_measurement(ThreadCpuTime);
    targets = replay_cpu, replay_rav4_cpu
}
criterion_main!(benches, cpu);
