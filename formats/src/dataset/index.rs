//! The dataset index (`index.json`) and the list of a dataset's episode files.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::Path;

use super::{DatasetError, INDEX_FILE, INDEX_FORMAT, io};
use crate::sample::LabelSource;

/// What an episode was (kept in the index and as MCAP metadata `ms3l.episode`).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpisodeMeta {
    /// The control mode it was driven in (`mode_name`: teleop, self_supervised, …).
    pub mode: String,
    /// MS3L iteration i the episode was recorded for (the i of D_nⁱ).
    pub iteration: u32,
    /// Simulator scene name (`hallway`, `classroom`, …), when simulated.
    #[serde(default)]
    pub scene: Option<String>,
    /// Simulator seed, when simulated.
    #[serde(default)]
    pub seed: Option<u64>,
    /// `forward` (D_n) or `reverse` (D_r), where the route has directions.
    #[serde(default)]
    pub direction: Option<String>,
    /// The profile the episode was driven with.
    #[serde(default)]
    pub preset: Option<String>,
}

/// One episode in the index.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpisodeEntry {
    /// The MCAP file's name within the dataset folder.
    pub file: String,
    /// Frames written.
    pub frames: u64,
    /// RGB image [width, height] in px; [0, 0] for an episode without frames.
    pub image_size: [u32; 2],
    /// Depth map [width, height] in px; `None` when no depth was recorded.
    pub depth_size: Option<[u32; 2]>,
    /// Samples per label source.
    pub labels: BTreeMap<LabelSource, u64>,
    /// What the episode was.
    pub meta: EpisodeMeta,
    /// Samples lost per live topic while recording (the recorder fell behind its publisher).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub dropped: BTreeMap<String, u64>,
    /// SHA-256 of the closed file (lowercase hex), checked before the episode is read; absent in
    /// indexes written before digests were kept.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sha256: Option<String>,
}

/// `index.json`: the episodes of one dataset folder, in the order they were finished.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DatasetIndex {
    /// Index format; must equal `INDEX_FORMAT` to read.
    pub format: u32,
    /// The finished episodes.
    pub episodes: Vec<EpisodeEntry>,
}

impl DatasetIndex {
    /// Reads `dir/index.json`; a parse error names its line and column, another format is refused.
    pub fn read(dir: &Path) -> Result<Self, DatasetError> {
        let path = dir.join(INDEX_FILE);
        let text = std::fs::read_to_string(&path).map_err(io(&path))?;
        let index: DatasetIndex = serde_json::from_str(&text).map_err(|e| DatasetError::Index {
            path: path.clone(),
            why: format!("line {}, column {}: {e}", e.line(), e.column()),
        })?;
        if index.format != INDEX_FORMAT {
            return Err(DatasetError::Index {
                path,
                why: format!("format {} (this build reads {INDEX_FORMAT})", index.format),
            });
        }
        Ok(index)
    }

    /// Written to a temporary file and renamed, so a crash never leaves a half index.
    pub fn write(&self, dir: &Path) -> Result<(), DatasetError> {
        let path = dir.join(INDEX_FILE);
        let tmp = dir.join(format!(".{INDEX_FILE}.tmp"));
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| DatasetError::Index { path: path.clone(), why: e.to_string() })?;
        // Synced before the rename, so a power cut leaves the old index or the new one, never an
        // empty file.
        let mut file = File::create(&tmp).map_err(io(&tmp))?;
        std::io::Write::write_all(&mut file, text.as_bytes()).map_err(io(&tmp))?;
        file.sync_all().map_err(io(&tmp))?;
        std::fs::rename(&tmp, &path).map_err(io(&path))?;
        File::open(dir).and_then(|d| d.sync_all()).map_err(io(dir))
    }
}

/// The episode files of a dataset: those in its index, then any `*.mcap` the index does not name
/// (an episode whose recorder died before it could update the index).
pub fn episode_files(dir: &Path) -> Result<Vec<String>, DatasetError> {
    Ok(episode_files_with_digests(dir)?.into_iter().map(|(file, _)| file).collect())
}

/// [`episode_files`] with the SHA-256 the index keeps for each (none for a file it does not name).
pub fn episode_files_with_digests(
    dir: &Path,
) -> Result<Vec<(String, Option<String>)>, DatasetError> {
    let mut files: Vec<(String, Option<String>)> = if dir.join(INDEX_FILE).exists() {
        DatasetIndex::read(dir)?.episodes.into_iter().map(|e| (e.file, e.sha256)).collect()
    } else {
        Vec::new()
    };
    let mut found: Vec<String> = std::fs::read_dir(dir)
        .map_err(io(dir))?
        .filter_map(|e| e.ok())
        .filter_map(|e| e.file_name().into_string().ok())
        .filter(|n| n.ends_with(".mcap") && !files.iter().any(|(f, _)| f == n))
        .collect();
    found.sort();
    for f in &found {
        tracing::warn!("{}: {f} is not in the index; reading it anyway", dir.display());
    }
    files.extend(found.into_iter().map(|f| (f, None)));
    Ok(files)
}
