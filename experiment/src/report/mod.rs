//! The experiment's report: `results.json` (every number), CSV tables, PNG figures and
//! `report.md`, which puts them beside the paper's and states claim by claim what reproduces.
//! Everything is computed from the stored step outputs, so a resumed run reports the same.

mod claims;
mod csv;
mod markdown;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::{
    ExperimentConfig, ExperimentError, Line, Outcome, StepOutput, TrainOutput, drivers, study_betas,
};
use crate::episode::{EpisodeStats, OMEGA_BINS, P_RECORD_BINS};
use crate::eval::{Summary, Task, TaskReport, t975};

/// The paper's Table 1: samples recorded in iterations 0–4.
pub const PAPER_TABLE1: [u64; 5] = [7500, 351, 853, 790, 335];
/// DAgger's samples over the five iterations in the paper (§IV.C).
pub const PAPER_DAGGER_TOTAL: u64 = 37_500;
/// The ratio the paper states.
pub const PAPER_STATED_RATIO: f64 = 2.8;

/// Samples per iteration (Table 1).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Table1 {
    /// MS3L's samples in iterations 0..=k (mean over seeds).
    pub ms3l: Vec<f64>,
    /// DAgger's (iteration 0 is the shared demonstration).
    pub dagger: Vec<f64>,
    /// Sums.
    pub ms3l_total: f64,
    /// Sums.
    pub dagger_total: f64,
    /// DAgger / MS3L.
    pub ratio: f64,
    /// Human-labelled samples: MS3L's are the demonstration's only.
    pub ms3l_human_labelled: f64,
    /// DAgger's: all.
    pub dagger_human_labelled: f64,
}

/// The recording rule in one self-supervised iteration (MS3L's main line).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct RecordingRow {
    /// Iteration (1..=k).
    pub iteration: u32,
    /// Frames the robot ran.
    pub frames: u64,
    /// Frames recorded (p_record > β).
    pub recorded: u64,
    /// recorded / frames.
    pub fraction: f64,
    /// Of the recorded, the authors' crash frames (`code`).
    #[serde(default)]
    pub crash_frames: u64,
    /// p_record over the frames, bins of 0.05 on [0, 1].
    pub p_record_histogram: Vec<u64>,
    /// Largest p_record.
    #[serde(deserialize_with = "ms3l_formats::json::f64_or_nan")]
    pub p_record_max: f64,
    /// ε rate of the data the head used here was trained on (by the training before).
    pub head_epsilon_rate: f64,
    /// τ of those labels.
    pub head_tau: f32,
}

/// Losses of one training (Fig. 4a).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct LossRow {
    /// `ms3l`, `dagger`, `beta-…`.
    pub line: String,
    /// Iteration whose data was complete.
    pub iteration: u32,
    /// π_θn's kept validation MSE.
    #[serde(deserialize_with = "ms3l_formats::json::f64_or_nan")]
    pub nav_val: f64,
    /// π_θr's kept validation BCE.
    #[serde(deserialize_with = "ms3l_formats::json::f64_or_nan")]
    pub record_val: f64,
    /// π_θr's validation accuracy.
    pub record_accuracy: Option<f64>,
    /// Majority-class accuracy.
    pub record_chance: Option<f64>,
    /// ε rate of the recording data.
    pub epsilon_rate: f64,
    /// τ.
    pub tau: f32,
    /// Samples in the aggregate.
    pub nav_samples: usize,
    /// Recording samples.
    pub record_samples: usize,
    /// Seconds training took (the kept attempt).
    pub seconds: f64,
    /// Trainings run (mean over seeds): more than 1 when a net learned nothing and was retrained.
    pub attempts: f64,
    /// Validation MSE of always answering the mean label.
    #[serde(deserialize_with = "ms3l_formats::json::f64_or_nan")]
    pub baseline_mse: f64,
    /// π_θn's skill ratio on the whole held-out set (mean over seeds; 1 = no skill).
    #[serde(default = "nan", deserialize_with = "ms3l_formats::json::f64_or_nan")]
    pub heldout_skill: f64,
    /// The same for ω alone.
    #[serde(default = "nan", deserialize_with = "ms3l_formats::json::f64_or_nan")]
    pub heldout_omega_skill: f64,
    /// Fraction of the held-out frames where the label turns that the net turns the same way.
    #[serde(default = "nan", deserialize_with = "ms3l_formats::json::f64_or_nan")]
    pub heldout_turn_agreement: f64,
}

