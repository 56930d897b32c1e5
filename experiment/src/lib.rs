//! ms3l-experiment: the paper's experiment in one process — the in-process episode runner
//! ([`episode`]), the paper's evaluation on its three tasks ([`eval`]), and `ms3l experiment`.
//!
//! Module graph (no cycles): `episode` runs the control step on the simulator; `eval` runs
//! episodes; `store` keeps step outputs; `runner` runs steps; `figures` draws from step outputs;
//! `report` (claims, CSV, Markdown) reads them and calls `figures`.
//!
//! `ms3l experiment`: the whole MS3L protocol in one process, in lockstep, through the same
//! control step as the robot (`episode::run`): the operator's demonstration (D_n⁰ forward, D_r the
//! route reversed, in every training scene), the held-out set ([`HELDOUT_PARTS`]), pre-training, k self-supervised iterations each
//! followed by retraining and an evaluation, DAgger on the same schedule with the operator
//! labelling every frame, the β study at one iteration, and the final comparison of operator, π_s,
//! MS3L and DAgger on the paper's three tasks. Then the report (`report`).
//!
//! Every step stores its output as JSON under `<out>/steps/` once it has finished; a run started
//! again on the same folder reuses the finished steps in order and runs the rest (the first step
//! that must run invalidates everything after it, since later steps depend on earlier ones).
//! The datasets and models live in `protocol::RunLayout` folders: `<out>/seed-S/ms3l`,
//! `<out>/seed-S/dagger`, `<out>/seed-S/beta-B`.

pub mod episode;
pub mod eval;
pub mod probe;
pub mod report;

mod figures;
mod runner;
mod store;

use std::path::PathBuf;

use ms3l_schemas::ControlMode;

pub use figures::histogram_png;
pub use ms3l_policy::profile::ExperimentConfig;
pub use store::StepRecord;

use crate::episode::{EpisodeResult, EpisodeStats};
use crate::eval::{Task, TaskReport};
use ms3l_learn::device::DeviceChoice;
use ms3l_learn::train::TrainReport;
use ms3l_policy::profile::Profile;
use ms3l_policy::protocol::{Phase, RunLayout, Schedule};
use store::Store;

/// The scene of the held-out set that no training uses.
pub const HELDOUT_SCENE: &str = "atrium";

/// The parts of the held-out set, each recorded once per seed by the operator before any
/// training and scored after every training: the training scenes driven forward with other
/// seeds (`seen`), the same scenes on their reversed routes, which start elsewhere and look the
/// other way (`reversed`), and a scene used in no training (`unseen`, [`HELDOUT_SCENE`]).
pub const HELDOUT_PARTS: [&str; 3] = ["seen", "reversed", "unseen"];

/// The score over every part of the held-out set together, beside the parts' own.
pub const HELDOUT_ALL: &str = ms3l_learn::heldout::ALL_PARTS;

pub use ms3l_learn::retrain::{COLLAPSE_FACTOR, TRAIN_ATTEMPTS};

/// What to run.
#[derive(Debug, Clone)]
pub struct ExperimentOptions {
    /// The preset as given (a shipped name or a path), for the record.
    pub preset: String,
    /// The loaded profile (training, control, `[experiment]`).
    pub profile: Profile,
    /// The run folder.
    pub out: PathBuf,
    /// Independent repetitions of the whole protocol (different episode seeds).
    pub seeds: u32,
    /// Where the networks run and train.
    pub device: DeviceChoice,
    /// Stop (with [`ExperimentError::Interrupted`]) after this many steps have run afresh: how
    /// the tests interrupt a run to resume it.
    pub stop_after: Option<usize>,
    /// Only the demonstration, the held-out set, pre-training and its evaluation, per seed: what
    /// a change to the training settings is judged on (the report holds what ran).
    pub pretrain_only: bool,
}

/// A run that did not finish.
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    /// The profile's schedule cannot be run.
    #[error("{0}")]
    Config(String),
    /// The run folder holds a run of other settings.
    #[error(
        "{path} holds a run with other settings ({what} differs); resume it with the same preset or choose another --out"
    )]
    OtherRun {
        /// `config.json`.
        path: PathBuf,
        /// The first setting that differs.
        what: String,
    },
    /// A scene could not be loaded.
    #[error("scene {name}: {why}")]
    Scene {
        /// The scene's name.
        name: String,
        /// Why.
        why: String,
    },
    /// An episode failed.
    #[error("step {step}: episode")]
    Episode {
        /// The step.
        step: String,
        /// Why.
        source: crate::episode::EpisodeError,
    },
    /// An evaluation failed.
    #[error("step {step}: evaluation")]
    Eval {
        /// The step.
        step: String,
        /// Why.
        source: crate::eval::EvalError,
    },
    /// A checkpoint could not be loaded.
    #[error("step {step}: loading {path}")]
    Checkpoint {
        /// The step.
        step: String,
        /// The folder.
        path: PathBuf,
        /// Why.
        source: ms3l_learn::checkpoint::CheckpointError,
    },
    /// The held-out set could not be scored.
    #[error("step {step}: scoring on the held-out set: {why}")]
    Heldout {
        /// The step.
        step: String,
        /// Why.
        why: String,
    },
    /// Training failed.
    #[error("step {step}: training")]
    Train {
        /// The step.
        step: String,
        /// Why.
        source: ms3l_learn::retrain::RetrainError,
    },
    /// A file could not be read or written.
    #[error("{path}: {why}")]
    File {
        /// The file.
        path: PathBuf,
        /// Why.
        why: String,
    },
    /// Stopped on request after `steps` steps (resume by running again).
    #[error("interrupted after {steps} steps; run again on the same folder to continue")]
    Interrupted {
        /// Steps run afresh before the stop.
        steps: usize,
    },
}

