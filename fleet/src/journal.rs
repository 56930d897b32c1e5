//! The uplink's record of what is up, and the upload of what is not.
//!
//! Every closed episode of a run folder's datasets (an entry with a SHA-256 in `index.json`) goes
//! to `robots/<robot>/datasets/<folder>/<file>`, with its index entry beside it as
//! `<file>.entry.json`. An upload counts once the store has both and a `HEAD` shows the episode's
//! digest and size; only then is a line appended (and synced) to the journal, `uplink.jsonl`.
//! After an outage or a restart the journal says what is done; an upload that went up but was not
//! yet journaled is found by its `HEAD` and journaled without a second `PUT`. So nothing is lost
//! and nothing goes up twice.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use ms3l_formats::dataset::{DatasetError, DatasetIndex, EpisodeEntry, INDEX_FILE};

use crate::store::{Store, StoreError};

/// The journal's file name in the uplink's folder.
pub const JOURNAL_FILE: &str = "uplink.jsonl";

/// An upload that cannot go on.
#[derive(Debug, thiserror::Error)]
pub enum UplinkError {
    /// The journal or an episode file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// Which.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A journal line (other than a torn last one) does not parse.
    #[error("{path}: line {line}: {why}")]
    Journal {
        /// The journal.
        path: PathBuf,
        /// 1-based.
        line: usize,
        /// Why.
        why: String,
    },
    /// A dataset index could not be read.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// The store refused or could not be reached.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// An episode file is not the one its index entry describes (changed after closing).
    #[error("{path}: SHA-256 {found}, its index entry says {expected}: not uploaded")]
    Changed {
        /// The file.
        path: PathBuf,
        /// The index's.
        expected: String,
        /// The file's.
        found: String,
    },
    /// The robot id cannot be part of an object key.
    #[error("robot id {0:?} is not [a-z0-9_-]+")]
    RobotId(String),
}

#[derive(serde::Serialize, serde::Deserialize)]
struct Line {
    key: String,
    sha256: String,
    bytes: u64,
    /// An episode file a crash cut short (no index entry), put up as it was left.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    cut: bool,
}

/// What is up, read from the journal and appended to as uploads finish.
pub struct Journal {
    path: PathBuf,
    done: BTreeMap<String, (String, u64, bool)>,
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> UplinkError + '_ {
    move |source| UplinkError::Io { path: path.to_path_buf(), source }
}

impl Journal {
    /// Opens (or starts) the journal in `dir`. A torn last line, the mark of a crash while it was
    /// being written, is cut off (that upload is found again by its `HEAD`).
    pub fn open(dir: &Path) -> Result<Self, UplinkError> {
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let path = dir.join(JOURNAL_FILE);
        let mut done = BTreeMap::new();
        if path.exists() {
            let text = std::fs::read_to_string(&path).map_err(io(&path))?;
            let lines: Vec<&str> = text.lines().collect();
            for (i, l) in lines.iter().enumerate() {
                let torn = i + 1 == lines.len() && !text.ends_with('\n');
                match serde_json::from_str::<Line>(l) {
                    Ok(line) if !torn => {
                        done.insert(line.key, (line.sha256, line.bytes, line.cut));
                    }
                    // Without its newline a line is torn, even if it parses: cut it off, so the
                    // next record starts a line of its own.
                    _ if torn => {
                        tracing::warn!(path = %path.display(), line = i + 1, "torn last journal line cut off");
                        let keep = text.rfind('\n').map_or(0, |n| n + 1) as u64;
                        let f = std::fs::OpenOptions::new()
                            .write(true)
                            .open(&path)
                            .map_err(io(&path))?;
                        f.set_len(keep).map_err(io(&path))?;
                        f.sync_all().map_err(io(&path))?;
                    }
                    Err(e) => {
                        return Err(UplinkError::Journal { path, line: i + 1, why: e.to_string() });
                    }
                    Ok(_) => {}
                }
            }
        }
        Ok(Self { path, done })
    }

