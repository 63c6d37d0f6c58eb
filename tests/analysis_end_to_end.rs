//! `evaluate` on the real thing: a simulated scenario through the engine, in process.
//! The fixes it finds in the output must be the passages the simulator made.

use beacon_dr::analysis::evaluate::{OutputLog, evaluate};
use beacon_dr::config::Config;
use beacon_dr::gateway::replay::run_frames;
use beacon_dr::node::Node;
use beacon_dr::sim::{scenarios, simulate};

#[test]
fn the_fixes_found_in_the_output_are_the_simulated_passages() {
    let sc = scenarios::by_name("three-beacons").unwrap();
    let run = simulate(&sc, sc.default_seed);
    let mut node = Node::new(&Config::default());
    let mut outs = Vec::new();
    run_frames(&mut node, run.frames.iter().copied(), |t, f| {
        outs.push((t, *f))
    });
    let log = OutputLog::from_frames(outs.iter());
    assert_eq!(log.decode_errors, 0, "the engine's own frames decode");

    let passages: Vec<i64> = run
        .passages
        .iter()
        .filter(|p| !p.spoofed)
        .map(|p| p.t_frame_us)
        .collect();
    assert_eq!(
        log.fix_times_us.len(),
        passages.len(),
        "{:?} vs {passages:?}",
        log.fix_times_us
    );
    for (found, sent) in log.fix_times_us.iter().zip(&passages) {
        // The burst goes out when the node handles the passage frame (or its next input).
        assert!(
            (0..=20_000).contains(&(found - sent)),
            "fix at {found}, passage frame at {sent}"
        );
    }

    let eval = evaluate(&run.truth, &log).unwrap();
    // A fix before which there was an estimate: all but the first.
    assert_eq!(eval.fixes.len(), passages.len() - 1);
    // The distance between fixes is the route's: A -> A a 1.3 km loop, A -> B 215 m, B -> C 1,797 m.
    let d: Vec<f64> = eval
        .fixes
        .iter()
        .map(|f| f.distance_since_prev_fix_m)
        .collect();
    for (got, want) in d.iter().zip([1300.0, 215.0, 1797.0]) {
        assert!((got - want).abs() < 0.02 * want, "{d:?}");
    }
    assert!(eval.outputs > 5000, "an output every 100 ms for 10 minutes");
    assert!(eval.rms_m.is_finite() && eval.coverage.is_finite());
}
