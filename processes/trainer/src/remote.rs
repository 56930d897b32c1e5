//! `ms3l-trainer --remote`: the trainer on a workstation, for one robot or a fleet.
//!
//! - **An iteration across robots.** Fleet iteration i is trained once every followed robot has
//!   closed its own iteration i in the store (`robots/<r>/closed/iteration-000i.json`); a robot
//!   that is ahead waits for the others, so robots run in lockstep by iteration, not by time.
//! - **Data.** Each robot keeps its own D_r (its own demonstration, route reversed) and its own
//!   D_n⁰ … D_nⁱ; π_θn trains on the union over robots of D_n⁰ … D_nⁱ, π_θr on the union of each
//!   robot's D_r ∪ D_n⁰ … D_nⁱ, with the same retrain job as the on-board trainer
//!   (`ms3l_learn::retrain`, warm-started from the running model as the profile says).
//! - **One model for the fleet.** Versions are one sequence in the store (`models/model-000v/`);
//!   each robot installs a fleet model as its own next local version (what its `policy/model`
//!   announces).
//! - **Rollout.** The new model is scored on every followed robot's held-out episodes, and so is
//!   the running (rolled-out) model, on the same frames; it goes into `models/current.json` only
//!   when its skill ratio is no worse ([`ms3l_fleet::models::rollout`]). Either way its files,
//!   its manifest and the decision for the iteration are stored and announced.
//! - **State** is the store's: on a restart the next iteration is the first without a decision.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use ms3l_fleet::bus::{self, Bus};
use ms3l_fleet::models::{
    self, CURRENT_KEY, ClosedIteration, ModelManifest, get_json, iteration_decision_key,
    model_manifest_key, put_json,
};
use ms3l_fleet::store::Store;
use ms3l_learn::device::DeviceChoice;
use ms3l_learn::heldout::{ALL_PARTS, HeldoutSet};
use ms3l_learn::policy::Policy;
use ms3l_learn::retrain::{self, TrainJob};
use ms3l_learn::train::Hooks;
use ms3l_policy::profile::Profile;
use ms3l_policy::protocol::{HELDOUT_PARTS, RunLayout, has_episodes};

/// How the remote trainer runs.
pub struct RemoteOptions {
    /// The robots followed (`None`: every robot present on Zenoh).
    pub robots: Option<Vec<String>>,
    /// Local working folder: `robots/<r>/` (the mirrored data), `models/` (checkpoints).
    pub work: PathBuf,
    /// Training hyper-parameters.
    pub profile: Profile,
    /// CPU or CUDA.
    pub device: DeviceChoice,
    /// Seconds between two looks at the store when no announcement comes.
    pub every: Duration,
    /// Stop after training this many iterations (tests, one-shot runs).
    pub max_trainings: Option<u32>,
}

/// One training's outcome.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Trained {
    /// The decision stored for the iteration.
    pub manifest: ModelManifest,
    /// Episodes and bytes fetched for it.
    pub fetched: u64,
    /// Bytes fetched.
    pub bytes: u64,
    /// Seconds from the last robot's closed iteration found to the decision stored.
    pub seconds: f64,
}

/// The fleet's state as the store says: the next iteration to train and the next free version.
pub fn resume(store: &Store) -> Result<(u32, u64, Option<ModelManifest>)> {
    let mut iteration = 0;
    let mut version = 0;
    while let Some(d) = get_json::<ModelManifest>(store, &iteration_decision_key(iteration))? {
        version = version.max(d.version);
        iteration += 1;
    }
    let current = get_json::<ModelManifest>(store, CURRENT_KEY)?;
    if let Some(c) = &current {
        version = version.max(c.version);
        // A crash between rolling a model out and storing its iteration's decision: the rolled-out
        // model is that decision (training the iteration again would answer it twice).
        if c.iteration >= iteration {
            put_json(store, &iteration_decision_key(c.iteration), c)?;
            iteration = c.iteration + 1;
        }
    }
    Ok((iteration, version + 1, current))
}

