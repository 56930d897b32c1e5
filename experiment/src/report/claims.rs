//! The reproduction, claim by claim: each of the paper's findings against ours, with a verdict
//! from the 95 % interval of the difference. The samples are seeds (each seed's mean over its
//! trials, start poses pooled): trials of one seed share its trained nets and say nothing of
//! training noise. Every line of a seed shares its demonstration, pre-training, evaluation seeds
//! and start poses, so two lines' seeds pair: the interval is Student's t over the per-seed
//! differences (Welch's over the two lists only where they do not pair).

use super::{BetaRow, Claim, EvalRow, Results, m, paired, pct, welch};
use crate::eval::Task;

/// The verdict on an interval of a difference whose claimed side is above 0.
fn verdict_of(lo: f64, hi: f64) -> &'static str {
    if lo > 0.0 {
        "reproduces"
    } else if hi < 0.0 {
        "does not reproduce"
    } else {
        "inconclusive"
    }
}

/// Compares a − b: `reproduces` when the interval of the difference lies on the claimed side,
/// `does not reproduce` when it lies on the other, else `inconclusive`.
fn verdict_greater(a: &[f64], b: &[f64]) -> (String, &'static str) {
    let (d, lo, hi) = paired(a, b).unwrap_or_else(|| welch(a, b));
    let verdict = verdict_of(lo, hi);
    (format!("difference {d:+.1} m, 95 % CI [{lo:+.1}, {hi:+.1}]"), verdict)
}

/// What a claim about driving compares: under a protocol, its endpoint, the progress along the
/// route to the first collision; otherwise the paper's odometer distance to it.
#[derive(Clone, Copy)]
struct Endpoint {
    progress: bool,
}

impl Endpoint {
    fn of(r: &Results) -> Self {
        Self { progress: r.config.protocol.is_some() }
    }

    /// Per-seed samples of `e` (the distance where progress was not measured).
    fn samples(self, e: &EvalRow) -> &[f64] {
        if self.progress && !e.seed_progress.is_empty() {
            &e.seed_progress
        } else {
            &e.seed_distances
        }
    }

    /// Mean ± interval of `e`, as the report prints it.
    fn shown(self, e: &EvalRow) -> String {
        match (&e.progress_m, self.progress && !e.seed_progress.is_empty()) {
            (Some(p), true) => m(p),
            _ => m(&e.distance_m),
        }
    }

    /// Names what is compared, for the claim's text.
    fn what(self) -> &'static str {
        if self.progress { "progress along the route to the first collision" } else { "distance" }
    }
}

