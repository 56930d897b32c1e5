//! `ms3l-uplink`: on the robot, at normal priority, puts every closed episode of the run folder's
//! datasets into S3-compatible storage under `robots/<robot-id>/…`, with its index entry, each
//! once, verified by its SHA-256 (`ms3l_fleet::journal`). When `run/control` says an iteration's
//! data is closed it writes the robot's closed-iteration manifest into the store and announces it
//! on Zenoh (`ms3l/<robot>/closed`), holding a liveliness token (`ms3l/<robot>/alive`) meanwhile.
//! With `--follow-models` it stands in for the on-board trainer: it installs the fleet's
//! rolled-out model (verified, atomically, `ms3l_fleet::models`) and announces it on
//! `policy/model`, and tells the executor on `trainer/status` when the remote trainer did not
//! roll a model out. Credentials come from the environment or `--store-config`, never from the
//! command line.

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Parser;
use ms3l_fleet::bus::{self, Bus, BusFlags};
use ms3l_fleet::config::{StoreConfig, StoreFlags};
use ms3l_fleet::journal::{self, Journal};
use ms3l_fleet::models::{
    self, Installed, ModelError, ModelFollower, ModelManifest, RobotModelMsg,
};
use ms3l_fleet::store::Store;
use ms3l_ipc::topics::Delivery;
use ms3l_ipc::{Ipc, shutdown};
use ms3l_schemas::{FixedPath, ModelAnnounce, RunCommand, RunControl, TrainerPhase, TrainerStatus};

#[derive(Parser)]
#[command(
    name = "ms3l-uplink",
    version,
    about = "The robot's datasets into S3-compatible storage, its models back"
)]
struct Args {
    /// This robot's name in the store and on Zenoh (`[a-z0-9_-]+`).
    #[arg(long)]
    robot: String,
    /// Run folder (its `datasets/` is uploaded, models are installed into its `models/`, the
    /// journal goes in `uplink/`); default `$MS3L_RUN_DIR`.
    #[arg(long)]
    run_dir: Option<PathBuf>,
    #[command(flatten)]
    store: StoreFlags,
    #[command(flatten)]
    bus: BusFlags,
    /// No Zenoh at all: no presence, no announcements (the trainer finds the data by looking at
    /// the store).
    #[arg(long)]
    no_zenoh: bool,
    /// Install the fleet's rolled-out models and announce them to inference (the robot trains
    /// off board: run no `ms3l-trainer` in the set).
    #[arg(long)]
    follow_models: bool,
    /// Seconds between two passes over the datasets and looks at the store's models.
    #[arg(long, default_value_t = 5.0)]
    every_s: f64,
    /// One pass, then exit (its report as JSON on stdout).
    #[arg(long)]
    once: bool,
    /// Go back to the fleet model installed before the running one, announce it to inference and
    /// hold there (the version left is not installed again; a newer one is), then exit.
    #[arg(long)]
    rollback: bool,
}

