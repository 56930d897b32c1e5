//! The runner behind `experiment::run`: each step's work (episodes over the training scenes, a
//! training with the collapse retry, an evaluation) and the order of one seed's steps.

use std::path::{Path, PathBuf};

use ms3l_schemas::{ControlMode, TrainerStatus};
use ms3l_sim::{Direction, Scene};

use super::store::Store;
use super::{
    EpisodesOutput, Event, ExperimentConfig, ExperimentError, ExperimentOptions, HELDOUT_PARTS,
    HELDOUT_SCENE, HeldoutResult, Line, Part, SceneEpisode, StepOutput, StepRecord, TrainOutput,
    drivers, schedule, study_betas,
};
use crate::episode::{EpisodeOptions, EpisodeStats};
use crate::eval::{Driver, EvalOptions, Task};
use ms3l_learn::policy::Policy;
use ms3l_learn::retrain::TrainJob;
use ms3l_learn::train::Hooks;
use ms3l_policy::protocol::{Phase, RunLayout, has_episodes};

/// Seed of the episodes of seed `s`: each phase and scene gets its own, and MS3L, its β branches
/// and DAgger meet the same worlds in the same iteration.
fn episode_seed(s: u32, phase: u64, scene: usize) -> u64 {
    1 + u64::from(s) * 10_000 + phase + scene as u64
}

pub(super) fn load_scenes(cfg: &ExperimentConfig) -> Result<Vec<(String, Scene)>, ExperimentError> {
    let mut names: Vec<String> = cfg.scenes.clone();
    names.extend(Task::ALL.iter().chain([Task::Hallway].iter()).map(|t| t.scene().to_string()));
    names.push(HELDOUT_SCENE.to_string());
    names.sort();
    names.dedup();
    names
        .into_iter()
        .map(|name| {
            let scene = ms3l_sim::scene::resolve(&name)
                .map_err(|e| e.to_string())
                .and_then(|p| ms3l_sim::scene::load(&p).map_err(|e| e.to_string()))
                .map_err(|why| ExperimentError::Scene { name: name.clone(), why })?;
            Ok((name, scene))
        })
        .collect()
}

pub(super) struct Runner<'a> {
    pub(super) options: &'a ExperimentOptions,
    pub(super) cfg: &'a ExperimentConfig,
    pub(super) scenes: Vec<(String, Scene)>,
    pub(super) total: usize,
    pub(super) index: usize,
    pub(super) on_event: &'a mut dyn FnMut(Event<'_>),
    /// The current seed's held-out set, its parts in [`HELDOUT_PARTS`] order (each read once).
    pub(super) heldout: ms3l_learn::heldout::HeldoutSet,
}

/// What one training reads and writes.
struct TrainInputs {
    /// π_θn's datasets.
    data: Vec<PathBuf>,
    /// π_θr's datasets.
    record_data: Vec<PathBuf>,
    /// The model folder written.
    out: PathBuf,
    /// The networks a warm start begins from.
    init: Option<PathBuf>,
}

