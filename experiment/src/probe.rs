//! The teacher probe: does π_s drive better than the net exactly where the net fails?
//!
//! The net drives a task as the evaluation drives it; the simulator is forked every
//! `fork_every_s` of the drive. Each fork within `window_s` before the collision, and every
//! `sample_every`-th fork anywhere, is a branch point: from it the next `horizon_s` are driven
//! once by the net, once by each π_s variant and once by the operator, and each branch either
//! collides or not. The endpoints are P(π_s avoids | the net collides) and P(π_s collides | the
//! net avoids), pooled over trials, with a bootstrap interval over trials (branch points of one
//! trial are not independent). What is measured and the rule that picks a default teacher were
//! written down before the probe ran (`docs/teacher-probe.md`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use ms3l_learn::policy::Policy;
use ms3l_policy::sensor_policy::SensorPolicyParams;
use ms3l_schemas::ControlMode;
use ms3l_sim::{DepthMode, Scene, Sim};

use crate::episode::{EpisodeError, EpisodeOptions, drive, sim_config};

/// One π_s to probe: its rule and the depth it sees.
#[derive(Debug, Clone, PartialEq)]
pub struct TeacherVariant {
    /// Its name in the table.
    pub name: String,
    /// The rule.
    pub sensor: SensorPolicyParams,
    /// The depth it sees (`Exact` for the upper bound; the drive's own mode otherwise).
    pub depth_mode: Option<DepthMode>,
}

impl TeacherVariant {
    /// The variants declared in `docs/teacher-probe.md`: `code`, `code-valid`, `paper` on the
    /// drive's depth, and `code-valid` on exact depth (an upper bound, not a candidate).
    pub fn declared() -> Vec<Self> {
        let on = |name: &str, depth_mode| Self {
            name: name.into(),
            sensor: SensorPolicyParams::preset(name.trim_end_matches("+exact"))
                .unwrap_or(SensorPolicyParams::code()),
            depth_mode,
        };
        vec![
            on("code", None),
            on("code-valid", None),
            on("paper", None),
            on("code-valid+exact", Some(DepthMode::Exact)),
        ]
    }
}

/// How to probe.
#[derive(Debug, Clone)]
pub struct ProbeOptions {
    /// Seconds between two forks of the net's drive.
    pub fork_every_s: f64,
    /// Forks this long before a collision are branch points.
    pub window_s: f64,
    /// Every this many forks, a fork is a branch point wherever it is.
    pub sample_every: u64,
    /// Length of each branch (s).
    pub horizon_s: f64,
}

impl Default for ProbeOptions {
    /// The declared protocol: a fork every 0.5 s, the 2 s before a collision, every fourth fork,
    /// 3 s branches.
    fn default() -> Self {
        Self { fork_every_s: 0.5, window_s: 2.0, sample_every: 4, horizon_s: 3.0 }
    }
}

/// One branch point and whether each of its branches collided.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BranchPoint {
    /// The trial's seed.
    pub trial_seed: u64,
    /// Time of the fork in the trial (s).
    pub time_s: f64,
    /// How long before the net's collision it was taken (s; `None` when the net's drive had
    /// none after it, or it was farther before it than the window).
    pub before_collision_s: Option<f64>,
    /// The net's branch collided.
    pub net: bool,
    /// The operator's branch collided.
    pub operator: bool,
    /// Each variant's branch collided, by name.
    pub teachers: BTreeMap<String, bool>,
}

/// One trial of the probe: the net's drive and its branch points.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ProbeTrial {
    /// The trial's seed.
    pub trial_seed: u64,
    /// When the net's drive collided (s; `None`: not within the trial).
    pub collision_s: Option<f64>,
    /// The branch points, in time order.
    pub points: Vec<BranchPoint>,
}