/// The robots to train `iteration` for, when all of them have closed it: `None` while one has not.
fn ready(
    store: &Store,
    robots: &BTreeSet<String>,
    iteration: u32,
) -> Result<Option<Vec<(String, ClosedIteration)>>, models::ModelError> {
    if robots.is_empty() {
        return Ok(None);
    }
    let mut out = Vec::new();
    for r in robots {
        match get_json::<ClosedIteration>(store, &models::closed_key(r, iteration))? {
            Some(c) => out.push((r.clone(), c)),
            None => return Ok(None),
        }
    }
    Ok(Some(out))
}

/// Runs until `shutdown` (or `max_trainings`); returns what it trained.
pub fn run(
    opts: &RemoteOptions,
    store: &Store,
    bus: Option<&Bus>,
    stop: &std::sync::atomic::AtomicBool,
) -> Result<Vec<Trained>> {
    let (mut iteration, mut version, mut current) = resume(store)?;
    tracing::info!(
        iteration,
        version,
        current = current.as_ref().map(|c| c.version),
        "fleet state read from the store"
    );
    let closed = bus.map(|b| b.subscribe("ms3l/*/closed")).transpose()?;
    let mut done = Vec::new();
    let mut next = Instant::now();
    let mut seen: BTreeSet<String> = BTreeSet::new();
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        if opts.max_trainings.is_some_and(|m| done.len() as u32 >= m) {
            break;
        }
        if let Some(sub) = &closed
            && sub.recv::<serde_json::Value>(Duration::from_millis(100)).is_some()
        {
            next = Instant::now();
        } else if closed.is_none() {
            std::thread::sleep(Duration::from_millis(100));
        }
        if Instant::now() < next {
            continue;
        }
        next = Instant::now() + opts.every;
        // Without --robots: every robot once present, kept (a robot whose link blinks is still
        // waited for, so no iteration trains without it and hands it a model mid-recording).
        if let (None, Some(b)) = (&opts.robots, bus) {
            match b.present_robots(Duration::from_millis(500)) {
                Ok(now) => {
                    for r in now {
                        if ms3l_fleet::journal::check_robot_id(&r).is_ok() && seen.insert(r.clone())
                        {
                            tracing::info!(robot = r, "robot present: followed from now on");
                        }
                    }
                }
                Err(e) => tracing::warn!("presence not read: {e}"),
            }
        }
        let robots: BTreeSet<String> = match &opts.robots {
            Some(list) => list.iter().cloned().collect(),
            None => seen.clone(),
        };
        let data = match ready(store, &robots, iteration) {
            Ok(Some(data)) => data,
            Ok(None) => continue,
            Err(e) => {
                tracing::warn!(iteration, "closed iterations not read, retrying: {e}");
                continue;
            }
        };
        let started = Instant::now();
        let trained =
            match train_iteration(opts, store, &data, iteration, version, current.as_ref()) {
                Ok(t) => t,
                Err(e) => {
                    tracing::warn!(iteration, "iteration not finished, retrying: {e:#}");
                    continue;
                }
            };
        if let Err(e) = put_json(store, &iteration_decision_key(iteration), &trained.manifest) {
            tracing::warn!(iteration, "decision not stored, retrying the iteration: {e}");
            continue;
        }
        if let Some(b) = bus
            && let Err(e) = b.announce(bus::FLEET_MODEL, &trained.manifest)
        {
            tracing::warn!("model announcement not sent: {e}");
        }
        tracing::info!(
            iteration,
            version = trained.manifest.version,
            rolled_out = trained.manifest.rolled_out,
            reason = trained.manifest.reason,
            seconds = started.elapsed().as_secs_f64(),
            "iteration done"
        );
        if trained.manifest.rolled_out {
            current = Some(trained.manifest.clone());
        }
        if trained.manifest.version > 0 {
            version = trained.manifest.version + 1;
        }
        iteration += 1;
        done.push(Trained { seconds: started.elapsed().as_secs_f64(), ..trained });
    }
    Ok(done)
}