    /// `key` is up with digest `sha256`.
    pub fn is_done(&self, key: &str, sha256: &str) -> bool {
        self.done.get(key).is_some_and(|(s, _, _)| s == sha256)
    }

    /// Every journaled upload (key, SHA-256, bytes, whether a cut file), by key.
    pub fn uploads(&self) -> impl Iterator<Item = (&str, &str, u64, bool)> {
        self.done.iter().map(|(k, (s, b, c))| (k.as_str(), s.as_str(), *b, *c))
    }

    /// Uploads journaled.
    pub fn len(&self) -> usize {
        self.done.len()
    }

    /// Nothing journaled yet.
    pub fn is_empty(&self) -> bool {
        self.done.is_empty()
    }

    fn record(
        &mut self,
        key: &str,
        sha256: &str,
        bytes: u64,
        cut: bool,
    ) -> Result<(), UplinkError> {
        let line =
            serde_json::to_string(&Line { key: key.into(), sha256: sha256.into(), bytes, cut })
                .map_err(|e| UplinkError::Io { path: self.path.clone(), source: e.into() })?;
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&self.path)
            .map_err(io(&self.path))?;
        f.write_all(format!("{line}\n").as_bytes()).map_err(io(&self.path))?;
        f.sync_all().map_err(io(&self.path))?;
        self.done.insert(key.into(), (sha256.into(), bytes, cut));
        Ok(())
    }
}

/// One closed episode to put up.
#[derive(Debug, Clone)]
pub struct Upload {
    /// Its object key.
    pub key: String,
    /// The episode file.
    pub path: PathBuf,
    /// Its index entry (with its SHA-256).
    pub entry: EpisodeEntry,
}

impl Upload {
    /// The episode's SHA-256, from its index entry.
    pub fn sha256(&self) -> &str {
        self.entry.sha256.as_deref().unwrap_or("")
    }
}

/// Checks that `robot` can be a key component.
pub fn check_robot_id(robot: &str) -> Result<(), UplinkError> {
    let ok = !robot.is_empty()
        && robot
            .bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-' || b == b'_');
    if ok { Ok(()) } else { Err(UplinkError::RobotId(robot.into())) }
}

/// The folders under `datasets`, sorted (none when it does not exist yet).
fn dataset_folders(datasets: &Path) -> Result<Vec<PathBuf>, UplinkError> {
    let mut folders: Vec<PathBuf> = match std::fs::read_dir(datasets) {
        Ok(entries) => {
            entries.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.is_dir()).collect()
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(vec![]),
        Err(e) => return Err(UplinkError::Io { path: datasets.into(), source: e }),
    };
    folders.sort();
    Ok(folders)
}

/// The closed episodes under `datasets` (`<datasets>/<folder>/index.json`) not yet in `journal`,
/// in folder and index order.
pub fn pending(
    datasets: &Path,
    robot: &str,
    journal: &Journal,
) -> Result<Vec<Upload>, UplinkError> {
    check_robot_id(robot)?;
    let folders: Vec<PathBuf> =
        dataset_folders(datasets)?.into_iter().filter(|p| p.join(INDEX_FILE).is_file()).collect();
    let mut out = Vec::new();
    for dir in folders {
        let folder = dir.file_name().map_or(String::new(), |n| n.to_string_lossy().to_string());
        for entry in DatasetIndex::read(&dir)?.episodes {
            let Some(sha) = entry.sha256.clone() else { continue };
            let key = format!("robots/{robot}/datasets/{folder}/{}", entry.file);
            if !journal.is_done(&key, &sha) {
                out.push(Upload { key, path: dir.join(&entry.file), entry });
            }
        }
    }
    Ok(out)
}