/// Probes one trial: `episode` is the evaluation's trial (the net's mode is set here), `net`
/// loads a fresh copy of the net (every branch starts with its own control step).
pub fn probe_trial(
    scene: &Scene,
    episode: &EpisodeOptions,
    net: &dyn Fn() -> Result<Policy, EpisodeError>,
    variants: &[TeacherVariant],
    opts: &ProbeOptions,
) -> Result<ProbeTrial, EpisodeError> {
    let fork_every = ((opts.fork_every_s * 30.0).round() as u64).max(1);
    let window = (opts.window_s * 30.0).round() as u64;
    let mut net_drive = EpisodeOptions { mode: ControlMode::Autonomous, ..episode.clone() };
    net_drive.record = None;
    // (fork number, frame, fork) of the forks that may still become branch points.
    let mut forks: Vec<(u64, u64, Sim)> = Vec::new();
    let sim = Sim::new(scene.clone(), sim_config(&net_drive))?;
    let result = drive(sim, Some(net()?), &net_drive, |frame, sim| {
        if frame % fork_every == 0 {
            let k = frame / fork_every;
            forks.push((k, frame, sim.fork()?));
            // Only the sampled forks and those still inside the window stay.
            forks.retain(|(k, f, _)| k % opts.sample_every == 0 || f + window >= frame);
        }
        Ok(())
    })?;
    let collided = result.metrics.collisions > 0;
    let collision_frame = collided.then(|| result.frames.saturating_sub(1));
    let mut points = Vec::new();
    for (k, frame, fork) in &forks {
        let before = collision_frame.filter(|c| c.saturating_sub(*frame) <= window && frame <= c);
        if k % opts.sample_every != 0 && before.is_none() {
            continue;
        }
        let branch = |mode: ControlMode,
                      sensor: SensorPolicyParams,
                      depth: Option<DepthMode>,
                      policy: Option<Policy>|
         -> Result<bool, EpisodeError> {
            let mut start = fork.fork()?;
            if let Some(d) = depth {
                start.set_depth_mode(d)?;
            }
            let before = start.metrics().collisions;
            let mut o = EpisodeOptions {
                mode,
                seconds: opts.horizon_s,
                stop_at_first_collision: true,
                random_subset: None,
                ..net_drive.clone()
            };
            o.control.sensor = sensor;
            let r = drive(start, policy, &o, |_, _| Ok(()))?;
            Ok(r.metrics.collisions > before)
        };
        let own = net_drive.control.sensor;
        let mut teachers = BTreeMap::new();
        for v in variants {
            teachers
                .insert(v.name.clone(), branch(ControlMode::Sensor, v.sensor, v.depth_mode, None)?);
        }
        points.push(BranchPoint {
            trial_seed: episode.seed,
            time_s: *frame as f64 / 30.0,
            before_collision_s: before.map(|c| (c - frame) as f64 / 30.0),
            net: branch(ControlMode::Autonomous, own, None, Some(net()?))?,
            operator: branch(ControlMode::Teleop, own, None, None)?,
            teachers,
        });
    }
    Ok(ProbeTrial {
        trial_seed: episode.seed,
        collision_s: collided.then_some(result.metrics.time_to_first_collision_s),
        points,
    })
}

/// Why the probe stopped.
#[derive(Debug, thiserror::Error)]
pub enum ProbeError {
    /// A drive or a branch failed.
    #[error(transparent)]
    Episode(#[from] EpisodeError),
    /// A stored trial or the net's files could not be read or written.
    #[error("{path}")]
    Store {
        /// The file.
        path: PathBuf,
        /// What failed.
        #[source]
        source: std::io::Error,
    },
    /// A stored trial is not a probe trial.
    #[error("{path}: not a stored probe trial")]
    Stored {
        /// The file.
        path: PathBuf,
        /// What the parser said.
        #[source]
        source: serde_json::Error,
    },
}

/// The name a trial's result is stored under: the task, the net, the trial seed, and a digest of
/// everything that decides its outcome (the net's files, the drive, the variants, the protocol).
fn trial_key(
    job: &ProbeJob,
    variants: &[TeacherVariant],
    opts: &ProbeOptions,
) -> Result<String, ProbeError> {
    let mut text = format!("{:?}|{:?}|{:?}|{:?}", job.episode, variants, opts, job.scene);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&job.model)
        .map_err(|source| ProbeError::Store { path: job.model.clone(), source })?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file())
        .collect();
    files.sort();
    for f in files {
        let digest = ms3l_formats::digest::sha256_file(&f)
            .map_err(|source| ProbeError::Store { path: f.clone(), source })?;
        text.push_str(&format!("|{:?}={digest}", f.file_name()));
    }
    let digest = ms3l_formats::digest::sha256_hex(text.as_bytes());
    Ok(format!("{}-net{}-{}-{}", job.task, job.net_seed, job.episode.seed, &digest[..12]))
}

