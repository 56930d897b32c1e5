//! The logic of `ms3l-trainer` that is not wiring: which data an iteration trains on, where the
//! new model goes and how it is announced.

pub mod remote;

use std::path::Path;

use ms3l_learn::device::DeviceChoice;
use ms3l_learn::heldout::{ALL_PARTS, HeldoutScore, HeldoutSet};
use ms3l_learn::policy::{NAV_FILE, Policy, RECORD_FILE};
use ms3l_learn::retrain::TrainJob;
use ms3l_learn::train::TrainConfig;
use ms3l_policy::protocol::{RunLayout, has_episodes};
use ms3l_schemas::{FixedPath, ModelAnnounce, SchemaError};

/// The job after iteration `iteration`'s data closed: π_θn on D_n⁰ … D_nⁱ, π_θr on D_r ∪ those,
/// into the next model version. Iterations in which π_θr kept nothing have no folder and are
/// skipped; D_r may be absent (then π_θr trains on the navigation data alone, as `ms3l train`
/// does). With `retrain_epochs` (the profile's `[experiment]`, so the live loop trains as the
/// experiment does), a training after a self-supervised iteration starts from `active` (the
/// model inference runs: the last one announced) and runs that many epochs of π_θn; otherwise,
/// or without an active model, it starts from fresh weights.
pub fn job_for(
    layout: &RunLayout,
    iteration: u32,
    config: &TrainConfig,
    retrain_epochs: Option<u32>,
    active: Option<&Path>,
    device: DeviceChoice,
) -> (u64, TrainJob) {
    let version = layout.latest_model().map_or(1, |(v, _)| v + 1);
    let mut config = config.clone();
    let init = match (retrain_epochs, active) {
        (Some(epochs), Some(dir)) if iteration > 0 => {
            config.epochs = epochs;
            Some(dir.to_path_buf())
        }
        _ => None,
    };
    let data: Vec<_> =
        layout.nav_training_data(iteration).into_iter().filter(|d| has_episodes(d)).collect();
    let record_data = if has_episodes(&layout.record_dataset()) {
        layout.record_training_data(iteration).into_iter().filter(|d| has_episodes(d)).collect()
    } else {
        Vec::new()
    };
    let job = TrainJob {
        data,
        record_data,
        config,
        out: layout.model(version),
        init,
        device,
        iteration,
        // Its checkpoints are hot-reloaded onto the robot: a network that learned nothing is refused.
        require_learning: true,
    };
    (version, job)
}

/// The file in a model folder with its scores on the run's held-out set.
pub const HELDOUT_FILE: &str = "heldout.json";

/// Scores the model in `dir` on `set` against the training data's `mean_label` and writes the
/// scores into `dir`'s [`HELDOUT_FILE`]; returns the score over all parts (`None`: the run has
/// no held-out set).
pub fn score_heldout(
    dir: &Path,
    set: &HeldoutSet,
    mean_label: [f64; 2],
    device: tch::Device,
) -> anyhow::Result<Option<HeldoutScore>> {
    use anyhow::Context;
    let (policy, _) = Policy::load(dir, device)
        .with_context(|| format!("loading {} to score it", dir.display()))?;
    let scores = set.score(&policy, mean_label)?;
    let path = dir.join(HELDOUT_FILE);
    let text = serde_json::to_string_pretty(&scores)?;
    std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
    Ok(scores.into_iter().find(|p| p.part == ALL_PARTS).map(|p| p.score))
}

/// The `policy/model` message for a complete checkpoint folder.
pub fn announcement(
    version: u64,
    iteration: u32,
    dir: &Path,
) -> Result<ModelAnnounce, SchemaError> {
    let path = |file: &str| FixedPath::new(&dir.join(file).display().to_string());
    Ok(ModelAnnounce {
        version,
        iteration,
        _pad: 0,
        nav_path: path(NAV_FILE)?,
        record_path: path(RECORD_FILE)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use ms3l_formats::dataset::{DatasetWriter, EpisodeMeta};

    #[test]
    fn an_iteration_trains_on_everything_collected_so_far_into_the_next_version() {
        let root = std::env::temp_dir().join(format!("ms3l-trainer-lib-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let layout = RunLayout::new(&root);
        // D_n⁰ and D_r have episodes; D_n¹ kept nothing (no folder); D_n² has one.
        for dir in [layout.nav_dataset(0), layout.record_dataset(), layout.nav_dataset(2)] {
            let mut ds = DatasetWriter::open(&dir).unwrap();
            let ep = ds.begin(EpisodeMeta::default()).unwrap();
            ds.finish(ep).unwrap();
        }
        std::fs::create_dir_all(layout.model(1)).unwrap();
        let config = ms3l_policy::profile::Profile::builtin("quick").unwrap().train;
        let active = layout.model(1);
        let (version, job) = job_for(&layout, 2, &config, None, Some(&active), DeviceChoice::Cpu);
        assert_eq!(version, 2);
        assert_eq!(job.out, layout.model(2));
        assert_eq!((job.init.as_ref(), job.config.epochs), (None, config.epochs));
        // As the experiment trains: warm from the active model, the retraining's epochs; never
        // for the pre-training, nor without an active model.
        let (_, warm) = job_for(&layout, 2, &config, Some(2), Some(&active), DeviceChoice::Cpu);
        assert_eq!((warm.init, warm.config.epochs), (Some(active.clone()), 2));
        let (_, pre) = job_for(&layout, 0, &config, Some(2), Some(&active), DeviceChoice::Cpu);
        assert_eq!((pre.init, pre.config.epochs), (None, config.epochs));
        let (_, cold) = job_for(&layout, 2, &config, Some(2), None, DeviceChoice::Cpu);
        assert_eq!((cold.init, cold.config.epochs), (None, config.epochs));
        assert_eq!(job.data, [layout.nav_dataset(0), layout.nav_dataset(2)]);
        assert_eq!(
            job.record_data,
            [layout.record_dataset(), layout.nav_dataset(0), layout.nav_dataset(2)]
        );
        let a = announcement(2, 2, &job.out).unwrap();
        let nav = a.nav_path.as_str().unwrap();
        assert!(nav.ends_with("models/model-0002/nav.safetensors"), "{nav}");
        std::fs::remove_dir_all(root).unwrap();
    }
}
