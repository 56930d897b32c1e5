//! What the store holds besides episodes, and how it moves: a robot's closed iterations (which
//! episodes make up its data so far), the trainer's models with their manifests, and on the robot
//! the verified, atomic install of a model where inference hot-reloads it.
//!
//! Store layout (one bucket):
//! ```text
//! robots/<robot>/datasets/<folder>/<file>[.entry.json]   episodes (the uplink's journal)
//! robots/<robot>/closed/iteration-0003.json              ClosedIteration, once per iteration
//! robots/<robot>/closed/latest.json                      the newest of them
//! models/model-0004/<file>                               a model's files (nav, record, sidecars, reports)
//! models/model-0004/model.json                           its ModelManifest (digests, scores, decision)
//! models/current.json                                    the manifest of the model the robots run
//! ```
//! Versions are the fleet's: one sequence of models shared by every robot. A robot installs a
//! fleet model as its own next local version (`models/model-NNNN/` of its run folder, with the
//! manifest as `fleet.json`), since inference only takes versions above the one it runs.

use std::path::{Path, PathBuf};

use crate::store::{Store, StoreError};

/// One object the manifest points at.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ObjectRef {
    /// File name (in a model folder) or `<folder>/<file>` (an episode).
    pub name: String,
    /// Object key.
    pub key: String,
    /// SHA-256 of the bytes (lowercase hex).
    pub sha256: String,
    /// Size in bytes.
    pub bytes: u64,
    /// An episode file a crash cut short: no index entry, a marker beside it instead
    /// (`ms3l_fleet::journal::CutMarker`); the dataset reader reads the frames before the cut.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub cut: bool,
}

/// A robot's data after one of its iterations closed: every episode it has put up so far.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ClosedIteration {
    /// The robot.
    pub robot: String,
    /// The MS3L iteration whose data closed (0: the demonstration).
    pub iteration: u32,
    /// The episodes (name `<folder>/<file>`; each with its entry at `<key>.entry.json`).
    pub episodes: Vec<ObjectRef>,
}

/// A model the trainer stored: its files, what it was trained on, how it scored, and whether it
/// was rolled out.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ModelManifest {
    /// Fleet version (1, 2, …).
    pub version: u64,
    /// The fleet iteration it was trained after.
    pub iteration: u32,
    /// The robots whose data it saw.
    pub robots: Vec<String>,
    /// Navigation samples trained on.
    pub samples: u64,
    /// π_θn's kept validation MSE.
    pub val_loss: Option<f64>,
    /// Its files.
    pub files: Vec<ObjectRef>,
    /// Its held-out skill ratio (MSE / the mean label's; lower is better) on every followed
    /// robot's held-out episodes; `None` when none was recorded.
    pub heldout_skill: Option<f64>,
    /// The same on ω alone.
    #[serde(default)]
    pub heldout_omega_skill: Option<f64>,
    /// The running model's on the same episodes, scored at the same time.
    pub running_skill: Option<f64>,
    /// The running model's version when this one was judged (0: none).
    pub running_version: u64,
    /// Rolled out (now in `models/current.json`).
    pub rolled_out: bool,
    /// Why (or why not).
    pub reason: String,
}

/// What a robot did with a model, announced on `ms3l/<robot>/model`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RobotModelMsg {
    /// The robot.
    pub robot: String,
    /// `installed`, `refused` or `rolled_back`.
    pub event: String,
    /// Fleet version.
    pub version: u64,
    /// The local version it runs as (0 when refused).
    pub local: u64,
    /// Why, for a refusal.
    pub reason: String,
}

