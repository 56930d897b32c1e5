//! One training job end to end, as `ms3l train` and the trainer process both run it: load the
//! datasets, train π_θn then π_θr (optionally warm-started), refuse diverged weights, and write a
//! complete checkpoint folder (`nav.safetensors`, `record.safetensors`, sidecars, `report.json`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::checkpoint::{CheckpointError, CheckpointMeta, FORMAT_VERSION};
use crate::device::{DeviceChoice, pick};
use crate::policy::Policy;
use crate::train::{self, EpochStats, Hooks, TrainConfig, TrainError, TrainReport};
use ms3l_formats::dataset::{DatasetError, SampleSet};

/// Trainings of one job (`TrainConfig::attempt` 0, 1, …) before the last is kept, or refused,
/// whatever it learned.
pub const TRAIN_ATTEMPTS: u32 = 3;
/// A navigation net whose validation MSE is this many times that of always answering the mean
/// label has collapsed (saturated output) and is retrained from another draw.
pub const COLLAPSE_FACTOR: f64 = 2.0;

/// π_θn's kept validation MSE `val` is [`COLLAPSE_FACTOR`] times the constant predictor's or worse.
fn collapsed(val: f64, baseline: Option<f64>) -> bool {
    baseline.is_some_and(|b| val >= COLLAPSE_FACTOR * b)
}

/// What to train on and where to write.
#[derive(Debug, Clone)]
pub struct TrainJob {
    /// Navigation data: D_n⁰ ∪ … ∪ D_nⁱ.
    pub data: Vec<PathBuf>,
    /// Recording data (the paper's D_r ∪ D_n); empty = the navigation data.
    pub record_data: Vec<PathBuf>,
    /// Hyper-parameters (from a profile).
    pub config: TrainConfig,
    /// The checkpoint folder written.
    pub out: PathBuf,
    /// Warm start from this checkpoint folder.
    pub init: Option<PathBuf>,
    /// CPU or CUDA.
    pub device: DeviceChoice,
    /// MS3L iteration, recorded in the checkpoint.
    pub iteration: u32,
    /// Refuse (save nothing) when π_θn ends no better than always answering the mean label. The
    /// trainer sets it: its checkpoints are hot-reloaded onto the robot. `ms3l train` only warns.
    pub require_learning: bool,
}

/// A job that produced no checkpoint.
#[derive(Debug, thiserror::Error)]
pub enum RetrainError {
    /// No usable device.
    #[error("choosing the device: {0}")]
    Device(String),
    /// A dataset could not be read.
    #[error("loading the {what} data")]
    Data {
        /// `navigation` or `recording`.
        what: &'static str,
        /// Why.
        source: DatasetError,
    },
    /// The warm-start checkpoint could not be loaded.
    #[error("warm start from {path}")]
    Init {
        /// The folder.
        path: PathBuf,
        /// Why.
        source: CheckpointError,
    },
    /// Training failed or was stopped.
    #[error("training")]
    Train(#[from] TrainError),
    /// A network's kept epoch is not finite: nothing was saved.
    #[error(
        "{network} network diverged at epoch {epoch}: train loss {train_loss}, validation loss {val_loss}; nothing saved"
    )]
    Diverged {
        /// `navigation` or `recording`.
        network: &'static str,
        /// The kept epoch.
        epoch: u32,
        /// Its training loss.
        train_loss: f64,
        /// Its validation loss.
        val_loss: f64,
    },
    /// A network trained no epoch at all.
    #[error("{0} network: no epoch trained")]
    NoEpoch(&'static str),
    /// π_θn's validation error is no better than always answering the mean label: it learned
    /// nothing (a collapsed, saturated network); nothing saved, the active model stays.
    #[error(
        "navigation network learned nothing: validation MSE {val_loss:.4} is not below {baseline:.4}, the MSE of always answering the mean label"
    )]
    NotLearned {
        /// The kept epoch's validation MSE.
        val_loss: f64,
        /// The constant predictor's validation MSE.
        baseline: f64,
    },
    /// The checkpoint could not be written.
    #[error("saving into {path}")]
    Save {
        /// The folder.
        path: PathBuf,
        /// Why.
        source: CheckpointError,
    },
    /// `report.json` could not be written.
    #[error("writing {path}")]
    Report {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
}

/// Samples in the job's datasets, read before training starts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JobData {
    /// Navigation samples.
    pub nav: usize,
    /// Recording samples.
    pub record: usize,
    /// Frames of cut files that could not be read.
    pub lost: u64,
    /// The navigation samples' mean label (after any idle frames were dropped): the answer of a
    /// net that learned nothing from them.
    pub mean_label: [f64; 2],
    /// [`constant_baseline`] of the navigation samples.
    pub baseline_mse: Option<f64>,
}

