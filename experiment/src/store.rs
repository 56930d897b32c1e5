//! The run folder's memory: `config.json` (the settings, checked on resume), one JSON file per
//! finished step under `steps/`, and `steps.log` (a line per step run or reused).

use std::io::Write;
use std::path::{Path, PathBuf};

use super::{ExperimentConfig, ExperimentError, ExperimentOptions, StepOutput};

/// A finished step as stored.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct StepRecord {
    /// The step's name (`seed-0/ms3l/train-1`).
    pub name: String,
    /// Wall-clock seconds it took when it ran.
    pub wall_s: f64,
    /// When it finished (Unix seconds).
    pub finished_unix_s: u64,
    /// The commit of the code that ran it (`+dirty` with uncommitted changes; `unknown` outside
    /// a checkout).
    #[serde(default)]
    pub commit: String,
    /// What it produced.
    pub output: StepOutput,
}

/// The commit of the checkout this binary was built in (it lives under its `target/`), with
/// `+dirty` when tracked files differ from it: `make` rebuilds before it runs, so that is the code
/// that runs. `unknown` when the binary is not inside a git checkout.
pub fn source_commit() -> String {
    let dir = std::env::current_exe().ok().and_then(|p| p.parent().map(Path::to_path_buf));
    let Some(dir) = dir else { return "unknown".into() };
    let git =
        |args: &[&str]| std::process::Command::new("git").arg("-C").arg(&dir).args(args).output();
    let head = match git(&["rev-parse", "--short=12", "HEAD"]) {
        Ok(o) if o.status.success() => String::from_utf8_lossy(&o.stdout).trim().to_string(),
        _ => return "unknown".into(),
    };
    let dirty = git(&["status", "--porcelain", "--untracked-files=no"])
        .map(|o| !o.stdout.is_empty())
        .unwrap_or(false);
    if dirty { format!("{head}+dirty") } else { head }
}

pub(super) struct Store {
    root: PathBuf,
    /// [`source_commit`], once.
    commit: String,
    /// Steps run afresh so far; once one has, no later stored output is trusted.
    pub(super) fresh: usize,
}

fn file_error(path: &Path, e: impl std::fmt::Display) -> ExperimentError {
    ExperimentError::File { path: path.into(), why: e.to_string() }
}

/// Writes `bytes` to `path` through a temporary file and a rename, so a stored file is whole.
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ExperimentError> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| file_error(dir, e))?;
    }
    let tmp = path.with_extension("json.tmp");
    let mut f = std::fs::File::create(&tmp).map_err(|e| file_error(&tmp, e))?;
    f.write_all(bytes).and_then(|()| f.sync_all()).map_err(|e| file_error(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| file_error(path, e))
}

fn now_unix_s() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs())
}

/// The settings a resumed run must share with the stored one.
fn settings(options: &ExperimentOptions) -> serde_json::Value {
    let p = &options.profile;
    serde_json::json!({
        "train": p.train,
        "beta": p.control.beta,
        "sensor_preset": p.sensor_preset,
        "remove_floor": p.control.camera_mount.is_some(),
        "crash_frames": p.control.crash_frames,
        "recovery": p.control.recovery,
        "experiment": p.experiment,
    })
}

/// Stored settings with the defaults of fields added since they were stored: a folder from
/// before a setting existed resumes when its run is what that setting's default does.
fn with_defaults(stored: &serde_json::Value) -> serde_json::Value {
    fn normalised<T: serde::Serialize + serde::de::DeserializeOwned>(
        v: &serde_json::Value,
    ) -> Option<serde_json::Value> {
        serde_json::from_value::<T>(v.clone()).ok().and_then(|t| serde_json::to_value(t).ok())
    }
    let mut out = stored.clone();
    if let Some(e) = normalised::<ExperimentConfig>(&stored["experiment"]) {
        out["experiment"] = e;
    }
    if let Some(t) = normalised::<ms3l_policy::config::TrainConfig>(&stored["train"]) {
        out["train"] = t;
    }
    out
}

