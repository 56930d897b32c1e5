//! The paper's evaluation (§IV.C, Fig. 7): a driver on three tasks — the busy hallway, the
//! classroom, the hallway with controller noise — over several trials, each measured by the
//! distance and time until the first collision within the 250 s cap (plus the total distance and
//! the collision count), reported as means with 95 % confidence intervals.

use std::path::PathBuf;

use ms3l_schemas::ControlMode;
use ms3l_sim::base::PAPER_OMEGA_NOISE_RADPS;
use ms3l_sim::scene::StartPose;
use ms3l_sim::world::EPISODE_CAP_S;
use ms3l_sim::{DepthMode, Direction, OperatorModel, Scene, Sim};

use crate::episode::{EpisodeError, EpisodeOptions, EpisodeResult, drive, sim_config};
use ms3l_learn::policy::Policy;
use ms3l_policy::config::ControlConfig;

/// One of the paper's three evaluation tasks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Task {
    /// The training route as it was driven (`hallway`, no noise): the per-iteration evaluation
    /// (Fig. 4b), not one of the three comparison tasks.
    Hallway,
    /// The hallway with people walking (`hallway-busy`).
    BusyHallway,
    /// The classroom: tables, chairs, their legs.
    Classroom,
    /// The hallway with the paper's noise on ω (σ 4.25 rad/s).
    Noise,
}

impl Task {
    /// The paper's three comparison tasks, in its order.
    pub const ALL: [Task; 3] = [Task::BusyHallway, Task::Classroom, Task::Noise];

    /// The scene the task runs in.
    pub fn scene(self) -> &'static str {
        match self {
            Task::BusyHallway => "hallway-busy",
            Task::Classroom => "classroom",
            Task::Noise | Task::Hallway => "hallway",
        }
    }

    /// The noise task's σ on ω (rad/s; 0 for the others).
    pub fn omega_noise_radps(self) -> f32 {
        match self {
            Task::Noise => PAPER_OMEGA_NOISE_RADPS,
            _ => 0.0,
        }
    }

    /// The task's name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Task::Hallway => "hallway",
            Task::BusyHallway => "busy-hallway",
            Task::Classroom => "classroom",
            Task::Noise => "noise",
        }
    }
}

impl std::str::FromStr for Task {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        [Task::Hallway, Task::BusyHallway, Task::Classroom, Task::Noise]
            .into_iter()
            .find(|t| t.name() == s)
            .ok_or_else(|| {
                format!("unknown task {s:?} (busy-hallway | classroom | noise | hallway)")
            })
    }
}

/// Who drives.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Driver {
    /// The simulated operator (the human baseline).
    Operator,
    /// The sensor policy π_s.
    Sensor,
    /// The navigation network of a checkpoint folder, loaded afresh for every trial.
    Network(PathBuf),
}

impl Driver {
    fn mode(&self) -> ControlMode {
        match self {
            Driver::Operator => ControlMode::Teleop,
            Driver::Sensor => ControlMode::Sensor,
            Driver::Network(_) => ControlMode::Autonomous,
        }
    }
}

/// An evaluation that could not be run.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// An episode failed.
    #[error("episode")]
    Episode(#[from] EpisodeError),
    /// The checkpoint could not be loaded.
    #[error("loading the model")]
    Checkpoint(#[from] ms3l_learn::checkpoint::CheckpointError),
    /// The scene's route has no room for the start poses asked for.
    #[error("scene {scene}: no room along the route for {per_direction} start poses each way")]
    NoStarts {
        /// The scene.
        scene: String,
        /// Start poses asked for per direction.
        per_direction: usize,
    },
}

/// The start pose of each trial of `opts` in `scene`: `None` for the scene's own start.
pub fn trial_starts(
    scene: &Scene,
    opts: &EvalOptions,
) -> Result<Vec<Option<StartPose>>, EvalError> {
    if opts.start_poses == 0 {
        return Ok(vec![None; opts.trials as usize]);
    }
    let starts = scene.spread_starts(opts.start_poses).ok_or_else(|| EvalError::NoStarts {
        scene: scene.name.clone(),
        per_direction: opts.start_poses,
    })?;
    Ok((0..opts.trials as usize).map(|k| Some(starts[k % starts.len()])).collect())
}

/// Mean, spread and 95 % confidence interval of one metric over the trials.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Summary {
    /// Trials.
    pub n: usize,
    /// Mean.
    #[serde(deserialize_with = "ms3l_formats::json::f64_or_nan")]
    pub mean: f64,
    /// Sample standard deviation (0 for one trial).
    #[serde(deserialize_with = "ms3l_formats::json::f64_or_nan")]
    pub std: f64,
    /// Half-width of the 95 % confidence interval of the mean (Student's t; ∞ for one trial,
    /// stored as `null` and read back as NaN).
    #[serde(deserialize_with = "ms3l_formats::json::f64_or_nan")]
    pub ci95: f64,
}

