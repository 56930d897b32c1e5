//! `ms3l-protocol` / `ms3l protocol`: the executor of the MS3L loop over a running process set (started by
//! `ms3l launch launch/train.toml`, which runs this as its last process).

use std::path::PathBuf;
use std::process::ExitCode;

use crate::{self as executor, Limits};
use anyhow::{Context, Result};
use ms3l_ipc::Ipc;
use ms3l_policy::protocol::{RunLayout, Schedule};

/// Drives collection, training, self-supervised iterations and evaluations over `run/control`.
#[derive(clap::Args)]
pub struct Args {
    /// The run folder (default: `$MS3L_RUN_DIR`, set by `ms3l launch`).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Seconds of the operator's forward demonstration (D_n⁰).
    #[arg(long, default_value_t = 90.0)]
    pub demo_s: f64,
    /// Seconds of the operator's reversed drive (D_r).
    #[arg(long, default_value_t = 45.0)]
    pub reverse_s: f64,
    /// Self-supervised iterations k.
    #[arg(long, default_value_t = 1)]
    pub iterations: u32,
    /// Seconds of each self-supervised episode.
    #[arg(long, default_value_t = 60.0)]
    pub iteration_s: f64,
    /// Seconds of the autonomous evaluation after each training (0: none).
    #[arg(long, default_value_t = 30.0)]
    pub eval_s: f64,
    /// Seconds of each part of the held-out set (the route forward and reversed, other seeds),
    /// on which the trainer scores every new model (0: none).
    #[arg(long, default_value_t = 30.0)]
    pub heldout_s: f64,
    /// Base seed of the episodes.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// Runs the protocol; prints a line per phase and the summary table.
pub fn run(args: Args) -> Result<ExitCode> {
    let root = args
        .run_dir
        .clone()
        .or_else(|| std::env::var_os("MS3L_RUN_DIR").map(PathBuf::from))
        .context("no run folder: pass --run-dir or start under `ms3l launch`")?;
    ms3l_ipc::shutdown::install();
    let layout = RunLayout::new(&root);
    let schedule = Schedule {
        demo_s: args.demo_s,
        reverse_s: args.reverse_s,
        iterations: args.iterations,
        iteration_s: args.iteration_s,
        eval_s: args.eval_s,
        heldout_s: args.heldout_s,
        seed: args.seed,
    };
    let ipc = Ipc::new("executor").context("join the iceoryx2 domain")?;
    let started = std::time::Instant::now();
    let summary = executor::run(&ipc, &layout, &schedule, Limits::default(), |line| {
        println!("[{:>5.0} s] {line}", started.elapsed().as_secs_f64());
    })?;
    let md = executor::write_summary(&root, &summary)?;
    println!("\n{}", executor::table(&summary));
    println!("summary: {}", md.display());
    Ok(ExitCode::SUCCESS)
}
