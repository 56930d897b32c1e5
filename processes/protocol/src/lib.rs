//! The live executor of the MS3L protocol: walks `ms3l_policy::protocol::Schedule` over the running
//! process set. Every phase switch is a `run/control` message; every wait is on a topic (the
//! simulator's truth for the end of an episode, `recorder/status` for a closed file,
//! `policy/model` for new weights), never on files or sleeps.

pub mod cli;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use ms3l_ipc::topics::Delivery;
use ms3l_ipc::{Ipc, Publisher, Subscriber, shutdown};
use ms3l_policy::protocol::{Phase, RunLayout, Schedule};
use ms3l_schemas::*;

/// One episode's outcome, from the simulator's ground truth and the recorder's report.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct EpisodeOutcome {
    /// The phase's name.
    pub phase: String,
    /// Control mode.
    pub mode: String,
    /// MS3L iteration.
    pub iteration: u32,
    /// Networks in use (`policy/model` version; 0 = none).
    pub model_version: u64,
    /// Frames the simulator produced.
    pub frames: u64,
    /// Frames the recorder wrote (`None`: not recorded).
    pub recorded: Option<u64>,
    /// Path length travelled (m).
    pub travelled_m: f64,
    /// Path length until the first collision (m; the whole episode without one).
    pub distance_to_first_collision_m: f64,
    /// Time until the first collision (s; the whole episode without one).
    pub time_to_first_collision_s: f64,
    /// Collisions.
    pub collisions: u32,
}

/// One training's outcome.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TrainOutcome {
    /// MS3L iteration whose data was trained on.
    pub iteration: u32,
    /// The model in use afterwards: the announced one, or the previous one when training failed.
    pub version: u64,
    /// The trainer produced no model (see its log); the previous one stays active.
    pub failed: bool,
    /// Samples trained on (navigation).
    pub samples: u64,
    /// Navigation validation loss.
    pub val_loss: f32,
    /// The new model's skill ratio on the held-out set (`None`: none scored).
    pub heldout_skill: Option<f32>,
    /// The same on ω alone.
    pub heldout_omega_skill: Option<f32>,
    /// Wall time (s).
    pub seconds: f64,
}

/// The run's summary, phase by phase.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Summary {
    /// Episodes in order.
    pub episodes: Vec<EpisodeOutcome>,
    /// Trainings in order.
    pub trainings: Vec<TrainOutcome>,
}

struct Topics {
    control: Publisher<RunControl>,
    truth: Subscriber<SimTruth>,
    recorder: Subscriber<RecorderStatus>,
    model: Subscriber<ModelAnnounce>,
    trainer: Subscriber<TrainerStatus>,
}

/// How long the executor waits for one phase step before it calls the set broken.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    /// Wall time per simulated second of an episode (lockstep can be slower than real time).
    pub episode_factor: f64,
    /// For the recorder to close a file.
    pub close: Duration,
    /// For one training.
    pub train: Duration,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            episode_factor: 20.0,
            close: Duration::from_secs(30),
            train: Duration::from_secs(3600),
        }
    }
}

/// An episode to run.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeSpec {
    /// What it is for (progress lines, the summary).
    pub name: String,
    /// Control mode of inference (and the simulated operator).
    pub mode: ControlMode,
    /// Frames (30 per simulated second).
    pub frames: u64,
    /// Episode seed.
    pub seed: u64,
    /// Route reversed.
    pub reverse: bool,
    /// Where the recorder writes (`None`: not recorded).
    pub dataset: Option<PathBuf>,
    /// MS3L iteration.
    pub iteration: u32,
}

/// Drives a running set phase by phase over `run/control`.
pub struct Executor {
    topics: Topics,
    episode: u32,
    model_version: u64,
    /// How long each step may take.
    pub limits: Limits,
}

impl Executor {
    /// Joins the set of `ipc`'s domain.
    pub fn new(ipc: &Ipc, limits: Limits) -> Result<Self> {
        Ok(Self {
            topics: Topics {
                control: ipc.publisher()?,
                truth: ipc.subscriber(Delivery::Buffered(16))?,
                recorder: ipc.subscriber(Delivery::Buffered(16))?,
                model: ipc.subscriber(Delivery::Buffered(4))?,
                trainer: ipc.subscriber(Delivery::LatestWins)?,
            },
            episode: 0,
            model_version: 0,
            limits,
        })
    }

