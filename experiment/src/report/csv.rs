//! The CSV tables of the report: one row per number the report shows.

use std::path::Path;

use super::{EvalRow, PAPER_TABLE1, Results, write_file};
use crate::ExperimentError;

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

pub(super) fn write_csvs(out: &Path, r: &Results) -> Result<(), ExperimentError> {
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
        "progress_m",
        "progress_ci95",
        "time_s",
        "time_ci95",
        "travelled_m",
        "collisions",
        "trials_with_collision",
        "first_collision_with_person",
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
            e.progress_m.as_ref().map_or(String::new(), |p| format!("{:.3}", p.mean)),
            e.progress_m.as_ref().map_or(String::new(), |p| format!("{:.3}", p.ci95)),
            format!("{:.3}", e.time_s.mean),
            format!("{:.3}", e.time_s.ci95),
            format!("{:.3}", e.travelled_m.mean),
            format!("{:.3}", e.collisions.mean),
            e.trials_with_collision.to_string(),
            e.first_collision_with_person.to_string(),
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
            "baseline_mse",
            "attempts",
            "record_val_bce",
            "record_accuracy",
            "record_chance",
            "epsilon_rate",
            "tau",
            "nav_samples",
            "record_samples",
            "seconds",
            "heldout_skill",
            "heldout_omega_skill",
            "heldout_turn_agreement",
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
            format!("{:.4}", x.heldout_skill),
            format!("{:.4}", x.heldout_omega_skill),
            format!("{:.4}", x.heldout_turn_agreement),
        ]);
    }
    write_file(&out.join("losses.csv"), l.as_bytes())?;
    let mut h = csv_row(
        &[
            "seed",
            "line",
            "iteration",
            "part",
            "samples",
            "mse",
            "baseline_mse",
            "skill",
            "omega_mse",
            "omega_baseline_mse",
            "omega_skill",
            "turn_frames",
            "turn_sign_agreement",
        ]
        .map(String::from),
    );
    for x in &r.heldout {
        let sc = &x.score;
        h += &csv_row(&[
            x.seed.to_string(),
            x.line.clone(),
            x.iteration.to_string(),
            x.part.clone(),
            sc.samples.to_string(),
            format!("{:.6}", sc.mse),
            format!("{:.6}", sc.baseline_mse),
            format!("{:.4}", sc.skill),
            format!("{:.6}", sc.omega_mse),
            format!("{:.6}", sc.omega_baseline_mse),
            format!("{:.4}", sc.omega_skill),
            sc.turn_frames.to_string(),
            format!("{:.4}", sc.turn_sign_agreement),
        ]);
    }
    write_file(&out.join("heldout.csv"), h.as_bytes())?;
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
    write_file(&out.join("recording.csv"), rec.as_bytes())?;
    let mut t = csv_row(
        &[
            "line",
            "state",
            "kept_frames",
            "kept_planner_turns",
            "kept_sign_agreement",
            "kept_mean_abs_omega_error",
            "dropped_frames",
            "dropped_planner_turns",
            "dropped_sign_agreement",
            "dropped_mean_abs_omega_error",
        ]
        .map(String::from),
    );
    for x in &r.teacher {
        let cells = |c: &crate::episode::TeacherCounts| {
            [
                c.frames.to_string(),
                c.planner_turns.to_string(),
                format!("{:.4}", c.sign_agreement()),
                format!("{:.4}", c.mean_abs_omega_error()),
            ]
        };
        let mut row = vec![x.line.clone(), x.state.clone()];
        row.extend(cells(&x.kept));
        row.extend(cells(&x.dropped));
        t += &csv_row(&row);
    }
    write_file(&out.join("teacher.csv"), t.as_bytes())
}
