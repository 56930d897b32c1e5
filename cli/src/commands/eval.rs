//! `ms3l eval`: the paper's evaluation step for any checkpoint, or for the operator or π_s.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use ms3l_experiment::eval::{Driver, EvalOptions, Task, TaskReport, evaluate};

/// Runs a driver on the paper's tasks and reports distance and time to the first collision.
#[derive(clap::Args)]
pub struct Args {
    /// Checkpoint folder whose navigation net drives (else `--driver`).
    #[arg(long, conflicts_with = "driver")]
    pub model: Option<PathBuf>,
    /// A baseline instead of a model: `operator` (the simulated human) or `sensor` (π_s).
    #[arg(long)]
    pub driver: Option<String>,
    /// Tasks: busy-hallway, classroom, noise (default: all three), or hallway (the training route).
    #[arg(long, num_args = 1..)]
    pub task: Vec<Task>,
    /// Trials per task (seeds from --first-seed on).
    #[arg(long, default_value_t = 5)]
    pub trials: u32,
    /// Seed of the first trial.
    #[arg(long, default_value_t = 1000)]
    pub first_seed: u64,
    /// Episode length (s); the paper's cap is 250.
    #[arg(long, default_value_t = 250.0)]
    pub seconds: f64,
    /// Run every trial to the cap (total distance and collision count over the whole cap)
    /// instead of ending it at its first collision.
    #[arg(long)]
    pub to_cap: bool,
    /// Trials at once, each single-threaded (0: one per core); the numbers do not depend on it.
    #[arg(long, default_value_t = 0)]
    pub jobs: usize,
    /// Start poses per route direction, spread along the loop: trial k starts from pose k mod
    /// their number (0: every trial from the scene's own start).
    #[arg(long, default_value_t = 0)]
    pub start_poses: usize,
    /// Profile for π_s and the recovery.
    #[arg(long, default_value = "code")]
    pub preset: String,
    /// `auto` (CUDA when visible) or `cpu`.
    #[arg(long, default_value = "cpu")]
    pub device: ms3l_learn::device::DeviceChoice,
    /// Print the reports as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Runs `ms3l eval`.
pub fn run(args: Args) -> Result<ExitCode> {
    let driver = match (&args.model, args.driver.as_deref()) {
        (Some(dir), _) => Driver::Network(dir.clone()),
        (None, Some("operator")) => Driver::Operator,
        (None, Some("sensor")) => Driver::Sensor,
        (None, Some(other)) => anyhow::bail!("--driver {other:?}: operator or sensor"),
        (None, None) => anyhow::bail!("give --model DIR or --driver operator|sensor"),
    };
    anyhow::ensure!(args.trials >= 1, "--trials must be at least 1");
    let control = ms3l_policy::profile::Profile::load(&args.preset)?.control;
    // Tensor-sized blocks from a warm heap, as `ms3l train` does: without it glibc maps and
    // unmaps every activation, and the same training ran 1.7× slower here.
    ms3l_learn::device::tune_allocator();
    let device =
        ms3l_learn::device::pick(args.device).map_err(anyhow::Error::msg).context("device")?;
    let opts = EvalOptions {
        first_seed: args.first_seed,
        seconds: args.seconds,
        to_cap: args.to_cap,
        jobs: args.jobs,
        start_poses: args.start_poses,
        ..EvalOptions::new(control, args.trials)
    };
    let tasks = if args.task.is_empty() { Task::ALL.to_vec() } else { args.task.clone() };
    let bar = indicatif::ProgressBar::new(tasks.len() as u64 * args.trials as u64);
    if let Ok(style) = indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} trials {msg}")
    {
        bar.set_style(style);
    }
    let mut reports: Vec<TaskReport> = Vec::new();
    for task in tasks {
        let path = ms3l_sim::scene::resolve(task.scene())?;
        let scene = ms3l_sim::scene::load(&path)?;
        bar.set_message(task.name());
        let report = evaluate(task, &scene, &driver, device, &opts, |_, _| bar.inc(1))
            .with_context(|| format!("evaluating on {}", task.name()))?;
        reports.push(report);
    }
    bar.finish_and_clear();
    if args.json {
        println!("{}", serde_json::to_string_pretty(&reports)?);
    } else {
        println!(
            "| task | trials | distance to first collision (m) | along the route (m) | \
             time to first collision (s) | total distance (m) | collisions | trials with a collision |"
        );
        println!("|---|---|---|---|---|---|---|---|");
        for r in &reports {
            let ci = |s: &ms3l_experiment::eval::Summary| format!("{:.1} ± {:.1}", s.mean, s.ci95);
            println!(
                "| {} | {} | {} | {} | {} | {} | {} | {} |",
                r.task.name(),
                r.trials.len(),
                ci(&r.distance_to_first_collision_m),
                r.progress_to_first_collision_m.as_ref().map_or("–".into(), ci),
                ci(&r.time_to_first_collision_s),
                ci(&r.travelled_m),
                ci(&r.collisions),
                r.trials_with_collision
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}
