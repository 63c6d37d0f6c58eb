//! The `beacon-dr` command line: clap only; every subcommand lives in its module.
//!
//! Errors: one line, `error: ` and the chain of causes once (`{:#}`), exit code 1 (a
//! failure a command documents has its own: `vehicle check` 3 for a verdict `check`). No
//! backtrace unless asked for with `--backtrace` or `RUST_LOG=debug` (`RUST_BACKTRACE=1`
//! alone is for panics, i.e. bugs, not for a user's mistake). A closed standard output
//! (`beacon-dr simulate --list | head -1`) ends the command quietly with 141, the status
//! of a process ended by SIGPIPE; a closed standard error is ignored.
use clap::{Parser, Subcommand};
use std::process::ExitCode;
use tracing_subscriber::filter::Targets;
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;

#[derive(Parser)]
#[command(
    name = "beacon-dr",
    version,
    about = "Dead reckoning between infrared roadside beacons, on the CAN bus"
)]
struct Cli {
    /// Print a backtrace with an error (also with RUST_LOG=debug).
    #[arg(long, global = true)]
    backtrace: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Simulate the paper's scenarios and compare with the paper and an uncorrected baseline (no hardware needed).
    #[cfg(feature = "tools")]
    Demo(beacon_dr::analysis::demo::DemoArgs),
    /// Write a simulated drive: a candump log of sensor frames and a truth CSV.
    #[cfg(feature = "tools")]
    Simulate(beacon_dr::sim::cli::SimulateArgs),
    /// Run the engine over a recorded candump log; write the output frames as a candump log.
    Replay(beacon_dr::gateway::replay::ReplayArgs),
    /// Compare a replayed output log with the truth: errors before each fix, RMS, coverage.
    #[cfg(feature = "tools")]
    Evaluate(beacon_dr::analysis::evaluate::EvaluateArgs),
    /// The beacon spacing planner (paper sec. 4.4).
    #[cfg(feature = "tools")]
    PlanSpacing(beacon_dr::analysis::spacing::PlanSpacingArgs),
    /// The live gateway service on a SocketCAN interface.
    Run(beacon_dr::gateway::RunArgs),
    /// Virtual beacons for a recorded drive (`beacons add`).
    #[cfg(feature = "tools")]
    Beacons(beacon_dr::sim::beacons_cli::BeaconsArgs),
    /// A car's own frames: check a [vehicle_bus] mapping on a recorded log (`vehicle check`).
    #[cfg(feature = "tools")]
    Vehicle(beacon_dr::analysis::vehicle_check::VehicleArgs),
}

/// The exit status of a process killed by SIGPIPE (128 + 13), what shells expect.
const EXIT_BROKEN_PIPE: u8 = 141;

/// Whether `RUST_LOG` asks for debug output.
fn debug_logging() -> bool {
    std::env::var("RUST_LOG").is_ok_and(|v| {
        let v = v.to_ascii_lowercase();
        v.contains("debug") || v.contains("trace")
    })
}

/// Which lines are logged: `RUST_LOG` as `level` or `target=level,...` (for example
/// `debug`, `beacon_dr=debug,tokio=warn`), else info. A filter it cannot read is reported
/// and info is used.
fn log_filter() -> (Targets, Option<String>) {
    let info = Targets::new().with_default(tracing::Level::INFO);
    match std::env::var("RUST_LOG") {
        Err(_) => (info, None),
        Ok(v) if v.trim().is_empty() => (info, None),
        Ok(v) => match v.parse::<Targets>() {
            Ok(t) => (t, None),
            Err(e) => (info, Some(format!("{v:?}: {e}"))),
        },
    }
}

/// The exit status of a failed command: 1, or the command's own for a failure it
/// documents (`vehicle check`: a verdict `check`; `demo`: arguments that do not mix, 2 as
/// for any wrong argument).
fn exit_status(e: &anyhow::Error) -> u8 {
    #[cfg(feature = "tools")]
    if e.downcast_ref::<beacon_dr::analysis::vehicle_check::VerdictsToCheck>()
        .is_some()
    {
        return beacon_dr::analysis::vehicle_check::EXIT_CHECK;
    }
    #[cfg(feature = "tools")]
    if e.downcast_ref::<beacon_dr::analysis::demo::ArgumentConflict>()
        .is_some()
    {
        return beacon_dr::analysis::demo::EXIT_USAGE;
    }
    let _ = e;
    1
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let backtrace = cli.backtrace || debug_logging();
    // anyhow captures a backtrace per error when RUST_LIB_BACKTRACE (else RUST_BACKTRACE)
    // says so; decide here, before any error exists and before any thread.
    // SAFETY: single-threaded at this point; nothing reads the environment concurrently.
    unsafe { std::env::set_var("RUST_LIB_BACKTRACE", if backtrace { "1" } else { "0" }) };
    // the service's log says where, for its journal; a command's warnings beside its
    // summary say the level, the input and the message
    let service_log = matches!(cli.command, Command::Run(_)) || debug_logging();
    let (filter, bad_filter) = log_filter();
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        // no time of its own: the service runs under systemd, whose journal stamps each line
        // (`journalctl -o short-precise`); a command's lines stand beside its summary
        .without_time()
        .with_target(service_log)
        // a closed stderr: drop the lines, do not complain on it (which would panic)
        .log_internal_errors(false)
        // every level passes the formatter; `filter` chooses
        .with_max_level(tracing::Level::TRACE)
        .finish()
        .with(filter)
        .init();
    if let Some(e) = bad_filter {
        tracing::warn!("RUST_LOG: {e}; logging at info");
    }
    if !matches!(cli.command, Command::Run(_)) {
        beacon_dr::outfile::remove_temporary_files_on_signal();
    }
    let result = match cli.command {
        #[cfg(feature = "tools")]
        Command::Demo(a) => a.run(),
        #[cfg(feature = "tools")]
        Command::Simulate(a) => a.run(),
        Command::Replay(a) => a.run(),
        #[cfg(feature = "tools")]
        Command::Evaluate(a) => a.run(),
        #[cfg(feature = "tools")]
        Command::PlanSpacing(a) => a.run(),
        Command::Run(a) => a.run(),
        #[cfg(feature = "tools")]
        Command::Beacons(a) => a.run(),
        #[cfg(feature = "tools")]
        Command::Vehicle(a) => a.run(),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if beacon_dr::outfile::is_broken_pipe(e.as_ref()) => {
            ExitCode::from(EXIT_BROKEN_PIPE)
        }
        Err(e) => {
            let mut text = format!("error: {e:#}\n");
            if backtrace {
                use std::backtrace::BacktraceStatus;
                if e.backtrace().status() == BacktraceStatus::Captured {
                    text += &format!("\nbacktrace:\n{}\n", e.backtrace());
                }
            }
            beacon_dr::outfile::eprint(&text);
            ExitCode::from(exit_status(&e))
        }
    }
}