impl Runner<'_> {
    fn scene(&self, name: &str) -> &Scene {
        // Every name used was loaded by `load_scenes`.
        self.scenes.iter().find(|(n, _)| n == name).map(|(_, s)| s).unwrap_or(&self.scenes[0].1)
    }

    /// Runs (or reuses) one step.
    fn step(
        &mut self,
        store: &mut Store,
        steps: &mut Vec<StepRecord>,
        name: String,
        work: impl FnOnce(&mut Self) -> Result<StepOutput, ExperimentError>,
    ) -> Result<StepOutput, ExperimentError> {
        let reused = store.reusable(&name)?;
        (self.on_event)(Event::Step {
            index: self.index,
            total: self.total,
            name: &name,
            reused: reused.is_some(),
        });
        self.index += 1;
        let record = match reused {
            Some(r) => r,
            None => {
                if self.options.stop_after.is_some_and(|n| store.fresh >= n) {
                    return Err(ExperimentError::Interrupted { steps: store.fresh });
                }
                let started = std::time::Instant::now();
                let output = work(self)?;
                store.save(&name, output, started.elapsed().as_secs_f64())?
            }
        };
        let output = record.output.clone();
        steps.push(record);
        Ok(output)
    }

    fn progress(&mut self, done: u64, total: u64, unit: &'static str) {
        (self.on_event)(Event::Progress { done, total, unit });
    }

    fn episode_options(
        &self,
        mode: ControlMode,
        scene: &str,
        seed: u64,
        seconds: f64,
    ) -> EpisodeOptions {
        let p = &self.options.profile;
        EpisodeOptions {
            seed,
            seconds,
            omega_noise_radps: 0.0,
            direction: Direction::Normal,
            mode,
            camera: (self.cfg.camera[0], self.cfg.camera[1]),
            depth_mode: self.cfg.depth.parse().unwrap_or(ms3l_sim::DepthMode::Model),
            control: p.control,
            record: None,
            scene_name: scene.into(),
            preset: p.train.preset.clone(),
            iteration: 0,
            stop_at_first_collision: false,
            random_subset: None,
            operator_labels: false,
        }
    }

    /// One episode per training scene, `seconds` split evenly, recorded into `dataset`.
    #[allow(clippy::too_many_arguments)]
    fn episodes(
        &mut self,
        step: &str,
        dataset: PathBuf,
        mode: ControlMode,
        reverse: bool,
        seconds: f64,
        phase: u64,
        seed: u32,
        iteration: u32,
        model: Option<&Path>,
        beta: f32,
        scenes: &[String],
        random_subset: Option<&[u64]>,
        operator_labels: bool,
    ) -> Result<StepOutput, ExperimentError> {
        // A step that did not finish may have left part of its dataset: start it afresh.
        remove_dir(&dataset)?;
        let n = scenes.len();
        let mut out = EpisodesOutput {
            dataset: relative(&self.options.out, &dataset),
            episodes: vec![],
            frames: 0,
            recorded: 0,
            stats: EpisodeStats::default(),
        };
        for (j, name) in scenes.iter().enumerate() {
            self.progress(j as u64, n as u64, "episodes");
            let episode_seed = episode_seed(seed, phase, j);
            let mut opts = self.episode_options(mode, name, episode_seed, seconds / n as f64);
            opts.direction = if reverse { Direction::Reverse } else { Direction::Normal };
            opts.record = Some(dataset.clone());
            opts.iteration = iteration;
            opts.control.beta = beta;
            opts.random_subset = random_subset.map(|counts| counts.get(j).copied().unwrap_or(0));
            opts.operator_labels = operator_labels;
            let policy = match model {
                None => None,
                Some(dir) => Some(
                    Policy::load(
                        dir,
                        ms3l_learn::device::pick(self.options.device).map_err(|why| {
                            ExperimentError::Config(format!("choosing the device: {why}"))
                        })?,
                    )
                    .map_err(|source| ExperimentError::Checkpoint {
                        step: step.into(),
                        path: dir.to_path_buf(),
                        source,
                    })?
                    .0,
                ),
            };
            let result = crate::episode::run(self.scene(name).clone(), policy, &opts)
                .map_err(|source| ExperimentError::Episode { step: step.into(), source })?;
            out.frames += result.frames;
            out.recorded += result.recorded;
            out.stats.add(&result.stats);
            out.episodes.push(SceneEpisode { scene: name.clone(), seed: episode_seed, result });
        }
        self.progress(n as u64, n as u64, "episodes");
        Ok(StepOutput::Episodes(out))
    }

    fn train(
        &mut self,
        step: &str,
        inputs: TrainInputs,
        iteration: u32,
        seed: u32,
    ) -> Result<StepOutput, ExperimentError> {
        let TrainInputs { data, record_data, out, init } = inputs;
        remove_dir(&out)?;
        let mut config = self.options.profile.train.clone();
        if self.cfg.train_seed_per_iteration {
            config.seed = config.seed.wrapping_add(1000 * u64::from(seed) + u64::from(iteration));
        }
        let init = match (self.cfg.retrain_epochs, init) {
            (Some(epochs), Some(init)) => {
                // The head trains its full `record_epochs`: it is cheap (stored fc5 features) and
                // its ε labels change with every new π_θn.
                config.epochs = epochs;
                Some(init)
            }
            _ => None,
        };
        let job = TrainJob {
            data: data.into_iter().filter(|d| has_episodes(d)).collect(),
            record_data: record_data.into_iter().filter(|d| has_episodes(d)).collect(),
            config,
            out: out.clone(),
            init,
            device: self.options.device,
            iteration,
            require_learning: false,
        };
        // A collapsed net (saturated output) is retrained inside the job, from another draw on
        // the same validation split (`ms3l_learn::retrain::TRAIN_ATTEMPTS`); the report counts
        // the tries. A net merely no better than the mean label on the held-out blocks is kept:
        // that is a generalisation result the report shows, not a failed optimisation.
        // The training data's baseline and mean label, as the training job read it.
        let (mut baseline, mut train_mean) = (None, None);
        let mut counts = (0, 0);
        let mut status = |s: &TrainerStatus| {
            let done = (s.progress.clamp(0.0, 1.0) * 1000.0) as u64;
            (self.on_event)(Event::Progress { done, total: 1000, unit: "‰ trained" });
        };
        let mut hooks = Hooks { iteration, status: Some(&mut status), stop: None };
        let report = ms3l_learn::retrain::run(&job, &mut hooks, |d| {
            counts = (d.nav, d.record);
            (baseline, train_mean) = (d.baseline_mse, Some(d.mean_label));
        })
        .map_err(|source| ExperimentError::Train { step: step.into(), source })?;
        let attempts = report.attempts;
        let learned = match (report.nav_kept(), baseline) {
            (Some(kept), Some(b)) => kept.val_loss < b,
            _ => true,
        };
        let heldout = match train_mean {
            Some(mean) => self.score_heldout(step, &out, mean)?,
            None => vec![],
        };
        Ok(StepOutput::Train(TrainOutput {
            model: relative(&self.options.out, &out),
            nav_samples: counts.0,
            record_samples: counts.1,
            attempts,
            learned,
            baseline_mse: baseline.unwrap_or(f64::NAN),
            report,
            heldout,
        }))
    }

    /// The trained π_θn in `model` on each part of the held-out set and on all of it, against
    /// the training data's mean label.
    fn score_heldout(
        &self,
        step: &str,
        model: &Path,
        mean: [f64; 2],
    ) -> Result<Vec<HeldoutResult>, ExperimentError> {
        let fail = |why: String| ExperimentError::Heldout { step: step.into(), why };
        let device = ms3l_learn::device::pick(self.options.device)
            .map_err(|why| fail(format!("choosing the device: {why}")))?;
        let (policy, _) = Policy::load(model, device)
            .map_err(|e| fail(format!("loading {}: {e}", model.display())))?;
        self.heldout.score(&policy, mean).map_err(|e| fail(e.to_string()))
    }

    fn eval(
        &mut self,
        step: &str,
        task: Task,
        driver: Driver,
        trials: u32,
        first_seed: u64,
    ) -> Result<StepOutput, ExperimentError> {
        let opts = EvalOptions {
            trials,
            first_seed,
            seconds: self.cfg.eval_s,
            camera: (self.cfg.camera[0], self.cfg.camera[1]),
            depth_mode: self.cfg.depth.parse().unwrap_or(ms3l_sim::DepthMode::Model),
            control: self.options.profile.control,
            to_cap: self.cfg.eval_to_cap,
            jobs: 0,
            operator: ms3l_sim::OperatorModel::Camera,
            start_poses: self.cfg.start_poses,
        };
        let device = ms3l_learn::device::pick(self.options.device)
            .map_err(|why| ExperimentError::Config(format!("choosing the device: {why}")))?;
        let scene = self.scene(task.scene()).clone();
        self.progress(0, u64::from(trials), "trials");
        let report = {
            let on_event = &mut self.on_event;
            crate::eval::evaluate(task, &scene, &driver, device, &opts, |k, _| {
                on_event(Event::Progress {
                    done: u64::from(k) + 1,
                    total: u64::from(trials),
                    unit: "trials",
                })
            })
            .map_err(|source| ExperimentError::Eval { step: step.into(), source })?
        };
        Ok(StepOutput::Eval(report))
    }

    /// Where seed `s` keeps each part of its held-out set, in [`HELDOUT_PARTS`] order.
    fn heldout_parts(&self, s: u32) -> Vec<(String, PathBuf)> {
        let root = self.options.out.join(format!("seed-{s}")).join("heldout");
        HELDOUT_PARTS.iter().map(|part| (part.to_string(), root.join(part))).collect()
    }

    /// The held-out set of seed `s`: the operator in each part's scenes, seeds no other step
    /// uses, `reverse_s` seconds a part (split over its scenes); recorded before any training.
    fn heldout_steps(
        &mut self,
        store: &mut Store,
        steps: &mut Vec<StepRecord>,
        s: u32,
    ) -> Result<(), ExperimentError> {
        let cfg = self.cfg;
        for (k, (part, dataset)) in self.heldout_parts(s).into_iter().enumerate() {
            let (scenes, reverse) = match part.as_str() {
                "unseen" => (vec![HELDOUT_SCENE.to_string()], false),
                "reversed" => (cfg.scenes.clone(), true),
                _ => (cfg.scenes.clone(), false),
            };
            let step = format!("seed-{s}/heldout-{part}");
            let st = step.clone();
            let phase = 900 + 30 * k as u64;
            let beta = self.options.profile.control.beta;
            self.step(store, steps, step, |r| {
                r.episodes(
                    &st,
                    dataset,
                    ControlMode::Teleop,
                    reverse,
                    cfg.reverse_s,
                    phase,
                    s,
                    0,
                    None,
                    beta,
                    &scenes,
                    None,
                    false,
                )
            })?;
        }
        Ok(())
    }

    /// The whole protocol for seed `s`.
    pub(super) fn seed(
        &mut self,
        s: u32,
        store: &mut Store,
        steps: &mut Vec<StepRecord>,
    ) -> Result<(), ExperimentError> {
        let cfg = self.cfg;
        let root = self.options.out.join(format!("seed-{s}"));
        let layout = |l: Line| RunLayout::new(root.join(l.name()));
        let ms3l = layout(Line::Ms3l);
        let main_beta = self.options.profile.control.beta;
        let name = |x: String| format!("seed-{s}/{x}");
        let iteration_seed = 5_000 + 100 * u64::from(s);
        let final_seed = 1_000 + 100 * u64::from(s);
        self.heldout = ms3l_learn::heldout::HeldoutSet::new(self.heldout_parts(s));

        // One part of a learner's iteration i: the episode (i > 0), the training or the
        // evaluation. The data of a line: its own D_nⁱ, else the main line's (a β branch shares
        // the iterations before its own).
        let part = |r: &mut Self,
                    store: &mut Store,
                    steps: &mut Vec<StepRecord>,
                    line: Line,
                    i: u32,
                    part: Part|
         -> Result<(), ExperimentError> {
            let own = layout(line);
            let prefix = line.name();
            // Where D_nʲ lives for this line: the line's own iterations are i (a branch) or all.
            let nav_dir = |j: u32| match line {
                Line::Beta(_) if j < i => ms3l.nav_dataset(j),
                _ if j == 0 => ms3l.nav_dataset(0),
                _ => own.nav_dataset(j),
            };
            let model_dir = |v: u32| match line {
                Line::Beta(_) if v <= i => ms3l.model(u64::from(v)),
                _ if v == 1 => ms3l.model(1),
                _ => own.model(u64::from(v)),
            };
            if part == Part::Episode && i > 0 && line != Line::NoNewData {
                let step = name(format!("{prefix}/iter-{i}"));
                let (mode, beta) = match line {
                    Line::Ms3l | Line::RandomSubset | Line::NoNewData | Line::HeadOperator => {
                        (ControlMode::SelfSupervised, main_beta)
                    }
                    Line::Beta(b) => (ControlMode::SelfSupervised, b),
                    Line::Dagger => (ControlMode::Dagger, main_beta),
                };
                // The random subset draws as many frames per scene as MS3L recorded there.
                let random: Option<Vec<u64>> = (line == Line::RandomSubset).then(|| {
                    let ms3l_step = name(format!("ms3l/iter-{i}"));
                    match steps.iter().find(|s| s.name == ms3l_step).map(|s| &s.output) {
                        Some(StepOutput::Episodes(e)) => {
                            e.episodes.iter().map(|ep| ep.result.recorded).collect()
                        }
                        _ => vec![],
                    }
                });
                let model = model_dir(i);
                let dataset = own.nav_dataset(i);
                let st = step.clone();
                r.step(store, steps, step, |r| {
                    r.episodes(
                        &st,
                        dataset,
                        mode,
                        false,
                        cfg.iteration_s,
                        200 + 10 * u64::from(i),
                        s,
                        i,
                        Some(&model),
                        beta,
                        &cfg.scenes,
                        random.as_deref(),
                        line == Line::HeadOperator,
                    )
                })?;
            }
            let trained = if i == 0 { ms3l.model(1) } else { own.model(u64::from(i) + 1) };
            if part == Part::Train {
                let data: Vec<PathBuf> = match line {
                    Line::NoNewData => vec![nav_dir(0)],
                    _ => (0..=i).map(nav_dir).collect(),
                };
                let mut record_data = vec![ms3l.record_dataset()];
                record_data.extend(data.iter().cloned());
                let init = (i > 0).then(|| model_dir(i));
                let step = name(format!("{prefix}/train-{i}"));
                let st = step.clone();
                let out = trained.clone();
                let inputs = TrainInputs { data, record_data, out, init };
                r.step(store, steps, step, |r| r.train(&st, inputs, i, s))?;
            }
            if part == Part::Eval {
                let step = name(format!("{prefix}/eval-{i}"));
                let st = step.clone();
                let trials = cfg.iteration_trials;
                r.step(store, steps, step, |r| {
                    r.eval(&st, Task::Hallway, Driver::Network(trained), trials, iteration_seed)
                })?;
            }
            Ok(())
        };
        let iteration = |r: &mut Self, store: &mut Store, steps: &mut Vec<StepRecord>, line, i| {
            for p in [Part::Episode, Part::Train, Part::Eval] {
                part(r, store, steps, line, i, p)?;
            }
            Ok::<(), ExperimentError>(())
        };

        // MS3L walks the protocol's own schedule (`protocol::Schedule`, as the live executor
        // does); the β branches leave it after the evaluation of their iteration.
        for phase in schedule(cfg).phases(&ms3l) {
            match phase {
                Phase::Episode { mode: ControlMode::Teleop, reverse, .. } => {
                    let (step, dataset, seconds, seed_phase) = if reverse {
                        ("collect-dr", ms3l.record_dataset(), cfg.reverse_s, 100)
                    } else {
                        ("collect-dn0", ms3l.nav_dataset(0), cfg.demo_s, 0)
                    };
                    self.step(store, steps, name(step.into()), |r| {
                        r.episodes(
                            step,
                            dataset,
                            ControlMode::Teleop,
                            reverse,
                            seconds,
                            seed_phase,
                            s,
                            0,
                            None,
                            main_beta,
                            &cfg.scenes,
                            None,
                            false,
                        )
                    })?;
                    if reverse {
                        self.heldout_steps(store, steps, s)?;
                    }
                }
                Phase::Episode { mode: ControlMode::SelfSupervised, iteration: i, .. } => {
                    part(self, store, steps, Line::Ms3l, i, Part::Episode)?
                }
                Phase::Train { iteration: i } => {
                    part(self, store, steps, Line::Ms3l, i, Part::Train)?
                }
                Phase::Episode { iteration: i, .. } => {
                    part(self, store, steps, Line::Ms3l, i, Part::Eval)?;
                    if self.options.pretrain_only {
                        return Ok(());
                    }
                    if i == cfg.beta_iteration {
                        for b in study_betas(cfg, main_beta) {
                            iteration(self, store, steps, Line::Beta(b), i)?;
                        }
                    }
                }
            }
        }
        if cfg.dagger {
            for i in 1..=cfg.iterations {
                iteration(self, store, steps, Line::Dagger, i)?;
            }
        }
        for control in Line::controls(cfg) {
            for i in 1..=cfg.iterations {
                iteration(self, store, steps, control, i)?;
            }
        }
        let last = u64::from(cfg.iterations) + 1;
        for d in drivers(cfg) {
            let driver = match d {
                "operator" => Driver::Operator,
                "sensor" => Driver::Sensor,
                "ms3l" => Driver::Network(ms3l.model(last)),
                _ => Driver::Network(layout(Line::Dagger).model(last)),
            };
            for task in Task::ALL {
                let step = name(format!("final/{d}-{}", task.name()));
                let st = step.clone();
                let driver = driver.clone();
                self.step(store, steps, step, |r| {
                    r.eval(&st, task, driver, cfg.trials, final_seed)
                })?;
            }
        }
        Ok(())
    }
}

/// `path` relative to `root` (for stored outputs that survive moving the run folder).
fn relative(root: &Path, path: &Path) -> PathBuf {
    path.strip_prefix(root).map(Path::to_path_buf).unwrap_or_else(|_| path.to_path_buf())
}

fn remove_dir(dir: &Path) -> Result<(), ExperimentError> {
    match std::fs::remove_dir_all(dir) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(ExperimentError::File { path: dir.into(), why: e.to_string() }),
    }
}

#[cfg(test)]
mod tests {
    /// The profile validates `depth` against its own list of names (it does not link the
    /// simulator); each of those names must be one the simulator parses.
    #[test]
    fn every_depth_mode_a_profile_accepts_is_one_the_simulator_parses() {
        for name in ms3l_policy::profile::DEPTH_MODES {
            let parsed = name.parse::<ms3l_sim::DepthMode>();
            assert!(parsed.is_ok(), "{name}: {parsed:?}");
        }
    }
}
