//! The `beacon-dr` command line: clap only; every subcommand lives in its module.
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "beacon-dr",
    version,
    about = "Dead reckoning between infrared roadside beacons, on the CAN bus"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Simulate the paper's scenarios and compare with the paper and an uncorrected baseline (no hardware needed).
    Demo(beacon_dr::analysis::demo::DemoArgs),
    /// Write a simulated drive: a candump log of sensor frames and a truth CSV.
    Simulate(beacon_dr::sim::cli::SimulateArgs),
    /// Run the engine over a recorded candump log; write the output frames as a candump log.
    Replay(beacon_dr::gateway::replay::ReplayArgs),
    /// Compare a replayed output log with the truth: errors before each fix, RMS, coverage.
    Evaluate(beacon_dr::analysis::evaluate::EvaluateArgs),
    /// The beacon spacing planner (paper sec. 4.4).
    PlanSpacing(beacon_dr::analysis::spacing::PlanSpacingArgs),
    /// The live gateway service on a SocketCAN interface.
    Run(beacon_dr::gateway::RunArgs),
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    match Cli::parse().command {
        Command::Demo(a) => a.run(),
        Command::Simulate(a) => a.run(),
        Command::Replay(a) => a.run(),
        Command::Evaluate(a) => a.run(),
        Command::PlanSpacing(a) => a.run(),
        Command::Run(a) => a.run(),
    }
}