/// The rollout rule: a model goes out when its held-out skill ratio is no worse than the running
/// one's on the same episodes. With no running model it goes out; a new model that could not be
/// scored while the running one could does not; with no held-out episodes, or a running model that
/// could not be scored, there is nothing to judge by and it goes out (said in the reason).
pub fn rollout(
    candidate: Option<f64>,
    running: Option<f64>,
    running_version: u64,
) -> (bool, String) {
    match (running_version, candidate, running) {
        (0, _, _) => (true, "first model of the fleet".into()),
        (_, Some(c), Some(r)) if c <= r => {
            (true, format!("held-out skill {c:.4} no worse than the running model's {r:.4}"))
        }
        (_, Some(c), Some(r)) => (
            false,
            format!("held-out skill {c:.4} worse than the running model's {r:.4}: not rolled out"),
        ),
        (_, None, Some(r)) => (
            false,
            format!(
                "the new model could not be scored (the running model's skill is {r:.4}): not rolled out"
            ),
        ),
        _ => (true, "no held-out episodes to judge by".into()),
    }
}

/// Key of a robot's manifest for `iteration`.
pub fn closed_key(robot: &str, iteration: u32) -> String {
    format!("robots/{robot}/closed/iteration-{iteration:04}.json")
}
/// Key of a robot's newest closed iteration.
pub fn latest_closed_key(robot: &str) -> String {
    format!("robots/{robot}/closed/latest.json")
}
/// Key of a model's file.
pub fn model_file_key(version: u64, file: &str) -> String {
    format!("models/model-{version:04}/{file}")
}
/// Key of a model's manifest.
pub fn model_manifest_key(version: u64) -> String {
    model_file_key(version, "model.json")
}
/// Key of the decision after fleet iteration `iteration`: the manifest of the model trained
/// then, rolled out or not (`version` 0 and no files when training failed).
pub fn iteration_decision_key(iteration: u32) -> String {
    format!("models/iteration-{iteration:04}.json")
}
/// Key of the rolled-out model's manifest.
pub const CURRENT_KEY: &str = "models/current.json";
/// The manifest's name inside an installed model folder.
pub const FLEET_FILE: &str = "fleet.json";

/// Moving models and manifests failed.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// The store failed or refused.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// A file or manifest could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A JSON object in the store is not what it should be.
    #[error("{key}: {why}")]
    Json {
        /// Its key.
        key: String,
        /// Why.
        why: String,
    },
    /// A file's bytes do not match the digest its manifest gives: the model is refused.
    #[error(
        "model {version}: {file} has SHA-256 {found}, its manifest says {expected}: refused, the current model stays"
    )]
    Digest {
        /// Fleet version.
        version: u64,
        /// The file.
        file: String,
        /// The manifest's digest.
        expected: String,
        /// The bytes'.
        found: String,
    },
    /// An object the manifest names is missing.
    #[error("{0}: missing from the store")]
    Missing(String),
}

/// `name` is one plain path component (a file or folder name written by another machine, used
/// under a local folder): not empty, `.` or `..`, without `/` or NUL.
pub fn check_component(name: &str) -> Result<(), ModelError> {
    if name.is_empty() || name == "." || name == ".." || name.contains(['/', '\\', '\0']) {
        return Err(ModelError::Json {
            key: name.into(),
            why: "not a plain file or folder name: refused".into(),
        });
    }
    Ok(())
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> ModelError + '_ {
    move |source| ModelError::Io { path: path.into(), source }
}

/// Reads a JSON object (`None`: absent).
pub fn get_json<T: serde::de::DeserializeOwned>(
    store: &Store,
    key: &str,
) -> Result<Option<T>, ModelError> {
    let Some(bytes) = store.get(key)? else { return Ok(None) };
    serde_json::from_slice(&bytes)
        .map(Some)
        .map_err(|e| ModelError::Json { key: key.into(), why: e.to_string() })
}

/// Writes `value` as JSON under `key`.
pub fn put_json<T: serde::Serialize>(
    store: &Store,
    key: &str,
    value: &T,
) -> Result<(), ModelError> {
    let bytes = serde_json::to_vec_pretty(value)
        .map_err(|e| ModelError::Json { key: key.into(), why: e.to_string() })?;
    store.put(key, &bytes, &crate::sigv4::sha256_hex(&bytes))?;
    Ok(())
}