fn nan() -> f64 {
    f64::NAN
}

/// One training's π_θn on one part of the held-out set, for one seed (as stored in its step).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct HeldoutRow {
    /// The seed.
    pub seed: u32,
    /// `ms3l`, `dagger`, `beta-…`.
    pub line: String,
    /// Iteration whose data was complete.
    pub iteration: u32,
    /// The part (`seen`, `reversed`, `unseen`, `all`).
    pub part: String,
    /// The scores.
    pub score: ms3l_learn::heldout::HeldoutScore,
}

/// One metric set of evaluation trials.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct EvalRow {
    /// Line or driver.
    pub who: String,
    /// Iteration (per-iteration evaluations) or the final one.
    pub iteration: u32,
    /// Task name.
    pub task: String,
    /// Distance to the first collision (m, capped episode).
    pub distance_m: Summary,
    /// Progress along the route to the first collision (m), over seeds; `None` when a trial
    /// was stored before it was measured.
    #[serde(default)]
    pub progress_m: Option<Summary>,
    /// Time to the first collision (s, capped).
    pub time_s: Summary,
    /// Distance over the whole episode (m).
    pub travelled_m: Summary,
    /// Collisions per episode.
    pub collisions: Summary,
    /// Trials with a collision.
    pub trials_with_collision: usize,
    /// Trials.
    pub trials: usize,
    /// Each trial's distance to the first collision, seed after seed.
    pub distances: Vec<f64>,
    /// Each seed's mean distance to the first collision: the samples of the intervals.
    #[serde(default)]
    pub seed_distances: Vec<f64>,
    /// Each seed's mean progress along the route to the first collision (empty when a trial
    /// was stored before it was measured): the samples under a protocol, whose endpoint it is.
    #[serde(default)]
    pub seed_progress: Vec<f64>,
    /// Trials whose first collision was with a person (the nearest person's centre within
    /// [`PERSON_CONTACT_M`] of the robot's); the others hit the scene.
    #[serde(default)]
    pub first_collision_with_person: usize,
}

/// A collision this close to a person's centre (m) was with that person: the robot's radius
/// (0.17 m) and a person's (≤ 0.3 m), with a margin for the step the contact was found in.
pub const PERSON_CONTACT_M: f32 = 0.6;

/// The β study (Fig. 6 and the β figure).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct BetaRow {
    /// β.
    pub beta: f32,
    /// Samples recorded in the study's iteration.
    pub recorded: f64,
    /// Of frames.
    pub fraction: f64,
    /// Evaluation after the study's iteration.
    pub eval: EvalRow,
}

/// π_s as the teacher on one line's self-supervised frames (all iterations and seeds), for one
/// π_s state or `all`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct TeacherRow {
    /// `ms3l` or `random-subset`.
    pub line: String,
    /// π_s's state, or `all`.
    pub state: String,
    /// Frames the rule kept.
    pub kept: crate::episode::TeacherCounts,
    /// Frames it dropped.
    pub dropped: crate::episode::TeacherCounts,
}

/// A claim of the paper checked here.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Claim {
    /// What the paper says.
    pub claim: String,
    /// The paper's number(s).
    pub paper: String,
    /// Ours.
    pub here: String,
    /// `reproduces`, `does not reproduce`, `inconclusive`.
    pub verdict: String,
}

/// Everything the report shows.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Results {
    /// The preset as given.
    pub preset: String,
    /// Seeds run.
    pub seeds: u32,
    /// The main line's β.
    pub beta: f32,
    /// The schedule.
    pub config: ExperimentConfig,
    /// Table 1.
    pub table1: Table1,
    /// The recording rule per iteration.
    pub recording: Vec<RecordingRow>,
    /// Fig. 4a.
    pub losses: Vec<LossRow>,
    /// Every training's π_θn on the held-out set, per seed and part.
    #[serde(default)]
    pub heldout: Vec<HeldoutRow>,
    /// Fig. 4b: the evaluation after every iteration (hallway), MS3L and DAgger.
    pub per_iteration: Vec<EvalRow>,
    /// Fig. 5: ω of the operator's demonstration and of each iteration's MS3L samples
    /// (`OMEGA_BINS` bins on [-1, 1]), with the fraction at exactly 0.
    pub omega: Vec<(String, Vec<u64>, f64)>,
    /// The β study.
    pub beta_study: Vec<BetaRow>,
    /// Fig. 7: the final comparison.
    pub comparison: Vec<EvalRow>,
    /// π_s's FSM states: (who drove, scene) → state → frames.
    pub sensor_states: Vec<(String, String, BTreeMap<String, u64>)>,
    /// π_s's labels against the planner's, kept and dropped, per state.
    #[serde(default)]
    pub teacher: Vec<TeacherRow>,
    /// The reproduction, claim by claim.
    pub claims: Vec<Claim>,
    /// Seconds the steps took when they ran.
    pub step_seconds: f64,
    /// The commits whose code ran the steps (one, unless the run was resumed on other code).
    #[serde(default)]
    pub commits: Vec<String>,
}

