//! Presets as data: `profiles/<name>.toml` holds the training numbers, the control rule
//! (sensor-policy preset, β) and the bumper recovery. The three shipped profiles (`paper`, `code`,
//! `quick`) are built into the binary from those files, so the files are the one source of the
//! numbers; any other TOML file of the same shape can be given by path.

use std::path::Path;

mod experiment;

pub use experiment::{DEPTH_MODES, ExperimentConfig};

use crate::config::{ControlConfig, RecoveryParams, TrainConfig};

use crate::sensor_policy::{CameraMount, SensorPolicyParams};

/// The shipped profiles: (name, TOML text).
pub const BUILTIN: [(&str, &str); 6] = [
    ("paper", include_str!("../../../profiles/paper.toml")),
    ("code", include_str!("../../../profiles/code.toml")),
    ("quick", include_str!("../../../profiles/quick.toml")),
    ("paper-cpu", include_str!("../../../profiles/paper-cpu.toml")),
    ("selective", include_str!("../../../profiles/selective.toml")),
    ("tiny", include_str!("../../../profiles/tiny.toml")),
];

/// `[control]` as written in the file.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct ControlSection {
    /// Sensor-policy preset: `paper`, `code` or `code-valid`.
    sensor: String,
    beta: f32,
    /// Count the floor (from the camera's mount) as open space in π_s (default true).
    #[serde(default = "yes")]
    remove_floor: bool,
    /// Record the authors' crash frames in self-supervised episodes (default false).
    #[serde(default)]
    crash_frames: bool,
}

fn yes() -> bool {
    true
}

/// The file's shape.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct ProfileFile {
    train: TrainConfig,
    control: ControlSection,
    recovery: RecoveryParams,
    #[serde(default)]
    experiment: Option<ExperimentConfig>,
}

/// A loaded, validated profile.
#[derive(Debug, Clone, PartialEq)]
pub struct Profile {
    /// The training numbers (`[train]`).
    pub train: TrainConfig,
    /// The control rule: `[control]` with the sensor preset resolved, the deviation's γ and τ
    /// from `[train]`, and `[recovery]`.
    pub control: ControlConfig,
    /// The sensor-policy preset's name (`paper`, `code` or `code-valid`).
    pub sensor_preset: String,
    /// The schedule of `ms3l experiment` (`[experiment]`; absent: the paper's).
    pub experiment: ExperimentConfig,
}

/// A profile that cannot be read, parsed or used.
#[derive(Debug, thiserror::Error)]
pub enum ProfileError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// Not TOML of the profile's shape.
    #[error("{path}: line {line}: {why}")]
    Parse {
        /// The file.
        path: String,
        /// 1-based line of the offending key or value (0: unknown).
        line: usize,
        /// What the parser said.
        why: String,
    },
    /// A value out of its range.
    #[error("{path}: {why}")]
    Invalid {
        /// The file.
        path: String,
        /// Which value and its allowed range.
        why: String,
    },
    /// Neither a shipped name nor a `.toml` path.
    #[error(
        "unknown profile {0:?} (paper, code, quick, selective, tiny, or a path to a .toml file)"
    )]
    Unknown(String),
}

