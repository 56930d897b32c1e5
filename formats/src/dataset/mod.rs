//! Datasets: one MCAP file per episode plus a JSON index per dataset folder.
//!
//! Channels (all messages of one frame share the MCAP `sequence`, the frame's index in the episode):
//! - `/camera/image`: `foxglove.RawImage` `rgb8`, the image the network sees (Foxglove shows it);
//! - `/camera/depth`: `foxglove.RawImage` `16UC1`, millimetres, 0 = invalid (the ROS depth
//!   convention; half the bytes of f32 and it compresses), kept so the sensor policy can be re-run
//!   offline;
//! - `/ms3l/sample`: JSON (`SampleRecord`): sonar, every reference label with its source, the
//!   executed command, p_record, deviation and the decision.
//!
//! Labels are normalised (v/0.5 m/s, ω/4.25 rad/s) and clipped to [-1, 1] when written and again when
//! read. The reader puts all images of all datasets into one CHW byte buffer; a training batch is one
//! gather from it (ms3l-learn's `Batches`), with no allocation per sample. An episode file cut short (power loss)
//! yields the frames before the cut; an episode missing from the index is found and read.

mod index;
mod reader;
mod writer;

use std::path::{Path, PathBuf};

pub use index::{
    DatasetIndex, EpisodeEntry, EpisodeMeta, episode_files, episode_files_with_digests,
};
pub use reader::{EpisodeMessage, EpisodeMessages, SampleSet};
pub use writer::{CountingFile, DatasetWriter, EpisodeWriter, Frame, depth_to_mm};

/// MCAP topic of the network-input RGB image (`foxglove.RawImage`, `rgb8`).
pub const IMAGE_TOPIC: &str = "/camera/image";
/// MCAP topic of the depth map (`foxglove.RawImage`, `16UC1` millimetres, 0 = invalid).
pub const DEPTH_TOPIC: &str = "/camera/depth";
/// MCAP topic of the per-frame JSON `SampleRecord`.
pub const SAMPLE_TOPIC: &str = "/ms3l/sample";
/// Name of the index file in a dataset folder.
pub const INDEX_FILE: &str = "index.json";
/// Index format this build writes and the only one it reads.
pub const INDEX_FORMAT: u32 = 1;
/// Chunks are compressed with LZ4 (fast enough for 30 fps); a cut file loses at most one chunk.
pub(crate) const CHUNK_BYTES: u64 = 4 << 20;

/// A dataset that could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// Reading or writing a file or folder failed.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder concerned.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The MCAP library refused to write or read an episode file.
    #[error("{path}: {why}")]
    Mcap {
        /// The episode file.
        path: PathBuf,
        /// The library's message.
        why: String,
    },
    /// `index.json` does not parse or has another format version.
    #[error("{path}: {why}")]
    Index {
        /// The index file.
        path: PathBuf,
        /// What is wrong, with line and column for a parse error.
        why: String,
    },
    /// One frame cannot be written or read (sizes, non-finite labels, a bad message).
    #[error("{path}: frame {seq}: {why}")]
    Frame {
        /// The episode file.
        path: PathBuf,
        /// The frame's index in the episode (its MCAP `sequence`).
        seq: u32,
        /// What is wrong.
        why: String,
    },
    /// The folders given hold no frames at all; the string names them.
    #[error("no samples in {0}")]
    Empty(String),
    /// Another writer holds the dataset folder (its `.lock`).
    #[error("{0}: another writer (pid in its .lock) is writing this dataset")]
    Busy(PathBuf),
    /// An episode file is not what its index entry says it was when it was closed.
    #[error(
        "{path}: changed since it was recorded (SHA-256 {found}, the index says {expected}); \
         delete its \"sha256\" from index.json to read what is intact"
    )]
    Digest {
        /// The episode file.
        path: PathBuf,
        /// The digest in the index.
        expected: String,
        /// The digest of the file as it is now.
        found: String,
    },
}

impl DatasetError {
    /// Whether the error is the disk (or the user's quota) being full: the file keeps what was
    /// synced, and writing may work again once there is room.
    pub fn is_no_space(&self) -> bool {
        match self {
            DatasetError::Io { source, .. } => {
                matches!(
                    source.kind(),
                    std::io::ErrorKind::StorageFull | std::io::ErrorKind::QuotaExceeded
                )
            }
            _ => false,
        }
    }

    /// An MCAP writer's error: its I/O errors stay I/O errors (so a full disk is seen as one).
    pub(crate) fn from_mcap(path: &Path, e: mcap::McapError) -> Self {
        match e {
            mcap::McapError::Io(source) => DatasetError::Io { path: path.to_path_buf(), source },
            other => DatasetError::Mcap { path: path.to_path_buf(), why: other.to_string() },
        }
    }
}

pub(crate) fn io(path: &Path) -> impl FnOnce(std::io::Error) -> DatasetError + '_ {
    move |source| DatasetError::Io { path: path.to_path_buf(), source }
}

#[cfg(test)]
mod tests;