/// Mirrors every robot's data of `iteration`, trains, scores, stores the model and decides its
/// rollout. A training that fails, or data a robot put up that cannot be used (a digest that does
/// not match, a manifest that names what it may not), is a decision too (version 0, not rolled out,
/// the error as the reason), so the robots waiting for it go on with the running model. An error
/// that may pass (the store unreachable) is returned, for the iteration to be tried again.
fn train_iteration(
    opts: &RemoteOptions,
    store: &Store,
    data: &[(String, ClosedIteration)],
    iteration: u32,
    version: u64,
    current: Option<&ModelManifest>,
) -> Result<Trained> {
    let robots: Vec<String> = data.iter().map(|(r, _)| r.clone()).collect();
    let failed = |reason: String| ModelManifest {
        version: 0,
        iteration,
        robots: robots.clone(),
        samples: 0,
        val_loss: None,
        files: vec![],
        heldout_skill: None,
        heldout_omega_skill: None,
        running_skill: None,
        running_version: current.map_or(0, |c| c.version),
        rolled_out: false,
        reason,
    };
    let (mut fetched, mut bytes) = (0, 0);
    for (robot, c) in data {
        let root = opts.work.join("robots").join(robot);
        match ms3l_fleet::mirror::mirror(store, robot, c, &root) {
            Ok(r) => {
                fetched += r.fetched;
                bytes += r.bytes;
                tracing::info!(
                    robot,
                    iteration,
                    fetched = r.fetched,
                    bytes = r.bytes,
                    present = r.present,
                    "data mirrored"
                );
            }
            Err(ms3l_fleet::models::ModelError::Store(e)) if e.is_transient() => {
                return Err(
                    anyhow::Error::new(e).context(format!("mirroring robot {robot}'s data"))
                );
            }
            Err(e) => {
                tracing::error!(robot, iteration, "robot's data refused: {e}");
                let why = format!("robot {robot}'s data refused: {e}");
                return Ok(Trained { manifest: failed(why), fetched, bytes, seconds: 0.0 });
            }
        }
    }
    let layouts: Vec<RunLayout> =
        robots.iter().map(|r| RunLayout::new(opts.work.join("robots").join(r))).collect();
    let nav: Vec<PathBuf> = layouts
        .iter()
        .flat_map(|l| l.nav_training_data(iteration))
        .filter(|d| has_episodes(d))
        .collect();
    let record: Vec<PathBuf> = if layouts.iter().any(|l| has_episodes(&l.record_dataset())) {
        layouts
            .iter()
            .flat_map(|l| l.record_training_data(iteration))
            .filter(|d| has_episodes(d))
            .collect()
    } else {
        vec![]
    };
    // The running model, fetched when this workstation has no copy (a new trainer host).
    let running_dir = match current {
        Some(c) => {
            let dir = local_model(&opts.work, c.version);
            if !dir.join(ms3l_learn::policy::NAV_FILE).is_file() {
                ms3l_fleet::models::fetch_into(store, c, &dir)
                    .with_context(|| format!("fetching the running model {}", c.version))?;
            }
            Some(dir)
        }
        None => None,
    };
    let mut config = opts.profile.train.clone();
    let init = match (opts.profile.experiment.retrain_epochs, &running_dir) {
        (Some(epochs), Some(dir)) if iteration > 0 && dir.is_dir() => {
            config.epochs = epochs;
            Some(dir.clone())
        }
        _ => None,
    };
    let out = local_model(&opts.work, version);
    let _ = std::fs::remove_dir_all(&out);
    let job = TrainJob {
        data: nav,
        record_data: record,
        config,
        out: out.clone(),
        init,
        device: opts.device,
        iteration,
        require_learning: true,
    };
    let mut mean_label = None;
    let mut last_log = Instant::now();
    let mut on_status = |s: &ms3l_schemas::TrainerStatus| {
        if last_log.elapsed() > Duration::from_secs(10) {
            tracing::info!(epoch = s.epoch, epochs = s.epochs, progress = s.progress, "training");
            last_log = Instant::now();
        }
    };
    let mut hooks = Hooks { iteration, status: Some(&mut on_status), stop: None };
    let report = match retrain::run(&job, &mut hooks, |d| mean_label = Some(d.mean_label)) {
        Ok(r) => r,
        Err(e) => {
            let why = ms3l_runtime::logging::error_chain(&e);
            tracing::error!(iteration, error = why, "training failed: the running model stays");
            return Ok(Trained {
                manifest: failed(format!("training failed: {why}")),
                fetched,
                bytes,
                seconds: 0.0,
            });
        }
    };
    let judged = Candidate {
        dir: &out,
        version,
        iteration,
        samples: report.nav_train_samples as u64,
        val_loss: report.nav_kept().map(|e| e.val_loss),
        mean_label: mean_label.unwrap_or([0.0, 0.0]),
    };
    let manifest = judge_and_store(store, &opts.work, &robots, &judged, current, opts.device)?;
    Ok(Trained { manifest, fetched, bytes, seconds: 0.0 })
}