impl Profile {
    /// Parses a profile; `origin` names it in errors, `name` becomes the preset name.
    pub fn parse(text: &str, origin: &str, name: &str) -> Result<Self, ProfileError> {
        let file: ProfileFile = toml::from_str(text).map_err(|e| {
            let line =
                e.span().map_or(0, |s| text[..s.start.min(text.len())].matches('\n').count() + 1);
            ProfileError::Parse { path: origin.into(), line, why: e.message().to_string() }
        })?;
        let ProfileFile { mut train, control, recovery, experiment } = file;
        train.preset = name.to_string();
        let invalid = |why: String| ProfileError::Invalid { path: origin.into(), why };
        let Some(sensor) = SensorPolicyParams::preset(&control.sensor) else {
            return Err(invalid(format!(
                "control.sensor {:?} is not one of {}",
                control.sensor,
                SensorPolicyParams::PRESETS.join(", ")
            )));
        };
        let t = &train;
        if t.input < 16 || t.input % 16 != 0 {
            return Err(invalid(format!(
                "train.input {} is not a multiple of 16 (four 2×2 pools)",
                t.input
            )));
        }
        if t.batch < 1
            || !(0.0..1.0).contains(&t.val_fraction)
            || !(0.0..=1.0).contains(&t.augment_fraction)
            || !(0.0..=1.0).contains(&t.mirror_fraction)
            || !(0..=t.input / 4).contains(&t.shift_px)
            || !(0.0..1.0).contains(&t.weight_average)
        {
            return Err(invalid(
                "train.batch ≥ 1, val_fraction in [0, 1), augment_fraction and mirror_fraction in [0, 1], shift_px in [0, input / 4], weight_average in [0, 1)"
                    .into(),
            ));
        }
        if !(t.nav_lr > 0.0 && t.record_lr > 0.0 && t.weight_decay >= 0.0 && t.epochs > 0) {
            return Err(invalid(
                "train.nav_lr and record_lr > 0, weight_decay ≥ 0, epochs ≥ 1".into(),
            ));
        }
        if !(0.0..=1.0).contains(&control.beta)
            || !(0.0..=1.0).contains(&t.gamma)
            || t.tau.is_nan()
            || t.tau < 0.0
        {
            return Err(invalid("control.beta and train.gamma in [0, 1], train.tau ≥ 0".into()));
        }
        if t.tau_quantile.is_some_and(|q| !(q > 0.0 && q < 1.0)) {
            return Err(invalid("train.tau_quantile in (0, 1)".into()));
        }
        let r = &recovery;
        if !(r.reverse_mps < 0.0
            && r.reverse_m > 0.0
            && r.turn_radps > 0.0
            && r.turn_rad > 0.0
            && r.max_phase_frames > 0)
        {
            return Err(invalid(
                "recovery.reverse_mps < 0; reverse_m, turn_radps, turn_rad > 0; max_phase_frames ≥ 1"
                    .into(),
            ));
        }
        let experiment = experiment.unwrap_or_default();
        experiment.check().map_err(invalid)?;
        let sensor_preset = control.sensor.clone();
        let camera_mount = control.remove_floor.then_some(CameraMount::CREATE2_ZED);
        let control = ControlConfig {
            sensor,
            camera_mount,
            deviation: train.deviation(),
            beta: control.beta,
            recovery,
            crash_frames: control.crash_frames,
        };
        Ok(Profile { train, control, sensor_preset, experiment })
    }

    /// A shipped profile by name (`paper`, `code`, `quick`, `selective`).
    pub fn builtin(name: &str) -> Result<Self, ProfileError> {
        let (name, text) = BUILTIN
            .iter()
            .find(|(n, _)| *n == name)
            .ok_or_else(|| ProfileError::Unknown(name.into()))?;
        Self::parse(text, &format!("profiles/{name}.toml"), name)
    }