/// Runs `job`; `on_data` is told the sample counts once the datasets are read.
pub fn run(
    job: &TrainJob,
    hooks: &mut Hooks<'_>,
    on_data: impl FnOnce(JobData),
) -> Result<TrainReport, RetrainError> {
    let cfg = &job.config;
    let device = pick(job.device).map_err(RetrainError::Device)?;
    tracing::info!(?device, preset = %cfg.preset, arch = ?cfg.arch, input = cfg.input, "training");
    let side = cfg.input as usize;
    let load = |dirs: &[PathBuf], what: &'static str| {
        let mut set =
            SampleSet::load(dirs, side).map_err(|source| RetrainError::Data { what, source })?;
        let mut idle = 0;
        if cfg.drop_idle {
            idle = set.drop_idle();
            tracing::info!(what, idle, kept = set.len(), "operator's idle frames dropped");
            if set.is_empty() {
                return Err(RetrainError::Data {
                    what,
                    source: DatasetError::Empty(format!(
                        "{} (every frame idle)",
                        dirs.iter().map(|d| d.display().to_string()).collect::<Vec<_>>().join(", ")
                    )),
                });
            }
        }
        Ok((set, idle))
    };
    let (nav_set, nav_idle) = load(&job.data, "navigation")?;
    let record_set = if job.record_data.is_empty() {
        None
    } else {
        Some(load(&job.record_data, "recording")?.0)
    };
    let baseline = constant_baseline(&nav_set, cfg);
    on_data(JobData {
        nav: nav_set.len(),
        record: record_set.as_ref().map_or(nav_set.len(), |s| s.len()),
        lost: nav_set.lost_frames,
        mean_label: crate::heldout::mean_label(&nav_set),
        baseline_mse: baseline,
    });
    // A net whose tanh output saturates early never recovers: the loss goes flat at many times
    // that of the mean label. Which draws do that depends on the data, so such a net is retrained
    // from other initial weights and shuffles (the same validation split), as a practitioner would; a net merely no better than the mean label is
    // a result, not a failed optimisation, and is not retried.
    let mut attempts = 0;
    let (policy, mut report) = loop {
        attempts += 1;
        let cfg =
            TrainConfig { attempt: attempts - 1, warm_start: job.init.is_some(), ..cfg.clone() };
        tch::manual_seed(cfg.draw_seed() as i64);
        let mut policy = Policy::new(cfg.arch, cfg.input, device);
        if let Some(init) = &job.init {
            let meta = policy
                .load_weights(init)
                .map_err(|source| RetrainError::Init { path: init.clone(), source })?;
            tracing::info!(from = %init.display(), iteration = meta.iteration, "warm start");
        }
        let report = train::train(
            &mut policy,
            &nav_set,
            record_set.as_ref().unwrap_or(&nav_set),
            &cfg,
            hooks,
        )?;
        let val = report.nav_kept().map_or(f64::NAN, |e| e.val_loss);
        if !collapsed(val, baseline) || attempts == TRAIN_ATTEMPTS {
            break (policy, TrainReport { attempts, ..report });
        }
        tracing::warn!(
            attempt = attempts,
            val_mse = val,
            baseline = baseline.unwrap_or(f64::NAN),
            "the navigation net collapsed; retraining from another draw"
        );
    };
    report.nav_idle_dropped = nav_idle;
    check_finite("navigation", report.nav_kept(), report.nav_val_samples > 0)?;
    check_finite("recording", report.record_kept(), report.record_val_samples > 0)?;
    if let (Some(baseline), Some(kept)) = (baseline, report.nav_kept())
        && let Err(e) = check_learned(kept.val_loss, baseline)
    {
        if job.require_learning {
            return Err(e);
        }
        tracing::warn!("{e} (saved anyway: this job does not require learning)");
    }
    let meta = checkpoint_meta(job, &report);
    policy
        .save(&job.out, &meta)
        .map_err(|source| RetrainError::Save { path: job.out.clone(), source })?;
    write_report(&job.out, cfg, &report)?;
    Ok(report)
}