/// What one upload did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Uploaded {
    /// Both objects were put.
    Sent {
        /// Bytes of the episode file.
        bytes: u64,
    },
    /// The store already had it (an upload cut between the `PUT` and the journal): journaled
    /// without a second `PUT`.
    AlreadyThere,
}

/// Puts `up` into `store` and journals it (see the module).
pub fn upload(store: &Store, journal: &mut Journal, up: &Upload) -> Result<Uploaded, UplinkError> {
    let sha = up.sha256().to_string();
    let size_ok = |size: u64, bytes: u64| size == bytes;
    if let Some(info) = store.head(&up.key)?
        && info.sha256.as_deref() == Some(sha.as_str())
        && store.head(&entry_key(&up.key))?.is_some()
    {
        journal.record(&up.key, &sha, info.size, false)?;
        return Ok(Uploaded::AlreadyThere);
    }
    let bytes = std::fs::read(&up.path).map_err(io(&up.path))?;
    let found = ms3l_formats::digest::sha256_hex(&bytes);
    if found != sha {
        return Err(UplinkError::Changed { path: up.path.clone(), expected: sha, found });
    }
    let entry = serde_json::to_vec_pretty(&up.entry)
        .map_err(|e| UplinkError::Io { path: up.path.clone(), source: e.into() })?;
    // The entry first: an episode object without its entry is never taken as complete.
    store.put(&entry_key(&up.key), &entry, &ms3l_formats::digest::sha256_hex(&entry))?;
    store.put(&up.key, &bytes, &sha)?;
    let info = store.head(&up.key)?;
    let verified = info.as_ref().is_some_and(|i| {
        i.sha256.as_deref() == Some(sha.as_str()) && size_ok(i.size, bytes.len() as u64)
    });
    if !verified {
        return Err(UplinkError::Store(StoreError::Digest {
            key: up.key.clone(),
            expected: sha,
            found: format!("{info:?}"),
        }));
    }
    journal.record(&up.key, &sha, bytes.len() as u64, false)?;
    Ok(Uploaded::Sent { bytes: bytes.len() as u64 })
}

/// The key of an episode's index entry.
pub fn entry_key(key: &str) -> String {
    format!("{key}.entry.json")
}

/// What one pass over the datasets did.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct SyncReport {
    /// Episodes put.
    pub sent: u64,
    /// Episodes found already up and journaled.
    pub already_there: u64,
    /// Bytes of episode files put.
    pub bytes: u64,
    /// Episodes left for the next pass (the store went away).
    pub left: u64,
    /// Episodes the store refused or whose file changed: skipped (logged), tried again next pass.
    pub failed: u64,
}

/// Uploads everything pending under `datasets`; stops at the first transient error (the store
/// unreachable or failing) and leaves the rest for the next pass. An episode the store refuses
/// (or whose file changed) is logged, counted and skipped, so one bad file cannot stop the others.
pub fn sync(
    store: &Store,
    journal: &mut Journal,
    datasets: &Path,
    robot: &str,
) -> Result<SyncReport, UplinkError> {
    sync_until(store, journal, datasets, robot, || false)
}

/// [`sync`], asking `stop` between two episodes (a shutdown while a backlog goes up; the caller
/// may beat its heartbeat there); what is left is counted in `left`.
pub fn sync_until(
    store: &Store,
    journal: &mut Journal,
    datasets: &Path,
    robot: &str,
    mut stop: impl FnMut() -> bool,
) -> Result<SyncReport, UplinkError> {
    let todo = pending(datasets, robot, journal)?;
    let mut report = SyncReport::default();
    for (i, up) in todo.iter().enumerate() {
        if stop() {
            report.left = (todo.len() - i) as u64;
            break;
        }
        match upload(store, journal, up) {
            Ok(Uploaded::Sent { bytes }) => {
                report.sent += 1;
                report.bytes += bytes;
            }
            Ok(Uploaded::AlreadyThere) => report.already_there += 1,
            Err(UplinkError::Store(e)) if e.is_transient() => {
                tracing::warn!(key = up.key, "store unreachable, retrying later: {e}");
                report.left = (todo.len() - i) as u64;
                break;
            }
            Err(
                e @ (UplinkError::Store(_) | UplinkError::Changed { .. } | UplinkError::Io { .. }),
            ) => {
                tracing::warn!(key = up.key, "not uploaded: {e}");
                report.failed += 1;
            }
            Err(e) => return Err(e),
        }
    }
    Ok(report)
}

