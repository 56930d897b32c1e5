//! The command line: one module per subcommand, each with its arguments and its `run`.

pub mod bench;
pub mod doctor;
pub mod eval;
pub mod experiment;
pub mod export;
pub mod ipc;
pub mod launch;
pub mod probe;
pub mod sim;
pub mod train;
mod train_bar;

// The two processes' own command lines, also reachable as `ms3l protocol` and `ms3l replay`.
use ms3l_protocol::cli as protocol;
use ms3l_replay::cli as replay;

use std::process::ExitCode;

use anyhow::Result;
use clap::{Parser, Subcommand};

/// The `ms3l` command line.
#[derive(Parser)]
#[command(
    name = "ms3l",
    version,
    about = "ms3l: a robot that learns to navigate from one demonstration"
)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Benchmarks (results as ratios against a baseline measured in the same run).
    Bench {
        #[command(subcommand)]
        what: bench::Command,
    },
    /// The simulator: snapshots, benchmarks and episodes (the process itself is `ms3l-sim`).
    Sim {
        #[command(subcommand)]
        what: sim::Command,
    },
    /// Looks at the running pipeline's topics.
    Ipc {
        #[command(subcommand)]
        what: ipc::Command,
    },
    /// Trains π_θn and then π_θr from MCAP datasets into a checkpoint folder.
    Train(train::Args),
    /// The paper's evaluation: a model, the operator or π_s on the three tasks, over trials.
    Eval(eval::Args),
    /// The whole MS3L protocol in the simulator (demonstration, self-supervised iterations,
    /// DAgger, β study, comparison) with its report; resumable.
    Experiment(experiment::Args),
    /// Probes of the learning system: `teacher` branches the net's drives into π_s variants.
    Probe {
        #[command(subcommand)]
        what: probe::Command,
    },
    /// Checks shared memory, iceoryx2, libtorch, OpenCV, serial ports and real-time priority.
    Doctor(doctor::Args),
    /// Starts, supervises and stops a process set from a launch file.
    Launch(launch::Args),
    /// Runs the MS3L protocol over a launched process set (the executor of `launch/train.toml`).
    Protocol(protocol::Args),
    /// Republishes a full log (`ms3l-recorder --full`) on the live topics.
    Replay(replay::Args),
    /// Recordings in other tools' formats (rosbag2).
    Export {
        #[command(subcommand)]
        what: export::Command,
    },
}

/// Runs the parsed command line.
pub fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Command::Bench { what } => bench::run(what),
        Command::Sim { what } => sim::run(what),
        Command::Ipc { what } => ipc::run(what),
        Command::Train(args) => train::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Experiment(args) => experiment::run(args),
        Command::Probe { what } => probe::run(what),
        Command::Doctor(args) => doctor::run(args),
        Command::Launch(args) => launch::run(args),
        Command::Protocol(args) => protocol::run(args),
        Command::Replay(args) => replay::run(args),
        Command::Export { what } => export::run(what),
    }
}

/// Cores of this machine (the default thread count).
fn cores() -> i32 {
    std::thread::available_parallelism().map_or(1, |n| n.get() as i32)
}
