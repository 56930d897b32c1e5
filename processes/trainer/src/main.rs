//! `ms3l-trainer`: the lowest-priority process of the set. When `run/control` says an iteration's
//! data is closed, it trains π_θn on the aggregated D_n, then π_θr on D_r ∪ D_n with ε from the new
//! π_θn, into the next versioned folder (`models/model-0001/`, …), scores π_θn on the run's
//! held-out set (`datasets/heldout-*`, when the executor recorded one) into the folder's
//! `heldout.json` and `trainer/status`, and announces the complete folder on `policy/model`. Progress goes to `trainer/status`. SIGTERM stops it between two batches; the
//! last announced model stays the active one.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Parser;
use ms3l_ipc::topics::Delivery;
use ms3l_ipc::{Ipc, shutdown};
use ms3l_learn::device::DeviceChoice;
use ms3l_learn::retrain::{self, RetrainError};
use ms3l_learn::train::{Hooks, TrainError};
use ms3l_policy::profile::Profile;
use ms3l_policy::protocol::RunLayout;
use ms3l_runtime::priority;
use ms3l_schemas::*;
use ms3l_trainer::{announcement, job_for, score_heldout};

#[derive(Parser)]
#[command(name = "ms3l-trainer", version, about = "Retrains the networks from recorded data")]
struct Args {
    /// Profile with the training hyper-parameters (`quick`, `code`, `paper`, a path).
    #[arg(long, default_value = "code")]
    preset: String,
    /// The run folder (datasets/, models/); default: `$MS3L_RUN_DIR` (set by `ms3l launch`).
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// libtorch threads (default: every core; the trainer runs at SCHED_IDLE, so it only gets
    /// what the real-time set leaves).
    #[arg(long)]
    threads: Option<i32>,
    /// cpu or auto (CUDA when present).
    #[arg(long, default_value = "auto")]
    device: DeviceChoice,
    /// Scheduling class: `background` (SCHED_IDLE, else nice 19: only CPU time nothing else
    /// wants, so it never slows the robot, and under a lasting load it does not train) or
    /// `normal` (a training workstation, or a test that measures the training, not the load).
    #[arg(long, default_value = "background", value_parser = background_or_normal)]
    priority: priority::PriorityClass,
    /// Train off board: follow robots through S3-compatible storage and Zenoh (see `--robots`),
    /// not this machine's `run/control`.
    #[arg(long)]
    remote: bool,
    /// With --remote: the robots to follow, e.g. `a,b` (default: every robot present on Zenoh).
    #[arg(long, value_delimiter = ',')]
    robots: Vec<String>,
    /// With --remote: the working folder (mirrored data, checkpoints); default `fleet-work`.
    #[arg(long, default_value = "fleet-work")]
    work: PathBuf,
    // With --remote: where the store is (its credentials from the environment or the file).
    #[command(flatten)]
    store: ms3l_fleet::config::StoreFlags,
    // With --remote: where Zenoh is.
    #[command(flatten)]
    bus: ms3l_fleet::bus::BusFlags,
    /// With --remote: no Zenoh (needs --robots; the store is polled).
    #[arg(long)]
    no_zenoh: bool,
    /// With --remote: seconds between two looks at the store without an announcement.
    #[arg(long, default_value_t = 5.0)]
    every_s: f64,
    /// With --remote: exit after this many trainings (their outcomes as JSON lines on stdout).
    #[arg(long)]
    max_trainings: Option<u32>,
}

/// `--remote`: the trainer on a workstation (`ms3l_trainer::remote`).
fn remote(args: &Args, profile: Profile) -> Result<()> {
    use ms3l_fleet::bus::Bus;
    use ms3l_fleet::config::StoreConfig;
    let config = StoreConfig::resolve(&args.store, |k| std::env::var(k).ok())?;
    let store = ms3l_fleet::store::Store::new(&config)?;
    let bus = if args.no_zenoh {
        anyhow::ensure!(!args.robots.is_empty(), "--no-zenoh needs --robots: presence is on Zenoh");
        None
    } else {
        Some(Bus::open(&args.bus).context("joining Zenoh")?)
    };
    let opts = ms3l_trainer::remote::RemoteOptions {
        robots: (!args.robots.is_empty()).then(|| args.robots.clone()),
        work: args.work.clone(),
        profile,
        device: args.device,
        every: Duration::from_secs_f64(args.every_s.max(0.1)),
        max_trainings: args.max_trainings,
    };
    tracing::info!(
        endpoint = config.endpoint,
        bucket = config.bucket,
        robots = ?opts.robots,
        work = %opts.work.display(),
        "remote trainer up"
    );
    let done = ms3l_trainer::remote::run(&opts, &store, bus.as_ref(), shutdown::flag())?;
    for t in done {
        println!("{}", serde_json::to_string(&t)?);
    }
    Ok(())
}

