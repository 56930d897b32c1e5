//! `report.md`: the tables and figures beside the paper's numbers, and what reproduces.

use std::fmt::Write as _;
use std::path::PathBuf;

use super::{EvalRow, PAPER_TABLE1, Results, m, pct};
use crate::Outcome;

/// Said beside a table whose turn agreement some stored step counted with the old rule.
const OLD_TURN_COUNTING: &str = "**Counted the old way**: some of the steps behind this table were \
    run by code that compared the signs of ω with `signum`, under which driving straight (ω = 0) \
    agreed with every left turn; its agreement rates are too high wherever π_s or the net drove \
    straight. Runs made since count ω = 0 as no turn.";

pub(super) fn markdown(outcome: &Outcome, r: &Results, figures: &[PathBuf]) -> String {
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
    if let Some(version) = &cfg.protocol {
        let _ = writeln!(
            s,
            "Follows version {version} of the pre-registered protocol ([`docs/protocol.md`]\
             (../protocol.md)), committed before this run.\n"
        );
    }
    if cfg.start_poses > 0 {
        let _ = writeln!(
            s,
            "Every evaluation cycles its trials through {} start poses, {} each way round the \
             route.\n",
            2 * cfg.start_poses,
            cfg.start_poses
        );
    }
    let _ = writeln!(
        s,
        "Ran on commit {}.\n",
        if r.commits.is_empty() { "unknown".to_string() } else { r.commits.join(", ") }
    );
    let _ = writeln!(
        s,
        "The statistical unit is the seed: a seed's trials are pooled into its mean, and numbers \
         are means over seeds ± the half-width of the 95 % confidence interval of that mean \
         (Student's t over the seeds; none with one seed). Trials of one seed share its trained \
         nets, so their spread says nothing about training noise. {} Every number is in \
         `results.json` and the CSV files.\n",
        if cfg.eval_to_cap {
            "Evaluation trials run to the cap."
        } else {
            "An evaluation trial ends at its first collision (the distance and time to it are the \
             paper's metrics), so `travelled` is the distance to it and a trial has at most one \
             collision."
        }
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

    // The teacher.
    if !r.teacher.is_empty() {
        let _ = writeln!(s, "## The teacher: π_s's labels against the planner's\n");
        let _ = writeln!(
            s,
            "On every frame the net drove in the self-supervised iterations (all iterations and \
             seeds), π_s's ω against the command of the simulator's operator on the same frame, \
             for the frames the recording rule kept (their labels are the new data) and those it \
             dropped. *Agreement*: where the planner turns (normalised |ω| ≥ {}), the share of \
             frames where π_s turns the same way (π_s driving straight agrees with no turn); \
             |Δω|: the mean normalised difference. If the rule filters π_s's errors, the kept \
             frames agree more than the dropped.\n",
            ms3l_learn::heldout::TURN_OMEGA
        );
        if r.teacher.iter().any(|x| x.kept.counted_the_old_way() || x.dropped.counted_the_old_way())
        {
            let _ = writeln!(s, "{OLD_TURN_COUNTING}\n");
        }
        let _ = writeln!(
            s,
            "| line | π_s state | kept: frames | turns | agreement | \\|Δω\\| | dropped: frames | turns | agreement | \\|Δω\\| |"
        );
        let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|");
        for x in &r.teacher {
            let c = |t: &crate::episode::TeacherCounts| {
                format!(
                    "{} | {} | {} | {:.3}",
                    t.frames,
                    t.planner_turns,
                    if t.planner_turns > 0 { pct(t.sign_agreement()) } else { "–".into() },
                    t.mean_abs_omega_error()
                )
            };
            let _ =
                writeln!(s, "| {} | {} | {} | {} |", x.line, x.state, c(&x.kept), c(&x.dropped));
        }
        let _ = writeln!(s);
    }

    // Losses.
    let _ = writeln!(s, "## Validation losses (Fig. 4a)\n");
    let _ = writeln!(
        s,
        "π_θn's validation MSE beside that of always answering the mean label (a net at {}× that \
         or worse has collapsed and is retrained from another draw on the same validation split, up to {} trainings; \
         `attempts` counts them).\n",
        crate::COLLAPSE_FACTOR,
        crate::TRAIN_ATTEMPTS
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

    // The held-out set.
    let _ = writeln!(s, "## The held-out set\n");
    let _ = writeln!(
        s,
        "π_θn after every training on operator episodes that no training and no early stopping \
         sees: the training scenes with other seeds (`seen`), their reversed routes (`reversed`) \
         and the {} (`unseen`), recorded once per seed before pre-training. The skill ratio is \
         the net's MSE over that of always answering the training data's mean label on the same \
         frames (1 = no skill, 0 = perfect), averaged over the three parts; ω alone has its \
         own; the last column is, on frames where the label turns (|ω| ≥ {}), how often the net \
         turns the same way (the mean of the left-turn and right-turn rates: always turning one \
         way scores 50 %). Means over seeds; per seed and part in `heldout.csv`.\n",
        crate::HELDOUT_SCENE,
        ms3l_learn::heldout::TURN_OMEGA
    );
    if r.heldout.iter().any(|h| h.score.turn_counting < ms3l_learn::heldout::TURN_COUNTING) {
        let _ = writeln!(s, "{OLD_TURN_COUNTING}\n");
    }
    let _ = writeln!(s, "| line | iteration | skill | ω skill | turn sign agreement |");
    let _ = writeln!(s, "|---|---|---|---|---|");
    for x in &r.losses {
        let _ = writeln!(
            s,
            "| {} | {} | {:.3} | {:.3} | {} |",
            x.line,
            x.iteration,
            x.heldout_skill,
            x.heldout_omega_skill,
            pct(x.heldout_turn_agreement)
        );
    }
    let _ = writeln!(s);

    // Per iteration.
    let _ = writeln!(
        s,
        "## Distance and time to the first collision per iteration (Fig. 4b, hallway)\n"
    );
    let _ = writeln!(
        s,
        "The hallway has two people walking its loop, one each way: trials differ by the seed's \
         random draws (where the people are, sensor noise, depth holes), and a trial often ends \
         where the net meets the person coming the other way (\"a person\" counts the trials \
         whose first collision was with one); the busy hallway of the comparison below has more \
         people and furniture. *Along the route* is how far the robot got along the loop it was \
         meant to drive (its position projected onto the route) before that collision: turning on \
         the spot or circling near the start runs up the odometer's distance without a collision, \
         and gains nothing there.\n"
    );
    let _ = writeln!(
        s,
        "| line | iteration | distance (m) | along the route (m) | time (s) | travelled (m) | collisions | trials with one |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|");
    for e in &r.per_iteration {
        let _ = writeln!(s, "| {} | {} | {} |", e.who, e.iteration, eval_cells(e));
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
        "| task | driver | distance (m) | along the route (m) | time (s) | travelled (m) | collisions | trials with one |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|");
    for e in &r.comparison {
        let _ = writeln!(s, "| {} | {} | {} |", e.task, e.who, eval_cells(e));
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

    // The protocol's primary endpoint, then the claims.
    if let Some(primary) = super::claims::primary_endpoint(r) {
        let _ = writeln!(s, "\n{primary}");
    }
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

/// The metric cells of an evaluation row: distance, time, travelled, collisions, trials with one
/// (and how many of those first hit a person).
fn eval_cells(e: &EvalRow) -> String {
    let person = match e.first_collision_with_person {
        0 => String::new(),
        n => format!(" ({n} a person)"),
    };
    format!(
        "{} | {} | {} | {} | {:.1} | {} / {}{person}",
        m(&e.distance_m),
        e.progress_m.as_ref().map_or("–".into(), m),
        m(&e.time_s),
        m(&e.travelled_m),
        e.collisions.mean,
        e.trials_with_collision,
        e.trials
    )
}