/// The 97.5 % quantile of Student's t with `df` degrees of freedom.
pub fn t975(df: usize) -> f64 {
    const TABLE: [f64; 10] =
        [12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228];
    match df {
        0 => f64::INFINITY,
        1..=10 => TABLE[df - 1],
        11..=20 => 2.086 + (2.228 - 2.086) * (20 - df) as f64 / 10.0,
        21..=30 => 2.042 + (2.086 - 2.042) * (30 - df) as f64 / 10.0,
        _ => 1.96,
    }
}

impl Summary {
    /// The summary of `values` (`n` = 0 gives NaNs).
    pub fn of(values: &[f64]) -> Self {
        let n = values.len();
        let mean = values.iter().sum::<f64>() / n as f64;
        let std = if n > 1 {
            (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
        } else {
            0.0
        };
        let ci95 = if n > 1 { t975(n - 1) * std / (n as f64).sqrt() } else { f64::INFINITY };
        Self { n, mean, std, ci95 }
    }
}

/// A driver's trials on one task.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct TaskReport {
    /// The task.
    pub task: Task,
    /// Every trial's result, in seed order.
    pub trials: Vec<EpisodeResult>,
    /// Distance until the first collision (m, within the cap).
    pub distance_to_first_collision_m: Summary,
    /// Progress along the route until the first collision (m, within the cap); `None` in
    /// results stored before it was measured.
    #[serde(default)]
    pub progress_to_first_collision_m: Option<Summary>,
    /// Time until the first collision (s, capped).
    pub time_to_first_collision_s: Summary,
    /// Distance over the whole episode (m).
    pub travelled_m: Summary,
    /// Collisions per episode.
    pub collisions: Summary,
    /// Trials with at least one collision.
    pub trials_with_collision: usize,
}

/// How to evaluate.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// Trials per task (seeds `first_seed`, `first_seed + 1`, …).
    pub trials: u32,
    /// The first trial's seed (evaluation seeds should differ from the training runs').
    pub first_seed: u64,
    /// Episode length (s; the paper's cap is 250 s).
    pub seconds: f64,
    /// Camera resolution rendered.
    pub camera: (u32, u32),
    /// Depth π_s (and the recovery) see.
    pub depth_mode: DepthMode,
    /// Sensor policy, recovery, β (unused: nothing is recorded).
    pub control: ControlConfig,
    /// Run every trial to the cap, for the total distance and the collision count over the whole
    /// cap; otherwise a trial ends at its first collision, which changes neither the distance nor
    /// the time to it (the paper's metrics) and saves the rest of the cap.
    pub to_cap: bool,
    /// Trials run at once, each on one thread with one libtorch intra-op thread (0: one per
    /// core). The numbers do not depend on it: every trial runs single-threaded either way.
    pub jobs: usize,
    /// What the operator knows when it drives a task: `Camera` (the default), as the paper's
    /// operators, who drove the test tasks by the robot's first-person view.
    pub operator: OperatorModel,
    /// Start poses per route direction ([`Scene::spread_starts`]): trial k starts from pose
    /// k mod their number (the normal direction's first, then the reverse's), so a task's trials
    /// cover its whole loop both ways. 0: every trial from the scene's own normal start.
    pub start_poses: usize,
}

impl EvalOptions {
    /// `trials` trials of 250 s from seed 1000, 336×188 with SGBM depth.
    pub fn new(control: ControlConfig, trials: u32) -> Self {
        Self {
            trials,
            first_seed: 1000,
            seconds: EPISODE_CAP_S,
            camera: (336, 188),
            depth_mode: DepthMode::Sgbm,
            control,
            to_cap: false,
            jobs: 0,
            operator: OperatorModel::Camera,
            start_poses: 0,
        }
    }

