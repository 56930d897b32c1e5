//! `ms3l experiment`: the whole MS3L protocol in-process, with its report (`ms3l_experiment`).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use ms3l_experiment::{Event, ExperimentOptions, run as run_experiment};

/// Runs the paper's protocol (demonstration, k self-supervised iterations, DAgger, β study, the
/// comparison) in the simulator and writes the report into `--out`.
#[derive(clap::Args)]
pub struct Args {
    /// `quick` (≈ 25 min for 2 seeds on 2 cores), `paper-cpu` (the paper's schedule, ≈ 1 h a
    /// seed), `selective`, `code`, `paper`, `tiny` (seconds, for tests) or
    /// a .toml profile; its `[experiment]` section sets the schedule.
    #[arg(long, default_value = "quick")]
    pub preset: String,
    /// The run folder; a folder of an interrupted run with the same preset is resumed.
    #[arg(long)]
    pub out: PathBuf,
    /// Independent repetitions of the whole protocol.
    #[arg(long, default_value_t = 1)]
    pub seeds: u32,
    /// `auto` (CUDA when visible) or `cpu`.
    #[arg(long, default_value = "auto")]
    pub device: ms3l_learn::device::DeviceChoice,
    /// Stop each seed after pre-training and its evaluation: the demonstration, the held-out
    /// set, π_θn⁰'s skill ratio and its distance in the hallway (how a training setting is judged).
    #[arg(long)]
    pub pretrain_only: bool,
}

/// Runs `ms3l experiment`.
pub fn run(args: Args) -> Result<ExitCode> {
    anyhow::ensure!(args.seeds >= 1, "--seeds must be at least 1");
    // Tensor-sized blocks from a warm heap, as `ms3l train` does: without it glibc maps and
    // unmaps every activation, and the same training ran 1.7× slower here.
    ms3l_learn::device::tune_allocator();
    let profile = ms3l_policy::profile::Profile::load(&args.preset)?;
    let options = ExperimentOptions {
        preset: args.preset.clone(),
        profile,
        out: args.out.clone(),
        seeds: args.seeds,
        device: args.device,
        stop_after: None,
        pretrain_only: args.pretrain_only,
    };
    let bars = indicatif::MultiProgress::new();
    let steps = bars.add(indicatif::ProgressBar::new(0));
    let inner = bars.add(indicatif::ProgressBar::new(0));
    if let Ok(style) = indicatif::ProgressStyle::with_template(
        "{elapsed_precise} [{bar:30}] step {pos}/{len} {msg}",
    ) {
        steps.set_style(style);
    }
    if let Ok(style) =
        indicatif::ProgressStyle::with_template("           [{bar:30}] {pos}/{len} {msg}")
    {
        inner.set_style(style);
    }
    let mut on_event = |e: Event<'_>| match e {
        Event::Step { index, total, name, reused } => {
            steps.set_length(total as u64);
            steps.set_position(index as u64);
            steps.set_message(if reused { format!("{name} (reused)") } else { name.to_string() });
            inner.reset();
            if !reused {
                tracing::info!(step = name, "{}/{}", index + 1, total);
            }
        }
        Event::Progress { done, total, unit } => {
            inner.set_length(total);
            inner.set_position(done);
            inner.set_message(unit);
        }
    };
    let outcome = run_experiment(&options, &mut on_event)
        .with_context(|| format!("experiment in {}", args.out.display()))?;
    steps.finish_and_clear();
    inner.finish_and_clear();
    println!(
        "{} steps ({} run now, {} reused); report: {}",
        outcome.steps.len(),
        outcome.fresh,
        outcome.steps.len() - outcome.fresh,
        args.out.join("report.md").display()
    );
    Ok(ExitCode::SUCCESS)
}