/// The marker object beside a cut episode file: what was put up, and how much of it reads.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct CutMarker {
    /// The file's name in its dataset folder.
    pub file: String,
    /// Its size as put up.
    pub bytes: u64,
    /// Its SHA-256.
    pub sha256: String,
    /// Frames the dataset reader reads before the cut (whole: image, depth and sample record).
    pub frames: u64,
    /// Why it has no index entry.
    pub why: String,
}

/// The key of a cut file's marker.
pub fn cut_key(key: &str) -> String {
    format!("{key}.cut.json")
}

/// Episode files a crash cut short under `datasets`, not yet journaled: files no index names,
/// in a folder where a later episode file exists (the recorder moved on) or, with `closing`, any
/// (the executor closed the iteration, so nothing is being written). Returns (key, path).
pub fn cut_files(
    datasets: &Path,
    robot: &str,
    journal: &Journal,
    closing: bool,
) -> Result<Vec<(String, PathBuf)>, UplinkError> {
    check_robot_id(robot)?;
    let folders = dataset_folders(datasets)?;
    let mut out = Vec::new();
    for dir in folders {
        let folder = dir.file_name().map_or(String::new(), |n| n.to_string_lossy().to_string());
        let files = ms3l_formats::dataset::episode_files_with_digests(&dir)?;
        let newest = files.iter().map(|(f, _)| f.as_str()).max().unwrap_or("").to_string();
        for (file, digest) in &files {
            if digest.is_some() || !(closing || file.as_str() < newest.as_str()) {
                continue;
            }
            let key = format!("robots/{robot}/datasets/{folder}/{file}");
            if !journal.done.contains_key(&key) {
                out.push((key, dir.join(file)));
            }
        }
    }
    Ok(out)
}

/// Puts a cut episode file up as it was left (the dataset reader and MCAP's stream reader read
/// the frames before the cut), its [`CutMarker`] first, and journals it marked `cut`.
pub fn upload_cut(
    store: &Store,
    journal: &mut Journal,
    key: &str,
    path: &Path,
) -> Result<Uploaded, UplinkError> {
    let bytes = std::fs::read(path).map_err(io(path))?;
    let sha = ms3l_formats::digest::sha256_hex(&bytes);
    if let Some(info) = store.head(key)?
        && info.sha256.as_deref() == Some(sha.as_str())
        && store.head(&cut_key(key))?.is_some()
    {
        journal.record(key, &sha, info.size, true)?;
        return Ok(Uploaded::AlreadyThere);
    }
    let frames = ms3l_formats::dataset::EpisodeMessages::new(&bytes)
        .map_while(Result::ok)
        // A frame is whole once its sample record (written last, after image and depth) is in.
        .filter(|m| &*m.topic == ms3l_formats::dataset::SAMPLE_TOPIC)
        .count() as u64;
    let file = path.file_name().map_or(String::new(), |n| n.to_string_lossy().to_string());
    let marker = CutMarker {
        file,
        bytes: bytes.len() as u64,
        sha256: sha.clone(),
        frames,
        why: "no index entry: the recorder stopped before it closed the file".into(),
    };
    let text = serde_json::to_vec_pretty(&marker)
        .map_err(|e| UplinkError::Io { path: path.into(), source: e.into() })?;
    store.put(&cut_key(key), &text, &ms3l_formats::digest::sha256_hex(&text))?;
    store.put(key, &bytes, &sha)?;
    let up = store.head(key)?;
    if !up
        .as_ref()
        .is_some_and(|i| i.sha256.as_deref() == Some(sha.as_str()) && i.size == bytes.len() as u64)
    {
        return Err(UplinkError::Store(StoreError::Digest {
            key: key.into(),
            expected: sha,
            found: format!("{up:?}"),
        }));
    }
    tracing::warn!(key, frames, "cut episode file put up as it was left");
    journal.record(key, &sha, bytes.len() as u64, true)?;
    Ok(Uploaded::Sent { bytes: bytes.len() as u64 })
}