    /// The trials that run at once: `jobs`, or one per core, never more than there are trials.
    pub fn workers(&self) -> usize {
        let cores = std::thread::available_parallelism().map_or(1, usize::from);
        let jobs = if self.jobs == 0 { cores } else { self.jobs };
        jobs.clamp(1, (self.trials as usize).max(1))
    }
}

/// Runs `driver` on `task` (in `scene`) for the trials of `opts` on `device`, up to
/// [`EvalOptions::workers`] trials at once; `on_trial` hears of each finished trial (in the order
/// they finish). The report lists the trials in seed order.
pub fn evaluate(
    task: Task,
    scene: &Scene,
    driver: &Driver,
    device: tch::Device,
    opts: &EvalOptions,
    mut on_trial: impl FnMut(u32, &EpisodeResult),
) -> Result<TaskReport, EvalError> {
    let starts = trial_starts(scene, opts)?;
    let trial = |k: u32| -> Result<EpisodeResult, EvalError> {
        let start = starts[k as usize];
        let episode = EpisodeOptions {
            seed: opts.first_seed + k as u64,
            seconds: opts.seconds,
            omega_noise_radps: task.omega_noise_radps(),
            direction: start.map_or(Direction::Normal, |s| s.direction),
            mode: driver.mode(),
            camera: opts.camera,
            depth_mode: opts.depth_mode,
            control: opts.control,
            record: None,
            scene_name: task.scene().into(),
            preset: String::new(),
            iteration: 0,
            stop_at_first_collision: !opts.to_cap,
            random_subset: None,
            operator_labels: false,
        };
        let net = match driver {
            Driver::Network(dir) => Some(Policy::load(dir, device)?.0),
            _ => None,
        };
        let mut config = sim_config(&episode);
        config.start = start;
        if matches!(driver, Driver::Operator) {
            config.operator = opts.operator;
        }
        let sim = Sim::new(scene.clone(), config).map_err(EpisodeError::from)?;
        let mut result = drive(sim, net, &episode, |_, _| Ok(()))?;
        result.start = start.map(Into::into);
        Ok(result)
    };
    let mut done: Vec<Option<EpisodeResult>> = vec![None; opts.trials as usize];
    let next = std::sync::atomic::AtomicU32::new(0);
    let threads_before = tch::get_num_threads();
    let outcome = std::thread::scope(|s| {
        let (tx, rx) = std::sync::mpsc::channel();
        for _ in 0..opts.workers() {
            let (tx, next, trial) = (tx.clone(), &next, &trial);
            s.spawn(move || {
                // One intra-op thread per trial: a trial's floating-point sums then run in the
                // same order whether it runs alone or beside others, so the numbers are the same.
                tch::set_num_threads(1);
                loop {
                    let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    if k >= opts.trials || tx.send((k, trial(k))).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        for (k, result) in rx {
            match result {
                Ok(r) => {
                    on_trial(k, &r);
                    done[k as usize] = Some(r);
                }
                Err(e) => {
                    // The other workers stop at their next trial.
                    next.store(opts.trials, std::sync::atomic::Ordering::Relaxed);
                    return Err(e);
                }
            }
        }
        Ok(())
    });
    // The global intra-op setting is the caller's again (libtorch keeps one per process too).
    tch::set_num_threads(threads_before);
    outcome?;
    let trials: Vec<EpisodeResult> = done.into_iter().flatten().collect();
    let metric =
        |f: fn(&EpisodeResult) -> f64| Summary::of(&trials.iter().map(f).collect::<Vec<_>>());
    Ok(TaskReport {
        task,
        distance_to_first_collision_m: metric(|r| r.metrics.distance_to_first_collision_m),
        progress_to_first_collision_m: trials
            .iter()
            .map(|r| r.metrics.progress_to_first_collision_m)
            .collect::<Option<Vec<f64>>>()
            .map(|p| Summary::of(&p)),
        time_to_first_collision_s: metric(|r| r.metrics.time_to_first_collision_s),
        travelled_m: metric(|r| r.metrics.travelled_m),
        collisions: metric(|r| r.metrics.collisions as f64),
        trials_with_collision: trials.iter().filter(|r| r.metrics.collisions > 0).count(),
        trials,
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    #[test]
    fn a_trial_ended_at_its_first_collision_measures_what_the_full_trial_does() {
        // π_s in the classroom bumps into furniture within seconds on these seeds.
        let full = EvalOptions { to_cap: true, ..quick_opts(3, 30.0) };
        let cut = quick_opts(3, 30.0);
        let scene = scene(Task::Classroom);
        let run = |o: &EvalOptions| {
            evaluate(Task::Classroom, &scene, &Driver::Sensor, tch::Device::Cpu, o, |_, _| {})
                .unwrap()
        };
        let (full, cut) = (run(&full), run(&cut));
        let mut collided = 0;
        for (f, c) in full.trials.iter().zip(&cut.trials) {
            assert_eq!(
                f.metrics.distance_to_first_collision_m, c.metrics.distance_to_first_collision_m,
                "{f:?} {c:?}"
            );
            assert_eq!(f.metrics.time_to_first_collision_s, c.metrics.time_to_first_collision_s);
            assert_eq!(
                f.metrics.progress_to_first_collision_m,
                c.metrics.progress_to_first_collision_m
            );
            assert!(c.metrics.progress_to_first_collision_m.is_some());
            if f.metrics.collisions > 0 {
                collided += 1;
                // It ended on the frame of the bump.
                assert_eq!(c.metrics.collisions, 1);
                assert!(c.frames < f.frames, "{} {}", c.frames, f.frames);
                assert!((c.metrics.time_s - c.metrics.time_to_first_collision_s).abs() < 0.05);
            } else {
                assert_eq!(c.frames, f.frames);
            }
        }
        assert!(collided > 0, "no trial collided, so nothing was cut: {full:?}");
    }

    #[test]
    fn trials_in_parallel_give_the_serial_numbers() {
        let dir = std::env::temp_dir().join(format!("ms3l-eval-par-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        tch::manual_seed(11);
        let policy = Policy::new(ms3l_learn::nets::Arch::Code, 64, tch::Device::Cpu);
        policy.save(&dir, &meta()).unwrap();
        let driver = Driver::Network(dir.clone());
        let scene = scene(Task::Noise);
        let run = |jobs| {
            let opts = EvalOptions { jobs, to_cap: true, ..quick_opts(4, 4.0) };
            let mut order = vec![];
            let r = evaluate(Task::Noise, &scene, &driver, tch::Device::Cpu, &opts, |k, _| {
                order.push(k)
            })
            .unwrap();
            order.sort();
            assert_eq!(order, [0, 1, 2, 3]);
            serde_json::to_string(&r).unwrap()
        };
        let serial = run(1);
        assert_eq!(run(3), serial);
        assert_eq!(run(0), serial);
        std::fs::remove_dir_all(dir).unwrap();
    }

    /// The sidecar of a random `quick` net saved by a test.
    pub(crate) fn meta() -> ms3l_learn::checkpoint::CheckpointMeta {
        ms3l_learn::checkpoint::CheckpointMeta {
            format: ms3l_learn::checkpoint::FORMAT_VERSION,
            network: "navigation".into(),
            architecture: ms3l_learn::nets::Arch::Code,
            preset: "quick".into(),
            input_size: 64,
            iteration: 0,
            datasets: vec![],
            validation_losses: Default::default(),
            record_ranks: vec![],
        }
    }

    #[test]
    fn trials_from_every_start_pose_cut_at_their_first_collision_measure_the_full_trials() {
        // Eight trials, one from each start pose of the classroom (four each way), where π_s
        // bumps into furniture within seconds.
        let cut = EvalOptions { start_poses: 4, ..quick_opts(8, 20.0) };
        let full = EvalOptions { to_cap: true, ..cut.clone() };
        let scene = scene(Task::Classroom);
        let starts = trial_starts(&scene, &cut).unwrap();
        let poses = scene.spread_starts(4).unwrap();
        assert_eq!(starts, poses.iter().copied().map(Some).collect::<Vec<_>>());
        let run = |o: &EvalOptions| {
            evaluate(Task::Classroom, &scene, &Driver::Sensor, tch::Device::Cpu, o, |_, _| {})
                .unwrap()
        };
        let (full, cut) = (run(&full), run(&cut));
        let mut collided = 0;
        for (f, c) in full.trials.iter().zip(&cut.trials) {
            assert_eq!(
                f.metrics.distance_to_first_collision_m,
                c.metrics.distance_to_first_collision_m
            );
            assert_eq!(
                f.metrics.progress_to_first_collision_m,
                c.metrics.progress_to_first_collision_m
            );
            assert_eq!(f.metrics.time_to_first_collision_s, c.metrics.time_to_first_collision_s);
            collided += usize::from(f.metrics.collisions > 0);
        }
        assert!(collided >= 4, "{collided} of 8 collided");
        // Each trial names its start in the results.
        for (t, pose) in cut.trials.iter().zip(&poses) {
            assert_eq!(t.start, Some(crate::episode::TrialStart::from(*pose)));
        }
        // The starts differ, so the trials do: not one start repeated eight times.
        let mut distances: Vec<u64> =
            cut.trials.iter().map(|t| t.metrics.distance_to_first_collision_m.to_bits()).collect();
        distances.sort_unstable();
        distances.dedup();
        assert!(distances.len() >= 6, "{distances:?}");
    }

    #[test]
    fn summaries_give_the_t_interval_of_the_mean() {
        let s = Summary::of(&[1.0, 2.0, 3.0, 4.0, 5.0]);
        assert_eq!((s.n, s.mean), (5, 3.0));
        assert!((s.std - 2.5f64.sqrt()).abs() < 1e-12);
        assert!((s.ci95 - 2.776 * 2.5f64.sqrt() / 5f64.sqrt()).abs() < 1e-9);
        let one = Summary::of(&[7.0]);
        assert_eq!((one.mean, one.std), (7.0, 0.0));
        assert!(one.ci95.is_infinite());
    }

    #[test]
    fn tasks_by_name() {
        assert_eq!("noise".parse::<Task>().unwrap().omega_noise_radps(), 4.25);
        assert_eq!("busy-hallway".parse::<Task>().unwrap().scene(), "hallway-busy");
        assert!("corridor".parse::<Task>().unwrap_err().contains("busy-hallway"));
    }

    fn quick_opts(trials: u32, seconds: f64) -> EvalOptions {
        let control = ms3l_policy::profile::Profile::builtin("quick").unwrap().control;
        EvalOptions {
            seconds,
            jobs: 1,
            camera: (96, 64),
            depth_mode: DepthMode::Model,
            ..EvalOptions::new(control, trials)
        }
    }

    fn scene(task: Task) -> Scene {
        ms3l_sim::scene::load(&ms3l_sim::scene::resolve(task.scene()).unwrap()).unwrap()
    }

    #[test]
    fn an_evaluation_summarises_its_trials() {
        let opts = quick_opts(3, 6.0);
        let mut heard = Vec::new();
        let r = evaluate(
            Task::Classroom,
            &scene(Task::Classroom),
            &Driver::Sensor,
            tch::Device::Cpu,
            &opts,
            |k, _| heard.push(k),
        )
        .unwrap();
        assert_eq!(heard, vec![0, 1, 2]);
        assert_eq!(r.trials.len(), 3);
        let d: Vec<f64> =
            r.trials.iter().map(|t| t.metrics.distance_to_first_collision_m).collect();
        assert_eq!(r.distance_to_first_collision_m, Summary::of(&d));
        assert_eq!(
            r.trials_with_collision,
            r.trials.iter().filter(|t| t.metrics.collisions > 0).count()
        );
        // Different seeds, different trials; nothing recorded, π_s drove.
        assert!(r.trials.iter().all(|t| t.recorded == 0 && t.executed.contains_key("sensor")));
        assert!(r.trials.iter().all(|t| t.metrics.time_to_first_collision_s <= 6.0 + 1e-6));
    }

    #[test]
    fn a_checkpoint_drives_the_noise_task() {
        let dir = std::env::temp_dir().join(format!("ms3l-eval-model-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        tch::manual_seed(5);
        let policy = Policy::new(ms3l_learn::nets::Arch::Code, 64, tch::Device::Cpu);
        policy.save(&dir, &meta()).unwrap();
        let r = evaluate(
            Task::Noise,
            &scene(Task::Noise),
            &Driver::Network(dir.clone()),
            tch::Device::Cpu,
            &quick_opts(1, 3.0),
            |_, _| {},
        )
        .unwrap();
        assert!(r.trials[0].executed.contains_key("nav"), "{:?}", r.trials[0].executed);
        let missing = evaluate(
            Task::Noise,
            &scene(Task::Noise),
            &Driver::Network(dir.join("nothing")),
            tch::Device::Cpu,
            &quick_opts(1, 1.0),
            |_, _| {},
        );
        assert!(matches!(missing, Err(EvalError::Checkpoint(_))));
        std::fs::remove_dir_all(dir).unwrap();
    }
}