    /// The model version in use (the last announced).
    pub fn model_version(&self) -> u64 {
        self.model_version
    }

    /// Runs one episode to its end: start, follow the simulator's truth to the last frame, stop,
    /// and (when recorded) wait for the recorder to close the file.
    pub fn episode(&mut self, spec: &EpisodeSpec) -> Result<EpisodeOutcome> {
        self.episode += 1;
        let episode = self.episode;
        let start = RunControl {
            seed: spec.seed,
            iteration: spec.iteration,
            episode,
            frames: spec.frames,
            command: RunCommand::EpisodeStart.raw(),
            mode: spec.mode.raw(),
            reverse: u8::from(spec.reverse),
            dataset: match &spec.dataset {
                Some(d) => fixed(d)?,
                None => FixedPath::default(),
            },
            ..Default::default()
        };
        self.topics.control.publish_now(&start)?;
        let seconds = spec.frames as f64 / 30.0;
        let wall = Duration::from_secs_f64(seconds * self.limits.episode_factor + 30.0);
        let mut outcome = watch_episode(&self.topics, episode, spec.frames, wall)?;
        let stop = RunControl { command: RunCommand::EpisodeStop.raw(), ..start };
        self.topics.control.publish_now(&stop)?;
        if spec.dataset.is_some() {
            outcome.recorded = Some(wait_closed(&self.topics, episode, self.limits.close)?);
        }
        outcome.phase = spec.name.clone();
        outcome.mode = spec.mode.as_str().into();
        outcome.iteration = spec.iteration;
        outcome.model_version = self.model_version;
        Ok(outcome)
    }

    /// Says iteration `iteration`'s data is closed and waits for the trainer's new model.
    pub fn train(
        &mut self,
        layout: &RunLayout,
        iteration: u32,
        progress: &mut impl FnMut(&str),
    ) -> Result<TrainOutcome> {
        let started = Instant::now();
        let closed = RunControl {
            iteration,
            command: RunCommand::DatasetClosed.raw(),
            dataset: fixed(&layout.root)?,
            ..Default::default()
        };
        // A status or a model announced before this request must not be read as its outcome.
        while self.topics.trainer.receive()?.is_some() {}
        while self.topics.model.receive()?.is_some() {}
        self.topics.control.publish_now(&closed)?;
        let (announce, status) =
            wait_model(&self.topics, self.model_version, iteration, self.limits.train, progress)?;
        if let Some(a) = &announce {
            self.model_version = a.version;
        }
        Ok(TrainOutcome {
            iteration,
            version: self.model_version,
            failed: announce.is_none(),
            samples: status.samples,
            val_loss: status.val_loss,
            heldout_skill: finite(status.heldout_skill).filter(|_| announce.is_some()),
            heldout_omega_skill: finite(status.heldout_omega_skill).filter(|_| announce.is_some()),
            seconds: started.elapsed().as_secs_f64(),
        })
    }
}

