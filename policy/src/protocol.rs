//! The MS3L protocol as data: the phases of a run (pre-training collection, training, k
//! self-supervised iterations each followed by training, an evaluation), their order, and the run
//! folder's layout. The live executor (over `run/control`) and the in-process experiment runner
//! both walk this one schedule; neither keeps a copy of it.
//!
//! Run folder:
//! ```text
//! <run>/datasets/dn-0000/    D_n⁰: the operator's demonstration, route forward
//! <run>/datasets/dr/         D_r: the operator, route reversed (recording-policy data)
//! <run>/datasets/dn-0001/    D_n¹: the samples π_θr kept in iteration 1, labelled by π_s, …
//! <run>/models/model-0001/   the networks after iteration 0 (version 1), then model-0002, …
//! ```
//! Training after iteration i: π_θn on D_n⁰ ∪ … ∪ D_nⁱ, then π_θr on D_r ∪ D_n⁰ ∪ … ∪ D_nⁱ with ε
//! from the new π_θn (Algorithm 1).

use std::path::{Path, PathBuf};

use ms3l_schemas::ControlMode;

/// The parts of a live run's held-out set (name, route reversed): the demonstration's scene
/// driven by the operator forward and reversed, with seeds no other episode of a schedule of
/// fewer than 990 iterations uses.
pub const HELDOUT_PARTS: [(&str, bool); 2] = [("seen", false), ("reversed", true)];

/// Paths of one run folder.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunLayout {
    /// The run folder.
    pub root: PathBuf,
}

impl RunLayout {
    /// The layout under `root`.
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    /// D_nⁱ.
    pub fn nav_dataset(&self, iteration: u32) -> PathBuf {
        self.root.join("datasets").join(format!("dn-{iteration:04}"))
    }

    /// D_r.
    pub fn record_dataset(&self) -> PathBuf {
        self.root.join("datasets").join("dr")
    }

    /// Part `part` of the held-out set: operator episodes no training reads, on which every
    /// new model is scored.
    pub fn heldout_dataset(&self, part: &str) -> PathBuf {
        self.root.join("datasets").join(format!("heldout-{part}"))
    }

    /// Every part of the held-out set: (name, dataset folder), in [`HELDOUT_PARTS`] order.
    pub fn heldout_parts(&self) -> Vec<(String, PathBuf)> {
        HELDOUT_PARTS.iter().map(|(p, _)| (p.to_string(), self.heldout_dataset(p))).collect()
    }

    /// Evaluation episodes (recorded for inspection, never trained on).
    pub fn eval_dataset(&self, iteration: u32) -> PathBuf {
        self.root.join("datasets").join(format!("eval-{iteration:04}"))
    }

    /// The checkpoint folder of model `version` (1, 2, …).
    pub fn model(&self, version: u64) -> PathBuf {
        self.root.join("models").join(format!("model-{version:04}"))
    }

    /// The datasets π_θn trains on after iteration `i`: D_n⁰ … D_nⁱ.
    pub fn nav_training_data(&self, iteration: u32) -> Vec<PathBuf> {
        (0..=iteration).map(|i| self.nav_dataset(i)).collect()
    }

    /// The datasets π_θr trains on after iteration `i`: D_r ∪ D_n⁰ … D_nⁱ.
    pub fn record_training_data(&self, iteration: u32) -> Vec<PathBuf> {
        let mut dirs = vec![self.record_dataset()];
        dirs.extend(self.nav_training_data(iteration));
        dirs
    }

    /// The newest model folder present (by version), if any.
    pub fn latest_model(&self) -> Option<(u64, PathBuf)> {
        let dir = self.root.join("models");
        std::fs::read_dir(&dir)
            .ok()?
            .filter_map(|e| e.ok())
            .filter_map(|e| {
                let name = e.file_name().into_string().ok()?;
                let version = name.strip_prefix("model-")?.parse::<u64>().ok()?;
                Some((version, e.path()))
            })
            .max_by_key(|(v, _)| *v)
    }
}

/// One phase of a run.
#[derive(Debug, Clone, PartialEq)]
pub enum Phase {
    /// An episode: the simulator resets to `seed` (route `reverse`d or not), inference runs in
    /// `mode`, and the recorder writes what is recorded into `dataset` (`None`: nothing).
    Episode {
        /// What the phase is for, for progress lines.
        name: String,
        /// Control mode.
        mode: ControlMode,
        /// Length (s).
        seconds: f64,
        /// Episode seed.
        seed: u64,
        /// Route reversed (D_r).
        reverse: bool,
        /// Where recorded frames go.
        dataset: Option<PathBuf>,
        /// The iteration the data belongs to.
        iteration: u32,
    },
    /// Train on the data up to `iteration`; the result is model `iteration + 1`, announced.
    Train {
        /// The iteration whose data is complete.
        iteration: u32,
    },
}

/// Lengths and counts of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Schedule {
    /// The operator's forward demonstration (s): D_n⁰.
    pub demo_s: f64,
    /// The operator's reversed drive (s): D_r.
    pub reverse_s: f64,
    /// Self-supervised iterations k.
    pub iterations: u32,
    /// Length of each self-supervised episode (s).
    pub iteration_s: f64,
    /// Length of the evaluation after each training (s; 0 = none).
    pub eval_s: f64,
    /// Length of each part of the held-out set ([`HELDOUT_PARTS`]; s; 0 = none), driven by the
    /// operator after D_r and before any training.
    pub heldout_s: f64,
    /// Base seed; every episode gets its own.
    pub seed: u64,
}