fn file_error(path: &Path, e: impl std::fmt::Display) -> ExperimentError {
    ExperimentError::File { path: path.into(), why: e.to_string() }
}

/// One row from each seed's report on one task: the trials pooled inside a seed (its mean is
/// one sample), the intervals over the seeds' means.
fn pooled(reports: &[&TaskReport], who: &str, iteration: u32) -> EvalRow {
    let trials: Vec<_> = reports.iter().flat_map(|r| r.trials.iter()).collect();
    let over_seeds = |f: fn(&crate::episode::EpisodeResult) -> f64| {
        let means: Vec<f64> = reports
            .iter()
            .filter(|r| !r.trials.is_empty())
            .map(|r| r.trials.iter().map(f).sum::<f64>() / r.trials.len() as f64)
            .collect();
        means
    };
    let summary = |f| Summary::of(&over_seeds(f));
    EvalRow {
        who: who.into(),
        iteration,
        task: reports.first().map_or("", |r| r.task.name()).into(),
        distance_m: summary(|r| r.metrics.distance_to_first_collision_m),
        progress_m: trials
            .iter()
            .all(|t| t.metrics.progress_to_first_collision_m.is_some())
            .then(|| summary(|r| r.metrics.progress_to_first_collision_m.unwrap_or(f64::NAN))),
        time_s: summary(|r| r.metrics.time_to_first_collision_s),
        travelled_m: summary(|r| r.metrics.travelled_m),
        collisions: summary(|r| f64::from(r.metrics.collisions)),
        trials_with_collision: trials.iter().filter(|t| t.metrics.collisions > 0).count(),
        trials: trials.len(),
        distances: trials.iter().map(|t| t.metrics.distance_to_first_collision_m).collect(),
        seed_distances: over_seeds(|r| r.metrics.distance_to_first_collision_m),
        seed_progress: if trials.iter().all(|t| t.metrics.progress_to_first_collision_m.is_some()) {
            over_seeds(|r| r.metrics.progress_to_first_collision_m.unwrap_or(f64::NAN))
        } else {
            vec![]
        },
        first_collision_with_person: trials
            .iter()
            .filter_map(|t| t.stats.collisions_at.first())
            .filter(|c| c.nearest_person_m.is_some_and(|d| d < PERSON_CONTACT_M))
            .count(),
    }
}

/// Mean difference a − b with its Welch 95 % interval.
pub fn welch(a: &[f64], b: &[f64]) -> (f64, f64, f64) {
    let (sa, sb) = (Summary::of(a), Summary::of(b));
    let diff = sa.mean - sb.mean;
    let (va, vb) = (sa.std.powi(2) / a.len() as f64, sb.std.powi(2) / b.len() as f64);
    let se = (va + vb).sqrt();
    if a.len() < 2 || b.len() < 2 {
        return (diff, f64::NEG_INFINITY, f64::INFINITY);
    }
    if se == 0.0 {
        return (diff, diff, diff);
    }
    let df =
        (va + vb).powi(2) / (va.powi(2) / (a.len() - 1) as f64 + vb.powi(2) / (b.len() - 1) as f64);
    let half = t975(df.floor().max(1.0) as usize) * se;
    (diff, diff - half, diff + half)
}

/// Mean difference a − b with its paired 95 % interval: Student's t over the per-sample
/// differences `a[i] − b[i]` (the samples are seeds, and `a[i]`, `b[i]` share seed i's
/// demonstration, pre-training and evaluation seeds and start poses). `None` when the two do
/// not pair (different lengths).
pub fn paired(a: &[f64], b: &[f64]) -> Option<(f64, f64, f64)> {
    if a.len() != b.len() {
        return None;
    }
    let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
    let s = Summary::of(&d);
    if d.len() < 2 {
        return Some((s.mean, f64::NEG_INFINITY, f64::INFINITY));
    }
    Some((s.mean, s.mean - s.ci95, s.mean + s.ci95))
}