/// Runs `schedule` over the set in the current iceoryx2 domain, writing into `layout`; `progress`
/// gets one line per phase step.
pub fn run(
    ipc: &Ipc,
    layout: &RunLayout,
    schedule: &Schedule,
    limits: Limits,
    mut progress: impl FnMut(&str),
) -> Result<Summary> {
    let mut executor = Executor::new(ipc, limits)?;
    let mut summary = Summary::default();
    for phase in schedule.phases(layout) {
        if shutdown::requested() {
            bail!("stopped on request");
        }
        match phase {
            Phase::Episode { name, mode, seconds, seed, reverse, dataset, iteration } => {
                let frames = (seconds * 30.0).round() as u64;
                progress(&format!("{name}: {mode}, {seconds:.0} s ({frames} frames)"));
                let spec = EpisodeSpec { name, mode, frames, seed, reverse, dataset, iteration };
                let outcome = executor.episode(&spec)?;
                progress(&format!(
                    "  {} m travelled, first collision after {:.1} s / {:.1} m, {} collisions{}",
                    fmt1(outcome.travelled_m),
                    outcome.time_to_first_collision_s,
                    outcome.distance_to_first_collision_m,
                    outcome.collisions,
                    outcome.recorded.map_or(String::new(), |r| format!(", {r} frames recorded")),
                ));
                summary.episodes.push(outcome);
            }
            Phase::Train { iteration } => {
                progress(&format!("training after iteration {iteration}"));
                let t = executor.train(layout, iteration, &mut progress)?;
                if t.failed {
                    progress(&format!(
                        "  training failed after {:.0} s (see logs/trainer.log): model {} stays",
                        t.seconds, t.version
                    ));
                } else {
                    progress(&format!(
                        "  model {} announced after {:.0} s ({} samples, nav val MSE {:.4})",
                        t.version, t.seconds, t.samples, t.val_loss
                    ));
                    progress(&heldout_line(&t));
                }
                summary.trainings.push(t);
            }
        }
    }
    Ok(summary)
}

fn finite(x: f32) -> Option<f32> {
    x.is_finite().then_some(x)
}

/// The held-out line printed after a training, so whoever watches sees whether the net learned.
fn heldout_line(t: &TrainOutcome) -> String {
    match (t.heldout_skill, t.heldout_omega_skill) {
        (Some(s), Some(w)) => format!(
            "  held-out skill ratio {s:.2} (ω {w:.2}): {}",
            if s < 1.0 {
                "better than always answering the mean label"
            } else {
                "no better than always answering the mean label"
            }
        ),
        _ => "  held-out skill ratio: no held-out set scored".into(),
    }
}

fn fmt1(x: f64) -> String {
    format!("{x:.1}")
}

fn fixed(path: &Path) -> Result<FixedPath> {
    FixedPath::new(&path.display().to_string())
        .with_context(|| format!("path {} does not fit a message", path.display()))
}

/// Follows `sim/truth` until the simulator has produced the episode's last frame.
fn watch_episode(
    topics: &Topics,
    episode: u32,
    frames: u64,
    wall: Duration,
) -> Result<EpisodeOutcome> {
    let deadline = Instant::now() + wall;
    let last_ns = frames.saturating_sub(1) * ms3l_sim::world::FRAME_NS;
    let mut outcome = EpisodeOutcome {
        phase: String::new(),
        mode: String::new(),
        iteration: 0,
        model_version: 0,
        frames: 0,
        recorded: None,
        travelled_m: 0.0,
        distance_to_first_collision_m: 0.0,
        time_to_first_collision_s: 0.0,
        collisions: 0,
    };
    let mut first_collision = None;
    loop {
        if shutdown::requested() {
            bail!("stopped on request");
        }
        if Instant::now() > deadline {
            bail!("episode {episode}: the simulator did not finish within {wall:?}");
        }
        let Some((h, t)) = topics.truth.wait(Duration::from_millis(200))? else { continue };
        if t.episode != episode {
            continue;
        }
        let sim_ns = h.sim_time_ns().unwrap_or(0);
        outcome.frames += 1;
        outcome.travelled_m = t.travelled_m;
        outcome.collisions = t.collisions;
        if first_collision.is_none() && t.collisions > 0 {
            first_collision = Some((sim_ns, t.travelled_m));
        }
        if sim_ns >= last_ns {
            let (ns, m) = first_collision.unwrap_or((sim_ns, t.travelled_m));
            outcome.time_to_first_collision_s = ns as f64 / 1e9;
            outcome.distance_to_first_collision_m = m;
            return Ok(outcome);
        }
    }
}

/// Waits until the recorder reports episode `episode` closed; returns its frames.
fn wait_closed(topics: &Topics, episode: u32, limit: Duration) -> Result<u64> {
    let deadline = Instant::now() + limit;
    while Instant::now() < deadline {
        if shutdown::requested() {
            bail!("stopped on request");
        }
        let Some((_, s)) = topics.recorder.wait(Duration::from_millis(200))? else { continue };
        match s.state() {
            Ok(RecorderState::Closed) if s.episode == episode => return Ok(s.frames_written),
            Ok(RecorderState::Failed) if s.episode == episode => {
                bail!("the recorder failed on episode {episode} (see its log)")
            }
            Ok(RecorderState::DiskFull) if s.episode == episode => {
                bail!("the recorder's disk is full: episode {episode} stopped where it was")
            }
            _ => {}
        }
    }
    bail!("the recorder did not close episode {episode} within {limit:?}")
}

