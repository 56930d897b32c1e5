//! `ms3l-replay` / `ms3l replay FILE.mcap|DIR`: republishes a full log (`ms3l-recorder --full DIR`) on the live
//! topics, at the recorded pace or in lockstep with inference (the work is in this crate's library).

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use crate::{self as replay, DEFAULT_TOPICS, Pace, ReplayConfig};
use anyhow::{Context, Result};
use ms3l_ipc::Ipc;

/// Replays a full log into the running pipeline (the domain of `MS3L_IPC_PREFIX`).
#[derive(clap::Args)]
pub struct Args {
    /// A full-log file, or a folder of them (read in name order).
    pub log: PathBuf,
    /// `recorded`: the recorded gaps on the wall clock; `lockstep`: each frame only once inference
    /// decided the one before (never faster than recorded), so decisions are reproducible.
    #[arg(long, value_enum, default_value_t = Pace::Recorded)]
    pub pace: Pace,
    /// Topics to republish, comma-separated [default: camera/left, camera/depth,
    /// ultrasonic/ranges, base/state, teleop/cmd, sim/truth].
    #[arg(long, value_delimiter = ',')]
    pub topics: Vec<String>,
    /// Lockstep: longest wait for the decision on a frame (ms) before the replay fails.
    #[arg(long, default_value_t = 2000)]
    pub lockstep_timeout_ms: u64,
    /// Start again at the end, until SIGINT/SIGTERM.
    #[arg(long = "loop")]
    pub repeat: bool,
}

/// Runs the replay; prints a one-line JSON summary (samples per topic, frames, seconds…).
pub fn run(args: Args) -> Result<ExitCode> {
    ms3l_ipc::shutdown::install();
    let topics = if args.topics.is_empty() {
        DEFAULT_TOPICS.iter().map(|t| t.to_string()).collect()
    } else {
        args.topics.iter().map(|t| t.trim().to_string()).filter(|t| !t.is_empty()).collect()
    };
    let config = ReplayConfig {
        log: args.log.clone(),
        pace: args.pace,
        topics,
        lockstep_timeout: Duration::from_millis(args.lockstep_timeout_ms.max(1)),
        repeat: args.repeat,
    };
    // A log of another format is refused before this process appears in the domain.
    replay::check(&config).with_context(|| format!("replaying {}", args.log.display()))?;
    let ipc = Ipc::new("replay").context("join the iceoryx2 domain")?;
    tracing::info!(log = %args.log.display(), prefix = ipc.config().prefix(), "replay up");
    let summary =
        replay::run(&ipc, &config).with_context(|| format!("replaying {}", args.log.display()))?;
    println!("{}", serde_json::to_string(&summary)?);
    Ok(ExitCode::SUCCESS)
}