/// With `--priority background`, every thread of the trainer from now on at SCHED_IDLE (else
/// nice 19), and so every thread libtorch starts later (the launcher does the same at the first
/// beat of a `background` process).
fn background(args: &Args) {
    if args.priority == priority::PriorityClass::Background {
        match priority::move_to_background(std::process::id()) {
            Ok(threads) => tracing::debug!(threads, "trainer in the background"),
            Err(e) => tracing::warn!("trainer: cannot move to the background: {e}"),
        }
    }
}

/// `--priority`: a trainer is never real-time.
fn background_or_normal(s: &str) -> Result<priority::PriorityClass, String> {
    match s.parse()? {
        priority::PriorityClass::Realtime => Err("the trainer is background or normal".into()),
        class => Ok(class),
    }
}

fn main() -> Result<()> {
    ms3l_runtime::logging::init();
    let args = Args::parse();
    shutdown::install();
    let threads = args
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get() as i32));
    tch::set_num_threads(threads.max(1));
    ms3l_learn::device::tune_allocator();
    let profile = Profile::load(&args.preset).context("loading the profile")?;
    if args.remote {
        background(&args);
        return remote(&args, profile);
    }
    let root = match args
        .run_dir
        .clone()
        .or_else(|| std::env::var_os("MS3L_RUN_DIR").map(PathBuf::from))
    {
        Some(r) => r,
        None => anyhow::bail!("no run folder: pass --run-dir or start under `ms3l launch`"),
    };
    let layout = RunLayout::new(&root);
    let ipc = Ipc::new("trainer").context("join the iceoryx2 domain")?;
    let control = ipc.subscriber::<RunControl>(Delivery::Buffered(16))?;
    let status = ipc.publisher::<TrainerStatus>()?;
    let model = ipc.publisher::<ModelAnnounce>()?;
    // Beats while idle and on every batch; loading the data and scoring the held-out set beat
    // not at all, so the launch files give the trainer a long heartbeat timeout.
    let mut pulse = ms3l_runtime::heartbeat::Pulse::start(&ipc)?;
    tracing::info!(prefix = ipc.config().prefix(), run = %root.display(), threads, "trainer up");
    status.publish_now(&TrainerStatus::default())?;
    // Started up (libtorch, the profile, the topics) at normal priority, so a lasting load cannot
    // hold the launch back; the training from here on runs in the background.
    background(&args);
    // Read once, scored after every training.
    let heldout_set = ms3l_learn::heldout::HeldoutSet::new(layout.heldout_parts());
    let mut announced: Option<PathBuf> = None;
    // The last announced model's held-out skill ratio (overall, ω).
    let mut scored = (f32::NAN, f32::NAN);
    while !shutdown::requested() {
        pulse.beat()?;
        let Some((_, c)) = control.wait(Duration::from_millis(200))? else { continue };
        match c.command() {
            Ok(RunCommand::DatasetClosed) => {}
            Ok(_) => continue,
            Err(e) => {
                tracing::warn!(%e, "run/control: ignored");
                continue;
            }
        }
        // The model inference runs: the last one announced, or after a restart the newest
        // complete folder.
        let active = announced.clone().or_else(|| {
            layout.latest_model().map(|(_, dir)| dir).filter(|dir| {
                dir.join(ms3l_learn::policy::NAV_FILE).is_file()
                    && dir.join(ms3l_learn::policy::RECORD_FILE).is_file()
            })
        });
        let (version, job) = job_for(
            &layout,
            c.iteration,
            &profile.train,
            profile.experiment.retrain_epochs,
            active.as_deref(),
            args.device,
        );
        tracing::info!(
            iteration = c.iteration,
            version,
            nav = ?job.data,
            record = ?job.record_data,
            "training"
        );
        let started = Instant::now();
        let mut last_status = Instant::now() - Duration::from_secs(1);
        // The longest optimizer step, so a stop can be checked against max(1 s, one step).
        // (Time between two batch reports, so validation passes between epochs count too.)
        let mut last_batch_end: Option<Instant> = None;
        let mut longest_step = Duration::ZERO;
        let mut on_status = |s: &TrainerStatus| {
            if let Some(end) = last_batch_end {
                longest_step = longest_step.max(end.elapsed());
            }
            last_batch_end = Some(Instant::now());
            let _ = pulse.beat();
            // At most 10 reports a second: the visualizer wants progress, not every batch.
            if last_status.elapsed() >= Duration::from_millis(100) {
                // The running model's held-out score stays visible while the next one trains.
                let s =
                    TrainerStatus { heldout_skill: scored.0, heldout_omega_skill: scored.1, ..*s };
                let _ = status.publish_now(&s);
                last_status = Instant::now();
            }
        };
        let mut hooks = Hooks {
            iteration: c.iteration,
            status: Some(&mut on_status),
            stop: Some(shutdown::flag()),
        };
        let mut mean_label = None;
        let result = retrain::run(&job, &mut hooks, |data| {
            mean_label = Some(data.mean_label);
            tracing::info!(
                nav = data.nav,
                record = data.record,
                lost = data.lost,
                "samples loaded"
            );
        });
        match result {
            Ok(report) => {
                // Scored before the announcement, so the status that goes with it carries it.
                let heldout = match (mean_label, ms3l_learn::device::pick(args.device)) {
                    (Some(mean), Ok(device)) => {
                        match score_heldout(&job.out, &heldout_set, mean, device) {
                            Ok(score) => score,
                            Err(e) => {
                                tracing::warn!(error = %format!("{e:#}"), "held-out set not scored");
                                None
                            }
                        }
                    }
                    _ => None,
                };
                if let Some(h) = &heldout {
                    tracing::info!(
                        version,
                        skill = h.skill,
                        omega_skill = h.omega_skill,
                        turn_sign_agreement = h.turn_sign_agreement,
                        frames = h.samples,
                        "held-out set scored (skill < 1: better than the mean label)"
                    );
                }
                let idle = TrainerStatus {
                    iteration: c.iteration,
                    phase: TrainerPhase::Idle.raw(),
                    progress: 1.0,
                    samples: report.nav_train_samples as u64,
                    train_loss: report.nav_kept().map_or(f32::NAN, |e| e.train_loss as f32),
                    val_loss: report.nav_kept().map_or(f32::NAN, |e| e.val_loss as f32),
                    record_loss: report.record_kept().map_or(f32::NAN, |e| e.val_loss as f32),
                    heldout_skill: heldout.map_or(f32::NAN, |h| h.skill as f32),
                    heldout_omega_skill: heldout.map_or(f32::NAN, |h| h.omega_skill as f32),
                    ..Default::default()
                };
                // The final status goes first, so whoever waits for the model finds it current.
                status.publish_now(&idle)?;
                let announce =
                    announcement(version, c.iteration, &job.out).context("naming the new model")?;
                model.publish_now(&announce)?;
                announced = Some(job.out.clone());
                scored = (idle.heldout_skill, idle.heldout_omega_skill);
                tracing::info!(
                    version,
                    dir = %job.out.display(),
                    seconds = started.elapsed().as_secs_f64(),
                    epsilon_rate = report.epsilon_rate,
                    tau = report.tau,
                    "model announced"
                );
            }
            Err(RetrainError::Train(TrainError::Stopped)) => {
                tracing::info!(
                    stop_ms = shutdown::since_request().unwrap_or_default().as_secs_f64() * 1e3,
                    longest_step_ms = longest_step.as_secs_f64() * 1e3,
                    "stopped between two batches; the last announced model stays"
                );
                break;
            }
            // A failed iteration leaves the active model in place; the executor sees the Failed
            // phase instead of an announcement and reports it.
            Err(e) => {
                tracing::error!(error = %ms3l_runtime::logging::error_chain(&e), "training failed");
                // Without it the executor waited out its whole training limit (an hour).
                let failed = TrainerStatus {
                    iteration: c.iteration,
                    phase: TrainerPhase::Failed.raw(),
                    heldout_skill: scored.0,
                    heldout_omega_skill: scored.1,
                    ..Default::default()
                };
                status.publish_now(&failed)?;
            }
        }
    }
    Ok(())
}