    /// A shipped profile by name, or a TOML file by path.
    pub fn load(name_or_path: &str) -> Result<Self, ProfileError> {
        if BUILTIN.iter().any(|(n, _)| *n == name_or_path) {
            return Self::builtin(name_or_path);
        }
        let path = Path::new(name_or_path);
        if path.extension().is_some_and(|e| e == "toml") {
            let text = std::fs::read_to_string(path)
                .map_err(|source| ProfileError::Io { path: name_or_path.into(), source })?;
            let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("custom");
            return Self::parse(&text, name_or_path, stem);
        }
        Err(ProfileError::Unknown(name_or_path.into()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arch::Arch;

    #[test]
    fn shipped_profiles_carry_the_papers_and_the_codes_numbers() {
        let paper = Profile::load("paper").unwrap();
        assert_eq!(
            (paper.train.arch, paper.train.nav_lr, paper.train.record_lr),
            (Arch::Paper, 1e-4, 1e-3)
        );
        assert_eq!((paper.train.gamma, paper.train.tau, paper.control.beta), (0.8, 0.00025, 0.99));
        assert_eq!(paper.train.preset, "paper");
        let code = Profile::load("code").unwrap();
        assert_eq!(
            (code.train.nav_lr, code.train.record_lr, code.train.forward_weight),
            (5e-4, 9e-4, 0.4)
        );
        assert_eq!(
            (code.train.augment_fraction, code.train.tau, code.train.batch),
            (0.3, 0.0005, 128)
        );
        assert_eq!(code.control.sensor, SensorPolicyParams::code());
        let quick = Profile::load("quick").unwrap();
        assert_eq!((quick.train.input, quick.train.patience), (64, Some(4)));
        assert_eq!(paper.train.weight_decay, 1e-4);
        // The paper's and the code's τ and recording rule stay as published; `quick` takes τ as
        // a quantile and ranks p_record (the threshold fixed in advance), `selective` only the τ.
        assert!([&paper, &code].iter().all(|p| p.train.tau_quantile.is_none()));
        assert!(
            [&paper, &code].iter().all(|p| !p.train.record_rank && p.train.mirror_fraction == 0.0)
        );
        assert_eq!((quick.train.tau_quantile, quick.train.record_rank), (Some(0.5), true));
        let selective = Profile::load("selective").unwrap();
        assert_eq!((selective.train.tau_quantile, selective.control.beta), (Some(0.5), 0.99));
        assert!(paper.control.camera_mount.is_some(), "the floor is open space by default");
        let bad = include_str!("../../../profiles/selective.toml")
            .replace("tau_quantile = 0.5", "tau_quantile = 1.5");
        assert!(
            Profile::parse(&bad, "s.toml", "s").unwrap_err().to_string().contains("tau_quantile")
        );
        assert!(matches!(Profile::load("fast"), Err(ProfileError::Unknown(_))));
        assert!(matches!(Profile::builtin("fast"), Err(ProfileError::Unknown(_))));
        // The authors' recovery (commander.py) is profile data like the rest.
        let r = code.control.recovery;
        assert_eq!((r.reverse_mps, r.reverse_m, r.turn_radps), (-0.5, 0.01, 3.5));
        assert!((r.turn_rad - std::f64::consts::FRAC_PI_8).abs() < 1e-12);
        assert_eq!(r.max_phase_frames, 45);
        assert_eq!(code.sensor_preset, "code");
        for (name, _) in BUILTIN {
            assert_eq!(Profile::builtin(name).unwrap().train.preset, name);
        }
    }

    #[test]
    fn a_profile_file_with_a_typo_or_a_bad_value_is_named() {
        let good = BUILTIN[1].1;
        let typo = good.replace("nav_lr", "nav_rate");
        let e = Profile::parse(&typo, "mine.toml", "mine").unwrap_err().to_string();
        let line = good.lines().position(|l| l.starts_with("nav_lr")).unwrap() + 1;
        assert!(
            e.starts_with(&format!("mine.toml: line {line}: ")) && e.contains("nav_rate"),
            "{e}"
        );
        let bad = good.replace("input = 128", "input = 100");
        let e = Profile::parse(&bad, "mine.toml", "mine").unwrap_err().to_string();
        assert!(e.contains("multiple of 16"), "{e}");
        let bad = good.replace("sensor = \"code\"", "sensor = \"lidar\"");
        let e = Profile::parse(&bad, "m.toml", "m").unwrap_err().to_string();
        assert!(e.contains("lidar") && e.contains("code-valid"), "{e}");
        let valid = good.replace("sensor = \"code\"", "sensor = \"code-valid\"");
        let p = Profile::parse(&valid, "m.toml", "m").unwrap();
        assert_eq!(
            (p.control.sensor, p.sensor_preset.as_str()),
            (SensorPolicyParams::code_valid(), "code-valid")
        );
        let bad = good.replace("max_phase_frames = 45", "max_phase_frames = 0");
        assert!(Profile::parse(&bad, "m.toml", "m").unwrap_err().to_string().contains("recovery"));
        let bad = good.replace("tau = 0.0005", "tau = nan");
        assert!(Profile::parse(&bad, "m.toml", "m").unwrap_err().to_string().contains("tau"));
        let quick = BUILTIN[2].1;
        let bad = quick.replace("beta_iteration = 3", "beta_iteration = 7");
        let e = Profile::parse(&bad, "m.toml", "m").unwrap_err().to_string();
        assert!(e.contains("beta_iteration 7"), "{e}");
        let bad = quick.replace("depth = \"sgbm\"", "depth = \"lidar\"");
        assert!(Profile::parse(&bad, "m.toml", "m").unwrap_err().to_string().contains("lidar"));
    }

    #[test]
    fn every_lever_profile_is_quick_with_one_change() {
        // `x.toml` is `quick` with exactly one setting changed; `x+y.toml` is `quick` with the
        // changes of `x.toml` and `y.toml`, nothing else.
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../profiles/levers");
        let quick = Profile::builtin("quick").unwrap();
        let as_table = |p: &Profile| {
            let t = toml::Value::try_from(&p.train).unwrap();
            let e = toml::Value::try_from(&p.experiment).unwrap();
            let mut map: Vec<(String, String)> = vec![];
            for (section, v) in [("train", t), ("experiment", e)] {
                for (k, x) in v.as_table().unwrap() {
                    map.push((format!("{section}.{k}"), x.to_string()));
                }
            }
            map
        };
        let base = as_table(&quick);
        let changes = |name: &str| -> Vec<(String, String)> {
            let path = dir.join(format!("{name}.toml"));
            let lever = Profile::load(path.to_str().unwrap()).unwrap();
            // Of the control rule only the crash frames may be a lever's change.
            let mut control = lever.control;
            let mut changed = vec![];
            if control.crash_frames != quick.control.crash_frames {
                changed
                    .push(("control.crash_frames".to_string(), control.crash_frames.to_string()));
                control.crash_frames = quick.control.crash_frames;
            }
            assert_eq!(control, quick.control, "{}", path.display());
            changed.extend(as_table(&lever).into_iter().filter(|(k, v)| {
                k != "train.preset" && base.iter().find(|(b, _)| b == k).map(|(_, w)| w) != Some(v)
            }));
            changed
        };
        let (mut single, mut combined) = (0, 0);
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            let name = path.file_stem().unwrap().to_str().unwrap().to_string();
            let mine = changes(&name);
            if name.contains('+') {
                let mut expected: Vec<(String, String)> =
                    name.split('+').flat_map(&changes).collect();
                let mut mine = mine;
                expected.sort();
                mine.sort();
                assert_eq!(mine, expected, "{}", path.display());
                combined += 1;
            } else {
                assert_eq!(mine.len(), 1, "{}: {mine:?}", path.display());
                single += 1;
            }
        }
        assert!(single >= 5 && combined >= 1, "{single} lever profiles, {combined} combined");
    }

    #[test]
    fn protocol_profiles_are_their_presets_with_the_protocols_evaluation() {
        // `profiles/protocol-1/P.toml` is the builtin `P` with the evaluation and training draws
        // docs/protocol.md fixes, and nothing else.
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../profiles/protocol-1");
        for name in ["quick", "paper-cpu"] {
            let path = dir.join(format!("{name}.toml"));
            let p = Profile::load(path.to_str().unwrap()).unwrap();
            let base = Profile::builtin(name).unwrap();
            assert_eq!(p.control, base.control, "{name}");
            assert_eq!(p.train, base.train, "{name}");
            let expected = ExperimentConfig {
                iteration_trials: 16,
                trials: 16,
                start_poses: 4,
                train_seed_per_iteration: true,
                protocol: Some("1".into()),
                ..base.experiment.clone()
            };
            assert_eq!(p.experiment, expected, "{name}");
        }
    }

    #[test]
    fn the_experiment_schedules_are_the_papers_or_say_how_they_differ() {
        // `paper` and `code` have no [experiment]: the paper's schedule.
        for name in ["paper", "code"] {
            let e = Profile::builtin(name).unwrap().experiment;
            assert_eq!(e, ExperimentConfig::default());
            assert_eq!((e.demo_s, e.iteration_s, e.eval_s, e.trials), (250.0, 250.0, 250.0, 5));
            assert_eq!(
                (e.iterations, e.beta_iteration, e.betas.clone()),
                (4, 3, vec![0.99, 0.5, 0.1])
            );
        }
        let quick = Profile::builtin("quick").unwrap();
        let e = &quick.experiment;
        // Shortened, never k = 4, the comparison or fewer than 3 trials.
        assert_eq!((e.iterations, e.trials, e.iteration_trials), (4, 3, 3));
        assert!(e.dagger && e.betas.len() == 4);
        assert_eq!(quick.train.record_epochs, 50);
        assert!(!quick.train.record_early_stop && quick.train.patience == Some(4));
        assert_eq!(Profile::builtin("selective").unwrap().experiment, quick.experiment);
        // Only `code` records the authors' crash frames.
        assert!(Profile::builtin("code").unwrap().control.crash_frames);
        assert!(
            !quick.control.crash_frames && !Profile::builtin("paper").unwrap().control.crash_frames
        );
    }

    mod properties {
        use super::*;
        use proptest::prelude::*;

        /// `text` with the byte at `at` replaced, `cut` bytes cut off its end and `tail` added.
        fn damage(text: &str, at: usize, byte: u8, cut: usize, tail: &str) -> String {
            let mut bytes = text.as_bytes().to_vec();
            let at = at % bytes.len();
            bytes[at] = byte;
            bytes.truncate(bytes.len() - cut % bytes.len());
            let mut text = String::from_utf8_lossy(&bytes).into_owned();
            text.push_str(tail);
            text
        }

        proptest! {
            /// A shipped profile with a byte changed, cut short or grown is read or refused
            /// naming the file: never a panic.
            #[test]
            fn a_damaged_profile_is_read_or_refused_naming_the_file(
                at in 0usize..5000,
                byte in any::<u8>(),
                cut in 0usize..5000,
                tail in ".{0,40}",
            ) {
                let text = damage(include_str!("../../../profiles/paper-cpu.toml"), at, byte, cut, &tail);
                if let Err(e) = Profile::parse(&text, "bad.toml", "bad") {
                    prop_assert!(e.to_string().starts_with("bad.toml"), "{}", e);
                }
            }
        }
    }
}