pub(super) fn claims(r: &Results) -> Vec<Claim> {
    let mut c = vec![];
    let ep = Endpoint::of(r);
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
    // The paper's own β beside the main line's, where the β study ran it.
    let at_099 = r
        .beta_study
        .iter()
        .find(|b| (b.beta - 0.99).abs() < 1e-6 && b.beta != r.beta)
        .map_or(String::new(), |b| {
            format!("; β 0.99 at iteration {}: {}", r.config.beta_iteration, pct(b.fraction))
        });
    c.push(claim(
        "The recording policy keeps a small fraction of the self-supervised frames",
        "351–853 of 7,500 per iteration (4.7–11.4 %)",
        format!("{}–{} per iteration (β {}){at_099}", pct(lo), pct(hi), r.beta),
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
        let (text, verdict) = verdict_greater(ep.samples(last), ep.samples(first));
        c.push(claim(
            "Self-supervised iterations improve π_θn: distance to collision grows to its best at the last iteration (Fig. 4b)",
            "no gain in the first two iterations, then a linear increase; no collision in 250 s at the last",
            format!(
                "hallway ({}), iteration 0: {} m, iteration {k}: {} m; {text}",
                ep.what(),
                ep.shown(first),
                ep.shown(last)
            ),
            verdict,
        ));
    }
    // 3b. The gain comes from the self-supervised data, and the head selects better than chance.
    if let Some(last) = it("ms3l", k) {
        for (control, claim_text, paper) in [
            (
                "no-new-data",
                "The gain comes from the self-supervised data: MS3L after the last iteration beats retraining as long on the demonstration alone",
                "implied: the iterations add data and the distance grows (Fig. 4b)",
            ),
            (
                "random-subset",
                "The recording head selects better than chance: MS3L beats as many self-supervised frames drawn at random",
                "implied: the recording policy keeps the frames worth learning from",
            ),
            (
                "head-operator",
                "π_s's labels teach more than the operator's on the same selection: MS3L beats the frames its head selects labelled by the operator (a diagnostic of which carries the result, the selection or the labels)",
                "not measured (the paper's premise is that π_s's labels may stand in for a human's)",
            ),
        ] {
            if let Some(other) = it(control, k) {
                let (text, verdict) = verdict_greater(ep.samples(last), ep.samples(other));
                c.push(claim(
                    claim_text,
                    paper,
                    format!(
                        "hallway ({}), iteration {k}: MS3L {} m, {control} {} m; {text}",
                        ep.what(),
                        ep.shown(last),
                        ep.shown(other)
                    ),
                    verdict,
                ));
            }
        }
    }
    // 3c. What the iterations do on frames of a scene no training used (not a claim of the
    // paper, which had no such set; the learning's question: does the net generalise).
    let unseen = |i: u32| -> Vec<f64> {
        r.heldout
            .iter()
            .filter(|h| h.line == "ms3l" && h.iteration == i && h.part == "unseen")
            .map(|h| h.score.skill)
            .filter(|x| x.is_finite())
            .collect()
    };
    let (before, after) = (unseen(0), unseen(k));
    if !before.is_empty() && !after.is_empty() {
        let (d, lo, hi) = paired(&before, &after).unwrap_or_else(|| welch(&before, &after));
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        c.push(claim(
            "The self-supervised iterations carry over to a scene no training used: π_θn's held-out skill ratio there falls (lower is better)",
            "not measured (implied by deploying the net in new places)",
            format!(
                "unseen scene, iteration 0: {:.2}, iteration {k}: {:.2} (1 = the mean label); fall {d:+.2}, 95 % CI [{lo:+.2}, {hi:+.2}]",
                mean(&before),
                mean(&after)
            ),
            verdict_of(lo, hi),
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
        let (text, v) = verdict_greater(ep.samples(&top.eval), ep.samples(&bottom.eval));
        let listed = rows
            .iter()
            .map(|b| format!("β {}: {} m ({} kept)", b.beta, ep.shown(&b.eval), pct(b.fraction)))
            .collect::<Vec<_>>()
            .join("; ");
        // As every claim: judged by the interval. Means out of order with overlapping intervals
        // are noise, not evidence against the paper; it reproduces only when the means fall in
        // order and the interval of highest against lowest β lies on the paper's side.
        let verdict = match (monotone, v) {
            (true, "reproduces") => "reproduces",
            (_, "does not reproduce") => "does not reproduce",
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
            .map(|(t, x, y)| (t, verdict_greater(ep.samples(x), ep.samples(y)), x, y))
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
                    "{} ({}): {} against {} m ({text})",
                    t.name(),
                    ep.what(),
                    ep.shown(x),
                    ep.shown(y)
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
    let busy: Vec<_> = per_task("operator", "ms3l")
        .into_iter()
        .filter(|r| matches!(r.0, Task::BusyHallway | Task::Classroom))
        .collect();
    if !busy.is_empty() {
        c.push(claim(
            "The operator is (slightly) better than MS3L in the busy hallway and the classroom",
            "human slightly higher in the first task; MS3L \"near-human\" in the first two",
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

/// Under a protocol, its primary endpoint as a report section: MS3L − no-new-data in progress
/// along the route in the hallway after the last iteration, each seed's mean over its trials,
/// paired over seeds. `None` outside a protocol or before both lines' last evaluation exists.
pub(super) fn primary_endpoint(r: &Results) -> Option<String> {
    let version = r.config.protocol.as_ref()?;
    let k = r.config.iterations;
    let row = |who: &str| r.per_iteration.iter().find(|e| e.who == who && e.iteration == k);
    let (a, b) = (&row("ms3l")?.seed_progress, &row("no-new-data")?.seed_progress);
    let (d, lo, hi) = paired(a, b).filter(|_| !a.is_empty())?;
    let verdict = verdict_of(lo, hi);
    let mut s = format!(
        "## The primary endpoint (protocol version {version})\n\nMS3L − no-new-data: progress along \
         the route to the first collision in the hallway after iteration {k} (m), each seed's mean \
         over its trials (start poses pooled); the interval is Student's t over the per-seed \
         differences.\n\n| seed | MS3L | no-new-data | difference |\n|---|---|---|---|\n"
    );
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        s += &format!("| {i} | {x:.2} | {y:.2} | {:+.2} |\n", x - y);
    }
    s += &format!(
        "\nMean difference **{d:+.2} m**, 95 % CI [{lo:+.2}, {hi:+.2}] (half-width {:.2} m, {} \
         seeds): **{verdict}**.\n",
        (hi - lo) / 2.0,
        a.len()
    );
    Some(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The committed three-seed `paper-cpu` results.
    fn paper_cpu() -> Results {
        serde_json::from_str(include_str!("../../../docs/experiment-paper-cpu/results.json"))
            .unwrap()
    }

    fn beta_verdict(r: &Results) -> String {
        let c = claims(r);
        c.into_iter().find(|c| c.claim.starts_with("Distance falls as β")).unwrap().verdict
    }

    #[test]
    fn intervals_pair_the_seeds_as_a_hand_computation_does() {
        // The committed run's hallway after iteration 4, MS3L against no-new-data, per seed.
        let r = paper_cpu();
        let row =
            |who: &str| r.per_iteration.iter().find(|e| e.who == who && e.iteration == 4).unwrap();
        let (a, b) = (&row("ms3l").seed_distances, &row("no-new-data").seed_distances);
        assert_eq!(a.len(), 3);
        // By hand: the three differences, their mean and sample sd, t(2) = 4.303.
        let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
        let mean = (d[0] + d[1] + d[2]) / 3.0;
        let sd = (d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / 2.0).sqrt();
        let half = 4.303 * sd / 3f64.sqrt();
        let (pd, lo, hi) = paired(a, b).unwrap();
        assert!((pd - mean).abs() < 1e-9 && (lo - (mean - half)).abs() < 1e-3, "{lo} {hi}");
        assert!((hi - (mean + half)).abs() < 1e-3);
        // Welch by hand on the same lists.
        let var = |v: &[f64]| {
            let m = v.iter().sum::<f64>() / v.len() as f64;
            v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64
        };
        let (va, vb) = (var(a) / 3.0, var(b) / 3.0);
        let df = (va + vb).powi(2) / (va.powi(2) / 2.0 + vb.powi(2) / 2.0);
        let (wd, wlo, _) = welch(a, b);
        let t = super::super::t975(df.floor() as usize);
        assert!((wd - mean).abs() < 1e-9);
        assert!((wlo - (mean - t * (va + vb).sqrt())).abs() < 1e-6);
        // The claim quotes the paired interval.
        let text = claims(&r)
            .into_iter()
            .find(|c| c.claim.starts_with("The gain comes from the self-supervised data"))
            .unwrap()
            .here;
        assert!(text.contains(&format!("[{:+.1}, {:+.1}]", mean - half, mean + half)), "{text}");
        // Lists that do not pair fall back to Welch.
        assert!(paired(&a[..2], b).is_none());
    }

    #[test]
    fn under_a_protocol_claims_judge_progress_along_the_route() {
        let mut r = paper_cpu();
        let gain = |r: &Results| {
            claims(r)
                .into_iter()
                .find(|c| c.claim.starts_with("The gain comes from the self-supervised data"))
                .unwrap()
        };
        let set = |r: &mut Results, who: &str, v: Vec<f64>| {
            let row = r.per_iteration.iter_mut().find(|e| e.who == who && e.iteration == 4);
            row.unwrap().seed_progress = v;
        };
        set(&mut r, "ms3l", vec![20.0, 21.0, 22.5]);
        set(&mut r, "no-new-data", vec![10.0, 10.5, 11.0]);
        // Without a protocol: the odometer's distances, inconclusive as committed.
        assert_eq!(gain(&r).verdict, "inconclusive");
        r.config.protocol = Some("1".into());
        let c = gain(&r);
        assert_eq!(c.verdict, "reproduces", "{}", c.here);
        assert!(c.here.contains("progress along the route"), "{}", c.here);
        let (d, lo, hi) = paired(&[20.0, 21.0, 22.5], &[10.0, 10.5, 11.0]).unwrap();
        assert!(c.here.contains(&format!("difference {d:+.1} m, 95 % CI [{lo:+.1}, {hi:+.1}]")));
    }

    #[test]
    fn the_primary_endpoint_is_reported_per_seed_and_paired_under_a_protocol() {
        let mut r = paper_cpu();
        assert!(primary_endpoint(&r).is_none(), "no protocol, no primary endpoint");
        r.config.protocol = Some("1".into());
        for (who, v) in [("ms3l", [5.0, 6.0, 8.0]), ("no-new-data", [4.0, 4.5, 7.0])] {
            let row = r.per_iteration.iter_mut().find(|e| e.who == who && e.iteration == 4);
            row.unwrap().seed_progress = v.to_vec();
        }
        let s = primary_endpoint(&r).unwrap();
        assert!(s.contains("protocol version 1"), "{s}");
        assert!(s.contains("| 1 | 6.00 | 4.50 | +1.50 |"), "{s}");
        let (d, lo, hi) = paired(&[5.0, 6.0, 8.0], &[4.0, 4.5, 7.0]).unwrap();
        assert!(s.contains(&format!("**{d:+.2} m**, 95 % CI [{lo:+.2}, {hi:+.2}]")), "{s}");
        assert!(s.contains("**inconclusive**") == (lo <= 0.0 && hi >= 0.0), "{s}");
    }

    #[test]
    fn the_beta_study_is_judged_by_its_interval_not_by_the_order_of_noisy_means() {
        let mut r = paper_cpu();
        // β 0.9 drove less far than β 0.5 (9.6 against 9.9 m), inside each other's intervals.
        assert_eq!(beta_verdict(&r), "inconclusive");
        // Far apart in the paper's order: reproduces; in the other order: does not.
        let set = |r: &mut Results, beta: f32, m: f64| {
            let row = r.beta_study.iter_mut().find(|b| (b.beta - beta).abs() < 1e-6).unwrap();
            row.eval.seed_distances = vec![m, m + 0.5, m - 0.5];
            row.eval.distance_m.mean = m;
        };
        for (beta, m) in [(0.99, 40.0), (0.9, 30.0), (0.5, 20.0), (0.1, 10.0)] {
            set(&mut r, beta, m);
        }
        assert_eq!(beta_verdict(&r), "reproduces");
        for (beta, m) in [(0.99, 10.0), (0.9, 20.0), (0.5, 30.0), (0.1, 40.0)] {
            set(&mut r, beta, m);
        }
        assert_eq!(beta_verdict(&r), "does not reproduce");
    }
}