/// The weights about to be saved must come from a finite epoch (a diverged net could otherwise be
/// hot-reloaded onto the robot). A loss not measured (no validation split) is NaN by design.
fn check_finite(
    network: &'static str,
    kept: Option<&EpochStats>,
    validated: bool,
) -> Result<(), RetrainError> {
    let e = kept.ok_or(RetrainError::NoEpoch(network))?;
    if !e.train_loss.is_finite() || (validated && !e.val_loss.is_finite()) {
        return Err(RetrainError::Diverged {
            network,
            epoch: e.epoch,
            train_loss: e.train_loss,
            val_loss: e.val_loss,
        });
    }
    Ok(())
}

/// The validation MSE (as training measures it: the mean over samples of half the squared error
/// of (v, ω)) of always answering the training split's mean label: what a network that learned
/// nothing scores. `None` when nothing is held out.
pub fn constant_baseline(set: &SampleSet, cfg: &TrainConfig) -> Option<f64> {
    let (train, val) = train::split(set, cfg.val_fraction, cfg.seed);
    if train.is_empty() || val.is_empty() {
        return None;
    }
    let label = |i: i64| set.labels[i as usize].map(f64::from);
    let mut mean = [0.0; 2];
    for &i in &train {
        let l = label(i);
        mean[0] += l[0] / train.len() as f64;
        mean[1] += l[1] / train.len() as f64;
    }
    let sq = |i: i64| {
        let l = label(i);
        ((l[0] - mean[0]).powi(2) + (l[1] - mean[1]).powi(2)) / 2.0
    };
    Some(val.iter().map(|&i| sq(i)).sum::<f64>() / val.len() as f64)
}

/// Refuses a navigation network no better than the constant predictor.
fn check_learned(val_loss: f64, baseline: f64) -> Result<(), RetrainError> {
    if val_loss >= baseline {
        return Err(RetrainError::NotLearned { val_loss, baseline });
    }
    Ok(())
}

/// The sidecar: architecture, preset, iteration, the data used and the kept validation losses.
fn checkpoint_meta(job: &TrainJob, report: &TrainReport) -> CheckpointMeta {
    let cfg = &job.config;
    let mut datasets: Vec<String> = job.data.iter().map(|d| d.display().to_string()).collect();
    datasets.extend(job.record_data.iter().map(|d| format!("record:{}", d.display())));
    let kept_val = |e: Option<&EpochStats>| e.map_or(f64::NAN, |e| e.val_loss);
    let mut losses = BTreeMap::from([
        ("nav_mse".to_string(), kept_val(report.nav_kept())),
        ("record_bce".to_string(), kept_val(report.record_kept())),
    ]);
    if let Some(acc) = report.record_kept().and_then(|e| e.val_accuracy) {
        losses.insert("record_accuracy".into(), acc);
    }
    // JSON has no NaN: a loss that was not measured (no validation split) is left out.
    losses.retain(|_, v| v.is_finite());
    CheckpointMeta {
        format: FORMAT_VERSION,
        network: String::new(),
        architecture: cfg.arch,
        preset: cfg.preset.clone(),
        input_size: cfg.input,
        iteration: job.iteration,
        datasets,
        validation_losses: losses,
        record_ranks: vec![],
    }
}

fn write_report(out: &Path, cfg: &TrainConfig, report: &TrainReport) -> Result<(), RetrainError> {
    let path = out.join("report.json");
    let text =
        serde_json::to_string_pretty(&serde_json::json!({ "config": cfg, "report": report }))
            .map_err(|e| RetrainError::Report { path: path.clone(), source: e.into() })?;
    std::fs::write(&path, text).map_err(|source| RetrainError::Report { path, source })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_network_no_better_than_the_mean_label_is_refused() {
        assert!(check_learned(0.0019, 0.05).is_ok());
        let err = check_learned(0.48125, 0.05).unwrap_err();
        assert!(err.to_string().contains("learned nothing"), "{err}");
        assert!(check_learned(0.05, 0.05).is_err(), "equal to the baseline is not learning");
    }

    #[test]
    fn the_constant_baseline_is_the_spread_of_the_held_out_labels() {
        // Two episodes: one all (0.5, 0), one all (0.5, 1); whichever is held out, the mean of the
        // other is off by 1 in ω for every held-out sample: MSE (0 + 1) / 2.
        let mut set = SampleSet { side: 8, ..Default::default() };
        for (ep, w) in [(0u32, 0.0f32), (1, 1.0)] {
            for _ in 0..10 {
                set.labels.push([0.5, w]);
                set.episode.push(ep);
            }
        }
        let cfg = TrainConfig {
            val_fraction: 0.5,
            ..ms3l_policy::profile::Profile::builtin("quick").unwrap().train
        };
        let b = constant_baseline(&set, &cfg).unwrap();
        assert!((b - 0.5).abs() < 1e-9, "{b}");
    }
}
