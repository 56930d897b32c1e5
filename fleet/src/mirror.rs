//! On the trainer: a local copy of each robot's data, downloaded from the store as the robot's
//! closed iterations name it, every episode checked against its digest, laid out as the robot's
//! own run folder (`<cache>/<robot>/datasets/<folder>/`, with an `index.json` per folder) so the
//! training job reads it exactly as the on-board trainer reads the robot's.

use std::path::{Path, PathBuf};

use ms3l_formats::dataset::{DatasetIndex, EpisodeEntry, INDEX_FILE, INDEX_FORMAT};

use crate::models::{ClosedIteration, ModelError, check_component, get_json, write_atomic};
use crate::store::Store;

/// What one mirror pass did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct MirrorReport {
    /// Episodes downloaded.
    pub fetched: u64,
    /// Their bytes.
    pub bytes: u64,
    /// Episodes already here.
    pub present: u64,
}

fn index_of(dir: &Path) -> DatasetIndex {
    DatasetIndex::read(dir).unwrap_or(DatasetIndex { format: INDEX_FORMAT, episodes: vec![] })
}

/// Brings `root` (robot `robot`'s local run folder) up to `closed`: every episode it names and the
/// local copy lacks is fetched, checked against the closed manifest's digest and its entry's, written,
/// then added to its folder's index (file first, index second: a crash leaves at worst an
/// unindexed file, fetched again next pass).
/// The manifest is the robot's word: its robot name must be `robot` (the one whose key was read),
/// every episode's folder and file plain names, its key under that robot's prefix, and each
/// entry's file the episode's; anything else refuses the manifest, so no robot can write outside
/// its own copy or pass another's data off as its own.
pub fn mirror(
    store: &Store,
    robot: &str,
    closed: &ClosedIteration,
    root: &Path,
) -> Result<MirrorReport, ModelError> {
    let manifest_key = crate::models::closed_key(robot, closed.iteration);
    let refuse = |why: String| ModelError::Json { key: manifest_key.clone(), why };
    if closed.robot != robot {
        return Err(refuse(format!("names robot {:?}", closed.robot)));
    }
    let mut report = MirrorReport::default();
    for ep in &closed.episodes {
        let Some((folder, file)) = ep.name.split_once('/') else {
            return Err(refuse(format!("episode name {:?} is not <folder>/<file>", ep.name)));
        };
        check_component(folder)?;
        check_component(file)?;
        if ep.key != format!("robots/{robot}/datasets/{folder}/{file}") {
            return Err(refuse(format!("episode {} has key {:?}", ep.name, ep.key)));
        }
        let dir: PathBuf = root.join("datasets").join(folder);
        if ep.cut {
            // No index entry: the file goes in as it was left, and the reader recovers its frames.
            let local = dir.join(file);
            if std::fs::read(&local).is_ok_and(|b| crate::sigv4::sha256_hex(&b) == ep.sha256) {
                report.present += 1;
                continue;
            }
            let bytes = store.get(&ep.key)?.ok_or_else(|| ModelError::Missing(ep.key.clone()))?;
            let found = crate::sigv4::sha256_hex(&bytes);
            if found != ep.sha256 {
                return Err(refuse(format!(
                    "cut file {} has SHA-256 {found}, listed {}",
                    ep.name, ep.sha256
                )));
            }
            write_atomic(&local, &bytes)?;
            report.fetched += 1;
            report.bytes += bytes.len() as u64;
            continue;
        }
        let mut index = index_of(&dir);
        if index.episodes.iter().any(|e| e.file == file && e.sha256.as_deref() == Some(&ep.sha256))
            && dir.join(file).is_file()
        {
            report.present += 1;
            continue;
        }
        let entry_key = crate::journal::entry_key(&ep.key);
        let entry: EpisodeEntry =
            get_json(store, &entry_key)?.ok_or_else(|| ModelError::Missing(entry_key.clone()))?;
        if entry.file != file {
            return Err(refuse(format!("episode {}'s entry names file {:?}", ep.name, entry.file)));
        }
        let bytes = store.get(&ep.key)?.ok_or_else(|| ModelError::Missing(ep.key.clone()))?;
        let found = crate::sigv4::sha256_hex(&bytes);
        if found != ep.sha256 || entry.sha256.as_deref() != Some(ep.sha256.as_str()) {
            return Err(ModelError::Json {
                key: ep.key.clone(),
                why: format!(
                    "SHA-256 {found}, the closed manifest says {}, its entry {:?}: not used",
                    ep.sha256, entry.sha256
                ),
            });
        }
        write_atomic(&dir.join(file), &bytes)?;
        index.episodes.retain(|e| e.file != file);
        index.episodes.push(entry);
        index.write(&dir).map_err(|e| ModelError::Io {
            path: dir.join(INDEX_FILE),
            source: std::io::Error::other(e.to_string()),
        })?;
        report.fetched += 1;
        report.bytes += bytes.len() as u64;
    }
    Ok(report)
}
