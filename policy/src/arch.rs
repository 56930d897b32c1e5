//! The two architectures of the navigation net, as a choice a profile makes: the layer sizes they
//! imply are plain arithmetic, so configuration and checkpoints name them without libtorch (the
//! networks themselves are in ms3l-learn).

/// Which of the two network architectures; serialised as `"paper"` / `"code"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Arch {
    /// The text of §III: one max-pool, so fc5 sees 128·(input/2)² features; no dropout.
    Paper,
    /// The authors' `tf_model.py`: a 2×2 pool after each conv, dropout 0.5 after fc5.
    Code,
}

impl std::str::FromStr for Arch {
    type Err = String;
    fn from_str(name: &str) -> Result<Self, String> {
        match name {
            "paper" => Ok(Arch::Paper),
            "code" => Ok(Arch::Code),
            _ => Err(format!("unknown arch {name:?} (code, paper)")),
        }
    }
}

impl Arch {
    /// `"paper"` or `"code"`, as profiles and the command line spell it.
    pub const fn name(self) -> &'static str {
        match self {
            Arch::Paper => "paper",
            Arch::Code => "code",
        }
    }

    /// Features entering fc5 for a square `input`×`input` image.
    pub fn flat_features(self, input: i64) -> i64 {
        match self {
            Arch::Paper => 128 * (input / 2) * (input / 2),
            Arch::Code => 128 * (input / 16) * (input / 16),
        }
    }

    /// Dropout after fc5 (code) or none (paper).
    pub fn dropout(self) -> f64 {
        match self {
            Arch::Paper => 0.0,
            Arch::Code => 0.5,
        }
    }

    /// Hidden units of the recording head.
    pub fn record_hidden(self) -> i64 {
        match self {
            Arch::Paper => 256,
            Arch::Code => 200,
        }
    }
}