/// Writes `bytes` into `path` through a temporary file, synced, then renamed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ModelError> {
    use std::io::Write;
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(io(dir))?;
    }
    let tmp = path.with_extension("part");
    let mut f = std::fs::File::create(&tmp).map_err(io(&tmp))?;
    f.write_all(bytes).map_err(io(&tmp))?;
    f.sync_all().map_err(io(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io(path))
}

/// Puts every file of the checkpoint folder `dir` under `models/model-<version>/`, each with its
/// digest; returns them for the manifest.
pub fn upload_model(store: &Store, version: u64, dir: &Path) -> Result<Vec<ObjectRef>, ModelError> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .map_err(io(dir))?
        .filter_map(|e| e.ok())
        .filter(|e| e.path().is_file())
        .filter_map(|e| e.file_name().into_string().ok())
        .filter(|n| n != FLEET_FILE && !n.ends_with(".part"))
        .collect();
    names.sort();
    let mut out = Vec::new();
    for name in names {
        let path = dir.join(&name);
        let bytes = std::fs::read(&path).map_err(io(&path))?;
        let sha256 = crate::sigv4::sha256_hex(&bytes);
        let key = model_file_key(version, &name);
        store.put(&key, &bytes, &sha256)?;
        out.push(ObjectRef { name, key, sha256, bytes: bytes.len() as u64, cut: false });
    }
    Ok(out)
}

/// The fleet models installed in a run folder's `models/`: (local version, folder, manifest), oldest first.
pub fn installed(run_dir: &Path) -> Vec<(u64, PathBuf, ModelManifest)> {
    let models = run_dir.join("models");
    let Ok(entries) = std::fs::read_dir(&models) else { return vec![] };
    let mut out: Vec<_> = entries
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let name = e.file_name().into_string().ok()?;
            let local = name.strip_prefix("model-")?.parse::<u64>().ok()?;
            let text = std::fs::read(e.path().join(FLEET_FILE)).ok()?;
            let manifest = serde_json::from_slice(&text).ok()?;
            Some((local, e.path(), manifest))
        })
        .collect();
    out.sort_by_key(|(v, _, _)| *v);
    out
}

/// The next free local version of a run folder's `models/`.
fn next_local(run_dir: &Path) -> u64 {
    let models = run_dir.join("models");
    std::fs::read_dir(models)
        .map(|entries| {
            entries
                .filter_map(|e| e.ok())
                .filter_map(|e| {
                    e.file_name().into_string().ok()?.strip_prefix("model-")?.parse::<u64>().ok()
                })
                .max()
                .unwrap_or(0)
        })
        .unwrap_or(0)
        + 1
}

/// A model installed in the run folder.
#[derive(Debug, Clone, PartialEq)]
pub struct Installed {
    /// Its local version (what `policy/model` announces).
    pub local: u64,
    /// Its folder.
    pub dir: PathBuf,
}

/// Fetches model `manifest`'s files into the folder `dir` (made anew), each checked against the
/// manifest's digest, with the manifest beside them; on any error `dir` is removed.
pub fn fetch_into(store: &Store, manifest: &ModelManifest, dir: &Path) -> Result<(), ModelError> {
    let _ = std::fs::remove_dir_all(dir);
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let fetched = (|| {
        for f in &manifest.files {
            check_component(&f.name)?;
            let bytes = store.get(&f.key)?.ok_or_else(|| ModelError::Missing(f.key.clone()))?;
            let found = crate::sigv4::sha256_hex(&bytes);
            if found != f.sha256 {
                return Err(ModelError::Digest {
                    version: manifest.version,
                    file: f.name.clone(),
                    expected: f.sha256.clone(),
                    found,
                });
            }
            write_atomic(&dir.join(&f.name), &bytes)?;
        }
        let text = serde_json::to_vec_pretty(manifest)
            .map_err(|e| ModelError::Json { key: FLEET_FILE.into(), why: e.to_string() })?;
        write_atomic(&dir.join(FLEET_FILE), &text)
    })();
    if fetched.is_err() {
        let _ = std::fs::remove_dir_all(dir);
    }
    fetched
}

