//! `ms3l probe teacher`: π_s against the net where the net fails (docs/teacher-probe.md).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use ms3l_experiment::episode::EpisodeOptions;
use ms3l_experiment::eval::Task;
use ms3l_experiment::probe::{ProbeJob, ProbeOptions, TeacherVariant, probe_all, table_markdown};
use ms3l_policy::protocol::RunLayout;
use ms3l_schemas::ControlMode;

/// What to probe.
#[derive(clap::Subcommand)]
pub enum Command {
    /// Branches the net's drives before each collision into π_s variants, the net and the
    /// operator; writes `probe.json` and `table.md` into `--out`, and each trial as it finishes
    /// into `--out/trials/` (a probe run again reads those back instead of driving them).
    Teacher(TeacherArgs),
}

/// `ms3l probe teacher`.
#[derive(clap::Args)]
pub struct TeacherArgs {
    /// The `ms3l experiment` folder whose nets drive (`seed-S/ms3l/models/…`).
    #[arg(long)]
    pub run: PathBuf,
    /// The experiment's preset (camera, depth, control, the evaluation's length).
    #[arg(long, default_value = "quick")]
    pub preset: String,
    /// Nets of seeds 0 … N−1.
    #[arg(long, default_value_t = 3)]
    pub seeds: u32,
    /// Model version that drives: 1 is π_θn⁰, the net whose drives make iteration 1's data.
    #[arg(long, default_value_t = 1)]
    pub model_version: u64,
    /// Trials per task and net (the evaluation's seeds, 1000 + 100·S + k).
    #[arg(long, default_value_t = 5)]
    pub trials: u32,
    /// Tasks (default: the paper's three).
    #[arg(long, num_args = 1..)]
    pub task: Vec<Task>,
    /// Trials at once, each single-threaded (0: one per core).
    #[arg(long, default_value_t = 0)]
    pub jobs: usize,
    /// Where `probe.json` and `table.md` go.
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs `ms3l probe`.
pub fn run(command: Command) -> Result<ExitCode> {
    match command {
        Command::Teacher(args) => teacher(args),
    }
}

fn teacher(args: TeacherArgs) -> Result<ExitCode> {
    let profile = ms3l_policy::profile::Profile::load(&args.preset)?;
    let cfg = &profile.experiment;
    let depth_mode: ms3l_sim::DepthMode =
        cfg.depth.parse().map_err(anyhow::Error::msg).context("the preset's depth mode")?;
    let tasks = if args.task.is_empty() { Task::ALL.to_vec() } else { args.task.clone() };
    let mut jobs = Vec::new();
    for task in &tasks {
        let scene = ms3l_sim::scene::load(&ms3l_sim::scene::resolve(task.scene())?)?;
        for s in 0..args.seeds {
            let model = RunLayout::new(args.run.join(format!("seed-{s}")).join("ms3l"))
                .model(args.model_version);
            anyhow::ensure!(
                model.is_dir(),
                "{}: no such model (run `ms3l experiment` first)",
                model.display()
            );
            for k in 0..args.trials {
                jobs.push(ProbeJob {
                    net_seed: s,
                    task: task.name().into(),
                    scene: scene.clone(),
                    model: model.clone(),
                    episode: EpisodeOptions {
                        seed: 1_000 + 100 * u64::from(s) + u64::from(k),
                        seconds: cfg.eval_s,
                        omega_noise_radps: task.omega_noise_radps(),
                        direction: ms3l_sim::Direction::Normal,
                        mode: ControlMode::Autonomous,
                        camera: (cfg.camera[0], cfg.camera[1]),
                        depth_mode,
                        control: profile.control,
                        record: None,
                        scene_name: task.scene().into(),
                        preset: args.preset.clone(),
                        iteration: 0,
                        stop_at_first_collision: true,
                        random_subset: None,
                        operator_labels: false,
                    },
                });
            }
        }
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let variants = TeacherVariant::declared();
    let bar = indicatif::ProgressBar::new(jobs.len() as u64);
    if let Ok(style) = indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} trials {msg}")
    {
        bar.set_style(style);
    }
    let workers = if args.jobs == 0 { super::cores() as usize } else { args.jobs };
    let on_trial = |job: &ProbeJob, t: &ms3l_experiment::probe::ProbeTrial| {
        bar.set_message(format!(
            "{} net {} trial {}: {} branch points",
            job.task,
            job.net_seed,
            t.trial_seed,
            t.points.len()
        ));
        bar.inc(1);
    };
    // Each trial is stored as it finishes, so a stopped probe resumes where it was.
    let store = args.out.join("trials");
    let probed =
        probe_all(&jobs, &variants, &ProbeOptions::default(), workers, Some(&store), &on_trial)
            .context("probing")?;
    bar.finish();
    let json = args.out.join("probe.json");
    std::fs::write(&json, serde_json::to_string_pretty(&probed)?)
        .with_context(|| format!("writing {}", json.display()))?;
    let table = table_markdown(&probed, &variants, &["code", "code-valid", "paper"]);
    let md = args.out.join("table.md");
    std::fs::write(&md, &table).with_context(|| format!("writing {}", md.display()))?;
    println!("{table}");
    Ok(ExitCode::SUCCESS)
}