impl Schedule {
    /// The phases in order: collection (D_n⁰, D_r, the held-out parts), training, then per iteration i = 1..=k an
    /// optional evaluation of the current networks, a self-supervised episode into D_nⁱ and
    /// training; a final evaluation.
    pub fn phases(&self, layout: &RunLayout) -> Vec<Phase> {
        let episode = |name: String, mode, seconds, seed, reverse, dataset, iteration| {
            Phase::Episode { name, mode, seconds, seed, reverse, dataset, iteration }
        };
        let mut phases = vec![
            episode(
                "demonstration D_n0".into(),
                ControlMode::Teleop,
                self.demo_s,
                self.seed,
                false,
                Some(layout.nav_dataset(0)),
                0,
            ),
            episode(
                "reverse drive D_r".into(),
                ControlMode::Teleop,
                self.reverse_s,
                self.seed + 1,
                true,
                Some(layout.record_dataset()),
                0,
            ),
        ];
        if self.heldout_s > 0.0 {
            for (k, (part, reverse)) in HELDOUT_PARTS.iter().enumerate() {
                phases.push(episode(
                    format!("held-out set, {part}"),
                    ControlMode::Teleop,
                    self.heldout_s,
                    self.seed + 2000 + k as u64,
                    *reverse,
                    Some(layout.heldout_dataset(part)),
                    0,
                ));
            }
        }
        phases.push(Phase::Train { iteration: 0 });
        let eval = |i: u32| {
            episode(
                format!("evaluation after iteration {i}"),
                ControlMode::Autonomous,
                self.eval_s,
                self.seed + 1000 + u64::from(i),
                false,
                None,
                i,
            )
        };
        for i in 1..=self.iterations {
            if self.eval_s > 0.0 {
                phases.push(eval(i - 1));
            }
            phases.push(episode(
                format!("self-supervised iteration {i}"),
                ControlMode::SelfSupervised,
                self.iteration_s,
                self.seed + 10 + u64::from(i),
                false,
                Some(layout.nav_dataset(i)),
                i,
            ));
            phases.push(Phase::Train { iteration: i });
        }
        if self.eval_s > 0.0 {
            phases.push(eval(self.iterations));
        }
        phases
    }
}

/// Whether `dir` is a dataset folder with at least one episode file (the trainer skips a D_nⁱ
/// in which π_θr kept nothing).
pub fn has_episodes(dir: &Path) -> bool {
    ms3l_formats::dataset::episode_files(dir).is_ok_and(|files| !files.is_empty())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_schedule_is_algorithm_1() {
        let layout = RunLayout::new("/r");
        let s = Schedule {
            demo_s: 90.0,
            reverse_s: 45.0,
            iterations: 2,
            iteration_s: 60.0,
            eval_s: 30.0,
            heldout_s: 0.0,
            seed: 1,
        };
        let with_heldout = Schedule { heldout_s: 20.0, ..s }.phases(&layout);
        let phases = s.phases(&layout);
        // The held-out parts come after D_r, before any training, each into its own folder.
        assert_eq!(with_heldout.len(), phases.len() + 2);
        assert_eq!(with_heldout[4..], phases[2..]);
        let parts: Vec<_> = with_heldout[2..4]
            .iter()
            .map(|p| match p {
                Phase::Episode { mode, reverse, dataset, seconds, .. } => {
                    (*mode, *reverse, dataset.clone().unwrap(), *seconds)
                }
                Phase::Train { .. } => panic!("{p:?}"),
            })
            .collect();
        assert_eq!(
            parts,
            [
                (ControlMode::Teleop, false, PathBuf::from("/r/datasets/heldout-seen"), 20.0),
                (ControlMode::Teleop, true, PathBuf::from("/r/datasets/heldout-reversed"), 20.0)
            ]
        );
        assert_eq!(
            layout.heldout_parts().iter().map(|(_, d)| d.clone()).collect::<Vec<_>>(),
            [
                PathBuf::from("/r/datasets/heldout-seen"),
                PathBuf::from("/r/datasets/heldout-reversed")
            ]
        );
        let names: Vec<String> = phases
            .iter()
            .map(|p| match p {
                Phase::Episode { mode, iteration, .. } => format!("{mode}:{iteration}"),
                Phase::Train { iteration } => format!("train:{iteration}"),
            })
            .collect();
        assert_eq!(
            names,
            [
                "teleop:0",
                "teleop:0",
                "train:0",
                "autonomous:0",
                "self_supervised:1",
                "train:1",
                "autonomous:1",
                "self_supervised:2",
                "train:2",
                "autonomous:2"
            ]
        );
        let Phase::Episode { reverse, dataset, .. } = &phases[1] else { panic!() };
        assert!(*reverse);
        assert_eq!(dataset.as_deref(), Some(Path::new("/r/datasets/dr")));
        assert_eq!(
            layout.record_training_data(1),
            [
                PathBuf::from("/r/datasets/dr"),
                PathBuf::from("/r/datasets/dn-0000"),
                PathBuf::from("/r/datasets/dn-0001")
            ]
        );
        assert_eq!(layout.model(3), Path::new("/r/models/model-0003"));
    }

    #[test]
    fn the_latest_model_is_the_highest_version() {
        let root = std::env::temp_dir().join(format!("ms3l-layout-{}", std::process::id()));
        let layout = RunLayout::new(&root);
        assert_eq!(layout.latest_model(), None);
        for v in [1, 3, 2] {
            std::fs::create_dir_all(layout.model(v)).unwrap();
        }
        assert_eq!(layout.latest_model(), Some((3, layout.model(3))));
        std::fs::remove_dir_all(root).unwrap();
    }
}