/// Collects the results from the stored steps.
pub fn results(outcome: &Outcome) -> Results {
    let o = &outcome.options;
    let cfg = &o.profile.experiment;
    let beta = o.profile.control.beta;
    let seeds: Vec<u32> = (0..o.seeds).collect();
    let get = |s: u32, step: &str| outcome.get(&format!("seed-{s}/{step}"));
    let episodes = |s: u32, step: &str| match get(s, step) {
        Some(StepOutput::Episodes(e)) => Some(e),
        _ => None,
    };
    let trained = |s: u32, step: &str| match get(s, step) {
        Some(StepOutput::Train(t)) => Some(t),
        _ => None,
    };
    let eval = |s: u32, step: &str| match get(s, step) {
        Some(StepOutput::Eval(r)) => Some(r),
        _ => None,
    };
    let mean_over_seeds = |f: &dyn Fn(u32) -> Option<f64>| {
        let v: Vec<f64> = seeds.iter().filter_map(|&s| f(s)).collect();
        if v.is_empty() { f64::NAN } else { v.iter().sum::<f64>() / v.len() as f64 }
    };
    let k = cfg.iterations;

    // Table 1.
    let samples = |line: &str, i: u32| {
        mean_over_seeds(&|s| {
            if i == 0 {
                episodes(s, "collect-dn0").map(|e| e.recorded as f64)
            } else {
                episodes(s, &format!("{line}/iter-{i}")).map(|e| e.recorded as f64)
            }
        })
    };
    let ms3l: Vec<f64> = (0..=k).map(|i| samples("ms3l", i)).collect();
    let dagger: Vec<f64> =
        if cfg.dagger { (0..=k).map(|i| samples("dagger", i)).collect() } else { vec![] };
    let (ms3l_total, dagger_total) = (ms3l.iter().sum::<f64>(), dagger.iter().sum::<f64>());
    let table1 = Table1 {
        ms3l_human_labelled: ms3l[0],
        dagger_human_labelled: dagger_total,
        ratio: dagger_total / ms3l_total,
        ms3l,
        dagger,
        ms3l_total,
        dagger_total,
    };

    // The recording rule.
    let recording = (1..=k)
        .map(|i| {
            let mut stats = EpisodeStats::default();
            let (mut frames, mut recorded) = (0, 0);
            for &s in &seeds {
                if let Some(e) = episodes(s, &format!("ms3l/iter-{i}")) {
                    stats.add(&e.stats);
                    frames += e.frames;
                    recorded += e.recorded;
                }
            }
            let head = |f: fn(&TrainOutput) -> f64| {
                mean_over_seeds(&|s| trained(s, &format!("ms3l/train-{}", i - 1)).map(f))
            };
            RecordingRow {
                iteration: i,
                frames,
                recorded,
                fraction: recorded as f64 / frames.max(1) as f64,
                crash_frames: stats.crash_frames,
                p_record_histogram: if stats.p_record_histogram.is_empty() {
                    vec![0; P_RECORD_BINS]
                } else {
                    stats.p_record_histogram
                },
                p_record_max: stats.p_record_max,
                head_epsilon_rate: head(|t| t.report.epsilon_rate),
                head_tau: head(|t| f64::from(t.report.tau)) as f32,
            }
        })
        .collect();

    // Losses.
    let mut lines = vec![Line::Ms3l];
    if cfg.dagger {
        lines.push(Line::Dagger);
    }
    lines.extend(Line::controls(cfg));
    let betas = study_betas(cfg, beta);
    let all =
        |t: &TrainOutput| t.heldout.iter().find(|h| h.part == crate::HELDOUT_ALL).map(|h| h.score);
    let train_step = |line: Line, i: u32| {
        if i == 0 { "ms3l/train-0".to_string() } else { format!("{}/train-{i}", line.name()) }
    };
    let heldout_rows = |line: Line, i: u32| -> Vec<HeldoutRow> {
        let step = train_step(line, i);
        seeds
            .iter()
            .filter_map(|&s| trained(s, &step).map(|t| (s, t)))
            .flat_map(|(s, t)| {
                t.heldout.iter().map(move |h| HeldoutRow {
                    seed: s,
                    line: line.name(),
                    iteration: i,
                    part: h.part.clone(),
                    score: h.score,
                })
            })
            .collect()
    };
    let loss_row = |line: Line, i: u32| {
        let step = train_step(line, i);
        let m = |f: &dyn Fn(&TrainOutput) -> Option<f64>| {
            mean_over_seeds(&|s| trained(s, &step).and_then(f))
        };
        let opt = |v: f64| (!v.is_nan()).then_some(v);
        LossRow {
            line: line.name(),
            iteration: i,
            nav_val: m(&|t| t.report.nav_kept().map(|e| e.val_loss)),
            record_val: m(&|t| t.report.record_kept().map(|e| e.val_loss)),
            record_accuracy: opt(m(&|t| t.report.record_kept().and_then(|e| e.val_accuracy))),
            record_chance: opt(m(&|t| t.report.record_chance_accuracy)),
            epsilon_rate: m(&|t| Some(t.report.epsilon_rate)),
            tau: m(&|t| Some(f64::from(t.report.tau))) as f32,
            nav_samples: m(&|t| Some(t.nav_samples as f64)) as usize,
            record_samples: m(&|t| Some(t.record_samples as f64)) as usize,
            seconds: m(&|t| Some(t.report.seconds)),
            attempts: m(&|t| Some(f64::from(t.attempts))),
            baseline_mse: m(&|t| Some(t.baseline_mse)),
            heldout_skill: m(&|t| all(t).map(|h| h.skill)),
            heldout_omega_skill: m(&|t| all(t).map(|h| h.omega_skill)),
            heldout_turn_agreement: m(&|t| all(t).map(|h| h.turn_sign_agreement)),
        }
    };
    let (mut losses, mut heldout) = (vec![], vec![]);
    for &line in &lines {
        for i in 0..=k {
            if line != Line::Ms3l && i == 0 {
                continue;
            }
            losses.push(loss_row(line, i));
            heldout.extend(heldout_rows(line, i));
        }
    }
    for &b in &betas {
        losses.push(loss_row(Line::Beta(b), cfg.beta_iteration));
        heldout.extend(heldout_rows(Line::Beta(b), cfg.beta_iteration));
    }

    // Per-iteration evaluations (iteration 0 is shared).
    let eval_row = |line: Line, i: u32| {
        let step =
            if i == 0 { "ms3l/eval-0".to_string() } else { format!("{}/eval-{i}", line.name()) };
        let reports: Vec<&TaskReport> = seeds.iter().filter_map(|&s| eval(s, &step)).collect();
        pooled(&reports, &line.name(), i)
    };
    let per_iteration: Vec<EvalRow> = lines
        .iter()
        .flat_map(|&l| (0..=k).map(move |i| (l, i)))
        .map(|(l, i)| eval_row(l, i))
        .collect();

    // ω of the training data.
    let omega_of = |stats: &EpisodeStats, recorded: u64| {
        let mut h = stats.recorded_omega_histogram.clone();
        h.resize(OMEGA_BINS, 0);
        (h, stats.recorded_omega_zero as f64 / recorded.max(1) as f64)
    };
    let mut omega = vec![];
    for i in 0..=k {
        let step = if i == 0 { "collect-dn0".to_string() } else { format!("ms3l/iter-{i}") };
        let mut stats = EpisodeStats::default();
        let mut recorded = 0;
        for &s in &seeds {
            if let Some(e) = episodes(s, &step) {
                stats.add(&e.stats);
                recorded += e.recorded;
            }
        }
        let (h, zero) = omega_of(&stats, recorded);
        let name = if i == 0 {
            "D_n0 (operator)".to_string()
        } else {
            format!("D_n{i} (MS3L, π_s labels)")
        };
        omega.push((name, h, zero));
    }

    // β study.
    let bi = cfg.beta_iteration;
    let mut beta_study = vec![];
    let mut study: Vec<(f32, Line)> = vec![(beta, Line::Ms3l)];
    study.extend(betas.iter().map(|&b| (b, Line::Beta(b))));
    for (b, line) in study {
        let step = format!("{}/iter-{bi}", line.name());
        let rec = mean_over_seeds(&|s| episodes(s, &step).map(|e| e.recorded as f64));
        let frames = mean_over_seeds(&|s| episodes(s, &step).map(|e| e.frames as f64));
        let mut row = eval_row(line, bi);
        row.who = format!("β {b}");
        beta_study.push(BetaRow { beta: b, recorded: rec, fraction: rec / frames, eval: row });
    }

    // Final comparison.
    let mut comparison = vec![];
    for task in Task::ALL {
        for d in drivers(cfg) {
            let step = format!("final/{d}-{}", task.name());
            let reports: Vec<&TaskReport> = seeds.iter().filter_map(|&s| eval(s, &step)).collect();
            comparison.push(pooled(&reports, d, k));
        }
    }

    // π_s's states: while the operator drove (the demonstration) and while π_s drove (its
    // evaluation), per scene.
    let mut sensor_states = vec![];
    for name in &cfg.scenes {
        let mut states = BTreeMap::new();
        for &s in &seeds {
            if let Some(e) = episodes(s, "collect-dn0") {
                for ep in e.episodes.iter().filter(|ep| &ep.scene == name) {
                    for (st, n) in &ep.result.stats.sensor_states {
                        *states.entry(st.clone()).or_insert(0) += n;
                    }
                }
            }
        }
        sensor_states.push(("operator".to_string(), name.clone(), states));
    }
    for task in Task::ALL {
        let mut states = BTreeMap::new();
        for &s in &seeds {
            if let Some(r) = eval(s, &format!("final/sensor-{}", task.name())) {
                for t in &r.trials {
                    for (st, n) in &t.stats.sensor_states {
                        *states.entry(st.clone()).or_insert(0) += n;
                    }
                }
            }
        }
        sensor_states.push(("π_s".to_string(), task.name().to_string(), states));
    }

    // The teacher, on the lines whose iterations π_s labels.
    let mut teacher = vec![];
    let mut teacher_lines = vec![Line::Ms3l];
    if cfg.controls {
        teacher_lines.push(Line::RandomSubset);
    }
    for line in teacher_lines {
        let mut cells: BTreeMap<String, crate::episode::TeacherCell> = BTreeMap::new();
        for &s in &seeds {
            for i in 1..=k {
                if let Some(e) = episodes(s, &format!("{}/iter-{i}", line.name())) {
                    for (state, c) in &e.stats.teacher {
                        let mine = cells.entry(state.clone()).or_default();
                        mine.kept.merge(&c.kept);
                        mine.dropped.merge(&c.dropped);
                    }
                }
            }
        }
        let mut all = crate::episode::TeacherCell::default();
        for (state, c) in &cells {
            all.kept.merge(&c.kept);
            all.dropped.merge(&c.dropped);
            teacher.push(TeacherRow {
                line: line.name(),
                state: state.clone(),
                kept: c.kept,
                dropped: c.dropped,
            });
        }
        teacher.push(TeacherRow {
            line: line.name(),
            state: "all".into(),
            kept: all.kept,
            dropped: all.dropped,
        });
    }

    let mut r = Results {
        preset: o.preset.clone(),
        seeds: o.seeds,
        beta,
        config: cfg.clone(),
        table1,
        recording,
        losses,
        heldout,
        per_iteration,
        omega,
        beta_study,
        comparison,
        sensor_states,
        teacher,
        claims: vec![],
        step_seconds: outcome.steps.iter().map(|s| s.wall_s).sum(),
        commits: {
            let mut c: Vec<String> = outcome.steps.iter().map(|s| s.commit.clone()).collect();
            c.sort();
            c.dedup();
            c
        },
    };
    r.claims = claims::claims(&r);
    r
}