/// Fetches model `manifest` from the store, checks every file against the manifest's digest,
/// and installs it as the run folder's next local version: the files go into a hidden folder,
/// are synced, and the folder is renamed into place, so inference never sees half a model. A
/// file whose bytes differ from the manifest refuses the whole model and installs nothing.
pub fn install(
    store: &Store,
    manifest: &ModelManifest,
    run_dir: &Path,
) -> Result<Installed, ModelError> {
    let models = run_dir.join("models");
    std::fs::create_dir_all(&models).map_err(io(&models))?;
    let incoming = models.join(format!(".incoming-{:04}", manifest.version));
    fetch_into(store, manifest, &incoming)?;
    let local = next_local(run_dir);
    let dir = models.join(format!("model-{local:04}"));
    std::fs::rename(&incoming, &dir).map_err(io(&dir))?;
    // The rename itself survives a power cut once the folder holding it is synced.
    if let Ok(d) = std::fs::File::open(&models) {
        let _ = d.sync_all();
    }
    Ok(Installed { local, dir })
}

/// Rolls the robot back: the newest installed fleet model older than the one running is installed
/// again from its own folder (no store needed) as the next local version. Rolling back twice goes
/// back twice. `None`: nothing older is installed.
pub fn roll_back(run_dir: &Path) -> Result<Option<(Installed, ModelManifest)>, ModelError> {
    let all = installed(run_dir);
    let Some((_, _, running)) = all.last() else { return Ok(None) };
    let Some((_, dir, manifest)) = all.iter().rev().find(|(_, _, m)| m.version < running.version)
    else {
        return Ok(None);
    };
    let models = run_dir.join("models");
    let incoming = models.join(format!(".rollback-{:04}", manifest.version));
    let _ = std::fs::remove_dir_all(&incoming);
    std::fs::create_dir_all(&incoming).map_err(io(&incoming))?;
    for entry in std::fs::read_dir(dir).map_err(io(dir))?.filter_map(|e| e.ok()) {
        let path = entry.path();
        if path.is_file() {
            let bytes = std::fs::read(&path).map_err(io(&path))?;
            write_atomic(&incoming.join(entry.file_name()), &bytes)?;
        }
    }
    let local = next_local(run_dir);
    let target = models.join(format!("model-{local:04}"));
    std::fs::rename(&incoming, &target).map_err(io(&target))?;
    if let Ok(d) = std::fs::File::open(&models) {
        let _ = d.sync_all();
    }
    Ok(Some((Installed { local, dir: target }, manifest.clone())))
}

/// The robot's closed iteration `iteration` from its uplink journal: every episode it put up.
pub fn closed_from_journal(
    journal: &crate::journal::Journal,
    robot: &str,
    iteration: u32,
) -> ClosedIteration {
    let prefix = format!("robots/{robot}/datasets/");
    let episodes = journal
        .uploads()
        .filter_map(|(key, sha256, bytes, cut)| {
            let name = key.strip_prefix(&prefix)?;
            Some(ObjectRef {
                name: name.into(),
                key: key.into(),
                sha256: sha256.into(),
                bytes,
                cut,
            })
        })
        .collect();
    ClosedIteration { robot: robot.into(), iteration, episodes }
}

/// Where a robot's rollback is remembered: fleet versions up to `skip_through` are not installed
/// again from `models/current.json`.
pub const HOLD_FILE: &str = "hold.json";

#[derive(Debug, Clone, Copy, Default, serde::Serialize, serde::Deserialize)]
struct Hold {
    skip_through: u64,
}

fn read_hold(path: &Path) -> Hold {
    std::fs::read(path).ok().and_then(|b| serde_json::from_slice(&b).ok()).unwrap_or_default()
}

