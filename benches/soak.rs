//! A day without growth: the node over a simulated 24 h drive (>= 13 M frames, hundreds of
//! stops and beacon fixes), streamed from [`DayDrive`] (the generator holds one 37 min
//! chunk), beside the same over 1 h; each in its own process, so each peak RSS is its own.
//!
//! ```sh
//! cargo bench --bench soak                 # 1 h and 24.1 h (13.0 M frames); both peaks, the difference
//! cargo bench --bench soak -- --hours 24   # one drive only
//! ```
//!
//! Peak RSS is measured from after the chunk's simulation (VmHWM reset through
//! /proc/self/clear_refs), so it is the replay's own; `max_rss_kb` (getrusage) includes the
//! simulation. It fails (exit 1) if the 24 h peak exceeds the 1 h one by more than 1 MB.
//! Under `cargo test` (no `--bench` argument) it runs 1 h against 2 h, as a smoke test.
use beacon_dr::config::Config;
use beacon_dr::gateway::diag::ResourceUsage;
use beacon_dr::gateway::replay::run_frames;
use beacon_dr::node::Node;
use beacon_dr::sim::day::DayDrive;
use std::process::Command;
use std::time::Instant;

/// One drive in this process: the node over `hours`, then one line of numbers.
fn drive(hours: f64) {
    let t0 = Instant::now();
    let day = DayDrive::new(hours, 8, 2400);
    let chunk = day.chunk_info();
    // The simulation of the chunk has come and gone: measure the drive's own peak from here.
    let _ = std::fs::write("/proc/self/clear_refs", "5");
    let rss_start = status_kb("VmRSS");
    let mut node = Node::new(&Config::default());
    let mut outputs = 0u64;
    let frames = run_frames(&mut node, day, |_, _| outputs += 1);
    let e = node.engine_counters().clone();
    let usage = ResourceUsage::now();
    println!(
        "soak: hours={hours} frames={frames} outputs={outputs} zero_point_measurements={} fixes={} \
         rejected_fixes={} retro_corrections={} chunk_frames={} chunk_s={:.0} wall_s={:.1} \
         rss_before_kb={rss_start} rss_after_kb={} peak_rss_kb={} max_rss_kb={}",
        e.zero_point_measurements,
        e.fixes,
        e.rejected_fixes,
        e.retro_corrections,
        chunk.frames,
        chunk.duration_s,
        t0.elapsed().as_secs_f64(),
        status_kb("VmRSS"),
        status_kb("VmHWM"),
        usage.max_rss_kb
    );
}

/// A `kB` field of /proc/self/status (VmRSS: now, VmHWM: peak since the reset).
fn status_kb(key: &str) -> i64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix(key)?.strip_prefix(':'))
                .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        })
        .unwrap_or(-1)
}

fn child(hours: f64) -> (String, i64) {
    let out = Command::new(std::env::current_exe().unwrap())
        .args(["--hours", &hours.to_string()])
        .output()
        .expect("run the soak child");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let line = String::from_utf8_lossy(&out.stdout).trim().to_string();
    let rss = line
        .split_whitespace()
        .find_map(|w| w.strip_prefix("peak_rss_kb="))
        .and_then(|v| v.parse().ok())
        .expect("peak_rss_kb in the child's line");
    (line, rss)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--hours") {
        drive(args[i + 1].parse().expect("--hours H"));
        return;
    }
    let (short, long) = if args.iter().any(|a| a == "--bench") {
        (1.0, 24.1)
    } else {
        // Both past the first stretch buffer's fill (10 min) and the allocator's warm-up, so
        // the smoke test compares steady states, as the bench does.
        (1.0, 2.0)
    };
    let (a, rss_a) = child(short);
    println!("{a}");
    let (b, rss_b) = child(long);
    println!("{b}");
    let growth = rss_b - rss_a;
    println!("soak: peak RSS {long} h - {short} h = {growth} kB (limit 1024 kB)");
    if growth > 1024 {
        eprintln!("soak: memory grows with the drive's length");
        std::process::exit(1);
    }
}