/// Puts every cut file [`cut_files`] finds, counted into `report` as [`sync`] counts.
pub fn sync_cut(
    store: &Store,
    journal: &mut Journal,
    datasets: &Path,
    robot: &str,
    closing: bool,
    report: &mut SyncReport,
) -> Result<(), UplinkError> {
    let todo = cut_files(datasets, robot, journal, closing)?;
    for (i, (key, path)) in todo.iter().enumerate() {
        match upload_cut(store, journal, key, path) {
            Ok(Uploaded::Sent { bytes }) => {
                report.sent += 1;
                report.bytes += bytes;
            }
            Ok(Uploaded::AlreadyThere) => report.already_there += 1,
            Err(UplinkError::Store(e)) if e.is_transient() => {
                tracing::warn!(key, "store unreachable, retrying later: {e}");
                report.left += (todo.len() - i) as u64;
                break;
            }
            Err(e @ (UplinkError::Store(_) | UplinkError::Io { .. })) => {
                tracing::warn!(key, "cut file not uploaded: {e}");
                report.failed += 1;
            }
            Err(e) => return Err(e),
        }
    }
    Ok(())
}

#[cfg(test)]
impl Journal {
    fn record_for_test(&mut self, key: &str, sha256: &str, bytes: u64) -> Result<(), UplinkError> {
        self.record(key, sha256, bytes, false)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_torn_last_line_is_cut_off_and_a_bad_line_elsewhere_named() {
        let dir = std::env::temp_dir().join(format!("ms3l-journal-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut j = Journal::open(&dir).unwrap();
        j.record_for_test("robots/a/x", "aa", 3).unwrap();
        // A crash mid-write leaves half a line.
        let path = dir.join(JOURNAL_FILE);
        let mut f = std::fs::OpenOptions::new().append(true).open(&path).unwrap();
        f.write_all(b"{\"key\":\"robots/a/y\",\"sha").unwrap();
        drop(f);
        let mut j = Journal::open(&dir).unwrap();
        assert!(j.is_done("robots/a/x", "aa") && !j.is_done("robots/a/x", "bb"));
        assert_eq!(j.len(), 1);
        j.record_for_test("robots/a/y", "cc", 4).unwrap();
        let j = Journal::open(&dir).unwrap();
        assert!(j.is_done("robots/a/y", "cc"), "a record after a torn line reads");
        // A whole line without its newline is torn too: cut, so the next record is a line of
        // its own.
        std::fs::write(&path, "{\"key\":\"k\",\"sha256\":\"s\",\"bytes\":1}").unwrap();
        let mut j = Journal::open(&dir).unwrap();
        assert!(j.is_empty());
        j.record_for_test("k2", "s2", 1).unwrap();
        assert!(Journal::open(&dir).unwrap().is_done("k2", "s2"));
        std::fs::write(&path, "garbage\n{\"key\":\"k\",\"sha256\":\"s\",\"bytes\":1}\n").unwrap();
        let err = Journal::open(&dir).err().unwrap().to_string();
        assert!(err.contains("line 1"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn robot_ids_are_key_safe() {
        assert!(check_robot_id("lab-robot_2").is_ok());
        for bad in ["", "A", "a/b", "../x", "a b"] {
            assert!(check_robot_id(bad).is_err(), "{bad}");
        }
    }
}