/// The first key path at which `a` and `b` differ.
fn first_difference(a: &serde_json::Value, b: &serde_json::Value, at: String) -> Option<String> {
    match (a, b) {
        (serde_json::Value::Object(x), serde_json::Value::Object(y)) => {
            let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
            keys.sort();
            keys.dedup();
            keys.into_iter().find_map(|k| match (x.get(k), y.get(k)) {
                (Some(u), Some(v)) => first_difference(u, v, format!("{at}.{k}")),
                _ => Some(format!("{at}.{k}")),
            })
        }
        _ => (a != b).then_some(at),
    }
}

impl Store {
    /// Opens (or starts) the run folder; a folder of another run is refused.
    pub(super) fn open(options: &ExperimentOptions) -> Result<Self, ExperimentError> {
        let root = options.out.clone();
        std::fs::create_dir_all(&root).map_err(|e| file_error(&root, e))?;
        let path = root.join("config.json");
        let wanted = settings(options);
        match std::fs::read_to_string(&path) {
            Ok(text) => {
                let stored: serde_json::Value =
                    serde_json::from_str(&text).map_err(|e| file_error(&path, e))?;
                let what = first_difference(
                    &with_defaults(&stored["settings"]),
                    &wanted,
                    "settings".into(),
                );
                if let Some(what) = what {
                    return Err(ExperimentError::OtherRun { path, what });
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(file_error(&path, e)),
        }
        let config = serde_json::json!({
            "preset": options.preset,
            "seeds": options.seeds,
            "device": format!("{:?}", options.device),
            "versions": {
                "ms3l": env!("CARGO_PKG_VERSION"),
                "tch": "0.26.0 (libtorch from the .venv's torch==2.13.0)",
            },
            "started_unix_s": now_unix_s(),
            "settings": wanted,
        });
        let text = serde_json::to_string_pretty(&config).map_err(|e| file_error(&path, e))?;
        write_atomic(&path, text.as_bytes())?;
        Ok(Self { root, fresh: 0, commit: source_commit() })
    }

    fn path(&self, name: &str) -> PathBuf {
        self.root.join("steps").join(format!("{name}.json"))
    }

    fn log(&self, line: &str) -> Result<(), ExperimentError> {
        let path = self.root.join("steps.log");
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(|e| file_error(&path, e))?;
        writeln!(f, "{} {line}", now_unix_s()).map_err(|e| file_error(&path, e))
    }

    /// The stored output of `name`, when it may be reused: it exists and no step before it had
    /// to run. A stored output that cannot be read is an error naming its file.
    pub(super) fn reusable(&mut self, name: &str) -> Result<Option<StepRecord>, ExperimentError> {
        let path = self.path(name);
        if self.fresh > 0 {
            return Ok(None);
        }
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(file_error(&path, e)),
        };
        let record: StepRecord = serde_json::from_str(&text).map_err(|e| {
            file_error(&path, format!("line {}, column {}: {e}", e.line(), e.column()))
        })?;
        self.log(&format!("reused {name}"))?;
        Ok(Some(record))
    }

    /// Stores the output of a step that has just run.
    pub(super) fn save(
        &mut self,
        name: &str,
        output: StepOutput,
        wall_s: f64,
    ) -> Result<StepRecord, ExperimentError> {
        let record = StepRecord {
            name: name.into(),
            wall_s,
            finished_unix_s: now_unix_s(),
            commit: self.commit.clone(),
            output,
        };
        let path = self.path(name);
        let text = serde_json::to_string_pretty(&record).map_err(|e| file_error(&path, e))?;
        write_atomic(&path, text.as_bytes())?;
        self.fresh += 1;
        self.log(&format!("ran {name} in {wall_s:.1} s"))?;
        Ok(record)
    }
}
