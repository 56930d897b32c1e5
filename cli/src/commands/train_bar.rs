//! `ms3l train`: both networks from datasets, written as a checkpoint folder
//! (`nav.safetensors`, `record.safetensors`, their JSON sidecars and `report.json`).

use anyhow::{Context, Result};
use ms3l_learn::retrain::{self, TrainJob};
use ms3l_learn::train::{Hooks, TrainReport};
use ms3l_schemas::{TrainerPhase, TrainerStatus};

/// Runs the job with a progress bar per network.
pub fn run(job: &TrainJob) -> Result<TrainReport> {
    let mut bar = TrainBar::new();
    let mut on_status = |status: &TrainerStatus| bar.update(status);
    let mut hooks = Hooks { iteration: job.iteration, status: Some(&mut on_status), stop: None };
    let report = retrain::run(job, &mut hooks, |data| {
        tracing::info!(
            nav = data.nav,
            record = data.record,
            lost = data.lost,
            mean_label_val_mse = data.baseline_mse,
            "samples loaded"
        )
    })
    .with_context(|| format!("training into {}", job.out.display()));
    bar.finish();
    report
}

/// A progress bar per network, drawn from the trainer's status reports (hidden off a terminal).
struct TrainBar {
    bar: Option<(TrainerPhase, indicatif::ProgressBar)>,
}

impl TrainBar {
    const STEPS: u64 = 1000;

    fn new() -> Self {
        Self { bar: None }
    }

    fn update(&mut self, s: &TrainerStatus) {
        let Ok(phase) = s.phase() else { return };
        if self.bar.as_ref().is_none_or(|(p, _)| *p != phase) {
            self.finish();
            let bar = indicatif::ProgressBar::new(Self::STEPS);
            if let Ok(style) = indicatif::ProgressStyle::with_template(
                "{prefix:>10} [{bar:30}] {percent:>3}% {msg} ({eta})",
            ) {
                bar.set_style(style.progress_chars("=> "));
            }
            bar.set_prefix(match phase {
                TrainerPhase::TrainingRecord => "record",
                _ => "nav",
            });
            self.bar = Some((phase, bar));
        }
        if let Some((_, bar)) = &self.bar {
            bar.set_position((s.progress.clamp(0.0, 1.0) * Self::STEPS as f32) as u64);
            let loss =
                if phase == TrainerPhase::TrainingRecord { s.record_loss } else { s.train_loss };
            bar.set_message(format!("epoch {}/{} loss {loss:.4}", s.epoch, s.epochs));
        }
    }

    fn finish(&mut self) {
        if let Some((_, bar)) = self.bar.take() {
            bar.finish_and_clear();
        }
    }
}
