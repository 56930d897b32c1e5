//! `ms3l train`: both networks from datasets, written as a checkpoint folder
//! (`nav.safetensors`, `record.safetensors`, their JSON sidecars and `report.json`).

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use ms3l_learn::checkpoint::{CheckpointMeta, FORMAT_VERSION};
use ms3l_learn::dataset::SampleSet;
use ms3l_learn::device::{DeviceChoice, pick};
use ms3l_learn::policy::Policy;
use ms3l_learn::train::{self, Hooks, TrainConfig, TrainReport};
use ms3l_schemas::{TrainerPhase, TrainerStatus};

#[derive(Debug, Clone)]
pub struct TrainArgs {
    /// Navigation data: D_n⁰ ∪ … ∪ D_nⁱ.
    pub data: Vec<PathBuf>,
    /// Recording data (the paper's D_r ∪ D_n); empty = the navigation data.
    pub record_data: Vec<PathBuf>,
    pub config: TrainConfig,
    pub out: PathBuf,
    /// Warm start from this checkpoint folder.
    pub init: Option<PathBuf>,
    pub device: DeviceChoice,
    pub iteration: u32,
}

pub fn run(args: &TrainArgs) -> Result<TrainReport> {
    let cfg = &args.config;
    let device = pick(args.device).map_err(anyhow::Error::msg).context("choosing the device")?;
    tracing::info!(?device, preset = %cfg.preset, arch = ?cfg.arch, input = cfg.input, "training");
    let side = cfg.input as usize;
    let nav_set = SampleSet::load(&args.data, side).context("loading the navigation data")?;
    let record_set = if args.record_data.is_empty() {
        None
    } else {
        Some(SampleSet::load(&args.record_data, side).context("loading the recording data")?)
    };
    tracing::info!(
        nav = nav_set.len(),
        record = record_set.as_ref().map_or(nav_set.len(), |s| s.len()),
        lost = nav_set.lost_frames,
        "samples loaded"
    );
    tch::manual_seed(cfg.seed as i64);
    let mut policy = Policy::new(cfg.arch, cfg.input, device);
    if let Some(init) = &args.init {
        let meta = policy
            .load_weights(init)
            .with_context(|| format!("warm start from {}", init.display()))?;
        tracing::info!(from = %init.display(), iteration = meta.iteration, "warm start");
    }
    let mut bar = TrainBar::new();
    let mut on_status = |status: &TrainerStatus| bar.update(status);
    let mut hooks = Hooks { iteration: args.iteration, status: Some(&mut on_status), stop: None };
    let report = train::train(
        &mut policy,
        &nav_set,
        record_set.as_ref().unwrap_or(&nav_set),
        cfg,
        &mut hooks,
    )
    .context("training")?;
    bar.finish();
    // The weights about to be saved must come from a finite epoch (a diverged net could otherwise
    // be hot-reloaded onto the robot). A loss not measured (no validation split) is NaN by design.
    let checks = [
        ("navigation", report.nav_kept(), report.nav_val_samples > 0),
        ("recording", report.record_kept(), report.record_val_samples > 0),
    ];
    for (name, epoch, validated) in checks {
        let e = epoch.with_context(|| format!("{name} network: no epoch trained"))?;
        if !e.train_loss.is_finite() || (validated && !e.val_loss.is_finite()) {
            bail!(
                "{name} network diverged at epoch {}: train loss {}, validation loss {}; nothing saved",
                e.epoch,
                e.train_loss,
                e.val_loss
            );
        }
    }
    let mut datasets: Vec<String> = args.data.iter().map(|d| d.display().to_string()).collect();
    datasets.extend(args.record_data.iter().map(|d| format!("record:{}", d.display())));
    let kept_val = |e: Option<&train::EpochStats>| e.map_or(f64::NAN, |e| e.val_loss);
    let mut losses = BTreeMap::from([
        ("nav_mse".to_string(), kept_val(report.nav_kept())),
        ("record_bce".to_string(), kept_val(report.record_kept())),
    ]);
    if let Some(acc) = report.record_kept().and_then(|e| e.val_accuracy) {
        losses.insert("record_accuracy".into(), acc);
    }
    // JSON has no NaN: a loss that was not measured (no validation split) is left out.
    losses.retain(|_, v| v.is_finite());
    let meta = CheckpointMeta {
        format: FORMAT_VERSION,
        network: String::new(),
        architecture: cfg.arch,
        preset: cfg.preset.clone(),
        input_size: cfg.input,
        iteration: args.iteration,
        datasets,
        validation_losses: losses,
    };
    policy.save(&args.out, &meta).with_context(|| format!("saving into {}", args.out.display()))?;
    let report_path = args.out.join("report.json");
    let text = serde_json::to_string_pretty(&serde_json::json!({
        "config": cfg,
        "report": report,
    }))?;
    std::fs::write(&report_path, text)
        .with_context(|| format!("writing {}", report_path.display()))?;
    Ok(report)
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
