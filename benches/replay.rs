//! Replay throughput: input frames per second through the whole node (decode, engine with
//! the retrospective corrections, output scheduling and encoding, candump writing), on
//! one core. Run: `cargo bench --bench replay`.
use beacon_dr::candump::Writer;
use beacon_dr::config::Config;
use beacon_dr::node::{Node, Port};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};

fn replay(c: &mut Criterion) {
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
    g.bench_function("long-drive frames (node only)", |b| {
        b.iter(|| {
            let mut node = Node::new(&cfg);
            let mut out = Vec::new();
            for f in &run.frames {
                node.handle_frame(f.t_us, Port::Beacon, &f.frame, &mut out);
                out.clear();
            }
        })
    });
    g.bench_function("long-drive candump log -> candump log", |b| {
        b.iter(|| {
            let mut sink = Vec::with_capacity(log.len() / 4);
            beacon_dr::gateway::replay::replay_stream(&cfg, &log[..], &mut sink, "can0", |_| {})
                .expect("replay")
        })
    });
    g.finish();
}

criterion_group!(benches, replay);
criterion_main!(benches);