/// The probe of one task: every trial of every net.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TaskProbe {
    /// The task's name.
    pub task: String,
    /// Per net (the experiment's seed), its trials.
    pub nets: BTreeMap<u32, Vec<ProbeTrial>>,
}

/// One trial to run: which net, which task, which trial seed.
#[derive(Debug, Clone)]
pub struct ProbeJob {
    /// The net's experiment seed.
    pub net_seed: u32,
    /// The task's name.
    pub task: String,
    /// The scene of the task.
    pub scene: Scene,
    /// The trial (seed, noise, camera, depth, control of the drive).
    pub episode: EpisodeOptions,
    /// The net's checkpoint folder.
    pub model: std::path::PathBuf,
}

/// Runs `jobs` on `workers` threads (each libtorch single-threaded, so the numbers do not
/// depend on the count); `on_trial` hears of each finished one. Results by task, in job order.
pub fn probe_all(
    jobs: &[ProbeJob],
    variants: &[TeacherVariant],
    opts: &ProbeOptions,
    workers: usize,
    store: Option<&Path>,
    on_trial: &(dyn Fn(&ProbeJob, &ProbeTrial) + Sync),
) -> Result<Vec<TaskProbe>, ProbeError> {
    let next = std::sync::atomic::AtomicUsize::new(0);
    let mut done: Vec<Option<ProbeTrial>> = vec![None; jobs.len()];
    // A trial probed before with the same net, trial and protocol is read back, not driven again.
    let mut keys = Vec::with_capacity(jobs.len());
    for (i, job) in jobs.iter().enumerate() {
        let key = trial_key(job, variants, opts)?;
        if let Some(dir) = store {
            let path = dir.join(format!("{key}.json"));
            if path.is_file() {
                let text = std::fs::read_to_string(&path)
                    .map_err(|source| ProbeError::Store { path: path.clone(), source })?;
                let trial: ProbeTrial = serde_json::from_str(&text)
                    .map_err(|source| ProbeError::Stored { path: path.clone(), source })?;
                on_trial(job, &trial);
                done[i] = Some(trial);
            }
        }
        keys.push(key);
    }
    let todo: Vec<usize> = (0..jobs.len()).filter(|&i| done[i].is_none()).collect();
    let outcome = std::thread::scope(|s| {
        let (tx, rx) = std::sync::mpsc::channel();
        for _ in 0..workers.clamp(1, todo.len().max(1)) {
            let (tx, next, todo) = (tx.clone(), &next, &todo);
            s.spawn(move || {
                tch::set_num_threads(1);
                loop {
                    let n = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some(&i) = todo.get(n) else { break };
                    let job = &jobs[i];
                    let net = || -> Result<Policy, EpisodeError> {
                        Ok(Policy::load(&job.model, tch::Device::Cpu)?.0)
                    };
                    let r = probe_trial(&job.scene, &job.episode, &net, variants, opts);
                    if tx.send((i, r)).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        for (i, r) in rx {
            let saved = r.map_err(ProbeError::from).and_then(|t| {
                if let Some(dir) = store {
                    let path = dir.join(format!("{}.json", keys[i]));
                    let text = serde_json::to_string(&t)
                        .map_err(|source| ProbeError::Stored { path: path.clone(), source })?;
                    std::fs::create_dir_all(dir)
                        .and_then(|()| std::fs::write(&path, text))
                        .map_err(|source| ProbeError::Store { path, source })?;
                }
                Ok(t)
            });
            match saved {
                Ok(t) => {
                    on_trial(&jobs[i], &t);
                    done[i] = Some(t);
                }
                Err(e) => {
                    next.store(todo.len(), std::sync::atomic::Ordering::Relaxed);
                    return Err(e);
                }
            }
        }
        Ok(())
    });
    outcome?;
    let mut tasks: Vec<TaskProbe> = Vec::new();
    for (job, trial) in jobs.iter().zip(done) {
        let Some(trial) = trial else { continue };
        let at = match tasks.iter().position(|t| t.task == job.task) {
            Some(at) => at,
            None => {
                tasks.push(TaskProbe { task: job.task.clone(), nets: BTreeMap::new() });
                tasks.len() - 1
            }
        };
        tasks[at].nets.entry(job.net_seed).or_default().push(trial);
    }
    Ok(tasks)
}

/// The probe's table in Markdown: per task and driver, both endpoints pooled over the nets with
/// their intervals, each net's own value, and whether the bar is cleared; then the default the
/// declared rule picks (`eligible`: the variants that may become it, in the declared order).
pub fn table_markdown(
    tasks: &[TaskProbe],
    variants: &[TeacherVariant],
    eligible: &[&str],
) -> String {
    let pct = |f: &Fraction| {
        if f.value.is_nan() {
            "—".to_string()
        } else {
            format!(
                "{:.0} % [{:.0}, {:.0}] ({}/{})",
                100.0 * f.value,
                100.0 * f.ci95.0,
                100.0 * f.ci95.1,
                f.hits,
                f.of
            )
        }
    };
    let mut out = String::from(
        "| task | driver | P(avoids \\| net collides) [95 %] | per net | P(collides \\| net avoids) [95 %] | bar |\n|---|---|---|---|---|---|\n",
    );
    let mut drivers: Vec<&str> = variants.iter().map(|v| v.name.as_str()).collect();
    drivers.push("operator");
    let mut hallway: Vec<(&str, Fraction, Fraction)> = Vec::new();
    for t in tasks {
        let all: Vec<ProbeTrial> = t.nets.values().flatten().cloned().collect();
        for &d in &drivers {
            let (avoid, collide) = endpoints(&all, d);
            let per_net: Vec<String> = t
                .nets
                .iter()
                .map(|(seed, trials)| {
                    let (a, _) = endpoints(trials, d);
                    if a.value.is_nan() {
                        format!("{seed}: —")
                    } else {
                        format!("{seed}: {:.0} %", 100.0 * a.value)
                    }
                })
                .collect();
            let bar = if clears_the_bar(&avoid) { "cleared" } else { "not cleared" };
            out.push_str(&format!(
                "| {} | {d} | {} | {} | {} | {bar} |\n",
                t.task,
                pct(&avoid),
                per_net.join(", "),
                pct(&collide)
            ));
            if t.task == "busy-hallway" {
                hallway.push((d, avoid, collide));
            }
        }
    }
    out.push('\n');
    out.push_str(&match pick_default(&hallway, tasks, eligible) {
        Some(name) => format!("By the declared rule the default teacher is **`{name}`**.\n"),
        None => {
            let best = hallway
                .iter()
                .filter(|(d, _, _)| eligible.contains(d))
                .max_by(|a, b| a.1.value.total_cmp(&b.1.value));
            match best {
                Some((d, a, _)) => format!(
                    "No eligible variant clears the bar: `code` stays the default. The best, `{d}`, \
                     avoids {:.0} % (interval from {:.0} %) against the bar's 60 % (from above 50 %).\n",
                    100.0 * a.value,
                    100.0 * a.ci95.0
                ),
                None => "No busy-hallway probe: no default picked.\n".to_string(),
            }
        }
    });
    out
}

/// The declared rule: among the eligible variants clearing the bar in the busy hallway, the
/// highest P(avoids | net collides); within 1 point of it, the lower P(collides | net avoids),
/// then the classroom's P(avoids | net collides).
fn pick_default<'a>(
    hallway: &[(&'a str, Fraction, Fraction)],
    tasks: &[TaskProbe],
    eligible: &[&str],
) -> Option<&'a str> {
    let cleared: Vec<&(&str, Fraction, Fraction)> =
        hallway.iter().filter(|(d, a, _)| eligible.contains(d) && clears_the_bar(a)).collect();
    let top = cleared.iter().map(|(_, a, _)| a.value).fold(f64::NEG_INFINITY, f64::max);
    let classroom = |d: &str| {
        tasks
            .iter()
            .find(|t| t.task == "classroom")
            .map(|t| endpoints(&t.nets.values().flatten().cloned().collect::<Vec<_>>(), d).0.value)
            .filter(|v| !v.is_nan())
            .unwrap_or(0.0)
    };
    cleared
        .into_iter()
        .filter(|(_, a, _)| a.value >= top - 0.01)
        .min_by(|x, y| {
            let collide = |c: &Fraction| if c.value.is_nan() { 0.0 } else { c.value };
            collide(&x.2).total_cmp(&collide(&y.2)).then(classroom(y.0).total_cmp(&classroom(x.0)))
        })
        .map(|(d, _, _)| *d)
}

/// A fraction with its 95 % bootstrap interval.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Fraction {
    /// Branch points that count.
    pub hits: u64,
    /// Branch points in the denominator.
    pub of: u64,
    /// `hits / of` (NaN when `of` is 0).
    pub value: f64,
    /// 2.5th and 97.5th percentiles of the value over resamples of whole trials (NaN: none).
    pub ci95: (f64, f64),
}

/// Bootstrap resamples of the intervals.
pub const BOOTSTRAP_RESAMPLES: usize = 10_000;

/// The two endpoints of `driver` (a variant's name, or `operator`) over `trials`:
/// P(it avoids | the net collides) and P(it collides | the net avoids).
pub fn endpoints(trials: &[ProbeTrial], driver: &str) -> (Fraction, Fraction) {
    let collided = |p: &BranchPoint| match driver {
        "operator" => Some(p.operator),
        name => p.teachers.get(name).copied(),
    };
    // Per trial: (avoids where the net collides, net collides, collides where the net avoids,
    // net avoids).
    let counts: Vec<[u64; 4]> = trials
        .iter()
        .map(|t| {
            let mut c = [0u64; 4];
            for p in &t.points {
                let Some(other) = collided(p) else { continue };
                if p.net {
                    c[1] += 1;
                    c[0] += u64::from(!other);
                } else {
                    c[3] += 1;
                    c[2] += u64::from(other);
                }
            }
            c
        })
        .collect();
    let pooled = |idx: &mut dyn Iterator<Item = usize>| {
        let mut s = [0u64; 4];
        for i in idx {
            for (a, b) in s.iter_mut().zip(counts[i]) {
                *a += b;
            }
        }
        s
    };
    let all = pooled(&mut (0..counts.len()));
    let mut rng = ms3l_sim::rng::Rng::new(0);
    let (mut avoid, mut collide) = (Vec::new(), Vec::new());
    if !counts.is_empty() {
        for _ in 0..BOOTSTRAP_RESAMPLES {
            let n = counts.len();
            let s = pooled(&mut (0..n).map(|_| (rng.next_u64() % n as u64) as usize));
            if s[1] > 0 {
                avoid.push(s[0] as f64 / s[1] as f64);
            }
            if s[3] > 0 {
                collide.push(s[2] as f64 / s[3] as f64);
            }
        }
    }
    let fraction = |hits: u64, of: u64, mut resampled: Vec<f64>| {
        resampled.sort_by(f64::total_cmp);
        let pct = |q: f64| {
            if resampled.is_empty() {
                f64::NAN
            } else {
                resampled[((q * resampled.len() as f64) as usize).min(resampled.len() - 1)]
            }
        };
        Fraction {
            hits,
            of,
            value: if of == 0 { f64::NAN } else { hits as f64 / of as f64 },
            ci95: (pct(0.025), pct(0.975)),
        }
    };
    (fraction(all[0], all[1], avoid), fraction(all[2], all[3], collide))
}

/// The declared bar: P(π_s avoids | the net collides) at least 60 %, the interval's lower end
/// above 50 %.
pub fn clears_the_bar(avoids: &Fraction) -> bool {
    avoids.value >= 0.6 && avoids.ci95.0 > 0.5
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(net: bool, code: bool) -> BranchPoint {
        BranchPoint {
            trial_seed: 0,
            time_s: 0.0,
            before_collision_s: None,
            net,
            operator: false,
            teachers: [("code".to_string(), code)].into(),
        }
    }

    #[test]
    fn endpoints_count_branch_points_and_resample_trials() {
        // Trial 0: the net collides at 3 points, π_s avoids 2 of them; the net avoids at 2, π_s
        // collides at 1. Trial 1: the net collides at 1, π_s too.
        let t0 = ProbeTrial {
            trial_seed: 0,
            collision_s: Some(9.0),
            points: vec![
                point(true, false),
                point(true, false),
                point(true, true),
                point(false, true),
                point(false, false),
            ],
        };
        let t1 =
            ProbeTrial { trial_seed: 1, collision_s: Some(4.0), points: vec![point(true, true)] };
        let (avoid, collide) = endpoints(&[t0.clone(), t1], "code");
        assert_eq!((avoid.hits, avoid.of, avoid.value), (2, 4, 0.5));
        assert_eq!((collide.hits, collide.of, collide.value), (1, 2, 0.5));
        // Resampling whole trials: all of trial 0 (2/3) or all of trial 1 (0/1) or a mix.
        assert_eq!(avoid.ci95.0, 0.0);
        assert!((avoid.ci95.1 - 2.0 / 3.0).abs() < 1e-12, "{avoid:?}");
        assert!(!clears_the_bar(&avoid));
        // The operator's branches never collided.
        let (op_avoid, op_collide) = endpoints(&[t0], "operator");
        assert_eq!((op_avoid.value, op_collide.value), (1.0, 0.0));
        // A name nobody probed counts nothing.
        assert!(endpoints(&[], "lidar").0.value.is_nan());
    }

    #[test]
    fn a_branch_of_the_net_from_a_fork_replays_its_drive_into_the_same_collision() {
        // A net of random weights in the classroom, with the model's depth at a small size.
        let dir = std::env::temp_dir().join(format!("ms3l-probe-model-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let meta = crate::eval::tests::meta();
        let net = || -> Result<Policy, EpisodeError> {
            Ok(Policy::load(&dir, tch::Device::Cpu).unwrap().0)
        };
        let scene = ms3l_sim::scene::load(&ms3l_sim::scene::resolve("classroom").unwrap()).unwrap();
        let control = ms3l_policy::profile::Profile::builtin("quick").unwrap().control;
        let episode = EpisodeOptions {
            seed: 1000,
            seconds: 20.0,
            omega_noise_radps: 0.0,
            direction: ms3l_sim::Direction::Normal,
            mode: ControlMode::Autonomous,
            camera: (96, 64),
            depth_mode: DepthMode::Model,
            control,
            record: None,
            scene_name: "classroom".into(),
            preset: "quick".into(),
            iteration: 0,
            stop_at_first_collision: true,
            random_subset: None,
            operator_labels: false,
        };
        let variants = TeacherVariant::declared();
        // The first of a few random nets that drives into the furniture within the 20 s.
        let (trial, collision) = (0..8)
            .find_map(|seed| {
                tch::manual_seed(seed);
                Policy::new(ms3l_learn::nets::Arch::Code, 64, tch::Device::Cpu)
                    .save(&dir, &meta)
                    .unwrap();
                let t = probe_trial(&scene, &episode, &net, &variants, &ProbeOptions::default())
                    .unwrap();
                t.collision_s.map(|c| (t, c))
            })
            .expect("one of the random nets drives into the furniture");
        let window: Vec<&BranchPoint> =
            trial.points.iter().filter(|p| p.before_collision_s.is_some()).collect();
        assert!((1..=5).contains(&window.len()), "{trial:?}");
        for p in &window {
            let before = p.before_collision_s.unwrap();
            assert!((0.0..=2.0 + 1e-9).contains(&before), "{p:?}");
            assert!(
                (p.time_s + before - (collision - 1.0 / 30.0)).abs() < 0.04,
                "{p:?} {collision}"
            );
            // The net from the fork is the net of the drive: it meets the same collision
            // whenever that lies within the branch's 3 s.
            assert!(p.net, "{p:?}");
            assert_eq!(p.teachers.len(), variants.len());
        }
        // Sampled points come every fourth fork (2 s), the window's in between.
        assert!(trial.points.iter().all(|p| p.before_collision_s.is_some()
            || ((p.time_s / 2.0).round() - p.time_s / 2.0).abs() < 1e-9));
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn the_table_picks_the_default_by_the_declared_rule() {
        // In the busy hallway `code` avoids 1 of 2, `code-valid` 9 of 10 over two trials (each
        // trial alike, so the interval is the point): it clears the bar and becomes the default.
        let trial = |seed: u64, valid_avoids: usize| ProbeTrial {
            trial_seed: seed,
            collision_s: Some(5.0),
            points: (0..5)
                .map(|i| BranchPoint {
                    teachers: [
                        ("code".to_string(), i % 2 == 0),
                        ("code-valid".to_string(), i >= valid_avoids),
                    ]
                    .into(),
                    ..point(true, false)
                })
                .collect(),
        };
        let task = |name: &str| TaskProbe {
            task: name.into(),
            nets: [(0, vec![trial(0, 5)]), (1, vec![trial(1, 4)])].into(),
        };
        let variants: Vec<TeacherVariant> =
            TeacherVariant::declared().into_iter().take(2).collect();
        let md = table_markdown(
            &[task("busy-hallway"), task("classroom")],
            &variants,
            &["code", "code-valid"],
        );
        assert!(
            md.contains(
                "| busy-hallway | code-valid | 90 % [80, 100] (9/10) | 0: 100 %, 1: 80 % |"
            ),
            "{md}"
        );
        assert!(md.contains("| busy-hallway | code | 40 % "), "{md}");
        assert!(md.contains("default teacher is **`code-valid`**"), "{md}");
        // Not eligible: nothing clears the bar, and the note says by how much the best misses.
        let md = table_markdown(&[task("busy-hallway")], &variants, &["code"]);
        assert!(md.contains("`code` stays the default. The best, `code`, avoids 40 %"), "{md}");
    }

    #[test]
    fn the_declared_variants_are_the_documented_ones() {
        let v = TeacherVariant::declared();
        let names: Vec<&str> = v.iter().map(|v| v.name.as_str()).collect();
        assert_eq!(names, ["code", "code-valid", "paper", "code-valid+exact"]);
        assert_eq!(v[1].sensor, SensorPolicyParams::code_valid());
        assert_eq!(v[3].sensor, SensorPolicyParams::code_valid());
        assert_eq!(v[3].depth_mode, Some(DepthMode::Exact));
        let bar = Fraction { hits: 0, of: 0, value: 0.6, ci95: (0.51, 0.7) };
        assert!(clears_the_bar(&bar));
        assert!(!clears_the_bar(&Fraction { ci95: (0.5, 0.7), ..bar }));
    }
}