/// What the caller hears while the run goes on.
#[derive(Debug, Clone)]
pub enum Event<'a> {
    /// Step `index` (0-based) of `total` begins; `reused`: its stored output is taken.
    Step {
        /// 0-based.
        index: usize,
        /// Steps in the run.
        total: usize,
        /// The step's name.
        name: &'a str,
        /// Its stored output is reused.
        reused: bool,
    },
    /// Within the current step: `done` of `total` units (episodes, trials or training batches).
    Progress {
        /// Done so far.
        done: u64,
        /// In all.
        total: u64,
        /// What the units are.
        unit: &'static str,
    },
}

/// One scene's episode of a collection or iteration step.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct SceneEpisode {
    /// The scene.
    pub scene: String,
    /// The episode's seed.
    pub seed: u64,
    /// What it did.
    pub result: EpisodeResult,
}

/// The output of an episode step (a collection, a self-supervised or a DAgger iteration).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct EpisodesOutput {
    /// The dataset written (relative to the run folder).
    pub dataset: PathBuf,
    /// One episode per scene.
    pub episodes: Vec<SceneEpisode>,
    /// Frames run in all.
    pub frames: u64,
    /// Frames recorded in all: the samples this step adds.
    pub recorded: u64,
    /// The scenes' statistics summed.
    pub stats: EpisodeStats,
}

/// The output of a training step.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct TrainOutput {
    /// The model folder written (relative to the run folder).
    pub model: PathBuf,
    /// Navigation samples in the aggregate.
    pub nav_samples: usize,
    /// Recording samples (D_r ∪ D_n).
    pub record_samples: usize,
    /// Trainings run (a collapsed net is retrained from another draw, up to
    /// [`TRAIN_ATTEMPTS`]).
    pub attempts: u32,
    /// π_θn's kept validation MSE is below `baseline_mse`.
    pub learned: bool,
    /// The validation MSE of always answering the mean label.
    #[serde(deserialize_with = "ms3l_formats::json::f64_or_nan")]
    pub baseline_mse: f64,
    /// Losses per epoch, ε rate, τ.
    pub report: TrainReport,
    /// π_θn on the held-out set: each of [`HELDOUT_PARTS`], then [`HELDOUT_ALL`].
    #[serde(default)]
    pub heldout: Vec<HeldoutResult>,
}

/// One part of the held-out set ([`HELDOUT_PARTS`] or [`HELDOUT_ALL`]), scored.
pub use ms3l_learn::heldout::PartScore as HeldoutResult;

/// The output of any step.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum StepOutput {
    /// Episodes recorded into a dataset.
    Episodes(EpisodesOutput),
    /// Networks trained.
    Train(TrainOutput),
    /// An evaluation on one task.
    Eval(TaskReport),
}

/// Which learner a step belongs to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Line {
    /// MS3L at the profile's β.
    Ms3l,
    /// DAgger.
    Dagger,
    /// The β-study branch with this β.
    Beta(f32),
    /// Control: every iteration retrains on what exists (D_n⁰), same epochs, nothing added.
    NoNewData,
    /// Control: every iteration adds as many self-supervised frames as MS3L recorded in it,
    /// drawn at random from the frames its own net drives, labelled by π_s.
    RandomSubset,
    /// Control: the frames the recording head chooses as MS3L's, each labelled by the operator
    /// (as DAgger labels them) instead of π_s: it separates the choice of frames from the labels.
    HeadOperator,
}

impl Line {
    /// The folder (under `seed-S/`) and step-name prefix.
    pub fn name(self) -> String {
        match self {
            Line::Ms3l => "ms3l".into(),
            Line::Dagger => "dagger".into(),
            Line::Beta(b) => format!("beta-{b}"),
            Line::NoNewData => "no-new-data".into(),
            Line::RandomSubset => "random-subset".into(),
            Line::HeadOperator => "head-operator".into(),
        }
    }

    /// The control lines a run with `cfg` carries beside MS3L.
    pub fn controls(cfg: &ExperimentConfig) -> Vec<Line> {
        if cfg.controls {
            vec![Line::NoNewData, Line::RandomSubset, Line::HeadOperator]
        } else {
            vec![]
        }
    }
}

/// Everything the run produced, in memory: the steps in order with their outputs.
#[derive(Debug, Clone)]
pub struct Outcome {
    /// The run folder.
    pub out: PathBuf,
    /// The settings.
    pub options: ExperimentOptions,
    /// Every step's stored record, in run order.
    pub steps: Vec<StepRecord>,
    /// Steps run afresh this time (the rest were reused).
    pub fresh: usize,
}

