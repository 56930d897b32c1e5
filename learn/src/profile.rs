//! Presets as data: `launch/profiles/<name>.toml` holds the training numbers and the control rule
//! (sensor-policy preset, β). The three shipped profiles (`paper`, `code`, `quick`) are built into
//! the binary from those files, so the files are the one source of the numbers; any other TOML file
//! of the same shape can be given by path.

use std::path::Path;

use crate::control::{ControlConfig, RecoveryParams};
use crate::sensor_policy::SensorPolicyParams;
use crate::train::TrainConfig;

pub const BUILTIN: [(&str, &str); 3] = [
    ("paper", include_str!("../../launch/profiles/paper.toml")),
    ("code", include_str!("../../launch/profiles/code.toml")),
    ("quick", include_str!("../../launch/profiles/quick.toml")),
];

#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControlSection {
    /// Sensor-policy preset: `paper` or `code`.
    pub sensor: String,
    pub beta: f32,
}

#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Profile {
    pub train: TrainConfig,
    pub control: ControlSection,
}

#[derive(Debug, thiserror::Error)]
pub enum ProfileError {
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("{path}: line {line}: {why}")]
    Parse { path: String, line: usize, why: String },
    #[error("{path}: {why}")]
    Invalid { path: String, why: String },
    #[error("unknown profile {0:?} (paper, code, quick, or a path to a .toml file)")]
    Unknown(String),
}

impl Profile {
    /// Parses a profile; `origin` names it in errors and becomes the preset name.
    pub fn parse(text: &str, origin: &str, name: &str) -> Result<Self, ProfileError> {
        let mut p: Profile = toml::from_str(text).map_err(|e| {
            let line =
                e.span().map_or(0, |s| text[..s.start.min(text.len())].matches('\n').count() + 1);
            ProfileError::Parse { path: origin.into(), line, why: e.message().to_string() }
        })?;
        p.train.preset = name.to_string();
        let invalid = |why: String| ProfileError::Invalid { path: origin.into(), why };
        if SensorPolicyParams::preset(&p.control.sensor).is_none() {
            return Err(invalid(format!(
                "control.sensor {:?} is not paper or code",
                p.control.sensor
            )));
        }
        let t = &p.train;
        if t.input < 16 || t.input % 16 != 0 {
            return Err(invalid(format!(
                "train.input {} is not a multiple of 16 (four 2×2 pools)",
                t.input
            )));
        }
        if t.batch < 1
            || !(0.0..1.0).contains(&t.val_fraction)
            || !(0.0..=1.0).contains(&t.augment_fraction)
        {
            return Err(invalid(
                "train.batch ≥ 1, val_fraction in [0, 1), augment_fraction in [0, 1]".into(),
            ));
        }
        if !(t.nav_lr > 0.0 && t.record_lr > 0.0 && t.weight_decay >= 0.0 && t.epochs > 0) {
            return Err(invalid(
                "train.nav_lr and record_lr > 0, weight_decay ≥ 0, epochs ≥ 1".into(),
            ));
        }
        if !(0.0..=1.0).contains(&p.control.beta)
            || !(0.0..=1.0).contains(&t.gamma)
            || t.tau.is_nan()
            || t.tau < 0.0
        {
            return Err(invalid("control.beta and train.gamma in [0, 1], train.tau ≥ 0".into()));
        }
        Ok(p)
    }

    /// A shipped profile by name (`None` for any other name).
    pub fn builtin(name: &str) -> Option<Self> {
        let (name, text) = BUILTIN.iter().find(|(n, _)| *n == name)?;
        let origin = format!("launch/profiles/{name}.toml");
        // The shipped files are parsed by the tests; failing here is a build defect.
        Some(Self::parse(text, &origin, name).unwrap_or_else(|e| panic!("{e}")))
    }

    /// A shipped profile by name, or a TOML file by path.
    pub fn load(name_or_path: &str) -> Result<Self, ProfileError> {
        if let Some(profile) = Self::builtin(name_or_path) {
            return Ok(profile);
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

    pub fn control_config(&self) -> ControlConfig {
        ControlConfig {
            sensor: SensorPolicyParams::preset(&self.control.sensor).expect("validated on load"),
            deviation: self.train.deviation(),
            beta: self.control.beta,
            recovery: RecoveryParams::code(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nets::Arch;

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
        assert_eq!(code.control_config().sensor, SensorPolicyParams::code());
        let quick = Profile::load("quick").unwrap();
        assert_eq!((quick.train.input, quick.train.patience), (64, Some(4)));
        assert_eq!(paper.train.weight_decay, 1e-4);
        assert!(matches!(Profile::load("fast"), Err(ProfileError::Unknown(_))));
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
        assert!(Profile::parse(&bad, "m.toml", "m").unwrap_err().to_string().contains("lidar"));
        let bad = good.replace("tau = 0.0005", "tau = nan");
        assert!(Profile::parse(&bad, "m.toml", "m").unwrap_err().to_string().contains("tau"));
    }
}