fn pct(x: f64) -> String {
    format!("{:.1} %", 100.0 * x)
}

fn m(s: &Summary) -> String {
    if s.ci95.is_finite() {
        format!("{:.1} ± {:.1}", s.mean, s.ci95)
    } else {
        format!("{:.1}", s.mean)
    }
}

/// Writes `results.json` and the CSV tables into the run folder; the figures are drawn from the
/// results it returns, then [`write_markdown`] links them.
pub fn write_tables(outcome: &Outcome) -> Result<Results, ExperimentError> {
    let r = results(outcome);
    let out = &outcome.out;
    let json =
        serde_json::to_string_pretty(&r).map_err(|e| file_error(&out.join("results.json"), e))?;
    write_file(&out.join("results.json"), json.as_bytes())?;
    csv::write_csvs(out, &r)?;
    Ok(r)
}

/// Writes `report.md`, which embeds the figures already drawn into the run folder.
pub fn write_markdown(
    outcome: &Outcome,
    r: &Results,
    figures: &[PathBuf],
) -> Result<(), ExperimentError> {
    let md = markdown::markdown(outcome, r, figures);
    write_file(&outcome.out.join("report.md"), md.as_bytes())
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<(), ExperimentError> {
    std::fs::write(path, bytes).map_err(|e| file_error(path, e))
}