impl Outcome {
    /// The output of step `name`.
    pub fn get(&self, name: &str) -> Option<&StepOutput> {
        self.steps.iter().find(|s| s.name == name).map(|s| &s.output)
    }
}

/// The main line's schedule: the protocol's own (`protocol::Schedule`), sized by `cfg`.
pub(crate) fn schedule(cfg: &ExperimentConfig) -> Schedule {
    Schedule {
        demo_s: cfg.demo_s,
        reverse_s: cfg.reverse_s,
        iterations: cfg.iterations,
        iteration_s: cfg.iteration_s,
        eval_s: cfg.eval_s,
        // Each seed records its own held-out set, with a part in a scene no training uses.
        heldout_s: 0.0,
        seed: 0,
    }
}

/// Which part of an iteration a step is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Part {
    Episode,
    Train,
    Eval,
}

/// The step names of one seed, in run order (the plan; `run` walks the same schedule).
pub fn plan(cfg: &ExperimentConfig, main_beta: f32, seed: u32) -> Vec<String> {
    let p = |s: String| format!("seed-{seed}/{s}");
    let line = |l: Line, i: u32| {
        let n = l.name();
        let mut v = vec![];
        if i > 0 && l != Line::NoNewData {
            v.push(p(format!("{n}/iter-{i}")));
        }
        v.push(p(format!("{n}/train-{i}")));
        v.push(p(format!("{n}/eval-{i}")));
        v
    };
    let mut steps = vec![];
    for phase in schedule(cfg).phases(&RunLayout::new("")) {
        match phase {
            Phase::Episode { mode: ControlMode::Teleop, reverse, .. } => {
                steps.push(p((if reverse { "collect-dr" } else { "collect-dn0" }).into()));
                if reverse {
                    steps.extend(HELDOUT_PARTS.map(|part| p(format!("heldout-{part}"))));
                }
            }
            Phase::Episode { mode: ControlMode::SelfSupervised, iteration: i, .. } => {
                steps.push(p(format!("ms3l/iter-{i}")))
            }
            Phase::Train { iteration: i } => steps.push(p(format!("ms3l/train-{i}"))),
            Phase::Episode { iteration: i, .. } => {
                steps.push(p(format!("ms3l/eval-{i}")));
                if i == cfg.beta_iteration {
                    for b in study_betas(cfg, main_beta) {
                        steps.extend(line(Line::Beta(b), i));
                    }
                }
            }
        }
    }
    if cfg.dagger {
        for i in 1..=cfg.iterations {
            steps.extend(line(Line::Dagger, i));
        }
    }
    for control in Line::controls(cfg) {
        for i in 1..=cfg.iterations {
            steps.extend(line(control, i));
        }
    }
    for d in drivers(cfg) {
        for t in Task::ALL {
            steps.push(p(format!("final/{d}-{}", t.name())));
        }
    }
    steps
}

/// How many of a seed's `plan` steps a pre-training-only run takes: up to the evaluation of
/// the pre-trained net.
pub fn pretrain_steps(plan: &[String]) -> usize {
    plan.iter().position(|s| s.ends_with("/ms3l/eval-0")).map_or(plan.len(), |i| i + 1)
}

/// The β values of the study other than the main line's.
pub fn study_betas(cfg: &ExperimentConfig, main_beta: f32) -> Vec<f32> {
    cfg.betas.iter().copied().filter(|b| *b != main_beta).collect()
}

/// The drivers of the final comparison.
pub fn drivers(cfg: &ExperimentConfig) -> Vec<&'static str> {
    let mut d = vec!["operator", "sensor", "ms3l"];
    if cfg.dagger {
        d.push("dagger");
    }
    d
}

/// Runs the experiment (reusing what `options.out` already holds) and writes the report.
pub fn run(
    options: &ExperimentOptions,
    on_event: &mut dyn FnMut(Event<'_>),
) -> Result<Outcome, ExperimentError> {
    let cfg = &options.profile.experiment;
    cfg.check().map_err(ExperimentError::Config)?;
    let mut store = Store::open(options)?;
    let beta = options.profile.control.beta;
    let total: usize = (0..options.seeds)
        .map(|s| {
            let steps = plan(cfg, beta, s);
            if options.pretrain_only { pretrain_steps(&steps) } else { steps.len() }
        })
        .sum();
    let scenes = runner::load_scenes(cfg)?;
    let mut runner = runner::Runner {
        options,
        cfg,
        scenes,
        total,
        index: 0,
        on_event,
        heldout: Default::default(),
    };
    let mut steps = Vec::with_capacity(total);
    for seed in 0..options.seeds {
        runner.seed(seed, &mut store, &mut steps)?;
    }
    let outcome =
        Outcome { out: options.out.clone(), options: options.clone(), steps, fresh: store.fresh };
    // Tables, then the figures drawn from them, then the report that links both.
    let results = report::write_tables(&outcome)?;
    let figures = figures::draw_all(&outcome, &results)?;
    report::write_markdown(&outcome, &results, &figures)?;
    Ok(outcome)
}