/// Waits for a model newer than `after`, printing the trainer's progress now and then; `None`
/// when the trainer reports that training `iteration` failed.
fn wait_model(
    topics: &Topics,
    after: u64,
    iteration: u32,
    limit: Duration,
    progress: &mut impl FnMut(&str),
) -> Result<(Option<ModelAnnounce>, TrainerStatus)> {
    let deadline = Instant::now() + limit;
    let mut status = TrainerStatus::default();
    let mut shown = Instant::now();
    while Instant::now() < deadline {
        if shutdown::requested() {
            bail!("stopped on request");
        }
        // A trainer restarted mid-training (killed, or hung and killed by the launcher) subscribes
        // anew: this hands it the request (the topic's history of one) so it trains it again.
        // iceoryx2 delivers history only when the publisher updates its connections.
        topics.control.update_connections()?;
        if let Some((_, s)) = topics.trainer.receive()? {
            status = s;
            if s.phase() == Ok(TrainerPhase::Failed) && s.iteration == iteration {
                return Ok((None, status));
            }
        }
        if let Some((_, a)) = topics.model.wait(Duration::from_millis(200))?
            && a.version > after
        {
            if let Some((_, s)) = topics.trainer.receive()? {
                status = s;
            }
            return Ok((Some(a), status));
        }
        if shown.elapsed() > Duration::from_secs(10) {
            let phase = status.phase().map_or("?", |p| p.name());
            progress(&format!(
                "  trainer: {phase} epoch {}/{} ({:.0} %)",
                (status.epoch + 1).min(status.epochs),
                status.epochs,
                status.progress * 100.0
            ));
            shown = Instant::now();
        }
    }
    bail!("no new model within {limit:?}")
}

/// The summary as a Markdown table.
pub fn table(summary: &Summary) -> String {
    let mut out = String::from(
        "| phase | mode | model | frames | recorded | travelled m | to 1st collision s | to 1st collision m | collisions |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    for e in &summary.episodes {
        out.push_str(&format!(
            "| {} | {} | {} | {} | {} | {:.1} | {:.1} | {:.1} | {} |\n",
            e.phase,
            e.mode,
            e.model_version,
            e.frames,
            e.recorded.map_or("-".into(), |r| r.to_string()),
            e.travelled_m,
            e.time_to_first_collision_s,
            e.distance_to_first_collision_m,
            e.collisions
        ));
    }
    out.push_str(
        "\n| training after iteration | model | samples | nav val MSE | held-out skill | held-out ω skill | s |\n|---|---|---|---|---|---|---|\n",
    );
    for t in &summary.trainings {
        if t.failed {
            out.push_str(&format!(
                "| {} | failed: {} stays | - | - | - | - | {:.0} |\n",
                t.iteration, t.version, t.seconds
            ));
        } else {
            let skill = |x: Option<f32>| x.map_or("-".into(), |x| format!("{x:.2}"));
            out.push_str(&format!(
                "| {} | {} | {} | {:.4} | {} | {} | {:.0} |\n",
                t.iteration,
                t.version,
                t.samples,
                t.val_loss,
                skill(t.heldout_skill),
                skill(t.heldout_omega_skill),
                t.seconds
            ));
        }
    }
    out
}

/// Writes `summary.json` and `summary.md` into the run folder.
pub fn write_summary(root: &Path, summary: &Summary) -> Result<PathBuf> {
    let md = root.join("summary.md");
    std::fs::write(&md, table(summary)).with_context(|| format!("writing {}", md.display()))?;
    let json = root.join("summary.json");
    std::fs::write(&json, serde_json::to_string_pretty(summary)?)
        .with_context(|| format!("writing {}", json.display()))?;
    Ok(md)
}
