//! The logic of `ms3l-trainer` that is not wiring: which data an iteration trains on, where the
//! new model goes and how it is announced.

use std::path::Path;

use ms3l_learn::device::DeviceChoice;
use ms3l_learn::policy::{NAV_FILE, RECORD_FILE};
use ms3l_learn::retrain::TrainJob;
use ms3l_learn::train::TrainConfig;
use ms3l_policy::protocol::{RunLayout, has_episodes};
use ms3l_schemas::{FixedPath, ModelAnnounce, SchemaError};

/// The job after iteration `iteration`'s data closed: π_θn on D_n⁰ … D_nⁱ, π_θr on D_r ∪ those,
/// into the next model version. Iterations in which π_θr kept nothing have no folder and are
/// skipped; D_r may be absent (then π_θr trains on the navigation data alone, as `ms3l train`
/// does).
pub fn job_for(
    layout: &RunLayout,
    iteration: u32,
    config: &TrainConfig,
    device: DeviceChoice,
) -> (u64, TrainJob) {
    let version = layout.latest_model().map_or(1, |(v, _)| v + 1);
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
        config: config.clone(),
        out: layout.model(version),
        init: None,
        device,
        iteration,
        // Its checkpoints are hot-reloaded onto the robot: a network that learned nothing is refused.
        require_learning: true,
    };
    (version, job)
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
        let (version, job) = job_for(&layout, 2, &config, DeviceChoice::Cpu);
        assert_eq!(version, 2);
        assert_eq!(job.out, layout.model(2));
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
