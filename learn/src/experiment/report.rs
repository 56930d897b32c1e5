//! The experiment's report: `results.json` (every number), CSV tables, PNG figures and
//! `report.md`, which puts them beside the paper's and states claim by claim what reproduces.
//! Everything is computed from the stored step outputs, so a resumed run reports the same.

use std::collections::BTreeMap;
use std::fmt::Write as _;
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
    #[serde(deserialize_with = "crate::json::f64_or_nan")]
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
    #[serde(deserialize_with = "crate::json::f64_or_nan")]
    pub nav_val: f64,
    /// π_θr's kept validation BCE.
    #[serde(deserialize_with = "crate::json::f64_or_nan")]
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
    #[serde(deserialize_with = "crate::json::f64_or_nan")]
    pub baseline_mse: f64,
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
    /// Each trial's distance to the first collision.
    pub distances: Vec<f64>,
}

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
    /// The reproduction, claim by claim.
    pub claims: Vec<Claim>,
    /// Seconds the steps took when they ran.
    pub step_seconds: f64,
}

fn file_error(path: &Path, e: impl std::fmt::Display) -> ExperimentError {
    ExperimentError::File { path: path.into(), why: e.to_string() }
}

fn pooled(reports: &[&TaskReport], who: &str, iteration: u32) -> EvalRow {
    let trials: Vec<_> = reports.iter().flat_map(|r| r.trials.iter()).collect();
    let metric = |f: fn(&crate::episode::EpisodeResult) -> f64| {
        Summary::of(&trials.iter().map(|t| f(t)).collect::<Vec<_>>())
    };
    EvalRow {
        who: who.into(),
        iteration,
        task: reports.first().map_or("", |r| r.task.name()).into(),
        distance_m: metric(|r| r.metrics.distance_to_first_collision_m),
        time_s: metric(|r| r.metrics.time_to_first_collision_s),
        travelled_m: metric(|r| r.metrics.travelled_m),
        collisions: metric(|r| f64::from(r.metrics.collisions)),
        trials_with_collision: trials.iter().filter(|t| t.metrics.collisions > 0).count(),
        trials: trials.len(),
        distances: trials.iter().map(|t| t.metrics.distance_to_first_collision_m).collect(),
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
    let betas = study_betas(cfg, beta);
    let loss_row = |line: Line, i: u32| {
        let step =
            if i == 0 { "ms3l/train-0".to_string() } else { format!("{}/train-{i}", line.name()) };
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
        }
    };
    let mut losses = vec![];
    for &line in &lines {
        for i in 0..=k {
            if line == Line::Dagger && i == 0 {
                continue;
            }
            losses.push(loss_row(line, i));
        }
    }
    for &b in &betas {
        losses.push(loss_row(Line::Beta(b), cfg.beta_iteration));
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

    let mut r = Results {
        preset: o.preset.clone(),
        seeds: o.seeds,
        beta,
        config: cfg.clone(),
        table1,
        recording,
        losses,
        per_iteration,
        omega,
        beta_study,
        comparison,
        sensor_states,
        claims: vec![],
        step_seconds: outcome.steps.iter().map(|s| s.wall_s).sum(),
    };
    r.claims = claims(&r);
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

/// Compares a − b: `reproduces` when the interval of the difference lies on the claimed side,
/// `does not reproduce` when it lies on the other, else `inconclusive`.
fn verdict_greater(a: &[f64], b: &[f64]) -> (String, &'static str) {
    let (d, lo, hi) = welch(a, b);
    let verdict = if lo > 0.0 {
        "reproduces"
    } else if hi < 0.0 {
        "does not reproduce"
    } else {
        "inconclusive"
    };
    (format!("difference {d:+.1} m, 95 % CI [{lo:+.1}, {hi:+.1}]"), verdict)
}

fn claims(r: &Results) -> Vec<Claim> {
    let mut c = vec![];
    let claim = |claim: &str, paper: &str, here: String, verdict: &str| Claim {
        claim: claim.into(),
        paper: paper.into(),
        here,
        verdict: verdict.into(),
    };
    // 1. The recording rule selects.
    let fractions: Vec<f64> = r.recording.iter().map(|x| x.fraction).collect();
    let (lo, hi) = fractions
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
    let selects = fractions.iter().all(|&f| (0.02..=0.30).contains(&f));
    c.push(claim(
        "The recording policy keeps a small fraction of the self-supervised frames",
        "351–853 of 7,500 per iteration (4.7–11.4 %)",
        format!("{}–{} per iteration (β {})", pct(lo), pct(hi), r.beta),
        if selects { "reproduces" } else { "does not reproduce" },
    ));
    // 2. DAgger needs more samples.
    if !r.table1.dagger.is_empty() {
        let ratio = r.table1.ratio;
        c.push(claim(
            "DAgger records more samples than MS3L",
            "2.8× as stated (its numbers give 37,500 / 9,829 = 3.8×)",
            format!(
                "{ratio:.2}× ({:.0} / {:.0}); human-labelled {:.0} against {:.0}",
                r.table1.dagger_total,
                r.table1.ms3l_total,
                r.table1.dagger_human_labelled,
                r.table1.ms3l_human_labelled
            ),
            if ratio >= 2.0 { "reproduces" } else { "does not reproduce" },
        ));
    }
    // 3. Self-supervision improves the network.
    let it = |who: &str, i: u32| r.per_iteration.iter().find(|e| e.who == who && e.iteration == i);
    let k = r.config.iterations;
    if let (Some(first), Some(last)) = (it("ms3l", 0), it("ms3l", k)) {
        let (text, verdict) = verdict_greater(&last.distances, &first.distances);
        c.push(claim(
            "Self-supervised iterations improve π_θn: distance to collision grows to its best at the last iteration (Fig. 4b)",
            "no gain in the first two iterations, then a linear increase; no collision in 250 s at the last",
            format!(
                "hallway, iteration 0: {} m, iteration {k}: {} m; {text}",
                m(&first.distance_m),
                m(&last.distance_m)
            ),
            verdict,
        ));
    }
    // 4. ω of the self-supervised data is spread.
    if let Some((_, _, zero0)) = r.omega.first() {
        // Only iterations that recorded something say anything about their samples.
        let later: Vec<f64> =
            r.omega.iter().skip(1).filter(|x| x.1.iter().sum::<u64>() > 0).map(|x| x.2).collect();
        let (here, verdict) = if later.is_empty() {
            ("no self-supervised samples were recorded".to_string(), "does not reproduce")
        } else {
            let mean_later = later.iter().sum::<f64>() / later.len() as f64;
            (
                format!(
                    "exactly ω = 0: {} of D_n0 against {} of the self-supervised samples ({} iterations that recorded, mean)",
                    pct(*zero0),
                    pct(mean_later),
                    later.len()
                ),
                if *zero0 > 0.5 && mean_later < *zero0 {
                    "reproduces"
                } else {
                    "does not reproduce"
                },
            )
        };
        c.push(claim(
            "The demonstration is mostly ω = 0; the self-supervised samples spread over ω (Fig. 5)",
            "a spike at 0 rad/s in iteration 0, flatter histograms in iterations 1–4",
            here,
            verdict,
        ));
    }
    // 5. β study.
    if r.beta_study.len() >= 2 {
        let mut rows: Vec<&BetaRow> = r.beta_study.iter().collect();
        rows.sort_by(|a, b| b.beta.total_cmp(&a.beta));
        let monotone =
            rows.windows(2).all(|w| w[0].eval.distance_m.mean >= w[1].eval.distance_m.mean);
        let (Some(top), Some(bottom)) = (rows.first(), rows.last()) else { return c };
        let (text, v) = verdict_greater(&top.eval.distances, &bottom.eval.distances);
        let listed = rows
            .iter()
            .map(|b| {
                format!("β {}: {} m ({} kept)", b.beta, m(&b.eval.distance_m), pct(b.fraction))
            })
            .collect::<Vec<_>>()
            .join("; ");
        let verdict = match (monotone, v) {
            (true, "reproduces") => "reproduces",
            (false, _) | (_, "does not reproduce") => "does not reproduce",
            _ => "inconclusive",
        };
        c.push(claim(
            "Distance falls as β is lowered (evaluated after iteration 3)",
            "β 0.99 > 0.5 > 0.1",
            format!("{listed}; highest against lowest β: {text}"),
            verdict,
        ));
    }
    // 6–9. The comparison.
    let cmp =
        |who: &str, task: Task| r.comparison.iter().find(|e| e.who == who && e.task == task.name());
    let per_task = |a: &str, b: &str| {
        Task::ALL
            .iter()
            .filter_map(|&t| Some((t, cmp(a, t)?, cmp(b, t)?)))
            .map(|(t, x, y)| (t, verdict_greater(&x.distances, &y.distances), x, y))
            .collect::<Vec<_>>()
    };
    let all_of = |rows: &[(Task, (String, &str), &EvalRow, &EvalRow)]| {
        if rows.iter().all(|r| r.1.1 == "reproduces") {
            "reproduces"
        } else if rows.iter().any(|r| r.1.1 == "does not reproduce") {
            "does not reproduce"
        } else {
            "inconclusive"
        }
    };
    let describe = |rows: &[(Task, (String, &str), &EvalRow, &EvalRow)]| {
        rows.iter()
            .map(|(t, (text, _), x, y)| {
                format!(
                    "{}: {} against {} m ({text})",
                    t.name(),
                    m(&x.distance_m),
                    m(&y.distance_m)
                )
            })
            .collect::<Vec<_>>()
            .join("; ")
    };
    let rows = per_task("ms3l", "sensor");
    if !rows.is_empty() {
        c.push(claim(
            "MS3L exceeds the sensor policy on every task",
            "MS3L > π_s in all three tasks (Fig. 7)",
            describe(&rows),
            all_of(&rows),
        ));
    }
    let busy: Vec<_> =
        per_task("operator", "ms3l").into_iter().filter(|r| r.0 == Task::BusyHallway).collect();
    if !busy.is_empty() {
        c.push(claim(
            "The operator is (slightly) better than MS3L in the busy hallway",
            "human slightly higher in the first task",
            describe(&busy),
            all_of(&busy),
        ));
    }
    let noise: Vec<_> =
        per_task("ms3l", "operator").into_iter().filter(|r| r.0 == Task::Noise).collect();
    if !noise.is_empty() {
        c.push(claim(
            "Under controller noise MS3L greatly surpasses the operator",
            "MS3L ≫ human in the third task",
            describe(&noise),
            all_of(&noise),
        ));
    }
    let dagger = per_task("dagger", "ms3l");
    if !dagger.is_empty() {
        c.push(claim(
            "DAgger is slightly better than MS3L on all three tasks",
            "DAgger ≥ MS3L in every task",
            describe(&dagger),
            all_of(&dagger),
        ));
    }
    if let Some(op) = cmp("operator", Task::Classroom) {
        c.push(claim(
            "Even the operator collides in some classroom trials",
            "\"the robot collides into obstacles even with human operator's supervision in some tests\"",
            format!("{} of {} classroom trials with a collision", op.trials_with_collision, op.trials),
            if op.trials_with_collision > 0 && op.trials_with_collision < op.trials {
                "reproduces"
            } else {
                "does not reproduce"
            },
        ));
    }
    c
}

/// Writes `results.json`, the CSV tables, the figures and `report.md` into the run folder.
pub fn write(outcome: &Outcome) -> Result<Results, ExperimentError> {
    let r = results(outcome);
    let out = &outcome.out;
    let json =
        serde_json::to_string_pretty(&r).map_err(|e| file_error(&out.join("results.json"), e))?;
    write_file(&out.join("results.json"), json.as_bytes())?;
    write_csvs(out, &r)?;
    let figures = super::figures::draw_all(outcome, &r)?;
    let md = markdown(outcome, &r, &figures);
    write_file(&out.join("report.md"), md.as_bytes())?;
    Ok(r)
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<(), ExperimentError> {
    std::fs::write(path, bytes).map_err(|e| file_error(path, e))
}

fn csv_row(cells: &[String]) -> String {
    let quoted: Vec<String> = cells
        .iter()
        .map(|c| {
            if c.contains([',', '"']) {
                format!("\"{}\"", c.replace('"', "\"\""))
            } else {
                c.clone()
            }
        })
        .collect();
    quoted.join(",") + "\n"
}

fn write_csvs(out: &Path, r: &Results) -> Result<(), ExperimentError> {
    let mut t1 =
        csv_row(&["iteration", "ms3l", "dagger", "paper_ms3l", "paper_dagger"].map(String::from));
    for (i, s) in r.table1.ms3l.iter().enumerate() {
        t1 += &csv_row(&[
            i.to_string(),
            format!("{s:.1}"),
            r.table1.dagger.get(i).map_or(String::new(), |d| format!("{d:.1}")),
            PAPER_TABLE1.get(i).map_or(String::new(), u64::to_string),
            (if i < 5 { "7500" } else { "" }).into(),
        ]);
    }
    write_file(&out.join("table1.csv"), t1.as_bytes())?;
    let eval_header = [
        "who",
        "iteration",
        "task",
        "trials",
        "distance_m",
        "distance_ci95",
        "time_s",
        "time_ci95",
        "travelled_m",
        "collisions",
        "trials_with_collision",
    ]
    .map(String::from);
    let eval_line = |e: &EvalRow| {
        csv_row(&[
            e.who.clone(),
            e.iteration.to_string(),
            e.task.clone(),
            e.trials.to_string(),
            format!("{:.3}", e.distance_m.mean),
            format!("{:.3}", e.distance_m.ci95),
            format!("{:.3}", e.time_s.mean),
            format!("{:.3}", e.time_s.ci95),
            format!("{:.3}", e.travelled_m.mean),
            format!("{:.3}", e.collisions.mean),
            e.trials_with_collision.to_string(),
        ])
    };
    let table = |rows: &mut dyn Iterator<Item = &EvalRow>| {
        let mut s = csv_row(&eval_header);
        rows.for_each(|e| s += &eval_line(e));
        s
    };
    write_file(&out.join("per_iteration.csv"), table(&mut r.per_iteration.iter()).as_bytes())?;
    write_file(&out.join("comparison.csv"), table(&mut r.comparison.iter()).as_bytes())?;
    write_file(&out.join("beta.csv"), table(&mut r.beta_study.iter().map(|b| &b.eval)).as_bytes())?;
    let mut l = csv_row(
        &[
            "line",
            "iteration",
            "nav_val_mse",
            "record_val_bce",
            "record_accuracy",
            "record_chance",
            "epsilon_rate",
            "tau",
            "nav_samples",
            "record_samples",
            "seconds",
        ]
        .map(String::from),
    );
    for x in &r.losses {
        l += &csv_row(&[
            x.line.clone(),
            x.iteration.to_string(),
            format!("{:.6}", x.nav_val),
            format!("{:.6}", x.baseline_mse),
            format!("{:.0}", x.attempts),
            format!("{:.6}", x.record_val),
            x.record_accuracy.map_or(String::new(), |v| format!("{v:.4}")),
            x.record_chance.map_or(String::new(), |v| format!("{v:.4}")),
            format!("{:.4}", x.epsilon_rate),
            format!("{:.6}", x.tau),
            x.nav_samples.to_string(),
            x.record_samples.to_string(),
            format!("{:.1}", x.seconds),
        ]);
    }
    write_file(&out.join("losses.csv"), l.as_bytes())?;
    let mut rec = csv_row(
        &[
            "iteration",
            "frames",
            "recorded",
            "fraction",
            "p_record_max",
            "head_epsilon_rate",
            "head_tau",
        ]
        .map(String::from),
    );
    for x in &r.recording {
        rec += &csv_row(&[
            x.iteration.to_string(),
            x.frames.to_string(),
            x.recorded.to_string(),
            format!("{:.5}", x.fraction),
            format!("{:.4}", x.p_record_max),
            format!("{:.4}", x.head_epsilon_rate),
            format!("{:.6}", x.head_tau),
        ]);
    }
    write_file(&out.join("recording.csv"), rec.as_bytes())
}

fn markdown(outcome: &Outcome, r: &Results, figures: &[PathBuf]) -> String {
    let cfg = &r.config;
    let mut s = String::new();
    let k = cfg.iterations;
    let _ = writeln!(s, "# MS3L experiment: preset `{}`, {} seed(s)\n", r.preset, r.seeds);
    let _ = writeln!(
        s,
        "Scenes {:?}; demonstration {} s, reversed drive {} s, k = {k} iterations of {} s, evaluation \
         cap {} s, {} trial(s) per iteration evaluation and {} per comparison cell, camera {}×{} with \
         `{}` depth, β {}, network input {} px, `{}` architecture. Steps took {:.0} s when they ran \
         ({} of {} steps ran in this invocation, the rest were reused).\n",
        cfg.scenes,
        cfg.demo_s,
        cfg.reverse_s,
        cfg.iteration_s,
        cfg.eval_s,
        cfg.iteration_trials,
        cfg.trials,
        cfg.camera[0],
        cfg.camera[1],
        cfg.depth,
        r.beta,
        outcome.options.profile.train.input,
        format!("{:?}", outcome.options.profile.train.arch).to_lowercase(),
        r.step_seconds,
        outcome.fresh,
        outcome.steps.len(),
    );
    let _ = writeln!(
        s,
        "Numbers are means over trials (pooled over seeds) ± the half-width of the 95 % confidence interval of the mean (Student's t). Every number is in `results.json` and the CSV files.\n"
    );

    // Table 1.
    let _ = writeln!(s, "## Samples per iteration (Table 1)\n");
    let header: Vec<String> = (0..=k).map(|i| i.to_string()).collect();
    let _ = writeln!(s, "| iteration | {} | total |", header.join(" | "));
    let _ = writeln!(s, "|---|{}---|", "---|".repeat(header.len()));
    let row = |v: &[f64]| v.iter().map(|x| format!("{x:.0}")).collect::<Vec<_>>().join(" | ");
    let _ = writeln!(
        s,
        "| paper, MS3L | {} | 9829 |",
        PAPER_TABLE1.iter().map(u64::to_string).collect::<Vec<_>>().join(" | ")
    );
    let _ = writeln!(s, "| paper, DAgger | {} | 37500 |", ["7500"; 5].join(" | "));
    let _ = writeln!(s, "| MS3L here | {} | {:.0} |", row(&r.table1.ms3l), r.table1.ms3l_total);
    if !r.table1.dagger.is_empty() {
        let _ = writeln!(
            s,
            "| DAgger here | {} | {:.0} |",
            row(&r.table1.dagger),
            r.table1.dagger_total
        );
    }
    let _ = writeln!(
        s,
        "\nDAgger / MS3L here: **{:.2}×** (human-labelled: {:.0} against {:.0}). The paper states 2.8×; its own \
         numbers give 37,500 / 9,829 = 3.8×.\n",
        r.table1.ratio, r.table1.dagger_human_labelled, r.table1.ms3l_human_labelled
    );

    // Recording.
    let _ = writeln!(s, "## The recording rule per iteration\n");
    let _ = writeln!(
        s,
        "| iteration | frames | recorded | of which crash frames | fraction | max p_record | ε rate of the head's data | τ |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|");
    for x in &r.recording {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {:.3} | {} | {:.5} |",
            x.iteration,
            x.frames,
            x.recorded,
            x.crash_frames,
            pct(x.fraction),
            x.p_record_max,
            pct(x.head_epsilon_rate),
            x.head_tau
        );
    }
    let _ = writeln!(s);
    let fig = |name: &str| figures.iter().any(|f| f.file_name().is_some_and(|n| n == name));
    if fig("p_record.png") {
        let _ = writeln!(s, "![p_record per iteration](p_record.png)\n");
    }

    // Losses.
    let _ = writeln!(s, "## Validation losses (Fig. 4a)\n");
    let _ = writeln!(
        s,
        "π_θn's validation MSE beside that of always answering the mean label (a net at {}× that \
         or worse has collapsed and is retrained with the next seed, up to {} trainings; \
         `attempts` counts them).\n",
        super::COLLAPSE_FACTOR,
        super::TRAIN_ATTEMPTS
    );
    let _ = writeln!(
        s,
        "| line | iteration | π_θn MSE (mean label) | π_θr BCE | π_θr accuracy (chance) | ε rate | τ | samples (nav / rec) | attempts | s |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|");
    for x in &r.losses {
        let acc = match (x.record_accuracy, x.record_chance) {
            (Some(a), Some(c)) => format!("{} ({})", pct(a), pct(c)),
            (Some(a), None) => pct(a),
            _ => "–".into(),
        };
        let _ = writeln!(
            s,
            "| {} | {} | {:.4} ({:.4}) | {:.4} | {acc} | {} | {:.5} | {} / {} | {:.0} | {:.0} |",
            x.line,
            x.iteration,
            x.nav_val,
            x.baseline_mse,
            x.record_val,
            pct(x.epsilon_rate),
            x.tau,
            x.nav_samples,
            x.record_samples,
            x.attempts,
            x.seconds
        );
    }
    if fig("fig4a_losses.png") {
        let _ = writeln!(s, "\n![validation losses](fig4a_losses.png)\n");
    }

    // Per iteration.
    let _ = writeln!(
        s,
        "## Distance and time to the first collision per iteration (Fig. 4b, hallway)\n"
    );
    let _ = writeln!(
        s,
        "The plain hallway has no people: its trials differ only by the seed's random draws \
         (sensor noise, depth holes), so a deterministic net drives nearly the same path each time \
         and the intervals here are narrow; the comparison below (people, furniture, controller \
         noise) varies more.\n"
    );
    let _ = writeln!(
        s,
        "| line | iteration | distance (m) | time (s) | travelled (m) | collisions | trials with one |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|");
    for e in &r.per_iteration {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {:.1} | {} / {} |",
            e.who,
            e.iteration,
            m(&e.distance_m),
            m(&e.time_s),
            m(&e.travelled_m),
            e.collisions.mean,
            e.trials_with_collision,
            e.trials
        );
    }
    if fig("fig4b_collision.png") {
        let _ = writeln!(s, "\n![distance and time per iteration](fig4b_collision.png)\n");
    }

    // ω.
    let _ = writeln!(s, "## ω of the training samples (Fig. 5)\n");
    let _ = writeln!(s, "| data | samples | exactly ω = 0 |");
    let _ = writeln!(s, "|---|---|---|");
    for (name, h, zero) in &r.omega {
        let _ = writeln!(s, "| {name} | {} | {} |", h.iter().sum::<u64>(), pct(*zero));
    }
    if fig("fig5_omega.png") {
        let _ = writeln!(s, "\n![omega histograms](fig5_omega.png)\n");
    }

    // β.
    let _ = writeln!(s, "## The β study (iteration {})\n", cfg.beta_iteration);
    let _ = writeln!(
        s,
        "Iterations before {} ran at β {}; the study re-runs iteration {} with each β, retrains and evaluates.\n",
        cfg.beta_iteration, r.beta, cfg.beta_iteration
    );
    let _ = writeln!(s, "| β | recorded | fraction | distance (m) | time (s) | collisions |");
    let _ = writeln!(s, "|---|---|---|---|---|---|");
    for b in &r.beta_study {
        let _ = writeln!(
            s,
            "| {} | {:.0} | {} | {} | {} | {:.1} |",
            b.beta,
            b.recorded,
            pct(b.fraction),
            m(&b.eval.distance_m),
            m(&b.eval.time_s),
            b.eval.collisions.mean
        );
    }
    if fig("fig6_beta_samples.png") {
        let _ = writeln!(
            s,
            "\nFrames recorded under each β, sampled evenly (Fig. 6):\n\n![samples per beta](fig6_beta_samples.png)\n"
        );
    }
    if fig("beta.png") {
        let _ = writeln!(s, "![distance per beta](beta.png)\n");
    }

    // Comparison.
    let _ = writeln!(s, "## The comparison (Fig. 7)\n");
    let _ = writeln!(
        s,
        "| task | driver | distance (m) | time (s) | travelled (m) | collisions | trials with one |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|");
    for e in &r.comparison {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {:.1} | {} / {} |",
            e.task,
            e.who,
            m(&e.distance_m),
            m(&e.time_s),
            m(&e.travelled_m),
            e.collisions.mean,
            e.trials_with_collision,
            e.trials
        );
    }
    if fig("fig7_comparison.png") {
        let _ = writeln!(s, "\n![comparison](fig7_comparison.png)\n");
    }

    // Sensor states.
    let _ = writeln!(s, "## π_s's states\n");
    let _ = writeln!(
        s,
        "Fraction of frames per FSM state, while the operator drove the demonstration and while π_s drove its evaluation.\n"
    );
    let mut names: Vec<&String> = r.sensor_states.iter().flat_map(|x| x.2.keys()).collect();
    names.sort();
    names.dedup();
    let _ = writeln!(
        s,
        "| driver | scene | frames | {} |",
        names.iter().map(|n| n.as_str()).collect::<Vec<_>>().join(" | ")
    );
    let _ = writeln!(s, "|---|---|---|{}", "---|".repeat(names.len()));
    for (who, scene, states) in &r.sensor_states {
        let total: u64 = states.values().sum();
        let cells: Vec<String> = names
            .iter()
            .map(|n| pct(*states.get(*n).unwrap_or(&0) as f64 / total.max(1) as f64))
            .collect();
        let _ = writeln!(s, "| {who} | {scene} | {total} | {} |", cells.join(" | "));
    }

    // Claims.
    let _ = writeln!(s, "\n## What reproduces\n");
    let _ = writeln!(
        s,
        "A claim reproduces when the interval of the difference lies on the paper's side, does not when it lies on the other side, and is inconclusive otherwise.\n"
    );
    let _ = writeln!(s, "| claim | paper | here | verdict |");
    let _ = writeln!(s, "|---|---|---|---|");
    for c in &r.claims {
        let _ = writeln!(s, "| {} | {} | {} | **{}** |", c.claim, c.paper, c.here, c.verdict);
    }
    let _ = writeln!(
        s,
        "\n## Files\n\n`results.json` (everything above), `table1.csv`, `recording.csv`, `losses.csv`, \
         `per_iteration.csv`, `beta.csv`, `comparison.csv`, the figures, `config.json` (settings, \
         seeds, versions), `steps.log`, and per step its output under `steps/`; datasets and models \
         under `seed-*/`."
    );
    s
}