/// The robot side of models: follows `models/current.json` and installs what it names, once,
/// verified; remembers a refused version (not fetched again) and a rollback (the version rolled
/// back from is not installed again; a newer one is).
pub struct ModelFollower {
    run_dir: PathBuf,
    hold_path: PathBuf,
    hold: Hold,
    refused: Option<u64>,
}

impl ModelFollower {
    /// For the run folder `run_dir`, with the hold kept in `state_dir` (the uplink's folder).
    pub fn new(run_dir: &Path, state_dir: &Path) -> Self {
        let hold_path = state_dir.join(HOLD_FILE);
        let hold = read_hold(&hold_path);
        Self { run_dir: run_dir.into(), hold_path, hold, refused: None }
    }

    /// The fleet model the robot runs (the newest installed), if any.
    pub fn running(&self) -> Option<(Installed, ModelManifest)> {
        installed(&self.run_dir)
            .pop()
            .map(|(local, dir, manifest)| (Installed { local, dir }, manifest))
    }

    /// Installs the rolled-out model when it is not the one running; `None` when there is nothing
    /// new. A digest mismatch is returned once and that version not fetched again.
    pub fn check(
        &mut self,
        store: &Store,
    ) -> Result<Option<(Installed, ModelManifest)>, ModelError> {
        let Some(current) = get_json::<ModelManifest>(store, CURRENT_KEY)? else { return Ok(None) };
        let running = self.running().map(|(_, m)| m.version);
        // Read again each time, and after the running model: `ms3l-uplink --rollback` (a process
        // of its own) writes the hold before it renames the older model into place, so a rollback
        // seen in `running` is always seen here too.
        self.hold = read_hold(&self.hold_path);
        if running == Some(current.version)
            || current.version <= self.hold.skip_through
            || self.refused == Some(current.version)
        {
            return Ok(None);
        }
        match install(store, &current, &self.run_dir) {
            Ok(i) => Ok(Some((i, current))),
            Err(e @ ModelError::Digest { .. }) => {
                self.refused = Some(current.version);
                Err(e)
            }
            Err(e) => Err(e),
        }
    }

    /// Rolls back (see [`roll_back`]) and holds: the version rolled back from is not installed
    /// again.
    pub fn roll_back(&mut self) -> Result<Option<(Installed, ModelManifest)>, ModelError> {
        let Some(from) = self.running().map(|(_, m)| m.version) else { return Ok(None) };
        let before = self.hold;
        // The hold first: a follower that sees the older model running must see the hold too.
        self.hold.skip_through = self.hold.skip_through.max(from);
        self.write_hold()?;
        let back = roll_back(&self.run_dir);
        if !matches!(back, Ok(Some(_))) {
            self.hold = before;
            self.write_hold()?;
        }
        back
    }

    fn write_hold(&self) -> Result<(), ModelError> {
        let bytes = serde_json::to_vec(&self.hold)
            .map_err(|e| ModelError::Json { key: HOLD_FILE.into(), why: e.to_string() })?;
        write_atomic(&self.hold_path, &bytes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rollout_rule_takes_no_worse_and_refuses_worse() {
        assert!(rollout(Some(0.9), None, 0).0, "the first model goes out");
        assert!(rollout(Some(0.8), Some(0.8), 3).0, "equal is no worse");
        let (out, why) = rollout(Some(0.81), Some(0.8), 3);
        assert!(!out && why.contains("worse"), "{why}");
        assert!(rollout(None, None, 3).0);
        assert!(!rollout(None, Some(0.8), 3).0, "an unscored model does not replace a scored one");
    }

    #[test]
    fn names_from_other_machines_are_single_components() {
        assert!(check_component("episode-0001.mcap").is_ok());
        for bad in ["", ".", "..", "../x", "a/b", "/etc"] {
            assert!(check_component(bad).is_err(), "{bad}");
        }
    }
}