/// A trained checkpoint waiting for its rollout decision.
pub struct Candidate<'a> {
    /// Its folder.
    pub dir: &'a Path,
    /// The fleet version it gets.
    pub version: u64,
    /// The fleet iteration it was trained after.
    pub iteration: u32,
    /// Navigation samples it trained on.
    pub samples: u64,
    /// π_θn's kept validation MSE.
    pub val_loss: Option<f64>,
    /// Its training data's mean label (what the skill ratios are against).
    pub mean_label: [f64; 2],
}

/// Scores `candidate` and the running model on every robot's held-out episodes (mirrored under
/// `work/robots/<r>/`), applies the rollout rule, puts the candidate's files and manifest into
/// the store and, when it goes out, `models/current.json`. Returns the manifest.
pub fn judge_and_store(
    store: &Store,
    work: &Path,
    robots: &[String],
    candidate: &Candidate<'_>,
    current: Option<&ModelManifest>,
    device: DeviceChoice,
) -> Result<ModelManifest> {
    let parts: Vec<(String, PathBuf)> = robots
        .iter()
        .flat_map(|r| {
            let layout = RunLayout::new(work.join("robots").join(r));
            HELDOUT_PARTS.iter().map(move |(p, _)| (format!("{r}-{p}"), layout.heldout_dataset(p)))
        })
        .collect();
    let set = HeldoutSet::new(parts);
    let device = ms3l_learn::device::pick(device).map_err(anyhow::Error::msg)?;
    let mean = candidate.mean_label;
    let (skill, omega_skill) = match crate::score_heldout(candidate.dir, &set, mean, device) {
        Ok(s) => (s.map(|s| s.skill), s.map(|s| s.omega_skill)),
        Err(e) => {
            tracing::warn!("new model not scored: {e:#}");
            (None, None)
        }
    };
    let running_version = current.map_or(0, |c| c.version);
    let running_dir = local_model(work, running_version);
    let running = if current.is_some() && running_dir.is_dir() {
        score_all(&running_dir, &set, mean, device)
    } else {
        None
    };
    let (rolled_out, reason) = models::rollout(skill, running, running_version);
    let files = models::upload_model(store, candidate.version, candidate.dir)?;
    let manifest = ModelManifest {
        version: candidate.version,
        iteration: candidate.iteration,
        robots: robots.to_vec(),
        samples: candidate.samples,
        val_loss: candidate.val_loss,
        files,
        heldout_skill: skill,
        heldout_omega_skill: omega_skill,
        running_skill: running,
        running_version,
        rolled_out,
        reason,
    };
    put_json(store, &model_manifest_key(candidate.version), &manifest)?;
    if rolled_out {
        put_json(store, CURRENT_KEY, &manifest)?;
    }
    Ok(manifest)
}

/// The running model scored on `set` (overall skill), without touching its folder.
fn score_all(dir: &Path, set: &HeldoutSet, mean: [f64; 2], device: tch::Device) -> Option<f64> {
    let (policy, _) = Policy::load(dir, device).ok()?;
    let scores = set.score(&policy, mean).ok()?;
    scores.into_iter().find(|p| p.part == ALL_PARTS).map(|p| p.score.skill)
}

/// Where the trainer keeps fleet version `version`'s checkpoint.
pub fn local_model(work: &Path, version: u64) -> PathBuf {
    work.join("models").join(format!("model-{version:04}"))
}