fn main() -> ExitCode {
    ms3l_runtime::logging::init();
    let args = Args::parse();
    shutdown::install();
    match uplink(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn announcement(i: &Installed, iteration: u32) -> Result<ModelAnnounce> {
    let path = |file: &str| FixedPath::new(&i.dir.join(file).display().to_string());
    Ok(ModelAnnounce {
        version: i.local,
        iteration,
        _pad: 0,
        nav_path: path("nav.safetensors")?,
        record_path: path("record.safetensors")?,
    })
}

fn uplink(args: &Args) -> Result<()> {
    journal::check_robot_id(&args.robot)?;
    let run_dir = match &args.run_dir {
        Some(d) => d.clone(),
        None => PathBuf::from(
            std::env::var("MS3L_RUN_DIR").context("no --run-dir and no MS3L_RUN_DIR")?,
        ),
    };
    let state_dir = run_dir.join("uplink");
    let mut follower = ModelFollower::new(&run_dir, &state_dir);
    if args.rollback {
        return roll_back(args, &mut follower);
    }
    let config = StoreConfig::resolve(&args.store, |k| std::env::var(k).ok())?;
    let store = Store::new(&config)?;
    let datasets = run_dir.join("datasets");
    let mut journal = Journal::open(&state_dir)?;
    tracing::info!(
        robot = args.robot,
        endpoint = config.endpoint,
        bucket = config.bucket,
        datasets = %datasets.display(),
        journaled = journal.len(),
        follow_models = args.follow_models,
        "uplink up"
    );
    if args.once {
        let report = journal::sync(&store, &mut journal, &datasets, &args.robot)?;
        println!("{}", serde_json::to_string(&report)?);
        return Ok(());
    }
    let ipc = Ipc::new("uplink").context("join the iceoryx2 domain")?;
    let mut pulse = ms3l_runtime::heartbeat::Pulse::start(&ipc)?;
    let control = ipc.subscriber::<RunControl>(Delivery::Buffered(16))?;
    let (status, model) = if args.follow_models {
        (Some(ipc.publisher::<TrainerStatus>()?), Some(ipc.publisher::<ModelAnnounce>()?))
    } else {
        (None, None)
    };
    let bus =
        if args.no_zenoh { None } else { Some(Bus::open(&args.bus).context("joining Zenoh")?) };
    let _presence = bus.as_ref().map(|b| b.declare_present(&args.robot)).transpose()?;
    let fleet_models = bus.as_ref().map(|b| b.subscribe(bus::FLEET_MODEL)).transpose()?;
    let every = Duration::from_secs_f64(args.every_s.max(0.1));
    let mut next = Instant::now();
    // Iterations closed on the robot whose manifest is not in the store yet.
    let mut to_close: BTreeSet<u32> = BTreeSet::new();
    // The iteration whose training outcome the executor waits for.
    let mut awaiting: Option<u32> = None;
    while !shutdown::requested() {
        pulse.beat()?;
        while let Some((_, c)) = control.receive()? {
            if c.command() == Ok(RunCommand::DatasetClosed) {
                to_close.insert(c.iteration);
                awaiting = Some(c.iteration);
                next = Instant::now();
            }
        }
        if let Some(sub) = &fleet_models
            && !sub.drain::<ModelManifest>().is_empty()
        {
            next = Instant::now();
        }
        if Instant::now() < next {
            std::thread::sleep(Duration::from_millis(50));
            continue;
        }
        next = Instant::now() + every;
        // One failed pass (a bad index, the journal's disk) must not stop the models below.
        let report = journal::sync_until(&store, &mut journal, &datasets, &args.robot, || {
            let _ = pulse.beat();
            shutdown::requested()
        })
        .and_then(|mut r| {
            // Files a crash cut short: those the recorder moved on from, and at an iteration's
            // close every unindexed one.
            let closing = !to_close.is_empty();
            journal::sync_cut(&store, &mut journal, &datasets, &args.robot, closing, &mut r)?;
            Ok(r)
        })
        .inspect_err(|e| tracing::warn!("uplink pass failed: {e}"))
        .ok();
        if let Some(report) = &report
            && report.sent > 0
        {
            tracing::info!(?report, "uplink pass");
            announce(&bus, &bus::uploaded_key(&args.robot), report);
        }
        // Closed only once every episode is up: one left behind (refused, unreadable) would be
        // missing from the iteration's data.
        if report.as_ref().is_some_and(|r| r.left == 0 && r.failed == 0) {
            while let Some(&i) = to_close.first() {
                let closed = models::closed_from_journal(&journal, &args.robot, i);
                let put = models::put_json(&store, &models::closed_key(&args.robot, i), &closed)
                    .and_then(|()| {
                        models::put_json(&store, &models::latest_closed_key(&args.robot), &closed)
                    });
                if let Err(e) = put {
                    tracing::warn!(iteration = i, "closed manifest not stored yet: {e}");
                    break;
                }
                tracing::info!(
                    iteration = i,
                    episodes = closed.episodes.len(),
                    "iteration closed in the store"
                );
                announce(&bus, &bus::closed_key(&args.robot), &closed);
                to_close.remove(&i);
            }
        } else if !to_close.is_empty()
            && let Some(r) = &report
        {
            tracing::warn!(
                left = r.left,
                failed = r.failed,
                "iteration not closed: episodes not up yet"
            );
        }
        let (Some(status), Some(model)) = (&status, &model) else { continue };
        // The executor's subscribers are told of a model (installed now, or installed before it
        // asked: a robot that joined late or restarted) and of a training that gave it none.
        let tell_installed = |installed: &Installed, m: &ModelManifest| {
            let told = status
                .publish_now(&TrainerStatus {
                    iteration: m.iteration,
                    phase: TrainerPhase::Idle.raw(),
                    progress: 1.0,
                    samples: m.samples,
                    val_loss: m.val_loss.map_or(f32::NAN, |v| v as f32),
                    heldout_skill: m.heldout_skill.map_or(f32::NAN, |v| v as f32),
                    heldout_omega_skill: m.heldout_omega_skill.map_or(f32::NAN, |v| v as f32),
                    ..Default::default()
                })
                .map_err(anyhow::Error::from)
                .and_then(|_| Ok(model.publish_now(&announcement(installed, m.iteration)?)?));
            if let Err(e) = told {
                tracing::error!("model {} installed but not announced: {e:#}", m.version);
            }
        };
        let tell_failed = |i: u32| {
            let failed = TrainerStatus {
                iteration: i,
                phase: TrainerPhase::Failed.raw(),
                ..Default::default()
            };
            if let Err(e) = status.publish_now(&failed) {
                tracing::error!("training outcome not announced: {e}");
            }
        };
        match follower.check(&store) {
            Ok(Some((installed, m))) => {
                tracing::info!(version = m.version, local = installed.local, dir = %installed.dir.display(), "fleet model installed");
                tell_installed(&installed, &m);
                if awaiting.is_some_and(|i| m.iteration >= i) {
                    awaiting = None;
                }
                announce(
                    &bus,
                    &bus::robot_model_key(&args.robot),
                    &RobotModelMsg {
                        robot: args.robot.clone(),
                        event: "installed".into(),
                        version: m.version,
                        local: installed.local,
                        reason: m.reason.clone(),
                    },
                );
            }
            Ok(None) => {}
            Err(e @ ModelError::Digest { .. }) => {
                tracing::error!("{e}");
                let version = match &e {
                    ModelError::Digest { version, .. } => *version,
                    _ => 0,
                };
                // The executor gets no model for what it waits for: it goes on with the running one.
                if let Some(i) = awaiting.take() {
                    tell_failed(i);
                }
                announce(
                    &bus,
                    &bus::robot_model_key(&args.robot),
                    &RobotModelMsg {
                        robot: args.robot.clone(),
                        event: "refused".into(),
                        version,
                        local: 0,
                        reason: e.to_string(),
                    },
                );
            }
            Err(e) => tracing::warn!("models not checked: {e}"),
        }
        if let Some(i) = awaiting {
            match models::get_json::<ModelManifest>(&store, &models::iteration_decision_key(i)) {
                // A training that rolled nothing out: the executor goes on with the running model.
                Ok(Some(d)) if !d.rolled_out => {
                    tracing::warn!(
                        iteration = i,
                        version = d.version,
                        reason = d.reason,
                        "no new model after this iteration"
                    );
                    tell_failed(i);
                    awaiting = None;
                }
                // Rolled out, and this robot already runs it or a later one (installed before the
                // executor asked): announced again, so the executor does not wait for nothing.
                Ok(Some(d)) => {
                    if let Some((installed, m)) = follower.running()
                        && m.version >= d.version
                    {
                        tell_installed(&installed, &m);
                        awaiting = None;
                    }
                }
                Ok(None) => {}
                Err(e) => tracing::warn!("training outcome not read: {e}"),
            }
        }
    }
    Ok(())
}

/// `--rollback`: installs the previous fleet model again and announces it to the running set.
fn roll_back(args: &Args, follower: &mut ModelFollower) -> Result<()> {
    let Some((installed, m)) = follower.roll_back()? else {
        anyhow::bail!("no older fleet model is installed to roll back to");
    };
    let ipc = Ipc::new("uplink-rollback").context("join the iceoryx2 domain")?;
    let model = ipc.publisher::<ModelAnnounce>()?;
    model.publish_now(&announcement(&installed, m.iteration)?)?;
    if !args.no_zenoh
        && let Ok(b) = Bus::open(&args.bus)
    {
        let msg = RobotModelMsg {
            robot: args.robot.clone(),
            event: "rolled_back".into(),
            version: m.version,
            local: installed.local,
            reason: String::new(),
        };
        let _ = b.announce(&bus::robot_model_key(&args.robot), &msg);
    }
    let out =
        serde_json::json!({"version": m.version, "local": installed.local, "dir": installed.dir});
    println!("{out}");
    Ok(())
}

/// Publishes `msg` on Zenoh when there is a session; a failure is logged (announcements are hints).
fn announce<T: serde::Serialize>(bus: &Option<Bus>, key: &str, msg: &T) {
    if let Some(b) = bus
        && let Err(e) = b.announce(key, msg)
    {
        tracing::warn!("announcement not sent: {e}");
    }
}
